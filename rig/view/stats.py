"""The viewer's measurements: `FrameStats` (preallocated per-frame records of the frame
interval, the sample-to-drawn latency and the loop's own time) and the stats dict a run
returns and `--stats` writes as JSON (`stats_dict`, `write_stats`).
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
    """Preallocated per-frame records: frame interval, sample-to-drawn latency, loop time (ms).
    Latency is only recorded for frames that show a sample newer than the previous frame's."""

    def __init__(self, capacity: int = 1 << 16, warmup: int = 2) -> None:
        self.capacity = capacity
        self.warmup = warmup  # first frames compile shaders and fill caches: not recorded
        self.seen = 0
        self.frame_ms = np.zeros(capacity)
        self.latency_ms = np.zeros(capacity)
        self.loop_ms = np.zeros(capacity)
        self.loop_cpu_ms = np.zeros(capacity)  # the same span in this thread's CPU time
        self.frames = 0
        self.latency_count = 0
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
    ) -> None:
        """One frame: started (pose taken) at start_ns, drawing began at draw_ns, on screen or
        finished at done_ns (monotonic ns), showing `sample` (None: no sample, or paused)."""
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
        return self._recent(self.latency_ms, self.latency_count, self.capacity, last)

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


def stats_dict(viewer: Viewer) -> dict[str, Any]:
    """Frames, fps, device sample rate, sample-to-draw latency and loop time p50/p99 (ms),
    dropped frames and the last status of `viewer`'s run, JSON-ready."""
    status = None if viewer.frame is None else viewer.frame.status
    stats = viewer.stats
    frame_ms = stats.frame_times()
    latency = stats.latencies()
    loop = stats.loop_times()
    out: dict[str, Any] = {
        "frames": stats.seen,
        "measured_frames": stats.frames,
        "fps": None if stats.fps is None else round(stats.fps, 3),
        "frame_ms_p50": _percentile(frame_ms, 50),
        "frame_ms_p99": _percentile(frame_ms, 99),
        "device_rate_hz": 0.0 if status is None else float(status.device_rate_hz),
        "latency_ms_p50": _percentile(latency, 50),
        "latency_ms_p99": _percentile(latency, 99),
        "latency_samples": int(min(stats.latency_count, stats.capacity)),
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
