"""The device time of the sample a frame shows, on the host clock (`LiveStatus.sample_taken_ns`):
the sample's device_time_us through the driver's clock offset (`LiveDriver.clock_offset_ns`),
None without an offset; what the viewer's device-to-frame latency starts from."""

from __future__ import annotations

import numpy as np

from rig.live import LivePipeline
from rig.live.status import sample_taken_host_ns
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import build_topology

# device clock minus host clock: the device booted 7.5 s after the host's monotonic zero
OFFSET_NS = -7_500_000_123


def pipeline(character) -> tuple[LivePipeline, ScriptedDriver, int]:
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    return live, drv, topo.channel_count


def test_the_mapping_follows_the_clock_sync_sign():
    # ClockSync: offset = device - host, so host = device - offset
    assert sample_taken_host_ns(2_000_000, OFFSET_NS) == 2_000_000_000 + 7_500_000_123
    assert sample_taken_host_ns(2_000_000, 123_456) == 2_000_000_000 - 123_456
    assert sample_taken_host_ns(2_000_000, None) is None


def test_the_status_maps_the_shown_samples_device_time_through_the_offset(character):
    live, drv, channels = pipeline(character)
    drv.clock_offset_ns = OFFSET_NS
    for t_us in (1_000_000, 1_016_667, 1_033_334):
        drv.push(np.zeros(channels), t_us=t_us)
        status = live.update().status
        assert status.sample_taken_ns == t_us * 1000 - OFFSET_NS
    # a frame without a new sample still shows the last one: the same time
    assert live.update().status.sample_taken_ns == 1_033_334 * 1000 - OFFSET_NS


def test_no_offset_no_time_and_the_offset_in_force_is_used(character):
    live, drv, channels = pipeline(character)
    assert live.update().status.sample_taken_ns is None  # no sample yet
    drv.push(np.zeros(channels), t_us=5_000_000)
    assert live.update().status.sample_taken_ns is None  # no PING answered yet: not a guess
    drv.clock_offset_ns = OFFSET_NS  # the first PONG: the sample shown gets its time
    assert live.update().status.sample_taken_ns == 5_000_000_000 - OFFSET_NS
    drv.clock_offset_ns = None  # the device clock restarted: the offset is gone again
    assert live.update().status.sample_taken_ns is None


def test_a_pipeline_without_a_driver_has_no_sample_time(character):
    live = LivePipeline(character, None, pins={})
    assert live.update().status.sample_taken_ns is None
