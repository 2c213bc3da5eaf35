"""`rig calibrate`: capture the puppet in the character's rest pose and store the offsets.

rig calibrate /dev/ttyACM0               prompt, capture, store in the user config dir
rig calibrate --mock --yes               the simulated armature, capture right away
rig calibrate PORT --device              also store the zero in the modules' own flash
rig calibrate PORT --samples 60 --character hero.glb

Offsets are stored per module id (calibration.toml in the config dir, `$RIG_CONFIG_DIR` to
move it), so they follow a module to another port; `rig view` applies them.
"""

from __future__ import annotations

import argparse
import math
import sys

HELP = "capture the puppet held in the character's rest pose and store the offsets per module"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "port", nargs="?", help='armature port ("/dev/ttyACM0", "hid:SERIAL", "sim:SERIAL")'
    )
    parser.add_argument("--mock", action="store_true", help="use the simulated armature")
    parser.add_argument(
        "--character", default="default", help="the character whose rest pose is held"
    )
    parser.add_argument(
        "--device",
        action="store_true",
        help="also zero the modules' firmware calibration (stored in each module's flash)",
    )
    parser.add_argument("--samples", type=int, default=30, help="samples to average (default 30)")
    parser.add_argument("--yes", "-y", action="store_true", help="capture now, without a prompt")
    parser.add_argument(
        "--output", help="calibration file to write (default: calibration.toml in the config dir)"
    )
    parser.add_argument(
        "--motion",
        default="static",
        help="with --mock: the simulator's motion while capturing (default static)",
    )


def run(args: argparse.Namespace) -> int:
    from rig.calibration import Calibration, capture_angles, describe
    from rig.errors import RigError
    from rig.live import close_device, open_device, sim_module_names

    if bool(args.port) == bool(args.mock):
        raise RigError("rig calibrate: give an armature PORT or --mock (one of them)")
    if not 1 <= args.samples <= 10000:
        raise RigError(f"rig calibrate: --samples must be 1..10000, not {args.samples}")
    from rig.formats import load_character

    character = load_character(args.character)
    # read the stored file first: a broken one is reported before the user holds the pose
    stored = Calibration.load(args.output) if args.output else Calibration.load()
    driver, sim = open_device("mock" if args.mock else args.port, motion=args.motion)
    try:
        topology = driver.topology
        n_joint = sum(1 for m in topology.modules if m.axes)
        print(
            f"armature: {len(topology.modules)} modules ({n_joint} joints, "
            f"{topology.channel_count} channels)"
        )
        if not args.yes:
            print(
                f"hold the puppet in the rest pose of {character.name!r}, press Enter",
                end="",
                flush=True,
            )
            try:
                input()
                if not sys.stdin.isatty():
                    print()
            except EOFError:
                print()  # end the prompt line before the error
                raise RigError(
                    "rig calibrate: no input to confirm the pose; pass --yes to capture now"
                ) from None
        if args.device:
            topology = driver.zero_calibrate()
            print("stored the current zero in the modules' firmware")
        timeout = max(3.0, args.samples / 50.0)
        topology, mean = capture_angles(driver, samples=args.samples, timeout_s=timeout)
        new = Calibration.from_angles(topology, mean, character=character.name)
        merged = stored.merged(new)
        path = merged.save(args.output) if args.output else merged.save()
        names = sim_module_names(sim)
        print(f"captured {args.samples} samples; offsets per module:")
        for line in describe(new, names=names):
            print("  " + line)
        worst = max((abs(x) for m in new.modules.values() for x in m.offsets), default=0.0)
        if worst > math.radians(30):
            print(
                f"note: a module read {math.degrees(worst):.0f} degrees away from its zero; "
                "check that the puppet really was in the rest pose"
            )
        print(f"stored {len(new.modules)} modules in {path}")
    finally:
        close_device(driver, sim)
    return 0
