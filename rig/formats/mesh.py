"""Meshes without a rig (OBJ, PLY, STL, OFF, GLB via trimesh), rigged here with automatic weights;
and writing posed meshes (OBJ, PLY, GLB).

    positions (V, 3) float64 metres, faces (F, 3) int64 triangles (quads and n-gons are fanned)

`read_obj` is a small OBJ reader of its own (trimesh cannot select OBJ groups): it keeps only
the faces of the named groups and only the vertices they use.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from rig.character import Character, SkinnedMesh
from rig.errors import FormatError
from rig.skeleton import Skeleton

if TYPE_CHECKING:
    import trimesh

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off")
SAVE_SUFFIXES = (".obj", ".ply", ".glb")


def read_obj(
    path: str | Path, groups: Iterable[str] | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read an OBJ file -> (positions (V, 3), faces (F, 3), group_vertices).

    groups          keep only faces of these `g` groups (None: every face)
    group_vertices  {group name: (n,) indices into the returned positions} for the kept groups;
                    with `groups=None` the dict gives every group's vertices in the original
                    numbering (nothing is dropped then)
    Polygons are triangulated as fans (a quad a b c d -> a b c, a c d)."""
    path = Path(path)
    wanted = None if groups is None else set(groups)
    verts: list[list[float]] = []
    polys: list[list[int]] = []
    poly_group: list[str] = []
    group = "default"
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            if line.startswith("v "):
                parts = line.split()
                try:
                    verts.append([float(parts[1]), float(parts[2]), float(parts[3])])
                except (IndexError, ValueError):
                    raise FormatError(
                        f"{path}:{lineno}: bad vertex line {line.strip()!r}"
                    ) from None
            elif line.startswith("g ") or line.startswith("o "):
                group = line[2:].strip() or "default"
            elif line.startswith("f "):
                if wanted is not None and group not in wanted:
                    continue
                try:
                    idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                except ValueError:
                    raise FormatError(f"{path}:{lineno}: bad face line {line.strip()!r}") from None
                if len(idx) < 3:
                    raise FormatError(f"{path}:{lineno}: a face needs at least 3 vertices")
                n = len(verts)
                # OBJ indices are 1-based; negative ones count back from the last vertex
                polys.append([i - 1 if i > 0 else n + i for i in idx])
                poly_group.append(group)
    positions = np.array(verts, dtype=np.float64).reshape(-1, 3)
    if wanted is not None:
        missing = wanted - set(poly_group)
        if missing:
            raise FormatError(f"{path}: no faces in group(s) {', '.join(sorted(missing))}")
    tris: list[list[int]] = []
    tri_group: list[str] = []
    for poly, g in zip(polys, poly_group, strict=True):
        for k in range(1, len(poly) - 1):
            tris.append([poly[0], poly[k], poly[k + 1]])
            tri_group.append(g)
    faces = np.array(tris, dtype=np.int64).reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(positions)):
        raise FormatError(f"{path}: a face refers to a vertex that does not exist")
    tg = np.array(tri_group)
    if wanted is None:
        return positions, faces, {g: np.unique(faces[tg == g]) for g in set(tri_group)}
    used = np.unique(faces)
    remap = np.full(len(positions), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    group_vertices = {g: remap[np.unique(faces[tg == g])] for g in set(tri_group)}
    return positions[used], remap[faces], group_vertices


def group_centroids(path: str | Path, prefix: str = "joint-") -> dict[str, np.ndarray]:
    """{group name: centroid (3,)} of the vertices of every OBJ group whose name starts with
    `prefix` (MakeHuman's joint helper groups)."""
    positions, _, group_vertices = read_obj(path)
    return {g: positions[v].mean(axis=0) for g, v in group_vertices.items() if g.startswith(prefix)}


def read_mesh(path: str | Path, group: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A plain triangle mesh -> (positions (V, 3), faces (F, 3)). OBJ with `group` keeps that
    group only; other formats go through trimesh (a .glb scene is merged with its transforms)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    if path.suffix.lower() == ".obj":
        positions, faces, _ = read_obj(path, None if group is None else [group])
        if group is None:  # drop unreferenced vertices
            used = np.unique(faces)
            remap = np.full(len(positions), -1, dtype=np.int64)
            remap[used] = np.arange(len(used))
            positions, faces = positions[used], remap[faces]
    else:
        import trimesh

        try:
            # force="mesh": a Trimesh (a scene is concatenated into one)
            mesh = cast("trimesh.Trimesh", trimesh.load(str(path), force="mesh", process=False))
        except Exception as exc:  # trimesh raises many types on bad input
            raise FormatError(f"{path}: cannot read the mesh ({exc})") from None
        positions = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        raise FormatError(f"{path}: the mesh has no triangles")
    return positions, faces


def rig_mesh(
    name: str,
    positions: np.ndarray,
    faces: np.ndarray,
    skeleton: Skeleton,
    max_influences: int = 4,
    source: Path | None = None,
    segments: np.ndarray | None = None,
    bone_joints: np.ndarray | None = None,
    progress: bool = False,
) -> Character:
    """A `Character` from a mesh and a skeleton (rest pose = bind pose), with automatic bone
    heat weights (`rig.weights.bone_heat_weights`). `segments` (B, 2, 3) with their owning
    `bone_joints` (B,) replace the skeleton's own bone segments (e.g. to give leaf bones their
    real length)."""
    from rig.formats.gltf import vertex_normals
    from rig.weights import bone_heat_weights

    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    bones = skeleton if segments is None else segments
    joints, weights = bone_heat_weights(
        positions,
        faces,
        bones,
        bone_joints=bone_joints,
        max_influences=max_influences,
        progress=progress,
    )
    mesh = SkinnedMesh(
        name=name,
        positions=positions.astype(np.float32),
        normals=vertex_normals(positions, faces),
        faces=faces.astype(np.uint32),
        joints=np.asarray(joints, dtype=np.uint16),
        weights=np.asarray(weights, dtype=np.float32),
    )
    return Character(name, skeleton, [mesh], [], source)


def load_mesh_character(
    path: str | Path, skeleton: Skeleton | str | Path, group: str | None = None
) -> Character:
    """Rig the plain mesh at `path` with `skeleton` (a Skeleton, a BVH file whose hierarchy is
    used, or a .json/.toml joint file)."""
    path = Path(path)
    if not isinstance(skeleton, Skeleton):
        skeleton = load_skeleton_any(skeleton)
    positions, faces = read_mesh(path, group)
    return rig_mesh(path.stem, positions, faces, skeleton, source=path)


def load_skeleton_any(path: str | Path) -> Skeleton:
    """A skeleton from a BVH hierarchy, a JSON/TOML joint file, or a rigged glTF."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        from rig.formats.bvh import load_bvh

        return load_bvh(path)[0]
    if suffix in (".json", ".toml"):
        from rig.formats.skeleton_file import load_skeleton_file

        return load_skeleton_file(path)
    if suffix in (".glb", ".gltf"):
        from rig.formats.gltf import load_gltf

        return load_gltf(path).skeleton
    raise FormatError(
        f"{path}: cannot read a skeleton from {suffix or 'a file without extension'} "
        "(use .bvh, .json, .toml, .glb or .gltf)"
    )


def save_mesh(
    path: str | Path, positions: np.ndarray, normals: np.ndarray | None, faces: np.ndarray
) -> Path:
    """Write a triangle mesh as OBJ, PLY or GLB (chosen by the suffix)."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SAVE_SUFFIXES:
        raise FormatError(
            f"{path}: cannot write {suffix or 'a file without extension'}; "
            f"use one of {', '.join(SAVE_SUFFIXES)}"
        )
    # A NaN or infinite vertex (from a broken pose or file) would make a file every reader
    # takes apart silently; refuse it here, before anything is written.
    for what, values in (("vertex positions", positions), ("vertex normals", normals)):
        if values is None:
            continue
        finite = np.isfinite(np.asarray(values, dtype=np.float64)).all(axis=-1)
        if not finite.all():
            bad = int(np.flatnonzero(~finite)[0])
            raise FormatError(
                f"{path}: not written: {what} are not finite (vertex {bad} is "
                f"{np.asarray(values)[bad].tolist()})"
            )
    mesh = trimesh.Trimesh(
        vertices=np.asarray(positions, dtype=np.float64),
        faces=np.asarray(faces, dtype=np.int64),
        vertex_normals=None if normals is None else np.asarray(normals, dtype=np.float64),
        process=False,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".obj":
        data = trimesh.exchange.obj.export_obj(mesh, include_normals=normals is not None)
        path.write_text(data, encoding="utf-8")
    else:
        mesh.export(str(path))
    return path
