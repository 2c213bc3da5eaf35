"""Motion synthesised from a motion graph: random walks, and walks that follow a floor path.

A walk is a list of `Step`s: a segment of the graph (`rig.library.graph.MotionGraph`), entered
by a transition (its blend plays first) or by the clip's own continuation. `render_walk`
turns it into frames on the library's skeleton, every piece placed on the floor by the 2D
rigid transform accumulated over the transitions (each one moves the target clip onto the
source: p_world = Ry(theta) p_clip + (x, 0, z)).

Path following is Kovar et al.'s branch and bound: the error of a walk is the sum over its
frames of the squared floor distance between the root and the path point at the same arc
length (beyond the path's end: its end point). From the current walk, a depth-first search
tries the graph's branches (play on in the clip for up to `lookahead_s`, then take one of
the transitions leaving on the way, or play on: the clip's continuation edges contracted,
so a branch is one of Kovar's edges; cheapest per metre first), pruning every partial walk
whose error already reaches the best complete one's, until the walk has gone `horizon_m`
further along the path (or reached its end), within `max_expansions` pieces; the first half
of the best walk's steps is kept and the search repeats from there until the path's end.

Paths: `read_path` reads a CSV of x,z points (metres; a header line is allowed) or an SVG's
first <polyline>/<polygon> points or <path> of M/L (absolute or relative) commands, with
SVG's y as the floor's z and `svg_scale` metres per SVG unit.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.errors import FormatError, RigError
from rig.library.features import place_root, rotate_y
from rig.library.graph import MotionGraph, blend_weights, transition_frames

__all__ = [
    "Placement",
    "Step",
    "SynthesizedMotion",
    "follow_path",
    "random_walk",
    "read_path",
    "render_walk",
]


@dataclass(frozen=True)
class Step:
    """Play `segment`, entered by graph transition `transition` (-1: the clip's own next
    frames, or the walk's start)."""

    segment: int
    transition: int = -1


@dataclass(frozen=True)
class Placement:
    """The 2D rigid transform from a clip's coordinates to the floor: Ry(theta) then
    (x, z) metres."""

    theta: float = 0.0
    x: float = 0.0
    z: float = 0.0

    def then(self, theta: float, offset: np.ndarray) -> Placement:
        """This placement after a transition that moves the target clip onto the source by
        (theta, offset (2,))."""
        moved = rotate_y(np.array([offset[0], 0.0, offset[1]]), self.theta)
        return Placement(self.theta + theta, self.x + moved[0], self.z + moved[2])

    def floor(self, xz: np.ndarray) -> np.ndarray:
        """(n, 2) floor points (x, z) of clip floor points `xz` (n, 2)."""
        c, s = np.cos(self.theta), np.sin(self.theta)
        x, z = xz[:, 0], xz[:, 1]
        return np.stack([x * c + z * s + self.x, -x * s + z * c + self.z], axis=1)


@dataclass(frozen=True, eq=False)
class SynthesizedMotion:
    """T frames at `fps` on the library's skeleton: rotations (T, J, 4) local, root (T, 3)
    metres; blend_starts (B,) the output frames where each transition's blend begins."""

    fps: float
    rotations: np.ndarray
    root: np.ndarray
    steps: tuple[Step, ...]
    blend_starts: np.ndarray

    @property
    def duration_s(self) -> float:
        return (len(self.root) - 1) / self.fps


def render_walk(
    graph: MotionGraph,
    steps: list[Step],
    start: Placement | None = None,
    hold_feet: bool = True,
    max_frames: int | None = None,
) -> SynthesizedMotion:
    """The frames of `steps` (module doc), the first segment placed by `start` (default: its
    first root on the floor origin, heading as recorded), cut at `max_frames`."""
    lib = graph.library
    if not steps:
        raise RigError("a walk needs at least one step")
    if start is None:
        r0 = lib.root[graph.seg_start[steps[0].segment]]
        start = Placement(0.0, -float(r0[0]), -float(r0[2]))
    placement = start
    rotations, roots, blends = [], [], []
    frames = 0
    for step in steps:
        if step.transition >= 0:
            rot, root = transition_frames(graph, step.transition, hold_feet)
            rotations.append(rot)
            blends.append(frames)
            frames += len(rot)
            roots.append(root)
            rotations[-1][:, 0], roots[-1] = place_root(
                rot[:, 0], root, placement.theta, np.array([placement.x, placement.z])
            )
            tr = graph.transitions
            placement = placement.then(float(tr.theta[step.transition]), tr.offset[step.transition])
        a, b = int(graph.seg_start[step.segment]), int(graph.seg_stop[step.segment])
        rot = lib.rotations[a:b].copy()
        rot[:, 0], root = place_root(
            rot[:, 0], lib.root[a:b], placement.theta, np.array([placement.x, placement.z])
        )
        rotations.append(rot)
        roots.append(root)
        frames += b - a
        if max_frames is not None and frames >= max_frames:
            break
    rot_all = np.concatenate(rotations)[:max_frames]
    root_all = np.concatenate(roots)[:max_frames]
    blend_starts = np.array([b for b in blends if b < len(rot_all)], np.int64)
    return SynthesizedMotion(lib.fps, rot_all, root_all, tuple(steps), blend_starts)


def _frames_of(graph: MotionGraph, step: Step) -> int:
    extra = graph.window if step.transition >= 0 else 0
    return extra + int(graph.seg_stop[step.segment] - graph.seg_start[step.segment])


def random_walk(
    graph: MotionGraph,
    seconds: float,
    seed: int | None = None,
    transition_probability: float = 0.5,
    hold_feet: bool = True,
) -> SynthesizedMotion:
    """A random walk of `seconds` on the graph from a random segment: at each segment's end a
    transition is taken with `transition_probability` when one leaves there (always when the
    clip ends), else the clip plays on."""
    if not seconds > 0:
        raise RigError(f"--seconds must be positive, got {seconds}")
    rng = np.random.default_rng(seed)
    target = int(round(seconds * graph.library.fps)) + 1
    steps = [Step(int(rng.integers(graph.segment_count)))]
    frames = _frames_of(graph, steps[0])
    while frames < target:
        options = graph.successors(steps[-1].segment)
        jumps = [o for o in options if o[1] >= 0]
        own = [o for o in options if o[1] < 0]
        pick = jumps if jumps and (not own or rng.random() < transition_probability) else own
        segment, transition = pick[int(rng.integers(len(pick)))]
        steps.append(Step(segment, transition))
        frames += _frames_of(graph, steps[-1])
    return render_walk(graph, steps, hold_feet=hold_feet, max_frames=target)


# ----------------------------------------------------------------------------- paths


def read_path(path: str | Path, svg_scale: float = 0.01) -> np.ndarray:
    """(P, 2) floor points (x, z) metres of a .csv or .svg path (module doc); FormatError
    naming the file when it has fewer than two points or is malformed."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".svg"):
        raise FormatError(f"{path}: a path is a .csv of x,z points or an .svg polyline")
    text = path.read_text(encoding="utf-8", errors="replace")
    points = _svg_points(path, text) * svg_scale if suffix == ".svg" else _csv_points(path, text)
    if len(points) < 2 or not np.all(np.isfinite(points)):
        raise FormatError(f"{path}: a path needs at least two finite points, found {len(points)}")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])
    return points[keep]


def _csv_points(path: Path, text: str) -> np.ndarray:
    rows = []
    for n, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        try:
            rows.append([float(row[0]), float(row[1])])
        except (ValueError, IndexError):
            if rows or n > 1:  # only the first line may be a header
                raise FormatError(
                    f"{path}:{n}: expected two numbers x,z (metres), found {','.join(row)!r}"
                ) from None
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _svg_points(path: Path, text: str) -> np.ndarray:
    poly = re.search(r"<(?:polyline|polygon)\b[^>]*\bpoints\s*=\s*[\"']([^\"']*)[\"']", text)
    if poly:
        values = [float(v) for v in re.findall(_NUMBER, poly.group(1))]
        return np.array(values[: len(values) // 2 * 2]).reshape(-1, 2)
    d = re.search(r"<path\b[^>]*\bd\s*=\s*[\"']([^\"']*)[\"']", text)
    if not d:
        raise FormatError(f"{path}: no <polyline>, <polygon> or <path> element")
    points: list[list[float]] = []
    current = np.zeros(2)
    for command, args in re.findall(r"([MLHVZmlhvz])([^MLHVZmlhvzCcSsQqTtAa]*)", d.group(1)):
        values = [float(v) for v in re.findall(_NUMBER, args)]
        relative = command.islower()
        kind = command.upper()
        if kind == "Z":
            if points:
                points.append(points[0])
            continue
        if kind in "HV":
            for v in values:
                axis = 0 if kind == "H" else 1
                current = current.copy()
                current[axis] = current[axis] + v if relative else v
                points.append(current.tolist())
            continue
        for x, y in zip(values[0::2], values[1::2], strict=False):
            current = current + [x, y] if relative else np.array([x, y])
            points.append(current.tolist())
    if re.search(r"[CcSsQqTtAa]", d.group(1)):
        raise FormatError(f"{path}: only straight path segments (M, L, H, V, Z) are read")
    return np.array(points, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class _Path:
    """A floor polyline (P, 2) with its cumulative arc length (P,)."""

    points: np.ndarray
    arc: np.ndarray

    @staticmethod
    def of(points: np.ndarray) -> _Path:
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return _Path(points, arc)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, s: np.ndarray) -> np.ndarray:
        """(n, 2) the points at arc lengths `s` (n,) metres (clamped to the ends)."""
        return np.stack(
            [np.interp(s, self.arc, self.points[:, 0]), np.interp(s, self.arc, self.points[:, 1])],
            axis=1,
        )


@dataclass(frozen=True)
class _State:
    """A partial walk's end: its last step, placement, last root floor point, arc length and
    error so far."""

    step: Step
    placement: Placement
    last: tuple[float, float]
    arc: float
    error: float


class _PathSearch:
    """The branch-and-bound search of `follow_path` (module doc) over one graph and path."""

    def __init__(
        self, graph: MotionGraph, path: _Path, horizon_m: float, budget: int, lookahead: int
    ) -> None:
        self.graph = graph
        self.path = path
        self.horizon_m = horizon_m
        self.budget = budget
        self.lookahead = lookahead
        self.expansions = 0
        lib = graph.library
        tr = graph.transitions
        k = graph.window
        alpha = blend_weights(k)[None, :, None]
        src = lib.root[tr.source[:, None] + np.arange(k)][..., [0, 2]]  # (M, k, 2)
        tgt = lib.root[tr.target[:, None] + np.arange(k)]
        moved = rotate_y(tgt, tr.theta[:, None])[..., [0, 2]] + tr.offset[:, None]
        self.blend_xz = alpha * src + (1.0 - alpha) * moved  # the blends' root path (exact)

    def advance(self, state: _State, step: Step) -> tuple[_State, np.ndarray]:
        """The state after `step` and its root floor points (n, 2)."""
        lib, graph = self.graph.library, self.graph
        placement = state.placement
        pieces = []
        if step.transition >= 0:
            pieces.append(placement.floor(self.blend_xz[step.transition]))
            tr = graph.transitions
            placement = placement.then(float(tr.theta[step.transition]), tr.offset[step.transition])
        a, b = int(graph.seg_start[step.segment]), int(graph.seg_stop[step.segment])
        pieces.append(placement.floor(lib.root[a:b][:, [0, 2]]))
        xz = np.concatenate(pieces)
        steps = np.linalg.norm(np.diff(np.concatenate([[state.last], xz]), axis=0), axis=1)
        arc = state.arc + np.cumsum(steps)
        error = float(np.sum((xz - self.path.at(arc)) ** 2))
        new = _State(step, placement, (float(xz[-1, 0]), float(xz[-1, 1])), float(arc[-1]),
                     state.error + error)  # fmt: skip
        return new, xz

    def moves(self, state: _State) -> list[list[_State]]:
        """The search's branches from `state`: play on in the clip (through its next
        segments, up to `lookahead` frames) and then take one of the transitions leaving
        there, or just play on that far. Each branch is the states after its steps."""
        graph = self.graph
        out: list[list[_State]] = []
        chain: list[_State] = []
        here = state
        frames = 0
        while True:
            segment = here.step.segment
            for m in range(int(graph.trans_from[segment]), int(graph.trans_from[segment + 1])):
                out.append([*chain, self.advance(here, Step(int(graph.trans_to[m]), m))[0]])
            following = int(graph.seg_next[segment])
            if following < 0 or frames >= self.lookahead:
                break
            here = self.advance(here, Step(following))[0]
            chain.append(here)
            frames += int(graph.seg_stop[following] - graph.seg_start[following])
        if chain:
            out.append(chain)
        self.expansions += len(out) + len(chain)
        return out

    def search(self, state: _State) -> list[_State]:
        """The best walk on from `state` (the states after each of its steps), by branch and
        bound (module doc)."""
        goal = min(state.arc + self.horizon_m, self.path.length)
        best: list[_State] = []
        best_error = np.inf
        self.expansions = 0

        def visit(chain: list[_State]) -> None:
            nonlocal best, best_error
            here = chain[-1] if chain else state
            if here.error >= best_error:
                return  # bound: the error only grows along a walk
            if here.arc >= goal:
                best_error, best = here.error, list(chain)
                return
            if self.expansions >= self.budget:
                return
            branches = self.moves(here)
            branches.sort(key=lambda b: b[-1].error / max(b[-1].arc - here.arc, 1e-3))
            for branch in branches:
                visit([*chain, *branch])

        visit([])
        return best


def follow_path(
    graph: MotionGraph,
    points: np.ndarray,
    horizon_m: float = 3.0,
    max_expansions: int = 3000,
    lookahead_s: float = 1.5,
    hold_feet: bool = True,
) -> SynthesizedMotion:
    """A walk whose root follows the floor path `points` (P, 2) metres (x, z) from its first
    point to its last (module doc), rendered with `render_walk`."""
    path = _Path.of(np.asarray(points, dtype=np.float64))
    if path.length <= 0:
        raise RigError("the path has no length")
    lib = graph.library
    lookahead = int(round(lookahead_s * lib.fps))
    search = _PathSearch(graph, path, horizon_m, max_expansions, lookahead)
    direction = path.points[1] - path.points[0]
    heading = float(np.arctan2(direction[0], direction[1]))
    # the first segment: each one started at the path's start facing along it, best first
    first: _State | None = None
    for segment in range(graph.segment_count):
        a = int(graph.seg_start[segment])
        turn = heading - float(lib.yaw[a])
        r = rotate_y(lib.root[a], turn)
        placement = Placement(turn, path.points[0, 0] - r[0], path.points[0, 1] - r[2])
        origin = _State(Step(segment), placement, (path.points[0, 0], path.points[0, 1]), 0.0, 0.0)
        candidate = search.advance(origin, Step(segment))[0]
        # compare by error per metre travelled along the path (a long segment is not worse)
        score = candidate.error / max(candidate.arc, 1e-3)
        if first is None or score < first.error / max(first.arc, 1e-3):
            first, start_placement = candidate, placement
    assert first is not None
    states = [first]
    while states[-1].arc < path.length:
        best = search.search(states[-1])
        if not best:  # the budget ran out before any walk got there: the cheapest branch
            branches = search.moves(states[-1])
            best = min(branches, key=lambda b: b[-1].error / max(b[-1].arc - states[-1].arc, 1e-3))
        keep = max(1, len(best) // 2) if best[-1].arc < path.length else len(best)
        states.extend(best[:keep])
    steps = [s.step for s in states]
    motion = render_walk(graph, steps, start_placement, hold_feet=hold_feet)
    # stop where the walk has gone the path's length
    xz = motion.root[:, [0, 2]]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))])
    end = int(np.searchsorted(arc, path.length)) + 1
    return SynthesizedMotion(
        motion.fps, motion.rotations[:end], motion.root[:end], motion.steps,
        motion.blend_starts[motion.blend_starts < end],
    )  # fmt: skip
