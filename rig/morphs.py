"""Morph targets (blend shapes) on the CPU: a mesh's bind-pose data with weighted deltas added,
before skinning, as glTF 2.0 specifies (section 3.7.2.2):

    position = base + sum_m w_m * position_delta_m                       (V, 3) metres
    normal   = normalize(base_normal + sum_m w_m * normal_delta_m)       (V, 3) unit

Weights are any real numbers (glTF does not clamp them). Targets whose weight is 0 cost
nothing. The GPU twin is `rig.view.morph_pass` (tested against `morph_vertices`).

    morph_vertices(mesh, weights (M,)) -> (positions (V, 3), normals (V, 3)) float32
    add_weighted_deltas(base (V, 3), deltas (M, V, 3), weights (M,), out (V, 3)) -> out
    mesh_morph_weights(mesh, animation or None, times) -> (T, M) or (M,) float64
    character_morph_weights(character, animation or None, times) -> (T, N) or (N,) float64
    mesh_columns(names (N,), mesh) -> (M,) int: where each of the mesh's targets is in `names`

A character's weights (N,) follow `Character.morph_names()` (every mesh's target names
without repeats): meshes sharing a target name share its weight.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from rig.errors import RigError

if TYPE_CHECKING:  # types only: rig.character imports this module (Character.bounds)
    from rig.animation import Animation
    from rig.character import Character, SkinnedMesh


def add_weighted_deltas(
    base: np.ndarray, deltas: np.ndarray, weights: np.ndarray, out: np.ndarray
) -> np.ndarray:
    """out (V, 3) = base (V, 3) + sum_m weights[m] * deltas[m] (deltas (M, V, 3), weights (M,)),
    in `out`'s dtype; `out` may be `base` itself. Only the targets with a non-zero weight are
    read. Returns `out`."""
    if out is not base:
        np.copyto(out, base)
    for m in np.flatnonzero(weights):
        out += deltas[m] * out.dtype.type(weights[m])
    return out


def _checked_weights(mesh: SkinnedMesh, weights: np.ndarray | Sequence[float]) -> np.ndarray:
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != mesh.num_morphs or not np.all(np.isfinite(w)):
        raise RigError(
            f"mesh {mesh.name!r}: {len(w)} morph weights given for its {mesh.num_morphs} "
            "morph targets (finite numbers, one per target)"
        )
    return w


def morph_vertices(
    mesh: SkinnedMesh, weights: np.ndarray | Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's bind-pose (positions (V, 3), unit normals (V, 3)) float32 with its morph
    targets applied at `weights` (M,) (None: its default weights). A mesh without morph
    targets gives its own arrays back (read them, do not change them)."""
    if mesh.morph_positions is None:
        return mesh.positions, mesh.normals
    w = _checked_weights(mesh, mesh.morph_default_weights if weights is None else weights)
    positions = add_weighted_deltas(
        mesh.positions, mesh.morph_positions, w, np.empty_like(mesh.positions, np.float32)
    )
    if mesh.morph_normals is None:
        return positions, mesh.normals
    normals = add_weighted_deltas(
        mesh.normals, mesh.morph_normals, w, np.empty_like(mesh.normals, np.float32)
    )
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-20, normals / np.where(length > 1e-20, length, 1.0), normals)
    return positions, normals.astype(np.float32)


def mesh_morph_weights(
    mesh: SkinnedMesh,
    animation: Animation | None,
    times: np.ndarray | Sequence[float] | float,
) -> np.ndarray:
    """The mesh's morph weights (T, M) float64 at `times` (T,) seconds of `animation` (a
    scalar time gives (M,)): its weights channels by target name, the mesh's default weights
    for targets the clip does not drive (and for every target when `animation` is None)."""
    if animation is None:
        scalar = np.ndim(times) == 0
        count = 1 if scalar else len(np.asarray(times).reshape(-1))
        base = np.asarray(mesh.morph_default_weights, dtype=np.float64)
        return base.copy() if scalar else np.repeat(base[None], count, axis=0)
    return animation.sample_morph_weights(mesh.morph_names, mesh.morph_default_weights, times)


def character_morph_defaults(character: Character) -> np.ndarray:
    """(N,) float64 default weights of `character.morph_names()`: each target's from the first
    mesh that has it."""
    out: dict[str, float] = {}
    for mesh in character.meshes:
        for name, w in zip(mesh.morph_names, mesh.morph_default_weights, strict=True):
            out.setdefault(name, float(w))
    return np.array(list(out.values()), dtype=np.float64)


def character_morph_weights(
    character: Character,
    animation: Animation | None,
    times: np.ndarray | Sequence[float] | float,
) -> np.ndarray:
    """Weights (T, N) float64 of `character.morph_names()` at `times` (T,) seconds of
    `animation` (a scalar time gives (N,)); default weights where it drives none."""
    names = character.morph_names()
    defaults = character_morph_defaults(character)
    if animation is None:
        if np.ndim(times) == 0:
            return defaults
        return np.repeat(defaults[None], len(np.asarray(times).reshape(-1)), axis=0)
    return animation.sample_morph_weights(names, defaults, times)


def mesh_columns(names: Sequence[str], mesh: SkinnedMesh) -> np.ndarray:
    """(M,) int64: the index in `names` (N,) of each of `mesh`'s morph targets (RigError
    naming the first one missing)."""
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in mesh.morph_names if n not in index]
    if missing:
        raise RigError(f"mesh {mesh.name!r}: no weight given for its morph target {missing[0]!r}")
    return np.array([index[n] for n in mesh.morph_names], dtype=np.int64)
