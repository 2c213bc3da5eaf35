"""Bone heat weights on generated meshes (cylinder, boxes, broken meshes) and on the real
MakeHuman body; the bone segments of a skeleton; the progress helper."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import trimesh

from rig.errors import RigError
from rig.progress import Progress, progress_enabled, track
from rig.skeleton import Skeleton
from rig.weights import (
    bone_heat,
    bone_heat_weights,
    bone_segments,
    cotangent_laplacian,
    inside_volume,
)
from tests.support.characters import tube


def check_weights(joints, weights, v: int, k: int, num_joints: int) -> None:
    assert joints.shape == (v, k) and joints.dtype == np.uint16
    assert weights.shape == (v, k) and weights.dtype == np.float32
    assert np.all(weights >= 0)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(np.diff(weights, axis=1) <= 1e-7)  # sorted, largest first
    assert np.all(joints < num_joints)


def box(center, size=1.0, subdivisions=3):
    mesh = trimesh.creation.box(extents=[size, size, size])
    for _ in range(subdivisions):
        mesh = mesh.subdivide()
    mesh.apply_translation(center)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


# ----------------------------------------------------------------------------- cylinder


def test_two_bone_cylinder_weights_are_normalised_sparse_and_monotone_along_the_axis():
    vertices, faces = tube()
    segments = np.array([[[0, 0, 0], [0, 1, 0]], [[0, 1, 0], [0, 2, 0]]], dtype=float)
    result = bone_heat(vertices, faces, segments, max_influences=4, progress=False)
    joints, weights = result.joints, result.weights
    check_weights(joints, weights, len(vertices), 4, 2)
    assert np.all(weights[:, 2:] == 0)  # only two bones exist
    assert result.notes == [] and result.num_components == 1
    # weight of bone 1 per vertex, against height
    w1 = np.where(joints == 1, weights, 0).sum(axis=1)
    side = np.abs(np.linalg.norm(vertices[:, [0, 2]], axis=1) - 0.2) < 1e-6
    y = np.round(vertices[side, 1], 6)
    levels = np.unique(y)
    mean_w1 = np.array([w1[side][y == lv].mean() for lv in levels])
    assert mean_w1[0] < 0.02 and mean_w1[-1] > 0.98
    assert np.all(np.diff(mean_w1) >= -1e-6)  # monotone
    assert np.max(np.diff(mean_w1)) < 0.25  # smooth: no jump between neighbouring rings
    mid = levels[np.argmin(np.abs(levels - 1.0))]
    assert mean_w1[levels == mid][0] == pytest.approx(0.5, abs=0.1)
    # rotationally symmetric: every ring has (nearly) one weight
    spread = max(np.ptp(w1[side][y == lv]) for lv in levels)
    assert spread < 0.05


def test_a_vertex_near_a_bone_gets_it_as_its_largest_influence():
    vertices, faces = tube(length=3.0, along=61)
    segments = np.array(
        [[[0, 0, 0], [0, 1, 0]], [[0, 1, 0], [0, 2, 0]], [[0, 2, 0], [0, 3, 0]]], dtype=float
    )
    joints, weights = bone_heat_weights(vertices, faces, segments, max_influences=3, progress=False)
    check_weights(joints, weights, len(vertices), 3, 3)
    # vertices whose nearest bone is much closer than the others: mid-bone rings
    y = vertices[:, 1]
    for bone, (lo, hi) in enumerate([(0.0, 0.6), (1.35, 1.65), (2.4, 3.0)]):
        sel = (y >= lo) & (y <= hi)
        assert np.all(joints[sel, 0] == bone)
        assert weights[sel, 0].min() > 0.6


def test_skeleton_input_maps_several_segments_to_one_joint():
    # a Y-shaped skeleton: the root has two children, so it owns two segments
    names = ["root", "left", "right", "left_tip", "right_tip"]
    parents = [-1, 0, 0, 1, 2]
    pos = np.array([[0, 0, 0], [-1, 1, 0], [1, 1, 0], [-2, 2, 0], [2, 2, 0]], dtype=float)
    segments, owners = bone_segments(parents, pos, leaf_fraction=0.5)
    assert owners.tolist() == [0, 0, 1, 2, 3, 4]
    np.testing.assert_allclose(segments[4], [[-2, 2, 0], [-2.5, 2.5, 0]])
    # a root without children is a point
    seg, own = bone_segments([-1], [[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(seg, [[[1, 2, 3], [1, 2, 3]]]) and own.tolist() == [0]
    skeleton = Skeleton.from_world_positions(names, parents, pos)
    vertices, faces = box([0, 0.6, 0], size=0.5)
    joints, weights = bone_heat_weights(vertices, faces, skeleton, progress=False)
    check_weights(joints, weights, len(vertices), 4, 5)
    # the box sits around the root's two segments: the root dominates
    assert np.mean(joints[:, 0] == 0) > 0.9
    # a non-deforming root gets nothing; its children take over
    deforming = np.array([False, True, True, True, True])
    joints, weights = bone_heat_weights(
        vertices, faces, skeleton, deforming=deforming, progress=False
    )
    check_weights(joints, weights, len(vertices), 4, 5)
    assert not np.any((joints == 0) & (weights > 0))
    left = vertices[:, 0] < -0.05
    assert np.all(joints[left, 0] == 1) and np.all(joints[vertices[:, 0] > 0.05, 0] == 2)
    with pytest.raises(RigError, match="deforming must be"):
        bone_segments(parents, pos, deforming=[True])


def test_the_nearest_bone_behind_air_is_not_visible():
    # a torso (box, half-width 1) with an arm (thin tube) hanging 0.3 beside it: the torso's
    # side facing the arm is nearer the arm bone (0.45) than its own bone (1.0), but the
    # straight line to the arm bone leaves the body, so the torso's own bone must win
    torso_v, torso_f = box([0, 0, 0], size=2.0, subdivisions=4)
    arm_v, arm_f = tube(radius=0.15, length=1.6, around=16, along=17)
    arm_v = arm_v + [1.45, -0.8, 0.0]
    vertices = np.concatenate([torso_v, arm_v])
    faces = np.concatenate([torso_f, arm_f + len(torso_v)])
    segments = np.array([[[0, -0.9, 0], [0, 0.9, 0]], [[1.45, -0.8, 0], [1.45, 0.8, 0]]])
    joints, weights = bone_heat_weights(vertices, faces, segments, progress=False)
    check_weights(joints, weights, len(vertices), 4, 2)
    facing = (np.abs(torso_v[:, 0] - 1.0) < 1e-9) & (np.abs(torso_v[:, 1]) < 0.7)
    facing &= np.abs(torso_v[:, 2]) < 0.3
    assert facing.sum() > 20
    seg_d = np.abs(torso_v[facing, 0] - 1.45)  # to the arm bone (its y covers theirs)
    own_d = np.linalg.norm(torso_v[facing][:, [0, 2]], axis=1)
    assert np.all(seg_d < own_d)  # the arm bone IS the nearest one
    assert np.all(joints[: len(torso_v)][facing, 0] == 0)
    np.testing.assert_allclose(weights[: len(torso_v)][facing, 0], 1.0, atol=1e-3)
    assert np.all(joints[len(torso_v) :, 0] == 1)


# ----------------------------------------------------------------------------- robustness


def test_two_disjoint_boxes_are_solved_per_component():
    va, fa = box([0, 0, 0])
    vb, fb = box([3, 0, 0])
    vertices = np.concatenate([va, vb])
    faces = np.concatenate([fa, fb + len(va)])
    segments = np.array([[[0, -0.3, 0], [0, 0.3, 0]], [[3, -0.3, 0], [3, 0.3, 0]]], dtype=float)
    result = bone_heat(vertices, faces, segments, progress=False)
    check_weights(result.joints, result.weights, len(vertices), 4, 2)
    assert result.num_components == 2
    assert result.notes == []
    assert np.all(result.joints[: len(va), 0] == 0)
    assert np.all(result.joints[len(va) :, 0] == 1)
    np.testing.assert_allclose(result.weights[:, 0], 1.0, atol=1e-4)  # heat does not cross


def test_non_manifold_and_degenerate_mesh_does_not_crash_and_reports_the_fallbacks():
    vertices, faces = box([0, 0, 0], subdivisions=2)
    v = len(vertices)
    # a fin: two triangles hanging off an existing edge (three faces on that edge)
    e0, e1 = faces[0, 0], faces[0, 1]
    edge_mid = vertices[[e0, e1]].mean(axis=0)
    fin_tip = edge_mid + 0.7 * np.sign(edge_mid)  # sticking out of the box
    # a zero-area sliver: e0, e1 and their midpoint (collinear, nothing to weld)
    extra = [fin_tip, edge_mid, [9.0, 9.0, 9.0]]
    vertices = np.concatenate([vertices, extra])
    faces = np.concatenate(
        [faces, [[e0, e1, v]], [[e0, v + 1, e1]]]  # fin + a zero-area sliver
    )
    segments = np.array([[[0, -0.3, 0], [0, 0.0, 0]], [[0, 0.0, 0], [0, 0.3, 0]]], dtype=float)
    result = bone_heat(vertices, faces, segments, progress=False)
    check_weights(result.joints, result.weights, len(vertices), 4, 2)
    assert "regularised Laplacian" in result.fallbacks.values()
    assert any("used by no triangle" in n for n in result.notes)  # the stray vertex (9, 9, 9)
    # sane: the lower half follows bone 0, the upper half bone 1
    y = vertices[:v, 1]
    assert np.mean(result.joints[:v][y < -0.3, 0] == 0) > 0.95
    assert np.mean(result.joints[:v][y > 0.3, 0] == 1) > 0.95


def test_open_surface_and_collapsed_component_use_the_last_fallbacks():
    # an open grid (no inside: no vertex sees a bone) and a zero-area triangle
    grid = trimesh.creation.box(extents=[1, 1, 1])
    plane_v = np.array([[x, y, 5.0] for y in range(4) for x in range(4)], dtype=float)
    plane_f = np.array(
        [[i + 4 * j, i + 1 + 4 * j, i + 4 * (j + 1)] for j in range(3) for i in range(3)]
        + [
            [i + 1 + 4 * j, i + 1 + 4 * (j + 1), i + 4 * (j + 1)]
            for j in range(3)
            for i in range(3)
        ]
    )
    point_v = np.array([[7.0, 7.0, 7.0], [7.5, 7.0, 7.0], [8.0, 7.0, 7.0]])  # collinear
    point_f = np.array([[0, 1, 2]]) + len(plane_v)
    vertices = np.concatenate([plane_v, point_v, np.asarray(grid.vertices)])
    faces = np.concatenate([plane_f, point_f, np.asarray(grid.faces) + len(plane_v) + 3])
    segments = np.array([[[0, 0, -0.2], [0, 0, 0.2]], [[1.5, 1.5, 4.0], [1.5, 1.5, 4.5]]])
    result = bone_heat(vertices, faces, segments, progress=False)
    check_weights(result.joints, result.weights, len(vertices), 4, 2)
    kinds = set(result.fallbacks.values())
    assert "visibility ignored" in kinds  # the plane
    assert "regularised Laplacian" in kinds  # the zero-area triangle
    assert np.all(result.joints[: len(plane_v), 0] == 1)  # the plane is nearest bone 1
    assert np.all(result.joints[len(plane_v) + 3 :, 0] == 0)  # the box holds bone 0


def test_seams_are_welded_so_split_vertices_get_one_weight():
    mesh = trimesh.creation.box(extents=[0.6, 2.0, 0.6]).subdivide().subdivide()
    mesh.unmerge_vertices()  # every triangle has its own three vertices, like split seams
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    segments = np.array([[[0, -0.9, 0], [0, 0.0, 0]], [[0, 0.0, 0], [0, 0.9, 0]]])
    result = bone_heat(vertices, faces, segments, progress=False)
    check_weights(result.joints, result.weights, len(vertices), 4, 2)
    assert result.num_components == 1 and result.welded > 0 and result.notes == []
    key = np.round(vertices, 9)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    for g in range(inverse.max() + 1):  # coincident input vertices: identical weights
        same = np.flatnonzero(inverse.ravel() == g)
        assert np.all(result.weights[same] == result.weights[same[0]])
    # without welding every triangle is its own component (and still gets sane weights)
    unwelded = bone_heat(vertices, faces, segments, weld=False, progress=False)
    assert unwelded.num_components == len(faces)
    check_weights(unwelded.joints, unwelded.weights, len(vertices), 4, 2)
    y = vertices[:, 1]
    assert np.all(result.joints[y < -0.5, 0] == 0) and np.all(result.joints[y > 0.5, 0] == 1)


def test_failed_factorization_falls_back_to_inverse_distance(monkeypatch):
    import rig.weights.heat

    va, fa = box([0, 0, 0], subdivisions=1)
    vb, fb = box([3, 0, 0], subdivisions=1)
    vertices = np.concatenate([va, vb])
    faces = np.concatenate([fa, fb + len(va)])
    segments = np.array([[[0, -0.3, 0], [0, 0.3, 0]], [[3, -0.3, 0], [3, 0.3, 0]]], dtype=float)
    calls = []

    def singular(system, rhs):
        calls.append(system.shape[0])
        return None

    monkeypatch.setattr(rig.weights.heat, "_factor_solve", singular)
    result = bone_heat(vertices, faces, segments, progress=False)
    # one joint attempt, then one per component, then inverse distance for both
    assert calls == [len(vertices), len(va), len(vb)]
    assert result.fallbacks == {0: "inverse distance", 1: "inverse distance"}
    assert len(result.notes) == 2
    check_weights(result.joints, result.weights, len(vertices), 4, 2)
    assert np.all(result.joints[: len(va), 0] == 0) and np.all(result.joints[len(va) :, 0] == 1)


def test_a_vertex_on_a_bone_gets_that_bone():
    vertices, faces = tube()
    vertices = np.concatenate([vertices, [[0.0, 0.5, 0.0]]])  # exactly on bone 0...
    faces = np.concatenate([faces, [[len(vertices) - 1, faces[0, 0], faces[0, 1]]]])  # ...linked
    segments = np.array([[[0, 0, 0], [0, 1, 0]], [[0, 1, 0], [0, 2, 0]]], dtype=float)
    joints, weights = bone_heat_weights(vertices, faces, segments, progress=False)
    check_weights(joints, weights, len(vertices), 4, 2)
    assert joints[-1, 0] == 0 and weights[-1, 0] > 0.99


def test_bad_arrays_raise_rig_error():
    vertices, faces = box([0, 0, 0], subdivisions=0)
    seg = np.zeros((1, 2, 3))
    with pytest.raises(RigError, match="face indices"):
        bone_heat_weights(vertices, faces + 100, seg, progress=False)
    with pytest.raises(RigError, match="bones must be"):
        bone_heat_weights(vertices, faces, np.zeros((2, 4)), progress=False)
    with pytest.raises(RigError, match="vertices must be"):
        bone_heat_weights(vertices[:, :2], faces, seg, progress=False)
    with pytest.raises(RigError, match="max_influences"):
        bone_heat_weights(vertices, faces, seg, max_influences=9, progress=False)


def test_cotangent_laplacian_and_inside_volume_basics():
    vertices, faces = box([0, 0, 0], size=2.0, subdivisions=2)
    lap, areas, degenerate = cotangent_laplacian(vertices, faces)
    np.testing.assert_allclose(np.asarray(lap.sum(axis=1)).ravel(), 0.0, atol=1e-12)
    assert abs(lap - lap.T).max() < 1e-12
    assert areas.sum() == pytest.approx(24.0) and not degenerate.any()
    # the Laplacian of a linear function vanishes at interior vertices of a flat face
    f = vertices @ np.array([0.3, -0.2, 0.1])
    inner = np.all(np.abs(vertices) < 0.999, axis=1) | (np.sum(np.abs(vertices) > 0.999, 1) == 1)
    assert np.abs((lap @ f)[inner]).max() < 1e-9
    volume = inside_volume(vertices, faces, resolution=32)
    probe = np.array([[0, 0, 0], [0.9, 0.9, 0.9], [1.2, 0, 0], [0, 0, -3]], dtype=float)
    assert volume.contains(probe).tolist() == [True, True, False, False]


# ----------------------------------------------------------------------------- MakeHuman


MAKEHUMAN_JOINTS = (
    # name, parent
    ("pelvis", None), ("spine-4", "pelvis"), ("spine-3", "spine-4"), ("spine-2", "spine-3"),
    ("spine-1", "spine-2"), ("neck", "spine-1"), ("head", "neck"),
    ("l-clavicle", "spine-1"), ("l-shoulder", "l-clavicle"), ("l-elbow", "l-shoulder"),
    ("l-hand", "l-elbow"), ("r-clavicle", "spine-1"), ("r-shoulder", "r-clavicle"),
    ("r-elbow", "r-shoulder"), ("r-hand", "r-elbow"),
    ("l-upper-leg", "pelvis"), ("l-knee", "l-upper-leg"), ("l-ankle", "l-knee"),
    ("l-foot-1", "l-ankle"), ("r-upper-leg", "pelvis"), ("r-knee", "r-upper-leg"),
    ("r-ankle", "r-knee"), ("r-foot-1", "r-ankle"),
)  # fmt: skip


def makehuman_body(path: Path):
    """(vertices (V, 3), triangles (F, 3), Skeleton) of the `body` group; joint positions are
    the centroids of the `joint-*` helper groups."""
    from rig.formats.mesh import group_centroids, read_obj

    helpers = group_centroids(path)
    vertices, triangles, _ = read_obj(path, ["body"])
    names = [n for n, _ in MAKEHUMAN_JOINTS]
    parents = [-1 if p is None else names.index(p) for _, p in MAKEHUMAN_JOINTS]
    pos = np.array([helpers[f"joint-{n}"] for n in names])
    return vertices, triangles, Skeleton.from_world_positions(names, parents, pos)


def test_makehuman_body_hands_follow_the_hand_or_forearm(assets):
    vertices, triangles, skeleton = makehuman_body(assets / "mesh" / "makehuman_base_hm08.obj")
    result = bone_heat(vertices, triangles, skeleton, progress=False)
    joints, weights = result.joints, result.weights
    check_weights(joints, weights, len(vertices), 4, skeleton.num_joints)
    assert result.num_components == 1
    pos = np.linalg.inv(skeleton.inverse_bind)[:, :3, 3]
    for side in "lr":
        hand, elbow = skeleton.index(f"{side}-hand"), skeleton.index(f"{side}-elbow")
        direction = pos[hand] - pos[elbow]
        direction /= np.linalg.norm(direction)
        # the hand: beyond the wrist along the forearm, within 3 units of the wrist
        rel = vertices - pos[hand]
        sel = (rel @ direction > 0) & (np.linalg.norm(rel, axis=1) < 3.0)
        assert sel.sum() > 1000
        assert np.all(np.isin(joints[sel, 0], [hand, elbow]))
    # the head's top, the feet's soles and the belly follow the expected joints
    top = vertices[:, 1] > vertices[:, 1].max() - 0.3
    assert np.all(joints[top, 0] == skeleton.index("head"))
    sole = vertices[:, 1] < vertices[:, 1].min() + 0.2
    assert np.all(
        np.isin(
            joints[sole, 0], [skeleton.index(f"{s}-{j}") for s in "lr" for j in ("ankle", "foot-1")]
        )
    )
    # left and right are mirror images (the mesh is symmetric): same counts per side
    left = np.array([skeleton.index(n) for n, _ in MAKEHUMAN_JOINTS if n.startswith("l-")])
    right = np.array([skeleton.index(n) for n, _ in MAKEHUMAN_JOINTS if n.startswith("r-")])
    counts = np.bincount(joints[:, 0], minlength=skeleton.num_joints)
    assert np.abs(counts[left] - counts[right]).max() <= 0.05 * counts[left].max()


# ----------------------------------------------------------------------------- progress


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_silent_off_a_terminal_and_draws_on_one(monkeypatch):
    monkeypatch.delenv("RIG_NO_PROGRESS", raising=False)
    quiet = io.StringIO()
    with Progress("job", total=2, stream=quiet) as bar:
        bar.update(description="step")
        bar.advance()
    assert quiet.getvalue() == "" and not bar.active
    assert list(track(range(3), "x", stream=quiet)) == [0, 1, 2] and quiet.getvalue() == ""
    term = FakeTerminal()
    with Progress("job", total=2, stream=term, transient=False) as bar:
        bar.update(description="step one")
        bar.advance(2)
    assert bar.active and "job: step one" in term.getvalue()
    assert not progress_enabled(False, term)
    monkeypatch.setenv("RIG_NO_PROGRESS", "1")
    assert not progress_enabled(True, term)
