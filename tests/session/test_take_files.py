"""Session files: write, read, seek through the index, recover damaged files, reject foreign ones."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from device.messages import decode_message
from device.recording import (
    FRAMES_TOPIC,
    SessionError,
    SessionWriter,
    Take,
    decode_sample_payloads,
)
from tests.support.synth import T0, hello_payload, sample_payload, topology_payloads, write_take


@pytest.fixture(scope="module")
def take_path(tmp_path_factory) -> tuple[Path, list[tuple[int, bytes]]]:
    path = tmp_path_factory.mktemp("take") / "take.mcap"
    return path, write_take(path)


def test_roundtrip_keeps_every_frame_exactly(take_path):
    path, frames = take_path
    with Take.open(path) as take:
        assert take.recovery.complete
        assert list(take.iter_frames()) == frames
        assert take.hello_frame == hello_payload()
        assert [t.generation for t in take.topologies] == [1, 2]
        assert take.topologies[1].frames == tuple(topology_payloads(2, 4))
        assert take.metadata["filters"] == {"beta": 1}
        assert take.metadata["recording"]["format_version"] == "1"
        assert [(m.label, m.host_time_ns) for m in take.markers()] == [("jump", T0 + 1_500_000_000)]
        assert take.start_ns == T0 + 1_000_000  # the first SAMPLE
        assert take.duration_s == pytest.approx(2.999)


def test_other_mcap_readers_open_the_file(take_path):
    from mcap.reader import make_reader

    path, frames = take_path
    with open(path, "rb") as f:
        reader = make_reader(f)
        got = [(m.log_time, m.data) for _, ch, m in reader.iter_messages(topics=[FRAMES_TOPIC])]
        assert got == frames
        names = {a.name for a in reader.iter_attachments()}
        assert "hello.json" in names and any(n.startswith("topology/") for n in names)


def test_batch_sample_decode_matches_the_codec(take_path):
    path, frames = take_path
    samples = [(t, p) for t, p in frames if p[0] == 0x10 and len(p) == len(sample_payload(0))]
    arrays = decode_sample_payloads([p for _, p in samples], np.array([t for t, _ in samples]))
    for i, (_, p) in enumerate(samples):
        m = decode_message(p)
        assert m.sequence == arrays.sequence[i]
        assert m.device_time_us == arrays.device_time_us[i]
        assert m.topology_generation == arrays.topology_generation[i]
        assert m.flags == arrays.flags[i]
        assert m.counts == tuple(int(c) for c in arrays.counts[i])
        assert m.faults == tuple(bool(b) for b in arrays.faults[i])
    assert arrays.faults.any()


def test_seek_reads_only_the_chunks_it_needs(take_path):
    path, frames = take_path
    with Take.open(path) as take:
        assert len(take.chunks) > 20
        take.chunks_read = 0
        target = T0 + 2_000_000_000
        got = [f for _, f in zip(range(5), take.iter_frames(target), strict=False)]
        assert got == [(t, p) for t, p in frames if t >= target][:5]
        assert take.chunks_read <= 2
        assert take.topology_at(target).generation == 2
        assert take.topology_at(T0 + 100_000_000).generation == 1


@pytest.mark.parametrize("fraction", [0.13, 0.31, 0.5, 0.77, 0.93])
def test_cut_file_recovers_a_prefix(take_path, tmp_path, fraction):
    path, frames = take_path
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with Take.open(cut) as take:
        assert take.recovery.recovered
        assert take.recovery.recovered_bytes <= int(len(data) * fraction)
        assert take.recovery.reason
        got = list(take.iter_frames())
        assert got == frames[: len(got)]
        assert len(got) > 0
        assert take.hello_frame == hello_payload()


def test_file_cut_mid_chunk_loses_only_that_chunk(take_path, tmp_path):
    path, frames = take_path
    with Take.open(path) as take:
        chunk = take.chunks[len(take.chunks) // 2]
        before = sum(1 for _ in take.iter_frames(None, chunk.start_ns))
    cut = tmp_path / "mid.mcap"
    cut.write_bytes(path.read_bytes()[: chunk.offset + chunk.length // 2])
    with Take.open(cut) as take:
        assert take.recovery.recovered
        assert "cut inside a record" in take.recovery.reason
        got = list(take.iter_frames())
        assert got == frames[: len(got)]
        assert len(got) >= before - 1  # every earlier chunk is intact


def _damage_chunk(path, index: int):
    """The take's bytes with one byte inside chunk `index`'s data flipped, and that chunk."""
    data = bytearray(path.read_bytes())
    with Take.open(path) as take:
        chunk = take.chunks[index]
    data[chunk.offset + chunk.length - 20] ^= 0xFF
    return data, chunk


def test_corrupted_chunk_stops_the_scan_there(take_path, tmp_path):
    path, frames = take_path
    data, chunk = _damage_chunk(path, 10)
    # ... and drop the summary (as after a crash).
    with Take.open(path) as take:
        summary_start = take.chunks[-1].offset + take.chunks[-1].length
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data[:summary_start]))
    with Take.open(broken) as take:
        assert take.recovery.recovered
        assert "CRC" in take.recovery.reason or "damaged" in take.recovery.reason
        got = list(take.iter_frames())
        assert got == frames[: len(got)]
        assert take.chunks[-1].offset < chunk.offset


def test_corrupted_chunk_with_intact_summary_is_a_clear_error(take_path, tmp_path):
    path, _ = take_path
    data, _ = _damage_chunk(path, 3)
    broken = tmp_path / "crc.mcap"
    broken.write_bytes(bytes(data))
    with Take.open(broken) as take, pytest.raises(SessionError, match="crc.mcap.*CRC|damaged"):
        list(take.iter_frames())


def test_foreign_and_empty_files_are_rejected_with_a_clear_message(tmp_path, assets):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(SessionError, match="empty"):
        Take.open(empty)
    png = tmp_path / "picture.mcap"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(SessionError, match="PNG"):
        Take.open(png)
    text = tmp_path / "notes.mcap"
    text.write_text("hello world, not a take\n")
    with pytest.raises(SessionError, match="not an MCAP file"):
        Take.open(text)
    with pytest.raises(SessionError, match="no such"):
        Take.open(tmp_path / "missing.mcap")
    with pytest.raises(SessionError, match="directory"):
        Take.open(tmp_path)
    glbs = sorted(assets.rglob("*.glb"))
    if glbs:
        renamed = tmp_path / "model.mcap"
        renamed.write_bytes(glbs[0].read_bytes())
        with pytest.raises(SessionError, match="not an MCAP"):
            Take.open(renamed)


def test_mcap_of_another_tool_is_rejected(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "robot.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/imu", "json", 0)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(SessionError, match="not a Tangible Rig session"):
        Take.open(path)


def test_header_only_file_opens_empty(tmp_path):
    path = tmp_path / "start.mcap"
    writer = SessionWriter(path)
    writer.flush()
    data = path.read_bytes()  # as after a kill right after the start: no summary
    cut = tmp_path / "header.mcap"
    cut.write_bytes(data)
    with Take.open(cut) as take:
        assert take.recovery.recovered
        assert list(take.iter_frames()) == []
    writer.close()


def test_random_garbage_after_valid_chunks_is_cut_off(take_path, tmp_path):
    path, frames = take_path
    with Take.open(path) as take:
        end = take.chunks[5].offset + take.chunks[5].length
    rng = np.random.default_rng(7)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(path.read_bytes()[:end] + struct.pack("<BQ", 6, 10**12) + rng.bytes(999))
    with Take.open(garbage) as take:
        assert take.recovery.recovered_bytes == end
        assert list(take.iter_frames()) == [f for f in frames if f[0] <= take.chunks[-1].end_ns]


def test_unchunked_mcap_of_another_tool_is_rejected(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "plain.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start(profile="ros2")
        cid = w.register_channel("/imu", "json", 0)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(SessionError, match="not a Tangible Rig session"):
        Take.open(path)
    cut = tmp_path / "plain-cut.mcap"
    cut.write_bytes(path.read_bytes()[:-30])
    with pytest.raises(SessionError, match="not a Tangible Rig session"):
        Take.open(cut)
