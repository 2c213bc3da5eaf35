"""Assembly files of the simulated armature, parsed on the host (stdlib only).

The same JSON format the simulator firmware reads (`firmware/sim/assembly.py`, written
separately for MicroPython):

    {"name": str, "root": NODE}
    NODE = {"id": int, "name": str, "kind": "HUB" | "TWIST" | "BEND" | "TWIST_BEND_TWIST" |
            "TWIST_UNIVERSAL_TWIST" | "SPLITTER" | "TERMINAL" | "EXTENSION" (or 0..7),
            "port": int (the parent's port; not on the root),
            "axes": [{"axis": "X" | "Y" | "Z", "bits": 10..16, "zero_counts": int,
                      "polarity": 1 | -1}, ...]  (optional: the kind's axes, 14 bits, 0, +1),
            "ports": [{"rotation": [x, y, z, w], "offset_mm": [x, y, z]}, ...],
            "children": [NODE, ...]}

`zero_counts`/`polarity` are the factory mounting of each sensor: the simulated magnets read
`zero_counts + polarity * angle * 2^bits / 2pi` counts.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from device.errors import DeviceError

__all__ = ["Assembly", "AssemblyError", "AssemblyModule", "KINDS", "load_assembly"]

KINDS: dict[str, int] = {
    "HUB": 0,
    "TWIST": 1,
    "BEND": 2,
    "TWIST_BEND_TWIST": 3,
    "TWIST_UNIVERSAL_TWIST": 4,
    "SPLITTER": 5,
    "TERMINAL": 6,
    "EXTENSION": 7,
}
KIND_NAMES: dict[int, str] = {v: k for k, v in KINDS.items()}
_KIND_AXES: dict[int, tuple[int, ...]] = {
    0: (),
    1: (1,),
    2: (0,),
    3: (1, 0, 1),
    4: (1, 0, 2, 1),
    5: (),
    6: (),
    7: (),
}
_KIND_PORTS: dict[int, tuple[int, int]] = {
    0: (1, 5),
    1: (1, 1),
    2: (1, 1),
    3: (1, 1),
    4: (1, 1),
    5: (2, 5),
    6: (0, 0),
    7: (1, 1),
}
_AXIS_NAMES = {"X": 0, "Y": 1, "Z": 2}


class AssemblyError(DeviceError):
    """An assembly file or subtree is malformed (the message names the module and the field)."""


@dataclass(frozen=True)
class AssemblyModule:
    """One module of an assembly. axes: (axis 0/1/2, bits, zero_counts, polarity) each."""

    module_id: int
    name: str
    kind: int
    parent_id: int  # 0 for the hub
    parent_port: int  # 0xFF for the hub
    axes: tuple[tuple[int, int, int, int], ...]
    port_count: int
    depth: int

    @property
    def kind_name(self) -> str:
        return KIND_NAMES[self.kind]


@dataclass(frozen=True)
class Assembly:
    """A parsed assembly: `modules` in depth-first pre-order from the hub (the firmware's
    topology order), `root` the raw JSON tree (never mutate it; use `subtree`)."""

    name: str
    root: dict[str, Any]
    modules: tuple[AssemblyModule, ...]

    @property
    def channel_count(self) -> int:
        return sum(len(m.axes) for m in self.modules)

    @property
    def hub_id(self) -> int:
        return self.modules[0].module_id

    def module(self, module_id: int) -> AssemblyModule:
        for m in self.modules:
            if m.module_id == module_id:
                return m
        raise AssemblyError(f"assembly {self.name!r} has no module with id {module_id}")

    def by_name(self, name: str) -> AssemblyModule:
        for m in self.modules:
            if m.name == name:
                return m
        raise AssemblyError(f"assembly {self.name!r} has no module named {name!r}")

    def children(self, module_id: int) -> tuple[AssemblyModule, ...]:
        return tuple(m for m in self.modules if m.parent_id == module_id)

    def subtree(self, module_id: int) -> dict[str, Any]:
        """A deep copy of the JSON node of `module_id` (with its children), e.g. to re-attach."""
        for node, _ in _walk(self.root, None):
            if int(node["id"]) == module_id:
                return copy.deepcopy(node)
        raise AssemblyError(f"assembly {self.name!r} has no module with id {module_id}")

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "root": copy.deepcopy(self.root)}


def _walk(
    node: dict[str, Any], parent: dict[str, Any] | None
) -> Iterator[tuple[dict, dict | None]]:
    yield node, parent
    for child in sorted(node.get("children", []), key=lambda c: c["port"]):
        yield from _walk(child, node)


def _kind(node: dict[str, Any], where: str) -> int:
    k = node.get("kind")
    if isinstance(k, str) and k in KINDS:
        return KINDS[k]
    if isinstance(k, int) and not isinstance(k, bool) and 0 <= k <= 7:
        return k
    raise AssemblyError(
        f"{where}: module {node.get('id')!r}: unknown kind {k!r} (use one of {', '.join(KINDS)})"
    )


def _axes(node: dict[str, Any], kind: int, where: str) -> tuple[tuple[int, int, int, int], ...]:
    spec = node.get("axes")
    need = _KIND_AXES[kind]
    mid = node.get("id")
    if spec is None:
        return tuple((a, 14, 0, 1) for a in need)
    if not isinstance(spec, list) or len(spec) != len(need):
        raise AssemblyError(f"{where}: module {mid}: a {KIND_NAMES[kind]} needs {len(need)} axes")
    out = []
    for a in spec:
        try:
            axis = a.get("axis", "Y")
            axis = _AXIS_NAMES[axis] if isinstance(axis, str) else int(axis)
            bits = int(a.get("bits", 14))
            zero = int(a.get("zero_counts", 0))
            pol = int(a.get("polarity", 1))
        except (AttributeError, KeyError, TypeError, ValueError):
            raise AssemblyError(f"{where}: module {mid}: malformed axis {a!r}") from None
        if axis not in (0, 1, 2) or not 10 <= bits <= 16 or pol not in (1, -1):
            raise AssemblyError(
                f"{where}: module {mid}: axis {a!r} needs axis X/Y/Z, bits 10..16, polarity +1/-1"
            )
        if not 0 <= zero < (1 << bits):
            raise AssemblyError(
                f"{where}: module {mid}: zero_counts {zero} outside 0..{(1 << bits) - 1}"
            )
        out.append((axis, bits, zero, pol))
    return tuple(out)


def _ports(node: dict[str, Any], kind: int, where: str) -> int:
    ports = node.get("ports", [])
    mid = node.get("id")
    if not isinstance(ports, list):
        raise AssemblyError(f"{where}: module {mid}: 'ports' must be a list")
    for p in ports:
        try:
            q = [float(v) for v in p.get("rotation", [0, 0, 0, 1])]
            off = [float(v) for v in p.get("offset_mm", [0, 0, 0])]
        except (AttributeError, TypeError, ValueError):
            raise AssemblyError(f"{where}: module {mid}: malformed port {p!r}") from None
        if len(q) != 4 or math.sqrt(sum(v * v for v in q)) < 1e-6 or len(off) != 3:
            raise AssemblyError(
                f"{where}: module {mid}: a port needs rotation [x, y, z, w] and offset_mm [x, y, z]"
            )
    lo, hi = _KIND_PORTS[kind]
    if not lo <= len(ports) <= hi:
        raise AssemblyError(
            f"{where}: module {mid}: a {KIND_NAMES[kind]} has {lo}..{hi} ports, not {len(ports)}"
        )
    return len(ports)


def _collect(
    node: Any,
    parent_id: int,
    parent_port: int,
    depth: int,
    seen: set[int],
    out: list[AssemblyModule],
    where: str,
) -> None:
    if not isinstance(node, dict):
        raise AssemblyError(f"{where}: a module entry must be an object, not {node!r}")
    try:
        mid = int(node["id"])
    except (KeyError, TypeError, ValueError):
        raise AssemblyError(
            f"{where}: module entry {node.get('name')!r} needs a numeric 'id'"
        ) from None
    if not 0 < mid < 0xFFFFFFFF:
        raise AssemblyError(f"{where}: module id {mid} must be in 1..0xFFFFFFFE")
    if mid in seen:
        raise AssemblyError(f"{where}: module id {mid} appears twice")
    seen.add(mid)
    kind = _kind(node, where)
    if (depth == 0) != (kind == 0):
        raise AssemblyError(f"{where}: module {mid}: the root, and only the root, is a HUB")
    axes = _axes(node, kind, where)
    nports = _ports(node, kind, where)
    out.append(
        AssemblyModule(
            mid, str(node.get("name", "")), kind, parent_id, parent_port, axes, nports, depth
        )
    )
    children = node.get("children", [])
    if not isinstance(children, list):
        raise AssemblyError(f"{where}: module {mid}: 'children' must be a list")
    used: set[int] = set()
    for child in sorted(children, key=lambda c: c.get("port", -1) if isinstance(c, dict) else -1):
        port = child.get("port") if isinstance(child, dict) else None
        if not isinstance(port, int) or not 0 <= port < nports:
            raise AssemblyError(f"{where}: module {mid} has no port {port!r} (it has {nports})")
        if port in used:
            raise AssemblyError(f"{where}: module {mid}: two children on port {port}")
        used.add(port)
        _collect(child, mid, port, depth + 1, seen, out, where)


def assembly_from_root(
    root: dict[str, Any], name: str = "assembly", where: str = "assembly"
) -> Assembly:
    """Validate a JSON tree and build an Assembly (raises AssemblyError naming `where`)."""
    modules: list[AssemblyModule] = []
    _collect(root, 0, 0xFF, 0, set(), modules, where)
    if len(modules) > 64 or sum(len(m.axes) for m in modules) > 128:
        raise AssemblyError(f"{where}: at most 64 modules and 128 channels")
    return Assembly(name, copy.deepcopy(root), tuple(modules))


def check_subtree(
    subtree: dict[str, Any], taken_ids: set[int], where: str = "subtree"
) -> list[AssemblyModule]:
    """Validate a subtree to attach (non-hub root); its IDs must not be in `taken_ids`."""
    modules: list[AssemblyModule] = []
    node = dict(subtree)
    node.setdefault("port", 0)
    _collect(node, 0, 0, 1, set(taken_ids), modules, where)
    return modules


def load_assembly(spec: str | Path | dict[str, Any] = "humanoid") -> Assembly:
    """'humanoid' (or another name in firmware/sim/assemblies/), a JSON file path, or a parsed
    document {"name", "root"}."""
    if isinstance(spec, dict):
        doc = spec
        where = "assembly"
    else:
        path = Path(spec)
        if not path.suffix and not path.exists():
            from firmware import ASSEMBLIES_DIR

            path = ASSEMBLIES_DIR / f"{spec}.json"
            if not path.exists():
                names = sorted(p.stem for p in ASSEMBLIES_DIR.glob("*.json"))
                raise AssemblyError(
                    f"no assembly named {spec!r}: use one of {', '.join(names)} or a JSON file path"
                )
        where = str(path)
        try:
            doc = json.loads(path.read_text())
        except FileNotFoundError:
            raise AssemblyError(f"{path}: assembly file not found") from None
        except (OSError, ValueError) as exc:
            raise AssemblyError(f"{path}: not a readable JSON assembly file ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("root"), dict):
        raise AssemblyError(f'{where}: an assembly file is {{"name": ..., "root": {{...}}}}')
    return assembly_from_root(doc["root"], str(doc.get("name", "assembly")), where)
