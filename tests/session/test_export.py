"""Exports: CSV angles, BVH (re-imports to the same joint world positions), glTF (validates)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from rig.errors import RigError
from rig.session import export_take, parse_trim
from tests.session.gltf_validator import validate
from tests.session.helpers import bvh_positions, live_pipeline_positions
from tests.support.synth import HUMANOID_CHANNELS, humanoid_counts, write_humanoid_take

FPS = 30.0


@pytest.fixture(scope="module")
def humanoid_take(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("export") / "humanoid.mcap"
    write_humanoid_take(path, seconds=4.0)
    return path


def _expected_angles(times_s: np.ndarray) -> np.ndarray:
    """The angles the synthetic take holds at each frame: the newest 1 kHz sample at or before
    the frame time (sample-and-hold)."""
    index = np.floor(np.round(times_s * 1e9) / 1e6 + 1e-9).astype(int)
    counts = humanoid_counts(4000)[index].astype(np.int64)
    d = ((counts - 8192 + 8192) % 16384) - 8192
    return d * 2 * math.pi / 16384


def test_csv_has_one_column_per_channel_in_radians(humanoid_take, tmp_path):
    out = tmp_path / "angles.csv"
    # unfiltered: the recorded samples themselves (the filtered default: test_take_defects.py)
    result = export_take(humanoid_take, out, fps=FPS, use_filter=False, progress=False)
    rows = list(csv.reader(out.open()))
    header, body = rows[0], rows[1:]
    assert header[0] == "time_s"
    assert len(header) == 1 + HUMANOID_CHANNELS
    assert header[1] == "twist_bend_twist-00001001/Y0"  # the spine's first twist
    assert "bend-00001006/X" in header
    assert result.frames == len(body) == int(3.999 * FPS) + 1
    times = np.array([float(r[0]) for r in body])
    values = np.array([[float(v) for v in r[1:]] for r in body])
    np.testing.assert_allclose(times, np.arange(len(body)) / FPS, atol=1e-6)
    np.testing.assert_allclose(values, _expected_angles(np.arange(len(body)) / FPS), atol=1e-12)


def test_trim_exports_only_the_range(humanoid_take, tmp_path):
    out = tmp_path / "trim.csv"
    result = export_take(
        humanoid_take, out, fps=10, trim=parse_trim("1:2.5"), use_filter=False, progress=False
    )
    body = list(csv.reader(out.open()))[1:]
    assert result.frames == len(body) == 16
    values = np.array([[float(v) for v in r[1:]] for r in body])
    np.testing.assert_allclose(values, _expected_angles(1.0 + np.arange(16) / 10), atol=1e-12)


def test_bvh_reimports_to_the_live_pipeline_poses(humanoid_take, tmp_path):
    from rig.formats import default_character
    from rig.skeleton import rest_world

    out = tmp_path / "take.bvh"
    result = export_take(humanoid_take, out, fps=FPS, use_filter=False, progress=False)
    character = default_character()
    # No "ik" record in this take: the viewer's defaults (feet pinned to the floor, grounded).
    expected, size = live_pipeline_positions(
        humanoid_take, character, FPS, calibration=False, filter_enabled=False
    )
    skeleton = character.skeleton
    # the take moves the character: the export is not the rest pose
    assert np.abs(expected - rest_world(skeleton)[:, :3, 3]).max() > 0.05
    got = bvh_positions(out, skeleton.names, result.frames)
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() <= 1e-6 * size


def test_no_pins_exports_the_mapped_angles_only(humanoid_take, tmp_path):
    from rig.formats import default_character

    character = default_character()
    pinned, unpinned = tmp_path / "pinned.bvh", tmp_path / "unpinned.bvh"
    result = export_take(humanoid_take, pinned, fps=FPS, use_filter=False, progress=False)
    export_take(humanoid_take, unpinned, fps=FPS, pins=False, use_filter=False, progress=False)
    free, size = live_pipeline_positions(
        humanoid_take, character, FPS, calibration=False, filter_enabled=False, pins={}
    )
    got = bvh_positions(unpinned, character.skeleton.names, result.frames)
    assert np.abs(got - free).max() <= 1e-6 * size
    # the synthetic motion bends the legs: grounding and the foot pins move the pose
    with_pins = bvh_positions(pinned, character.skeleton.names, result.frames)
    assert np.abs(with_pins - got).max() > 1e-3 * size


def test_gltf_export_passes_the_khronos_validator(humanoid_take, tmp_path):
    from rig.formats import load_character

    out = tmp_path / "take.glb"
    result = export_take(humanoid_take, out, fps=FPS, progress=False)
    issues = validate(out)
    assert issues["numErrors"] == 0, issues["messages"][:10]
    back = load_character(out)
    assert back.meshes and back.animations
    clip = back.animations[0]
    assert clip.duration == pytest.approx((result.frames - 1) / FPS, abs=1e-4)


def test_filter_smooths_the_exported_angles(humanoid_take, tmp_path):
    raw, smooth = tmp_path / "raw.csv", tmp_path / "smooth.csv"
    export_take(humanoid_take, raw, fps=FPS, use_filter=False, progress=False)
    export_take(humanoid_take, smooth, fps=FPS, progress=False)  # filtered: the default
    a = np.loadtxt(raw, delimiter=",", skiprows=1)[:, 1:]
    b = np.loadtxt(smooth, delimiter=",", skiprows=1)[:, 1:]
    np.testing.assert_allclose(a[0], b[0], atol=1e-12)  # the first step passes through
    assert not np.allclose(a, b)
    # the filter lags a moving joint, it does not invent motion
    assert np.abs(np.diff(b, axis=0)).sum() < np.abs(np.diff(a, axis=0)).sum()


def test_bad_export_arguments_are_clear_errors(humanoid_take, tmp_path):
    with pytest.raises(RigError, match="unknown export format"):
        export_take(humanoid_take, tmp_path / "x.fbx", progress=False)
    with pytest.raises(RigError, match="fps"):
        export_take(humanoid_take, tmp_path / "x.csv", fps=0, progress=False)
    with pytest.raises(RigError, match="A:B"):
        parse_trim("12")
    with pytest.raises(RigError, match="after the start"):
        parse_trim("3:1")
    with pytest.raises(RigError, match="nothing left"):
        export_take(humanoid_take, tmp_path / "x.csv", trim=(10.0, 12.0), progress=False)


def test_the_recorded_character_is_used_even_after_its_file_is_gone(tmp_path, assets):
    import shutil

    from device.recording import SessionWriter
    from rig.formats import load_character
    from rig.session import recorded_attachments, recorded_metadata
    from tests.support.synth import hello_payload, humanoid_sample_block, humanoid_topology_payloads

    figure = tmp_path / "figure" / "RiggedFigure.glb"
    figure.parent.mkdir()
    shutil.copy(assets / "gltf" / "RiggedFigure" / "glTF-Binary" / "RiggedFigure.glb", figure)
    path = tmp_path / "figure.mcap"
    writer = SessionWriter(
        path,
        metadata=recorded_metadata(character=str(figure)),
        attachments=recorded_attachments(str(figure)),
    )
    t0 = 10**10
    writer.add_frame(hello_payload(), t0 - 2)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, t0 - 1)
    writer.add_frame_block(humanoid_sample_block(0, 2000), t0 + np.arange(2000) * 10**6)
    writer.close()

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = export_take(path, tmp_path / "a" / "take.glb", progress=False)
    assert first.character == str(figure.resolve())
    figure.unlink()  # the take moves to another machine: the embedded copy is used
    second = export_take(path, tmp_path / "b" / "take.glb", progress=False)
    assert "embedded" in second.character
    assert validate(tmp_path / "b" / "take.glb")["numErrors"] == 0
    back = load_character(tmp_path / "b" / "take.glb")
    assert len(back.skeleton.names) == 19  # RiggedFigure's skeleton, not the default one
    assert (tmp_path / "a" / "take.glb").read_bytes() == (tmp_path / "b" / "take.glb").read_bytes()
