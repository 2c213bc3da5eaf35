"""Character and motion files.

    load_character(path, skeleton=None) -> Character     .glb .gltf .bvh, plain meshes, "default"
    load_motion(path) -> Motion                          .bvh .glb .gltf
    default_character() -> Character                     the packaged MakeHuman-based humanoid
    load_bvh / save_bvh, load_gltf / save_gltf, save_mesh, retarget, load_skeleton_file
    load_gltf_bytes(data, name)                          a .glb/.gltf held in memory (data URIs only)

Every loader raises `FormatError` (a `RigError`) naming the file on malformed input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rig.animation import Animation
from rig.character import Character
from rig.errors import FormatError
from rig.formats.bvh import load_bvh, save_bvh
from rig.formats.default import default_character
from rig.formats.gltf import load_gltf, load_gltf_bytes, save_gltf
from rig.formats.mesh import MESH_SUFFIXES, load_mesh_character, save_mesh
from rig.formats.retarget import match_joints, retarget
from rig.formats.skeleton_file import load_skeleton_file
from rig.skeleton import Skeleton

__all__ = [
    "CHARACTER_SUFFIXES",
    "MOTION_SUFFIXES",
    "Motion",
    "default_character",
    "load_bvh",
    "load_character",
    "load_gltf",
    "load_gltf_bytes",
    "load_motion",
    "load_skeleton_file",
    "match_joints",
    "retarget",
    "save_bvh",
    "save_gltf",
    "save_mesh",
]

CHARACTER_SUFFIXES = (".glb", ".gltf", ".bvh", *MESH_SUFFIXES)
MOTION_SUFFIXES = (".bvh", ".glb", ".gltf")


@dataclass(eq=False)
class Motion:
    """Motion read from a file: the skeleton it animates and its clips.

    fps   the file's frame rate (BVH) or None for keyframed clips (glTF)
    """

    skeleton: Skeleton
    animations: list[Animation] = field(default_factory=list)
    fps: float | None = None
    source: Path | None = None


def _is_default(path: str | Path) -> bool:
    return str(path) == "default"


def _input_file(
    path: str | Path, what: str, suffixes: Sequence[str], also: str
) -> tuple[Path, str]:
    """`path` and its lower-case suffix, checked: FormatError naming `what` ("character") when
    the suffix is not one of `suffixes` (the message offers them, then `also`),
    FileNotFoundError when there is no such file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in suffixes:
        raise FormatError(
            f"{path}: unknown {what} format {suffix or '(no extension)'!r}; "
            f"use one of {', '.join(suffixes)}{also}"
        )
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    return path, suffix


def load_character(path: str | Path, skeleton: Skeleton | str | Path | None = None) -> Character:
    """A character from `path`, chosen by its extension.

    .glb/.gltf  skinned meshes, skeleton and animations
    .bvh        a skeleton-only character carrying the file's motion as one animation
    .obj .ply .stl .off  a plain mesh rigged with `skeleton` (a Skeleton, a .bvh, .json/.toml
                joint file or rigged .glb) and automatic weights
    "default"   the packaged default character"""
    if _is_default(path):
        return default_character()
    path, suffix = _input_file(path, "character", CHARACTER_SUFFIXES, " or 'default'")
    if suffix in (".glb", ".gltf"):
        return load_gltf(path)
    if suffix == ".bvh":
        sk, anim, _fps = load_bvh(path)
        return Character(path.stem, sk, [], [anim], path)
    if skeleton is None:
        raise FormatError(
            f"{path}: a plain mesh has no skeleton; give one (a .bvh, .json/.toml joint file "
            "or a rigged .glb) to rig it automatically"
        )
    return load_mesh_character(path, skeleton)


def load_motion(path: str | Path) -> Motion:
    """Motion from a .bvh (one clip at the file's rate) or a .glb/.gltf (its clips)."""
    if _is_default(path):
        c = default_character()
        return Motion(c.skeleton, c.animations, None, c.source)
    path, suffix = _input_file(path, "motion", MOTION_SUFFIXES, "")
    if suffix == ".bvh":
        sk, anim, fps = load_bvh(path)
        return Motion(sk, [anim], fps, path)
    c = load_gltf(path)
    return Motion(c.skeleton, c.animations, None, path)
