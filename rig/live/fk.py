"""Buffered rotation conversions, forward kinematics and dual quaternions of the live
pipeline's per-frame path (preallocated outputs, no per-frame allocation of (J, 4, 4) arrays).

Each gives what the reference in rig.transforms / rig.skeleton gives (tests/live/test_live.py
checks them against it). They are to be replaced by the shared fast-path kernels of
rig.kernels; until then the pipeline (rig.live.pipeline) and the pins (rig.live.pins) use
these.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _rotation_from_quat(q: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) -> rotation matrices written into `out` (N, 3, 3) (may be a
    view such as local[:, :3, :3]). R = (w^2 - v.v) I + 2 v v^T + 2 w [v]x."""
    v = q[:, :3]
    w = q[:, 3]
    np.multiply(v[:, :, None], v[:, None, :], out=out)
    out *= 2.0
    d = w * w - np.einsum("ij,ij->i", v, v)
    wv = 2.0 * w[:, None] * v
    out[:, 0, 0] += d
    out[:, 1, 1] += d
    out[:, 2, 2] += d
    out[:, 0, 1] -= wv[:, 2]
    out[:, 1, 0] += wv[:, 2]
    out[:, 0, 2] += wv[:, 1]
    out[:, 2, 0] -= wv[:, 1]
    out[:, 1, 2] -= wv[:, 0]
    out[:, 2, 1] += wv[:, 0]
    return out


def _quat_from_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) -> unit quaternions (N, 4) with w >= 0 (a new array).
    Shepperd's method: each row uses the candidate with the largest pivot, so 180 degree
    turns are exact; the same result as rig.transforms.quat_from_matrix for rotations."""
    n = r.shape[0]
    rt = r.transpose(0, 2, 1)
    sym = r + rt  # m_ij + m_ji
    asym = r - rt  # m_ij - m_ji
    d0, d1, d2 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    pivot = np.empty((n, 4))
    pivot[:, 0], pivot[:, 1], pivot[:, 2] = d0, d1, d2
    np.add(d0 + d1, d2, out=pivot[:, 3])
    tr = pivot[:, 3]
    c = np.empty((n, 4, 4))  # row k: candidate k (= 4 q_k q)
    c[:, 0, 0] = 1.0 + 2.0 * d0 - tr
    c[:, 0, 1] = c[:, 1, 0] = sym[:, 0, 1]
    c[:, 0, 2] = c[:, 2, 0] = sym[:, 0, 2]
    c[:, 1, 2] = c[:, 2, 1] = sym[:, 1, 2]
    c[:, 1, 1] = 1.0 + 2.0 * d1 - tr
    c[:, 2, 2] = 1.0 + 2.0 * d2 - tr
    c[:, 0, 3] = c[:, 3, 0] = asym[:, 2, 1]
    c[:, 1, 3] = c[:, 3, 1] = asym[:, 0, 2]
    c[:, 2, 3] = c[:, 3, 2] = asym[:, 1, 0]
    c[:, 3, 3] = 1.0 + tr
    q = c[np.arange(n), np.argmax(pivot, axis=1)]
    q *= (np.where(q[:, 3] < 0.0, -1.0, 1.0) / np.sqrt(np.einsum("ij,ij->i", q, q)))[:, None]
    return q


class _PoseFK:
    """Forward kinematics into preallocated buffers for one skeleton (the per-frame FK of
    the pipeline; same result as rig.skeleton.forward_kinematics for one pose).

    fk(local_rotations (J, 4) unit quaternions, local_translations (J, 3) metres, out
    (J, 4, 4)) -> out, model-space joint transforms. Rest scales are applied (R @ diag(s))."""

    def __init__(self, skeleton: Any) -> None:
        j = skeleton.num_joints
        parents = np.asarray(skeleton.parents)
        levels = skeleton.depth_levels
        self.roots = np.asarray(levels[0], dtype=np.intp)
        # per depth level: (joints, their parents, a product buffer); a level whose joints
        # are one contiguous run is written through a slice (no scatter)
        self.levels = []
        for idx in levels[1:]:
            idx = np.asarray(idx, dtype=np.intp)
            run = slice(int(idx[0]), int(idx[-1]) + 1) if np.all(np.diff(idx) == 1) else None
            self.levels.append((idx, run, parents[idx].astype(np.intp), np.empty((len(idx), 4, 4))))
        scales = np.asarray(skeleton.rest_scales, dtype=np.float64)
        self.scales = None if np.all(scales == 1.0) else scales[:, None, :]
        self.local = np.zeros((j, 4, 4))
        self.local[:, 3, 3] = 1.0

    def fk(self, q: np.ndarray, t: np.ndarray, out: np.ndarray) -> np.ndarray:
        local = self.local
        r = _rotation_from_quat(q, local[:, :3, :3])
        if self.scales is not None:
            r *= self.scales
        local[:, :3, 3] = t
        out[self.roots] = local[self.roots]
        for idx, run, par, buf in self.levels:
            if run is not None:
                np.matmul(out[par], local[run], out=out[run])
            else:
                np.matmul(out[par], local[idx], out=buf)
                out[idx] = buf
        return out


def _palette_dq(m: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Rigid matrices (J, 4, 4) (no scale) -> unit dual quaternions written into `out`
    (J, 8) (real xyzw with w >= 0, dual xyzw); rig.transforms.dq_from_matrix's result."""
    q = _quat_from_rotation(m[:, :3, :3])
    t = m[:, :3, 3]
    out[:, :4] = q
    v, w = q[:, :3], q[:, 3]
    # dual = 0.5 (t, 0) q = 0.5 (w t + t x v, -t.v)
    out[:, 4:7] = 0.5 * (w[:, None] * t + np.cross(t, v))
    out[:, 7] = -0.5 * np.einsum("ij,ij->i", t, v)
    return out
