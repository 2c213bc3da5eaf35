"""Mapping for any skeleton: each assembly of the library against a procedural character of the
same shape (rig/formats/creatures.py), from the automatic correspondence to the live pose.

The expected poses are built from geometry: the world axis of a module's joint comes from the
port rotations of the assembly file (the device's zero pose), and the character's joints below
the bone that module should drive turn about that axis; the mapping code is not used to make
them.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from firmware import ASSEMBLIES_DIR
from rig.character import Character
from rig.correspondence import hint_tokens, name_side
from rig.formats.creatures import creature_character, creature_skeleton
from rig.formats.retarget import joint_role
from rig.live import LivePipeline, close_device, open_device, sim_module_names
from rig.mapping import Mapping
from rig.mapping_file import parse_mapping_text
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import quat_from_axis_angle, quat_mul, quat_rotate
from tests.support.cli import rig
from tests.support.humanoid import K, build_topology, port, rot_z, topology_from_assembly

# assembly -> {module name: the first bone it must drive}
EXPECTED = {
    "quadruped": {
        "spine": "spine", "neck": "neck", "head": "head",
        "l_shoulder": "upper_arm.L", "l_elbow": "forearm.L", "l_wrist": "hand.L",
        "r_shoulder": "upper_arm.R", "r_elbow": "forearm.R", "r_wrist": "hand.R",
        "l_hip": "thigh.L", "l_knee": "shin.L", "l_ankle": "foot.L",
        "r_hip": "thigh.R", "r_knee": "shin.R", "r_ankle": "foot.R",
        "tail_1": "tail.001", "tail_2": "tail.002", "tail_3": "tail.003", "tail_4": "tail.004",
    },
    "snake": {f"seg_{k:02d}": f"body_{k:02d}" for k in range(1, 13)},
    "arm": {
        "shoulder": "mixamorig:RightArm", "elbow": "mixamorig:RightForeArm",
        "wrist_twist": "mixamorig:RightHand", "wrist_bend": "mixamorig:RightHand",
        "finger_a_1": "mixamorig:RightHandThumb1", "finger_a_2": "mixamorig:RightHandThumb2",
        "finger_b_1": "mixamorig:RightHandIndex1", "finger_b_2": "mixamorig:RightHandIndex2",
    },
    "tree": {
        "trunk": "trunk", "stem_2": "stem_2", "stem_3": "stem_3",
        "crown_1": "crown_0", "crown_2": "crown_1",
        "l_twig_1": "l_twig_0", "l_twig_2": "l_twig_1",
        "r_twig_1": "r_twig_0", "r_twig_2": "r_twig_1",
        **{f"{s}_branch_{lv}_{k}": f"{s}_branch_{lv}_{k - 1}"
           for s in "lr" for lv in (1, 2) for k in (1, 2, 3)},
        **{f"{s}_root_{k}": f"{s}_root_{'abc'[k - 1]}" for s in "lr" for k in (1, 2, 3)},
    },
}  # fmt: skip

# assembly -> the scripted motion: (module, angle rad, bone it turns), one-axis modules
MOTIONS = {
    "quadruped": [("l_knee", 0.6, "shin.L"), ("tail_2", 0.5, "tail.002")],
    "snake": [("seg_03", 0.4, "body_03"), ("seg_08", -0.5, "body_08")],
    "arm": [("elbow", 0.7, "mixamorig:RightForeArm"), ("finger_a_1", 0.3, "mixamorig:RightHandThumb1")],
    "tree": [("l_branch_1_2", 0.5, "l_branch_1_1"), ("r_root_2", 0.4, "r_root_b")],
}  # fmt: skip

# assembly -> the module whose subtree is unplugged and plugged back
SUBTREES = {"quadruped": "tail_2", "snake": "seg_07", "arm": "palm", "tree": "stem_2"}


@pytest.mark.parametrize("shape", sorted(EXPECTED))
def test_the_mapping_matches_a_character_of_the_same_shape(shape):
    topo, names = topology_from_assembly(ASSEMBLIES_DIR / f"{shape}.json")
    m = Mapping(topo, creature_skeleton(shape), module_names=names)
    got = {names[j.module_id]: j.bones[0] for j in m.joints}
    assert got == EXPECTED[shape]
    assert m.unmapped_modules == () and m.unmatched_modules == () and m.warnings == ()
    assert all(j.reason for j in m.joints)


# ------------------------------------------------------------------ geometry of the device


def module_world_axes(shape: str) -> dict[str, np.ndarray]:
    """module name -> (A, 3) world directions of its joint axes in the zero pose: each axis
    in the module's up-link port frame, the product of the port rotations from the hub."""
    doc = json.loads((ASSEMBLIES_DIR / f"{shape}.json").read_text())
    out: dict[str, np.ndarray] = {}

    def visit(node: dict, frame: np.ndarray) -> None:
        axes = [np.eye(3)["XYZ".index(a["axis"])] for a in node.get("axes", [])]
        out[node["name"]] = np.array([quat_rotate(frame, a) for a in axes]).reshape(-1, 3)
        for child in node.get("children", []):
            q = np.asarray(node["ports"][child["port"]]["rotation"], dtype=np.float64)
            visit(child, quat_mul(frame, q / np.linalg.norm(q)))

    visit(doc["root"], np.array([0.0, 0.0, 0.0, 1.0]))
    return out


def expected_positions(sk: Skeleton, shape: str) -> np.ndarray:
    """Rest joint positions (J, 3) with, for each scripted module, the joints below its bone
    turned by its angle about its world axis at the bone's joint (the motion gives joint
    angles: a sensor's polarity and zero are the firmware's and the driver's business)."""
    axes = module_world_axes(shape)
    pos = forward_kinematics(sk, sk.rest_rotations)[:, :3, 3].copy()
    # downstream turns first, in the rest pose; an upstream turn then carries them along
    for module, angle, bone in sorted(MOTIONS[shape], key=lambda m: -depth(sk, sk.index(m[2]))):
        b = sk.index(bone)
        q = quat_from_axis_angle(axes[module][0], angle)
        pivot = pos[b].copy()
        for j in range(sk.num_joints):
            if is_below(sk, j, b) and j != b:
                pos[j] = pivot + quat_rotate(q, pos[j] - pivot)
    return pos


def depth(sk: Skeleton, j: int) -> int:
    return 0 if sk.parents[j] < 0 else 1 + depth(sk, int(sk.parents[j]))


def is_below(sk: Skeleton, j: int, b: int) -> bool:
    while j >= 0:
        if j == b:
            return True
        j = int(sk.parents[j])
    return False


def wait_for(live: LivePipeline, predicate, timeout_s: float = 10.0):  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while True:
        frame = live.update()
        if predicate(frame) or time.monotonic() > deadline:
            return frame
        time.sleep(0.01)


@pytest.fixture(scope="module")
def characters() -> dict[str, Character]:
    """The creatures rigged by bone heat (mesh and weights: what `rig view` would show)."""
    return {shape: creature_character(shape) for shape in MOTIONS}


@pytest.mark.parametrize("shape", sorted(MOTIONS))
def test_scripted_motion_moves_the_expected_bones_and_hot_plug_remaps(characters, shape):
    character = characters[shape]
    sk = character.skeleton
    motion = {"modules": {m: [[0.0, [a]], [60.0, [a]]] for m, a, _ in MOTIONS[shape]}}
    driver, sim = open_device("mock", motion=motion, assembly=shape)
    try:
        a = sim.assembly
        live = LivePipeline(character, driver, module_names=sim_module_names(sim), pins={})
        f = wait_for(live, lambda f: f.status.state == "streaming" and f.sample is not None)
        assert f.status.num_modules == len(a.modules)
        f = wait_for(live, lambda f: False, timeout_s=0.4)  # the filter settles
        expect = expected_positions(sk, shape)
        got = f.joint_world[:, :3, 3]
        moved = np.linalg.norm(expect - forward_kinematics(sk, sk.rest_rotations)[:, :3, 3], axis=1)
        assert moved.max() > 0.02  # the motion really moves joints
        assert np.allclose(got, expect, atol=3e-3), np.abs(got - expect).max(axis=1)
        # the mesh follows (skinned with our own weights)
        assert np.allclose(f.palette, f.joint_world @ sk.inverse_bind, atol=1e-5)
        first = {names_of(live, j): j.bones for j in live.mapping.joints}

        # unplug a subtree: the mapping drops its modules and holds their bones
        root = a.by_name(SUBTREES[shape])
        gone = {m.name for m in a.modules if _below(a, m.module_id, root.module_id) and m.axes}
        sub = sim.detach(root.module_id)
        f = wait_for(live, lambda f: f.status.num_modules == len(sim.assembly.modules))
        assert f.status.num_modules == len(sim.assembly.modules)
        now = {names_of(live, j): j.bones for j in live.mapping.joints}
        assert set(now) == set(first) - gone and all(now[k] == first[k] for k in now)
        for name in gone:
            for bone in first[name]:
                assert not live.mapping.driven_bones[sk.index(bone)]

        # plug it back: the same modules drive the same bones again
        sim.attach(root.parent_id, root.parent_port, sub)
        f = wait_for(live, lambda f: f.status.num_modules == len(a.modules))
        assert f.status.num_modules == len(a.modules)
        assert {names_of(live, j): j.bones for j in live.mapping.joints} == first
        f = wait_for(live, lambda f: False, timeout_s=0.4)
        assert np.allclose(f.joint_world[:, :3, 3], expect, atol=3e-3)
    finally:
        close_device(driver, sim)


def names_of(live: LivePipeline, j) -> str:  # noqa: ANN001
    return live.mapping.module_names.get(j.module_id) or str(j.module_id)


def _below(a, module_id: int, root_id: int) -> bool:  # noqa: ANN001
    while module_id:
        if module_id == root_id:
            return True
        module_id = a.module(module_id).parent_id
    return False


# ------------------------------------------------------------------ more or fewer modules


def test_extra_arms_are_reported_and_unused_not_a_crash():
    # the quadruped's device on the snake: only the tail has a partner
    topo, names = topology_from_assembly(ASSEMBLIES_DIR / "quadruped.json")
    m = Mapping(topo, creature_skeleton("snake"), module_names=names)
    got = {names[j.module_id] for j in m.joints}
    assert got == {"tail_1", "tail_2", "tail_3", "tail_4"}
    legs = {"l_hip", "l_knee", "r_shoulder", "spine", "head"}
    assert legs <= {names[i] for i in m.unmatched_modules}
    assert set(m.unmatched_modules) == set(m.unmapped_modules)
    assert any("match no part of the character" in w and "l_hip" in w for w in m.warnings)
    out = m.apply(
        np.ones(topo.channel_count) * 0.1, creature_skeleton("snake").rest_rotations.copy()
    )
    assert np.all(np.isfinite(out))
    # a file that gives an unmatched module bones silences it
    text = '[joints.l_hip]\ntarget = "head"\n'
    m2 = Mapping(topo, creature_skeleton("snake"), parse_mapping_text(text, "f.toml"), names)
    assert "l_hip" not in {names[i] for i in m2.unmatched_modules}
    assert m2.joint_for_bone("head") is not None


def test_a_branching_device_on_a_chain_skeleton_maps_its_best_arm():
    # the humanoid's hub has three arms, the snake has no branch: the hub sits at its root
    topo, names = topology_from_assembly(ASSEMBLIES_DIR / "humanoid.json")
    m = Mapping(topo, creature_skeleton("snake"), module_names=names)
    assert len(m.joints) >= 3 and m.driven_bones.sum() >= 3


def test_fewer_modules_than_bones_distribute_over_the_bones_between():
    # one spine module for spine + spine.001 + chest: equal shares of its rotation
    topo, names = topology_from_assembly(ASSEMBLIES_DIR / "quadruped.json")
    sk = creature_skeleton("quadruped")
    m = Mapping(topo, sk, module_names=names)
    spine = next(j for j in m.joints if names[j.module_id] == "spine")
    assert spine.bones == ("spine", "spine.001", "chest")
    assert np.allclose(spine.weights, 1 / 3)


# ------------------------------------------------------------------ names are hints


SCHEMES = {
    "mixamo": ("mixamorig:LeftArm", "mixamorig:RightArm"),
    "cmu": ("lhumerus", "rhumerus"),
    "unity": ("LeftUpperArm", "RightUpperArm"),
    "vrm": ("leftUpperArm", "rightUpperArm"),
    "blender": ("upper_arm.L", "upper_arm.R"),
}


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_bone_names_of_common_schemes_break_a_geometric_tie(scheme):
    """Two arms of exactly the same rest geometry (both straight up from the hub) can only be
    told apart by names: the device's l_arm goes to the scheme's left arm even when the
    skeleton lists the right arm first."""
    left, right = SCHEMES[scheme]
    assert joint_role(left) == "l_upper_arm" and joint_role(right) == "r_upper_arm"
    assert name_side([left], hint_tokens) == 1 and name_side([right], hint_tokens) == -1
    up = rot_z(0.0)
    spec = [
        ("hub", 0x10, K.HUB, None, 0xFF, [port(up, (0, 0.1, 0)), port(up, (0, 0.1, 0))]),
        ("l_arm", 0x11, K.BEND, "hub", 0, [port(up, (0, 0.3, 0))]),
        ("r_arm", 0x12, K.BEND, "hub", 1, [port(up, (0, 0.3, 0))]),
    ]
    topo, names = build_topology(spec)
    sk = Skeleton.from_world_positions(
        ["hips", right, f"{right}_end", left, f"{left}_end"],
        [-1, 0, 1, 0, 3],
        [[0, 0, 0], [0, 0.1, 0], [0, 0.4, 0], [0, 0.1, 0], [0, 0.4, 0]],
    )
    m = Mapping(topo, sk, module_names=names)
    got = {names[j.module_id]: j.bones[0] for j in m.joints}
    assert got == {"l_arm": left, "r_arm": right}


def test_names_are_never_required():
    # the quadruped with every bone renamed to a number maps the same bones
    sk = creature_skeleton("quadruped")
    plain = Skeleton.from_world_positions(
        [f"b{i}" for i in range(sk.num_joints)],
        sk.parents,
        forward_kinematics(sk, sk.rest_rotations)[:, :3, 3],
    )
    topo, names = topology_from_assembly(ASSEMBLIES_DIR / "quadruped.json")
    named = Mapping(topo, sk, module_names=names)
    anonymous = Mapping(topo, plain)  # and no module names either
    assert [j.bones for j in anonymous.joints] == [
        tuple(f"b{sk.index(b)}" for b in j.bones) for j in named.joints
    ]


# ------------------------------------------------------------------ rig mapping


def test_rig_mapping_writes_an_editable_file_and_checks_one(tmp_path):
    from rig.formats.skeleton_file import skeleton_to_dict

    skeleton_file = tmp_path / "arm.json"
    skeleton_file.write_text(json.dumps(skeleton_to_dict(creature_skeleton("arm"))))
    out = tmp_path / "arm.toml"
    proc = rig("mapping", skeleton_file, "--mock", "--assembly", "arm", "-o", out, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "8 joint modules drive" in proc.stdout and str(out) in proc.stdout
    text = out.read_text()
    # a comment before every entry says why it was chosen
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("[joints."):
            assert lines[i - 1].startswith("# "), line
    assert "pairs with mixamorig:RightArm" in text and "compose on it" in text
    # it reads back as the same mapping (the two wrist modules still compose on the hand)
    topo, names = topology_from_assembly(ASSEMBLIES_DIR / "arm.json")
    auto = Mapping(topo, creature_skeleton("arm"), module_names=names)
    again = Mapping(topo, creature_skeleton("arm"), parse_mapping_text(text, str(out)), names)
    assert [j.bones for j in again.joints] == [j.bones for j in auto.joints]
    assert all(j.source == "file" for j in again.joints)

    # --check: the full file maps every module
    proc = rig("mapping", skeleton_file, "--mock", "--assembly", "arm", "--check", out)
    assert proc.returncode == 0, proc.stderr
    assert "every module maps" in proc.stdout
    # a file that disables the fingers and names a module that is not there
    partial = tmp_path / "partial.toml"
    partial.write_text(
        '[joints.elbow]\ntarget = "mixamorig:RightForeArm"\n\n[joints.claw]\nsign = -1\n'
    )
    proc = rig("mapping", skeleton_file, "--mock", "--assembly", "arm", "--check", partial)
    assert proc.returncode == 1, proc.stderr
    assert "1 module(s) mapped by the file, 7 automatically" in proc.stdout
    assert "no joint module 'claw' is plugged in" in proc.stdout
    # the existing output is not overwritten without --force; errors are one line
    proc = rig("mapping", skeleton_file, "--mock", "-o", out)
    assert (
        proc.returncode == 2
        and proc.stderr.strip() == f"rig: error: {out}: exists; pass --force to overwrite it"
    )
    proc = rig("mapping", skeleton_file)
    assert proc.returncode == 2 and "give an armature PORT or --mock" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_rig_view_shows_the_assemblys_shape_and_needs_mock_for_it():
    from rig.commands import view as view_command

    assert view_command._load_character(None, "snake").skeleton.names[1] == "body_01"
    assert (
        view_command._load_character(None, "humanoid").name
        == view_command._load_character(None).name
    )
    proc = rig("view", "--assembly", "snake", "--offscreen", "--frames", "1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "rig: error: --assembly chooses the simulated armature's modules: add --mock"
    )
