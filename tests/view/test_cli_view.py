"""`rig view` end to end, each run in a subprocess (EGL offscreen, or a real window under Xvfb:
EGL and GLX never share a process)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.support.cli import rig, rig_env


def rig_view(*args: str, cwd: Path, env: dict | None = None, timeout: float = 120.0):
    """`rig view ARGS` in `cwd`, the environment changed by `env` (None: unset)."""
    return rig("view", *args, cwd=cwd, env=rig_env(**(env or {})), timeout=timeout)


def no_display_env() -> dict:
    return {"DISPLAY": None, "WAYLAND_DISPLAY": None}


def check_picture(path: Path, size=(1280, 720)) -> np.ndarray:
    image = np.asarray(Image.open(path).convert("RGB"))
    assert image.shape == (size[1], size[0], 3)
    # a lit character (bright pixels) over a dark background, and HUD text (near white)
    assert (image.max(axis=2) > 150).sum() > 500
    assert image.std() > 10
    hud = image[10:80, 10:300]
    assert (hud.min(axis=2) > 200).sum() > 50, "HUD text"
    return image


def test_mock_offscreen_snapshot_and_stats(tmp_path):
    r = rig_view(
        "--mock", "--offscreen", "--frames", "30", "--snapshot", "x.png", "--stats", "s.json",
        cwd=tmp_path, env=no_display_env(), timeout=180,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    check_picture(tmp_path / "x.png")
    stats = json.loads((tmp_path / "s.json").read_text())
    for key in (
        "frames", "fps", "device_rate_hz", "latency_ms_p50", "latency_ms_p99", "dropped",
        "loop_ms_p50", "loop_ms_p99", "frame_ms_p50", "connected", "state", "states",
    ):  # fmt: skip
        assert key in stats, key
    assert stats["frames"] == 30
    assert 1.0 < stats["fps"] < 1000.0
    assert stats["connected"] is True
    assert stats["state"].startswith("streaming")
    assert 100.0 < stats["device_rate_hz"] < 2000.0
    assert stats["latency_samples"] > 10
    assert 0.0 < stats["latency_ms_p50"] <= stats["latency_ms_p99"] < 1000.0
    assert 0.0 <= stats["loop_ms_p50"] <= stats["loop_ms_p99"]
    assert stats["dropped"] >= 0


def test_no_display_is_a_one_line_error_pointing_to_offscreen(tmp_path):
    start = time.monotonic()
    r = rig_view("--mock", cwd=tmp_path, env=no_display_env(), timeout=60)
    assert r.returncode != 0
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("rig: error:") and "--offscreen" in lines[0]
    assert "Traceback" not in r.stderr
    assert time.monotonic() - start < 30  # fails before starting any device


def test_unreachable_display_is_a_clear_error(tmp_path):
    r = rig_view("--frames", "3", cwd=tmp_path, env={"DISPLAY": ":4242", "WAYLAND_DISPLAY": None})
    assert r.returncode == 2
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "could not open a window on :4242" in lines[0], r.stderr
    assert "--offscreen" in lines[0]


def test_character_alone_plays_its_animation(tmp_path, assets):
    glb = assets / "gltf" / "RiggedFigure" / "glTF-Binary" / "RiggedFigure.glb"
    r = rig_view(
        str(glb), "--offscreen", "--frames", "6", "--size", "320x240", "--fps", "0",
        "--snapshot", "a.png", "--stats", "s.json", cwd=tmp_path, env=no_display_env(),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    image = np.asarray(Image.open(tmp_path / "a.png"))
    assert image.shape[:2] == (240, 320)
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["character"] and stats["vertices"] > 100 and stats["connected"] is False


def test_video_and_scripted_keys(tmp_path):
    r = rig_view(
        "--offscreen", "--frames", "12", "--size", "320x240", "--fps", "0", "--video", "v.mp4",
        "--keys", "3:l,4:k", "--stats", "s.json", cwd=tmp_path, env=no_display_env(),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    meta = next(reader)
    frames = sum(1 for _ in reader)
    assert tuple(meta["size"]) == (320, 240) and frames == 12
    assert json.loads((tmp_path / "s.json").read_text())["skinning"] == "dqs"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size", "12"], "size must look like"),
        (["--offscreen", "--frames", "0"], "--frames must be at least 1"),
        (["missing-character.glb", "--offscreen"], "missing-character.glb"),
        (["--video", "v.mp4"], "--offscreen"),
        (["--offscreen", "--mapping", "m.toml"], "add --mock or --port"),
    ],
)
def test_bad_arguments_are_clear_errors(tmp_path, args, message):
    r = rig_view(
        *args, cwd=tmp_path, env={"DISPLAY": ":0"} if "--video" in args else no_display_env()
    )
    assert r.returncode != 0
    assert message in r.stderr and "Traceback" not in r.stderr


def test_window_under_xvfb_draws_frames_and_exits(tmp_path, x_display):
    r = rig_view(
        "--mock", "--frames", "40", "--stats", "s.json", "--snapshot", "w.png", "--keys", "5:l",
        cwd=tmp_path, env={"DISPLAY": x_display, "WAYLAND_DISPLAY": None}, timeout=180,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["frames"] == 40 and stats["fps"] > 1.0
    assert stats["size"] == [1280, 720] and stats["skinning"] == "dqs"
    assert stats["connected"] and stats["state"].startswith("streaming")
    check_picture(tmp_path / "w.png")


def test_window_without_device_exits_after_seconds(tmp_path, x_display):
    r = rig_view(
        "--exit-after", "1.0", "--size", "640x360", "--stats", "s.json",
        cwd=tmp_path, env={"DISPLAY": x_display}, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["frames"] > 3 and stats["connected"] is False


def test_view_a_running_rig_sim_by_its_serial_number(tmp_path):
    import secrets

    serial = f"VIEWTEST{secrets.token_hex(3).upper()}"
    env = rig_env()
    sim = subprocess.Popen(
        [sys.executable, "-m", "rig", "sim", "--serial", serial, "--motion", "wave"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        first = sim.stdout.readline()  # the port path, once the firmware is up
        assert first.startswith("/dev/"), first
        r = rig_view(
            "--port", f"sim:{serial}", "--offscreen", "--frames", "30", "--size", "320x240",
            "--stats", "s.json", cwd=tmp_path, env=no_display_env(),
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        stats = json.loads((tmp_path / "s.json").read_text())
        assert stats["connected"] and stats["state"].startswith("streaming")
        assert stats["latency_samples"] > 5
    finally:
        sim.terminate()
        sim.wait(timeout=20)


def test_r_key_records_a_take_mid_session(tmp_path):
    """R at frame 20 starts a take (the device is streaming by then), R at frame 70 saves it:
    the file is a take that begins with the device's HELLO and its topology."""
    from device.recording import Take

    r = rig_view(
        "--mock", "--offscreen", "--frames", "90", "--fps", "30", "--size", "320x180",
        "--keys", "20:r,70:r", "--record-dir", "takes", cwd=tmp_path, env=no_display_env(),
        timeout=180,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    takes = sorted((tmp_path / "takes").glob("take-*.mcap"))
    assert len(takes) == 1, (takes, r.stderr)
    assert f"take saved: {takes[0]}" in r.stderr or f"take saved: takes/{takes[0].name}" in r.stderr
    assert not list(tmp_path.glob("*.mcap"))  # --record-dir, not the current folder
    with Take.open(takes[0]) as take:
        assert take.recovery.complete
        assert take.hello_frame is not None
        assert take.topologies and len(take.topologies[0].modules) > 0
        assert sum(1 for _ in take.iter_frames()) > 100  # ~1.7 s of a 1 kHz stream
        assert take.duration_s > 0.5


def test_a_take_still_running_at_exit_is_finished_and_reported(tmp_path):
    r = rig_view(
        "--mock", "--offscreen", "--frames", "40", "--fps", "30", "--size", "160x120",
        "--keys", "15:r", cwd=tmp_path, env=no_display_env(), timeout=180,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    takes = list(tmp_path.glob("take-*.mcap"))
    assert len(takes) == 1 and "take saved:" in r.stderr
    from device.recording import Take

    with Take.open(takes[0]) as take:
        assert take.recovery.complete and take.hello_frame is not None
