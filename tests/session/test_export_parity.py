"""Export parity: a take recorded from the mock exports to the poses the live pipeline shows
(recorded mapping, calibration, IK pins and floor grounding)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from device.recording import Take
from rig.session import export_take, live_recorder
from tests.session.helpers import bvh_positions, live_pipeline_positions
from tests.support.waiting import wait_for

FPS = 30.0


@pytest.fixture(scope="module")
def mock_take(tmp_path_factory):
    """A 1.5 s take of the simulated humanoid recorded by the viewer's recorder, with the
    pipeline's pins as the animator set them: feet on the floor and the left hand held."""
    from rig.formats import default_character
    from rig.live import LivePipeline, close_device

    folder = tmp_path_factory.mktemp("parity")
    character = default_character()
    pipeline, driver, sim = LivePipeline.for_mock(character, calibration=False)
    try:
        wait_for(lambda: pipeline.update().status.state == "streaming", 60, "streaming")
        pipeline.toggle_pin("l_hand")  # held where the hand is now (a position pin)
        recorder = live_recorder(driver, pipeline, folder=folder)
        recorder.start()
        time.sleep(1.5)
        path = recorder.stop()
        pins = dict(pipeline.pins)
        names = dict(pipeline.module_names)
    finally:
        close_device(driver, sim)
    return path, character, pins, names


def test_exported_bvh_equals_the_live_pipeline_poses(mock_take, tmp_path):
    path, character, pins, names = mock_take
    assert pins["l_hand"].enabled and not isinstance(pins["l_hand"].target, str)
    out = tmp_path / "take.bvh"
    # the oracle polls one sample a frame, so the parity is of the unfiltered pose (the
    # filtered default against a device-rate oracle: test_take_defects.py)
    result = export_take(path, out, fps=FPS, use_filter=False, progress=False)
    expected, size = live_pipeline_positions(
        path, character, FPS, calibration=False, filter_enabled=False, pins=pins,
        module_names=names, ground=True,
    )  # fmt: skip
    got = bvh_positions(out, character.skeleton.names, result.frames)
    assert result.frames > 30
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() <= 1e-6 * size


def test_recorded_pins_are_what_the_export_uses(mock_take, tmp_path):
    path, character, pins, _ = mock_take
    from rig.session import recorded_ik

    with Take.open(path) as take:
        recorded, ground = recorded_ik(take, character.skeleton)
    assert ground is True
    assert set(recorded) == set(pins)
    for name, pin in pins.items():
        assert recorded[name].joint == pin.joint and recorded[name].enabled == pin.enabled
    np.testing.assert_allclose(recorded["l_hand"].target, pins["l_hand"].target)
    # the held hand stays nearer its pin than without pins (the wave moves the arm)
    pinned, free = tmp_path / "pinned.bvh", tmp_path / "free.bvh"
    result = export_take(path, pinned, fps=FPS, progress=False)
    export_take(path, free, fps=FPS, pins=False, progress=False)
    hand = list(character.skeleton.names).index(pins["l_hand"].joint)
    target = np.asarray(pins["l_hand"].target)
    names = character.skeleton.names
    held = np.linalg.norm(bvh_positions(pinned, names, result.frames)[:, hand] - target, axis=-1)
    moving = np.linalg.norm(bvh_positions(free, names, result.frames)[:, hand] - target, axis=-1)
    assert moving.max() > 0.01
    assert held.mean() < 0.5 * moving.mean()
