"""A decoded take as the live pipeline showed it: channel columns, frame times, and the poses
at those frames (`take_poses`), through `LivePipeline.pose_samples` (the same sample step,
mapping, pins and FK as live and in replays).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from device.recording import DecodedTake, Take, TakeSegment
from rig.session.settings import live_settings, recorded_ik

if TYPE_CHECKING:
    from device.topology import Topology
    from rig.character import Character
    from rig.live import LivePipeline

__all__ = [
    "POSE_BLOCK_FRAMES",
    "PosedBlock",
    "TakePoser",
    "TakePoses",
    "channel_keys",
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


def channel_keys(topology: Any) -> list[tuple[int, int]]:
    """(module id, axis index) of each of a topology's channels, in channel order."""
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
            channel_keys(segment.topology),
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
        cols = np.array([column[k] for k in channel_keys(segment.topology)], np.int64)
        angles[np.ix_(frames, cols)] = segment.angles[index]
        ranges.append((segment.topology, frames))
    return (frame_ns - start_ns) / 1e9, keys, names, angles, ranges


# frames posed per `LivePipeline.pose_samples` call, at most (a block's samples are buffered)
POSE_BLOCK_FRAMES = 256
# samples buffered before the frames they already show are posed, block full or not (at a
# low frame rate 256 frames span minutes of samples); a block's bounds change no pose
_BUFFERED_SAMPLES = 1 << 16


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


@dataclass(frozen=True, eq=False, kw_only=True)
class PosedBlock:
    """Frames `first` .. `first + n - 1` of the frame times a `TakePoser` poses (n frames, J
    joints, the C channels of `topology`, the topology in force).

    local_rotations (n, J, 4) after mapping and IK; root_translation (n, 3) metres, the
    root's local translation (moved by floor grounding); filtered_angles (n, C) radians
    after calibration and the filter; morph_weights (n, N) of the character's morph targets
    (the mapping's [[shape]] drivers). New arrays (the caller's).
    """

    first: int
    topology: Topology
    local_rotations: np.ndarray
    root_translation: np.ndarray
    filtered_angles: np.ndarray
    morph_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


class _SegmentBuffer:
    """The samples of one segment not yet handed to the pipeline, from the segment's sample
    `offset` on: host ns (M,), device us (M,), angles (M, C) radians, faults (M, C), kept
    in the pieces they came in and joined when a block is posed."""

    def __init__(self, topology: Topology, first_frame: int) -> None:
        self.topology = topology
        self.first_frame = first_frame  # blocks of frames are counted from here
        self.offset = 0
        self.count = 0  # samples buffered
        self.last_ns = -1  # host time of the newest sample seen
        self._host_ns: list[np.ndarray] = []
        self._device_us: list[np.ndarray] = []
        self._angles: list[np.ndarray] = []
        self._faults: list[np.ndarray] = []

    def add(self, piece: TakeSegment) -> None:
        samples = piece.samples
        self._host_ns.append(samples.host_time_ns)
        self._device_us.append(samples.device_time_us)
        self._angles.append(piece.angles)
        self._faults.append(samples.faults)
        self.last_ns = int(samples.host_time_ns[-1])
        self.count += len(samples.host_time_ns)

    def joined(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """host ns (M,), device us (M,), angles (M, C), faults (M, C) of the buffered samples."""
        parts = (self._host_ns, self._device_us, self._angles, self._faults)
        for part in parts:
            if len(part) > 1:
                part[:] = [np.concatenate(part)]
        return parts[0][0], parts[1][0], parts[2][0], parts[3][0]

    def drop(self, count: int) -> None:
        """The first `count` buffered samples went to the pipeline."""
        for part, array in zip(
            (self._host_ns, self._device_us, self._angles, self._faults), self.joined(), strict=True
        ):
            part[:] = [array[count:]]
        self.offset += count
        self.count -= count


class TakePoser:
    """The poses a `rig.live.LivePipeline` shows for a take's samples at the frame times
    `frame_ns` (T,) host ns, from the pieces of a `device.recording.TakeDecoder` in order,
    block by block (memory bounded by a block, not the take): `blocks(pieces)` yields
    `PosedBlock`s that cover every frame once, in order.

    The recorded mapping, calibration, filter settings, IK pins and grounding, as the viewer
    showed them live (`use_filter`, `pins`: see `take_poses`). Each frame shows the newest
    sample at or before it of the segment in force (the last one that began at or before
    it; the first segment for frames before every sample); the samples go through
    `LivePipeline.pose_samples` (the sample step the driver's reader thread runs live, then
    the posing of `update()`), in blocks of at most `block_frames` frames of one segment,
    the pipeline's state (filter history, held bones) carried from block to block. A
    segment that shows no frame never reaches the pipeline.

    channel_keys / channel_names: the channel columns (module id, axis index) and their
    names (`channel_names`) over the topologies of the pieces so far, in order of
    appearance (those of `take_channels` once every piece is in).
    """

    def __init__(
        self,
        character: Character,
        take: Take,
        frame_ns: np.ndarray,
        *,
        use_filter: bool | None = None,
        pins: bool = True,
        module_names: dict[int, str] | None = None,
        block_frames: int = POSE_BLOCK_FRAMES,
    ) -> None:
        if block_frames < 1:
            raise ValueError(f"TakePoser: block_frames {block_frames} must be at least 1")
        self.frame_ns = np.asarray(frame_ns, np.int64)
        self.block_frames = block_frames
        self.module_names = dict(module_names or {})
        self.channel_keys: list[tuple[int, int]] = []
        self.channel_names: list[str] = []
        self.segments = 0  # segments of samples seen
        self._pipeline = _take_pipeline(character, take, use_filter, pins)

    def blocks(self, pieces: Iterable[TakeSegment]) -> Iterator[PosedBlock]:
        """The posed frames, block by block, from the decoder's pieces in order (all frames
        once the pieces are done; none without a piece)."""
        frame_ns = self.frame_ns
        segment: _SegmentBuffer | None = None
        done = 0  # frames posed
        for piece in pieces:
            if not piece.continues:
                if segment is not None:
                    # frames before the new segment's first sample are the old one's
                    end = int(np.searchsorted(frame_ns, piece.host_time_ns[0], side="left"))
                    yield from self._pose(segment, done, end, whole=True)
                    done = max(done, end)
                segment = _SegmentBuffer(piece.topology, done)
                self._add_channels(piece.topology)
            assert segment is not None  # a take's first piece begins a segment
            segment.add(piece)
            # frames before the newest sample have all theirs (later ones may tie with it)
            ready = int(np.searchsorted(frame_ns, segment.last_ns, side="left"))
            many = segment.count > _BUFFERED_SAMPLES  # pose what is ready, block full or not
            for block in self._pose(segment, done, ready, whole=many):
                done = block.first + len(block.local_rotations)
                yield block
        if segment is not None:
            yield from self._pose(segment, done, len(frame_ns), whole=True)

    def _add_channels(self, topology: Topology) -> None:
        self.segments += 1
        names = channel_names(topology, self.module_names)
        for key, name in zip(channel_keys(topology), names, strict=True):
            if key not in self.channel_keys:
                self.channel_keys.append(key)
                self.channel_names.append(name)

    def _pose(
        self, segment: _SegmentBuffer, done: int, end: int, whole: bool
    ) -> Iterator[PosedBlock]:
        """Frames done .. end-1 of `segment` in blocks of `block_frames` counted from the
        segment's first frame; `whole`: the last block may be short (the segment has all its
        samples, or too many are buffered), else it waits for more frames."""
        size = self.block_frames
        while done < end:
            stop = segment.first_frame + ((done - segment.first_frame) // size + 1) * size
            if stop > end:
                if not whole:
                    return
                stop = end
            yield self._pose_block(segment, done, stop)
            done = stop

    def _pose_block(self, segment: _SegmentBuffer, a: int, b: int) -> PosedBlock:
        """Frames a .. b-1 from the buffered samples: each the newest at or before it (a row
        of the segment; -1 relative to the buffer is the sample the block before ended on)."""
        host_ns, device_us, angles, faults = segment.joined()
        rows = np.searchsorted(host_ns, self.frame_ns[a:b], side="right") - 1
        if segment.offset == 0:
            rows = np.maximum(rows, 0)  # frames before the segment's first sample: that one
        stop = int(rows[-1]) + 1
        posed = self._pipeline.pose_samples(
            segment.topology, device_us[:stop], angles[:stop], faults[:stop], rows
        )
        segment.drop(stop)
        return PosedBlock(
            first=a,
            topology=segment.topology,
            local_rotations=posed.local_rotations,
            root_translation=posed.root_translation,
            filtered_angles=posed.filtered_angles,
            morph_weights=posed.morph_weights,
        )


def _take_pipeline(
    character: Character, take: Take, use_filter: bool | None, pins: bool
) -> LivePipeline:
    """A driverless `LivePipeline` with the take's recorded settings (see `take_poses`)."""
    from rig.live import LivePipeline

    settings = live_settings(take)
    if use_filter is None:
        use_filter = settings.get("filter_enabled", True)  # what the viewer showed
    settings["filter_enabled"] = bool(use_filter)
    pin_set, ground = recorded_ik(take, character.skeleton) if pins else ({}, False)
    return LivePipeline(character, None, pins=pin_set, ground=ground, **settings)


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
    `TakePoses.angles` (see `take_channels`). The whole take at once: `TakePoser` poses
    one block at a time (what the export uses)."""
    poser = TakePoser(character, take, frame_ns, use_filter=use_filter, pins=pins)
    count = len(frame_ns)
    local = np.empty((count, character.skeleton.num_joints, 4))
    root = np.empty((count, 3))
    angles = np.full((count, len(keys)), np.nan)
    column = {key: i for i, key in enumerate(keys)}
    for block in poser.blocks(decoded.segments):
        at = np.arange(block.first, block.first + len(block.local_rotations))
        cols = np.array([column[k] for k in channel_keys(block.topology)], np.int64)
        local[at] = block.local_rotations
        root[at] = block.root_translation
        angles[np.ix_(at, cols)] = block.filtered_angles
        if progress is not None:
            progress(int(at[-1] + 1) / max(count, 1))
    return TakePoses(local_rotations=local, root_translation=root, angles=angles)
