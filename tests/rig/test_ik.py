"""IK solvers: convergence, unreachable targets, locked joints, limits, orientation, two-bone."""

from __future__ import annotations

import numpy as np
import pytest

from rig import transforms as tf
from rig.errors import RigError
from rig.ik import (
    DLSSolver,
    IKTarget,
    solve_ccd,
    solve_dls,
    solve_two_bone,
    solve_two_bone_chain,
)
from rig.skeleton import Skeleton, apply_limits, forward_kinematics
from tests.support.skeletons import (
    LINK,
    chain_skeleton,
    hinge_limits,
    leg_skeleton,
    reachable_targets,
    y_skeleton,
)


def tip_position(sk: Skeleton, q: np.ndarray, joint: int = -1) -> np.ndarray:
    return forward_kinematics(sk, q)[joint, :3, 3]


# ----------------------------------------------------------------------------- DLS


def test_dls_reaches_reachable_targets():
    sk = chain_skeleton()
    start = tf.quat_identity(8)
    for goal in reachable_targets(sk, 8, seed=1, moving=7):
        res = solve_dls(sk, start, None, [IKTarget("tip", goal)], chain_length=7, tolerance=1e-5)
        assert res.converged, res
        assert res.error <= 1e-5
        assert 0 < res.iterations < 100
        # the reported error is the real one
        assert np.linalg.norm(tip_position(sk, res.local_rotations) - goal) == pytest.approx(
            res.error, abs=1e-12
        )
        np.testing.assert_allclose(np.linalg.norm(res.local_rotations, axis=1), 1.0)


def test_dls_unreachable_stretches_toward_target():
    sk = chain_skeleton()
    goal = np.array([3.0, 0.5, -1.0])  # the chain reaches 1.4 m from j0 at the origin
    res = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goal), chain_length=7)
    assert not res.converged
    assert res.error == pytest.approx(np.linalg.norm(goal) - 7 * LINK, abs=1e-3)
    world = forward_kinematics(sk, res.local_rotations)
    direction = goal / np.linalg.norm(goal)
    # every joint lies on the line toward the target: fully stretched
    for j in range(8):
        p = world[j, :3, 3]
        np.testing.assert_allclose(p, np.dot(p, direction) * direction, atol=2e-2)
    assert res.iterations < 100  # stopped when no longer improving


def test_dls_locked_joints_never_change_and_chain_length_respected():
    sk = chain_skeleton()
    rng = np.random.default_rng(2)
    start = tf.quat_from_euler(rng.uniform(-0.3, 0.3, size=(8, 3)))
    goal = reachable_targets(sk, 1, seed=3, moving=7)[0]
    res = solve_dls(
        sk, start, None, IKTarget(7, goal), chain_length=5, locked=["j4", 5], iterations=50
    )
    # chain_length=5 moves j6..j2; j4, j5 are locked; j0, j1 are outside; the tip has no rotation
    for j in (0, 1, 4, 5, 7):
        np.testing.assert_array_equal(res.local_rotations[j], start[j])
    assert not np.allclose(res.local_rotations[2], start[2])
    assert res.error < np.linalg.norm(tip_position(sk, start) - goal)


def test_dls_respects_limits():
    limits = np.full((8, 3, 2), np.nan)
    limits[:7] = [[-0.3, 0.3], [-0.2, 0.2], [-0.3, 0.3]]
    sk = chain_skeleton(limits=limits)
    goal = np.array([0.9, 0.6, 0.0])  # needs more bend than the limits allow
    res = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goal), chain_length=7)
    euler = tf.quat_to_euler(res.local_rotations[:7], "XYZ")
    assert np.all(euler >= limits[:7, :, 0] - 1e-9)
    assert np.all(euler <= limits[:7, :, 1] + 1e-9)
    # it still got as close as the limits allow, better than the start
    assert res.error < np.linalg.norm(tip_position(sk, tf.quat_identity(8)) - goal) - 0.3


def test_dls_hinges_stay_hinges_and_converge():
    axes = [1, 0, 1, 0, 1, 0, 1]
    sk = chain_skeleton(limits=hinge_limits(8, axes))
    for goal in reachable_targets(chain_skeleton(), 4, seed=4, moving=7) * 0.8:
        res = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goal), chain_length=7)
        assert res.converged
        for j, a in enumerate(axes):
            v = res.local_rotations[j, :3].copy()
            v[a] = 0.0
            np.testing.assert_allclose(v, 0.0, atol=1e-12)  # rotation about the hinge axis only


def test_dls_projects_a_start_pose_outside_the_hinges():
    axes = [1, 0, 1, 0, 1, 0, 1]
    sk = chain_skeleton(limits=hinge_limits(8, axes))
    rng = np.random.default_rng(9)
    start = tf.quat_from_euler(rng.uniform(-0.4, 0.4, size=(8, 3)))  # off every hinge axis
    goal = np.array([0.3, 0.9, 0.2])
    res = solve_dls(sk, start, None, IKTarget(7, goal), chain_length=7)
    assert res.converged
    euler = tf.quat_to_euler(res.local_rotations[:7], "XYZ")
    for j, a in enumerate(axes):
        np.testing.assert_allclose(np.delete(euler[j], a), 0.0, atol=1e-9)
    np.testing.assert_array_equal(res.local_rotations[7], start[7])  # the tip is not in a chain
    assert not np.shares_memory(res.local_rotations, start)
    np.testing.assert_array_equal(
        start, tf.quat_from_euler(np.random.default_rng(9).uniform(-0.4, 0.4, size=(8, 3)))
    )


def test_dls_orientation_target_met():
    sk = chain_skeleton()
    goal_rot = tf.quat_from_euler([0.4, -0.6, 0.9])
    goal_pos = np.array([0.4, 0.9, 0.3])
    res = solve_dls(
        sk,
        tf.quat_identity(8),
        None,
        IKTarget("tip", goal_pos, goal_rot),
        chain_length=7,
        tolerance=1e-5,
        rotation_tolerance=1e-5,
    )
    assert res.converged
    world = forward_kinematics(sk, res.local_rotations)
    assert tf.quat_angle(tf.quat_from_matrix(world[7]), goal_rot) < 1e-5
    assert np.linalg.norm(world[7, :3, 3] - goal_pos) < 1e-5
    # rotation only
    res = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, rotation=goal_rot), chain_length=3)
    assert res.converged and res.error == 0.0 and res.rotation_error < 1e-3


def test_dls_two_effectors_share_a_trunk():
    sk = y_skeleton()
    left, right = np.array([0.5, 1.0, 0.3]), np.array([-0.6, 0.3, -0.2])
    targets = [IKTarget("l3", left), IKTarget("r3", right)]
    res = solve_dls(sk, tf.quat_identity(9), None, targets, chain_length=[4, 4], tolerance=1e-5)
    assert res.converged
    world = forward_kinematics(sk, res.local_rotations)
    assert np.linalg.norm(world[5, :3, 3] - left) < 1e-5
    assert np.linalg.norm(world[8, :3, 3] - right) < 1e-5
    np.testing.assert_array_equal(res.local_rotations[0], [0, 0, 0, 1])  # root outside both chains


def test_dls_weights_decide_conflicts():
    sk = y_skeleton()
    # both hands pulled far apart to the same side: they cannot both be met
    a, b = np.array([2.0, 0.6, 0.0]), np.array([-0.2, -1.5, 0.0])

    def errors(wa, wb):
        res = solve_dls(
            sk,
            tf.quat_identity(9),
            None,
            [IKTarget("l3", a, weight=wa), IKTarget("r3", b, weight=wb)],
            chain_length=None,
        )
        world = forward_kinematics(sk, res.local_rotations)
        return np.linalg.norm(world[5, :3, 3] - a), np.linalg.norm(world[8, :3, 3] - b)

    ea_heavy, eb_light = errors(10.0, 1.0)
    ea_light, eb_heavy = errors(1.0, 10.0)
    assert ea_heavy < ea_light
    assert eb_heavy < eb_light


def test_prepared_solver_matches_and_reuses():
    sk = chain_skeleton()
    goals = reachable_targets(sk, 3, seed=5, moving=7)
    solver = DLSSolver(sk, IKTarget(7, goals[0]), chain_length=7)
    for g in goals:
        a = solver.solve(tf.quat_identity(8), None, [IKTarget(7, g)])
        b = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, g), chain_length=7)
        np.testing.assert_allclose(a.local_rotations, b.local_rotations)
        assert a.converged and a.iterations == b.iterations
    with pytest.raises(RigError, match="must match"):
        solver.solve(tf.quat_identity(8), None, [IKTarget(7, rotation=[0, 0, 0, 1])])


def test_ik_bad_input_raises_rig_error():
    sk = chain_skeleton()
    with pytest.raises(RigError, match="no joint 'hand'"):
        solve_dls(sk, tf.quat_identity(8), None, IKTarget("hand", [0, 1, 0]))
    with pytest.raises(RigError, match="zero or not finite"):
        solve_dls(sk, np.zeros((8, 4)), None, IKTarget(7, [0, 1, 0]))
    with pytest.raises(RigError, match=r"\(8, 4\)"):
        solve_ccd(sk, tf.quat_identity(7), None, IKTarget(7, [0, 1, 0]))
    with pytest.raises(RigError, match="neither position nor rotation"):
        solve_dls(sk, tf.quat_identity(8), None, IKTarget(7))


# ----------------------------------------------------------------------------- CCD


def test_ccd_reaches_reachable_targets():
    sk = chain_skeleton()
    for goal in reachable_targets(sk, 5, seed=6, moving=7):
        res = solve_ccd(sk, tf.quat_identity(8), None, IKTarget(7, goal), 7, iterations=200)
        assert res.converged, res
        assert np.linalg.norm(tip_position(sk, res.local_rotations) - goal) <= 1e-4


def test_ccd_unreachable_locked_and_limits():
    limits = np.full((8, 3, 2), np.nan)
    limits[2] = [[-0.2, 0.2], [-0.2, 0.2], [-0.2, 0.2]]
    sk = chain_skeleton(limits=limits)
    start = tf.quat_identity(8)
    goal = np.array([0.0, -2.0, 1.0])
    res = solve_ccd(sk, start, None, IKTarget(7, goal), chain_length=7, locked=[4])
    assert not res.converged
    np.testing.assert_array_equal(res.local_rotations[4], start[4])
    euler = tf.quat_to_euler(res.local_rotations[2], "XYZ")
    assert np.all(np.abs(euler) <= 0.2 + 1e-9)
    assert res.error == pytest.approx(
        np.linalg.norm(tip_position(sk, res.local_rotations) - goal), abs=1e-12
    )
    assert res.error < np.linalg.norm(tip_position(sk, start) - goal)


def test_ccd_hinges_and_orientation():
    axes = [1, 0, 1, 0, 1, 0, 1]
    sk = chain_skeleton(limits=hinge_limits(8, axes))
    goal = reachable_targets(chain_skeleton(), 1, seed=7, moving=7)[0] * 0.8
    res = solve_ccd(sk, tf.quat_identity(8), None, IKTarget(7, goal), 7, iterations=500)
    for j, a in enumerate(axes):
        v = res.local_rotations[j, :3].copy()
        v[a] = 0.0
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    assert res.error < 0.05  # CCD on hinges is slow, but gets close
    # the tip's orientation is met by the tip joint itself
    rot = tf.quat_from_euler([0.2, 0.3, 0.4])
    free = chain_skeleton()
    res = solve_ccd(free, tf.quat_identity(8), None, IKTarget(7, [0.3, 1.0, 0.2], rot), 7)
    world = forward_kinematics(free, res.local_rotations)
    assert tf.quat_angle(tf.quat_from_matrix(world[7]), rot) < 1e-9
    assert res.converged


# ----------------------------------------------------------------------------- two-bone


def test_two_bone_exact_with_pole_in_plane():
    a, b, c = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.55, 0.02]), np.array([0.0, 0.1, 0.0])
    target = np.array([0.3, 0.4, 0.2])
    pole = np.array([0.5, 1.0, 1.0])
    sol = solve_two_bone(a, b, c, target, pole)
    np.testing.assert_allclose(sol.tip_position, target, atol=1e-12)
    assert sol.error < 1e-12
    # bone lengths kept
    assert np.linalg.norm(sol.mid_position - a) == pytest.approx(np.linalg.norm(b - a))
    assert np.linalg.norm(sol.tip_position - sol.mid_position) == pytest.approx(
        np.linalg.norm(c - b)
    )
    # root, mid, target and pole share a plane, the mid joint on the pole's side
    normal = np.cross(target - a, pole - a)
    assert abs(np.dot(sol.mid_position - a, normal)) < 1e-12
    d = (target - a) / np.linalg.norm(target - a)

    def off_line(p):
        v = p - a
        return v - np.dot(v, d) * d

    assert np.dot(off_line(sol.mid_position), off_line(pole)) > 0
    # the deltas reproduce the positions
    np.testing.assert_allclose(a + tf.quat_rotate(sol.root_delta, b - a), sol.mid_position)
    np.testing.assert_allclose(
        sol.mid_position + tf.quat_rotate(sol.mid_delta, c - b), sol.tip_position, atol=1e-12
    )


def test_two_bone_keeps_a_hinge_a_hinge():
    # the knee bends about the plane normal: the lower bone's rotation relative to the upper one
    # is about the original plane normal (rotated with the upper bone)
    a, b, c = np.zeros(3), np.array([0.0, -0.5, 0.05]), np.array([0.0, -1.0, 0.0])
    n0 = np.cross(b - a, c - b)
    n0 /= np.linalg.norm(n0)
    sol = solve_two_bone(a, b, c, [0.2, -0.6, 0.3], [0.0, -0.5, 1.0])
    relative = tf.quat_mul(tf.quat_conjugate(sol.root_delta), sol.mid_delta)
    axis, angle = tf.quat_to_axis_angle(relative)
    assert angle > 1e-3
    assert abs(abs(np.dot(axis, n0)) - 1.0) < 1e-9


def test_two_bone_out_of_reach_straightens_toward_target():
    a, b, c = np.zeros(3), np.array([0.0, 0.5, 0.0]), np.array([0.0, 1.0, 0.1])
    target = np.array([2.0, 1.0, 0.0])
    sol = solve_two_bone(a, b, c, target, [0.0, 0.0, 1.0])
    reach = np.linalg.norm(b - a) + np.linalg.norm(c - b)
    d = target / np.linalg.norm(target)
    np.testing.assert_allclose(sol.tip_position, reach * d, atol=1e-9)
    np.testing.assert_allclose(sol.mid_position, 0.5 * d, atol=1e-9)
    assert sol.error == pytest.approx(np.linalg.norm(target) - reach)
    # too close: fully folded, still pointing at the target
    # (bones 0.5 and 0.3 cannot bring the tip nearer than 0.2 to the root)
    sol = solve_two_bone(a, b, np.array([0.0, 0.8, 0.0]), [0.0, 0.1, 0.0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(sol.tip_position, [0.0, 0.2, 0.0], atol=1e-9)
    assert sol.error == pytest.approx(0.1)


def test_two_bone_batched_and_straight_start():
    rng = np.random.default_rng(8)
    a = np.zeros((5, 3))
    b = np.tile([0.0, 0.5, 0.0], (5, 1))
    c = np.tile([0.0, 1.0, 0.0], (5, 1))  # a straight chain: the pole picks the bend plane
    targets = rng.normal(size=(5, 3))
    targets = targets / np.linalg.norm(targets, axis=1, keepdims=True) * 0.7
    poles = np.tile([0.0, 0.0, 1.0], (5, 1))
    sol = solve_two_bone(a, b, c, targets, poles)
    np.testing.assert_allclose(sol.tip_position, targets, atol=1e-9)
    assert sol.error.shape == (5,)


def test_two_bone_chain_on_a_skeleton_with_a_twist_joint():
    sk = leg_skeleton()
    q = tf.quat_identity(5)
    q[0] = tf.quat_from_axis_angle([0, 1, 0], 0.3)
    target = np.array([0.25, 0.3, 0.3])
    res = solve_two_bone_chain(
        sk, q, None, "foot", target, pole=[0.2, 0.6, 1.0], mid_joint="shin", root_joint="thigh"
    )
    assert res.converged and res.iterations == 1
    world = forward_kinematics(sk, res.local_rotations)
    np.testing.assert_allclose(world[4, :3, 3], target, atol=1e-9)
    for j in (0, 2, 4):  # only thigh and shin change
        np.testing.assert_array_equal(res.local_rotations[j], q[j])
    with pytest.raises(RigError, match="must not be locked"):
        solve_two_bone_chain(sk, q, None, "foot", target, mid_joint="shin", locked=["shin"])


def test_two_bone_chain_limits_clamp_and_report():
    limits = np.full((5, 3, 2), np.nan)
    limits[3] = [[0.0, 0.5], [0.0, 0.0], [0.0, 0.0]]  # a knee: X in [0, 0.5] only
    sk = leg_skeleton(limits)
    target = np.array([0.1, 0.55, 0.4])  # needs a deep knee bend
    res = solve_two_bone_chain(
        sk, tf.quat_identity(5), None, "foot", target, pole=[0.1, 0.5, 1.0], mid_joint="shin",
        root_joint="thigh",
    )  # fmt: skip
    euler = tf.quat_to_euler(res.local_rotations[3], "XYZ")
    assert -1e-9 <= euler[0] <= 0.5 + 1e-9
    np.testing.assert_allclose(euler[1:], 0.0, atol=1e-9)
    world = forward_kinematics(sk, res.local_rotations)
    assert res.error == pytest.approx(np.linalg.norm(world[4, :3, 3] - target))
    assert not res.converged


def test_hot_loop_kernels_match_rig_transforms():
    from rig import kernels
    from rig.ik.limits import clamp_rotations
    from rig.ik.scalar import solve3

    rng = np.random.default_rng(10)
    q = tf.quat_normalize(rng.normal(size=(6, 4)))
    p = tf.quat_normalize(rng.normal(size=(6, 4)))
    np.testing.assert_allclose(kernels.quat_to_matrix(q), tf.quat_to_matrix(q), atol=1e-14)
    np.testing.assert_allclose(kernels.quat_mul(q, p), tf.quat_mul(q, p), atol=1e-14)
    a = rng.normal(size=(3, 5))
    spd = a @ a.T + 0.1 * np.eye(3)
    b = rng.normal(size=3)
    np.testing.assert_allclose(solve3(spd, b), np.linalg.solve(spd, b), rtol=1e-10)
    # the IK clamp follows the rule of rig.skeleton.apply_limits
    sk = chain_skeleton(limits=np.tile([[-0.3, 0.2], [-0.1, 0.1], [0.0, 0.5]], (8, 1, 1)))
    pose = tf.quat_from_euler(rng.uniform(-1, 1, size=(8, 3)))
    lo, hi = sk.limits[..., 0], sk.limits[..., 1]
    np.testing.assert_allclose(
        clamp_rotations(pose, sk.rest_rotations, lo, hi), apply_limits(sk, pose), atol=1e-12
    )


# ----------------------------------------------------------------------------- DLS kernels


def _solve_both(sk, targets, start, **kw):
    """The same problem through the Python-float kernel and the numpy loop."""
    solve_kw = {k: kw.pop(k) for k in ("iterations", "tolerance", "rotation_tolerance") if k in kw}
    small = DLSSolver(sk, targets, **kw)
    big = DLSSolver(sk, targets, **kw, loop="numpy")
    assert small.layout.python_loop
    assert not big.layout.python_loop
    return small.solve(start, None, **solve_kw), big.solve(start, None, **solve_kw)


def _assert_same(a, b):
    assert a.iterations == b.iterations
    assert a.converged == b.converged
    assert a.error == pytest.approx(b.error, abs=1e-9)
    assert a.rotation_error == pytest.approx(b.rotation_error, abs=1e-9)
    np.testing.assert_allclose(a.local_rotations, b.local_rotations, atol=1e-9)


def _rested_chain(limits=None, scales=None) -> Skeleton:
    """chain_skeleton with non-identity rest rotations (and optional scales)."""
    base = chain_skeleton(limits=limits)
    rng = np.random.default_rng(21)
    return Skeleton(
        names=base.names,
        parents=base.parents,
        rest_translations=base.rest_translations,
        rest_rotations=tf.quat_from_euler(rng.uniform(-0.3, 0.3, size=(8, 3))),
        rest_scales=scales,
        inverse_bind=base.inverse_bind,
        limits=base.limits,
    )


def test_python_kernel_matches_numpy_loop_position_and_limits():
    limits = np.full((8, 3, 2), np.nan)
    limits[:7] = [[-0.6, 0.6], [-0.4, 0.4], [-0.6, 0.6]]
    sk = _rested_chain(limits)
    rng = np.random.default_rng(22)
    start = tf.quat_mul(sk.rest_rotations, tf.quat_from_euler(rng.uniform(-0.2, 0.2, (8, 3))))
    for goal in ([0.5, 0.9, 0.3], [0.9, 0.6, 0.0], [3.0, 0.5, -1.0]):  # the last: unreachable
        a, b = _solve_both(sk, IKTarget(7, goal), start, chain_length=7)
        _assert_same(a, b)
        _assert_same(*_solve_both(sk, IKTarget(7, goal, weight=3.0), start, chain_length=7))
        euler = tf.quat_to_euler(
            tf.quat_mul(tf.quat_conjugate(sk.rest_rotations), a.local_rotations)
        )
        assert np.all(euler[:7] >= limits[:7, :, 0] - 1e-9)
        assert np.all(euler[:7] <= limits[:7, :, 1] + 1e-9)


def test_python_kernel_matches_numpy_loop_orientation_locks_and_base():
    sk = _rested_chain()
    rng = np.random.default_rng(23)
    start = tf.quat_from_euler(rng.uniform(-0.4, 0.4, (8, 3)))
    goal_rot = tf.quat_from_euler([0.4, -0.6, 0.9])
    # chain_length=5: the chain hangs from j1, a moving base outside the solve
    target = IKTarget("tip", [0.3, 0.8, 0.3], goal_rot, weight=2.0, rotation_weight=0.3)
    a, b = _solve_both(
        sk, target, start, chain_length=5, locked=["j4"], tolerance=1e-6, rotation_tolerance=1e-6
    )
    _assert_same(a, b)
    for j in (0, 1, 4):
        np.testing.assert_array_equal(a.local_rotations[j], start[j])
    assert a.converged
    # rotation only
    a, b = _solve_both(sk, IKTarget(7, rotation=goal_rot), start, chain_length=3)
    _assert_same(a, b)
    assert a.converged and a.error == 0.0


def test_python_kernel_matches_numpy_loop_two_weighted_effectors():
    sk = y_skeleton()
    a_goal, b_goal = np.array([2.0, 0.6, 0.0]), np.array([-0.2, -1.5, 0.0])
    targets = [IKTarget("l3", a_goal, weight=3.0), IKTarget("r3", b_goal, weight=0.5)]
    a, b = _solve_both(sk, targets, tf.quat_identity(9))
    _assert_same(a, b)
    reachable = [IKTarget("l3", [0.5, 1.0, 0.3]), IKTarget("r3", [-0.6, 0.3, -0.2], [0, 0, 0, 1])]
    a, b = _solve_both(sk, reachable, tf.quat_identity(9), chain_length=[3, 2], tolerance=1e-6)
    _assert_same(a, b)
    assert a.converged


def test_python_kernel_matches_numpy_loop_scales_and_hinges():
    scales = np.ones((8, 3))
    scales[2] = [1.2, 1.2, 1.2]
    scales[4] = [0.8, 1.1, 0.9]
    sk = _rested_chain(scales=scales)
    goal_rot = tf.quat_from_euler([0.2, 0.3, -0.4])
    a, b = _solve_both(sk, IKTarget(7, [0.4, 1.0, 0.2], goal_rot), tf.quat_identity(8))
    _assert_same(a, b)
    assert a.converged
    world = forward_kinematics(sk, a.local_rotations)
    assert np.linalg.norm(world[7, :3, 3] - [0.4, 1.0, 0.2]) == pytest.approx(a.error, abs=1e-12)
    # hinges, from a start outside them (projected first)
    axes = [1, 0, 1, 0, 1, 0, 1]
    sk = chain_skeleton(limits=hinge_limits(8, axes))
    start = tf.quat_from_euler(np.random.default_rng(24).uniform(-0.4, 0.4, size=(8, 3)))
    a, b = _solve_both(sk, IKTarget(7, [0.3, 0.9, 0.2]), start, chain_length=7)
    _assert_same(a, b)
    assert a.converged


def test_solve_dls_reuses_a_cached_layout():
    from rig.ik import DLS_LAYOUT_CACHE as cache

    sk = chain_skeleton()
    goals = reachable_targets(sk, 3, seed=25, moving=7)
    cache.clear()
    first = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goals[0]), chain_length=7)
    assert len(cache) == 1
    cached = cache.layouts()[0]
    for g in goals:
        res = solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, g), chain_length=7)
        assert cache.layouts()[0] is cached
        fresh = DLSSolver(sk, IKTarget(7, g), chain_length=7).solve(tf.quat_identity(8))
        np.testing.assert_array_equal(res.local_rotations, fresh.local_rotations)
    np.testing.assert_array_equal(
        first.local_rotations,
        solve_dls(
            sk, tf.quat_identity(8), None, IKTarget(7, goals[0]), chain_length=7
        ).local_rotations,
    )
    # another layout (weights, chain, another skeleton) is another entry
    solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goals[0], weight=2.0), chain_length=7)
    solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goals[0]), chain_length=6)
    other = chain_skeleton()
    res = solve_dls(other, tf.quat_identity(8), None, IKTarget(7, goals[0]), chain_length=7)
    assert len(cache) == 4
    assert all(lay.skeleton is sk or lay.skeleton is other for lay in cache.layouts())
    # bounded
    for n in range(cache.capacity + 5):
        solve_dls(sk, tf.quat_identity(8), None, IKTarget(7, goals[0], weight=1.0 + n))
    assert len(cache) == cache.capacity
    cache.clear()


@pytest.mark.parametrize("small", [True, False])
def test_bad_goals_raise_rig_error(small):
    sk = chain_skeleton()
    loop = "python" if small else "numpy"  # both loops check the goals alike
    solver = DLSSolver(sk, IKTarget(7, [0.2, 1.0, 0.0]), chain_length=7, loop=loop)
    rot = DLSSolver(sk, IKTarget(7, rotation=[0, 0, 0, 1]), chain_length=3, loop=loop)
    with pytest.raises(RigError, match="3 finite coordinates"):
        solver.solve(tf.quat_identity(8), None, [IKTarget(7, [0.2, np.nan, 0.0])])
    with pytest.raises(RigError, match="3 finite coordinates"):
        solver.solve(tf.quat_identity(8), None, [IKTarget(7, [0.2, 1.0])])
    with pytest.raises(RigError, match="4 finite numbers"):
        rot.solve(tf.quat_identity(8), None, [IKTarget(7, rotation=[0, 0, 1])])
