"""A device reboot mid-take (a new HELLO while streaming, sequence and clock restarting):
replay hands it to the driver as a live reboot, `rig session info` lists it."""

from __future__ import annotations

import numpy as np
import pytest

from device.recording import SessionWriter, decode_take
from rig.session import export_take, format_info, session_info
from tests.session.helpers import Replay, expected_samples, key
from tests.support.synth import T0, hello_payload, sample_payload, topology_payloads
from tests.support.waiting import wait_for

PER_BOOT = 800
REBOOT_NS = T0 + 1_000_000 + PER_BOOT * 1_000_000 + 50_000_000  # 50 ms of silence


def _hello(patch: int) -> bytes:
    return hello_payload(firmware_patch=patch, device_name="hub")


@pytest.fixture(scope="module")
def reboot_take(tmp_path_factory):
    """HELLO (firmware 1.2.3), topology, 800 samples; the device reboots into firmware 1.2.4
    (new HELLO; the live driver asked for the topology again), 800 samples from sequence 0."""
    path = tmp_path_factory.mktemp("reboot") / "reboot.mcap"
    frames = [(T0, _hello(3))] + [(T0 + 1000, p) for p in topology_payloads(1, 3)]
    frames += [(T0 + 1_000_000 + i * 1_000_000, sample_payload(i)) for i in range(PER_BOOT)]
    frames.append((REBOOT_NS, _hello(4)))
    frames += [(REBOOT_NS + 2000, p) for p in topology_payloads(1, 3)]
    first = REBOOT_NS + 1_000_000
    frames += [(first + i * 1_000_000, sample_payload(i)) for i in range(PER_BOOT)]
    writer = SessionWriter(path, metadata={"character": {"path": "default"}})
    for k, (t, p) in enumerate(frames):
        writer.add_frame(p, t)
        if k % 50 == 0:
            writer.flush()
    writer.close()
    return path, expected_samples(frames)


def test_session_info_lists_the_reboot_and_counts_no_loss(reboot_take):
    path, _ = reboot_take
    info = session_info(path)
    assert info.reboots == [{"time_s": pytest.approx((REBOOT_NS - T0 - 1_000_000) / 1e9)}]
    assert info.sample_count == 2 * PER_BOOT
    assert info.gaps == [] and info.lost_samples == 0
    assert info.stale_samples == 0
    text = format_info(info)
    assert "reboots     1" in text and "rebooted" in text


def test_decoding_splits_the_take_at_the_reboot(reboot_take):
    from device.recording import Take

    path, _ = reboot_take
    with Take.open(path) as take:
        decoded = decode_take(take)
    assert [len(s.samples) for s in decoded.segments] == [PER_BOOT, PER_BOOT]
    assert [s.after_reboot for s in decoded.segments] == [False, True]
    assert decoded.reboots == [REBOOT_NS]


def test_replay_hands_the_reboot_to_the_driver(reboot_take):
    path, expected = reboot_take
    with Replay(path, speed=8.0) as r:
        assert r.driver.hello.firmware_patch == 3
        wait_for(lambda: r.transport.finished, what="the end of the take")
        wait_for(lambda: len(r.samples) >= len(expected), 2.0, "the last samples")
        stats = r.driver.stats()
        # the driver saw the new HELLO as it does live: it now talks to firmware 1.2.4
        assert r.driver.hello.firmware_patch == 4
        assert r.driver.connected
    assert [key(s) for s in r.samples] == expected
    assert stats.dropped == 0 and stats.reconnects == 0 and stats.stale == 0


def test_export_runs_across_the_reboot(reboot_take, tmp_path):
    path, _ = reboot_take
    out = tmp_path / "reboot.csv"
    result = export_take(path, out, fps=50, use_filter=True, progress=False)
    values = np.loadtxt(out, delimiter=",", skiprows=1)
    assert result.frames == len(values) > 80
    assert np.isfinite(values).all()
