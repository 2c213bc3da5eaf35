# RP2040 HAL (MicroPython rp2 port). UNTESTED ON HARDWARE: written against the MicroPython
# 1.22+ rp2 API and the sensor datasheets, but never run on a board by the authors; the
# simulator (firmware/sim) runs the same core. Pin numbers: firmware/README.md.
#
# - Sensors: AS5048A (SPI, 14 bit), MLX90363 (SPI, 14 bit, GET1 messages), AS5600 (I2C, 12 bit)
# - Bus: UART links framed with protocol.frame (COBS + CRC-32), one per port, plus a detect pin
#   per port connector; hardware UART0/UART1, PIO UARTs for extra splitter/hub ports
# - USB: CDC serial through the built-in REPL port (sys.stdout.buffer / sys.stdin.buffer,
#   Ctrl-C disabled while running), or vendor HID via micropython-lib usb.device.hid
# - Flash: /armature.json on the internal LittleFS filesystem
# - Clock: time.ticks_us

import json
import select
import struct
import sys
import time

import machine
from armature import protocol as P

FLASH_FILE = "/armature.json"
BUS_BAUD = 1000000
BUS_TIMEOUT_US = 3000


def load_config():
    with open(FLASH_FILE) as f:
        return json.load(f)


def store_config(cfg):
    tmp = FLASH_FILE + ".tmp"
    with open(tmp, "w") as f:
        json.dump(cfg, f)
    import os

    os.rename(tmp, FLASH_FILE)


# --- sensors ----------------------------------------------------------------------------------


def _even_parity(v):
    v ^= v >> 8
    v ^= v >> 4
    v ^= v >> 2
    v ^= v >> 1
    return v & 1


class AS5048A:
    """AMS AS5048A on SPI mode 1. Reads are pipelined: each transfer returns the answer to the
    previous command, which is always "read angle" (0x3FFF with parity = 0xFFFF)."""

    def __init__(self, spi, cs):
        self.spi = spi
        self.cs = cs
        self.cs.value(1)
        self._tx = b"\xff\xff"
        self._rx = bytearray(2)
        self._transfer()

    def _transfer(self):
        self.cs.value(0)
        self.spi.write_readinto(self._tx, self._rx)
        self.cs.value(1)
        return (self._rx[0] << 8) | self._rx[1]

    def read(self):
        v = self._transfer()
        if _even_parity(v) or v & 0x4000:  # parity error or error flag
            self.cs.value(0)
            self.spi.write(b"\x40\x01")  # clear error flag (0x0001 read, parity set)
            self.cs.value(1)
            return -1
        return v & 0x3FFF


def _crc8_autosar(data, n):
    # MLX90363 message CRC (datasheet: polynomial 0x2F, seed 0xFF, result inverted).
    crc = 0xFF
    for i in range(n):
        crc ^= data[i]
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


class MLX90363:
    """Melexis MLX90363 on SPI mode 1, GET1 (alpha) messages; the answer to each GET1 comes
    with the next message. 14-bit angle; diagnostics bits E1:E0 must be 01."""

    def __init__(self, spi, cs):
        self.spi = spi
        self.cs = cs
        self.cs.value(1)
        msg = bytearray(8)
        struct.pack_into("<H", msg, 2, 0xFFFF)  # timeout
        msg[6] = 0x13  # marker 0 (alpha), opcode GET1
        msg[7] = _crc8_autosar(msg, 7)
        self._tx = bytes(msg)
        self._rx = bytearray(8)
        self._transfer()

    def _transfer(self):
        self.cs.value(0)
        self.spi.write_readinto(self._tx, self._rx)
        self.cs.value(1)

    def read(self):
        self._transfer()
        r = self._rx
        if _crc8_autosar(r, 7) != r[7] or (r[1] >> 6) != 1:
            return -1
        return ((r[1] & 0x3F) << 8) | r[0]


class AS5600:
    """AMS AS5600 on I2C (address 0x36): RAW ANGLE 0x0C..0x0D, STATUS 0x0B (MD, ML, MH)."""

    ADDR = 0x36

    def __init__(self, i2c):
        self.i2c = i2c
        self._buf = bytearray(3)

    def read(self):
        try:
            self.i2c.readfrom_mem_into(self.ADDR, 0x0B, self._buf)
        except OSError:
            return -1
        status = self._buf[0]
        if not status & 0x20 or status & 0x18:  # magnet not detected, too weak or too strong
            return -1
        return ((self._buf[1] & 0x0F) << 8) | self._buf[2]


def make_sensors(cfg):
    """Sensors of a module from its flash record: cfg["sensors"] = [{"type": "AS5048A" |
    "MLX90363" | "AS5600", "cs": GPIO}] in axis order (pins in firmware/README.md)."""
    spi = machine.SPI(
        0,
        baudrate=1000000,
        polarity=0,
        phase=1,
        sck=machine.Pin(2),
        mosi=machine.Pin(3),
        miso=machine.Pin(4),
    )
    sensors = []
    for s in cfg.get("sensors", []):
        kind = s.get("type", "AS5048A")
        if kind == "AS5600":
            i2c = machine.I2C(
                1, scl=machine.Pin(s.get("scl", 7)), sda=machine.Pin(s.get("sda", 6)), freq=400000
            )
            sensors.append(AS5600(i2c))
        else:
            cs = machine.Pin(s["cs"], machine.Pin.OUT, value=1)
            sensors.append(MLX90363(spi, cs) if kind == "MLX90363" else AS5048A(spi, cs))
    return sensors


# --- bus links --------------------------------------------------------------------------------


def make_uart(spec):
    """spec: {"uart": 0|1, "tx": GPIO, "rx": GPIO} for a hardware UART, or {"pio": 0..7, "tx":,
    "rx":} for a PIO UART (pio_uart.py)."""
    if "pio" in spec:
        from pio_uart import PioUart

        return PioUart(spec["pio"], spec["tx"], spec["rx"], BUS_BAUD)
    return machine.UART(
        spec["uart"],
        baudrate=BUS_BAUD,
        tx=machine.Pin(spec["tx"]),
        rx=machine.Pin(spec["rx"]),
        timeout=0,
        rxbuf=1024,
    )


class UartLink:
    """Parent side of a bus link: one request frame out, one answer frame back."""

    def __init__(self, uart, detect_pin):
        self.uart = uart
        self.detect = machine.Pin(detect_pin, machine.Pin.IN, machine.Pin.PULL_DOWN)
        self.reader = P.FrameReader()
        self._buf = bytearray(256)

    def connected(self):
        return self.detect.value() == 1

    def transact(self, request):
        u = self.uart
        while u.any():
            u.readinto(self._buf)  # drop stale bytes of an answer that came too late
        self.reader = P.FrameReader()
        u.write(b"\x00" + P.frame(request))
        t0 = time.ticks_us()
        while time.ticks_diff(time.ticks_us(), t0) < BUS_TIMEOUT_US:
            n = u.any()
            if n:
                n = u.readinto(self._buf, min(n, len(self._buf)))
                out = self.reader.feed(memoryview(self._buf)[:n])
                if out:
                    return out[0]
        return None


class ModuleHal:
    """HAL of a module board: cfg is the flash record plus "sensors", "up", "ports"."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.sensors = make_sensors(cfg)
        self.links = [UartLink(make_uart(p), p["detect"]) for p in cfg.get("port_pins", [])]
        self.up = make_uart(cfg.get("up", {"uart": 0, "tx": 0, "rx": 1}))

    def flash_load(self):
        return self.cfg

    def flash_store(self, record):
        self.cfg.update(record)
        store_config(self.cfg)

    def read_sensor(self, i):
        return self.sensors[i].read()

    def port_connected(self, port):
        return port < len(self.links) and self.links[port].connected()

    def down_link(self, port):
        return self.links[port]


def run_module(firmware, hal):
    """Module main loop: answer every request frame that arrives on the up-link."""
    reader = P.FrameReader()
    buf = bytearray(256)
    up = hal.up
    while True:
        n = up.any()
        if not n:
            continue
        n = up.readinto(buf, min(n, len(buf)))
        for req in reader.feed(memoryview(buf)[:n]):
            resp = firmware.handle(req)
            if resp is not None:
                up.write(P.frame(resp))


# --- hub --------------------------------------------------------------------------------------


class HubHal:
    def __init__(self, cfg, usb_kind):
        self.cfg = cfg
        self.usb_kind = usb_kind
        self.links = [UartLink(make_uart(p), p["detect"]) for p in cfg.get("port_pins", [])]
        self.port_count = len(self.links)
        # the capture button: to ground, the internal pull-up holds it high when open
        self._button = machine.Pin(cfg.get("button_pin", 22), machine.Pin.IN, machine.Pin.PULL_UP)
        uid = machine.unique_id()
        self._serial = cfg.get("serial") or "".join("%02X" % b for b in uid)
        if usb_kind == P.TRANSPORT_HID:
            import usb_hid

            self._hid = usb_hid.get()
        else:
            import micropython

            micropython.kbd_intr(-1)  # the CDC port carries binary frames now, not the REPL
            self._in = sys.stdin.buffer
            self._out = sys.stdout.buffer
            self._poll = select.poll()
            self._poll.register(sys.stdin, select.POLLIN)

    def ticks_us(self):
        return time.ticks_us()

    def ticks_diff(self, a, b):
        return time.ticks_diff(a, b)

    def wait_us(self, us):
        time.sleep_us(us)

    def hub_config(self):
        return self.cfg

    def serial_number(self):
        return self._serial

    def device_name(self):
        return "Tangible Rig hub"

    def button_down(self):
        return self._button.value() == 0

    def port_connected(self, port):
        return self.links[port].connected()

    def down_link(self, port):
        return self.links[port]

    def usb_write(self, data):
        self._out.write(data)

    def usb_read_into(self, buf):
        n = 0
        while n < len(buf) and self._poll.poll(0):
            buf[n] = self._in.read(1)[0]
            n += 1
        return n

    def hid_send(self, report):
        return self._hid.send(report)

    def hid_receive(self):
        return self._hid.receive()

    def service(self):
        pass
