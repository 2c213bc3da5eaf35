"""End to end through the simulated armature: CDC serial vs USB HID side by side.

For each link, boots the humanoid (31 channels) in MicroPython, runs the host driver
(device.driver) for a few seconds and prints the achieved sample rate, lost samples, CRC
errors and the driver's latency figures. HID runs at the highest rate that fits 31 channels
(637 Hz, PROTOCOL.md section 7), CDC at 1000 Hz and at 637 Hz for a like-for-like row.

    python bench/sim_link.py [SECONDS]

Timings are noisy while other processes share the machine.
"""

from __future__ import annotations

import sys
import time

from device.discovery import USB_PRODUCT_ID, USB_VENDOR_ID
from device.driver import Driver
from device.sim import SimulatedArmature
from device.transport import HidTransport, SerialTransport


def run(usb: str, rate: int, seconds: float) -> tuple:
    with SimulatedArmature(motion="wave", usb=usb, register=False) as sim:
        if usb == "cdc":
            transport = SerialTransport(sim.port)
        else:
            dev = sim.hid_device()
            dev.open(USB_VENDOR_ID, USB_PRODUCT_ID, sim.serial_number)
            transport = HidTransport(dev, serial_number=sim.serial_number)
        with Driver(transport, rate_hz=rate) as drv:
            time.sleep(0.5)
            first = drv.stats()
            time.sleep(seconds)
            last = drv.stats()
    samples = last.samples - first.samples
    return (
        usb,
        rate,
        samples / seconds,
        last.dropped - first.dropped,
        last.crc_errors,
        last.latency_p50_ms,
        last.latency_p99_ms,
        last.rtt_ms,
    )


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0
    rows = [run("cdc", 1000, seconds), run("cdc", 637, seconds), run("hid", 637, seconds)]
    print(
        f"{'link':5} {'set Hz':>7} {'got Hz':>8} {'lost':>6} {'crc err':>8} {'lat p50 ms':>11} {'lat p99 ms':>11} {'rtt ms':>7}"
    )
    for usb, rate, hz, lost, crc, p50, p99, rtt in rows:
        print(f"{usb:5} {rate:7d} {hz:8.1f} {lost:6d} {crc:8d} {p50:11.2f} {p99:11.2f} {rtt:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
