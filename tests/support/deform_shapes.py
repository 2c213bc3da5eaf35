"""A closed (capped) cylinder on two bones, twisted or bent at its middle joint: the shapes the
deformer tests and bench/bench_deform.py measure (rig.deform.measures)."""

from __future__ import annotations

import numpy as np

from rig.character import Character
from rig.skeleton import forward_kinematics, skinning_palette
from rig.transforms import quat_from_axis_angle, quat_mul
from tests.support.characters import chain_mesh, upright_chain


def capped_cylinder(
    segments: int = 48, rings: int = 81, height: float = 1.2, radius: float = 0.12
) -> Character:
    """An upright closed cylinder (Y up, base at y = 0, outward winding) on the chain
    base (y = 0) -> middle (y = h/2) -> tip (y = h); the middle bone's weight ramps smoothly
    from 0 to 1 over [0.3 h, 0.7 h] (smoothstep), the caps are rigid. The ring at y = h/2
    (ring (rings - 1) / 2, rings odd) is the middle cross-section."""
    ys = np.linspace(0.0, height, rings)
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    y, a = np.meshgrid(ys, angles, indexing="ij")
    side = np.stack([radius * np.cos(a), y, -radius * np.sin(a)], -1).reshape(-1, 3)
    side_normals = np.stack([np.cos(a), np.zeros_like(a), -np.sin(a)], -1).reshape(-1, 3)
    positions = np.concatenate([side, [[0.0, 0.0, 0.0], [0.0, height, 0.0]]])
    normals = np.concatenate([side_normals, [[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]]])
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    v00 = r * segments + s
    v01 = r * segments + (s + 1) % segments
    v10, v11 = v00 + segments, v01 + segments
    bottom, top = len(side), len(side) + 1
    ring0 = np.arange(segments)
    ring1 = (rings - 1) * segments + np.arange(segments)
    faces = np.concatenate(
        [
            np.stack([v00, v01, v10], -1).reshape(-1, 3),
            np.stack([v01, v11, v10], -1).reshape(-1, 3),
            np.stack([np.full(segments, bottom), np.roll(ring0, -1), ring0], -1),
            np.stack([np.full(segments, top), ring1, np.roll(ring1, -1)], -1),
        ]
    )
    t = np.clip((positions[:, 1] - 0.3 * height) / (0.4 * height), 0.0, 1.0)
    upper = t * t * (3.0 - 2.0 * t)
    mesh = chain_mesh("capped cylinder", positions, normals, faces, upper)
    return Character("capped cylinder", upright_chain(height), [mesh])


def middle_joint_pose(character: Character, axis, degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """The cylinder with its middle joint turned `degrees` about `axis` (3,) (Y: a twist, X: a
    bend) -> (joint_world (3, 4, 4), palette (3, 4, 4)) float64."""
    sk = character.skeleton
    rotations = np.array(sk.rest_rotations, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    rotations[1] = quat_from_axis_angle(axis / np.linalg.norm(axis), np.radians(degrees))
    world = forward_kinematics(sk, rotations)
    return world, skinning_palette(world, sk.inverse_bind)


def middle_ring(character: Character) -> np.ndarray:
    """The vertex indices (segments,) of the cylinder's middle cross-section, in order."""
    mesh = character.meshes[0]
    height = float(mesh.positions[:, 1].max())
    return np.flatnonzero(np.isclose(mesh.positions[:-2, 1], height / 2.0, atol=1e-6))


JOINT_SITES = {"elbow": "l_forearm", "knee": "l_shin", "shoulder": "l_upper_arm"}
"""The default character's joints the deformer measures bend (the joint that turns the limb
below it)."""


def bend_axis(character: Character, joint: int) -> np.ndarray:
    """A unit axis (3,) orthogonal to the bone that starts at `joint` (towards its first child),
    in the rest pose's model axes: what a 'bend' of that joint turns about."""
    sk = character.skeleton
    heads = forward_kinematics(sk, sk.rest_rotations)[:, :3, 3]
    child = int(np.flatnonzero(np.asarray(sk.parents) == joint)[0])
    bone = heads[child] - heads[joint]
    axis = np.cross(bone, [0.0, 0.0, 1.0])
    if np.linalg.norm(axis) < 1e-6 * np.linalg.norm(bone):
        axis = np.cross(bone, [1.0, 0.0, 0.0])
    return axis / np.linalg.norm(axis)


def joint_bend(
    character: Character, joint: int, degrees: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The character with `joint` bent `degrees` about `bend_axis` (every other joint at rest;
    the rest rotations are the identity, so the axis is the same in the joint's frame) ->
    (rest joint_world, posed joint_world, palette (J, 4, 4)) float64."""
    sk = character.skeleton
    rotations = np.array(sk.rest_rotations, dtype=np.float64)
    turn = quat_from_axis_angle(bend_axis(character, joint), np.radians(degrees))
    rotations[joint] = quat_mul(rotations[joint], turn)
    rest = forward_kinematics(sk, sk.rest_rotations)
    world = forward_kinematics(sk, rotations)
    return rest, world, skinning_palette(world, sk.inverse_bind)


def joint_bend_measures(
    character: Character, joint: int, rest_positions: np.ndarray, posed_positions: np.ndarray,
    rest_world: np.ndarray, posed_world: np.ndarray,
) -> tuple[float, float]:  # fmt: skip
    """(volume change, bulge) at `joint` of the one-mesh character's closed surface bent there
    (rig.deform.measures.joint_measures), with the local scale r = the median distance from
    the joint to its crease (the vertices weighted 0.3 to 0.7 to the joint, over 0.3 to its parent), the region = the
    vertices within 3 r of the joint weighted only to the bones there, the reference volume = a limb section of radius r and
    length 6 r (pi r^2 6 r), the bones = parent -> joint -> first child."""
    from rig.deform.measures import joint_measures

    sk = character.skeleton
    mesh = character.meshes[0]
    weights = np.asarray(mesh.weights, dtype=np.float64)
    weights = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    parent = int(sk.parents[joint])
    on_joint, on_parent = (
        np.where(np.asarray(mesh.joints) == i, weights, 0.0).sum(axis=1) for i in (joint, parent)
    )
    head = rest_world[joint, :3, 3]
    distance = np.linalg.norm(np.asarray(rest_positions, np.float64) - head, axis=1)
    crease = (on_joint > 0.3) & (on_joint < 0.7) & (on_parent > 0.3)
    r = float(np.median(distance[crease]))
    child = int(np.flatnonzero(np.asarray(sk.parents) == joint)[0])
    chain = [parent, joint, child]
    on_chain = np.where(np.isin(np.asarray(mesh.joints), chain), weights, 0.0).sum(axis=1)
    region = (distance < 3.0 * r) & (on_chain > 0.99)  # the limb, not the body beside it

    def bones(world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        heads = world[chain, :3, 3]
        return heads[:-1], heads[1:]

    return joint_measures(
        np.asarray(rest_positions, np.float64), np.asarray(posed_positions, np.float64),
        mesh.faces, region, bones(rest_world), bones(posed_world), r, np.pi * r * r * 6.0 * r,
    )  # fmt: skip
