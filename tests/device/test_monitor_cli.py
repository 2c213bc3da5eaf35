"""`rig monitor` on a device that misbehaves mid-stream: it says why and stops, and device log
lines are printed as text, not as a class name."""

from __future__ import annotations

import json
import logging
import threading
import time

from device.events import DeviceLog
from rig.cli import main
from rig.commands.monitor import _event_text
from tests.support.fake_armature import FakeArmature, PtyBridge


def test_monitor_stops_with_the_reason_when_the_device_is_refused_mid_stream(capsys) -> None:
    device = FakeArmature()
    bridge = PtyBridge(device)
    try:
        # Announce another protocol major version once the stream runs.
        timer = threading.Timer(1.5, lambda: device.announce(protocol=(2, 3)))
        timer.start()
        started = time.monotonic()
        status = main(["monitor", bridge.port, "--json", "--duration", "20", "--rate", "200"])
        elapsed = time.monotonic() - started
        timer.cancel()
    finally:
        bridge.close()
    out, err = capsys.readouterr()
    assert status == 2
    assert elapsed < 10  # it stopped at the refusal, not at --duration
    assert err.startswith("rig: error: ") and "2.3" in err
    assert "Traceback" not in err
    for line in out.splitlines():
        json.loads(line)  # what was printed before the refusal is still valid JSON lines


def test_device_log_events_are_shown_as_their_text() -> None:
    text = _event_text(DeviceLog(level=logging.WARNING, text="sensor 3 saturated"))
    assert text == "device warning: sensor 3 saturated"
