"""A motion graph over a motion library (Kovar, Gleicher and Pighin 2002).

Candidate transitions are the local minima of the pose distance (`rig.library.distance`)
between windows of `window` frames, below `threshold_m` (RMS metres over the window's point
cloud), leaving out pairs of the same clip closer than `min_separation_s` (the clip's own
continuation). A transition from source frame s to target frame t blends the source's frames
s .. s+k-1 into the target's t .. t+k-1 (k = window), the target aligned onto the source by the
optimal 2D rigid transform, and then plays on from the target's frame t + k.

The graph's nodes are the clips' segments between cut points (a clip's start, every
transition's source frame, every transition's landing frame t + k); from the end of a segment
the walk goes on to the clip's next segment or takes a transition leaving there. It is pruned
to its largest strongly connected component (scipy's `connected_components(connection=
"strong")`), so any walk on it can always go on: no dead ends.

`transition_frames` builds a transition's blend: root position interpolated, every joint's
rotation slerped with Kovar's weight alpha(p) = 2 ((p + 1) / k)^3 - 3 ((p + 1) / k)^2 + 1 (from
source to target), and planted feet (`rig.library.contacts`) held where the blend would slide
them, by two-bone IK on the leg (`rig.ik.solve_two_bone`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from rig.ik.two_bone import solve_two_bone
from rig.library.contacts import foot_contacts, foot_joints
from rig.library.distance import align_2d, distance_matrix, window_clouds, window_starts
from rig.library.features import place_root, world_positions
from rig.library.index import MotionLibrary
from rig.skeleton import forward_kinematics
from rig.transforms import quat_conjugate, quat_from_matrix, quat_mul, quat_normalize, quat_slerp

__all__ = [
    "DEFAULT_THRESHOLD_M",
    "WINDOW_FRAMES",
    "MotionGraph",
    "Transitions",
    "blend_weights",
    "build_graph",
    "find_transitions",
    "library_distances",
    "transition_frames",
]

WINDOW_FRAMES = 10  # 1/3 s at 30 fps, as Kovar et al.
DEFAULT_THRESHOLD_M = 0.04  # RMS metres over the window's point cloud
MIN_SEPARATION_S = 1.0
HOLD_EASE_FRAMES = 3  # a held foot is let go (or taken) over this many frames inside a blend
MINIMUM_FILTER_FRAMES = 5  # a local minimum is the least value in its 5 x 5 neighbourhood


@dataclass(frozen=True, eq=False)
class Transitions:
    """M transitions: source (M,) and target (M,) int64 global frames where the blend starts in
    each clip; theta (M,) radians and offset (M, 2) metres (x, z): the 2D transform moving the
    target's frames onto the source's (p_source = Ry(theta) p_target + offset); distance_m (M,)
    the RMS distance of the two windows after that alignment."""

    source: np.ndarray
    target: np.ndarray
    theta: np.ndarray
    offset: np.ndarray
    distance_m: np.ndarray

    def __len__(self) -> int:
        return len(self.source)

    def subset(self, keep: np.ndarray) -> Transitions:
        return Transitions(
            self.source[keep], self.target[keep], self.theta[keep], self.offset[keep],
            self.distance_m[keep],
        )  # fmt: skip


def library_distances(library: MotionLibrary, window: int = WINDOW_FRAMES):
    """(window starts (W,) int64 global frames, D (W, W) float32 m^2) for every window of
    the library (see `rig.library.distance`)."""
    starts = window_starts(library.clip_starts, window)
    clouds = window_clouds(library.positions, starts, window)
    return starts, distance_matrix(clouds)


def find_transitions(
    library: MotionLibrary,
    starts: np.ndarray,
    distances: np.ndarray,
    threshold_m: float = DEFAULT_THRESHOLD_M,
    window: int = WINDOW_FRAMES,
    min_separation_s: float = MIN_SEPARATION_S,
) -> Transitions:
    """The transitions at the local minima of `distances` (W, W) m^2 over the windows at
    `starts` (W,) below `threshold_m` RMS metres (see the module doc), each with its
    alignment."""
    local_min = minimum_filter(distances, size=MINIMUM_FILTER_FRAMES, mode="nearest")
    ok = (distances <= local_min) & (distances <= threshold_m**2)
    rows, cols = np.nonzero(ok)
    src, tgt = starts[rows], starts[cols]
    same = library.clip_of[src] == library.clip_of[tgt]
    far = np.abs(src - tgt) >= min_separation_s * library.fps
    # a transition leaves the segment that ends at its source frame: never a clip's first
    keep = (~same | far) & (src > library.clip_starts[library.clip_of[src]])
    rows, cols, src, tgt = rows[keep], cols[keep], src[keep], tgt[keep]
    count = len(src)
    theta = np.empty(count)
    offset = np.empty((count, 2))
    steps = np.arange(window)
    for m in range(count):
        a = library.positions[src[m] + steps].reshape(-1, 3)
        b = library.positions[tgt[m] + steps].reshape(-1, 3)
        weights = np.full(len(a), 1.0 / len(a))
        theta[m], offset[m, 0], offset[m, 1] = align_2d(a, b, weights)
    order = np.lexsort((tgt, src))
    d = np.sqrt(distances[rows, cols].astype(np.float64))
    return Transitions(src[order], tgt[order], theta[order], offset[order], d[order])


def blend_weights(window: int) -> np.ndarray:
    """(k,) Kovar's alpha(p) for p = 0 .. k-1: the source's weight, 1 -> 0 smoothly."""
    x = (np.arange(window) + 1.0) / window
    return 2.0 * x**3 - 3.0 * x**2 + 1.0


@dataclass(frozen=True, eq=False)
class MotionGraph:
    """The pruned motion graph (module doc). S segments, M transitions.

    seg_start, seg_stop (S,) int64    global frames [start, stop) of each segment
    seg_next (S,) int64               the clip's next segment (-1 at a clip's end or when it
                                      is pruned)
    transitions                       the M transitions kept (both ends in the component)
    trans_from (S + 1,) int64         transitions leaving segment s's end are
                                      trans_from[s] .. trans_from[s + 1] - 1 (CSR)
    trans_to (M,) int64               the segment each transition lands on
    candidates                        transitions found before pruning
    segments_total                    segments before pruning
    """

    library: MotionLibrary
    window: int
    threshold_m: float
    seg_start: np.ndarray
    seg_stop: np.ndarray
    seg_next: np.ndarray
    transitions: Transitions
    trans_from: np.ndarray
    trans_to: np.ndarray
    candidates: int
    segments_total: int

    @property
    def segment_count(self) -> int:
        return len(self.seg_start)

    @property
    def frames(self) -> int:
        return int(np.sum(self.seg_stop - self.seg_start))

    def successors(self, segment: int) -> list[tuple[int, int]]:
        """(next segment, transition index or -1 for the clip's own continuation) pairs."""
        out = [(int(self.seg_next[segment]), -1)] if self.seg_next[segment] >= 0 else []
        for m in range(int(self.trans_from[segment]), int(self.trans_from[segment + 1])):
            out.append((int(self.trans_to[m]), m))
        return out

    def adjacency(self) -> csr_matrix:
        """(S, S) the segment graph's edges (1 where a walk can go from row to column)."""
        rows, cols = _edges(self.seg_next, self.trans_from, self.trans_to)
        s = self.segment_count
        return csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(s, s))


def _edges(seg_next, trans_from, trans_to) -> tuple[np.ndarray, np.ndarray]:
    has_next = np.flatnonzero(seg_next >= 0)
    owner = np.repeat(np.arange(len(seg_next)), np.diff(trans_from))
    rows = np.concatenate([has_next, owner])
    cols = np.concatenate([seg_next[has_next], trans_to])
    return rows.astype(np.int64), cols.astype(np.int64)


def build_graph(
    library: MotionLibrary,
    threshold_m: float = DEFAULT_THRESHOLD_M,
    window: int = WINDOW_FRAMES,
    distances: tuple[np.ndarray, np.ndarray] | None = None,
) -> MotionGraph:
    """The motion graph of `library`, pruned to its largest strongly connected component.
    `distances`: (starts, D) from `library_distances` when already computed. RigError when no
    two transitions make a cycle (raise the threshold or add clips)."""
    from rig.errors import RigError

    starts, d = distances if distances is not None else library_distances(library, window)
    found = find_transitions(library, starts, d, threshold_m, window)
    landing = found.target + window
    cuts = np.unique(np.concatenate([library.clip_starts, found.source, landing]))
    seg_start = cuts[:-1]
    seg_stop = cuts[1:]
    clip_end = library.clip_starts[np.searchsorted(library.clip_starts, seg_start, "right")]
    seg_next = np.where(seg_stop < clip_end, np.arange(len(seg_start)) + 1, -1)
    # transitions leave the segment that ends at their source frame, land on the one at t+k
    from_seg = np.searchsorted(seg_stop, found.source)
    to_seg = np.searchsorted(seg_start, landing)
    trans_from = np.searchsorted(from_seg, np.arange(len(seg_start) + 1))
    rows, cols = _edges(seg_next, trans_from, to_seg)
    s = len(seg_start)
    adjacency = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(s, s))
    _, labels = connected_components(adjacency, directed=True, connection="strong")
    sizes = np.bincount(labels)
    biggest = int(np.argmax(sizes))
    alive = labels == biggest
    if sizes[biggest] < 2 and not np.any((rows == cols) & alive[rows]):
        raise RigError(
            f"{library.path}: the motion graph has no cycle at threshold {threshold_m:g} m "
            f"({len(found)} transitions found); raise --threshold or add clips"
        )
    new_index = np.cumsum(alive) - 1
    keep_t = alive[from_seg] & alive[to_seg]
    kept = found.subset(keep_t)
    next_alive = np.where((seg_next >= 0) & alive[np.maximum(seg_next, 0)], seg_next, -1)
    seg_next_new = np.where(next_alive >= 0, new_index[np.maximum(next_alive, 0)], -1)[alive]
    from_new = new_index[from_seg[keep_t]]
    return MotionGraph(
        library=library, window=window, threshold_m=threshold_m,
        seg_start=seg_start[alive], seg_stop=seg_stop[alive], seg_next=seg_next_new,
        transitions=kept,
        trans_from=np.searchsorted(from_new, np.arange(int(alive.sum()) + 1)),
        trans_to=new_index[to_seg[keep_t]], candidates=len(found), segments_total=s,
    )  # fmt: skip


def transition_frames(
    graph: MotionGraph, index: int, hold_feet: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """The blend of transition `index` in the source clip's coordinates: local rotations
    (k, J, 4) and root translations (k, 3) metres (module doc). hold_feet: keep planted
    ankles from sliding by two-bone IK."""
    lib = graph.library
    tr = graph.transitions
    k = graph.window
    src = int(tr.source[index]) + np.arange(k)
    tgt = int(tr.target[index]) + np.arange(k)
    theta, offset = float(tr.theta[index]), tr.offset[index]
    alpha = blend_weights(k)
    tgt_rot = lib.rotations[tgt].copy()
    tgt_rot[:, 0], tgt_root = place_root(tgt_rot[:, 0], lib.root[tgt], theta, offset)
    rotations = quat_slerp(lib.rotations[src], tgt_rot, (1.0 - alpha)[:, None])
    root = alpha[:, None] * lib.root[src] + (1.0 - alpha)[:, None] * tgt_root
    rotations = quat_normalize(rotations)
    if hold_feet:
        _hold_feet(graph, index, rotations, root, theta, offset)
    return rotations, root


def _hold_feet(
    graph: MotionGraph,
    index: int,
    rotations: np.ndarray,
    root: np.ndarray,
    theta: float,
    offset: np.ndarray,
) -> None:
    """Hold each ankle planted in the source or target where the blend would slide it: at its
    blended position at the start of the contact (or at its end when the contact runs to the
    blend's end, so the motion after the blend goes on from there), eased in and out over
    HOLD_EASE_FRAMES where the contact starts or ends inside the blend. In place."""
    lib = graph.library
    sk = lib.skeleton
    tr = graph.transitions
    k = graph.window
    ankles, _ = foot_joints(sk)
    if not len(ankles):
        return
    src = int(tr.source[index]) + np.arange(k)
    tgt = int(tr.target[index]) + np.arange(k)
    planted = foot_contacts(sk, lib.positions[src], ankles, lib.fps) | foot_contacts(
        sk, lib.positions[tgt], ankles, lib.fps
    )
    world = world_positions(sk, rotations, root)
    for f, ankle in enumerate(ankles):
        shin = int(sk.parents[ankle])
        thigh = int(sk.parents[shin])
        if shin < 0 or thigh < 0:
            continue
        for a, b in _runs(planted[:, f]):
            if a == 0 and b == k:
                continue  # planted through the whole blend: both ends are fixed by the clips
            hold = world[b - 1, ankle] if b == k else world[a, ankle]
            frames = np.arange(a, b)
            # ease the hold in and out at a run's ends inside the blend (no pop there)
            ease = np.ones(len(frames))
            ramp = blend_weights(HOLD_EASE_FRAMES + 1)[:-1]  # 1 -> near 0
            n = min(HOLD_EASE_FRAMES, len(frames))
            if b < k:
                ease[-n:] = np.minimum(ease[-n:], ramp[-n:])
            if a > 0:
                ease[:n] = np.minimum(ease[:n], ramp[::-1][:n])
            blended = world[frames, ankle]
            targets = blended + ease[:, None] * (hold - blended)
            _leg_ik(sk, rotations, root, frames, thigh, shin, ankle, targets)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in `mask` (k,)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _leg_ik(sk, rotations, root, frames, thigh, shin, ankle, target) -> None:
    """Two-bone IK of thigh -> shin -> ankle onto `target` (F, 3) at `frames` (F,), keeping the
    ankle's world rotation (in place on rotations (k, J, 4))."""
    t = np.repeat(sk.rest_translations[None], len(frames), axis=0)
    t[:, 0] = root[frames]
    world = forward_kinematics(sk, rotations[frames], t)
    pos = world[..., :3, 3]
    m = world[..., :3, :3]
    wq = quat_from_matrix(m / np.linalg.norm(m, axis=-2, keepdims=True))
    sol = solve_two_bone(pos[:, thigh], pos[:, shin], pos[:, ankle], target)
    hip_q = wq[:, int(sk.parents[thigh])]
    new_thigh = quat_mul(sol.root_delta, wq[:, thigh])
    new_shin = quat_mul(sol.mid_delta, wq[:, shin])  # (as rig.ik.solve_two_bone_chain)
    rotations[frames, thigh] = quat_normalize(quat_mul(quat_conjugate(hip_q), new_thigh))
    rotations[frames, shin] = quat_normalize(quat_mul(quat_conjugate(new_thigh), new_shin))
    rotations[frames, ankle] = quat_normalize(quat_mul(quat_conjugate(new_shin), wq[:, ankle]))
