"""Small skeletons and reference computations shared by the kinematics tests (rig.skeleton,
rig.kernels, rig.ik): built from numbers in the code, never from a file."""

from __future__ import annotations

import numpy as np

from rig import transforms as tf
from rig.skeleton import Skeleton, forward_kinematics

LINK = 0.2  # metres between the joints of chain_skeleton


def chain_skeleton(n_moving: int = 7, limits=None) -> Skeleton:
    """n_moving joints along +Y, 0.2 m apart, and a tip joint."""
    n = n_moving + 1
    pos = np.zeros((n, 3))
    pos[:, 1] = np.arange(n) * LINK
    names = [f"j{i}" for i in range(n_moving)] + ["tip"]
    return Skeleton.from_world_positions(names, [-1, *range(n - 1)], pos, limits)


def hinge_limits(n: int, axes: list[int]) -> np.ndarray:
    """Limits (n, 3, 2) making joint j a hinge about axes[j] (the other two fixed at 0)."""
    limits = np.full((n, 3, 2), np.nan)
    for j, a in enumerate(axes):
        for k in range(3):
            if k != a:
                limits[j, k] = 0.0
    return limits


def reachable_targets(sk: Skeleton, count: int, seed: int, moving: int) -> np.ndarray:
    """(count, 3) positions the last joint reaches with random rotations of the first
    `moving` joints."""
    rng = np.random.default_rng(seed)
    q = tf.quat_identity((count, sk.num_joints))
    q[:, :moving] = tf.quat_from_euler(rng.uniform(-0.8, 0.8, size=(count, moving, 3)))
    return forward_kinematics(sk, q)[:, -1, :3, 3]


def y_skeleton() -> Skeleton:
    """A trunk with two 3-joint arms: two effectors sharing the trunk."""
    names = ["root", "spine", "chest", "l1", "l2", "l3", "r1", "r2", "r3"]
    parents = [-1, 0, 1, 2, 3, 4, 2, 6, 7]
    pos = [
        [0, 0, 0],
        [0, 0.3, 0],
        [0, 0.6, 0],
        [0.2, 0.6, 0],
        [0.5, 0.6, 0],
        [0.8, 0.6, 0],
        [-0.2, 0.6, 0],
        [-0.5, 0.6, 0],
        [-0.8, 0.6, 0],
    ]
    return Skeleton.from_world_positions(names, parents, pos)


def leg_skeleton(limits=None) -> Skeleton:
    """hips -> thigh -> thigh_twist -> shin -> foot (a twist joint inside the upper bone)."""
    names = ["hips", "thigh", "thigh_twist", "shin", "foot"]
    pos = [[0, 1.0, 0], [0.1, 0.95, 0], [0.1, 0.75, 0.0], [0.1, 0.5, 0.02], [0.1, 0.05, 0]]
    return Skeleton.from_world_positions(names, [-1, 0, 1, 2, 3], pos, limits)


def random_skeleton(j: int = 12, seed: int = 0, scales: bool = False) -> Skeleton:
    """A random tree of j joints (parents first), random rest pose, optional rest scales."""
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, i)) for i in range(1, j)]
    return Skeleton(
        names=tuple(f"j{i}" for i in range(j)),
        parents=np.array(parents),
        rest_translations=rng.normal(size=(j, 3)) * 0.2,
        rest_rotations=tf.quat_normalize(rng.normal(size=(j, 4))),
        rest_scales=rng.uniform(0.5, 1.5, size=(j, 3)) if scales else None,
        inverse_bind=None,
    )


def naive_fk(sk: Skeleton, q, t=None, s=None) -> np.ndarray:
    """One joint at a time with explicit 4x4 matrices: the textbook definition."""
    t = sk.rest_translations if t is None else t
    s = sk.rest_scales if s is None else s
    out = np.zeros((sk.num_joints, 4, 4))
    for j in range(sk.num_joints):
        local = np.eye(4)
        local[:3, :3] = tf.quat_to_matrix(q[j]) @ np.diag(s[j])
        local[:3, 3] = t[j]
        p = sk.parents[j]
        out[j] = local if p < 0 else out[p] @ local
    return out
