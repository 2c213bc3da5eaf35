"""Rotations and rigid transforms over numpy arrays: quaternions, Euler angles, 4x4 matrices,
dual quaternions. Every function is vectorized over leading axes (`...`) and stateless.

It is longer than 600 lines on purpose: it is the one owner of the project's conventions
and the reference every fast kernel (rig.kernels, rig.skinning) is tested against, so the
conventions and the functions that embody them are read together, in one place.

THE CONVENTION (followed by every module of the project)
-------------------------------------------------------
- Quaternion: (..., 4) = (x, y, z, w), glTF order, Hamilton product, unit for rotations.
  `quat_mul(a, b)` rotates by `b` first, then by `a` (like matrices: R(a b) = R(a) R(b)).
- Dual quaternion: (..., 8) = real (x, y, z, w) then dual (x, y, z, w); a rigid transform
  "rotate by r, then translate by t" is  real = r,  dual = 0.5 * (t, 0) * r.
- Column vectors: p' = M @ p; a 4x4 matrix is [[R, t], [0, 0, 0, 1]] (translation in column 3).
  A TRS matrix is M = T @ R @ S (scale first, then rotation, then translation).
- Right-handed, Y up, metres, radians.
- Euler `order` strings name the axes in the order the rotations are APPLIED to a vector, about
  the fixed (extrinsic) axes: "XYZ" means rotate about X by angles[..., 0] first, then about Y by
  angles[..., 1], then about Z by angles[..., 2], i.e. R = Rz @ Ry @ Rx. All 12 orders work: the 6
  Tait-Bryan ones (XYZ, XZY, YXZ, YZX, ZXY, ZYX) and the 6 proper Euler ones (XYX, XZX, YXY, YZY,
  ZXZ, ZYZ). Lower case letters mean the same as upper case.
  Intrinsic angles (rotations about the moving axes, as Maya/BVH list them) are the same rotation
  with both the order and the angles reversed: intrinsic "ZXY" with angles (z, x, y) == extrinsic
  "YXZ" with angles (y, x, z). Pass `intrinsic=True` to `quat_from_euler`/`quat_to_euler` to do
  that reversal for you.
  BVH: a joint's channels "Zrotation Xrotation Yrotation" with values (z, x, y) are INTRINSIC
  "ZXY", i.e. R = Rz @ Rx @ Ry: `quat_from_euler(values, "ZXY", intrinsic=True)`
  (or `quat_from_euler(values[..., ::-1], "YXZ")`).
- `quat_log(q)` returns the half-angle rotation vector (axis * angle / 2), and `quat_exp` its
  inverse (so that q = exp(log q)); `quat_to_rotation_vector` gives axis * angle.
- Screw parameters of a unit dual quaternion: (axis (..., 3) unit direction l, angle (...,) radians,
  pitch (...,) metres = translation ALONG the axis (Kavan's d, not d / angle), moment (..., 3) = p x l
  for any point p on the axis).

Dtypes: results are float32 when the (first) input is float32, else float64.

This module is the reference: the fast per-frame kernels (rig.kernels: rows, unit inputs,
out= buffers) are tested against it. It stays one module, past the project's ~600 lines, on
purpose: it is the single statement of the conventions above, and its sections (quaternions,
Euler angles, 4x4 matrices, dual quaternions) build on each other and share private helpers.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "EULER_ORDERS",
    "as_float",
    "cross",
    "quat_identity",
    "quat_mul",
    "quat_conjugate",
    "quat_inverse",
    "quat_norm",
    "quat_normalize",
    "quat_rotate",
    "quat_from_axis_angle",
    "quat_to_axis_angle",
    "quat_from_rotation_vector",
    "quat_to_rotation_vector",
    "quat_from_matrix",
    "quat_to_matrix",
    "quat_from_euler",
    "quat_to_euler",
    "quat_slerp",
    "quat_nlerp",
    "quat_between",
    "quat_log",
    "quat_exp",
    "quat_angle",
    "quat_canonical",
    "trs_to_matrix",
    "matrix_to_trs",
    "transform_points",
    "transform_vectors",
    "invert_rigid",
    "dq_identity",
    "dq_from_rotation_translation",
    "dq_to_rotation_translation",
    "dq_from_matrix",
    "dq_to_matrix",
    "dq_mul",
    "dq_conjugate_quat",
    "dq_conjugate_dual",
    "dq_conjugate_both",
    "dq_norm",
    "dq_normalize",
    "dq_inverse",
    "dq_transform_points",
    "dq_to_screw",
    "dq_from_screw",
    "dq_pow",
    "dq_sclerp",
    "dq_blend",
]

EULER_ORDERS: tuple[str, ...] = (
    "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX",
    "XYX", "XZX", "YXY", "YZY", "ZXZ", "ZYZ",
)  # fmt: skip

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}
_EPS = 1e-12


def as_float(x) -> np.ndarray:
    """`x` as a float array: float32 stays float32, anything else becomes float64."""
    a = np.asarray(x)
    if a.dtype == np.float32 or a.dtype == np.float64:
        return a
    return a.astype(np.float64)


def _like(x: np.ndarray, y) -> np.ndarray:
    """`y` converted to the float dtype of `x`."""
    return np.asarray(y, dtype=x.dtype)


_C1 = np.array([1, 2, 0])
_C2 = np.array([2, 0, 1])


def cross(a, b) -> np.ndarray:
    """Cross product over the last axis of (..., 3) arrays (broadcasts like np.cross, which is
    several times slower on small arrays)."""
    a = np.asarray(a)
    b = np.asarray(b)
    return a.take(_C1, -1) * b.take(_C2, -1) - a.take(_C2, -1) * b.take(_C1, -1)


def _eps(x: np.ndarray) -> float:
    return 1e-6 if x.dtype == np.float32 else _EPS


# ----------------------------------------------------------------------------- quaternions


def quat_identity(shape: int | tuple[int, ...] = (), dtype=np.float64) -> np.ndarray:
    """Identity quaternions of shape (*shape, 4)."""
    if isinstance(shape, int):
        shape = (shape,)
    q = np.zeros((*shape, 4), dtype=dtype)
    q[..., 3] = 1.0
    return q


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b (..., 4): the rotation `b` followed by `a`."""
    a = as_float(a)
    b = _like(a, b)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q) -> np.ndarray:
    """(-x, -y, -z, w) (..., 4); the inverse rotation for a unit quaternion."""
    q = as_float(q)
    out = q.copy()
    out[..., :3] *= -1.0
    return out


def quat_norm(q) -> np.ndarray:
    """Euclidean norm (...,)."""
    return np.linalg.norm(as_float(q), axis=-1)


def quat_inverse(q) -> np.ndarray:
    """q^-1 = conj(q) / |q|^2 (..., 4), for any non-zero quaternion."""
    q = as_float(q)
    return quat_conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def quat_normalize(q) -> np.ndarray:
    """q / |q| (..., 4); a zero quaternion becomes the identity."""
    q = as_float(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    out = q / np.where(n > 0, n, 1.0)
    zero = n[..., 0] == 0
    if np.any(zero):
        out[zero] = quat_identity(dtype=q.dtype)
    return out


def quat_canonical(q) -> np.ndarray:
    """The same rotation with w >= 0 (..., 4) (q and -q are the same rotation)."""
    q = as_float(q)
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4); broadcasts."""
    q = as_float(q)
    v = _like(q, v)
    u = q[..., :3]
    w = q[..., 3:4]
    uv = cross(u, v)
    return v + 2.0 * (w * uv + cross(u, uv))


def quat_from_axis_angle(axis, angle) -> np.ndarray:
    """Rotation of `angle` (...,) radians about `axis` (..., 3) (normalized here) -> (..., 4)."""
    axis = as_float(axis)
    angle = _like(axis, angle)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    unit = axis / np.where(n > 0, n, 1.0)
    half = 0.5 * angle[..., None]
    return np.concatenate([unit * np.sin(half), np.cos(half)], axis=-1)


def quat_to_axis_angle(q) -> tuple[np.ndarray, np.ndarray]:
    """(axis (..., 3) unit, angle (...,) in [0, pi]) of unit quaternions; the shortest rotation.
    The identity gives axis (1, 0, 0) and angle 0."""
    q = quat_canonical(q)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    small = s < _eps(q)
    axis = v / np.where(small, 1.0, s)[..., None]
    if np.any(small):
        axis[small] = _like(q, [1.0, 0.0, 0.0])
    return axis, angle


def quat_from_rotation_vector(rv) -> np.ndarray:
    """Rotation vectors (..., 3) = axis * angle (radians) -> unit quaternions (..., 4)."""
    return quat_exp(0.5 * as_float(rv))


def quat_to_rotation_vector(q) -> np.ndarray:
    """Unit quaternions (..., 4) -> rotation vectors axis * angle (..., 3), angle in [0, pi]."""
    return 2.0 * quat_log(quat_canonical(q))


def quat_log(q) -> np.ndarray:
    """Logarithm of unit quaternions (..., 4) -> (..., 3) = axis * angle / 2 (half angle).
    No sign canonicalisation: log(-q) differs from log(q) (use quat_canonical first if needed);
    log(-1) (a full turn) is (pi, 0, 0): the axis is a choice."""
    q = as_float(q)
    v = q[..., :3]
    w = q[..., 3:4]
    # the axis from v scaled by its largest component: squares of tiny components would
    # underflow, and dividing v by a subnormal |v| loses precision (or overflows); the scaled
    # vector has a component of magnitude 1, so its norm is in [1, sqrt 3] and safe to divide by
    vmax = np.max(np.abs(v), axis=-1, keepdims=True)
    scaled = v / np.where(vmax > 0, vmax, 1.0)
    scaled_norm = np.linalg.norm(scaled, axis=-1, keepdims=True)
    axis = scaled / np.where(scaled_norm > 0, scaled_norm, 1.0)
    s = vmax * scaled_norm  # |v|
    # atan2 is accurate for tiny angles (half = s / w to rounding), so small rotations stay exact
    half = np.arctan2(s, w)
    out = axis * half
    full_turn = (s[..., 0] == 0) & (w[..., 0] < 0)
    if np.any(full_turn):
        out[full_turn] = _like(q, [np.pi, 0.0, 0.0])
    return out


def quat_exp(v) -> np.ndarray:
    """Exponential of pure quaternions v (..., 3) (half-angle rotation vectors) -> (..., 4) unit."""
    v = as_float(v)
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    small = a < 1e-8
    sinc = np.where(small, 1.0 - a * a / 6.0, np.sin(a) / np.where(small, 1.0, a))
    return np.concatenate([v * sinc, np.cos(a)], axis=-1)


def quat_angle(a, b=None) -> np.ndarray:
    """Rotation angle (...,) in [0, pi] of unit quaternion `a`, or of the rotation between a and b
    (2 atan2(|v|, |w|): accurate for tiny angles too, unlike 2 acos(|w|))."""
    a = as_float(a)
    if b is not None:
        a = quat_mul(quat_conjugate(a), _like(a, b))
    return 2.0 * np.arctan2(np.linalg.norm(a[..., :3], axis=-1), np.abs(a[..., 3]))


def _quat_to_matrix_into(q: np.ndarray, m: np.ndarray) -> None:
    """Write the rotation matrices of quaternions q (..., 4) into m (..., 3, 3) (a view of a
    larger array is fine); works for any non-zero q (scaled by 2 / |q|^2)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n2 = np.einsum("...i,...i->...", q, q)
    s = 2.0 / np.where(n2 > 0, n2, 1.0)
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    np.subtract(1.0, yy + zz, out=m[..., 0, 0])
    np.subtract(xy, wz, out=m[..., 0, 1])
    np.add(xz, wy, out=m[..., 0, 2])
    np.add(xy, wz, out=m[..., 1, 0])
    np.subtract(1.0, xx + zz, out=m[..., 1, 1])
    np.subtract(yz, wx, out=m[..., 1, 2])
    np.subtract(xz, wy, out=m[..., 2, 0])
    np.add(yz, wx, out=m[..., 2, 1])
    np.subtract(1.0, xx + yy, out=m[..., 2, 2])


def quat_to_matrix(q, out: np.ndarray | None = None) -> np.ndarray:
    """Quaternions (..., 4) (normalized here) -> rotation matrices (..., 3, 3), written into
    `out` (..., 3, 3) when given (a view of a larger array such as m[..., :3, :3] is fine)."""
    q = as_float(q)
    if out is None:
        out = np.empty((*q.shape[:-1], 3, 3), dtype=q.dtype)
    _quat_to_matrix_into(q, out)
    return out


def quat_from_matrix(m) -> np.ndarray:
    """Rotation matrices (..., 3, 3) (or the upper-left 3x3 of (..., 4, 4)) -> unit quaternions
    (..., 4) with w >= 0. Shepperd's method: each matrix uses the branch with the largest pivot,
    so it is accurate for every rotation (including 180 degrees)."""
    m = as_float(m)
    if m.shape[-2:] == (4, 4):
        m = m[..., :3, :3]
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # four candidates (each = 4 * component * q), pick the one with the largest pivot
    cands = np.stack(
        [
            np.stack([1.0 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], axis=-1),
            np.stack([m01 + m10, 1.0 + m11 - m00 - m22, m12 + m21, m02 - m20], axis=-1),
            np.stack([m02 + m20, m12 + m21, 1.0 + m22 - m00 - m11, m10 - m01], axis=-1),
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1.0 + tr], axis=-1),
        ],
        axis=-2,
    )
    pick = np.argmax(np.stack([m00, m11, m22, tr], axis=-1), axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]
    return quat_canonical(quat_normalize(q))


def _parse_order(order: str) -> tuple[int, int, int]:
    o = order.upper() if isinstance(order, str) else ""
    if len(o) != 3 or any(c not in _AXIS_INDEX for c in o) or o[0] == o[1] or o[1] == o[2]:
        raise ValueError(
            f"Euler order {order!r} is not one of {', '.join(EULER_ORDERS)} "
            "(three axes X/Y/Z, no axis twice in a row)"
        )
    return _AXIS_INDEX[o[0]], _AXIS_INDEX[o[1]], _AXIS_INDEX[o[2]]


def _elementary(axis: int, angle: np.ndarray) -> np.ndarray:
    half = 0.5 * angle
    q = np.zeros((*angle.shape, 4), dtype=angle.dtype)
    q[..., axis] = np.sin(half)
    q[..., 3] = np.cos(half)
    return q


def quat_from_euler(angles, order: str = "XYZ", intrinsic: bool = False) -> np.ndarray:
    """Euler angles (..., 3) radians -> unit quaternions (..., 4).

    `order` names the axes in the order they are applied to a vector about the fixed axes
    (extrinsic): "XYZ" -> R = Rz(angles[2]) Ry(angles[1]) Rx(angles[0]). With intrinsic=True the
    angles are about the moving axes in the listed order (BVH/Maya style): "ZXY" -> R = Rz Rx Ry
    with angles (z, x, y)."""
    angles = as_float(angles)
    if angles.shape[-1:] != (3,):
        raise ValueError(f"Euler angles must have shape (..., 3), got {angles.shape}")
    if intrinsic:
        order = order[::-1]
        angles = angles[..., ::-1]
    i, j, k = _parse_order(order)
    qi = _elementary(i, angles[..., 0])
    qj = _elementary(j, angles[..., 1])
    qk = _elementary(k, angles[..., 2])
    return quat_mul(qk, quat_mul(qj, qi))


def quat_to_euler(q, order: str = "XYZ", intrinsic: bool = False) -> np.ndarray:
    """Unit quaternions (..., 4) -> Euler angles (..., 3) radians in [-pi, pi] for `order` (see
    quat_from_euler). Middle angle: [-pi/2, pi/2] for Tait-Bryan orders, [0, pi] for proper
    Euler orders. At gimbal lock the third angle is set to 0 and the first carries the rotation.
    Method: Bernardes and Viollet 2022 (direct, all 12 orders, no matrix)."""
    q = as_float(q)
    if intrinsic:
        return quat_to_euler(q, order[::-1])[..., ::-1].copy()
    i, j, k = _parse_order(order)
    proper = i == k
    if proper:
        k = 3 - i - j
    sign = float((i - j) * (j - k) * (k - i) // 2)  # +1 for an even permutation of (x, y, z)
    w = q[..., 3]
    if proper:
        a, b, c, d = w, q[..., i], q[..., j], q[..., k] * sign
    else:
        a = w - q[..., j]
        b = q[..., i] + q[..., k] * sign
        c = q[..., j] + w
        d = q[..., k] * sign - q[..., i]
    theta2 = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    eps = 1e-6 if q.dtype == np.float32 else 1e-9
    lock0 = np.abs(theta2) <= eps
    lock_pi = np.abs(theta2 - np.pi) <= eps
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)
    theta1 = np.where(
        lock0, 2.0 * half_sum, np.where(lock_pi, -2.0 * half_diff, half_sum - half_diff)
    )
    theta3 = np.where(lock0 | lock_pi, 0.0, half_sum + half_diff)
    if not proper:
        theta3 = theta3 * sign
        theta2 = theta2 - 0.5 * np.pi
    out = np.stack([theta1, theta2, theta3], axis=-1).astype(q.dtype, copy=False)
    return (out + np.pi) % (2.0 * np.pi) - np.pi


def quat_nlerp(a, b, t) -> np.ndarray:
    """Normalized linear interpolation along the shortest path; t (...,) broadcasts -> (..., 4)."""
    a = as_float(a)
    b = _like(a, b)
    t = _like(a, t)[..., None]
    b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    return quat_normalize((1.0 - t) * a + t * b)


def quat_slerp(a, b, t) -> np.ndarray:
    """Spherical linear interpolation along the shortest path (constant angular speed) between
    unit quaternions a and b (..., 4); t (...,) broadcasts (0 -> a, 1 -> b or -b)."""
    a = as_float(a)
    b = _like(a, b)
    t = _like(a, t)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.clip(np.abs(d), 0.0, 1.0)
    theta = np.arccos(d)
    s = np.sin(theta)
    near = s < 1e-6
    safe = np.where(near, 1.0, s)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    out = wa * a + wb * b
    return quat_normalize(out)


def quat_between(u, v) -> np.ndarray:
    """The shortest rotation taking direction u (..., 3) to direction v (..., 3) -> (..., 4).
    Opposite directions give a half turn about an axis perpendicular to u."""
    u = as_float(u)
    v = _like(u, v)
    un = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-300)
    vn = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)
    xyz = cross(un, vn)
    # w = 1 + u.v, written as |u + v|^2 / 2 to keep its precision when v is nearly -u
    h = un + vn
    w = 0.5 * np.sum(h * h, axis=-1, keepdims=True)
    q = np.concatenate([xyz, w], axis=-1)
    # |q|^2 = 4 w: only (numerically) exact opposites need another axis
    opposite = w[..., 0] < 1e-20
    if np.any(opposite):
        uo = un[opposite]
        # a perpendicular axis: cross with the basis axis least aligned with u
        basis = np.eye(3, dtype=u.dtype)[np.argmin(np.abs(uo), axis=-1)]
        axis = cross(uo, basis)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        q[opposite] = np.concatenate([axis, np.zeros((len(axis), 1), dtype=u.dtype)], axis=-1)
    return quat_normalize(q)


# ----------------------------------------------------------------------------- 4x4 matrices


def trs_to_matrix(t, q, s=None) -> np.ndarray:
    """Translation (..., 3), rotation quaternion (..., 4), scale (..., 3) or None ->
    M = T R S (..., 4, 4); the leading shapes broadcast."""
    q = as_float(q)
    t = _like(q, t)
    shape = np.broadcast_shapes(q.shape[:-1], t.shape[:-1])
    if s is not None:
        s = _like(q, s)
        shape = np.broadcast_shapes(shape, s.shape[:-1])
    m = np.empty((*shape, 4, 4), dtype=q.dtype)
    _quat_to_matrix_into(np.broadcast_to(q, (*shape, 4)), m[..., :3, :3])
    if s is not None:
        m[..., :3, :3] *= s[..., None, :]  # scales the columns: R @ diag(s)
    m[..., :3, 3] = t
    m[..., 3, :3] = 0.0
    m[..., 3, 3] = 1.0
    return m


def matrix_to_trs(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Affine matrices (..., 4, 4) without shear -> (t (..., 3), q (..., 4), s (..., 3)).
    A mirroring matrix (negative determinant) gets a negative x scale."""
    m = as_float(m)
    t = m[..., :3, 3].copy()
    a = m[..., :3, :3]
    s = np.linalg.norm(a, axis=-2)  # column norms
    flip = np.linalg.det(a) < 0
    s[..., 0] = np.where(flip, -s[..., 0], s[..., 0])
    r = a / np.where(s == 0, 1.0, s)[..., None, :]
    return t, quat_from_matrix(r), s


def transform_points(m, p) -> np.ndarray:
    """Apply affine matrices (..., 4, 4) to points (..., 3) -> (..., 3); shapes broadcast
    (one matrix (4, 4) with points (N, 3), or (J, 4, 4) with (J, 3), ...)."""
    m = as_float(m)
    p = _like(m, p)
    return np.einsum("...ij,...j->...i", m[..., :3, :3], p) + m[..., :3, 3]


def transform_vectors(m, v) -> np.ndarray:
    """Apply the linear part of matrices (..., 4, 4) or (..., 3, 3) to vectors (..., 3)."""
    m = as_float(m)
    return np.einsum("...ij,...j->...i", m[..., :3, :3], _like(m, v))


def invert_rigid(m) -> np.ndarray:
    """Inverse of rigid matrices (..., 4, 4) (orthonormal rotation + translation, no scale):
    [R^T, -R^T t]. Use np.linalg.inv for matrices with scale."""
    m = as_float(m)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out = np.zeros_like(m)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


# ----------------------------------------------------------------------------- dual quaternions


def dq_identity(shape: int | tuple[int, ...] = (), dtype=np.float64) -> np.ndarray:
    """Identity dual quaternions (*shape, 8)."""
    if isinstance(shape, int):
        shape = (shape,)
    dq = np.zeros((*shape, 8), dtype=dtype)
    dq[..., 3] = 1.0
    return dq


def _pure(v: np.ndarray) -> np.ndarray:
    return np.concatenate([v, np.zeros((*v.shape[:-1], 1), dtype=v.dtype)], axis=-1)


def dq_from_rotation_translation(q, t) -> np.ndarray:
    """Unit quaternion q (..., 4) and translation t (..., 3) -> dual quaternion (..., 8) of
    "rotate by q, then translate by t"; the leading shapes broadcast."""
    q = as_float(q)
    t = _like(q, t)
    shape = np.broadcast_shapes(q.shape[:-1], t.shape[:-1])
    q = np.broadcast_to(q, (*shape, 4))
    dual = 0.5 * quat_mul(_pure(np.broadcast_to(t, (*shape, 3))), q)
    return np.concatenate([q, dual], axis=-1)


def dq_to_rotation_translation(dq) -> tuple[np.ndarray, np.ndarray]:
    """Unit dual quaternions (..., 8) -> (q (..., 4), t (..., 3)); t = 2 dual real*."""
    dq = as_float(dq)
    r = dq[..., :4]
    t = 2.0 * quat_mul(dq[..., 4:], quat_conjugate(r))[..., :3]
    return r.copy(), t


def dq_from_matrix(m) -> np.ndarray:
    """Rigid part of matrices (..., 4, 4) (scale removed) -> unit dual quaternions (..., 8)."""
    m = as_float(m)
    return dq_from_rotation_translation(
        quat_from_matrix(m[..., :3, :3] / _col_norms(m)), m[..., :3, 3]
    )


def _col_norms(m: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(m[..., :3, :3], axis=-2)
    return np.where(n == 0, 1.0, n)[..., None, :]


def dq_to_matrix(dq) -> np.ndarray:
    """Dual quaternions (..., 8) (normalized here) -> rigid matrices (..., 4, 4)."""
    q, t = dq_to_rotation_translation(dq_normalize(dq))
    return trs_to_matrix(t, q)


def dq_mul(a, b) -> np.ndarray:
    """Dual quaternion product a b (..., 8): the transform b followed by a."""
    a = as_float(a)
    b = _like(a, b)
    ar, ad = a[..., :4], a[..., 4:]
    br, bd = b[..., :4], b[..., 4:]
    return np.concatenate([quat_mul(ar, br), quat_mul(ar, bd) + quat_mul(ad, br)], axis=-1)


def dq_conjugate_quat(dq) -> np.ndarray:
    """Quaternion conjugate (r*, d*) (..., 8); the inverse of a unit dual quaternion."""
    dq = as_float(dq)
    out = dq.copy()
    out[..., 0:3] *= -1.0
    out[..., 4:7] *= -1.0
    return out


def dq_conjugate_dual(dq) -> np.ndarray:
    """Dual-number conjugate (r, -d) (..., 8)."""
    dq = as_float(dq)
    out = dq.copy()
    out[..., 4:] *= -1.0
    return out


def dq_conjugate_both(dq) -> np.ndarray:
    """Both conjugates (r*, -d*) (..., 8); used to transform points as a (1 + e p) a-bar."""
    dq = as_float(dq)
    out = dq.copy()
    out[..., 0:3] *= -1.0
    out[..., 7] *= -1.0
    return out


def dq_norm(dq) -> tuple[np.ndarray, np.ndarray]:
    """The dual number |dq| = real_norm + e dual_norm: (|r| (...,), (r . d) / |r| (...,))."""
    dq = as_float(dq)
    r, d = dq[..., :4], dq[..., 4:]
    rn = np.linalg.norm(r, axis=-1)
    return rn, np.sum(r * d, axis=-1) / np.where(rn > 0, rn, 1.0)


def dq_normalize(dq) -> np.ndarray:
    """Unit dual quaternions (..., 8): |r| = 1 and r . d = 0 (the dual part is made orthogonal
    to the real part, which keeps the translation of dq_to_rotation_translation meaningful)."""
    dq = as_float(dq)
    r, d = dq[..., :4], dq[..., 4:]
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    rn = np.where(rn > 0, rn, 1.0)
    r = r / rn
    d = d / rn
    d = d - r * np.sum(r * d, axis=-1, keepdims=True)
    return np.concatenate([r, d], axis=-1)


def dq_inverse(dq) -> np.ndarray:
    """Inverse (..., 8) of dual quaternions with a non-zero real part: (r^-1, -r^-1 d r^-1).
    For a unit dual quaternion this equals dq_conjugate_quat."""
    dq = as_float(dq)
    ri = quat_inverse(dq[..., :4])
    return np.concatenate([ri, -quat_mul(ri, quat_mul(dq[..., 4:], ri))], axis=-1)


def dq_transform_points(dq, p) -> np.ndarray:
    """Apply unit dual quaternions (..., 8) to points (..., 3) -> (..., 3); shapes broadcast."""
    dq = as_float(dq)
    p = _like(dq, p)
    r, d = dq[..., :4], dq[..., 4:]
    # t = 2 (d r*)  written out to avoid a quaternion product: t = 2 (w_r d_v - w_d r_v + r_v x d_v)
    rv, rw = r[..., :3], r[..., 3:4]
    dv, dw = d[..., :3], d[..., 3:4]
    t = 2.0 * (rw * dv - dw * rv + cross(rv, dv))
    return quat_rotate(r, p) + t


def dq_to_screw(dq) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unit dual quaternions (..., 8) -> screw parameters (axis l (..., 3), angle (...,) in
    [0, 2 pi], pitch (...,) metres along l, moment m (..., 3) = p x l).
    Pure translations: angle 0, axis = translation direction, pitch = its length, moment 0;
    the identity: axis (0, 1, 0), everything else 0. Near a pure translation the screw axis
    runs far away (|moment| ~ |translation| / angle): the decomposition is ill-conditioned
    there by nature (dq_pow and dq_sclerp switch to an exact limit instead)."""
    dq = as_float(dq)
    batch = dq.shape[:-1]
    dq = dq.reshape(-1, 8)  # flat rows, so that masked assignment works for a single one too
    r, d = dq[..., :4], dq[..., 4:]
    rv, rw = r[..., :3], r[..., 3]
    dv, dw = d[..., :3], d[..., 3]
    s = np.linalg.norm(rv, axis=-1)
    angle = 2.0 * np.arctan2(s, rw)
    pure = s < 1e-9 if dq.dtype == np.float64 else s < 1e-5
    safe_s = np.where(pure, 1.0, s)
    axis = rv / safe_s[..., None]
    pitch = -2.0 * dw / safe_s
    moment = (dv - axis * (0.5 * pitch * rw)[..., None]) / safe_s[..., None]
    if np.any(pure):
        # r = +-1: t = 2 d r* = +-2 d_v
        t = 2.0 * dv[pure] * np.sign(np.where(rw[pure] == 0, 1.0, rw[pure]))[..., None]
        tn = np.linalg.norm(t, axis=-1)
        tiny = tn < 1e-300
        ax = t / np.where(tiny, 1.0, tn)[..., None]
        ax[tiny] = _like(dq, [0.0, 1.0, 0.0])
        axis[pure] = ax
        pitch[pure] = tn
        moment[pure] = 0.0
        angle[pure] = np.where(rw[pure] < 0, 2.0 * np.pi, 0.0)
    return (
        axis.reshape(*batch, 3),
        angle.reshape(batch),
        pitch.reshape(batch),
        moment.reshape(*batch, 3),
    )


def dq_from_screw(axis, angle, pitch, moment) -> np.ndarray:
    """Screw parameters (see dq_to_screw) -> unit dual quaternions (..., 8)."""
    axis = as_float(axis)
    angle = _like(axis, angle)[..., None]
    pitch = _like(axis, pitch)[..., None]
    moment = _like(axis, moment)
    sh, ch = np.sin(0.5 * angle), np.cos(0.5 * angle)
    real = np.concatenate([sh * axis, ch], axis=-1)
    dual = np.concatenate([sh * moment + 0.5 * pitch * ch * axis, -0.5 * pitch * sh], axis=-1)
    shape = np.broadcast_shapes(real.shape, dual.shape)
    return np.concatenate([np.broadcast_to(real, shape), np.broadcast_to(dual, shape)], axis=-1)


def dq_pow(dq, t) -> np.ndarray:
    """dq^t (..., 8) for unit dual quaternions and real exponents t (...,): the screw motion
    scaled by t (angle and pitch times t). Near-pure translations use the exact limit."""
    dq = as_float(dq)
    t = _like(dq, t)
    axis, angle, pitch, moment = dq_to_screw(dq)
    out = dq_from_screw(axis, angle * t, pitch * t, moment)
    # tiny rotations: the screw axis is ill-conditioned; the power of the rotation and a scaled
    # translation are exact to O(angle * |translation|), far below float precision here
    s = np.linalg.norm(dq[..., :3], axis=-1)
    near = s < 1e-6
    if np.any(near):
        q, tr = dq_to_rotation_translation(dq)
        tt = np.broadcast_to(t, s.shape)
        q_t = quat_exp(tt[..., None] * quat_log(q))
        alt = dq_from_rotation_translation(q_t, tt[..., None] * tr)
        out = np.where(near[..., None], alt, out)
    return out


def dq_sclerp(a, b, t) -> np.ndarray:
    """Screw linear interpolation a (a^-1 b)^t between unit dual quaternions a, b (..., 8) with
    t (...,) broadcasting; takes the shortest path (b is flipped when a.real . b.real < 0)."""
    a = as_float(a)
    b = _like(a, b)
    b = np.where(np.sum(a[..., :4] * b[..., :4], axis=-1, keepdims=True) < 0, -b, b)
    rel = dq_normalize(dq_mul(dq_conjugate_quat(a), b))
    return dq_normalize(dq_mul(a, dq_pow(rel, t)))


def dq_blend(dqs, weights) -> np.ndarray:
    """Dual quaternion linear blending (Kavan et al. 2008): dqs (..., K, 8), weights (..., K) ->
    unit dual quaternions (..., 8). Each dq is flipped to the hemisphere of the first one (the
    pivot) before the weighted sum, so q and -q blend the same; the sum is normalized. A sum with
    a zero real part (all weights zero) gives the identity."""
    dqs = as_float(dqs)
    w = _like(dqs, weights)
    # einsum contractions and one normalization in place: no (..., K, 8) temporaries (the
    # products-then-sums form was 4.9x slower than an einsum)
    pivot = dqs[..., 0, :4]
    sign = np.where(np.einsum("...kc,...c->...k", dqs[..., :4], pivot) < 0, -1.0, 1.0)
    blended = np.einsum("...k,...kc->...c", w * sign, dqs)
    r, d = blended[..., :4], blended[..., 4:]
    rn = np.sqrt(np.einsum("...c,...c->...", r, r))
    zero = rn < _eps(dqs)
    if np.any(zero):
        blended[zero] = dq_identity(dtype=blended.dtype)
        rn[zero] = 1.0
    # as dq_normalize: |r| = 1, then the dual part made orthogonal to the real part
    blended /= rn[..., None]
    d -= r * np.einsum("...c,...c->...", r, d)[..., None]
    return blended
