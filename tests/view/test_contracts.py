"""The viewer's contracts (rig.view.contracts) hold for the objects production passes it:
mypy checks every member (`_implementations_conform`); these check the one runtime question
the viewer asks (has the source live controls?) and the members the protocols list."""

from __future__ import annotations

import numpy as np

from rig.animation import Animation, Channel
from rig.view.contracts import FrameClock, LiveControls, Playback, Recorder
from rig.view.sources import AnimationSource, RestPoseSource


def members(protocol: type) -> set[str]:
    """The public members a protocol (and the protocols it extends) declares."""
    out: set[str] = set()
    for cls in protocol.__mro__:
        if cls.__module__ == "rig.view.contracts":
            out |= {n for n in (*vars(cls), *cls.__annotations__) if not n.startswith("_")}
    return out


def test_only_the_live_pipeline_has_live_controls():
    from rig.formats import default_character
    from rig.live import LivePipeline

    humanoid = default_character()
    pipeline = LivePipeline(humanoid, None, calibration=False)
    try:
        assert isinstance(pipeline, LiveControls)
    finally:
        pipeline.close()
    assert not isinstance(RestPoseSource(humanoid), LiveControls)


def test_a_clip_is_a_whole_playback(cylinder):
    times = np.array([0.0, 1.0])
    turn = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, np.sin(0.5), 0.0, np.cos(0.5)]])
    clip = Animation("turn", (Channel("middle", "rotation", times, turn),))
    source = AnimationSource(cylinder, clip)
    assert members(FrameClock) <= members(Playback)
    missing = [n for n in sorted(members(Playback)) if not hasattr(source, n)]
    assert not missing, missing
    assert source.sample_rate_hz is None and source.source_clock_ns is None
    assert not source.finished and not isinstance(source, LiveControls)


def test_the_session_recorder_is_a_recorder(tmp_path):
    from device.recording import SessionRecorder

    recorder = SessionRecorder(lambda: tmp_path / "take.mcap")
    missing = [n for n in sorted(members(Recorder)) if not hasattr(recorder, n)]
    assert not missing, missing
    assert recorder.current_path is None and not recorder.recording
