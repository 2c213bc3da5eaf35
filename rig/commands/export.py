"""`rig export`: turn a recorded take into BVH, glTF (skinned character + clip) or CSV angles."""

from __future__ import annotations

import argparse

HELP = "export a recorded take (.mcap) to BVH, glTF (.glb) or CSV"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("take", help="the recorded session (.mcap)")
    parser.add_argument(
        "-o",
        "--output",
        required=True,
        help="output file: .bvh (skeleton + motion), .glb (skinned character with the "
        "take as a clip) or .csv (per-channel angles, radians)",
    )
    parser.add_argument(
        "--character",
        help="character file (glTF/GLB, BVH) or 'default' (default: the one recorded, else "
        "the default humanoid)",
    )
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    parser.add_argument("--trim", metavar="A:B", help="export only seconds A to B of the take")
    # The default is what `rig view` and `rig play` showed: the filter as recorded.
    filtering = parser.add_mutually_exclusive_group()
    filtering.add_argument(
        "--filter",
        dest="use_filter",
        action="store_const",
        const=None,
        default=None,
        help="(the default) the One Euro filter as recorded with the take, as `rig view` and "
        "`rig play` show it: on with the recorded settings, off if the take was recorded "
        "with it off",
    )
    filtering.add_argument(
        "--no-filter",
        dest="use_filter",
        action="store_false",
        help="export the unfiltered angles (after calibration) instead",
    )
    parser.add_argument(
        "--no-pins",
        action="store_true",
        help="leave out the IK pins and floor grounding recorded with the take (feet on the "
        "floor): export the mapped joint angles only",
    )
    parser.add_argument("--no-progress", action="store_true", help="draw no progress bar")


def run(args: argparse.Namespace) -> int:
    from rig.session import describe_export, export_take, parse_trim

    result = export_take(
        args.take,
        args.output,
        character=args.character,
        fps=args.fps,
        trim=parse_trim(args.trim),
        use_filter=args.use_filter,
        pins=not args.no_pins,
        progress=not args.no_progress,
    )
    print(describe_export(result))
    if result.damage:
        import sys

        print(f"rig: warning: {args.take}: {result.damage}", file=sys.stderr)
    return 0
