"""Pose sources for viewer tests: a character held in one given pose (a `PoseSource` of
rig.view.contracts, like rig.view.sources.RestPoseSource but bent)."""

from __future__ import annotations

import numpy as np

from rig.character import Character
from rig.transforms import quat_from_axis_angle
from rig.view.sources import PoseFrame, pose_frame


class FixedPoseSource:
    """`character` held in the local pose `rotations` (J, 4) (xyzw) at its rest translations."""

    def __init__(self, character: Character, rotations: np.ndarray) -> None:
        sk = character.skeleton
        self.frame = pose_frame(character, rotations, sk.rest_translations, sk.rest_scales)

    def update(self, now_ns: int | None = None) -> PoseFrame:
        return self.frame


def bent_pose(character: Character, degrees: dict[str, float]) -> np.ndarray:
    """(J, 4) local rotations: the rest pose with the joints named bent about +Z by degrees."""
    sk = character.skeleton
    rotations = np.array(sk.rest_rotations, dtype=np.float64)
    for name, angle in degrees.items():
        rotations[sk.names.index(name)] = quat_from_axis_angle([0.0, 0.0, 1.0], np.radians(angle))
    return rotations
