"""The bone heat solve: the heat each vertex gets from its nearest visible bone, one sparse
factorization with every bone as a right-hand side, the fallbacks per component, and the
per-joint weights reduced to the largest `max_influences` and normalised (see `rig.weights`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ParamSpec, TypeVar

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.sparse.linalg import splu

from rig.errors import RigError
from rig.progress import Progress
from rig.weights.bones import bone_distances, resolve_bones
from rig.weights.surface import (
    as_triangles,
    cotangent_laplacian,
    non_manifold_vertices,
    triangle_geometry,
    weld_vertices,
)
from rig.weights.visibility import TIE, Volume, clip_inside, inside_volume, visible_nearest

log = logging.getLogger("rig.weights")

_CANDIDATES = 4  # nearest bones tested for visibility per vertex

_P = ParamSpec("_P")
_R = TypeVar("_R")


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
    share = visible & (np.sqrt(big) <= np.sqrt(best)[:, None] * (1.0 + TIE))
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


def top_influences(
    per_joint: np.ndarray, k: int, min_weight: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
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


@dataclass(frozen=True)
class _Surface:
    """The (welded) mesh's operators for the solve, V vertices.

    used          (V,) bool: vertices of some triangle
    comp          (V,) int: connected component of each vertex; n_comp components
    laplacian     (V, V) csr cotangent Laplacian (regularised on the components that need it)
    areas         (V,) lumped vertex areas
    """

    used: np.ndarray
    comp: np.ndarray
    n_comp: int
    laplacian: sp.csr_matrix
    areas: np.ndarray


@dataclass(frozen=True)
class _Sources:
    """Where the heat comes from, per vertex over its m nearest bones (B bones in all).

    d2       (V, B) squared distances to every bone segment
    order    (V, m) the candidate bones, nearest first
    visible  (V, m) bool: candidate seen from the vertex through the inside of the mesh
    heat     (V,) H_ii = c / d_i^2 of the nearest visible bone (0 if none)
    share    (V, m) bool: the candidates sharing the vertex's heat (the nearest and its ties)
    """

    d2: np.ndarray
    order: np.ndarray
    visible: np.ndarray
    heat: np.ndarray
    share: np.ndarray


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
    """Bone heat weights with the details (notes on fallbacks, timings); see `rig.weights`.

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
    faces = as_triangles(faces, v)
    segments, owners, num_joints, leaves = resolve_bones(
        bones, joint_positions, bone_joints, leaf_fraction, deforming
    )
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
        vertices, welded_of, faces = weld_vertices(vertices, faces)
        result.welded = v - len(vertices)
    weld_seconds = time.perf_counter() - t0

    with Progress("automatic weights", total=3, enabled=progress) as bar:
        bar.update(description="laplacian")
        t0 = time.perf_counter() - weld_seconds  # the welding counts as laplacian time
        surface = _surface(vertices, faces, result.fallbacks)
        result.num_components = surface.n_comp
        timings["laplacian"] = time.perf_counter() - t0
        bar.advance()

        bar.update(description="visibility")
        t0 = time.perf_counter()
        volume = inside_volume(
            vertices, faces, voxel_resolution, extra_points=segments.reshape(-1, 3)
        )
        if np.any(leaves):
            # a leaf joint's guessed segment (along its parent bone) may poke out of the
            # mesh (feet, flat hands): cut it where it leaves the inside
            segments = segments.copy()
            segments[leaves] = clip_inside(volume, segments[leaves])
        sources = _sources(vertices, segments, volume, surface, heat_constant, result.fallbacks)
        timings["visibility"] = time.perf_counter() - t0
        bar.advance()

        bar.update(description="solve")
        t0 = time.perf_counter()
        per_bone = _solve(surface, sources, len(segments), result)
        per_joint = _per_joint(per_bone, owners, num_joints, sources.d2)
        result.joints, result.weights = top_influences(per_joint, int(max_influences), min_weight)
        if welded_of is not None:
            result.joints = result.joints[welded_of]
            result.weights = result.weights[welded_of]
        timings["solve"] = time.perf_counter() - t0
        bar.advance()

    for c, kind in sorted(result.fallbacks.items()):
        size = int(np.sum(surface.comp == c))
        result.notes.append(f"component {c} ({size} vertices): {kind}")
    for note in result.notes:
        log.info("bone heat weights: %s", note)
    timings["total"] = time.perf_counter() - t_start
    return result


def _surface(vertices: np.ndarray, faces: np.ndarray, fallbacks: dict[int, str]) -> _Surface:
    """Components and the Laplacian of the mesh; the components with degenerate triangles or
    non-manifold edges get a regularised Laplacian (noted in `fallbacks`)."""
    v = len(vertices)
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
    _, _, degenerate = triangle_geometry(vertices, faces)
    bad_vertex = non_manifold_vertices(faces, v)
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
            fallbacks[int(c)] = "regularised Laplacian"
    return _Surface(used, comp, int(n_comp), lap, areas)


def _sources(
    vertices: np.ndarray,
    segments: np.ndarray,
    volume: Volume,
    surface: _Surface,
    heat_constant: float,
    fallbacks: dict[int, str],
) -> _Sources:
    """Distances, the nearest visible bones and their heat; a component in which no vertex
    sees a bone takes the nearest bones regardless (noted in `fallbacks`)."""
    v, nb = len(vertices), len(segments)
    comp, used = surface.comp, surface.used
    d2 = bone_distances(vertices, segments)
    m = min(_CANDIDATES, nb)
    order = np.argpartition(d2, m - 1, axis=1)[:, :m] if m < nb else np.tile(np.arange(nb), (v, 1))
    order = np.take_along_axis(order, np.argsort(np.take_along_axis(d2, order, 1), 1), 1)
    visible = visible_nearest(volume, vertices, segments, d2, order)
    extent = float(np.max(np.ptp(vertices, axis=0))) if v > 1 else 1.0
    min_d2 = (1e-6 * max(extent, 1e-12)) ** 2
    heat, share, seen = _heat(d2, order, visible, heat_constant, min_d2)
    blind = np.zeros(surface.n_comp, dtype=bool)
    has_seen = np.zeros(surface.n_comp, dtype=bool)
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
            fallbacks.setdefault(int(c), "visibility ignored")
    return _Sources(d2, order, visible, heat, share)


def _solve(surface: _Surface, sources: _Sources, nb: int, result: BoneHeatResult) -> np.ndarray:
    """Per-bone heat weights (V, B) clamped to [0, 1]: one factorization for all components
    with heat, then one per component if that fails, then inverse distance for the vertices
    still unsolved (noted in `result`)."""
    used, comp, areas, lap = surface.used, surface.comp, surface.areas, surface.laplacian
    order, visible, d2 = sources.order, sources.visible, sources.d2
    v, m = order.shape
    share_w = sources.share / np.maximum(sources.share.sum(axis=1, keepdims=True), 1)
    p = np.zeros((v, nb))
    np.add.at(p, (np.repeat(np.arange(v), m), order.ravel()), share_w.ravel())
    ah = areas * sources.heat
    per_bone = np.zeros((v, nb))
    solved = np.zeros(v, dtype=bool)
    active = used & (ah > 0)
    act_comp = np.zeros(surface.n_comp, dtype=bool)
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
    return per_bone


def _per_joint(
    per_bone: np.ndarray, owners: np.ndarray, num_joints: int, d2: np.ndarray
) -> np.ndarray:
    """(V, J) weights per joint: the sum of its bones' (V, B) (a joint with several children
    owns several segments); a vertex whose heat all clamped away gets its nearest bone."""
    v, nb = per_bone.shape
    per_joint = np.zeros((v, num_joints))
    for b in range(nb):
        per_joint[:, owners[b]] += per_bone[:, b]
    empty = per_joint.sum(axis=1) <= 0
    if np.any(empty):
        nearest = owners[np.argmin(d2[empty], axis=1)]
        per_joint[np.flatnonzero(empty), nearest] = 1.0
    return per_joint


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


def _arguments_of(solve: Callable[_P, object]) -> Callable[[Callable[..., _R]], Callable[_P, _R]]:
    """Give the decorated wrapper the parameters of `solve` for type checkers: one parameter
    list (names, types, defaults) for both."""

    def typed(wrapper: Callable[..., _R]) -> Callable[_P, _R]:
        return wrapper

    return typed


@_arguments_of(bone_heat)
def bone_heat_weights(*args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
    """Automatic skinning weights (Baran and Popovic 2007) -> (joints (V, k) uint16, weights
    (V, k) float32), influences sorted by decreasing weight. Arguments as `bone_heat`; the
    fallbacks used, if any, are logged (logger "rig.weights")."""
    result = bone_heat(*args, **kwargs)
    return result.joints, result.weights
