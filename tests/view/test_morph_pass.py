"""The morph targets' GPU pre-pass (rig.view.morph_pass, EGL transform feedback) against the CPU
evaluation (rig.morphs, then rig.skinning: what `rig pose` writes): alone, and under the
renderer's skinning at a non-rest pose, within 1e-5 of the bounding-box diagonal."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import RigError
from rig.formats import load_character
from rig.formats.posing import posed_mesh
from rig.morphs import morph_vertices
from rig.view.geometry import pack_vertices
from rig.view.morph_pass import MAX_MORPH_TARGETS, MorphPass
from rig.view.renderer import Renderer
from tests.support.morphs import with_morph_targets
from tests.view.test_renderer import diagonal, posed_palette

SAMPLES = [
    "gltf/SimpleMorph/glTF/SimpleMorph.gltf",
    "gltf/AnimatedMorphCube/glTF-Binary/AnimatedMorphCube.glb",
]


@pytest.mark.parametrize("sample", SAMPLES)
def test_pre_pass_matches_cpu_morphs(gl, assets, sample):
    character = load_character(assets / sample)
    mesh = character.meshes[0]
    vbo = gl.buffer(pack_vertices(mesh, character.skeleton.num_joints).tobytes())
    fbo = gl.simple_framebuffer((4, 4))
    morph = MorphPass(gl, mesh, vbo)
    try:
        fbo.use()
        size = diagonal(mesh.positions)
        for weights in ([0.0, 0.0], [0.3, 0.8], [1.0, -0.25], [2.0, 1.5]):
            morph.set_weights(np.array(weights))
            assert morph.run()
            assert not morph.run()  # unchanged weights: the pass does not run again
            gpu, gpu_normals = morph.morphed_vertices()
            cpu, cpu_normals = morph_vertices(mesh, weights)
            assert np.abs(gpu - cpu).max() <= 1e-5 * size, weights
            assert np.abs(gpu_normals - cpu_normals).max() <= 1e-5, weights
        assert np.abs(gpu - mesh.positions).max() > 0.05 * size  # the targets moved it
    finally:
        morph.release()
        vbo.release()
        fbo.release()


@pytest.mark.parametrize("mode", ["lbs", "dqs"])
def test_renderer_skins_the_morphed_vertices(gl, cylinder, mode):
    character = with_morph_targets(cylinder)
    renderer = Renderer(gl, character, skinning=mode)
    try:
        # before any weights are set: the meshes' default weights
        rest_gpu, _ = renderer.skinned_vertices()
        rest_cpu, _, _ = posed_mesh(character, *_rest(character), mode)
        assert np.abs(rest_gpu - rest_cpu).max() <= 1e-5 * diagonal(rest_cpu)
        joint_world, palette, palette_dq = posed_palette(character, seed=11)
        local = _local_pose(character, joint_world)
        renderer.upload_palette(palette, palette_dq)
        moved = 0.0
        for weights in ([0.0, 0.0, 0.0], [0.9, -0.4, 0.2], [0.0, 1.0, 0.0]):
            renderer.set_morph_weights(np.array(weights))
            gpu, gpu_normals = renderer.skinned_vertices()
            cpu, cpu_normals, _ = posed_mesh(character, *local, mode, np.array(weights))
            error = np.abs(gpu - cpu).max()
            assert error <= 1e-5 * diagonal(cpu), (weights, error)
            assert np.abs(gpu_normals - cpu_normals).max() <= 1e-4
            moved = max(moved, float(np.abs(gpu - rest_gpu).max()))
        assert moved > 0.01 * diagonal(rest_cpu)
    finally:
        renderer.release()


def test_too_many_targets_is_a_clear_error(gl, cylinder):
    names = tuple(f"t{i}" for i in range(MAX_MORPH_TARGETS + 1))
    character = with_morph_targets(cylinder, names)
    with pytest.raises(RigError, match="morph targets"):
        Renderer(gl, character)


def _rest(character):
    sk = character.skeleton
    return sk.rest_translations, sk.rest_rotations, sk.rest_scales


def _local_pose(character, joint_world):
    """(translations, rotations, scales) local pose whose FK is `joint_world` (J, 4, 4)."""
    from rig.transforms import matrix_to_trs

    sk = character.skeleton
    local = joint_world.copy()
    parents = np.asarray(sk.parents)
    child = parents >= 0
    local[child] = np.linalg.inv(joint_world[parents[child]]) @ joint_world[child]
    return matrix_to_trs(local)


def test_a_clip_plays_its_weights_channels_through_the_pre_pass(gl, assets):
    from rig.morphs import character_morph_weights
    from rig.view.sources import AnimationSource

    character = load_character(assets / SAMPLES[1])  # AnimatedMorphCube: a weights clip
    clip = character.animations[0]
    source = AnimationSource(character, clip)
    source.use_frame_clock(2.0)  # frame k at k / 2 s
    renderer = Renderer(gl, character)
    try:
        seen = []
        for _ in range(5):
            frame = source.update(source.clock_ns())
            t = source.position_s + clip.start
            np.testing.assert_allclose(
                frame.morph_weights, character_morph_weights(character, clip, t), atol=1e-12
            )
            renderer.upload_palette(frame.palette, frame.palette_dq)
            renderer.set_morph_weights(frame.morph_weights)
            gpu, _ = renderer.skinned_vertices()
            cpu, _, _ = posed_mesh(
                character, *clip.sample(character.skeleton, t), "lbs", frame.morph_weights
            )
            assert np.abs(gpu - cpu).max() <= 1e-5 * diagonal(cpu)
            seen.append(frame.morph_weights.copy())
            source.advance_frame()
        assert np.ptp(np.array(seen), axis=0).max() > 0.3  # the clip moved the weights
    finally:
        renderer.release()


@pytest.mark.parametrize("active", [8, 9])
def test_more_active_targets_than_the_shader_slots_give_the_same_vertices(gl, cylinder, active):
    # the shader applies up to ACTIVE_SLOTS non-zero weights; beyond that the CPU does it
    names = tuple(f"t{i}" for i in range(10))
    character = with_morph_targets(cylinder, names)
    mesh = character.meshes[0]
    vbo = gl.buffer(pack_vertices(mesh, character.skeleton.num_joints).tobytes())
    fbo = gl.simple_framebuffer((4, 4))
    morph = MorphPass(gl, mesh, vbo)
    try:
        fbo.use()
        weights = np.zeros(10)
        weights[10 - active :] = np.linspace(-0.5, 0.9, active)
        morph.set_weights(weights)
        assert morph.run()
        gpu, gpu_normals = morph.morphed_vertices()
        cpu, cpu_normals = morph_vertices(mesh, weights)
        assert np.abs(gpu - cpu).max() <= 1e-5 * diagonal(cpu)
        assert np.abs(gpu_normals - cpu_normals).max() <= 1e-5
    finally:
        morph.release()
        vbo.release()
        fbo.release()
