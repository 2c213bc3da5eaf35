"""The `rig` console script.

Each subcommand lives in its own module under `rig.commands` and defines

    HELP: str                                   one line for `rig --help`
    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int        the exit status

Command modules import only the standard library at module level, so `rig --help` stays fast;
heavy imports (numpy, moderngl, ...) happen inside `run`.

Errors a user can cause (`RigError`, `DeviceError`, a missing file) are printed as one
`rig: error: ...` line without a traceback, and the exit status is 2. Ctrl-C exits with 130.
Set RIG_DEBUG=1 to see tracebacks.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Order is the order in `rig --help`.
COMMANDS: dict[str, str] = {
    "view": "rig.commands.view",
    "devices": "rig.commands.devices",
    "monitor": "rig.commands.monitor",
    "sim": "rig.commands.sim",
    "calibrate": "rig.commands.calibrate",
    "record": "rig.commands.record",
    "play": "rig.commands.play",
    "export": "rig.commands.export",
    "session": "rig.commands.session",
    "pose": "rig.commands.pose",
    "convert": "rig.commands.convert",
    "info": "rig.commands.info",
}


def build_parser() -> argparse.ArgumentParser:
    from rig import __version__

    parser = argparse.ArgumentParser(
        prog="rig",
        description="Tangible Rig: pose 3D characters with a physical, modular puppet.",
    )
    parser.add_argument("--version", action="version", version=f"tangible-rig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # a command that is not built yet is simply not offered
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _user_errors() -> tuple[type[BaseException], ...]:
    from device.errors import DeviceError
    from rig.errors import RigError

    return (DeviceError, RigError, FileNotFoundError, IsADirectoryError, PermissionError)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except _user_errors() as exc:
        if os.environ.get("RIG_DEBUG"):
            raise
        message = str(exc)
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in message:
            message = f"{exc.filename}: {message}"
        elif isinstance(exc, OSError) and exc.strerror and exc.filename:
            message = f"{exc.filename}: {exc.strerror}"
        print(f"rig: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
