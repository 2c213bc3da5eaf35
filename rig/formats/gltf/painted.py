"""Saving painted skin weights (the viewer's weight painting): the character's source glTF
rewritten with only its skinned primitives' JOINTS_n / WEIGHTS_n replaced, everything else
(nodes, materials, morph targets, animations, extras) as it was.

The output is always a .glb: the source's buffers become its one BIN chunk (views moved to
their new offsets, external images embedded as bufferViews) and the new influences are
appended to it (UNSIGNED_SHORT joints, FLOAT weights, merged, sorted and renormalised as
`save_gltf` writes them; the old accessors stay, unused). A bone painted onto a primitive
whose skin lacks it is appended to that skin (with its inverse bind matrix). A character
with no glTF source (the built-in humanoid, a BVH, a mesh file) is written whole by
`save_gltf` instead.
"""

from __future__ import annotations

import dataclasses
import json
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.character import Character
from rig.errors import FormatError, RigError
from rig.formats.gltf.accessors import mat4_from_columns, read_accessor
from rig.formats.gltf.container import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, load_uri, read_document
from rig.formats.gltf.document import GltfDocument
from rig.formats.gltf.load import _joint_nodes
from rig.formats.gltf.nodes import preorder, read_nodes
from rig.formats.gltf.write import _export_influences, save_gltf
from rig.weights.energy import dense_weights

__all__ = ["save_painted_weights"]

Influences = Sequence[tuple[np.ndarray, np.ndarray]]  # per mesh: joints (V, K), weights (V, K)
_IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
                ".webp": "image/webp", ".ktx2": "image/ktx2"}  # fmt: skip


def save_painted_weights(character: Character, influences: Influences, path: str | Path) -> Path:
    """Write `character` with each mesh's influences replaced by `influences` (one (joints
    (V_i, K) int skeleton indices, weights (V_i, K) float) per mesh, in mesh order) as a .glb
    at `path`; see the module docstring. Returns the path."""
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise FormatError(f"{path}: painted weights are written as binary glTF; use .glb")
    if len(influences) != len(character.meshes):
        raise RigError(
            f"{character.name}: {len(influences)} influence arrays for "
            f"{len(character.meshes)} meshes"
        )
    source = character.source
    if source is None or source.suffix.lower() not in (".glb", ".gltf") or not source.exists():
        meshes = [
            dataclasses.replace(
                mesh,
                joints=np.asarray(j, dtype=np.uint16),
                weights=np.asarray(w, dtype=np.float32),
            )
            for mesh, (j, w) in zip(character.meshes, influences, strict=True)
        ]
        return save_gltf(path, dataclasses.replace(character, meshes=meshes))
    doc = read_document(source)
    _replace_influences(doc, character, influences)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_document_glb(doc, path)
    return path


def _skeleton_joint_nodes(doc: GltfDocument, character: Character) -> np.ndarray:
    """(J,) the node of each of the character's joints, found as the loader finds them."""
    nodes = read_nodes(doc)
    skins = doc.table("skins")
    lists = [doc.refs(s, "joints", f"skins[{i}]", "nodes") for i, s in enumerate(skins)]
    joints = _joint_nodes(doc, nodes, lists)
    joint_node = joints.nodes[preorder(joints.parents.tolist())]
    if len(joint_node) != character.skeleton.num_joints:
        raise RigError(
            f"{doc.path}: the file has {len(joint_node)} joints but {character.name} has "
            f"{character.skeleton.num_joints}: it is not the file this character came from"
        )
    return np.asarray(joint_node, dtype=np.int64)


def _replace_influences(doc: GltfDocument, character: Character, influences: Influences) -> None:
    """Point every skinned primitive at new JOINTS_n / WEIGHTS_n accessors (data appended
    to `doc.buffers` as one extra buffer, merged into the BIN chunk when written)."""
    joint_node = _skeleton_joint_nodes(doc, character)
    node_to_joint = {int(n): j for j, n in enumerate(joint_node.tolist())}
    inverse_bind = character.skeleton.inverse_bind
    appended = _Appender(doc)
    written: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    mesh_table, nodes, skins = doc.table("meshes"), doc.table("nodes"), doc.table("skins")
    k = 0  # the character's mesh index, in the loader's order (node order, then primitives)
    for ni, node in enumerate(nodes):
        mi = node.get("mesh")
        if not isinstance(mi, int):
            continue
        skin_index = node.get("skin")
        for pi, prim in enumerate(mesh_table[mi].get("primitives", [])):
            if int(prim.get("mode", 4)) < 4:
                continue  # points and lines: the loader skips them too
            if k >= len(character.meshes):
                raise RigError(f"{doc.path}: more primitives than {character.name} has meshes")
            mesh = character.meshes[k]
            joints, weights = (np.asarray(a) for a in influences[k])
            k += 1
            original = (np.asarray(mesh.joints), np.asarray(mesh.weights))
            if not isinstance(skin_index, int):
                if not _same_influences(original, (joints, weights)):
                    raise RigError(
                        f"mesh {mesh.name!r} (node {ni}) has no skin in {doc.path}: its painted "
                        "weights cannot be saved into the file (bind it to a skin first)"
                    )
                continue
            if (mi, pi) in written:
                if not _same_influences(written[(mi, pi)], (joints, weights)):
                    raise RigError(
                        f"mesh {mesh.name!r}: meshes[{mi}] is used by several nodes, painted "
                        "differently; paint them alike or split the mesh in the file"
                    )
                continue
            written[(mi, pi)] = (joints, weights)
            local = _skin_local_joints(
                doc, skins[skin_index], skin_index, joints, weights, node_to_joint,
                joint_node, inverse_bind, appended,
            )  # fmt: skip
            used = (weights > 0).sum(axis=1).max(initial=0)
            sets = 1 if used <= 4 and "JOINTS_1" not in prim["attributes"] else 2
            jj, ww = _export_influences(local, weights, sets)
            attrs = prim["attributes"]
            for s in range(sets):
                cols = slice(4 * s, 4 * s + 4)
                attrs[f"JOINTS_{s}"] = appended.accessor(jj[:, cols], "VEC4", 5123, target=34962)
                attrs[f"WEIGHTS_{s}"] = appended.accessor(ww[:, cols], "VEC4", 5126, target=34962)
    if k != len(character.meshes):
        raise RigError(
            f"{doc.path}: {k} primitives for {character.name}'s {len(character.meshes)} meshes"
        )
    appended.finish()


def _same_influences(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether two influence sets (joints (V, K), weights (V, K)) weight the same joints the
    same per vertex (slot order and empty slots aside)."""
    if len(a[0]) != len(b[0]):
        return False
    top = int(max(np.max(a[0], initial=0), np.max(b[0], initial=0))) + 1
    dense_a, dense_b = (dense_weights(np.asarray(j), np.asarray(w), top) for j, w in (a, b))
    return bool(np.allclose(dense_a, dense_b, atol=1e-6))


def _skin_local_joints(
    doc: GltfDocument,
    skin: dict,
    skin_index: int,
    joints: np.ndarray,
    weights: np.ndarray,
    node_to_joint: dict[int, int],
    joint_node: np.ndarray,
    inverse_bind: np.ndarray,
    appended: _Appender,
) -> np.ndarray:
    """(V, K) the influences' joints as indices into the skin's joint list, appending the
    joints it lacks (and their inverse bind matrices) to the skin."""
    skin_nodes: list[int] = list(skin["joints"])
    local_of = {node_to_joint[n]: i for i, n in enumerate(skin_nodes) if n in node_to_joint}
    needed = np.unique(np.asarray(joints, np.int64)[np.asarray(weights) > 0])
    missing = [int(j) for j in needed.tolist() if int(j) not in local_of]
    if missing:
        ibm_ref = skin.get("inverseBindMatrices")
        if not isinstance(ibm_ref, int) or not local_of:
            raise RigError(
                f"skins[{skin_index}] has no inverse bind matrices: bones cannot be added to "
                "it (paint only the bones it already has)"
            )
        ibm = mat4_from_columns(read_accessor(doc, ibm_ref, f"skin {skin_index} IBM"))
        # the loader baked a transform C into the character's inverse binds:
        # inverse_bind = file IBM @ inv(C), so C = inv(inverse_bind) @ file IBM for any joint
        some_joint, some_local = next(iter(local_of.items()))
        bake = np.linalg.inv(inverse_bind[some_joint]) @ ibm[some_local]
        added = [inverse_bind[j] @ bake for j in missing]
        for j in missing:
            local_of[j] = len(skin_nodes)
            skin_nodes.append(int(joint_node[j]))
        mats = np.concatenate([ibm, np.stack(added)])
        columns = np.ascontiguousarray(np.transpose(mats, (0, 2, 1)).reshape(-1, 16))
        skin["joints"] = skin_nodes
        skin["inverseBindMatrices"] = appended.accessor(columns, "MAT4", 5126)
    table = np.zeros(max(local_of, default=0) + 1, dtype=np.int64)
    for j, i in local_of.items():
        table[j] = i
    return np.where(np.asarray(weights) > 0, table[np.asarray(joints, np.int64)], 0)


class _Appender:
    """New bufferViews and accessors in one extra buffer of `doc` (4-byte aligned views)."""

    def __init__(self, doc: GltfDocument) -> None:
        self.doc = doc
        self.buffer = len(doc.table("buffers"))
        self.pieces: list[bytes] = []
        self.size = 0

    def accessor(
        self, array: np.ndarray, kind: str, component: int, target: int | None = None
    ) -> int:
        data = np.ascontiguousarray(array, dtype=np.uint16 if component == 5123 else np.float32)
        view: dict = {"buffer": self.buffer, "byteOffset": self.size, "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        raw = data.tobytes()
        self.pieces.append(raw + b"\0" * ((4 - len(raw) % 4) % 4))
        self.size += len(self.pieces[-1])
        views = self.doc.json.setdefault("bufferViews", [])
        views.append(view)
        accessor: dict = {"bufferView": len(views) - 1, "componentType": component,
                          "count": len(data), "type": kind}  # fmt: skip
        accessors = self.doc.json.setdefault("accessors", [])
        accessors.append(accessor)
        return len(accessors) - 1

    def finish(self) -> None:
        if self.size:
            self.doc.json.setdefault("buffers", []).append({"byteLength": self.size})
            self.doc.buffers.append(memoryview(b"".join(self.pieces)))


def _write_document_glb(doc: GltfDocument, path: Path) -> None:
    """`doc` as a GLB at `path`: every buffer merged into the BIN chunk (buffer 0), external
    images embedded as bufferViews."""
    root = doc.json
    blobs: list[bytes | memoryview] = []
    offsets: list[int] = []
    size = 0

    def add(blob: bytes | memoryview) -> int:
        nonlocal size
        start = size
        blobs.append(blob)
        pad = (4 - len(blob) % 4) % 4
        if pad:
            blobs.append(b"\0" * pad)
        size += len(blob) + pad
        return start

    for buffer in doc.buffers:
        offsets.append(add(buffer))
    for view in root.get("bufferViews", []):
        view["byteOffset"] = offsets[int(view["buffer"])] + int(view.get("byteOffset", 0))
        view["buffer"] = 0
    for i, image in enumerate(root.get("images", [])):
        uri = image.get("uri")
        if not isinstance(uri, str):
            continue
        data = load_uri(doc, uri, f"image {i}", exact=None, limit=1 << 30)
        mime = image.get("mimeType") or _IMAGE_TYPES.get(Path(uri.split("?")[0]).suffix.lower())
        if mime is None:
            raise RigError(f"{doc.path}: image {i} ({uri[:40]}) has no known type to embed")
        root.setdefault("bufferViews", []).append(
            {"buffer": 0, "byteOffset": add(data), "byteLength": len(data)}
        )
        del image["uri"]
        image["bufferView"] = len(root["bufferViews"]) - 1
        image["mimeType"] = mime
    first = dict(root["buffers"][0]) if root.get("buffers") else {}
    first.pop("uri", None)
    first["byteLength"] = size
    root["buffers"] = [first] if size else []
    json_bytes = json.dumps(root, separators=(",", ":")).encode("utf-8")
    json_bytes += b" " * ((4 - len(json_bytes) % 4) % 4)
    total = 12 + 8 + len(json_bytes) + (8 + size if size else 0)
    with open(path, "wb") as out:
        out.write(struct.pack("<4sII", GLB_MAGIC, 2, total))
        out.write(struct.pack("<II", len(json_bytes), CHUNK_JSON))
        out.write(json_bytes)
        if size:
            out.write(struct.pack("<II", size, CHUNK_BIN))
            for blob in blobs:
                out.write(blob)
