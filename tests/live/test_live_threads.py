"""Thread safety of the live pipeline, as its docstring states it: calibrate() from another
thread while update() runs (and the topology changes), failures of the sample step on the
reader thread, the stats poller's hand-over."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest

from device.records import Sample
from rig.live import LinkState, LivePipeline
from rig.live.status import PolledStats
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import HUMANOID, build_topology

READING = 0.2  # rad on every channel while the puppet is "in the rest pose"


def test_calibrate_only_hands_over_and_the_next_update_applies(character):
    """calibrate() on another thread writes nothing update() reads but the hand-over slot:
    the sample step, offsets and filter stay until the update thread swaps them."""
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={},
                        calibration=False)  # fmt: skip
    live.update()
    stage, offsets, applied = live._stage, live._offsets, live._calibration
    stop = threading.Event()

    def feed() -> None:
        while not stop.is_set():
            drv.push(np.full(topo.channel_count, READING))
            time.sleep(0.0005)

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        worker = threading.Thread(target=live.calibrate, kwargs=dict(samples=3, save=False))
        worker.start()
        worker.join(timeout=10)
    finally:
        stop.set()
        feeder.join(timeout=10)
    assert live._stage is stage and live._offsets is offsets and live._calibration is applied
    assert live.calibration is not applied and live.calibration.modules  # handed over
    drv.push(np.full(topo.channel_count, READING + 0.1))
    f = live.update()
    assert live._stage is not stage and live._calibration is live.calibration
    np.testing.assert_allclose(live._offsets, READING)
    # the new stage takes the samples from the next one on
    drv.push(np.full(topo.channel_count, READING + 0.1))
    f = live.update()
    np.testing.assert_allclose(f.filtered_angles, 0.1, atol=1e-12)


def test_calibrating_on_another_thread_while_update_runs(character):
    """A worker calibrates over and over (as the viewer's C key does) while the frame loop
    updates and the topology changes under both: every calibration is applied whole, by the
    update thread, and the sample step always matches the topology in force."""
    topo, names = build_topology()
    small = [s for s in HUMANOID if s[0] not in ("l_elbow", "l_wrist")]
    topologies = [topo, build_topology(small, generation=2)[0], build_topology(generation=3)[0]]
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={},
                        calibration=False)  # fmt: skip
    stop, stop_feeding = threading.Event(), threading.Event()
    errors: list[BaseException] = []
    calibrations = [0]

    def feed() -> None:  # the reader thread: a sample every 0.5 ms
        while not stop_feeding.is_set():
            drv.push(np.full(drv.topology.channel_count, READING))
            time.sleep(0.0005)

    def calibrate() -> None:  # the viewer's worker thread
        try:
            while not stop.is_set():
                live.calibrate(samples=3, timeout_s=5.0, save=False)
                calibrations[0] += 1
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)

    threads = [threading.Thread(target=feed), threading.Thread(target=calibrate)]
    for t in threads:
        t.start()
    try:
        deadline = time.monotonic() + 1.5
        i = 0
        while time.monotonic() < deadline:
            i += 1
            if i % 40 == 0:
                drv.topology = topologies[(i // 40) % 3]
            live.update()
            stage = live._stage
            assert stage is not None and stage.generation == live.mapping.generation
            assert stage.channels == live.mapping.channel_count
    finally:
        stop.set()
        threads[1].join(timeout=10)  # the calibrator's last capture needs samples
        stop_feeding.set()
        threads[0].join(timeout=10)
    assert not errors, errors
    assert calibrations[0] >= 3
    # the last calibration is applied by the next update; the pose then follows the device
    drv.topology = topologies[0]
    live.update()
    drv.push(np.full(topo.channel_count, READING + 0.3))
    f = live.update()
    assert f.new_sample and f.status.link_state is LinkState.STREAMING
    np.testing.assert_allclose(f.filtered_angles, 0.3, atol=1e-12)
    assert set(live.calibration.modules) == {m.module_id for m in topo.modules if m.axes}


def test_a_failing_sample_step_is_counted_shown_and_logged_once(character, caplog):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    drv.push(np.full(topo.channel_count, 0.1))
    good = live.update()
    assert good.status.sample_errors == 0 and good.new_sample
    bad = [
        Sample(sequence=100 + i, device_time_us=None, host_time_ns=1, topology_generation=1,
               counts=np.zeros(topo.channel_count, np.uint16),
               angles=np.full(topo.channel_count, 0.5), faults=np.zeros(topo.channel_count, bool),
               flags=0)
        for i in range(3)
    ]  # fmt: skip
    with caplog.at_level(logging.ERROR, logger="rig.live"):
        for sample in bad:
            drv.deliver(sample)  # what the reader thread does; nothing escapes to the driver
        f = live.update()
    assert not f.new_sample  # the pose holds ...
    assert f.status.sample_errors == 3  # ... and says why
    assert f.status.warnings[0].startswith("3 samples failed in the live pipeline: TypeError")
    logged = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(logged) == 1 and logged[0].exc_info is not None
    # good samples still get through
    drv.push(np.full(topo.channel_count, 0.2))
    f = live.update()
    assert f.new_sample and np.allclose(f.raw_angles, 0.2) and f.status.sample_errors == 3


def test_the_stats_poller_hands_over_one_immutable_record(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    live.update()
    first = live._monitor.polled
    assert isinstance(first, PolledStats) and first.stats.rate_hz == 1000.0
    deadline = time.monotonic() + 3.0
    while live._monitor.polled is first and time.monotonic() < deadline:
        live.update()
        time.sleep(0.02)
    assert live._monitor.polled is not first  # replaced, never modified
    with pytest.raises(AttributeError):
        first.at_ns = 0  # type: ignore[misc]
    live.close()
