"""Rest-pose calibration: what each module axis reads when the puppet holds the character's
rest pose, stored per MODULE ID so it follows a module to another port or another assembly.

    cal = Calibration.load()                       # the user's calibration.toml (or empty)
    offsets = cal.channel_offsets(topology)        # (C,) radians for this topology
    angles = apply_offsets(sample.angles, offsets) # wrap(angle - offset), before the mapping

Capture (`rig calibrate`): average a few samples (circular mean per channel) while the puppet
is held in the rest pose, `Calibration.from_angles(topology, mean)`, merge it into the stored
file and save. The file lives in the user config dir (`rig.config`, `$RIG_CONFIG_DIR` for
tests); modules not plugged in keep their stored entries.

The firmware has its own zero (ZERO_CALIBRATE, stored in each module's flash and applied by
the host's counts_to_radians); this host calibration comes on top and needs no firmware.

File format (TOML):

    version = 1
    [modules.0x00000105]
    axes = ["Y", "X", "Z", "Y"]          # the module's axes when captured (checked on load)
    offsets_rad = [0.0123, -0.004, 0.0, 0.2]
    captured = "2026-12-14T20:30:00Z"
    character = "default"
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w

from rig.config import CALIBRATION_FILE, config_path, ensure_config_dir
from rig.errors import ConfigError, RigError
from rig.fileio import finite_float, parse_toml, read_text
from rig.filters import wrap_angle

if TYPE_CHECKING:
    from device.topology import Topology
    from rig.live.contracts import LiveDriver

__all__ = [
    "ModuleCalibration",
    "Calibration",
    "apply_offsets",
    "circular_mean",
    "capture_angles",
    "default_calibration_path",
]

_AXIS = ("X", "Y", "Z")


def default_calibration_path() -> Path:
    return config_path(CALIBRATION_FILE)


def circular_mean(angles: np.ndarray) -> np.ndarray:
    """Mean direction of angle samples (N, C) radians -> (C,) in [-pi, pi)."""
    a = np.asarray(angles, dtype=np.float64)
    return wrap_angle(np.arctan2(np.sin(a).mean(axis=0), np.cos(a).mean(axis=0)))


def apply_offsets(
    angles: np.ndarray, offsets: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """wrap(angles - offsets) (C,) radians."""
    out = np.subtract(angles, offsets, out=out)
    return wrap_angle(out, out=out)


@dataclass(frozen=True)
class ModuleCalibration:
    """The rest-pose reading of one module: axes ("Y", "X", ...) and offsets (A,) radians."""

    module_id: int
    axes: tuple[str, ...]
    offsets: tuple[float, ...]
    captured: str = ""
    character: str = ""


@dataclass
class Calibration:
    """Offsets per module id; `path` is where it was loaded from / will be saved to."""

    modules: dict[int, ModuleCalibration] = field(default_factory=dict)
    path: Path | None = None

    # -- building ----------------------------------------------------------------------------

    @classmethod
    def from_angles(
        cls, topology: Topology, angles: np.ndarray, character: str = ""
    ) -> Calibration:
        """A calibration whose offsets are `angles` (C,) radians (the rest-pose reading)."""
        angles = np.asarray(angles, dtype=np.float64)
        if angles.shape != (topology.channel_count,):
            raise RigError(
                f"calibration: {angles.shape[0] if angles.ndim else 0} angles for a topology "
                f"of {topology.channel_count} channels"
            )
        stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        mods = {}
        for m in topology.modules:
            if not m.axes:
                continue
            c0 = int(m.channel_offset)
            mods[int(m.module_id)] = ModuleCalibration(
                int(m.module_id),
                tuple(_AXIS[int(a.axis)] for a in m.axes),
                tuple(float(x) for x in angles[c0 : c0 + len(m.axes)]),
                stamp,
                character,
            )
        return cls(mods)

    def merged(self, newer: Calibration) -> Calibration:
        """This calibration with `newer`'s modules replacing or adding entries."""
        mods = dict(self.modules)
        mods.update(newer.modules)
        return Calibration(mods, self.path)

    # -- use ---------------------------------------------------------------------------------

    def channel_offsets(self, topology: Topology) -> np.ndarray:
        """(C,) radians for `topology`: each module's stored offsets at its current channels
        (0 for modules without an entry, or whose axes no longer match the entry)."""
        out = np.zeros(int(topology.channel_count))
        for m in topology.modules:
            entry = self.modules.get(int(m.module_id))
            if entry is None or not m.axes:
                continue
            axes = tuple(_AXIS[int(a.axis)] for a in m.axes)
            if axes != entry.axes:
                continue
            c0 = int(m.channel_offset)
            out[c0 : c0 + len(axes)] = entry.offsets
        return out

    def mismatched(self, topology: Topology) -> list[str]:
        """One message per plugged module whose stored entry has other axes than the module
        reports now (its offsets are not used: `channel_offsets` gives 0 there)."""
        out = []
        for m in topology.modules:
            e = self.modules.get(int(m.module_id))
            if e is None or not m.axes:
                continue
            axes = tuple(_AXIS[int(a.axis)] for a in m.axes)
            if e.axes != axes:
                where = f"calibration file {self.path}" if self.path else "calibration"
                out.append(
                    f"{where}: module 0x{int(m.module_id):08X} was calibrated with axes "
                    f"{','.join(e.axes)} but reports {','.join(axes)}; its offsets are not "
                    "used (run `rig calibrate` again)"
                )
        return out

    def covers(self, topology: Topology) -> tuple[list[int], list[int]]:
        """(module ids calibrated, joint module ids without a usable entry) for `topology`."""
        have: list[int] = []
        missing: list[int] = []
        for m in topology.modules:
            if not m.axes:
                continue
            e = self.modules.get(int(m.module_id))
            axes = tuple(_AXIS[int(a.axis)] for a in m.axes)
            (have if e is not None and e.axes == axes else missing).append(int(m.module_id))
        return have, missing

    # -- files -------------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> Calibration:
        """The calibration in `path` (default: calibration.toml in the config dir); an empty
        one if the file does not exist. ConfigError naming the file, the key and the value if
        it is malformed (with what to do: the file is ours, so deleting it is always safe)."""
        path = Path(path) if path is not None else default_calibration_path()
        if not path.exists():
            return cls({}, path)
        source = f"calibration file {path}"
        try:
            data = parse_toml(read_text(path, "calibration file"), source)
            mods = _parse_modules(data, source)
        except ConfigError as exc:
            raise ConfigError(f"{exc}; fix it or delete it and run `rig calibrate` again") from None
        return cls(mods, path)

    def to_toml(self) -> str:
        """The file's text. Written with tomli-w so that any string (a character name with a
        backslash or a quote) is escaped and the file always reads back."""
        doc: dict[str, Any] = {"version": 1, "modules": {}}
        for mid in sorted(self.modules):
            e = self.modules[mid]
            entry: dict[str, Any] = {
                "axes": list(e.axes),
                "offsets_rad": [float(x) for x in e.offsets],
            }
            if e.captured:
                entry["captured"] = e.captured
            if e.character:
                entry["character"] = e.character
            doc["modules"][f"0x{mid:08X}"] = entry
        header = (
            "# Tangible Rig rest-pose calibration, written by `rig calibrate`.\n"
            "# offsets_rad: what each module axis reads in the character's rest pose.\n"
        )
        return header + tomli_w.dumps(doc)

    def save(self, path: str | os.PathLike[str] | None = None) -> Path:
        """Write the file atomically (default: the config dir); returns the path."""
        if path is not None:
            path = Path(path)
        elif self.path is not None:
            path = self.path
        else:
            path = ensure_config_dir() / CALIBRATION_FILE
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(self.to_toml(), encoding="utf-8")
            tmp.replace(path)
        except OSError as exc:
            raise ConfigError(
                f"cannot write calibration file {path}: {exc.strerror or exc}"
            ) from None
        self.path = path
        return path


# an offset is a rest-pose reading in radians; circular_mean gives [-pi, pi), a hand edit may
# use [0, 2pi): anything beyond one turn either way is not a reading
_MAX_OFFSET = 2.0 * math.pi


def _parse_modules(data: dict[str, Any], source: str) -> dict[int, ModuleCalibration]:
    """The `[modules.ID]` entries of a parsed calibration file, every key and value checked."""
    version = data.get("version", 1)
    if isinstance(version, bool) or version != 1:
        raise ConfigError(f"{source}: version = {version!r} is not supported (only 1)")
    mods_t = data.get("modules", {})
    if not isinstance(mods_t, dict):
        raise ConfigError(f"{source}: 'modules' must be a table, not {mods_t!r}")
    mods = {}
    for key, t in mods_t.items():
        where = f"{source}: modules.{key}"
        try:
            mid = int(key, 0)
        except ValueError:
            raise ConfigError(f"{where}: the key must be a module id such as 0x00000105") from None
        if not 0 < mid < 0xFFFFFFFF:
            raise ConfigError(f"{where}: module id {mid:#x} is not in 0x00000001..0xFFFFFFFE")
        if not isinstance(t, dict):
            raise ConfigError(f"{where} must be a table, not {t!r}")
        axes = t.get("axes")
        offs = t.get("offsets_rad")
        if not (
            isinstance(axes, list)
            and 1 <= len(axes) <= 4
            and all(isinstance(a, str) and a in _AXIS for a in axes)
        ):
            raise ConfigError(f'{where}.axes must be 1 to 4 of "X", "Y", "Z", got {axes!r}')
        if not (isinstance(offs, list) and len(offs) == len(axes)):
            raise ConfigError(
                f"{where}.offsets_rad must be {len(axes)} numbers (one per axis), got {offs!r}"
            )
        offsets = tuple(
            finite_float(x, f"{where}.offsets_rad", low=-_MAX_OFFSET, high=_MAX_OFFSET)
            for x in offs
        )
        text = {}
        for k in ("captured", "character"):
            v = t.get(k, "")
            if not isinstance(v, str):
                raise ConfigError(f"{where}.{k} must be a string, got {v!r}")
            text[k] = v
        mods[mid] = ModuleCalibration(
            mid, tuple(axes), offsets, text["captured"], text["character"]
        )
    return mods


def capture_angles(
    driver: LiveDriver, samples: int = 30, timeout_s: float = 3.0, settle_s: float = 0.0
) -> tuple[Topology, np.ndarray]:
    """Average `samples` distinct samples of the driver's current topology (circular mean).

    Returns (topology, mean angles (C,) radians). Samples of another topology generation are
    skipped; a topology change during capture restarts it. RigError if not enough samples
    arrive within `timeout_s` (after `settle_s`)."""
    if settle_s > 0:
        time.sleep(settle_s)
    deadline = time.monotonic() + timeout_s
    topology = driver.topology
    got: list[np.ndarray] = []
    last_seq = None
    while len(got) < samples:
        if time.monotonic() > deadline:
            raise RigError(
                f"calibration: only {len(got)} of {samples} samples arrived in {timeout_s:.1f} s; "
                "is the armature streaming? (`rig monitor` shows the link)"
            )
        s = driver.latest()
        topo = driver.topology
        if topo is not topology:
            topology, got, last_seq = topo, [], None
        if s is None or topology is None or s.topology_generation != topology.generation:
            time.sleep(0.002)
            continue
        if s.sequence == last_seq or s.angles.shape != (topology.channel_count,):
            time.sleep(0.001)
            continue
        last_seq = s.sequence
        got.append(np.array(s.angles, dtype=np.float64))
    assert topology is not None, "no samples asked for"  # the samples are of this topology
    return topology, circular_mean(np.stack(got))


def describe(cal: Calibration, module_ids: Iterable[int] | None = None, names=None) -> list[str]:
    """Human-readable lines: module, axes and offsets in degrees."""
    names = names or {}
    ids = sorted(cal.modules) if module_ids is None else list(module_ids)
    out = []
    for mid in ids:
        e = cal.modules.get(mid)
        if e is None:
            continue
        offs = ", ".join(
            f"{a} {math.degrees(x):+.2f}°" for a, x in zip(e.axes, e.offsets, strict=True)
        )
        label = names.get(mid)
        out.append(f"0x{mid:08X}{' ' + label if label else ''}: {offs}")
    return out
