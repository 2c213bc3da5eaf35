"""Morph targets on the GPU: a transform-feedback pre-pass (shaders/morph.vert) that writes a
mesh's bind-pose vertices with its morph targets applied, (V, 6) float32 position and unit
normal, into a buffer the skinning pass reads instead of the rest positions and normals. The
GPU twin of `rig.morphs.morph_vertices` (tests/view/test_morph_pass.py holds them together).

The deltas are uploaded once, as RGBA32F textures (each target a block of rows of
`MORPH_TEXTURE_WIDTH` texels, vertex v at column v % width, row v // width of its block), so a
mesh may have up to `MAX_MORPH_TARGETS` targets. The shader reads `ACTIVE_SLOTS` (8) targets
per vertex, those with a non-zero weight; when more than 8 weights are non-zero at once the
output is computed on the CPU instead (`rig.morphs.morph_vertices`, the same values) and
uploaded. `set_weights` copies M weights (no allocation), and `run` runs only when they
changed since the last run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from rig.character import SkinnedMesh
from rig.errors import RigError
from rig.view.geometry import VERTEX_ATTRIBUTES, VERTEX_FORMAT

if TYPE_CHECKING:
    import moderngl

MAX_MORPH_TARGETS = 256
ACTIVE_SLOTS = 8  # non-zero weights the shader applies per run (more: the CPU fallback)
MORPH_TEXTURE_WIDTH = 4096  # texels per row (GL 3.3 guarantees 1024; every driver here has more)


def _delta_texture(
    ctx: moderngl.Context, deltas: np.ndarray, width: int, rows: int
) -> moderngl.Texture:
    """(M, V, 3) deltas as an RGBA32F texture of `width` columns and M blocks of `rows` rows:
    target m of vertex v at column v % width, row m * rows + v // width."""
    m, v = deltas.shape[:2]
    texels = np.zeros((m, rows * width, 4), dtype=np.float32)
    texels[:, :v, :3] = deltas
    texture = ctx.texture((width, m * rows), 4, texels.tobytes(), dtype="f4")
    import moderngl

    texture.filter = (moderngl.NEAREST, moderngl.NEAREST)  # texelFetch ignores it; be explicit
    return texture


class MorphPass:
    """The morph pre-pass of one mesh with morph targets.

    ctx       the moderngl context of the renderer
    mesh      a SkinnedMesh with M >= 1 morph targets (M <= MAX_MORPH_TARGETS)
    vertices  the renderer's vertex buffer of that mesh (rig.view.geometry.VERTEX_FORMAT):
              the pass reads its rest positions and normals from there
    names     (N,) the character's morph target names (`Character.morph_names()`), the order
              of the weights `set_character_weights` takes

    `output` (V x 24 bytes: position, normal) is what the skinning pass reads (`skinning_layout`).
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        mesh: SkinnedMesh,
        vertices: moderngl.Buffer,
        names: tuple[str, ...] = (),
    ) -> None:
        from rig.morphs import mesh_columns
        from rig.view.renderer import shader_source  # the one reader of shaders/

        m = mesh.num_morphs
        if not 1 <= m <= MAX_MORPH_TARGETS:
            raise RigError(
                f"mesh {mesh.name!r}: {m} morph targets; the GPU pre-pass takes 1 to "
                f"{MAX_MORPH_TARGETS} (split the mesh or drop unused targets)"
            )
        assert mesh.morph_positions is not None  # num_morphs >= 1
        self.mesh = mesh
        self.num_vertices = v = mesh.num_vertices
        max_size = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 4096))
        width = min(MORPH_TEXTURE_WIDTH, max_size)
        rows = max(1, -(-v // width))  # rows of one target's block
        if m * rows > max_size:
            raise RigError(
                f"mesh {mesh.name!r}: {m} morph targets x {v} vertices do not fit this GPU's "
                f"textures ({max_size} x {max_size} texels)"
            )
        has_normals = mesh.morph_normals is not None
        head = (
            f"#version 330 core\n#define SLOTS {min(m, ACTIVE_SLOTS)}\n"
            f"#define HAS_NORMAL_DELTAS {1 if has_normals else 0}\n"
        )
        self.program = _feedback_program(ctx, head + shader_source("morph.vert"))
        self.position_deltas = _delta_texture(ctx, mesh.morph_positions, width, rows)
        self.normal_deltas = (
            _delta_texture(ctx, mesh.morph_normals, width, rows)
            if mesh.morph_normals is not None
            else None
        )
        self.program["u_width"].value = width
        self.program["u_rows"].value = rows
        self.program["u_position_deltas"].value = 0
        if self.normal_deltas is not None:
            self.program["u_normal_deltas"].value = 1
        self._weights_uniform = self.program["u_weights"]
        self._targets_uniform = self.program["u_targets"]
        slots = min(m, ACTIVE_SLOTS)
        self._active_weights = np.zeros(slots, dtype=np.float32)  # the non-zero ones, packed
        self._active_targets = np.zeros(slots, dtype=np.int32)
        self.columns = mesh_columns(names or mesh.morph_names, mesh)  # (M,) into the names
        self._gathered = np.zeros(m, dtype=np.float64)
        self.weights = np.zeros(m, dtype=np.float32)  # the weights of the next run
        self._ran_weights = np.full(m, np.nan, dtype=np.float32)  # of the last run (none yet)
        self.output = ctx.buffer(reserve=max(v, 1) * 24)
        fields = VERTEX_FORMAT.split()
        layout = [
            part if name in ("in_position", "in_normal") else f"{_bytes(part)}x"
            for part, name in zip(fields, VERTEX_ATTRIBUTES, strict=True)
        ]
        self.vao = ctx.vertex_array(
            self.program, [(vertices, " ".join(layout), "in_position", "in_normal")]
        )
        self._moderngl_points = ctx.POINTS
        self.set_weights(mesh.morph_default_weights)

    def set_weights(self, weights: np.ndarray) -> None:
        """This mesh's morph weights (M,) for the next `run` (copied; no allocation)."""
        np.copyto(self.weights, weights, casting="same_kind")

    def set_character_weights(self, weights: np.ndarray) -> None:
        """The character's morph weights (N,) (in `names` order): this mesh's M of them for
        the next `run` (no allocation)."""
        np.take(weights, self.columns, out=self._gathered)
        np.copyto(self.weights, self._gathered, casting="same_kind")

    def run(self) -> bool:
        """Write the morphed vertices into `output` if the weights changed since the last run
        (True when it ran). Needs a framebuffer bound, like every transform feedback here."""
        if np.array_equal(self.weights, self._ran_weights):
            return False
        np.copyto(self._ran_weights, self.weights)
        active = np.count_nonzero(self.weights)
        if active > len(self._active_weights):  # more than the shader's slots: on the CPU
            from rig.morphs import morph_vertices

            positions, normals = morph_vertices(self.mesh, self.weights)
            self.output.write(np.concatenate([positions, normals], axis=1).astype(np.float32))
            return True
        self._active_weights[:] = 0.0
        self._active_targets[:] = 0
        count = 0
        for target in range(len(self.weights)):  # M is small; no array is allocated
            if self.weights[target] != 0.0:
                self._active_targets[count] = target
                self._active_weights[count] = self.weights[target]
                count += 1
        self._weights_uniform.write(self._active_weights)
        self._targets_uniform.write(self._active_targets)
        self.position_deltas.use(0)
        if self.normal_deltas is not None:
            self.normal_deltas.use(1)
        if self.num_vertices:
            self.vao.transform(self.output, mode=self._moderngl_points, vertices=self.num_vertices)
        return True

    def skinning_layout(self, program: Any, vertices: moderngl.Buffer) -> list[tuple[Any, ...]]:
        """The skinning pass's vertex layout for this mesh: position and normal from `output`,
        every other attribute `program` uses from `vertices` (VERTEX_FORMAT), position and
        normal skipped there."""
        parts = []
        names = []
        for part, name in zip(VERTEX_FORMAT.split(), VERTEX_ATTRIBUTES, strict=True):
            if name in ("in_position", "in_normal") or name not in program:
                parts.append(f"{_bytes(part)}x")
            else:
                parts.append(part)
                names.append(name)
        return [
            (self.output, "3f 3f", "in_position", "in_normal"),
            (vertices, " ".join(parts), *names),
        ]

    def morphed_vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions (V, 3), normals (V, 3)) float32 of the last run, read back (tests)."""
        data = np.frombuffer(self.output.read(size=self.num_vertices * 24), dtype=np.float32)
        data = data.reshape(-1, 6)
        return data[:, :3].copy(), data[:, 3:].copy()

    def release(self) -> None:
        for obj in (self.vao, self.output, self.position_deltas, self.normal_deltas, self.program):
            if obj is not None:
                obj.release()


def _feedback_program(ctx: moderngl.Context, vertex_shader: str) -> Any:
    """The transform-feedback program of `vertex_shader` (position and normal out). Typed Any
    like the renderer's programs: moderngl types `program[name]` as a union of member kinds,
    and the pass sets uniforms by name."""
    return ctx.program(vertex_shader=vertex_shader, varyings=("out_position", "out_normal"))


def _bytes(part: str) -> int:
    """Bytes of one moderngl format part ("3f", "4i")."""
    return {"f": 4, "i": 4}[part[-1]] * int(part[:-1])
