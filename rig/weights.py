"""Automatic skinning weights: bone heat diffusion (Baran and Popovic 2007, "Pinocchio").

For every bone b the weights w_b (V,) solve the screened heat equation on the surface

    (L + A H) w_b = A H p_b

L       (V, V) cotangent Laplacian, positive semi-definite (L_ij = -(cot a_ij + cot b_ij) / 2)
A       (V, V) diagonal lumped vertex areas (a third of the adjacent triangle areas); it turns the
        area-normalised Laplacian of the paper into this symmetric system
H       (V, V) diagonal heat: H_ii = c / d_i^2, d_i the distance from vertex i to its nearest
        VISIBLE bone (c = 1, 0 if no bone is visible)
p_b     (V,) 1 where b is vertex i's nearest visible bone (1/k when k bones tie within 1e-8
        relative distance), else 0

All bones share one matrix: one sparse LU factorization (scipy.sparse.linalg.splu) and a single
solve with B right-hand sides. The weights are clamped to [0, 1], summed per joint (a joint with
several children owns several segments), reduced to the `max_influences` largest and normalised.

Visibility ("is the straight segment from the vertex to its closest point on the bone inside
the mesh?") is tested against a voxelised inside/outside volume, as Pinocchio does with its
distance field: the surface is rasterised into a grid (pitch = longest extent /
`voxel_resolution`), a morphological closing seals holes up to a few voxels wide (eye sockets,
open necks), everything not reachable from the grid border is inside, and each vertex-to-bone
segment is sampled every half voxel; per vertex only the nearest bone (and its ties) is tested,
then the next nearest while none is visible (at most 4). It is numpy/scipy only, about 0.1 s
for the 13k-vertex MakeHuman body, and indifferent to non-manifold or multi-part input. Its limit is the voxel size: gaps narrower
than about two voxels (touching fingers) are not seen as outside.

Coincident vertices (the UV/normal seams of glTF meshes) are welded first so that heat flows
across seams; they get identical weights. Leaf joints' guessed segments are cut where they
leave the mesh.

Robustness, per connected component of the mesh (each reported in `BoneHeatResult.notes`):
- no vertex of the component sees any bone (open or badly placed surface): visibility ignored
  for that component ("visibility ignored");
- zero-area (degenerate) triangles or non-manifold edges: the Laplacian of that component is
  regularised, cotangents clamped to [0, 1e3] plus a tiny uniform (graph Laplacian) term
  ("regularised Laplacian");
- the factorization fails or gives non-finite weights: inverse-square-distance weights to the
  visible candidate bones, or all bones if none is visible ("inverse distance");
- vertices used by no triangle get inverse-distance weights too.
Nothing here raises on bad geometry; only malformed arrays raise RigError.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse import csgraph
from scipy.sparse.linalg import splu

from rig.errors import RigError
from rig.progress import Progress
from rig.skeleton import Skeleton, bind_pose_world

__all__ = [
    "BoneHeatResult",
    "bone_heat",
    "bone_heat_weights",
    "bone_segments",
    "cotangent_laplacian",
    "inside_volume",
]

log = logging.getLogger(__name__)

_TIE = 1e-8  # relative distance within which bones share a vertex's heat
_CANDIDATES = 4  # nearest bones tested for visibility per vertex
_COT_CLAMP = 1e3


@dataclass
class BoneHeatResult:
    """Result of `bone_heat`.

    joints    (V, k) uint16 joint indices, influences sorted by decreasing weight (0 if unused)
    weights   (V, k) float32, rows sum to 1, non-negative
    notes     human-readable notes, one per fallback used (empty when none was needed)
    fallbacks {component index: "visibility ignored" | "regularised Laplacian" |
              "inverse distance"} for the components that needed one
    timings   seconds per stage: "laplacian", "visibility", "solve", "total"
    num_components  connected components of the mesh (triangles sharing vertices, after welding)
    welded    vertices merged into a coincident one before solving (seams of glTF meshes)
    """

    joints: np.ndarray
    weights: np.ndarray
    notes: list[str] = field(default_factory=list)
    fallbacks: dict[int, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    num_components: int = 0
    welded: int = 0


# ----------------------------------------------------------------------------- bones


def bone_segments(
    parents, joint_positions, leaf_fraction: float = 0.5, deforming=None
) -> tuple[np.ndarray, np.ndarray]:
    """The bone segments of a skeleton.

    parents          (J,) parent index per joint (-1 for a root)
    joint_positions  (J, 3) model-space joint positions at bind time
    leaf_fraction    a leaf joint's segment starts at the joint and runs `leaf_fraction` times
                     its parent bone's length further along the parent bone's direction (a point
                     if it has no parent or the fraction is 0)
    deforming        optional (J,) bool: joints that get weights (default all)
    Returns (segments (B, 2, 3) float64 start/end points, bone_joints (B,) int64): one segment
    from each joint to each of its children (so a joint with several children owns several
    segments) plus one per deforming leaf joint."""
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    pos = np.asarray(joint_positions, dtype=np.float64)
    j = len(parents)
    if pos.shape != (j, 3):
        raise RigError(f"bone segments: joint positions must be (J={j}, 3), got {pos.shape}")
    if np.any(parents >= j) or np.any(parents < -1):
        raise RigError(f"bone segments: parent indices must be -1..{j - 1}")
    deform = np.ones(j, dtype=bool) if deforming is None else np.asarray(deforming, dtype=bool)
    if deform.shape != (j,):
        raise RigError(f"bone segments: deforming must be (J={j},) booleans, got {deform.shape}")
    segments: list[np.ndarray] = []
    owners: list[int] = []
    has_child = np.zeros(j, dtype=bool)
    for child in range(j):
        p = int(parents[child])
        if p >= 0:
            has_child[p] = True
            if deform[p]:
                segments.append(np.stack([pos[p], pos[child]]))
                owners.append(p)
    for leaf in np.flatnonzero(~has_child & deform):
        p = int(parents[leaf])
        start = pos[leaf]
        end = start if p < 0 else start + leaf_fraction * (start - pos[p])
        segments.append(np.stack([start, end]))
        owners.append(int(leaf))
    if not segments:
        raise RigError("bone segments: the skeleton has no deforming joints")
    return np.array(segments), np.array(owners, dtype=np.int64)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on segments a-b to points p, all broadcasting (..., 3).
    Returns (closest points (..., 3), squared distances (...))."""
    ab = b - a
    den = np.sum(ab * ab, axis=-1)
    t = np.sum((p - a) * ab, axis=-1) / np.where(den > 0, den, 1.0)
    t = np.clip(t, 0.0, 1.0)
    c = a + t[..., None] * ab
    d = p - c
    return c, np.sum(d * d, axis=-1)


def _bone_distances(vertices: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Squared distances (V, B) from every vertex to every bone segment (chunked)."""
    v = len(vertices)
    out = np.empty((v, len(segments)))
    step = max(1, 2_000_000 // max(1, len(segments)))
    a, b = segments[None, :, 0], segments[None, :, 1]
    for s in range(0, v, step):
        _, out[s : s + step] = _point_segment(vertices[s : s + step, None, :], a, b)
    return out


# ----------------------------------------------------------------------------- laplacian


def _triangle_geometry(vertices: np.ndarray, faces: np.ndarray):
    """Per triangle: cotangents (F, 3) of the angle at each corner, twice the areas (F,), and a
    degenerate mask (F,) (zero area relative to the longest edge)."""
    p0, p1, p2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0  # edge opposite each corner
    cross = np.cross(e1, e2)
    dbl_area = np.linalg.norm(cross, axis=1)
    longest = np.max(np.stack([np.sum(e * e, axis=1) for e in (e0, e1, e2)]), axis=0)
    degenerate = dbl_area <= 1e-10 * np.maximum(longest, 1e-300)
    safe = np.where(degenerate, 1.0, dbl_area)
    # cot of the angle at corner i between the two edges leaving it
    cot = np.stack(
        [
            -np.sum(e1 * e2, axis=1) / safe,
            -np.sum(e2 * e0, axis=1) / safe,
            -np.sum(e0 * e1, axis=1) / safe,
        ],
        axis=1,
    )
    cot[degenerate] = 0.0
    return cot, dbl_area, degenerate


def cotangent_laplacian(
    vertices, faces, regularise=None
) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """The cotangent Laplacian of a triangle mesh.

    vertices (V, 3), faces (F, 3) int; regularise: optional (F,) bool, the triangles whose
    cotangents are clamped to [0, 1e3] (the others keep their exact, possibly negative, value).
    Returns (L (V, V) csr float64 symmetric positive semi-definite with zero row sums,
    vertex_areas (V,) lumped areas (a third of the adjacent triangles' areas),
    degenerate (F,) bool zero-area triangles, whose cotangents are taken as 0)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    v = len(vertices)
    cot, dbl_area, degenerate = _triangle_geometry(vertices, faces)
    if regularise is not None and np.any(regularise):
        cot[regularise] = np.clip(cot[regularise], 0.0, _COT_CLAMP)
    # the edge opposite corner i joins the other two corners
    i = faces[:, [1, 2, 0]].ravel()
    j = faces[:, [2, 0, 1]].ravel()
    w = 0.5 * cot.ravel()
    off = sp.coo_matrix((-w, (i, j)), shape=(v, v)).tocsr()
    off = off + off.T
    diag = -np.asarray(off.sum(axis=1)).ravel()
    lap = (off + sp.diags(diag)).tocsr()
    areas = np.zeros(v)
    np.add.at(areas, faces.ravel(), np.repeat(dbl_area / 6.0, 3))
    return lap, areas, degenerate


def _non_manifold_vertices(faces: np.ndarray, v: int) -> np.ndarray:
    """(V,) bool: vertices on an edge shared by more than two triangles."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key = e[:, 0] * v + e[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    bad = uniq[counts > 2]
    out = np.zeros(v, dtype=bool)
    out[bad // v] = True
    out[bad % v] = True
    return out


# ----------------------------------------------------------------------------- visibility


@dataclass(frozen=True)
class _Volume:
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
    return _Volume(solid=~outside, origin=origin, pitch=pitch)


def _visible(
    volume: _Volume, starts: np.ndarray, ends: np.ndarray, chunk: int = 1_000_000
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


def _clip_inside(volume: _Volume, segments: np.ndarray) -> np.ndarray:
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


def _visible_nearest(
    volume: _Volume, vertices: np.ndarray, segments: np.ndarray, d2: np.ndarray, order: np.ndarray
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
        need = ~tested[:, r] & (np.isinf(found) | (cand[:, r] <= found * (1.0 + _TIE)))
        if r == 0:  # test the ties of the nearest bone together with it
            need_all = cand <= cand[:, :1] * (1.0 + _TIE)
        else:
            need_all = np.zeros((v, m), dtype=bool)
            need_all[:, r] = need
        need_all &= ~tested
        vi, ri = np.nonzero(need_all)
        if len(vi):
            seg = order[vi, ri]
            closest, _ = _point_segment(vertices[vi], segments[seg, 0], segments[seg, 1])
            visible[vi, ri] = _visible(volume, vertices[vi], closest)
            tested[vi, ri] = True
            hit = np.where(visible, cand, np.inf).min(axis=1)
            found = np.minimum(found, hit)
    return visible


# ----------------------------------------------------------------------------- solve


def _heat(
    d2: np.ndarray,
    order: np.ndarray,
    visible: np.ndarray,
    heat_constant: float,
    min_d2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per vertex: heat H (V,), the bones sharing it (V, m) bool over `order` columns, and
    whether any candidate bone was visible (V,). `order` (V, m): candidate bones by distance;
    `visible` (V, m)."""
    v, m = order.shape
    cand_d2 = np.take_along_axis(d2, order, axis=1)
    big = np.where(visible, cand_d2, np.inf)
    best = big.min(axis=1)
    seen = np.isfinite(best)
    share = visible & (np.sqrt(big) <= np.sqrt(best)[:, None] * (1.0 + _TIE))
    heat = np.zeros(v)
    # a vertex on a bone: finite heat (d floored at min_d2) that still pins it to the bone
    heat[seen] = heat_constant / np.maximum(best[seen], min_d2)
    return heat, share, seen


def _inverse_distance(d2: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """Weights (n, B) proportional to 1 / d^2 over `allowed` bones (default all); a vertex on a
    bone gets that bone alone."""
    d2 = np.where(allowed, d2, np.inf) if allowed is not None else d2
    dmin = d2.min(axis=1, keepdims=True)
    on_bone = dmin <= 1e-24
    w = 1.0 / np.maximum(d2, 1e-24)
    w = np.where(on_bone, (d2 <= dmin).astype(np.float64), w)
    w = np.where(np.isfinite(d2), w, 0.0)
    return w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)


def _top_k(per_joint: np.ndarray, k: int, min_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(V, J) non-negative weights -> the k largest per row, normalised, in decreasing order,
    influences below `min_weight` (after a first normalisation) dropped unless it is the
    largest: (joints (V, k) uint16, weights (V, k) float32)."""
    v, j = per_joint.shape
    k_eff = min(k, j)
    if k_eff < j:
        idx = np.argpartition(-per_joint, k_eff - 1, axis=1)[:, :k_eff]
    else:
        idx = np.broadcast_to(np.arange(j), (v, j)).copy()
    w = np.take_along_axis(per_joint, idx, axis=1)
    order = np.argsort(-w, axis=1, kind="stable")
    idx = np.take_along_axis(idx, order, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    total = w.sum(axis=1, keepdims=True)
    w = w / np.where(total > 0, total, 1.0)
    if min_weight > 0:
        w[:, 1:] = np.where(w[:, 1:] < min_weight, 0.0, w[:, 1:])
        total = w.sum(axis=1, keepdims=True)
        w = w / np.where(total > 0, total, 1.0)
    idx = np.where(w > 0, idx, 0)
    joints = np.zeros((v, k), dtype=np.uint16)
    weights = np.zeros((v, k), dtype=np.float32)
    joints[:, :k_eff] = idx
    weights[:, :k_eff] = w
    # float32 rounding: put the residual on the largest weight so rows sum to 1 exactly-ish
    weights[:, 0] += 1.0 - weights.sum(axis=1, dtype=np.float64).astype(np.float32)
    return joints, weights


def _weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than 1e-9 of the mesh extent (on a grid of that size). Returns
    (welded vertices (W, 3), welded index of each input vertex (V,), faces (F', 3) over the
    welded vertices without the triangles that collapsed)."""
    extent = float(np.max(np.ptp(vertices, axis=0))) if len(vertices) > 1 else 0.0
    if extent == 0.0:
        return vertices, np.arange(len(vertices)), faces
    key = np.round((vertices - vertices.min(axis=0)) / (1e-9 * extent)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if len(first) == len(vertices):
        return vertices, np.arange(len(vertices)), faces
    welded = vertices[first]
    f = inverse[faces]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    return welded, inverse, f[ok]


def _as_triangles(faces, v: int) -> np.ndarray:
    faces = np.asarray(faces)
    if (
        faces.ndim != 2
        or faces.shape[1] not in (3, 4)
        or not np.issubdtype(faces.dtype, np.integer)
    ):
        raise RigError(
            f"bone heat weights: faces must be an integer (F, 3) or (F, 4) array, got "
            f"{faces.dtype} {faces.shape}"
        )
    faces = faces.astype(np.int64)
    if len(faces) and (faces.min() < 0 or faces.max() >= v):
        raise RigError(
            f"bone heat weights: face indices must be 0..{v - 1}, found {faces.min()}..{faces.max()}"
        )
    if faces.shape[1] == 4:  # quads -> two triangles each
        faces = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    # triangles that repeat a vertex have no area and no edges worth a Laplacian entry
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    return faces[ok]


def _resolve_bones(bones, joint_positions, bone_joints, leaf_fraction, deforming=None):
    if isinstance(bones, Skeleton):
        pos = (
            bind_pose_world(bones)[:, :3, 3]
            if joint_positions is None
            else np.asarray(joint_positions, dtype=np.float64)
        )
        segments, owners = bone_segments(bones.parents, pos, leaf_fraction, deforming)
        has_child = np.zeros(bones.num_joints, dtype=bool)
        has_child[bones.parents[bones.parents >= 0]] = True
        leaves = ~has_child[owners]
        return segments, owners, bones.num_joints, leaves
    segments = np.asarray(bones, dtype=np.float64)
    if segments.ndim == 2 and segments.shape[1] == 3:  # points
        segments = np.repeat(segments[:, None, :], 2, axis=1)
    if segments.ndim != 3 or segments.shape[1:] != (2, 3) or len(segments) == 0:
        raise RigError(
            f"bone heat weights: bones must be a Skeleton or (B, 2, 3) segments, got shape "
            f"{segments.shape}"
        )
    if not np.all(np.isfinite(segments)):
        raise RigError("bone heat weights: bone segments contain NaN or infinity")
    owners = (
        np.arange(len(segments))
        if bone_joints is None
        else np.asarray(bone_joints, dtype=np.int64).reshape(-1)
    )
    if owners.shape != (len(segments),) or owners.min() < 0:
        raise RigError(
            f"bone heat weights: bone_joints must give a joint index >= 0 for each of the "
            f"{len(segments)} segments"
        )
    return segments, owners, int(owners.max()) + 1, np.zeros(len(segments), dtype=bool)


def bone_heat(
    vertices,
    faces,
    bones,
    joint_positions=None,
    *,
    bone_joints=None,
    max_influences: int = 4,
    heat_constant: float = 1.0,
    voxel_resolution: int = 128,
    leaf_fraction: float = 0.5,
    deforming=None,
    min_weight: float = 1e-4,
    weld: bool = True,
    progress: bool = True,
) -> BoneHeatResult:
    """Bone heat weights with the details (notes on fallbacks, timings); see the module doc.

    vertices         (V, 3) bind-pose positions (any unit)
    faces            (F, 3) or (F, 4) int triangles or quads
    bones            a `Skeleton` (segments from `bone_segments`; joint positions from
                     `joint_positions` (J, 3) or else the skeleton's bind pose), or (B, 2, 3)
                     segments (start, end) whose owning joints are `bone_joints` (B,)
                     (default: segment b belongs to joint b)
    max_influences   k, 1..8
    heat_constant    c of H_ii = c / d_i^2
    voxel_resolution voxels along the longest extent for the visibility test
    leaf_fraction    length of a leaf joint's segment, see `bone_segments` (Skeleton input; a
                     leaf segment is also cut where it leaves the mesh)
    deforming        (J,) bool, the joints that get weights (Skeleton input; default all)
    min_weight       influences below this share are dropped (then renormalised)
    weld             merge coincident vertices first (seams); they get identical weights
    progress         draw a progress bar (only on a terminal; see rig.progress)
    Returns a `BoneHeatResult` with joints (V, k) uint16 and weights (V, k) float32."""
    t_start = time.perf_counter()
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise RigError(f"bone heat weights: vertices must be (V, 3), got {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise RigError("bone heat weights: vertices contain NaN or infinity")
    if not 1 <= int(max_influences) <= 8:
        raise RigError(f"bone heat weights: max_influences must be 1..8, got {max_influences}")
    v = len(vertices)
    faces = _as_triangles(faces, v)
    segments, owners, num_joints, leaves = _resolve_bones(
        bones, joint_positions, bone_joints, leaf_fraction, deforming
    )
    nb = len(segments)
    result = BoneHeatResult(
        joints=np.zeros((v, max_influences), np.uint16),
        weights=np.zeros((v, max_influences), np.float32),
    )
    if v == 0:
        return result
    timings = result.timings
    t0 = time.perf_counter()
    welded_of = None
    if weld:
        # glTF and most exporters split vertices along UV and normal seams: join coincident
        # vertices so the heat flows across seams (and the seams do not become components)
        vertices, welded_of, faces = _weld(vertices, faces)
        result.welded = v - len(vertices)
        v = len(vertices)
    weld_seconds = time.perf_counter() - t0

    with Progress("automatic weights", total=3, enabled=progress) as bar:
        # --- laplacian and components
        bar.update(description="laplacian")
        t0 = time.perf_counter() - weld_seconds  # the welding counts as laplacian time
        used = np.zeros(v, dtype=bool)
        used[faces.ravel()] = True
        adjacency = sp.coo_matrix(
            (np.ones(2 * len(faces) * 3), (
                np.concatenate([faces.ravel(), faces[:, [1, 2, 0]].ravel()]),
                np.concatenate([faces[:, [1, 2, 0]].ravel(), faces.ravel()]),
            )),
            shape=(v, v),
        )  # fmt: skip
        n_comp, comp = csgraph.connected_components(adjacency, directed=False)
        result.num_components = int(n_comp)
        _, _, degenerate = _triangle_geometry(vertices, faces)
        bad_vertex = _non_manifold_vertices(faces, v)
        bad_vertex[faces[degenerate].ravel()] = True
        bad_comp = np.zeros(n_comp, dtype=bool)
        bad_comp[comp[bad_vertex]] = True
        regularise = bad_comp[comp[faces[:, 0]]] if len(faces) else np.zeros(0, bool)
        lap, areas, _ = cotangent_laplacian(vertices, faces, regularise)
        if np.any(bad_comp):
            # a tiny uniform term keeps regularised components connected and definite
            reg_v = bad_comp[comp]
            adj = adjacency.tocsr()
            adj.data[:] = 1.0
            adj = sp.diags(reg_v.astype(float)) @ adj @ sp.diags(reg_v.astype(float))
            scale = 1e-6 * max(float(np.abs(lap.diagonal()).mean()), 1e-12)
            graph = sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj
            lap = (lap + scale * graph).tocsr()
            floor = 1e-6 * float(np.median(areas[areas > 0])) if np.any(areas > 0) else 1.0
            areas = np.where(reg_v & (areas <= 0), floor, areas)
            for c in np.flatnonzero(bad_comp):
                result.fallbacks[int(c)] = "regularised Laplacian"
        timings["laplacian"] = time.perf_counter() - t0
        bar.advance()

        # --- distances and visibility
        bar.update(description="visibility")
        t0 = time.perf_counter()
        volume = inside_volume(
            vertices, faces, voxel_resolution, extra_points=segments.reshape(-1, 3)
        )
        if np.any(leaves):
            # a leaf joint's guessed segment (along its parent bone) may poke out of the
            # mesh (feet, flat hands): cut it where it leaves the inside
            segments = segments.copy()
            segments[leaves] = _clip_inside(volume, segments[leaves])
        d2 = _bone_distances(vertices, segments)
        m = min(_CANDIDATES, nb)
        order = (
            np.argpartition(d2, m - 1, axis=1)[:, :m] if m < nb else np.tile(np.arange(nb), (v, 1))
        )
        order = np.take_along_axis(order, np.argsort(np.take_along_axis(d2, order, 1), 1), 1)
        visible = _visible_nearest(volume, vertices, segments, d2, order)
        extent = float(np.max(np.ptp(vertices, axis=0))) if v > 1 else 1.0
        min_d2 = (1e-6 * max(extent, 1e-12)) ** 2
        heat, share, seen = _heat(d2, order, visible, heat_constant, min_d2)
        blind = np.zeros(n_comp, dtype=bool)
        has_seen = np.zeros(n_comp, dtype=bool)
        has_seen[comp[seen & used]] = True
        blind[np.unique(comp[used])] = True
        blind &= ~has_seen
        if np.any(blind):
            # nobody in the component sees a bone: take the nearest bones regardless
            bv = blind[comp]
            heat_b, share_b, _ = _heat(
                d2[bv], order[bv], np.ones((int(bv.sum()), m), bool), heat_constant, min_d2
            )
            heat[bv], share[bv], seen[bv] = heat_b, share_b, True
            for c in np.flatnonzero(blind):
                result.fallbacks.setdefault(int(c), "visibility ignored")
        timings["visibility"] = time.perf_counter() - t0
        bar.advance()

        # --- one factorization, all bones as right-hand sides
        bar.update(description="solve")
        t0 = time.perf_counter()
        share_w = share / np.maximum(share.sum(axis=1, keepdims=True), 1)
        p = np.zeros((v, nb))
        np.add.at(p, (np.repeat(np.arange(v), m), order.ravel()), share_w.ravel())
        ah = areas * heat
        per_bone = np.zeros((v, nb))
        solved = np.zeros(v, dtype=bool)
        active = used & (ah > 0)
        act_comp = np.zeros(n_comp, dtype=bool)
        act_comp[comp[active]] = True
        solve_v = used & act_comp[comp]
        idx = np.flatnonzero(solve_v)
        if len(idx):
            system = (lap[idx][:, idx] + sp.diags(ah[idx])).tocsc()
            rhs = ah[idx, None] * p[idx]
            sol = _factor_solve(system, rhs)
            if sol is not None:
                per_bone[idx] = sol
                solved[idx] = True
            else:  # one component spoils the joint factorization: solve them one by one
                for c in np.unique(comp[idx]):
                    ci = np.flatnonzero(solve_v & (comp == c))
                    sub = (lap[ci][:, ci] + sp.diags(ah[ci])).tocsc()
                    sol = _factor_solve(sub, ah[ci, None] * p[ci])
                    if sol is not None:
                        per_bone[ci] = sol
                        solved[ci] = True
        failed = ~solved
        if np.any(failed):
            # inverse distance to the visible candidate bones (all bones if none is visible)
            allowed = np.zeros((v, nb), dtype=bool)
            rows = np.repeat(np.arange(v), m)
            allowed[rows[visible.ravel()], order.ravel()[visible.ravel()]] = True
            allowed[~allowed.any(axis=1)] = True
            w_idw = _inverse_distance(d2[failed], allowed[failed])
            per_bone[failed] = w_idw
            for c in np.unique(comp[failed & used]):
                result.fallbacks[int(c)] = "inverse distance"
            if np.any(failed & ~used):
                result.notes.append(
                    f"{int(np.sum(failed & ~used))} vertices are used by no triangle: "
                    "inverse-distance weights"
                )
        np.clip(per_bone, 0.0, 1.0, out=per_bone)
        per_joint = np.zeros((v, num_joints))
        for b in range(nb):
            per_joint[:, owners[b]] += per_bone[:, b]
        # a vertex whose heat all clamped away: its nearest bone
        empty = per_joint.sum(axis=1) <= 0
        if np.any(empty):
            nearest = owners[np.argmin(d2[empty], axis=1)]
            per_joint[np.flatnonzero(empty), nearest] = 1.0
        result.joints, result.weights = _top_k(per_joint, int(max_influences), min_weight)
        if welded_of is not None:
            result.joints = result.joints[welded_of]
            result.weights = result.weights[welded_of]
        timings["solve"] = time.perf_counter() - t0
        bar.advance()

    for c, kind in sorted(result.fallbacks.items()):
        size = int(np.sum(comp == c))
        result.notes.append(f"component {c} ({size} vertices): {kind}")
    for note in result.notes:
        log.info("bone heat weights: %s", note)
    timings["total"] = time.perf_counter() - t_start
    return result


def _factor_solve(system: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray | None:
    """Solve system @ x = rhs (n, B) with one sparse LU; None if singular or not finite."""
    try:
        # the system is symmetric positive definite: a symmetric ordering without pivoting is
        # about 4x faster than the default partial pivoting here
        lu = splu(
            system,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        x = lu.solve(rhs)
    except (RuntimeError, ValueError):
        return None
    if not np.all(np.isfinite(x)):
        return None
    return x


def bone_heat_weights(
    vertices,
    faces,
    bones,
    joint_positions=None,
    *,
    bone_joints=None,
    max_influences: int = 4,
    heat_constant: float = 1.0,
    voxel_resolution: int = 128,
    leaf_fraction: float = 0.5,
    deforming=None,
    min_weight: float = 1e-4,
    weld: bool = True,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Automatic skinning weights (Baran and Popovic 2007) -> (joints (V, k) uint16, weights
    (V, k) float32), influences sorted by decreasing weight. Arguments as `bone_heat`; the
    fallbacks used, if any, are logged (logger "rig.weights")."""
    r = bone_heat(
        vertices,
        faces,
        bones,
        joint_positions,
        bone_joints=bone_joints,
        max_influences=max_influences,
        heat_constant=heat_constant,
        voxel_resolution=voxel_resolution,
        leaf_fraction=leaf_fraction,
        deforming=deforming,
        min_weight=min_weight,
        weld=weld,
        progress=progress,
    )
    return r.joints, r.weights
