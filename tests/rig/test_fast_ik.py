"""Elastic-energy IK (FAST, rig.ik.fast) on the default character: it reaches its handles,
keeps the skin less distorted than DLS for the same targets, warm-starts, and answers with
the IKResult every solver returns."""

from __future__ import annotations

import numpy as np
import pytest

from rig.character import Character, skin_points
from rig.errors import RigError
from rig.formats import default_character
from rig.ik import (
    DLSSolver,
    FASTModel,
    FASTSolver,
    IKResult,
    IKTarget,
    SkinHandle,
    solve_ccd,
    solve_fast,
    triangle_distortion,
)
from rig.ik.fast_rotations import fit_rotations, nearest_rotations
from rig.kernels import matrix_to_quat
from rig.live import LivePipeline
from rig.live.pins import Pin
from rig.skeleton import forward_kinematics
from rig.transforms import quat_from_axis_angle, quat_mul, quat_to_matrix

TOLERANCE = 1e-4  # metres: the handles' tolerance (FAST's default, as DLS's)

# (joint, offset from its rest position (m), chain_length): a foot lifted forward, a hand
# raised across, the head bowed. Targets in reach that make DLS bend a joint hard without
# turning the bone below it (the foot, the hand, the head keep their local rotation), so the
# skin around the bent joint folds; FAST turns each bone with the skin it carries.
BENDS = [
    ("r_foot", (0.0, 0.25, 0.3), 2),
    ("l_hand", (-0.2, 0.35, 0.25), 3),
    ("head", (0.1, -0.05, 0.1), 2),
]


@pytest.fixture(scope="module")
def character() -> Character:
    return default_character()


@pytest.fixture(scope="module")
def model(character) -> FASTModel:
    return FASTModel.build(character)


def _rest_goal(character: Character, joint: str, offset) -> np.ndarray:
    sk = character.skeleton
    world = forward_kinematics(sk, sk.rest_rotations)
    return world[sk.index(joint), :3, 3] + np.asarray(offset, dtype=np.float64)


def _reached(character: Character, q: np.ndarray, joint: str) -> np.ndarray:
    sk = character.skeleton
    return forward_kinematics(sk, q)[sk.index(joint), :3, 3]


def _distortion(character: Character, model: FASTModel, q: np.ndarray) -> float:
    """The measure: the skin linear-blend skinned with the pose, per-triangle distortion
    (area-weighted mean of |sigma - 1|) against the bind pose."""
    sk = character.skeleton
    palette = forward_kinematics(sk, q) @ sk.inverse_bind
    return triangle_distortion(model.positions, model.skin(palette), model.faces)


def test_the_model_skins_as_linear_blend_skinning(character, model) -> None:
    sk = character.skeleton
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(sk.num_joints, 3))
    q = quat_mul(
        sk.rest_rotations, quat_from_axis_angle(axes, rng.uniform(-0.5, 0.5, sk.num_joints))
    )
    palette = forward_kinematics(sk, q) @ sk.inverse_bind
    mesh = character.meshes[0]
    expected = skin_points(palette, mesh.joints, mesh.weights, mesh.positions)
    assert np.allclose(model.skin(palette)[: mesh.num_vertices], expected, atol=1e-9)
    assert 1 <= model.num_clusters <= 100
    assert model.cluster.max() + 1 == model.num_clusters


@pytest.mark.parametrize(("joint", "offset", "chain"), BENDS)
def test_fast_reaches_its_joint_targets_and_distorts_the_skin_less_than_dls(
    character, model, joint, offset, chain
) -> None:
    sk = character.skeleton
    goal = _rest_goal(character, joint, offset)
    target = [IKTarget(joint, position=goal)]
    dls = DLSSolver(sk, target, chain).solve(sk.rest_rotations, None, target, tolerance=TOLERANCE)
    fast = FASTSolver(model, [joint], chain_length=chain).solve(
        sk.rest_rotations, None, target, iterations=100, tolerance=TOLERANCE
    )
    for result in (dls, fast):
        assert np.linalg.norm(_reached(character, result.local_rotations, joint) - goal) < TOLERANCE
        assert result.error < TOLERANCE and result.converged
    fast_distortion = _distortion(character, model, fast.local_rotations)
    dls_distortion = _distortion(character, model, dls.local_rotations)
    assert 0.0 < fast_distortion < 0.97 * dls_distortion, (fast_distortion, dls_distortion)


def test_bones_off_the_chains_keep_their_pose(character, model) -> None:
    sk = character.skeleton
    rng = np.random.default_rng(9)
    q = quat_mul(
        sk.rest_rotations,
        quat_from_axis_angle(
            rng.normal(size=(sk.num_joints, 3)), rng.uniform(-0.2, 0.2, sk.num_joints)
        ),
    )
    world = forward_kinematics(sk, q)
    goal = world[sk.index("l_hand"), :3, 3] + [0.05, 0.1, 0.05]
    result = solve_fast(model, q, None, IKTarget("l_hand", goal), chain_length=2)
    moved = {sk.index(n) for n in ("l_upper_arm", "l_forearm", "l_hand")}
    kept = [j for j in range(sk.num_joints) if j not in moved]
    assert np.array_equal(result.local_rotations[kept], q[kept])  # bit for bit
    assert not np.allclose(result.local_rotations[sorted(moved)], q[sorted(moved)])
    assert np.linalg.norm(_reached(character, result.local_rotations, "l_hand") - goal) < TOLERANCE


def test_a_warm_start_takes_fewer_iterations(character, model) -> None:
    sk = character.skeleton
    joint, offset, chain = BENDS[0]
    goal = _rest_goal(character, joint, offset)
    solver = FASTSolver(model, [joint], chain_length=chain)
    solver.solve(sk.rest_rotations, None, [IKTarget(joint, goal)], iterations=200)
    cold = solver.scratch.iterations
    # the target moved 5 mm since: as a drag does from one frame to the next
    nudged = goal + [0.005, 0.0, 0.0]
    warm = solver.solve(sk.rest_rotations, None, [IKTarget(joint, nudged)], iterations=200)
    assert solver.scratch.iterations < cold
    assert warm.error < TOLERANCE
    again = solver.scratch.iterations
    solver.solve(sk.rest_rotations, None, [IKTarget(joint, nudged)], iterations=200)
    assert solver.scratch.iterations <= again
    solver.scratch.reset()
    solver.solve(sk.rest_rotations, None, [IKTarget(joint, nudged)], iterations=200)
    assert solver.scratch.iterations > again  # without the warm start: the long way again


def test_the_result_is_the_ik_result_every_solver_returns(character, model) -> None:
    sk = character.skeleton
    goal = _rest_goal(character, "l_hand", (0.05, 0.1, 0.1))
    target = IKTarget("l_hand", position=goal)
    results = [
        solve_fast(model, sk.rest_rotations, None, target),
        DLSSolver(sk, [target], 2).solve(sk.rest_rotations),
        solve_ccd(sk, sk.rest_rotations, None, target, 2, iterations=500),
    ]
    assert {type(r) for r in results} == {IKResult}
    for r in results:
        assert r.local_rotations.shape == (sk.num_joints, 4)
        assert np.allclose(np.linalg.norm(r.local_rotations, axis=1), 1.0)
        assert isinstance(r.iterations, int) and r.iterations >= 1
        assert r.error < 1e-3
    assert results[0].converged and results[1].converged


def test_a_skin_handle_pulls_its_vertex_to_the_target(character, model) -> None:
    sk = character.skeleton
    # the vertex of the left hand's skin furthest along the hand
    hand = sk.index("l_hand")
    vertex = int(np.argmax(model.weights[:, hand] * (model.positions[:, 0] + 10)))
    goal = model.positions[vertex] + [-0.05, 0.12, 0.08]
    solver = FASTSolver(model, [], [vertex], chain_length=3)
    result = solver.solve(sk.rest_rotations, None, [], [SkinHandle(vertex, goal)], iterations=100)
    palette = forward_kinematics(sk, result.local_rotations) @ sk.inverse_bind
    reached = model.skin(palette)[vertex]
    # no polish for skin handles: what is left is the projection onto rigid bones (5 mm)
    assert np.linalg.norm(reached - goal) == pytest.approx(result.error)
    assert result.error < 5e-3
    assert np.linalg.norm(model.positions[vertex] - goal) > 0.1


def test_a_fast_pin_in_the_live_pipeline_holds_its_joint(character) -> None:
    goal = _rest_goal(character, "r_hand", (0.05, 0.15, 0.1))
    pins = {"grab": Pin(joint="r_hand", target=goal, chain_length=3, solver="fast")}
    live = LivePipeline(character, None, pins=pins, ground=False)
    try:
        frames = [
            live.update().joint_world[character.skeleton.index("r_hand"), :3, 3] for _ in range(3)
        ]
        assert live.pin_plan is not None and live.pin_plan.fast is not None
        assert all(np.linalg.norm(p - goal) < 1e-3 for p in frames)
        live.remove_pin("grab")
        rest = live.update().joint_world[character.skeleton.index("r_hand"), :3, 3]
        assert np.linalg.norm(rest - goal) > 0.1
        with pytest.raises(RigError, match="no pin 'grab'"):
            live.remove_pin("grab")
    finally:
        live.close()


def test_bad_handles_are_errors_naming_what_to_do(character, model) -> None:
    sk = character.skeleton
    with pytest.raises(RigError, match="rotation targets are not supported; use DLS"):
        solve_fast(model, sk.rest_rotations, None, IKTarget("l_hand", [0, 1, 0], [0, 0, 0, 1]))
    with pytest.raises(RigError, match="is a root"):
        FASTSolver(model, ["hips"])
    with pytest.raises(RigError, match="two handles"):
        FASTSolver(model, ["l_hand", "l_hand"])
    with pytest.raises(RigError, match="out of range"):
        FASTSolver(model, [], [10**9])
    with pytest.raises(RigError, match="at least one"):
        FASTSolver(model, [])
    solver = FASTSolver(model, ["l_hand"])
    with pytest.raises(RigError, match="1 joint and 0 skin handles"):
        solver.solve(sk.rest_rotations, None, [])
    with pytest.raises(RigError, match="no skinned triangle mesh"):
        FASTModel.build(Character("bones", sk, []))
    live = LivePipeline(Character("bones", sk, []), None, pins={})
    try:
        with pytest.raises(RigError, match="no skinned triangle mesh"):
            live.add_pin("grab", Pin(joint="l_hand", target=np.zeros(3), solver="fast"))
    finally:
        live.close()


def test_triangle_distortion_is_zero_for_a_rigid_motion_and_grows_with_stretch() -> None:
    rng = np.random.default_rng(2)
    rest = rng.normal(size=(30, 3))
    faces = np.array([[i, i + 1, i + 2] for i in range(0, 27, 3)])
    q = quat_from_axis_angle(np.array([0.3, 1.0, -0.2]), 1.1)
    moved = rest @ quat_to_matrix(q).T + [1.0, -2.0, 0.5]
    assert triangle_distortion(rest, moved, faces) == pytest.approx(0.0, abs=1e-12)
    assert triangle_distortion(rest, 1.1 * rest, faces) == pytest.approx(0.1 * np.sqrt(2))
    stretched = rest * [1.0, 1.0, 1.0]
    stretched[faces[0]] *= 2.0
    mask = np.zeros(len(faces), dtype=bool)
    mask[0] = True
    assert triangle_distortion(rest, stretched, faces, mask) == pytest.approx(np.sqrt(2))


def test_the_fitted_rotations_match_the_svd_reference() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(60, 3, 3))
    a[:15] *= -1.0  # reflections among them: the best rotation, not the polar factor
    expected = nearest_rotations(a)
    assert np.allclose(np.linalg.det(expected), 1.0)
    # warm starts 0.3 rad off, as the last step's rotations are
    turn = quat_to_matrix(quat_from_axis_angle(rng.normal(size=(60, 3)), np.full(60, 0.3)))
    q = matrix_to_quat(np.ascontiguousarray(turn @ expected))
    out = np.empty_like(a)
    fit_rotations(a, q, out, iterations=200)
    assert np.allclose(quat_to_matrix(q), out, atol=1e-12)
    # it maximises tr(R^T A) as the SVD answer does ...
    best = np.einsum("nij,nij->n", out, a)
    assert np.allclose(best, np.einsum("nij,nij->n", expected, a), rtol=0, atol=1e-7)
    # ... and is that rotation where the maximum is well defined (a reflection whose two
    # smaller singular values are close has a nearly flat ridge of maxima)
    sigma = np.linalg.svd(a, compute_uv=False)
    sharp = (np.linalg.det(a) > 0) | (sigma[:, 1] - sigma[:, 2] > 0.1)
    assert sharp.sum() > 40
    assert np.allclose(out[sharp], expected[sharp], atol=1e-6)
    # no rotation near it does better
    for axis in np.eye(3):
        nudge = quat_to_matrix(quat_from_axis_angle(axis, 1e-3))
        assert np.all(np.einsum("nij,nij->n", nudge @ out, a) <= best + 1e-12)


def test_an_ik_handle_record_round_trips_and_names_bad_input() -> None:
    from rig.ik import IK_SOLVERS, IKHandle

    assert IK_SOLVERS == ("two_bone", "dls", "fast", "ccd")
    handle = IKHandle(joint="l_hand", target=np.array([0.1, 1.2, 0.3]), solver="fast")
    assert handle.target == (0.1, 1.2, 0.3)
    assert IKHandle.from_dict(handle.as_dict()) == handle
    with pytest.raises(RigError, match="unknown IK solver 'jacobian'; choose one of two_bone"):
        IKHandle.from_dict({"joint": "l_hand", "target": [0, 1, 0], "solver": "jacobian"})
    with pytest.raises(RigError, match="missing 'target'"):
        IKHandle.from_dict({"joint": "l_hand"})
    with pytest.raises(RigError, match="3 finite numbers"):
        IKHandle(joint="l_hand", target=(0.0, float("nan"), 0.0))
