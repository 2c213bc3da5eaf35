"""The add-on zip `rig blender-addon` writes: what it holds is generated from the one source
of each fact (the stream codec and client, the alias table), its bone matching agrees with
rig.formats.retarget's, and the shipped modules import without our package."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import subprocess
import sys
import zipfile
from pathlib import Path
from types import ModuleType

import pytest

from rig.formats import default_character
from rig.formats.retarget import ALIASES, match_joints
from tests.support.cli import assert_clean_failure, rig
from tests.support.paths import ROOT


@pytest.fixture(scope="module")
def addon(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The zip, unpacked: the folder that holds `tangible_rig/`."""
    tmp = tmp_path_factory.mktemp("addon")
    made = rig("blender-addon", "-o", str(tmp / "tangible_rig.zip"), timeout=60)
    assert made.returncode == 0, made.stderr
    with zipfile.ZipFile(tmp / "tangible_rig.zip") as zf:
        assert all(n.startswith("tangible_rig/") for n in zf.namelist())
        zf.extractall(tmp / "unpacked")
    return tmp / "unpacked"


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_zip_carries_the_add_on_and_what_it_needs_from_their_one_source(addon: Path) -> None:
    folder = addon / "tangible_rig"
    source = ROOT / "rig" / "blender" / "tangible_rig_addon"
    for py in source.glob("*.py"):
        assert (folder / py.name).read_bytes() == py.read_bytes(), py.name
    protocol = ROOT / "rig" / "stream" / "protocol.py"
    assert (folder / "stream_protocol.py").read_bytes() == protocol.read_bytes()
    client = (folder / "stream_client.py").read_text(encoding="utf-8")
    assert "from .stream_protocol import" in client and "rig." not in client.split('"""', 2)[2]
    assert json.loads((folder / "aliases.json").read_text(encoding="utf-8")) == ALIASES
    init = (folder / "__init__.py").read_text(encoding="utf-8")
    assert '"blender": (3, 4, 0)' in init


def test_the_shipped_stream_client_imports_without_our_package(addon: Path) -> None:
    # As Blender would: the zip's folder on sys.path, `rig` not importable (-I, no site-dirs
    # of ours); the package's __init__ needs bpy, so the submodules load under a bare package.
    code = (
        "import sys, types; sys.path[:] = [p for p in sys.path if 'work' not in p]; "
        f"pkg = types.ModuleType('tangible_rig'); pkg.__path__ = [{str(addon / 'tangible_rig')!r}]; "
        "sys.modules['tangible_rig'] = pkg; import tangible_rig.stream_client as c; "
        "assert 'rig' not in sys.modules and 'rig.stream' not in sys.modules; "
        "print(c.PoseStreamClient.__name__)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd="/"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "PoseStreamClient"


@pytest.mark.parametrize(
    "rename",
    [
        lambda n: n,  # our own names
        lambda n: "mixamorig:" + _mixamo(n),  # Mixamo, with its namespace
        lambda n: "Armature|" + _mixamo(n).upper(),  # another case, another prefix
    ],
    ids=["ours", "mixamo", "prefixed-upper"],
)
def test_bone_matching_agrees_with_the_retargeting_rule(addon: Path, rename) -> None:
    bone_map = _load(addon / "tangible_rig" / "bone_map.py")
    aliases = bone_map.load_aliases(addon / "tangible_rig")
    ours = default_character().skeleton
    bones = [rename(n) for n in ours.names] + ["prop_sword"]  # one bone no joint drives
    target = dataclasses.replace(ours, names=tuple(bones[:-1]))
    expected = {target.names[t]: ours.names[s] for t, s in match_joints(ours, target).items()}
    matched = bone_map.match_bones(list(ours.names), bones, aliases)
    assert matched == expected
    assert len(matched) == len(ours.names) and "prop_sword" not in matched


_MIXAMO = {"hips": "Hips", "spine": "Spine", "chest": "Spine2", "neck": "Neck", "head": "Head"}
_MIXAMO_SIDE = {"shoulder": "Shoulder", "upper_arm": "Arm", "forearm": "ForeArm", "hand": "Hand",
                "thigh": "UpLeg", "shin": "Leg", "foot": "Foot", "toe": "ToeBase"}  # fmt: skip


def _mixamo(name: str) -> str:
    if name in _MIXAMO:
        return _MIXAMO[name]
    side, part = name.split("_", 1)
    return ("Left" if side == "l" else "Right") + _MIXAMO_SIDE[part]


def test_a_zip_name_that_is_not_a_zip_is_a_clean_error(tmp_path: Path) -> None:
    assert_clean_failure(
        rig("blender-addon", "-o", str(tmp_path / "addon.tar"), timeout=60), ".zip"
    )
    assert_clean_failure(rig("blender-addon", "-o", str(tmp_path), timeout=60), "folder")
