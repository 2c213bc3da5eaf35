"""What the driver delivers: `Sample` (one SAMPLE, decoded), `SampleBatch` (the samples of
one read, for a reader that publishes them in bulk) and `LinkStats` (its counters).

All are frozen and keyword-only. A Sample's arrays are read-only, so one Sample object can be
handed from the reader thread to any number of threads without a copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True, kw_only=True, init=False)
class Sample:
    """One SAMPLE as delivered: counts (C,) uint16, angles (C,) float64 radians, faults (C,)
    bool, in the channel order of topology generation `topology_generation`."""

    sequence: int
    device_time_us: int
    host_time_ns: int  # time.monotonic_ns() when its bytes were read
    topology_generation: int
    counts: np.ndarray
    angles: np.ndarray
    faults: np.ndarray
    flags: int

    def __init__(
        self,
        *,
        sequence: int,
        device_time_us: int,
        host_time_ns: int,
        topology_generation: int,
        counts: np.ndarray,
        angles: np.ndarray,
        faults: np.ndarray,
        flags: int,
    ) -> None:
        # Through the slots directly: a frozen dataclass's generated __init__ calls
        # object.__setattr__ once per field, twice as slow, and the driver's reader builds
        # one Sample per sample.
        _set_sequence(self, sequence)
        _set_device_time_us(self, device_time_us)
        _set_host_time_ns(self, host_time_ns)
        _set_topology_generation(self, topology_generation)
        _set_counts(self, counts)
        _set_angles(self, angles)
        _set_faults(self, faults)
        _set_flags(self, flags)


_set_sequence = Sample.__dict__["sequence"].__set__
_set_device_time_us = Sample.__dict__["device_time_us"].__set__
_set_host_time_ns = Sample.__dict__["host_time_ns"].__set__
_set_topology_generation = Sample.__dict__["topology_generation"].__set__
_set_counts = Sample.__dict__["counts"].__set__
_set_angles = Sample.__dict__["angles"].__set__
_set_faults = Sample.__dict__["faults"].__set__
_set_flags = Sample.__dict__["flags"].__set__


@dataclass(frozen=True, kw_only=True)
class SampleBatch:
    """The samples of one read that fit the topology in force, in order, all received at
    `host_time_ns` (time.monotonic_ns()): sequence, device_time_us, flags (N,) Python ints;
    counts (N, C) uint16, angles (N, C) float64 radians, faults (N, C) bool."""

    host_time_ns: int
    topology_generation: int
    sequence: list[int]
    device_time_us: list[int]
    flags: list[int]
    counts: np.ndarray
    angles: np.ndarray
    faults: np.ndarray

    def tail(self, n: int) -> SampleBatch:
        """The last `n` samples."""
        return SampleBatch(
            host_time_ns=self.host_time_ns,
            topology_generation=self.topology_generation,
            sequence=self.sequence[-n:],
            device_time_us=self.device_time_us[-n:],
            flags=self.flags[-n:],
            counts=self.counts[-n:],
            angles=self.angles[-n:],
            faults=self.faults[-n:],
        )


@dataclass(frozen=True, kw_only=True)
class LinkStats:
    """Counters since the driver started; rate and latency over the recent window."""

    connected: bool
    frames: int
    samples: int
    dropped: int  # samples missing from sequence gaps (lost or dropped for corruption)
    crc_errors: int
    malformed: int  # bad COBS/length, or a body the message decoder rejected
    oversize: int
    stale: int  # samples for another topology generation or channel count
    bytes_discarded: int
    reconnects: int
    lost_in_reconnects: int
    rate_hz: float  # samples per second over the last second
    latency_p50_ms: float | None
    latency_p99_ms: float | None
    rtt_ms: float | None  # smallest PING round trip in the sync window
    topology_generation: int | None
    resyncs: int = 0  # sequence jumps no loss explains (backwards, or > 1 s of samples ahead)
    latency_rejected: int = 0  # impossible latencies left out of the percentiles
    log_suppressed: int = 0  # device LOG lines over LOG_LINES_PER_S, not logged nor queued
    events_dropped: int = 0  # oldest events dropped from a full `Driver.events`
    # the header of the last sample counted in `stale` (what did not fit the topology)
    stale_generation: int | None = None
    stale_channels: int | None = None
    listener_errors: int = 0  # exceptions raised by sample or frame listeners (each counted)
    # a reader in its own process: samples and frames overwritten in its shared-memory rings
    # before this process read them (it fell more than the ring behind), and how many times
    # the reader process died and was replaced
    ring_overflow: int = 0
    reader_restarts: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "connected": self.connected,
            "frames": self.frames,
            "samples": self.samples,
            "dropped": self.dropped,
            "crc_errors": self.crc_errors,
            "malformed": self.malformed,
            "oversize": self.oversize,
            "stale": self.stale,
            "bytes_discarded": self.bytes_discarded,
            "reconnects": self.reconnects,
            "lost_in_reconnects": self.lost_in_reconnects,
            "rate_hz": round(self.rate_hz, 2),
            "latency_ms": {"p50": self.latency_p50_ms, "p99": self.latency_p99_ms},
            "rtt_ms": self.rtt_ms,
            "topology_generation": self.topology_generation,
            "resyncs": self.resyncs,
            "latency_rejected": self.latency_rejected,
            "log_suppressed": self.log_suppressed,
            "events_dropped": self.events_dropped,
            "stale_generation": self.stale_generation,
            "stale_channels": self.stale_channels,
            "listener_errors": self.listener_errors,
            "ring_overflow": self.ring_overflow,
            "reader_restarts": self.reader_restarts,
        }
