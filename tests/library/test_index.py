"""Building the on-disk library: broken clips are reported and skipped, a rebuild reads only
new or changed files, the index loads back with its features."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from rig.errors import RigError
from rig.library.index import build_library, load_library
from tests.library.conftest import CMU

CLIPS = ("07_01.bvh", "08_02.bvh", "09_03.bvh")


@pytest.fixture()
def clip_folder(tmp_path):
    if not CMU.is_dir():
        pytest.skip(f"the CMU sample clips are not at {CMU}")
    folder = tmp_path / "clips"
    (folder / "nested").mkdir(parents=True)
    shutil.copy(CMU / CLIPS[0], folder / CLIPS[0])
    shutil.copy(CMU / CLIPS[1], folder / "nested" / CLIPS[1])
    return folder


def test_a_broken_clip_is_reported_and_skipped(clip_folder, tmp_path):
    text = (CMU / CLIPS[2]).read_text()
    (clip_folder / "broken.bvh").write_text(text[: len(text) // 2])  # truncated mid-motion
    (clip_folder / "notes.txt").write_text("not a clip")
    report = build_library([clip_folder], tmp_path / "lib")
    assert sorted(report.indexed) == ["07_01", "08_02"]  # found recursively
    assert [f for f, _ in report.failed] == [str((clip_folder / "broken.bvh").resolve())]
    assert "broken.bvh" in report.failed[0][1] and "motion frame" in report.failed[0][1]
    lib = load_library(tmp_path / "lib")
    assert [c.name for c in lib.clips] == ["07_01", "08_02"]
    assert lib.fps == 30.0
    assert lib.positions.shape == (lib.frame_count, lib.skeleton.num_joints, 3)
    # the CMU conversions' leading T-pose frame is left out: no joint jumps between frames
    steps = np.linalg.norm(np.diff(lib.positions, axis=0), axis=-1).max(axis=1)
    inside = np.diff(lib.clip_of) == 0
    assert steps[inside].max() < 0.2  # metres per 1/30 s (a walking hand moves ~0.15)


def test_rebuild_reads_only_new_or_changed_files(clip_folder, tmp_path):
    lib_path = tmp_path / "lib"
    first = build_library([clip_folder], lib_path)
    assert len(first.indexed) == 2
    again = build_library([clip_folder], lib_path)
    assert again.indexed == [] and len(again.unchanged) == 2
    # touched but the same bytes: kept (the hash matches)
    clip = clip_folder / CLIPS[0]
    os.utime(clip, ns=(clip.stat().st_atime_ns, clip.stat().st_mtime_ns + 10**9))
    assert build_library([clip_folder], lib_path).indexed == []
    # changed bytes and a new file: exactly those are read
    clip.write_text(clip.read_text() + "\n")
    shutil.copy(CMU / CLIPS[2], clip_folder / CLIPS[2])
    report = build_library([clip_folder], lib_path)
    assert sorted(report.indexed) == ["07_01", "09_03"]
    assert report.unchanged == [str((clip_folder / "nested" / CLIPS[1]).resolve())]
    # a removed file leaves the index
    (clip_folder / "nested" / CLIPS[1]).unlink()
    report = build_library([clip_folder], lib_path)
    assert report.removed and [c.name for c in load_library(lib_path).clips] == ["07_01", "09_03"]
    assert len(list((lib_path / "clips").glob("*.npz"))) == 2


def test_a_folder_that_is_no_library_is_a_clear_error(tmp_path):
    with pytest.raises(RigError, match="not a motion library"):
        load_library(tmp_path)
    with pytest.raises(RigError, match="no clip could be indexed"):
        build_library([tmp_path], tmp_path / "lib")


def test_gltf_clips_are_indexed_like_bvh(clip_folder, tmp_path):
    from rig.formats import default_character, load_bvh, save_gltf
    from rig.formats.retarget import retarget

    character = default_character()
    skeleton, anim, _ = load_bvh(CMU / CLIPS[2])
    clip = retarget(skeleton, anim, character.skeleton, fps=30.0, name="run", ground=True)
    save_gltf(clip_folder / "run.glb", character, [clip])
    report = build_library([clip_folder], tmp_path / "lib")
    assert "run" in report.indexed and not report.failed
    lib = load_library(tmp_path / "lib")
    run = lib.clips[lib.clip_index("run")]
    assert run.source_fps is None and abs(run.duration_s - anim.duration) < 0.1
    # the run moves forward about as far as the BVH does
    travelled = np.linalg.norm(lib.root[run.stop - 1, [0, 2]] - lib.root[run.start, [0, 2]])
    assert travelled > 2.0
