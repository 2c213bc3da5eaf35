"""The driver against a device that misbehaves (issue 8, items 18-21): nothing a device sends
may grow the host's memory without bound, flood its stderr, corrupt its statistics or be
accepted silently; what the user sees names the fault and what to do.

Every test runs the real Driver over the fake hub of tests/support/fake_armature.py (its hostile
knobs: `sequence_fn`, `clock_fn`, `start_status`, `payload_filter`, `send_log`, `announce`,
`reboot`), over the fake transport or the fake `hid.device`.
"""

from __future__ import annotations

import logging
import queue
import random
import threading
import time
from dataclasses import replace

import pytest

from device.driver import Driver
from device.errors import DeviceBusyError, HandshakeError, ProtocolVersionError
from device.events import (
    EVENT_QUEUE_MAX,
    Connected,
    DeviceLog,
    Disconnected,
    EventQueue,
    Reconnected,
    TopologyChanged,
)
from device.link_stats import LOG_LINES_PER_S
from device.messages import (
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    AckStatus,
    AxisInfo,
    MessageType,
    ModuleInfo,
    SampleMessage,
    StartStream,
    decode_message,
    encode_message,
)
from device.transport import HidTransport
from tests.support.fake_armature import FakeArmature, FakeHidDevice, arm_subtree, small_tree
from tests.support.waiting import next_event, wait_for


def samples_after(driver: Driver, count: int, timeout: float = 5.0) -> None:
    before = driver.stats().samples
    wait_for(lambda: driver.stats().samples >= before + count, timeout, f"{count} samples")


# ---------------------------------------------------------------------------------------------
# 18. Driver.events is bounded


def test_event_queue_keeps_the_newest_and_counts_the_dropped() -> None:
    q = EventQueue(maxsize=3)
    assert q.empty() and q.qsize() == 0
    with pytest.raises(queue.Empty):
        q.get_nowait()
    t0 = time.monotonic()
    with pytest.raises(queue.Empty):
        q.get(timeout=0.05)
    assert time.monotonic() - t0 >= 0.04
    events = [Disconnected(str(i)) for i in range(5)]
    for e in events:
        q.put(e)
    assert q.qsize() == 3 and q.dropped == 2
    assert [q.get_nowait(), q.get(timeout=0.1), q.get(block=False)] == events[2:]
    assert q.empty()
    # A blocked consumer is woken by a put from another thread.
    threading.Timer(0.05, q.put, (events[0],)).start()
    assert q.get(timeout=2.0) is events[0]


def test_topology_flood_without_a_consumer_stays_bounded() -> None:
    """The README's example never drains `events`; a hub flapping a subtree must not grow it."""
    device = FakeArmature()
    with Driver(device.transport, rate_hz=100) as driver:
        changes = 0
        while changes < 2 * EVENT_QUEUE_MAX:
            device.attach(arm_subtree())
            device.detach({0x701, 0x702})
            changes += 2
        wait_for(lambda: driver.topology.generation == device.generation, 10.0, "the last topology")
        stats = driver.stats()
        assert driver.events.qsize() == EVENT_QUEUE_MAX
        # Connected + every change went in; the oldest went out again, counted.
        assert stats.events_dropped == 1 + changes - EVENT_QUEUE_MAX
        assert stats.to_json()["events_dropped"] == stats.events_dropped
        kept = [driver.events.get_nowait() for _ in range(EVENT_QUEUE_MAX)]
        assert driver.events.empty()
        assert all(isinstance(e, TopologyChanged) for e in kept)
        assert kept[-1].new is driver.topology  # the newest are the ones kept
        assert kept[-1].removed == (0x701, 0x702)


# ---------------------------------------------------------------------------------------------
# 19. Invalid topologies, BUSY, HELLO in the middle of a stream


def _dangling(mods: list[ModuleInfo]) -> None:
    m = mods[2]
    mods[2] = ModuleInfo(
        generation=0,
        index=2,
        module_id=0x202,
        kind=m.kind,
        parent_id=0x999,
        parent_port=0,
        axes=m.axes,
        ports=m.ports,
    )


def _cycle(mods: list[ModuleInfo]) -> None:
    a, b = mods[1], mods[2]  # twist 0x201 -> bend 0x202 -> twist 0x201
    mods[1] = ModuleInfo(
        generation=0,
        index=1,
        module_id=0x201,
        kind=a.kind,
        parent_id=0x202,
        parent_port=0,
        axes=a.axes,
        ports=a.ports,
    )
    mods[2] = ModuleInfo(
        generation=0,
        index=2,
        module_id=0x202,
        kind=b.kind,
        parent_id=0x201,
        parent_port=0,
        axes=b.axes,
        ports=b.ports,
    )


def _duplicate(mods: list[ModuleInfo]) -> None:
    m = mods[4]
    mods[4] = ModuleInfo(
        generation=0,
        index=4,
        module_id=0x201,
        kind=m.kind,
        parent_id=0x100,
        parent_port=1,
        axes=m.axes,
        ports=m.ports,
    )


def _bend_with_three_axes(mods: list[ModuleInfo]) -> None:
    m = mods[2]
    mods[2] = ModuleInfo(
        generation=0,
        index=2,
        module_id=0x202,
        kind=m.kind,
        parent_id=0x201,
        parent_port=0,
        axes=(AxisInfo(axis=0, resolution_bits=12, zero_counts=0, polarity=1),) * 3,
        ports=m.ports,
    )


def _nine_axes(payload: bytes) -> bytes:
    """MODULE index 1 announcing 9 axes (axis_count is byte 14): it passes the CRC, since the
    device framed it so, and the decoder refuses it."""
    msg = decode_message(payload)
    if isinstance(msg, ModuleInfo) and msg.index == 1:
        return payload[:14] + b"\x09" + payload[15:]  # no codec writes it: by hand
    return payload


@pytest.mark.parametrize(
    "change, payload_filter, words",
    [
        (_dangling, None, r"parent 0x00000999 is not an earlier module; no module has that id"),
        (_cycle, None, r"id 0x00000201\): parent 0x00000202 is not an earlier module; it comes "
         r"later \(a cycle"),
        (_duplicate, None, r"id 0x00000201\): module id appears twice \(also module 1\)"),
        (_bend_with_three_axes, None, r"a BEND has 3 axes"),
        (None, _nine_axes, r"MODULE axis_count 9 not in 0..4"),
    ],
)  # fmt: skip
def test_invalid_topology_is_named_in_the_handshake_error(change, payload_filter, words) -> None:
    mods = small_tree()
    if change is not None:
        change(mods)
    device = FakeArmature(modules=mods)
    device.payload_filter = payload_filter
    driver = Driver(device.transport, topology_timeout_s=0.6)
    with pytest.raises(HandshakeError, match=words) as info:
        driver.start()
    text = str(info.value)
    assert "the armature sent an invalid topology" in text
    assert "check the module" in text and "replug" in text
    assert "no complete topology" not in text


def test_incomplete_topology_still_says_no_complete_topology() -> None:
    """A module that never arrives may be a lost frame: no invalid-topology claim then."""
    device = FakeArmature()
    device.payload_filter = lambda p: None if p[0] == MessageType.MODULE and p[3] == 2 else p
    with pytest.raises(HandshakeError, match="no complete topology within 0.5 s"):
        Driver(device.transport, topology_timeout_s=0.5).start()


def test_a_hub_stuck_busy_is_reported_as_busy() -> None:
    device = FakeArmature()
    device.start_status = AckStatus.BUSY
    driver = Driver(device.transport, command_timeout_s=0.3)
    with pytest.raises(DeviceBusyError) as info:
        driver.start()
    text = str(info.value)
    assert "BUSY to START_STREAM" in text and "scanning the module bus" in text
    assert "replug" in text and "did not ACK" not in text
    assert isinstance(info.value, HandshakeError)
    starts = [m for m in device.received if isinstance(m, StartStream)]
    assert len(starts) >= 4  # retried, spaced out, for 2 * command_timeout_s


def test_a_short_busy_spell_is_waited_out() -> None:
    device = FakeArmature()
    device.start_status = AckStatus.BUSY
    threading.Timer(0.35, setattr, (device, "start_status", None)).start()
    with Driver(device.transport, rate_hz=200) as driver:
        next_event(driver, Connected)
        samples_after(driver, 10)
    assert sum(isinstance(m, StartStream) for m in device.received) >= 2


def test_hello_of_another_major_version_mid_stream_is_refused() -> None:
    device = FakeArmature()
    with Driver(device.transport, rate_hz=200) as driver:
        next_event(driver, Connected)
        samples_after(driver, 10)
        device.announce(protocol=(2, 3))
        gone = next_event(driver, Disconnected)
        host = f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}"  # 1.1 since BUTTON
        assert "2.3" in gone.reason and host in gone.reason
        error = wait_for(lambda: driver.error, what="the driver's error")
        assert isinstance(error, ProtocolVersionError)
        assert "update Tangible Rig" in str(error)
        assert not driver.connected
        assert driver.hello.protocol_major == 1  # the refused HELLO is not taken in
        count = driver.stats().samples
        time.sleep(0.3)
        assert driver.stats().samples == count  # no stream restarted


def test_hello_of_another_serial_mid_stream_is_another_device() -> None:
    """Without a factory the reconnect accepts only the same hub back (test_driver's
    test_reconnect_refuses_a_different_hub); a HELLO of another hub mid-stream is the same
    case: disconnect, refuse it, and take ours back when it returns."""
    device = FakeArmature("OURS-1")
    with Driver(device.transport(), rate_hz=200) as driver:
        next_event(driver, Connected)
        samples_after(driver, 10)
        device.announce(serial_number="OTHER-2")
        gone = next_event(driver, Disconnected)
        assert "'OTHER-2'" in gone.reason and "'OURS-1'" in gone.reason
        assert driver.hello.serial_number == "OURS-1"
        time.sleep(0.5)  # the driver keeps looking; the hub on the port is still OTHER-2
        assert not driver.connected and driver.error is None
        assert not any(isinstance(e, Reconnected) for e in _drain(driver))
        device.serial_number = "OURS-1"
        next_event(driver, Reconnected, timeout=5.0)
        assert driver.hello.serial_number == "OURS-1" and driver.connected
        samples_after(driver, 10)


def _drain(driver: Driver) -> list[object]:
    out = []
    while not driver.events.empty():
        out.append(driver.events.get_nowait())
    return out


def test_reboot_mid_stream_resyncs_the_clock() -> None:
    """The same hub rebooting (HELLO, same serial and version) restarts its clock: the old
    clock offset must not turn into latencies of the time the hub had been up."""
    device = FakeArmature()
    device.clock_fn = lambda us: us + 5_000_000_000  # up 5,000 s before this test
    with Driver(device.transport, rate_hz=500) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().latency_p50_ms is not None, what="latency")
        samples_after(driver, 20)
        device.clock_fn = None
        device.reboot()
        samples_after(driver, 300)
        stats = driver.stats()
    assert stats.latency_p99_ms is not None and stats.latency_p99_ms < 1000
    assert stats.latency_rejected == 0 and stats.resyncs == 0 and stats.dropped == 0


# ---------------------------------------------------------------------------------------------
# 20. Statistics that do not trust the device


def test_well_behaved_device_has_no_resyncs_rejections_or_suppressions() -> None:
    device = FakeArmature()
    with Driver(device.transport, rate_hz=1000) as driver:
        wait_for(lambda: driver.stats().latency_p50_ms is not None, what="latency")
        samples_after(driver, 300)
        stats = driver.stats()
    assert (stats.dropped, stats.resyncs, stats.latency_rejected) == (0, 0, 0)
    assert (stats.log_suppressed, stats.events_dropped) == (0, 0)
    assert 0 <= stats.latency_p50_ms < 1000
    js = stats.to_json()
    for key in ("resyncs", "latency_rejected", "log_suppressed", "events_dropped"):
        assert js[key] == 0


def test_random_sequence_numbers_are_resyncs_not_billions_of_drops() -> None:
    device = FakeArmature()
    rng = random.Random(8)
    device.sequence_fn = lambda n: rng.getrandbits(32)
    with Driver(device.transport, rate_hz=1000) as driver:
        samples_after(driver, 500)
        stats = driver.stats()
    assert stats.dropped < 10_000  # was ~2^31 per sample
    assert stats.resyncs >= 0.9 * stats.samples


@pytest.mark.parametrize(
    "jump, dropped, resyncs",
    [
        (10, 10, 0),  # 10 samples lost: counted as drops
        (-50, 0, 1),  # backwards: a resync
        (-1, 0, 1),  # a repeated sequence number: a resync
        (1_000_000, 0, 1),  # 1,000 s ahead at 1 kHz: a resync, not a million drops
    ],
)
def test_sequence_discontinuity(jump: int, dropped: int, resyncs: int) -> None:
    device = FakeArmature()
    device.sequence_fn = lambda n: n if n < 100 else n + jump
    with Driver(device.transport, rate_hz=1000) as driver:
        wait_for(lambda: (s := driver.latest()) and s.sequence > 200 + jump, what="the jump")
        stats = driver.stats()
    assert (stats.dropped, stats.resyncs) == (dropped, resyncs)


def test_reconnect_gap_does_not_trust_a_wild_sequence() -> None:
    device = FakeArmature()
    with Driver(device.transport, rate_hz=500) as driver:
        next_event(driver, Connected)
        samples_after(driver, 20)
        device.unplug()
        next_event(driver, Disconnected)
        device.sequence = 0x7FFF0000  # the same boot (clock goes on), sequence far ahead
        device.replug()
        back = next_event(driver, Reconnected)
        assert back.lost_samples < 500 * (back.gap_s + 1)  # estimated from the gap instead
        assert driver.stats().lost_in_reconnects == back.lost_samples


def test_a_clock_running_backwards_gives_no_latency() -> None:
    device = FakeArmature()
    device.clock_fn = lambda us: 10**10 - us  # PONG and SAMPLE times both run backwards
    with Driver(device.transport, rate_hz=1000) as driver:
        samples_after(driver, 500)
        stats = driver.stats()
    assert stats.latency_p50_ms is None and stats.latency_p99_ms is None
    assert stats.latency_rejected >= 0.9 * stats.samples
    # It keeps re-syncing the clock, but at most about once a second (no PING flood).
    pings = [m for m in device.received if m.TYPE == MessageType.PING]
    assert len(pings) < 40


@pytest.mark.parametrize("shift_s", [10_000.0, -30.0])
def test_impossible_latencies_are_rejected(shift_s: float) -> None:
    """Sample times 10,000 s ahead of the PONG clock (latency -10^7 ms, as in the issue) or
    30 s behind it (latency 30 s): both impossible, both left out and counted."""
    device = FakeArmature()
    device.clock_fn = lambda us: us + 100_000_000  # up 100 s: room to shift back
    shift_us = int(shift_s * 1e6)

    def shift(payload: bytes) -> bytes:
        msg = decode_message(payload)
        if not isinstance(msg, SampleMessage):
            return payload
        return encode_message(replace(msg, device_time_us=msg.device_time_us + shift_us))

    device.payload_filter = shift
    with Driver(device.transport, rate_hz=1000) as driver:
        wait_for(lambda: driver.stats().rtt_ms is not None, what="clock sync")
        samples_after(driver, 300)
        stats = driver.stats()
    assert stats.latency_p50_ms is None
    assert stats.latency_rejected >= 300


# ---------------------------------------------------------------------------------------------
# 21. LOG floods


def test_log_flood_is_rate_limited_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    """Over the fake `hid.device`: 5,000 LOG lines at once reach the log at most
    LOG_LINES_PER_S a second, then one line says how many were suppressed."""
    caplog.set_level(logging.DEBUG, logger="device.driver")
    device = FakeArmature()
    hid = FakeHidDevice(device)
    flood = 5000
    with Driver(HidTransport(hid, serial_number="FAKE-0001"), rate_hz=200) as driver:
        next_event(driver, Connected)
        device.send_log(2, "encoder 3: glitch", flood)
        wait_for(
            lambda: any("suppressed" in r.getMessage() for r in caplog.records),
            5.0,
            "the suppressed line",
        )
        stats = driver.stats()
        events = [e for e in _drain(driver) if isinstance(e, DeviceLog)]
        samples_after(driver, 10)  # the link is still streaming
    passed = [r for r in caplog.records if r.getMessage() == "armature: encoder 3: glitch"]
    summaries = [r for r in caplog.records if "device log lines suppressed" in r.getMessage()]
    assert len(passed) <= 2 * LOG_LINES_PER_S  # the flood may straddle two windows
    assert len(passed) + stats.log_suppressed == flood
    assert stats.to_json()["log_suppressed"] == stats.log_suppressed
    assert len(events) == len(passed)  # suppressed lines are not queued as events either
    assert all(r.levelno == logging.WARNING for r in passed)
    told = sum(int(r.getMessage().split()[1]) for r in summaries)
    assert told == stats.log_suppressed
    assert f"more than {LOG_LINES_PER_S} a second" in summaries[0].getMessage()


def test_log_lines_below_the_limit_all_pass(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG, logger="device.driver")
    device = FakeArmature()
    with Driver(device.transport, rate_hz=200) as driver:
        next_event(driver, Connected)
        device.send_log(1, "calibrated", 5)
        log_event = next_event(driver, DeviceLog)
        assert (log_event.level, log_event.text) == (1, "calibrated")
        wait_for(lambda: sum(r.getMessage() == "armature: calibrated" for r in caplog.records) == 5)
        assert driver.stats().log_suppressed == 0
