"""`rig` never crashes on the terminal's encoding: with PYTHONIOENCODING=ascii, characters
stdout cannot encode become "?" (stderr: backslash escapes) instead of a UnicodeEncodeError."""

from __future__ import annotations

import shutil
import subprocess

from rig.formats.default import default_character_path
from tests.install.procs import rig_command, rig_env
from tests.support.synth import write_take


def _run_ascii(tmp_path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        rig_command(*args),
        capture_output=True,
        env=rig_env(tmp_path, PYTHONIOENCODING="ascii"),
        cwd=tmp_path,
        timeout=120,
    )


def _no_crash(done: subprocess.CompletedProcess, status: int = 0) -> tuple[str, str]:
    """(stdout, stderr) of a run that exited with `status` without a traceback."""
    err = done.stderr.decode("ascii")  # nothing but ASCII reached the streams
    assert done.returncode == status, err
    assert "Traceback" not in err and "UnicodeEncodeError" not in err, err
    return done.stdout.decode("ascii"), err


def test_rig_info_on_an_ascii_terminal(tmp_path) -> None:
    character = tmp_path / "Figür-Ω.glb"
    shutil.copy(default_character_path(), character)
    out, _ = _no_crash(_run_ascii(tmp_path, "info", str(character), "--joints"))
    assert "Fig?r-?.glb" in out and "joints" in out
    missing = _run_ascii(tmp_path, "info", "Geister-ü.glb")
    _, err = _no_crash(missing, status=2)
    assert err.startswith("rig: error: ") and "Geister-\\xfc.glb" in err
    assert err.count("\n") == 1


def test_rig_session_info_on_an_ascii_terminal(tmp_path) -> None:
    take = tmp_path / "Tänzer.mcap"
    write_take(take, samples=300)
    out, _ = _no_crash(_run_ascii(tmp_path, "session", "info", str(take)))
    assert "T?nzer.mcap" in out and "markers" in out


def test_rig_monitor_mock_on_an_ascii_terminal(tmp_path) -> None:
    # rich's live table truncates cells with "…", which ASCII cannot encode
    out, _ = _no_crash(_run_ascii(tmp_path, "monitor", "--mock", "--duration", "2"))
    assert "0x" in out and "rate" in out
