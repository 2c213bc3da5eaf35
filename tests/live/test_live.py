"""LivePipeline with a scripted driver (tests/live/fake_driver.py, which hands every sample to
the pipeline's listener as the real driver does): poses, topology changes, unplug, stalls, pins."""

from __future__ import annotations

import numpy as np
import pytest

from device.events import Disconnected, Reconnected
from rig.calibration import Calibration
from rig.character import Character
from rig.live import FLOOR, LinkState, LivePipeline, Pin
from rig.skeleton import forward_kinematics
from rig.transforms import dq_to_matrix
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import HUMANOID, IDENT, K, build_skeleton, build_topology, port


def channel(topo, module_id, axis=0):
    m = next(m for m in topo.modules if m.module_id == module_id)
    return m.channel_offset + axis


@pytest.fixture
def character():
    return Character("test", build_skeleton(), [])


@pytest.fixture(autouse=True)
def cfg(tmp_path, monkeypatch):
    monkeypatch.setenv("RIG_CONFIG_DIR", str(tmp_path / "cfg"))


def pos(frame, skeleton, name):
    return frame.joint_world[skeleton.index(name), :3, 3]


def test_no_driver_gives_the_rest_pose(character):
    live = LivePipeline(character)
    f = live.update()
    assert f.status.state == "no device" and not f.status.connected
    assert f.status.link_state is LinkState.NO_DEVICE
    assert np.allclose(f.palette, np.eye(4), atol=1e-6)
    assert f.palette.dtype == np.float32 and f.palette_dq.dtype == np.float32
    assert f.palette_dq.shape == (character.skeleton.num_joints, 8)


def test_driver_without_samples_does_not_block(character):
    live = LivePipeline(character, ScriptedDriver(None))
    for _ in range(3):
        f = live.update()
    assert f.status.state == "connecting" and f.sample is None
    assert f.status.link_state is LinkState.CONNECTING
    assert np.allclose(f.palette, np.eye(4), atol=1e-6)


def test_streaming_pose_palette_and_status(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x106)] = np.pi / 2  # left elbow
    drv.push(angles)
    f = live.update()
    sk = character.skeleton
    assert f.new_sample and f.status.state == "streaming"
    assert f.status.link_state is LinkState.STREAMING
    assert np.allclose(pos(f, sk, "l_hand"), [0.46, 1.5, 0.26])
    assert np.allclose(f.palette, f.joint_world @ sk.inverse_bind, atol=1e-6)
    assert np.allclose(dq_to_matrix(f.palette_dq.astype(np.float64)), f.palette, atol=1e-5)
    st = f.status
    assert (st.device_rate_hz, st.dropped, st.crc_errors) == (1000.0, 3, 1)
    assert (st.latency_p50_ms, st.latency_p99_ms) == (2.0, 5.0)
    assert st.num_modules == 17 and st.topology_generation == 1
    assert np.array_equal(f.raw_angles, angles)
    again = live.update()  # the same sample: nothing new, same pose
    assert not again.new_sample and np.allclose(pos(again, sk, "l_hand"), [0.46, 1.5, 0.26])


def test_samples_of_another_generation_are_ignored(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    drv.push(np.zeros(topo.channel_count))
    live.update()
    drv.deliver(drv.make_sample(np.full(topo.channel_count, 0.5), generation=7))
    f = live.update()
    assert not f.new_sample
    assert np.allclose(f.local_rotations, character.skeleton.rest_rotations)


def test_unplug_holds_the_part_and_replug_resumes(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x106)] = np.pi / 2
    drv.push(angles)
    held_hand = pos(live.update(), sk, "l_hand").copy()
    # the left arm is unplugged: a new topology without it; the device keeps streaming
    small = [s for s in HUMANOID if s[0] not in ("l_shoulder", "l_elbow", "l_wrist")]
    topo2, _ = build_topology(small, generation=2)
    drv.topology = topo2
    live.update()  # the frame loop takes the new topology (its samples follow)
    a2 = np.zeros(topo2.channel_count)
    a2[channel(topo2, 0x109)] = np.pi / 2  # the right elbow bends now
    drv.push(a2)
    f = live.update()
    # (the clavicle l_shoulder has no device module: it was at rest, not held)
    assert f.status.state == "streaming - holding last pose for 3 bones"
    assert f.status.link_state is LinkState.HOLDING
    assert set(f.status.held_bones) == {"l_upper_arm", "l_forearm", "l_hand"}
    assert np.allclose(pos(f, sk, "l_hand"), held_hand)
    assert np.allclose(pos(f, sk, "r_hand"), [-0.46, 1.5, 0.26])
    assert f.status.num_modules == 14
    # plugged back in: the arm follows the device again
    topo3, _ = build_topology(generation=3)
    drv.topology = topo3
    live.update()  # the frame loop takes the new topology (its samples follow)
    drv.push(np.zeros(topo3.channel_count))
    f = live.update()
    assert f.status.state == "streaming" and f.status.held_bones == ()
    assert f.status.link_state is LinkState.STREAMING
    assert np.allclose(pos(f, sk, "l_hand"), [0.72, 1.5, 0.0])


def test_unplugging_part_of_a_limb_holds_the_bones_it_drove(character):
    """Unplugging the left elbow (with the wrist below it) leaves the shoulder module on the
    arm: it keeps driving the upper arm only, and forearm and hand are held at their last
    pose instead of being re-registered onto the shortened arm."""
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x106)] = np.pi / 2  # elbow bent
    drv.push(angles)
    f = live.update()
    held_hand = pos(f, sk, "l_hand").copy()
    held_forearm = f.local_rotations[sk.index("l_forearm")].copy()
    small = [s for s in HUMANOID if s[0] not in ("l_elbow", "l_wrist")]
    topo2, _ = build_topology(small, generation=2)
    drv.topology = topo2
    live.update()  # the frame loop takes the new topology (its samples follow)
    a2 = np.zeros(topo2.channel_count)
    shoulder_twist = channel(topo2, 0x105, axis=3)
    a2[shoulder_twist] = 0.5  # the remaining shoulder module still moves the upper arm
    drv.push(a2)
    f = live.update()
    assert f.status.state == "streaming - holding last pose for 2 bones"
    assert f.status.link_state is LinkState.HOLDING
    assert f.status.held_bones == ("l_forearm", "l_hand")
    m = live.mapping
    assert not m.driven_bones[sk.index("l_forearm")] and not m.driven_bones[sk.index("l_hand")]
    assert m.joint_for_bone("l_upper_arm").name == "l_shoulder"
    assert m.joint_for_bone("l_upper_arm").bones == ("l_upper_arm",)
    assert np.allclose(f.local_rotations[sk.index("l_forearm")], held_forearm)  # last pose
    assert not np.allclose(f.local_rotations[sk.index("l_upper_arm")], sk.rest_rotations[
        sk.index("l_upper_arm")])  # fmt: skip
    # with the shoulder at zero again, the held forearm and hand are exactly where they were
    drv.push(np.zeros(topo2.channel_count))
    f = live.update()
    assert np.allclose(pos(f, sk, "l_hand"), held_hand)
    # plugged back in: registered afresh, the forearm follows the elbow again
    topo3, _ = build_topology(generation=3)
    drv.topology = topo3
    live.update()  # the frame loop takes the new topology (its samples follow)
    drv.push(np.zeros(topo3.channel_count))
    f = live.update()
    assert f.status.state == "streaming" and f.status.held_bones == ()
    assert f.status.link_state is LinkState.STREAMING
    assert np.allclose(pos(f, sk, "l_hand"), [0.72, 1.5, 0.0])


def test_disconnect_holds_the_pose_then_resumes(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x106)] = np.pi / 2
    drv.push(angles)
    live.update()
    drv.events.put(Disconnected("unplugged"))
    drv.connected = False
    f = live.update()
    assert f.status.state == "unplugged - holding last pose" and not f.status.connected
    assert f.status.link_state is LinkState.UNPLUGGED
    assert np.allclose(pos(f, sk, "l_hand"), [0.46, 1.5, 0.26])
    drv.events.put(Reconnected(1.5, 10))
    drv.connected = True
    f = live.update()
    assert f.status.state == "reconnecting" and f.status.link_state is LinkState.RECONNECTING
    drv.push(np.zeros(topo.channel_count), t_us=5)  # the device rebooted: its clock restarted
    f = live.update()
    assert f.status.state == "streaming"
    assert f.status.link_state is LinkState.STREAMING
    assert np.allclose(pos(f, sk, "l_hand"), [0.72, 1.5, 0.0])


def test_stalled_device_is_reported_and_the_pose_held(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    drv.push(np.full(topo.channel_count, 0.1))
    t0 = 1_000_000_000
    live.update(now_ns=t0)
    f = live.update(now_ns=t0 + 200_000_000)
    assert f.status.state == "streaming"
    assert f.status.link_state is LinkState.STREAMING
    f = live.update(now_ns=t0 + 900_000_000)
    assert f.status.state == "stalled - holding last pose"
    assert f.status.link_state is LinkState.STALLED
    assert f.status.sample_age_ms == pytest.approx(900.0)


def test_filter_toggle_and_raw_vs_filtered(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    rng = np.random.default_rng(0)
    for _ in range(30):
        drv.push(0.3 + rng.normal(0, 0.01, topo.channel_count))
        f = live.update()
    assert not np.allclose(f.raw_angles, f.filtered_angles)
    assert np.abs(f.filtered_angles - 0.3).max() < np.abs(f.raw_angles - 0.3).max()
    assert live.toggle_filter() is False
    drv.push(0.3 + rng.normal(0, 0.01, topo.channel_count))
    f = live.update()
    assert np.allclose(f.raw_angles, f.filtered_angles) and not f.status.filter_enabled


def test_calibration_offsets_apply_before_mapping(character, tmp_path):
    topo, names = build_topology()
    rest_reading = np.zeros(topo.channel_count)
    rest_reading[channel(topo, 0x106)] = 0.4  # the elbow reads 0.4 rad in the rest pose
    cal = Calibration.from_angles(topo, rest_reading)
    drv = ScriptedDriver(topo)
    live = LivePipeline(
        character, drv, module_names=names, filter_enabled=False, calibration=cal, pins={}
    )
    drv.push(rest_reading)
    f = live.update()
    assert np.allclose(f.local_rotations, character.skeleton.rest_rotations)
    assert np.allclose(f.filtered_angles, 0.0) and f.raw_angles[channel(topo, 0x106)] == 0.4


def test_live_calibrate_captures_and_saves(character, tmp_path):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    reading = np.zeros(topo.channel_count)
    reading[channel(topo, 0x10C)] = -0.2

    # each latest() call produces a fresh sample, as a streaming device would
    orig = drv.latest

    def latest():
        drv.push(reading)
        return orig()

    drv.latest = latest
    path = live.calibrate(samples=5)
    assert path.is_file() and "0x0000010C" in path.read_text()
    f = live.update()
    assert np.allclose(f.local_rotations, character.skeleton.rest_rotations)


def test_floor_pins_ground_the_character(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False)
    assert live.pins["l_foot"].enabled and live.pins["l_foot"].target == FLOOR
    assert not live.pins["l_hand"].enabled
    rest = forward_kinematics(sk, sk.rest_rotations)
    foot_y = rest[sk.index("l_foot"), 1, 3]
    # crouch: both knees bend 60 degrees -> both feet rise -> the character is lowered
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x10C)] = np.radians(60)
    angles[channel(topo, 0x10F)] = np.radians(60)
    drv.push(angles)
    f = live.update()
    assert np.isclose(pos(f, sk, "l_foot")[1], foot_y) and np.isclose(
        pos(f, sk, "r_foot")[1], foot_y
    )
    assert pos(f, sk, "hips")[1] < rest[sk.index("hips"), 1, 3] - 0.05
    assert f.root_translation[1] < sk.rest_translations[0, 1]
    # one knee only: the other foot stays on the floor, the hips stay up
    angles[channel(topo, 0x10F)] = 0.0
    drv.push(angles)
    f = live.update()
    assert np.isclose(pos(f, sk, "hips")[1], rest[sk.index("hips"), 1, 3])
    assert pos(f, sk, "l_foot")[1] > foot_y + 0.05
    # pins off: nothing moves the root
    live.toggle_pin("l_foot")
    live.toggle_pin("r_foot")
    angles[channel(topo, 0x10F)] = np.radians(60)
    drv.push(angles)
    f = live.update()
    assert np.isclose(pos(f, sk, "hips")[1], rest[sk.index("hips"), 1, 3])


def test_hand_pin_reaches_its_target(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False)
    drv.push(np.zeros(topo.channel_count))
    live.update()
    target = np.array([0.5, 1.3, 0.2])
    live.set_pin_target("l_hand", target)
    f = live.update()
    assert np.allclose(pos(f, sk, "l_hand"), target, atol=1e-4)
    # the pose still comes from the device elsewhere
    assert np.allclose(pos(f, sk, "r_hand"), [-0.72, 1.5, 0.0])
    assert live.toggle_pin("l_hand") is False
    f = live.update()
    assert np.allclose(pos(f, sk, "l_hand"), [0.72, 1.5, 0.0])
    # enabling a pin without a target holds the joint where it is
    live.pins["r_hand"] = Pin(joint="r_hand", target=None, enabled=False)
    assert live.toggle_pin("r_hand") is True
    assert np.allclose(live.pins["r_hand"].target, [-0.72, 1.5, 0.0])
    with pytest.raises(Exception, match="no pin"):
        live.toggle_pin("tail")


def test_overlapping_pins_are_solved_in_turn(character):
    """A pin on the forearm and one on the hand share the upper arm: solved one after the
    other (the later pin wins where they conflict); a pole sets the bend side."""
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    pins = {
        "elbow": Pin(joint="l_forearm", target=np.array([0.3, 1.4, 0.05])),
        "hand": Pin(
            joint="l_hand", target=np.array([0.45, 1.25, 0.2]), pole=np.array([0.3, 1.5, -1.0])
        ),
        "r_hand": Pin(
            joint="r_hand", target=np.array([-0.5, 1.3, 0.2]), pole=np.array([-0.3, 1.5, -1.0])
        ),
    }
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins=pins)
    drv.push(np.zeros(topo.channel_count))
    f = live.update()
    assert np.allclose(pos(f, sk, "l_hand"), pins["hand"].target, atol=1e-4)
    assert np.allclose(pos(f, sk, "r_hand"), pins["r_hand"].target, atol=1e-4)
    # the elbows bend backwards (toward the pole at -Z)
    assert pos(f, sk, "r_forearm")[2] < 0.0


def test_mapping_file_errors(character, tmp_path):
    from rig.errors import ConfigError

    topo, names = build_topology()
    bad = tmp_path / "bad.toml"
    bad.write_text("[joints.l_elbow]\ntarget = 'tail'\n")
    with pytest.raises(ConfigError, match=r"bad.toml:2.*no bone 'tail'"):
        LivePipeline(character, ScriptedDriver(topo), mapping_overrides=bad)
    # a file that does not fit the modules plugged in at the start: an error right away
    odd = tmp_path / "odd.toml"
    odd.write_text("[joints.l_elbow]\ngain = [1, 2, 3]\n")
    with pytest.raises(ConfigError, match=r"odd.toml:2 \(joints.l_elbow.gain\).*1 axes"):
        LivePipeline(character, ScriptedDriver(topo), mapping_overrides=odd, module_names=names)


def test_a_mapping_file_that_stops_fitting_falls_back_with_a_warning(character, tmp_path, caplog):
    """The file fits the device at the start; after a hot-plug it does not (the elbow is now
    a 3-axis module): the puppet keeps working on the automatic mapping, the status says why
    and one warning line is logged (printed on stderr by the CLI) - once, not per frame."""
    topo, names = build_topology()
    odd = tmp_path / "odd.toml"
    odd.write_text("[joints.l_elbow]\ngain = [1, 2, 3]\n[joints.l_elbw]\nsign = -1\n")
    spec = [s for s in HUMANOID if s[0] != "l_elbow"]
    spec.insert(6, ("l_elbow", 0x106, K.TWIST_BEND_TWIST, "l_shoulder", 0,
                    [port(IDENT, (0, 0.26, 0))]))  # fmt: skip
    topo1, _ = build_topology(spec)
    drv = ScriptedDriver(topo1)
    with caplog.at_level("WARNING", logger="rig.live"):
        live = LivePipeline(character, drv, mapping_overrides=odd, module_names=names, pins={})
    typo = [r.getMessage() for r in caplog.records]
    assert len(typo) == 1 and "'l_elbw' is plugged in" in typo[0] and "l_elbow" in typo[0]
    caplog.clear()
    drv.topology = topo2 = build_topology(generation=2)[0]
    with caplog.at_level("WARNING", logger="rig.live"):
        for _ in range(3):
            drv.push(np.zeros(topo2.channel_count))
            f = live.update()
    assert f.status.state == "streaming"
    assert any("mapping file ignored" in w and "odd.toml:2" in w for w in f.status.warnings)
    logged = [r.getMessage() for r in caplog.records]
    assert len(logged) == 1 and "mapping file ignored" in logged[0] and "gain" in logged[0]


def test_filter_runs_at_the_device_rate(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    assert drv.listeners
    live.update()  # builds the mapping and the reader-side stage
    rng = np.random.default_rng(3)
    for i in range(600):  # 0.6 s of a noisy constant at 1 kHz between two frames
        drv.push(0.3 + rng.normal(0, 0.01, topo.channel_count), t_us=1000 * (i + 1))
    f = live.update()
    assert f.new_sample and f.sample is drv.latest()
    assert np.array_equal(f.raw_angles, drv.latest().angles)
    # every sample went through the filter: far steadier than the last raw reading
    assert np.abs(f.filtered_angles - 0.3).max() < 0.5 * np.abs(f.raw_angles - 0.3).max()
    assert not live.update().new_sample  # nothing new since
    live.toggle_filter()
    drv.push(np.full(topo.channel_count, 0.1), t_us=700_000)
    f = live.update()
    assert np.allclose(f.filtered_angles, 0.1)
    live.close()
    assert not drv.listeners


def test_the_sample_step_follows_topology_changes(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    live.update()
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x106)] = np.pi / 2
    drv.push(angles)
    assert np.allclose(pos(live.update(), sk, "l_hand"), [0.46, 1.5, 0.26])
    small = [s for s in HUMANOID if s[0] not in ("l_shoulder", "l_elbow", "l_wrist")]
    topo2, _ = build_topology(small, generation=2)
    drv.topology = topo2
    drv.push(np.zeros(topo.channel_count))  # still the old layout: ignored by the new stage
    f = live.update()
    assert not f.new_sample and f.status.held_bones
    drv.push(np.zeros(topo2.channel_count))
    f = live.update()
    assert f.new_sample and np.allclose(pos(f, sk, "l_hand"), [0.46, 1.5, 0.26])


def test_dls_pins_use_one_prepared_solver_across_frames(character):
    """A pin with a longer chain (or a rotation) is solved by damped least squares with one
    rig.ik.DLSSolver built for the pin layout: moving its target every frame reuses it and
    the hand follows; changing a pin's kind lays the pins out again."""
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    pins = {
        "l_hand": Pin(joint="l_hand", target=np.array([0.45, 1.25, 0.2]), chain_length=3),
        "r_foot": Pin(joint="r_foot", target=FLOOR),
    }
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins=pins)
    drv.push(np.zeros(topo.channel_count))
    f = live.update()
    assert np.allclose(pos(f, sk, "l_hand"), [0.45, 1.25, 0.2], atol=1e-3)
    plan = live.pin_plan
    assert plan.dls is not None and plan.dls_names == ("l_hand",)
    for x in (0.40, 0.35, 0.30):
        live.set_pin_target("l_hand", [x, 1.2, 0.25])
        f = live.update()
        assert np.allclose(pos(f, sk, "l_hand"), [x, 1.2, 0.25], atol=1e-3)
        assert live.pin_plan is plan  # same layout: not rebuilt
    # the right leg still follows the device
    assert np.allclose(pos(f, sk, "r_hand"), forward_kinematics(sk, sk.rest_rotations)[
        sk.index("r_hand"), :3, 3])  # fmt: skip
    live.add_pin("l_hand", Pin(joint="l_hand", target=np.array([0.4, 1.3, 0.2])))  # now two-bone
    f = live.update()
    assert live.pin_plan is not plan and live.pin_plan.dls is None
    assert np.allclose(pos(f, sk, "l_hand"), [0.4, 1.3, 0.2], atol=1e-4)


def test_two_bone_pins_are_batched_and_floor_pins_only_act_below_the_floor(character):
    """Hands with targets and feet on the floor: all four chains in one batched two-bone
    solve; a foot above the floor is left alone (the other, on it, stays there)."""
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, ground=False)
    live.set_pin_target("l_hand", [0.5, 1.3, 0.2])
    live.set_pin_target("r_hand", [-0.5, 1.3, 0.2])
    rest = forward_kinematics(sk, sk.rest_rotations)
    angles = np.zeros(topo.channel_count)
    angles[channel(topo, 0x10C)] = np.radians(40)  # left knee: the left foot rises
    drv.push(angles)
    f = live.update()
    plan = live.pin_plan
    assert plan.independent and len(plan.two_names) == 4 and plan.dls is None
    assert np.allclose(pos(f, sk, "l_hand"), [0.5, 1.3, 0.2], atol=1e-4)
    assert np.allclose(pos(f, sk, "r_hand"), [-0.5, 1.3, 0.2], atol=1e-4)
    assert pos(f, sk, "l_foot")[1] > rest[sk.index("l_foot"), 1, 3] + 0.02  # not pulled down
    assert np.isclose(pos(f, sk, "r_foot")[1], rest[sk.index("r_foot"), 1, 3])


def test_buffered_fk_and_palette_match_the_reference_functions(character):
    """The pipeline's own FK and dual quaternion conversion (preallocated buffers) give what
    rig.skeleton.forward_kinematics and rig.transforms.dq_from_matrix give, for random device
    angles with pins solving."""
    from rig.transforms import dq_from_matrix

    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    sk = character.skeleton
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False)
    live.set_pin_target("l_hand", [0.4, 1.2, 0.3])
    rng = np.random.default_rng(4)
    for _ in range(5):
        drv.push(rng.uniform(-1.5, 1.5, topo.channel_count))
        f = live.update()
        want = forward_kinematics(sk, f.local_rotations, live._translations)
        assert np.allclose(f.joint_world, want, atol=1e-12)
        assert np.allclose(f.palette_dq, dq_from_matrix(f.joint_world @ sk.inverse_bind), atol=1e-6)


def test_a_pin_without_a_chain_is_refused_when_added(character):
    from rig.errors import RigError

    with pytest.raises(RigError, match="'spine'.*grandparent"):
        LivePipeline(character, None, pins={"bad": Pin(joint="spine", target=np.zeros(3))})
    live = LivePipeline(character, None)
    with pytest.raises(RigError, match="'hips'.*grandparent"):
        live.add_pin("bad", Pin(joint="hips", target=np.zeros(3)))
    assert "bad" not in live.pins
    assert live.update().status.state == "no device"


def test_link_stats_are_refreshed_off_the_update_thread(character):
    """driver.stats() (percentiles over the latency history) runs on a poller thread, not in
    update(); the poller stops with close()."""
    import threading
    import time

    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    callers = []
    stats = drv.stats

    def counting_stats():
        callers.append(threading.current_thread().name)
        return stats()

    drv.stats = counting_stats
    live = LivePipeline(character, drv, module_names=names, pins={})
    drv.push(np.zeros(topo.channel_count))
    assert live.update().status.device_rate_hz == 1000.0  # the first frame reads them inline
    deadline = time.monotonic() + 3.0
    while callers.count("rig-live-stats") < 2 and time.monotonic() < deadline:
        live.update()
        time.sleep(0.02)
    assert callers.count("rig-live-stats") >= 2
    assert callers.count(threading.current_thread().name) == 1
    live.close()
    live._poller.join(timeout=2.0)
    assert not live._poller.is_alive()
