"""rig.animation: channel sampling (STEP, LINEAR, CUBICSPLINE), clamping, frames."""

from __future__ import annotations

import numpy as np
import pytest

from rig.animation import Animation, Channel
from rig.errors import RigError
from rig.skeleton import Skeleton
from rig.transforms import quat_angle, quat_from_axis_angle


def _skeleton() -> Skeleton:
    return Skeleton.from_world_positions(
        ["a", "b", "c"], [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 2, 0]]
    )


def _rz(angle: float) -> np.ndarray:
    return quat_from_axis_angle([0.0, 0.0, 1.0], angle)


def test_linear_translation_and_clamping() -> None:
    ch = Channel("b", "translation", [1.0, 3.0], [[0, 0, 0], [2, 4, 0]], "LINEAR")
    np.testing.assert_allclose(ch.sample(2.0), [1, 2, 0])
    np.testing.assert_allclose(ch.sample(2.5), [1.5, 3, 0])
    np.testing.assert_allclose(ch.sample(-5.0), [0, 0, 0])  # before the first key
    np.testing.assert_allclose(ch.sample(99.0), [2, 4, 0])  # after the last key


def test_step_holds_until_the_next_key() -> None:
    ch = Channel("b", "scale", [0.0, 1.0, 2.0], [[1, 1, 1], [2, 2, 2], [3, 3, 3]], "STEP")
    got = ch.sample(np.array([-1, 0, 0.5, 0.999, 1.0, 1.7, 2.0, 5.0]))
    np.testing.assert_allclose(got[:, 0], [1, 1, 1, 1, 2, 2, 3, 3])


def test_linear_rotation_takes_the_shortest_path() -> None:
    a = _rz(0.2)
    b = -_rz(0.6)  # the same rotation as _rz(0.6) on the other hemisphere
    ch = Channel("b", "rotation", [0.0, 1.0], [a, b], "LINEAR")
    mid = ch.sample(0.5)
    assert quat_angle(mid, _rz(0.4)) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(mid), 1.0)
    # constant angular speed: a quarter of the way is a quarter of the angle
    assert quat_angle(ch.sample(0.25), _rz(0.3)) < 1e-9


def test_cubicspline_translation_matches_the_hermite_formula() -> None:
    p0, p1 = np.array([0.0, 0, 0]), np.array([1.0, 2, 0])
    b0, a1 = np.array([3.0, 0, 0]), np.array([0.0, -1, 0])  # out-tangent of 0, in-tangent of 1
    values = np.stack([[np.zeros(3), p0, b0], [a1, p1, np.zeros(3)]])
    ch = Channel("b", "translation", [1.0, 3.0], values, "CUBICSPLINE")
    dt = 2.0
    for s in (0.0, 0.3, 0.5, 1.0):
        h = (2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2)
        want = h[0] * p0 + h[1] * dt * b0 + h[2] * p1 + h[3] * dt * a1
        np.testing.assert_allclose(ch.sample(1.0 + s * dt), want, atol=1e-12)
    np.testing.assert_allclose(ch.sample(0.0), p0)  # clamped
    np.testing.assert_allclose(ch.sample(10.0), p1)


def test_cubicspline_rotation_is_normalised() -> None:
    q0, q1 = _rz(0.0), _rz(1.0)
    tangent = np.array([0.0, 0.0, 0.4, 0.0])
    values = np.stack([[tangent, q0, tangent], [tangent, q1, tangent]])
    ch = Channel("b", "rotation", [0.0, 1.0], values, "CUBICSPLINE")
    got = ch.sample(np.linspace(0, 1, 9))
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(got[0], q0, atol=1e-12)
    np.testing.assert_allclose(got[-1], q1, atol=1e-12)


def test_sample_uses_rest_values_without_channels_and_frames_agree() -> None:
    sk = _skeleton()
    anim = Animation(
        "clip",
        (
            Channel("b", "rotation", [0.0, 1.0], [_rz(0.0), _rz(1.0)]),
            Channel(0, "translation", [0.0, 1.0], [[0, 0, 0], [0, 0, 2]]),  # by index
            Channel("not_here", "rotation", [0.0], [_rz(2.0)]),  # ignored on this skeleton
        ),
    )
    assert anim.duration == 1.0
    tr, rot, sc = anim.sample(sk, 0.5)
    np.testing.assert_allclose(tr[0], [0, 0, 1])
    np.testing.assert_allclose(tr[1:], sk.rest_translations[1:])
    np.testing.assert_allclose(rot[2], sk.rest_rotations[2])
    np.testing.assert_allclose(sc, sk.rest_scales)
    times = np.array([0.0, 0.2, 0.5, 0.9, 1.4])
    ftr, frot, fsc = anim.sample_frames(sk, times)
    assert ftr.shape == (5, 3, 3) and frot.shape == (5, 3, 4) and fsc.shape == (5, 3, 3)
    for k, t in enumerate(times):
        one = anim.sample(sk, t)
        np.testing.assert_allclose(ftr[k], one[0])
        np.testing.assert_allclose(frot[k], one[1])


def test_from_frames_reproduces_the_frames_and_keeps_hemispheres() -> None:
    rng = np.random.default_rng(3)
    t_count, j = 12, 3
    angles = np.cumsum(rng.uniform(0.0, 0.3, size=(t_count, j)), axis=0)
    rot = quat_from_axis_angle([0.0, 1.0, 0.0], angles)
    rot[1::2] *= -1.0  # the same rotations with flipped signs every other frame
    tr = np.zeros((t_count, j, 3))
    tr[:, 0, 0] = np.arange(t_count) * 0.1
    anim = Animation.from_frames("take", 10.0, tr, rot, joints=["a", "b", "c"])
    paths = sorted((ch.joint, ch.path) for ch in anim.channels)
    assert ("a", "translation") in paths and ("b", "translation") not in paths
    assert anim.duration == pytest.approx((t_count - 1) / 10.0)
    sk = _skeleton()
    ftr, frot, _ = anim.sample_frames(sk, anim.frame_times(10.0))
    np.testing.assert_allclose(ftr[:, 0], tr[:, 0], atol=1e-12)
    assert np.all(quat_angle(frot, rot) < 1e-9)
    # halfway between frames the rotation is halfway (no long-way flip)
    mid = anim.sample(sk, 0.15)[1][1]
    want = quat_from_axis_angle([0.0, 1.0, 0.0], 0.5 * (angles[1, 1] + angles[2, 1]))
    assert quat_angle(mid, want) < 1e-9


def test_invalid_channels_raise() -> None:
    with pytest.raises(RigError, match="strictly increase"):
        Channel("b", "translation", [0.0, 0.0], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(RigError, match="shape"):
        Channel("b", "rotation", [0.0, 1.0], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(RigError, match="interpolation"):
        Channel("b", "rotation", [0.0], [[0, 0, 0, 1]], "BEZIER")
    with pytest.raises(RigError, match="two channels"):
        Animation("x", (Channel("b", "scale", [0.0], [[1, 1, 1]]),) * 2)
