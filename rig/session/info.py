"""What a take holds (`rig session info`): duration, samples and their rate, sequence gaps,
topology changes, reboots, markers, the device, the recorded settings' problems, its health.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from device.recording import Recovery, SessionError, Take, TakeDecoder, TakeSegment
from rig.session.settings import take_settings

__all__ = ["Gap", "SessionInfo", "format_info", "session_info"]


@dataclass(frozen=True)
class Gap:
    """A hole in the device's sequence numbers: `missing` samples after `after_sequence`."""

    time_s: float
    after_sequence: int
    missing: int


@dataclass(kw_only=True)
class SessionInfo:
    """What `session_info` found in a take (`to_json()` is `rig session info --json`)."""

    path: str
    duration_s: float
    frame_count: int
    sample_count: int
    sample_rate_hz: float
    gaps: list[Gap]
    lost_samples: int
    stale_samples: int
    topology_changes: list[dict[str, Any]]
    events: list[dict[str, Any]]
    reboots: list[dict[str, Any]]
    markers: list[dict[str, Any]]
    character: Any
    hello: dict[str, Any]
    file_bytes: int
    health: dict[str, Any]
    metadata: dict[str, Any] = field(default_factory=dict)
    # topic -> messages (the raw frames and the channels other MCAP tools show)
    channels: dict[str, int] = field(default_factory=dict)
    format_version: str = ""
    # recorded settings that are unusable (wrong type): what play and export leave out
    metadata_warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class _SequenceGaps:
    """The holes in the device's sequence numbers, from `TakeDecoder` pieces in order
    (`add(piece, start_ns)`; `gaps` then): a piece that continues a segment, or one after a
    topology change, continues the count; a reboot restarts the sequence (no loss)."""

    def __init__(self) -> None:
        self.gaps: list[Gap] = []
        self._previous: int | None = None  # the sequence of the last sample so far

    def add(self, piece: TakeSegment, start_ns: int) -> None:
        """The samples of `piece`; start_ns: the take's first sample (gap times from it)."""
        seq = piece.samples.sequence.astype(np.int64)
        t = piece.samples.host_time_ns
        if seq.size == 0:
            return
        if piece.after_reboot:
            self._previous = None  # the sequence restarted with the reboot: no loss to count
        if self._previous is not None:
            seq_all = np.concatenate([[self._previous], seq])
            t_all = np.concatenate([[t[0]], t])
        else:
            seq_all, t_all = seq, t
        step = (np.diff(seq_all) % (1 << 32)).astype(np.int64)
        for i in np.flatnonzero(step != 1):
            if step[i] == 0 or step[i] > (1 << 31):
                continue  # a repeat or a reboot (restart at 0), not a loss
            self.gaps.append(
                Gap(
                    time_s=round((int(t_all[i + 1]) - start_ns) / 1e9, 6),
                    after_sequence=int(seq_all[i]),
                    missing=int(step[i] - 1),
                )
            )
        self._previous = int(seq[-1])


def session_info(path: str | os.PathLike[str], progress: bool = False) -> SessionInfo:
    """Read a whole take and describe it (raises SessionError on an unreadable file)."""
    from rig.progress import Progress

    with Take.open(path) as take, Progress("reading", total=1.0, enabled=progress) as bar:
        # piece by piece (memory bounded by a chunk, however long the take)
        decoder = TakeDecoder(take, progress=lambda f: bar.update(completed=f))
        counter = _SequenceGaps()
        samples = 0
        for piece in decoder:
            assert decoder.first_sample_ns is not None  # set by the samples of any piece
            counter.add(piece, decoder.first_sample_ns)
            samples += len(piece.samples)
        decoded = decoder.decoded([])
        recovery = take.recovery
        if decoded.frame_count == 0 and not recovery.complete:
            raise SessionError(
                f"{path}: damaged before its first frame ({recovery.reason}); "
                "nothing of the take can be recovered"
            )
        decoded_error = ""
        duration = (decoded.end_ns - decoded.start_ns) / 1e9 if samples else 0.0
        rate = (samples - 1) / duration if samples > 1 and duration > 0 else 0.0
        gaps = counter.gaps
        hello: dict[str, Any] = {}
        if take.hello_frame is not None:
            from device.messages import decode_message, message_to_json

            try:
                hello = message_to_json(decode_message(take.hello_frame))
            except Exception:
                hello = {"frame": take.hello_frame.hex()}
        markers = [
            {"time_s": round((m.host_time_ns - decoded.start_ns) / 1e9, 6), "label": m.label}
            for m in take.markers()
        ]
        # reported, not logged: the report is where `rig session info` says what is wrong
        recorded = take_settings(take, log=False)
        problems = [recorded.character_error] if recorded.character_error else []
        problems += recorded.warnings
        return SessionInfo(
            path=str(path),
            duration_s=round(duration, 6),
            frame_count=decoded.frame_count,
            sample_count=samples,
            sample_rate_hz=round(rate, 3),
            gaps=gaps,
            lost_samples=sum(g.missing for g in gaps),
            stale_samples=decoded.stale_samples,
            topology_changes=[
                {
                    "time_s": round(max(0, t - decoded.start_ns) / 1e9, 6),
                    "generation": g,
                    "modules": m,
                    "channels": c,
                }
                for t, g, m, c in decoded.topology_changes
            ],
            events=[
                {"time_s": round((t - decoded.start_ns) / 1e9, 6), "event": e, "module_id": mid}
                for t, e, mid in decoded.events
            ],
            reboots=[{"time_s": round((t - decoded.start_ns) / 1e9, 6)} for t in decoded.reboots],
            markers=markers,
            character=take.metadata.get("character"),
            hello=hello,
            file_bytes=recovery.file_bytes,
            health=_health(recovery, decoded_error),
            metadata={k: v for k, v in take.metadata.items() if k != "character"},
            metadata_warnings=problems,
            channels=dict(take.message_counts),
            format_version=_format_version(take.metadata.get("recording")),
        )


def _format_version(recording: Any) -> str:
    """The take's format ("1": log_time the host clock; "2": the wall clock, see
    `device.recording.layout`); "1" when unrecorded."""
    if isinstance(recording, dict) and isinstance(recording.get("format_version"), str):
        return str(recording["format_version"])
    return "1"


def _health(recovery: Recovery, error: str) -> dict[str, Any]:
    if recovery.complete and not error:
        return {"status": "ok", "recovered": False}
    return {
        "status": "recovered",
        "recovered": True,
        "recovered_bytes": recovery.recovered_bytes,
        "file_bytes": recovery.file_bytes,
        "reason": error or recovery.reason,
    }


def format_info(info: SessionInfo) -> str:
    """A human-readable summary (what `rig session info` prints)."""
    lines = [
        f"session     {info.path}",
        f"duration    {info.duration_s:.3f} s",
        f"frames      {info.frame_count} ({info.sample_count} samples)",
        f"sample rate {info.sample_rate_hz:.1f} Hz",
    ]
    if info.hello:
        lines.append(
            "device      {} (serial {}, firmware {}.{}.{})".format(
                info.hello.get("device_name", "?"),
                info.hello.get("serial_number", "?"),
                info.hello.get("firmware_major", "?"),
                info.hello.get("firmware_minor", "?"),
                info.hello.get("firmware_patch", "?"),
            )
        )
    character = info.character
    if isinstance(character, dict):
        character = character.get("name") or character.get("path")
    if character is not None and not isinstance(character, str):
        character = "(unreadable record, see the metadata warnings)"
    lines.append(f"character   {character or '(not recorded: exports use the default)'}")
    lines.append(f"gaps        {len(info.gaps)} ({info.lost_samples} samples lost)")
    for gap in info.gaps[:20]:
        lines.append(
            f"  at {gap.time_s:10.3f} s: {gap.missing} missing after sequence {gap.after_sequence}"
        )
    if len(info.gaps) > 20:
        lines.append(f"  ... {len(info.gaps) - 20} more (see --json)")
    if info.stale_samples:
        lines.append(f"stale       {info.stale_samples} samples of another topology (dropped)")
    lines.append(f"topologies  {len(info.topology_changes)}")
    for change in info.topology_changes:
        lines.append(
            f"  at {change['time_s']:10.3f} s: generation {change['generation']}, "
            f"{change['modules']} modules, {change['channels']} channels"
        )
    for event in info.events:
        lines.append(
            f"  at {event['time_s']:10.3f} s: module 0x{event['module_id']:08X} {event['event']}"
        )
    lines.append(f"reboots     {len(info.reboots)}")
    for reboot in info.reboots:
        lines.append(
            f"  at {reboot['time_s']:10.3f} s: the device rebooted (new HELLO; sequence restarts)"
        )
    lines.append(f"markers     {len(info.markers)}")
    for marker in info.markers:
        lines.append(f"  at {marker['time_s']:10.3f} s: {marker['label']}")
    if info.channels:
        clock = "wall clock" if info.format_version != "1" else "host clock"
        lines.append(f"format      {info.format_version} (log time: the {clock})")
        lines.append(
            "channels    " + ", ".join(f"{t} {n}" for t, n in sorted(info.channels.items()))
        )
    for warning in info.metadata_warnings:
        lines.append(f"metadata    {warning}")
    health = info.health
    if health["recovered"]:
        lines.append(
            f"health      RECOVERED: {health['recovered_bytes']} of {health['file_bytes']} bytes "
            f"readable; {health['reason']}; play and export use what was recovered; "
            "`rig session repair` rewrites it with a summary and indexes"
        )
    else:
        lines.append(f"health      ok ({info.file_bytes} bytes, summary and indexes intact)")
    return "\n".join(lines)
