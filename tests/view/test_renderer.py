"""GPU skinning (EGL, transform feedback and rendered pixels) against the CPU reference."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import RigError
from rig.skeleton import forward_kinematics, skinning_palette
from rig.skinning import DualQuaternionSkinner, LinearBlendSkinner
from rig.transforms import dq_from_matrix, quat_from_axis_angle, quat_mul, quat_normalize
from rig.view.camera import OrbitCamera
from rig.view.geometry import pack_vertices
from rig.view.renderer import Renderer

SAMPLES = [
    "gltf/CesiumMan/glTF-Binary/CesiumMan.glb",
    "gltf/RiggedFigure/glTF-Binary/RiggedFigure.glb",
    "gltf/RiggedSimple/glTF-Binary/RiggedSimple.glb",
]


def posed_palette(character, seed: int, amplitude: float = 0.6):
    """A reproducible non-rest pose: every joint turned up to `amplitude` rad about a random
    axis on top of its rest rotation. Returns (joint_world, palette f32, palette_dq f32)."""
    sk = character.skeleton
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(sk.num_joints, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    turns = quat_from_axis_angle(axes, rng.uniform(-amplitude, amplitude, sk.num_joints))
    rotations = quat_normalize(quat_mul(sk.rest_rotations, turns))
    joint_world = forward_kinematics(sk, rotations)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return (
        joint_world,
        palette.astype(np.float32),
        dq_from_matrix(palette).astype(np.float32),
    )


def cpu_skin(character, palette, mode: str) -> np.ndarray:
    cls = LinearBlendSkinner if mode == "lbs" else DualQuaternionSkinner
    out = []
    for m in character.meshes:
        skinner = cls(m.joints, m.weights, character.skeleton.num_joints, m.positions, m.normals)
        out.append(skinner(palette.astype(np.float64))[0])
    return np.concatenate(out)


def diagonal(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def load(assets, rel):
    from rig.formats.gltf import load_gltf

    return load_gltf(assets / rel)


@pytest.mark.parametrize("mode", ["lbs", "dqs"])
@pytest.mark.parametrize("sample", SAMPLES)
def test_transform_feedback_matches_cpu_skinning(gl, assets, sample, mode):
    character = load(assets, sample)
    renderer = Renderer(gl, character, skinning=mode)
    try:
        _, palette, palette_dq = posed_palette(character, seed=7)
        renderer.upload_palette(palette, palette_dq)
        gpu, gpu_normals = renderer.skinned_vertices()
        cpu = cpu_skin(character, palette, mode)
        assert gpu.shape == cpu.shape == (character.num_vertices, 3)
        rest = np.concatenate([m.positions for m in character.meshes])
        assert np.abs(cpu - rest).max() > 0.01 * diagonal(rest), "the pose must move vertices"
        error = np.abs(gpu - cpu).max()
        assert error <= 1e-5 * diagonal(cpu), f"{mode}: GPU vs CPU off by {error}"
        np.testing.assert_allclose(np.linalg.norm(gpu_normals, axis=1), 1.0, atol=1e-4)
    finally:
        renderer.release()


def test_default_character_feedback_matches_cpu(gl):
    from rig.formats import default_character

    character = default_character()
    renderer = Renderer(gl, character)
    try:
        _, palette, palette_dq = posed_palette(character, seed=3)
        renderer.upload_palette(palette, palette_dq)
        for mode in ("lbs", "dqs"):
            renderer.skinning = mode
            gpu, _ = renderer.skinned_vertices()
            cpu = cpu_skin(character, palette, mode)
            assert np.abs(gpu - cpu).max() <= 1e-5 * diagonal(cpu), mode
    finally:
        renderer.release()


def test_feedback_follows_each_upload_and_mode_switch(gl, cylinder):
    renderer = Renderer(gl, cylinder)
    try:
        rest, _ = renderer.skinned_vertices()  # identity palette: bind pose
        np.testing.assert_allclose(rest, cylinder.meshes[0].positions, atol=1e-6)
        _, palette, palette_dq = twisted(cylinder, np.radians(150))
        renderer.upload_palette(palette, palette_dq)
        lbs, _ = renderer.skinned_vertices()
        renderer.skinning = "dqs"
        dqs, _ = renderer.skinned_vertices()
        assert np.abs(lbs - rest).max() > 0.01
        # at the middle joint LBS collapses the twisted section (candy wrapper), DQS keeps it
        mid = np.abs(cylinder.meshes[0].positions[:, 1] - 0.6) < 1e-6
        r_lbs = np.linalg.norm(lbs[mid][:, [0, 2]], axis=1)
        r_dqs = np.linalg.norm(dqs[mid][:, [0, 2]], axis=1)
        assert r_lbs.max() < 0.5 * 0.12
        np.testing.assert_allclose(r_dqs, 0.12, rtol=1e-4)
    finally:
        renderer.release()


def twisted(character, angle: float):
    """The cylinder's middle joint twisted by `angle` about its bone (the Y axis)."""
    sk = character.skeleton
    rotations = np.array(sk.rest_rotations)
    rotations[1] = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), angle)
    joint_world = forward_kinematics(sk, rotations)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return joint_world, palette.astype(np.float32), dq_from_matrix(palette).astype(np.float32)


def bent(character, angle: float):
    sk = character.skeleton
    rotations = np.array(sk.rest_rotations)
    rotations[1] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), angle)
    joint_world = forward_kinematics(sk, rotations)
    palette = skinning_palette(joint_world, sk.inverse_bind)
    return joint_world, palette.astype(np.float32), dq_from_matrix(palette).astype(np.float32)


def render_mask(gl, renderer, camera, frame, size=(320, 240), grid=False):
    """RGB image (H, W, 3) uint8 (row 0 at the top) and the mask of pixels the character covers."""
    fbo = gl.simple_framebuffer(size)
    try:
        fbo.use()
        joint_world, palette, palette_dq = frame
        renderer.upload_palette(palette, palette_dq)
        renderer.render(
            camera, size, joint_world=joint_world, show_grid=grid, clear_color=(0, 0, 0)
        )
        image = np.frombuffer(fbo.read(components=3), dtype=np.uint8).reshape(size[1], size[0], 3)
        image = image[::-1]  # OpenGL rows are bottom-up
    finally:
        fbo.release()
    return image, image.max(axis=2) > 8


def framed_camera(character) -> OrbitCamera:
    camera = OrbitCamera(yaw=0.0, pitch=0.0)
    camera.aspect = 320 / 240
    camera.frame(*character.bounds(), margin=1.6)
    return camera


def test_pose_change_moves_the_silhouette(gl, cylinder):
    renderer = Renderer(gl, cylinder)
    try:
        camera = framed_camera(cylinder)
        _, rest_mask = render_mask(gl, renderer, camera, bent(cylinder, 0.0))
        _, bent_mask = render_mask(gl, renderer, camera, bent(cylinder, np.radians(70)))
        assert rest_mask.sum() > 2000, "the character must be visible"
        changed = np.logical_xor(rest_mask, bent_mask).sum()
        assert changed > 0.25 * rest_mask.sum()
        # the upper half swung sideways (towards -X on screen for +Z rotation): left of centre
        cols = np.flatnonzero(bent_mask.any(axis=0))
        rest_cols = np.flatnonzero(rest_mask.any(axis=0))
        assert cols.min() < rest_cols.min() - 20
    finally:
        renderer.release()


def test_lbs_and_dqs_differ_visibly_at_a_twisted_joint(gl, cylinder):
    renderer = Renderer(gl, cylinder)
    try:
        camera = framed_camera(cylinder)
        frame = twisted(cylinder, np.radians(160))
        renderer.skinning = "lbs"
        lbs_image, lbs_mask = render_mask(gl, renderer, camera, frame)
        renderer.skinning = "dqs"
        dqs_image, dqs_mask = render_mask(gl, renderer, camera, frame)
        differing = (np.abs(lbs_image.astype(int) - dqs_image.astype(int)).max(axis=2) > 30).sum()
        assert differing > 300
        # the LBS candy-wrapper pinch makes the silhouette narrower at mid height
        row = int(np.median(np.flatnonzero(dqs_mask.any(axis=1))))
        band = slice(row - 3, row + 4)
        assert lbs_mask[band].sum() < 0.8 * dqs_mask[band].sum()
    finally:
        renderer.release()


def test_rendering_shows_lit_character_and_grid(gl, cylinder):
    renderer = Renderer(gl, cylinder)
    try:
        camera = framed_camera(cylinder)
        camera.pitch = 0.3
        image, _ = render_mask(gl, renderer, camera, bent(cylinder, 0.3), grid=True)
        h, w, _ = image.shape
        centre = image[h // 3 : 2 * h // 3, w // 2 - 5 : w // 2 + 5].astype(int)
        # the lit skin is brighter than the floor and the background, and is shaded (not flat)
        assert centre.max() > 120
        column = image[:, w // 2 - 30 : w // 2 + 30].max(axis=2)
        assert len(np.unique(column)) > 20
        floor = image[int(h * 0.93) :].astype(int)
        assert floor.std() > 3, "grid lines vary the floor"
    finally:
        renderer.release()


def test_skeleton_overlay_draws_bones(gl, cylinder):
    renderer = Renderer(gl, cylinder)
    try:
        camera = framed_camera(cylinder)
        frame = bent(cylinder, 0.0)
        plain, _ = render_mask(gl, renderer, camera, frame)
        fbo = gl.simple_framebuffer((320, 240))
        fbo.use()
        renderer.upload_palette(frame[1], frame[2])
        renderer.render(
            camera,
            (320, 240),
            joint_world=frame[0],
            show_skeleton=True,
            show_grid=False,
            clear_color=(0, 0, 0),
        )
        overlay = np.frombuffer(fbo.read(components=3), dtype=np.uint8).reshape(240, 320, 3)
        fbo.release()
        yellow = (overlay[..., 0] > 200) & (overlay[..., 1] > 170) & (overlay[..., 2] < 120)
        assert yellow.sum() > 50 and not ((plain[..., 0] > 200) & (plain[..., 2] < 120)).any()
    finally:
        renderer.release()


def test_bad_influence_is_a_clear_error(cylinder):
    mesh = cylinder.meshes[0]
    with pytest.raises(RigError, match="joint 9 but the skeleton has 3"):
        bad = mesh.joints.copy()
        bad[5, 0] = 9
        from rig.character import SkinnedMesh

        pack_vertices(
            SkinnedMesh("bad", mesh.positions, mesh.normals, mesh.faces, bad, mesh.weights), 3
        )


def test_unknown_skinning_mode_rejected(gl, cylinder):
    with pytest.raises(RigError, match="lbs, dqs"):
        Renderer(gl, cylinder, skinning="cubic")


def test_base_color_texture_is_sampled(gl, assets):
    character = load(assets, "gltf/CesiumMan/glTF-Binary/CesiumMan.glb")
    assert any(m.base_color_texture is not None for m in character.meshes)
    renderer = Renderer(gl, character)
    try:
        from rig.skeleton import rest_world

        joint_world = rest_world(character.skeleton)
        palette = skinning_palette(joint_world, character.skeleton.inverse_bind)
        frame = (
            joint_world,
            palette.astype(np.float32),
            dq_from_matrix(palette).astype(np.float32),
        )
        camera = OrbitCamera(yaw=0.0, pitch=0.1)
        camera.aspect = 320 / 240
        camera.frame(*character.bounds())
        image, mask = render_mask(gl, renderer, camera, frame)
        pixels = image[mask].astype(int)
        saturation = pixels.max(axis=1) - pixels.min(axis=1)
        # the texture's blue and green stripes show (an untextured grey skin has none)
        assert (saturation > 60).sum() > 200
        textures = [m.texture for m in renderer.meshes]
        for m in renderer.meshes:
            m.texture = None  # the same meshes without their texture
        plain, plain_mask = render_mask(gl, renderer, camera, frame)
        for m, t in zip(renderer.meshes, textures, strict=True):
            m.texture = t
        plain_pixels = plain[plain_mask].astype(int)
        assert ((plain_pixels.max(axis=1) - plain_pixels.min(axis=1)) > 60).sum() < 20
    finally:
        renderer.release()


# ----------------------------------------------------------------------------- glTF material features


def _gltf_builder():
    """The hand-built glTF helpers the loader tests use too."""
    from tests.support import gltf_build

    return gltf_build


def _rest_frame(character):
    from rig.skeleton import rest_world

    joint_world = rest_world(character.skeleton)
    palette = skinning_palette(joint_world, character.skeleton.inverse_bind)
    return joint_world, palette.astype(np.float32), dq_from_matrix(palette).astype(np.float32)


def _front_view(gl, character):
    """Render `character` at rest from +Z, framed on the renderer's bounds: (image, mask, box)
    with box = (top, bottom, left, right) pixel rows/columns of what it covers."""
    renderer = Renderer(gl, character)
    try:
        camera = OrbitCamera(yaw=0.0, pitch=0.0)
        camera.aspect = 320 / 240
        camera.frame(*renderer.bounds, margin=1.3)
        image, mask = render_mask(gl, renderer, camera, _rest_frame(character))
    finally:
        renderer.release()
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return image, mask, (rows.min(), rows.max(), cols.min(), cols.max())


def _at(image, box, fx: float, fy: float) -> np.ndarray:
    """The pixel (int RGB) at fraction (fx, fy) across the covered box (0, 0 = top left)."""
    top, bottom, left, right = box
    return image[int(top + fy * (bottom - top)), int(left + fx * (right - left))].astype(int)


def _dominant(pixel: np.ndarray) -> str:
    order = np.argsort(pixel)
    assert pixel[order[2]] > 1.6 * max(pixel[order[1]], 10), pixel  # one channel clearly leads
    return "rgb"[order[2]]


QUADRANTS = {"r": (255, 0, 0), "g": (0, 255, 0), "b": (0, 0, 255)}


def _quadrant_texture() -> np.ndarray:
    """64 x 64: red top left, green top right, blue bottom left, grey bottom right."""
    tex = np.full((64, 64, 3), 128, np.uint8)
    tex[:32, :32], tex[:32, 32:], tex[32:, :32] = QUADRANTS["r"], QUADRANTS["g"], QUADRANTS["b"]
    return tex


def _textured_quad_file(tmp_path, transform):
    build = _gltf_builder()
    gltf, blob = build.quad()
    tex, blob = build.add_texture(gltf, blob, _quadrant_texture())
    info = {"index": tex}
    if transform is not None:
        info["extensions"] = {"KHR_texture_transform": transform}
        gltf["extensionsUsed"] = ["KHR_texture_transform"]
    gltf["materials"] = [
        {"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "baseColorTexture": info}}
    ]
    gltf["meshes"][0]["primitives"][0]["material"] = 0
    return build.write_glb(tmp_path / "quad.glb", gltf, blob)


def test_texture_transform_decides_the_rendered_colours(gl, tmp_path):
    from rig.formats.gltf import load_gltf

    plain = load_gltf(_textured_quad_file(tmp_path, None))
    image, _, box = _front_view(gl, plain)
    assert [_dominant(_at(image, box, fx, 0.25)) for fx in (0.25, 0.75)] == ["r", "g"]
    assert _dominant(_at(image, box, 0.25, 0.75)) == "b"
    # offset half a texture to the right: the left half now shows the green quadrant, the
    # right half wraps around (repeat) to the red one
    moved = load_gltf(_textured_quad_file(tmp_path, {"offset": [0.5, 0.0]}))
    image, _, box = _front_view(gl, moved)
    assert [_dominant(_at(image, box, fx, 0.25)) for fx in (0.25, 0.75)] == ["g", "r"]
    # a quarter turn (counter-clockwise in v-down UV space) with the offset bringing it back
    # into [0, 1]: u' = v, v' = 1 - u, so the quad's top left shows the texture's bottom left
    # (blue) and its top right the texture's top left (red); turned the other way it would be
    # green and grey
    turned = load_gltf(
        _textured_quad_file(tmp_path, {"rotation": float(np.pi / 2), "offset": [0.0, 1.0]})
    )
    image, _, box = _front_view(gl, turned)
    assert [_dominant(_at(image, box, fx, 0.25)) for fx in (0.25, 0.75)] == ["b", "r"]


def test_vertex_colours_multiply_the_base_colour(gl, tmp_path):
    from rig.formats.gltf import load_gltf

    build = _gltf_builder()
    gltf, blob = build.quad(uvs=False)
    # vertices 0 and 3 are on the left (blue), 1 and 2 on the right (red), as normalized ubytes
    colors = np.array([[0, 0, 255, 255], [255, 0, 0, 255], [255, 0, 0, 255], [0, 0, 255, 255]])
    prim = gltf["meshes"][0]["primitives"][0]
    prim["attributes"]["COLOR_0"], blob = build.append_accessor(
        gltf, blob, colors, build.UBYTE, "VEC4", normalized=True
    )
    gltf["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1]}}]
    prim["material"] = 0
    character = load_gltf(build.write_glb(tmp_path / "colors.glb", gltf, blob))
    image, _, box = _front_view(gl, character)
    assert _dominant(_at(image, box, 0.1, 0.5)) == "b"
    assert _dominant(_at(image, box, 0.9, 0.5)) == "r"
    # the base colour still multiplies: a green base factor over red vertices is black-ish
    gltf["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] = [0, 1, 0, 1]
    character = load_gltf(build.write_glb(tmp_path / "green.glb", gltf, blob))
    renderer = Renderer(gl, character)
    try:
        camera = OrbitCamera(yaw=0.0, pitch=0.0)
        camera.aspect = 320 / 240
        camera.frame(*renderer.bounds, margin=1.3)
        image, _ = render_mask(gl, renderer, camera, _rest_frame(character))
    finally:
        renderer.release()
    centre = image[110:130, 150:170].astype(int)
    assert centre[..., 1].max() < 40 and centre[..., 0].max() < 40  # green x (red or blue) = 0


def test_camera_frames_the_skinned_rest_pose(gl, tmp_path):
    """One mesh under three skins standing 10 m apart: framing on the bind-pose vertices would
    show only the middle copy (all three overlap at bind time)."""
    from rig.formats.gltf import load_gltf

    build = _gltf_builder()
    path = build.write_glb(tmp_path / "three.glb", *build.one_mesh_many_skins())
    character = load_gltf(path)
    renderer = Renderer(gl, character)
    try:
        lower, upper = renderer.bounds
        np.testing.assert_allclose(lower, [-10.5, 0.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(upper, [10.5, 2.0, 0.0], atol=1e-6)
        assert renderer.floor_y == 0.0
    finally:
        renderer.release()
    image, mask, (top, bottom, left, right) = _front_view(gl, character)
    columns = mask.any(axis=0)
    # three separate strips, the outer ones well inside the picture
    runs = np.flatnonzero(np.diff(columns.astype(int)) == 1)
    assert len(runs) + (1 if columns[0] else 0) == 3
    assert left > 10 and right < 310
