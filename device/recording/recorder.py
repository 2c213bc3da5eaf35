"""`SessionRecorder`: taps a driver's raw frames into takes written by
`device.recording.writer.SessionWriter` on a writer thread of its own (the layout is in
`device.recording.layout`).

Crash safety: the writer thread closes a chunk at least every ``flush_interval_s`` (50 ms by
default) and hands it to the OS, so a crash or ``kill -9`` of the recorder loses at most that
plus the queue latency; ``fsync`` runs about once a second (power loss).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from device.errors import DeviceError
from device.messages import TOPOLOGY_TYPE_BYTES, Hello, MessageType, encode_message, message_type
from device.recording.layout import SessionError
from device.recording.viewer_channels import DEFAULT_JOINTS_RATE_HZ
from device.recording.writer import ChannelSpec, SessionWriter, feed_topology
from device.topology import TopologyAssembler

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
    messages_written: int = 0  # on the channels callers added (`SessionRecorder.write`)
    messages_dropped: int = 0
    chunks: int = 0
    bytes_written: int = 0
    last_flushed_host_time_ns: int = 0  # newest frame time already handed to the OS
    writer_cpu_s: float = 0.0  # CPU time of the writer thread


class SessionRecorder:
    """Taps a driver's raw frames into takes. Register `on_frame` as the driver's frame
    listener once (`attach(driver)`); `start(path)` / `stop()` (or `toggle()`) record takes.

    The listener runs on the driver's reader thread and only appends to a bounded queue; a
    writer thread builds the MCAP records, closes a chunk every `flush_interval_s` and fsyncs
    every `fsync_interval_s`. While not recording the listener only remembers the newest HELLO
    and topology payloads, so a take started mid-session begins with them.

    Also the viewer's recorder hook: `.recording`, `.toggle()`, `.add_marker(label)`.

    Takes are format 2 (wall-clock log_time, the joints and topology channels at
    `joints_rate_hz`; `SessionWriter`). Callers add channels of their own with `add_channel`
    (any time; each later take has them too) and `write` messages to them from any thread:
    `rig.session` writes the skeleton's transforms this way, so `device/` stays
    character-free.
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
        joints_rate_hz: float = DEFAULT_JOINTS_RATE_HZ,
    ) -> None:
        self._path = path
        self.joints_rate_hz = joints_rate_hz
        self._channel_specs: list[ChannelSpec] = []
        self._take_channels: list[int] = []  # the current take's channel id per spec
        self._log_time_offset_ns = 0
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
            if feed_topology(self._topology, bytes(frame)) is not None:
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
            writer = SessionWriter(
                path,
                metadata=metadata,
                attachments=attachments,
                wall_clock=True,
                joints_rate_hz=self.joints_rate_hz,
            )
            self._take_channels = [writer.add_channel(spec) for spec in self._channel_specs]
            self._log_time_offset_ns = writer.log_time_offset_ns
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

    @property
    def log_time_offset_ns(self) -> int:
        """The current (or last) take's log_time - host time (ns): its wall clock's offset."""
        return self._log_time_offset_ns

    def add_channel(self, spec: ChannelSpec) -> int:
        """A channel of the caller's in this and every later take; returns the handle for
        `write`. Not while recording (a take's channels are fixed when it starts)."""
        with self._lock:
            if self._recording:
                raise SessionError(
                    f"{self.current_path}: add channel {spec.topic!r} before the take starts"
                )
            self._channel_specs.append(spec)
            return len(self._channel_specs) - 1

    def write(self, channel: int, host_time_ns: int, data: bytes | Callable[[], bytes]) -> None:
        """A message on the channel `add_channel` returned, at `host_time_ns` (host clock);
        dropped when not recording. Never blocks: the writer thread writes it, and when
        `data` is a function, calls it there for the bytes (encoding off the caller's
        thread)."""
        if not self._recording:
            return
        if len(self._queue) < self._max_queued:
            self._queue.append(("message", channel, host_time_ns, data))
        else:
            self.stats.messages_dropped += 1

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
                    elif len(item) == 4:
                        data = item[3] if isinstance(item[3], bytes) else item[3]()
                        writer.write(self._take_channels[item[1]], item[2], data)
                        stats.messages_written += 1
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
