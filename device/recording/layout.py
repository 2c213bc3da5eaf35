"""The file layout of a take (MCAP) and the raw-record helpers the reader and repair share.

A take is MCAP, chunked (zstd), with chunk CRCs; chunk, message, attachment and metadata
indexes (indexed readers such as `@mcap/core`'s, which Foxglove is built on, read every
message through them; a seek here bisects the chunk index and scans one ~50 ms chunk).

Clocks. Format 2 (`FORMAT_VERSION`, what `SessionRecorder` writes): a message's ``log_time``
is the wall clock (Unix epoch ns) and its ``publish_time`` the host clock
(`time.monotonic_ns()`, the driver's clock); ``log_time = publish_time + log_time_offset_ns``
for every message, the offset taken once when the take starts (metadata ``recording``), so
log times never jump with the wall clock. Format 1 (`HOST_CLOCK_FORMAT_VERSION`, older takes
and synthetic ones whose times are no clock of this machine): ``log_time = publish_time`` =
the host clock, offset 0. Readers take host times from ``publish_time`` (equal in both).

- channel ``/armature/frames``, message encoding ``tangible-rig-frame``, no schema: one message
  per received frame, ``data`` = the frame's payload (type byte + body, PROTOCOL.md section 1,
  without COBS, CRC and delimiter), exactly as the driver delivered it (bit-exact replay).
  Every frame is kept: HELLO, topology, SAMPLE, events, replies, LOG.
- channel ``/markers``, encoding ``json``: ``{"label": str, "host_time_ns": int}``.
- format 2 also: ``/armature/joints`` (JSON, schema ``tangible_rig.JointAngles``: the angles
  per module, at most ``joints_rate_hz``), ``/armature/topology`` (JSON, each completed
  topology) (`device.recording.viewer_channels`), and the channels callers add
  (`SessionWriter.add_channel`: the skeleton's ``foxglove.FrameTransforms`` from `rig.session`).
- attachment ``hello.json`` and one attachment ``topology/NNNN-genG.json`` per assembled
  topology (``log_time`` = receive time of its TOPOLOGY_END): the decoded message fields plus
  the raw payloads in hex (``"frames"``), so other tools need no protocol codec.
- attachment ``character/NAME`` (optional): the character file itself (.glb/.bvh, <= 32 MiB),
  so a take exported or replayed on another machine still finds it.
- metadata ``recording`` (clock, wall-clock epoch, library versions) and whatever rig-level
  metadata the caller passes (``mapping``, ``filters``, ``calibration``, ``character``): each a
  record whose single key ``"json"`` holds a JSON document (MCAP metadata is str -> str).

The frame payloads themselves are read only through `device.messages` and `device.topology`.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from device.errors import DeviceError

FRAMES_TOPIC = "/armature/frames"
FRAME_ENCODING = "tangible-rig-frame"
MARKERS_TOPIC = "/markers"
PROFILE = "tangible-rig"
FORMAT_VERSION = "2"  # log_time = wall clock, publish_time = host clock
HOST_CLOCK_FORMAT_VERSION = "1"  # log_time = publish_time = host clock

MCAP_MAGIC = b"\x89MCAP0\r\n"
# MCAP record opcodes (the ones a take holds; mcap's specification, "Records")
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX = 7
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 9, 12, 15
MAX_RECORD = 64 * 2**20  # no record of ours is near this: a larger length means damage
RECORD_HEADER = struct.Struct("<BQ")  # opcode, length of the record body
MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class SessionError(DeviceError):
    """A session file cannot be written or read (the message names the file and the problem)."""


class ChunkMessages:
    """The Message records of one decompressed chunk, as parallel lists in file order:
    channel ids, host times (ns: the publish times), log times (ns: wall clock from format
    2 on, else the host times) and data (the frame payloads, for the frames channel)."""

    __slots__ = ("channels", "times", "log_times", "data")

    def __init__(self) -> None:
        self.channels: list[int] = []
        self.times: list[int] = []
        self.log_times: list[int] = []
        self.data: list[bytes] = []

    def __len__(self) -> int:
        return len(self.times)


def parse_chunk_messages(raw: bytes) -> ChunkMessages:
    """Every Message record in decompressed chunk data (other records are skipped)."""
    uniform = _uniform_messages(raw)
    if uniform is not None:
        return uniform
    return _scan_messages(raw)


def _uniform_messages(raw: bytes) -> ChunkMessages | None:
    """The fast path of `parse_chunk_messages` for the usual chunk of a take, nothing but
    Message records of one length (SAMPLEs of one topology): one structured numpy view
    instead of a loop over the records. None when the chunk is not like that."""
    if len(raw) < 9:
        return None
    opcode, length = RECORD_HEADER.unpack_from(raw, 0)
    stride = 9 + length
    if opcode != OP_MESSAGE or length < MESSAGE_HEADER.size or len(raw) % stride:
        return None
    layout = np.dtype(
        [
            ("opcode", "u1"),
            ("length", "<u8"),
            ("channel", "<u2"),
            ("sequence", "<u4"),
            ("log_time", "<u8"),
            ("publish_time", "<u8"),
            ("data", "u1", (length - MESSAGE_HEADER.size,)),
        ]
    )
    records = np.frombuffer(raw, layout)
    if not ((records["opcode"] == OP_MESSAGE).all() and (records["length"] == length).all()):
        return None
    out = ChunkMessages()
    out.channels = records["channel"].tolist()
    out.times = records["publish_time"].tolist()
    out.log_times = records["log_time"].tolist()
    first = 9 + MESSAGE_HEADER.size
    out.data = [raw[o : o + length - MESSAGE_HEADER.size] for o in range(first, len(raw), stride)]
    return out


def _scan_messages(raw: bytes) -> ChunkMessages:
    """`parse_chunk_messages` record by record (any chunk)."""
    out = ChunkMessages()
    channels, times, log_times, data = out.channels, out.times, out.log_times, out.data
    unpack_header = RECORD_HEADER.unpack_from
    unpack_message = MESSAGE_HEADER.unpack_from
    pos, end = 0, len(raw)
    while pos + 9 <= end:
        opcode, length = unpack_header(raw, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            raise SessionError("chunk record runs past the chunk")
        if opcode == OP_MESSAGE:
            channel_id, _seq, log_time, publish_time = unpack_message(raw, body)
            channels.append(channel_id)
            times.append(publish_time)
            log_times.append(log_time)
            data.append(raw[body + 22 : pos])
    return out


def chunk_body(body: bytes) -> tuple[int, int, bytes, bool]:
    """A Chunk record's body (after opcode and length) -> (message start ns, message end ns,
    decompressed records, whether they match the chunk's CRC, true when it has none)."""
    start_ns, end_ns, usize, crc = struct.unpack_from("<QQQI", body, 0)
    compression, records = chunk_compression(body)
    raw = decompress(compression, records, usize)
    return start_ns, end_ns, raw, not crc or zlib.crc32(raw) == crc


def chunk_compression(body: bytes) -> tuple[str, bytes]:
    """A Chunk record's body -> (its compression name, its compressed records)."""
    clen = struct.unpack_from("<I", body, 28)[0]
    compression = body[32 : 32 + clen].decode()
    dlen = struct.unpack_from("<Q", body, 32 + clen)[0]
    return compression, body[40 + clen : 40 + clen + dlen]


def decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)  # type: ignore[no-any-return, unused-ignore]
    if compression == "":
        return data
    raise SessionError(f"unsupported chunk compression {compression!r}")


def json_metadata(value: Any) -> dict[str, str]:
    """An MCAP metadata record holding `value` as JSON (the single key "json")."""
    return {"json": json.dumps(value, sort_keys=True, default=str)}


def metadata_value(record: Mapping[str, str]) -> Any:
    """Inverse of `json_metadata` (a record of other keys comes back as a dict)."""
    if set(record) == {"json"}:
        try:
            return json.loads(record["json"])
        except ValueError:
            return record["json"]
    return dict(record)


def library_version() -> str:
    from device import __version__

    return __version__
