"""`export_take`: a take to BVH, glTF/GLB (the character with the clip) or CSV (per-channel
angles), posed as the live pipeline showed it (`rig.session.poses.TakePoser`), decoded,
posed and written block by block: BVH motion lines and CSV rows go to the file as they are
posed, a glTF clip keeps only its float32 keys until the file is written; the output is
written under a temporary name beside it and renamed when complete.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from device.recording import Recovery, Take, TakeDecoder
from rig.errors import FormatError, RigError
from rig.session.character import load_take_character
from rig.session.poses import (
    POSE_BLOCK_FRAMES,
    PosedBlock,
    TakePoser,
    channel_keys,
    frame_times_ns,
)
from rig.session.settings import take_settings

if TYPE_CHECKING:
    from rig.character import Character
    from rig.formats.bvh import BvhWriter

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
    block_frames: int = POSE_BLOCK_FRAMES,
) -> ExportResult:
    """Export a take to BVH, glTF/GLB or CSV (chosen by the output's suffix): the pose the
    live pipeline showed (`TakePoser`: the recorded mapping, calibration, One Euro filter,
    IK pins and grounding; `use_filter=False` exports the unfiltered angles, True forces the
    filter on; `pins=False` leaves pins and grounding out). CSV holds the channel angles
    after calibration and the filter. Recorded settings of the wrong type are left out with
    a warning (`ExportResult.warnings`, also logged); the samples are always exported.
    `block_frames`: frames posed and written at a time (the bytes are the same for any)."""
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
        frame_ns = frame_times_ns(start_ns, end_ns, fps)
        count = len(frame_ns)
        times_s = (frame_ns - start_ns) / 1e9
        if use_filter is None:
            use_filter = recorded.filter_enabled is not False  # as the viewer showed it
        poser = TakePoser(
            char, take, frame_ns, use_filter=use_filter, pins=pins,
            module_names=_recorded_module_names(take), block_frames=block_frames,
        )  # fmt: skip
        # Decoded, posed and written block by block: memory is bounded by the output (glTF's
        # float32 keys) or by a block (BVH, CSV), not by the take.
        decoder = TakeDecoder(take, start_ns, end_ns + 1)
        bar.update(description="decoding and posing")
        kind = {".csv": "csv", ".bvh": "bvh"}.get(suffix, "gltf")
        with (
            _replaced(out) as part,
            contextlib.closing(
                _sink(kind, part, char, poser, times_s, fps, out.stem or "take")
            ) as sink,
        ):
            for block in poser.blocks(decoder):
                sink.add(block)
                bar.update(completed=95 * (block.first + len(block.local_rotations)) / count)
            if not poser.segments:
                raise FormatError(f"{take_path}: the take holds no samples to export")
            bar.update(completed=95, description="writing")
            sink.finish()
        bar.update(completed=100)
        return ExportResult(
            path=out, kind=kind, frames=count, fps=fps, duration_s=float(times_s[-1]),
            character="" if kind == "csv" else char_name, damage=_damage(take.recovery),
            filtered=use_filter, warnings=recorded.warnings,
        )  # fmt: skip


class _Sink(Protocol):
    """Where an export's posed blocks go, in frame order; `finish()` completes the file,
    `close()` lets go of what it holds (also after an error)."""

    def add(self, block: PosedBlock) -> None: ...

    def finish(self) -> None: ...

    def close(self) -> None: ...


def _sink(
    kind: str,
    path: Path,
    character: Character,
    poser: TakePoser,
    times_s: np.ndarray,
    fps: float,
    clip_name: str,
) -> _Sink:
    """The writer of `kind` ("csv", "bvh", "gltf") onto `path`, for the frames at `times_s`
    (T,) seconds of `poser`."""
    if kind == "csv":
        return _CsvSink(path, poser, times_s)
    if kind == "bvh":
        return _BvhSink(path, character, len(times_s), fps)
    return _GltfSink(path, character, len(times_s), fps, clip_name)


@contextlib.contextmanager
def _replaced(out: Path) -> Iterator[Path]:
    """A temporary path beside `out` that replaces `out` when the block succeeds (removed
    when it fails: a failed export leaves no half-written file and keeps an older one)."""
    part = out.with_name(f".{out.stem}.{os.getpid()}.part{out.suffix}")
    try:
        yield part
        os.replace(part, out)
    except OSError as exc:
        # (the take was opened and checked before: this is the output's folder or disk)
        raise RigError(f"{out}: cannot write the export: {exc}") from exc
    finally:
        part.unlink(missing_ok=True)


def _root(character: Character) -> int:
    """The first root joint (the one whose local translation grounding moves)."""
    return int(np.flatnonzero(character.skeleton.parents < 0)[0])


class _CsvSink:
    """time_s, then one column per channel (radians); empty cells where a channel is absent.
    Rows go to a temporary file as they are posed (a later topology's channels are new
    columns on the right, so rows written before them lack only empty cells); `finish`
    writes the header, then the rows, those cells added."""

    def __init__(self, path: Path, poser: TakePoser, times_s: np.ndarray) -> None:
        self._path = path
        self._poser = poser
        self._times_s = times_s
        self._rows = tempfile.TemporaryFile("w+", encoding="utf-8", newline="", dir=path.parent)
        self._columns: set[int] = set()  # the column counts rows were written with

    def add(self, block: PosedBlock) -> None:
        keys = self._poser.channel_keys
        column = {key: i for i, key in enumerate(keys)}
        n = len(block.filtered_angles)
        angles = np.full((n, len(keys)), np.nan)
        cols = [column[key] for key in channel_keys(block.topology)]
        angles[:, cols] = block.filtered_angles
        times = self._times_s[block.first : block.first + n].tolist()
        self._columns.add(len(keys))
        # Python floats (repr as the whole-take export wrote them); NaN (v != v): empty
        cells = ["" if v != v else repr(v) for v in angles.ravel().tolist()]
        width = len(keys)
        self._rows.write(
            "".join(
                f"{t:.6f}," + ",".join(cells[r * width : (r + 1) * width]) + "\n"
                for r, t in enumerate(times)
            )
        )

    def finish(self) -> None:
        width = len(self._poser.channel_keys)
        self._rows.seek(0)
        with open(self._path, "w", encoding="utf-8", newline="") as f:
            f.write(",".join(["time_s", *self._poser.channel_names]) + "\n")
            if self._columns <= {width}:
                shutil.copyfileobj(self._rows, f)
                return
            for line in self._rows:
                # "t,c1,...,ck": k commas (also for no cell: "t," reads as one empty cell)
                missing = width - line.count(",")
                f.write(line if missing <= 0 else line[:-1] + "," * missing + "\n")

    def close(self) -> None:
        self._rows.close()


class _BvhSink:
    """The BVH motion lines of each block straight to the file (`rig.formats.bvh.BvhWriter`,
    the header written with the first block: the frame count is known up front)."""

    def __init__(self, path: Path, character: Character, frames: int, fps: float) -> None:
        from rig.formats.bvh import BvhFrames

        self._skeleton = character.skeleton
        self._joint_frames = BvhFrames(path, character.skeleton)
        self._frames = frames
        self._fps = fps
        self._root = _root(character)
        self._file = open(path, "w", encoding="utf-8", newline="\n")
        self._writer: BvhWriter | None = None

    def add(self, block: PosedBlock) -> None:
        from rig.formats.bvh import BvhWriter

        sk = self._skeleton
        n = len(block.local_rotations)
        translations = np.broadcast_to(sk.rest_translations, (n, sk.num_joints, 3)).copy()
        translations[:, self._root] = block.root_translation
        if self._writer is None:
            # position channels for joints whose translation moves: the root alone moves in
            # an export (every other joint keeps its rest translation), so one frame tells
            self._writer = BvhWriter(
                self._file, self._joint_frames, frames=self._frames, fps=self._fps,
                translated=self._joint_frames.animated_translations(translations[:1]),
            )  # fmt: skip
        self._writer.write(translations, block.local_rotations)

    def finish(self) -> None:
        self._file.close()

    def close(self) -> None:
        self._file.close()


class _GltfSink:
    """The character with the take's clip: the clip's float32 keys accumulate block by block
    (`rig.formats.gltf.write.SampledClipBuilder`), the .glb is written at the end."""

    def __init__(
        self, path: Path, character: Character, frames: int, fps: float, name: str
    ) -> None:
        from rig.formats.gltf.write import SampledClipBuilder

        self._path = path
        self._character = character
        self._clip = SampledClipBuilder(
            name, fps, character.skeleton, frames, translated=[_root(character)],
            morph_targets=character.morph_names(),
        )  # fmt: skip

    def add(self, block: PosedBlock) -> None:
        self._clip.add(block.local_rotations, block.root_translation[:, None], block.morph_weights)

    def finish(self) -> None:
        from rig.formats import save_gltf

        save_gltf(self._path, self._character, [self._clip.clip()])

    def close(self) -> None:
        pass


def _damage(recovery: Recovery) -> str:
    """One line on a take that was only partly readable ("" when it was intact)."""
    if recovery.complete:
        return ""
    return (
        f"the take is damaged: {recovery.recovered_bytes} of {recovery.file_bytes} bytes "
        f"readable; {recovery.reason}; what was recovered is used"
    )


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
