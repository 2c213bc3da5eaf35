"""`rig play` through the real replay transport, driver, live pipeline and viewer: a paused
start shows its pose (issue 8 #15), offscreen playback and --video are frame-exact (#16), the
HUD shows why a take never streams (#22), the take's sample rate and a rate for short runs
(#25)."""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main
from tests.support.cli import rig, rig_env
from tests.support.synth import (
    hello_payload,
    sample_payload,
    topology_payloads,
    write_humanoid_take,
)


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    """3 s of the humanoid moving, 1 kHz: sample i (sequence i) is at take time i ms."""
    path = tmp_path_factory.mktemp("play") / "humanoid.mcap"
    write_humanoid_take(path, 3.0)
    return path


@pytest.fixture(scope="module")
def mismatched_take(tmp_path_factory) -> Path:
    """A take whose samples carry 4 channels while its topology has 3: none can be used."""
    from device.recording import SessionWriter

    path = tmp_path_factory.mktemp("bad") / "mismatch.mcap"
    t0 = 5_000_000_000
    writer = SessionWriter(path, metadata={"character": {"path": "default"}})
    writer.add_frame(hello_payload(), t0)
    for p in topology_payloads(1, 3):
        writer.add_frame(p, t0 + 1000)
    for i in range(1500):
        writer.add_frame(sample_payload(i, 1, 4), t0 + 1_000_000 + i * 1_000_000)
    writer.close()
    return path


class Captured:
    """The LivePipeline and Viewer a `rig play` run made (the real ones, wrapped)."""

    def __init__(self, monkeypatch) -> None:
        import rig.live
        import rig.view.app

        self.pipelines: list = []
        self.viewers: list = []
        real_pipeline = rig.live.LivePipeline
        real_init = rig.view.app.Viewer.__init__

        def pipeline(*args, **kwargs):
            made = real_pipeline(*args, **kwargs)
            self.pipelines.append(made)
            return made

        def viewer_init(viewer, *args, **kwargs):
            real_init(viewer, *args, **kwargs)
            self.viewers.append(viewer)

        monkeypatch.setattr(rig.live, "LivePipeline", pipeline)
        monkeypatch.setattr(rig.view.app.Viewer, "__init__", viewer_init)

    @property
    def sequence(self) -> int:
        """The sequence number of the sample the last run's last frame showed."""
        return int(self.pipelines[-1].frame.sample.sequence)

    def hud(self) -> str:
        """The last run's HUD text."""
        return "\n".join(text for text, _ in self.viewers[-1].status_lines())


def play(capsys, *args: str) -> str:
    """`rig play ARGS` in this process; returns what it printed on stderr."""
    capsys.readouterr()
    assert main(["play", *map(str, args)]) == 0
    return capsys.readouterr().err


def picture(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"))


def video_frames(path: Path) -> list[bytes]:
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    next(reader)  # the metadata
    return list(reader)


class BusyThread:
    """A pure-Python thread spinning for the GIL: what a loaded machine does to the replay's
    reader and frame loop (a wall-clock replay then ends at another position every run)."""

    def __enter__(self) -> BusyThread:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        return self

    def _spin(self) -> None:
        x = 0
        while not self._stop.is_set():
            for _ in range(20_000):
                x += 1

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def test_offscreen_playback_is_frame_exact_and_reproducible(take, tmp_path, capsys, monkeypatch):
    """Frame k shows take time start + k / fps: 24 frames at 30 fps from 0.5 s end at 1.3 s
    (printed, in --stats and in the snapshot, all the same), and two runs, one of them on a
    loaded interpreter, write the same pictures and video."""
    frames, fps, start = 24, 30, 0.5
    common = (
        "--offscreen",
        "--frames",
        frames,
        "--fps",
        fps,
        "--start",
        start,
        "--size",
        "160x120",
    )
    got = Captured(monkeypatch)
    play(capsys, take, *common, "--snapshot", tmp_path / "a.png", "--video", tmp_path / "a.mp4",
         "--stats", tmp_path / "a.json")  # fmt: skip
    end = start + frames / fps
    # the snapshot frame shows exactly the samples up to 1.3 s (sample i at i ms)
    assert got.sequence == round(end * 1000)
    stats = json.loads((tmp_path / "a.json").read_text())
    assert stats["states"] == [["streaming", 0]]
    assert stats["playback"]["position_s"] == pytest.approx(end, abs=1e-9)
    assert stats["playback"]["frame_exact"] is True
    with BusyThread():
        err = play(capsys, take, *common, "--snapshot", tmp_path / "b.png",
                   "--video", tmp_path / "b.mp4")  # fmt: skip
    assert f"rig play: {frames} frames, position {end:.3f} s of" in err
    assert got.sequence == round(end * 1000)
    np.testing.assert_array_equal(picture(tmp_path / "a.png"), picture(tmp_path / "b.png"))
    a, b = video_frames(tmp_path / "a.mp4"), video_frames(tmp_path / "b.mp4")
    assert len(a) == len(b) == frames
    assert a == b
    assert a[0] != a[-1]  # the take moves: the frames are not all one picture


def test_frame_k_shows_take_time_start_plus_k_over_fps(take, capsys, monkeypatch):
    """The sample each frame shows, frame by frame (also with the HUD's 4 Hz refresh, keys
    and speed in play): paused frames hold, speed x2 moves two frame periods."""
    import rig.view.app

    shown: list[int] = []
    real_done = rig.view.app.Viewer.frame_done

    def frame_done(viewer, *args, **kwargs):
        shown.append(int(viewer.frame.sample.sequence))
        return real_done(viewer, *args, **kwargs)

    monkeypatch.setattr(rig.view.app.Viewer, "frame_done", frame_done)
    with BusyThread():
        play(capsys, take, "--offscreen", "--frames", 12, "--fps", 50, "--size", "96x64",
             "--keys", "4:space,6:space,8:]")  # fmt: skip
    # 50 fps = 20 ms a frame; paused for frames 4-5 (after frame 4 the playhead stays)
    assert shown == [0, 20, 40, 60, 80, 80, 80, 100, 120, 160, 200, 240]


def test_paused_start_shows_the_pose_there(take, tmp_path, capsys, monkeypatch):
    """`--paused --start T` streams from the first frame, showing the sample at T (not the
    rest pose and "take: connecting" until a key is pressed), and a paused take is never
    "stalled" (its clock is the take's)."""
    got = Captured(monkeypatch)
    play(capsys, take, "--offscreen", "--paused", "--start", "1.25", "--frames", 40,
         "--size", "96x64", "--stats", tmp_path / "s.json")  # fmt: skip
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["states"] == [["streaming", 0]] and stats["state"] == "streaming"
    assert stats["playback"]["position_s"] == pytest.approx(1.25)
    assert got.sequence == 1250
    hud = got.hud()
    assert "take: streaming" in hud and "paused" in hud


def test_paused_start_shows_the_pose_in_a_window(take, tmp_path, x_display):
    """The same in a window (wall-clock playback): streaming from the first frame at T, and
    still "streaming" (not "stalled - holding last pose") a second later."""
    env = rig_env(DISPLAY=x_display, WAYLAND_DISPLAY=None, RIG_CONFIG_DIR=str(tmp_path))
    result = rig("play", take, "--paused", "--start", "1.25", "--exit-after", "1.5",
                 "--size", "320x200", "--stats", "s.json", cwd=tmp_path, env=env, timeout=180)  # fmt: skip
    assert result.returncode == 0, result.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["states"] == [["streaming", 0]]
    assert stats["playback"]["frame_exact"] is False
    assert stats["playback"]["position_s"] == pytest.approx(1.25, abs=0.0015)


def test_hud_shows_the_takes_sample_rate(take, capsys, monkeypatch):
    """A paused replay receives no samples, and a frame-exact one receives them in bursts:
    the HUD shows the rate the take was recorded at."""
    got = Captured(monkeypatch)
    play(capsys, take, "--offscreen", "--paused", "--frames", 2, "--size", "96x64")
    assert re.search(r"sample rate +1000 Hz \(take\)", got.hud()), got.hud()


def test_a_take_whose_samples_never_fit_says_why(mismatched_take, tmp_path, capsys, monkeypatch):
    """Samples with another channel count than the topology's are all ignored by the driver:
    the state stays "connecting", and the HUD and --stats say why."""
    got = Captured(monkeypatch)
    play(capsys, mismatched_take, "--offscreen", "--frames", 30, "--size", "96x64",
         "--stats", tmp_path / "s.json")  # fmt: skip
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["state"] == "connecting"
    assert re.fullmatch(
        r"\d+ samples ignored: they have 4 channels, topology #1 has 3", stats["reason"]
    ), stats["reason"]
    assert "take: connecting" in got.hud() and stats["reason"] in got.hud()


@pytest.mark.parametrize("frames,expect", [(3, r"3 frames, \d+\.\d fps"), (1, "1 frames, fps n/a")])
def test_a_short_run_reports_the_rate_of_the_frames_drawn(frames, expect, capsys):
    """`--frames 3` used to print "0.0 fps" (the first two frames are not measured)."""
    capsys.readouterr()
    assert main(["view", "--offscreen", "--frames", str(frames), "--size", "96x64"]) == 0
    err = capsys.readouterr().err
    assert re.search(expect, err), err
    assert "0.0 fps" not in err


@pytest.mark.parametrize(
    "args,words",
    [(("--start", "7"), "outside the take"), (("--start", "-1"), "outside the take"),
     (("--fps", "-5"), "--fps")],
)  # fmt: skip
def test_bad_playback_options_are_one_line_errors(take, capsys, args, words):
    capsys.readouterr()
    assert main(["play", str(take), "--offscreen", "--frames", "1", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error:") and words in err and len(err.strip().splitlines()) == 1
