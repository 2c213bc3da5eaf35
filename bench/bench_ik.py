"""Benchmark: 7-joint chain IK, rig.ik (DLS, CCD) against ikpy, same targets, same start pose.

    python bench/bench_ik.py [--targets 40] [--tolerance 1e-4] [--repeat 5]

The chain: 7 hinge joints (axes alternating Y twist / X bend, like a 7-DoF arm), 0.2 m links,
the effector 0.2 m past the last joint; each target is the FK of random hinge angles (always
reachable). Both libraries start from the straight chain. ikpy's `tol` is its optimizer's
tolerance, not a distance, so the table reports the errors actually reached: compare the
error columns, not only the times. Times are the best of `--repeat` runs over all targets
(the machine may be shared: figures are noisy).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from rig.ik import DLSSolver, IKTarget, solve_ccd, solve_dls
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import quat_from_axis_angle, quat_identity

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


def best_time(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=40)
    ap.add_argument("--tolerance", type=float, default=1e-4)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    sk = our_chain()
    tip = sk.num_joints - 1
    goals = random_targets(sk, args.targets)
    start = quat_identity(sk.num_joints)
    rows = []

    def run_ours(name, solve):
        results = []

        def go():
            results.clear()
            for g in goals:
                results.append(solve(g))

        t = best_time(go, args.repeat)
        errs = np.array([r.error for r in results])
        its = np.array([r.iterations for r in results])
        conv = np.mean([r.converged for r in results])
        rows.append((name, 1e3 * t / len(goals), its.mean(), np.median(errs), errs.max(), conv))

    solver = DLSSolver(sk, IKTarget(tip, goals[0]), chain_length=7)
    run_ours(
        "rig.ik DLSSolver.solve (prepared)",
        lambda g: solver.solve(start, None, [IKTarget(tip, g)], tolerance=args.tolerance),
    )
    run_ours(
        "rig.ik solve_dls (one call)",
        lambda g: solve_dls(sk, start, None, IKTarget(tip, g), 7, tolerance=args.tolerance),
    )
    run_ours(
        "rig.ik solve_ccd",
        lambda g: solve_ccd(
            sk, start, None, IKTarget(tip, g), 7, iterations=200, tolerance=args.tolerance
        ),
    )

    try:
        chain = ikpy_chain()
    except ImportError:
        chain = None
    if chain is not None:
        calls = [0]
        fk = chain.forward_kinematics

        def counted(*a, **k):
            calls[0] += 1
            return fk(*a, **k)

        chain.forward_kinematics = counted
        init = np.zeros(len(AXES) + 2)
        sols = []

        def go_ikpy():
            sols.clear()
            calls[0] = 0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for g in goals:
                    sols.append(
                        chain.inverse_kinematics(g, initial_position=init, tol=args.tolerance)
                    )

        t = best_time(go_ikpy, args.repeat)
        evals = calls[0] / len(goals)
        chain.forward_kinematics = fk
        errs = np.array(
            [np.linalg.norm(fk(s)[:3, 3] - g) for s, g in zip(sols, goals, strict=True)]
        )
        conv = np.mean(errs <= args.tolerance)
        rows.append(
            (
                "ikpy inverse_kinematics (FK evals)",
                1e3 * t / len(goals),
                evals,
                np.median(errs),
                errs.max(),
                conv,
            )
        )

    print(
        f"7-joint chain, {len(goals)} reachable targets, tolerance {args.tolerance:g} m, best of {args.repeat}"
    )
    head = f"{'solver':38s} {'ms/solve':>9s} {'iters':>7s} {'median err m':>13s} {'max err m':>10s} {'conv':>5s}"
    print(head)
    print("-" * len(head))
    for name, ms, its, med, mx, conv in rows:
        print(f"{name:38s} {ms:9.3f} {its:7.1f} {med:13.2e} {mx:10.2e} {conv:5.0%}")
    if chain is not None:
        ikpy_ms = rows[-1][1]
        print()
        for name, ms, *_ in rows[:-1]:
            print(f"speedup of {name} over ikpy: {ikpy_ms / ms:.1f}x")


if __name__ == "__main__":
    main()
