"""Replaying a take: `ReplayTransport` is one more `Transport`, so a replay runs the very same
driver, mapping and view as a live device.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from device.errors import ProtocolError
from device.framing import FrameDecoder, encode_frame
from device.messages import (
    Ack,
    AckStatus,
    Hello,
    HelloRequest,
    MessageType,
    Ping,
    Pong,
    RequestTopology,
    SetRate,
    StartStream,
    StopStream,
    ZeroCalibrate,
    decode_message,
    decode_sample_fields,
    encode_message,
    message_type,
)
from device.recording.layout import SessionError
from device.recording.take import Take
from device.transport import TransportInfo

_SAMPLE = int(MessageType.SAMPLE)
_REPLIES = (int(MessageType.ACK), int(MessageType.PONG))  # answers to the recording host
_COMMANDS = (HelloRequest, StartStream, StopStream, SetRate, RequestTopology, ZeroCalibrate, Ping)


def _take_front(buffer: bytearray, max_bytes: int) -> bytes:
    """The first `max_bytes` bytes of `buffer` (all when shorter), removed from it."""
    out = bytes(buffer[:max_bytes])
    del buffer[:max_bytes]
    return out


@dataclass
class _ReplayState:
    streaming: bool = False
    paused: bool = False
    finished: bool = False
    position_ns: int = 0  # relative to take.start_ns
    clock_origin: float = 0.0  # time.monotonic() when position_ns was last set while playing
    pending: bytearray = field(default_factory=bytearray)  # encoded stream frames due now
    replies: bytearray = field(default_factory=bytearray)  # answers to the host's commands


class ReplayTransport:
    """A `Transport` that plays a take back: the driver's handshake is answered with the
    recorded HELLO and the topology in force; once the driver sends START_STREAM the recorded
    frames are emitted (re-encoded exactly as received) at their recorded host times, scaled
    by `speed`. ACK and PONG frames of the recording (answers to the live host) and the
    handshake's HELLO are not replayed: the replay answers this host's commands itself. A
    HELLO after the first sample (the device rebooted mid-take) is replayed, so the driver
    sees the reboot as it did live.

    Playback control (the viewer's `playback=` controller): `paused`, `pause()`, `resume()`,
    `toggle_pause()`, `step(n)`, `seek(t_s)`, `speed`, `loop`, `position_s`, `duration_s`,
    `finished`. Seeking re-emits the topology in force at the target time, then the frames
    from there. `open()` after `close()` resumes where playback was (driver reconnects).
    """

    def __init__(
        self, path: str | os.PathLike[str], speed: float = 1.0, loop: bool = False
    ) -> None:
        self.path = Path(path)
        self.take = Take.open(self.path)
        if self.take.hello_frame is None:
            raise SessionError(
                f"{self.path}: the take holds no HELLO frame, so it cannot be replayed "
                "(record from before the device connects)"
            )
        if not self.take.topologies:
            raise SessionError(f"{self.path}: the take holds no complete topology to replay")
        try:
            hello = decode_message(self.take.hello_frame)
        except ProtocolError:
            hello = None  # the driver will say what is wrong with it
        self._serial = hello.serial_number if isinstance(hello, Hello) else ""
        self._decoder = FrameDecoder()
        self._speed = float(speed)
        if not self._speed > 0:
            raise SessionError(f"replay speed must be > 0 (got {speed})")
        self.loop = bool(loop)
        self._cond = threading.Condition()
        self._state = _ReplayState()
        self._cursor: Iterator[tuple[int, bytes]] | None = None
        self._next: tuple[int, bytes] | None = None  # next frame to emit (absolute time)
        self._open = False
        self._start_ns = self.take.start_ns
        self._end_ns = self.take.end_ns
        self._period_ns = self._estimate_period_ns()
        self._reset_cursor(0)
        self._state.pending.clear()

    # -- Transport --------------------------------------------------------------------------

    @property
    def info(self) -> TransportInfo:
        return TransportInfo(kind="replay", path=str(self.path), serial_number=self._serial)

    def open(self) -> None:
        with self._cond:
            self._open = True
            self._decoder = FrameDecoder()
            if self._state.streaming and not self._state.paused:
                self._state.clock_origin = time.monotonic()
            self._state.streaming = False  # the driver handshakes again after a reconnect

    def close(self) -> None:
        with self._cond:
            if self._state.streaming and not self._state.paused:
                self._state.position_ns = self._position_ns_locked()
            self._open = False
            self._state.pending.clear()
            self._state.replies.clear()
            self._cond.notify_all()

    def write(self, data: bytes) -> None:
        for payload in self._decoder.feed(bytes(data)):
            self._on_command(payload)

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while True:
                if self._state.replies:
                    return _take_front(self._state.replies, max_bytes)
                self._emit_due_locked(max_bytes)
                if self._state.pending:
                    return _take_front(self._state.pending, max_bytes)
                now = time.monotonic()
                remaining = deadline - now
                if remaining <= 0:
                    return b""
                wait = remaining
                due = self._next_due_monotonic_locked()
                if due is not None:
                    wait = min(wait, max(0.0, due - now))
                self._cond.wait(wait)

    def __enter__(self) -> ReplayTransport:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- playback controller ----------------------------------------------------------------

    @property
    def duration_s(self) -> float:
        return max(0.0, (self._end_ns - self._start_ns) / 1e9)

    @property
    def position_s(self) -> float:
        with self._cond:
            return self._position_ns_locked() / 1e9

    @property
    def paused(self) -> bool:
        return self._state.paused

    @property
    def finished(self) -> bool:
        return self._state.finished

    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = float(value)
        if not value > 0:
            raise SessionError(f"replay speed must be > 0 (got {value})")
        with self._cond:
            self._rebase_locked()
            self._speed = value
            self._cond.notify_all()

    def pause(self) -> None:
        with self._cond:
            if not self._state.paused:
                self._state.position_ns = self._position_ns_locked()
                self._state.paused = True
            self._cond.notify_all()

    def resume(self) -> None:
        with self._cond:
            if self._state.paused:
                self._state.paused = False
                self._state.clock_origin = time.monotonic()
            if self._state.finished:
                self._seek_locked(0)
            self._cond.notify_all()

    def toggle_pause(self) -> None:
        if self._state.paused:
            self.resume()
        else:
            self.pause()

    def step(self, n: int = 1) -> None:
        """Pause, then move by `n` samples: forward emits the next n samples now; backward
        seeks n sample periods back."""
        with self._cond:
            if not self._state.paused:
                self._state.position_ns = self._position_ns_locked()
                self._state.paused = True
            if n >= 0:
                emitted = 0
                while emitted < n and self._next is not None:
                    t, payload = self._next
                    self._queue_frame_locked(payload)
                    self._state.position_ns = t - self._start_ns
                    if message_type(payload) == _SAMPLE:
                        emitted += 1
                    self._advance_locked()
                # Also pass the non-sample frames up to the next sample (events, topology).
                while self._next is not None and message_type(self._next[1]) != _SAMPLE:
                    if self._next[0] - self._start_ns > self._state.position_ns:
                        break
                    self._queue_frame_locked(self._next[1])
                    self._advance_locked()
            else:
                # Half a period early: the first sample at or after it is n samples back.
                target = self._state.position_ns - (-n) * self._period_ns - self._period_ns // 2
                self._seek_locked(max(0, target))
                self.step_locked_one()
            self._cond.notify_all()

    def step_locked_one(self) -> None:
        """Emit the one sample at the (paused) position after a backward step."""
        while self._next is not None:
            t, payload = self._next
            self._queue_frame_locked(payload)
            self._state.position_ns = t - self._start_ns
            self._advance_locked()
            if message_type(payload) == _SAMPLE:
                break

    def seek(self, t_s: float) -> None:
        """Jump to `t_s` seconds from the start: re-emit the topology in force there, then the
        frames from there."""
        target = int(round(min(max(0.0, float(t_s)), self.duration_s) * 1e9))
        with self._cond:
            self._seek_locked(target)
            self._cond.notify_all()

    # -- internals --------------------------------------------------------------------------

    def _estimate_period_ns(self) -> int:
        times = []
        for t, payload in self.take.iter_frames(self._start_ns):
            if message_type(payload) == _SAMPLE:
                times.append(t)
                if len(times) >= 64:
                    break
        if len(times) >= 2:
            return max(1, int(np.median(np.diff(times))))
        return 1_000_000

    def _position_ns_locked(self) -> int:
        s = self._state
        if s.paused or not s.streaming or s.finished:
            return s.position_ns
        elapsed = (time.monotonic() - s.clock_origin) * 1e9 * self._speed
        return min(s.position_ns + int(elapsed), self._end_ns - self._start_ns)

    def _rebase_locked(self) -> None:
        self._state.position_ns = self._position_ns_locked()
        self._state.clock_origin = time.monotonic()

    def _next_due_monotonic_locked(self) -> float | None:
        s = self._state
        if self._next is None or s.paused or not s.streaming or not self._open:
            if s.streaming and not s.paused and self._next is None and self.loop:
                return time.monotonic()
            return None
        rel = (self._next[0] - self._start_ns - s.position_ns) / 1e9 / self._speed
        return s.clock_origin + rel

    def _reset_cursor(self, position_ns: int) -> None:
        self._cursor = self.take.iter_frames(self._start_ns + position_ns)
        self._next = None
        self._advance_locked()
        self._state.position_ns = position_ns
        self._state.clock_origin = time.monotonic()
        self._state.finished = self._next is None

    def _advance_locked(self) -> None:
        assert self._cursor is not None
        for t, payload in self._cursor:
            kind = message_type(payload)
            if kind in _REPLIES:
                continue  # answers to the recording host: the replay answers this host itself
            if t < self._start_ns and kind != _SAMPLE:
                continue  # the handshake (HELLO, topology): the replay answers it itself
            # A HELLO after the first sample is the device rebooting mid-take: it is replayed,
            # so the driver handles it as a live reboot (sequence restarts, new handshake).
            self._next = (t, payload)
            return
        self._next = None

    def _seek_locked(self, position_ns: int) -> None:
        self._state.pending.clear()
        self._reset_cursor(position_ns)
        topology = self.take.topology_at(self._start_ns + position_ns)
        if topology is not None and self._state.streaming:
            for payload in topology.frames:
                self._queue_frame_locked(payload)

    def _queue_frame_locked(self, payload: bytes) -> None:
        self._state.pending += encode_frame(payload)

    def _emit_due_locked(self, max_bytes: int) -> None:
        s = self._state
        if not s.streaming or not self._open or s.paused:
            return
        position = s.position_ns + int((time.monotonic() - s.clock_origin) * 1e9 * self._speed)
        limit = self._start_ns + position
        while self._next is not None and self._next[0] <= limit and len(s.pending) < max_bytes:
            self._queue_frame_locked(self._next[1])
            self._advance_locked()
        if self._next is None and not s.finished:
            if self.loop:
                self._seek_locked(0)
                s.clock_origin = time.monotonic()
            else:
                s.position_ns = self._end_ns - self._start_ns
                s.clock_origin = time.monotonic()
                s.finished = True

    def _reply(self, payload: bytes) -> None:
        self._state.replies += encode_frame(payload)

    def _ack(self, command: int, token: int, status: int = AckStatus.OK) -> None:
        self._reply(encode_message(Ack(command_type=command, token=token, status=status)))

    def _on_command(self, payload: bytes) -> None:
        try:
            command = decode_message(payload)
        except ProtocolError:
            return  # not a command this replay can answer (our driver sends none such)
        if not isinstance(command, _COMMANDS):
            return  # a device-to-host message: no command to answer
        kind, token = int(command.TYPE), command.token
        with self._cond:
            s = self._state
            if isinstance(command, HelloRequest):
                self._reply(self.take.hello_frame or b"")
                self._ack(kind, token)
            elif isinstance(command, RequestTopology):
                topology = self.take.topology_at(self._start_ns + s.position_ns)
                for frame in topology.frames if topology else ():
                    self._reply(frame)
                self._ack(kind, token)
            elif isinstance(command, StartStream):
                self._ack(kind, token)
                if not s.streaming:
                    s.streaming = True
                    s.clock_origin = time.monotonic()
            elif isinstance(command, StopStream | SetRate):
                self._ack(kind, token)  # a replay's rate is the recording's
            elif isinstance(command, Ping):
                pong = Pong(token=command.ping_token, device_time_us=self._device_time_us())
                self._reply(encode_message(pong))
                self._ack(kind, token)
            else:
                self._ack(kind, token, AckStatus.UNSUPPORTED)  # ZERO_CALIBRATE cannot change a take
            self._cond.notify_all()

    def _device_time_us(self) -> int:
        """The device time of the next sample due (what the recorded device's clock read)."""
        if self._next is not None:
            try:
                return decode_sample_fields(self._next[1])[1]
            except ProtocolError:
                pass  # not a SAMPLE
        return 0
