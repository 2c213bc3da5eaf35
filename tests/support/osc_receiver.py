"""An OSC receiver in the test process (python-osc's own UDP server on a thread): what a VMC
Marionette (VSeeFace, EVMC4U) would receive, message by message, split into frames."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

Message = tuple[str, tuple]


class OscReceiver:
    """`messages`: (address, args) in arrival order; `frames(start_address)` splits them."""

    def __init__(self, server: BlockingOSCUDPServer) -> None:
        self.server = server
        self.messages: list[Message] = []
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self.server.server_address[1])

    def handle(self, address: str, *args: object) -> None:
        with self._lock:
            self.messages.append((address, args))

    def frames(self, start: str = "/VMC/Ext/T") -> list[list[Message]]:
        """The messages cut before each `start` address (a VMC frame begins with its time)."""
        with self._lock:
            messages = list(self.messages)
        out: list[list[Message]] = []
        for m in messages:
            if m[0] == start or not out:
                out.append([])
            out[-1].append(m)
        return out

    def wait(self, count: int, timeout: float = 10.0) -> None:
        """Until `count` messages have arrived (AssertionError after `timeout`)."""
        deadline = time.monotonic() + timeout
        while len(self.messages) < count:
            if time.monotonic() > deadline:
                raise AssertionError(f"{len(self.messages)} of {count} OSC messages arrived")
            time.sleep(0.005)


@contextmanager
def osc_receiver() -> Iterator[OscReceiver]:
    """A receiver on 127.0.0.1 at a free port, serving until the block ends."""
    dispatcher = Dispatcher()
    server = BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    receiver = OscReceiver(server)
    dispatcher.set_default_handler(receiver.handle)
    thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    try:
        yield receiver
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)
