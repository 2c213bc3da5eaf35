"""What the live pipeline needs from a driver, as a type.

`LiveDriver` is exactly the part of `device.driver.Driver` that `rig.live.LivePipeline` (and
`rig.calibration.capture_angles`, which `LivePipeline.calibrate` calls) uses: no method here is
optional, so the pipeline calls them directly and a fake driver in a test must provide all of
them, sample listeners included (the tests' `FakeDriver` is one), so that tests take the
path production takes. The real `Driver` is checked against it by mypy (below), the real
`Driver` and the fake by tests/live/test_live_contracts.py.

Threads: `add_sample_listener` callbacks run on the driver's reader thread; everything else
is called from the thread that runs `LivePipeline.update()` (the frame loop), except
`latest()` and `topology`, which `LivePipeline.calibrate` may also read from a worker thread
(both are one reference read in the real driver).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from device.events import DeviceEvent
    from device.records import LinkStats, Sample
    from device.topology import Topology

__all__ = ["EventSource", "LiveDriver", "SampleListener"]

SampleListener = Callable[["Sample"], None]


class EventSource(Protocol):
    """The consumer side of `Driver.events` the pipeline uses: never blocks."""

    def get_nowait(self) -> DeviceEvent:
        """The oldest event; raises `queue.Empty` when there is none."""
        ...

    def empty(self) -> bool:
        """True when there is no event (no lock: the frame loop asks every frame, and an
        event put meanwhile is read at the next)."""
        ...


@runtime_checkable
class LiveDriver(Protocol):
    """The driver surface of the live pipeline (see the module docstring)."""

    @property
    def topology(self) -> Topology | None:
        """The topology in force (None before the first complete one)."""
        ...

    @property
    def connected(self) -> bool:
        """True while the link is up."""
        ...

    @property
    def error(self) -> BaseException | None:
        """Why the reader gave up for good, else None."""
        ...

    @property
    def events(self) -> EventSource:
        """`Connected`, `TopologyChanged`, `Disconnected`, `Reconnected`, `DeviceLog`."""
        ...

    @property
    def clock_offset_ns(self) -> int | None:
        """The device clock minus the host's monotonic clock, in ns, from PING round trips
        (`device.link_stats.ClockSync`): a sample was taken at host time
        `device_time_us * 1000 - clock_offset_ns`. None until the first PING is answered
        (and again after the device clock restarts)."""
        ...

    def latest(self) -> Sample | None:
        """The newest sample; never blocks."""
        ...

    def add_sample_listener(self, fn: SampleListener) -> None:
        """Call `fn(sample)` on the reader thread for every sample from now on."""
        ...

    def remove_sample_listener(self, fn: SampleListener) -> None:
        """Stop calling `fn` (the same object that was added)."""
        ...

    def pause_decoding(self) -> None:
        """Leave arriving samples undecoded (stamped with their arrival time) until
        `resume_decoding()`: the frame loop's update() runs without the reader's per-sample
        Python taking the GIL in the middle of it."""
        ...

    def resume_decoding(self) -> None:
        """End `pause_decoding()`."""
        ...

    def stats(self) -> LinkStats:
        """Counters, rate and latency percentiles (a few hundred microseconds: the pipeline
        calls it off the frame loop, see `LivePipeline`)."""
        ...


if TYPE_CHECKING:
    from device.driver import Driver

    def _driver_is_a_live_driver(driver: Driver) -> LiveDriver:
        return driver  # mypy: the real driver has every member of the protocol
