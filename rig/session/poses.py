"""A decoded take as the live pipeline showed it: channel columns, frame times, and the poses
at those frames (`take_poses`), through `LivePipeline.pose_samples` (the same sample step,
mapping, pins and FK as live and in replays).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from device.recording import DecodedTake, Take
from rig.session.settings import live_settings, recorded_ik

if TYPE_CHECKING:
    from rig.character import Character

__all__ = [
    "TakePoses",
    "channel_names",
    "frame_times_ns",
    "resample_angles",
    "resample_indices",
    "take_channels",
    "take_poses",
]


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
        cols = np.array([column[k] for k in _channel_keys(segment.topology)], np.int64)
        angles[np.ix_(frames, cols)] = segment.angles[index]
        ranges.append((segment.topology, frames))
    return (frame_ns - start_ns) / 1e9, keys, names, angles, ranges


# frames posed per `LivePipeline.pose_samples` call (the progress bar moves between calls)
POSE_BLOCK_FRAMES = 256


@dataclass(frozen=True, eq=False, kw_only=True)
class TakePoses:
    """What the live pipeline shows at each exported frame (T frames, J joints, K channels).

    local_rotations (T, J, 4) after mapping and IK; root_translation (T, 3) metres, the root's
    local translation (moved by floor grounding); angles (T, K) radians after calibration and
    the filter, in the columns of the channel keys asked for (NaN where a channel is absent).
    """

    local_rotations: np.ndarray
    root_translation: np.ndarray
    angles: np.ndarray


def take_poses(
    character: Character,
    take: Take,
    decoded: DecodedTake,
    frame_ns: np.ndarray,
    keys: list[tuple[int, int]],
    *,
    use_filter: bool | None = None,
    pins: bool = True,
    progress: Callable[[float], None] | None = None,
) -> TakePoses:
    """The poses a `rig.live.LivePipeline` shows for the take's samples at each frame time
    `frame_ns` (T,) host ns: the recorded mapping, calibration, filter settings, IK pins and
    grounding, as the viewer showed them live. `use_filter`: None the One Euro filter as
    recorded (on, with the recorded parameters, unless the take was recorded with it off; on
    when not recorded, as the viewer starts), True on with the recorded parameters, False
    off. The samples go through `LivePipeline.pose_samples`, the sample step the driver's
    reader thread runs live (every sample through the filter, at the device's rate) and the
    posing of `update()`; each frame shows the newest sample at or before it (the first one
    for frames before it). `pins=False`: no pins, no grounding. `decoded` holds the raw
    angles (the pipeline applies the calibration itself); `keys` are the channel columns of
    `TakePoses.angles` (see `take_channels`)."""
    from rig.live import LivePipeline

    settings = live_settings(take)
    if use_filter is None:
        use_filter = settings.get("filter_enabled", True)  # what the viewer showed
    settings["filter_enabled"] = bool(use_filter)
    pin_set, ground = recorded_ik(take, character.skeleton) if pins else ({}, False)
    pipeline = LivePipeline(character, None, pins=pin_set, ground=ground, **settings)
    count = len(frame_ns)
    local = np.empty((count, character.skeleton.num_joints, 4))
    root = np.empty((count, 3))
    angles = np.full((count, len(keys)), np.nan)
    column = {key: i for i, key in enumerate(keys)}
    segments = decoded.segments
    starts = np.array([seg.host_time_ns[0] for seg in segments], np.int64)
    owner = np.clip(np.searchsorted(starts, frame_ns, side="right") - 1, 0, None)
    done = 0
    # the segments that own frames, in order (one with no frame is never shown)
    for index in np.unique(owner).tolist():
        segment = segments[index]
        frames = np.flatnonzero(owner == index)
        rows = resample_indices(segment.host_time_ns, frame_ns[frames])
        cols = np.array([column[k] for k in _channel_keys(segment.topology)], np.int64)
        samples = segment.samples
        consumed = 0  # samples of the segment the pipeline has had
        # in blocks of frames (each with the samples up to its last frame's), for progress
        for lo in range(0, len(frames), POSE_BLOCK_FRAMES):
            block = slice(lo, lo + POSE_BLOCK_FRAMES)
            stop = int(rows[block][-1]) + 1
            posed = pipeline.pose_samples(
                segment.topology,
                samples.device_time_us[consumed:stop],
                segment.angles[consumed:stop],
                samples.faults[consumed:stop],
                rows[block] - consumed,
            )
            consumed = stop
            at = frames[block]
            local[at] = posed.local_rotations
            root[at] = posed.root_translation
            angles[np.ix_(at, cols)] = posed.filtered_angles
            done += len(at)
            if progress is not None:
                progress(done / max(count, 1))
    return TakePoses(local_rotations=local, root_translation=root, angles=angles)
