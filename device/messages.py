"""Typed messages of the wire protocol (PROTOCOL.md sections 2 to 6).

One frozen dataclass per message type; `encode_message(msg) -> payload bytes` and
`decode_message(payload) -> msg`. Decoding checks everything the protocol fixes (body length,
enum values, limits) and raises `ProtocolError` naming the message and the field otherwise.

Field names are the ones of PROTOCOL.md. Structured fields:
  MODULE.axes    tuple of `AxisInfo(axis, resolution_bits, zero_counts, polarity)`
  MODULE.ports   tuple of `PortInfo(rotation_q14 (x, y, z, w) ints, offset_mm (x, y, z) ints)`
  SAMPLE.counts  tuple of ints (one per channel), SAMPLE.faults tuple of bools (one per channel);
                 `decode_sample_fields` gives numpy arrays for the hot path instead.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from device.errors import ProtocolError

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0

MAX_HELLO_STRING = 32
MAX_LOG_TEXT = 200
MAX_MODULES = 64
MAX_CHANNELS = 128
MAX_AXES = 4
MAX_PORTS = 5
ALL_MODULES = 0xFFFFFFFF


class MessageType(IntEnum):
    HELLO = 0x01
    TOPOLOGY_BEGIN = 0x02
    MODULE = 0x03
    TOPOLOGY_END = 0x04
    SAMPLE = 0x10
    ATTACHED = 0x11
    DETACHED = 0x12
    PONG = 0x20
    ACK = 0x21
    LOG = 0x22
    HELLO_REQUEST = 0x80
    START_STREAM = 0x81
    STOP_STREAM = 0x82
    SET_RATE = 0x83
    REQUEST_TOPOLOGY = 0x84
    ZERO_CALIBRATE = 0x85
    PING = 0x86


class AckStatus(IntEnum):
    OK = 0
    BAD_ARGUMENT = 1
    UNKNOWN_MODULE = 2
    UNSUPPORTED = 3
    BUSY = 4


class LogLevel(IntEnum):
    DEBUG = 0
    INFO = 1
    WARNING = 2
    ERROR = 3


class TransportKind(IntEnum):
    CDC_SERIAL = 0
    HID = 1


class SampleFlags(IntEnum):
    BUS_ERROR = 1 << 0
    OVERRUN = 1 << 1
    TOPOLOGY_CHANGING = 1 << 2


# ---------------------------------------------------------------------------------------------
# Message dataclasses


@dataclass(frozen=True)
class Hello:
    protocol_major: int
    protocol_minor: int
    firmware_major: int
    firmware_minor: int
    firmware_patch: int
    hub_id: int
    max_rate_hz: int
    transport: int
    serial_number: str
    device_name: str
    TYPE = MessageType.HELLO


@dataclass(frozen=True)
class TopologyBegin:
    generation: int
    module_count: int
    channel_count: int
    TYPE = MessageType.TOPOLOGY_BEGIN


@dataclass(frozen=True)
class AxisInfo:
    axis: int  # 0 X, 1 Y, 2 Z
    resolution_bits: int
    zero_counts: int
    polarity: int  # +1 or -1


@dataclass(frozen=True)
class PortInfo:
    rotation_q14: tuple[int, int, int, int]  # (x, y, z, w) * 16384
    offset_mm: tuple[int, int, int]


@dataclass(frozen=True)
class ModuleInfo:
    generation: int
    index: int
    module_id: int
    kind: int
    parent_id: int
    parent_port: int
    axes: tuple[AxisInfo, ...] = ()
    ports: tuple[PortInfo, ...] = ()
    TYPE = MessageType.MODULE


@dataclass(frozen=True)
class TopologyEnd:
    generation: int
    module_count: int
    TYPE = MessageType.TOPOLOGY_END


@dataclass(frozen=True)
class SampleMessage:
    sequence: int
    device_time_us: int
    topology_generation: int
    flags: int
    counts: tuple[int, ...]
    faults: tuple[bool, ...] = field(default=())
    TYPE = MessageType.SAMPLE

    def __post_init__(self) -> None:
        if not self.faults:
            object.__setattr__(self, "faults", (False,) * len(self.counts))

    @property
    def channel_count(self) -> int:
        return len(self.counts)


@dataclass(frozen=True)
class Attached:
    generation: int
    module_id: int
    parent_id: int
    parent_port: int
    subtree_size: int
    TYPE = MessageType.ATTACHED


@dataclass(frozen=True)
class Detached:
    generation: int
    module_id: int
    parent_id: int
    parent_port: int
    subtree_size: int
    TYPE = MessageType.DETACHED


@dataclass(frozen=True)
class Pong:
    token: int
    device_time_us: int
    TYPE = MessageType.PONG


@dataclass(frozen=True)
class Ack:
    command_type: int
    token: int
    status: int
    TYPE = MessageType.ACK


@dataclass(frozen=True)
class Log:
    level: int
    text: str
    TYPE = MessageType.LOG


@dataclass(frozen=True)
class HelloRequest:
    token: int
    host_protocol_major: int = PROTOCOL_MAJOR
    host_protocol_minor: int = PROTOCOL_MINOR
    TYPE = MessageType.HELLO_REQUEST


@dataclass(frozen=True)
class StartStream:
    token: int
    rate_hz: int
    TYPE = MessageType.START_STREAM


@dataclass(frozen=True)
class StopStream:
    token: int
    TYPE = MessageType.STOP_STREAM


@dataclass(frozen=True)
class SetRate:
    token: int
    rate_hz: int
    TYPE = MessageType.SET_RATE


@dataclass(frozen=True)
class RequestTopology:
    token: int
    TYPE = MessageType.REQUEST_TOPOLOGY


@dataclass(frozen=True)
class ZeroCalibrate:
    token: int
    module_id: int = ALL_MODULES
    TYPE = MessageType.ZERO_CALIBRATE


@dataclass(frozen=True)
class Ping:
    token: int
    ping_token: int
    TYPE = MessageType.PING


Message = (
    Hello
    | TopologyBegin
    | ModuleInfo
    | TopologyEnd
    | SampleMessage
    | Attached
    | Detached
    | Pong
    | Ack
    | Log
    | HelloRequest
    | StartStream
    | StopStream
    | SetRate
    | RequestTopology
    | ZeroCalibrate
    | Ping
)

MESSAGE_CLASSES: dict[MessageType, type] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        TopologyBegin,
        ModuleInfo,
        TopologyEnd,
        SampleMessage,
        Attached,
        Detached,
        Pong,
        Ack,
        Log,
        HelloRequest,
        StartStream,
        StopStream,
        SetRate,
        RequestTopology,
        ZeroCalibrate,
        Ping,
    )
}
DEVICE_TO_HOST = frozenset(t for t in MessageType if t < 0x80)
HOST_TO_DEVICE = frozenset(t for t in MessageType if t >= 0x80)
HOST_COMMANDS = HOST_TO_DEVICE

# ---------------------------------------------------------------------------------------------
# Fixed layouts (type byte included, little-endian)

_FIXED: dict[MessageType, struct.Struct] = {
    MessageType.TOPOLOGY_BEGIN: struct.Struct("<BHBB"),
    MessageType.TOPOLOGY_END: struct.Struct("<BHB"),
    MessageType.ATTACHED: struct.Struct("<BHIIBB"),
    MessageType.DETACHED: struct.Struct("<BHIIBB"),
    MessageType.PONG: struct.Struct("<BIQ"),
    MessageType.ACK: struct.Struct("<BBHB"),
    MessageType.HELLO_REQUEST: struct.Struct("<BHBB"),
    MessageType.START_STREAM: struct.Struct("<BHH"),
    MessageType.STOP_STREAM: struct.Struct("<BH"),
    MessageType.SET_RATE: struct.Struct("<BHH"),
    MessageType.REQUEST_TOPOLOGY: struct.Struct("<BH"),
    MessageType.ZERO_CALIBRATE: struct.Struct("<BHI"),
    MessageType.PING: struct.Struct("<BHI"),
}
_HELLO_HEAD = struct.Struct("<BBBBBBIHB")  # type .. transport: 12 bytes
_MODULE_HEAD = struct.Struct("<BHBIBIBBB")  # type .. port_count: 15 bytes
_AXIS = struct.Struct("<BBHb")
_PORT = struct.Struct("<4h3h")
SAMPLE_HEAD = struct.Struct("<BIQHBB")  # type, sequence, device_time_us, generation, C, flags
SAMPLE_HEAD_SIZE = SAMPLE_HEAD.size  # 17 (type byte + 16 bytes of body header)


def sample_payload_size(channel_count: int) -> int:
    """Payload bytes (type byte included) of a SAMPLE with `channel_count` channels."""
    return SAMPLE_HEAD_SIZE + 2 * channel_count + (channel_count + 7) // 8


# ---------------------------------------------------------------------------------------------
# Encoding


def _string(text: str, limit: int, what: str) -> bytes:
    data = text.encode("utf-8")
    if len(data) > limit:
        raise ProtocolError(f"{what} is {len(data)} bytes; the protocol allows at most {limit}")
    return bytes([len(data)]) + data


def _pack_faults(faults: tuple[bool, ...] | list[bool], channel_count: int) -> bytes:
    out = bytearray((channel_count + 7) // 8)
    for i, bad in enumerate(faults):
        if bad:
            out[i >> 3] |= 1 << (i & 7)
    return bytes(out)


def encode_message(msg: Message) -> bytes:
    """The payload (type byte + body) of `msg`; raises ProtocolError if a field is out of range."""
    t = msg.TYPE
    try:
        fixed = _FIXED.get(t)
        if fixed is not None:
            values = [getattr(msg, f) for f in _FIELDS[t]]
            return fixed.pack(int(t), *values)
        if t == MessageType.HELLO:
            m: Any = msg
            return (
                _HELLO_HEAD.pack(
                    int(t),
                    m.protocol_major,
                    m.protocol_minor,
                    m.firmware_major,
                    m.firmware_minor,
                    m.firmware_patch,
                    m.hub_id,
                    m.max_rate_hz,
                    m.transport,
                )
                + _string(m.serial_number, MAX_HELLO_STRING, "HELLO serial_number")
                + _string(m.device_name, MAX_HELLO_STRING, "HELLO device_name")
            )
        if t == MessageType.LOG:
            m = msg
            return bytes([int(t), m.level]) + _string(m.text, MAX_LOG_TEXT, "LOG text")
        if t == MessageType.MODULE:
            m = msg
            if len(m.axes) > MAX_AXES or len(m.ports) > MAX_PORTS:
                raise ProtocolError(
                    f"MODULE with {len(m.axes)} axes and {len(m.ports)} ports; "
                    f"the protocol allows at most {MAX_AXES} and {MAX_PORTS}"
                )
            parts = [
                _MODULE_HEAD.pack(
                    int(t),
                    m.generation,
                    m.index,
                    m.module_id,
                    m.kind,
                    m.parent_id,
                    m.parent_port,
                    len(m.axes),
                    len(m.ports),
                )
            ]
            parts += [
                _AXIS.pack(a.axis, a.resolution_bits, a.zero_counts, a.polarity) for a in m.axes
            ]
            parts += [_PORT.pack(*p.rotation_q14, *p.offset_mm) for p in m.ports]
            return b"".join(parts)
        if t == MessageType.SAMPLE:
            m = msg
            c = len(m.counts)
            if not 1 <= c <= MAX_CHANNELS:
                raise ProtocolError(f"SAMPLE with {c} channels; the protocol allows 1..128")
            if len(m.faults) != c:
                raise ProtocolError(f"SAMPLE with {c} counts but {len(m.faults)} fault flags")
            return (
                SAMPLE_HEAD.pack(
                    int(t), m.sequence, m.device_time_us, m.topology_generation, c, m.flags
                )
                + struct.pack(f"<{c}H", *m.counts)
                + _pack_faults(m.faults, c)
            )
    except struct.error as exc:
        raise ProtocolError(f"cannot encode {t.name}: {exc}") from None
    raise ProtocolError(f"cannot encode message type {t!r}")


_FIELDS: dict[MessageType, tuple[str, ...]] = {
    MessageType.TOPOLOGY_BEGIN: ("generation", "module_count", "channel_count"),
    MessageType.TOPOLOGY_END: ("generation", "module_count"),
    MessageType.ATTACHED: ("generation", "module_id", "parent_id", "parent_port", "subtree_size"),
    MessageType.DETACHED: ("generation", "module_id", "parent_id", "parent_port", "subtree_size"),
    MessageType.PONG: ("token", "device_time_us"),
    MessageType.ACK: ("command_type", "token", "status"),
    MessageType.HELLO_REQUEST: ("token", "host_protocol_major", "host_protocol_minor"),
    MessageType.START_STREAM: ("token", "rate_hz"),
    MessageType.STOP_STREAM: ("token",),
    MessageType.SET_RATE: ("token", "rate_hz"),
    MessageType.REQUEST_TOPOLOGY: ("token",),
    MessageType.ZERO_CALIBRATE: ("token", "module_id"),
    MessageType.PING: ("token", "ping_token"),
}

# ---------------------------------------------------------------------------------------------
# Decoding


def _read_string(payload: bytes, offset: int, limit: int, what: str) -> tuple[str, int]:
    if offset >= len(payload):
        raise ProtocolError(f"{what}: body ends before the string length")
    n = payload[offset]
    if n > limit:
        raise ProtocolError(f"{what} is {n} bytes; the protocol allows at most {limit}")
    end = offset + 1 + n
    if end > len(payload):
        raise ProtocolError(f"{what}: body ends inside the string ({n} bytes announced)")
    try:
        return payload[offset + 1 : end].decode("utf-8"), end
    except UnicodeDecodeError:
        raise ProtocolError(f"{what} is not valid UTF-8") from None


def _check_length(name: str, payload: bytes, expected: int) -> None:
    if len(payload) != expected:
        raise ProtocolError(
            f"{name} body of {len(payload) - 1} bytes; its layout needs {expected - 1}"
        )


def _decode_fixed(t: MessageType, payload: bytes) -> Message:
    s = _FIXED[t]
    _check_length(t.name, payload, s.size)
    values = s.unpack(payload)[1:]
    msg = MESSAGE_CLASSES[t](*values)
    if t == MessageType.TOPOLOGY_BEGIN:
        if not 1 <= msg.module_count <= MAX_MODULES:
            raise ProtocolError(f"TOPOLOGY_BEGIN module_count {msg.module_count} not in 1..64")
        if msg.channel_count > MAX_CHANNELS:
            raise ProtocolError(f"TOPOLOGY_BEGIN channel_count {msg.channel_count} not in 0..128")
    elif t == MessageType.TOPOLOGY_END:
        if not 1 <= msg.module_count <= MAX_MODULES:
            raise ProtocolError(f"TOPOLOGY_END module_count {msg.module_count} not in 1..64")
    elif t in (MessageType.ATTACHED, MessageType.DETACHED):
        if msg.module_id in (0, ALL_MODULES):
            raise ProtocolError(f"{t.name} module_id 0x{msg.module_id:08X} is reserved")
        if not 1 <= msg.subtree_size <= MAX_MODULES:
            raise ProtocolError(f"{t.name} subtree_size {msg.subtree_size} not in 1..64")
    elif t == MessageType.ACK:
        if msg.command_type not in HOST_TO_DEVICE:
            raise ProtocolError(f"ACK for unknown command type 0x{msg.command_type:02X}")
        if msg.status not in AckStatus._value2member_map_:
            raise ProtocolError(f"ACK status {msg.status} is not a known status (0..4)")
    return msg


def _decode_hello(payload: bytes) -> Hello:
    if len(payload) < _HELLO_HEAD.size + 2:
        raise ProtocolError(f"HELLO body of {len(payload) - 1} bytes is too short")
    head = _HELLO_HEAD.unpack_from(payload)
    if head[8] not in TransportKind._value2member_map_:
        raise ProtocolError(f"HELLO transport {head[8]} is neither 0 (CDC serial) nor 1 (HID)")
    serial, offset = _read_string(
        payload, _HELLO_HEAD.size, MAX_HELLO_STRING, "HELLO serial_number"
    )
    name, offset = _read_string(payload, offset, MAX_HELLO_STRING, "HELLO device_name")
    if offset != len(payload):
        raise ProtocolError(
            f"HELLO body has {len(payload) - offset} bytes after device_name; expected none"
        )
    return Hello(*head[1:], serial_number=serial, device_name=name)


def _decode_log(payload: bytes) -> Log:
    if len(payload) < 3:
        raise ProtocolError(f"LOG body of {len(payload) - 1} bytes is too short")
    level = payload[1]
    if level not in LogLevel._value2member_map_:
        raise ProtocolError(f"LOG level {level} not in 0..3")
    text, offset = _read_string(payload, 2, MAX_LOG_TEXT, "LOG text")
    if offset != len(payload):
        raise ProtocolError(f"LOG body has {len(payload) - offset} bytes after the text")
    return Log(level, text)


def _decode_module(payload: bytes) -> ModuleInfo:
    if len(payload) < _MODULE_HEAD.size:
        raise ProtocolError(f"MODULE body of {len(payload) - 1} bytes is too short (needs 14+)")
    _, generation, index, module_id, kind, parent_id, parent_port, na, np_ = (
        _MODULE_HEAD.unpack_from(payload)
    )
    if na > MAX_AXES:
        raise ProtocolError(f"MODULE axis_count {na} not in 0..4")
    if np_ > MAX_PORTS:
        raise ProtocolError(f"MODULE port_count {np_} not in 0..5")
    _check_length("MODULE", payload, _MODULE_HEAD.size + 5 * na + 14 * np_)
    if index >= MAX_MODULES:
        raise ProtocolError(f"MODULE index {index} not in 0..63")
    if module_id in (0, ALL_MODULES):
        raise ProtocolError(f"MODULE module_id 0x{module_id:08X} is reserved")
    if kind > 7:
        raise ProtocolError(f"MODULE kind {kind} is not a known module kind (0..7)")
    axes = []
    offset = _MODULE_HEAD.size
    for _ in range(na):
        axis, bits, zero, polarity = _AXIS.unpack_from(payload, offset)
        offset += 5
        if axis > 2:
            raise ProtocolError(f"MODULE axis {axis} is not 0 (X), 1 (Y) or 2 (Z)")
        if not 10 <= bits <= 16:
            raise ProtocolError(f"MODULE resolution_bits {bits} not in 10..16")
        if zero >= 1 << bits:
            raise ProtocolError(f"MODULE zero_counts {zero} does not fit {bits} bits")
        if polarity not in (1, -1):
            raise ProtocolError(f"MODULE polarity {polarity} is neither +1 nor -1")
        axes.append(AxisInfo(axis, bits, zero, polarity))
    ports = []
    for _ in range(np_):
        v = _PORT.unpack_from(payload, offset)
        offset += 14
        ports.append(PortInfo(tuple(v[:4]), tuple(v[4:])))
    return ModuleInfo(
        generation, index, module_id, kind, parent_id, parent_port, tuple(axes), tuple(ports)
    )


def decode_sample_fields(
    payload: bytes,
) -> tuple[int, int, int, int, np.ndarray, np.ndarray]:
    """SAMPLE payload -> (sequence, device_time_us, generation, flags, counts (C,) uint16,
    faults (C,) bool), the allocation-light path the driver uses. Raises ProtocolError."""
    if len(payload) < SAMPLE_HEAD_SIZE or payload[0] != MessageType.SAMPLE:
        raise ProtocolError(f"SAMPLE body of {len(payload) - 1} bytes is too short")
    _, seq, t_us, gen, c, flags = SAMPLE_HEAD.unpack_from(payload)
    if c == 0 or c > MAX_CHANNELS:
        raise ProtocolError(f"SAMPLE channel_count {c} not in 1..128")
    if len(payload) != SAMPLE_HEAD_SIZE + 2 * c + ((c + 7) >> 3):
        _check_length("SAMPLE", payload, sample_payload_size(c))
    counts = np.frombuffer(payload, "<u2", c, SAMPLE_HEAD_SIZE)
    fault_bytes = np.frombuffer(payload, np.uint8, (c + 7) >> 3, SAMPLE_HEAD_SIZE + 2 * c)
    faults = np.unpackbits(fault_bytes, count=c, bitorder="little").view(np.bool_)
    return seq, t_us, gen, flags, counts, faults


def _decode_sample(payload: bytes) -> SampleMessage:
    seq, t_us, gen, flags, counts, faults = decode_sample_fields(payload)
    return SampleMessage(
        seq, t_us, gen, flags, tuple(int(x) for x in counts), tuple(bool(x) for x in faults)
    )


def decode_message(payload: bytes | bytearray | memoryview) -> Message:
    """Decode one checked payload (type byte + body); raises ProtocolError if malformed."""
    payload = bytes(payload)
    if not payload:
        raise ProtocolError("empty payload")
    try:
        t = MessageType(payload[0])
    except ValueError:
        raise ProtocolError(f"unknown message type 0x{payload[0]:02X}") from None
    try:
        if t in _FIXED:
            return _decode_fixed(t, payload)
        if t == MessageType.SAMPLE:
            return _decode_sample(payload)
        if t == MessageType.MODULE:
            return _decode_module(payload)
        if t == MessageType.HELLO:
            return _decode_hello(payload)
        if t == MessageType.LOG:
            return _decode_log(payload)
    except struct.error as exc:  # defensive: lengths are checked before unpacking
        raise ProtocolError(f"{t.name}: {exc}") from None
    raise ProtocolError(f"unknown message type 0x{payload[0]:02X}")


# ---------------------------------------------------------------------------------------------
# JSON form (the test vectors, tests/vectors/README.md)


def message_to_json(msg: Message) -> dict[str, Any]:
    """{"type": "HELLO", field: value, ...}; MODULE axes/ports as lists of objects."""
    out: dict[str, Any] = {"type": msg.TYPE.name}
    if isinstance(msg, ModuleInfo):
        out.update(
            generation=msg.generation,
            index=msg.index,
            module_id=msg.module_id,
            kind=msg.kind,
            parent_id=msg.parent_id,
            parent_port=msg.parent_port,
            axes=[
                {
                    "axis": a.axis,
                    "resolution_bits": a.resolution_bits,
                    "zero_counts": a.zero_counts,
                    "polarity": a.polarity,
                }
                for a in msg.axes
            ],
            ports=[
                {"rotation_q14": list(p.rotation_q14), "offset_mm": list(p.offset_mm)}
                for p in msg.ports
            ],
        )
        return out
    for name in msg.__dataclass_fields__:
        value = getattr(msg, name)
        out[name] = list(value) if isinstance(value, tuple) else value
    if isinstance(msg, SampleMessage):
        out["channel_count"] = len(msg.counts)
    return out


def message_from_json(obj: dict[str, Any]) -> Message:
    """Inverse of `message_to_json`."""
    t = MessageType[obj["type"]]
    fields = {k: v for k, v in obj.items() if k != "type"}
    if t == MessageType.SAMPLE:
        fields.pop("channel_count", None)  # derived from counts
    if t == MessageType.MODULE:
        fields["axes"] = tuple(AxisInfo(**a) for a in fields.get("axes", ()))
        fields["ports"] = tuple(
            PortInfo(tuple(p["rotation_q14"]), tuple(p["offset_mm"]))
            for p in fields.get("ports", ())
        )
    elif t == MessageType.SAMPLE:
        fields["counts"] = tuple(fields["counts"])
        fields["faults"] = tuple(bool(x) for x in fields.get("faults", ()))
    return MESSAGE_CLASSES[t](**fields)


# ---------------------------------------------------------------------------------------------
# Bulk decoding of SAMPLE frames (recordings, benchmarks, catching up after a stall)


@dataclass(frozen=True)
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


def decode_sample_batch(batch: Any, channel_count: int) -> SampleArrays:
    """The SAMPLE frames of `channel_count` channels in a `device.framing.FrameBatch`, as
    arrays (other frames are skipped). One gather and one structured view: no per-frame
    Python work."""
    c = int(channel_count)
    size = sample_payload_size(c)
    offsets = batch.offsets
    buffer = batch.buffer
    is_sample = (batch.lengths == size) & (buffer[offsets] == MessageType.SAMPLE)
    index = np.flatnonzero(is_sample)
    starts = offsets[index]
    rows = buffer[starts[:, None] + np.arange(size)]
    records = rows.view(sample_dtype(c)).reshape(-1)
    valid = records["channel_count"] == c
    if not valid.all():
        records, index = records[valid], index[valid]
    faults = np.unpackbits(records["faults"], axis=1, count=c, bitorder="little").view(np.bool_)
    return SampleArrays(
        sequence=records["sequence"],
        device_time_us=records["device_time_us"],
        topology_generation=records["topology_generation"],
        flags=records["flags"],
        counts=records["counts"],
        faults=faults,
        index=index,
    )
