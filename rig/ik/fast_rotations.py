"""The rotations FAST IK's local step fits (rig.ik.fast): for each 3x3 matrix A the rotation R
maximising tr(R^T A) (the rotation nearest A in the Frobenius norm; for a covariance, the
best-fit rotation of Kabsch / Sorkine and Alexa).

    nearest_rotations(a)   the reference: SVD, U V^T with the sign of the last column fixed
    fit_rotations(a, q)    the per-step kernel: Mueller, Bender, Chentanez and Macklin 2016 ("A
                           robust method to extract the rotational part of deformations"),
                           warm-started from each matrix's last rotation q (as quaternions,
                           updated in place), a few cheap iterations instead of an SVD each;
                           compiled (rig.compiled) when numba is there, else the reference

Quaternions (x, y, z, w) as rig.transforms.
"""

from __future__ import annotations

import math

import numpy as np

from rig import compiled

__all__ = ["nearest_rotations", "fit_rotations"]


def nearest_rotations(a: np.ndarray) -> np.ndarray:
    """The rotations (n, 3, 3) nearest (Frobenius) the matrices a (n, 3, 3): U V^T of the SVD
    U S V^T, the last column of U negated where that would be a reflection."""
    u, _, vt = np.linalg.svd(a)
    r = u @ vt
    flip = np.linalg.det(r) < 0
    if flip.any():
        u[flip, :, 2] *= -1.0
        r[flip] = u[flip] @ vt[flip]
    return r


@compiled.jit
def _fit_loop(a: np.ndarray, q: np.ndarray, out: np.ndarray, iterations: int) -> None:
    """Mueller et al. 2016 per matrix: turn R (from q) by omega = sum_i R_i x A_i / |sum_i
    R_i . A_i| (columns i) until |omega| < 1e-9 rad or `iterations`; q (n, 4) updated,
    out (n, 3, 3) = R."""
    for k in range(a.shape[0]):
        x, y, z, w = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        for _ in range(iterations):
            r00 = 1.0 - 2.0 * (y * y + z * z)
            r01 = 2.0 * (x * y - z * w)
            r02 = 2.0 * (x * z + y * w)
            r10 = 2.0 * (x * y + z * w)
            r11 = 1.0 - 2.0 * (x * x + z * z)
            r12 = 2.0 * (y * z - x * w)
            r20 = 2.0 * (x * z - y * w)
            r21 = 2.0 * (y * z + x * w)
            r22 = 1.0 - 2.0 * (x * x + y * y)
            out[k, 0, 0], out[k, 0, 1], out[k, 0, 2] = r00, r01, r02
            out[k, 1, 0], out[k, 1, 1], out[k, 1, 2] = r10, r11, r12
            out[k, 2, 0], out[k, 2, 1], out[k, 2, 2] = r20, r21, r22
            ox = oy = oz = 0.0
            dot = 0.0
            for c in range(3):  # column c of R and of A
                rx, ry, rz = out[k, 0, c], out[k, 1, c], out[k, 2, c]
                ax, ay, az = a[k, 0, c], a[k, 1, c], a[k, 2, c]
                ox += ry * az - rz * ay
                oy += rz * ax - rx * az
                oz += rx * ay - ry * ax
                dot += rx * ax + ry * ay + rz * az
            scale = 1.0 / (abs(dot) + 1e-9)
            ox, oy, oz = ox * scale, oy * scale, oz * scale
            angle = math.sqrt(ox * ox + oy * oy + oz * oz)
            if angle < 1e-9:
                break
            s = math.sin(0.5 * angle) / angle
            dx, dy, dz, dw = ox * s, oy * s, oz * s, math.cos(0.5 * angle)
            # q <- dq * q, normalized
            nx = dw * x + dx * w + dy * z - dz * y
            ny = dw * y - dx * z + dy * w + dz * x
            nz = dw * z + dx * y - dy * x + dz * w
            nw = dw * w - dx * x - dy * y - dz * z
            norm = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
            x, y, z, w = nx / norm, ny / norm, nz / norm, nw / norm
        q[k, 0], q[k, 1], q[k, 2], q[k, 3] = x, y, z, w
        out[k, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
        out[k, 0, 1] = 2.0 * (x * y - z * w)
        out[k, 0, 2] = 2.0 * (x * z + y * w)
        out[k, 1, 0] = 2.0 * (x * y + z * w)
        out[k, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
        out[k, 1, 2] = 2.0 * (y * z - x * w)
        out[k, 2, 0] = 2.0 * (x * z - y * w)
        out[k, 2, 1] = 2.0 * (y * z + x * w)
        out[k, 2, 2] = 1.0 - 2.0 * (x * x + y * y)


def fit_rotations(a: np.ndarray, q: np.ndarray, out: np.ndarray, iterations: int = 12) -> None:
    """out (n, 3, 3) = the rotations maximising tr(R^T a) of a (n, 3, 3), from the warm
    starts q (n, 4) unit quaternions (updated in place to the answer). Compiled: Mueller et
    al.'s iteration (at most `iterations` turns per matrix; a warm start needs one or two).
    Without numba: the SVD reference (q is then set from it)."""
    if compiled.ENABLED:
        _fit_loop(a, q, out, int(iterations))
        return
    from rig.kernels import matrix_to_quat

    out[:] = nearest_rotations(a)
    q[:] = matrix_to_quat(out)
