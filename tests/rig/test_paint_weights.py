"""The weight-painting brush (rig.weights.paint): add, subtract and smooth dabs keep every row
summing to 1, reach only the vertices within the radius, mirror across the character's
symmetry plane, and undo/redo restore the exact arrays."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import RigError
from rig.weights.energy import dirichlet_energy
from rig.weights.paint import (
    BrushOperation,
    WeightHistory,
    bone_weight,
    brush_falloff,
    mirror_bone_names,
    mirror_map,
    one_ring,
    paint_dab,
    widen_influences,
)
from tests.support.characters import cylinder_character


def _cylinder():
    mesh = cylinder_character().meshes[0]
    joints, weights = widen_influences(mesh.joints, mesh.weights)
    return mesh, joints, weights


def test_falloff_is_one_at_the_centre_smooth_and_zero_beyond_the_radius() -> None:
    points = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    f = brush_falloff(points, np.zeros(3), 0.1)
    assert f[0] == 1.0 and 0.0 < f[1] < 1.0
    assert f[2] == 0.0 and f[3] == 0.0
    with pytest.raises(RigError, match="radius"):
        brush_falloff(points, np.zeros(3), 0.0)
    # from a previous dab: the band between the two is painted, not only the end
    band = brush_falloff(points, np.array([0.3, 0, 0]), 0.05, start=np.array([-0.1, 0, 0]))
    assert band.tolist() == [1.0, 1.0, 1.0, 1.0]
    beside = brush_falloff(np.array([[0.1, 0.06, 0]]), np.array([0.3, 0, 0]), 0.05,
                           start=np.zeros(3))  # fmt: skip
    assert beside[0] == 0.0


def test_add_raises_the_bone_near_the_hit_only_and_rows_sum_to_one() -> None:
    mesh, joints, weights = _cylinder()
    positions = np.asarray(mesh.positions, dtype=np.float64)
    centre = np.array([0.12, 0.2, 0.0])  # on the surface, low on the cylinder: all "base"
    radius = 0.15
    f = brush_falloff(positions, centre, radius)
    dab = paint_dab(joints, weights, 2, f, BrushOperation.ADD, 0.5)
    new_j, new_w = joints.copy(), weights.copy()
    dab.write_into(new_j, new_w)
    before = bone_weight(joints, weights, 2)
    after = bone_weight(new_j, new_w, 2)
    inside = np.linalg.norm(positions - centre, axis=1) < radius
    assert np.all(before == 0.0)
    assert np.all(after[inside] > 0.0)
    assert np.all(after[~inside] == 0.0)
    nearest = int(np.argmin(np.linalg.norm(positions - centre, axis=1)))
    assert after[nearest] == pytest.approx(0.5 * f[nearest], rel=1e-9)
    assert np.allclose(new_w.sum(axis=1), 1.0)
    # the vertices outside the brush are untouched, and only the touched rows are returned
    assert np.array_equal(new_w[~inside], weights[~inside])
    assert set(dab.rows.tolist()) == set(np.flatnonzero(f > 0).tolist())
    # the other influence was rescaled: base + tip = 1 where the middle bone has nothing
    assert np.allclose(bone_weight(new_j, new_w, 0)[inside] + after[inside], 1.0)


def test_a_new_bone_takes_the_smallest_slot_when_the_row_is_full() -> None:
    joints = np.array([[0, 1]])
    weights = np.array([[0.7, 0.3]])
    dab = paint_dab(joints, weights, 5, np.array([1.0]), BrushOperation.ADD, 0.5)
    assert dab.joints[0].tolist() == [0, 5]
    assert dab.weights[0] == pytest.approx([0.5, 0.5])


def test_subtract_lowers_the_bone_and_gives_the_rest_to_the_others() -> None:
    mesh, joints, weights = _cylinder()
    positions = np.asarray(mesh.positions, dtype=np.float64)
    centre = np.array([0.0, 0.6, 0.12])  # the middle of the blend: base and middle share
    f = brush_falloff(positions, centre, 0.1)
    dab = paint_dab(joints, weights, 1, f, BrushOperation.SUBTRACT, 1.0)
    rows = dab.rows
    before = bone_weight(joints, weights, 1)[rows]
    after = bone_weight(dab.joints, dab.weights, 1)
    assert np.all(after <= before + 1e-12) and np.any(after < before - 0.1)
    assert np.allclose(dab.weights.sum(axis=1), 1.0)


def test_subtracting_a_vertex_s_only_bone_moves_it_to_the_fallback_bone() -> None:
    joints = np.array([[1, 0, 0, 0]])
    weights = np.array([[1.0, 0, 0, 0]])
    kept = paint_dab(joints, weights, 1, np.ones(1), BrushOperation.SUBTRACT, 0.4)
    assert kept.weights[0].tolist() == [1.0, 0, 0, 0]  # nowhere to go: it stays
    moved = paint_dab(joints, weights, 1, np.ones(1), BrushOperation.SUBTRACT, 0.4, fallback_bone=0)
    assert bone_weight(moved.joints, moved.weights, 1)[0] == pytest.approx(0.6)
    assert bone_weight(moved.joints, moved.weights, 0)[0] == pytest.approx(0.4)


def test_smooth_lowers_the_dirichlet_energy_of_a_noisy_weight() -> None:
    mesh, joints, weights = _cylinder()
    rng = np.random.default_rng(3)
    noisy = weights.copy()
    band = (mesh.positions[:, 1] > 0.4) & (mesh.positions[:, 1] < 0.8)
    noisy[band, 1] = np.clip(noisy[band, 1] + rng.uniform(-0.3, 0.3, band.sum()), 0.0, 1.0)
    noisy[band, 0] = 1.0 - noisy[band, 1]
    adjacency = one_ring(mesh.faces, mesh.num_vertices)
    before = dirichlet_energy(mesh.positions, mesh.faces, joints, noisy)
    f = np.where(band, 1.0, 0.0)
    dab = paint_dab(joints, noisy, 1, f, BrushOperation.SMOOTH, 0.8, neighbours=adjacency)
    out = noisy.copy()
    out[dab.rows] = dab.weights
    assert dirichlet_energy(mesh.positions, mesh.faces, joints, out) < 0.5 * before
    assert np.allclose(out.sum(axis=1), 1.0)
    with pytest.raises(RigError, match="one-ring"):
        paint_dab(joints, noisy, 1, f, BrushOperation.SMOOTH, 0.8)


def test_one_ring_links_the_vertices_of_each_edge_once() -> None:
    adjacency = one_ring(np.array([[0, 1, 2], [0, 2, 3]]), 4)
    dense = adjacency.toarray()
    assert np.array_equal(dense, dense.T)
    assert dense[0].tolist() == [0, 1, 1, 1] and dense[1].tolist() == [1, 0, 1, 0]


def test_bone_names_mirror_in_every_common_scheme() -> None:
    names = ["hips", "l_thigh", "r_thigh", "LeftArm", "RightArm", "hand.L", "hand.R", "foot_l",
             "foot_r", "spine"]  # fmt: skip
    mirror = mirror_bone_names(names)
    assert [names[i] for i in mirror] == [
        "hips", "r_thigh", "l_thigh", "RightArm", "LeftArm", "hand.R", "hand.L", "foot_r",
        "foot_l", "spine",
    ]  # fmt: skip


def test_mirror_map_pairs_the_default_character_s_left_and_right() -> None:
    from rig.formats import default_character

    character = default_character()
    positions = np.concatenate([m.positions for m in character.meshes])
    mirror = mirror_map(positions, character.skeleton.names)
    names = character.skeleton.names
    assert names[mirror.bone[names.index("l_forearm")]] == "r_forearm"
    paired = mirror.vertex >= 0
    assert paired.mean() > 0.9
    reflected = positions[paired].copy()
    reflected[:, 0] = 2 * mirror.plane_x - reflected[:, 0]
    assert np.abs(positions[mirror.vertex[paired]] - reflected).max() < 0.03


def test_undo_and_redo_restore_the_exact_arrays() -> None:
    mesh, joints, weights = _cylinder()
    original_j, original_w = joints.copy(), weights.copy()
    history = WeightHistory(joints, weights)
    positions = np.asarray(mesh.positions, dtype=np.float64)
    assert history.undo() is None and history.redo() is None
    history.begin()
    for y in (0.2, 0.25, 0.3):  # one stroke of three overlapping dabs
        f = brush_falloff(positions, np.array([0.12, y, 0.0]), 0.1)
        dab = paint_dab(joints, weights, 2, f, BrushOperation.ADD, 0.3)
        history.record(dab.rows)
        dab.write_into(joints, weights)
    edit = history.commit()
    assert edit is not None
    painted_j, painted_w = joints.copy(), weights.copy()
    assert not np.array_equal(painted_w, original_w)
    assert len(edit.before.rows) < len(joints)  # only the changed rows are stored
    undone = history.undo()
    assert undone is not None
    assert np.array_equal(joints, original_j) and np.array_equal(weights, original_w)
    assert history.redo() is not None
    assert np.array_equal(joints, painted_j) and np.array_equal(weights, painted_w)
    # a stroke that changes nothing is not an undo step
    history.begin()
    history.record(np.array([0, 1]))
    assert history.commit() is None
    assert len(history.undo_stack) == 1
