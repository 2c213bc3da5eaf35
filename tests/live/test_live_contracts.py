"""The pipeline's typed contracts: the driver protocol (the real Driver and the test fake both
satisfy it), the reader pause around each update, events told apart by type, LinkState."""

from __future__ import annotations

import json

import numpy as np

from device.driver import Driver
from device.events import Disconnected, Reconnected
from rig.live import LinkState, LiveDriver, LivePipeline
from tests.support.fake_armature import FakeArmature
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import build_topology


def test_the_real_driver_and_the_test_fake_are_live_drivers():
    assert isinstance(Driver(FakeArmature().transport), LiveDriver)
    assert isinstance(ScriptedDriver(), LiveDriver)
    assert not isinstance(object(), LiveDriver)


def test_each_update_pauses_the_reader_once_and_resumes_it(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    for i in range(5):
        drv.push(np.full(topo.channel_count, 0.01 * i))
        live.update()
        assert drv.pauses == i + 1 and not drv.paused


def test_events_are_told_apart_by_their_type_not_their_name(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, filter_enabled=False, pins={})
    drv.push(np.zeros(topo.channel_count))
    assert live.update().status.link_state is LinkState.STREAMING

    class Disconnected_:  # noqa: N801 - named like the event, but is none
        pass

    Disconnected_.__name__ = "Disconnected"
    drv.put_event(Disconnected_())
    assert live.update().status.link_state is LinkState.STREAMING

    class Unplugged(Disconnected):  # a subclass is still a disconnect
        pass

    drv.put_event(Unplugged("cable"))
    drv.connected = False
    f = live.update()
    assert f.status.link_state is LinkState.UNPLUGGED
    assert f.status.state == "unplugged - holding last pose"
    drv.put_event(Reconnected(gap_s=1.0, lost_samples=3))
    drv.connected = True
    assert live.update().status.link_state is LinkState.RECONNECTING


def test_link_state_values_are_the_stats_json_values():
    assert json.dumps([LinkState.STREAMING, LinkState.NO_DEVICE]) == '["streaming", "no_device"]'
    assert {s.value for s in LinkState} == {
        "no_device", "connecting", "streaming", "holding", "stalled", "unplugged",
        "reconnecting", "failed",
    }  # fmt: skip


def test_a_failed_driver_is_failed(character):
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    drv.error = RuntimeError("the hub refused protocol 9")
    drv.connected = False
    status = live.update().status
    assert status.link_state is LinkState.FAILED
    assert status.state == "failed: the hub refused protocol 9"
