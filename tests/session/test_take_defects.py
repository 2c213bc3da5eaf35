"""Issue 8, the take items: a killed take is healthy enough for `rig session info` (exit 0) and
`rig session repair` gives it a summary (14); `rig export` exports what was seen, the recorded
One Euro filter, by default (17); wrong-typed take metadata is a clear error or a warning,
never a traceback and never lost samples (10); an embedded character never reads a file
outside the take (7)."""

from __future__ import annotations

import base64
import hashlib
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from device.messages import MessageType, decode_message
from device.recording import SessionWriter, Take
from rig.session import recorded_metadata
from tests.session.helpers import bvh_positions, live_pipeline_positions
from tests.session.test_crash_safety import _kill_once
from tests.support.cli import assert_clean_failure, rig
from tests.support.synth import (
    hello_payload,
    humanoid_sample_block,
    humanoid_topology_payloads,
    write_humanoid_take,
    write_take,
)

FPS = 30.0
SAMPLE = MessageType.SAMPLE


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---------------------------------------------------------------------------------------------
# 14: a killed recorder's take: info exits 0, repair writes a summary and indexes


@pytest.fixture(scope="module")
def killed_take(tmp_path_factory) -> Path:
    """The take of a recorder process killed with SIGKILL 0.6 s into recording."""
    folder = tmp_path_factory.mktemp("killed")
    _, _, take = _kill_once(folder, 0, 0.6)
    with take:
        assert take.recovery.recovered and take.chunks  # no summary, frames to recover
    return take.path


def test_info_on_a_killed_take_exits_0_with_the_health_line(killed_take):
    result = rig("session", "info", str(killed_take))
    assert result.returncode == 0, result.stderr
    assert "health      RECOVERED:" in result.stdout
    assert "rig session repair" in result.stdout
    assert result.stderr.startswith("rig: warning:") and result.stderr.count("\n") == 1
    info = json.loads(rig("session", "info", str(killed_take), "--json").stdout)
    assert info["health"]["recovered"] is True and info["sample_count"] > 100


def _recovered_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with Take.open(path) as take:
        return [(take.channels[cid], t, data) for cid, t, data in take.iter_messages()]


def test_repair_rewrites_a_killed_take_for_seeking_readers(killed_take):
    from mcap.reader import SeekingReader, make_reader

    before = _digest(killed_take)
    expected = _recovered_messages(killed_take)
    with Take.open(killed_take) as take:
        chunks = len(take.chunks)
        metadata, attachments = dict(take.metadata), dict(take.attachments)
    assert sum(1 for topic, _, p in expected if p[0] == MessageType.SAMPLE) > 100

    result = rig("session", "repair", str(killed_take))
    assert result.returncode == 0, result.stderr
    out = killed_take.with_name(killed_take.stem + ".repaired.mcap")
    assert f"wrote {out}" in result.stdout
    assert _digest(killed_take) == before  # the damaged original is left as it was

    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert isinstance(reader, SeekingReader)
        summary = reader.get_summary()
        # the seeking reader reads through the chunk index only when the summary has one
        assert summary is not None and len(summary.chunk_indexes) == chunks
        assert summary.statistics.message_count == len(expected)
        assert summary.statistics.chunk_count == chunks
        assert {a.name for a in summary.attachment_indexes} == set(attachments)
        assert {m.name for m in summary.metadata_indexes} == set(metadata)
        for index in summary.chunk_indexes:  # each index points at a chunk record
            f.seek(index.chunk_start_offset)
            assert f.read(1) == bytes([6])
        got = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages()]
        assert got == sorted(expected, key=lambda m: m[1])  # log-time order, every message
        in_file_order = [
            (ch.topic, m.log_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
        assert in_file_order == expected
    with Take.open(out) as repaired:
        assert repaired.recovery.complete
        assert repaired.metadata == metadata and repaired.attachments == attachments


def test_repair_with_an_output_never_overwrites(killed_take, tmp_path):
    out = tmp_path / "fixed.mcap"
    assert rig("session", "repair", str(killed_take), "-o", str(out)).returncode == 0
    assert _recovered_messages(out) == _recovered_messages(killed_take)
    written = _digest(out)
    again = rig("session", "repair", str(killed_take), "-o", str(out))
    assert_clean_failure(again, "already exists", str(out))
    assert again.returncode == 2 and _digest(out) == written
    itself = rig("session", "repair", str(killed_take), "-o", str(killed_take))
    assert_clean_failure(itself, "the take being repaired")
    assert [p.name for p in tmp_path.iterdir()] == ["fixed.mcap"]  # no temporary left


def test_repairing_an_intact_take_writes_nothing(tmp_path):
    good = tmp_path / "good.mcap"
    write_take(good, samples=300)
    before = _digest(good)
    result = rig("session", "repair", str(good))
    assert result.returncode == 0, result.stderr
    assert "nothing to repair" in result.stdout and not result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.mcap"]
    assert _digest(good) == before


def test_repairing_garbage_is_a_clear_error(tmp_path):
    good = tmp_path / "good.mcap"
    write_take(good, samples=300)
    files = {
        "png.mcap": b"\x89PNG\r\n\x1a\n" + bytes(64),
        "noise.mcap": bytes(np.random.default_rng(8).integers(0, 256, 4096, dtype=np.uint8)),
        "empty.mcap": b"",
        "head.mcap": good.read_bytes()[:100],  # cut before its first chunk
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    for name in [*files, "missing.mcap"]:
        result = rig("session", "repair", str(tmp_path / name))
        assert result.returncode == 2, (name, result)
        assert_clean_failure(result, str(tmp_path / name))
        assert result.stderr.count("\n") == 1
    assert not list(tmp_path.glob("*.repaired.mcap"))


# ---------------------------------------------------------------------------------------------
# 17: `rig export` exports what was seen: the recorded One Euro filter by default

RECORDED_FILTER = {"min_cutoff": 0.3, "beta": 0.05, "d_cutoff": 1.0, "enabled": True}


def _filter_take(path: Path, filters: dict | None) -> Path:
    write_humanoid_take(path, 2.0, metadata=recorded_metadata(filters=filters))
    return path


def _samples(path: Path):
    """(topology, host times (N,), device times (N,) us, angles (N, C)) decoded one message
    at a time with device.messages (no rig.session code)."""
    from device.topology import TopologyAssembler

    with Take.open(path) as take:
        assembler = TopologyAssembler()
        topology = None
        for payload in take.topologies[0].frames:
            topology = assembler.feed(decode_message(payload)) or topology
        frames = [(t, decode_message(p)) for t, p in take.iter_frames() if p[0] == SAMPLE]
        start, end = take.start_ns, take.end_ns
    counts = np.array([m.counts for _, m in frames], np.uint16)
    return (
        topology,
        np.array([t for t, _ in frames], np.int64),
        np.array([m.device_time_us for _, m in frames], np.int64),
        topology.counts_to_radians(counts),
        start,
        end,
    )


def _frame_times(start: int, end: int) -> np.ndarray:
    count = int(np.floor((end - start) / 1e9 * FPS + 1e-6)) + 1
    return start + np.round(np.arange(count) / FPS * 1e9).astype(np.int64)


def _oracle_csv(path: Path, filters: dict | None) -> np.ndarray:
    """(T, C) the angles the viewer showed at each frame: every sample through a One Euro
    filter with `filters` (None: unfiltered) at the device's rate, newest at each frame."""
    from rig.filters import OneEuroFilter

    _, host, device_us, angles, start, end = _samples(path)
    shown = angles.copy()
    if filters is not None:
        one_euro = OneEuroFilter(angles.shape[1], filters["min_cutoff"], filters["beta"])
        for i in range(len(angles)):
            shown[i] = one_euro.step(angles[i], device_us[i] * 1e-6)
    index = np.clip(np.searchsorted(host, _frame_times(start, end), side="right") - 1, 0, None)
    return shown[index]


def _csv(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1)[:, 1:]


def test_export_default_is_the_recorded_filter_and_no_filter_is_raw(tmp_path):
    take = _filter_take(tmp_path / "take.mcap", RECORDED_FILTER)
    runs = {}
    for name, args in (("default", ()), ("filter", ("--filter",)), ("raw", ("--no-filter",))):
        out = tmp_path / f"{name}.csv"
        result = rig("export", str(take), "-o", str(out), *args)
        assert result.returncode == 0, result.stderr
        runs[name] = _csv(out)
    filtered, raw = _oracle_csv(take, RECORDED_FILTER), _oracle_csv(take, None)
    np.testing.assert_allclose(runs["default"], filtered, atol=1e-12)
    np.testing.assert_array_equal(runs["filter"], runs["default"])  # --filter: the default
    np.testing.assert_allclose(runs["raw"], raw, atol=1e-12)
    assert np.abs(filtered - raw).max() > 0.01  # the filter is visible in the export
    # the recorded parameters, not the filter's defaults
    defaults = {"min_cutoff": 1.0, "beta": 1.5}
    assert np.abs(runs["default"] - _oracle_csv(take, defaults)).max() > 1e-3


def test_export_default_follows_the_recorded_filter_state(tmp_path):
    from rig.session import export_take

    off = _filter_take(tmp_path / "off.mcap", {**RECORDED_FILTER, "enabled": False})
    result = export_take(off, tmp_path / "off.csv", fps=FPS, progress=False)
    assert not result.filtered
    np.testing.assert_allclose(_csv(tmp_path / "off.csv"), _oracle_csv(off, None), atol=1e-12)
    # not recorded (an older take): the viewer starts with the default filter on
    unrecorded = _filter_take(tmp_path / "unrecorded.mcap", None)
    result = export_take(unrecorded, tmp_path / "unrecorded.csv", fps=FPS, progress=False)
    assert result.filtered
    expected = _oracle_csv(unrecorded, {"min_cutoff": 1.0, "beta": 1.5})
    np.testing.assert_allclose(_csv(tmp_path / "unrecorded.csv"), expected, atol=1e-12)


def _filtered_pipeline_positions(path: Path, character, filters: dict) -> np.ndarray:
    """Joint world positions (T, J, 3) of a `LivePipeline` fed every sample through its
    sample listener (as the driver's reader thread does live and in `rig play`), with the
    recorded filter, read once per frame."""
    from device.records import Sample
    from rig.live import LivePipeline
    from tests.support.fake_driver import ScriptedDriver

    topology, host, device_us, angles, start, end = _samples(path)
    with Take.open(path) as take:
        messages = [decode_message(p) for _, p in take.iter_frames() if p[0] == SAMPLE]

    driver = ScriptedDriver(topology)  # deliver(): to the listener, as the driver's reader
    pipeline = LivePipeline(
        character, driver, calibration=False, filter_enabled=True,
        min_cutoff=filters["min_cutoff"], beta=filters["beta"],
    )  # fmt: skip
    frames = _frame_times(start, end)
    out = np.empty((len(frames), character.skeleton.num_joints, 3))
    delivered = 0
    for f, t in enumerate(frames):
        stop = max(1, int(np.searchsorted(host, t, side="right")))
        for i in range(delivered, stop):
            m = messages[i]
            driver.deliver(
                Sample(
                    sequence=m.sequence,
                    device_time_us=m.device_time_us,
                    host_time_ns=int(host[i]),
                    topology_generation=m.topology_generation,
                    counts=np.array(m.counts, np.uint16),
                    angles=angles[i],
                    faults=np.array(m.faults, bool),
                    flags=m.flags,
                )
            )
        delivered = max(delivered, stop)
        out[f] = pipeline.update(int(t)).joint_world[:, :3, 3]
    pipeline.close()
    return out


def test_exported_bvh_is_the_filtered_pose_the_viewer_showed(tmp_path):
    from rig.formats import default_character
    from rig.session import export_take

    take = _filter_take(tmp_path / "take.mcap", RECORDED_FILTER)
    character = default_character()
    names = character.skeleton.names
    result = export_take(take, tmp_path / "seen.bvh", fps=FPS, progress=False)
    export_take(take, tmp_path / "raw.bvh", fps=FPS, use_filter=False, progress=False)
    seen = _filtered_pipeline_positions(take, character, RECORDED_FILTER)
    raw, size = live_pipeline_positions(take, character, FPS, calibration=False,
                                        filter_enabled=False)  # fmt: skip
    got = bvh_positions(tmp_path / "seen.bvh", names, result.frames)
    assert np.abs(got - seen).max() <= 1e-6 * size
    assert np.abs(bvh_positions(tmp_path / "raw.bvh", names, result.frames) - raw).max() <= (
        1e-6 * size
    )
    assert np.abs(seen - raw).max() > 0.005  # more than 5 mm apart somewhere: it matters


# ---------------------------------------------------------------------------------------------
# 10: wrong-typed take metadata


def _humanoid_take(path: Path, metadata: dict, attachments: dict | None = None) -> Path:
    writer = SessionWriter(path, metadata=metadata, attachments=attachments)
    t0 = 10**10
    writer.add_frame(hello_payload(), t0 - 2)
    for p in humanoid_topology_payloads():
        writer.add_frame(p, t0 - 1)
    writer.add_frame_block(humanoid_sample_block(0, 1000), t0 + np.arange(1000) * 10**6)
    writer.close()
    return path


@pytest.mark.parametrize(
    "character", [7, {"path": 7, "name": "hero"}, {"path": "/tmp/he\0ro.glb"}, ["hero.glb"]]
)
def test_a_wrong_typed_character_is_one_clear_error(tmp_path, character):
    take = _humanoid_take(tmp_path / "take.mcap", {"character": character})
    result = rig("export", str(take), "-o", str(tmp_path / "x.csv"))
    assert_clean_failure(result, str(take), "metadata key 'character' must be", "--character")
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert not (tmp_path / "x.csv").exists()
    play = rig("play", str(take), "--offscreen", "--frames", "2")
    assert_clean_failure(play, "metadata key 'character' must be")
    # the samples are not lost: another character exports them, info still reports the take
    ok = rig("export", str(take), "-o", str(tmp_path / "x.csv"), "--character", "default")
    assert ok.returncode == 0, ok.stderr
    assert len(_csv(tmp_path / "x.csv")) == 30
    info = rig("session", "info", str(take))
    assert info.returncode == 0, info.stderr
    assert "metadata    " in info.stdout and "'character'" in info.stdout


BAD_SETTINGS = {
    "character": {"path": "default", "name": 7},
    "filters": {"enabled": "yes", "min_cutoff": 0, "beta": -1, "d_cutoff": "fast"},
    "ik": {
        "ground": "no",
        "pins": {
            "l_foot": {"joint": "l_foot", "target": "floor"},
            "r_foot": {"joint": "r_foot", "target": "floor", "chain_length": "two"},
        },
    },
    "mapping": {"text": 5, "source": 6, "module_names": ["spine"]},
    "calibration": {"toml": "[modules.0x1]\naxes = 3"},
}


def test_wrong_typed_optional_settings_are_left_out_with_a_warning(tmp_path):
    bad = _humanoid_take(tmp_path / "bad.mcap", BAD_SETTINGS)
    # the same take without the bad settings (and with the one good pin of the bad take)
    good_pin = {"l_foot": {"joint": "l_foot", "target": "floor"}}
    clean = _humanoid_take(
        tmp_path / "clean.mcap",
        {"character": {"path": "default"}, "ik": {"pins": good_pin, "ground": True}},
    )
    for suffix in (".csv", ".bvh"):
        result = rig("export", str(bad), "-o", str(tmp_path / f"bad{suffix}"))
        assert result.returncode == 0, result.stderr
        assert "Traceback" not in result.stderr
        lines = result.stderr.splitlines()
        assert lines and all(line.startswith(f"rig: warning: {bad}: ") for line in lines)
        for key in ("character.name", "filters.enabled", "filters.min_cutoff", "filters.beta",
                    "filters.d_cutoff", "ik.ground", "ik.pins.r_foot.chain_length",
                    "mapping.text", "mapping.source", "mapping.module_names"):  # fmt: skip
            assert f"metadata key '{key}'" in result.stderr, key
        assert "the recorded calibration is invalid" in result.stderr
        assert rig("export", str(clean), "-o", str(tmp_path / f"clean{suffix}")).returncode == 0
    # every sample exported, each bad setting replaced by what a take without it gets
    assert (tmp_path / "bad.csv").read_text() == (tmp_path / "clean.csv").read_text()
    assert (tmp_path / "bad.bvh").read_text() == (tmp_path / "clean.bvh").read_text()


def test_play_goes_through_the_checked_settings(tmp_path):
    """`rig play` builds its pipeline from `live_settings` and `recorded_ik`: with wrong-typed
    metadata it gets the defaults, not the bad values (and no TypeError/ValueError)."""
    from rig.formats import default_character
    from rig.live import LivePipeline
    from rig.session import live_settings, load_take_character, recorded_ik

    take_path = _humanoid_take(tmp_path / "bad.mcap", BAD_SETTINGS)
    with Take.open(take_path) as take:
        character, _ = load_take_character(None, take)
        settings = live_settings(take)
        pins, ground = recorded_ik(take, character.skeleton)
    assert settings == {"calibration": False}
    assert set(pins) == {"l_foot"} and pins["l_foot"].chain_length == 2 and ground is True
    LivePipeline(default_character(), None, pins=pins, ground=ground, **settings).close()
    result = rig("play", str(take_path), "--offscreen", "--frames", "2", "--size", "64x48",
                 timeout=180)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "metadata key 'filters.beta'" in result.stderr


def _figure_glb(assets: Path) -> tuple[dict, bytes]:
    """The JSON and BIN chunk of RiggedFigure.glb (a real, skinned, 19-joint character)."""
    data = (assets / "gltf" / "RiggedFigure" / "glTF-Binary" / "RiggedFigure.glb").read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    bin_start = 20 + ((length + 3) & ~3)
    bin_length = struct.unpack_from("<I", data, bin_start)[0]
    return document, data[bin_start + 8 : bin_start + 8 + bin_length]


def _glb(document: dict, binary: bytes) -> bytes:
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    binary += bytes(-len(binary) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text
    body += struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _embedded_take(path: Path, name: str, data: bytes, gone: Path) -> Path:
    """A take recorded with a character file that has since gone; its copy is embedded."""
    metadata = {"character": {"path": str(gone), "name": "figure"}}
    media = "model/gltf-binary" if name.endswith(".glb") else "model/gltf+json"
    return _humanoid_take(path, metadata, {f"character/{name}": (media, data)})


def test_a_nul_in_the_embedded_character_name_still_exports(tmp_path, assets):
    from rig.formats import load_character
    from rig.session import export_take

    document, binary = _figure_glb(assets)
    take = _embedded_take(tmp_path / "take.mcap", "fig\0ure.glb", _glb(document, binary),
                          tmp_path / "figure.glb")  # fmt: skip
    result = export_take(take, tmp_path / "out.glb", fps=FPS, progress=False)
    assert "fig\\x00ure.glb (embedded in the take)" == result.character
    assert len(load_character(tmp_path / "out.glb").skeleton.names) == 19
    cli = rig("export", str(take), "-o", str(tmp_path / "out.bvh"))
    assert cli.returncode == 0, cli.stderr
    assert "\0" not in cli.stdout


# ---------------------------------------------------------------------------------------------
# 7: an embedded character never reads a file outside the take


def _outside_uri_cases(tmp_path: Path, assets: Path) -> dict[str, tuple[str, bytes, bytes]]:
    """name -> (attachment name, embedded file, the secret bytes it points at)."""
    document, binary = _figure_glb(assets)
    # a file outside the take that would load as the figure's buffer, with a secret tail
    secret = binary + b"TOP-SECRET-" + bytes(range(256))
    outside = tmp_path / "private" / "buffer.bin"
    outside.parent.mkdir()
    outside.write_bytes(secret)
    passwd = Path("/etc/passwd").read_bytes() if Path("/etc/passwd").is_file() else b""

    def gltf(uri: str) -> bytes:
        doc = json.loads(json.dumps(document))
        doc["buffers"] = [{"uri": uri, "byteLength": len(binary)}]
        return json.dumps(doc).encode()

    glb_doc = json.loads(json.dumps(document))
    glb_doc["buffers"].append({"uri": str(outside), "byteLength": len(secret)})
    glb_doc["images"] = [{"uri": "../../etc/passwd"}]
    return {
        "relative": ("figure.gltf", gltf("../../etc/passwd"), passwd),
        "absolute": ("figure.gltf", gltf(str(outside)), secret),
        "file-uri": ("figure.gltf", gltf(outside.as_uri()), secret),
        "glb-buffer": ("figure.glb", _glb(glb_doc, binary), secret),
    }


@pytest.mark.parametrize("case", ["relative", "absolute", "file-uri", "glb-buffer"])
def test_an_embedded_character_never_follows_an_outside_uri(tmp_path, assets, case):
    name, data, secret = _outside_uri_cases(tmp_path, assets)[case]
    take = _embedded_take(tmp_path / "take.mcap", name, data, tmp_path / "gone.gltf")
    for out in ("out.glb", "out.bvh", "out.csv"):
        result = rig("export", str(take), "-o", str(tmp_path / out))
        assert_clean_failure(result, str(take), "refers to the file", "self-contained",
                             "--character")  # fmt: skip
        assert result.returncode == 2 and result.stderr.count("\n") == 1
        assert not (tmp_path / out).exists()
        leaked = secret[-64:] if secret else b"root:"
        assert leaked.decode("latin-1") not in result.stderr + result.stdout
    play = rig("play", str(take), "--offscreen", "--frames", "2")
    assert_clean_failure(play, "self-contained")


def test_a_self_contained_embedded_gltf_still_loads(tmp_path, assets):
    from rig.formats import load_character
    from rig.session import export_take

    document, binary = _figure_glb(assets)
    uri = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    document["buffers"] = [{"uri": uri, "byteLength": len(binary)}]
    take = _embedded_take(tmp_path / "take.mcap", "figure.gltf", json.dumps(document).encode(),
                          tmp_path / "gone.gltf")  # fmt: skip
    result = export_take(take, tmp_path / "out.glb", fps=FPS, progress=False)
    assert result.character == "figure.gltf (embedded in the take)"
    assert len(load_character(tmp_path / "out.glb").skeleton.names) == 19
