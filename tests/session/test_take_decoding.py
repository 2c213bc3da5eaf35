"""Decoding a take (device.recording.decode): the chunk-by-chunk `TakeDecoder` against the
whole-take `decode_take` built from it, both against a frame-by-frame oracle that follows
the driver's rules with nothing but `decode_message` and `TopologyAssembler`; and the take
reader's fast chunk parser against its record-by-record scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from device.errors import DeviceError, ProtocolError
from device.messages import (
    Attached,
    Detached,
    MessageType,
    ModuleInfo,
    SampleMessage,
    TopologyBegin,
    TopologyEnd,
    decode_message,
    encode_message,
)
from device.recording import DecodedTake, SessionWriter, Take, TakeDecoder, decode_take
from device.recording.layout import _scan_messages, _uniform_messages, chunk_body
from device.topology import TopologyAssembler
from tests.support.synth import (
    T0,
    hello_payload,
    humanoid_sample_block,
    humanoid_topology_payloads,
    sample_payload,
    topology_payloads,
)

MS = 1_000_000


def _rich_frames() -> list[tuple[int, bytes]]:
    """Every case the decoder handles: a topology change, an ATTACHED event, a malformed
    topology frame, stale samples (another generation, a wrong channel count, a bad length),
    frames to ignore (ACK, LOG), a reboot (HELLO after samples, the sequence from 0 again), a
    repeated topology, and a HELLO before any sample."""
    frames = [(T0, hello_payload()), (T0 + 10, hello_payload())]
    frames += [(T0 + 1000, p) for p in topology_payloads(1, 3)]
    t = T0 + MS
    for i in range(400):
        frames.append((t, sample_payload(i, 1, 3)))
        if i == 100:
            frames.append((t + 1, sample_payload(i, 9, 3)))  # stale: another generation
            frames.append((t + 2, sample_payload(i, 1, 4)))  # stale: another channel count
            frames.append((t + 3, sample_payload(i, 1, 3)[:-1]))  # stale: cut short
            frames.append((t + 4, bytes([MessageType.ACK, 0x81, 1, 0, 0])))
            frames.append((t + 5, bytes([MessageType.LOG, 1, 2]) + b"hi"))
            frames.append((t + 6, bytes([MessageType.MODULE, 1, 2])))  # malformed topology
        if i == 200:
            frames += [(t + 7, p) for p in topology_payloads(1, 3)]  # the same topology again
        t += MS
    attached = Attached(
        generation=2, module_id=0x203, parent_id=0x202, parent_port=0, subtree_size=1
    )
    frames.append((t, encode_message(attached)))
    frames += [(t + 100, p) for p in topology_payloads(2, 4)]
    t += MS
    for i in range(400, 700):
        frames.append((t, sample_payload(i, 2 if i % 50 else 1, 4)))  # every 50th: stale
        t += MS
    detached = Detached(
        generation=3, module_id=0x203, parent_id=0x202, parent_port=0, subtree_size=1
    )
    frames.append((t, encode_message(detached)))
    frames.append((t + 50 * MS, hello_payload()))  # the device reboots
    frames += [(t + 51 * MS, p) for p in topology_payloads(2, 4)]
    t += 52 * MS
    for i in range(300):
        frames.append((t, sample_payload(i, 2, 4)))
        t += MS
    return frames


def _write(path: Path, frames: list[tuple[int, bytes]], flush_every: int) -> Path:
    writer = SessionWriter(path, metadata={"character": {"path": "default"}})
    for k, (t, p) in enumerate(frames):
        writer.add_frame(p, t)
        if k % flush_every == flush_every - 1:
            writer.flush()  # many small chunks: pieces and segments cross chunk boundaries
    writer.close()
    return path


@pytest.fixture(scope="module")
def rich_take(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("decode") / "rich.mcap", _rich_frames(), 37)


def _oracle(take: Take, start_ns: int | None = None, end_ns: int | None = None) -> dict:
    """Frame by frame, the driver's rules: samples of the current topology (well formed, its
    generation and channel count) are kept, the others stale; a HELLO after a sample is a
    reboot and ends the segment, so does a new topology."""
    assembler = TopologyAssembler()
    current = None
    if start_ns is not None:
        recorded = take.topology_at(start_ns)
        if recorded is not None:
            for p in recorded.frames:
                m = decode_message(p)
                assert isinstance(m, TopologyBegin | ModuleInfo | TopologyEnd)
                current = assembler.feed(m) or current
            assembler = TopologyAssembler()
    segments: list[dict] = []
    pending: list[tuple[int, SampleMessage]] = []
    tally = {"stale": 0, "malformed": 0, "hellos": 0, "events": [], "reboots": [], "frames": 0}
    first = last = None

    def close() -> None:
        if pending and current is not None:
            reboots = tally["reboots"]
            after = bool(reboots) and (not segments or reboots[-1] > segments[-1]["times"][-1])
            segments.append(
                {
                    "generation": current.generation,
                    "times": [t for t, _ in pending],
                    "sequences": [m.sequence for _, m in pending],
                    "counts": [m.counts for _, m in pending],
                    "faults": [m.faults for _, m in pending],
                    "after_reboot": after,
                }
            )
        pending.clear()

    for t, payload in take.iter_frames(start_ns, end_ns):
        tally["frames"] += 1
        kind = payload[0]
        if kind == MessageType.SAMPLE:
            first = t if first is None else first
            last = t
            try:
                m = decode_message(payload)
            except ProtocolError:
                m = None
            if (
                isinstance(m, SampleMessage)
                and current is not None
                and (m.topology_generation, m.channel_count)
                == (current.generation, current.channel_count)
            ):
                pending.append((t, m))
            else:
                tally["stale"] += 1
            continue
        if kind == MessageType.HELLO:
            tally["hellos"] += 1
            if first is not None:
                close()
                tally["reboots"].append(t)
            continue
        try:
            m = decode_message(payload)
        except ProtocolError:
            if MessageType.TOPOLOGY_BEGIN <= kind <= MessageType.DETACHED and kind != 0x10:
                tally["malformed"] += 1
            continue
        if isinstance(m, Attached | Detached):
            tally["events"].append((t, type(m).__name__.lower(), m.module_id))
        elif isinstance(m, TopologyBegin | ModuleInfo | TopologyEnd):
            try:
                topology = assembler.feed(m)
            except DeviceError:
                tally["malformed"] += 1
                continue
            if topology is not None and topology != current:
                close()
                current = topology
    close()
    tally["first"], tally["last"] = first, last
    return {"segments": segments, **tally}


def _as_oracle(decoded: DecodedTake) -> dict:
    segments = [
        {
            "generation": s.topology.generation,
            "times": s.host_time_ns.tolist(),
            "sequences": s.samples.sequence.tolist(),
            "counts": [tuple(row) for row in s.samples.counts.tolist()],
            "faults": [tuple(row) for row in s.samples.faults.tolist()],
            "after_reboot": s.after_reboot,
        }
        for s in decoded.segments
    ]
    return {
        "segments": segments,
        "stale": decoded.stale_samples,
        "malformed": decoded.malformed_frames,
        "hellos": decoded.hellos,
        "events": decoded.events,
        "reboots": decoded.reboots,
        "frames": decoded.frame_count,
        "first": decoded.start_ns,
        "last": decoded.end_ns,
    }


def test_decode_take_follows_the_driver_rules(rich_take: Path) -> None:
    with Take.open(rich_take) as take:
        decoded = decode_take(take)
        want = _oracle(take)
    assert _as_oracle(decoded) == want
    assert [len(s["times"]) for s in want["segments"]] == [400, 294, 300]
    assert [s["after_reboot"] for s in want["segments"]] == [False, False, True]
    assert want["stale"] == 3 + 6 and want["malformed"] == 1 and want["hellos"] == 3
    # the topology sent again after the reboot is the same one: no change
    assert [g for _, g, _, _ in decoded.topology_changes] == [1, 2]
    for segment in decoded.segments:  # angles: the segment's topology's calibration
        np.testing.assert_array_equal(
            segment.angles, segment.topology.counts_to_radians(segment.samples.counts)
        )


@pytest.mark.parametrize("trim_ms", [(None, None), (150, 550), (420, None), (0, 260)])
def test_a_trimmed_range_follows_the_driver_rules_too(rich_take: Path, trim_ms) -> None:
    with Take.open(rich_take) as take:
        start = None if trim_ms[0] is None else take.start_ns + trim_ms[0] * MS
        end = None if trim_ms[1] is None else take.start_ns + trim_ms[1] * MS
        assert _as_oracle(decode_take(take, start, end)) == _oracle(take, start, end)


def test_the_iterator_form_yields_the_whole_take_in_bounded_pieces(rich_take: Path) -> None:
    with Take.open(rich_take) as take:
        whole = decode_take(take)
        decoder = TakeDecoder(take)
        pieces = list(decoder)
        biggest_chunk = max(len(take._chunk_messages(i)) for i in range(len(take.chunks)))
    assert len(pieces) > 3 * len(whole.segments)  # cut at the chunk boundaries
    assert max(len(p.samples) for p in pieces) <= biggest_chunk
    # the pieces that start a segment, in order, are the whole take's segments
    starts = [i for i, p in enumerate(pieces) if not p.continues]
    assert len(starts) == len(whole.segments)
    for k, segment in enumerate(whole.segments):
        group = pieces[starts[k] : starts[k + 1] if k + 1 < len(starts) else None]
        assert all(p.topology is group[0].topology for p in group)
        assert group[0].after_reboot == segment.after_reboot
        assert not any(p.after_reboot for p in group[1:])
        for name in ("sequence", "device_time_us", "counts", "faults", "flags", "host_time_ns"):
            joined = np.concatenate([getattr(p.samples, name) for p in group])
            np.testing.assert_array_equal(joined, getattr(segment.samples, name), name)
        np.testing.assert_array_equal(np.concatenate([p.angles for p in group]), segment.angles)
    rebuilt = decoder.decoded(whole.segments)
    assert rebuilt == whole  # the tallies of the iteration are the whole take's


def test_progress_is_reported_in_order_up_to_the_end(tmp_path: Path) -> None:
    path = tmp_path / "long.mcap"
    writer = SessionWriter(path)
    writer.add_frame(hello_payload(), T0)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, T0 + 1000)
    n = 70_000
    writer.add_frame_block(humanoid_sample_block(0, n), T0 + MS + np.arange(n) * MS)
    writer.close()
    seen: list[float] = []
    with Take.open(path) as take:
        decoded = decode_take(take, progress=seen.append)
    assert sum(len(s.samples) for s in decoded.segments) == n
    assert len(seen) >= 3 and seen == sorted(seen) and 0 < seen[-1] <= 1.0


def test_fast_chunk_parser_agrees_with_the_record_scan(rich_take: Path, tmp_path: Path) -> None:
    block = tmp_path / "block.mcap"
    writer = SessionWriter(block)
    writer.add_frame(hello_payload(), T0)
    writer.add_frame_block(humanoid_sample_block(0, 3000), T0 + MS + np.arange(3000) * MS)
    writer.close()
    fast = 0
    for path in (rich_take, block):
        with Take.open(path) as take:
            for ref in take.chunks:
                take._file.seek(ref.offset)
                _, _, raw, crc_ok = chunk_body(take._file.read(ref.length)[9:])
                assert crc_ok
                scanned = _scan_messages(raw)
                uniform = _uniform_messages(raw)
                if uniform is not None:
                    fast += 1
                    assert (uniform.channels, uniform.times, uniform.data) == (
                        scanned.channels,
                        scanned.times,
                        scanned.data,
                    )
    assert fast >= 3  # the sample blocks take the fast path; the mixed chunks do not
