"""`rig devices`: list connected armatures (USB CDC serial, USB HID, running simulations)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from device.sim import SimulatedArmature

HELP = "list connected armatures (serial, HID and simulated)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mock", action="store_true", help="start a simulated armature, list it, stop it"
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list")


@contextlib.contextmanager
def start_mock(**kwargs: Any) -> Iterator[SimulatedArmature]:
    """A running SimulatedArmature (the real firmware under MicroPython behind a pty)."""
    from device.errors import DeviceError

    try:
        from device.sim import SimulatedArmature
    except ImportError as exc:  # device.sim needs a Unix (pseudo-terminals)
        raise DeviceError(
            f"the simulated armature is not available ({exc}); install Tangible Rig with its "
            "simulator (pip install -e .) and MicroPython's unix port"
        ) from None
    with SimulatedArmature(**kwargs) as sim:  # started; stopped when the caller is done
        yield sim


def run(args: argparse.Namespace) -> int:
    from device.discovery import hid_module, list_devices

    with contextlib.ExitStack() as stack:
        if args.mock:
            stack.enter_context(start_mock())
        devices = list_devices()
    _, hid_problem = hid_module()
    if args.json:
        print(json.dumps([d.to_json() for d in devices], indent=1))
        return 0
    if not devices:
        print("no armature found: plug the hub in (USB), or try `rig devices --mock`")
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table()
        for col in ("kind", "open with", "serial number", "description"):
            table.add_column(col)
        for d in devices:
            table.add_row(d.kind, d.spec, d.serial_number or "-", d.description)
        Console().print(table)
    if hid_problem:
        print(f"note: {hid_problem}", file=sys.stderr)
    return 0
