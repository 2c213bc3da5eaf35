"""Armature-link benchmark: host decode throughput and sample-to-host latency.

    python bench/bench_link.py [--frames N] [--seconds S] [--no-latency]
                               [--reader-seconds S] [--no-readers]

1. Decode throughput for 48-channel SAMPLE frames (framing + message decode + counts ->
   radians), on one core: a naive per-byte reference decoder (the peer), the driver's
   per-frame path, and the batched path (FrameDecoder.feed_batch + decode_sample_batch).
2. Sample-to-host latency over a pseudo-terminal at 1 kHz: the simulated armature (the real
   firmware under MicroPython, device.sim). Latency = host receipt time - the sample's device
   timestamp mapped to the host clock through the minimum-RTT PING offset
   (`Driver.clock_offset_ns`). The peer is a naive pyserial reader (read(1) per byte,
   per-byte COBS) on the same port and clock sync.

The naive peers parse the bytes themselves on purpose: they are the baseline the host's codec
(device.framing, device.messages) is measured against, not a second codec to use.

3. The reader in a thread vs in its own process (`Driver(reader=...)`), interleaved: the
   simulated humanoid (31 channels) at 1 kHz in a process of its own, without and with a
   20 ms GIL hog on the main thread every 50 ms, and the process reader with a 2 ms pause
   after each read (`read_interval_s`: fewer wake-ups, stamps up to 2 ms late). Latency
   from the device time to the host stamp and to the listener call, the reader's CPU (the
   reader thread; or the reader process, and the parent's consumer thread apart),
   throughput.

Timings on a shared machine are noisy; the best of several repetitions is printed (1), and
the load average at the start and end.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import time
import zlib

import numpy as np

from device.framing import FrameDecoder, encode_frame
from device.messages import (
    ModuleKind,
    SampleMessage,
    decode_sample_batch,
    decode_sample_fields,
    encode_message,
)
from device.records import Sample
from device.topology import Axis, Module, Port, Topology

CHANNELS = 48


def topology_48() -> Topology:
    """hub -> 12 twist-universal-twist modules in a chain: 48 channels of 14 bits."""
    port = (Port(rotation=(0.0, 0.0, 0.0, 1.0), offset=(0.0, 0.06, 0.0)),)
    modules = [Module(0, 0x100, ModuleKind.HUB, 0, 0xFF, (), port, 0)]
    for k in range(12):
        axes = tuple(Axis(a, 14, 1000 * k + a, 1 if a % 2 else -1) for a in (1, 0, 2, 1))
        modules.append(Module(k + 1, 0x200 + k, ModuleKind.TWIST_UNIVERSAL_TWIST,
                              modules[-1].module_id, 0, axes, port, 4 * k))  # fmt: skip
    return Topology.from_modules(1, modules, CHANNELS)


def make_stream(n: int, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 16384, size=(n, CHANNELS))
    faults = rng.random((n, CHANNELS)) < 0.01
    frames = [
        encode_frame(
            encode_message(
                SampleMessage(
                    sequence=i,
                    device_time_us=1_000 * i + 123,
                    topology_generation=1,
                    flags=0,
                    counts=tuple(counts[i].tolist()),
                    faults=tuple(faults[i].tolist()),
                )
            )
        )
        for i in range(n)
    ]
    return b"".join(frames)


# --- the peer: a straightforward per-byte decoder -----------------------------------------


def naive_decode(stream: bytes, topology: Topology) -> list[list[float]]:
    """Per-byte COBS state machine, CRC, struct unpack, per-channel conversion in Python."""
    zero = topology.zero_counts.tolist()
    bits = [int(b) for b in np.log2(topology.count_mask + 1)]
    pol = np.sign(topology.radians_per_count).astype(int).tolist()
    out = []
    frame = bytearray()
    for byte in stream:
        if byte != 0:
            frame.append(byte)
            continue
        # COBS decode, byte by byte.
        decoded = bytearray()
        i = 0
        ok = True
        while i < len(frame):
            code = frame[i]
            i += 1
            for _ in range(code - 1):
                if i >= len(frame):
                    ok = False
                    break
                decoded.append(frame[i])
                i += 1
            if code != 0xFF and i < len(frame):
                decoded.append(0)
        frame = bytearray()
        if not ok or len(decoded) < 5:
            continue
        payload, crc = bytes(decoded[:-4]), struct.unpack("<I", decoded[-4:])[0]
        if zlib.crc32(payload) != crc or payload[0] != 0x10:
            continue
        seq, t_us, gen, c, flags = struct.unpack_from("<IQHBB", payload, 1)
        counts = struct.unpack_from(f"<{c}H", payload, 17)
        angles = []
        for ch in range(c):
            full = 1 << bits[ch]
            d = ((counts[ch] - zero[ch] + full // 2) % full) - full // 2
            angles.append(pol[ch] * d * 2 * math.pi / full)
        out.append(angles)
    return out


def per_frame_decode(stream: bytes, topology: Topology) -> int:
    """What the driver's reader does: 4 KiB reads, one message and one Sample per frame."""
    decoder = FrameDecoder()
    n = 0
    for i in range(0, len(stream), 4096):
        for payload in decoder.feed(stream[i : i + 4096]):
            seq, t_us, gen, flags, counts, faults = decode_sample_fields(payload)
            topology.counts_to_radians(counts)
            n += 1
    return n


def batched_decode(stream: bytes, topology: Topology, chunk: int = 1 << 16) -> int:
    """FrameDecoder.feed_batch + decode_sample_batch + counts_to_radians over (N, C)."""
    decoder = FrameDecoder()
    n = 0
    for i in range(0, len(stream), chunk):
        batch = decoder.feed_batch(stream[i : i + chunk])
        arrays = decode_sample_batch(batch, CHANNELS)
        topology.counts_to_radians(arrays.counts)
        n += len(arrays)
    return n


def best_rate(fn, stream: bytes, topology: Topology, repeats: int) -> tuple[float, int]:
    best = math.inf
    n = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn(stream, topology)
        dt = time.perf_counter() - t0
        n = result if isinstance(result, int) else len(result)
        best = min(best, dt)
    return n / best, n


def bench_throughput(frames: int) -> list[tuple[str, str, str]]:
    topology = topology_48()
    stream = make_stream(frames)
    # The three paths agree on the angles.
    ref = np.array(naive_decode(stream[: 200 * 125], topology))
    arrays = decode_sample_batch(FrameDecoder().feed_batch(stream[: 200 * 125]), CHANNELS)
    assert np.allclose(ref, topology.counts_to_radians(arrays.counts))
    rows = []
    naive_frames = max(2000, frames // 10)
    naive_stream = stream[: naive_frames * (len(stream) // frames)]
    for name, fn, data, reps in [
        ("naive per-byte decoder (peer)", naive_decode, naive_stream, 2),
        ("host, per frame (driver path)", per_frame_decode, stream, 3),
        ("host, batched (feed_batch)", batched_decode, stream, 5),
    ]:
        rate, n = best_rate(fn, data, topology, reps)
        rows.append((name, f"{n}", f"{rate:,.0f}"))
    return rows


# --- latency ---------------------------------------------------------------------------


class SimProcess:
    """The simulated humanoid (31 channels, firmware under MicroPython) with its pty relay in
    a process of its own: a GIL held by this process then holds up neither the firmware nor
    the relay, as with a real USB device. `.port` is its pty."""

    CODE = (
        "import sys\n"
        "from device.sim import SimulatedArmature\n"
        "sim = SimulatedArmature(motion='wave', register=False).start()\n"
        "print(sim.port, flush=True)\n"
        "sys.stdin.read()\n"
        "sim.stop()\n"
    )

    def __enter__(self) -> SimProcess:
        import os
        import subprocess

        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen([sys.executable, "-c", self.CODE], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
        assert self.proc.stdout is not None
        self.port = self.proc.stdout.readline().strip()
        return self

    def __exit__(self, *exc: object) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(10)


def _cpu_s(pid: int, tid: int | None = None) -> float:
    """CPU time (user + system, s) of a process, or of one of its threads."""
    import os

    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_id(name: str) -> int | None:
    import threading

    for t in threading.enumerate():
        if t.name == name:
            return t.native_id
    return None


def _hold_gil(seconds: float) -> None:
    """Hold the GIL ~`seconds`: sum over a range is one C call that never releases it."""
    n = 200_000
    t0 = time.perf_counter()
    sum(range(n))
    sum(range(int(seconds / max((time.perf_counter() - t0) / n, 1e-9))))


def measure_reader(
    port: str, reader: str, seconds: float, hog_ms: float, interval_ms: float = 0.0
) -> dict[str, float]:
    """Stream 1 kHz from `port` through a Driver with its reader in a thread or a process;
    with `hog_ms` > 0 this thread holds the GIL that long every 50 ms (a draw call's
    submit). Latency from each sample's device time (mapped to the host clock through the
    driver's clock offset) to its `host_time_ns` (when its bytes were read) and to the
    listener call (when this process got it); the reader's CPU time."""
    import os

    from device.driver import Driver
    from device.transport import SerialTransport

    source = SerialTransport(port) if reader == "thread" else port
    stamped: list[float] = []
    delivered: list[float] = []
    placement = "thread" if reader == "thread" else "process"
    interval_s = interval_ms / 1e3
    with Driver(source, rate_hz=1000, reader=placement, read_interval_s=interval_s) as driver:
        time.sleep(1.5)  # the clock sync settles

        def on_sample(sample: Sample, _driver: Driver = driver) -> None:
            offset = _driver.clock_offset_ns
            if offset is not None:
                made = sample.device_time_us * 1000 - offset
                stamped.append((sample.host_time_ns - made) / 1e6)
                delivered.append((time.monotonic_ns() - made) / 1e6)

        pid = driver.reader_pid
        tid = _thread_id("armature-reader" if reader == "thread" else "armature-consumer")
        assert tid is not None
        child0 = _cpu_s(pid) if pid is not None else 0.0
        thread0 = _cpu_s(os.getpid(), tid)
        first = driver.stats().samples
        driver.add_sample_listener(on_sample)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            if hog_ms > 0:
                _hold_gil(hog_ms / 1000.0)
                time.sleep(max(0.0, 0.05 - hog_ms / 1000.0))
            else:
                time.sleep(0.05)
        elapsed = time.monotonic() - t0
        driver.remove_sample_listener(on_sample)
        child_cpu = (_cpu_s(pid) - child0) if pid is not None else 0.0
        thread_cpu = _cpu_s(os.getpid(), tid) - thread0
        stats = driver.stats()
    n = stats.samples - first
    st, dl = np.array(stamped), np.array(delivered)
    return {
        "samples": float(n),
        "rate": n / elapsed,
        "stamp_p50": float(np.percentile(st, 50)),
        "stamp_p99": float(np.percentile(st, 99)),
        "deliver_p50": float(np.percentile(dl, 50)),
        "deliver_p99": float(np.percentile(dl, 99)),
        "reader_cpu": 100.0 * (thread_cpu if reader == "thread" else child_cpu) / elapsed,
        "consumer_cpu": 100.0 * thread_cpu / elapsed if reader == "process" else float("nan"),
        "us_per_sample": 1e6 * (thread_cpu + child_cpu) / max(n, 1),
        "dropped": float(stats.dropped),
    }


def bench_readers(seconds: float) -> list[tuple[str, dict[str, float]]]:
    """The reader in a thread and in a process, interleaved, without and with a 20 ms GIL
    hog on this thread, on the simulated humanoid in its own process (31 channels, 1 kHz)."""
    rows = []
    with SimProcess() as sim:
        for hog in (0.0, 20.0):
            for reader, interval in (
                ("thread", 0.0),
                ("process", 0.0),
                ("process", 2.0),
                ("process", 5.0),
            ):
                label = f"{reader}{f' +{interval:g} ms reads' if interval else ''}, "
                label += "20 ms GIL hog/50 ms" if hog else "no hog"
                rows.append((label, measure_reader(sim.port, reader, seconds, hog, interval)))
    return rows


def bench_latency(seconds: float) -> tuple[str, list[tuple[str, str, str]]]:
    from device.driver import Driver
    from device.sim import SimulatedArmature

    label = "simulated armature (firmware under MicroPython) over a pty"
    latencies: list[float] = []
    with SimulatedArmature(register=False) as sim:
        port = sim.port
        assert port is not None
        with Driver(port, rate_hz=1000) as driver:
            time.sleep(1.0)  # let the clock sync settle

            def on_sample(sample: Sample, _driver: Driver = driver) -> None:
                offset = _driver.clock_offset_ns
                if offset is not None:
                    latencies.append(
                        (sample.host_time_ns - (sample.device_time_us * 1000 - offset)) / 1e6
                    )

            driver.add_sample_listener(on_sample)
            time.sleep(seconds)
            stats = driver.stats()
        time.sleep(0.2)
        peer = np.array(naive_latency(port, seconds))
    lat = np.array(latencies)

    def pct(a: np.ndarray, q: float) -> str:
        return f"{np.percentile(a, q):.3f}" if a.size else "-"

    rows = [
        ("samples measured", f"{lat.shape[0]}", f"{peer.shape[0]}"),
        ("latency median (ms)", pct(lat, 50), pct(peer, 50)),
        ("latency p99 (ms)", pct(lat, 99), pct(peer, 99)),
        ("sample rate (Hz)", f"{stats.rate_hz:.0f}", f"{peer.shape[0] / seconds:.0f}"),
        ("PING RTT min (ms)", f"{stats.rtt_ms}", ""),
        ("dropped / crc errors", f"{stats.dropped} / {stats.crc_errors}", ""),
    ]
    return label, rows


def naive_latency(port: str, seconds: float) -> list[float]:
    """The peer: pyserial read(1) per byte, per-byte COBS, the same PING clock offset."""
    import serial

    from device.messages import HelloRequest, Ping, RequestTopology, StartStream, StopStream

    ser = serial.Serial(port, timeout=0.05)
    ser.reset_input_buffer()

    def send(msg) -> None:
        ser.write(encode_frame(encode_message(msg)))

    send(HelloRequest(token=1))
    send(RequestTopology(token=2))
    time.sleep(0.3)
    send(StartStream(token=3, rate_hz=1000))
    pings: dict[int, int] = {}
    best: tuple[int, int] | None = None  # (rtt, offset)
    latencies: list[float] = []
    frame = bytearray()
    end = time.monotonic() + seconds
    next_ping = 0.0
    token = 10
    while time.monotonic() < end:
        if time.monotonic() >= next_ping:
            token += 1
            pings[token] = time.monotonic_ns()
            send(Ping(token=token & 0xFFFF, ping_token=token))
            next_ping = time.monotonic() + 0.2
        byte = ser.read(1)
        if not byte:
            continue
        if byte != b"\x00":
            frame += byte
            continue
        now = time.monotonic_ns()
        decoded = bytearray()
        i = 0
        while i < len(frame):
            code = frame[i]
            decoded += frame[i + 1 : i + code]
            i += code
            if code != 0xFF and i < len(frame):
                decoded.append(0)
        frame = bytearray()
        if len(decoded) < 5 or zlib.crc32(decoded[:-4]) != struct.unpack("<I", decoded[-4:])[0]:
            continue
        kind = decoded[0]
        if kind == 0x20:  # PONG
            ping_token, device_us = struct.unpack_from("<IQ", decoded, 1)
            sent = pings.pop(ping_token, None)
            if sent is not None:
                rtt = now - sent
                candidate = (rtt, device_us * 1000 - (sent + rtt // 2))
                best = candidate if best is None or candidate < best else best
        elif kind == 0x10 and best is not None:
            device_us = struct.unpack_from("<Q", decoded, 5)[0]
            latencies.append((now - (device_us * 1000 - best[1])) / 1e6)
    send(StopStream(token=4))
    ser.close()
    return latencies


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50_000)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--no-latency", action="store_true")
    parser.add_argument("--reader-seconds", type=float, default=10.0)
    parser.add_argument("--no-readers", action="store_true")
    args = parser.parse_args()
    import os

    print(f"load average at start: {os.getloadavg()}")

    print(f"Decode throughput, {CHANNELS}-channel SAMPLE frames (125 bytes on the wire), one core")
    print(f"{'decoder':34} {'frames':>8} {'frames/s':>12}")
    for name, n, rate in bench_throughput(args.frames):
        print(f"{name:34} {n:>8} {rate:>12}")
    if not args.no_latency:
        label, rows = bench_latency(args.seconds)
        print()
        print(f"Sample-to-host latency at 1 kHz, {label}, {args.seconds:g} s each")
        print(f"{'':34} {'Driver':>12} {'naive read(1)':>14}")
        for name, value, peer_value in rows:
            print(f"{name:34} {value:>12} {peer_value:>14}")
    if not args.no_readers:
        rows = bench_readers(args.reader_seconds)
        print()
        print(f"Reader in a thread vs in its own process: humanoid (31 channels) at 1 kHz, sim in"
              f" another process, {args.reader_seconds:g} s each. Latency (ms) from the sample's"
              " device time (mapped through the clock offset) to its host stamp and to the"
              " listener call; CPU in % of one core")  # fmt: skip
        head = ("reader", "Hz", "stamp p50", "p99", "deliver p50", "p99", "reader CPU",
                "consumer CPU", "us/sample", "dropped")  # fmt: skip
        print(f"{head[0]:34} " + " ".join(f"{h:>12}" for h in head[1:]))
        for label, r in rows:
            values = (f"{r['rate']:.0f}", f"{r['stamp_p50']:.3f}", f"{r['stamp_p99']:.3f}",
                      f"{r['deliver_p50']:.3f}", f"{r['deliver_p99']:.3f}",
                      f"{r['reader_cpu']:.2f}", "-" if r["consumer_cpu"] != r["consumer_cpu"]
                      else f"{r['consumer_cpu']:.2f}", f"{r['us_per_sample']:.1f}",
                      f"{r['dropped']:.0f}")  # fmt: skip
            print(f"{label:34} " + " ".join(f"{v:>12}" for v in values))
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
