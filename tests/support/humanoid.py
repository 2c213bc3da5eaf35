"""Hand-built humanoid topology and skeleton for the live-pipeline tests (no firmware needed),
and the Topology the simulated armature reports for an assembly file.

The device mirrors PROTOCOL.md's humanoid: hub at the pelvis; spine (twist-bend-twist) to a
chest splitter with neck (bend) + head (twist-bend-twist) and two arms (shoulder
twist-universal-twist, elbow bend, wrist twist); the hub's other ports carry the legs (hip
twist-universal-twist, knee bend, ankle bend). Character: Y up, facing +Z, left = +X.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from device.messages import KIND_LAYOUT, ModuleKind
from device.topology import Axis, Module, Port, Topology
from rig.character import Character
from rig.skeleton import Skeleton
from rig.transforms import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_mul,
    quat_rotate,
    quat_to_matrix,
)

K = ModuleKind
IDENT = (0.0, 0.0, 0.0, 1.0)


def rot_z(deg: float) -> tuple[float, float, float, float]:
    return tuple(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), math.radians(deg)))


DOWN = rot_z(180.0)  # port +Y pointing down
LEFT = rot_z(-90.0)  # port +Y pointing +X (the character's left)
RIGHT = rot_z(90.0)


def port(rotation=IDENT, offset=(0.0, 0.0, 0.0)) -> Port:
    q = np.asarray(rotation, dtype=np.float64)
    q = q / np.linalg.norm(q)  # as the host's topology decoder does
    return Port(tuple(float(x) for x in q), tuple(float(x) for x in offset))


# name -> (id, kind, parent name, parent port, ports)
HUMANOID = [
    ("hub", 0x100, K.HUB, None, 0xFF,
     [port(IDENT, (0, 0.1, 0)), port(DOWN, (0.1, -0.05, 0)), port(DOWN, (-0.1, -0.05, 0))]),
    ("spine", 0x101, K.TWIST_BEND_TWIST, "hub", 0, [port(IDENT, (0, 0.25, 0))]),
    ("chest", 0x102, K.SPLITTER, "spine", 0,
     [port(IDENT, (0, 0.2, 0)), port(LEFT, (0.15, 0.15, 0)), port(RIGHT, (-0.15, 0.15, 0))]),
    ("neck", 0x103, K.BEND, "chest", 0, [port(IDENT, (0, 0.1, 0))]),
    ("head", 0x104, K.TWIST_BEND_TWIST, "neck", 0, [port(IDENT, (0, 0.2, 0))]),
    ("l_shoulder", 0x105, K.TWIST_UNIVERSAL_TWIST, "chest", 1, [port(IDENT, (0, 0.28, 0))]),
    ("l_elbow", 0x106, K.BEND, "l_shoulder", 0, [port(IDENT, (0, 0.26, 0))]),
    ("l_wrist", 0x107, K.TWIST, "l_elbow", 0, [port(IDENT, (0, 0.08, 0))]),
    ("r_shoulder", 0x108, K.TWIST_UNIVERSAL_TWIST, "chest", 2, [port(IDENT, (0, 0.28, 0))]),
    ("r_elbow", 0x109, K.BEND, "r_shoulder", 0, [port(IDENT, (0, 0.26, 0))]),
    ("r_wrist", 0x10A, K.TWIST, "r_elbow", 0, [port(IDENT, (0, 0.08, 0))]),
    ("l_hip", 0x10B, K.TWIST_UNIVERSAL_TWIST, "hub", 1, [port(IDENT, (0, 0.43, 0))]),
    ("l_knee", 0x10C, K.BEND, "l_hip", 0, [port(IDENT, (0, 0.42, 0))]),
    ("l_ankle", 0x10D, K.BEND, "l_knee", 0, [port(IDENT, (0, 0.1, 0))]),
    ("r_hip", 0x10E, K.TWIST_UNIVERSAL_TWIST, "hub", 2, [port(IDENT, (0, 0.43, 0))]),
    ("r_knee", 0x10F, K.BEND, "r_hip", 0, [port(IDENT, (0, 0.42, 0))]),
    ("r_ankle", 0x110, K.BEND, "r_knee", 0, [port(IDENT, (0, 0.1, 0))]),
]  # fmt: skip


def build_topology(spec=None, generation: int = 1, hub_ports=None) -> tuple[Topology, dict]:
    """Topology from a spec list (default HUMANOID) in depth-first pre-order by port.

    hub_ports: optional replacement port list of the hub. Returns (topology, id -> name)."""
    spec = list(spec or HUMANOID)
    if hub_ports is not None:
        spec[0] = (*spec[0][:5], hub_ports)
    by_name = {s[0]: s for s in spec}
    children: dict[str, list] = {}
    for s in spec[1:]:
        children.setdefault(s[3], []).append(s)
    order = []

    def visit(s):
        order.append(s)
        for c in sorted(children.get(s[0], []), key=lambda c: c[4]):
            visit(c)

    visit(spec[0])
    modules = []
    offset = 0
    for i, (_name, mid, kind, parent, pport, ports) in enumerate(order):
        axes = tuple(Axis(a, 14, 0, 1) for a in KIND_LAYOUT[kind].axes)
        pid = by_name[parent][1] if parent else 0
        modules.append(Module(i, mid, kind, pid, pport, axes, tuple(ports), offset))
        offset += len(axes)
    return Topology.from_modules(generation, modules), {s[1]: s[0] for s in spec}


SKELETON_JOINTS = [
    ("hips", None, (0.0, 1.0, 0.0)),
    ("spine", "hips", (0.0, 1.1, 0.0)),
    ("chest", "spine", (0.0, 1.35, 0.0)),
    ("neck", "chest", (0.0, 1.55, 0.0)),
    ("head", "neck", (0.0, 1.65, 0.0)),
    ("l_shoulder", "chest", (0.03, 1.5, 0.0)),
    ("l_upper_arm", "l_shoulder", (0.18, 1.5, 0.0)),
    ("l_forearm", "l_upper_arm", (0.46, 1.5, 0.0)),
    ("l_hand", "l_forearm", (0.72, 1.5, 0.0)),
    ("r_shoulder", "chest", (-0.03, 1.5, 0.0)),
    ("r_upper_arm", "r_shoulder", (-0.18, 1.5, 0.0)),
    ("r_forearm", "r_upper_arm", (-0.46, 1.5, 0.0)),
    ("r_hand", "r_forearm", (-0.72, 1.5, 0.0)),
    ("l_thigh", "hips", (0.1, 0.95, 0.0)),
    ("l_shin", "l_thigh", (0.1, 0.52, 0.0)),
    ("l_foot", "l_shin", (0.1, 0.1, 0.0)),
    ("l_toe", "l_foot", (0.1, 0.02, 0.13)),
    ("r_thigh", "hips", (-0.1, 0.95, 0.0)),
    ("r_shin", "r_thigh", (-0.1, 0.52, 0.0)),
    ("r_foot", "r_shin", (-0.1, 0.1, 0.0)),
    ("r_toe", "r_foot", (-0.1, 0.02, 0.13)),
]


def build_skeleton(rest_rotations: np.ndarray | None = None) -> Skeleton:
    """The humanoid skeleton; with `rest_rotations` (J, 4) the same rest positions but those
    joint rest WORLD rotations (local translations/rotations adjusted), like a glTF rig whose
    bones are not axis aligned."""
    names = [j[0] for j in SKELETON_JOINTS]
    parents = [names.index(j[1]) if j[1] else -1 for j in SKELETON_JOINTS]
    pos = np.array([j[2] for j in SKELETON_JOINTS], dtype=np.float64)
    if rest_rotations is None:
        return Skeleton.from_world_positions(names, parents, pos)
    world_q = np.asarray(rest_rotations, dtype=np.float64)
    n = len(names)
    local_t = np.zeros((n, 3))
    local_q = np.zeros((n, 4))
    inv_bind = np.zeros((n, 4, 4))
    for i, p in enumerate(parents):
        if p < 0:
            local_t[i] = pos[i]
            local_q[i] = world_q[i]
        else:
            inv_p = quat_conjugate(world_q[p])
            local_t[i] = quat_rotate(inv_p, pos[i] - pos[p])
            local_q[i] = quat_mul(inv_p, world_q[i])
        r = quat_to_matrix(world_q[i])
        inv_bind[i] = np.eye(4)
        inv_bind[i, :3, :3] = r.T
        inv_bind[i, :3, 3] = -r.T @ pos[i]
    return Skeleton(
        names=tuple(names),
        parents=np.array(parents),
        rest_translations=local_t,
        rest_rotations=local_q,
        rest_scales=None,
        inverse_bind=inv_bind,
    )


def humanoid_character() -> Character:
    """The humanoid skeleton as a character without meshes (what the pipeline tests pose)."""
    return Character("test", build_skeleton(), [])


def random_rotations(n: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


ASSEMBLY = Path(__file__).resolve().parents[2] / "firmware" / "sim" / "assemblies" / "humanoid.json"


def topology_from_assembly(path: Path = ASSEMBLY, generation: int = 1) -> tuple[Topology, dict]:
    """The Topology the simulated armature reports for an assembly file (zero_counts,
    polarity as in the file), and id -> name."""
    root = json.loads(Path(path).read_text())["root"]
    modules: list[Module] = []
    names: dict[int, str] = {}

    def visit(node, parent_id, parent_port):
        axes = tuple(
            Axis("XYZ".index(a["axis"]), a["bits"], a["zero_counts"], a["polarity"])
            for a in node.get("axes", [])
        )
        ports = tuple(
            port(p["rotation"], [v / 1000.0 for v in p["offset_mm"]]) for p in node.get("ports", [])
        )
        offset = sum(len(m.axes) for m in modules)
        modules.append(
            Module(len(modules), node["id"], ModuleKind[node["kind"]], parent_id, parent_port,
                   axes, ports, offset)
        )  # fmt: skip
        names[node["id"]] = node["name"]
        for c in sorted(node.get("children", []), key=lambda c: c["port"]):
            visit(c, node["id"], c["port"])

    visit(root, 0, 0xFF)
    return Topology.from_modules(generation, modules), names
