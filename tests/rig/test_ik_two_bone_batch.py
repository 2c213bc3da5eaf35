"""rig.ik.solve_two_bone_batch (several chains of one pose at once) against the one-chain
reference solve_two_bone_chain and the positional solver solve_two_bone, on random reachable
and unreachable targets and poles."""

from __future__ import annotations

import numpy as np
import pytest

from rig import transforms as tf
from rig.errors import RigError
from rig.formats import default_character
from rig.ik import TwoBoneChains, solve_two_bone, solve_two_bone_batch, solve_two_bone_chain
from rig.skeleton import Skeleton, forward_kinematics
from tests.support.skeletons import leg_skeleton

LIMBS = ("l_hand", "r_hand", "l_foot", "r_foot")


def same_rotation(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert d.max() <= atol, d.max()


def random_pose(sk: Skeleton, seed: int, amount: float = 0.4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    delta = tf.quat_from_euler(rng.uniform(-amount, amount, size=(sk.num_joints, 3)))
    return tf.quat_normalize(tf.quat_mul(sk.rest_rotations, delta))


def targets_and_poles(world: np.ndarray, chains: TwoBoneChains, seed: int):
    """Per chain a target around the root, within reach for most, beyond it for some, and a
    pole in front of the chain."""
    rng = np.random.default_rng(seed)
    root = world[chains.root, :3, 3]
    reach = np.linalg.norm(world[chains.mid, :3, 3] - root, axis=1) + np.linalg.norm(
        world[chains.tip, :3, 3] - world[chains.mid, :3, 3], axis=1
    )
    direction = rng.normal(size=root.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    scale = rng.uniform(0.3, 1.4, size=len(root))  # > 1: out of reach
    target = root + direction * (scale * reach)[:, None]
    pole = world[chains.mid, :3, 3] + rng.normal(size=root.shape) + [0.0, 0.0, 1.0]
    return target, pole, scale > 1.0


def apply(local: np.ndarray, chains: TwoBoneChains, batch, which=None) -> np.ndarray:
    out = local.copy()
    sel = slice(None) if which is None else which
    out[chains.root[sel]] = batch.root_rotation
    out[chains.mid[sel]] = batch.mid_rotation
    return out


@pytest.mark.parametrize("seed", range(6))
def test_batch_matches_the_chain_solver_on_the_default_character(seed):
    sk = default_character().skeleton
    chains = TwoBoneChains.build(sk, LIMBS)
    q = random_pose(sk, seed)
    world = forward_kinematics(sk, q)
    target, pole, out_of_reach = targets_and_poles(world, chains, seed + 100)
    for poles in (pole, None):
        batch = solve_two_bone_batch(chains, world, target, poles)
        solved = apply(q, chains, batch)
        after = forward_kinematics(sk, solved)
        for k, name in enumerate(LIMBS):
            ref = solve_two_bone_chain(
                sk, q, None, name, target[k], None if poles is None else poles[k], limits=False
            )
            rows = [int(chains.root[k]), int(chains.mid[k])]
            same_rotation(solved[rows], ref.local_rotations[rows], 1e-9)
            assert np.linalg.norm(after[sk.index(name), :3, 3] - target[k]) == pytest.approx(
                ref.error, abs=1e-9
            )
        # reachable targets are met; the others are left at the remaining distance
        tip_error = np.linalg.norm(after[chains.tip, :3, 3] - target, axis=1)
        np.testing.assert_allclose(tip_error[~out_of_reach], 0.0, atol=1e-9)
        np.testing.assert_allclose(tip_error, batch.solution.error, atol=1e-9)
        assert np.all(tip_error[out_of_reach] > 0.0)
        # only the roots and mid joints change
        others = np.setdiff1d(np.arange(sk.num_joints), np.r_[chains.root, chains.mid])
        np.testing.assert_array_equal(solved[others], q[others])


def test_batch_solution_is_solve_two_bone():
    sk = default_character().skeleton
    chains = TwoBoneChains.build(sk, LIMBS)
    world = forward_kinematics(sk, random_pose(sk, 7))
    target, pole, _ = targets_and_poles(world, chains, 8)
    batch = solve_two_bone_batch(chains, world, target, pole)
    ref = solve_two_bone(
        world[chains.root, :3, 3], world[chains.mid, :3, 3], world[chains.tip, :3, 3], target, pole
    )
    for got, want in zip(batch.solution, ref, strict=True):
        np.testing.assert_array_equal(got, want)


def test_batch_of_a_subset_and_of_twist_and_rootless_chains():
    # two legs on one hips joint: thigh -> thigh_twist -> shin -> foot, so the mid joint's
    # parent is the twist joint, not the root
    base = leg_skeleton()
    pos = forward_kinematics(base, base.rest_rotations)[:, :3, 3]
    mirrored = pos[1:] * [-1.0, 1.0, 1.0]
    names = (*base.names, *(f"r_{n}" for n in base.names[1:]))
    parents = [-1, 0, 1, 2, 3, 0, 5, 6, 7]
    sk = Skeleton.from_world_positions(names, parents, np.r_[pos, mirrored])
    chains = TwoBoneChains.build(
        sk, ["foot", "r_foot"], mids=["shin", "r_shin"], roots=["thigh", "r_thigh"]
    )
    assert chains.frame_rows.tolist() == [[0, 1, 2, 3], [0, 5, 6, 7]]
    q = random_pose(sk, 9, 0.2)
    world = forward_kinematics(sk, q)
    target = np.array([[0.3, 0.3, 0.3], [-0.25, 0.2, 0.35]])
    which = np.array([1])
    batch = solve_two_bone_batch(chains, world, target[which], None, which=which)
    solved = apply(q, chains, batch, which)
    ref = solve_two_bone_chain(
        sk, q, None, "r_foot", target[1], mid_joint="r_shin", root_joint="r_thigh", limits=False
    )
    same_rotation(solved[[5, 7]], ref.local_rotations[[5, 7]], 1e-9)
    np.testing.assert_array_equal(solved[:5], q[:5])  # the other leg is not solved
    np.testing.assert_allclose(forward_kinematics(sk, solved)[8, :3, 3], target[1], atol=1e-9)
    # a chain whose root is the skeleton's root (no parent frame)
    top = TwoBoneChains.build(sk, ["thigh_twist"])
    assert top.root.tolist() == [0] and not top.root_has_parent[0]
    tip_goal = np.array([[0.05, 0.8, 0.1]])
    batch = solve_two_bone_batch(top, world, tip_goal)
    solved = apply(q, top, batch)
    ref = solve_two_bone_chain(sk, q, None, "thigh_twist", tip_goal[0], limits=False)
    same_rotation(solved[[0, 1]], ref.local_rotations[[0, 1]], 1e-9)


def test_batch_on_a_uniformly_scaled_skeleton():
    # uniform rest scales keep every model-space frame a scaled rotation (non-uniform ones
    # shear the frames below them, where no solver's local rotation is exact)
    base = default_character().skeleton
    scales = np.random.default_rng(10).uniform(0.8, 1.2, size=(base.num_joints, 1)).repeat(3, 1)
    sk = Skeleton(
        names=base.names,
        parents=base.parents,
        rest_translations=base.rest_translations,
        rest_rotations=base.rest_rotations,
        rest_scales=scales,
        inverse_bind=None,
    )
    chains = TwoBoneChains.build(sk, LIMBS)
    assert chains.scaled
    q = random_pose(sk, 11)
    world = forward_kinematics(sk, q)
    target, pole, _ = targets_and_poles(world, chains, 12)
    solved = apply(q, chains, solve_two_bone_batch(chains, world, target, pole))
    for k, name in enumerate(LIMBS):
        ref = solve_two_bone_chain(sk, q, None, name, target[k], pole[k], limits=False)
        rows = [int(chains.root[k]), int(chains.mid[k])]
        same_rotation(solved[rows], ref.local_rotations[rows], 1e-9)


def test_chains_layout_is_checked_and_read_only():
    sk = leg_skeleton()
    with pytest.raises(RigError, match="mid joint"):
        TwoBoneChains.build(sk, ["hips"])
    with pytest.raises(RigError, match="root joint"):
        TwoBoneChains.build(sk, ["thigh"])
    with pytest.raises(RigError, match="not a chain of ancestors"):
        TwoBoneChains.build(sk, ["foot"], mids=["shin"], roots=["foot"])
    chains = TwoBoneChains.build(sk, ["foot"])
    with pytest.raises(ValueError):
        chains.tip[0] = 1
