"""A keyed animation exported by rig.animate (keys as glTF keys) imported by Blender's own glTF
importer (Debian's Blender 3.4, background mode, tests/blender/keyed_import_check.py): every
fcurve has one keyframe per key, at the key's time, with the key's interpolation (STEP:
CONSTANT, LINEAR: LINEAR, CUBICSPLINE: BEZIER), and Blender's evaluation of them puts the
bone heads where our FK puts the joints (at the keys; between them where no cubic bone is
above: Blender 3.4 drops CUBICSPLINE tangents for its own automatic handles)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rig.animate.edits import SetInterpolation, SetKeys
from rig.animate.files import save_keys_gltf
from rig.animate.project import AnimationProject
from rig.formats import default_character
from rig.skeleton import forward_kinematics
from rig.transforms import quat_from_axis_angle
from tests.blender.test_blender_addon import BLENDER, _blender_env
from tests.support.cli import rig
from tests.support.paths import ROOT

SCRIPT = Path(__file__).with_name("keyed_import_check.py")
TIMES = (0.0, 0.5, 1.25, 2.0, 3.0)
# the root (hips) linear: Blender 3.4's importer keeps a CUBICSPLINE curve's keys but not its
# tangents (io_import: "TODO manage tangent?"; AUTO Bezier handles), so between keys only the
# joints below no cubic bone can be compared
MODES = {"hips": "linear", "l_forearm": "cubic", "r_forearm": "linear", "head": "step"}
BLENDER_MODE = {"cubic": "BEZIER", "linear": "LINEAR", "step": "CONSTANT"}


def test_blender_imports_the_keys_as_keys(tmp_path: Path) -> None:
    if BLENDER is None:
        pytest.skip("blender is not installed (apt-get install blender python3-numpy)")
    character = default_character()
    sk = character.skeleton
    project = AnimationProject.new(sk)
    moving = [sk.names.index(n) for n in MODES]
    for i, t in enumerate(TIMES):
        rot = sk.rest_rotations.copy()
        for j in moving:
            rot[j] = quat_from_axis_angle([1.0, 0.0, 0.0], 0.3 * (i % 3) + 0.1 * j / len(sk.names))
        project.apply(
            SetKeys.of_pose(t, moving, rot, sk.rest_translations[0] + [0.0, 0.05 * i, 0.0])
        )
    for name, mode in MODES.items():
        for t in TIMES:
            project.apply(SetInterpolation(t, mode, (sk.names.index(name),)))  # type: ignore[arg-type]
    glb = save_keys_gltf(tmp_path / "keys.glb", character, project.compiled)
    zip_path = tmp_path / "tangible_rig.zip"
    made = rig("blender-addon", "-o", str(zip_path), timeout=60)
    assert made.returncode == 0, made.stderr
    out = tmp_path / "fcurves.json"
    # the heads at the keys and between them (Blender's default 24 fps: frames = t * 24)
    times = np.array([0.0, 0.5, 0.875, 1.25, 1.6, 2.0, 2.5, 3.0])
    result = subprocess.run(
        [BLENDER, "--background", "--factory-startup", "--python-exit-code", "1",
         "--python", str(SCRIPT), "--", str(zip_path), str(glb), str(out),
         *(str(t * 24.0) for t in times)],
        env=_blender_env(tmp_path), cwd=ROOT, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    data = json.loads(out.read_text(encoding="utf-8"))
    fps = data["fps"]
    curves = {(c["data_path"], c["index"]): c for c in data["curves"]}
    checked = 0
    for name, mode in MODES.items():
        for index in range(4):
            c = curves[(f'pose.bones["{name}"].rotation_quaternion', index)]
            assert c["count"] == len(TIMES), (name, c)
            np.testing.assert_allclose(c["frames"], np.array(TIMES) * fps, atol=1e-3)
            assert c["interpolation"][:-1] == [BLENDER_MODE[mode]] * (len(TIMES) - 1), (name, c)
            checked += 1
    for index in range(3):  # the root's translation: one key per key too
        c = curves[(f'pose.bones["{sk.names[0]}"].location', index)]
        assert c["count"] == len(TIMES)
        checked += 1
    unkeyed = [c for c in data["curves"] if '"spine"' in c["data_path"]]
    assert unkeyed == []  # a bone without keys gets no fcurve
    assert checked == 4 * len(MODES) + 3
    # the values: Blender's evaluation of its curves puts the joints where ours does: at the
    # keys all of them; between keys those below no cubic bone (linear: Blender lerps the
    # quaternion's components where we slerp, within a millimetre here)
    assert fps == 24.0
    rotations, root = project.compiled.evaluate(times)
    translations = np.repeat(sk.rest_translations[None], len(times), axis=0)
    translations[:, 0] = root
    world = forward_kinematics(sk, rotations, translations)[..., :3, 3]
    ours = np.stack([world[..., 0], -world[..., 2], world[..., 1]], axis=-1)  # Blender: +Z up
    cubic = sk.names.index("l_forearm")
    below_cubic = {j for j in range(sk.num_joints) if _descends(sk.parents, j, cubic)}
    for k, heads in enumerate(data["heads"]):
        at_key = bool(np.any(np.isclose(times[k], TIMES)))
        joints = [j for j in range(sk.num_joints) if at_key or j not in below_cubic]
        theirs = np.array([heads[sk.names[j]] for j in joints])
        tolerance = 1e-4 if at_key else 2e-3  # float32 at the keys; nlerp against slerp
        np.testing.assert_allclose(
            theirs, ours[k, joints], atol=tolerance, err_msg=f"t = {times[k]} s"
        )


def _descends(parents: np.ndarray, j: int, ancestor: int) -> bool:
    """Whether joint j is `ancestor` or below it (its position moves with that bone's turn:
    the joints strictly below it; the bone's own head does not move with its rotation)."""
    j = int(parents[j])
    while j >= 0:
        if j == ancestor:
            return True
        j = int(parents[j])
    return False
