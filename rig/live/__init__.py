"""The live pipeline: device samples -> calibrated, filtered angles -> mapping -> IK pins ->
forward kinematics -> bone palette, once per displayed frame, never blocking.

    from rig.live import LivePipeline, close_device, open_device, sim_module_names

    driver, sim = open_device("mock")                 # or a port path, or "sim:SERIAL"
    live = LivePipeline(character, driver, module_names=sim_module_names(sim))
    try:
        frame = live.update()                         # call once per displayed frame
        renderer.upload_palette(frame.palette, frame.palette_dq)  # (J, 4, 4), (J, 8) float32
        hud_text = frame.status.state                 # frame.status.link_state: a LinkState
    finally:
        live.close()
        close_device(driver, sim)

Where each step runs:

- The driver's reader thread, for every sample (1 kHz): calibration offsets and the One Euro
  filter (`rig.live.stage`, the pipeline's sample listener). Filtering happens here, before
  the mapping, so the filter sees the device's rate.
- `update()`, once per frame: the newest filtered sample -> `rig.mapping.Mapping.apply` ->
  pins (`rig.live.pins`) -> FK and palette (`rig.kernels`). It reads what the reader
  published and drains `driver.events` with `get_nowait`; it does no I/O and no waiting.
  (One exception: a topology change that leaves a mapping-file override unused, or that the
  file no longer fits, logs one warning line, once, on the "rig.live" logger, which prints to
  stderr when logging is not configured.) FK, palette and dual quaternions are written into
  preallocated buffers, overwritten by the next update: `LiveFrame.copy()` keeps one.
- `pose_samples()`, over arrays of recorded samples (export, `rig.session`): the same sample
  step and the same posing, without a driver.

What the pipeline needs from a driver is `rig.live.contracts.LiveDriver`; the link state it
reports is `rig.live.status.LinkState`, with the HUD's text beside it.

- Mapping file: errors in the file itself (syntax, unknown key or bone, bad values) raise
  `ConfigError` naming the file, line and key when the pipeline is made; so does a file that
  does not fit the device connected then (e.g. 2 gains for a 1-axis module). If a later
  topology (a hot-plug) no longer fits it, the automatic mapping is used and the status
  warnings (and the log) say "mapping file ignored: ...".
- Topology change: the mapping is rebuilt (never patched), the calibration offsets re-read
  for the new channel layout, the filter reset. When modules were only unplugged (a limb or
  part of one), the remaining modules keep their bones (`Mapping(previous=...)`) and the
  bones the unplugged modules drove keep their last pose; `status.held_bones` lists them and
  the state is HOLDING ("streaming - holding last pose for N bones"). Plugging them back in
  registers afresh and those bones follow the device again.
- Device unplugged: the whole pose is held; UNPLUGGED ("unplugged - holding last pose");
  after the driver reconnects, RECONNECTING until a fresh sample arrives, then STREAMING.
- A sample the reader-side step fails on is counted (`status.sample_errors`), the first
  error logged once and shown as the first status warning; the pose holds meanwhile.
- Pins (`Pin`, `rig.live.pins`): effector joints held at model-space targets or on the
  floor, solved after the mapping. Defaults for a humanoid: both feet on the floor
  (enabled), both hands (disabled; enabling one without a target holds it where it is).
"""

from rig.live.connect import close_device, open_device, sim_module_names
from rig.live.contracts import LiveDriver
from rig.live.frames import LiveFrame, PosedFrames
from rig.live.pins import FLOOR, Pin, default_pins
from rig.live.pipeline import LivePipeline
from rig.live.status import LinkState, LiveStatus

__all__ = [
    "FLOOR",
    "LinkState",
    "LiveDriver",
    "LiveFrame",
    "LivePipeline",
    "LiveStatus",
    "Pin",
    "PosedFrames",
    "close_device",
    "default_pins",
    "open_device",
    "sim_module_names",
]
