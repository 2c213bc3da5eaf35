"""Joint limits inside the IK solvers: the rule of rig.skeleton.apply_limits (Euler XYZ angles
of the rotation relative to rest, each limited axis clipped) in the few numpy calls a solver's
inner loop can afford, and the classification of a joint's limits (fixed, hinge, ranged).

limits (J, 3, 2) radians per joint and Euler axis: min, max; NaN where unlimited; an axis with
min == max is fixed, so a joint with two fixed axes and one unlimited axis is a hinge, which a
solver keeps a hinge by never moving the fixed axes (no clamp needed per step).
"""

from __future__ import annotations

import numpy as np

from rig import kernels
from rig.skeleton import Skeleton
from rig.transforms import quat_from_euler, quat_mul

__all__ = ["CONJ", "clamp_rotations", "limit_bounds", "needs_clamp", "hinge_axis"]

CONJ = np.array([-1.0, -1.0, -1.0, 1.0])  # q * CONJ: the conjugate of quaternion rows
CONJ.setflags(write=False)


def clamp_rotations(q: np.ndarray, rest: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Clamp local rotations q (n, 4) to Euler XYZ limits lo/hi (n, 3) relative to rest (n, 4)
    (the rule of rig.skeleton.apply_limits). The angles come from the rotation matrix of
    delta = conj(rest) q (R = Rz Ry Rx): a few numpy calls, and rows within limits are
    returned untouched (q itself when no row changes)."""
    delta = kernels.quat_mul(rest * CONJ, q)
    r = kernels.quat_to_matrix(delta)
    euler = np.stack(
        [
            np.arctan2(r[:, 2, 1], r[:, 2, 2]),
            np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0)),
            np.arctan2(r[:, 1, 0], r[:, 0, 0]),
        ],
        axis=-1,
    )
    clipped = np.clip(euler, lo, hi)
    changed = np.any(clipped != euler, axis=-1)
    if not changed.any():
        return q
    out = q.copy()
    out[changed] = quat_mul(rest[changed], quat_from_euler(clipped[changed], "XYZ"))
    return out


def limit_bounds(skeleton: Skeleton, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (n, 3) radians of `joints` (n,): the limits with -inf / inf where unlimited."""
    lim = skeleton.limits[joints]
    lo = np.where(np.isnan(lim[..., 0]), -np.inf, lim[..., 0])
    hi = np.where(np.isnan(lim[..., 1]), np.inf, lim[..., 1])
    return lo, hi


def needs_clamp(limit: np.ndarray) -> bool:
    """Whether a joint with limits (3, 2) must be clamped after each step: not when it is a pure
    hinge (two fixed axes, the third unlimited) or fully fixed, since the solver never moves a
    fixed axis and a rotation about one free axis stays about that axis."""
    lo, hi = limit[:, 0], limit[:, 1]
    fixed = ~np.isnan(lo) & (lo == hi)
    free = np.isnan(lo) & np.isnan(hi)
    return not (fixed.all() or (fixed.sum() == 2 and free.sum() == 1))


def hinge_axis(limit: np.ndarray) -> int | None:
    """The free axis (0, 1, 2) of a pure hinge with limits (3, 2) (two fixed axes, the third
    unlimited), else None."""
    lo, hi = limit[:, 0], limit[:, 1]
    fixed = ~np.isnan(lo) & (lo == hi)
    free = np.isnan(lo) & np.isnan(hi)
    if fixed.sum() == 2 and free.sum() == 1:
        return int(np.flatnonzero(free)[0])
    return None
