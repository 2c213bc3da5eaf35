"""SessionRecorder: mid-session takes (the viewer's R key), bounded memory, chunk cadence."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from device.messages import MessageType
from device.recording import SessionRecorder, Take
from rig.session import take_path_factory
from tests.session.helpers import Replay, key
from tests.support.synth import hello_payload, sample_payload, topology_payloads, write_take
from tests.support.waiting import wait_for

SAMPLE = MessageType.SAMPLE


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


def test_live_recorder_records_the_pipeline_settings(tmp_path):
    from rig.formats import default_character
    from rig.live import LivePipeline
    from rig.session import live_recorder, live_settings
    from tests.support.synth import write_humanoid_take

    source = tmp_path / "humanoid.mcap"
    write_humanoid_take(source, 3.0)
    mapping = tmp_path / "mapping.toml"
    mapping.write_text('[joints.0x00001006]\ntarget = "l_forearm"\n')
    character = default_character()
    with Replay(source) as r:
        pipeline = LivePipeline(character, r.driver, mapping_overrides=mapping, calibration=False,
                                filter_enabled=False)  # fmt: skip
        recorder = live_recorder(r.driver, pipeline, folder=tmp_path / "takes")
        wait_for(lambda: pipeline.update() is not None and pipeline.mapping is not None,
                 what="the pipeline's first mapping")  # fmt: skip
        recorder.toggle()
        wait_for(lambda: recorder.stats.frames_written > 100, what="recorded frames")
        recorder.toggle()
    [path] = recorder.takes
    with Take.open(path) as take:
        assert take.metadata["character"]["path"] == "default"
        assert take.metadata["filters"]["enabled"] is False
        assert 'target = "l_forearm"' in take.metadata["mapping"]["text"]
        settings = live_settings(take)
    assert settings["filter_enabled"] is False
    assert settings["mapping_overrides"].joints[0].bones == ("l_forearm",)


VIEWER_SCRIPT = r"""
import sys
from device.driver import Driver
from device.recording import ReplayTransport
from rig.formats import default_character
from rig.live import LivePipeline
from rig.session import live_recorder
from rig.view.app import ViewOptions, run_viewer

source, folder = sys.argv[1], sys.argv[2]
transport = ReplayTransport(source)
driver = Driver(lambda: transport).start()
character = default_character()
pipeline = LivePipeline(character, driver, calibration=False)
recorder = live_recorder(driver, pipeline, folder=folder)
options = ViewOptions(size=(160, 120), frames=60, fps=60,
                      keys=[(5, "r"), (30, "m"), (50, "r")])
run_viewer(character, pipeline, options, offscreen=True, recorder=recorder)
driver.stop()
print("\n".join(str(p) for p in recorder.takes))
"""


def test_the_viewers_r_and_m_keys_record_a_take(tmp_path):
    import os
    import subprocess

    from tests.support.synth import write_humanoid_take

    source = tmp_path / "source.mcap"
    write_humanoid_take(source, 5.0)
    root = Path(__file__).resolve().parents[2]
    result = subprocess.run(
        [sys.executable, "-c", VIEWER_SCRIPT, str(source), str(tmp_path / "takes")],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=root,
        env=dict(os.environ, PYTHONPATH=str(root), RIG_NO_PROGRESS="1"),
        check=False,
    )
    assert result.returncode == 0, result.stderr
    [line] = result.stdout.split()
    with Take.open(line) as take:
        assert take.recovery.complete
        [marker] = take.markers()  # the M key
        assert marker.label.startswith("marker")
        samples = sum(1 for _, p in take.iter_frames() if p[0] == SAMPLE)
        assert samples > 100  # 45 frames at 60 fps: about 0.75 s at 1 kHz
