"""IK pins of the live pipeline: which joints are held where, laid out once per pin layout
and solved every frame on the pipeline's pose buffers.

A `Pin` holds an effector joint at a model-space `target`, or on the floor (`"floor"`: the
joint may not go below its rest height). With grounding on (the default) the character is
first moved down or up so that the lowest floor-pinned foot stands at its rest height
(crouching on the puppet lowers the hips); any floor-pinned foot still below the floor, and
every position pin, is then solved: chains of two (`chain_length=2`, no rotation) with the
analytic two-bone solver (`rig.ik.solve_two_bone`), all such pins in one batched call when
no chain lies under another (else one after the other with `rig.ik.solve_two_bone_chain`);
other pins with one `rig.ik.DLSSolver` (damped least squares), built once per pin layout and
solved each frame. A pin with `solver="dls"` always takes DLS; one with `solver="fast"` is
solved by elastic-energy IK (rig.ik.FASTSolver, warm-started frame to frame; its FASTModel is
built from the character's meshes on the first such pin). Moving a pin's target does not
rebuild anything; changing its kind (joint, floor/position, rotation, chain length, pole,
enabled, solver) lays the pins out again.

Threads: a `PinSolver` belongs to one pipeline and runs on its update thread.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, cast

import numpy as np

from rig import kernels
from rig.correspondence import name_side, name_tokens
from rig.errors import RigError
from rig.ik import (
    DLSSolver,
    FASTModel,
    FASTSolver,
    IKTarget,
    TwoBoneChains,
    solve_two_bone_batch,
    solve_two_bone_chain,
)
from rig.skeleton import apply_limits

if TYPE_CHECKING:
    from rig.skeleton import Skeleton

__all__ = ["FLOOR", "Pin", "PinPlan", "PinSolver", "PinSolverName", "default_pins"]

FLOOR = "floor"
# "auto": two-bone for a chain of two without rotation, else DLS; "dls"; "fast" (position pins)
PinSolverName = Literal["auto", "dls", "fast"]
FAST_ITERATIONS = 20  # local/global steps per frame (the warm start carries on next frame)


@dataclass(frozen=True, kw_only=True)
class Pin:
    """An IK effector: `joint` held at `target` (3,) model-space metres, or `"floor"` (the
    joint stays at or above its rest height), or None (held where it is when enabled).
    `rotation` (4,) optional model-space rotation for position pins (solved by DLS).
    `chain_length` joints above the effector move (2 = two-bone: hip+knee, shoulder+elbow).
    `solver`: "auto", "dls" or "fast" (the module docstring)."""

    joint: str
    target: np.ndarray | str | None = FLOOR
    enabled: bool = True
    rotation: np.ndarray | None = None
    chain_length: int = 2
    pole: np.ndarray | None = None
    solver: PinSolverName = "auto"


def default_pins(skeleton: Skeleton) -> dict[str, Pin]:
    """Feet on the floor (enabled) and hands (disabled) for a humanoid, found by name:
    "l_foot"/"r_foot"/"l_hand"/"r_hand", or names containing foot/ankle and hand/wrist with
    a left/right marker. A joint is only pinned if it has a grandparent (a two-bone chain)."""
    names = list(skeleton.names)
    out: dict[str, Pin] = {}

    def find(words: set[str], side: int) -> str | None:
        best = None
        for n in names:
            t = name_tokens(n)
            if t & words and name_side([n]) == side:
                j = names.index(n)
                p = int(skeleton.parents[j])
                if p >= 0 and int(skeleton.parents[p]) >= 0:
                    # prefer the first (upstream) match: "foot" before "toe"
                    best = best or n
        return best

    for side, prefix in ((1, "l"), (-1, "r")):
        foot = find({"foot", "ankle"}, side)
        if foot:
            out[f"{prefix}_foot"] = Pin(joint=foot, target=FLOOR, enabled=True)
        hand = find({"hand", "wrist"}, side)
        if hand:
            out[f"{prefix}_hand"] = Pin(joint=hand, target=None, enabled=False)
    return out


def pin_kind(p: Pin) -> tuple[object, ...]:
    """What a pin's solver layout depends on (not its target position)."""
    kind = "floor" if isinstance(p.target, str) else ("none" if p.target is None else "pos")
    return (p.joint, p.enabled, kind, p.rotation is None, p.chain_length, p.pole is None, p.solver)


def _is_fast(p: Pin) -> bool:
    """Solved by FAST: asked for, with a position target and no rotation."""
    return p.solver == "fast" and isinstance(p.target, np.ndarray) and p.rotation is None


def _is_two_bone(p: Pin) -> bool:
    return p.solver == "auto" and p.chain_length == 2 and p.rotation is None


class PinPlan:
    """The enabled pins laid out for solving, built once per pin layout (`pin_kind`).

    floor, floor_rest_y   (F,) joints of the floor pins and their rest heights (grounding)
    two_*                 the pins solved by batched two-bone IK (chain_length 2, no
                          rotation): tip/mid/root (N,) joints, rows (N, 4) = root's parent,
                          root, mid's parent, mid; goal (N, 3) and active (N,) buffers
    independent           no chain lies below another's root: all solved from one FK
    dls                   one prepared rig.ik.DLSSolver for the other pins (all at once)
    fast                  one rig.ik.FASTSolver for the FAST pins (fast_names), or None
    """

    def __init__(
        self,
        skeleton: Skeleton,
        pins: dict[str, Pin],
        key: tuple[object, ...],
        rest_world: np.ndarray,
        fast_model: Callable[[], FASTModel] | None = None,
    ) -> None:
        sk = skeleton
        par = sk.parents
        self.pins = tuple(pins.values())
        self.names = tuple(pins)
        self.key = key
        self.rest_y = rest_world[:, 1, 3].copy()
        active = [(n, p) for n, p in pins.items() if p.enabled and p.target is not None]
        floor = [sk.index(p.joint) for _, p in active if isinstance(p.target, str)]
        self.floor = np.array(floor, dtype=np.intp)
        self.floor_rest_y = self.rest_y[self.floor]
        fast = [(n, p) for n, p in active if _is_fast(p)]
        two = [(n, p) for n, p in active if _is_two_bone(p) and not _is_fast(p)]
        rest = [(n, p) for n, p in active if not (_is_two_bone(p) or _is_fast(p))]
        self.two_names = tuple(n for n, _ in two)
        tip = np.array([sk.index(p.joint) for _, p in two], dtype=np.intp)
        for _, p in two:
            j = sk.index(p.joint)
            if par[j] < 0 or par[par[j]] < 0:
                raise RigError(
                    f"pin on {p.joint!r}: a two-bone pin needs a parent and a grandparent joint"
                )
        mid = par[tip].astype(np.intp)
        root = par[mid].astype(np.intp)
        self.two_tip, self.two_mid, self.two_root = tip, mid, root
        self.two_chains = TwoBoneChains.build(sk, tip.tolist())
        self.two_rest_y = self.rest_y[tip]
        self.two_goal = np.zeros((len(two), 3))
        self.two_active = np.zeros(len(two), dtype=bool)
        self.two_has_pole = any(p.pole is not None for _, p in two)
        self.two_limited = bool(np.any(sk.has_limits[root]) or np.any(sk.has_limits[mid]))
        self.independent = _independent(sk, tip.tolist())
        # else solved one by one, a chain nearer the root first: it moves the chains below
        depth = [len(sk.chain(int(r))) for r in root]
        self.two_order = np.argsort(np.array(depth, dtype=np.int64), kind="stable")
        self.dls_names = tuple(n for n, _ in rest)
        self.dls_joints = tuple(sk.index(p.joint) for _, p in rest)
        self.dls = None
        if rest:
            targets = [
                IKTarget(j, position=np.zeros(3), rotation=p.rotation)
                for j, (_, p) in zip(self.dls_joints, rest, strict=True)
            ]
            self.dls = DLSSolver(sk, targets, [p.chain_length for _, p in rest])
        self.fast_names = tuple(n for n, _ in fast)
        self.fast: FASTSolver | None = None
        if fast:
            if fast_model is None:
                raise RigError(
                    f"pin on {fast[0][1].joint!r}: FAST IK needs the character's skinned mesh "
                    "(a pipeline built from a character with meshes)"
                )
            self.fast = FASTSolver(
                fast_model(), [p.joint for _, p in fast], (), [p.chain_length for _, p in fast]
            )
        self.empty = not floor and not two and not rest and not fast


def _independent(skeleton: Skeleton, tips: list[int]) -> bool:
    """True if no two-bone chain (tip, parent, grandparent) lies below another's root, so
    all can be solved at once from one FK."""
    sk = skeleton
    roots = [int(sk.parents[int(sk.parents[j])]) for j in tips]
    if min(roots, default=0) < 0:
        return False
    for a, tip in enumerate(tips):
        above = set(sk.chain(tip))
        for b, root in enumerate(roots):
            if a != b and root in above:
                return False
    return True


class PinSolver:
    """Lays out and solves pins on one pipeline's buffers (module docstring).

    skeleton     the character's Skeleton
    fk_scratch   the pipeline's FK buffers (rig.kernels.FKScratch of skeleton.fk_plan)
    local        (J, 4) local rotations, solved in place
    translations (J, 3) local translations (grounding moves the root's)
    world        (J, 4, 4) joint transforms, left as FK of the solved pose
    rest_world   (J, 4, 4) the rest pose's joint transforms (floor heights)
    """

    def __init__(
        self,
        skeleton: Skeleton,
        fk_scratch: kernels.FKScratch,
        local: np.ndarray,
        translations: np.ndarray,
        world: np.ndarray,
        rest_world: np.ndarray,
        fast_model: Callable[[], FASTModel] | None = None,
    ) -> None:
        self.skeleton = skeleton
        self._fast_model = fast_model  # builds (or returns) the character's FASTModel
        self._fk_plan = skeleton.fk_plan
        self._fk_scratch = fk_scratch
        self._local = local
        self._translations = translations
        self._world = world
        self._rest_world = rest_world
        self._root = int(np.flatnonzero(skeleton.parents < 0)[0])
        self.plan: PinPlan | None = None
        # the compiled FK and palettes load now, with the pipeline, not on its first frame
        kernels.warm()

    def _fk(self, local: np.ndarray, t: np.ndarray, world: np.ndarray) -> np.ndarray:
        return kernels.fk(self._fk_plan, local, t, world, self._fk_scratch)

    def layout(self, pins: dict[str, Pin]) -> PinPlan:
        """The solver layout of the enabled pins, rebuilt only when a pin's kind changes
        (joint, floor/position, rotation, chain length, pole, enabled), not its target.
        RigError for a pin that cannot be solved (no chain above its joint)."""
        values = tuple(pins.values())
        plan = self.plan
        if plan is not None and len(values) == len(plan.pins):
            for x, y in zip(values, plan.pins, strict=True):
                if x is not y:
                    break
            else:
                return plan
        key = tuple(pin_kind(p) for p in values)
        if plan is not None and key == plan.key:
            plan.pins = values  # same layout, new targets: read every frame
            plan.names = tuple(pins)
            return plan
        self.plan = plan = PinPlan(
            self.skeleton, dict(pins), key, self._rest_world, self._fast_model
        )
        return plan

    def solve(self, plan: PinPlan, pins: dict[str, Pin], ground: bool) -> None:
        """Solve `plan` for `pins` on the buffers: the mapped `local` rotations in, the
        pinned pose out (local, translations and world)."""
        sk = self.skeleton
        local = self._local
        t = self._translations
        # FK straight into the output buffer (read before IK changes the pose, then redone)
        world = self._fk(local, t, self._world)
        if plan.floor.size and ground:
            # stand the lowest floor-pinned joint on its rest height
            dy = float(np.min(world[plan.floor, 1, 3] - plan.floor_rest_y))
            if dy != 0.0:
                # the root's local translation is in model space unless it has a parent
                t[self._root, 1] -= dy
                world[:, 1, 3] -= dy
        if plan.two_tip.size:
            # targets (N, 3): floor pins below the floor go straight up onto it
            goal = plan.two_goal
            tip_pos = world[plan.two_tip, :3, 3]
            active = plan.two_active
            for k, name in enumerate(plan.two_names):
                target = pins[name].target
                if isinstance(target, str):
                    y = plan.two_rest_y[k]
                    active[k] = tip_pos[k, 1] < y - 1e-9
                    goal[k, 0], goal[k, 1], goal[k, 2] = tip_pos[k, 0], y, tip_pos[k, 2]
                else:
                    active[k] = True
                    goal[k] = target
            if active.any():
                if plan.independent:
                    self._two_bone_batch(world, plan, active, pins)
                else:
                    for chain in plan.two_order[active[plan.two_order]]:
                        res = solve_two_bone_chain(
                            sk, local, t, tip_joint=int(plan.two_tip[chain]),
                            target=goal[chain], pole=pins[plan.two_names[chain]].pole,
                        )  # fmt: skip
                        local[:] = res.local_rotations
                self._fk(local, t, world)
        if plan.dls is not None:
            targets = []
            for j, name in zip(plan.dls_joints, plan.dls_names, strict=True):
                p = pins[name]
                if isinstance(p.target, str):
                    # a floor pin moves only when below the floor (else its goal is where it is)
                    pos = world[j, :3, 3]
                    position = np.array([pos[0], max(pos[1], plan.rest_y[j]), pos[2]])
                else:
                    position = np.asarray(p.target, dtype=np.float64)  # (3,): it is active
                targets.append(IKTarget(j, position=position, rotation=p.rotation))
            res = plan.dls.solve(local, t, targets=targets, iterations=30)
            local[:] = res.local_rotations
            self._fk(local, t, world)
        if plan.fast is not None:
            # a FAST pin's target is a position (3,) (pin_kind, _is_fast)
            fast_targets = [
                IKTarget(pins[n].joint, position=cast(np.ndarray, pins[n].target))
                for n in plan.fast_names
            ]
            res = plan.fast.solve(local, t, fast_targets, iterations=FAST_ITERATIONS)
            local[:] = res.local_rotations
            self._fk(local, t, world)

    def _two_bone_batch(
        self, world: np.ndarray, plan: PinPlan, active: np.ndarray, pins: dict[str, Pin]
    ) -> None:
        """Analytic two-bone IK (rig.ik.solve_two_bone_batch) for the active chains of `plan`
        at once, from one FK `world` (J, 4, 4)."""
        sel = np.flatnonzero(active)
        pole = None
        if plan.two_has_pole:
            # a pin without a pole keeps its bend plane: pole at its current mid joint
            pole = world[plan.two_mid[sel], :3, 3].copy()
            for r, k in enumerate(sel):
                p = pins[plan.two_names[k]].pole
                if p is not None:
                    pole[r] = p
        res = solve_two_bone_batch(plan.two_chains, world, plan.two_goal[sel], pole, which=sel)
        local = self._local
        local[plan.two_root[sel]] = res.root_rotation
        local[plan.two_mid[sel]] = res.mid_rotation
        if plan.two_limited:
            local[:] = apply_limits(self.skeleton, local)
