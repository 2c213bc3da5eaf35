"""The driver's reader in its own process (device.reader): what it delivers, GIL holds of this
process, a killed reader process, and what stop() leaves behind (nothing)."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from device.driver import Driver
from device.errors import DeviceError
from device.events import Connected, Disconnected, Reconnected
from device.messages import MessageType
from device.reader import PortProvider
from device.reader.ring import SlotRing, frame_ring_layout, sample_ring_layout
from device.records import Sample
from tests.support.device_process import DeviceProcess
from tests.support.fake_armature import FakeArmature, PtyBridge, known_counts
from tests.support.waiting import next_event, wait_for


@pytest.fixture
def bridge() -> Iterator[PtyBridge]:
    b = PtyBridge(FakeArmature())
    yield b
    b.close()


def _memfds() -> list[str]:
    """This process's descriptors that are anonymous shared files of a reader's rings."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("/memfd:armature-"):
            out.append(target)
    return out


def _gone(pid: int) -> bool:
    """The process `pid` exited and was reaped (no zombie left)."""
    try:
        os.kill(pid, 0)  # succeeds for a running process and for an unreaped zombie
    except ProcessLookupError:
        return True
    return False


def test_process_reader_delivers_what_the_thread_reader_does(bridge: PtyBridge) -> None:
    frames: list[tuple[bytes, int]] = []
    driver = Driver(bridge.port, rate_hz=500)
    assert driver.placement == "process"
    driver.add_frame_listener(lambda f, t: frames.append((f, t)))
    with driver:
        assert driver.reader_pid is not None and driver.reader_pid != os.getpid()
        connected = next_event(driver, Connected)
        assert connected.hello.serial_number == "FAKE-0001"
        topology = driver.topology
        assert topology is not None and topology.channel_count == 6
        got: list[Sample] = []
        for sample in driver.samples(timeout=2.0):
            got.append(sample)
            if len(got) == 50:
                break
        assert len(got) == 50
        seqs = [s.sequence for s in got]
        assert seqs == list(range(seqs[0], seqs[0] + 50))
        for s in got:
            assert s.counts.tolist() == list(known_counts(6))
            np.testing.assert_array_equal(s.angles, topology.counts_to_radians(s.counts))
            assert s.faults.tolist() == [True] + [False] * 5
            assert not s.angles.flags.writeable and not s.counts.flags.writeable
        assert [s.host_time_ns for s in got] == sorted(s.host_time_ns for s in got)
        # The raw frames reach the frame listener too, HELLO and topology included, each
        # with its arrival time; every delivered sample was one of them.
        kinds = {f[0] for f, _ in frames}
        assert {MessageType.HELLO, MessageType.TOPOLOGY_BEGIN, MessageType.SAMPLE} <= kinds
        sample_times = {t for f, t in frames if f[0] == MessageType.SAMPLE}
        assert {s.host_time_ns for s in got} <= sample_times
        stats = wait_for(lambda: (s := driver.stats()).latency_p50_ms is not None and s)
        assert stats.samples >= 50 and stats.dropped == 0 and stats.connected
        assert stats.ring_overflow == 0 and stats.reader_restarts == 0
        assert driver.clock_offset_ns is not None
        # Commands cross to the reader process and their answers come back.
        new = driver.zero_calibrate()
        assert new.generation == topology.generation + 1 and driver.topology is new
        driver.set_rate(250)
        assert driver.rate_hz == 250
        with pytest.raises(DeviceError, match="no module"):
            driver.zero_calibrate(0x12345678)


def test_port_provider_is_asked_on_every_connect(bridge: PtyBridge) -> None:
    asked: list[str] = []

    def lookup() -> str:
        asked.append(bridge.port)
        return bridge.port

    with Driver(PortProvider(lookup, "FAKE-0001"), rate_hz=500) as driver:
        assert driver.placement == "process"
        wait_for(lambda: driver.latest() is not None, what="a sample")
        assert len(asked) == 1
        bridge.device.unplug()
        next_event(driver, Disconnected, timeout=5.0)
        bridge.device.replug()
        next_event(driver, Reconnected, timeout=10.0)
        assert len(asked) >= 2  # looked up again for the reconnect, in this process


def test_killed_reader_process_is_an_unplug_and_recovers(bridge: PtyBridge) -> None:
    samples: list[Sample] = []
    with Driver(bridge.port, rate_hz=500) as driver:
        driver.add_sample_listener(samples.append)
        next_event(driver, Connected)
        wait_for(lambda: len(samples) >= 20, what="samples")
        first_pid = driver.reader_pid
        assert first_pid is not None
        os.kill(first_pid, signal.SIGKILL)
        disconnected = next_event(driver, Disconnected, timeout=5.0)
        assert "reader process died" in disconnected.reason
        reconnected = next_event(driver, Reconnected, timeout=10.0)
        assert reconnected.lost_samples >= 0
        assert driver.connected and driver.reader_pid not in (None, first_pid)
        assert _gone(first_pid)
        count = len(samples)
        wait_for(lambda: len(samples) >= count + 20, what="samples after the restart")
        assert driver.stats().reader_restarts == 1
        # The same device and topology: no TopologyChanged, the sequence goes on.
        assert driver.topology is not None and driver.topology.generation == 1
        assert samples[-1].sequence > samples[count - 1].sequence


def test_stop_leaves_no_process_descriptor_or_shared_memory(bridge: PtyBridge) -> None:
    shm_before = set(os.listdir("/dev/shm"))
    assert _memfds() == []
    driver = Driver(bridge.port, rate_hz=500).start()
    pid = driver.reader_pid
    assert pid is not None and _memfds()  # (mmap holds a second descriptor of each)
    driver.stop()
    assert _gone(pid) and _memfds() == [] and driver.reader_pid is None
    # The same after the reader process was killed and replaced.
    driver = Driver(bridge.port, rate_hz=500).start()
    killed = driver.reader_pid
    assert killed is not None
    os.kill(killed, signal.SIGKILL)
    next_event(driver, Reconnected, timeout=10.0)
    replacement = driver.reader_pid
    assert replacement is not None and replacement != killed
    driver.stop()
    assert _gone(killed) and _gone(replacement) and _memfds() == []
    assert set(os.listdir("/dev/shm")) <= shm_before


def _gil_items(seconds: float) -> int:
    """How many items `sum(range(n))` takes about `seconds` for: `sum` over a range runs in C
    without ever releasing the GIL (time.sleep would release it), so it holds the GIL."""
    n = 200_000
    t0 = time.perf_counter()
    sum(range(n))
    return int(seconds / max((time.perf_counter() - t0) / n, 1e-9))


def _hold_and_watch(driver: Driver, received: list[Sample], hold_s: float) -> tuple[int, int]:
    """Hold the GIL for `hold_s` with a thread ticking meanwhile; (t0, t1) of the hold.
    Checks that the hold really held the GIL (the ticker could not tick during it)."""
    ticks: list[int] = []
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            ticks.append(time.monotonic_ns())
            time.sleep(0.0005)

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    time.sleep(0.05)
    items = _gil_items(hold_s)
    for _ in range(4):  # the calibration is noisy on a loaded machine: hold longer if short
        t0 = time.monotonic_ns()
        sum(range(items))  # holds the GIL throughout: one C call
        t1 = time.monotonic_ns()
        if t1 - t0 >= 15_000_000:
            break
        items = int(items * 1.5)
    time.sleep(0.05)  # the samples of the hold reach the listener
    stop.set()
    ticker.join()
    assert t1 - t0 >= 15_000_000, "the GIL hold was too short to tell anything"
    assert not [t for t in ticks if t0 + _MARGIN_NS < t < t1 - _MARGIN_NS], "GIL not held"
    return t0, t1


_MARGIN_NS = 3_000_000


def test_a_gil_hold_does_not_delay_sample_arrival_times() -> None:
    """A reader thread stamps no sample during a hold of its process's GIL (it cannot run);
    the reader process stamps them as they arrive. The reader process still needs a core
    while this one spins, so on a machine loaded by others a hold may starve it too: the
    best of a few holds is judged."""
    with DeviceProcess() as dev, Driver(dev.port, rate_hz=1000) as driver:
        received: list[Sample] = []
        driver.add_sample_listener(received.append)
        wait_for(lambda: driver.stats().rtt_ms is not None and len(received) > 200,
                 what="clock sync")  # fmt: skip
        time.sleep(1.0)  # several PINGs: the offset is the best of a window
        best: tuple[float, list[int]] = (-1.0, [])
        for _ in range(5):
            t0, t1 = _hold_and_watch(driver, received, 0.020)
            offset = driver.clock_offset_ns
            assert offset is not None
            # The samples the device made during the hold (device time mapped to host time)
            inside = (t0 + _MARGIN_NS, t1 - _MARGIN_NS)
            during = [s for s in received
                      if inside[0] < s.device_time_us * 1000 - offset < inside[1]]  # fmt: skip
            assert len(during) >= 5
            # ... and how late each was stamped after it was made.
            late = [s.host_time_ns - (s.device_time_us * 1000 - offset) for s in during]
            stamped_inside = sum(1 for s in during if s.host_time_ns < inside[1])
            share = stamped_inside / len(during)
            if share > best[0]:
                best = (share, late)
            if share >= 0.5:
                break
    share, late = best
    # Stamped when they arrived, during the hold, not all at its end.
    assert share >= 0.5
    assert sorted(late)[len(late) // 2] < 5_000_000


def test_ring_counts_overflow_and_never_returns_overwritten_rows() -> None:
    ring = SlotRing.create("armature-test", 8, frame_ring_layout())
    try:
        reader = SlotRing.attach(os.dup(ring.fd), 8, frame_ring_layout())
        try:
            for k in range(20):  # 20 rows into 8 slots: the first 12 are overwritten
                at, first = ring.begin(1)
                ring.meta[at] = (first, k)
                ring.arrays["payload"][at, :1] = k
                ring.commit(1)
            read, cursor = reader.read_new(0)
            assert read is not None and cursor == 20 and read.lost == 12
            assert read.meta[:, 1].tolist() == list(range(12, 20))
            assert read.arrays["payload"][:, 0].tolist() == list(range(12, 20))
            # A writer in the middle of rewriting slots: those rows are left out, counted.
            at, first = ring.begin(3)
            read, cursor = reader.read_new(12, limit=20)
            assert read is not None and read.lost == 3 and len(read) == 5
            ring.commit(3)
            none, same = reader.read_new(23)
            assert none is None and same == 23
        finally:
            reader.close()
    finally:
        ring.close()
    assert _memfds() == []


def test_sample_ring_layout_holds_the_widest_sample() -> None:
    ring = SlotRing.create("armature-test", 4, sample_ring_layout())
    try:
        assert ring.arrays["counts"].shape == (4, 128)
        assert ring.arrays["angles"].dtype == np.float64
        assert ring.meta.shape == (4, 6)
    finally:
        ring.close()


def test_reader_process_needs_a_port_it_can_open() -> None:
    with pytest.raises(DeviceError, match="reader='process' needs a port"):
        Driver(FakeArmature().transport, reader="process")
    assert Driver(FakeArmature().transport).placement == "thread"
    assert Driver("/dev/null-armature", reader="thread").placement == "thread"


def test_read_interval_batches_reads_without_losing_samples() -> None:
    """read_interval_s: the reader pauses after each read, so several samples share one read
    (one host stamp) and none is lost; samples() still yields each of them in order."""
    device = FakeArmature()
    with Driver(device.transport, rate_hz=1000, read_interval_s=0.02) as driver:
        got: list[Sample] = []
        for sample in driver.samples(timeout=2.0):
            got.append(sample)
            if len(got) == 200:
                break
        stats = driver.stats()
    seqs = [s.sequence for s in got]
    assert seqs == list(range(seqs[0], seqs[0] + 200)) and stats.dropped == 0
    stamps = {s.host_time_ns for s in got}
    assert len(stamps) <= len(got) // 5  # about 20 samples a read, not one


def test_batch_sink_gets_every_sample_decoded_like_the_per_sample_path() -> None:
    """The reader process's path (Driver.set_batch_sink) on a paused reader: reads of 8+
    SAMPLEs go through the vectorised decoder, fewer through the per-frame one; both give
    what a Sample would hold, and a SAMPLE of another generation is counted as stale."""
    from device.framing import encode_frame
    from device.messages import SampleMessage, encode_message
    from device.records import SampleBatch

    device = FakeArmature()
    batches: list[SampleBatch] = []
    driver = Driver(device.transport, rate_hz=1000, read_interval_s=0.02)
    driver.set_batch_sink(batches.append)
    with driver:
        wait_for(lambda: sum(len(b.sequence) for b in batches) >= 300, what="samples")
        stale = SampleMessage(sequence=1, device_time_us=1, topology_generation=99, flags=0,
                              counts=(1,) * 6, faults=(False,) * 6)  # fmt: skip
        device.inject(encode_frame(encode_message(stale)))
        wait_for(lambda: driver.stats().stale == 1, what="the stale sample counted")
        topology = driver.topology
        assert topology is not None
        latest = driver.latest()
        assert latest is not None
    sequences = [q for b in batches for q in b.sequence]
    assert sequences == list(range(sequences[0], sequences[0] + len(sequences)))
    assert max(len(b.sequence) for b in batches) >= 8  # the vectorised path ran
    for b in batches:
        assert b.counts.shape == (len(b.sequence), 6)
        np.testing.assert_array_equal(b.angles, topology.counts_to_radians(b.counts))
        assert b.counts.tolist() == [list(known_counts(6))] * len(b.sequence)
        assert b.faults.tolist() == [[True] + [False] * 5] * len(b.sequence)
    assert latest.sequence in sequences
