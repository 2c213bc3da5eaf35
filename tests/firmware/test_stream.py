"""Streaming: 1 kHz over the CDC pty without loss, and the same samples over HID."""

from __future__ import annotations

import pytest

from device.messages import SampleMessage, StartStream, StopStream


def _samples(msgs: list) -> list[SampleMessage]:
    return [m for m in msgs if isinstance(m, SampleMessage)]


def _gaps(samples: list[SampleMessage]) -> int:
    seqs = [s.sequence for s in samples]
    return sum(1 for a, b in zip(seqs, seqs[1:], strict=False) if b != (a + 1) & 0xFFFFFFFF)


@pytest.mark.slow
def test_cdc_streams_1khz_for_10s_without_loss(make_sim, wire_client) -> None:
    # The only long test: 10 s of the 31-channel humanoid at 1 kHz through the real firmware.
    sim = make_sim(motion="wave")
    wire = wire_client(sim)
    wire.send(StartStream(token=1, rate_hz=1000))
    msgs = wire.collect(10.0)
    wire.send(StopStream(token=2))
    samples = _samples(msgs)
    # No rate assertion (the machine is shared): the test is about loss. A busy machine makes
    # the firmware skip periods, which it must flag.
    assert len(samples) >= 1000
    print(f"{len(samples)} samples in 10 s")
    assert _gaps(samples) == 0
    assert wire.decoder.crc_errors == 0 and wire.decoder.malformed == 0
    assert all(s.channel_count == 31 for s in samples)
    assert all(s.topology_generation == samples[0].topology_generation for s in samples)
    times = [s.device_time_us for s in samples]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    # A period skipped (a hole of more than the 20 ms catch-up window) is flagged OVERRUN.
    for a, b in zip(samples, samples[1:], strict=False):
        if b.device_time_us - a.device_time_us > 21_000:
            assert b.flags & 0x02, (a, b)
    # The wave motion moves the right elbow (channel 17): its counts change.
    assert len({s.counts[17] for s in samples}) > 10


def test_hid_delivers_the_same_samples_as_cdc(make_sim, wire_client) -> None:
    cdc = make_sim(motion="static", usb="cdc")
    hid = make_sim(motion="static", usb="hid")
    streams = {}
    for name, sim in (("cdc", cdc), ("hid", hid)):
        wire = wire_client(sim)
        wire.send(StartStream(token=7, rate_hz=500))
        streams[name] = (wire, _samples(wire.collect(1.5)))
        wire.send(StopStream(token=8))
    factory_zero = tuple(a[2] for m in cdc.assembly.modules for a in m.axes)
    for name, (wire, samples) in streams.items():
        assert len(samples) > 300, name
        assert _gaps(samples) == 0, name
        assert samples[0].sequence == 0, name
        assert wire.decoder.crc_errors == 0, name
        # Static motion: every sensor reads its factory zero (non-trivial counts).
        assert {s.counts for s in samples} == {factory_zero}, name
    n = min(len(streams["cdc"][1]), len(streams["hid"][1]))
    assert [s.sequence for s in streams["cdc"][1][:n]] == [
        s.sequence for s in streams["hid"][1][:n]
    ]
    assert [s.counts for s in streams["cdc"][1][:n]] == [s.counts for s in streams["hid"][1][:n]]
