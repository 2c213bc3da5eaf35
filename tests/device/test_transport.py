"""Serial transport over a real pseudo-terminal, HID transport over a fake hid.device,
and the user-facing errors of opening ports."""

from __future__ import annotations

import errno
import os
import time
import tty

import pytest

from device.driver import Driver
from device.errors import (
    DisconnectedError,
    PortBusyError,
    PortNotFoundError,
    PortPermissionError,
)
from device.events import Connected
from device.framing import FrameDecoder, encode_frame
from device.transport import HidTransport, SerialTransport, _map_open_error
from tests.support.fake_armature import FakeArmature, FakeHidDevice, PtyBridge, known_counts
from tests.support.waiting import next_event, wait_for


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    yield master, path
    try:
        os.close(master)
    except OSError:
        pass


def read_until(transport, n: int, timeout: float = 2.0) -> bytes:
    out = b""
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        out += transport.read(4096, 0.05)
    return out


def test_serial_over_pty_reads_writes_and_times_out(pty_pair) -> None:
    master, path = pty_pair
    t = SerialTransport(path)
    t.open()  # DTR/RTS raise ENOTTY on a pty: must not fail
    try:
        assert t.info.kind == "serial" and t.info.path == path
        t0 = time.monotonic()
        assert t.read(100, 0.1) == b""
        assert 0.05 < time.monotonic() - t0 < 1.0
        os.write(master, b"\x01\x02\x00\x03")
        assert read_until(t, 4) == b"\x01\x02\x00\x03"
        t.write(encode_frame(b"\x82\x01\x00"))
        got = b""
        deadline = time.monotonic() + 2.0
        while not got.endswith(b"\x00") and time.monotonic() < deadline:
            got += os.read(master, 100)
        assert FrameDecoder().feed(got) == [b"\x82\x01\x00"]
        os.close(master)  # the device goes away
        with pytest.raises(DisconnectedError):
            for _ in range(20):
                t.read(100, 0.05)
    finally:
        t.close()


def test_serial_port_is_exclusive(pty_pair) -> None:
    _, path = pty_pair
    a = SerialTransport(path)
    a.open()
    try:
        with pytest.raises(PortBusyError, match="in use"):
            SerialTransport(path).open()
    finally:
        a.close()


def test_missing_port_names_it_and_suggests_rig_devices() -> None:
    with pytest.raises(PortNotFoundError) as info:
        SerialTransport("/dev/ttyNOPE42").open()
    assert "/dev/ttyNOPE42" in str(info.value) and "rig devices" in str(info.value)


def test_open_error_mapping() -> None:
    e = _map_open_error("/dev/ttyACM0", OSError(errno.EACCES, "Permission denied"))
    assert isinstance(e, PortPermissionError)
    assert "dialout" in str(e) and "firmware/README.md" in str(e)
    import serial

    busy = serial.SerialException(
        errno.EAGAIN, "Could not exclusively lock port /dev/ttyACM0: [Errno 11] ..."
    )
    assert isinstance(_map_open_error("/dev/ttyACM0", busy), PortBusyError)
    assert isinstance(
        _map_open_error("/dev/x", OSError(errno.EBUSY, "Device or resource busy")), PortBusyError
    )
    missing = serial.SerialException(2, "could not open port /dev/x: [Errno 2] No such file")
    assert isinstance(_map_open_error("/dev/x", missing), PortNotFoundError)


def test_driver_over_a_real_pty() -> None:
    device = FakeArmature()
    bridge = PtyBridge(device)
    try:
        with Driver(SerialTransport(bridge.port), rate_hz=500) as driver:
            next_event(driver, Connected)
            wait_for(lambda: driver.stats().samples > 100, what="samples over the pty")
            assert driver.latest().counts.tolist() == list(known_counts(6))
            assert driver.stats().crc_errors == 0
    finally:
        bridge.close()


def test_hid_transport_reports() -> None:
    device = FakeArmature()
    hid = FakeHidDevice(device)
    t = HidTransport(hid, path=b"/dev/hidraw7", serial_number="FAKE-0001")
    t.open()
    assert hid.opened_path == b"/dev/hidraw7"
    assert t.info.kind == "hid" and t.info.serial_number == "FAKE-0001"
    # A 100-byte write is cut into two reports: 63 + 37 bytes, each padded to 64.
    t.write(bytes(range(1, 101)))
    assert [r[0] for r in hid.written_reports] == [63, 37]
    assert all(len(r) == 64 for r in hid.written_reports)
    assert hid.written_reports[1][38:] == bytes(26)
    assert t.read(4096, 0.01) == b""  # timeout: nothing to read; never timeout_ms=0
    t.close()
    assert hid.closed


def test_hid_transport_ignores_bad_length_reports() -> None:
    class Reports:
        def __init__(self, reports):
            self.reports = list(reports)

        def read(self, n, timeout_ms=0):
            assert timeout_ms > 0
            return self.reports.pop(0) if self.reports else []

        def close(self):
            pass

    dev = Reports([[0] + [7] * 63, [64] + [7] * 63, [3, 9, 8, 7] + [0] * 60])
    t = HidTransport(dev)
    t.open()
    assert [t.read(64, 0.01) for _ in range(3)] == [b"", b"", b"\x09\x08\x07"]


def test_driver_over_hid() -> None:
    device = FakeArmature()
    hid = FakeHidDevice(device)
    with Driver(HidTransport(hid, serial_number="FAKE-0001"), rate_hz=200) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().samples > 50, what="samples over HID")
        assert driver.latest().counts.tolist() == list(known_counts(6))
        device.unplug()
        wait_for(lambda: not driver.connected, what="disconnect over HID")
