"""The damped least squares loop in Python floats, for small problems (a limb, a 7-joint chain
with one or two effectors: up to 12 touched joints and 1500 flops of J J^T, see
rig.ik.dls_layout). At that size the per-iteration work is a few hundred flops and each numpy
call costs about as much as ~30 of them, so the loop runs on tuples (rig.ik.scalar); it takes
the same steps as the numpy loop of rig.ik.dls (same Jacobian, damping schedule, retraction
and stopping rules; tests/rig/test_ik.py checks that the two agree).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import numpy as np

from rig import kernels
from rig.ik.dls_layout import DLSLayout, DLSScratch, ScalarLayout
from rig.ik.dls_schedule import KEEP, REVERT, STOP, DampingSchedule
from rig.ik.limits import clamp_rotations
from rig.ik.scalar import (
    IDENTITY_ROW,
    IDENTITY_ROW_Q,
    cholesky_solve,
    clamp_row,
    fk_quat_rows,
    fk_rows,
    goal_position,
    goal_rotation_rows,
    inside_hinges,
    matrix_row,
    rotation_error_row,
    solve3_rows,
    solve3_upper,
    stepped,
    unit_columns,
)
from rig.ik.targets import IKResult, IKTarget

__all__ = ["solve_scalar"]


def solve_scalar(
    layout: DLSLayout,
    scratch: DLSScratch,
    q: np.ndarray,
    t: np.ndarray,
    rest_translations: bool,
    goals: Sequence[IKTarget],
    schedule: DampingSchedule,
) -> IKResult:
    """rig.ik.dls.solve_layout for a layout with python_loop, after the checks: q (J, 4), t (J, 3)
    the checked pose (rest_translations: t is the skeleton's); goals and the start pose as
    Python floats (projected into the limits), the loop (following `schedule`), the result."""
    sc = layout.scalar
    assert sc is not None  # a python_loop layout always has its scalar layout
    rows, lim, slots = layout.rows, layout.limits, layout.slots
    pos_goal = [goal_position(goals[i].position) for i in rows.pos_t]
    rot_goal = [goal_rotation_rows(goals[i].rotation) for i in rows.rot_t]
    q_rows = q[slots.pose_index].tolist()
    q_p = None  # an array copy, only when a clamp is needed
    if sc.hinges and not inside_hinges(q_rows, sc.hinges):
        # pure hinges with their fixed axes at 0 are inside the limits iff the rotation
        # from rest has no component on the fixed axes (cheaper than Euler angles)
        q_p = np.array(q_rows)
        q_p[lim.hinge_slot] = clamp_rotations(
            q_p[lim.hinge_slot], lim.hinge_rest, lim.hinge_lo, lim.hinge_hi
        )
    if lim.other_slot.size:
        q_p = np.array(q_rows) if q_p is None else q_p
        q_p[lim.other_slot] = clamp_rotations(
            q_p[lim.other_slot], lim.other_rest, lim.other_lo, lim.other_hi
        )
    if q_p is not None:
        q_rows = q_p.tolist()
    identity = IDENTITY_ROW_Q if sc.quat_fk else IDENTITY_ROW
    bases: list[tuple] = []
    if slots.fk.bases.size:
        base_worlds = scratch.place_bases(layout, q, t)
        bases = [matrix_row(m) for m in base_worlds]
        if sc.quat_fk:
            base_q = kernels.matrix_to_quat(base_worlds[:, :3, :3]).tolist()
            bases = [(*m, *bq) for m, bq in zip(bases, base_q, strict=True)]
    best_q = _loop(
        layout,
        [tuple(r) for r in q_rows],
        sc.rest_t if rest_translations else t[slots.joints].tolist(),
        [*bases, identity],
        pos_goal,
        rot_goal,
        schedule,
    )
    return schedule.result(q, slots.pose_index, best_q)


def _loop(
    layout: DLSLayout,
    qs: list,
    ts: Sequence[Sequence[float]],
    bases: list,
    pos_goal: list,
    rot_goal: list,
    schedule: DampingSchedule,
) -> list:
    """The loop: qs (P 4-tuples) the slots' start rotations (inside the limits); ts (P
    3-tuples) their translations; bases: the fixed parents' transforms (rows as the chain FK
    writes them) then the model space; pos_goal (3-lists); rot_goal (row-major 9-tuples).
    Returns the best rotations (P 4-tuples) (their errors and the iterations are in
    `schedule`)."""
    sc = layout.scalar
    assert sc is not None
    parents, scales, position_only = sc.parents, sc.scales, sc.position_only
    moves, ranged = sc.moves, sc.ranged
    n_dof, max_step, single = layout.dofs.n_dof, layout.max_step, layout.rows.single_pos
    judge = schedule.judge
    quat_fk = sc.quat_fk
    world = [IDENTITY_ROW_Q if quat_fk else IDENTITY_ROW] * len(qs) + bases
    best_q = qs
    half = None  # the step to apply before the next FK
    if single:
        single_slot = sc.pos[0][0]
        gx, gy, gz = pos_goal[0]
    while True:
        if quat_fk:
            qs = fk_quat_rows(qs, ts, parents, world, position_only, half, moves, ranged)
        else:
            if half is not None:
                qs = [
                    q if m is None else stepped(q, m, half) for q, m in zip(qs, moves, strict=True)
                ]
                for s, args in ranged.items():
                    qs[s] = clamp_row(qs[s], *args)
            fk_rows(qs, ts, parents, scales, world, position_only)
        half = None
        if single:  # one position target (the common case): its error inline
            m = world[single_slot]
            e = (gx - m[9], gy - m[10], gz - m[11])
            score = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
            perr, rerr = math.sqrt(score), 0.0
        else:
            score, perr, rerr, e_pos, e_rot = _errors(sc, world, pos_goal, rot_goal)
        verdict = judge(score, perr, rerr)
        if verdict & KEEP:
            best_q = qs
        if verdict & STOP:
            break
        if verdict & REVERT:
            qs = best_q
            continue
        if single:
            step = _single_target_step(sc, world, e, schedule.lam2)
        else:
            step = _step(sc, n_dof, world, e_pos, e_rot, schedule.lam2)
        biggest = max(map(abs, step))
        if biggest > max_step:
            f = max_step / biggest
            step = [v * f for v in step]
        # q <- q (omega / 2, 1) normalized (see rig.ik.dls), applied with the next FK
        half = [0.5 * v for v in step]
        half.append(0.0)  # the index of a fixed axis
    return best_q


def _errors(
    sc: ScalarLayout, world: list, pos_goal: list, rot_goal: list
) -> tuple[float, float, float, list, list]:
    """(score: the weighted sum of squares the steps minimise, perr / rerr: the worst target's
    position / rotation error, e_pos, e_rot: per target row, the error 3-tuples), for any
    targets (the loop computes a single position target's inline)."""
    score = perr2 = rerr2 = 0.0
    e_pos = []
    for (s, wgt, _), (gx, gy, gz) in zip(sc.pos, pos_goal, strict=True):
        m = world[s]
        ex, ey, ez = gx - m[9], gy - m[10], gz - m[11]
        sq = ex * ex + ey * ey + ez * ez
        perr2 = max(perr2, sq)
        score += wgt * wgt * sq
        e_pos.append((ex, ey, ez))
    e_rot = []
    scales = sc.scales
    for (s, wgt, _), g in zip(sc.rot, rot_goal, strict=True):
        m = world[s]
        ex, ey, ez = rotation_error_row(g, m if scales is None else unit_columns(m))
        sq = ex * ex + ey * ey + ez * ez
        rerr2 = max(rerr2, sq)
        score += wgt * wgt * sq
        e_rot.append((ex, ey, ez))
    return score, math.sqrt(perr2), math.sqrt(rerr2), e_pos, e_rot


def _single_target_step(sc: ScalarLayout, world: list, e: tuple, lam2: float) -> list:
    """The damped step (n_dof floats) for one position target moving every dof (the common
    case): J^T built as columns, J J^T accumulated on the way, a 3x3 solve."""
    s, wgt, _ = sc.pos[0]
    ex, ey, ez = e
    m = world[s]
    px, py, pz = m[9], m[10], m[11]
    scales = sc.scales
    cols = []
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for s, a in sc.dofs:
        m = world[s]
        if scales is None:
            ax, ay, az = m[a], m[3 + a], m[6 + a]
        else:
            r = unit_columns(m)
            ax, ay, az = r[a], r[3 + a], r[6 + a]
        lx, ly, lz = px - m[9], py - m[10], pz - m[11]
        cx = ay * lz - az * ly
        cy = az * lx - ax * lz
        cz = ax * ly - ay * lx
        cols.append((cx, cy, cz))
        a00 += cx * cx
        a01 += cx * cy
        a02 += cx * cz
        a11 += cy * cy
        a12 += cy * cz
        a22 += cz * cz
    if wgt != 1.0:  # the weight scales J and e: w^2 J J^T, w e, step w J^T y
        w2 = wgt * wgt
        a00, a01, a02, a11, a12, a22 = (
            w2 * a00, w2 * a01, w2 * a02, w2 * a11, w2 * a12, w2 * a22
        )  # fmt: skip
        ex, ey, ez = wgt * ex, wgt * ey, wgt * ez
    # (J J^T + lambda^2 I) y = e
    y0, y1, y2 = solve3_upper(a00 + lam2, a01, a02, a11 + lam2, a12, a22 + lam2, ex, ey, ez)
    if wgt != 1.0:
        y0, y1, y2 = wgt * y0, wgt * y1, wgt * y2
    return [cx * y0 + cy * y1 + cz * y2 for cx, cy, cz in cols]


def _step(sc: ScalarLayout, n_dof: int, world: list, e_pos: list, e_rot: list, lam2: float) -> list:
    """The damped least squares step (n_dof floats) for any targets:
    J^T (J J^T + lambda^2 I)^-1 e with the rows of J and e scaled by the target weights."""
    scales = sc.scales
    # the dofs' world axes and origins
    geo = []
    for s, a in sc.dofs:
        m = world[s]
        if scales is None:
            geo.append((m[a], m[3 + a], m[6 + a], m[9], m[10], m[11]))
        else:
            r = unit_columns(m)
            geo.append((r[a], r[3 + a], r[6 + a], m[9], m[10], m[11]))
    rows: list[list[float]] = []
    err: list[float] = []
    for (s, wgt, infl), (ex, ey, ez) in zip(sc.pos, e_pos, strict=True):
        m = world[s]
        px, py, pz = m[9], m[10], m[11]
        rx, ry, rz = [0.0] * n_dof, [0.0] * n_dof, [0.0] * n_dof
        for d in infl:
            ax, ay, az, ox, oy, oz = geo[d]
            lx, ly, lz = px - ox, py - oy, pz - oz
            rx[d] = wgt * (ay * lz - az * ly)
            ry[d] = wgt * (az * lx - ax * lz)
            rz[d] = wgt * (ax * ly - ay * lx)
        rows += (rx, ry, rz)
        err += (wgt * ex, wgt * ey, wgt * ez)
    for (_, wgt, infl), (ex, ey, ez) in zip(sc.rot, e_rot, strict=True):
        rx, ry, rz = [0.0] * n_dof, [0.0] * n_dof, [0.0] * n_dof
        for d in infl:
            ax, ay, az = geo[d][:3]
            rx[d], ry[d], rz[d] = wgt * ax, wgt * ay, wgt * az
        rows += (rx, ry, rz)
        err += (wgt * ex, wgt * ey, wgt * ez)
    # step = J^T (J J^T + lambda^2 I)^-1 e
    jjt = [[sum(map(operator.mul, ri, rj)) for rj in rows] for ri in rows]
    for i, row in enumerate(jjt):
        row[i] += lam2
    y = solve3_rows(jjt, err) if len(err) == 3 else cholesky_solve(jjt, err)
    return [sum(map(operator.mul, col, y)) for col in zip(*rows, strict=True)]
