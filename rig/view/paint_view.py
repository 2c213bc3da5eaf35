"""Weight painting in the viewer: `WeightPainter` is the mouse tool (pick a bone, paint its
weights with a brush on the posed skin) and the overlay (the bone's weights as a heat map on
the skin, the skeleton on top) of the paint mode, which W turns on (see `rig.view.keys`).

The brush is `rig.weights.paint`'s (stateless functions over the influence arrays); this
module owns the painter's state: the influences of all meshes concatenated in mesh order
(V, K) (K = the character's influences, at least 4 so a new bone fits without dropping one,
at most 8), the one-ring of the faces, the mirror map, the stroke history, and the GPU copies:
each stroke's changed rows go to the renderer's vertex buffer (`Renderer.update_weights`, so
the deformation follows at once, live while the puppet moves) and the selected bone's weight
to the heat map's own vertex buffer, uploaded when it changes, not per frame.

Picking uses the GPU-skinned (posed) positions, read back once per mouse event
(`Renderer.skinned_vertices`): a posed character is painted where it is drawn.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.errors import RigError
from rig.view.hud_panel import ACCENT, DIM, Line
from rig.view.picking import concatenated_faces, pick_point, pick_surface, pixel_ray
from rig.weights.paint import (
    BrushOperation,
    InfluenceRows,
    MirrorMap,
    WeightHistory,
    bone_weight,
    brush_falloff,
    mirror_map,
    one_ring,
    paint_dab,
    widen_influences,
)

if TYPE_CHECKING:
    from rig.view.app import Viewer

__all__ = ["WeightPainter"]

OPERATIONS = (BrushOperation.ADD, BrushOperation.SUBTRACT, BrushOperation.SMOOTH)
SELECTED_BONE_COLOR = (1.0, 1.0, 1.0, 1.0)
RADIUS_STEP = 1.25  # each radius key multiplies or divides by this
STRENGTH_STEP = 0.1
JOINT_PICK_PX = 10.0
RING_SEGMENTS = 48
STROKE_JOIN_RADII = 4.0  # successive dabs closer than this many radii are joined by a band
BRUSH_RING_COLOR = (1.0, 1.0, 1.0, 0.9)


class WeightPainter:
    """The paint mode of one `Viewer` (its `tools` and `overlays` hold it once created).

    enabled     paint mode on: presses on the skin paint, on a joint select its bone
    bone        the selected joint index; operation, radius (metres), strength (0..1), mirror
    joints, weights  (V, K) int64 / float64, the painted influences of all meshes (mesh order)
    history     undo / redo of strokes (`rig.weights.paint.WeightHistory`)
    """

    def __init__(self, viewer: Viewer) -> None:
        from rig.view.renderer import KEY_LIGHT, _shader_program

        character = viewer.character
        if not character.num_vertices:
            raise RigError(f"{character.name}: no skin to paint (a skeleton without meshes)")
        self.renderer = viewer.renderer
        self.character = character
        meshes = character.meshes
        slots = min(max(4, max(m.joints.shape[1] for m in meshes)), 8)
        parts = [widen_influences(m.joints, m.weights, slots) for m in meshes]
        self.joints = np.concatenate([p[0] for p in parts])
        self.weights = np.concatenate([p[1] for p in parts])
        # vertex ranges of the meshes in the concatenation: mesh i is offsets[i]:offsets[i + 1]
        self.offsets = np.concatenate([[0], np.cumsum([m.num_vertices for m in meshes])])
        self.faces = concatenated_faces(character)
        self.neighbours = one_ring(self.faces, len(self.joints))
        rest = np.concatenate([np.asarray(m.positions, dtype=np.float64) for m in meshes])
        self.mirror: MirrorMap = mirror_map(rest, character.skeleton.names)
        self.parents = np.asarray(character.skeleton.parents, dtype=np.int64)
        self.history = WeightHistory(self.joints, self.weights)
        self.enabled = False
        self.operation = BrushOperation.ADD
        lower, upper = self.renderer.bounds
        self.radius = max(0.05 * float(np.linalg.norm(upper - lower)), 1e-3)
        self.strength = 0.5
        self.mirror_on = False
        used = np.unique(self.joints[self.weights > 0])
        self.bone = int(used[0]) if len(used) else 0
        self.saved_to: Path | None = None
        self.last_hit: np.ndarray | None = None  # (3,) metres, where the brush last touched
        self._stroke = False
        self._skeleton_was_shown = viewer.show_skeleton
        ctx = viewer.ctx
        self.ctx = ctx
        self.program: Any = _shader_program(ctx, "weights")
        self.program["u_key_direction"].value = KEY_LIGHT
        self._heat_buffers = []
        self._heat_vaos = []
        for m in self.renderer.meshes:
            heat = ctx.buffer(reserve=max(m.num_vertices, 1) * 4)
            self._heat_buffers.append(heat)
            # the renderer's index width (16 or 32 bits): the buffer holds exactly the indices
            index_size = m.ibo.size // m.num_indices if m.num_indices else 4
            vao = ctx.vertex_array(
                self.program,
                [(m.skinned, "3f 3f", "in_position", "in_normal"), (heat, "f", "in_weight")],
                m.ibo,
                index_size,
            )
            self._heat_vaos.append(vao)
        self._heat_dirty = True
        # the brush's outline while a stroke is on (no hover events: it shows what is painted)
        self._ring = np.zeros((RING_SEGMENTS, 7), dtype=np.float32)
        self._ring[:, 3:7] = BRUSH_RING_COLOR
        self._ring_vbo = ctx.buffer(reserve=self._ring.nbytes, dynamic=True)
        self._ring_vao = ctx.vertex_array(
            self.renderer.lines_program, [(self._ring_vbo, "3f 4f", "in_position", "in_color")]
        )

    # -- the mode and its settings (the keys) ------------------------------------------------
    def toggle(self, viewer: Viewer) -> bool:
        """Paint mode on or off; on shows the skeleton (click a joint to pick its bone)."""
        self.enabled = not self.enabled
        if self.enabled:
            self._skeleton_was_shown = viewer.show_skeleton
            viewer.show_skeleton = True
            self._heat_dirty = True
        else:
            viewer.show_skeleton = self._skeleton_was_shown
            # a deformer's per-vertex data (CoR centres), dropped by the painting, is made
            # again now from the painted weights (a no-op for LBS and DQS)
            self.renderer.skinning = self.renderer.skinning
        return self.enabled

    @property
    def bone_name(self) -> str:
        return self.character.skeleton.names[self.bone]

    def select_bone(self, bone: int) -> None:
        j = self.character.skeleton.num_joints
        if not 0 <= bone < j:
            raise RigError(f"bone {bone} is not one of the skeleton's {j} joints")
        if bone != self.bone:
            self.bone = int(bone)
            self._heat_dirty = True

    def step_bone(self, step: int) -> None:
        self.select_bone((self.bone + step) % self.character.skeleton.num_joints)

    def cycle_operation(self) -> BrushOperation:
        self.operation = OPERATIONS[(OPERATIONS.index(self.operation) + 1) % len(OPERATIONS)]
        return self.operation

    def scale_radius(self, up: bool) -> float:
        self.radius = float(self.radius * (RADIUS_STEP if up else 1.0 / RADIUS_STEP))
        return self.radius

    def step_strength(self, up: bool) -> float:
        value = self.strength + (STRENGTH_STEP if up else -STRENGTH_STEP)
        self.strength = float(np.clip(round(value, 3), STRENGTH_STEP, 1.0))
        return self.strength

    def hud_lines(self) -> list[Line]:
        """The HUD's lines of the paint mode."""
        mirror = "on" if self.mirror_on else "off"
        undo, redo = len(self.history.undo_stack), len(self.history.redo_stack)
        return [
            (f"WEIGHT PAINT   bone {self.bone_name}   {self.operation.value}", ACCENT),
            (
                f"radius {self.radius:.3f} m   strength {self.strength:.1f}   mirror {mirror}"
                f"   undo {undo} / redo {redo}",
                ACCENT,
            ),
            ("click a joint: its bone   drag on the skin: paint   W leaves", DIM),
        ]

    # -- undo, redo, save --------------------------------------------------------------------
    def undo(self) -> bool:
        changed = self.history.undo()
        if changed is not None:
            self._upload(changed.rows)
        return changed is not None

    def redo(self) -> bool:
        changed = self.history.redo()
        if changed is not None:
            self._upload(changed.rows)
        return changed is not None

    def mesh_influences(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The painted (joints (V_i, K), weights (V_i, K)) of each mesh, in mesh order."""
        o = self.offsets
        return [
            (self.joints[o[i] : o[i + 1]], self.weights[o[i] : o[i + 1]]) for i in range(len(o) - 1)
        ]

    def save(self, path: Path) -> Path:
        """Write the character with the painted weights as a .glb at `path`: its source glTF
        with only the skin influences replaced, or (no glTF source) the whole character."""
        from rig.formats.gltf.painted import save_painted_weights

        self.saved_to = save_painted_weights(self.character, self.mesh_influences(), path)
        return self.saved_to

    # -- the mouse (MouseTool) -----------------------------------------------------------------
    def press(self, viewer: Viewer, x: float, y: float, button: int, shift: bool) -> bool:
        if not self.enabled or button != 1 or shift:
            return False  # the camera's (right or shift drag pans, as without painting)
        vp = viewer.camera.view_projection()
        frame = viewer.frame
        if viewer.show_skeleton and frame is not None:
            joint = pick_point(
                vp, viewer.viewport, frame.joint_world[:, :3, 3], x, y, JOINT_PICK_PX
            )
            if joint is not None:
                self.select_bone(joint)
                viewer.notify(f"painting bone {self.bone_name}")
                viewer.refresh_hud()
                return True
        positions = self._posed_positions()
        if not self._dab_at(viewer, positions, x, y):
            return False  # off the skin: orbit
        self._stroke = True
        return True

    def drag(
        self, viewer: Viewer, x: float, y: float, dx: float, dy: float, button: int, shift: bool
    ) -> None:
        if self._stroke:
            self._dab_at(viewer, self._posed_positions(), x, y)

    def release(self, viewer: Viewer, x: float, y: float, button: int) -> None:
        if self._stroke:
            self._stroke = False
            self.history.commit()
            viewer.refresh_hud()

    def _posed_positions(self) -> np.ndarray:
        """(V, 3) float32: the skin as drawn (GPU-skinned), the framebuffer bound kept."""
        bound = self.ctx.fbo
        positions, _ = self.renderer.skinned_vertices()
        if bound is not None:
            bound.use()
        return positions

    def _dab_at(self, viewer: Viewer, positions: np.ndarray, x: float, y: float) -> bool:
        """One dab where pixel (x, y) meets the posed skin; False when it misses the skin."""
        ray = pixel_ray(viewer.camera.view_projection(), viewer.viewport, x, y)
        hit = pick_surface(positions, self.faces, ray)
        if hit is None:
            return False
        previous = self.last_hit if self._stroke else None
        if previous is None:
            self.history.begin()
        elif np.linalg.norm(hit.point - previous) > STROKE_JOIN_RADII * self.radius:
            previous = None  # jumped to another part of the skin: no band across the gap
        self.last_hit = hit.point
        falloff = brush_falloff(positions, hit.point, self.radius, start=previous)
        changed = self.paint(falloff)
        if len(changed):
            self._upload(changed)
        return True

    def paint(self, falloff: np.ndarray) -> np.ndarray:
        """One dab of the current brush with `falloff` (V,) (and its mirror image when the
        mirror is on) into the painter's arrays, recorded for undo; returns the rows changed."""
        bone = self.bone
        mirrored_bone = int(self.mirror.bone[bone])
        mirror_falloff = None
        if self.mirror_on:
            mirror_falloff = np.zeros_like(falloff)
            paired = np.flatnonzero((self.mirror.vertex >= 0) & (falloff > 0))
            np.maximum.at(mirror_falloff, self.mirror.vertex[paired], falloff[paired])
            if mirrored_bone == bone:  # a centre bone: one dab over both sides
                falloff, mirror_falloff = np.maximum(falloff, mirror_falloff), None
        rows = [self._apply(bone, falloff)]
        if mirror_falloff is not None:
            rows.append(self._apply(mirrored_bone, mirror_falloff))
        return np.unique(np.concatenate(rows))

    def _apply(self, bone: int, falloff: np.ndarray) -> np.ndarray:
        parent = int(self.parents[bone])
        dab: InfluenceRows = paint_dab(
            self.joints,
            self.weights,
            bone,
            falloff,
            self.operation,
            self.strength,
            neighbours=self.neighbours,
            fallback_bone=parent if parent >= 0 else None,
        )
        self.history.record(dab.rows)
        dab.write_into(self.joints, self.weights)
        return dab.rows

    def _upload(self, rows: np.ndarray) -> None:
        """The rows' new influences to the renderer (per mesh, the range they span)."""
        if not len(rows):
            return
        o = self.offsets
        mesh_of = np.searchsorted(o, rows, side="right") - 1
        for mi in np.unique(mesh_of).tolist():
            mine = rows[mesh_of == mi]
            first, last = int(mine.min()), int(mine.max())
            self.renderer.update_weights(
                mi,
                first - int(o[mi]),
                self.joints[first : last + 1],
                self.weights[first : last + 1],
            )
        self._heat_dirty = True

    # -- the heat map (Overlay) ------------------------------------------------------------------
    def draw(self, viewer: Viewer) -> None:
        if not self.enabled:
            return
        import moderngl

        if self._heat_dirty:
            heat = bone_weight(self.joints, self.weights, self.bone).astype(np.float32)
            for i, buffer in enumerate(self._heat_buffers):
                part = heat[self.offsets[i] : self.offsets[i + 1]]
                if len(part):
                    buffer.write(part.tobytes())
            self._heat_dirty = False
        ctx = self.ctx
        self.renderer.skin()  # already done this frame (a no-op) unless the weights changed
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<="
        ctx.disable(moderngl.CULL_FACE)
        self.program["u_view_projection"].write(viewer.camera.view_projection_bytes())
        for m, vao in zip(self.renderer.meshes, self._heat_vaos, strict=True):
            if m.num_indices:
                vao.render(moderngl.TRIANGLES, vertices=m.num_indices)
        ctx.depth_func = "<"
        if self._stroke and self.last_hit is not None:
            self._draw_ring(viewer)
        frame = viewer.frame
        if viewer.show_skeleton and frame is not None:
            self.renderer.joint_colors[self.bone] = SELECTED_BONE_COLOR
            self.renderer.draw_skeleton(frame.joint_world, viewer.camera)

    def _draw_ring(self, viewer: Viewer) -> None:
        """The brush's radius as a circle around the last hit, facing the camera."""
        import moderngl

        assert self.last_hit is not None
        forward = self.last_hit - viewer.camera.eye
        forward /= max(float(np.linalg.norm(forward)), 1e-12)
        side = np.cross(forward, [0.0, 1.0, 0.0])
        if np.linalg.norm(side) < 1e-6:  # looking straight down or up
            side = np.cross(forward, [1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(side, forward)
        angle = np.linspace(0.0, 2.0 * np.pi, RING_SEGMENTS, endpoint=False)
        self._ring[:, :3] = self.last_hit + self.radius * (
            np.cos(angle)[:, None] * side + np.sin(angle)[:, None] * up
        )
        self._ring_vbo.write(self._ring)
        lines = self.renderer.lines_program
        lines["u_view_projection"].write(viewer.camera.view_projection_bytes())
        lines["u_point_size"].value = 1.0
        self.ctx.disable(moderngl.DEPTH_TEST)
        self._ring_vao.render(moderngl.LINE_LOOP)

    def release_gl(self) -> None:
        for obj in (*self._heat_vaos, *self._heat_buffers, self._ring_vao, self._ring_vbo,
                    self.program):  # fmt: skip
            obj.release()
