"""The tet mesh helpers of bounded biharmonic weights: point location, point insertion (the
bones' handles), the closed-surface check and fTetWild's tetrahedralisation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from rig.errors import GeometryError
from rig.weights.tets import insert_points, locate, open_edges, signed_volumes, tetrahedralise

# a unit cube as five positively oriented tets
CUBE = np.array(
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]],
    dtype=float,
)
CUBE_TETS = np.array([[0, 1, 2, 4], [1, 3, 2, 7], [1, 2, 4, 7], [1, 7, 4, 5], [2, 4, 7, 6]])


def cube_tets() -> tuple[np.ndarray, np.ndarray]:
    tets = CUBE_TETS.copy()
    flip = signed_volumes(CUBE, tets) < 0
    tets[flip] = tets[flip][:, [1, 0, 2, 3]]
    return CUBE.copy(), tets


def test_locate_finds_the_containing_tet_and_its_barycentric_coordinates():
    vertices, tets = cube_tets()
    assert signed_volumes(vertices, tets).sum() == pytest.approx(1.0)
    rng = np.random.default_rng(3)
    points = np.concatenate([rng.uniform(0.01, 0.99, (200, 3)), [[2.0, 0.5, 0.5]]])
    tet, bary, inside = locate(vertices, tets, points)
    assert inside[:-1].all() and not inside[-1]
    assert np.all(bary[:-1] >= -1e-9)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    rebuilt = np.einsum("pk,pkc->pc", bary, vertices[tets[tet]])
    np.testing.assert_allclose(rebuilt, points, atol=1e-12)  # also outside: extrapolation
    assert bary[-1].min() < 0


def test_the_best_centred_point_of_each_tet_becomes_a_vertex_and_the_volume_is_kept():
    vertices, tets = cube_tets()
    rng = np.random.default_rng(4)
    # many points per tet, one near a face, one at a corner, one outside
    points = np.concatenate(
        [
            rng.uniform(0.05, 0.95, (200, 3)),
            [[0.5, 0.5, 1e-4], [1e-3, 1e-3, 1e-3], [1.5, 0.5, 0.5]],
        ]
    )
    tet, bary, _ = locate(vertices, tets, points)
    new_vertices, new_tets, vertex = insert_points(vertices, tets, points)
    assert vertex[-1] == -1  # outside the mesh
    assert vertex[-2] == 0  # at corner 0: takes it
    assert vertex[-3] == -2  # 1e-4 above the bottom face: passed over
    inserted = np.flatnonzero(vertex >= len(vertices))
    assert len(inserted) == len(tets)  # one per tet, every tet had a well centred point
    np.testing.assert_allclose(new_vertices[vertex[inserted]], points[inserted])
    for i in inserted:  # the best centred of its tet
        same = tet == tet[i]
        assert bary[i].min() == pytest.approx(bary[same].min(axis=1).max())
    assert np.all(vertex[:-3][~np.isin(np.arange(200), inserted)] == -2)
    volumes = signed_volumes(new_vertices, new_tets)
    assert np.all(volumes > 0)  # orientation kept, nothing flat
    assert volumes.sum() == pytest.approx(1.0)
    assert len(new_tets) == len(tets) + 3 * len(inserted)
    # a point inside the refined mesh is found in one of the children
    t2, b2, inside2 = locate(new_vertices, new_tets, points[:200])
    assert inside2.all()


def test_open_edges_counts_the_holes_of_a_surface():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    assert open_edges(vertices, faces) == 0
    assert open_edges(vertices, faces[1:]) == 3  # one triangle missing: its three edges


def test_an_open_surface_cannot_be_tetrahedralised_and_the_error_says_what_to_do():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    with pytest.raises(GeometryError) as info:
        tetrahedralise(np.asarray(sphere.vertices), np.asarray(sphere.faces)[5:], what="ball.obj")
    message = str(info.value)
    assert message.startswith("ball.obj:")
    assert "open" in message and "--method heat" in message and "Fill" in message


def test_tetrahedralise_fills_a_closed_surface(capfd, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the mesher's files stay in its own temp folder
    box = trimesh.creation.box(extents=[1.0, 2.0, 0.5])
    vertices, tets = tetrahedralise(
        np.asarray(box.vertices), np.asarray(box.faces), edge_length_fraction=0.2
    )
    volumes = signed_volumes(vertices, tets)
    assert np.all(volumes > 0)
    assert volumes.sum() == pytest.approx(1.0, rel=0.01)
    assert np.all(vertices.min(axis=0) > [-0.51, -1.01, -0.26])
    assert np.all(vertices.max(axis=0) < [0.51, 1.01, 0.26])
    out, _ = capfd.readouterr()
    assert out == ""  # the mesher's own log does not reach stdout
    assert list(tmp_path.iterdir()) == []
