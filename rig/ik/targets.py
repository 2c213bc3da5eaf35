"""What every IK solver shares: the goal (`IKTarget`), the answer (`IKResult`), and the checks
that turn a caller's joints, chains and pose into indices and float64 arrays.

Conventions are those of rig.transforms. Chains: a target on joint `j` with `chain_length = n`
moves the n joints above j (its parent, the grandparent, ...; None = every ancestor up to the
root), plus j itself when the target has a rotation (see the package docstring).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from rig.errors import RigError
from rig.kernels import matrix_to_rotation_vector
from rig.skeleton import Skeleton

__all__ = [
    "IKTarget",
    "IKResult",
    "joint_index",
    "checked_pose",
    "locked_joints",
    "chain_above",
    "rotation_error",
]


@dataclass(frozen=True)
class IKTarget:
    """A goal for one joint, in model space.

    joint            index (int) or name (str) of the effector joint
    position         (3,) metres: where the joint's origin should be, or None
    rotation         (4,) unit quaternion: the joint's model-space rotation, or None
    weight           importance of this effector against the others (DLS)
    rotation_weight  metres per radian: how much one radian of orientation error counts against
                     one metre of position error (DLS)
    """

    joint: int | str
    position: np.ndarray | Sequence[float] | None = None
    rotation: np.ndarray | Sequence[float] | None = None
    weight: float = 1.0
    rotation_weight: float = 0.5


@dataclass(frozen=True, kw_only=True)
class IKResult:
    """local_rotations (J, 4) the solved pose; error: the largest position error of the targets
    (metres, 0 without position targets); rotation_error: the largest orientation error
    (radians); iterations used; converged: both errors within their tolerances."""

    local_rotations: np.ndarray
    error: float
    iterations: int
    converged: bool
    rotation_error: float = 0.0


def joint_index(skeleton: Skeleton, joint: int | str) -> int:
    """The index of `joint` (an index or a name) in `skeleton` (RigError when out of range)."""
    if isinstance(joint, str):
        return skeleton.index(joint)
    j = int(joint)
    if not 0 <= j < skeleton.num_joints:
        raise RigError(f"IK: joint index {j} out of range (skeleton has {skeleton.num_joints})")
    return j


_UNIT_LO, _UNIT_HI = (1.0 - 1e-9) ** 2, (1.0 + 1e-9) ** 2


def checked_pose(
    skeleton: Skeleton,
    local_rotations: np.ndarray | Sequence,
    local_translations: np.ndarray | Sequence | None,
    copy: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Checked float64 pose (q (J, 4) unit, t (J, 3)); q is a copy unless copy=False and the
    input is already a unit float64 array (then it is the caller's array: do not write to it)."""
    j = skeleton.num_joints
    q = (np.array if copy else np.asarray)(local_rotations, dtype=np.float64)
    if q.shape != (j, 4):
        raise RigError(f"IK: local_rotations must be ({j}, 4), got {q.shape}")
    if local_translations is None:
        t = skeleton.rest_translations
    else:
        t = np.asarray(local_translations, dtype=np.float64)
        if t.shape != (j, 3):
            raise RigError(f"IK: local_translations must be ({j}, 3), got {t.shape}")
    norm2 = np.einsum("ij,ij->i", q, q)
    # the common case: already unit, |norm - 1| < 1e-9 (NaN fails these tests)
    if norm2.max() < _UNIT_HI and norm2.min() > _UNIT_LO:
        return q, t
    norm = np.sqrt(norm2)
    if not np.all(norm > 1e-12):  # also catches NaN
        bad = np.flatnonzero(~(norm > 1e-12))[:5].tolist()
        raise RigError(f"IK: local_rotations of joints {bad} are zero or not finite")
    # rows already unit (to 1e-9) are kept bit for bit: joints a solver does not move come back
    # exactly as given
    return np.where(np.abs(norm - 1.0)[:, None] < 1e-9, q, q / norm[:, None]), t


def locked_joints(skeleton: Skeleton, locked: Iterable[int | str]) -> set[int]:
    """The indices of the `locked` joints (indices or names)."""
    return {joint_index(skeleton, x) for x in locked}


def chain_above(skeleton: Skeleton, joint: int, chain_length: int | None) -> list[int]:
    """The `chain_length` ancestors of `joint` (parent first; None: up to the root)."""
    out: list[int] = []
    p = int(skeleton.parents[joint])
    while p >= 0 and (chain_length is None or len(out) < chain_length):
        out.append(p)
        p = int(skeleton.parents[p])
    return out


def rotation_error(target_rot: np.ndarray, current_rot: np.ndarray) -> np.ndarray:
    """World rotation vectors (n, 3) radians taking current (n, 3, 3) to target (n, 3, 3)."""
    return matrix_to_rotation_vector(target_rot @ np.swapaxes(current_rot, -1, -2))
