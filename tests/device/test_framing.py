"""Framing (COBS, CRC, limits) and the frame decoder's robustness on garbage."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.framing import (
    MAX_ENCODED,
    FrameDecoder,
    cobs_decode,
    cobs_encode,
    crc32,
    decode_frame,
    encode_frame,
)


def reference_cobs_encode(data: bytes) -> bytes:
    """Cheshire and Baker's StuffData, byte by byte (the paper's reference algorithm)."""
    out = bytearray([0])
    code_at, code = 0, 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at, code = len(out), 1
                out.append(0)
    out[code_at] = code
    return bytes(out)


def test_crc32_check_value() -> None:
    assert crc32(b"123456789") == 0xCBF43926
    assert crc32(b"") == 0


@pytest.mark.parametrize(
    "data, encoded",
    [
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255)) + b"\x01"),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_known_encodings(data: bytes, encoded: bytes) -> None:
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data


def test_cobs_accepts_final_ff_block_without_trailing_code() -> None:
    data = bytes(range(1, 255))
    assert cobs_decode(b"\xff" + data) == data


@given(st.binary(max_size=1200))
def test_cobs_matches_reference_and_round_trips(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert encoded == reference_cobs_encode(data)
    assert b"\x00" not in encoded
    assert cobs_decode(encoded) == data
    assert len(encoded) <= len(data) + 1 + len(data) // 254


@given(st.binary(min_size=1, max_size=512))
def test_frame_round_trip(payload: bytes) -> None:
    frame = encode_frame(payload)
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    assert len(frame) - 1 <= MAX_ENCODED
    assert decode_frame(frame[:-1]) == payload
    decoder = FrameDecoder()
    assert decoder.feed(frame) == [payload]


def test_encode_frame_limits() -> None:
    with pytest.raises(ValueError):
        encode_frame(b"")
    with pytest.raises(ValueError):
        encode_frame(bytes(513))
    assert len(encode_frame(b"\x01" * 512)) - 1 == 519  # the worst case fits the limit


def test_decoder_counts_each_kind_of_bad_frame() -> None:
    d = FrameDecoder()
    good = encode_frame(b"\x86hello")
    bad_crc = bytearray(good)
    bad_crc[2] ^= 0x01
    out = d.feed(bytes(bad_crc) + b"\x05\x01\x02\x00" + b"\x03\x01\x02\x00" + good)
    assert out == [b"\x86hello"]
    assert (d.crc_errors, d.malformed, d.oversize) == (1, 2, 0)
    d.feed(b"\x01" * 600 + b"\x00" + good)
    assert d.oversize == 1
    assert d.frames == 2


def test_oversize_run_across_feeds_is_dropped_once() -> None:
    d = FrameDecoder()
    out = []
    for _ in range(10):
        out += d.feed(b"\x02" * 200)  # 2000 bytes without a delimiter
    assert d.oversize == 1
    out += d.feed(b"\x00" + encode_frame(b"\x82\x01\x00"))
    assert out == [b"\x82\x01\x00"]
    assert d.bytes_discarded == 2000
    assert len(d._partial) == 0


def test_empty_frames_are_ignored_silently() -> None:
    d = FrameDecoder()
    assert d.feed(b"\x00\x00\x00" + encode_frame(b"\x84\x07\x00") + b"\x00") == [b"\x84\x07\x00"]
    assert (d.crc_errors, d.malformed, d.oversize, d.bytes_discarded) == (0, 0, 0, 0)


@given(
    st.lists(
        st.one_of(
            st.tuples(st.just("good"), st.binary(min_size=1, max_size=300)),
            st.tuples(st.just("garbage"), st.binary(max_size=700)),
            st.tuples(st.just("truncated"), st.binary(min_size=1, max_size=300)),
            st.tuples(st.just("flipped"), st.binary(min_size=1, max_size=300)),
        ),
        max_size=25,
    ),
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=1, max_value=97),
)
@settings(max_examples=300, deadline=None)
def test_fuzzed_stream_never_raises_and_recovers(parts, seed: int, chunk: int) -> None:
    """Garbage, truncated and bit-flipped frames between good ones: no exception, no corrupted
    payload, and every good frame that follows a delimiter is delivered."""
    rng = random.Random(seed)
    stream = bytearray()
    expected: list[bytes] = []
    for kind, data in parts:
        if kind == "good":
            # A lone 0x00 first: whatever came before ends at it (PROTOCOL.md section 1).
            stream += b"\x00" + encode_frame(data)
            expected.append(data)
        elif kind == "garbage":
            stream += data
        elif kind == "truncated":
            frame = encode_frame(data)
            stream += frame[: rng.randrange(1, len(frame) - 1)]  # last code/data byte lost
        else:
            frame = bytearray(encode_frame(data))
            i = rng.randrange(len(frame) - 1)
            frame[i] ^= 1 << rng.randrange(8)
            if frame[i] == 0:
                frame[i] = 0x5A
            stream += frame
    d = FrameDecoder()
    got: list[bytes] = []
    for i in range(0, len(stream), chunk):
        got += d.feed(bytes(stream[i : i + chunk]))
    # Exactly the good frames, in order: a corrupted frame would need to pass the CRC
    # (probability 2^-32 per frame), and every good frame is recovered after its delimiter.
    got += d.feed(b"\x00")  # end the last partial frame
    assert got == expected
    if any(kind in ("truncated", "flipped") for kind, _ in parts):
        assert d.crc_errors + d.malformed + d.oversize >= 1


@given(
    st.lists(
        st.one_of(
            st.binary(min_size=1, max_size=512).map(encode_frame),
            st.binary(max_size=800),
            st.binary(min_size=1, max_size=300).map(lambda p: encode_frame(p)[: len(p) // 2 + 1]),
            st.just(b"\x00"),
            st.just(b"\x01" * 300 + b"\x00"),
        ),
        max_size=40,
    ),
    st.integers(0, 3),
)
@settings(max_examples=300, deadline=None)
def test_vectorised_path_matches_scalar_path(parts: list[bytes], skip_first: int) -> None:
    """Differential test: the numpy path and the per-frame loop deliver the same payloads
    and count the same errors on any stream (also across an oversize run between feeds)."""
    parts = [p for p in parts if p]
    stream = b"".join(parts)
    prefix = b"\x07" * (600 * skip_first)  # maybe start inside an oversize run
    scalar, vector = FrameDecoder(), FrameDecoder()
    a = scalar._feed_scalar(prefix) if prefix else []
    b = vector._feed_vectorised(prefix).payloads() if prefix else []
    a += scalar._feed_scalar(scalar._partial + stream)
    vector_data = vector._partial + stream
    b += vector._feed_vectorised(vector_data).payloads()
    assert a == b
    for name in ("frames", "crc_errors", "malformed", "oversize", "bytes_discarded"):
        assert getattr(scalar, name) == getattr(vector, name), name
    assert scalar._partial == vector._partial and scalar._skipping == vector._skipping


def test_feed_batch_decodes_samples_in_bulk() -> None:
    import numpy as np

    from device.messages import SampleMessage, decode_sample_batch, encode_message

    rng = np.random.default_rng(5)
    msgs = [
        SampleMessage(
            sequence=i,
            device_time_us=1000 * i,
            topology_generation=3,
            flags=i % 8,
            counts=tuple(int(x) for x in rng.integers(0, 16384, 48)),
            faults=tuple(bool(x) for x in rng.random(48) < 0.1),
        )
        for i in range(300)
    ]
    stream = b"".join(encode_frame(encode_message(m)) for m in msgs)
    stream = stream[:500] + encode_frame(b"\x22\x01\x02hi") + stream[500:]  # a LOG inside
    batch = FrameDecoder().feed_batch(stream)
    assert len(batch) == 301
    arrays = decode_sample_batch(batch, 48)
    assert len(arrays) == 300
    assert arrays.sequence.tolist() == list(range(300))
    assert arrays.counts.shape == (300, 48)
    assert arrays.counts.tolist() == [list(m.counts) for m in msgs]
    assert arrays.faults.tolist() == [list(m.faults) for m in msgs]
    assert arrays.flags.tolist() == [m.flags for m in msgs]
    assert arrays.device_time_us.tolist() == [m.device_time_us for m in msgs]
