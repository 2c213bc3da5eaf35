"""Picking: which point of the (posed) character is under the mouse.

Pure numpy, no OpenGL: the viewer's tools (weight painting, IK handles, the timeline's
ghosts) pass the camera's `view_projection()` (4, 4), the viewport (width, height) in
pixels, and the positions they pick among: the GPU-skinned vertices
(`Renderer.skinned_vertices`, so a posed character is picked where it is drawn) and the
joints' world positions. Pixels are measured from the top left, as the window's mouse
events are; world space follows `rig.transforms` (metres, Y up, column vectors).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rig.character import Character

__all__ = [
    "Ray",
    "SurfaceHit",
    "concatenated_faces",
    "pick_point",
    "pick_surface",
    "pixel_ray",
    "project_points",
]


@dataclass(frozen=True)
class Ray:
    """A ray from `origin` (3,) metres along the unit `direction` (3,)."""

    origin: np.ndarray
    direction: np.ndarray

    def at(self, distance: float) -> np.ndarray:
        """The point (3,) `distance` metres along the ray."""
        return self.origin + distance * self.direction


@dataclass(frozen=True)
class SurfaceHit:
    """The nearest triangle a ray hits: its index, the barycentric weights (3,) of its
    corners at the hit, the hit `point` (3,) metres, the `distance` along the ray (metres)
    and the corner `vertex` nearest the hit (the vertex index, for tools that work per
    vertex)."""

    triangle: int
    barycentric: np.ndarray
    point: np.ndarray
    distance: float
    vertex: int


def pixel_ray(view_projection: np.ndarray, viewport: tuple[int, int], x: float, y: float) -> Ray:
    """The ray through pixel (x, y) (from the top left) of a `viewport` (width, height)
    seen through `view_projection` (4, 4): from the near plane towards the far one."""
    width, height = max(int(viewport[0]), 1), max(int(viewport[1]), 1)
    ndc_x = 2.0 * float(x) / width - 1.0
    ndc_y = 1.0 - 2.0 * float(y) / height
    inverse = np.linalg.inv(np.asarray(view_projection, dtype=np.float64))
    near = inverse @ np.array([ndc_x, ndc_y, -1.0, 1.0])
    far = inverse @ np.array([ndc_x, ndc_y, 1.0, 1.0])
    near = near[:3] / near[3]
    far = far[:3] / far[3]
    direction = far - near
    return Ray(origin=near, direction=direction / np.linalg.norm(direction))


def project_points(
    view_projection: np.ndarray, viewport: tuple[int, int], points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) metres -> (pixels (N, 2) from the top left, clip w (N,)); a point
    behind the camera has w <= 0 (its pixel is meaningless)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    vp = np.asarray(view_projection, dtype=np.float64)
    clip = pts @ vp[:3, :3].T + vp[:3, 3]  # (N, 3): clip x, y, z
    w = pts @ vp[3, :3] + vp[3, 3]
    safe_w = np.where(np.abs(w) > 1e-12, w, 1e-12)
    width, height = float(viewport[0]), float(viewport[1])
    pixels = np.empty((len(pts), 2))
    pixels[:, 0] = (clip[:, 0] / safe_w + 1.0) * 0.5 * width
    pixels[:, 1] = (1.0 - clip[:, 1] / safe_w) * 0.5 * height
    return pixels, w


def pick_point(
    view_projection: np.ndarray,
    viewport: tuple[int, int],
    points: np.ndarray,
    x: float,
    y: float,
    radius_px: float = 12.0,
) -> int | None:
    """The index of the point (of `points` (N, 3) metres, e.g. joint positions) drawn within
    `radius_px` pixels of (x, y), the nearest on screen (ties: the nearer the camera), or
    None."""
    if len(points) == 0:
        return None
    pixels, w = project_points(view_projection, viewport, points)
    distance_px = np.hypot(pixels[:, 0] - x, pixels[:, 1] - y)
    candidates = (w > 0.0) & (distance_px <= radius_px)
    if not candidates.any():
        return None
    # Rank by screen distance rounded to a pixel, then by depth, so of two joints drawn on
    # top of each other the one in front wins.
    order = np.lexsort((w, np.round(distance_px)))
    for index in order:
        if candidates[index]:
            return int(index)
    return None


def pick_surface(positions: np.ndarray, faces: np.ndarray, ray: Ray) -> SurfaceHit | None:
    """The nearest of the triangles `faces` (T, 3) int over `positions` (V, 3) metres that
    `ray` hits (either side faces it: a posed mesh may show its back), or None.

    Moller-Trumbore, batched over all triangles (about 10 ms for 100k triangles here: a
    tool picks once per mouse event, not per frame)."""
    pos = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(tri) == 0:
        return None
    a, b, c = pos[tri[:, 0]], pos[tri[:, 1]], pos[tri[:, 2]]
    edge1, edge2 = b - a, c - a
    p = np.cross(ray.direction, edge2)
    det = np.einsum("ij,ij->i", edge1, p)
    parallel = np.abs(det) < 1e-12
    inv_det = 1.0 / np.where(parallel, 1.0, det)
    s = ray.origin - a
    u = np.einsum("ij,ij->i", s, p) * inv_det
    q = np.cross(s, edge1)
    v = (q @ ray.direction) * inv_det
    t = np.einsum("ij,ij->i", edge2, q) * inv_det
    hit = ~parallel & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > 0.0)
    if not hit.any():
        return None
    index = int(np.flatnonzero(hit)[np.argmin(t[hit])])
    bary = np.array([1.0 - u[index] - v[index], u[index], v[index]])
    corners = tri[index]
    return SurfaceHit(
        triangle=index,
        barycentric=bary,
        point=ray.at(float(t[index])),
        distance=float(t[index]),
        vertex=int(corners[int(np.argmax(bary))]),
    )


def concatenated_faces(character: Character) -> np.ndarray:
    """The faces (T, 3) int64 of all the character's meshes in mesh order, indexing the
    vertices concatenated in the same order (as `Renderer.skinned_vertices` returns them)."""
    parts = []
    offset = 0
    for mesh in character.meshes:
        parts.append(np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3) + offset)
        offset += len(mesh.positions)
    return np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)
