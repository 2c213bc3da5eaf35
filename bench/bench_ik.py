"""Benchmark: 7-joint chain IK, rig.ik (DLS, CCD) against ikpy, same targets, same start pose;
then two-bone IK of four limbs of the default character, batched against one chain at a time.

    python bench/bench_ik.py [--targets 40] [--tolerance 1e-4] [--repeat 5]

The chain: 7 hinge joints (axes alternating Y twist / X bend, like a 7-DoF arm), 0.2 m links,
the effector 0.2 m past the last joint; each target is the FK of random hinge angles (always
reachable). Both libraries start from the straight chain. ikpy's `tol` is its optimizer's
tolerance, not a distance, so the table reports the errors actually reached: compare the
error columns, not only the times. Times are the best of `--repeat` runs over all targets
(the machine may be shared: figures are noisy).

The default character's rows (two-bone, DLS, FAST): one limb at a time (hands and feet,
chains of two above them) from random puppet poses toward targets 3 to 12 cm away (in reach):
rig.ik.solve_two_bone_chain, a prepared DLSSolver, and FAST (rig.ik.FASTSolver, elastic
energy): cold (no warm start: seeded by DLS, 20 local/global steps), cold run to convergence
(200 steps at most), and warm as in a drag (the target moved 1 cm since the last solve, 20
steps at most). Each row gives the time per solve, the iterations (FAST: local/global steps +
DLS polish steps), the largest error and the skin distortion (area-weighted mean over the
triangles of |sigma - 1|, the singular values of each triangle's deformation gradient, the
skin linear-blend skinned with the result). The FAST model's build time is printed too.

The two-bone rows: rig.ik.solve_two_bone_batch (the live pipeline's pins: four independent
chains from one FK) against rig.ik.solve_two_bone_chain called once per chain (each with its
own FK), on random poses and targets (some out of reach); the batch's local rotations are
checked against the chain solver's.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np

from rig.formats import default_character
from rig.ik import (
    DLS_LAYOUT_CACHE,
    DLSSolver,
    FASTModel,
    FASTSolver,
    IKTarget,
    TwoBoneChains,
    solve_ccd,
    solve_dls,
    solve_two_bone_batch,
    solve_two_bone_chain,
    triangle_distortion,
)
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import quat_from_axis_angle, quat_from_euler, quat_identity, quat_mul

LINK = 0.2
AXES = np.array([[0, 1, 0], [1, 0, 0]] * 3 + [[0, 1, 0]], dtype=np.float64)  # 7 hinges


def our_chain() -> Skeleton:
    n = len(AXES) + 1
    positions = np.zeros((n, 3))
    positions[:, 1] = np.arange(n) * LINK
    limits = np.full((n, 3, 2), np.nan)
    for j, axis in enumerate(AXES):
        for a in range(3):
            if axis[a] == 0:
                limits[j, a] = 0.0  # fixed axis: a hinge about the remaining one
    return Skeleton.from_world_positions(
        [f"j{i}" for i in range(n - 1)] + ["tip"], [-1, *range(n - 1)], positions, limits
    )


def ikpy_chain():
    from ikpy.chain import Chain
    from ikpy.link import OriginLink, URDFLink

    links = [OriginLink()]
    for i, axis in enumerate(AXES):
        links.append(
            URDFLink(
                f"j{i}",
                origin_translation=np.array([0.0, LINK if i else 0.0, 0.0]),
                origin_orientation=np.zeros(3),
                rotation=axis,
            )
        )
    links.append(
        URDFLink(
            "tip",
            origin_translation=np.array([0.0, LINK, 0.0]),
            origin_orientation=np.zeros(3),
            joint_type="fixed",
        )
    )
    return Chain(links, active_links_mask=[False] + [True] * len(AXES) + [False])


def random_targets(sk: Skeleton, count: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-1.2, 1.2, size=(count, len(AXES)))
    q = quat_identity((count, sk.num_joints))
    q[:, : len(AXES)] = quat_from_axis_angle(AXES, angles)
    return forward_kinematics(sk, q)[:, -1, :3, 3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=40)
    ap.add_argument("--tolerance", type=float, default=1e-4)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    tol = args.tolerance
    sk = our_chain()
    tip = sk.num_joints - 1
    goals = random_targets(sk, args.targets)
    start = quat_identity(sk.num_joints)
    # warm start, as in a live session: the target moved 1 cm since the last solved frame
    rng = np.random.default_rng(11)
    nudge = rng.normal(size=goals.shape)
    nudged = goals + 0.01 * nudge / np.linalg.norm(nudge, axis=1, keepdims=True)

    solver = DLSSolver(sk, IKTarget(tip, goals[0]), chain_length=7)
    cold = [(start, g) for g in goals]
    solved = [solver.solve(start, None, [IKTarget(tip, g)], tolerance=tol) for g in goals]
    warm = [(r.local_rotations, g) for r, g in zip(solved, nudged, strict=True)]

    def uncached_dls(s0, g):
        # solve_dls caches its layout per skeleton and effectors: clear it to time the setup
        # too (the cost of the first call with a new skeleton / effector layout)
        DLS_LAYOUT_CACHE.clear()
        return solve_dls(sk, s0, None, IKTarget(tip, g), 7, tolerance=tol)

    def ours_error(result, goal):
        return result.error, result.iterations

    # (name, cases, solve(start, goal), error_of(result, goal) -> (error m, iterations))
    methods = [
        (
            "rig.ik DLSSolver.solve (prepared)",
            cold,
            lambda s0, g: solver.solve(s0, None, [IKTarget(tip, g)], tolerance=tol),
            ours_error,
        ),
        (
            "rig.ik solve_dls (one call)",
            cold,
            lambda s0, g: solve_dls(sk, s0, None, IKTarget(tip, g), 7, tolerance=tol),
            ours_error,
        ),
        (
            "rig.ik solve_dls, uncached (setup)",
            cold,
            lambda s0, g: uncached_dls(s0, g),
            ours_error,
        ),
        (
            "rig.ik solve_ccd (200 passes max)",
            cold,
            lambda s0, g: solve_ccd(
                sk, s0, None, IKTarget(tip, g), 7, iterations=200, tolerance=tol
            ),
            ours_error,
        ),
        (
            "rig.ik DLSSolver.solve, warm 1 cm",
            warm,
            lambda s0, g: solver.solve(s0, None, [IKTarget(tip, g)], tolerance=tol),
            ours_error,
        ),
    ]
    try:
        chain = ikpy_chain()
    except ImportError:
        chain = None
        print("ikpy is not installed (pip install ikpy): only rig.ik rows")
    if chain is not None:
        calls = [0]
        fk = chain.forward_kinematics

        def counted(*a, **k):
            calls[0] += 1
            return fk(*a, **k)

        def ikpy_solve(s0, g):
            calls[0] = 0
            chain.forward_kinematics = counted
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = chain.inverse_kinematics(g, initial_position=s0, tol=tol)
            chain.forward_kinematics = fk
            return sol, calls[0]

        def ikpy_error(result, goal):
            sol, evals = result
            return float(np.linalg.norm(fk(sol)[:3, 3] - goal)), evals

        zeros = np.zeros(len(AXES) + 2)
        ikpy_start = [ikpy_solve(zeros, g)[0] for g in goals]
        methods += [
            (
                "ikpy inverse_kinematics (FK evals)",
                [(zeros, g) for g in goals],
                ikpy_solve,
                ikpy_error,
            ),
            (
                "ikpy, warm 1 cm (FK evals)",
                list(zip(ikpy_start, nudged, strict=True)),
                ikpy_solve,
                ikpy_error,
            ),
        ]

    # interleaved timing: every repeat runs every method, each solve timed alone and the best
    # time per solve kept, so that load from other processes hits all methods alike
    best = np.full((len(methods), len(goals)), np.inf)
    outcome: list[list] = [[None] * len(goals) for _ in methods]
    for _ in range(args.repeat):
        for m, (_, cases, solve, _) in enumerate(methods):
            for i, (s0, g) in enumerate(cases):
                t0 = time.perf_counter()
                r = solve(s0, g)
                best[m, i] = min(best[m, i], time.perf_counter() - t0)
                outcome[m][i] = r

    print(
        f"7-joint hinge chain, {len(goals)} reachable targets, tolerance {tol:g} m, "
        f"best of {args.repeat} per solve, interleaved (shared machine: noisy)"
    )
    head = (
        f"{'solver':38s} {'ms/solve':>9s} {'iters':>7s} {'median err m':>13s} "
        f"{'max err m':>10s} {'conv':>5s}"
    )
    print(head)
    print("-" * len(head))
    ms = {}
    for m, (name, cases, _, error_of) in enumerate(methods):
        stats = [error_of(r, g) for r, (_, g) in zip(outcome[m], cases, strict=True)]
        errs = np.array([e for e, _ in stats])
        its = np.mean([n for _, n in stats])
        ms[name] = 1e3 * best[m].mean()
        print(
            f"{name:38s} {ms[name]:9.3f} {its:7.1f} {np.median(errs):13.2e} "
            f"{errs.max():10.2e} {np.mean(errs <= tol):5.0%}"
        )
    if chain is not None:
        cold_ikpy = ms["ikpy inverse_kinematics (FK evals)"]
        print()
        print(
            f"speedup over ikpy, cold start: prepared "
            f"{cold_ikpy / ms['rig.ik DLSSolver.solve (prepared)']:.1f}x, one call "
            f"{cold_ikpy / ms['rig.ik solve_dls (one call)']:.1f}x, uncached one call "
            f"{cold_ikpy / ms['rig.ik solve_dls, uncached (setup)']:.1f}x"
        )
        print(
            "speedup over ikpy, warm start (1 cm): "
            f"{ms['ikpy, warm 1 cm (FK evals)'] / ms['rig.ik DLSSolver.solve, warm 1 cm']:.1f}x"
        )
    two_bone_rows(args.repeat)
    character_rows(args.repeat)


def character_rows(repeat: int, poses: int = 12) -> None:
    """Two-bone, DLS and FAST on the default character, one limb at a time (module docstring)."""
    character = default_character()
    sk = character.skeleton
    t0 = time.perf_counter()
    model = FASTModel.build(character)
    build_s = time.perf_counter() - t0
    limbs = ("l_hand", "r_hand", "l_foot", "r_foot")
    rng = np.random.default_rng(5)
    cases = []
    for k in range(poses):
        q = quat_mul(sk.rest_rotations, quat_from_euler(rng.uniform(-0.3, 0.3, (sk.num_joints, 3))))
        limb = limbs[k % len(limbs)]
        world = forward_kinematics(sk, q)
        tip = sk.index(limb)
        mid = int(sk.parents[tip])
        root = int(sk.parents[mid])
        pos = world[:, :3, 3]
        reach = np.linalg.norm(pos[tip] - pos[mid]) + np.linalg.norm(pos[mid] - pos[root])
        while True:  # a target the two-bone chain reaches (not straight, not folded)
            step = rng.normal(size=3)
            goal = pos[tip] + rng.uniform(0.03, 0.12) * step / np.linalg.norm(step)
            if 0.3 * reach < np.linalg.norm(goal - pos[root]) < 0.95 * reach:
                break
        cases.append((q, limb, goal))
    dls = {limb: DLSSolver(sk, IKTarget(limb, np.zeros(3)), 2) for limb in limbs}
    fast = {limb: FASTSolver(model, [limb], chain_length=2) for limb in limbs}

    def two_bone(q, limb, goal):
        return solve_two_bone_chain(sk, q, None, limb, goal), 1

    def dls_solve(q, limb, goal):
        r = dls[limb].solve(q, None, [IKTarget(limb, goal)])
        return r, r.iterations

    def fast_solve(q, limb, goal, iterations=20, warm=False):
        solver = fast[limb]
        r = solver.solve(q, None, [IKTarget(limb, goal)], iterations=iterations, warm=warm)
        return r, r.iterations

    def fast_converged(q, limb, goal):
        return fast_solve(q, limb, goal, iterations=200)

    def fast_warm(q, limb, goal):
        # as in a drag: solved 1 cm back (untimed by the caller's clock: see below), then here
        return fast_solve(q, limb, goal, warm=True)

    methods = [
        ("two-bone (solve_two_bone_chain)", two_bone),
        ("DLS (DLSSolver, prepared)", dls_solve),
        ("FAST cold, 20 steps", fast_solve),
        ("FAST cold, to convergence", fast_converged),
        ("FAST warm (drag: target moved 1 cm)", fast_warm),
    ]
    best = np.full((len(methods), poses), np.inf)
    results: list[list] = [[None] * poses for _ in methods]
    for _ in range(repeat):
        for m, (_, solve) in enumerate(methods):
            for i, (q, limb, goal) in enumerate(cases):
                if solve is fast_warm:  # the previous frame's solve, 1 cm back, converged
                    back = goal - 0.01 * (goal - forward_kinematics(sk, q)[sk.index(limb), :3, 3])
                    fast_solve(q, limb, back, iterations=200)
                t0 = time.perf_counter()
                results[m][i] = solve(q, limb, goal)
                best[m, i] = min(best[m, i], time.perf_counter() - t0)

    def distortion(q):
        palette = forward_kinematics(sk, q) @ sk.inverse_bind
        return triangle_distortion(model.positions, model.skin(palette), model.faces)

    print()
    print(
        f"default character ({model.positions.shape[0]} vertices, {model.faces.shape[0]} "
        f"triangles, {model.num_clusters} rotation clusters; FAST model built in {build_s:.2f} s), "
        f"{poses} targets 3-12 cm away, one limb each, best of {repeat}; "
        f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}"
    )
    head = f"{'solver':38s} {'ms/solve':>9s} {'iters':>7s} {'max err m':>10s} {'distortion':>11s}"
    print(head)
    print("-" * len(head))
    for m, (name, _) in enumerate(methods):
        errs = [r.error for r, _ in results[m]]
        its = np.mean([n for _, n in results[m]])
        dist = np.mean([distortion(r.local_rotations) for r, _ in results[m]])
        print(f"{name:38s} {1e3 * best[m].mean():9.3f} {its:7.1f} {max(errs):10.2e} {dist:11.5f}")


def two_bone_rows(repeat: int, poses: int = 50) -> None:
    """Batched against per-chain two-bone IK on the default character's four limbs."""
    sk = default_character().skeleton
    limbs = ("l_hand", "r_hand", "l_foot", "r_foot")
    chains = TwoBoneChains.build(sk, limbs)
    rng = np.random.default_rng(3)
    cases = []
    for _ in range(poses):
        q = quat_mul(sk.rest_rotations, quat_from_euler(rng.uniform(-0.4, 0.4, (sk.num_joints, 3))))
        world = forward_kinematics(sk, q)
        root = world[chains.root, :3, 3]
        target = root + rng.normal(size=root.shape) * 0.4
        pole = world[chains.mid, :3, 3] + [0.0, 0.0, 1.0]
        cases.append((q, world, target, pole))

    def batched(q, world, target, pole):
        res = solve_two_bone_batch(chains, world, target, pole)
        out = q.copy()
        out[chains.root], out[chains.mid] = res.root_rotation, res.mid_rotation
        return out

    def per_chain(q, world, target, pole):
        out = q
        for k, name in enumerate(limbs):
            out = solve_two_bone_chain(
                sk, out, None, name, target[k], pole[k], limits=False
            ).local_rotations
        return out

    methods = [("solve_two_bone_batch, 4 chains", batched), ("solve_two_bone_chain x 4", per_chain)]
    best = np.full((len(methods), poses), np.inf)
    results: list[list] = [[None] * poses for _ in methods]
    for _ in range(repeat):
        for m, (_, solve) in enumerate(methods):
            for i, case in enumerate(cases):
                t0 = time.perf_counter()
                results[m][i] = solve(*case)
                best[m, i] = min(best[m, i], time.perf_counter() - t0)
    rows = np.r_[chains.root, chains.mid]
    dev = max(
        float(np.minimum(np.abs(a[rows] - b[rows]), np.abs(a[rows] + b[rows])).max())
        for a, b in zip(results[0], results[1], strict=True)
    )
    print()
    print(f"two-bone IK, default character, 4 limbs, {poses} random poses, best of {repeat}")
    print(f"{'solver':38s} {'ms/solve':>9s}")
    for m, (name, _) in enumerate(methods):
        print(f"{name:38s} {1e3 * best[m].mean():9.3f}")
    print(f"max |batch - chain solver| local rotations: {dev:.1e}")


if __name__ == "__main__":
    main()
