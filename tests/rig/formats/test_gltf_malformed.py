"""glTF files that try to read outside their folder, allocate without bound, smuggle in NaN,
nest too deeply or put the wrong JSON types anywhere: each gives one FormatError naming the
file (and the key and the value), never another exception, a hang or a read of another file."""

from __future__ import annotations

import base64
import json
import os
import struct
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from rig.errors import FormatError
from rig.formats.gltf import load_gltf, load_gltf_bytes, read_document
from tests.support.gltf_build import (
    FLOAT,
    append_accessor,
    append_view,
    glb_bytes,
    png_bytes,
    two_bone_strip,
    write_glb,
    write_gltf_external,
)


def _error(path: Path, *words: str, **kwargs) -> str:
    with pytest.raises(FormatError) as info:
        load_gltf(path, **kwargs)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def _anim() -> dict:
    q = [[0, 0, 0, 1], [0, 0, 0.38268343, 0.92387953]]
    return {"times": [0, 1], "values": q, "interpolation": "LINEAR", "path": "rotation"}


# ----------------------------------------------------------------------------- URIs (item 7)


def _outside_bin(tmp_path: Path) -> tuple[dict, bytes, Path]:
    """A model folder `model/` and a valid buffer file outside it, `secret/data.bin`."""
    gltf, blob = two_bone_strip()
    (tmp_path / "model").mkdir()
    (tmp_path / "secret").mkdir()
    secret = tmp_path / "secret" / "data.bin"
    secret.write_bytes(blob)
    return gltf, blob, secret


URIS = {
    "absolute": lambda secret: str(secret),
    "dotdot": lambda secret: "../secret/data.bin",
    "percent": lambda secret: "%2E%2E/secret/data.bin",
    "sub-dotdot": lambda secret: "sub/../../secret/data.bin",
    "file-uri": lambda secret: secret.as_uri(),
    "http": lambda secret: "http://example.com/data.bin",
}


@pytest.mark.parametrize("kind", sorted(URIS))
def test_buffer_uri_outside_the_model_folder_is_refused(tmp_path, kind):
    gltf, blob, secret = _outside_bin(tmp_path)
    (tmp_path / "model" / "sub").mkdir()
    path = write_gltf_external(tmp_path / "model" / "m.gltf", gltf, blob, "unused.bin")
    g = json.loads(path.read_text())
    g["buffers"][0]["uri"] = URIS[kind](secret)
    path.write_text(json.dumps(g))
    _error(path, "buffer 0", "only files")  # refused as such, not looked up and "missing"


def test_symlink_leading_out_of_the_folder_is_refused(tmp_path):
    gltf, blob, secret = _outside_bin(tmp_path)
    path = write_gltf_external(tmp_path / "model" / "m.gltf", gltf, blob, "data.bin")
    (tmp_path / "model" / "data.bin").unlink()
    (tmp_path / "model" / "data.bin").symlink_to(secret)
    _error(path, "buffer 0", "outside the model's folder")
    # a link that stays inside the folder is fine, and so is a sub-folder
    (tmp_path / "model" / "data.bin").unlink()
    (tmp_path / "model" / "bin").mkdir()
    (tmp_path / "model" / "bin" / "real.bin").write_bytes(blob)
    (tmp_path / "model" / "data.bin").symlink_to(tmp_path / "model" / "bin" / "real.bin")
    assert load_gltf(path).skeleton.num_joints == 2
    g = json.loads(path.read_text())
    g["buffers"][0]["uri"] = "bin/real.bin"
    path.write_text(json.dumps(g))
    assert load_gltf(path).skeleton.num_joints == 2


def test_a_model_reached_through_a_linked_folder_reads_its_own_files(tmp_path):
    gltf, blob = two_bone_strip()
    (tmp_path / "real").mkdir()
    write_gltf_external(tmp_path / "real" / "m.gltf", gltf, blob, "data.bin")
    (tmp_path / "link").symlink_to(tmp_path / "real")
    assert load_gltf(tmp_path / "link" / "m.gltf").skeleton.num_joints == 2


def test_image_uri_outside_the_folder_is_refused(tmp_path):
    gltf, blob = two_bone_strip()
    (tmp_path / "model").mkdir()
    outside = tmp_path / "photo.png"
    outside.write_bytes(png_bytes(np.full((4, 4, 3), 200, np.uint8)))
    gltf["images"] = [{"uri": "../photo.png"}]
    gltf["textures"] = [{"source": 0}]
    gltf["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    gltf["meshes"][0]["primitives"][0]["material"] = 0
    path = write_glb(tmp_path / "model" / "m.glb", gltf, blob)
    _error(path, "image 0", "outside the model's folder")


def test_no_external_uri_mode_and_bytes_loader_follow_data_uris_only(tmp_path):
    gltf, blob = two_bone_strip(animation=_anim())
    path = write_gltf_external(tmp_path / "m.gltf", gltf, blob, "data.bin")
    assert load_gltf(path).skeleton.num_joints == 2  # beside the model: allowed by default
    _error(path, "buffer 0", "self-contained", allow_external_uris=False)
    # the entry point for a character embedded in a take: bytes, no folder at all
    with pytest.raises(FormatError, match=r"^take.mcap: hero.gltf: buffer 0 refers to the file"):
        load_gltf_bytes(path.read_bytes(), "hero.gltf", where="take.mcap: hero.gltf")
    g = json.loads(path.read_text())
    g["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
        blob
    ).decode("ascii")
    c = load_gltf_bytes(json.dumps(g).encode(), "hero.gltf")
    assert c.name == "hero" and c.source is None and len(c.animations) == 1
    c = load_gltf_bytes(glb_bytes(gltf, blob), "hero.glb")
    assert c.skeleton.num_joints == 2 and c.meshes[0].num_vertices == 6
    # an image file next to nothing: refused too
    gltf["images"] = [{"uri": "tex.png"}]
    gltf["textures"] = [{"source": 0}]
    gltf["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    gltf["meshes"][0]["primitives"][0]["material"] = 0
    with pytest.raises(FormatError, match="image 0 refers to the file"):
        load_gltf_bytes(glb_bytes(gltf, blob), "hero.glb")


# ----------------------------------------------------------------------------- bounded reads (item 8)


def test_buffer_file_longer_than_byte_length_is_read_only_that_far(tmp_path):
    gltf, blob = two_bone_strip()
    path = write_gltf_external(tmp_path / "m.gltf", gltf, blob, "data.bin")
    (tmp_path / "data.bin").write_bytes(blob + b"\xff" * (1 << 20))
    doc = read_document(path)
    assert len(doc.buffers[0]) == len(blob)
    assert load_gltf(path).meshes[0].num_vertices == 6


def test_data_uri_longer_than_byte_length_is_cut_and_shorter_refused(tmp_path):
    gltf, blob = two_bone_strip()
    g = json.loads(json.dumps(gltf))
    g["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
        blob + bytes(4096)
    ).decode("ascii")
    path = tmp_path / "long.gltf"
    path.write_text(json.dumps(g))
    assert len(read_document(path).buffers[0]) == len(blob)
    g["buffers"][0]["byteLength"] = len(blob) + 8192
    path.write_text(json.dumps(g))
    _error(path, "buffer 0", "byteLength")


def test_device_and_pipe_uris_are_refused_without_reading(tmp_path):
    gltf, blob = two_bone_strip()
    path = write_gltf_external(tmp_path / "m.gltf", gltf, blob, "data.bin")
    g = json.loads(path.read_text())
    g["buffers"][0]["byteLength"] = 1 << 40  # what /dev/zero would happily supply
    for uri in ("/dev/zero", "zero.bin"):
        (tmp_path / "zero.bin").unlink(missing_ok=True)
        (tmp_path / "zero.bin").symlink_to("/dev/zero")
        g["buffers"][0]["uri"] = uri
        path.write_text(json.dumps(g))
        start = time.monotonic()
        _error(path, "buffer 0")
        assert time.monotonic() - start < 5
    # a FIFO inside the folder: refused at once (reading it would block until a writer came)
    os.mkfifo(tmp_path / "pipe.bin")
    g["buffers"][0].update(uri="pipe.bin", byteLength=len(blob))
    path.write_text(json.dumps(g))

    def unblock() -> None:  # a reader that did block gets EOF after 3 s instead of hanging
        time.sleep(3)
        try:
            os.close(os.open(tmp_path / "pipe.bin", os.O_WRONLY | os.O_NONBLOCK))
        except OSError:
            pass

    threading.Thread(target=unblock, daemon=True).start()
    start = time.monotonic()
    _error(path, "buffer 0", "not a regular file")
    assert time.monotonic() - start < 2


def test_huge_counts_and_sizes_are_refused_before_allocating(tmp_path):
    # an accessor without a bufferView is zeros: its count alone would size the allocation
    gltf, blob = two_bone_strip()
    pos = gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    gltf["accessors"][pos] = {"componentType": FLOAT, "count": 10**12, "type": "VEC3"}
    _error(write_glb(tmp_path / "zeros.glb", gltf, blob), "accessors[0].count", "bufferView")
    # GLB chunk lengths larger than the file
    data = glb_bytes(*two_bone_strip())
    bad = data[:12] + struct.pack("<I", 2**31) + data[16:]
    (tmp_path / "chunk.glb").write_bytes(bad)
    _error(tmp_path / "chunk.glb", "truncated GLB")
    # an image whose header claims 9000 x 9000 pixels (decoding it would need 324 MB)
    png = bytearray(png_bytes(np.zeros((1, 1, 3), np.uint8)))
    ihdr = png.index(b"IHDR")
    png[ihdr + 4 : ihdr + 12] = struct.pack(">II", 9000, 9000)
    png[ihdr + 17 : ihdr + 21] = struct.pack(">I", zlib.crc32(bytes(png[ihdr : ihdr + 17])))
    gltf, blob = two_bone_strip()
    view, blob = append_view(gltf, blob, bytes(png))
    gltf["images"] = [{"bufferView": view, "mimeType": "image/png"}]
    gltf["textures"] = [{"source": 0}]
    gltf["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    gltf["meshes"][0]["primitives"][0]["material"] = 0
    _error(write_glb(tmp_path / "big.glb", gltf, blob), "image 0", "9000 x 9000 pixels")


def test_main_file_that_is_not_regular_is_refused(tmp_path):
    os.mkfifo(tmp_path / "pipe.glb")
    _error(tmp_path / "pipe.glb", "not a regular file")


# ----------------------------------------------------------------------------- non-finite, ranges (item 9)


@pytest.mark.parametrize(
    "key, value, shown",
    [
        ("translation", "[0, 1e999, 0]", "inf"),
        ("rotation", "[0, 0, -1e999, 1]", "-inf"),
        ("scale", "[1, 1, 1e400]", "inf"),
        ("matrix", "[1,0,0,0, 0,1,0,0, 0,0,1,0, 0,1e999,0,1]", "inf"),
    ],
)
def test_non_finite_node_transforms_are_refused_naming_key_and_value(tmp_path, key, value, shown):
    gltf, blob = two_bone_strip()
    gltf["nodes"][1].pop("translation")
    gltf["nodes"][1][key] = "@@"
    text = json.dumps(gltf).replace('"@@"', value)  # Python's JSON reads 1e999 as inf
    assert not np.all(np.isfinite(json.loads(text)["nodes"][1][key]))
    (tmp_path / "inf.glb").write_bytes(glb_bytes_text(text, blob))
    _error(tmp_path / "inf.glb", f"nodes[1].{key}", shown)


def glb_bytes_text(js_text: str, blob: bytes) -> bytes:
    js = js_text.encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<II", len(js), 0x4E4F534A)
        + js
        + struct.pack("<II", len(blob), 0x004E4942)
        + blob
    )


def test_nan_literal_is_refused(tmp_path):
    gltf, blob = two_bone_strip()
    gltf["nodes"][1]["translation"] = "@@"
    text = json.dumps(gltf).replace('"@@"', "[0, NaN, 0]")
    (tmp_path / "nan.glb").write_bytes(glb_bytes_text(text, blob))
    _error(tmp_path / "nan.glb", "NaN")


@pytest.mark.parametrize("which", ["POSITION", "NORMAL", "WEIGHTS_0", "ibm", "input", "output"])
def test_non_finite_accessor_data_is_refused_naming_the_accessor(tmp_path, which):
    gltf, blob = two_bone_strip(interleaved=which == "NORMAL", animation=_anim())
    attrs = gltf["meshes"][0]["primitives"][0]["attributes"]
    sampler = gltf["animations"][0]["samplers"][0]
    index = {"ibm": gltf["skins"][0]["inverseBindMatrices"], "input": sampler["input"],
             "output": sampler["output"]}.get(which) or attrs[which]  # fmt: skip
    gltf["accessors"][index]["name"] = "broken"
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    at = view["byteOffset"] + acc.get("byteOffset", 0) + 4 * (1 if which != "input" else 0)
    data = bytearray(blob)
    data[at : at + 4] = struct.pack("<f", float("nan") if which != "output" else float("inf"))
    msg = _error(write_glb(tmp_path / "nan.glb", gltf, bytes(data)), f"accessor {index}")
    assert '"broken"' in msg and "finite" in msg


@pytest.mark.parametrize("stride", [1, 2, 8, 14, 256])
def test_bad_byte_stride_is_refused(tmp_path, stride):
    gltf, blob = two_bone_strip(interleaved=True)
    view = gltf["accessors"][0]["bufferView"]
    gltf["bufferViews"][view]["byteStride"] = stride
    msg = _error(write_glb(tmp_path / "stride.glb", gltf, blob), f"bufferViews[{view}].byteStride")
    assert str(stride) in msg


def test_out_of_range_values_are_refused(tmp_path):
    cases = [
        (lambda g: g["nodes"][1].update(rotation=[0, 0, 0, 0]), "nodes[1].rotation"),
        (lambda g: g["nodes"][1].update(matrix=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 2]),
         "not an affine"),
        (lambda g: g.update(materials=[{"pbrMetallicRoughness": {"baseColorFactor": [2, 0, 0, 1]}}])
         or g["meshes"][0]["primitives"][0].update(material=0), "baseColorFactor[0] = 2"),
        (lambda g: g["accessors"][0].update(count=-3), "accessors[0].count = -3"),
        (lambda g: g["meshes"][0]["primitives"][0].update(mode=9), "mode = 9"),
        (lambda g: g["nodes"][2].update(mesh=-1), "nodes[2].mesh = -1"),
        (lambda g: g["bufferViews"][0].update(byteOffset=-4), "bufferViews[0].byteOffset = -4"),
    ]  # fmt: skip
    for k, (change, words) in enumerate(cases):
        gltf, blob = two_bone_strip()
        change(gltf)
        _error(write_glb(tmp_path / f"range{k}.glb", gltf, blob), words)


def test_rig_pose_refuses_a_nan_model_without_writing(tmp_path):
    import subprocess
    import sys

    gltf, blob = two_bone_strip()
    data = bytearray(blob)
    view = gltf["bufferViews"][gltf["accessors"][0]["bufferView"]]
    data[view["byteOffset"] : view["byteOffset"] + 4] = struct.pack("<f", float("nan"))
    model = write_glb(tmp_path / "nan.glb", gltf, bytes(data))
    out = tmp_path / "out.obj"
    root = Path(__file__).resolve().parents[3]
    run = subprocess.run(
        [sys.executable, "-m", "rig", "pose", str(model), "-o", str(out)],
        capture_output=True, text=True, cwd=root, timeout=120,
        env={"PATH": "/usr/bin:/bin", "HOME": str(Path.home()), "PYTHONPATH": str(root)},
    )  # fmt: skip
    assert run.returncode == 2, run.stderr
    assert run.stderr.startswith("rig: error: ") and "Traceback" not in run.stderr
    assert "accessor 0" in run.stderr and not out.exists()


def test_save_mesh_refuses_non_finite_vertices(tmp_path):
    from rig.formats import save_mesh

    positions = np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]], dtype=np.float64)
    with pytest.raises(FormatError, match="vertex 2"):
        save_mesh(tmp_path / "nan.obj", positions, None, np.array([[0, 1, 2]]))
    assert not (tmp_path / "nan.obj").exists()


# ----------------------------------------------------------------------------- nesting, types (item 10)


def test_deeply_nested_json_is_a_format_error(tmp_path):
    gltf, blob = two_bone_strip()
    gltf["extras"] = "@@"
    text = json.dumps(gltf).replace('"@@"', "[" * 200_000 + "]" * 200_000)
    (tmp_path / "deep.glb").write_bytes(glb_bytes_text(text, blob))
    _error(tmp_path / "deep.glb", "nested too deeply")
    (tmp_path / "deep.gltf").write_text(text.replace('"buffers": [{', '"buffers": [{"uri": "x", '))
    _error(tmp_path / "deep.gltf", "nested too deeply")


def _paths(value, prefix=()):
    """Every (path, value) inside a JSON value, containers included."""
    yield prefix, value
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, (*prefix, i))


def _set(doc, path, value):
    for key in path[:-1]:
        doc = doc[key]
    doc[path[-1]] = value


WRONG = ["text", 7, 2.5, -1, True, None, [], [1, "a"], {}, {"a": 1}, 1e300]


def test_wrong_types_anywhere_give_format_errors(tmp_path):
    """Every value of a complete file (skins, two influence sets, sparse data, a texture with
    a transform, vertex colours, an animation) replaced by each wrong-typed value: the load
    succeeds or raises FormatError naming the file; for a scalar replaced by a container (or
    the reverse) the message names the key."""
    gltf, blob = two_bone_strip(second_set=True, animation=_anim())
    pos = gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    idx, blob = append_accessor(gltf, blob, np.array([1]), 5125, "SCALAR")
    val, blob = append_accessor(gltf, blob, np.float32([[0, 0.5, 0]]), FLOAT, "VEC3")
    gltf["accessors"][pos]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": gltf["accessors"][idx]["bufferView"], "componentType": 5125},
        "values": {"bufferView": gltf["accessors"][val]["bufferView"]},
    }
    uv, blob = append_accessor(gltf, blob, np.zeros((6, 2), np.float32), FLOAT, "VEC2")
    col, blob = append_accessor(gltf, blob, np.full((6, 4), 200, np.uint8), 5121, "VEC4",
                                normalized=True)  # fmt: skip
    view, blob = append_view(gltf, blob, png_bytes(np.full((2, 2, 4), 90, np.uint8)))
    gltf["images"] = [{"bufferView": view, "mimeType": "image/png"}]
    gltf["textures"] = [{"source": 0}]
    transform = {"offset": [0.5, 0], "rotation": 0.3, "scale": [2, 2], "texCoord": 0}
    gltf["materials"] = [{"name": "m", "pbrMetallicRoughness": {
        "baseColorFactor": [1, 1, 1, 1],
        "baseColorTexture": {"index": 0, "extensions": {"KHR_texture_transform": transform}}}}]  # fmt: skip
    prim = gltf["meshes"][0]["primitives"][0]
    prim["material"] = 0
    prim["attributes"].update(TEXCOORD_0=uv, COLOR_0=col)
    gltf["extensionsUsed"] = ["KHR_texture_transform"]
    assert load_gltf(write_glb(tmp_path / "base.glb", gltf, blob)).meshes[0].colors is not None
    path = tmp_path / "typed.glb"
    paths = [p for p, _ in _paths(gltf) if p and p[0] != "buffers"]
    checked = 0
    for p in paths:
        original = _paths_get(gltf, p)
        for wrong in WRONG:
            if type(wrong) is type(original) and wrong == original:
                continue
            g = json.loads(json.dumps(gltf))
            _set(g, p, wrong)
            write_glb(path, g, blob)
            try:
                load_gltf(path)
            except FormatError as exc:
                msg = str(exc)
                assert msg.startswith(f"{path}: ") and "\n" not in msg, (p, wrong, msg)
                if isinstance(original, (dict, list)) != isinstance(wrong, (dict, list)) and (
                    wrong is not None and isinstance(p[-1], str)
                ):
                    assert str(p[-1]) in msg, (p, wrong, msg)
                assert "malformed glTF" not in msg, (p, wrong, msg)  # the last-resort message
            checked += 1
    assert checked > 2000


def _paths_get(doc, path):
    for key in path:
        doc = doc[key]
    return doc


def test_top_level_wrong_shapes(tmp_path):
    for text, words in (
        ("[1, 2]", "not a glTF file"),
        ('{"asset": []}', "asset must be an object"),
        ('{"asset": {"version": 2}}', "asset.version must be a string"),
        ('{"asset": {"version": "2.0"}, "nodes": {}}', "nodes must be an array"),
        ('{"asset": {"version": "2.0"}, "nodes": [1]}', "nodes[0] must be an object"),
        ('{"asset": {"version": "2.0"}, "extensionsRequired": "KHR_x"}', "extensionsRequired"),
    ):
        path = tmp_path / "shape.gltf"
        path.write_text(text)
        _error(path, *words.split("|"))
