# ruff: noqa: E402
# Run by the `micropython` binary: drives the hub and module firmware with an in-memory HAL
# (no pty, no clock dependence) through a scripted scenario and prints every payload the hub
# sends, one "STEP name" line before each step. argv: firmware/lib path.
import sys
import time
from binascii import hexlify

sys.path.insert(0, sys.argv[1])
from armature import protocol as P
from armature.hub import Hub
from armature.module import ModuleFirmware


class Link:
    def __init__(self):
        self.peer = None

    def transact(self, req):
        return None if self.peer is None else self.peer.handle(req)


class ModHal:
    def __init__(self, rec, counts):
        self.rec = rec
        self.counts = counts
        self.links = [Link() for _ in rec["ports"]]

    def flash_load(self):
        return self.rec

    def flash_store(self, rec):
        self.rec = rec

    def read_sensor(self, i):
        return self.counts[i]

    def port_connected(self, p):
        return self.links[p].peer is not None

    def down_link(self, p):
        return self.links[p]


class HubHal:
    usb_kind = P.TRANSPORT_CDC

    def __init__(self):
        self.links = [Link(), Link()]
        self.port_count = 2
        self.out = bytearray()
        self.inbox = bytearray()

    def ticks_us(self):
        return time.ticks_us()

    def ticks_diff(self, a, b):
        return time.ticks_diff(a, b)

    def wait_us(self, us):
        pass

    def hub_config(self):
        return {"id": 1, "kind": 0, "axes": [], "ports": [[[0, 0, 0, 16384], [0, 10, 0]]] * 2}

    def serial_number(self):
        return "MEM"

    def device_name(self):
        return "mem hub"

    def port_connected(self, p):
        return self.links[p].peer is not None

    def down_link(self, p):
        return self.links[p]

    def usb_write(self, data):
        self.out.extend(data)

    def usb_read_into(self, buf):
        n = min(len(buf), len(self.inbox))
        buf[:n] = self.inbox[:n]
        self.inbox[:n] = b""
        return n

    def service(self):
        pass


def flush(hal):
    r = P.FrameReader()
    for p in r.feed(hal.out):
        print(hexlify(p).decode())
    hal.out[:] = b""


def full_scan(hub):
    hub._scan = hub._scan_tree()
    while hub._scan is not None:
        hub._step_scan()


bend = ModHal(
    {"id": 10, "kind": 2, "axes": [[0, 14, 100, 1]], "ports": [[[0, 0, 0, 16384], [0, 40, 0]]]},
    [1234],
)
term = ModHal({"id": 11, "kind": 6, "axes": [], "ports": []}, [])
bend_fw = ModuleFirmware(bend)
term_fw = ModuleFirmware(term)
bend.links[0].peer = term_fw
hal = HubHal()
hal.links[0].peer = bend_fw
hub = Hub(hal)

print("STEP boot")
hub.boot()
hub.send_topology()
flush(hal)

print("STEP sample")
hub._produce(5, 0)
flush(hal)

print("STEP move")  # the limb moves from hub port 0 to port 1 between two scans
hal.links[0].peer = None
hal.links[1].peer = bend_fw
hub._produce(6, 0)  # READ of port 0 fails: BUS_ERROR, TOPOLOGY_CHANGING
full_scan(hub)
hub._produce(7, 0)
flush(hal)

print("STEP sensor_fault")
bend.counts[0] = -1
hub._produce(8, 0)
bend.counts[0] = 2000
hub._produce(9, 0)
flush(hal)

print("STEP zero")
hal.inbox.extend(P.frame(bytes([P.ZERO_CALIBRATE, 9, 0, 10, 0, 0, 0])))
hub.poll_commands()
full_scan(hub)  # nothing changed physically: no further generation
flush(hal)

print("STEP commands")
for payload in (
    bytes([P.START_STREAM, 1, 0, 0xE8, 0x03]),  # 1000 Hz
    bytes([P.SET_RATE, 2, 0, 0xE9, 0x03]),  # 1001 Hz: BAD_ARGUMENT
    bytes([P.ZERO_CALIBRATE, 3, 0, 99, 0, 0, 0]),  # unknown module
    bytes([P.PING, 4, 0, 1, 2, 3, 4]),
    bytes([0x99, 5, 0]),  # unknown type: ignored
    bytes([P.STOP_STREAM, 6, 0, 0]),  # body too long: ignored
    bytes([P.HELLO_REQUEST, 7, 0, 1, 0]),
    bytes([P.REQUEST_TOPOLOGY, 8, 0]),
):
    hal.inbox.extend(P.frame(payload))
hub.poll_commands()
flush(hal)

print("STEP clock")  # the 64-bit device clock over a board whose ticks wrap every 2^30 µs


class WrapHal(HubHal):
    PERIOD = 1 << 30

    def __init__(self):
        super().__init__()
        self.t = self.PERIOD - 5000000  # 5 s before the first wrap

    def ticks_us(self):
        return self.t % self.PERIOD

    def ticks_diff(self, a, b):
        half = self.PERIOD // 2
        return (a - b + half) % self.PERIOD - half


whal = WrapHal()
start = whal.t
whub = Hub(whal)
ok = True
for _ in range(30):
    whal.t += 100000000  # 100 s per call, well within half a wrap period
    ok = ok and whub.now_us() == whal.t - start
print("CLOCK", "ok" if ok and whub.now_us() > 2 * WrapHal.PERIOD else "bad", whub.now_us())
