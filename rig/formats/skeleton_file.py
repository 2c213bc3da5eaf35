"""A small skeleton description file (JSON or TOML) for rigging a plain mesh.

JSON:

    {"joints": [
        {"name": "hips", "position": [0, 0.95, 0]},
        {"name": "spine", "parent": "hips", "position": [0, 1.1, 0]},
        {"name": "l_forearm", "parent": "l_upper_arm", "position": [0.45, 1.2, 0],
         "limits_deg": {"x": [-5, 150]}}
    ]}

TOML:

    [[joints]]
    name = "hips"
    position = [0, 0.95, 0]

    [[joints]]
    name = "spine"
    parent = "hips"
    position = [0, 1.1, 0]
    limits_deg = { x = [-30, 60], z = [-20, 20] }

`position` is the joint's rest position in model space (metres, Y up, unless `units` at the top
level says "cm" or "mm", or `scale` gives a factor). A joint without `parent` is a root; joints
may be listed in any order. `limits_deg` bounds the XYZ Euler angles relative to the rest pose.
The rest pose has identity rotations (see `Skeleton.from_world_positions`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rig.errors import ConfigError, RigError
from rig.fileio import finite_float, parse_json, parse_toml, read_text
from rig.skeleton import Skeleton

_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "dm": 0.1}


# Sanity bounds beyond the finite check: a joint a kilometre away or a limit of more than a
# turn is a typo, and would give a skeleton no view or IK step can use.
MAX_COORDINATE = 1000.0  # metres, after units and scale
MAX_SCALE = 1e6
MAX_LIMIT_DEG = 360.0
_JOINT_KEYS = ("name", "parent", "position", "limits_deg")


def load_skeleton_file(path: str | Path) -> Skeleton:
    """A `Skeleton` from a .json or .toml joint file; ConfigError naming the file and joint."""
    path = Path(path)
    text = read_text(path, "skeleton file")
    if path.suffix.lower() == ".toml":
        data = parse_toml(text, str(path))
    else:
        data = parse_json(text, str(path))  # refuses NaN/Infinity, catches deep nesting
    return skeleton_from_dict(data, str(path))


def skeleton_from_dict(data: object, source: str = "skeleton") -> Skeleton:
    """The same as `load_skeleton_file` for already parsed data."""
    if not isinstance(data, dict) or not isinstance(data.get("joints"), list) or not data["joints"]:
        raise ConfigError(f"{source}: expected a non-empty 'joints' list")
    units = data.get("units", "m")
    if not isinstance(units, str) or units not in _UNITS:
        raise ConfigError(f"{source}: units = {units!r} is not one of {', '.join(_UNITS)}")
    scale = finite_float(data.get("scale", 1.0), f"{source}: scale", low=0.0, high=MAX_SCALE)
    if scale <= 0:
        raise ConfigError(f"{source}: scale must be a positive number, got {scale!r}")
    factor = _UNITS[units] * scale

    names: list[str] = []
    parent_names: list[str | None] = []
    positions: list[list[float]] = []
    limits = []
    for k, joint in enumerate(data["joints"]):
        where = f"{source}: joint {k}"
        if not isinstance(joint, dict):
            raise ConfigError(f"{where}: expected a table/object with name and position")
        name = joint.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}: 'name' must be a non-empty string, got {name!r}")
        where = f"{source}: joint {name!r}"
        if name in names:
            raise ConfigError(f"{where}: listed twice")
        unknown = sorted(set(joint) - set(_JOINT_KEYS))
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {unknown[0]!r} (known: {', '.join(_JOINT_KEYS)})"
            )
        pos = joint.get("position")
        if not isinstance(pos, list) or len(pos) != 3:
            raise ConfigError(f"{where}: 'position' must be three numbers (x, y, z), got {pos!r}")
        xyz = [finite_float(v, f"{where}: position") * factor for v in pos]
        for v in xyz:
            if abs(v) > MAX_COORDINATE:
                raise ConfigError(
                    f"{where}: position {pos!r} is {abs(v):g} m from the origin after units and "
                    f"scale; at most {MAX_COORDINATE:g} m (check units/scale)"
                )
        parent = joint.get("parent")
        if parent is not None and not isinstance(parent, str):
            raise ConfigError(f"{where}: 'parent' must be a joint name, got {parent!r}")
        lim = np.full((3, 2), np.nan)
        raw = joint.get("limits_deg", {})
        if not isinstance(raw, dict):
            raise ConfigError(
                f"{where}: 'limits_deg' must map x/y/z to [min, max] degrees, got {raw!r}"
            )
        for axis, value in raw.items():
            if axis not in ("x", "y", "z"):
                raise ConfigError(f"{where}: limits_deg axis {axis!r} is not x, y or z")
            key = f"{where}: limits_deg.{axis}"
            if not isinstance(value, list) or len(value) != 2:
                raise ConfigError(f"{key} must be [min, max] degrees, got {value!r}")
            lo, hi = (finite_float(v, key, low=-MAX_LIMIT_DEG, high=MAX_LIMIT_DEG) for v in value)
            if lo > hi:
                raise ConfigError(f"{key} must be [min, max] with min <= max, got {value!r}")
            lim["xyz".index(axis)] = np.radians([lo, hi])
        names.append(name)
        parent_names.append(parent)
        positions.append(xyz)
        limits.append(lim)
    index = {n: i for i, n in enumerate(names)}
    parents = []
    for n, p in zip(names, parent_names, strict=True):
        if p is None:
            parents.append(-1)
        elif p not in index:
            raise ConfigError(f"{source}: joint {n!r} has parent {p!r}, which is not listed")
        else:
            parents.append(index[p])
    try:
        ordered, order = Skeleton.from_unordered(names, parents)
    except RigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    pos = np.array(positions)[order]
    return Skeleton.from_world_positions(
        ordered.names, ordered.parents, pos, limits=np.array(limits)[order]
    )


def skeleton_to_dict(skeleton: Skeleton) -> dict:
    """The JSON-ready description of a skeleton's rest joint positions (inverse of the above)."""
    world = np.linalg.inv(skeleton.inverse_bind)[:, :3, 3]
    joints = []
    for j, name in enumerate(skeleton.names):
        entry: dict = {"name": name, "position": [round(float(v), 6) for v in world[j]]}
        if skeleton.parents[j] >= 0:
            entry["parent"] = skeleton.names[skeleton.parents[j]]
        lim = skeleton.limits[j]
        lims = {
            "xyz"[a]: [round(float(np.degrees(v)), 4) for v in lim[a]]
            for a in range(3)
            if not np.any(np.isnan(lim[a]))
        }
        if lims:
            entry["limits_deg"] = lims
        joints.append(entry)
    return {"joints": joints}
