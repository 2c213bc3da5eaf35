"""Viewer benchmark (EGL offscreen, Mesa llvmpipe here): frame time of the default character
and of a ~100,000-vertex character at 1280x720, and, with the simulated armature at 1 kHz,
the latency from a sample's arrival to its frame drawn, the time the live loop adds before
the draw call, and the process's CPU use.

    python bench/bench_view.py [--seconds 5] [--size 1280x720] [--no-device]

Run it alone: timings on a shared machine are noisy. The first frames (shader compilation)
are not measured.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rig.character import Character, SkinnedMesh
from rig.formats import default_character
from rig.view.app import ViewOptions
from rig.view.offscreen import create_egl_context, run_offscreen
from rig.view.sources import RestPoseSource


def tiled_character(base: Character, min_vertices: int = 100_000) -> Character:
    """Copies of `base`'s meshes side by side (all skinned to its skeleton), at least
    `min_vertices` vertices in all: a heavy character for the frame-time test."""
    mesh = base.meshes[0]
    copies = int(np.ceil(min_vertices / mesh.num_vertices))
    lower, upper = base.bounds()
    step = float(upper[0] - lower[0]) * 1.1
    meshes = []
    for i in range(copies):
        offset = np.array([(i - (copies - 1) / 2) * step, 0.0, 0.0], dtype=np.float32)
        meshes.append(
            SkinnedMesh(
                f"{mesh.name}-{i}",
                mesh.positions + offset,
                mesh.normals,
                mesh.faces,
                mesh.joints,
                mesh.weights,
                mesh.uvs,
                mesh.base_color,
                mesh.base_color_texture,
            )  # fmt: skip
        )
    return Character(f"{base.name} x{copies}", base.skeleton, meshes)


class PosingSource:
    """The rest pose with the palette re-uploaded each frame (what a live frame costs)."""

    def __init__(self, character: Character) -> None:
        self.frame = RestPoseSource(character).frame

    def update(self, now_ns=None):
        return self.frame


class CpuPerFrame:
    """on_frame hook: the process's CPU time (all threads, llvmpipe's included) per frame from
    frame `skip` on. Unlike wall time it barely changes when other processes share the cores."""

    def __init__(self, skip: int = 5) -> None:
        self.skip = skip
        self.first: tuple[int, float] | None = None
        self.last: tuple[int, float] | None = None

    def __call__(self, i: int, viewer) -> None:
        if i == self.skip:
            self.first = (i, time.process_time())
        elif i > self.skip:
            self.last = (i, time.process_time())

    @property
    def ms(self) -> float | None:
        if self.first is None or self.last is None or self.last[0] == self.first[0]:
            return None
        return 1e3 * (self.last[1] - self.first[1]) / (self.last[0] - self.first[0])


def frame_time(ctx, character: Character, size, seconds: float, skinning: str) -> dict:
    cpu = CpuPerFrame()
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    stats = run_offscreen(
        character, PosingSource(character),
        ViewOptions(size=size, exit_after=seconds, fps=0, skinning=skinning), ctx=ctx,
        on_frame=cpu,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    return {
        "what": f"{character.name} ({character.num_vertices} v), {skinning}",
        "frame_ms_p50": stats["frame_ms_p50"],
        "frame_ms_p99": stats["frame_ms_p99"],
        "fps": stats["fps"],
        "cpu_ms": cpu.ms,
        "cpu_percent": 100.0 * (time.process_time() - cpu0) / wall,
    }


def live_latency(ctx, character: Character, size, seconds: float) -> dict:
    from rig.live import LivePipeline, close_device, open_device, sim_module_names

    driver, sim = open_device("mock", rate_hz=1000)
    try:
        pipeline = LivePipeline(character, driver, module_names=sim_module_names(sim))
        deadline = time.monotonic() + 15
        while driver.latest() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        stats = run_offscreen(
            character, pipeline, ViewOptions(size=size, exit_after=seconds, fps=60), ctx=ctx
        )
        wall = time.perf_counter() - t0
    finally:
        close_device(driver, sim)
    return {
        "what": f"live --mock, 60 fps paced, device {stats['device_rate_hz']:.0f} Hz",
        "latency_ms_p50": stats["latency_ms_p50"],
        "latency_ms_p99": stats["latency_ms_p99"],
        "loop_ms_p50": stats["loop_ms_p50"],
        "loop_ms_p99": stats["loop_ms_p99"],
        "loop_cpu_ms_p50": stats["loop_cpu_ms_p50"],
        "loop_cpu_ms_p99": stats["loop_cpu_ms_p99"],
        "fps": stats["fps"],
        "dropped": stats["dropped"],
        "cpu_percent": 100.0 * (time.process_time() - cpu0) / wall,
        "note": "CPU includes the driver's reader thread (the simulator is another process)",
    }


def fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--no-device", action="store_true", help="skip the simulated armature")
    args = ap.parse_args()
    size = tuple(int(x) for x in args.size.lower().split("x"))
    ctx = create_egl_context()
    print(f"renderer: {ctx.info['GL_RENDERER']}  size {size[0]}x{size[1]}")
    base = default_character()
    heavy = tiled_character(base)
    frame_time(ctx, base, size, 1.0, "lbs")  # warm-up: llvmpipe compiles its shader variants
    rows = [
        frame_time(ctx, base, size, args.seconds, "lbs"),
        frame_time(ctx, base, size, args.seconds, "dqs"),
        frame_time(ctx, heavy, size, args.seconds, "lbs"),
        frame_time(ctx, heavy, size, args.seconds, "dqs"),
    ]
    print("\nframe time (unpaced, offscreen, includes glFinish)")
    print(
        f"{'character':44s} {'ms p50':>8s} {'ms p99':>8s} {'fps':>7s} {'CPU %':>7s} "
        f"{'CPU ms/frame':>12s}"
    )
    for r in rows:
        print(
            f"{r['what']:44s} {fmt(r['frame_ms_p50']):>8s} {fmt(r['frame_ms_p99']):>8s} "
            f"{fmt(r['fps']):>7s} {fmt(r['cpu_percent']):>7s} {fmt(r['cpu_ms']):>12s}"
        )
    print("(CPU ms/frame: all threads of this process, llvmpipe's included; steadier than wall")
    print(" time when other processes share the cores)")
    if args.no_device:
        return
    try:
        live = live_latency(ctx, base, size, args.seconds)
    except Exception as exc:  # the simulator needs micropython; report, do not hide
        print(f"\nlive latency: not measured ({type(exc).__name__}: {exc})")
        return
    print("\nlive: sample arrival -> frame drawn (glFinish), and the loop's own time")
    print(
        f"{'run':44s} {'lat p50':>8s} {'lat p99':>8s} {'loop p50':>9s} {'loop p99':>9s} {'fps':>6s} {'CPU %':>6s}"
    )
    print(
        f"{live['what']:44s} {fmt(live['latency_ms_p50']):>8s} {fmt(live['latency_ms_p99']):>8s} "
        f"{fmt(live['loop_ms_p50']):>9s} {fmt(live['loop_ms_p99']):>9s} {fmt(live['fps']):>6s} "
        f"{fmt(live['cpu_percent']):>6s}"
    )
    print(
        f"loop CPU time (this thread only, without waiting for a core): p50 "
        f"{fmt(live['loop_cpu_ms_p50'])} ms, p99 {fmt(live['loop_cpu_ms_p99'])} ms"
    )
    print(
        f"(loop = pipeline.update() + palette upload, goal < 2 ms p99; dropped {live['dropped']})"
    )


if __name__ == "__main__":
    main()
