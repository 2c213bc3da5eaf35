"""glTF loading and saving: the real sample files, generated edge cases, malformed files."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from rig.animation import Animation, Channel
from rig.errors import FormatError
from rig.formats.gltf import load_gltf, save_gltf
from rig.skeleton import bind_pose_world, forward_kinematics, skinning_palette
from rig.skinning import LinearBlendSkinner
from rig.transforms import quat_from_axis_angle
from tests.support.gltf_build import (
    BYTE,
    FLOAT,
    POSITIONS,
    UBYTE,
    UINT,
    USHORT,
    WEIGHTS,
    glb_bytes,
    two_bone_strip,
    write_glb,
    write_gltf_data_uri,
    write_gltf_external,
)

SAMPLES = {
    "RiggedSimple": ("gltf/RiggedSimple/glTF-Binary/RiggedSimple.glb", 2),
    "RiggedFigure": ("gltf/RiggedFigure/glTF-Binary/RiggedFigure.glb", 19),
    "CesiumMan": ("gltf/CesiumMan/glTF-Binary/CesiumMan.glb", 19),
    "SimpleSkin": ("gltf/SimpleSkin/glTF/SimpleSkin.gltf", 2),
}


def _skin(character, translations, rotations, scales=None) -> np.ndarray:
    sk = character.skeleton
    world = forward_kinematics(sk, rotations, translations, scales)
    palette = skinning_palette(world, sk.inverse_bind)
    out = []
    for m in character.meshes:
        p, _ = LinearBlendSkinner(m.joints, m.weights, sk.num_joints, m.positions, m.normals)(
            palette
        )
        out.append(p)
    return np.concatenate(out)


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_sample_loads_and_animates(assets: Path, name: str) -> None:
    rel, joints = SAMPLES[name]
    c = load_gltf(assets / rel)
    sk = c.skeleton
    assert sk.num_joints == joints
    assert all(sk.parents[j] < j for j in range(sk.num_joints))
    assert c.meshes and all(m.num_vertices > 0 and len(m.faces) > 0 for m in c.meshes)
    for m in c.meshes:
        assert m.faces.max() < m.num_vertices
        np.testing.assert_allclose(m.weights.sum(axis=1), 1.0, atol=1e-5)
        assert m.joints.max() < sk.num_joints
        np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-4)
    assert len(c.animations) == 1
    anim = c.animations[0]
    assert anim.duration > 0
    times = np.linspace(anim.start, anim.duration, 7)
    tr, rot, sc = anim.sample_frames(sk, times)
    world = forward_kinematics(sk, rot, tr, sc)
    assert np.all(np.isfinite(world))
    # the joints move during the clip
    pos = world[..., :3, 3]
    rots = world[..., :3, :3]
    assert np.ptp(pos, axis=0).max() > 1e-3 or np.ptp(rots, axis=0).max() > 1e-2
    bind = np.concatenate([m.positions for m in c.meshes])
    size = bind.max(axis=0) - bind.min(axis=0)
    for k in range(len(times)):
        skinned = _skin(c, tr[k], rot[k], sc[k])
        assert np.all(np.isfinite(skinned))
        # the clip plays in the character's own space: it stays where it is and upright
        # (an animated root that lost its Z-up parent would lie on its back)
        shift = np.linalg.norm(skinned.mean(axis=0) - bind.mean(axis=0))
        assert shift < 0.5 * np.linalg.norm(size)
        extent = skinned.max(axis=0) - skinned.min(axis=0)
        assert extent[1] > 0.75 * size[1]


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_bind_pose_skins_to_bind_mesh(assets: Path, name: str) -> None:
    c = load_gltf(assets / SAMPLES[name][0])
    sk = c.skeleton
    # the palette of the bind pose is the identity, so skinning returns the bind mesh
    palette = skinning_palette(bind_pose_world(sk), sk.inverse_bind)
    np.testing.assert_allclose(palette, np.broadcast_to(np.eye(4), palette.shape), atol=1e-5)
    skinned = _skin(c, sk.rest_translations, sk.rest_rotations, sk.rest_scales)
    bind = np.concatenate([m.positions for m in c.meshes])
    # these samples' node rest pose is their bind pose (after baking the Z-up armature node)
    size = np.linalg.norm(bind.max(0) - bind.min(0))
    np.testing.assert_allclose(skinned, bind, atol=1e-5 * size)


def test_cesium_man_is_y_up_with_feet_on_the_ground(assets: Path) -> None:
    c = load_gltf(assets / SAMPLES["CesiumMan"][0])
    lo, hi = c.bounds()
    assert abs(lo[1]) < 1e-3 and 1.4 < hi[1] < 1.6  # the Z_UP node is applied
    tex = c.meshes[0].base_color_texture
    assert tex is not None and tex.shape == (1024, 1024, 4) and tex.dtype == np.uint8
    assert c.meshes[0].uvs is not None and c.meshes[0].uvs.shape == (c.meshes[0].num_vertices, 2)


def _read_bin(path: Path, offset: int, count: int, dtype: str, width: int) -> np.ndarray:
    return np.frombuffer(
        path.read_bytes(), dtype=dtype, count=count * width, offset=offset
    ).reshape(count, width)


@pytest.mark.parametrize("t", [0.0, 0.75, 1.2, 3.0, 5.5, 9.0])
def test_simple_skin_against_a_hand_computed_reference(assets: Path, t: float) -> None:
    folder = assets / "gltf/SimpleSkin/glTF"
    c = load_gltf(folder / "SimpleSkin.gltf")
    anim = c.animations[0]
    tr, rot, sc = anim.sample(c.skeleton, t)
    got = _skin(c, tr, rot, sc)

    # reference straight from the .bin files: the tutorial's 2-joint skin, joint 1 at y = 1
    # rotating about z (glTF tutorial, "Simple skin")
    pos = _read_bin(folder / "skinGeometry.bin", 48, 10, "<f4", 3).astype(np.float64)
    # the joints view has byteStride 16: 8 bytes of UNSIGNED_SHORT x 4, then 8 bytes of padding
    joints = _read_bin(folder / "skinningData.bin", 0, 10, "<u2", 8)[:, :4]
    weights = _read_bin(folder / "skinningData.bin", 160, 10, "<f4", 4).astype(np.float64)
    times = _read_bin(folder / "skinAnimation.bin", 0, 12, "<f4", 1)[:, 0].astype(np.float64)
    quats = _read_bin(folder / "skinAnimation.bin", 48, 12, "<f4", 4).astype(np.float64)
    angles = 2.0 * np.arctan2(quats[:, 2], quats[:, 3])  # rotations about +z only
    angle = np.interp(np.clip(t, times[0], times[-1]), times, angles)  # slerp = linear angle
    cz, sz = np.cos(angle), np.sin(angle)
    joint1 = np.array([[cz, -sz, 0, 0], [sz, cz, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])
    ibm1 = np.eye(4)
    ibm1[1, 3] = -1.0
    mats = [np.eye(4), joint1 @ ibm1]
    ref = np.zeros_like(pos)
    for v in range(10):
        for k in range(4):
            m = mats[joints[v, k]]
            ref[v] += weights[v, k] * (m[:3, :3] @ pos[v] + m[:3, 3])
    np.testing.assert_allclose(got, ref, atol=1e-5)


# ----------------------------------------------------------------------------- generated files


def _bent_pose(c):
    sk = c.skeleton
    rot = sk.rest_rotations.copy()
    rot[1] = quat_from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)
    return sk.rest_translations, rot


def _strip_expected() -> np.ndarray:
    """The strip with joint 1 (at y = 1) turned 90 degrees about z."""
    m = np.array([[0, -1, 0, 0], [1, 0, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    m = m @ np.array([[1, 0, 0, 0], [0, 1, 0, -1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    p = POSITIONS.astype(np.float64)
    moved = p @ m[:3, :3].T + m[:3, 3]
    return WEIGHTS[:, :1] * p + WEIGHTS[:, 1:2] * moved


@pytest.mark.parametrize(
    "joints_type,weights_type,second_set",
    [
        (UBYTE, FLOAT, False),
        (USHORT, FLOAT, False),
        (UBYTE, UBYTE, False),
        (USHORT, USHORT, False),
        (UBYTE, USHORT, False),
        (USHORT, UBYTE, True),
        (USHORT, FLOAT, True),
    ],
)
def test_joint_and_weight_component_types(tmp_path, joints_type, weights_type, second_set):
    gltf, blob = two_bone_strip(joints_type, weights_type, second_set=second_set)
    c = load_gltf(write_glb(tmp_path / "strip.glb", gltf, blob))
    m = c.meshes[0]
    assert m.joints.shape[1] == (8 if second_set else 4)
    np.testing.assert_allclose(m.weights.sum(axis=1), 1.0, atol=1e-6)
    got = _skin(c, *_bent_pose(c))
    np.testing.assert_allclose(got, _strip_expected(), atol=2e-3 if weights_type == UBYTE else 1e-4)


@pytest.mark.parametrize("writer", ["glb", "data_uri", "external"])
def test_containers_interleaved_and_unindexed(tmp_path, writer):
    gltf, blob = two_bone_strip(interleaved=True, indices_type=None)
    path = {
        "glb": lambda: write_glb(tmp_path / "s.glb", gltf, blob),
        "data_uri": lambda: write_gltf_data_uri(tmp_path / "s.gltf", gltf, blob),
        "external": lambda: write_gltf_external(tmp_path / "s.gltf", gltf, blob),
    }[writer]()
    c = load_gltf(path)
    m = c.meshes[0]
    assert m.num_vertices == 12 and len(m.faces) == 4  # one vertex per triangle corner
    np.testing.assert_allclose(m.normals, np.tile([0, 0, 1], (12, 1)), atol=1e-6)


@pytest.mark.parametrize("indices_type", [UBYTE, USHORT, UINT])
def test_index_types_and_computed_normals(tmp_path, indices_type):
    gltf, blob = two_bone_strip(indices_type=indices_type)
    c = load_gltf(write_glb(tmp_path / "s.glb", gltf, blob))
    m = c.meshes[0]
    np.testing.assert_array_equal(m.faces, [[0, 1, 3], [0, 3, 2], [2, 3, 5], [2, 5, 4]])
    # no NORMAL attribute: computed from the counter-clockwise triangles (facing +z)
    np.testing.assert_allclose(m.normals, np.tile([0, 0, 1], (6, 1)), atol=1e-6)


def test_sparse_accessor_substitutes_values(tmp_path):
    gltf, blob = two_bone_strip()
    # move vertices 4 and 5 (the top row) up by one through a sparse POSITION accessor
    extra_idx = np.array([4, 5], dtype="<u2").tobytes()
    extra_val = np.array([[-0.5, 3, 0], [0.5, 3, 0]], dtype="<f4").tobytes()
    pad = b"\0" * ((4 - len(blob) % 4) % 4)
    base = len(blob) + len(pad)
    blob = blob + pad + extra_idx + extra_val
    gltf["bufferViews"] += [
        {"buffer": 0, "byteOffset": base, "byteLength": 4},
        {"buffer": 0, "byteOffset": base + 4, "byteLength": 24},
    ]
    n = len(gltf["bufferViews"])
    pos_acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    pos_acc["sparse"] = {
        "count": 2,
        "indices": {"bufferView": n - 2, "componentType": USHORT},
        "values": {"bufferView": n - 1},
    }
    pos_acc["max"] = [0.5, 3, 0]
    gltf["buffers"][0]["byteLength"] = len(blob)
    c = load_gltf(write_glb(tmp_path / "sparse.glb", gltf, blob))
    np.testing.assert_allclose(c.meshes[0].positions[4:, 1], [3, 3])
    np.testing.assert_allclose(c.meshes[0].positions[:4], POSITIONS[:4])


def _rot_z(angle):
    return quat_from_axis_angle([0.0, 0.0, 1.0], angle)


def test_step_and_cubicspline_animations_load(tmp_path):
    step = {"times": [0, 1, 2], "values": [_rot_z(0), _rot_z(0.5), _rot_z(1.0)],
            "interpolation": "STEP", "path": "rotation"}  # fmt: skip
    c = load_gltf(write_glb(tmp_path / "step.glb", *two_bone_strip(animation=step)))
    a = c.animations[0]
    assert a.channels[0].interpolation == "STEP"
    for t, angle in [(0.0, 0), (0.99, 0), (1.0, 0.5), (1.5, 0.5), (2.0, 1.0), (7.0, 1.0)]:
        np.testing.assert_allclose(a.sample(c.skeleton, t)[1][1], _rot_z(angle), atol=1e-6)

    # CUBICSPLINE translation: (in-tangent, value, out-tangent) per key
    values = np.array([[[0, 0, 0], [0, 1, 0], [2, 0, 0]], [[2, 0, 0], [1, 1, 0], [0, 0, 0]]])
    cubic = {"times": [0, 2], "values": values, "interpolation": "CUBICSPLINE",
             "path": "translation"}  # fmt: skip
    c = load_gltf(write_glb(tmp_path / "cubic.glb", *two_bone_strip(animation=cubic)))
    ch = c.animations[0].channels[0]
    assert ch.interpolation == "CUBICSPLINE" and ch.values.shape == (2, 3, 3)
    # Hermite at s = 0.5 with dt = 2: 0.5 p0 + 0.125*2 b0 + 0.5 p1 - 0.125*2 a1
    expected = 0.5 * values[0, 1] + 0.25 * values[0, 2] + 0.5 * values[1, 1] - 0.25 * values[1, 0]
    np.testing.assert_allclose(c.animations[0].sample(c.skeleton, 1.0)[0][1], expected, atol=1e-6)


def test_mesh_node_transform_is_ignored_for_skinned_meshes(tmp_path):
    gltf, blob = two_bone_strip()
    gltf["nodes"][2]["translation"] = [10.0, 0.0, 0.0]  # spec: must not move a skinned mesh
    c = load_gltf(write_glb(tmp_path / "moved.glb", gltf, blob))
    np.testing.assert_allclose(c.meshes[0].positions, POSITIONS)


def test_unskinned_file_gets_a_joint_per_node(tmp_path):
    gltf, blob = two_bone_strip()
    prim = gltf["meshes"][0]["primitives"][0]
    del prim["attributes"]["JOINTS_0"], prim["attributes"]["WEIGHTS_0"]
    del gltf["skins"]
    gltf["nodes"][2] = {"name": "strip", "mesh": 0, "translation": [0, 0, 5]}
    c = load_gltf(write_glb(tmp_path / "static.glb", gltf, blob))
    assert set(c.skeleton.names) == {"root", "tip", "strip"}
    np.testing.assert_allclose(c.meshes[0].positions, POSITIONS + [0, 0, 5])  # baked
    assert np.all(c.meshes[0].joints[:, 0] == c.skeleton.index("strip"))


# ----------------------------------------------------------------------------- saving


def _roundtrip(tmp_path, c, animations=None):
    path = save_gltf(tmp_path / "out.glb", c, animations)
    return load_gltf(path), path


@pytest.mark.parametrize("name", ["CesiumMan", "RiggedFigure", "SimpleSkin"])
def test_save_roundtrip_of_samples(assets, tmp_path, name):
    c = load_gltf(assets / SAMPLES[name][0])
    back, _ = _roundtrip(tmp_path, c)
    assert back.skeleton.names == c.skeleton.names
    np.testing.assert_array_equal(back.skeleton.parents, c.skeleton.parents)
    for a, b in zip(c.meshes, back.meshes, strict=True):
        np.testing.assert_allclose(a.positions, b.positions, atol=1e-6)
        np.testing.assert_array_equal(a.faces, b.faces)
        assert (a.base_color_texture is None) == (b.base_color_texture is None)
    a0, b0 = c.animations[0], back.animations[0]
    for t in np.linspace(0, a0.duration, 5):
        pa = _skin(c, *a0.sample(c.skeleton, t))
        pb = _skin(back, *b0.sample(back.skeleton, t))
        np.testing.assert_allclose(pa, pb, atol=1e-5)


def test_save_keeps_step_cubicspline_and_eight_influences(tmp_path):
    gltf, blob = two_bone_strip(second_set=True)
    c = load_gltf(write_glb(tmp_path / "s8.glb", gltf, blob))
    cubic = Channel(
        "tip", "translation", [0.0, 1.0], np.zeros((2, 3, 3)) + [0, 1, 0], "CUBICSPLINE"
    )
    step = Channel("tip", "rotation", [0.0, 0.5, 1.0], [_rot_z(0), _rot_z(1), _rot_z(2)], "STEP")
    back, _ = _roundtrip(tmp_path, c, [Animation("mix", (cubic, step))])
    assert back.meshes[0].joints.shape[1] == 8
    chans = {ch.path: ch for ch in back.animations[0].channels}
    assert chans["translation"].interpolation == "CUBICSPLINE"
    assert chans["rotation"].interpolation == "STEP"
    np.testing.assert_allclose(
        back.animations[0].sample(back.skeleton, 0.7)[1][1], _rot_z(1), atol=1e-6
    )


def test_saved_file_is_spec_clean_json(tmp_path, assets):
    c = load_gltf(assets / SAMPLES["CesiumMan"][0])
    _, path = _roundtrip(tmp_path, c)
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data)
    assert magic == b"glTF" and version == 2 and length == len(data) and length % 4 == 0
    jlen = struct.unpack_from("<I", data, 12)[0]
    assert jlen % 4 == 0
    g = json.loads(data[20 : 20 + jlen])
    for view in g["bufferViews"]:
        assert view["byteOffset"] % 4 == 0
    acc = g["accessors"]
    prim = g["meshes"][0]["primitives"][0]
    assert (
        "min" in acc[prim["attributes"]["POSITION"]]
        and "max" in acc[prim["attributes"]["POSITION"]]
    )
    assert acc[prim["attributes"]["JOINTS_0"]]["componentType"] == USHORT
    assert acc[prim["attributes"]["WEIGHTS_0"]]["componentType"] == FLOAT
    assert acc[g["skins"][0]["inverseBindMatrices"]]["type"] == "MAT4"
    for s in g["animations"][0]["samplers"]:
        assert "min" in acc[s["input"]] and "max" in acc[s["input"]]


def test_khronos_validator_reports_no_errors(tmp_path, assets):
    # The session tests' runner, which installs the validator with npm when it is missing.
    validator = Path(__file__).resolve().parents[2] / "session" / "gltf_validator.py"
    import importlib.util

    spec = importlib.util.spec_from_file_location("_gv", validator)
    gv = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gv)
    c = load_gltf(assets / SAMPLES["CesiumMan"][0])
    _, path = _roundtrip(tmp_path, c)
    for p in (path, Path(__file__).resolve().parents[3] / "rig" / "data" / "default_character.glb"):
        issues = gv.validate(p)
        assert issues["numErrors"] == 0, issues["messages"][:5]
        assert issues["numWarnings"] == 0, issues["messages"][:5]


# ----------------------------------------------------------------------------- malformed


def _good_glb(tmp_path) -> bytes:
    return glb_bytes(*two_bone_strip())


def _expect_error(path: Path, *words: str) -> None:
    with pytest.raises(FormatError) as info:
        load_gltf(path)
    msg = str(info.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg


def test_truncated_glb(tmp_path):
    data = _good_glb(tmp_path)
    for cut in (5, 16, len(data) // 2, len(data) - 3):
        p = tmp_path / f"cut{cut}.glb"
        p.write_bytes(data[:cut])
        _expect_error(p, "truncated")


def test_bad_magic_and_length(tmp_path):
    data = _good_glb(tmp_path)
    p = tmp_path / "magic.glb"
    p.write_bytes(b"GLTF" + data[4:])
    _expect_error(p, "magic")
    p = tmp_path / "length.glb"
    p.write_bytes(data[:8] + struct.pack("<I", 7) + data[12:])
    _expect_error(p, "length")


def test_accessor_out_of_buffer_bounds(tmp_path):
    gltf, blob = two_bone_strip()
    pos = gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    gltf["accessors"][pos]["count"] = 600
    _expect_error(write_glb(tmp_path / "oob.glb", gltf, blob), "out of bounds")
    gltf, blob = two_bone_strip()
    gltf["bufferViews"][0]["byteLength"] = 10**6
    _expect_error(write_glb(tmp_path / "view.glb", gltf, blob), "outside buffer")


def test_joint_index_out_of_range(tmp_path):
    bad = np.array([[0, 1, 0, 0]] * 5 + [[0, 7, 0, 0]])
    gltf, blob = two_bone_strip(joint_override=bad)
    _expect_error(write_glb(tmp_path / "joint.glb", gltf, blob), "joint index 7", "out of range")


def test_missing_buffer_file(tmp_path):
    gltf, blob = two_bone_strip()
    path = write_gltf_external(tmp_path / "ext.gltf", gltf, blob, "gone.bin")
    (tmp_path / "gone.bin").unlink()
    _expect_error(path, "gone.bin", "missing")


def test_unsupported_required_extension(tmp_path):
    gltf, blob = two_bone_strip(extensions_required=["KHR_draco_mesh_compression"])
    _expect_error(write_glb(tmp_path / "draco.glb", gltf, blob), "KHR_draco_mesh_compression")


def test_wrong_joint_component_type(tmp_path):
    gltf, blob = two_bone_strip(joints_type=BYTE)
    _expect_error(write_glb(tmp_path / "byte.glb", gltf, blob), "JOINTS_0")


def test_not_json(tmp_path):
    p = tmp_path / "junk.gltf"
    p.write_text("{not json")
    _expect_error(p, "JSON")


def test_multiple_primitives_meshes_and_materials(tmp_path):
    import io

    from PIL import Image

    gltf, blob = two_bone_strip()
    prim = gltf["meshes"][0]["primitives"][0]
    # a JPEG texture in a bufferView, used by the second primitive's material
    jpeg = io.BytesIO()
    Image.new("RGB", (8, 4), (200, 30, 10)).save(jpeg, "JPEG")
    pad = b"\0" * ((4 - len(blob) % 4) % 4)
    gltf["bufferViews"].append(
        {"buffer": 0, "byteOffset": len(blob) + len(pad), "byteLength": len(jpeg.getvalue())}
    )
    blob = blob + pad + jpeg.getvalue()
    blob += b"\0" * ((4 - len(blob) % 4) % 4)
    gltf["buffers"][0]["byteLength"] = len(blob)
    gltf["images"] = [{"bufferView": len(gltf["bufferViews"]) - 1, "mimeType": "image/jpeg"}]
    gltf["textures"] = [{"source": 0}]
    gltf["materials"] = [
        {"pbrMetallicRoughness": {"baseColorFactor": [0.1, 0.2, 0.3, 1.0]}},
        {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}},
    ]
    second = dict(prim, material=1)
    gltf["meshes"][0]["primitives"] = [dict(prim, material=0), second]
    gltf["meshes"].append({"name": "other", "primitives": [prim]})
    gltf["nodes"].append({"name": "other", "mesh": 1, "skin": 0})
    gltf["scenes"][0]["nodes"].append(3)
    c = load_gltf(write_glb(tmp_path / "multi.glb", gltf, blob))
    assert [m.name for m in c.meshes] == ["strip.0", "strip.1", "other"]
    np.testing.assert_allclose(c.meshes[0].base_color, [0.1, 0.2, 0.3, 1.0])
    tex = c.meshes[1].base_color_texture
    assert tex.shape == (4, 8, 4) and abs(int(tex[2, 4, 0]) - 200) < 12
    assert c.meshes[2].base_color_texture is None
    for m in c.meshes:
        np.testing.assert_allclose(m.positions, POSITIONS)


def test_animated_ancestor_of_the_skeleton_joins_it(tmp_path):
    # root motion on a non-joint "armature" node above the skin's joints
    anim = {"times": [0, 1], "values": [[0, 0, 0], [0, 0, 3]], "interpolation": "LINEAR",
            "path": "translation", "node": 3}  # fmt: skip
    gltf, blob = two_bone_strip(animation=anim)
    gltf["nodes"].append({"name": "armature", "children": [0], "scale": [2, 2, 2]})
    gltf["scenes"][0]["nodes"] = [3, 2]
    c = load_gltf(write_glb(tmp_path / "rootmotion.glb", gltf, blob))
    assert c.skeleton.names[0] == "armature"
    tr, rot, sc = c.animations[0].sample(c.skeleton, 1.0)
    world = forward_kinematics(c.skeleton, rot, tr, sc)
    np.testing.assert_allclose(world[c.skeleton.index("tip"), :3, 3], [0, 2, 3])


def test_corrupted_files_raise_only_format_errors(tmp_path):
    """Random byte damage (mostly in the JSON) gives a FormatError or a valid load, never
    another exception (which the CLI would show as a traceback)."""
    rng = np.random.default_rng(7)
    anim = {"times": [0, 1], "values": [_rot_z(0), _rot_z(1)], "interpolation": "LINEAR",
            "path": "rotation"}  # fmt: skip
    base = glb_bytes(*two_bone_strip(second_set=True, animation=anim))
    json_len = struct.unpack_from("<I", base, 12)[0]
    path = tmp_path / "fuzz.glb"
    for _ in range(300):
        data = bytearray(base)
        for _ in range(int(rng.integers(1, 4))):
            i = (
                int(rng.integers(20, 20 + json_len))
                if rng.random() < 0.8
                else int(rng.integers(0, len(data)))
            )
            data[i] = (
                int(rng.choice(list(b'0123456789"{}[],:-.e ')))
                if rng.random() < 0.5
                else int(rng.integers(0, 256))
            )
        path.write_bytes(bytes(data))
        try:
            load_gltf(path)
        except FormatError as exc:
            assert str(path) in str(exc)
