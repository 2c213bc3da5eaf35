# Module firmware: what runs on every joint, splitter, terminal and extension module.
#
# A module answers bus requests from its up-link (bus.py): it identifies itself (ID, kind,
# axes with their stored calibration, child-port geometry, which down-ports are connected),
# reads its angle sensors, stores a zero calibration in its own flash, and forwards requests
# addressed further down the tree to the child on the addressed down-port.
#
# Everything hardware-specific goes through a ModuleHal (hal.py).

import struct

from armature import bus
from armature.protocol import KIND_AXES


class ConfigError(ValueError):
    pass


def check_config(cfg):
    """Validate a module flash record (dict) and return it; raise ConfigError naming the
    problem. Record: {"id": u32, "kind": 0..7, "axes": [[axis, bits, zero_counts, polarity]],
    "ports": [[[qx, qy, qz, qw] (Q14), [x, y, z] (mm)]]}."""
    try:
        module_id = int(cfg["id"])
        kind = int(cfg["kind"])
        axes = [tuple(int(v) for v in a) for a in cfg.get("axes", [])]
        ports = [
            (tuple(int(v) for v in p[0]), tuple(int(v) for v in p[1])) for p in cfg.get("ports", [])
        ]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ConfigError("module flash record is malformed: %r" % (exc,))
    if module_id <= 0 or module_id >= 0xFFFFFFFF:
        raise ConfigError("module id %d must be in 1..0xFFFFFFFE" % module_id)
    if kind not in KIND_AXES:
        raise ConfigError("module %d: unknown kind %d" % (module_id, kind))
    if len(axes) != len(KIND_AXES[kind]):
        raise ConfigError(
            "module %d: kind %d needs %d axes, flash has %d"
            % (module_id, kind, len(KIND_AXES[kind]), len(axes))
        )
    for a in axes:
        if len(a) != 4 or a[0] not in (0, 1, 2) or not 10 <= a[1] <= 16 or a[3] not in (1, -1):
            raise ConfigError("module %d: bad axis %r" % (module_id, a))
        if not 0 <= a[2] < (1 << a[1]):
            raise ConfigError("module %d: zero_counts %d out of range" % (module_id, a[2]))
    if len(ports) > 5:
        raise ConfigError("module %d: more than 5 ports" % module_id)
    for rot, off in ports:
        if len(rot) != 4 or len(off) != 3:
            raise ConfigError("module %d: bad port geometry" % module_id)
    return {"id": module_id, "kind": kind, "axes": [list(a) for a in axes], "ports": ports}


class ModuleFirmware:
    def __init__(self, hal):
        self.hal = hal
        cfg = check_config(hal.flash_load())
        self.module_id = cfg["id"]
        self.kind = cfg["kind"]
        self.axes = cfg["axes"]  # [axis, bits, zero_counts, polarity], zero updated by ZERO
        self.ports = cfg["ports"]
        self.axis_count = len(self.axes)
        self.port_count = len(self.ports)
        self.counts = [0] * self.axis_count  # last good reading per axis
        self._masks = [(1 << a[1]) - 1 for a in self.axes]
        self._reading = bytearray(2 + 2 * self.axis_count)
        self._read_request = bus.request(bus.OP_READ)
        self._identity_tail = bus.identity_record(
            self.module_id, self.kind, [tuple(a) for a in self.axes], self.ports, 0
        )
        self.read_sensors()  # so the first READ already holds real values

    def read_sensors(self):
        """Read every axis; return the fault bits. Faulted axes keep their last good count."""
        faults = 0
        hal = self.hal
        counts = self.counts
        for i in range(self.axis_count):
            c = hal.read_sensor(i)
            if c < 0:
                faults |= 1 << i
            else:
                counts[i] = c & self._masks[i]
        return faults

    def connected_ports(self):
        mask = 0
        for p in range(self.port_count):
            if self.hal.port_connected(p):
                mask |= 1 << p
        return mask

    def identity(self, connected):
        rec = bytearray(self._identity_tail)
        rec[7] = connected
        return bytes(rec)

    def handle(self, req):
        """Answer one bus request (bytes) from the up-link; None = no answer."""
        if len(req) < 2:
            return None
        op = req[0]
        n = req[1]
        if len(req) < 2 + n:
            return None
        if n:
            port = req[2]
            if port >= self.port_count or not self.hal.port_connected(port):
                return None
            fwd = bytes([op, n - 1]) + req[3:]
            return self.hal.down_link(port).transact(fwd)
        if op == bus.OP_READ:
            return self._read_subtree()
        if op == bus.OP_IDENTIFY:
            return self.identity(self.connected_ports())
        if op == bus.OP_ZERO:
            self.zero()
            return self.identity(self.connected_ports())
        return None

    def _read_subtree(self):
        faults = self.read_sensors()
        buf = self._reading
        counts = self.counts
        for i in range(self.axis_count):
            struct.pack_into("<H", buf, 2 + 2 * i, counts[i])
        buf[1] = faults
        if not self.port_count:
            buf[0] = 0
            return bytes(buf)
        parts = [None]
        mask = 0
        hal = self.hal
        for p in range(self.port_count):
            if hal.port_connected(p):
                r = hal.down_link(p).transact(self._read_request)
                if r is not None:
                    mask |= 1 << p
                    parts.append(r)
        buf[0] = mask
        parts[0] = bytes(buf)
        return b"".join(parts)

    def zero(self):
        """Store the current counts as every axis's zero_counts, in this module's flash."""
        self.read_sensors()
        for i in range(self.axis_count):
            self.axes[i][2] = self.counts[i]
        self.hal.flash_store(
            {
                "id": self.module_id,
                "kind": self.kind,
                "axes": [list(a) for a in self.axes],
                "ports": [[list(r), list(o)] for r, o in self.ports],
            }
        )
        self._identity_tail = bus.identity_record(
            self.module_id, self.kind, [tuple(a) for a in self.axes], self.ports, 0
        )
