"""Headless viewing with EGL (no display needed): a fixed number of frames or seconds into an
offscreen framebuffer, with a PNG snapshot, an MP4 video (imageio-ffmpeg) and JSON stats.
Playback (a take, a character's clip) is frame-exact here: frame k shows position + k / fps.

Never mix with `rig.view.window` in one process (EGL and GLX contexts do not coexist).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.character import Character
from rig.errors import DisplayError, RigError
from rig.view.app import Viewer, ViewOptions
from rig.view.loop import FrameHook, FrameLoop, save_png

if TYPE_CHECKING:
    import moderngl

    from rig.view.contracts import FrameClock, Playback, PoseSource, Recorder


def create_egl_context():
    """A standalone OpenGL 3.3+ context through EGL (Mesa llvmpipe works); DisplayError saying
    what to install when EGL or Mesa is missing."""
    import moderngl

    try:
        # (moderngl-stubs type the backend settings as dicts; moderngl takes the name)
        return moderngl.create_standalone_context(require=330, backend="egl")  # type: ignore[arg-type]
    except Exception as exc:  # moderngl/glcontext raise plain Exceptions
        raise DisplayError(
            f"offscreen rendering needs EGL with OpenGL 3.3 ({exc}); install Mesa's EGL "
            "(e.g. apt install libegl1 libgl1-mesa-dri) or run with a display"
        ) from None


def gil_free_finish(ctx):
    """A glFinish that releases Python's GIL while llvmpipe finishes the frame (moderngl's
    ctx.finish holds it: the device driver's reader thread would stall for the whole frame
    and stamp its samples late). glFinish through ctypes (which drops the GIL around foreign
    calls), from eglGetProcAddress; ctx.finish if that is not available."""
    import ctypes

    try:
        egl = ctypes.CDLL("libEGL.so.1")
        egl.eglGetProcAddress.restype = ctypes.c_void_p
        egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
        address = egl.eglGetProcAddress(b"glFinish")
    except (OSError, AttributeError):
        address = None
    if not address:
        return ctx.finish
    return ctypes.CFUNCTYPE(None)(address)


class VideoWriter:
    """Frames (RGB, rows bottom-up as OpenGL reads them) into an H.264 MP4 via imageio-ffmpeg."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float) -> None:
        import imageio_ffmpeg

        self.path = Path(path)
        if not self.path.parent.exists():
            raise RigError(f"video {self.path}: folder {self.path.parent} does not exist")
        self._gen = imageio_ffmpeg.write_frames(
            str(self.path),
            size,
            fps=fps,
            pix_fmt_in="rgb24",
            quality=7,
            macro_block_size=1,
            output_params=["-vf", "vflip"],  # OpenGL rows are bottom-up
        )
        self._gen.send(None)

    def add(self, frame: bytes) -> None:
        self._gen.send(frame)

    def close(self) -> None:
        self._gen.close()


def run_offscreen(
    character: Character,
    source: PoseSource,
    options: ViewOptions,
    *,
    playback: Playback | None = None,
    recorder: Recorder | None = None,
    on_frame: FrameHook | None = None,
    ctx: moderngl.Context | None = None,
) -> dict[str, Any]:
    """Draw options.frames frames (or for options.exit_after seconds; 60 frames if neither) at
    options.size, paced to options.fps (None: 60; 0: as fast as possible). on_frame(i, viewer) is
    called before each frame (tests drive the simulated armature from it). Returns the stats.

    Playback is frame-exact when its frame clock (`rig.view.contracts.FrameClock`) takes it
    (`use_frame_clock(fps)` returns True; then `sync()` before each frame, `advance_frame()`
    after it and `clock_ns()` as the source's "now"): frame k shows position + k * speed / fps whatever
    the wall clock does, unpaced, so a video or snapshot is the same in every run; the HUD
    then runs its timers on frames drawn and shows nothing measured on the wall clock."""
    own_ctx = ctx is None
    ctx = ctx or create_egl_context()
    width, height = options.size
    color = ctx.renderbuffer((width, height), 4)
    depth = ctx.depth_renderbuffer((width, height))
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    viewer = Viewer(ctx, character, source, options, playback=playback, recorder=recorder)
    finish = gil_free_finish(ctx)
    clock_fps = float(options.fps) if options.fps else 60.0  # None and 0: a 60 fps video
    frame_clock: FrameClock | None = None
    if playback is not None and playback.use_frame_clock(clock_fps):
        frame_clock = playback
    loop = FrameLoop(options, default_frames=60, paced=frame_clock is None)
    if frame_clock is not None:
        viewer.clock = lambda: loop.index / clock_fps
        viewer.source_clock_ns = frame_clock.clock_ns
        viewer.frame_exact_fps = clock_fps
    video_fps = clock_fps if frame_clock is not None else (loop.fps or 60.0)
    video = VideoWriter(options.video, (width, height), video_fps) if options.video else None
    try:
        while loop.running():
            loop.before_frame(viewer, on_frame)
            if viewer.quit_requested:
                break
            if frame_clock is not None:
                frame_clock.sync()  # this frame's samples are all in (after its keys)
            fbo.use()
            draw_ns = viewer.draw((width, height))
            finish()  # "drawn": the GPU (llvmpipe) has finished the frame
            viewer.frame_done(draw_ns)
            request = viewer.take_snapshot_request()
            if request is not None:
                viewer.snapshot_saved(save_png(request, fbo.read(components=3), (width, height)))
            if video is not None:
                video.add(fbo.read(components=3))
            loop.after_frame()
            if frame_clock is not None:
                frame_clock.advance_frame()
        if options.snapshot is not None:
            # One more frame, with the HUD's numbers brought up to date, for the picture (in
            # frame-exact playback: at the position the run ended at, the one it reports).
            if frame_clock is not None:
                frame_clock.sync()
            fbo.use()
            viewer.refresh_hud()
            viewer.draw((width, height))
            finish()
            viewer.snapshots.append(
                save_png(options.snapshot, fbo.read(components=3), (width, height))
            )
    finally:
        if video is not None:
            video.close()
    stats = viewer.write_stats(options.stats) if options.stats else viewer.stats_dict()
    viewer.release()
    for obj in (fbo, color, depth):
        obj.release()
    if own_ctx:
        ctx.release()
    return stats
