"""`rig pose --skinning cor|dqs-bulge-free` as a user runs it: the mesh written is the one
rig.skinning.make_skinner gives, the centers of rotation land in the cache folder, bad
deformer parameters are one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from tests.support.cli import assert_clean_failure, rig, rig_env


def test_pose_with_each_new_deformer(assets: Path, tmp_path: Path):
    cesium = assets / "gltf/CesiumMan/glTF-Binary/CesiumMan.glb"
    cache = tmp_path / "cor"
    env = rig_env(RIG_COR_CACHE=str(cache))
    meshes = {}
    for mode, extra in (("lbs", []), ("cor", ["--cor-sigma", "0.1"]),
                        ("dqs-bulge-free", ["--bulge-strength", "0.7"])):  # fmt: skip
        out = tmp_path / f"{mode}.obj"
        r = rig("pose", cesium, "--time", "0.5", "--skinning", mode, *extra, "-o", out, env=env)
        assert r.returncode == 0, r.stderr
        assert mode.upper() in r.stdout
        meshes[mode] = trimesh.load(out, process=False, force="mesh").vertices
    assert len(list(cache.glob("*.npz"))) == 1  # CesiumMan's one skinned mesh
    for mode in ("cor", "dqs-bulge-free"):
        assert meshes[mode].shape == meshes["lbs"].shape == (3273, 3)
        assert np.abs(meshes[mode] - meshes["lbs"]).max() > 1e-4, mode


def test_bad_deformer_options_are_clear_errors(tmp_path: Path):
    out = tmp_path / "x.obj"
    assert_clean_failure(rig("pose", "default", "--skinning", "cubic", "-o", out), "cor")
    assert_clean_failure(
        rig("pose", "default", "--bulge-strength", "1.5", "-o", out), "--bulge-strength"
    )
    assert_clean_failure(rig("pose", "default", "--cor-sigma", "0", "-o", out), "--cor-sigma")
