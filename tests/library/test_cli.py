"""`rig library ...` run as a user runs it."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from rig.formats import load_bvh, load_gltf
from tests.library.conftest import CMU
from tests.support.cli import rig
from tests.support.synth import write_humanoid_take

CLIPS = ("07_01", "07_02", "07_03", "08_01", "08_02", "08_03", "08_04")


@pytest.fixture(scope="module")
def small_library(tmp_path_factory):
    if not CMU.is_dir():
        pytest.skip(f"the CMU sample clips are not at {CMU}")
    root = tmp_path_factory.mktemp("cli")
    clips = root / "clips"
    clips.mkdir()
    for name in CLIPS:
        shutil.copy(CMU / f"{name}.bvh", clips / f"{name}.bvh")
    (clips / "empty.bvh").write_text("HIERARCHY\n")
    result = rig("library", "build", clips, "-o", root / "lib")
    assert result.returncode == 0, result.stderr
    assert "skipped " in result.stdout and "empty.bvh: no MOTION section" in result.stdout
    assert f"{len(CLIPS)} clips" in result.stdout
    again = rig("library", "build", clips, "-o", root / "lib")
    assert f"indexed 0 new or changed, kept {len(CLIPS) + 1} unchanged" in again.stdout
    return root


def test_info_lists_the_clips(small_library):
    result = rig("library", "info", small_library / "lib")
    assert result.returncode == 0, result.stderr
    for name in CLIPS:
        assert name in result.stdout
    assert f"{len(CLIPS)} clips" in result.stdout and "30 fps" in result.stdout


def test_walk_writes_bvh_and_glb(small_library):
    out = small_library / "walk.bvh"
    result = rig("library", "walk", small_library / "lib", "--seconds", "6", "--seed", "2",
                 "-o", out)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "strongly connected" in result.stdout and "foot skating" in result.stdout
    skeleton, clip, fps = load_bvh(out)
    assert fps == pytest.approx(30.0) and "l_thigh" in skeleton.names
    assert clip.duration == pytest.approx(6.0, abs=0.05)
    glb = small_library / "walk.glb"
    assert (
        rig("library", "walk", small_library / "lib", "--seconds", "3", "-o", glb).returncode == 0
    )
    character = load_gltf(glb)
    assert character.meshes and character.animations[0].duration == pytest.approx(3.0, abs=0.05)


def test_follow_a_csv_path(small_library):
    path = small_library / "path.csv"
    path.write_text("x,z\n0,0\n3,3\n")
    out = small_library / "follow.glb"
    result = rig("library", "follow", small_library / "lib", "--path", path, "-o", out)
    assert result.returncode == 0, result.stderr
    assert "largest distance from the path" in result.stdout
    character = load_gltf(out)
    _, rot, _ = character.animations[0].sample_frames(character.skeleton, [0.0])
    assert np.all(np.isfinite(rot))


def test_similarity_png(small_library):
    from PIL import Image

    out = small_library / "matrix.png"
    result = rig("library", "similarity", small_library / "lib", "-o", out)
    assert result.returncode == 0, result.stderr
    with Image.open(out) as image:
        assert image.size[0] == image.size[1] > 300
        pixels = np.asarray(image.convert("RGB"))
    assert np.any(np.all(pixels == (255, 40, 40), axis=-1))  # transitions marked
    assert np.any(np.all(pixels == (40, 110, 255), axis=-1))  # clip boundaries
    pair = small_library / "pair.png"
    result = rig("library", "similarity", small_library / "lib", "--clips", "07_01", "08_02",
                 "-o", pair)  # fmt: skip
    assert result.returncode == 0, result.stderr


def test_search_by_a_clip_and_by_a_take(small_library):
    result = rig("library", "search", small_library / "lib", CMU / "08_03.bvh", "--top", "3")
    assert result.returncode == 0, result.stderr
    rows = [line.split() for line in result.stdout.splitlines() if line[:4].strip().isdigit()]
    assert len(rows) == 3 and rows[0][1] == "08_03"
    take = small_library / "take.mcap"
    write_humanoid_take(take, 2.0)
    result = rig("library", "search", small_library / "lib", take, "--top", "4")
    assert result.returncode == 0, result.stderr
    assert "driven bones:" in result.stdout and "l_upper_arm" in result.stdout
    rows = [line.split() for line in result.stdout.splitlines() if line[:4].strip().isdigit()]
    assert len(rows) == 4 and {r[1] for r in rows} <= set(CLIPS)


def test_user_errors_are_one_line(small_library, tmp_path):
    result = rig("library", "info", tmp_path)
    assert result.returncode == 2 and "not a motion library" in result.stderr
    assert "Traceback" not in result.stderr
    result = rig("library", "walk", small_library / "lib", "-o", tmp_path / "walk.txt")
    assert result.returncode == 2 and ".bvh or .glb" in result.stderr
    result = rig("library", "search", small_library / "lib", CMU / "08_03.bvh", "--joints",
                 "tail")  # fmt: skip
    assert result.returncode == 2 and "no joint tail" in result.stderr
