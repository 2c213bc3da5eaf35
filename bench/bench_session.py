"""Session benchmarks: recording overhead at 1 kHz, bytes per minute, export speed, seek time.

    python bench/bench_session.py [--seconds 10] [--hour-minutes 60]

Recording: a feeder thread plays the driver's reader thread, calling the recorder's frame
listener with 31-channel SAMPLE payloads (the humanoid) at 1 kHz; we measure the listener's
cost per frame on that thread, the writer thread's CPU time, and the whole process's CPU
against the same feeder without a recorder. Machine noise (other jobs on 2 cores) shows in
the numbers: run it twice.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="recording run length")
    parser.add_argument("--hour-minutes", type=float, default=60.0, help="length of the seek take")
    args = parser.parse_args()
    os.environ.setdefault("RIG_NO_PROGRESS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows = [("== recording", "")]
        rows += bench_recording(args.seconds, folder)
        rows += [("== export", "")]
        rows += bench_export(folder)
        rows += [("== seek", "")]
        rows += bench_seek(folder, args.hour_minutes)
    width = max(len(r[0]) for r in rows)
    print(f"{'bench_session':<{width}}  value")
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    print(f"(cores: {os.cpu_count()}, numpy {np.__version__}; shared machine: figures are noisy)")


if __name__ == "__main__":
    main()
