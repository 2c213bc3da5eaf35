"""The armature driver: one reader per hub that turns bytes into samples.

    with Driver("/dev/ttyACM0") as driver:          # or a Transport, or a transport factory
        sample = driver.latest()                     # never blocks; None before the first one
        for sample in driver.samples(timeout=1.0):   # every sample, in order
            ...

All reading happens on the reader: the handshake (PROTOCOL.md section 3), topology assembly
(section 5), the stream, PING clock synchronisation, and reconnecting after the device goes
away (found again by its USB serial number, since the port name may change). The
application thread only reads `latest()`, iterates `samples()`, drains `events` and sends
commands (`set_rate`, `zero_calibrate`), which wait for the device's ACK.

Where the reader runs. For a port the reader can open itself (a path, "hid:SERIAL", a
`device.reader.PortProvider`) it runs in its own process (`device.reader`, Linux): a Driver
there with reader="thread" reads everything available per wake-up, stamps it
(time.monotonic_ns(), one clock for every process), decodes each read's samples in one batch
and publishes them through a shared-memory ring; the consumer thread of this Driver drains
the ring and calls the listeners. A GIL held here (a draw call) then delays the listeners,
never the samples' `host_time_ns`. A reader process that dies is reported like an unplug
(Disconnected, then Reconnected from a new reader process). For a Transport object or a
factory (a replay, the tests' fakes), which cannot cross to another process, the reader is a
thread of this process. The state machine below is the same code in both.

Nothing the device sends can make the driver grow without bound or flood the host: `events`
keeps the newest EVENT_QUEUE_MAX events (an application that never drains it loses the
oldest, counted in `LinkStats.events_dropped`); the device's LOG lines reach the log (and
`events`) at most LOG_LINES_PER_S a second, the rest counted in `LinkStats.log_suppressed`;
sequence jumps no lost samples can explain count as `resyncs`, not as drops, and impossible
latencies (a device clock that steps back or runs wild) are left out of the percentiles and
counted in `latency_rejected`.

Listeners run on the reader thread and must be quick: `add_sample_listener(fn(Sample))`,
`add_frame_listener(fn(payload: bytes, host_time_ns: int))`. The frame listener receives
every frame that passed the framing checks (COBS, length, CRC), as its payload (type byte +
body, without COBS, CRC and delimiter) exactly as received, before it is decoded, so a
recording holds the frames the driver saw, including ones the decoder rejects later. A
listener that raises is counted (`LinkStats.listener_errors`), its first traceback logged,
and it keeps being called: one buggy listener neither stops the link nor the others.

What the driver delivers is in `device.records` (`Sample`, `LinkStats`) and
`device.events` (the events and their queue); its counters and clock sync are in
`device.link_stats`. This module is the connection state machine (connect, handshake,
stream, reconnect) and the reader loop around it, plus the few hooks through which a reader
process (device.reader.parent) sets that same state here; it is longer than 600 lines because
that state is shared by the handshake, the frame handlers and those hooks, which read clearer
side by side than spread over modules that would all reach into one object.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any, Literal, Protocol

import numpy as np

from device.errors import (
    DeviceBusyError,
    DeviceError,
    DisconnectedError,
    HandshakeError,
    PortNotFoundError,
    ProtocolError,
    ProtocolVersionError,
    TopologyError,
)
from device.events import (
    ButtonPressed,
    Connected,
    DeviceEvent,
    DeviceLog,
    Disconnected,
    EventQueue,
    Reconnected,
    TopologyChanged,
)
from device.framing import FrameDecoder, encode_frame
from device.link_stats import ClockSync, LinkCounters, LogLimiter
from device.messages import (
    ALL_MODULES,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    TOPOLOGY_TYPE_BYTES,
    Ack,
    AckStatus,
    Attached,
    Button,
    Detached,
    Hello,
    HelloRequest,
    Log,
    Message,
    MessageType,
    ModuleInfo,
    Ping,
    Pong,
    RequestTopology,
    SetRate,
    StartStream,
    StopStream,
    TopologyBegin,
    TopologyEnd,
    ZeroCalibrate,
    decode_message,
    decode_sample_fields,
    decode_samples_of_layout,
    encode_message,
    message_type,
    sample_payload_size,
)
from device.messages.samples import SAMPLE_HEAD
from device.reader.parent import ProcessReader, ReaderHooks, process_reader_available
from device.reader.wire import PortProvider, ReaderConfig, ReaderState, Resume
from device.records import LinkStats, Sample, SampleBatch
from device.topology import Topology, TopologyAssembler
from device.transport import SerialTransport, Transport, TransportInfo

log = logging.getLogger("device.driver")

_SAMPLE = int(MessageType.SAMPLE)
_TOPOLOGY_TYPES = (TopologyBegin, ModuleInfo, TopologyEnd)
# Longest the reader leaves received bytes undecoded while decoding is paused (a frame's
# update takes ~1 ms; the cap keeps the link alive if the pausing thread never resumes).
PAUSE_MAX_S = 0.004
# Bytes asked of the transport per wake-up: everything a serial port has buffered (a 1 kHz
# stream of 31 channels is ~85 kB/s; after a stall the backlog is read in one go).
READ_MAX_BYTES = 65536
# From this many SAMPLEs in one read (a read after a pause, see read_interval_s) a batch sink
# gets them through one vectorised decode rather than a loop over the frames.
BATCH_DECODE_MIN = 8
# How long START_STREAM is retried while the device answers BUSY (a topology scan), and how
# often: the scan of a healthy armature ends within a few hundred milliseconds.
BUSY_RETRY_S = 0.1


class ReadSink(Protocol):
    """Where a driver puts each read's samples instead of delivering them one by one (a
    reader process's publisher, device.reader.child; see `Driver.set_read_sink`). All three
    run on the reader thread, in the order of the read's frames."""

    def on_sample_rows(
        self, rows: np.ndarray, topology: Topology, host_time_ns: int
    ) -> tuple[int, Sample | None]:
        """Publish the read's SAMPLE payloads, rows (N, L) uint8 (L: the payload size of the
        topology's channel count), all received at `host_time_ns`: decode and publish the
        leading rows that fit `topology` (its generation and channel count). Returns (how
        many, the newest of them as a Sample: the driver's `latest()`; None when none)."""
        ...

    def on_batch(self, batch: SampleBatch) -> None:
        """Publish samples the driver decoded itself (what `on_sample_rows` did not take)."""
        ...

    def on_read_done(self) -> None:
        """Everything of one read was handed over (one wake-up of the consumer per read)."""
        ...


class _BatchOnlySink:
    """A `ReadSink` over a plain batch callable (`Driver.set_batch_sink`): every sample goes
    through the driver's own decoding into `on_batch`."""

    def __init__(self, fn: Callable[[SampleBatch], None]) -> None:
        self.on_batch = fn

    def on_sample_rows(
        self, rows: np.ndarray, topology: Topology, host_time_ns: int
    ) -> tuple[int, Sample | None]:
        return 0, None

    def on_read_done(self) -> None:
        pass


def _version_advice(device_major: int) -> str:
    if device_major > PROTOCOL_MAJOR:
        return "update Tangible Rig on this computer (pip install -U tangible-rig)"
    return "update the hub's firmware (see firmware/README.md, 'Updating the firmware')"


def _provider_factory(provider: PortProvider) -> Callable[[], Transport]:
    """A transport factory for a PortProvider when the reader runs in a thread."""

    def transport() -> Transport:
        return SerialTransport(provider.lookup(), serial_number=provider.serial_number)

    return transport


# ---------------------------------------------------------------------------------------------
# The driver


class Driver:
    """Reader thread, handshake, topology, samples, stats and reconnection for one hub.

    `source` is an unopened `Transport`, a callable returning a new unopened Transport (used
    again for every reconnect), a string for `discovery.open_transport` ("/dev/ttyACM0",
    "hid:SERIAL"), or a `device.reader.PortProvider` (a serial port looked up anew on every
    connect, e.g. a simulator's pty). Without a factory, reconnecting finds the hub again by
    the serial number of its HELLO through `device.discovery`.

    Where the reader runs (`reader`). "process": in its own process (`device.reader`), which
    reads, timestamps and decodes and hands the samples over through shared memory, so a GIL
    held by this process (a draw call) delays neither their reading nor their `host_time_ns`;
    a reader process that dies is reported like an unplug and replaced. "thread": a thread of
    this process (what a Transport object or factory needs: it cannot cross to another
    process). "auto" (default): "process" for a string or a PortProvider where the platform
    has it (Linux), else "thread". Both run the same state machine below; in "process" the
    reader process runs it in a Driver of its own with reader="thread".

    `read_interval_s` (default 0: read as soon as bytes arrive): a pause after each read
    while streaming, so that each wake-up handles several samples (less CPU per sample);
    each sample is then stamped up to that much after it arrived.

    Threads. The reader thread (started by `start()`; with reader="process" the consumer
    thread that drains the reader process) is the only one that reads the transport (the
    rings), decodes, and writes the driver's state and counters; it calls the listeners.
    Any thread may call, at the same time as the reader runs: `latest()`, `topology`,
    `hello`, `info`, `connected`, `error`, `stats()`, `clock_offset_ns` (each reads one
    reference or int, swapped in whole by the reader), `samples()`, `events.get*()`,
    `add_/remove_sample_listener`, `add_/remove_frame_listener` (copy-on-write lists),
    `pause_decoding()` / `resume_decoding()`, and the commands `set_rate`,
    `zero_calibrate`, `request_topology` (they write to the transport and wait for the ACK
    the reader hands over; never call them from a listener, which runs on the reader and
    would wait for itself). `start()` and `stop()` belong to the thread that owns the driver.
    """

    def __init__(
        self,
        source: Transport | Callable[[], Transport] | str | PortProvider,
        rate_hz: int = 1000,
        reconnect: bool = True,
        *,
        handshake_timeout_s: float = 2.0,
        hello_interval_s: float = 0.2,
        topology_timeout_s: float = 3.0,
        command_timeout_s: float = 1.0,
        ping_interval_s: float = 1.0,
        silence_timeout_s: float | None = None,
        reconnect_timeout_s: float | None = None,
        reader: Literal["auto", "thread", "process"] = "auto",
        read_interval_s: float = 0.0,
    ) -> None:
        # First connection: the given transport, or one from the factory or the spec. Later
        # connections: the user's factory if there is one, else the hub found again by its
        # serial number (the port name may change), else the original transport or spec.
        self._spec: str | None = source if isinstance(source, str) else None
        self._factory: Callable[[], Transport] | None = None
        self._first: Transport | None = None
        self._provider: PortProvider | None = None
        if isinstance(source, str):
            pass
        elif isinstance(source, PortProvider):
            self._provider = source
        elif callable(source) and not isinstance(source, Transport):
            self._factory = source
        else:
            self._first = source
        self.placement = self._placement(reader)
        if self._provider is not None and self.placement == "thread":
            self._factory = _provider_factory(self._provider)
        self.rate_hz = int(rate_hz)
        self.reconnect = reconnect
        self.handshake_timeout_s = handshake_timeout_s
        self.hello_interval_s = hello_interval_s
        self.topology_timeout_s = topology_timeout_s
        self.command_timeout_s = command_timeout_s
        self.ping_interval_s = ping_interval_s
        self._silence_timeout_s = silence_timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        # While streaming, the pause after each read (0: read as soon as bytes arrive). More
        # samples per wake-up cost less CPU; each is stamped up to this much late.
        self.read_interval_s = float(read_interval_s)

        # Bounded (EventQueue): the oldest events go when an application never drains it.
        self.events = EventQueue()
        self._latest: Sample | None = None
        self._topology: Topology | None = None
        self._hello: Hello | None = None
        self._transport: Transport | None = None
        self._info: TransportInfo | None = None

        self._decoder = FrameDecoder()
        self._assembler = TopologyAssembler()
        self._clock = ClockSync()
        self._tokens = itertools.count(1)
        self._token_lock = threading.Lock()
        self._pending: dict[int, list[Any]] = {}  # token -> [threading.Event, status]
        self._pending_lock = threading.Lock()
        self._sample_listeners: list[Callable[[Sample], None]] = []
        self._frame_listeners: list[Callable[[bytes, int], None]] = []
        self._subscribers: list[queue.SimpleQueue[Sample]] = []
        self._listener_lock = threading.Lock()
        self._topology_cond = threading.Condition()

        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._connected = False

        # Counters (reader thread writes, stats() reads) and the LOG rate limit.
        self._counters = LinkCounters(self._clock)
        self._log_limit = LogLimiter(log)
        self._failed_listeners: set[object] = set()  # whose first traceback was logged
        self._topology_problem: str | None = None  # why the last topology was refused
        self._reconnect_gap: tuple[int, Sample | None] | None = None  # (disconnect ns, last)
        self._last_rx_ns = 0
        self._next_ping_ns = 0
        self._handshake_hello: Hello | None = None
        self._pending_reconnected: Reconnected | None = None
        self._expected_serial: str | None = None
        self._topology_received = False
        self._decoding = threading.Event()  # cleared by pause_decoding()
        self._decoding.set()
        # reader="process": the reader process and its consumer thread (None before start)
        self._process: ProcessReader | None = None
        self._settings: dict[str, float | None] = {
            "handshake_timeout_s": handshake_timeout_s,
            "hello_interval_s": hello_interval_s,
            "topology_timeout_s": topology_timeout_s,
            "command_timeout_s": command_timeout_s,
            "ping_interval_s": ping_interval_s,
            "silence_timeout_s": silence_timeout_s,
            "reconnect_timeout_s": reconnect_timeout_s,
            "read_interval_s": self.read_interval_s,
        }
        # Set by a reader process's publisher: each read's samples go there in one batch
        # instead of one Sample per listener call (see set_read_sink).
        self._read_sink: ReadSink | None = None
        self._sample_size = (0, 0)  # (channel count, its SAMPLE payload size)

    def _placement(self, reader: str) -> Literal["thread", "process"]:
        """Where the reader runs for `reader` ("auto", "thread", "process") and the source."""
        if reader not in ("auto", "thread", "process"):
            raise ValueError(f"reader must be 'auto', 'thread' or 'process', not {reader!r}")
        portable = self._spec is not None or self._provider is not None
        if reader == "thread":
            return "thread"
        if reader == "process" and not portable:
            raise DeviceError(
                "reader='process' needs a port the reader process can open itself (a path, "
                "'hid:SERIAL' or a device.reader.PortProvider), not a Transport object or "
                "factory; pass one of those, or use reader='thread'"
            )
        if portable and not process_reader_available():
            if reader == "process":
                raise DeviceError(
                    "this platform cannot run the armature reader in its own process (it "
                    "needs Linux's memfd_create); use reader='thread'"
                )
            log.info("armature reader: in a thread (no reader process on this platform)")
            return "thread"
        return "process" if portable else "thread"

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self, timeout_s: float | None = None) -> Driver:
        """Open, handshake and start streaming on the reader thread; returns once streaming.

        Raises what the first connection attempt raised (PortNotFoundError, PortBusyError,
        HandshakeError, ProtocolVersionError, ...)."""
        if self._thread is not None or self._process is not None:
            return self
        self._stop.clear()
        self._ready.clear()
        self._error = None
        limit = (
            timeout_s
            if timeout_s is not None
            else (
                self.handshake_timeout_s
                + self.topology_timeout_s
                + 2 * self.command_timeout_s
                + 2.0
            )
        )
        if self.placement == "process":
            return self._start_process(limit + 5.0)  # + the reader process's start-up
        self._thread = threading.Thread(target=self._run, name="armature-reader", daemon=True)
        self._thread.start()
        if not self._ready.wait(limit):
            self.stop()
            raise HandshakeError(f"{self._describe()}: the armature did not start streaming")
        if self._error is not None:
            error = self._error
            self.stop()
            raise error
        return self

    def resume(
        self, hello: Hello | None, topology: Topology | None, last: Sample | None, lost_at_ns: int
    ) -> None:
        """Start the reader thread as if reconnecting after a loss at `lost_at_ns`
        (time.monotonic_ns()) to the hub of `hello`, with `topology` in force and `last`
        the last sample delivered: a reader process replacing one that died (see
        device.reader). Does not wait; Reconnected follows the first sample."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._error = None
        self._hello = hello
        self._topology = topology
        self._latest = last
        self._reconnect_gap = (lost_at_ns, last)
        self._thread = threading.Thread(
            target=self._run, args=(False,), name="armature-reader", daemon=True
        )
        self._thread.start()

    @property
    def finished(self) -> bool:
        """True once the reader has given up for good (see `error`) or was stopped."""
        if self._process is not None:
            return self._error is not None
        thread = self._thread
        return thread is not None and not thread.is_alive()

    def stop(self) -> None:
        """Stop streaming, join the reader thread and close the transport (with a reader
        process: stop it, wait for it and free its shared memory)."""
        self._stop.set()
        process, self._process = self._process, None
        if process is not None:
            process.stop()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=3.0)
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()
        self._connected = False

    def __enter__(self) -> Driver:
        return self.start()

    @property
    def reader_pid(self) -> int | None:
        """The reader process's id (reader="process", while running), else None."""
        process = self._process
        return None if process is None else process.pid

    @property
    def consumer_wakeups(self) -> int | None:
        """How many times the consumer thread was woken to drain the reader process's rings
        (reader="process", while running; the reader process wakes it once per read that
        brought anything), else None."""
        process = self._process
        return None if process is None else process.wakeups

    # -- reader="process": the parent's side ----------------------------------------------

    def _start_process(self, limit_s: float) -> Driver:
        config = ReaderConfig(
            spec=self._spec,
            serial_number=None if self._provider is None else self._provider.serial_number,
            rate_hz=self.rate_hz,
            reconnect=self.reconnect,
            settings=dict(self._settings),
            frames=bool(self._frame_listeners),
        )
        hooks = ReaderHooks(
            deliver_sample=self._deliver_sample,
            deliver_frame=self._deliver_frame,
            adopt_state=self._adopt_state,
            put_event=self._put_forwarded_event,
            lost=self._reader_lost,
            ended=self._reader_ended,
            resume_state=self._resume_state,
            decoding=self._decoding,
            pause_max_s=PAUSE_MAX_S,
        )
        process = ProcessReader(config, self._provider, hooks)
        self._process = process
        try:
            process.start(limit_s)
        except DisconnectedError as exc:
            self.stop()
            raise HandshakeError(
                f"{self._describe()}: the armature did not start streaming: {exc}"
            ) from None
        except BaseException:
            self.stop()
            raise
        return self

    def _adopt_state(self, state: ReaderState) -> None:
        """Consumer thread: the reader process's state, each reference swapped in whole."""
        self._info = state.info
        self._hello = state.hello
        if state.topology is not None and state.topology is not self._topology:
            with self._topology_cond:
                self._topology = state.topology
                self._topology_cond.notify_all()
        self._connected = state.connected

    def _put_forwarded_event(self, event: DeviceEvent) -> None:
        """Consumer thread: an event of the reader process (its LOG lines are logged here,
        where the application's logging is set up)."""
        if isinstance(event, DeviceLog):
            log.log(10 + 10 * event.level, "armature: %s", event.text)
        elif isinstance(event, Disconnected):  # should the reader process die meanwhile,
            self._reconnect_gap = (time.monotonic_ns(), self._latest)  # its successor's gap
        elif isinstance(event, Connected | Reconnected):
            self._reconnect_gap = None
        self.events.put(event)

    def _reader_lost(self, reason: str) -> None:
        """Consumer thread: the reader process died; reported like an unplug."""
        if self._connected:
            self._connected = False
            self._reconnect_gap = (time.monotonic_ns(), self._latest)
            self.events.put(Disconnected(reason))
        log.warning("armature: %s; starting a new reader process", reason)

    def _reader_ended(self, error: BaseException | None) -> None:
        """Consumer thread: the reader process gave up for good."""
        self._error = error or DisconnectedError(f"{self._describe()}: the armature reader ended")
        self._connected = False

    def _resume_state(self) -> Resume:
        latest = self._latest
        gap = self._reconnect_gap
        return Resume(
            hello=self._hello,
            topology=self._topology,
            last_sample=None
            if latest is None
            else (latest.sequence, latest.device_time_us, latest.host_time_ns),
            lost_at_ns=time.monotonic_ns() if gap is None else gap[0],
        )

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- what the application reads ----------------------------------------------------------

    def latest(self) -> Sample | None:
        """The newest sample (an immutable object swapped in by the reader); never blocks."""
        return self._latest

    def samples(self, timeout: float | None = 1.0) -> Iterator[Sample]:
        """Every sample from now on, in order; ends after `timeout` s without one."""
        q: queue.SimpleQueue[Sample] = queue.SimpleQueue()
        with self._listener_lock:
            self._subscribers = [*self._subscribers, q]
        try:
            while True:
                try:
                    yield q.get(timeout=timeout)
                except queue.Empty:
                    return
        finally:
            with self._listener_lock:
                self._subscribers = [s for s in self._subscribers if s is not q]

    @property
    def topology(self) -> Topology | None:
        return self._topology

    @property
    def hello(self) -> Hello | None:
        return self._hello

    @property
    def info(self) -> TransportInfo | None:
        return self._info

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def error(self) -> BaseException | None:
        """Why the reader thread gave up (reconnect disabled or impossible), else None."""
        return self._error

    # Listener lists are copied on write under a lock (two threads adding at once keep both);
    # the reader iterates whichever list it read, without the lock.

    def add_sample_listener(self, fn: Callable[[Sample], None]) -> None:
        with self._listener_lock:
            self._sample_listeners = [*self._sample_listeners, fn]

    def remove_sample_listener(self, fn: Callable[[Sample], None]) -> None:
        with self._listener_lock:
            self._sample_listeners = [f for f in self._sample_listeners if f is not fn]

    def add_frame_listener(self, fn: Callable[[bytes, int], None]) -> None:
        with self._listener_lock:
            self._frame_listeners = [*self._frame_listeners, fn]
        process = self._process
        if process is not None:
            process.set_frames(True)  # the reader process copies frames only when wanted

    def remove_frame_listener(self, fn: Callable[[bytes, int], None]) -> None:
        with self._listener_lock:
            self._frame_listeners = [f for f in self._frame_listeners if f is not fn]
            wanted = bool(self._frame_listeners)
        process = self._process
        if process is not None:
            process.set_frames(wanted)

    def set_batch_sink(self, sink: Callable[[SampleBatch], None] | None) -> None:
        """Deliver each read's samples to `sink(SampleBatch)` (on the reader thread) instead of
        building one Sample per sample for the listeners and `samples()` (`latest()` is still
        kept). Set before start()."""
        self._read_sink = None if sink is None else _BatchOnlySink(sink)

    def set_read_sink(self, sink: ReadSink | None) -> None:
        """Hand each read's samples to `sink` (on the reader thread) instead of delivering
        them one by one: its SAMPLE payloads as rows, which the sink decodes in one call, and
        whatever else in `SampleBatch`es; then `on_read_done()` once. `latest()` is still
        kept; listeners and `samples()` get nothing. A reader process publishing into shared
        memory (device.reader.child). Set before start()."""
        self._read_sink = sink

    def pause_decoding(self) -> None:
        """Until resume_decoding() (at most PAUSE_MAX_S), the reader thread stamps the bytes it
        receives with their arrival time but decodes them only afterwards. For a frame loop:
        numpy's indexing releases the GIL, and each release would otherwise hand the GIL to
        the reader for its ~0.2 ms of per-sample Python, in the middle of the frame's update.
        Samples arriving meanwhile are too late for that frame anyway; none are lost."""
        self._decoding.clear()

    def resume_decoding(self) -> None:
        """End pause_decoding(): the reader decodes what arrived meanwhile."""
        self._decoding.set()

    def stats(self) -> LinkStats:
        """The link's counters now (any thread). With a reader process: its counters (a
        round trip of a fraction of a millisecond), with this process's listener errors and
        events dropped, and the ring overflow and reader restarts."""
        process = self._process
        if process is not None:
            remote = process.stats()
            if remote is not None:
                return replace(
                    remote,
                    connected=self._connected,
                    listener_errors=remote.listener_errors + self._counters.listener_errors,
                    events_dropped=self.events.dropped,
                )
        topology = self._topology
        return self._counters.snapshot(
            decoder=self._decoder,
            connected=self._connected,
            topology_generation=None if topology is None else topology.generation,
            log_suppressed=self._log_limit.suppressed,
            events_dropped=self.events.dropped,
            now_ns=time.monotonic_ns(),
        )

    @property
    def clock_offset_ns(self) -> int | None:
        """Device clock minus host clock (ns) from the fastest recent PING round trip, None
        before the first PONG: a sample's device time maps to host time as
        `device_time_us * 1000 - clock_offset_ns`."""
        process = self._process
        if process is not None:
            return process.clock_offset_ns
        return self._clock.offset_ns

    # -- commands (any thread) ---------------------------------------------------------------

    def set_rate(self, rate_hz: int) -> None:
        """Change the stream rate; raises DeviceError if the device refuses or does not ACK."""
        process = self._process
        if process is not None:
            process.call("set_rate", (int(rate_hz),), self.command_timeout_s + 2.0)
            self.rate_hz = int(rate_hz)
            return
        status = self._command(SetRate(token=self._token(), rate_hz=int(rate_hz)))
        if status == AckStatus.BAD_ARGUMENT:
            top = self._hello.max_rate_hz if self._hello else "?"
            raise DeviceError(
                f"{self._describe()}: rate {rate_hz} Hz refused; this hub allows 1..{top} Hz"
                " (over HID less for many channels, see PROTOCOL.md section 7)"
            )
        self._check_status(status, f"SET_RATE {rate_hz}")
        self.rate_hz = int(rate_hz)

    def zero_calibrate(self, module_id: int = ALL_MODULES, wait_topology: bool = True) -> Topology:
        """Store the current counts as zero for a module (default every module).

        Waits for the ACK and then (if `wait_topology`) for the topology of the new generation
        the device sends with the new calibration; returns the topology in use afterwards."""
        before = self._topology
        process = self._process
        if process is not None:
            args = (int(module_id), False)  # the new topology is waited for here
            process.call("zero_calibrate", args, self.command_timeout_s + 2.0)
        else:
            status = self._command(ZeroCalibrate(token=self._token(), module_id=int(module_id)))
            if status == AckStatus.UNKNOWN_MODULE:
                raise DeviceError(
                    f"{self._describe()}: no module 0x{module_id:08X} on the armature; "
                    "`rig monitor` lists the module ids"
                )
            self._check_status(status, "ZERO_CALIBRATE")
        if wait_topology:
            deadline = time.monotonic() + self.topology_timeout_s
            with self._topology_cond:
                while self._topology is before and time.monotonic() < deadline:
                    self._topology_cond.wait(0.05)
        return self._topology  # type: ignore[return-value]

    def request_topology(self) -> None:
        process = self._process
        if process is not None:
            process.call("request_topology", (), self.command_timeout_s + 2.0)
            return
        self._send(RequestTopology(token=self._token()))

    # -- internals: sending ------------------------------------------------------------------

    def _describe(self) -> str:
        if self._info is not None:
            return self._info.path
        if self._first is not None:
            try:
                return self._first.info.path
            except Exception:  # noqa: BLE001
                pass
        return "armature"

    def _token(self) -> int:
        with self._token_lock:
            return next(self._tokens) & 0xFFFF or next(self._tokens) & 0xFFFF

    def _send(self, msg: Message) -> None:
        transport = self._transport
        if transport is None:
            raise DisconnectedError(f"{self._describe()}: not connected")
        transport.write(encode_frame(encode_message(msg)))

    def _command(self, msg: SetRate | ZeroCalibrate) -> int:
        """Send a command and wait for its ACK; returns the ACK status."""
        entry: list[Any] = [threading.Event(), None]
        with self._pending_lock:
            self._pending[msg.token] = entry
        try:
            self._send(msg)
            if not entry[0].wait(self.command_timeout_s):
                raise DeviceError(
                    f"{self._describe()}: no answer to {msg.TYPE.name} within "
                    f"{self.command_timeout_s:g} s; check the connection (`rig monitor`)"
                )
            return int(entry[1])
        finally:
            with self._pending_lock:
                self._pending.pop(msg.token, None)

    def _check_status(self, status: int, what: str) -> None:
        if status == AckStatus.OK:
            return
        name = AckStatus(status).name if status in AckStatus._value2member_map_ else str(status)
        advices: dict[int, str] = {
            AckStatus.BUSY: "a topology scan is in progress; try again in a moment",
            AckStatus.UNSUPPORTED: "this firmware cannot do that; update it",
        }
        advice = advices.get(status, "see PROTOCOL.md section 2")
        raise DeviceError(f"{self._describe()}: {what} answered {name}: {advice}")

    # -- internals: the reader thread --------------------------------------------------------

    def _run(self, first: bool = True) -> None:
        while not self._stop.is_set():
            try:
                self._connect(first)
                first = False
                self._stream()
            except DisconnectedError as exc:
                if first:
                    self._fail(exc)
                    return
                self._on_disconnect(str(exc))
                if not self.reconnect:
                    self._error = exc
                    return
                if not self._reconnect_wait():
                    return
            except (ProtocolVersionError, TopologyError) as exc:
                self._error = exc  # before the event: a consumer woken by it finds the reason
                if self._connected:  # refused in the middle of a stream: say why it ended
                    self._on_disconnect(str(exc))
                self._fail(exc)
                return
            except DeviceError as exc:
                if first:
                    self._fail(exc)
                    return
                # Handshake failed while reconnecting (device still booting): try again.
                self._close_transport()
                if not self.reconnect or not self._reconnect_wait():
                    self._error = exc
                    return
            except Exception as exc:  # noqa: BLE001  never die silently on the reader thread
                log.exception("armature reader failed")
                self._fail(DeviceError(f"{self._describe()}: reader failed: {exc!r}"))
                return
        self._close_transport(stop_stream=True)

    def _fail(self, exc: BaseException) -> None:
        self._error = exc
        self._close_transport()
        self._connected = False
        self._ready.set()

    def _close_transport(self, stop_stream: bool = False) -> None:
        transport, self._transport = self._transport, None
        if transport is None:
            return
        if stop_stream:
            try:
                transport.write(encode_frame(encode_message(StopStream(token=self._token()))))
            except DeviceError:
                pass
        transport.close()

    def _on_disconnect(self, reason: str) -> None:
        was = self._connected
        self._connected = False
        self._close_transport()
        if was:
            self._reconnect_gap = (time.monotonic_ns(), self._latest)
            self.events.put(Disconnected(reason))
            log.info("armature disconnected: %s", reason)

    def _reconnect_wait(self) -> bool:
        """Sleep a little before the next attempt; False if stopping or out of time."""
        gap = self._reconnect_gap
        if self.reconnect_timeout_s is not None and gap is not None:
            if time.monotonic_ns() - gap[0] > self.reconnect_timeout_s * 1e9:
                self._error = DisconnectedError(
                    f"{self._describe()}: the armature did not come back within "
                    f"{self.reconnect_timeout_s:g} s"
                )
                return False
        return not self._stop.wait(0.1)

    def _new_transport(self, first: bool) -> Transport:
        from device.discovery import find_by_serial, open_transport, transport_for

        if first:
            if self._first is not None:
                return self._first
            if self._factory is not None:
                return self._factory()
            return open_transport(self._spec)  # type: ignore[arg-type]
        if self._factory is not None:
            return self._factory()
        serial = self._hello.serial_number if self._hello else None
        if serial:
            info = find_by_serial(serial)
            if info is not None:
                return transport_for(info)
        if self._spec is not None:
            return open_transport(self._spec)
        if self._first is not None:
            return self._first  # closed on disconnect; open() again
        raise PortNotFoundError(f"armature {serial!r} not connected")

    def _connect(self, first: bool) -> None:
        try:
            transport = self._new_transport(first)
            transport.open()
        except PortNotFoundError:
            if first:
                raise
            raise DisconnectedError("not back yet") from None
        self._transport = transport
        self._info = transport.info
        self._decoder.reset()
        self._assembler.reset()
        self._clock.reset()
        self._counters.new_stream()
        old_topology = self._topology
        self._expected_serial = None if first or self._hello is None else self._hello.serial_number
        self._handshake(transport)
        self._connected = True
        topology = self._topology
        assert topology is not None and self._hello is not None
        if first:
            self.events.put(Connected(transport.info, self._hello, topology))
            self._ready.set()
        else:
            self._counters.reconnects += 1
            if old_topology is not None and not old_topology.same_layout(topology):
                added, removed = old_topology.diff(topology)
                self.events.put(TopologyChanged(old_topology, topology, added, removed))
            pending, self._pending_reconnected = self._pending_reconnected, None
            if pending is not None:
                self.events.put(pending)

    def _pump(self, timeout_s: float) -> None:
        """Read once and handle whatever frames completed."""
        transport = self._transport
        if transport is None:
            raise DisconnectedError(f"{self._describe()}: not connected")
        data = transport.read(READ_MAX_BYTES, timeout_s)
        if not data:
            return
        now = time.monotonic_ns()
        self._last_rx_ns = now
        decoding = self._decoding
        if not decoding.is_set():
            decoding.wait(PAUSE_MAX_S)  # releases the GIL at once: see pause_decoding
        payloads = self._decoder.feed(data)
        if not payloads:
            return
        sink = self._read_sink
        if sink is not None:
            self._handle_batched(payloads, now, sink)
            sink.on_read_done()
            return
        frame_listeners = self._frame_listeners
        for payload in payloads:
            for fn in frame_listeners:
                try:
                    fn(payload, now)
                except Exception:  # noqa: BLE001  a listener bug must not stop the link
                    self._listener_failed(fn, "frame")
            # The type byte (PROTOCOL.md section 1; framing delivers no empty payload) picks
            # the handler: SAMPLEs take the allocation-light path, the rest decode_message.
            if payload[0] == _SAMPLE:
                self._on_sample(payload, now)
            else:
                self._on_message(payload, now)

    def _handle_batched(self, payloads: list[bytes], now: int, sink: ReadSink) -> None:
        """`_pump` with a read sink: frames to the frame listeners; a read of SAMPLEs only
        (the common case) as rows to the sink in one call; else each run of SAMPLEs between
        other messages as one batch, the others in order between them."""
        if self._frame_listeners:
            for payload in payloads:
                self._deliver_frame(payload, now)
        topology = self._topology
        if topology is not None and self._reconnect_gap is None:
            taken = self._publish_sample_rows(payloads, topology, now, sink)
            if taken == len(payloads):
                return
            payloads = payloads[taken:]
        run: list[bytes] = []
        for payload in payloads:
            if payload[0] == _SAMPLE:
                run.append(payload)
                continue
            if run:
                self._on_sample_batch(run, now, sink)
                run = []
            self._on_message(payload, now)
        if run:
            self._on_sample_batch(run, now, sink)

    def _listener_failed(self, fn: object, kind: str) -> None:
        """A listener raised (called in its `except`): count it, log its first traceback."""
        self._counters.listener_errors += 1
        if fn not in self._failed_listeners:
            self._failed_listeners.add(fn)
            log.exception(
                "%s listener %r failed (counted in LinkStats.listener_errors; "
                "later failures of it are not logged)",
                kind,
                fn,
            )

    def _handshake(self, transport: Transport) -> None:
        """HELLO (every 200 ms, 2 s), REQUEST_TOPOLOGY, START_STREAM; raises on failure."""
        transport.write(b"\x00")  # flush the device's partial frame
        self._handshake_hello = None  # self._hello keeps the last one: its serial finds the hub
        start = time.monotonic()
        next_request = start
        while self._handshake_hello is None:
            now = time.monotonic()
            if now - start > self.handshake_timeout_s:
                raise HandshakeError(
                    f"{transport.info.path}: no HELLO from the armature within "
                    f"{self.handshake_timeout_s:g} s; is this a Tangible Rig hub? Replug it, or "
                    "run `rig devices` to find the right port"
                )
            if now >= next_request:
                self._send(
                    HelloRequest(
                        token=self._token(),
                        host_protocol_major=PROTOCOL_MAJOR,
                        host_protocol_minor=PROTOCOL_MINOR,
                    )
                )
                next_request = now + self.hello_interval_s
            self._pump(0.02)
            if self._stop.is_set():
                raise DisconnectedError("stopping")
        hello = self._handshake_hello
        expected = self._expected_serial
        if expected and hello.serial_number != expected:
            if self._factory is None:
                # Found again by a port name that now belongs to another hub (a reused pty,
                # a stale listing): not ours, keep looking; never stream from it.
                raise DisconnectedError(
                    f"{transport.info.path}: hub {hello.serial_number!r} is not "
                    f"{expected!r}; still looking for it"
                )
            log.warning(
                "reconnected to a different hub (%s, was %s)", hello.serial_number, expected
            )
        if hello.protocol_major != PROTOCOL_MAJOR:
            raise ProtocolVersionError(
                f"{transport.info.path}: the armature speaks protocol "
                f"{hello.protocol_major}.{hello.protocol_minor}, this host speaks "
                f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}; {_version_advice(hello.protocol_major)}"
            )
        self._hello = hello
        self._request_topology_and_wait(transport)
        self._start_stream(transport)
        self._send_ping()

    def _request_topology_and_wait(self, transport: Transport) -> None:
        self._topology_received = False
        self._topology_problem = None
        self._assembler.problem = None
        start = time.monotonic()
        next_request = start
        while not self._topology_received:
            now = time.monotonic()
            if now - start > self.topology_timeout_s:
                problem = self._topology_problem or self._assembler.problem
                if problem is not None:
                    # The device did answer, with something unusable: say what, since
                    # replugging will not fix a module that reports nonsense.
                    raise HandshakeError(
                        f"{transport.info.path}: the armature sent an invalid topology: "
                        f"{problem}; check the module it names (reseat or replace it) and "
                        "its firmware, or replug the hub"
                    )
                raise HandshakeError(
                    f"{transport.info.path}: the armature sent no complete topology within "
                    f"{self.topology_timeout_s:g} s; replug it"
                )
            if now >= next_request:
                self._send(RequestTopology(token=self._token()))
                next_request = now + 0.5
            self._pump(0.02)
            if self._stop.is_set():
                raise DisconnectedError("stopping")

    def _start_stream(self, transport: Transport) -> None:
        """START_STREAM until ACKed: up to 3 unanswered tries; BUSY (the hub is scanning its
        module bus) is retried every BUSY_RETRY_S for 2 * command_timeout_s (start() allows
        for that), then reported as what it is."""
        unanswered = 0
        busy_since: float | None = None
        while True:
            token = self._token()
            entry: list[Any] = [threading.Event(), None]
            with self._pending_lock:
                self._pending[token] = entry
            try:
                self._send(StartStream(token=token, rate_hz=self.rate_hz))
                deadline = time.monotonic() + self.command_timeout_s
                while entry[1] is None and time.monotonic() < deadline:
                    self._pump(0.02)
            finally:
                with self._pending_lock:
                    self._pending.pop(token, None)
            status = entry[1]
            if status is None:
                unanswered += 1
                if unanswered >= 3:
                    break
                continue
            if status == AckStatus.BUSY:
                now = time.monotonic()
                if busy_since is None:
                    busy_since = now
                elif now - busy_since >= 2 * self.command_timeout_s:
                    raise DeviceBusyError(
                        f"{transport.info.path}: the armature answered BUSY to START_STREAM "
                        f"for {now - busy_since:.1f} s: its hub is still scanning the module "
                        "bus (a scan that never ends usually means a loose or faulty module); "
                        "check that every module is seated, then replug the hub"
                    )
                retry = now + BUSY_RETRY_S
                while time.monotonic() < retry:  # keep reading: a new topology may arrive
                    self._pump(0.02)
                    if self._stop.is_set():
                        raise DisconnectedError("stopping")
                continue
            if status == AckStatus.BAD_ARGUMENT:
                top = self._hello.max_rate_hz if self._hello else "?"
                raise DeviceError(
                    f"{transport.info.path}: the armature refused {self.rate_hz} Hz; it allows "
                    f"1..{top} Hz (over HID less for many channels, PROTOCOL.md section 7); "
                    "use a lower rate"
                )
            self._check_status(status, "START_STREAM")
            return
        raise HandshakeError(
            f"{transport.info.path}: the armature did not ACK START_STREAM (3 tries); replug it"
        )

    def _send_ping(self) -> None:
        token = self._token()
        ping_token = (token * 2654435761) & 0xFFFFFFFF
        now = time.monotonic_ns()
        self._clock.sent(ping_token, now)
        self._send(Ping(token=token, ping_token=ping_token))
        # Sync quickly after connecting, then once per ping interval.
        fast = self._clock.synced_pings < 4
        self._next_ping_ns = now + int((0.05 if fast else self.ping_interval_s) * 1e9)

    def _silence_limit_ns(self) -> int:
        if self._silence_timeout_s is not None:
            return int(self._silence_timeout_s * 1e9)
        return int(max(2.0, 5.0 / max(1, self.rate_hz), 3 * self.ping_interval_s) * 1e9)

    def _stream(self) -> None:
        silence = self._silence_limit_ns()
        self._last_rx_ns = time.monotonic_ns()
        interval = self.read_interval_s
        while not self._stop.is_set():
            self._pump(0.05)
            if interval > 0.0:
                self._stop.wait(interval)  # let a few samples gather: see read_interval_s
            now = time.monotonic_ns()
            if now >= self._next_ping_ns:
                self._send_ping()
            self._log_limit.tick(now)  # a flood that stopped: still say how much was cut
            if now - self._last_rx_ns > silence:
                raise DisconnectedError(
                    f"{self._describe()}: no data for {silence / 1e9:g} s (device stalled)"
                )

    # -- internals: handling frames ----------------------------------------------------------

    def _accept_sample(
        self, payload: bytes
    ) -> tuple[Topology, tuple[int, int, int, int, np.ndarray, np.ndarray]] | None:
        """(the topology, the decoded fields) of a SAMPLE of the topology in force, else None
        with it counted (malformed: `protocol_errors`; another layout: `stale`)."""
        counters = self._counters
        try:
            fields = decode_sample_fields(payload)
        except ProtocolError:
            counters.protocol_errors += 1
            return None
        gen, counts = fields[2], fields[4]
        topology = self._topology
        if topology is None or gen != topology.generation or len(counts) != topology.channel_count:
            counters.stale += 1
            counters.stale_layout = (gen, len(counts))  # one reference assignment: stats()
            return None
        return topology, fields

    def _on_sample(self, payload: bytes, host_ns: int) -> None:
        accepted = self._accept_sample(payload)
        if accepted is None:
            return
        topology, (seq, t_us, gen, flags, counts, faults) = accepted
        angles = topology.counts_to_radians(counts)
        angles.flags.writeable = False  # a Sample is shared between threads: read-only
        faults.flags.writeable = False  # (counts is a view of the immutable payload)
        sample = Sample(
            sequence=seq,
            device_time_us=t_us,
            host_time_ns=host_ns,
            topology_generation=gen,
            counts=counts,
            angles=angles,
            faults=faults,
            flags=flags,
        )
        if self._counters.count_sample(seq, t_us, host_ns, self.rate_hz):
            self._next_ping_ns = 0  # the device clock stepped back: the stream loop pings now
        if self._reconnect_gap is not None:
            self._report_reconnect_gap(sample)
        self._deliver_sample(sample)

    def _publish_sample_rows(
        self, payloads: list[bytes], topology: Topology, host_ns: int, sink: ReadSink
    ) -> int:
        """A read whose frames are all SAMPLEs of the topology's size: one call of the sink
        decodes and publishes them (`ReadSink.on_sample_rows`); here only the counters, from
        each head. Returns how many leading payloads were taken (0: the read holds other
        frames or sizes; the sink stops at the first SAMPLE that does not fit)."""
        c = topology.channel_count
        if self._sample_size[0] != c:
            self._sample_size = (c, sample_payload_size(c))
        size = self._sample_size[1]
        n = len(payloads)
        joined = payloads[0] if n == 1 else b"".join(payloads)
        if len(joined) != n * size:
            return 0
        rows = np.frombuffer(joined, np.uint8).reshape(n, size)
        taken, latest = sink.on_sample_rows(rows, topology, host_ns)
        if not taken:
            return 0
        count = self._counters.count_sample
        rate = self.rate_hz
        unpack = SAMPLE_HEAD.unpack_from
        for k in range(taken):
            seq, t_us = unpack(payloads[k])[1:3]
            if count(seq, t_us, host_ns, rate):
                self._next_ping_ns = 0  # the device clock stepped back: the stream loop pings
        self._latest = latest
        return taken

    def _on_sample_batch(self, payloads: list[bytes], host_ns: int, sink: ReadSink) -> None:
        """The SAMPLEs of one read, for the batch sink: the same checks and counters as
        `_on_sample`, one counts_to_radians over (N, C), one Sample (the newest, `latest`)."""
        topology = self._topology
        if topology is not None and len(payloads) >= BATCH_DECODE_MIN:
            batch = self._decode_many(payloads, topology, host_ns)
        else:
            batch = self._decode_few(payloads, host_ns)
        if batch is None:
            return
        if self._reconnect_gap is not None:
            self._report_reconnect_gap(self._batch_sample(batch, 0))
        self._latest = self._batch_sample(batch, -1)
        sink.on_batch(batch)

    def _decode_few(self, payloads: list[bytes], host_ns: int) -> SampleBatch | None:
        """A few SAMPLEs (one, mostly): decoded one by one, converted together."""
        rows = []
        topology: Topology | None = None
        count = self._counters.count_sample
        rate = self.rate_hz
        for payload in payloads:
            accepted = self._accept_sample(payload)
            if accepted is None:
                continue
            topology, fields = accepted
            rows.append(fields)
            if count(fields[0], fields[1], host_ns, rate):
                self._next_ping_ns = 0
        if topology is None:
            return None
        if len(rows) == 1:
            counts = rows[0][4][None]
            faults = rows[0][5][None]
        else:
            counts = np.stack([r[4] for r in rows])
            faults = np.stack([r[5] for r in rows])
        return SampleBatch(
            host_time_ns=host_ns,
            topology_generation=topology.generation,
            sequence=[r[0] for r in rows],
            device_time_us=[r[1] for r in rows],
            flags=[r[3] for r in rows],
            counts=counts,
            angles=topology.counts_to_radians(counts),
            faults=faults,
        )

    def _decode_many(
        self, payloads: list[bytes], topology: Topology, host_ns: int
    ) -> SampleBatch | None:
        """Many SAMPLEs (a read after a pause): one vectorised decode of those that fit the
        topology (`decode_samples_of_layout`: the rules of `_accept_sample`); the others are
        passed to `_accept_sample` one by one, which counts why they were refused."""
        arrays = decode_samples_of_layout(payloads, topology.channel_count, topology.generation)
        if len(arrays) < len(payloads):
            kept = set(arrays.index.tolist())
            for k, payload in enumerate(payloads):
                if k not in kept:
                    self._accept_sample(payload)
        if not len(arrays):
            return None
        sequence = arrays.sequence.tolist()
        device_time_us = arrays.device_time_us.tolist()
        count = self._counters.count_sample
        rate = self.rate_hz
        for seq, t_us in zip(sequence, device_time_us, strict=True):
            if count(seq, t_us, host_ns, rate):
                self._next_ping_ns = 0
        return SampleBatch(
            host_time_ns=host_ns,
            topology_generation=topology.generation,
            sequence=sequence,
            device_time_us=device_time_us,
            flags=arrays.flags.tolist(),
            counts=arrays.counts,
            angles=topology.counts_to_radians(arrays.counts),
            faults=arrays.faults,
        )

    @staticmethod
    def _batch_sample(batch: SampleBatch, k: int) -> Sample:
        return Sample(
            sequence=batch.sequence[k],
            device_time_us=batch.device_time_us[k],
            host_time_ns=batch.host_time_ns,
            topology_generation=batch.topology_generation,
            counts=batch.counts[k],
            angles=batch.angles[k],
            faults=batch.faults[k],
            flags=batch.flags[k],
        )

    def _deliver_sample(self, sample: Sample) -> None:
        """Reader (or consumer) thread: `sample` becomes `latest()`, goes to every
        `samples()` iterator and every sample listener."""
        self._latest = sample
        for q in self._subscribers:
            if q.qsize() < 100_000:
                q.put(sample)
        for fn in self._sample_listeners:
            try:
                fn(sample)
            except Exception:  # noqa: BLE001  a listener bug must not stop the link
                self._listener_failed(fn, "sample")

    def _deliver_frame(self, payload: bytes, host_ns: int) -> None:
        """Reader (or consumer) thread: one raw frame to every frame listener."""
        for fn in self._frame_listeners:
            try:
                fn(payload, host_ns)
            except Exception:  # noqa: BLE001  a listener bug must not stop the link
                self._listener_failed(fn, "frame")

    def _report_reconnect_gap(self, sample: Sample) -> None:
        lost_at_ns, before = self._reconnect_gap  # type: ignore[misc]
        self._reconnect_gap = None
        gap_s, lost = self._counters.count_reconnect_gap(sample, before, lost_at_ns, self.rate_hz)
        if self._connected:
            self.events.put(Reconnected(gap_s, lost))
        else:  # a sample during the handshake: report once the handshake is complete
            self._pending_reconnected = Reconnected(gap_s, lost)

    def _on_message(self, payload: bytes, host_ns: int) -> None:
        try:
            msg = decode_message(payload)
        except ProtocolError as exc:
            self._counters.protocol_errors += 1
            log.debug("dropped a malformed frame: %s", exc)
            if message_type(payload) in TOPOLOGY_TYPE_BYTES:
                # It passed the CRC: the device sent it so (e.g. a MODULE with 9 axes). The
                # topology it belongs to can never complete; the handshake error says why.
                self._topology_problem = str(exc)
            return
        if isinstance(msg, _TOPOLOGY_TYPES):
            try:
                topology = self._assembler.feed(msg)
            except TopologyError as exc:
                self._counters.protocol_errors += 1
                text = str(exc)
                if text != self._topology_problem:  # a device repeating it must not flood
                    log.warning("the armature sent an invalid topology: %s", text)
                self._topology_problem = text
                return
            if topology is not None:
                self._topology_problem = None
                self._set_topology(topology)
        elif isinstance(msg, Pong):
            self._clock.received(msg.token, msg.device_time_us, host_ns)
        elif isinstance(msg, Ack):
            with self._pending_lock:
                entry = self._pending.get(msg.token)
            if entry is not None and entry[1] is None:
                entry[1] = msg.status
                entry[0].set()
        elif isinstance(msg, Hello):
            if self._connected and self._hello is not None:
                self._on_hello_while_streaming(msg)
            else:
                self._handshake_hello = msg
        elif isinstance(msg, Log):
            self._on_log(msg, host_ns)
        elif isinstance(msg, Button):
            self.events.put(ButtonPressed(msg.button, msg.presses, msg.device_time_us, host_ns))
        elif isinstance(msg, Attached | Detached):
            pass  # the full topology of the new generation follows
        else:
            self._counters.protocol_errors += 1  # a host-to-device type from the device

    def _on_hello_while_streaming(self, msg: Hello) -> None:
        """An unsolicited HELLO while streaming: the device rebooted (or another one took the
        port). The same checks as the handshake: another serial number is another device
        (disconnect; reconnecting accepts only ours back), another major version is refused
        (ProtocolVersionError, the driver stops). Our hub rebooted: its sequence and clock
        restart; ask for its topology and stream again."""
        old = self._hello
        assert old is not None
        where = self._describe()
        if msg.serial_number != old.serial_number:
            raise DisconnectedError(
                f"{where}: hub {msg.serial_number!r} announced itself in the middle of the "
                f"stream of hub {old.serial_number!r}; treating it as another device and "
                f"looking for {old.serial_number!r} again"
            )
        if msg.protocol_major != PROTOCOL_MAJOR:
            raise ProtocolVersionError(
                f"{where}: the armature restarted speaking protocol "
                f"{msg.protocol_major}.{msg.protocol_minor}, this host speaks "
                f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}; {_version_advice(msg.protocol_major)}"
            )
        self._counters.new_stream()
        self._clock.reset()  # the device clock restarted with it
        self._next_ping_ns = 0
        self._hello = msg
        self._send(RequestTopology(token=self._token()))
        self._send(StartStream(token=self._token(), rate_hz=self.rate_hz))

    def _on_log(self, msg: Log, host_ns: int) -> None:
        """Pass a device LOG line to the log and `events`, at most LOG_LINES_PER_S a second
        (the rest are counted and summed up in one line when the second is over)."""
        if self._log_limit.admit(host_ns):
            self.events.put(DeviceLog(msg.level, msg.text))
            log.log(10 + 10 * msg.level, "armature: %s", msg.text)

    def _set_topology(self, topology: Topology) -> None:
        old = self._topology
        self._topology_received = True
        if old is not None and old.generation == topology.generation and old.same_layout(topology):
            return
        with self._topology_cond:
            self._topology = topology
            self._topology_cond.notify_all()
        if old is not None and self._connected:
            added, removed = old.diff(topology)
            self.events.put(TopologyChanged(old, topology, added, removed))
