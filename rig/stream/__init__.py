"""Live link: the pose leaves the `rig` process while the pipeline runs.

- `protocol` (firmware/STREAM.md's codec), `server` (`PoseStreamServer`: TCP, a version
  handshake, the skeleton first, per-client bounded queues), `publisher` (`PoseStreamSink`,
  `skeleton_info`), `client` (`PoseStreamClient`, for tools, tests and the Blender add-on).
- `vmc` (`VmcSender`: the Virtual Motion Capture protocol, OSC over UDP, Unity's axes).
- `destinations` (`--to` parsed: "blender", "tcp://HOST:PORT", "vmc://HOST:PORT"; a non-local
  address only when asked for) and `contracts` (`PoseSink`, `StreamPose`).

Every sink's `send` runs on the frame thread and never blocks.
"""
