"""Automatic weights benchmark: bone heat (rig.weights) on the MakeHuman base body.

    python bench/bench_weights.py [--obj ../shared/assets/mesh/makehuman_base_hm08.obj]
                                  [--repeats 3] [--voxels 128]

The `body` group of the OBJ (quads, read as triangles) is the skin; the joint
positions are the centroids of the `joint-*` helper groups; the skeleton is a 23-joint body
(spine, neck, head, clavicles, arms, legs, no fingers or toes). Prints seconds per stage
(laplacian, visibility, solve) as the median of the repeats. Times are noisy on a shared
machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from rig.formats.mesh import group_centroids, read_obj
from rig.skeleton import Skeleton
from rig.weights import bone_heat, bone_segments

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OBJ = ROOT / ".." / "shared" / "assets" / "mesh" / "makehuman_base_hm08.obj"

JOINTS = (
    # name, parent
    ("pelvis", None), ("spine-4", "pelvis"), ("spine-3", "spine-4"), ("spine-2", "spine-3"),
    ("spine-1", "spine-2"), ("neck", "spine-1"), ("head", "neck"),
    ("l-clavicle", "spine-1"), ("l-shoulder", "l-clavicle"), ("l-elbow", "l-shoulder"),
    ("l-hand", "l-elbow"), ("r-clavicle", "spine-1"), ("r-shoulder", "r-clavicle"),
    ("r-elbow", "r-shoulder"), ("r-hand", "r-elbow"),
    ("l-upper-leg", "pelvis"), ("l-knee", "l-upper-leg"), ("l-ankle", "l-knee"),
    ("l-foot-1", "l-ankle"), ("r-upper-leg", "pelvis"), ("r-knee", "r-upper-leg"),
    ("r-ankle", "r-knee"), ("r-foot-1", "r-ankle"),
)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--obj", type=Path, default=DEFAULT_OBJ)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--voxels", type=int, default=128, help="voxel_resolution")
    args = ap.parse_args()

    t = time.perf_counter()
    helpers = group_centroids(args.obj)
    verts, triangles, _ = read_obj(args.obj, ["body"])
    names = [n for n, _ in JOINTS]
    parents = [-1 if p is None else names.index(p) for _, p in JOINTS]
    pos = np.array([helpers[f"joint-{n}"] for n in names])
    skeleton = Skeleton.from_world_positions(names, parents, pos)
    t_parse = time.perf_counter() - t
    segments, _ = bone_segments(skeleton.parents, pos)

    runs = [
        bone_heat(verts, triangles, skeleton, voxel_resolution=args.voxels, progress=False)
        for _ in range(args.repeats)
    ]
    med = {k: statistics.median(r.timings[k] for r in runs) for k in runs[0].timings}
    best = min(r.timings["total"] for r in runs)
    notes = runs[0].notes or ["none"]

    print(
        f"\nbone heat weights, MakeHuman hm08 body: {len(verts):,} vertices, {len(triangles):,} "
        f"triangles, {skeleton.num_joints} joints / {len(segments)} bone segments, "
        f"voxel resolution {args.voxels}, 4 influences (OBJ parse {t_parse:.2f} s, not counted)\n"
    )
    print(f"| {'stage':<12} | {'seconds':>8} |")
    print(f"|{'-' * 14}|{'-' * 10}|")
    for k in ("laplacian", "visibility", "solve"):
        print(f"| {k:<12} | {med[k]:8.3f} |")
    print(f"| {'total':<12} | {med['total']:8.3f} |  (best of {args.repeats}: {best:.3f} s)")
    print(f"\nfallbacks: {'; '.join(notes)}; goal: under 2 s")
    print(f"(load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus)")


if __name__ == "__main__":
    main()
