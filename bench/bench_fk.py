"""Benchmark: batch forward kinematics of 10,000 frames of a 64-joint skeleton.

    python bench/bench_fk.py [--frames 10000] [--repeat 3] [--sizes 20 50 100 200 500]

Rows: rig.skeleton.forward_kinematics on the whole batch at once (one numpy pass per depth
level); the same function called once per frame; rig.kernels.fk once per frame into
preallocated buffers (the live pipeline's per-frame FK); a naive per-frame, per-joint loop of
4x4 matrix products (the textbook definition, also the correctness reference). float64 and
float32. Best of `--repeat`; the machine may be shared, so figures are noisy.

Then one pose at a time, as the live loop does, at 20 to 500 joints (random trees): the compiled
rig.kernels.fk (numba, rig.compiled) against its numpy version (rig.kernels.fk_numpy, the
fallback) and against forward_kinematics; median and p99 of interleaved calls, the load
average printed.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rig import kernels
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import quat_normalize, quat_to_matrix


def humanoid64() -> Skeleton:
    """A 64-joint humanoid-like hierarchy: spine, neck, head, arms with five 3-joint fingers,
    legs with toes, and twist joints."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []

    def add(name: str, parent: int, offset) -> int:
        names.append(name)
        parents.append(parent)
        offsets.append(list(offset))
        return len(names) - 1

    hips = add("hips", -1, [0, 1.0, 0])
    j = hips
    for i in range(3):
        j = add(f"spine{i}", j, [0, 0.12, 0])
    chest = add("chest", j, [0, 0.12, 0])
    neck = add("neck", chest, [0, 0.1, 0])
    head = add("head", neck, [0, 0.1, 0])
    add("jaw", head, [0, -0.03, 0.05])
    for side, sx in (("l", 1.0), ("r", -1.0)):
        add(f"{side}_eye", head, [0.03 * sx, 0.05, 0.07])
        clav = add(f"{side}_clavicle", chest, [0.05 * sx, 0.08, 0])
        upper = add(f"{side}_upper_arm", clav, [0.12 * sx, 0, 0])
        twist = add(f"{side}_upper_twist", upper, [0.14 * sx, 0, 0])
        fore = add(f"{side}_forearm", twist, [0.14 * sx, 0, 0])
        hand = add(f"{side}_hand", fore, [0.25 * sx, 0, 0])
        for f in range(5):
            k = add(f"{side}_finger{f}_0", hand, [0.08 * sx, 0, 0.02 * (f - 2)])
            for s in (1, 2):
                k = add(f"{side}_finger{f}_{s}", k, [0.03 * sx, 0, 0])
        thigh = add(f"{side}_thigh", hips, [0.1 * sx, -0.05, 0])
        shin = add(f"{side}_shin", thigh, [0, -0.45, 0])
        foot = add(f"{side}_foot", shin, [0, -0.45, 0])
        add(f"{side}_toe", foot, [0, -0.05, 0.12])
    while len(names) < 64:
        add(f"prop{len(names)}", head, [0, 0.1, 0])
    offsets_arr = np.array(offsets)
    return Skeleton(
        names=tuple(names),
        parents=np.array(parents),
        rest_translations=offsets_arr,
        rest_rotations=None,
        rest_scales=None,
        inverse_bind=None,
    )


def naive_fk(sk: Skeleton, q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per frame, per joint: local = [R t; 0 1], world = parent world @ local."""
    frames, joints = q.shape[:2]
    out = np.empty((frames, joints, 4, 4))
    parents = sk.parents.tolist()
    for f in range(frames):
        for j in range(joints):
            local = np.eye(4)
            local[:3, :3] = quat_to_matrix(q[f, j])
            local[:3, 3] = t[j]
            p = parents[j]
            out[f, j] = local if p < 0 else out[f, p] @ local
    return out


def random_tree(j: int, seed: int) -> Skeleton:
    """A random tree of j joints (each joint's parent drawn among the 8 before it: limbs, not
    a star), unit scales, translations of 0.1 m."""
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(max(0, i - 8), i)) for i in range(1, j)])
    return Skeleton(
        names=tuple(f"j{i}" for i in range(j)),
        parents=parents,
        rest_translations=rng.normal(scale=0.1, size=(j, 3)),
        rest_rotations=None,
        rest_scales=None,
        inverse_bind=None,
    )


def per_pose_table(sizes: list[int], calls: int) -> None:
    """One pose per call at each size: compiled fk, numpy fk, forward_kinematics (interleaved
    rounds of 50 calls each, so load changes hit all three alike)."""
    try:
        from rig import compiled

        label = "numba" if compiled.ENABLED else f"off ({compiled.reason_disabled()})"
    except ImportError:
        label = "not in this tree"
    print(f"\nFK of one pose into buffers, {calls} calls each (compiled: {label}; "
          f"load average {os.getloadavg()[0]:.2f})")  # fmt: skip
    head = (f"{'joints':>6s} {'compiled us':>12s} {'p99':>8s} {'numpy us':>10s} {'p99':>8s} "
            f"{'forward_kinematics us':>22s} {'numpy/compiled':>15s}")  # fmt: skip
    print(head)
    print("-" * len(head))
    fk_numpy = getattr(kernels, "fk_numpy", None)  # absent before the compiled kernels
    for j in sizes:
        med, p99 = _per_pose_row(j, calls, fk_numpy)
        print(f"{j:6d} {med[0]:12.1f} {p99[0]:8.1f} {med[1]:10.1f} {p99[1]:8.1f} "
              f"{med[2]:22.1f} {med[1] / med[0]:14.1f}x")  # fmt: skip


def _per_pose_row(j: int, calls: int, fk_numpy) -> tuple[list[float], list[float]]:
    """(medians, p99s) us of compiled fk, numpy fk (nan when absent), forward_kinematics."""
    sk = random_tree(j, seed=j)
    plan, scratch = sk.fk_plan, kernels.FKScratch(sk.fk_plan)
    q = quat_normalize(np.random.default_rng(1).normal(size=(j, 4)))
    t = sk.rest_translations
    out = np.empty((j, 4, 4))
    fns = [
        lambda: kernels.fk(plan, q, t, out, scratch),
        (lambda: fk_numpy(plan, q, t, out, scratch)) if fk_numpy is not None else None,
        lambda: forward_kinematics(sk, q, t),
    ]
    times: list[list[int]] = [[] for _ in fns]
    for fn in fns:
        if fn is not None:
            fn()
    for _ in range(max(1, calls // 50)):
        for i, fn in enumerate(fns):
            if fn is None:
                continue
            for _ in range(50):
                t0 = time.perf_counter_ns()
                fn()
                times[i].append(time.perf_counter_ns() - t0)
    med = [float(np.median(x)) / 1e3 if x else float("nan") for x in times]
    p99 = [float(np.percentile(x, 99)) / 1e3 if x else float("nan") for x in times]
    return med, p99


def best(fn, repeat: int) -> tuple[float, object]:
    t_best, result = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        t_best = min(t_best, time.perf_counter() - t0)
    return t_best, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--naive-frames", type=int, default=500, help="frames timed for the naive loop")
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 50, 100, 200, 500],
                    help="joint counts of the per-pose table")  # fmt: skip
    ap.add_argument("--calls", type=int, default=2000, help="calls per row of the per-pose table")
    args = ap.parse_args()
    sk = humanoid64()
    rng = np.random.default_rng(0)
    q = quat_normalize(rng.normal(size=(args.frames, sk.num_joints, 4)))
    t = sk.rest_translations
    rows = []

    t_batch, world = best(lambda: forward_kinematics(sk, q), args.repeat)
    rows.append(("forward_kinematics, whole batch (float64)", t_batch))
    q32 = q.astype(np.float32)
    t32, world32 = best(lambda: forward_kinematics(sk, q32), args.repeat)
    rows.append(("forward_kinematics, whole batch (float32)", t32))

    n_loop = min(args.naive_frames, args.frames)
    t_loop, _ = best(lambda: [forward_kinematics(sk, q[f]) for f in range(n_loop)], 1)
    rows.append(("forward_kinematics called per frame", t_loop * args.frames / n_loop))
    plan, scratch = sk.fk_plan, kernels.FKScratch(sk.fk_plan)
    out = np.empty((sk.num_joints, 4, 4))

    def kernel_loop() -> np.ndarray:
        frames = np.empty((n_loop, sk.num_joints, 4, 4))
        for f in range(n_loop):
            frames[f] = kernels.fk(plan, q[f], t, out, scratch)
        return frames

    t_kernel, kernel_world = best(kernel_loop, 1)
    rows.append(("rig.kernels.fk per frame, into buffers", t_kernel * args.frames / n_loop))
    t_naive, naive = best(lambda: naive_fk(sk, q[:n_loop], t), 1)
    rows.append(("naive per-frame, per-joint loop", t_naive * args.frames / n_loop))

    err = np.abs(world[:n_loop] - naive).max()
    err32 = np.abs(world32[:n_loop] - naive).max()
    err_kernel = np.abs(kernel_world - naive).max()
    print(
        f"FK: {args.frames} frames x {sk.num_joints} joints ({len(sk.depth_levels)} depth levels), "
        f"best of {args.repeat}; loops timed on {n_loop} frames and scaled"
    )
    head = f"{'method':44s} {'total s':>9s} {'us/frame':>9s} {'speedup':>8s}"
    print(head)
    print("-" * len(head))
    naive_total = rows[-1][1]
    for name, total in rows:
        print(
            f"{name:44s} {total:9.3f} {1e6 * total / args.frames:9.2f} {naive_total / total:7.1f}x"
        )
    print(
        f"max |batch - naive| = {err:.1e} (float64), {err32:.1e} (float32); "
        f"max |kernels.fk - naive| = {err_kernel:.1e}"
    )
    per_pose_table(args.sizes, args.calls)


if __name__ == "__main__":
    main()
