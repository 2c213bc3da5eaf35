"""Helpers shared by the session tests: synthetic takes and a replay through the real Driver."""

from __future__ import annotations

import time
from pathlib import Path

from device.driver import Driver
from device.recording import ReplayTransport, SessionWriter
from tests.session.synth import hello_payload, sample_payload, topology_payloads

T0 = 5_000_000_000


def write_take(path: Path, samples: int = 3000, flush_every: int = 50) -> list[tuple[int, bytes]]:
    """A take of `samples` SAMPLEs at 1 kHz with a topology change half-way; returns the frames."""
    frames: list[tuple[int, bytes]] = [(T0, hello_payload())]
    frames += [(T0 + 1000, p) for p in topology_payloads(1, 3)]
    half = samples // 2
    for i in range(samples):
        t = T0 + 1_000_000 + i * 1_000_000
        if i == half:
            frames += [(t - 500, p) for p in topology_payloads(2, 4)]
        frames.append((t, sample_payload(i, 1 if i < half else 2, 3 if i < half else 4)))
    writer = SessionWriter(
        path, metadata={"character": {"path": "default"}, "filters": {"beta": 1}}
    )
    for k, (t, p) in enumerate(frames):
        writer.add_frame(p, t)
        if k % flush_every == 0:
            writer.flush()
    writer.add_marker("jump", T0 + 1_500_000_000)
    writer.close()
    return frames


def wait_for(condition, timeout_s: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def key(sample) -> tuple:
    return (
        sample.sequence,
        sample.device_time_us,
        sample.topology_generation,
        tuple(int(c) for c in sample.counts),
        tuple(bool(f) for f in sample.faults),
        sample.flags,
    )


class Replay:
    def __init__(self, path, **kwargs) -> None:
        self.transport = ReplayTransport(path, **kwargs)
        self.samples: list = []
        self.driver = Driver(
            lambda: self.transport, rate_hz=1000, silence_timeout_s=0.6, ping_interval_s=0.1
        )
        self.driver.add_sample_listener(lambda s: self.samples.append(s))

    def __enter__(self) -> Replay:
        self.driver.start()
        return self

    def __exit__(self, *exc) -> None:
        self.driver.stop()
        self.transport.take.close()
