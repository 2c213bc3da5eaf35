"""rig.ik.scalar, the Python-float kernels of the small chains, against the references
(rig.transforms, rig.skeleton.forward_kinematics, numpy's solvers), and the two small-chain
FKs (12-tuple rows with scales, 16-tuple rows composing quaternions) against each other."""

from __future__ import annotations

import numpy as np
import pytest

from rig import kernels
from rig import transforms as tf
from rig.ik import scalar as sc
from rig.ik.limits import clamp_rotations
from rig.ik.targets import rotation_error
from rig.skeleton import Skeleton, forward_kinematics
from tests.support.skeletons import random_skeleton

RNG_SEEDS = range(5)


def quats(n: int, seed: int) -> np.ndarray:
    return tf.quat_normalize(np.random.default_rng(seed).normal(size=(n, 4)))


def rows_of(a: np.ndarray) -> list[tuple]:
    return [tuple(r) for r in a.tolist()]


def test_quaternion_kernels_match_transforms():
    a, b = quats(20, 1), quats(20, 2)
    v = np.random.default_rng(3).normal(size=(20, 3))
    for i in range(20):
        np.testing.assert_allclose(sc.qmul(tuple(a[i]), tuple(b[i])), tf.quat_mul(a[i], b[i]))
        np.testing.assert_allclose(sc.qrot(tuple(a[i]), tuple(v[i])), tf.quat_rotate(a[i], v[i]))
        np.testing.assert_array_equal(sc.conj(tuple(a[i])), tf.quat_conjugate(a[i]))
        u, w = tuple(v[i]), tuple(v[(i + 1) % 20])
        np.testing.assert_allclose(sc.qbetween(u, w), tf.quat_between(v[i], v[(i + 1) % 20]))
    # opposite directions: a half turn about a perpendicular axis
    half = sc.qbetween((1.0, 2.0, 0.5), (-2.0, -4.0, -1.0))
    np.testing.assert_allclose(tf.quat_rotate(np.array(half), [1.0, 2.0, 0.5]), [-1, -2, -0.5])


def test_hinge_turn_is_about_its_axis():
    rng = np.random.default_rng(4)
    for _ in range(10):
        axis = tf.quat_rotate(quats(1, int(rng.integers(1000)))[0], [0.0, 0.0, 1.0])
        u, v = rng.normal(size=3), rng.normal(size=3)
        q = np.array(sc.qhinge(tuple(axis), tuple(u), tuple(v)))
        rot_axis, _ = tf.quat_to_axis_angle(q)
        assert abs(abs(rot_axis @ axis) - 1.0) < 1e-9
        # u's projection is turned onto v's
        proj = tf.quat_rotate(q, u - (u @ axis) * axis)
        target = v - (v @ axis) * axis
        np.testing.assert_allclose(np.cross(proj, target) @ axis, 0.0, atol=1e-12)
        assert proj @ target > 0


def chain_world_rows(sk: Skeleton, q: np.ndarray, quat_rows: bool) -> list:
    """Both small-chain FKs over all joints of sk (the model space as the one base)."""
    qs, ts = rows_of(q), sk.rest_translations.tolist()
    parents = [sk.num_joints if p < 0 else int(p) for p in sk.parents.tolist()]
    if quat_rows:
        world = [sc.IDENTITY_ROW_Q] * (sk.num_joints + 1)
        sc.fk_quat_rows(qs, ts, parents, world, frozenset())
    else:
        world = [sc.IDENTITY_ROW] * (sk.num_joints + 1)
        scales = None if sk.unit_scales else rows_of(sk.rest_scales)
        sc.fk_rows(qs, ts, parents, scales, world, frozenset())
    return world[: sk.num_joints]


def as_matrices(rows: list) -> np.ndarray:
    m = np.zeros((len(rows), 4, 4))
    for k, r in enumerate(rows):
        m[k, :3, :3] = np.reshape(r[:9], (3, 3))
        m[k, :3, 3] = r[9:12]
        m[k, 3, 3] = 1.0
    return m


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_the_two_chain_fks_match_the_reference_and_each_other(seed):
    sk = random_skeleton(12, seed=seed)
    q = quats(12, seed + 10)
    reference = forward_kinematics(sk, q)
    matrix_rows = chain_world_rows(sk, q, quat_rows=False)
    quat_rows = chain_world_rows(sk, q, quat_rows=True)
    np.testing.assert_allclose(as_matrices(matrix_rows), reference, atol=1e-12)
    np.testing.assert_allclose(as_matrices(quat_rows), reference, atol=1e-12)
    np.testing.assert_allclose(as_matrices(quat_rows), as_matrices(matrix_rows), atol=1e-12)
    # the 16-tuples carry the model-space rotation as a quaternion too
    world_q = np.array([r[12:] for r in quat_rows])
    np.testing.assert_allclose(tf.quat_to_matrix(world_q), reference[:, :3, :3], atol=1e-12)
    # with scales: the 12-tuple FK
    scaled = random_skeleton(12, seed=seed, scales=True)
    np.testing.assert_allclose(
        as_matrices(chain_world_rows(scaled, q, quat_rows=False)),
        forward_kinematics(scaled, q),
        atol=1e-12,
    )


def test_position_only_slots_and_the_fused_step():
    sk = random_skeleton(8, seed=20)
    q = quats(8, 21)
    parents = [8 if p < 0 else int(p) for p in sk.parents.tolist()]
    leaves = frozenset(j for j in range(8) if j not in parents)
    world = [sc.IDENTITY_ROW_Q] * 9
    sc.fk_quat_rows(rows_of(q), sk.rest_translations.tolist(), parents, world, leaves)
    reference = forward_kinematics(sk, q)
    for j in leaves:  # the origin only
        np.testing.assert_allclose(world[j][9:12], reference[j, :3, 3], atol=1e-12)
    # a step applied in the same pass: q (h, 1) normalized, then the FK of the stepped pose
    half = [0.01 * (k + 1) for k in range(24)] + [0.0]
    moves = [(k % 3, k) if k % 2 else (3, 3 * k, 3 * k + 1, 24) for k in range(8)]
    world = [sc.IDENTITY_ROW_Q] * 9
    used = sc.fk_quat_rows(
        rows_of(q), sk.rest_translations.tolist(), parents, world, frozenset(), half, moves
    )
    for k, move in enumerate(moves):
        h = np.zeros(3)
        if move[0] < 3:
            h[move[0]] = half[move[1]]
        else:
            h[:] = [half[i] for i in move[1:]]
        want = tf.quat_normalize(tf.quat_mul(q[k], np.r_[h, 1.0]))
        np.testing.assert_allclose(used[k], want, atol=1e-14)
        np.testing.assert_allclose(sc.stepped(tuple(q[k]), move, half), want, atol=1e-14)
    np.testing.assert_allclose(
        as_matrices(world[:8]), forward_kinematics(sk, np.array(used)), atol=1e-12
    )


def test_clamp_row_matches_the_numpy_clamp():
    rng = np.random.default_rng(30)
    rest = quats(40, 31)
    q = tf.quat_normalize(tf.quat_mul(rest, tf.quat_from_euler(rng.uniform(-1, 1, (40, 3)))))
    lo = np.tile([-0.3, -0.1, -np.inf], (40, 1))
    hi = np.tile([0.2, 0.1, 0.5], (40, 1))
    want = clamp_rotations(q, rest, lo, hi)
    for k in range(40):
        got = sc.clamp_row(tuple(q[k]), tuple(rest[k]), tuple(lo[k]), tuple(hi[k]))
        np.testing.assert_allclose(got, want[k], atol=1e-12)


def test_rotation_error_row_matches_numpy_including_half_turns():
    goal = quats(30, 40)
    cur = quats(30, 41)
    # half turns between goal and current: the numpy fallback
    cur[:5] = tf.quat_mul(
        goal[:5], tf.quat_from_axis_angle(np.eye(3)[[0, 1, 2, 0, 1]], np.full(5, np.pi))
    )
    g, c = tf.quat_to_matrix(goal), tf.quat_to_matrix(cur)
    want = rotation_error(g, c)
    for k in range(30):
        got = sc.rotation_error_row(tuple(g[k].reshape(-1)), tuple(c[k].reshape(-1)))
        np.testing.assert_allclose(got, want[k], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(want[:5], axis=1), np.pi, atol=1e-9)
    # and the numpy error is the log map of goal * current^-1
    rel = tf.quat_mul(goal[5:], tf.quat_conjugate(cur[5:]))
    np.testing.assert_allclose(want[5:], tf.quat_to_rotation_vector(rel), atol=1e-9)


def test_goal_rows_and_unit_columns():
    for q in quats(10, 50):
        for scale in (1.0, 3.0):
            got = sc.goal_rotation_rows(q * scale)
            np.testing.assert_allclose(got, tf.quat_to_matrix(q).reshape(-1), atol=1e-14)
    assert sc.goal_rotation_rows([0.0, 0.0, 0.0, 0.0]) == sc.IDENTITY_ROW[:9]
    m = tf.quat_to_matrix(quats(1, 51))[0] * [2.0, 0.5, 3.0]
    row = (*m.reshape(-1).tolist(), 0.0, 0.0, 0.0)
    np.testing.assert_allclose(
        np.reshape(sc.unit_columns(row), (3, 3)), m / np.linalg.norm(m, axis=0), atol=1e-14
    )
    np.testing.assert_array_equal(sc.matrix_row(np.eye(4)), sc.IDENTITY_ROW)
    assert sc.goal_position(np.array([1.0, 2.0, 3.0])) == [1.0, 2.0, 3.0]


def test_small_solves_match_numpy():
    rng = np.random.default_rng(60)
    for m in (3, 6, 9):
        a = rng.normal(size=(m, m + 2))
        spd = a @ a.T + 0.1 * np.eye(m)
        b = rng.normal(size=m)
        np.testing.assert_allclose(
            sc.cholesky_solve(spd.tolist(), b.tolist()), np.linalg.solve(spd, b), rtol=1e-9
        )
        if m == 3:
            np.testing.assert_allclose(
                sc.solve3_rows(spd.tolist(), b.tolist(), 0.5),
                np.linalg.solve(spd + 0.5 * np.eye(3), b),
                rtol=1e-10,
            )


def test_the_batched_kernels_agree_with_the_scalar_ones():
    # the numpy loop and the Python-float loop use rig.kernels and rig.ik.scalar: one source
    a, b = quats(8, 70), quats(8, 71)
    np.testing.assert_allclose(
        kernels.quat_mul(a, b), [sc.qmul(tuple(x), tuple(y)) for x, y in zip(a, b, strict=True)]
    )
