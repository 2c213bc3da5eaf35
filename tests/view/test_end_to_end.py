"""End to end, the whole live job: the simulated armature (the real firmware under MicroPython,
over a pty) -> the driver -> LivePipeline (calibration, filter, mapping, FK, palette) -> GPU
skinning -> a rendered frame, for a scripted motion whose character pose is known
independently of the mapping code."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rig.formats import default_character
from rig.live import LinkState, LivePipeline, close_device, open_device, sim_module_names
from rig.skeleton import forward_kinematics, skinning_palette
from rig.transforms import dq_from_matrix, quat_from_axis_angle
from rig.view.camera import OrbitCamera
from rig.view.renderer import Renderer
from tests.view.test_renderer import cpu_skin, diagonal, render_mask

ELBOW = 1.2  # rad on the left elbow module
KNEE = 0.9  # rad on the right knee module
MOTION = {
    "modules": {
        "l_elbow": [[0.0, [ELBOW]], [600.0, [ELBOW]]],
        "r_knee": [[0.0, [KNEE]], [600.0, [KNEE]]],
    }
}


def expected_frame(character):
    """The pose the motion must produce, built from the puppet's geometry alone: the default
    character's joint frames are the model axes (identity rest rotations), the left arm's
    elbow axis (module X in a port turned -90 degrees about Z) is world -Y, and the right
    knee axis (module X in a leg port turned 180 degrees about Z) is world -X."""
    sk = character.skeleton
    rotations = np.array(sk.rest_rotations)
    rotations[sk.index("l_forearm")] = quat_from_axis_angle(np.array([0.0, -1.0, 0.0]), ELBOW)
    rotations[sk.index("r_shin")] = quat_from_axis_angle(np.array([-1.0, 0.0, 0.0]), KNEE)
    joint_world = forward_kinematics(sk, rotations)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return joint_world, palette.astype(np.float32), dq_from_matrix(palette).astype(np.float32)


def rest_frame(character):
    sk = character.skeleton
    joint_world = forward_kinematics(sk, sk.rest_rotations)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return joint_world, palette.astype(np.float32), dq_from_matrix(palette).astype(np.float32)


def live_frame_when_settled(character, tolerance_m: float, timeout_s: float = 10.0):
    """Run the live pipeline on the simulated armature until the left hand reaches its
    expected place (the One Euro filter settles in a few tenths of a second)."""
    sk = character.skeleton
    hand = sk.index("l_hand")
    expected_hand = expected_frame(character)[0][hand, :3, 3]
    driver, sim = open_device("mock", motion=MOTION)
    try:
        live = LivePipeline(
            character, driver, module_names=sim_module_names(sim), pins={}, ground=False
        )
        deadline = time.monotonic() + timeout_s
        frame = live.update()
        while time.monotonic() < deadline:
            frame = live.update()
            if (
                frame.sample is not None
                and np.linalg.norm(frame.joint_world[hand, :3, 3] - expected_hand) < tolerance_m
            ):
                break
            time.sleep(0.01)
        state = frame.status.link_state
        return frame.copy(), state
    finally:
        close_device(driver, sim)


@pytest.mark.parametrize("mode", ["lbs", "dqs"])
def test_puppet_pose_reaches_the_gpu_skinned_frame(gl, mode):
    character = default_character()
    expected = expected_frame(character)
    frame, state = live_frame_when_settled(character, tolerance_m=1e-3)
    assert state is LinkState.STREAMING

    renderer = Renderer(gl, character, skinning=mode)
    try:
        # The live palette, skinned on the GPU (read back through transform feedback), puts
        # every vertex where CPU skinning of the independently built pose puts it.
        renderer.upload_palette(frame.palette, frame.palette_dq)
        gpu, _ = renderer.skinned_vertices()
        want = cpu_skin(character, expected[1], mode)
        rest = cpu_skin(character, rest_frame(character)[1], mode)
        size = diagonal(want)
        assert np.abs(want - rest).max() > 0.1 * size, "the motion must move the mesh"
        # 14-bit encoders (0.38 mrad per count) and the filter's last millimetre
        assert np.abs(gpu - want).max() < 2e-3 * size

        # The rendered frame shows that pose: its silhouette matches the expected pose's
        # and differs from the rest pose's.
        camera = OrbitCamera(yaw=0.0, pitch=0.0)
        camera.aspect = 320 / 240
        camera.frame(*character.bounds(), margin=1.3)
        live_frame = (frame.joint_world, frame.palette, frame.palette_dq)
        _, live_mask = render_mask(gl, renderer, camera, live_frame)
        _, want_mask = render_mask(gl, renderer, camera, expected)
        _, rest_mask = render_mask(gl, renderer, camera, rest_frame(character))
        assert live_mask.sum() > 2000, "the character must be visible"
        assert np.logical_xor(live_mask, want_mask).sum() < 0.02 * want_mask.sum()
        assert np.logical_xor(live_mask, rest_mask).sum() > 0.05 * rest_mask.sum()
    finally:
        renderer.release()
