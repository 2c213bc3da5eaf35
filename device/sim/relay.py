"""The simulated USB cable: a relay thread between the firmware's pty and the host side.

CDC: bytes are copied between the firmware pty's master and the host pty's master (the host
opens that pty's slave, exactly like /dev/ttyACM0). HID: the firmware writes 64-byte reports
to its pty; the relay cuts them and queues them for the fake `hid.device`. Link faults (bit
flips, dropped bytes) are applied in the relay, in both directions.
"""

from __future__ import annotations

import errno
import math
import os
import queue
import random
import select
import threading

HID_REPORT = 64
HOST_BUFFER = 65536  # bytes the host side buffers before data is lost (tty flip buffer)

__all__ = ["LinkFaults", "Relay"]


class LinkFaults:
    """Bit errors and drops at the given rates, one direction of the link.

    bit_error_rate: probability that a bit is flipped; drop_rate: probability that a byte
    (CDC) or a whole report (HID) is lost. Gaps between faults are drawn from geometric
    distributions, so the cost does not grow with the traffic. Counters: `bits_flipped`,
    `dropped`."""

    def __init__(self, rng: random.Random) -> None:
        self._rng = rng
        self.bit_error_rate = 0.0
        self.drop_rate = 0.0
        self._next_flip = 0
        self._next_drop = 0
        self.bits_flipped = 0
        self.dropped = 0

    def set(self, bit_error_rate: float, drop_rate: float) -> None:
        if not (0.0 <= bit_error_rate < 1.0 and 0.0 <= drop_rate < 1.0):
            raise ValueError("link fault rates must be in [0, 1)")
        self.bit_error_rate = bit_error_rate
        self.drop_rate = drop_rate
        self._next_flip = self._gap(bit_error_rate)
        self._next_drop = self._gap(drop_rate)

    def _gap(self, p: float) -> int:
        if p <= 0.0:
            return 1 << 62
        u = self._rng.random()
        return int(math.log(1.0 - u) / math.log(1.0 - p))

    def apply(self, data: bytes) -> bytes:
        """CDC: flip bits and drop bytes of a chunk of the byte stream."""
        if not self.bit_error_rate and not self.drop_rate:
            return data
        buf = bytearray(data)
        bits = 8 * len(buf)
        while self._next_flip < bits:
            pos = self._next_flip
            buf[pos >> 3] ^= 1 << (pos & 7)
            self.bits_flipped += 1
            self._next_flip += 1 + self._gap(self.bit_error_rate)
        self._next_flip -= bits
        if self.drop_rate:
            drops = []
            while self._next_drop < len(buf):
                drops.append(self._next_drop)
                self._next_drop += 1 + self._gap(self.drop_rate)
            self._next_drop -= len(buf)
            for pos in reversed(drops):
                del buf[pos]
            self.dropped += len(drops)
        return bytes(buf)

    def apply_report(self, report: bytes) -> bytes | None:
        """HID: flip bits of a report, or drop it (None)."""
        if self.drop_rate and self._rng.random() < self.drop_rate:
            self.dropped += 1
            return None
        if not self.bit_error_rate:
            return report
        saved = self.drop_rate
        self.drop_rate = 0.0
        try:
            return self.apply(report)
        finally:
            self.drop_rate = saved


class Relay(threading.Thread):
    """Copies firmware pty <-> host pty (CDC) or firmware pty -> report queue (HID)."""

    def __init__(
        self,
        firmware_fd: int,
        host_fd: int | None,
        reports: queue.Queue[bytes | None] | None,
        to_host: LinkFaults,
        to_device: LinkFaults,
    ) -> None:
        super().__init__(name="sim-usb-relay", daemon=True)
        self._fw = firmware_fd
        self._host = host_fd
        self._reports = reports
        self._to_host = to_host
        self._to_device = to_device
        self._halt = threading.Event()
        self._write_lock = threading.Lock()
        self._pending = bytearray()  # CDC bytes waiting for the host to read
        self._hid_pending = bytearray()  # HID stream bytes not yet a whole report
        self.bytes_to_host = 0
        self.bytes_to_device = 0
        self.overflow_dropped = 0  # bytes/reports the host did not take in time
        # Never block the relay: a stalled firmware or a host that does not read loses bytes
        # (as a real USB link does) instead of hanging the thread.
        os.set_blocking(firmware_fd, False)
        if host_fd is not None:
            os.set_blocking(host_fd, False)

    def stop(self) -> None:
        self._halt.set()

    def write_to_device(self, data: bytes) -> None:
        """Host -> firmware (used by the fake HID device for output reports)."""
        if self._reports is not None:
            report = self._to_device.apply_report(data)
        else:
            report = self._to_device.apply(data)
        if report is None:
            return
        with self._write_lock:
            try:
                n = os.write(self._fw, report)
            except BlockingIOError:
                n = 0  # the firmware is not reading (stalled): the report is lost
        self.bytes_to_device += n

    def run(self) -> None:
        fds = [self._fw] + ([self._host] if self._host is not None else [])
        while not self._halt.is_set():
            wfds = [self._host] if self._pending and self._host is not None else []
            try:
                ready, writable, _ = select.select(fds, wfds, [], 0.05)
            except (OSError, ValueError):
                return  # an fd was closed under us: the cable is unplugged
            if writable:
                self._flush_to_host()
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    continue
                except OSError:
                    return
                if not data:
                    continue
                if fd == self._fw:
                    self._from_firmware(data)
                else:
                    data = self._to_device.apply(data)
                    with self._write_lock:
                        try:
                            n = os.write(self._fw, data)
                        except BlockingIOError:
                            n = 0  # the firmware is not reading: like a full USB buffer
                        except OSError:
                            return
                    self.bytes_to_device += n

    def _from_firmware(self, data: bytes) -> None:
        if self._reports is None:
            out = self._to_host.apply(data)
            room = HOST_BUFFER - len(self._pending)
            if len(out) > room:
                # Like Linux cdc-acm: what does not fit the tty buffer of a host that does not
                # read is lost.
                self.overflow_dropped += len(out) - max(room, 0)
                out = out[: max(room, 0)]
            self._pending += out
            self._flush_to_host()
            return
        self._hid_pending += data
        while len(self._hid_pending) >= HID_REPORT:
            report = bytes(self._hid_pending[:HID_REPORT])
            del self._hid_pending[:HID_REPORT]
            faulted = self._to_host.apply_report(report)
            if faulted is None:
                continue
            try:
                self._reports.put_nowait(faulted)
            except queue.Full:
                self.overflow_dropped += 1  # the hidraw queue is full: the kernel drops it
            else:
                self.bytes_to_host += HID_REPORT

    def _flush_to_host(self) -> None:
        host = self._host
        if not self._pending or host is None:  # None: HID, whose reports go to a queue
            return
        try:
            n = os.write(host, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EBADF):
                self._halt.set()
                return
            raise
        del self._pending[:n]
        self.bytes_to_host += n
