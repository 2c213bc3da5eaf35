# The simulated armature: the real hub and module firmware under MicroPython's unix port.
#
# micropython firmware/sim/main.py --link /dev/pts/N [--usb cdc|hid]
#     [--assembly NAME|FILE] [--motion idle|wave|static|FILE] [--serial SN] [--seed N]
#     [--noise COUNTS] [--flash-dir DIR]
#
# The link is the slave side of a pseudo-terminal that stands for the USB cable; the host side
# (device/sim) relays it to the pty the host application opens. Prints one JSON line
# {"ready": true, ...} on stdout once booted, then answers control commands (hal.py).

import os
import sys

_here = sys.path[0] if sys.path[0] else "."
sys.path.insert(1, _here + "/../lib")

import assembly  # noqa: E402
import hal  # noqa: E402
import world as world_mod  # noqa: E402
from armature import protocol as P  # noqa: E402
from armature.hub import Hub  # noqa: E402

USAGE = (
    "usage: micropython firmware/sim/main.py --link PTY [--usb cdc|hid] [--assembly NAME|FILE]"
    " [--motion idle|wave|static|FILE] [--serial SN] [--seed N] [--noise COUNTS] [--flash-dir DIR]"
)


def parse_args(argv):
    opts = {
        "link": None,
        "usb": "cdc",
        "assembly": "humanoid",
        "motion": "idle",
        "serial": "SIM0001",
        "seed": "0",
        "noise": "0",
        "flash-dir": None,
    }
    i = 0
    while i < len(argv):
        a = argv[i]
        if not a.startswith("--") or a[2:] not in opts or i + 1 >= len(argv):
            raise ValueError("bad argument %r\n%s" % (a, USAGE))
        opts[a[2:]] = argv[i + 1]
        i += 2
    if not opts["link"]:
        raise ValueError("--link is required\n" + USAGE)
    if opts["usb"] not in ("cdc", "hid"):
        raise ValueError("--usb must be cdc or hid")
    return opts


def _mkdirs(path):
    cur = "/" if path.startswith("/") else ""
    for part in path.split("/"):
        if not part:
            continue
        cur += part
        try:
            os.mkdir(cur)
        except OSError:
            pass  # exists
        cur += "/"


def main():
    try:
        opts = parse_args(sys.argv[1:])
        path = opts["assembly"]
        if "/" not in path and not path.endswith(".json"):
            # a name of the library (humanoid, quadruped, snake, arm, tree): assemblies/NAME.json
            path = _here + "/assemblies/" + path + ".json"
        root = assembly.load(path)
        world = world_mod.World(int(opts["seed"]))
        world.set_noise(float(opts["noise"]))
        flash_dir = opts["flash-dir"] or "/tmp/tangible-rig-sim-flash-" + opts["serial"]
        _mkdirs(flash_dir)
        usb = P.TRANSPORT_HID if opts["usb"] == "hid" else P.TRANSPORT_CDC
        board = hal.Board(root, world, flash_dir, opts["link"], usb, opts["serial"])
        world.set_motion(opts["motion"])
    except (ValueError, OSError, ArithmeticError, MemoryError, RuntimeError) as exc:
        # bad input (int(1e999) is an OverflowError): one line on stderr, where the host looks
        sys.stderr.write("sim firmware: %s\n" % exc)
        sys.exit(2)
    hub = Hub(board.hub_hal)
    board.hub = hub
    hub.boot()
    sys.stdout.write(
        '{"ready": true, "modules": %d, "channels": %d}\n' % (len(hub.nodes), hub.channel_count)
    )
    try:
        while hub.running:
            hub.step()
    except OSError:
        # EIO on the link: the host closed the "USB cable"; a powered-off device just stops.
        sys.exit(0)
    except KeyboardInterrupt:
        sys.exit(0)
    except Exception as exc:  # noqa: BLE001  a firmware bug: say what it was, where the host looks
        # MicroPython's unix port prints an uncaught traceback on stdout, which the host reads
        # as control replies only; the host shows stderr (firmware_log) when the firmware dies.
        sys.stderr.write("sim firmware crashed: ")
        sys.print_exception(exc, sys.stderr)
        sys.exit(1)


main()
