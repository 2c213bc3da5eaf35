"""The key lane in a real viewer (EGL, offscreen): its ticks are drawn where the keys are, a
drag of a tick moves that key (one undoable edit), a click on the lane moves the playhead, a
right-click deletes a key, the viewer's keys reach the timeline first, and the onion skins
draw without disturbing the skeleton overlay's colours."""

from __future__ import annotations

import numpy as np
import pytest

from rig.animate.edits import SetKeys
from rig.animate.project import AnimationProject
from rig.formats import default_character
from rig.view.app import Viewer, ViewOptions
from rig.view.timeline_keys import KeyTimeline
from rig.view.timeline_overlay import SELECTED, KeyLane

SIZE = (640, 360)


@pytest.fixture(autouse=True)
def _empty_config(cfg):
    return cfg


def test_lane_draws_ticks_and_the_mouse_edits_keys(gl) -> None:
    character = default_character()
    sk = character.skeleton
    project = AnimationProject.new(sk)
    for t, angle in ((0.0, 0.0), (1.0, 0.8), (2.0, 0.2)):
        rot = sk.rest_rotations.copy()
        rot[sk.names.index("l_forearm")] = [np.sin(angle / 2), 0.0, 0.0, np.cos(angle / 2)]
        project.apply(SetKeys.of_pose(t, range(sk.num_joints), rot, sk.rest_translations[0]))
    timeline = KeyTimeline(character, project)  # no puppet: the keys alone
    lane = KeyLane(timeline)
    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    viewer = Viewer(gl, character, timeline, ViewOptions(size=SIZE), playback=timeline)
    viewer.key_timeline = timeline
    viewer.tools.insert(0, lane)
    viewer.overlays.append(lane)
    try:
        viewer.handle_key("up")  # the viewer's keys reach the timeline: nothing before 0 s
        viewer.handle_key("down")  # -> the key at 1 s
        assert timeline.playhead_s == 1.0
        viewer.show_skeleton = True
        colors = viewer.renderer.joint_colors.copy()
        viewer.draw(SIZE)
        np.testing.assert_array_equal(viewer.renderer.joint_colors, colors)  # ghosts restored them
        pixels = np.frombuffer(fbo.read(components=3), np.uint8).reshape(SIZE[1], SIZE[0], 3)[::-1]
        x, y, _, h = lane.lane_rect(viewer)
        row = pixels[int(y + h / 2)]
        x1 = int(round(lane.time_to_x(viewer, 1.0)))
        assert tuple(row[x1]) == tuple(int(c * 255) for c in SELECTED[:3])  # the selected tick
        assert row[int(lane.time_to_x(viewer, 1.5))].max() < 120  # no tick between keys
        # drag the key at 1 s to 1.5 s: one edit, undone by Z
        viewer.mouse_press(lane.time_to_x(viewer, 1.0), y + h / 2, 1)
        viewer.mouse_drag(lane.time_to_x(viewer, 1.5), y + h / 2, 50, 0, 1)
        viewer.mouse_release(lane.time_to_x(viewer, 1.5), y + h / 2, 1)
        assert project.animation.key_times() == (0.0, 1.5, 2.0)
        viewer.handle_key("z")
        assert project.animation.key_times() == (0.0, 1.0, 2.0)
        # a click on the lane away from the ticks moves the playhead; right-click deletes
        viewer.mouse_press(lane.time_to_x(viewer, 0.5), y + h / 2, 1)
        viewer.mouse_release(lane.time_to_x(viewer, 0.5), y + h / 2, 1)
        assert timeline.playhead_s == pytest.approx(0.5)
        viewer.mouse_press(lane.time_to_x(viewer, 2.0), y + h / 2, 2)
        viewer.mouse_release(lane.time_to_x(viewer, 2.0), y + h / 2, 2)
        assert project.animation.key_times() == (0.0, 1.0)
        assert "deleted the key at 2.00 s" in viewer.message
        # a press on the character (off the lane) is not the lane's: the camera orbits
        yaw = viewer.camera.yaw
        viewer.mouse_press(SIZE[0] / 2, SIZE[1] / 3, 1)
        viewer.mouse_drag(SIZE[0] / 2 + 40, SIZE[1] / 3, 40, 0, 1)
        viewer.mouse_release(SIZE[0] / 2 + 40, SIZE[1] / 3, 1)
        assert viewer.camera.yaw != yaw
    finally:
        lane.release_gl()
        viewer.release()
        fbo.release()
