"""The firmware's protocol.py, run in the real `micropython` binary, against the shared vectors."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from device.sim import find_micropython

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
FIRMWARE_LIB = ROOT / "firmware" / "lib"
VECTORS = ROOT / "tests" / "vectors"


@pytest.fixture(scope="module")
def results() -> dict[str, dict]:
    out = subprocess.run(
        [
            find_micropython(),
            str(HERE / "mp_vectors.py"),
            str(FIRMWARE_LIB),
            str(VECTORS / "protocol.json"),
            str(VECTORS / "invalid_frames.json"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    return {r["name"]: r for r in lines}


def test_every_vector_was_checked(results: dict[str, dict]) -> None:
    vectors = json.loads((VECTORS / "protocol.json").read_text())
    invalid = json.loads((VECTORS / "invalid_frames.json").read_text())
    assert {v["name"] for v in vectors} | {"invalid:" + v["name"] for v in invalid} == set(results)
    kinds = {v["message"]["type"] for v in vectors}
    assert {"HELLO", "MODULE", "SAMPLE", "PING", "ZERO_CALIBRATE"} <= kinds


def test_device_messages_encode_exactly(results: dict[str, dict]) -> None:
    vectors = json.loads((VECTORS / "protocol.json").read_text())
    bad = [
        (v["name"], results[v["name"]]["detail"])
        for v in vectors
        if v["direction"] == "device_to_host" and not results[v["name"]]["ok"]
    ]
    assert not bad


def test_host_commands_decode(results: dict[str, dict]) -> None:
    vectors = json.loads((VECTORS / "protocol.json").read_text())
    bad = [
        (v["name"], results[v["name"]]["detail"])
        for v in vectors
        if v["direction"] == "host_to_device" and not results[v["name"]]["ok"]
    ]
    assert not bad


def test_invalid_frames_are_dropped_and_reader_resyncs(results: dict[str, dict]) -> None:
    bad = [(k, r["detail"]) for k, r in results.items() if k.startswith("invalid:") and not r["ok"]]
    assert not bad
