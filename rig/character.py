"""A character: a skeleton, skinned meshes bound to it, and its animations.

Every loader in `rig.formats` returns a `Character`; the skinning, viewer, live pipeline and
exporters read it. Conventions are those of `rig.transforms`. Mesh data is in model space at
bind time (any node transform of the source file is already applied).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rig.errors import RigError
from rig.skeleton import Skeleton

if TYPE_CHECKING:  # rig.animation imports rig.skeleton only; no cycle at run time
    from rig.animation import Animation


@dataclass(eq=False)
class SkinnedMesh:
    """One drawable part of a character.

    positions        (V, 3) float32, bind-pose positions in model space (metres)
    normals          (V, 3) float32, unit bind-pose normals
    faces            (F, 3) uint32, triangles (counter-clockwise = front)
    joints           (V, K) uint16, skeleton joint indices of each vertex's influences (K <= 8)
    weights          (V, K) float32, influence weights, each row sums to 1 (0 for unused slots)
    uvs              (V, 2) float32 or None, texture coordinates (glTF convention: v down)
    base_color       (4,) float32 RGBA in linear space
    base_color_texture (H, W, 4) uint8 RGBA or None (sRGB; row 0 at the top, glTF's v = 0)
    colors           (V, 4) float32 or None, linear RGBA vertex colours in [0, 1] multiplying
                     the base colour (glTF COLOR_0)
    tangents         (V, 4) float32 or None, bind-pose tangents (xyz unit, w = +-1 handedness)

    Morph targets (blend shapes), applied to the bind-pose data before skinning (glTF 2.0:
    position = base + sum_m w_m * delta_m; see `rig.morphs`), M = 0 when the mesh has none:
    morph_positions  (M, V, 3) float32 position deltas (metres, model space), or None (M = 0)
    morph_normals    (M, V, 3) float32 normal deltas, or None (no target moves the normals)
    morph_tangents   (M, V, 3) float32 tangent deltas (xyz), or None
    morph_names      (M,) target names, unique (glTF mesh extras.targetNames, else
                     "<mesh>.target<m>"); animation weights channels address targets by name
    morph_default_weights (M,) float32 weights at rest (glTF mesh.weights; empty: zeros)
    All morph arrays are made read-only when the mesh is built.
    """

    name: str
    positions: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    uvs: np.ndarray | None = None
    base_color: np.ndarray = field(
        default_factory=lambda: np.array([0.8, 0.8, 0.8, 1.0], dtype=np.float32)
    )
    base_color_texture: np.ndarray | None = None
    colors: np.ndarray | None = None
    tangents: np.ndarray | None = None
    morph_positions: np.ndarray | None = None
    morph_normals: np.ndarray | None = None
    morph_tangents: np.ndarray | None = None
    morph_names: tuple[str, ...] = ()
    morph_default_weights: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def __post_init__(self) -> None:
        v = len(self.positions)
        if self.tangents is not None and np.shape(self.tangents) != (v, 4):
            raise RigError(
                f"mesh {self.name!r}: tangents {np.shape(self.tangents)} must be (V={v}, 4)"
            )
        self._check_morphs(v)
        if self.colors is not None and np.shape(self.colors) != (v, 4):
            raise RigError(
                f"mesh {self.name!r}: colors {np.shape(self.colors)} must be (V={v}, 4) RGBA"
            )
        if self.joints.shape != self.weights.shape or len(self.joints) != v:
            raise RigError(
                f"mesh {self.name!r}: joints {self.joints.shape} and weights "
                f"{self.weights.shape} must both be (V={v}, K)"
            )
        if self.joints.ndim != 2 or not 1 <= self.joints.shape[1] <= 8:
            raise RigError(f"mesh {self.name!r}: 1 to 8 influences per vertex are supported")

    def _check_morphs(self, v: int) -> None:
        """Morph arrays of matching shapes (RigError naming the mesh otherwise), as read-only
        float32; names and default weights filled in when not given."""
        if self.morph_positions is None:
            if self.morph_normals is not None or self.morph_tangents is not None:
                raise RigError(f"mesh {self.name!r}: morph normals need morph_positions")
            if self.morph_names or len(self.morph_default_weights):
                raise RigError(f"mesh {self.name!r}: morph names or weights without targets")
            self.morph_default_weights = np.zeros(0, np.float32)
            self.morph_default_weights.setflags(write=False)
            return
        m = int(np.shape(self.morph_positions)[0]) if np.ndim(self.morph_positions) == 3 else -1
        self.morph_positions = self._morph_deltas("morph_positions", self.morph_positions, m, v)
        if self.morph_normals is not None:
            self.morph_normals = self._morph_deltas("morph_normals", self.morph_normals, m, v)
        if self.morph_tangents is not None:
            self.morph_tangents = self._morph_deltas("morph_tangents", self.morph_tangents, m, v)
        names = tuple(self.morph_names) or tuple(f"{self.name}.target{i}" for i in range(m))
        if len(names) != m or len(set(names)) != m:
            raise RigError(
                f"mesh {self.name!r}: {len(names)} morph_names for {m} morph targets; each "
                "target needs its own unique name"
            )
        self.morph_names = names
        defaults = np.array(self.morph_default_weights, dtype=np.float32).reshape(-1)
        if not len(defaults):
            defaults = np.zeros(m, np.float32)
        if defaults.shape != (m,) or not np.all(np.isfinite(defaults)):
            raise RigError(
                f"mesh {self.name!r}: morph_default_weights must be {m} finite numbers, "
                f"got shape {np.shape(self.morph_default_weights)}"
            )
        defaults.setflags(write=False)
        self.morph_default_weights = defaults

    def _morph_deltas(self, what: str, value: np.ndarray, m: int, v: int) -> np.ndarray:
        """`value` checked to be (M, V, 3) finite, as a read-only float32 copy."""
        if np.shape(value) != (m, v, 3):
            raise RigError(f"mesh {self.name!r}: {what} {np.shape(value)} must be (M, V={v}, 3)")
        array = np.array(value, dtype=np.float32)
        if not np.all(np.isfinite(array)):
            raise RigError(f"mesh {self.name!r}: {what} must be finite")
        array.setflags(write=False)
        return array

    @property
    def num_vertices(self) -> int:
        return len(self.positions)

    @property
    def num_morphs(self) -> int:
        """M, the number of morph targets (0 without any)."""
        return 0 if self.morph_positions is None else len(self.morph_positions)


@dataclass(eq=False)
class Character:
    """A skeleton, the meshes skinned to it and its animations (possibly none)."""

    name: str
    skeleton: Skeleton
    meshes: list[SkinnedMesh]
    animations: list[Animation] = field(default_factory=list)
    source: Path | None = None

    @property
    def num_vertices(self) -> int:
        return sum(m.num_vertices for m in self.meshes)

    def morph_names(self) -> tuple[str, ...]:
        """Every mesh's morph target names, in mesh order, without repeats (meshes sharing a
        name are driven by one weight, as the primitives of one glTF mesh are)."""
        return tuple(dict.fromkeys(n for m in self.meshes for n in m.morph_names))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (min (3,), max (3,)) metres of the meshes skinned to the rest
        pose: what the character looks like before it moves (morph targets at their default
        weights). This differs from the bind-pose vertices when the rest pose is not the bind
        pose (e.g. one mesh bound by many skins whose joints place the copies apart); an empty
        character gives zeros."""
        from rig.morphs import morph_vertices

        if not self.meshes or not self.num_vertices:
            z = np.zeros(3)
            return z, z
        palette = rest_palette(self.skeleton)
        lower = np.full(3, np.inf)
        upper = np.full(3, -np.inf)
        for m in self.meshes:
            if not m.num_vertices:
                continue
            p = skin_points(palette, m.joints, m.weights, morph_vertices(m)[0])
            lower = np.minimum(lower, p.min(axis=0))
            upper = np.maximum(upper, p.max(axis=0))
        return lower, upper

    def animation(self, key: str | int) -> Animation:
        """An animation by name or index; RigError listing the available ones otherwise."""
        if not self.animations:
            raise RigError(f"{self.name}: has no animations")
        if isinstance(key, int) or (isinstance(key, str) and key.isdigit()):
            i = int(key)
            if not 0 <= i < len(self.animations):
                raise RigError(
                    f"{self.name}: animation index {i} out of range 0..{len(self.animations) - 1}"
                )
            return self.animations[i]
        for a in self.animations:
            if a.name == key:
                return a
        names = ", ".join(repr(a.name) for a in self.animations)
        raise RigError(f"{self.name}: no animation {key!r}; it has {names}")


def rest_palette(skeleton: Skeleton) -> np.ndarray:
    """The bone palette (J, 4, 4) of the rest pose: rest joint_world @ inverse_bind, composed
    by the FK kernel (linear in J for any depth)."""
    from rig import kernels
    from rig.skeleton import local_matrices

    local = local_matrices(skeleton, skeleton.rest_rotations)
    world = kernels.compose(skeleton.fk_plan, local, np.empty_like(local))
    return world @ skeleton.inverse_bind


def skin_points(
    palette: np.ndarray, joints: np.ndarray, weights: np.ndarray, positions: np.ndarray
) -> np.ndarray:
    """Linear blend skinned positions (V, 3) float64 of bind positions (V, 3) metres, with
    influences joints/weights (V, K) and palette (J, 4, 4). Rows are normalized as rig.skinning
    does; a vertex without weight stays at its bind position. Identity palettes cost nothing."""
    p = np.asarray(positions, dtype=np.float64)
    if np.allclose(palette, np.eye(4), atol=1e-12, rtol=0):
        return p
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    out = np.where(total > 0, 0.0, p)
    j = np.where(w > 0, np.asarray(joints, dtype=np.int64), 0)  # unused slots may hold anything
    for k in range(j.shape[1]):  # one influence slot at a time: (V, 3, 4) temporaries only
        m = palette[j[:, k], :3, :]
        moved = np.einsum("vij,vj->vi", m[:, :, :3], p) + m[:, :, 3]
        out += w[:, k : k + 1] * moved
    return out
