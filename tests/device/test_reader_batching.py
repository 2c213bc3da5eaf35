"""The reader process works per read, not per sample: the SAMPLEs of one read are decoded
into the ring's slots in one call (device.reader.slots, compiled and numpy alike), published
at once, and wake the consumer once; each keeps the read's arrival time."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from device.driver import Driver
from device.framing import encode_frame
from device.messages import SampleMessage, decode_sample_fields, encode_message
from device.reader.slots import write_sample_rows_numpy
from device.reader.slots_compiled import write_sample_rows
from device.records import Sample, SampleBatch
from device.topology import Topology
from tests.support.fake_armature import FakeArmature, PtyBridge, known_counts
from tests.support.humanoid import topology_from_assembly
from tests.support.waiting import wait_for

SLOTS = 8
WIDTH = 128


def _payloads(
    topology: Topology, n: int, seed: int = 3, generation: int | None = None
) -> list[bytes]:
    rng = np.random.default_rng(seed)
    c = topology.channel_count
    out = []
    for k in range(n):
        out.append(
            encode_message(
                SampleMessage(
                    sequence=(0xFFFFFFF0 + k) & 0xFFFFFFFF,  # wraps through 0
                    device_time_us=int(rng.integers(0, 2**62)),
                    topology_generation=topology.generation if generation is None else generation,
                    flags=int(rng.integers(0, 256)),
                    counts=tuple(int(v) for v in rng.integers(0, 1 << 16, c)),
                    faults=tuple(bool(v) for v in rng.random(c) < 0.3),
                )
            )
        )
    return out


def _slots() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.full((SLOTS, 6), -1, np.int64),
        np.zeros((SLOTS, WIDTH), np.uint16),
        np.full((SLOTS, WIDTH), np.nan),
        np.zeros((SLOTS, WIDTH), np.bool_),
    )


@pytest.mark.parametrize("writer", [write_sample_rows, write_sample_rows_numpy])
def test_rows_written_into_slots_match_the_scalar_decoder(writer) -> None:
    topology, _ = topology_from_assembly(generation=3)
    c = topology.channel_count
    good = _payloads(topology, 6)
    stale = _payloads(topology, 1, seed=9, generation=4)
    payloads = [*good, *stale, *_payloads(topology, 2, seed=5)]
    rows = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), -1)
    meta, counts, angles, faults = _slots()
    first = 2 * SLOTS + 5  # slots 5, 6, 7, 0, 1, 2: the write wraps around the ring
    taken = writer(rows, topology, 123_456_789, meta, counts, angles, faults, first)
    assert taken == len(good)  # stops at the SAMPLE of another generation
    for k, payload in enumerate(good):
        slot = (first + k) % SLOTS
        seq, t_us, gen, flags, want_counts, want_faults = decode_sample_fields(payload)
        assert meta[slot].tolist() == [seq, t_us, 123_456_789, gen, flags, c]
        np.testing.assert_array_equal(counts[slot, :c], want_counts)
        # bit for bit what the driver's own conversion gives
        assert angles[slot, :c].tobytes() == topology.counts_to_radians(want_counts).tobytes()
        np.testing.assert_array_equal(faults[slot, :c], want_faults)
    untouched = [s for s in range(SLOTS) if s not in {(first + k) % SLOTS for k in range(6)}]
    assert (meta[untouched] == -1).all() and np.isnan(angles[untouched]).all()
    assert np.isnan(angles[:, c:]).all()  # nothing beyond the topology's channels


@pytest.mark.parametrize("writer", [write_sample_rows, write_sample_rows_numpy])
def test_rows_of_another_layout_are_not_written(writer) -> None:
    topology, _ = topology_from_assembly()
    rows = np.frombuffer(b"".join(_payloads(topology, 3)), np.uint8).reshape(3, -1).copy()
    rows[0, 0] = 0x20  # not a SAMPLE
    meta, counts, angles, faults = _slots()
    assert writer(rows, topology, 1, meta, counts, angles, faults, 0) == 0
    assert (meta == -1).all()
    rows[0, 0] = rows[1, 0]
    rows[1, 15] = 30  # another channel count in the head
    assert writer(rows, topology, 1, meta, counts, angles, faults, 0) == 1


@pytest.fixture
def bridge() -> Iterator[PtyBridge]:
    b = PtyBridge(FakeArmature())
    yield b
    b.close()


def test_a_burst_in_one_read_is_published_at_once_through_the_reader_process(
    bridge: PtyBridge,
) -> None:
    """N SAMPLEs written to the port at once: N samples delivered, in order, none lost,
    each with the arrival time of the read that brought it (a handful of reads at most),
    and the consumer woken fewer times than there were samples."""
    device = bridge.device
    n = 60
    received: list[Sample] = []
    with Driver(bridge.port, rate_hz=200) as driver:
        assert driver.placement == "process"
        driver.add_sample_listener(received.append)
        wait_for(lambda: len(received) >= 20, what="the stream")
        topology = driver.topology
        assert topology is not None
        device.stall(30.0)  # the device stops streaming: only the burst arrives
        time.sleep(0.3)  # what was on its way is delivered
        before = len(received)
        woken = driver.consumer_wakeups
        assert woken is not None
        c = device.channel_count
        burst = [
            encode_frame(
                encode_message(
                    SampleMessage(
                        sequence=10_000 + k,
                        device_time_us=5_000_000 + 1000 * k,
                        topology_generation=device.generation,
                        flags=k % 4,
                        counts=known_counts(c),
                        faults=tuple(i == k % c for i in range(c)),
                    )
                )
            )  # fmt: skip
            for k in range(n)
        ]
        device.inject(b"".join(burst))
        wait_for(lambda: len(received) >= before + n, what="the burst")
        got = received[before:]
        wakeups = driver.consumer_wakeups - woken
        stats = driver.stats()
    assert [s.sequence for s in got] == [10_000 + k for k in range(n)]
    assert [s.device_time_us for s in got] == [5_000_000 + 1000 * k for k in range(n)]
    assert [s.flags for s in got] == [k % 4 for k in range(n)]
    for k, s in enumerate(got):
        assert s.counts.tolist() == list(known_counts(c))
        assert s.angles.tobytes() == topology.counts_to_radians(s.counts).tobytes()
        assert s.faults.tolist() == [i == k % c for i in range(c)]
    stamps = [s.host_time_ns for s in got]
    assert stamps == sorted(stamps)
    assert len(set(stamps)) <= 4  # one per read: the burst came in one or a few reads
    assert 1 <= wakeups < n and wakeups <= len(set(stamps)) + 1
    assert stats.ring_overflow == 0


class _RecordingSink:
    """A ReadSink that decodes rows with the numpy writer into its own slots."""

    def __init__(self) -> None:
        self.rows: list[tuple[list[int], int]] = []  # (sequences, host_time_ns) per call
        self.batches: list[SampleBatch] = []
        self.reads = 0
        self.meta, self.counts, self.angles, self.faults = (
            np.zeros((4096, 6), np.int64), np.zeros((4096, WIDTH), np.uint16),
            np.zeros((4096, WIDTH)), np.zeros((4096, WIDTH), np.bool_),
        )  # fmt: skip
        self.next = 0

    def on_sample_rows(
        self, rows: np.ndarray, topology: Topology, host_time_ns: int
    ) -> tuple[int, Sample | None]:
        first = self.next
        taken = write_sample_rows_numpy(rows, topology, host_time_ns, self.meta, self.counts,
                                        self.angles, self.faults, first)  # fmt: skip
        self.next += taken
        if not taken:
            return 0, None
        self.rows.append((self.meta[first : first + taken, 0].tolist(), host_time_ns))
        seq, t_us, host, gen, flags, c = self.meta[first + taken - 1].tolist()
        last = Sample(sequence=seq, device_time_us=t_us, host_time_ns=host,
                      topology_generation=gen, counts=self.counts[first + taken - 1, :c],
                      angles=self.angles[first + taken - 1, :c],
                      faults=self.faults[first + taken - 1, :c], flags=flags)  # fmt: skip
        return taken, last

    def on_batch(self, batch: SampleBatch) -> None:
        self.batches.append(batch)

    def on_read_done(self) -> None:
        self.reads += 1


def test_read_sink_gets_sample_reads_as_rows_and_mixed_reads_in_order() -> None:
    """A reader thread with a ReadSink (what a reader process runs): reads of SAMPLEs only
    go to on_sample_rows in one call; a read with other frames among its SAMPLEs goes
    through the driver's own decoding, in order; every read ends with on_read_done; the
    counters and latest() are kept either way."""
    device = FakeArmature()
    sink = _RecordingSink()
    driver = Driver(device.transport, rate_hz=1000, read_interval_s=0.01)
    driver.set_read_sink(sink)
    with driver:
        wait_for(lambda: sum(len(s) for s, _ in sink.rows) >= 100, what="samples as rows")
        device.send_log(1, "in the middle of the samples")
        wait_for(lambda: sink.batches, what="a mixed read")
        latest = driver.latest()
        stats = driver.stats()
    from_rows = [q for seqs, _ in sink.rows for q in seqs]
    from_batches = [q for b in sink.batches for q in b.sequence]
    every = sorted(from_rows + from_batches)
    assert every == list(range(every[0], every[0] + len(every)))  # none lost, none twice
    assert max(len(s) for s, _ in sink.rows) > 1  # several samples in one call
    assert stats.dropped == 0 and stats.samples >= len(every)
    assert sink.reads >= len(sink.rows) + len(sink.batches)
    assert latest is not None and latest.sequence in every
    topology = driver.topology
    assert topology is not None
    for b in sink.batches:
        np.testing.assert_array_equal(b.angles, topology.counts_to_radians(b.counts))
