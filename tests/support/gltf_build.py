"""Tiny hand-built glTF files for the loader and renderer tests (independent of
`rig.formats.gltf.save_gltf`).

`two_bone_strip(...)` is a 2-joint skinned strip of 2 x 3 vertices (a vertical ribbon from
y = 0 to y = 2) whose JOINTS/WEIGHTS accessors use the requested component types.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

FLOAT, UBYTE, USHORT, UINT, BYTE, SHORT = 5126, 5121, 5123, 5125, 5120, 5122
DTYPE = {FLOAT: "<f4", UBYTE: "u1", USHORT: "<u2", UINT: "<u4", BYTE: "i1", SHORT: "<i2"}

# six vertices: columns x = -0.5 / 0.5, rows y = 0, 1, 2
POSITIONS = np.array(
    [[-0.5, 0, 0], [0.5, 0, 0], [-0.5, 1, 0], [0.5, 1, 0], [-0.5, 2, 0], [0.5, 2, 0]],
    dtype=np.float32,
)
FACES = np.array([[0, 1, 3], [0, 3, 2], [2, 3, 5], [2, 5, 4]], dtype=np.int64)
# row 0 -> joint 0; row 1 -> half/half; row 2 -> joint 1 (written into slot 0..1 of VEC4)
WEIGHTS = np.array(
    [[1, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [0.5, 0.5, 0, 0], [0, 1, 0, 0], [0, 1, 0, 0]],
    dtype=np.float64,
)
JOINTS = np.array([[0, 1, 0, 0]] * 6)


class Builder:
    """Collects buffer data, views and accessors of one buffer."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, stride: int | None = None) -> int:
        self.blob += b"\0" * ((4 - len(self.blob) % 4) % 4)
        v = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if stride:
            v["byteStride"] = stride
        self.blob += data
        self.views.append(v)
        return len(self.views) - 1

    def accessor(self, array, component: int, kind: str, normalized: bool = False, **extra) -> int:
        arr = np.ascontiguousarray(array, dtype=DTYPE[component])
        view = self.view(arr.tobytes())
        acc = {"bufferView": view, "componentType": component, "count": len(arr), "type": kind}
        if normalized:
            acc["normalized"] = True
        acc.update(extra)
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def raw_accessor(self, **fields) -> int:
        self.accessors.append(fields)
        return len(self.accessors) - 1


def encode_weights(w: np.ndarray, component: int) -> np.ndarray:
    """Weights in a component type, rounded so each row still sums exactly to the maximum."""
    if component == FLOAT:
        return w.astype(np.float32)
    top = 255 if component == UBYTE else 65535
    q = np.round(w * top).astype(np.int64)
    q[:, 0] += top - q.sum(axis=1)
    return q


def two_bone_strip(
    joints_type: int = USHORT,
    weights_type: int = FLOAT,
    second_set: bool = False,
    interleaved: bool = False,
    indices_type: int | None = USHORT,
    joint_override: np.ndarray | None = None,
    animation: dict | None = None,
    extensions_required: list[str] | None = None,
) -> tuple[dict, bytes]:
    """(glTF JSON dict, buffer bytes) of the strip, skinned to nodes 0 (root at the origin) and
    1 (child at y = 1). `second_set` moves the joint-1 influence into JOINTS_1/WEIGHTS_1."""
    b = Builder()
    attrs: dict[str, int] = {}
    joints = (JOINTS if joint_override is None else joint_override).copy()
    weights = WEIGHTS.copy()
    positions = POSITIONS
    if indices_type is None:  # non-indexed: every triangle corner is its own vertex
        corners = FACES.reshape(-1)
        positions, joints, weights = positions[corners], joints[corners], weights[corners]
    n = len(positions)
    if interleaved:
        # POSITION and NORMAL interleaved in one view with byteStride 24
        normals = np.tile(np.float32([0, 0, 1]), (n, 1))
        inter = np.concatenate([positions, normals], axis=1).astype("<f4")
        view = b.view(inter.tobytes(), stride=24)
        b.accessors.append(
            {"bufferView": view, "byteOffset": 0, "componentType": FLOAT, "count": n,
             "type": "VEC3", "min": [-0.5, 0, 0], "max": [0.5, 2, 0]}
        )  # fmt: skip
        attrs["POSITION"] = len(b.accessors) - 1
        b.accessors.append(
            {"bufferView": view, "byteOffset": 12, "componentType": FLOAT, "count": n,
             "type": "VEC3"}
        )  # fmt: skip
        attrs["NORMAL"] = len(b.accessors) - 1
    else:
        attrs["POSITION"] = b.accessor(positions, FLOAT, "VEC3", min=[-0.5, 0, 0], max=[0.5, 2, 0])
    norm = weights_type != FLOAT
    if second_set:
        j0 = np.zeros_like(joints)
        j0[:, 0] = joints[:, 0]
        j1 = np.zeros_like(joints)
        j1[:, 0] = joints[:, 1]
        w0 = np.zeros_like(weights)
        w0[:, 0] = weights[:, 0]
        w1 = np.zeros_like(weights)
        w1[:, 0] = weights[:, 1]
        attrs["JOINTS_0"] = b.accessor(j0, joints_type, "VEC4")
        attrs["WEIGHTS_0"] = b.accessor(
            w0 if not norm else _scaled(w0, weights_type), weights_type, "VEC4", norm
        )
        attrs["JOINTS_1"] = b.accessor(j1, joints_type, "VEC4")
        attrs["WEIGHTS_1"] = b.accessor(
            w1 if not norm else _scaled(w1, weights_type), weights_type, "VEC4", norm
        )
    else:
        attrs["JOINTS_0"] = b.accessor(joints, joints_type, "VEC4")
        attrs["WEIGHTS_0"] = b.accessor(
            encode_weights(weights, weights_type), weights_type, "VEC4", norm
        )
    prim: dict = {"attributes": attrs}
    if indices_type is not None:
        prim["indices"] = b.accessor(FACES.reshape(-1), indices_type, "SCALAR")
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1, 1, 3] = -1.0  # joint 1 sits at y = 1
    ibm_acc = b.accessor(np.swapaxes(ibm, 1, 2).reshape(2, 16), FLOAT, "MAT4")
    gltf: dict = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 2]}],
        "nodes": [
            {"name": "root", "children": [1]},
            {"name": "tip", "translation": [0, 1, 0]},
            {"name": "strip", "mesh": 0, "skin": 0},
        ],
        "meshes": [{"name": "strip", "primitives": [prim]}],
        "skins": [{"joints": [0, 1], "inverseBindMatrices": ibm_acc}],
    }
    if animation is not None:
        times = np.asarray(animation["times"], dtype=np.float32)
        values = np.asarray(animation["values"], dtype=np.float32)
        inp = b.accessor(times, FLOAT, "SCALAR", min=[float(times.min())], max=[float(times.max())])
        out = b.accessor(
            values.reshape(-1, values.shape[-1]), FLOAT, "VEC4" if values.shape[-1] == 4 else "VEC3"
        )
        gltf["animations"] = [
            {
                "name": animation.get("name", "clip"),
                "samplers": [
                    {"input": inp, "output": out, "interpolation": animation["interpolation"]}
                ],
                "channels": [
                    {
                        "sampler": 0,
                        "target": {"node": animation.get("node", 1), "path": animation["path"]},
                    }
                ],
            }
        ]
    if extensions_required:
        gltf["extensionsRequired"] = list(extensions_required)
        gltf["extensionsUsed"] = list(extensions_required)
    gltf["accessors"] = b.accessors
    gltf["bufferViews"] = b.views
    blob = bytes(b.blob) + b"\0" * ((4 - len(b.blob) % 4) % 4)
    gltf["buffers"] = [{"byteLength": len(blob)}]
    return gltf, blob


def _scaled(w: np.ndarray, component: int) -> np.ndarray:
    top = 255 if component == UBYTE else 65535
    return np.round(w * top).astype(np.int64)


def glb_bytes(gltf: dict, blob: bytes) -> bytes:
    js = json.dumps(gltf).encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<II", len(js), 0x4E4F534A)
        + js
        + struct.pack("<II", len(blob), 0x004E4942)
        + blob
    )


def write_glb(path: Path, gltf: dict, blob: bytes) -> Path:
    path.write_bytes(glb_bytes(gltf, blob))
    return path


def write_gltf_data_uri(path: Path, gltf: dict, blob: bytes) -> Path:
    g = json.loads(json.dumps(gltf))
    g["buffers"] = [
        {
            "byteLength": len(blob),
            "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode(),
        }
    ]
    path.write_text(json.dumps(g))
    return path


def write_gltf_external(path: Path, gltf: dict, blob: bytes, bin_name: str = "data.bin") -> Path:
    g = json.loads(json.dumps(gltf))
    g["buffers"] = [{"byteLength": len(blob), "uri": bin_name}]
    (path.parent / bin_name).write_bytes(blob)
    path.write_text(json.dumps(g))
    return path


def append_accessor(
    gltf: dict, blob: bytes, array, component: int, kind: str, **extra
) -> tuple[int, bytes]:
    """Append `array` to the buffer as a new bufferView and accessor of `gltf` (whose single
    buffer is `blob`); returns (accessor index, new blob) and updates the buffer's byteLength."""
    data = np.ascontiguousarray(array, dtype=DTYPE[component]).tobytes()
    index, blob = append_view(gltf, blob, data)
    acc = {"bufferView": index, "componentType": component, "count": len(array), "type": kind}
    acc.update(extra)
    gltf["accessors"].append(acc)
    return len(gltf["accessors"]) - 1, blob


def append_view(gltf: dict, blob: bytes, data: bytes) -> tuple[int, bytes]:
    """Append raw bytes as a new bufferView (4-byte aligned); returns (view index, new blob)."""
    blob = blob + b"\0" * ((4 - len(blob) % 4) % 4)
    gltf["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
    blob = blob + data
    blob += b"\0" * ((4 - len(blob) % 4) % 4)
    gltf["buffers"][0]["byteLength"] = len(blob)
    return len(gltf["bufferViews"]) - 1, blob


def png_bytes(rgba: np.ndarray) -> bytes:
    """A PNG file of the (H, W, 3 or 4) uint8 image."""
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.asarray(rgba, dtype=np.uint8)).save(out, "PNG")
    return out.getvalue()


def add_texture(gltf: dict, blob: bytes, rgba: np.ndarray) -> tuple[int, bytes]:
    """Embed a PNG texture in a bufferView; returns (texture index, new blob)."""
    view, blob = append_view(gltf, blob, png_bytes(rgba))
    gltf.setdefault("images", []).append({"bufferView": view, "mimeType": "image/png"})
    gltf.setdefault("textures", []).append({"source": len(gltf["images"]) - 1})
    return len(gltf["textures"]) - 1, blob


def quad(uvs: bool = True) -> tuple[dict, bytes]:
    """A 2 x 2 m quad in the z = 0 plane facing +Z (corners (-1, -1) .. (1, 1)), skinned to one
    joint at the origin; TEXCOORD_0 maps the whole texture onto it (glTF: v down, so the
    texture's top row is at y = 1). Vertices: 0 bottom left, 1 bottom right, 2 top right,
    3 top left."""
    b = Builder()
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float32)
    attrs = {
        "POSITION": b.accessor(pos, FLOAT, "VEC3", min=[-1, -1, 0], max=[1, 1, 0]),
        "NORMAL": b.accessor(np.tile(np.float32([0, 0, 1]), (4, 1)), FLOAT, "VEC3"),
        "JOINTS_0": b.accessor(np.zeros((4, 4)), USHORT, "VEC4"),
        "WEIGHTS_0": b.accessor(np.tile(np.float32([1, 0, 0, 0]), (4, 1)), FLOAT, "VEC4"),
    }
    if uvs:
        uv = np.stack([(pos[:, 0] + 1) / 2, (1 - pos[:, 1]) / 2], axis=1)
        attrs["TEXCOORD_0"] = b.accessor(uv, FLOAT, "VEC2")
    indices = b.accessor(np.array([0, 1, 2, 0, 2, 3]), USHORT, "SCALAR")
    gltf = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "root"}, {"name": "quad", "mesh": 0, "skin": 0}],
        "meshes": [{"name": "quad", "primitives": [{"attributes": attrs, "indices": indices}]}],
        "skins": [{"joints": [0]}],
        "accessors": b.accessors,
        "bufferViews": b.views,
    }
    blob = bytes(b.blob) + b"\0" * ((4 - len(b.blob) % 4) % 4)
    gltf["buffers"] = [{"byteLength": len(blob)}]
    return gltf, blob


def one_mesh_many_skins(copies: int = 3, spacing: float = 10.0) -> tuple[dict, bytes]:
    """The strip mesh bound by `copies` skins whose joints stand `spacing` m apart in x: each
    skin's inverse binds put its copy of the mesh at the origin at bind time, so the bind-pose
    vertices all overlap while the rest pose spreads the copies out."""
    gltf, blob = two_bone_strip()
    nodes, scene = [], []
    for k in range(copies):
        x = (k - (copies - 1) / 2) * spacing
        first = len(nodes)
        nodes += [
            {"name": f"root{k}", "translation": [x, 0, 0], "children": [first + 1]},
            {"name": f"tip{k}", "translation": [0, 1, 0]},
        ]
        scene.append(first)
    for k in range(copies):
        nodes.append({"name": f"strip{k}", "mesh": 0, "skin": k})
        scene.append(len(nodes) - 1)
    ibm = gltf["skins"][0]["inverseBindMatrices"]
    gltf["skins"] = [{"joints": [2 * k, 2 * k + 1], "inverseBindMatrices": ibm}
                     for k in range(copies)]  # fmt: skip
    gltf["nodes"] = nodes
    gltf["scenes"] = [{"nodes": scene}]
    return gltf, blob
