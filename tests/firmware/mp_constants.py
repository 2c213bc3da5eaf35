# ruff: noqa: E402
# Run by the `micropython` binary (not CPython): prints, as one JSON object, the firmware's own
# copies of the module-kind table and the USB IDs, and how its checks treat each kind, for
# tests/firmware/test_constants.py to compare with tests/vectors/constants.json.
# argv: the firmware/ folder.
import json
import sys

FIRMWARE = sys.argv[1]
sys.path.insert(0, FIRMWARE + "/lib")
sys.path.insert(0, FIRMWARE + "/sim")
sys.path.insert(0, FIRMWARE + "/boards/rp2040")
import assembly  # firmware/sim/assembly.py
import usb_ids  # firmware/boards/rp2040/usb_ids.py
from armature import protocol as P
from armature.module import ConfigError, check_config

PORT = {"rotation": [0, 0, 0, 1], "offset_mm": [0, 50, 0]}


def module_accepts(kind, axis_count):
    """Whether a module's flash record of `kind` with `axis_count` axes passes check_config."""
    try:
        check_config({"id": 7, "kind": kind, "axes": [[1, 14, 0, 1]] * axis_count, "ports": []})
        return True
    except ConfigError:
        return False


def sim_accepts(name, ports):
    """Whether the simulator's assembly check takes a module of `name` with `ports` ports."""
    module = {"id": 2, "kind": name, "port": 0, "ports": [PORT] * ports}
    root = {"id": 1, "kind": "HUB", "ports": [PORT], "children": [module]}
    if name == "HUB":
        root = {"id": 1, "kind": "HUB", "ports": [PORT] * ports}
    try:
        assembly.check_tree(root, True, {})
        return True
    except assembly.AssemblyError:
        return False


kinds = {}
for name, kind in P.KINDS.items():
    n = len(P.KIND_AXES[kind])
    lo, hi = P.KIND_PORTS[kind]
    kinds[name] = {
        "kind": kind,
        "constant": getattr(P, "KIND_" + name),
        "axes": list(P.KIND_AXES[kind]),
        "ports": [lo, hi],
        "module_takes_its_axes": module_accepts(kind, n),
        "module_refuses_one_more_axis": not module_accepts(kind, n + 1),
        "sim_default_axes": [a[0] for a in assembly.axes_of({"id": 2, "kind": name})],
        "sim_port_range": [sim_accepts(name, lo), sim_accepts(name, hi), sim_accepts(name, hi + 1)],
    }
print(json.dumps({"kinds": kinds, "usb": [usb_ids.VENDOR_ID, usb_ids.PRODUCT_ID]}))
