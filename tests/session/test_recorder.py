"""SessionRecorder: mid-session takes (the viewer's R key), bounded memory, chunk cadence."""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from synth import hello_payload, sample_payload, topology_payloads  # noqa: E402
from test_replay import Replay, key, wait_for  # noqa: E402
from test_take_files import write_take  # noqa: E402

from device.recording import SAMPLE, SessionRecorder, Take  # noqa: E402
from rig.session import take_path_factory  # noqa: E402


def test_toggle_mid_session_records_a_replayable_take(tmp_path):
    source = tmp_path / "source.mcap"
    write_take(source, samples=3000)
    recorder = SessionRecorder(take_path_factory(tmp_path / "takes"))
    live = []
    with Replay(source, speed=1.0) as r:
        recorder.attach(r.driver)  # attached while streaming: no handshake in the stream
        r.driver.add_sample_listener(lambda s: live.append(key(s)) if recorder.recording else None)
        wait_for(lambda: len(r.samples) > 200, what="samples")
        assert recorder.toggle() is True
        wait_for(lambda: len(live) > 400, what="recorded samples")
        recorder.add_marker("half way")
        wait_for(lambda: len(live) > 700, what="more recorded samples")
        assert recorder.toggle() is False
    [path] = recorder.takes
    assert path.parent == tmp_path / "takes" and path.suffix == ".mcap"
    with Take.open(path) as take:
        assert take.recovery.complete
        assert take.hello_frame == hello_payload()  # re-encoded from driver.hello
        assert take.topologies and take.topologies[0].frames == tuple(topology_payloads(1, 3))
        assert [m.label for m in take.markers()] == ["half way"]
    with Replay(path, speed=4.0) as again:
        wait_for(lambda: again.transport.finished, what="the end of the re-recorded take")
        time.sleep(0.1)
        replayed = [key(s) for s in again.samples]
    # the same samples (the edges may differ by the one sample racing the toggle)
    assert len(replayed) >= len(live) - 2
    start = live.index(replayed[0]) if replayed[0] in live else -1
    assert start >= 0 and start <= 1
    assert replayed == live[start : start + len(replayed)]


def test_queue_is_bounded(tmp_path):
    recorder = SessionRecorder(tmp_path / "bounded.mcap", flush_interval_s=30.0,
                               max_queued_frames=10)  # fmt: skip
    recorder.start()
    for i in range(100):
        recorder.on_frame(sample_payload(i), 1_000_000 * i)
    assert len(recorder._queue) == 10
    assert recorder.stats.frames_dropped == 90
    recorder.stop()
    with Take.open(tmp_path / "bounded.mcap") as take:
        assert len(list(take.iter_frames())) == 10


def test_a_take_being_recorded_is_readable_up_to_the_last_100_ms(tmp_path):
    path = tmp_path / "growing.mcap"
    recorder = SessionRecorder(path)
    recorder.start()
    recorder.on_frame(hello_payload(), time.monotonic_ns())
    for p in topology_payloads():
        recorder.on_frame(p, time.monotonic_ns())
    end = time.monotonic() + 0.6
    last = 0
    i = 0
    while time.monotonic() < end:
        last = time.monotonic_ns()
        recorder.on_frame(sample_payload(i), last)
        i += 1
        time.sleep(0.001)
    time.sleep(0.12)  # one flush interval and a bit: the newest frames reach the file
    with Take.open(path) as take:  # while the recorder is still running: no summary yet
        assert take.recovery.recovered
        samples = [t for t, p in take.iter_frames() if p[0] == SAMPLE]
    recorder.stop()
    assert samples and last - samples[-1] <= 100_000_000
    with Take.open(path) as take:
        assert take.recovery.complete
        assert sum(1 for _, p in take.iter_frames() if p[0] == SAMPLE) == i
