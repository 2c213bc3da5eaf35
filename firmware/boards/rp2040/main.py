# Entry point on every RP2040 of the armature: /armature.json says whether this board is the
# hub or a module (firmware/README.md, "Provisioning"). UNTESTED ON HARDWARE.
import json
import sys

from machine import Pin

sys.path.append("/lib")

from armature import protocol as P  # noqa: E402


def main():
    if not Pin(22, Pin.IN, Pin.PULL_UP).value():
        print("Tangible Rig: safe mode (GP22 low), firmware not started")
        return
    try:
        with open("/armature.json") as f:
            cfg = json.load(f)
    except (OSError, ValueError) as exc:
        print("Tangible Rig: /armature.json missing or broken (%s): provision this board" % exc)
        return
    import hal

    if cfg.get("role") == "hub":
        from armature.hub import Hub

        usb = P.TRANSPORT_HID if cfg.get("usb") == "hid" else P.TRANSPORT_CDC
        Hub(hal.HubHal(cfg, usb)).run()
    else:
        from armature.module import ModuleFirmware

        mhal = hal.ModuleHal(cfg)
        hal.run_module(ModuleFirmware(mhal), mhal)


main()
