"""Every host-side copy of the module-kind table and the USB IDs against the one source,
tests/vectors/constants.json (generated from device/ by make_vectors.py, whose --check
test_messages.py runs): device/, the simulator, PROTOCOL.md, the udev rule, firmware/README.md.
The firmware's own copies are checked under MicroPython in tests/firmware/test_constants.py."""

from __future__ import annotations

import json
import re

import pytest

from device.discovery import HID_USAGE, HID_USAGE_PAGE, USB_PRODUCT_ID, USB_VENDOR_ID
from device.messages import AXIS_NAMES, KIND_LAYOUT, ModuleKind
from device.sim import SimulatedArmature, load_assembly
from device.sim.assembly import KIND_NAMES, KINDS, AssemblyError
from tests.support.paths import ROOT, VECTORS

CONSTANTS = json.loads((VECTORS / "constants.json").read_text())
KINDS_JSON = CONSTANTS["module_kinds"]
USB = CONSTANTS["usb"]


def test_the_source_covers_every_kind_once() -> None:
    assert [k["kind"] for k in KINDS_JSON] == list(range(len(KINDS_JSON)))
    assert len({k["name"] for k in KINDS_JSON}) == len(KINDS_JSON) == 8


def test_device_kind_table() -> None:
    assert {int(k): k.name for k in ModuleKind} == {k["kind"]: k["name"] for k in KINDS_JSON}
    for entry in KINDS_JSON:
        layout = KIND_LAYOUT[ModuleKind(entry["kind"])]
        assert [AXIS_NAMES[a] for a in layout.axes] == entry["axes"], entry["name"]
        assert list(layout.ports) == entry["ports"], entry["name"]


def test_device_usb_ids() -> None:
    assert (USB_VENDOR_ID, USB_PRODUCT_ID) == (USB["vendor_id"], USB["product_id"])
    assert (HID_USAGE_PAGE, HID_USAGE) == (USB["hid_usage_page"], USB["hid_usage"])


def test_simulator_kinds_and_usb_ids() -> None:
    assert KINDS == {k["name"]: k["kind"] for k in KINDS_JSON}
    assert KIND_NAMES == {k["kind"]: k["name"] for k in KINDS_JSON}
    for entry in KINDS_JSON:
        if entry["name"] == "HUB":
            continue
        low, high = entry["ports"]
        for ports, ok in ((low, True), (high, True), (high + 1, False)):
            module = {"id": 2, "kind": entry["name"], "port": 0, "ports": [_port()] * ports}
            root = {"id": 1, "kind": "HUB", "ports": [_port()], "children": [module]}
            if not ok:
                with pytest.raises(AssemblyError, match=f"{low}..{high} ports"):
                    load_assembly({"name": "kinds", "root": root})
                continue
            plugged = load_assembly({"name": "kinds", "root": root}).modules[1]
            # no "axes" in the file: the module gets its kind's axes
            assert [AXIS_NAMES[a[0]] for a in plugged.axes] == entry["axes"], entry["name"]
            assert plugged.port_count == ports
    sim = SimulatedArmature(usb="hid", register=False)  # not started: no firmware needed
    try:
        info = sim.hid_info()
    finally:
        sim.stop()
    assert (info["vendor_id"], info["product_id"]) == (USB["vendor_id"], USB["product_id"])
    assert (info["usage_page"], info["usage"]) == (USB["hid_usage_page"], USB["hid_usage"])


def _port() -> dict:
    return {"rotation": [0, 0, 0, 1], "offset_mm": [0, 50, 0]}


def test_protocol_md_kind_table() -> None:
    """PROTOCOL.md section 5: `| kind | name | axes | ports |`, axes as "3: Y, X, Y" (a BEND's
    "1: X or Z" lists the default first), ports as "1" or "1..5"."""
    text = (ROOT / "firmware" / "PROTOCOL.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| (\d+) \| ([A-Z_]+) \| ([^|]+) \| ([^|]+) \|$", text, re.MULTILINE)
    assert len(rows) == len(KINDS_JSON)
    for (kind, name, axes, ports), entry in zip(rows, KINDS_JSON, strict=True):
        assert (int(kind), name) == (entry["kind"], entry["name"])
        count, _, listed = axes.strip().partition(":")
        assert int(count) == len(entry["axes"]), name
        assert [a.strip().split(" or ")[0] for a in listed.split(",") if a.strip()] == entry[
            "axes"
        ], name
        low, _, high = ports.strip().partition("..")
        assert [int(low), int(high or low)] == entry["ports"], name


def test_udev_rule_matches_the_usb_ids() -> None:
    lines = (ROOT / "firmware" / "udev" / "99-tangible-rig.rules").read_text().splitlines()
    rules = [line for line in lines if line.strip() and not line.lstrip().startswith("#")]
    assert len(rules) == 3  # tty, hidraw, libusb
    for rule in rules:
        vendor = re.findall(r'ATTRS\{idVendor\}=="([0-9a-f]{4})"', rule)
        product = re.findall(r'ATTRS\{idProduct\}=="([0-9a-f]{4})"', rule)
        assert vendor == [f"{USB['vendor_id']:04x}"], rule
        assert product == [f"{USB['product_id']:04x}"], rule


@pytest.mark.parametrize("document", ["firmware/README.md", "firmware/udev/99-tangible-rig.rules"])
def test_the_documents_state_the_usb_ids(document: str) -> None:
    text = (ROOT / document).read_text(encoding="utf-8")
    assert re.findall(r"VID \*{0,2}0x([0-9A-F]{4})", text) == [f"{USB['vendor_id']:04X}"]
    assert re.findall(r"PID \*{0,2}0x([0-9A-F]{4})", text) == [f"{USB['product_id']:04X}"]
