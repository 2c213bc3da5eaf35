# Runs before main.py. A hub in HID mode re-enumerates with the vendor HID interface here.
# Safe mode: hold GP22 low (button to GND) while plugging in to skip the firmware and keep
# the REPL for mpremote.
import json

from machine import Pin

if Pin(22, Pin.IN, Pin.PULL_UP).value():
    try:
        with open("/armature.json") as f:
            _cfg = json.load(f)
    except (OSError, ValueError):
        _cfg = {}
    if _cfg.get("role") == "hub":
        import machine

        _serial = _cfg.get("serial") or "".join("%02X" % b for b in machine.unique_id())
        if _cfg.get("usb") == "hid":
            import usb_hid

            usb_hid.init(_serial)
        else:
            # CDC: keep the built-in CDC port, but enumerate with the Tangible Rig VID/PID and
            # serial number so `rig devices` recognises the hub (needs usb.device, MicroPython
            # 1.23+; without it the board shows MicroPython's own 2E8A:0005).
            try:
                import usb.device
                from usb_ids import PRODUCT_ID, VENDOR_ID

                usb.device.get().init(
                    builtin_driver=True,
                    id_vendor=VENDOR_ID,
                    id_product=PRODUCT_ID,
                    manufacturer_str="Tangible Rig",
                    product_str="Tangible Rig hub",
                    serial_str=_serial,
                )
            except ImportError:
                pass
