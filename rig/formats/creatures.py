"""Procedural characters of the shapes of the simulated armature's assemblies
(firmware/sim/assemblies/): a quadruped, a snake, an arm with a two-finger gripper and a tree
three forks deep (CC0: generated here). Each is a skeleton (joint positions in metres, Y up,
facing +Z, left = +X) plus a mesh of capped tubes around its bones, rigged by our own bone
heat weights (`rig.formats.mesh.rig_mesh`). `rig view --mock --assembly NAME` shows the one of
its assembly; the tests drive them with the assemblies.

The proportions and bone counts are the character's own, not the device's (a quadruped with
two spine bones where the device has one spine module; a gripper whose fingers have three
bones for the device's two modules), so they exercise the automatic correspondence, not a copy
of the assembly. Naming schemes differ on purpose (Blender `.L/.R` suffixes on the
quadruped, Mixamo on the arm); the correspondence does not need them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rig.character import Character
from rig.errors import RigError
from rig.skeleton import Skeleton, forward_kinematics

__all__ = [
    "CREATURES",
    "arm_joints",
    "creature_character",
    "creature_skeleton",
    "quadruped_joints",
    "snake_joints",
    "tree_joints",
    "tube_mesh",
]

Joint = tuple[str, str | None, tuple[float, float, float]]  # name, parent, position (m)


def quadruped_joints() -> list[Joint]:
    """A dog-sized quadruped (shoulder height ~0.55 m), Blender `.L/.R` names."""
    out: list[Joint] = [
        ("hips", None, (0.0, 0.58, -0.30)),
        ("spine", "hips", (0.0, 0.60, -0.12)),
        ("spine.001", "spine", (0.0, 0.61, 0.08)),
        ("chest", "spine.001", (0.0, 0.60, 0.28)),
        ("neck", "chest", (0.0, 0.68, 0.40)),
        ("head", "neck", (0.0, 0.78, 0.50)),
        ("head_end", "head", (0.0, 0.80, 0.66)),
    ]
    for side, x in (("L", 0.11), ("R", -0.11)):
        out += [
            (f"upper_arm.{side}", "chest", (x, 0.52, 0.30)),
            (f"forearm.{side}", f"upper_arm.{side}", (x, 0.30, 0.32)),
            (f"hand.{side}", f"forearm.{side}", (x, 0.07, 0.31)),
            (f"fingers.{side}", f"hand.{side}", (x, 0.0, 0.36)),
            (f"thigh.{side}", "hips", (x, 0.52, -0.32)),
            (f"shin.{side}", f"thigh.{side}", (x, 0.30, -0.30)),
            (f"foot.{side}", f"shin.{side}", (x, 0.08, -0.34)),
            (f"toe.{side}", f"foot.{side}", (x, 0.0, -0.29)),
        ]
    parent = "hips"
    for k in range(5):
        name = f"tail.{k + 1:03d}"
        out.append((name, parent, (0.0, 0.60 + 0.02 * k, -0.42 - 0.09 * k)))
        parent = name
    return out


SNAKE_BONES = 12


def snake_joints() -> list[Joint]:
    """A 1.6 m snake lying along -Z from its head, one bone per device segment and a tip."""
    out: list[Joint] = [("head", None, (0.0, 0.04, 0.0))]
    parent = "head"
    for k in range(SNAKE_BONES + 1):
        name = f"body_{k + 1:02d}" if k < SNAKE_BONES else "tail_tip"
        out.append((name, parent, (0.0, 0.04, -0.08 - 0.12 * k)))
        parent = name
    return out


def arm_joints() -> list[Joint]:
    """An upright robot-like arm with a two-finger gripper, Mixamo names (the fingers in
    Mixamo's thumb/index naming)."""
    p = "mixamorig:"
    out: list[Joint] = [
        (f"{p}RightShoulder", None, (0.0, 0.05, 0.0)),
        (f"{p}RightArm", f"{p}RightShoulder", (0.0, 0.10, 0.0)),
        (f"{p}RightForeArm", f"{p}RightArm", (0.0, 0.55, 0.0)),
        (f"{p}RightHand", f"{p}RightForeArm", (0.0, 0.95, 0.0)),
    ]
    for finger, x in (("Thumb", 0.05), ("Index", -0.05)):
        parent = f"{p}RightHand"
        for k, y in enumerate((1.03, 1.13, 1.21)):
            name = f"{p}RightHand{finger}{k + 1}"
            out.append((name, parent, (x, y, 0.0)))
            parent = name
    return out


def tree_joints() -> list[Joint]:
    """A tree three forks deep on two roots (the `tree` assembly's shape)."""
    out: list[Joint] = [("base", None, (0.0, 0.5, 0.0))]
    for side, x in (("l", 0.1), ("r", -0.1)):
        out += [
            (f"{side}_root_a", "base", (x, 0.45, 0.0)),
            (f"{side}_root_b", f"{side}_root_a", (x, 0.22, 0.0)),
            (f"{side}_root_c", f"{side}_root_b", (x, 0.04, 0.0)),
            (f"{side}_root_tip", f"{side}_root_c", (x, 0.0, 0.05)),
        ]
    out.append(("trunk", "base", (0.0, 0.6, 0.0)))
    parent = "trunk"
    y = 0.9
    widths = (0.5, 0.4)
    for level, half in enumerate(widths):
        fork = f"fork_{level + 1}"
        out.append((fork, parent, (0.0, y, 0.0)))
        for side, sx in (("l", 1.0), ("r", -1.0)):
            prev = fork
            for k in range(3):
                name = f"{side}_branch_{level + 1}_{k}"
                out.append((name, prev, (sx * (0.08 + half * k / 2.0), y + 0.04, 0.0)))
                prev = name
            out.append(
                (f"{side}_branch_{level + 1}_tip", prev, (sx * (0.12 + half), y + 0.05, 0.0))
            )
        stem = f"stem_{level + 2}"
        out.append((stem, fork, (0.0, y + 0.1, 0.0)))
        parent = stem
        y += 0.35
    out.append(("fork_3", parent, (0.0, y, 0.0)))
    for name, d in (("crown", (0.0, 1.0)), ("l_twig", (1.0, 0.0)), ("r_twig", (-1.0, 0.0))):
        prev = "fork_3"
        for k in range(2):
            j = f"{name}_{k}"
            out.append((j, prev, (d[0] * (0.06 + 0.15 * k), y + 0.04 + d[1] * 0.18 * k, 0.0)))
            prev = j
        out.append((f"{name}_tip", prev, (d[0] * 0.32, y + 0.04 + d[1] * 0.3, 0.0)))
    return out


CREATURES: dict[str, Callable[[], list[Joint]]] = {
    "quadruped": quadruped_joints,
    "snake": snake_joints,
    "arm": arm_joints,
    "tree": tree_joints,
}


def creature_skeleton(shape: str) -> Skeleton:
    """The skeleton of `shape` (a key of CREATURES): identity rest rotations, joint frames
    = model axes."""
    if shape not in CREATURES:
        raise RigError(f"no procedural character {shape!r}: use one of {', '.join(CREATURES)}")
    joints = CREATURES[shape]()
    names = [j[0] for j in joints]
    parents = [names.index(j[1]) if j[1] else -1 for j in joints]
    return Skeleton.from_world_positions(names, parents, np.array([j[2] for j in joints]))


def tube_mesh(
    skeleton: Skeleton, radius: float, sides: int = 8, rings: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Closed tubes around every bone (parent joint -> child joint) of `skeleton`'s rest
    pose: positions (V, 3) metres and triangles (F, 3). Each tube is `rings` rings of `sides`
    vertices, capped at both ends; tubes overlap at the joints like the parts of a puppet."""
    pos = forward_kinematics(skeleton, skeleton.rest_rotations)[:, :3, 3]
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    base = 0
    angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            continue
        a, b = pos[int(p)], pos[j]
        axis = b - a
        length = float(np.linalg.norm(axis))
        if length < 1e-6:
            continue
        axis = axis / length
        helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(axis, helper)
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        ring = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v  # (sides, 3)
        ts = np.linspace(0.0, 1.0, rings)
        body = (a + ts[:, None, None] * (b - a) + radius * ring[None]).reshape(-1, 3)
        caps = np.array([a - 0.5 * radius * axis, b + 0.5 * radius * axis])
        verts.append(np.vstack([body, caps]))
        tri = []
        for r in range(rings - 1):
            for s in range(sides):
                v00 = base + r * sides + s
                v01 = base + r * sides + (s + 1) % sides
                v10, v11 = v00 + sides, v01 + sides
                tri += [(v00, v01, v10), (v01, v11, v10)]
        bottom = base + rings * sides
        top = bottom + 1
        for s in range(sides):
            tri.append((bottom, base + (s + 1) % sides, base + s))
            last = base + (rings - 1) * sides
            tri.append((top, last + s, last + (s + 1) % sides))
        faces.append(np.array(tri, dtype=np.int64))
        base += rings * sides + 2
    return np.vstack(verts), np.vstack(faces)


def creature_character(shape: str, radius: float = 0.025) -> Character:
    """The `shape` creature as a character: its skeleton, and the tube mesh rigged with
    automatic bone heat weights."""
    from rig.formats.mesh import rig_mesh

    skeleton = creature_skeleton(shape)
    positions, faces = tube_mesh(skeleton, radius)
    return rig_mesh(shape, positions, faces, skeleton)
