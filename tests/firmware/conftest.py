"""Fixtures for the firmware and simulated-armature tests.

`wire_client(sim)` returns a small host written for the tests: pyserial (CDC) or the fake HID
device, with the host codec (device.framing, device.messages) to decode frames. It is not the
driver: the tests look at the raw message stream the firmware produces.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import serial

from device.discovery import USB_PRODUCT_ID, USB_VENDOR_ID
from device.framing import FrameDecoder, encode_frame
from device.messages import decode_message, encode_message
from device.sim import SimulatedArmature


class WireClient:
    """Reads and decodes the frame stream of a simulated armature (CDC or HID)."""

    def __init__(self, sim: SimulatedArmature) -> None:
        self.sim = sim
        self.decoder = FrameDecoder()
        self._serial: serial.Serial | None = None
        self._hid: Any = None
        self._pending: list[Any] = []
        self.open()

    def open(self) -> None:
        if self.sim.usb == "cdc":
            self._serial = serial.Serial(self.sim.port, timeout=0.02)
            self._serial.reset_input_buffer()
        else:
            self._hid = self.sim.hid_device()
            self._hid.open(USB_VENDOR_ID, USB_PRODUCT_ID, self.sim.serial_number)

    def close(self) -> None:
        if self._serial is not None:
            self._serial.close()
        if self._hid is not None:
            self._hid.close()

    def send(self, msg: Any) -> None:
        frame = encode_frame(encode_message(msg))
        if self._serial is not None:
            self._serial.write(frame)
            return
        for i in range(0, len(frame), 63):
            chunk = frame[i : i + 63]
            self._hid.write(b"\x00" + bytes([len(chunk)]) + chunk + bytes(63 - len(chunk)))

    def read_raw(self) -> bytes:
        if self._serial is not None:
            return self._serial.read(65536)
        report = self._hid.read(64, timeout_ms=20)
        if not report:
            return b""
        n = report[0]
        return bytes(report[1 : 1 + n]) if 1 <= n <= 63 else b""

    def read_messages(self) -> list[Any]:
        out, self._pending = self._pending, []
        return out + [decode_message(p) for p in self.decoder.feed(self.read_raw())]

    def collect(self, seconds: float) -> list[Any]:
        out: list[Any] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out += self.read_messages()
        return out

    def wait_for(
        self, pred: Callable[[Any], bool], timeout: float, seen: list[Any] | None = None
    ) -> Any:
        """First message matching `pred` within `timeout` s (all messages read go to `seen`)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msgs = self.read_messages()
            for i, m in enumerate(msgs):
                if seen is not None:
                    seen.append(m)
                if pred(m):
                    self._pending = msgs[i + 1 :] + self._pending
                    return m
        raise AssertionError(f"no matching message within {timeout} s")


def of_type(name: str) -> Callable[[Any], bool]:
    return lambda m: type(m).__name__ == name


@pytest.fixture
def make_sim() -> Iterator[Callable[..., SimulatedArmature]]:
    sims: list[SimulatedArmature] = []

    def make(**kwargs: Any) -> SimulatedArmature:
        # Not registered by default: other test runs on this machine list registered sims (and
        # may probe them), which must not disturb these streams.
        kwargs.setdefault("register", False)
        sim = SimulatedArmature(**kwargs).start()
        sims.append(sim)
        return sim

    yield make
    for s in sims:
        s.stop()


@pytest.fixture
def wire_client() -> Iterator[Callable[[SimulatedArmature], WireClient]]:
    clients: list[WireClient] = []

    def make(sim: SimulatedArmature) -> WireClient:
        c = WireClient(sim)
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.close()
