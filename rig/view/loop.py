"""What the window (`rig.view.window`) and the offscreen loop (`rig.view.offscreen`) share
around `Viewer.draw`: `FrameLoop` (scripted keys, the end of the run, the frame-rate cap) and
`save_png` (a snapshot from an OpenGL read-back).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from rig.errors import RigError

if TYPE_CHECKING:
    from rig.view.app import Viewer, ViewOptions

FrameHook = Callable[[int, "Viewer"], None]  # on_frame(frame index, viewer), before each frame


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

    def before_frame(self, viewer: Viewer, on_frame: FrameHook | None = None) -> None:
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
