"""Small characters built from numbers in the code (no file): meshes the viewer and skinning
tests can reason about exactly."""

from __future__ import annotations

import numpy as np

from rig.character import Character, SkinnedMesh
from rig.skeleton import Skeleton


def cylinder_character(
    segments: int = 32, rings: int = 61, height: float = 1.2, radius: float = 0.12
) -> Character:
    """An upright open cylinder (Y up, base at y=0) on a 3-joint chain at y = 0, h/2, h; the
    vertices blend smoothly between the lower and the middle bone around the middle joint."""
    ys = np.linspace(0.0, height, rings)
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    y, a = np.meshgrid(ys, angles, indexing="ij")
    positions = np.stack([radius * np.cos(a), y, radius * np.sin(a)], -1).reshape(-1, 3)
    normals = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], -1).reshape(-1, 3)
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    v00 = r * segments + s
    v01 = r * segments + (s + 1) % segments
    v10, v11 = v00 + segments, v01 + segments
    faces = np.concatenate(
        [np.stack([v00, v10, v01], -1).reshape(-1, 3), np.stack([v01, v10, v11], -1).reshape(-1, 3)]
    )
    # weight of the middle bone ramps from 0 to 1 over [0.3 h, 0.7 h]
    upper = np.clip((positions[:, 1] - 0.3 * height) / (0.4 * height), 0.0, 1.0)
    mesh = chain_mesh("cylinder", positions, normals, faces, upper)
    return Character("twist cylinder", upright_chain(height), [mesh])


def chain_mesh(
    name: str, positions: np.ndarray, normals: np.ndarray, faces: np.ndarray, upper: np.ndarray
) -> SkinnedMesh:
    """A cylinder's mesh on `upright_chain`: positions and normals (V, 3), faces (F, 3), and
    `upper` (V,) in [0, 1], the middle bone's weight (the base bone has the rest)."""
    joints = np.tile(np.array([0, 1], dtype=np.uint16), (len(upper), 1))
    return SkinnedMesh(
        name,
        positions.astype(np.float32),
        normals.astype(np.float32),
        faces.astype(np.uint32),
        joints,
        np.stack([1.0 - upper, upper], -1).astype(np.float32),
        base_color=np.array([0.7, 0.5, 0.4, 1.0], dtype=np.float32),
    )


def upright_chain(height: float) -> Skeleton:
    """The chain base (y = 0) -> middle (y = h/2) -> tip (y = h) along +Y, at rest, with its
    inverse bind matrices: the skeleton of the cylinders here and in deform_shapes."""
    half = height / 2.0
    inverse_bind = np.tile(np.eye(4), (3, 1, 1))
    inverse_bind[:, 1, 3] = [0.0, -half, -height]
    return Skeleton(
        names=("base", "middle", "tip"),
        parents=np.array([-1, 0, 1]),
        rest_translations=np.array([[0.0, 0.0, 0.0], [0.0, half, 0.0], [0.0, half, 0.0]]),
        rest_rotations=np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)),
        rest_scales=np.ones((3, 3)),
        inverse_bind=inverse_bind,
    )


def closed_tube_character(
    length: float = 2.0, radius: float = 0.2, around: int = 24, along: int = 31
) -> Character:
    """A closed tube (capped cylinder, Y up, y in [0, length]) on a 3-joint chain at y = 0,
    length/2, length, with a linear blend of the lower two bones along y: the smallest closed
    character (the automatic weights tests give it new weights)."""
    positions, faces = tube(radius, length, around, along)
    from rig.formats.gltf import vertex_normals

    upper = np.clip(positions[:, 1] / length, 0.0, 1.0)
    joints = np.tile(np.array([0, 1], dtype=np.uint16), (len(positions), 1))
    weights = np.stack([1.0 - upper, upper], -1).astype(np.float32)
    pos = np.array([[0.0, 0.0, 0.0], [0.0, length / 2, 0.0], [0.0, length, 0.0]])
    skeleton = Skeleton.from_world_positions(["base", "middle", "tip"], [-1, 0, 1], pos)
    mesh = SkinnedMesh(
        "tube",
        positions.astype(np.float32),
        vertex_normals(positions, faces),
        faces.astype(np.uint32),
        joints,
        weights,
    )
    return Character("closed tube", skeleton, [mesh])


def tube(
    radius: float = 0.2, length: float = 2.0, around: int = 32, along: int = 41
) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder (the tube of the weights tests and of `closed_tube_character`) along +Y, y in [0, length]: `along` rings of `around` vertices and a
    centre vertex per cap. Returns (vertices (V, 3), faces (F, 3))."""
    theta = np.linspace(0, 2 * np.pi, around, endpoint=False)
    yy, tt = np.meshgrid(np.linspace(0, length, along), theta, indexing="ij")
    side = np.stack([radius * np.cos(tt), yy, radius * np.sin(tt)], axis=-1).reshape(-1, 3)
    vertices = np.concatenate([side, [[0, 0, 0], [0, length, 0]]])
    idx = np.arange(along * around).reshape(along, around)
    a, b = idx[:-1].ravel(), idx[1:].ravel()
    a1, b1 = np.roll(idx[:-1], -1, axis=1).ravel(), np.roll(idx[1:], -1, axis=1).ravel()
    bottom, top = len(side), len(side) + 1
    faces = np.concatenate(
        [
            np.stack([a, b1, a1], 1),
            np.stack([a, b, b1], 1),
            np.stack([np.full(around, bottom), idx[0], np.roll(idx[0], -1)], 1),
            np.stack([np.full(around, top), np.roll(idx[-1], -1), idx[-1]], 1),
        ]
    )
    return vertices, faces
