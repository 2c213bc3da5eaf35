"""Inverse kinematics on a `Skeleton`: CCD, damped least squares (several effectors, position and
orientation targets) and the analytic two-bone solver, with locked joints and joint limits.

Conventions are those of `rig.transforms` (quaternions (x, y, z, w), column vectors, right-handed,
Y up, metres, radians). Every solver takes a pose (local_rotations (J, 4), local_translations
(J, 3) or None for the rest ones), changes only joint ROTATIONS (never translations), and returns
an `IKResult` with the new local rotations (J, 4), the residual error and the iterations.

Chains: a target on joint `j` with `chain_length = n` moves the n joints above j (its parent, the
grandparent, ...; None = every ancestor up to the root), plus j itself when the target has a
rotation. `locked` joints never change. With `limits=True` every changed joint is kept inside the
skeleton's Euler limits (see `rig.skeleton.apply_limits`); an axis whose min == max is treated as
fixed, so a knee limited to X only behaves as a hinge.
"""

from __future__ import annotations

import math
import operator
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from rig.errors import RigError
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import (
    as_float,
    quat_between,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_euler,
    quat_from_matrix,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    trs_to_matrix,
)

__all__ = [
    "IKTarget",
    "IKResult",
    "TwoBoneSolution",
    "solve_ccd",
    "DLSSolver",
    "solve_dls",
    "solve_two_bone",
    "solve_two_bone_chain",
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


@dataclass(frozen=True)
class IKResult:
    """local_rotations (J, 4) the solved pose; error: the largest position error of the targets
    (metres, 0 without position targets); rotation_error: the largest orientation error
    (radians); iterations used; converged: both errors within their tolerances."""

    local_rotations: np.ndarray
    error: float
    iterations: int
    converged: bool
    rotation_error: float = 0.0


class TwoBoneSolution(NamedTuple):
    """root_delta, mid_delta (..., 4): model-space rotations to pre-multiply onto the root's and
    the mid joint's model-space rotations; mid_position, tip_position (..., 3) the solved joint
    positions; error (...,) metres from the solved tip to the target (> 0 when out of reach)."""

    root_delta: np.ndarray
    mid_delta: np.ndarray
    mid_position: np.ndarray
    tip_position: np.ndarray
    error: np.ndarray


# ----------------------------------------------------------------------------- helpers


def _joint_index(skeleton: Skeleton, joint: int | str) -> int:
    if isinstance(joint, str):
        return skeleton.index(joint)
    j = int(joint)
    if not 0 <= j < skeleton.num_joints:
        raise RigError(f"IK: joint index {j} out of range (skeleton has {skeleton.num_joints})")
    return j


_UNIT_LO, _UNIT_HI = (1.0 - 1e-9) ** 2, (1.0 + 1e-9) ** 2


def _pose(
    skeleton: Skeleton, local_rotations, local_translations, copy: bool = True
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


def _locked_set(skeleton: Skeleton, locked: Iterable[int | str]) -> set[int]:
    return {_joint_index(skeleton, x) for x in locked}


def _chain_above(skeleton: Skeleton, joint: int, chain_length: int | None) -> list[int]:
    """The `chain_length` ancestors of `joint` (parent first)."""
    out = []
    p = int(skeleton.parents[joint])
    while p >= 0 and (chain_length is None or len(out) < chain_length):
        out.append(p)
        p = int(skeleton.parents[p])
    return out


def _clamp_rotations(q: np.ndarray, rest: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Clamp local rotations q (n, 4) to Euler XYZ limits lo/hi (n, 3) relative to rest (n, 4)
    (the rule of rig.skeleton.apply_limits). The angles come from the rotation matrix of
    delta = conj(rest) q (R = Rz Ry Rx): a few numpy calls, and rows within limits are
    returned untouched."""
    delta = _quat_mul_rows(rest * _CONJ, q)
    r = _quat_matrices(delta)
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


def _limit_arrays(skeleton: Skeleton, joints: np.ndarray):
    lim = skeleton.limits[joints]
    lo = np.where(np.isnan(lim[..., 0]), -np.inf, lim[..., 0])
    hi = np.where(np.isnan(lim[..., 1]), np.inf, lim[..., 1])
    return lo, hi


def _rotation_error(target_rot: np.ndarray, current_rot: np.ndarray) -> np.ndarray:
    """World rotation vectors (n, 3) taking current (n, 3, 3) to target (n, 3, 3)."""
    r = target_rot @ np.swapaxes(current_rot, -1, -2)
    vee = 0.5 * np.stack(
        [r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], axis=-1
    )
    s = np.linalg.norm(vee, axis=-1)
    c = 0.5 * (r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2] - 1.0)
    angle = np.arctan2(s, c)
    out = vee * np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 1.0)[:, None]
    near_pi = (s < 1e-6) & (c < 0)
    if np.any(near_pi):  # half turn: the axis is the eigenvector of r + I
        for i in np.flatnonzero(near_pi):
            m = r[i] + np.eye(3)
            col = m[:, np.argmax(np.linalg.norm(m, axis=0))]
            out[i] = np.pi * col / np.linalg.norm(col)
    return out


class _Chains:
    """The joints one solve touches, laid out once per call for a fast chain FK.

    joints   (P,) skeleton indices on the paths from the chain roots to the effectors (sorted,
             so parents come first); slot k of the world buffer holds joint joints[k]; the
             last slots hold the fixed model-space transforms of the chain roots' parents.
    """

    def __init__(self, skeleton: Skeleton, q: np.ndarray, t: np.ndarray, effectors, moving):
        self.skeleton = skeleton
        touched: set[int] = set()
        for e, chain in zip(effectors, moving, strict=True):
            touched.add(e)
            touched.update(chain)
        joints = np.array(sorted(touched), dtype=np.int64)
        slot = {int(j): k for k, j in enumerate(joints)}
        base_world = forward_kinematics(skeleton, q, t)
        bases: dict[int, int] = {}
        parent_slot = []
        base_mats = []
        for j in joints:
            p = int(skeleton.parents[j])
            if p in slot:
                parent_slot.append(slot[p])
            else:
                if p not in bases:
                    bases[p] = len(joints) + len(base_mats)
                    base_mats.append(np.eye(4) if p < 0 else base_world[p])
                parent_slot.append(bases[p])
        self.joints = joints
        self.slot = slot
        self.parent_slot = parent_slot
        self.world = np.empty((len(joints) + len(base_mats), 4, 4))
        if base_mats:
            self.world[len(joints) :] = np.array(base_mats)
        self.local = np.zeros((len(joints), 4, 4))
        self.local[:, :3, 3] = t[joints]
        self.local[:, 3, 3] = 1.0
        self.scales = skeleton.rest_scales[joints]
        self.unit_scale = bool(np.all(self.scales == 1.0))

    def update(self, q: np.ndarray) -> np.ndarray:
        """Chain FK for the full pose q (J, 4): fills and returns the world buffer (slots)."""
        r = quat_to_matrix(q[self.joints])
        if not self.unit_scale:
            r = r * self.scales[:, None, :]
        self.local[:, :3, :3] = r
        world, local = self.world, self.local
        for k, p in enumerate(self.parent_slot):
            np.matmul(world[p], local[k], out=world[k])
        return world


# ----------------------------------------------------------------------------- DLS

# constant tables for the hot loop: quaternion products and rotation matrices as one matmul
# of the outer product (q_k p_l, flattened to 16) with a constant (16, n) matrix
_X, _Y, _Z, _W = range(4)


def _bilinear_product_table() -> np.ndarray:
    """(16, 4): (q * p)_i = sum_kl T[4 k + l, i] q_k p_l (Hamilton product)."""
    table = np.zeros((16, 4))
    eye = np.eye(4)
    for k in range(4):
        for m in range(4):
            table[4 * k + m] = quat_mul(eye[k], eye[m])
    return table


def _rotation_table() -> np.ndarray:
    """(16, 9): R.flat = (q q^T).flat @ T for a unit quaternion q (homogeneous form)."""
    table = np.zeros((16, 9))

    def put(entry: int, k: int, m: int, c: float) -> None:
        table[4 * k + m, entry] += c

    # diagonal: R00 = xx - yy - zz + ww, R11 = -xx + yy - zz + ww, R22 = -xx - yy + zz + ww
    for entry, signs in ((0, (1, -1, -1)), (4, (-1, 1, -1)), (8, (-1, -1, 1))):
        for axis, sg in zip((_X, _Y, _Z), signs, strict=True):
            put(entry, axis, axis, sg)
        put(entry, _W, _W, 1.0)
    # off-diagonal: 2 (product pair) +- 2 (w term)
    for entry, (k, m), (wk, sg) in (
        (1, (_X, _Y), (_Z, -1)),
        (3, (_X, _Y), (_Z, 1)),
        (2, (_X, _Z), (_Y, 1)),
        (6, (_X, _Z), (_Y, -1)),
        (5, (_Y, _Z), (_X, -1)),
        (7, (_Y, _Z), (_X, 1)),
    ):
        put(entry, k, m, 2.0)
        put(entry, wk, _W, 2.0 * sg)
    return table


_PRODUCT = _bilinear_product_table()
_ROTATION = _rotation_table()
_C1 = np.array([1, 2, 0])
_CONJ = np.array([-1.0, -1.0, -1.0, 1.0])
_C2 = np.array([2, 0, 1])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (np.cross is slow for small arrays)."""
    return a.take(_C1, -1) * b.take(_C2, -1) - a.take(_C2, -1) * b.take(_C1, -1)


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) -> rotation matrices (n, 3, 3)."""
    n = q.shape[0]
    return (np.multiply(q[:, :, None], q[:, None, :]).reshape(n, 16) @ _ROTATION).reshape(n, 3, 3)


def _quat_mul_rows(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """q * p for (n, 4) arrays (Hamilton product)."""
    n = q.shape[0]
    return np.multiply(q[:, :, None], p[:, None, :]).reshape(n, 16) @ _PRODUCT


def _solve3(a: np.ndarray, b: np.ndarray, diag: float = 0.0) -> np.ndarray:
    """(a + diag I)^-1 b for a symmetric positive definite 3x3 a, by Cramer's rule in Python
    floats (a LAPACK call costs more than the arithmetic at this size)."""
    return np.array(_solve3_rows(a.tolist(), b.tolist(), diag))


def _solve3_rows(a: list, b: list, diag: float = 0.0) -> list:
    """`_solve3` on Python lists: a (3 rows of 3), b (3,) -> x (3,)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
    a00, a11, a22 = a00 + diag, a11 + diag, a22 + diag
    b0, b1, b2 = b
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return [
        (c00 * b0 + c01 * b1 + c02 * b2) * inv_det,
        (c01 * b0 + c11 * b1 + c12 * b2) * inv_det,
        (c02 * b0 + c12 * b1 + c22 * b2) * inv_det,
    ]


def _needs_clamp(limit: np.ndarray) -> bool:
    """Whether a joint with limits (3, 2) must be clamped after each step: not when it is a pure
    hinge (two fixed axes, the third unlimited) or fully fixed, since the solver never moves a
    fixed axis and a rotation about one free axis stays about that axis."""
    lo, hi = limit[:, 0], limit[:, 1]
    fixed = ~np.isnan(lo) & (lo == hi)
    free = np.isnan(lo) & np.isnan(hi)
    return not (fixed.all() or (fixed.sum() == 2 and free.sum() == 1))


# ----------------------------------------------------------------------------- DLS, small problems
# A chain of a few joints costs less in Python floats than in numpy: the per-iteration work is a
# few hundred flops, and each numpy call costs about as much as ~30 of them. DLSSolver uses the
# functions below when the problem is small (see _SMALL_WORK) and the numpy loop otherwise; both
# follow the same steps (same Jacobian, damping schedule, retraction and stopping rules).

# lambda^2 is multiplied by _LAMBDA2_DOWN after each accepted step, down to _LAMBDA2_FLOOR times
# its start value (damping * reach)^2: near the solution the step becomes nearly Gauss-Newton
# (fast final convergence), while the start value still damps the first steps from singular
# poses such as a straight chain (measured: 6.0 -> 5.8 iterations on bench/bench_ik.py, and
# the worst case of 200 random targets 22 -> 13; other values within +-0.1 iteration)
_LAMBDA2_FLOOR = 1e-2
_LAMBDA2_DOWN = 0.25
_SMALL_WORK = 1500  # m_rows^2 * n_dof (the J J^T flops) up to which the Python kernel is used
_SMALL_SLOTS = 12  # and at most this many touched joints (measured: even at about 12)
_IDENTITY_ROW = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
_IDENTITY_ROW_Q = (*_IDENTITY_ROW, 0.0, 0.0, 0.0, 1.0)  # with the world quaternion


def _matrix_row(m: np.ndarray) -> tuple:
    """4x4 transform -> the 12-tuple (r00, r01, r02, r10, ..., r22, tx, ty, tz) of the kernel."""
    return (*m[:3, :3].reshape(-1).tolist(), *m[:3, 3].tolist())


def _fk_rows(
    qs: list, ts: list, parents: list, scales: list | None, world: list, position_only: frozenset
) -> None:
    """Chain FK in Python floats: world[k] = world[parents[k]] * (ts[k], qs[k], scales[k]) as
    12-tuples (row-major rotation-scale, then translation); world[n:] holds the fixed bases.
    Slots in `position_only` get their origin only (their rotation part is the parent's)."""
    for k, (x, y, z, w), (tx, ty, tz), parent in zip(range(len(qs)), qs, ts, parents, strict=True):
        r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz = world[parent]
        if k in position_only:
            # an effector's origin is all that is read (its rotation: the parent's, unused)
            world[k] = (
                r00, r01, r02, r10, r11, r12, r20, r21, r22,
                px + r00 * tx + r01 * ty + r02 * tz,
                py + r10 * tx + r11 * ty + r12 * tz,
                pz + r20 * tx + r21 * ty + r22 * tz,
            )  # fmt: skip
            continue
        x2, y2, z2 = x + x, y + y, z + z
        xx, yy, zz = x * x2, y * y2, z * z2
        xy, xz, yz = x * y2, x * z2, y * z2
        wx, wy, wz = w * x2, w * y2, w * z2
        l00, l01, l02 = 1.0 - yy - zz, xy - wz, xz + wy
        l10, l11, l12 = xy + wz, 1.0 - xx - zz, yz - wx
        l20, l21, l22 = xz - wy, yz + wx, 1.0 - xx - yy
        if scales is not None:
            sx, sy, sz = scales[k]
            l00, l10, l20 = l00 * sx, l10 * sx, l20 * sx
            l01, l11, l21 = l01 * sy, l11 * sy, l21 * sy
            l02, l12, l22 = l02 * sz, l12 * sz, l22 * sz
        world[k] = (
            r00 * l00 + r01 * l10 + r02 * l20,
            r00 * l01 + r01 * l11 + r02 * l21,
            r00 * l02 + r01 * l12 + r02 * l22,
            r10 * l00 + r11 * l10 + r12 * l20,
            r10 * l01 + r11 * l11 + r12 * l21,
            r10 * l02 + r11 * l12 + r12 * l22,
            r20 * l00 + r21 * l10 + r22 * l20,
            r20 * l01 + r21 * l11 + r22 * l21,
            r20 * l02 + r21 * l12 + r22 * l22,
            px + r00 * tx + r01 * ty + r02 * tz,
            py + r10 * tx + r11 * ty + r12 * tz,
            pz + r20 * tx + r21 * ty + r22 * tz,
        )


def _stepped(q: tuple, move: tuple, half: list) -> tuple:
    """q (h, 1) normalized: one joint's rotation after a step (the Cayley retraction of `solve`).
    move: (axis, dof) for a joint turning about one local axis (0, 1, 2), or (3, dof_x, dof_y,
    dof_z) for any other; half: the half steps of the dofs, a 0 appended (the fixed axes' index)."""
    x, y, z, w = q
    a = move[0]
    if a == 0:  # q (h e_x, 1): the product with one non-zero component, in fewer flops
        h = half[move[1]]
        nx, ny, nz, nw = x + w * h, y + z * h, z - y * h, w - x * h
    elif a == 1:
        h = half[move[1]]
        nx, ny, nz, nw = x - z * h, y + w * h, z + x * h, w - y * h
    elif a == 2:
        h = half[move[1]]
        nx, ny, nz, nw = x + y * h, y - x * h, z + w * h, w - z * h
    else:
        hx, hy, hz = half[move[1]], half[move[2]], half[move[3]]
        nx = w * hx + x + y * hz - z * hy
        ny = w * hy - x * hz + y + z * hx
        nz = w * hz + x * hy - y * hx + z
        nw = w - x * hx - y * hy - z * hz
    n = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    return (nx * n, ny * n, nz * n, nw * n)


def _fk_quat_rows(
    qs: list,
    ts: list,
    parents: list,
    world: list,
    position_only: frozenset,
    half: list | None = None,
    moves: list | None = None,
    ranged: dict | None = None,
) -> list:
    """`_fk_rows` for unit scales, composing quaternions (fewer flops than 3x3 products):
    world[k] is a 16-tuple, the 12 of `_fk_rows` then the world quaternion (x, y, z, w).
    With `half`, first applies a step to each slot's rotation in the same pass (`_stepped`
    with moves[k], None for a slot without dofs, then the clamp ranged[k] = (rest, lo, hi) of
    `_clamp_row`). Returns the rotations used."""
    if half is None:
        moves = [None] * len(qs)
    out = []
    for k, q, (tx, ty, tz), parent, move in zip(
        range(len(qs)), qs, ts, parents, moves, strict=True
    ):
        if move is not None:
            a = move[0]
            if a < 3:  # _stepped for a joint turning about one axis, inlined (a call costs more)
                x, y, z, w = q
                h = half[move[1]]
                if a == 0:
                    x, y, z, w = x + w * h, y + z * h, z - y * h, w - x * h
                elif a == 1:
                    x, y, z, w = x - z * h, y + w * h, z + x * h, w - y * h
                else:
                    x, y, z, w = x + y * h, y - x * h, z + w * h, w - z * h
                n = 1.0 / math.sqrt(x * x + y * y + z * z + w * w)
                q = (x * n, y * n, z * n, w * n)
            else:
                q = _stepped(q, move, half)
            if ranged and k in ranged:
                q = _clamp_row(q, *ranged[k])
        out.append(q)
        r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz, ax, ay, az, aw = world[parent]
        px += r00 * tx + r01 * ty + r02 * tz
        py += r10 * tx + r11 * ty + r12 * tz
        pz += r20 * tx + r21 * ty + r22 * tz
        if k in position_only:
            # an effector's origin is all that is read (its rotation: the parent's, unused)
            world[k] = (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz, ax, ay, az, aw)
            continue
        # the world rotation: parent * local
        x, y, z, w = q
        qx = aw * x + ax * w + ay * z - az * y
        qy = aw * y - ax * z + ay * w + az * x
        qz = aw * z + ax * y - ay * x + az * w
        qw = aw * w - ax * x - ay * y - az * z
        x2, y2, z2 = qx + qx, qy + qy, qz + qz
        xx, yy, zz = qx * x2, qy * y2, qz * z2
        xy, xz, yz = qx * y2, qx * z2, qy * z2
        wx, wy, wz = qw * x2, qw * y2, qw * z2
        world[k] = (
            1.0 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1.0 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1.0 - xx - yy,
            px, py, pz, qx, qy, qz, qw,
        )  # fmt: skip
    return out


def _unit_columns(m: tuple) -> tuple:
    """The rotation part (9-tuple, row-major) of a 12-tuple with its columns normalized (a
    scaled joint's rotation)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m[:9]
    a = 1.0 / math.sqrt(r00 * r00 + r10 * r10 + r20 * r20)
    b = 1.0 / math.sqrt(r01 * r01 + r11 * r11 + r21 * r21)
    c = 1.0 / math.sqrt(r02 * r02 + r12 * r12 + r22 * r22)
    return (r00 * a, r01 * b, r02 * c, r10 * a, r11 * b, r12 * c, r20 * a, r21 * b, r22 * c)


def _rotation_error_row(g: tuple, c: tuple) -> tuple:
    """World rotation vector (3-tuple) taking the rotation c (9-tuple) to g (9-tuple), as
    `_rotation_error` does (which handles the half turn, where the axis is ill-conditioned)."""
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = g
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = c[:9]
    # r = g c^T
    r00 = g00 * c00 + g01 * c01 + g02 * c02
    r11 = g10 * c10 + g11 * c11 + g12 * c12
    r22 = g20 * c20 + g21 * c21 + g22 * c22
    vx = 0.5 * ((g20 * c10 + g21 * c11 + g22 * c12) - (g10 * c20 + g11 * c21 + g12 * c22))
    vy = 0.5 * ((g00 * c20 + g01 * c21 + g02 * c22) - (g20 * c00 + g21 * c01 + g22 * c02))
    vz = 0.5 * ((g10 * c00 + g11 * c01 + g12 * c02) - (g00 * c10 + g01 * c11 + g02 * c12))
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    cos = 0.5 * (r00 + r11 + r22 - 1.0)
    if s < 1e-6 and cos < 0.0:
        goal = np.array(g, dtype=np.float64).reshape(1, 3, 3)
        cur = np.array(c[:9], dtype=np.float64).reshape(1, 3, 3)
        return tuple(_rotation_error(goal, cur)[0].tolist())
    if s <= 1e-12:
        return (vx, vy, vz)
    f = math.atan2(s, cos) / s
    return (vx * f, vy * f, vz * f)


def _clamp_row(q: tuple, rest: tuple, lo: tuple, hi: tuple) -> tuple:
    """`_clamp_rotations` for one rotation in Python floats: q (4-tuple) clamped to the Euler
    XYZ limits lo/hi (3-tuples) relative to rest (4-tuple); q itself when within them."""
    x, y, z, w = _qmul(_conj(rest), q)
    r21 = 2.0 * (y * z + w * x)
    r22 = -x * x - y * y + z * z + w * w
    r20 = 2.0 * (x * z - w * y)
    r10 = 2.0 * (x * y + w * z)
    r00 = x * x - y * y - z * z + w * w
    euler = (math.atan2(r21, r22), math.asin(min(max(-r20, -1.0), 1.0)), math.atan2(r10, r00))
    clipped = tuple(min(max(e, a), b) for e, a, b in zip(euler, lo, hi, strict=True))
    if clipped == euler:
        return q
    hx, hy, hz = (0.5 * c for c in clipped)
    # R = Rz Ry Rx (extrinsic XYZ): q = qz qy qx
    qe = _qmul(
        _qmul((0.0, 0.0, math.sin(hz), math.cos(hz)), (0.0, math.sin(hy), 0.0, math.cos(hy))),
        (math.sin(hx), 0.0, 0.0, math.cos(hx)),
    )
    return _qmul(rest, qe)


def _goal_position(value) -> list:
    """A target position as 3 Python floats."""
    out = value.reshape(-1).tolist() if isinstance(value, np.ndarray) else [float(c) for c in value]
    if len(out) != 3 or not all(map(math.isfinite, out)):
        raise RigError(f"IK: a target position must be 3 finite coordinates, got {out}")
    return out


def _goal_rotation_rows(value) -> tuple:
    """A target rotation (quaternion (x, y, z, w), normalized here) as its row-major rotation
    matrix (9 Python floats), as quat_to_matrix(quat_normalize(q)) (zero: the identity)."""
    c = value.reshape(-1).tolist() if isinstance(value, np.ndarray) else [float(v) for v in value]
    if len(c) != 4 or not all(map(math.isfinite, c)):
        raise RigError(f"IK: a target rotation must be a quaternion (4 finite numbers), got {c}")
    x, y, z, w = c
    n2 = x * x + y * y + z * z + w * w
    if not n2 > 0.0:
        return _IDENTITY_ROW[:9]
    s = 2.0 / n2
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    return (
        1.0 - (yy + zz), xy - wz, xz + wy,
        xy + wz, 1.0 - (xx + zz), yz - wx,
        xz - wy, yz + wx, 1.0 - (xx + yy),
    )  # fmt: skip


def _inside_hinges(q_rows: list, hinges: list) -> bool:
    """Whether the rotations q_rows[slot] (x, y, z, w) of zero-limited hinges have no component
    (to 1e-12) on their fixed axes in delta = conj(rest) q: `solve`'s start test in Python
    floats. hinges: (slot, the coefficient 4-tuples of those components of delta as linear
    forms in q)."""
    for s, forms in hinges:
        x, y, z, w = q_rows[s]
        for cx, cy, cz, cw in forms:
            if abs(cx * x + cy * y + cz * z + cw * w) > 1e-12:
                return False
    return True


def _cholesky_solve(a: list, b: list) -> list:
    """x with a x = b for a symmetric positive definite a (list of rows), in Python floats."""
    m = len(b)
    low = [[0.0] * m for _ in range(m)]
    for i in range(m):
        row_i = low[i]
        for j in range(i + 1):
            row_j = low[j]
            s = a[i][j] - sum(row_i[k] * row_j[k] for k in range(j))
            row_i[j] = math.sqrt(s) if i == j else s / row_j[j]
    y = [0.0] * m
    for i in range(m):
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [0.0] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, m))) / low[i][i]
    return x


class DLSSolver:
    """A damped least squares IK problem laid out once (joints, degrees of freedom, Jacobian
    masks), then solved for any pose and goals with `solve`. `solve_dls` caches one per layout;
    build it yourself to solve the same effectors every frame (the live pipeline's pins).
    Small problems (up to _SMALL_SLOTS touched joints and _SMALL_WORK flops for J J^T, e.g. a
    limb or a 7-joint chain with one or two effectors) run the loop in Python floats, where
    numpy's per-call cost would dominate; larger ones run it over numpy arrays. Both do the
    same steps (tests check they agree).

    targets      the effectors (their position/rotation are the default goals of `solve`)
    chain_length one value for every target or one per target (see the module docstring)
    damping      lambda = damping * the chain's reach (metres): larger is steadier and slower
    max_step     radians: the largest change of one joint axis per iteration
    """

    def __init__(
        self,
        skeleton: Skeleton,
        targets: Sequence[IKTarget] | IKTarget,
        chain_length: int | None | Sequence[int | None] = None,
        locked: Iterable[int | str] = (),
        limits: bool = True,
        damping: float = 0.02,
        max_step: float = 0.5,
    ) -> None:
        if isinstance(targets, IKTarget):
            targets = [targets]
        targets = list(targets)
        if not targets:
            raise RigError("IK: DLSSolver needs at least one target")
        for tg in targets:
            if tg.position is None and tg.rotation is None:
                raise RigError(
                    f"IK: the target on joint {tg.joint!r} has neither position nor rotation"
                )
        nt = len(targets)
        if chain_length is None or isinstance(chain_length, (int, np.integer)):
            lengths = [chain_length] * nt
        else:
            lengths = list(chain_length)
            if len(lengths) != nt:
                raise RigError(f"IK: {len(lengths)} chain lengths for {nt} targets")
        self.skeleton = skeleton
        self.targets = targets
        self.limits = limits
        self.max_step = float(max_step)
        locked_set = _locked_set(skeleton, locked)
        effectors = [_joint_index(skeleton, tg.joint) for tg in targets]
        moving: list[list[int]] = []
        for tg, e, n in zip(targets, effectors, lengths, strict=True):
            chain = _chain_above(skeleton, e, n)
            moving.append([e, *chain] if tg.rotation is not None else chain)
        self.effectors = effectors

        # the touched joints (sorted: parents first) and where each one's parent transform lives
        touched = sorted({*effectors, *(j for c in moving for j in c)})
        joints = np.array(touched, dtype=np.int64)
        slot = {j: k for k, j in enumerate(touched)}
        bases: list[int] = []
        parent_slot = []
        for j in touched:
            p = int(skeleton.parents[j])
            if p in slot:
                parent_slot.append(slot[p])
            else:
                if p not in bases:
                    bases.append(p)
                parent_slot.append(len(touched) + bases.index(p))
        self.joints = joints
        self.parent_slot = parent_slot
        self.bases = bases
        self.scales = skeleton.rest_scales[joints]
        self.unit_scale = bool(np.all(self.scales == 1.0))

        # degrees of freedom: (joint, axis); an axis whose limits are min == max is fixed
        active = sorted({j for c in moving for j in c} - locked_set)
        has_limits = skeleton.has_limits[active].tolist() if limits else [False] * len(active)
        act_limits = skeleton.limits[active].tolist()
        lim_of = dict(zip(active, act_limits, strict=True))
        dof_joint, dof_axis = [], []
        limited, ranged = [], []
        for j, lim_j, limited_j in zip(active, act_limits, has_limits, strict=True):
            fixed = [limited_j and lo == hi for lo, hi in lim_j]  # NaN == NaN is False
            dof_axis.extend(a for a in range(3) if not fixed[a])
            dof_joint.extend(j for a in range(3) if not fixed[a])
            if limited_j:
                limited.append(j)
                free = [math.isnan(lo) and math.isnan(hi) for lo, hi in lim_j]
                # a pure hinge (or a fixed joint) never leaves its limits: no clamp per step
                if not (all(fixed) or (sum(fixed) == 2 and sum(free) == 1)):
                    ranged.append(j)
        self.n_dof = len(dof_joint)
        self.active_slot = np.array([slot[j] for j in active], dtype=np.int64)
        act_pos = {j: k for k, j in enumerate(active)}
        self.dof_act = np.array([act_pos[j] for j in dof_joint], dtype=np.int64)
        self.dof_slot = np.array([slot[j] for j in dof_joint], dtype=np.int64)
        self.dof_axis = np.array(dof_axis, dtype=np.int64)

        self.pos_t = [i for i, tg in enumerate(targets) if tg.position is not None]
        self.rot_t = [i for i, tg in enumerate(targets) if tg.rotation is not None]
        chain_sets = [set(c) for c in moving]
        influence = np.array([[dj in cs for dj in dof_joint] for cs in chain_sets], dtype=bool)
        influence = influence.reshape(nt, self.n_dof)
        self.pos_mask = influence[self.pos_t][:, :, None].astype(np.float64)
        self.rot_mask = influence[self.rot_t][:, :, None].astype(np.float64)
        self.pos_slot = np.array([slot[effectors[i]] for i in self.pos_t], dtype=np.int64)
        self.rot_slot = np.array([slot[effectors[i]] for i in self.rot_t], dtype=np.int64)
        pos_w = np.array([targets[i].weight for i in self.pos_t], dtype=np.float64)
        rot_w = np.array(
            [targets[i].weight * targets[i].rotation_weight for i in self.rot_t], dtype=np.float64
        )
        self.pos_w2 = pos_w**2
        self.rot_w2 = rot_w**2
        self.row_w = np.concatenate([np.repeat(pos_w, 3), np.repeat(rot_w, 3)])
        self.m_rows = self.row_w.size
        self.weighted = bool(np.any(self.row_w != 1.0))
        self.single_pos = nt == 1 and not self.rot_t and bool(influence.all())

        # limits: every limited active joint is projected once at the start; joints with a real
        # range (not only fixed axes) after every step
        limited = np.array(limited, dtype=np.int64)
        self.limited = limited
        self.limited_slot = np.array([slot[int(j)] for j in limited], dtype=np.int64)
        self.ranged_slot = np.array([slot[int(j)] for j in ranged], dtype=np.int64)
        self.lim_lo, self.lim_hi = _limit_arrays(skeleton, np.asarray(limited, dtype=np.int64))
        self.lim_rest = skeleton.rest_rotations[np.asarray(limited, dtype=np.int64)]
        ranged_pos = np.array([limited.tolist().index(j) for j in ranged], dtype=np.int64)
        # the start pose is projected into the limits: zero-hinges by a cheap test first
        zero_hinges = [
            k
            for k, j in enumerate(limited.tolist())
            if j not in ranged
            and all(
                (lo == hi == 0.0) or (math.isnan(lo) and math.isnan(hi)) for lo, hi in lim_of[j]
            )
        ]
        others = [k for k in range(limited.size) if k not in zero_hinges]
        zh = np.array(zero_hinges, dtype=np.int64)
        ot = np.array(others, dtype=np.int64)
        self.hinge_slot = self.limited_slot[zh]
        self.hinge_rest = self.lim_rest[zh]
        self.hinge_rest_conj = self.hinge_rest * _CONJ
        self.hinge_lo, self.hinge_hi = self.lim_lo[zh], self.lim_hi[zh]
        self.hinge_fixed_flat = np.array(
            [
                4 * k + a
                for k, j in enumerate(limited[zh].tolist())
                for a in range(3)
                if lim_of[j][a][0] == 0.0
            ],
            dtype=np.int64,
        )
        self.other_limited_slot = self.limited_slot[ot]
        self.other_rest = self.lim_rest[ot]
        self.other_lo, self.other_hi = self.lim_lo[ot], self.lim_hi[ot]
        self.ranged_lo = self.lim_lo[ranged_pos]
        self.ranged_hi = self.lim_hi[ranged_pos]
        self.ranged_rest = self.lim_rest[ranged_pos]

        bone = skeleton.bone_lengths
        reach = 0.0
        for e, c in zip(effectors, moving, strict=True):
            path = [e, *[j for j in c if j != e]]
            reach = max(reach, float(bone[path[:-1]].sum()))
        self.lam2 = (damping * max(reach, 1e-3)) ** 2

        n_p = len(joints)
        self._moving_bases = any(b >= 0 for b in bases)
        self._n_active = len(active)
        self._buffers = False  # the numpy loop's scratch buffers: built on its first use

        # the layout of the Python-float kernel (small problems: see _SMALL_WORK)
        self._small = n_p <= _SMALL_SLOTS and self.m_rows**2 * max(self.n_dof, 1) <= _SMALL_WORK
        self._k_parent = [int(p) for p in parent_slot]
        self._k_scales = None if self.unit_scale else [tuple(r) for r in self.scales.tolist()]
        self._k_dofs = list(zip(self.dof_slot.tolist(), self.dof_axis.tolist(), strict=True))
        fixed_flat = set(self.hinge_fixed_flat.tolist())
        self._k_hinges = []
        for k, (s, (x, y, z, w)) in enumerate(
            zip(self.hinge_slot.tolist(), self.hinge_rest.tolist(), strict=True)
        ):
            # (a q)_x, _y, _z for a = conj(rest) = (ax, ay, az, aw), as forms in (qx, qy, qz, qw)
            ax, ay, az, aw = -x, -y, -z, w
            forms = ((aw, -az, ay, ax), (az, aw, -ax, ay), (-ay, ax, aw, az))
            self._k_hinges.append((s, [forms[a] for a in range(3) if 4 * k + a in fixed_flat]))
        self._k_rest_t = skeleton.rest_translations[joints].tolist()
        # quaternion FK needs pure rotations all the way from the root (bases included)
        self._k_quat_fk = bool(np.all(skeleton.rest_scales == 1.0))
        joints_list = joints.tolist()
        self._joint_index = (
            slice(joints_list[0], joints_list[-1] + 1)
            if joints_list == list(range(joints_list[0], joints_list[-1] + 1))
            else joints
        )
        # slots whose rotation nothing reads: no dof, no child slot, no rotation target
        read_rotation = {*self.dof_slot.tolist(), *parent_slot, *self.rot_slot.tolist()}
        self._k_position_only = frozenset(set(range(n_p)) - read_rotation)
        # per active joint: its slot and the step index of its x, y, z axis (n_dof for a fixed
        # axis: the kernel appends a zero there)
        dof_index = {(j, a): d for d, (j, a) in enumerate(zip(dof_joint, dof_axis, strict=True))}
        # per slot: how a step moves its rotation (see _stepped), None without dofs
        self._k_moves: list[tuple | None] = [None] * n_p
        for j in active:
            axes_j = [dof_index.get((j, a), self.n_dof) for a in range(3)]
            free = [a for a in range(3) if axes_j[a] < self.n_dof]
            if len(free) == 1:  # about one local axis
                self._k_moves[slot[j]] = (free[0], axes_j[free[0]])
            else:
                self._k_moves[slot[j]] = (3, *axes_j)
        self._k_pos = [
            (slot[effectors[i]], float(pos_w[k]), np.flatnonzero(influence[i]).tolist())
            for k, i in enumerate(self.pos_t)
        ]
        self._k_rot = [
            (slot[effectors[i]], float(rot_w[k]), np.flatnonzero(influence[i]).tolist())
            for k, i in enumerate(self.rot_t)
        ]
        self._k_ranged = {
            slot[j]: (tuple(rest), tuple(lo), tuple(hi))
            for j, rest, lo, hi in zip(
                ranged,
                self.ranged_rest.tolist(),
                self.ranged_lo.tolist(),
                self.ranged_hi.tolist(),
                strict=True,
            )
        }

    def _build_buffers(self) -> None:
        """The numpy loop's layout and scratch buffers (so a solver must not be shared between
        threads; solve_dls's cache hands each solver to one call at a time)."""
        n_p, bases, parent_slot = len(self.joints), self.bases, self.parent_slot
        self._world = np.empty((n_p + len(bases), 4, 4))
        self._world[n_p:] = np.eye(4)  # a base -1 is the model space
        self._local = np.zeros((n_p, 4, 4))
        self._local[:, 3, 3] = 1.0
        self._fk_views = [
            (self._world[k], self._world[p], self._local[k]) for k, p in enumerate(parent_slot)
        ]
        self._world_flat = self._world.reshape(-1)  # a view: the same memory
        row3 = np.arange(3)
        self._ao_index = np.stack(
            [
                (16 * self.dof_slot[:, None] + 4 * row3[None, :] + self.dof_axis[:, None]),
                (16 * self.dof_slot[:, None] + 4 * row3[None, :] + 3),
            ]
        )  # (2, n_dof, 3): flat indices of world[slot, :3, axis] and world[slot, :3, 3]
        self._pe_view = self._world[int(self.pos_slot[0]), :3, 3] if self.pos_slot.size else None
        self._dquat = np.zeros((self._n_active, 4))
        self._dquat[:, 3] = 1.0
        self.full_dofs = self.n_dof == 3 * self._n_active
        # contiguous slots: slices instead of fancy indexing in the loop
        act_slot = self.active_slot
        if act_slot.size and np.array_equal(act_slot, np.arange(act_slot[0], act_slot[-1] + 1)):
            self.active_slot = slice(int(act_slot[0]), int(act_slot[-1]) + 1)

        self._buffers = True

    def _base_worlds(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Model-space transforms (B, 4, 4) of the fixed parents of the chain roots."""
        sk = self.skeleton
        out = np.empty((len(self.bases), 4, 4))
        for b, j in enumerate(self.bases):
            path = sk.chain(j) if j >= 0 else []
            m = np.eye(4)
            if path:
                path = path[::-1]
                local = trs_to_matrix(t[path], q[path], sk.rest_scales[path])
                for k in range(len(path)):
                    m = m @ local[k]
            out[b] = m
        return out

    def _small_step(self, world: list, e_pos: list, e_rot: list, lam2: float) -> list:
        """The damped least squares step (n_dof floats) of the Python kernel for any targets:
        J^T (J J^T + lambda^2 I)^-1 e with the rows of J and e scaled by the target weights."""
        dofs, scales, n_dof = self._k_dofs, self._k_scales, self.n_dof
        # the dofs' world axes and origins
        geo = []
        for s, a in dofs:
            m = world[s]
            if scales is None:
                geo.append((m[a], m[3 + a], m[6 + a], m[9], m[10], m[11]))
            else:
                r = _unit_columns(m)
                geo.append((r[a], r[3 + a], r[6 + a], m[9], m[10], m[11]))
        rows, err = [], []
        for (s, wgt, infl), (ex, ey, ez) in zip(self._k_pos, e_pos, strict=True):
            m = world[s]
            px, py, pz = m[9], m[10], m[11]
            rx, ry, rz = [0.0] * n_dof, [0.0] * n_dof, [0.0] * n_dof
            for d in infl:
                ax, ay, az, ox, oy, oz = geo[d]
                lx, ly, lz = px - ox, py - oy, pz - oz
                rx[d] = wgt * (ay * lz - az * ly)
                ry[d] = wgt * (az * lx - ax * lz)
                rz[d] = wgt * (ax * ly - ay * lx)
            rows += (rx, ry, rz)
            err += (wgt * ex, wgt * ey, wgt * ez)
        for (_, wgt, infl), (ex, ey, ez) in zip(self._k_rot, e_rot, strict=True):
            rx, ry, rz = [0.0] * n_dof, [0.0] * n_dof, [0.0] * n_dof
            for d in infl:
                ax, ay, az = geo[d][:3]
                rx[d], ry[d], rz[d] = wgt * ax, wgt * ay, wgt * az
            rows += (rx, ry, rz)
            err += (wgt * ex, wgt * ey, wgt * ez)
        # step = J^T (J J^T + lambda^2 I)^-1 e
        jjt = [[sum(map(operator.mul, ri, rj)) for rj in rows] for ri in rows]
        for i, row in enumerate(jjt):
            row[i] += lam2
        if len(err) == 3:
            y = _solve3_rows(jjt, err)
        else:
            y = _cholesky_solve(jjt, err)
        step = [sum(map(operator.mul, col, y)) for col in zip(*rows, strict=True)]
        return step

    def _solve_small_pose(
        self,
        q: np.ndarray,
        t: np.ndarray,
        rest_translations: bool,
        goals: list,
        iterations: int,
        tolerance: float,
        rotation_tolerance: float,
    ) -> IKResult:
        """`solve` for small problems after the checks: goals and the start pose as Python
        floats (projected into the limits), `_solve_small`, the result."""
        pos_goal = [_goal_position(goals[i].position) for i in self.pos_t]
        rot_goal = [_goal_rotation_rows(goals[i].rotation) for i in self.rot_t]
        q_rows = q[self._joint_index].tolist()
        q_p = None  # an array copy, only when a clamp is needed
        if self._k_hinges and not _inside_hinges(q_rows, self._k_hinges):
            # pure hinges with their fixed axes at 0 are inside the limits iff the rotation
            # from rest has no component on the fixed axes (cheaper than Euler angles)
            q_p = np.array(q_rows)
            q_p[self.hinge_slot] = _clamp_rotations(
                q_p[self.hinge_slot], self.hinge_rest, self.hinge_lo, self.hinge_hi
            )
        if self.other_limited_slot.size:
            q_p = np.array(q_rows) if q_p is None else q_p
            q_p[self.other_limited_slot] = _clamp_rotations(
                q_p[self.other_limited_slot], self.other_rest, self.other_lo, self.other_hi
            )
        if q_p is not None:
            q_rows = q_p.tolist()
        if self._moving_bases:
            base_worlds = self._base_worlds(q, t)
            bases = [_matrix_row(m) for m in base_worlds]
            if self._k_quat_fk:
                base_q = quat_from_matrix(base_worlds[:, :3, :3]).tolist()
                bases = [(*m, *bq) for m, bq in zip(bases, base_q, strict=True)]
        else:
            bases = [_IDENTITY_ROW_Q if self._k_quat_fk else _IDENTITY_ROW] * len(self.bases)
        best_q, it, (perr, rerr) = self._solve_small(
            q_rows,
            self._k_rest_t if rest_translations else t[self.joints].tolist(),
            bases,
            pos_goal,
            rot_goal,
            iterations,
            tolerance,
            rotation_tolerance,
        )
        out = q.copy()
        out[self._joint_index] = best_q
        converged = bool(perr <= tolerance and rerr <= rotation_tolerance)
        return IKResult(out, perr, it, converged, rerr)

    def _solve_small(
        self,
        q_rows: list,
        ts: list,
        bases: list,
        pos_goal: list,
        rot_goal: list,
        iterations: int,
        tolerance: float,
        rotation_tolerance: float,
    ) -> tuple[list, int, tuple[float, float]]:
        """The loop of `solve` in Python floats (small problems). q_rows (P lists of 4): the
        touched joints' start rotations (inside the limits); ts (P lists of 3): their
        translations; bases: the fixed parents' transforms (rows as `_fk_rows` writes them);
        pos_goal (3-lists); rot_goal (row-major 9-tuples). Returns (the best rotations (P
        4-tuples), iterations, (position error, rotation error))."""
        qs = [tuple(r) for r in q_rows]
        parents, scales, position_only = self._k_parent, self._k_scales, self._k_position_only
        dofs, moves, ranged = self._k_dofs, self._k_moves, self._k_ranged
        pos_t, rot_t = self._k_pos, self._k_rot
        n_dof, max_step, single = self.n_dof, self.max_step, self.single_pos
        lam2, lam2_min = self.lam2, self.lam2 * _LAMBDA2_FLOOR
        quat_fk = self._k_quat_fk
        world = [_IDENTITY_ROW_Q if quat_fk else _IDENTITY_ROW] * len(qs) + bases
        best_q = qs
        best_score = math.inf
        best = (math.inf, math.inf)
        rejected = stall = it = 0
        reverted = False
        half = None  # the step to apply before the next FK
        while True:
            if quat_fk:
                qs = _fk_quat_rows(qs, ts, parents, world, position_only, half, moves, ranged)
            else:
                if half is not None:
                    qs = [
                        q if m is None else _stepped(q, m, half)
                        for q, m in zip(qs, moves, strict=True)
                    ]
                    for s, args in ranged.items():
                        qs[s] = _clamp_row(qs[s], *args)
                _fk_rows(qs, ts, parents, scales, world, position_only)
            half = None
            # score: the weighted sum of squares the steps minimise; perr/rerr: worst target
            score = perr2 = rerr2 = 0.0
            e_pos = []
            if single:
                m = world[pos_t[0][0]]
                gx, gy, gz = pos_goal[0]
                ex, ey, ez = gx - m[9], gy - m[10], gz - m[11]
                score = perr2 = ex * ex + ey * ey + ez * ez
                e_pos.append((ex, ey, ez))
            else:
                for (s, wgt, _), (gx, gy, gz) in zip(pos_t, pos_goal, strict=True):
                    m = world[s]
                    ex, ey, ez = gx - m[9], gy - m[10], gz - m[11]
                    sq = ex * ex + ey * ey + ez * ez
                    perr2 = max(perr2, sq)
                    score += wgt * wgt * sq
                    e_pos.append((ex, ey, ez))
            e_rot = []
            for (s, wgt, _), g in zip(rot_t, rot_goal, strict=True):
                m = world[s]
                ex, ey, ez = _rotation_error_row(g, m if scales is None else _unit_columns(m))
                sq = ex * ex + ey * ey + ez * ez
                rerr2 = max(rerr2, sq)
                score += wgt * wgt * sq
                e_rot.append((ex, ey, ez))
            perr, rerr = math.sqrt(perr2), math.sqrt(rerr2)
            if reverted:
                reverted = False  # back at the best pose: take a new, more damped step
            elif score < best_score:
                # accepted: trust the linear model a little more (Levenberg-Marquardt)
                gain = (
                    math.sqrt(best_score) - math.sqrt(score) if best_score < math.inf else math.inf
                )
                stall = stall + 1 if gain < 1e-3 * tolerance else 0
                best_score, best, best_q = score, (perr, rerr), qs
                lam2 = max(lam2 * _LAMBDA2_DOWN, lam2_min)
                rejected = 0
            else:
                # the step overshot: back to the best pose, damp harder, try again
                rejected += 1
                if rejected >= 8 or it >= iterations:
                    break
                qs = best_q
                lam2 *= 16.0  # lambda x 4
                reverted = True
                continue
            if (perr <= tolerance and rerr <= rotation_tolerance) or it >= iterations:
                break
            if stall >= 4 or n_dof == 0:
                break
            it += 1
            if single:
                # one position target moving every dof (the common case): J^T built as
                # columns, J J^T accumulated on the way, a 3x3 solve
                s, wgt, _ = pos_t[0]
                ex, ey, ez = e_pos[0]
                m = world[s]
                px, py, pz = m[9], m[10], m[11]
                cols = []
                a00 = a01 = a02 = a11 = a12 = a22 = 0.0
                for s, a in dofs:
                    m = world[s]
                    if scales is None:
                        ax, ay, az = m[a], m[3 + a], m[6 + a]
                    else:
                        r = _unit_columns(m)
                        ax, ay, az = r[a], r[3 + a], r[6 + a]
                    lx, ly, lz = px - m[9], py - m[10], pz - m[11]
                    cx = ay * lz - az * ly
                    cy = az * lx - ax * lz
                    cz = ax * ly - ay * lx
                    cols.append((cx, cy, cz))
                    a00 += cx * cx
                    a01 += cx * cy
                    a02 += cx * cz
                    a11 += cy * cy
                    a12 += cy * cz
                    a22 += cz * cz
                if wgt != 1.0:  # the weight scales J and e: w^2 J J^T, w e, step w J^T y
                    w2 = wgt * wgt
                    a00, a01, a02, a11, a12, a22 = (
                        w2 * a00, w2 * a01, w2 * a02, w2 * a11, w2 * a12, w2 * a22
                    )  # fmt: skip
                    ex, ey, ez = wgt * ex, wgt * ey, wgt * ez
                # (J J^T + lambda^2 I) y = e by Cramer's rule (as _solve3_rows, inlined)
                a00, a11, a22 = a00 + lam2, a11 + lam2, a22 + lam2
                c00 = a11 * a22 - a12 * a12
                c01 = a02 * a12 - a01 * a22
                c02 = a01 * a12 - a02 * a11
                c11 = a00 * a22 - a02 * a02
                c12 = a01 * a02 - a00 * a12
                c22 = a00 * a11 - a01 * a01
                inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
                y0 = (c00 * ex + c01 * ey + c02 * ez) * inv_det
                y1 = (c01 * ex + c11 * ey + c12 * ez) * inv_det
                y2 = (c02 * ex + c12 * ey + c22 * ez) * inv_det
                if wgt != 1.0:
                    y0, y1, y2 = wgt * y0, wgt * y1, wgt * y2
                step = [cx * y0 + cy * y1 + cz * y2 for cx, cy, cz in cols]
            else:
                step = self._small_step(world, e_pos, e_rot, lam2)
            biggest = max(map(abs, step))
            if biggest > max_step:
                f = max_step / biggest
                step = [v * f for v in step]
            # q <- q (omega / 2, 1) normalized (see solve), applied with the next FK
            half = [0.5 * v for v in step]
            half.append(0.0)  # the index of a fixed axis
        return best_q, it, best

    def solve(
        self,
        local_rotations,
        local_translations=None,
        targets: Sequence[IKTarget] | None = None,
        iterations: int = 100,
        tolerance: float = 1e-4,
        rotation_tolerance: float = 1e-3,
    ) -> IKResult:
        """Solve from the pose (local_rotations (J, 4), local_translations (J, 3) or None) toward
        the goals of `targets` (same joints and kinds as at construction; default: those)."""
        q, t = _pose(self.skeleton, local_rotations, local_translations, copy=False)
        goals = self.targets if targets is None else list(targets)
        if len(goals) != len(self.targets) or any(
            (g.position is None) != (s.position is None)
            or (g.rotation is None) != (s.rotation is None)
            for g, s in zip(goals, self.targets, strict=True)
        ):
            raise RigError("IK: solve() targets must match the solver's targets (joints and kinds)")
        if self._small:
            return self._solve_small_pose(
                q, t, local_translations is None, goals, iterations, tolerance, rotation_tolerance
            )
        pos_goal = np.array([_goal_position(goals[i].position) for i in self.pos_t]).reshape(-1, 3)
        rot_goal = None
        if self.rot_t:
            rot_goal = np.array([_goal_rotation_rows(goals[i].rotation) for i in self.rot_t])
            rot_goal = rot_goal.reshape(-1, 3, 3)
        n_p = len(self.joints)
        q_p = q[self.joints]
        if self.hinge_slot.size:
            # pure hinges with their fixed axes at 0: inside the limits iff the rotation from
            # rest has no component on the fixed axes (cheaper than Euler angles)
            delta = _quat_mul_rows(self.hinge_rest_conj, q_p[self.hinge_slot])
            if np.abs(delta.reshape(-1).take(self.hinge_fixed_flat)).max() > 1e-12:
                q_p[self.hinge_slot] = _clamp_rotations(
                    q_p[self.hinge_slot], self.hinge_rest, self.hinge_lo, self.hinge_hi
                )
        if self.other_limited_slot.size:
            q_p[self.other_limited_slot] = _clamp_rotations(
                q_p[self.other_limited_slot], self.other_rest, self.other_lo, self.other_hi
            )
        if not self._buffers:
            self._build_buffers()
        world, local, fk_views = self._world, self._local, self._fk_views
        if self._moving_bases:
            world[n_p:] = self._base_worlds(q, t)
        local[:, :3, 3] = t[self.joints]
        pos_slot, rot_slot = self.pos_slot, self.rot_slot
        dof_axis, dof_act = self.dof_axis, self.dof_act
        act_slot, ranged_slot = self.active_slot, self.ranged_slot
        row_w, lam2, m_rows = self.row_w, self.lam2, self.m_rows
        lam2_min = lam2 * _LAMBDA2_FLOOR
        rejected = 0
        reverted = False
        has_pos, has_rot = bool(self.pos_t), bool(self.rot_t)
        single_pos = self.single_pos
        weighted = self.weighted
        dquat = self._dquat
        dquat[:, :3] = 0.0
        half_omega = dquat[:, :3]
        full_dofs = self.full_dofs
        world_flat, ao_index = self._world_flat, self._ao_index
        pe_view = self._pe_view
        goal0 = pos_goal[0] if single_pos else None

        best_q = q_p.copy()
        best_score = np.inf
        best = (np.inf, np.inf)
        stall = 0
        it = 0
        while True:
            # chain forward kinematics of the touched joints
            rot = _quat_matrices(q_p)
            local[:, :3, :3] = rot if self.unit_scale else rot * self.scales[:, None, :]
            for wk, wp, lk in fk_views:
                np.matmul(wp, lk, out=wk)
            # score: the weighted sum of squares the steps minimise; perr/rerr: worst target
            if single_pos:
                err = goal0 - pe_view
                score = err @ err
                perr = math.sqrt(score)
            elif has_pos:
                pe = world[pos_slot, :3, 3]
                e_pos = pos_goal - pe
                sq = np.einsum("ij,ij->i", e_pos, e_pos)
                perr = math.sqrt(sq.max())
                score = float(sq @ self.pos_w2)
            else:
                perr = score = 0.0
                e_pos = pos_goal  # (0, 3)
            if has_rot:
                cur = world[rot_slot, :3, :3]
                if not self.unit_scale:  # the rotation of a scaled joint: unit columns
                    cur = cur / np.linalg.norm(cur, axis=-2, keepdims=True)
                e_rot = _rotation_error(rot_goal, cur)
                sq = np.einsum("ij,ij->i", e_rot, e_rot)
                rerr = math.sqrt(sq.max())
                score += float(sq @ self.rot_w2)
            else:
                rerr = 0.0
            if reverted:
                reverted = False  # back at the best pose: take a new, more damped step
            elif score < best_score:
                # accepted: trust the linear model a little more (Levenberg-Marquardt)
                # progress counts in metres: the change of the root of the score
                gain = math.sqrt(best_score) - math.sqrt(score) if best_score < np.inf else np.inf
                stall = stall + 1 if gain < 1e-3 * tolerance else 0
                best_score, best = score, (perr, rerr)
                best_q[:] = q_p
                lam2 = max(lam2 * _LAMBDA2_DOWN, lam2_min)
                rejected = 0
            else:
                # the step overshot: back to the best pose, damp harder, try again
                rejected += 1
                if rejected >= 8 or it >= iterations:
                    break
                q_p[:] = best_q
                lam2 *= 16.0  # lambda x 4
                reverted = True
                continue
            if (perr <= tolerance and rerr <= rotation_tolerance) or it >= iterations:
                break
            if stall >= 4 or self.n_dof == 0:
                break
            it += 1
            # Jacobian (m, n_dof): rows = effector coordinates, columns = (joint, axis)
            # axes (n, 3) and origins (n, 3) of the dofs in one gather from the world buffer
            axes_origins = world_flat.take(ao_index)
            axes, origins = axes_origins[0], axes_origins[1]
            if not self.unit_scale:
                axes = axes / np.sqrt(np.sum(axes * axes, axis=1, keepdims=True))
            if single_pos:
                # one position target moving every dof: the common case, without masks
                jac = _cross(axes, pe_view - origins).T
            else:
                blocks = []
                if has_pos:
                    lever = pe[:, None, :] - origins[None, :, :]
                    blocks.append(_cross(axes[None, :, :], lever) * self.pos_mask)
                if has_rot:
                    blocks.append(axes[None, :, :] * self.rot_mask)
                    err = np.concatenate([e_pos.reshape(-1), e_rot.reshape(-1)])
                else:
                    err = e_pos.reshape(-1)
                jac = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=0)
                jac = jac.transpose(0, 2, 1).reshape(m_rows, -1)
            if weighted:
                jac = jac * row_w[:, None]
                err = err * row_w
            jjt = jac @ jac.T
            if m_rows == 3:
                step = jac.T @ _solve3(jjt, err, lam2)
            else:
                jjt.flat[:: m_rows + 1] += lam2
                step = jac.T @ np.linalg.solve(jjt, err)
            biggest = np.abs(step).max()
            if biggest > self.max_step:
                step *= self.max_step / biggest
            # update q <- q * (omega / 2, 1), normalized: the Cayley retraction of the rotation
            # by omega (same direction, angle 2 atan(|omega| / 2)); cheaper than exp and exact
            # in the limit the solver converges in
            if full_dofs:
                np.multiply(step.reshape(-1, 3), 0.5, out=half_omega)
            else:
                half_omega[dof_act, dof_axis] = 0.5 * step
            q_act = _quat_mul_rows(q_p[act_slot], dquat)
            q_p[act_slot] = q_act / np.sqrt(np.einsum("ij,ij->i", q_act, q_act))[:, None]
            if ranged_slot.size:
                q_p[ranged_slot] = _clamp_rotations(
                    q_p[ranged_slot], self.ranged_rest, self.ranged_lo, self.ranged_hi
                )
        out = q.copy()
        out[self.joints] = best_q
        perr, rerr = best
        return IKResult(out, perr, it, bool(perr <= tolerance and rerr <= rotation_tolerance), rerr)


def solve_dls(
    skeleton: Skeleton,
    local_rotations,
    local_translations=None,
    targets: Sequence[IKTarget] | IKTarget = (),
    chain_length: int | None | Sequence[int | None] = None,
    damping: float = 0.02,
    iterations: int = 100,
    tolerance: float = 1e-4,
    rotation_tolerance: float = 1e-3,
    locked: Iterable[int | str] = (),
    limits: bool = True,
    max_step: float = 0.5,
) -> IKResult:
    """Damped least squares (Levenberg-Marquardt style) IK with several effectors.

    Each free joint has up to 3 rotational degrees of freedom about its own axes (an axis whose
    limits are min == max is left out, so limits can make a hinge). Per iteration: a chain FK of
    the touched joints, the Jacobian built with numpy (d position / d angle = axis x (effector -
    joint), d orientation / d angle = axis, rows scaled by the target weights), the step
    J^T (J J^T + lambda^2 I)^-1 e with lambda = damping * the chain's reach (metres), at most
    `max_step` radians per axis, applied as q <- q (omega / 2, 1) normalized, then the limits.
    A step that increases the weighted error is undone and lambda raised (x4 per step; halved
    after a good one, down to a tenth of its start, so the last steps are nearly Gauss-Newton).
    chain_length: one value for every target or one per target.
    Stops when every target is within tolerance (metres) and rotation_tolerance (radians), when
    the error stops improving (unreachable targets end stretched toward them), or after
    `iterations` steps. Returns the best pose seen; `error` is the worst target's distance.
    Joints the solve does not move come back bit for bit (input rows that are not unit
    quaternions are normalized). The prepared DLSSolver is cached (per skeleton object, effector
    joints and kinds, weights, chain_length, locked, limits, damping and max_step), so repeated
    calls with new goals skip the setup; building a DLSSolver yourself does the same explicitly."""
    if isinstance(targets, IKTarget):
        targets = [targets]
    if not targets:
        q, _ = _pose(skeleton, local_rotations, local_translations)
        return IKResult(q, 0.0, 0, True, 0.0)
    targets = list(targets)
    locked = tuple(locked)
    try:
        key = (
            id(skeleton),
            tuple(
                (tg.joint, tg.position is None, tg.rotation is None, tg.weight, tg.rotation_weight)
                for tg in targets
            ),
            chain_length
            if chain_length is None or isinstance(chain_length, (int, np.integer))
            else tuple(chain_length),
            locked,
            bool(limits),
            float(damping),
            float(max_step),
        )
        hash(key)
    except TypeError:  # an unhashable joint or lock value: no caching
        key = None
    # taken out of the cache while in use: a solver's scratch buffers serve one solve at a time
    solver = None
    if key is not None:
        with _SOLVER_CACHE_LOCK:
            solver = _SOLVER_CACHE.pop(key, None)
    if solver is None or solver.skeleton is not skeleton:
        solver = DLSSolver(skeleton, targets, chain_length, locked, limits, damping, max_step)
    result = solver.solve(
        local_rotations, local_translations, targets, iterations, tolerance, rotation_tolerance
    )
    if key is not None:
        with _SOLVER_CACHE_LOCK:
            _SOLVER_CACHE[key] = solver  # most recently used last
            while len(_SOLVER_CACHE) > _SOLVER_CACHE_SIZE:
                del _SOLVER_CACHE[next(iter(_SOLVER_CACHE))]
    return result


# solve_dls's prepared solvers, keyed by (id(skeleton), the targets' joints, kinds and weights,
# chain_length, locked, limits, damping, max_step); each holds its skeleton, so an id in the
# cache cannot be reused by another skeleton. Least recently used entries go first.
_SOLVER_CACHE: dict[tuple, DLSSolver] = {}
_SOLVER_CACHE_SIZE = 64
_SOLVER_CACHE_LOCK = threading.Lock()


# ----------------------------------------------------------------------------- CCD


def _qmul(a: tuple, b: tuple) -> tuple:
    """Hamilton product of two quaternions given as Python float tuples (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _qrot(q: tuple, v: tuple) -> tuple:
    """Rotate the 3-vector v by the unit quaternion q (Python floats)."""
    x, y, z, w = q
    vx, vy, vz = v
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    ex, ey, ez = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2.0 * (w * cx + ex), vy + 2.0 * (w * cy + ey), vz + 2.0 * (w * cz + ez))


def _qbetween(u: tuple, v: tuple) -> tuple:
    """The shortest rotation taking direction u to direction v (Python floats)."""
    ux, uy, uz = u
    vx, vy, vz = v
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    nv = math.sqrt(vx * vx + vy * vy + vz * vz)
    w = nu * nv + ux * vx + uy * vy + uz * vz
    if w < 1e-9 * nu * nv:  # opposite: a half turn about any perpendicular axis
        return tuple(quat_between(np.array(u), np.array(v)).tolist())
    x, y, z = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


def _qhinge(axis: tuple, u: tuple, v: tuple) -> tuple:
    """The rotation about unit `axis` turning u's projection onto v's (Python floats)."""
    ax, ay, az = axis
    du = u[0] * ax + u[1] * ay + u[2] * az
    dv = v[0] * ax + v[1] * ay + v[2] * az
    px, py, pz = u[0] - du * ax, u[1] - du * ay, u[2] - du * az
    rx, ry, rz = v[0] - dv * ax, v[1] - dv * ay, v[2] - dv * az
    cross = (py * rz - pz * ry) * ax + (pz * rx - px * rz) * ay + (px * ry - py * rx) * az
    half = 0.5 * math.atan2(cross, px * rx + py * ry + pz * rz)
    s = math.sin(half)
    return (ax * s, ay * s, az * s, math.cos(half))


def _conj(q: tuple) -> tuple:
    return (-q[0], -q[1], -q[2], q[3])


def solve_ccd(
    skeleton: Skeleton,
    local_rotations,
    local_translations=None,
    target: IKTarget | None = None,
    chain_length: int | None = None,
    iterations: int = 64,
    tolerance: float = 1e-4,
    locked: Iterable[int | str] = (),
    limits: bool = True,
) -> IKResult:
    """Cyclic coordinate descent: each pass walks the chain from the joint nearest the effector
    to the chain root, turning each joint so the effector points at the target (a hinge -- two
    axes fixed by equal limits -- turns about its axis only; other limited joints are clamped).
    A rotation target is met by the effector joint itself after each pass. Stops within
    `tolerance` metres, when a pass no longer improves the error, or after `iterations`
    passes. One chain FK per pass: a joint's rotation moves the effector but no joint above it."""
    if target is None:
        raise RigError("IK: solve_ccd needs a target")
    q, t = _pose(skeleton, local_rotations, local_translations)
    e = _joint_index(skeleton, target.joint)
    locked_set = _locked_set(skeleton, locked)
    full_chain = _chain_above(skeleton, e, chain_length)
    chain = [j for j in full_chain if j not in locked_set]
    rotate_tip = target.rotation is not None and e not in locked_set
    model = _Chains(skeleton, q, t, [e], [full_chain])
    goal = None if target.position is None else tuple(as_float(target.position).reshape(3).tolist())
    goal_rot = None if target.rotation is None else quat_normalize(as_float(target.rotation))
    se = model.slot[e]
    lim = skeleton.limits
    hinge_axis: dict[int, int] = {}
    clamped: set[int] = set()
    if limits:
        for j in [*chain, e]:
            if not skeleton.has_limits[j]:
                continue
            fixed = ~np.isnan(lim[j, :, 0]) & (lim[j, :, 0] == lim[j, :, 1])
            free = np.isnan(lim[j, :, 0]) & np.isnan(lim[j, :, 1])
            if fixed.sum() == 2 and free.sum() == 1:
                hinge_axis[j] = int(np.flatnonzero(free)[0])
            elif _needs_clamp(lim[j]):
                clamped.add(j)
    lo_all, hi_all = _limit_arrays(skeleton, np.arange(skeleton.num_joints))

    def clamp(j: int) -> None:
        if j in clamped:
            q[j] = _clamp_rotations(
                q[j : j + 1],
                skeleton.rest_rotations[j : j + 1],
                lo_all[j : j + 1],
                hi_all[j : j + 1],
            )[0]

    def fix_tip(world) -> None:
        if rotate_tip:
            # world(e) = parent_world(e) * q_e = goal  ->  q_e = parent^-1 goal
            parent_q = quat_from_matrix(world[model.parent_slot[se], :3, :3])
            q[e] = quat_normalize(quat_mul(quat_conjugate(parent_q), goal_rot))
            clamp(e)

    def rot_err(world) -> float:
        if goal_rot is None:
            return 0.0
        cur = quat_from_matrix(world[se, :3, :3])
        return float(2.0 * np.arccos(np.clip(abs(np.dot(cur, goal_rot)), 0.0, 1.0)))

    def distance(world) -> float:
        return math.dist(world[se, :3, 3].tolist(), goal)

    chain_slots = [model.slot[j] for j in chain]
    parent_slots = [model.parent_slot[s] for s in chain_slots]
    # start inside the limits (a hinge then stays a hinge: it only turns about its axis)
    for j in sorted(clamped | set(hinge_axis)):
        q[j] = _clamp_rotations(
            q[j : j + 1], skeleton.rest_rotations[j : j + 1], lo_all[j : j + 1], hi_all[j : j + 1]
        )[0]
    world = model.update(q)
    err = 0.0 if goal is None else distance(world)
    it = 0
    best_q, best_err = q.copy(), err
    while goal is not None and err > tolerance and it < iterations and chain:
        it += 1
        # once per pass: joint positions, parents' rotations, hinge axes (unchanged in the pass)
        pos = world[chain_slots, :3, 3].tolist()
        parent_q = quat_from_matrix(world[parent_slots, :3, :3]).tolist()
        eff = tuple(world[se, :3, 3].tolist())
        for k, j in enumerate(chain):
            pj = pos[k]
            u = (eff[0] - pj[0], eff[1] - pj[1], eff[2] - pj[2])
            v = (goal[0] - pj[0], goal[1] - pj[1], goal[2] - pj[2])
            if u[0] * u[0] + u[1] * u[1] + u[2] * u[2] < 1e-18:
                continue
            if v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < 1e-18:
                continue
            pq = tuple(parent_q[k])
            old = tuple(q[j].tolist())
            if j in hinge_axis:
                a = hinge_axis[j]
                axis = tuple(world[chain_slots[k], :3, a].tolist())
                delta = _qhinge(axis, u, v)
            else:
                delta = _qbetween(u, v)
            # new world = delta * parent * q_j  ->  q_j' = parent^-1 delta parent q_j
            new = _qmul(_qmul(_qmul(_conj(pq), delta), pq), old)
            n = math.sqrt(sum(c * c for c in new))
            q[j] = (new[0] / n, new[1] / n, new[2] / n, new[3] / n)
            if j in clamped:
                clamp(j)
                # the world rotation actually applied after clamping
                delta = _qmul(_qmul(pq, _qmul(tuple(q[j].tolist()), _conj(old))), _conj(pq))
            r = _qrot(delta, u)
            eff = (pj[0] + r[0], pj[1] + r[1], pj[2] + r[2])
        world = model.update(q)
        if rotate_tip:
            fix_tip(world)
            world = model.update(q)
        new_err = distance(world)
        if new_err < best_err:
            best_q, best_err = q.copy(), new_err
        if new_err > err - 1e-3 * tolerance and new_err > tolerance:
            err = new_err
            break  # no longer improving: unreachable or blocked by limits/locks
        err = new_err
    if goal is None:
        fix_tip(world)
        best_q = q.copy()
    world = model.update(best_q)
    err = 0.0 if goal is None else distance(world)
    rerr = rot_err(world)
    return IKResult(best_q, err, it, bool(err <= tolerance and rerr <= 1e-3), rerr)


# ----------------------------------------------------------------------------- two-bone


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0), n[..., 0]


def _any_perpendicular(u: np.ndarray) -> np.ndarray:
    basis = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
    return _unit(_cross(u, basis))[0]


def _perp(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return v - axis * np.sum(v * axis, axis=-1, keepdims=True)


def _rotation_about(axis: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The rotation about unit `axis` (..., 3) that turns src's component perpendicular to the
    axis onto dst's (..., 4) (the signed angle between the two projections)."""
    s = _perp(src, axis)
    d = _perp(dst, axis)
    angle = np.arctan2(np.sum(_cross(s, d) * axis, axis=-1), np.sum(s * d, axis=-1))
    return quat_from_axis_angle(axis, angle)


def solve_two_bone(root_pos, mid_pos, tip_pos, target, pole=None) -> TwoBoneSolution:
    """Analytic two-bone IK (shoulder-elbow-wrist, hip-knee-ankle), batched over `...`.

    root_pos, mid_pos, tip_pos (..., 3) the current joint positions, target (..., 3), pole
    (..., 3) a point the middle joint should point toward (None: keep the current bend plane).
    The chain first bends in its current plane (rotations about the plane normal, so a hinge
    stays a hinge), then swings its tip direction onto the target, then twists about the
    root-target line so that the root, mid joint, target and pole share one plane with the mid
    joint on the pole's side. Targets out of reach straighten the chain toward the target (the
    remaining distance is `error`); targets closer than |upper - lower| fold it fully."""
    a = as_float(root_pos)
    b, c, tgt = (np.broadcast_to(as_float(x), a.shape) for x in (mid_pos, tip_pos, target))
    shape = np.broadcast_shapes(a.shape, b.shape, c.shape, tgt.shape)
    a, b, c, tgt = (np.broadcast_to(x, shape) for x in (a, b, c, tgt))
    pole_arr = None if pole is None else np.broadcast_to(as_float(pole), shape)

    ab = b - a
    bc = c - b
    l_up = np.linalg.norm(ab, axis=-1)
    l_lo = np.linalg.norm(bc, axis=-1)
    d_dir, d_len = _unit(tgt - a)
    # the tip's current direction from the root (fallbacks for a folded chain)
    u, ac_len = _unit(c - a)
    folded = ac_len < 1e-9
    u = np.where(folded[..., None], _unit(ab)[0], u)
    # bend side in the current plane: the mid joint's offset from the root-tip line
    v, v_len = _unit(_perp(ab, u))
    straight = v_len < 1e-9 * np.maximum(l_up, 1e-12)
    if np.any(straight):
        if pole_arr is not None:
            # a straight chain bends toward the pole
            v_pole, vp_len = _unit(_perp(pole_arr - a, u))
            alt = np.where((vp_len > 1e-9)[..., None], v_pole, _any_perpendicular(u))
        else:
            alt = _any_perpendicular(u)
        v = np.where(straight[..., None], alt, v)
    # the reachable distance
    lo_reach = np.abs(l_up - l_lo)
    hi_reach = l_up + l_lo
    dist = np.clip(d_len, lo_reach, hi_reach)
    cos_a = (l_up**2 + dist**2 - l_lo**2) / np.maximum(2.0 * l_up * dist, 1e-300)
    cos_a = np.clip(cos_a, -1.0, 1.0)
    sin_a = np.sqrt(1.0 - cos_a**2)
    b1 = a + l_up[..., None] * (cos_a[..., None] * u + sin_a[..., None] * v)
    c1 = a + dist[..., None] * u
    # bends are rotations about the plane normal n (so a hinge about n stays a hinge)
    n = _unit(_cross(u, v))[0]
    bend_root = _rotation_about(n, ab, b1 - a)
    bend_mid = quat_mul(_rotation_about(n, quat_rotate(bend_root, bc), c1 - b1), bend_root)
    # swing the tip direction onto the target direction
    d_dir = np.where((d_len < 1e-12)[..., None], u, d_dir)
    rot = quat_between(u, d_dir)
    if pole_arr is not None:
        # twist about the root-target line to put the bend side toward the pole
        side = quat_rotate(rot, v)
        want, want_len = _unit(_perp(pole_arr - a, d_dir))
        twist = _rotation_about(d_dir, side, want)
        # a pole on the root-target line gives no preferred plane: keep the swing only
        twist = np.where((want_len > 1e-9)[..., None], twist, np.array([0.0, 0.0, 0.0, 1.0]))
        rot = quat_mul(twist, rot)
    root_delta = quat_normalize(quat_mul(rot, bend_root))
    mid_delta = quat_normalize(quat_mul(rot, bend_mid))
    mid_new = a + quat_rotate(root_delta, ab)
    tip_new = mid_new + quat_rotate(mid_delta, bc)
    error = np.linalg.norm(tip_new - tgt, axis=-1)
    return TwoBoneSolution(root_delta, mid_delta, mid_new, tip_new, error)


def solve_two_bone_chain(
    skeleton: Skeleton,
    local_rotations,
    local_translations=None,
    tip_joint: int | str = 0,
    target=None,
    pole=None,
    mid_joint: int | str | None = None,
    root_joint: int | str | None = None,
    tolerance: float = 1e-6,
    limits: bool = True,
    locked: Iterable[int | str] = (),
) -> IKResult:
    """Two-bone IK on a skeleton: moves `root_joint` (default: the mid joint's parent) and
    `mid_joint` (default: the tip's parent) so that `tip_joint` reaches `target` (3,) with the
    bend toward `pole` (3,) (model space). Joints between root and mid (twist joints) are kept.
    With limits=True the two joints are then clamped to their limits (the error reported is
    measured after that). Raises RigError if the root or mid joint is locked."""
    if target is None:
        raise RigError("IK: solve_two_bone_chain needs a target position")
    q, t = _pose(skeleton, local_rotations, local_translations)
    tip = _joint_index(skeleton, tip_joint)
    mid = int(skeleton.parents[tip]) if mid_joint is None else _joint_index(skeleton, mid_joint)
    if mid < 0:
        raise RigError(f"IK: joint {skeleton.names[tip]!r} has no parent for a two-bone chain")
    root = int(skeleton.parents[mid]) if root_joint is None else _joint_index(skeleton, root_joint)
    if root < 0:
        raise RigError(f"IK: joint {skeleton.names[mid]!r} has no parent for a two-bone chain")
    if mid not in skeleton.chain(tip) or root not in skeleton.chain(mid):
        raise RigError(
            f"IK: {skeleton.names[root]!r} -> {skeleton.names[mid]!r} -> "
            f"{skeleton.names[tip]!r} is not a chain of ancestors"
        )
    locked_set = _locked_set(skeleton, locked)
    if root in locked_set or mid in locked_set:
        raise RigError(
            f"IK: the two-bone chain's joints {skeleton.names[root]!r} and "
            f"{skeleton.names[mid]!r} must not be locked"
        )
    world = forward_kinematics(skeleton, q, t)
    sol = solve_two_bone(world[root, :3, 3], world[mid, :3, 3], world[tip, :3, 3], target, pole)
    world_q = quat_from_matrix(
        world[:, :3, :3] / np.linalg.norm(world[:, :3, :3], axis=-2)[:, None, :]
    )
    root_parent = int(skeleton.parents[root])
    parent_q = world_q[root_parent] if root_parent >= 0 else np.array([0.0, 0.0, 0.0, 1.0])
    # new world(root) = delta * world(root) = parent * q_root'  ->  q_root' = parent^-1 delta world
    q[root] = quat_normalize(
        quat_mul(quat_conjugate(parent_q), quat_mul(sol.root_delta, world_q[root]))
    )
    # the mid joint's parent moved rigidly with the root: new parent = root_delta * old parent
    mid_parent_q = quat_mul(sol.root_delta, world_q[int(skeleton.parents[mid])])
    q[mid] = quat_normalize(
        quat_mul(quat_conjugate(mid_parent_q), quat_mul(sol.mid_delta, world_q[mid]))
    )
    if limits:
        for j in (root, mid):
            if skeleton.has_limits[j]:
                lo, hi = _limit_arrays(skeleton, np.array([j]))
                q[j] = _clamp_rotations(q[j : j + 1], skeleton.rest_rotations[j : j + 1], lo, hi)[0]
    final = forward_kinematics(skeleton, q, t)
    err = float(np.linalg.norm(final[tip, :3, 3] - as_float(target)))
    return IKResult(q, err, 1, bool(err <= tolerance), 0.0)
