"""glTF mesh primitives as `SkinnedMesh`es: triangles (lists, strips, fans), vertex
attributes checked for their type and count, joint influences mapped onto the skeleton and
normalized, `COLOR_0` as vertex colours, and the base colour texture's KHR_texture_transform
baked into the UVs (each `SkinnedMesh` has its own UVs and one texture, so that is exact).
Morph targets (POSITION, NORMAL and TANGENT deltas, sparse or not) come with the mesh's names
(`extras.targetNames`) and default weights; their deltas go through the same node transform
as the base attributes, scaled so that base + sum w * delta is exact after it.
"""

from __future__ import annotations

import numpy as np

from rig.character import SkinnedMesh
from rig.formats.gltf.accessors import accessor_info, describe_accessor, read_accessor
from rig.formats.gltf.document import GltfDocument
from rig.formats.gltf.materials import read_material

MAX_MESH_JOINT = 65535  # SkinnedMesh.joints is uint16
MAX_MORPH_VALUES = 1 << 24  # morph targets x vertices of one primitive (~400 MB per attribute)


def vertex_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float32 of triangles `faces` (F, 3)."""
    p = positions.astype(np.float64)
    normals = np.zeros_like(p)
    if len(faces):
        a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
        fn = np.cross(b - a, c - a)
        for k in range(3):
            np.add.at(normals, faces[:, k], fn)
    n = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(n > 1e-20, normals / np.where(n > 1e-20, n, 1.0), [0.0, 1.0, 0.0])
    return normals.astype(np.float32)


def _triangles(
    doc: GltfDocument, prim: dict, count: int, where: str, what: str
) -> np.ndarray | None:
    """(F, 3) uint32 triangles of a primitive of `count` vertices (lists, strips and fans;
    None for points and lines), its indices checked."""
    mode = doc.integer(prim, "mode", where, 4, high=6)
    indices = doc.ref(prim, "indices", where, "accessors")
    if indices is not None:
        acc, _ = accessor_info(doc, indices, what)
        if acc.get("componentType") not in (5121, 5123, 5125) or acc.get("type") != "SCALAR":
            raise doc.fail(
                f"{what}: indices must be SCALAR unsigned byte, short or int ({describe_accessor(acc, indices)})"
            )
        idx = read_accessor(doc, indices, what + " indices").astype(np.int64).reshape(-1)
    else:
        idx = np.arange(count, dtype=np.int64)
    tris: np.ndarray
    if len(idx) and idx.max() >= count:
        raise doc.fail(f"{what}: vertex index {int(idx.max())} >= vertex count {count}")
    if mode == 4:
        tris = idx[: len(idx) // 3 * 3].reshape(-1, 3)
    elif mode == 5:  # strip: alternate the winding so every triangle faces the same way
        k = np.arange(max(len(idx) - 2, 0))
        tris = np.stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]], axis=1)
    elif mode == 6:
        k = np.arange(1, max(len(idx) - 1, 1))
        tris = np.stack([np.full(len(k), idx[0]), idx[k], idx[k + 1]], axis=1) if len(idx) else idx
    else:
        return None  # points and lines are not drawn as a skin
    return tris.reshape(-1, 3).astype(np.uint32)


def _attribute(
    doc: GltfDocument,
    attrs: dict,
    name: str,
    count: int,
    what: str,
    where: str,
    kinds: tuple[str, ...],
) -> tuple[np.ndarray, dict] | None:
    """Vertex attribute `name` of the primitive at JSON path `where` (None if absent), checked
    to be one of `kinds` with `count` elements (any count if negative); also returns the
    accessor's JSON (component type, normalized)."""
    index = doc.ref(attrs, name, f"{where}.attributes", "accessors")
    if index is None:
        return None
    acc, _ = accessor_info(doc, index, f"{what} {name}")
    if acc.get("type") not in kinds:
        raise doc.fail(
            f"{what}: {name} must be {' or '.join(kinds)} ({describe_accessor(acc, index)})"
        )
    data = read_accessor(doc, index, f"{what} {name}")
    if count >= 0 and len(data) != count:
        raise doc.fail(f"{what}: {name} has {len(data)} elements but POSITION has {count}")
    return data, acc | {"index": index}


def _required_attribute(
    doc: GltfDocument,
    attrs: dict,
    name: str,
    count: int,
    what: str,
    where: str,
    kinds: tuple[str, ...],
) -> tuple[np.ndarray, dict]:
    """`_attribute`, FormatError when the primitive has none."""
    got = _attribute(doc, attrs, name, count, what, where, kinds)
    if got is None:
        raise doc.fail(f"{what} has no {name}")
    return got


def _influences(
    doc: GltfDocument, attrs: dict, count: int, skin_joints: np.ndarray, what: str, where: str
) -> tuple[np.ndarray, np.ndarray]:
    """(joints (V, K) uint16 skeleton indices, weights (V, K) float32 normalized)."""
    sets = []
    for n in range(2):
        j_name, w_name = f"JOINTS_{n}", f"WEIGHTS_{n}"
        has_j, has_w = attrs.get(j_name) is not None, attrs.get(w_name) is not None
        if not has_j and not has_w:
            break
        if not has_j or not has_w:
            raise doc.fail(f"{what}: JOINTS_{n} and WEIGHTS_{n} must come together")
        j, ja = _required_attribute(doc, attrs, j_name, count, what, where, ("VEC4",))
        if ja.get("componentType") not in (5121, 5123) or ja.get("normalized") is True:
            raise doc.fail(
                f"{what}: JOINTS_{n} must be UNSIGNED_BYTE or UNSIGNED_SHORT "
                f"({describe_accessor(ja, ja['index'])})"
            )
        w, wa = _required_attribute(doc, attrs, w_name, count, what, where, ("VEC4",))
        if not (
            wa.get("componentType") == 5126
            or (wa.get("componentType") in (5121, 5123) and wa.get("normalized") is True)
        ):
            raise doc.fail(
                f"{what}: WEIGHTS_{n} must be FLOAT or normalized UNSIGNED_BYTE/UNSIGNED_SHORT "
                f"({describe_accessor(wa, wa['index'])})"
            )
        sets.append((j.astype(np.int64), w.astype(np.float64)))
    if not sets:
        raise doc.fail(f"{what}: a skinned mesh needs JOINTS_0 and WEIGHTS_0")
    joints = np.concatenate([s[0] for s in sets], axis=1)
    weights = np.concatenate([s[1] for s in sets], axis=1)
    weights = np.where(weights > 0, weights, 0.0)
    used = weights > 0
    if np.any(joints[used] >= len(skin_joints)):
        bad = int(joints[used].max())
        raise doc.fail(
            f"{what}: joint index {bad} is out of range (the skin has {len(skin_joints)} joints)"
        )
    joints = np.where(used, joints, 0)
    mapped = skin_joints[np.clip(joints, 0, len(skin_joints) - 1)]
    total = weights.sum(axis=1, keepdims=True)
    empty = total[:, 0] <= 0
    weights = np.where(total > 0, weights / np.where(total > 0, total, 1.0), 0.0)
    weights[empty, 0] = 1.0  # an unweighted vertex follows the skin's first joint
    mapped = np.where(weights > 0, mapped, 0)
    return mapped.astype(np.uint16), weights.astype(np.float32)


def _vertex_colors(
    doc: GltfDocument, attrs: dict, count: int, what: str, where: str
) -> np.ndarray | None:
    """COLOR_0 as (V, 4) float32 linear RGBA (alpha 1 for VEC3), or None."""
    got = _attribute(doc, attrs, "COLOR_0", count, what, where, ("VEC3", "VEC4"))
    if got is None:
        return None
    data, acc = got
    component = acc.get("componentType")
    if not (component == 5126 or (component in (5121, 5123) and acc.get("normalized") is True)):
        raise doc.fail(
            f"{what}: COLOR_0 must be FLOAT or normalized UNSIGNED_BYTE/UNSIGNED_SHORT "
            f"({describe_accessor(acc, acc['index'])})"
        )
    colors = np.ones((count, 4), dtype=np.float32)
    colors[:, : data.shape[1]] = np.clip(data, 0.0, 1.0)
    return colors


def morph_target_names(doc: GltfDocument, mi: int, mesh: dict, mesh_name: str) -> tuple[str, ...]:
    """The morph target names of mesh `mi`: its `extras.targetNames` when that is one unique
    string per target of its first primitive, else the names of those targets' POSITION
    accessors when each has its own (some exporters name them so; Blender's importer reads
    them too), else "<mesh name>.target<m>"."""
    prims = doc.objects(mesh, "primitives", f"meshes[{mi}]")
    targets = doc.objects(prims[0], "targets", f"meshes[{mi}].primitives[0]") if prims else []
    count = len(targets)
    extras = mesh.get("extras")
    names = extras.get("targetNames") if type(extras) is dict else None
    if type(names) is list and _unique_names(names, count):
        return tuple(str(n) for n in names)
    accessors = doc.table("accessors")
    position = [t.get("POSITION") for t in targets]
    named = [
        accessors[i].get("name") if type(i) is int and 0 <= i < len(accessors) else None
        for i in position
    ]
    if _unique_names(named, count):
        return tuple(str(n) for n in named)
    return tuple(f"{mesh_name}.target{m}" for m in range(count))


def _unique_names(names: object, count: int) -> bool:
    """True when `names` is a list of `count` distinct non-empty strings."""
    return (
        type(names) is list
        and len(names) == count
        and all(type(n) is str and n for n in names)
        and len(set(names)) == count
    )


def morph_default_weights(
    doc: GltfDocument, mi: int, mesh: dict, node: dict, ni: int, count: int
) -> np.ndarray:
    """(M,) float32 default morph weights of mesh `mi` placed by node `ni`: the node's
    `weights`, else the mesh's, else zeros (glTF: the node's override the mesh's)."""
    for owner, where in ((node, f"nodes[{ni}]"), (mesh, f"meshes[{mi}]")):
        if owner.get("weights") is not None:
            values = doc.nums(owner, "weights", where, count)
            return np.asarray(values, dtype=np.float32).reshape(count)
    return np.zeros(count, np.float32)


def _morph_targets(
    doc: GltfDocument,
    prim: dict,
    count: int,
    what: str,
    where: str,
    linear: np.ndarray,
    base_normals: np.ndarray | None,
    base_tangents: np.ndarray | None,
    names: tuple[str, ...],
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """(position deltas, normal deltas, tangent deltas), each (M, V, 3) float64 or None, of
    the primitive's `targets` in model space: positions through `linear` (3, 3); normals
    through its inverse transpose and tangents through it, divided by the length the
    untransformed unit base normal / tangent (V, 3) takes there, so that normalize(base +
    sum w delta) after the transform is the transform of the file's morphed direction."""
    targets = doc.objects(prim, "targets", where)
    if not targets:
        return None, None, None
    if len(targets) != len(names):
        raise doc.fail(
            f"{what} has {len(targets)} morph targets but the mesh's first primitive has "
            f"{len(names)}; every primitive of a mesh needs the same number"
        )
    m = len(targets)
    if m * count > MAX_MORPH_VALUES:  # targets may share one accessor: bound what is allocated
        raise doc.fail(
            f"{what}: {m} morph targets x {count} vertices is more than {MAX_MORPH_VALUES} "
            "target vertices; drop unused targets or split the mesh"
        )
    positions = np.zeros((m, count, 3))
    normals = np.zeros((m, count, 3)) if base_normals is not None else None
    tangents = np.zeros((m, count, 3)) if base_tangents is not None else None
    normal_map = np.linalg.inv(linear)  # row vectors: n @ inv(A) is A^-T n
    normal_scale = _lengths(base_normals @ normal_map) if base_normals is not None else None
    tangent_scale = _lengths(base_tangents @ linear.T) if base_tangents is not None else None
    any_normal = any_tangent = False
    for t, target in enumerate(targets):
        tw = f"{where}.targets[{t}]"
        tt = f"{what} morph target {t} ({names[t]})"
        for key, array in (("POSITION", positions), ("NORMAL", normals), ("TANGENT", tangents)):
            got = _attribute(doc, target, key, count, tt, tw, ("VEC3",))
            if got is None:
                continue
            if array is None:  # a NORMAL / TANGENT delta of a primitive without that attribute
                continue  # the spec has nothing to add it to; glTF viewers drop it too
            array[t] = got[0]
            any_normal |= key == "NORMAL"
            any_tangent |= key == "TANGENT"
    positions = positions @ linear.T
    if normals is not None and normal_scale is not None:
        normals = (normals @ normal_map) / normal_scale[None, :, None]
    if tangents is not None and tangent_scale is not None:
        tangents = (tangents @ linear.T) / tangent_scale[None, :, None]
    return positions, normals if any_normal else None, tangents if any_tangent else None


def _lengths(v: np.ndarray) -> np.ndarray:
    """(V,) lengths of the rows of `v` (V, 3), 1 where a row is degenerate."""
    n = np.linalg.norm(v, axis=1)
    return np.where(n > 1e-20, n, 1.0)


def read_primitive(
    doc: GltfDocument,
    mi: int,
    pi: int,
    prim: dict,
    skin_joints: np.ndarray | None,
    xform: np.ndarray,
    rigid: int,
    cache: dict,
    morph_names: tuple[str, ...] = (),
    morph_defaults: np.ndarray | None = None,
) -> SkinnedMesh | None:
    """Primitive `pi` of mesh `mi` as a SkinnedMesh (None for points and lines): skinned by
    the skeleton joints `skin_joints` (J_skin,), or bound rigidly to joint `rigid` when that is
    None; its vertices taken into bind-pose model space by `xform` (4, 4). Its morph targets
    get the mesh's target names `morph_names` (M,) and default weights `morph_defaults`
    (M,) (`morph_target_names`, `morph_default_weights`)."""
    what = f"mesh {mi} primitive {pi}"
    where = f"meshes[{mi}].primitives[{pi}]"
    top = rigid if skin_joints is None else int(skin_joints.max(initial=0))
    if top > MAX_MESH_JOINT:
        raise doc.fail(
            f"{what} is bound to joint {top}, but a mesh's joint indices end at {MAX_MESH_JOINT} "
            "(16 bits); the skeleton is too large to skin meshes"
        )
    attrs = doc.obj(prim, "attributes", where)
    if attrs is None:
        raise doc.fail(f"{what} has no POSITION")
    pos = _required_attribute(doc, attrs, "POSITION", -1, what, where, ("VEC3",))[0]
    pos = pos.astype(np.float64)
    count = len(pos)
    faces = _triangles(doc, prim, count, where, what)
    if faces is None:
        return None
    normal = _attribute(doc, attrs, "NORMAL", count, what, where, ("VEC3",))
    nrm = None if normal is None else normal[0].astype(np.float64)
    tangent = _attribute(doc, attrs, "TANGENT", count, what, where, ("VEC4",))
    tan = None if tangent is None else tangent[0].astype(np.float64)
    morph_deltas = _morph_targets(
        doc, prim, count, what, where, xform[:3, :3],
        None if nrm is None else _unit_rows(nrm), None if tan is None else _unit_rows(tan[:, :3]),
        morph_names,
    )  # fmt: skip
    if skin_joints is not None:
        joints, weights = _influences(doc, attrs, count, skin_joints, what, where)
    else:
        joints = np.full((count, 1), rigid, dtype=np.uint16)
        weights = np.ones((count, 1), dtype=np.float32)
    pos = pos @ xform[:3, :3].T + xform[:3, 3]
    if nrm is not None:
        nrm = nrm @ np.linalg.inv(xform[:3, :3])  # the inverse transpose, for row vectors
    if nrm is None:
        normals = vertex_normals(pos, faces)
    else:
        ln = np.linalg.norm(nrm, axis=1, keepdims=True)
        normals = np.where(ln > 1e-20, nrm / np.where(ln > 1e-20, ln, 1), [0, 1, 0])
    material = read_material(doc, doc.ref(prim, "material", where, "materials"), cache)
    uvs = None
    uv_set = f"TEXCOORD_{material.tex_coord}"
    got = _attribute(doc, attrs, uv_set, count, what, where, ("VEC2",))
    if got is not None:
        uv = got[0].astype(np.float64)
        if material.uv_matrix is not None:  # KHR_texture_transform, exact when baked: affine
            m = material.uv_matrix
            uv = uv @ m[:2, :2].T + m[:2, 2]
        uvs = _float32(doc, uv, f"{what} {uv_set} after KHR_texture_transform")
    colors = _vertex_colors(doc, attrs, count, what, where)
    tangents = None
    if tan is not None:
        moved = _unit_rows(tan[:, :3]) @ xform[:3, :3].T
        handed = np.where(tan[:, 3:] < 0, -1.0, 1.0) * np.sign(np.linalg.det(xform[:3, :3]))
        tangents = np.concatenate([_unit_rows(moved), handed], axis=1).astype(np.float32)
    morph_positions, morph_normals, morph_tangents = morph_deltas
    if morph_positions is not None:
        morph_positions = _float32(doc, morph_positions, f"{what} morph POSITION in model space")
    return SkinnedMesh(
        name=f"mesh{mi}",
        positions=_float32(doc, pos, f"{what} POSITION in model space"),
        normals=normals.astype(np.float32),
        faces=faces,
        joints=joints,
        weights=weights,
        uvs=uvs,
        base_color=material.color,
        base_color_texture=material.texture,
        colors=colors,
        tangents=tangents,
        morph_positions=morph_positions,
        morph_normals=None if morph_normals is None else morph_normals.astype(np.float32),
        morph_tangents=None if morph_tangents is None else morph_tangents.astype(np.float32),
        morph_names=morph_names if morph_positions is not None else (),
        morph_default_weights=(
            morph_defaults
            if morph_positions is not None and morph_defaults is not None
            else np.zeros(0, np.float32)
        ),
    )


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """The rows of `v` (V, 3) scaled to unit length (degenerate rows left as they are)."""
    return v / _lengths(v)[:, None]


def _float32(doc: GltfDocument, values: np.ndarray, what: str) -> np.ndarray:
    """`values` as float32, FormatError if a huge transform took them beyond float32's range
    (finite float32 data times finite matrices can still overflow)."""
    if values.size and not np.abs(values).max() < 3.0e38:
        raise doc.fail(f"{what}: values reach {np.abs(values).max():g}, beyond float32")
    return values.astype(np.float32)
