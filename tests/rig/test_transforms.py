"""Property tests of rig.transforms against plain matrix arithmetic (and scipy as an oracle)."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from rig import transforms as tf

# CI runs the same examples every time (derandomize); local runs explore new ones
settings.register_profile(
    "rig",
    max_examples=int(os.environ.get("RIG_HYPOTHESIS_EXAMPLES", "60")),
    deadline=None,
    derandomize=bool(os.environ.get("CI")),
)
settings.load_profile("rig")

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


def _unit_quat(raw: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(raw)
    if n < 1e-3:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return raw / n


quats = arrays(np.float64, 4, elements=st.floats(-1, 1)).map(_unit_quat)
vec3 = arrays(np.float64, 3, elements=finite)
angles3 = arrays(np.float64, 3, elements=st.floats(-3.0, 3.0))


def same_rotation(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> bool:
    return bool(np.all(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1.0) < atol))


def elementary(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


# ----------------------------------------------------------------------------- quaternions


@given(quats, quats)
def test_product_matches_matrix_product(a, b):
    m = tf.quat_to_matrix(tf.quat_mul(a, b))
    np.testing.assert_allclose(m, tf.quat_to_matrix(a) @ tf.quat_to_matrix(b), atol=1e-12)


@given(quats, vec3)
def test_rotate_matches_matrix(q, v):
    np.testing.assert_allclose(tf.quat_rotate(q, v), tf.quat_to_matrix(q) @ v, atol=1e-10)


@given(quats)
def test_matrix_round_trip(q):
    m = tf.quat_to_matrix(q)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)
    back = tf.quat_from_matrix(m)
    assert back[3] >= 0
    assert same_rotation(back, q)


def test_from_matrix_half_turns_and_batch():
    # 180 degree rotations are where a trace-only method fails
    qs = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0.6, 0.8, 0, 0]], dtype=float)
    back = tf.quat_from_matrix(tf.quat_to_matrix(qs))
    assert back.shape == (4, 4)
    assert same_rotation(back, qs, atol=1e-12)
    four = np.broadcast_to(np.eye(4), (2, 3, 4, 4))
    assert tf.quat_from_matrix(four).shape == (2, 3, 4)


@given(quats)
def test_conjugate_inverse_norm(q):
    np.testing.assert_allclose(tf.quat_mul(q, tf.quat_inverse(q)), [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(tf.quat_conjugate(q), tf.quat_inverse(q), atol=1e-12)
    scaled = 3.0 * q
    assert tf.quat_norm(scaled) == pytest.approx(3.0)
    np.testing.assert_allclose(
        tf.quat_mul(scaled, tf.quat_inverse(scaled)), [0, 0, 0, 1], atol=1e-12
    )
    np.testing.assert_allclose(tf.quat_normalize(scaled), q, atol=1e-12)


def test_normalize_zero_gives_identity_and_identity_shape():
    np.testing.assert_array_equal(tf.quat_normalize(np.zeros((2, 4))), tf.quat_identity(2))
    assert tf.quat_identity((3, 5)).shape == (3, 5, 4)


@given(vec3, st.floats(-6.0, 6.0))
def test_axis_angle_round_trip(axis, angle):
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 1.0, 0.0])
    q = tf.quat_from_axis_angle(axis, angle)
    unit = axis / np.linalg.norm(axis)
    # Rodrigues' formula as the matrix reference
    k = np.array([[0, -unit[2], unit[1]], [unit[2], 0, -unit[0]], [-unit[1], unit[0], 0]])
    rodrigues = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    np.testing.assert_allclose(tf.quat_to_matrix(q), rodrigues, atol=1e-10)
    ax, ang = tf.quat_to_axis_angle(q)
    assert 0.0 <= ang <= np.pi + 1e-12
    assert same_rotation(tf.quat_from_axis_angle(ax, ang), q)


@given(quats)
def test_log_exp_and_rotation_vector(q):
    np.testing.assert_allclose(tf.quat_exp(tf.quat_log(q)), q, atol=1e-10)
    rv = tf.quat_to_rotation_vector(q)
    assert np.linalg.norm(rv) <= np.pi + 1e-9
    np.testing.assert_allclose(
        tf.quat_to_matrix(tf.quat_from_rotation_vector(rv)),
        Rotation.from_rotvec(rv).as_matrix(),
        atol=1e-10,
    )


@pytest.mark.parametrize(
    "q",
    [
        [5e-324, 5e-324, 5e-324, -1.0],  # subnormal axis, half turn: |v| rounds badly
        [5e-324, 5e-324, 5e-324, 1.0],
        [1e-160, -3e-161, 2e-160, 1.0],  # squares underflow
        [1.0, 0.0, 0.0, 1e-310],  # a half turn with a subnormal w: v / w would overflow
        [0.6, 0.0, 0.8, 1e-300],
        [0.0, 0.0, 0.0, -1.0],
    ],
)
def test_log_of_extreme_quaternions_is_exact_and_silent(q):
    q = np.array(q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow / invalid-value warnings
        log = tf.quat_log(q)
        back = tf.quat_exp(log)
    assert np.all(np.isfinite(log))

    def norm(v: np.ndarray) -> float:  # without underflow of the squares
        big = np.abs(v).max()
        return float(big * np.linalg.norm(v / big)) if big > 0 else 0.0

    # |log| is the half angle atan2(|v|, w), even where |v| is tiny
    assert norm(log) == pytest.approx(np.arctan2(norm(q[:3]), q[3]), rel=1e-12)
    assert same_rotation(back, q, atol=1e-12)
    np.testing.assert_allclose(back, q, atol=1e-12)


def test_log_exp_tiny_rotation():
    q = tf.quat_from_axis_angle([0.0, 0.0, 1.0], 1e-12)
    np.testing.assert_allclose(tf.quat_log(q), [0, 0, 0.5e-12], rtol=1e-9, atol=0)
    np.testing.assert_allclose(tf.quat_exp(np.zeros(3)), [0, 0, 0, 1])


@pytest.mark.parametrize("order", tf.EULER_ORDERS)
def test_euler_order_is_application_order(order):
    a = np.array([0.3, -0.7, 1.1])
    expected = elementary(order[2], a[2]) @ elementary(order[1], a[1]) @ elementary(order[0], a[0])
    np.testing.assert_allclose(
        tf.quat_to_matrix(tf.quat_from_euler(a, order)), expected, atol=1e-12
    )
    # the same as scipy's extrinsic (lower case) convention
    np.testing.assert_allclose(
        expected, Rotation.from_euler(order.lower(), a).as_matrix(), atol=1e-12
    )


@pytest.mark.parametrize("order", tf.EULER_ORDERS)
@given(q=quats)
def test_euler_round_trip_every_order(order, q):
    e = tf.quat_to_euler(q, order)
    assert np.all(np.abs(e) <= np.pi + 1e-12)
    assert same_rotation(tf.quat_from_euler(e, order), q, atol=1e-9)
    # intrinsic = reversed order and angles
    ei = tf.quat_to_euler(q, order, intrinsic=True)
    assert same_rotation(tf.quat_from_euler(ei, order, intrinsic=True), q, atol=1e-9)
    np.testing.assert_allclose(
        tf.quat_from_euler(ei, order, intrinsic=True),
        tf.quat_from_euler(ei[::-1], order[::-1]),
        atol=1e-12,
    )


@pytest.mark.parametrize("order", ["XYZ", "ZXY", "XYX", "ZYZ"])
def test_euler_gimbal_lock_still_round_trips(order):
    mid = np.pi / 2 if order[0] != order[2] else 0.0
    for a in ([0.4, mid, 0.0], [0.4, mid, -0.9], [0.0, -mid, 0.3]):
        q = tf.quat_from_euler(np.array(a), order)
        assert same_rotation(tf.quat_from_euler(tf.quat_to_euler(q, order), order), q, atol=1e-8)


def test_bvh_channel_order_documented_mapping():
    # BVH "Zrotation Xrotation Yrotation" with values (z, x, y): R = Rz Rx Ry
    z, x, y = 0.2, -0.5, 0.9
    expected = elementary("Z", z) @ elementary("X", x) @ elementary("Y", y)
    q = tf.quat_from_euler(np.array([z, x, y]), "ZXY", intrinsic=True)
    np.testing.assert_allclose(tf.quat_to_matrix(q), expected, atol=1e-12)


def test_euler_bad_order_raises():
    with pytest.raises(ValueError, match="Euler order"):
        tf.quat_from_euler(np.zeros(3), "XXY")
    with pytest.raises(ValueError, match="Euler order"):
        tf.quat_to_euler(tf.quat_identity(), "AB")


@given(quats, quats)
def test_slerp_endpoints_and_constant_speed(a, b):
    np.testing.assert_allclose(tf.quat_slerp(a, b, 0.0), a, atol=1e-9)
    assert same_rotation(tf.quat_slerp(a, b, 1.0), b)
    ts = np.linspace(0, 1, 9)
    path = tf.quat_slerp(a, b, ts)
    steps = tf.quat_angle(path[:-1], path[1:])
    total = tf.quat_angle(a, b)
    np.testing.assert_allclose(steps, total / 8, atol=1e-7)
    # shortest path: never more than half a turn in total
    assert total <= np.pi + 1e-9


def test_slerp_takes_shortest_path_and_nlerp_normalized():
    a = tf.quat_identity()
    b = -tf.quat_from_axis_angle([0, 1, 0], 0.5)  # same rotation as +, other hemisphere
    mid = tf.quat_slerp(a, b, 0.5)
    assert tf.quat_angle(mid) == pytest.approx(0.25)
    n = tf.quat_nlerp(a, b, 0.5)
    assert tf.quat_norm(n) == pytest.approx(1.0)
    assert tf.quat_angle(n) == pytest.approx(0.25, abs=1e-3)


@given(vec3, vec3)
def test_between_takes_u_to_v(u, v):
    if np.linalg.norm(u) < 1e-3 or np.linalg.norm(v) < 1e-3:
        return
    q = tf.quat_between(u, v)
    np.testing.assert_allclose(
        tf.quat_rotate(q, u / np.linalg.norm(u)), v / np.linalg.norm(v), atol=1e-7
    )


def test_between_opposite_and_parallel():
    u = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.4, 0.5]])
    q = tf.quat_between(u, -u)
    np.testing.assert_allclose(tf.quat_rotate(q, u), -u, atol=1e-12)
    np.testing.assert_allclose(tf.quat_between(u, 2 * u), tf.quat_identity(3), atol=1e-12)


def test_float32_stays_float32_and_lists_become_float64():
    q32 = np.array([0, 0, 0, 1], dtype=np.float32)
    assert tf.quat_mul(q32, q32).dtype == np.float32
    assert tf.quat_to_matrix(q32).dtype == np.float32
    assert tf.quat_mul([0, 0, 0, 1], [0, 0, 0, 1]).dtype == np.float64


# ----------------------------------------------------------------------------- matrices


@given(vec3, quats, arrays(np.float64, 3, elements=st.floats(0.1, 4.0)))
def test_trs_round_trip(t, q, s):
    m = tf.trs_to_matrix(t, q, s)
    expected = np.eye(4)
    expected[:3, :3] = tf.quat_to_matrix(q) @ np.diag(s)
    expected[:3, 3] = t
    np.testing.assert_allclose(m, expected, atol=1e-12)
    t2, q2, s2 = tf.matrix_to_trs(m)
    np.testing.assert_allclose(t2, t, atol=1e-12)
    np.testing.assert_allclose(s2, s, atol=1e-9)
    assert same_rotation(q2, q, atol=1e-9)


def test_matrix_to_trs_mirror_gets_negative_scale():
    m = tf.trs_to_matrix(np.zeros(3), tf.quat_identity(), np.array([-2.0, 1.0, 1.0]))
    t, q, s = tf.matrix_to_trs(m)
    np.testing.assert_allclose(tf.trs_to_matrix(t, q, s), m, atol=1e-12)
    assert s[0] < 0


@given(vec3, quats, vec3)
def test_transform_points_and_invert_rigid(t, q, p):
    m = tf.trs_to_matrix(t, q)
    np.testing.assert_allclose(tf.transform_points(m, p), (m @ np.append(p, 1.0))[:3], atol=1e-9)
    np.testing.assert_allclose(tf.invert_rigid(m), np.linalg.inv(m), atol=1e-9)


def test_transform_points_broadcasts():
    rng = np.random.default_rng(0)
    m = tf.trs_to_matrix(rng.normal(size=(5, 3)), tf.quat_normalize(rng.normal(size=(5, 4))))
    p = rng.normal(size=(5, 3))
    out = tf.transform_points(m, p)
    assert out.shape == (5, 3)
    for i in range(5):
        np.testing.assert_allclose(out[i], m[i, :3, :3] @ p[i] + m[i, :3, 3])
    many = tf.transform_points(m[0], rng.normal(size=(7, 3)))
    assert many.shape == (7, 3)


# ----------------------------------------------------------------------------- dual quaternions


def _dq(q, t):
    return tf.dq_from_rotation_translation(q, t)


@given(quats, vec3, vec3)
def test_dq_transform_matches_matrix(q, t, p):
    dq = _dq(q, t)
    m = tf.trs_to_matrix(t, q)
    np.testing.assert_allclose(tf.dq_transform_points(dq, p), tf.transform_points(m, p), atol=1e-9)
    np.testing.assert_allclose(tf.dq_to_matrix(dq), m, atol=1e-9)
    np.testing.assert_allclose(tf.dq_to_matrix(tf.dq_from_matrix(m)), m, atol=1e-9)
    q2, t2 = tf.dq_to_rotation_translation(dq)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    assert same_rotation(q2, q)


@given(quats, vec3, quats, vec3)
def test_dq_product_matches_matrix_product(qa, ta, qb, tb):
    a, b = _dq(qa, ta), _dq(qb, tb)
    np.testing.assert_allclose(
        tf.dq_to_matrix(tf.dq_mul(a, b)),
        tf.trs_to_matrix(ta, qa) @ tf.trs_to_matrix(tb, qb),
        atol=1e-8,
    )


@given(quats, vec3, vec3)
def test_dq_conjugates_and_inverse(q, t, p):
    dq = _dq(q, t)
    identity = tf.dq_identity()
    np.testing.assert_allclose(tf.dq_mul(dq, tf.dq_conjugate_quat(dq)), identity, atol=1e-9)
    np.testing.assert_allclose(tf.dq_mul(dq, tf.dq_inverse(dq)), identity, atol=1e-9)
    np.testing.assert_allclose(tf.dq_inverse(dq), tf.dq_conjugate_quat(dq), atol=1e-9)
    # each conjugate is an involution; both = the composition of the two
    for conj in (tf.dq_conjugate_quat, tf.dq_conjugate_dual, tf.dq_conjugate_both):
        np.testing.assert_allclose(conj(conj(dq)), dq, atol=1e-15)
    np.testing.assert_allclose(
        tf.dq_conjugate_both(dq), tf.dq_conjugate_dual(tf.dq_conjugate_quat(dq)), atol=1e-15
    )
    # the classic point transform: (1 + e p) -> dq (1 + e p) conj_both(dq)
    point = np.concatenate([[0, 0, 0, 1], p, [0]])
    moved = tf.dq_mul(tf.dq_mul(dq, point), tf.dq_conjugate_both(dq))
    np.testing.assert_allclose(
        moved[4:7], tf.transform_points(tf.trs_to_matrix(t, q), p), atol=1e-8
    )
    # unit dual quaternion: norm (1, 0)
    rn, dn = tf.dq_norm(dq)
    assert rn == pytest.approx(1.0) and dn == pytest.approx(0.0, abs=1e-9)


def test_dq_normalize_and_general_inverse():
    rng = np.random.default_rng(3)
    dq = _dq(tf.quat_normalize(rng.normal(size=(6, 4))), rng.normal(size=(6, 3)))
    messy = dq * 2.5 + np.concatenate([np.zeros((6, 4)), 0.1 * dq[:, :4]], axis=1)
    rn, dn = tf.dq_norm(messy)
    assert np.all(rn > 2) and np.all(np.abs(dn) > 0)
    fixed = tf.dq_normalize(messy)
    rn, dn = tf.dq_norm(fixed)
    np.testing.assert_allclose(rn, 1.0)
    np.testing.assert_allclose(dn, 0.0, atol=1e-12)
    np.testing.assert_allclose(
        tf.dq_mul(messy, tf.dq_inverse(messy)), tf.dq_identity(6), atol=1e-12
    )


@given(quats, vec3)
def test_screw_round_trip(q, t):
    # near a pure translation the screw axis is ill-conditioned (moment ~ t / angle): that case
    # has its own test below
    assume(np.linalg.norm(q[:3]) > 1e-6)
    dq = _dq(q, t)
    axis, angle, pitch, moment = tf.dq_to_screw(dq)
    assert np.linalg.norm(axis) == pytest.approx(1.0)
    # Plucker coordinates: l . m = 0, to the precision of m (computed with a 1 / sin(angle/2))
    sin_half = np.linalg.norm(q[:3])
    assert abs(np.dot(axis, moment)) < 1e-12 * (1.0 + np.linalg.norm(moment)) + 1e-14 / sin_half
    np.testing.assert_allclose(tf.dq_from_screw(axis, angle, pitch, moment), dq, atol=1e-8)
    # Chasles: the translation along the axis is the pitch
    assert np.dot(t, axis) == pytest.approx(pitch, abs=1e-8)


def test_screw_of_pure_translation_and_identity():
    axis, angle, pitch, moment = tf.dq_to_screw(_dq(tf.quat_identity(), [0.0, 0.0, 2.0]))
    np.testing.assert_allclose(axis, [0, 0, 1])
    assert angle == 0 and pitch == pytest.approx(2.0)
    np.testing.assert_allclose(moment, 0)
    axis, angle, pitch, moment = tf.dq_to_screw(tf.dq_identity())
    assert angle == 0 and pitch == 0
    np.testing.assert_allclose(tf.dq_from_screw(axis, angle, pitch, moment), tf.dq_identity())


@given(quats, vec3, quats, vec3)
def test_sclerp_endpoints_and_midpoint(qa, ta, qb, tb):
    a, b = _dq(qa, ta), _dq(qb, tb)
    np.testing.assert_allclose(
        tf.dq_to_matrix(tf.dq_sclerp(a, b, 0.0)), tf.dq_to_matrix(a), atol=1e-7
    )
    np.testing.assert_allclose(
        tf.dq_to_matrix(tf.dq_sclerp(a, b, 1.0)), tf.dq_to_matrix(b), atol=1e-7
    )
    mid = tf.dq_sclerp(a, b, 0.5)
    # the midpoint applied twice from a reaches b: mid = a h, b = a h h
    h = tf.dq_mul(tf.dq_conjugate_quat(a), mid)
    np.testing.assert_allclose(tf.dq_to_matrix(tf.dq_mul(mid, h)), tf.dq_to_matrix(b), atol=1e-6)
    # shortest path: the rotation half-way is half the (shortest) angle
    half = tf.quat_angle(a[:4], mid[:4])
    assert half == pytest.approx(tf.quat_angle(a[:4], b[:4]) / 2, abs=1e-7)


def test_sclerp_pure_translation_and_antipodal_input():
    a = tf.dq_identity()
    b = _dq(tf.quat_identity(), [2.0, 0.0, 0.0])
    np.testing.assert_allclose(
        tf.dq_to_matrix(tf.dq_sclerp(a, b, 0.25))[:3, 3], [0.5, 0, 0], atol=1e-12
    )
    c = _dq(tf.quat_from_axis_angle([0, 1, 0], 0.4), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(tf.dq_sclerp(a, -c, 0.5), tf.dq_sclerp(a, c, 0.5), atol=1e-12)


@given(quats, vec3)
def test_blend_of_one_is_itself(q, t):
    dq = _dq(q, t)
    np.testing.assert_allclose(tf.dq_blend(dq[None], np.ones(1)), tf.dq_normalize(dq), atol=1e-12)
    # and one of several, with the others at weight 0
    other = _dq(tf.quat_from_axis_angle([1, 0, 0], 2.0), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(
        tf.dq_blend(np.stack([dq, other]), np.array([1.0, 0.0])), tf.dq_normalize(dq), atol=1e-12
    )


@given(quats, vec3, quats, vec3, st.floats(0.0, 1.0))
def test_blend_antipodal_equivalence(qa, ta, qb, tb, w):
    # exactly half a turn apart (qa . qb = 0) both blending directions are equally short:
    # no hemisphere to pick, so the property does not apply there
    assume(abs(np.dot(qa, qb)) > 1e-3)
    a, b = _dq(qa, ta), _dq(qb, tb)
    weights = np.array([1.0 - w, w])
    ref = tf.dq_blend(np.stack([a, b]), weights)
    # q and -q are the same transform: blending must not care
    flipped = tf.dq_blend(np.stack([a, -b]), weights)
    np.testing.assert_allclose(tf.dq_to_matrix(flipped), tf.dq_to_matrix(ref), atol=1e-9)
    flipped_pivot = tf.dq_blend(np.stack([-a, b]), weights)
    np.testing.assert_allclose(tf.dq_to_matrix(flipped_pivot), tf.dq_to_matrix(ref), atol=1e-9)


def test_blend_batched_and_midway():
    a = tf.dq_identity()
    b = _dq(tf.quat_from_axis_angle([0, 0, 1], np.pi / 2), [0.0, 0.0, 0.0])
    dqs = np.broadcast_to(np.stack([a, b]), (3, 2, 8))
    out = tf.dq_blend(dqs, np.array([[0.5, 0.5]] * 3))
    assert out.shape == (3, 8)
    np.testing.assert_allclose(tf.quat_angle(out[:, :4]), np.pi / 4, atol=1e-12)
    np.testing.assert_allclose(tf.dq_blend(dqs, np.zeros((3, 2))), tf.dq_identity(3))


@pytest.mark.parametrize("tiny", [0.0, 1e-12, 1e-9, 1e-7, 1e-5])
def test_sclerp_and_pow_near_pure_translation(tiny):
    rot = tf.quat_from_axis_angle([0.0, 0.0, 1.0], tiny)
    b = _dq(rot, [1.0, 1.0, 1.0])
    for t in (0.25, 0.5, 1.0):
        m = tf.dq_to_matrix(tf.dq_sclerp(tf.dq_identity(), b, t))
        np.testing.assert_allclose(m[:3, 3], [t, t, t], atol=1e-5)
        assert tf.quat_angle(tf.quat_from_matrix(m)) == pytest.approx(t * tiny, abs=1e-12)
        np.testing.assert_allclose(tf.dq_to_matrix(tf.dq_pow(b, t)), m, atol=1e-9)
    np.testing.assert_allclose(tf.dq_to_matrix(tf.dq_pow(b, 1.0)), tf.dq_to_matrix(b), atol=1e-9)
