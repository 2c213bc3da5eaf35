"""How smooth skinning weights are over a surface: the Dirichlet energy of the per-joint weight
functions (lower is smoother), by which `rig weights` and bench/bench_weights.py compare bone
heat and bounded biharmonic weights.

    E = sum_j w_j^T L w_j

w_j (V,) joint j's weight at each vertex (0 where it is not an influence), L (V, V) the surface
cotangent Laplacian (`rig.weights.surface.cotangent_laplacian`: positive semi-definite), so E
is the integral of |grad w_j|^2 over the surface summed over the joints; unitless (the 2D
Dirichlet energy of unitless functions does not change with the model's scale). A weight that
jumps from 0 to 1 across one edge costs about the cotangent of that edge; a linear ramp along a
limb costs little.
"""

from __future__ import annotations

import numpy as np

from rig.weights.surface import as_triangles, cotangent_laplacian, weld_vertices


def dense_weights(joints: np.ndarray, weights: np.ndarray, num_joints: int) -> np.ndarray:
    """(V, J) float64 weight of every joint at every vertex from (V, k) joints and weights."""
    v, k = joints.shape
    out = np.zeros((v, num_joints))
    np.add.at(out, (np.repeat(np.arange(v), k), joints.ravel().astype(np.int64)), weights.ravel())
    return out


def dirichlet_energy(
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    num_joints: int | None = None,
) -> float:
    """E = sum_j w_j^T L w_j (see the module docstring), unitless.

    vertices (V, 3), faces (F, 3) or (F, 4) int, joints (V, k) int, weights (V, k) float.
    Coincident vertices (seams) are welded first, so the Laplacian couples across seams; their
    weights are averaged (they are equal when the weights came from rig.weights)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = as_triangles(faces, len(vertices))
    joints = np.asarray(joints)
    num_joints = int(joints.max()) + 1 if num_joints is None else int(num_joints)
    per_joint = dense_weights(joints, np.asarray(weights, dtype=np.float64), num_joints)
    welded, welded_of, faces = weld_vertices(vertices, faces)
    counts = np.bincount(welded_of, minlength=len(welded)).astype(np.float64)
    merged = np.zeros((len(welded), num_joints))
    np.add.at(merged, welded_of, per_joint)
    merged /= np.maximum(counts, 1.0)[:, None]
    lap, _, _ = cotangent_laplacian(welded, faces)
    return float(np.sum(merged * (lap @ merged)))
