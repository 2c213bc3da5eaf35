"""CPU skinning benchmark: rig.skinning against plain numpy and libigl, one core.

    python bench/bench_skinning.py [--vertices 10000 100000 1000000] [--joints 64]
                                   [--influences 4] [--no-igl] [--no-numpy-rows]

Mesh: a synthetic tube-like cloud of V vertices whose K influences are drawn from the joints
near each vertex (spatially coherent, like exported meshes), random normalized weights, and a
random rigid palette of J bones. Every row computes positions and unit normals except the libigl
rows (`igl.lbs_matrix`: positions only, V' = M @ T). Each row is checked against ours before it
is timed. Times are per frame on one core: the median over rounds of the median of a burst of 5 frames
(and the best round); the rounds alternate between the rows so that load changes hit them
alike. On a shared machine they are noisy: compare the rows of one run.

The anchors: LBS and DQS written plainly for numba (@njit, parallel=False, one loop over the
vertices gathering their K influences from the (V, K) arrays, float32), the yardstick of the
compiled skinners (goal: ours within 1.3x). A summary table at the end gives ours / anchor at
every size. The load average is printed with each table.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core for BLAS (libigl dense row)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from numba import njit  # noqa: E402

from rig import transforms as tf  # noqa: E402
from rig.skinning import DualQuaternionSkinner, LinearBlendSkinner  # noqa: E402


def make_mesh(v: int, j: int, k: int, seed: int = 0, shuffle: bool = False):
    rng = np.random.default_rng(seed)
    u = rng.random(v) if shuffle else np.sort(rng.random(v))  # position along the "body"
    theta = rng.random(v) * 2 * np.pi
    positions = np.stack([0.1 * np.cos(theta), 2.0 * u, 0.1 * np.sin(theta)], axis=1)
    normals = np.stack([np.cos(theta), 0 * u, np.sin(theta)], axis=1)
    base = np.floor(u * (j - 6)).astype(np.int64)
    offsets = np.argsort(rng.random((v, 6)), axis=1)[:, :k]  # k distinct of 6 nearby joints
    joints = (base[:, None] + offsets).astype(np.uint16)
    weights = rng.random((v, k)) ** 2
    weights /= weights.sum(axis=1, keepdims=True)
    q = tf.quat_normalize(rng.standard_normal((j, 4)))
    palette = tf.trs_to_matrix(rng.standard_normal((j, 3)), q)
    return (
        positions.astype(np.float32),
        normals.astype(np.float32),
        joints,
        weights.astype(np.float32),
        palette.astype(np.float32),
    )


def lbs_gather_einsum(palette, joints, weights, positions, normals):
    """The plain numpy LBS: gather every influence's 3x4 matrix, blend, apply."""
    m = palette[joints.astype(np.intp), :3, :]  # (V, K, 3, 4)
    blended = np.einsum("vk,vkij->vij", weights, m)
    p = np.einsum("vij,vj->vi", blended[:, :, :3], positions) + blended[:, :, 3]
    n = np.einsum("vij,vj->vi", blended[:, :, :3], normals)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p, n


def dqs_gather_einsum(palette, joints, weights, positions, normals, pivot):
    """The plain numpy DQS, float32: gather every influence's dual quaternion, flip it to the
    pivot's hemisphere, blend with einsum, normalize, rotate with cross products."""
    dq = tf.dq_from_matrix(palette.astype(np.float64)).astype(np.float32)
    g = dq[joints.astype(np.intp)]  # (V, K, 8)
    p = dq[pivot]  # (V, 8)
    sign = np.where(np.einsum("vkc,vc->vk", g[..., :4], p[:, :4]) < 0, -1.0, 1.0)
    b = np.einsum("vk,vkc->vc", (weights * sign).astype(np.float32), g)
    b /= np.linalg.norm(b[:, :4], axis=1, keepdims=True)
    u, w, dv, dw = b[:, 0:3], b[:, 3:4], b[:, 4:7], b[:, 7:8]
    t = 2.0 * (w * dv - dw * u + np.cross(u, dv))

    def rotate(v):
        a = 2.0 * np.cross(u, v)
        return v + w * a + np.cross(u, a)

    return rotate(positions) + t, rotate(normals)


def dqs_transforms_reference(palette, joints, weights, positions, normals, pivot_order):
    """rig.transforms' general reference functions (dq_blend with the max-weight influence
    first, dq_transform_points, quat_rotate): what the tests compare against."""
    dq = tf.dq_from_matrix(palette.astype(np.float64)).astype(np.float32)
    jj = np.take_along_axis(joints.astype(np.intp), pivot_order, axis=1)
    ww = np.take_along_axis(weights, pivot_order, axis=1)
    blended = tf.dq_blend(dq[jj], ww)
    return tf.dq_transform_points(blended, positions), tf.quat_rotate(blended[:, :4], normals)


@njit(parallel=False, cache=True)
def lbs_anchor(palette, joints, weights, positions, normals, out_p, out_n):
    """Plain numba LBS: per vertex, the weighted sum of its K influences' 3x4 matrices, applied
    to the position and the normal (renormalized)."""
    m = np.empty((3, 4), dtype=np.float32)
    for v in range(positions.shape[0]):
        m[:] = 0.0
        for k in range(joints.shape[1]):
            w = weights[v, k]
            j = joints[v, k]
            for r in range(3):
                for c in range(4):
                    m[r, c] += w * palette[j, r, c]
        px, py, pz = positions[v, 0], positions[v, 1], positions[v, 2]
        nx, ny, nz = normals[v, 0], normals[v, 1], normals[v, 2]
        for r in range(3):
            out_p[v, r] = m[r, 0] * px + m[r, 1] * py + m[r, 2] * pz + m[r, 3]
            out_n[v, r] = m[r, 0] * nx + m[r, 1] * ny + m[r, 2] * nz
        s = np.sqrt(out_n[v, 0] ** 2 + out_n[v, 1] ** 2 + out_n[v, 2] ** 2)
        for r in range(3):
            out_n[v, r] /= s


@njit(parallel=False, cache=True)
def dqs_anchor(dq, joints, weights, pivot, positions, normals, out_p, out_n):
    """Plain numba DQS: per vertex, its K influences' dual quaternions flipped to the pivot's
    hemisphere, blended, normalized, applied to the position and the normal."""
    b = np.empty(8, dtype=np.float32)
    for v in range(positions.shape[0]):
        b[:] = 0.0
        pv = dq[pivot[v]]
        for k in range(joints.shape[1]):
            q = dq[joints[v, k]]
            w = weights[v, k]
            if q[0] * pv[0] + q[1] * pv[1] + q[2] * pv[2] + q[3] * pv[3] < 0:
                w = -w
            for c in range(8):
                b[c] += w * q[c]
        n = np.sqrt(b[0] ** 2 + b[1] ** 2 + b[2] ** 2 + b[3] ** 2)
        ux, uy, uz, w = b[0] / n, b[1] / n, b[2] / n, b[3] / n
        dx, dy, dz, dw = b[4] / n, b[5] / n, b[6] / n, b[7] / n
        tx = 2.0 * (w * dx - dw * ux + uy * dz - uz * dy)
        ty = 2.0 * (w * dy - dw * uy + uz * dx - ux * dz)
        tz = 2.0 * (w * dz - dw * uz + ux * dy - uy * dx)
        for src, dst, t in ((positions, out_p, True), (normals, out_n, False)):
            x, y, z = src[v, 0], src[v, 1], src[v, 2]
            ax = 2.0 * (uy * z - uz * y)
            ay = 2.0 * (uz * x - ux * z)
            az = 2.0 * (ux * y - uy * x)
            dst[v, 0] = x + w * ax + (uy * az - uz * ay) + (tx if t else 0.0)
            dst[v, 1] = y + w * ay + (uz * ax - ux * az) + (ty if t else 0.0)
            dst[v, 2] = z + w * az + (ux * ay - uy * ax) + (tz if t else 0.0)


def time_rows(
    fns: list, frames: int, burst: int = 5, min_seconds: float = 3.0
) -> list[tuple[float, float]]:
    """(median, best) seconds per call of each function. Each round calls every function
    `burst` times in a row (warm caches, like a live loop) and keeps the median of the burst;
    rounds alternate between the functions so that a change of machine load hits all rows."""
    for fn in fns:
        fn()
    per_round: list[list[float]] = [[] for _ in fns]
    start = time.perf_counter()
    rounds = 0
    while rounds < max(1, frames // burst) or (
        time.perf_counter() - start < min_seconds and rounds < 200
    ):
        for i, fn in enumerate(fns):
            burst_times = []
            for _ in range(burst):
                t = time.perf_counter()
                fn()
                burst_times.append(time.perf_counter() - t)
            per_round[i].append(statistics.median(burst_times))
        rounds += 1
    return [(statistics.median(t), min(t)) for t in per_round]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--joints", type=int, default=64)
    ap.add_argument("--influences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--no-igl", action="store_true", help="skip the libigl rows")
    ap.add_argument(
        "--no-numpy-rows", action="store_true", help="skip the plain numpy and reference rows"
    )
    ap.add_argument(
        "--shuffle", action="store_true", help="vertices in random order (worst case for caches)"
    )
    args = ap.parse_args()
    summary = [run(args, v) for v in args.vertices]
    try:
        from rig import compiled

        kernels_used = "numba" if compiled.ENABLED else f"numpy ({compiled.reason_disabled()})"
    except ImportError:
        kernels_used = "numpy (no rig.compiled)"
    print(f"\nsummary: ours / numba anchor (medians; goal <= 1.3x), rig.skinning kernels: "
          f"{kernels_used}, load average {os.getloadavg()[0]:.2f}")  # fmt: skip
    print(f"| {'vertices':>10} | {'LBS ours/anchor':>15} | {'DQS ours/anchor':>15} |")
    print(f"|{'-' * 12}|{'-' * 17}|{'-' * 17}|")
    for v, lbs_ratio, dqs_ratio in summary:
        print(f"| {v:>10,} | {lbs_ratio:14.2f}x | {dqs_ratio:14.2f}x |")


def run(args, v: int) -> tuple[int, float, float]:
    """The table of one mesh size; returns (V, LBS ours / anchor, DQS ours / anchor)."""
    j, k = args.joints, args.influences
    positions, normals, joints, weights, palette = make_mesh(v, j, k, shuffle=args.shuffle)
    out = (np.empty((v, 3), np.float32), np.empty((v, 3), np.float32))

    t = time.perf_counter()
    lbs = LinearBlendSkinner(joints, weights, j, positions, normals)
    build_lbs = time.perf_counter() - t
    t = time.perf_counter()
    dqs = DualQuaternionSkinner(joints, weights, j, positions, normals)
    build_dqs = time.perf_counter() - t
    pivot_order = np.argsort(-weights, axis=1, kind="stable")

    rows: list[tuple[str, str, object]] = []
    ref_lbs = lbs(palette)
    rows.append(("LBS", "ours (rig.skinning.LinearBlendSkinner)", lambda: lbs(palette, out=out)))
    rows.append(
        ("LBS", "ours, positions only (.positions)", lambda: lbs.positions(palette, out=out[0]))
    )
    anchor_out = (np.empty((v, 3), np.float32), np.empty((v, 3), np.float32))
    joints_i = joints.astype(np.intp)
    pal34 = np.ascontiguousarray(palette[:, :3, :])
    lbs_anchor(pal34, joints_i, weights, positions, normals, *anchor_out)
    assert np.allclose(anchor_out[0], ref_lbs[0], atol=1e-4)
    assert np.allclose(anchor_out[1], ref_lbs[1], atol=1e-4)
    rows.append(
        (
            "LBS",
            "numba anchor (plain @njit loop over (V, K))",
            lambda: lbs_anchor(pal34, joints_i, weights, positions, normals, *anchor_out),
        )
    )
    if not args.no_numpy_rows:
        check = lbs_gather_einsum(palette, joints, weights, positions, normals)
        assert np.allclose(check[0], ref_lbs[0], atol=1e-4) and np.allclose(
            check[1], ref_lbs[1], atol=1e-4
        )
        rows.append(
            (
                "LBS",
                "plain numpy gather + einsum",
                lambda: lbs_gather_einsum(palette, joints, weights, positions, normals),
            )
        )
    if not args.no_igl:
        try:
            import igl

            w_dense = np.zeros((v, j))
            np.add.at(w_dense, (np.repeat(np.arange(v), k), joints.ravel()), weights.ravel())
            m_dense = igl.lbs_matrix(positions.astype(np.float64), w_dense)  # (V, 4J) dense
            m_sparse = sp.csr_matrix(m_dense)
            t_stack = np.ascontiguousarray(palette[:, :3, :].transpose(0, 2, 1).reshape(4 * j, 3))
            t64 = t_stack.astype(np.float64)
            assert np.allclose(m_dense @ t64, ref_lbs[0], atol=1e-4)
            rows.append(
                ("LBS", "libigl lbs_matrix, dense M @ T (positions only)", lambda: m_dense @ t64)
            )
            rows.append(
                (
                    "LBS",
                    "libigl lbs_matrix as scipy CSR, M @ T (positions only)",
                    lambda: m_sparse @ t64,
                )
            )
        except ImportError:
            print("libigl not installed: skipping its rows (pip install libigl)")

    ref_dqs = dqs(palette)
    rows.append(("DQS", "ours (rig.skinning.DualQuaternionSkinner)", lambda: dqs(palette, out=out)))
    rows.append(
        ("DQS", "ours, positions only (.positions)", lambda: dqs.positions(palette, out=out[0]))
    )
    pivot = joints[np.arange(v), pivot_order[:, 0]].astype(np.intp)
    dq32 = tf.dq_from_matrix(palette.astype(np.float64)).astype(np.float32)
    dqs_anchor(dq32, joints_i, weights, pivot, positions, normals, *anchor_out)
    assert np.allclose(anchor_out[0], ref_dqs[0], atol=1e-4)
    assert np.allclose(anchor_out[1], ref_dqs[1], atol=1e-4)
    rows.append(
        (
            "DQS",
            "numba anchor (plain @njit loop over (V, K))",
            lambda: dqs_anchor(dq32, joints_i, weights, pivot, positions, normals, *anchor_out),
        )
    )
    numpy_rows = (
        ()
        if args.no_numpy_rows
        else (
            (
                lambda: dqs_gather_einsum(palette, joints, weights, positions, normals, pivot),
                "plain numpy gather + einsum",
            ),
            (
                lambda: dqs_transforms_reference(
                    palette, joints, weights, positions, normals, pivot_order
                ),
                "rig.transforms reference (dq_blend, dq_transform_points)",
            ),
        )
    )
    for fn, name in numpy_rows:
        check = fn()
        assert np.allclose(check[0], ref_dqs[0], atol=1e-4)
        assert np.allclose(check[1], ref_dqs[1], atol=1e-4)
        rows.append(("DQS", name, fn))

    timed = time_rows([fn for _, _, fn in rows], args.frames)
    results = [
        (kind, name, med, best) for (kind, name, _), (med, best) in zip(rows, timed, strict=True)
    ]

    print(
        f"\nskinning {v:,} vertices, {j} bones, {k} influences, one core "
        f"(build: LBS {build_lbs * 1e3:.0f} ms, DQS {build_dqs * 1e3:.0f} ms, "
        f"{dqs.num_pairs} pivot/joint pairs{', shuffled vertex order' if args.shuffle else ''})\n"
    )
    header = (
        f"| {'method':<60} | {'ms/frame':>8} | {'best ms':>7} | {'Mvert/s':>7} | {'speedup':>7} |"
    )
    print(
        f"(numpy {np.__version__}, scipy {scipy.__version__}, "
        f"{platform.machine()}, {os.cpu_count()} cpus, load average "
        f"{os.getloadavg()[0]:.2f})\n"
    )
    print(header)
    print("|" + "-" * 62 + "|" + "-" * 10 + "|" + "-" * 9 + "|" + "-" * 9 + "|" + "-" * 9 + "|")
    for kind in ("LBS", "DQS"):
        ours = next(r for r in results if r[0] == kind)[2]
        for r in results:
            if r[0] != kind:
                continue
            _, name, med, best = r
            label = f"{kind} {name}"
            print(
                f"| {label:<60} | {med * 1e3:8.2f} | {best * 1e3:7.2f} | {v / med / 1e6:7.1f} | "
                f"{med / ours:6.2f}x |"
            )
    print("\nspeedup = that row's time / ours (higher = ours faster), medians.")
    ratio = {}
    for kind in ("LBS", "DQS"):
        ours = next(r for r in results if r[0] == kind)[2]
        anchor = next(r for r in results if r[0] == kind and r[1].startswith("numba anchor"))[2]
        ratio[kind] = ours / anchor
    return v, ratio["LBS"], ratio["DQS"]


if __name__ == "__main__":
    main()
