"""The writers a streaming export uses write, block by block, the bytes of the whole-array
writers: `unwrap_rows` is `np.unwrap`, `BvhWriter` is `save_bvh`, `SampledClipBuilder` is
`Animation.from_frames` through `save_gltf`, for any block sizes."""

from __future__ import annotations

import io

import numpy as np
import pytest

from rig.animation import Animation, hemisphere_signs
from rig.errors import FormatError
from rig.formats import default_character, save_bvh, save_gltf
from rig.formats.bvh import BvhFrames, BvhWriter, unwrap_rows
from rig.formats.gltf.write import SampledClipBuilder
from rig.transforms import quat_normalize

BLOCKS = (1, 2, 7, 64, 10_000)


def _blocks(count: int, size: int) -> list[slice]:
    return [slice(a, a + size) for a in range(0, count, size)]


@pytest.fixture(scope="module")
def motion():
    """The default character and 300 frames of jerky motion: rotations that wander and flip
    sign (hemisphere changes, Euler wraps), the root and one more joint translating."""
    character = default_character()
    sk = character.skeleton
    rng = np.random.default_rng(7)
    steps = quat_normalize(rng.normal(size=(300, sk.num_joints, 4))) * 0.4
    rotations = quat_normalize(np.cumsum(steps, axis=0))
    rotations[::5] *= -1.0
    translations = np.repeat(sk.rest_translations[None], 300, axis=0)
    translations[:, 0] += rng.normal(size=(300, 3)) * 0.05
    translations[:, 3] += np.linspace(0.0, 0.1, 300)[:, None]
    return character, rotations, translations


def test_unwrap_rows_in_blocks_is_np_unwrap():
    rng = np.random.default_rng(3)
    angles = rng.uniform(-np.pi, np.pi, size=(500, 4, 3))
    angles[100:110, 0, 0] = [np.pi, -np.pi] * 5  # steps of exactly 2 pi and of pi
    angles[200, 1, 1], angles[201, 1, 1] = 0.0, np.pi
    whole = np.unwrap(angles, axis=0)
    for size in BLOCKS:
        state = None
        parts = []
        for block in _blocks(len(angles), size):
            part, state = unwrap_rows(angles[block], state)
            parts.append(part)
        assert np.array_equal(np.concatenate(parts), whole), size


def test_hemisphere_signs_in_blocks_are_the_whole_call_s():
    rng = np.random.default_rng(5)
    unit = quat_normalize(rng.normal(size=(200, 3, 4)))
    whole = hemisphere_signs(unit)
    for size in BLOCKS:
        before = None
        parts = []
        for block in _blocks(len(unit), size):
            signs = hemisphere_signs(unit[block], before)
            before = (unit[block][-1], signs[-1])
            parts.append(signs)
        assert np.array_equal(np.concatenate(parts), whole), size
    assert np.all(np.sum(unit[1:] * whole[1:, :, None] * unit[:-1] * whole[:-1, :, None], -1) >= 0)


def test_bvh_in_blocks_is_save_bvh(motion, tmp_path):
    character, rotations, translations = motion
    sk = character.skeleton
    whole = save_bvh(tmp_path / "whole.bvh", sk, (translations, rotations), fps=24.0)
    expected = whole.read_text(encoding="utf-8")
    assert expected.count("CHANNELS 6") == 2  # the root and the translating joint
    for size in BLOCKS:
        frames = BvhFrames(whole, sk)
        out = io.StringIO()
        writer = BvhWriter(
            out, frames, frames=len(rotations), fps=24.0,
            translated=frames.animated_translations(translations),
        )  # fmt: skip
        for block in _blocks(len(rotations), size):
            writer.write(translations[block], rotations[block])
        assert out.getvalue() == expected, size


def test_a_bvh_block_of_another_skeleton_is_a_clear_error(motion, tmp_path):
    character, rotations, translations = motion
    frames = BvhFrames(tmp_path / "x.bvh", character.skeleton)
    writer = BvhWriter(io.StringIO(), frames, frames=3, fps=30.0,
                       translated=frames.animated_translations(translations[:1]))  # fmt: skip
    with pytest.raises(FormatError, match="joints"):
        writer.write(translations[:3, :5], rotations[:3, :5])


def test_a_sampled_clip_in_blocks_is_from_frames_through_save_gltf(motion, tmp_path):
    character, rotations, translations = motion
    sk = character.skeleton
    translations = translations.copy()
    translations[:, 3] = sk.rest_translations[3]  # the root alone moves, as in an export
    clip = Animation.from_frames("take", 24.0, translations, rotations, list(sk.names))
    expected = save_gltf(tmp_path / "whole.glb", character, [clip]).read_bytes()
    for size in BLOCKS:
        builder = SampledClipBuilder("take", 24.0, sk, len(rotations), translated=[0])
        for block in _blocks(len(rotations), size):
            builder.add(rotations[block], translations[block, :1])
        out = save_gltf(tmp_path / f"blocks{size}.glb", character, [builder.clip()])
        assert out.read_bytes() == expected, size


def test_a_sampled_clip_must_get_all_its_frames_and_finite_ones(motion):
    character, rotations, translations = motion
    builder = SampledClipBuilder("take", 30.0, character.skeleton, 10, translated=[0])
    builder.add(rotations[:4], translations[:4, :1])
    with pytest.raises(FormatError, match="4 of 10 frames"):
        builder.clip()
    bad = rotations[4:6].copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(FormatError, match="non-finite"):
        builder.add(bad, translations[4:6, :1])
    with pytest.raises(FormatError, match="more than 10 frames"):
        builder.add(rotations[:7], translations[:7, :1])
