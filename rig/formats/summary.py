"""A JSON-ready summary of a character or motion file (what `rig info` prints)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rig.animation import Animation
from rig.character import Character


def _bounds(lo: np.ndarray, hi: np.ndarray) -> dict:
    return {
        "min": [round(float(v), 6) for v in lo],
        "max": [round(float(v), 6) for v in hi],
        "size": [round(float(v), 6) for v in hi - lo],
        "diagonal": round(float(np.linalg.norm(hi - lo)), 6),
    }


def _animation(a: Animation) -> dict:
    paths = {
        p: sum(ch.path == p for ch in a.channels) for p in ("translation", "rotation", "scale")
    }
    return {
        "name": a.name,
        "start": round(a.start, 6),
        "duration": round(a.duration, 6),
        "channels": len(a.channels),
        "channels_by_path": paths,
        "joints": len(a.joint_names()),
        "keys": int(sum(len(ch.times) for ch in a.channels)),
        "interpolation": sorted({ch.interpolation for ch in a.channels}),
        "weights_channels": [
            {
                "targets": list(ch.targets),
                "keys": len(ch.times),
                "interpolation": ch.interpolation,
                "start": round(ch.start, 6),
                "end": round(ch.end, 6),
            }
            for ch in a.morph_channels
        ],
    }


def summarize_character(c: Character, fps: float | None = None) -> dict:
    """Joints, meshes (vertices, triangles, influences per vertex), animations, bounds."""
    sk = c.skeleton
    meshes = []
    counts = []
    for m in c.meshes:
        n = (m.weights > 0).sum(axis=1)
        counts.append(n)
        meshes.append(
            {
                "name": m.name,
                "vertices": m.num_vertices,
                "triangles": len(m.faces),
                "influence_slots": int(m.joints.shape[1]),
                "influences_max": int(n.max(initial=0)),
                "influences_mean": round(float(n.mean()) if len(n) else 0.0, 3),
                "uvs": m.uvs is not None,
                "vertex_colors": m.colors is not None,
                "texture": None
                if m.base_color_texture is None
                else list(m.base_color_texture.shape[:2]),
                "base_color": [round(float(v), 4) for v in m.base_color],
                "morph_targets": list(m.morph_names),
                "morph_default_weights": [round(float(w), 6) for w in m.morph_default_weights],
                "morph_attributes": [
                    key
                    for key, deltas in (
                        ("POSITION", m.morph_positions),
                        ("NORMAL", m.morph_normals),
                        ("TANGENT", m.morph_tangents),
                    )
                    if deltas is not None
                ],
            }
        )
    allc = np.concatenate(counts) if counts else np.zeros(0)
    world = np.linalg.inv(sk.inverse_bind)[:, :3, 3]
    if c.meshes:
        lo, hi = c.bounds()
    else:  # a skeleton-only file: its rest joints
        from rig.skeleton import rest_world

        pts = rest_world(sk)[:, :3, 3]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
    depth = np.zeros(sk.num_joints, dtype=int)
    for j, p in enumerate(sk.parents):
        if p >= 0:
            depth[j] = depth[p] + 1
    out = {
        "file": str(c.source) if c.source else c.name,
        "name": c.name,
        "joints": sk.num_joints,
        "roots": [sk.names[j] for j in np.flatnonzero(sk.parents < 0)],
        "depth": int(depth.max(initial=0)) + 1,
        "joint_names": list(sk.names),
        "joint_bind_positions": [[round(float(v), 6) for v in p] for p in world],
        "meshes": meshes,
        "vertices": c.num_vertices,
        "triangles": int(sum(len(m.faces) for m in c.meshes)),
        "influences_max": int(allc.max(initial=0)),
        "influences_mean": round(float(allc.mean()), 3) if len(allc) else 0.0,
        "animations": [_animation(a) for a in c.animations],
        "bounds": _bounds(lo, hi),
    }
    if fps is not None:
        out["fps"] = round(fps, 6)
        if c.animations:
            out["frames"] = len(c.animations[0].frame_times(fps))
    return out


def summarize(path: str | Path) -> dict:
    """Summary of a character (.glb/.gltf, 'default'), a motion (.bvh) or a plain mesh."""
    from rig.formats import load_character
    from rig.formats.bvh import load_bvh
    from rig.formats.mesh import MESH_SUFFIXES, read_mesh

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        sk, anim, fps = load_bvh(p)
        out = summarize_character(Character(p.stem, sk, [], [anim], p), fps)
        out["kind"] = "motion"
        return out
    if suffix in MESH_SUFFIXES:
        positions, faces = read_mesh(p)
        return {
            "file": str(p),
            "kind": "mesh",
            "name": p.stem,
            "joints": 0,
            "vertices": len(positions),
            "triangles": len(faces),
            "meshes": [],
            "animations": [],
            "bounds": _bounds(positions.min(axis=0), positions.max(axis=0)),
        }
    out = summarize_character(load_character(path))
    out["kind"] = "character" if out["meshes"] else "skeleton"
    return out
