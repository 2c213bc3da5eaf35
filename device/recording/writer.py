"""Recording takes: `SessionRecorder` taps a driver's raw frames into MCAP files written by
`SessionWriter` (the layout is in `device.recording.layout`).

Crash safety: the writer thread closes a chunk at least every ``flush_interval_s`` (50 ms by
default) and hands it to the OS, so a crash or ``kill -9`` of the recorder loses at most that
plus the queue latency; ``fsync`` runs about once a second (power loss). `Take.open` recovers
what an unfinished take holds; `repair_take` rewrites it with a summary.
"""

from __future__ import annotations

import json
import os
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from device.errors import DeviceError
from device.messages import (
    TOPOLOGY_TYPE_BYTES,
    Hello,
    MessageType,
    decode_message,
    encode_message,
    message_to_json,
    message_type,
)
from device.recording.layout import (
    FORMAT_VERSION,
    FRAME_ENCODING,
    FRAMES_TOPIC,
    MARKERS_TOPIC,
    OP_MESSAGE,
    PROFILE,
    SessionError,
    json_metadata,
    library_version,
)
from device.topology import Topology, TopologyAssembler

_HELLO = int(MessageType.HELLO)


class FrameSource(Protocol):
    """What a `SessionRecorder` needs from a driver (`device.driver.Driver` is one)."""

    def add_frame_listener(self, fn: Callable[[bytes, int], None]) -> None: ...

    def remove_frame_listener(self, fn: Callable[[bytes, int], None]) -> None: ...

    def request_topology(self) -> None: ...

    @property
    def hello(self) -> Hello | None: ...

    @property
    def connected(self) -> bool: ...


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


def _message_fields(payload: bytes) -> dict[str, Any]:
    """The decoded message as a plain dict (for JSON attachments); {} if it does not decode."""
    try:
        return message_to_json(decode_message(payload))
    except DeviceError:  # the JSON copy is a convenience; the raw payload is the record
        return {}


def _feed_topology(assembler: TopologyAssembler, payload: bytes) -> Topology | None:
    """The topology `payload` completes, if any; a malformed or invalid one completes none
    (the raw frames in the stream still hold it)."""
    try:
        return assembler.feed_payload(payload)
    except DeviceError:
        return None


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
        self._mcap.start(profile=PROFILE, library=f"tangible-rig/{library_version()}")
        self._frames = self._mcap.register_channel(
            FRAMES_TOPIC,
            FRAME_ENCODING,
            0,
            {"payload": "type byte + body, no COBS/CRC/delimiter", "clock": "monotonic_ns"},
        )
        self._markers = self._mcap.register_channel(MARKERS_TOPIC, "json", 0)
        self._topology = TopologyAssembler()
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
            "library": f"tangible-rig {library_version()}",
        }
        self._mcap.add_metadata("recording", json_metadata(recording))
        for name, value in (metadata or {}).items():
            self.add_metadata(name, value)
        now = time.monotonic_ns()
        for name, (media_type, data) in (attachments or {}).items():
            self.add_attachment(name, media_type, data, now)
        self.flush()

    def add_metadata(self, name: str, value: Any) -> None:
        """A metadata record `name` holding `value` as JSON (dicts, lists, strings, numbers)."""
        self._mcap.add_metadata(name, json_metadata(value))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._mcap.add_attachment(time.time_ns(), log_time_ns, name, media_type, data)

    def add_frame(self, payload: bytes, host_time_ns: int) -> None:
        """One received frame payload with its host receive time (ns, monotonic clock)."""
        self._mcap.add_message(self._frames, host_time_ns, payload, host_time_ns, self._sequence)
        self._sequence += 1
        self.frames += 1
        self.last_host_time_ns = host_time_ns
        kind = message_type(payload)
        if kind == _HELLO:
            fields = _message_fields(payload)
            fields["frame"] = payload.hex()
            fields["host_time_ns"] = host_time_ns
            name = "hello.json" if not self._have_hello else f"hello-{host_time_ns}.json"
            self._have_hello = True
            self.add_attachment(name, "application/json", json.dumps(fields).encode(), host_time_ns)
        elif kind in TOPOLOGY_TYPE_BYTES:
            topology = _feed_topology(self._topology, payload)
            if topology is not None:
                self._write_topology(topology, self._topology.frames, host_time_ns)

    def _write_topology(
        self, topology: Topology, payloads: tuple[bytes, ...], host_time_ns: int
    ) -> None:
        generation = topology.generation
        document = {
            "generation": generation,
            "host_time_ns": host_time_ns,
            "frames": [p.hex() for p in payloads],
            "modules": [_message_fields(p) for p in payloads[1:-1]],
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
        # mcap has no raw-chunk API: its writer's (name-mangled) index and statistics
        indices = mcap._Writer__chunk_indices  # type: ignore[attr-defined]
        statistics = mcap._Writer__statistics  # type: ignore[attr-defined]
        record_size = 9 + 22 + length
        per_chunk = max(1, self._chunk_size // record_size)
        times = np.asarray(host_time_ns, np.int64)
        for first in range(0, n, per_chunk):
            last = min(n, first + per_chunk)
            m = last - first
            rec = np.empty((m, record_size), np.uint8)
            rec[:, 0] = OP_MESSAGE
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
        self._topology = TopologyAssembler()  # the newest complete topology's frames
        self._topology_time_ns = 0
        self._recording = False
        self._error: BaseException | None = None
        self._on_flush = on_flush
        self._driver: FrameSource | None = None
        self.stats = RecorderStats()
        self.current_path: Path | None = None
        self.takes: list[Path] = []

    # -- driver side (reader thread) ---------------------------------------------------------

    def attach(self, driver: FrameSource) -> SessionRecorder:
        """Listen to `driver`'s frames (attach before `driver.start()` to record the handshake;
        a take started later begins with the newest HELLO and a fresh topology)."""
        self._driver = driver
        driver.add_frame_listener(self.on_frame)
        return self

    def detach(self) -> None:
        driver, self._driver = self._driver, None
        if driver is not None:
            driver.remove_frame_listener(self.on_frame)

    def on_frame(self, frame: bytes, host_time_ns: int) -> None:
        """The driver's frame listener: cheap, never blocks."""
        if self._recording:
            if len(self._queue) < self._max_queued:
                self._queue.append((frame, host_time_ns))
            else:  # the disk cannot keep up: bounded memory, counted loss
                self.stats.frames_dropped += 1
            return
        kind = message_type(frame)
        if kind == _HELLO:
            self._hello = (bytes(frame), host_time_ns)
        elif kind in TOPOLOGY_TYPE_BYTES:
            if _feed_topology(self._topology, bytes(frame)) is not None:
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
            driver = self._driver
            hello = self._hello
            driver_hello = None if driver is None else driver.hello
            if hello is None and driver_hello is not None:
                hello = (encode_message(driver_hello), time.monotonic_ns())
            if hello is not None:
                writer.add_frame(*hello)
            for payload in self._topology.frames:
                writer.add_frame(payload, self._topology_time_ns)
            writer.flush()
            ask_topology = not self._topology.frames and driver is not None and driver.connected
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
            if ask_topology and driver is not None:
                # Attached mid-session: have the device send its topology into the take.
                try:
                    driver.request_topology()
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
