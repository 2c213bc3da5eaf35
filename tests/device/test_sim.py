"""The driver against the simulated armature: the real firmware under MicroPython, behind a
pseudo-terminal (or a fake hid.device), with unplugging, hot plug and link faults."""

from __future__ import annotations

import time

import numpy as np
import pytest

from device.driver import Driver
from device.events import Connected, Disconnected, Reconnected, TopologyChanged
from device.records import Sample
from device.sim import SimulatedArmature
from device.transport import HidTransport
from tests.support.waiting import next_event, wait_for


@pytest.fixture
def sim():
    with SimulatedArmature(motion="static") as armature:
        yield armature


def test_streams_the_default_humanoid(sim) -> None:
    with Driver(sim.port, rate_hz=1000) as driver:
        connected = next_event(driver, Connected)
        assert connected.hello.serial_number == sim.serial_number
        topology = driver.topology
        assert topology.channel_count == 31
        wait_for(lambda: driver.stats().samples > 500, 5.0, "samples")
        stats = driver.stats()
        assert stats.crc_errors == 0 and stats.malformed == 0
        sample = driver.latest()
        assert sample.counts.shape == (31,) and sample.angles.shape == (31,)
        np.testing.assert_array_equal(sample.angles, topology.counts_to_radians(sample.counts))


def test_unplug_replug_reconnects_on_the_new_port(sim) -> None:
    with Driver(sim.port, rate_hz=500) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().samples > 50, 5.0, "samples")
        old_port = sim.port
        sim.unplug()
        next_event(driver, Disconnected, timeout=3.0)
        time.sleep(0.3)
        new_port = sim.replug()
        assert new_port is not None
        back = next_event(driver, Reconnected, timeout=10.0)
        assert back.gap_s >= 0.3
        # The firmware rebooted (its sequence restarted): the loss is estimated from the gap.
        assert back.lost_samples == round(back.gap_s * 500) - 1
        assert driver.info.path == new_port
        before = driver.stats().samples
        wait_for(lambda: driver.stats().samples > before + 50, 5.0, "samples after replug")
        assert driver.stats().reconnects == 1
        assert driver.stats().lost_in_reconnects == back.lost_samples
        assert new_port != old_port  # a replugged hub shows up on a new path


def test_hot_plug_subtree_is_reported_within_1_5_s(sim) -> None:
    with Driver(sim.port, rate_hz=500) as driver:
        next_event(driver, Connected)
        before = driver.topology
        # The deepest module with children below the hub: unplug it with its subtree.
        leaf_parent = next(
            m for m in reversed(before.modules) if m.parent_id != 0 and before.children(m.module_id)
        )
        subtree_ids = _subtree(before, leaf_parent.module_id)
        parent_id, port = leaf_parent.parent_id, leaf_parent.parent_port
        t0 = time.monotonic()
        removed_tree = sim.detach(leaf_parent.module_id)
        change = next_event(driver, TopologyChanged, timeout=1.5)
        assert time.monotonic() - t0 < 1.5
        assert set(change.removed) == set(subtree_ids) and change.added == ()
        assert change.new.channel_count < before.channel_count
        t0 = time.monotonic()
        sim.attach(parent_id, port, removed_tree)
        change = next_event(driver, TopologyChanged, timeout=1.5)
        assert time.monotonic() - t0 < 1.5
        assert set(change.added) == set(subtree_ids) and change.removed == ()
        assert change.new.channel_count == before.channel_count
        wait_for(
            lambda: (s := driver.latest()) and s.topology_generation == change.new.generation,
            2.0,
            "samples of the new generation",
        )


def _subtree(topology, module_id: int) -> list[int]:
    out = [module_id]
    for child in topology.children(module_id):
        out += _subtree(topology, child.module_id)
    return out


def test_bit_errors_deliver_no_corrupted_sample(sim) -> None:
    with Driver(sim.port, rate_hz=1000) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().samples > 100, 5.0, "clean samples")
        reference = driver.latest().counts.copy()  # static motion, no noise: constant counts
        delivered: list[Sample] = []
        driver.add_sample_listener(delivered.append)
        sim.set_link_faults(bit_error_rate=1e-4)
        time.sleep(2.0)
        stats = driver.stats()
        sim.set_link_faults(0.0)
    assert len(delivered) > 1000  # most samples still arrive
    bad = [s.sequence for s in delivered if not np.array_equal(s.counts, reference)]
    assert bad == []
    assert stats.crc_errors + stats.malformed > 0  # the faults did hit the link
    assert stats.dropped > 0


def test_stall_then_stream_resumes(sim) -> None:
    with Driver(sim.port, rate_hz=500) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().samples > 50, 5.0, "samples")
        sim.stall(0.5)
        time.sleep(0.6)
        before = driver.stats().samples
        wait_for(lambda: driver.stats().samples > before + 50, 5.0, "samples after the stall")
        assert driver.connected


def test_hid_transport_with_the_simulation() -> None:
    with SimulatedArmature(usb="hid", motion="static") as sim:
        transport = HidTransport(
            sim.hid_device(), path=sim.hid_path, serial_number=sim.serial_number
        )
        with Driver(transport, rate_hz=200) as driver:
            connected = next_event(driver, Connected)
            assert connected.hello.transport == 1
            wait_for(lambda: driver.stats().samples > 100, 5.0, "samples over HID")
            assert driver.stats().crc_errors == 0
            assert driver.latest().counts.shape == (31,)


def test_hid_unplug_replug_reopens_the_device() -> None:
    with SimulatedArmature(usb="hid", motion="static") as sim:
        transport = HidTransport(
            sim.hid_device(), path=sim.hid_path, serial_number=sim.serial_number
        )
        with Driver(transport, rate_hz=300) as driver:
            next_event(driver, Connected)
            wait_for(lambda: driver.stats().samples > 50, 5.0, "samples over HID")
            sim.unplug()
            next_event(driver, Disconnected, timeout=3.0)
            sim.replug()
            back = next_event(driver, Reconnected, timeout=10.0)
            assert back.gap_s > 0
            before = driver.stats().samples
            wait_for(lambda: driver.stats().samples > before + 50, 5.0, "samples after replug")


def test_long_stall_is_treated_as_a_disconnect(sim) -> None:
    with Driver(sim.port, rate_hz=500, silence_timeout_s=0.5) as driver:
        next_event(driver, Connected)
        wait_for(lambda: driver.stats().samples > 50, 5.0, "samples")
        sim.stall(1.5)
        gone = next_event(driver, Disconnected, timeout=3.0)
        assert "no data" in gone.reason
        next_event(driver, Reconnected, timeout=10.0)
        assert driver.connected
