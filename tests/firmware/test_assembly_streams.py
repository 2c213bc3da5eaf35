"""Every assembly of the library under the real firmware (MicroPython): the topology it reports,
a 1 kHz stream without loss, and hot plug of a subtree (the messages on the wire)."""

from __future__ import annotations

import pytest

from device.messages import (
    Attached,
    Detached,
    ModuleInfo,
    SampleMessage,
    StartStream,
    StopStream,
    TopologyBegin,
    TopologyEnd,
)
from device.sim.assembly import load_assembly

# assembly -> a module whose subtree is unplugged and plugged back (a branch with a splitter
# where the assembly has one below the hub)
SUBTREES = {
    "humanoid": "chest",
    "quadruped": "tail_1",
    "snake": "seg_07",
    "arm": "wrist_bend",
    "tree": "stem_2",
}


def _topology(wire, seen: list, generation: int, timeout: float = 3.0) -> list[ModuleInfo]:
    wire.wait_for(
        lambda m: isinstance(m, TopologyEnd) and m.generation == generation, timeout, seen
    )
    begin = next(m for m in seen if isinstance(m, TopologyBegin) and m.generation == generation)
    mods = [m for m in seen if isinstance(m, ModuleInfo) and m.generation == generation]
    assert len(mods) == begin.module_count
    return mods


@pytest.mark.parametrize("name", sorted(SUBTREES))
def test_assembly_streams_and_hot_plugs_a_subtree(make_sim, wire_client, name) -> None:
    sim = make_sim(assembly=name, motion="wave")
    a = sim.assembly
    assert sim.connected and sim.firmware_exit_code is None
    wire = wire_client(sim)
    wire.send(StartStream(token=1, rate_hz=1000))
    msgs = wire.collect(1.0)
    samples = [m for m in msgs if isinstance(m, SampleMessage)]
    assert len(samples) > 100, name
    seqs = [s.sequence for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "samples lost"
    assert {s.channel_count for s in samples} == {a.channel_count}
    assert wire.decoder.crc_errors == 0 and wire.decoder.malformed == 0

    # unplug the subtree: DETACHED names it, the new topology lacks it, samples shrink
    root = a.by_name(SUBTREES[name])
    below = _count(a.subtree(root.module_id))
    lost_channels = sum(len(m.axes) for m in a.modules if _is_below(a, m.module_id, root.module_id))
    sub = sim.detach(root.module_id)
    seen: list = []
    ev = wire.wait_for(lambda m: isinstance(m, Detached), 3.0, seen)
    assert (ev.module_id, ev.parent_id, ev.subtree_size) == (
        root.module_id,
        root.parent_id,
        below,
    )
    mods = _topology(wire, seen, ev.generation)
    assert len(mods) == len(a.modules) - below
    later = wire.wait_for(
        lambda m: isinstance(m, SampleMessage) and m.topology_generation == ev.generation, 2.0
    )
    assert later.channel_count == a.channel_count - lost_channels

    # and plug it back into the same port: the firmware reports the whole tree again
    sim.attach(root.parent_id, root.parent_port, sub)
    seen = []
    ev2 = wire.wait_for(lambda m: isinstance(m, Attached), 3.0, seen)
    assert (ev2.module_id, ev2.subtree_size) == (root.module_id, below)
    mods = _topology(wire, seen, ev2.generation)
    assert [m.module_id for m in mods] == [m.module_id for m in a.modules]
    wire.send(StopStream(token=2))


def _count(node: dict) -> int:
    return 1 + sum(_count(c) for c in node.get("children", []))


def _is_below(a, module_id: int, root_id: int) -> bool:  # noqa: ANN001
    """Whether `module_id` is `root_id` or one of its descendants in assembly `a`."""
    while module_id:
        if module_id == root_id:
            return True
        module_id = a.module(module_id).parent_id
    return False


def test_the_largest_assembly_streams_at_1khz_without_loss(make_sim, wire_client) -> None:
    # The tree: 40 modules, 60 channels, three splitters deep (no rate assertion: the machine is
    # shared; a busy machine makes the firmware skip periods, which it must flag, not lose).
    sim = make_sim(assembly="tree", motion="wave")
    assert len(load_assembly("tree").modules) == len(sim.assembly.modules) == 40
    wire = wire_client(sim)
    wire.send(StartStream(token=1, rate_hz=1000))
    samples = [m for m in wire.collect(3.0) if isinstance(m, SampleMessage)]
    wire.send(StopStream(token=2))
    assert len(samples) > 300
    seqs = [s.sequence for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for a, b in zip(samples, samples[1:], strict=False):
        if b.device_time_us - a.device_time_us > 21_000:
            assert b.flags & 0x02, (a, b)
    # the wave motion sways a branch: its channel changes
    tree = sim.assembly
    first = sum(
        len(m.axes) for m in tree.modules[: tree.modules.index(tree.by_name("l_branch_1_2"))]
    )
    assert len({s.counts[first] for s in samples}) > 5


def test_rig_sim_runs_a_library_assembly_by_name_and_hot_plugs_it() -> None:
    import subprocess
    import sys

    from tests.support.cli import rig_env

    proc = subprocess.Popen(
        [sys.executable, "-m", "rig", "sim", "--assembly", "quadruped"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=rig_env(),
    )
    try:
        assert proc.stdout is not None and proc.stdin is not None
        assert proc.stdout.readline().startswith("/dev/pts/")
        assert "quadruped, 26 modules, 35 channels" in proc.stdout.readline()
        proc.stdout.readline()  # the command help line
        proc.stdin.write("detach 260\nstatus\nattach 200 3 260\nstatus\nquit\n")
        proc.stdin.flush()
        assert "detached 260 (21 modules left)" in proc.stdout.readline()
        assert "21 modules, 31 channels" in proc.stdout.readline()
        assert "attached 260 to 200 port 3" in proc.stdout.readline()
        assert "26 modules, 35 channels" in proc.stdout.readline()
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
