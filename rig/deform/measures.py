"""What a deformer does to a shape, measured: a closed mesh's volume, a cross-section's area and
how far the surface swells out from its bones. The benches and the tests judge deformers by
these (bench/bench_deform.py, tests/rig/test_deformers.py).

Units: metres (areas m^2, volumes m^3); positions (V, 3), faces (F, 3) vertex indices.
"""

from __future__ import annotations

import numpy as np

from rig.deform.bulge import closest_on_segments

__all__ = ["signed_volume", "polygon_area", "segment_distance", "joint_measures"]


def signed_volume(positions: np.ndarray, faces: np.ndarray) -> float:
    """The signed volume (m^3) a closed, consistently wound triangle mesh encloses (positive
    for outward-facing, counter-clockwise triangles): the sum of the tetrahedra from the origin
    to each triangle. For an open mesh the value depends on the origin."""
    p = np.asarray(positions, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def polygon_area(points: np.ndarray, normal: np.ndarray) -> float:
    """The area (m^2) of the closed polygon through points (N, 3) in order, projected onto the
    plane orthogonal to `normal` (3,) (the shoelace formula; a polygon that crosses itself
    counts its loops with their signs, so a collapsed one measures about zero)."""
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return float(abs(np.dot(np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0), n)) / 2.0)


def segment_distance(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The distance (P,) metres of each point (P, 3) to the nearest of the segments
    start[s]..end[s] (S, 3)."""
    points = np.asarray(points, dtype=np.float64)
    best = np.full(len(points), np.inf)
    for a, b in zip(np.asarray(start, np.float64), np.asarray(end, np.float64), strict=True):
        c = closest_on_segments(points, np.broadcast_to(a, points.shape),
                                np.broadcast_to(b, points.shape))  # fmt: skip
        best = np.minimum(best, np.linalg.norm(points - c, axis=1))
    return best


def joint_measures(
    rest: np.ndarray,
    posed: np.ndarray,
    faces: np.ndarray,
    region: np.ndarray,
    rest_bones: tuple[np.ndarray, np.ndarray],
    posed_bones: tuple[np.ndarray, np.ndarray],
    radius: float,
    reference_volume: float,
) -> tuple[float, float]:
    """(volume change, bulge) of a closed mesh posed at one joint: rest and posed positions
    (V, 3), faces (F, 3); region (V,) bool the vertices near the joint; rest_bones and
    posed_bones (start (S, 3), end (S, 3)) the bone segments there, at rest and posed.
    volume change = (posed volume - rest volume) / reference_volume (only the joint's
    surroundings deform, so the whole mesh's change is theirs); bulge = the largest growth of a
    region vertex's distance to its nearest bone, over `radius` (the limb's radius there);
    negative when nothing swells."""
    change = (signed_volume(posed, faces) - signed_volume(rest, faces)) / reference_volume
    before = segment_distance(rest[region], *rest_bones)
    after = segment_distance(posed[region], *posed_bones)
    return change, float(np.max(after - before) / radius) if region.any() else 0.0
