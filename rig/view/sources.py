"""Pose sources for the viewer when no device drives it: the rest pose, or an animation clip
played back (also the `Playback` the viewer's timeline drives); and `ReplayPlayback`, the
`Playback` of a take replayed through the driver (`rig play`), frame-exact offscreen.

They are `rig.view.contracts.PoseSource`s returning `PoseFrame`s (status and sample None:
no device); `rig.live.LivePipeline` is the device-driven pose source.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rig.animation import Animation
from rig.character import Character
from rig.errors import RigError
from rig.skeleton import forward_kinematics, skinning_palette
from rig.transforms import dq_from_matrix

if TYPE_CHECKING:
    from device.recording import ReplayTransport
    from device.transport import TransportInfo
    from rig.live.status import LiveStatus
    from rig.view.contracts import TimedSample


@dataclass
class PoseFrame:
    """One pose, ready to draw. joint_world (J, 4, 4) float64 model space; palette (J, 4, 4)
    float32 = joint_world @ inverse_bind; palette_dq (J, 8) float32 unit dual quaternions;
    morph_weights (N,) float64 of `character.morph_names()`."""

    joint_world: np.ndarray
    palette: np.ndarray
    palette_dq: np.ndarray
    status: LiveStatus | None = None
    sample: TimedSample | None = None
    morph_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))


def pose_frame(
    character: Character,
    rotations: np.ndarray,
    translations: np.ndarray | None = None,
    scales: np.ndarray | None = None,
    morph_weights: np.ndarray | None = None,
) -> PoseFrame:
    """FK + palette of a local pose: rotations (J, 4), translations (J, 3), scales (J, 3);
    morph weights (N,) of `character.morph_names()` (None: the meshes' defaults)."""
    from rig.morphs import character_morph_defaults

    sk = character.skeleton
    joint_world = forward_kinematics(sk, rotations, translations, scales)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return PoseFrame(
        joint_world,
        np.ascontiguousarray(palette, dtype=np.float32),
        np.ascontiguousarray(dq_from_matrix(palette), dtype=np.float32),
        morph_weights=character_morph_defaults(character)
        if morph_weights is None
        else np.asarray(morph_weights, dtype=np.float64),
    )


class RestPoseSource:
    """The character standing in its rest pose (computed once)."""

    def __init__(self, character: Character) -> None:
        sk = character.skeleton
        self.frame = pose_frame(character, sk.rest_rotations, sk.rest_translations, sk.rest_scales)

    def update(self, now_ns: int | None = None) -> PoseFrame:
        return self.frame


class AnimationSource:
    """Plays one of the character's animations on the wall clock, or frame-exact offscreen
    (`use_frame_clock`: frame k is at k * speed / fps); also its `Playback` (step: one frame
    of `fps`)."""

    # A clip has no recorded samples, and no take time to pass the source (the wall clock).
    sample_rate_hz: float | None = None
    source_clock_ns: Callable[[], int] | None = None

    def __init__(
        self, character: Character, animation: Animation, loop: bool = True, fps: float = 30.0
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
        self._frame_clock_ns: int | None = None  # set by use_frame_clock
        self._frame_period_ns = 0

    def use_frame_clock(self, fps: float) -> bool:
        """Advance by frames drawn instead of the wall clock (the offscreen loop asks)."""
        self._frame_clock_ns = 0
        self._frame_period_ns = int(round(1e9 / (fps if fps and fps > 0 else 60.0)))
        return True

    def clock_ns(self) -> int:
        """The frame clock's time, passed to update() as now_ns."""
        return self._frame_clock_ns or 0

    def sync(self) -> None:
        """Nothing to wait for: the clip is sampled in update()."""

    def advance_frame(self) -> None:
        if self._frame_clock_ns is not None:
            self._frame_clock_ns += self._frame_period_ns

    @property
    def duration_s(self) -> float:
        return self._end - self._start

    @property
    def position_s(self) -> float:
        """Seconds since the clip's first key."""
        return self._position - self._start

    @property
    def finished(self) -> bool:
        """Never: at its end a clip loops, or holds its last pose until a seek."""
        return False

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
            weights = None
            if self.animation.morph_channels:  # the clip's weights channels
                from rig.morphs import character_morph_weights

                weights = character_morph_weights(self.character, self.animation, self._position)
            self._frame = pose_frame(self.character, r, t, s, weights)
            self._frame_position = self._position
        return self._frame


class _HandledBarrier:
    """The transport a replay's Driver reads (wrapping a device.recording.ReplayTransport),
    with one addition: `wait_handled()` returns once the driver has handled every byte queued
    so far (decoded, topology applied, sample listeners run). The frame-exact playback needs
    that: frame k must show exactly the samples up to its take time, not whichever the reader
    thread happened to get to before the frame was drawn.

    How: the driver handles all it read before it reads again, so a read that starts after
    the bytes were queued and finds nothing left proves they were all handled. Every read
    first asks the replay without waiting; only when that finds nothing does it note the
    ticket it started with and then wait as the driver asked."""

    def __init__(self, inner: ReplayTransport) -> None:
        self.inner = inner
        self._cond = threading.Condition()
        self._ticket = 0  # bumped by wait_handled() once the bytes to wait for are queued
        self._idle = 0  # the newest ticket a read found nothing left at

    @property
    def info(self) -> TransportInfo:
        return self.inner.info

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def write(self, data: bytes) -> None:
        self.inner.write(data)

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        with self._cond:
            ticket = self._ticket
        data = self.inner.read(max_bytes, 0.0)
        if data:
            return data
        with self._cond:
            if ticket > self._idle:
                self._idle = ticket
                self._cond.notify_all()
        return self.inner.read(max_bytes, timeout_s)

    def wait_handled(self, timeout_s: float = 5.0) -> bool:
        """Wait until the driver has handled everything queued before this call (False on
        timeout: the driver is gone or reconnecting; the frame then shows what it has)."""
        with self._cond:
            self._ticket += 1
            ticket = self._ticket
            return self._cond.wait_for(lambda: self._idle >= ticket, timeout_s)


class ReplayPlayback:
    """The playback controller of `rig play` (the viewer's `playback=`): a take replayed by a
    device.recording.ReplayTransport through the real Driver and LivePipeline.

    Give the driver `transport_factory` (the replay behind a _HandledBarrier). Two clocks:

    wall (frame_exact=False, the window): the replay runs on its own clock and the controls
    go to it. Seeking or starting while paused still shows the pose there (`prime()`, and a
    seek emits the sample at the new position), instead of keeping the old one.

    frame (frame_exact=True, offscreen and --video): the replay stays paused and this
    controller moves it. Frame k shows the take at position + k * speed / fps: before each
    frame `sync()` emits every sample up to the playhead (at least the first one at or after
    a seek, so a paused start shows its pose) and waits until the driver has handled them;
    after it `advance_frame()` moves the playhead by speed / fps. Nothing depends on the wall
    clock, so two runs draw the same frames however loaded the machine is.

    In both, `clock_ns()` (also `source_clock_ns`) is the pipeline's "now": take time, so a
    paused replay never looks stalled.

    Also: sample_rate_hz (the take's recorded rate) and the usual controls (paused, pause,
    resume, toggle_pause, step, seek, speed, loop, position_s, duration_s, finished).
    """

    def __init__(
        self,
        transport: ReplayTransport,
        frame_exact: bool = False,
        fps: float = 60.0,
        paused: bool = False,
    ) -> None:
        self.transport = transport
        self.take = transport.take
        self.link = _HandledBarrier(transport)
        self.frame_exact = bool(frame_exact)
        self.fps = float(fps) if fps and fps > 0 else 60.0
        from device.recording import recorded_sample_rate_hz

        self.sample_rate_hz = recorded_sample_rate_hz(self.take)  # the device clock's rate
        self._start_ns = int(self.take.start_ns)
        self._duration_ns = max(0, int(self.take.end_ns) - self._start_ns)
        self._paused = bool(paused)
        self._speed = float(transport.speed)
        self._loop = bool(transport.loop)
        self._finished = False
        self._position_ns = int(round(transport.position_s * 1e9))
        # The playhead is base + ticks * speed / fps, from a count (not a running sum of
        # rounded frame periods, which would drift off the frame grid): rebased on any change.
        self._base_ns = self._position_ns
        self._ticks = 0
        self._frames: Iterator[int] = iter(())
        self._next_ns: int | None = None
        self._show_one = True
        self._wait_s = 5.0  # for the driver to handle a frame's samples (see _wait)
        self._reset_cursor(self._position_ns)

    def transport_factory(self) -> _HandledBarrier:
        """The Driver's transport factory: the same replay on every (re)connect."""
        return self.link

    # -- the frame clock -------------------------------------------------------------------
    def use_frame_clock(self, fps: float) -> bool:
        """Called by the offscreen loop: True (frame-exact at `fps`) if built frame_exact."""
        if self.frame_exact and fps and fps > 0:
            self.fps = float(fps)
            self._rebase()
        return self.frame_exact

    def clock_ns(self) -> int:
        """The pipeline's "now": the take's host time at the playhead. The viewer passes it
        to the pipeline's update() in both modes (Viewer reads `source_clock_ns`), so a paused
        replay is not "stalled", while a gap in the take still is."""
        if self.frame_exact:
            return self._start_ns + self._position_ns
        return self._start_ns + int(round(self.transport.position_s * 1e9))

    @property
    def source_clock_ns(self) -> Callable[[], int]:
        """`clock_ns`: the pose source's "now" in a window too."""
        return self.clock_ns

    def prime(self) -> None:
        """Show the pose at the current position now (the first frame, paused or not)."""
        if self.frame_exact:
            self.sync()
        elif self.transport.paused:
            self.transport.step(1)
            self._wait()

    def sync(self) -> None:
        """Frame mode: emit the samples up to the playhead and wait until they are handled."""
        target = self._start_ns + self._position_ns
        n = 0
        if self._show_one and self._next_ns is not None:
            n += 1  # a seek or the start: the first sample at or after it, even if later
            self._advance_cursor()
        self._show_one = False
        while self._next_ns is not None and self._next_ns <= target:
            n += 1
            self._advance_cursor()
        if n:
            self.transport.step(n)
            self._wait()

    def advance_frame(self) -> None:
        """Frame mode: the playhead moves on by speed / fps (looping or stopping at the end)."""
        if self._paused or self._finished:
            return
        self._ticks += 1
        self._position_ns = self._base_ns + int(round(self._ticks * 1e9 * self._speed / self.fps))
        if self._position_ns > self._duration_ns:
            if self._loop and self._duration_ns > 0:
                wrapped = self._position_ns % self._duration_ns
                self._seek_ns(0)  # from the start: sync() emits the samples up to `wrapped`
                self._position_ns = wrapped
                self._rebase()
            else:
                self._position_ns = self._duration_ns
                self._finished = True

    # -- the controls ----------------------------------------------------------------------
    @property
    def paused(self) -> bool:
        return self._paused if self.frame_exact else self.transport.paused

    @property
    def finished(self) -> bool:
        return self._finished if self.frame_exact else self.transport.finished

    @property
    def position_s(self) -> float:
        return self._position_ns / 1e9 if self.frame_exact else self.transport.position_s

    @property
    def duration_s(self) -> float:
        return self.transport.duration_s

    @property
    def speed(self) -> float:
        return self._speed if self.frame_exact else self.transport.speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = float(value)
        if not value > 0:
            raise RigError(f"replay speed must be > 0 (got {value})")
        if self.frame_exact:
            self._rebase()
            self._speed = value
        else:
            self.transport.speed = value

    @property
    def loop(self) -> bool:
        return self._loop if self.frame_exact else self.transport.loop

    @loop.setter
    def loop(self, value: bool) -> None:
        if self.frame_exact:
            self._loop = bool(value)
        else:
            self.transport.loop = bool(value)

    def pause(self) -> None:
        if self.frame_exact:
            self._paused = True
        else:
            self.transport.pause()

    def resume(self) -> None:
        if not self.frame_exact:
            self.transport.resume()
            return
        if self._finished:
            self.seek(0.0)
        self._paused = False

    def toggle_pause(self) -> None:
        if self.paused:
            self.resume()
        else:
            self.pause()

    def step(self, n: int = 1) -> None:
        """Pause and move by n samples (forward: the next n; backward: n sample periods)."""
        if not self.frame_exact:
            self.transport.step(n)
            return
        self._paused = True
        if n >= 0:
            emitted = 0
            last_ns = 0  # the host time of the last sample emitted
            while emitted < n and self._next_ns is not None:
                last_ns = self._next_ns
                self._advance_cursor()
                emitted += 1
            self._show_one = False
            if emitted:
                self.transport.step(emitted)
                self._wait()  # drawn next: the stepped-to sample, whatever the load
                self._position_ns = last_ns - self._start_ns
                self._finished = False
                self._rebase()
            return
        period = 1e9 / self.sample_rate_hz if self.sample_rate_hz > 0 else 1e6
        self._seek_ns(max(0, self._position_ns - int(round(-n * period))))

    def seek(self, t_s: float) -> None:
        """Jump to t_s seconds; the pose there is shown at the next frame, paused or not."""
        position = int(round(min(max(0.0, float(t_s)), self.duration_s) * 1e9))
        if self.frame_exact:
            self._seek_ns(position)
            return
        self.transport.seek(t_s)
        if self.transport.paused:
            self.transport.step(1)  # show where the seek went (playing, it shows anyway)

    # -- internals -------------------------------------------------------------------------
    def _seek_ns(self, position_ns: int) -> None:
        self.transport.seek(position_ns / 1e9)
        self._reset_cursor(position_ns)
        self._position_ns = position_ns
        self._rebase()
        self._finished = False
        self._show_one = True

    def _wait(self) -> None:
        """Wait for the driver to handle what was emitted; once that timed out (the driver
        failed or is reconnecting: the HUD says so), wait only briefly until it works again,
        so the run goes on instead of stalling seconds on every frame."""
        handled = self.link.wait_handled(self._wait_s)
        self._wait_s = 5.0 if handled else 0.05

    def _rebase(self) -> None:
        self._base_ns = self._position_ns
        self._ticks = 0

    def _reset_cursor(self, position_ns: int) -> None:
        """The SAMPLE times from `position_ns` on: the replay's own cursor after a seek there
        (ReplayTransport.step(n) emits the next n SAMPLEs and the frames between them)."""
        from device.messages import MessageType, message_type

        sample = MessageType.SAMPLE
        self._frames = (
            t
            for t, p in self.take.iter_frames(self._start_ns + position_ns)
            if message_type(p) == sample
        )
        self._advance_cursor()

    def _advance_cursor(self) -> None:
        self._next_ns = next(self._frames, None)
