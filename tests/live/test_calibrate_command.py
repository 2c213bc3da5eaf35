"""`rig calibrate`: capture from the simulated armature, store in the config dir."""

from __future__ import annotations

import io

from rig.calibration import Calibration
from rig.cli import main


def test_calibrate_mock_stores_offsets_per_module(cfg, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))  # "press Enter"
    assert main(["calibrate", "--mock", "--samples", "8"]) == 0
    out = capsys.readouterr().out
    assert "hold the puppet in the rest pose of 'default'" in out
    path = cfg / "calibration.toml"
    assert f"stored 15 modules in {path}" in out
    assert "0x0000006F l_elbow: X" in out
    cal = Calibration.load(path)
    assert len(cal.modules) == 15 and 111 in cal.modules  # keyed by module id


def test_calibrate_needs_a_port_or_mock(capsys):
    assert main(["calibrate"]) == 2
    assert "give an armature PORT or --mock" in capsys.readouterr().err


def test_calibrate_without_input_asks_for_yes(monkeypatch, capsys):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["calibrate", "--mock", "--samples", "3"]) == 2
    assert "--yes" in capsys.readouterr().err


def test_calibrate_missing_port_is_a_clean_error(capsys):
    assert main(["calibrate", "/dev/no-such-armature", "--yes"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: /dev/no-such-armature") and "Traceback" not in err
