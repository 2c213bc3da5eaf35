"""The live pipeline's link state and the status the HUD shows.

`LinkState` is what the pipeline knows about the link (tests, `--stats` JSON and any code
compare it); `LiveStatus.state` is the text for people ("streaming - holding last pose for 3
bones"), built from it. `LinkMonitor` keeps the state machine:

    no device                     (no driver)
    connecting -> streaming       (the first sample of a fitting topology is used)
    streaming -> holding          (modules unplugged: the bones they drove hold their pose)
    streaming -> stalled          (no new sample for STALL_S while connected)
    any -> unplugged              (Disconnected, or `driver.connected` false after a sample)
    unplugged -> reconnecting     (Reconnected / Connected) -> streaming at the next sample
    any -> failed                 (the driver gave up: `driver.error`)

Threads: a `LinkMonitor` is used by the update thread only, except `publish_stats`, which
the stats poller thread calls: it swaps in one immutable `PolledStats` record (a single
reference assignment), so the update thread never sees the stats of one poll with the time
of another.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from device.records import LinkStats
    from device.topology import Topology
    from rig.live.contracts import LiveDriver

__all__ = [
    "STALL_S",
    "STATS_INTERVAL_NS",
    "LinkMonitor",
    "LinkState",
    "LiveStatus",
    "sample_taken_host_ns",
]

STALL_S = 0.5  # no new sample for this long while connected: "stalled"
STATS_INTERVAL_NS = 250_000_000  # driver.stats() (percentiles) at most 4 times a second


def sample_taken_host_ns(device_time_us: int, clock_offset_ns: int | None) -> int | None:
    """When the device took a sample, on the host's `time.monotonic_ns()` clock (ns).

    device_time_us   the sample's device clock (us)
    clock_offset_ns  device clock minus host clock (ns), the driver's PING estimate
                     (`device.link_stats.ClockSync`, `LiveDriver.clock_offset_ns`: off by at
                     most half a round trip); None before the first PING is answered
    Returns `device_time_us * 1000 - clock_offset_ns`, or None without an offset (no
    estimate is better than a wrong one).
    """
    if clock_offset_ns is None:
        return None
    return int(device_time_us) * 1000 - int(clock_offset_ns)


class LinkState(StrEnum):
    """The link as the live pipeline sees it (the value is what `--stats` JSON holds)."""

    NO_DEVICE = "no_device"  # the pipeline has no driver: the rest pose
    CONNECTING = "connecting"  # no usable sample yet (`LiveStatus.reason` says why)
    STREAMING = "streaming"
    HOLDING = "holding"  # streaming; bones of unplugged modules hold their last pose
    STALLED = "stalled"  # connected, but no new sample for STALL_S: the pose is held
    UNPLUGGED = "unplugged"  # the device went away: the whole pose is held
    RECONNECTING = "reconnecting"  # back, waiting for its first sample
    FAILED = "failed"  # the driver gave up (`driver.error`)


@dataclass(frozen=True, kw_only=True)
class LiveStatus:
    """What the HUD shows.

    link_state      LinkState (compare this, not the text)
    state           the text for the HUD: "no device", "connecting", "streaming",
                    "streaming - holding last pose for N bones", "stalled - holding last
                    pose", "unplugged - holding last pose", "reconnecting", "failed: ..."
    device_rate_hz, dropped, crc_errors, latency_p50_ms, latency_p99_ms  from LinkStats
    sample_age_ms   since the last new sample was used (None before the first)
    sample_taken_ns when the device took the sample shown, on the host's monotonic clock
                    (ns; `sample_taken_host_ns`: its device time through the driver's clock
                    offset at this update); None before the first sample, and while the
                    driver has no clock offset (no PING answered yet). A viewer measures
                    device-to-frame latency from it, which a late receive cannot hide
    warnings        mapping and calibration warnings, and failed samples (sample_errors)
    sensor_faults   channels of the last sample whose sensor reports a fault
    sample_errors   samples the pipeline's sample step failed on (the first is logged on
                    the "rig.live" logger and its error is the first warning)
    reason          why no sample is used while connecting or stalled (e.g. "412 samples
                    ignored: they do not fit topology #3 (31 channels)"); "" otherwise
    """

    link_state: LinkState
    connected: bool
    state: str
    device_rate_hz: float
    dropped: int
    crc_errors: int
    latency_p50_ms: float | None
    latency_p99_ms: float | None
    topology_generation: int | None
    num_modules: int
    held_bones: tuple[str, ...] = ()
    filter_enabled: bool = True
    sample_age_ms: float | None = None
    sample_taken_ns: int | None = None
    warnings: tuple[str, ...] = ()
    sensor_faults: int = 0
    sample_errors: int = 0
    reason: str = ""


@dataclass(frozen=True, kw_only=True)
class PolledStats:
    """One `driver.stats()` reading and when it was taken (ns, the clock of `at_ns`'s writer:
    monotonic for the poller, the update's `now_ns` when read inline)."""

    stats: LinkStats
    at_ns: int


class LinkMonitor:
    """The link state machine of one pipeline and the status it reports (module docstring).

    `poll_inline`: the update thread reads driver.stats() itself whenever its `now_ns` has
    moved on by STATS_INTERVAL_NS (no poller thread); else only on the first status.
    """

    def __init__(self, driver: LiveDriver | None, poll_inline: bool) -> None:
        self.driver = driver
        self.link = LinkState.NO_DEVICE if driver is None else LinkState.CONNECTING
        self.had_sample = False
        self.last_new_ns: int | None = None
        self.polled: PolledStats | None = None
        self._poll_inline = poll_inline
        # the driver's stale / malformed counters when the last sample was used (the reason
        # shown while connecting or stalled counts only what was ignored since)
        self._stale_at_sample = 0
        self._malformed_at_sample = 0

    # -- events (update thread) --------------------------------------------------------------

    def disconnected(self) -> None:
        self.link = LinkState.UNPLUGGED

    def reconnected(self) -> bool:
        """The driver is back; True if the link was unplugged (the filter history is stale)."""
        if self.link is LinkState.UNPLUGGED:
            self.link = LinkState.RECONNECTING
            return True
        return False

    def sample_used(self, now_ns: int | None) -> None:
        """A new sample reached the pose (now_ns: the update's time; None from arrays)."""
        # not from "unplugged": a sample read just before the cable came out is no reconnect
        if self.link in (LinkState.CONNECTING, LinkState.RECONNECTING):
            self.link = LinkState.STREAMING
        self.had_sample = True
        if now_ns is not None:
            self.last_new_ns = now_ns

    def publish_stats(self, stats: LinkStats, at_ns: int) -> None:
        """Any thread (the poller): one reference assignment of an immutable record."""
        self.polled = PolledStats(stats=stats, at_ns=at_ns)

    # -- the status (update thread) ----------------------------------------------------------

    def status(
        self,
        now: int,
        topology: Topology | None,
        *,
        held_bones: tuple[str, ...],
        filter_enabled: bool,
        warnings: tuple[str, ...],
        sensor_faults: int,
        sample_errors: int,
        sample_taken_ns: int | None = None,
    ) -> LiveStatus:
        """The status at `now` ns (the update's clock); `sample_taken_ns` as in LiveStatus."""
        driver = self.driver
        if driver is None:
            return LiveStatus(
                link_state=LinkState.NO_DEVICE, connected=False, state="no device",
                device_rate_hz=0.0, dropped=0, crc_errors=0, latency_p50_ms=None,
                latency_p99_ms=None, topology_generation=None, num_modules=0,
                filter_enabled=filter_enabled, warnings=warnings, sample_errors=sample_errors,
            )  # fmt: skip
        polled = self.polled
        if polled is None or (
            # (also when now went back: a replay's take-time clock after a backward seek)
            self._poll_inline and not 0 <= now - polled.at_ns < STATS_INTERVAL_NS
        ):
            # the first frame reads them here; then the poller thread refreshes them, so
            # their percentiles never land in an update (a ~0.2 ms spike every 15th frame)
            self.publish_stats(driver.stats(), now)
            polled = self.polled
            assert polled is not None
        st = polled.stats
        connected = bool(driver.connected)
        age = None if self.last_new_ns is None else (now - self.last_new_ns) / 1e6
        error = driver.error
        link = self.link
        reason = ""
        if error is not None and not connected:
            state, text = LinkState.FAILED, f"failed: {error}"
        elif link is LinkState.UNPLUGGED or (self.had_sample and not connected):
            # (the events may have been drained by another reader: trust `connected` too)
            state, text = LinkState.UNPLUGGED, "unplugged - holding last pose"
        elif link is LinkState.RECONNECTING:
            state, text = LinkState.RECONNECTING, "reconnecting"
        elif not self.had_sample:
            state, text = LinkState.CONNECTING, "connecting"
            reason = self._idle_reason(st, connected, topology)
        elif age is not None and age > STALL_S * 1000:
            state, text = LinkState.STALLED, "stalled - holding last pose"
            reason = self._idle_reason(st, connected, topology)
        elif held_bones:
            state = LinkState.HOLDING
            text = f"streaming - holding last pose for {len(held_bones)} bones"
        else:
            state, text = LinkState.STREAMING, "streaming"
        if state in (LinkState.STREAMING, LinkState.HOLDING):
            # samples are used: what the driver ignored up to now needs no explaining later
            self._stale_at_sample = st.stale
            self._malformed_at_sample = st.malformed
        return LiveStatus(
            link_state=state,
            connected=connected,
            state=text,
            device_rate_hz=float(st.rate_hz),
            dropped=int(st.dropped),
            crc_errors=int(st.crc_errors),
            latency_p50_ms=st.latency_p50_ms,
            latency_p99_ms=st.latency_p99_ms,
            topology_generation=None if topology is None else int(topology.generation),
            num_modules=0 if topology is None else len(topology.modules),
            held_bones=held_bones,
            filter_enabled=filter_enabled,
            sample_age_ms=age,
            sample_taken_ns=sample_taken_ns,
            warnings=warnings,
            sensor_faults=sensor_faults,
            sample_errors=sample_errors,
            reason=reason,
        )

    def _idle_reason(self, st: LinkStats, connected: bool, topology: Topology | None) -> str:
        """Why no sample reaches the pose, from the driver's counters (LinkStats): samples it
        ignored because their topology generation or channel count is not the topology's
        (`stale`, with the header of the last one: `stale_generation`, `stale_channels`), or
        frames it could not decode (`malformed`), since the last sample used."""
        if not connected:
            return ""
        stale = st.stale - self._stale_at_sample
        malformed = st.malformed - self._malformed_at_sample
        if stale > 0:
            gen, channels = st.stale_generation, st.stale_channels
            if topology is None:
                what = "there is no complete topology yet"
            elif channels is not None and channels != topology.channel_count:
                what = f"they have {channels} channels, topology #{topology.generation} has "
                what += f"{topology.channel_count}"
            elif gen is not None and gen != topology.generation:
                what = f"they are for topology #{gen}, not #{topology.generation}"
            else:
                what = f"they do not fit topology #{topology.generation} "
                what += f"({topology.channel_count} channels)"
            return f"{stale} samples ignored: {what}"
        if malformed > 0:
            return f"{malformed} frames could not be decoded (malformed), no sample used"
        return ""
