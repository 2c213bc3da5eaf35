"""Morph targets checked against an independent evaluator: Blender's own glTF importer (shape
keys, and the weights animation as an Action on them), run headless by
tests/blender/morph_check.py. At several times of each clip the mesh Blender evaluates must be
where our CPU evaluation (rig.morphs, then skinning: `rig pose`'s path) puts it, within 1e-5 of
the bounding-box diagonal; on the two Khronos samples as they are, and on files we wrote
ourselves with STEP and CUBICSPLINE weights channels (our writer and sampler, both read by
Blender). Blender 3.4's importer turns a CUBICSPLINE weights channel into Bezier curves with
AUTO handles, dropping the file's tangents (io_scene_gltf2 animation_weight.py), so there it
checks the key values only; tests/rig/test_morphs.py checks the Hermite in between against
cubic polynomials, which it reproduces exactly."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rig.animation import Animation, MorphChannel
from rig.character import Character
from rig.formats import load_character, save_gltf
from rig.formats.posing import posed_mesh
from rig.morphs import character_morph_weights
from tests.blender.test_blender_addon import _blender_axes, _blender_env
from tests.support.paths import ASSETS, ROOT

SCRIPT = Path(__file__).with_name("morph_check.py")
BLENDER = shutil.which("blender")
SIMPLE_MORPH = ASSETS / "gltf" / "SimpleMorph" / "glTF" / "SimpleMorph.gltf"
MORPH_CUBE = ASSETS / "gltf" / "AnimatedMorphCube" / "glTF-Binary" / "AnimatedMorphCube.glb"
RELATIVE_TOLERANCE = 1e-5  # of the bounding box diagonal


def _blender_evaluate(model: Path, times: list[float], tmp: Path) -> dict:
    """What morph_check.py writes: per mesh object, its world vertices at each time."""
    if BLENDER is None:
        pytest.skip("blender is not installed (apt-get install blender python3-numpy)")
    out = tmp / f"{model.stem}.json"
    result = subprocess.run(
        [BLENDER, "--background", "--factory-startup", "--python-exit-code", "1",
         "--python", str(SCRIPT), "--", str(model), json.dumps(times), str(out)],
        env=_blender_env(tmp), cwd=ROOT, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads(out.read_text(encoding="utf-8"))


def _ours(character: Character, animation: Animation, t: float) -> np.ndarray:
    """Our CPU evaluation at time t: morph weights of the clip, morphs, then skinning."""
    weights = character_morph_weights(character, animation, t)
    tr, rot, sc = animation.sample(character.skeleton, t)
    positions, _, _ = posed_mesh(character, tr, rot, sc, "lbs", weights)
    return positions.astype(np.float64)


def _check_against_blender(
    model: Path, times: list[float], tmp: Path, names_in_file: bool = True
) -> None:
    """`names_in_file`: the file names its targets (else Blender calls them target_<m>)."""
    character = load_character(model)
    animation = character.animations[0]
    blender = _blender_evaluate(model, times, tmp)
    (obj,) = blender["objects"]  # both samples and our files hold one mesh object
    assert len(obj["shape_keys"]) == len(character.morph_names())
    if names_in_file:
        assert obj["shape_keys"] == list(character.morph_names())
    lower, upper = character.bounds()
    diagonal = float(np.linalg.norm(upper - lower))
    moved = 0.0
    for frame in obj["frames"]:
        ours = _ours(character, animation, frame["time"])
        theirs = np.array(frame["points"])
        assert theirs.shape == ours.shape  # the importer keeps every vertex, in order
        expected = character_morph_weights(character, animation, frame["time"])
        assert np.allclose(frame["values"], expected, atol=1e-5)  # Blender: float32 frames
        error = float(np.abs(_blender_axes(ours) - theirs).max())
        assert error <= RELATIVE_TOLERANCE * diagonal, (frame["time"], error, diagonal)
        moved = max(moved, float(np.abs(ours - _ours(character, animation, times[0])).max()))
    assert moved > 0.05 * diagonal  # the clip really moves the shapes at the times compared


def test_simple_morph_matches_blender(tmp_path):
    _check_against_blender(
        SIMPLE_MORPH, [0.0, 0.5, 1.25, 2.7, 3.55, 4.0], tmp_path, names_in_file=False
    )


def test_animated_morph_cube_matches_blender(tmp_path):
    # POSITION, NORMAL and TANGENT deltas under a node with a rotation and a scale of 100; the
    # targets are named by their POSITION accessors ("thin", "angle"), as Blender names them
    assert load_character(MORPH_CUBE).morph_names() == ("thin", "angle")
    _check_against_blender(MORPH_CUBE, [0.0, 0.37, 1.3, 2.05, 3.33, 4.1], tmp_path)


@pytest.mark.parametrize("interpolation", ["CUBICSPLINE", "STEP"])
def test_written_weights_channels_match_blender(tmp_path, interpolation):
    source = load_character(SIMPLE_MORPH)
    names = source.morph_names()
    times = np.array([0.0, 0.8, 1.7, 3.0])
    values = np.array([[0.0, 0.2], [0.9, 0.0], [0.3, 1.0], [0.0, 0.5]])
    if interpolation == "CUBICSPLINE":
        tangents = np.array([[0.0, 1.5], [-0.5, 0.0], [0.4, -1.0], [0.0, 0.0]])
        values = np.stack([tangents * 0.5, values, tangents], axis=1)  # in, value, out
    clip = Animation(
        "shapes", (), morph_channels=(MorphChannel(names, times, values, interpolation),)
    )
    character = Character(source.name, source.skeleton, source.meshes, [clip])
    path = save_gltf(tmp_path / f"{interpolation.lower()}.glb", character)
    # between keys for STEP; at the keys for CUBICSPLINE (Blender drops its tangents)
    at = [0.0, 0.3, 1.1, 1.69, 2.2, 2.95] if interpolation == "STEP" else times.tolist()
    _check_against_blender(path, at, tmp_path)
