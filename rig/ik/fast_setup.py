"""What FAST IK (rig.ik.fast) precomputes once per character, read-only afterwards, and the
skin distortion measure it is judged by.

Jacobson, Baran, Kavan, Popovic and Sorkine 2012, "Fast Automatic Skinning Transformations":
the skin is linear blend skinned, v = M T, with T (4B, 3) the bones' 3x4 transforms stacked
transposed (rows 4j..4j+3 of T are T_j^T, T_j = joint_world_j @ inverse_bind_j without its
last row) and M (V, 4B) sparse, M[i, 4j + a] = w_ij [p_i, 1]_a. The elastic energy is the
as-rigid-as-possible energy of the skinned surface with one rotation per CLUSTER of vertices
(the paper's rotation clusters: k-means on the weight vectors):

    E(T) = sum_i sum_{j in N(i)} c_ij |(v_i - v_j) - R_k(i) (p_i - p_j)|^2
         = tr(T^T Q T) - 2 sum_k tr(R_k S_k(T)) + const,
    Q = M^T L M   (4B, 4B) dense, L = 2 x the cotangent Laplacian (every spoke counted once
                  from each end: the per-vertex cells of Sorkine and Alexa 2007)
    S_k = H_k T   (3, 3) the cluster's covariance, H = K M (3 C, 4B) dense, K (3 C, V) sparse:
                  K[3k + a, i] += c_ij e_ij,a and K[3k + a, j] -= c_ij e_ij,a for every spoke
                  (i, j) of a vertex i of cluster k, e_ij = p_i - p_j

so every solve works in the space of the bones' transforms only: its cost does not depend
on the mesh size. The mesh is welded first (UV seams split vertices that move together), and
the cotangents are clamped to [0, 1e3] (rig.weights.surface), so that Q is positive
semi-definite.

Conventions are those of rig.transforms (metres, column vectors, Y up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rig.character import Character
from rig.errors import RigError
from rig.skeleton import Skeleton
from rig.weights.surface import cotangent_laplacian, weld_vertices

__all__ = ["FASTModel", "DEFAULT_CLUSTERS", "triangle_distortion", "skin_weight_matrix"]

DEFAULT_CLUSTERS = 100  # the paper's order of magnitude: enough for the skin, cheap per step


@dataclass(frozen=True, eq=False, kw_only=True)
class FASTModel:
    """One character's FAST data (module docstring), built by `FASTModel.build`, read-only.

    skeleton         the character's Skeleton (B = skeleton.num_joints bones)
    positions        (V, 3) bind positions of all meshes' vertices, concatenated in mesh order
    faces            (F, 3) int64 triangles over `positions` (the distortion measure's)
    weights          (V, B) float64 skin weights, rows summing to 1 (0 for an unweighted one)
    welded           (V,) int64: each vertex's index in the welded mesh the energy lives on
    blend            (V, 4B) csr: the LBS matrix M of the vertices (v = M T)
    quadratic        (4B, 4B) Q = M^T L M on the welded mesh
    covariance       (3 C, 4B) H = K M: cluster k's covariance is H[3k:3k+3] @ T
    cluster          (W,) int64 the rotation cluster of each welded vertex
    bone_mass        (B,) the skin weight of each bone (sum over welded vertices of w_ij times
                     the vertex's spoke weights): scales the bone-rigidity term
    bind_positions   (B, 3) metres: each joint's position at bind time
    bind_rotations   (B, 3, 3) each joint's rotation at bind time (inverse of inverse_bind's)
    """

    skeleton: Skeleton
    positions: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    welded: np.ndarray
    blend: sp.csr_matrix
    quadratic: np.ndarray
    covariance: np.ndarray
    cluster: np.ndarray
    bone_mass: np.ndarray
    bind_positions: np.ndarray
    bind_rotations: np.ndarray

    @property
    def num_clusters(self) -> int:
        return self.covariance.shape[0] // 3

    @classmethod
    def build(
        cls, character: Character, clusters: int = DEFAULT_CLUSTERS, seed: int = 0
    ) -> FASTModel:
        """Precompute the FAST matrices of `character` (its meshes' bind positions, faces and
        skin weights; `clusters` rotation clusters by k-means with `seed`). RigError for a
        character without a skinned triangle mesh or with clusters < 1."""
        sk = character.skeleton
        if clusters < 1:
            raise RigError(f"FAST IK: clusters must be at least 1, got {clusters}")
        meshes = [m for m in character.meshes if len(m.faces) and m.num_vertices]
        if not meshes:
            raise RigError(
                f"FAST IK: character {character.name!r} has no skinned triangle mesh; "
                "use DLS or CCD for a skeleton alone"
            )
        positions, faces, weights = _concatenated(meshes, sk.num_joints)
        wpos, welded, wfaces = weld_vertices(positions, faces)
        wweights = np.zeros((len(wpos), sk.num_joints))
        wweights[welded] = weights
        lap, _, _ = cotangent_laplacian(wpos, wfaces, np.ones(len(wfaces), dtype=bool))
        lap2 = (2.0 * lap).tocsr()
        blend_w = skin_weight_matrix(wpos, wweights)
        quadratic = np.asarray((blend_w.T @ (lap2 @ blend_w)).todense())
        quadratic = 0.5 * (quadratic + quadratic.T)
        label = _clusters(wweights, min(clusters, len(wpos)), seed)
        k_matrix, spoke_mass = _covariance_matrix(wpos, lap, label)
        covariance = np.asarray((k_matrix @ blend_w).todense())
        bind = np.linalg.inv(sk.inverse_bind)
        return cls(
            skeleton=sk,
            positions=positions,
            faces=faces,
            weights=weights,
            welded=welded,
            blend=skin_weight_matrix(positions, weights),
            quadratic=quadratic,
            covariance=covariance,
            cluster=label,
            bone_mass=wweights.T @ spoke_mass,
            bind_positions=bind[:, :3, 3].copy(),
            bind_rotations=bind[:, :3, :3].copy(),
        )

    def skin(self, palette: np.ndarray) -> np.ndarray:
        """Linear blend skinned positions (V, 3) metres of every vertex for a bone palette
        (B, 4, 4) (joint_world @ inverse_bind): v = M T."""
        stacked = np.ascontiguousarray(np.swapaxes(palette[:, :3, :], 1, 2)).reshape(-1, 3)
        return np.asarray(self.blend @ stacked)


def _concatenated(meshes: list, num_bones: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (V, 3), faces (F, 3) int64 and dense normalized weights (V, B) of meshes."""
    positions, faces, weights = [], [], []
    offset = 0
    for mesh in meshes:
        v = mesh.num_vertices
        dense = np.zeros((v, num_bones))
        joints = np.asarray(mesh.joints, dtype=np.int64)
        w = np.asarray(mesh.weights, dtype=np.float64)
        if joints.size and joints.max() >= num_bones:
            raise RigError(f"FAST IK: mesh {mesh.name!r} has influences of unknown joints")
        rows = np.repeat(np.arange(v), joints.shape[1])
        np.add.at(dense, (rows, joints.ravel()), w.ravel())
        total = dense.sum(axis=1, keepdims=True)
        dense = np.where(total > 0, dense / np.where(total > 0, total, 1.0), 0.0)
        positions.append(np.asarray(mesh.positions, dtype=np.float64))
        faces.append(np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3) + offset)
        weights.append(dense)
        offset += v
    return np.concatenate(positions), np.concatenate(faces), np.concatenate(weights)


def skin_weight_matrix(positions: np.ndarray, weights: np.ndarray) -> sp.csr_matrix:
    """The LBS matrix M (V, 4B) csr of bind positions (V, 3) and dense weights (V, B):
    M[i, 4j + a] = w_ij [p_i, 1]_a, so that skinned positions (V, 3) = M @ T."""
    v, b = weights.shape
    rows, bones = np.nonzero(weights)
    w = weights[rows, bones]
    homogeneous = np.hstack([positions, np.ones((v, 1))])  # (V, 4)
    data = (w[:, None] * homogeneous[rows]).ravel()
    cols = (4 * bones[:, None] + np.arange(4)).ravel()
    return sp.csr_matrix((data, (np.repeat(rows, 4), cols)), shape=(v, 4 * b))


def _clusters(weights: np.ndarray, count: int, seed: int, iterations: int = 25) -> np.ndarray:
    """(W,) int64 cluster of each weight vector (W, B): k-means on the weights, as the paper
    clusters vertices by skinning-weight similarity (k-means++ seeds from a generator of
    `seed`, then Lloyd steps until no label changes or `iterations`); empty clusters are
    dropped and the labels renumbered 0..C-1."""
    n = len(weights)
    if count >= n:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    x = np.ascontiguousarray(weights, dtype=np.float64)
    x2 = np.einsum("ij,ij->i", x, x)
    centres = np.empty((count, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    nearest = np.einsum("ij,ij->i", x - centres[0], x - centres[0])
    for k in range(1, count):  # k-means++: the next seed drawn by squared distance
        total = float(nearest.sum())
        pick = int(rng.choice(n, p=nearest / total)) if total > 0 else int(rng.integers(n))
        centres[k] = x[pick]
        nearest = np.minimum(nearest, np.einsum("ij,ij->i", x - centres[k], x - centres[k]))
    label = np.full(n, -1, dtype=np.int64)
    for _ in range(iterations):
        distance = x2[:, None] - 2.0 * (x @ centres.T) + np.einsum("ij,ij->i", centres, centres)
        new = np.argmin(distance, axis=1)
        if np.array_equal(new, label):
            break
        label = new
        sums = np.zeros_like(centres)
        np.add.at(sums, label, x)
        sizes = np.bincount(label, minlength=count)
        filled = sizes > 0
        centres[filled] = sums[filled] / sizes[filled, None]
    _, label = np.unique(label, return_inverse=True)
    return label.astype(np.int64).reshape(-1)


def _covariance_matrix(
    positions: np.ndarray, laplacian: sp.csr_matrix, label: np.ndarray
) -> tuple[sp.csr_matrix, np.ndarray]:
    """K (3 C, W) csr such that cluster k's covariance S_k = K[3k:3k+3] @ V (module
    docstring), and each vertex's total spoke weight (W,) (sum of c_ij over its spokes)."""
    coo = laplacian.tocoo()
    off = coo.row != coo.col
    i, j, c = coo.row[off], coo.col[off], -coo.data[off]  # every spoke, from both ends
    edge = positions[i] - positions[j]  # (E, 3) rest spokes
    k = label[i]
    rows = (3 * k[:, None] + np.arange(3)).ravel()
    value = (c[:, None] * edge).ravel()
    count = 3 * (int(label.max()) + 1)
    w = len(positions)
    k_matrix = sp.csr_matrix(
        (
            np.concatenate([value, -value]),
            (np.concatenate([rows, rows]), np.concatenate([np.repeat(i, 3), np.repeat(j, 3)])),
        ),
        shape=(count, w),
    )
    mass = np.zeros(w)
    np.add.at(mass, i, c)
    return k_matrix, mass


def triangle_distortion(
    rest: np.ndarray, posed: np.ndarray, faces: np.ndarray, mask: np.ndarray | None = None
) -> float:
    """Per-triangle distortion of a deformed mesh, area-weighted mean over the triangles.

    rest, posed (V, 3) metres, faces (F, 3) int; mask optional (F,) bool: the triangles
    counted (default all). A triangle's distortion is |sigma - 1| (Euclidean norm over its two
    singular values sigma of the deformation gradient from the rest triangle, in its plane,
    to the posed one): 0 for a rigid motion, sqrt(2) x the stretch for a uniform stretch.
    Triangles of zero rest area are left out. Unitless."""
    rest = np.asarray(rest, dtype=np.float64)
    posed = np.asarray(posed, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if mask is not None:
        tri = tri[np.asarray(mask, dtype=bool)]
    e1, e2 = rest[tri[:, 1]] - rest[tri[:, 0]], rest[tri[:, 2]] - rest[tri[:, 0]]
    normal = np.cross(e1, e2)
    dbl_area = np.linalg.norm(normal, axis=1)
    keep = dbl_area > 1e-14
    e1, e2, dbl_area, tri = e1[keep], e2[keep], dbl_area[keep], tri[keep]
    if not len(tri):
        return 0.0
    # an orthonormal frame (u, w) of each rest triangle's plane
    u = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    w = np.cross(normal[keep] / dbl_area[:, None], u)
    rest2 = np.empty((len(tri), 2, 2))  # columns: the two edges in (u, w) coordinates
    rest2[:, 0, 0] = np.einsum("ij,ij->i", e1, u)
    rest2[:, 1, 0] = 0.0
    rest2[:, 0, 1] = np.einsum("ij,ij->i", e2, u)
    rest2[:, 1, 1] = np.einsum("ij,ij->i", e2, w)
    posed_edges = np.stack(
        [posed[tri[:, 1]] - posed[tri[:, 0]], posed[tri[:, 2]] - posed[tri[:, 0]]], axis=2
    )  # (F, 3, 2)
    gradient = posed_edges @ np.linalg.inv(rest2)  # (F, 3, 2)
    sigma = np.linalg.svd(gradient, compute_uv=False)  # (F, 2)
    per_triangle = np.linalg.norm(sigma - 1.0, axis=1)
    return float(np.sum(per_triangle * dbl_area) / np.sum(dbl_area))
