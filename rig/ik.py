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
    norm = np.sqrt(np.einsum("ij,ij->i", q, q))
    if np.abs(norm - 1.0).max() < 1e-9:  # the common case: already unit (NaN fails this test)
        return q, t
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
_FLOOR = [1.0]
_DOWN = [0.25]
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
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
    a00, a11, a22 = a00 + diag, a11 + diag, a22 + diag
    b0, b1, b2 = b.tolist()
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return np.array(
        [
            (c00 * b0 + c01 * b1 + c02 * b2) * inv_det,
            (c01 * b0 + c11 * b1 + c12 * b2) * inv_det,
            (c02 * b0 + c12 * b1 + c22 * b2) * inv_det,
        ]
    )


def _needs_clamp(limit: np.ndarray) -> bool:
    """Whether a joint with limits (3, 2) must be clamped after each step: not when it is a pure
    hinge (two fixed axes, the third unlimited) or fully fixed, since the solver never moves a
    fixed axis and a rotation about one free axis stays about that axis."""
    lo, hi = limit[:, 0], limit[:, 1]
    fixed = ~np.isnan(lo) & (lo == hi)
    free = np.isnan(lo) & np.isnan(hi)
    return not (fixed.all() or (fixed.sum() == 2 and free.sum() == 1))


class DLSSolver:
    """A damped least squares IK problem laid out once (joints, degrees of freedom, Jacobian
    masks), then solved for any pose and goals with `solve`. `solve_dls` builds one per call;
    build it yourself to solve the same effectors every frame (the live pipeline's pins).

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

        # scratch buffers of the hot loop (so a solver must not be shared between threads)
        n_p = len(joints)
        self._world = np.empty((n_p + len(bases), 4, 4))
        self._world[n_p:] = np.eye(4)  # a base -1 is the model space
        self._moving_bases = any(b >= 0 for b in bases)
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
        self._dquat = np.zeros((len(active), 4))
        self._dquat[:, 3] = 1.0
        self.full_dofs = self.n_dof == 3 * len(active)
        # contiguous slots: slices instead of fancy indexing in the loop
        act_slot = self.active_slot
        if act_slot.size and np.array_equal(act_slot, np.arange(act_slot[0], act_slot[-1] + 1)):
            self.active_slot = slice(int(act_slot[0]), int(act_slot[-1]) + 1)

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
        pos_goal = np.array([as_float(goals[i].position) for i in self.pos_t]).reshape(-1, 3)
        rot_goal = None
        if self.rot_t:
            rot_goal = quat_to_matrix(
                quat_normalize(np.array([as_float(goals[i].rotation) for i in self.rot_t]))
            )
        n_p = len(self.joints)
        world, local, fk_views = self._world, self._local, self._fk_views
        if self._moving_bases:
            world[n_p:] = self._base_worlds(q, t)
        local[:, :3, 3] = t[self.joints]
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
        pos_slot, rot_slot = self.pos_slot, self.rot_slot
        dof_axis, dof_act = self.dof_axis, self.dof_act
        act_slot, ranged_slot = self.active_slot, self.ranged_slot
        row_w, lam2, m_rows = self.row_w, self.lam2, self.m_rows
        lam2_min = lam2 * _FLOOR[0]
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
                e_rot = _rotation_error(rot_goal, world[rot_slot, :3, :3])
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
                lam2 = max(lam2 * _DOWN[0], lam2_min)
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
    A step that increases the weighted error is undone and lambda raised (x4 per step; lowered
    again after a good one). chain_length: one value for every target or one per target.
    Stops when every target is within tolerance (metres) and rotation_tolerance (radians), when
    the error stops improving (unreachable targets end stretched toward them), or after
    `iterations` steps. Returns the best pose seen; `error` is the worst target's distance.
    Joints the solve does not move come back bit for bit (input rows that are not unit
    quaternions are normalized). For repeated solves of the same effectors build a DLSSolver."""
    if isinstance(targets, IKTarget):
        targets = [targets]
    if not targets:
        q, _ = _pose(skeleton, local_rotations, local_translations)
        return IKResult(q, 0.0, 0, True, 0.0)
    solver = DLSSolver(skeleton, targets, chain_length, locked, limits, damping, max_step)
    return solver.solve(
        local_rotations, local_translations, None, iterations, tolerance, rotation_tolerance
    )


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
