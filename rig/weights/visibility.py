"""Visibility for bone heat: a voxelised inside/outside volume of the mesh and the test "is
the segment from a vertex to its closest point on a bone inside the mesh?", run lazily over
each vertex's nearest bones (see `rig.weights` for the method and its limits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from rig.weights.bones import point_segment

TIE = 1e-8  # relative distance within which bones share a vertex's heat


@dataclass(frozen=True)
class Volume:
    solid: np.ndarray  # (X, Y, Z) bool: inside the mesh or on its surface
    origin: np.ndarray  # (3,) model-space position of voxel (0, 0, 0)'s corner
    pitch: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool for points (N, 3); points outside the grid are outside the mesh."""
        idx = np.floor((points - self.origin) / self.pitch).astype(np.int64)
        shape = np.array(self.solid.shape)
        ok = np.all((idx >= 0) & (idx < shape), axis=1)
        np.clip(idx, 0, shape - 1, out=idx)
        flat = idx @ np.array([shape[1] * shape[2], shape[2], 1])
        return self.solid.ravel()[flat] & ok


def inside_volume(vertices, faces, resolution: int = 128, seal: int = 2, extra_points=None):
    """Voxelise a triangle mesh into an inside/outside volume (see the module docstring).

    vertices (V, 3), faces (F, 3); resolution: voxels along the longest extent; seal: closing
    radius in voxels (holes up to about 2 * seal voxels wide are sealed); extra_points (N, 3)
    are included in the grid bounds (bones sticking out of the mesh). Returns an object with
    `.solid` (X, Y, Z) bool, `.origin` (3,), `.pitch` and `.contains(points (N, 3)) -> (N,)`."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    pts = vertices if extra_points is None else np.concatenate([vertices, extra_points])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float(np.max(hi - lo))
    pitch = extent / max(int(resolution), 4) if extent > 0 else 1.0
    pad = seal + 2
    origin = lo - pad * pitch
    shape = np.ceil((hi - lo) / pitch).astype(np.int64) + 2 * pad + 1
    shell = np.zeros(tuple(shape), dtype=bool)
    # rasterise the surface: barycentric samples no further apart than half a voxel
    tri = vertices[faces]  # (F, 3, 3)
    edge = np.max(
        np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2), axis=1
    )  # longest edge per triangle
    steps = np.clip(np.ceil(edge / (0.5 * pitch)).astype(np.int64), 1, 4096)
    for n in np.unique(steps):
        sel = tri[steps == n]
        a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = a + b <= n
        bary = np.stack([a[keep], b[keep], n - a[keep] - b[keep]], axis=1) / n  # (S, 3)
        # chunk so the (triangles, samples, 3) temporary stays small for huge triangles
        step = max(1, 4_000_000 // len(bary))
        for s in range(0, len(sel), step):
            p = np.einsum("sk,fkc->fsc", bary, sel[s : s + step]).reshape(-1, 3)
            idx = np.floor((p - origin) / pitch).astype(np.int64)
            shell[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    structure = ndimage.generate_binary_structure(3, 1)
    closed_shell = ndimage.binary_dilation(shell, structure, iterations=seal) if seal > 0 else shell
    labels, _ = ndimage.label(~closed_shell, structure)
    border = np.unique(
        np.concatenate(
            [
                labels[0].ravel(),
                labels[-1].ravel(),
                labels[:, 0].ravel(),
                labels[:, -1].ravel(),
                labels[:, :, 0].ravel(),
                labels[:, :, -1].ravel(),
            ]
        )  # fmt: skip
    )
    outside = np.isin(labels, border[border > 0])
    if seal > 0:  # undo the dilation: the outside grows back up to the true surface
        outside = ndimage.binary_dilation(outside, structure, iterations=seal) & ~shell
    return Volume(solid=~outside, origin=origin, pitch=pitch)


def _visible(
    volume: Volume, starts: np.ndarray, ends: np.ndarray, chunk: int = 1_000_000
) -> np.ndarray:
    """(N,) bool: the segments starts[i] -> ends[i] (N, 3) stay inside the solid volume
    (sampled every half voxel, both ends included)."""
    n = len(starts)
    out = np.ones(n, dtype=bool)
    if n == 0:
        return out
    delta = ends - starts
    length = np.linalg.norm(delta, axis=1)
    counts = np.ceil(length / (0.5 * volume.pitch)).astype(np.int64) + 1
    # process segment ranges so the flattened samples stay below `chunk`
    cum = np.cumsum(counts)
    s = 0
    while s < n:
        base = cum[s - 1] if s else 0
        e = max(int(np.searchsorted(cum, base + chunk, side="right")), s + 1)
        c = counts[s:e]
        offsets = np.cumsum(c) - c
        seg = np.repeat(np.arange(s, e), c)
        t = (np.arange(len(seg)) - np.repeat(offsets, c)) / np.repeat(np.maximum(c - 1, 1), c)
        p = starts[seg] + t[:, None] * delta[seg]
        inside = volume.contains(p)
        out[s:e] = np.logical_and.reduceat(inside, offsets)
        s = e
    return out


def clip_inside(volume: Volume, segments: np.ndarray) -> np.ndarray:
    """Segments (n, 2, 3) shortened to their longest inside part that starts at the start point
    (unchanged when the start is outside the volume)."""
    out = segments.copy()
    for i, (a, b) in enumerate(segments):
        length = float(np.linalg.norm(b - a))
        steps = int(np.ceil(length / (0.5 * volume.pitch))) + 1
        if length == 0 or steps < 2:
            continue
        t = np.linspace(0.0, 1.0, steps)
        inside = volume.contains(a + t[:, None] * (b - a))
        if not inside[0] or inside.all():
            continue
        last = int(np.argmin(inside)) - 1  # last inside sample before the first outside one
        out[i, 1] = a + t[max(last, 0)] * (b - a)
    return out


def visible_nearest(
    volume: Volume, vertices: np.ndarray, segments: np.ndarray, d2: np.ndarray, order: np.ndarray
) -> np.ndarray:
    """visible (V, m) bool over the candidate bones `order` (V, m) (sorted by distance), tested
    lazily: candidate r is tested only if no nearer one was visible or it ties with one that
    was (only the nearest visible bone and its ties matter to the heat)."""
    v, m = order.shape
    visible = np.zeros((v, m), dtype=bool)
    tested = np.zeros((v, m), dtype=bool)
    cand = np.sqrt(np.take_along_axis(d2, order, axis=1))
    found = np.full(v, np.inf)  # distance of the nearest visible bone so far
    for r in range(m):
        # untested rank r is needed if nothing visible yet, or it ties the visible one
        need = ~tested[:, r] & (np.isinf(found) | (cand[:, r] <= found * (1.0 + TIE)))
        if r == 0:  # test the ties of the nearest bone together with it
            need_all = cand <= cand[:, :1] * (1.0 + TIE)
        else:
            need_all = np.zeros((v, m), dtype=bool)
            need_all[:, r] = need
        need_all &= ~tested
        vi, ri = np.nonzero(need_all)
        if len(vi):
            seg = order[vi, ri]
            closest, _ = point_segment(vertices[vi], segments[seg, 0], segments[seg, 1])
            visible[vi, ri] = _visible(volume, vertices[vi], closest)
            tested[vi, ri] = True
            hit = np.where(visible, cand, np.inf).min(axis=1)
            found = np.minimum(found, hit)
    return visible
