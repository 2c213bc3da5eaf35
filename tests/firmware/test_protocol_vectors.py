"""The firmware's protocol.py, run in the real `micropython` binary, against the shared vectors."""

from __future__ import annotations

import json

import pytest

from tests.firmware.micropython import run_script
from tests.support.paths import FIRMWARE, VECTORS


@pytest.fixture(scope="module")
def results() -> dict[str, dict]:
    stdout = run_script(
        "mp_vectors.py",
        FIRMWARE / "lib",
        VECTORS / "protocol.json",
        VECTORS / "invalid_frames.json",
    )
    lines = [json.loads(line) for line in stdout.splitlines() if line.strip()]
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
