"""What the live pipeline returns: `LiveFrame` (one update, the pipeline's buffers) and
`PosedFrames` (poses of many frames from arrays of samples, new arrays)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from device.records import Sample
    from rig.live.status import LiveStatus

__all__ = ["LiveFrame", "PosedFrames"]


@dataclass(frozen=True, eq=False, kw_only=True)
class LiveFrame:
    """One update's result. Arrays are the pipeline's buffers (valid until the next update).

    joint_world      (J, 4, 4) float64 model-space joint transforms
    palette          (J, 4, 4) float32 joint_world @ inverse_bind (skinning matrices)
    palette_dq       (J, 8) float32 the palette as unit dual quaternions (real xyzw, dual xyzw)
    local_rotations  (J, 4) float64 after mapping and IK
    root_translation (3,) float64 the root's local translation (moved by floor grounding)
    sample           the driver Sample used (None before the first)
    raw_angles       (C,) float64 radians as the device reported them (record these)
    filtered_angles  (C,) float64 radians after calibration offsets and the One Euro filter
    status           LiveStatus
    new_sample       True if this update consumed a sample not seen before
    time_ns          the update's clock (`now_ns`, else time.monotonic_ns())
    morph_weights    (N,) float64 weights of `character.morph_names()` ([[shape]] drivers of
                     the mapping file, else the meshes' defaults; N = 0 without morph targets)
    """

    joint_world: np.ndarray
    palette: np.ndarray
    palette_dq: np.ndarray
    local_rotations: np.ndarray
    root_translation: np.ndarray
    sample: Sample | None
    raw_angles: np.ndarray
    filtered_angles: np.ndarray
    status: LiveStatus
    new_sample: bool
    time_ns: int
    morph_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def copy(self) -> LiveFrame:
        """A frame whose arrays are private copies."""
        return replace(
            self,
            joint_world=self.joint_world.copy(),
            palette=self.palette.copy(),
            palette_dq=self.palette_dq.copy(),
            local_rotations=self.local_rotations.copy(),
            root_translation=self.root_translation.copy(),
            raw_angles=self.raw_angles.copy(),
            filtered_angles=self.filtered_angles.copy(),
            morph_weights=self.morph_weights.copy(),
        )


@dataclass(frozen=True, eq=False, kw_only=True)
class PosedFrames:
    """The poses of T frames from `LivePipeline.pose_samples` (new arrays, the caller's).

    local_rotations  (T, J, 4) float64 after mapping and IK
    root_translation (T, 3) float64 metres, the root's local translation (floor grounding)
    filtered_angles  (T, C) float64 radians after calibration offsets and the filter
    morph_weights    (T, N) float64 morph weights, as LiveFrame.morph_weights
    """

    local_rotations: np.ndarray
    root_translation: np.ndarray
    filtered_angles: np.ndarray
    morph_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
