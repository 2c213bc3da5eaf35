"""Elastic-energy IK: FAST (Jacobson et al. 2012, "Fast Automatic Skinning Transformations").

The user's handles (joints held at targets, or points of the skin: vertices held at targets)
are met by the bones' transforms that minimise the as-rigid-as-possible energy of the
linear-blend-skinned mesh, in the space of the skinning transformations (rig.ik.fast_setup:
Q, H, the rotation clusters, precomputed once per character in a `FASTModel`).

Which bones move: for each handle the effector bone (the joint, or the bone weighing most on
the vertex) and the `chain_length` joints above it (None: up to the root) are FREE: each
gets a full affine transform T_j (3, 4). Every other bone below a free one follows its
nearest free ancestor rigidly (T_d = T_a X_d with X_d = T_a^-1 T_d of the start pose, linear
in T_a: the hand and fingers turn with the forearm); bones above no free one keep the start
pose. So the unknowns are T_S (4 s, 3) of the s free bones, T_all = Phi T_S + T_fixed.

Hard (Lagrange) constraints, all linear in T_S: each free bone's joint stays on its parent
bone (T_parent [c_j, 1] = T_j [c_j, 1], c_j the bind position: the skeleton stays
connected); a free root keeps its joint where it is (an `IKResult` holds rotations only);
each handle: T_e [c_e, 1] = target (a joint) or M_i T = target (a vertex). A soft term,
`rigidity` x the bone's share of the energy, pulls each free bone's 3x3 toward its nearest
rotation (the paper's skeleton bones are rigid too; it keeps bone lengths, so the
projection below moves the handles little).

Each solve alternates the local step (the best rotation of each cluster, the rotation
nearest S_k^T, and the nearest rotation of each free bone: rig.ik.fast_rotations, an SVD
for the first step, then a warm-started compiled iteration) and the global step (one
linear solve with the KKT matrix, inverted once per solve: only its right-hand side
changes; the step is over-relaxed), from the previous solve's T_S (a `FASTScratch`,
caller-owned: the warm start) or else the DLS answer's, until no entry of T_S changes by
more than `step_tolerance`.

To an `IKResult` (the type every rig.ik solver returns): each free bone's 3x3 is projected
onto its nearest rotation (polar decomposition, SVD), then turned by the smallest rotation
that points it at its next joint toward the handle where the affine solution put that joint
(bone lengths are kept, so this is where the effector would be with rigid bones); the
model-space rotations become local rotations through the hierarchy (parent^T child), joint
limits applied. Because that projection can leave a joint handle a few millimetres short, the
result is then polished by a few damped-least-squares steps on the same chains (rig.ik.dls)
when a joint handle is further than `tolerance`; if even that misses (a target out of reach:
the affine solution met it by stretching bones), the plain DLS answer from the start pose is
returned when it gets closer. Vertex handles are not polished (their error is measured on the
linear-blend-skinned vertex and reported in `error`).

Conventions are those of rig.transforms; local scales are taken as 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig import kernels
from rig.errors import RigError
from rig.ik.dls import DLSSolver
from rig.ik.fast_rotations import fit_rotations, nearest_rotations
from rig.ik.fast_setup import FASTModel
from rig.ik.targets import IKResult, IKTarget, chain_above, checked_pose, joint_index
from rig.kernels import matrix_to_quat, quat_to_matrix
from rig.skeleton import apply_limits

__all__ = ["SkinHandle", "FASTLayout", "FASTScratch", "FASTSolver", "solve_fast"]

DEFAULT_RIGIDITY = 0.1  # the bone term's weight against the bone's share of the skin energy
# Over-relaxation of the global step (T <- T + w (T_step - T)): local/global ARAP creeps
# along its valley; w = 1.7 took half the steps to the same energy on the default character
DEFAULT_RELAXATION = 1.7


@dataclass(frozen=True)
class SkinHandle:
    """A point of the skin held at a target: bind-pose vertex index `vertex` (of the
    character's meshes concatenated in mesh order, as `FASTModel.positions`) and `position`
    (3,) model-space metres."""

    vertex: int
    position: np.ndarray | Sequence[float]


@dataclass(frozen=True, eq=False)
class FASTLayout:
    """One FAST problem laid out (which bones are free, which constraints), read-only.

    model        the character's FASTModel
    free         (s,) int64 the free bones, parents first; slot (B,) their index or -1
    anchor       (B,) int64 each bone's nearest free ancestor (itself if free; -1: fixed)
    joints       (h,) int64 joint handles' joints; vertices (n,) int64 skin handles' vertices
    links        (l, 2) int64 (free bone, its parent) pairs: the connectivity constraints
    aim          (s,) int64 each free bone's next joint toward a handle (-1: none)
    chains       the chain_length of each joint handle (for the DLS polish)
    polish       DLSSolver on the joint handles and their chains (None without joint handles)
    """

    model: FASTModel
    free: np.ndarray
    slot: np.ndarray
    anchor: np.ndarray
    joints: np.ndarray
    vertices: np.ndarray
    links: np.ndarray
    aim: np.ndarray
    chains: tuple[int | None, ...]
    polish: DLSSolver | None

    @classmethod
    def build(
        cls,
        model: FASTModel,
        joints: Sequence[int | str],
        vertices: Sequence[int] = (),
        chain_length: int | None | Sequence[int | None] = 2,
    ) -> FASTLayout:
        """The layout of handles on `joints` and skin `vertices`; chain_length: one value for
        every handle or one per handle (joints first, then vertices). RigError for a handle
        on the root joint, a joint handled twice, or a vertex out of range."""
        sk = model.skeleton
        jidx = [joint_index(sk, j) for j in joints]
        if len(set(jidx)) != len(jidx):
            raise RigError("FAST IK: a joint has two handles; give each joint one target")
        nv = len(model.positions)
        vidx = [int(v) for v in vertices]
        bad = [v for v in vidx if not 0 <= v < nv]
        if bad:
            raise RigError(f"FAST IK: skin vertices {bad[:5]} out of range (mesh has {nv})")
        n = len(jidx) + len(vidx)
        if n == 0:
            raise RigError("FAST IK: give at least one joint or skin handle")
        lengths = list(chain_length) if isinstance(chain_length, Sequence) else [chain_length] * n
        if len(lengths) != n:
            raise RigError(f"FAST IK: {len(lengths)} chain lengths for {n} handles")
        # a skin handle's effector: the bone weighing most on its vertex
        effectors = jidx + [int(np.argmax(model.weights[v])) for v in vidx]
        for j in jidx:
            if sk.parents[j] < 0:
                raise RigError(
                    f"FAST IK: joint {sk.names[j]!r} is a root; IK turns joints and never "
                    "moves a root (move the character instead)"
                )
        free_set: set[int] = set()
        aim = np.full(sk.num_joints, -1, dtype=np.int64)
        for e, length in zip(effectors, lengths, strict=True):
            chain = chain_above(sk, e, length)
            free_set.update(chain)
            free_set.add(e)
            below = e
            for j in chain:  # parent first: each points at the joint below it on the path
                aim[j] = below
                below = j
        free = np.array(sorted(free_set), dtype=np.int64)
        slot = np.full(sk.num_joints, -1, dtype=np.int64)
        slot[free] = np.arange(len(free))
        anchor = np.full(sk.num_joints, -1, dtype=np.int64)
        for j in range(sk.num_joints):  # parents come first
            p = int(sk.parents[j])
            anchor[j] = j if slot[j] >= 0 else (anchor[p] if p >= 0 else -1)
        links = np.array(
            [(j, int(sk.parents[j])) for j in free if sk.parents[j] >= 0], dtype=np.int64
        ).reshape(-1, 2)
        polish = None
        if jidx:
            targets = [IKTarget(j, position=np.zeros(3)) for j in jidx]
            polish = DLSSolver(sk, targets, lengths[: len(jidx)])
        return cls(
            model=model,
            free=free,
            slot=slot,
            anchor=anchor,
            joints=np.array(jidx, dtype=np.int64),
            vertices=np.array(vidx, dtype=np.int64),
            links=links,
            aim=aim[free],
            chains=tuple(lengths[: len(jidx)]),
            polish=polish,
        )


class FASTScratch:
    """A FAST solve's warm start, one per caller (thread): the free bones' transforms T_S
    (4 s, 3) of the last solve of `layout`, and what that solve took (iterations of the
    local/global loop, and of the DLS polish)."""

    def __init__(self, layout: FASTLayout) -> None:
        self.layout = layout
        self.transforms: np.ndarray | None = None
        # the local step's last rotations (C + s, 4) quaternions: its warm start
        self.rotations: np.ndarray | None = None
        self.iterations = 0
        self.polish_iterations = 0
        sk = layout.model.skeleton
        self.world = np.zeros((sk.num_joints, 4, 4))  # FK of the pose at hand (J, 4, 4)
        self.fk = kernels.FKScratch(sk.fk_plan)

    def forward_kinematics(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The joints' model transforms (J, 4, 4) of local rotations q (J, 4) and translations
        t (J, 3), into `world` (the compiled FK kernel; overwritten by the next call)."""
        sk = self.layout.model.skeleton
        return kernels.fk(sk.fk_plan, q, t, self.world, self.fk)

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from its start pose)."""
        self.transforms = None
        self.rotations = None


class _Problem:
    """One solve's reduced system (module docstring): Phi, the fixed part, the reduced
    matrices and the LU-factored KKT matrix. Built per solve (the start pose changes it)."""

    def __init__(
        self, layout: FASTLayout, palette: np.ndarray, world: np.ndarray, rigidity: float
    ) -> None:
        model = layout.model
        b, s = model.skeleton.num_joints, len(layout.free)
        self.s = s
        phi4 = np.zeros((b, s, 4, 4))
        fixed_rows = np.zeros((b, 4, 3))  # the fixed bones' T_d^T; 0 for the others
        anchor, slot = layout.anchor, layout.slot
        free = layout.free
        phi4[free, slot[free]] = np.eye(4)
        tied = np.flatnonzero((anchor >= 0) & (slot < 0))
        if tied.size:
            rel = np.linalg.solve(palette[anchor[tied]], palette[tied])  # X_d (n, 4, 4)
            phi4[tied, slot[anchor[tied]]] = np.swapaxes(rel, 1, 2)
        still = np.flatnonzero(anchor < 0)
        fixed_rows[still] = np.swapaxes(palette[still, :3, :], 1, 2)
        self.phi = phi = phi4.transpose(0, 2, 1, 3).reshape(4 * b, 4 * s)
        self.fixed = fixed = fixed_rows.reshape(4 * b, 3)
        q = model.quadratic
        qs = phi.T @ q @ phi
        self.linear = phi.T @ (q @ fixed)  # (4s, 3)
        self.cov = model.covariance @ phi  # (3C, 4s)
        self.cov_fixed = model.covariance @ fixed  # (3C, 3)
        # the rigidity weight of each free bone's 3x3 rows: its share of the energy's diagonal
        diag = np.diag(qs).reshape(s, 4)[:, :3].mean(axis=1)
        self.bone_weight = rigidity * diag
        self.reg = 1e-9 * float(np.trace(qs)) / max(4 * s, 1)
        system = qs.copy()
        rows = (4 * np.arange(s)[:, None] + np.arange(3)).ravel()
        system[rows, rows] += np.repeat(self.bone_weight, 3)
        system[np.diag_indices(4 * s)] += self.reg
        c, d = _constraints(layout, phi, fixed, world)
        n, m = 4 * s, len(c)
        kkt = np.zeros((n + m, n + m))
        kkt[:n, :n], kkt[:n, n:], kkt[n:, :n] = system, c.T, c
        # the inverse, once per solve: each step is then one product. (numpy's LAPACK, not
        # scipy's: alternating between the two OpenBLAS thread pools costs milliseconds a call)
        try:
            inverse = np.linalg.inv(kkt)
        except np.linalg.LinAlgError as exc:
            raise RigError(
                "FAST IK: the handle constraints are inconsistent (two handles fixing the "
                f"same point, or a handle on a fixed joint): {exc}"
            ) from exc
        self.solve_energy = np.ascontiguousarray(inverse[:n, :n])  # (4s, 4s)
        self.solve_fixed = inverse[:n, n:] @ d  # (4s, 3): the constraints' share, no goals
        self.handle_rows = len(c) - len(layout.joints) - len(layout.vertices)
        self.goal_share = np.ascontiguousarray(inverse[:n, n + self.handle_rows :])


def _constraints(
    layout: FASTLayout, phi: np.ndarray, fixed: np.ndarray, world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The hard constraints C (m, 4s), D (m, 3) on T_S: connectivity, a free root's joint,
    then one row per joint handle and per vertex handle (their D rows are the fixed parts,
    the targets are added per solve)."""
    model = layout.model
    b = model.skeleton.num_joints
    bind = model.bind_positions
    rows = []
    for j, p in layout.links:
        g = np.zeros(4 * b)
        g[4 * j : 4 * j + 4] = (*bind[j], 1.0)
        g[4 * p : 4 * p + 4] -= (*bind[j], 1.0)
        rows.append((g, np.zeros(3)))
    for r in layout.free[model.skeleton.parents[layout.free] < 0]:
        g = np.zeros(4 * b)
        g[4 * r : 4 * r + 4] = (*bind[r], 1.0)
        rows.append((g, world[r, :3, 3]))
    for j in layout.joints:
        g = np.zeros(4 * b)
        g[4 * j : 4 * j + 4] = (*bind[j], 1.0)
        rows.append((g, np.zeros(3)))
    if layout.vertices.size:
        blend = np.asarray(model.blend[layout.vertices].todense())
        rows.extend((g, np.zeros(3)) for g in blend)
    g_all = np.array([g for g, _ in rows])
    d = np.array([d for _, d in rows]) - g_all @ fixed
    return g_all @ phi, d


class FASTSolver:
    """FAST IK of one layout with its scratch (the warm start), one thread at a time.

        solver = FASTSolver(model, ["l_hand"], chain_length=3)
        result = solver.solve(local_rotations, None, [IKTarget("l_hand", target)])

    model         the character's FASTModel; joints, vertices, chain_length: FASTLayout.build
    rigidity      weight of the bones' pull toward rotations (module docstring)
    """

    def __init__(
        self,
        model: FASTModel,
        joints: Sequence[int | str],
        vertices: Sequence[int] = (),
        chain_length: int | None | Sequence[int | None] = 2,
        rigidity: float = DEFAULT_RIGIDITY,
        limits: bool = True,
        relaxation: float = DEFAULT_RELAXATION,
    ) -> None:
        if not 0.0 < relaxation < 2.0:
            raise RigError(f"FAST IK: relaxation must be in (0, 2), got {relaxation}")
        self.layout = FASTLayout.build(model, joints, vertices, chain_length)
        self.scratch = FASTScratch(self.layout)
        self.rigidity = float(rigidity)
        self.relaxation = float(relaxation)
        self.limits = limits

    def solve(
        self,
        local_rotations: np.ndarray | Sequence,
        local_translations: np.ndarray | Sequence | None = None,
        targets: Sequence[IKTarget] = (),
        skin: Sequence[SkinHandle] = (),
        iterations: int = 20,
        tolerance: float = 1e-4,
        step_tolerance: float = 1e-3,
        warm: bool = True,
    ) -> IKResult:
        """Solve from the pose (local_rotations (J, 4), local_translations (J, 3) or None)
        for `targets` (one position per joint handle, in layout order) and `skin` handles
        (one per vertex handle, in order): at most `iterations` local/global steps, stopping
        when no entry of T_S moves more than `step_tolerance`; warm: start from this
        solver's last solution (else from the DLS answer for the joint handles, or the
        start pose without joint handles). `error` is the largest handle distance (metres;
        joints by FK, vertices by LBS) after the projection and polish."""
        layout, scratch = self.layout, self.scratch
        sk = layout.model.skeleton
        q, t = checked_pose(sk, local_rotations, local_translations)
        goals = _goals(layout, targets, skin)
        world = scratch.forward_kinematics(q, t)
        palette = world @ sk.inverse_bind
        problem = _Problem(layout, palette, world, self.rigidity)
        constant = problem.solve_fixed + problem.goal_share @ goals  # (4s, 3)
        start = scratch.transforms if warm else None
        if start is None or start.shape != (4 * problem.s, 3):
            start = self._cold_start(q, t, palette, goals)
        rotations = scratch.rotations if warm else None
        if rotations is None or len(rotations) != problem.cov.shape[0] // 3 + problem.s:
            rotations = None
        transforms, rotations, used = _local_global(
            problem, constant, start.copy(), rotations, iterations, step_tolerance,
            self.relaxation,
        )  # fmt: skip
        scratch.rotations = rotations
        scratch.transforms, scratch.iterations = transforms, used
        q_new = _to_rotations(layout, problem, transforms, q)
        if self.limits:
            q_new = apply_limits(sk, q_new)
        result = self._measure(q_new, t, goals, used, tolerance)
        scratch.polish_iterations = 0
        if layout.polish is not None and result.error > tolerance:
            polished = layout.polish.solve(
                q_new,
                t,
                _joint_targets(layout, goals),
                iterations=20,
                tolerance=tolerance,
            )
            scratch.polish_iterations = polished.iterations
            result = self._measure(
                polished.local_rotations, t, goals, used + polished.iterations, tolerance
            )
            if not result.converged:
                # out of reach: the hard handles stretched the bones, and the rigid pose
                # that reaches furthest is DLS's own (from the start pose), so take it
                reaching = layout.polish.solve(
                    q, t, _joint_targets(layout, goals), tolerance=tolerance
                )
                if reaching.error < result.error:
                    scratch.polish_iterations += reaching.iterations
                    result = self._measure(
                        reaching.local_rotations, t, goals, result.iterations, tolerance
                    )
        return result

    def _cold_start(
        self, q: np.ndarray, t: np.ndarray, palette: np.ndarray, goals: np.ndarray
    ) -> np.ndarray:
        """T_S (4s, 3) to start from without a warm start: the rigid DLS answer for the
        joint handles (the energy only has to fall from there), else the start pose's."""
        layout = self.layout
        if layout.polish is not None:
            sk = layout.model.skeleton
            seed = layout.polish.solve(q, t, _joint_targets(layout, goals))
            world = self.scratch.forward_kinematics(seed.local_rotations, t)
            palette = world @ sk.inverse_bind
        return np.swapaxes(palette[layout.free, :3, :], 1, 2).reshape(-1, 3)

    def _measure(
        self, q: np.ndarray, t: np.ndarray, goals: np.ndarray, used: int, tolerance: float
    ) -> IKResult:
        layout = self.layout
        sk = layout.model.skeleton
        world = self.scratch.forward_kinematics(q, t)
        reached = [world[layout.joints, :3, 3]]
        if layout.vertices.size:
            palette = world @ sk.inverse_bind
            stacked = np.swapaxes(palette[:, :3, :], 1, 2).reshape(-1, 3)
            reached.append(np.asarray(layout.model.blend[layout.vertices] @ stacked))
        error = float(np.linalg.norm(np.concatenate(reached) - goals, axis=1).max())
        return IKResult(
            local_rotations=q, error=error, iterations=used, converged=bool(error <= tolerance)
        )


def _joint_targets(layout: FASTLayout, goals: np.ndarray) -> list[IKTarget]:
    """The joint handles' goals (the first rows of goals (h + n, 3)) as DLS targets."""
    return [IKTarget(int(j), position=goals[k]) for k, j in enumerate(layout.joints)]


def _goals(
    layout: FASTLayout, targets: Sequence[IKTarget], skin: Sequence[SkinHandle]
) -> np.ndarray:
    """The handles' targets (h + n, 3) metres, checked against the layout."""
    sk = layout.model.skeleton
    if len(targets) != len(layout.joints) or len(skin) != len(layout.vertices):
        raise RigError(
            f"FAST IK: the solver has {len(layout.joints)} joint and {len(layout.vertices)} "
            f"skin handles; solve() got {len(targets)} and {len(skin)}"
        )
    out = np.empty((len(targets) + len(skin), 3))
    for k, (target, j) in enumerate(zip(targets, layout.joints, strict=True)):
        if joint_index(sk, target.joint) != j or target.position is None:
            raise RigError(
                f"FAST IK: target {k} must be a position for joint {sk.names[j]!r}, "
                "in the solver's order"
            )
        if target.rotation is not None:
            raise RigError("FAST IK: rotation targets are not supported; use DLS for those")
        out[k] = np.asarray(target.position, dtype=np.float64).reshape(3)
    for k, (handle, v) in enumerate(zip(skin, layout.vertices, strict=True)):
        if int(handle.vertex) != v:
            raise RigError(f"FAST IK: skin handle {k} must be on vertex {v}, in order")
        out[len(targets) + k] = np.asarray(handle.position, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(out)):
        raise RigError("FAST IK: handle targets must be finite")
    return out


def _local_global(
    problem: _Problem,
    constant: np.ndarray,
    transforms: np.ndarray,
    rotations: np.ndarray | None,
    iterations: int,
    step_tolerance: float,
    relaxation: float = DEFAULT_RELAXATION,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Alternate local and global steps from `transforms` (4s, 3), each global step
    over-relaxed by `relaxation`; `constant` (4s, 3) is the constraints' share of the
    solution (targets included; a combination of solutions meets the constraints too);
    rotations (C + s, 4): the local step's last rotations as quaternions, or None (an SVD
    fits the first). Returns the last T_S, the rotations and the steps taken."""
    s = problem.s
    rhs = np.empty_like(transforms)
    bone_rows = (4 * np.arange(s)[:, None] + np.arange(3)).ravel()
    bone_weight = np.repeat(problem.bone_weight, 3)[:, None]
    clusters = problem.cov.shape[0] // 3
    local = np.empty((clusters + s, 3, 3))  # the local step's matrices, all fitted at once
    fitted = np.empty_like(local)  # their rotations
    used = 0
    for used in range(1, max(int(iterations), 1) + 1):  # noqa: B007 - the count is returned
        # R_k maximises tr(R_k S_k): the rotation nearest S_k^T; the gradient takes R_k^T,
        # the rotation nearest S_k. A free bone's rows hold A_j^T: nearest(A_j^T) = R_j^T.
        np.matmul(problem.cov, transforms, out=local[:clusters].reshape(-1, 3))
        local[:clusters] += problem.cov_fixed.reshape(-1, 3, 3)
        local[clusters:] = transforms.reshape(s, 4, 3)[:, :3, :]
        if rotations is None:
            fitted[:] = nearest_rotations(local)
            rotations = matrix_to_quat(fitted)
        else:
            fit_rotations(local, rotations, fitted)
        rhs[:] = problem.cov.T @ fitted[:clusters].reshape(-1, 3)
        rhs -= problem.linear
        rhs += problem.reg * transforms
        rhs[bone_rows] += bone_weight * fitted[clusters:].reshape(-1, 3)
        step = problem.solve_energy @ rhs + constant - transforms
        change = float(np.abs(step).max())
        transforms = transforms + relaxation * step
        if change < step_tolerance:
            break
    assert rotations is not None  # at least one step ran
    return transforms, rotations, used


def _to_rotations(
    layout: FASTLayout, problem: _Problem, transforms: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """Local rotations (J, 4) of the solved T_S (4s, 3) from the start pose q (J, 4): the
    projection of the module docstring."""
    model = layout.model
    sk = model.skeleton
    b = sk.num_joints
    t_all = (problem.phi @ transforms + problem.fixed).reshape(b, 4, 3)
    bind = model.bind_positions
    joint_pos = np.einsum("bij,bi->bj", t_all[:, :3, :], bind) + t_all[:, 3, :]  # (B, 3)
    free = layout.free
    rot = nearest_rotations(np.swapaxes(t_all[free, :3, :], 1, 2))  # (s, 3, 3)
    for k, (j, a) in enumerate(zip(free, layout.aim, strict=True)):
        if a >= 0:
            rot[k] = _turn_onto(rot[k] @ (bind[a] - bind[j]), joint_pos[a] - joint_pos[j]) @ rot[k]
    desired = rot @ model.bind_rotations[free]  # model-space joint rotations
    local = quat_to_matrix(q)
    world_rot = np.empty((b, 3, 3))
    slot = layout.slot
    for j in range(b):  # parents first
        p = int(sk.parents[j])
        parent = world_rot[p] if p >= 0 else np.eye(3)
        if slot[j] >= 0:
            world_rot[j] = desired[slot[j]]
            local[j] = parent.T @ world_rot[j]
        else:
            world_rot[j] = parent @ local[j]
    out = q.copy()
    turned = matrix_to_quat(np.ascontiguousarray(local[free]))
    out[free] = turned / np.linalg.norm(turned, axis=1, keepdims=True)
    return out


def _turn_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction a (3,) onto direction b (3,)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return np.eye(3)
    u, v = a / na, b / nb
    axis = np.cross(u, v)
    sin, cos = float(np.linalg.norm(axis)), float(u @ v)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        return 2.0 * np.outer(perp, perp) - np.eye(3)  # half a turn about a perpendicular
    k = axis / sin
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * cross + (1.0 - cos) * (cross @ cross)


def solve_fast(
    model: FASTModel,
    local_rotations: np.ndarray | Sequence,
    local_translations: np.ndarray | Sequence | None = None,
    targets: Sequence[IKTarget] | IKTarget = (),
    skin: Sequence[SkinHandle] = (),
    chain_length: int | None | Sequence[int | None] = 2,
    iterations: int = 20,
    tolerance: float = 1e-4,
    rigidity: float = DEFAULT_RIGIDITY,
    limits: bool = True,
) -> IKResult:
    """FAST IK in one call (a new layout each time: keep a `FASTSolver` to solve the same
    handles every frame and get the warm start). Arguments as FASTSolver and its solve."""
    target_list = [targets] if isinstance(targets, IKTarget) else list(targets)
    solver = FASTSolver(
        model,
        [t.joint for t in target_list],
        [h.vertex for h in skin],
        chain_length,
        rigidity,
        limits,
    )
    return solver.solve(
        local_rotations, local_translations, target_list, skin, iterations, tolerance
    )
