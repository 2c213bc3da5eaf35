"""Decoding a take: its frames as the driver would have assembled them (topologies, samples).

`TakeDecoder` goes through a take chunk by chunk and yields `TakeSegment` pieces in order, so
memory stays bounded however long the take is; `decode_take` merges the pieces into whole
segments (one per topology generation between reboots) and returns a `DecodedTake`. Both
follow the driver's rules: the topology in force at the start of the range is the take's
recorded one, later ones are assembled from the stream; SAMPLEs that are not well-formed
samples of the current topology (generation, channel count) are dropped and counted as
stale; a HELLO after the first sample is the device rebooting, which ends a segment.

The payloads are decoded only through `device.messages` and `device.topology`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from device.errors import DeviceError, ProtocolError
from device.messages import (
    TOPOLOGY_TYPE_BYTES,
    Attached,
    Detached,
    MessageType,
    ModuleInfo,
    SampleArrays,
    TopologyBegin,
    TopologyEnd,
    decode_message,
    decode_sample_fields,
    decode_samples_of_layout,
    message_types,
)
from device.messages import decode_sample_payloads as _decode_payloads
from device.recording.layout import SessionError
from device.recording.take import Take
from device.topology import Topology, TopologyAssembler, topology_from_payloads

_SAMPLE = int(MessageType.SAMPLE)
_HELLO = int(MessageType.HELLO)
_EVENT_TYPES = (int(MessageType.ATTACHED), int(MessageType.DETACHED))
_PROGRESS_FRAMES = 0x4000  # progress() about every this many frames


@dataclass(frozen=True, kw_only=True)
class RecordedSamples(SampleArrays):
    """`device.messages.SampleArrays` of N recorded SAMPLEs of one channel count C, with their
    receive times host_time_ns (N,) int64; `index` (N,) is each sample's position among
    the samples decoded together."""

    host_time_ns: np.ndarray


def _recorded(arrays: SampleArrays, host_time_ns: np.ndarray) -> RecordedSamples:
    """`arrays` with their receive times, each field a contiguous array of its own (the
    decoder's are views of the joined payloads)."""
    values = {f.name: np.ascontiguousarray(getattr(arrays, f.name)) for f in fields(SampleArrays)}
    values["index"] = np.arange(len(arrays), dtype=np.int64)
    return RecordedSamples(**values, host_time_ns=np.asarray(host_time_ns, np.int64))


def decode_sample_payloads(payloads: Sequence[bytes], host_time_ns: np.ndarray) -> RecordedSamples:
    """Batch-decode N SAMPLE payloads that all have the same channel count.

    payloads: N bytes objects of equal length; host_time_ns (N,) int64. Raises SessionError
    when they are no SAMPLEs of one channel count."""
    try:
        arrays = _decode_payloads(payloads)
    except ProtocolError as exc:
        raise SessionError(str(exc)) from exc
    return _recorded(arrays, host_time_ns)


@dataclass(frozen=True, kw_only=True)
class TakeSegment:
    """Samples of one topology generation, in receive order.

    topology  device.topology.Topology in force; samples RecordedSamples (N of them, C
    channels); angles (N, C) float64 radians (the topology's calibration applied).
    after_reboot: the device rebooted just before it (its sequence restarted).
    continues: a piece of `TakeDecoder` that continues the segment of the piece before it
    (`decode_take`'s whole segments never continue one another).
    """

    topology: Topology
    samples: RecordedSamples
    angles: np.ndarray
    after_reboot: bool = False
    continues: bool = False

    @property
    def host_time_ns(self) -> np.ndarray:
        return self.samples.host_time_ns


@dataclass(frozen=True, kw_only=True)
class DecodedTake:
    """Everything decoded from a take's frames (read-only after `decode_take`)."""

    start_ns: int
    end_ns: int
    segments: list[TakeSegment]
    frame_count: int
    stale_samples: int  # samples whose generation/channel count did not match the topology
    malformed_frames: int
    hellos: int
    topology_changes: list[tuple[int, int, int, int]]  # (host ns, generation, modules, channels)
    events: list[tuple[int, str, int]]  # (host ns, "attached"/"detached", module id)
    reboots: list[int] = field(default_factory=list)  # host ns of each HELLO after a sample


class TakeDecoder:
    """Decodes the frames of `take` between `start_ns` and `end_ns` (host clock, ns) chunk by
    chunk: iterating it (once) yields `TakeSegment` pieces in order, at most one chunk of
    samples each. The tallies below are complete when the iteration ends; `decoded(segments)`
    then builds the `DecodedTake`. `progress(fraction)` is called now and then with the share
    of the range decoded.

    Tallies: frame_count, stale_samples, malformed_frames, hellos, topology_changes, events,
    reboots (as in `DecodedTake`), first_sample_ns / last_sample_ns (None without samples).
    """

    def __init__(
        self,
        take: Take,
        start_ns: int | None = None,
        end_ns: int | None = None,
        progress: Callable[[float], None] | None = None,
    ) -> None:
        self.take = take
        self.start_ns = start_ns
        self.end_ns = end_ns
        self._progress = progress
        self.frame_count = 0
        self.stale_samples = 0
        self.malformed_frames = 0
        self.hellos = 0
        self.topology_changes: list[tuple[int, int, int, int]] = []
        self.events: list[tuple[int, str, int]] = []
        self.reboots: list[int] = []
        self.first_sample_ns: int | None = None
        self.last_sample_ns: int | None = None
        self._assembler = TopologyAssembler()
        self._current: Topology | None = None
        self._segment_open = False  # a piece of the current segment was yielded
        self._last_yielded_ns: int | None = None  # host time of the last sample yielded
        # SAMPLE frames of the current segment not decoded yet (always of the current chunk)
        self._pending: list[bytes] = []
        self._pending_ns: list[int] = []

    def __iter__(self) -> Iterator[TakeSegment]:
        take, start_ns, end_ns = self.take, self.start_ns, self.end_ns
        if start_ns is not None:
            recorded = take.topology_at(start_ns)
            if recorded is not None:
                try:
                    self._set_topology(topology_from_payloads(recorded.frames), start_ns or 0)
                except DeviceError:
                    pass
        range_start = take.start_ns if start_ns is None else start_ns
        range_end = take.end_ns if end_ns is None else min(end_ns, take.end_ns)
        range_ns = max(1, range_end - range_start)
        for times, payloads in take.iter_frame_chunks(start_ns, end_ns):
            yield from self._chunk(times, payloads)
            yield from self._flush()
            before, self.frame_count = self.frame_count, self.frame_count + len(payloads)
            if self._progress is not None and (
                before // _PROGRESS_FRAMES != self.frame_count // _PROGRESS_FRAMES
            ):
                self._progress(min(1.0, max(0.0, (times[-1] - range_start) / range_ns)))

    def decoded(self, segments: list[TakeSegment]) -> DecodedTake:
        """The DecodedTake of the whole range, with `segments` (after the iteration)."""
        first, last = self.first_sample_ns, self.last_sample_ns
        start = first if first is not None else (self.start_ns or self.take.start_ns)
        return DecodedTake(
            start_ns=start,
            end_ns=last if last is not None else start,
            segments=segments,
            frame_count=self.frame_count,
            stale_samples=self.stale_samples,
            malformed_frames=self.malformed_frames,
            hellos=self.hellos,
            topology_changes=self.topology_changes,
            events=self.events,
            reboots=self.reboots,
        )

    # -- one chunk ---------------------------------------------------------------------------

    def _chunk(self, times: list[int], payloads: list[bytes]) -> Iterator[TakeSegment]:
        """SAMPLE runs in bulk; the few other frames one by one, in order."""
        kinds = message_types(payloads)
        others = np.flatnonzero(kinds != _SAMPLE).tolist()
        run_start = 0
        for j in [*others, len(payloads)]:
            if j > run_start:
                self._samples(times, payloads, run_start, j)
            if j == len(payloads):
                break
            yield from self._other(times[j], payloads[j], int(kinds[j]))
            run_start = j + 1

    def _samples(self, times: list[int], payloads: list[bytes], a: int, b: int) -> None:
        """The SAMPLE frames a..b-1 of a chunk: kept for the segment, or stale."""
        if self.first_sample_ns is None:
            self.first_sample_ns = times[a]
        self.last_sample_ns = times[b - 1]
        if self._current is None:
            self.stale_samples += b - a
            return
        self._pending += payloads[a:b]
        self._pending_ns += times[a:b]

    def _other(self, t: int, payload: bytes, kind: int) -> Iterator[TakeSegment]:
        if kind == _HELLO:
            self.hellos += 1
            if self.first_sample_ns is not None:
                # The device rebooted mid-take (as the driver sees it live: an unsolicited
                # HELLO while streaming); its sequence restarts, so the segment ends here.
                yield from self._close_segment()
                self.reboots.append(t)
            return
        if kind not in TOPOLOGY_TYPE_BYTES and kind not in _EVENT_TYPES:
            return  # replies, LOG: nothing of the pose
        try:
            message = decode_message(payload)
        except ProtocolError:
            self.malformed_frames += 1
            return
        if isinstance(message, Attached | Detached):
            what = "attached" if isinstance(message, Attached) else "detached"
            self.events.append((t, what, message.module_id))
            return
        if not isinstance(message, TopologyBegin | ModuleInfo | TopologyEnd):
            return
        try:
            topology = self._assembler.feed(message)
        except DeviceError:
            self.malformed_frames += 1
            return
        if topology is None or topology == self._current:
            return  # incomplete, or the same generation again (a repeated REQUEST_TOPOLOGY)
        yield from self._close_segment()
        self._set_topology(topology, t)

    def _set_topology(self, topology: Topology, t: int) -> None:
        self._current = topology
        self.topology_changes.append(
            (t, topology.generation, len(topology.modules), topology.channel_count)
        )

    # -- pieces ------------------------------------------------------------------------------

    def _close_segment(self) -> Iterator[TakeSegment]:
        yield from self._flush()
        self._segment_open = False

    def _flush(self) -> Iterator[TakeSegment]:
        """Decode the pending SAMPLEs into a piece of the current segment."""
        pending, pending_ns = self._pending, self._pending_ns
        if not pending:
            return
        self._pending, self._pending_ns = [], []
        topology = self._current
        assert topology is not None  # samples are pending only under a topology
        arrays = decode_samples_of_layout(pending, topology.channel_count, topology.generation)
        self.stale_samples += len(pending) - len(arrays)
        if not len(arrays):
            return
        host_ns = np.asarray(pending_ns, np.int64)[arrays.index]
        continues = self._segment_open
        after_reboot = (
            not continues
            and bool(self.reboots)
            and (self._last_yielded_ns is None or self.reboots[-1] > self._last_yielded_ns)
        )
        samples = _recorded(arrays, host_ns)
        self._segment_open = True
        self._last_yielded_ns = int(host_ns[-1])
        yield TakeSegment(
            topology=topology,
            samples=samples,
            angles=topology.counts_to_radians(samples.counts),
            after_reboot=after_reboot,
            continues=continues,
        )


def _merge(pieces: list[TakeSegment]) -> TakeSegment:
    """One segment from its pieces (the first one, then those that continue it)."""
    if len(pieces) == 1:
        return pieces[0]
    values = {
        f.name: np.concatenate([getattr(p.samples, f.name) for p in pieces])
        for f in fields(RecordedSamples)
    }
    values["index"] = np.arange(len(values["index"]), dtype=np.int64)
    return replace(
        pieces[0],
        samples=RecordedSamples(**values),
        angles=np.concatenate([p.angles for p in pieces]),
    )


def decode_take(
    take: Take,
    start_ns: int | None = None,
    end_ns: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> DecodedTake:
    """Decode the frames of `take` between `start_ns` and `end_ns` (host clock, ns), whole:
    the pieces of `TakeDecoder` merged into one `TakeSegment` per segment."""
    decoder = TakeDecoder(take, start_ns, end_ns, progress)
    segments: list[TakeSegment] = []
    pieces: list[TakeSegment] = []
    for piece in decoder:
        if not piece.continues and pieces:
            segments.append(_merge(pieces))
            pieces = []
        pieces.append(piece)
    if pieces:
        segments.append(_merge(pieces))
    return decoder.decoded(segments)


def recorded_sample_rate_hz(take: Take, samples: int = 1000) -> float:
    """The recorded sample rate (Hz) of `take`, from the device clock of its first `samples`
    SAMPLEs (host times bunch up: one read stamps many frames alike), up to a reboot (the
    device clock restarts); 0.0 when it holds fewer than two."""
    times: list[int] = []
    for _, payload in take.iter_frames(take.start_ns):
        try:
            t_us = decode_sample_fields(payload)[1]
        except ProtocolError:
            continue  # not a SAMPLE, or a malformed one
        if times and t_us < times[-1]:
            break
        times.append(t_us)
        if len(times) >= samples:
            break
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) / ((times[-1] - times[0]) * 1e-6)
