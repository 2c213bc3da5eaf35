# Tangible Rig wire protocol, device side (PROTOCOL.md version 1.0).
#
# Pure MicroPython: only struct and binascii. Shares no code with the host's device/ package;
# both are checked against tests/vectors/protocol.json.
#
# Device -> host messages are built by the `*_payload` functions (payload = type || body) and
# framed by `frame(payload)`. Host -> device commands are decoded by `decode_command(payload)`.
# `FrameReader` splits an incoming byte stream at 0x00 delimiters and checks every frame.

import struct
from binascii import crc32

import micropython

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 1  # 1.1 added BUTTON

# Hard limits (PROTOCOL.md section 8).
MAX_PAYLOAD = 512
MAX_ENCODED = 519  # 512 + 4 CRC + 3 COBS code bytes, without the delimiter
MAX_CHECKED = 516  # payload + CRC
MAX_MODULES = 64
MAX_CHANNELS = 128
MAX_AXES = 4
MAX_PORTS = 5
MAX_HELLO_STR = 32
MAX_LOG_TEXT = 200

# Message types.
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

# ACK status.
OK = 0
BAD_ARGUMENT = 1
UNKNOWN_MODULE = 2
UNSUPPORTED = 3
BUSY = 4

# SAMPLE flags.
FLAG_BUS_ERROR = 0x01
FLAG_OVERRUN = 0x02
FLAG_TOPOLOGY_CHANGING = 0x04

# Transports in HELLO.
TRANSPORT_CDC = 0
TRANSPORT_HID = 1

# Module kinds.
KIND_HUB = 0
KIND_TWIST = 1
KIND_BEND = 2
KIND_TWIST_BEND_TWIST = 3
KIND_TWIST_UNIVERSAL_TWIST = 4
KIND_SPLITTER = 5
KIND_TERMINAL = 6
KIND_EXTENSION = 7

# What a module of each kind has (PROTOCOL.md section 5): its axes in order (0 X, 1 Y, 2 Z; a
# BEND may bend about Z instead of X) and its (fewest, most) child ports. The firmware's one
# copy of the table; tests/firmware/test_constants.py checks it against
# tests/vectors/constants.json, like the host's.
KIND_AXES = {
    KIND_HUB: (),
    KIND_TWIST: (1,),
    KIND_BEND: (0,),
    KIND_TWIST_BEND_TWIST: (1, 0, 1),
    KIND_TWIST_UNIVERSAL_TWIST: (1, 0, 2, 1),
    KIND_SPLITTER: (),
    KIND_TERMINAL: (),
    KIND_EXTENSION: (),
}
KIND_PORTS = {
    KIND_HUB: (1, MAX_PORTS),
    KIND_TWIST: (1, 1),
    KIND_BEND: (1, 1),
    KIND_TWIST_BEND_TWIST: (1, 1),
    KIND_TWIST_UNIVERSAL_TWIST: (1, 1),
    KIND_SPLITTER: (2, MAX_PORTS),
    KIND_TERMINAL: (0, 0),
    KIND_EXTENSION: (1, 1),
}


def pack_axes_ports(parts, axes, ports):
    """Append the axis (5 bytes) and port (14 bytes) records of PROTOCOL.md section 5 to parts.
    axes: (axis, bits, zero_counts, polarity); ports: (rotation Q14 x4, offset mm x3)."""
    for axis, bits, zero, polarity in axes:
        parts.append(struct.pack("<BBHb", axis, bits, zero, polarity))
    for rot, off in ports:
        parts.append(
            struct.pack("<hhhhhhh", rot[0], rot[1], rot[2], rot[3], off[0], off[1], off[2])
        )


# Kind names as assembly and provisioning files spell them.
KINDS = {
    "HUB": 0,
    "TWIST": 1,
    "BEND": 2,
    "TWIST_BEND_TWIST": 3,
    "TWIST_UNIVERSAL_TWIST": 4,
    "SPLITTER": 5,
    "TERMINAL": 6,
    "EXTENSION": 7,
}

ALL_MODULES = 0xFFFFFFFF

# Exact body length of every host command (type -> length), and its struct layout.
_COMMAND_LAYOUT = {
    HELLO_REQUEST: "<HBB",
    START_STREAM: "<HH",
    STOP_STREAM: "<H",
    SET_RATE: "<HH",
    REQUEST_TOPOLOGY: "<H",
    ZERO_CALIBRATE: "<HI",
    PING: "<HI",
}
_COMMAND_SIZE = {}
for _t in _COMMAND_LAYOUT:
    _COMMAND_SIZE[_t] = struct.calcsize(_COMMAND_LAYOUT[_t])


class ProtocolError(ValueError):
    pass


# --- COBS ------------------------------------------------------------------------------------


def cobs_encode(data):
    """COBS-encode `data` (bytes-like); the result contains no 0x00 and no delimiter."""
    out = bytearray(len(data) + len(data) // 254 + 2)
    n = cobs_encode_into(data, len(data), out)
    return bytes(out[:n])


@micropython.viper
def cobs_encode_into(src, n: int, dst) -> int:
    """Encode src[0:n] into dst (len >= n + n // 254 + 1); return the encoded length."""
    s = ptr8(src)  # noqa: F821  (viper builtin)
    d = ptr8(dst)  # noqa: F821
    code_at = 0
    w = 1
    code = 1
    i = 0
    while i < n:
        b = s[i]
        if b == 0:
            d[code_at] = code
            code_at = w
            w += 1
            code = 1
        else:
            d[w] = b
            w += 1
            code += 1
            if code == 0xFF:
                d[code_at] = code
                code_at = w
                w += 1
                code = 1
        i += 1
    d[code_at] = code
    return w


def cobs_decode(data):
    """Decode one COBS block (without delimiter); raise ProtocolError if it is invalid."""
    n = len(data)
    out = bytearray(n)
    w = 0
    i = 0
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("zero byte inside COBS block")
        end = i + code
        if end > n:
            raise ProtocolError("COBS code runs past the end")
        j = i + 1
        while j < end:
            b = data[j]
            if b == 0:
                raise ProtocolError("zero byte inside COBS block")
            out[w] = b
            w += 1
            j += 1
        i = end
        if code != 0xFF and i < n:
            out[w] = 0
            w += 1
    return bytes(out[:w])


# --- framing ---------------------------------------------------------------------------------


def frame(payload):
    """payload (type || body, 1..512 bytes) -> COBS(payload || crc32) || 0x00."""
    n = len(payload)
    if n < 1 or n > MAX_PAYLOAD:
        raise ProtocolError("payload length %d outside 1..512" % n)
    checked = bytearray(n + 4)
    checked[:n] = payload
    struct.pack_into("<I", checked, n, crc32(payload) & 0xFFFFFFFF)
    out = bytearray(n + 4 + (n + 4) // 254 + 2)
    k = cobs_encode_into(checked, n + 4, out)
    out[k] = 0
    return bytes(out[: k + 1])


class FrameEncoder:
    """Frames payloads into one preallocated buffer (no allocation per frame).

    `encode(payload_buf, n)` returns a memoryview of the finished frame (valid until the next
    call): the hot path for SAMPLE frames.
    """

    def __init__(self):
        self._checked = bytearray(MAX_CHECKED)
        self._out = bytearray(MAX_ENCODED + 1)
        self._outmv = memoryview(self._out)

    def encode(self, payload, n):
        checked = self._checked
        checked[:n] = memoryview(payload)[:n]
        struct.pack_into("<I", checked, n, crc32(memoryview(payload)[:n]) & 0xFFFFFFFF)
        k = cobs_encode_into(checked, n + 4, self._out)
        self._out[k] = 0
        return self._outmv[: k + 1]


class FrameReader:
    """Splits a byte stream into checked payloads (PROTOCOL.md section 1).

    feed(data) -> list of payloads that passed COBS, length and CRC checks. Overlong runs
    (> 519 bytes between delimiters) are discarded until the next delimiter. Counters:
    crc_errors, malformed, oversize.
    """

    def __init__(self):
        self._buf = bytearray(MAX_ENCODED)
        self._n = 0
        self._overlong = False
        self.crc_errors = 0
        self.malformed = 0
        self.oversize = 0

    def feed(self, data):
        out = []
        buf = self._buf
        for b in data:
            if b == 0:
                if self._overlong:
                    self._overlong = False
                elif self._n:
                    p = self._check(bytes(buf[: self._n]))
                    if p is not None:
                        out.append(p)
                self._n = 0
            elif self._overlong:
                pass
            elif self._n >= MAX_ENCODED:
                self._overlong = True
                self.oversize += 1
                self._n = 0
            else:
                buf[self._n] = b
                self._n += 1
        return out

    def _check(self, block):
        try:
            checked = cobs_decode(block)
        except ProtocolError:
            self.malformed += 1
            return None
        n = len(checked)
        if n < 5 or n > MAX_CHECKED:
            self.malformed += 1
            return None
        payload = checked[: n - 4]
        if struct.unpack_from("<I", checked, n - 4)[0] != crc32(payload) & 0xFFFFFFFF:
            self.crc_errors += 1
            return None
        return payload


# --- host commands ---------------------------------------------------------------------------


def decode_command(payload):
    """Host command payload -> tuple (type, token, *args); raise ProtocolError if malformed.

    HELLO_REQUEST -> (type, token, host_major, host_minor); START_STREAM/SET_RATE -> (type,
    token, rate_hz); STOP_STREAM/REQUEST_TOPOLOGY -> (type, token); ZERO_CALIBRATE -> (type,
    token, module_id); PING -> (type, token, ping_token).
    """
    if len(payload) < 1:
        raise ProtocolError("empty payload")
    t = payload[0]
    layout = _COMMAND_LAYOUT.get(t)
    if layout is None:
        raise ProtocolError("unknown command type 0x%02x" % t)
    if len(payload) - 1 != _COMMAND_SIZE[t]:
        raise ProtocolError(
            "command 0x%02x body is %d bytes, expected %d" % (t, len(payload) - 1, _COMMAND_SIZE[t])
        )
    return (t,) + struct.unpack_from(layout, payload, 1)


# --- device -> host messages -----------------------------------------------------------------


def _str(s, limit):
    b = s.encode("utf-8") if isinstance(s, str) else bytes(s)
    if len(b) > limit:
        raise ProtocolError("string longer than %d bytes" % limit)
    return bytes([len(b)]) + b


def hello_payload(fw_version, hub_id, max_rate_hz, transport, serial_number, device_name):
    return (
        struct.pack(
            "<BBBBBBIHB",
            HELLO,
            PROTOCOL_MAJOR,
            PROTOCOL_MINOR,
            fw_version[0],
            fw_version[1],
            fw_version[2],
            hub_id,
            max_rate_hz,
            transport,
        )
        + _str(serial_number, MAX_HELLO_STR)
        + _str(device_name, MAX_HELLO_STR)
    )


def topology_begin_payload(generation, module_count, channel_count):
    return struct.pack("<BHBB", TOPOLOGY_BEGIN, generation & 0xFFFF, module_count, channel_count)


def topology_end_payload(generation, module_count):
    return struct.pack("<BHB", TOPOLOGY_END, generation & 0xFFFF, module_count)


def module_payload(generation, index, module_id, kind, parent_id, parent_port, axes, ports):
    """axes: list of (axis, bits, zero_counts, polarity); ports: list of (rotation_q14 (4 ints),
    offset_mm (3 ints))."""
    if len(axes) > MAX_AXES or len(ports) > MAX_PORTS:
        raise ProtocolError("too many axes or ports")
    parts = [
        struct.pack(
            "<BHBIBIBBB",
            MODULE,
            generation & 0xFFFF,
            index,
            module_id,
            kind,
            parent_id,
            parent_port,
            len(axes),
            len(ports),
        )
    ]
    pack_axes_ports(parts, axes, ports)
    return b"".join(parts)


def event_payload(msg_type, generation, module_id, parent_id, parent_port, subtree_size):
    """ATTACHED or DETACHED."""
    return struct.pack(
        "<BHIIBB", msg_type, generation & 0xFFFF, module_id, parent_id, parent_port, subtree_size
    )


def pong_payload(ping_token, device_time_us):
    return struct.pack("<BIQ", PONG, ping_token, device_time_us)


def ack_payload(command_type, token, status):
    return struct.pack("<BBHB", ACK, command_type, token, status)


def log_payload(level, text):
    """LOG; text longer than 200 bytes is cut (the firmware's own texts are ASCII)."""
    b = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    return bytes([LOG, level]) + _str(b[:MAX_LOG_TEXT], MAX_LOG_TEXT)


def button_payload(button, presses, device_time_us):
    """BUTTON (1.1): a debounced press of hub button `button` (0: capture), the press count
    since boot (wraps at 2^16) and the device time of the press's first edge."""
    return struct.pack("<BBHQ", BUTTON, button, presses & 0xFFFF, device_time_us)


def sample_size(channel_count):
    """Payload length of a SAMPLE with C channels: 1 + 16 + 2C + ceil(C/8)."""
    return 17 + 2 * channel_count + (channel_count + 7) // 8


def sample_payload(sequence, device_time_us, generation, counts, faults, flags):
    """Allocating SAMPLE builder (tests, vectors); the hub uses SampleBuffer instead.
    counts: list of ints; faults: list of bools (or ints)."""
    c = len(counts)
    buf = bytearray(sample_size(c))
    struct.pack_into(
        "<BIQHBB",
        buf,
        0,
        SAMPLE,
        sequence & 0xFFFFFFFF,
        device_time_us,
        generation & 0xFFFF,
        c,
        flags,
    )
    for i in range(c):
        struct.pack_into("<H", buf, 17 + 2 * i, counts[i])
        if faults[i]:
            buf[17 + 2 * c + (i >> 3)] |= 1 << (i & 7)
    return bytes(buf)


# --- HID reports (PROTOCOL.md section 7) -----------------------------------------------------

HID_REPORT = 64
HID_DATA = 63
HID_LINK_BUDGET = 56700  # bytes/s of frame stream for samples (90 % of 63,000)


def hid_link_bytes(channel_count):
    """B(C): bytes a SAMPLE of C channels takes on the link (COBS + delimiter included)."""
    e = 21 + 2 * channel_count + (channel_count + 7) // 8
    return e + 2 + e // 254


def hid_rate_fits(rate_hz, channel_count):
    return rate_hz * hid_link_bytes(channel_count) <= HID_LINK_BUDGET


def hid_report(data):
    """One 64-byte report carrying 1..63 bytes of frame stream."""
    n = len(data)
    if n < 1 or n > HID_DATA:
        raise ProtocolError("HID report data must be 1..63 bytes")
    r = bytearray(HID_REPORT)
    r[0] = n
    r[1 : 1 + n] = data
    return bytes(r)


def hid_report_data(report):
    """Frame-stream bytes of one received report; b"" for a report to ignore (length 0 or >63)."""
    if len(report) < 1:
        return b""
    n = report[0]
    if n < 1 or n > HID_DATA or n > len(report) - 1:
        return b""
    return bytes(report[1 : 1 + n])
