"""The packaged default character (MakeHuman hm08 body + humanoid skeleton + bone heat weights)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.formats import default_character, load_character
from rig.formats.default import (
    DEFAULT_JOINTS,
    JOINT_NAMES,
    _model_transform,
    default_character_path,
    default_skeleton_from_helpers,
)
from rig.formats.mesh import group_centroids, read_obj
from rig.skeleton import bind_pose_world, forward_kinematics, skinning_palette
from rig.skinning import LinearBlendSkinner
from rig.transforms import quat_from_axis_angle

HUMANOID = {
    "hips", "spine", "chest", "neck", "head",
    "l_shoulder", "l_upper_arm", "l_forearm", "l_hand",
    "r_shoulder", "r_upper_arm", "r_forearm", "r_hand",
    "l_thigh", "l_shin", "l_foot", "l_toe", "r_thigh", "r_shin", "r_foot", "r_toe",
}  # fmt: skip


@pytest.fixture(scope="module")
def character():
    return default_character()


def test_file_is_packaged_small_and_attributed():
    path = default_character_path()
    assert path.is_file() and path.stat().st_size < 2_000_000
    attribution = (path.parent / "ATTRIBUTION.md").read_text()
    assert "CC0" in attribution and "MakeHuman" in attribution


def test_skeleton_is_the_humanoid(character):
    sk = character.skeleton
    assert set(sk.names) == HUMANOID and sk.names[0] == "hips"
    assert load_character("default").skeleton.names == sk.names
    parent = {
        n: (sk.names[p] if p >= 0 else None) for n, p in zip(sk.names, sk.parents, strict=True)
    }
    for name, p, _ in DEFAULT_JOINTS:
        assert parent[name] == p
    world = bind_pose_world(sk)[:, :3, 3]
    pos = dict(zip(sk.names, world, strict=True))
    # Y up, facing +Z, left = +X, standing on y = 0
    assert pos["head"][1] > pos["neck"][1] > pos["chest"][1] > pos["spine"][1] > pos["hips"][1]
    assert pos["l_hand"][0] > 0.3 and pos["r_hand"][0] < -0.3
    assert pos["l_toe"][2] > pos["l_foot"][2]
    assert pos["l_foot"][1] < 0.1 and pos["l_shin"][1] < pos["l_thigh"][1]
    for n in sk.names:  # exactly mirror-symmetric
        if n.startswith("l_"):
            np.testing.assert_allclose(pos["r_" + n[2:]], pos[n] * [-1, 1, 1], atol=1e-6)
    np.testing.assert_allclose(sk.rest_rotations, np.tile([0, 0, 0, 1.0], (21, 1)))


def test_mesh_is_metres_triangles_feet_on_floor(character):
    assert len(character.meshes) == 1
    m = character.meshes[0]
    lo, hi = character.bounds()
    assert abs(lo[1]) < 1e-4 and 1.6 < hi[1] - lo[1] < 1.8
    assert m.faces.shape[1] == 3 and m.num_vertices > 10000
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-4)


def test_weights_are_sane(character):
    m, sk = character.meshes[0], character.skeleton
    assert np.all(np.isfinite(m.weights)) and np.all(m.weights >= 0)
    np.testing.assert_allclose(m.weights.sum(axis=1), 1.0, atol=1e-5)
    assert m.joints.max() < sk.num_joints
    dominant = m.joints[np.arange(m.num_vertices), np.argmax(m.weights, axis=1)]
    counts = np.bincount(dominant, minlength=sk.num_joints)
    assert np.all(counts > 20), dict(zip(sk.names, counts, strict=True))
    world = bind_pose_world(sk)[:, :3, 3]
    p = m.positions
    # hand vertices beyond the wrist follow the hand; the top of the head follows the head
    hand = p[:, 0] > world[sk.index("l_hand"), 0] + 0.04
    assert np.mean(dominant[hand] == sk.index("l_hand")) > 0.95
    top = p[:, 1] > world[sk.index("head"), 1] + 0.08
    assert np.mean(dominant[top] == sk.index("head")) > 0.95
    shin = (p[:, 0] > 0.05) & (p[:, 1] > 0.15) & (p[:, 1] < 0.35)
    assert np.mean(dominant[shin] == sk.index("l_shin")) > 0.9
    # left and right got mirror-image weights: the dominant joint of mirrored vertices pairs up
    left = np.flatnonzero(p[:, 0] > 0.05)
    mirror = p[left] * [-1, 1, 1]
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(p).query(mirror)
    close = dist < 1e-4
    lname = np.array([sk.names[j] for j in dominant[left[close]]])
    rname = np.array([sk.names[j] for j in dominant[idx[close]]])
    swapped = np.char.replace(lname.astype(str), "l_", "r_")
    assert np.mean(swapped == rname) > 0.97


def test_posing_the_elbow_moves_only_the_arm(character):
    m, sk = character.meshes[0], character.skeleton
    rot = sk.rest_rotations.copy()
    rot[sk.index("l_forearm")] = quat_from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)
    world = forward_kinematics(sk, rot)
    skinner = LinearBlendSkinner(m.joints, m.weights, sk.num_joints, m.positions, m.normals)
    posed, _ = skinner(skinning_palette(world, sk.inverse_bind))
    moved = np.linalg.norm(posed - m.positions, axis=1) > 1e-3
    assert moved.sum() > 500
    assert np.all(m.positions[moved, 0] > 0.15)  # nothing right of the left shoulder moved
    elbow = bind_pose_world(sk)[sk.index("l_forearm"), :3, 3]
    hand_tip = np.argmax(m.positions[:, 0])
    assert posed[hand_tip, 2] > elbow[2] + 0.15  # the forearm swung forward


def test_generator_places_the_same_joints(assets: Path, character):
    obj = assets / "mesh/makehuman_base_hm08.obj"
    helpers = group_centroids(obj)
    body, faces, _ = read_obj(obj, ["body"])
    assert faces.shape[1] == 3 and len(body) == character.meshes[0].num_vertices
    skeleton, tips = default_skeleton_from_helpers(helpers, *_model_transform(helpers, body))
    assert skeleton.names == JOINT_NAMES
    np.testing.assert_allclose(
        bind_pose_world(skeleton)[:, :3, 3],
        bind_pose_world(character.skeleton)[:, :3, 3],
        atol=1e-6,
    )


def test_generator_script_rebuilds_an_equivalent_file(assets: Path, tmp_path: Path, character):
    import importlib.util

    script = Path(__file__).resolve().parents[3] / "tools" / "make_default_character.py"
    spec = importlib.util.spec_from_file_location("_make_default", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "rebuilt.glb"
    assert (
        module.main(["--mesh", str(assets / "mesh/makehuman_base_hm08.obj"), "-o", str(out)]) == 0
    )
    rebuilt = load_character(out)
    assert rebuilt.skeleton.names == character.skeleton.names
    np.testing.assert_allclose(
        rebuilt.meshes[0].positions, character.meshes[0].positions, atol=1e-6
    )
    a, b = rebuilt.meshes[0], character.meshes[0]
    # same dominant joint almost everywhere (the weights module may improve between builds)
    da = a.joints[np.arange(a.num_vertices), np.argmax(a.weights, axis=1)]
    db = b.joints[np.arange(b.num_vertices), np.argmax(b.weights, axis=1)]
    assert np.mean(da == db) > 0.95
