# Assembly files of the simulated armature: which modules are plugged into which ports.
#
# {"name": "...", "root": NODE}
# NODE = {"id": u32, "name": str, "kind": "HUB" | "TWIST" | ... (or 0..7), "port": parent port
#         (children only), "axes": [{"axis": "X"|"Y"|"Z", "bits": 10..16, "zero_counts": int,
#         "polarity": 1|-1}], "ports": [{"rotation": [x, y, z, w], "offset_mm": [x, y, z]}],
#         "children": [NODE, ...]}
# "axes" may be left out: the kind's axes (bend: X) with 14 bits, zero 0, polarity +1.

import json
import math

from armature.protocol import KIND_AXES, KIND_PORTS, KINDS

AXIS_NAMES = {"X": 0, "Y": 1, "Z": 2}
OFFSET_MM_MIN, OFFSET_MM_MAX = -32768, 32767  # an i16 on the wire: beyond, the value would wrap


class AssemblyError(ValueError):
    pass


def load(path):
    try:
        with open(path) as f:
            doc = json.load(f)
    except OSError:
        raise AssemblyError("assembly file %s cannot be read" % path)
    except ValueError:
        raise AssemblyError("assembly file %s is not valid JSON" % path)
    except (MemoryError, RuntimeError):
        # deep nesting: MicroPython's json runs out of heap or recursion depth
        raise AssemblyError("assembly file %s is nested too deeply to read" % path)
    if not isinstance(doc, dict) or not isinstance(doc.get("root"), dict):
        raise AssemblyError('assembly file %s needs {"root": {...}}' % path)
    root = doc["root"]
    check_tree(root, True, {})
    return root


def kind_of(node):
    k = node.get("kind")
    if isinstance(k, str):
        if k not in KINDS:
            raise AssemblyError("module %r: unknown kind %r" % (node.get("id"), k))
        return KINDS[k]
    if isinstance(k, int) and k in KIND_AXES:
        return k
    raise AssemblyError("module %r: kind missing or invalid" % node.get("id"))


def axes_of(node):
    """[(axis, bits, zero_counts, polarity)] of a node (the factory calibration)."""
    kind = kind_of(node)
    spec = node.get("axes")
    if spec is None:
        return [(a, 14, 0, 1) for a in KIND_AXES[kind]]
    if not isinstance(spec, list) or len(spec) != len(KIND_AXES[kind]):
        raise AssemblyError(
            "module %r: kind %d needs %d axes" % (node.get("id"), kind, len(KIND_AXES[kind]))
        )
    out = []
    for a in spec:
        try:
            axis = a.get("axis", "Y")
            axis = AXIS_NAMES[axis] if isinstance(axis, str) else int(axis)
            bits = int(a.get("bits", 14))
            zero = int(a.get("zero_counts", 0))
            pol = int(a.get("polarity", 1))
        except (AttributeError, KeyError, TypeError, ValueError, OverflowError):
            raise AssemblyError("module %r: malformed axis %r" % (node.get("id"), a))
        if axis not in (0, 1, 2) or not 10 <= bits <= 16 or pol not in (1, -1):
            raise AssemblyError("module %r: bad axis %r" % (node.get("id"), a))
        if not 0 <= zero < (1 << bits):
            raise AssemblyError("module %r: zero_counts %d out of range" % (node.get("id"), zero))
        out.append((axis, bits, zero, pol))
    return out


def ports_of(node):
    """[(rotation Q14 (4 ints), offset mm (3 ints))] of a node."""
    out = []
    for p in node.get("ports", []):
        try:
            q = [float(v) for v in p.get("rotation", [0, 0, 0, 1])]
            off = [float(v) for v in p.get("offset_mm", [0, 0, 0])]
        except (AttributeError, TypeError, ValueError):
            raise AssemblyError("module %r: malformed port %r" % (node.get("id"), p))
        # 1e999 reads as inf: int(round(inf)) would raise OverflowError, which nothing catches
        for v in q + off:
            if not math.isfinite(v):
                raise AssemblyError(
                    "module %r: port %r has a non-finite number" % (node.get("id"), p)
                )
        off = [int(round(v)) for v in off]
        for v in off:
            if not OFFSET_MM_MIN <= v <= OFFSET_MM_MAX:
                raise AssemblyError(
                    "module %r: port offset_mm %d is outside %d..%d"
                    % (node.get("id"), v, OFFSET_MM_MIN, OFFSET_MM_MAX)
                )
        n = math.sqrt(sum(v * v for v in q)) if len(q) == 4 else 0.0
        if not 1e-6 <= n < math.inf or len(off) != 3:
            raise AssemblyError("module %r: port rotation must be a quaternion" % node.get("id"))
        out.append(([int(round(v / n * 16384)) for v in q], off))
    return out


def check_tree(node, is_root, seen):
    if not isinstance(node, dict):
        raise AssemblyError("module entry %r is not an object" % (node,))
    try:
        mid = int(node.get("id"))
    except (TypeError, ValueError, OverflowError):  # OverflowError: an id of 1e999
        raise AssemblyError("module entry without a numeric id: %r" % (node.get("name"),))
    if mid <= 0 or mid >= 0xFFFFFFFF:
        raise AssemblyError("module id %d must be in 1..0xFFFFFFFE" % mid)
    if mid in seen:
        raise AssemblyError("module id %d appears twice" % mid)
    seen[mid] = True
    kind = kind_of(node)
    if is_root != (kind == 0):
        raise AssemblyError("module %d: the root must be the only HUB" % mid)
    axes_of(node)
    ports = ports_of(node)
    lo, hi = KIND_PORTS[kind]
    if not lo <= len(ports) <= hi:
        raise AssemblyError("module %d: kind %d needs %d..%d ports" % (mid, kind, lo, hi))
    used = {}
    for child in node.get("children", []):
        p = child.get("port") if isinstance(child, dict) else None
        if not isinstance(p, int) or not 0 <= p < len(ports):
            raise AssemblyError(
                "module %r: port %r is not a port of module %d"
                % (child.get("id") if isinstance(child, dict) else child, p, mid)
            )
        if p in used:
            raise AssemblyError("module %d: two children on port %d" % (mid, p))
        used[p] = True
        check_tree(child, False, seen)


def flash_record(node):
    return {
        "id": int(node["id"]),
        "kind": kind_of(node),
        "axes": [list(a) for a in axes_of(node)],
        "ports": [[r, o] for r, o in ports_of(node)],
    }


def walk(node, parent=None):
    """(node, parent node or None) in depth-first pre-order, children by port."""
    yield node, parent
    for child in sorted(node.get("children", []), key=lambda c: c["port"]):
        for pair in walk(child, node):
            yield pair
