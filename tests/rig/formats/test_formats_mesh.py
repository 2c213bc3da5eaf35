"""Plain meshes, skeleton files, automatic rigging, mesh output, load_character dispatch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from rig.errors import ConfigError, FormatError
from rig.formats import load_character, load_motion, save_mesh
from rig.formats.mesh import read_obj
from rig.formats.skeleton_file import load_skeleton_file, skeleton_to_dict
from rig.skeleton import bind_pose_world

OBJ = """# two groups
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 5 5 5
v 6 5 5
v 6 6 5
g skin
f 1/1 2/2 3/3 4/4
g helper
f -3 -2 -1
"""


def test_read_obj_groups_and_triangulation(tmp_path: Path):
    p = tmp_path / "m.obj"
    p.write_text(OBJ)
    pos, faces, groups = read_obj(p, ["skin"])
    assert pos.shape == (4, 3)  # the helper's vertices are dropped
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3]])
    pos, faces, groups = read_obj(p)
    assert len(faces) == 3
    np.testing.assert_array_equal(faces[2], [4, 5, 6])  # negative indices count back
    np.testing.assert_array_equal(np.sort(groups["helper"]), [4, 5, 6])
    with pytest.raises(FormatError, match="no faces in group"):
        read_obj(p, ["body"])


SKELETON_JSON = {
    "joints": [
        {"name": "tip", "parent": "base", "position": [0, 1.0, 0], "limits_deg": {"x": [-10, 90]}},
        {"name": "base", "position": [0, 0.0, 0]},
    ]
}
SKELETON_TOML = """
units = "cm"
[[joints]]
name = "base"
position = [0, 0, 0]
[[joints]]
name = "tip"
parent = "base"
position = [0, 100, 0]
"""


def test_skeleton_files(tmp_path: Path):
    pj = tmp_path / "s.json"
    pj.write_text(json.dumps(SKELETON_JSON))
    pt = tmp_path / "s.toml"
    pt.write_text(SKELETON_TOML)
    a, b = load_skeleton_file(pj), load_skeleton_file(pt)
    for sk in (a, b):
        assert sk.names == ("base", "tip")  # parents first
        np.testing.assert_allclose(bind_pose_world(sk)[1, :3, 3], [0, 1, 0])
    np.testing.assert_allclose(np.degrees(a.limits[1, 0]), [-10, 90])
    assert skeleton_to_dict(a)["joints"][1]["limits_deg"] == {"x": [-10.0, 90.0]}
    bad = {"joints": [{"name": "a", "parent": "nobody", "position": [0, 0, 0]}]}
    pj.write_text(json.dumps(bad))
    with pytest.raises(ConfigError, match="'nobody'"):
        load_skeleton_file(pj)
    pj.write_text('{"joints": [{"name": "a", "position": [0, 0]}]}')
    with pytest.raises(ConfigError, match="position"):
        load_skeleton_file(pj)


def test_rig_a_plain_mesh_with_automatic_weights(tmp_path: Path):
    mesh = trimesh.creation.cylinder(radius=0.1, height=2.0, sections=16)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    mesh.apply_translation([0, 1.0, 0])  # y from 0 to 2
    mesh = mesh.subdivide().subdivide()
    path = tmp_path / "tube.ply"
    mesh.export(path)
    sk = tmp_path / "s.json"
    SKELETON_JSON["joints"].append({"name": "end", "parent": "tip", "position": [0, 2.0, 0]})
    sk.write_text(json.dumps(SKELETON_JSON))
    SKELETON_JSON["joints"].pop()
    c = load_character(path, skeleton=sk)
    m = c.meshes[0]
    assert c.skeleton.names == ("base", "tip", "end")
    np.testing.assert_allclose(m.weights.sum(axis=1), 1.0, atol=1e-5)
    y = m.positions[:, 1]
    dominant = m.joints[np.arange(len(m.joints)), np.argmax(m.weights, axis=1)]
    assert np.all(dominant[y < 0.5] == 0)
    assert np.all(dominant[(y > 1.2) & (y < 1.8)] == 1)
    with pytest.raises(FormatError, match="no skeleton"):
        load_character(path)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".glb"])
def test_save_mesh_roundtrip(tmp_path: Path, suffix: str):
    box = trimesh.creation.box()
    normals = np.asarray(box.vertex_normals)
    out = save_mesh(tmp_path / f"box{suffix}", box.vertices, normals, box.faces)
    back = trimesh.load(out, force="mesh", process=False)
    assert len(back.faces) == len(box.faces)
    np.testing.assert_allclose(
        np.sort(back.vertices, axis=0), np.sort(box.vertices, axis=0), atol=1e-6
    )
    with pytest.raises(FormatError, match="cannot write"):
        save_mesh(tmp_path / "box.fbx", box.vertices, normals, box.faces)


def test_dispatch_by_extension(tmp_path: Path, assets: Path):
    with pytest.raises(FormatError, match="unknown character format"):
        load_character(tmp_path / "thing.fbx")
    with pytest.raises(FormatError, match="unknown motion format"):
        load_motion(tmp_path / "thing.c3d")
    c = load_character(assets / "bvh/extra/fairmotion_sinusoidal.bvh")
    assert c.meshes == [] and len(c.animations) == 1
    m = load_motion(assets / "gltf/RiggedSimple/glTF-Binary/RiggedSimple.glb")
    assert m.fps is None and len(m.animations) == 1 and m.skeleton.num_joints == 2
    with pytest.raises(FileNotFoundError):
        load_character(tmp_path / "missing.glb")
