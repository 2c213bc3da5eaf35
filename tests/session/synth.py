"""Synthetic takes for the session tests: frames built with the real codec (device.messages)."""

from __future__ import annotations

import math

import numpy as np

from device.messages import (
    AxisInfo,
    Hello,
    MessageType,
    ModuleInfo,
    PortInfo,
    SampleMessage,
    TopologyBegin,
    TopologyEnd,
    encode_message,
    sample_dtype,
)

IDENTITY_PORT = PortInfo((0, 0, 0, 16384), (0, 40, 0))


def hello_payload() -> bytes:
    return encode_message(Hello(1, 0, 1, 2, 3, 0xABCD0001, 1000, 0, "SYNTH-0001", "synthetic hub"))


def topology_payloads(generation: int = 1, joints: int = 3) -> list[bytes]:
    """A hub with a chain of `joints` BEND(X) modules: `joints` channels."""
    modules = [ModuleInfo(generation, 0, 0x100, 0, 0, 0xFF, (), (IDENTITY_PORT,))]
    for i in range(joints):
        modules.append(
            ModuleInfo(
                generation,
                i + 1,
                0x200 + i,
                2,
                0x100 if i == 0 else 0x200 + i - 1,
                0,
                (AxisInfo(0, 14, 8192, 1),),
                (IDENTITY_PORT,),
            )
        )
    return (
        [encode_message(TopologyBegin(generation, len(modules), joints))]
        + [encode_message(m) for m in modules]
        + [encode_message(TopologyEnd(generation, len(modules)))]
    )


def sample_payload(sequence: int, generation: int = 1, channels: int = 3) -> bytes:
    phase = sequence / 1000.0
    counts = tuple(int(8192 + 3000 * math.sin(phase * (k + 1))) & 0x3FFF for k in range(channels))
    faults = tuple((sequence + k) % 97 == 0 for k in range(channels))
    return encode_message(
        SampleMessage(sequence, 1_000_000 + sequence * 1000, generation, 0, counts, faults)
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
_KIND_AXES = {1: (1,), 2: (0,), 3: (1, 0, 1), 4: (1, 0, 2, 1)}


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
        axes = tuple(AxisInfo(a, 14, 8192, 1) for a in _KIND_AXES.get(kind, ()))
        modules.append(
            ModuleInfo(
                generation,
                index,
                0x1000 + index,
                kind,
                0 if parent < 0 else 0x1000 + parent,
                port,
                axes,
                tuple(PortInfo(r, o) for r, o in ports),
            )
        )
    channels = sum(len(m.axes) for m in modules)
    return (
        [encode_message(TopologyBegin(generation, len(modules), channels))]
        + [encode_message(m) for m in modules]
        + [encode_message(TopologyEnd(generation, len(modules)))]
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
