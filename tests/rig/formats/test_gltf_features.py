"""glTF loading features: KHR_texture_transform, COLOR_0, rest-pose bounds, per-extension
refusals, and loading that stays linear and fast (deep chains, 100k nodes, many skins)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.errors import FormatError
from rig.formats.gltf import load_gltf, save_gltf
from tests.support.gltf_build import (
    FLOAT,
    UBYTE,
    USHORT,
    add_texture,
    append_accessor,
    glb_bytes,
    one_mesh_many_skins,
    quad,
    two_bone_strip,
    write_glb,
)

ROOT = Path(__file__).resolve().parents[3]
BENCH = ROOT / "bench"


def _spec_uv_matrix(offset, rotation, scale) -> np.ndarray:
    """KHR_texture_transform's matrix T R S as the glTF-Sample-Viewer builds it (column-major
    lists, as jsToGl takes them), written here independently of the loader. (The extension
    README's GLSL listing has the rotation transposed: KhronosGroup/glTF#1563.)"""
    c, s = math.cos(rotation), math.sin(rotation)
    translation = np.array([[1, 0, 0], [0, 1, 0], [offset[0], offset[1], 1]], float).T
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float).T
    sc = np.array([[scale[0], 0, 0], [0, scale[1], 0], [0, 0, 1]], float).T
    return translation @ rot @ sc


def _textured_quad(transform: dict | None, tex_coord: int | None = None, uv1=None):
    gltf, blob = quad()
    tex, blob = add_texture(gltf, blob, np.full((4, 4, 3), 128, np.uint8))
    info: dict = {"index": tex}
    if tex_coord is not None:
        info["texCoord"] = tex_coord
    if transform is not None:
        info["extensions"] = {"KHR_texture_transform": transform}
        gltf["extensionsUsed"] = ["KHR_texture_transform"]
        gltf["extensionsRequired"] = ["KHR_texture_transform"]
    gltf["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": info}}]
    prim = gltf["meshes"][0]["primitives"][0]
    prim["material"] = 0
    if uv1 is not None:
        array, component, normalized = uv1
        prim["attributes"]["TEXCOORD_1"], blob = append_accessor(
            gltf, blob, array, component, "VEC2", normalized=normalized
        )
    return gltf, blob


def test_texture_transform_is_applied_to_the_uvs(tmp_path):
    transform = {"offset": [0.25, -0.5], "rotation": 0.392699, "scale": [1.5, 0.75]}
    gltf, blob = _textured_quad(transform)
    base = np.array(load_gltf(write_glb(tmp_path / "plain.glb", *quad())).meshes[0].uvs)
    uvs = load_gltf(write_glb(tmp_path / "tt.glb", gltf, blob)).meshes[0].uvs
    m = _spec_uv_matrix(transform["offset"], transform["rotation"], transform["scale"])
    expected = (np.c_[base, np.ones(len(base))] @ m.T)[:, :2]
    np.testing.assert_allclose(uvs, expected, atol=1e-6)
    # a quarter turn counter-clockwise in v-down UV space takes u = (1, 0) to (0, -1)
    gltf, blob = _textured_quad({"rotation": math.pi / 2})
    uvs = load_gltf(write_glb(tmp_path / "rot.glb", gltf, blob)).meshes[0].uvs
    np.testing.assert_allclose(uvs[2], [0.0, -1.0], atol=1e-6)  # vertex 2 has uv (1, 0)
    np.testing.assert_allclose(uvs[3], [0.0, 0.0], atol=1e-6)  # (0, 0) stays put


def test_texture_transform_tex_coord_override_and_quantized_uvs(tmp_path):
    # TEXCOORD_1 is quantized (normalized ushort, KHR_mesh_quantization); the transform
    # picks it (texCoord override) and maps [0, 1] onto the atlas tile (0.5..0.75, 0.25..0.5)
    q = np.array([[0, 65535], [65535, 65535], [65535, 0], [0, 0]])
    transform = {"offset": [0.5, 0.25], "scale": [0.25, 0.25], "texCoord": 1}
    gltf, blob = _textured_quad(transform, tex_coord=0, uv1=(q, USHORT, True))
    gltf["extensionsRequired"].append("KHR_mesh_quantization")
    uvs = load_gltf(write_glb(tmp_path / "quant.glb", gltf, blob)).meshes[0].uvs
    np.testing.assert_allclose(uvs, 0.25 * q / 65535 + [0.5, 0.25], atol=1e-6)
    # non-normalized quantized UVs (unsigned byte texel units) scaled down by the transform
    b = np.array([[0, 8], [8, 8], [8, 0], [0, 0]])
    transform = {"scale": [1 / 8, 1 / 8], "texCoord": 1}
    gltf, blob = _textured_quad(transform, uv1=(b, UBYTE, False))
    uvs = load_gltf(write_glb(tmp_path / "ubyte.glb", gltf, blob)).meshes[0].uvs
    np.testing.assert_allclose(uvs, b / 8, atol=1e-6)


@pytest.mark.parametrize(
    "kind, component, normalized",
    [("VEC3", FLOAT, False), ("VEC4", FLOAT, False), ("VEC4", UBYTE, True), ("VEC3", USHORT, True)],
)
def test_vertex_colors_are_read(tmp_path, kind, component, normalized):
    colors = np.array([[1, 0, 0, 1], [0, 1, 0, 0.5], [0, 0, 1, 1], [1, 1, 1, 0]], float)
    n = 3 if kind == "VEC3" else 4
    top = {FLOAT: 1.0, UBYTE: 255.0, USHORT: 65535.0}[component]
    stored = colors[:, :n] * top if component != FLOAT else colors[:, :n].astype(np.float32)
    gltf, blob = quad(uvs=False)
    prim = gltf["meshes"][0]["primitives"][0]
    prim["attributes"]["COLOR_0"], blob = append_accessor(
        gltf, blob, np.round(stored) if component != FLOAT else stored, component, kind,
        normalized=normalized,
    )  # fmt: skip
    c = load_gltf(write_glb(tmp_path / "col.glb", gltf, blob))
    expected = colors.copy()
    if n == 3:
        expected[:, 3] = 1.0
    tolerance = 1e-6 if component == FLOAT else 0.5 / top
    np.testing.assert_allclose(c.meshes[0].colors, expected, atol=tolerance)
    # and they survive a save and reload
    again = load_gltf(save_gltf(tmp_path / "again.glb", c))
    np.testing.assert_allclose(again.meshes[0].colors, c.meshes[0].colors, atol=1e-7)


def test_non_normalized_integer_colors_are_refused(tmp_path):
    gltf, blob = quad(uvs=False)
    prim = gltf["meshes"][0]["primitives"][0]
    prim["attributes"]["COLOR_0"], blob = append_accessor(
        gltf, blob, np.full((4, 4), 255), UBYTE, "VEC4"
    )
    with pytest.raises(FormatError, match="COLOR_0 must be FLOAT or normalized"):
        load_gltf(write_glb(tmp_path / "int.glb", gltf, blob))


def test_bounds_come_from_the_skinned_rest_pose(tmp_path):
    from rig.formats.summary import summarize
    from rig.view.geometry import character_bounds

    path = write_glb(tmp_path / "crowd.glb", *one_mesh_many_skins())
    c = load_gltf(path)
    assert len(c.meshes) == 3
    bind = np.concatenate([m.positions for m in c.meshes])
    np.testing.assert_allclose([bind[:, 0].min(), bind[:, 0].max()], [-0.5, 0.5])
    lower, upper = c.bounds()
    np.testing.assert_allclose(lower, [-10.5, 0, 0], atol=1e-6)
    np.testing.assert_allclose(upper, [10.5, 2, 0], atol=1e-6)
    lower, upper = character_bounds(c)  # what the viewer frames the camera on
    np.testing.assert_allclose(lower, [-10.5, 0, 0], atol=1e-6)
    np.testing.assert_allclose(upper, [10.5, 2, 0], atol=1e-6)
    info = summarize(path)
    assert info["bounds"]["size"] == [21.0, 2.0, 0.0]


def test_rest_pose_bounds_follow_a_posed_rest(tmp_path):
    # the tip joint rests turned 90 degrees about z: the upper half of the strip points -x
    gltf, blob = two_bone_strip()
    gltf["nodes"][1]["rotation"] = [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)]
    c = load_gltf(write_glb(tmp_path / "bent.glb", gltf, blob))
    lower, upper = c.bounds()
    np.testing.assert_allclose(lower, [-1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(upper, [0.5, 1.5, 0.0], atol=1e-6)


@pytest.mark.parametrize(
    "extension, advice, not_advice",
    [
        ("KHR_draco_mesh_compression", "Draco", None),
        ("EXT_meshopt_compression", "meshopt", "Draco"),
        ("KHR_materials_pbrSpecularGlossiness", "metalrough", "Draco"),
        ("KHR_texture_basisu", "PNG or JPEG", "Draco"),
        ("EXT_future_thing", "re-export without it", "Draco"),
    ],
)
def test_each_refused_extension_says_what_applies(tmp_path, extension, advice, not_advice):
    gltf, blob = two_bone_strip(extensions_required=[extension])
    with pytest.raises(FormatError) as info:
        load_gltf(write_glb(tmp_path / "ext.glb", gltf, blob))
    msg = str(info.value)
    assert extension in msg and advice in msg, msg
    assert not_advice is None or not_advice not in msg, msg


# ----------------------------------------------------------------------------- linear and fast


def _chain_glb(n: int, mesh_node: int = 0) -> bytes:
    """A chain of n nodes (each the child of the previous, 1 mm up and turned 0.001 rad about
    z) with a triangle on node `mesh_node`; no skins (so one joint per node)."""
    b_pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    q = [0.0, 0.0, math.sin(0.0005), math.cos(0.0005)]
    nodes = [{"translation": [0, 0.001, 0], "rotation": q, "children": [i + 1]}
             for i in range(n - 1)]  # fmt: skip
    nodes.append({"translation": [0, 0.001, 0], "rotation": q})
    nodes[mesh_node]["mesh"] = 0
    gltf = {
        "asset": {"version": "2.0"},
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "accessors": [{"bufferView": 0, "componentType": FLOAT, "count": 3, "type": "VEC3"}],
        "bufferViews": [{"buffer": 0, "byteLength": 36}],
        "buffers": [{"byteLength": 36}],
    }
    return glb_bytes(gltf, b_pos)


def test_node_worlds_of_a_100k_deep_chain_are_iterative():
    from rig import kernels
    from rig.transforms import trs_to_matrix

    n = 100_000
    local = np.broadcast_to(trs_to_matrix(np.array([0.0, 1.0, 0.0]), np.array([0, 0, 0, 1.0])),
                            (n, 4, 4)).copy()  # fmt: skip
    parents = [-1, *range(n - 1)]
    # what the loader composes node transforms with (rig.formats.gltf.nodes.read_nodes)
    world = kernels.compose(kernels.fk_plan(parents), local, np.empty_like(local))
    np.testing.assert_allclose(world[:, 1, 3], np.arange(1, n + 1))


def test_a_100k_deep_chain_loads_in_seconds(tmp_path):
    """In a fresh process, with a deadline: a quadratic or recursive walk of the hierarchy
    would take hours or overflow the stack. The tip's rest position checks the composition."""
    n = 100_000
    path = tmp_path / "chain.glb"
    path.write_bytes(_chain_glb(n))
    code = (
        "import sys, time, numpy as np\n"
        "from rig.character import rest_palette\n"
        "from rig.formats.gltf import load_gltf\n"
        "t = time.perf_counter(); c = load_gltf(sys.argv[1]); t = time.perf_counter() - t\n"
        "world = np.linalg.inv(c.skeleton.inverse_bind[-1])\n"  # the tip's bind = rest world
        "drift = np.abs(rest_palette(c.skeleton) - np.eye(4)).max()\n"  # FK of the rest pose
        "print(c.skeleton.num_joints, c.skeleton.parents.max(), *world[:2, 3], drift, t)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                         text=True, timeout=90, cwd=ROOT)  # fmt: skip
    assert out.returncode == 0, out.stderr
    joints, deepest, x, y, drift, seconds = out.stdout.split()
    assert int(joints) == n and int(deepest) == n - 2 and float(drift) < 1e-6
    # node i's 1 mm step is turned by the i turns of 0.001 rad above it
    angles = 0.001 * np.arange(n)
    expected = [-0.001 * np.sin(angles).sum(), 0.001 * np.cos(angles).sum()]
    np.testing.assert_allclose([float(x), float(y)], expected, atol=1e-6)
    assert float(seconds) < 30


def test_a_mesh_beyond_joint_65535_is_a_clear_error(tmp_path):
    path = tmp_path / "chain.glb"
    path.write_bytes(_chain_glb(70_000, mesh_node=69_999))
    with pytest.raises(FormatError, match="joint 69999, but a mesh's joint indices end at 65535"):
        load_gltf(path)


def test_loading_decodes_the_json_once_and_never_through_pygltflib(tmp_path, monkeypatch):
    """The bench's 80-skin crowd (1,041 nodes) and a 20k-node forest load from the one parse of
    their JSON (rig.fileio.parse_json, once per file) without pygltflib's per-object decoding,
    which made loading 29-54x slower than trimesh.load. Speed itself is bench/bench_gltf_load.py's
    business (no timing here); this guards the structure that makes it fast."""
    import importlib.util
    import sys

    import rig.formats.gltf.container as container

    # the bench's builders, loaded from its file (bench/ is no package, and sys.path stays)
    spec = importlib.util.spec_from_file_location("bench_gltf_load", BENCH / "bench_gltf_load.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    crowd = tmp_path / "crowd.glb"
    crowd.write_bytes(bench.crowd_gltf())
    forest = tmp_path / "forest.glb"
    forest.write_bytes(bench.forest_gltf(20_000))

    parses: list[int] = []
    real_parse = container.parse_json

    def counting_parse(text, *args, **kwargs):
        parses.append(len(text))
        return real_parse(text, *args, **kwargs)

    monkeypatch.setattr(container, "parse_json", counting_parse)
    # any use of pygltflib while loading fails the test (it is for writing only)
    monkeypatch.setitem(sys.modules, "pygltflib", None)
    c = load_gltf(crowd)
    assert c.skeleton.num_joints == 961 and len(c.meshes) == 80 and len(c.animations) == 1
    f = load_gltf(forest)
    assert f.skeleton.num_joints >= 20_000
    assert len(parses) == 2, parses


def test_sample_files_load_the_same_through_bytes(assets):
    from rig.formats.gltf import load_gltf_bytes

    path = assets / "gltf/CesiumMan/glTF-Binary/CesiumMan.glb"
    a = load_gltf(path)
    b = load_gltf_bytes(path.read_bytes(), path.name)
    assert a.skeleton.names == b.skeleton.names
    for ma, mb in zip(a.meshes, b.meshes, strict=True):
        np.testing.assert_array_equal(ma.positions, mb.positions)
        np.testing.assert_array_equal(ma.base_color_texture, mb.base_color_texture)
    assert json.dumps(a.name) == json.dumps(b.name)
