"""`rig session info` (what a recorded take holds and whether the file is healthy) and
`rig session repair` (rewrite a take whose recorder did not finish, with a summary and
indexes)."""

from __future__ import annotations

import argparse

HELP = "inspect and repair recorded sessions (rig session info|repair take.mcap)"

REPAIR_HELP = """\
Rewrite a take whose recorder was killed or crashed (`rig session info` says RECOVERED) as a
complete MCAP file: every record that can be recovered, copied unchanged, then a summary with
chunk, attachment and metadata indexes, so MCAP readers that seek (the mcap library, other
tools) open it. The take itself is never modified: the repaired copy goes to OUT, by default
TAKE.repaired.mcap beside it (take.mcap -> take.repaired.mcap), through a temporary file that
is read back before it gets its name; an existing file is never overwritten. What is past the
damage (at most the last ~0.1 s of a killed recording) stays in the original only. An intact
take needs no repair: nothing is written, exit status 0."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="session_command", metavar="ACTION")
    info = sub.add_parser(
        "info",
        help="duration, frames, rate, gaps, topology changes, markers, character, file health",
        description="Describe a take. Exit status 0 for an intact or recoverable take (the "
        "health line says RECOVERED for a take whose recorder did not finish), 2 when the "
        "file is no take or nothing of it can be recovered.",
    )
    info.add_argument("take", help="the recorded session (.mcap)")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    repair = sub.add_parser(
        "repair",
        help="rewrite a take whose recorder did not finish, with a summary and indexes",
        description=REPAIR_HELP,
    )
    repair.add_argument("take", help="the damaged take (.mcap); it is left as it is")
    repair.add_argument(
        "-o",
        "--output",
        metavar="OUT",
        help="where to write the repaired take (default: TAKE.repaired.mcap beside it; "
        "never an existing file)",
    )


def run(args: argparse.Namespace) -> int:
    """info: exit 0 for an intact or recoverable take (a recovered one gets one warning line
    on stderr; the report covers what was recovered), 2 for a file that is no take or of
    which nothing can be recovered. repair: 0 when written or when there is nothing to
    repair, 2 when it cannot be done."""
    import sys

    command = args.session_command  # None without an action (add_subparsers dest)
    if command == "info":
        return _info(args)
    if command == "repair":
        return _repair(args)
    print("usage: rig session info|repair TAKE.mcap (see rig session --help)", file=sys.stderr)
    return 2


def _info(args: argparse.Namespace) -> int:
    import json
    import sys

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
        # A killed recorder leaves a good take without a summary: reported, not a failure,
        # so scripts looping over takes do not count it as one (nothing recoverable is 2).
        print(
            f"rig: warning: {info.path}: damaged take: {health['recovered_bytes']} of "
            f"{health['file_bytes']} bytes readable; {health['reason']}; the report covers "
            f"what was recovered (`rig session repair {info.path}` rewrites it with a summary)",
            file=sys.stderr,
        )
    return 0


def _repair(args: argparse.Namespace) -> int:
    from device.recording import repair_take

    result = repair_take(args.take, args.output)
    if result is None:
        print(
            f"{args.take}: intact (summary and indexes present): nothing to repair, nothing written"
        )
        return 0
    lost = result.source_bytes - result.kept_bytes
    print(
        f"wrote {result.path} ({result.frames} frames, {result.messages} messages in "
        f"{result.chunks} chunks, with a summary and indexes; {result.kept_bytes} of "
        f"{result.source_bytes} bytes of {result.source} kept, {lost} past the damage left in "
        f"the original: {result.reason})"
    )
    return 0
