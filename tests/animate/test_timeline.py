"""The key-pose mode's timeline (rig.view.timeline_keys.KeyTimeline) driven by a scripted puppet
(tests.support.fake_driver.ScriptedDriver through the real LivePipeline): hub button events
make keys at the playhead with the average of the 100 ms before the press (the tremor
averaged out), "touched" captures key only the bones that moved, and the timeline's edits
(move, delete, insert, interpolation, jump, undo) act on the project."""

from __future__ import annotations

import numpy as np
import pytest

from device.events import ButtonPressed
from rig.animate.project import AnimationProject
from rig.character import Character
from rig.errors import RigError
from rig.live import LivePipeline
from rig.skeleton import forward_kinematics
from rig.transforms import quat_angle
from rig.view.timeline_keys import KeyTimeline
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import build_skeleton, build_topology

L_ELBOW, RIGHT_MODULE = 0x106, 0x10A
SAMPLE_NS = 10_000_000  # the scripted puppet streams at 100 Hz


@pytest.fixture(autouse=True)
def cfg(tmp_path, monkeypatch):
    monkeypatch.setenv("RIG_CONFIG_DIR", str(tmp_path / "cfg"))


class Puppet:
    """A ScriptedDriver whose elbows the test moves, a pipeline and a timeline on it; each
    `run` pushes samples at 100 Hz and updates the timeline once per sample (a frame)."""

    def __init__(self, scope: str = "body") -> None:
        self.topology, names = build_topology()
        self.driver = ScriptedDriver(self.topology)
        self.character = Character("test", build_skeleton(), [])
        self.pipeline = LivePipeline(
            self.character, self.driver, module_names=names, filter_enabled=False, pins={}
        )
        self.project = AnimationProject.new(self.character.skeleton)
        self.timeline = KeyTimeline(self.character, self.project, self.pipeline, scope=scope)  # type: ignore[arg-type]
        self.angles = np.zeros(self.topology.channel_count)
        self.now_ns = 0
        self.presses = 0

    def channel(self, module_id: int) -> int:
        return next(m for m in self.topology.modules if m.module_id == module_id).channel_offset

    def run(self, seconds: float, elbow: float, tremor: float = 0.0, right: float = 0.0) -> None:
        for i in range(int(round(seconds * 100))):
            self.now_ns += SAMPLE_NS
            self.angles[self.channel(L_ELBOW)] = elbow + (tremor if i % 2 else -tremor)
            self.angles[self.channel(RIGHT_MODULE)] = right
            self.driver.push(self.angles, t_us=self.now_ns // 1000, host_ns=self.now_ns)
            self.timeline.update(self.now_ns)

    def press(self) -> None:
        """The hub's button, received now (its frame reaches the host with the latest sample)."""
        self.presses += 1
        self.driver.put_event(ButtonPressed(0, self.presses, self.now_ns // 1000, self.now_ns))

    def pose_of(self, elbow: float, right: float = 0.0) -> np.ndarray:
        """The pipeline's local rotations (J, 4) for a still puppet (a fresh pipeline)."""
        other = Puppet()
        other.run(0.05, elbow, right=right)
        return other.pipeline.frame.local_rotations.copy()


def test_button_presses_make_keys_of_the_averaged_pose() -> None:
    p = Puppet()
    sk = p.character.skeleton
    elbow = sk.names.index("l_forearm")
    p.run(1.0, 0.5, tremor=0.05)  # a trembling hand holds the elbow at 0.5 rad
    p.press()
    p.run(0.2, 0.5, tremor=0.05)  # the press is handled at the next frame
    p.run(1.0, 1.2, tremor=0.05)
    p.press()
    p.run(0.05, 1.2, tremor=0.05)
    anim = p.project.animation
    assert anim.key_times() == (0.0, 1.0)  # at the playhead, which moves on 1 s per capture
    assert all(len(track) == 2 for track in anim.tracks)  # every bone keyed
    assert p.timeline.playhead_s == 2.0
    keyed = np.array([k.rotation for k in anim.tracks[elbow]])
    for key, angle in zip(keyed, (0.5, 1.2), strict=True):
        still = p.pose_of(angle)[elbow]
        trembling = p.pose_of(angle + 0.05)[elbow]
        assert quat_angle(key, still) < 1e-6  # the tremor averaged out of the key
        assert quat_angle(trembling, still) > 0.04
    assert len(p.timeline.capture_latencies_ns) == 2


def test_touched_scope_keys_only_the_bones_moved() -> None:
    p = Puppet(scope="touched")
    sk = p.character.skeleton
    p.run(0.5, 0.3)
    p.press()
    p.run(0.3, 0.3)
    p.run(0.5, 0.3, right=0.8)  # only the right elbow moves
    p.press()
    p.run(0.1, 0.3, right=0.8)
    anim = p.project.animation
    second = set(anim.bones_keyed_at(1.0))
    moved = np.flatnonzero(quat_angle(p.pose_of(0.3, right=0.8), p.pose_of(0.3)) > 1e-6)
    assert len(moved) == 1  # the bone the right module drives
    assert second == {int(moved[0]), anim.root}  # the root keeps its place keyed
    assert len(anim.bones_keyed_at(0.0)) == sk.num_joints
    p.press()  # nothing moved since: no key, a message says why
    p.run(0.1, 0.3, right=0.8)
    assert p.project.animation is anim
    assert any("no bone moved" in m for m in p.timeline.messages)


def test_timeline_edits_and_playback() -> None:
    p = Puppet()
    for angle in (0.2, 1.0, 0.4):
        p.run(0.3, angle)
        p.press()
        p.run(0.05, angle)
    tl = p.timeline
    assert p.project.animation.key_times() == (0.0, 1.0, 2.0)
    tl.jump(-1)
    assert (tl.playhead_s, tl.live_view) == (2.0, False)  # on a key, showing the animation
    tl.cycle_interpolation()  # cubic -> step
    assert {k.interpolation for t in p.project.animation.tracks for k in t if k.time == 2.0} == {
        "step"
    }
    tl.nudge_key(3)
    assert p.project.animation.key_times() == (0.0, 1.0, 2.1)
    tl.seek(1.5)
    tl.insert_key()
    assert p.project.animation.key_times() == (0.0, 1.0, 1.5, 2.1)
    with pytest.raises(RigError, match="no key at the playhead"):
        tl.seek(0.7)
        tl.delete_key()
    tl.jump(1)  # 0.7 -> the key at 1.0
    tl.jump(1)  # -> the inserted one
    tl.delete_key()
    assert p.project.animation.key_times() == (0.0, 1.0, 2.1)
    tl.undo()
    tl.undo()
    assert p.project.animation.key_times() == (0.0, 1.0, 2.1)  # the insert undone too
    tl.redo()
    assert p.project.animation.key_times() == (0.0, 1.0, 1.5, 2.1)
    # playing loops over the keys and shows the animation; V goes back to the puppet
    tl.resume()
    p.run(0.5, 0.4)
    assert tl.playing and not tl.live_view and 0.0 < tl.playhead_s <= 2.1
    frame = tl.update(p.now_ns)
    rotations, _ = tl.pose_at(tl.playhead_s)
    assert np.allclose(
        frame.joint_world,
        forward_kinematics(p.character.skeleton, rotations, tl.pose_at(tl.playhead_s)[1]),
    )
    tl.toggle_view()
    assert tl.live_view and not tl.playing
    assert tl.update(p.now_ns) is p.pipeline.frame


def test_without_a_puppet_a_capture_says_so() -> None:
    character = Character("test", build_skeleton(), [])
    tl = KeyTimeline(character, AnimationProject.new(character.skeleton))
    tl.request_capture()
    assert "no puppet is connected" in tl.messages[-1]
    assert tl.update().joint_world.shape == (character.skeleton.num_joints, 4, 4)


def test_the_window_ends_where_the_press_began() -> None:
    p = Puppet()
    elbow = p.character.skeleton.names.index("l_forearm")
    p.run(1.0, 0.5)
    edge_ns = p.now_ns  # the contact closes here; the hand then jerks the puppet
    p.run(0.03, 1.1)  # during the bounce and the firmware's debounce
    p.presses += 1
    p.driver.put_event(ButtonPressed(0, p.presses, edge_ns // 1000, p.now_ns))
    p.run(0.05, 1.1)
    (key,) = p.project.animation.tracks[elbow]
    assert quat_angle(np.array(key.rotation), p.pose_of(0.5)[elbow]) < 1e-6
