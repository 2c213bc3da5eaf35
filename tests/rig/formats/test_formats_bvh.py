"""BVH reading, writing, round trips and retargeting onto the default character."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.errors import FormatError
from rig.formats import default_character
from rig.formats.bvh import CMU_UNIT_METRES, load_bvh, save_bvh
from rig.formats.retarget import match_joints, retarget
from rig.skeleton import Skeleton, forward_kinematics

BVH_FILES = [
    "bvh/cmu/02_01.bvh",
    "bvh/cmu/02_03.bvh",
    "bvh/extra/bvh11_131_03.bvh",
    "bvh/extra/fairmotion_sinusoidal.bvh",
]


def _positions(sk, anim, fps) -> np.ndarray:
    tr, rot, sc = anim.sample_frames(sk, anim.frame_times(fps))
    return forward_kinematics(sk, rot, tr, sc)[..., :3, 3]


@pytest.mark.parametrize("rel", BVH_FILES)
@pytest.mark.parametrize("order", ["ZYX", "XYZ", "YXZ"])
def test_roundtrip_keeps_joint_world_positions(assets: Path, tmp_path: Path, rel: str, order: str):
    sk, anim, fps = load_bvh(assets / rel)
    before = _positions(sk, anim, fps)
    out = save_bvh(tmp_path / "rt.bvh", sk, anim, fps, order=order)
    sk2, anim2, fps2 = load_bvh(out)
    assert sk2.names == sk.names
    np.testing.assert_array_equal(sk2.parents, sk.parents)
    assert fps2 == pytest.approx(fps, rel=1e-6)
    after = _positions(sk2, anim2, fps2)
    assert after.shape == before.shape
    pts = before.reshape(-1, 3)
    diagonal = np.linalg.norm(pts.max(0) - pts.min(0))
    assert np.abs(after - before).max() <= 1e-6 * diagonal


def test_cmu_file_structure(assets: Path):
    sk, anim, fps = load_bvh(assets / "bvh/cmu/02_01.bvh")
    assert fps == pytest.approx(120.0, rel=1e-4)
    assert sk.names[0] == "Hips" and "LeftUpLeg" in sk.names and "LeftToeBase_end" in sk.names
    end = sk.index("LeftToeBase_end")  # End Site kept as a leaf with its offset
    np.testing.assert_allclose(sk.rest_translations[end], [0.0, 0.0, 1.11249])
    # only the root is translated
    assert [ch.joint for ch in anim.channels if ch.path == "translation"] == ["Hips"]
    assert len(anim.channels[0].times) == 343 + 1


def test_crlf_file_and_scale(assets: Path):
    path = assets / "bvh/extra/bvh11_131_03.bvh"
    assert b"\r\n" in path.read_bytes()[:200]
    sk, anim, fps = load_bvh(path)
    skm, animm, _ = load_bvh(path, scale=CMU_UNIT_METRES)
    np.testing.assert_allclose(skm.rest_translations, sk.rest_translations * CMU_UNIT_METRES)
    a = _positions(sk, anim, fps)
    b = _positions(skm, animm, fps)
    np.testing.assert_allclose(b, a * CMU_UNIT_METRES, atol=1e-9)
    assert 1.0 < np.ptp(b[0, :, 1]) < 2.2  # a person, in metres


def test_tabs_and_leaf_without_end_site(assets: Path):
    sk, anim, fps = load_bvh(assets / "bvh/extra/fairmotion_sinusoidal.bvh")
    assert sk.names == ("base", "child1", "child2", "child3")
    assert fps == pytest.approx(60.0)
    # frame 0: root at (-3, 6, 5); child2 rotated -90 degrees about X
    tr, rot, _ = anim.sample(sk, 0.0)
    np.testing.assert_allclose(tr[0], [-3, 6, 5])
    w = forward_kinematics(sk, rot, tr)[:, :3, 3]
    np.testing.assert_allclose(w[3], [-3 - 5, 6 + 5, 5 - 3], atol=1e-9)  # (0, 3, 0) -> (0, 0, -3)


SMALL = """HIERARCHY
ROOT root
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {order}
  JOINT arm
  {{
    OFFSET 1 0 0
    CHANNELS 6 Yposition Xrotation Xposition Yrotation Zposition Zrotation
    End Site
    {{
      OFFSET 1 0 0
    }}
  }}
}}
MOTION
Frames: 2
Frame Time: 0.5
{frames}
"""


def _write(tmp_path: Path, text: str, name: str = "small.bvh") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_channel_order_is_intrinsic(tmp_path: Path):
    # root "Zrotation Xrotation Yrotation" = (90, 0, 90): R = Rz(90) Rx(0) Ry(90) (intrinsic,
    # listed order); the arm at (1, 0, 0) goes to Rz(90) Ry(90) (1, 0, 0) = (0, 0, -1)
    # (the extrinsic reading Ry Rz would give (0, 1, 0))
    text = SMALL.format(
        order="Zrotation Xrotation Yrotation",
        frames="0 0 0 90 0 90 0 0 1 0 0 0\n0 0 0 0 0 0 0 0 1 0 0 0",
    )
    sk, anim, _ = load_bvh(_write(tmp_path, text))
    tr, rot, _ = anim.sample(sk, 0.0)
    w = forward_kinematics(sk, rot, tr)[:, :3, 3]
    np.testing.assert_allclose(w[1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(w[2], [0, 0, -2], atol=1e-12)  # the End Site follows


def test_translation_channels_on_a_non_root_joint(tmp_path: Path):
    # arm channels: Yposition Xrotation Xposition Yrotation Zposition Zrotation
    text = SMALL.format(
        order="Zrotation Xrotation Yrotation",
        frames="0 0 0 0 0 0 5 0 7 0 9 0\n0 0 0 0 0 0 5 0 7 0 9 0",
    )
    sk, anim, _ = load_bvh(_write(tmp_path, text))
    tr, _, _ = anim.sample(sk, 0.0)
    np.testing.assert_allclose(tr[1], [7, 5, 9])  # X, Y, Z from their own columns
    assert {ch.joint for ch in anim.channels if ch.path == "translation"} == {"root", "arm"}


def test_wrong_channel_count_names_file_and_line(tmp_path: Path):
    text = SMALL.format(
        order="Zrotation Xrotation Yrotation",
        frames="0 0 0 0 0 0 0 0 1 0 0 0\n0 0 0 0 0 0 0 0 1 0 0",
    )
    path = _write(tmp_path, text)
    with pytest.raises(FormatError) as info:
        load_bvh(path)
    msg = str(info.value)
    assert f"{path}:20:" in msg and "11 values" in msg and "expected 12" in msg


@pytest.mark.parametrize(
    "mutate,words",
    [
        (lambda t: t.replace("Frames: 2", "Frames: 3"), ["3 frames", "has 2"]),
        (lambda t: t.replace("MOTION", "MOTON"), ["MOTION"]),
        (lambda t: t.replace("Xrotation Xposition", "Xrotation Wposition"), ["Wposition"]),
        (lambda t: t.replace("Frame Time: 0.5", "Frame Time: 0"), ["Frame Time"]),
        (
            lambda t: t.replace("OFFSET 1 0 0\n    CHANNELS", "OFFSET 1 zero 0\n    CHANNELS"),
            ["'zero'"],
        ),
    ],
)
def test_malformed_bvh(tmp_path: Path, mutate, words):
    text = SMALL.format(
        order="Zrotation Xrotation Yrotation",
        frames="0 0 0 0 0 0 0 0 1 0 0 0\n0 0 0 0 0 0 0 0 1 0 0 0",
    )
    path = _write(tmp_path, mutate(text))
    with pytest.raises(FormatError) as info:
        load_bvh(path)
    assert str(path) in str(info.value)
    for w in words:
        assert w in str(info.value)


def test_save_raw_frames(tmp_path: Path, assets: Path):
    sk, anim, fps = load_bvh(assets / "bvh/cmu/02_03.bvh")
    times = anim.frame_times(fps)[:10]
    tr, rot, _ = anim.sample_frames(sk, times)
    out = save_bvh(tmp_path / "raw.bvh", sk, (tr, rot), fps=fps)
    sk2, anim2, _ = load_bvh(out)
    a = forward_kinematics(sk, rot, tr)[..., :3, 3]
    tr2, rot2, _ = anim2.sample_frames(sk2, times)
    b = forward_kinematics(sk2, rot2, tr2)[..., :3, 3]
    np.testing.assert_allclose(a, b, atol=1e-6 * 40)


# ----------------------------------------------------------------------------- retargeting


def test_joint_matching_across_naming_schemes(assets: Path):
    target = default_character().skeleton
    for rel, expect in [
        ("bvh/cmu/02_01.bvh", {"l_upper_arm": "LeftArm", "l_shoulder": "LeftShoulder", "chest": "Spine1", "l_thigh": "LeftUpLeg"}),
        ("bvh/extra/bvh11_131_03.bvh", {"l_upper_arm": "LeftShoulder", "l_shoulder": "LeftCollar", "chest": "Chest2", "l_thigh": "LeftHip", "l_hand": "LeftWrist"}),
    ]:  # fmt: skip
        src = load_bvh(assets / rel)[0]
        m = match_joints(src, target)
        names = {target.names[t]: src.names[s] for t, s in m.items()}
        assert len(names) == 21
        for k, v in expect.items():
            assert names[k] == v
    mixamo = ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2",
              "mixamorig:LeftShoulder", "mixamorig:LeftArm", "mixamorig:LeftForeArm",
              "mixamorig:LeftUpLeg", "mixamorig:LeftLeg"]  # fmt: skip
    parents = [-1, 0, 1, 2, 3, 4, 5, 0, 7]
    sk = Skeleton.from_world_positions(mixamo, parents, np.arange(27.0).reshape(9, 3))
    names = {target.names[t]: sk.names[s] for t, s in match_joints(sk, target).items()}
    assert names["chest"] == "mixamorig:Spine2" and names["l_upper_arm"] == "mixamorig:LeftArm"
    assert names["l_shin"] == "mixamorig:LeftLeg" and names["spine"] == "mixamorig:Spine"


def test_cmu_walk_on_the_default_character(assets: Path):
    c = default_character()
    sk = c.skeleton
    src, anim, fps = load_bvh(assets / "bvh/cmu/02_01.bvh")
    clip = retarget(src, anim, sk, fps=30.0)
    tr, rot, sc = clip.sample_frames(sk, clip.frame_times(30.0))
    world = forward_kinematics(sk, rot, tr, sc)[..., :3, 3]
    hips = world[:, sk.index("hips")]
    feet = world[:, [sk.index("l_foot"), sk.index("r_foot")]]
    head = world[:, sk.index("head")]
    assert 0.75 < hips[:, 1].mean() < 1.0  # scaled from CMU units to this character
    assert -0.05 < feet[..., 1].min() < 0.15  # the ankles come near the floor
    assert np.all(head[:, 1] > hips[:, 1] + 0.4)  # upright
    assert np.ptp(hips[:, 2]) > 1.0  # walks forward (+z) over the clip
    # the legs alternate: the feet pass each other along the walking direction
    lead = feet[:, 0, 2] - feet[:, 1, 2]
    assert lead.max() > 0.2 and lead.min() < -0.2


def test_retarget_onto_the_same_skeleton_is_identity():
    sk = default_character().skeleton
    rng = np.random.default_rng(0)
    t_count = 8
    axes = rng.normal(size=(t_count, sk.num_joints, 3))
    from rig.animation import Animation
    from rig.transforms import quat_from_axis_angle

    rot = quat_from_axis_angle(axes, rng.uniform(-0.5, 0.5, size=(t_count, sk.num_joints)))
    tr = np.repeat(sk.rest_translations[None], t_count, axis=0)
    tr[:, 0] += rng.normal(scale=0.1, size=(t_count, 3))
    anim = Animation.from_frames("x", 10.0, tr, rot, joints=list(sk.names), translation_joints=[0])
    clip = retarget(sk, anim, sk, fps=10.0)
    a = _positions(sk, anim, 10.0)
    b = _positions(sk, clip, 10.0)
    np.testing.assert_allclose(b, a, atol=1e-9)


def test_gltf_skeleton_with_rest_rotations_to_bvh(assets: Path, tmp_path: Path):
    from rig.formats.gltf import load_gltf

    c = load_gltf(assets / "gltf/CesiumMan/glTF-Binary/CesiumMan.glb")
    sk, anim = c.skeleton, c.animations[0]
    assert np.abs(sk.rest_rotations[:, :3]).max() > 0.1  # glTF joints have rest rotations
    out = save_bvh(tmp_path / "cesium.bvh", sk, anim, fps=30.0)
    sk2, anim2, fps2 = load_bvh(out)
    # the BVH rest pose (offsets, identity rotations) is the glTF rest pose
    rest = forward_kinematics(sk, sk.rest_rotations)[:, :3, 3]
    rest2 = forward_kinematics(sk2, sk2.rest_rotations)[:, :3, 3]
    np.testing.assert_allclose(rest2, rest, atol=1e-5)  # 6 decimals per offset
    times = anim.frame_times(30.0)
    tr, rot, sc = anim.sample_frames(sk, times)
    a = forward_kinematics(sk, rot, tr, sc)[..., :3, 3]
    b = _positions(sk2, anim2, fps2)
    assert a.shape == b.shape
    np.testing.assert_allclose(b, a, atol=1e-5)
