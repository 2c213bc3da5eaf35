"""The messages of the wire protocol as data (PROTOCOL.md sections 2 to 6): the enums, the
limits and one frozen, keyword-only dataclass per message type. Bytes are made and read in
`device.messages.codec` (and the SAMPLE layout in `device.messages.samples`).

Field names are the ones of PROTOCOL.md. Structured fields:
  MODULE.axes    tuple of `AxisInfo(axis, resolution_bits, zero_counts, polarity)`
  MODULE.ports   tuple of `PortInfo(rotation_q14 (x, y, z, w) ints, offset_mm (x, y, z) ints)`
  SAMPLE.counts  tuple of ints (one per channel), SAMPLE.faults tuple of bools (one per channel);
                 `decode_sample_fields` gives numpy arrays for the hot path instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import ClassVar

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 1  # 1.1 added BUTTON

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
    BUTTON = 0x23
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
# Module kinds (PROTOCOL.md section 5): the one copy on the host. tests/vectors/constants.json
# is generated from it (make_vectors.py), and every other copy (PROTOCOL.md's table, the
# firmware's, the simulator's) is tested against that file: tests/device/test_constants.py,
# tests/firmware/test_constants.py (the firmware under the real micropython binary).


class ModuleKind(IntEnum):
    HUB = 0
    TWIST = 1
    BEND = 2
    TWIST_BEND_TWIST = 3
    TWIST_UNIVERSAL_TWIST = 4
    SPLITTER = 5
    TERMINAL = 6
    EXTENSION = 7


AXIS_NAMES = ("X", "Y", "Z")  # MODULE axis 0, 1, 2 (a module's frame, PROTOCOL.md section 5)


@dataclass(frozen=True, kw_only=True)
class KindLayout:
    """The axes and ports a module of one kind has.

    axes   the kind's axes in order (0 X, 1 Y, 2 Z; a twist is Y): what a module of the kind
           reports by default; a BEND may bend about Z instead of X (same count)
    ports  (fewest, most) child ports
    """

    axes: tuple[int, ...]
    ports: tuple[int, int]

    @property
    def axis_count(self) -> int:
        return len(self.axes)

    def allows(self, axis_count: int, port_count: int) -> bool:
        """Whether a MODULE of this kind may have `axis_count` axes and `port_count` ports."""
        return axis_count == len(self.axes) and self.ports[0] <= port_count <= self.ports[1]


KIND_LAYOUT: dict[ModuleKind, KindLayout] = {
    ModuleKind.HUB: KindLayout(axes=(), ports=(1, MAX_PORTS)),
    ModuleKind.TWIST: KindLayout(axes=(1,), ports=(1, 1)),
    ModuleKind.BEND: KindLayout(axes=(0,), ports=(1, 1)),
    ModuleKind.TWIST_BEND_TWIST: KindLayout(axes=(1, 0, 1), ports=(1, 1)),
    ModuleKind.TWIST_UNIVERSAL_TWIST: KindLayout(axes=(1, 0, 2, 1), ports=(1, 1)),
    ModuleKind.SPLITTER: KindLayout(axes=(), ports=(2, MAX_PORTS)),
    ModuleKind.TERMINAL: KindLayout(axes=(), ports=(0, 0)),
    ModuleKind.EXTENSION: KindLayout(axes=(), ports=(1, 1)),
}


# ---------------------------------------------------------------------------------------------
# Message dataclasses


@dataclass(frozen=True, kw_only=True)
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
    TYPE: ClassVar[MessageType] = MessageType.HELLO


@dataclass(frozen=True, kw_only=True)
class TopologyBegin:
    generation: int
    module_count: int
    channel_count: int
    TYPE: ClassVar[MessageType] = MessageType.TOPOLOGY_BEGIN


@dataclass(frozen=True, kw_only=True)
class AxisInfo:
    axis: int  # 0 X, 1 Y, 2 Z
    resolution_bits: int
    zero_counts: int
    polarity: int  # +1 or -1


@dataclass(frozen=True, kw_only=True)
class PortInfo:
    rotation_q14: tuple[int, int, int, int]  # (x, y, z, w) * 16384
    offset_mm: tuple[int, int, int]


@dataclass(frozen=True, kw_only=True)
class ModuleInfo:
    generation: int
    index: int
    module_id: int
    kind: int
    parent_id: int
    parent_port: int
    axes: tuple[AxisInfo, ...] = ()
    ports: tuple[PortInfo, ...] = ()
    TYPE: ClassVar[MessageType] = MessageType.MODULE


@dataclass(frozen=True, kw_only=True)
class TopologyEnd:
    generation: int
    module_count: int
    TYPE: ClassVar[MessageType] = MessageType.TOPOLOGY_END


@dataclass(frozen=True, kw_only=True)
class SampleMessage:
    sequence: int
    device_time_us: int
    topology_generation: int
    flags: int
    counts: tuple[int, ...]
    faults: tuple[bool, ...] = field(default=())
    TYPE: ClassVar[MessageType] = MessageType.SAMPLE

    def __post_init__(self) -> None:
        if not self.faults:
            object.__setattr__(self, "faults", (False,) * len(self.counts))

    @property
    def channel_count(self) -> int:
        return len(self.counts)


@dataclass(frozen=True, kw_only=True)
class Attached:
    generation: int
    module_id: int
    parent_id: int
    parent_port: int
    subtree_size: int
    TYPE: ClassVar[MessageType] = MessageType.ATTACHED


@dataclass(frozen=True, kw_only=True)
class Detached:
    generation: int
    module_id: int
    parent_id: int
    parent_port: int
    subtree_size: int
    TYPE: ClassVar[MessageType] = MessageType.DETACHED


@dataclass(frozen=True, kw_only=True)
class Pong:
    token: int
    device_time_us: int
    TYPE: ClassVar[MessageType] = MessageType.PONG


@dataclass(frozen=True, kw_only=True)
class Ack:
    command_type: int
    token: int
    status: int
    TYPE: ClassVar[MessageType] = MessageType.ACK


@dataclass(frozen=True, kw_only=True)
class Log:
    level: int
    text: str
    TYPE: ClassVar[MessageType] = MessageType.LOG


@dataclass(frozen=True, kw_only=True)
class Button:
    """A debounced press of a hub button (protocol 1.1): `button` 0 is the capture button,
    `presses` counts this button's presses since boot (wraps at 2^16: a gap is a lost frame),
    `device_time_us` is when the press began (its first edge, before the debounce)."""

    button: int
    presses: int
    device_time_us: int
    TYPE: ClassVar[MessageType] = MessageType.BUTTON


@dataclass(frozen=True, kw_only=True)
class HelloRequest:
    token: int
    host_protocol_major: int = PROTOCOL_MAJOR
    host_protocol_minor: int = PROTOCOL_MINOR
    TYPE: ClassVar[MessageType] = MessageType.HELLO_REQUEST


@dataclass(frozen=True, kw_only=True)
class StartStream:
    token: int
    rate_hz: int
    TYPE: ClassVar[MessageType] = MessageType.START_STREAM


@dataclass(frozen=True, kw_only=True)
class StopStream:
    token: int
    TYPE: ClassVar[MessageType] = MessageType.STOP_STREAM


@dataclass(frozen=True, kw_only=True)
class SetRate:
    token: int
    rate_hz: int
    TYPE: ClassVar[MessageType] = MessageType.SET_RATE


@dataclass(frozen=True, kw_only=True)
class RequestTopology:
    token: int
    TYPE: ClassVar[MessageType] = MessageType.REQUEST_TOPOLOGY


@dataclass(frozen=True, kw_only=True)
class ZeroCalibrate:
    token: int
    module_id: int = ALL_MODULES
    TYPE: ClassVar[MessageType] = MessageType.ZERO_CALIBRATE


@dataclass(frozen=True, kw_only=True)
class Ping:
    token: int
    ping_token: int
    TYPE: ClassVar[MessageType] = MessageType.PING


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
    | Button
    | HelloRequest
    | StartStream
    | StopStream
    | SetRate
    | RequestTopology
    | ZeroCalibrate
    | Ping
)

MESSAGE_CLASSES: dict[MessageType, type[Message]] = {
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
        Button,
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
# The type bytes (plain ints, compared with a payload's first byte) of the three messages that
# carry a topology, PROTOCOL.md section 5: TOPOLOGY_BEGIN, one MODULE per module, TOPOLOGY_END.
TOPOLOGY_TYPE_BYTES = frozenset(
    int(t) for t in (MessageType.TOPOLOGY_BEGIN, MessageType.MODULE, MessageType.TOPOLOGY_END)
)
