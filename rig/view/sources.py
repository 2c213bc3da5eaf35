"""Pose sources for the viewer when no device drives it: the rest pose, or an animation clip
played back (with the playback-controller interface the viewer's timeline drives).

A pose source has `update(now_ns=None) -> frame`, where the frame has `joint_world (J, 4, 4)`,
`palette (J, 4, 4) float32`, `palette_dq (J, 8) float32` and may have `status` and `sample`
(None here). `rig.live.LivePipeline` is the device-driven pose source with the same shape.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rig.character import Character
from rig.skeleton import forward_kinematics, skinning_palette
from rig.transforms import dq_from_matrix


@dataclass
class PoseFrame:
    """One pose, ready to draw. joint_world (J, 4, 4) float64 model space; palette (J, 4, 4)
    float32 = joint_world @ inverse_bind; palette_dq (J, 8) float32 unit dual quaternions."""

    joint_world: np.ndarray
    palette: np.ndarray
    palette_dq: np.ndarray
    status: object | None = None
    sample: object | None = None


def pose_frame(character: Character, rotations, translations=None, scales=None) -> PoseFrame:
    """FK + palette of a local pose: rotations (J, 4), translations (J, 3), scales (J, 3)."""
    sk = character.skeleton
    joint_world = forward_kinematics(sk, rotations, translations, scales)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return PoseFrame(
        joint_world,
        np.ascontiguousarray(palette, dtype=np.float32),
        np.ascontiguousarray(dq_from_matrix(palette), dtype=np.float32),
    )


class RestPoseSource:
    """The character standing in its rest pose (computed once)."""

    def __init__(self, character: Character) -> None:
        sk = character.skeleton
        self.frame = pose_frame(character, sk.rest_rotations, sk.rest_translations, sk.rest_scales)

    def update(self, now_ns: int | None = None) -> PoseFrame:
        return self.frame


class AnimationSource:
    """Plays one of the character's animations on the wall clock; also a playback controller
    (paused, pause/resume/toggle_pause, step, seek, speed, position_s, duration_s, loop)."""

    def __init__(
        self, character: Character, animation, loop: bool = True, fps: float = 30.0
    ) -> None:
        self.character = character
        self.animation = animation
        self.loop = loop
        self.speed = 1.0
        self.paused = False
        self.step_s = 1.0 / fps
        self._start = float(animation.start)
        self._end = float(animation.duration)
        self._position = self._start
        self._last_ns: int | None = None
        self._frame: PoseFrame | None = None
        self._frame_position: float | None = None

    @property
    def duration_s(self) -> float:
        return self._end - self._start

    @property
    def position_s(self) -> float:
        """Seconds since the clip's first key."""
        return self._position - self._start

    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    def toggle_pause(self) -> None:
        self.paused = not self.paused

    def seek(self, t_s: float) -> None:
        self._position = self._start + float(np.clip(t_s, 0.0, self.duration_s))

    def step(self, n: int = 1) -> None:
        self.paused = True
        self.seek(self.position_s + n * self.step_s)

    def _advance(self, now_ns: int) -> None:
        if self._last_ns is not None and not self.paused:
            self._position += (now_ns - self._last_ns) * 1e-9 * self.speed
            span = self.duration_s
            if self._position > self._end or self._position < self._start:
                if self.loop and span > 0:
                    self._position = self._start + (self._position - self._start) % span
                else:
                    self._position = float(np.clip(self._position, self._start, self._end))
        self._last_ns = now_ns

    def update(self, now_ns: int | None = None) -> PoseFrame:
        self._advance(time.monotonic_ns() if now_ns is None else now_ns)
        if self._frame is None or self._frame_position != self._position:
            t, r, s = self.animation.sample(self.character.skeleton, self._position)
            self._frame = pose_frame(self.character, r, t, s)
            self._frame_position = self._position
        return self._frame
