"""The layout of a damped least squares IK problem (`DLSLayout`): built once per skeleton,
effectors (joints, kinds, weights) and chain configuration, read-only afterwards, so one layout
serves any number of solves from any number of threads; and `DLSScratch`, the buffers one solve
writes (owned by one caller at a time).

What a layout holds, in the solver's terms (rig.ik.dls):
- slots: the touched joints (effectors and their chains), sorted so parents come first; FK runs
  over them (rig.kernels.fk), the chain roots' parents outside the solve being fixed bases
- degrees of freedom: (joint, axis) pairs of the unlocked chain joints; an axis whose limits
  are min == max is fixed and left out (so limits make a hinge)
- target rows: which rows of the Jacobian each effector owns, their weights, and which dofs
  move each effector
- limits: the start pose is projected into the limits (zero-limited hinges by a cheap test
  first); joints with a real range are clamped after every step
- the Python-float loop's layout (`ScalarLayout`, for small problems: rig.ik.dls_scalar)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from rig import kernels
from rig.errors import RigError
from rig.ik.limits import CONJ, limit_bounds
from rig.ik.targets import IKTarget, chain_above, joint_index, locked_joints
from rig.skeleton import Skeleton

__all__ = ["DLSLayout", "DLSScratch", "DLSLoop", "ScalarLayout"]

DLSLoop = Literal["auto", "python", "numpy"]

# The Python-float loop runs problems up to this much J J^T work (m_rows^2 * n_dof flops) and
# this many touched joints (measured on bench/bench_ik.py: even at about 12 joints)
_SMALL_WORK = 1500
_SMALL_SLOTS = 12


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# shared empty arrays: most layouts have empty groups (no ranged joints, no rotation targets)
_EMPTY_INDEX = _ro(np.zeros(0, dtype=np.int64))
_EMPTY_ROWS = {w: _ro(np.zeros((0, w))) for w in (3, 4)}


def _index(values: Sequence[int]) -> np.ndarray:
    """A read-only int64 index array of a list (shape (n,) even when empty)."""
    return _ro(np.array(values, dtype=np.int64)) if values else _EMPTY_INDEX


def _rows(values: list, width: int) -> np.ndarray:
    """A read-only float64 (n, width) array of a list of rows (shape (0, width) when empty)."""
    if not values and width in _EMPTY_ROWS:
        return _EMPTY_ROWS[width]
    return _ro(np.array(values, dtype=np.float64).reshape(len(values), width))


def _run_or_index(idx: list[int]) -> slice | np.ndarray:
    """A contiguous ascending index as a slice (cheaper than fancy indexing in the loops)."""
    if idx and idx == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return _index(idx)


class Slots(NamedTuple):
    """The touched joints. joints (P,) sorted skeleton indices; fk: their FK plan (bases: the
    chain roots' parents outside the solve); base_fk: the FK plan of the bases' ancestors (to
    place the bases from the pose), None without bases; base_slots (B,) each base's slot in
    base_fk; pose_index: joints as a slice when contiguous (reads and writes of a (J, 4) pose);
    n_slots: P. (The parts of a layout are named tuples: immutable, and cheap to build.)"""

    joints: np.ndarray
    fk: kernels.FKPlan
    base_fk: kernels.FKPlan | None
    base_slots: np.ndarray
    pose_index: slice | np.ndarray
    n_slots: int


class Dofs(NamedTuple):
    """Degrees of freedom: n_dof of them; active (A,) the unlocked chain joints, active_slot
    their slots (a slice when contiguous); per dof: dof_act (its active joint), dof_slot,
    dof_axis (0, 1, 2); full: every active joint has 3 dofs; axes_origins (2, n_dof, 3) flat
    indices into the world buffer of each dof's axis (world[slot, :3, axis]) and origin."""

    n_dof: int
    active: tuple[int, ...]
    active_slot: slice | np.ndarray
    dof_joint: tuple[int, ...]
    dof_act: np.ndarray
    dof_slot: np.ndarray
    dof_axis: np.ndarray
    full: bool
    axes_origins: np.ndarray


class TargetRows(NamedTuple):
    """Jacobian rows. pos_t, rot_t: indices of the targets with a position / rotation; their
    effector slots pos_slot, rot_slot; masks (n, n_dof, 1): which dofs move each effector;
    squared weights pos_w2, rot_w2 (of the score) and row_w (m_rows,) the weight of each
    Jacobian row (rotation rows: weight * rotation_weight); single_pos: one position target
    moved by every dof (the common case, without masks); moved_by: per target, its dofs."""

    pos_t: tuple[int, ...]
    rot_t: tuple[int, ...]
    pos_slot: np.ndarray
    rot_slot: np.ndarray
    pos_mask: np.ndarray
    rot_mask: np.ndarray
    pos_w: np.ndarray
    rot_w: np.ndarray
    pos_w2: np.ndarray
    rot_w2: np.ndarray
    row_w: np.ndarray
    m_rows: int
    weighted: bool
    single_pos: bool
    moved_by: tuple[tuple[int, ...], ...]


class Limits(NamedTuple):
    """Limit handling by slot. hinge_*: zero-limited pure hinges, checked at the start by the
    components of conj(rest) q on their fixed axes (hinge_fixed_flat: flat indices into the
    (n, 4) deltas); other_*: every other limited joint, projected at the start; ranged_*:
    joints with a real range, clamped after every step. rest (n, 4), lo/hi (n, 3) radians."""

    hinge_slot: np.ndarray
    hinge_rest: np.ndarray
    hinge_rest_conj: np.ndarray
    hinge_lo: np.ndarray
    hinge_hi: np.ndarray
    hinge_fixed_flat: np.ndarray
    other_slot: np.ndarray
    other_rest: np.ndarray
    other_lo: np.ndarray
    other_hi: np.ndarray
    ranged: tuple[int, ...]
    ranged_slot: np.ndarray
    ranged_rest: np.ndarray
    ranged_lo: np.ndarray
    ranged_hi: np.ndarray


class ScalarLayout(NamedTuple):
    """The Python-float loop's layout (rig.ik.dls_scalar), all tuples of Python numbers.

    parents      per slot, its parent's index in the loop's world list: a slot, a base (P + b)
                 or the identity entry after the bases (P + B, the model space)
    scales       per slot, its rest scale (3-tuple), or None when all are 1
    quat_fk      every joint of the skeleton has unit scale: FK composes quaternions
                 (rig.ik.scalar.fk_quat_rows)
    dofs         per dof, (slot, axis); moves: per slot, how a step turns it (see
                 rig.ik.scalar.stepped), None without dofs
    hinges       per zero-limited hinge: (slot, the linear forms of its fixed-axis components)
    rest_t       the slots' rest translations; position_only: slots whose rotation nothing reads
    pos, rot     per target row: (effector slot, weight, the dofs that move it)
    ranged       slot -> (rest, lo, hi) of the joints clamped after each step
    """

    parents: tuple[int, ...]
    scales: tuple[tuple[float, ...], ...] | None
    quat_fk: bool
    dofs: tuple[tuple[int, int], ...]
    moves: tuple[tuple[int, ...] | None, ...]
    hinges: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...]
    rest_t: tuple[tuple[float, ...], ...]
    position_only: frozenset[int]
    pos: tuple[tuple[int, float, tuple[int, ...]], ...]
    rot: tuple[tuple[int, float, tuple[int, ...]], ...]
    ranged: dict[int, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]]


@dataclass(frozen=True, eq=False, kw_only=True)
class DLSLayout:
    """A damped least squares problem laid out once (read-only; share it between threads).
    Build it with `DLSLayout.build`; solve it with rig.ik.dls.solve_layout (or a DLSSolver).

    skeleton, targets (the default goals), effectors (their joints), max_step (radians per
    axis and step), lam2 (the start value of lambda^2, (damping * reach)^2; its schedule:
    rig.ik.dls_schedule), python_loop (the small problems' Python-float loop, else numpy),
    and the parts described in the module docstring.
    """

    skeleton: Skeleton
    targets: tuple[IKTarget, ...]
    effectors: tuple[int, ...]
    max_step: float
    lam2: float
    python_loop: bool
    slots: Slots
    dofs: Dofs
    rows: TargetRows
    limits: Limits
    scalar: ScalarLayout | None

    @classmethod
    def build(
        cls,
        skeleton: Skeleton,
        targets: Sequence[IKTarget] | IKTarget,
        chain_length: int | None | Sequence[int | None] = None,
        locked: Iterable[int | str] = (),
        limits: bool = True,
        damping: float = 0.02,
        max_step: float = 0.5,
        *,
        loop: DLSLoop = "auto",
    ) -> DLSLayout:
        """The layout of the problem: targets (their position/rotation are the default goals),
        chain_length one value for every target or one per target (rig.ik.targets), locked
        joints never move, limits=True keeps every moved joint inside the skeleton's limits,
        lambda = damping * the chain's reach (metres), max_step radians per axis and step;
        loop: "auto" (Python floats for small problems), or "python" / "numpy" to choose."""
        target_list = [targets] if isinstance(targets, IKTarget) else list(targets)
        if not target_list:
            raise RigError("IK: DLSSolver needs at least one target")
        for tg in target_list:
            if tg.position is None and tg.rotation is None:
                raise RigError(
                    f"IK: the target on joint {tg.joint!r} has neither position nor rotation"
                )
        nt = len(target_list)
        if chain_length is None or isinstance(chain_length, (int, np.integer)):
            lengths: list[int | None] = [chain_length] * nt
        else:
            lengths = list(chain_length)
            if len(lengths) != nt:
                raise RigError(f"IK: {len(lengths)} chain lengths for {nt} targets")
        locked_set = locked_joints(skeleton, locked)
        effectors = [joint_index(skeleton, tg.joint) for tg in target_list]
        moving: list[list[int]] = []
        for tg, e, n in zip(target_list, effectors, lengths, strict=True):
            chain = chain_above(skeleton, e, n)
            moving.append([e, *chain] if tg.rotation is not None else chain)
        slots = _slots(skeleton, effectors, moving)
        slot = {int(j): k for k, j in enumerate(slots.joints.tolist())}
        active = sorted({j for c in moving for j in c} - locked_set)
        lim = _Classified(skeleton, active, limits)
        dofs = _dofs(active, lim, slot)
        rows = _target_rows(target_list, effectors, moving, dofs, slot)
        limit_layout = _limits(skeleton, lim, slot)
        bone = skeleton.bone_lengths
        reach = 0.0
        for e, c in zip(effectors, moving, strict=True):
            path = [e, *[j for j in c if j != e]]
            reach = max(reach, float(bone[path[:-1]].sum()))
        python_loop = (
            slots.n_slots <= _SMALL_SLOTS and rows.m_rows**2 * max(dofs.n_dof, 1) <= _SMALL_WORK
        )
        if loop != "auto":
            python_loop = loop == "python"
        scalar = _scalar(skeleton, slots, dofs, rows, limit_layout, slot) if python_loop else None
        return cls(
            skeleton=skeleton,
            targets=tuple(target_list),
            effectors=tuple(effectors),
            max_step=float(max_step),
            lam2=(damping * max(reach, 1e-3)) ** 2,
            python_loop=python_loop,
            slots=slots,
            dofs=dofs,
            rows=rows,
            limits=limit_layout,
            scalar=scalar,
        )


class DLSScratch:
    """The buffers one solve of a layout writes (own one per thread; a DLSSolver owns one).

    base_world, base_scratch: the FK of the bases' ancestors (when there are bases); for the
    numpy loop (not layout.python_loop) also world (P + B, 4, 4), the slots' model-space
    transforms then the bases', with world_flat its flat view and effector_position the first
    position target's origin in it; fk: the FK scratch; dquat (A, 4) the step as quaternions
    (q (omega / 2, 1))."""

    def __init__(self, layout: DLSLayout) -> None:
        self.layout = layout  # the layout these buffers are shaped for
        slots = layout.slots
        self.base_world: np.ndarray | None = None
        self.base_scratch: kernels.FKScratch | None = None
        if slots.base_fk is not None:
            self.base_world = np.empty((slots.base_fk.num_rows, 4, 4))
            self.base_scratch = kernels.FKScratch(slots.base_fk)
        if layout.python_loop:  # the Python-float loop keeps its world in lists
            return
        self.world = np.empty((slots.fk.num_rows, 4, 4))
        self.world[slots.n_slots :] = np.eye(4)
        self.world_flat = self.world.reshape(-1)  # a view: the same memory
        self.fk = kernels.FKScratch(slots.fk)
        pos_slot = layout.rows.pos_slot
        self.effector_position = self.world[int(pos_slot[0]), :3, 3] if pos_slot.size else None
        self.dquat = np.zeros((len(layout.dofs.active), 4))
        self.dquat[:, 3] = 1.0

    def place_bases(self, layout: DLSLayout, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The bases' model-space transforms (B, 4, 4) for the pose q (J, 4), t (J, 3)."""
        slots = layout.slots
        if slots.base_fk is None or self.base_world is None or self.base_scratch is None:
            return np.zeros((0, 4, 4))
        anc = slots.base_fk.joints
        world = kernels.fk(slots.base_fk, q[anc], t[anc], self.base_world, self.base_scratch)
        return world[slots.base_slots]


# ----------------------------------------------------------------------------- builders


def _slots(skeleton: Skeleton, effectors: list[int], moving: list[list[int]]) -> Slots:
    touched = sorted({*effectors, *(j for c in moving for j in c)})
    scales = None if skeleton.unit_scales else skeleton.rest_scales
    plan = kernels.fk_plan(skeleton.parents, scales, touched)
    base_fk = None
    base_slots = np.zeros(0, dtype=np.intp)
    if plan.bases.size:
        ancestors = sorted({a for b in plan.bases.tolist() for a in skeleton.chain(b)})
        base_fk = kernels.fk_plan(skeleton.parents, scales, ancestors)
        base_slots = np.searchsorted(base_fk.joints, plan.bases)
    return Slots(plan.joints, plan, base_fk, _ro(base_slots), _run_or_index(touched), len(touched))


class _Classified:
    """The active joints' limits, classified (build-time only)."""

    def __init__(self, skeleton: Skeleton, active: list[int], limits: bool) -> None:
        has_limits = skeleton.has_limits[active].tolist() if limits else [False] * len(active)
        act_limits = skeleton.limits[active].tolist()
        self.of = dict(zip(active, act_limits, strict=True))
        self.fixed: dict[int, list[bool]] = {}
        self.limited: list[int] = []
        self.ranged: list[int] = []
        for j, lim_j, limited_j in zip(active, act_limits, has_limits, strict=True):
            fixed = [limited_j and lo == hi for lo, hi in lim_j]  # NaN == NaN is False
            self.fixed[j] = fixed
            if limited_j:
                self.limited.append(j)
                free = [math.isnan(lo) and math.isnan(hi) for lo, hi in lim_j]
                # a pure hinge (or a fixed joint) never leaves its limits: no clamp per step
                if not (all(fixed) or (sum(fixed) == 2 and sum(free) == 1)):
                    self.ranged.append(j)


def _dofs(active: list[int], lim: _Classified, slot: dict[int, int]) -> Dofs:
    dof_joint: list[int] = []
    dof_axis: list[int] = []
    for j in active:
        fixed = lim.fixed[j]
        dof_axis.extend(a for a in range(3) if not fixed[a])
        dof_joint.extend(j for a in range(3) if not fixed[a])
    act_pos = {j: k for k, j in enumerate(active)}
    dof_slot = [slot[j] for j in dof_joint]
    # (2, n_dof, 3): flat indices of world[slot, :3, axis] and world[slot, :3, 3]
    axes_origins = np.array(
        [
            [
                [16 * s + 4 * r + a for r in range(3)]
                for s, a in zip(dof_slot, dof_axis, strict=True)
            ],
            [[16 * s + 4 * r + 3 for r in range(3)] for s in dof_slot],
        ],
        dtype=np.int64,
    ).reshape(2, len(dof_slot), 3)
    return Dofs(
        n_dof=len(dof_joint),
        active=tuple(active),
        active_slot=_run_or_index([slot[j] for j in active]),
        dof_joint=tuple(dof_joint),
        dof_act=_index([act_pos[j] for j in dof_joint]),
        dof_slot=_index(dof_slot),
        dof_axis=_index(dof_axis),
        full=len(dof_joint) == 3 * len(active),
        axes_origins=_ro(axes_origins),
    )


def _target_rows(
    targets: list[IKTarget],
    effectors: list[int],
    moving: list[list[int]],
    dofs: Dofs,
    slot: dict[int, int],
) -> TargetRows:
    pos_t = tuple(i for i, tg in enumerate(targets) if tg.position is not None)
    rot_t = tuple(i for i, tg in enumerate(targets) if tg.rotation is not None)
    chain_sets = [set(c) for c in moving]
    influence = [[float(dj in cs) for dj in dofs.dof_joint] for cs in chain_sets]
    pos_w = [float(targets[i].weight) for i in pos_t]
    rot_w = [float(targets[i].weight * targets[i].rotation_weight) for i in rot_t]
    row_w = [w for w in pos_w for _ in range(3)] + [w for w in rot_w for _ in range(3)]
    pos_w_a, rot_w_a = _index_f(pos_w), _index_f(rot_w)
    return TargetRows(
        pos_t=pos_t,
        rot_t=rot_t,
        pos_slot=_index([slot[effectors[i]] for i in pos_t]),
        rot_slot=_index([slot[effectors[i]] for i in rot_t]),
        pos_mask=_rows([influence[i] for i in pos_t], dofs.n_dof)[:, :, None],
        rot_mask=_rows([influence[i] for i in rot_t], dofs.n_dof)[:, :, None],
        pos_w=pos_w_a,
        rot_w=rot_w_a,
        pos_w2=_ro(pos_w_a**2),
        rot_w2=_ro(rot_w_a**2),
        row_w=_index_f(row_w),
        m_rows=len(row_w),
        weighted=any(w != 1.0 for w in row_w),
        single_pos=len(targets) == 1 and not rot_t and all(map(bool, influence[0])),
        moved_by=tuple(tuple(d for d, x in enumerate(row) if x) for row in influence),
    )


def _index_f(values: list[float]) -> np.ndarray:
    return _ro(np.array(values, dtype=np.float64))


def _limits(skeleton: Skeleton, lim: _Classified, slot: dict[int, int]) -> Limits:
    limited = lim.limited
    lo, hi = limit_bounds(skeleton, np.array(limited, dtype=np.int64))
    lo_l, hi_l = lo.tolist(), hi.tolist()
    rest_l = skeleton.rest_rotations[limited].tolist()
    # zero-limited hinges: every axis fixed at 0 or unlimited (and not ranged)
    zero_hinges = [
        k
        for k, j in enumerate(limited)
        if j not in lim.ranged
        and all((a == b == 0.0) or (math.isnan(a) and math.isnan(b)) for a, b in lim.of[j])
    ]
    others = [k for k in range(len(limited)) if k not in zero_hinges]
    ranged = [limited.index(j) for j in lim.ranged]
    fixed_flat = [
        4 * n + a
        for n, k in enumerate(zero_hinges)
        for a in range(3)
        if lim.of[limited[k]][a][0] == 0.0
    ]

    def pick(rows: list, which: list[int], width: int) -> np.ndarray:
        return _rows([rows[k] for k in which], width)

    hinge_rest = pick(rest_l, zero_hinges, 4)
    return Limits(
        hinge_slot=_index([slot[limited[k]] for k in zero_hinges]),
        hinge_rest=hinge_rest,
        hinge_rest_conj=_ro(hinge_rest * CONJ),
        hinge_lo=pick(lo_l, zero_hinges, 3),
        hinge_hi=pick(hi_l, zero_hinges, 3),
        hinge_fixed_flat=_index(fixed_flat),
        other_slot=_index([slot[limited[k]] for k in others]),
        other_rest=pick(rest_l, others, 4),
        other_lo=pick(lo_l, others, 3),
        other_hi=pick(hi_l, others, 3),
        ranged=tuple(lim.ranged),
        ranged_slot=_index([slot[j] for j in lim.ranged]),
        ranged_rest=pick(rest_l, ranged, 4),
        ranged_lo=pick(lo_l, ranged, 3),
        ranged_hi=pick(hi_l, ranged, 3),
    )


def _scalar(
    skeleton: Skeleton,
    slots: Slots,
    dofs: Dofs,
    rows: TargetRows,
    limits: Limits,
    slot: dict[int, int],
) -> ScalarLayout:
    n_p = slots.n_slots
    identity = slots.fk.num_rows  # the model-space entry after the bases
    parents = tuple(identity if p < 0 else p for p in slots.fk.parent_row.tolist())
    hinges = []
    fixed_flat = set(limits.hinge_fixed_flat.tolist())
    for k, (s, (x, y, z, w)) in enumerate(
        zip(limits.hinge_slot.tolist(), limits.hinge_rest.tolist(), strict=True)
    ):
        # (a q)_x, _y, _z for a = conj(rest) = (ax, ay, az, aw), as forms in (qx, qy, qz, qw)
        ax, ay, az, aw = -x, -y, -z, w
        forms = ((aw, -az, ay, ax), (az, aw, -ax, ay), (-ay, ax, aw, az))
        hinges.append((s, tuple(forms[a] for a in range(3) if 4 * k + a in fixed_flat)))
    dof_slot, dof_axis = dofs.dof_slot.tolist(), dofs.dof_axis.tolist()
    rot_slot = rows.rot_slot.tolist()
    # slots whose rotation nothing reads: no dof, no child slot, no rotation target
    read_rotation = {*dof_slot, *parents, *rot_slot}
    # per active joint: the step index of its x, y, z axis (n_dof for a fixed axis: the loop
    # appends a zero there), and how a step moves its rotation (see scalar.stepped)
    dof_index = {(j, a): d for d, (j, a) in enumerate(zip(dofs.dof_joint, dof_axis, strict=True))}
    moves: list[tuple[int, ...] | None] = [None] * n_p
    for j in dofs.active:
        axes_j = [dof_index.get((j, a), dofs.n_dof) for a in range(3)]
        free = [a for a in range(3) if axes_j[a] < dofs.n_dof]
        moves[slot[j]] = (free[0], axes_j[free[0]]) if len(free) == 1 else (3, *axes_j)
    pos_slot = rows.pos_slot.tolist()
    pos_w, rot_w = rows.pos_w.tolist(), rows.rot_w.tolist()
    scales = slots.fk.scales
    return ScalarLayout(
        parents=parents,
        scales=None if scales is None else tuple(map(tuple, scales[:, 0, :].tolist())),
        quat_fk=skeleton.unit_scales,
        dofs=tuple(zip(dof_slot, dof_axis, strict=True)),
        moves=tuple(moves),
        hinges=tuple(hinges),
        rest_t=tuple(map(tuple, skeleton.rest_translations[slots.joints].tolist())),
        position_only=frozenset(set(range(n_p)) - read_rotation),
        pos=tuple((pos_slot[k], pos_w[k], rows.moved_by[i]) for k, i in enumerate(rows.pos_t)),
        rot=tuple((rot_slot[k], rot_w[k], rows.moved_by[i]) for k, i in enumerate(rows.rot_t)),
        ranged={
            slot[j]: (tuple(rest), tuple(lo), tuple(hi))
            for j, rest, lo, hi in zip(
                limits.ranged,
                limits.ranged_rest.tolist(),
                limits.ranged_lo.tolist(),
                limits.ranged_hi.tolist(),
                strict=True,
            )
        },
    )
