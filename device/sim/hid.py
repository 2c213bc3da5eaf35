"""A fake `hid.device` (hidapi's API) for the simulated armature in USB HID mode.

Usage is the same as with hidapi:

    dev = sim.hid_device()                     # like hid.device()
    dev.open(USB_VENDOR_ID, USB_PRODUCT_ID, sim.serial_number)  # or dev.open_path(sim.hid_path)
    report = dev.read(64, timeout_ms=100)      # list of ints; [] on timeout
    dev.write(b"\\x00" + report64)             # report ID 0, then the 64-byte report

As in real hidapi, `read(n)` with timeout_ms=0 blocks until a report arrives (unless
`set_nonblocking(1)`), and every call raises OSError once the device is unplugged. A handle
can be reopened after a replug.
"""

from __future__ import annotations

import queue
import time
from typing import TYPE_CHECKING, Any, NoReturn

from device.discovery import USB_PRODUCT_ID, USB_VENDOR_ID

if TYPE_CHECKING:
    from device.sim.armature import SimulatedArmature
    from device.sim.process import Connection

MANUFACTURER = "Tangible Rig"
PRODUCT = "Tangible Rig sim hub"
HID_REPORT = 64

__all__ = ["FakeHidDevice"]


class FakeHidDevice:
    def __init__(self, armature: SimulatedArmature) -> None:
        self._armature = armature
        self._conn: Connection | None = None
        self._nonblocking = False
        self._error = ""

    # --- opening ---------------------------------------------------------------------------

    def open(
        self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None
    ) -> None:
        if (vendor_id and vendor_id != USB_VENDOR_ID) or (
            product_id and product_id != USB_PRODUCT_ID
        ):
            self._fail("open failed")
        if serial_number is not None and serial_number != self._armature.serial_number:
            self._fail("open failed")
        self._attach()

    def open_path(self, path: bytes | str) -> None:
        if isinstance(path, str):
            path = path.encode()
        if path != self._armature.hid_path:
            self._fail("open failed")
        self._attach()

    def _attach(self) -> None:
        conn = self._armature._connection()
        if conn is None or not conn.alive or conn.reports is None:
            self._fail("open failed")
        self._conn = conn

    def close(self) -> None:
        self._conn = None

    def _fail(self, text: str) -> NoReturn:
        self._error = text
        raise OSError(text)

    def _live(self) -> Connection:
        conn = self._conn
        if conn is None:
            raise ValueError("not open")
        if not conn.alive:
            self._fail("read error" if conn.reports is not None else "device unplugged")
        return conn

    # --- I/O -------------------------------------------------------------------------------

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        conn = self._live()
        q: queue.Queue[bytes | None] = conn.reports  # type: ignore[assignment]
        try:
            if self._nonblocking and timeout_ms == 0:
                report = q.get_nowait()
            elif timeout_ms > 0:
                report = q.get(timeout=timeout_ms / 1000.0)
            else:
                # Blocks "forever" like hidapi, but wakes up on unplug (a None in the queue).
                while True:
                    try:
                        report = q.get(timeout=0.25)
                        break
                    except queue.Empty:
                        self._live()
        except queue.Empty:
            return []
        if report is None:
            q.put(None)  # keep waking other readers
            self._fail("read error")
        return list(report[:max_length])

    def write(self, buff: bytes | bytearray | list[int]) -> int:
        conn = self._live()
        data = bytes(buff)
        if not data:
            raise ValueError("empty write")
        report = data[1 : 1 + HID_REPORT]  # data[0] is the report ID (0: no report IDs)
        report = report + bytes(HID_REPORT - len(report))
        try:
            conn.relay.write_to_device(report)
        except OSError:
            self._fail("write error")
        return len(data)

    def set_nonblocking(self, v: int | bool) -> int:
        self._nonblocking = bool(v)
        return 0

    # --- strings ---------------------------------------------------------------------------

    def get_manufacturer_string(self) -> str:
        self._live()
        return MANUFACTURER

    def get_product_string(self) -> str:
        self._live()
        return PRODUCT

    def get_serial_number_string(self) -> str:
        self._live()
        return self._armature.serial_number

    def error(self) -> str:
        return self._error

    def __enter__(self) -> FakeHidDevice:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def wait_reports(dev: FakeHidDevice, seconds: float) -> list[list[int]]:
    """Collect every report that arrives within `seconds` (a test helper)."""
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        r = dev.read(HID_REPORT, timeout_ms=max(1, int(left * 1000)))
        if r:
            out.append(r)
    return out
