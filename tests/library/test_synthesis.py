"""Path following (branch and bound over the graph) and reading paths.

The sample library's walks turn little (at most about 20 degrees over a clip), so the paths
here are ones it can follow: a straight line in a direction none of its clips walks, and a
gentle curve. Tolerance: the root stays within 0.6 m of the path and ends within 1 m of its
end."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import FormatError
from rig.library.synthesis import follow_path, read_path

TOLERANCE_M = 0.6


def _deviation(points: np.ndarray, xz: np.ndarray) -> float:
    a, b = points[:-1], points[1:]
    d = b - a
    t = np.clip(np.einsum("tpk,pk->tp", xz[:, None] - a[None], d) / (d * d).sum(1), 0, 1)
    nearest = a[None] + t[..., None] * d[None]
    return float(np.linalg.norm(xz[:, None] - nearest, axis=-1).min(axis=1).max())


@pytest.mark.parametrize(
    "points",
    [
        np.array([[1.0, 2.0], [6.0, -3.0]]),  # a 7 m diagonal
        np.array([[0.0, 0.0], *[(0.05 * y * y / 8.0, y) for y in np.linspace(1.0, 8.0, 8)]]),
    ],
    ids=["diagonal", "curve"],
)
def test_path_following_stays_near_the_path(cmu_graph, points):
    walk = follow_path(cmu_graph, points, max_expansions=800)
    xz = walk.root[:, [0, 2]]
    assert _deviation(points, xz) < TOLERANCE_M
    assert np.linalg.norm(xz[-1] - points[-1]) < 1.0
    assert np.linalg.norm(xz[0] - points[0]) < 0.05


def test_paths_from_csv_and_svg(tmp_path):
    csv = tmp_path / "p.csv"
    csv.write_text("x,z\n0,0\n1.5,2\n\n3,2\n")
    np.testing.assert_allclose(read_path(csv), [[0, 0], [1.5, 2], [3, 2]])
    svg = tmp_path / "p.svg"
    svg.write_text('<svg><path d="M 0 0 L 100 0 l 0 200 H 300"/></svg>')
    np.testing.assert_allclose(read_path(svg), [[0, 0], [1, 0], [1, 2], [3, 2]])
    poly = tmp_path / "q.svg"
    poly.write_text('<svg><polyline points="0,0 50,50 100,0"/></svg>')
    np.testing.assert_allclose(read_path(poly, svg_scale=0.1), [[0, 0], [5, 5], [10, 0]])
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0\nnorth,2\n")
    with pytest.raises(FormatError, match="bad.csv:2"):
        read_path(bad)
    one = tmp_path / "one.csv"
    one.write_text("1,1\n")
    with pytest.raises(FormatError, match="at least two"):
        read_path(one)
