"""Synthetic takes for the session tests: frames built with the real codec (device.messages)."""

from __future__ import annotations

import math

import numpy as np

from device.messages import (
    KIND_LAYOUT,
    AxisInfo,
    Hello,
    MessageType,
    ModuleInfo,
    ModuleKind,
    PortInfo,
    SampleMessage,
    TopologyBegin,
    TopologyEnd,
    encode_message,
    sample_dtype,
)

IDENTITY_PORT = PortInfo(rotation_q14=(0, 0, 0, 16384), offset_mm=(0, 40, 0))


def hello_payload() -> bytes:
    return encode_message(
        Hello(
            protocol_major=1,
            protocol_minor=0,
            firmware_major=1,
            firmware_minor=2,
            firmware_patch=3,
            hub_id=0xABCD0001,
            max_rate_hz=1000,
            transport=0,
            serial_number="SYNTH-0001",
            device_name="synthetic hub",
        )
    )


def topology_payloads(generation: int = 1, joints: int = 3) -> list[bytes]:
    """A hub with a chain of `joints` BEND(X) modules: `joints` channels."""
    modules = [
        ModuleInfo(
            generation=generation,
            index=0,
            module_id=0x100,
            kind=0,
            parent_id=0,
            parent_port=0xFF,
            axes=(),
            ports=(IDENTITY_PORT,),
        )
    ]
    for i in range(joints):
        modules.append(
            ModuleInfo(
                generation=generation,
                index=i + 1,
                module_id=0x200 + i,
                kind=2,
                parent_id=0x100 if i == 0 else 0x200 + i - 1,
                parent_port=0,
                axes=(AxisInfo(axis=0, resolution_bits=14, zero_counts=8192, polarity=1),),
                ports=(IDENTITY_PORT,),
            )
        )
    return (
        [
            encode_message(
                TopologyBegin(
                    generation=generation, module_count=len(modules), channel_count=joints
                )
            )
        ]
        + [encode_message(m) for m in modules]
        + [encode_message(TopologyEnd(generation=generation, module_count=len(modules)))]
    )


def sample_payload(sequence: int, generation: int = 1, channels: int = 3) -> bytes:
    phase = sequence / 1000.0
    counts = tuple(int(8192 + 3000 * math.sin(phase * (k + 1))) & 0x3FFF for k in range(channels))
    faults = tuple((sequence + k) % 97 == 0 for k in range(channels))
    return encode_message(
        SampleMessage(
            sequence=sequence,
            device_time_us=1_000_000 + sequence * 1000,
            topology_generation=generation,
            flags=0,
            counts=counts,
            faults=faults,
        )
    )


def sample_block(first: int, counts: np.ndarray, generation: int = 1) -> np.ndarray:
    """(n, L) uint8 SAMPLE payloads in one numpy pass (the `device.messages.sample_dtype`
    layout, as encode_message writes it): sequences from `first`, device time 1 s + 1 ms a
    sample, counts (n, C) uint16, no faults or flags."""
    n, c = counts.shape
    seq = np.arange(first, first + n, dtype=np.uint32)
    records = np.zeros(n, sample_dtype(c))
    records["type"] = MessageType.SAMPLE
    records["sequence"] = seq
    records["device_time_us"] = 1_000_000 + seq.astype(np.uint64) * 1000
    records["topology_generation"] = generation
    records["channel_count"] = c
    records["counts"] = counts
    return records.view(np.uint8).reshape(n, -1)


def ramp_sample_block(first: int, n: int, generation: int = 1, channels: int = 3) -> np.ndarray:
    """(n, L) uint8 SAMPLE payloads (for hour-long takes): counts ramping per channel."""
    seq = np.arange(first, first + n, dtype=np.int64)
    counts = ((8192 + seq[:, None] * (np.arange(channels) + 1)) & 0x3FFF).astype(np.uint16)
    return sample_block(first, counts, generation)


# A humanoid assembly like the simulated armature's default one (ARCHITECTURE.md): the hub at
# the pelvis, a spine to a chest splitter with neck, head and both arms, and both legs.
_UP = (0, 0, 0, 16384)
_DOWN = (0, 0, 16384, 0)  # +Y -> -Y (180 degrees about Z)
_LEFT = (0, 0, -11585, 11585)  # +Y -> +X
_RIGHT = (0, 0, 11585, 11585)  # +Y -> -X


def humanoid_topology_payloads(generation: int = 1) -> list[bytes]:
    """TOPOLOGY_BEGIN, MODULE x N, TOPOLOGY_END of a 31-channel humanoid (ids 0x1000 + index)."""
    # (kind, parent index, parent port, ports [(rotation, offset_mm)])
    tree: list[tuple[int, int, int, list[tuple[tuple[int, ...], tuple[int, int, int]]]]] = [
        (0, -1, 0xFF, [(_UP, (0, 20, 0)), (_DOWN, (90, -20, 0)), (_DOWN, (-90, -20, 0))]),
        (3, 0, 0, [(_UP, (0, 250, 0))]),  # spine
        (5, 1, 0, [(_UP, (0, 120, 0)), (_LEFT, (150, 80, 0)), (_RIGHT, (-150, 80, 0))]),
        (2, 2, 0, [(_UP, (0, 80, 0))]),  # neck
        (3, 3, 0, [(_UP, (0, 150, 0))]),  # head
        (4, 2, 1, [(_UP, (0, 280, 0))]),  # left shoulder
        (2, 5, 0, [(_UP, (0, 250, 0))]),  # left elbow
        (1, 6, 0, [(_UP, (0, 80, 0))]),  # left wrist
        (4, 2, 2, [(_UP, (0, 280, 0))]),  # right shoulder
        (2, 8, 0, [(_UP, (0, 250, 0))]),
        (1, 9, 0, [(_UP, (0, 80, 0))]),
        (4, 0, 1, [(_UP, (0, 420, 0))]),  # left hip
        (2, 11, 0, [(_UP, (0, 400, 0))]),  # knee
        (2, 12, 0, [(_UP, (0, 80, 0))]),  # ankle
        (4, 0, 2, [(_UP, (0, 420, 0))]),  # right hip
        (2, 14, 0, [(_UP, (0, 400, 0))]),
        (2, 15, 0, [(_UP, (0, 80, 0))]),
    ]
    modules = []
    for index, (kind, parent, port, ports) in enumerate(tree):
        axes = tuple(
            AxisInfo(axis=a, resolution_bits=14, zero_counts=8192, polarity=1)
            for a in KIND_LAYOUT[ModuleKind(kind)].axes
        )
        modules.append(
            ModuleInfo(
                generation=generation,
                index=index,
                module_id=0x1000 + index,
                kind=kind,
                parent_id=0 if parent < 0 else 0x1000 + parent,
                parent_port=port,
                axes=axes,
                ports=tuple(PortInfo(rotation_q14=r, offset_mm=o) for r, o in ports),
            )
        )
    channels = sum(len(m.axes) for m in modules)
    return (
        [
            encode_message(
                TopologyBegin(
                    generation=generation, module_count=len(modules), channel_count=channels
                )
            )
        ]
        + [encode_message(m) for m in modules]
        + [encode_message(TopologyEnd(generation=generation, module_count=len(modules)))]
    )


HUMANOID_CHANNELS = 31


def humanoid_counts(n: int, first: int = 0, rate_hz: float = 1000.0) -> np.ndarray:
    """(n, 31) uint16 counts of a smooth motion (every joint swinging up to ~0.6 rad) plus one
    count of noise: what a puppet being moved reads."""
    t = (first + np.arange(n))[:, None] / rate_hz
    k = np.arange(HUMANOID_CHANNELS)[None, :]
    angle = 0.6 * np.sin(2 * np.pi * (0.2 + 0.05 * k) * t + k)
    rng = np.random.default_rng(first)
    counts = 8192 + np.round(angle * 16384 / (2 * np.pi)) + rng.integers(-1, 2, size=angle.shape)
    return (counts.astype(np.int64) & 0x3FFF).astype(np.uint16)


def humanoid_sample_block(first: int, n: int, generation: int = 1) -> np.ndarray:
    """(n, L) uint8 SAMPLE payloads of the humanoid motion (sequence from `first`)."""
    return sample_block(first, humanoid_counts(n, first), generation)


def write_humanoid_take(path, seconds: float, rate_hz: int = 1000, metadata=None) -> None:
    """A take of the humanoid moving for `seconds` at `rate_hz`, written in blocks."""
    from device.recording import SessionWriter

    t0 = 10_000_000_000
    writer = SessionWriter(path, metadata=metadata or {"character": {"path": "default"}})
    writer.add_frame(hello_payload(), t0 - 2_000_000)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, t0 - 1_000_000)
    total = int(seconds * rate_hz)
    step = 100_000
    period = int(1e9 / rate_hz)
    for first in range(0, total, step):
        n = min(step, total - first)
        times = t0 + (first + np.arange(n, dtype=np.int64)) * period
        writer.add_frame_block(humanoid_sample_block(first, n), times)
    writer.close()
