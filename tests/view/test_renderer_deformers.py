"""GPU skinning of the deformers beyond LBS and DQS (centers of rotation, bulge-free DQS) in
the transform-feedback pass, against the CPU reference (rig.skinning.make_skinner)."""

from __future__ import annotations

import numpy as np
import pytest

from rig.deform.measures import segment_distance
from rig.deform.modes import SKINNING_MODES
from rig.skinning import make_skinner
from rig.view.renderer import Renderer
from tests.support.deform_shapes import capped_cylinder, middle_joint_pose
from tests.view.test_renderer import SAMPLES, diagonal, load, posed_palette

NEW_MODES = [m for m in SKINNING_MODES if m not in ("lbs", "dqs")]


def cpu_skin(character, palette, mode: str, **options) -> np.ndarray:
    return np.concatenate([
        make_skinner(mode, m, character.skeleton, **options)(palette.astype(np.float64))[0]
        for m in character.meshes
    ])  # fmt: skip


def assert_gpu_matches_cpu(renderer, character, palette, mode, **options):
    gpu, gpu_normals = renderer.skinned_vertices()
    cpu = cpu_skin(character, palette, mode, **options)
    assert gpu.shape == cpu.shape == (character.num_vertices, 3)
    error = np.abs(gpu - cpu).max()
    assert error <= 1e-5 * diagonal(cpu), f"{mode}: GPU vs CPU off by {error}"
    np.testing.assert_allclose(np.linalg.norm(gpu_normals, axis=1), 1.0, atol=1e-4)
    return gpu


@pytest.mark.parametrize("mode", NEW_MODES)
@pytest.mark.parametrize("sample", SAMPLES)
def test_transform_feedback_matches_cpu_skinning(gl, assets, sample, mode):
    character = load(assets, sample)
    renderer = Renderer(gl, character, skinning=mode)
    try:
        _, palette, palette_dq = posed_palette(character, seed=7)
        renderer.upload_palette(palette, palette_dq)
        assert_gpu_matches_cpu(renderer, character, palette, mode)
    finally:
        renderer.release()


def test_default_character_feedback_matches_cpu_in_every_mode(gl):
    from rig.formats import default_character

    character = default_character()
    renderer = Renderer(gl, character)
    try:
        _, palette, palette_dq = posed_palette(character, seed=3)
        renderer.upload_palette(palette, palette_dq)
        seen = []
        for _ in SKINNING_MODES:  # the L key's cycle reaches every mode
            mode = renderer.toggle_skinning()
            seen.append(mode)
            assert_gpu_matches_cpu(renderer, character, palette, mode)
        assert sorted(seen) == sorted(SKINNING_MODES) and renderer.skinning == "lbs"
    finally:
        renderer.release()


def test_the_modes_differ_on_the_gpu_where_their_papers_say(gl):
    cylinder = capped_cylinder(segments=24, rings=41)
    renderer = Renderer(gl, cylinder, bulge_strength=0.5)
    try:
        world, palette = middle_joint_pose(cylinder, (1.0, 0.0, 0.0), 90.0)
        from rig.transforms import dq_from_matrix

        renderer.upload_palette(palette.astype(np.float32), dq_from_matrix(palette).astype("f4"))
        out = {}
        for mode in SKINNING_MODES:
            renderer.skinning = mode
            out[mode] = assert_gpu_matches_cpu(renderer, cylinder, palette, mode,
                                               bulge_strength=0.5)  # fmt: skip
        # the bulge correction pulls the outside of the bend back towards the bones
        heads = world[:, :3, 3]
        reach = {m: segment_distance(p[:-2], heads[:2], heads[1:]).max() for m, p in out.items()}
        assert reach["dqs-bulge-free"] < reach["dqs"] - 1e-3
        assert np.abs(out["cor"] - out["lbs"]).max() > 0.01
    finally:
        renderer.release()


def test_unknown_mode_and_bad_strength_are_clear_errors(gl, cylinder):
    from rig.errors import RigError

    with pytest.raises(RigError, match="cor"):
        Renderer(gl, cylinder, skinning="cubic")
    with pytest.raises(RigError, match="bulge strength"):
        Renderer(gl, cylinder, bulge_strength=2.0)
