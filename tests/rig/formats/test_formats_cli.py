"""`rig pose`, `rig convert`, `rig info` in a subprocess, as a user runs them."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.support import cli


def rig(*args: object, ok: bool = True) -> subprocess.CompletedProcess[str]:
    """`rig ARGS` with a bare environment (no display, no user settings); `ok`: it must work."""
    out = cli.rig(*args, env=cli.rig_env({"PATH": "/usr/bin:/bin", "HOME": str(Path.home())}))
    if ok:
        assert out.returncode == 0, out.stderr
    return out


def test_info_json_of_default_and_bvh(assets: Path):
    info = json.loads(rig("info", "default", "--json").stdout)
    assert info["kind"] == "character" and info["joints"] == 21
    assert info["meshes"][0]["name"] == "body" and info["influences_max"] <= 4
    assert 1.6 < info["bounds"]["size"][1] < 1.8
    info = json.loads(rig("info", assets / "bvh/cmu/02_01.bvh", "--json").stdout)
    assert info["kind"] == "motion" and info["frames"] == 344
    assert info["animations"][0]["channels_by_path"]["translation"] == 1
    text = rig("info", assets / "gltf/CesiumMan/glTF-Binary/CesiumMan.glb").stdout
    assert "animations" in text and "57" in text and "Cesium_Man" in text


def test_pose_gltf_animation_and_bvh_motion(assets: Path, tmp_path: Path):
    cesium = assets / "gltf/CesiumMan/glTF-Binary/CesiumMan.glb"
    a = tmp_path / "a.obj"
    b = tmp_path / "b.obj"
    rig("pose", cesium, "--time", "0", "-o", a)
    out = rig("pose", cesium, "--animation", "0", "--time", "0.5", "--skinning", "dqs", "-o", b)
    assert "DQS" in out.stdout
    ma = trimesh.load(a, process=False, force="mesh")
    mb = trimesh.load(b, process=False, force="mesh")
    assert len(ma.vertices) == len(mb.vertices) == 3273
    assert np.abs(ma.vertices - mb.vertices).max() > 0.01  # the walk moved the mesh
    walk = tmp_path / "walk.ply"
    rig("pose", "default", "--motion", assets / "bvh/cmu/02_01.bvh", "--time", "1.0", "-o", walk)
    mw = trimesh.load(walk, process=False, force="mesh")
    assert len(mw.vertices) == 13380 and mw.vertices[:, 1].min() > -0.1


def test_convert_bvh_to_glb_and_back(assets: Path, tmp_path: Path):
    glb = tmp_path / "walk.glb"
    rig("convert", assets / "bvh/cmu/02_01.bvh", "--character", "default", "-o", glb)
    info = json.loads(rig("info", glb, "--json").stdout)
    assert info["vertices"] == 13380 and info["animations"][0]["duration"] == pytest.approx(
        2.858, abs=0.01
    )
    bvh = tmp_path / "walk.bvh"
    rig("convert", glb, "-o", bvh, "--fps", "24")
    info = json.loads(rig("info", bvh, "--json").stdout)
    assert info["joints"] == 21 and info["fps"] == pytest.approx(24.0)
    resampled = tmp_path / "walk10.glb"
    rig("convert", glb, "--fps", "10", "-o", resampled)
    info = json.loads(rig("info", resampled, "--json").stdout)
    assert info["vertices"] == 13380  # a character stays a character
    assert info["animations"][0]["keys"] == 22 * 29  # 22 channels, 0 .. 2.8 s at 10 fps
    skel = tmp_path / "skel.glb"
    rig("convert", assets / "bvh/extra/fairmotion_sinusoidal.bvh", "-o", skel)
    info = json.loads(rig("info", skel, "--json").stdout)
    assert info["kind"] == "skeleton" and info["joints"] == 4


@pytest.mark.parametrize(
    "args,words",
    [
        (("info", "{tmp}/junk.glb"), ["junk.glb", "magic"]),
        (("pose", "{tmp}/junk.glb", "-o", "{tmp}/o.obj"), ["junk.glb"]),
        (("convert", "{tmp}/bad.bvh", "-o", "{tmp}/o.glb"), ["bad.bvh:"]),
        (("info", "{tmp}/thing.fbx"), ["unknown character format"]),
        (("pose", "default", "-o", "{tmp}/o.fbx"), ["o.fbx"]),
        (("pose", "default", "--animation", "run", "-o", "{tmp}/o.obj"), ["no animations"]),
        (("info", "{tmp}/missing.glb"), ["missing.glb"]),
    ],
)
def test_bad_input_is_one_error_line(tmp_path: Path, args, words):
    (tmp_path / "junk.glb").write_bytes(b"not a glb at all, really")
    (tmp_path / "bad.bvh").write_text(
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2\n"
    )
    (tmp_path / "thing.fbx").write_bytes(b"x")
    out = rig(*(a.format(tmp=tmp_path) for a in args), ok=False)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rig: error:"), out.stderr
    assert "Traceback" not in out.stderr
    for w in words:
        assert w in lines[0]
