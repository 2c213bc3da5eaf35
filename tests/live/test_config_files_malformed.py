"""Malformed mapping, calibration and skeleton files: one `rig: error:` line, exit 2.

Issue 8, items 9-11: NaN and infinity (TOML has `nan` and `inf` literals, Python's json reads
`NaN`, `Infinity` and `1e999`), out-of-range numbers, nesting too deep for the parsers and a
wrong type at a key must each give a one-line error naming the file, the key and the value
(never a traceback); `rig calibrate` must write a calibration file that always reads back.

The CLI cases go through `rig.cli.main` (the real commands); the long tables of bad values go
through the loaders those commands call, which is where the checks live.
"""

from __future__ import annotations

import io
import json

import pytest

from rig.calibration import Calibration
from rig.cli import main
from rig.errors import ConfigError
from rig.formats import load_character
from rig.formats.skeleton_file import load_skeleton_file
from rig.mapping_file import load_mapping_file

DEEP_TOML = "a = " + "[" * 5000 + "]" * 5000 + "\n"
DEEP_JSON = '{"joints": ' + "[" * 100000 + "]" * 100000 + "}"


def short_id(value: object) -> str:
    """Readable test ids: some cases are 200 kB of brackets."""
    text = str(value)
    return text if len(text) <= 40 else text[:37] + "..."


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch) -> None:
    monkeypatch.delenv("RIG_DEBUG", raising=False)  # errors are the one-line messages


def cli_error(capsys, argv: list[str]) -> str:
    """Run `rig ARGV`; assert exit 2 and exactly one `rig: error:` line; return that line."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rig: error: "), err
    return lines[0]


# ----------------------------------------------------------------------------- mapping files


@pytest.mark.parametrize(
    "text, expect",
    [
        # item 9: non-finite values
        ("[joints.l_elbow]\ngain = nan\n", ["joints.l_elbow.gain", "nan"]),
        ("[joints.l_elbow]\noffset_deg = inf\n", ["joints.l_elbow.offset_deg", "inf"]),
        ("[device]\nrotation_deg = [0, -inf, 0]\n", ["device.rotation_deg", "-inf"]),
        (
            '[joints.spine]\nchain = ["spine", "chest"]\nweights = [nan, 1]\n',
            ["joints.spine.weights", "nan"],
        ),
        # out of range
        ("[joints.l_elbow]\noffset_deg = 1e308\n", ["joints.l_elbow.offset_deg", "1e+308"]),
        # item 10: deep nesting, wrong types
        ("[joints.l_elbow]\n" + DEEP_TOML.replace("a =", "gain ="), ["nested too deeply"]),
        ('[joints]\nl_elbow = "x"\n', ["joints.l_elbow", "'x'"]),
        ("device = 3\n", ["[device]", "3"]),
    ],
    ids=short_id,
)
def test_rig_view_refuses_a_bad_mapping_file(tmp_path, capsys, text, expect):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    line = cli_error(
        capsys, ["view", "--mock", "--mapping", str(f), "--offscreen", "--frames", "1"]
    )
    assert str(f) in line, line
    for word in expect:
        assert word in line, line


@pytest.mark.parametrize("value", ["nan", "+nan", "-nan", "inf", "+inf", "-inf"])
@pytest.mark.parametrize("key", ["gain", "offset_deg", "limits_deg", "weights", "rotation_deg"])
def test_mapping_refuses_every_non_finite_number(tmp_path, key, value):
    if key == "rotation_deg":
        text = f"[device]\nrotation_deg = [0, {value}, 0]\n"
    elif key == "weights":
        text = f'[joints.spine]\nchain = ["spine", "chest"]\nweights = [1, {value}]\n'
    elif key == "limits_deg":
        text = f"[joints.l_elbow]\nlimits_deg = [-10, {value}]\n"
    else:
        text = f"[joints.l_elbow]\n{key} = [{value}]\n"
    f = tmp_path / "m.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_mapping_file(f)
    msg = str(err.value)
    shown = "nan" if "nan" in value else value.lstrip("+")  # -nan prints as nan
    assert str(f) in msg and key in msg and shown in msg, msg


@pytest.mark.parametrize(
    "line, key",
    [
        ("gain = 1e6", "gain"),
        ("gain = -1000", "gain"),
        ("offset_deg = 361", "offset_deg"),
        ("limits_deg = [-1e300, 10]", "limits_deg"),
        ("weights = [1e308, 1e308]", "weights"),
        ("weights = [-1, 2]", "weights"),
    ],
)
def test_mapping_refuses_out_of_range_numbers(tmp_path, line, key):
    f = tmp_path / "m.toml"
    f.write_text(f'[joints.spine]\nchain = ["spine", "chest"]\n{line}\n')
    with pytest.raises(ConfigError, match=rf"m\.toml:3: joints\.spine\.{key}"):
        load_mapping_file(f)


WRONG_TYPES = ['"s"', "{a = 1}", "[{a = 1}]", "true", "1979-05-27", '[1, "a"]', "[[]]", "[]"]
JOINT_KEYS = ["target", "chain", "weights", "axes", "sign", "offset_deg", "gain", "limits_deg"]


@pytest.mark.parametrize(
    "key, value",
    # a string is the right type for a target (a bone name, checked against the skeleton)
    [(k, v) for k in JOINT_KEYS for v in WRONG_TYPES if (k, v) != ("target", '"s"')],
)
def test_mapping_wrong_type_at_every_key_is_a_config_error(tmp_path, key, value):
    f = tmp_path / "m.toml"
    pre = 'chain = ["spine", "chest"]\n' if key == "weights" else ""
    f.write_text(f"[joints.spine]\n{pre}{key} = {value}\n")
    with pytest.raises(ConfigError) as err:
        load_mapping_file(f)
    assert f"joints.spine.{key}" in str(err.value), err.value


def test_deeply_nested_mapping_file(tmp_path):
    f = tmp_path / "deep.toml"
    f.write_text(DEEP_TOML)
    with pytest.raises(ConfigError, match=rf"{f}: nested too deeply"):
        load_mapping_file(f)


# ----------------------------------------------------------------------------- calibration files


@pytest.mark.parametrize(
    "text, expect",
    [
        ('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [nan]\n', ["offsets_rad", "nan"]),
        ('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [-inf]\n', ["offsets_rad", "-inf"]),
        ('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [1e308]\n', ["offsets_rad", "1e+308"]),
        ('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [true]\n', ["offsets_rad", "True"]),
        ("version = " + DEEP_TOML[4:], ["nested too deeply"]),
        ('modules = "x"\n', ["'modules'", "'x'"]),
        ("[modules]\n0x6F = 3\n", ["modules.0x6F", "3"]),
        ('[modules.0x6F]\naxes = "X"\noffsets_rad = [0.0]\n', ["modules.0x6F.axes", "'X'"]),
        ('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [0.0]\ncharacter = 5\n', ["character"]),
        ("version = true\n", ["version", "True"]),
    ],
    ids=short_id,
)
def test_rig_calibrate_refuses_a_bad_calibration_file(cfg, capsys, text, expect):
    cfg.mkdir(parents=True)
    f = cfg / "calibration.toml"
    f.write_text(text)
    line = cli_error(capsys, ["calibrate", "--mock", "--yes", "--samples", "3"])
    assert f"calibration file {f}" in line and "rig calibrate" in line, line
    for word in expect:
        assert word in line, line
    assert f.read_text() == text  # not overwritten


def test_rig_calibrate_refuses_a_bad_output_file(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [inf]\n')
    line = cli_error(capsys, ["calibrate", "--mock", "--yes", "--output", str(f)])
    assert str(f) in line and "modules.0x6F.offsets_rad" in line and "inf" in line, line


def test_rig_view_refuses_a_bad_stored_calibration(cfg, capsys):
    cfg.mkdir(parents=True)
    (cfg / "calibration.toml").write_text('[modules.0x6F]\naxes = ["X"]\noffsets_rad = [nan]\n')
    line = cli_error(capsys, ["view", "--mock", "--offscreen", "--frames", "1"])
    assert "calibration.toml" in line and "offsets_rad" in line and "nan" in line, line


BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.033333
0 0 0 0 0 0 0 0 0
"""


def test_calibrate_with_a_backslash_and_a_quote_in_the_character_name(
    tmp_path, cfg, capsys, monkeypatch
):
    """Item 11: the file used to be written by hand, and `\\i` is not a TOML escape, so every
    later command failed until the file was deleted."""
    character = tmp_path / 'we\\ird "hero\'s".bvh'
    character.write_text(BVH)
    args = ["calibrate", "--mock", "--yes", "--samples", "3"]
    assert main([*args, "--character", str(character)]) == 0, capsys.readouterr().err
    cal = Calibration.load(cfg / "calibration.toml")
    assert {m.character for m in cal.modules.values()} == {'we\\ird "hero\'s"'}
    # a later command reads it (and merges into it)
    capsys.readouterr()
    assert main(args) == 0, capsys.readouterr().err
    assert {m.character for m in Calibration.load().modules.values()} == {"default"}


# ----------------------------------------------------------------------------- skeleton files

# No rig command takes a skeleton file (it rigs a plain mesh: load_character(mesh, skeleton=)),
# so these go through that loader.

MESH_OBJ = "v 0 0 0\nv 0.1 0 0\nv 0 1 0\nv 0.1 1 0\nf 1 2 3\nf 2 4 3\n"


def _joints(**extra) -> dict:
    return {
        "joints": [
            {"name": "base", "position": [0, 0, 0]},
            {"name": "tip", "parent": "base", "position": [0, 1, 0], **extra},
        ]
    }


@pytest.mark.parametrize(
    "text, expect",
    [
        # Python's json reads NaN, Infinity and 1e999 unless told not to
        (json.dumps(_joints()).replace("[0, 1, 0]", "[0, NaN, 0]"), ["NaN"]),
        (json.dumps(_joints()).replace("[0, 1, 0]", "[0, 1e999, 0]"), ["'tip'", "position", "inf"]),
        (json.dumps(_joints(limits_deg={"x": [-10, 5]})).replace("5]", "1e999]"), ["x", "inf"]),
        (json.dumps(_joints(limits_deg={"x": [-10, 1000]})), ["limits_deg.x", "1000"]),
        (json.dumps({**_joints(), "scale": 2}).replace(": 2", ": 1e999"), ["scale", "inf"]),
        (json.dumps({**_joints(), "scale": float("nan")}), ["NaN"]),
        (json.dumps(_joints()).replace("[0, 1, 0]", "[0, 1e7, 0]"), ["'tip'", "position"]),
        (DEEP_JSON, ["nested too deeply"]),
        (json.dumps({**_joints(), "units": ["m"]}), ["units", "['m']"]),
        (json.dumps(_joints()).replace("[0, 1, 0]", '"up"'), ["'tip'", "position", "'up'"]),
        (json.dumps(_joints(limits_deg=[1, 2])), ["'tip'", "limits_deg", "[1, 2]"]),
        (json.dumps(_joints(limits_deg={"x": "a"})), ["limits_deg.x", "'a'"]),
        (json.dumps(_joints(limit_deg={"x": [0, 1]})), ["'tip'", "limit_deg"]),
        (json.dumps({"joints": "base"}), ["joints"]),
    ],
    ids=short_id,
)
def test_bad_json_skeleton_file(tmp_path, text, expect):
    sk = tmp_path / "bad.json"
    sk.write_text(text)
    mesh = tmp_path / "m.obj"
    mesh.write_text(MESH_OBJ)
    with pytest.raises(ConfigError) as err:
        load_character(mesh, skeleton=sk)
    msg = str(err.value)
    assert str(sk) in msg and "\n" not in msg, msg
    for word in expect:
        assert word in msg, msg


@pytest.mark.parametrize(
    "joint_line, expect",
    [
        ("position = [0, nan, 0]", ["'tip'", "position", "nan"]),
        ("position = [inf, 0, 0]", ["'tip'", "position", "inf"]),
        ("limits_deg = { x = [-inf, 10] }", ["limits_deg.x", "-inf"]),
        ("limits_deg = { x = [nan, 10] }", ["limits_deg.x", "nan"]),
        ("position = " + DEEP_TOML[4:], ["nested too deeply"]),
        ('position = { x = 1 }\nname = "tip"', ["'tip'", "position"]),
    ],
    ids=short_id,
)
def test_bad_toml_skeleton_file(tmp_path, joint_line, expect):
    f = tmp_path / "bad.toml"
    f.write_text(
        '[[joints]]\nname = "base"\nposition = [0, 0, 0]\n'
        f'[[joints]]\nparent = "base"\n{joint_line}\n'
        + ('name = "tip"\n' * ("name" not in joint_line))
        + ("position = [0, 1, 0]\n" * ("position" not in joint_line))
    )
    with pytest.raises(ConfigError) as err:
        load_skeleton_file(f)
    msg = str(err.value)
    assert str(f) in msg, msg
    for word in expect:
        assert word in msg, msg


def test_skeleton_file_that_is_not_utf8(tmp_path):
    f = tmp_path / "s.json"
    f.write_bytes(b"\xff\xfe{}")
    with pytest.raises(ConfigError, match=rf"{f} is not UTF-8"):
        load_skeleton_file(f)


def test_calibrate_prompt_still_works_with_a_good_stored_file(cfg, capsys, monkeypatch):
    """The stored file is now read before the device opens; a good one changes nothing."""
    Calibration().save(cfg / "calibration.toml")
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))
    assert main(["calibrate", "--mock", "--samples", "3"]) == 0, capsys.readouterr().err
