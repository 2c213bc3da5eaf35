"""Message codec: round trips of every type, the shared test vectors, malformed bodies."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.errors import ProtocolError
from device.framing import FrameDecoder, decode_frame, encode_frame
from device.messages import (
    MESSAGE_CLASSES,
    Ack,
    Attached,
    AxisInfo,
    Button,
    Detached,
    Hello,
    HelloRequest,
    Log,
    MessageType,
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
    decode_message,
    decode_sample_batch,
    decode_sample_fields,
    decode_sample_payloads,
    decode_samples_of_layout,
    encode_message,
    message_from_json,
    message_to_json,
    message_type,
    message_types,
    sample_payload_size,
)
from tests.support.paths import VECTORS

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
u64 = st.integers(0, 2**64 - 1)
i16 = st.integers(-32768, 32767)
module_id = st.integers(1, 0xFFFFFFFE)


def text(max_bytes: int) -> st.SearchStrategy[str]:
    return st.text(max_size=max_bytes).filter(lambda s: len(s.encode()) <= max_bytes)


@st.composite
def axes(draw: st.DrawFn) -> AxisInfo:
    bits = draw(st.integers(10, 16))
    return AxisInfo(
        axis=draw(st.integers(0, 2)),
        resolution_bits=bits,
        zero_counts=draw(st.integers(0, (1 << bits) - 1)),
        polarity=draw(st.sampled_from([1, -1])),
    )


ports = st.builds(
    PortInfo, rotation_q14=st.tuples(i16, i16, i16, i16), offset_mm=st.tuples(i16, i16, i16)
)


@st.composite
def samples(draw: st.DrawFn) -> SampleMessage:
    c = draw(st.integers(1, 128))
    return SampleMessage(
        sequence=draw(u32),
        device_time_us=draw(u64),
        topology_generation=draw(u16),
        flags=draw(st.integers(0, 7)),
        counts=tuple(draw(st.lists(u16, min_size=c, max_size=c))),
        faults=tuple(draw(st.lists(st.booleans(), min_size=c, max_size=c))),
    )


host_types = st.sampled_from([int(t) for t in MessageType if t >= 0x80])

messages = st.one_of(
    st.builds(
        Hello,
        protocol_major=u8,
        protocol_minor=u8,
        firmware_major=u8,
        firmware_minor=u8,
        firmware_patch=u8,
        hub_id=u32,
        max_rate_hz=u16,
        transport=st.integers(0, 1),
        serial_number=text(32),
        device_name=text(32),
    ),
    st.builds(
        TopologyBegin,
        generation=u16,
        module_count=st.integers(1, 64),
        channel_count=st.integers(0, 128),
    ),
    st.builds(
        ModuleInfo,
        generation=u16,
        index=st.integers(0, 63),
        module_id=module_id,
        kind=st.integers(0, 7),
        parent_id=u32,
        parent_port=u8,
        axes=st.lists(axes(), max_size=4).map(tuple),
        ports=st.lists(ports, max_size=5).map(tuple),
    ),
    st.builds(TopologyEnd, generation=u16, module_count=st.integers(1, 64)),
    samples(),
    st.builds(
        Attached,
        generation=u16,
        module_id=module_id,
        parent_id=u32,
        parent_port=u8,
        subtree_size=st.integers(1, 64),
    ),
    st.builds(
        Detached,
        generation=u16,
        module_id=module_id,
        parent_id=u32,
        parent_port=u8,
        subtree_size=st.integers(1, 64),
    ),
    st.builds(Pong, token=u32, device_time_us=u64),
    st.builds(Ack, command_type=host_types, token=u16, status=st.integers(0, 4)),
    st.builds(Log, level=st.integers(0, 3), text=text(200)),
    st.builds(Button, button=u8, presses=u16, device_time_us=u64),
    st.builds(HelloRequest, token=u16, host_protocol_major=u8, host_protocol_minor=u8),
    st.builds(StartStream, token=u16, rate_hz=u16),
    st.builds(StopStream, token=u16),
    st.builds(SetRate, token=u16, rate_hz=u16),
    st.builds(RequestTopology, token=u16),
    st.builds(ZeroCalibrate, token=u16, module_id=u32),
    st.builds(Ping, token=u16, ping_token=u32),
)


@given(messages)
@settings(max_examples=600, deadline=None)
def test_round_trip_every_message_kind(msg) -> None:
    payload = encode_message(msg)
    assert 1 <= len(payload) <= 512
    assert payload[0] == msg.TYPE
    assert decode_message(payload) == msg
    assert message_from_json(json.loads(json.dumps(message_to_json(msg)))) == msg
    frame = encode_frame(payload)
    (decoded,) = FrameDecoder().feed(frame)
    assert decode_message(decoded) == msg


def test_strategies_cover_every_type() -> None:
    covered = {
        Hello, TopologyBegin, ModuleInfo, TopologyEnd, SampleMessage, Attached, Detached, Pong,
        Ack, Log, HelloRequest, StartStream, StopStream, SetRate, RequestTopology, ZeroCalibrate,
        Ping, Button,
    }  # fmt: skip
    assert covered == set(MESSAGE_CLASSES.values())


@given(samples())
def test_fast_sample_path_agrees(msg: SampleMessage) -> None:
    seq, t_us, gen, flags, counts, faults = decode_sample_fields(encode_message(msg))
    assert (seq, t_us, gen, flags) == (
        msg.sequence,
        msg.device_time_us,
        msg.topology_generation,
        msg.flags,
    )
    np.testing.assert_array_equal(counts, msg.counts)
    np.testing.assert_array_equal(faults, msg.faults)
    assert len(encode_message(msg)) == sample_payload_size(msg.channel_count)


def _vectors(name: str) -> list[dict]:
    return json.loads((VECTORS / name).read_text(encoding="utf-8"))


def test_codec_reproduces_protocol_vectors() -> None:
    vectors = _vectors("protocol.json")
    names = [v["name"] for v in vectors]
    assert len(names) == len(set(names))
    assert {v["message"]["type"] for v in vectors} == {t.name for t in MessageType}
    for v in vectors:
        msg = message_from_json(v["message"])
        payload = bytes.fromhex(v["payload_hex"])
        frame = bytes.fromhex(v["frame_hex"])
        assert encode_message(msg).hex() == v["payload_hex"], v["name"]
        assert encode_frame(payload).hex() == v["frame_hex"], v["name"]
        assert decode_frame(frame[:-1]) == payload, v["name"]
        assert decode_message(payload) == msg, v["name"]
        assert v["direction"] == ("device_to_host" if payload[0] < 0x80 else "host_to_device")


def test_vectors_by_hand() -> None:
    """A few vectors checked byte by byte against PROTOCOL.md, independent of the codec."""
    v = {e["name"]: e for e in _vectors("protocol.json")}
    hello = bytes.fromhex(v["hello_basic"]["payload_hex"])
    hand = (
        bytes([0x01, 1, 0, 0, 1, 0])
        + (0x12345678).to_bytes(4, "little")
        + (1000).to_bytes(2, "little")
        + bytes([0, 7])
        + b"TR-0001"
        + bytes([16])
        + b"Tangible Rig hub"
    )
    assert hello == hand
    sample = bytes.fromhex(v["sample_1_channel"]["payload_hex"])
    assert sample == bytes([0x10]) + bytes(12) + b"\x01\x00" + b"\x01\x00" + b"\x00\x20" + b"\x00"
    # COBS: the 128-channel frames cross a 254-byte block; the special one ends ff-block, 01, 00.
    tail = bytes.fromhex(v["sample_128_cobs_final_254_block"]["frame_hex"])
    assert tail[-2:] == b"\x01\x00" and tail[-257] == 0xFF
    assert len(bytes.fromhex(v["sample_128_channels_no_zeros"]["frame_hex"])) == 293 + 2 + 1


def test_vector_files_are_up_to_date() -> None:
    script = VECTORS / "make_vectors.py"
    result = subprocess.run(
        [sys.executable, str(script), "--check"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_invalid_frames_are_dropped() -> None:
    good = encode_frame(encode_message(Ping(token=1, ping_token=2)))
    for v in _vectors("invalid_frames.json"):
        d = FrameDecoder()
        payloads = d.feed(bytes.fromhex(v["frame_hex"]) + good)
        delivered = []
        for p in payloads:
            try:
                delivered.append(decode_message(p))
            except ProtocolError:
                pass
        assert delivered == [Ping(token=1, ping_token=2)], v["name"]


@pytest.mark.parametrize(
    "payload, words",
    [
        (b"", "empty"),
        (b"\x7f", "unknown message type 0x7F"),
        (bytes([0x86, 1, 0, 2, 0, 0]), "PING body of 5 bytes"),
        (bytes([0x86, 1, 0, 2, 0, 0, 0, 0]), "PING body of 7 bytes"),
        (bytes([0x21, 0x81, 1, 0, 9]), "ACK status 9"),
        (bytes([0x21, 0x10, 1, 0, 0]), "ACK for unknown command type"),
        (bytes([0x22, 7, 0]), "LOG level 7"),
        (bytes([0x22, 1, 201]) + b"x" * 201, "at most 200"),
        (bytes([0x22, 1, 5]) + b"abc", "ends inside the string"),
        (bytes([0x22, 1, 2]) + b"\xff\xfe", "UTF-8"),
        (bytes([0x02, 1, 0, 0, 0]), "module_count 0"),
        (bytes([0x02, 1, 0, 65, 0]), "module_count 65"),
        (bytes([0x02, 1, 0, 1, 129]), "channel_count 129"),
        (bytes([0x10]) + bytes(15) + b"\x00\x00", "channel_count 0"),
        (bytes([0x10]) + bytes(14) + b"\x02\x00" + bytes(4), "needs 21"),
    ],
)
def test_malformed_bodies_raise_protocol_error(payload: bytes, words: str) -> None:
    with pytest.raises(ProtocolError, match=words):
        decode_message(payload)


def _module(**changes) -> bytes:
    fields = dict(
        generation=1,
        index=0,
        module_id=0x100,
        kind=1,
        parent_id=0,
        parent_port=0xFF,
        axes=(AxisInfo(axis=1, resolution_bits=14, zero_counts=0, polarity=1),),
        ports=(PortInfo(rotation_q14=(0, 0, 0, 16384), offset_mm=(0, 1, 0)),),
    )
    fields.update(changes)
    return encode_message(ModuleInfo(**fields))


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda p: p[:16] + bytes([3]) + p[17:], "axis 3"),
        (lambda p: p[:17] + bytes([9]) + p[18:], "resolution_bits 9"),
        (lambda p: p[:20] + bytes([0]) + p[21:], "polarity 0"),
        (lambda p: p[:8] + bytes([8]) + p[9:], "kind 8"),
        (lambda p: p[:4] + bytes(4) + p[8:], "reserved"),
        (lambda p: p[:-1], "needs"),
        (lambda p: p[:14] + bytes([5]) + p[15:], "axis_count 5"),
        (lambda p: p[:15] + bytes([6]) + p[16:], "port_count 6"),
    ],
)
def test_malformed_module(mutate, words: str) -> None:
    with pytest.raises(ProtocolError, match=words):
        decode_message(mutate(_module()))


def test_hello_limits() -> None:
    good = encode_message(
        Hello(
            protocol_major=1,
            protocol_minor=0,
            firmware_major=0,
            firmware_minor=1,
            firmware_patch=0,
            hub_id=1,
            max_rate_hz=1000,
            transport=0,
            serial_number="S" * 32,
            device_name="N" * 32,
        )
    )
    assert decode_message(good).serial_number == "S" * 32
    with pytest.raises(ProtocolError, match="at most 32"):
        encode_message(
            Hello(
                protocol_major=1,
                protocol_minor=0,
                firmware_major=0,
                firmware_minor=1,
                firmware_patch=0,
                hub_id=1,
                max_rate_hz=1000,
                transport=0,
                serial_number="S" * 33,
                device_name="",
            )
        )
    with pytest.raises(ProtocolError, match="transport 2"):
        decode_message(good[:12] + b"\x02" + good[13:])
    with pytest.raises(ProtocolError, match="after device_name"):
        decode_message(good + b"\x00")


def test_encode_rejects_out_of_range_fields() -> None:
    with pytest.raises(ProtocolError):
        encode_message(Ping(token=70000, ping_token=1))
    with pytest.raises(ProtocolError, match="1..128"):
        encode_message(
            SampleMessage(
                sequence=0,
                device_time_us=0,
                topology_generation=0,
                flags=0,
                counts=tuple(range(129)),
            )
        )


@given(st.binary(min_size=0, max_size=600))
@settings(max_examples=500, deadline=None)
def test_decode_random_payloads_raises_only_protocol_error(payload: bytes) -> None:
    try:
        msg = decode_message(payload)
    except ProtocolError:
        return
    assert decode_message(encode_message(msg)) == msg  # a valid message, stable re-encoding
    assert encode_message(msg)[:1] == payload[:1]


@given(messages, st.data())
@settings(max_examples=300, deadline=None)
def test_mutated_bodies_decode_consistently(msg, data) -> None:
    """Truncating or extending a valid body is always detected (fixed layouts)."""
    payload = encode_message(msg)
    cut = data.draw(st.integers(1, len(payload) - 1)) if len(payload) > 1 else None
    if cut is not None:
        with pytest.raises(ProtocolError):
            decode_message(payload[:cut])
    with pytest.raises(ProtocolError):
        decode_message(payload + data.draw(st.binary(min_size=1, max_size=8)))


# ---------------------------------------------------------------------------------------------
# The two SAMPLE decoders: one scalar (the driver's reader), one batch (takes, catching up).


def _scalar(payload: bytes) -> tuple | str:
    """decode_sample_fields as comparable values, or "error" when it refuses the payload."""
    try:
        seq, t_us, gen, flags, counts, faults = decode_sample_fields(payload)
    except ProtocolError:
        return "error"
    return (seq, t_us, gen, flags, counts.tolist(), faults.tolist())


def _rows(arrays, i: int) -> tuple:
    return (
        int(arrays.sequence[i]),
        int(arrays.device_time_us[i]),
        int(arrays.topology_generation[i]),
        int(arrays.flags[i]),
        arrays.counts[i].tolist(),
        arrays.faults[i].tolist(),
    )


@st.composite
def sample_batches(draw: st.DrawFn) -> list[bytes]:
    """Random SAMPLE payloads of one channel count, now and then one byte corrupted (the
    channel count, the type byte, or any other byte), as a hostile device might send them."""
    c = draw(st.integers(1, 128))
    n = draw(st.integers(1, 12))
    out = []
    for _ in range(n):
        msg = SampleMessage(
            sequence=draw(u32),
            device_time_us=draw(u64),
            topology_generation=draw(st.integers(0, 3)),
            flags=draw(u8),
            counts=tuple(draw(st.lists(u16, min_size=c, max_size=c))),
            faults=tuple(draw(st.lists(st.booleans(), min_size=c, max_size=c))),
        )
        payload = bytearray(encode_message(msg))
        if draw(st.integers(0, 9)) == 0:
            at = draw(st.sampled_from([0, 15, draw(st.integers(0, len(payload) - 1))]))
            payload[at] = draw(u8)
        out.append(bytes(payload))
    return out


@pytest.mark.slow
@given(sample_batches())
@settings(max_examples=100, deadline=None)
def test_batch_and_scalar_sample_decoders_agree(payloads: list[bytes]) -> None:
    """On random frames: decode_sample_rows takes a batch exactly when the scalar decoder takes
    every payload of it, and then gives the same fields; decode_samples_of_layout keeps exactly
    the payloads the scalar decoder takes whose layout fits, and decode_sample_batch (from a
    framed stream) agrees with it."""
    scalar = [_scalar(p) for p in payloads]
    if "error" in scalar:
        with pytest.raises(ProtocolError):
            decode_sample_payloads(payloads)
    else:
        arrays = decode_sample_payloads(payloads)
        assert [_rows(arrays, i) for i in range(len(arrays))] == scalar
        assert arrays.index.tolist() == list(range(len(payloads)))
    c = (len(payloads[0]) - 17) * 8 // 17  # the channel count the length of payload 0 means
    generation = 1
    fits = [
        i for i, v in enumerate(scalar) if v != "error" and len(v[4]) == c and v[2] == generation
    ]
    kept = decode_samples_of_layout(payloads, c, generation)
    assert kept.index.tolist() == fits
    assert [_rows(kept, i) for i in range(len(kept))] == [scalar[i] for i in fits]
    if 1 <= c <= 128:
        stream = b"".join(encode_frame(p) for p in payloads)
        batch = decode_sample_batch(FrameDecoder().feed_batch(stream), c)
        taken = [i for i, v in enumerate(scalar) if v != "error" and len(v[4]) == c]
        assert batch.index.tolist() == taken
        assert [_rows(batch, i) for i in range(len(batch))] == [scalar[i] for i in taken]


def test_message_types_is_message_type_of_each() -> None:
    payloads = [encode_message(Ping(token=1, ping_token=2)), b"", b"\x10\x00", b"\xff"]
    assert message_types(payloads).tolist() == [message_type(p) for p in payloads]
    assert message_types([]).tolist() == []


@pytest.mark.parametrize(
    "cls",
    [Hello, TopologyBegin, ModuleInfo, AxisInfo, PortInfo, SampleMessage, Ack, Ping],
)
def test_messages_are_keyword_only(cls: type) -> None:
    with pytest.raises(TypeError, match="positional"):
        cls(1, 2)
