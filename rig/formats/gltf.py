"""glTF 2.0 (.glb and .gltf) characters: skins, skinned meshes, materials and animations.

The JSON is parsed by pygltflib; the container (GLB chunks), buffers, accessors and every
bound are checked here so that a broken file raises `FormatError` naming it (trimesh is not
used: it drops skins).

Model space of the returned `Character` is glTF's scene space: joint world transforms include
the transforms of the skeleton root's ancestors (baked into the root's rest transform), and
skinned vertex data is used as stored (the spec ignores the skinned mesh node's transform).
Unskinned mesh nodes are bound rigidly to their nearest ancestor joint (the node transform is
baked into their positions); a file without skins gets one joint per node.
"""

from __future__ import annotations

import base64
import io
import json
import struct
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.animation import Animation, Channel
from rig.character import Character, SkinnedMesh
from rig.errors import FormatError
from rig.skeleton import Skeleton
from rig.transforms import matrix_to_trs, quat_mul, quat_normalize, trs_to_matrix

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

_COMPONENT = {
    5120: np.dtype("i1"),
    5121: np.dtype("u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
# type -> (columns, rows)
_TYPE = {
    "SCALAR": (1, 1),
    "VEC2": (1, 2),
    "VEC3": (1, 3),
    "VEC4": (1, 4),
    "MAT2": (2, 2),
    "MAT3": (3, 3),
    "MAT4": (4, 4),
}
_NORMALIZE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}

# Required extensions the loader can honour (ignoring their visual effect is harmless here).
SUPPORTED_REQUIRED = frozenset(
    {
        "KHR_mesh_quantization",
        "KHR_materials_unlit",
        "KHR_texture_transform",
        "KHR_materials_emissive_strength",
        "KHR_materials_ior",
        "KHR_materials_specular",
    }
)


def _err(path: Path, msg: str) -> FormatError:
    return FormatError(f"{path}: {msg}")


# ----------------------------------------------------------------------------- container


@dataclass
class GltfDocument:
    """A parsed glTF file: the pygltflib object model, its buffers and where it came from."""

    path: Path
    gltf: object  # pygltflib.GLTF2
    buffers: list[bytes]


def _parse_glb(path: Path, data: bytes) -> tuple[str, bytes | None]:
    """JSON text and the BIN chunk (or None) of a GLB container."""
    if len(data) < 12:
        raise _err(path, f"truncated GLB: {len(data)} bytes, a GLB header needs 12")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise _err(path, f"not a GLB file (magic {magic!r}, expected b'glTF')")
    if version != 2:
        raise _err(path, f"GLB version {version} is not supported (only glTF 2.0)")
    if length > len(data):
        raise _err(path, f"truncated GLB: header says {length} bytes, the file has {len(data)}")
    if length < 20:
        raise _err(path, f"bad GLB length {length} in the header")
    json_text: str | None = None
    bin_chunk: bytes | None = None
    offset = 12
    while offset < length:
        if offset + 8 > length:
            raise _err(path, f"truncated GLB: chunk header at byte {offset} cut off")
        chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if start + chunk_len > length:
            raise _err(
                path,
                f"truncated GLB: chunk at byte {offset} needs {chunk_len} bytes, "
                f"{length - start} remain",
            )
        chunk = data[start : start + chunk_len]
        if json_text is None:
            if chunk_type != CHUNK_JSON:
                raise _err(path, "bad GLB: the first chunk is not JSON")
            try:
                json_text = chunk.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise _err(path, f"bad GLB: the JSON chunk is not UTF-8 ({exc})") from None
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            bin_chunk = chunk
        offset = start + ((chunk_len + 3) & ~3)
    if json_text is None:
        raise _err(path, "bad GLB: no JSON chunk")
    return json_text, bin_chunk


def _load_uri(path: Path, uri: str, what: str) -> bytes:
    if uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        try:
            if head.endswith(";base64"):
                return base64.b64decode(payload, validate=False)
            return urllib.parse.unquote_to_bytes(payload)
        except ValueError as exc:
            raise _err(path, f"{what}: bad data URI ({exc})") from None
    target = path.parent / urllib.parse.unquote(uri)
    try:
        return target.read_bytes()
    except FileNotFoundError:
        raise _err(path, f"{what} file {target} is missing (referenced as {uri!r})") from None
    except OSError as exc:
        raise _err(path, f"{what} file {target}: {exc.strerror or exc}") from None


def read_document(path: str | Path) -> GltfDocument:
    """Parse a .glb or .gltf file and load its buffers; FormatError on any container problem."""
    import pygltflib

    path = Path(path)
    data = path.read_bytes()
    bin_chunk = None
    if data[:4] == GLB_MAGIC or path.suffix.lower() == ".glb":
        json_text, bin_chunk = _parse_glb(path, data)
    else:
        try:
            json_text = data.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise _err(path, "not a glTF file (neither GLB nor UTF-8 JSON)") from None
    try:
        raw = json.loads(json_text)
    except json.JSONDecodeError as exc:
        raise _err(path, f"bad glTF JSON: {exc}") from None
    if not isinstance(raw, dict) or "asset" not in raw:
        raise _err(path, "not a glTF file (no 'asset' object in the JSON)")
    version = str(raw.get("asset", {}).get("version", ""))
    if not version.startswith("2"):
        raise _err(path, f"glTF version {version!r} is not supported (only 2.0)")
    try:
        gltf = pygltflib.GLTF2.from_json(json_text)
    except Exception as exc:  # pygltflib raises assorted errors on schema problems
        raise _err(path, f"bad glTF JSON structure: {exc}") from None
    unsupported = sorted(set(gltf.extensionsRequired or []) - SUPPORTED_REQUIRED)
    if unsupported:
        raise _err(
            path,
            f"requires the unsupported extension(s) {', '.join(unsupported)}; "
            "re-export without them (e.g. `gltf-transform copy` to decompress Draco/meshopt)",
        )
    buffers: list[bytes] = []
    for i, buf in enumerate(gltf.buffers or []):
        if buf.uri is None:
            if i != 0 or bin_chunk is None:
                raise _err(path, f"buffer {i} has no uri and there is no GLB BIN chunk")
            blob = bin_chunk
        else:
            blob = _load_uri(path, buf.uri, f"buffer {i}")
        length = buf.byteLength or 0
        if len(blob) < length:
            raise _err(
                path, f"buffer {i} has {len(blob)} bytes but byteLength says {length} (truncated?)"
            )
        buffers.append(blob)
    return GltfDocument(path, gltf, buffers)


# ----------------------------------------------------------------------------- accessors


def _view_bytes(doc: GltfDocument, view_index: int, what: str) -> tuple[bytes, int, int | None]:
    """(buffer, offset of the view in it, byteStride) after checking the view's bounds."""
    views = doc.gltf.bufferViews or []
    if not 0 <= view_index < len(views):
        raise _err(doc.path, f"{what}: bufferView {view_index} does not exist")
    view = views[view_index]
    if view.buffer is None or not 0 <= view.buffer < len(doc.buffers):
        raise _err(doc.path, f"{what}: bufferView {view_index} names missing buffer {view.buffer}")
    buf = doc.buffers[view.buffer]
    start = view.byteOffset or 0
    if start < 0 or view.byteLength is None or start + view.byteLength > len(buf):
        raise _err(
            doc.path,
            f"{what}: bufferView {view_index} (bytes {start}..{start + (view.byteLength or 0)}) "
            f"is outside buffer {view.buffer} ({len(buf)} bytes)",
        )
    return buf, start, view.byteStride


def _read_strided(
    doc: GltfDocument,
    view_index: int,
    byte_offset: int,
    count: int,
    dtype: np.dtype,
    cols: int,
    rows: int,
    what: str,
) -> np.ndarray:
    """(count, cols * rows) raw components, column-major per element, copied out of the view."""
    buf, view_start, stride = _view_bytes(doc, view_index, what)
    view_len = doc.gltf.bufferViews[view_index].byteLength
    size = dtype.itemsize
    col_bytes = rows * size
    col_stride = (col_bytes + 3) & ~3 if cols > 1 else col_bytes  # matrix columns: 4-aligned
    elem_bytes = col_stride * (cols - 1) + col_bytes
    stride = stride or ((elem_bytes + 3) & ~3 if cols > 1 else elem_bytes)
    if count == 0:
        return np.zeros((0, cols * rows), dtype=dtype)
    end = byte_offset + stride * (count - 1) + elem_bytes
    if byte_offset < 0 or end > view_len:
        raise _err(
            doc.path,
            f"{what}: needs bytes {byte_offset}..{end} of bufferView {view_index}, "
            f"which has only {view_len} (accessor out of bounds)",
        )
    arr = np.ndarray(
        shape=(count, cols, rows),
        dtype=dtype,
        buffer=buf,
        offset=view_start + byte_offset,
        strides=(stride, col_stride, size),
    )
    return arr.reshape(count, cols * rows).copy()


def read_accessor(doc: GltfDocument, index: int, what: str = "accessor") -> np.ndarray:
    """Accessor `index` as an array (count, n) (SCALAR gives (count,)); normalized integer
    accessors become float64 in [0, 1] / [-1, 1]; sparse substitution applied."""
    accessors = doc.gltf.accessors or []
    what = f"{what} (accessor {index})"
    if index is None or not 0 <= index < len(accessors):
        raise _err(doc.path, f"{what} does not exist")
    acc = accessors[index]
    if acc.componentType not in _COMPONENT:
        raise _err(doc.path, f"{what}: unknown componentType {acc.componentType}")
    if acc.type not in _TYPE:
        raise _err(doc.path, f"{what}: unknown type {acc.type!r}")
    dtype = _COMPONENT[acc.componentType]
    cols, rows = _TYPE[acc.type]
    n = cols * rows
    count = int(acc.count or 0)
    if acc.bufferView is not None:
        out = _read_strided(
            doc, acc.bufferView, acc.byteOffset or 0, count, dtype, cols, rows, what
        )
    else:
        out = np.zeros((count, n), dtype=dtype)
    sparse = acc.sparse
    if sparse is not None and (sparse.count or 0) > 0:
        k = int(sparse.count)
        si = sparse.indices
        if si.componentType not in (5121, 5123, 5125):
            raise _err(doc.path, f"{what}: sparse indices componentType {si.componentType}")
        idx = _read_strided(
            doc,
            si.bufferView,
            si.byteOffset or 0,
            k,
            _COMPONENT[si.componentType],
            1,
            1,
            what + " sparse indices",
        )[:, 0].astype(np.int64)
        if np.any(idx >= count):
            raise _err(doc.path, f"{what}: sparse index {int(idx.max())} >= count {count}")
        vals = _read_strided(
            doc,
            sparse.values.bufferView,
            sparse.values.byteOffset or 0,
            k,
            dtype,
            cols,
            rows,
            what + " sparse values",
        )
        out[idx] = vals
    if acc.normalized and acc.componentType in _NORMALIZE:
        out = np.maximum(out.astype(np.float64) / _NORMALIZE[acc.componentType], -1.0)
    return out[:, 0] if n == 1 else out


def _mat4(cols: np.ndarray) -> np.ndarray:
    """Column-major (..., 16) -> (..., 4, 4) for column vectors."""
    return np.swapaxes(np.asarray(cols, dtype=np.float64).reshape(*cols.shape[:-1], 4, 4), -1, -2)


# ----------------------------------------------------------------------------- nodes


def _node_local(node) -> np.ndarray:
    if node.matrix is not None and len(node.matrix) == 16:
        return _mat4(np.asarray(node.matrix, dtype=np.float64))
    t = node.translation if node.translation is not None else [0.0, 0.0, 0.0]
    r = node.rotation if node.rotation is not None else [0.0, 0.0, 0.0, 1.0]
    s = node.scale if node.scale is not None else [1.0, 1.0, 1.0]
    return trs_to_matrix(
        np.asarray(t, float), quat_normalize(np.asarray(r, float)), np.asarray(s, float)
    )


def _node_parents(doc: GltfDocument) -> np.ndarray:
    nodes = doc.gltf.nodes or []
    parents = np.full(len(nodes), -1, dtype=np.int64)
    for i, node in enumerate(nodes):
        for c in node.children or []:
            if not 0 <= c < len(nodes):
                raise _err(doc.path, f"node {i} has child {c}, which does not exist")
            if parents[c] >= 0:
                raise _err(doc.path, f"node {c} has two parents ({parents[c]} and {i})")
            parents[c] = i
    # a cycle would make the walk up from some node never end
    for i in range(len(nodes)):
        j, steps = i, 0
        while j >= 0:
            j = parents[j]
            steps += 1
            if steps > len(nodes):
                raise _err(doc.path, f"the node hierarchy has a cycle through node {i}")
    return parents


def _node_worlds(local: np.ndarray, parents: np.ndarray) -> np.ndarray:
    world = np.empty_like(local)
    done = np.zeros(len(local), dtype=bool)

    def solve(i: int) -> np.ndarray:
        stack = []
        while i >= 0 and not done[i]:
            stack.append(i)
            i = int(parents[i])
        for k in reversed(stack):
            p = int(parents[k])
            world[k] = local[k] if p < 0 else world[p] @ local[k]
            done[k] = True
        return world

    for i in range(len(local)):
        if not done[i]:
            solve(i)
    return world


def _ancestors(parents: np.ndarray, i: int) -> list[int]:
    """Root-first path of nodes from the root down to i (inclusive)."""
    out = []
    while i >= 0:
        out.append(i)
        i = int(parents[i])
    return out[::-1]


def _unique_names(doc: GltfDocument, nodes: list[int]) -> list[str]:
    names: list[str] = []
    seen: set[str] = set()
    for i in nodes:
        base = doc.gltf.nodes[i].name or f"node{i}"
        name = base
        if name in seen:
            name = f"{base}_{i}"
        seen.add(name)
        names.append(name)
    return names


# ----------------------------------------------------------------------------- meshes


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


def _triangles(doc: GltfDocument, prim, count: int, what: str) -> np.ndarray | None:
    mode = 4 if prim.mode is None else prim.mode
    if prim.indices is not None:
        idx = read_accessor(doc, prim.indices, what + " indices").astype(np.int64).reshape(-1)
    else:
        idx = np.arange(count, dtype=np.int64)
    if len(idx) and (idx.min() < 0 or idx.max() >= count):
        raise _err(doc.path, f"{what}: vertex index {int(idx.max())} >= vertex count {count}")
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


def _image(doc: GltfDocument, image_index: int, cache: dict) -> np.ndarray | None:
    if image_index in cache:
        return cache[image_index]
    from PIL import Image

    images = doc.gltf.images or []
    if not 0 <= image_index < len(images):
        raise _err(doc.path, f"image {image_index} does not exist")
    img = images[image_index]
    if img.bufferView is not None:
        buf, start, _ = _view_bytes(doc, img.bufferView, f"image {image_index}")
        blob = buf[start : start + doc.gltf.bufferViews[img.bufferView].byteLength]
    elif img.uri:
        blob = _load_uri(doc.path, img.uri, f"image {image_index}")
    else:
        cache[image_index] = None
        return None
    try:
        with Image.open(io.BytesIO(blob)) as im:
            rgba = np.asarray(im.convert("RGBA"), dtype=np.uint8).copy()
    except Exception as exc:  # Pillow raises many types for undecodable data
        raise _err(doc.path, f"image {image_index} cannot be decoded ({exc})") from None
    cache[image_index] = rgba
    return rgba


def _material(doc: GltfDocument, index: int | None, cache: dict):
    color = np.array([0.8, 0.8, 0.8, 1.0], dtype=np.float32)
    texture = None
    mats = doc.gltf.materials or []
    if index is None or not 0 <= index < len(mats):
        return color, texture
    pbr = mats[index].pbrMetallicRoughness
    if pbr is not None:
        if pbr.baseColorFactor is not None:
            color = np.asarray(pbr.baseColorFactor, dtype=np.float32)
        info = pbr.baseColorTexture
        if info is not None and info.index is not None:
            textures = doc.gltf.textures or []
            if not 0 <= info.index < len(textures):
                raise _err(doc.path, f"material {index}: texture {info.index} does not exist")
            source = textures[info.index].source
            if source is not None:
                texture = _image(doc, source, cache)
    return color, texture


def _influences(
    doc: GltfDocument, attrs, count: int, skin_joints: np.ndarray, what: str
) -> tuple[np.ndarray, np.ndarray]:
    """(joints (V, K) uint16 skeleton indices, weights (V, K) float32 normalized)."""
    sets = []
    for n in range(2):
        j_acc = getattr(attrs, f"JOINTS_{n}", None)
        w_acc = getattr(attrs, f"WEIGHTS_{n}", None)
        if j_acc is None and w_acc is None:
            break
        if j_acc is None or w_acc is None:
            raise _err(doc.path, f"{what}: JOINTS_{n} and WEIGHTS_{n} must come together")
        jt = (
            doc.gltf.accessors[j_acc].componentType
            if 0 <= j_acc < len(doc.gltf.accessors)
            else None
        )
        if jt not in (5121, 5123):
            raise _err(doc.path, f"{what}: JOINTS_{n} must be UNSIGNED_BYTE or UNSIGNED_SHORT")
        wa = doc.gltf.accessors[w_acc] if 0 <= w_acc < len(doc.gltf.accessors) else None
        if wa is None or not (
            wa.componentType == 5126 or (wa.componentType in (5121, 5123) and wa.normalized)
        ):
            raise _err(
                doc.path,
                f"{what}: WEIGHTS_{n} must be FLOAT or normalized UNSIGNED_BYTE/UNSIGNED_SHORT",
            )
        j = read_accessor(doc, j_acc, f"{what} JOINTS_{n}").reshape(-1, 4).astype(np.int64)
        w = read_accessor(doc, w_acc, f"{what} WEIGHTS_{n}").reshape(-1, 4).astype(np.float64)
        if len(j) != count or len(w) != count:
            raise _err(doc.path, f"{what}: JOINTS_{n}/WEIGHTS_{n} count differs from POSITION")
        sets.append((j, w))
    joints = np.concatenate([s[0] for s in sets], axis=1)
    weights = np.concatenate([s[1] for s in sets], axis=1)
    weights = np.where(np.isfinite(weights) & (weights > 0), weights, 0.0)
    used = weights > 0
    if np.any(joints[used] >= len(skin_joints)):
        bad = int(joints[used].max())
        raise _err(
            doc.path,
            f"{what}: joint index {bad} is out of range (the skin has {len(skin_joints)} joints)",
        )
    joints = np.where(used, joints, 0)
    mapped = skin_joints[np.clip(joints, 0, len(skin_joints) - 1)]
    total = weights.sum(axis=1, keepdims=True)
    empty = total[:, 0] <= 0
    weights = np.where(total > 0, weights / np.where(total > 0, total, 1.0), 0.0)
    weights[empty, 0] = 1.0  # an unweighted vertex follows the skin's first joint
    mapped = np.where(weights > 0, mapped, 0)
    return mapped.astype(np.uint16), weights.astype(np.float32)


# ----------------------------------------------------------------------------- loading


def load_gltf(path: str | Path) -> Character:
    """A `Character` from a .glb/.gltf file (see the module docstring for the model space)."""
    doc = read_document(path)
    try:
        return _load_document(doc)
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
        # a required property missing (None) or of the wrong type somewhere in the JSON
        raise _err(
            doc.path, f"malformed glTF: a property is missing or has the wrong type ({exc})"
        ) from None


def _load_document(doc: GltfDocument) -> Character:
    path = doc.path
    g = doc.gltf
    nodes = g.nodes or []
    parents = _node_parents(doc)
    local = np.stack([_node_local(n) for n in nodes]) if nodes else np.zeros((0, 4, 4))
    world = _node_worlds(local, parents)
    skins = g.skins or []

    # --- which nodes become joints
    if skins:
        joint_nodes: list[int] = []
        for si, skin in enumerate(skins):
            for n in skin.joints or []:
                if not 0 <= n < len(nodes):
                    raise _err(doc.path, f"skin {si} names node {n}, which does not exist")
                if n not in joint_nodes:
                    joint_nodes.append(n)
        if not joint_nodes:
            raise _err(doc.path, "the skin has no joints")
        paths = [_ancestors(parents, n) for n in joint_nodes]
        common = 0
        while all(len(p) > common for p in paths) and len({p[common] for p in paths}) == 1:
            common += 1
        # everything from the common ancestor down (or from each root if there is none); an
        # animated ancestor of it (root motion on an "Armature" node) joins the skeleton too
        top = max(common - 1, 0)
        animated = {
            ch.target.node
            for a in g.animations or []
            for ch in a.channels or []
            if ch.target is not None and ch.target.path in ("translation", "rotation", "scale")
        }
        above = [k for k in range(top) if paths[0][k] in animated]
        if above:
            top = above[0]
        included = set()
        for p in paths:
            included.update(p[top:])
    else:
        scene_index = g.scene if g.scene is not None else 0
        scenes = g.scenes or []
        roots = (
            scenes[scene_index].nodes
            if 0 <= scene_index < len(scenes)
            else [i for i in range(len(nodes)) if parents[i] < 0]
        )
        included = set()
        stack = list(roots or [])
        while stack:
            i = stack.pop()
            included.add(i)
            stack.extend(nodes[i].children or [])
        if not included:
            raise _err(doc.path, "has no nodes to build a skeleton from")
    order_nodes = sorted(included)
    position = {n: k for k, n in enumerate(order_nodes)}
    sk_parents = [position.get(int(parents[n]), -1) for n in order_nodes]
    rest_local = np.stack(
        [local[n] if sk_parents[k] >= 0 else world[n] for k, n in enumerate(order_nodes)]
    )  # a skeleton root carries its ancestors' transforms
    t, q, s = matrix_to_trs(rest_local)
    bind_world = world[order_nodes].copy()
    if skins:
        for si, skin in enumerate(reversed(skins)):  # the first skin wins on conflicts
            sj = skin.joints or []
            if skin.inverseBindMatrices is not None:
                ibm = read_accessor(
                    doc, skin.inverseBindMatrices, f"skin {len(skins) - 1 - si} inverseBindMatrices"
                )
                if ibm.shape != (len(sj), 16):
                    raise _err(
                        doc.path,
                        f"skin {len(skins) - 1 - si}: inverseBindMatrices must be {len(sj)} MAT4",
                    )
                mats = _mat4(ibm)
            else:
                mats = np.broadcast_to(np.eye(4), (len(sj), 4, 4))
            for k, n in enumerate(sj):
                try:
                    bind_world[position[n]] = np.linalg.inv(mats[k])
                except np.linalg.LinAlgError:
                    raise _err(
                        doc.path, f"inverse bind matrix of joint node {n} is singular"
                    ) from None
    # Exporters often put the whole rig under a node (Z-up to Y-up, armature scale) that the
    # inverse bind matrices do not include: then every skin joint's rest @ inverse bind is the
    # same matrix C. Baking C into the skinned vertices (and out of the inverse binds) makes the
    # bind mesh the mesh seen at the rest pose, with an identity palette; skinning is unchanged.
    bake = np.eye(4)
    if skins:
        skin_nodes = [n for skin in skins for n in (skin.joints or [])]
        rb = np.stack([world[n] @ np.linalg.inv(bind_world[position[n]]) for n in skin_nodes])
        size = max(1.0, float(np.abs(rb[:, :3, 3]).max()))
        if np.allclose(rb, rb[0], atol=1e-4 * size, rtol=0) and abs(np.linalg.det(rb[0])) > 1e-12:
            bake = rb[0]
            for n in set(skin_nodes):
                bind_world[position[n]] = bake @ bind_world[position[n]]
    names = _unique_names(doc, order_nodes)
    skeleton, order = Skeleton.from_unordered(
        names, sk_parents, t, q, s, inverse_bind=np.linalg.inv(bind_world)
    )
    node_to_joint = {order_nodes[int(o)]: k for k, o in enumerate(order)}
    joint_rest_world = world[[order_nodes[int(o)] for o in order]]
    joint_bind_world = np.linalg.inv(skeleton.inverse_bind)

    # --- meshes
    meshes: list[SkinnedMesh] = []
    tex_cache: dict = {}
    for ni, node in enumerate(nodes):
        if node.mesh is None:
            continue
        if not 0 <= node.mesh < len(g.meshes or []):
            raise _err(doc.path, f"node {ni} names mesh {node.mesh}, which does not exist")
        mesh = g.meshes[node.mesh]
        skin_joints = None
        if node.skin is not None:
            if not 0 <= node.skin < len(skins):
                raise _err(doc.path, f"node {ni} names skin {node.skin}, which does not exist")
            skin_joints = np.array([node_to_joint[n] for n in skins[node.skin].joints], np.int64)
            vertex_xform = None
        else:
            anc = ni
            while anc >= 0 and anc not in node_to_joint:
                anc = int(parents[anc])
            rigid = node_to_joint.get(anc, 0)
            # the node's rest placement, carried into the bind pose of the joint it follows
            vertex_xform = (
                joint_bind_world[rigid] @ np.linalg.inv(joint_rest_world[rigid]) @ world[ni]
            )
        for pi, prim in enumerate(mesh.primitives or []):
            what = f"mesh {node.mesh} primitive {pi}"
            attrs = prim.attributes
            if attrs.POSITION is None:
                raise _err(doc.path, f"{what} has no POSITION")
            pos = read_accessor(doc, attrs.POSITION, what + " POSITION").astype(np.float64)
            if pos.ndim != 2 or pos.shape[1] != 3:
                raise _err(doc.path, f"{what}: POSITION must be VEC3")
            count = len(pos)
            faces = _triangles(doc, prim, count, what)
            if faces is None:
                continue
            nrm = None
            if attrs.NORMAL is not None:
                nrm = read_accessor(doc, attrs.NORMAL, what + " NORMAL").astype(np.float64)
                if nrm.shape != pos.shape:
                    raise _err(doc.path, f"{what}: NORMAL count differs from POSITION")
            if skin_joints is not None:
                joints, weights = _influences(doc, attrs, count, skin_joints, what)
                pos = pos @ bake[:3, :3].T + bake[:3, 3]
                if nrm is not None:
                    nrm = nrm @ np.linalg.inv(bake[:3, :3])
            else:
                joints = np.full((count, 1), rigid, dtype=np.uint16)
                weights = np.ones((count, 1), dtype=np.float32)
                pos = pos @ vertex_xform[:3, :3].T + vertex_xform[:3, 3]
                if nrm is not None:
                    nrm = nrm @ np.linalg.inv(vertex_xform[:3, :3])  # inverse transpose
            if nrm is None:
                normals = vertex_normals(pos, faces)
            else:
                ln = np.linalg.norm(nrm, axis=1, keepdims=True)
                normals = np.where(ln > 1e-20, nrm / np.where(ln > 1e-20, ln, 1), [0, 1, 0])
            uvs = None
            if attrs.TEXCOORD_0 is not None:
                uvs = read_accessor(doc, attrs.TEXCOORD_0, what + " TEXCOORD_0").astype(np.float32)
            color, texture = _material(doc, prim.material, tex_cache)
            name = mesh.name or f"mesh{node.mesh}"
            if len(mesh.primitives) > 1:
                name = f"{name}.{pi}"
            meshes.append(
                SkinnedMesh(
                    name=name,
                    positions=pos.astype(np.float32),
                    normals=normals.astype(np.float32),
                    faces=faces,
                    joints=joints,
                    weights=weights,
                    uvs=uvs,
                    base_color=color,
                    base_color_texture=texture,
                )
            )

    # skeleton roots carry their (non-joint) ancestors' transform in their rest pose; their
    # animation channels get it too
    baked = {
        node_to_joint[n]: world[int(parents[n])]
        for n in order_nodes
        if parents[n] >= 0 and int(parents[n]) not in position
    }
    animations = [
        _animation(doc, ai, anim, node_to_joint, skeleton, baked)
        for ai, anim in enumerate(g.animations or [])
    ]
    name = Path(path).stem
    return Character(name, skeleton, meshes, [a for a in animations if a.channels], Path(path))


def _bake_parent(path: str, values: np.ndarray, parent: np.ndarray, cubic: bool) -> np.ndarray:
    """Channel values (N, k) or (N, 3, k) of a root joint re-expressed with its baked parent
    transform `parent` (4, 4) applied: M = parent @ T R S. Exact for a parent with uniform
    scale; interpolation commutes with these linear maps (tangents take the linear part)."""
    t, q, s = matrix_to_trs(parent)
    if path == "rotation":
        return quat_mul(np.broadcast_to(q, values.shape), values)
    if path == "scale":
        return values * np.abs(s).mean()
    out = values @ parent[:3, :3].T
    if cubic:
        out[:, 1] += parent[:3, 3]  # only the values move; tangents are directions
    else:
        out += parent[:3, 3]
    return out


def _animation(
    doc: GltfDocument,
    ai: int,
    anim,
    node_to_joint: dict,
    skeleton: Skeleton,
    baked: dict[int, np.ndarray] | None = None,
) -> Animation:
    channels: list[Channel] = []
    seen: set[tuple[int, str]] = set()
    samplers = anim.samplers or []
    for ci, ch in enumerate(anim.channels or []):
        what = f"animation {ai} channel {ci}"
        target = ch.target
        if (
            target is None
            or target.node is None
            or target.path not in ("translation", "rotation", "scale")
        ):
            continue  # morph weights and pointer targets are not skeleton motion
        joint = node_to_joint.get(target.node)
        if joint is None or (joint, target.path) in seen:
            continue
        if not 0 <= ch.sampler < len(samplers):
            raise _err(doc.path, f"{what}: sampler {ch.sampler} does not exist")
        sampler = samplers[ch.sampler]
        interp = sampler.interpolation or "LINEAR"
        if interp not in ("STEP", "LINEAR", "CUBICSPLINE"):
            raise _err(doc.path, f"{what}: unknown interpolation {interp!r}")
        times = read_accessor(doc, sampler.input, what + " input").astype(np.float64).reshape(-1)
        values = read_accessor(doc, sampler.output, what + " output").astype(np.float64)
        k = 4 if target.path == "rotation" else 3
        values = values.reshape(len(values), -1)
        if values.shape[1] != k:
            raise _err(doc.path, f"{what}: {target.path} output must have {k} components")
        n = len(times)
        if interp == "CUBICSPLINE":
            if len(values) != 3 * n:
                raise _err(doc.path, f"{what}: CUBICSPLINE output needs 3 x {n} elements")
            values = values.reshape(n, 3, k)
        elif len(values) != n:
            raise _err(doc.path, f"{what}: {len(values)} output values for {n} key times")
        if n == 0:
            continue
        if not np.all(np.isfinite(times)) or not np.all(np.isfinite(values)):
            raise _err(doc.path, f"{what}: non-finite key times or values")
        # exporters sometimes repeat a key time: keep the first key of each run
        keep = np.concatenate([[True], np.diff(times) > 0])
        if not np.all(np.maximum.accumulate(times) == times):
            raise _err(doc.path, f"{what}: key times are not increasing")
        seen.add((joint, target.path))
        if baked and joint in baked:
            values = _bake_parent(target.path, values, baked[joint], interp == "CUBICSPLINE")
        channels.append(
            Channel(skeleton.names[joint], target.path, times[keep], values[keep], interp)
        )
    return Animation(anim.name or f"animation{ai}", tuple(channels))


# ----------------------------------------------------------------------------- saving


class _BinWriter:
    """Accumulates bufferViews and accessors of one GLB buffer (every view 4-byte aligned)."""

    def __init__(self, gltf) -> None:
        self.gltf = gltf
        self.blob = bytearray()

    def view(self, data: bytes, target: int | None = None) -> int:
        import pygltflib

        offset = len(self.blob)
        self.blob += data
        self.blob += b"\0" * ((4 - len(self.blob) % 4) % 4)
        self.gltf.bufferViews.append(
            pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target)
        )
        return len(self.gltf.bufferViews) - 1

    def accessor(
        self,
        array: np.ndarray,
        kind: str,
        component: int,
        target: int | None = None,
        bounds: bool = False,
        normalized: bool = False,
    ) -> int:
        import pygltflib

        arr = np.ascontiguousarray(array, dtype=_COMPONENT[component])
        count = len(arr)
        flat = arr.reshape(count, -1)
        view = self.view(arr.tobytes(), target)
        acc = pygltflib.Accessor(
            bufferView=view,
            byteOffset=0,
            componentType=component,
            count=count,
            type=kind,
            normalized=True if normalized else None,
        )
        if bounds:
            acc.min = [float(v) if component == 5126 else int(v) for v in flat.min(axis=0)]
            acc.max = [float(v) if component == 5126 else int(v) for v in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def _unit_f32(v: np.ndarray, fallback) -> np.ndarray:
    """Unit vectors as float32 whose float32 length is 1 to the validator's tolerance."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), fallback)
    return out.astype(np.float32)


def _export_influences(joints: np.ndarray, weights: np.ndarray, sets: int):
    """Merge duplicate joints, sort by weight, pad/truncate to 4 * sets slots, renormalise so
    the float32 sum is 1 and zero-weight slots have joint 0 (glTF validator rules)."""
    v, k = joints.shape
    slots = 4 * sets
    j = joints.astype(np.int64)
    w = np.where(np.isfinite(weights) & (weights > 0), weights.astype(np.float64), 0.0)
    # merge duplicates: add a later slot's weight into the first slot with the same joint
    for a in range(k):
        for b in range(a + 1, k):
            same = (j[:, a] == j[:, b]) & (w[:, b] > 0)
            w[same, a] += w[same, b]
            w[same, b] = 0.0
    order = np.argsort(-w, axis=1, kind="stable")
    j = np.take_along_axis(j, order, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    if k < slots:
        j = np.concatenate([j, np.zeros((v, slots - k), np.int64)], axis=1)
        w = np.concatenate([w, np.zeros((v, slots - k))], axis=1)
    j, w = j[:, :slots], w[:, :slots]
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    w[total[:, 0] <= 0, 0] = 1.0
    w32 = w.astype(np.float32)
    # put the float32 rounding error on the largest weight
    w32[:, 0] += (np.float32(1.0) - w32.sum(axis=1, dtype=np.float32)).astype(np.float32)
    j = np.where(w32 > 0, j, 0)
    return j.astype(np.uint16), w32


def save_gltf(
    path: str | Path,
    character: Character,
    animations: list[Animation] | None = None,
    embed_texture: bool = True,
) -> Path:
    """Write `character` (skeleton, skinned meshes, materials) and its animation clips
    (`animations`, or the character's own) as a binary glTF (.glb). Returns the path."""
    import pygltflib

    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise FormatError(f"{path}: save_gltf writes binary glTF; use a .glb file name")
    sk = character.skeleton
    anims = character.animations if animations is None else animations
    g = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="tangible-rig"),
        scene=0,
        scenes=[],
        nodes=[],
        meshes=[],
        skins=[],
        accessors=[],
        bufferViews=[],
        buffers=[],
        materials=[],
        animations=[],
    )
    w = _BinWriter(g)
    j_count = sk.num_joints
    rot = _unit_f32(sk.rest_rotations, [0.0, 0.0, 0.0, 1.0])
    for j in range(j_count):
        node = pygltflib.Node(name=sk.names[j])
        children = sk.children(j)
        if children:
            node.children = children
        t = sk.rest_translations[j]
        if np.any(t != 0):
            node.translation = [float(x) for x in t]
        if np.any(rot[j] != np.float32([0, 0, 0, 1])):
            node.rotation = [float(x) for x in rot[j]]
        s = sk.rest_scales[j]
        if np.any(s != 1):
            node.scale = [float(x) for x in s]
        g.nodes.append(node)
    roots = [j for j in range(j_count) if sk.parents[j] < 0]
    ibm = np.swapaxes(sk.inverse_bind, -1, -2).astype(np.float32).copy()  # column-major
    ibm[:, :3, 3] = 0.0
    ibm[:, 3, 3] = 1.0
    ibm_acc = w.accessor(ibm.reshape(j_count, 16), "MAT4", 5126)
    skin = pygltflib.Skin(joints=list(range(j_count)), inverseBindMatrices=ibm_acc)
    if len(roots) == 1:
        skin.skeleton = roots[0]
    g.skins.append(skin)

    textures: list = []
    primitives = []
    for mi, mesh in enumerate(character.meshes):
        pos = np.asarray(mesh.positions, dtype=np.float32)
        attrs = pygltflib.Attributes()
        attrs.POSITION = w.accessor(pos, "VEC3", 5126, 34962, bounds=True)
        attrs.NORMAL = w.accessor(_unit_f32(mesh.normals, [0.0, 1.0, 0.0]), "VEC3", 5126, 34962)
        if mesh.uvs is not None:
            attrs.TEXCOORD_0 = w.accessor(np.asarray(mesh.uvs, np.float32), "VEC2", 5126, 34962)
        sets = 1 if mesh.joints.shape[1] <= 4 else 2
        jj, ww = _export_influences(mesh.joints, mesh.weights, sets)
        attrs.JOINTS_0 = w.accessor(jj[:, :4], "VEC4", 5123, 34962)
        attrs.WEIGHTS_0 = w.accessor(ww[:, :4], "VEC4", 5126, 34962)
        if sets == 2:
            attrs.JOINTS_1 = w.accessor(jj[:, 4:], "VEC4", 5123, 34962)
            attrs.WEIGHTS_1 = w.accessor(ww[:, 4:], "VEC4", 5126, 34962)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1)
        itype = 5123 if len(pos) <= 65535 else 5125
        indices = w.accessor(faces, "SCALAR", itype, 34963)
        pbr = pygltflib.PbrMetallicRoughness(
            baseColorFactor=[float(x) for x in np.clip(mesh.base_color, 0.0, 1.0)],
            metallicFactor=0.0,
            roughnessFactor=0.8,
        )
        if embed_texture and mesh.base_color_texture is not None and mesh.uvs is not None:
            from PIL import Image

            png = io.BytesIO()
            Image.fromarray(np.asarray(mesh.base_color_texture, np.uint8)).save(png, "PNG")
            if not g.images:
                g.images, g.textures, g.samplers = [], [], [pygltflib.Sampler()]
            g.images.append(
                pygltflib.Image(bufferView=w.view(png.getvalue()), mimeType="image/png")
            )
            g.textures.append(pygltflib.Texture(source=len(g.images) - 1, sampler=0))
            pbr.baseColorTexture = pygltflib.TextureInfo(index=len(g.textures) - 1)
            textures.append(len(g.textures) - 1)
        g.materials.append(pygltflib.Material(name=mesh.name, pbrMetallicRoughness=pbr))
        primitives.append(
            pygltflib.Primitive(attributes=attrs, indices=indices, material=mi, mode=4)
        )
    if primitives:
        mesh_name = character.meshes[0].name if len(character.meshes) == 1 else character.name
        g.meshes.append(pygltflib.Mesh(name=mesh_name, primitives=primitives))
        g.nodes.append(pygltflib.Node(name=character.name, mesh=0, skin=0))
        roots = roots + [len(g.nodes) - 1]
    g.scenes.append(pygltflib.Scene(nodes=roots))

    index = {n: i for i, n in enumerate(sk.names)}
    for anim in anims:
        samplers, channels = [], []
        for ch in anim.channels:
            j = ch.joint if isinstance(ch.joint, (int, np.integer)) else index.get(ch.joint)
            if j is None or not 0 <= int(j) < j_count:
                continue
            times = ch.times.astype(np.float32)
            if len(times) > 1 and not np.all(np.diff(times) > 0):
                raise FormatError(
                    f"{path}: animation {anim.name!r} channel {ch.joint}/{ch.path}: key times "
                    "collapse in float32; resample the clip at a lower rate"
                )
            values = ch.values
            if ch.path == "rotation":
                values = _unit_f32(values, [0.0, 0.0, 0.0, 1.0])
            k = values.shape[-1]
            out = np.asarray(values, np.float32).reshape(-1, k)
            inp = w.accessor(times, "SCALAR", 5126, bounds=True)
            outp = w.accessor(out, "VEC4" if k == 4 else "VEC3", 5126)
            samplers.append(
                pygltflib.AnimationSampler(input=inp, output=outp, interpolation=ch.interpolation)
            )
            channels.append(
                pygltflib.AnimationChannel(
                    sampler=len(samplers) - 1,
                    target=pygltflib.AnimationChannelTarget(node=int(j), path=ch.path),
                )
            )
        if channels:
            g.animations.append(
                pygltflib.Animation(name=anim.name, samplers=samplers, channels=channels)
            )
    for key in ("animations", "materials", "meshes"):
        if not getattr(g, key):
            setattr(g, key, [])
    blob = bytes(w.blob)
    g.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
    json_bytes = _clean_json(g).encode("utf-8")
    json_bytes += b" " * ((4 - len(json_bytes) % 4) % 4)
    total = 12 + 8 + len(json_bytes) + (8 + len(blob) if blob else 0)
    out = io.BytesIO()
    out.write(struct.pack("<4sII", GLB_MAGIC, 2, total))
    out.write(struct.pack("<II", len(json_bytes), CHUNK_JSON))
    out.write(json_bytes)
    if blob:
        out.write(struct.pack("<II", len(blob), CHUNK_BIN))
        out.write(blob)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(out.getvalue())
    return path


def _clean_json(g) -> str:
    """The glTF JSON without nulls, empty arrays/objects (the schema rejects empty arrays)."""

    def clean(x):
        if isinstance(x, dict):
            out = {}
            for k, v in x.items():
                v = clean(v)
                if v is None or v == [] or v == {}:
                    continue
                out[k] = v
            return out
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    data = clean(json.loads(g.to_json()))
    return json.dumps(data, separators=(",", ":"))
