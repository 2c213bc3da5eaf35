"""Single-writer rings in shared memory: decoded samples and raw frames, reader process -> parent.

The reader process (the only writer) appends rows; the parent's consumer thread copies out
what is new. Neither ever waits for the other: the writer overwrites the oldest rows when the
consumer falls behind by more than the ring, and the consumer counts those rows as overflow.

The memory is one anonymous file (`os.memfd_create`): the parent creates it, the reader
process maps the same file descriptor it inherited. Nothing is named in /dev/shm, so nothing
can be left behind there, whichever process dies first; the memory goes with the last mapping.

Layout of one ring (all little-endian, 8-byte aligned, structure of arrays):

    header   (4,) int64   [begun, done, clock_offset_ns, clock_synced]
    meta     (S, M) int64 one row of integers per slot (the ring's `meta_fields`)
    arrays   (S, ...)     one block per payload array (e.g. counts (S, 128) uint16)

Write protocol (a seqlock over the whole ring, one writer): `begun += n`, write the n slots,
`done += n`. The consumer reads `done`, copies the slots it has not seen, then reads `begun`:
slots more than S behind `begun` may have been rewritten during the copy and are dropped
(counted as overflow). On x86-64 aligned 8-byte stores are atomic and stores are not reordered
with other stores, nor loads with loads, which is what this protocol needs.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from device.framing import MAX_PAYLOAD
from device.messages import MAX_CHANNELS

__all__ = [
    "FRAME_META",
    "FRAME_RING_SLOTS",
    "SAMPLE_META",
    "SAMPLE_RING_SLOTS",
    "RingBlock",
    "RingRead",
    "SlotRing",
    "frame_ring_layout",
    "sample_ring_layout",
]

_BEGUN, _DONE, _CLOCK, _SYNCED = 0, 1, 2, 3
_HEADER = 4

# 4 s of samples at 1 kHz: a consumer paused that long (a debugger, a stuck frame) loses the
# oldest, counted; 6.0 MB of shared memory.
SAMPLE_RING_SLOTS = 4096
# Frames for the recorder: samples plus the rest (PONGs, LOGs, topology) at 1 kHz, 2 s.
FRAME_RING_SLOTS = 2048

# The integer columns of a sample slot and of a frame slot.
SAMPLE_META = ("sequence", "device_time_us", "host_time_ns", "generation", "flags", "channels")
FRAME_META = ("host_time_ns", "length")


@dataclass(frozen=True)
class RingBlock:
    """One payload array of every slot: `name`, dtype and the shape of one slot's row."""

    name: str
    dtype: np.dtype
    shape: tuple[int, ...]


def sample_ring_layout() -> tuple[tuple[str, ...], tuple[RingBlock, ...]]:
    """Sample slots: SAMPLE_META, counts (128,) uint16, angles (128,) float64 radians,
    faults (128,) bool (the first `channels` entries of each are the sample's)."""
    return SAMPLE_META, (
        RingBlock("counts", np.dtype(np.uint16), (MAX_CHANNELS,)),
        RingBlock("angles", np.dtype(np.float64), (MAX_CHANNELS,)),
        RingBlock("faults", np.dtype(np.bool_), (MAX_CHANNELS,)),
    )


def frame_ring_layout() -> tuple[tuple[str, ...], tuple[RingBlock, ...]]:
    """Frame slots: FRAME_META, payload (512,) uint8 (its first `length` bytes)."""
    return FRAME_META, (RingBlock("payload", np.dtype(np.uint8), (MAX_PAYLOAD,)),)


def _ring_bytes(slots: int, meta: Sequence[str], blocks: Sequence[RingBlock]) -> int:
    size = 8 * (_HEADER + slots * len(meta))
    for block in blocks:
        n = slots * int(np.prod(block.shape)) * block.dtype.itemsize
        size += (n + 7) // 8 * 8
    return size


@dataclass(frozen=True)
class RingRead:
    """What `SlotRing.read_new` copied: `meta` (N, M) int64 and `arrays` (name -> (N, ...)),
    owned by the caller; `lost` rows were overwritten before they could be read."""

    meta: np.ndarray
    arrays: dict[str, np.ndarray]
    lost: int

    def __len__(self) -> int:
        return int(self.meta.shape[0])


class SlotRing:
    """A ring of `slots` fixed-size slots in a shared mapping (see the module docstring).

    Create one with `SlotRing.create(...)` (parent: a new memfd) or `SlotRing.attach(fd, ...)`
    (reader process: the inherited descriptor). Writer side: `append`; reader side:
    `read_new`; either side: `close()` (unmaps; the parent also closes the descriptor)."""

    def __init__(
        self,
        fd: int,
        slots: int,
        meta: Sequence[str],
        blocks: Sequence[RingBlock],
        owns_fd: bool,
    ) -> None:
        self.fd = fd
        self.slots = int(slots)
        self.meta_fields = tuple(meta)
        self._owns_fd = owns_fd
        self._map: mmap.mmap | None = mmap.mmap(fd, _ring_bytes(slots, meta, blocks))
        buf = memoryview(self._map)
        offset = 0

        def take(dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
            nonlocal offset
            n = int(np.prod(shape)) * dtype.itemsize
            view = np.frombuffer(buf, dtype, int(np.prod(shape)), offset).reshape(shape)
            offset += (n + 7) // 8 * 8
            return view

        self.header = take(np.dtype(np.int64), (_HEADER,))
        meta_offset = offset
        self.meta = take(np.dtype(np.int64), (slots, len(self.meta_fields)))
        self.arrays = {b.name: take(b.dtype, (slots, *b.shape)) for b in blocks}
        self._buf = buf
        # The writer's side without numpy scalars (its per-sample cost): the header as a
        # memoryview of int64, a meta row packed with one struct call, and its own count of
        # rows done (it is the only writer; a replacement writer continues from the header).
        self._header_words = buf[: 8 * _HEADER].cast("q")
        self._meta_row = struct.Struct(f"<{len(self.meta_fields)}q")
        self._meta_offset = meta_offset
        self._done = int(self.header[_DONE])
        self._clock_published: int | None = None

    @classmethod
    def create(
        cls, name: str, slots: int, layout: tuple[tuple[str, ...], tuple[RingBlock, ...]]
    ) -> SlotRing:
        """A new zeroed ring in a new anonymous shared file (`name` shows in /proc only)."""
        meta, blocks = layout
        fd = os.memfd_create(name, os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, _ring_bytes(slots, meta, blocks))
            return cls(fd, slots, meta, blocks, owns_fd=True)
        except BaseException:
            os.close(fd)
            raise

    @classmethod
    def attach(
        cls, fd: int, slots: int, layout: tuple[tuple[str, ...], tuple[RingBlock, ...]]
    ) -> SlotRing:
        """The ring another process created, through its inherited descriptor `fd`."""
        meta, blocks = layout
        return cls(fd, slots, meta, blocks, owns_fd=True)

    def close(self) -> None:
        """Unmap and close the descriptor (idempotent). While views of the ring live on
        elsewhere the mapping stays until the last one goes (the descriptor closes now)."""
        if self._map is None:
            return
        del self.header, self.meta, self.arrays
        try:
            self._header_words.release()
            self._buf.release()
            self._map.close()
        except BufferError:
            pass  # views still exported: the mapping is freed with the last of them
        self._map = None
        if self._owns_fd:
            os.close(self.fd)

    @property
    def closed(self) -> bool:
        return self._map is None

    # -- writer ---------------------------------------------------------------------------

    @property
    def written(self) -> int:
        """Rows appended since the ring was created (the writer's `done`)."""
        return self._header_words[_DONE]

    def begin(self, n: int) -> tuple[slice | np.ndarray, int]:
        """Announce `n` rows: (the slot index to write them at: a slice, or an index array
        when they wrap, and the first row number). Write `meta[at]` and `arrays[...][at]`,
        then `commit(n)`. n must be at most `slots`."""
        first = self._done
        self._header_words[_BEGUN] = first + n
        start = first % self.slots
        if start + n <= self.slots:
            return slice(start, start + n), first
        return (np.arange(first, first + n) % self.slots), first

    def pack_meta(self, row: int, values: Sequence[int]) -> None:
        """Write the meta integers of row number `row` (between begin and commit)."""
        at = self._meta_offset + (row % self.slots) * self._meta_row.size
        self._meta_row.pack_into(self._buf, at, *values)

    def commit(self, n: int, abandon: int = 0) -> None:
        """The first `n` rows of the last `begin(n + abandon)` are complete; the `abandon`
        rows after them were not written (their slots are untouched) and are not announced
        any more."""
        self._done += n
        self._header_words[_DONE] = self._done
        if abandon:
            self._header_words[_BEGUN] = self._done

    def set_clock(self, offset_ns: int | None) -> None:
        """Publish the device clock offset (ns) the writer's driver estimates (None: none)."""
        if offset_ns == self._clock_published:
            return
        self._clock_published = offset_ns
        if offset_ns is None:
            self._header_words[_SYNCED] = 0
        else:
            self._header_words[_CLOCK] = offset_ns
            self._header_words[_SYNCED] = 1

    def clock(self) -> int | None:
        """The clock offset last published (a torn read is impossible: one int64)."""
        words = self._header_words
        if not words[_SYNCED]:
            return None
        return int(words[_CLOCK])

    # -- reader ---------------------------------------------------------------------------

    def read_new(self, cursor: int, limit: int | None = None) -> tuple[RingRead | None, int]:
        """Copy the rows from row number `cursor` on: (what was read or None when nothing
        is new, the cursor after it). `limit`: the `done` count to read up to (taken
        earlier by the caller), default now."""
        done = self._header_words[_DONE] if limit is None else limit
        if done <= cursor:
            return None, cursor
        first = max(cursor, done - self.slots)
        start, n = first % self.slots, done - first
        if start + n <= self.slots:
            at: slice | np.ndarray = slice(start, start + n)
            meta = self.meta[at].copy()
            arrays = {k: v[at].copy() for k, v in self.arrays.items()}
        else:
            at = np.arange(first, done) % self.slots
            meta = self.meta[at]
            arrays = {k: v[at] for k, v in self.arrays.items()}
        # Rows the writer may have started to overwrite while we copied: drop them.
        valid_from = self._header_words[_BEGUN] - self.slots
        if valid_from > first:
            cut = min(n, valid_from - first)
            meta = meta[cut:]
            arrays = {k: v[cut:] for k, v in arrays.items()}
            first += cut
        return RingRead(meta, arrays, first - cursor), done
