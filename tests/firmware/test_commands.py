"""Host commands answered by the firmware, sensor simulation, registry and assembly files."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

from device.messages import (
    Ack,
    Log,
    ModuleInfo,
    Ping,
    Pong,
    RequestTopology,
    SampleMessage,
    SetRate,
    StartStream,
    StopStream,
    TopologyEnd,
    ZeroCalibrate,
)
from device.sim import load_assembly, registry

OK, BAD_ARGUMENT, UNKNOWN_MODULE = 0, 1, 2


def _ack(wire, token: int) -> Ack:
    return wire.wait_for(lambda m: isinstance(m, Ack) and m.token == token, 1.5)


def test_ping_pong_and_rate_limits(make_sim, wire_client) -> None:
    sim = make_sim()
    wire = wire_client(sim)
    wire.send(Ping(token=11, ping_token=0xDEADBEEF))
    seen: list = []
    pong = wire.wait_for(lambda m: isinstance(m, Pong), 1.0, seen)
    assert pong.token == 0xDEADBEEF and pong.device_time_us > 0
    assert _ack(wire, 11).command_type == 0x86
    for token, rate in ((12, 0), (13, 1001)):
        wire.send(StartStream(token=token, rate_hz=rate))
        assert _ack(wire, token).status == BAD_ARGUMENT
    assert not [m for m in wire.collect(0.2) if isinstance(m, SampleMessage)]
    wire.send(StartStream(token=14, rate_hz=1))
    assert _ack(wire, 14).status == OK
    wire.send(SetRate(token=15, rate_hz=200))
    assert _ack(wire, 15).status == OK
    samples = [m for m in wire.collect(0.5) if isinstance(m, SampleMessage)]
    assert len(samples) > 20  # 200 Hz, not 1 Hz
    wire.send(StopStream(token=16))
    assert _ack(wire, 16).status == OK
    wire.collect(0.1)
    assert not [m for m in wire.collect(0.2) if isinstance(m, SampleMessage)]


def test_hid_refuses_rates_that_do_not_fit_one_report_per_ms(make_sim, wire_client) -> None:
    sim = make_sim(usb="hid")
    wire = wire_client(sim)
    # 31 channels: B(31) = 89 link bytes per sample, 56,700 / 89 = 637 Hz at most.
    wire.send(StartStream(token=1, rate_hz=638))
    assert _ack(wire, 1).status == BAD_ARGUMENT
    wire.send(StartStream(token=2, rate_hz=637))
    assert _ack(wire, 2).status == OK
    # Detaching both arms leaves 19 channels (B = 64, at most 885 Hz): 800 Hz fits now.
    sim.detach(110)
    sim.detach(120)
    wire.wait_for(lambda m: isinstance(m, SampleMessage) and m.channel_count == 19, 2.0)
    wire.send(SetRate(token=3, rate_hz=800))
    assert _ack(wire, 3).status == OK
    # Re-attaching an arm makes 25 channels (B = 77, at most 736 Hz): the hub lowers the rate.
    sim.attach(102, 1, load_assembly("humanoid").subtree(110))
    log = wire.wait_for(lambda m: isinstance(m, Log), 2.0)
    assert "736" in log.text


def test_zero_calibrate_stores_counts_in_module_flash(make_sim, wire_client) -> None:
    sim = make_sim(motion="static")
    wire = wire_client(sim)
    wire.send(ZeroCalibrate(token=5, module_id=131))  # left knee
    seen: list = []
    end = wire.wait_for(lambda m: isinstance(m, TopologyEnd), 1.5, seen)
    assert _ack(wire, 5).status == OK
    knee = next(
        m
        for m in seen
        if isinstance(m, ModuleInfo) and m.module_id == 131 and m.generation == end.generation
    )
    assert knee.axes[0].zero_counts == 9000  # static motion: the sensor reads its factory zero
    sim.set_motion({"modules": {"l_knee": [[0.0, [0.5]], [10.0, [0.5]]]}})
    wire.collect(0.05)
    wire.send(ZeroCalibrate(token=6, module_id=131))
    seen = []
    end = wire.wait_for(lambda m: isinstance(m, TopologyEnd), 1.5, seen)
    knee = next(
        m
        for m in seen
        if isinstance(m, ModuleInfo) and m.module_id == 131 and m.generation == end.generation
    )
    # polarity -1, 14 bits: 0.5 rad reads 9000 - 0.5 * 16384 / 2pi counts
    assert knee.axes[0].zero_counts == round(9000 - 0.5 * 16384 / (2 * math.pi)) % 16384
    wire.send(ZeroCalibrate(token=7, module_id=4242))
    assert _ack(wire, 7).status == UNKNOWN_MODULE
    # The calibration lives in the module's flash: it survives a power cycle.
    wire.close()
    sim.replug()
    wire = wire_client(sim)
    wire.send(RequestTopology(token=8))
    seen = []
    wire.wait_for(lambda m: isinstance(m, TopologyEnd), 1.5, seen)
    knee2 = next(m for m in seen if isinstance(m, ModuleInfo) and m.module_id == 131)
    assert knee2.axes[0].zero_counts == knee.axes[0].zero_counts


def test_keyframe_motion_noise_and_sensor_faults(make_sim, wire_client) -> None:
    sim = make_sim(motion={"modules": {"103": [[0.0, [0.25]], [1.0, [0.25]]]}})
    wire = wire_client(sim)
    wire.send(StartStream(token=1, rate_hz=200))
    samples = [m for m in wire.collect(0.3) if isinstance(m, SampleMessage)]
    neck = 3  # channels: spine 0..2, neck 3
    expected = round(10000 + 0.25 * 16384 / (2 * math.pi)) % 16384
    assert {s.counts[neck] for s in samples} == {expected}
    assert {s.counts[0] for s in samples} == {8192}  # not in the motion file: zero angle
    sim.set_noise(20.0)
    noisy = [m for m in wire.collect(0.3) if isinstance(m, SampleMessage)][5:]
    values = [s.counts[neck] for s in noisy]
    assert len(set(values)) > 5 and abs(sum(values) / len(values) - expected) < 15
    sim.set_noise(0.0)
    sim.set_sensor_fault(121)  # right elbow, channel 17
    wire.collect(0.05)
    faulty = [m for m in wire.collect(0.3) if isinstance(m, SampleMessage)]
    assert faulty and all(s.faults[17] and sum(s.faults) == 1 for s in faulty)
    assert len({s.counts[17] for s in faulty}) == 1  # holds the last good value
    sim.set_sensor_fault(121, on=False)
    wire.collect(0.05)
    assert not any(m.faults[17] for m in wire.collect(0.2) if isinstance(m, SampleMessage))


def test_registry_lists_live_sims_and_drops_stale_entries(make_sim) -> None:
    sim = make_sim(register=True)
    entry = registry.lookup(sim.serial_number)
    assert entry == {
        "serial": sim.serial_number,
        "port": sim.port,
        "usb": "cdc",
        "pid": os.getpid(),
    }
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    registry.register("SIM-STALE-TEST", "/dev/pts/999", "cdc", dead.pid)
    serials = {e["serial"] for e in registry.list_registered()}
    assert sim.serial_number in serials and "SIM-STALE-TEST" not in serials
    sim.unplug()
    assert registry.lookup(sim.serial_number) is None
    port = sim.replug()
    assert registry.lookup(sim.serial_number)["port"] == port


def test_humanoid_assembly() -> None:
    a = load_assembly("humanoid")
    assert len(a.modules) == 21 and a.channel_count == 31
    joints = [m for m in a.modules if m.axes]
    assert len(joints) == 15 and len([m for m in a.modules if m.kind == 5]) == 1
    assert [c.name for c in a.children(100)] == ["spine", "l_hip", "r_hip"]
    assert [c.name for c in a.children(102)] == ["neck", "l_shoulder", "r_shoulder"]
    assert a.by_name("r_elbow").module_id == 121
    assert any(ax[3] == -1 for m in a.modules for ax in m.axes)
    assert all(ax[2] != 0 for m in a.modules for ax in m.axes)  # non-trivial factory zeros
    doc = json.loads(a.to_json() and json.dumps(a.to_json()))
    assert doc["root"]["name"] == "pelvis"
