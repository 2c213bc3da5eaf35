"""The viewer's two latencies (rig.view.stats): device-to-frame (from when the device took the
sample: its device time through the driver's clock offset) and receive-to-frame (from the
driver's receive stamp), both to the frame's completion; n/a without a clock offset and for
a take's playback; both in the HUD and under stable keys in the --stats JSON."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from rig.cli import main
from rig.live import LivePipeline
from rig.view.app import FrameStats, Viewer, ViewOptions
from tests.support.cli import rig
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import build_topology, humanoid_character
from tests.support.synth import write_humanoid_take

MS = 1_000_000
SIZE = (160, 90)
LATENCY_KEYS = (
    "device_to_frame_ms_p50", "device_to_frame_ms_p99", "device_to_frame_samples",
    "device_to_frame_unavailable", "receive_to_frame_ms_p50", "receive_to_frame_ms_p99",
    "device_to_receive_ms_p50", "device_to_receive_ms_p99", "render_ms_p50", "render_ms_p99",
    "latency_ms_p50", "latency_ms_p99",
)  # fmt: skip


def latency_line(viewer: Viewer) -> str:
    lines = [text for text, _ in viewer.status_lines() if text.startswith("latency")]
    assert len(lines) == 1, viewer.status_lines()
    return lines[0]


@pytest.fixture
def live_viewer(gl):
    """A viewer of a live pipeline on a scripted driver (no warm-up frames in its stats)."""
    character = humanoid_character()
    topo, names = build_topology()
    drv = ScriptedDriver(topo)
    live = LivePipeline(character, drv, module_names=names, pins={})
    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    viewer = Viewer(gl, character, live, ViewOptions(size=SIZE))
    viewer.stats = FrameStats(warmup=0)
    yield viewer, drv, topo.channel_count
    viewer.release()
    fbo.release()
    live.close()


def show(viewer: Viewer, drv: ScriptedDriver, channels: int, device_ms: float, receive_ms: float):
    """One frame showing a new sample that completes `device_ms` after the device took it and
    `receive_ms` after the driver received it; returns (draw_ns, done_ns)."""
    offset = drv.clock_offset_ns or 0
    taken = time.monotonic_ns() - 2 * MS  # the device took it 2 ms ago (host clock)
    t_us, rest = divmod(taken + offset, 1000)
    taken -= rest  # a whole device microsecond
    done = taken + round(device_ms * MS)
    drv.push(np.zeros(channels), t_us=t_us, host_ns=done - round(receive_ms * MS))
    draw_ns = viewer.draw(SIZE)
    viewer.frame_done(draw_ns, done)
    return draw_ns, done


def test_frame_stats_record_device_to_frame_only_with_a_device_time():
    stats = FrameStats(capacity=4, warmup=0)
    topo, _ = build_topology()
    drv = ScriptedDriver(topo)
    angles = np.zeros(topo.channel_count)
    sample = drv.make_sample(angles, host_ns=8 * MS)
    stats.add(0, 1 * MS, 10 * MS, sample, sample_taken_ns=None)  # no clock offset
    np.testing.assert_allclose(stats.latencies(), [2.0])
    assert len(stats.device_latencies()) == 0
    stats.add(20 * MS, 21 * MS, 30 * MS, sample, sample_taken_ns=5 * MS)  # the same sample
    assert len(stats.device_latencies()) == 0 and len(stats.latencies()) == 1
    np.testing.assert_allclose(stats.render_times(), [9.0, 9.0])
    for i in range(6):  # new samples; the rings keep the last 4 without growing
        new = drv.make_sample(angles, host_ns=0)  # the next sequence number
        done = (40 + 10 * i) * MS
        stats.add(done - 5 * MS, done - 4 * MS, done, new, sample_taken_ns=done - (i + 1) * MS)
    np.testing.assert_allclose(stats.device_latencies(), [3.0, 4.0, 5.0, 6.0])
    np.testing.assert_allclose(stats.device_latencies(last=2), [5.0, 6.0])


def test_device_to_frame_is_completion_minus_the_device_time_on_the_host_clock(live_viewer):
    viewer, drv, channels = live_viewer
    drv.clock_offset_ns = -12_345_678_901  # device clock minus host clock
    device_ms, receive_ms = [60.0, 50.0, 70.0], [58.0, 48.0, 68.0]
    render = []
    for d, r in zip(device_ms, receive_ms, strict=True):
        draw_ns, done = show(viewer, drv, channels, d, r)
        render.append((done - draw_ns) / MS)
    stats = viewer.stats
    np.testing.assert_allclose(stats.device_latencies(), device_ms, rtol=0, atol=1e-9)
    np.testing.assert_allclose(stats.latencies(), receive_ms, rtol=0, atol=1e-9)
    np.testing.assert_allclose(stats.render_times(), render, rtol=0, atol=1e-9)
    out = viewer.stats_dict()
    assert out["device_to_frame_ms_p50"] == pytest.approx(60.0)
    assert out["device_to_frame_ms_p99"] == pytest.approx(np.percentile(device_ms, 99))
    assert out["device_to_frame_samples"] == 3
    assert out["device_to_frame_unavailable"] == ""
    assert out["receive_to_frame_ms_p50"] == out["latency_ms_p50"] == pytest.approx(58.0)
    assert out["receive_to_frame_ms_p99"] == out["latency_ms_p99"]
    assert out["device_to_receive_ms_p50"] == 2.0  # the driver's LinkStats (the fake's)
    assert out["render_ms_p50"] == pytest.approx(np.median(render))
    json.dumps(out)  # JSON-ready
    assert latency_line(viewer) == (
        "latency ms p50/p99   device-to-frame 60.0 / 69.8   receive-to-frame 58.0 / 67.8"
    )
    # the same sample on the next frame is no new latency
    viewer.frame_done(viewer.draw(SIZE))
    assert len(stats.device_latencies()) == len(stats.latencies()) == 3


def test_without_a_clock_offset_device_to_frame_is_na(live_viewer):
    viewer, drv, channels = live_viewer
    assert drv.clock_offset_ns is None  # no PING answered yet
    for d in (30.0, 40.0):
        show(viewer, drv, channels, d, d - 5.0)
    out = viewer.stats_dict()
    assert set(LATENCY_KEYS) <= set(out)
    assert out["device_to_frame_ms_p50"] is None and out["device_to_frame_ms_p99"] is None
    assert out["device_to_frame_samples"] == 0
    assert out["device_to_frame_unavailable"] == "no clock offset yet: no PING answered"
    assert out["receive_to_frame_ms_p50"] == pytest.approx(30.0)
    assert latency_line(viewer) == (
        "latency ms p50/p99   device-to-frame n/a (no clock offset yet: no PING answered)"
        "   receive-to-frame 30.0 / 34.9"
    )
    drv.clock_offset_ns = 987_654_321  # the first PONG: measured from the next sample on
    show(viewer, drv, channels, 45.0, 44.0)
    assert viewer.stats_dict()["device_to_frame_ms_p50"] == pytest.approx(45.0)
    assert "device-to-frame 45.0 / 45.0" in latency_line(viewer)


def test_a_takes_playback_has_no_device_to_frame(tmp_path, capsys):
    """`rig play --stats`: a recording's device clock is not now; the keys are there, n/a."""
    take = tmp_path / "take.mcap"
    write_humanoid_take(take, 1.0)
    args = ["play", str(take), "--offscreen", "--frames", "12", "--size", "96x64"]
    assert main([*args, "--stats", str(tmp_path / "s.json")]) == 0
    out = json.loads((tmp_path / "s.json").read_text())
    assert set(LATENCY_KEYS) <= set(out)
    assert out["device_to_frame_ms_p50"] is None and out["device_to_frame_samples"] == 0
    assert out["device_to_frame_unavailable"].startswith("playback")
    assert out["device_to_receive_ms_p50"] is None
    assert out["receive_to_frame_ms_p50"] is not None  # replayed sample -> its frame


def test_mock_run_reports_device_to_frame_from_the_real_clock_sync(tmp_path):
    """`rig view --mock`: the real driver's PING offset gives every run a device-to-frame
    figure, which includes the render time (the sample was taken before the frame began)."""
    r = rig("view", "--mock", "--offscreen", "--frames", "40", "--size", "160x90",
            "--stats", "s.json", cwd=tmp_path, timeout=180)  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "s.json").read_text())
    assert set(LATENCY_KEYS) <= set(out)
    assert out["device_to_frame_unavailable"] == ""
    assert out["device_to_frame_samples"] > 10
    assert 0.0 < out["device_to_frame_ms_p50"] <= out["device_to_frame_ms_p99"] < 1000.0
    assert out["render_ms_p50"] < out["device_to_frame_ms_p50"]
    assert out["receive_to_frame_ms_p50"] == out["latency_ms_p50"]
