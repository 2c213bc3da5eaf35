"""An in-process fake hub speaking PROTOCOL.md through the host codec, for driver tests.

It is not the firmware (that is `device.sim`, tested against the same vectors); it lets the
driver tests run without MicroPython and control every byte: static counts known in advance,
unplug/replug, hot plug, bit errors, another protocol version, a silent device, and a
hostile one (`sequence_fn`, `clock_fn`, `start_status`, `payload_filter`, `send_log`,
`announce`, `reboot`): random sequence numbers, a clock running backwards, a hub stuck
BUSY, invalid topologies, LOG floods, a HELLO of another version or serial mid-stream.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from device.errors import DisconnectedError, PortNotFoundError
from device.framing import FrameDecoder, encode_frame
from device.messages import (
    Ack,
    AckStatus,
    Attached,
    Detached,
    Hello,
    HelloRequest,
    Log,
    ModuleInfo,
    ModuleKind,
    Ping,
    Pong,
    PortInfo,
    RequestTopology,
    SampleMessage,
    SetRate,
    StartStream,
    StopStream,
    ZeroCalibrate,
    decode_message,
    encode_message,
)
from device.transport import TransportInfo
from tests.support.synth import IDENTITY_Q14, axis_info, hello, module_info, topology_messages

IDENTITY_PORT = PortInfo(rotation_q14=IDENTITY_Q14, offset_mm=(0, 50, 0))


def small_tree() -> list[ModuleInfo]:
    """hub(2 ports) -> [port 0: twist -> bend -> terminal, port 1: twist-universal-twist]."""
    one = (IDENTITY_PORT,)
    tut_axes = tuple(axis_info(a) for a in (1, 0, 2, 1))
    return reindexed(
        [
            module_info(0x100, ModuleKind.HUB, 0, 0xFF, (), (IDENTITY_PORT, IDENTITY_PORT)),
            module_info(0x201, ModuleKind.TWIST, 0x100, 0, (axis_info(1, 14, 100),), one),
            module_info(0x202, ModuleKind.BEND, 0x201, 0, (axis_info(0, 12, 4000, -1),), one),
            module_info(0x600, ModuleKind.TERMINAL, 0x202, 0, (), ()),
            module_info(0x401, ModuleKind.TWIST_UNIVERSAL_TWIST, 0x100, 1, tut_axes, one),
        ]
    )


def arm_subtree() -> list[ModuleInfo]:
    """A subtree to hot-plug on the TUT's port: bend -> twist."""
    return [
        module_info(0x701, ModuleKind.BEND, 0x401, 0, (axis_info(2, 14, 0),), (IDENTITY_PORT,)),
        module_info(0x702, ModuleKind.TWIST, 0x701, 0, (axis_info(1, 14, 0),), (IDENTITY_PORT,)),
    ]


def known_counts(channel_count: int, bits: int = 12) -> tuple[int, ...]:
    return tuple((1000 + 37 * i) % (1 << bits) for i in range(channel_count))


def reindexed(modules: list[ModuleInfo]) -> list[ModuleInfo]:
    """`modules` numbered in order (the hub reports a tree's modules by index)."""
    return [replace(m, index=i) for i, m in enumerate(modules)]


class FakeArmature:
    """A hub model; `transport()` returns a new connection to it (as after a replug)."""

    def __init__(
        self,
        serial_number: str = "FAKE-0001",
        protocol: tuple[int, int] = (1, 0),
        modules: list[ModuleInfo] | None = None,
        max_rate_hz: int = 1000,
        answer_hello: bool = True,
        seed: int = 1,
    ) -> None:
        self.serial_number = serial_number
        self.protocol = protocol
        self.modules = list(modules if modules is not None else small_tree())
        self.max_rate_hz = max_rate_hz
        self.answer_hello = answer_hello
        self.generation = 1
        self.sequence = 0
        self.rate_hz = 0
        self.streaming = False
        self.bit_error_rate = 0.0
        self.unplugged = False
        self.stalled_until = 0.0
        self.received: list[object] = []
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._out = bytearray()
        self._decoder = FrameDecoder()
        self._next_sample = 0.0
        self._boot = time.monotonic()
        self._rng = random.Random(seed)
        self._connection = 0
        self.sent_samples: list[SampleMessage] = []
        # Hostile behaviour (None: a well-behaved hub).
        self.sequence_fn: Callable[[int], int] | None = None  # n-th sample -> its sequence
        self.clock_fn: Callable[[int], int] | None = None  # true µs since boot -> reported µs
        self.start_status: AckStatus | None = None  # answer START_STREAM with this instead
        self.payload_filter: Callable[[bytes], bytes | None] | None = None  # before framing
        self._produced = 0

    # -- the device's state --------------------------------------------------------------

    @property
    def channel_count(self) -> int:
        return sum(len(m.axes) for m in self.modules)

    def counts(self) -> tuple[int, ...]:
        return known_counts(self.channel_count)

    def _now_us(self) -> int:
        us = int((time.monotonic() - self._boot) * 1e6)
        return us if self.clock_fn is None else self.clock_fn(us) & 0xFFFFFFFFFFFFFFFF

    def _emit(self, msg: object) -> None:
        payload = encode_message(msg)  # type: ignore[arg-type]
        if self.payload_filter is not None:
            payload = self.payload_filter(payload)
            if payload is None:
                return
        frame = encode_frame(payload)
        if self.bit_error_rate > 0.0:
            frame = bytearray(frame)
            for i in range(len(frame)):
                for b in range(8):
                    if self._rng.random() < self.bit_error_rate:
                        frame[i] ^= 1 << b
            frame = bytes(frame)
        self._out += frame
        self._cond.notify_all()

    def _emit_topology(self) -> None:
        for msg in topology_messages(self.modules, self.generation):
            self._emit(msg)

    def _hello(self) -> Hello:
        major, minor = self.protocol
        return hello(protocol_major=major, protocol_minor=minor, firmware_major=0,
                     firmware_minor=1, firmware_patch=0, hub_id=0x100,
                     max_rate_hz=self.max_rate_hz, serial_number=self.serial_number,
                     device_name="fake")  # fmt: skip

    def _handle(self, msg: object) -> None:
        self.received.append(msg)
        token = getattr(msg, "token", 0)
        status = AckStatus.OK
        if isinstance(msg, HelloRequest):
            if not self.answer_hello:
                return
            self._emit(self._hello())
        elif isinstance(msg, RequestTopology):
            self._emit_topology()
        elif isinstance(msg, StartStream) and self.start_status is not None:
            status = self.start_status
        elif isinstance(msg, StartStream | SetRate):
            if not 1 <= msg.rate_hz <= self.max_rate_hz:
                status = AckStatus.BAD_ARGUMENT
            else:
                self.rate_hz = msg.rate_hz
                if isinstance(msg, StartStream):
                    self.streaming = True
                    self._next_sample = time.monotonic()
        elif isinstance(msg, StopStream):
            self.streaming = False
        elif isinstance(msg, Ping):
            self._emit(Pong(token=msg.ping_token, device_time_us=self._now_us()))
        elif isinstance(msg, ZeroCalibrate):
            ids = [m.module_id for m in self.modules]
            if msg.module_id != 0xFFFFFFFF and msg.module_id not in ids:
                status = AckStatus.UNKNOWN_MODULE
            else:
                self._zero(msg.module_id)
        else:
            return
        self._emit(Ack(command_type=int(msg.TYPE), token=token, status=int(status)))
        if isinstance(msg, ZeroCalibrate) and status == AckStatus.OK:
            self.generation = (self.generation + 1) & 0xFFFF
            self._emit_topology()

    def _zero(self, module_id: int) -> None:
        """The modules' factory zero becomes the counts they read now (one or all: 0xFFFFFFFF)."""
        counts = self.counts()
        out, offset = [], 0
        for m in self.modules:
            axes = m.axes
            if module_id in (0xFFFFFFFF, m.module_id):
                axes = tuple(
                    replace(a, zero_counts=counts[offset + k]) for k, a in enumerate(m.axes)
                )
            out.append(replace(m, generation=0, axes=axes))
            offset += len(m.axes)
        self.modules = out

    def _produce_samples(self) -> None:
        if not self.streaming or self.rate_hz <= 0:
            return
        now = time.monotonic()
        if now < self.stalled_until:
            self._next_sample = now
            return
        period = 1.0 / self.rate_hz
        n = 0
        while self._next_sample <= now and n < 200:
            c = self.channel_count
            sequence = self.sequence
            if self.sequence_fn is not None:
                sequence = self.sequence_fn(self._produced) & 0xFFFFFFFF
            self._produced += 1
            msg = SampleMessage(
                sequence=sequence,
                device_time_us=self._now_us(),
                topology_generation=self.generation,
                flags=0,
                counts=self.counts(),
                faults=tuple(i == 0 for i in range(c)),
            )
            self.sent_samples.append(msg)
            self._emit(msg)
            self.sequence = (self.sequence + 1) & 0xFFFFFFFF
            self._next_sample += period
            n += 1
        if n == 200:
            self._next_sample = now

    # -- test controls -------------------------------------------------------------------

    def unplug(self) -> None:
        with self._cond:
            self.unplugged = True
            self.streaming = False
            self._out.clear()
            self._cond.notify_all()

    def replug(self) -> None:
        with self._cond:
            self.unplugged = False
            self._connection += 1
            self._emit(self._hello())  # unsolicited HELLO after USB connection

    def send_log(self, level: int, text: str, count: int = 1) -> None:
        """`count` LOG messages (a flood, for count in the thousands)."""
        with self._cond:
            for _ in range(count):
                self._emit(Log(level=level, text=text))

    def announce(
        self, serial_number: str | None = None, protocol: tuple[int, int] | None = None
    ) -> None:
        """An unsolicited HELLO with a new serial number and/or protocol version, which the
        device keeps from now on (as after a firmware update or another hub on the port)."""
        with self._cond:
            if serial_number is not None:
                self.serial_number = serial_number
            if protocol is not None:
                self.protocol = protocol
            self._emit(self._hello())

    def reboot(self) -> None:
        """Reset without a USB disconnect: sequence and clock restart, then a HELLO."""
        with self._cond:
            self.streaming = False
            self.sequence = 0
            self._produced = 0
            self._boot = time.monotonic()
            self._emit(self._hello())

    def stall(self, seconds: float) -> None:
        with self._cond:
            self.stalled_until = time.monotonic() + seconds

    def attach(self, subtree: list[ModuleInfo]) -> None:
        with self._cond:
            root = subtree[0]
            parent_index = next(
                i for i, m in enumerate(self.modules) if m.module_id == root.parent_id
            )
            insert_at = parent_index + 1
            self.modules[insert_at:insert_at] = subtree
            self.modules = reindexed([replace(m, generation=0) for m in self.modules])
            self.generation = (self.generation + 1) & 0xFFFF
            self._emit(
                Attached(
                    generation=self.generation,
                    module_id=root.module_id,
                    parent_id=root.parent_id,
                    parent_port=root.parent_port,
                    subtree_size=len(subtree),
                )
            )
            self._emit_topology()

    def detach(self, module_ids: set[int]) -> None:
        with self._cond:
            removed = [m for m in self.modules if m.module_id in module_ids]
            kept = [m for m in self.modules if m.module_id not in module_ids]
            self.modules = reindexed([replace(m, generation=0) for m in kept])
            self.generation = (self.generation + 1) & 0xFFFF
            root = removed[0]
            self._emit(
                Detached(
                    generation=self.generation,
                    module_id=root.module_id,
                    parent_id=root.parent_id,
                    parent_port=root.parent_port,
                    subtree_size=len(removed),
                )
            )
            self._emit_topology()

    def inject(self, raw: bytes) -> None:
        with self._cond:
            self._out += raw
            self._cond.notify_all()

    def transport(self) -> FakeTransport:
        return FakeTransport(self)

    # -- the host side of the wire --------------------------------------------------------

    def host_write(self, data: bytes, connection: int) -> None:
        with self._cond:
            if self.unplugged or connection != self._connection:
                raise DisconnectedError("fake: unplugged")
            for payload in self._decoder.feed(data):
                try:
                    msg = decode_message(payload)
                except Exception:  # noqa: BLE001  the device ignores malformed frames
                    continue
                self._handle(msg)

    def host_read(self, max_bytes: int, timeout_s: float, connection: int) -> bytes:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self.unplugged or connection != self._connection:
                    raise DisconnectedError("fake: unplugged")
                self._produce_samples()
                if self._out:
                    data = bytes(self._out[:max_bytes])
                    del self._out[:max_bytes]
                    return data
                left = deadline - time.monotonic()
                if left <= 0:
                    return b""
                wait = left
                if self.streaming and self.rate_hz:
                    wait = min(left, max(0.0, self._next_sample - time.monotonic()) + 1e-4)
                self._cond.wait(wait)


class FakeTransport:
    def __init__(self, device: FakeArmature) -> None:
        self.device = device
        self.connection = -1
        self.opened = False

    @property
    def info(self) -> TransportInfo:
        return TransportInfo("fake", f"fake:{self.device.serial_number}", self.device.serial_number)

    def open(self) -> None:
        with self.device._cond:
            if self.device.unplugged:
                raise PortNotFoundError("fake: not plugged in")
            self.connection = self.device._connection
            self.opened = True

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        return self.device.host_read(max_bytes, timeout_s, self.connection)

    def write(self, data: bytes) -> None:
        self.device.host_write(data, self.connection)

    def close(self) -> None:
        self.opened = False


class FakeHidDevice:
    """hidapi's `hid.device` API over a FakeArmature: 64-byte reports, `length || data`.

    Like real hidapi, `read(n, timeout_ms=0)` would block forever: here it fails the test."""

    def __init__(self, device: FakeArmature) -> None:
        self.device = device
        self.connection = device._connection
        self.opened_path: bytes | None = None
        self.written_reports: list[bytes] = []
        self.closed = False

    def open_path(self, path: bytes) -> None:
        self.opened_path = path
        self.connection = self.device._connection

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        if timeout_ms <= 0:
            raise AssertionError("hid read with timeout_ms <= 0 blocks forever in real hidapi")
        try:
            data = self.device.host_read(63, timeout_ms / 1000.0, self.connection)
        except DisconnectedError:
            raise OSError("read error") from None
        if not data:
            return []
        report = bytes([len(data)]) + data + bytes(63 - len(data))
        return list(report[:max_length])

    def write(self, data: bytes | list[int]) -> int:
        data = bytes(data)
        assert data[0] == 0 and len(data) == 65, "report ID 0 + 64-byte report"
        report = data[1:]
        self.written_reports.append(report)
        length = report[0]
        try:
            self.device.host_write(report[1 : 1 + length], self.connection)
        except DisconnectedError:
            return -1
        return len(data)

    def close(self) -> None:
        self.closed = True


class PtyBridge:
    """Serves a FakeArmature on the master side of a real pseudo-terminal (`.port`)."""

    def __init__(self, device: FakeArmature) -> None:
        import os
        import tty

        self.device = device
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        os.close(slave)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._to_host, daemon=True),
            threading.Thread(target=self._to_device, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _to_host(self) -> None:
        import os

        while not self._stop.is_set():
            try:
                data = self.device.host_read(4096, 0.05, self.device._connection)
            except DisconnectedError:
                time.sleep(0.01)
                continue
            if data:
                try:
                    os.write(self.master, data)
                except OSError:
                    time.sleep(0.01)

    def _to_device(self) -> None:
        import os
        import select

        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.05)
                if ready:
                    data = os.read(self.master, 4096)
                    self.device.host_write(data, self.device._connection)
            except (OSError, DisconnectedError):
                time.sleep(0.01)

    def close(self) -> None:
        import os

        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        try:
            os.close(self.master)
        except OSError:
            pass
