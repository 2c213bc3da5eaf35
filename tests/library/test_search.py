"""Retrieval by subsequence DTW: a slice of a clip with noise added finds its clip and where
in it; a query that drives only the upper body is matched on the upper body."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import RigError
from rig.library.search import observed_joints, search_library
from rig.transforms import quat_from_rotation_vector, quat_mul, quat_normalize

UPPER_BODY = ("hips", "spine", "chest", "neck", "head", "l_shoulder", "l_upper_arm",
              "l_forearm", "l_hand", "r_shoulder", "r_upper_arm", "r_forearm", "r_hand")  # fmt: skip


def _noisy_slice(lib, name: str, start_s: float, seconds: float, seed: int):
    clip = lib.clips[lib.clip_index(name)]
    a = clip.start + int(start_s * lib.fps)
    b = a + int(seconds * lib.fps)
    rng = np.random.default_rng(seed)
    rot = lib.rotations[a:b]
    noise = quat_from_rotation_vector(rng.normal(scale=np.radians(2.0), size=(*rot.shape[:2], 3)))
    root = lib.root[a:b] + rng.normal(scale=0.01, size=(b - a, 3))
    return quat_normalize(quat_mul(rot, noise)), root


@pytest.mark.parametrize("name", ["07_04", "08_06", "09_05", "02_01"])
def test_a_noisy_slice_finds_its_clip(cmu_library, name):
    lib = cmu_library
    rot, root = _noisy_slice(lib, name, 0.5, 0.6, seed=len(name))
    matches = search_library(lib, rot, root, np.ones(lib.skeleton.num_joints, bool), top=5)
    assert matches[0].name == name
    assert abs(matches[0].start_s - 0.5) <= 0.1
    assert abs(matches[0].end_s - (0.5 + 0.6 - 1 / lib.fps)) <= 0.1
    assert [m.score_m for m in matches] == sorted(m.score_m for m in matches)


def test_only_the_driven_bones_are_matched(cmu_library):
    lib = cmu_library
    sk = lib.skeleton
    rot, root = _noisy_slice(lib, "08_04", 1.0, 1.0, seed=2)
    driven = np.isin(np.array(sk.names), UPPER_BODY)
    observed = observed_joints(sk, driven)
    assert not observed[sk.index("l_shin")] and observed[sk.index("l_hand")]
    # a puppet without legs: its legs stay at rest, which no walk does
    legless = rot.copy()
    legless[:, ~driven] = sk.rest_rotations[~driven]
    hit = search_library(lib, legless, root, driven, top=3)
    assert hit[0].name == "08_04"
    # the legs at rest do count when they are said to be driven: a worse match
    everything = search_library(lib, legless, root, np.ones(sk.num_joints, bool), top=40)
    own = next(m for m in everything if m.name == "08_04")
    assert own.score_m > 2 * hit[0].score_m


def test_bad_queries_are_clear_errors(cmu_library):
    lib = cmu_library
    j = lib.skeleton.num_joints
    with pytest.raises(RigError, match="at least"):
        search_library(lib, lib.rotations[:1], lib.root[:1], np.ones(j, bool))
    leaves = np.zeros(j, bool)
    leaves[lib.skeleton.index("head")] = True
    with pytest.raises(RigError, match="drives no bone"):
        search_library(lib, lib.rotations[:20], lib.root[:20], leaves)
    longest = max(c.frames for c in lib.clips)
    long_rot = np.concatenate([lib.rotations] * 3)[: 2 * longest + 10]
    long_root = np.concatenate([lib.root] * 3)[: 2 * longest + 10]
    with pytest.raises(RigError, match="twice as long"):
        search_library(lib, long_rot, long_root, np.ones(j, bool))
