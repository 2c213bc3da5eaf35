"""The damping schedule of damped least squares IK: the Levenberg-Marquardt bookkeeping both
loops follow (the numpy loop of rig.ik.dls and the Python-float loop of rig.ik.dls_scalar),
written once so that the two take the same steps by construction.

Per iteration a loop evaluates a pose (FK and errors) and asks `DampingSchedule.judge` what
to do with it. A pose better than the best seen is kept and lambda^2 lowered (the linear model
is trusted a little more); a worse one is undone and lambda^2 raised, and the loop steps again
from the best pose. The solve ends when every target is within tolerance, when the error stops
improving, after `iterations` steps, or after MAX_REJECTED undone steps in a row.

Units: the score is the weighted sum of squares the steps minimise (metres^2 and radians^2);
lambda^2 is in the score's units (metres^2: lambda = damping * the chain's reach).
"""

from __future__ import annotations

import math

import numpy as np

from rig.ik.targets import IKResult

__all__ = ["DampingSchedule", "KEEP", "STOP", "REVERT", "LAMBDA2_FLOOR", "LAMBDA2_DOWN"]

# lambda^2 is multiplied by LAMBDA2_DOWN after each accepted step, down to LAMBDA2_FLOOR times
# its start value (damping * reach)^2: near the solution the step becomes nearly Gauss-Newton
# (fast final convergence), while the start value still damps the first steps from singular
# poses such as a straight chain (measured: 6.0 -> 5.8 iterations on bench/bench_ik.py, and the
# worst case of 200 random targets 22 -> 13; other values within +-0.1 iteration).
LAMBDA2_FLOOR = 1e-2
LAMBDA2_DOWN = 0.25
LAMBDA2_UP = 16.0  # after a rejected step: lambda x 4
MAX_REJECTED = 8  # rejected steps in a row that end the solve
MAX_STALLED = 4  # accepted steps in a row that gain less than STALL_GAIN * tolerance
STALL_GAIN = 1e-3  # (in metres of the root of the score)

# What `judge` tells the loop, as bit flags (0: take a step from the pose just evaluated).
KEEP = 1  # the pose just evaluated is the best so far: save it (before stopping or stepping)
STOP = 2  # done: the best pose saved is the answer
REVERT = 4  # the step overshot: go back to the best pose and evaluate it again


class DampingSchedule:
    """The bookkeeping of one solve (make one per solve; not shared between threads).

    lam2         the lambda^2 of the next step
    iterations   the steps taken so far
    best_errors  (position error (metres), rotation error (radians)) of the best pose: the
                 worst target's
    """

    __slots__ = (
        "lam2",
        "iterations",
        "best_errors",
        "_lam2_min",
        "_max_iterations",
        "_tolerance",
        "_rotation_tolerance",
        "_stall_gain",
        "_can_step",
        "_best_score",
        "_rejected",
        "_stalled",
        "_reverted",
    )

    def __init__(
        self,
        lam2: float,
        max_iterations: int,
        tolerance: float,
        rotation_tolerance: float,
        can_step: bool,
    ) -> None:
        """lam2: the start value of lambda^2; tolerance (metres) and rotation_tolerance
        (radians) on every target; can_step: the problem has degrees of freedom."""
        self.lam2 = lam2
        self.iterations = 0
        self.best_errors = (math.inf, math.inf)
        self._lam2_min = lam2 * LAMBDA2_FLOOR
        self._max_iterations = max_iterations
        self._tolerance = tolerance
        self._rotation_tolerance = rotation_tolerance
        self._stall_gain = STALL_GAIN * tolerance
        self._can_step = can_step
        self._best_score = math.inf
        self._rejected = 0
        self._stalled = 0
        self._reverted = False

    def judge(self, score: float, perr: float, rerr: float) -> int:
        """What to do after evaluating a pose of this `score` and worst-target errors perr
        (metres) and rerr (radians): KEEP, STOP and REVERT flags, 0 to step from the pose
        (with `lam2`; `iterations` then counts that step)."""
        verdict = 0
        best = self._best_score
        if self._reverted:
            self._reverted = False  # back at the best pose: take a new, more damped step
        elif score < best:
            # accepted: trust the linear model a little more (Levenberg-Marquardt); progress
            # counts in metres: the change of the root of the score
            if best < math.inf and math.sqrt(best) - math.sqrt(score) < self._stall_gain:
                self._stalled += 1
            else:
                self._stalled = 0
            self._best_score = score
            self.best_errors = (perr, rerr)
            lam2 = self.lam2 * LAMBDA2_DOWN
            self.lam2 = lam2 if lam2 > self._lam2_min else self._lam2_min
            self._rejected = 0
            verdict = KEEP
        else:
            # the step overshot: back to the best pose, damp harder, try again
            self._rejected += 1
            if self._rejected >= MAX_REJECTED or self.iterations >= self._max_iterations:
                return STOP
            self.lam2 *= LAMBDA2_UP
            self._reverted = True
            return REVERT
        if (
            (perr <= self._tolerance and rerr <= self._rotation_tolerance)
            or self.iterations >= self._max_iterations
            or self._stalled >= MAX_STALLED
            or not self._can_step
        ):
            return verdict | STOP
        self.iterations += 1
        return verdict

    def result(self, pose: np.ndarray, index: slice | np.ndarray, best: object) -> IKResult:
        """The solve's answer: `pose` (J, 4) with the rows `index` replaced by the best
        rotations `best` ((P, 4) array or P 4-tuples); the input pose is not modified."""
        out = pose.copy()
        out[index] = best
        perr, rerr = self.best_errors
        return IKResult(
            local_rotations=out,
            error=perr,
            iterations=self.iterations,
            converged=bool(perr <= self._tolerance and rerr <= self._rotation_tolerance),
            rotation_error=rerr,
        )
