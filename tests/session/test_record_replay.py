"""Record the simulated armature (real firmware under MicroPython, behind a pty) with a live
Driver, then replay the take through ReplayTransport + the same Driver: the replayed samples
are exactly the live ones (sequence, device time, generation, counts, faults, flags)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from test_replay import Replay, key, wait_for  # noqa: E402

from device.driver import Driver  # noqa: E402
from device.recording import SessionRecorder, Take  # noqa: E402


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
            wait_for(lambda: len(live) >= 1200, 30.0, "1.2 s of live samples")
        finally:
            driver.stop()
            recorder.stop()
    finally:
        _close(sim)
    assert len(live) >= 1200
    with Take.open(path) as take:
        assert take.recovery.complete
        assert take.hello_frame is not None and take.topologies
        assert take.topologies[0].frames[0][0] == 0x02  # TOPOLOGY_BEGIN
    with Replay(path, speed=4.0) as replay:
        wait_for(lambda: replay.transport.finished, 60.0, "the end of the replay")
        wait_for(lambda: len(replay.samples) >= len(live), 5.0, "the last replayed samples")
        time.sleep(0.05)
        assert replay.driver.hello.serial_number
        assert replay.driver.topology.channel_count == 31
    replayed = [key(s) for s in replay.samples]
    assert replayed == live
