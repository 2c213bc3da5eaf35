"""Retargeting motion between skeletons by joint names (BVH mocap onto a character).

Joints are matched by name through a small alias table of common naming schemes (ours, CMU
MotionBuilder/3dsMax BVH conversions and CMU ASF names, Mixamo with its "mixamorig:" prefix,
Unity's and VRM's humanoid bone names ("LeftUpperArm", "leftLowerLeg"), Unreal-style
"upperarm_l", Blender's metarig names with `.L/.R` suffixes ("upper_arm.L", "shin.R"));
names are compared case-insensitively after dropping a namespace prefix ("mixamorig:",
"Armature|"). Joints with the same name in both skeletons always match. `joint_role(name)`
gives the canonical name a bone's name stands for (the automatic device mapping uses it as a
hint).

The motion is transferred in world space so that skeletons with different rest orientations
and proportions work: for each matched target joint j driven by source joint s,

    R_t(j, t) = R_s(s, t) R_s_rest(s)^-1 C_j R_t_rest(j)

where C_j turns the target's rest bone direction onto the source's rest bone direction (so at
the source's rest pose, e.g. a T-pose, the target takes that pose too). Unmatched target joints
keep their rest local rotation. The root translation is the source's scaled by the ratio of
leg lengths (or of skeleton heights when there are no legs).

Grounding (`ground=True`; `rig convert` and `rig pose` use it): proportions differ (CMU's
pelvis sits 10 cm above its hip joints, ours 2 cm) and mocap floors drift, so the scaled root
height leaves the feet 5 to 10 cm above the floor. As the live floor pins do, each frame the
character is moved down or up so that its lowest foot point stands on the floor: the lowest
of `FootContacts` (the soles of the character's mesh, else its foot and toe joints at their
rest heights). Unlike a puppet, mocap can jump: where the source's own feet are all clearly
off its floor (more than AIRBORNE_M, scaled, above the 5th percentile of their height over the
clip; a walk's foot joints reach 8 cm and a run's flight about 10), the character's lowest
point is kept that high, fully from 2 x AIRBORNE_M on, so a jump stays a jump.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.animation import Animation
from rig.errors import RigError
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import quat_between, quat_conjugate, quat_from_matrix, quat_mul, quat_normalize

_SIDE_ALIASES = {
    "shoulder": [
        "{Side}Collar",
        "{Side}Shoulder",
        "{s}clavicle",
        "clavicle_{s}",
        "{Side}Clavicle",
        "shoulder.{S}",
    ],
    "upper_arm": [
        "{Side}Arm",
        "{Side}UpperArm",
        "{Side}UpArm",
        "{s}humerus",
        "upperarm_{s}",
        "{Side}Shoulder",
        "upper_arm.{S}",
    ],
    "forearm": [
        "{Side}ForeArm",
        "{Side}LowerArm",
        "{Side}Elbow",
        "{s}radius",
        "lowerarm_{s}",
        "forearm.{S}",
    ],
    "hand": ["{Side}Hand", "{Side}Wrist", "{s}wrist", "hand_{s}", "{s}hand", "hand.{S}"],
    "thigh": [
        "{Side}UpLeg",
        "{Side}Hip",
        "{Side}UpperLeg",
        "{Side}Thigh",
        "{s}femur",
        "thigh_{s}",
        "thigh.{S}",
    ],
    "shin": [
        "{Side}Leg",
        "{Side}Knee",
        "{Side}LowerLeg",
        "{Side}Shin",
        "{s}tibia",
        "calf_{s}",
        "shin.{S}",
    ],
    "foot": ["{Side}Foot", "{Side}Ankle", "{s}foot", "foot_{s}", "foot.{S}"],
    "toe": ["{Side}ToeBase", "{Side}Toe", "{Side}Toes", "{s}toes", "ball_{s}", "toe.{S}"],
}
_CENTRE_ALIASES = {
    "hips": ["Hips", "Hip", "Pelvis", "root"],
    "spine": ["Spine", "LowerBack", "Abdomen", "Spine01", "Torso"],
    "chest": [
        "Spine2",
        "Chest2",
        "Spine1",
        "Chest",
        "UpperChest",
        "thorax",
        "upperback",
        "Spine02",
    ],
    "neck": ["Neck", "LowerNeck", "Neck1", "UpperNeck", "Neck01"],
    "head": ["Head"],
}


def _alias_table() -> dict[str, list[str]]:
    table: dict[str, list[str]] = {}
    for key, names in _CENTRE_ALIASES.items():
        table[key] = names + [key]
    for side, s in (("Left", "l"), ("Right", "r")):
        for part, names in _SIDE_ALIASES.items():
            key = f"{s}_{part}"
            table[key] = [n.format(Side=side, s=s, S=s.upper()) for n in names] + [key]
    return table


ALIASES: dict[str, list[str]] = _alias_table()
"""Canonical joint name (ours) -> candidate names in other schemes, in priority order."""

_ROLE_OF: dict[str, str] = {}
for _key, _names in ALIASES.items():
    for _name in _names:
        _ROLE_OF.setdefault(_name.lower(), _key)  # the first table entry naming it wins


def joint_role(name: str) -> str | None:
    """The canonical joint name (a key of ALIASES, e.g. "l_upper_arm") that a bone's name
    stands for in one of the known schemes ("mixamorig:LeftArm", "lhumerus", "LeftUpperArm",
    "upper_arm.L"), compared as `match_joints` does; None for a name no scheme knows."""
    return _ROLE_OF.get(_plain(name))


def _plain(name: str) -> str:
    for sep in (":", "|"):
        name = name.rsplit(sep, 1)[-1]
    return name.lower()


def match_joints(source: Skeleton, target: Skeleton) -> dict[int, int]:
    """{target joint index: source joint index} by exact names, then the alias table (each
    source joint used at most once)."""
    src: dict[str, int] = {}
    for i, n in enumerate(source.names):
        src.setdefault(_plain(n), i)
    tgt: dict[str, int] = {}
    for i, n in enumerate(target.names):
        tgt.setdefault(_plain(n), i)
    used: set[int] = set()
    mapping: dict[int, int] = {}

    def pick(candidates: list[str], pool: dict[str, int]) -> int | None:
        for c in candidates:
            i = pool.get(c.lower())
            if i is not None and (pool is not src or i not in used):
                return i
        return None

    for candidates in ALIASES.values():
        t = pick(candidates, tgt)
        if t is None or t in mapping:
            continue
        s = pick(candidates, src)
        if s is not None:
            mapping[t] = s
            used.add(s)
    for name, t in tgt.items():  # anything else with the very same name
        s = src.get(name)
        if t not in mapping and s is not None and s not in used:
            mapping[t] = s
            used.add(s)
    return mapping


AIRBORNE_M = 0.15
FOOT_KEYS = ("l_foot", "r_foot", "l_toe", "r_toe")


@dataclass(frozen=True)
class FootContacts:
    """Points that touch the floor when the character stands: joints (K,) joint indices,
    points (K, 3) in those joints' frames, floor_heights (K,) the model-space height each has
    when it is on the floor (the rest pose's sole height, or a joint's own rest height)."""

    joints: np.ndarray
    points: np.ndarray
    floor_heights: np.ndarray

    def clearance(self, world: np.ndarray) -> np.ndarray:
        """(T,) metres the lowest contact is above its floor height, for joint_world
        (T, J, 4, 4)."""
        m = world[:, self.joints]  # (T, K, 4, 4)
        y = np.einsum("tkj,kj->tk", m[:, :, 1, :3], self.points) + m[:, :, 1, 3]
        return (y - self.floor_heights).min(axis=1)


def find_joints(skeleton: Skeleton, keys: tuple[str, ...] = FOOT_KEYS) -> dict[str, int]:
    """{canonical name: joint index} of the joints of `skeleton` the alias table names."""
    pool: dict[str, int] = {}
    for i, n in enumerate(skeleton.names):
        pool.setdefault(_plain(n), i)
    out: dict[str, int] = {}
    for key in keys:
        for candidate in ALIASES.get(key, [key]):
            joint = pool.get(candidate.lower())
            if joint is not None:
                out[key] = joint
                break
    return out


def joint_contacts(skeleton: Skeleton) -> FootContacts | None:
    """The foot and toe joints as contacts at their rest heights (no mesh to find soles in);
    None if the skeleton has none the alias table knows."""
    joints = np.array(sorted(set(find_joints(skeleton).values())), dtype=np.intp)
    if not joints.size:
        return None
    rest = forward_kinematics(skeleton, skeleton.rest_rotations)
    return FootContacts(joints, np.zeros((len(joints), 3)), rest[joints, 1, 3].copy())


def _rotations(world: np.ndarray) -> np.ndarray:
    m = world[..., :3, :3]
    m = m / np.linalg.norm(m, axis=-2, keepdims=True)
    return quat_normalize(quat_from_matrix(m))


def _leg_length(sk: Skeleton, world_pos: np.ndarray, mapping_keys: dict[str, int]) -> float:
    chain = [mapping_keys.get(k) for k in ("l_thigh", "l_shin", "l_foot")]
    if all(c is not None for c in chain):
        a, b, c = (world_pos[i] for i in chain)
        return float(np.linalg.norm(b - a) + np.linalg.norm(c - b))
    return float(np.ptp(world_pos[:, 1]))


def retarget(
    source: Skeleton,
    animation: Animation,
    target: Skeleton,
    fps: float = 30.0,
    mapping: dict[int, int] | None = None,
    name: str | None = None,
    ground: bool = False,
    contacts: FootContacts | None = None,
) -> Animation:
    """`animation` of `source` as a clip for `target`, sampled at `fps` (see module docstring).
    ground: stand the feet on the floor each frame, at `contacts` (default: the foot and toe
    joints, `joint_contacts(target)`). RigError when fewer than two joints match."""
    mapping = match_joints(source, target) if mapping is None else dict(mapping)
    if len(mapping) < 2:
        raise RigError(
            f"retarget: only {len(mapping)} joint(s) of the motion match the character "
            f"(motion joints: {', '.join(source.names[:8])} ...; character joints: "
            f"{', '.join(target.names[:8])} ...); rename the joints or use a skeleton like ours"
        )
    times = animation.frame_times(fps)
    s_tr, s_rot, s_sc = animation.sample_frames(source, times)
    s_world = forward_kinematics(source, s_rot, s_tr, s_sc)  # (T, Js, 4, 4)
    s_rest = forward_kinematics(source, source.rest_rotations)
    t_rest = forward_kinematics(target, target.rest_rotations)
    qs = _rotations(s_world)
    qs_rest = _rotations(s_rest)
    qt_rest = _rotations(t_rest)
    ps_rest, pt_rest = s_rest[:, :3, 3], t_rest[:, :3, 3]

    # per matched joint: the correction C_j from a matched child bone (identity at branches)
    corrections = np.zeros((target.num_joints, 4))
    corrections[:, 3] = 1.0
    for j, s in mapping.items():
        kids = [c for c in _descendants_matched(target, j, mapping)]
        if len(kids) != 1:
            continue
        c = kids[0]
        dt = pt_rest[c] - pt_rest[j]
        ds = ps_rest[mapping[c]] - ps_rest[s]
        if np.linalg.norm(dt) > 1e-9 and np.linalg.norm(ds) > 1e-9:
            corrections[j] = quat_between(dt, ds)
    # matched leaves (hands, head, toes) keep the correction of their matched parent
    for j in range(target.num_joints):
        if j in mapping and np.allclose(corrections[j], [0, 0, 0, 1]):
            p = target.parents[j]
            while p >= 0 and p not in mapping:
                p = target.parents[p]
            if p >= 0 and not _descendants_matched(target, j, mapping):
                corrections[j] = corrections[p]

    n = len(times)
    world_q = np.empty((n, target.num_joints, 4))
    local_q = np.empty((n, target.num_joints, 4))
    for j in range(target.num_joints):
        p = target.parents[j]
        if j in mapping:
            s = mapping[j]
            delta = quat_mul(qs[:, s], quat_conjugate(qs_rest[s]))
            world_q[:, j] = quat_mul(delta, quat_mul(corrections[j], qt_rest[j]))
            parent_q = world_q[:, p] if p >= 0 else np.broadcast_to([0.0, 0.0, 0.0, 1.0], (n, 4))
            local_q[:, j] = quat_normalize(quat_mul(quat_conjugate(parent_q), world_q[:, j]))
        else:
            local_q[:, j] = target.rest_rotations[j]
            parent_q = world_q[:, p] if p >= 0 else np.array([0.0, 0.0, 0.0, 1.0])
            world_q[:, j] = quat_mul(parent_q, target.rest_rotations[j])

    # root motion: the topmost matched joint follows the source's, scaled
    keys_t = {k: target.index(k) for k in ALIASES if k in target.names}
    keys_s = {k: mapping[i] for k, i in keys_t.items() if i in mapping}
    scale = 1.0
    ls = _leg_length(source, ps_rest, keys_s)
    lt = _leg_length(target, pt_rest, {k: i for k, i in keys_t.items() if i in mapping})
    if ls > 1e-9 and lt > 1e-9:
        scale = lt / ls
    top = min(mapping, key=lambda j: (len(target.chain(j)), j))
    translations = np.repeat(target.rest_translations[None], n, axis=0)
    pos = s_world[:, mapping[top], :3, 3] * scale
    p = target.parents[top]
    if p >= 0:
        # into the parent's space (the parent is unmatched: it stays at its rest transform)
        parent_world = t_rest[p]
        pos = (pos - parent_world[:3, 3]) @ np.linalg.inv(parent_world[:3, :3]).T
    translations[:, top] = pos
    if ground:
        contacts = contacts if contacts is not None else joint_contacts(target)
        if contacts is not None:
            world = forward_kinematics(target, local_q, translations, target.rest_scales)
            lift = contacts.clearance(world) - _airborne(source, s_world, mapping, target, scale)
            # move the top matched joint down by `lift` in model space
            down = np.zeros((n, 3))
            down[:, 1] = -lift
            if p >= 0:
                down = down @ np.linalg.inv(t_rest[p][:3, :3]).T
            translations[:, top] += down
    return Animation.from_frames(
        name or animation.name,
        fps,
        translations,
        local_q,
        joints=list(target.names),
        translation_joints=[top],
    )


def _airborne(
    source: Skeleton, s_world: np.ndarray, mapping: dict[int, int], target: Skeleton, scale: float
) -> np.ndarray:
    """(T,) metres (target scale) the character's lowest point keeps above the floor: the
    height of the source's lowest foot joint above its floor (the 5th percentile of that
    height over the clip) where it is more than AIRBORNE_M, ramping to all of it at twice
    that; 0 in stance (see the module doc). Zeros when the source's feet are not matched."""
    feet = find_joints(target)
    joints = sorted({mapping[j] for j in feet.values() if j in mapping})
    n = s_world.shape[0]
    if not joints or n < 2:
        return np.zeros(n)
    rest = forward_kinematics(source, source.rest_rotations)[joints, 1, 3]
    # each joint's height above where it is when the foot stands flat (as at rest)
    y = (s_world[:, joints, 1, 3] - (rest - rest.min())).min(axis=1)
    height = np.maximum(0.0, (y - np.percentile(y, 25)) * scale)
    return height * np.clip(height / AIRBORNE_M - 1.0, 0.0, 1.0)


def _descendants_matched(sk: Skeleton, j: int, mapping: dict[int, int]) -> list[int]:
    """The nearest matched joints below j (one per branch)."""
    out = []
    stack = sk.children(j)
    while stack:
        c = stack.pop()
        if c in mapping:
            out.append(c)
        else:
            stack.extend(sk.children(c))
    return out
