"""Helpers of the install and process tests: `rig` in a subprocess with its own temp, runtime
and config folders, and the leftovers a run may leave (temp folders, firmware processes)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tests.support.paths import ROOT


def private_dir(path: Path) -> Path:
    """`path` created 0700 (a runtime folder platformdirs accepts)."""
    path.mkdir(parents=True, exist_ok=True)
    path.chmod(0o700)
    return path


def rig_env(tmp_path: Path, **overrides: str | None) -> dict[str, str]:
    """The environment for a `rig` subprocess: TMPDIR, XDG_RUNTIME_DIR and RIG_CONFIG_DIR in
    `tmp_path` (so leftovers are seen and the shared registry is untouched); an override of
    None removes the variable."""
    env = dict(os.environ)
    env.update(
        TMPDIR=str(private_dir(tmp_path / "tmp")),
        XDG_RUNTIME_DIR=str(private_dir(tmp_path / "run")),
        RIG_CONFIG_DIR=str(private_dir(tmp_path / "config")),
        RIG_NO_PROGRESS="1",
        PYTHONPATH=str(ROOT),
    )
    for key, value in overrides.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def rig_command(*args: str) -> list[str]:
    """`rig ARGS...` run by this interpreter (the checkout's code)."""
    return [sys.executable, "-m", "rig", *args]


def sim_folders(tmpdir: Path) -> list[Path]:
    """The simulated armatures' temp folders left in `tmpdir`."""
    return sorted(tmpdir.glob("tangible-rig-sim-*"))


def processes_mentioning(text: str) -> list[str]:
    """Command lines of running processes (zombies excluded) that contain `text`, e.g. a
    firmware started with files in a test's TMPDIR."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:  # exited meanwhile
            continue
        if text in cmdline and state != "Z":
            found.append(f"{proc.name}: {cmdline}")
    return found


def wait_until(condition: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll `condition` every 50 ms; AssertionError naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)


def stop(proc: subprocess.Popen) -> None:
    """Kill `proc` if a test left it running."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
