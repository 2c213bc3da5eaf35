"""kill -9 the recorder at random moments: every file opens and at most ~200 ms are lost."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from device.messages import MessageType
from device.recording import Take
from tests.support.cli import rig_env
from tests.support.paths import ROOT

SAMPLE = MessageType.SAMPLE

MAX_LOSS_NS = 200_000_000


def _kill_once(tmp_path: Path, i: int, delay_s: float) -> tuple[int, int, Take]:
    out = tmp_path / f"take{i}.mcap"
    progress = tmp_path / f"progress{i}"
    progress.write_bytes(bytes(8))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.session.kill_recorder", str(out), str(progress)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    try:
        line = proc.stdout.readline()
        assert line.strip() == b"ready", proc.stderr.read().decode()
        time.sleep(delay_s)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    last_received = struct.unpack("<q", progress.read_bytes()[:8])[0]
    return last_received, proc.returncode, Take.open(out)


@pytest.mark.slow
def test_sigkill_loses_at_most_200_ms(tmp_path):
    rng = random.Random(1234)
    losses = []
    for i in range(20):
        delay = rng.uniform(0.3, 1.5)
        last_received, code, take = _kill_once(tmp_path, i, delay)
        assert code == -signal.SIGKILL
        with take:
            assert take.recovery.recovered  # no summary: killed before finishing
            frames = list(take.iter_frames())
            samples = [t for t, p in frames if p[0] == SAMPLE]
            assert take.hello_frame is not None and take.topologies
            assert samples, f"kill {i} after {delay:.2f} s: no samples recovered"
            assert samples == sorted(samples)
            loss = last_received - samples[-1]
            losses.append(loss)
            assert 0 <= loss <= MAX_LOSS_NS, (
                f"kill {i} after {delay:.2f} s lost {loss / 1e6:.1f} ms ({take.recovery.reason})"
            )
    print(f"loss over {len(losses)} kills: max {max(losses) / 1e6:.1f} ms")


@contextlib.contextmanager
def _rig_record(out: Path) -> Iterator[subprocess.Popen]:
    """`rig record --mock -o OUT` running (it has printed its first line); killed if still
    running when the block ends."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig", "record", "--mock", "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=rig_env(),
        cwd=ROOT,
    )
    try:
        line = proc.stderr.readline().decode()
        assert line.startswith("recording"), line + proc.stderr.read().decode()
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()


def test_rig_record_killed_with_sigkill_keeps_all_but_the_last_200_ms(tmp_path):
    out = tmp_path / "killed.mcap"
    with _rig_record(out) as proc:
        time.sleep(0.8)
        kill_ns = time.monotonic_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    with Take.open(out) as take:
        assert take.recovery.recovered
        samples = [t for t, p in take.iter_frames() if p[0] == SAMPLE]
        assert len(samples) > 100
        # Measured against the kill time, this also counts the simulator's own delays on a
        # loaded machine; the strict 200 ms bound against the last frame received is the
        # 20-kill loop above.
        assert 0 <= kill_ns - samples[-1] <= 2 * MAX_LOSS_NS
        assert take.hello_frame is not None and take.topologies


def test_rig_record_stopped_with_sigterm_finishes_the_take(tmp_path):
    out = tmp_path / "terminated.mcap"
    with _rig_record(out) as proc:
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
        assert b"wrote" in proc.stderr.read()
    with Take.open(out) as take:
        assert take.recovery.complete
        assert sum(1 for _, p in take.iter_frames() if p[0] == SAMPLE) > 200
