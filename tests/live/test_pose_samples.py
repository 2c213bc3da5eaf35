"""LivePipeline.pose_samples, the entry point over arrays of samples (export), against the
production path: the same samples handed one by one to the pipeline's sample listener (as the
driver's reader thread does live and in replays) and read by update() once per frame."""

from __future__ import annotations

import numpy as np
import pytest

from device.records import Sample
from rig.live import LivePipeline, Pin
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import HUMANOID, build_topology

RATE_HZ = 1000
FPS = 30


def _samples(topology, n: int, t0_us: int = 0, seed: int = 0):
    """(device_time_us (N,), angles (N, C), faults (N, C), host_time_ns (N,)): a smooth
    noisy motion at 1 kHz, with a fault now and then."""
    rng = np.random.default_rng(seed)
    c = topology.channel_count
    t_us = t0_us + np.arange(n, dtype=np.int64) * (1_000_000 // RATE_HZ)
    phase = rng.uniform(0, 2 * np.pi, c)
    angles = 0.6 * np.sin(2 * np.pi * 0.7 * t_us[:, None] * 1e-6 + phase)
    angles += rng.normal(0, 0.01, angles.shape)
    faults = rng.random(angles.shape) < 0.01
    return t_us, angles, faults, t_us * 1000


def _frame_rows(host_ns: np.ndarray, frame_ns: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(host_ns, frame_ns, side="right") - 1, 0, None)


def _pins():
    return {
        "l_foot": Pin(joint="l_foot"),
        "r_foot": Pin(joint="r_foot"),
        "l_hand": Pin(joint="l_hand", target=np.array([0.45, 1.3, 0.2])),
        "r_hand": Pin(joint="r_hand", target=np.array([-0.4, 1.2, 0.1]), chain_length=3),
    }


def _live_path(character, blocks, names, **kwargs):
    """Poses per frame through the driver path: every sample of a block delivered to the
    listener, update(frame time) once per frame; a block's topology is set on the driver
    and picked up by an update first, as a hot plug is."""
    drv = ScriptedDriver(blocks[0][0])
    live = LivePipeline(character, drv, module_names=names, poll_stats=False, **kwargs)
    out = []
    for topology, (t_us, angles, faults, host_ns), frame_ns in blocks:
        drv.topology = topology
        live.update()
        rows = _frame_rows(host_ns, frame_ns)
        delivered = 0
        for f, row in enumerate(rows):
            for i in range(delivered, row + 1):
                drv.deliver(
                    Sample(
                        sequence=i, device_time_us=int(t_us[i]), host_time_ns=int(host_ns[i]),
                        topology_generation=topology.generation,
                        counts=np.zeros(topology.channel_count, np.uint16), angles=angles[i],
                        faults=faults[i], flags=0,
                    )
                )  # fmt: skip
            delivered = max(delivered, row + 1)
            frame = live.update(int(frame_ns[f]))
            out.append((frame.local_rotations.copy(), frame.root_translation.copy(),
                        frame.filtered_angles.copy()))  # fmt: skip
    live.close()
    return out


def _array_path(character, blocks, names, **kwargs):
    live = LivePipeline(character, None, module_names=names, **kwargs)
    out = []
    for topology, (t_us, angles, faults, host_ns), frame_ns in blocks:
        posed = live.pose_samples(topology, t_us, angles, faults, _frame_rows(host_ns, frame_ns))
        out += list(zip(posed.local_rotations, posed.root_translation, posed.filtered_angles,
                        strict=True))  # fmt: skip
    return out


def _frames(host_ns: np.ndarray) -> np.ndarray:
    return np.arange(host_ns[0], host_ns[-1], 1e9 / FPS).astype(np.int64)


@pytest.mark.parametrize("filter_enabled", [True, False])
def test_arrays_pose_exactly_as_the_listener_and_update_do(character, filter_enabled):
    topo, names = build_topology()
    small = [s for s in HUMANOID if s[0] not in ("l_elbow", "l_wrist")]
    topo2, _ = build_topology(small, generation=2)
    a = _samples(topo, 700)
    b = _samples(topo2, 500, t0_us=800_000, seed=1)
    blocks = [(topo, a, _frames(a[3])), (topo2, b, _frames(b[3]))]
    kwargs = dict(pins=_pins(), calibration=False, filter_enabled=filter_enabled)
    live = _live_path(character, blocks, names, **kwargs)
    arrays = _array_path(character, blocks, names, **kwargs)
    assert len(live) == len(arrays) == 21 + 15
    for (q0, r0, a0), (q1, r1, a1) in zip(live, arrays, strict=True):
        np.testing.assert_array_equal(q1, q0)
        np.testing.assert_array_equal(r1, r0)
        np.testing.assert_array_equal(a1, a0)


def test_a_take_fed_in_blocks_poses_as_in_one_go(character):
    """State (filter history, pins) carries over: blocks cut anywhere give the same poses."""
    topo, names = build_topology()
    t_us, angles, faults, host_ns = _samples(topo, 2000)
    frame_ns = _frames(host_ns)
    rows = _frame_rows(host_ns, frame_ns)
    kwargs = dict(module_names=names, pins=_pins(), calibration=False)
    whole = LivePipeline(character, None, **kwargs).pose_samples(topo, t_us, angles, faults, rows)
    live = LivePipeline(character, None, **kwargs)
    parts = []
    for lo, hi in ((0, 333), (333, 334), (334, 1500), (1500, 2000)):
        # the frames whose newest sample is in this block; -1: a frame before its first
        mine = (rows >= lo) & (rows < hi)
        parts.append(live.pose_samples(topo, t_us[lo:hi], angles[lo:hi], faults[lo:hi],
                                       rows[mine] - lo))  # fmt: skip
    np.testing.assert_array_equal(
        np.concatenate([p.local_rotations for p in parts]), whole.local_rotations
    )
    np.testing.assert_array_equal(
        np.concatenate([p.filtered_angles for p in parts]), whole.filtered_angles
    )


def test_frames_before_the_first_sample_show_the_pose_so_far(character):
    topo, names = build_topology()
    t_us, angles, faults, _ = _samples(topo, 10)
    live = LivePipeline(character, None, module_names=names, pins={}, calibration=False)
    posed = live.pose_samples(topo, t_us, angles, faults, np.array([-1, -1, 3, 3, 9]))
    sk = character.skeleton
    np.testing.assert_array_equal(posed.local_rotations[0], sk.rest_rotations)
    np.testing.assert_array_equal(posed.local_rotations[1], sk.rest_rotations)
    np.testing.assert_array_equal(posed.local_rotations[2], posed.local_rotations[3])
    assert not np.array_equal(posed.local_rotations[4], posed.local_rotations[3])
    # the next update() makes the palette of that pose
    frame = live.update()
    np.testing.assert_array_equal(frame.local_rotations, posed.local_rotations[4])
    np.testing.assert_allclose(frame.palette, frame.joint_world @ sk.inverse_bind, atol=1e-6)


def test_pose_samples_checks_its_arrays(character):
    topo, names = build_topology()
    t_us, angles, faults, _ = _samples(topo, 10)
    live = LivePipeline(character, None, module_names=names, calibration=False)
    with pytest.raises(ValueError, match="must be"):
        live.pose_samples(topo, t_us, angles[:, :-1], faults, np.array([0]))
    with pytest.raises(ValueError, match="non-decreasing"):
        live.pose_samples(topo, t_us, angles, faults, np.array([3, 2]))
    with pytest.raises(ValueError, match="non-decreasing"):
        live.pose_samples(topo, t_us, angles, faults, np.array([10]))
    from rig.errors import RigError

    with pytest.raises(RigError, match="reads a driver"):
        LivePipeline(character, ScriptedDriver(topo), calibration=False).pose_samples(
            topo, t_us, angles, faults, np.array([0])
        )
