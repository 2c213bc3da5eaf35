"""Mapping: device modules -> skeleton bones (auto correspondence, axes, chains, overrides)."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.mapping import Mapping
from rig.mapping_file import load_mapping_file, parse_mapping_text
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_mul,
    quat_rotate,
)
from tests.support.humanoid import (
    DOWN,
    HUMANOID,
    IDENT,
    LEFT,
    RIGHT,
    K,
    build_skeleton,
    build_topology,
    port,
    random_rotations,
)


def device_world_rotations(topology, angles):
    """The device's own FK: world rotation (M, 4) of each module body for channel angles."""
    rot = np.zeros((len(topology.modules), 4))
    by_id = {}
    for i, m in enumerate(topology.modules):
        if i == 0:
            frame = np.array(IDENT)
        else:
            p = by_id[m.parent_id]
            frame = quat_mul(rot[p], np.array(topology.modules[p].ports[m.parent_port].rotation))
        q = np.array(IDENT)
        for k, ax in enumerate(m.axes):
            axis = np.eye(3)[ax.axis]
            q = quat_mul(q, quat_from_axis_angle(axis, angles[m.channel_offset + k]))
        rot[i] = quat_mul(frame, q)
        by_id[m.module_id] = i
    return rot


def world_rot(world):
    return quat_from_matrix(world[:, :3, :3])


def same_rotation(a, b, atol=1e-9):
    d = np.abs(np.sum(a * b, axis=-1))
    return np.all(np.abs(d - 1.0) < atol)


@pytest.fixture(params=["aligned", "oblique"])
def skeleton(request) -> Skeleton:
    if request.param == "aligned":
        return build_skeleton()
    return build_skeleton(random_rotations(21))


def test_identity_device_pose_gives_rest_pose(skeleton):
    topo, names = build_topology()
    m = Mapping(topo, skeleton, module_names=names)
    out = np.tile([0.3, 0.1, 0.2, 0.9], (skeleton.num_joints, 1))
    m.apply(np.zeros(topo.channel_count), out)
    driven = m.driven_bones
    # everything but the hips and the clavicles (the device has no module for those)
    assert driven.sum() == skeleton.num_joints - 3
    assert not driven[skeleton.index("l_shoulder")] and not driven[skeleton.index("r_shoulder")]
    assert np.allclose(out[driven], skeleton.rest_rotations[driven])
    assert not np.allclose(out[~driven], skeleton.rest_rotations[~driven])  # untouched


def test_expected_correspondence_of_the_humanoid():
    topo, names = build_topology()
    m = Mapping(topo, build_skeleton(), module_names=names)
    got = {j.name: j.bones for j in m.joints}
    assert got["l_elbow"] == ("l_forearm",)
    assert got["r_knee"] == ("r_shin",)
    assert got["spine"] == ("spine", "chest")
    assert got["l_shoulder"] == ("l_upper_arm",)
    assert got["r_shoulder"] == ("r_upper_arm",)
    assert got["l_hip"] == ("l_thigh",)
    assert got["head"] == ("head",)
    assert m.joint_for_bone("l_foot").name == "l_ankle"


def test_bone_world_rotations_follow_the_device(skeleton):
    """For random device angles the world rotation change of each module's (last) bone equals
    the device module's world rotation change: axis remap and chains are right, whatever the
    bones' rest orientations are."""
    topo, names = build_topology()
    m = Mapping(topo, skeleton, module_names=names)
    rng = np.random.default_rng(3)
    angles = rng.uniform(-1.2, 1.2, topo.channel_count)
    local = skeleton.rest_rotations.copy()
    m.apply(angles, local)
    posed = world_rot(forward_kinematics(skeleton, local))
    rest = world_rot(forward_kinematics(skeleton, skeleton.rest_rotations))
    dev_posed = device_world_rotations(topo, angles)
    dev_rest = device_world_rotations(topo, np.zeros(topo.channel_count))
    for jm in m.joints:
        b = skeleton.index(jm.bones[-1])
        bone_delta = quat_mul(posed[b], quat_conjugate(rest[b]))
        dev_delta = quat_mul(dev_posed[jm.module_index], quat_conjugate(dev_rest[jm.module_index]))
        assert same_rotation(bone_delta, dev_delta), jm.describe()


def test_raising_the_device_shoulder_raises_the_upper_arm(skeleton):
    """The shoulder module's rotation goes to the upper arm whole (no shrug): the upper
    arm's world rotation change equals the module's, the clavicle stays at rest."""
    topo, names = build_topology()
    m = Mapping(topo, skeleton, module_names=names)
    shoulder = next(mod for mod in topo.modules if mod.module_id == 0x105)
    angles = np.zeros(topo.channel_count)
    # the universal joint's X axis (second channel) lifts the arm up and forward
    angles[shoulder.channel_offset + 1] = 1.2
    angles[shoulder.channel_offset + 2] = 0.3
    local = m.apply(angles, skeleton.rest_rotations.copy())
    world = forward_kinematics(skeleton, local)
    rest = forward_kinematics(skeleton, skeleton.rest_rotations)
    ua, clav = skeleton.index("l_upper_arm"), skeleton.index("l_shoulder")
    assert np.allclose(local[clav], skeleton.rest_rotations[clav])
    assert np.allclose(world[clav], rest[clav])
    delta = quat_mul(world_rot(world)[ua], quat_conjugate(world_rot(rest)[ua]))
    dev = device_world_rotations(topo, angles)[shoulder.index]
    dev0 = device_world_rotations(topo, np.zeros(topo.channel_count))[shoulder.index]
    assert same_rotation(delta, quat_mul(dev, quat_conjugate(dev0)))
    # the shoulder joint stays put and the whole arm swings about it by the module rotation
    elbow = skeleton.index("l_forearm")
    assert np.allclose(world[ua, :3, 3], rest[ua, :3, 3])
    swung = rest[ua, :3, 3] + quat_rotate(
        quat_mul(dev, quat_conjugate(dev0)), rest[elbow, :3, 3] - rest[ua, :3, 3]
    )
    assert np.allclose(world[elbow, :3, 3], swung)
    assert world[elbow, 1, 3] > rest[elbow, 1, 3] + 0.05  # raised


def test_one_module_still_spreads_over_a_longer_segment(skeleton):
    """Where the device has fewer modules than bones (one spine module, spine + chest), the
    module's rotation is distributed over the segment and composes to the module's."""
    topo, names = build_topology()
    m = Mapping(topo, skeleton, module_names=names)
    spine = m.joint_for_bone("chest")
    assert spine.name == "spine" and spine.bones == ("spine", "chest")
    assert np.allclose(spine.weights, [0.5, 0.5])


def test_elbow_bend_moves_the_hand_forward(skeleton):
    topo, names = build_topology()
    m = Mapping(topo, skeleton, module_names=names)
    angles = np.zeros(topo.channel_count)
    elbow = next(mod for mod in topo.modules if mod.module_id == 0x106)
    angles[elbow.channel_offset] = np.pi / 2
    local = skeleton.rest_rotations.copy()
    m.apply(angles, local)
    world = forward_kinematics(skeleton, local)
    hand = world[skeleton.index("l_hand"), :3, 3]
    # forearm (0.26 m along +X) turned 90 degrees about world -Y: now along +Z
    assert np.allclose(hand, [0.46, 1.5, 0.26], atol=1e-9)
    for name in ("l_forearm", "r_hand", "head", "l_toe"):
        j = skeleton.index(name)
        rest = forward_kinematics(skeleton, skeleton.rest_rotations)
        assert np.allclose(world[j, :3, 3], rest[j, :3, 3])


def test_chain_composes_to_the_module_rotation():
    """A device with fewer joints than bones: one twist-bend-twist drives a 4-bone chain; the
    composed local deltas of the chain equal the module rotation (the leaf takes no share)."""
    sk = Skeleton.from_world_positions(
        ["root", "a", "b", "c", "d"], [-1, 0, 1, 2, 3],
        [[0, 0, 0], [0, 0.1, 0], [0, 0.3, 0], [0, 0.5, 0], [0, 0.7, 0]],
    )  # fmt: skip
    spec = [
        ("hub", 0x1, K.HUB, None, 0xFF, [port(IDENT, (0, 0.05, 0))]),
        ("bender", 0x2, K.TWIST_BEND_TWIST, "hub", 0, [port(IDENT, (0, 0.3, 0))]),
    ]
    topo, names = build_topology(spec)
    m = Mapping(topo, sk, module_names=names)
    (jm,) = m.joints
    assert jm.bones == ("a", "b", "c", "d")
    assert np.allclose(jm.weights, [1 / 3, 1 / 3, 1 / 3, 0.0])
    angles = np.array([0.4, 0.9, -0.3])
    local = sk.rest_rotations.copy()
    m.apply(angles, local)
    composed = quat_mul(quat_mul(local[1], local[2]), local[3])
    module = device_world_rotations(topo, angles)[1]
    assert same_rotation(composed, module)
    assert np.allclose(local[4], [0, 0, 0, 1])
    # each bone takes a third of the angle about the same axis
    ang = 2 * np.arccos(np.clip(np.abs(local[1:4, 3]), 0, 1))
    assert np.allclose(ang, ang[0])


def _shuffled_spec():
    """Legs on swapped hub ports (the left-located port is now port 2) and arms on swapped
    splitter ports, so module index order differs from the humanoid's."""
    spec = []
    for s in HUMANOID:
        name, mid, kind, parent, pport, ports = s
        if name == "hub":
            ports = [port(DOWN, (-0.1, -0.05, 0)), port(IDENT, (0, 0.1, 0)),
                     port(DOWN, (0.1, -0.05, 0))]  # fmt: skip
        elif name == "chest":
            ports = [port(RIGHT, (-0.15, 0.15, 0)), port(LEFT, (0.15, 0.15, 0)),
                     port(IDENT, (0, 0.2, 0))]  # fmt: skip
        remap = {
            ("hub", 0): 1, ("hub", 1): 2, ("hub", 2): 0,
            ("chest", 0): 2, ("chest", 1): 1, ("chest", 2): 0,
        }  # fmt: skip
        if parent in ("hub", "chest"):
            pport = remap[(parent, pport)]
        spec.append((name, mid, kind, parent, pport, ports))
    return spec


@pytest.mark.parametrize("names", ["true", "none", "lying"])
def test_shuffled_assembly_maps_by_geometry(names):
    topo, real_names = build_topology(_shuffled_spec())
    order = [real_names[mod.module_id] for mod in topo.modules]
    assert order.index("r_hip") < order.index("l_hip")  # different order than the skeleton
    module_names = {
        "true": real_names,
        "none": None,
        "lying": {
            k: v.replace("l_", "x_").replace("r_", "l_").replace("x_", "r_")
            for k, v in real_names.items()
        },  # fmt: skip
    }[names]
    m = Mapping(topo, build_skeleton(), module_names=module_names)
    got = {real_names[j.module_id]: j.bones for j in m.joints}
    assert got["l_hip"] == ("l_thigh",)
    assert got["r_hip"] == ("r_thigh",)
    assert got["l_elbow"] == ("l_forearm",)
    assert got["r_wrist"] == ("r_hand",)
    assert got["neck"] == ("neck",)
    assert got["spine"] == ("spine", "chest")


def test_toml_override_wins(tmp_path):
    topo, names = build_topology()
    sk = build_skeleton()
    f = tmp_path / "mapping.toml"
    f.write_text(
        "[joints.l_elbow]\n"
        'target = "l_hand"\n'
        'axes = ["z", "y", "-x"]\n'
        "sign = -1\n"
        "offset_deg = 10\n"
        "gain = 2.0\n"
        "limits_deg = [-30, 30]\n"
        '[joints."0x00000101"]\n'
        'chain = ["spine"]\n'
        "[joints.l_wrist]\n"
        "enabled = false\n"
    )
    ov = load_mapping_file(f)
    m = Mapping(topo, sk, ov, module_names=names)
    by = {j.name: j for j in m.joints}
    assert by["l_elbow"].bones == ("l_hand",) and by["l_elbow"].source == "file"
    assert by["l_elbow"].axes == ("z", "y", "-x")
    assert by["spine"].bones == ("spine",)
    assert "l_wrist" not in by and 0x107 in m.unmapped_modules
    elbow = next(mod for mod in topo.modules if mod.module_id == 0x106)
    angles = np.zeros(topo.channel_count)
    angles[elbow.channel_offset] = np.radians(5)
    # -1 * 2 * 5 + 10 = 0 degrees; then 40 degrees -> -80 + 10 = -70 -> clipped to -30
    assert np.allclose(m.mapped_angles(angles)[elbow.channel_offset], 0.0)
    angles[elbow.channel_offset] = np.radians(40)
    assert np.isclose(m.mapped_angles(angles)[elbow.channel_offset], np.radians(-30))
    local = sk.rest_rotations.copy()
    m.apply(angles, local)
    # device X -> bone z: rotation about the hand's z by -30 degrees
    expect = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(-30))
    assert same_rotation(local[sk.index("l_hand")], expect)
    assert np.allclose(local[sk.index("chest")], [0, 0, 0, 1])  # the spine chain lost chest


@pytest.mark.parametrize(
    "text, expect",
    [
        ("[joints.l_elbow\ntarget = 'x'\n", "not valid TOML"),
        ("[joints.l_elbow]\ntarget = 'l_elbo'\n", "no bone 'l_elbo'"),
        ("[joints.l_elbow]\naxes = ['x', 'x', 'y']\n", "twice"),
        ("[joints.l_elbow]\naxes = ['x', 'w', 'y']\n", "not an axis"),
        ("[joints.l_elbow]\nsign = 2\n", "must be 1 or -1"),
        ("[joints.l_elbow]\nlimits_deg = [30, -30]\n", "lo < hi"),
        ("[joints.l_elbow]\ntarget = 'l_hand'\nchain = ['l_hand']\n", "not both"),
        ("[joints.l_elbow]\ngain = [1, 2]\n", "has 1 axes but 2 values"),
        ("[joints.l_elbow]\ncolour = 'red'\n", "unknown key"),
        ("[joints.spine]\nchain = ['spine', 'neck']\n", "is not a child of"),
        ("[joint.l_elbow]\n", "unknown top-level"),
    ],
)
def test_bad_mapping_file_names_the_file_line_and_key(tmp_path, text, expect):
    f = tmp_path / "bad.toml"
    f.write_text("# my mapping\n\n" + text)
    topo, names = build_topology()
    with pytest.raises(ConfigError) as err:
        Mapping(topo, build_skeleton(), load_mapping_file(f), module_names=names)
    msg = str(err.value)
    assert str(f) in msg and expect in msg, msg
    if "TOML" not in expect and "top-level" not in expect:
        assert f"{f}:3" in msg or f"{f}:4" in msg or f"{f}:5" in msg, msg


def test_missing_mapping_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_mapping_file(tmp_path / "nope.toml")


def test_override_for_an_absent_module_is_a_warning():
    topo, names = build_topology()
    ov = parse_mapping_text('[joints."0x0000BEEF"]\ntarget = "head"\n', "m.toml")
    m = Mapping(topo, build_skeleton(), ov, module_names=names)
    assert any("0x0000BEEF" in w for w in m.warnings)


def test_rebuilt_mapping_for_a_partial_device_keeps_sides():
    """Unplugging the left arm: the right arm still maps to r_*, l_* bones are not driven."""
    spec = [s for s in HUMANOID if not s[0].startswith("l_") or "hip" in s[0] or "knee" in s[0]
            or "ankle" in s[0]]  # fmt: skip
    topo, names = build_topology(spec, generation=2)
    sk = build_skeleton()
    m = Mapping(topo, sk, module_names=None)
    got = {names[j.module_id]: j.bones for j in m.joints}
    assert got["r_elbow"] == ("r_forearm",)
    assert not m.driven_bones[sk.index("l_forearm")]


def test_to_toml_round_trips():
    topo, names = build_topology()
    sk = build_skeleton()
    m = Mapping(topo, sk, module_names=names)
    again = Mapping(topo, sk, parse_mapping_text(m.to_toml(), "gen.toml"), module_names=names)
    assert [j.bones for j in again.joints] == [j.bones for j in m.joints]
    rng = np.random.default_rng(0)
    angles = rng.uniform(-1, 1, topo.channel_count)
    a = m.apply(angles, sk.rest_rotations.copy())
    b = again.apply(angles, sk.rest_rotations.copy())
    assert np.allclose(a, b)


def test_apply_checks_the_channel_count():
    topo, names = build_topology()
    m = Mapping(topo, build_skeleton(), module_names=names)
    with pytest.raises(ValueError, match="expected"):
        m.apply(np.zeros(5), np.zeros((21, 4)))
    assert quat_rotate  # imported helpers used above


def test_device_rotation_override_turns_the_hub():
    """A hub mounted facing backwards ([device] rotation_deg = [0, 180, 0]): its +X ports are
    the character's right."""
    topo, names = build_topology()
    ov = parse_mapping_text("[device]\nrotation_deg = [0, 180, 0]\n", "m.toml")
    m = Mapping(topo, build_skeleton(), ov, module_names=None)
    got = {names[j.module_id]: j.bones for j in m.joints}
    assert got["l_elbow"] == ("r_forearm",) and got["l_hip"] == ("r_thigh",)


def test_default_character_correspondence():
    from rig.formats import default_character

    sk = default_character().skeleton
    topo, names = build_topology()
    m = Mapping(topo, sk, module_names=None)
    got = {names[j.module_id]: j.bones for j in m.joints}
    assert got["l_elbow"] == ("l_forearm",) and got["r_knee"] == ("r_shin",)
    assert got["head"] == ("head",) and got["neck"] == ("neck",)
    out = m.apply(np.zeros(topo.channel_count), sk.rest_rotations.copy())
    assert np.allclose(out, sk.rest_rotations)


def test_more_modules_than_bones_and_passive_modules():
    """A left arm built from separate twist, bend, twist modules plus an extension and a
    terminal: more device joints than bones. Modules sharing a bone compose in chain order, so
    the bone follows the most downstream module of its group; passive modules change nothing."""
    spec = [s for s in HUMANOID if s[0] not in ("l_shoulder", "l_elbow", "l_wrist")]
    spec += [
        ("l_sh_twist", 0x201, K.TWIST, "chest", 1, [port(IDENT, (0, 0.02, 0))]),
        ("l_sh_bend", 0x202, K.BEND, "l_sh_twist", 0, [port(IDENT, (0, 0.02, 0))]),
        ("l_sh_twist2", 0x203, K.TWIST, "l_sh_bend", 0, [port(IDENT, (0, 0.1, 0))]),
        ("l_ext", 0x204, K.EXTENSION, "l_sh_twist2", 0, [port(IDENT, (0, 0.14, 0))]),
        ("l_elbow", 0x205, K.BEND, "l_ext", 0, [port(IDENT, (0, 0.26, 0))]),
        ("l_wrist", 0x206, K.TWIST, "l_elbow", 0, [port(IDENT, (0, 0.08, 0))]),
        ("l_end", 0x207, K.TERMINAL, "l_wrist", 0, []),
    ]
    topo, names = build_topology(spec)
    sk = build_skeleton(random_rotations(21, seed=11))
    m = Mapping(topo, sk, module_names=names)
    by_bone: dict[str, list] = {}
    for jm in m.joints:
        by_bone.setdefault(jm.bones[-1], []).append(jm)
    got = {names[j.module_id]: j.bones for j in m.joints}
    assert got["l_elbow"] == ("l_forearm",) and got["l_wrist"] == ("l_hand",)
    assert {got["l_sh_twist"][-1], got["l_sh_bend"][-1], got["l_sh_twist2"][-1]} <= {
        "l_shoulder",
        "l_upper_arm",
    }
    rng = np.random.default_rng(8)
    angles = rng.uniform(-1.0, 1.0, topo.channel_count)
    local = m.apply(angles, sk.rest_rotations.copy())
    posed = world_rot(forward_kinematics(sk, local))
    rest = world_rot(forward_kinematics(sk, sk.rest_rotations))
    dev_posed = device_world_rotations(topo, angles)
    dev_rest = device_world_rotations(topo, np.zeros(topo.channel_count))
    for bone, jms in by_bone.items():
        b = sk.index(bone)
        last = max(jms, key=lambda j: j.module_index).module_index
        bone_delta = quat_mul(posed[b], quat_conjugate(rest[b]))
        dev_delta = quat_mul(dev_posed[last], quat_conjugate(dev_rest[last]))
        assert same_rotation(bone_delta, dev_delta), bone
    out = m.apply(np.zeros(topo.channel_count), sk.rest_rotations.copy())
    assert np.allclose(out, sk.rest_rotations)


def test_the_simulated_humanoid_drives_the_default_character():
    """The real assembly file (firmware/sim/assemblies/humanoid.json) on the default
    character: expected bones, identity pose -> rest pose, bones follow the modules."""
    from rig.formats import default_character
    from tests.support.humanoid import topology_from_assembly

    sk = default_character().skeleton
    topo, names = topology_from_assembly()
    for module_names in (names, None):
        m = Mapping(topo, sk, module_names=module_names)
        got = {names[j.module_id]: j.bones for j in m.joints}
        assert got == {
            "spine": ("spine", "chest"),
            "neck": ("neck",),
            "head": ("head",),
            "l_shoulder": ("l_upper_arm",),
            "l_elbow": ("l_forearm",),
            "l_wrist": ("l_hand",),
            "r_shoulder": ("r_upper_arm",),
            "r_elbow": ("r_forearm",),
            "r_wrist": ("r_hand",),
            "l_hip": ("l_thigh",),
            "l_knee": ("l_shin",),
            "l_ankle": ("l_foot", "l_toe"),
            "r_hip": ("r_thigh",),
            "r_knee": ("r_shin",),
            "r_ankle": ("r_foot", "r_toe"),
        }
    out = m.apply(np.zeros(topo.channel_count), sk.rest_rotations.copy())
    assert np.allclose(out, sk.rest_rotations)
    angles = np.random.default_rng(2).uniform(-1, 1, topo.channel_count)
    local = m.apply(angles, sk.rest_rotations.copy())
    posed = world_rot(forward_kinematics(sk, local))
    rest = world_rot(forward_kinematics(sk, sk.rest_rotations))
    dev_posed = device_world_rotations(topo, angles)
    dev_rest = device_world_rotations(topo, np.zeros(topo.channel_count))
    for jm in m.joints:
        b = sk.index(jm.bones[-1])
        assert same_rotation(
            quat_mul(posed[b], quat_conjugate(rest[b])),
            quat_mul(dev_posed[jm.module_index], quat_conjugate(dev_rest[jm.module_index])),
        ), jm.describe()


def test_to_toml_round_trips_names_that_need_escaping():
    """Bone names come from users' files: quotes, backslashes and dots must survive."""
    import dataclasses

    topo, names = build_topology()
    plain = build_skeleton()
    odd = tuple(f'rig\\"{n}".L' for n in plain.names)
    sk = dataclasses.replace(plain, names=odd)
    m = Mapping(topo, sk, module_names=names)
    assert any(len(j.bones) > 1 for j in m.joints)  # chains and weights are written too
    again = Mapping(topo, sk, parse_mapping_text(m.to_toml(), "gen.toml"), module_names=names)
    assert [j.bones for j in again.joints] == [j.bones for j in m.joints]
    assert all(b in odd for j in again.joints for b in j.bones)
