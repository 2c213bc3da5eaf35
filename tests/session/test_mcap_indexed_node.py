"""Issue 14 section 4: a recorded take is read, every message of it, by the TypeScript reader
Foxglove's app is built on: `@mcap/core`'s `McapIndexedReader` (through its message and chunk
indexes, zstd chunks through `@foxglove/wasm-zstd`), run in node; a repaired take too.

The node packages are pinned in tests/mcap_node/package.json and package-lock.json; .ci/run
installs them (`npm ci`), and this installs them when they are missing (skipped, which CI
turns into a failure, when npm cannot fetch them).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import pytest

from device.recording import FRAMES_TOPIC, Take, repair_take
from tests.support.cli import rig
from tests.support.paths import ROOT

NODE_DIR = ROOT / "tests" / "mcap_node"
NEW_TOPICS = {"/armature/joints", "/armature/topology", "/skeleton/transforms"}


@pytest.fixture(scope="module")
def node_reader() -> Path:
    """tests/mcap_node with its node_modules (npm ci from the lock file when missing)."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are not installed (apt-get install nodejs npm)")
    if not (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir():
        try:
            subprocess.run(
                ["npm", "ci", "--silent", "--no-audit", "--no-fund"],
                cwd=NODE_DIR,
                check=True,
                timeout=300,
                capture_output=True,
            )
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
            pytest.skip(f"npm could not install @mcap/core into {NODE_DIR}: {exc}")
    return NODE_DIR / "read_take.js"


def _node_counts(script: Path, take: Path) -> dict:
    out = subprocess.run(
        ["node", str(script), str(take)], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _python_counts(path: Path) -> Counter[str]:
    """Messages per topic as mcap's Python reader reads them, file order, no index."""
    from mcap.stream_reader import StreamReader

    counts: Counter[str] = Counter()
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        for record in StreamReader(f).records:
            kind = type(record).__name__
            if kind == "Channel":
                channels[record.id] = record.topic  # type: ignore[attr-defined]
            elif kind == "Message":
                counts[channels[record.channel_id]] += 1  # type: ignore[attr-defined]
    return counts


@pytest.fixture(scope="module")
def recorded_take(tmp_path_factory) -> Path:
    """A take of the simulated armature recorded as a user would, with a marker."""
    path = tmp_path_factory.mktemp("node") / "take.mcap"
    result = rig(
        "record", "--mock", "-o", path, "--duration", "2.5", "--marker-key", stdin="jump\n",
        timeout=180,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return path


def test_mcap_core_indexed_reader_reads_every_message_of_a_take(node_reader, recorded_take):
    got = _node_counts(node_reader, recorded_take)
    want = _python_counts(recorded_take)
    assert {t: n for t, n in got["topics"].items() if n} == dict(want)
    assert got["messages"] == sum(want.values())
    assert got["ordered"]  # the indexed reader yields log-time order
    assert NEW_TOPICS <= set(want) and want["/markers"] == 1 and want[FRAMES_TOPIC] > 1000
    assert got["schemas"]["/skeleton/transforms"] == "foxglove.FrameTransforms"
    with Take.open(recorded_take) as take:
        assert sum(1 for _ in take.iter_frames()) == got["topics"][FRAMES_TOPIC]


def test_mcap_core_reads_a_repaired_take(node_reader, recorded_take, tmp_path):
    """A take cut where a crash would cut it (no summary, half a chunk lost) is repaired with
    message indexes, and the indexed reader reads every message the repair kept."""
    data = recorded_take.read_bytes()
    with Take.open(recorded_take) as take:
        cut = take.chunks[len(take.chunks) * 2 // 3].offset + 100  # inside a chunk
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[:cut])
    result = repair_take(killed)
    assert result is not None
    got = _node_counts(node_reader, result.path)
    want = _python_counts(result.path)
    assert {t: n for t, n in got["topics"].items() if n} == dict(want)
    assert got["messages"] == result.messages == sum(want.values())
    assert got["topics"][FRAMES_TOPIC] == result.frames > 500
