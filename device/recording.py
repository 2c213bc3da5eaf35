"""Sessions on disk: record the driver's raw frames into MCAP, read takes back (with recovery),
and replay a take through the very same `Driver` as a live device (`ReplayTransport`).

File layout (MCAP, chunked, zstd, chunk CRCs; chunk, attachment and metadata indexes, no
per-message indexes: a seek bisects the chunk index and scans one ~50 ms chunk):

- channel ``/armature/frames``, message encoding ``tangible-rig-frame``, no schema: one message
  per received frame, ``data`` = the frame's payload (type byte + body, PROTOCOL.md section 1,
  without COBS, CRC and delimiter), exactly as the driver delivered it; ``log_time`` =
  ``publish_time`` = the host receive time (`time.monotonic_ns()`, the driver's clock).
  Every frame is kept: HELLO, topology, SAMPLE, events, replies, LOG.
- channel ``/markers``, encoding ``json``: ``{"label": str, "host_time_ns": int}``.
- attachment ``hello.json`` and one attachment ``topology/NNNN-genG.json`` per assembled
  topology (``log_time`` = receive time of its TOPOLOGY_END): the decoded message fields plus
  the raw payloads in hex (``"frames"``), so other tools need no protocol codec.
- attachment ``character/NAME`` (optional): the character file itself (.glb/.bvh, <= 32 MiB),
  so a take exported or replayed on another machine still finds it.
- metadata ``recording`` (clock, wall-clock epoch, library versions) and whatever rig-level
  metadata the caller passes (``mapping``, ``filters``, ``calibration``, ``character``): each a
  record whose single key ``"json"`` holds a JSON document (MCAP metadata is str -> str).

Crash safety: the writer thread closes a chunk at least every ``flush_interval_s`` (50 ms by
default) and hands it to the OS, so a crash or ``kill -9`` of the recorder loses at most that
plus the queue latency; ``fsync`` runs about once a second (power loss). `Take.open` reads the
summary when there is one and otherwise scans the records from the start, stopping at the first
damaged one, and says how much it recovered (`Take.recovery`). `repair_take` writes what was
recovered to a new file with a summary and indexes (`rig session repair`), leaving the take
as it is.

This module is part of `device/` and imports nothing of `rig/`.
"""

from __future__ import annotations

import bisect
import json
import os
import struct
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from device import messages
from device.errors import DeviceError
from device.messages import (
    AckStatus,
    MessageType,
    ProtocolError,
    decode_message,
    sample_payload_size,
)
from device.topology import Topology, TopologyAssembler

FRAMES_TOPIC = "/armature/frames"
FRAME_ENCODING = "tangible-rig-frame"
MARKERS_TOPIC = "/markers"
PROFILE = "tangible-rig"
FORMAT_VERSION = "1"

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT, _OP_ATTACHMENT_INDEX = 7, 8, 9, 10
_OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = (
    11,
    12,
    13,
    14,
    15,
)
_MAX_RECORD = 64 * 2**20  # no record of ours is near this: a larger length means damage


class SessionError(DeviceError):
    """A session file cannot be written or read (the message names the file and the problem)."""


# ---------------------------------------------------------------------------------------------
# Recording


@dataclass
class RecorderStats:
    """Counters of one take (read them any time; written by the recorder's threads)."""

    frames_written: int = 0
    frames_dropped: int = 0  # the queue was full (the disk could not keep up)
    markers: int = 0
    chunks: int = 0
    bytes_written: int = 0
    last_flushed_host_time_ns: int = 0  # newest frame time already handed to the OS
    writer_cpu_s: float = 0.0  # CPU time of the writer thread


def _json_metadata(value: Any) -> dict[str, str]:
    return {"json": json.dumps(value, sort_keys=True, default=str)}


class _TopologyCollector:
    """Assembles topology payloads into complete topologies (BEGIN, MODULE 0..n-1, END)."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []
        self.generation: int | None = None
        self.complete: list[bytes] = []  # the newest complete topology's payloads

    def feed(self, payload: bytes) -> list[bytes] | None:
        """Feed one topology payload; return the full list of payloads when one completes."""
        kind = payload[0]
        if len(payload) < 3:
            return None
        generation = payload[1] | (payload[2] << 8)
        if kind == MessageType.TOPOLOGY_BEGIN:
            self.frames = [payload]
            self.generation = generation
            return None
        if self.generation != generation or not self.frames:
            self.frames, self.generation = [], None
            return None
        self.frames.append(payload)
        if kind == MessageType.TOPOLOGY_END:
            done, self.frames, self.generation = self.frames, [], None
            begin = done[0]
            module_count = begin[3] if len(begin) > 3 else -1
            if len(done) != module_count + 2:
                return None
            self.complete = done
            return done
        return None


def _decode_fields(payload: bytes) -> dict[str, Any]:
    """The decoded message as a plain dict (for JSON attachments); {} if it does not decode."""
    from device.messages import decode_message, message_to_json

    try:
        return message_to_json(decode_message(payload))
    except Exception:  # the JSON copy is a convenience; the raw payload is the record
        return {}


class SessionWriter:
    """Writes one take. Not thread-safe: `SessionRecorder` drives it from its writer thread;
    tools and tests that synthesise takes call it directly (`add_frame` in time order)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, Any] | None = None,
        attachments: Mapping[str, tuple[str, bytes]] | None = None,
        chunk_size: int = 64 * 1024,
        compression: str = "zstd",
    ) -> None:
        """metadata: {record name: JSON value}; attachments: {name: (media type, bytes)}
        (e.g. the character file, so a take stays usable on another machine)."""
        from mcap.writer import CompressionType, IndexType, Writer

        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise SessionError(f"{self.path}: cannot create the session file: {exc}") from exc
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(
            compression, CompressionType.NONE
        )
        self._mcap = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=kind,
            # Chunk, attachment and metadata indexes; no per-message indexes (16 bytes a
            # frame): seeking bisects the chunk index and scans one small chunk.
            index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA,
            enable_crcs=True,
        )
        self._chunk_size = chunk_size
        self._compression = compression if kind != CompressionType.NONE else ""
        self._mcap.start(profile=PROFILE, library=f"tangible-rig/{_version()}")
        self._frames = self._mcap.register_channel(
            FRAMES_TOPIC,
            FRAME_ENCODING,
            0,
            {"payload": "type byte + body, no COBS/CRC/delimiter", "clock": "monotonic_ns"},
        )
        self._markers = self._mcap.register_channel(MARKERS_TOPIC, "json", 0)
        self._topology = _TopologyCollector()
        self._topology_count = 0
        self._have_hello = False
        self._sequence = 0
        self.last_host_time_ns = 0
        self.frames = 0
        self.closed = False
        recording = {
            "format_version": FORMAT_VERSION,
            "clock": "time.monotonic_ns (log_time of every message)",
            "start_wall_time_ns": time.time_ns(),
            "start_monotonic_ns": time.monotonic_ns(),
            "library": f"tangible-rig {_version()}",
        }
        self._mcap.add_metadata("recording", _json_metadata(recording))
        for name, value in (metadata or {}).items():
            self.add_metadata(name, value)
        now = time.monotonic_ns()
        for name, (media_type, data) in (attachments or {}).items():
            self.add_attachment(name, media_type, data, now)
        self.flush()

    def add_metadata(self, name: str, value: Any) -> None:
        """A metadata record `name` holding `value` as JSON (dicts, lists, strings, numbers)."""
        self._mcap.add_metadata(name, _json_metadata(value))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._mcap.add_attachment(time.time_ns(), log_time_ns, name, media_type, data)

    def add_frame(self, payload: bytes, host_time_ns: int) -> None:
        """One received frame payload with its host receive time (ns, monotonic clock)."""
        self._mcap.add_message(self._frames, host_time_ns, payload, host_time_ns, self._sequence)
        self._sequence += 1
        self.frames += 1
        self.last_host_time_ns = host_time_ns
        kind = payload[0] if payload else -1
        if kind == MessageType.HELLO:
            fields = _decode_fields(payload)
            fields["frame"] = payload.hex()
            fields["host_time_ns"] = host_time_ns
            name = "hello.json" if not self._have_hello else f"hello-{host_time_ns}.json"
            self._have_hello = True
            self.add_attachment(name, "application/json", json.dumps(fields).encode(), host_time_ns)
        elif MessageType.TOPOLOGY_BEGIN <= kind <= MessageType.TOPOLOGY_END:
            done = self._topology.feed(payload)
            if done is not None:
                self._write_topology(done, host_time_ns)

    def _write_topology(self, payloads: list[bytes], host_time_ns: int) -> None:
        generation = payloads[0][1] | (payloads[0][2] << 8)
        document = {
            "generation": generation,
            "host_time_ns": host_time_ns,
            "frames": [p.hex() for p in payloads],
            "modules": [_decode_fields(p) for p in payloads[1:-1]],
        }
        name = f"topology/{self._topology_count:04d}-gen{generation}.json"
        self._topology_count += 1
        self.add_attachment(name, "application/json", json.dumps(document).encode(), host_time_ns)

    def add_frame_block(self, payloads: np.ndarray, host_time_ns: np.ndarray) -> None:
        """Many frames of one length at once: payloads (N, L) uint8, host_time_ns (N,) int64,
        in time order. Builds the chunks with numpy (synthetic takes, benchmarks); the records
        are the ones `add_frame` writes. Topology and HELLO frames must go through `add_frame`.
        """
        from mcap.data_stream import RecordBuilder
        from mcap.records import Chunk, ChunkIndex

        payloads = np.ascontiguousarray(payloads, np.uint8)
        n, length = payloads.shape
        if n == 0:
            return
        self.flush()
        mcap = self._mcap
        stream = self._file
        indices = mcap._Writer__chunk_indices  # noqa: SLF001 - mcap has no raw-chunk API
        statistics = mcap._Writer__statistics  # noqa: SLF001
        record_size = 9 + 22 + length
        per_chunk = max(1, self._chunk_size // record_size)
        times = np.asarray(host_time_ns, np.int64)
        for first in range(0, n, per_chunk):
            last = min(n, first + per_chunk)
            m = last - first
            rec = np.empty((m, record_size), np.uint8)
            rec[:, 0] = _OP_MESSAGE
            rec[:, 1:9] = np.full(m, 22 + length, "<u8").view(np.uint8).reshape(m, 8)
            rec[:, 9:11] = np.full(m, self._frames, "<u2").view(np.uint8).reshape(m, 2)
            seq = np.arange(self._sequence, self._sequence + m, dtype="<u4")
            rec[:, 11:15] = seq.view(np.uint8).reshape(m, 4)
            stamp = times[first:last].astype("<u8").view(np.uint8).reshape(m, 8)
            rec[:, 15:23] = stamp
            rec[:, 23:31] = stamp
            rec[:, 31:] = payloads[first:last]
            raw = rec.tobytes()
            compressed, compression = self._compress(raw)
            chunk = Chunk(
                compression=compression,
                data=compressed,
                message_start_time=int(times[first]),
                message_end_time=int(times[last - 1]),
                uncompressed_crc=zlib.crc32(raw),
                uncompressed_size=len(raw),
            )
            builder = RecordBuilder()
            chunk.write(builder)
            data = builder.end()
            offset = stream.tell()
            stream.write(data)
            indices.append(
                ChunkIndex(
                    message_start_time=chunk.message_start_time,
                    message_end_time=chunk.message_end_time,
                    chunk_start_offset=offset,
                    chunk_length=len(data),
                    message_index_offsets={},
                    message_index_length=0,
                    compression=compression,
                    compressed_size=len(compressed),
                    uncompressed_size=len(raw),
                )
            )
            statistics.chunk_count += 1
            statistics.message_count += m
            statistics.channel_message_counts[self._frames] += m
            if statistics.message_start_time == 0:
                statistics.message_start_time = chunk.message_start_time
            statistics.message_end_time = max(statistics.message_end_time, chunk.message_end_time)
            self._sequence += m
        self.frames += n
        self.last_host_time_ns = int(times[-1])

    def _compress(self, raw: bytes) -> tuple[bytes, str]:
        if self._compression == "zstd":
            import zstandard

            return zstandard.ZstdCompressor().compress(raw), "zstd"
        if self._compression == "lz4":
            import lz4.frame

            return lz4.frame.compress(raw), "lz4"
        return raw, ""

    def add_marker(self, label: str, host_time_ns: int) -> None:
        data = json.dumps({"label": label, "host_time_ns": host_time_ns}).encode()
        self._mcap.add_message(self._markers, host_time_ns, data, host_time_ns, 0)

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (survives a kill of the process)."""
        self._mcap.flush()

    def fsync(self) -> None:
        os.fsync(self._file.fileno())

    def bytes_written(self) -> int:
        return self._file.tell()

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file."""
        if self.closed:
            return
        self.closed = True
        try:
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()


def _version() -> str:
    try:
        from device import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "0"


class SessionRecorder:
    """Taps a driver's raw frames into takes. Register `on_frame` as the driver's frame
    listener once (`attach(driver)`); `start(path)` / `stop()` (or `toggle()`) record takes.

    The listener runs on the driver's reader thread and only appends to a bounded queue; a
    writer thread builds the MCAP records, closes a chunk every `flush_interval_s` and fsyncs
    every `fsync_interval_s`. While not recording the listener only remembers the newest HELLO
    and topology payloads, so a take started mid-session begins with them.

    Also the viewer's recorder hook: `.recording`, `.toggle()`, `.add_marker(label)`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | Callable[[], str | os.PathLike[str]] | None = None,
        *,
        metadata: Mapping[str, Any] | Callable[[], Mapping[str, Any]] | None = None,
        attachments: Mapping[str, tuple[str, bytes]]
        | Callable[[], Mapping[str, tuple[str, bytes]]]
        | None = None,
        flush_interval_s: float = 0.05,
        fsync_interval_s: float = 1.0,
        max_queued_frames: int = 20_000,
        on_flush: Callable[[RecorderStats], None] | None = None,
    ) -> None:
        self._path = path
        self._metadata = metadata
        self._attachments = attachments
        self.flush_interval_s = flush_interval_s
        self.fsync_interval_s = fsync_interval_s
        # deque.append/popleft are atomic: the reader thread never takes a lock or waits.
        self._queue: deque[tuple[Any, ...]] = deque()
        self._max_queued = max_queued_frames
        self._stop_writer = threading.Event()
        self._lock = threading.Lock()
        self._writer_thread: threading.Thread | None = None
        self._hello: tuple[bytes, int] | None = None
        self._topology = _TopologyCollector()
        self._topology_time_ns = 0
        self._recording = False
        self._error: BaseException | None = None
        self._on_flush = on_flush
        self._driver: Any = None
        self.stats = RecorderStats()
        self.current_path: Path | None = None
        self.takes: list[Path] = []

    # -- driver side (reader thread) ---------------------------------------------------------

    def attach(self, driver: Any) -> SessionRecorder:
        """Listen to `driver`'s frames (attach before `driver.start()` to record the handshake;
        a take started later begins with the newest HELLO and a fresh topology)."""
        self._driver = driver
        driver.add_frame_listener(self.on_frame)
        return self

    def detach(self) -> None:
        driver, self._driver = self._driver, None
        if driver is not None and hasattr(driver, "remove_frame_listener"):
            driver.remove_frame_listener(self.on_frame)

    def on_frame(self, frame: bytes, host_time_ns: int) -> None:
        """The driver's frame listener: cheap, never blocks."""
        if self._recording:
            if len(self._queue) < self._max_queued:
                self._queue.append((frame, host_time_ns))
            else:  # the disk cannot keep up: bounded memory, counted loss
                self.stats.frames_dropped += 1
            return
        kind = frame[0] if frame else -1
        if kind == MessageType.HELLO:
            self._hello = (bytes(frame), host_time_ns)
        elif MessageType.TOPOLOGY_BEGIN <= kind <= MessageType.TOPOLOGY_END:
            if self._topology.feed(bytes(frame)) is not None:
                self._topology_time_ns = host_time_ns

    # -- control ----------------------------------------------------------------------------

    @property
    def recording(self) -> bool:
        return self._recording

    def start(
        self,
        path: str | os.PathLike[str] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> Path:
        """Start a take at `path` (or the recorder's path / path factory). Returns the path."""
        with self._lock:
            if self._recording:
                raise SessionError(f"{self.current_path}: already recording")
            if path is None:
                if self._path is None:
                    raise SessionError("no output path given for the recording")
                path = self._path() if callable(self._path) else self._path
            if metadata is None:
                metadata = self._metadata() if callable(self._metadata) else self._metadata
            attachments = self._attachments() if callable(self._attachments) else self._attachments
            writer = SessionWriter(path, metadata=metadata, attachments=attachments)
            # What came before the take: the newest HELLO and topology, at their receive times.
            hello = self._hello
            driver_hello = getattr(self._driver, "hello", None)
            if hello is None and driver_hello is not None:
                from device.messages import encode_message

                hello = (encode_message(driver_hello), time.monotonic_ns())
            if hello is not None:
                writer.add_frame(*hello)
            for payload in self._topology.complete:
                writer.add_frame(payload, self._topology_time_ns)
            writer.flush()
            ask_topology = not self._topology.complete and getattr(self._driver, "connected", False)
            self.stats = RecorderStats()
            self._error = None
            self.current_path = writer.path
            self._queue.clear()
            self._stop_writer.clear()
            self._writer_thread = threading.Thread(
                target=self._write_loop, args=(writer,), name="session-writer", daemon=True
            )
            self._recording = True
            self._writer_thread.start()
            if ask_topology:
                # Attached mid-session: have the device send its topology into the take.
                try:
                    self._driver.request_topology()
                except DeviceError:
                    pass
            return writer.path

    def stop(self) -> Path | None:
        """Finish the take (drain the queue, write the summary). Returns its path."""
        with self._lock:
            if not self._recording:
                return None
            self._recording = False
            self._stop_writer.set()
            assert self._writer_thread is not None
            self._writer_thread.join()
            self._writer_thread = None
            path = self.current_path
            if path is not None:
                self.takes.append(path)
            if self._error is not None:
                raise SessionError(f"{path}: recording failed: {self._error}") from self._error
            return path

    def toggle(self) -> bool:
        """Start or stop a take; returns whether it is recording now."""
        if self._recording:
            self.stop()
        else:
            self.start()
        return self._recording

    def add_marker(self, label: str, host_time_ns: int | None = None) -> None:
        """A user marker at `host_time_ns` (default: now, on the driver's clock)."""
        if not self._recording:
            return
        stamp = time.monotonic_ns() if host_time_ns is None else host_time_ns
        self._queue.append(("marker", str(label), stamp))

    def close(self) -> None:
        self.stop()

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- writer thread ----------------------------------------------------------------------

    def _write_loop(self, writer: SessionWriter) -> None:
        """Every `flush_interval_s`: drain the queue into the open chunk, close the chunk and
        hand it to the OS; fsync every `fsync_interval_s`; on stop, drain and finish."""
        stats = self.stats
        pending = self._queue
        popleft = pending.popleft
        stop = self._stop_writer
        cpu_start = time.thread_time()
        next_fsync = time.monotonic() + self.fsync_interval_s
        try:
            running = True
            while running:
                running = not stop.wait(self.flush_interval_s)
                written = 0
                while pending:
                    item = popleft()
                    if len(item) == 2:
                        writer.add_frame(item[0], item[1])
                        written += 1
                    else:
                        writer.add_marker(item[1], item[2])
                        stats.markers += 1
                if written or not running:
                    writer.flush()
                    stats.frames_written += written
                    stats.chunks += 1
                    stats.last_flushed_host_time_ns = writer.last_host_time_ns
                    stats.bytes_written = writer.bytes_written()
                    if self._on_flush is not None:
                        self._on_flush(stats)
                now = time.monotonic()
                if now >= next_fsync:
                    writer.fsync()
                    next_fsync = now + self.fsync_interval_s
                stats.writer_cpu_s = time.thread_time() - cpu_start
        except BaseException as exc:  # reported by stop()
            self._error = exc
            self._recording = False
        finally:
            pending.clear()
            try:
                writer.close()
            except Exception as exc:
                self._error = self._error or exc
            stats.bytes_written = writer.path.stat().st_size if writer.path.exists() else 0


# ---------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class Recovery:
    """How a take was read: `complete` when the summary was intact; otherwise how far the
    sequential scan got and why it stopped."""

    complete: bool
    file_bytes: int
    recovered_bytes: int  # bytes of intact records from the start
    reason: str  # "" when complete

    @property
    def recovered(self) -> bool:
        return not self.complete


@dataclass(frozen=True)
class RecordedTopology:
    """A topology the device sent: its receive time, generation and raw payloads."""

    host_time_ns: int
    generation: int
    frames: tuple[bytes, ...]
    modules: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True)
class Marker:
    host_time_ns: int
    label: str


@dataclass(frozen=True)
class _ChunkRef:
    start_ns: int
    end_ns: int
    offset: int  # of the chunk record (opcode byte)
    length: int  # of the whole record


@dataclass(frozen=True)
class SampleArrays(messages.SampleArrays):
    """`device.messages.SampleArrays` of N recorded SAMPLE payloads of one channel count C,
    with their receive times: host_time_ns (N,) int64; `index` (N,) is each sample's
    position among the payloads decoded."""

    host_time_ns: np.ndarray

    @property
    def channel_count(self) -> int:
        return int(self.counts.shape[1])


def decode_sample_payloads(payloads: list[bytes], host_time_ns: np.ndarray) -> SampleArrays:
    """Batch-decode N SAMPLE payloads that all have the same channel count.

    payloads: N bytes objects of equal length; host_time_ns (N,) int64. The layout is
    `device.messages.sample_dtype` (PROTOCOL.md section 4); the channel count is taken from
    the payloads and checked.
    """
    n = len(payloads)
    if n == 0:
        empty = [np.zeros(0, t) for t in (np.uint32, np.uint64, np.uint16, np.uint8)]
        counts, faults = np.zeros((0, 0), np.uint16), np.zeros((0, 0), bool)
        return SampleArrays(*empty, counts, faults, np.zeros(0, np.int64), np.zeros(0, np.int64))
    raw = np.frombuffer(b"".join(payloads), np.uint8).reshape(n, -1)
    c = int(raw[0, 15])
    if raw.shape[1] != sample_payload_size(c) or np.any(raw[:, 15] != c):
        raise SessionError("SAMPLE payloads of different channel counts in one batch")
    records = raw.view(messages.sample_dtype(c)).reshape(n)
    faults = np.unpackbits(records["faults"], axis=1, count=c, bitorder="little").view(np.bool_)
    return SampleArrays(
        index=np.arange(n, dtype=np.int64),
        host_time_ns=np.asarray(host_time_ns, np.int64),
        sequence=records["sequence"].astype(np.uint32),
        device_time_us=records["device_time_us"].astype(np.uint64),
        topology_generation=records["topology_generation"].astype(np.uint16),
        flags=records["flags"].copy(),
        counts=records["counts"].astype(np.uint16),
        faults=faults,
    )


def _parse_chunk_messages(data: bytes) -> list[tuple[int, int, bytes]]:
    """(channel_id, log_time_ns, data) of every Message record in decompressed chunk data."""
    out: list[tuple[int, int, bytes]] = []
    unpack_header = struct.Struct("<BQ").unpack_from
    unpack_message = struct.Struct("<HIQQ").unpack_from
    pos, end = 0, len(data)
    while pos + 9 <= end:
        opcode, length = unpack_header(data, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            raise SessionError("chunk record runs past the chunk")
        if opcode == _OP_MESSAGE:
            channel_id, _seq, log_time, _pub = unpack_message(data, body)
            out.append((channel_id, log_time, data[body + 22 : pos]))
    return out


def _chunk_body(body: bytes) -> tuple[int, int, bytes, bool]:
    """A Chunk record's body (after opcode and length) -> (message start ns, message end ns,
    decompressed records, whether they match the chunk's CRC, true when it has none)."""
    start_ns, end_ns, usize, crc = struct.unpack_from("<QQQI", body, 0)
    clen = struct.unpack_from("<I", body, 28)[0]
    compression = body[32 : 32 + clen].decode()
    dlen = struct.unpack_from("<Q", body, 32 + clen)[0]
    raw = _decompress(compression, body[40 + clen : 40 + clen + dlen], usize)
    return start_ns, end_ns, raw, not crc or zlib.crc32(raw) == crc


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise SessionError(f"unsupported chunk compression {compression!r}")


class Take:
    """A recorded session, read lazily through the chunk index (seeking reads only the chunks
    it needs). Open with `Take.open(path)`; `chunks_read` counts chunk reads (for tests).

    Times are the recording's host clock in ns (`start_ns` .. `end_ns`); `*_s` helpers are
    seconds from `start_ns`, the first SAMPLE (or first frame) of the take.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.recovery: Recovery
        self.channels: dict[int, str] = {}  # channel id -> topic
        self.chunks: list[_ChunkRef] = []
        self.metadata: dict[str, Any] = {}
        self.hello_frame: bytes | None = None
        self.topologies: list[RecordedTopology] = []
        self.attachments: dict[str, bytes] = {}
        self.chunks_read = 0
        self.frame_count_hint = 0
        self.profile = ""  # the MCAP header's profile ("tangible-rig" for our takes)
        self._file = None
        self._chunk_starts: list[int] = []
        self._cache: tuple[int, list[tuple[int, int, bytes]]] | None = None

    # -- opening ----------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Take:
        take = cls(Path(path))
        take._open()
        return take

    def _open(self) -> None:
        path = self.path
        if not path.exists():
            raise SessionError(f"{path}: no such session file")
        if path.is_dir():
            raise SessionError(f"{path}: is a directory, not a session file (.mcap)")
        size = path.stat().st_size
        if size == 0:
            raise SessionError(f"{path}: the file is empty (0 bytes): not a recorded session")
        self._file = open(path, "rb")  # noqa: SIM115 - closed in close()
        head = self._file.read(8)
        if head != MCAP_MAGIC:
            self._file.close()
            what = "a PNG image" if head.startswith(b"\x89PNG") else "not an MCAP file"
            raise SessionError(
                f"{path}: {what} (no MCAP magic at the start): not a Tangible Rig session"
            )
        if not self._open_summary(size):
            self._scan(size)
        if FRAMES_TOPIC not in self.channels.values():
            if self.recovery.complete or self.channels or self.profile not in ("", PROFILE):
                self._file.close()
                raise SessionError(
                    f"{path}: an MCAP file without a {FRAMES_TOPIC} channel: "
                    "not a Tangible Rig session"
                )
        self._chunk_starts = [c.start_ns for c in self.chunks]
        self._read_attachment_documents()
        self.frames_channel = next(
            (cid for cid, topic in self.channels.items() if topic == FRAMES_TOPIC), -1
        )
        self.markers_channel = next(
            (cid for cid, topic in self.channels.items() if topic == MARKERS_TOPIC), -1
        )

    def _open_summary(self, size: int) -> bool:
        """Read the summary section; False if there is none or it is damaged."""
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader
        from mcap.records import Attachment, Metadata
        from mcap.stream_reader import StreamReader

        assert self._file is not None
        try:
            if size < 8 + 9 + 20 + 8:
                return False
            self._file.seek(size - 8)
            if self._file.read(8) != MCAP_MAGIC:
                return False
            self._file.seek(0)
            reader = SeekingReader(self._file)
            summary = reader.get_summary()
            if summary is None or not summary.chunk_indexes:
                return False
            self.profile = reader.get_header().profile
            self.channels = {cid: ch.topic for cid, ch in summary.channels.items()}
            self.chunks = sorted(
                (
                    _ChunkRef(i.message_start_time, i.message_end_time, i.chunk_start_offset,
                              i.chunk_length)
                    for i in summary.chunk_indexes
                ),
                key=lambda c: c.offset,
            )  # fmt: skip
            for index in summary.metadata_indexes:
                self._file.seek(index.offset)
                record = next(StreamReader(self._file, skip_magic=True).records)
                if isinstance(record, Metadata):
                    self.metadata[record.name] = _metadata_value(record.metadata)
            for index in summary.attachment_indexes:
                self._file.seek(index.offset)
                record = next(StreamReader(self._file, skip_magic=True).records)
                if isinstance(record, Attachment):
                    self.attachments[record.name] = record.data
            if summary.statistics is not None:
                self.frame_count_hint = int(
                    summary.statistics.channel_message_counts.get(
                        next((c for c, t in self.channels.items() if t == FRAMES_TOPIC), -1), 0
                    )
                )
        except (McapError, ValueError, struct.error, EOFError, OSError, KeyError, StopIteration):
            self.channels, self.chunks, self.metadata, self.attachments = {}, [], {}, {}
            return False
        except Exception as exc:  # mcap raises its own EndOfFile and friends
            if type(exc).__module__.startswith("mcap"):
                self.channels, self.chunks, self.metadata, self.attachments = {}, [], {}, {}
                return False
            raise
        self.recovery = Recovery(True, size, size, "")
        return True

    def _scan(self, size: int) -> None:
        """Recover a take without (usable) summary: read records from the start, stop at the
        first damaged one."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Attachment, Channel, Metadata

        f = self._file
        assert f is not None
        f.seek(8)
        pos = 8
        reason = "the file ends without a summary (the recorder did not finish)"
        while True:
            header = f.read(9)
            if len(header) == 0:
                break
            if len(header) < 9:
                reason = f"the file is cut inside a record header at byte {pos}"
                break
            opcode, length = struct.unpack("<BQ", header)
            if opcode == 0 or opcode > 0x7F or length > _MAX_RECORD:
                reason = f"damaged record at byte {pos} (opcode {opcode:#x}, length {length})"
                break
            body = f.read(length)
            if len(body) < length:
                reason = f"the file is cut inside a record at byte {pos} (lost the last record)"
                break
            stream = ReadDataStream(_BytesReader(body))
            try:
                if opcode == _OP_CHUNK:
                    start_ns, end_ns, raw, crc_ok = _chunk_body(body)
                    if not crc_ok:
                        reason = f"chunk at byte {pos} fails its CRC check"
                        break
                    self._scan_chunk_channels(raw)
                    self.chunks.append(_ChunkRef(start_ns, end_ns, pos, 9 + length))
                elif opcode == _OP_HEADER:
                    (size_of_profile,) = struct.unpack_from("<I", body, 0)
                    self.profile = body[4 : 4 + size_of_profile].decode("utf-8", "replace")
                elif opcode == _OP_CHANNEL:
                    channel = Channel.read(stream)
                    self.channels[channel.id] = channel.topic
                elif opcode == _OP_METADATA:
                    record = Metadata.read(stream)
                    self.metadata[record.name] = _metadata_value(record.metadata)
                elif opcode == _OP_ATTACHMENT:
                    record = Attachment.read(stream)
                    self.attachments[record.name] = record.data
                elif opcode == _OP_DATA_END:
                    pos += 9 + length  # the data section is whole; only the summary is bad
                    reason = "the summary section is damaged; the data section is complete"
                    break
            except Exception as exc:  # any parse failure is damage at this record
                reason = f"damaged record at byte {pos}: {exc}"
                break
            pos += 9 + length
        self.recovery = Recovery(False, size, pos, reason)

    def _scan_chunk_channels(self, raw: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel

        unpack_header = struct.Struct("<BQ").unpack_from
        pos = 0
        while pos + 9 <= len(raw):
            opcode, length = unpack_header(raw, pos)
            if opcode == _OP_CHANNEL:
                channel = Channel.read(
                    ReadDataStream(_BytesReader(raw[pos + 9 : pos + 9 + length]))
                )
                self.channels[channel.id] = channel.topic
            elif opcode == _OP_MESSAGE:
                self.frame_count_hint += 1
            pos += 9 + length

    def _read_attachment_documents(self) -> None:
        hello = self.attachments.get("hello.json")
        if hello is not None:
            try:
                self.hello_frame = bytes.fromhex(json.loads(hello)["frame"])
            except (ValueError, KeyError):
                self.hello_frame = None
        topologies = []
        for name in sorted(n for n in self.attachments if n.startswith("topology/")):
            try:
                doc = json.loads(self.attachments[name])
                topologies.append(
                    RecordedTopology(
                        int(doc["host_time_ns"]),
                        int(doc["generation"]),
                        tuple(bytes.fromhex(h) for h in doc["frames"]),
                        tuple(doc.get("modules", ())),
                    )
                )
            except (ValueError, KeyError, TypeError):
                continue  # a damaged copy; the raw frames in the stream still hold it
        topologies.sort(key=lambda t: t.host_time_ns)
        self.topologies = topologies
        if self.hello_frame is None or not self.topologies:
            self._rebuild_from_stream()

    def _rebuild_from_stream(self) -> None:
        """HELLO/topologies from the raw stream (takes whose attachments were lost)."""
        collector = _TopologyCollector()
        topologies: list[RecordedTopology] = []
        for t, payload in self.iter_frames():
            kind = payload[0] if payload else -1
            if kind == MessageType.HELLO and self.hello_frame is None:
                self.hello_frame = payload
            elif MessageType.TOPOLOGY_BEGIN <= kind <= MessageType.TOPOLOGY_END:
                done = collector.feed(payload)
                if done is not None:
                    gen = done[0][1] | (done[0][2] << 8)
                    topologies.append(RecordedTopology(t, gen, tuple(done)))
        if not self.topologies:
            self.topologies = topologies

    # -- reading ----------------------------------------------------------------------------

    def _chunk_messages(self, index: int) -> list[tuple[int, int, bytes]]:
        if self._cache is not None and self._cache[0] == index:
            return self._cache[1]
        ref = self.chunks[index]
        assert self._file is not None
        self._file.seek(ref.offset)
        record = self._file.read(ref.length)
        self.chunks_read += 1
        body = record[9:]
        try:
            _, _, raw, crc_ok = _chunk_body(body)
        except Exception as exc:
            raise SessionError(
                f"{self.path}: chunk at byte {ref.offset} is damaged ({exc}); "
                "run `rig session info` on the file"
            ) from exc
        if not crc_ok:
            raise SessionError(f"{self.path}: chunk at byte {ref.offset} fails its CRC check")
        messages = _parse_chunk_messages(raw)
        self._cache = (index, messages)
        return messages

    def _first_chunk_at(self, host_time_ns: int) -> int:
        """Index of the first chunk that may hold messages at or after `host_time_ns`."""
        i = bisect.bisect_right(self._chunk_starts, host_time_ns) - 1
        i = max(i, 0)
        # Chunks are in time order; step back over chunks that end after the time (overlap).
        while i > 0 and self.chunks[i - 1].end_ns >= host_time_ns:
            i -= 1
        return i

    def iter_messages(
        self, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, int, bytes]]:
        """(channel_id, host_time_ns, data) in file order, from `start_ns` (inclusive) to
        `end_ns` (exclusive), reading only the chunks that may hold them."""
        first = 0 if start_ns is None else self._first_chunk_at(start_ns)
        for i in range(first, len(self.chunks)):
            ref = self.chunks[i]
            if end_ns is not None and ref.start_ns >= end_ns:
                return
            for message in self._chunk_messages(i):
                t = message[1]
                if start_ns is not None and t < start_ns:
                    continue
                if end_ns is not None and t >= end_ns:
                    continue
                yield message

    def iter_frames(
        self, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, bytes]]:
        """(host_time_ns, payload) of every recorded frame in the range."""
        channel = getattr(self, "frames_channel", None)
        if channel is None:
            channel = next((c for c, t in self.channels.items() if t == FRAMES_TOPIC), -1)
        for cid, t, data in self.iter_messages(start_ns, end_ns):
            if cid == channel:
                yield t, data

    def markers(self) -> list[Marker]:
        out = []
        for cid, t, data in self.iter_messages():
            if cid == self.markers_channel:
                try:
                    out.append(Marker(t, str(json.loads(data)["label"])))
                except (ValueError, KeyError):
                    continue
        return out

    @property
    def start_ns(self) -> int:
        """Host time of the take's first SAMPLE (the origin of `position_s`)."""
        if not hasattr(self, "_start_ns"):
            self._start_ns = self._find_first_sample_ns()
        return self._start_ns

    @property
    def end_ns(self) -> int:
        if not self.chunks:
            return self.start_ns
        return max(self.chunks[-1].end_ns, self.start_ns)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def _find_first_sample_ns(self) -> int:
        for t, payload in self.iter_frames():
            if payload and payload[0] == MessageType.SAMPLE:
                return t
        return self.chunks[0].start_ns if self.chunks else 0

    def topology_at(self, host_time_ns: int) -> RecordedTopology | None:
        """The newest topology completed at or before `host_time_ns` (else the first one)."""
        best = None
        for topology in self.topologies:
            if topology.host_time_ns <= host_time_ns:
                best = topology
        if best is None and self.topologies:
            best = self.topologies[0]
        return best

    def metadata_value(self, name: str, default: Any = None) -> Any:
        return self.metadata.get(name, default)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Take:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Decoding a take: the frames as the driver would have assembled them (topologies, samples)


@dataclass
class TakeSegment:
    """The samples of one topology generation, in receive order.

    topology  device.topology.Topology in force; samples SampleArrays (N of them, C channels);
    angles (N, C) float64 radians (the topology's calibration applied).
    """

    topology: Topology
    samples: SampleArrays
    angles: np.ndarray
    after_reboot: bool = False  # the device rebooted just before it (its sequence restarted)

    @property
    def host_time_ns(self) -> np.ndarray:
        return self.samples.host_time_ns


@dataclass
class DecodedTake:
    """Everything decoded from a take's frames (read-only after `decode_take`)."""

    start_ns: int
    end_ns: int
    segments: list[TakeSegment]
    frame_count: int
    stale_samples: int  # samples whose generation/channel count did not match the topology
    malformed_frames: int
    hellos: int
    topology_changes: list[tuple[int, int, int, int]]  # (host ns, generation, modules, channels)
    events: list[tuple[int, str, int]]  # (host ns, "attached"/"detached", module id)
    reboots: list[int] = field(default_factory=list)  # host ns of each HELLO after a sample


def _topology_from_payloads(payloads: Sequence[bytes]) -> Topology:
    messages = [decode_message(p) for p in payloads]
    return Topology.from_messages(messages[0], messages[1:-1], messages[-1])


def decode_take(
    take: Take,
    start_ns: int | None = None,
    end_ns: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> DecodedTake:
    """Decode the frames of `take` between `start_ns` and `end_ns` (host clock, ns).

    The topology in force at `start_ns` is taken from the take's topology list, later ones
    from the stream, exactly as the driver assembles them; SAMPLEs whose generation or channel
    count does not match the current topology are dropped (stale), as the driver drops them.
    `progress(fraction)` is called now and then with the share of the range decoded.
    """
    current = None
    if start_ns is not None:
        recorded = take.topology_at(start_ns)
        if recorded is not None:
            try:
                current = _topology_from_payloads(recorded.frames)
            except (DeviceError, ProtocolError, ValueError):
                current = None
    assembler = TopologyAssembler()
    segments: list[TakeSegment] = []
    payloads: list[bytes] = []
    times: list[int] = []
    stale = malformed = frames = hellos = 0
    changes: list[tuple[int, int, int, int]] = []
    events: list[tuple[int, str, int]] = []

    reboots: list[int] = []

    def close_segment() -> None:
        if payloads and current is not None:
            samples = decode_sample_payloads(payloads, np.asarray(times, np.int64))
            after_reboot = bool(reboots) and (
                not segments or reboots[-1] > segments[-1].host_time_ns[-1]
            )
            segments.append(
                TakeSegment(
                    current, samples, current.counts_to_radians(samples.counts), after_reboot
                )
            )
        payloads.clear()
        times.clear()

    SAMPLE, HELLO = int(MessageType.SAMPLE), int(MessageType.HELLO)
    ATTACHED, DETACHED = int(MessageType.ATTACHED), int(MessageType.DETACHED)
    TOPOLOGY_BEGIN, TOPOLOGY_END = int(MessageType.TOPOLOGY_BEGIN), int(MessageType.TOPOLOGY_END)

    expected_length = -1
    generation = -1
    if current is not None:
        expected_length = sample_payload_size(current.channel_count)
        generation = current.generation
        changes.append(
            (start_ns or 0, current.generation, len(current.modules), current.channel_count)
        )
    first = last = None
    range_start = take.start_ns if start_ns is None else start_ns
    range_ns = max(1, (take.end_ns if end_ns is None else min(end_ns, take.end_ns)) - range_start)
    for t, payload in take.iter_frames(start_ns, end_ns):
        frames += 1
        if progress is not None and not frames & 0x3FFF:
            progress(min(1.0, max(0.0, (t - range_start) / range_ns)))
        kind = payload[0] if payload else -1
        if kind == SAMPLE:
            first = t if first is None else first
            last = t
            if len(payload) == expected_length and (payload[13] | (payload[14] << 8)) == generation:
                payloads.append(payload)
                times.append(t)
            else:
                stale += 1
            continue
        if kind == HELLO:
            hellos += 1
            if first is not None:
                # The device rebooted mid-take (as the driver sees it live: an unsolicited
                # HELLO while streaming); its sequence restarts, so the segment ends here.
                close_segment()
                reboots.append(t)
            continue
        if TOPOLOGY_BEGIN <= kind <= TOPOLOGY_END or kind in (ATTACHED, DETACHED):
            try:
                message = decode_message(payload)
            except ProtocolError:
                malformed += 1
                continue
            if kind in (ATTACHED, DETACHED):
                events.append(
                    (t, "attached" if kind == ATTACHED else "detached", message.module_id)
                )
                continue
            try:
                topology = assembler.feed(message)
            except DeviceError:
                malformed += 1
                continue
            if topology is None:
                continue
            if current is not None and topology == current:
                continue  # the same generation again (a repeated REQUEST_TOPOLOGY)
            close_segment()
            current = topology
            expected_length = sample_payload_size(current.channel_count)
            generation = current.generation
            changes.append((t, current.generation, len(current.modules), current.channel_count))
    close_segment()
    start = first if first is not None else (start_ns or take.start_ns)
    end = last if last is not None else start
    return DecodedTake(
        start, end, segments, frames, stale, malformed, hellos, changes, events, reboots
    )


class _BytesReader:
    """A minimal file-like over bytes for mcap's ReadDataStream."""

    def __init__(self, data: bytes) -> None:
        self._data = data
        self._pos = 0

    def read(self, n: int) -> bytes:
        out = self._data[self._pos : self._pos + n]
        self._pos += len(out)
        return out


def _metadata_value(record: Mapping[str, str]) -> Any:
    if set(record) == {"json"}:
        try:
            return json.loads(record["json"])
        except ValueError:
            return record["json"]
    return dict(record)


# ---------------------------------------------------------------------------------------------
# Repair


@dataclass(frozen=True)
class RepairResult:
    """What `repair_take` wrote: `path` the repaired take (summary and indexes), from `source`.

    frames / messages   messages on the frames channel / on every channel, all kept
    chunks              chunk records copied (each one indexed in the new summary)
    kept_bytes          bytes of the source's data section copied unchanged
    source_bytes        size of the source file (which is left as it was)
    reason              why the source needed repair (its `Recovery.reason`)
    """

    path: Path
    source: Path
    frames: int
    messages: int
    chunks: int
    kept_bytes: int
    source_bytes: int
    reason: str


def repaired_path(path: str | os.PathLike[str]) -> Path:
    """Where `repair_take` writes by default: beside the take, `take.mcap` ->
    `take.repaired.mcap` (the damaged original is never touched)."""
    path = Path(path)
    stem = path.stem if path.suffix.lower() == ".mcap" else path.name
    return path.with_name(f"{stem}.repaired.mcap")


def repair_take(
    path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
) -> RepairResult | None:
    """Rewrite a take whose recorder did not finish (killed, crashed, power lost) as a
    complete MCAP file with a summary: every record `Take.open` recovers (header, metadata,
    attachments, chunks) copied byte for byte, then a DataEnd, the summary (channels,
    statistics, chunk, attachment and metadata indexes), summary offsets and the footer, so
    readers that seek (mcap's `SeekingReader`, other tools) open it through its indexes.

    Writes to `output` (default `repaired_path(path)`), through a temporary file in the same
    folder that is checked (it must open with an intact summary and hold every recovered
    message) before it takes the name; an existing file is never overwritten and the source
    is never modified, so no byte of either is lost. Returns None (and writes nothing) when
    the take is already intact. Raises SessionError naming the file when it is no take,
    when nothing of it can be recovered, or when `output` exists or is the take itself.
    """
    source = Path(path)
    out = repaired_path(source) if output is None else Path(output)
    with Take.open(source) as take:
        recovery = take.recovery
        if recovery.complete:
            return None
        if not take.chunks:
            raise SessionError(
                f"{source}: damaged before its first chunk of frames ({recovery.reason}); "
                "nothing of the take can be recovered"
            )
    if out.exists() and out.resolve() == source.resolve():
        raise SessionError(f"{out}: is the take being repaired; give another output (-o)")
    if out.exists():
        raise SessionError(
            f"{out}: already exists; delete it or give another output (-o) (nothing written)"
        )
    if not out.parent.resolve().is_dir():
        raise SessionError(f"{out}: the folder {out.parent} does not exist")
    import tempfile

    try:
        handle, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    except OSError as exc:
        raise SessionError(f"{out}: cannot write the repaired take: {exc}") from exc
    tmp = Path(tmp_name)
    try:
        with open(source, "rb") as src, os.fdopen(handle, "wb") as dst:
            kept, chunks = _copy_with_summary(src, dst, recovery.recovered_bytes)
            dst.flush()
            os.fsync(dst.fileno())
        frames, messages_kept = _check_repaired(source, tmp, out)
        os.replace(tmp, out)
    except OSError as exc:
        raise SessionError(f"{out}: cannot write the repaired take: {exc}") from exc
    finally:
        if tmp.exists():
            tmp.unlink()
    return RepairResult(
        path=out,
        source=source,
        frames=frames,
        messages=messages_kept,
        chunks=chunks,
        kept_bytes=kept,
        source_bytes=recovery.file_bytes,
        reason=recovery.reason,
    )


def _check_repaired(source: Path, repaired: Path, out: Path) -> tuple[int, int]:
    """Read the repaired file back through its summary next to the damaged source: it must
    be complete and hold every message the source's recovery holds, in the same order.
    Returns (frames, messages); SessionError naming `out` otherwise."""
    frames = messages_kept = 0
    with Take.open(source) as take, Take.open(repaired) as check:
        problem = "" if check.recovery.complete else check.recovery.reason
        ours = iter(take.iter_messages())
        for got in check.iter_messages():
            if problem:
                break
            want = next(ours, None)
            if (
                want is None
                or got[1:] != want[1:]
                or (check.channels.get(got[0]) != take.channels.get(want[0]))
            ):
                problem = f"message {messages_kept} differs"
            messages_kept += 1
            frames += check.channels.get(got[0]) == FRAMES_TOPIC
        if not problem and next(ours, None) is not None:
            problem = f"only {messages_kept} messages read back"
    if problem:
        raise SessionError(
            f"{out}: the repaired take does not read back as expected ({problem}); nothing written"
        )
    return frames, messages_kept


def _copy_with_summary(src: Any, dst: Any, end: int) -> tuple[int, int]:
    """Copy the intact records of `src` (bytes 0 .. `end`, as `Take._scan` found them) to
    `dst`, leaving out a DataEnd, and append DataEnd, summary and footer built from them (the
    layout mcap's `Writer.finish` writes). Returns (bytes copied, chunks copied)."""
    from collections import defaultdict

    from mcap.data_stream import ReadDataStream, RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import (
        Attachment,
        AttachmentIndex,
        Channel,
        ChunkIndex,
        DataEnd,
        Footer,
        Metadata,
        MetadataIndex,
        Schema,
        Statistics,
        SummaryOffset,
    )

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    chunk_indexes: list[ChunkIndex] = []
    attachment_indexes: list[AttachmentIndex] = []
    metadata_indexes: list[MetadataIndex] = []
    message_counts: dict[int, int] = defaultdict(int)
    span = [-1, 0]  # first and last log time of any message (-1: none yet)

    def note_records(raw: bytes) -> None:
        """Schemas, channels and message times of the records in decompressed chunk data."""
        unpack_header = struct.Struct("<BQ").unpack_from
        pos = 0
        while pos + 9 <= len(raw):
            opcode, length = unpack_header(raw, pos)
            body = raw[pos + 9 : pos + 9 + length]
            if opcode == _OP_MESSAGE:
                channel_id, _seq, log_time = struct.unpack_from("<HIQ", body, 0)
                message_counts[channel_id] += 1
                span[0] = log_time if span[0] < 0 else min(span[0], log_time)
                span[1] = max(span[1], log_time)
            elif opcode == _OP_CHANNEL:
                channel = Channel.read(ReadDataStream(_BytesReader(body)))
                channels[channel.id] = channel
            elif opcode == _OP_SCHEMA:
                schema = Schema.read(ReadDataStream(_BytesReader(body)))
                schemas[schema.id] = schema
            pos += 9 + length

    src.seek(0)
    dst.write(src.read(8))  # magic
    pos = 8
    while pos < end:
        src.seek(pos)
        opcode, length = struct.unpack("<BQ", src.read(9))
        if opcode in (_OP_DATA_END, _OP_FOOTER):
            break  # the summary is rebuilt below
        body = src.read(length)
        record_length = 9 + length
        stream = ReadDataStream(_BytesReader(body))
        if opcode == _OP_CHUNK:
            start_ns, end_ns, raw, _ = _chunk_body(body)
            note_records(raw)
            clen = struct.unpack_from("<I", body, 28)[0]
            compression = body[32 : 32 + clen].decode()
            compressed_size = struct.unpack_from("<Q", body, 32 + clen)[0]
            chunk_indexes.append(
                ChunkIndex(
                    message_start_time=start_ns,
                    message_end_time=end_ns,
                    chunk_start_offset=pos,
                    chunk_length=record_length,
                    message_index_offsets={},
                    message_index_length=0,
                    compression=compression,
                    compressed_size=compressed_size,
                    uncompressed_size=len(raw),
                )
            )
        elif opcode == _OP_CHANNEL:
            channel = Channel.read(stream)
            channels[channel.id] = channel
        elif opcode == _OP_SCHEMA:
            schema = Schema.read(stream)
            schemas[schema.id] = schema
        elif opcode == _OP_ATTACHMENT:
            record = Attachment.read(stream)
            attachment_indexes.append(
                AttachmentIndex(
                    offset=pos,
                    length=record_length,
                    create_time=record.create_time,
                    log_time=record.log_time,
                    data_size=len(record.data),
                    name=record.name,
                    media_type=record.media_type,
                )
            )
        elif opcode == _OP_METADATA:
            record = Metadata.read(stream)
            metadata_indexes.append(
                MetadataIndex(offset=pos, length=record_length, name=record.name)
            )
        dst.write(struct.pack("<BQ", opcode, length) + body)
        pos += record_length
    kept = pos

    builder = RecordBuilder()
    DataEnd(0).write(builder)  # 0: no data section CRC (the copied records keep their own)
    dst.write(builder.end())
    summary_start = kept + 9 + 4
    summary = RecordBuilder()
    offsets: list[SummaryOffset] = []

    def group(opcode: int, records: list[Any]) -> None:
        start = summary.count
        for record in records:
            record.write(summary)
        offsets.append(
            SummaryOffset(
                group_opcode=opcode,
                group_start=summary_start + start,
                group_length=summary.count - start,
            )
        )

    statistics = Statistics(
        attachment_count=len(attachment_indexes),
        channel_count=len(channels),
        channel_message_counts=dict(message_counts),
        chunk_count=len(chunk_indexes),
        message_count=sum(message_counts.values()),
        message_end_time=span[1],
        message_start_time=max(span[0], 0),
        metadata_count=len(metadata_indexes),
        schema_count=len(schemas),
    )
    group(Opcode.SCHEMA, [schemas[k] for k in sorted(schemas)])
    group(Opcode.CHANNEL, [channels[k] for k in sorted(channels)])
    group(Opcode.STATISTICS, [statistics])
    group(Opcode.CHUNK_INDEX, chunk_indexes)
    group(Opcode.ATTACHMENT_INDEX, attachment_indexes)
    group(Opcode.METADATA_INDEX, metadata_indexes)
    summary_offset_start = summary_start + summary.count
    for offset in offsets:
        offset.write(summary)
    data = summary.end()
    crc = zlib.crc32(
        struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
        zlib.crc32(data),
    )
    dst.write(data)
    builder = RecordBuilder()
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
           summary_crc=crc).write(builder)  # fmt: skip
    dst.write(builder.end())
    dst.write(MCAP_MAGIC)
    return kept, len(chunk_indexes)


# ---------------------------------------------------------------------------------------------
# Replay


@dataclass
class _ReplayState:
    streaming: bool = False
    paused: bool = False
    finished: bool = False
    position_ns: int = 0  # relative to take.start_ns
    clock_origin: float = 0.0  # time.monotonic() when position_ns was last set while playing
    pending: bytearray = field(default_factory=bytearray)  # encoded stream frames due now
    replies: bytearray = field(default_factory=bytearray)  # answers to the host's commands


class ReplayTransport:
    """A `Transport` that plays a take back: the driver's handshake is answered with the
    recorded HELLO and the topology in force; once the driver sends START_STREAM the recorded
    frames are emitted (re-encoded exactly as received) at their recorded host times, scaled
    by `speed`. ACK and PONG frames of the recording (answers to the live host) and the
    handshake's HELLO are not replayed: the replay answers this host's commands itself. A
    HELLO after the first sample (the device rebooted mid-take) is replayed, so the driver
    sees the reboot as it did live.

    Playback control (the viewer's `playback=` controller): `paused`, `pause()`, `resume()`,
    `toggle_pause()`, `step(n)`, `seek(t_s)`, `speed`, `loop`, `position_s`, `duration_s`,
    `finished`. Seeking re-emits the topology in force at the target time, then the frames
    from there. `open()` after `close()` resumes where playback was (driver reconnects).
    """

    def __init__(
        self, path: str | os.PathLike[str], speed: float = 1.0, loop: bool = False
    ) -> None:
        from device.framing import FrameDecoder, encode_frame

        self.path = Path(path)
        self.take = Take.open(self.path)
        if self.take.hello_frame is None:
            raise SessionError(
                f"{self.path}: the take holds no HELLO frame, so it cannot be replayed "
                "(record from before the device connects)"
            )
        if not self.take.topologies:
            raise SessionError(f"{self.path}: the take holds no complete topology to replay")
        self._encode = encode_frame
        self._decoder = FrameDecoder()
        self._speed = float(speed)
        if not self._speed > 0:
            raise SessionError(f"replay speed must be > 0 (got {speed})")
        self.loop = bool(loop)
        self._cond = threading.Condition()
        self._state = _ReplayState()
        self._cursor: Iterator[tuple[int, bytes]] | None = None
        self._next: tuple[int, bytes] | None = None  # next frame to emit (absolute time)
        self._open = False
        self._start_ns = self.take.start_ns
        self._end_ns = self.take.end_ns
        self._period_ns = self._estimate_period_ns()
        self._reset_cursor(0)
        self._state.pending.clear()

    # -- Transport --------------------------------------------------------------------------

    @property
    def info(self) -> Any:
        from device.transport import TransportInfo

        serial = ""
        try:
            from device.messages import decode_message

            serial = getattr(decode_message(self.take.hello_frame), "serial_number", "") or ""
        except Exception:
            serial = ""
        return TransportInfo(kind="replay", path=str(self.path), serial_number=serial)

    def open(self) -> None:
        with self._cond:
            self._open = True
            self._decoder = type(self._decoder)()
            if self._state.streaming and not self._state.paused:
                self._state.clock_origin = time.monotonic()
            self._state.streaming = False  # the driver handshakes again after a reconnect

    def close(self) -> None:
        with self._cond:
            if self._state.streaming and not self._state.paused:
                self._state.position_ns = self._position_ns_locked()
            self._open = False
            self._state.pending.clear()
            self._state.replies.clear()
            self._cond.notify_all()

    def write(self, data: bytes) -> None:
        for payload in self._decoder.feed(bytes(data)):
            self._on_command(payload)

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while True:
                replies = self._state.replies
                if replies:
                    out = bytes(replies[:max_bytes])
                    del replies[:max_bytes]
                    return out
                self._emit_due_locked(max_bytes)
                pending = self._state.pending
                if pending:
                    out = bytes(pending[:max_bytes])
                    del pending[:max_bytes]
                    return out
                now = time.monotonic()
                remaining = deadline - now
                if remaining <= 0:
                    return b""
                wait = remaining
                due = self._next_due_monotonic_locked()
                if due is not None:
                    wait = min(wait, max(0.0, due - now))
                self._cond.wait(wait)

    def __enter__(self) -> ReplayTransport:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- playback controller ----------------------------------------------------------------

    @property
    def duration_s(self) -> float:
        return max(0.0, (self._end_ns - self._start_ns) / 1e9)

    @property
    def position_s(self) -> float:
        with self._cond:
            return self._position_ns_locked() / 1e9

    @property
    def paused(self) -> bool:
        return self._state.paused

    @property
    def finished(self) -> bool:
        return self._state.finished

    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = float(value)
        if not value > 0:
            raise SessionError(f"replay speed must be > 0 (got {value})")
        with self._cond:
            self._rebase_locked()
            self._speed = value
            self._cond.notify_all()

    def pause(self) -> None:
        with self._cond:
            if not self._state.paused:
                self._state.position_ns = self._position_ns_locked()
                self._state.paused = True
            self._cond.notify_all()

    def resume(self) -> None:
        with self._cond:
            if self._state.paused:
                self._state.paused = False
                self._state.clock_origin = time.monotonic()
            if self._state.finished:
                self._seek_locked(0)
            self._cond.notify_all()

    def toggle_pause(self) -> None:
        if self._state.paused:
            self.resume()
        else:
            self.pause()

    def step(self, n: int = 1) -> None:
        """Pause, then move by `n` samples: forward emits the next n samples now; backward
        seeks n sample periods back."""
        with self._cond:
            if not self._state.paused:
                self._state.position_ns = self._position_ns_locked()
                self._state.paused = True
            if n >= 0:
                emitted = 0
                while emitted < n and self._next is not None:
                    t, payload = self._next
                    self._queue_frame_locked(payload)
                    self._state.position_ns = t - self._start_ns
                    if payload and payload[0] == MessageType.SAMPLE:
                        emitted += 1
                    self._advance_locked()
                # Also pass the non-sample frames up to the next sample (events, topology).
                while self._next is not None and self._next[1][:1] != bytes([MessageType.SAMPLE]):
                    if self._next[0] - self._start_ns > self._state.position_ns:
                        break
                    self._queue_frame_locked(self._next[1])
                    self._advance_locked()
            else:
                # Half a period early: the first sample at or after it is n samples back.
                target = self._state.position_ns - (-n) * self._period_ns - self._period_ns // 2
                self._seek_locked(max(0, target))
                self.step_locked_one()
            self._cond.notify_all()

    def step_locked_one(self) -> None:
        """Emit the one sample at the (paused) position after a backward step."""
        while self._next is not None:
            t, payload = self._next
            self._queue_frame_locked(payload)
            self._state.position_ns = t - self._start_ns
            self._advance_locked()
            if payload and payload[0] == MessageType.SAMPLE:
                break

    def seek(self, t_s: float) -> None:
        """Jump to `t_s` seconds from the start: re-emit the topology in force there, then the
        frames from there."""
        target = int(round(min(max(0.0, float(t_s)), self.duration_s) * 1e9))
        with self._cond:
            self._seek_locked(target)
            self._cond.notify_all()

    # -- internals --------------------------------------------------------------------------

    def _estimate_period_ns(self) -> int:
        times = []
        for t, payload in self.take.iter_frames(self._start_ns):
            if payload[:1] == bytes([MessageType.SAMPLE]):
                times.append(t)
                if len(times) >= 64:
                    break
        if len(times) >= 2:
            return max(1, int(np.median(np.diff(times))))
        return 1_000_000

    def _position_ns_locked(self) -> int:
        s = self._state
        if s.paused or not s.streaming or s.finished:
            return s.position_ns
        elapsed = (time.monotonic() - s.clock_origin) * 1e9 * self._speed
        return min(s.position_ns + int(elapsed), self._end_ns - self._start_ns)

    def _rebase_locked(self) -> None:
        self._state.position_ns = self._position_ns_locked()
        self._state.clock_origin = time.monotonic()

    def _next_due_monotonic_locked(self) -> float | None:
        s = self._state
        if self._next is None or s.paused or not s.streaming or not self._open:
            if s.streaming and not s.paused and self._next is None and self.loop:
                return time.monotonic()
            return None
        rel = (self._next[0] - self._start_ns - s.position_ns) / 1e9 / self._speed
        return s.clock_origin + rel

    def _reset_cursor(self, position_ns: int) -> None:
        self._cursor = self.take.iter_frames(self._start_ns + position_ns)
        self._next = None
        self._advance_locked()
        self._state.position_ns = position_ns
        self._state.clock_origin = time.monotonic()
        self._state.finished = self._next is None

    def _advance_locked(self) -> None:
        assert self._cursor is not None
        for t, payload in self._cursor:
            kind = payload[0] if payload else -1
            if kind in (MessageType.ACK, MessageType.PONG):
                continue  # answers to the recording host: the replay answers this host itself
            if t < self._start_ns and kind != MessageType.SAMPLE:
                continue  # the handshake (HELLO, topology): the replay answers it itself
            # A HELLO after the first sample is the device rebooting mid-take: it is replayed,
            # so the driver handles it as a live reboot (sequence restarts, new handshake).
            self._next = (t, payload)
            return
        self._next = None

    def _seek_locked(self, position_ns: int) -> None:
        self._state.pending.clear()
        self._reset_cursor(position_ns)
        topology = self.take.topology_at(self._start_ns + position_ns)
        if topology is not None and self._state.streaming:
            for payload in topology.frames:
                self._queue_frame_locked(payload)

    def _queue_frame_locked(self, payload: bytes) -> None:
        self._state.pending += self._encode(payload)

    def _emit_due_locked(self, max_bytes: int) -> None:
        s = self._state
        if not s.streaming or not self._open or s.paused:
            return
        position = s.position_ns + int((time.monotonic() - s.clock_origin) * 1e9 * self._speed)
        limit = self._start_ns + position
        while self._next is not None and self._next[0] <= limit and len(s.pending) < max_bytes:
            self._queue_frame_locked(self._next[1])
            self._advance_locked()
        if self._next is None and not s.finished:
            if self.loop:
                self._seek_locked(0)
                s.clock_origin = time.monotonic()
            else:
                s.position_ns = self._end_ns - self._start_ns
                s.clock_origin = time.monotonic()
                s.finished = True

    def _reply(self, payload: bytes) -> None:
        self._state.replies += self._encode(payload)

    def _ack(self, command: int, token: int, status: int = AckStatus.OK) -> None:
        self._reply(struct.pack("<BBHB", MessageType.ACK, command, token, status))

    def _on_command(self, payload: bytes) -> None:
        if len(payload) < 3:
            return
        kind = payload[0]
        token = payload[1] | (payload[2] << 8)
        with self._cond:
            s = self._state
            if kind == MessageType.HELLO_REQUEST:
                self._reply(self.take.hello_frame or b"")
                self._ack(kind, token)
            elif kind == MessageType.REQUEST_TOPOLOGY:
                topology = self.take.topology_at(self._start_ns + s.position_ns)
                for frame in topology.frames if topology else ():
                    self._reply(frame)
                self._ack(kind, token)
            elif kind == MessageType.START_STREAM:
                self._ack(kind, token)
                if not s.streaming:
                    s.streaming = True
                    s.clock_origin = time.monotonic()
            elif kind in (MessageType.STOP_STREAM, MessageType.SET_RATE):
                self._ack(kind, token)  # a replay's rate is the recording's
            elif kind == MessageType.PING and len(payload) >= 7:
                ping_token = struct.unpack_from("<I", payload, 3)[0]
                self._reply(
                    struct.pack("<BIQ", MessageType.PONG, ping_token, self._device_time_us())
                )
                self._ack(kind, token)
            else:
                self._ack(kind, token, AckStatus.UNSUPPORTED)  # ZERO_CALIBRATE cannot change a take
            self._cond.notify_all()

    def _device_time_us(self) -> int:
        if self._next is not None and self._next[1][:1] == bytes([MessageType.SAMPLE]):
            return struct.unpack_from("<Q", self._next[1], 5)[0]
        return 0
