"""Foot contacts of motion on the reference skeleton, and the foot-skating measure.

A foot joint (ankle or toe, found by the alias table of `rig.formats.retarget`) is in contact
at a frame when it is within CONTACT_HEIGHT_M of its rest height (the height it has when the
character stands) and moves slower than CONTACT_SPEED_M_S over the floor.

Foot skating (`foot_skating`, m/s): how fast feet slide while they are on the floor, after
the measure of Zhang et al. (2018, "Mode-adaptive neural networks"): each foot joint's
horizontal speed, weighted by 2 - 2^(h / SKATE_HEIGHT_M) for a height h above rest below
SKATE_HEIGHT_M (1 on the floor, 0 at that height), averaged over the foot joints (both
ankles and toes) and frames. A foot rolling over its toes moves its ankle while the toe
is low, so clean mocap does not score 0 (the sample library's walks: about 0.1).
"""

from __future__ import annotations

import numpy as np

from rig.formats.retarget import find_joints
from rig.skeleton import Skeleton, forward_kinematics

__all__ = [
    "CONTACT_HEIGHT_M",
    "CONTACT_SPEED_M_S",
    "SKATE_HEIGHT_M",
    "foot_contacts",
    "foot_joints",
    "foot_skating",
]

CONTACT_HEIGHT_M = 0.04
CONTACT_SPEED_M_S = 0.5
SKATE_HEIGHT_M = 0.03


def foot_joints(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """(ankles, toes): (F,) joint indices of the skeleton's ankle ("l_foot", "r_foot") and
    toe joints (empty arrays where the alias table finds none)."""
    found = find_joints(skeleton)
    ankles = [found[k] for k in ("l_foot", "r_foot") if k in found]
    toes = [found[k] for k in ("l_toe", "r_toe") if k in found]
    return np.array(ankles, np.intp), np.array(toes, np.intp)


def _rest_heights(skeleton: Skeleton, joints: np.ndarray) -> np.ndarray:
    return forward_kinematics(skeleton, skeleton.rest_rotations)[joints, 1, 3]


def foot_contacts(
    skeleton: Skeleton, positions: np.ndarray, joints: np.ndarray, fps: float
) -> np.ndarray:
    """(T, F) bool: whether each of `joints` (F,) is planted at each frame of world
    `positions` (T, J, 3) metres at `fps` (see the module doc)."""
    p = positions[:, joints]
    height = p[..., 1] - _rest_heights(skeleton, joints)
    if len(p) < 2:
        return height <= CONTACT_HEIGHT_M
    speed = np.linalg.norm(np.gradient(p[..., [0, 2]], 1.0 / fps, axis=0), axis=-1)
    return (height <= CONTACT_HEIGHT_M) & (speed <= CONTACT_SPEED_M_S)


def foot_skating(skeleton: Skeleton, positions: np.ndarray, fps: float) -> float:
    """m/s: the foot-skating measure of world `positions` (T, J, 3) at `fps` (module doc);
    0 for fewer than two frames or a skeleton without feet."""
    ankles, toes = foot_joints(skeleton)
    joints = np.concatenate([ankles, toes])
    if len(positions) < 2 or not len(joints):
        return 0.0
    p = positions[:, joints]
    step = np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * fps  # (T-1, F) m/s
    h = 0.5 * (p[1:, :, 1] + p[:-1, :, 1]) - _rest_heights(skeleton, joints)
    weight = np.clip(2.0 - np.exp2(np.maximum(h, 0.0) / SKATE_HEIGHT_M), 0.0, 1.0)
    return float(np.mean(step * weight))
