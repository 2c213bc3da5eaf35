"""Generate tests/vectors/protocol.json (and invalid_frames.json) from the host codec.

    python tests/vectors/make_vectors.py           write both files
    python tests/vectors/make_vectors.py --check   exit 1 if the files differ from the codec

The format is described in tests/vectors/README.md. A few vectors were checked by hand against
PROTOCOL.md (the CRC check value, HELLO, a MODULE, a SAMPLE and the COBS 254-byte block cases).
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from device.framing import cobs_encode, crc32, encode_frame  # noqa: E402
from device.messages import (  # noqa: E402
    Ack,
    Attached,
    AxisInfo,
    Detached,
    Hello,
    HelloRequest,
    Log,
    Message,
    ModuleInfo,
    Ping,
    Pong,
    PortInfo,
    RequestTopology,
    SampleMessage,
    SetRate,
    StartStream,
    StopStream,
    TopologyBegin,
    TopologyEnd,
    ZeroCalibrate,
    encode_message,
    message_to_json,
)

HERE = Path(__file__).resolve().parent
IDENTITY = (0, 0, 0, 16384)


def _sample_254_tail() -> SampleMessage:
    """A 128-channel SAMPLE whose checked bytes end in exactly 254 non-zero bytes after the last
    0x00, so COBS ends with a full 0xFF block followed by the final code byte 0x01."""
    # checked = 293 bytes; byte 38 (high byte of channel 10) is the last zero, 39..292 non-zero.
    for salt in range(1, 5000):
        counts = [0x0101 + ((i * 37 + salt) % 0x3E00) for i in range(128)]
        counts = [c if (c & 0xFF) and (c >> 8) else 0x1111 for c in counts]
        counts[10] = 0x0011  # high byte 0x00 at checked offset 17 + 2*10 + 1 = 38
        msg = SampleMessage(
            sequence=0x01020304,
            device_time_us=0x0102030405060708,
            topology_generation=0x0101,
            flags=0x00,  # offset 16: a zero before the tail
            counts=tuple(counts),
            faults=tuple(True for _ in range(128)),
        )
        payload = encode_message(msg)
        checked = payload + crc32(payload).to_bytes(4, "little")
        if checked.rfind(b"\x00") == 38 and len(checked) - 39 == 254:
            return msg
    raise RuntimeError("no salt gives a 254-byte tail")


def vectors() -> list[tuple[str, Message]]:
    hub_ports = tuple(
        PortInfo(q, o)
        for q, o in [
            (IDENTITY, (0, 40, 0)),
            ((0, 0, 16384, 0), (0, -40, 0)),
            ((0, 0, 11585, 11585), (60, 0, 0)),
            ((0, 0, -11585, 11585), (-60, 0, 0)),
            ((-16384, 0, 0, 0), (0, 0, -32768)),
        ]
    )
    tut_axes = (
        AxisInfo(1, 14, 8192, 1),
        AxisInfo(0, 14, 0, -1),
        AxisInfo(2, 14, 16383, 1),
        AxisInfo(1, 14, 100, -1),
    )
    counts48 = tuple((i * 341 + 7) % 16384 for i in range(48))
    faults48 = tuple(i in (0, 7, 8, 47) for i in range(48))
    return [
        # --- device -> host
        (
            "hello_basic",
            Hello(1, 0, 0, 1, 0, 0x12345678, 1000, 0, "TR-0001", "Tangible Rig hub"),
        ),
        ("hello_hid_empty_strings", Hello(1, 0, 2, 3, 4, 0xFFFFFFFE, 453, 1, "", "")),
        ("hello_max_strings", Hello(1, 0, 255, 255, 255, 1, 65535, 0, "S" * 32, "N" * 32)),
        ("hello_utf8", Hello(1, 0, 0, 1, 0, 0xA5A5A5A5, 1000, 0, "ÄÖÜ-0007", "Rig ñ 日本")),
        ("hello_future_major", Hello(2, 3, 1, 0, 0, 0x00000001, 1000, 0, "TR-0002", "next")),
        ("topology_begin_basic", TopologyBegin(generation=1, module_count=17, channel_count=31)),
        (
            "topology_begin_max",
            TopologyBegin(generation=0xFFFF, module_count=64, channel_count=128),
        ),
        (
            "topology_begin_no_channels",
            TopologyBegin(generation=0, module_count=1, channel_count=0),
        ),
        ("topology_end_basic", TopologyEnd(generation=1, module_count=17)),
        ("topology_end_max", TopologyEnd(generation=0xFFFF, module_count=64)),
        (
            "module_hub_5_ports",
            ModuleInfo(1, 0, 0x00000100, 0, 0, 0xFF, (), hub_ports),
        ),
        (
            "module_twist",
            ModuleInfo(1, 1, 0x00000201, 1, 0x100, 0, (AxisInfo(1, 14, 1234, 1),), hub_ports[:1]),
        ),
        (
            "module_bend_z_12bit_negative_polarity",
            ModuleInfo(7, 2, 0x0A0B0C0D, 2, 0x201, 0, (AxisInfo(2, 12, 4095, -1),), hub_ports[:1]),
        ),
        (
            "module_twist_bend_twist",
            ModuleInfo(
                1,
                3,
                0x00000302,
                3,
                0x0A0B0C0D,
                0,
                (AxisInfo(1, 14, 0, 1), AxisInfo(0, 16, 65535, -1), AxisInfo(1, 10, 512, 1)),
                (PortInfo(IDENTITY, (0, 55, 0)),),
            ),
        ),
        (
            "module_twist_universal_twist",
            ModuleInfo(
                0xFFFF, 63, 0xFFFFFFFE, 4, 0x302, 0, tut_axes, (PortInfo(IDENTITY, (0, 80, 0)),)
            ),
        ),
        ("module_splitter_5_ports", ModuleInfo(1, 4, 0x00000500, 5, 0x302, 0, (), hub_ports)),
        ("module_terminal", ModuleInfo(1, 5, 0x00000600, 6, 0x500, 4, (), ())),
        (
            "module_extension",
            ModuleInfo(1, 6, 0x00000700, 7, 0x500, 1, (), (PortInfo(IDENTITY, (0, 100, 0)),)),
        ),
        ("sample_1_channel", SampleMessage(0, 0, 1, 0, (8192,), (False,))),
        (
            "sample_31_channels",
            SampleMessage(
                1000, 1_000_000, 1, 0, tuple(8192 + 100 * i for i in range(31)), (False,) * 31
            ),
        ),
        (
            "sample_48_channels_faults",
            SampleMessage(0x12345678, 0x0000_0123_4567_89AB, 42, 0x01, counts48, faults48),
        ),
        (
            "sample_zero_bytes",
            SampleMessage(0, 0, 0, 0, (0,) * 16, (False,) * 16),
        ),
        (
            "sample_flags_all_and_wrap",
            SampleMessage(
                0xFFFFFFFF,
                0xFFFFFFFFFFFFFFFF,
                0xFFFF,
                0x07,
                (0xFFFF, 0, 0x00FF, 0xFF00, 1),
                (True,) * 5,
            ),
        ),
        (
            "sample_128_channels",
            SampleMessage(
                77,
                123_456_789,
                3,
                0x02,
                tuple((i * 613 + 1) % 16384 for i in range(128)),
                tuple(i % 3 == 0 for i in range(128)),
            ),
        ),
        (
            "sample_128_channels_no_zeros",
            SampleMessage(
                0x01010101,
                0x0101010101010101,
                0x0101,
                0x01,
                tuple(0x0101 + (i % 200) * 0x0101 % 0xFE00 or 0x0202 for i in range(128)),
                (True,) * 128,
            ),
        ),
        ("sample_128_cobs_final_254_block", _sample_254_tail()),
        ("attached", Attached(2, 0x00000800, 0x00000500, 3, 4)),
        ("attached_wrapping_generation", Attached(0, 0xFFFFFFFE, 0x00000100, 4, 64)),
        ("detached", Detached(3, 0x00000800, 0x00000500, 3, 4)),
        ("pong", Pong(0xDEADBEEF, 1_234_567_890_123)),
        ("pong_zero", Pong(0, 0)),
        ("ack_ok_start_stream", Ack(0x81, 0x0001, 0)),
        ("ack_bad_argument_set_rate", Ack(0x83, 0xFFFF, 1)),
        ("ack_unknown_module", Ack(0x85, 0x1234, 2)),
        ("ack_unsupported", Ack(0x82, 7, 3)),
        ("ack_busy", Ack(0x84, 8, 4)),
        ("ack_hello_request", Ack(0x80, 9, 0)),
        ("ack_ping", Ack(0x86, 10, 0)),
        ("log_debug_empty", Log(0, "")),
        ("log_info", Log(1, "bus scan: 17 modules")),
        ("log_warning_utf8", Log(2, "magnet weak: module 0x0302 axis 1 — 12 %")),
        ("log_error_max_text", Log(3, ("E" * 199) + "!")),
        # --- host -> device
        ("hello_request", HelloRequest(1, 1, 0)),
        ("hello_request_token_max", HelloRequest(0xFFFF, 1, 0)),
        ("start_stream_1000", StartStream(2, 1000)),
        ("start_stream_out_of_range", StartStream(3, 0)),
        ("stop_stream", StopStream(4)),
        ("set_rate_250", SetRate(5, 250)),
        ("set_rate_max_u16", SetRate(6, 65535)),
        ("request_topology", RequestTopology(7)),
        ("zero_calibrate_all", ZeroCalibrate(8, 0xFFFFFFFF)),
        ("zero_calibrate_one", ZeroCalibrate(9, 0x00000302)),
        ("ping", Ping(10, 0x01020304)),
        ("ping_zero_token", Ping(0, 0)),
    ]


def build_valid() -> list[dict]:
    out = []
    for name, msg in vectors():
        payload = encode_message(msg)
        out.append(
            {
                "name": name,
                "direction": "device_to_host" if msg.TYPE < 0x80 else "host_to_device",
                "message": message_to_json(msg),
                "payload_hex": payload.hex(),
                "frame_hex": encode_frame(payload).hex(),
            }
        )
    return out


def _raw_frame(payload: bytes, crc: int | None = None) -> str:
    crc = crc32(payload) if crc is None else crc
    return (cobs_encode(payload + crc.to_bytes(4, "little")) + b"\x00").hex()


def build_invalid() -> list[dict]:
    """Frames a receiver must drop (and count): {"name", "frame_hex", "reason"}."""
    ping = encode_message(Ping(10, 0x01020304))
    good = encode_frame(ping)
    flipped = bytearray(good)
    flipped[3] ^= 0x10
    hello = encode_message(Hello(1, 0, 0, 1, 0, 0x12345678, 1000, 0, "TR-0001", "hub"))
    module = encode_message(ModuleInfo(1, 0, 0x100, 0, 0, 0xFF, (), ()))
    sample = encode_message(SampleMessage(1, 2, 3, 0, (1, 2, 3), (False,) * 3))
    return [
        {"name": "crc_mismatch", "frame_hex": _raw_frame(ping, crc32(ping) ^ 1), "reason": "crc"},
        {"name": "bit_flip", "frame_hex": bytes(flipped).hex(), "reason": "crc"},
        {"name": "cobs_code_past_end", "frame_hex": "0501020300", "reason": "cobs"},
        {"name": "decoded_too_short", "frame_hex": "0301020300", "reason": "length"},
        {
            "name": "oversize_run",
            "frame_hex": ("01" * 600) + "00",
            "reason": "oversize",
        },
        {
            "name": "unknown_type",
            "frame_hex": _raw_frame(b"\x7f\x01\x02"),
            "reason": "unknown_type",
        },
        {
            "name": "ping_body_too_long",
            "frame_hex": _raw_frame(ping + b"\x00"),
            "reason": "body_length",
        },
        {
            "name": "ping_body_too_short",
            "frame_hex": _raw_frame(ping[:-1]),
            "reason": "body_length",
        },
        {
            "name": "hello_string_too_long",
            "frame_hex": _raw_frame(hello[:13] + bytes([33]) + b"S" * 33 + b"\x00"),
            "reason": "limit",
        },
        {
            "name": "hello_bad_transport",
            "frame_hex": _raw_frame(hello[:12] + b"\x05" + hello[13:]),
            "reason": "enum",
        },
        {
            "name": "module_axis_count_5",
            "frame_hex": _raw_frame(
                module[:14] + b"\x05" + module[15:] + b"\x01\x0e\x00\x00\x01" * 5
            ),
            "reason": "limit",
        },
        {
            "name": "sample_channel_count_mismatch",
            "frame_hex": _raw_frame(sample[:15] + b"\x04" + sample[16:]),
            "reason": "body_length",
        },
        {
            "name": "sample_zero_channels",
            "frame_hex": _raw_frame(struct.pack("<BIQHBB", 0x10, 1, 2, 3, 0, 0)),
            "reason": "limit",
        },
    ]


def main() -> int:
    files = {
        HERE / "protocol.json": build_valid(),
        HERE / "invalid_frames.json": build_invalid(),
    }
    check = "--check" in sys.argv[1:]
    status = 0
    for path, data in files.items():
        text = json.dumps(data, indent=1, ensure_ascii=False) + "\n"
        if check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                print(f"{path} is out of date: run python {Path(__file__).name}")
                status = 1
        else:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path} ({len(data)} vectors)")
    return status


if __name__ == "__main__":
    sys.exit(main())
