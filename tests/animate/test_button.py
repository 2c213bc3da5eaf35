"""The hub's capture button end to end: the real firmware under MicroPython debounces a
bouncing press (the simulated HAL's `button` control command) into one BUTTON message, which
the driver (serial with its reader process, and the fake HID device) turns into one
`ButtonPressed` event; and the message's codec (vectors in tests/vectors/protocol.json)."""

from __future__ import annotations

import queue
import time

import pytest

from device.driver import Driver
from device.errors import ProtocolError
from device.events import CAPTURE_BUTTON, ButtonPressed, Connected
from device.messages import PROTOCOL_MINOR, Button, decode_message, encode_message
from device.sim import SimulatedArmature
from device.transport import HidTransport
from tests.support.waiting import next_event, wait_for


def _presses(driver: Driver, count: int, timeout: float = 5.0) -> list[ButtonPressed]:
    got: list[ButtonPressed] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(got) < count:
        try:
            event = driver.events.get(timeout=0.1)
        except queue.Empty:
            continue
        if isinstance(event, ButtonPressed):
            got.append(event)
    return got


@pytest.mark.parametrize("usb", ["cdc", "hid"])
def test_a_bouncing_press_is_one_button_event(usb: str) -> None:
    with SimulatedArmature(usb=usb, motion="static") as sim:
        source = (
            sim.port
            if usb == "cdc"
            else HidTransport(sim.hid_device(), path=sim.hid_path, serial_number=sim.serial_number)
        )
        with Driver(source, rate_hz=200) as driver:
            hello = next_event(driver, Connected).hello
            assert (hello.protocol_major, hello.protocol_minor) == (1, PROTOCOL_MINOR)
            wait_for(lambda: driver.stats().samples > 20, 5.0, "samples")
            before = time.monotonic_ns()
            sim.press_button(0.08)
            first = _presses(driver, 1)
            assert len(first) == 1
            time.sleep(0.3)  # the press is over: the bounce and the hold made no second event
            sim.press_button(0.05)
            second = _presses(driver, 2, timeout=2.0)
            assert len(second) == 1
    a, b = first[0], second[0]
    assert a.button == b.button == CAPTURE_BUTTON
    assert (a.presses, b.presses) == (1, 2)
    assert a.host_time_ns > before and b.device_time_us - a.device_time_us > 300_000


def test_button_message_codec() -> None:
    msg = Button(button=0, presses=7, device_time_us=2_500_000)
    payload = encode_message(msg)
    assert payload.hex() == "230007" + "00" + (2_500_000).to_bytes(8, "little").hex()
    assert decode_message(payload) == msg
    with pytest.raises(ProtocolError, match="BUTTON body of 10 bytes"):
        decode_message(payload[:-1])


def test_a_press_shorter_than_the_debounce_is_no_press() -> None:
    with SimulatedArmature(motion="static") as sim, Driver(sim.port, rate_hz=200) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().samples > 20, 5.0, "samples")
        sim.press_button(0.01)  # 10 ms: shorter than the firmware's 20 ms debounce
        assert _presses(driver, 1, timeout=1.0) == []
        sim.press_button(0.1)
        (press,) = _presses(driver, 1)
    assert press.presses == 1  # the glitch was not counted either
