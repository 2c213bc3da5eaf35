"""Generate tests/vectors/protocol.json, invalid_frames.json and constants.json from the host
codec and tables (device.messages, device.discovery).

    python tests/vectors/make_vectors.py           write the files
    python tests/vectors/make_vectors.py --check   exit 1 if a file differs from the code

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

from device.discovery import HID_USAGE, HID_USAGE_PAGE, USB_PRODUCT_ID, USB_VENDOR_ID  # noqa: E402
from device.framing import cobs_encode, crc32, encode_frame  # noqa: E402
from device.messages import (  # noqa: E402
    AXIS_NAMES,
    KIND_LAYOUT,
    Ack,
    Attached,
    AxisInfo,
    Button,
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
        PortInfo(rotation_q14=q, offset_mm=o)
        for q, o in [
            (IDENTITY, (0, 40, 0)),
            ((0, 0, 16384, 0), (0, -40, 0)),
            ((0, 0, 11585, 11585), (60, 0, 0)),
            ((0, 0, -11585, 11585), (-60, 0, 0)),
            ((-16384, 0, 0, 0), (0, 0, -32768)),
        ]
    )
    tut_axes = (
        AxisInfo(axis=1, resolution_bits=14, zero_counts=8192, polarity=1),
        AxisInfo(axis=0, resolution_bits=14, zero_counts=0, polarity=-1),
        AxisInfo(axis=2, resolution_bits=14, zero_counts=16383, polarity=1),
        AxisInfo(axis=1, resolution_bits=14, zero_counts=100, polarity=-1),
    )
    counts48 = tuple((i * 341 + 7) % 16384 for i in range(48))
    faults48 = tuple(i in (0, 7, 8, 47) for i in range(48))
    return [
        # --- device -> host
        (
            "hello_basic",
            Hello(
                protocol_major=1,
                protocol_minor=0,
                firmware_major=0,
                firmware_minor=1,
                firmware_patch=0,
                hub_id=0x12345678,
                max_rate_hz=1000,
                transport=0,
                serial_number="TR-0001",
                device_name="Tangible Rig hub",
            ),
        ),
        (
            "hello_hid_empty_strings",
            Hello(
                protocol_major=1,
                protocol_minor=0,
                firmware_major=2,
                firmware_minor=3,
                firmware_patch=4,
                hub_id=0xFFFFFFFE,
                max_rate_hz=453,
                transport=1,
                serial_number="",
                device_name="",
            ),
        ),
        (
            "hello_max_strings",
            Hello(
                protocol_major=1,
                protocol_minor=0,
                firmware_major=255,
                firmware_minor=255,
                firmware_patch=255,
                hub_id=1,
                max_rate_hz=65535,
                transport=0,
                serial_number="S" * 32,
                device_name="N" * 32,
            ),
        ),
        (
            "hello_utf8",
            Hello(
                protocol_major=1,
                protocol_minor=0,
                firmware_major=0,
                firmware_minor=1,
                firmware_patch=0,
                hub_id=0xA5A5A5A5,
                max_rate_hz=1000,
                transport=0,
                serial_number="ÄÖÜ-0007",
                device_name="Rig ñ 日本",
            ),
        ),
        (
            "hello_future_major",
            Hello(
                protocol_major=2,
                protocol_minor=3,
                firmware_major=1,
                firmware_minor=0,
                firmware_patch=0,
                hub_id=0x00000001,
                max_rate_hz=1000,
                transport=0,
                serial_number="TR-0002",
                device_name="next",
            ),
        ),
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
            ModuleInfo(
                generation=1,
                index=0,
                module_id=0x00000100,
                kind=0,
                parent_id=0,
                parent_port=0xFF,
                axes=(),
                ports=hub_ports,
            ),
        ),
        (
            "module_twist",
            ModuleInfo(
                generation=1,
                index=1,
                module_id=0x00000201,
                kind=1,
                parent_id=0x100,
                parent_port=0,
                axes=(AxisInfo(axis=1, resolution_bits=14, zero_counts=1234, polarity=1),),
                ports=hub_ports[:1],
            ),
        ),
        (
            "module_bend_z_12bit_negative_polarity",
            ModuleInfo(
                generation=7,
                index=2,
                module_id=0x0A0B0C0D,
                kind=2,
                parent_id=0x201,
                parent_port=0,
                axes=(AxisInfo(axis=2, resolution_bits=12, zero_counts=4095, polarity=-1),),
                ports=hub_ports[:1],
            ),
        ),
        (
            "module_twist_bend_twist",
            ModuleInfo(
                generation=1,
                index=3,
                module_id=0x00000302,
                kind=3,
                parent_id=0x0A0B0C0D,
                parent_port=0,
                axes=(
                    AxisInfo(axis=1, resolution_bits=14, zero_counts=0, polarity=1),
                    AxisInfo(axis=0, resolution_bits=16, zero_counts=65535, polarity=-1),
                    AxisInfo(axis=1, resolution_bits=10, zero_counts=512, polarity=1),
                ),
                ports=(PortInfo(rotation_q14=IDENTITY, offset_mm=(0, 55, 0)),),
            ),
        ),
        (
            "module_twist_universal_twist",
            ModuleInfo(
                generation=0xFFFF,
                index=63,
                module_id=0xFFFFFFFE,
                kind=4,
                parent_id=0x302,
                parent_port=0,
                axes=tut_axes,
                ports=(PortInfo(rotation_q14=IDENTITY, offset_mm=(0, 80, 0)),),
            ),
        ),
        (
            "module_splitter_5_ports",
            ModuleInfo(
                generation=1,
                index=4,
                module_id=0x00000500,
                kind=5,
                parent_id=0x302,
                parent_port=0,
                axes=(),
                ports=hub_ports,
            ),
        ),
        (
            "module_terminal",
            ModuleInfo(
                generation=1,
                index=5,
                module_id=0x00000600,
                kind=6,
                parent_id=0x500,
                parent_port=4,
                axes=(),
                ports=(),
            ),
        ),
        (
            "module_extension",
            ModuleInfo(
                generation=1,
                index=6,
                module_id=0x00000700,
                kind=7,
                parent_id=0x500,
                parent_port=1,
                axes=(),
                ports=(PortInfo(rotation_q14=IDENTITY, offset_mm=(0, 100, 0)),),
            ),
        ),
        (
            "sample_1_channel",
            SampleMessage(
                sequence=0,
                device_time_us=0,
                topology_generation=1,
                flags=0,
                counts=(8192,),
                faults=(False,),
            ),
        ),
        (
            "sample_31_channels",
            SampleMessage(
                sequence=1000,
                device_time_us=1_000_000,
                topology_generation=1,
                flags=0,
                counts=tuple(8192 + 100 * i for i in range(31)),
                faults=(False,) * 31,
            ),
        ),
        (
            "sample_48_channels_faults",
            SampleMessage(
                sequence=0x12345678,
                device_time_us=0x0000_0123_4567_89AB,
                topology_generation=42,
                flags=0x01,
                counts=counts48,
                faults=faults48,
            ),
        ),
        (
            "sample_zero_bytes",
            SampleMessage(
                sequence=0,
                device_time_us=0,
                topology_generation=0,
                flags=0,
                counts=(0,) * 16,
                faults=(False,) * 16,
            ),
        ),
        (
            "sample_flags_all_and_wrap",
            SampleMessage(
                sequence=0xFFFFFFFF,
                device_time_us=0xFFFFFFFFFFFFFFFF,
                topology_generation=0xFFFF,
                flags=0x07,
                counts=(0xFFFF, 0, 0x00FF, 0xFF00, 1),
                faults=(True,) * 5,
            ),
        ),
        (
            "sample_128_channels",
            SampleMessage(
                sequence=77,
                device_time_us=123_456_789,
                topology_generation=3,
                flags=0x02,
                counts=tuple((i * 613 + 1) % 16384 for i in range(128)),
                faults=tuple(i % 3 == 0 for i in range(128)),
            ),
        ),
        (
            "sample_128_channels_no_zeros",
            SampleMessage(
                sequence=0x01010101,
                device_time_us=0x0101010101010101,
                topology_generation=0x0101,
                flags=0x01,
                counts=tuple(0x0101 + (i % 200) * 0x0101 % 0xFE00 or 0x0202 for i in range(128)),
                faults=(True,) * 128,
            ),
        ),
        ("sample_128_cobs_final_254_block", _sample_254_tail()),
        (
            "attached",
            Attached(
                generation=2,
                module_id=0x00000800,
                parent_id=0x00000500,
                parent_port=3,
                subtree_size=4,
            ),
        ),
        (
            "attached_wrapping_generation",
            Attached(
                generation=0,
                module_id=0xFFFFFFFE,
                parent_id=0x00000100,
                parent_port=4,
                subtree_size=64,
            ),
        ),
        (
            "detached",
            Detached(
                generation=3,
                module_id=0x00000800,
                parent_id=0x00000500,
                parent_port=3,
                subtree_size=4,
            ),
        ),
        ("pong", Pong(token=0xDEADBEEF, device_time_us=1_234_567_890_123)),
        ("pong_zero", Pong(token=0, device_time_us=0)),
        ("ack_ok_start_stream", Ack(command_type=0x81, token=0x0001, status=0)),
        ("ack_bad_argument_set_rate", Ack(command_type=0x83, token=0xFFFF, status=1)),
        ("ack_unknown_module", Ack(command_type=0x85, token=0x1234, status=2)),
        ("ack_unsupported", Ack(command_type=0x82, token=7, status=3)),
        ("ack_busy", Ack(command_type=0x84, token=8, status=4)),
        ("ack_hello_request", Ack(command_type=0x80, token=9, status=0)),
        ("ack_ping", Ack(command_type=0x86, token=10, status=0)),
        ("log_debug_empty", Log(level=0, text="")),
        ("log_info", Log(level=1, text="bus scan: 17 modules")),
        ("log_warning_utf8", Log(level=2, text="magnet weak: module 0x0302 axis 1 — 12 %")),
        ("log_error_max_text", Log(level=3, text=("E" * 199) + "!")),
        # BUTTON (protocol 1.1): the hub's capture button
        ("button_capture", Button(button=0, presses=1, device_time_us=2_500_000)),
        ("button_presses_wrap", Button(button=0, presses=0xFFFF, device_time_us=1_234_567_890_123)),
        ("button_other_zero_time", Button(button=3, presses=0, device_time_us=0)),
        # --- host -> device
        ("hello_request", HelloRequest(token=1, host_protocol_major=1, host_protocol_minor=0)),
        (
            "hello_request_token_max",
            HelloRequest(token=0xFFFF, host_protocol_major=1, host_protocol_minor=0),
        ),
        ("start_stream_1000", StartStream(token=2, rate_hz=1000)),
        ("start_stream_out_of_range", StartStream(token=3, rate_hz=0)),
        ("stop_stream", StopStream(token=4)),
        ("set_rate_250", SetRate(token=5, rate_hz=250)),
        ("set_rate_max_u16", SetRate(token=6, rate_hz=65535)),
        ("request_topology", RequestTopology(token=7)),
        ("zero_calibrate_all", ZeroCalibrate(token=8, module_id=0xFFFFFFFF)),
        ("zero_calibrate_one", ZeroCalibrate(token=9, module_id=0x00000302)),
        ("ping", Ping(token=10, ping_token=0x01020304)),
        ("ping_zero_token", Ping(token=0, ping_token=0)),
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
    ping = encode_message(Ping(token=10, ping_token=0x01020304))
    good = encode_frame(ping)
    flipped = bytearray(good)
    flipped[3] ^= 0x10
    hello = encode_message(
        Hello(
            protocol_major=1,
            protocol_minor=0,
            firmware_major=0,
            firmware_minor=1,
            firmware_patch=0,
            hub_id=0x12345678,
            max_rate_hz=1000,
            transport=0,
            serial_number="TR-0001",
            device_name="hub",
        )
    )
    module = encode_message(
        ModuleInfo(
            generation=1,
            index=0,
            module_id=0x100,
            kind=0,
            parent_id=0,
            parent_port=0xFF,
            axes=(),
            ports=(),
        )
    )
    sample = encode_message(
        SampleMessage(
            sequence=1,
            device_time_us=2,
            topology_generation=3,
            flags=0,
            counts=(1, 2, 3),
            faults=(False,) * 3,
        )
    )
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


def build_constants() -> dict:
    """The facts every copy (host, firmware, simulator, udev rule, READMEs) must agree on: the
    hub's USB IDs and the module-kind table of PROTOCOL.md section 5."""
    return {
        "usb": {
            "vendor_id": USB_VENDOR_ID,
            "product_id": USB_PRODUCT_ID,
            "hid_usage_page": HID_USAGE_PAGE,
            "hid_usage": HID_USAGE,
        },
        "module_kinds": [
            {
                "kind": int(kind),
                "name": kind.name,
                "axes": [AXIS_NAMES[a] for a in layout.axes],
                "ports": list(layout.ports),
            }
            for kind, layout in sorted(KIND_LAYOUT.items())
        ],
    }


def main() -> int:
    files = {
        HERE / "protocol.json": build_valid(),
        HERE / "invalid_frames.json": build_invalid(),
        HERE / "constants.json": build_constants(),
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
            print(f"wrote {path}")
    return status


if __name__ == "__main__":
    sys.exit(main())
