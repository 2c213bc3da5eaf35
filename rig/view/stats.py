"""The viewer's measurements: `FrameStats` (preallocated per-frame records of the frame
interval, the two sample-to-frame latencies, the loop's own time and the render time) and
the stats dict a run returns and `--stats` writes as JSON (`stats_dict`, `write_stats`).

Two latencies end at the frame's completion (offscreen: after glFinish; in a window: after
the buffer swap), in ms, recorded once per new sample shown:

    device-to-frame   from when the device took the sample (its device time mapped to host
                      time through the driver's PING clock offset: `LiveStatus.sample_taken_ns`)
    receive-to-frame  from when the sample's bytes reached the host (`Sample.host_time_ns`,
                      the driver's receive stamp)

Device-to-frame is the honest one: a reader thread that stamps late (it could not run while
the render thread held the GIL) makes receive-to-frame look short, not device-to-frame. It
is n/a without a clock offset (no PING answered yet) and for a take's playback: the device
clock of a recording is not now (the replay answers PINGs with the recorded clock, so the
figure would be the replay's own pacing); receive-to-frame then still says how long the
viewer took from the replayed sample to its frame.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from rig.view.app import Viewer
    from rig.view.contracts import TimedSample


class FrameStats:
    """Preallocated per-frame records (ms): frame interval, loop time, render time, and the
    device-to-frame and receive-to-frame latencies (module docstring), recorded only for
    frames that show a sample newer than the previous frame's (device-to-frame also needs the
    sample's device time on the host clock). Each ring holds the last `capacity` values."""

    def __init__(self, capacity: int = 1 << 16, warmup: int = 2) -> None:
        self.capacity = capacity
        self.warmup = warmup  # first frames compile shaders and fill caches: not recorded
        self.seen = 0
        self.frame_ms = np.zeros(capacity)
        self.latency_ms = np.zeros(capacity)  # receive-to-frame
        self.device_latency_ms = np.zeros(capacity)  # device-to-frame
        self.render_ms = np.zeros(capacity)  # draw call issued -> frame complete
        self.loop_ms = np.zeros(capacity)
        self.loop_cpu_ms = np.zeros(capacity)  # the same span in this thread's CPU time
        self.frames = 0
        self.latency_count = 0
        self.device_latency_count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.last_sequence: int | None = None
        # every frame's done time, warm-up included: the rate of a run too short to measure
        self.seen_first_ns: int | None = None
        self.seen_last_ns: int | None = None

    def add(
        self,
        start_ns: int,
        draw_ns: int,
        done_ns: int,
        sample: TimedSample | None,
        loop_cpu_ns: int = 0,
        sample_taken_ns: int | None = None,
    ) -> None:
        """One frame: started (pose taken) at start_ns, drawing began at draw_ns, on screen or
        finished at done_ns (monotonic ns), showing `sample` (None: no sample, or paused),
        which the device took at `sample_taken_ns` (host monotonic ns; None: unknown, no
        device-to-frame latency is recorded). loop_cpu_ns: this thread's CPU time (ns)
        from start_ns to draw_ns."""
        self.seen += 1
        if self.seen_first_ns is None:
            self.seen_first_ns = done_ns
        self.seen_last_ns = done_ns
        if self.seen <= self.warmup:
            self.last_sequence = None if sample is None else sample.sequence
            return
        i = self.frames % self.capacity
        self.frame_ms[i] = (done_ns - self.last_ns) * 1e-6 if self.last_ns is not None else math.nan
        self.loop_ms[i] = (draw_ns - start_ns) * 1e-6
        self.render_ms[i] = (done_ns - draw_ns) * 1e-6
        self.loop_cpu_ms[i] = loop_cpu_ns * 1e-6
        if self.first_ns is None:
            self.first_ns = done_ns
            self.frame_ms[i] = math.nan
        self.last_ns = done_ns
        self.frames += 1
        if sample is not None:
            seq = sample.sequence
            if seq != self.last_sequence:
                arrived = sample.host_time_ns
                self.latency_ms[self.latency_count % self.capacity] = (done_ns - arrived) * 1e-6
                self.latency_count += 1
                if sample_taken_ns is not None:
                    k = self.device_latency_count % self.capacity
                    self.device_latency_ms[k] = (done_ns - sample_taken_ns) * 1e-6
                    self.device_latency_count += 1
            self.last_sequence = seq

    @staticmethod
    def _recent(values: np.ndarray, count: int, capacity: int, last: int | None) -> np.ndarray:
        n = min(count, capacity)
        if last is not None:
            n = min(n, last)
        if n <= 0:
            return values[:0]
        end = count % capacity
        idx = (np.arange(end - n, end)) % capacity
        v = values[idx]
        return v[np.isfinite(v)]

    def frame_times(self, last: int | None = None) -> np.ndarray:
        return self._recent(self.frame_ms, self.frames, self.capacity, last)

    def latencies(self, last: int | None = None) -> np.ndarray:
        """Receive-to-frame latencies (ms) of the last `last` new samples (None: all kept)."""
        return self._recent(self.latency_ms, self.latency_count, self.capacity, last)

    def device_latencies(self, last: int | None = None) -> np.ndarray:
        """Device-to-frame latencies (ms) of the last `last` new samples that had a device
        time on the host clock (None: all kept)."""
        return self._recent(self.device_latency_ms, self.device_latency_count, self.capacity, last)

    def render_times(self, last: int | None = None) -> np.ndarray:
        """Render times (ms, draw call issued to frame complete: GPU submit + glFinish, or
        + swap) of the last `last` frames (None: all kept)."""
        return self._recent(self.render_ms, self.frames, self.capacity, last)

    def loop_times(self, last: int | None = None) -> np.ndarray:
        return self._recent(self.loop_ms, self.frames, self.capacity, last)

    def loop_cpu_times(self, last: int | None = None) -> np.ndarray:
        return self._recent(self.loop_cpu_ms, self.frames, self.capacity, last)

    @property
    def fps(self) -> float | None:
        """Frames per second over the measured frames (after the warm-up); over every frame
        drawn when fewer than two were measured (a --frames 3 run); None below two frames."""
        first_ns, last_ns = self.first_ns, self.last_ns
        if (
            self.frames >= 2
            and first_ns is not None
            and last_ns is not None
            and last_ns != first_ns
        ):
            return (self.frames - 1) / ((last_ns - first_ns) * 1e-9)
        first, last = self.seen_first_ns, self.seen_last_ns
        if self.seen >= 2 and first is not None and last is not None and last > first:
            return (self.seen - 1) / ((last - first) * 1e-9)
        return None


def _percentile(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def device_to_frame_unavailable(viewer: Viewer) -> str:
    """Why the frame `viewer` shows now has no device-to-frame latency ("" when it has one):
    a take's playback (its device clock is not now), no device, no sample yet, or no clock
    offset yet (the driver's first PING is unanswered)."""
    if viewer.playback is not None:
        return "playback: a take's device clock is not now"
    frame = viewer.frame
    status = None if frame is None else frame.status
    if frame is None or status is None:
        return "no device"
    if frame.sample is None:
        return "no sample yet"
    if status.sample_taken_ns is None:
        return "no clock offset yet: no PING answered"
    return ""


def stats_dict(viewer: Viewer) -> dict[str, Any]:
    """Frames, fps, device sample rate, the latencies and the loop and render times p50/p99
    (ms, over the whole run: the last `FrameStats.capacity` values), dropped frames and the
    last status of `viewer`'s run, JSON-ready.

    Latency keys (module docstring): device_to_frame_ms_p50/p99 (None when never measured;
    device_to_frame_unavailable says why it is not measured at the end of the run, "" when
    it is), receive_to_frame_ms_p50/p99 (latency_ms_p50/p99 is the same figure under its
    older name), device_to_receive_ms_p50/p99 (the driver's link latency, LinkStats; None
    for a take's playback), and
    render_ms_p50/p99 (draw call issued to frame complete)."""
    status = None if viewer.frame is None else viewer.frame.status
    stats = viewer.stats
    frame_ms = stats.frame_times()
    latency = stats.latencies()
    device_latency = stats.device_latencies()
    render = stats.render_times()
    loop = stats.loop_times()
    p50 = _percentile(latency, 50)
    p99 = _percentile(latency, 99)
    # a replay's link latency is measured against the recorded device clock: not a figure
    link = None if viewer.playback is not None else status
    out: dict[str, Any] = {
        "frames": stats.seen,
        "measured_frames": stats.frames,
        "fps": None if stats.fps is None else round(stats.fps, 3),
        "frame_ms_p50": _percentile(frame_ms, 50),
        "frame_ms_p99": _percentile(frame_ms, 99),
        "device_rate_hz": 0.0 if status is None else float(status.device_rate_hz),
        "latency_ms_p50": p50,
        "latency_ms_p99": p99,
        "latency_samples": int(min(stats.latency_count, stats.capacity)),
        "device_to_frame_ms_p50": _percentile(device_latency, 50),
        "device_to_frame_ms_p99": _percentile(device_latency, 99),
        "device_to_frame_samples": int(min(stats.device_latency_count, stats.capacity)),
        "device_to_frame_unavailable": device_to_frame_unavailable(viewer),
        "receive_to_frame_ms_p50": p50,
        "receive_to_frame_ms_p99": p99,
        "device_to_receive_ms_p50": None if link is None else link.latency_p50_ms,
        "device_to_receive_ms_p99": None if link is None else link.latency_p99_ms,
        "render_ms_p50": _percentile(render, 50),
        "render_ms_p99": _percentile(render, 99),
        "loop_ms_p50": _percentile(loop, 50),
        "loop_ms_p99": _percentile(loop, 99),
        "loop_cpu_ms_p50": _percentile(stats.loop_cpu_times(), 50),
        "loop_cpu_ms_p99": _percentile(stats.loop_cpu_times(), 99),
        "dropped": 0 if status is None else int(status.dropped),
        "crc_errors": 0 if status is None else int(status.crc_errors),
        "connected": False if status is None else bool(status.connected),
        "state": "" if status is None else status.link_state.value,  # a rig.live.LinkState
        "state_text": "" if status is None else str(status.state),  # what the HUD shows
        "reason": "" if status is None else str(status.reason),
        "skinning": viewer.renderer.skinning,
        "size": list(viewer.viewport),
        "character": viewer.character.name,
        "vertices": viewer.renderer.num_vertices,
        "snapshots": [str(p) for p in viewer.snapshots],
        "states": [[state, frame] for state, frame in viewer.states[:200]],
    }
    playback = viewer.playback
    if playback is not None:
        out["playback"] = {
            "position_s": round(float(playback.position_s), 6),
            "duration_s": round(float(playback.duration_s), 6),
            "frame_exact": viewer.frame_exact_fps is not None,
        }
    return out


def write_stats(viewer: Viewer, path: Path) -> dict[str, Any]:
    """`stats_dict(viewer)`, also written to `path` as JSON."""
    data = stats_dict(viewer)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return data
