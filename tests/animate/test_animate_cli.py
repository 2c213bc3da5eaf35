"""`rig animate` as a user runs it: a scripted session on the simulated armature (hub button
presses from --mock-events, viewer keys from --keys) writes the expected keys to the glTF and
the project file; a written glTF loads back onto the timeline; bad input is a one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.animate.files import load_keys_gltf
from rig.animate.project import load_project
from rig.formats import default_character
from tests.support.cli import assert_clean_failure, rig, rig_env


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    return rig_env(RIG_CONFIG_DIR=str(tmp_path / "cfg"))


def test_scripted_session_writes_the_expected_keys(tmp_path: Path, env: dict[str, str]) -> None:
    out = tmp_path / "wave.glb"
    # two hub presses (1 s, 2 s) key the puppet at 0 s and 1 s; then, from frame 200 (at least
    # 3.3 s in at 60 fps): Up (to the key at 1 s), T (its interpolation: step), Up (to 0 s),
    # D (delete it), Z (undo), . (move it one frame later)
    result = rig(
        "animate", "--mock", "--offscreen", "--frames", "240", "--size", "480x270",
        "--mock-events", "1:button,2:button",
        "--keys", "200:up,205:t,210:up,215:d,220:z,225:.",
        "-o", out, "--snapshot", tmp_path / "end.png",
        env=env, cwd=tmp_path, timeout=240,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "rig animate: 2 keys" in result.stderr and str(out) in result.stderr
    project = tmp_path / "wave.keys.json"
    anim = load_project(project)
    assert anim.key_times() == (1 / 30, 1.0)
    assert all(len(t) == 2 for t in anim.tracks)  # the whole body keyed each time
    modes = {k.time: k.interpolation for t in anim.tracks for k in t}
    assert modes == {1 / 30: "cubic", 1.0: "step"}
    character = default_character()
    imported = load_keys_gltf(out, character.skeleton).animation
    assert imported.key_times() == anim.key_times()
    assert [k.interpolation for k in imported.tracks[0]] == ["cubic", "step"]
    assert (tmp_path / "end.png").stat().st_size > 1000
    assert json.loads(project.read_text(encoding="utf-8"))["format"] == "tangible-rig-keys"

    # the glTF's keys on the timeline again (no puppet): written back unchanged
    again = rig(
        "animate", "--load", out, "--offscreen", "--frames", "3", "--size", "320x180",
        "-o", tmp_path / "again.json", env=env, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    loaded = load_project(tmp_path / "again.json")
    assert loaded.key_times() == anim.key_times()
    for a, b in zip(loaded.tracks, anim.tracks, strict=True):  # float32 in the .glb
        assert [k.interpolation for k in a] == [k.interpolation for k in b]
        np.testing.assert_allclose([k.rotation for k in a], [k.rotation for k in b], atol=1e-6)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--offscreen"], ["nothing to animate", "--mock"]),
        (["--mock", "--offscreen", "-o", "a.fbx"], ["a.fbx", ".glb"]),
        (["--offscreen", "--load", "missing.glb"], ["missing.glb"]),
        (["--offscreen", "--mock", "--spacing", "-1"], ["--spacing"]),
    ],
)
def test_bad_input_is_a_one_line_error(
    tmp_path: Path, env: dict[str, str], args: list[str], words: list[str]
) -> None:
    assert_clean_failure(rig("animate", *args, env=env, cwd=tmp_path, timeout=120), *words)
