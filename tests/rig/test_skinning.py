"""Linear blend and dual quaternion skinning: exactness, the bind pose, candy wrapper and bulging
on a generated cylinder, normals, and agreement with naive references (rig.transforms)."""

from __future__ import annotations

import numpy as np
import pytest

from rig import transforms as tf
from rig.errors import RigError
from rig.skeleton import Skeleton, bind_pose_world, forward_kinematics, skinning_palette
from rig.skinning import DualQuaternionSkinner, LinearBlendSkinner, skin_dqs, skin_lbs

SKINNERS = [LinearBlendSkinner, DualQuaternionSkinner]


def random_rigid(rng, n: int, translation: float = 1.0) -> np.ndarray:
    q = tf.quat_normalize(rng.standard_normal((n, 4)))
    return tf.trs_to_matrix(translation * rng.standard_normal((n, 3)), q)


def random_mesh(rng, v: int, j: int, k: int):
    positions = rng.standard_normal((v, 3)).astype(np.float32)
    normals = rng.standard_normal((v, 3))
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    joints = rng.integers(0, j, (v, k)).astype(np.uint16)
    weights = rng.random((v, k)).astype(np.float32)
    weights[rng.random((v, k)) < 0.2] = 0.0  # unused slots
    weights[:, 0] += 0.05
    weights /= weights.sum(axis=1, keepdims=True)
    return positions, normals, joints, weights


def naive_lbs(palette, joints, weights, positions, normals):
    """Per-vertex loop, float64: sum_k w_k M_k p; normals by the blended 3x3, renormalized."""
    out_p = np.zeros((len(positions), 3))
    out_n = np.zeros((len(positions), 3))
    for i in range(len(positions)):
        m = np.zeros((4, 4))
        for jj, ww in zip(joints[i], weights[i], strict=True):
            m += float(ww) * palette[int(jj)]
        m /= weights[i].sum()
        out_p[i] = m[:3, :3] @ positions[i] + m[:3, 3]
        n = m[:3, :3] @ normals[i]
        out_n[i] = n / np.linalg.norm(n)
    return out_p, out_n


def reference_dqs(palette, joints, weights, positions, normals):
    """rig.transforms.dq_blend with each vertex's max-weight influence first (the pivot)."""
    dq = tf.dq_from_matrix(np.asarray(palette, dtype=np.float64))
    order = np.argsort(-weights, axis=1, kind="stable")
    jj = np.take_along_axis(joints.astype(np.int64), order, axis=1)
    ww = np.take_along_axis(weights.astype(np.float64), order, axis=1)
    blended = tf.dq_blend(dq[jj], ww)
    p = tf.dq_transform_points(blended, positions.astype(np.float64))
    n = tf.quat_rotate(blended[:, :4], normals.astype(np.float64))
    return p, n


# ----------------------------------------------------------------------------- a cylinder


def cylinder(radius=0.1, length=2.0, around=48, along=81):
    """A closed cylinder along +Y from y=0 to y=length: rings of `around` vertices, two cap
    centres last. Returns positions (V, 3), normals (V, 3), faces (F, 3), ring index (V,) (-1
    for the caps)."""
    theta = np.linspace(0, 2 * np.pi, around, endpoint=False)
    ys = np.linspace(0, length, along)
    yy, tt = np.meshgrid(ys, theta, indexing="ij")
    side = np.stack([radius * np.cos(tt), yy, radius * np.sin(tt)], axis=-1).reshape(-1, 3)
    side_n = np.stack([np.cos(tt), 0 * tt, np.sin(tt)], axis=-1).reshape(-1, 3)
    positions = np.concatenate([side, [[0, 0, 0], [0, length, 0]]])
    normals = np.concatenate([side_n, [[0, -1, 0], [0, 1, 0]]])
    faces = []
    idx = np.arange(along * around).reshape(along, around)
    for r in range(along - 1):
        a, b = idx[r], idx[r + 1]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        faces += [np.stack([a, b1, a1], 1), np.stack([a, b, b1], 1)]  # outward (ccw from out)
    bottom, top = len(side), len(side) + 1
    faces.append(np.stack([np.full(around, bottom), idx[0], np.roll(idx[0], -1)], 1))
    faces.append(np.stack([np.full(around, top), np.roll(idx[-1], -1), idx[-1]], 1))
    ring = np.concatenate([np.repeat(np.arange(along), around), [-1, -1]])
    return positions, normals, np.concatenate(faces), ring


def two_bone_rig(positions, blend=(0.5, 1.5)):
    """Joint 0 at the origin, joint 1 at y=1 (both along +Y); weights of joint 1 rise linearly
    (smoothstep) over y in `blend`."""
    y = positions[:, 1]
    t = np.clip((y - blend[0]) / (blend[1] - blend[0]), 0, 1)
    w1 = t * t * (3 - 2 * t)
    joints = np.tile(np.array([0, 1], dtype=np.uint16), (len(positions), 1))
    weights = np.stack([1 - w1, w1], axis=1).astype(np.float32)
    skeleton = Skeleton.from_world_positions(["root", "mid"], [-1, 0], [[0, 0, 0], [0, 1, 0]])
    return skeleton, joints, weights


def palette_for(skeleton, rotation_of_joint1) -> np.ndarray:
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (skeleton.num_joints, 1))
    rot[1] = rotation_of_joint1
    return skinning_palette(forward_kinematics(skeleton, rot), skeleton.inverse_bind)


def ring_area(points: np.ndarray) -> np.ndarray:
    """Area of the polygon (n, 3) projected on the plane of its best fit (vector area norm)."""
    c = points.mean(axis=0)
    p = points - c
    return 0.5 * np.linalg.norm(np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0))


def enclosed_volume(positions: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = positions[faces[:, 0]], positions[faces[:, 1]], positions[faces[:, 2]]
    return float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("cls", SKINNERS)
def test_one_influence_vertices_are_transformed_exactly(cls):
    rng = np.random.default_rng(1)
    positions, normals, _, _ = random_mesh(rng, 500, 10, 4)
    palette = random_rigid(rng, 10)
    joints = np.zeros((500, 4), dtype=np.uint16)
    joints[:, 0] = rng.integers(0, 10, 500)
    joints[:, 1:] = rng.integers(0, 10, (500, 3))  # unused slots: weight 0
    weights = np.zeros((500, 4), dtype=np.float32)
    weights[:, 0] = 1.0
    p, n = cls(joints, weights, 10, positions, normals)(palette.astype(np.float32))
    m = palette[joints[:, 0].astype(np.int64)]
    expected_p = np.einsum("vij,vj->vi", m[:, :3, :3], positions) + m[:, :3, 3]
    expected_n = np.einsum("vij,vj->vi", m[:, :3, :3], normals)
    assert p.dtype == np.float32 and n.dtype == np.float32
    np.testing.assert_allclose(p, expected_p, atol=5e-6)
    np.testing.assert_allclose(n, expected_n, atol=5e-6)


@pytest.mark.parametrize("cls", SKINNERS)
def test_rest_pose_returns_the_bind_mesh(cls):
    rng = np.random.default_rng(2)
    positions, normals, joints, weights = random_mesh(rng, 1000, 12, 4)
    identity = np.tile(np.eye(4, dtype=np.float32), (12, 1, 1))
    p, n = cls(joints, weights, 12, positions, normals)(identity)
    np.testing.assert_allclose(p, positions, rtol=0, atol=4 * np.finfo(np.float32).eps * 4)
    np.testing.assert_allclose(n, normals, rtol=0, atol=4 * np.finfo(np.float32).eps)


@pytest.mark.parametrize("cls", SKINNERS)
def test_bind_pose_palette_of_a_skeleton_is_identity_within_eps(cls):
    positions, normals, _, _ = cylinder()
    skeleton, joints, weights = two_bone_rig(positions)
    palette = skinning_palette(bind_pose_world(skeleton), skeleton.inverse_bind)
    p, n = cls(joints, weights, 2, positions, normals)(palette)
    np.testing.assert_allclose(p, positions, atol=1e-6)
    np.testing.assert_allclose(n, normals, atol=1e-6)


@pytest.mark.parametrize("k", [1, 3, 4, 8])
def test_lbs_equals_a_naive_reference_on_random_meshes(k):
    rng = np.random.default_rng(10 + k)
    positions, normals, joints, weights = random_mesh(rng, 700, 9, k)
    palette = random_rigid(rng, 9)
    palette[:, :3, :3] *= rng.uniform(0.5, 2.0, (9, 1, 1))  # scaled bones too
    skinner = LinearBlendSkinner(joints, weights, 9, positions, normals, chunk_size=64)
    p, n = skinner(palette)
    ep, en = naive_lbs(palette, joints, weights, positions, normals)
    np.testing.assert_allclose(p, ep, atol=2e-5)
    np.testing.assert_allclose(n, en, atol=2e-5)
    # one-shot function, default chunking: same answer
    p2, n2 = skin_lbs(palette, joints, weights, positions, normals)
    np.testing.assert_allclose(p2, p, atol=1e-6)
    np.testing.assert_allclose(n2, n, atol=1e-6)


@pytest.mark.parametrize("k", [1, 2, 4, 8])
def test_dqs_equals_the_transforms_reference(k):
    rng = np.random.default_rng(20 + k)
    positions, normals, joints, weights = random_mesh(rng, 700, 9, k)
    palette = random_rigid(rng, 9)
    p, n = DualQuaternionSkinner(joints, weights, 9, positions, normals, chunk_size=100)(palette)
    ep, en = reference_dqs(palette, joints, weights, positions, normals)
    np.testing.assert_allclose(p, ep, atol=2e-5)
    np.testing.assert_allclose(n, en, atol=2e-5)
    p2, n2 = skin_dqs(palette, joints, weights, positions, normals)
    np.testing.assert_allclose(p2, p, atol=1e-6)
    np.testing.assert_allclose(n2, n, atol=1e-6)


def test_dqs_flips_influences_to_the_pivot_hemisphere():
    # +170 and -170 degrees about Y: as unit quaternions with w >= 0 they lie in opposite
    # hemispheres; the shortest-path blend at 50/50 is a 180 degree turn, not the identity.
    q_a = tf.quat_from_axis_angle([0, 1, 0], np.radians(170))
    q_b = tf.quat_from_axis_angle([0, 1, 0], np.radians(-170))
    palette = tf.trs_to_matrix(np.zeros((2, 3)), np.stack([q_a, q_b]))
    positions = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 2.0]], dtype=np.float32)
    normals = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)
    joints = np.array([[0, 1], [1, 0]], dtype=np.uint16)
    weights = np.array([[0.5, 0.5], [0.6, 0.4]], dtype=np.float32)
    p, n = DualQuaternionSkinner(joints, weights, 2, positions, normals)(palette)
    # vertex 0: exactly 180 degrees; vertex 1: pivot -170, blend 0.4 towards +170 (20 deg away)
    np.testing.assert_allclose(p[0], [-1.0, 0.0, 0.0], atol=1e-6)
    angle = np.radians(-170 - 0.4 * 20)
    expected = tf.quat_rotate(tf.quat_from_axis_angle([0, 1, 0], angle), positions[1])
    np.testing.assert_allclose(p[1], expected, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


def test_twist_candy_wrapper_lbs_collapses_dqs_keeps_the_area():
    positions, normals, _, ring = cylinder()
    skeleton, joints, weights = two_bone_rig(positions)
    lbs = LinearBlendSkinner(joints, weights, 2, positions, normals)
    dqs = DualQuaternionSkinner(joints, weights, 2, positions, normals)
    middle = ring == 40  # y = 1.0, the joint: weights 0.5 / 0.5
    rest_area = ring_area(positions[middle])
    areas = {}
    for degrees in (90, 180):
        palette = palette_for(skeleton, tf.quat_from_axis_angle([0, 1, 0], np.radians(degrees)))
        areas["lbs", degrees] = ring_area(lbs(palette)[0][middle]) / rest_area
        areas["dqs", degrees] = ring_area(dqs(palette)[0][middle]) / rest_area
    # LBS at 90 degrees: the radius shrinks by cos 45 (area by half); at 180 it collapses
    assert areas["lbs", 90] == pytest.approx(0.5, abs=0.02)
    assert areas["lbs", 180] < 0.01
    assert areas["dqs", 90] == pytest.approx(1.0, abs=0.01)
    assert areas["dqs", 180] == pytest.approx(1.0, abs=0.01)


def test_bend_dqs_keeps_volume_and_bulges_where_lbs_shrinks():
    positions, normals, faces, ring = cylinder()
    skeleton, joints, weights = two_bone_rig(positions)
    palette = palette_for(skeleton, tf.quat_from_axis_angle([0, 0, 1], np.radians(90)))
    rest_volume = enclosed_volume(positions, faces)
    p_lbs, _ = LinearBlendSkinner(joints, weights, 2, positions, normals)(palette)
    p_dqs, _ = DualQuaternionSkinner(joints, weights, 2, positions, normals)(palette)
    v_lbs = enclosed_volume(p_lbs, faces) / rest_volume
    v_dqs = enclosed_volume(p_dqs, faces) / rest_volume
    assert v_lbs < 0.95  # the elbow collapses
    assert v_dqs == pytest.approx(1.0, abs=0.01)  # DQS keeps the volume...
    # ...by bulging on the outside of the bend: the skin stands off the bent bones by much more
    # than the radius (LBS far less)
    side = ring >= 0
    r_dqs = distance_to_bones(p_dqs[side], [[0, 0, 0], [0, 1, 0], [-1, 1, 0]]).max()
    r_lbs = distance_to_bones(p_lbs[side], [[0, 0, 0], [0, 1, 0], [-1, 1, 0]]).max()
    assert r_dqs > 1.4 * 0.1
    assert r_dqs > r_lbs + 0.02


def distance_to_bones(points: np.ndarray, polyline) -> np.ndarray:
    """Distance (N,) of points (N, 3) to a polyline of joints (n, 3)."""
    line = np.asarray(polyline, dtype=np.float64)
    out = np.full(len(points), np.inf)
    for a, b in zip(line[:-1], line[1:], strict=True):
        ab = b - a
        t = np.clip((points - a) @ ab / (ab @ ab), 0, 1)
        out = np.minimum(out, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return out


@pytest.mark.parametrize("cls", SKINNERS)
def test_normals_are_unit_and_match_the_skinned_surface(cls):
    positions, normals, faces, ring = cylinder(around=96, along=161)
    skeleton, joints, weights = two_bone_rig(positions, blend=(0.2, 1.8))
    palette = palette_for(skeleton, tf.quat_from_axis_angle([0, 0, 1], np.radians(10)))
    p, n = cls(joints, weights, 2, positions, normals)(palette)
    side = ring >= 0
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=2e-6)
    # finite-difference normals of the skinned grid: central differences around and along
    grid = p[side].reshape(161, 96, 3).astype(np.float64)
    du = np.roll(grid, -1, axis=1) - np.roll(grid, 1, axis=1)
    dv = grid[2:] - grid[:-2]
    fd = np.cross(dv, du[1:-1])
    fd /= np.linalg.norm(fd, axis=2, keepdims=True)

    def worst_degrees(a, mask=Ellipsis):
        cos = np.sum(fd[mask] * a[mask], axis=-1)
        return float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))

    ours = n[side].reshape(161, 96, 3)[1:-1]
    unrotated = normals[side].reshape(161, 96, 3)[1:-1]
    # rigid parts: exact (up to the finite difference); blend region: the skinned normal
    # ignores the weight gradient, a small error for a 10 degree bend spread over 1.6 m
    rigid = (grid[1:-1, :, 1] < 0.15) | (grid[1:-1, :, 1] > 1.9)
    assert worst_degrees(ours, rigid) < 0.1
    assert worst_degrees(ours) < 3.5
    assert worst_degrees(unrotated) > 10.0  # the comparison can tell a wrong normal


@pytest.mark.parametrize("cls", SKINNERS)
def test_preallocated_outputs_and_chunking(cls):
    rng = np.random.default_rng(5)
    positions, normals, joints, weights = random_mesh(rng, 1001, 7, 4)
    palette = random_rigid(rng, 7).astype(np.float32)
    out = (np.empty((1001, 3), np.float32), np.empty((1001, 3), np.float32))
    skinner = cls(joints, weights, 7, positions, normals, chunk_size=7)
    p, n = skinner(palette, out=out)
    assert p is out[0] and n is out[1]
    only = np.empty((1001, 3), np.float32)
    assert skinner.positions(palette, out=only) is only
    np.testing.assert_array_equal(only, p)  # positions only: the same numbers
    np.testing.assert_array_equal(skinner.positions(palette), p)
    p2, n2 = cls(joints, weights, 7, positions, normals)(palette)
    np.testing.assert_allclose(p, p2, atol=1e-6)
    np.testing.assert_allclose(n, n2, atol=1e-6)
    with pytest.raises(RigError, match="out positions"):
        cls(joints, weights, 7, positions, normals)(palette, out=(np.empty((3, 3)), out[1]))


@pytest.mark.parametrize("cls", SKINNERS)
def test_weightless_vertices_stay_at_bind_and_unnormalized_weights_are_normalized(cls):
    rng = np.random.default_rng(6)
    positions, normals, joints, weights = random_mesh(rng, 50, 4, 4)
    weights = weights * 3.0  # rows sum to 3
    weights[7] = 0.0
    palette = random_rigid(rng, 4)
    p, n = cls(joints, weights, 4, positions, normals)(palette)
    np.testing.assert_allclose(p[7], positions[7], atol=1e-6)
    ref = naive_lbs if cls is LinearBlendSkinner else reference_dqs
    keep = np.arange(50) != 7
    ep, _ = ref(palette, joints[keep], weights[keep] / 3.0, positions[keep], normals[keep])
    np.testing.assert_allclose(p[keep], ep, atol=2e-5)


@pytest.mark.parametrize("cls", SKINNERS)
def test_public_sparse_product_fallback_gives_the_same_result(cls, monkeypatch):
    import rig.skinning

    rng = np.random.default_rng(8)
    positions, normals, joints, weights = random_mesh(rng, 300, 6, 4)
    palette = random_rigid(rng, 6)
    fast = cls(joints, weights, 6, positions, normals, chunk_size=128)(palette)
    monkeypatch.setattr(rig.skinning, "_FAST_KERNEL", False)
    slow = cls(joints, weights, 6, positions, normals, chunk_size=128)(palette)
    np.testing.assert_allclose(slow[0], fast[0], atol=5e-6)  # float32 rounding only
    np.testing.assert_allclose(slow[1], fast[1], atol=5e-6)
    assert rig.skinning._check_sparse_kernel()  # this scipy's private kernel is the fast path


@pytest.mark.parametrize("cls", SKINNERS)
def test_bad_input_raises_rig_error(cls):
    positions = np.zeros((2, 3), np.float32)
    joints = np.array([[0, 5], [1, 0]])
    weights = np.array([[0.5, 0.5], [1.0, 0.0]])
    with pytest.raises(RigError, match="uses joint 5"):
        cls(joints, weights, 2, positions, positions)
    with pytest.raises(RigError, match="1 to 8 are supported"):
        cls(np.zeros((2, 9), int), np.ones((2, 9)), 2, positions, positions)
    skinner = cls(np.array([[0], [1]]), np.ones((2, 1)), 2, positions, positions)
    with pytest.raises(RigError, match="palette must be"):
        skinner(np.zeros((3, 4, 4)))
