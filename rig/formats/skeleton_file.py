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

import json
import tomllib
from pathlib import Path

import numpy as np

from rig.errors import ConfigError, RigError
from rig.skeleton import Skeleton

_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "dm": 0.1}


def load_skeleton_file(path: str | Path) -> Skeleton:
    """A `Skeleton` from a .json or .toml joint file; ConfigError naming the file and joint."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: not valid {path.suffix[1:].upper() or 'JSON'}: {exc}") from None
    return skeleton_from_dict(data, str(path))


def skeleton_from_dict(data: object, source: str = "skeleton") -> Skeleton:
    """The same as `load_skeleton_file` for already parsed data."""
    if not isinstance(data, dict) or not isinstance(data.get("joints"), list) or not data["joints"]:
        raise ConfigError(f"{source}: expected a non-empty 'joints' list")
    factor = 1.0
    units = data.get("units", "m")
    if units not in _UNITS:
        raise ConfigError(f"{source}: units {units!r} is not one of {', '.join(_UNITS)}")
    factor *= _UNITS[units]
    scale = data.get("scale", 1.0)
    if not isinstance(scale, (int, float)) or scale <= 0:
        raise ConfigError(f"{source}: scale must be a positive number, got {scale!r}")
    factor *= float(scale)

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
            raise ConfigError(f"{where}: 'name' must be a non-empty string")
        where = f"{source}: joint {name!r}"
        if name in names:
            raise ConfigError(f"{where}: listed twice")
        pos = joint.get("position")
        if (
            not isinstance(pos, list)
            or len(pos) != 3
            or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in pos)
        ):
            raise ConfigError(f"{where}: 'position' must be three numbers (x, y, z)")
        parent = joint.get("parent")
        if parent is not None and not isinstance(parent, str):
            raise ConfigError(f"{where}: 'parent' must be a joint name")
        lim = np.full((3, 2), np.nan)
        raw = joint.get("limits_deg", {})
        if not isinstance(raw, dict):
            raise ConfigError(f"{where}: 'limits_deg' must map x/y/z to [min, max] degrees")
        for axis, value in raw.items():
            if axis not in ("x", "y", "z"):
                raise ConfigError(f"{where}: limits_deg axis {axis!r} is not x, y or z")
            if (
                not isinstance(value, list)
                or len(value) != 2
                or not all(isinstance(v, (int, float)) for v in value)
                or value[0] > value[1]
            ):
                raise ConfigError(f"{where}: limits_deg.{axis} must be [min, max] with min <= max")
            lim["xyz".index(axis)] = np.radians(value)
        names.append(name)
        parent_names.append(parent)
        positions.append([float(v) * factor for v in pos])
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
