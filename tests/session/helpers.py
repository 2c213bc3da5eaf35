"""Helpers of the session tests: a replay through the real Driver, what a recorded sample is
(`key`), and oracles for exports that share no code with rig.session. The synthetic takes
themselves are tests/support/synth.py's."""

from __future__ import annotations

from pathlib import Path

from device.driver import Driver
from device.recording import ReplayTransport


def expected_samples(frames: list[tuple[int, bytes]]) -> list[tuple]:
    """The `key` of every SAMPLE among recorded (time, payload) frames, decoded one by one."""
    from device.messages import MessageType, decode_message

    out = []
    for _, p in frames:
        if p[0] == MessageType.SAMPLE:
            m = decode_message(p)
            out.append(
                (m.sequence, m.device_time_us, m.topology_generation, m.counts, m.faults, m.flags)
            )
    return out


def key(sample) -> tuple:
    return (
        sample.sequence,
        sample.device_time_us,
        sample.topology_generation,
        tuple(int(c) for c in sample.counts),
        tuple(bool(f) for f in sample.faults),
        sample.flags,
    )


class Replay:
    def __init__(self, path, **kwargs) -> None:
        self.transport = ReplayTransport(path, **kwargs)
        self.samples: list = []
        self.driver = Driver(
            lambda: self.transport, rate_hz=1000, silence_timeout_s=0.6, ping_interval_s=0.1
        )
        self.driver.add_sample_listener(lambda s: self.samples.append(s))

    def __enter__(self) -> Replay:
        self.driver.start()
        return self

    def __exit__(self, *exc) -> None:
        self.driver.stop()
        self.transport.take.close()


def live_pipeline_positions(take_path: Path, character, fps: float, **pipeline_kwargs):
    """Joint world positions (T, J, 3) a `LivePipeline` shows for a take at `fps`, fed the
    newest recorded SAMPLE at or before each frame time: an oracle for exports that shares
    no code with rig.session (frames decoded one by one with device.messages, one sample a
    frame handed to the pipeline's sample listener by a scripted driver, then update()).

    Returns (positions, size) where size is the extent of all joint positions (metres)."""
    import numpy as np

    from device.messages import MessageType, decode_message
    from device.recording import Take
    from device.records import Sample
    from device.topology import TopologyAssembler
    from rig.live import LivePipeline
    from tests.support.fake_driver import ScriptedDriver

    with Take.open(take_path) as take:
        assembler = TopologyAssembler()
        topology = None
        for payload in take.topologies[0].frames:
            topology = assembler.feed(decode_message(payload)) or topology
        samples = [(t, p) for t, p in take.iter_frames() if p[0] == MessageType.SAMPLE]
        start, end = take.start_ns, take.end_ns
    times = np.array([t for t, _ in samples], np.int64)
    count = int(np.floor((end - start) / 1e9 * fps + 1e-6)) + 1
    frame_ns = start + np.round(np.arange(count) / fps * 1e9).astype(np.int64)
    driver = ScriptedDriver(topology)
    pipeline = LivePipeline(character, driver, poll_stats=False, **pipeline_kwargs)
    out = np.empty((count, character.skeleton.num_joints, 3))
    shown = -1
    for f, t in enumerate(frame_ns):
        i = max(0, int(np.searchsorted(times, t, side="right")) - 1)
        if i != shown:  # a new sample for this frame
            shown = i
            message = decode_message(samples[i][1])
            driver.deliver(
                Sample(
                    sequence=message.sequence,
                    device_time_us=message.device_time_us,
                    host_time_ns=int(times[i]),
                    topology_generation=message.topology_generation,
                    counts=np.array(message.counts, np.uint16),
                    angles=topology.counts_to_radians(np.array(message.counts, np.uint16)[None])[0],
                    faults=np.array(message.faults, bool),
                    flags=message.flags,
                )
            )
        out[f] = pipeline.update(int(t)).joint_world[:, :3, 3]
    pipeline.close()
    joints = out.reshape(-1, 3)
    return out, float(np.linalg.norm(joints.max(axis=0) - joints.min(axis=0)))


def bvh_positions(path: Path, names, frames: int):
    """Joint world positions (frames, J, 3) of a BVH file, joints in the order of `names`."""
    import numpy as np

    from rig.formats import load_bvh
    from rig.skeleton import forward_kinematics

    skeleton, animation, fps = load_bvh(path)
    translations, local, _ = animation.sample_frames(skeleton, np.arange(frames) / fps)
    world = forward_kinematics(skeleton, local, translations)
    return world[:, [skeleton.index(n) for n in names]][..., :3, 3]
