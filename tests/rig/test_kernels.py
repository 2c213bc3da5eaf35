"""rig.kernels, each fast kernel against its reference: rig.transforms for the rotations,
rig.skeleton.forward_kinematics (and the textbook per-joint loop) for FK, skinning_palette and
dq_from_matrix for the palettes."""

from __future__ import annotations

import numpy as np
import pytest

from rig import kernels
from rig import transforms as tf
from rig.formats import default_character
from rig.skeleton import forward_kinematics, local_matrices, skinning_palette
from tests.support.skeletons import chain_skeleton, naive_fk, random_skeleton


def unit_quats(n: int, seed: int) -> np.ndarray:
    return tf.quat_normalize(np.random.default_rng(seed).normal(size=(n, 4)))


def half_turns() -> np.ndarray:
    """Rotations by pi about the axes and about random axes, plus the identity: where a
    matrix -> quaternion conversion has to pick its branch."""
    axes = np.r_[np.eye(3), -np.eye(3), np.random.default_rng(3).normal(size=(6, 3))]
    q = tf.quat_from_axis_angle(axes, np.full(len(axes), np.pi))
    near = tf.quat_from_axis_angle(axes, np.full(len(axes), np.pi - 1e-7))
    return np.r_[q, near, tf.quat_identity(1)]


def same_rotation(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    """Quaternion rows a and b are the same rotations (q and -q alike)."""
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert d.max() <= atol, d.max()


# ----------------------------------------------------------------------------- rotations


@pytest.mark.parametrize("n", [1, 5, 200])
def test_quat_mul_matches_transforms(n):
    a, b = unit_quats(n, 1), unit_quats(n, 2)
    np.testing.assert_allclose(kernels.quat_mul(a, b), tf.quat_mul(a, b), atol=1e-15)
    out = np.empty((n, 4))
    assert kernels.quat_mul(a, b, out=out) is out
    np.testing.assert_allclose(out, tf.quat_mul(a, b), atol=1e-15)


@pytest.mark.parametrize("n", [1, 5, 200])
def test_quat_to_matrix_matches_transforms_into_a_view(n):
    q = np.r_[unit_quats(n, 3), half_turns()]
    np.testing.assert_allclose(kernels.quat_to_matrix(q), tf.quat_to_matrix(q), atol=1e-15)
    world = np.full((len(q), 4, 4), 7.0)
    kernels.quat_to_matrix(q, out=world[:, :3, :3])
    np.testing.assert_allclose(world[:, :3, :3], tf.quat_to_matrix(q), atol=1e-15)
    assert np.all(world[:, 3, :] == 7.0) and np.all(world[:, :3, 3] == 7.0)  # only the view


def test_matrix_to_quat_matches_transforms_including_half_turns():
    q = np.r_[unit_quats(300, 4), half_turns()]
    r = tf.quat_to_matrix(q)
    got = kernels.matrix_to_quat(r)
    np.testing.assert_allclose(got, tf.quat_from_matrix(r), atol=1e-12)
    assert np.all(got[:, 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-15)
    same_rotation(got, q, 1e-12)
    # from a strided view, into a strided view
    world = np.zeros((len(q), 4, 4))
    world[:, :3, :3] = r
    dq = np.zeros((len(q), 8))
    kernels.matrix_to_quat(world[:, :3, :3], out=dq[:, :4])
    np.testing.assert_array_equal(dq[:, :4], got)
    assert np.all(dq[:, 4:] == 0.0)


def test_rotation_vectors_match_transforms():
    q = np.r_[unit_quats(100, 5), -unit_quats(5, 6), half_turns()]
    q[0] = [0.0, 0.0, 0.0, 1.0]
    q[1] = [0.0, 0.0, 0.0, -1.0]
    q[2] = tf.quat_from_axis_angle([0.0, 1.0, 0.0], 1e-9)
    rv = kernels.quat_to_rotation_vector(q)
    np.testing.assert_allclose(rv, tf.quat_to_rotation_vector(q), atol=1e-12)
    out = np.empty((len(q), 3))
    assert kernels.quat_to_rotation_vector(q, out=out) is out
    np.testing.assert_array_equal(out, rv)
    back = kernels.quat_from_rotation_vector(rv)
    np.testing.assert_allclose(back, tf.quat_from_rotation_vector(rv), atol=1e-12)
    same_rotation(back, q, 1e-12)
    buf = np.zeros((len(q), 5))
    kernels.quat_from_rotation_vector(rv, out=buf[:, 1:])
    np.testing.assert_array_equal(buf[:, 1:], back)
    np.testing.assert_array_equal(
        kernels.quat_from_rotation_vector(np.zeros((1, 3))), [[0, 0, 0, 1]]
    )


def test_matrix_to_rotation_vector_is_the_log_map_including_half_turns():
    q = np.r_[unit_quats(100, 7), half_turns()]
    rv = kernels.matrix_to_rotation_vector(tf.quat_to_matrix(q))
    angle = np.linalg.norm(rv, axis=1)
    assert np.all(angle <= np.pi + 1e-12)
    # the rotation it names is q (at a half turn the axis sign is a free choice)
    same_rotation(tf.quat_from_rotation_vector(rv), q, 1e-7)
    np.testing.assert_allclose(angle, tf.quat_angle(q), atol=1e-7)


# ----------------------------------------------------------------------------- hierarchy


def naive_depth(parents: list[int]) -> list[int]:
    out = []
    for j in range(len(parents)):
        d, p = 0, parents[j]
        while p >= 0:
            d, p = d + 1, parents[p]
        out.append(d)
    return out


def test_depth_of_and_levels_in_any_order():
    rng = np.random.default_rng(8)
    sk = random_skeleton(40, seed=9)
    parents = sk.parents.tolist()
    np.testing.assert_array_equal(kernels.depth_of(sk.parents), naive_depth(parents))
    # the same forest with its joints shuffled (children before parents)
    perm = rng.permutation(40)
    inv = np.argsort(perm)
    shuffled = [int(inv[parents[j]]) if parents[j] >= 0 else -1 for j in perm]
    np.testing.assert_array_equal(kernels.depth_of(shuffled), naive_depth(shuffled))
    levels = kernels.depth_levels(shuffled)
    depth = naive_depth(shuffled)
    assert sorted(np.concatenate(levels).tolist()) == list(range(40))
    for d, level in enumerate(levels):
        assert level.tolist() == sorted(level.tolist())
        assert all(depth[j] == d for j in level)
    assert kernels.depth_levels([]) == ()
    with pytest.raises(ValueError, match="cycle"):
        kernels.depth_of([2, 0, 1, -1])


def test_fk_matches_the_reference_and_the_textbook_loop():
    for sk in (
        random_skeleton(30, seed=10),
        random_skeleton(30, seed=11, scales=True),
        chain_skeleton(),
        default_character().skeleton,
    ):
        j = sk.num_joints
        q = unit_quats(j, 12)
        t = sk.rest_translations + np.random.default_rng(13).normal(size=(j, 3)) * 0.05
        plan = kernels.fk_plan(sk.parents, sk.rest_scales)
        assert plan.num_rows == j and plan.bases.size == 0
        out = np.empty((j, 4, 4))
        scratch = kernels.FKScratch(plan)
        assert kernels.fk(plan, q, t, out, scratch) is out
        np.testing.assert_allclose(out, forward_kinematics(sk, q, t), atol=1e-13)
        np.testing.assert_allclose(out, naive_fk(sk, q, t), atol=1e-13)
        # the scratch is reusable: a second pose, same buffers
        q2 = unit_quats(j, 14)
        kernels.fk(plan, q2, t, out, scratch)
        np.testing.assert_allclose(out, forward_kinematics(sk, q2, t), atol=1e-13)
        # the skeleton's own plan (built once) gives the same
        assert sk.fk_plan is sk.fk_plan
        again = kernels.fk(sk.fk_plan, q2, t, np.empty((j, 4, 4)), kernels.FKScratch(sk.fk_plan))
        np.testing.assert_array_equal(again, out)


def test_fk_of_a_subset_with_bases():
    sk = random_skeleton(25, seed=15, scales=True)
    q = unit_quats(25, 16)
    t = sk.rest_translations
    full = forward_kinematics(sk, q, t)
    chain = sk.chain(24)  # a leaf and its ancestors, minus the top two
    subset = sorted(chain[:-2] + [j for j in range(25) if sk.parents[j] in chain[:-2]][:3])
    plan = kernels.fk_plan(sk.parents, sk.rest_scales, subset)
    assert plan.joints.tolist() == sorted(set(subset))
    outside = {int(sk.parents[j]) for j in subset} - set(subset) - {-1}
    assert plan.bases.tolist() == sorted(outside)
    out = np.empty((plan.num_rows, 4, 4))
    out[plan.num_slots :] = full[plan.bases]  # the caller places the bases
    kernels.fk(plan, q[plan.joints], t[plan.joints], out, kernels.FKScratch(plan))
    np.testing.assert_allclose(out[: plan.num_slots], full[plan.joints], atol=1e-13)


def test_compose_local_matrices_in_any_order():
    sk = random_skeleton(50, seed=17, scales=True)
    q = unit_quats(50, 18)
    local = local_matrices(sk, q)
    reference = forward_kinematics(sk, q)
    # nodes in a shuffled order (a glTF file's), composed from their local matrices
    perm = np.random.default_rng(19).permutation(50)
    inv = np.argsort(perm)
    parents = [int(inv[sk.parents[j]]) if sk.parents[j] >= 0 else -1 for j in perm]
    plan = kernels.fk_plan(parents)
    out = np.empty((50, 4, 4))
    kernels.compose(plan, local[perm], out)
    np.testing.assert_allclose(out, reference[perm], atol=1e-13)


def test_fk_plan_of_a_deep_chain_is_linear():
    n = 100_000
    parents = np.arange(-1, n - 1)
    plan = kernels.fk_plan(parents)
    assert len(plan.steps) == n  # one step per joint: a chain
    assert kernels.depth_of(parents)[-1] == n - 1


# ----------------------------------------------------------------------------- palettes


def test_palettes_match_the_references():
    sk = default_character().skeleton
    j = sk.num_joints
    q = unit_quats(j, 20)
    world = forward_kinematics(sk, q)
    out = np.empty((j, 4, 4))
    assert kernels.palette(world, sk.inverse_bind, out) is out
    np.testing.assert_allclose(out, skinning_palette(world, sk.inverse_bind), atol=1e-15)
    dq = np.empty((j, 8))
    assert kernels.palette_dq(out, dq) is dq
    np.testing.assert_allclose(dq, tf.dq_from_matrix(out), atol=1e-12)
    assert np.all(dq[:, 3] >= 0.0)
    # a scaled palette: the scale is divided out, as dq_from_matrix does
    scaled = out.copy()
    scaled[:, :3, :3] *= np.random.default_rng(21).uniform(0.5, 2.0, size=(j, 1, 3))
    np.testing.assert_allclose(
        kernels.palette_dq(scaled, np.empty((j, 8)), scaled=True),
        tf.dq_from_matrix(scaled),
        atol=1e-12,
    )


def test_kernel_tables_are_read_only_and_plans_immutable():
    plan = kernels.fk_plan([-1, 0, 0, 1])
    with pytest.raises(ValueError):
        plan.parent_row[0] = 3
    with pytest.raises(AttributeError):
        plan.steps = ()  # type: ignore[misc]
    for table in (kernels._PRODUCT, kernels._ROTATION, kernels._SHEPPERD):
        assert not table.flags.writeable
