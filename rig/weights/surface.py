"""The mesh side of bone heat: triangles checked and welded across seams, and the cotangent
Laplacian with lumped vertex areas (regularised where triangles are degenerate or edges are
non-manifold, see `rig.weights`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from rig.errors import RigError

_COT_CLAMP = 1e3  # regularised cotangents are clamped to [0, _COT_CLAMP]


def triangle_geometry(vertices: np.ndarray, faces: np.ndarray):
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
    cot, dbl_area, degenerate = triangle_geometry(vertices, faces)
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


def non_manifold_vertices(faces: np.ndarray, v: int) -> np.ndarray:
    """(V,) bool: vertices on an edge shared by more than two triangles."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key = e[:, 0] * v + e[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    bad = uniq[counts > 2]
    out = np.zeros(v, dtype=bool)
    out[bad // v] = True
    out[bad % v] = True
    return out


def weld_vertices(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def as_triangles(faces, v: int) -> np.ndarray:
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
