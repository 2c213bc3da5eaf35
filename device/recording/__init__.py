"""Sessions on disk: record the driver's raw frames into MCAP, read takes back (with recovery),
decode them, repair them, and replay a take through the very same `Driver` as a live device.

    layout   the file layout (MCAP topics, records) and `SessionError`
    writer   `SessionWriter` (one take)
    recorder `SessionRecorder` (the driver's frame listener, a writer thread)
    viewer_channels  the joints and topology channels (JSON, with schemas) for Foxglove
    take     `Take`: reading a take lazily, recovering an unfinished one
    decode   `decode_take` / `TakeDecoder`: topologies and samples, as the driver saw them
    repair   `repair_take`: an unfinished take rewritten with a summary
    replay   `ReplayTransport`: a take as a `Transport`

This package is part of `device/` and imports nothing of `rig/`; the names below are its API.
"""

from device.recording.decode import (
    DecodedTake,
    RecordedSamples,
    TakeDecoder,
    TakeSegment,
    decode_sample_payloads,
    decode_take,
    recorded_sample_rate_hz,
)
from device.recording.layout import (
    FORMAT_VERSION,
    FRAME_ENCODING,
    FRAMES_TOPIC,
    HOST_CLOCK_FORMAT_VERSION,
    MARKERS_TOPIC,
    PROFILE,
    SessionError,
)
from device.recording.recorder import FrameSource, RecorderStats, SessionRecorder
from device.recording.repair import RepairResult, repair_take, repaired_path
from device.recording.replay import ReplayTransport
from device.recording.take import Marker, RecordedTopology, Recovery, Take
from device.recording.writer import ChannelSpec, SessionWriter

__all__ = [
    "FORMAT_VERSION",
    "HOST_CLOCK_FORMAT_VERSION",
    "FRAMES_TOPIC",
    "FRAME_ENCODING",
    "MARKERS_TOPIC",
    "PROFILE",
    "ChannelSpec",
    "DecodedTake",
    "FrameSource",
    "Marker",
    "RecordedSamples",
    "RecordedTopology",
    "RecorderStats",
    "Recovery",
    "RepairResult",
    "ReplayTransport",
    "SessionError",
    "SessionRecorder",
    "SessionWriter",
    "Take",
    "TakeDecoder",
    "TakeSegment",
    "decode_sample_payloads",
    "decode_take",
    "recorded_sample_rate_hz",
    "repair_take",
    "repaired_path",
]
