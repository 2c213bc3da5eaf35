"""Fixtures of the viewer tests: a display for window tests (`x_display`: `rig view` runs in a
subprocess there, since the EGL context `gl` of tests/conftest.py lives in this process), the
twisted-cylinder rig, and an empty config folder for every test.

Where EGL or Xvfb is missing the tests that need them skip, and under CI (.ci/run sets CI)
tests/conftest.py turns those skips into failures."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from rig.character import Character
from tests.support.characters import cylinder_character


@pytest.fixture(autouse=True)
def _empty_config(cfg: Path) -> Path:
    return cfg


@pytest.fixture(autouse=True)
def _cor_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Centers of rotation a test makes (skinning "cor") go to its own folder, not the
    user's cache (rig.deform.cor.CACHE_ENV)."""
    monkeypatch.setenv("RIG_COR_CACHE", str(tmp_path / "cor"))
    return tmp_path / "cor"


@pytest.fixture(scope="session")
def cylinder() -> Character:
    return cylinder_character()


@pytest.fixture(scope="module")
def x_display():
    """A display for window tests: $DISPLAY if set, else an Xvfb started here."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("no DISPLAY and no Xvfb (apt install xvfb xauth)")
    for number in range(91, 120):
        if (
            not Path(f"/tmp/.X11-unix/X{number}").exists()
            and not Path(f"/tmp/.X{number}-lock").exists()
        ):
            break
    proc = subprocess.Popen(
        [xvfb, f":{number}", "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 10
        while not Path(f"/tmp/.X11-unix/X{number}").exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.skip("Xvfb did not start")
            time.sleep(0.05)
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
