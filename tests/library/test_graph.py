"""The motion graph: pruned to one strongly connected component, and its transitions are
continuous.

The bound on continuity: at every transition's entry and exit the jump of every joint (its
distance from where constant velocity over the two frames before would put it) is at most
the largest such jump inside the library's own clips. A hard cut between the same frames
(no alignment, no blend) jumps metres, so the bound is not loose."""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components

from rig.library.features import world_positions
from rig.library.synthesis import random_walk


def _jumps(positions: np.ndarray) -> np.ndarray:
    """(T - 2,) metres: the largest joint deviation from a constant-velocity step."""
    second = positions[2:] - 2.0 * positions[1:-1] + positions[:-2]
    return np.linalg.norm(second, axis=-1).max(axis=1)


def test_the_pruned_graph_is_strongly_connected(cmu_graph):
    g = cmu_graph
    assert len(g.transitions) > 20 and g.segment_count > 20
    count, _ = connected_components(g.adjacency(), directed=True, connection="strong")
    assert count == 1
    # no dead end: every segment goes on somewhere
    assert all(g.successors(s) for s in range(g.segment_count))
    # pruning removed something (the hop and the runs do not join the walks)
    assert g.segments_total > g.segment_count


def test_transitions_are_continuous(cmu_graph):
    g = cmu_graph
    lib = g.library
    inside = np.concatenate([
        _jumps(lib.positions[c.start : c.stop]) for c in lib.clips if c.frames > 2
    ])  # fmt: skip
    bound = float(inside.max()) + 1e-6  # the walk replays the clips' own frames too
    walk = random_walk(g, 40.0, seed=7)
    assert len(walk.blend_starts) >= 10
    positions = world_positions(lib.skeleton, walk.rotations, walk.root)
    jumps = _jumps(positions)  # jumps[t] is at frame t + 2
    k = g.window
    at = np.concatenate([walk.blend_starts, walk.blend_starts + k]) - 2
    at = at[(at >= 0) & (at < len(jumps))]
    assert jumps[at].max() <= bound, (jumps[at].max(), bound)
    assert jumps.max() <= bound
    # a hard cut at the same places jumps by far more
    tr = g.transitions
    src, tgt = tr.source[:10], tr.target[:10]
    cut = np.linalg.norm(lib.positions[tgt + k] - lib.positions[src - 1], axis=-1).max(axis=1)
    assert cut.max() > 5 * bound


def test_the_walk_has_the_asked_length_and_stays_in_the_graph(cmu_graph):
    walk = random_walk(cmu_graph, 12.0, seed=1)
    assert len(walk.root) == 12 * 30 + 1
    segments = [s.segment for s in walk.steps]
    for a, b in zip(segments[:-1], segments[1:], strict=True):
        assert b in [n for n, _ in cmu_graph.successors(a)]
    # the same seed gives the same walk
    again = random_walk(cmu_graph, 12.0, seed=1)
    np.testing.assert_array_equal(again.rotations, walk.rotations)
