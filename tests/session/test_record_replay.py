"""Record the simulated armature (real firmware under MicroPython, behind a pty) with a live
Driver, then replay the take through ReplayTransport + the same Driver: the replayed samples
are exactly the live ones (sequence, device time, generation, counts, faults, flags)."""

from __future__ import annotations

import time

from device.driver import Driver
from device.recording import SessionRecorder, Take
from tests.session.helpers import Replay, key
from tests.support.waiting import wait_for


def _simulator():
    from device.sim import SimulatedArmature

    sim = SimulatedArmature(assembly="humanoid", motion="wave")
    start = getattr(sim, "start", None)
    if callable(start):
        start()
    return sim


def _close(sim) -> None:
    for name in ("close", "stop"):
        fn = getattr(sim, name, None)
        if callable(fn):
            fn()
            return


def test_replay_is_bit_for_bit_the_live_stream(tmp_path):
    path = tmp_path / "live.mcap"
    sim = _simulator()
    live: list[tuple] = []
    try:
        driver = Driver(sim.port, rate_hz=1000)
        driver.add_sample_listener(lambda s: live.append(key(s)))
        recorder = SessionRecorder(path, metadata={"character": {"path": "default"}})
        recorder.attach(driver)
        recorder.start()
        driver.start()
        try:
            # A session with something happening: a sensor fault, a firmware stall (OVERRUN),
            # bit errors on the link (lost frames), a module unplugged and plugged back in.
            joint = [m for m in sim.assembly.modules if m.axes][-1]  # the last joint (an ankle)
            wait_for(lambda: len(live) >= 200, 30.0, "live samples")
            sim.set_sensor_fault(joint.module_id, on=True)
            wait_for(lambda: len(live) >= 350, 30.0, "live samples")
            sim.set_sensor_fault(joint.module_id, on=False)
            sim.stall(0.05)
            sim.set_link_faults(bit_error_rate=1e-4)
            wait_for(lambda: len(live) >= 600, 30.0, "live samples")
            sim.set_link_faults()
            parent, port = joint.parent_id, joint.parent_port
            subtree = sim.detach(joint.module_id)
            wait_for(lambda: live[-1][2] != live[0][2], 30.0, "the topology change")
            wait_for(lambda: len(live) >= 1000, 30.0, "live samples")
            sim.attach(parent, port, subtree)
            generation = live[-1][2]
            wait_for(lambda: live[-1][2] != generation, 30.0, "the second topology change")
            wait_for(lambda: len(live) >= 1500, 30.0, "live samples")
        finally:
            driver.stop()
            recorder.stop()
    finally:
        _close(sim)
    assert len(live) >= 1500
    assert any(any(sample[4]) for sample in live)  # sensor faults
    assert any(sample[5] & 2 for sample in live)  # OVERRUN after the stall
    assert len({sample[2] for sample in live}) == 3  # three topology generations
    assert len({len(sample[3]) for sample in live}) == 2  # channel counts with/without the leaf
    with Take.open(path) as take:
        assert take.recovery.complete
        assert take.hello_frame is not None and take.topologies
        assert take.topologies[0].frames[0][0] == 0x02  # TOPOLOGY_BEGIN
    with Replay(path, speed=4.0) as replay:
        wait_for(lambda: replay.transport.finished, 60.0, "the end of the replay")
        wait_for(lambda: len(replay.samples) >= len(live), 5.0, "the last replayed samples")
        time.sleep(0.05)
        assert replay.driver.hello.serial_number
        assert replay.driver.topology.generation == live[-1][2]
    replayed = [key(s) for s in replay.samples]
    assert replayed == live
    from rig.session import session_info

    info = session_info(path)
    assert info.sample_count == len(live)
    assert len(info.topology_changes) == 3
    assert info.lost_samples == sum(g.missing for g in info.gaps)
    assert info.gaps  # the bit errors cost frames: the take shows where
