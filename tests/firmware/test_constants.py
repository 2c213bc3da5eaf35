"""The firmware's own copies of the module-kind table and of the USB IDs (it shares no code with
device/), read and exercised under the real `micropython` binary, against the one source,
tests/vectors/constants.json: protocol.py's table, the module firmware's flash check, the
simulator's assembly check and default axes, and boards/rp2040/usb_ids.py."""

from __future__ import annotations

import json

import pytest

from tests.firmware.micropython import run_script
from tests.support.paths import FIRMWARE, VECTORS

CONSTANTS = json.loads((VECTORS / "constants.json").read_text())
AXES = "XYZ"


@pytest.fixture(scope="module")
def firmware() -> dict:
    return json.loads(run_script("mp_constants.py", FIRMWARE))


def test_firmware_kind_table(firmware: dict) -> None:
    kinds = firmware["kinds"]
    assert set(kinds) == {k["name"] for k in CONSTANTS["module_kinds"]}
    for entry in CONSTANTS["module_kinds"]:
        mine = kinds[entry["name"]]
        assert mine["kind"] == mine["constant"] == entry["kind"], entry["name"]
        assert [AXES[a] for a in mine["axes"]] == entry["axes"], entry["name"]
        assert mine["ports"] == entry["ports"], entry["name"]


def test_firmware_checks_follow_the_table(firmware: dict) -> None:
    for entry in CONSTANTS["module_kinds"]:
        mine = firmware["kinds"][entry["name"]]
        assert mine["module_takes_its_axes"] and mine["module_refuses_one_more_axis"]
        assert [AXES[a] for a in mine["sim_default_axes"]] == entry["axes"], entry["name"]
        # the fewest and the most ports pass the simulator's check, one more does not
        assert mine["sim_port_range"] == [True, True, False], entry["name"]


def test_board_usb_ids(firmware: dict) -> None:
    usb = CONSTANTS["usb"]
    assert firmware["usb"] == [usb["vendor_id"], usb["product_id"]]
