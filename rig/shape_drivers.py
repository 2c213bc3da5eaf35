"""Shapes driven by the puppet: `[[shape]]` tables of a mapping file turn a device channel or a
bone's angle into the weight of a morph target, live (`rig.live.pipeline`) and in exported takes
(the same pipeline posing the recorded samples).

    [[shape]]
    target = "smile"            # a morph target of the character (`rig info` lists them)
    module = "0x0000A001"       # a device channel: module id (hex or decimal) or name ...
    axis = 0                    #   ... and the index of its axis (0 = the module's first)
    # bone = "jaw"              # or a bone's angle: its rotation from rest about ...
    # axis = "x"                #   ... its own local axis x, y or z (the twist about it)
    input_deg = [0, 60]         # the source's angle range (degrees) ...
    output = [0, 1]             # ... mapped onto this weight range (clamped at both ends)
    curve = "smoothstep"        # "linear" (default) or "smoothstep" (ease in and out)

A device channel's angle is the calibrated, filtered reading (what the mapping turns into bone
rotations); a bone's angle is taken after mapping and IK. Targets no table drives keep their
mesh's default weight; two tables driving one target is an error.

    parse_shape_tables(value, source, text) -> (ShapeSpec, ...)    when the file is parsed
    ShapeDrivers.build(specs, names, defaults, skeleton, topology, module_names)
        -> ShapeDrivers (built once per topology; `warnings` for modules not plugged in)
    ShapeDrivers.evaluate(angles (C,), local_rotations (J, 4), out (N,)) -> out
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.errors import ConfigError
from rig.fileio import finite_float
from rig.ik.scalar import qmul

if TYPE_CHECKING:
    from device.topology import Topology
    from rig.character import Character
    from rig.mapping_file import MappingOverrides
    from rig.skeleton import Skeleton

CURVES = ("linear", "smoothstep")
BONE_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
_KEYS = {"target", "module", "axis", "bone", "input_deg", "output", "curve"}
MAX_WEIGHT = 1e3  # beyond any sensible blend shape weight: a typo


@dataclass(frozen=True)
class ShapeSpec:
    """One `[[shape]]` table, checked (angles in radians).

    target      the morph target's name
    module      the driving module's key as written (hex id, decimal id or name), or None
    channel     the axis index within that module (module sources)
    bone        the driving bone's name, or None
    bone_axis   "x" | "y" | "z" (bone sources)
    input       (lo, hi) radians, lo != hi (hi < lo inverts the mapping)
    output      (lo, hi) weights
    curve       "linear" | "smoothstep"
    where       "file:line ([[shape]] #k)" for messages
    """

    target: str
    module: str | None
    channel: int
    bone: str | None
    bone_axis: str
    input: tuple[float, float]
    output: tuple[float, float]
    curve: str
    where: str


def parse_shape_tables(value: Any, source: str, text: str = "") -> tuple[ShapeSpec, ...]:
    """The `shape` array of tables of a parsed mapping TOML (`[[shape]]`), checked; ConfigError
    naming the file, line and key."""
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(f"{source}: 'shape' must be [[shape]] tables, not {value!r}")
    lines = [i for i, ln in enumerate(text.splitlines(), 1) if ln.strip().startswith("[[shape]]")]
    specs = [
        _parse_one(t, f"{source}:{lines[k] if k < len(lines) else '?'} ([[shape]] #{k + 1})")
        for k, t in enumerate(value)
    ]
    seen: dict[str, str] = {}
    for s in specs:
        if s.target in seen:
            raise ConfigError(f"{s.where}: target {s.target!r} is driven by {seen[s.target]} too")
        seen[s.target] = s.where
    return tuple(specs)


def _pair(t: dict, key: str, where: str, low: float, high: float) -> tuple[float, float]:
    v = t[key]
    if not (isinstance(v, list) and len(v) == 2):
        raise ConfigError(f"{where}: {key} must be [lo, hi], got {v!r}")
    lo, hi = (finite_float(x, f"{where}: {key}", low=low, high=high) for x in v)
    return lo, hi


def _parse_one(t: dict, where: str) -> ShapeSpec:
    unknown = sorted(set(t) - _KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; known keys: {sorted(_KEYS)}")
    target = t.get("target")
    if not isinstance(target, str) or not target:
        raise ConfigError(f"{where}: target must be a morph target name, got {target!r}")
    if ("module" in t) == ("bone" in t):
        raise ConfigError(f"{where}: give a module (and its axis) or a bone (and its axis)")
    if "axis" not in t:
        raise ConfigError(f"{where}: axis is missing (a module's axis index, or a bone's x/y/z)")
    axis = t["axis"]
    module = bone = None
    channel, bone_axis = 0, "x"
    if "module" in t:
        module = t["module"]
        if isinstance(module, int) and not isinstance(module, bool):
            module = str(module)
        if not isinstance(module, str) or not module:
            raise ConfigError(f"{where}: module must be a module id or name, got {module!r}")
        if isinstance(axis, bool) or not isinstance(axis, int) or not 0 <= axis < 64:
            raise ConfigError(
                f"{where}: axis of a module is its axis index (0, 1, ...), got {axis!r}"
            )
        channel = axis
    else:
        bone = t["bone"]
        if not isinstance(bone, str) or not bone:
            raise ConfigError(f"{where}: bone must be a bone name, got {bone!r}")
        if axis not in BONE_AXES:
            raise ConfigError(f"{where}: axis of a bone is 'x', 'y' or 'z', got {axis!r}")
        bone_axis = axis
    for key in ("input_deg", "output"):
        if key not in t:
            raise ConfigError(f"{where}: {key} is missing ([lo, hi])")
    lo, hi = _pair(t, "input_deg", where, -360.0, 360.0)
    if lo == hi:
        raise ConfigError(f"{where}: input_deg needs two different angles, got {[lo, hi]}")
    out = _pair(t, "output", where, -MAX_WEIGHT, MAX_WEIGHT)
    curve = t.get("curve", "linear")
    if curve not in CURVES:
        raise ConfigError(f"{where}: curve must be one of {CURVES}, got {curve!r}")
    return ShapeSpec(
        target, module, channel, bone, bone_axis, (math.radians(lo), math.radians(hi)), out,
        curve, where,
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class ShapeDrivers:
    """The drivers of one topology, built once, read-only (D drivers, N morph targets).

    columns    (D,) int, each driver's target in the character's morph names
    channels   (D,) int, the device channel of a module source (-1 for a bone source)
    joints     (D,) int, the joint of a bone source (-1 for a module source)
    axes       (D, 3) float64 unit bone axes (bone sources)
    rest_conj  (D, 4) float64 conjugate rest rotation of each bone source's joint
    ranges     (D, 4) float64 input lo, input hi (radians), output lo, output hi
    smooth     (D,) bool, smoothstep curves
    defaults   (N,) float64 the meshes' default weights (targets no driver drives keep them)
    warnings   messages for drivers left out (their module is not plugged in)
    """

    columns: np.ndarray
    channels: np.ndarray
    joints: np.ndarray
    axes: np.ndarray
    rest_conj: np.ndarray
    ranges: np.ndarray
    smooth: np.ndarray
    defaults: np.ndarray
    warnings: tuple[str, ...] = ()

    @property
    def empty(self) -> bool:
        return len(self.columns) == 0

    @staticmethod
    def build(
        specs: Sequence[ShapeSpec],
        names: Sequence[str],
        defaults: np.ndarray,
        skeleton: Skeleton,
        topology: Topology | None,
        module_names: Mapping[int, str] | None = None,
    ) -> ShapeDrivers:
        """The drivers of `specs` for a character with morph targets `names` (N,) (default
        weights `defaults` (N,)) and the device `topology` (None: module sources are left out
        with a warning). ConfigError naming the table for a target or bone the character does
        not have (a module not plugged in, or without that axis: a warning)."""
        column = {n: i for i, n in enumerate(names)}
        rows: list[
            tuple[int, int, int, tuple[float, ...], np.ndarray, tuple[float, ...], bool]
        ] = []
        warnings: list[str] = []
        by_name = {v: k for k, v in (module_names or {}).items() if v}
        for s in specs:
            if s.target not in column:
                known = ", ".join(names) or "none"
                raise ConfigError(
                    f"{s.where}: the character has no morph target {s.target!r} (it has {known})"
                )
            channel, joint = -1, -1
            axis = BONE_AXES[s.bone_axis]
            rest = np.array([0.0, 0.0, 0.0, 1.0])
            if s.bone is not None:
                if s.bone not in skeleton.names:
                    raise ConfigError(f"{s.where}: the character has no bone {s.bone!r}")
                joint = skeleton.names.index(s.bone)
                rest = np.asarray(skeleton.rest_rotations[joint], dtype=np.float64)
            else:
                assert s.module is not None
                module_id = _module_id(s.module, by_name)
                if topology is None or module_id is None or module_id not in topology:
                    warnings.append(f"{s.where}: no module {s.module!r} is plugged in; unused")
                    continue
                span = topology.channel_slice(module_id)
                if s.channel >= span.stop - span.start:  # another module in its place?
                    warnings.append(
                        f"{s.where}: module {s.module!r} has {span.stop - span.start} axes, "
                        f"no axis {s.channel}; unused"
                    )
                    continue
                channel = span.start + s.channel
            conj = np.array([-rest[0], -rest[1], -rest[2], rest[3]])
            rows.append((column[s.target], channel, joint, axis, conj, (*s.input, *s.output),
                         s.curve == "smoothstep"))  # fmt: skip
        d = len(rows)
        return ShapeDrivers(
            columns=np.array([r[0] for r in rows], dtype=np.int64),
            channels=np.array([r[1] for r in rows], dtype=np.int64),
            joints=np.array([r[2] for r in rows], dtype=np.int64),
            axes=np.array([r[3] for r in rows], dtype=np.float64).reshape(d, 3),
            rest_conj=np.array([r[4] for r in rows], dtype=np.float64).reshape(d, 4),
            ranges=np.array([r[5] for r in rows], dtype=np.float64).reshape(d, 4),
            smooth=np.array([r[6] for r in rows], dtype=bool),
            defaults=np.asarray(defaults, dtype=np.float64).reshape(len(names)).copy(),
            warnings=tuple(warnings),
        )

    def evaluate(
        self, angles: np.ndarray, local_rotations: np.ndarray, out: np.ndarray
    ) -> np.ndarray:
        """The morph weights (N,) into `out`: the defaults, then each driver's weight from the
        calibrated device angles (C,) radians or the local rotations (J, 4) (x, y, z, w).
        No array is allocated (a handful of drivers: scalar arithmetic)."""
        np.copyto(out, self.defaults)
        for d in range(len(self.columns)):
            if self.channels[d] >= 0:
                x = float(angles[self.channels[d]])
            else:
                x = _twist_angle(local_rotations[self.joints[d]], self.rest_conj[d], self.axes[d])
            in_lo, in_hi, out_lo, out_hi = self.ranges[d]
            s = min(max((x - in_lo) / (in_hi - in_lo), 0.0), 1.0)
            if self.smooth[d]:
                s = s * s * (3.0 - 2.0 * s)
            out[self.columns[d]] = out_lo + s * (out_hi - out_lo)
        return out


def _twist_angle(q: np.ndarray, rest_conj: np.ndarray, axis: np.ndarray) -> float:
    """The angle (radians, -pi..pi) of the rotation from rest to `q` (4,) about the bone's own
    `axis` (3,): the twist of conj(rest) * q about it (swing-twist decomposition). On Python
    floats (rig.ik.scalar's product): nothing is allocated for the handful of drivers."""
    x, y, z, w = qmul(rest_conj.tolist(), q.tolist())
    along = x * float(axis[0]) + y * float(axis[1]) + z * float(axis[2])
    angle = 2.0 * math.atan2(along, w)
    if angle > math.pi:
        return angle - 2.0 * math.pi
    return angle + 2.0 * math.pi if angle < -math.pi else angle


def _module_id(key: str, by_name: Mapping[str, int]) -> int | None:
    """A module key as a mapping file writes it (hex "0x...", decimal, or an assembly name)."""
    if key.lower().startswith("0x"):
        try:
            return int(key, 16)
        except ValueError:
            return None
    if key.isdigit():
        return int(key)
    return by_name.get(key)


def shape_drivers_for(
    character: Character,
    overrides: MappingOverrides | None,
    topology: Topology | None,
    module_names: Mapping[int, str] | None = None,
) -> ShapeDrivers:
    """The `[[shape]]` drivers of a mapping file (`overrides`, None: none) for `character`'s
    morph targets and the device `topology` (see `ShapeDrivers.build`)."""
    from rig.morphs import character_morph_defaults

    specs = () if overrides is None else overrides.shapes
    return ShapeDrivers.build(
        specs,
        character.morph_names(),
        character_morph_defaults(character),
        character.skeleton,
        topology,
        module_names,
    )
