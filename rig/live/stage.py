"""The per-sample step of the live pipeline: calibration offsets and the One Euro filter at the
device's rate, for one topology.

Live, the driver's reader thread calls a `SampleStage` for every sample (it is the pipeline's
sample listener), so the filter sees 1 kHz input rather than one sample per displayed frame
(less jitter for the same lag). Replays run the same driver, so they take the same path; an
export feeds a take's arrays through `SampleStage.filter_calibrated` row by row, the very
step the listener takes (`LivePipeline.pose_samples`).

Threads: the update thread never touches a stage's filter state (only its `enabled` flag,
one attribute `toggle_filter` sets). On a topology change, a reconnect or a new calibration
it swaps in a new stage (one reference assignment); the reader
publishes `result` = (sample, filtered (C,)) the same way, and a failure as one immutable
`StageFault` (`SampleFaults`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rig.calibration import apply_offsets
from rig.filters import OneEuroFilter

if TYPE_CHECKING:
    from device.records import Sample

__all__ = ["SampleFaults", "SampleStage", "StageFault"]

_log = logging.getLogger("rig.live")


@dataclass(frozen=True, kw_only=True)
class StageFault:
    """Samples the sample step failed on: how many, and the first error as text."""

    count: int
    first: str


class SampleFaults:
    """The failures of one pipeline's sample step, over all its stages (topologies).

    `record` runs on the reader thread: the first failure is logged (once, with its
    traceback) and every one counted; `current` is an immutable `StageFault` (or None)
    swapped in by one reference assignment, read by the update thread."""

    def __init__(self) -> None:
        self.current: StageFault | None = None

    def record(self, exc: Exception) -> None:
        fault = self.current
        if fault is None:
            _log.error("live pipeline: a sample could not be processed: %r", exc, exc_info=exc)
            self.current = StageFault(count=1, first=repr(exc))
        else:
            self.current = StageFault(count=fault.count + 1, first=fault.first)


class SampleStage:
    """Calibration offsets (C,) radians + a One Euro filter for topology `generation`.

    `__call__(sample)` is the driver's sample listener (reader thread). A sample of another
    generation or channel count is skipped (the update thread swaps in the next topology's
    stage). An exception while processing a sample does not escape to the driver (which would
    log it for every sample) nor freeze the pose silently: it goes to `faults` (counted,
    the first logged once), which the pipeline shows on the status.
    """

    def __init__(
        self, generation: int, offsets: np.ndarray, filt: OneEuroFilter, faults: SampleFaults
    ) -> None:
        self.generation = generation
        self.channels = int(offsets.shape[0])
        self.offsets = offsets
        self.filter = filt
        self.faults = faults
        self.result: tuple[Sample, np.ndarray] | None = None
        self._last_us: int | None = None

    def __call__(self, sample: Sample) -> None:
        """Reader thread: calibrate and filter one sample, publish (sample, filtered (C,))."""
        if sample.topology_generation != self.generation or sample.angles.shape != (self.channels,):
            return
        try:
            calibrated = apply_offsets(sample.angles, self.offsets)
            filtered = self.filter_calibrated(int(sample.device_time_us), calibrated).copy()
        except Exception as exc:  # noqa: BLE001 - counted and shown, see the class docstring
            self.faults.record(exc)
            return
        self.result = (sample, filtered)

    def filter_calibrated(self, device_time_us: int, calibrated: np.ndarray) -> np.ndarray:
        """One step of the filter on calibrated angles (C,) radians read at the device's
        `device_time_us` -> filtered (C,) (the filter's buffer, overwritten by the next step).
        A device clock that went back means the device rebooted: the filter starts afresh."""
        if self._last_us is not None and device_time_us < self._last_us:
            self.filter.reset()
        self._last_us = device_time_us
        return self.filter.step(calibrated, device_time_us * 1e-6)
