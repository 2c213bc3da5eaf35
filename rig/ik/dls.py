"""Damped least squares (Levenberg-Marquardt style) IK with several effectors, position and
orientation targets, locked joints and joint limits.

Three pieces, so that what is shared is read-only and what is written is owned:
- `DLSLayout` (rig.ik.dls_layout): the problem laid out once per skeleton, effectors and chain
  configuration; immutable, shared by any number of solves and threads.
- `DLSScratch`: the buffers one solve writes; one per caller (thread).
- `solve_layout(layout, scratch, pose, goals)`: the solve. Small problems (a limb, a 7-joint
  chain) run the loop in Python floats (rig.ik.dls_scalar), larger ones the numpy loop below;
  both follow one damping schedule (rig.ik.dls_schedule) and take the same steps (tests check
  that they agree).

`DLSSolver` is a layout with its own scratch (one thread at a time), the object to keep when
solving the same effectors every frame (the live pipeline's pins). `solve_dls` is the one-call
convenience: it takes a layout and scratch, or finds the layout in a bounded LRU keyed by the
skeleton object itself and the problem's configuration (thread-safe: the layout is shared,
each call takes a scratch of its own from the entry's pool).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Hashable, Iterable, Sequence

import numpy as np

from rig import kernels
from rig.errors import RigError
from rig.ik.dls_layout import DLSLayout, DLSLoop, DLSScratch
from rig.ik.dls_scalar import solve_scalar
from rig.ik.dls_schedule import KEEP, REVERT, STOP, DampingSchedule
from rig.ik.limits import clamp_rotations
from rig.ik.scalar import goal_position, goal_rotation_rows, solve3
from rig.ik.targets import IKResult, IKTarget, checked_pose, rotation_error
from rig.skeleton import Skeleton
from rig.transforms import cross

__all__ = ["DLSSolver", "solve_layout", "solve_dls", "DLS_LAYOUT_CACHE", "DLSLayoutCache"]


def solve_layout(
    layout: DLSLayout,
    scratch: DLSScratch,
    local_rotations: np.ndarray | Sequence,
    local_translations: np.ndarray | Sequence | None = None,
    targets: Sequence[IKTarget] | None = None,
    iterations: int = 100,
    tolerance: float = 1e-4,
    rotation_tolerance: float = 1e-3,
) -> IKResult:
    """Solve the problem of `layout` from the pose (local_rotations (J, 4), local_translations
    (J, 3) or None for the rest ones) toward the goals of `targets` (same joints and kinds as
    the layout's; default: those), writing only `scratch`. Returns the best pose seen."""
    if scratch.layout is not layout:
        raise RigError("IK: a DLSScratch serves the layout it was made for")
    q, t = checked_pose(layout.skeleton, local_rotations, local_translations, copy=False)
    goals = layout.targets if targets is None else tuple(targets)
    if len(goals) != len(layout.targets) or any(
        (g.position is None) != (s.position is None) or (g.rotation is None) != (s.rotation is None)
        for g, s in zip(goals, layout.targets, strict=True)
    ):
        raise RigError("IK: solve() targets must match the solver's targets (joints and kinds)")
    schedule = DampingSchedule(
        layout.lam2, iterations, tolerance, rotation_tolerance, layout.dofs.n_dof > 0
    )
    if layout.python_loop:
        return solve_scalar(layout, scratch, q, t, local_translations is None, goals, schedule)
    rows = layout.rows
    pos_goal = np.array([goal_position(goals[i].position) for i in rows.pos_t]).reshape(-1, 3)
    rot_goal = None
    if rows.rot_t:
        rot_goal = np.array([goal_rotation_rows(goals[i].rotation) for i in rows.rot_t])
        rot_goal = rot_goal.reshape(-1, 3, 3)
    slots = layout.slots
    q_p = q[slots.joints]  # a copy (fancy index): the loop's working rotations
    _project_start(layout, q_p)
    if slots.base_fk is not None:
        scratch.world[slots.n_slots :] = scratch.place_bases(layout, q, t)
    scratch.fk.local[:, :3, 3] = t[slots.joints]
    best_q = _numpy_loop(layout, scratch, q_p, pos_goal, rot_goal, schedule)
    return schedule.result(q, slots.joints, best_q)


def _project_start(layout: DLSLayout, q_p: np.ndarray) -> None:
    """Project the start rotations q_p (P, 4) (the slots') into the limits, in place."""
    lim = layout.limits
    if lim.hinge_slot.size:
        # pure hinges with their fixed axes at 0: inside the limits iff the rotation from
        # rest has no component on the fixed axes (cheaper than Euler angles)
        delta = kernels.quat_mul(lim.hinge_rest_conj, q_p[lim.hinge_slot])
        if np.abs(delta.reshape(-1).take(lim.hinge_fixed_flat)).max() > 1e-12:
            q_p[lim.hinge_slot] = clamp_rotations(
                q_p[lim.hinge_slot], lim.hinge_rest, lim.hinge_lo, lim.hinge_hi
            )
    if lim.other_slot.size:
        q_p[lim.other_slot] = clamp_rotations(
            q_p[lim.other_slot], lim.other_rest, lim.other_lo, lim.other_hi
        )


def _numpy_loop(
    layout: DLSLayout,
    scratch: DLSScratch,
    q_p: np.ndarray,
    pos_goal: np.ndarray,
    rot_goal: np.ndarray | None,
    schedule: DampingSchedule,
) -> np.ndarray:
    """The loop over numpy arrays: q_p (P, 4) the slots' start rotations (inside the limits,
    overwritten), pos_goal (n_pos, 3), rot_goal (n_rot, 3, 3) or None. Per iteration: a chain
    FK, the errors, and what `schedule` says (keep, undo, stop or one damped step). Returns
    the best rotations (P, 4) (their errors and the iterations are in `schedule`)."""
    world, local, plan = scratch.world, scratch.fk.local, layout.slots.fk
    local_rot, scales = local[:, :3, :3], plan.scales
    lim, dofs = layout.limits, layout.dofs
    act_slot, ranged_slot = dofs.active_slot, lim.ranged_slot
    dquat = scratch.dquat
    dquat[:, :3] = 0.0
    half_omega = dquat[:, :3]
    best_q = q_p.copy()
    while True:
        # chain forward kinematics of the touched joints (their translations are set)
        rot = kernels.quat_to_matrix(q_p, local_rot)
        if scales is not None:
            rot *= scales
        kernels.compose(plan, local, world)
        score, perr, rerr, e_pos, e_rot = _errors(layout, scratch, pos_goal, rot_goal)
        verdict = schedule.judge(score, perr, rerr)
        if verdict & KEEP:
            best_q[:] = q_p
        if verdict & STOP:
            break
        if verdict & REVERT:
            q_p[:] = best_q
            continue
        step = _damped_step(layout, scratch, e_pos, e_rot, schedule.lam2)
        # update q <- q * (omega / 2, 1), normalized: the Cayley retraction of the rotation
        # by omega (same direction, angle 2 atan(|omega| / 2)); cheaper than exp and exact
        # in the limit the solver converges in
        if dofs.full:
            np.multiply(step.reshape(-1, 3), 0.5, out=half_omega)
        else:
            half_omega[dofs.dof_act, dofs.dof_axis] = 0.5 * step
        q_act = kernels.quat_mul(q_p[act_slot], dquat)
        q_p[act_slot] = q_act / np.sqrt(np.einsum("ij,ij->i", q_act, q_act))[:, None]
        if ranged_slot.size:
            q_p[ranged_slot] = clamp_rotations(
                q_p[ranged_slot], lim.ranged_rest, lim.ranged_lo, lim.ranged_hi
            )
    return best_q


def _errors(
    layout: DLSLayout, scratch: DLSScratch, pos_goal: np.ndarray, rot_goal: np.ndarray | None
) -> tuple[float, float, float, np.ndarray, np.ndarray | None]:
    """The errors of the pose in scratch.world: (score: the weighted sum of squares the steps
    minimise, perr / rerr: the worst target's position (metres) / rotation (radians) error,
    e_pos (n_pos, 3) or for a single position target (3,), e_rot (n_rot, 3) or None)."""
    rows, world = layout.rows, scratch.world
    e_rot = None
    if rows.single_pos:
        e_pos = pos_goal[0] - scratch.effector_position
        score = float(e_pos @ e_pos)
        perr = math.sqrt(score)
    elif rows.pos_t:
        e_pos = pos_goal - world[rows.pos_slot, :3, 3]
        sq = np.einsum("ij,ij->i", e_pos, e_pos)
        perr = math.sqrt(sq.max())
        score = float(sq @ rows.pos_w2)
    else:
        perr = score = 0.0
        e_pos = pos_goal  # (0, 3)
    rerr = 0.0
    if rot_goal is not None:
        cur = world[rows.rot_slot, :3, :3]
        if layout.slots.fk.scales is not None:  # the rotation of a scaled joint: unit columns
            cur = cur / np.linalg.norm(cur, axis=-2, keepdims=True)
        e_rot = rotation_error(rot_goal, cur)
        sq = np.einsum("ij,ij->i", e_rot, e_rot)
        rerr = math.sqrt(sq.max())
        score += float(sq @ rows.rot_w2)
    return score, perr, rerr, e_pos, e_rot


def _damped_step(
    layout: DLSLayout,
    scratch: DLSScratch,
    e_pos: np.ndarray,
    e_rot: np.ndarray | None,
    lam2: float,
) -> np.ndarray:
    """The step (n_dof,) radians J^T (J J^T + lambda^2 I)^-1 e, at most max_step per axis.
    J (m, n_dof): rows = effector coordinates, columns = (joint, axis); d position / d angle
    = axis x (effector - joint origin), d orientation / d angle = axis; rows and e scaled by
    the target weights."""
    rows, world = layout.rows, scratch.world
    # axes (n, 3) and origins (n, 3) of the dofs in one gather from the world buffer
    axes_origins = scratch.world_flat.take(layout.dofs.axes_origins)
    axes, origins = axes_origins[0], axes_origins[1]
    if layout.slots.fk.scales is not None:
        axes = axes / np.sqrt(np.sum(axes * axes, axis=1, keepdims=True))
    m_rows = rows.m_rows
    if rows.single_pos:
        # one position target moving every dof: the common case, without masks
        jac = cross(axes, scratch.effector_position - origins).T
        err = e_pos
    else:
        blocks = []
        if rows.pos_t:
            lever = world[rows.pos_slot, :3, 3][:, None, :] - origins[None, :, :]
            blocks.append(cross(axes[None, :, :], lever) * rows.pos_mask)
        if e_rot is not None:
            blocks.append(axes[None, :, :] * rows.rot_mask)
            err = np.concatenate([e_pos.reshape(-1), e_rot.reshape(-1)])
        else:
            err = e_pos.reshape(-1)
        jac = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=0)
        jac = jac.transpose(0, 2, 1).reshape(m_rows, -1)
    if rows.weighted:
        jac = jac * rows.row_w[:, None]
        err = err * rows.row_w
    jjt = jac @ jac.T
    if m_rows == 3:
        step = jac.T @ solve3(jjt, err, lam2)
    else:
        jjt.flat[:: m_rows + 1] += lam2
        step = jac.T @ np.linalg.solve(jjt, err)
    biggest = np.abs(step).max()
    if biggest > layout.max_step:
        step *= layout.max_step / biggest
    return step


class DLSSolver:
    """A damped least squares IK problem laid out once (`layout`, read-only) with the buffers of
    its solves (`scratch`): solve it for any pose and goals with `solve`, one thread at a time
    (give each thread its own solver, or share the layout: `DLSSolver.from_layout`). Build one
    to solve the same effectors every frame (the live pipeline's pins).

    targets      the effectors (their position/rotation are the default goals of `solve`)
    chain_length one value for every target or one per target (see rig.ik.targets)
    damping      lambda = damping * the chain's reach (metres): larger is steadier and slower
    max_step     radians: the largest change of one joint axis per iteration
    loop         "auto": Python floats for small problems (up to 12 touched joints and 1500
                 flops of J J^T: a limb, a 7-joint chain with one or two effectors), numpy
                 otherwise; "python" / "numpy" to choose (the tests compare the two)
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
        *,
        loop: DLSLoop = "auto",
    ) -> None:
        self.layout = DLSLayout.build(
            skeleton, targets, chain_length, locked, limits, damping, max_step, loop=loop
        )
        self.scratch = DLSScratch(self.layout)

    @classmethod
    def from_layout(cls, layout: DLSLayout, scratch: DLSScratch | None = None) -> DLSSolver:
        """A solver of an existing (possibly shared) layout, with a new scratch by default."""
        solver = cls.__new__(cls)
        solver.layout = layout
        solver.scratch = DLSScratch(layout) if scratch is None else scratch
        return solver

    @property
    def skeleton(self) -> Skeleton:
        return self.layout.skeleton

    @property
    def targets(self) -> tuple[IKTarget, ...]:
        return self.layout.targets

    @property
    def effectors(self) -> tuple[int, ...]:
        return self.layout.effectors

    def solve(
        self,
        local_rotations: np.ndarray | Sequence,
        local_translations: np.ndarray | Sequence | None = None,
        targets: Sequence[IKTarget] | None = None,
        iterations: int = 100,
        tolerance: float = 1e-4,
        rotation_tolerance: float = 1e-3,
    ) -> IKResult:
        """Solve from the pose (local_rotations (J, 4), local_translations (J, 3) or None) toward
        the goals of `targets` (same joints and kinds as at construction; default: those)."""
        return solve_layout(
            self.layout,
            self.scratch,
            local_rotations,
            local_translations,
            targets,
            iterations,
            tolerance,
            rotation_tolerance,
        )


class DLSLayoutCache:
    """solve_dls's layouts: a bounded LRU keyed by the skeleton object itself (never its id, so
    a dead skeleton's id cannot alias a new one) and the problem's configuration. Thread-safe:
    the table is guarded by a lock, layouts are immutable and shared, and every call takes a
    scratch of its own from the entry's pool (a new one when another thread holds them all).
    Holds its skeletons alive (at most `capacity` entries)."""

    def __init__(self, capacity: int = 64, pool: int = 2) -> None:
        self.capacity = capacity
        self.pool = pool
        self._lock = threading.Lock()
        self._entries: OrderedDict[Hashable, tuple[DLSLayout, list[DLSScratch]]] = OrderedDict()

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    def layouts(self) -> list[DLSLayout]:
        with self._lock:
            return [layout for layout, _ in self._entries.values()]

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def take(self, key: Hashable) -> tuple[DLSLayout, DLSScratch] | None:
        """The layout cached under `key` and a scratch for one solve (most recently used now),
        or None. Give the scratch back with `give_back`."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                return None
            self._entries.move_to_end(key)
            layout, free = entry
            scratch = free.pop() if free else None
        return layout, DLSScratch(layout) if scratch is None else scratch

    def give_back(self, key: Hashable, layout: DLSLayout, scratch: DLSScratch) -> None:
        """Return a scratch after a solve (adding the layout when it is new; least recently
        used entries go first beyond `capacity`)."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                entry = self._entries[key] = (layout, [])
                while len(self._entries) > self.capacity:
                    self._entries.popitem(last=False)
            if entry[0] is layout and len(entry[1]) < self.pool:
                entry[1].append(scratch)


DLS_LAYOUT_CACHE = DLSLayoutCache()


def _cache_key(
    skeleton: Skeleton,
    targets: list[IKTarget],
    chain_length: int | None | Sequence[int | None],
    locked: tuple,
    limits: bool,
    damping: float,
    max_step: float,
) -> Hashable | None:
    """What a layout depends on (not the goals' values); None when a value is unhashable."""
    key = (
        skeleton,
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
    try:
        hash(key)
    except TypeError:  # an unhashable joint or lock value: no caching
        return None
    return key


def solve_dls(
    skeleton: Skeleton,
    local_rotations: np.ndarray | Sequence,
    local_translations: np.ndarray | Sequence | None = None,
    targets: Sequence[IKTarget] | IKTarget = (),
    chain_length: int | None | Sequence[int | None] = None,
    damping: float = 0.02,
    iterations: int = 100,
    tolerance: float = 1e-4,
    rotation_tolerance: float = 1e-3,
    locked: Iterable[int | str] = (),
    limits: bool = True,
    max_step: float = 0.5,
    *,
    layout: DLSLayout | None = None,
    scratch: DLSScratch | None = None,
) -> IKResult:
    """Damped least squares (Levenberg-Marquardt style) IK with several effectors.

    Each free joint has up to 3 rotational degrees of freedom about its own axes (an axis whose
    limits are min == max is left out, so limits can make a hinge). Per iteration: a chain FK of
    the touched joints, the Jacobian (d position / d angle = axis x (effector - joint),
    d orientation / d angle = axis, rows scaled by the target weights), the step
    J^T (J J^T + lambda^2 I)^-1 e with lambda = damping * the chain's reach (metres), at most
    `max_step` radians per axis, applied as q <- q (omega / 2, 1) normalized, then the limits.
    A step that increases the weighted error is undone and lambda raised (x4 per step; lambda^2
    x LAMBDA2_DOWN after a good one, down to LAMBDA2_FLOOR of its start, so the last steps are
    nearly Gauss-Newton: rig.ik.dls_schedule). chain_length: one value for every target or one
    per target.
    Stops when every target is within tolerance (metres) and rotation_tolerance (radians), when
    the error stops improving (unreachable targets end stretched toward them), or after
    `iterations` steps. Returns the best pose seen; `error` is the worst target's distance.
    Joints the solve does not move come back bit for bit (input rows that are not unit
    quaternions are normalized).

    layout / scratch: a prepared layout of this problem (its configuration wins over the
    arguments) and, optionally, a scratch of that layout to write; by default the layout comes from DLS_LAYOUT_CACHE (per
    skeleton object, effector joints and kinds, weights, chain_length, locked, limits, damping
    and max_step), so repeated calls with new goals skip the setup."""
    target_list = [targets] if isinstance(targets, IKTarget) else list(targets)
    if not target_list:
        q, _ = checked_pose(skeleton, local_rotations, local_translations)
        return IKResult(local_rotations=q, error=0.0, iterations=0, converged=True)
    solve_args = (iterations, tolerance, rotation_tolerance)
    if layout is not None:
        if layout.skeleton is not skeleton:
            raise RigError("IK: solve_dls was given a layout built for another skeleton")
        scratch = DLSScratch(layout) if scratch is None else scratch
        return solve_layout(
            layout, scratch, local_rotations, local_translations, target_list, *solve_args
        )
    if scratch is not None:
        raise RigError("IK: solve_dls takes a scratch only with the layout it belongs to")
    locked = tuple(locked)
    key = _cache_key(skeleton, target_list, chain_length, locked, limits, damping, max_step)
    found = None if key is None else DLS_LAYOUT_CACHE.take(key)
    if found is None:
        new = DLSLayout.build(
            skeleton, target_list, chain_length, locked, limits, damping, max_step
        )
        found = (new, DLSScratch(new))
    layout, scratch = found
    result = solve_layout(
        layout, scratch, local_rotations, local_translations, target_list, *solve_args
    )
    if key is not None:
        DLS_LAYOUT_CACHE.give_back(key, layout, scratch)
    return result
