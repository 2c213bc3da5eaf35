"""The compiled loop of `rig.mapping.Mapping.apply` (rig.compiled: numba when enabled, else
these plain Python functions, which nothing calls in the fallback: `Mapping.apply_numpy` is the
fallback and the reference `_apply_rows` is tested against, tests/rig/test_compiled.py).

Kept apart from rig/mapping.py as rig/skinning_compiled.py is from rig/skinning.py: the
per-frame kernel over the index arrays `Mapping._compile` builds, nothing else.
"""

from __future__ import annotations

import numpy as np

from rig import compiled


@compiled.jit
def _quat_mul_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out (4,) = the Hamilton product a b of a, b (4,) (rig.transforms.quat_mul); out may be
    a or b."""
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    out[0] = aw * bx + ax * bw + ay * bz - az * by
    out[1] = aw * by - ax * bz + ay * bw + az * bx
    out[2] = aw * bz + ax * by - ay * bx + az * bw
    out[3] = aw * bw - ax * bx - ay * by - az * bz


@compiled.jit
def _apply_rows(
    angles: np.ndarray,
    sign_gain: np.ndarray,
    offset: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    axis_vec: np.ndarray,
    slots: np.ndarray,
    entry_joint: np.ndarray,
    entry_mat: np.ndarray,
    bone_slots: np.ndarray,
    bones: np.ndarray,
    bone_rest: np.ndarray,
    q_channel: np.ndarray,
    q_module: np.ndarray,
    q_entry: np.ndarray,
    out: np.ndarray,
) -> None:
    """Compiled `Mapping.apply` over the arrays `_compile` built (the steps of
    `apply_numpy`): angles (C,) radians -> out[bones] (J, 4). Scratch (the mapping's, one
    thread): q_channel (C + 1, 4) with the identity last, q_module (M, 4), q_entry (E + 1, 4)
    with the identity last."""
    for ch in range(angles.shape[0]):  # per channel: clip(sign gain angle + offset), halved
        theta = min(max(angles[ch] * sign_gain[ch] + offset[ch], lo[ch]), hi[ch]) * 0.5
        s = np.sin(theta)
        for i in range(3):
            q_channel[ch, i] = axis_vec[ch, i] * s
        q_channel[ch, 3] = np.cos(theta)
    for m in range(slots.shape[0]):  # module rotation = product of its axes' rotations
        for i in range(4):
            q_module[m, i] = q_channel[slots[m, 0], i]
        for k in range(1, slots.shape[1]):
            _quat_mul_into(q_module[m], q_channel[slots[m, k]], q_module[m])
    for e in range(entry_joint.shape[0]):
        # the module's rotation vector (angle in [0, pi]), scaled by the share, in the
        # bone's frame, back to a quaternion (kernels.quat_to/from_rotation_vector)
        q = q_module[entry_joint[e]]
        flip = -1.0 if q[3] < 0 else 1.0
        vx, vy, vz = q[0] * flip, q[1] * flip, q[2] * flip
        sv = np.sqrt(vx * vx + vy * vy + vz * vz)
        scale = 2.0 * np.arctan2(sv, q[3] * flip) / sv if sv > 1e-12 else 2.0
        vx, vy, vz = vx * scale, vy * scale, vz * scale
        mat = entry_mat[e]
        rx = mat[0, 0] * vx + mat[0, 1] * vy + mat[0, 2] * vz
        ry = mat[1, 0] * vx + mat[1, 1] * vy + mat[1, 2] * vz
        rz = mat[2, 0] * vx + mat[2, 1] * vy + mat[2, 2] * vz
        a = np.sqrt(rx * rx + ry * ry + rz * rz)
        half = 0.5 * a
        scale = np.sin(half) / a if a > 1e-12 else 0.5
        q_entry[e, 0], q_entry[e, 1], q_entry[e, 2] = rx * scale, ry * scale, rz * scale
        q_entry[e, 3] = np.cos(half)
    qb = np.empty(4)
    for r in range(bones.shape[0]):  # per bone: its entries composed, after the rest
        for i in range(4):
            qb[i] = q_entry[bone_slots[r, 0], i]
        for k in range(1, bone_slots.shape[1]):
            _quat_mul_into(qb, q_entry[bone_slots[r, k]], qb)
        _quat_mul_into(bone_rest[r], qb, out[bones[r]])
