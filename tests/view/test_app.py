"""The viewer's frame logic (keys, timeline, HUD text, stats) on an EGL context."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from rig.view.app import FrameStats, Viewer, ViewOptions
from rig.view.offscreen import run_offscreen
from rig.view.sources import AnimationSource, RestPoseSource


@pytest.fixture(scope="module")
def simple(assets):
    from rig.formats.gltf import load_gltf

    return load_gltf(assets / "gltf" / "RiggedSimple" / "glTF-Binary" / "RiggedSimple.glb")


@pytest.fixture(scope="module")
def humanoid():
    from rig.formats import default_character

    return default_character()


def make_viewer(gl, character, source, size=(640, 360), **kw):
    fbo = gl.simple_framebuffer(size)
    fbo.use()
    viewer = Viewer(gl, character, source, ViewOptions(size=size), **kw)
    viewer.draw(size)
    return viewer, fbo


def test_timeline_click_drag_and_playback_keys(gl, simple):
    source = AnimationSource(simple, simple.animations[0])
    viewer, fbo = make_viewer(gl, simple, source, playback=source)
    try:
        tx, ty, tw, th = viewer.timeline_rect()
        duration = source.duration_s
        assert duration > 0
        viewer.mouse_press(tx + tw * 0.5, ty + th / 2, 1)
        assert source.position_s == pytest.approx(duration * 0.5, abs=duration * 0.01)
        viewer.mouse_drag(tx + tw * 0.25, ty, -tw * 0.25, 0, 1)
        assert source.position_s == pytest.approx(duration * 0.25, abs=duration * 0.01)
        viewer.mouse_release(tx + tw * 0.25, ty, 1)
        yaw = viewer.camera.yaw
        viewer.mouse_drag(300, 100, 40, 0, 1)  # off the timeline: orbits, does not seek
        assert viewer.camera.yaw != yaw
        assert source.position_s == pytest.approx(duration * 0.25, abs=duration * 0.01)

        viewer.handle_key("space")
        assert source.paused
        at = source.position_s
        viewer.handle_key("right")
        assert source.position_s == pytest.approx(at + source.step_s)
        viewer.handle_key("home")
        assert source.position_s == 0.0
        viewer.handle_key("]")
        assert source.speed == 2.0
        lines = [t for t, _ in viewer.status_lines()]
        assert any(t.startswith("paused") and "x2" in t for t in lines)
    finally:
        viewer.release()
        fbo.release()


def test_paused_animation_holds_its_pose(gl, simple):
    source = AnimationSource(simple, simple.animations[0])
    source.seek(source.duration_s * 0.3)
    a = source.update(0).palette.copy()
    source.pause()
    b = source.update(10**9).palette.copy()
    np.testing.assert_array_equal(a, b)
    source.resume()
    source.update(2 * 10**9)
    c = source.update(int(2.4e9)).palette
    assert np.abs(c - b).max() > 1e-4


def test_keys_drive_the_live_pipeline(gl, humanoid):
    from rig.live import LivePipeline

    pipeline = LivePipeline(humanoid, None, calibration=False)
    viewer, fbo = make_viewer(gl, humanoid, pipeline)
    try:
        assert viewer.renderer.skinning == "lbs"
        viewer.handle_key("l")
        assert viewer.renderer.skinning == "dqs"
        before = pipeline.filter_enabled
        viewer.handle_key("f")
        assert pipeline.filter_enabled is not before
        names = viewer.pin_names()
        assert names, "the default humanoid has pins"
        active = viewer.active_pins()
        assert active, "the humanoid's feet are pinned to the floor by default"
        viewer.handle_key("p")
        assert viewer.active_pins() == []
        viewer.handle_key("p")  # back on: the same pins as before
        assert viewer.active_pins() == active
        first = names[0]
        was = pipeline.pins[first].enabled
        viewer.handle_key("1")
        assert pipeline.pins[first].enabled is not was
        viewer.handle_key("c")  # no device: a message on the HUD, not an exception
        assert "no device" in viewer.message
        viewer.handle_key("r")
        assert "not available" in viewer.message
        viewer.handle_key("k")
        assert viewer.show_skeleton
        viewer.draw()
        lines = [t for t, _ in viewer.status_lines()]
        assert any(t.startswith("device: no device") for t in lines)
        assert any("filter" in t and "pins" in t for t in lines)
    finally:
        viewer.release()
        fbo.release()


@dataclass
class Recorder:
    """A `rig.view.contracts.Recorder` (device.recording.SessionRecorder is the real one)."""

    recording: bool = False
    markers: list | None = None
    current_path: Path | None = None

    def toggle(self) -> None:
        self.recording = not self.recording

    def add_marker(self, label: str) -> None:
        self.markers = (self.markers or []) + [label]


def test_record_key_toggles_the_recorder_hook(gl, simple):
    recorder = Recorder()
    viewer, fbo = make_viewer(gl, simple, RestPoseSource(simple), recorder=recorder)
    try:
        viewer.handle_key("r")
        assert recorder.recording
        rec = [(t, c) for t, c in viewer.status_lines() if t.startswith("REC")]
        assert rec and rec[0][1] == (1.0, 0.35, 0.3, 1.0)
        viewer.handle_key("m")
        assert recorder.markers and len(recorder.markers) == 1
        viewer.handle_key("r")
        assert not recorder.recording
    finally:
        viewer.release()
        fbo.release()


@dataclass
class FakeSample:
    sequence: int
    host_time_ns: int


def test_frame_stats_latency_counts_new_samples_only():
    stats = FrameStats(capacity=8, warmup=1)
    ms = 1_000_000
    stats.add(0, 1 * ms, 2 * ms, FakeSample(1, 0))  # warm-up frame, not recorded
    stats.add(10 * ms, 11 * ms, 15 * ms, FakeSample(2, 9 * ms))
    stats.add(20 * ms, 21 * ms, 25 * ms, FakeSample(2, 9 * ms))  # same sample again
    stats.add(30 * ms, 32 * ms, 35 * ms, FakeSample(3, 28 * ms))
    np.testing.assert_allclose(stats.latencies(), [6.0, 7.0])
    np.testing.assert_allclose(stats.loop_times(), [1.0, 1.0, 2.0])
    np.testing.assert_allclose(stats.frame_times(), [10.0, 10.0])
    assert stats.fps == pytest.approx(100.0)
    for i in range(20):  # the ring buffer wraps without growing
        stats.add(i, i, 40 * ms + i * ms, FakeSample(10 + i, 39 * ms + i * ms))
    assert len(stats.latencies()) == 8


def test_snapshot_key_and_stats_file(gl, simple, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    stats = run_offscreen(
        simple,
        RestPoseSource(simple),
        ViewOptions(size=(320, 200), frames=5, fps=0, keys=[(2, "s")], stats=tmp_path / "s.json"),
        ctx=gl,
    )
    shots = sorted(Path(tmp_path).glob("rig-snapshot-*.png"))
    assert len(shots) == 1 and stats["snapshots"] == [str(shots[0])]
    assert (tmp_path / "s.json").exists() and stats["frames"] == 5


def test_a_motion_without_meshes_shows_its_skeleton(gl, assets):
    from rig.formats import load_character

    character = load_character(assets / "bvh" / "cmu" / "02_01.bvh")
    assert character.num_vertices == 0
    source = AnimationSource(character, character.animations[0])
    viewer, fbo = make_viewer(gl, character, source, playback=source)
    try:
        assert viewer.show_skeleton
        lower, upper = viewer.renderer.bounds
        assert upper[1] - lower[1] > 0.5  # the box of the skeleton (CMU units), not a point
        viewer.draw()
        image = np.frombuffer(fbo.read(components=3), dtype=np.uint8).reshape(360, 640, 3)
        yellow = (image[..., 0] > 200) & (image[..., 1] > 170) & (image[..., 2] < 120)
        assert yellow.sum() > 30
    finally:
        viewer.release()
        fbo.release()


def test_r_key_starts_and_saves_a_take_and_announces_it(gl, simple, tmp_path):
    from device.recording import SessionRecorder, Take

    paths = iter(tmp_path / f"take-{i}.mcap" for i in range(10))
    recorder = SessionRecorder(lambda: next(paths), metadata={"character": "simple"})
    said: list[str] = []
    fbo = gl.simple_framebuffer((640, 360))
    fbo.use()
    options = ViewOptions(size=(640, 360), announce=said.append)
    viewer = Viewer(gl, simple, RestPoseSource(simple), options, recorder=recorder)
    try:
        viewer.handle_key("r")
        assert recorder.recording
        rec = [t for t, _ in viewer.status_lines() if t.startswith("REC")]
        assert rec and "take-0.mcap" in rec[0]
        viewer.show_help = True
        viewer.draw((640, 360))  # the help lists R once, under Recording
        viewer.handle_key("m")
        viewer.handle_key("r")
        assert not recorder.recording
        assert said == [f"take saved: {tmp_path / 'take-0.mcap'}"]
        assert "take saved" in viewer.message
        with Take.open(tmp_path / "take-0.mcap") as take:
            assert take.recovery.complete
            assert [m.label for m in take.markers()] == ["marker 0"]
        assert not [t for t, _ in viewer.status_lines() if t.startswith("REC")]
    finally:
        recorder.stop()
        viewer.release()
        fbo.release()


def test_help_lists_each_key_once(gl, simple):
    source = AnimationSource(simple, simple.animations[0])
    viewer, fbo = make_viewer(gl, simple, source, playback=source, recorder=Recorder())
    try:
        viewer.show_help = True
        texts: list[str] = []
        batch = viewer.hud.batch
        original = batch.text

        def spy(x, y, text, color, shadow=True):
            texts.append(text)
            return original(x, y, text, color, shadow)

        batch.text = spy
        viewer.handle_key("h")  # off
        viewer.handle_key("h")  # on again: rebuilt with the spy
        viewer.draw((640, 360))
        assert texts.count("R") == 1 and texts.count("Space") == 1
        assert "Recording" in texts and "Playback" in texts
    finally:
        viewer.release()
        fbo.release()


def test_hud_shows_mapping_warnings(gl, humanoid):
    """Warnings of the live pipeline (a mapping file ignored after a hot-plug, an override for
    a module that is not plugged in) reach the HUD, each on one line."""
    from dataclasses import replace

    from rig.live import LivePipeline

    long_warning = "mapping file ignored: my.toml:3 (joints.l_elbow.gain): " + "x" * 200

    class WarningPipeline(LivePipeline):
        """The live pipeline, its frames' status carrying one long warning."""

        def update(self, now_ns=None):
            frame = super().update(now_ns)
            return replace(frame, status=replace(frame.status, warnings=(long_warning,)))

    viewer, fbo = make_viewer(gl, humanoid, WarningPipeline(humanoid, None, calibration=False))
    try:
        viewer.draw()
        warnings = [t for t, _ in viewer.status_lines() if t.startswith("warning:")]
        assert len(warnings) == 1
        assert warnings[0].startswith("warning: mapping file ignored: my.toml:3")
        assert len(warnings[0]) < 110
    finally:
        viewer.release()
        fbo.release()
