# Vendor-defined USB HID interface of the hub (PROTOCOL.md section 7): usage page 0xFF00,
# usage 0x01, no report IDs, 64-byte input and output reports, 1 ms interrupt interval.
# Needs micropython-lib's usb-device-hid (`mpremote mip install usb-device-hid`).
# UNTESTED ON HARDWARE.

import usb.device
from usb.device.hid import HIDInterface
from usb_ids import PRODUCT_ID, VENDOR_ID

_REPORT_DESCRIPTOR = bytes(
    [
        0x06,
        0x00,
        0xFF,  # Usage Page (Vendor Defined 0xFF00)
        0x09,
        0x01,  # Usage (0x01)
        0xA1,
        0x01,  # Collection (Application)
        0x15,
        0x00,  # Logical Minimum (0)
        0x26,
        0xFF,
        0x00,  # Logical Maximum (255)
        0x75,
        0x08,  # Report Size (8)
        0x95,
        0x40,  # Report Count (64)
        0x09,
        0x01,  # Usage (0x01)
        0x81,
        0x02,  # Input (Data, Var, Abs)
        0x95,
        0x40,  # Report Count (64)
        0x09,
        0x01,  # Usage (0x01)
        0x91,
        0x02,  # Output (Data, Var, Abs)
        0xC0,  # End Collection
    ]
)


class RigHid(HIDInterface):
    def __init__(self):
        super().__init__(
            _REPORT_DESCRIPTOR, set_report_buf=bytearray(64), interface_str="Tangible Rig"
        )
        self.interval_ms = 1  # full-speed interrupt endpoint polled every ms
        self._rx = []

    def on_set_report(self, report_data, report_id, report_type):
        if len(self._rx) < 16:
            self._rx.append(bytes(report_data))

    def send(self, report):
        # send_report keeps a reference to the buffer until the transfer is done: copy it.
        return self.send_report(bytes(report), timeout_ms=0)

    def receive(self):
        return self._rx.pop(0) if self._rx else None


_device = None


def init(serial):
    """Call from boot.py: re-enumerate as the Tangible Rig HID hub (the REPL CDC port stays)."""
    global _device
    _device = RigHid()
    usb.device.get().init(
        _device,
        builtin_driver=True,
        id_vendor=VENDOR_ID,
        id_product=PRODUCT_ID,
        manufacturer_str="Tangible Rig",
        product_str="Tangible Rig hub",
        serial_str=serial,
    )


def get():
    return _device
