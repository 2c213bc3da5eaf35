"""Repairing a take whose recorder did not finish (killed, crashed, power lost): `repair_take`
writes what `Take.open` recovers to a new file with a summary and indexes (`rig session
repair`), leaving the take as it is.
"""

from __future__ import annotations

import io
import os
import struct
import tempfile
import zlib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from device.recording.layout import (
    FRAMES_TOPIC,
    MCAP_MAGIC,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    RECORD_HEADER,
    SessionError,
    chunk_body,
    chunk_compression,
)
from device.recording.take import Take


@dataclass(frozen=True, kw_only=True)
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
    attachments, chunks) copied byte for byte, each chunk followed by its message indexes
    (built anew from the chunk, for takes written without them too), then a DataEnd, the
    summary (channels, statistics, chunk, attachment and metadata indexes), summary offsets
    and the footer, so readers that seek or read through the indexes (mcap's
    `SeekingReader`, `@mcap/core`'s `McapIndexedReader`, Foxglove) read every message.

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


def _copy_with_summary(src: IO[bytes], dst: IO[bytes], end: int) -> tuple[int, int]:
    """Copy the intact records of `src` (bytes 0 .. `end`, as `Take._scan` found them) to
    `dst`, leaving out a DataEnd, and append DataEnd, summary and footer built from them (the
    layout mcap's `Writer.finish` writes). Returns (bytes copied, chunks copied)."""
    from mcap.data_stream import ReadDataStream, RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import (
        Attachment,
        AttachmentIndex,
        Channel,
        ChunkIndex,
        DataEnd,
        Footer,
        MessageIndex,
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

    def note_records(raw: bytes) -> dict[int, list[tuple[int, int]]]:
        """Schemas, channels and message times of the records in decompressed chunk data;
        returns the chunk's message index: {channel id: [(log time, record offset)]}."""
        unpack_header = RECORD_HEADER.unpack_from
        index: dict[int, list[tuple[int, int]]] = defaultdict(list)
        pos = 0
        while pos + 9 <= len(raw):
            opcode, length = unpack_header(raw, pos)
            body = raw[pos + 9 : pos + 9 + length]
            if opcode == OP_MESSAGE:
                channel_id, _seq, log_time = struct.unpack_from("<HIQ", body, 0)
                index[channel_id].append((log_time, pos))
                message_counts[channel_id] += 1
                span[0] = log_time if span[0] < 0 else min(span[0], log_time)
                span[1] = max(span[1], log_time)
            elif opcode == OP_CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(body)))
                channels[channel.id] = channel
            elif opcode == OP_SCHEMA:
                schema = Schema.read(ReadDataStream(io.BytesIO(body)))
                schemas[schema.id] = schema
            pos += 9 + length
        return index

    src.seek(0)
    dst.write(src.read(8))  # magic
    pos = 8
    out_pos = 8  # where the next record goes in `dst` (message indexes are rebuilt)
    while pos < end:
        src.seek(pos)
        opcode, length = RECORD_HEADER.unpack(src.read(9))
        if opcode in (OP_DATA_END, OP_FOOTER):
            break  # the summary is rebuilt below
        body = src.read(length)
        record_length = 9 + length
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == OP_MESSAGE_INDEX:
            pos += record_length  # rebuilt after its chunk below
            continue
        message_indexes = b""
        index_offsets: dict[int, int] = {}
        if opcode == OP_CHUNK:
            start_ns, end_ns, raw, _ = chunk_body(body)
            builder = RecordBuilder()
            for channel_id, entries in sorted(note_records(raw).items()):
                index_offsets[channel_id] = out_pos + record_length + builder.count
                MessageIndex(channel_id=channel_id, records=entries).write(builder)
            message_indexes = builder.end()
            compression, compressed = chunk_compression(body)
            compressed_size = len(compressed)
            chunk_indexes.append(
                ChunkIndex(
                    message_start_time=start_ns,
                    message_end_time=end_ns,
                    chunk_start_offset=out_pos,
                    chunk_length=record_length,
                    message_index_offsets=index_offsets,
                    message_index_length=len(message_indexes),
                    compression=compression,
                    compressed_size=compressed_size,
                    uncompressed_size=len(raw),
                )
            )
        elif opcode == OP_CHANNEL:
            channel = Channel.read(stream)
            channels[channel.id] = channel
        elif opcode == OP_SCHEMA:
            schema = Schema.read(stream)
            schemas[schema.id] = schema
        elif opcode == OP_ATTACHMENT:
            record = Attachment.read(stream)
            attachment_indexes.append(
                AttachmentIndex(
                    offset=out_pos,
                    length=record_length,
                    create_time=record.create_time,
                    log_time=record.log_time,
                    data_size=len(record.data),
                    name=record.name,
                    media_type=record.media_type,
                )
            )
        elif opcode == OP_METADATA:
            record = Metadata.read(stream)
            metadata_indexes.append(
                MetadataIndex(offset=out_pos, length=record_length, name=record.name)
            )
        dst.write(RECORD_HEADER.pack(opcode, length) + body)
        dst.write(message_indexes)
        pos += record_length
        out_pos += record_length + len(message_indexes)
    kept = pos

    builder = RecordBuilder()
    DataEnd(0).write(builder)  # 0: no data section CRC (the copied records keep their own)
    dst.write(builder.end())
    summary_start = out_pos + 9 + 4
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
