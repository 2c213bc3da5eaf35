"""`rig session info`: what a recorded take holds and whether the file is healthy."""

from __future__ import annotations

import argparse

HELP = "inspect recorded sessions (rig session info take.mcap)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="session_command", metavar="ACTION")
    info = sub.add_parser(
        "info",
        help="duration, frames, rate, gaps, topology changes, markers, character, file health",
    )
    info.add_argument("take", help="the recorded session (.mcap)")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")


def run(args: argparse.Namespace) -> int:
    """Exit 0 for an intact take, 1 for a damaged one (the report covers what was
    recovered; a line on stderr says so), 2 for a file that is no take at all."""
    import json
    import sys

    if getattr(args, "session_command", None) != "info":
        print("usage: rig session info TAKE.mcap [--json]", file=sys.stderr)
        return 2
    from rig.session import format_info, session_info

    info = session_info(args.take, progress=not args.json)
    try:
        if args.json:
            print(json.dumps(info.to_json(), indent=2, default=str))
        else:
            print(format_info(info))
        sys.stdout.flush()
    except BrokenPipeError:  # `rig session info take.mcap | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    health = info.health
    if health["recovered"]:
        print(
            f"rig: warning: {info.path}: damaged take: {health['recovered_bytes']} of "
            f"{health['file_bytes']} bytes readable; {health['reason']}; the report covers "
            "what was recovered",
            file=sys.stderr,
        )
        return 1
    return 0
