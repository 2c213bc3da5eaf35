"""The VMC sender, received by python-osc's own server in this process: the message set of
every frame is the VMC specification's, and the pose converted back from Unity's axes is the
pipeline's."""

from __future__ import annotations

import numpy as np
import pytest

from rig.formats import default_character
from rig.live import LivePipeline
from rig.skeleton import Skeleton
from rig.stream.contracts import StreamPose, stream_pose
from rig.stream.vmc import (
    MAX_DATAGRAM_BYTES,
    VmcSender,
    humanoid_bones,
    to_unity_positions,
    to_unity_rotations,
)
from rig.transforms import quat_mul, quat_normalize, quat_to_matrix
from tests.support.fake_driver import ScriptedDriver
from tests.support.humanoid import build_topology
from tests.support.osc_receiver import osc_receiver

# The default character's joints as Unity's HumanBodyBones name them.
UNITY_NAMES = {
    "hips": "Hips", "spine": "Spine", "chest": "Chest", "neck": "Neck", "head": "Head",
    "l_shoulder": "LeftShoulder", "l_upper_arm": "LeftUpperArm", "l_forearm": "LeftLowerArm",
    "l_hand": "LeftHand", "r_shoulder": "RightShoulder", "r_upper_arm": "RightUpperArm",
    "r_forearm": "RightLowerArm", "r_hand": "RightHand", "l_thigh": "LeftUpperLeg",
    "l_shin": "LeftLowerLeg", "l_foot": "LeftFoot", "l_toe": "LeftToes",
    "r_thigh": "RightUpperLeg", "r_shin": "RightLowerLeg", "r_foot": "RightFoot",
    "r_toe": "RightToes",
}  # fmt: skip


def _pipeline():
    character = default_character()
    topology, names = build_topology()
    driver = ScriptedDriver(topology)
    live = LivePipeline(character, driver, module_names=names, calibration=False, pins={})
    return character, topology, driver, live


def _spec_addresses(bones: int, morphs: int) -> list[str]:
    """The VMC spec's Performer messages of one frame, in our order."""
    out = ["/VMC/Ext/T", "/VMC/Ext/Root/Pos", *["/VMC/Ext/Bone/Pos"] * bones]
    if morphs:
        out += [*["/VMC/Ext/Blend/Val"] * morphs, "/VMC/Ext/Blend/Apply"]
    return [*out, "/VMC/Ext/OK"]


def test_default_character_bones_get_unity_humanoid_names():
    sk = default_character().skeleton
    assert {sk.names[j]: n for j, n in humanoid_bones(sk).items()} == UNITY_NAMES


def test_unity_axes_mirror_x_and_are_their_own_inverse():
    rng = np.random.default_rng(3)
    q = quat_normalize(rng.normal(size=(20, 4)))
    p = rng.normal(size=(20, 3))
    assert np.allclose(to_unity_rotations(to_unity_rotations(q)), q)
    mirror = np.diag([-1.0, 1.0, 1.0])
    # the mirrored rotation acting on mirrored points is the mirror of the rotated points
    rotated = np.einsum("nij,nj->ni", quat_to_matrix(q), p)
    mirrored = np.einsum("nij,nj->ni", quat_to_matrix(to_unity_rotations(q)), p @ mirror)
    assert np.allclose(mirrored, rotated @ mirror)
    assert np.array_equal(to_unity_positions(p), p * [-1, 1, 1])


def test_receiver_reconstructs_the_pipelines_pose():
    character, topology, driver, live = _pipeline()
    sk = character.skeleton
    morphs = ("blink", "smile")
    with osc_receiver() as rx:
        sender = VmcSender(sk, "127.0.0.1", rx.port, morphs=morphs)
        assert sender.datagrams_per_frame >= 2  # 21 bones do not fit one 1400-byte datagram
        expected = []
        rng = np.random.default_rng(5)
        for k in range(6):
            driver.push(rng.uniform(-0.8, 0.8, topology.channel_count))
            frame = live.update()
            weights = np.array([k / 10, 1 - k / 10])
            pose = stream_pose(frame, morph_weights=weights)
            expected.append((frame.local_rotations.copy(), frame.root_translation.copy(),
                             weights, pose.tracking))  # fmt: skip
            sender.send(pose)
        per_frame = len(_spec_addresses(21, 2))
        rx.wait(6 * per_frame)
        sender.close()
        frames = rx.frames()
    assert len(frames) == 6
    index = {n: j for j, n in enumerate(sk.names)}
    for messages, (rotations, root, weights, tracking) in zip(frames, expected, strict=True):
        assert [m[0] for m in messages] == _spec_addresses(21, 2)
        bones = {args[0]: np.array(args[1:], dtype=np.float64)
                 for address, args in messages if address == "/VMC/Ext/Bone/Pos"}  # fmt: skip
        assert set(bones) == set(UNITY_NAMES.values())
        for ours, unity in UNITY_NAMES.items():
            j = index[ours]
            back = to_unity_rotations(bones[unity][3:7])
            assert np.allclose(back, rotations[j], atol=2e-7), ours
            position = to_unity_positions(bones[unity][0:3])
            want = root if ours == "hips" else sk.rest_translations[j]
            assert np.allclose(position, want, atol=1e-6), ours
        root_pos = next(args for address, args in messages if address == "/VMC/Ext/Root/Pos")
        assert root_pos == ("root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        blends = [args for address, args in messages if address == "/VMC/Ext/Blend/Val"]
        assert [b[0] for b in blends] == list(morphs)
        assert np.allclose([b[1] for b in blends], weights, atol=1e-7)
        ok = next(args for address, args in messages if address == "/VMC/Ext/OK")
        assert ok == (1, 3, 0, 1 if tracking else 0)
    assert expected[0][3] is True
    live.close()


def test_frame_without_morphs_sends_no_blend_messages_and_time_advances():
    sk = default_character().skeleton
    with osc_receiver() as rx:
        sender = VmcSender(sk, "127.0.0.1", rx.port)
        rest = np.array(sk.rest_rotations)
        for k in range(3):
            sender.send(StreamPose(
                time_ns=sender._start_ns + k * 16_666_667, device_time_us=-1,
                sample_host_ns=-1, new_sample=False, tracking=False,
                root_translation=sk.rest_translations[0], local_rotations=rest,
            ))  # fmt: skip
        rx.wait(3 * len(_spec_addresses(21, 0)))
        frames = rx.frames()
    assert [[m[0] for m in f] for f in frames] == [_spec_addresses(21, 0)] * 3
    times = [f[0][1][0] for f in frames]
    assert np.allclose(times, [0.0, 1 / 60, 2 / 60], atol=1e-6)
    assert frames[0][-1][1] == (1, 3, 0, 0)  # not tracking: no device drives the pose


def test_twist_joints_fold_into_the_humanoid_bone_and_an_armature_root_is_root_pos():
    # Armature -> hips -> thigh -> thigh_twist -> shin (a twist joint the humanoid lacks)
    names = ["Armature", "hips", "l_thigh", "thigh_twist", "l_shin"]
    world = [[0, 0, 0], [0, 1.0, 0], [0.1, 0.95, 0], [0.1, 0.75, 0], [0.1, 0.5, 0]]
    sk = Skeleton.from_world_positions(names, [-1, 0, 1, 2, 3], world)
    rng = np.random.default_rng(9)
    rotations = quat_normalize(rng.normal(size=(5, 4)))
    root = np.array([0.3, 0.1, -0.2])
    with osc_receiver() as rx:
        sender = VmcSender(sk, "127.0.0.1", rx.port)
        assert sender.datagrams_per_frame == 1
        sender.send(StreamPose(
            time_ns=0, device_time_us=0, sample_host_ns=0, new_sample=True, tracking=True,
            root_translation=root, local_rotations=rotations,
        ))  # fmt: skip
        rx.wait(len(_spec_addresses(3, 0)))
        [messages] = rx.frames()
    bones = {a[0]: np.array(a[1:], dtype=np.float64) for m, a in messages if m.endswith("Bone/Pos")}
    assert set(bones) == {"Hips", "LeftUpperLeg", "LeftLowerLeg"}
    lower = to_unity_rotations(bones["LeftLowerLeg"][3:7])
    assert np.allclose(lower, quat_mul(rotations[3], rotations[4]), atol=2e-7)
    # the shin sits 0.45 m below the thigh at rest, relative to the thigh (no twist joint)
    assert np.allclose(to_unity_positions(bones["LeftLowerLeg"][0:3]), [0, -0.45, 0], atol=1e-6)
    root_pos = next(a for m, a in messages if m == "/VMC/Ext/Root/Pos")
    assert np.allclose(to_unity_positions(np.array(root_pos[1:4])), root, atol=1e-6)
    assert np.allclose(to_unity_rotations(np.array(root_pos[4:8])), rotations[0], atol=2e-7)


def test_every_datagram_fits_an_ethernet_frame():
    sender = VmcSender(default_character().skeleton, morphs=tuple(f"m{i}" for i in range(60)))
    try:
        spans = sender._datagrams.spans
        assert len(spans) >= 3
        assert all(b - a <= MAX_DATAGRAM_BYTES for a, b in spans)
    finally:
        sender.close()


def test_a_skeleton_without_humanoid_names_is_a_clear_error():
    sk = Skeleton.from_world_positions(["a", "b"], [-1, 0], [[0, 0, 0], [0, 1, 0]])
    from rig.errors import RigError

    with pytest.raises(RigError, match="humanoid alias table"):
        VmcSender(sk)


def test_sending_with_nobody_listening_never_raises():
    sk = default_character().skeleton
    with osc_receiver() as rx:
        port = rx.port
    sender = VmcSender(sk, "127.0.0.1", port)  # the receiver is gone: ICMP unreachable
    rest = np.array(sk.rest_rotations)
    pose = StreamPose(time_ns=0, device_time_us=-1, sample_host_ns=-1, new_sample=False,
                      tracking=False, root_translation=np.zeros(3), local_rotations=rest)  # fmt: skip
    for _ in range(20):
        sender.send(pose)
    assert sender.frames == 20
    sender.close()
