"""glTF morph targets written by `save_gltf` (rig.formats.gltf.write): each primitive's
targets over the character's target names, and an animation's weights channel.

glTF gives every primitive of a mesh the same targets, and `save_gltf` writes the meshes as
the primitives of one glTF mesh: so each primitive gets one target per name of
`Character.morph_names()` (zeros, an accessor without a bufferView, for names it lacks), and
an animation's `MorphChannel`s become the mesh node's one `weights` channel.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rig.animation import Animation
from rig.character import Character, SkinnedMesh

if TYPE_CHECKING:
    from rig.formats.gltf.write import _BinWriter

__all__ = ["morph_keys", "write_targets"]


def write_targets(
    w: _BinWriter, mesh: SkinnedMesh, names: tuple[str, ...], tangents: bool
) -> list[dict[str, int]]:
    """The primitive's morph targets, one per name of `names` (the character's): its own
    deltas for the names it has, zeros for the others (POSITION always, NORMAL and TANGENT
    where it has those deltas; TANGENT only when the primitive writes tangents)."""
    v = mesh.num_vertices
    own = {n: m for m, n in enumerate(mesh.morph_names)}
    targets = []
    for name in names:
        m = own.get(name)
        if m is None or mesh.morph_positions is None:
            targets.append({"POSITION": w.zeros(v, "VEC3")})
            continue
        vertex_data = 34962  # ARRAY_BUFFER: vertex attributes
        target = {"POSITION": w.accessor(mesh.morph_positions[m], "VEC3", 5126, vertex_data, True)}
        if mesh.morph_normals is not None:
            target["NORMAL"] = w.accessor(mesh.morph_normals[m], "VEC3", 5126, vertex_data)
        if tangents and mesh.morph_tangents is not None:
            target["TANGENT"] = w.accessor(mesh.morph_tangents[m], "VEC3", 5126, vertex_data)
        targets.append(target)
    return targets


def morph_keys(character: Character, anim: Animation) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(times (N,), weights (N, M) or (N, 3, M), interpolation) of the one glTF weights
    channel of `anim` over all M of `character.morph_names()` (None: it drives none of them).
    Channels covering every target with one key array are written as they are; otherwise the
    clip is sampled at the union of their key times (STEP when all are STEP, else LINEAR:
    exact for LINEAR and STEP keys)."""
    names = character.morph_names()
    used = [ch for ch in anim.morph_channels if set(ch.targets) & set(names)]
    if not names or not used:
        return None
    from rig.morphs import character_morph_defaults

    defaults = character_morph_defaults(character)
    first = used[0]
    same_keys = all(
        ch.interpolation == first.interpolation and np.array_equal(ch.times, first.times)
        for ch in used
    )
    if same_keys and set(names) <= set(anim.morph_targets()):
        column = {n: i for i, n in enumerate(names)}
        cubic = first.interpolation == "CUBICSPLINE"
        out = np.zeros(
            (len(first.times), 3, len(names)) if cubic else (len(first.times), len(names))
        )
        for ch in used:
            for c, target in enumerate(ch.targets):
                if target in column:
                    out[..., column[target]] = ch.values[..., c]
        return first.times, out, first.interpolation
    times = np.unique(np.concatenate([ch.times for ch in used]))
    interpolation = "STEP" if all(ch.interpolation == "STEP" for ch in used) else "LINEAR"
    return times, anim.sample_morph_weights(names, defaults, times), interpolation
