"""The on-disk motion library: a folder with a JSON manifest and one .npz per clip.

    LIB/manifest.json
        {"format": "tangible-rig motion library", "version": 1,
         "fps": 30.0,                          the rate every clip is sampled at
         "reference": {"names": [...], "parents": [...], "rest_translations": [[x, y, z], ...],
                       "rest_rotations": [[x, y, z, w], ...]},   the skeleton clips are on
         "clips": [{"name", "file" (absolute path), "size" (bytes), "mtime_ns", "sha256",
                    "animation" (index in the file), "frames", "duration_s", "source_fps",
                    "data" (file name under clips/)}, ...],
         "failed": [{"file", "size", "mtime_ns", "sha256", "error"}, ...]}
    LIB/clips/<sha256[:16]>_<animation>.npz  (uncompressed, float64)
        rotations (T, J, 4)  local rotations on the reference skeleton
        root      (T, 3)     metres, the root joint's translation
        matched   (J,) bool  reference joints the source drives

`build_library` indexes new or changed files only: a file whose size and modification time
are those recorded is kept as it is; one whose bytes hash (SHA-256) to the recorded value is
kept too (only its time is updated). Files that failed keep failing quietly until they change
(they are listed in `failed` and reported again). Files gone from the folders are dropped.
`load_library` reads the manifest and arrays (no character file, no retargeting) and derives
the per-frame features (`rig.library.features`).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import FormatError, RigError
from rig.library.features import heading_frame, heading_yaw, velocities, world_positions
from rig.skeleton import Skeleton, forward_kinematics

__all__ = [
    "FORMAT",
    "LIBRARY_FPS",
    "BuildReport",
    "ClipInfo",
    "MotionLibrary",
    "build_library",
    "load_library",
    "motion_files",
]

FORMAT = "tangible-rig motion library"
VERSION = 1
LIBRARY_FPS = 30.0  # Kovar et al. subsample their 120 fps mocap to 30 fps
MANIFEST = "manifest.json"
CLIP_DIR = "clips"
SUFFIXES = (".bvh", ".glb", ".gltf")


@dataclass(frozen=True)
class ClipInfo:
    """One clip of the library: its name, source file, frame range in the library's arrays
    (frames start .. stop - 1), and metadata."""

    name: str
    file: str
    start: int
    stop: int
    duration_s: float
    source_fps: float | None

    @property
    def frames(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True, eq=False)
class MotionLibrary:
    """A loaded library, read-only: N frames of C clips on `skeleton` at `fps`.

    clips           (C,) ClipInfo in order; clip_starts (C + 1,) int64 their first frames + N
    clip_of         (N,) int64 the clip of each frame
    rotations       (N, J, 4) local rotations; root (N, 3) metres the root translation
    matched         (C, J) bool the joints each clip's source drives
    positions       (N, J, 3) metres, world joint positions
    yaw             (N,) radians, the root's heading
    local_positions (N, J, 3) metres, positions in the heading frame
    local_velocities (N, J, 3) m/s in the heading frame
    """

    path: Path
    fps: float
    skeleton: Skeleton
    clips: tuple[ClipInfo, ...]
    clip_starts: np.ndarray
    clip_of: np.ndarray
    rotations: np.ndarray
    root: np.ndarray
    matched: np.ndarray
    positions: np.ndarray
    yaw: np.ndarray
    local_positions: np.ndarray
    local_velocities: np.ndarray

    @property
    def frame_count(self) -> int:
        return len(self.clip_of)

    def clip_index(self, name: str) -> int:
        """The index of the clip named `name` (or whose file stem it is); RigError listing
        some names when there is none."""
        for i, c in enumerate(self.clips):
            if c.name == name:
                return i
        names = ", ".join(c.name for c in self.clips[:12])
        raise RigError(f"{self.path}: no clip {name!r} in the library (it has {names} ...)")


@dataclass
class BuildReport:
    """What `build_library` did: clip names newly indexed, files kept unchanged, files that
    failed (file, error), files removed from the index."""

    indexed: list[str] = field(default_factory=list)
    unchanged: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    clips: int = 0
    frames: int = 0


def motion_files(folders: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Every .bvh/.glb/.gltf file under `folders` (recursively), sorted, absolute.
    FileNotFoundError for a folder that does not exist."""
    out: set[Path] = set()
    for folder in folders:
        root = Path(folder)
        if not root.exists():
            raise FileNotFoundError(2, "No such file or directory", str(root))
        if root.is_file():
            candidates = [root]
        else:
            candidates = [p for p in root.rglob("*") if p.is_file()]
        out.update(p.resolve() for p in candidates if p.suffix.lower() in SUFFIXES)
    return sorted(out)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _skeleton_record(sk: Skeleton) -> dict:
    return {
        "names": list(sk.names),
        "parents": [int(p) for p in sk.parents],
        "rest_translations": sk.rest_translations.tolist(),
        "rest_rotations": sk.rest_rotations.tolist(),
    }


def _skeleton_from_record(record: dict) -> Skeleton:
    names = tuple(record["names"])
    j = len(names)
    parents = np.array(record["parents"], np.int32)
    rest_t = np.array(record["rest_translations"], np.float64).reshape(j, 3)
    rest_q = np.array(record["rest_rotations"], np.float64).reshape(j, 4)
    scales = np.ones((j, 3))
    sk = Skeleton(names, parents, rest_t, rest_q, scales, np.tile(np.eye(4), (j, 1, 1)))
    bind = forward_kinematics(sk, rest_q)
    return Skeleton(names, parents, rest_t, rest_q, scales, np.linalg.inv(bind))


def _read_manifest(lib: Path) -> dict | None:
    path = lib / MANIFEST
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: not a motion library manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise FormatError(f"{path}: not a motion library (no {FORMAT!r} format field)")
    return manifest


def build_library(
    folders: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    *,
    fps: float = LIBRARY_FPS,
    on_file: Callable[[int, int, str], None] | None = None,
) -> BuildReport:
    """Index every motion file under `folders` into the library folder `output` (created;
    an existing library there is updated: only new or changed files are read, see the module
    doc). Each clip is retargeted onto the default character's skeleton at `fps`. A file that
    cannot be read is recorded in the report and skipped. `on_file(done, total, name)` is
    called after each file (a progress bar)."""
    from rig.formats import default_character
    from rig.formats.posing import foot_contacts
    from rig.library.features import clip_motions

    lib = Path(output)
    if lib.exists() and not lib.is_dir():
        raise RigError(f"{lib}: exists and is not a folder; a library is a folder")
    files = motion_files(folders)
    old = _read_manifest(lib) if lib.exists() else None
    if old is not None and (old.get("version") != VERSION or old.get("fps") != fps):
        old = None  # another format version or rate: index everything again
    old_clips: dict[str, list[dict]] = {}
    old_failed: dict[str, dict] = {}
    if old is not None:
        for c in old.get("clips", []):
            old_clips.setdefault(c["file"], []).append(c)
        old_failed = {f["file"]: f for f in old.get("failed", [])}
    (lib / CLIP_DIR).mkdir(parents=True, exist_ok=True)
    report = BuildReport()
    character = None
    clips: list[dict] = []
    failed: list[dict] = []
    for done, path in enumerate(files, start=1):
        key = str(path)
        stat = path.stat()
        record = {"file": key, "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}
        previous = old_clips.get(key) or ([old_failed[key]] if key in old_failed else [])
        same = bool(previous) and all(
            p["size"] == stat.st_size and p["mtime_ns"] == stat.st_mtime_ns for p in previous
        )
        digest = None
        if previous and not same:
            digest = _sha256(path)
            same = all(p["size"] == stat.st_size and p["sha256"] == digest for p in previous)
        if same and all("error" in p or (lib / CLIP_DIR / p["data"]).is_file() for p in previous):
            for p in previous:
                p.update(record)
                if "error" in p:
                    failed.append(p)
                    report.failed.append((key, p["error"]))
                else:
                    clips.append(p)
            report.unchanged.append(key)
        else:
            digest = digest or _sha256(path)
            record["sha256"] = digest
            if character is None:
                character = default_character()
                contacts = foot_contacts(character)
            try:
                motions = clip_motions(path, character.skeleton, fps, contacts)
            except (RigError, OSError, MemoryError) as exc:
                failed.append({**record, "error": str(exc)})
                report.failed.append((key, str(exc)))
            else:
                for k, m in enumerate(motions):
                    data = f"{digest[:16]}_{k}.npz"
                    np.savez(
                        lib / CLIP_DIR / data, rotations=m.rotations, root=m.root,
                        matched=m.matched_joints,
                    )  # fmt: skip
                    frames = len(m.rotations)
                    clips.append({
                        **record, "name": m.name, "animation": k, "frames": frames,
                        "duration_s": (frames - 1) / fps, "source_fps": m.source_fps,
                        "data": data,
                    })  # fmt: skip
                    report.indexed.append(m.name)
        if on_file is not None:
            on_file(done, len(files), path.name)
    if not clips:
        raise RigError(
            f"no clip could be indexed from {', '.join(map(str, folders))} "
            f"({len(files)} motion files found, {len(failed)} failed)"
        )
    kept = {str(p) for p in files}
    report.removed = sorted(f for f in old_clips if f not in kept)
    used = {c["data"] for c in clips}
    for stale in (lib / CLIP_DIR).glob("*.npz"):
        if stale.name not in used:
            stale.unlink()
    reference = character.skeleton if character is not None else None
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "fps": fps,
        "reference": _skeleton_record(reference) if reference else old["reference"],  # type: ignore[index]
        "clips": clips,
        "failed": failed,
    }
    tmp = lib / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    os.replace(tmp, lib / MANIFEST)  # a crash mid-write leaves the old manifest whole
    report.clips = len(clips)
    report.frames = sum(c["frames"] for c in clips)
    return report


def load_library(path: str | os.PathLike[str]) -> MotionLibrary:
    """The library in folder `path` with its per-frame features. RigError when it is not
    one (build it with `rig library build`)."""
    lib = Path(path)
    manifest = _read_manifest(lib) if lib.is_dir() else None
    if manifest is None:
        raise RigError(
            f"{lib}: not a motion library (no {MANIFEST}); build one with "
            "`rig library build FOLDER... -o LIB`"
        )
    skeleton = _skeleton_from_record(manifest["reference"])
    fps = float(manifest["fps"])
    rotations, roots, matched, infos = [], [], [], []
    start = 0
    for c in manifest["clips"]:
        data_path = lib / CLIP_DIR / c["data"]
        try:
            with np.load(data_path) as data:
                rotations.append(data["rotations"])
                roots.append(data["root"])
                matched.append(data["matched"])
        except (OSError, KeyError, ValueError) as exc:
            raise FormatError(
                f"{data_path}: unreadable clip data ({exc}); rebuild the library with "
                "`rig library build`"
            ) from None
        frames = len(rotations[-1])
        infos.append(
            ClipInfo(c["name"], c["file"], start, start + frames, c["duration_s"], c["source_fps"])
        )
        start += frames
    if not infos:
        raise RigError(f"{lib}: the library holds no clips")
    rot = np.concatenate(rotations)
    root = np.concatenate(roots)
    clip_starts = np.array([i.start for i in infos] + [start], np.int64)
    clip_of = np.repeat(np.arange(len(infos)), np.diff(clip_starts))
    positions = world_positions(skeleton, rot, root)
    yaw = heading_yaw(rot[:, 0])
    local = heading_frame(positions, root, yaw)
    vel = np.concatenate([
        velocities(positions[a:b], yaw[a:b], fps)
        for a, b in zip(clip_starts[:-1], clip_starts[1:], strict=True)
    ])  # fmt: skip
    for a in (rot, root, positions, yaw, local, vel):
        a.setflags(write=False)
    return MotionLibrary(
        lib, fps, skeleton, tuple(infos), clip_starts, clip_of, rot, root,
        np.array(matched), positions, yaw, local, vel,
    )  # fmt: skip
