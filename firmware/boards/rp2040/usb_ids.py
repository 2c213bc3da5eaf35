# The hub's USB identity: Raspberry Pi's vendor ID and this project's product ID. The board's
# one copy (boot.py and usb_hid.py import it); tests/firmware/test_constants.py checks it, the
# udev rule and firmware/README.md against tests/vectors/constants.json, like device/discovery.py.
#
# PRODUCT_ID is a PLACEHOLDER chosen by this project, not an allocated ID: before shipping
# hardware get one (Raspberry Pi allocates PIDs under 0x2E8A for RP2040 products, or use
# pid.codes for open hardware) and change it here, in device/discovery.py and in the udev rule,
# then run `python tests/vectors/make_vectors.py`.

VENDOR_ID = 0x2E8A
PRODUCT_ID = 0x10E0
