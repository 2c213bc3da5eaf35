"""Device modules -> skeleton bones: which module turns which bones, about which axes.

A `Mapping` is built from a device `Topology`, a character `Skeleton` and optional overrides
(a TOML mapping file), once per topology: the live pipeline builds a new one on every
topology change and never patches an old one. Then, once per displayed frame,

    mapping.apply(angles (C,) radians, out_local_rotations (J, 4)) -> out_local_rotations

turns the device's channel angles into the local rotations of the bones it drives (the other
bones of `out` are left untouched, so they keep whatever they held: the rest pose, or the last
pose of a part that was unplugged).

Automatic correspondence (after Jacobson et al. 2014, "Tangible and modular input device for
character articulation", whose registration lets one device joint drive a chain of bones):

1. Both trees are reduced to branch points and the chains between them: the hub and every
   splitter with two or more populated ports on the device; the root and every joint with two
   or more children on the skeleton.
2. Starting at hub <-> first skeleton branch, the chains ("arms") leaving a branch point are
   paired by an assignment (Hungarian) over their rest geometry: the cosine between the
   directions (branch -> first joint, branch -> chain end) of the device arm in the device's
   zero pose and of the skeleton arm in the rest pose; then structure (a chain that ends in a
   branch prefers one that does, with as many arms); names (left/right, words such as
   "shoulder") only break ties. So arms plugged into other ports, or a device assembled in
   another order, still go left to left and up to up. Paired branch ends recurse.
3. Along a paired chain the device joint modules and the skeleton joints are registered by
   their normalised distance along the chain. With no more modules than bones, each module
   drives the bone that corresponds to its own joint (the joint at the nearest relative
   distance, matched one to one in chain order); leading bones the device lacks (a clavicle
   in front of the shoulder module) are left out, at rest, when the rest of the chain fits
   the device's proportions better. Only where the device genuinely has fewer modules than
   bones (one spine module for spine + chest) is a module's rotation distributed over its
   bone and the unmatched bones after it (equal shares of the rotation angle about the same
   axis, each expressed in its bone's frame; leaf bones, which move nothing downstream, take
   no share unless alone), so the composed rotation equals the module's rotation. With more
   modules than bones the modules are split into contiguous groups (dynamic programming) and
   the modules of one bone's group compose.
4. Axes: a module's rotation acts in its up-link port frame F (device zero pose, hub frame =
   character model space unless `[device] rotation_deg` says otherwise); a bone's delta acts in
   its rest world frame G. The remap is B = G^-1 F: delta = B R B^T (a signed permutation when
   both are axis aligned, e.g. `axes = ["x", "-z", "y"]`).

Per channel, before the rotation: angle' = clip(sign * gain * angle + offset, limits).

Mapping file (TOML), every key optional; joints are named by module id (`"0x0000A001"` or
decimal) or by assembly name when the names are known:

    [device]
    rotation_deg = [0, 0, 0]        # the hub's orientation in character space (XYZ Euler)

    [joints.l_elbow]
    target = "l_forearm"            # or: chain = ["spine", "chest"], weights = [0.5, 0.5]
    axes = ["x", "-z", "y"]         # device X, Y, Z -> these bone axes
    sign = -1                       # or one per module axis: [1, -1, 1]
    offset_deg = 5                  # scalar or per axis
    gain = 1.0                      # scalar or per axis
    limits_deg = [-10, 150]         # [lo, hi] or one pair per axis
    enabled = true                  # false: this module drives nothing

Every number must be finite (TOML's nan and inf are refused): degrees within +-360, gain within
+-100 (MAX_GAIN), weights 0..1e6 and not all zero.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping as MappingABC
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from scipy.optimize import linear_sum_assignment

from rig.errors import ConfigError
from rig.fileio import finite_float, parse_toml, read_text
from rig.skeleton import Skeleton
from rig.transforms import (
    quat_from_euler,
    quat_mul,
    quat_rotate,
    quat_to_matrix,
)

__all__ = [
    "JointMapping",
    "Mapping",
    "MappingOverrides",
    "JointOverride",
    "load_mapping_file",
    "check_overrides",
    "parse_mapping_text",
    "module_key",
]

# module kinds (PROTOCOL.md section 5)
HUB, TWIST, BEND, TWIST_BEND_TWIST, TWIST_UNIVERSAL_TWIST, SPLITTER, TERMINAL, EXTENSION = range(8)

_AXIS_NAMES = ("x", "y", "z")
_SIDE_LEFT = {"l", "left", "lft"}
_SIDE_RIGHT = {"r", "right", "rgt"}


def module_key(module_id: int) -> str:
    """The canonical text key of a module id: "0x" and 8 hex digits."""
    return f"0x{int(module_id):08X}"


# ----------------------------------------------------------------------------- overrides


@dataclass(frozen=True)
class JointOverride:
    """One `[joints.KEY]` table of a mapping file (angles already in radians)."""

    key: str
    bones: tuple[str, ...] | None = None  # target (one) or chain (several)
    weights: tuple[float, ...] | None = None
    axes: np.ndarray | None = None  # (3, 3) signed permutation: column i = bone axis of device i
    sign: tuple[float, ...] | None = None  # one value or one per module axis
    offset: tuple[float, ...] | None = None
    gain: tuple[float, ...] | None = None
    limits: tuple[tuple[float, float], ...] | None = None
    enabled: bool = True
    line: int | None = None  # line of the table header in the file


@dataclass(frozen=True)
class MappingOverrides:
    """A parsed, validated mapping file. `source` is the file (for error messages)."""

    joints: tuple[JointOverride, ...] = ()
    device_rotation: np.ndarray | None = None  # (4,) quaternion: hub frame -> model space
    source: str = "<mapping>"
    text: str = ""

    def where(self, override: JointOverride, key: str | None = None) -> str:
        """ "file:line (joints.KEY.key)" for messages."""
        line = override.line
        if key is not None and override.line is not None:
            found = _find_key_line(self.text, override.line, key)
            line = found or line
        at = f"{self.source}:{line}" if line else self.source
        path = f"joints.{override.key}" + (f".{key}" if key else "")
        return f"{at} ({path})"


def check_overrides(overrides: MappingOverrides, skeleton: Skeleton) -> None:
    """The checks of a mapping file that need only the skeleton (bone names, chains), so a
    bad file is reported when it is loaded rather than at the first topology."""
    for o in overrides.joints:
        if o.bones is None:
            continue
        key = "chain" if len(o.bones) > 1 else "target"
        for b in o.bones:
            if b not in skeleton.names:
                raise ConfigError(
                    f"{overrides.where(o, key)}: the character has no bone {b!r}; bones: "
                    f"{', '.join(skeleton.names)}"
                )
        idx = [skeleton.names.index(b) for b in o.bones]
        for x, y in zip(idx, idx[1:], strict=False):
            if int(skeleton.parents[y]) != x:
                raise ConfigError(
                    f"{overrides.where(o, 'chain')}: {skeleton.names[y]!r} is not a child of "
                    f"{skeleton.names[x]!r}; a chain lists bones parent first, each the child of "
                    "the one before"
                )


def load_mapping_file(path: str | Path) -> MappingOverrides:
    """Parse and validate a mapping TOML file (ConfigError naming the file, line and key)."""
    return parse_mapping_text(read_text(path, "mapping file"), str(path))


def parse_mapping_text(text: str, source: str = "<mapping>") -> MappingOverrides:
    """Parse mapping TOML `text`; `source` names it in errors."""
    data = parse_toml(text, source)  # also refuses nesting too deep for the parser
    unknown = sorted(set(data) - {"device", "joints"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown top-level key(s) {unknown}; expected [device] and [joints.NAME] "
            "tables"
        )
    device_rotation = None
    device = data.get("device", {})
    if not isinstance(device, dict):
        raise ConfigError(f"{source}: [device] must be a table, not {device!r}")
    for k, v in device.items():
        if k != "rotation_deg":
            raise ConfigError(f"{source}: [device] has unknown key {k!r} (known: rotation_deg)")
        if not (_is_num_list(v) and len(v) == 3):
            raise ConfigError(
                f"{source}: device.rotation_deg must be 3 numbers (XYZ Euler degrees), got {v!r}"
            )
        # TOML has nan and inf literals: a non-finite angle would poison every bone rotation
        deg = [finite_float(x, f"{source}: device.rotation_deg", low=-360, high=360) for x in v]
        device_rotation = quat_from_euler(np.radians(np.array(deg, dtype=np.float64)), "XYZ")
    joints_table = data.get("joints", {})
    if not isinstance(joints_table, dict):
        raise ConfigError(f"{source}: 'joints' must be a table of [joints.NAME] tables")
    joints = []
    for key, table in joints_table.items():
        line = _find_table_line(text, key)
        if not isinstance(table, dict):
            raise ConfigError(
                f"{source}:{line or '?'}: joints.{key} must be a table, not {table!r}"
            )
        joints.append(_parse_joint(key, table, source, text, line))
    return MappingOverrides(tuple(joints), device_rotation, source, text)


# Bounds of the numbers in a mapping file beyond the finite check: no real armature needs more,
# and a value past them is a typo (a gain of 1e300 would overflow the per-frame math).
MAX_GAIN = 100.0
MAX_WEIGHT = 1e6

_JOINT_KEYS = {
    "target", "chain", "weights", "axes", "sign", "offset_deg", "gain", "limits_deg", "enabled",
}  # fmt: skip


def _parse_joint(key: str, t: dict, source: str, text: str, line: int | None) -> JointOverride:
    def where(k: str | None) -> str:
        ln = _find_key_line(text, line, k) if (k and line) else line
        at = f"{source}:{ln}" if ln else source
        return f"{at}: joints.{key}{'.' + k if k else ''}"

    def fail(k: str | None, what: str) -> ConfigError:
        return ConfigError(f"{where(k)}: {what}")

    def finite(k: str, values: Any, low: float, high: float) -> tuple[float, ...]:
        # TOML has nan and inf literals; they would reach the per-frame math unnoticed
        return tuple(finite_float(x, where(k), low=low, high=high) for x in values)

    unknown = sorted(set(t) - _JOINT_KEYS)
    if unknown:
        return_err = fail(unknown[0], f"unknown key; known keys: {', '.join(sorted(_JOINT_KEYS))}")
        raise return_err
    bones = None
    if "target" in t and "chain" in t:
        raise fail("chain", "give either target or chain, not both")
    if "target" in t:
        if not isinstance(t["target"], str) or not t["target"]:
            raise fail("target", f"must be a bone name (a string), got {t['target']!r}")
        bones = (t["target"],)
    if "chain" in t:
        c = t["chain"]
        if not (isinstance(c, list) and c and all(isinstance(b, str) for b in c)):
            raise fail("chain", f"must be a non-empty list of bone names, got {c!r}")
        if len(set(c)) != len(c):
            raise fail("chain", "lists a bone twice")
        bones = tuple(c)
    weights = None
    if "weights" in t:
        w = t["weights"]
        if bones is None:
            raise fail("weights", "needs a chain (or target) in the same table")
        if not (_is_num_list(w) and len(w) == len(bones)):
            raise fail("weights", f"must be {len(bones)} numbers (one per bone), got {w!r}")
        weights = finite("weights", w, 0.0, MAX_WEIGHT)
        if sum(weights) <= 0:
            raise fail("weights", f"must be >= 0 and not all zero, got {w!r}")
    axes = None
    if "axes" in t:
        axes = _parse_axes(t["axes"], lambda what: fail("axes", what))
    sign = _scalar_or_list(t, "sign", fail)
    if sign is not None and any(s not in (1.0, -1.0) for s in sign):
        raise fail("sign", f"must be 1 or -1 (or a list of them), got {t['sign']!r}")
    offset = _scalar_or_list(t, "offset_deg", fail)
    if offset is not None:
        offset = tuple(math.radians(x) for x in finite("offset_deg", offset, -360.0, 360.0))
    gain = _scalar_or_list(t, "gain", fail)
    if gain is not None:
        gain = finite("gain", gain, -MAX_GAIN, MAX_GAIN)
    limits = None
    if "limits_deg" in t:
        v = t["limits_deg"]
        pairs = [v] if _is_num_list(v) else v
        shape_ok = (
            isinstance(pairs, list)
            and pairs
            and all(_is_num_list(p) and len(p) == 2 for p in pairs)
        )
        # finite first: nan compares false both ways and would be reported as lo >= hi
        if shape_ok:
            pairs = [finite("limits_deg", p, -360.0, 360.0) for p in pairs]
        if not (shape_ok and all(p[0] < p[1] for p in pairs)):
            raise fail(
                "limits_deg", f"must be [lo, hi] (lo < hi, degrees) or a list of them, got {v!r}"
            )
        limits = tuple((math.radians(p[0]), math.radians(p[1])) for p in pairs)
    enabled = t.get("enabled", True)
    if not isinstance(enabled, bool):
        raise fail("enabled", f"must be true or false, got {enabled!r}")
    return JointOverride(key, bones, weights, axes, sign, offset, gain, limits, enabled, line)


def _parse_axes(v: Any, fail) -> np.ndarray:
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(a, str) for a in v)):
        raise fail(f'must be 3 strings such as ["x", "-z", "y"], got {v!r}')
    m = np.zeros((3, 3))
    used = set()
    for i, a in enumerate(v):
        s = a.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s not in _AXIS_NAMES:
            raise fail(f"{a!r} is not an axis (use x, y, z, -x, -y or -z)")
        k = _AXIS_NAMES.index(s)
        if k in used:
            raise fail(f"uses the {s} axis twice; each bone axis must appear once")
        used.add(k)
        m[k, i] = sign
    return m


def _scalar_or_list(t: dict, k: str, fail) -> tuple[float, ...] | None:
    if k not in t:
        return None
    v = t[k]
    if isinstance(v, bool):
        raise fail(k, f"must be a number or a list of numbers, got {v!r}")
    if isinstance(v, int | float):
        return (float(v),)
    if _is_num_list(v) and 1 <= len(v) <= 4:
        return tuple(float(x) for x in v)
    raise fail(k, f"must be a number or a list of 1 to 4 numbers (one per axis), got {v!r}")


def _is_num_list(v: Any) -> bool:
    return isinstance(v, list) and all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in v
    )


def _find_table_line(text: str, key: str) -> int | None:
    pat = re.compile(r"^\s*\[\s*joints\s*\.\s*[\"']?" + re.escape(key) + r"[\"']?\s*\]")
    for i, ln in enumerate(text.splitlines(), 1):
        if pat.match(ln):
            return i
    return None


def _find_key_line(text: str, start: int | None, key: str | None) -> int | None:
    if start is None or key is None:
        return None
    lines = text.splitlines()
    pat = re.compile(r"^\s*" + re.escape(key) + r"\s*=")
    for i in range(start, len(lines)):
        if lines[i].lstrip().startswith("["):
            break
        if pat.match(lines[i]):
            return i + 1
    return None


# ----------------------------------------------------------------------------- the mapping


@dataclass(frozen=True, eq=False)
class JointMapping:
    """What one device joint module drives.

    bones      skeleton joint names, upstream first (one for a target, several for a chain)
    weights    share of the module's rotation each bone takes (sum 1 unless limited by a file)
    basis      (3, 3) remap from the module's frame to the first bone's frame (delta = B R B^T)
    axes       the remap as axis names (e.g. ("x", "-z", "y")) when it is a signed permutation
    sign, gain, offset (A,) per module axis (offset radians); limits (A, 2) radians (+-inf if none)
    source     "auto" or "file" (an override changed it)
    """

    module_id: int
    module_index: int
    name: str | None
    bones: tuple[str, ...]
    weights: tuple[float, ...]
    basis: np.ndarray
    axes: tuple[str, str, str] | None
    sign: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    limits: np.ndarray
    source: str = "auto"

    def describe(self) -> str:
        who = self.name or module_key(self.module_id)
        if len(self.bones) == 1:
            target = self.bones[0]
        else:
            target = "chain " + "+".join(
                f"{b}({w:.2f})" for b, w in zip(self.bones, self.weights, strict=True)
            )
        axes = "[" + ", ".join(self.axes) + "]" if self.axes else "(oblique)"
        return f"{who} ({module_key(self.module_id)}) -> {target}  axes {axes}  [{self.source}]"


@dataclass(eq=False)
class _DevNode:
    module: Any
    children: list[int] = field(default_factory=list)  # module indices ordered by port
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    frame: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    has_joints: bool = False


@dataclass(eq=False)
class _Arm:
    nodes: list[int]  # device module indices (device) or joint indices (skeleton), in order
    pivots: np.ndarray  # (n, 3) positions of the driven items
    items: list[int]  # the joint modules (device) / joints (skeleton) of the chain
    end: int | None  # branch node at the end, or None for a leaf arm
    end_position: np.ndarray
    n_branches: int  # arms leaving the end branch
    names: list[str]
    first_dir: np.ndarray
    end_dir: np.ndarray


class Mapping:
    """Device channels -> skeleton local rotations for one topology; read-only once built.

    joints          tuple[JointMapping] in module index order (the modules that drive bones)
    unmapped_modules  ids of joint modules that drive nothing
    driven_bones    (J,) bool: bones `apply` writes
    warnings        tuple[str] (e.g. an override naming a module that is not plugged in)

    previous        the mapping of the topology before (optional): if the new topology is
                    that one with modules unplugged (the rest unchanged), the remaining
                    modules keep their bones and the bones of the unplugged ones are no
                    longer driven (the live pipeline holds them); any other change
                    (modules added or moved) registers afresh.
    """

    def __init__(
        self,
        topology: Any,
        skeleton: Skeleton,
        overrides: MappingOverrides | None = None,
        module_names: MappingABC[int, str] | None = None,
        previous: Mapping | None = None,
    ) -> None:
        self.topology = topology
        self.skeleton = skeleton
        self.overrides = overrides
        self.module_names = dict(module_names or {})
        self.generation = int(getattr(topology, "generation", 0))
        self.channel_count = int(topology.channel_count)
        self._warnings: list[str] = []
        dev = _device_tree(topology, overrides.device_rotation if overrides else None)
        rest_pos, rest_rot = _skeleton_rest_world(skeleton)
        self._rest_pos, self._rest_rot = rest_pos, rest_rot
        survivors = _survivors(previous, topology) if previous is not None else None
        if survivors is not None and previous.overrides is overrides:
            # modules were unplugged and nothing else changed: the rest of the puppet keeps
            # its registration (re-registering would stretch a shortened arm over the
            # bones its lost modules drove; those bones are held instead)
            joints = [replace(m, module_index=survivors[m.module_id]) for m in previous.joints
                      if m.module_id in survivors]  # fmt: skip
            self._warnings.extend(previous.warnings)
        else:
            groups = _auto_correspondence(dev, skeleton, rest_pos, self.module_names)
            joints = self._build_joints(dev, groups)
            if overrides is not None:
                joints = self._apply_overrides(dev, joints, overrides)
        self.joints: tuple[JointMapping, ...] = tuple(sorted(joints, key=lambda m: m.module_index))
        mapped = {m.module_id for m in self.joints}
        self.unmapped_modules: tuple[int, ...] = tuple(
            int(n.module.module_id)
            for n in dev
            if len(n.module.axes) > 0 and int(n.module.module_id) not in mapped
        )
        self.warnings = tuple(self._warnings)
        self._compile(dev)

    # -- building ---------------------------------------------------------------------------

    def _name_of(self, module: Any) -> str | None:
        return self.module_names.get(int(module.module_id))

    def _basis(self, dev: list[_DevNode], mi: int, bone: int) -> np.ndarray:
        """B = G^-1 F (3, 3): module `mi`'s port frame -> `bone`'s rest world frame."""
        g = quat_to_matrix(self._rest_rot[bone])
        f = quat_to_matrix(dev[mi].frame)
        return g.T @ f

    def _build_joints(
        self, dev: list[_DevNode], groups: list[tuple[list[int], list[int]]]
    ) -> list[JointMapping]:
        sk = self.skeleton
        has_children = np.zeros(sk.num_joints, dtype=bool)
        has_children[sk.parents[sk.parents >= 0]] = True
        out = []
        for modules, bones in groups:
            if len(modules) == 1:
                # one module drives a chain: equal shares over the bones that move something
                movers = [b for b in bones if has_children[b]] or bones
                w = [1.0 / len(movers) if b in movers else 0.0 for b in bones]
                out.append(self._joint(dev, modules[0], bones, w, "auto"))
            else:
                # several modules, one bone: each module's full rotation, composed in order
                for mi in modules:
                    out.append(self._joint(dev, mi, bones, [1.0], "auto"))
        return out

    def _joint(
        self,
        dev: list[_DevNode],
        mi: int,
        bones: list[int],
        weights: list[float],
        source: str,
        basis: np.ndarray | None = None,
    ) -> JointMapping:
        module = dev[mi].module
        a = len(module.axes)
        if basis is None:
            basis = self._basis(dev, mi, bones[0])
        basis.setflags(write=False)
        limits = np.tile([-np.inf, np.inf], (a, 1))
        return JointMapping(
            module_id=int(module.module_id),
            module_index=mi,
            name=self._name_of(module),
            bones=tuple(self.skeleton.names[b] for b in bones),
            weights=tuple(float(x) for x in weights),
            basis=basis,
            axes=_axes_names(basis),
            sign=np.ones(a),
            gain=np.ones(a),
            offset=np.zeros(a),
            limits=limits,
            source=source,
        )

    def _apply_overrides(
        self, dev: list[_DevNode], joints: list[JointMapping], ov: MappingOverrides
    ) -> list[JointMapping]:
        sk = self.skeleton
        by_key: dict[str, int] = {}
        for i, n in enumerate(dev):
            if len(n.module.axes) == 0:
                continue
            mid = int(n.module.module_id)
            by_key[module_key(mid)] = i
            by_key[str(mid)] = i
            name = self._name_of(n.module)
            if name:
                by_key[name] = i
        by_module = {m.module_index: [m] for m in joints}
        for m in joints:
            by_module.setdefault(m.module_index, [])
            if m not in by_module[m.module_index]:
                by_module[m.module_index].append(m)
        for o in ov.joints:
            k = o.key
            if k.lower().startswith("0x"):
                try:
                    k = module_key(int(k, 16))
                except ValueError:
                    raise ConfigError(
                        f"{ov.where(o)}: {o.key!r} is not a hexadecimal module id"
                    ) from None
            mi = by_key.get(k)
            if mi is None:
                hint = ""
                if not k.lower().startswith("0x") and not k.isdigit():
                    known = sorted({n for n in self.module_names.values() if n})
                    hint = (
                        f" (module names: {', '.join(known)})"
                        if known
                        else " (this device does not name its modules: use the module id, "
                        'e.g. "0x0000006F"; `rig monitor` lists them)'
                    )
                self._warnings.append(
                    f"{ov.where(o)}: no joint module {o.key!r} is plugged in; override unused{hint}"
                )
                continue
            module = dev[mi].module
            a = len(module.axes)
            if not o.enabled:
                by_module[mi] = []
                continue
            current = by_module.get(mi, [])
            if o.bones is not None:
                bones = []
                for b in o.bones:
                    if b not in sk.names:
                        raise ConfigError(
                            f"{ov.where(o, 'chain' if len(o.bones) > 1 else 'target')}: the "
                            f"character has no bone {b!r}; bones: {', '.join(sk.names)}"
                        )
                    bones.append(sk.names.index(b))
                for x, y in zip(bones, bones[1:], strict=False):
                    if int(sk.parents[y]) != x:
                        raise ConfigError(
                            f"{ov.where(o, 'chain')}: {sk.names[y]!r} is not a child of "
                            f"{sk.names[x]!r}; a chain lists bones parent first, each the child "
                            "of the one before"
                        )
                weights = list(o.weights) if o.weights else [1.0 / len(bones)] * len(bones)
                total = sum(weights)
                weights = [w / total for w in weights]
                # the bones now belong to this module only
                taken = set(o.bones)
                for other, lst in by_module.items():
                    if other != mi:
                        by_module[other] = [m for m in lst if not taken.intersection(m.bones)]
                base = self._joint(dev, mi, bones, weights, "file")
            elif current:
                base = current[0]
            else:
                raise ConfigError(
                    f"{ov.where(o)}: module {o.key!r} drives no bone automatically; give "
                    'target = "BONE" or chain = [...]'
                )
            basis = base.basis
            if o.axes is not None:
                basis = o.axes.copy()

            def per_axis(values, default, what, a=a, o=o):
                if values is None:
                    return default
                if len(values) == 1:
                    return np.full(a, values[0])
                if len(values) != a:
                    raise ConfigError(
                        f"{ov.where(o, what)}: module {o.key!r} has {a} axes but {len(values)} "
                        "values are given (give one value or one per axis)"
                    )
                return np.array(values, dtype=np.float64)

            limits = base.limits
            if o.limits is not None:
                if len(o.limits) == 1:
                    limits = np.tile(o.limits[0], (a, 1))
                elif len(o.limits) == a:
                    limits = np.array(o.limits, dtype=np.float64)
                else:
                    raise ConfigError(
                        f"{ov.where(o, 'limits_deg')}: module {o.key!r} has {a} axes but "
                        f"{len(o.limits)} limit pairs are given"
                    )
            basis.setflags(write=False)
            new = JointMapping(
                module_id=base.module_id,
                module_index=mi,
                name=base.name,
                bones=base.bones,
                weights=base.weights,
                basis=basis,
                axes=_axes_names(basis),
                sign=per_axis(o.sign, base.sign, "sign"),
                gain=per_axis(o.gain, base.gain, "gain"),
                offset=per_axis(o.offset, base.offset, "offset_deg"),
                limits=limits,
                source="file",
            )
            by_module[mi] = [new]
        return [m for lst in by_module.values() for m in lst]

    def _compile(self, dev: list[_DevNode]) -> None:
        """Index arrays and per-entry matrices for `apply` (built once, read-only)."""
        sk = self.skeleton
        c = self.channel_count
        axis_vec = np.zeros((c, 3))
        sign_gain = np.zeros(c)  # channels no module maps stay at angle 0
        offset = np.zeros(c)
        lo = np.full(c, -np.inf)
        hi = np.full(c, np.inf)
        slots = np.full((max(len(self.joints), 1), 4), c, dtype=np.intp)  # c = identity row
        for k, m in enumerate(self.joints):
            module = dev[m.module_index].module
            first = int(module.channel_offset)
            for i, ax in enumerate(module.axes):
                ch = first + i
                axis_vec[ch, int(ax.axis)] = 1.0
                sign_gain[ch] = m.sign[i] * m.gain[i]
                offset[ch] = m.offset[i]
                lo[ch], hi[ch] = m.limits[i]
                slots[k, i] = ch
        # entries: (module slot k, bone, matrix P = w * det(B) * G_b^-1 G_b0 B)
        entry_joint: list[int] = []
        entry_bone: list[int] = []
        entry_mat: list[np.ndarray] = []
        for k, m in enumerate(self.joints):
            b0 = sk.names.index(m.bones[0])
            g0 = quat_to_matrix(self._rest_rot[b0])
            basis = m.basis * np.sign(np.linalg.det(m.basis))  # a mirror remap is a rotation
            for name, w in zip(m.bones, m.weights, strict=True):
                b = sk.names.index(name)
                gb = quat_to_matrix(self._rest_rot[b])
                entry_joint.append(k)
                entry_bone.append(b)
                entry_mat.append(w * (gb.T @ g0 @ basis))
        bones = sorted(set(entry_bone))
        per_bone = {b: [e for e, eb in enumerate(entry_bone) if eb == b] for b in bones}
        depth = max((len(v) for v in per_bone.values()), default=1)
        e_count = len(entry_bone)
        bone_slots = np.full((len(bones), depth), e_count, dtype=np.intp)
        for r, b in enumerate(bones):
            # compose upstream modules first (module index order)
            es = sorted(per_bone[b], key=lambda e: self.joints[entry_joint[e]].module_index)
            bone_slots[r, : len(es)] = es
        self._axis_vec = _ro(axis_vec)
        self._sign_gain = _ro(sign_gain)
        self._offset = _ro(offset)
        self._lo = _ro(lo)
        self._hi = _ro(hi)
        self._slots = _ro(slots[: len(self.joints)])
        self._entry_joint = _ro(np.array(entry_joint, dtype=np.intp))
        self._entry_mat = _ro(np.array(entry_mat).reshape(-1, 3, 3))
        self._bone_slots = _ro(bone_slots)
        self._bones = _ro(np.array(bones, dtype=np.intp))
        self._bone_rest = _ro(np.array(sk.rest_rotations[bones]).reshape(-1, 4))
        driven = np.zeros(sk.num_joints, dtype=bool)
        driven[bones] = True
        self.driven_bones = _ro(driven)
        # scratch buffers (apply is called from one thread: the live pipeline's)
        self._theta = np.zeros(c)
        self._q_channel = np.zeros((c + 1, 4))
        self._q_channel[c, 3] = 1.0
        self._q_entry = np.zeros((e_count + 1, 4))
        self._q_entry[e_count, 3] = 1.0

    # -- per frame --------------------------------------------------------------------------

    def mapped_angles(self, angles: np.ndarray) -> np.ndarray:
        """Channel angles after sign, gain, offset and limits (C,) radians (a new array)."""
        a = np.asarray(angles, dtype=np.float64) * self._sign_gain + self._offset
        return np.clip(a, self._lo, self._hi)

    def apply(self, angles: np.ndarray, out_local_rotations: np.ndarray) -> np.ndarray:
        """Write the driven bones' local rotations for channel `angles` (C,) radians into
        `out_local_rotations` (J, 4) (others untouched) and return it."""
        if angles.shape != (self.channel_count,):
            raise ValueError(
                f"mapping: expected ({self.channel_count},) angles for topology generation "
                f"{self.generation}, got {angles.shape}"
            )
        if len(self._bones) == 0:
            return out_local_rotations
        c = self.channel_count
        theta = self._theta
        np.multiply(angles, self._sign_gain, out=theta)
        theta += self._offset
        np.clip(theta, self._lo, self._hi, out=theta)
        theta *= 0.5
        qc = self._q_channel
        np.multiply(self._axis_vec, np.sin(theta)[:, None], out=qc[:c, :3])
        np.cos(theta, out=qc[:c, 3])
        # module rotation = product of its axes' rotations in axis order
        s = self._slots
        q = qc[s[:, 0]]
        for i in range(1, s.shape[1]):
            q = _qmul(q, qc[s[:, i]])
        # per entry: rotation vector of the module, scaled by the share, in the bone's frame
        rv = _rotation_vector(q)[self._entry_joint]
        rv = np.einsum("eij,ej->ei", self._entry_mat, rv)
        _quat_from_rv(rv, out=self._q_entry[:-1])
        bs = self._bone_slots
        qe = self._q_entry
        qb = qe[bs[:, 0]]
        for i in range(1, bs.shape[1]):
            qb = _qmul(qb, qe[bs[:, i]])
        out_local_rotations[self._bones] = _qmul(self._bone_rest, qb)
        return out_local_rotations

    def describe(self) -> list[str]:
        """One line per driven module, then unmapped modules and undriven bones."""
        lines = [m.describe() for m in self.joints]
        for mid in self.unmapped_modules:
            name = self.module_names.get(mid)
            lines.append(f"{name or module_key(mid)} ({module_key(mid)}) -> (nothing)")
        rest = [n for n, d in zip(self.skeleton.names, self.driven_bones, strict=True) if not d]
        if rest:
            lines.append("bones at rest: " + ", ".join(rest))
        return lines

    def joint_for_bone(self, bone: str) -> JointMapping | None:
        for m in self.joints:
            if bone in m.bones:
                return m
        return None

    def to_toml(self) -> str:
        """This mapping as a mapping file (a starting point for hand edits). Written with
        tomli-w, so any bone or module name (quotes, backslashes, dots) reads back."""
        joints: dict[str, dict[str, Any]] = {}
        for m in self.joints:
            entry: dict[str, Any] = {}
            if len(m.bones) == 1:
                entry["target"] = m.bones[0]
            else:
                entry["chain"] = list(m.bones)
                entry["weights"] = [float(f"{w:.4g}") for w in m.weights]
            if m.axes:
                entry["axes"] = list(m.axes)
            joints[m.name or module_key(m.module_id)] = entry
        header = "# Tangible Rig mapping (generated); edit and pass with --mapping\n\n"
        return header + tomli_w.dumps({"joints": joints})


def _survivors(previous: Mapping, topology: Any) -> dict[int, int] | None:
    """module id -> new module index if `topology` is `previous.topology` with modules
    removed (each remaining module unchanged and plugged into the same port of the same
    parent), else None (modules were added or moved: register afresh)."""
    old = {int(m.module_id): m for m in previous.topology.modules}
    out: dict[int, int] = {}
    for i, m in enumerate(topology.modules):
        o = old.get(int(m.module_id))
        if o is None:
            return None
        if (
            int(o.kind) != int(m.kind)
            or int(o.parent_id) != int(m.parent_id)
            or (i > 0 and int(o.parent_port) != int(m.parent_port))
            or len(o.axes) != len(m.axes)
            or [(tuple(p.rotation), tuple(p.offset)) for p in o.ports]
            != [(tuple(p.rotation), tuple(p.offset)) for p in m.ports]
        ):
            return None
        out[int(m.module_id)] = i
    return out


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _hamilton_tensor() -> np.ndarray:
    """(4, 16): row i = the (4, 4) matrix M_i with (a after b)_k = sum_ij a_i b_j M_i[j, k]."""
    t = np.zeros((4, 4, 4))
    x, y, z, w = range(4)
    for (i, j), (k, sign) in {
        (w, x): (x, 1), (x, w): (x, 1), (y, z): (x, 1), (z, y): (x, -1),
        (w, y): (y, 1), (x, z): (y, -1), (y, w): (y, 1), (z, x): (y, 1),
        (w, z): (z, 1), (x, y): (z, 1), (y, x): (z, -1), (z, w): (z, 1),
        (w, w): (w, 1), (x, x): (w, -1), (y, y): (w, -1), (z, z): (w, -1),
    }.items():  # fmt: skip
        t[i, j, k] = sign
    return t.reshape(4, 16)


_HAMILTON = _hamilton_tensor()


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (N, 4) arrays (a after b), without the dtype checks of quat_mul.
    Two matmuls with a constant tensor rather than ~20 small ufunc calls: this runs several
    times per displayed frame, where each numpy call's overhead is most of its cost."""
    m = (a @ _HAMILTON).reshape(-1, 4, 4)
    return (b[:, None, :] @ m)[:, 0]


def _rotation_vector(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions -> (N, 3) axis * angle, angle in [0, pi]."""
    w = q[:, 3]
    flip = np.where(w < 0, -1.0, 1.0)
    v = q[:, :3] * flip[:, None]
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    angle = 2.0 * np.arctan2(s, w * flip)
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return v * scale[:, None]


def _quat_from_rv(rv: np.ndarray, out: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 4) unit quaternions written into `out`."""
    a = np.sqrt(np.einsum("ij,ij->i", rv, rv))
    half = 0.5 * a
    scale = np.where(a > 1e-12, np.sin(half) / np.maximum(a, 1e-300), 0.5)
    np.multiply(rv, scale[:, None], out=out[:, :3])
    np.cos(half, out=out[:, 3])
    return out


def _axes_names(basis: np.ndarray) -> tuple[str, str, str] | None:
    """Column i of a signed permutation = the bone axis of device axis i, as names."""
    r = np.round(basis)
    if not np.allclose(basis, r, atol=1e-3) or not np.allclose(np.abs(r).sum(axis=0), 1):
        return None
    if not np.allclose(np.abs(r).sum(axis=1), 1):
        return None
    out = []
    for i in range(3):
        k = int(np.argmax(np.abs(r[:, i])))
        out.append(("-" if r[k, i] < 0 else "") + _AXIS_NAMES[k])
    return tuple(out)  # type: ignore[return-value]


# ----------------------------------------------------------------------------- geometry


def _device_tree(topology: Any, hub_rotation: np.ndarray | None) -> list[_DevNode]:
    """Modules in index order with children, and their zero-pose position/rotation in model
    space (`frame` = the up-link port frame the module's joint rotation acts in)."""
    modules = list(topology.modules)
    nodes = [_DevNode(m) for m in modules]
    index_of = {int(m.module_id): i for i, m in enumerate(modules)}
    for i, m in enumerate(modules):
        pid = int(m.parent_id)
        if i == 0 or pid == 0 or pid not in index_of:
            continue
        nodes[index_of[pid]].children.append(i)
    for n in nodes:
        n.children.sort(key=lambda c: int(modules[c].parent_port))
    root_rot = np.array([0.0, 0.0, 0.0, 1.0]) if hub_rotation is None else np.asarray(hub_rotation)
    nodes[0].rotation = root_rot
    nodes[0].frame = root_rot
    # modules arrive in depth-first pre-order, so a parent is always placed before its child
    for i, m in enumerate(modules):
        for c in nodes[i].children:
            port_no = int(modules[c].parent_port)
            ports = list(m.ports)
            if 0 <= port_no < len(ports):
                port = ports[port_no]
                prot = np.asarray(port.rotation, dtype=np.float64)
                prot = prot / np.linalg.norm(prot)
                poff = np.asarray(port.offset, dtype=np.float64)
            else:
                prot, poff = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
            nodes[c].position = nodes[i].position + quat_rotate(nodes[i].rotation, poff)
            nodes[c].frame = quat_mul(nodes[i].rotation, prot)
            nodes[c].rotation = nodes[c].frame  # zero pose: joint rotation = identity
    for i in range(len(nodes) - 1, -1, -1):
        n = nodes[i]
        n.has_joints = len(n.module.axes) > 0 or any(nodes[c].has_joints for c in n.children)
    return nodes


def _skeleton_rest_world(sk: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Rest world positions (J, 3) and rotations (J, 4) (scales ignored for directions)."""
    j = sk.num_joints
    pos = np.zeros((j, 3))
    rot = np.zeros((j, 4))
    for i in range(j):
        p = int(sk.parents[i])
        if p < 0:
            pos[i] = sk.rest_translations[i]
            rot[i] = sk.rest_rotations[i]
        else:
            pos[i] = pos[p] + quat_rotate(rot[p], sk.rest_translations[i] * sk.rest_scales[p])
            rot[i] = quat_mul(rot[p], sk.rest_rotations[i])
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    return pos, rot


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else fallback


def _tokens(name: str) -> set[str]:
    return {t for t in re.split(r"[^a-z]+", re.sub(r"([a-z])([A-Z])", r"\1_\2", name).lower()) if t}


def _side(names: list[str]) -> int:
    """+1 left, -1 right, 0 unknown, from name tokens ("l_hip", "LeftArm", "arm.R")."""
    s = 0
    for n in names:
        t = _tokens(n)
        if t & _SIDE_LEFT:
            s += 1
        if t & _SIDE_RIGHT:
            s -= 1
    return int(np.sign(s))


def _device_arms(dev: list[_DevNode], start: int, names: MappingABC[int, str]) -> list[_Arm]:
    """The chains leaving branch node `start`, each up to the next branch or its end."""
    arms = []
    origin = dev[start].position
    for c in dev[start].children:
        if not dev[c].has_joints:
            continue
        path = [c]
        node = c
        while True:
            kids = [k for k in dev[node].children if dev[k].has_joints]
            if len(kids) == 1:
                node = kids[0]
                path.append(node)
                continue
            break
        end = node if len(kids) >= 2 else None
        items = [i for i in path if len(dev[i].module.axes) > 0]
        if end is not None and end in items:
            items.remove(end)  # a branch that is also a joint: handled by the next level
        pivots = np.array([dev[i].position for i in items]).reshape(-1, 3)
        if end is not None:
            end_pos = dev[end].position
        else:
            last = dev[path[-1]]
            ports = list(last.module.ports)
            tip = np.asarray(ports[0].offset, dtype=np.float64) if ports else np.zeros(3)
            end_pos = last.position + quat_rotate(last.rotation, tip)
        port_dir = quat_rotate(dev[c].frame, np.array([0.0, 1.0, 0.0]))
        first_pos = pivots[0] if len(pivots) else end_pos
        first_dir = _unit(first_pos - origin, port_dir)
        end_dir = _unit(end_pos - origin, first_dir)
        arm_names = [
            names[int(dev[i].module.module_id)]
            for i in path
            if int(dev[i].module.module_id) in names
        ]
        arms.append(
            _Arm(path, pivots, items, end, end_pos, len(kids) if end is not None else 0,
                 arm_names, first_dir, end_dir)
        )  # fmt: skip
    return arms


def _skeleton_arms(
    sk: Skeleton, children: list[list[int]], start: int, pos: np.ndarray
) -> list[_Arm]:
    arms = []
    origin = pos[start]
    for c in children[start]:
        path = [c]
        node = c
        while len(children[node]) == 1:
            node = children[node][0]
            path.append(node)
        end = node if len(children[node]) >= 2 else None
        # the end branch joint belongs to this chain: its rotation moves all its arms at once
        items = list(path)
        pivots = pos[items]
        end_pos = pos[node]
        first_dir = _unit(pos[c] - origin, _unit(end_pos - origin, np.array([0.0, 1.0, 0.0])))
        if np.linalg.norm(pos[c] - origin) < 1e-6 and len(path) > 1:
            first_dir = _unit(pos[path[1]] - origin, first_dir)
        end_dir = _unit(end_pos - origin, first_dir)
        arms.append(
            _Arm(path, pivots, items, end, end_pos, len(children[node]) if end is not None else 0,
                 [sk.names[i] for i in path], first_dir, end_dir)
        )  # fmt: skip
    return arms


def _arm_cost(d: _Arm, s: _Arm) -> float:
    cost = 2.0 - float(d.first_dir @ s.first_dir) - float(d.end_dir @ s.end_dir)  # 0 .. 4
    if (d.end is None) != (s.end is None):
        cost += 0.5
    elif d.end is not None:
        cost += 0.25 * abs(d.n_branches - s.n_branches)
    cost += 0.02 * abs(len(d.items) - len(s.items))
    # names only break ties
    ds, ss = _side(d.names), _side(s.names)
    if ds and ss:
        cost += 0.0 if ds == ss else 0.01
    dt = (
        set().union(*(_tokens(n) for n in d.names)) - _SIDE_LEFT - _SIDE_RIGHT if d.names else set()
    )
    st = set().union(*(_tokens(n) for n in s.names)) - _SIDE_LEFT - _SIDE_RIGHT
    if dt and st:
        cost += 0.005 * (1.0 - len(dt & st) / len(dt | st))
    return cost


def _fractions(pivots: np.ndarray, end: np.ndarray | None) -> np.ndarray:
    """Where each pivot (n, 3) lies along the polyline pivots (-> end), 0 at the first pivot
    and 1 at the end (the branch a chain ends in, else its last pivot) -> (n,).

    Measured from the first pivot, not from the branch point: how far a splitter's port sits
    from its centre, or a skeleton's chest joint from its shoulders, says nothing about which
    joints correspond."""
    pts = pivots if end is None else np.vstack([pivots, end[None]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 1e-9:
        return np.linspace(0.0, 1.0, len(pivots)) if len(pivots) > 1 else np.zeros(len(pivots))
    return cum[: len(pivots)] / total


def _partition(few: np.ndarray, many: np.ndarray) -> list[list[int]]:
    """Split `many` (m,) positions into len(few) contiguous non-empty groups, group i going to
    few[i], minimising the summed |many_j - few_i| (dynamic programming). Returns the groups."""
    n, m = len(few), len(many)
    inf = float("inf")
    cost = np.full((n + 1, m + 1), inf)
    back = np.zeros((n + 1, m + 1), dtype=np.int64)
    cost[0, 0] = 0.0
    cum = [np.concatenate([[0.0], np.cumsum(np.abs(many - few[i]))]) for i in range(n)]
    for i in range(1, n + 1):
        for j in range(i, m - (n - i) + 1):
            best, arg = inf, 0
            for k in range(i - 1, j):
                c = cost[i - 1, k] + (cum[i - 1][j] - cum[i - 1][k])
                if c < best:
                    best, arg = c, k
            cost[i, j], back[i, j] = best, arg
    groups: list[list[int]] = []
    j = m
    for i in range(n, 0, -1):
        k = int(back[i, j])
        groups.append(list(range(k, j)))
        j = k
    return groups[::-1]


TRIM_PENALTY = 0.02  # per leading skeleton bone left out: a tie keeps the bone


def _match(fd: np.ndarray, fs: np.ndarray) -> tuple[float, list[int]]:
    """Order-preserving one-to-one match of device pivots fd (n,) to skeleton joints fs (m,),
    m >= n, both as fractions along their chain; the first pivot takes the first joint.
    Minimises the summed |fd_i - fs_j| (dynamic programming) -> (cost, joint index per pivot)."""
    n, m = len(fd), len(fs)
    inf = float("inf")
    cost = np.full((n, m), inf)
    back = np.zeros((n, m), dtype=np.int64)
    cost[0, 0] = abs(fd[0] - fs[0])
    for i in range(1, n):
        for j in range(i, m - (n - i) + 1):
            k = int(np.argmin(cost[i - 1, :j]))
            cost[i, j] = cost[i - 1, k] + abs(fd[i] - fs[j])
            back[i, j] = k
    j = int(np.argmin(cost[n - 1]))
    total = float(cost[n - 1, j])
    out = [j]
    for i in range(n - 1, 0, -1):
        j = int(back[i, j])
        out.append(j)
    return total, out[::-1]


def _segments(
    d_pivots: np.ndarray, d_end: np.ndarray, s_pivots: np.ndarray, s_end: np.ndarray | None
) -> list[list[int]]:
    """Skeleton joints (indices into s_pivots (m, 3)) driven by each of the n <= m device
    pivots d_pivots (n, 3) of one paired chain -> n lists. d_end (3,): where the device
    chain ends (its branch, or its last module's tip); s_end: the skeleton chain's end branch
    (None: a leaf chain ends at its last joint).

    Each module drives the joint that corresponds to its own pivot: the joint at the nearest
    relative distance along the chain (`_match`). A skeleton chain may start with bones the
    device does not have (a clavicle before the shoulder, which the device's splitter plays):
    leading joints are left out when the rest of the chain fits the device's proportions
    better (each costs TRIM_PENALTY, so a tie keeps the bone), and then stay at rest. Joints
    between two matched ones (or after the last) are rotated by the module upstream of them,
    so that module's rotation is distributed over its joint and those (the device genuinely
    has fewer modules than bones there: one spine module for spine + chest)."""
    n, m = len(d_pivots), len(s_pivots)
    fd = _fractions(d_pivots, d_end)
    best: tuple[float, list[int]] | None = None
    # one module says nothing about proportions: it starts at the chain's first joint
    for trim in range(0, m - n + 1 if n >= 2 else 1):
        fs = _fractions(s_pivots[trim:], s_end)
        if s_end is not None:
            fs[-1] = 1.0
        cost, match = _match(fd, fs)
        cost += TRIM_PENALTY * trim
        if best is None or cost < best[0] - 1e-12:
            best = (cost, [trim + j for j in match])
    assert best is not None
    starts = best[1]
    ends = [*starts[1:], m]
    return [list(range(a, b)) for a, b in zip(starts, ends, strict=True)]


def _auto_correspondence(
    dev: list[_DevNode], sk: Skeleton, pos: np.ndarray, names: MappingABC[int, str]
) -> list[tuple[list[int], list[int]]]:
    """Groups (device module indices, skeleton joint indices) paired by the matching."""
    children: list[list[int]] = [[] for _ in range(sk.num_joints)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[int(p)].append(j)
    roots = [j for j in range(sk.num_joints) if sk.parents[j] < 0]
    if not roots or not dev:
        return []
    hub_arms = [c for c in dev[0].children if dev[c].has_joints]
    s_start = roots[0]
    if len(hub_arms) >= 2:
        while len(children[s_start]) == 1:  # the hub sits at the first branch (the pelvis)
            s_start = children[s_start][0]
    groups: list[tuple[list[int], list[int]]] = []
    stack = [(0, s_start)]
    while stack:
        d_node, s_node = stack.pop()
        d_arms = _device_arms(dev, d_node, names)
        s_arms = _skeleton_arms(sk, children, s_node, pos)
        if not d_arms or not s_arms:
            continue
        cost = np.array([[_arm_cost(d, s) for s in s_arms] for d in d_arms])
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols, strict=True):
            d, s = d_arms[r], s_arms[c]
            if d.items:
                d_end = d.end_position if d.end is not None else None
                s_end = s.end_position if s.end is not None else None
                fd = _fractions(d.pivots, d_end)
                fs = _fractions(s.pivots, s_end)
                if s.end is not None:
                    fs[-1] = 1.0
                if len(d.items) <= len(s.items):
                    # the device's tip (end_position of a leaf arm) is where a skeleton
                    # leaf joint sits: both chains measured to their very end
                    segs = _segments(d.pivots, d.end_position, s.pivots, s_end)
                    for i, g in enumerate(segs):
                        groups.append(([d.items[i]], [s.items[k] for k in g]))
                else:
                    for jj, g in enumerate(_partition(fs, fd)):
                        groups.append(([d.items[k] for k in g], [s.items[jj]]))
            if d.end is not None and s.end is not None:
                stack.append((d.end, s.end))
    return groups
