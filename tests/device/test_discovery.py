"""Discovery by USB VID/PID, HID and simulations; reconnecting by serial number."""

from __future__ import annotations

import sys
import types

import pytest

import device.discovery as discovery
from device.discovery import (
    USB_PRODUCT_ID,
    USB_VENDOR_ID,
    DeviceInfo,
    find_by_serial,
    hid_module,
    list_devices,
    open_transport,
)
from device.driver import Driver
from device.errors import PortNotFoundError
from device.events import Connected, Disconnected, Reconnected
from device.transport import HidTransport, SerialTransport
from tests.support.fake_armature import FakeArmature, PtyBridge
from tests.support.waiting import next_event, wait_for


class Port:
    def __init__(self, device, vid, pid, serial_number, product="Tangible Rig hub"):
        self.device, self.vid, self.pid = device, vid, pid
        self.serial_number, self.product, self.description = serial_number, product, product


@pytest.fixture
def fake_usb(monkeypatch):
    import serial.tools.list_ports as list_ports

    ports = [
        Port("/dev/ttyACM3", USB_VENDOR_ID, USB_PRODUCT_ID, "TR-0003"),
        Port("/dev/ttyUSB0", 0x0403, 0x6001, "FTDI"),  # someone else's adapter
    ]
    monkeypatch.setattr(list_ports, "comports", lambda: ports)
    hid = types.SimpleNamespace(
        device=lambda: object(),
        enumerate=lambda vid=0, pid=0: (
            [
                {
                    "path": b"/dev/hidraw2",
                    "vendor_id": vid,
                    "product_id": pid,
                    "serial_number": "TR-0009",
                    "product_string": "Tangible Rig hub",
                    "usage_page": 0xFF00,
                }
            ]
            if (vid, pid) == (USB_VENDOR_ID, USB_PRODUCT_ID)
            else []
        ),
    )
    monkeypatch.setitem(sys.modules, "hid", hid)
    return ports


def test_lists_only_our_vid_pid(fake_usb, monkeypatch) -> None:
    monkeypatch.setattr(discovery, "_sim_devices", lambda: [])
    devices = list_devices()
    assert [(d.kind, d.path, d.serial_number) for d in devices] == [
        ("serial", "/dev/ttyACM3", "TR-0003"),
        ("hid", "/dev/hidraw2", "TR-0009"),
    ]
    assert devices[1].spec == "hid:TR-0009"
    assert find_by_serial("TR-0003").path == "/dev/ttyACM3"
    assert find_by_serial("nope") is None
    t = open_transport("hid:TR-0009")
    assert isinstance(t, HidTransport) and t.info.serial_number == "TR-0009"
    t = open_transport("/dev/ttyACM3")
    assert isinstance(t, SerialTransport) and t.info.serial_number == "TR-0003"
    with pytest.raises(PortNotFoundError, match="rig devices"):
        open_transport("hid:TR-9999")


def test_wrong_hid_package_is_explained(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "hid", types.SimpleNamespace(Device=object, enumerate=list))
    module, reason = hid_module()
    assert module is None and "pip uninstall hid" in reason and "hidapi" in reason


def test_sim_registry_is_listed(monkeypatch, tmp_path) -> None:
    port = tmp_path / "pts"
    port.write_text("")
    registry = types.ModuleType("device.sim.registry")
    registry.list_registered = lambda: [
        {"serial": "SIM-1", "port": str(port), "usb": "cdc", "pid": 123},
        {"serial": "SIM-2", "port": str(tmp_path / "gone"), "usb": "cdc", "pid": 124},
    ]
    monkeypatch.setitem(sys.modules, "device.sim.registry", registry)
    sims = discovery._sim_devices()
    assert [(d.kind, d.serial_number) for d in sims] == [("sim", "SIM-1")]  # stale one skipped


def test_reconnects_by_serial_number_on_a_new_port(monkeypatch) -> None:
    """Replugging gives a new pty path; the driver finds the hub again by serial number."""
    device = FakeArmature(serial_number="TR-0042")
    bridge = PtyBridge(device)
    current = {"port": bridge.port}
    monkeypatch.setattr(
        discovery,
        "list_devices",
        lambda include_sims=True: [DeviceInfo("sim", current["port"], "TR-0042", "fake")],
    )
    try:
        with Driver(SerialTransport(bridge.port), rate_hz=500) as driver:
            next_event(driver, Connected)
            wait_for(lambda: driver.stats().samples > 20)
            bridge.close()  # unplug: the pty goes away
            next_event(driver, Disconnected)
            bridge = PtyBridge(device)  # replug: a new port name
            current["port"] = bridge.port
            back = next_event(driver, Reconnected, timeout=4.0)
            assert back.gap_s > 0
            assert driver.info.path == bridge.port
            before = driver.stats().samples
            wait_for(lambda: driver.stats().samples > before + 20)
    finally:
        bridge.close()
