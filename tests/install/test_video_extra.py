"""`--video` needs the optional `video` extra (imageio-ffmpeg); without it `rig view` and
`rig play` say what to install, before they open a device, a take or a window."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.install.procs import rig_env, sim_folders

MESSAGE = "rig: error: --video needs the video extra: pip install 'tangible-rig[video]'\n"

# `rig` in an interpreter where imageio-ffmpeg cannot be imported (None in sys.modules makes
# every import of it fail), the way it is when the extra was not installed.
WITHOUT_FFMPEG = (
    "import sys; sys.modules['imageio_ffmpeg'] = None; "
    "from rig.cli import main; sys.argv[0] = 'rig'; sys.exit(main())"
)


@pytest.mark.parametrize(
    "args",
    [
        ["view", "--mock", "--offscreen", "--frames", "2", "--video", "out.mp4"],
        ["view", "--mock", "--video", "out.mp4"],  # also before the display and option checks
        ["play", "missing.mcap", "--offscreen", "--frames", "2", "--video", "out.mp4"],
    ],
)
def test_video_without_the_video_extra_is_a_clear_error(tmp_path, args) -> None:
    env = rig_env(tmp_path, DISPLAY=None, WAYLAND_DISPLAY=None)
    done = subprocess.run(
        [sys.executable, "-c", WITHOUT_FFMPEG, *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=60,
    )
    assert (done.returncode, done.stderr) == (2, MESSAGE)
    assert sim_folders(tmp_path / "tmp") == []  # no simulator was started
    assert not (tmp_path / "out.mp4").exists()


def test_video_with_the_extra_passes_the_check(tmp_path) -> None:
    """The [test] extra brings the video extra: the take is the first thing found wrong."""
    done = subprocess.run(
        [sys.executable, "-m", "rig", "play", "missing.mcap", "--offscreen", "--video", "o.mp4"],
        capture_output=True,
        text=True,
        env=rig_env(tmp_path),
        cwd=tmp_path,
        timeout=60,
    )
    assert done.returncode == 2
    assert "missing.mcap" in done.stderr and "extra" not in done.stderr
