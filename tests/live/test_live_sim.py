"""End to end: the simulated armature (the real firmware under MicroPython, over a pty) ->
the real driver -> LivePipeline (calibration, filter, mapping, pins, FK, palette)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rig.calibration import Calibration
from rig.formats import default_character
from rig.live import LivePipeline, close_device, open_device, sim_module_names
from rig.skeleton import forward_kinematics
from rig.transforms import quat_from_axis_angle, quat_rotate
from tests.support.humanoid import topology_from_assembly

ELBOW = 0.8  # rad, left elbow
KNEE = 0.5  # rad, right knee
MOTION = {
    "modules": {
        "l_elbow": [[0.0, [ELBOW]], [60.0, [ELBOW]]],
        "r_knee": [[0.0, [KNEE]], [60.0, [KNEE]]],
    }
}


@pytest.fixture(scope="module")
def character():
    return default_character()


@pytest.fixture
def device():
    driver, sim = open_device("mock", motion=MOTION)
    yield driver, sim
    close_device(driver, sim)


def wait_for(live, predicate, timeout_s=8.0):
    """Call update() at ~100 Hz until predicate(frame) holds; the last frame."""
    deadline = time.monotonic() + timeout_s
    while True:
        frame = live.update()
        if predicate(frame) or time.monotonic() > deadline:
            return frame
        time.sleep(0.01)


def pos(frame, sk, name):
    return frame.joint_world[sk.index(name), :3, 3].copy()


def expected_positions(sk):
    """Rest positions, with the left forearm turned ELBOW about the device elbow axis (module
    X in the left arm's port frame: world -Y) and the right shin KNEE about the knee axis
    (module X in the leg port frame, turned 180 degrees about Z: world -X)."""
    rest = forward_kinematics(sk, sk.rest_rotations)[:, :3, 3]
    out = {n: rest[sk.index(n)] for n in sk.names}
    q = quat_from_axis_angle(np.array([0.0, -1.0, 0.0]), ELBOW)
    elbow = rest[sk.index("l_forearm")]
    out["l_hand"] = elbow + quat_rotate(q, rest[sk.index("l_hand")] - elbow)
    q = quat_from_axis_angle(np.array([-1.0, 0.0, 0.0]), KNEE)
    knee = rest[sk.index("r_shin")]
    for n in ("r_foot", "r_toe"):
        out[n] = knee + quat_rotate(q, rest[sk.index(n)] - knee)
    return out


def test_known_motion_gives_the_expected_character_pose(character, device):
    driver, sim = device
    sk = character.skeleton
    live = LivePipeline(character, driver, module_names=sim_module_names(sim), pins={})
    f = wait_for(live, lambda f: f.status.state == "streaming" and f.sample is not None)
    assert f.status.state == "streaming" and f.status.num_modules == 21
    f = wait_for(live, lambda f: False, timeout_s=0.3)  # a few more samples
    expect = expected_positions(sk)
    tol = 2e-3  # 14-bit encoders: 0.4 mrad per count
    for name in ("l_hand", "r_foot", "r_toe", "l_forearm", "l_foot", "head", "r_hand"):
        assert np.allclose(pos(f, sk, name), expect[name], atol=tol), name
    assert np.allclose(f.palette, f.joint_world @ sk.inverse_bind, atol=1e-5)
    st = f.status
    assert st.connected and st.device_rate_hz > 50 and st.topology_generation is not None
    # raw angles as the device reports them; the elbow channel reads ELBOW
    topo = driver.topology
    elbow = next(m for m in topo.modules if m.module_id == 111)
    assert abs(f.raw_angles[elbow.channel_offset] - ELBOW) < 1e-3

    # a faulty sensor shows in the status
    sim.set_sensor_fault(111, 0, True)
    f = wait_for(live, lambda f: f.status.sensor_faults == 1)
    assert f.status.sensor_faults == 1
    sim.set_sensor_fault(111, 0, False)
    f = wait_for(live, lambda f: f.status.sensor_faults == 0)

    # a stall of the firmware: update() keeps returning, the pose is held, then resumes
    sim.stall(1.2)
    f = wait_for(live, lambda f: f.status.state.startswith("stalled"))
    assert f.status.state == "stalled - holding last pose"
    assert np.allclose(pos(f, sk, "l_hand"), expect["l_hand"], atol=tol)
    f = wait_for(live, lambda f: f.status.state == "streaming")
    assert f.status.state == "streaming"

    # calibrating in this pose makes it the rest pose
    path = live.calibrate(samples=10)
    assert path.is_file()
    assert np.isclose(Calibration.load().modules[111].offsets[0], ELBOW, atol=1e-3)
    f = wait_for(live, lambda f: f.new_sample)
    f = wait_for(live, lambda f: False, timeout_s=0.2)
    rest = forward_kinematics(sk, sk.rest_rotations)
    assert np.allclose(f.joint_world[:, :3, 3], rest[:, :3, 3], atol=tol)


def test_hot_plug_and_unplug_during_the_pipeline(character, device):
    driver, sim = device
    sk = character.skeleton
    live = LivePipeline(character, driver, module_names=sim_module_names(sim), pins={})
    f = wait_for(live, lambda f: f.status.state == "streaming")
    f = wait_for(live, lambda f: False, timeout_s=0.2)
    expect = expected_positions(sk)
    held_hand = pos(f, sk, "l_hand")
    assert np.allclose(held_hand, expect["l_hand"], atol=2e-3)

    # hot-unplug the left arm (shoulder module 110 with everything below it)
    arm = sim.detach(110)
    f = wait_for(live, lambda f: "l_forearm" in f.status.held_bones)
    assert f.status.state.startswith("streaming - holding last pose")
    # (the clavicle l_shoulder has no module of its own: it stays at rest, not held)
    assert set(f.status.held_bones) == {"l_upper_arm", "l_forearm", "l_hand"}
    assert f.status.num_modules == 17
    assert np.allclose(pos(f, sk, "l_hand"), held_hand)
    assert np.allclose(pos(f, sk, "r_foot"), expect["r_foot"], atol=2e-3)  # still live

    # plug it back: the arm follows the device again
    sim.attach(102, 1, arm)
    f = wait_for(live, lambda f: f.status.num_modules == 21 and not f.status.held_bones)
    assert f.status.state == "streaming" and f.status.held_bones == ()
    f = wait_for(live, lambda f: False, timeout_s=0.3)
    assert np.allclose(pos(f, sk, "l_hand"), expect["l_hand"], atol=2e-3)

    # pull the USB cable: the whole pose is held, the status says so
    sim.unplug()
    f = wait_for(live, lambda f: f.status.state.startswith("unplugged"))
    assert f.status.state == "unplugged - holding last pose" and not f.status.connected
    assert np.allclose(pos(f, sk, "l_hand"), expect["l_hand"], atol=2e-3)
    for _ in range(5):
        assert live.update().status.state == "unplugged - holding last pose"
    # plug it back in (new firmware boot, new pty path): streaming resumes
    sim.replug()
    f = wait_for(live, lambda f: f.status.state == "streaming", timeout_s=15.0)
    assert f.status.state == "streaming"
    f = wait_for(live, lambda f: False, timeout_s=0.3)
    assert np.allclose(pos(f, sk, "l_hand"), expect["l_hand"], atol=2e-3)
    assert np.allclose(pos(f, sk, "r_toe"), expect["r_toe"], atol=2e-3)


def test_detaching_the_elbow_subtree_holds_forearm_and_hand(character, device):
    """sim.detach(l_elbow) while streaming: the shoulder module stays and keeps driving only
    the upper arm; forearm and hand (driven by the unplugged elbow and wrist) are reported
    held and keep their last pose; attaching the subtree back resumes them."""
    driver, sim = device
    sk = character.skeleton
    live = LivePipeline(character, driver, module_names=sim_module_names(sim), pins={})
    f = wait_for(live, lambda f: f.status.state == "streaming")
    f = wait_for(live, lambda f: False, timeout_s=0.2)
    expect = expected_positions(sk)
    held_hand = pos(f, sk, "l_hand")
    assert np.allclose(held_hand, expect["l_hand"], atol=2e-3)  # the elbow is bent

    forearm_subtree = sim.detach(111)  # l_elbow, with the wrist and hand terminal below it
    f = wait_for(live, lambda f: f.status.held_bones != ())
    assert f.status.state == "streaming - holding last pose for 2 bones"
    assert f.status.held_bones == ("l_forearm", "l_hand")
    assert f.status.num_modules == 18
    m = live.mapping
    assert not m.driven_bones[sk.index("l_forearm")] and not m.driven_bones[sk.index("l_hand")]
    assert m.joint_for_bone("l_upper_arm").name == "l_shoulder"  # still on the device
    f = wait_for(live, lambda f: False, timeout_s=0.2)
    assert np.allclose(pos(f, sk, "l_hand"), held_hand, atol=1e-9)  # the bent elbow, held
    assert np.allclose(pos(f, sk, "r_foot"), expect["r_foot"], atol=2e-3)  # still live

    sim.attach(110, 0, forearm_subtree)
    f = wait_for(live, lambda f: f.status.num_modules == 21 and not f.status.held_bones)
    assert f.status.state == "streaming" and f.status.held_bones == ()
    sim.set_motion({"modules": {"l_elbow": [[0.0, [0.0]], [60.0, [0.0]]]}})
    rest = forward_kinematics(sk, sk.rest_rotations)[:, :3, 3]
    f = wait_for(live, lambda f: np.allclose(pos(f, sk, "l_hand"), rest[sk.index("l_hand")],
                                             atol=2e-3))  # fmt: skip
    assert np.allclose(pos(f, sk, "l_hand"), rest[sk.index("l_hand")], atol=2e-3)  # follows


def test_assembly_topology_matches_what_the_sim_reports(device):
    """The test helper's topology of humanoid.json is the one the firmware reports, so the
    mapping tests on it test the real device layout."""
    driver, _ = device
    topo, _ = topology_from_assembly()
    got = driver.topology
    assert [m.module_id for m in got.modules] == [m.module_id for m in topo.modules]
    assert [m.axes for m in got.modules] == [m.axes for m in topo.modules]
    for a, b in zip(got.modules, topo.modules, strict=True):
        for pa, pb in zip(a.ports, b.ports, strict=True):
            assert np.allclose(pa.rotation, pb.rotation, atol=1e-4)
            assert np.allclose(pa.offset, pb.offset, atol=1e-6)
