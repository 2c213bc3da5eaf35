# Write /armature.json on a board (run once per board with mpremote, see firmware/README.md):
#
#   mpremote connect /dev/ttyACM0 exec "import provision; provision.module('BEND', ...)"
#
# The module ID is derived from the RP2040's unique flash ID (never 0 or 0xFFFFFFFF), so it is
# unique and survives re-flashing. UNTESTED ON HARDWARE.
import json
from binascii import crc32

import machine
from armature.protocol import KINDS


def unique_module_id():
    v = crc32(machine.unique_id()) & 0xFFFFFFFF
    return v if v not in (0, 0xFFFFFFFF) else 1


def _q14(q):
    n = sum(v * v for v in q) ** 0.5
    return [int(round(v / n * 16384)) for v in q]


def _write(cfg):
    with open("/armature.json", "w") as f:
        json.dump(cfg, f)
    print("wrote /armature.json:", cfg)


def module(kind, axes, ports, sensors, port_pins, up=None):
    """axes: [[axis 0/1/2, bits, zero_counts, polarity]]; ports: [[[x,y,z,w], [x,y,z] mm]];
    sensors: [{"type": "AS5048A", "cs": 5}]; port_pins: [{"uart": 1, "tx": 8, "rx": 9,
    "detect": 10}]."""
    _write(
        {
            "role": "module",
            "id": unique_module_id(),
            "kind": KINDS[kind],
            "axes": axes,
            "ports": [[_q14(r), o] for r, o in ports],
            "sensors": sensors,
            "port_pins": port_pins,
            "up": up or {"uart": 0, "tx": 0, "rx": 1},
        }
    )


def hub(ports, port_pins, usb="cdc", serial=None):
    _write(
        {
            "role": "hub",
            "id": unique_module_id(),
            "kind": 0,
            "axes": [],
            "usb": usb,
            "ports": [[_q14(r), o] for r, o in ports],
            "port_pins": port_pins,
            "serial": serial,
        }
    )
