"""Automatic correspondence: which device modules drive which skeleton joints, from the rest
geometry of both trees (after Jacobson et al. 2014, "Tangible and modular input device for
character articulation", whose registration lets one device joint drive a chain of bones).

1. Both trees are reduced to branch points and the chains between them: the hub and every
   splitter with two or more populated ports on the device; the root and every joint with two
   or more children on the skeleton.
2. Starting at hub <-> first skeleton branch, the chains ("arms") leaving a branch point are
   paired by an assignment (Hungarian) over their rest geometry: the cosine between the
   directions (branch -> first joint, branch -> chain end) of the device arm in the device's
   zero pose and of the skeleton arm in the rest pose; then structure (a chain that ends in a
   branch prefers one that does, with as many arms); names (left/right, words such as
   "shoulder") only break ties. So arms plugged into other ports, or a device assembled in
   another order, still go left to left and up to up. Paired branch ends recurse.
3. Along a paired chain the device joint modules and the skeleton joints are registered by
   their normalised distance along the chain. With no more modules than bones, each module
   drives the bone that corresponds to its own joint (the joint at the nearest relative
   distance, matched one to one in chain order); leading bones the device lacks (a clavicle
   in front of the shoulder module) are left out, at rest, when the rest of the chain fits
   the device's proportions better. Only where the device genuinely has fewer modules than
   bones (one spine module for spine + chest) is a module's rotation distributed over its
   bone and the unmatched bones after it (`rig.mapping.Mapping` gives the shares). With more
   modules than bones the modules are split into contiguous groups (dynamic programming) and
   the modules of one bone's group compose.

Any device tree against any skeleton: a hub with two or more arms sits at the skeleton's
first branch (a humanoid's pelvis below an "Armature" root chain), or at its root when the
skeleton has no branch (a snake); a hub with one arm at the root. Arms left without a partner
(the device has a tail, the character none) drive nothing: `rig.mapping.Mapping` reports them.

Names are hints, never required: bone names in the common schemes (Mixamo
`mixamorig:LeftArm`, the CMU skeleton's `lhumerus`, Unity and VRM `LeftUpperArm`, Blender
`upper_arm.L`) are read through `rig.formats.retarget.joint_role`, so their side and part
words break ties between arms of equal geometry like our own names do.

`device_tree` and `skeleton_rest_world` give the zero-pose geometry of both trees (the
mapping's axis remaps use it too); `correspondence_groups` returns the groups, each with the
reason it was chosen (a mapping file's comments), `auto_correspondence` the bare groups. Name
helpers (`name_tokens`, `name_side`) are shared with `rig.live.pins.default_pins`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from collections.abc import Mapping as MappingABC
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linear_sum_assignment

from rig.formats.retarget import joint_role
from rig.transforms import quat_mul, quat_rotate

if TYPE_CHECKING:
    from device.topology import Module, Topology
    from rig.skeleton import Skeleton

__all__ = [
    "CorrespondenceGroup",
    "DeviceNode",
    "auto_correspondence",
    "correspondence_groups",
    "device_tree",
    "name_side",
    "name_tokens",
    "skeleton_rest_world",
]

_SIDE_LEFT = {"l", "left", "lft"}
_SIDE_RIGHT = {"r", "right", "rgt"}


@dataclass(eq=False)
class DeviceNode:
    """A device module in the zero pose: model-space position, rotation and the frame of its
    up-link port (where its joint rotation acts)."""

    module: Module
    children: list[int] = field(default_factory=list)  # module indices ordered by port
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    frame: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    has_joints: bool = False


@dataclass(eq=False)
class _Arm:
    nodes: list[int]  # device module indices (device) or joint indices (skeleton), in order
    pivots: np.ndarray  # (n, 3) positions of the driven items
    items: list[int]  # the joint modules (device) / joints (skeleton) of the chain
    end: int | None  # branch node at the end, or None for a leaf arm
    end_position: np.ndarray
    n_branches: int  # arms leaving the end branch
    names: list[str]
    first_dir: np.ndarray
    end_dir: np.ndarray
    side: int = field(init=False)  # name hints, read once per arm: +1 left, -1 right, 0
    words: set[str] = field(init=False)  # the names' part words (hint_tokens, no sides)

    def __post_init__(self) -> None:
        self.side = name_side(self.names, hint_tokens)
        self.words = _part_words(self.names)


def device_tree(topology: Topology, hub_rotation: np.ndarray | None) -> list[DeviceNode]:
    """Modules in index order with children, and their zero-pose position/rotation in model
    space (`frame` = the up-link port frame the module's joint rotation acts in)."""
    modules = list(topology.modules)
    nodes = [DeviceNode(m) for m in modules]
    index_of = {int(m.module_id): i for i, m in enumerate(modules)}
    for i, m in enumerate(modules):
        pid = int(m.parent_id)
        if i == 0 or pid == 0 or pid not in index_of:
            continue
        nodes[index_of[pid]].children.append(i)
    for n in nodes:
        n.children.sort(key=lambda c: int(modules[c].parent_port))
    root_rot = np.array([0.0, 0.0, 0.0, 1.0]) if hub_rotation is None else np.asarray(hub_rotation)
    nodes[0].rotation = root_rot
    nodes[0].frame = root_rot
    # modules arrive in depth-first pre-order, so a parent is always placed before its child
    for i, m in enumerate(modules):
        for c in nodes[i].children:
            port_no = int(modules[c].parent_port)
            ports = list(m.ports)
            if 0 <= port_no < len(ports):
                port = ports[port_no]
                prot = np.asarray(port.rotation, dtype=np.float64)
                prot = prot / np.linalg.norm(prot)
                poff = np.asarray(port.offset, dtype=np.float64)
            else:
                prot, poff = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
            nodes[c].position = nodes[i].position + quat_rotate(nodes[i].rotation, poff)
            nodes[c].frame = quat_mul(nodes[i].rotation, prot)
            nodes[c].rotation = nodes[c].frame  # zero pose: joint rotation = identity
    for i in range(len(nodes) - 1, -1, -1):
        n = nodes[i]
        n.has_joints = len(n.module.axes) > 0 or any(nodes[c].has_joints for c in n.children)
    return nodes


def skeleton_rest_world(sk: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Rest world positions (J, 3) and rotations (J, 4) (scales ignored for directions)."""
    j = sk.num_joints
    pos = np.zeros((j, 3))
    rot = np.zeros((j, 4))
    for i in range(j):
        p = int(sk.parents[i])
        if p < 0:
            pos[i] = sk.rest_translations[i]
            rot[i] = sk.rest_rotations[i]
        else:
            pos[i] = pos[p] + quat_rotate(rot[p], sk.rest_translations[i] * sk.rest_scales[p])
            rot[i] = quat_mul(rot[p], sk.rest_rotations[i])
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    return pos, rot


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else fallback


def name_tokens(name: str) -> set[str]:
    return {t for t in re.split(r"[^a-z]+", re.sub(r"([a-z])([A-Z])", r"\1_\2", name).lower()) if t}


def hint_tokens(name: str) -> set[str]:
    """`name_tokens` of a name and of the canonical joint it stands for in a known naming
    scheme ("lhumerus" -> also {"l", "upper", "arm"}: `rig.formats.retarget.joint_role`)."""
    role = joint_role(name)
    return name_tokens(name) | (name_tokens(role) if role else set())


def name_side(names: list[str], tokens: Callable[[str], set[str]] = name_tokens) -> int:
    """+1 left, -1 right, 0 unknown, from name tokens ("l_hip", "LeftArm", "arm.R");
    `tokens` = hint_tokens also reads the schemes' names ("lhumerus")."""
    s = 0
    for n in names:
        t = tokens(n)
        if t & _SIDE_LEFT:
            s += 1
        if t & _SIDE_RIGHT:
            s -= 1
    return int(np.sign(s))


def _device_arms(dev: list[DeviceNode], start: int, names: MappingABC[int, str]) -> list[_Arm]:
    """The chains leaving branch node `start`, each up to the next branch or its end."""
    arms = []
    origin = dev[start].position
    for c in dev[start].children:
        if not dev[c].has_joints:
            continue
        path = [c]
        node = c
        while True:
            kids = [k for k in dev[node].children if dev[k].has_joints]
            if len(kids) == 1:
                node = kids[0]
                path.append(node)
                continue
            break
        end = node if len(kids) >= 2 else None
        items = [i for i in path if len(dev[i].module.axes) > 0]
        if end is not None and end in items:
            items.remove(end)  # a branch that is also a joint: handled by the next level
        pivots = np.array([dev[i].position for i in items]).reshape(-1, 3)
        if end is not None:
            end_pos = dev[end].position
        else:
            last = dev[path[-1]]
            ports = list(last.module.ports)
            tip = np.asarray(ports[0].offset, dtype=np.float64) if ports else np.zeros(3)
            end_pos = last.position + quat_rotate(last.rotation, tip)
        port_dir = quat_rotate(dev[c].frame, np.array([0.0, 1.0, 0.0]))
        first_pos = pivots[0] if len(pivots) else end_pos
        first_dir = _unit(first_pos - origin, port_dir)
        end_dir = _unit(end_pos - origin, first_dir)
        arm_names = [
            names[int(dev[i].module.module_id)]
            for i in path
            if int(dev[i].module.module_id) in names
        ]
        arms.append(
            _Arm(path, pivots, items, end, end_pos, len(kids) if end is not None else 0,
                 arm_names, first_dir, end_dir)
        )  # fmt: skip
    return arms


def _skeleton_arms(
    sk: Skeleton, children: list[list[int]], start: int, pos: np.ndarray
) -> list[_Arm]:
    arms = []
    origin = pos[start]
    for c in children[start]:
        path = [c]
        node = c
        while len(children[node]) == 1:
            node = children[node][0]
            path.append(node)
        end = node if len(children[node]) >= 2 else None
        # the end branch joint belongs to this chain: its rotation moves all its arms at once
        items = list(path)
        pivots = pos[items]
        end_pos = pos[node]
        first_dir = _unit(pos[c] - origin, _unit(end_pos - origin, np.array([0.0, 1.0, 0.0])))
        if np.linalg.norm(pos[c] - origin) < 1e-6 and len(path) > 1:
            first_dir = _unit(pos[path[1]] - origin, first_dir)
        end_dir = _unit(end_pos - origin, first_dir)
        arms.append(
            _Arm(path, pivots, items, end, end_pos, len(children[node]) if end is not None else 0,
                 [sk.names[i] for i in path], first_dir, end_dir)
        )  # fmt: skip
    return arms


def _arm_cost(d: _Arm, s: _Arm) -> float:
    cost = 2.0 - float(d.first_dir @ s.first_dir) - float(d.end_dir @ s.end_dir)  # 0 .. 4
    if (d.end is None) != (s.end is None):
        cost += 0.5
    elif d.end is not None:
        cost += 0.25 * abs(d.n_branches - s.n_branches)
    cost += 0.02 * abs(len(d.items) - len(s.items))
    # names only break ties
    ds, ss = d.side, s.side
    if ds and ss:
        cost += 0.0 if ds == ss else 0.01
    dt, st = d.words, s.words
    if dt and st:
        cost += 0.005 * (1.0 - len(dt & st) / len(dt | st))
    return cost


def _part_words(names: list[str]) -> set[str]:
    """The words of `names` other than side markers (hint_tokens)."""
    words: set[str] = set()
    for n in names:
        words |= hint_tokens(n)
    return words - _SIDE_LEFT - _SIDE_RIGHT


def _fractions(pivots: np.ndarray, end: np.ndarray | None) -> np.ndarray:
    """Where each pivot (n, 3) lies along the polyline pivots (-> end), 0 at the first pivot
    and 1 at the end (the branch a chain ends in, else its last pivot) -> (n,).

    Measured from the first pivot, not from the branch point: how far a splitter's port sits
    from its centre, or a skeleton's chest joint from its shoulders, says nothing about which
    joints correspond."""
    pts = pivots if end is None else np.vstack([pivots, end[None]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 1e-9:
        return np.linspace(0.0, 1.0, len(pivots)) if len(pivots) > 1 else np.zeros(len(pivots))
    return cum[: len(pivots)] / total


def _partition(few: np.ndarray, many: np.ndarray) -> list[list[int]]:
    """Split `many` (m,) positions into len(few) contiguous non-empty groups, group i going to
    few[i], minimising the summed |many_j - few_i| (dynamic programming). Returns the groups."""
    n, m = len(few), len(many)
    inf = float("inf")
    cost = np.full((n + 1, m + 1), inf)
    back = np.zeros((n + 1, m + 1), dtype=np.int64)
    cost[0, 0] = 0.0
    cum = [np.concatenate([[0.0], np.cumsum(np.abs(many - few[i]))]) for i in range(n)]
    for i in range(1, n + 1):
        for j in range(i, m - (n - i) + 1):
            best, arg = inf, 0
            for k in range(i - 1, j):
                c = cost[i - 1, k] + (cum[i - 1][j] - cum[i - 1][k])
                if c < best:
                    best, arg = c, k
            cost[i, j], back[i, j] = best, arg
    groups: list[list[int]] = []
    j = m
    for i in range(n, 0, -1):
        k = int(back[i, j])
        groups.append(list(range(k, j)))
        j = k
    return groups[::-1]


TRIM_PENALTY = 0.02  # per leading skeleton bone left out: a tie keeps the bone


def _match(fd: np.ndarray, fs: np.ndarray) -> tuple[float, list[int]]:
    """Order-preserving one-to-one match of device pivots fd (n,) to skeleton joints fs (m,),
    m >= n, both as fractions along their chain; the first pivot takes the first joint.
    Minimises the summed |fd_i - fs_j| (dynamic programming) -> (cost, joint index per pivot)."""
    n, m = len(fd), len(fs)
    inf = float("inf")
    cost = np.full((n, m), inf)
    back = np.zeros((n, m), dtype=np.int64)
    cost[0, 0] = abs(fd[0] - fs[0])
    for i in range(1, n):
        for j in range(i, m - (n - i) + 1):
            k = int(np.argmin(cost[i - 1, :j]))
            cost[i, j] = cost[i - 1, k] + abs(fd[i] - fs[j])
            back[i, j] = k
    j = int(np.argmin(cost[n - 1]))
    total = float(cost[n - 1, j])
    out = [j]
    for i in range(n - 1, 0, -1):
        j = int(back[i, j])
        out.append(j)
    return total, out[::-1]


def _segments(
    d_pivots: np.ndarray, d_end: np.ndarray, s_pivots: np.ndarray, s_end: np.ndarray | None
) -> list[list[int]]:
    """Skeleton joints (indices into s_pivots (m, 3)) driven by each of the n <= m device
    pivots d_pivots (n, 3) of one paired chain -> n lists. d_end (3,): where the device
    chain ends (its branch, or its last module's tip); s_end: the skeleton chain's end branch
    (None: a leaf chain ends at its last joint).

    Each module drives the joint that corresponds to its own pivot: the joint at the nearest
    relative distance along the chain (`_match`). A skeleton chain may start with bones the
    device does not have (a clavicle before the shoulder, which the device's splitter plays):
    leading joints are left out when the rest of the chain fits the device's proportions
    better (each costs TRIM_PENALTY, so a tie keeps the bone), and then stay at rest. Joints
    between two matched ones (or after the last) are rotated by the module upstream of them,
    so that module's rotation is distributed over its joint and those (the device genuinely
    has fewer modules than bones there: one spine module for spine + chest)."""
    n, m = len(d_pivots), len(s_pivots)
    fd = _fractions(d_pivots, d_end)
    best: tuple[float, list[int]] | None = None
    # one module says nothing about proportions: it starts at the chain's first joint
    for trim in range(0, m - n + 1 if n >= 2 else 1):
        fs = _fractions(s_pivots[trim:], s_end)
        if s_end is not None:
            fs[-1] = 1.0
        cost, match = _match(fd, fs)
        cost += TRIM_PENALTY * trim
        if best is None or cost < best[0] - 1e-12:
            best = (cost, [trim + j for j in match])
    assert best is not None
    starts = best[1]
    ends = [*starts[1:], m]
    return [list(range(a, b)) for a, b in zip(starts, ends, strict=True)]


@dataclass(frozen=True)
class CorrespondenceGroup:
    """Device modules (indices into `device_tree`'s list) and the skeleton joints (indices)
    they drive, upstream first; `reason` says in words why they were paired."""

    modules: tuple[int, ...]
    bones: tuple[int, ...]
    reason: str


def auto_correspondence(
    dev: list[DeviceNode], sk: Skeleton, pos: np.ndarray, names: MappingABC[int, str]
) -> list[tuple[list[int], list[int]]]:
    """Groups (device module indices, skeleton joint indices) paired by the matching."""
    return [(list(g.modules), list(g.bones)) for g in correspondence_groups(dev, sk, pos, names)]


def _start_joint(sk: Skeleton, children: list[list[int]], hub_arm_count: int) -> int:
    """The skeleton joint the hub sits at: with two or more hub arms the first branch below
    the root (an "Armature" root chain leads to a humanoid's pelvis), the root itself when
    the skeleton never branches (a snake) or the hub has one arm."""
    root = next(j for j in range(sk.num_joints) if sk.parents[j] < 0)
    if hub_arm_count < 2:
        return root
    node = root
    while len(children[node]) == 1:
        node = children[node][0]
    return node if children[node] else root


def _label(dev: list[DeviceNode], i: int, names: MappingABC[int, str]) -> str:
    mid = int(dev[i].module.module_id)
    return names.get(mid) or f"0x{mid:08X}"


def correspondence_groups(
    dev: list[DeviceNode], sk: Skeleton, pos: np.ndarray, names: MappingABC[int, str]
) -> list[CorrespondenceGroup]:
    """The automatic correspondence (module docstring) of the device tree `dev` in its zero
    pose and the skeleton `sk` with rest positions `pos` (J, 3), module names `names` (id ->
    name, hints only) -> the groups, each with its reason."""
    children: list[list[int]] = [[] for _ in range(sk.num_joints)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[int(p)].append(j)
    if sk.num_joints == 0 or not dev:
        return []
    hub_arms = [c for c in dev[0].children if dev[c].has_joints]
    groups: list[CorrespondenceGroup] = []
    stack = [(0, _start_joint(sk, children, len(hub_arms)))]
    while stack:
        d_node, s_node = stack.pop()
        d_arms = _device_arms(dev, d_node, names)
        s_arms = _skeleton_arms(sk, children, s_node, pos)
        if not d_arms or not s_arms:
            continue
        cost = np.array([[_arm_cost(d, s) for s in s_arms] for d in d_arms])
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols, strict=True):
            d, s = d_arms[r], s_arms[c]
            if d.items:
                groups += _chain_groups(dev, sk, d, s, _pair_reason(dev, sk, d_node, d, s, names))
            if d.end is not None and s.end is not None:
                stack.append((d.end, s.end))
    return groups


def _pair_reason(
    dev: list[DeviceNode],
    sk: Skeleton,
    d_node: int,
    d: _Arm,
    s: _Arm,
    names: MappingABC[int, str],
) -> str:
    """Why device arm `d` (leaving branch module `d_node`) was paired with skeleton arm `s`."""
    port = int(dev[d.nodes[0]].module.parent_port)
    first, end = float(d.first_dir @ s.first_dir), float(d.end_dir @ s.end_dir)
    text = (
        f"the chain on {_label(dev, d_node, names)} port {port} pairs with "
        f"{sk.names[s.nodes[0]]}..{sk.names[s.nodes[-1]]} (rest directions agree: "
        f"{first:+.2f} to the first joint, {end:+.2f} to the end"
    )
    if d.side and d.side == s.side:
        text += ", names agree on the side"
    return text + ")"


def _chain_groups(
    dev: list[DeviceNode], sk: Skeleton, d: _Arm, s: _Arm, pair: str
) -> list[CorrespondenceGroup]:
    """Along one paired chain: which modules drive which joints (module docstring, 3.)."""
    s_end = s.end_position if s.end is not None else None
    fd = _fractions(d.pivots, d.end_position if d.end is not None else None)
    fs = _fractions(s.pivots, s_end)
    if s.end is not None:
        fs[-1] = 1.0
    out = []
    if len(d.items) <= len(s.items):
        # the device's tip (end_position of a leaf arm) is where a skeleton leaf joint sits:
        # both chains measured to their very end
        segs = _segments(d.pivots, d.end_position, s.pivots, s_end)
        for i, g in enumerate(segs):
            why = f"{pair}; the module sits at {fd[i]:.0%} of its chain, the bone at {fs[g[0]]:.0%}"
            if len(g) > 1:
                why += f", and turns the {len(g) - 1} bone(s) after it the device has no module for"
            out.append(CorrespondenceGroup((d.items[i],), tuple(s.items[k] for k in g), why))
    else:
        for jj, g in enumerate(_partition(fs, fd)):
            why = f"{pair}; the bone sits at {fs[jj]:.0%} of its chain"
            if len(g) > 1:
                why += f", where {len(g)} modules of the device compose on it"
            out.append(CorrespondenceGroup(tuple(d.items[k] for k in g), (s.items[jj],), why))
    return out
