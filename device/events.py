"""What arrives on `Driver.events`: the `DeviceEvent` records and the bounded `EventQueue`.

The reader thread puts events; any one application thread takes them (`get`, `get_nowait`).
Consumers tell events apart with `isinstance` (`Connected`, `TopologyChanged`,
`Disconnected`, `Reconnected`, `DeviceLog`, `ButtonPressed`).
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from dataclasses import dataclass

from device.messages import Hello
from device.topology import Topology
from device.transport import TransportInfo

# Events kept for an application that does not drain `events` (the oldest are dropped): a
# TopologyChanged of 64 modules holds ~64 kB, so a topology flood stays under ~8 MB.
EVENT_QUEUE_MAX = 128


class DeviceEvent:
    """Base class of what arrives on `Driver.events`."""


@dataclass(frozen=True)
class Connected(DeviceEvent):
    info: TransportInfo
    hello: Hello
    topology: Topology


@dataclass(frozen=True)
class TopologyChanged(DeviceEvent):
    old: Topology | None
    new: Topology
    added: tuple[int, ...]
    removed: tuple[int, ...]


@dataclass(frozen=True)
class Disconnected(DeviceEvent):
    reason: str


@dataclass(frozen=True)
class Reconnected(DeviceEvent):
    gap_s: float
    lost_samples: int


@dataclass(frozen=True)
class DeviceLog(DeviceEvent):
    level: int
    text: str


@dataclass(frozen=True)
class ButtonPressed(DeviceEvent):
    """A debounced press of a hub button (a BUTTON message, PROTOCOL.md 6.1).

    button          0: the capture button
    presses         the device's press count since boot (wraps at 2^16)
    device_time_us  the device clock at the press's first edge (SAMPLE's clock)
    host_time_ns    time.monotonic_ns() when its frame reached the host (as Sample.host_time_ns)
    """

    button: int
    presses: int
    device_time_us: int
    host_time_ns: int


CAPTURE_BUTTON = 0  # `ButtonPressed.button` of the hub's capture button


class EventQueue:
    """`Driver.events`: a FIFO of `DeviceEvent`s that never holds more than `maxsize`.

    The consumer API of `queue.SimpleQueue` (`get(block, timeout)`, `get_nowait()`,
    `empty()`, `qsize()`; `queue.Empty` when there is nothing). `put` never blocks the reader
    thread: when full it drops the oldest event and counts it in `dropped`, so an application
    that never drains the queue keeps a bounded backlog instead of growing without end.
    Thread-safe (one lock).
    """

    def __init__(self, maxsize: int = EVENT_QUEUE_MAX) -> None:
        if maxsize < 1:
            raise ValueError(f"EventQueue maxsize must be at least 1, not {maxsize}")
        self.maxsize = maxsize
        self.dropped = 0
        self._items: deque[DeviceEvent] = deque()
        self._cond = threading.Condition(threading.Lock())

    def put(self, item: DeviceEvent, block: bool = True, timeout: float | None = None) -> None:
        """Append `item`, dropping the oldest event if full (`block`, `timeout`: ignored, as
        in SimpleQueue, whose put never blocks either)."""
        with self._cond:
            if len(self._items) >= self.maxsize:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def put_nowait(self, item: DeviceEvent) -> None:
        self.put(item)

    def get(self, block: bool = True, timeout: float | None = None) -> DeviceEvent:
        """The oldest event; waits up to `timeout` s (forever if None) when `block`, else
        raises queue.Empty at once."""
        with self._cond:
            if not self._items:
                if not block or not self._cond.wait_for(lambda: self._items, timeout):
                    raise queue.Empty
            return self._items.popleft()

    def get_nowait(self) -> DeviceEvent:
        return self.get(block=False)

    def empty(self) -> bool:
        return not self._items

    def qsize(self) -> int:
        return len(self._items)
