"""ReplayTransport through the real Driver: exact samples, pause, step, seek, loop, handshake."""

from __future__ import annotations

import time

import pytest

from device.errors import DeviceError
from device.recording import ReplayTransport, SessionError
from tests.session.helpers import Replay, expected_samples, key
from tests.support.synth import T0, write_take
from tests.support.waiting import wait_for


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "take.mcap"
    return path, expected_samples(write_take(path, samples=3000))


def test_replay_delivers_every_recorded_sample_exactly(take):
    path, expected = take
    with Replay(path, speed=8.0) as r:
        wait_for(lambda: r.transport.finished, what="the end of the take")
        wait_for(lambda: len(r.samples) >= len(expected), 2.0, "the last samples")
        stats = r.driver.stats()
    assert [key(s) for s in r.samples] == expected
    assert stats.stale == 0 and stats.dropped == 0 and stats.reconnects == 0
    assert r.driver.topology.generation == 2
    assert r.driver.hello.serial_number == "SYNTH-0001"
    assert r.transport.info.kind == "replay"
    assert r.transport.position_s == pytest.approx(r.transport.duration_s)


def test_pause_holds_the_position_and_the_link(take):
    path, _ = take
    with Replay(path) as r:
        wait_for(lambda: len(r.samples) > 50, what="samples")
        r.transport.pause()
        assert r.transport.paused
        time.sleep(0.05)  # let frames already in flight arrive
        held = len(r.samples)
        position = r.transport.position_s
        time.sleep(1.0)  # longer than the driver's silence limit (0.6 s): pongs keep it alive
        assert len(r.samples) == held
        assert r.transport.position_s == position
        assert r.driver.connected and r.driver.stats().reconnects == 0
        r.transport.resume()
        wait_for(lambda: len(r.samples) > held + 50, what="samples after resume")
        sequences = [s.sequence for s in r.samples]
        assert sequences == list(range(sequences[0], sequences[0] + len(sequences)))


def test_step_emits_exactly_n_samples(take):
    path, expected = take
    with Replay(path, speed=1.0) as r:
        r.transport.pause()
        time.sleep(0.05)
        before = len(r.samples)
        r.transport.step(5)
        wait_for(lambda: len(r.samples) >= before + 5, what="5 stepped samples")
        time.sleep(0.1)
        got = r.samples[before:]
        assert len(got) == 5
        first = got[0].sequence
        assert [s.sequence for s in got] == list(range(first, first + 5))
        assert r.transport.paused
        position = r.transport.position_s
        r.transport.step(-3)
        wait_for(lambda: len(r.samples) >= before + 6, what="the sample after a step back")
        assert r.samples[-1].sequence == first + 4 - 3
        assert r.transport.position_s < position


def test_seek_re_emits_the_topology_in_force(take):
    path, expected = take
    with Replay(path, speed=2.0) as r:
        r.transport.seek(2.5)  # the second topology (generation 2, 4 channels)
        wait_for(lambda: r.samples and r.samples[-1].sequence >= 2500, what="samples at 2.5 s")
        assert r.driver.topology.generation == 2
        r.transport.seek(0.25)  # back into generation 1
        wait_for(
            lambda: r.samples[-1].topology_generation == 1 and r.samples[-1].sequence < 1000,
            what="samples of generation 1 after seeking back",
        )
        assert r.driver.topology.generation == 1
        assert r.driver.topology.channel_count == 3
        assert r.samples[-1].sequence >= 249
        assert r.driver.stats().stale == 0
        after = [s for s in r.samples if s.topology_generation == 1 and s.sequence >= 250]
        assert after and after[0].sequence in (249, 250)
        # seek clamps to the take
        r.transport.seek(1e9)
        assert r.transport.position_s == pytest.approx(r.transport.duration_s, abs=0.01)


def test_loop_starts_again(tmp_path):
    path = tmp_path / "short.mcap"
    write_take(path, samples=200)
    with Replay(path, speed=4.0, loop=True) as r:
        assert r.transport.loop
        wait_for(
            lambda: any(
                a.sequence > b.sequence for a, b in zip(r.samples, r.samples[1:], strict=False)
            ),
            what="the loop back to the start",
        )
        assert not r.transport.finished


def test_speed_and_errors(take, tmp_path):
    path, _ = take
    transport = ReplayTransport(path, speed=2.0)
    assert transport.speed == 2.0
    transport.speed = 0.5
    assert transport.speed == 0.5
    with pytest.raises(SessionError, match="speed"):
        transport.speed = 0
    with pytest.raises(SessionError, match="speed"):
        ReplayTransport(path, speed=-1)
    assert transport.duration_s == pytest.approx(2.999)
    transport.take.close()
    # a take without HELLO cannot answer the handshake
    from device.recording import SessionWriter

    bare = tmp_path / "bare.mcap"
    writer = SessionWriter(bare)
    writer.add_frame(b"\x10" + bytes(22), T0)
    writer.close()
    with pytest.raises(SessionError, match="HELLO"):
        ReplayTransport(bare)


def test_commands_a_take_cannot_do_are_refused(take):
    path, _ = take
    with Replay(path) as r, pytest.raises(DeviceError, match="UNSUPPORTED"):
        r.driver.zero_calibrate()


def test_a_recovered_take_replays_what_was_recovered(take, tmp_path):
    path, expected = take
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.6)])
    with Replay(cut, speed=8.0) as r:
        assert r.transport.take.recovery.recovered
        wait_for(lambda: r.transport.finished, what="the end of the recovered part")
        time.sleep(0.1)
    got = [key(s) for s in r.samples]
    assert 500 < len(got) < len(expected)
    assert got == expected[: len(got)]
