"""Rest-pose calibration: per module id, follows a module to another port, config dir."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import tomli_w

from rig.calibration import Calibration, apply_offsets, circular_mean
from rig.config import config_dir
from rig.errors import ConfigError
from tests.support.humanoid import HUMANOID, build_topology


def _channels(topo, module_id):
    m = next(m for m in topo.modules if m.module_id == module_id)
    return slice(m.channel_offset, m.channel_offset + len(m.axes))


def test_config_dir_override(cfg):
    assert config_dir() == cfg


def test_circular_mean_across_the_seam():
    a = np.array([[np.pi - 0.01], [-np.pi + 0.01], [np.pi - 0.02], [-np.pi + 0.02]])
    m = circular_mean(a)
    assert abs(abs(m[0]) - np.pi) < 1e-9
    assert np.allclose(apply_offsets(np.array([-np.pi + 0.05]), np.array([np.pi - 0.05])), 0.1)


def test_stored_per_module_and_reloaded_from_the_config_dir(cfg):
    topo, _ = build_topology()
    rng = np.random.default_rng(5)
    reading = rng.uniform(-0.2, 0.2, topo.channel_count)
    cal = Calibration.from_angles(topo, reading, character="test")
    path = cal.save()
    assert path == cfg / "calibration.toml" and path.is_file()
    text = path.read_text()
    assert "[modules.0x00000106]" in text  # keyed by module id
    again = Calibration.load()
    assert set(again.modules) == {m.module_id for m in topo.modules if m.axes}
    assert np.allclose(again.channel_offsets(topo), reading)
    assert np.allclose(apply_offsets(reading, again.channel_offsets(topo)), 0.0)


def test_offsets_follow_a_module_moved_to_another_port(cfg):
    topo, _ = build_topology()
    reading = np.zeros(topo.channel_count)
    reading[_channels(topo, 0x106)] = 0.25  # the left elbow module reads 0.25 at rest
    reading[_channels(topo, 0x109)] = -0.1
    Calibration.from_angles(topo, reading).save()
    # swap the two elbow modules between the arms (and drop the left wrist: channels shift)
    swapped = []
    for name, mid, kind, parent, port, ports in HUMANOID:
        if name == "l_wrist":
            continue
        mid = {0x106: 0x109, 0x109: 0x106}.get(mid, mid)
        swapped.append((name, mid, kind, parent, port, ports))
    topo2, _ = build_topology(swapped, generation=2)
    offsets = Calibration.load().channel_offsets(topo2)
    assert np.isclose(offsets[_channels(topo2, 0x106)][0], 0.25)
    assert np.isclose(offsets[_channels(topo2, 0x109)][0], -0.1)
    assert _channels(topo2, 0x106) != _channels(topo, 0x106)  # it really moved
    assert np.count_nonzero(offsets) == 2


def test_merge_keeps_modules_not_plugged_in(cfg):
    topo, _ = build_topology()
    Calibration.from_angles(topo, np.full(topo.channel_count, 0.1)).save()
    small = [s for s in HUMANOID if s[0] in ("hub", "spine", "chest", "neck", "head")]
    topo2, _ = build_topology(small, generation=3)
    new = Calibration.from_angles(topo2, np.full(topo2.channel_count, -0.3))
    merged = Calibration.load().merged(new)
    merged.save()
    back = Calibration.load()
    assert np.allclose(back.modules[0x103].offsets, [-0.3])
    assert np.allclose(back.modules[0x106].offsets, [0.1])
    have, missing = back.covers(topo)
    assert not missing and len(have) == 15


def test_axes_mismatch_is_ignored(cfg):
    topo, _ = build_topology()
    Calibration.from_angles(topo, np.full(topo.channel_count, 0.1)).save()
    data = tomllib.loads((cfg / "calibration.toml").read_text())
    assert data["modules"]["0x00000106"]["axes"] == ["X"]
    data["modules"]["0x00000106"]["axes"] = ["Z"]  # as if edited by hand for another module
    (cfg / "calibration.toml").write_text(tomli_w.dumps(data))
    cal = Calibration.load()
    assert cal.channel_offsets(topo)[_channels(topo, 0x106)][0] == 0.0
    assert 0x106 in cal.covers(topo)[1]


def test_missing_file_is_empty_and_broken_file_is_a_config_error(cfg):
    assert Calibration.load().modules == {}
    cfg.mkdir(parents=True)
    (cfg / "calibration.toml").write_text('version = 1\n[modules.0x00000106]\naxes = ["X"]\n')
    with pytest.raises(ConfigError, match="calibration.toml.*offsets_rad"):
        Calibration.load()
    (cfg / "calibration.toml").write_text("[[[")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Calibration.load()


def test_an_entry_whose_axes_changed_is_reported_not_applied(tmp_path):
    from rig.calibration import ModuleCalibration

    topo, _ = build_topology()
    path = tmp_path / "cal.toml"
    cal = Calibration(
        {
            0x101: ModuleCalibration(0x101, ("Y", "X"), (0.1, 0.2)),  # spine reports Y, X, Y
            0x106: ModuleCalibration(0x106, ("X",), (0.3,)),
        },
        path,
    )
    (msg,) = cal.mismatched(topo)
    assert str(path) in msg and "0x00000101" in msg and "Y,X,Y" in msg and "rig calibrate" in msg
    offsets = cal.channel_offsets(topo)
    assert np.allclose(offsets[_channels(topo, 0x101)], 0.0)
    assert np.allclose(offsets[_channels(topo, 0x106)], 0.3)
