"""What the viewer needs from the objects it is given, as types.

    PoseSource    anything that poses the character once per frame: `rig.live.LivePipeline`
                  (a device, or a take replayed through the driver), `rig.view.sources`'
                  `RestPoseSource` and `AnimationSource`
    LiveControls  the controls of a device-driven source (`LivePipeline`): filter, pins,
                  calibration, and which bones a module drives (the overlay)
    Playback      a timeline (`rig.view.sources.AnimationSource`, `.ReplayPlayback`): the
                  playback keys, the timeline and, offscreen, the frame clock (`FrameClock`)
    Recorder      the R and M keys (`device.recording.SessionRecorder`)

No member is optional: the viewer calls them directly. Whether a source has live controls is
a type question (`isinstance(source, LiveControls)`, asked once when the viewer is made), not
a probe of attributes. The frames a source returns are `PoseFrameView`s: `rig.live.LiveFrame`
and `rig.view.sources.PoseFrame`; their `status` is the live pipeline's `LiveStatus`.

Threads: everything here is called on the frame loop's thread, except
`LiveControls.calibrate`, which the viewer runs on a worker thread (capturing the rest pose
waits for samples) while the loop goes on calling `PoseSource.update`; `LivePipeline` applies
the new calibration at its next update.

Imports are for type checking only: importing this module imports numpy and nothing of
`rig.live` or `device`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from rig.live.status import LiveStatus

__all__ = [
    "DrivenBones",
    "FrameClock",
    "LiveControls",
    "PinState",
    "Playback",
    "PoseFrameView",
    "PoseSource",
    "Recorder",
    "TimedSample",
]


class TimedSample(Protocol):
    """What the frame statistics read of the sample a frame shows (`device.records.Sample`)."""

    @property
    def sequence(self) -> int:
        """The device's sample counter (a new value: a new sample)."""
        ...

    @property
    def host_time_ns(self) -> int:
        """`time.monotonic_ns()` when the sample's bytes reached the host."""
        ...


class PoseFrameView(Protocol):
    """One pose ready to draw (J joints)."""

    @property
    def joint_world(self) -> np.ndarray:
        """(J, 4, 4) float64 model-space joint transforms (metres)."""
        ...

    @property
    def palette(self) -> np.ndarray:
        """(J, 4, 4) float32 skinning matrices, joint_world @ inverse_bind."""
        ...

    @property
    def palette_dq(self) -> np.ndarray:
        """(J, 8) float32 the palette as unit dual quaternions (real xyzw, dual xyzw)."""
        ...

    @property
    def morph_weights(self) -> np.ndarray:
        """(N,) float64 weights of the character's morph targets (`Character.morph_names()`;
        N = 0 without any): the renderer's morph pre-pass applies them."""
        ...

    @property
    def status(self) -> LiveStatus | None:
        """The link and pipeline status of a device-driven frame; None without a device."""
        ...

    @property
    def sample(self) -> TimedSample | None:
        """The device sample the pose shows (None before the first, and without a device)."""
        ...


class PoseSource(Protocol):
    """Poses the character once per drawn frame."""

    def update(self, now_ns: int | None = None) -> PoseFrameView:
        """The pose at `now_ns` (`time.monotonic_ns()` when None; a replay passes take
        time); never blocks."""
        ...


class PinState(Protocol):
    """What the viewer reads of an IK pin (`rig.live.Pin`)."""

    @property
    def joint(self) -> str:
        """The effector joint's name."""
        ...

    @property
    def enabled(self) -> bool: ...


class DrivenBones(Protocol):
    """What the overlay reads of the device mapping (`rig.mapping.Mapping`)."""

    @property
    def driven_bones(self) -> np.ndarray:
        """(J,) bool: the bones a device module drives."""
        ...


@runtime_checkable
class LiveControls(Protocol):
    """The controls of a device-driven pose source (`rig.live.LivePipeline`): keys F, P, 1-4
    and C, the HUD's filter and pin line, the overlay's colours."""

    @property
    def driver(self) -> object | None:
        """The device driver; None when there is no device (calibration is refused)."""
        ...

    @property
    def pins(self) -> Mapping[str, PinState]:
        """Pin name -> pin, in order (keys 1-4 toggle the first four)."""
        ...

    @property
    def mapping(self) -> DrivenBones | None:
        """The mapping of the topology in force (rebuilt on every change); None before one."""
        ...

    @property
    def filter_enabled(self) -> bool: ...

    def toggle_filter(self) -> bool:
        """Switch the filter; returns the new state."""
        ...

    def toggle_pin(self, name: str) -> bool:
        """Switch pin `name`; returns its new state."""
        ...

    def calibrate(self) -> Path | None:
        """Capture the pose held now as the rest pose (blocks while capturing; the viewer
        calls it on a worker thread); returns the file it was saved to."""
        ...


class FrameClock(Protocol):
    """Frame-exact playback offscreen (`rig.view.offscreen`): frame k shows position +
    k * speed / fps, whatever the wall clock does."""

    def use_frame_clock(self, fps: float) -> bool:
        """Advance by frames drawn at `fps` from now on; False if this playback cannot
        (it then keeps the wall clock)."""
        ...

    def clock_ns(self) -> int:
        """The frame clock's time: the source's "now" in frame-exact playback."""
        ...

    def sync(self) -> None:
        """Before a frame: make the source show the playhead (emit and wait for samples)."""
        ...

    def advance_frame(self) -> None:
        """After a frame: move the playhead by speed / fps."""
        ...


class Playback(FrameClock, Protocol):
    """A timeline the viewer drives: Space, Left/Right, Home, [ ], the timeline bar."""

    speed: float  # playback rate, 1.0 = recorded speed (the [ ] keys set it, 1/16 to 16)

    @property
    def paused(self) -> bool: ...

    @property
    def finished(self) -> bool:
        """At the end and not looping (the HUD says Home restarts)."""
        ...

    @property
    def loop(self) -> bool: ...

    @property
    def position_s(self) -> float:
        """Seconds from the start of the take or clip."""
        ...

    @property
    def duration_s(self) -> float: ...

    @property
    def sample_rate_hz(self) -> float | None:
        """A take's recorded sample rate (the HUD shows it instead of the replay's arrival
        rate); None for a clip, which has no samples."""
        ...

    @property
    def source_clock_ns(self) -> Callable[[], int] | None:
        """What the viewer passes the pose source as "now" in a window too (a replay's take
        time, so a paused replay is not "stalled"); None: the wall clock."""
        ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def toggle_pause(self) -> None: ...

    def step(self, n: int = 1) -> None:
        """Pause and move n frames or samples (negative: back)."""
        ...

    def seek(self, t_s: float) -> None:
        """Jump to t_s seconds from the start (the pose there shows at the next frame)."""
        ...


class Recorder(Protocol):
    """The viewer's R and M keys (`device.recording.SessionRecorder`)."""

    @property
    def recording(self) -> bool: ...

    @property
    def current_path(self) -> Path | None:
        """The take being written, or the last one written once stopped (None before)."""
        ...

    def toggle(self) -> object:
        """Start a take, or stop the one running."""
        ...

    def add_marker(self, label: str) -> None:
        """Mark this moment in the take being written."""
        ...


if TYPE_CHECKING:
    from device.recording import SessionRecorder
    from rig.live import LiveFrame, LivePipeline
    from rig.view.sources import AnimationSource, PoseFrame, ReplayPlayback, RestPoseSource

    def _implementations_conform(
        live: LivePipeline,
        live_frame: LiveFrame,
        pose_frame: PoseFrame,
        rest: RestPoseSource,
        clip: AnimationSource,
        replay: ReplayPlayback,
        recorder: SessionRecorder,
    ) -> tuple[
        PoseSource, LiveControls, PoseFrameView, PoseFrameView, PoseSource, PoseSource,
        Playback, Playback, Recorder,
    ]:  # fmt: skip
        # mypy: each implementation has every member of the protocol it is used as
        return live, live, live_frame, pose_frame, rest, clip, clip, replay, recorder
