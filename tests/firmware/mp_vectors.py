# ruff: noqa: UP031, E402
# Run by the `micropython` binary (not CPython): checks the firmware's protocol.py against the
# wire-protocol test vectors. argv: firmware/lib path, protocol.json, invalid_frames.json.
# Prints one JSON line per check: {"name", "ok", "detail"}.
import json
import sys
from binascii import hexlify, unhexlify

sys.path.insert(0, sys.argv[1])
from armature import protocol as P  # noqa: E402

TYPES = {
    "HELLO": P.HELLO,
    "TOPOLOGY_BEGIN": P.TOPOLOGY_BEGIN,
    "MODULE": P.MODULE,
    "TOPOLOGY_END": P.TOPOLOGY_END,
    "SAMPLE": P.SAMPLE,
    "ATTACHED": P.ATTACHED,
    "DETACHED": P.DETACHED,
    "PONG": P.PONG,
    "ACK": P.ACK,
    "LOG": P.LOG,
    "BUTTON": P.BUTTON,
    "HELLO_REQUEST": P.HELLO_REQUEST,
    "START_STREAM": P.START_STREAM,
    "STOP_STREAM": P.STOP_STREAM,
    "SET_RATE": P.SET_RATE,
    "REQUEST_TOPOLOGY": P.REQUEST_TOPOLOGY,
    "ZERO_CALIBRATE": P.ZERO_CALIBRATE,
    "PING": P.PING,
}


def encode(m):
    t = m["type"]
    if t == "HELLO":
        return P.hello_payload(
            (m["firmware_major"], m["firmware_minor"], m["firmware_patch"]),
            m["hub_id"],
            m["max_rate_hz"],
            m["transport"],
            m["serial_number"],
            m["device_name"],
        ), (m["protocol_major"], m["protocol_minor"])
    if t == "TOPOLOGY_BEGIN":
        return P.topology_begin_payload(
            m["generation"], m["module_count"], m["channel_count"]
        ), None
    if t == "TOPOLOGY_END":
        return P.topology_end_payload(m["generation"], m["module_count"]), None
    if t == "MODULE":
        axes = [
            (a["axis"], a["resolution_bits"], a["zero_counts"], a["polarity"]) for a in m["axes"]
        ]
        ports = [(p["rotation_q14"], p["offset_mm"]) for p in m["ports"]]
        return P.module_payload(
            m["generation"],
            m["index"],
            m["module_id"],
            m["kind"],
            m["parent_id"],
            m["parent_port"],
            axes,
            ports,
        ), None
    if t == "SAMPLE":
        return P.sample_payload(
            m["sequence"],
            m["device_time_us"],
            m["topology_generation"],
            m["counts"],
            m["faults"],
            m["flags"],
        ), None
    if t in ("ATTACHED", "DETACHED"):
        return P.event_payload(
            TYPES[t],
            m["generation"],
            m["module_id"],
            m["parent_id"],
            m["parent_port"],
            m["subtree_size"],
        ), None
    if t == "PONG":
        return P.pong_payload(m["token"], m["device_time_us"]), None
    if t == "ACK":
        return P.ack_payload(m["command_type"], m["token"], m["status"]), None
    if t == "LOG":
        return P.log_payload(m["level"], m["text"]), None
    if t == "BUTTON":
        return P.button_payload(m["button"], m["presses"], m["device_time_us"]), None
    raise ValueError("not a device message: " + t)


def expected_command(m):
    t = m["type"]
    c = TYPES[t]
    if t == "HELLO_REQUEST":
        return (c, m["token"], m["host_protocol_major"], m["host_protocol_minor"])
    if t in ("START_STREAM", "SET_RATE"):
        return (c, m["token"], m["rate_hz"])
    if t in ("STOP_STREAM", "REQUEST_TOPOLOGY"):
        return (c, m["token"])
    if t == "ZERO_CALIBRATE":
        return (c, m["token"], m["module_id"])
    if t == "PING":
        return (c, m["token"], m["ping_token"])
    raise ValueError(t)


def report(name, ok, detail=""):
    print(json.dumps({"name": name, "ok": ok, "detail": detail}))


def hx(b):
    return hexlify(b).decode()


with open(sys.argv[2]) as f:
    vectors = json.load(f)
for v in vectors:
    m = v["message"]
    name = v["name"]
    frame = unhexlify(v["frame_hex"])
    payload = unhexlify(v["payload_hex"])
    try:
        if v["direction"] == "device_to_host":
            got, proto = encode(m)
            if proto is not None and proto != (P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR):
                # The firmware only speaks its own version: patch the version bytes in.
                got = bytes([got[0], proto[0], proto[1]]) + got[3:]
            ok = got == payload and P.frame(got) == frame
            report(name, ok, "" if ok else "payload %s frame %s" % (hx(got), hx(P.frame(got))))
        else:
            r = P.FrameReader()
            out = r.feed(frame)
            if len(out) != 1 or out[0] != payload:
                report(name, False, "reader delivered %r" % (out,))
                continue
            cmd = P.decode_command(out[0])
            exp = expected_command(m)
            report(name, cmd == exp, "decoded %r expected %r" % (cmd, exp))
    except Exception as exc:  # noqa: BLE001
        report(name, False, "%s: %s" % (type(exc).__name__, exc))

# Invalid frames: the reader (plus the command decoder for host commands) delivers nothing,
# and a valid frame right after still decodes.
good = P.frame(bytes([P.PING, 1, 0, 4, 3, 2, 1]))
with open(sys.argv[3]) as f:
    invalid = json.load(f)
for v in invalid:
    r = P.FrameReader()
    out = r.feed(unhexlify(v["frame_hex"]))
    delivered = []
    for p in out:
        try:
            delivered.append(P.decode_command(p))
        except P.ProtocolError:
            pass
    after = r.feed(good)
    ok = not delivered and len(after) == 1 and P.decode_command(after[0]) == (P.PING, 1, 0x01020304)
    report("invalid:" + v["name"], ok, "delivered %r then %r" % (delivered, after))
