"""The streaming export (issue 10): a take is decoded, posed and written block by block, and
writes the bytes the whole-take export wrote.

Three checks of "the same bytes": exports of the same take with any pose block size and any
MCAP chunking are identical; an export equals what the whole-array writers make of the
whole take's poses (`decode_take` + `take_poses` + `save_bvh` / `Animation.from_frames` +
`save_gltf`, the path export took before it streamed); and a few small exports still have
the SHA-256 the whole-take export (commit 2bc9f2b) gave them. A deliberate change of the
pipeline's numbers changes those hashes: regenerate them then, and say so.
"""

from __future__ import annotations

import hashlib
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from device.recording import Take, decode_take
from rig.errors import FormatError, RigError
from rig.session import export_take
from rig.session.poses import frame_times_ns, take_channels, take_poses
from tests.support.synth import write_humanoid_take, write_reboot_take, write_take

FPS = 30.0
KINDS = (".bvh", ".glb", ".csv")

# sha256 of the whole-take export (2bc9f2b) of `write_take()` and `write_humanoid_take(2 s)`
GOLDEN = {
    ("take", ".bvh", True): "2c1588a5ce1309ef43145b10e60dca2cfdd890dab60d374e0a3bc2edc81a6823",
    ("take", ".bvh", False): "1e1ec9a2e3c8879a7a2e08faacc5b468fe0cb3e38834f81e009add79a298a454",
    ("take", ".csv", True): "bc0b7c79cf756dd976b6fa05a4af03ea779db7a0ab6135c56de7be7ebd9e7881",
    ("take", ".csv", False): "a1637e3e53df62085256a7f847cc86ae5d2977b8ef20a6e3f49f329ed5fb3f9b",
    ("humanoid", ".bvh", True): "803f2ca5056f27c905f0937a51c377a5ce583e78285211303a509d3d8eb53175",
    ("humanoid", ".bvh", False): "7ac8a90604574d9a60ecdf5714c8034560478e18eb1c1cd025f533c19391e4da",
    ("humanoid", ".csv", True): "20b83fc6073648f0cd88943cea5a088a285922efbc82df1e3f0f300106c95734",
}


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def takes(tmp_path_factory) -> dict[str, Path]:
    """Takes with what the streaming has to carry across blocks and pieces: a topology
    change (3 then 4 channels: a new CSV column), the humanoid with pins and grounding, a
    take sampled at 50 Hz (exported at 120 fps frames share samples), a device reboot with
    the same topology (the pipeline's state continues) and one with it sent again, and a
    take cut in half (a recorder that was killed)."""
    folder = tmp_path_factory.mktemp("streaming")
    paths = {name: folder / f"{name}.mcap" for name in
             ("take", "humanoid", "slow", "reboot", "reboot_topology", "cut")}  # fmt: skip
    write_take(paths["take"])
    write_humanoid_take(paths["humanoid"], 2.0)
    write_humanoid_take(paths["slow"], 3.0, rate_hz=50)
    write_reboot_take(paths["reboot"], 1500)
    write_reboot_take(paths["reboot_topology"], 1500, resend_topology=True)
    data = paths["humanoid"].read_bytes()
    paths["cut"].write_bytes(data[: int(len(data) * 0.6)])
    return paths


def test_the_bytes_are_the_whole_take_exports(takes, tmp_path):
    for (name, suffix, filtered), digest in GOLDEN.items():
        out = tmp_path / f"{name}-{filtered}{suffix}"
        export_take(takes[name], out, fps=FPS, use_filter=filtered, progress=False)
        assert _digest(out) == digest, (name, suffix, filtered)


@pytest.mark.parametrize("name", ["take", "humanoid", "reboot", "reboot_topology", "cut"])
def test_any_block_size_writes_the_same_bytes(takes, tmp_path, name):
    for suffix in KINDS:
        for filtered in (True, False):
            digests = set()
            for block_frames in (1, 7, 256, 100_000):
                out = tmp_path / str(block_frames) / f"clip{suffix}"  # the clip's name: clip
                out.parent.mkdir(exist_ok=True)
                export_take(
                    takes[name], out, fps=FPS, use_filter=filtered, block_frames=block_frames,
                    progress=False,
                )  # fmt: skip
                digests.add(_digest(out))
            assert len(digests) == 1, (name, suffix, filtered)


def test_frames_that_share_a_sample_across_blocks_write_the_same_bytes(takes, tmp_path):
    # 50 Hz samples at 120 fps: most block boundaries fall between frames of one sample
    for suffix in KINDS:
        digests = set()
        for block_frames in (1, 5, 256):
            out = tmp_path / str(block_frames) / f"clip{suffix}"
            out.parent.mkdir(exist_ok=True)
            export_take(takes["slow"], out, fps=120.0, block_frames=block_frames, progress=False)
            digests.add(_digest(out))
        assert len(digests) == 1, suffix


def test_the_take_s_chunking_changes_no_byte(tmp_path):
    # the same frames in MCAP chunks of 2 KiB and of 4 MiB: other decoder pieces, same export
    small, large = tmp_path / "small.mcap", tmp_path / "large.mcap"
    write_humanoid_take(small, 2.0, chunk_size=2048)
    write_humanoid_take(large, 2.0, chunk_size=4 << 20)
    with Take.open(small) as a, Take.open(large) as b:
        assert len(a.chunks) > 10 * len(b.chunks)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for suffix in KINDS:
        one = export_take(small, tmp_path / "a" / f"clip{suffix}", fps=FPS, progress=False)
        two = export_take(large, tmp_path / "b" / f"clip{suffix}", fps=FPS, progress=False)
        assert _digest(one.path) == _digest(two.path), suffix


def _whole_take_export(take_path: Path, out: Path, fps: float, use_filter: bool) -> None:
    """What export wrote before it streamed: the whole take decoded, posed, then written by
    the whole-array writers."""
    from rig.animation import Animation
    from rig.formats import save_bvh, save_gltf
    from rig.session.character import load_take_character
    from rig.session.settings import take_settings

    with Take.open(take_path) as take:
        start, end = take.start_ns, take.end_ns
        decoded = decode_take(take, start, end + 1)
        frame_ns = frame_times_ns(start, end, fps)
        keys, names = take_channels(decoded, dict(take_settings(take).module_names))
        char, _ = load_take_character(None, take)
        poses = take_poses(char, take, decoded, frame_ns, keys, use_filter=use_filter)
    times_s = (frame_ns - start) / 1e9
    if out.suffix == ".csv":
        with open(out, "w", encoding="utf-8", newline="") as f:
            f.write(",".join(["time_s", *names]) + "\n")
            for t, row in zip(times_s, poses.angles, strict=True):
                cells = ["" if np.isnan(v) else repr(float(v)) for v in row]
                f.write(f"{t:.6f}," + ",".join(cells) + "\n")
        return
    sk = char.skeleton
    translations = np.broadcast_to(sk.rest_translations, (len(frame_ns), sk.num_joints, 3)).copy()
    translations[:, int(np.flatnonzero(sk.parents < 0)[0])] = poses.root_translation
    if out.suffix == ".bvh":
        save_bvh(out, sk, (translations, poses.local_rotations), fps=fps)
    else:
        clip = Animation.from_frames(
            out.stem, fps, translations, poses.local_rotations, list(sk.names)
        )
        save_gltf(out, char, [clip])


@pytest.mark.parametrize("name", ["take", "humanoid", "reboot", "cut"])
def test_the_stream_writes_what_the_whole_take_writers_write(takes, tmp_path, name):
    for suffix in KINDS:
        for filtered in (True, False):
            streamed = tmp_path / "streamed" / f"clip{suffix}"
            whole = tmp_path / "whole" / f"clip{suffix}"
            streamed.parent.mkdir(exist_ok=True)
            whole.parent.mkdir(exist_ok=True)
            export_take(
                takes[name], streamed, fps=FPS, use_filter=filtered, block_frames=50,
                progress=False,
            )  # fmt: skip
            _whole_take_export(takes[name], whole, FPS, filtered)
            assert streamed.read_bytes() == whole.read_bytes(), (name, suffix, filtered)


def test_a_new_topology_s_columns_are_added_to_the_earlier_rows(takes, tmp_path):
    out = export_take(takes["take"], tmp_path / "t.csv", fps=FPS, progress=False).path
    lines = out.read_text(encoding="utf-8").splitlines()
    width = lines[0].count(",")
    # time, the 3 modules of the first topology, then the 4th module the second one adds
    assert width == 4 and lines[0].split(",")[4].startswith("bend-00000203/")
    assert all(line.count(",") == width for line in lines)
    first, last = lines[1].split(","), lines[-1].split(",")
    assert all(first[1:4]) and first[4] == ""  # no 4th channel yet: an empty cell
    assert all(last[1:5])


def test_a_damaged_take_exports_what_was_recovered(takes, tmp_path):
    whole = export_take(takes["humanoid"], tmp_path / "whole.bvh", fps=FPS, progress=False)
    cut = export_take(takes["cut"], tmp_path / "cut.bvh", fps=FPS, progress=False)
    assert cut.damage and "damaged" in cut.damage and not whole.damage
    assert 0 < cut.frames < whole.frames
    # the frames of the recovered part are those of the intact take's export
    head = whole.path.read_text().splitlines()
    lines = cut.path.read_text().splitlines()
    motion = head.index("MOTION")
    assert lines[:motion] == head[:motion]
    assert lines[motion + 3 :] == head[motion + 3 : motion + 3 + cut.frames]


def test_a_take_without_samples_writes_nothing_and_keeps_an_older_file(tmp_path):
    from device.recording import SessionWriter
    from tests.support.synth import hello_payload, humanoid_topology_payloads

    path = tmp_path / "empty.mcap"
    writer = SessionWriter(path, metadata={"character": {"path": "default"}})
    writer.add_frame(hello_payload(), 1_000_000_000)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, 1_001_000_000)
    writer.close()
    for suffix in KINDS:
        out = tmp_path / f"old{suffix}"
        out.write_bytes(b"an older export")
        with pytest.raises(FormatError, match="no samples"):
            export_take(path, out, fps=FPS, progress=False)
        assert out.read_bytes() == b"an older export"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "empty.mcap", "old.bvh", "old.csv", "old.glb"
    ]  # fmt: skip


def test_an_unwritable_output_is_a_clear_error(takes, tmp_path):
    out = tmp_path / "folder.bvh"
    out.mkdir()  # a folder where the file should go: the rename onto it fails
    with pytest.raises(RigError, match="cannot write the export"):
        export_take(takes["take"], out, fps=FPS, progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["folder.bvh"]


def _export_peak_bytes(take: Path, out: Path) -> int:
    tracemalloc.start()
    try:
        export_take(take, out, fps=FPS, progress=False)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("suffix", KINDS)
def test_export_memory_does_not_grow_with_the_take(tmp_path, suffix):
    # Python-allocated memory (numpy's arrays included) at its peak, after a first export
    # made what is made once (the character): a take 5x as long needs about the same,
    # beside the glTF keys of its frames (22 samplers of 16 bytes a frame, and the times)
    short, long = tmp_path / "short.mcap", tmp_path / "long.mcap"
    write_humanoid_take(short, 12.0)
    write_humanoid_take(long, 60.0)
    export_take(short, tmp_path / f"first{suffix}", fps=FPS, progress=False)
    peak_short = _export_peak_bytes(short, tmp_path / f"short{suffix}")
    peak_long = _export_peak_bytes(long, tmp_path / f"long{suffix}")
    keys = 0 if suffix != ".glb" else int(48 * FPS) * 22 * 16 * 2
    # the whole-take export held every sample's angles and more (48,000 x 31 float64: 12 MB)
    assert peak_long < peak_short + keys + 4e6, (peak_short, peak_long)


def test_a_low_frame_rate_writes_the_same_bytes_with_samples_posed_early(tmp_path):
    # at 2 fps a block of 256 frames spans 128 s of samples: the poser poses the frames it
    # can before the block is full (past 65,536 buffered samples); the bytes do not change
    take = tmp_path / "long.mcap"
    write_humanoid_take(take, 100.0)
    for suffix in (".bvh", ".csv"):
        digests = set()
        for block_frames in (1, 256):
            out = tmp_path / str(block_frames) / f"clip{suffix}"
            out.parent.mkdir(exist_ok=True)
            export_take(take, out, fps=2.0, block_frames=block_frames, progress=False)
            digests.add(_digest(out))
        assert len(digests) == 1, suffix
