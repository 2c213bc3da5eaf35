"""The per-frame kernels of the hot paths: rotation conversions, the Hamilton product, rotation
vectors, forward kinematics and bone palettes, over rows of float64 arrays, into caller-owned
buffers. One home for each: the live pipeline, the mapping, IK, skinning and the glTF loader
call these instead of keeping their own.

Each kernel is the fast twin of a reference and is tested against it (tests/rig/test_kernels.py):
rig.transforms states the conventions (quaternions (x, y, z, w), Hamilton product, column
vectors, R @ diag(s)) and is the reference for the rotations; rig.skeleton.forward_kinematics
is the reference for FK. What makes a kernel fast, and what a caller must respect:

- rows, no broadcasting: quaternions (N, 4), rotation vectors (N, 3), matrices (N, 3, 3) or
  (N, 4, 4), float64; no checks of shapes or dtypes.
- unit quaternions in (nothing is normalized on the way in: a quaternion of norm n gives
  n^2 R from `quat_to_matrix`).
- few numpy calls: at these sizes (a few to a few hundred rows) each numpy call costs about as
  much as its arithmetic, so a product or a rotation matrix is one matmul of the outer product
  q p^T (N, 16) with a constant table rather than a dozen elementwise calls.
- `out=` buffers, which may be strided views (e.g. world[:, :3, :3]).

Compiled: `fk`, `palette` and `palette_dq` run numba loops (`fk_rows`, `palette_rows`,
`palette_dq_rows`; rig.compiled: nogil, cached to disk, loaded by `warm()`) when
rig.compiled.ENABLED: one call per frame instead of a few numpy calls per depth level (30x
less at 20 joints, see bench/bench_fk.py). Their numpy versions (`fk_numpy`,
`palette_dq_numpy`, np.matmul) are the fallback and what tests/rig/test_compiled.py compares
them with.

Thread safety: the functions are stateless and an `FKPlan` is read-only (share it between
threads); an `FKScratch` is the buffers of one `fk` call at a time (one per thread).

Layer: below rig.skeleton and above rig.transforms (ARCHITECTURE.md): it imports numpy,
rig.compiled and rig.transforms only (its product table is read off rig.transforms.quat_mul, so the convention
is stated once). Why one flat module rather than rig/kinematics/: every kernel here serves
several callers in different layers (the pipeline, the mapping, IK, skinning, the glTF
loader), and none needs more than numpy, so one small module at the bottom is the home all of
them can import. It is a little over 600 lines because each compiled kernel sits beside the
numpy version it must agree with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig import compiled
from rig.transforms import cross
from rig.transforms import quat_mul as _reference_quat_mul

__all__ = [
    "quat_mul",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_to_rotation_vector",
    "quat_from_rotation_vector",
    "matrix_to_rotation_vector",
    "depth_of",
    "depth_levels",
    "FKPlan",
    "FKScratch",
    "fk_plan",
    "fk",
    "compose",
    "fk_numpy",
    "fk_rows",
    "palette",
    "palette_rows",
    "palette_dq",
    "palette_dq_numpy",
    "palette_dq_rows",
    "warm",
]

# ----------------------------------------------------------------------------- constant tables

_X, _Y, _Z, _W = range(4)


def _product_table() -> np.ndarray:
    """(16, 4): (a b)_i = sum_kl T[4 k + l, i] a_k b_l, the Hamilton product of rig.transforms
    (read off its values on the basis quaternions: the product is bilinear)."""
    eye = np.eye(4)
    return np.array([_reference_quat_mul(eye[k], eye[m]) for k in range(4) for m in range(4)])


def _rotation_table() -> np.ndarray:
    """(16, 9): R.flat = (q q^T).flat @ T for a unit quaternion q (the homogeneous form of the
    rotation matrix, exact for |q| = 1)."""
    table = np.zeros((16, 9))

    def put(entry: int, k: int, m: int, c: float) -> None:
        table[4 * k + m, entry] += c

    # diagonal: R00 = xx - yy - zz + ww, R11 = -xx + yy - zz + ww, R22 = -xx - yy + zz + ww
    for entry, signs in ((0, (1, -1, -1)), (4, (-1, 1, -1)), (8, (-1, -1, 1))):
        for axis, sg in zip((_X, _Y, _Z), signs, strict=True):
            put(entry, axis, axis, sg)
        put(entry, _W, _W, 1.0)
    # off-diagonal: 2 (product pair) +- 2 (w term)
    for entry, (k, m), (wk, sg) in (
        (1, (_X, _Y), (_Z, -1)),
        (3, (_X, _Y), (_Z, 1)),
        (2, (_X, _Z), (_Y, 1)),
        (6, (_X, _Z), (_Y, -1)),
        (5, (_Y, _Z), (_X, -1)),
        (7, (_Y, _Z), (_X, 1)),
    ):
        put(entry, k, m, 2.0)
        put(entry, wk, _W, 2.0 * sg)
    return table


def _shepperd_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shepperd's four candidates as linear forms of the matrix entries r.flat (9,):
    candidates (N, 16) = r.flat @ C + c0 (row k of the (4, 4) is 4 q_k q), and the pivots
    (N, 4) = r.flat @ P (the diagonal and the trace: each row keeps its largest)."""
    c = np.zeros((9, 4, 4))
    r = [[3 * i + j for j in range(3)] for i in range(3)]
    # symmetric parts m_ij + m_ji and antisymmetric parts m_kj - m_jk, as in
    # rig.transforms.quat_from_matrix
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for a, b in ((i, j), (j, i)):
            c[r[i][j], a, b] += 1.0
            c[r[j][i], a, b] += 1.0
    for axis, (i, j) in ((0, (2, 1)), (1, (0, 2)), (2, (1, 0))):
        for a, b in ((axis, 3), (3, axis)):
            c[r[i][j], a, b] += 1.0
            c[r[j][i], a, b] -= 1.0
    for k in range(3):  # diagonal: 1 + 2 m_kk - trace
        for d in range(3):
            c[r[d][d], k, k] += 1.0 if d == k else -1.0
    for d in range(3):  # 1 + trace
        c[r[d][d], 3, 3] += 1.0
    one = np.eye(4).reshape(16)
    pivot = np.zeros((9, 4))
    for d in range(3):
        pivot[r[d][d], d] = 1.0
        pivot[r[d][d], 3] = 1.0
    return c.reshape(9, 16), one, pivot


_PRODUCT = _product_table()
_ROTATION = _rotation_table()
_SHEPPERD, _SHEPPERD_ONE, _PIVOT = _shepperd_tables()
for _table in (_PRODUCT, _ROTATION, _SHEPPERD, _SHEPPERD_ONE, _PIVOT):
    _table.setflags(write=False)
del _table

# ----------------------------------------------------------------------------- rotations


def quat_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Hamilton products a b (N, 4) of quaternion rows a, b (N, 4) (the rotation b, then a):
    rig.transforms.quat_mul. out: (N, 4) C-contiguous, or None for a new array."""
    n = a.shape[0]
    outer = np.multiply(a[:, :, None], b[:, None, :]).reshape(n, 16)
    if out is None:
        return outer @ _PRODUCT
    return np.matmul(outer, _PRODUCT, out=out)


def quat_to_matrix(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Unit quaternions (N, 4) -> rotation matrices (N, 3, 3): rig.transforms.quat_to_matrix
    for |q| = 1. out: (N, 3, 3), any strides (world[:, :3, :3] is fine), or None."""
    n = q.shape[0]
    r = (np.multiply(q[:, :, None], q[:, None, :]).reshape(n, 16) @ _ROTATION).reshape(n, 3, 3)
    if out is None:
        return r
    out[...] = r
    return out


def matrix_to_quat(r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation matrices (N, 3, 3) (any strides) -> unit quaternions (N, 4) with w >= 0:
    rig.transforms.quat_from_matrix. Shepperd's method: each row takes the candidate with the
    largest pivot, so half turns are exact. out: (N, 4) (a view is fine) or None."""
    n = r.shape[0]
    flat = r.reshape(n, 9)
    cand = flat @ _SHEPPERD
    cand += _SHEPPERD_ONE
    q = cand.reshape(n, 4, 4)[np.arange(n), np.argmax(flat @ _PIVOT, axis=1)]
    scale = np.where(q[:, 3] < 0.0, -1.0, 1.0) / np.sqrt(np.einsum("ij,ij->i", q, q))
    if out is None:
        q *= scale[:, None]
        return q
    return np.multiply(q, scale[:, None], out=out)


def quat_to_rotation_vector(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Unit quaternions (N, 4) -> rotation vectors axis * angle (N, 3), angle in [0, pi]:
    rig.transforms.quat_to_rotation_vector. out: (N, 3) or None."""
    w = q[:, 3]
    flip = np.where(w < 0, -1.0, 1.0)
    v = q[:, :3] * flip[:, None]
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    angle = 2.0 * np.arctan2(s, w * flip)
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    if out is None:
        return v * scale[:, None]
    return np.multiply(v, scale[:, None], out=out)


def quat_from_rotation_vector(rv: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation vectors axis * angle (N, 3) -> unit quaternions (N, 4):
    rig.transforms.quat_from_rotation_vector. out: (N, 4) (a view is fine) or None."""
    if out is None:
        out = np.empty((rv.shape[0], 4))
    a = np.sqrt(np.einsum("ij,ij->i", rv, rv))
    half = 0.5 * a
    scale = np.where(a > 1e-12, np.sin(half) / np.maximum(a, 1e-300), 0.5)
    np.multiply(rv, scale[:, None], out=out[:, :3])
    np.cos(half, out=out[:, 3])
    return out


def matrix_to_rotation_vector(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) -> rotation vectors axis * angle (N, 3), angle in [0, pi]
    (the log map; rig.transforms.quat_to_rotation_vector(quat_from_matrix(r))). The axis comes
    from the antisymmetric part, except near a half turn, where that vanishes and the axis is
    the eigenvector of r + I (rare: a loop over those rows)."""
    vee = 0.5 * np.stack(
        [r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], axis=-1
    )
    s = np.linalg.norm(vee, axis=-1)
    c = 0.5 * (r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2] - 1.0)
    angle = np.arctan2(s, c)
    out = vee * np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 1.0)[:, None]
    near_pi = (s < 1e-6) & (c < 0)
    if np.any(near_pi):  # half turn: the axis is the eigenvector of r + I
        for i in np.flatnonzero(near_pi):
            m = r[i] + np.eye(3)
            col = m[:, np.argmax(np.linalg.norm(m, axis=0))]
            out[i] = np.pi * col / np.linalg.norm(col)
    return out


# ----------------------------------------------------------------------------- hierarchy


def depth_of(parents: np.ndarray) -> np.ndarray:
    """(J,) int64 depths (0 for a root) of a forest given by parents (J,) (-1: a root), in any
    order: pointer jumping, ceil(log2 depth) + 1 numpy passes (linear work per pass, no Python
    loop over joints). Raises ValueError if the parent links contain a cycle."""
    nxt = np.array(parents, dtype=np.intp).reshape(-1)
    depth = (nxt >= 0).astype(np.int64)
    for _ in range(max(len(nxt), 1).bit_length() + 1):
        linked = np.flatnonzero(nxt >= 0)
        if linked.size == 0:
            return depth
        up = nxt[linked]
        # both gathers before either write: every row jumps by its old pointer
        depth_up, nxt_up = depth[up], nxt[up]
        depth[linked] += depth_up
        nxt[linked] = nxt_up
    raise ValueError("the parent links contain a cycle")


def depth_levels(parents: np.ndarray) -> tuple[np.ndarray, ...]:
    """Joint indices grouped by depth (roots first), each level ascending: one stable argsort
    and a bincount (linear in J for any depth; the order of `parents` is free)."""
    depth = depth_of(parents)
    if depth.size == 0:
        return ()
    order = np.argsort(depth, kind="stable")
    ends = np.cumsum(np.bincount(depth))
    return tuple(np.split(order, ends[:-1]))


# step kinds of an FKPlan
_COPY_RUN, _COPY, _ONE, _RUN, _GATHER = range(5)


@dataclass(frozen=True, eq=False, kw_only=True)
class FKPlan:
    """How `fk` composes the transforms of a skeleton's joints, or of a subset of them, laid
    out once (read-only; share it freely).

    joints      (P,) the skeleton indices of the P slots (all joints: 0..J-1)
    parent_row  (P,) where each slot's parent transform is in `out`: a slot (< P), a base
                (P + b), or -1 (the model space: a root)
    bases       (B,) skeleton indices of the parents outside the slots (a subset's fixed
                frames): the caller writes their model-space transforms in out[P:P + B]
    scales      (P, 1, 3) rest scales of the slots (R @ diag(s)), or None when all are 1
    steps       the composition, one entry per depth level (or per joint of a level of one):
                parents before children
    order       (P,) the slots parents first (the steps' slots in turn): the compiled FK
                composes one slot after the other in this order
    scale_rows  (P, 3) the rest scales as rows (ones when `scales` is None)
    """

    joints: np.ndarray
    parent_row: np.ndarray
    bases: np.ndarray
    scales: np.ndarray | None
    steps: tuple[tuple, ...]
    order: np.ndarray
    scale_rows: np.ndarray

    @property
    def num_slots(self) -> int:
        return len(self.joints)

    @property
    def num_rows(self) -> int:
        """P + B: the rows of `fk`'s `out`."""
        return len(self.joints) + len(self.bases)


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _level_step(slots: list[int], rows: list[int]) -> tuple:
    """One composition step: out[slots] = out[rows] @ local[slots] (a single joint by integer
    indices, a contiguous run through a slice: no gather or scatter of the slots)."""
    if len(slots) == 1:
        return (_ONE, slots[0], rows[0])
    rows_a = _ro(np.array(rows, dtype=np.intp))
    if slots[-1] - slots[0] == len(slots) - 1:  # ascending, so contiguous
        return (_RUN, slice(slots[0], slots[-1] + 1), rows_a)
    return (_GATHER, _ro(np.array(slots, dtype=np.intp)), rows_a)


def fk_plan(
    parents: np.ndarray | Sequence[int],
    rest_scales: np.ndarray | None = None,
    joints: np.ndarray | Sequence[int] | None = None,
) -> FKPlan:
    """The FK plan of a hierarchy: parents (J,) (-1: a root; any order, no cycles), rest_scales
    (J, 3) or None (unit), joints: the subset of joints to compose (their parents outside it
    become bases), None for all. Linear in J (Python lists: a plan is built once)."""
    up_of = np.asarray(parents).reshape(-1).tolist()
    if joints is None:
        slots = list(range(len(up_of)))
        slot_of: dict[int, int] | None = None
    else:
        slots = sorted({int(j) for j in np.asarray(joints).reshape(-1).tolist()})
        slot_of = {j: k for k, j in enumerate(slots)}
    # each slot's parent slot (-1: a root or a parent outside the slots)
    parent_slot = []
    outside = set()
    for j in slots:
        up = up_of[j]
        s = up if slot_of is None or up < 0 else slot_of.get(up, -1)
        if up >= 0 and s < 0:
            outside.add(up)
        parent_slot.append(s)
    bases = sorted(outside)
    base_row = {b: len(slots) + i for i, b in enumerate(bases)}
    parent_row = [
        s if s >= 0 or up_of[j] < 0 else base_row[up_of[j]]
        for j, s in zip(slots, parent_slot, strict=True)
    ]
    if all(s < k for k, s in enumerate(parent_slot)):  # parents first: one pass
        depth = [0] * len(slots)
        for k, s in enumerate(parent_slot):
            if s >= 0:
                depth[k] = depth[s] + 1
    else:
        depth = depth_of(np.array(parent_slot, dtype=np.intp)).tolist()
    levels: list[list[int]] = [[] for _ in range(max(depth, default=-1) + 1)]
    for k, d in enumerate(depth):
        levels[d].append(k)
    steps: list[tuple] = []
    order = [k for level in levels for k in level]  # level by level: parents first
    for d, level in enumerate(levels):
        if d == 0:
            roots = [k for k in level if parent_row[k] < 0]
            if roots:
                if roots[-1] - roots[0] == len(roots) - 1:
                    steps.append((_COPY_RUN, slice(roots[0], roots[-1] + 1), None))
                else:
                    steps.append((_COPY, _ro(np.array(roots, dtype=np.intp)), None))
            level = [k for k in level if parent_row[k] >= 0]
            if not level:
                continue
        steps.append(_level_step(level, [parent_row[k] for k in level]))
    scales = None
    scale_rows = np.ones((len(slots), 3))
    if rest_scales is not None:
        sc = np.asarray(rest_scales, dtype=np.float64)[slots]
        if not np.all(sc == 1.0):
            scales = _ro(sc[:, None, :].copy())
            scale_rows[:] = sc
    return FKPlan(
        joints=_ro(np.array(slots, dtype=np.intp)),
        parent_row=_ro(np.array(parent_row, dtype=np.intp)),
        bases=_ro(np.array(bases, dtype=np.intp)),
        scales=scales,
        steps=tuple(steps),
        order=_ro(np.array(order, dtype=np.intp)),
        scale_rows=_ro(scale_rows),
    )


class FKScratch:
    """The buffers one `fk` call writes besides its output: local (P, 4, 4), the slots' local
    transforms (bottom rows (0, 0, 0, 1) set once here). Owned by one caller (thread)."""

    def __init__(self, plan: FKPlan) -> None:
        self.local = np.zeros((plan.num_slots, 4, 4))
        self.local[:, 3, 3] = 1.0


def compose(plan: FKPlan, local: np.ndarray, out: np.ndarray) -> np.ndarray:
    """out[k] = out[parent_row[k]] @ local[k] for every slot k, parents first; a root's is
    local[k] itself. local (P, 4, 4) and out (P + B, 4, 4) must not overlap; out[P:] holds the
    bases' transforms (the caller's). Returns out."""
    matmul = np.matmul
    for kind, a, b in plan.steps:
        if kind == _ONE:
            matmul(out[b], local[a], out[a])
        elif kind == _RUN:
            matmul(out[b], local[a], out[a])
        elif kind == _GATHER:
            out[a] = matmul(out[b], local[a])
        else:  # _COPY_RUN, _COPY
            out[a] = local[a]
    return out


def fk(
    plan: FKPlan,
    local_q: np.ndarray,
    local_t: np.ndarray,
    out: np.ndarray,
    scratch: FKScratch,
) -> np.ndarray:
    """Model-space transforms out (P + B, 4, 4) of the slots' local rotations local_q (P, 4)
    (unit quaternions) and translations local_t (P, 3) metres, with the plan's rest scales:
    out[k] = out[parent] @ T R S, rig.skeleton.forward_kinematics for one pose. out[P:] are
    the bases' transforms (the caller writes them; none for a whole skeleton). Returns out.
    Compiled (`fk_rows`) when rig.compiled.ENABLED: then `scratch` is not written."""
    if compiled.ENABLED:
        fk_rows(plan.order, plan.parent_row, plan.scale_rows, local_q, local_t, out)
        return out
    return fk_numpy(plan, local_q, local_t, out, scratch)


def fk_numpy(
    plan: FKPlan,
    local_q: np.ndarray,
    local_t: np.ndarray,
    out: np.ndarray,
    scratch: FKScratch,
) -> np.ndarray:
    """`fk` in numpy (one matmul per depth level): the fallback, and the reference the
    compiled `fk_rows` is tested against. Writes scratch.local (the local transforms)."""
    local = scratch.local
    rot = quat_to_matrix(local_q, local[:, :3, :3])
    if plan.scales is not None:
        rot *= plan.scales
    local[:, :3, 3] = local_t
    return compose(plan, local, out)


@compiled.jit
def fk_rows(
    order: np.ndarray,
    parent_row: np.ndarray,
    scale_rows: np.ndarray,
    local_q: np.ndarray,
    local_t: np.ndarray,
    out: np.ndarray,
) -> None:
    """Compiled FK, one slot after the other: for k in order (P,) (parents first),
    out[k] = out[parent_row[k]] @ [R(local_q[k]) diag(scale_rows[k]) | local_t[k]], or that
    local transform itself when parent_row[k] < 0. local_q (P, 4) unit quaternions (the
    homogeneous rotation formula of `quat_to_matrix`), local_t (P, 3) metres, scale_rows
    (P, 3), out (P + B, 4, 4) (rows P.. are the caller's bases)."""
    r = np.empty((3, 4))
    for idx in range(order.shape[0]):
        k = order[idx]
        x, y, z, w = local_q[k, 0], local_q[k, 1], local_q[k, 2], local_q[k, 3]
        xx, yy, zz, ww = x * x, y * y, z * z, w * w
        sx, sy, sz = scale_rows[k, 0], scale_rows[k, 1], scale_rows[k, 2]
        r[0, 0] = (xx - yy - zz + ww) * sx
        r[0, 1] = 2.0 * (x * y - z * w) * sy
        r[0, 2] = 2.0 * (x * z + y * w) * sz
        r[1, 0] = 2.0 * (x * y + z * w) * sx
        r[1, 1] = (-xx + yy - zz + ww) * sy
        r[1, 2] = 2.0 * (y * z - x * w) * sz
        r[2, 0] = 2.0 * (x * z - y * w) * sx
        r[2, 1] = 2.0 * (y * z + x * w) * sy
        r[2, 2] = (-xx - yy + zz + ww) * sz
        r[0, 3], r[1, 3], r[2, 3] = local_t[k, 0], local_t[k, 1], local_t[k, 2]
        p = parent_row[k]
        if p < 0:
            for i in range(3):
                for j in range(4):
                    out[k, i, j] = r[i, j]
            out[k, 3, 0], out[k, 3, 1], out[k, 3, 2], out[k, 3, 3] = 0.0, 0.0, 0.0, 1.0
            continue
        for i in range(4):
            a0, a1, a2, a3 = out[p, i, 0], out[p, i, 1], out[p, i, 2], out[p, i, 3]
            for j in range(3):
                out[k, i, j] = a0 * r[0, j] + a1 * r[1, j] + a2 * r[2, j]
            out[k, i, 3] = a0 * r[0, 3] + a1 * r[1, 3] + a2 * r[2, 3] + a3


# ----------------------------------------------------------------------------- palettes


def palette(world: np.ndarray, inverse_bind: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Bone palette out (J, 4, 4) = world (J, 4, 4) @ inverse_bind (J, 4, 4):
    rig.skeleton.skinning_palette into a buffer (compiled when rig.compiled.ENABLED)."""
    if compiled.ENABLED:
        palette_rows(world, inverse_bind, out)
        return out
    return np.matmul(world, inverse_bind, out=out)


@compiled.jit
def palette_rows(world: np.ndarray, inverse_bind: np.ndarray, out: np.ndarray) -> None:
    """Compiled `palette`: out[j] = world[j] @ inverse_bind[j], all (J, 4, 4) float64."""
    for j in range(world.shape[0]):
        for i in range(4):
            a0, a1, a2, a3 = world[j, i, 0], world[j, i, 1], world[j, i, 2], world[j, i, 3]
            for c in range(4):
                out[j, i, c] = (
                    a0 * inverse_bind[j, 0, c]
                    + a1 * inverse_bind[j, 1, c]
                    + a2 * inverse_bind[j, 2, c]
                    + a3 * inverse_bind[j, 3, c]
                )


def palette_dq(m: np.ndarray, out: np.ndarray, scaled: bool = False) -> np.ndarray:
    """Rigid transforms m (J, 4, 4) -> unit dual quaternions out (J, 8), real (x, y, z, w) with
    w >= 0 then dual: rig.transforms.dq_from_matrix into a buffer. scaled=True: the rotation
    part may carry scale, divided out by its column norms first (as dq_from_matrix does;
    scale is dropped); False: the columns are unit (a rigid palette). Returns out.
    Compiled (`palette_dq_rows`) when rig.compiled.ENABLED."""
    if compiled.ENABLED:
        palette_dq_rows(m, out, scaled)
        return out
    return palette_dq_numpy(m, out, scaled)


def palette_dq_numpy(m: np.ndarray, out: np.ndarray, scaled: bool = False) -> np.ndarray:
    """`palette_dq` in numpy: the fallback, and the reference `palette_dq_rows` is tested
    against."""
    r = m[:, :3, :3]
    if scaled:
        norms = np.sqrt(np.einsum("nij,nij->nj", r, r))
        r = r / np.where(norms == 0.0, 1.0, norms)[:, None, :]
    q = matrix_to_quat(r, out=out[:, :4])
    t = m[:, :3, 3]
    v, w = q[:, :3], q[:, 3]
    # dual = 0.5 (t, 0) q = 0.5 (w t + t x v, -t.v)
    out[:, 4:7] = 0.5 * (w[:, None] * t + cross(t, v))
    out[:, 7] = -0.5 * np.einsum("ij,ij->i", t, v)
    return out


@compiled.jit
def palette_dq_rows(m: np.ndarray, out: np.ndarray, scaled: bool) -> None:
    """Compiled `palette_dq`: m (J, 4, 4) float64 -> out (J, 8). Shepperd's method as
    `matrix_to_quat` (the candidate of the largest of m00, m11, m22 and the trace; the first
    on a tie), w >= 0; scaled: the columns of the rotation part divided by their norms."""
    r = np.empty((3, 3))
    for n in range(m.shape[0]):
        for c in range(3):
            norm = 1.0
            if scaled:
                norm = np.sqrt(m[n, 0, c] ** 2 + m[n, 1, c] ** 2 + m[n, 2, c] ** 2)
                if norm == 0.0:
                    norm = 1.0
            for i in range(3):
                r[i, c] = m[n, i, c] / norm
        trace = r[0, 0] + r[1, 1] + r[2, 2]
        pivot, best = 0, r[0, 0]
        if r[1, 1] > best:
            pivot, best = 1, r[1, 1]
        if r[2, 2] > best:
            pivot, best = 2, r[2, 2]
        if trace > best:
            pivot = 3
        if pivot == 0:
            x, y = 1.0 + 2.0 * r[0, 0] - trace, r[0, 1] + r[1, 0]
            z, w = r[0, 2] + r[2, 0], r[2, 1] - r[1, 2]
        elif pivot == 1:
            x, y = r[0, 1] + r[1, 0], 1.0 + 2.0 * r[1, 1] - trace
            z, w = r[1, 2] + r[2, 1], r[0, 2] - r[2, 0]
        elif pivot == 2:
            x, y = r[0, 2] + r[2, 0], r[1, 2] + r[2, 1]
            z, w = 1.0 + 2.0 * r[2, 2] - trace, r[1, 0] - r[0, 1]
        else:
            x, y = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0]
            z, w = r[1, 0] - r[0, 1], 1.0 + trace
        scale = (-1.0 if w < 0.0 else 1.0) / np.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x * scale, y * scale, z * scale, w * scale
        out[n, 0], out[n, 1], out[n, 2], out[n, 3] = x, y, z, w
        tx, ty, tz = m[n, 0, 3], m[n, 1, 3], m[n, 2, 3]
        # dual = 0.5 (t, 0) q = 0.5 (w t + t x v, -t.v)
        out[n, 4] = 0.5 * (w * tx + (ty * z - tz * y))
        out[n, 5] = 0.5 * (w * ty + (tz * x - tx * z))
        out[n, 6] = 0.5 * (w * tz + (tx * y - ty * x))
        out[n, 7] = -0.5 * (tx * x + ty * y + tz * z)


def warm() -> None:
    """Load (or, the first time, compile) the compiled FK and palette kernels for the
    float64 C-contiguous buffers the live loop passes, so its first frame does not compile.
    Nothing to do for the numpy fallback."""
    if not compiled.ENABLED:
        return
    plan = fk_plan([-1, 0])
    world = np.empty((2, 4, 4))
    q = np.zeros((2, 4))
    q[:, 3] = 1.0
    fk_rows(plan.order, plan.parent_row, plan.scale_rows, q, np.zeros((2, 3)), world)
    bind = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    pal = np.empty((2, 4, 4))
    palette_rows(world, bind, pal)
    palette_dq_rows(pal, np.empty((2, 8)), False)
