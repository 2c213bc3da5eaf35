"""Why the live pipeline is not streaming (issue 8 #22): samples the driver ignores because
they do not fit the topology put a reason on the status (the HUD and --stats show it).

Driven through the real Driver reading a fake hub whose SAMPLE frames are rewritten on the
wire, so the reason comes from what the driver itself reports (LinkStats.stale_*)."""

from __future__ import annotations

import time
from dataclasses import replace

import pytest

from device.driver import Driver
from device.messages import SampleMessage, decode_message, encode_message
from rig.character import Character
from rig.live import LivePipeline
from rig.skeleton import Skeleton
from tests.support.fake_armature import FakeArmature


def _character() -> Character:
    sk = Skeleton.from_world_positions(["root", "tip"], [-1, 0], [[0, 0, 0], [0, 1, 0]])
    return Character("test", sk, [])


def _rewrite_samples(drop_channels: int = 0, generation_delta: int = 0):
    """A payload filter making every SAMPLE another layout than the topology announced."""

    def rewrite(payload: bytes) -> bytes:
        msg = decode_message(payload)
        if not isinstance(msg, SampleMessage):
            return payload
        n = len(msg.counts) - drop_channels
        return encode_message(
            replace(
                msg,
                topology_generation=msg.topology_generation + generation_delta,
                counts=msg.counts[:n],
                faults=msg.faults[:n],
            )
        )

    return rewrite


def _status_when(live: LivePipeline, predicate, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while True:
        status = live.update().status
        if predicate(status) or time.monotonic() > deadline:
            return status
        time.sleep(0.05)


@pytest.mark.parametrize(
    "rewrite, expected",
    [
        (dict(drop_channels=1), "they have {c1} channels, topology #{g} has {c}"),
        (dict(generation_delta=5), "they are for topology #{g5}, not #{g}"),
    ],
)
def test_ignored_samples_say_what_does_not_fit(rewrite, expected) -> None:
    device = FakeArmature()
    device.payload_filter = _rewrite_samples(**rewrite)
    with Driver(device.transport, rate_hz=200) as driver:
        live = LivePipeline(_character(), driver)
        try:
            status = _status_when(live, lambda s: "ignored" in s.reason)
        finally:
            live.close()
        topo = driver.topology
    assert status.state == "connecting"
    c, g = topo.channel_count, topo.generation
    assert status.reason.endswith(expected.format(c=c, c1=c - 1, g=g, g5=g + 5))
    assert status.reason.split()[0].isdigit()  # how many were ignored


def test_no_reason_once_samples_fit() -> None:
    device = FakeArmature()
    with Driver(device.transport, rate_hz=200) as driver:
        live = LivePipeline(_character(), driver)
        try:
            status = _status_when(live, lambda s: s.state == "streaming")
        finally:
            live.close()
    assert status.state == "streaming" and status.reason == ""
