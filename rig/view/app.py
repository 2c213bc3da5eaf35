"""The viewer's frame logic, shared by the window (`rig.view.window`) and the headless loop
(`rig.view.offscreen`): pose source -> palette upload -> draw -> HUD, keys, mouse, timeline,
and the frame statistics (frame rate, sample-to-draw latency, the time the loop adds).

A pose source is anything with `update(now_ns=None) -> frame` (never blocking), the frame having
`joint_world`, `palette`, `palette_dq` and optionally `status` (a `rig.live.LiveStatus`) and
`sample` (a `device.driver.Sample`, whose `host_time_ns` is when the sample reached the host).
`rig.live.LivePipeline` is one; `rig.view.sources` has the rest pose and animation playback.

Entry point: `run_viewer(character, source, ...)` opens a window or runs offscreen; both loops
share `FrameLoop` (scripted keys, end condition, frame-rate cap).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.character import Character
from rig.errors import RigError

WHITE = (1.0, 1.0, 1.0, 1.0)
DIM = (0.70, 0.72, 0.76, 1.0)
GOOD = (0.45, 0.95, 0.55, 1.0)
WARN = (1.0, 0.62, 0.25, 1.0)
BAD = (1.0, 0.35, 0.30, 1.0)
ACCENT = (0.35, 0.80, 1.0, 1.0)

# (key, what it does); a key of None starts a section.
HELP: tuple[tuple[str | None, str], ...] = (
    (None, "Keys"),
    ("L", "linear blend / dual quaternion skinning"),
    ("C", "calibrate (hold the armature in its rest pose)"),
    ("F", "filter on / off"),
    ("P", "pins on / off"),
    ("1-4", "toggle one pin"),
    ("K", "skeleton and device-module overlay"),
    ("S", "snapshot (PNG in the current folder)"),
    ("Space", "pause"),
    ("R", "record a take (rig view with a device)"),
    ("H", "this help"),
    ("Esc, Q", "quit"),
    (None, "Mouse"),
    ("left drag", "orbit"),
    ("right drag", "pan (or shift + left drag)"),
    ("wheel", "zoom"),
    ("F10", "frame the character"),
)
RECORDER_HELP: tuple[tuple[str | None, str], ...] = (
    (None, "Recording"),
    ("R", "start / stop recording"),
    ("M", "add a marker"),
)
PLAYBACK_HELP: tuple[tuple[str | None, str], ...] = (
    (None, "Playback"),
    ("Space", "pause / resume"),
    ("Left, Right", "step one frame"),
    ("Home", "back to the start"),
    ("[ ]", "slower / faster"),
    ("timeline", "click or drag to seek"),
)


@dataclass
class ViewOptions:
    """What the loop does besides drawing. size is (width, height) pixels; frames/exit_after
    end the run (None: until closed); keys is a list of (frame index, key name) presses."""

    size: tuple[int, int] = (1280, 720)
    skinning: str = "lbs"
    show_skeleton: bool = False
    frames: int | None = None
    exit_after: float | None = None
    fps: float | None = None
    snapshot: Path | None = None
    video: Path | None = None
    stats: Path | None = None
    title: str = "Tangible Rig"
    keys: list[tuple[int, str]] = field(default_factory=list)
    show_hud: bool = True
    # Called with messages the user should also see outside the window (a take saved).
    announce: Callable[[str], None] | None = None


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

    def add(self, start_ns: int, draw_ns: int, done_ns: int, sample, loop_cpu_ns: int = 0) -> None:
        self.seen += 1
        if self.seen_first_ns is None:
            self.seen_first_ns = done_ns
        self.seen_last_ns = done_ns
        if self.seen <= self.warmup:
            self.last_sequence = getattr(sample, "sequence", None)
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
            seq = getattr(sample, "sequence", None)
            arrived = getattr(sample, "host_time_ns", None)
            if arrived is not None and seq != self.last_sequence:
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
        if self.frames >= 2 and self.first_ns is not None and self.last_ns != self.first_ns:
            return (self.frames - 1) / ((self.last_ns - self.first_ns) * 1e-9)
        first, last = self.seen_first_ns, self.seen_last_ns
        if self.seen >= 2 and first is not None and last is not None and last > first:
            return (self.seen - 1) / ((last - first) * 1e-9)
        return None


def _percentile(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def status_field(status, *names, default=None):
    """The first attribute of `status` (a LiveStatus or None) among `names` that exists."""
    for name in names:
        value = getattr(status, name, None)
        if value is not None:
            return value
    return default


class Viewer:
    """Everything of a view except the window or framebuffer it draws into.

    ctx        moderngl context; character, source (pose source, see the module doc)
    playback   optional controller (paused, pause/resume/toggle_pause, step(n), seek(t_s),
               speed, position_s, duration_s, loop): adds a timeline and playback keys
    recorder   optional object with recording, toggle(), add_marker(label) and optionally
               current_path (e.g. a device.recording.SessionRecorder from
               rig.session.live_recorder): the R and M keys; a saved take is shown on the HUD
               and passed to options.announce
    """

    def __init__(
        self,
        ctx,
        character: Character,
        source,
        options: ViewOptions | None = None,
        playback=None,
        recorder=None,
    ) -> None:
        from rig.view.camera import OrbitCamera
        from rig.view.hud import HudRenderer
        from rig.view.renderer import Renderer

        self.ctx = ctx
        self.character = character
        self.source = source
        self.options = options or ViewOptions()
        self.playback = playback
        self.recorder = recorder
        self.renderer = Renderer(ctx, character, self.options.skinning)
        self.hud = HudRenderer(ctx, self.renderer.hud_program)
        self.camera = OrbitCamera()
        self.camera.aspect = self.options.size[0] / max(self.options.size[1], 1)
        self.camera.frame(*self.renderer.bounds)
        # A character without meshes (a BVH motion) is its skeleton: show it.
        self.show_skeleton = self.options.show_skeleton or not self.renderer.num_vertices
        self.show_help = False
        self.show_hud = self.options.show_hud
        self.paused = False  # live pause (without playback): hold the frame shown
        self.quit_requested = False
        self.stats = FrameStats()
        self.frame = None
        self.viewport = self.options.size
        self._message = ""
        self._message_until = 0.0
        self._hud_lines: list[tuple[str, tuple]] = []
        self._hud_next = 0.0
        self._hud_dirty = True  # a key, message or resize: rebuild the quads at the next draw
        self._hud_knob_px = -1
        self._recording_since = 0.0
        self._message_visible = False
        self._scrubbing = False
        self._snapshot_request: Path | None = None
        self.snapshots: list[Path] = []
        self._calibration = None
        self._pins_saved: list[str] = []
        self._frame_start_ns = 0
        self._loop_cpu_ns = 0
        self.states: list[tuple[str, int]] = []  # (device state text, first frame) changes
        # Frame-exact offscreen playback (set by rig.view.offscreen): the HUD's timers run on
        # frames drawn (`clock`, seconds) and the source's "now" is the playback's clock, so
        # that every frame, HUD text included, is the same in every run.
        self.clock: Callable[[], float] = time.monotonic
        # A replay passes the source its take time as "now" (window too): paused, it is
        # not "stalled" (rig.view.sources.ReplayPlayback.source_clock_ns).
        self.source_clock_ns: Callable[[], int] | None = getattr(playback, "source_clock_ns", None)
        self.frame_exact_fps: float | None = None
        names = character.skeleton.names
        self._joint_index = {n: i for i, n in enumerate(names)}
        self._held_mask = np.zeros(len(names), dtype=bool)  # reused by the overlay each frame
        self._pinned_mask_buffer = np.zeros(len(names), dtype=bool)

    # -- helpers reading the optional live pipeline --------------------------------------
    def _driven_joints(self) -> np.ndarray | None:
        """(J,) bool: joints a device module drives now (the live pipeline's mapping is
        rebuilt on every topology change, so this is read again each frame it is shown)."""
        mapping = getattr(self.source, "mapping", None)
        driven = getattr(mapping, "driven_bones", None)
        if driven is None:
            return None
        driven = np.asarray(driven, dtype=bool)
        return driven if driven.shape == (self.character.skeleton.num_joints,) else None

    def _held_joints(self) -> np.ndarray | None:
        """(J,) bool: bones holding their last pose (their module was unplugged)."""
        held = status_field(getattr(self.frame, "status", None), "held_bones")
        return self._joint_mask(held, self._held_mask) if held else None

    def pin_names(self) -> list[str]:
        """The live pipeline's pin names in order (keys 1-4 toggle the first four)."""
        pins = getattr(self.source, "pins", None)
        return list(pins) if pins else []

    def active_pins(self) -> list[str]:
        pins = getattr(self.source, "pins", None) or {}
        return [n for n, p in pins.items() if getattr(p, "enabled", bool(p))]

    def refresh_hud(self) -> None:
        """Rebuild the HUD text at the next draw (it is otherwise refreshed at 4 Hz)."""
        self._hud_next, self._hud_dirty = 0.0, True

    def notify(self, text: str, seconds: float = 2.5) -> None:
        self._message = text
        self._message_until = self.clock() + seconds
        self._hud_next, self._hud_dirty = 0.0, True

    # -- input ---------------------------------------------------------------------------
    def handle_key(self, key: str) -> None:
        """A key press by name: 'l', 'c', 'f', 'p', '1'..'4', 's', 'space', 'r', 'm', 'k',
        'h', 'escape', 'q', 'left', 'right', 'home', '[', ']', 'f10'. A user error of the
        action (e.g. calibrating with the device unplugged) is shown, not raised."""
        from device.errors import DeviceError

        try:
            self._handle_key(key.lower())
        except (RigError, DeviceError) as exc:
            self.notify(str(exc), seconds=5.0)
        self._hud_next, self._hud_dirty = 0.0, True

    def _handle_key(self, key: str) -> None:
        pb = self.playback
        if key == "l":
            mode = self.renderer.toggle_skinning()
            self.notify("dual quaternion skinning" if mode == "dqs" else "linear blend skinning")
        elif key == "c":
            self._start_calibration()
        elif key == "f":
            if hasattr(self.source, "toggle_filter"):
                state = self.source.toggle_filter()
                self.notify(f"filter {'on' if state else 'off'}")
            else:
                self.notify("filter: not available without a device")
        elif key == "p":
            names = self.pin_names()
            if not hasattr(self.source, "toggle_pin") or not names:
                self.notify("pins: none configured")
            else:
                # Off: remember which pins were on. On: bring those back (all, if none were).
                active = self.active_pins()
                if active:
                    self._pins_saved = active
                    targets = active
                else:
                    targets = [n for n in (self._pins_saved or names) if n in names]
                for n in targets:
                    self.source.toggle_pin(n)
                on = self.active_pins()
                self.notify("pins on: " + ", ".join(on) if on else "pins off")
        elif key in "1234" and len(key) == 1:
            names = self.pin_names()
            i = int(key) - 1
            if hasattr(self.source, "toggle_pin") and i < len(names):
                self.source.toggle_pin(names[i])
                on = names[i] in self.active_pins()
                self.notify(f"pin {names[i]} {'on' if on else 'off'}")
            else:
                self.notify(f"pin {key}: none configured")
        elif key == "s":
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self._snapshot_request = Path.cwd() / f"rig-snapshot-{stamp}-{self.stats.seen}.png"
        elif key == "space":
            if pb is not None:
                pb.toggle_pause()
                self.notify("paused" if pb.paused else "playing")
            else:
                self.paused = not self.paused
                self.notify("paused (live input held)" if self.paused else "live")
        elif key == "r":
            if self.recorder is None:
                self.notify("recording: not available here (use rig record)")
            else:
                self._toggle_recording()
        elif key == "m" and self.recorder is not None:
            self.recorder.add_marker(f"marker {self.stats.frames}")
            self.notify("marker added")
        elif key == "k":
            self.show_skeleton = not self.show_skeleton
        elif key == "h":
            self.show_help = not self.show_help
        elif key == "f10":
            self.camera.frame(*self.renderer.bounds)
        elif key in ("escape", "q"):
            self.quit_requested = True
        elif pb is not None and key in ("left", "right"):
            pb.step(-1 if key == "left" else 1)
        elif pb is not None and key == "home":
            pb.seek(0.0)
        elif pb is not None and key in ("[", "]"):
            pb.speed = float(np.clip(pb.speed * (0.5 if key == "[" else 2.0), 1 / 16, 16))
            self.notify(f"speed x{pb.speed:g}")

    def _toggle_recording(self) -> None:
        """R: start a take, or stop it and say where it went (HUD and options.announce)."""
        recorder = self.recorder
        was_recording = bool(recorder.recording)
        recorder.toggle()
        path = getattr(recorder, "current_path", None)
        if recorder.recording:
            self._recording_since = time.monotonic()
            self.notify(f"recording to {path}" if path else "recording", seconds=4.0)
        elif was_recording:
            self.notify(f"take saved: {path}" if path else "recording stopped", seconds=5.0)
            if path is not None and self.options.announce is not None:
                self.options.announce(f"take saved: {path}")

    def _start_calibration(self) -> None:
        """Calibrate on a worker thread: capturing the rest pose takes a few dozen samples and
        the frame loop must not wait for the device."""
        import threading

        calibrate = getattr(self.source, "calibrate", None)
        if calibrate is None or getattr(self.source, "driver", True) is None:
            self.notify("calibrate: no device is connected")
            return
        if self._calibration is not None and self._calibration.is_alive():
            self.notify("calibrating ... (hold the pose)")
            return

        def work() -> None:
            from device.errors import DeviceError

            try:
                path = calibrate()
                self.notify(
                    f"calibrated: this pose is the rest pose (saved {path})"
                    if path
                    else "calibrated: this pose is the rest pose"
                )
            except (RigError, DeviceError) as exc:
                self.notify(f"calibration failed: {exc}", seconds=6.0)

        self.notify("calibrating ... hold the armature in the rest pose", seconds=10.0)
        self._calibration = threading.Thread(target=work, name="rig-calibrate", daemon=True)
        self._calibration.start()

    def _timeline_rect(self) -> tuple[float, float, float, float]:
        w, h = self.viewport
        return 16.0, h - 30.0, w - 32.0, 10.0

    def _timeline_fraction(self) -> float:
        pb = self.playback
        duration = float(pb.duration_s)
        fraction = float(pb.position_s) / duration if duration > 0 else 0.0
        return min(max(fraction, 0.0), 1.0)

    def _timeline_knob_px(self) -> int:
        _, _, tw, _ = self._timeline_rect()
        return int(self._timeline_fraction() * tw)

    def on_timeline(self, x: float, y: float) -> bool:
        if self.playback is None:
            return False
        tx, ty, tw, th = self._timeline_rect()
        return tx - 6 <= x <= tx + tw + 6 and ty - 10 <= y <= ty + th + 10

    def _seek_to_x(self, x: float) -> None:
        tx, _, tw, _ = self._timeline_rect()
        fraction = float(np.clip((x - tx) / max(tw, 1.0), 0.0, 1.0))
        self.playback.seek(fraction * float(self.playback.duration_s))

    def mouse_press(self, x: float, y: float, button: int) -> None:
        """button 1 left, 2 right, 3 middle; x, y pixels from the top left."""
        if button == 1 and self.on_timeline(x, y):
            self._scrubbing = True
            self._seek_to_x(x)

    def mouse_release(self, x: float, y: float, button: int) -> None:
        self._scrubbing = False

    def mouse_drag(
        self, x: float, y: float, dx: float, dy: float, button: int, shift: bool = False
    ) -> None:
        if self._scrubbing:
            self._seek_to_x(x)
        elif button == 1 and not shift:
            self.camera.orbit(dx, dy)
        else:
            self.camera.pan(dx, dy, self.viewport[1])

    def scroll(self, steps: float) -> None:
        self.camera.zoom(steps)

    def resize(self, width: int, height: int) -> None:
        self.viewport = (max(int(width), 1), max(int(height), 1))
        self._hud_next, self._hud_dirty = 0.0, True

    # -- the frame -----------------------------------------------------------------------
    def draw(self, viewport: tuple[int, int] | None = None) -> int:
        """Take the latest pose (non-blocking), upload it and draw into the framebuffer in use.
        Returns the monotonic_ns at which the bone data was uploaded and drawing began."""
        if viewport is not None and tuple(viewport) != tuple(self.viewport):
            self.resize(*viewport)
        start_ns = time.monotonic_ns()
        start_cpu_ns = time.thread_time_ns()
        if not self.paused or self.frame is None:
            clock = self.source_clock_ns
            self.frame = self.source.update(start_ns if clock is None else clock())
        frame = self.frame
        self._frame_start_ns = start_ns
        self.renderer.upload_palette(frame.palette, frame.palette_dq)
        # The loop's own share of the latency ends here: the GPU work (on llvmpipe, even the
        # vertex stage inside the draw call) is the frame time.
        draw_ns = time.monotonic_ns()
        self._loop_cpu_ns = time.thread_time_ns() - start_cpu_ns
        self.renderer.render(
            self.camera,
            self.viewport,
            joint_world=frame.joint_world,
            show_skeleton=self.show_skeleton,
        )
        if self.show_skeleton:  # colours for the next frame's overlay
            self.renderer.set_joint_colors(
                self._driven_joints(), self._pinned_mask(), self._held_joints()
            )
        if self.show_hud:
            self._draw_hud()
        return draw_ns

    def frame_done(self, draw_ns: int, done_ns: int | None = None) -> None:
        """Record the frame once it is on screen (after swap) or finished (offscreen)."""
        done_ns = time.monotonic_ns() if done_ns is None else done_ns
        sample = getattr(self.frame, "sample", None) if not self.paused else None
        frame_index = self.stats.seen
        self.stats.add(self._frame_start_ns, draw_ns, done_ns, sample, self._loop_cpu_ns)
        state = status_field(getattr(self.frame, "status", None), "state")
        if state is not None and (not self.states or self.states[-1][0] != state):
            self.states.append((str(state), frame_index))

    def snapshot_saved(self, path: Path, announce: bool = True) -> None:
        self.snapshots.append(Path(path))
        if announce:
            self.notify(f"snapshot saved: {path}")

    def take_snapshot_request(self) -> Path | None:
        path, self._snapshot_request = self._snapshot_request, None
        return path

    def _pinned_mask(self) -> np.ndarray | None:
        pins = getattr(self.source, "pins", None) or {}
        joints = [getattr(pins[n], "joint", n) for n in self.active_pins()]
        return self._joint_mask(joints, self._pinned_mask_buffer) if joints else None

    def _joint_mask(self, joint_names, out: np.ndarray) -> np.ndarray:
        """`out` (J,) bool set True at the joints named (names the skeleton lacks ignored)."""
        out[:] = False
        for n in joint_names:
            i = self._joint_index.get(n)
            if i is not None:
                out[i] = True
        return out

    # -- HUD -----------------------------------------------------------------------------
    def status_lines(self) -> list[tuple[str, tuple]]:
        """The HUD's text lines (text, colour)."""
        lines: list[tuple[str, tuple]] = []
        frame_ms = self.stats.frame_times(last=60)
        fps = 1000.0 / float(np.mean(frame_ms)) if len(frame_ms) else 0.0
        ms = float(np.mean(frame_ms)) if len(frame_ms) else 0.0
        skin = "DQS (dual quaternion)" if self.renderer.skinning == "dqs" else "LBS (linear blend)"
        lines.append((f"{self.character.name}   {self.renderer.num_vertices} vertices", WHITE))
        if self.frame_exact_fps is not None:  # the wall-clock rate would differ run to run
            rate = f"{self.frame_exact_fps:g} fps frame-exact"
        else:
            rate = f"{fps:5.1f} fps  {ms:5.1f} ms" if len(frame_ms) else "  - fps"
        lines.append((f"{rate}   skinning {skin}", WHITE))
        status = getattr(self.frame, "status", None)
        if status is not None:
            connected = bool(status_field(status, "connected", default=False))
            state = str(status_field(status, "state", "state_text", default="")) or (
                "connected" if connected else "not connected"
            )
            what = "take" if self.playback is not None else "device"  # a replay's "device"
            streaming = state.startswith("streaming")
            lines.append((f"{what}: {state}", GOOD if connected and streaming else WARN))
            # Why it is not streaming (samples that do not fit the topology, ...): one line.
            reason = str(status_field(status, "reason", default="") or "")
            if reason:
                lines.append((f"  {reason[:100]}{'...' if len(reason) > 100 else ''}", WARN))
            # A take's rate is the recorded one: the replay's arrival rate is 0 while paused
            # and bunched up when it plays frame by frame.
            take_rate = getattr(self.playback, "sample_rate_hz", None)
            if take_rate is not None:
                rate_text = f"sample rate {float(take_rate):6.0f} Hz (take)"
            else:
                rate = status_field(status, "device_rate_hz", default=0.0) or 0.0
                rate_text = f"sample rate {float(rate):6.0f} Hz"
            latency = self.stats.latencies(last=120)
            lat = (
                f"latency {np.median(latency):.1f} ms p50 / {np.percentile(latency, 99):.1f} p99"
                if len(latency) and connected and self.frame_exact_fps is None
                else "latency -"
            )
            lines.append((f"{rate_text}   {lat}", WHITE))
            dropped = status_field(status, "dropped", default=0)
            crc = status_field(status, "crc_errors", default=0)
            modules = status_field(status, "num_modules", default=0)
            topo = status_field(status, "topology_generation", default=0)
            lines.append(
                (
                    f"dropped {dropped}   crc errors {crc}   modules {modules}   topology #{topo}",
                    DIM,
                )
            )
            filt = status_field(status, "filter_enabled")
            if filt is None:
                filt = getattr(self.source, "filter_enabled", None)
            pins = self.active_pins()
            lines.append(
                (
                    f"filter {'on' if filt else 'off' if filt is not None else '-'}   "
                    f"pins {', '.join(pins) if pins else 'off'}",
                    WHITE,
                )
            )
            # Mapping and calibration warnings (a file ignored after a hot-plug, an override
            # for a module that is not plugged in): at most two, each cut to one HUD line.
            for warning in tuple(status_field(status, "warnings", default=()) or ())[:2]:
                text = str(warning)
                lines.append((f"warning: {text[:90]}{'...' if len(text) > 90 else ''}", WARN))
        elif self.playback is None:
            lines.append(("no device: rest pose", DIM))
        if self.playback is not None:
            pb = self.playback
            if pb.paused:
                state = "paused"
            elif getattr(pb, "finished", False):
                state = "end of take (Home restarts)"
            else:
                state = "playing"
            lines.append(
                (
                    f"{state}  {pb.position_s:6.2f} / {pb.duration_s:.2f} s  x{pb.speed:g}"
                    f"{'  loop' if getattr(pb, 'loop', False) else ''}",
                    ACCENT,
                )
            )
        if self.show_skeleton and status is not None:
            lines.append(("bones: cyan driven by a module, orange holding, red pinned", DIM))
        if self.paused:
            lines.append(("PAUSED (Space resumes)", WARN))
        if self.recorder is not None and getattr(self.recorder, "recording", False):
            path = getattr(self.recorder, "current_path", None)
            seconds = time.monotonic() - self._recording_since
            where = f"  {Path(path).name}" if path else ""
            lines.append((f"REC {seconds:5.1f} s{where}   (R stops)", BAD))
        return lines

    def _draw_hud(self) -> None:
        now = self.clock()
        rebuild = self._hud_dirty
        if self.playback is not None:  # the timeline's knob: rebuilt when it moves a pixel
            knob = self._timeline_knob_px()
            if knob != self._hud_knob_px:
                self._hud_knob_px = knob
                rebuild = True
        if now >= self._hud_next:  # text changes at 4 Hz: readable numbers, little work
            lines = self.status_lines()
            self._hud_next = now + 0.25
            if lines != self._hud_lines:
                self._hud_lines = lines
                rebuild = True
        message_visible = bool(self._message) and now < self._message_until
        if message_visible != self._message_visible:
            self._message_visible = message_visible
            rebuild = True
        self._hud_dirty = False
        if not rebuild:  # most frames: the same quads, already on the GPU
            self.hud.draw(self.viewport, upload=False)
            return
        batch = self.hud.batch
        batch.clear()
        w, h = self.viewport
        batch.panel(10, 10, self._hud_lines)
        lh = self.hud.atlas.line_height
        if self._message and now < self._message_until:
            tw = batch.text_width(self._message)
            batch.panel((w - tw) / 2 - 6, 10, [(self._message, WHITE)])
        if self.show_help:
            self._draw_help(batch, w)
        else:
            hint = "H help"
            above = 8 if self.playback is None else 44 + lh  # above the timeline's labels
            batch.text(w - batch.text_width(hint) - 12, h - lh - above, hint, DIM)
        if self.playback is not None:
            tx, ty, tw, th = self._timeline_rect()
            fraction = self._timeline_fraction()
            pb = self.playback
            # The whole take as a visible track, the part played in blue, a white knob, and
            # the position and length above its ends.
            batch.rect(tx, ty, tw, th, (0.30, 0.32, 0.36, 0.85))
            batch.rect(tx, ty, tw * fraction, th, (0.30, 0.70, 1.0, 0.95))
            batch.rect(tx + tw * fraction - 3, ty - 5, 6, th + 10, WHITE)
            label_y = ty - lh - 8
            batch.text(tx, label_y, f"{float(pb.position_s):.1f} s", WHITE)
            end = f"{float(pb.duration_s):.1f} s"
            batch.text(tx + tw - batch.text_width(end), label_y, end, DIM)
        self.hud.draw(self.viewport)

    def _draw_help(self, batch, width: float) -> None:
        # The general rows of keys a section below explains again are left out.
        again = {k for k, _ in RECORDER_HELP if self.recorder is not None and k}
        again |= {k for k, _ in PLAYBACK_HELP if self.playback is not None and k}
        rows = tuple(row for row in HELP if row[0] not in again)
        rows += PLAYBACK_HELP if self.playback is not None else ()
        rows += RECORDER_HELP if self.recorder is not None else ()
        lh = self.hud.atlas.line_height
        key_w = max(batch.text_width(k) for k, _ in rows if k) + 16
        text_w = max(batch.text_width(t) + (key_w if k else 0) for k, t in rows)
        pad = 8
        x = width - text_w - 2 * pad - 10
        y = 10.0
        batch.rect(x, y, text_w + 2 * pad, lh * len(rows) + 2 * pad, (0.0, 0.0, 0.0, 0.6))
        for i, (k, t) in enumerate(rows):
            ty = y + pad + i * lh
            if k is None:
                batch.text(x + pad, ty, t, ACCENT)
            else:
                batch.text(x + pad + 8, ty, k, WHITE)
                batch.text(x + pad + key_w, ty, t, DIM)

    # -- results -------------------------------------------------------------------------
    def stats_dict(self) -> dict:
        """Frames, fps, device sample rate, sample-to-draw latency and loop time p50/p99 (ms),
        dropped frames and the last status, JSON-ready."""
        status = getattr(self.frame, "status", None)
        frame_ms = self.stats.frame_times()
        latency = self.stats.latencies()
        loop = self.stats.loop_times()
        out = {
            "frames": self.stats.seen,
            "measured_frames": self.stats.frames,
            "fps": None if self.stats.fps is None else round(self.stats.fps, 3),
            "frame_ms_p50": _percentile(frame_ms, 50),
            "frame_ms_p99": _percentile(frame_ms, 99),
            "device_rate_hz": float(status_field(status, "device_rate_hz", default=0.0) or 0.0),
            "latency_ms_p50": _percentile(latency, 50),
            "latency_ms_p99": _percentile(latency, 99),
            "latency_samples": int(min(self.stats.latency_count, self.stats.capacity)),
            "loop_ms_p50": _percentile(loop, 50),
            "loop_ms_p99": _percentile(loop, 99),
            "loop_cpu_ms_p50": _percentile(self.stats.loop_cpu_times(), 50),
            "loop_cpu_ms_p99": _percentile(self.stats.loop_cpu_times(), 99),
            "dropped": int(status_field(status, "dropped", default=0) or 0),
            "crc_errors": int(status_field(status, "crc_errors", default=0) or 0),
            "connected": bool(status_field(status, "connected", default=False)),
            "state": str(status_field(status, "state", default="") or ""),
            "reason": str(status_field(status, "reason", default="") or ""),
            "skinning": self.renderer.skinning,
            "size": list(self.viewport),
            "character": self.character.name,
            "vertices": self.renderer.num_vertices,
            "snapshots": [str(p) for p in self.snapshots],
            "states": [[state, frame] for state, frame in self.states[:200]],
        }
        if self.playback is not None:
            out["playback"] = {
                "position_s": round(float(self.playback.position_s), 6),
                "duration_s": round(float(self.playback.duration_s), 6),
                "frame_exact": self.frame_exact_fps is not None,
            }
        return out

    def write_stats(self, path: Path) -> dict:
        data = self.stats_dict()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        return data

    def release(self) -> None:
        self.hud.release()
        self.renderer.release()


class FrameLoop:
    """What the window and the offscreen loop share around `Viewer.draw`: the scripted key
    presses (options.keys), the end (options.frames / options.exit_after; `default_frames`
    when neither is set) and the frame-rate cap (options.fps; None: 60, 0: none; paced=False:
    none either, options.fps then only names the rate of a frame-exact video). Sleeping
    before the next update (not after it) keeps the sample that frame takes as fresh as
    possible."""

    def __init__(
        self, options: ViewOptions, default_frames: int | None = None, paced: bool = True
    ) -> None:
        self.frames = options.frames
        if self.frames is None and options.exit_after is None:
            self.frames = default_frames
        self.fps = 60.0 if options.fps is None else float(options.fps)
        # Not paced: frame-exact playback, whose frames do not depend on when they are drawn.
        self.period_ns = int(1e9 / self.fps) if self.fps > 0 and paced else 0
        self.start_ns = time.monotonic_ns()
        self.deadline_ns = (
            self.start_ns + int(options.exit_after * 1e9)
            if options.exit_after is not None
            else None
        )
        self.next_ns = self.start_ns
        self.index = 0  # frames drawn so far
        self._keys: dict[int, list[str]] = {}
        for at, key in options.keys:
            self._keys.setdefault(int(at), []).append(key)

    def running(self) -> bool:
        """False once options.frames frames were drawn or options.exit_after has passed."""
        if self.frames is not None and self.index >= self.frames:
            return False
        return self.deadline_ns is None or time.monotonic_ns() < self.deadline_ns

    def before_frame(self, viewer: Viewer, on_frame=None) -> None:
        """Press this frame's scripted keys, then call on_frame(index, viewer)."""
        for key in self._keys.get(self.index, ()):
            viewer.handle_key(key)
        if on_frame is not None:
            on_frame(self.index, viewer)

    def after_frame(self) -> None:
        """Count the frame and sleep until the next one is due (never catching up)."""
        self.index += 1
        if not self.period_ns:
            return
        self.next_ns += self.period_ns
        delay = self.next_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)
        else:
            self.next_ns = time.monotonic_ns()  # fell behind: do not try to catch up


def save_png(path: Path, rgb_bottom_up: bytes, size: tuple[int, int]) -> Path:
    """Write an OpenGL RGB read-back (rows bottom to top) as a PNG."""
    from PIL import Image

    path = Path(path)
    if path.parent and not path.parent.exists():
        raise RigError(f"snapshot {path}: folder {path.parent} does not exist")
    image = Image.frombytes("RGB", size, rgb_bottom_up).transpose(Image.Transpose.FLIP_TOP_BOTTOM)
    image.save(path)
    return path


def run_viewer(
    character: Character,
    source,
    options: ViewOptions | None = None,
    *,
    offscreen: bool = False,
    playback=None,
    recorder=None,
    on_frame=None,
) -> dict:
    """Show `character` posed by `source` in a window (or offscreen with EGL) until closed or
    options.frames/exit_after; returns the stats dict (also written to options.stats).
    Raises DisplayError (window) when there is no display."""
    options = options or ViewOptions()
    if offscreen:
        from rig.view.offscreen import run_offscreen

        return run_offscreen(
            character, source, options, playback=playback, recorder=recorder, on_frame=on_frame
        )
    from rig.view.window import run_window

    return run_window(
        character, source, options, playback=playback, recorder=recorder, on_frame=on_frame
    )
