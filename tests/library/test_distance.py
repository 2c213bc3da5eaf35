"""The pose distance of Kovar et al.: the vectorised matrix against the per-pair closed form,
and its invariance to moving and turning a clip on the floor."""

from __future__ import annotations

import numpy as np

from rig.library.distance import (
    align_2d,
    cloud_distance,
    distance_matrix,
    uniform_weights,
    window_clouds,
    window_starts,
)
from rig.library.features import rotate_y


def test_matrix_matches_the_per_pair_closed_form():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(17, 24, 3))
    b = rng.normal(size=(11, 24, 3))
    w = rng.uniform(0.5, 1.5, size=24)
    w /= w.sum()
    fast = distance_matrix(a, b, w, block_rows=5, dtype=np.float64)
    slow = np.array([[cloud_distance(x, y, w) for y in b] for x in a])
    np.testing.assert_allclose(fast, slow, atol=1e-10)
    assert slow.min() > 0.1  # random clouds are far apart: the comparison is not trivial


def test_align_2d_recovers_a_floor_move():
    rng = np.random.default_rng(4)
    cloud = rng.normal(size=(30, 3))
    moved = rotate_y(cloud, -1.1)
    moved[:, 0] += 2.5
    moved[:, 2] -= 0.75
    theta, x0, z0 = align_2d(moved, cloud, uniform_weights(30))
    assert np.isclose(theta, -1.1) and np.isclose(x0, 2.5) and np.isclose(z0, -0.75)


def test_a_clip_moved_and_turned_on_the_floor_is_at_distance_zero(cmu_library):
    lib = cmu_library
    window = 10
    clip = lib.clips[lib.clip_index("07_03")]
    positions = lib.positions[clip.start : clip.stop]
    starts = window_starts(np.array([0, len(positions)]), window)
    clouds = window_clouds(positions, starts, window)
    moved_positions = rotate_y(positions, 2.4)
    moved_positions[..., 0] += 7.0
    moved_positions[..., 2] -= 3.0
    moved = window_clouds(moved_positions, starts, window)
    d = distance_matrix(clouds, moved, dtype=np.float64)
    assert np.sqrt(d.diagonal()).max() < 1e-6  # metres
    # and it is a real distance: other frames of the walk are centimetres away
    off = np.sqrt(d[np.abs(starts[:, None] - starts[None, :]) >= 5])
    assert off.min() > 0.01
    # a vertical move is not forgiven (only floor moves are aligned)
    lifted = clouds + np.array([0.0, 0.2, 0.0])
    np.testing.assert_allclose(np.sqrt(distance_matrix(clouds, lifted).diagonal()), 0.2, rtol=1e-4)
