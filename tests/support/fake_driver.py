"""A scripted driver for pipeline tests: the whole `rig.live.contracts.LiveDriver` surface,
sample listeners included, so that a test drives `LivePipeline` through the path production
takes (every sample handed to the listeners as the real driver's reader thread does).
Used by the live, session and view tests.
"""

from __future__ import annotations

import queue
from collections.abc import Callable

import numpy as np

from device.events import DeviceEvent
from device.records import LinkStats, Sample
from device.topology import Topology


class StrictQueue(queue.SimpleQueue):
    """An events queue that fails the test if anyone waits on it."""

    def get(self, block=True, timeout=None):
        if block:
            raise AssertionError("update() must not block on driver.events")
        return super().get(block=False)


class ScriptedDriver:
    """The driver surface the pipeline uses; samples are pushed by the test.

    `push(angles, t_us)` makes a `Sample` of the current topology and hands it to every
    listener (on the calling thread: the test plays the reader thread), then makes it the
    `latest()`. `deliver(sample)` does the same for a sample built by the test. `stats()`
    returns fixed counters. `pauses` counts pause_decoding() calls (each must be resumed)."""

    def __init__(self, topology: Topology | None = None) -> None:
        self.topology = topology
        self.events: StrictQueue = StrictQueue()
        self.connected = topology is not None
        self.error: BaseException | None = None
        # device clock minus host clock (ns), as the real driver's PING sync estimates it;
        # None: no PING answered yet (a test sets it to a known offset)
        self.clock_offset_ns: int | None = None
        self.listeners: list[Callable[[Sample], None]] = []
        self.pauses = 0
        self.paused = False
        self.seq = 0
        self._latest: Sample | None = None

    # -- the LiveDriver surface --------------------------------------------------------------

    def latest(self) -> Sample | None:
        return self._latest

    def add_sample_listener(self, fn: Callable[[Sample], None]) -> None:
        self.listeners = [*self.listeners, fn]

    def remove_sample_listener(self, fn: Callable[[Sample], None]) -> None:
        self.listeners = [f for f in self.listeners if f is not fn]

    def pause_decoding(self) -> None:
        assert not self.paused, "pause_decoding() twice without resume_decoding()"
        self.paused = True
        self.pauses += 1

    def resume_decoding(self) -> None:
        assert self.paused, "resume_decoding() without pause_decoding()"
        self.paused = False

    def stats(self) -> LinkStats:
        return LinkStats(
            connected=self.connected, frames=self.seq, samples=self.seq, dropped=3,
            crc_errors=1, malformed=0, oversize=0, stale=0, bytes_discarded=0, reconnects=0,
            lost_in_reconnects=0, rate_hz=1000.0, latency_p50_ms=2.0, latency_p99_ms=5.0,
            rtt_ms=0.3,
            topology_generation=None if self.topology is None else self.topology.generation,
        )  # fmt: skip

    # -- what the test does ------------------------------------------------------------------

    def samples(self, timeout=None):
        raise AssertionError("update() must not iterate samples()")

    def make_sample(
        self,
        angles,
        t_us: int | None = None,
        generation: int | None = None,
        host_ns: int | None = None,
    ):
        """A Sample of the current topology (or `generation`) with `angles` (C,) radians, taken
        at device time `t_us` (default: the sequence at 60 Hz) and received at host time
        `host_ns` (monotonic ns; default: the sequence number)."""
        self.seq += 1
        angles = np.asarray(angles, dtype=np.float64)
        c = angles.shape[0]
        assert self.topology is not None or generation is not None
        return Sample(
            sequence=self.seq,
            device_time_us=t_us if t_us is not None else self.seq * 16_667,
            host_time_ns=self.seq if host_ns is None else host_ns,
            topology_generation=self.topology.generation if generation is None else generation,
            counts=np.zeros(c, np.uint16),
            angles=angles,
            faults=np.zeros(c, bool),
            flags=0,
        )

    def push(self, angles, t_us: int | None = None, host_ns: int | None = None) -> Sample:
        """A new sample of `angles` (C,) radians, delivered as the reader thread does
        (`t_us`, `host_ns` as in `make_sample`)."""
        sample = self.make_sample(angles, t_us, host_ns=host_ns)
        self.deliver(sample)
        return sample

    def deliver(self, sample: Sample) -> None:
        self._latest = sample
        for fn in self.listeners:
            fn(sample)

    def put_event(self, event: DeviceEvent) -> None:
        self.events.put(event)
