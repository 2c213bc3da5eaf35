"""Session benchmarks: recording overhead at 1 kHz, bytes per minute, export speed, seek time,
export peak memory by take length.

    python bench/bench_session.py [--seconds 10] [--hour-minutes 60]
        [--export-minutes 1,10,60] [--source LABEL=SRC ...] [--only export-memory|take-size]
        [--size-minutes 1]

Export memory: one take per length in --export-minutes (the humanoid at 1 kHz, 31 channels),
each exported in a subprocess of its own (BVH, glTF, CSV at the default 30 fps) whose peak RSS
(`resource.getrusage`, with the interpreter and imports) and frames/s are printed. Each
--source LABEL=SRC also runs every export with the code of the source tree SRC first on
sys.path (e.g. `git archive HEAD | tar -x -C /tmp/before`: --source before=/tmp/before),
interleaved with the checkout's, so the rows of one take share the machine's load.

Take size: MB per minute of the humanoid at 1 kHz (31 channels), written frame by frame
(`SessionWriter.add_frame`, the recorder's path) with and without the channels other MCAP
tools show: the frames only (format 1, as `SessionWriter` writes by default, now with message
indexes), + the joints and topology JSON channels (100 Hz), + the skeleton as
foxglove.FrameTransforms (30 Hz, the default character's 21 joints in a smooth synthetic
pose), which together are a format 2 take as `rig record` writes it. Each --source tree writes
the frames-only take with its own code (e.g. the tree before the new channels), interleaved.

Recording: a feeder thread plays the driver's reader thread, calling the recorder's frame
listener with 31-channel SAMPLE payloads (the humanoid) at 1 kHz; we measure the listener's
cost per frame on that thread, the writer thread's CPU time, and the whole process's CPU
against the same feeder without a recorder. Machine noise (other jobs on 2 cores) shows in
the numbers: run it twice.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from armature_data import (
    hello_payload,
    humanoid_topology_payloads,
    motion_rows,
    write_humanoid_take,
)

from device.recording import ReplayTransport, SessionRecorder, Take


def feed(seconds: float, on_frame) -> tuple[int, float]:
    """Call on_frame(payload, t) at 1 kHz for `seconds`; returns (frames, seconds of listener
    time on the feeding thread)."""
    block = motion_rows(0, int(seconds * 1000) + 10)
    payloads = [row.tobytes() for row in block]
    spent = 0
    period = 1_000_000
    start = time.monotonic_ns()
    next_ns = start
    i = 0
    end = start + int(seconds * 1e9)
    while True:
        now = time.monotonic_ns()
        if now >= end:
            break
        if now < next_ns:
            time.sleep((next_ns - now) / 1e9)
            continue
        a = time.perf_counter_ns()
        on_frame(payloads[i], now)
        spent += time.perf_counter_ns() - a
        i += 1
        next_ns += period
    return i, spent / 1e9


def cpu_of(fn) -> tuple[float, float, object]:
    t0, c0 = time.monotonic(), time.process_time()
    result = fn()
    return time.monotonic() - t0, time.process_time() - c0, result


def bench_recording(seconds: float, folder: Path) -> list[tuple[str, str]]:
    wall0, cpu0, _ = cpu_of(lambda: feed(seconds, lambda p, t: None))
    path = folder / "rec.mcap"
    recorder = SessionRecorder(path)

    def run():
        recorder.start()
        recorder.on_frame(hello_payload(), time.monotonic_ns())
        for p in humanoid_topology_payloads():
            recorder.on_frame(p, time.monotonic_ns())
        result = feed(seconds, recorder.on_frame)
        recorder.stop()
        return result

    wall1, cpu1, (frames, listener_s) = cpu_of(run)
    stats = recorder.stats
    size = path.stat().st_size
    with Take.open(path) as take:
        duration = take.duration_s
    return [
        (
            "frames recorded (1 kHz, 31 channels)",
            f"{stats.frames_written} ({stats.frames_dropped} dropped)",
        ),
        ("listener cost on the reader thread", f"{listener_s / frames * 1e6:.1f} us/frame"),
        ("writer thread CPU", f"{stats.writer_cpu_s / wall1 * 100:.1f} % of one core"),
        ("process CPU, feeder only", f"{cpu0 / wall0 * 100:.1f} %"),
        ("process CPU, feeder + recorder", f"{cpu1 / wall1 * 100:.1f} %"),
        (
            "recording overhead (difference)",
            f"{(cpu1 / wall1 - cpu0 / wall0) * 100:.1f} % of one core",
        ),
        ("chunks closed", f"{stats.chunks} ({stats.chunks / wall1:.1f} per s)"),
        ("bytes per minute", f"{size / duration * 60 / 1e6:.2f} MB"),
    ]


def bench_export(folder: Path, seconds: float = 60.0) -> list[tuple[str, str]]:
    from rig.session import export_take

    path = folder / "export.mcap"
    write_humanoid_take(path, seconds)
    rows = []
    for suffix in (".glb", ".bvh", ".csv"):
        for fps in (30.0, 120.0):
            out = folder / f"out{suffix}"
            t = time.perf_counter()
            result = export_take(path, out, fps=fps, progress=False)
            dt = time.perf_counter() - t
            rows.append(
                (f"export {suffix[1:]} at {fps:g} fps ({seconds:g} s take)",
                 f"{result.frames / dt:,.0f} frames/s ({dt:.2f} s)")
            )  # fmt: skip
    # The live pipeline's pins and grounding cost, and the filter at the device's rate.
    for label, options in (("--no-pins", {"pins": False}), ("--filter", {"use_filter": True})):
        t = time.perf_counter()
        result = export_take(path, folder / "out.bvh", fps=30.0, progress=False, **options)
        dt = time.perf_counter() - t
        rows.append(
            (f"export bvh at 30 fps {label} ({seconds:g} s take)",
             f"{result.frames / dt:,.0f} frames/s ({dt:.2f} s)")
        )  # fmt: skip
    return rows


# One export in a fresh interpreter: its peak RSS is the export's (plus the imports'). The
# peak is the kernel's VmHWM of this process (ru_maxrss of a child starts at the forking
# parent's, so a big parent would hide a small child's); ru_maxrss where there is no /proc.
_EXPORT_CHILD = """
import json, resource, sys, time
def peak_kib():
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if sys.argv[1]:
    sys.path.insert(0, sys.argv[1])
from rig.session import export_take
rss0 = peak_kib()
t = time.perf_counter()
result = export_take(sys.argv[2], sys.argv[3], fps=float(sys.argv[4]), progress=False)
seconds = time.perf_counter() - t
print(json.dumps({"frames": result.frames, "seconds": seconds, "rss_kib": peak_kib(),
                  "import_rss_kib": rss0}))
"""


def export_in_subprocess(src: str, take: Path, out: Path, fps: float) -> dict[str, float]:
    """Export `take` to `out` in a new interpreter (`src`: a source tree first on sys.path,
    "" for the checkout); returns frames, seconds, rss_kib (peak) and import_rss_kib."""
    done = subprocess.run(
        [sys.executable, "-c", _EXPORT_CHILD, src, str(take), str(out), str(fps)],
        capture_output=True, text=True, check=False,
        env={**os.environ, "RIG_NO_PROGRESS": "1"},
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"export of {take} to {out.name} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench_export_memory(
    folder: Path, minutes: list[float], sources: list[tuple[str, str]], fps: float = 30.0
) -> list[tuple[str, str]]:
    """Peak RSS and frames/s of exporting takes of each length in `minutes` (BVH, glTF, CSV),
    with the code of each (label, source tree) of `sources` interleaved with the checkout's."""
    rows = []
    sources = [*sources, ("checkout", "")]
    for length in minutes:
        take = folder / f"take-{length:g}min.mcap"
        t = time.perf_counter()
        write_humanoid_take(take, length * 60.0)
        rows.append(
            (f"{length:g}-minute take (1 kHz, 31 channels)",
             f"{take.stat().st_size / 2**20:.0f} MiB, written in {time.perf_counter() - t:.0f} s")
        )  # fmt: skip
        for suffix in (".bvh", ".glb", ".csv"):
            for label, src in sources:
                out = folder / f"out{suffix}"
                run = export_in_subprocess(src, take, out, fps)
                rows.append(
                    (f"  export {suffix[1:]} {fps:g} fps, {label}",
                     f"peak RSS {run['rss_kib'] / 1024:7.0f} MiB (imports "
                     f"{run['import_rss_kib'] / 1024:.0f}), {run['frames'] / run['seconds']:7,.0f} "
                     f"frames/s ({run['seconds']:.1f} s), load {os.getloadavg()[0]:.2f}")
                )  # fmt: skip
                out.unlink()
        take.unlink()
    return rows


def bench_seek(folder: Path, minutes: float) -> list[tuple[str, str]]:
    path = folder / "hour.mcap"
    t = time.perf_counter()
    write_humanoid_take(path, minutes * 60.0)
    write_s = time.perf_counter() - t
    t = time.perf_counter()
    take = Take.open(path)
    open_s = time.perf_counter() - t
    rng = random.Random(1)
    times = []
    chunks = []
    for _ in range(200):
        target = take.start_ns + int(rng.uniform(0, take.duration_s) * 1e9)
        take.chunks_read = 0
        a = time.perf_counter()
        next(take.iter_frames(target))
        times.append(time.perf_counter() - a)
        chunks.append(take.chunks_read)
    take.close()
    replay = ReplayTransport(path)
    replay_times = []
    for _ in range(100):
        a = time.perf_counter()
        replay.seek(rng.uniform(0, replay.duration_s))
        replay_times.append(time.perf_counter() - a)
    replay.take.close()
    size = path.stat().st_size
    ms = lambda v: f"{v * 1e3:.2f} ms"  # noqa: E731
    return [
        (
            f"{minutes:g}-minute take at 1 kHz, 31 channels",
            f"{size / 1e6:.0f} MB, written in {write_s:.1f} s",
        ),
        ("open (summary + chunk index)", ms(open_s)),
        ("seek + first frame, median / max", f"{ms(statistics.median(times))} / {ms(max(times))}"),
        ("chunks read per seek, max", str(max(chunks))),
        (
            "ReplayTransport.seek, median / max",
            f"{ms(statistics.median(replay_times))} / {ms(max(replay_times))}",
        ),
    ]


_SIZE_SCRIPT = """
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1]); sys.path.insert(1, sys.argv[2])
from armature_data import hello_payload, humanoid_topology_payloads, motion_rows
from device.recording import SessionWriter
path, seconds = Path(sys.argv[3]), float(sys.argv[4])
writer = SessionWriter(path)
t0 = 10_000_000_000
writer.add_frame(hello_payload(), t0 - 2)
for p in humanoid_topology_payloads():
    writer.add_frame(p, t0 - 1)
for i, row in enumerate(motion_rows(0, int(seconds * 1000))):
    writer.add_frame(row.tobytes(), t0 + i * 1_000_000)
writer.close()
"""


def write_size_take(
    path: Path, seconds: float, *, joints_rate_hz: float, skeleton_rate_hz: float
) -> None:
    """The humanoid at 1 kHz for `seconds`, frame by frame, with the joints channel at
    `joints_rate_hz` (0: none, format 1 clock) and the skeleton at `skeleton_rate_hz`."""
    from device.recording import SessionWriter
    from rig.formats import default_character
    from rig.session.foxglove import SkeletonTransforms, skeleton_channel
    from rig.skeleton import forward_kinematics
    from rig.transforms import quat_from_axis_angle

    wall = joints_rate_hz > 0 or skeleton_rate_hz > 0
    writer = SessionWriter(path, wall_clock=wall, joints_rate_hz=joints_rate_hz)
    skeleton = default_character().skeleton
    transforms = SkeletonTransforms(skeleton)
    channel = writer.add_channel(skeleton_channel()) if skeleton_rate_hz else -1
    axes = np.random.default_rng(1).normal(size=(skeleton.num_joints, 3))
    t0 = time.monotonic_ns()
    writer.add_frame(hello_payload(), t0 - 2)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, t0 - 1)
    pose_every = int(1000 / skeleton_rate_hz) if skeleton_rate_hz else 0
    for i, row in enumerate(motion_rows(0, int(seconds * 1000))):
        t = t0 + i * 1_000_000
        writer.add_frame(row.tobytes(), t)
        if pose_every and i % pose_every == 0:
            angle = 0.5 * np.sin(2 * np.pi * 0.3 * i / 1000 + np.arange(skeleton.num_joints))
            world = forward_kinematics(skeleton, quat_from_axis_angle(axes, angle))
            writer.write(channel, t, transforms.encode(world, t + writer.log_time_offset_ns))
    writer.close()


def bench_take_size(
    folder: Path, minutes: float, sources: list[tuple[str, str]], rounds: int = 2
) -> list[tuple[str, str]]:
    """MB per minute of each kind of take; `rounds` interleaved rounds (sizes do not depend
    on the load; the write time, printed beside, does)."""
    seconds = minutes * 60
    kinds = [
        ("frames only (format 1 layout, message indexes)", 0.0, 0.0),
        ("+ joints and topology (JSON, 100 Hz)", 100.0, 0.0),
        ("+ skeleton FrameTransforms (30 Hz): rig record's take", 100.0, 30.0),
    ]
    here = str(Path(__file__).resolve().parent)
    rows: list[tuple[str, str]] = []
    results: dict[str, list[tuple[float, float]]] = {}
    for _ in range(rounds):
        for label, src in sources:
            path = folder / f"size-{label}.mcap"
            path.unlink(missing_ok=True)
            start = time.monotonic()
            subprocess.run(
                [sys.executable, "-c", _SIZE_SCRIPT, here, src, str(path), str(seconds)],
                check=True,
            )
            spent = time.monotonic() - start
            results.setdefault(f"{label}: frames only ({src})", []).append(
                (path.stat().st_size, spent)
            )
        for label, joints, skeleton in kinds:
            path = folder / "size.mcap"
            path.unlink(missing_ok=True)
            start = time.monotonic()
            write_size_take(path, seconds, joints_rate_hz=joints, skeleton_rate_hz=skeleton)
            results.setdefault(label, []).append((path.stat().st_size, time.monotonic() - start))
    for label, runs in results.items():
        size = statistics.median(r[0] for r in runs)
        spent = statistics.median(r[1] for r in runs)
        rows.append((label, f"{size / minutes / 1e6:.2f} MB per minute (written in {spent:.1f} s)"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="recording run length")
    parser.add_argument("--hour-minutes", type=float, default=60.0, help="length of the seek take")
    parser.add_argument(
        "--export-minutes", default="1,10,60", help="take lengths of the export memory bench"
    )
    parser.add_argument(
        "--source", metavar="LABEL=SRC", action="append", default=[],
        help="a source tree to run the export memory bench with beside the checkout",
    )  # fmt: skip
    parser.add_argument("--only", choices=["export-memory", "take-size"], help="run this part only")
    parser.add_argument(
        "--size-minutes", type=float, default=1.0, help="take length of the take size bench"
    )
    args = parser.parse_args()
    os.environ.setdefault("RIG_NO_PROGRESS", "1")
    minutes = [float(m) for m in args.export_minutes.split(",") if m.strip()]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows = []
        sources = [tuple(item.split("=", 1)) for item in args.source]
        if any(len(source) != 2 for source in sources):
            parser.error("--source: give LABEL=SRC, e.g. before=/tmp/before")
        if args.only in (None, "take-size"):
            rows += [("== take size per minute (humanoid, 1 kHz)", "")]
            rows += bench_take_size(folder, args.size_minutes, sources)  # type: ignore[arg-type]
        if args.only is None:
            rows += [("== recording", "")]
            rows += bench_recording(args.seconds, folder)
            rows += [("== export", "")]
            rows += bench_export(folder)
        if args.only != "take-size":
            rows += [("== export memory (peak RSS of a process per export)", "")]
            rows += bench_export_memory(folder, minutes, sources)  # type: ignore[arg-type]
        if args.only is None:
            rows += [("== seek", "")]
            rows += bench_seek(folder, args.hour_minutes)
    width = max(len(r[0]) for r in rows)
    print(f"{'bench_session':<{width}}  value")
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    print(
        f"(cores: {os.cpu_count()}, numpy {np.__version__}, load average "
        f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}; shared machine: figures are noisy)"
    )


if __name__ == "__main__":
    main()
