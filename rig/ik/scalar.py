"""The Python-float kernels of IK: quaternions, rotation matrices, chain forward kinematics and
small linear solves on tuples of Python floats, for chains of a few joints.

Why Python floats: for a chain of 3 to about 12 joints the per-iteration work of a solver is a
few hundred flops, and each numpy call costs about as much as ~30 of them (measured on
bench/bench_ik.py: the 7-joint chain solves in about half the time of the numpy loop), so
DLSSolver's small problems (rig.ik.dls_scalar) and CCD's per-joint turns run here. These are
the only Python-float twins of the kernels in rig.kernels; tests/rig/test_ik_scalar.py checks
each against rig.transforms and rig.skeleton.forward_kinematics (the references), and the two
chain FKs against each other.

Layouts: a quaternion is a 4-tuple (x, y, z, w); a rotation matrix a row-major 9-tuple; a
transform ("row") a 12-tuple (r00, r01, r02, r10, ..., r22, tx, ty, tz), or a 16-tuple with the
world quaternion appended (x, y, z, w) when the chain has unit scales (`fk_quat_rows`).
Conventions are those of rig.transforms. Every function is stateless.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet

import numpy as np

from rig.errors import RigError
from rig.kernels import matrix_to_rotation_vector
from rig.transforms import quat_between

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

IDENTITY_ROW = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
IDENTITY_ROW_Q = (*IDENTITY_ROW, 0.0, 0.0, 0.0, 1.0)  # with the world quaternion

# ----------------------------------------------------------------------------- quaternions


def qmul(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product of two quaternions given as Python float tuples (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def qrot(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """Rotate the 3-vector v by the unit quaternion q (Python floats)."""
    x, y, z, w = q
    vx, vy, vz = v
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    ex, ey, ez = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2.0 * (w * cx + ex), vy + 2.0 * (w * cy + ey), vz + 2.0 * (w * cz + ez))


def qbetween(u: Sequence[float], v: Sequence[float]) -> Quat:
    """The shortest rotation taking direction u to direction v (Python floats)."""
    ux, uy, uz = u
    vx, vy, vz = v
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    nv = math.sqrt(vx * vx + vy * vy + vz * vz)
    w = nu * nv + ux * vx + uy * vy + uz * vz
    if w < 1e-9 * nu * nv:  # opposite: a half turn about any perpendicular axis
        return tuple(quat_between(np.array(u), np.array(v)).tolist())
    x, y, z = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


def qhinge(axis: Sequence[float], u: Sequence[float], v: Sequence[float]) -> Quat:
    """The rotation about unit `axis` turning u's projection onto v's (Python floats)."""
    ax, ay, az = axis
    du = u[0] * ax + u[1] * ay + u[2] * az
    dv = v[0] * ax + v[1] * ay + v[2] * az
    px, py, pz = u[0] - du * ax, u[1] - du * ay, u[2] - du * az
    rx, ry, rz = v[0] - dv * ax, v[1] - dv * ay, v[2] - dv * az
    cross = (py * rz - pz * ry) * ax + (pz * rx - px * rz) * ay + (px * ry - py * rx) * az
    half = 0.5 * math.atan2(cross, px * rx + py * ry + pz * rz)
    s = math.sin(half)
    return (ax * s, ay * s, az * s, math.cos(half))


def conj(q: Sequence[float]) -> Quat:
    """The conjugate (-x, -y, -z, w): the inverse rotation of a unit quaternion."""
    return (-q[0], -q[1], -q[2], q[3])


# ----------------------------------------------------------------------------- chain FK


def matrix_row(m: np.ndarray) -> tuple[float, ...]:
    """4x4 transform -> the 12-tuple (r00, r01, r02, r10, ..., r22, tx, ty, tz) of the kernel."""
    return (*m[:3, :3].reshape(-1).tolist(), *m[:3, 3].tolist())


def fk_rows(
    qs: Sequence[Sequence[float]],
    ts: Sequence[Sequence[float]],
    parents: Sequence[int],
    scales: Sequence[Sequence[float]] | None,
    world: list,
    position_only: AbstractSet[int],
) -> None:
    """Chain FK in Python floats: world[k] = world[parents[k]] * (ts[k], qs[k], scales[k]) as
    12-tuples (row-major rotation-scale, then translation); world[n:] holds the fixed bases.
    Slots in `position_only` get their origin only (their rotation part is the parent's)."""
    for k, (x, y, z, w), (tx, ty, tz), parent in zip(range(len(qs)), qs, ts, parents, strict=True):
        r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz = world[parent]
        if k in position_only:
            # an effector's origin is all that is read (its rotation: the parent's, unused)
            world[k] = (
                r00, r01, r02, r10, r11, r12, r20, r21, r22,
                px + r00 * tx + r01 * ty + r02 * tz,
                py + r10 * tx + r11 * ty + r12 * tz,
                pz + r20 * tx + r21 * ty + r22 * tz,
            )  # fmt: skip
            continue
        x2, y2, z2 = x + x, y + y, z + z
        xx, yy, zz = x * x2, y * y2, z * z2
        xy, xz, yz = x * y2, x * z2, y * z2
        wx, wy, wz = w * x2, w * y2, w * z2
        l00, l01, l02 = 1.0 - yy - zz, xy - wz, xz + wy
        l10, l11, l12 = xy + wz, 1.0 - xx - zz, yz - wx
        l20, l21, l22 = xz - wy, yz + wx, 1.0 - xx - yy
        if scales is not None:
            sx, sy, sz = scales[k]
            l00, l10, l20 = l00 * sx, l10 * sx, l20 * sx
            l01, l11, l21 = l01 * sy, l11 * sy, l21 * sy
            l02, l12, l22 = l02 * sz, l12 * sz, l22 * sz
        world[k] = (
            r00 * l00 + r01 * l10 + r02 * l20,
            r00 * l01 + r01 * l11 + r02 * l21,
            r00 * l02 + r01 * l12 + r02 * l22,
            r10 * l00 + r11 * l10 + r12 * l20,
            r10 * l01 + r11 * l11 + r12 * l21,
            r10 * l02 + r11 * l12 + r12 * l22,
            r20 * l00 + r21 * l10 + r22 * l20,
            r20 * l01 + r21 * l11 + r22 * l21,
            r20 * l02 + r21 * l12 + r22 * l22,
            px + r00 * tx + r01 * ty + r02 * tz,
            py + r10 * tx + r11 * ty + r12 * tz,
            pz + r20 * tx + r21 * ty + r22 * tz,
        )


def stepped(q: Sequence[float], move: Sequence[int], half: Sequence[float]) -> Quat:
    """q (h, 1) normalized: one joint's rotation after a step (the Cayley retraction of `solve`).
    move: (axis, dof) for a joint turning about one local axis (0, 1, 2), or (3, dof_x, dof_y,
    dof_z) for any other; half: the half steps of the dofs, a 0 appended (the fixed axes' index)."""
    x, y, z, w = q
    a = move[0]
    if a == 0:  # q (h e_x, 1): the product with one non-zero component, in fewer flops
        h = half[move[1]]
        nx, ny, nz, nw = x + w * h, y + z * h, z - y * h, w - x * h
    elif a == 1:
        h = half[move[1]]
        nx, ny, nz, nw = x - z * h, y + w * h, z + x * h, w - y * h
    elif a == 2:
        h = half[move[1]]
        nx, ny, nz, nw = x + y * h, y - x * h, z + w * h, w - z * h
    else:
        hx, hy, hz = half[move[1]], half[move[2]], half[move[3]]
        nx = w * hx + x + y * hz - z * hy
        ny = w * hy - x * hz + y + z * hx
        nz = w * hz + x * hy - y * hx + z
        nw = w - x * hx - y * hy - z * hz
    n = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    return (nx * n, ny * n, nz * n, nw * n)


def fk_quat_rows(
    qs: Sequence[Sequence[float]],
    ts: Sequence[Sequence[float]],
    parents: Sequence[int],
    world: list,
    position_only: AbstractSet[int],
    half: Sequence[float] | None = None,
    moves: Sequence[Sequence[int] | None] | None = None,
    ranged: Mapping[int, tuple[Sequence[float], Sequence[float], Sequence[float]]] | None = None,
) -> list:
    """`fk_rows` for unit scales, composing quaternions (fewer flops than 3x3 products):
    world[k] is a 16-tuple, the 12 of `fk_rows` then the world quaternion (x, y, z, w).
    With `half`, first applies a step to each slot's rotation in the same pass (`stepped`
    with moves[k], None for a slot without dofs, then the clamp ranged[k] = (rest, lo, hi) of
    `clamp_row`). Returns the rotations used."""
    steps: Sequence[Sequence[int] | None] = (
        [None] * len(qs) if half is None or moves is None else moves
    )
    half = () if half is None else half
    out = []
    for k, q, (tx, ty, tz), parent, move in zip(
        range(len(qs)), qs, ts, parents, steps, strict=True
    ):
        if move is not None:
            a = move[0]
            if a < 3:  # stepped for a joint turning about one axis, inlined (a call costs more)
                x, y, z, w = q
                h = half[move[1]]
                if a == 0:
                    x, y, z, w = x + w * h, y + z * h, z - y * h, w - x * h
                elif a == 1:
                    x, y, z, w = x - z * h, y + w * h, z + x * h, w - y * h
                else:
                    x, y, z, w = x + y * h, y - x * h, z + w * h, w - z * h
                n = 1.0 / math.sqrt(x * x + y * y + z * z + w * w)
                q = (x * n, y * n, z * n, w * n)
            else:
                q = stepped(q, move, half)
            if ranged and k in ranged:
                q = clamp_row(q, *ranged[k])
        out.append(q)
        r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz, ax, ay, az, aw = world[parent]
        px += r00 * tx + r01 * ty + r02 * tz
        py += r10 * tx + r11 * ty + r12 * tz
        pz += r20 * tx + r21 * ty + r22 * tz
        if k in position_only:
            # an effector's origin is all that is read (its rotation: the parent's, unused)
            world[k] = (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz, ax, ay, az, aw)
            continue
        # the world rotation: parent * local
        x, y, z, w = q
        qx = aw * x + ax * w + ay * z - az * y
        qy = aw * y - ax * z + ay * w + az * x
        qz = aw * z + ax * y - ay * x + az * w
        qw = aw * w - ax * x - ay * y - az * z
        x2, y2, z2 = qx + qx, qy + qy, qz + qz
        xx, yy, zz = qx * x2, qy * y2, qz * z2
        xy, xz, yz = qx * y2, qx * z2, qy * z2
        wx, wy, wz = qw * x2, qw * y2, qw * z2
        world[k] = (
            1.0 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1.0 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1.0 - xx - yy,
            px, py, pz, qx, qy, qz, qw,
        )  # fmt: skip
    return out


def unit_columns(m: Sequence[float]) -> tuple[float, ...]:
    """The rotation part (9-tuple, row-major) of a 12-tuple with its columns normalized (a
    scaled joint's rotation)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m[:9]
    a = 1.0 / math.sqrt(r00 * r00 + r10 * r10 + r20 * r20)
    b = 1.0 / math.sqrt(r01 * r01 + r11 * r11 + r21 * r21)
    c = 1.0 / math.sqrt(r02 * r02 + r12 * r12 + r22 * r22)
    return (r00 * a, r01 * b, r02 * c, r10 * a, r11 * b, r12 * c, r20 * a, r21 * b, r22 * c)


def rotation_error_row(g: Sequence[float], c: Sequence[float]) -> Vec3:
    """World rotation vector (3-tuple) taking the rotation c (9-tuple) to g (9-tuple), as
    rig.ik.targets.rotation_error does (which also handles the half turn, where the axis is
    ill-conditioned: those rare rows go to numpy)."""
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = g
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = c[:9]
    # r = g c^T
    r00 = g00 * c00 + g01 * c01 + g02 * c02
    r11 = g10 * c10 + g11 * c11 + g12 * c12
    r22 = g20 * c20 + g21 * c21 + g22 * c22
    vx = 0.5 * ((g20 * c10 + g21 * c11 + g22 * c12) - (g10 * c20 + g11 * c21 + g12 * c22))
    vy = 0.5 * ((g00 * c20 + g01 * c21 + g02 * c22) - (g20 * c00 + g21 * c01 + g22 * c02))
    vz = 0.5 * ((g10 * c00 + g11 * c01 + g12 * c02) - (g00 * c10 + g01 * c11 + g02 * c12))
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    cos = 0.5 * (r00 + r11 + r22 - 1.0)
    if s < 1e-6 and cos < 0.0:
        goal = np.array(g, dtype=np.float64).reshape(1, 3, 3)
        cur = np.array(c[:9], dtype=np.float64).reshape(1, 3, 3)
        return tuple(matrix_to_rotation_vector(goal @ cur.transpose(0, 2, 1))[0].tolist())
    if s <= 1e-12:
        return (vx, vy, vz)
    f = math.atan2(s, cos) / s
    return (vx * f, vy * f, vz * f)


def clamp_row(
    q: Sequence[float], rest: Sequence[float], lo: Sequence[float], hi: Sequence[float]
) -> Sequence[float]:
    """rig.ik.limits.clamp_rotations for one rotation in Python floats: q (4-tuple) clamped to the Euler
    XYZ limits lo/hi (3-tuples) relative to rest (4-tuple); q itself when within them."""
    x, y, z, w = qmul(conj(rest), q)
    r21 = 2.0 * (y * z + w * x)
    r22 = -x * x - y * y + z * z + w * w
    r20 = 2.0 * (x * z - w * y)
    r10 = 2.0 * (x * y + w * z)
    r00 = x * x - y * y - z * z + w * w
    euler = (math.atan2(r21, r22), math.asin(min(max(-r20, -1.0), 1.0)), math.atan2(r10, r00))
    clipped = tuple(min(max(e, a), b) for e, a, b in zip(euler, lo, hi, strict=True))
    if clipped == euler:
        return q
    hx, hy, hz = (0.5 * c for c in clipped)
    # R = Rz Ry Rx (extrinsic XYZ): q = qz qy qx
    qe = qmul(
        qmul((0.0, 0.0, math.sin(hz), math.cos(hz)), (0.0, math.sin(hy), 0.0, math.cos(hy))),
        (math.sin(hx), 0.0, 0.0, math.cos(hx)),
    )
    return qmul(rest, qe)


# ----------------------------------------------------------------------------- goals


def goal_position(value: np.ndarray | Sequence[float] | None) -> list[float]:
    """A target position as 3 Python floats."""
    if value is None:
        raise RigError("IK: this target has no position")
    out = value.reshape(-1).tolist() if isinstance(value, np.ndarray) else [float(c) for c in value]
    if len(out) != 3 or not all(map(math.isfinite, out)):
        raise RigError(f"IK: a target position must be 3 finite coordinates, got {out}")
    return out


def goal_rotation_rows(value: np.ndarray | Sequence[float] | None) -> tuple[float, ...]:
    """A target rotation (quaternion (x, y, z, w), normalized here) as its row-major rotation
    matrix (9 Python floats), as quat_to_matrix(quat_normalize(q)) (zero: the identity)."""
    if value is None:
        raise RigError("IK: this target has no rotation")
    c = value.reshape(-1).tolist() if isinstance(value, np.ndarray) else [float(v) for v in value]
    if len(c) != 4 or not all(map(math.isfinite, c)):
        raise RigError(f"IK: a target rotation must be a quaternion (4 finite numbers), got {c}")
    x, y, z, w = c
    n2 = x * x + y * y + z * z + w * w
    if not n2 > 0.0:
        return IDENTITY_ROW[:9]
    s = 2.0 / n2
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    return (
        1.0 - (yy + zz), xy - wz, xz + wy,
        xy + wz, 1.0 - (xx + zz), yz - wx,
        xz - wy, yz + wx, 1.0 - (xx + yy),
    )  # fmt: skip


def inside_hinges(
    q_rows: Sequence[Sequence[float]],
    hinges: Sequence[tuple[int, Sequence[Sequence[float]]]],
) -> bool:
    """Whether the rotations q_rows[slot] (x, y, z, w) of zero-limited hinges have no component
    (to 1e-12) on their fixed axes in delta = conj(rest) q: `solve`'s start test in Python
    floats. hinges: (slot, the coefficient 4-tuples of those components of delta as linear
    forms in q)."""
    for s, forms in hinges:
        x, y, z, w = q_rows[s]
        for cx, cy, cz, cw in forms:
            if abs(cx * x + cy * y + cz * z + cw * w) > 1e-12:
                return False
    return True


# ----------------------------------------------------------------------------- linear solves


def solve3(a: np.ndarray, b: np.ndarray, diag: float = 0.0) -> np.ndarray:
    """(a + diag I)^-1 b for a symmetric positive definite 3x3 a, by Cramer's rule in Python
    floats (a LAPACK call costs more than the arithmetic at this size)."""
    return np.array(solve3_rows(a.tolist(), b.tolist(), diag))


def solve3_rows(a: Sequence[Sequence[float]], b: Sequence[float], diag: float = 0.0) -> list[float]:
    """`solve3` on Python lists: a (3 rows of 3), b (3,) -> x (3,)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
    return list(solve3_upper(a00 + diag, a01, a02, a11 + diag, a12, a22 + diag, *b))


def solve3_upper(
    a00: float,
    a01: float,
    a02: float,
    a11: float,
    a12: float,
    a22: float,
    b0: float,
    b1: float,
    b2: float,
) -> tuple[float, float, float]:
    """x with a x = b for the symmetric positive definite 3x3 a given by its upper triangle
    (a00, a01, a02, a11, a12, a22), by Cramer's rule: the one 3x3 solve of the Python-float
    loops (`solve3_rows` and rig.ik.dls_scalar's single-target step, which has the triangle
    in floats already)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) * inv_det,
        (c01 * b0 + c11 * b1 + c12 * b2) * inv_det,
        (c02 * b0 + c12 * b1 + c22 * b2) * inv_det,
    )


def cholesky_solve(a: Sequence[Sequence[float]], b: Sequence[float]) -> list[float]:
    """x with a x = b for a symmetric positive definite a (list of rows), in Python floats."""
    m = len(b)
    low = [[0.0] * m for _ in range(m)]
    for i in range(m):
        row_i = low[i]
        for j in range(i + 1):
            row_j = low[j]
            s = a[i][j] - sum(row_i[k] * row_j[k] for k in range(j))
            row_i[j] = math.sqrt(s) if i == j else s / row_j[j]
    y = [0.0] * m
    for i in range(m):
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [0.0] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, m))) / low[i][i]
    return x
