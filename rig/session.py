"""Recorded sessions on the character side: decode a take, describe it (`session_info`) and
export it (`export_take`) to BVH, glTF (skinned character + clip) or CSV (per-channel angles).

A take (device/recording.py) holds the raw frames; this module rebuilds what the live pipeline
saw: topologies (device.topology), samples (counts -> radians with the topology's calibration),
then the recorded mapping, calibration and filter settings, and FK through the character.

The take's rig-level metadata is read in one place, `take_settings`: every record is checked
for its type there, so export, play (`live_settings`, `recorded_ik`, `load_take_character`)
and info never see a wrong-typed value; an unusable optional setting is left out with a
warning, an unusable character record is an error unless another character is given.
"""

from __future__ import annotations

import json
import logging
import math
import os
import weakref
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from device.recording import (
    FRAMES_TOPIC,
    DecodedTake,
    Recovery,
    SessionError,
    Take,
    TakeSegment,
    decode_take,
)
from rig.errors import FormatError, RigError

EXPORT_SUFFIXES = (".bvh", ".glb", ".csv")

# Warnings about a take's recorded settings go here once per opened take; with logging not
# configured (the CLI) they print to stderr as they are, like rig.live's mapping warnings.
_log = logging.getLogger("rig.session")


# ---------------------------------------------------------------------------------------------
# Recorded settings: the take's rig-level metadata, checked once when the take is first used


@dataclass(frozen=True)
class TakeSettings:
    """The rig-level metadata records of a take (written by `recorded_metadata`), each checked
    for the type it must have by `take_settings`, the one place that reads `take.metadata`.

    A wrong-typed optional setting never reaches the pipeline: it is left out (the viewer's
    default is used instead) and `warnings` says so; the samples are always kept. The
    character record picks the skeleton, so a bad one is `character_error`, an error only when
    the character is needed from it (no `--character`, nothing embedded).

    character_path  "default" or a file path; None when not recorded (or bad)
    overrides       the recorded mapping file (`MappingOverrides`), None for the automatic one
    module_names    {module id: assembly name}
    filter_enabled  the One Euro filter's recorded state; None when not recorded (the viewer
                    starts with it on)
    min_cutoff, beta  the recorded filter parameters (None: the filter's defaults)
    calibration     the recorded host calibration (`Calibration`), or None
    pins            {name: rig.live.Pin} recorded, None for `default_pins` of the character
    ground          floor grounding
    """

    character_path: str | None = None
    character_name: str = ""
    character_error: str = ""
    overrides: Any = None
    module_names: dict[int, str] = field(default_factory=dict)
    filter_enabled: bool | None = None
    min_cutoff: float | None = None
    beta: float | None = None
    calibration: Any = None
    pins: dict[str, Any] | None = None
    ground: bool = True
    warnings: tuple[str, ...] = ()


_SETTINGS: weakref.WeakKeyDictionary[Take, TakeSettings] = weakref.WeakKeyDictionary()
_LOGGED: weakref.WeakSet[Take] = weakref.WeakSet()


def take_settings(take: Take, *, log: bool = True) -> TakeSettings:
    """The checked rig-level metadata of `take` (computed once per opened take). With `log`
    the warnings go to the "rig.session" logger once ("rig: warning: TAKE: ..." on stderr
    from the CLI), so `rig play` and `rig export` both say what they left out."""
    settings = _SETTINGS.get(take)
    if settings is None:
        settings = _check_settings(take)
        _SETTINGS[take] = settings
    if log and take not in _LOGGED:
        _LOGGED.add(take)
        for warning in settings.warnings:
            _log.warning("rig: warning: %s", warning)
    return settings


def _show(value: Any) -> str:
    """A recorded value for a message: its JSON-ish repr, cut to one short line."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _numbers(value: Any, n: int) -> bool:
    """True for a list of `n` finite numbers."""
    return isinstance(value, list) and len(value) == n and all(_is_number(v) for v in value)


def _check_settings(take: Take) -> TakeSettings:
    """Check every rig-level metadata record of `take` (see `TakeSettings`)."""
    where = str(take.path)
    warnings: list[str] = []
    out: dict[str, Any] = {}

    def bad(key: str, must: str, value: Any, then: str) -> None:
        warnings.append(f"{where}: metadata key {key!r} must be {must}, not {_show(value)}; {then}")

    meta = take.metadata
    out.update(_check_character(where, meta.get("character"), warnings))

    # mapping: which module drives which bone; without it the automatic mapping decides
    automatic = "ignored: the automatic mapping is used"
    mapping = meta.get("mapping")
    if mapping is not None and not isinstance(mapping, dict):
        bad("mapping", 'an object {"text", "source", "module_names"}', mapping, automatic)
        mapping = None
    mapping = mapping or {}
    text, source = mapping.get("text", ""), mapping.get("source", "")
    if not isinstance(source, str) or "\0" in source:
        bad("mapping.source", "the mapping file's name (text)", source, "it is left out")
        source = ""
    if not isinstance(text, str):
        bad("mapping.text", "the mapping file's text", text, automatic)
    elif text.strip():
        from rig.mapping import parse_mapping_text

        try:
            out["overrides"] = parse_mapping_text(text, source or f"{where} (recorded mapping)")
        except RigError as exc:
            warnings.append(
                f"{where}: metadata key 'mapping' holds an invalid mapping file: {exc}; {automatic}"
            )
    names = mapping.get("module_names", {})
    if not isinstance(names, dict):
        bad("mapping.module_names", "an object {module id: name}", names, "names are left out")
        names = {}
    module_names: dict[int, str] = {}
    for key, value in names.items():
        try:
            module_id = int(str(key), 0)
        except ValueError:
            module_id = -1
        if not 0 <= module_id <= 0xFFFFFFFF or not isinstance(value, str):
            bad(f"mapping.module_names.{key}", "a module name (text)", value, "it is left out")
            continue
        module_names[module_id] = value
    out["module_names"] = module_names

    # filters: the One Euro filter the viewer ran (on with the defaults when unrecorded)
    filters = meta.get("filters")
    if filters is not None and not isinstance(filters, dict):
        bad("filters", 'an object {"enabled", "min_cutoff", "beta", "d_cutoff"}', filters,
            "ignored: the default One Euro filter (on) is used")  # fmt: skip
        filters = None
    filters = filters or {}
    if "enabled" in filters:
        if isinstance(filters["enabled"], bool):
            out["filter_enabled"] = filters["enabled"]
        else:
            bad("filters.enabled", "true or false", filters["enabled"], "ignored: the filter is on")
    # (key, what it must be, the check): rig.filters.OneEuroFilter's own bounds
    bounds = (
        ("min_cutoff", "a number > 0 (Hz)", lambda v: v > 0),
        ("beta", "a number >= 0", lambda v: v >= 0),
        ("d_cutoff", "a number > 0 (Hz)", lambda v: v > 0),
    )
    for key, must, ok in bounds:
        if key not in filters:
            continue
        value = filters[key]
        if not (_is_number(value) and ok(value)):
            bad(f"filters.{key}", must, value, "ignored: the filter's default is used")
        elif key != "d_cutoff":  # checked only: the live pipeline always runs the default
            out[key] = float(value)

    # calibration: the host rest-pose offsets applied live
    calibration = meta.get("calibration")
    uncalibrated = "ignored: the angles are used without calibration offsets"
    if calibration is not None:
        toml = calibration.get("toml") if isinstance(calibration, dict) else None
        if not isinstance(toml, str):
            bad("calibration", 'an object {"toml": calibration file text}', calibration,
                uncalibrated)  # fmt: skip
        elif toml.strip():
            try:
                out["calibration"] = _parse_calibration(toml, where)
            except RigError as exc:
                warnings.append(f"{exc}; {uncalibrated}")

    # ik: pins and grounding (the viewer's defaults when unrecorded)
    ik = meta.get("ik")
    if ik is not None and not isinstance(ik, dict):
        bad("ik", 'an object {"pins", "ground"}', ik,
            "ignored: the default pins (feet on the floor) and grounding are used")  # fmt: skip
        ik = None
    ik = ik or {}
    ground = ik.get("ground", True)
    if not isinstance(ground, bool):
        bad("ik.ground", "true or false", ground, "ignored: grounding is on")
        ground = True
    out["ground"] = ground
    pins = ik.get("pins", "default")
    if pins != "default" and not isinstance(pins, dict):
        bad("ik.pins", '"default" or an object {name: pin}', pins,
            "ignored: the default pins (feet on the floor) are used")  # fmt: skip
    elif isinstance(pins, dict):
        out["pins"] = _check_pins(where, pins, warnings)
    return TakeSettings(**out, warnings=tuple(warnings))


def _check_character(where: str, recorded: Any, warnings: list[str]) -> dict[str, Any]:
    """The character record: "default", a path, or {"path": text, "name": text}."""
    if recorded is None:
        return {}
    path = recorded.get("path") if isinstance(recorded, dict) else recorded
    name = recorded.get("name", "") if isinstance(recorded, dict) else ""
    if not isinstance(path, str) or not path or "\0" in path:
        return {
            "character_error": f"{where}: metadata key 'character' must be "
            f'{{"path": a file or "default", "name": text}}, not {_show(recorded)}'
        }
    if not isinstance(name, str):
        warnings.append(
            f"{where}: metadata key 'character.name' must be text, not {_show(name)}; "
            "the file name is shown instead"
        )
        name = ""
    return {"character_path": path, "character_name": name or Path(path).stem}


def _check_pins(where: str, pins: dict[str, Any], warnings: list[str]) -> dict[str, Any]:
    """The recorded pins as `rig.live.Pin`s; a pin with a wrong-typed field is left out."""
    from rig.live import FLOOR, Pin

    out: dict[str, Any] = {}
    for name, pin in pins.items():
        problem: tuple[str, str, Any] | None = None  # (key, what it must be, the value)
        if not isinstance(pin, dict):
            problem = ("", 'an object {"joint", "target", ...}', pin)
        else:
            joint, target = pin.get("joint"), pin.get("target")
            chain = pin.get("chain_length", 2)
            rotation, pole = pin.get("rotation"), pin.get("pole")
            enabled = pin.get("enabled", True)
            if not isinstance(joint, str) or not joint:
                problem = (".joint", "a joint name", joint)
            elif not (target is None or target == FLOOR or _numbers(target, 3)):
                problem = (".target", '"floor", null or 3 numbers', target)
            elif not isinstance(enabled, bool):
                problem = (".enabled", "true or false", enabled)
            elif isinstance(chain, bool) or not isinstance(chain, int) or not 1 <= chain <= 64:
                problem = (".chain_length", "a whole number 1-64", chain)
            elif not (rotation is None or _numbers(rotation, 4)):
                problem = (".rotation", "null or 4 numbers (x, y, z, w)", rotation)
            elif not (pole is None or _numbers(pole, 3)):
                problem = (".pole", "null or 3 numbers", pole)
        if problem is not None:
            key, must, value = problem
            warnings.append(
                f"{where}: metadata key 'ik.pins.{name}{key}' must be {must}, not "
                f"{_show(value)}; this pin is left out"
            )
            continue
        out[str(name)] = Pin(
            joint,
            target if target is None or isinstance(target, str) else np.asarray(target, float),
            bool(pin.get("enabled", True)),
            None if rotation is None else np.asarray(rotation, np.float64),
            int(chain),
            None if pole is None else np.asarray(pole, np.float64),
        )
    return out


def _parse_calibration(text: str, where: str) -> Any:
    """A `Calibration` from the recorded calibration file text; RigError naming the take."""
    import tempfile

    from rig.calibration import Calibration

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "calibration.toml"
        path.write_text(text, encoding="utf-8")
        try:
            calibration = Calibration.load(path)
        except RigError as exc:
            # name the take, not the temporary copy (and not a file the user could fix)
            message = str(exc).replace(f"calibration file {path}", "").replace(str(path), "")
            message = message.split("; fix it or delete it")[0].lstrip(": ")
            raise RigError(f"{where}: the recorded calibration is invalid: {message}") from None
    calibration.path = None  # the temporary copy is gone: messages say "calibration"
    return calibration


# ---------------------------------------------------------------------------------------------
# Info


@dataclass(frozen=True)
class Gap:
    """A hole in the device's sequence numbers: `missing` samples after `after_sequence`."""

    time_s: float
    after_sequence: int
    missing: int


@dataclass
class SessionInfo:
    path: str
    duration_s: float
    frame_count: int
    sample_count: int
    sample_rate_hz: float
    gaps: list[Gap]
    lost_samples: int
    stale_samples: int
    topology_changes: list[dict[str, Any]]
    events: list[dict[str, Any]]
    reboots: list[dict[str, Any]]
    markers: list[dict[str, Any]]
    character: Any
    hello: dict[str, Any]
    file_bytes: int
    health: dict[str, Any]
    metadata: dict[str, Any] = field(default_factory=dict)
    # recorded settings that are unusable (wrong type): what play and export leave out
    metadata_warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _sequence_gaps(decoded: DecodedTake) -> list[Gap]:
    gaps: list[Gap] = []
    previous_seq: int | None = None
    for segment in decoded.segments:
        seq = segment.samples.sequence.astype(np.int64)
        t = segment.samples.host_time_ns
        if seq.size == 0:
            continue
        if segment.after_reboot:
            previous_seq = None  # the sequence restarted with the reboot: no loss to count
        if previous_seq is not None:
            seq_all = np.concatenate([[previous_seq], seq])
            t_all = np.concatenate([[t[0]], t])
        else:
            seq_all, t_all = seq, t
        step = (np.diff(seq_all) % (1 << 32)).astype(np.int64)
        for i in np.flatnonzero(step != 1):
            if step[i] == 0 or step[i] > (1 << 31):
                continue  # a repeat or a reboot (restart at 0), not a loss
            gaps.append(
                Gap(
                    round((int(t_all[i + 1]) - decoded.start_ns) / 1e9, 6),
                    int(seq_all[i]),
                    int(step[i] - 1),
                )
            )
        previous_seq = int(seq[-1])
    return gaps


def session_info(path: str | os.PathLike[str], progress: bool = False) -> SessionInfo:
    """Read a whole take and describe it (raises SessionError on an unreadable file)."""
    from rig.progress import Progress

    with Take.open(path) as take, Progress("reading", total=1.0, enabled=progress) as bar:
        decoded = decode_take(take, progress=lambda f: bar.update(completed=f))
        recovery = take.recovery
        if decoded.frame_count == 0 and not recovery.complete:
            raise SessionError(
                f"{path}: damaged before its first frame ({recovery.reason}); "
                "nothing of the take can be recovered"
            )
        decoded_error = ""
        samples = sum(len(s.samples) for s in decoded.segments)
        duration = (decoded.end_ns - decoded.start_ns) / 1e9 if samples else 0.0
        rate = (samples - 1) / duration if samples > 1 and duration > 0 else 0.0
        gaps = _sequence_gaps(decoded)
        hello: dict[str, Any] = {}
        if take.hello_frame is not None:
            from device.messages import decode_message, message_to_json

            try:
                hello = message_to_json(decode_message(take.hello_frame))
            except Exception:
                hello = {"frame": take.hello_frame.hex()}
        markers = [
            {"time_s": round((m.host_time_ns - decoded.start_ns) / 1e9, 6), "label": m.label}
            for m in take.markers()
        ]
        # reported, not logged: the report is where `rig session info` says what is wrong
        recorded = take_settings(take, log=False)
        problems = [recorded.character_error] if recorded.character_error else []
        problems += recorded.warnings
        return SessionInfo(
            path=str(path),
            duration_s=round(duration, 6),
            frame_count=decoded.frame_count,
            sample_count=samples,
            sample_rate_hz=round(rate, 3),
            gaps=gaps,
            lost_samples=sum(g.missing for g in gaps),
            stale_samples=decoded.stale_samples,
            topology_changes=[
                {
                    "time_s": round(max(0, t - decoded.start_ns) / 1e9, 6),
                    "generation": g,
                    "modules": m,
                    "channels": c,
                }
                for t, g, m, c in decoded.topology_changes
            ],
            events=[
                {"time_s": round((t - decoded.start_ns) / 1e9, 6), "event": e, "module_id": mid}
                for t, e, mid in decoded.events
            ],
            reboots=[{"time_s": round((t - decoded.start_ns) / 1e9, 6)} for t in decoded.reboots],
            markers=markers,
            character=take.metadata.get("character"),
            hello=hello,
            file_bytes=recovery.file_bytes,
            health=_health(recovery, decoded_error),
            metadata={k: v for k, v in take.metadata.items() if k != "character"},
            metadata_warnings=problems,
        )


def _health(recovery: Recovery, error: str) -> dict[str, Any]:
    if recovery.complete and not error:
        return {"status": "ok", "recovered": False}
    return {
        "status": "recovered",
        "recovered": True,
        "recovered_bytes": recovery.recovered_bytes,
        "file_bytes": recovery.file_bytes,
        "reason": error or recovery.reason,
    }


def format_info(info: SessionInfo) -> str:
    """A human-readable summary (what `rig session info` prints)."""
    lines = [
        f"session     {info.path}",
        f"duration    {info.duration_s:.3f} s",
        f"frames      {info.frame_count} ({info.sample_count} samples)",
        f"sample rate {info.sample_rate_hz:.1f} Hz",
    ]
    if info.hello:
        lines.append(
            "device      {} (serial {}, firmware {}.{}.{})".format(
                info.hello.get("device_name", "?"),
                info.hello.get("serial_number", "?"),
                info.hello.get("firmware_major", "?"),
                info.hello.get("firmware_minor", "?"),
                info.hello.get("firmware_patch", "?"),
            )
        )
    character = info.character
    if isinstance(character, dict):
        character = character.get("name") or character.get("path")
    if character is not None and not isinstance(character, str):
        character = "(unreadable record, see the metadata warnings)"
    lines.append(f"character   {character or '(not recorded: exports use the default)'}")
    lines.append(f"gaps        {len(info.gaps)} ({info.lost_samples} samples lost)")
    for gap in info.gaps[:20]:
        lines.append(
            f"  at {gap.time_s:10.3f} s: {gap.missing} missing after sequence {gap.after_sequence}"
        )
    if len(info.gaps) > 20:
        lines.append(f"  ... {len(info.gaps) - 20} more (see --json)")
    if info.stale_samples:
        lines.append(f"stale       {info.stale_samples} samples of another topology (dropped)")
    lines.append(f"topologies  {len(info.topology_changes)}")
    for change in info.topology_changes:
        lines.append(
            f"  at {change['time_s']:10.3f} s: generation {change['generation']}, "
            f"{change['modules']} modules, {change['channels']} channels"
        )
    for event in info.events:
        lines.append(
            f"  at {event['time_s']:10.3f} s: module 0x{event['module_id']:08X} {event['event']}"
        )
    lines.append(f"reboots     {len(info.reboots)}")
    for reboot in info.reboots:
        lines.append(
            f"  at {reboot['time_s']:10.3f} s: the device rebooted (new HELLO; sequence restarts)"
        )
    lines.append(f"markers     {len(info.markers)}")
    for marker in info.markers:
        lines.append(f"  at {marker['time_s']:10.3f} s: {marker['label']}")
    for warning in info.metadata_warnings:
        lines.append(f"metadata    {warning}")
    health = info.health
    if health["recovered"]:
        lines.append(
            f"health      RECOVERED: {health['recovered_bytes']} of {health['file_bytes']} bytes "
            f"readable; {health['reason']}; play and export use what was recovered; "
            "`rig session repair` rewrites it with a summary and indexes"
        )
    else:
        lines.append(f"health      ok ({info.file_bytes} bytes, summary and indexes intact)")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Export


@dataclass(frozen=True)
class ExportResult:
    path: Path
    kind: str  # "bvh" | "gltf" | "csv"
    frames: int
    fps: float
    duration_s: float
    character: str
    damage: str = ""  # why the take was only partly readable ("" when it was intact)
    filtered: bool = False  # the One Euro filter ran (as recorded, unless asked otherwise)
    warnings: tuple[str, ...] = ()  # recorded settings left out (`TakeSettings.warnings`)


def parse_trim(text: str | None) -> tuple[float | None, float | None]:
    """ "A:B" seconds -> (A, B); either side may be empty ("2:", ":10")."""
    if not text:
        return None, None
    if ":" not in text:
        raise RigError(f"--trim {text!r}: expected A:B in seconds, e.g. 1.5:10")
    a, b = text.split(":", 1)
    try:
        start = float(a) if a.strip() else None
        end = float(b) if b.strip() else None
    except ValueError:
        raise RigError(f"--trim {text!r}: A and B must be numbers of seconds") from None
    if start is not None and end is not None and end <= start:
        raise RigError(f"--trim {text!r}: the end must come after the start")
    if (start is not None and start < 0) or (end is not None and end < 0):
        raise RigError(f"--trim {text!r}: times are seconds from the start, not negative")
    return start, end


def resample_indices(sample_times_ns: np.ndarray, frame_times_ns: np.ndarray) -> np.ndarray:
    """For each frame time the index of the newest sample at or before it (the first sample
    for frames before it): sample_times_ns (N,) sorted, frame_times_ns (T,) -> (T,) int64."""
    index = np.searchsorted(sample_times_ns, frame_times_ns, side="right") - 1
    return np.clip(index, 0, max(len(sample_times_ns) - 1, 0))


def channel_names(topology: Any, module_names: dict[int, str] | None = None) -> list[str]:
    """Column names of a topology's channels: `NAME-MODULEID/AXIS`, NAME the module's name
    when known (recorded with the mapping) else its kind; an index is appended when a module
    has the same axis twice, e.g. the two twists of a universal joint (`.../Y0`, `.../Y3`)."""
    names: list[str] = []
    module_names = module_names or {}
    for module in topology.modules:
        letters = [a.name for a in module.axes]
        kind = module_names.get(int(module.module_id)) or module.kind.name.lower()
        for k, letter in enumerate(letters):
            suffix = letter if letters.count(letter) == 1 else f"{letter}{k}"
            names.append(f"{kind}-{module.module_id:08X}/{suffix}")
    return names


def _channel_keys(topology: Any) -> list[tuple[int, int]]:
    return [(m.module_id, k) for m in topology.modules for k in range(len(m.axes))]


def frame_times_ns(start_ns: int, end_ns: int, fps: float) -> np.ndarray:
    """(T,) int64 host ns of the frames at `fps` from `start_ns` up to `end_ns` (inclusive)."""
    count = max(1, int(math.floor((end_ns - start_ns) / 1e9 * fps + 1e-6)) + 1)
    return start_ns + np.round(np.arange(count) / fps * 1e9).astype(np.int64)


def take_channels(
    decoded: DecodedTake, module_names: dict[int, str] | None = None
) -> tuple[list[tuple[int, int]], list[str]]:
    """The channel keys (module id, axis index) over every topology of the take, in order of
    appearance, and their column names (`channel_names`)."""
    keys: list[tuple[int, int]] = []
    names: list[str] = []
    for segment in decoded.segments:
        for key, name in zip(
            _channel_keys(segment.topology),
            channel_names(segment.topology, module_names),
            strict=True,
        ):
            if key not in keys:
                keys.append(key)
                names.append(name)
    return keys, names


def resample_angles(
    decoded: DecodedTake,
    fps: float,
    start_ns: int,
    end_ns: int,
    module_names: dict[int, str] | None = None,
) -> tuple[np.ndarray, list[tuple[int, int]], list[str], np.ndarray, list[tuple[Any, np.ndarray]]]:
    """The decoded angles at `fps` from `start_ns` to `end_ns` (sample-and-hold of the newest
    sample; no filter, no calibration beyond what `decoded` holds).

    Returns frame_times_s (T,), channel keys (K,) of (module id, axis index) over every
    topology, their names, angles (T, K) radians (NaN where a channel is absent), and per frame
    range the topology in force: [(topology, frame indices (n,) int64), ...].
    """
    frame_ns = frame_times_ns(start_ns, end_ns, fps)
    keys, names = take_channels(decoded, module_names)
    column = {key: i for i, key in enumerate(keys)}
    angles = np.full((len(frame_ns), len(keys)), np.nan)
    owner = np.full(len(frame_ns), -1, np.int64)
    segment_starts = np.array([s.host_time_ns[0] for s in decoded.segments], np.int64)
    if len(segment_starts):
        owner = np.clip(np.searchsorted(segment_starts, frame_ns, side="right") - 1, 0, None)
    ranges: list[tuple[Any, np.ndarray]] = []
    for i, segment in enumerate(decoded.segments):
        frames = np.flatnonzero(owner == i)
        if frames.size == 0:
            continue
        index = resample_indices(segment.host_time_ns, frame_ns[frames])
        cols = [column[k] for k in _channel_keys(segment.topology)]
        angles[np.ix_(frames, cols)] = segment.angles[index]
        ranges.append((segment.topology, frames))
    return (frame_ns - start_ns) / 1e9, keys, names, angles, ranges


def load_take_character(spec: str | None, take: Take) -> tuple[Any, str]:
    """The character to export/replay with: `spec` (a file or "default"), else the one
    recorded with the take if its file still exists, else the default humanoid."""
    return _load_character(spec, take)


def live_settings(take: Take) -> dict[str, Any]:
    """LivePipeline keyword arguments that reproduce the recorded session: the mapping file,
    calibration, filter state and parameters, module names."""
    recorded = take_settings(take)
    settings: dict[str, Any] = {}
    if recorded.overrides is not None:
        settings["mapping_overrides"] = recorded.overrides
    # not the replaying user's calibration file: the recorded one, or none
    settings["calibration"] = recorded.calibration if recorded.calibration is not None else False
    if recorded.filter_enabled is not None:
        settings["filter_enabled"] = recorded.filter_enabled
    for key in ("min_cutoff", "beta"):
        if getattr(recorded, key) is not None:
            settings[key] = getattr(recorded, key)
    if recorded.module_names:
        settings["module_names"] = dict(recorded.module_names)
    return settings


def _load_character(spec: str | None, take: Take) -> tuple[Any, str]:
    from rig.formats import default_character, load_character

    if spec:
        if spec == "default":
            return default_character(), "default"
        if not Path(spec).is_file():
            raise RigError(
                f"--character {spec}: no such file (give a .glb, .gltf or .bvh file, or "
                "'default' for the built-in humanoid)"
            )
        return load_character(spec), spec
    recorded = take_settings(take)
    path = recorded.character_path
    if path and path != "default" and Path(path).is_file():
        return load_character(path), str(path)
    embedded = sorted(n for n in take.attachments if n.startswith(CHARACTER_ATTACHMENT))
    if embedded:
        if recorded.character_error:
            take_settings_warning(take, f"{recorded.character_error}; the embedded one is used")
        return _load_embedded_character(take, embedded[0])
    if recorded.character_error:
        raise FormatError(
            f"{recorded.character_error}; give --character FILE (or 'default') to use "
            "another character"
        )
    return default_character(), "default"


EMBEDDED_SUFFIXES = (".glb", ".gltf", ".bvh")


def _load_embedded_character(take: Take, name: str) -> tuple[Any, str]:
    """The character file embedded in the take (attachment `name`).

    glTF/GLB bytes go only through `rig.formats.gltf.load_gltf_bytes`, which reads no file:
    a buffer or image URI that is not a data: URI (`../../etc/passwd`, an absolute path,
    file://) is a FormatError, never a read relative to wherever a copy would sit. A BVH
    (no URIs) is loaded from a temporary copy. The recorded name is shown escaped, and only
    as one harmless path component does it name the character (no NUL, "/" or "..")."""
    import re

    base = name[len(CHARACTER_ATTACHMENT) :].rsplit("/", 1)[-1]
    label = base.encode("unicode_escape").decode("ascii") or "(no name)"
    where = f"{take.path}: the embedded character {label}"
    stem, suffix = os.path.splitext(base)
    suffix = suffix.lower()
    if suffix not in EMBEDDED_SUFFIXES:
        raise FormatError(
            f"{where} is not a .glb, .gltf or .bvh file; give --character FILE (or 'default')"
        )
    # The stem names the character (and so the exported file's contents), so it is kept, but
    # as one harmless path component: no NUL, control character or separator, not too long.
    safe = (re.sub(r"[\x00-\x1f/\\]+", "_", stem)[:100] or "embedded") + suffix
    data = take.attachments[name]
    shown = f"{label} (embedded in the take)"
    if suffix in (".glb", ".gltf"):
        from rig.formats.gltf import load_gltf_bytes

        return _with_hint(lambda: load_gltf_bytes(data, safe, where)), shown
    import tempfile

    from rig.formats import load_character

    with tempfile.TemporaryDirectory() as folder:
        copy = Path(folder) / safe
        copy.write_bytes(data)
        character = _with_hint(lambda: load_character(copy), copy, where)
    return character, shown


def _with_hint(load: Callable[[], Any], copy: Path | None = None, where: str = "") -> Any:
    """Run `load`; an error names the take's embedded character (not a temporary `copy`) and
    says how to export anyway."""
    try:
        return load()
    except RigError as exc:
        message = str(exc)
        if copy is not None:
            message = message.replace(f"{copy}: ", "").replace(str(copy), "the file")
            message = message if message.startswith(where) else f"{where}: {message}"
        raise FormatError(
            f"{message}; give --character FILE (or 'default') to use another character"
        ) from None


def take_settings_warning(take: Take, message: str) -> None:
    """One more warning about a take's recorded settings, logged like `take_settings`'."""
    _log.warning("rig: warning: %s", message)


def recorded_ik(take: Take, skeleton: Any) -> tuple[dict[str, Any] | None, bool]:
    """The IK pins and grounding recorded with the take (metadata "ik": {"pins": "default" |
    {name: {"joint", "target", "enabled", "chain_length", "rotation", "pole"}}, "ground":
    bool}) as `LivePipeline` arguments (pins, ground). A take recorded without them gets what
    the viewer does by default: `default_pins(skeleton)` (pins None) with grounding. Pins
    whose joint the skeleton lacks (another character) are left out."""
    recorded = take_settings(take)
    if recorded.pins is None:
        return None, recorded.ground
    names = set(skeleton.names)
    pins = {name: pin for name, pin in recorded.pins.items() if pin.joint in names}
    return pins, recorded.ground


class _TakeDriver:
    """The part of `device.driver.Driver` a `LivePipeline` reads (topology, latest(), sample
    listeners, connected, error, events, stats()), fed from a decoded take instead of a link:
    `deliver(sample)` is what the driver's reader thread does with each received sample."""

    events = None
    error = None
    connected = True

    def __init__(self) -> None:
        self.topology: Any = None
        self._latest: Any = None
        self._listeners: list[Callable[[Any], None]] = []

    def latest(self) -> Any:
        return self._latest

    def add_sample_listener(self, fn: Callable[[Any], None]) -> None:
        self._listeners.append(fn)

    def remove_sample_listener(self, fn: Callable[[Any], None]) -> None:
        self._listeners.remove(fn)

    def stats(self) -> None:
        return None

    def deliver(self, sample: Any) -> None:
        self._latest = sample
        for fn in self._listeners:
            fn(sample)


@dataclass
class TakePoses:
    """What the live pipeline shows at each exported frame (T frames, J joints, K channels).

    local_rotations (T, J, 4) after mapping and IK; root_translation (T, 3) metres, the root's
    local translation (moved by floor grounding); angles (T, K) radians after calibration and
    the filter, in the columns of the channel keys asked for (NaN where a channel is absent).
    """

    local_rotations: np.ndarray
    root_translation: np.ndarray
    angles: np.ndarray


def _segment_sample(segment: TakeSegment, i: int) -> Any:
    """Sample `i` of a segment as the driver delivers it (`device.driver.Sample`)."""
    from device.driver import Sample

    s = segment.samples
    return Sample(
        int(s.sequence[i]),
        int(s.device_time_us[i]),
        int(s.host_time_ns[i]),
        int(s.topology_generation[i]),
        s.counts[i],
        segment.angles[i],
        s.faults[i],
        int(s.flags[i]),
    )


def take_poses(
    character: Any,
    take: Take,
    decoded: DecodedTake,
    frame_ns: np.ndarray,
    keys: list[tuple[int, int]],
    *,
    use_filter: bool | None = None,
    pins: bool = True,
    progress: Callable[[float], None] | None = None,
) -> TakePoses:
    """Run a `rig.live.LivePipeline` over the take's samples and keep its pose at each frame
    time `frame_ns` (T,) host ns: the recorded mapping, calibration, filter settings, IK pins
    and grounding, as the viewer showed them live. `use_filter`: None the One Euro filter as
    recorded (on, with the recorded parameters, unless the take was recorded with it off; on
    when not recorded, as the viewer starts), True on with the recorded parameters, False
    off. When filtering, every sample goes through the pipeline's sample listener (as from
    the driver's reader thread), so the filter runs at the device's rate as it did live;
    without the filter only the newest sample at or before each frame is delivered.
    `pins=False`: no pins, no grounding. `decoded` holds the raw angles (the pipeline applies
    the calibration itself); `keys` are the channel columns of `TakePoses.angles` (see
    `take_channels`)."""
    from rig.live import LivePipeline

    settings = live_settings(take)
    if use_filter is None:
        use_filter = settings.get("filter_enabled", True)  # what the viewer showed
    settings["filter_enabled"] = use_filter = bool(use_filter)
    pin_set, ground = recorded_ik(take, character.skeleton) if pins else ({}, False)
    driver = _TakeDriver()
    pipeline = LivePipeline(
        character, driver, pins=pin_set, ground=ground, filter_rate="device", **settings
    )
    count = len(frame_ns)
    local = np.empty((count, character.skeleton.num_joints, 4))
    root = np.empty((count, 3))
    angles = np.full((count, len(keys)), np.nan)
    column = {key: i for i, key in enumerate(keys)}
    segments = decoded.segments
    starts = np.array([seg.host_time_ns[0] for seg in segments], np.int64)
    owner = np.clip(np.searchsorted(starts, frame_ns, side="right") - 1, 0, None)
    current = -1
    segment = segments[0]
    cols = np.zeros(0, np.int64)
    delivered = 0
    try:
        for f in range(count):
            if owner[f] != current:
                current = int(owner[f])
                segment = segments[current]
                driver.topology = segment.topology
                pipeline.update()  # picks the topology up: new mapping, offsets and filter
                cols = np.array([column[k] for k in _channel_keys(segment.topology)], np.int64)
                delivered = 0
            # The newest sample at or before the frame (the first one for frames before it).
            stop = max(1, int(np.searchsorted(segment.host_time_ns, frame_ns[f], side="right")))
            for i in range(delivered if use_filter else max(delivered, stop - 1), stop):
                driver.deliver(_segment_sample(segment, i))
            delivered = max(delivered, stop)
            frame = pipeline.update(int(frame_ns[f]))
            local[f] = frame.local_rotations
            root[f] = frame.root_translation
            angles[f, cols] = frame.filtered_angles
            if progress is not None and not f & 0xFF:
                progress(f / count)
    finally:
        pipeline.close()
    return TakePoses(local, root, angles)


def export_take(
    take_path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    character: str | None = None,
    fps: float = 30.0,
    trim: tuple[float | None, float | None] = (None, None),
    use_filter: bool | None = None,
    pins: bool = True,
    progress: bool = True,
) -> ExportResult:
    """Export a take to BVH, glTF/GLB or CSV (chosen by the output's suffix): the pose the
    live pipeline showed (`take_poses`: the recorded mapping, calibration, One Euro filter,
    IK pins and grounding; `use_filter=False` exports the unfiltered angles, True forces the
    filter on; `pins=False` leaves pins and grounding out). CSV holds the channel angles
    after calibration and the filter. Recorded settings of the wrong type are left out with
    a warning (`ExportResult.warnings`, also logged); the samples are always exported."""
    out = Path(output)
    suffix = out.suffix.lower()
    if suffix not in EXPORT_SUFFIXES:
        raise RigError(
            f"{out}: unknown export format {suffix or '(no suffix)'}; use .bvh, .glb or .csv"
        )
    if not out.parent.resolve().is_dir():
        raise RigError(f"{out}: the folder {out.parent} does not exist")
    if not fps > 0 or not math.isfinite(fps):
        raise RigError(f"--fps {fps}: must be a positive number of frames per second")
    from rig.progress import Progress

    with (
        Take.open(take_path) as take,
        Progress(f"exporting {out.name}", total=100, enabled=progress) as bar,
    ):
        origin = take.start_ns
        start_ns = origin + int(round((trim[0] or 0.0) * 1e9))
        end_ns = take.end_ns if trim[1] is None else origin + int(round(trim[1] * 1e9))
        end_ns = min(end_ns, take.end_ns)
        if end_ns < start_ns:
            raise RigError(
                f"--trim: the take is {take.duration_s:.3f} s long; nothing left to export"
            )
        # The character first: a bad character record or embedded file is an error before
        # the long decode, not after it.
        recorded = take_settings(take)
        char, char_name = _load_character(character, take)
        bar.update(description="decoding")  # the long part: 80 % of the bar
        decoded = decode_take(
            take, start_ns, end_ns + 1, progress=lambda f: bar.update(completed=80 * f)
        )
        if not decoded.segments:
            raise FormatError(f"{take_path}: the take holds no samples to export")
        bar.update(completed=80, description="posing")
        frame_ns = frame_times_ns(start_ns, end_ns, fps)
        count = len(frame_ns)
        times_s = (frame_ns - start_ns) / 1e9
        if use_filter is None:
            use_filter = recorded.filter_enabled is not False  # as the viewer showed it
        keys, names = take_channels(decoded, _recorded_module_names(take))
        poses = take_poses(
            char, take, decoded, frame_ns, keys, use_filter=use_filter, pins=pins,
            progress=lambda f: bar.update(completed=80 + 12 * f),
        )  # fmt: skip
        bar.update(completed=92, description="writing")
        if suffix == ".csv":
            _write_csv(out, times_s, names, poses.angles)
            bar.update(completed=100)
            return ExportResult(
                out, "csv", count, fps, float(times_s[-1]), "", _damage(take.recovery),
                use_filter, recorded.warnings,
            )  # fmt: skip
        skeleton = char.skeleton
        translations = np.broadcast_to(
            skeleton.rest_translations, (count, skeleton.num_joints, 3)
        ).copy()
        translations[:, int(np.flatnonzero(skeleton.parents < 0)[0])] = poses.root_translation
        if suffix == ".bvh":
            from rig.formats import save_bvh

            save_bvh(out, skeleton, (translations, poses.local_rotations), fps=fps)
            kind = "bvh"
        else:
            from rig.animation import Animation
            from rig.formats import save_gltf

            clip = Animation.from_frames(
                out.stem or "take", fps, translations, poses.local_rotations,
                list(skeleton.names),
            )  # fmt: skip
            save_gltf(out, char, [clip])
            kind = "gltf"
        bar.update(completed=100)
        return ExportResult(
            out, kind, count, fps, float(times_s[-1]), char_name, _damage(take.recovery),
            use_filter, recorded.warnings,
        )  # fmt: skip


def _damage(recovery: Recovery) -> str:
    """One line on a take that was only partly readable ("" when it was intact)."""
    if recovery.complete:
        return ""
    return (
        f"the take is damaged: {recovery.recovered_bytes} of {recovery.file_bytes} bytes "
        f"readable; {recovery.reason}; what was recovered is used"
    )


def _write_csv(path: Path, times_s: np.ndarray, names: list[str], angles: np.ndarray) -> None:
    """time_s, then one column per channel (radians); empty cells where a channel is absent."""
    try:
        with open(path, "w", encoding="utf-8", newline="") as f:
            f.write(",".join(["time_s", *names]) + "\n")
            for t, row in zip(times_s, angles, strict=True):
                cells = ["" if np.isnan(v) else repr(float(v)) for v in row]
                f.write(f"{t:.6f}," + ",".join(cells) + "\n")
    except OSError as exc:
        raise RigError(f"{path}: cannot write the CSV file: {exc}") from exc


def _recorded_module_names(take: Take) -> dict[int, str]:
    """{module id: name} recorded with the mapping (checked by `take_settings`)."""
    return dict(take_settings(take).module_names)


def take_path_factory(folder: str | os.PathLike[str] = ".", prefix: str = "take"):
    """A path factory for `SessionRecorder` (the viewer's R key): each call gives a new
    `FOLDER/PREFIX-YYYYmmdd-HHMMSS[-N].mcap` (the folder is created)."""
    import time as _time

    base = Path(folder)

    def next_path() -> Path:
        base.mkdir(parents=True, exist_ok=True)
        stamp = _time.strftime("%Y%m%d-%H%M%S")
        path = base / f"{prefix}-{stamp}.mcap"
        n = 2
        while path.exists():
            path = base / f"{prefix}-{stamp}-{n}.mcap"
            n += 1
        return path

    return next_path


def live_recorder(
    driver: Any,
    pipeline: Any = None,
    folder: str | os.PathLike[str] = ".",
    prefix: str = "take",
    character: Any = None,
) -> Any:
    """A `SessionRecorder` for the viewer's R key: attached to `driver` now, each take a new
    timestamped file in `folder`, recording the pipeline's character, mapping file, host
    calibration and filter state as they are when the take starts.

        recorder = live_recorder(driver, pipeline)
        run_viewer(character, pipeline, options, recorder=recorder)
        recorder.stop()        # finishes a take still running when the viewer closes
    """
    from device.recording import SessionRecorder

    def metadata() -> dict[str, Any]:
        from rig.filters import DEFAULT_BETA, DEFAULT_D_CUTOFF_HZ, DEFAULT_MIN_CUTOFF_HZ

        filters: dict[str, Any] = {
            "min_cutoff": DEFAULT_MIN_CUTOFF_HZ,
            "beta": DEFAULT_BETA,
            "d_cutoff": DEFAULT_D_CUTOFF_HZ,
            "enabled": bool(getattr(pipeline, "filter_enabled", True)),
        }
        live_filter = getattr(pipeline, "_filter", None)  # the pipeline's current OneEuroFilter
        if live_filter is not None:
            filters.update(_filter_record(live_filter))
        calibration = getattr(pipeline, "calibration", None)
        mapping = getattr(pipeline, "mapping", None) or getattr(pipeline, "overrides", None)
        return recorded_metadata(
            character=character if character is not None else getattr(pipeline, "character", None),
            mapping=mapping,
            filters=filters,
            calibration=calibration if getattr(calibration, "modules", None) else None,
            module_names=getattr(pipeline, "module_names", None),
            pins=getattr(pipeline, "pins", "default"),
            ground=bool(getattr(pipeline, "ground", True)),
        )

    def attachments() -> dict[str, tuple[str, bytes]]:
        who = character if character is not None else getattr(pipeline, "character", None)
        return recorded_attachments(who)

    recorder = SessionRecorder(
        take_path_factory(folder, prefix), metadata=metadata, attachments=attachments
    )
    recorder.attach(driver)
    return recorder


def describe_export(result: ExportResult) -> str:
    what = {"bvh": "BVH motion", "gltf": "glTF character + clip", "csv": "CSV angles"}[result.kind]
    extra = f", character {result.character}" if result.character else ""
    extra += ", One Euro filter as recorded" if result.filtered else ", unfiltered"
    return (
        f"wrote {result.path} ({what}: {result.frames} frames at {result.fps:g} fps, "
        f"{result.duration_s:.3f} s{extra})"
    )


def recorded_metadata(
    *,
    character: Any = None,
    mapping: Any = None,
    filters: Any = None,
    calibration: Any = None,
    module_names: dict[int, str] | None = None,
    pins: Any = "default",
    ground: bool = True,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The rig-level metadata records of a take as plain JSON values (device/recording.py
    knows no rig objects).

    character    a path, "default", or a Character (its `source` path and name)
    mapping      a mapping file path, `MappingOverrides` or `Mapping` -> {"text", "source",
                 "module_names"}
    filters      a OneEuroFilter or a dict -> {"min_cutoff", "beta", "d_cutoff", "enabled"}
    calibration  a `Calibration` or a calibration file path -> {"toml"}
    module_names  {module id: name} (e.g. the simulated assembly's), kept with the mapping
    pins, ground  the live pipeline's IK pins ({name: rig.live.Pin}, or "default" for
                  `default_pins` of whatever character exports it) and floor grounding ->
                  "ik": {"pins", "ground"} (read back by `recorded_ik`)
    """
    out: dict[str, Any] = {
        "character": _character_record(character),
        "ik": _ik_record(pins, ground),
    }
    if mapping is not None or module_names:
        out["mapping"] = _mapping_record(mapping)
        if module_names:
            out["mapping"]["module_names"].update(
                {f"0x{int(k):08X}": str(v) for k, v in module_names.items()}
            )
    if filters is not None:
        out["filters"] = _filter_record(filters)
    if calibration is not None:
        out["calibration"] = _calibration_record(calibration)
    out.update(extra or {})
    return out


CHARACTER_ATTACHMENT = "character/"
MAX_EMBEDDED_CHARACTER = 32 * 2**20


def recorded_attachments(character: Any = None) -> dict[str, tuple[str, bytes]]:
    """Attachments of a take: the character file itself when it is self-contained (.glb,
    .bvh) and at most 32 MiB, so exports and replays find it on another machine."""
    if character is None or character == "default":
        return {}
    source = (
        character
        if isinstance(character, (str, os.PathLike))
        else getattr(character, "source", None)
    )
    if not source:
        return {}
    path = Path(source)
    media = {".glb": "model/gltf-binary", ".bvh": "text/plain"}.get(path.suffix.lower())
    if media is None or _is_default_character_file(path) or not path.is_file():
        return {}
    if path.stat().st_size > MAX_EMBEDDED_CHARACTER:
        return {}
    return {CHARACTER_ATTACHMENT + path.name: (media, path.read_bytes())}


def _character_record(character: Any) -> dict[str, Any]:
    if character is None or character == "default":
        return {"path": "default", "name": "default"}
    if isinstance(character, (str, os.PathLike)):
        path = Path(character)
        if _is_default_character_file(path):
            return {"path": "default", "name": "default"}
        return {"path": str(path.resolve()), "name": path.stem}
    source = getattr(character, "source", None)
    name = str(getattr(character, "name", ""))
    if not source or _is_default_character_file(Path(source)):
        return {"path": "default", "name": name or "default"}
    return {"path": str(Path(source).resolve()), "name": name}


def _is_default_character_file(path: Path) -> bool:
    """True for the packaged default humanoid (recorded as "default": it moves with installs)."""
    try:
        from rig.formats.default import default_character_path

        return path.resolve() == Path(default_character_path()).resolve()
    except (ImportError, OSError):
        return False


def _mapping_record(mapping: Any) -> dict[str, Any]:
    names: dict[str, str] = {}
    if hasattr(mapping, "module_names"):  # a built Mapping
        names = {f"0x{int(k):08X}": str(v) for k, v in mapping.module_names.items()}
        mapping = mapping.overrides
    if mapping is None:
        return {"text": "", "source": "", "module_names": names}
    if isinstance(mapping, (str, os.PathLike)):
        path = Path(mapping)
        try:
            return {"text": path.read_text(encoding="utf-8"), "source": str(path),
                    "module_names": names}  # fmt: skip
        except OSError as exc:
            raise RigError(f"mapping file {path}: cannot be read: {exc.strerror or exc}") from None
    return {
        "text": str(getattr(mapping, "text", "")),
        "source": str(getattr(mapping, "source", "")),
        "module_names": names,
    }


def _filter_record(filters: Any) -> dict[str, Any]:
    if isinstance(filters, dict):
        return _plain(filters)
    out: dict[str, Any] = {}
    for key in ("min_cutoff", "beta", "d_cutoff"):
        value = getattr(filters, key, None)
        if value is not None:
            array = np.asarray(value, np.float64)
            out[key] = float(array.flat[0]) if np.all(array == array.flat[0]) else array.tolist()
    if hasattr(filters, "enabled"):
        out["enabled"] = bool(filters.enabled)
    return out


def _calibration_record(calibration: Any) -> dict[str, Any]:
    if isinstance(calibration, (str, os.PathLike)):
        from rig.calibration import Calibration

        calibration = Calibration.load(calibration)
    return {"toml": calibration.to_toml()}


def _ik_record(pins: Any, ground: bool) -> dict[str, Any]:
    if not isinstance(pins, dict):
        return {"pins": "default", "ground": bool(ground)}
    out: dict[str, Any] = {}
    for name, pin in pins.items():
        target = pin.target
        out[str(name)] = {
            "joint": str(pin.joint),
            "target": target
            if target is None or isinstance(target, str)
            else _plain(np.asarray(target, np.float64)),
            "enabled": bool(pin.enabled),
            "chain_length": int(pin.chain_length),
            "rotation": None if pin.rotation is None else _plain(np.asarray(pin.rotation)),
            "pole": None if pin.pole is None else _plain(np.asarray(pin.pole)),
        }
    return {"pins": out, "ground": bool(ground)}


def _plain(value: Any) -> Any:
    """Dataclasses, numpy arrays and paths -> JSON-able values."""
    import dataclasses

    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if hasattr(value, "to_dict"):
        return _plain(value.to_dict())
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    try:
        json.dumps(value)
        return value
    except TypeError:
        return str(value)


__all__ = [
    "ExportResult",
    "FRAMES_TOPIC",
    "Gap",
    "SessionInfo",
    "TakeSettings",
    "channel_names",
    "describe_export",
    "export_take",
    "format_info",
    "frame_times_ns",
    "recorded_ik",
    "parse_trim",
    "recorded_metadata",
    "resample_angles",
    "session_info",
    "take_channels",
    "take_poses",
    "take_settings",
]
