"""SIGTERM cleans up like Ctrl-C: `rig sim`, `rig view --mock`, `rig monitor --mock` exit 143
with the simulator's firmware process stopped and its temp folder removed; `rig record`
finishes its take. Each command runs in a subprocess with its own TMPDIR."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from device.recording import Take
from device.sim import find_micropython
from tests.install.procs import (
    processes_mentioning,
    rig_command,
    rig_env,
    sim_folders,
    stop,
    wait_until,
)

EXIT_SIGTERM = 143


def _terminate_and_check(proc: subprocess.Popen, tmpdir: Path) -> tuple[str, str]:
    """SIGTERM `proc`; assert exit 143, no sim temp folder and no firmware process left.
    Returns (stdout, stderr) of the whole run."""
    assert sim_folders(tmpdir), "the simulator was not running when the test sent SIGTERM"
    assert processes_mentioning(str(tmpdir)), "no firmware process before SIGTERM"
    proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=30)
    finally:
        stop(proc)
    assert proc.returncode == EXIT_SIGTERM, f"exit {proc.returncode}\n{err}"
    assert "Traceback" not in err, err
    assert sim_folders(tmpdir) == []
    assert processes_mentioning(str(tmpdir)) == []
    return out, err


def test_rig_sim_sigterm_stops_the_firmware_and_removes_its_temp_folder(tmp_path) -> None:
    env = rig_env(tmp_path)
    proc = subprocess.Popen(
        rig_command("sim", "--serial", "SIM-SIGTERM"),
        stdin=subprocess.PIPE,  # stays open: the interactive loop is waiting on it
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/"), port + proc.stderr.read()
        registry = Path(env["XDG_RUNTIME_DIR"]) / "tangible-rig" / "sims" / "SIM-SIGTERM.json"
        assert registry.is_file()
        out, _ = _terminate_and_check(proc, tmp_path / "tmp")
    finally:
        stop(proc)
    assert "stopped" in out
    assert not registry.exists()


def test_rig_monitor_mock_sigterm_cleans_up(tmp_path) -> None:
    proc = subprocess.Popen(
        rig_command("monitor", "--mock", "--json"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=rig_env(tmp_path),
        cwd=tmp_path,
    )
    try:
        line = proc.stdout.readline()  # the first once-a-second report: streaming
        assert json.loads(line)["modules"], line + proc.stderr.read()
        _terminate_and_check(proc, tmp_path / "tmp")
    finally:
        stop(proc)


def test_rig_view_mock_sigterm_cleans_up(tmp_path) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    proc = subprocess.Popen(
        # S at frame 5 writes a snapshot into the current folder: the frame loop is running.
        rig_command(
            "view",
            "--mock",
            "--offscreen",
            "--frames",
            "100000",
            "--fps",
            "30",
            "--size",
            "320x240",
            "--keys",
            "5:s",
        ),  # fmt: skip
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=rig_env(tmp_path),
        cwd=cwd,
    )
    try:
        wait_until(
            lambda: list(cwd.glob("rig-snapshot-*.png")) or proc.poll() is not None,
            120,
            "the viewer's first frames",
        )
        assert proc.poll() is None, proc.communicate()[1]
        _terminate_and_check(proc, tmp_path / "tmp")
    finally:
        stop(proc)


@pytest.mark.parametrize("when", ["booting", "recording"])
def test_rig_record_mock_sigterm_cleans_up(tmp_path, when) -> None:
    """While the simulator boots rig.cli's handler unwinds (143, no take); while recording,
    record's own handler ends the take cleanly (0, a complete take). Both leave nothing."""
    tmpdir = tmp_path / "tmp"
    out = tmp_path / "take.mcap"
    env = rig_env(tmp_path)
    if when == "booting":
        # The real firmware, started 60 s late: SIGTERM surely comes while rig waits for it.
        slow = tmp_path / "slow-micropython"
        slow.write_text(
            f"#!{sys.executable}\nimport os, sys, time\ntime.sleep(60)\n"
            f"os.execv({find_micropython()!r}, [{find_micropython()!r}, *sys.argv[1:]])\n"
        )
        slow.chmod(0o700)
        env["RIG_MICROPYTHON"] = str(slow)
    proc = subprocess.Popen(
        rig_command("record", "--mock", "-o", str(out)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        if when == "booting":
            wait_until(lambda: processes_mentioning(str(tmpdir)), 60, "the firmware process")
            time.sleep(0.5)  # into the wait for the firmware's "ready"
            expected = EXIT_SIGTERM
        else:
            line = proc.stderr.readline()
            assert line.startswith("recording"), line + proc.stderr.read()
            expected = 0
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        stop(proc)
    assert proc.returncode == expected, err
    assert "Traceback" not in err, err
    assert sim_folders(tmpdir) == []
    assert processes_mentioning(str(tmpdir)) == []
    if when == "booting":
        assert not out.exists()  # the recording never started
    else:
        assert "wrote" in err
        with Take.open(out) as take:
            assert take.recovery.complete
