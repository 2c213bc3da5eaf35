"""The pose stream's messages (firmware/STREAM.md is the specification; this is its one codec).

Every message is `length (u32 LE, bytes after this field) | type (u8) | body`, little-endian
throughout. A client says HELLO (magic, the version it speaks), the server answers WELCOME or
ERROR, then sends SKELETON (bone names, parents, rest pose, morph names; once per connection,
first) and a FRAME per pose (sequence, times, the root transform, local rotations, morph
weights). Readers skip message types they do not know and bytes past the end of a body they
do know (minor versions only append), so a 1.x client reads any 1.y server.

This module imports only the standard library and numpy: the Blender add-on ships a copy of
it (`rig blender-addon`), so Blender's Python decodes with the very code that encodes.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_PORT",
    "HEADER",
    "MAGIC",
    "MAX_MESSAGE_BYTES",
    "STREAM_MAJOR",
    "STREAM_MINOR",
    "Error",
    "Frame",
    "FrameEncoder",
    "Hello",
    "MessageReader",
    "MessageType",
    "SkeletonInfo",
    "StreamProtocolError",
    "Welcome",
    "decode_message",
    "encode_error",
    "encode_hello",
    "encode_skeleton",
    "encode_welcome",
]

STREAM_MAJOR = 1
STREAM_MINOR = 0
MAGIC = b"TRPS"  # Tangible Rig Pose Stream
DEFAULT_PORT = 39571  # TCP, on 127.0.0.1 unless asked otherwise (`rig stream --to`)
# Far above any skeleton we meet (a 500-bone rig's JSON is ~100 KiB): a length past it is a
# peer that speaks something else, not a message to buffer.
MAX_MESSAGE_BYTES = 16 * 1024 * 1024

HEADER = struct.Struct("<IB")  # length (counts the type byte and the body), type


class MessageType:
    """The message type byte."""

    HELLO = 0x01  # client -> server
    WELCOME = 0x02  # server -> client
    ERROR = 0x03  # server -> client, then the server closes the connection
    SKELETON = 0x10
    FRAME = 0x11


class StreamProtocolError(ValueError):
    """A message that does not follow STREAM.md (the text says which and how)."""


_VERSION = struct.Struct("<4sHH")  # magic, major, minor (then a UTF-8 name to the body's end)
# sequence u64, time_ns i64 (sender's monotonic clock), device_time_us i64 (-1: none),
# sample_host_ns i64 (-1: none), flags u32, joints J u32, morphs M u32
_FRAME_HEAD = struct.Struct("<QqqqIII")
FLAG_NEW_SAMPLE = 1  # the pose is from a sample the previous frame did not show
FLAG_TRACKING = 2  # the armature is streaming (not held, unplugged or absent)


@dataclass(frozen=True)
class Hello:
    """A client's first message: the version it speaks and a name for the server's logs."""

    major: int
    minor: int
    name: str


@dataclass(frozen=True)
class Welcome:
    """The server's answer to a HELLO it accepts."""

    major: int
    minor: int
    name: str


@dataclass(frozen=True)
class Error:
    """The server's answer to a HELLO it refuses (then it closes)."""

    text: str


@dataclass(frozen=True)
class SkeletonInfo:
    """The skeleton a stream poses, sent once per connection before any frame.

    character     the character's name
    names         (J,) joint names, parents before children
    parents       (J,) parent index per joint, -1 for a root
    translations  (J, 3) float64 rest local translations, metres
    rotations     (J, 4) float64 rest local rotations, quaternions (x, y, z, w)
    morphs        (M,) morph target (blend shape) names; empty when the character has none
    rate_hz       the sender's nominal frame rate
    Conventions: right-handed, Y up, the character faces +Z with its left at +X, column
    vectors (rig.transforms)."""

    character: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    translations: np.ndarray
    rotations: np.ndarray
    morphs: tuple[str, ...]
    rate_hz: float


@dataclass(frozen=True)
class Frame:
    """One pose.

    sequence         counts every frame the sender made, from 0 (a gap: frames dropped)
    time_ns          the sender's monotonic clock when it posed the frame, ns
    device_time_us   the device clock of the sample posed, us (-1: no sample yet)
    sample_host_ns   the sender's monotonic clock when that sample arrived, ns (-1: none)
    flags            FLAG_NEW_SAMPLE | FLAG_TRACKING
    root_translation (3,) float64 metres, the root joint's local translation
    root_rotation    (4,) float64 the root joint's local rotation (= rotations[root])
    rotations        (J, 4) float64 every joint's local rotation (x, y, z, w)
    morph_weights    (M,) float64 in SkeletonInfo.morphs' order (empty when M = 0)
    """

    sequence: int
    time_ns: int
    device_time_us: int
    sample_host_ns: int
    flags: int
    root_translation: np.ndarray
    root_rotation: np.ndarray
    rotations: np.ndarray
    morph_weights: np.ndarray


def _message(kind: int, body: bytes) -> bytes:
    return HEADER.pack(len(body) + 1, kind) + body


def _version_body(major: int, minor: int, name: str) -> bytes:
    return _VERSION.pack(MAGIC, major, minor) + name.encode("utf-8")


def encode_hello(name: str, major: int = STREAM_MAJOR, minor: int = STREAM_MINOR) -> bytes:
    """A client's HELLO message."""
    return _message(MessageType.HELLO, _version_body(major, minor, name))


def encode_welcome(name: str) -> bytes:
    """The server's WELCOME (this module's version)."""
    return _message(MessageType.WELCOME, _version_body(STREAM_MAJOR, STREAM_MINOR, name))


def encode_error(text: str) -> bytes:
    """An ERROR message (the sender closes the connection after it)."""
    return _message(MessageType.ERROR, text.encode("utf-8"))


def encode_skeleton(info: SkeletonInfo) -> bytes:
    """The SKELETON message: UTF-8 JSON (sent once per connection; STREAM.md lists the keys)."""
    j = len(info.names)
    translations = np.asarray(info.translations, dtype=np.float64).reshape(j, 3)
    rotations = np.asarray(info.rotations, dtype=np.float64).reshape(j, 4)
    if len(info.parents) != j:
        raise StreamProtocolError(f"skeleton: {len(info.parents)} parents for {j} joints")
    doc = {
        "character": info.character,
        "joints": [
            {"name": n, "parent": int(p), "translation": t, "rotation": r}
            for n, p, t, r in zip(
                info.names, info.parents, translations.tolist(), rotations.tolist(), strict=True
            )
        ],
        "morphs": list(info.morphs),
        "rate_hz": float(info.rate_hz),
        "units": "metres",
        "axes": "right-handed, +Y up, character faces +Z, its left at +X",
        "quaternions": "x, y, z, w",
    }
    return _message(MessageType.SKELETON, json.dumps(doc).encode("utf-8"))


class FrameEncoder:
    """FRAME messages for one skeleton: J joints, M morphs (sizes fixed once built).

    encode(sequence, time_ns, device_time_us, sample_host_ns, flags, root_translation (3,),
    rotations (J, 4), morph_weights (M,) or None) -> bytes. `root` is the root joint's index
    (its row of `rotations` is also sent as the root rotation)."""

    def __init__(self, joints: int, morphs: int = 0, root: int = 0) -> None:
        self.joints = joints
        self.morphs = morphs
        self.root = root
        floats = 3 + 4 + 4 * joints + morphs
        self._body = struct.Struct(f"<{floats}d")
        self._length = 1 + _FRAME_HEAD.size + self._body.size
        # one buffer: header, head and floats packed into it, copied out as bytes
        self._buffer = bytearray(HEADER.size + _FRAME_HEAD.size + self._body.size)
        self._floats = np.zeros(floats, dtype="<f8")
        HEADER.pack_into(self._buffer, 0, self._length, MessageType.FRAME)

    @property
    def size(self) -> int:
        """Bytes of one encoded frame."""
        return len(self._buffer)

    def encode(
        self,
        sequence: int,
        time_ns: int,
        device_time_us: int,
        sample_host_ns: int,
        flags: int,
        root_translation: np.ndarray,
        rotations: np.ndarray,
        morph_weights: np.ndarray | None = None,
    ) -> bytes:
        j, m = self.joints, self.morphs
        if rotations.shape != (j, 4):
            raise StreamProtocolError(f"frame: rotations {rotations.shape}, expected ({j}, 4)")
        f = self._floats
        f[0:3] = root_translation
        f[3:7] = rotations[self.root]
        f[7 : 7 + 4 * j] = rotations.reshape(-1)
        if m:
            if morph_weights is None or np.shape(morph_weights) != (m,):
                raise StreamProtocolError(f"frame: {m} morph weights expected")
            f[7 + 4 * j :] = morph_weights
        _FRAME_HEAD.pack_into(
            self._buffer, HEADER.size, sequence, time_ns, device_time_us, sample_host_ns,
            flags, j, m,
        )  # fmt: skip
        start = HEADER.size + _FRAME_HEAD.size
        self._buffer[start:] = f.tobytes()
        return bytes(self._buffer)


def _version(body: memoryview, what: str) -> tuple[int, int, str]:
    if len(body) < _VERSION.size:
        raise StreamProtocolError(f"{what}: {len(body)} bytes, at least {_VERSION.size} needed")
    magic, major, minor = _VERSION.unpack_from(body)
    if magic != MAGIC:
        raise StreamProtocolError(f"{what}: magic {bytes(magic)!r}, not {MAGIC!r}")
    return major, minor, bytes(body[_VERSION.size :]).decode("utf-8", "replace")


def _skeleton(body: memoryview) -> SkeletonInfo:
    try:
        doc = json.loads(bytes(body).decode("utf-8"))
        joints = doc["joints"]
        return SkeletonInfo(
            character=str(doc["character"]),
            names=tuple(str(j["name"]) for j in joints),
            parents=tuple(int(j["parent"]) for j in joints),
            translations=np.array([j["translation"] for j in joints], dtype=np.float64)
            .reshape(len(joints), 3),
            rotations=np.array([j["rotation"] for j in joints], dtype=np.float64)
            .reshape(len(joints), 4),
            morphs=tuple(str(m) for m in doc.get("morphs", ())),
            rate_hz=float(doc.get("rate_hz", 0.0)),
        )  # fmt: skip
    except (ValueError, KeyError, TypeError) as exc:
        raise StreamProtocolError(f"skeleton: not the JSON STREAM.md describes ({exc})") from None


def _frame(body: memoryview) -> Frame:
    if len(body) < _FRAME_HEAD.size:
        raise StreamProtocolError(f"frame: {len(body)} bytes, shorter than its fixed part")
    seq, time_ns, device_us, host_ns, flags, j, m = _FRAME_HEAD.unpack_from(body)
    floats = 7 + 4 * j + m
    if len(body) < _FRAME_HEAD.size + 8 * floats:
        raise StreamProtocolError(
            f"frame: {len(body)} bytes are too few for {j} joints, {m} morphs"
        )
    f = np.frombuffer(body, dtype="<f8", count=floats, offset=_FRAME_HEAD.size).astype(np.float64)
    return Frame(
        sequence=seq, time_ns=time_ns, device_time_us=device_us, sample_host_ns=host_ns,
        flags=flags, root_translation=f[0:3], root_rotation=f[3:7],
        rotations=f[7 : 7 + 4 * j].reshape(j, 4), morph_weights=f[7 + 4 * j :],
    )  # fmt: skip


def decode_message(
    kind: int, body: memoryview
) -> Hello | Welcome | Error | SkeletonInfo | Frame | None:
    """One message's body as its dataclass; None for a type this version does not know (a
    newer minor version's: skip it)."""
    if kind == MessageType.FRAME:
        return _frame(body)
    if kind == MessageType.SKELETON:
        return _skeleton(body)
    if kind == MessageType.HELLO:
        return Hello(*_version(body, "hello"))
    if kind == MessageType.WELCOME:
        return Welcome(*_version(body, "welcome"))
    if kind == MessageType.ERROR:
        return Error(bytes(body).decode("utf-8", "replace"))
    return None


class MessageReader:
    """Splits a byte stream into messages: feed(data) -> [(type, body bytes)], in order; a
    partial message waits for the rest. A length above `limit` raises StreamProtocolError
    (the peer speaks something else)."""

    def __init__(self, limit: int = MAX_MESSAGE_BYTES) -> None:
        self._buffer = bytearray()
        self._limit = limit

    @property
    def pending(self) -> int:
        """Bytes received that do not yet make a whole message."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        buf = self._buffer
        buf += data
        out: list[tuple[int, bytes]] = []
        start = 0
        while len(buf) - start >= HEADER.size:
            length, kind = HEADER.unpack_from(buf, start)
            if length < 1 or length > self._limit:
                raise StreamProtocolError(
                    f"message length {length} is outside 1 .. {self._limit}: not a pose stream"
                )
            end = start + 4 + length
            if end > len(buf):
                break
            out.append((kind, bytes(buf[start + HEADER.size : end])))
            start = end
        del buf[:start]
        return out
