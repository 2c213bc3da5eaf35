"""`rig blender-addon -o tangible_rig.zip`: write the Blender add-on's installable zip.

Install it in Blender with Edit > Preferences > Add-ons > Install... (4.2+: Install from
Disk...), then enable "Tangible Rig live link"; its panel is in the 3D view's sidebar (N).
"""

from __future__ import annotations

import argparse
import sys

HELP = "write the Blender add-on (live link, recording, take import) as an installable zip"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "-o", "--output", default="tangible_rig.zip",
        help="the zip to write (default tangible_rig.zip)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from rig.blender.addon_zip import build_addon_zip

    path = build_addon_zip(args.output)
    print(
        f"wrote {path}: in Blender, Edit > Preferences > Add-ons > Install... this file, then "
        "enable 'Tangible Rig live link' (3D view sidebar, Tangible Rig tab)",
        file=sys.stderr,
    )
    return 0
