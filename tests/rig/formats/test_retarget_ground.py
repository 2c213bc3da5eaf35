"""`rig convert CLIP.bvh --character default` stands the feet on the floor (issue 8 #24): the
CMU walks used to float 6 to 8 cm above it. Each frame the lowest sole is put on the floor,
as the live foot pins do; a jump in the source stays a jump."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from rig.formats import default_character, load_character
from rig.formats.bvh import load_bvh
from rig.skeleton import forward_kinematics, skinning_palette
from rig.skinning import LinearBlendSkinner
from tests.support.paths import ROOT


@pytest.fixture(scope="module")
def skinner():
    """Skin the default character's body on the CPU (the lowest vertex is the sole)."""
    mesh = default_character().meshes[0]
    sk = default_character().skeleton
    return LinearBlendSkinner(
        mesh.joints, mesh.weights, sk.num_joints, mesh.positions, mesh.normals
    )


def lowest_points(character, animation, skinner, fps: float) -> np.ndarray:
    """(T,) the lowest skinned vertex's height at each frame of `animation`."""
    sk = character.skeleton
    tr, rot, sc = animation.sample_frames(sk, animation.frame_times(fps))
    palette = skinning_palette(forward_kinematics(sk, rot, tr, sc), sk.inverse_bind)
    return np.array([skinner(p.astype(np.float32))[0][:, 1].min() for p in palette])


def convert(*args) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "rig", "convert", *map(str, args)],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("clip", ["02_01", "07_01", "09_01"])  # walk, walk, run
def test_converted_cmu_clips_stand_on_the_floor(assets, tmp_path, skinner, clip):
    out = tmp_path / f"{clip}.glb"
    convert(assets / f"bvh/cmu/{clip}.bvh", "--character", "default", "-o", out)
    character = load_character(out)
    lowest = lowest_points(character, character.animations[0], skinner, 30.0)
    assert abs(lowest.min()) < 0.01  # the lowest sole over the clip is on the floor
    assert np.percentile(np.abs(lowest), 95) < 0.01  # and the stance foot, frame by frame
    # without grounding the feet float (what the issue saw), so the test measures something
    raw = tmp_path / f"{clip}-raw.glb"
    convert(assets / f"bvh/cmu/{clip}.bvh", "--character", "default", "--no-ground", "-o", raw)
    floating = load_character(raw)
    assert np.median(lowest_points(floating, floating.animations[0], skinner, 30.0)) > 0.04


def test_a_jump_in_the_source_stays_in_the_air(assets, skinner):
    """The walk with the whole body lifted 40 cm for half a second: the character leaves the
    floor there (per-frame grounding alone would crouch instead), and stands elsewhere."""
    from rig.animation import Animation
    from rig.formats.posing import foot_contacts, motion_on_skeleton

    src, clip, fps = load_bvh(assets / "bvh/cmu/02_01.bvh")
    times = clip.frame_times(fps)
    tr, rot, _ = clip.sample_frames(src, times)
    scale = 0.0566  # CMU units per metre of this character (the retarget's leg ratio)
    jump = (times > 1.0) & (times < 1.5)
    tr[jump, 0, 1] += 0.40 / scale * np.sin(np.pi * (times[jump] - 1.0) / 0.5)
    jumping = Animation.from_frames("jump", fps, tr, rot, joints=list(src.names),
                                    translation_joints=[0])  # fmt: skip
    character = default_character()
    anim = motion_on_skeleton(
        src, jumping, character.skeleton, 30.0, contacts=foot_contacts(character)
    )
    lowest = lowest_points(character, anim, skinner, 30.0)
    t = anim.frame_times(30.0)
    peak = np.abs(t - 1.25) < 0.04
    assert lowest[peak].min() > 0.25  # most of the 40 cm jump is kept
    ground = (t < 0.9) | (t > 1.6)
    assert np.percentile(np.abs(lowest[ground]), 95) < 0.01


def test_pose_with_a_motion_stands_on_the_floor(assets, tmp_path):
    import trimesh  # a dependency: its absence is a failure, not a skip

    out = tmp_path / "walk.obj"
    result = subprocess.run(
        [sys.executable, "-m", "rig", "pose", "default", "--motion",
         str(assets / "bvh/cmu/07_01.bvh"), "--time", "1.0", "-o", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    mesh = trimesh.load(out, process=False, force="mesh")
    assert abs(mesh.vertices[:, 1].min()) < 0.01


def test_no_ground_needs_a_character(assets, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "rig", "convert", str(assets / "bvh/cmu/02_01.bvh"),
         "--no-ground", "-o", str(tmp_path / "x.glb")],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 2 and result.stderr.startswith("rig: error:")
    assert "--character" in result.stderr and "Traceback" not in result.stderr
