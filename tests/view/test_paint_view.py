"""Weight painting through the viewer API (rig.view.paint_view, keys of rig.view.paint_keys):
synthetic mouse events on a posed (bent) cylinder, the heat map, the live deformation,
undo/redo, the mirror, and saving the painted character as a glTF that reloads with the
painted weights and passes the Khronos validator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.view.picking import concatenated_faces, pick_surface, pixel_ray, project_points
from rig.weights.energy import dense_weights
from rig.weights.paint import bone_weight
from tests.support.poses import FixedPoseSource, bent_pose

SIZE = (320, 240)


@pytest.fixture()
def bent_viewer(gl, cylinder):
    """A viewer of the cylinder bent at its middle and tip joints, drawn once."""
    from rig.view.app import Viewer, ViewOptions

    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    source = FixedPoseSource(cylinder, bent_pose(cylinder, {"middle": 60.0, "tip": 45.0}))
    viewer = Viewer(gl, cylinder, source, ViewOptions(size=SIZE))
    viewer.draw(SIZE)
    yield viewer, fbo
    viewer.release()
    fbo.release()


def _visible_vertex_pixel(viewer, positions: np.ndarray, normals: np.ndarray, rows: np.ndarray):
    """A pixel (x, y) over one of `rows` of the posed skin that faces the camera, with the
    surface point the ray through it hits there."""
    vp = viewer.camera.view_projection()
    faces = concatenated_faces(viewer.character)
    eye = viewer.camera.eye
    to_eye = eye - positions[rows]
    facing = np.einsum("ij,ij->i", normals[rows], to_eye) / np.linalg.norm(to_eye, axis=1)
    pixels, _ = project_points(vp, viewer.viewport, positions[rows])
    inside = (pixels > 10).all(axis=1) & (pixels < np.array(viewer.viewport) - 10).all(axis=1)
    candidates = np.flatnonzero(inside & (facing > 0.5))
    assert len(candidates), "no vertex of the rows faces the camera on screen"
    for i in candidates[np.argsort(-facing[candidates])][:20].tolist():
        x, y = (float(c) for c in pixels[i])
        hit = pick_surface(positions, faces, pixel_ray(vp, viewer.viewport, x, y))
        if hit is not None and np.linalg.norm(hit.point - positions[rows[i]]) < 0.02:
            return x, y, hit
    raise AssertionError("no pixel over the rows hits them")


def test_painting_a_posed_character_changes_the_weights_under_the_cursor(bent_viewer) -> None:
    viewer, fbo = bent_viewer
    viewer.handle_key("w")
    painter = viewer.weight_painter
    assert painter is not None and painter.enabled and viewer.show_skeleton
    assert painter.bone_name == "base"
    viewer.handle_key("n")
    viewer.handle_key("n")
    assert painter.bone_name == "tip"
    rest = np.concatenate([m.positions for m in viewer.character.meshes]).astype(np.float64)
    posed, normals = viewer.renderer.skinned_vertices()
    posed = posed.astype(np.float64)
    # a vertex of the bent upper half, where the posed surface is far from the rest one
    moved = np.linalg.norm(posed - rest, axis=1)
    x, y, hit = _visible_vertex_pixel(viewer, posed, normals, np.flatnonzero(moved > 0.3))
    before_j, before_w = painter.joints.copy(), painter.weights.copy()
    before_tip = bone_weight(before_j, before_w, 2)
    fbo.use()
    yaw = viewer.camera.yaw
    viewer.mouse_press(x, y, 1)
    viewer.mouse_release(x, y, 1)
    assert viewer.camera.yaw == yaw  # the stroke took the gesture from the camera
    after_tip = bone_weight(painter.joints, painter.weights, 2)
    near_posed = np.linalg.norm(posed - hit.point, axis=1) < painter.radius
    assert np.all(after_tip[near_posed] > before_tip[near_posed])
    assert np.array_equal(after_tip[~near_posed], before_tip[~near_posed])
    # not where the pixel lies on the rest surface: those vertices are far from the brush
    near_rest = np.linalg.norm(rest - hit.point, axis=1) < painter.radius
    assert not np.any(near_rest & near_posed)
    assert np.allclose(painter.weights.sum(axis=1), 1.0)
    assert len(painter.history.undo_stack) == 1
    lines = [text for text, _ in viewer.status_lines()]
    assert any("WEIGHT PAINT" in t and "tip" in t and "add" in t for t in lines)
    assert any("radius" in t and "strength 0.5" in t and "mirror off" in t for t in lines)


def test_a_stroke_deforms_the_skin_live_and_undo_redo_restore_it(bent_viewer) -> None:
    viewer, fbo = bent_viewer
    viewer.handle_key("w")
    viewer.handle_key("n")
    viewer.handle_key("n")  # tip
    painter = viewer.weight_painter
    assert painter is not None
    posed, normals = viewer.renderer.skinned_vertices()
    lower = np.flatnonzero(
        np.concatenate([m.positions for m in viewer.character.meshes])[:, 1] < 0.4
    )
    x, y, _ = _visible_vertex_pixel(viewer, posed.astype(np.float64), normals, lower)
    original = painter.joints.copy(), painter.weights.copy()
    fbo.use()
    viewer.mouse_press(x, y, 1)
    viewer.mouse_drag(x, y - 6, 0, -6, 1)  # a stroke of two dabs
    viewer.mouse_release(x, y - 6, 1)
    fbo.use()
    viewer.draw(SIZE)
    painted = painter.joints.copy(), painter.weights.copy()
    after, _ = viewer.renderer.skinned_vertices()
    changed = np.flatnonzero(np.any(painted[1] != original[1], axis=1))
    assert len(changed) > 3
    # the base bone does not move; the tip bone does: the painted vertices moved on the GPU
    assert np.linalg.norm(after[changed] - posed[changed], axis=1).max() > 0.01
    untouched = np.setdiff1d(np.arange(len(posed)), changed)
    assert np.allclose(after[untouched], posed[untouched], atol=1e-6)
    viewer.handle_key("z")
    assert np.array_equal(painter.joints, original[0])
    assert np.array_equal(painter.weights, original[1])
    fbo.use()
    viewer.draw(SIZE)
    undone, _ = viewer.renderer.skinned_vertices()
    assert np.allclose(undone, posed, atol=1e-6)
    viewer.handle_key("y")
    assert np.array_equal(painter.weights, painted[1])
    fbo.use()
    viewer.draw(SIZE)
    redone, _ = viewer.renderer.skinned_vertices()
    assert np.allclose(redone, after, atol=1e-6)


def test_painted_weights_survive_a_change_of_skinning_mode(bent_viewer) -> None:
    """Every mode's first use repacks the vertex buffer (its deformer data): from the painted
    weights, so cycling through the modes back to the first draws the painted skin again."""
    from rig.deform.modes import SKINNING_MODES

    viewer, fbo = bent_viewer
    viewer.handle_key("w")
    viewer.handle_key("n")
    viewer.handle_key("n")  # tip
    painter = viewer.weight_painter
    assert painter is not None
    posed, normals = viewer.renderer.skinned_vertices()
    lower = np.flatnonzero(
        np.concatenate([m.positions for m in viewer.character.meshes])[:, 1] < 0.4
    )
    x, y, _ = _visible_vertex_pixel(viewer, posed.astype(np.float64), normals, lower)
    fbo.use()
    viewer.mouse_press(x, y, 1)
    viewer.mouse_release(x, y, 1)
    painted, _ = viewer.renderer.skinned_vertices()
    assert np.abs(painted - posed).max() > 0.01
    first = viewer.renderer.skinning
    for mode in SKINNING_MODES:
        viewer.renderer.skinning = mode
        fbo.use()
        viewer.draw(SIZE)
    viewer.renderer.skinning = first
    again, _ = viewer.renderer.skinned_vertices()
    assert np.allclose(again, painted, atol=1e-5)


def test_a_fast_drag_paints_the_band_between_its_dabs(bent_viewer) -> None:
    viewer, fbo = bent_viewer
    viewer.handle_key("w")
    viewer.handle_key("n")  # middle
    viewer.show_skeleton = False  # the base joint is a few pixels from where this paints
    painter = viewer.weight_painter
    assert painter is not None
    posed, normals = viewer.renderer.skinned_vertices()
    posed = posed.astype(np.float64)
    # three vertices of the column facing the camera, low on the (unmoved) lower part: the
    # cylinder's vertex ring * 32 + segment sits at y = ring * 0.02
    eye = viewer.camera.eye
    segment = int(np.argmax(np.einsum("ij,ij->i", normals[:32], eye - posed[:32])))
    start, middle, end = (ring * 32 + segment for ring in (2, 7, 12))
    radius = painter.radius
    assert np.linalg.norm(posed[middle] - posed[start]) > 1.4 * radius
    assert np.linalg.norm(posed[end] - posed[start]) < 4 * radius
    vp = viewer.camera.view_projection()
    (ax, ay), (bx, by) = project_points(vp, viewer.viewport, posed[[start, end]])[0]
    before = bone_weight(painter.joints, painter.weights, 1)[middle]
    fbo.use()
    viewer.mouse_press(ax, ay, 1)
    viewer.mouse_drag(bx, by, bx - ax, by - ay, 1)  # one mouse event for the whole move
    viewer.mouse_release(bx, by, 1)
    after = bone_weight(painter.joints, painter.weights, 1)
    assert after[start] > 0.1 and after[end] > 0.1
    assert after[middle] > before + 0.1


def test_clicking_a_joint_selects_its_bone_without_painting(bent_viewer) -> None:
    viewer, fbo = bent_viewer
    viewer.handle_key("w")
    painter = viewer.weight_painter
    assert painter is not None
    frame = viewer.frame
    assert frame is not None
    pixel, _ = project_points(
        viewer.camera.view_projection(), viewer.viewport, frame.joint_world[1, :3, 3][None]
    )
    weights = painter.weights.copy()
    viewer.mouse_press(*pixel[0], 1)
    viewer.mouse_release(*pixel[0], 1)
    assert painter.bone_name == "middle"
    assert np.array_equal(painter.weights, weights)
    assert "middle" in viewer.message


def test_the_heat_map_shows_the_selected_bone_s_weights(bent_viewer) -> None:
    viewer, fbo = bent_viewer
    viewer.show_hud = False

    def picture() -> np.ndarray:
        fbo.use()
        viewer.draw(SIZE)
        return np.frombuffer(fbo.read(components=3), np.uint8).reshape(SIZE[1], SIZE[0], 3)

    def heat_pixels(image: np.ndarray) -> tuple[int, int]:
        r, g, b = (image[..., i].astype(int) for i in range(3))
        red = (r > 120) & (g < 40) & (b < 40)
        blue = (b > 120) & (r < 40) & (g < 60)
        return int(red.sum()), int(blue.sum())

    plain = picture()
    assert heat_pixels(plain) == (0, 0)
    viewer.handle_key("w")  # the base bone: red below, blue on the upper half
    red, blue = heat_pixels(picture())
    assert red > 200 and blue > 200
    viewer.handle_key("w")  # off again: the lit skin
    assert heat_pixels(picture()) == (0, 0)


def test_the_brush_outline_shows_during_a_stroke(bent_viewer) -> None:
    viewer, fbo = bent_viewer
    viewer.show_hud = False
    viewer.handle_key("w")
    viewer.show_skeleton = False  # its selected joint is white too

    def white_pixels() -> int:
        fbo.use()
        viewer.draw(SIZE)
        image = np.frombuffer(fbo.read(components=3), np.uint8).reshape(SIZE[1], SIZE[0], 3)
        return int((image.min(axis=2) > 230).sum())

    posed, normals = viewer.renderer.skinned_vertices()
    rows = np.arange(len(posed))
    x, y, _ = _visible_vertex_pixel(viewer, posed.astype(np.float64), normals, rows)
    assert white_pixels() == 0
    fbo.use()
    viewer.mouse_press(x, y, 1)
    assert white_pixels() > 30
    viewer.mouse_release(x, y, 1)
    assert white_pixels() == 0


def test_keys_change_the_brush_and_say_so(bent_viewer) -> None:
    viewer, _ = bent_viewer
    viewer.handle_key("o")
    assert "W starts weight painting" in viewer.message
    viewer.handle_key("w")
    painter = viewer.weight_painter
    assert painter is not None
    radius, strength = painter.radius, painter.strength
    for key in ("o", "=", "0", "x"):
        viewer.handle_key(key)
    assert painter.operation.value == "subtract" and painter.mirror_on
    assert painter.radius > radius and painter.strength == pytest.approx(strength + 0.1)
    viewer.handle_key("o")
    assert painter.operation.value == "smooth"
    for key in ("-", "-", "9"):
        viewer.handle_key(key)
    assert painter.radius < radius and painter.strength == pytest.approx(strength)
    viewer.handle_key("b")
    assert painter.bone_name == "tip"  # back from the first bone wraps around
    viewer.handle_key("z")
    assert "nothing to undo" in viewer.message
    viewer.show_help = True
    from rig.view.keys import help_rows

    assert ("X", "mirror left / right") in help_rows(viewer)


def test_mirror_paints_the_mirrored_vertices_with_the_mirrored_bone(gl) -> None:
    from rig.formats import default_character
    from rig.view.app import Viewer, ViewOptions
    from rig.view.sources import RestPoseSource

    character = default_character()
    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    viewer = Viewer(gl, character, RestPoseSource(character), ViewOptions(size=SIZE))
    try:
        viewer.draw(SIZE)
        viewer.handle_key("w")
        viewer.handle_key("x")
        painter = viewer.weight_painter
        assert painter is not None and painter.mirror_on
        names = character.skeleton.names
        left, right = names.index("l_forearm"), names.index("r_forearm")
        painter.select_bone(left)
        rest = np.concatenate([m.positions for m in character.meshes]).astype(np.float64)
        frame = viewer.frame
        assert frame is not None
        elbow = frame.joint_world[left, :3, 3]
        target = int(np.argmin(np.linalg.norm(rest - elbow, axis=1)))
        before_l = bone_weight(painter.joints, painter.weights, left)
        before_r = bone_weight(painter.joints, painter.weights, right)
        from rig.weights.paint import brush_falloff

        painter.operation = painter.operation.SUBTRACT
        painter.strength = 1.0
        rows = painter.paint(brush_falloff(rest, rest[target], 0.05))
        after_l = bone_weight(painter.joints, painter.weights, left)
        after_r = bone_weight(painter.joints, painter.weights, right)
        mirror = painter.mirror.vertex[target]
        assert mirror >= 0 and rest[mirror, 0] * rest[target, 0] < 0  # the other side
        assert after_l[target] < before_l[target] and after_r[mirror] < before_r[mirror]
        assert mirror in rows and target in rows
        assert np.allclose(painter.weights.sum(axis=1), 1.0)
    finally:
        viewer.release()
        fbo.release()


def _painted_cylinder_file(tmp_path: Path):
    from rig.formats import load_character, save_gltf
    from tests.support.characters import cylinder_character

    path = save_gltf(tmp_path / "cylinder.glb", cylinder_character())
    return load_character(path)


def test_save_rewrites_only_the_influences_and_reloads_painted(gl, tmp_path, monkeypatch) -> None:
    import json

    from rig.formats import load_character
    from rig.formats.gltf.container import read_document
    from rig.view.app import Viewer, ViewOptions
    from tests.session.gltf_validator import validate

    character = _painted_cylinder_file(tmp_path)
    fbo = gl.simple_framebuffer(SIZE)
    fbo.use()
    source = FixedPoseSource(character, bent_pose(character, {"middle": 40.0}))
    saved: list[str] = []
    viewer = Viewer(gl, character, source, ViewOptions(size=SIZE, announce=saved.append))
    try:
        viewer.draw(SIZE)
        viewer.handle_key("w")
        painter = viewer.weight_painter
        assert painter is not None
        painter.select_bone(2)  # the tip: not yet weighted anywhere
        posed, normals = viewer.renderer.skinned_vertices()
        low = np.flatnonzero(np.abs(character.meshes[0].positions[:, 1] - 0.3) < 0.1)
        x, y, _ = _visible_vertex_pixel(viewer, posed.astype(np.float64), normals, low)
        fbo.use()
        viewer.mouse_press(x, y, 1)
        viewer.mouse_release(x, y, 1)
        monkeypatch.chdir(tmp_path)
        viewer.handle_key("e")
    finally:
        viewer.release()
        fbo.release()
    out = tmp_path / "cylinder-painted.glb"
    assert saved == [f"weights saved: {out}"]
    reloaded = load_character(out)
    j = character.skeleton.num_joints
    mesh = reloaded.meshes[0]
    painted = dense_weights(painter.joints, painter.weights, j)
    assert np.abs(dense_weights(mesh.joints, mesh.weights, j) - painted).max() < 1e-6
    assert painted[:, 2].max() > 0.1  # the tip bone was painted in
    issues = validate(out)
    assert issues["numErrors"] == 0, issues["messages"]
    # the rest of the file is as it was
    before, after = read_document(tmp_path / "cylinder.glb").json, read_document(out).json
    for key in ("nodes", "skins", "scenes", "animations", "materials", "asset"):
        assert json.dumps(before.get(key)) == json.dumps(after.get(key)), key
    prim_before = before["meshes"][0]["primitives"][0]
    prim_after = after["meshes"][0]["primitives"][0]
    assert prim_before["attributes"]["POSITION"] == prim_after["attributes"]["POSITION"]
    assert prim_before["indices"] == prim_after["indices"]
    assert prim_before["attributes"]["JOINTS_0"] != prim_after["attributes"]["JOINTS_0"]
    assert np.array_equal(reloaded.meshes[0].positions, character.meshes[0].positions)


def _painted(character, bone: int, at: int, radius: float):
    """The first mesh's influences (widened) with `bone` added around vertex `at`."""
    from rig.weights.paint import BrushOperation, brush_falloff, paint_dab, widen_influences

    mesh = character.meshes[0]
    joints, weights = widen_influences(mesh.joints, mesh.weights)
    positions = np.asarray(mesh.positions, dtype=np.float64)
    falloff = brush_falloff(positions, positions[at], radius)
    paint_dab(joints, weights, bone, falloff, BrushOperation.ADD, 0.7).write_into(joints, weights)
    return joints, weights


def test_save_of_a_real_asset_keeps_the_rest_and_validates(tmp_path) -> None:
    """RiggedFigure (Cesium, CC-BY 4.0): nodes, skin, animation and materials survive."""
    import json

    from rig.formats import load_character
    from rig.formats.gltf.container import read_document
    from rig.formats.gltf.painted import save_painted_weights
    from tests.session.gltf_validator import validate
    from tests.support.paths import ASSETS

    source = ASSETS / "gltf" / "RiggedFigure" / "glTF-Binary" / "RiggedFigure.glb"
    character = load_character(source)
    joints, weights = _painted(character, 5, 0, 0.3)
    out = save_painted_weights(character, [(joints, weights)], tmp_path / "figure.glb")
    issues = validate(out)
    assert issues["numErrors"] == 0, issues["messages"]
    reloaded = load_character(out)
    j = character.skeleton.num_joints
    got = reloaded.meshes[0]
    assert (
        np.abs(dense_weights(got.joints, got.weights, j) - dense_weights(joints, weights, j)).max()
        < 1e-6
    )
    before, after = read_document(source).json, read_document(out).json
    for key in ("nodes", "skins", "scenes", "animations", "materials"):
        assert json.dumps(before.get(key)) == json.dumps(after.get(key)), key
    assert reloaded.skeleton.names == character.skeleton.names
    assert np.allclose(reloaded.meshes[0].positions, character.meshes[0].positions)


def test_save_appends_a_painted_bone_the_skin_lacks(tmp_path) -> None:
    """A strip skinned to root and tip, with a "mid" node between them (a joint of the
    skeleton, not of the skin), in a .gltf with an external .bin: painting "mid" appends it
    to the skin with its inverse bind matrix; the output is one self-contained .glb."""
    from rig.formats import load_character
    from rig.formats.gltf.painted import save_painted_weights
    from tests.session.gltf_validator import validate
    from tests.support.gltf_build import two_bone_strip, write_gltf_external

    gltf, blob = two_bone_strip()
    gltf["nodes"][0]["children"] = [3]
    gltf["nodes"][1]["translation"] = [0, 0.5, 0]
    gltf["nodes"].append({"name": "mid", "translation": [0, 0.5, 0], "children": [1]})
    source = write_gltf_external(tmp_path / "strip.gltf", gltf, blob)
    character = load_character(source)
    mid = character.skeleton.names.index("mid")
    joints, weights = _painted(character, mid, 2, 0.6)
    out = save_painted_weights(character, [(joints, weights)], tmp_path / "out" / "strip.glb")
    issues = validate(out)
    assert issues["numErrors"] == 0, issues["messages"]
    reloaded = load_character(out)
    n = character.skeleton.num_joints
    got = reloaded.meshes[0]
    assert (
        np.abs(dense_weights(got.joints, got.weights, n) - dense_weights(joints, weights, n)).max()
        < 1e-6
    )
    assert dense_weights(got.joints, got.weights, n)[:, mid].max() > 0.3
    assert np.allclose(reloaded.skeleton.inverse_bind, character.skeleton.inverse_bind, atol=1e-6)
