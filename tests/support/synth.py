"""Synthetic wire data and takes, built with the real codec (device.messages): a HELLO, a
module tree's TOPOLOGY_BEGIN / MODULE / TOPOLOGY_END, SAMPLEs one by one or in numpy blocks,
a 31-channel humanoid, and takes written with `device.recording.SessionWriter`.

The one builder of these for the tests (the fake hub of tests/support/fake_armature.py, the
device, session, live and view tests); the protocol vectors (tests/vectors/make_vectors.py)
spell each of theirs out on purpose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from device.messages import (
    KIND_LAYOUT,
    AxisInfo,
    Hello,
    Message,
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
from device.recording import SessionWriter

IDENTITY_Q14 = (0, 0, 0, 16384)  # a port's rotation on the wire: Q14 (x, y, z, w)
IDENTITY_PORT = PortInfo(rotation_q14=IDENTITY_Q14, offset_mm=(0, 40, 0))

HELLO = Hello(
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


def hello(**fields: object) -> Hello:
    """`HELLO` with `fields` changed (protocol 1.0, firmware 1.2.3, SYNTH-0001 by default)."""
    return replace(HELLO, **fields)  # type: ignore[arg-type]


def hello_payload(**fields: object) -> bytes:
    return encode_message(hello(**fields))


# ----------------------------------------------------------------------------- topologies


def axis_info(axis: int, bits: int = 14, zero_counts: int = 8192, polarity: int = 1) -> AxisInfo:
    """One encoder channel: axis 0 X, 1 Y, 2 Z; `bits` resolution; the factory zero."""
    return AxisInfo(axis=axis, resolution_bits=bits, zero_counts=zero_counts, polarity=polarity)


def module_info(
    module_id: int,
    kind: int,
    parent_id: int,
    parent_port: int,
    axes: tuple[AxisInfo, ...] = (),
    ports: tuple[PortInfo, ...] = (IDENTITY_PORT,),
) -> ModuleInfo:
    """A MODULE of generation 0 at index 0: `topology_messages` numbers a tree's modules."""
    return ModuleInfo(generation=0, index=0, module_id=module_id, kind=kind, parent_id=parent_id,
                      parent_port=parent_port, axes=axes, ports=ports)  # fmt: skip


def topology_messages(
    modules: Sequence[ModuleInfo], generation: int = 1, channels: int | None = None
) -> list[Message]:
    """What a hub sends for the tree `modules` (parents first): TOPOLOGY_BEGIN, every MODULE
    re-indexed in order and of `generation`, TOPOLOGY_END. `channels`: the channel count
    BEGIN announces (default: the modules' axes)."""
    c = sum(len(m.axes) for m in modules) if channels is None else channels
    return [
        TopologyBegin(generation=generation, module_count=len(modules), channel_count=c),
        *(replace(m, generation=generation, index=i) for i, m in enumerate(modules)),
        TopologyEnd(generation=generation, module_count=len(modules)),
    ]


def encode_topology(modules: Sequence[ModuleInfo], generation: int = 1) -> list[bytes]:
    """The payloads of `topology_messages(modules, generation)`."""
    return [encode_message(m) for m in topology_messages(modules, generation)]


def topology_payloads(generation: int = 1, joints: int = 3) -> list[bytes]:
    """A hub with a chain of `joints` BEND(X) modules: `joints` channels."""
    chain = [
        module_info(0x200 + i, ModuleKind.BEND, 0x100 if i == 0 else 0x1FF + i, 0, (axis_info(0),))
        for i in range(joints)
    ]
    return encode_topology([module_info(0x100, ModuleKind.HUB, 0, 0xFF), *chain], generation)


# A humanoid assembly like the simulated armature's default one (ARCHITECTURE.md): the hub at
# the pelvis, a spine to a chest splitter with neck, head and both arms, and both legs.
_UP = IDENTITY_Q14
_DOWN = (0, 0, 16384, 0)  # +Y -> -Y (180 degrees about Z)
_LEFT = (0, 0, -11585, 11585)  # +Y -> +X
_RIGHT = (0, 0, 11585, 11585)  # +Y -> -X
HUMANOID_CHANNELS = 31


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
    modules = [
        module_info(
            0x1000 + index,
            kind,
            0 if parent < 0 else 0x1000 + parent,
            port,
            tuple(axis_info(a) for a in KIND_LAYOUT[ModuleKind(kind)].axes),
            tuple(PortInfo(rotation_q14=r, offset_mm=o) for r, o in ports),
        )
        for index, (kind, parent, port, ports) in enumerate(tree)
    ]
    return encode_topology(modules, generation)


# ----------------------------------------------------------------------------- samples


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


# ----------------------------------------------------------------------------- takes

T0 = 5_000_000_000  # host time (ns) of write_take's HELLO


def write_take(path: Path, samples: int = 3000, flush_every: int = 50) -> list[tuple[int, bytes]]:
    """A take of `samples` SAMPLEs at 1 kHz with a topology change half-way; returns the frames."""
    frames: list[tuple[int, bytes]] = [(T0, hello_payload())]
    frames += [(T0 + 1000, p) for p in topology_payloads(1, 3)]
    half = samples // 2
    for i in range(samples):
        t = T0 + 1_000_000 + i * 1_000_000
        if i == half:
            frames += [(t - 500, p) for p in topology_payloads(2, 4)]
        frames.append((t, sample_payload(i, 1 if i < half else 2, 3 if i < half else 4)))
    writer = SessionWriter(
        path, metadata={"character": {"path": "default"}, "filters": {"beta": 1}}
    )
    for k, (t, p) in enumerate(frames):
        writer.add_frame(p, t)
        if k % flush_every == 0:
            writer.flush()
    writer.add_marker("jump", T0 + 1_500_000_000)
    writer.close()
    return frames


def write_humanoid_take(
    path, seconds: float, rate_hz: int = 1000, metadata=None, chunk_size: int = 64 * 1024
) -> None:
    """A take of the humanoid moving for `seconds` at `rate_hz`, written in blocks into MCAP
    chunks of about `chunk_size` bytes (the same frames whatever the chunks)."""
    t0 = 10_000_000_000
    writer = SessionWriter(
        path, metadata=metadata or {"character": {"path": "default"}}, chunk_size=chunk_size
    )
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


def write_reboot_take(
    path: Path, samples: int = 2000, resend_topology: bool = False, chunk_size: int = 64 * 1024
) -> None:
    """The humanoid at 1 kHz for `samples` SAMPLEs, a reboot (a new HELLO 5 ms later; the
    topology sent again when `resend_topology`, else the same one stays in force), then
    `samples` more with the sequence and device clock restarted."""
    t0 = 10_000_000_000
    writer = SessionWriter(path, metadata={"character": {"path": "default"}}, chunk_size=chunk_size)
    writer.add_frame(hello_payload(), t0 - 2_000_000)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, t0 - 1_000_000)
    period = 1_000_000
    writer.add_frame_block(
        humanoid_sample_block(0, samples), t0 + np.arange(samples, dtype=np.int64) * period
    )
    t1 = t0 + samples * period + 5_000_000
    writer.add_frame(hello_payload(), t1)
    if resend_topology:
        for p in humanoid_topology_payloads():
            writer.add_frame(p, t1 + 1000)
    writer.add_frame_block(
        humanoid_sample_block(0, samples),
        t1 + 2_000_000 + np.arange(samples, dtype=np.int64) * period,
    )
    writer.close()
