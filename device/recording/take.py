"""Reading takes: `Take` opens a recorded session lazily through its chunk index and, when the
recorder did not finish (crash, kill, power loss), recovers what the file holds.

`Take.open` reads the summary when there is one and otherwise scans the records from the
start, stopping at the first damaged one, and says how much it recovered (`Take.recovery`).
Frames come back as the driver delivered them (`iter_frames`, or chunk by chunk with
`iter_frame_chunks`); `device.recording.decode` turns them into topologies and samples.
"""

from __future__ import annotations

import bisect
import io
import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from device.errors import DeviceError
from device.messages import TOPOLOGY_TYPE_BYTES, MessageType, message_type
from device.recording.layout import (
    FRAMES_TOPIC,
    MARKERS_TOPIC,
    MAX_RECORD,
    MCAP_MAGIC,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    PROFILE,
    RECORD_HEADER,
    ChunkMessages,
    SessionError,
    chunk_body,
    metadata_value,
    parse_chunk_messages,
)
from device.topology import TopologyAssembler

_SAMPLE = int(MessageType.SAMPLE)
_HELLO = int(MessageType.HELLO)


@dataclass(frozen=True, kw_only=True)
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


@dataclass(frozen=True, kw_only=True)
class RecordedTopology:
    """A topology the device sent: its receive time, generation and raw payloads."""

    host_time_ns: int
    generation: int
    frames: tuple[bytes, ...]
    modules: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True, kw_only=True)
class Marker:
    host_time_ns: int
    label: str


def _log_time_offset(recording: Any) -> int:
    """The take's log_time - host time (ns) from its ``recording`` metadata (0: format 1)."""
    if not isinstance(recording, dict):
        return 0
    offset = recording.get("log_time_offset_ns", 0)
    return offset if isinstance(offset, int) and not isinstance(offset, bool) else 0


@dataclass(frozen=True, kw_only=True)
class _ChunkRef:
    start_ns: int
    end_ns: int
    offset: int  # of the chunk record (opcode byte)
    length: int  # of the whole record


class Take:
    """A recorded session, read lazily through the chunk index (seeking reads only the chunks
    it needs). Open with `Take.open(path)`; `chunks_read` counts chunk reads (for tests).

    Times are the recording's host clock in ns (`start_ns` .. `end_ns`, the chunks' spans,
    every range argument); `*_s` helpers are seconds from `start_ns`, the first SAMPLE (or
    first frame) of the take. The MCAP log times are the host clock plus
    `log_time_offset_ns` (0 in format 1 takes; the wall clock's offset in format 2: see
    `device.recording.layout`), read from the take's ``recording`` metadata.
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
        self.frames_channel = -1  # channel ids of the frames and markers (-1: none)
        self.markers_channel = -1
        self.log_time_offset_ns = 0
        self.message_counts: dict[str, int] = {}  # topic -> messages (summary, or scanned)
        self._channel_counts: dict[int, int] = {}
        self._file: IO[bytes] | None = None
        self._chunk_starts: list[int] = []
        self._cache: tuple[int, ChunkMessages] | None = None
        self._start_ns: int | None = None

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
        self.message_counts = {
            topic: self._channel_counts.get(cid, 0) for cid, topic in self.channels.items()
        }
        self.log_time_offset_ns = _log_time_offset(self.metadata.get("recording"))
        if self.log_time_offset_ns:  # the chunk index is on the log clock; ranges are host
            offset = self.log_time_offset_ns
            self.chunks = [
                _ChunkRef(start_ns=c.start_ns - offset, end_ns=c.end_ns - offset,
                          offset=c.offset, length=c.length)
                for c in self.chunks
            ]  # fmt: skip
        self._chunk_starts = [c.start_ns for c in self.chunks]
        self.frames_channel = next(
            (cid for cid, topic in self.channels.items() if topic == FRAMES_TOPIC), -1
        )
        self.markers_channel = next(
            (cid for cid, topic in self.channels.items() if topic == MARKERS_TOPIC), -1
        )
        self._read_attachment_documents()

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
                    _ChunkRef(start_ns=i.message_start_time, end_ns=i.message_end_time,
                              offset=i.chunk_start_offset, length=i.chunk_length)
                    for i in summary.chunk_indexes
                ),
                key=lambda c: c.offset,
            )  # fmt: skip
            for metadata_index in summary.metadata_indexes:
                self._file.seek(metadata_index.offset)
                record = next(StreamReader(self._file, skip_magic=True).records)
                if isinstance(record, Metadata):
                    self.metadata[record.name] = metadata_value(record.metadata)
            for attachment_index in summary.attachment_indexes:
                self._file.seek(attachment_index.offset)
                record = next(StreamReader(self._file, skip_magic=True).records)
                if isinstance(record, Attachment):
                    self.attachments[record.name] = record.data
            if summary.statistics is not None:
                self._channel_counts = dict(summary.statistics.channel_message_counts)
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
        self.recovery = Recovery(complete=True, file_bytes=size, recovered_bytes=size, reason="")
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
            opcode, length = RECORD_HEADER.unpack(header)
            if opcode == 0 or opcode > 0x7F or length > MAX_RECORD:
                reason = f"damaged record at byte {pos} (opcode {opcode:#x}, length {length})"
                break
            body = f.read(length)
            if len(body) < length:
                reason = f"the file is cut inside a record at byte {pos} (lost the last record)"
                break
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == OP_CHUNK:
                    start_ns, end_ns, raw, crc_ok = chunk_body(body)
                    if not crc_ok:
                        reason = f"chunk at byte {pos} fails its CRC check"
                        break
                    self._scan_chunk_channels(raw)
                    self.chunks.append(
                        _ChunkRef(start_ns=start_ns, end_ns=end_ns, offset=pos, length=9 + length)
                    )
                elif opcode == OP_HEADER:
                    (size_of_profile,) = struct.unpack_from("<I", body, 0)
                    self.profile = body[4 : 4 + size_of_profile].decode("utf-8", "replace")
                elif opcode == OP_CHANNEL:
                    channel = Channel.read(stream)
                    self.channels[channel.id] = channel.topic
                elif opcode == OP_METADATA:
                    record = Metadata.read(stream)
                    self.metadata[record.name] = metadata_value(record.metadata)
                elif opcode == OP_ATTACHMENT:
                    record = Attachment.read(stream)
                    self.attachments[record.name] = record.data
                elif opcode == OP_DATA_END:
                    pos += 9 + length  # the data section is whole; only the summary is bad
                    reason = "the summary section is damaged; the data section is complete"
                    break
            except Exception as exc:  # any parse failure is damage at this record
                reason = f"damaged record at byte {pos}: {exc}"
                break
            pos += 9 + length
        self.recovery = Recovery(
            complete=False, file_bytes=size, recovered_bytes=pos, reason=reason
        )

    def _scan_chunk_channels(self, raw: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel

        unpack_header = RECORD_HEADER.unpack_from
        pos = 0
        while pos + 9 <= len(raw):
            opcode, length = unpack_header(raw, pos)
            if opcode == OP_CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(raw[pos + 9 : pos + 9 + length])))
                self.channels[channel.id] = channel.topic
            elif opcode == OP_MESSAGE:
                channel_id = int.from_bytes(raw[pos + 9 : pos + 11], "little")
                self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + 1
                self.frame_count_hint += self.channels.get(channel_id) == FRAMES_TOPIC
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
                        host_time_ns=int(doc["host_time_ns"]),
                        generation=int(doc["generation"]),
                        frames=tuple(bytes.fromhex(h) for h in doc["frames"]),
                        modules=tuple(doc.get("modules", ())),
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
        assembler = TopologyAssembler()
        topologies: list[RecordedTopology] = []
        for t, payload in self.iter_frames():
            kind = message_type(payload)
            if kind == _HELLO and self.hello_frame is None:
                self.hello_frame = payload
            elif kind in TOPOLOGY_TYPE_BYTES:
                try:
                    topology = assembler.feed_payload(payload)
                except DeviceError:
                    continue  # malformed or invalid: it completes no topology
                if topology is not None:
                    topologies.append(
                        RecordedTopology(
                            host_time_ns=t, generation=topology.generation, frames=assembler.frames
                        )
                    )
        if not self.topologies:
            self.topologies = topologies

    # -- reading ----------------------------------------------------------------------------

    def _chunk_messages(self, index: int) -> ChunkMessages:
        if self._cache is not None and self._cache[0] == index:
            return self._cache[1]
        ref = self.chunks[index]
        assert self._file is not None
        self._file.seek(ref.offset)
        record = self._file.read(ref.length)
        self.chunks_read += 1
        body = record[9:]
        try:
            _, _, raw, crc_ok = chunk_body(body)
        except Exception as exc:
            raise SessionError(
                f"{self.path}: chunk at byte {ref.offset} is damaged ({exc}); "
                "run `rig session info` on the file"
            ) from exc
        if not crc_ok:
            raise SessionError(f"{self.path}: chunk at byte {ref.offset} fails its CRC check")
        messages = parse_chunk_messages(raw)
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

    def _chunks_in(self, start_ns: int | None, end_ns: int | None) -> Iterator[ChunkMessages]:
        """The chunks that may hold messages from `start_ns` (inclusive) to `end_ns`
        (exclusive), parsed, in file order; one at a time (the reader keeps only the last)."""
        first = 0 if start_ns is None else self._first_chunk_at(start_ns)
        for i in range(first, len(self.chunks)):
            if end_ns is not None and self.chunks[i].start_ns >= end_ns:
                return
            yield self._chunk_messages(i)

    def iter_messages(
        self, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, int, bytes]]:
        """(channel_id, log_time_ns, data) of every message on every channel, in file order,
        as MCAP holds them (log_time_ns: the record's log time, the host time plus
        `log_time_offset_ns`), from host time `start_ns` (inclusive) to `end_ns` (exclusive),
        reading only the chunks that may hold them."""
        for chunk in self._chunks_in(start_ns, end_ns):
            for cid, t, log_time, data in zip(
                chunk.channels, chunk.times, chunk.log_times, chunk.data, strict=True
            ):
                if start_ns is not None and t < start_ns:
                    continue
                if end_ns is not None and t >= end_ns:
                    continue
                yield cid, log_time, data

    def iter_frames(
        self, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, bytes]]:
        """(host_time_ns, payload) of every recorded frame in the range."""
        for times, payloads in self.iter_frame_chunks(start_ns, end_ns):
            yield from zip(times, payloads, strict=True)

    def iter_frame_chunks(
        self, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[list[int], list[bytes]]]:
        """The frames of `iter_frames`, one chunk at a time: (host_time_ns, payloads) as two
        lists of equal length (never empty, not to be modified), in file order; only one
        chunk is in memory at a time."""
        channel = self.frames_channel
        for chunk in self._chunks_in(start_ns, end_ns):
            if not chunk.times:
                continue
            lo = -1 if start_ns is None else start_ns
            inside = lo <= min(chunk.times) and (end_ns is None or max(chunk.times) < end_ns)
            if inside and chunk.channels.count(channel) == len(chunk.channels):
                times, data = chunk.times, chunk.data  # the usual case: frames only, in range
            elif inside:  # in range, other channels too (format 2: the joints channel)
                keep = [k for k, c in enumerate(chunk.channels) if c == channel]
                times = [chunk.times[k] for k in keep]
                data = [chunk.data[k] for k in keep]
            else:
                keep = [
                    k
                    for k, (c, t) in enumerate(zip(chunk.channels, chunk.times, strict=True))
                    if c == channel and t >= lo and (end_ns is None or t < end_ns)
                ]
                times = [chunk.times[k] for k in keep]
                data = [chunk.data[k] for k in keep]
            if times:
                yield times, data

    def markers(self) -> list[Marker]:
        out = []
        offset = self.log_time_offset_ns
        for cid, log_time, data in self.iter_messages():
            if cid == self.markers_channel:
                try:
                    label = str(json.loads(data)["label"])
                except (ValueError, KeyError, TypeError):
                    continue
                out.append(Marker(host_time_ns=log_time - offset, label=label))
        return out

    @property
    def start_ns(self) -> int:
        """Host time of the take's first SAMPLE (the origin of `position_s`)."""
        if self._start_ns is None:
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
            if message_type(payload) == _SAMPLE:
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
