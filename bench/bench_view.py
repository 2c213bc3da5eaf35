"""Viewer benchmark (EGL offscreen, Mesa llvmpipe here): frame time of the default character
and of a ~100,000-vertex character at 1280x720, and, with the simulated armature at 1 kHz
(`rig view --mock`'s path), the sample-to-frame latency at 60 fps.

    python bench/bench_view.py [--seconds 5] [--size 1280x720] [--no-device] [--burner]
                               [--rounds 1] [--latency-only] [--reader auto|thread|process|both]

Latency rows (ms, p50 / p99 over the run, each ending when the frame is complete: after
glFinish):
    device-to-frame   from when the device took the sample (its device time mapped to host
                      time through the driver's PING clock offset): what a GIL stall of the
                      reader cannot hide
    receive-to-frame  from the driver's receive stamp of the sample (today's figure)
    device-to-receive the driver's own link latency (LinkStats), as seen inside the viewer
    render            draw call issued -> frame complete (GPU submit + glFinish)
    loop              pipeline.update() + palette upload (before the draw call)
The goals read off it: device-to-frame p50 within 2 ms of the render p50, p99 within 4 ms of
the render p99 (the "excess" columns), quiet and with a CPU burner.

--burner also runs every latency row with a busy-loop process pinned to one core (quiet and
burner rows alternate, --rounds times each). --reader both runs each row with the driver's
reader in a thread of this process (where a draw call's GIL hold stalls it) and in its own
process. The load average is printed with every row: compare rows of one run, not runs of
different days. The first frames (shader compilation) are not measured.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from contextlib import contextmanager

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


@contextmanager
def cpu_burner(enabled: bool):
    """A busy-loop child process pinned to the last core while the block runs (None: off)."""
    if not enabled:
        yield None
        return
    cpu = (os.cpu_count() or 1) - 1
    code = f"import os\nos.sched_setaffinity(0, {{{cpu}}})\nwhile True:\n    pass\n"
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        time.sleep(0.5)  # let it take its core
        yield proc
    finally:
        proc.kill()
        proc.wait()


def load_average() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.2f}/{five:.2f}"


def open_mock(reader: str):
    """(driver, sim) on the simulated humanoid at 1 kHz, as `rig view --mock` opens it
    (reader "auto": `rig.live.open_device`), or with the driver's reader forced to "thread"
    or "process" (`device.driver.Driver(reader=...)`)."""
    from rig.live import close_device, open_device

    if reader == "auto":
        return open_device("mock", rate_hz=1000)
    from device.driver import Driver
    from device.errors import PortNotFoundError
    from device.reader import PortProvider
    from device.sim import SimulatedArmature

    sim = SimulatedArmature(assembly="humanoid", register=False)
    sim.start()

    def lookup() -> str:
        if sim.port is None:
            raise PortNotFoundError("the simulated armature is unplugged")
        return sim.port

    try:
        port = PortProvider(lookup, serial_number=sim.serial_number)
        return Driver(port, rate_hz=1000, reader=reader).start(), sim
    except BaseException:
        close_device(None, sim)
        raise


def live_latency(
    ctx, character: Character, size, seconds: float, burner: bool, reader: str
) -> dict:
    """One paced 60 fps offscreen run on the simulated armature at 1 kHz; the stats dict's
    latency and time figures (ms)."""
    from rig.live import LivePipeline, close_device, sim_module_names

    with cpu_burner(burner):
        load = load_average()
        driver, sim = open_mock(reader)
        try:
            pipeline = LivePipeline(character, driver, module_names=sim_module_names(sim))
            deadline = time.monotonic() + 15
            # streaming, and the clock offset known (the driver pings fast at the start)
            while (driver.latest() is None or driver.clock_offset_ns is None) and (
                time.monotonic() < deadline
            ):
                time.sleep(0.01)
            where = "reader process" if driver.reader_pid is not None else "reader thread"
            cpu0 = time.process_time()
            t0 = time.perf_counter()
            stats = run_offscreen(
                character, pipeline, ViewOptions(size=size, exit_after=seconds, fps=60), ctx=ctx
            )
            wall = time.perf_counter() - t0
            pipeline.close()
        finally:
            close_device(driver, sim)
    row = {
        "what": f"{where}, {'CPU burner on 1 core' if burner else 'quiet'}",
        "load": load,
        "cpu_percent": 100.0 * (time.process_time() - cpu0) / wall,
        "rate_hz": stats["device_rate_hz"],
    }
    for key in ("device_to_frame", "receive_to_frame", "device_to_receive", "render", "loop"):
        row[key] = (stats[f"{key}_ms_p50"], stats[f"{key}_ms_p99"])
    for key in ("fps", "dropped", "device_to_frame_samples", "device_to_frame_unavailable"):
        row[key] = stats[key]
    return row


def excess(row: dict, i: int) -> float | None:
    """device-to-frame minus render at percentile i (0: p50, 1: p99), ms."""
    a, b = row["device_to_frame"][i], row["render"][i]
    return None if a is None or b is None else a - b


def print_latency(rows: list[dict]) -> None:
    def pair(v) -> str:
        return f"{fmt(v[0])} / {fmt(v[1])}"

    print(
        "\nlive --mock at 60 fps, device 1 kHz: latency to frame complete (glFinish), "
        "ms p50 / p99; load = 1/5-min average"
    )
    head = (
        f"{'run':40s} {'load':>9s} {'device-to-frame':>16s} {'receive-to-frame':>17s} "
        f"{'device-to-receive':>18s} {'render':>14s} {'loop':>12s} {'excess p50':>10s} "
        f"{'excess p99':>10s} {'fps':>6s} {'CPU %':>6s}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['what']:40s} {r['load']:>9s} {pair(r['device_to_frame']):>16s} "
            f"{pair(r['receive_to_frame']):>17s} {pair(r['device_to_receive']):>18s} "
            f"{pair(r['render']):>14s} {pair(r['loop']):>12s} {fmt(excess(r, 0)):>10s} "
            f"{fmt(excess(r, 1)):>10s} {fmt(r['fps']):>6s} {fmt(r['cpu_percent']):>6s}"
        )
        if r["device_to_frame_unavailable"]:
            print(f"  device-to-frame n/a: {r['device_to_frame_unavailable']}")
    print(
        "excess = device-to-frame minus render at the same percentile; goals: p50 <= 2 ms, "
        "p99 <= 4 ms"
    )
    rates = ", ".join(f"{r['rate_hz']:.0f}" for r in rows)
    print(
        f"device rates seen (Hz): {rates}; CPU % is this process (the driver's reader "
        "included when it is a thread; the simulator and a reader process are not)"
    )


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
    ap.add_argument("--burner", action="store_true", help="also run with a CPU burner")
    ap.add_argument("--rounds", type=int, default=1, help="latency runs of each kind")
    ap.add_argument("--latency-only", action="store_true", help="skip the frame-time table")
    ap.add_argument(
        "--reader",
        choices=("auto", "thread", "process", "both"),
        default="auto",
        help="where the driver reads (auto: as rig view --mock; both: thread and process rows)",
    )
    args = ap.parse_args()
    size = tuple(int(x) for x in args.size.lower().split("x"))
    ctx = create_egl_context()
    print(
        f"renderer: {ctx.info['GL_RENDERER']}  size {size[0]}x{size[1]}  "
        f"load average {load_average()}  cores {os.cpu_count()}"
    )
    base = default_character()
    frame_time(ctx, base, size, 1.0, "lbs")  # warm-up: llvmpipe compiles its shader variants
    if not args.latency_only:
        heavy = tiled_character(base)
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
        print("(CPU ms/frame: all threads of this process, llvmpipe's included; steadier than")
        print(" wall time when other processes share the cores)")
    if args.no_device:
        return
    live_rows = []
    try:
        readers = ("thread", "process") if args.reader == "both" else (args.reader,)
        for _ in range(max(1, args.rounds)):
            for burner in (False, True) if args.burner else (False,):
                for reader in readers:
                    live_rows.append(live_latency(ctx, base, size, args.seconds, burner, reader))
    except Exception as exc:  # the simulator needs micropython; report, do not hide
        print(f"\nlive latency: not measured ({type(exc).__name__}: {exc})")
    if live_rows:
        print_latency(live_rows)


if __name__ == "__main__":
    main()
