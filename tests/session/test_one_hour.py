"""A one-hour take at 1 kHz (written fast with the block writer): seeking goes through the chunk
index and reads at most a couple of chunks (timings are in bench/bench_session.py)."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from device.framing import FrameDecoder, encode_frame
from device.messages import (
    HelloRequest,
    RequestTopology,
    StartStream,
    decode_message,
    encode_message,
)
from device.recording import ReplayTransport, SessionWriter, Take
from tests.support.synth import hello_payload, ramp_sample_block, topology_payloads

T0 = 100_000_000_000
HOUR = 3_600_000  # samples at 1 kHz
HALF = HOUR // 2


@pytest.fixture(scope="module")
def hour_take(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hour") / "hour.mcap"
    writer = SessionWriter(path, chunk_size=64 * 1024)
    writer.add_frame(hello_payload(), T0 - 2_000_000)
    for p in topology_payloads(1, 3):
        writer.add_frame(p, T0 - 1_000_000)
    step = 400_000
    for first in range(0, HOUR, step):
        if first == 1_600_000:  # a topology change half-way (generation 2, at 1800 s)
            n = HALF - first
            times = T0 + (first + np.arange(n, dtype=np.int64)) * 1_000_000
            writer.add_frame_block(ramp_sample_block(first, n, 1), times)
            for p in topology_payloads(2, 3):
                writer.add_frame(p, T0 + HALF * 1_000_000 - 500_000)
            first, n = HALF, first + step - HALF
        else:
            n = step
        generation = 1 if first < HALF else 2
        times = T0 + (first + np.arange(n, dtype=np.int64)) * 1_000_000
        writer.add_frame_block(ramp_sample_block(first, n, generation), times)
    writer.close()
    return path


def test_hour_take_is_indexed(hour_take):
    with Take.open(hour_take) as take:
        assert take.recovery.complete
        assert take.duration_s == pytest.approx(3599.999)
        assert len(take.chunks) > 1000
        assert [t.generation for t in take.topologies] == [1, 2]
        assert take.chunks_read <= 2  # opening reads the summary, not the data


def test_seek_anywhere_reads_at_most_two_chunks(hour_take):
    rng = random.Random(5)
    with Take.open(hour_take) as take:
        for _ in range(50):
            t_s = rng.uniform(0, take.duration_s)
            target = take.start_ns + int(t_s * 1e9)
            take.chunks_read = 0
            t, payload = next(take.iter_frames(target))
            assert take.chunks_read <= 2
            assert target <= t < target + 1_000_000
            assert decode_message(payload).sequence == (t - T0) // 1_000_000


def _handshake(transport: ReplayTransport) -> FrameDecoder:
    transport.open()
    for msg in (
        HelloRequest(token=1),
        RequestTopology(token=2),
        StartStream(token=3, rate_hz=1000),
    ):
        transport.write(encode_frame(encode_message(msg)))
    return FrameDecoder()


def _read_messages(transport: ReplayTransport, decoder: FrameDecoder, count: int) -> list:
    out: list = []
    while len(out) < count:
        data = transport.read(4096, 1.0)
        assert data, "the replay stopped sending"
        out += [decode_message(p) for p in decoder.feed(data)]
    return out


def test_replay_seek_emits_the_topology_in_force_then_frames_from_there(hour_take):
    transport = ReplayTransport(hour_take)
    decoder = _handshake(transport)
    transport.pause()
    handshake = _read_messages(transport, decoder, 1 + 2 + 5 + 2)
    assert type(handshake[0]).__name__ == "Hello"
    rng = random.Random(9)
    for _ in range(10):
        t_s = rng.uniform(0, transport.duration_s - 1)
        transport.take.chunks_read = 0
        transport.seek(t_s)
        assert transport.take.chunks_read <= 2
        assert transport.position_s == pytest.approx(t_s, abs=1e-6)
        transport.step(3)
        messages = _read_messages(transport, decoder, 5 + 3)
        names = [type(m).__name__ for m in messages]
        assert names[:5] == ["TopologyBegin", "ModuleInfo", "ModuleInfo", "ModuleInfo",
                             "ModuleInfo"]  # fmt: skip
        samples = [m for m in messages if type(m).__name__ == "SampleMessage"]
        expected_generation = 1 if t_s * 1000 < HALF - 1 else 2
        assert messages[0].generation == expected_generation
        first = samples[0].sequence
        assert first == int(np.ceil(t_s * 1000 - 1e-6))
        assert [s.sequence for s in samples] == [first, first + 1, first + 2]
    transport.close()
    transport.take.close()
