"""Analytic two-bone IK (shoulder-elbow-wrist, hip-knee-ankle): the closed-form solve over
positions (`solve_two_bone`, batched over `...`), on a skeleton's pose (`solve_two_bone_chain`,
one chain, the reference), and over several chains of one pose at once
(`solve_two_bone_batch` with a `TwoBoneChains` layout, the live pipeline's pins).

Conventions are those of rig.transforms (quaternions (x, y, z, w), column vectors, metres).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from rig import kernels
from rig.errors import RigError
from rig.ik.limits import clamp_rotations, limit_bounds
from rig.ik.targets import IKResult, checked_pose, joint_index, locked_joints
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import (
    as_float,
    cross,
    quat_between,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_mul,
    quat_normalize,
    quat_rotate,
)

__all__ = [
    "TwoBoneSolution",
    "TwoBoneChains",
    "TwoBoneBatch",
    "solve_two_bone",
    "solve_two_bone_chain",
    "solve_two_bone_batch",
]


class TwoBoneSolution(NamedTuple):
    """root_delta, mid_delta (..., 4): model-space rotations to pre-multiply onto the root's and
    the mid joint's model-space rotations; mid_position, tip_position (..., 3) the solved joint
    positions; error (...,) metres from the solved tip to the target (> 0 when out of reach)."""

    root_delta: np.ndarray
    mid_delta: np.ndarray
    mid_position: np.ndarray
    tip_position: np.ndarray
    error: np.ndarray


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0), n[..., 0]


def _any_perpendicular(u: np.ndarray) -> np.ndarray:
    basis = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
    return _unit(cross(u, basis))[0]


def _perp(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return v - axis * np.sum(v * axis, axis=-1, keepdims=True)


def _rotation_about(axis: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The rotation about unit `axis` (..., 3) that turns src's component perpendicular to the
    axis onto dst's (..., 4) (the signed angle between the two projections)."""
    s = _perp(src, axis)
    d = _perp(dst, axis)
    angle = np.arctan2(np.sum(cross(s, d) * axis, axis=-1), np.sum(s * d, axis=-1))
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
    n = _unit(cross(u, v))[0]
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
    q, t = checked_pose(skeleton, local_rotations, local_translations)
    tip = joint_index(skeleton, tip_joint)
    mid = int(skeleton.parents[tip]) if mid_joint is None else joint_index(skeleton, mid_joint)
    if mid < 0:
        raise RigError(f"IK: joint {skeleton.names[tip]!r} has no parent for a two-bone chain")
    root = int(skeleton.parents[mid]) if root_joint is None else joint_index(skeleton, root_joint)
    if root < 0:
        raise RigError(f"IK: joint {skeleton.names[mid]!r} has no parent for a two-bone chain")
    if mid not in skeleton.chain(tip) or root not in skeleton.chain(mid):
        raise RigError(
            f"IK: {skeleton.names[root]!r} -> {skeleton.names[mid]!r} -> "
            f"{skeleton.names[tip]!r} is not a chain of ancestors"
        )
    locked_set = locked_joints(skeleton, locked)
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
                lo, hi = limit_bounds(skeleton, np.array([j]))
                q[j] = clamp_rotations(q[j : j + 1], skeleton.rest_rotations[j : j + 1], lo, hi)[0]
    final = forward_kinematics(skeleton, q, t)
    err = float(np.linalg.norm(final[tip, :3, 3] - as_float(target)))
    return IKResult(local_rotations=q, error=err, iterations=1, converged=bool(err <= tolerance))


# ----------------------------------------------------------------------------- several chains


@dataclass(frozen=True, eq=False, kw_only=True)
class TwoBoneChains:
    """N two-bone chains of one skeleton laid out once for `solve_two_bone_batch` (read-only:
    share it). Build it with `TwoBoneChains.build`.

    tip, mid, root   (N,) joints: mid is an ancestor of tip, root an ancestor of mid (joints
                     between root and mid, such as twist joints, keep their rotations)
    frame_rows       (N, 4) joints whose model-space rotations turn the solved deltas into
                     local rotations, per chain: the root's parent (0 when the root has none,
                     see root_has_parent), the root, the mid joint's parent, the mid joint
    root_has_parent  (N,) bool
    scaled           the skeleton has a rest scale other than 1 (model-space rotations then
                     have their columns normalized first)
    """

    tip: np.ndarray
    mid: np.ndarray
    root: np.ndarray
    frame_rows: np.ndarray
    root_has_parent: np.ndarray
    scaled: bool

    @classmethod
    def build(
        cls,
        skeleton: Skeleton,
        tips: Sequence[int | str],
        mids: Sequence[int | str] | None = None,
        roots: Sequence[int | str] | None = None,
    ) -> TwoBoneChains:
        """Chains ending at `tips` (joints or names); mids default to the tips' parents and
        roots to the mids' parents. Raises RigError when a chain is not a chain of ancestors."""
        par = skeleton.parents
        tip = [joint_index(skeleton, j) for j in tips]
        mid = (
            [int(par[j]) for j in tip] if mids is None else [joint_index(skeleton, j) for j in mids]
        )
        if len(mid) != len(tip) or min(mid, default=0) < 0:
            raise RigError("IK: every two-bone chain needs a mid joint (the tip's parent)")
        root = (
            [int(par[j]) for j in mid]
            if roots is None
            else [joint_index(skeleton, j) for j in roots]
        )
        if len(root) != len(tip) or min(root, default=0) < 0:
            raise RigError("IK: every two-bone chain needs a root joint (the mid's parent)")
        for r, m, t in zip(root, mid, tip, strict=True):
            if m == t or r == m or m not in skeleton.chain(t) or r not in skeleton.chain(m):
                raise RigError(
                    f"IK: {skeleton.names[r]!r} -> {skeleton.names[m]!r} -> "
                    f"{skeleton.names[t]!r} is not a chain of ancestors"
                )
        tip_a, mid_a, root_a = (np.array(x, dtype=np.intp).reshape(-1) for x in (tip, mid, root))
        root_parent = par[root_a].astype(np.intp)
        rows = np.stack([np.maximum(root_parent, 0), root_a, par[mid_a], mid_a], axis=-1)
        arrays = (tip_a, mid_a, root_a, rows.astype(np.intp).reshape(-1, 4), root_parent >= 0)
        for a in arrays:
            a.setflags(write=False)
        return cls(
            tip=arrays[0],
            mid=arrays[1],
            root=arrays[2],
            frame_rows=arrays[3],
            root_has_parent=arrays[4],
            scaled=not skeleton.unit_scales,
        )


class TwoBoneBatch(NamedTuple):
    """The answer of `solve_two_bone_batch` for n chains: root_rotation, mid_rotation (n, 4)
    the new local rotations (w >= 0) of those chains' root and mid joints, before any limits;
    solution: the positional solve (deltas, joint positions, error (n,) metres)."""

    root_rotation: np.ndarray
    mid_rotation: np.ndarray
    solution: TwoBoneSolution


def solve_two_bone_batch(
    chains: TwoBoneChains,
    world: np.ndarray,
    target: np.ndarray,
    pole: np.ndarray | None = None,
    which: np.ndarray | None = None,
) -> TwoBoneBatch:
    """Two-bone IK for several chains of one pose at once, from one FK: what
    `solve_two_bone_chain` does for each chain (without its limits), in one `solve_two_bone`
    call and a few batched matrix products.

    chains  the layout; which (n,) indices of the chains to solve (None: all N, n = N)
    world   (J, 4, 4) model-space joint transforms of the current pose (forward kinematics)
    target  (n, 3) metres; pole (n, 3) model-space points the mid joints bend toward, or None
            (every chain keeps its bend plane; to keep it for some chains only, pass their
            current mid joint positions)
    The chains must be independent (no chain below another's root): each is solved from the
    same `world`. Apply joint limits to the result if needed (the live pipeline applies
    rig.skeleton.apply_limits; solve_two_bone_chain clamps root and mid)."""
    sel = slice(None) if which is None else np.asarray(which, dtype=np.intp)
    tip, mid, root = chains.tip[sel], chains.mid[sel], chains.root[sel]
    n = len(tip)
    sol = solve_two_bone(world[root, :3, 3], world[mid, :3, 3], world[tip, :3, 3], target, pole)
    # model-space rotations (n, 4, 3, 3) of (root's parent, root, mid's parent, mid) per chain
    w = world[chains.frame_rows[sel].reshape(-1), :3, :3]
    if chains.scaled:
        w = w / np.linalg.norm(w, axis=-2)[:, None, :]
    w = w.reshape(n, 4, 3, 3)
    orphan = ~chains.root_has_parent[sel]
    if orphan.any():
        w[orphan, 0] = np.eye(3)
    deltas = kernels.quat_to_matrix(np.concatenate([sol.root_delta, sol.mid_delta]))
    d_root, d_mid = deltas[:n], deltas[n:]
    # new world(root) = D_root W_root = P R_root'  ->  R_root' = P^T D_root W_root; the mid
    # joint's parent moved rigidly with the root: R_mid' = (D_root W_mp)^T D_mid W_mid
    new_local = np.empty((2 * n, 3, 3))
    np.matmul(w[:, 0].transpose(0, 2, 1), d_root @ w[:, 1], out=new_local[:n])
    np.matmul((d_root @ w[:, 2]).transpose(0, 2, 1), d_mid @ w[:, 3], out=new_local[n:])
    q = kernels.matrix_to_quat(new_local)
    return TwoBoneBatch(q[:n], q[n:], sol)
