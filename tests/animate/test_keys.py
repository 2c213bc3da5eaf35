"""The key model (rig.animate): evaluation (step, slerp, monotone cubic), the edits and their
undo/redo (byte-identical project files), the project file, capture averaging, and glTF/BVH
files with the keys as keys (our importer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.animate.capture import PoseHistory, average_quaternions, moved_bones
from rig.animate.edits import DeleteKeys, InsertKey, MoveKeys, SetInterpolation, SetKeys
from rig.animate.files import keyed_clip, load_keys_gltf, save_keys_bvh, save_keys_gltf
from rig.animate.keys import Key, KeyedAnimation
from rig.animate.project import AnimationProject, load_project, parse_project
from rig.errors import ConfigError, RigError
from rig.formats import default_character, load_bvh
from rig.transforms import quat_angle, quat_from_axis_angle, quat_slerp

ELBOW = "l_forearm"


def _pose(sk, angles: dict[str, float], lift: float = 0.0):
    rot = sk.rest_rotations.copy()
    for name, angle in angles.items():
        rot[sk.names.index(name)] = quat_from_axis_angle([1.0, 0.0, 0.0], angle)
    return rot, sk.rest_translations[0] + [0.0, lift, 0.0]


def _project(times=(0.0, 1.0, 2.0, 3.0), angles=(0.0, 1.0, 0.2, 0.9), mode="cubic"):
    character = default_character()
    sk = character.skeleton
    project = AnimationProject.new(sk)
    for t, a in zip(times, angles, strict=True):
        rot, tr = _pose(sk, {ELBOW: a}, lift=0.1 * a)
        project.apply(SetKeys.of_pose(t, range(sk.num_joints), rot, tr, mode))
    return character, project


def _elbow_angle(project, times):
    j = project.skeleton.names.index(ELBOW)
    rot, _ = project.compiled.evaluate(np.asarray(times))
    return 2.0 * np.arctan2(rot[:, j, 0], rot[:, j, 3])


def test_step_holds_linear_slerps_cubic_hits_keys_without_overshoot() -> None:
    _, project = _project()
    j = project.skeleton.names.index(ELBOW)
    keys = project.animation.tracks[j]
    fine = np.linspace(0.0, 3.0, 301)
    cubic = _elbow_angle(project, fine)
    # through every key, and between two keys never beyond them (monotone tangents)
    np.testing.assert_allclose(
        _elbow_angle(project, [0.0, 1.0, 2.0, 3.0]), [0.0, 1.0, 0.2, 0.9], atol=1e-9
    )
    for a, b, lo, hi in ((0, 100, 0.0, 1.0), (100, 200, 0.2, 1.0), (200, 301, 0.2, 0.9)):
        assert cubic[a:b].min() >= lo - 1e-9 and cubic[a:b].max() <= hi + 1e-9
    project.apply(SetInterpolation(0.0, "linear"))
    project.apply(SetInterpolation(1.0, "step"))
    rot, _ = project.compiled.evaluate(np.array([0.25, 1.5, 1.999]))
    q0, q1 = np.array(keys[0].rotation), np.array(keys[1].rotation)
    np.testing.assert_allclose(rot[0, j], quat_slerp(q0, q1, 0.25), atol=1e-12)
    np.testing.assert_allclose(rot[1:, j], [keys[1].rotation] * 2, atol=1e-12)
    # outside the keys the ends hold; a bone without keys keeps its rest rotation
    empty = AnimationProject.new(project.skeleton)
    assert np.allclose(empty.compiled.evaluate(1.0)[0], project.skeleton.rest_rotations)
    np.testing.assert_allclose(_elbow_angle(project, [-1.0, 9.0]), [0.0, 0.9], atol=1e-9)


def test_cubic_tangents_are_zero_at_extremes_and_the_ends() -> None:
    from rig.animate.curves import monotone_tangents

    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    v = np.array([[0.0], [1.0], [0.5], [0.7], [2.0]])
    m = monotone_tangents(t, v)[:, 0]
    assert m[0] == 0 and m[-1] == 0 and m[1] == 0  # 1.0 is a maximum
    assert m[3] > 0  # rising on both sides


def test_edits_undo_redo_give_byte_identical_files(tmp_path: Path) -> None:
    _, project = _project()
    sk = project.skeleton
    files = [project.save(tmp_path / "0.json").read_bytes()]
    rot, tr = project.compiled.evaluate(1.5)
    edits = [
        MoveKeys(2.0, 2.5),
        SetInterpolation(1.0, "step"),
        InsertKey.between(project.animation, 1.5, rot, tr),
        DeleteKeys(3.0),
        SetKeys.of_pose(4.0, [sk.names.index(ELBOW)], *_pose(sk, {ELBOW: 0.4})),
        DeleteKeys(0.0, (sk.names.index("head"),)),
    ]
    for i, edit in enumerate(edits, 1):
        project.apply(edit)
        files.append(project.save(tmp_path / f"{i}.json").read_bytes())
    assert len(set(files)) == len(files)  # every edit changed the file
    for i in range(len(edits) - 1, -1, -1):
        project.undo()
        assert project.to_json().encode() == files[i]
    with pytest.raises(RigError, match="nothing to undo"):
        AnimationProject.new(sk).undo()
    for i in range(1, len(edits) + 1):
        project.redo()
        assert project.to_json().encode() == files[i]
    # a new edit after an undo drops the redo stack
    project.undo()
    project.apply(MoveKeys(1.0, 1.2))
    assert not project.can_redo


def test_edits_keep_keys_sorted_and_move_replaces() -> None:
    _, project = _project()
    anim = project.apply(MoveKeys(0.0, 2.0))
    assert anim.key_times() == (1.0, 2.0, 3.0)
    head = project.skeleton.names.index("head")
    assert len(anim.tracks[head]) == 3
    assert project.animation.tracks[project.skeleton.names.index(ELBOW)][1].rotation == (
        0.0,
        0.0,
        0.0,
        1.0,
    )
    rot, tr = project.compiled.evaluate(1.5)
    inserted = project.apply(InsertKey.between(project.animation, 1.5, rot, tr))
    assert inserted.key_times() == (1.0, 1.5, 2.0, 3.0)
    with pytest.raises(RigError, match="no key at 0.700"):
        project.apply(DeleteKeys(0.7))
    with pytest.raises(RigError, match="before 0 s"):
        project.apply(MoveKeys(1.0, -1.0))


def test_project_file_round_trips_and_bad_files_name_the_key(tmp_path: Path) -> None:
    _, project = _project(mode="linear")
    project.apply(SetInterpolation(1.0, "step"))
    path = project.save(tmp_path / "anim.json")
    loaded = load_project(path)
    assert loaded == project.animation
    assert AnimationProject(project.skeleton, loaded).to_json() == path.read_text(encoding="utf-8")
    text = path.read_text(encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bones.hips\[1\].i must be one of"):
        parse_project(text.replace('"i": "step"', '"i": "bouncy"', 1), "x.json")
    with pytest.raises(ConfigError, match="not a Tangible Rig keys project"):
        parse_project('{"format": "other"}', "x.json")
    with pytest.raises(ConfigError, match='is not one of "joints"'):
        parse_project(text.replace('"l_forearm": [', '"l_elbow": [', 1), "x.json")


def test_average_of_a_trembling_pose_is_the_pose() -> None:
    rng = np.random.default_rng(3)
    true = quat_from_axis_angle([0.0, 0.0, 1.0], 0.8)
    axes = rng.normal(size=(12, 3))
    jitter = quat_from_axis_angle(
        axes / np.linalg.norm(axes, axis=1, keepdims=True), rng.normal(0, 0.02, 12)
    )
    from rig.transforms import quat_mul

    samples = quat_mul(jitter, np.broadcast_to(true, (12, 4)))
    samples[::2] *= -1.0  # the sign of a quaternion does not matter
    mean = average_quaternions(samples[:, None])[0]
    assert quat_angle(mean, true) < quat_angle(samples[0], true) / 2 + 0.005
    history = PoseHistory(joints=1, capacity=8, window_s=0.1)
    for i in range(20):  # 20 poses 10 ms apart: only the last 10 are in the window
        q = true if i >= 10 else quat_from_axis_angle([1.0, 0.0, 0.0], 1.0)
        history.push(i * 10_000_000, q[None], np.array([0.0, i, 0.0]))
    rot, tr, count = history.average(190_000_000)
    assert count == 8 and quat_angle(rot[0], true) < 1e-9  # the ring keeps 8
    assert tr[1] == pytest.approx(np.mean(range(12, 20)))
    assert history.average(-1) is None
    assert moved_bones(np.array([true, true]), np.array([true, [0, 0, 0, 1.0]])).tolist() == [
        False,
        True,
    ]


def test_gltf_keys_are_keys_and_reimport_the_same(tmp_path: Path) -> None:
    character, project = _project()
    sk = project.skeleton
    elbow, head = sk.names.index(ELBOW), sk.names.index("head")
    project.apply(SetInterpolation(1.0, "step", (head,)))  # head mixes modes: CUBICSPLINE + extras
    for t in (0.0, 1.0, 2.0):
        project.apply(SetInterpolation(t, "linear", (sk.names.index("r_forearm"),)))
    clip, mixed = keyed_clip(project.compiled)
    by = {(c.joint, c.path): c for c in clip.channels}
    assert by[(ELBOW, "rotation")].interpolation == "CUBICSPLINE"
    assert by[("r_forearm", "rotation")].interpolation == "LINEAR"
    assert by[("hips", "translation")].times.tolist() == [0.0, 1.0, 2.0, 3.0]
    assert mixed == {"head": "cscc", "r_forearm": "lllc"}
    path = save_keys_gltf(tmp_path / "anim.glb", character, project.compiled)
    imported = load_keys_gltf(path, sk).animation
    assert imported.key_count == project.animation.key_count
    for j in range(sk.num_joints):
        a, b = imported.tracks[j], project.animation.tracks[j]
        assert [k.time for k in a] == [k.time for k in b]
        assert [k.interpolation for k in a] == [k.interpolation for k in b]
        np.testing.assert_allclose([k.rotation for k in a], [k.rotation for k in b], atol=1e-6)
    np.testing.assert_allclose(
        [k.translation for k in imported.tracks[0]],
        [k.translation for k in project.animation.tracks[0]],
        atol=1e-6,
    )
    fine = np.linspace(0, 3, 91)
    again = AnimationProject(sk, imported)
    np.testing.assert_allclose(
        again.compiled.evaluate(fine)[0], project.compiled.evaluate(fine)[0], atol=1e-5
    )
    assert _elbow_angle(project, [1.0])[0] == pytest.approx(1.0)
    assert elbow != head


def test_bvh_is_the_curve_at_the_project_fps(tmp_path: Path) -> None:
    _, project = _project()
    path = save_keys_bvh(tmp_path / "anim.bvh", project.compiled)
    sk, anim, fps = load_bvh(path)
    assert fps == pytest.approx(30.0)
    times = anim.frame_times(fps)
    assert len(times) == 91
    _, rot, _ = anim.sample_frames(sk, times)
    j = sk.names.index(ELBOW)
    ours, _ = project.compiled.evaluate(times)
    assert np.max(quat_angle(rot[:, j], ours[:, project.skeleton.names.index(ELBOW)])) < 1e-4


def test_a_key_refuses_bad_values() -> None:
    with pytest.raises(RigError, match="interpolation 'bezier'"):
        Key(0.0, (0.0, 0.0, 0.0, 1.0), None, "bezier")  # type: ignore[arg-type]
    with pytest.raises(RigError, match="finite time"):
        Key(-1.0, (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(RigError, match="only the root"):
        KeyedAnimation(("a", "b"), ((), (Key(0.0, (0, 0, 0, 1.0), (0, 0, 0.0)),)))


def test_curves_rebuilt_after_an_edit_equal_a_fresh_build() -> None:
    from rig.animate.curves import compile_keys

    _, project = _project()
    sk = project.skeleton
    before = project.compiled
    project.apply(SetKeys.of_pose(1.5, [sk.names.index(ELBOW)], *_pose(sk, {ELBOW: 2.0})))
    after = project.compiled
    reused = [a is b for a, b in zip(before.curves, after.curves, strict=True)]
    assert reused.count(False) == 1  # only the elbow's curve was built again
    times = np.linspace(0.0, 3.0, 61)
    fresh = compile_keys(project.animation, sk).evaluate(times)
    np.testing.assert_array_equal(after.evaluate(times)[0], fresh[0])
    np.testing.assert_array_equal(after.evaluate(times)[1], fresh[1])


def test_keyed_gltf_passes_the_khronos_validator(tmp_path: Path) -> None:
    from tests.session.gltf_validator import validate

    character, project = _project()
    sk = project.skeleton
    project.apply(SetInterpolation(1.0, "step", (sk.names.index("head"),)))  # mixed: extras
    project.apply(SetInterpolation(0.0, "linear", (sk.names.index("neck"),)))
    project.apply(SetInterpolation(2.0, "step", (sk.names.index("spine"),)))
    path = save_keys_gltf(tmp_path / "keys.glb", character, project.compiled)
    issues = validate(path)
    assert issues["numErrors"] == 0, issues["messages"][:5]
    assert issues["numWarnings"] == 0, issues["messages"][:5]


def test_a_third_party_clip_loads_as_keys_that_play_the_same(assets: Path) -> None:
    from rig.formats import load_gltf

    path = assets / "gltf" / "CesiumMan" / "glTF-Binary" / "CesiumMan.glb"
    character = load_gltf(path)
    clip = character.animations[0]
    imported = load_keys_gltf(path, character.skeleton)
    rotation_keys = sum(len(ch.times) for ch in clip.channels if ch.path == "rotation")
    root = imported.animation.root
    root_has_rotation = any(
        ch.path == "rotation" and ch.joint == character.skeleton.names[root] for ch in clip.channels
    )
    assert imported.animation.key_count >= rotation_keys - (0 if root_has_rotation else 1)
    times = np.linspace(clip.start, clip.duration, 97)
    ours, _ = AnimationProject(character.skeleton, imported.animation).compiled.evaluate(times)
    _, theirs, _ = clip.sample_frames(character.skeleton, times)
    assert np.degrees(quat_angle(ours, theirs)).max() < 1e-3  # key times put on the frames
    assert any("scale" in note for note in imported.notes)  # what could not be a key is said
