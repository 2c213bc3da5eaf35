"""Benchmark of the motion library (rig.library) on the sample library (the CMU clips in
../shared/assets/bvh/cmu, 120 fps subsampled to 30 fps).

    python3 bench/bench_library.py            # everything (about a minute)
    python3 bench/bench_library.py --quick    # smaller naive subset, fewer repeats

Tables: the similarity matrix (ours, vectorised, against a naive per-pair loop of the same
closed form: the naive one runs on a subset of window pairs and is extrapolated to all pairs,
as the table says), time and peak memory (tracemalloc: numpy's allocations) as the frame
count grows, and the growth exponent; graph build; synthesis; retrieval time per second of
query. One core: BLAS is limited to one thread before numpy is imported.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # "on one core", as the issue asks

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig.library.contacts import foot_skating  # noqa: E402
from rig.library.distance import (  # noqa: E402
    cloud_distance,
    distance_matrix,
    uniform_weights,
    window_clouds,
    window_starts,
)
from rig.library.features import world_positions  # noqa: E402
from rig.library.graph import WINDOW_FRAMES, build_graph, library_distances  # noqa: E402
from rig.library.index import build_library, load_library  # noqa: E402
from rig.library.search import search_library  # noqa: E402
from rig.library.synthesis import follow_path, random_walk  # noqa: E402

CMU = (ROOT / ".." / "shared" / "assets" / "bvh" / "cmu").resolve()


def _best(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _peak_mib(fn) -> float:
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def _table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    repeats = 1 if args.quick else 3
    print(f"load average at start: {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        build_library([CMU], Path(tmp) / "lib")
        build_s = time.perf_counter() - t
        t = time.perf_counter()
        build_library([CMU], Path(tmp) / "lib")
        rebuild_s = time.perf_counter() - t
        load_s = _best(lambda: load_library(Path(tmp) / "lib"), repeats)
        lib = load_library(Path(tmp) / "lib")
    _table(
        "library index",
        ["clips", "frames", "build s", "rebuild (nothing new) s", "load s"],
        [[str(len(lib.clips)), str(lib.frame_count), f"{build_s:.2f}", f"{rebuild_s:.3f}",
          f"{load_s:.3f}"]],
    )  # fmt: skip

    # --- similarity matrix: ours at growing sizes, and the naive loop extrapolated
    k = WINDOW_FRAMES
    starts = window_starts(lib.clip_starts, k)
    clouds = window_clouds(lib.positions, starts, k)
    weights = uniform_weights(clouds.shape[1])
    naive_n = 40 if args.quick else 80
    sub = clouds[:naive_n]
    t = time.perf_counter()
    for a in sub:
        for b in sub:
            cloud_distance(a, b, weights)
    naive_per_pair = (time.perf_counter() - t) / naive_n**2
    rows = []
    sizes = [n for n in (250, 500, 1000, 2000) if n < len(clouds)] + [len(clouds)]
    times, mems = [], []
    for n in sizes:
        c = clouds[:n]
        s = _best(lambda c=c: distance_matrix(c), repeats)
        m = _peak_mib(lambda c=c: distance_matrix(c))
        times.append(s)
        mems.append(m)
        naive = naive_per_pair * n * n
        rows.append([str(n), f"{s:.3f}", f"{m:.1f}", f"{naive:.1f} (extrapolated)",
                     f"{naive / s:.0f}x"])  # fmt: skip
    _table(
        f"similarity matrix, windows of {k} frames ({clouds.shape[1]} points), one core "
        f"(naive: measured on {naive_n} x {naive_n} pairs = {naive_per_pair * 1e6:.1f} us/pair)",
        ["windows", "ours s", "ours peak MiB", "naive loop s", "speed-up"],
        rows,
    )
    grow_t = np.polyfit(np.log(sizes[-3:]), np.log(times[-3:]), 1)[0]
    grow_m = np.polyfit(np.log(sizes[-3:]), np.log(mems[-3:]), 1)[0]
    print(f"growth with windows N over the last three sizes: time ~ N^{grow_t:.2f}, memory ~ "
          f"N^{grow_m:.2f} (both tend to N^2 for large N: the result is N x N float32 and the "
          "products are N x N per block)")  # fmt: skip

    # --- graph
    dists = library_distances(lib)
    graph_s = _best(lambda: build_graph(lib, distances=dists), repeats)
    total_s = _best(lambda: build_graph(lib), 1)
    g = build_graph(lib, distances=dists)
    _table(
        "motion graph (threshold 0.04 m RMS)",
        ["candidates", "transitions kept", "segments kept / all", "frames kept / all",
         "graph s (given D)", "graph s (with D)"],
        [[str(g.candidates), str(len(g.transitions)), f"{g.segment_count} / {g.segments_total}",
          f"{g.frames} / {lib.frame_count}", f"{graph_s:.3f}", f"{total_s:.3f}"]],
    )  # fmt: skip

    # --- synthesis
    rows = []
    for hold in (True, False):
        walk_s = _best(lambda hold=hold: random_walk(g, 30.0, seed=1, hold_feet=hold), repeats)
        w = random_walk(g, 30.0, seed=1, hold_feet=hold)
        p = world_positions(lib.skeleton, w.rotations, w.root)
        blend_skate = np.mean([
            foot_skating(lib.skeleton, p[b0 - 1 : b0 + g.window + 1], lib.fps)
            for b0 in w.blend_starts if b0 >= 1
        ])  # fmt: skip
        rows.append(["random walk 30 s", "on" if hold else "off", f"{walk_s:.3f}",
                     f"{w.duration_s / walk_s:.0f}", str(len(w.blend_starts)),
                     f"{foot_skating(lib.skeleton, p, lib.fps):.3f}", f"{blend_skate:.3f}"])  # fmt: skip
    path = np.array([[0.0, 0.0], *[(0.05 * y * y / 8.0, y) for y in np.linspace(1, 8, 8)]])
    follow_s = _best(lambda: follow_path(g, path, max_expansions=800), 1)
    f = follow_path(g, path, max_expansions=800)
    p = world_positions(lib.skeleton, f.rotations, f.root)
    rows.append(["follow an 8 m curve", "on", f"{follow_s:.3f}", f"{f.duration_s / follow_s:.1f}",
                 str(len(f.blend_starts)), f"{foot_skating(lib.skeleton, p, lib.fps):.3f}", ""])  # fmt: skip
    walks = np.isin([c.name[:2] for c in lib.clips], ["07", "08"])
    clip_skate = np.mean([
        foot_skating(lib.skeleton, lib.positions[c.start : c.stop], lib.fps)
        for c, is_walk in zip(lib.clips, walks, strict=True) if is_walk
    ])  # fmt: skip
    _table(
        f"synthesis (foot skating, m/s; the library's own walks 07_*, 08_*: {clip_skate:.3f})",
        [
            "what",
            "feet held",
            "s",
            "motion s per s",
            "transitions",
            "foot skating m/s",
            "in blends m/s",
        ],  # fmt: skip
        rows,
    )

    # --- retrieval
    rows = []
    driven = np.ones(lib.skeleton.num_joints, bool)
    clip = lib.clips[lib.clip_index("08_04")]
    for seconds in (1.0, 2.0, 3.0):
        n = int(seconds * lib.fps)
        rot, root = (
            lib.rotations[clip.start : clip.start + n],
            lib.root[clip.start : clip.start + n],
        )
        s = _best(lambda rot=rot, root=root: search_library(lib, rot, root, driven), repeats)
        rows.append([f"{seconds:.0f}", str(n), f"{s:.3f}", f"{s / seconds:.3f}"])
    _table(
        f"retrieval (subsequence DTW against {lib.frame_count} library frames)",
        ["query s", "query frames", "search s", "s per query second"],
        rows,
    )
    print(f"\nload average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
