"""`export_take`: a take to BVH, glTF/GLB (the character with the clip) or CSV (per-channel
angles), posed as the live pipeline showed it (`rig.session.poses.take_poses`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from device.recording import Recovery, Take, decode_take
from rig.errors import FormatError, RigError
from rig.session.character import load_take_character
from rig.session.poses import frame_times_ns, take_channels, take_poses
from rig.session.settings import take_settings

__all__ = ["EXPORT_SUFFIXES", "ExportResult", "describe_export", "export_take", "parse_trim"]

EXPORT_SUFFIXES = (".bvh", ".glb", ".csv")


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    """What `export_take` wrote."""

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
        char, char_name = load_take_character(character, take)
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
                path=out, kind="csv", frames=count, fps=fps, duration_s=float(times_s[-1]),
                character="", damage=_damage(take.recovery), filtered=use_filter,
                warnings=recorded.warnings,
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
            path=out, kind=kind, frames=count, fps=fps, duration_s=float(times_s[-1]),
            character=char_name, damage=_damage(take.recovery), filtered=use_filter,
            warnings=recorded.warnings,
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


def describe_export(result: ExportResult) -> str:
    what = {"bvh": "BVH motion", "gltf": "glTF character + clip", "csv": "CSV angles"}[result.kind]
    extra = f", character {result.character}" if result.character else ""
    extra += ", One Euro filter as recorded" if result.filtered else ", unfiltered"
    return (
        f"wrote {result.path} ({what}: {result.frames} frames at {result.fps:g} fps, "
        f"{result.duration_s:.3f} s{extra})"
    )
