"""Recorded sessions on the character side. A take (device.recording) holds the raw frames;
`device.recording.decode_take` turns them into topologies and samples; this package turns
those into what the live pipeline showed, and describes and exports them.

    settings.py   the take's recorded rig settings, checked in one place (`take_settings`),
                  as LivePipeline arguments (`live_settings`, `recorded_ik`)
    metadata.py   the settings and attachments a take is recorded with (`recorded_metadata`)
    recorder.py   the viewer's recorder hook (`live_recorder`, the R key; `live_skeleton_hook`)
    character.py  the character a take is exported or replayed with (`load_take_character`)
    poses.py      channel columns, frame times and the poses at them (`TakePoser`: block by
                  block, through `LivePipeline.pose_samples`: the live pipeline's own code
                  path; `take_poses`: a decoded take, whole)
    export.py     BVH, glTF/GLB and CSV (`export_take`), written block by block
    info.py       `rig session info` (`session_info`, `format_info`)
"""

from rig.session.character import load_take_character
from rig.session.export import ExportResult, describe_export, export_take, parse_trim
from rig.session.info import Gap, SessionInfo, format_info, session_info
from rig.session.metadata import recorded_attachments, recorded_metadata
from rig.session.poses import (
    PosedBlock,
    TakePoser,
    TakePoses,
    channel_names,
    frame_times_ns,
    resample_angles,
    take_channels,
    take_poses,
)
from rig.session.recorder import live_recorder, live_skeleton_hook, take_path_factory
from rig.session.settings import TakeSettings, live_settings, recorded_ik, take_settings

__all__ = [
    "ExportResult",
    "Gap",
    "PosedBlock",
    "SessionInfo",
    "TakePoser",
    "TakePoses",
    "TakeSettings",
    "channel_names",
    "describe_export",
    "export_take",
    "format_info",
    "frame_times_ns",
    "live_recorder",
    "live_skeleton_hook",
    "live_settings",
    "load_take_character",
    "parse_trim",
    "recorded_attachments",
    "recorded_ik",
    "recorded_metadata",
    "resample_angles",
    "session_info",
    "take_channels",
    "take_path_factory",
    "take_poses",
    "take_settings",
]
