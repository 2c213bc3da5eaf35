"""The library of assemblies (firmware/sim/assemblies/) and the refusal of impossible ones:
host-side parsing only (the firmware runs them in tests/firmware/test_assembly_streams.py)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from device.messages import MAX_CHANNELS, MAX_MODULES
from device.sim.assembly import (
    Assembly,
    AssemblyError,
    assembly_names,
    check_subtree,
    load_assembly,
)
from tests.support.cli import rig

LIBRARY = ("arm", "humanoid", "quadruped", "snake", "tree")


def joint_chain(a: Assembly, first: str) -> list[str]:
    """Names of the jointed modules from `first` down its single-child chain."""
    out = []
    m = a.by_name(first)
    while True:
        if m.axes:
            out.append(m.name)
        kids = a.children(m.module_id)
        if len(kids) != 1:
            return out
        m = kids[0]


def splitter_depth(a: Assembly) -> int:
    """The most splitters on one path from the hub to a module."""
    by_id = {m.module_id: m for m in a.modules}
    best = 0
    for m in a.modules:
        n, node = 0, m
        while True:
            n += node.kind_name == "SPLITTER"
            if not node.parent_id:
                break
            node = by_id[node.parent_id]
        best = max(best, n)
    return best


def test_the_library_is_every_shipped_file():
    assert tuple(assembly_names()) == LIBRARY
    for name in LIBRARY:
        a = load_assembly(name)
        assert a.name == name
        assert len(a.modules) <= MAX_MODULES and a.channel_count <= MAX_CHANNELS


def test_quadruped_has_spine_neck_head_four_legs_and_a_tail():
    a = load_assembly("quadruped")
    hub = a.modules[0]
    arms = {a.module(m.module_id).name for m in a.children(hub.module_id)}
    assert arms == {"spine", "l_hip", "r_hip", "tail_1"}
    chest = a.by_name("chest")
    assert chest.kind_name == "SPLITTER"
    assert {m.name for m in a.children(chest.module_id)} == {"neck", "l_shoulder", "r_shoulder"}
    assert joint_chain(a, "neck") == ["neck", "head"]
    for leg in ("l_hip", "r_hip"):
        assert len(joint_chain(a, leg)) == 3
    for leg in ("l_shoulder", "r_shoulder"):
        assert len(joint_chain(a, leg)) == 3
    assert joint_chain(a, "tail_1") == ["tail_1", "tail_2", "tail_3", "tail_4"]


def test_snake_is_one_long_chain():
    a = load_assembly("snake")
    chain = joint_chain(a, "seg_01")
    assert len(chain) >= 8 and len(chain) == sum(1 for m in a.modules if m.axes)
    assert max(m.depth for m in a.modules) == len(a.modules) - 1  # no branch anywhere


def test_arm_ends_in_a_two_finger_gripper():
    a = load_assembly("arm")
    assert joint_chain(a, "shoulder") == ["shoulder", "elbow", "wrist_twist", "wrist_bend"]
    palm = a.by_name("palm")
    fingers = a.children(palm.module_id)
    assert palm.kind_name == "SPLITTER" and len(fingers) == 2
    for f in fingers:
        assert len(joint_chain(a, f.name)) == 2


def test_tree_is_three_splitters_deep_and_the_largest():
    a = load_assembly("tree")
    assert splitter_depth(a) == 3
    others = [load_assembly(n) for n in LIBRARY if n != "tree"]
    assert all(a.channel_count > o.channel_count for o in others)
    assert all(len(a.modules) > len(o.modules) for o in others)


# ------------------------------------------------------------------ impossible assemblies


def write(tmp_path: Path, doc: dict) -> Path:
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(doc))
    return f


def node_named(doc: dict, name: str) -> dict:
    stack = [doc["root"]]
    while stack:
        n = stack.pop()
        if n.get("name") == name:
            return n
        stack.extend(n.get("children", []))
    raise KeyError(name)


def with_cycle(doc: dict) -> None:
    node_named(doc, "head")["id"] = node_named(doc, "spine")["id"]  # the head is the spine


def with_missing_port(doc: dict) -> None:
    node_named(doc, "l_knee")["port"] = 2  # a BEND has one port


def with_duplicate(doc: dict) -> None:
    node_named(doc, "r_knee")["id"] = node_named(doc, "l_knee")["id"]


def with_too_many_channels(doc: dict) -> None:
    # a long left leg of twist-universal-twist modules: 4 channels each
    leg = node_named(doc, "l_hip")
    node = leg
    for i in range(30):
        child = {"port": 0, "id": 5000 + i, "name": f"extra_{i}", "kind": "TWIST_UNIVERSAL_TWIST",
                 "ports": [{}]}  # fmt: skip
        node["children"] = [child]
        node = child


@pytest.mark.parametrize(
    "change, words",
    [
        (with_cycle, ["module 101 ('head')", "below itself", "cycle", "module 101 ('spine')"]),
        (
            with_missing_port,
            ["module 130 ('l_hip')", "no port 2", "1 port", "module 131 ('l_knee')"],
        ),
        (with_duplicate, ["module id 131 appears twice", "'r_knee'", "'l_knee'", "own id"]),
        (with_too_many_channels, ["module 50", "channels to 1", f"the {MAX_CHANNELS} one SAMPLE"]),
    ],
    ids=["cycle", "missing-port", "duplicate-id", "too-many-channels"],
)
def test_impossible_assembly_names_the_file_module_and_rule(tmp_path, change, words):
    doc = load_assembly("humanoid").to_json()
    change(doc)
    f = write(tmp_path, doc)
    with pytest.raises(AssemblyError) as err:
        load_assembly(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    # the same from the command line: one line, no traceback, exit status 2
    proc = rig("sim", "--assembly", str(f), timeout=60, stdin="")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip() == f"rig: error: {msg}"


def test_a_subtree_that_repeats_a_plugged_module_is_refused_by_name():
    a = load_assembly("quadruped")
    tail = a.subtree(a.by_name("tail_1").module_id)
    taken = {m.module_id: m.name for m in a.modules}
    with pytest.raises(AssemblyError, match=r"appears twice \(module 260 \('tail_1'\) and "):
        check_subtree(copy.deepcopy(tail), taken)


@pytest.mark.parametrize("name", LIBRARY)
def test_every_subtree_of_every_assembly_unplugs_and_plugs_back(name):
    """The simulator's bookkeeping of hot plug (before the firmware is involved: not started;
    tests/firmware/test_assembly_streams.py runs a subtree of each through the firmware)."""
    from device.sim import SimulatedArmature

    sim = SimulatedArmature(assembly=name, register=False)
    try:
        original = [(m.module_id, m.parent_id, m.parent_port) for m in sim.assembly.modules]
        for m in sim.assembly.modules[1:]:
            sub = sim.detach(m.module_id)
            left = {x.module_id for x in sim.assembly.modules}
            assert m.module_id not in left and m.parent_id in left
            sim.attach(m.parent_id, m.parent_port, sub)
            now = [(x.module_id, x.parent_id, x.parent_port) for x in sim.assembly.modules]
            assert now == original, m.name
    finally:
        sim.stop()
