"""Message bytes (PROTOCOL.md sections 2 to 6): `encode_message(msg) -> payload` and
`decode_message(payload) -> msg`.

A payload is the type byte and the body, without COBS, CRC and delimiter (`device.framing`).
Decoding checks everything the protocol fixes (body length, enum values, limits) and raises
`ProtocolError` naming the message and the field otherwise. The SAMPLE layout is in
`device.messages.samples` (the driver decodes SAMPLEs with `decode_sample_fields`).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import numpy as np

from device.errors import ProtocolError
from device.messages.definitions import (
    ALL_MODULES,
    HOST_TO_DEVICE,
    KIND_LAYOUT,
    MAX_AXES,
    MAX_CHANNELS,
    MAX_HELLO_STRING,
    MAX_LOG_TEXT,
    MAX_MODULES,
    MAX_PORTS,
    MESSAGE_CLASSES,
    AckStatus,
    AxisInfo,
    Hello,
    Log,
    LogLevel,
    Message,
    MessageType,
    ModuleInfo,
    PortInfo,
    SampleMessage,
    TransportKind,
)
from device.messages.samples import decode_sample_fields, encode_sample

# ---------------------------------------------------------------------------------------------
# Fixed layouts (type byte included, little-endian) and their fields in wire order

_FIXED: dict[MessageType, struct.Struct] = {
    MessageType.TOPOLOGY_BEGIN: struct.Struct("<BHBB"),
    MessageType.TOPOLOGY_END: struct.Struct("<BHB"),
    MessageType.ATTACHED: struct.Struct("<BHIIBB"),
    MessageType.DETACHED: struct.Struct("<BHIIBB"),
    MessageType.PONG: struct.Struct("<BIQ"),
    MessageType.ACK: struct.Struct("<BBHB"),
    MessageType.BUTTON: struct.Struct("<BBHQ"),
    MessageType.HELLO_REQUEST: struct.Struct("<BHBB"),
    MessageType.START_STREAM: struct.Struct("<BHH"),
    MessageType.STOP_STREAM: struct.Struct("<BH"),
    MessageType.SET_RATE: struct.Struct("<BHH"),
    MessageType.REQUEST_TOPOLOGY: struct.Struct("<BH"),
    MessageType.ZERO_CALIBRATE: struct.Struct("<BHI"),
    MessageType.PING: struct.Struct("<BHI"),
}
_FIELDS: dict[MessageType, tuple[str, ...]] = {
    MessageType.TOPOLOGY_BEGIN: ("generation", "module_count", "channel_count"),
    MessageType.TOPOLOGY_END: ("generation", "module_count"),
    MessageType.ATTACHED: ("generation", "module_id", "parent_id", "parent_port", "subtree_size"),
    MessageType.DETACHED: ("generation", "module_id", "parent_id", "parent_port", "subtree_size"),
    MessageType.PONG: ("token", "device_time_us"),
    MessageType.ACK: ("command_type", "token", "status"),
    MessageType.BUTTON: ("button", "presses", "device_time_us"),
    MessageType.HELLO_REQUEST: ("token", "host_protocol_major", "host_protocol_minor"),
    MessageType.START_STREAM: ("token", "rate_hz"),
    MessageType.STOP_STREAM: ("token",),
    MessageType.SET_RATE: ("token", "rate_hz"),
    MessageType.REQUEST_TOPOLOGY: ("token",),
    MessageType.ZERO_CALIBRATE: ("token", "module_id"),
    MessageType.PING: ("token", "ping_token"),
}
_HELLO_HEAD = struct.Struct("<BBBBBBIHB")  # type .. transport: 12 bytes
_MODULE_HEAD = struct.Struct("<BHBIBIBBB")  # type .. port_count: 15 bytes
_AXIS = struct.Struct("<BBHb")
_PORT = struct.Struct("<4h3h")
_HELLO_FIELDS = (
    "protocol_major",
    "protocol_minor",
    "firmware_major",
    "firmware_minor",
    "firmware_patch",
    "hub_id",
    "max_rate_hz",
    "transport",
)
_KIND_COUNT = len(KIND_LAYOUT)
_TYPE_BYTE = operator.itemgetter(0)


def message_type(payload: bytes | bytearray | memoryview) -> int:
    """The type byte of a payload (compare with `MessageType`); -1 for an empty one."""
    return payload[0] if payload else -1


def message_types(payloads: Sequence[bytes]) -> np.ndarray:
    """(N,) int16: `message_type` of each payload, in one pass without per-payload Python."""
    n = len(payloads)
    try:
        return np.fromiter(map(_TYPE_BYTE, payloads), np.int16, n)
    except IndexError:  # an empty payload among them
        return np.fromiter(map(message_type, payloads), np.int16, n)


# ---------------------------------------------------------------------------------------------
# Encoding


def _string(text: str, limit: int, what: str) -> bytes:
    data = text.encode("utf-8")
    if len(data) > limit:
        raise ProtocolError(f"{what} is {len(data)} bytes; the protocol allows at most {limit}")
    return bytes([len(data)]) + data


def encode_message(msg: Message) -> bytes:
    """The payload (type byte + body) of `msg`; raises ProtocolError if a field is out of range."""
    t = msg.TYPE
    try:
        fixed = _FIXED.get(t)
        if fixed is not None:
            values = [getattr(msg, f) for f in _FIELDS[t]]
            return fixed.pack(int(t), *values)
        if isinstance(msg, Hello):
            return (
                _HELLO_HEAD.pack(int(t), *(getattr(msg, f) for f in _HELLO_FIELDS))
                + _string(msg.serial_number, MAX_HELLO_STRING, "HELLO serial_number")
                + _string(msg.device_name, MAX_HELLO_STRING, "HELLO device_name")
            )
        if isinstance(msg, Log):
            return bytes([int(t), msg.level]) + _string(msg.text, MAX_LOG_TEXT, "LOG text")
        if isinstance(msg, ModuleInfo):
            return _encode_module(msg)
        if isinstance(msg, SampleMessage):
            c = len(msg.counts)
            if not 1 <= c <= MAX_CHANNELS:
                raise ProtocolError(f"SAMPLE with {c} channels; the protocol allows 1..128")
            if len(msg.faults) != c:
                raise ProtocolError(f"SAMPLE with {c} counts but {len(msg.faults)} fault flags")
            return encode_sample(
                msg.sequence,
                msg.device_time_us,
                msg.topology_generation,
                msg.flags,
                msg.counts,
                msg.faults,
            )
    except struct.error as exc:
        raise ProtocolError(f"cannot encode {t.name}: {exc}") from None
    raise ProtocolError(f"cannot encode message type {t!r}")


def _encode_module(m: ModuleInfo) -> bytes:
    if len(m.axes) > MAX_AXES or len(m.ports) > MAX_PORTS:
        raise ProtocolError(
            f"MODULE with {len(m.axes)} axes and {len(m.ports)} ports; "
            f"the protocol allows at most {MAX_AXES} and {MAX_PORTS}"
        )
    parts = [
        _MODULE_HEAD.pack(
            int(m.TYPE),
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
    parts += [_AXIS.pack(a.axis, a.resolution_bits, a.zero_counts, a.polarity) for a in m.axes]
    parts += [_PORT.pack(*p.rotation_q14, *p.offset_mm) for p in m.ports]
    return b"".join(parts)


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
    msg: Any = MESSAGE_CLASSES[t](**dict(zip(_FIELDS[t], values, strict=True)))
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
    return msg  # type: ignore[no-any-return, unused-ignore]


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
    return Hello(
        **dict(zip(_HELLO_FIELDS, head[1:], strict=True)), serial_number=serial, device_name=name
    )


def _decode_log(payload: bytes) -> Log:
    if len(payload) < 3:
        raise ProtocolError(f"LOG body of {len(payload) - 1} bytes is too short")
    level = payload[1]
    if level not in LogLevel._value2member_map_:
        raise ProtocolError(f"LOG level {level} not in 0..3")
    text, offset = _read_string(payload, 2, MAX_LOG_TEXT, "LOG text")
    if offset != len(payload):
        raise ProtocolError(f"LOG body has {len(payload) - offset} bytes after the text")
    return Log(level=level, text=text)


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
    if kind >= _KIND_COUNT:
        raise ProtocolError(f"MODULE kind {kind} is not a known module kind (0..{_KIND_COUNT - 1})")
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
        axes.append(AxisInfo(axis=axis, resolution_bits=bits, zero_counts=zero, polarity=polarity))
    ports = []
    for _ in range(np_):
        v = _PORT.unpack_from(payload, offset)
        offset += 14
        ports.append(PortInfo(rotation_q14=tuple(v[:4]), offset_mm=tuple(v[4:])))
    return ModuleInfo(
        generation=generation,
        index=index,
        module_id=module_id,
        kind=kind,
        parent_id=parent_id,
        parent_port=parent_port,
        axes=tuple(axes),
        ports=tuple(ports),
    )


def _decode_sample(payload: bytes) -> SampleMessage:
    seq, t_us, gen, flags, counts, faults = decode_sample_fields(payload)
    return SampleMessage(
        sequence=seq,
        device_time_us=t_us,
        topology_generation=gen,
        flags=flags,
        counts=tuple(int(x) for x in counts),
        faults=tuple(bool(x) for x in faults),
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
    for f in fields(msg):
        value = getattr(msg, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    if isinstance(msg, SampleMessage):
        out["channel_count"] = len(msg.counts)
    return out


def message_from_json(obj: dict[str, Any]) -> Message:
    """Inverse of `message_to_json`."""
    t = MessageType[obj["type"]]
    values = {k: v for k, v in obj.items() if k != "type"}
    if t == MessageType.MODULE:
        values["axes"] = tuple(AxisInfo(**a) for a in values.get("axes", ()))
        values["ports"] = tuple(
            PortInfo(rotation_q14=tuple(p["rotation_q14"]), offset_mm=tuple(p["offset_mm"]))
            for p in values.get("ports", ())
        )
    elif t == MessageType.SAMPLE:
        values.pop("channel_count", None)  # derived from counts
        values["counts"] = tuple(values["counts"])
        values["faults"] = tuple(bool(x) for x in values.get("faults", ()))
    return MESSAGE_CLASSES[t](**values)
