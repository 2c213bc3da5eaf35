"""The Tangible Rig firmware (MicroPython), shipped as package data.

CPython only uses this package to find the firmware files, e.g. to run the simulated armature
(`device.sim`) with the `micropython` unix binary. Nothing here is imported by the firmware.
"""

from pathlib import Path

FIRMWARE_DIR = Path(__file__).parent
SIM_MAIN = FIRMWARE_DIR / "sim" / "main.py"
ASSEMBLIES_DIR = FIRMWARE_DIR / "sim" / "assemblies"

__all__ = ["ASSEMBLIES_DIR", "FIRMWARE_DIR", "SIM_MAIN"]
