"""Matching the target armature's bones to the stream's joints by name (standard library only:
it runs inside Blender, and the tests run it in CPython).

The rule is rig.formats.retarget.match_joints' (tests/blender checks they agree): names are
compared case-insensitively after dropping a namespace prefix ("mixamorig:", "Armature|");
the alias table (ours, CMU, Mixamo, Unity/VRM humanoid, Unreal-style, Blender `.L/.R`
names; written into the zip as aliases.json from rig.formats.retarget.ALIASES) is tried
first, each joint used at most once, then any other bone with the very same name as a joint.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

ALIASES_FILE = "aliases.json"  # written by rig.blender.addon_zip beside this module


def load_aliases(folder: Path | None = None) -> dict[str, list[str]]:
    """The alias table shipped in the add-on: canonical joint name -> candidate names, in
    priority order."""
    path = (folder or Path(__file__).parent) / ALIASES_FILE
    with open(path, encoding="utf-8") as f:
        table = json.load(f)
    return {str(k): [str(n) for n in v] for k, v in table.items()}


def plain_name(name: str) -> str:
    """A bone or joint name without its namespace prefix, lower case."""
    for sep in (":", "|"):
        name = name.rsplit(sep, 1)[-1]
    return name.lower()


def match_bones(
    joints: Sequence[str], bones: Sequence[str], aliases: Mapping[str, Sequence[str]]
) -> dict[str, str]:
    """{bone name: joint name} for the bones of the target armature (`bones`) that a stream
    joint (`joints`, SKELETON's names) drives; bones left out keep their rest pose."""
    joint_pool: dict[str, str] = {}
    for n in joints:
        joint_pool.setdefault(plain_name(n), n)
    bone_pool: dict[str, str] = {}
    for n in bones:
        bone_pool.setdefault(plain_name(n), n)
    used: set[str] = set()
    out: dict[str, str] = {}

    def pick(candidates: Sequence[str], pool: dict[str, str], skip: set[str]) -> str | None:
        for c in candidates:
            hit = pool.get(c.lower())
            if hit is not None and hit not in skip:
                return hit
        return None

    for candidates in aliases.values():
        bone = pick(candidates, bone_pool, set())
        if bone is None or bone in out:
            continue
        joint = pick(candidates, joint_pool, used)
        if joint is not None:
            out[bone] = joint
            used.add(joint)
    for key, bone in bone_pool.items():  # anything else with the very same name
        joint = joint_pool.get(key)
        if bone not in out and joint is not None and joint not in used:
            out[bone] = joint
            used.add(joint)
    return out
