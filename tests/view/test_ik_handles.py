"""IK handles in the viewer: a joint dragged with synthetic mouse events is held at the drag's
target by the live pipeline's pins (two-bone, DLS, FAST) while the puppet drives the other
bones; the pin stays after the release until a right click on it or the U key."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from rig.formats import default_character
from rig.ik import IKHandle
from rig.live import LivePipeline
from rig.view.app import Viewer, ViewOptions
from rig.view.ik_handles import MOUSE_PIN_PREFIX
from rig.view.picking import project_points
from rig.view.sources import RestPoseSource
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import topology_from_assembly

SIZE = (480, 480)
MM = 1e-3


@dataclass
class Scene:
    viewer: Viewer
    live: LivePipeline
    driver: ScriptedDriver
    channels: int


def _pipeline(character, driver, names) -> LivePipeline:
    return LivePipeline(
        character, driver, module_names=names, filter_enabled=False, calibration=False,
        poll_stats=False,
    )  # fmt: skip


@pytest.fixture(scope="module")
def character():
    return default_character()


@pytest.fixture
def scene(gl, character) -> Iterator[Scene]:
    topo, names = topology_from_assembly()
    driver = ScriptedDriver(topo)
    live = _pipeline(character, driver, names)
    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    viewer = Viewer(gl, character, live, ViewOptions(size=SIZE, show_hud=False))
    driver.push(_angles(topo.channel_count, 0.0))
    viewer.draw()
    yield Scene(viewer, live, driver, topo.channel_count)
    viewer.release()
    fbo.release()
    live.close()


def _angles(channels: int, phase: float) -> np.ndarray:
    """A puppet pose: every channel turned a little, by a phase-dependent amount (radians)."""
    return 0.15 * np.sin(np.arange(channels) * 0.7 + phase)


def _joint(viewer: Viewer, name: str) -> np.ndarray:
    assert viewer.frame is not None
    return viewer.frame.joint_world[viewer.character.skeleton.index(name), :3, 3].copy()


def _pixel(viewer: Viewer, point: np.ndarray) -> np.ndarray:
    pixels, w = project_points(viewer.camera.view_projection(), viewer.viewport, point[None])
    assert w[0] > 0
    return pixels[0]


def _drag(viewer: Viewer, joint: str, dx: float, dy: float, shift: bool = False) -> None:
    """Press on `joint`, drag by (dx, dy) pixels in four steps, release; then a frame."""
    x, y = _pixel(viewer, _joint(viewer, joint))
    viewer.mouse_press(x, y, 1, shift)
    for k in range(1, 5):
        viewer.mouse_drag(x + dx * k / 4, y + dy * k / 4, dx / 4, dy / 4, 1, shift)
        viewer.draw()
    viewer.mouse_release(x + dx, y + dy, 1)
    viewer.draw()


def _target(viewer: Viewer, joint: str) -> np.ndarray:
    (handle,) = [h for h in viewer.ik_handles.handles() if h.joint == joint]
    return np.array(handle.target)


@pytest.mark.parametrize("solver", ["two_bone", "dls", "fast"])
def test_a_dragged_hand_reaches_its_target_within_a_millimetre(scene: Scene, solver) -> None:
    viewer = scene.viewer
    while viewer.ik_handles.solver != solver:
        viewer.handle_key("g")
    start = _joint(viewer, "l_hand")
    _drag(viewer, "l_hand", 40.0, -30.0)
    target = _target(viewer, "l_hand")
    assert np.linalg.norm(target - start) > 0.05  # the drag moved it a real distance
    assert np.linalg.norm(_joint(viewer, "l_hand") - target) < 1 * MM
    (handle,) = viewer.ik_handles.handles()
    assert handle.solver == solver
    assert scene.live.pins[MOUSE_PIN_PREFIX + "l_hand"].target is not None


def test_the_target_moves_in_the_view_plane_through_the_joint(scene: Scene) -> None:
    viewer = scene.viewer
    start = _joint(viewer, "r_hand")
    _drag(viewer, "r_hand", -25.0, 20.0)
    target = _target(viewer, "r_hand")
    eye = viewer.camera.eye
    forward = viewer.camera.target - eye
    forward /= np.linalg.norm(forward)
    # the depth along the camera's axis is kept (the plane faces the eye through the joint)
    normal = (eye - start) / np.linalg.norm(eye - start)
    assert abs((target - start) @ normal) < 1e-6
    pixel = _pixel(viewer, target)
    x, y = _pixel(viewer, start)
    assert np.allclose(pixel, [x - 25.0, y + 20.0], atol=0.5)


def test_the_puppet_keeps_driving_the_other_bones(scene: Scene, character) -> None:
    viewer, driver = scene.viewer, scene.driver
    _drag(viewer, "l_hand", 40.0, -30.0)
    # the same samples through a pipeline without mouse pins: the reference pose
    topo, names = topology_from_assembly()
    reference_driver = ScriptedDriver(topo)
    reference = _pipeline(character, reference_driver, names)
    heads = []
    try:
        for phase in (0.5, 1.3):
            angles = _angles(scene.channels, phase)
            driver.push(angles)
            reference_driver.push(angles)
            viewer.draw()
            expected = reference.update().joint_world
            shown = viewer.frame.joint_world
            sk = character.skeleton
            arm = {sk.index(n) for n in ("l_shoulder", "l_upper_arm", "l_forearm", "l_hand")}
            others = [j for j in range(sk.num_joints) if j not in arm]
            assert np.allclose(shown[others], expected[others], atol=1e-9)
            # the puppet moved those bones this frame, and the hand stayed on its pin
            assert np.linalg.norm(_joint(viewer, "l_hand") - _target(viewer, "l_hand")) < MM
            heads.append(shown[sk.index("head")].copy())
        assert not np.allclose(heads[0], heads[1], atol=1e-4)  # the puppet did move the head
    finally:
        reference.close()


def test_a_pin_persists_after_the_release_until_the_clear_key(scene: Scene) -> None:
    viewer, live = scene.viewer, scene.live
    _drag(viewer, "l_hand", 40.0, -30.0)
    _drag(viewer, "head", 10.0, 15.0)
    target = _target(viewer, "l_hand")
    for phase in (0.3, 0.9, 1.7):
        scene.driver.push(_angles(scene.channels, phase))
        viewer.draw()
        assert np.linalg.norm(_joint(viewer, "l_hand") - target) < MM
    names = {MOUSE_PIN_PREFIX + "l_hand", MOUSE_PIN_PREFIX + "head"}
    assert names <= set(live.pins)
    lines = [text for text, _ in viewer.status_lines() if text.startswith("IK ")]
    assert lines and "l_hand" in lines[0] and "head" in lines[0]
    viewer.handle_key("u")
    assert not names & set(live.pins)
    assert viewer.ik_handles.handles() == []
    viewer.draw()
    assert np.linalg.norm(_joint(viewer, "l_hand") - target) > 0.02  # back to the puppet's
    assert "removed" in viewer.message


def test_a_right_click_on_the_marker_removes_that_pin(scene: Scene) -> None:
    viewer, live = scene.viewer, scene.live
    _drag(viewer, "l_hand", 40.0, -30.0)
    _drag(viewer, "r_hand", -30.0, -30.0)
    x, y = _pixel(viewer, _target(viewer, "r_hand"))
    viewer.mouse_press(x, y, 2)
    viewer.mouse_release(x, y, 2)
    assert [h.joint for h in viewer.ik_handles.handles()] == ["l_hand"]
    assert MOUSE_PIN_PREFIX + "r_hand" not in live.pins
    assert MOUSE_PIN_PREFIX + "l_hand" in live.pins
    # a right click away from any marker is the camera's (pan), not the tool's
    viewer.mouse_press(5.0, 5.0, 2)
    assert viewer._active_tool is None


def test_a_press_away_from_the_effectors_orbits_and_shift_picks_any_joint(scene: Scene) -> None:
    viewer = scene.viewer
    x, y = _pixel(viewer, _joint(viewer, "l_forearm"))  # the elbow: not an effector
    viewer.mouse_press(x, y, 1)
    assert viewer._active_tool is None
    viewer.mouse_release(x, y, 1)
    _drag(viewer, "l_forearm", -12.0, -6.0, shift=True)  # toward the shoulder: in reach
    target = _target(viewer, "l_forearm")
    assert np.linalg.norm(_joint(viewer, "l_forearm") - target) < MM


def test_a_foot_pin_takes_over_from_the_floor_pin_and_gives_it_back(scene: Scene) -> None:
    viewer, live = scene.viewer, scene.live
    floor = [n for n, p in live.pins.items() if p.joint == "l_foot" and p.enabled]
    assert floor  # the default pins hold the feet on the floor
    _drag(viewer, "l_foot", 10.0, -40.0)  # lift the foot
    assert all(not live.pins[n].enabled for n in floor)
    assert np.linalg.norm(_joint(viewer, "l_foot") - _target(viewer, "l_foot")) < MM
    viewer.handle_key("u")
    assert all(live.pins[n].enabled for n in floor)


def test_the_solver_key_re_solves_the_existing_pins(scene: Scene) -> None:
    viewer, live = scene.viewer, scene.live
    _drag(viewer, "r_foot", -10.0, -30.0)
    name = MOUSE_PIN_PREFIX + "r_foot"
    assert live.pins[name].solver == "auto" and live.pins[name].chain_length == 2
    viewer.handle_key("g")
    assert viewer.ik_handles.solver == "dls" and live.pins[name].solver == "dls"
    viewer.handle_key("g")
    assert live.pins[name].solver == "fast"
    viewer.draw()
    assert np.linalg.norm(_joint(viewer, "r_foot") - _target(viewer, "r_foot")) < MM
    (handle,) = viewer.ik_handles.handles()
    assert IKHandle.from_dict(handle.as_dict()) == handle
    viewer.handle_key("g")
    assert viewer.ik_handles.solver == "two_bone"


def test_a_source_without_pins_says_so_and_leaves_the_mouse_to_the_camera(gl, character):
    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    viewer = Viewer(gl, character, RestPoseSource(character), ViewOptions(size=SIZE))
    try:
        viewer.draw()
        x, y = _pixel(viewer, _joint(viewer, "l_hand"))
        yaw = viewer.camera.yaw
        viewer.mouse_press(x, y, 1)
        viewer.mouse_drag(x + 20, y, 20, 0, 1)
        viewer.mouse_release(x + 20, y, 1)
        assert "takes no pins" in viewer.message
        assert viewer.camera.yaw != yaw  # the drag orbited
        assert viewer.ik_handles.handles() == []
    finally:
        viewer.release()
        fbo.release()
