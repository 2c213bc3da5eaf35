"""The skeleton: joints in parent-before-child order, rest pose and inverse bind matrices.

Conventions are those of `rig.transforms` (quaternions (x, y, z, w), column vectors, right-handed,
Y up, metres, radians). A `Skeleton` is built once and then read-only; poses are plain arrays:

    local_rotations     (..., J, 4)  unit quaternions, joint space relative to the parent
    local_translations  (..., J, 3)  metres, in the parent's space
    local_scales        (..., J, 3)

A leading `...` is any batch shape (frames). `joint_world` is (..., J, 4, 4): the transform from
joint space to model space.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from rig import kernels
from rig.errors import RigError
from rig.transforms import (
    as_float,
    matrix_to_trs,
    quat_conjugate,
    quat_from_euler,
    quat_mul,
    quat_normalize,
    quat_to_euler,
    quat_to_matrix,
    trs_to_matrix,
)

__all__ = [
    "Skeleton",
    "forward_kinematics",
    "rest_pose",
    "rest_world",
    "bind_pose_world",
    "skinning_palette",
    "joint_world_to_local",
    "apply_limits",
    "local_matrices",
]


@dataclass(frozen=True, eq=False, init=False)
class Skeleton:
    """A joint hierarchy with its rest (bind) pose.

    names               (J,) joint names, unique
    parents             (J,) int32, parent index or -1 for a root; parents[j] < j for every j
    rest_translations   (J, 3) float64, local rest translations (metres)
    rest_rotations      (J, 4) float64, local rest rotations (unit quaternions, x y z w)
    rest_scales         (J, 3) float64, local rest scales
    inverse_bind        (J, 4, 4) float64, model space -> joint space at bind time
    limits              (J, 3, 2) float64 radians: min/max of the joint's XYZ Euler angles
                        relative to its rest rotation; NaN where an axis is unlimited

    The constructor takes None for any of the arrays (zero translations, identity rotations,
    unit scales, identity inverse binds, no limits); every array is stored read-only.
    Skeletons compare by identity (eq=False), so a skeleton can key a cache.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest_translations: np.ndarray
    rest_rotations: np.ndarray
    rest_scales: np.ndarray
    inverse_bind: np.ndarray
    limits: np.ndarray

    def __init__(
        self,
        names: Sequence[str],
        parents: ArrayLike,
        rest_translations: ArrayLike | None,
        rest_rotations: ArrayLike | None,
        rest_scales: ArrayLike | None,
        inverse_bind: ArrayLike | None,
        limits: ArrayLike | None = None,
    ) -> None:
        names = tuple(names)
        j = len(names)
        parents_arr = np.asarray(parents, dtype=np.int32).reshape(-1)
        if parents_arr.shape != (j,):
            raise RigError(f"skeleton: {j} names but {parents_arr.size} parents")
        if len(set(names)) != j:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise RigError(f"skeleton: duplicate joint names {dup}")
        bad = [i for i in range(j) if not (-1 <= parents_arr[i] < i)]
        if bad:
            raise RigError(
                f"skeleton: joints {bad[:5]} do not have their parent before them "
                "(build it with Skeleton.from_unordered to sort the joints)"
            )

        def arr(value: ArrayLike | None, shape: tuple[int, ...], default: ArrayLike) -> np.ndarray:
            if value is None:
                value = np.broadcast_to(default, shape)
            out = np.array(value, dtype=np.float64)
            if out.shape != shape:
                raise RigError(f"skeleton: expected shape {shape}, got {out.shape}")
            out.setflags(write=False)
            return out

        parents_arr.setflags(write=False)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents_arr)
        object.__setattr__(self, "rest_translations", arr(rest_translations, (j, 3), 0.0))
        object.__setattr__(
            self, "rest_rotations", arr(rest_rotations, (j, 4), [0.0, 0.0, 0.0, 1.0])
        )
        object.__setattr__(self, "rest_scales", arr(rest_scales, (j, 3), 1.0))
        object.__setattr__(self, "inverse_bind", arr(inverse_bind, (j, 4, 4), np.eye(4)))
        object.__setattr__(self, "limits", arr(limits, (j, 3, 2), np.nan))

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @cached_property
    def depth_levels(self) -> tuple[np.ndarray, ...]:
        """Joint indices grouped by depth (roots first), each level ascending: FK composes one
        level at a time. Linear in J for any depth (rig.kernels.depth_levels)."""
        levels = kernels.depth_levels(self.parents)
        for idx in levels:
            idx.setflags(write=False)
        return levels

    @cached_property
    def fk_plan(self) -> kernels.FKPlan:
        """The plan of rig.kernels.fk for all joints (the per-frame FK into buffers)."""
        return kernels.fk_plan(self.parents, None if self.unit_scales else self.rest_scales)

    @cached_property
    def unit_scales(self) -> bool:
        """Every rest scale is 1 (world rotations are then pure rotations)."""
        return bool(np.all(self.rest_scales == 1.0))

    @cached_property
    def bone_lengths(self) -> np.ndarray:
        """(J,) metres: the length of each joint's rest offset from its parent."""
        out = np.linalg.norm(self.rest_translations, axis=1)
        out.setflags(write=False)
        return out

    @cached_property
    def has_limits(self) -> np.ndarray:
        """(J,) bool: joints with at least one limited Euler axis."""
        out = ~np.all(np.isnan(self.limits), axis=(1, 2))
        out.setflags(write=False)
        return out

    @classmethod
    def from_world_positions(
        cls,
        names,
        parents,
        positions,
        limits=None,
    ) -> Skeleton:
        """A skeleton whose rest pose puts joint j at `positions[j]` (J, 3) metres in model space,
        with identity rest rotations and unit scales; inverse_bind is the inverse of that rest
        world (a pure translation by -positions[j]). Parents must come before children."""
        positions = np.array(positions, dtype=np.float64)
        parents_arr = np.asarray(parents, dtype=np.int64).reshape(-1)
        j = len(names)
        if positions.shape != (j, 3):
            raise RigError(
                f"skeleton: positions must be ({j}, 3) for {j} joints, got {positions.shape}"
            )
        if parents_arr.shape != (j,):
            raise RigError(f"skeleton: {j} names but {parents_arr.size} parents")
        if not np.all(np.isfinite(positions)):
            raise RigError("skeleton: joint positions contain NaN or infinity")
        if np.any(parents_arr >= j):
            raise RigError(f"skeleton: a parent index is out of range (J = {j})")
        parent_pos = np.where(
            (parents_arr >= 0)[:, None], positions[np.maximum(parents_arr, 0)], 0.0
        )
        inverse_bind = np.broadcast_to(np.eye(4), (j, 4, 4)).copy()
        inverse_bind[:, :3, 3] = -positions
        return cls(
            names=tuple(names),
            parents=parents_arr,
            rest_translations=positions - parent_pos,
            rest_rotations=None,
            rest_scales=None,
            inverse_bind=inverse_bind,
            limits=limits,
        )

    def index(self, name: str) -> int:
        """The index of the joint called `name` (RigError naming the known joints if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise RigError(
                f"skeleton has no joint {name!r}; joints: {', '.join(self.names[:12])}"
                + (" ..." if len(self.names) > 12 else "")
            ) from None

    def children(self, joint: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == joint)]

    def chain(self, tip: int, length: int | None = None) -> list[int]:
        """Joint indices from `tip` up towards the root (tip first), at most `length` joints."""
        out: list[int] = []
        j = tip
        while j >= 0 and (length is None or len(out) < length):
            out.append(j)
            j = int(self.parents[j])
        return out

    @staticmethod
    def from_unordered(
        names,
        parents,
        rest_translations=None,
        rest_rotations=None,
        rest_scales=None,
        inverse_bind=None,
        limits=None,
    ) -> tuple[Skeleton, np.ndarray]:
        """Build a skeleton from joints in any order; returns it and `order` (J,), the original
        index of each new joint (new_j = position in order). Raises RigError on a cycle."""
        names = list(names)
        parents = [int(p) for p in parents]
        n = len(names)
        children: list[list[int]] = [[] for _ in range(n)]
        roots = []
        for i, p in enumerate(parents):
            if p < 0:
                roots.append(i)
            elif p >= n:
                raise RigError(f"skeleton: joint {names[i]!r} has parent index {p} out of range")
            else:
                children[p].append(i)
        order: list[int] = []
        stack = list(reversed(roots))
        while stack:
            i = stack.pop()
            order.append(i)
            stack.extend(reversed(children[i]))
        if len(order) != n:
            raise RigError("skeleton: the parent links contain a cycle")
        order_arr = np.array(order, dtype=np.int64)
        new_index = np.empty(n, dtype=np.int64)
        new_index[order_arr] = np.arange(n)
        new_parents = [int(new_index[parents[i]]) if parents[i] >= 0 else -1 for i in order]

        def take(a):
            return None if a is None else np.asarray(a)[order_arr]

        sk = Skeleton(
            names=tuple(names[i] for i in order),
            parents=np.array(new_parents, dtype=np.int32),
            rest_translations=take(rest_translations),
            rest_rotations=take(rest_rotations),
            rest_scales=take(rest_scales),
            inverse_bind=take(inverse_bind),
            limits=take(limits),
        )
        return sk, order_arr


# ----------------------------------------------------------------------------- kinematics


def rest_pose(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Writable copies of the rest pose: (translations (J, 3), rotations (J, 4), scales (J, 3))."""
    return (
        skeleton.rest_translations.copy(),
        skeleton.rest_rotations.copy(),
        skeleton.rest_scales.copy(),
    )


def _pose_array(value, default: np.ndarray, batch: tuple[int, ...], width: int, what: str, j: int):
    if value is None:
        return default
    value = as_float(value)
    if value.shape[-2:] != (j, width):
        raise RigError(f"forward kinematics: {what} must be (..., {j}, {width}), got {value.shape}")
    return value


def local_matrices(
    skeleton: Skeleton, local_rotations, local_translations=None, local_scales=None
) -> np.ndarray:
    """Local joint matrices T R S (..., J, 4, 4) of a pose (None = the rest values)."""
    j = skeleton.num_joints
    q = as_float(local_rotations)
    if q.shape[-2:] != (j, 4):
        raise RigError(
            f"forward kinematics: local_rotations must be (..., {j}, 4) for skeleton of "
            f"{j} joints, got {q.shape}"
        )
    t = _pose_array(
        local_translations, skeleton.rest_translations, q.shape[:-2], 3, "local_translations", j
    )
    s = _pose_array(local_scales, skeleton.rest_scales, q.shape[:-2], 3, "local_scales", j)
    if local_scales is None and skeleton.unit_scales:
        s = None  # skip the multiply for the common unscaled skeleton
    return trs_to_matrix(t, q, s)


_JOINT_MAJOR_FRAMES = 64  # from this many frames on, FK runs one joint at a time on (F, 4, 4)


def forward_kinematics(
    skeleton: Skeleton, local_rotations, local_translations=None, local_scales=None
) -> np.ndarray:
    """Model-space joint transforms joint_world (..., J, 4, 4) of a pose.

    local_rotations     (..., J, 4) unit quaternions (x, y, z, w) relative to the parent
    local_translations  (..., J, 3) metres in the parent's space, or None for the rest ones
    local_scales        (..., J, 3) or None for the rest scales
    The leading `...` (frames) broadcast against each other. joint_world[j] = joint_world[parent]
    @ T R S, for all frames at once (never a loop over frames): small batches go one depth level
    at a time; large ones one joint at a time in a joint-major buffer, where each product is
    one contiguous (F, 4, 4) matmul."""
    local = None
    q = as_float(local_rotations)
    frames = int(np.prod(q.shape[:-2], dtype=np.int64))
    if frames < _JOINT_MAJOR_FRAMES:
        local = local_matrices(skeleton, q, local_translations, local_scales)
        world = np.empty_like(local)
        parents = skeleton.parents
        levels = skeleton.depth_levels
        roots = levels[0]
        world[..., roots, :, :] = local[..., roots, :, :]
        for idx in levels[1:]:
            world[..., idx, :, :] = np.matmul(world[..., parents[idx], :, :], local[..., idx, :, :])
        return world
    return _forward_kinematics_joint_major(skeleton, q, local_translations, local_scales)


def _forward_kinematics_joint_major(skeleton: Skeleton, q, local_translations, local_scales):
    j = skeleton.num_joints
    if q.shape[-2:] != (j, 4):
        raise RigError(
            f"forward kinematics: local_rotations must be (..., {j}, 4) for skeleton of "
            f"{j} joints, got {q.shape}"
        )
    t = _pose_array(local_translations, skeleton.rest_translations, (), 3, "local_translations", j)
    s = _pose_array(local_scales, skeleton.rest_scales, (), 3, "local_scales", j)
    unscaled = local_scales is None and skeleton.unit_scales
    batch = np.broadcast_shapes(q.shape[:-2], t.shape[:-2], s.shape[:-2])
    frames = int(np.prod(batch, dtype=np.int64))

    def joint_major(a: np.ndarray, width: int) -> np.ndarray:
        """(..., J, width) -> (J, F, width) or (J, 1, width) when it has no batch."""
        if a.ndim == 2:
            return a[:, None, :]
        return np.moveaxis(np.broadcast_to(a, (*batch, j, width)).reshape(frames, j, width), 1, 0)

    # the local matrices, then composed in place: buf[j] <- buf[parent] @ buf[j]
    buf = np.empty((j, frames, 4, 4), dtype=q.dtype)
    quat_to_matrix(joint_major(q, 4), out=buf[..., :3, :3])
    if not unscaled:
        buf[..., :3, :3] *= joint_major(s, 3)[..., None, :]
    buf[..., :3, 3] = joint_major(t, 3)
    buf[..., 3, :3] = 0.0
    buf[..., 3, 3] = 1.0
    for k, p in enumerate(skeleton.parents.tolist()):
        if p >= 0:
            np.matmul(buf[p], buf[k], out=buf[k])
    out = np.empty((frames, j, 4, 4), dtype=q.dtype)
    out[...] = np.moveaxis(buf, 0, 1)
    return out.reshape(*batch, j, 4, 4)


def rest_world(skeleton: Skeleton) -> np.ndarray:
    """joint_world (J, 4, 4) of the rest pose (forward kinematics of the rest values)."""
    return forward_kinematics(skeleton, skeleton.rest_rotations)


def bind_pose_world(skeleton: Skeleton) -> np.ndarray:
    """joint_world (J, 4, 4) at bind time: the inverse of each inverse bind matrix."""
    return np.linalg.inv(skeleton.inverse_bind)


def skinning_palette(joint_world, inverse_bind) -> np.ndarray:
    """Bone palette (..., J, 4, 4) = joint_world (..., J, 4, 4) @ inverse_bind (J, 4, 4): maps a
    bind-pose model-space point to its posed model-space position for each joint."""
    return np.matmul(as_float(joint_world), as_float(inverse_bind))


def joint_world_to_local(
    skeleton: Skeleton, joint_world
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of forward kinematics: joint_world (..., J, 4, 4) -> local (translations (..., J, 3),
    rotations (..., J, 4) with w >= 0, scales (..., J, 3)). Assumes no shear."""
    world = as_float(joint_world)
    j = skeleton.num_joints
    if world.shape[-3:] != (j, 4, 4):
        raise RigError(f"joint_world must be (..., {j}, 4, 4), got {world.shape}")
    parents = skeleton.parents
    parent_world = world[..., np.maximum(parents, 0), :, :].copy()
    parent_world[..., parents < 0, :, :] = np.eye(4, dtype=world.dtype)
    local = np.linalg.solve(parent_world, world)
    return matrix_to_trs(local)


def apply_limits(skeleton: Skeleton, local_rotations) -> np.ndarray:
    """Clamp local rotations (..., J, 4) to the skeleton's limits -> a new (..., J, 4) array.

    For a limited joint the rotation relative to rest, delta = conj(rest) * q (so q = rest *
    delta), is written as extrinsic "XYZ" Euler angles (R = Rz Ry Rx), each limited axis is clipped
    to [min, max] and the rotation rebuilt. Joints without limits are returned unchanged."""
    q = as_float(local_rotations)
    out = q.copy()
    limited = np.flatnonzero(skeleton.has_limits)
    if limited.size == 0:
        return out
    rest = skeleton.rest_rotations[limited].astype(q.dtype)
    delta = quat_mul(quat_conjugate(rest), q[..., limited, :])
    euler = quat_to_euler(delta, "XYZ")
    lo = skeleton.limits[limited, :, 0]
    hi = skeleton.limits[limited, :, 1]
    clipped = np.clip(
        euler, np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)
    )
    changed = np.any(clipped != euler, axis=-1, keepdims=True)
    fixed = quat_normalize(quat_mul(rest, quat_from_euler(clipped, "XYZ")))
    # keep the caller's exact quaternion (and sign) where nothing was clipped
    out[..., limited, :] = np.where(changed, fixed, q[..., limited, :])
    return out
