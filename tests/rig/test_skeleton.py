"""Forward kinematics and the skeleton helpers against naive per-joint, per-frame references."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rig import transforms as tf
from rig.errors import RigError
from rig.skeleton import (
    Skeleton,
    apply_limits,
    bind_pose_world,
    forward_kinematics,
    joint_world_to_local,
    rest_pose,
    rest_world,
    skinning_palette,
)
from tests.support.skeletons import naive_fk, random_skeleton


def test_fk_matches_naive_reference():
    sk = random_skeleton(15, seed=1, scales=True)
    rng = np.random.default_rng(2)
    q = tf.quat_normalize(rng.normal(size=(15, 4)))
    t = rng.normal(size=(15, 3))
    s = rng.uniform(0.5, 2.0, size=(15, 3))
    np.testing.assert_allclose(forward_kinematics(sk, q, t, s), naive_fk(sk, q, t, s), atol=1e-12)
    # defaults: rest translations and scales
    np.testing.assert_allclose(forward_kinematics(sk, q), naive_fk(sk, q), atol=1e-12)


def test_batch_equals_per_frame():
    sk = random_skeleton(10, seed=3)
    rng = np.random.default_rng(4)
    q = tf.quat_normalize(rng.normal(size=(4, 6, 10, 4)))
    t = rng.normal(size=(4, 6, 10, 3))
    batch = forward_kinematics(sk, q, t)
    assert batch.shape == (4, 6, 10, 4, 4)
    for a in range(4):
        for b in range(6):
            np.testing.assert_allclose(batch[a, b], naive_fk(sk, q[a, b], t[a, b]), atol=1e-12)
    # translations broadcast against a batch of rotations
    one_t = forward_kinematics(sk, q, t[0, 0])
    np.testing.assert_allclose(one_t[1, 2], naive_fk(sk, q[1, 2], t[0, 0]), atol=1e-12)


def test_large_batches_match_naive_too():
    # from 64 frames on FK composes joint-major: the same numbers, all broadcasting rules kept
    sk = random_skeleton(11, seed=8, scales=True)
    rng = np.random.default_rng(9)
    q = tf.quat_normalize(rng.normal(size=(5, 14, 11, 4)))  # 70 frames
    t = rng.normal(size=(14, 11, 3))  # broadcasts over the first axis
    s = rng.uniform(0.5, 2.0, size=(11, 3))  # no batch at all
    world = forward_kinematics(sk, q, t, s)
    assert world.shape == (5, 14, 11, 4, 4) and world.flags.c_contiguous
    for a in (0, 4):
        for b in (0, 7, 13):
            np.testing.assert_allclose(world[a, b], naive_fk(sk, q[a, b], t[b], s), atol=1e-12)
    rest = forward_kinematics(sk, q)
    np.testing.assert_allclose(rest[3, 2], naive_fk(sk, q[3, 2]), atol=1e-12)
    small = forward_kinematics(sk, q[:1, :2], t[:2], s)  # 2 frames: the depth-level path
    np.testing.assert_allclose(small, world[:1, :2], atol=1e-12)
    as32 = forward_kinematics(sk, q.astype(np.float32))
    assert as32.dtype == np.float32
    np.testing.assert_allclose(as32, rest, atol=1e-5)
    with pytest.raises(RigError, match=r"\(\.\.\., 11, 4\)"):
        forward_kinematics(sk, np.zeros((80, 10, 4)))


def test_fk_float32_and_shape_errors():
    sk = random_skeleton(5)
    q = tf.quat_identity(5).astype(np.float32)
    assert forward_kinematics(sk, q).dtype == np.float32
    with pytest.raises(RigError, match=r"\(\.\.\., 5, 4\)"):
        forward_kinematics(sk, np.zeros((4, 4)))
    with pytest.raises(RigError, match="local_translations"):
        forward_kinematics(sk, tf.quat_identity(5), np.zeros((5, 2)))


def biped() -> Skeleton:
    names = ["hips", "spine", "head", "l_thigh", "l_shin", "l_foot", "r_thigh", "r_shin"]
    parents = [-1, 0, 1, 0, 3, 4, 0, 6]
    positions = [
        [0, 1.0, 0],
        [0, 1.3, 0],
        [0, 1.7, 0],
        [0.1, 0.95, 0],
        [0.1, 0.5, 0.02],
        [0.1, 0.05, 0],
        [-0.1, 0.95, 0],
        [-0.1, 0.5, 0.02],
    ]
    return Skeleton.from_world_positions(names, parents, positions)


def test_from_world_positions_rest_is_bind():
    sk = biped()
    world = rest_world(sk)
    np.testing.assert_allclose(world[:, :3, 3], [
        [0, 1.0, 0], [0, 1.3, 0], [0, 1.7, 0], [0.1, 0.95, 0],
        [0.1, 0.5, 0.02], [0.1, 0.05, 0], [-0.1, 0.95, 0], [-0.1, 0.5, 0.02],
    ], atol=1e-12)  # fmt: skip
    palette = skinning_palette(world, sk.inverse_bind)
    np.testing.assert_allclose(palette, np.broadcast_to(np.eye(4), palette.shape), atol=1e-12)
    np.testing.assert_allclose(bind_pose_world(sk), world, atol=1e-12)
    np.testing.assert_array_equal(sk.rest_rotations, tf.quat_identity(8))


def test_from_world_positions_rejects_bad_input():
    with pytest.raises(RigError, match="positions must be"):
        Skeleton.from_world_positions(["a", "b"], [-1, 0], [[0, 0, 0]])
    with pytest.raises(RigError, match="parent before"):
        Skeleton.from_world_positions(["a", "b"], [1, -1], [[0, 0, 0], [0, 1, 0]])
    with pytest.raises(RigError, match="NaN"):
        Skeleton.from_world_positions(["a"], [-1], [[0, np.nan, 0]])


def test_palette_moves_bind_points_with_their_joint():
    sk = biped()
    q = tf.quat_identity(8)
    q[4] = tf.quat_from_axis_angle([1, 0, 0], np.pi / 2)  # bend the left knee 90 degrees
    palette = skinning_palette(forward_kinematics(sk, q), sk.inverse_bind)
    ankle_bind = np.array([0.1, 0.05, 0.0])
    moved = tf.transform_points(palette[5], ankle_bind)
    knee = np.array([0.1, 0.5, 0.02])
    # the shin keeps its length and turns about the knee's X axis
    assert np.linalg.norm(moved - knee) == pytest.approx(np.linalg.norm(ankle_bind - knee))
    assert moved[0] == pytest.approx(0.1)
    # a point of the other leg does not move
    np.testing.assert_allclose(
        tf.transform_points(palette[7], [-0.1, 0.5, 0.02]), [-0.1, 0.5, 0.02]
    )


def test_world_to_local_inverts_fk():
    sk = random_skeleton(9, seed=5, scales=True)
    rng = np.random.default_rng(6)
    q = tf.quat_normalize(rng.normal(size=(3, 9, 4)))
    t = rng.normal(size=(3, 9, 3))
    s = rng.uniform(0.5, 2.0, size=(3, 9, 3))
    # uniform scales: non-uniform scales of a parent shear the children (not TRS-representable)
    s = np.repeat(s[..., :1], 3, axis=-1)
    world = forward_kinematics(sk, q, t, s)
    t2, q2, s2 = joint_world_to_local(sk, world)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    np.testing.assert_allclose(s2, s, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(q2 * q, axis=-1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(forward_kinematics(sk, q2, t2, s2), world, atol=1e-9)


def test_rest_pose_copies():
    sk = biped()
    t, q, s = rest_pose(sk)
    t[0] = 99.0
    assert sk.rest_translations[0, 0] == 0.0
    np.testing.assert_array_equal(q, sk.rest_rotations)
    np.testing.assert_array_equal(s, 1.0)


def test_depth_levels_cover_each_joint_once_parents_first():
    sk = random_skeleton(20, seed=7)
    levels = sk.depth_levels
    flat = np.concatenate(levels)
    assert sorted(flat.tolist()) == list(range(20))
    seen: set[int] = set()
    for level in levels:
        for j in level:
            assert sk.parents[j] < 0 or sk.parents[j] in seen
        seen.update(level.tolist())


def test_depth_levels_are_linear_on_a_deep_chain():
    # one joint per level: the old one-pass-per-level grouping was quadratic here (minutes)
    n = 100_000
    sk = Skeleton(
        names=tuple(f"j{i}" for i in range(n)),
        parents=np.arange(-1, n - 1),
        rest_translations=None,
        rest_rotations=None,
        rest_scales=None,
        inverse_bind=None,
    )
    t0 = time.perf_counter()
    levels = sk.depth_levels
    elapsed = time.perf_counter() - t0
    assert len(levels) == n
    assert all(level.tolist() == [d] for d, level in enumerate(levels[:100]))
    assert levels[-1].tolist() == [n - 1] and not levels[-1].flags.writeable
    assert elapsed < 5.0, elapsed  # about 0.1 s; a quadratic grouping takes minutes


def limited_skeleton() -> Skeleton:
    limits = np.full((3, 3, 2), np.nan)
    limits[1, 0] = [-0.5, 0.5]  # X within +-0.5
    limits[1, 1] = [0.0, 0.0]  # Y fixed
    rest = tf.quat_identity(3)
    rest[1] = tf.quat_from_axis_angle([0, 0, 1], 0.3)
    return Skeleton(
        names=("a", "b", "c"),
        parents=np.array([-1, 0, 1]),
        rest_translations=np.array([[0, 0, 0], [0, 1, 0], [0, 1, 0]], dtype=float),
        rest_rotations=rest,
        rest_scales=None,
        inverse_bind=None,
        limits=limits,
    )


def test_apply_limits_clamps_relative_to_rest():
    sk = limited_skeleton()
    rest = sk.rest_rotations
    q = np.array(rest)
    q[1] = tf.quat_mul(rest[1], tf.quat_from_euler([1.2, 0.4, -0.7], "XYZ"))
    q[2] = tf.quat_from_euler([2.0, 2.0, 2.0], "XYZ")  # unlimited joint
    out = apply_limits(sk, q)
    delta = tf.quat_mul(tf.quat_conjugate(rest[1]), out[1])
    np.testing.assert_allclose(tf.quat_to_euler(delta, "XYZ"), [0.5, 0.0, -0.7], atol=1e-12)
    np.testing.assert_array_equal(out[2], q[2])
    np.testing.assert_array_equal(out[0], q[0])
    # within limits: the very same quaternion comes back
    inside = np.array(rest)
    inside[1] = tf.quat_mul(rest[1], tf.quat_from_euler([0.2, 0.0, 1.0], "XYZ"))
    np.testing.assert_array_equal(apply_limits(sk, inside), inside)
    # batched
    batch = np.stack([q, inside])
    np.testing.assert_allclose(apply_limits(sk, batch), np.stack([out, inside]))
