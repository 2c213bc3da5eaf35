"""Morph targets (blend shapes): loading them from glTF (dense and sparse deltas, names,
default weights), weights channels (STEP, LINEAR, CUBICSPLINE) sampled, applied before
skinning on the CPU (rig.morphs, `rig pose`), written back by save_gltf (Khronos validator
clean, read back the same) and listed by `rig info`."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from rig.animation import Animation, MorphChannel
from rig.character import Character
from rig.errors import FormatError, RigError
from rig.formats import load_character, save_gltf
from rig.formats.posing import posed_mesh
from rig.morphs import add_weighted_deltas, character_morph_weights, morph_vertices
from tests.support.cli import assert_clean_failure, rig
from tests.support.gltf_build import POSITIONS, write_glb
from tests.support.morphs import (
    STRIP_LIFT,
    STRIP_WIDEN_INDICES,
    STRIP_WIDEN_VALUES,
    morphed_strip,
    with_morph_targets,
)
from tests.support.paths import ASSETS, ROOT

SIMPLE_MORPH = ASSETS / "gltf" / "SimpleMorph" / "glTF" / "SimpleMorph.gltf"
MORPH_CUBE = ASSETS / "gltf" / "AnimatedMorphCube" / "glTF-Binary" / "AnimatedMorphCube.glb"


def _strip(tmp_path: Path, **kwargs) -> Character:
    return load_character(write_glb(tmp_path / "strip.glb", *morphed_strip(**kwargs)))


def _validator():
    path = ROOT / "tests" / "session" / "gltf_validator.py"
    spec = importlib.util.spec_from_file_location("_gv", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ------------------------------------------------------------------------------- loading


def test_dense_and_sparse_targets_names_and_default_weights_load(tmp_path):
    mesh = _strip(tmp_path).meshes[0]
    assert mesh.num_morphs == 2
    assert mesh.morph_names == ("lift", "widen")
    np.testing.assert_array_equal(mesh.morph_default_weights, [0.25, 0.0])
    assert mesh.morph_positions is not None
    np.testing.assert_array_equal(mesh.morph_positions[0], STRIP_LIFT)
    widen = np.zeros((6, 3))
    widen[STRIP_WIDEN_INDICES] = STRIP_WIDEN_VALUES  # the sparse accessor, substituted
    np.testing.assert_array_equal(mesh.morph_positions[1], widen)
    assert not mesh.morph_positions.flags.writeable
    # at rest the mesh is drawn with its default weights
    positions, _ = morph_vertices(mesh)
    np.testing.assert_allclose(positions, POSITIONS + 0.25 * STRIP_LIFT, atol=1e-7)


def test_without_target_names_or_weights_the_targets_get_names_and_zero_weights(tmp_path):
    mesh = _strip(tmp_path, names=None, defaults=None).meshes[0]
    assert mesh.morph_names == ("strip.target0", "strip.target1")
    np.testing.assert_array_equal(mesh.morph_default_weights, [0.0, 0.0])


def test_samples_load_with_normal_and_tangent_deltas():
    cube = load_character(MORPH_CUBE).meshes[0]
    assert cube.morph_names == ("thin", "angle")  # their POSITION accessors' names
    assert cube.morph_normals is not None and cube.morph_tangents is not None
    assert cube.tangents is not None and cube.tangents.shape == (24, 4)
    simple = load_character(SIMPLE_MORPH)
    np.testing.assert_array_equal(simple.meshes[0].morph_default_weights, [0.5, 0.5])
    (clip,) = simple.animations
    assert clip.channels == () and clip.morph_targets() == list(simple.morph_names())
    assert clip.duration == pytest.approx(4.0)


def test_node_transform_applies_to_the_deltas():
    # AnimatedMorphCube's node scales by 100 and rotates: our model-space deltas must be the
    # file's deltas through that transform (normalised normals: scaled by the same factor)
    cube = load_character(MORPH_CUBE).meshes[0]
    raw = json.loads((MORPH_CUBE.parent.parent / "glTF" / "AnimatedMorphCube.gltf").read_text())
    top = raw["accessors"][4]["max"][1]  # target 0 POSITION: up to 0.0189 along file +Y
    assert float(np.abs(cube.morph_positions[0]).max()) == pytest.approx(100 * top, rel=1e-5)


def test_weights_output_of_the_wrong_size_is_a_format_error(tmp_path):
    gltf, blob = morphed_strip(
        weights_animation={"times": [0, 1], "values": [0, 0, 1], "interpolation": "LINEAR"}
    )
    with pytest.raises(FormatError, match="weights output"):
        load_character(write_glb(tmp_path / "bad.glb", gltf, blob))


def test_morph_target_allocations_are_bounded(tmp_path, monkeypatch):
    # targets may all name one accessor: what they would allocate is bounded before it is
    import rig.formats.gltf.meshes as meshes

    monkeypatch.setattr(meshes, "MAX_MORPH_VALUES", 11)  # the strip: 2 targets x 6 vertices
    with pytest.raises(FormatError, match="2 morph targets x 6 vertices"):
        _strip(tmp_path)


def test_bad_morph_arrays_are_clear_errors(cylinder_character):
    mesh = cylinder_character.meshes[0]
    v = mesh.num_vertices
    with pytest.raises(RigError, match="morph_positions"):
        dataclasses.replace(mesh, morph_positions=np.zeros((2, v + 1, 3)))
    with pytest.raises(RigError, match="unique name"):
        dataclasses.replace(mesh, morph_positions=np.zeros((2, v, 3)), morph_names=("a", "a"))
    with pytest.raises(RigError, match="morph weights"):
        morph_vertices(dataclasses.replace(mesh, morph_positions=np.zeros((2, v, 3))), [1.0])


# ------------------------------------------------------------------------------ sampling


def test_linear_and_step_weights(tmp_path):
    values = [[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]]
    for interpolation, expected in (
        ("LINEAR", [[0.0, 1.0], [0.25, 0.75], [1.0, 0.0], [0.75, 0.25], [0.5, 0.5]]),
        ("STEP", [[0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [0.5, 0.5]]),
    ):
        character = _strip(
            tmp_path,
            weights_animation={
                "times": [0, 1, 2],
                "values": values,
                "interpolation": interpolation,
            },
        )
        got = character_morph_weights(character, character.animations[0], [0, 0.25, 1, 1.5, 3])
        np.testing.assert_allclose(got, expected, atol=1e-7)


def test_cubic_spline_weights_reproduce_a_cubic_polynomial(tmp_path):
    # Hermite interpolation is exact for cubics: keys holding f and f' give f in between
    def f(t):
        return np.stack([t**3 - 2 * t**2 + 0.5, -0.5 * t**3 + t], axis=-1)

    def df(t):
        return np.stack([3 * t**2 - 4 * t, -1.5 * t**2 + 1], axis=-1)

    times = np.array([0.0, 0.7, 1.5, 2.0])
    values = np.stack([df(times), f(times), df(times)], axis=1)  # in-tangent, value, out-tangent
    character = _strip(
        tmp_path,
        weights_animation={"times": times, "values": values, "interpolation": "CUBICSPLINE"},
    )
    (channel,) = character.animations[0].morph_channels
    assert channel.values.shape == (4, 3, 2)
    t = np.linspace(0.0, 2.0, 41)
    got = character_morph_weights(character, character.animations[0], t)
    np.testing.assert_allclose(got, f(t), atol=2e-6)  # float32 keys


def test_targets_a_clip_does_not_drive_keep_their_default_weight(tmp_path):
    character = _strip(tmp_path)
    clip = Animation("lift only", (), morph_channels=(MorphChannel(("lift",), [0, 1], [[0], [1]]),))
    np.testing.assert_allclose(character_morph_weights(character, clip, 0.5), [0.5, 0.0])
    with pytest.raises(RigError, match="two channels"):
        Animation(
            "twice",
            (),
            morph_channels=(
                MorphChannel(("lift",), [0], [[0]]),
                MorphChannel(("lift", "widen"), [0], [[0, 1]]),
            ),
        )


# ------------------------------------------------------------------------- applying (CPU)


def test_morphs_apply_before_skinning(cylinder_character):
    character = with_morph_targets(cylinder_character)
    sk = character.skeleton
    rotations = sk.rest_rotations.copy()
    rotations[1] = [0.0, 0.0, np.sin(0.4), np.cos(0.4)]  # bend the middle joint
    weights = np.array([0.7, -0.3, 0.0])
    positions, _, _ = posed_mesh(
        character, sk.rest_translations, rotations, sk.rest_scales, "lbs", weights
    )
    # reference: the morphed mesh skinned by a character whose bind mesh *is* that shape
    mesh = character.meshes[0]
    morphed = POSITIONS_OF(mesh) + 0.7 * mesh.morph_positions[0] - 0.3 * mesh.morph_positions[1]
    plain = Character("plain", sk, [dataclasses.replace(cylinder_character.meshes[0], positions=morphed.astype(np.float32))])  # fmt: skip
    reference, _, _ = posed_mesh(plain, sk.rest_translations, rotations, sk.rest_scales, "lbs")
    np.testing.assert_allclose(positions, reference, atol=1e-6)
    unmorphed, _, _ = posed_mesh(
        cylinder_character, sk.rest_translations, rotations, sk.rest_scales, "lbs"
    )
    assert np.abs(positions - unmorphed).max() > 0.01


def POSITIONS_OF(mesh) -> np.ndarray:  # noqa: N802  (reads like the constant it stands for)
    return mesh.positions.astype(np.float64)


def test_zero_weights_read_no_target():
    base = np.ones((4, 3), np.float32)
    deltas = np.full((3, 4, 3), np.nan, np.float32)  # never read when its weight is 0
    deltas[1] = 2.0
    out = add_weighted_deltas(base, deltas, np.array([0.0, 0.5, 0.0]), np.empty_like(base))
    np.testing.assert_array_equal(out, np.full((4, 3), 2.0))


def test_rig_pose_applies_the_clip_weights(tmp_path):
    times, values = [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]]
    path = write_glb(
        tmp_path / "strip.glb",
        *morphed_strip(
            weights_animation={"times": times, "values": values, "interpolation": "LINEAR"}
        ),
    )
    out = tmp_path / "posed.obj"
    result = rig("pose", path, "--time", "1", "-o", out)
    assert result.returncode == 0, result.stderr
    import trimesh

    got = trimesh.load(out, process=False).vertices
    widen = np.zeros((6, 3))
    widen[STRIP_WIDEN_INDICES] = STRIP_WIDEN_VALUES
    np.testing.assert_allclose(got, POSITIONS + STRIP_LIFT + widen, atol=1e-6)


# ------------------------------------------------------------------------------- writing


@pytest.mark.parametrize("interpolation", ["STEP", "LINEAR", "CUBICSPLINE"])
def test_save_gltf_round_trips_targets_and_weights_channels(tmp_path, interpolation):
    times = [0.0, 0.5, 1.25]
    values = np.array([[0.0, 1.0], [1.0, 0.25], [0.5, 0.0]])
    if interpolation == "CUBICSPLINE":
        values = np.stack([values * 0.5, values, -values], axis=1)
    source = _strip(
        tmp_path,
        weights_animation={"times": times, "values": values, "interpolation": interpolation},
    )
    path = save_gltf(tmp_path / "out.glb", source)
    issues = _validator().validate(path)
    assert issues["numErrors"] == 0, issues["messages"][:5]
    assert issues["numWarnings"] == 0, issues["messages"][:5]
    back = load_character(path)
    a, b = source.meshes[0], back.meshes[0]
    assert b.morph_names == a.morph_names
    np.testing.assert_array_equal(b.morph_default_weights, a.morph_default_weights)
    np.testing.assert_allclose(b.morph_positions, a.morph_positions, atol=1e-7)
    (channel,) = back.animations[0].morph_channels
    assert channel.interpolation == interpolation
    t = np.linspace(-0.2, 1.5, 35)
    np.testing.assert_allclose(
        character_morph_weights(back, back.animations[0], t),
        character_morph_weights(source, source.animations[0], t),
        atol=1e-6,
    )


def test_samples_written_back_are_valid_and_evaluate_the_same(tmp_path):
    validator = _validator()
    for source_path in (SIMPLE_MORPH, MORPH_CUBE):
        source = load_character(source_path)
        path = save_gltf(tmp_path / f"{source_path.stem}.glb", source)
        issues = validator.validate(path)
        assert issues["numErrors"] == 0, issues["messages"][:5]
        back = load_character(path)
        clip, clip_back = source.animations[0], back.animations[0]
        lower, upper = source.bounds()
        diagonal = float(np.linalg.norm(upper - lower))
        for t in (0.0, 0.9, 2.3, 3.7):
            ours = posed_mesh(
                source, *clip.sample(source.skeleton, t), "lbs",
                character_morph_weights(source, clip, t),
            )[0]  # fmt: skip
            theirs = posed_mesh(
                back, *clip_back.sample(back.skeleton, t), "lbs",
                character_morph_weights(back, clip_back, t),
            )[0]  # fmt: skip
            assert np.abs(ours - theirs).max() <= 1e-5 * diagonal


def test_meshes_with_different_targets_share_one_target_list(tmp_path, cylinder_character):
    # glTF gives every primitive of a mesh the same targets: a name a mesh lacks is written
    # as zeros, and channels with different key times are merged into one weights channel
    first = with_morph_targets(cylinder_character, ("a", "b"), seed=1).meshes[0]
    second = dataclasses.replace(
        with_morph_targets(cylinder_character, ("c",), seed=2).meshes[0], name="second"
    )
    clip = Animation(
        "two",
        (),
        morph_channels=(
            MorphChannel(("a", "b"), [0.0, 1.0], [[0.0, 1.0], [1.0, 0.0]]),
            MorphChannel(("c",), [0.0, 0.4, 2.0], [[0.0], [1.0], [0.2]]),
        ),
    )
    character = Character("two", cylinder_character.skeleton, [first, second], [clip])
    path = save_gltf(tmp_path / "two.glb", character)
    assert _validator().validate(path)["numErrors"] == 0
    back = load_character(path)
    assert [m.morph_names for m in back.meshes] == [("a", "b", "c")] * 2
    assert back.meshes[0].morph_positions is not None
    np.testing.assert_array_equal(back.meshes[0].morph_positions[2], 0.0)
    np.testing.assert_allclose(back.meshes[1].morph_positions[2], second.morph_positions[0])
    t = np.linspace(0.0, 2.0, 21)
    np.testing.assert_allclose(
        character_morph_weights(back, back.animations[0], t),
        character_morph_weights(character, clip, t),
        atol=1e-6,
    )


# ---------------------------------------------------------------------------------- info


def test_rig_info_lists_targets_and_weights_channels(tmp_path):
    path = write_glb(
        tmp_path / "strip.glb",
        *morphed_strip(
            weights_animation={
                "times": [0, 1], "values": [[0, 0], [1, 1]], "interpolation": "STEP"
            }
        ),
    )  # fmt: skip
    result = rig("info", path, "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    (mesh,) = info["meshes"]
    assert mesh["morph_targets"] == ["lift", "widen"]
    assert mesh["morph_default_weights"] == [0.25, 0.0]
    (channel,) = info["animations"][0]["weights_channels"]
    assert channel["targets"] == ["lift", "widen"] and channel["interpolation"] == "STEP"
    assert channel["keys"] == 2
    text = rig("info", path)
    assert text.returncode == 0, text.stderr
    assert "morph targets" in text.stdout and "lift, widen" in text.stdout
    assert "morph weights channels" in text.stdout


def test_rig_pose_with_a_broken_weights_channel_fails_cleanly(tmp_path):
    gltf, blob = morphed_strip(
        weights_animation={"times": [0, 1], "values": [0, 0, 1], "interpolation": "LINEAR"}
    )
    path = write_glb(tmp_path / "bad.glb", gltf, blob)
    assert_clean_failure(rig("pose", path, "-o", tmp_path / "x.obj"), "weights output")


@pytest.fixture
def cylinder_character() -> Character:
    from tests.support.characters import cylinder_character as build

    return build()
