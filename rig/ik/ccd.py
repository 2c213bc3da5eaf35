"""Cyclic coordinate descent (CCD) IK on a `Skeleton`: one effector, a position target and/or
a rotation target, locked joints and joint limits.

Conventions are those of rig.transforms; chains as in rig.ik.targets. Each pass walks the chain
from the joint nearest the effector to the chain root and turns each joint (in Python floats,
rig.ik.scalar: a handful of joints) so that the effector points at the target; one chain FK
(rig.kernels.fk over the touched joints) per pass.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from rig import kernels
from rig.errors import RigError
from rig.ik.limits import clamp_rotations, hinge_axis, limit_bounds, needs_clamp
from rig.ik.scalar import conj, qbetween, qhinge, qmul, qrot
from rig.ik.targets import (
    IKResult,
    IKTarget,
    chain_above,
    checked_pose,
    joint_index,
    locked_joints,
)
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import as_float, quat_conjugate, quat_from_matrix, quat_mul, quat_normalize

__all__ = ["solve_ccd"]


class _ChainModel:
    """The joints one CCD solve touches (the effector and its chain, sorted: parents first),
    with their FK plan and buffers; the chain roots' fixed parents are bases, their transforms
    taken from the start pose."""

    def __init__(
        self, skeleton: Skeleton, q: np.ndarray, t: np.ndarray, joints: Sequence[int]
    ) -> None:
        scales = None if skeleton.unit_scales else skeleton.rest_scales
        self.plan = kernels.fk_plan(skeleton.parents, scales, joints)
        self.slot = {int(j): k for k, j in enumerate(self.plan.joints.tolist())}
        self.world = np.empty((self.plan.num_rows, 4, 4))
        if self.plan.bases.size:
            self.world[self.plan.num_slots :] = forward_kinematics(skeleton, q, t)[self.plan.bases]
        self.scratch = kernels.FKScratch(self.plan)
        self.translations = t[self.plan.joints]

    def update(self, q: np.ndarray) -> np.ndarray:
        """Chain FK for the full pose q (J, 4): fills and returns the world buffer (P + B rows:
        the slots, then the bases)."""
        joints = self.plan.joints
        return kernels.fk(self.plan, q[joints], self.translations, self.world, self.scratch)

    def parent_rotation(self, world: np.ndarray, slot: int) -> np.ndarray:
        """The model-space rotation (3, 3) of slot's parent (the identity for a root)."""
        row = int(self.plan.parent_row[slot])
        return np.eye(3) if row < 0 else world[row, :3, :3]


def solve_ccd(
    skeleton: Skeleton,
    local_rotations: np.ndarray | Sequence,
    local_translations: np.ndarray | Sequence | None = None,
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
    q, t = checked_pose(skeleton, local_rotations, local_translations)
    e = joint_index(skeleton, target.joint)
    locked_set = locked_joints(skeleton, locked)
    full_chain = chain_above(skeleton, e, chain_length)
    chain = [j for j in full_chain if j not in locked_set]
    rotate_tip = target.rotation is not None and e not in locked_set
    model = _ChainModel(skeleton, q, t, [e, *full_chain])
    goal = None if target.position is None else tuple(as_float(target.position).reshape(3).tolist())
    goal_rot = None if target.rotation is None else quat_normalize(as_float(target.rotation))
    se = model.slot[e]
    hinges, clamped = _limited(skeleton, [*chain, e]) if limits else ({}, set())
    lo_all, hi_all = limit_bounds(skeleton, np.arange(skeleton.num_joints))

    def clamp(j: int) -> None:
        q[j] = clamp_rotations(
            q[j : j + 1], skeleton.rest_rotations[j : j + 1], lo_all[j : j + 1], hi_all[j : j + 1]
        )[0]

    def fix_tip(world: np.ndarray) -> None:
        if rotate_tip:
            # world(e) = parent_world(e) * q_e = goal  ->  q_e = parent^-1 goal
            parent_q = quat_from_matrix(model.parent_rotation(world, se))
            q[e] = quat_normalize(quat_mul(quat_conjugate(parent_q), goal_rot))
            if e in clamped:
                clamp(e)

    def distance(world: np.ndarray) -> float:
        assert goal is not None  # called only with a position target
        return math.dist(world[se, :3, 3].tolist(), goal)

    # start inside the limits (a hinge then stays a hinge: it only turns about its axis)
    for j in sorted(clamped | set(hinges)):
        clamp(j)
    world = model.update(q)
    err = 0.0 if goal is None else distance(world)
    it = 0
    best_q, best_err = q.copy(), err
    while goal is not None and err > tolerance and it < iterations and chain:
        it += 1
        _ccd_pass(model, q, world, chain, se, goal, hinges, clamped, clamp)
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
    rerr = 0.0
    if goal_rot is not None:  # the angle between the effector's rotation and the goal's
        cur = quat_from_matrix(world[se, :3, :3])
        rerr = float(2.0 * np.arccos(np.clip(abs(np.dot(cur, goal_rot)), 0.0, 1.0)))
    return IKResult(
        local_rotations=best_q,
        error=err,
        iterations=it,
        converged=bool(err <= tolerance and rerr <= 1e-3),
        rotation_error=rerr,
    )


def _limited(skeleton: Skeleton, joints: list[int]) -> tuple[dict[int, int], set[int]]:
    """Of the limited `joints`: the pure hinges (joint -> its free axis: they turn about it
    only) and the joints clamped after each turn (the others with a real range)."""
    hinges: dict[int, int] = {}
    clamped: set[int] = set()
    for j in joints:
        if not skeleton.has_limits[j]:
            continue
        axis = hinge_axis(skeleton.limits[j])
        if axis is not None:
            hinges[j] = axis
        elif needs_clamp(skeleton.limits[j]):
            clamped.add(j)
    return hinges, clamped


def _ccd_pass(
    model: _ChainModel,
    q: np.ndarray,
    world: np.ndarray,
    chain: list[int],
    se: int,
    goal: tuple,
    hinges: dict[int, int],
    clamped: set[int],
    clamp: Callable[[int], None],
) -> None:
    """One CCD pass over `chain` (effector side first), turning q's rows in place. The joint
    positions, parents' rotations and hinge axes come from `world` (the FK before the pass:
    a joint's turn moves the effector, tracked here, but no joint above it)."""
    slots = [model.slot[j] for j in chain]
    pos = world[slots, :3, 3].tolist()
    parent_q = quat_from_matrix(np.stack([model.parent_rotation(world, s) for s in slots])).tolist()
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
        if j in hinges:
            axis = tuple(world[slots[k], :3, hinges[j]].tolist())
            delta = qhinge(axis, u, v)
        else:
            delta = qbetween(u, v)
        # new world = delta * parent * q_j  ->  q_j' = parent^-1 delta parent q_j
        new = qmul(qmul(qmul(conj(pq), delta), pq), old)
        n = math.sqrt(sum(c * c for c in new))
        q[j] = (new[0] / n, new[1] / n, new[2] / n, new[3] / n)
        if j in clamped:
            clamp(j)
            # the world rotation actually applied after clamping
            delta = qmul(qmul(pq, qmul(tuple(q[j].tolist()), conj(old))), conj(pq))
        r = qrot(delta, u)
        eff = (pj[0] + r[0], pj[1] + r[1], pj[2] + r[2])
