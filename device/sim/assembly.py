"""Assembly files of the simulated armature, parsed on the host.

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

The rules a file must keep; a file that breaks one is refused with an `AssemblyError` naming
the file, the module (id and name) and the rule: every module id appears once (a module
plugged in below itself is a cycle); a child plugs into a port its parent's kind has; the
root, and only the root, is a HUB; each kind has its number of ports and axes
(device.messages.KIND_LAYOUT); at most MAX_MODULES modules and MAX_CHANNELS channels (what
one TOPOLOGY and one SAMPLE frame carry, PROTOCOL.md).

The library (firmware/sim/assemblies/, `assembly_names()`): humanoid (the default), quadruped
(spine, neck, head, four legs, tail), snake (twelve bend modules in a chain), arm (one arm
with a two-finger gripper), tree (three splitters deep; the largest). Each file's
"description" says how it is built.

`zero_counts`/`polarity` are the factory mounting of each sensor: the simulated magnets read
`zero_counts + polarity * angle * 2^bits / 2pi` counts. `offset_mm` travels as a signed 16-bit
number (PROTOCOL.md), so each value must round into -32768..32767; every number must be finite
(Python's json reads NaN and Infinity, the firmware's does not) and integers must be integers.

Motion files of the simulator (`check_motion`) are checked here too, against the assembly:

    {"modules": {"<id or name>": [[t_seconds, [radians per axis]], ...]}}

times finite, 0..1e6 s and not decreasing; angles finite within +-1000 rad; at most as many
angles as the module has axes (fewer: the others stay at 0). A key naming no module of the
assembly is not an error, since a module that is unplugged now may be plugged in later and
then follows its keyframes: it is reported as a warning on stderr (logger "device.sim") naming
the module and the known ones. Ids may be given in decimal or hex ("0x65"); they are passed to
the firmware in decimal, the form it matches.
"""

from __future__ import annotations

import copy
import json
import logging
import math
from collections.abc import Iterator
from collections.abc import Mapping as MappingABC
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

from device.errors import DeviceError
from device.messages import AXIS_NAMES, KIND_LAYOUT, MAX_CHANNELS, MAX_MODULES, ModuleKind

__all__ = [
    "Assembly",
    "AssemblyError",
    "AssemblyModule",
    "KINDS",
    "assembly_names",
    "check_motion",
    "load_assembly",
    "read_json_file",
]

_log = logging.getLogger("device.sim")

# Views of the one kind table (device.messages.KIND_LAYOUT), as assembly files name things.
KINDS: dict[str, int] = {kind.name: int(kind) for kind in ModuleKind}
KIND_NAMES: dict[int, str] = {int(kind): kind.name for kind in ModuleKind}
_AXIS_NUMBERS = {name: i for i, name in enumerate(AXIS_NAMES)}
OFFSET_MM_RANGE = (-32768, 32767)  # i16 on the wire (PROTOCOL.md, TOPOLOGY ports)
MAX_MOTION_ANGLE_RAD = 1000.0  # about 160 turns: the sensor reads modulo one turn anyway
MAX_MOTION_TIME_S = 1e6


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


def _is_int(v: Any) -> TypeGuard[int]:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_finite(v: Any) -> bool:
    """A JSON number (not a bool) that is finite: Python's json reads NaN, Infinity and 1e999."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _kind(node: dict[str, Any], where: str) -> int:
    k = node.get("kind")
    if isinstance(k, str) and k in KINDS:
        return KINDS[k]
    if _is_int(k) and k in KIND_NAMES:
        return int(k)
    raise AssemblyError(
        f"{where}: module {node.get('id')!r}: unknown kind {k!r} (use one of {', '.join(KINDS)})"
    )


def _axes(node: dict[str, Any], kind: int, where: str) -> tuple[tuple[int, int, int, int], ...]:
    spec = node.get("axes")
    need = KIND_LAYOUT[ModuleKind(kind)].axes
    mid = node.get("id")
    if spec is None:
        return tuple((a, 14, 0, 1) for a in need)
    if not isinstance(spec, list) or len(spec) != len(need):
        raise AssemblyError(f"{where}: module {mid}: a {KIND_NAMES[kind]} needs {len(need)} axes")
    out = []
    for a in spec:
        if not isinstance(a, dict):
            raise AssemblyError(f"{where}: module {mid}: malformed axis {a!r} (an object)")
        axis = a.get("axis", "Y")
        axis = _AXIS_NUMBERS.get(axis, -1) if isinstance(axis, str) else axis
        bits, zero, pol = a.get("bits", 14), a.get("zero_counts", 0), a.get("polarity", 1)
        for key, v in (("axis", axis), ("bits", bits), ("zero_counts", zero), ("polarity", pol)):
            if not _is_int(v):
                raise AssemblyError(
                    f"{where}: module {mid}: axis {key} must be an integer, not {a.get(key)!r}"
                )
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
        raise AssemblyError(f"{where}: module {mid}: 'ports' must be a list, not {ports!r}")
    for i, p in enumerate(ports):
        if not isinstance(p, dict):
            raise AssemblyError(f"{where}: module {mid}: malformed port {p!r} (an object)")
        q = p.get("rotation", [0, 0, 0, 1])
        off = p.get("offset_mm", [0, 0, 0])
        if not (isinstance(q, list) and len(q) == 4 and all(_is_finite(v) for v in q)):
            raise AssemblyError(
                f"{where}: module {mid}: ports[{i}].rotation must be 4 finite numbers "
                f"[x, y, z, w], not {q!r}"
            )
        norm = math.sqrt(sum(float(v) * float(v) for v in q))
        if not (1e-6 <= norm < math.inf):
            raise AssemblyError(
                f"{where}: module {mid}: ports[{i}].rotation {q!r} is not a usable quaternion"
            )
        if not (isinstance(off, list) and len(off) == 3 and all(_is_finite(v) for v in off)):
            raise AssemblyError(
                f"{where}: module {mid}: ports[{i}].offset_mm must be 3 finite numbers "
                f"[x, y, z], not {off!r}"
            )
        lo, hi = OFFSET_MM_RANGE
        for v in off:
            # the firmware rounds to whole millimetres and packs an i16: beyond, it would wrap
            if not lo <= round(v) <= hi:
                raise AssemblyError(
                    f"{where}: module {mid}: ports[{i}].offset_mm value {v!r} is outside "
                    f"{lo}..{hi} mm (a signed 16-bit number on the wire)"
                )
    lo, hi = KIND_LAYOUT[ModuleKind(kind)].ports
    if not lo <= len(ports) <= hi:
        raise AssemblyError(
            f"{where}: module {mid}: a {KIND_NAMES[kind]} has {lo}..{hi} ports, not {len(ports)}"
        )
    return len(ports)


def _who(mid: Any, name: Any) -> str:
    """ "module 101 ('spine')" for messages (the name only when it is a non-empty string)."""
    return f"module {mid} ({name!r})" if isinstance(name, str) and name else f"module {mid}"


def _collect(
    node: Any,
    parent_id: int,
    parent_port: int,
    depth: int,
    seen: dict[int, str],
    out: list[AssemblyModule],
    where: str,
    ancestors: tuple[int, ...] = (),
) -> None:
    """Check `node` and its children, appending them to `out` in depth-first pre-order;
    `seen`: module id -> name of every module so far (and of the modules a subtree is
    attached beside), `ancestors` the ids from the root down to the parent."""
    if not isinstance(node, dict):
        raise AssemblyError(f"{where}: a module entry must be an object, not {node!r}")
    if len(out) >= MAX_MODULES:
        # checked while walking, not after: a chain of thousands of modules would otherwise
        # end in a RecursionError
        raise AssemblyError(
            f"{where}: more than {MAX_MODULES} modules ({_who(node.get('id'), node.get('name'))} "
            f"is one too many): a hub addresses at most {MAX_MODULES} modules (PROTOCOL.md)"
        )
    mid = node.get("id")
    if not _is_int(mid):
        raise AssemblyError(
            f"{where}: module entry {node.get('name')!r} needs an integer 'id', not {mid!r}"
        )
    if not 0 < mid < 0xFFFFFFFF:
        raise AssemblyError(f"{where}: module id {mid} must be in 1..0xFFFFFFFE")
    name = node.get("name", "")
    if mid in ancestors:
        raise AssemblyError(
            f"{where}: {_who(mid, name)} is plugged in below itself (a cycle: "
            + " -> ".join(_who(a, seen.get(a)) for a in ancestors[ancestors.index(mid) :])
            + f" -> {_who(mid, name)}): an assembly is a tree, each module in it once"
        )
    if mid in seen:
        raise AssemblyError(
            f"{where}: module id {mid} appears twice ({_who(mid, name)} and "
            f"{_who(mid, seen[mid])}): every module has its own id"
        )
    if not isinstance(name, str):
        raise AssemblyError(f"{where}: module {mid}: 'name' must be a string, not {name!r}")
    seen[mid] = name
    kind = _kind(node, where)
    if (depth == 0) != (kind == 0):
        raise AssemblyError(f"{where}: {_who(mid, name)}: the root, and only the root, is a HUB")
    axes = _axes(node, kind, where)
    nports = _ports(node, kind, where)
    out.append(AssemblyModule(mid, name, kind, parent_id, parent_port, axes, nports, depth))
    channels = sum(len(m.axes) for m in out)
    if channels > MAX_CHANNELS:
        raise AssemblyError(
            f"{where}: {_who(mid, name)} brings the channels to {channels}, more than the "
            f"{MAX_CHANNELS} one SAMPLE frame carries (PROTOCOL.md): use fewer jointed modules"
        )
    children = node.get("children", [])
    if not isinstance(children, list):
        raise AssemblyError(f"{where}: module {mid}: 'children' must be a list, not {children!r}")
    used: set[int] = set()

    def port_of(c: Any) -> Any:
        p = c.get("port") if isinstance(c, dict) else None
        return p if _is_int(p) else None

    # sort key: a missing or non-integer port sorts first and is reported below
    for child in sorted(children, key=lambda c: -1 if port_of(c) is None else port_of(c)):
        port = port_of(child)
        if port is None or not 0 <= port < nports:
            shown = child.get("port") if isinstance(child, dict) else None
            child_who = (
                _who(child.get("id"), child.get("name")) if isinstance(child, dict) else "a child"
            )
            raise AssemblyError(
                f"{where}: {_who(mid, name)} has no port {shown!r} (a {KIND_NAMES[kind]} "
                f"with {nports} port{'' if nports == 1 else 's'}"
                + (f", numbered 0..{nports - 1}" if nports else "")
                + f"): {child_who} cannot plug into it"
            )
        if port in used:
            raise AssemblyError(f"{where}: {_who(mid, name)}: two children on port {port}")
        used.add(port)
        _collect(child, mid, port, depth + 1, seen, out, where, (*ancestors, mid))


def assembly_from_root(
    root: dict[str, Any], name: str = "assembly", where: str = "assembly"
) -> Assembly:
    """Validate a JSON tree and build an Assembly (raises AssemblyError naming `where`)."""
    modules: list[AssemblyModule] = []
    try:
        _collect(root, 0, 0xFF, 0, {}, modules, where)
        return Assembly(name, copy.deepcopy(root), tuple(modules))
    except RecursionError:
        # deep nesting under a key we do not read still goes through deepcopy
        raise AssemblyError(f"{where}: nested too deeply to read") from None


def check_subtree(
    subtree: dict[str, Any], taken: MappingABC[int, str] | set[int], where: str = "subtree"
) -> list[AssemblyModule]:
    """Validate a subtree to attach (non-hub root); its IDs must not be among `taken` (the
    ids of the modules plugged in now, or id -> name to name them in the message)."""
    modules: list[AssemblyModule] = []
    node = dict(subtree)
    node.setdefault("port", 0)
    seen = dict(taken) if isinstance(taken, MappingABC) else dict.fromkeys(taken, "")
    _collect(node, 0, 0, 1, seen, modules, where)
    return modules


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json_file(path: Path, what: str, error: type[DeviceError] = AssemblyError) -> Any:
    """The parsed JSON of `path`; `error` naming the file if it cannot be read or parsed.

    NaN/Infinity literals are refused (Python's json accepts them, the firmware's does not)
    and deep nesting gives the error instead of a RecursionError."""
    try:
        text = path.read_text(encoding="utf-8")
        return json.loads(text, parse_constant=_refuse_constant)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except RecursionError:
        raise error(f"{path}: not a readable JSON {what} (nested too deeply)") from None
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise error(f"{path}: not a readable JSON {what} ({exc})") from None


def assembly_names() -> list[str]:
    """The names of the assemblies shipped in firmware/sim/assemblies/, sorted."""
    from firmware import ASSEMBLIES_DIR

    return sorted(p.stem for p in ASSEMBLIES_DIR.glob("*.json"))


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
                names = assembly_names()
                raise AssemblyError(
                    f"no assembly named {spec!r}: use one of {', '.join(names)} or a JSON file path"
                )
        where = str(path)
        doc = read_json_file(path, "assembly file")
    if not isinstance(doc, dict) or not isinstance(doc.get("root"), dict):
        raise AssemblyError(f'{where}: an assembly file is {{"name": ..., "root": {{...}}}}')
    name = doc.get("name", "assembly")
    if not isinstance(name, str):
        raise AssemblyError(f"{where}: 'name' must be a string, not {name!r}")
    return assembly_from_root(doc["root"], name, where)


def _number_key(key: Any) -> int | None:
    """The module id a motion key spells as a number ("101", "0x65"), else None."""
    text = str(key).strip()
    for base in (0, 10):  # base 0 reads 0x.., but refuses "0101"
        try:
            return int(text, base)
        except ValueError:
            continue
    return None


def check_motion(
    doc: Any,
    assembly: Assembly,
    where: str = "motion",
    error: type[DeviceError] = AssemblyError,
) -> dict[str, Any]:
    """Validate a keyframe motion against `assembly` (format in the module docstring) and
    return it as the firmware reads it: {"modules": {decimal id or name: [[t, [angles]]]}}.

    `error` naming `where`, the module and the key for a malformed or out-of-range value; a
    warning (logger "device.sim", so on stderr) for a key naming no module of the assembly."""
    mods = doc.get("modules") if isinstance(doc, dict) else None
    if not isinstance(mods, dict):
        raise error(f'{where}: a motion is {{"modules": {{id or name: [[t, [angles]], ...]}}}}')
    by_id = {m.module_id: m for m in assembly.modules}
    by_name = {m.name: m for m in assembly.modules if m.name}
    out: dict[str, list[list[Any]]] = {}
    given: dict[int, str] = {}  # module id -> the key that named it (to refuse two)
    for key, frames in mods.items():
        at = f"{where}: modules.{key}"
        mid = _number_key(key)
        module = by_id.get(mid) if mid is not None else None
        module = module or by_name.get(str(key))
        # the firmware matches str(module_id) or the name: an id in hex would never match
        fw_key = (
            str(mid)
            if mid is not None and (module is None or module.module_id == mid)
            else str(key)
        )
        if module is None:
            known = ", ".join(
                f"{m.name or '?'} ({m.module_id})" for m in assembly.modules if m.axes
            )
            _log.warning(
                "warning: %s: no module %r in assembly %r; its keyframes apply only if such a "
                "module is plugged in (known joint modules: %s)",
                where,
                str(key),
                assembly.name,
                known,
            )
        elif module.module_id in given:
            raise error(
                f"{at}: module {module.module_id} ({module.name}) is already given as "
                f"{given[module.module_id]!r}"
            )
        else:
            given[module.module_id] = str(key)
        if not isinstance(frames, list) or not frames:
            raise error(f"{at}: needs a non-empty list of [t_seconds, [angles]] keyframes")
        parsed: list[list[Any]] = []
        prev = 0.0
        for i, fr in enumerate(frames):
            if not (isinstance(fr, list) and len(fr) == 2 and isinstance(fr[1], list)):
                raise error(f"{at}[{i}]: a keyframe is [t_seconds, [radians per axis]], not {fr!r}")
            t, angles = fr
            if not (_is_finite(t) and 0 <= t <= MAX_MOTION_TIME_S):
                raise error(
                    f"{at}[{i}]: time {t!r} must be a finite number of seconds in "
                    f"0..{MAX_MOTION_TIME_S:g}"
                )
            if t < prev:
                raise error(f"{at}[{i}]: time {t!r} is before the previous keyframe's {prev!r}")
            prev = t
            for a in angles:
                if not (_is_finite(a) and abs(a) <= MAX_MOTION_ANGLE_RAD):
                    raise error(
                        f"{at}[{i}]: angle {a!r} must be a finite number of radians within "
                        f"+-{MAX_MOTION_ANGLE_RAD:g}"
                    )
            if module is not None and len(angles) > len(module.axes):
                raise error(
                    f"{at}[{i}]: {len(angles)} angles, but module {module.module_id} "
                    f"({module.name or module.kind_name}) has {len(module.axes)} "
                    + ("axis" if len(module.axes) == 1 else "axes")
                )
            parsed.append([float(t), [float(a) for a in angles]])
        out[fw_key] = parsed
    return {"modules": out}
