"""The hub and module firmware with an in-memory HAL (mp_hub_logic.py, run by micropython):
scan diffs, generations, sample flags and faults, command answers; no pty, no timing."""

from __future__ import annotations

import pytest

from device.messages import (
    Ack,
    Attached,
    Detached,
    Hello,
    ModuleInfo,
    Pong,
    SampleMessage,
    TopologyBegin,
    TopologyEnd,
    decode_message,
)
from tests.firmware.micropython import run_script
from tests.support.paths import FIRMWARE


@pytest.fixture(scope="module")
def steps() -> dict[str, list]:
    stdout = run_script("mp_hub_logic.py", FIRMWARE / "lib")
    result: dict[str, list] = {}
    current: list = []
    for line in stdout.split("\n"):
        if line.startswith("STEP "):
            current = result.setdefault(line[5:], [])
        elif line.startswith("CLOCK "):
            current.append(line.split())
        elif line.strip():
            current.append(decode_message(bytes.fromhex(line)))
    return result


def _kinds(msgs: list) -> list[str]:
    return [type(m).__name__ for m in msgs]


def test_boot_topology(steps) -> None:
    boot = steps["boot"]
    assert isinstance(boot[0], Hello) and boot[0].hub_id == 1
    assert boot[1] == TopologyBegin(generation=0, module_count=3, channel_count=1)
    mods = [m for m in boot if isinstance(m, ModuleInfo)]
    assert [(m.module_id, m.parent_id, m.parent_port) for m in mods] == [
        (1, 0, 0xFF),
        (10, 1, 0),
        (11, 10, 0),
    ]
    assert steps["sample"][0].counts == (1234,) and steps["sample"][0].flags == 0


def test_moving_a_limb_gives_detach_then_attach_each_with_its_topology(steps) -> None:
    move = steps["move"]
    assert _kinds(move) == [
        "SampleMessage", "Detached", "TopologyBegin", "ModuleInfo", "TopologyEnd",
        "Attached", "TopologyBegin", "ModuleInfo", "ModuleInfo", "ModuleInfo", "TopologyEnd",
        "SampleMessage",
    ]  # fmt: skip
    first = move[0]
    assert first.flags == 0x05 and first.topology_generation == 0  # BUS_ERROR | TOPOLOGY_CHANGING
    assert first.counts == (1234,)  # the last good value is held
    assert move[1] == Detached(
        generation=1, module_id=10, parent_id=1, parent_port=0, subtree_size=2
    )
    assert move[2].generation == 1 and move[2].module_count == 1 and move[2].channel_count == 0
    assert move[5] == Attached(
        generation=2, module_id=10, parent_id=1, parent_port=1, subtree_size=2
    )
    assert (
        move[8].module_id == 10
        and move[8].parent_port == 1
        and move[10] == TopologyEnd(generation=2, module_count=3)
    )
    assert move[11].topology_generation == 2 and move[11].flags == 0


def test_sensor_fault_sets_the_channel_bit_and_holds_the_count(steps) -> None:
    a, b = steps["sensor_fault"]
    assert a.faults == (True,) and a.counts == (1234,)
    assert b.faults == (False,) and b.counts == (2000,)


def test_zero_calibrate_sends_a_new_generation_then_ack(steps) -> None:
    zero = steps["zero"]
    assert _kinds(zero) == [
        "TopologyBegin",
        "ModuleInfo",
        "ModuleInfo",
        "ModuleInfo",
        "TopologyEnd",
        "Ack",
    ]
    assert zero[0].generation == 3
    assert zero[2].axes[0].zero_counts == 2000
    assert zero[5] == Ack(command_type=0x85, token=9, status=0)


def test_commands_are_acked_and_bad_ones_ignored(steps) -> None:
    msgs = steps["commands"]
    acks = [(m.command_type, m.token, m.status) for m in msgs if isinstance(m, Ack)]
    assert acks == [
        (0x81, 1, 0),
        (0x83, 2, 1),
        (0x85, 3, 2),
        (0x86, 4, 0),
        (0x80, 7, 0),
        (0x84, 8, 0),
    ]
    pong = next(m for m in msgs if isinstance(m, Pong))
    assert pong.token == 0x04030201
    # PONG before its ACK, HELLO before its ACK, the topology before the REQUEST_TOPOLOGY ACK
    kinds = _kinds(msgs)
    assert kinds.index("Pong") < kinds.index("Ack", 3) and kinds.index("Hello") < len(kinds) - 6
    assert kinds[-2:] == ["TopologyEnd", "Ack"]
    assert not any(isinstance(m, SampleMessage) for m in msgs)


def test_device_clock_extends_wrapping_ticks_to_64_bits(steps) -> None:
    (line,) = steps["clock"]
    assert line[1] == "ok" and int(line[2]) == 3_000_000_000  # 30 x 100 s, past 2 wraps
