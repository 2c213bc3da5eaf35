"""Armature data for the benches, built through the installed package's public API only (the
benches never import tests/): the simulated armature's default humanoid assembly
(`device.sim.load_assembly`, firmware/sim/assemblies/humanoid.json) as the TOPOLOGY payloads
its firmware sends and as the `Topology` the driver assembles from them, a HELLO, SAMPLE
payloads of a smooth 1 kHz motion in numpy blocks, and a take of them.

A bench imports it as a sibling module (`python bench/bench_x.py` puts bench/ on sys.path).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from device.messages import (
    AxisInfo,
    Hello,
    MessageType,
    ModuleInfo,
    PortInfo,
    TopologyBegin,
    TopologyEnd,
    encode_message,
    sample_dtype,
)
from device.recording import SessionWriter
from device.sim import load_assembly
from device.topology import Topology, topology_from_payloads

ASSEMBLY = "humanoid"


def hello_payload() -> bytes:
    return encode_message(
        Hello(
            protocol_major=1,
            protocol_minor=0,
            firmware_major=0,
            firmware_minor=1,
            firmware_patch=0,
            hub_id=100,
            max_rate_hz=1000,
            transport=0,
            serial_number="BENCH-0001",
            device_name="bench humanoid",
        )
    )


def _wire_ports(node: dict[str, Any]) -> tuple[PortInfo, ...]:
    """An assembly node's ports as the firmware sends them: Q14 unit quaternions, whole mm."""
    ports = []
    for port in node.get("ports", []):
        q = np.asarray(port.get("rotation", [0, 0, 0, 1]), dtype=np.float64)
        q14 = np.round(q / np.linalg.norm(q) * 16384).astype(int)
        offset = np.round(port.get("offset_mm", [0, 0, 0])).astype(int)
        ports.append(PortInfo(rotation_q14=tuple(q14.tolist()), offset_mm=tuple(offset.tolist())))
    return tuple(ports)


def humanoid_topology_payloads(generation: int = 1) -> list[bytes]:
    """TOPOLOGY_BEGIN, one MODULE per module of the humanoid assembly (hub first, depth-first
    by port), TOPOLOGY_END: 21 modules, 31 channels."""
    assembly = load_assembly(ASSEMBLY)
    nodes: dict[int, dict[str, Any]] = {}
    pending = [assembly.root]
    while pending:
        node = pending.pop()
        nodes[int(node["id"])] = node
        pending += node.get("children", [])
    modules = [
        ModuleInfo(
            generation=generation,
            index=index,
            module_id=m.module_id,
            kind=m.kind,
            parent_id=m.parent_id,
            parent_port=m.parent_port,
            axes=tuple(
                AxisInfo(axis=a, resolution_bits=bits, zero_counts=zero, polarity=polarity)
                for a, bits, zero, polarity in m.axes
            ),
            ports=_wire_ports(nodes[m.module_id]),
        )
        for index, m in enumerate(assembly.modules)
    ]
    count = len(modules)
    begin = TopologyBegin(
        generation=generation, module_count=count, channel_count=assembly.channel_count
    )
    end = TopologyEnd(generation=generation, module_count=count)
    return [encode_message(m) for m in (begin, *modules, end)]


def humanoid_topology() -> tuple[Topology, dict[int, str]]:
    """The Topology a driver assembles from `humanoid_topology_payloads()`, and module id ->
    assembly name (as `rig.live.sim_module_names` gives for the running simulator)."""
    names = {m.module_id: m.name for m in load_assembly(ASSEMBLY).modules}
    return topology_from_payloads(humanoid_topology_payloads()), names


def motion_rows(first: int, n: int, channels: int = 31, rate_hz: float = 1000.0) -> np.ndarray:
    """(n, L) uint8 SAMPLE payloads (the `device.messages.sample_dtype` layout) of every channel
    swinging up to ~0.6 rad plus a count of noise, sequence numbers from `first`, device time
    1 ms a sample: what a puppet being moved sends."""
    seq = np.arange(first, first + n, dtype=np.int64)
    k = np.arange(channels)
    angle = 0.6 * np.sin(2 * np.pi * (0.2 + 0.05 * k) * (seq[:, None] / rate_hz) + k)
    noise = np.random.default_rng(first).integers(-1, 2, size=angle.shape)
    counts = (8192 + np.round(angle * 16384 / (2 * np.pi)).astype(np.int64) + noise) & 0x3FFF
    rows = np.zeros(n, sample_dtype(channels))
    rows["type"] = MessageType.SAMPLE
    rows["sequence"] = seq
    rows["device_time_us"] = seq * 1000
    rows["topology_generation"] = 1
    rows["channel_count"] = channels
    rows["counts"] = counts
    return rows.view(np.uint8).reshape(n, -1)


def write_humanoid_take(path: Path, seconds: float, rate_hz: int = 1000) -> None:
    """A take of the humanoid moving for `seconds` at `rate_hz` (the default character), written
    in blocks of 100,000 samples."""
    t0 = 10_000_000_000
    writer = SessionWriter(path, metadata={"character": {"path": "default"}})
    writer.add_frame(hello_payload(), t0 - 2_000_000)
    for payload in humanoid_topology_payloads():
        writer.add_frame(payload, t0 - 1_000_000)
    total = int(seconds * rate_hz)
    period = int(1e9 / rate_hz)
    for first in range(0, total, 100_000):
        n = min(100_000, total - first)
        times = t0 + (first + np.arange(n, dtype=np.int64)) * period
        writer.add_frame_block(motion_rows(first, n, rate_hz=rate_hz), times)
    writer.close()
