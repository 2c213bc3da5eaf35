# The unix HAL: the hub firmware runs against a pseudo-terminal (the "USB" link), and every
# module of the assembly is an in-process ModuleFirmware on a simulated bus, reading its
# sensors from the World (world.py). Flash is one JSON file per module in a directory.
#
# Control commands (JSON lines on stdin, one JSON reply line each on stdout):
#   {"cmd": "attach", "parent": ID, "port": P, "subtree": NODE}   hot-plug a subtree
#   {"cmd": "detach", "module": ID}                                unplug a module's subtree
#   {"cmd": "noise", "std": COUNTS}                                Gaussian sensor noise
#   {"cmd": "fault", "module": ID, "axis": I or null, "on": BOOL}  sensor fault injection
#   {"cmd": "stall", "ms": N}                                      firmware hangs for N ms
#   {"cmd": "motion", "motion": "idle"|"wave"|"static"|PATH|{...}} motion script
#   {"cmd": "button", "ms": N}                                     press the capture button
#                                                                  for N ms (default 80),
#                                                                  with 4 ms of contact bounce
#   {"cmd": "quit"}

import json
import os
import select
import sys
import termios
import time

import assembly
from armature import protocol as P
from armature.module import ModuleFirmware

HID_TOKENS_MAX = 2  # reports the simulated interrupt endpoint can hold ahead of the host
BUTTON_BOUNCE_US = 1000  # a simulated press bounces: closed, open, closed, open, each this long


class SimLink:
    """A bus link: the parent calls transact, the child's firmware answers in-process."""

    def __init__(self):
        self.peer = None

    def transact(self, request):
        peer = self.peer
        if peer is None:
            return None
        return peer.handle(request)


class SimModuleHal:
    def __init__(self, board, node):
        self.board = board
        self.module_id = int(node["id"])
        self.flash_path = board.flash_dir + "/module-%d.json" % self.module_id
        self.links = [SimLink() for _ in assembly.ports_of(node)]
        self.channels = board.world.channels.get(self.module_id, [])
        self._world = board.world

    def flash_load(self):
        with open(self.flash_path) as f:
            return json.load(f)

    def flash_store(self, record):
        tmp = self.flash_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(record, f)
        os.rename(tmp, self.flash_path)

    def read_sensor(self, i):
        return self._world.read(self.channels[i])

    def port_connected(self, port):
        return self.links[port].peer is not None

    def down_link(self, port):
        return self.links[port]


def _open_raw(path):
    f = open(path, "r+b")
    fd = f.fileno()
    termios.setraw(fd)
    attrs = termios.tcgetattr(fd)
    # VMIN = VTIME = 0: a read returns what is there instead of waiting for a full buffer
    attrs[6][6] = 0
    attrs[6][5] = 0
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    return f


class SimHubHal:
    def __init__(self, board, link_path, usb_kind, serial, hub_node):
        self.board = board
        self.usb_kind = usb_kind
        self._serial = serial
        self._link = _open_raw(link_path)
        self._poll = select.poll()
        self._poll.register(self._link, select.POLLIN)
        self._wait = select.poll()
        self._wait.register(self._link, select.POLLIN)
        self.stdin_open = True
        self._wait.register(sys.stdin, select.POLLIN)
        self._hub_node = hub_node
        self.links = [SimLink() for _ in assembly.ports_of(hub_node)]
        self.port_count = len(self.links)
        self._flash_path = board.flash_dir + "/module-%d.json" % int(hub_node["id"])
        self._rep = bytearray(P.HID_REPORT)
        self._rep_n = 0
        self._tokens = HID_TOKENS_MAX
        self._token_t = time.ticks_us()
        self._service_t = time.ticks_ms()
        self._button_t = None  # ticks_us when the simulated press began; None: not pressed
        self._button_us = 0

    # clock
    def ticks_us(self):
        return time.ticks_us()

    def ticks_diff(self, a, b):
        return time.ticks_diff(a, b)

    def wait_us(self, us):
        if us >= 2000:
            self._wait.poll(us // 1000)
        else:
            time.sleep_us(us)

    # identity
    def hub_config(self):
        with open(self._flash_path) as f:
            return json.load(f)

    def serial_number(self):
        return self._serial

    def device_name(self):
        return "Tangible Rig sim hub"

    # bus
    def port_connected(self, port):
        return self.links[port].peer is not None

    def down_link(self, port):
        return self.links[port]

    # USB CDC
    def _check_hangup(self):
        for _, ev in self._poll.poll(0):
            if ev & (select.POLLHUP | select.POLLERR):
                raise SystemExit(0)  # the host side of the "USB cable" is gone: power off
            if ev & select.POLLIN:
                return True
        return False

    def usb_write(self, data):
        self._link.write(data)

    def usb_read_into(self, buf):
        if not self._check_hangup():
            return 0
        n = self._link.readinto(buf)
        return n or 0

    # USB HID: 64-byte reports on the same pty; the interrupt endpoint carries one per ms
    def hid_send(self, report):
        now = time.ticks_us()
        dt = time.ticks_diff(now, self._token_t)
        if dt >= 1000:
            self._tokens += dt // 1000
            if self._tokens > HID_TOKENS_MAX:
                self._tokens = HID_TOKENS_MAX
            self._token_t = time.ticks_add(self._token_t, (dt // 1000) * 1000)
        if self._tokens < 1:
            return False
        self._tokens -= 1
        self._link.write(report)
        return True

    def hid_receive(self):
        if not self._check_hangup():
            return None
        mv = memoryview(self._rep)
        n = self._link.readinto(mv[self._rep_n :])
        if not n:
            return None
        self._rep_n += n
        if self._rep_n < P.HID_REPORT:
            return None
        self._rep_n = 0
        return bytes(self._rep)

    # the capture button
    def press_button(self, ms):
        self._button_t = time.ticks_us()
        self._button_us = int(ms) * 1000

    def button_down(self):
        if self._button_t is None:
            return False
        dt = time.ticks_diff(time.ticks_us(), self._button_t)
        if dt >= self._button_us:
            self._button_t = None
            return False
        if dt < 4 * BUTTON_BOUNCE_US:
            return (dt // BUTTON_BOUNCE_US) % 2 == 0  # the contact bounces first
        return True

    def service(self):
        now = time.ticks_ms()
        if time.ticks_diff(now, self._service_t) < 5:
            return
        self._service_t = now
        if not self.stdin_open:
            return
        for obj, ev in self._wait.poll(0):
            if obj is sys.stdin or (hasattr(obj, "fileno") and obj.fileno() == 0):
                line = sys.stdin.readline()
                if not line:
                    self.stdin_open = False  # nobody controls us any more: keep running
                    self._wait.unregister(sys.stdin)
                    return
                self.board.control(line)


class Board:
    """The simulated armature: world, modules, bus links, the hub HAL and control commands."""

    def __init__(self, root, world, flash_dir, link_path, usb_kind, serial):
        self.world = world
        self.flash_dir = flash_dir
        self.modules = {}  # id -> (ModuleFirmware, hal, node, parent id, port)
        self.nodes = {}  # id -> assembly node (live tree)
        self.root = root
        hub_id = int(root["id"])
        self.nodes[hub_id] = root
        self._provision(root)
        self.hub_hal = SimHubHal(self, link_path, usb_kind, serial, root)
        self.hub = None
        for child in root.get("children", []):
            self._plug(hub_id, child["port"], child)

    def _provision(self, node):
        """Factory provisioning: write the module's flash record unless it already holds one
        for the same module (a re-zeroed calibration survives reboots)."""
        rec = assembly.flash_record(node)
        path = self.flash_dir + "/module-%d.json" % rec["id"]
        try:
            with open(path) as f:
                old = json.load(f)
            if old.get("kind") == rec["kind"] and len(old.get("axes", [])) == len(rec["axes"]):
                return
        except (OSError, ValueError):
            pass
        with open(path, "w") as f:
            json.dump(rec, f)

    def _link_of(self, parent_id, port):
        if parent_id == int(self.root["id"]):
            links = self.hub_hal.links
        else:
            entry = self.modules.get(parent_id)
            if entry is None:
                raise ValueError("no module with id %d is plugged in" % parent_id)
            links = entry[1].links
        if not 0 <= port < len(links):
            raise ValueError("module %d has no port %d" % (parent_id, port))
        return links[port]

    def _plug(self, parent_id, port, subtree):
        link = self._link_of(parent_id, port)
        if link.peer is not None:
            raise ValueError("port %d of module %d is already in use" % (port, parent_id))
        # Build the whole subtree first, then connect it with one assignment (one "plug").
        firmware = None
        for node, parent in assembly.walk(subtree):
            mid = int(node["id"])
            self.world.add_module(mid, node.get("name", ""), assembly.axes_of(node))
            self._provision(node)
            hal = SimModuleHal(self, node)
            fw = ModuleFirmware(hal)
            pid = parent_id if parent is None else int(parent["id"])
            pport = port if parent is None else node["port"]
            self.modules[mid] = (fw, hal, node, pid, pport)
            self.nodes[mid] = node
            if parent is None:
                firmware = fw
            else:
                self.modules[pid][1].links[pport].peer = fw
        link.peer = firmware

    def attach(self, parent_id, port, subtree):
        seen = {}
        for mid in self.nodes:
            seen[mid] = True
        if not isinstance(subtree, dict):
            raise ValueError("subtree must be a module object")
        subtree = dict(subtree)
        subtree["port"] = port
        assembly.check_tree(subtree, False, seen)
        self._plug(parent_id, port, subtree)
        parent = self.nodes[parent_id]
        parent.setdefault("children", []).append(subtree)

    def detach(self, module_id):
        entry = self.modules.get(module_id)
        if entry is None:
            raise ValueError("no module with id %d is plugged in" % module_id)
        _, _, node, pid, pport = entry
        self._link_of(pid, pport).peer = None
        for n, _ in assembly.walk(node):
            mid = int(n["id"])
            self.modules.pop(mid, None)
            self.nodes.pop(mid, None)
            self.world.channels.pop(mid, None)
        parent = self.nodes.get(pid)
        if parent is not None:
            parent["children"] = [c for c in parent.get("children", []) if c is not node]
        return node

    def control(self, line):
        reply = {"ok": True}
        try:
            cmd = json.loads(line)
            op = cmd.get("cmd")
            if op == "attach":
                self.attach(int(cmd["parent"]), int(cmd["port"]), cmd["subtree"])
            elif op == "detach":
                reply["subtree"] = self.detach(int(cmd["module"]))
            elif op == "noise":
                self.world.set_noise(float(cmd["std"]))
            elif op == "fault":
                axis = cmd.get("axis")
                self.world.set_fault(
                    int(cmd["module"]), None if axis is None else int(axis), cmd.get("on", True)
                )
            elif op == "stall":
                ms = int(cmd["ms"])
                self._reply(reply)
                time.sleep_ms(ms)
                return
            elif op == "motion":
                self.world.set_motion(cmd["motion"])
            elif op == "button":
                ms = int(cmd.get("ms", 80))
                if not 1 <= ms <= 60000:
                    raise ValueError("button ms must be 1..60000, not %d" % ms)
                self.hub_hal.press_button(ms)
            elif op == "quit":
                self._reply(reply)
                raise SystemExit(0)
            else:
                raise ValueError("unknown control command %r" % (op,))
        except (ValueError, KeyError, TypeError, ArithmeticError, MemoryError, RuntimeError) as exc:
            # a bad command is answered, never fatal: int(inf) is an OverflowError, a deeply
            # nested line a MemoryError or RuntimeError (recursion) in MicroPython's json
            reply = {"ok": False, "error": str(exc) or type(exc).__name__}
        self._reply(reply)

    def _reply(self, obj):
        sys.stdout.write(json.dumps(obj) + "\n")
