"""`rig devices` and `rig monitor`, run as the user runs them (subprocess)."""

from __future__ import annotations

import json

from tests.support.cli import rig
from tests.support.fake_armature import FakeArmature, PtyBridge


def check_monitor_lines(stdout: str, channels: int | None = None) -> list[dict]:
    lines = [json.loads(line) for line in stdout.splitlines() if line.strip()]
    assert lines, "no JSON lines"
    for obj in lines:
        for key in ("rate_hz", "frames", "dropped", "crc_errors", "latency_ms", "modules"):
            assert key in obj, key
        assert set(obj["latency_ms"]) == {"p50", "p99"}
        for m in obj["modules"]:
            assert {"id", "kind", "angles_rad"} <= set(m)
    last = lines[-1]
    assert last["frames"] > 0 and last["rate_hz"] > 0
    if channels is not None:
        assert sum(len(m["angles_rad"]) for m in last["modules"]) == channels
    return lines


def test_monitor_json_over_a_pty() -> None:
    bridge = PtyBridge(FakeArmature())
    try:
        result = rig("monitor", bridge.port, "--json", "--duration", "2", "--rate", "500")
    finally:
        bridge.close()
    assert result.returncode == 0, result.stderr
    lines = check_monitor_lines(result.stdout, channels=6)
    assert len(lines) >= 1
    assert lines[-1]["modules"][4]["kind"] == "twist_universal_twist"
    assert 300 < lines[-1]["rate_hz"] <= 520


def test_monitor_mock_json() -> None:
    result = rig("monitor", "--mock", "--json", "--duration", "2")
    assert result.returncode == 0, result.stderr
    check_monitor_lines(result.stdout, channels=31)


def test_devices_mock_lists_the_simulation() -> None:
    result = rig("devices", "--mock", "--json")
    assert result.returncode == 0, result.stderr
    devices = json.loads(result.stdout)
    assert any(d["kind"] == "sim" and d["serial_number"] for d in devices)


def test_devices_json_is_a_list() -> None:
    result = rig("devices", "--json")
    assert result.returncode == 0, result.stderr
    assert isinstance(json.loads(result.stdout), list)


def test_monitor_missing_port_is_one_clear_line() -> None:
    result = rig("monitor", "/dev/ttyNOPE7", "--json", "--duration", "1")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("rig: error: /dev/ttyNOPE7") and "rig devices" in lines[0]
    assert "Traceback" not in result.stderr


def test_monitor_busy_port_is_one_clear_line() -> None:
    from device.transport import SerialTransport

    bridge = PtyBridge(FakeArmature())
    holder = SerialTransport(bridge.port)
    holder.open()
    try:
        result = rig("monitor", bridge.port, "--json", "--duration", "1")
    finally:
        holder.close()
        bridge.close()
    assert result.returncode == 2
    assert "in use" in result.stderr and "Traceback" not in result.stderr
