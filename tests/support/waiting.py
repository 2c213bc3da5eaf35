"""Waiting for what another thread (a driver's reader, a replay, a subprocess) brings."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from typing import TypeVar

from device.driver import Driver

T = TypeVar("T")
E = TypeVar("E")


def wait_for(predicate: Callable[[], T], timeout: float = 10.0, what: str = "condition") -> T:
    """Poll `predicate` every 5 ms until it returns something true, and return that; fail the
    test naming `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def next_event(driver: Driver, kind: type[E], timeout: float = 3.0) -> E:
    """The next event of type `kind` from `driver.events` (events of other kinds are dropped);
    fails the test, listing what came instead, after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        try:
            event = driver.events.get(timeout=0.05)
        except queue.Empty:
            continue
        if isinstance(event, kind):
            return event
        seen.append(event)
    raise AssertionError(f"no {kind.__name__} event; saw {seen}")
