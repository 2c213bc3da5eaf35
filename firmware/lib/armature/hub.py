# Hub firmware: the module at the root of the armature, with the USB connection.
#
# The hub scans its bus tree depth-first (a full scan starts every 100 ms and advances one bus
# transaction per main-loop pass, in the slack between samples, so scanning never delays a
# sample), reports attach/detach with a new topology generation, streams SAMPLE frames at the
# set rate with 64-bit device timestamps, and answers host commands (PROTOCOL.md).
#
# Over USB HID it cuts the frame stream into 64-byte reports (PROTOCOL.md section 7) and keeps
# the stream rate within what one report per millisecond carries.

import struct

from armature import bus
from armature import protocol as P
from armature.module import check_config

FIRMWARE_VERSION = (1, 0, 0)
MAX_RATE_HZ = 1000
SCAN_INTERVAL_US = 100000  # a full scan starts at least every 100 ms (spec: <= 250 ms)
SCAN_SLACK_US = 300  # advance the scan only if the next sample is this far away
CATCH_UP_US = (
    20000  # a late sample within this is produced late (a burst); beyond, periods are skipped
)
HID_QUEUE_LIMIT = 8192  # bytes of frame stream waiting for HID reports
MAX_WAIT_US = 2000  # longest sleep per pass, so commands are answered promptly at low rates
BUTTON_DEBOUNCE_US = 20000  # a button level must hold this long to count (PROTOCOL.md 6.1)
CAPTURE_BUTTON = 0

_READ = bus.request(bus.OP_READ)
_IDENTIFY = bus.OP_IDENTIFY


class Node:
    """One module of the topology. `record` is its bus identity record."""

    def __init__(self, record, parent_id, parent_port, hub_port, route, depth):
        module_id, kind, na, np, connected, tail = bus.parse_identity(record)
        self.module_id = module_id
        self.kind = kind
        self.axis_count = na
        self.port_count = np
        self.connected = connected  # down-ports whose child answered (set by the scan)
        self.record = record
        self.parent_id = parent_id
        self.parent_port = parent_port
        self.hub_port = hub_port  # -1 for the hub itself
        self.route = route  # ports below the hub port
        self.depth = depth

    def same_identity(self, other):
        a = self.record
        b = other.record
        return a[:7] == b[:7] and a[8:] == b[8:]


class Hub:
    def __init__(self, hal):
        self.hal = hal
        cfg = check_config(hal.hub_config())
        if cfg["kind"] != P.KIND_HUB:
            raise ValueError("hub flash record has kind %d, expected 0 (HUB)" % cfg["kind"])
        self.hub_id = cfg["id"]
        self.hub_ports = cfg["ports"]
        self.usb_kind = hal.usb_kind
        self.running = True
        # clock
        self._tlast = hal.ticks_us()
        self._t64 = 0
        # stream state
        self.streaming = False
        self.rate_hz = 100
        self.period_us = 10000
        self.next_due = 0
        self.sequence = 0
        self.overruns = 0
        # topology
        self.generation = 0
        self.nodes = [self._hub_node(0)]
        self.channel_count = 0
        self._module_payloads = []
        self._plan = []
        self._fault_bits = []
        self._sample = bytearray(P.sample_size(P.MAX_CHANNELS))
        self._sample_mv = memoryview(self._sample)
        self._sample_len = 0
        self._scan = None
        self._scan_started = -SCAN_INTERVAL_US
        self._urgent = False
        # USB
        self._enc = P.FrameEncoder()
        self._reader = P.FrameReader()
        self._rx = bytearray(256)
        self._rx_mv = memoryview(self._rx)
        self._hidq = bytearray()
        self._report = bytearray(P.HID_REPORT)
        self._last_report_us = -1000000
        self.hid_dropped = 0
        # the capture button: debounced level, raw level and when it last changed, the time
        # of the first closed reading of the press under way (None: none), presses since boot
        self._button_down = False
        self._button_raw = False
        self._button_changed = 0
        self._button_edge = None
        self.button_presses = 0
        self._apply_topology(self.nodes)

    # --- clock ---------------------------------------------------------------------------

    def now_us(self):
        """µs since boot, 64-bit: the board's wrapping ticks extended."""
        t = self.hal.ticks_us()
        self._t64 += self.hal.ticks_diff(t, self._tlast)
        self._tlast = t
        return self._t64

    # --- output ----------------------------------------------------------------------------

    def send(self, payload):
        self._write(P.frame(payload))

    def _write(self, data):
        if self.usb_kind == P.TRANSPORT_HID:
            if len(self._hidq) + len(data) > HID_QUEUE_LIMIT:
                self.hid_dropped += 1  # whole frames only, so the host resynchronises cleanly
                return
            self._hidq.extend(data)
            self._pump_hid()
        else:
            self.hal.usb_write(data)

    def _pump_hid(self):
        q = self._hidq
        r = self._report
        while q:
            n = len(q) if len(q) < P.HID_DATA else P.HID_DATA
            if n < P.HID_DATA:
                # A partial report only when the endpoint has been idle for a period: under
                # load the tail waits for the next frame and reports leave full, so the
                # stream keeps up with one report per ms instead of queueing up.
                now = self.now_us()
                if now - self._last_report_us < 1000:
                    return
            r[0] = n
            r[1 : 1 + n] = q[:n]
            if n < P.HID_DATA:
                for i in range(1 + n, P.HID_REPORT):
                    r[i] = 0
            if not self.hal.hid_send(r):
                return
            self._last_report_us = self.now_us()
            q[:n] = b""

    def log(self, level, text):
        self.send(P.log_payload(level, text))

    def send_hello(self):
        self.send(
            P.hello_payload(
                FIRMWARE_VERSION,
                self.hub_id,
                MAX_RATE_HZ,
                self.usb_kind,
                self.hal.serial_number(),
                self.hal.device_name(),
            )
        )

    def send_topology(self):
        gen = self.generation
        n = len(self.nodes)
        self.send(P.topology_begin_payload(gen, n, self.channel_count))
        for i in range(n):
            p = bytearray(self._module_payloads[i])
            struct.pack_into("<H", p, 1, gen)
            self.send(p)
        self.send(P.topology_end_payload(gen, n))

    # --- topology ----------------------------------------------------------------------

    def _hub_node(self, connected):
        rec = bus.identity_record(self.hub_id, P.KIND_HUB, [], self.hub_ports, connected)
        return Node(rec, 0, 0xFF, -1, b"", 0)

    def _apply_topology(self, nodes):
        """Make `nodes` the current topology: MODULE payloads, sample layout, read plan."""
        self.nodes = nodes
        payloads = []
        plan = {}
        channel = 0
        for i in range(len(nodes)):
            nd = nodes[i]
            rec = nd.record
            payloads.append(
                struct.pack(
                    "<BHBIBIBBB",
                    P.MODULE,
                    0,
                    i,
                    nd.module_id,
                    nd.kind,
                    nd.parent_id,
                    nd.parent_port,
                    nd.axis_count,
                    nd.port_count,
                )
                + rec[bus.IDENTITY_HEADER :]
            )
            if nd.hub_port >= 0:
                entry = plan.get(nd.hub_port)
                if entry is None:
                    entry = plan[nd.hub_port] = [0, []]
                off = entry[0]
                entry[1].append(
                    (
                        off,
                        nd.connected,
                        2 * nd.axis_count,
                        17 + 2 * channel,
                        channel,
                        nd.axis_count,
                        i,
                    )
                )
                entry[0] = off + 2 + 2 * nd.axis_count
            channel += nd.axis_count
        self._module_payloads = payloads
        self.channel_count = channel
        self._plan = [(self.hal.down_link(p), plan[p][0], plan[p][1]) for p in sorted(plan)]
        self._fault_bits = [0] * len(nodes)
        c = channel
        self._sample_len = P.sample_size(c)
        self._faults_at = 17 + 2 * c
        s = self._sample
        for i in range(len(s)):
            s[i] = 0
        if self.usb_kind == P.TRANSPORT_HID and c and not P.hid_rate_fits(self.rate_hz, c):
            fit = P.HID_LINK_BUDGET // P.hid_link_bytes(c)
            self.log(
                2,
                "HID: %d channels fit at most %d Hz; rate lowered from %d" % (c, fit, self.rate_hz),
            )
            self._set_rate(fit)

    def _scan_tree(self):
        """Generator: one bus transaction per step; returns the scanned node list."""
        hal = self.hal
        nodes = [None]
        mask = 0
        ids = {self.hub_id: True}
        for p in range(hal.port_count):
            if not hal.port_connected(p):
                continue
            ok = yield from self._scan_sub(hal.down_link(p), p, b"", self.hub_id, p, 1, nodes, ids)
            if ok:
                mask |= 1 << p
        nodes[0] = self._hub_node(mask)
        return nodes

    def _scan_sub(self, link, hub_port, route, parent_id, parent_port, depth, nodes, ids):
        rec = link.transact(bus.request(_IDENTIFY, route))
        yield
        try:
            node = Node(rec, parent_id, parent_port, hub_port, route, depth)
        except ValueError:
            return False
        if node.module_id in ids or len(nodes) >= P.MAX_MODULES:
            return False  # a duplicate ID or too many modules: leave this subtree out
        channels = 0
        for n in nodes[1:]:
            channels += n.axis_count
        if channels + node.axis_count > P.MAX_CHANNELS:
            return False
        ids[node.module_id] = True
        nodes.append(node)
        answered = 0
        for q in range(node.port_count):
            if node.connected & (1 << q):
                ok = yield from self._scan_sub(
                    link, hub_port, route + bytes([q]), node.module_id, q, depth + 1, nodes, ids
                )
                if ok:
                    answered |= 1 << q
        node.connected = answered
        return True

    def _step_scan(self):
        try:
            next(self._scan)
        except StopIteration as done:
            self._scan = None
            self._urgent = False
            self._finish_scan(done.value)

    def _emit(self, event, nodes, root, size):
        self.generation = (self.generation + 1) & 0xFFFF
        if event:
            self.send(
                P.event_payload(
                    event, self.generation, root.module_id, root.parent_id, root.parent_port, size
                )
            )
        self._apply_topology(nodes)
        self.send_topology()

    def _finish_scan(self, new):
        """Compare a finished scan with the current topology; report every change.

        Each detached and each attached subtree gets its own generation, event and topology;
        a calibration change alone gets a generation and a topology."""
        old = self.nodes
        old_by_id = {}
        for n in old:
            old_by_id[n.module_id] = n
        new_by_id = {}
        for n in new:
            new_by_id[n.module_id] = n
        removed = {}
        for n in old[1:]:
            m = new_by_id.get(n.module_id)
            if m is None or m.parent_id != n.parent_id or m.parent_port != n.parent_port:
                removed[n.module_id] = True
        added = {}
        for n in new[1:]:
            m = old_by_id.get(n.module_id)
            if m is None or m.parent_id != n.parent_id or m.parent_port != n.parent_port:
                added[n.module_id] = True
        events = 0
        gone = {}
        for i in range(1, len(old)):
            r = old[i]
            if r.module_id in removed and r.parent_id not in removed:
                sub = _subtree(old, i)
                gone.update(sub)
                # Kept modules are taken from the new scan (their connected masks are current).
                cur = [new[0]]
                for n in old[1:]:
                    if n.module_id not in gone:
                        cur.append(n if n.module_id in removed else new_by_id[n.module_id])
                self._emit(P.DETACHED, cur, r, len(sub))
                events += 1
        if added:
            keep = {}
            for n in new:
                if n.module_id not in added:
                    keep[n.module_id] = True
            for i in range(1, len(new)):
                a = new[i]
                if a.module_id in added and a.parent_id not in added:
                    sub = _subtree(new, i)
                    keep.update(sub)
                    cur = [n for n in new if n.module_id in keep]
                    self._emit(P.ATTACHED, cur, a, len(sub))
                    events += 1
        if events:
            return
        for n in new:
            if not n.same_identity(old_by_id[n.module_id]):
                self._emit(0, new, None, 0)  # calibration or geometry changed
                return

    # --- streaming ---------------------------------------------------------------------

    def _set_rate(self, hz):
        self.rate_hz = hz
        self.period_us = 1000000 // hz

    def _produce(self, t_us, flags):
        """Read every hub port's subtree, fill and send one SAMPLE."""
        s = self._sample
        for link, exp_len, entries in self._plan:
            r = link.transact(_READ)
            if r is None or len(r) != exp_len:
                flags |= P.FLAG_BUS_ERROR
                self._mismatch()
                continue
            for off, mask, nb, dst, ch0, na, idx in entries:
                if r[off] != mask:
                    flags |= P.FLAG_BUS_ERROR
                    self._mismatch()
                    break
                s[dst : dst + nb] = r[off + 2 : off + 2 + nb]
                fb = r[off + 1]
                if fb != self._fault_bits[idx]:
                    self._set_faults(ch0, na, fb)
                    self._fault_bits[idx] = fb
        if self._urgent:
            flags |= P.FLAG_TOPOLOGY_CHANGING
        struct.pack_into(
            "<BIQHBB",
            s,
            0,
            P.SAMPLE,
            self.sequence,
            t_us,
            self.generation,
            self.channel_count,
            flags,
        )
        self.sequence = (self.sequence + 1) & 0xFFFFFFFF
        self._write(self._enc.encode(s, self._sample_len))

    def _set_faults(self, ch0, na, bits):
        s = self._sample
        base = self._faults_at
        for i in range(na):
            ch = ch0 + i
            if bits & (1 << i):
                s[base + (ch >> 3)] |= 1 << (ch & 7)
            else:
                s[base + (ch >> 3)] &= ~(1 << (ch & 7)) & 0xFF

    def _mismatch(self):
        # The tree no longer looks like the topology: rescan now (once per change).
        if not self._urgent:
            self._urgent = True
            self._scan = None

    # --- commands ----------------------------------------------------------------------

    def _poll_button(self, now):
        """Debounce the capture button; send BUTTON on a press (PROTOCOL.md 6.1)."""
        raw = self.hal.button_down()
        if raw != self._button_raw:
            self._button_raw = raw
            self._button_changed = now
            if raw and self._button_edge is None and not self._button_down:
                self._button_edge = now
            return
        if now - self._button_changed < BUTTON_DEBOUNCE_US:
            return
        if raw != self._button_down:
            self._button_down = raw
            if raw:
                self.button_presses = (self.button_presses + 1) & 0xFFFF
                edge = self._button_edge if self._button_edge is not None else now
                self.send(P.button_payload(CAPTURE_BUTTON, self.button_presses, edge))
            self._button_edge = None
        elif not raw:
            self._button_edge = None  # a glitch shorter than the debounce: no press

    def poll_commands(self):
        if self.usb_kind == P.TRANSPORT_HID:
            while True:
                rep = self.hal.hid_receive()
                if rep is None:
                    return
                data = P.hid_report_data(rep)
                if data:
                    for payload in self._reader.feed(data):
                        self._command(payload)
        else:
            while True:
                n = self.hal.usb_read_into(self._rx)
                if not n:
                    return
                for payload in self._reader.feed(self._rx_mv[:n]):
                    self._command(payload)

    def _command(self, payload):
        try:
            cmd = P.decode_command(payload)
        except P.ProtocolError:
            return  # unknown or malformed: ignored (PROTOCOL.md section 2)
        t = cmd[0]
        token = cmd[1]
        status = P.OK
        if t == P.HELLO_REQUEST:
            self.send_hello()
        elif t == P.START_STREAM or t == P.SET_RATE:
            status = self._rate_status(cmd[2])
            if status == P.OK:
                self._set_rate(cmd[2])
                now = self.now_us()
                if t == P.START_STREAM and not self.streaming:
                    self.next_due = now
                    self.streaming = True
                elif self.next_due > now + self.period_us:
                    self.next_due = now + self.period_us  # a faster rate takes effect now
        elif t == P.STOP_STREAM:
            self.streaming = False
        elif t == P.REQUEST_TOPOLOGY:
            self.send_topology()
        elif t == P.ZERO_CALIBRATE:
            status = self._zero(cmd[2])
        elif t == P.PING:
            self.send(P.pong_payload(cmd[2], self.now_us()))
        self.send(P.ack_payload(t, token, status))

    def _rate_status(self, hz):
        if hz < 1 or hz > MAX_RATE_HZ:
            return P.BAD_ARGUMENT
        if self.usb_kind == P.TRANSPORT_HID and not P.hid_rate_fits(hz, max(self.channel_count, 1)):
            return P.BAD_ARGUMENT
        return P.OK

    def _zero(self, module_id):
        if self._urgent:
            return P.BUSY
        targets = []
        for i in range(1, len(self.nodes)):
            n = self.nodes[i]
            if module_id == P.ALL_MODULES or n.module_id == module_id:
                targets.append(i)
        if not targets and module_id != self.hub_id and module_id != P.ALL_MODULES:
            return P.UNKNOWN_MODULE
        nodes = list(self.nodes)
        changed = False
        for i in targets:
            n = nodes[i]
            if not n.axis_count:
                continue
            rec = self.hal.down_link(n.hub_port).transact(bus.request(bus.OP_ZERO, n.route))
            try:
                fresh = Node(rec, n.parent_id, n.parent_port, n.hub_port, n.route, n.depth)
            except ValueError:
                return P.UNKNOWN_MODULE if module_id != P.ALL_MODULES else P.BUSY
            fresh.connected = n.connected
            nodes[i] = fresh
            changed = True
        if changed:
            self._scan = None  # a scan in flight holds the old calibration
            self._emit(0, nodes, None, 0)
        return P.OK

    # --- main loop ---------------------------------------------------------------------

    def boot(self):
        self.send_hello()
        # First scan runs to completion before streaming can start, so the first
        # REQUEST_TOPOLOGY already sees the whole tree.
        gen = self._scan_tree()
        try:
            while True:
                next(gen)
        except StopIteration as done:
            self._apply_topology(done.value)  # the boot topology: generation 0, no events
        self._scan_started = self.now_us()

    def step(self):
        """One main-loop pass: sample if due, commands, HID reports, one scan step, sleep."""
        hal = self.hal
        now = self.now_us()
        if self.streaming and now >= self.next_due:
            flags = 0
            late = now - self.next_due
            if late > CATCH_UP_US and late > 2 * self.period_us:
                flags = P.FLAG_OVERRUN
                self.overruns += 1
                self.next_due = now + self.period_us
            else:
                self.next_due += self.period_us
            if self.channel_count:
                self._produce(now, flags)
        self._poll_button(now)
        self.poll_commands()
        if self._hidq:
            self._pump_hid()
        now = self.now_us()
        if self._scan is None and (self._urgent or now - self._scan_started >= SCAN_INTERVAL_US):
            self._scan = self._scan_tree()
            self._scan_started = now
        if self._scan is not None and (
            not self.streaming
            or self.next_due - now > SCAN_SLACK_US
            or self._urgent
            or now - self._scan_started > 2 * SCAN_INTERVAL_US  # no slack for long: go anyway
        ):
            self._step_scan()
        hal.service()
        if self.streaming:
            wait = self.next_due - self.now_us()
            if wait > MAX_WAIT_US:
                wait = MAX_WAIT_US
        else:
            wait = MAX_WAIT_US
        if self._hidq and wait > 250:
            wait = 250
        if wait > 0:
            hal.wait_us(wait)

    def run(self):
        self.boot()
        while self.running:
            self.step()


def _subtree(nodes, i):
    """IDs of nodes[i] and its descendants (they follow it in depth-first order)."""
    d = nodes[i].depth
    sub = {nodes[i].module_id: True}
    j = i + 1
    while j < len(nodes) and nodes[j].depth > d:
        sub[nodes[j].module_id] = True
        j += 1
    return sub
