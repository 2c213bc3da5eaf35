# The module bus: how the hub talks to the modules plugged into it.
#
# The bus is a tree of point-to-point links: each hub port and each module down-port is wired
# to the up-link of one child module (on hardware a UART pair plus a "connected" detect pin
# per connector, see firmware/README.md). A request travels down the tree along a route of
# port numbers; every module forwards it to the next hop and returns the answer up.
#
#   request  = op:u8 || route_len:u8 || route[route_len] || args
#
# This bus format is internal to the firmware (hub and module firmware are always updated
# together); it is not part of PROTOCOL.md. On a UART the same bytes travel framed with
# protocol.frame (COBS + CRC-32), see boards/rp2040/hal.py.
#
# Ops:
#   IDENTIFY  -> identity record of the addressed module (below)
#   READ      -> reading records of the addressed module's whole subtree, depth-first
#                pre-order, children by port number: one bus transaction reads a whole limb
#   ZERO      -> the module stores its current counts as zero_counts in its own flash and
#                answers with its new identity record
#
# identity record: module_id:u32 kind:u8 axis_count:u8 port_count:u8 connected:u8
#                  axes[axis_count] (axis:u8 bits:u8 zero_counts:u16 polarity:i8)
#                  ports[port_count] (rotation:i16[4] Q14, offset_mm:i16[3])
#   (`connected` bit p set: a child on down-port p answered; axes and ports are laid out
#   exactly as in a PROTOCOL.md MODULE body.)
# reading record:  connected:u8 faults:u8 counts:u16[axis_count]
#   (faults bit i: axis i's sensor reported a fault; counts[i] then holds its last good value)

import struct

from armature import protocol as P

OP_IDENTIFY = 1
OP_READ = 2
OP_ZERO = 3

IDENTITY_HEADER = 8  # bytes before the axes in an identity record
AXIS_SIZE = 5
PORT_SIZE = 14


def request(op, route=b"", args=b""):
    return bytes([op, len(route)]) + bytes(route) + args


def identity_record(module_id, kind, axes, ports, connected):
    """axes: list of (axis, bits, zero_counts, polarity); ports: list of (rotation4, offset3)."""
    parts = [struct.pack("<IBBBB", module_id, kind, len(axes), len(ports), connected)]
    P.pack_axes_ports(parts, axes, ports)
    return b"".join(parts)


def parse_identity(rec):
    """identity record -> (module_id, kind, axis_count, port_count, connected, axes_and_ports
    bytes); raises ValueError if the record is malformed."""
    if rec is None or len(rec) < IDENTITY_HEADER:
        raise ValueError("short identity record")
    module_id, kind, na, np, connected = struct.unpack_from("<IBBBB", rec, 0)
    if len(rec) != IDENTITY_HEADER + AXIS_SIZE * na + PORT_SIZE * np:
        raise ValueError("identity record length does not match its axis and port counts")
    return module_id, kind, na, np, connected, bytes(rec[IDENTITY_HEADER:])


def axes_of(rec):
    """Axes of an identity record as a list of (axis, bits, zero_counts, polarity)."""
    na = rec[5]
    return [struct.unpack_from("<BBHb", rec, IDENTITY_HEADER + AXIS_SIZE * i) for i in range(na)]
