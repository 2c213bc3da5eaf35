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
    base_color_texture (H, W, 4) uint8 RGBA or None (sRGB)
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

    def __post_init__(self) -> None:
        v = len(self.positions)
        if self.joints.shape != self.weights.shape or len(self.joints) != v:
            raise RigError(
                f"mesh {self.name!r}: joints {self.joints.shape} and weights "
                f"{self.weights.shape} must both be (V={v}, K)"
            )
        if self.joints.ndim != 2 or not 1 <= self.joints.shape[1] <= 8:
            raise RigError(f"mesh {self.name!r}: 1 to 8 influences per vertex are supported")

    @property
    def num_vertices(self) -> int:
        return len(self.positions)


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

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (min (3,), max (3,)) of the bind-pose meshes."""
        if not self.meshes:
            z = np.zeros(3)
            return z, z
        pts = np.concatenate([m.positions for m in self.meshes])
        return pts.min(axis=0).astype(np.float64), pts.max(axis=0).astype(np.float64)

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
