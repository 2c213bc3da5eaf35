"""The session commands in subprocesses: good runs work, bad input exits non-zero, no traceback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.support.cli import assert_clean_failure, rig
from tests.support.synth import write_humanoid_take, write_take


@pytest.fixture(scope="module")
def takes(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("cli")
    good = folder / "good.mcap"
    write_take(good)
    humanoid = folder / "humanoid.mcap"
    write_humanoid_take(humanoid, 2.0)
    png = folder / "picture.mcap"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    empty = folder / "empty.mcap"
    empty.write_bytes(b"")
    cut = folder / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    return {"good": good, "humanoid": humanoid, "png": png, "empty": empty, "cut": cut,
            "folder": folder}  # fmt: skip


def test_session_info_text_and_json(takes):
    result = rig("session", "info", str(takes["good"]))
    assert result.returncode == 0, result.stderr
    assert "duration    2.999 s" in result.stdout
    assert "topologies  2" in result.stdout and "jump" in result.stdout
    assert "health      ok" in result.stdout
    result = rig("session", "info", str(takes["good"]), "--json")
    info = json.loads(result.stdout)
    assert info["sample_count"] == 3000
    assert info["sample_rate_hz"] == pytest.approx(1000, rel=1e-3)
    assert [c["generation"] for c in info["topology_changes"]] == [1, 2]
    assert info["markers"] == [{"time_s": 1.499, "label": "jump"}]
    assert info["gaps"] == []
    assert info["health"]["recovered"] is False


def test_session_info_reports_a_recovered_file(takes):
    # A damaged take: the report of what was recovered, one warning line, exit status 0 (a
    # recoverable take is no failure for a script looping over takes).
    result = rig("session", "info", str(takes["cut"]), "--json")
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert result.stderr.startswith("rig: warning:") and result.stderr.count("\n") == 1
    assert "damaged take" in result.stderr and str(takes["cut"]) in result.stderr
    info = json.loads(result.stdout)
    assert info["health"]["recovered"] is True
    assert 0 < info["health"]["recovered_bytes"] < info["health"]["file_bytes"]
    assert 0 < info["sample_count"] < 3000
    text = rig("session", "info", str(takes["cut"]))
    assert text.returncode == 0 and "RECOVERED" in text.stdout


def test_a_damaged_take_still_exports_with_a_warning(takes):
    out = takes["folder"] / "cut.csv"
    result = rig("export", str(takes["cut"]), "-o", str(out))
    assert result.returncode == 0, result.stderr
    assert "wrote" in result.stdout and out.stat().st_size > 0
    assert result.stderr.startswith("rig: warning:") and "damaged" in result.stderr


def test_a_take_cut_before_its_first_frame_is_a_clear_error(takes):
    head = takes["folder"] / "head.mcap"
    head.write_bytes(takes["good"].read_bytes()[:100])
    assert_clean_failure(rig("session", "info", str(head)), "nothing", str(head))
    assert_clean_failure(rig("export", str(head), "-o", str(takes["folder"] / "h.csv")), "no")


def test_export_argument_errors_are_one_clear_line(takes):
    take, folder = str(takes["humanoid"]), takes["folder"]
    for args, word in [
        (("--trim", "5:1"), "after the start"),
        (("--trim", "5:9"), "nothing left"),
        (("--fps", "-3"), "fps"),
        (("--character", str(folder / "nope.glb")), "no such file"),
    ]:
        result = rig("export", take, "-o", str(folder / "x.bvh"), *args)
        assert_clean_failure(result, word)
        assert result.stderr.count("\n") == 1, result.stderr


@pytest.mark.parametrize(
    ("name", "word"), [("png", "PNG"), ("empty", "empty"), ("missing", "no such")]
)
def test_bad_files_fail_cleanly_in_every_command(takes, name, word):
    path = str(takes["folder"] / "missing.mcap") if name == "missing" else str(takes[name])
    out = str(takes["folder"] / "out.csv")
    assert_clean_failure(rig("session", "info", path), word)
    assert_clean_failure(rig("export", path, "-o", out), word)
    assert_clean_failure(rig("play", path, "--offscreen", "--frames", "2"), word)


def test_export_commands(takes):
    folder = takes["folder"]
    for name in ("anim.bvh", "anim.glb", "angles.csv"):
        result = rig("export", str(takes["humanoid"]), "-o", str(folder / name), "--fps", "24")
        assert result.returncode == 0, result.stderr
        assert "wrote" in result.stdout
        assert (folder / name).stat().st_size > 0
    result = rig("export", str(takes["humanoid"]), "-o", str(folder / "t.csv"), "--trim", "0.5:1")
    assert result.returncode == 0, result.stderr
    assert len((folder / "t.csv").read_text().splitlines()) == 1 + 16  # 0.5 .. 1.0 s at 30 fps
    assert_clean_failure(rig("export", str(takes["humanoid"]), "-o", str(folder / "x.fbx")), "fbx")
    assert_clean_failure(
        rig("export", str(takes["humanoid"]), "-o", str(folder / "x.csv"), "--trim", "oops"), "trim"
    )
    assert_clean_failure(
        rig("export", str(takes["humanoid"]), "-o", str(folder / "x.glb"), "--character",
            str(folder / "nope.glb")),
    )  # fmt: skip


def test_record_arguments_are_checked(takes):
    folder = takes["folder"]
    assert_clean_failure(rig("record", "-o", str(folder / "r.mcap")), "--mock")
    assert_clean_failure(rig("record", "--mock", "-o", str(folder / "r.txt")), ".mcap")
    assert_clean_failure(rig("record", "--mock", "-o", str(folder / "no" / "r.mcap")), "folder")
    result = rig("record", "/dev/no-such-armature", "-o", str(folder / "r.mcap"), timeout=60)
    assert_clean_failure(result, "no-such-armature")
    assert not (folder / "r.mcap").exists()  # nothing recorded, nothing left behind


def test_play_offscreen_writes_a_video(takes):
    video = takes["folder"] / "play.mp4"
    result = rig(
        "play", str(takes["humanoid"]), "--offscreen", "--frames", "20", "--size", "160x120",
        "--video", str(video), "--speed", "2", timeout=180,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert video.stat().st_size > 0
    assert "rig play: 20 frames" in result.stderr
    assert_clean_failure(
        rig("play", str(takes["humanoid"]), "--speed", "0", "--offscreen"), "speed"
    )


def test_record_mock_then_info_and_export(takes):
    folder = takes["folder"]
    take = folder / "mock.mcap"
    result = rig("record", "--mock", "-o", str(take), "--duration", "1.5", "--marker-key",
                 stdin="first\n\n", timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "wrote" in result.stderr
    info = json.loads(rig("session", "info", str(take), "--json").stdout)
    assert info["health"]["recovered"] is False
    assert info["sample_count"] > 150
    # 1 kHz asked; a loaded machine slows the simulated firmware (it then flags OVERRUN)
    assert 100 < info["sample_rate_hz"] < 1100
    assert info["topology_changes"] and info["topology_changes"][0]["channels"] == 31
    assert info["hello"]["device_name"]
    assert [m["label"] for m in info["markers"]] == ["first", "marker 2"]
    assert info["character"]["path"] == "default"
    result = rig("export", str(take), "-o", str(folder / "mock.glb"))
    assert result.returncode == 0, result.stderr
    result = rig("export", str(take), "-o", str(folder / "mock.csv"))
    assert result.returncode == 0, result.stderr
    header = (folder / "mock.csv").read_text().splitlines()[0].split(",")
    assert len(header) == 1 + 31
    assert any(name.startswith("l_elbow-") for name in header)  # the assembly's names


def test_play_uses_the_pins_the_take_was_recorded_with(tmp_path, monkeypatch):
    """`rig play` builds its pipeline with the recorded IK pins and grounding, as `rig export`
    does, so a replay shows the pose the animator saw."""
    import rig.live
    from rig.cli import main

    take = tmp_path / "pinned.mcap"
    ik = {
        "ground": False,
        "pins": {"l_hand": {"joint": "l_hand", "target": [0.4, 1.2, 0.2], "enabled": True}},
    }
    write_humanoid_take(take, 1.0, metadata={"character": {"path": "default"}, "ik": ik})
    built = []
    real = rig.live.LivePipeline

    def capture(*args, **kwargs):
        built.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(rig.live, "LivePipeline", capture)
    assert main(["play", str(take), "--offscreen", "--frames", "3", "--size", "160x120"]) == 0
    (kwargs,) = built
    assert kwargs["ground"] is False
    assert set(kwargs["pins"]) == {"l_hand"}
    assert kwargs["pins"]["l_hand"].joint == "l_hand" and kwargs["pins"]["l_hand"].enabled
    np.testing.assert_allclose(kwargs["pins"]["l_hand"].target, [0.4, 1.2, 0.2])
