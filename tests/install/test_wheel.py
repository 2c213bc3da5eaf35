"""A normal install (the wheel, not `pip install -e`) works: it carries every file the package
reads at run time and the license, and the installed `rig` runs the viewer, records, replays
and finds its simulated armature from a folder outside the checkout, in an unactivated venv.
The venv has no extras, so `--video` reports the missing video extra."""

from __future__ import annotations

import json
import shutil
import subprocess
import tomllib
import zipfile
from pathlib import Path

import pytest
from PIL import Image

from tests.install.procs import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1200)]

VIDEO_MESSAGE = "rig: error: --video needs the video extra: pip install 'tangible-rig[video]'\n"


def _package_roots(source: Path) -> list[str]:
    """Top-level package folders the wheel is built from (pyproject's packages.find)."""
    config = tomllib.loads((source / "pyproject.toml").read_text())
    patterns = config["tool"]["setuptools"]["packages"]["find"]["include"]
    return sorted({p.rstrip("*").rstrip(".") for p in patterns})


def _rig(venv, tmp_path: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """`venv/bin/rig ARGS` from `tmp_path/outside` (not the checkout, which is not importable:
    no PYTHONPATH, the venv's bin not on PATH)."""
    cwd = tmp_path / "outside"
    cwd.mkdir(exist_ok=True)
    return subprocess.run(
        [str(venv.bin / "rig"), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=venv.env(tmp_path),
        timeout=timeout,
    )


def _ok(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, f"exit {done.returncode}\n{done.stdout[-2000:]}\n{done.stderr}"
    return done.stdout


def test_wheel_carries_every_package_file_and_the_license(built_wheel) -> None:
    source = built_wheel.source
    with zipfile.ZipFile(built_wheel.path) as whl:
        names = set(whl.namelist())
        dist_info = next(n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info"))
        license_text = whl.read(f"{dist_info}/licenses/LICENSE").decode()
        metadata = whl.read(f"{dist_info}/METADATA").decode()
    expected = {
        path.relative_to(source).as_posix()
        for root in _package_roots(source)
        for path in (source / root).rglob("*")
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc"
    }
    assert {"rig/view/shaders/mesh.vert", "rig/view/shaders/mesh.frag"} <= expected
    assert sorted(expected - names) == []
    assert license_text == (ROOT / "LICENSE").read_text()
    assert license_text.startswith("MIT License")
    assert "License-Expression: MIT" in metadata
    # ffmpeg only with the video extra; imageio not at all (never imported)
    requires = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    assert not [r for r in requires if "imageio" in r and "extra ==" not in r]
    assert [r for r in requires if "imageio-ffmpeg" in r and 'extra == "video"' in r]


def test_installed_wheel_runs_from_outside_the_checkout(wheel_venv, tmp_path) -> None:
    python = wheel_venv.bin / "python"
    where = subprocess.run(
        [
            str(python),
            "-c",
            "import rig, device, firmware; print(rig.__file__, device.__file__, firmware.__file__)",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=wheel_venv.env(tmp_path),
        timeout=60,
    )
    for path in _ok(where).split():
        assert Path(path).is_relative_to(wheel_venv.root), path
        assert not Path(path).is_relative_to(ROOT), path
    assert shutil.which("rig", path=wheel_venv.env(tmp_path)["PATH"]) is None

    out = tmp_path / "outside"
    # the default character alone (shaders, character data), then live from the simulator
    _ok(_rig(wheel_venv, tmp_path, "view", "default", "--offscreen", "--frames", "3",
             "--size", "160x120", "--snapshot", "rest.png"))  # fmt: skip
    assert (out / "rest.png").stat().st_size > 0
    _ok(_rig(wheel_venv, tmp_path, "view", "--mock", "--offscreen", "--frames", "10",
             "--size", "320x240", "--snapshot", "view.png"))  # fmt: skip
    with Image.open(out / "view.png") as image:
        assert image.size == (320, 240)
        colors = image.convert("RGB").getcolors(maxcolors=1 << 16)  # None: even more
        assert colors is None or len(colors) > 10  # the character was drawn, not just a clear
    assert "joints" in _ok(_rig(wheel_venv, tmp_path, "info", "default"))
    _ok(_rig(wheel_venv, tmp_path, "record", "--mock", "-o", "take.mcap", "--duration", "1"))
    _ok(_rig(wheel_venv, tmp_path, "play", "take.mcap", "--offscreen", "--frames", "10",
             "--size", "320x240", "--snapshot", "play.png"))  # fmt: skip
    assert (out / "play.png").stat().st_size > 0
    assert "health" in _ok(_rig(wheel_venv, tmp_path, "session", "info", "take.mcap"))
    assert list((tmp_path / "tmp").iterdir()) == []  # the simulators cleaned up


def test_unactivated_venv_finds_its_micropython(wheel_venv, tmp_path) -> None:
    path = wheel_venv.env(tmp_path)["PATH"]
    assert shutil.which("micropython", path=path) is None  # only the venv's one exists
    assert (wheel_venv.bin / "micropython").is_file()
    done = _rig(wheel_venv, tmp_path, "monitor", "--mock", "--json", "--duration", "2")
    lines = [json.loads(line) for line in _ok(done).splitlines()]
    assert lines and lines[-1]["rate_hz"] > 100 and len(lines[-1]["modules"]) == 21


def test_video_without_the_extra_says_what_to_install(wheel_venv, tmp_path) -> None:
    probe = subprocess.run(
        [str(wheel_venv.bin / "python"), "-c", "import imageio_ffmpeg"],
        capture_output=True,
        cwd=tmp_path,
        env=wheel_venv.env(tmp_path),
        timeout=60,
    )
    assert probe.returncode != 0  # the plain install has no ffmpeg
    for args in (
        ["view", "--mock", "--offscreen", "--frames", "2", "--video", "v.mp4"],
        ["play", "no-such-take.mcap", "--offscreen", "--video", "v.mp4"],
    ):
        done = _rig(wheel_venv, tmp_path, *args, timeout=60)
        assert (done.returncode, done.stderr) == (2, VIDEO_MESSAGE)
    assert list((tmp_path / "tmp").iterdir()) == []  # checked before starting a simulator
