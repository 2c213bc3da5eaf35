"""The SAMPLE message's bytes (PROTOCOL.md section 4): its layout, and the two decoders.

    payload = type:u8, sequence:u32, device_time_us:u64, topology_generation:u16,
              channel_count:u8, flags:u8, counts:u16 x C, faults: ceil(C / 8) bytes

`decode_sample_fields` decodes one payload (the driver's reader, per frame);
`decode_sample_rows` decodes N payloads of one channel count at once, as one structured numpy
view (takes, catching up after a stall). Both check the same things; tests/device/
test_messages.py checks that they agree on random frames. `decode_sample_payloads`,
`decode_samples_of_layout` (only the payloads that fit one topology) and `decode_sample_batch`
only gather rows for `decode_sample_rows`, from a list of payloads or a
`device.framing.FrameBatch`.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from device.errors import ProtocolError
from device.messages.definitions import MAX_CHANNELS, MessageType

if TYPE_CHECKING:
    from device.framing import FrameBatch

SAMPLE_HEAD = struct.Struct("<BIQHBB")  # type, sequence, device_time_us, generation, C, flags
SAMPLE_HEAD_SIZE = SAMPLE_HEAD.size  # 17 (type byte + 16 bytes of body header)
_SAMPLE = int(MessageType.SAMPLE)
# Byte offsets of the head's fields in a payload (SAMPLE_HEAD's layout, little-endian), for
# loops that read payload rows without struct (device.reader.slots).
SAMPLE_SEQUENCE_OFFSET = 1  # u32
SAMPLE_TIME_OFFSET = 5  # u64 device_time_us
SAMPLE_GENERATION_OFFSET = 13  # u16
SAMPLE_CHANNELS_OFFSET = 15  # u8 channel_count
SAMPLE_FLAGS_OFFSET = 16  # u8
_CHANNEL_COUNT_OFFSET = SAMPLE_CHANNELS_OFFSET


def sample_payload_size(channel_count: int) -> int:
    """Payload bytes (type byte included) of a SAMPLE with `channel_count` channels."""
    return SAMPLE_HEAD_SIZE + 2 * channel_count + (channel_count + 7) // 8


def sample_dtype(channel_count: int) -> np.dtype:
    """The packed little-endian layout of a SAMPLE payload of `channel_count` channels."""
    return np.dtype(
        [
            ("type", "u1"),
            ("sequence", "<u4"),
            ("device_time_us", "<u8"),
            ("topology_generation", "<u2"),
            ("channel_count", "u1"),
            ("flags", "u1"),
            ("counts", "<u2", (channel_count,)),
            ("faults", "u1", ((channel_count + 7) // 8,)),
        ]
    )


def encode_sample(
    sequence: int,
    device_time_us: int,
    topology_generation: int,
    flags: int,
    counts: Sequence[int],
    faults: Sequence[bool],
) -> bytes:
    """The SAMPLE payload of these fields (`encode_message` checks them first). Raises
    struct.error when a value does not fit its field."""
    c = len(counts)
    packed = bytearray((c + 7) // 8)
    for i, bad in enumerate(faults):
        if bad:
            packed[i >> 3] |= 1 << (i & 7)
    return (
        SAMPLE_HEAD.pack(_SAMPLE, sequence, device_time_us, topology_generation, c, flags)
        + struct.pack(f"<{c}H", *counts)
        + bytes(packed)
    )


# ---------------------------------------------------------------------------------------------
# One payload


def decode_sample_fields(
    payload: bytes,
) -> tuple[int, int, int, int, np.ndarray, np.ndarray]:
    """SAMPLE payload -> (sequence, device_time_us, topology_generation, flags, counts (C,)
    uint16, faults (C,) bool), the allocation-light path of the driver's reader: `counts` is
    a read-only view of `payload`. Raises ProtocolError when the payload is no well-formed
    SAMPLE (too short, channel count not in 1..128, length not that of its channel count)."""
    n = len(payload)
    if n < SAMPLE_HEAD_SIZE or payload[0] != _SAMPLE:
        raise ProtocolError(f"SAMPLE body of {n - 1} bytes is too short")
    _, seq, t_us, gen, c, flags = SAMPLE_HEAD.unpack_from(payload)
    if c == 0 or c > MAX_CHANNELS:
        raise ProtocolError(f"SAMPLE channel_count {c} not in 1..128")
    fault_bytes = (c + 7) >> 3
    if n != SAMPLE_HEAD_SIZE + 2 * c + fault_bytes:
        raise ProtocolError(
            f"SAMPLE body of {n - 1} bytes; its layout needs {sample_payload_size(c) - 1}"
        )
    counts = np.frombuffer(payload, "<u2", c, SAMPLE_HEAD_SIZE)
    faults = np.unpackbits(
        np.frombuffer(payload, np.uint8, fault_bytes, SAMPLE_HEAD_SIZE + 2 * c),
        count=c,
        bitorder="little",
    ).view(np.bool_)
    return seq, t_us, gen, flags, counts, faults


# ---------------------------------------------------------------------------------------------
# Many payloads


@dataclass(frozen=True, kw_only=True)
class SampleArrays:
    """N samples of C channels: sequence (N,) uint32, device_time_us (N,) uint64,
    topology_generation (N,) uint16, flags (N,) uint8, counts (N, C) uint16, faults (N, C)
    bool; `index` (N,) int64 is each sample's position among the batch's frames."""

    sequence: np.ndarray
    device_time_us: np.ndarray
    topology_generation: np.ndarray
    flags: np.ndarray
    counts: np.ndarray
    faults: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return int(self.sequence.shape[0])

    @property
    def channel_count(self) -> int:
        return int(self.counts.shape[1])


def empty_sample_arrays(channel_count: int = 0) -> SampleArrays:
    """No samples (of `channel_count` channels)."""
    return SampleArrays(
        sequence=np.zeros(0, np.uint32),
        device_time_us=np.zeros(0, np.uint64),
        topology_generation=np.zeros(0, np.uint16),
        flags=np.zeros(0, np.uint8),
        counts=np.zeros((0, channel_count), np.uint16),
        faults=np.zeros((0, channel_count), bool),
        index=np.zeros(0, np.int64),
    )


def decode_sample_rows(rows: np.ndarray, index: np.ndarray | None = None) -> SampleArrays:
    """N SAMPLE payloads of one length as rows (N, L) uint8 -> SampleArrays, as views of `rows`
    (one structured view, no copy but the fault bits). `index` (N,) int64 is kept as
    `SampleArrays.index` (default 0..N-1). Raises ProtocolError, as `decode_sample_fields`
    would for the first bad row, when a row is no SAMPLE of the channel count L implies."""
    n, length = rows.shape
    if n == 0:
        return empty_sample_arrays()
    c = int(rows[0, _CHANNEL_COUNT_OFFSET]) if length > _CHANNEL_COUNT_OFFSET else 0
    if length != sample_payload_size(c) or not 1 <= c <= MAX_CHANNELS:
        decode_sample_fields(rows[0].tobytes())  # raises the scalar decoder's error
        raise ProtocolError(f"SAMPLE rows of {length} bytes")  # (the scalar one raised)
    records = np.ascontiguousarray(rows).view(sample_dtype(c)).reshape(n)
    if not ((records["channel_count"] == c).all() and (records["type"] == _SAMPLE).all()):
        decode_sample_fields(rows[_first_bad_row(rows, c)].tobytes())
        raise ProtocolError(f"SAMPLE rows of {length} bytes hold different channel counts")
    faults = np.unpackbits(records["faults"], axis=1, count=c, bitorder="little").view(np.bool_)
    return SampleArrays(
        sequence=records["sequence"],
        device_time_us=records["device_time_us"],
        topology_generation=records["topology_generation"],
        flags=records["flags"],
        counts=records["counts"],
        faults=faults,
        index=np.arange(n, dtype=np.int64) if index is None else np.asarray(index, np.int64),
    )


def _first_bad_row(rows: np.ndarray, c: int) -> int:
    """The first row that is no SAMPLE of `c` channels (0 when the length is wrong for all)."""
    if rows.shape[1] <= _CHANNEL_COUNT_OFFSET:
        return 0
    bad = (rows[:, _CHANNEL_COUNT_OFFSET] != c) | (rows[:, 0] != _SAMPLE)
    return int(np.argmax(bad)) if bad.any() else 0


def decode_sample_payloads(payloads: Sequence[bytes]) -> SampleArrays:
    """`decode_sample_rows` of N payloads of one length (a list of bytes objects). Raises
    ProtocolError when they differ in length or are no SAMPLEs."""
    n = len(payloads)
    if n == 0:
        return empty_sample_arrays()
    joined = b"".join(payloads)
    length = len(payloads[0])
    if len(joined) != n * length:
        raise ProtocolError("SAMPLE payloads of different channel counts in one batch")
    return decode_sample_rows(np.frombuffer(joined, np.uint8).reshape(n, length))


def decode_sample_batch(batch: FrameBatch, channel_count: int) -> SampleArrays:
    """The SAMPLE frames of `channel_count` channels in a `device.framing.FrameBatch`, as
    arrays (other frames are skipped; `index` says which frame each sample was). One gather
    and one structured view: no per-frame Python work."""
    c = int(channel_count)
    size = sample_payload_size(c)
    offsets = batch.offsets
    buffer = batch.buffer
    is_sample = (batch.lengths == size) & (buffer[offsets] == _SAMPLE)
    index = np.flatnonzero(is_sample)
    rows = buffer[offsets[index][:, None] + np.arange(size)]
    valid = rows[:, _CHANNEL_COUNT_OFFSET] == c
    if not valid.all():
        rows, index = rows[valid], index[valid]
    if not len(index):
        return empty_sample_arrays(c)
    return decode_sample_rows(rows, index)


def decode_samples_of_layout(
    payloads: Sequence[bytes], channel_count: int, topology_generation: int
) -> SampleArrays:
    """The payloads that are well-formed SAMPLEs of `channel_count` channels and topology
    generation `topology_generation` (what the driver accepts for that topology), decoded;
    the others are left out. `index` (M,) says which payloads they were."""
    c = int(channel_count)
    if not 1 <= c <= MAX_CHANNELS:
        return empty_sample_arrays(max(c, 0))  # no SAMPLE has such a layout
    size = sample_payload_size(c)
    n = len(payloads)
    fits = np.fromiter(map(len, payloads), np.int64, n) == size
    if fits.all():
        index = np.arange(n, dtype=np.int64)
        joined = b"".join(payloads)
    else:
        index = np.flatnonzero(fits)
        joined = b"".join([payloads[i] for i in index.tolist()])
    if not len(index):
        return empty_sample_arrays(c)
    rows = np.frombuffer(joined, np.uint8).reshape(-1, size)
    records = rows.view(sample_dtype(c)).reshape(-1)
    ok = (
        (records["type"] == _SAMPLE)
        & (records["channel_count"] == c)
        & (records["topology_generation"] == topology_generation)
    )
    if not ok.all():
        rows, index = rows[ok], index[ok]
        if not len(index):
            return empty_sample_arrays(c)
    return decode_sample_rows(rows, index)
