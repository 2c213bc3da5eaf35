"""Orbit camera: framing puts the whole character on screen; orbit, pan and zoom move it."""

from __future__ import annotations

import itertools

import numpy as np

from rig.view.camera import OrbitCamera, look_at, perspective


def project(camera: OrbitCamera, points: np.ndarray) -> np.ndarray:
    h = np.c_[points, np.ones(len(points))] @ camera.view_projection().T
    return h[:, :3] / h[:, 3:4]


def box_corners(lower, upper) -> np.ndarray:
    return np.array(
        [
            [(lower, upper)[i][k] for k, i in enumerate(c)]
            for c in itertools.product((0, 1), repeat=3)
        ]
    )


def test_framing_shows_the_whole_box_for_any_aspect():
    lower, upper = np.array([-0.5, 0.0, -0.2]), np.array([0.5, 1.8, 0.3])
    for aspect in (16 / 9, 1.0, 0.5):
        camera = OrbitCamera(yaw=0.7, pitch=0.3)
        camera.aspect = aspect
        camera.frame(lower, upper)
        ndc = project(camera, box_corners(lower, upper))
        assert np.all(np.abs(ndc[:, :2]) < 1.0) and np.all(np.abs(ndc[:, 2]) < 1.0)
        # and not tiny: the box spans a good part of the screen
        assert np.ptp(ndc[:, 1]) > 0.5


def test_orbit_pan_zoom():
    camera = OrbitCamera()
    camera.frame(np.zeros(3), np.ones(3))
    eye, distance, target = camera.eye.copy(), camera.distance, camera.target.copy()
    camera.orbit(100, 0)
    assert not np.allclose(camera.eye, eye) and np.isclose(
        np.linalg.norm(camera.eye - camera.target), distance
    )
    camera.pitch = 0.0
    camera.orbit(0, 10_000)  # clamped short of the pole
    assert camera.pitch < np.pi / 2
    camera.zoom(3)
    assert np.isclose(camera.distance, distance * 0.9**3)
    camera.pan(50, 0, 720)
    assert not np.allclose(camera.target, target)
    # the view-projection bytes follow the camera
    first = camera.view_projection_bytes()
    camera.orbit(5, 0)
    assert camera.view_projection_bytes() != first


def test_look_at_and_perspective_conventions():
    view = look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(view @ [0, 0, 0, 1], [0, 0, -5, 1])  # camera looks down -Z
    proj = perspective(np.radians(90), 1.0, 1.0, 10.0)
    near = proj @ [0, 0, -1, 1]
    far = proj @ [0, 0, -10, 1]
    assert np.isclose(near[2] / near[3], -1.0) and np.isclose(far[2] / far[3], 1.0)
