"""Deformer benchmark: every skinning mode (rig.deform.modes.SKINNING_MODES) side by side, one
run: CPU time, GPU time, the centers-of-rotation precompute, and what each does to the shape.

    python bench/bench_deform.py [--seconds 2] [--rounds 7] [--size 1280x720] [--no-gpu]
                                 [--tables measures,precompute,cpu,gpu]

Tables (the load average is printed with each: compare the rows of one run):
  cpu        per frame, one core, the compiled skinners (positions and normals) of a 100k-vertex
             character (the default character tiled, bench_view's `tiled_character`) and of
             the default character; median over rounds of the median of 5 frames, the modes
             interleaved round by round so load changes hit them alike
  gpu        EGL offscreen (llvmpipe here) on the default character: the transform-feedback
             skinning pass alone (palette upload + skin + glFinish: the median wall time, and
             the process CPU time per pass, llvmpipe's threads included, which a loaded machine
             disturbs less; median over rounds, interleaved) and the whole viewer frame at --size (bench_view's `frame_time`:
             p50 wall and CPU ms per frame); each mode / LBS beside it
  precompute the optimized centers of rotation (rig.deform.cor.optimized_centers, binned) of the
             default character, the tiled 100k character and a 100k-vertex capped cylinder
             (wall and process CPU time: one thread, so CPU time is what a quiet machine takes);
             and reading them back from the cache file
  measures   a closed cylinder (r 0.12 m, h 1.2 m, two bones, smooth weights over its middle
             40 %): twisted 180 degrees, the middle cross-section's area / rest area; bent 90
             degrees, the volume change (signed volume of the closed mesh) and the largest
             radial bulge (growth of a vertex's distance to its nearest posed bone, / r).
             The default character bent 90 degrees at the elbow, knee and shoulder (one joint
             at a time, about an axis orthogonal to the bone): the same two measures locally
             (tests/support/deform_shapes.py `joint_bend_measures`): r = the median distance
             from the joint to its crease vertices, volume change over a limb section pi r^2 6r,
             bulge over the vertices within 3 r weighted only to the parent, joint and child
             bones, / r.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.support: the shapes

from bench_view import frame_time, tiled_character  # noqa: E402

from rig.deform import cor  # noqa: E402
from rig.deform.measures import polygon_area, segment_distance, signed_volume  # noqa: E402
from rig.deform.modes import SKINNING_MODES  # noqa: E402
from rig.formats import default_character  # noqa: E402
from rig.skinning import make_skinner  # noqa: E402
from rig.transforms import dq_from_matrix  # noqa: E402
from tests.support.deform_shapes import (  # noqa: E402
    JOINT_SITES,
    capped_cylinder,
    joint_bend,
    joint_bend_measures,
    middle_joint_pose,
    middle_ring,
)


def load_average() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min) {five:.2f} (5 min), {os.cpu_count()} cores"


def posed(character, seed: int = 3) -> np.ndarray:
    """A reproducible non-rest palette (J, 4, 4) float32 (every joint turned up to 0.6 rad)."""
    from rig.skeleton import forward_kinematics, skinning_palette
    from rig.transforms import quat_from_axis_angle, quat_mul, quat_normalize

    sk = character.skeleton
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(sk.num_joints, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    turns = quat_from_axis_angle(axes, rng.uniform(-0.6, 0.6, sk.num_joints))
    world = forward_kinematics(sk, quat_normalize(quat_mul(sk.rest_rotations, turns)))
    return skinning_palette(world, sk.inverse_bind).astype(np.float32)


def cpu_table(rounds: int) -> None:
    base = default_character()
    big = tiled_character(base)
    print(f"\ncpu: one core, positions + normals per frame (ms)   [{load_average()}]")
    print(f"{'character':<34}" + "".join(f"{m:>16}" for m in SKINNING_MODES))
    for character in (big, base):
        palette = posed(character)
        skinners = {m: [make_skinner(m, mesh, character.skeleton) for mesh in character.meshes]
                    for m in SKINNING_MODES}  # fmt: skip
        outs = [(np.empty((mesh.num_vertices, 3), np.float32),
                 np.empty((mesh.num_vertices, 3), np.float32)) for mesh in character.meshes]  # fmt: skip
        times: dict[str, list[float]] = {m: [] for m in SKINNING_MODES}
        for _ in range(rounds):
            for mode in SKINNING_MODES:
                burst = []
                for _ in range(5):
                    t = time.perf_counter()
                    for skinner, out in zip(skinners[mode], outs, strict=True):
                        skinner(palette, out=out)
                    burst.append(time.perf_counter() - t)
                times[mode].append(statistics.median(burst))
        row = "".join(f"{1e3 * statistics.median(times[m]):>16.2f}" for m in SKINNING_MODES)
        print(f"{character.name + f' ({character.num_vertices} v)':<34}{row}")


def gpu_table(rounds: int, seconds: float, size: tuple[int, int]) -> None:
    from rig.view.offscreen import create_egl_context
    from rig.view.renderer import Renderer

    ctx = create_egl_context()
    character = default_character()
    palette = posed(character)
    palette_dq = dq_from_matrix(palette.astype(np.float64)).astype(np.float32)
    renderer = Renderer(ctx, character)
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    skin: dict[str, list[float]] = {m: [] for m in SKINNING_MODES}
    skin_cpu: dict[str, list[float]] = {m: [] for m in SKINNING_MODES}
    for mode in SKINNING_MODES:  # prepare every mode's data and compile once, unmeasured
        renderer.skinning = mode
        renderer.upload_palette(palette, palette_dq)
        renderer.skin()
    for _ in range(rounds):
        for mode in SKINNING_MODES:
            renderer.skinning = mode
            burst = []
            ctx.finish()
            cpu0 = time.process_time()  # llvmpipe's threads are this process's: its real work
            for _ in range(20):
                t = time.perf_counter()
                renderer.upload_palette(palette, palette_dq)
                renderer.skin()
                ctx.finish()
                burst.append(time.perf_counter() - t)
            skin_cpu[mode].append((time.process_time() - cpu0) / 20)
            skin[mode].append(statistics.median(burst))
    renderer.release()
    fbo.release()
    frames = {m: frame_time(ctx, character, size, seconds, m) for m in SKINNING_MODES}
    print(f"\ngpu: {character.name} ({character.num_vertices} v), EGL   [{load_average()}]")
    print(f"{'mode':<16}{'skin pass ms':>14}{'/ lbs':>8}{'skin cpu ms':>13}{'/ lbs':>8}"
          f"{'frame p50 ms':>14}{'/ lbs':>8}{'frame cpu ms':>14}{'/ lbs':>8}")  # fmt: skip
    lbs_skin = statistics.median(skin["lbs"])
    lbs_skin_cpu = statistics.median(skin_cpu["lbs"])
    lbs_frame = frames["lbs"]
    for mode in SKINNING_MODES:
        s = statistics.median(skin[mode])
        sc = statistics.median(skin_cpu[mode])
        f = frames[mode]
        cpu = f["cpu_ms"] or float("nan")
        print(f"{mode:<16}{1e3 * s:>14.3f}{s / lbs_skin:>8.2f}{1e3 * sc:>13.3f}"
              f"{sc / lbs_skin_cpu:>8.2f}{f['frame_ms_p50']:>14.2f}"
              f"{f['frame_ms_p50'] / lbs_frame['frame_ms_p50']:>8.2f}{cpu:>14.2f}"
              f"{cpu / (lbs_frame['cpu_ms'] or float('nan')):>8.2f}")  # fmt: skip


def precompute_table() -> None:
    base = default_character()
    cylinder = capped_cylinder(segments=250, rings=401)
    meshes = [
        (f"{base.name} ({base.num_vertices} v)", base.meshes, base.skeleton.num_joints),
        None,
        (f"capped cylinder ({cylinder.num_vertices} v)", cylinder.meshes, 3),
    ]
    big = tiled_character(base)
    meshes[1] = (f"{big.name} ({big.num_vertices} v)", big.meshes, big.skeleton.num_joints)
    print(f"\nprecompute: optimized centers of rotation (s), sigma {cor.COR_SIGMA}, "
          f"{cor.COR_RESOLUTION} bins per axis   [{load_average()}]")  # fmt: skip
    print(f"{'mesh':<40}{'build s':>10}{'build cpu s':>13}{'cached read s':>15}"
          f"{'with a center':>15}")  # fmt: skip
    cor.optimized_centers(*_arrays(cylinder.meshes[0]), 3)  # load the compiled kernel
    with tempfile.TemporaryDirectory() as folder:
        for name, mesh_list, j in meshes:  # type: ignore[misc]
            t, cpu = time.perf_counter(), time.process_time()
            count = 0
            for mesh in mesh_list:
                _, has = cor.cached_centers(*_arrays(mesh), j, cache_dir=Path(folder))
                count += int(has.sum())
            build, cpu = time.perf_counter() - t, time.process_time() - cpu
            t = time.perf_counter()
            for mesh in mesh_list:
                cor.cached_centers(*_arrays(mesh), j, cache_dir=Path(folder))
            read = time.perf_counter() - t
            total = sum(m.num_vertices for m in mesh_list)
            print(f"{name:<40}{build:>10.2f}{cpu:>13.2f}{read:>15.3f}{f'{count}/{total}':>15}")


def _arrays(mesh):
    return mesh.positions, mesh.faces, mesh.joints, mesh.weights


def measures_table() -> None:
    cylinder = capped_cylinder()
    mesh = cylinder.meshes[0]
    ring = middle_ring(cylinder)
    rest_area = polygon_area(mesh.positions[ring], (0.0, 1.0, 0.0))
    rest_volume = signed_volume(mesh.positions, mesh.faces)
    radius = float(np.linalg.norm(mesh.positions[0, [0, 2]]))
    print(f"\nmeasures (no timing)   [{load_average()}]")
    print(f"{'shape':<34}{'measure':<22}" + "".join(f"{m:>16}" for m in SKINNING_MODES))
    twist, volume, bulge = [], [], []
    for mode in SKINNING_MODES:
        skinner = make_skinner(mode, mesh, cylinder.skeleton)
        _, palette = middle_joint_pose(cylinder, (0.0, 1.0, 0.0), 180.0)
        p = skinner.positions(palette)
        twist.append(polygon_area(p[ring], (0.0, 1.0, 0.0)) / rest_area)
        world, palette = middle_joint_pose(cylinder, (1.0, 0.0, 0.0), 90.0)
        p = skinner.positions(palette)
        volume.append(signed_volume(p, mesh.faces) / rest_volume - 1.0)
        heads = world[:, :3, 3]
        bulge.append((segment_distance(p[:-2], heads[:2], heads[1:]).max() - radius) / radius)
    name = f"cylinder ({mesh.num_vertices} v)"
    print(f"{name:<34}{'twist 180: area ratio':<22}" + "".join(f"{x:>16.3f}" for x in twist))
    print(f"{'':<34}{'bend 90: volume':<22}" + "".join(f"{x:>+16.2%}" for x in volume))
    print(f"{'':<34}{'bend 90: bulge / r':<22}" + "".join(f"{x:>+16.3f}" for x in bulge))
    character = default_character()
    body = character.meshes[0]
    skinners = {m: make_skinner(m, body, character.skeleton) for m in SKINNING_MODES}
    for site, joint_name in JOINT_SITES.items():
        joint = character.skeleton.names.index(joint_name)
        rest, world, palette = joint_bend(character, joint, 90.0)
        values = [
            joint_bend_measures(
                character, joint, body.positions, skinners[m].positions(palette), rest, world
            )  # fmt: skip
            for m in SKINNING_MODES
        ]
        label = f"{character.name}: {site} ({joint_name})"
        print(f"{label:<34}{'bend 90: volume':<22}" + "".join(f"{v:>+16.2%}" for v, _ in values))
        print(f"{'':<34}{'bend 90: bulge / r':<22}" + "".join(f"{b:>+16.3f}" for _, b in values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="viewer frames per mode (s)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--size", default="1280x720")
    parser.add_argument("--no-gpu", action="store_true")
    parser.add_argument(
        "--tables",
        default="measures,precompute,cpu,gpu",
        help="which tables, comma-separated (default: all four)",
    )
    args = parser.parse_args()
    tables = set(args.tables.split(","))
    size = tuple(int(x) for x in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory() as folder:
        os.environ[cor.CACHE_ENV] = folder  # the user's cache stays as it was
        print(f"bench_deform: {load_average()}")
        if "measures" in tables:
            measures_table()
        if "precompute" in tables:
            precompute_table()
        if "cpu" in tables:
            cpu_table(args.rounds)
        if "gpu" in tables and not args.no_gpu:
            gpu_table(args.rounds, args.seconds, size)  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
