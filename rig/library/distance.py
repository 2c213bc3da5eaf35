"""The pose distance of Kovar, Gleicher and Pighin (2002, "Motion Graphs"), for all frame pairs.

A frame's pose is the point cloud of the skeleton's joint positions over a window of `k`
frames starting there (`window_clouds`: P = k x J points, world metres, Y up). Two clouds
are compared after the rigid 2D transform that best aligns the second onto the first: a
rotation theta about +Y (`rig.library.features.rotate_y`) and a floor translation (x0, z0):

    D(a, b) = min over theta, x0, z0 of  sum_i w_i |a_i - T(theta, x0, z0) b_i|^2

with weights w_i summing to 1 (so D is a mean squared distance, m^2; sqrt(D) is the RMS
distance in metres). The minimiser has a closed form (Kovar et al., eq. 2), with
x̄ = sum w_i x_i and so on:

    theta = atan2( sum w_i (x_i z'_i - x'_i z_i) - (x̄ z̄' - x̄' z̄),
                   sum w_i (x_i x'_i + z_i z'_i) - (x̄ x̄' + z̄ z̄') )
    x0 = x̄ - x̄' cos theta - z̄' sin theta,   z0 = z̄ + x̄' sin theta - z̄' cos theta

(`align_2d`; `cloud_distance` is the per-pair reference). For all pairs at once: with both
clouds' floor coordinates centred on their weighted means (c, c') and scaled by sqrt(w), the
numerator B and denominator A above are matrix products over the windows, the optimum of
sum w |c - R c'|^2 is |c|^2 + |c'|^2 - 2 sqrt(A^2 + B^2), and the heights add sum w (y - y')^2:

    D = S_a[:, None] + S_b[None, :] - 2 (Y_a Y_b^T) - 2 sqrt(A^2 + B^2)

(`distance_matrix`: three (W, P) x (P, W) products per block of rows; memory W^2 for the
result plus a block's temporaries).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "align_2d",
    "cloud_distance",
    "distance_matrix",
    "uniform_weights",
    "window_clouds",
    "window_starts",
]


def window_starts(clip_starts: np.ndarray, window: int) -> np.ndarray:
    """(W,) int64 global frame indices where a window of `window` frames starts and a frame
    follows it in the same clip (so a transition can land after it): frames a .. end - window - 1
    of every clip, for clip_starts (C + 1,) the clips' first frames and the total count."""
    if window < 1:
        raise ValueError(f"window must be at least 1 frame, got {window}")
    out = [
        np.arange(a, b - window, dtype=np.int64)
        for a, b in zip(clip_starts[:-1], clip_starts[1:], strict=True)
    ]
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def window_clouds(positions: np.ndarray, starts: np.ndarray, window: int) -> np.ndarray:
    """(W, window * J, 3) the point clouds of the windows at `starts` (W,) over world
    `positions` (N, J, 3) metres: frames s .. s + window - 1, frame-major."""
    index = starts[:, None] + np.arange(window)[None, :]  # (W, k)
    clouds = positions[index]  # (W, k, J, 3)
    return clouds.reshape(len(starts), -1, 3)


def uniform_weights(points: int) -> np.ndarray:
    """(P,) equal weights summing to one."""
    return np.full(points, 1.0 / points)


def align_2d(a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> tuple[float, float, float]:
    """(theta radians, x0, z0 metres) of the rigid 2D transform that moves cloud `b` (P, 3)
    best onto cloud `a` (P, 3) with `weights` (P,) summing to one: a_i ~ Ry(theta) b_i +
    (x0, 0, z0) (Kovar et al.'s closed form, see the module doc)."""
    w = weights
    x, z = a[:, 0], a[:, 2]
    xp, zp = b[:, 0], b[:, 2]
    xm, zm, xpm, zpm = w @ x, w @ z, w @ xp, w @ zp
    num = w @ (x * zp - xp * z) - (xm * zpm - xpm * zm)
    den = w @ (x * xp + z * zp) - (xm * xpm + zm * zpm)
    theta = float(np.arctan2(num, den))
    c, s = np.cos(theta), np.sin(theta)
    return theta, float(xm - xpm * c - zpm * s), float(zm + xpm * s - zpm * c)


def cloud_distance(a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> float:
    """D(a, b) m^2 for one pair of clouds (P, 3): `b` aligned onto `a` by `align_2d`, then the
    weighted squared distance. The reference `distance_matrix` is tested against."""
    theta, x0, z0 = align_2d(a, b, weights)
    c, s = np.cos(theta), np.sin(theta)
    moved = np.empty_like(b)
    moved[:, 0] = b[:, 0] * c + b[:, 2] * s + x0
    moved[:, 1] = b[:, 1]
    moved[:, 2] = -b[:, 0] * s + b[:, 2] * c + z0
    return float(weights @ np.sum((a - moved) ** 2, axis=1))


def _terms(clouds: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cloud (W, P, 3): the floor coordinates centred and scaled by sqrt(w) as (W, 2P)
    [x..., z...], the heights scaled by sqrt(w) (W, P), and S = sum w (|c|^2 + y^2) (W,)."""
    root_w = np.sqrt(weights)
    x = clouds[..., 0]
    z = clouds[..., 2]
    cx = (x - (x @ weights)[:, None]) * root_w
    cz = (z - (z @ weights)[:, None]) * root_w
    y = clouds[..., 1] * root_w
    floor = np.concatenate([cx, cz], axis=1)
    s = np.einsum("wp,wp->w", floor, floor) + np.einsum("wp,wp->w", y, y)
    return floor, y, s


def distance_matrix(
    clouds_a: np.ndarray,
    clouds_b: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    block_rows: int = 1024,
    dtype: type = np.float32,
) -> np.ndarray:
    """(Wa, Wb) D m^2 between every cloud of `clouds_a` (Wa, P, 3) and of `clouds_b` (Wb, P, 3)
    (default: `clouds_a` itself), each pair optimally aligned (see the module doc). `weights`
    (P,) sum to one (default uniform). Computed `block_rows` rows at a time in float64; the
    result is stored as `dtype` (float32 halves the W^2 memory)."""
    b = clouds_a if clouds_b is None else clouds_b
    points = clouds_a.shape[1]
    if b.shape[1] != points:
        raise ValueError(f"clouds of {points} and {b.shape[1]} points cannot be compared")
    w = uniform_weights(points) if weights is None else np.asarray(weights, np.float64)
    floor_b, y_b, s_b = _terms(b, w)
    half = floor_b.shape[1] // 2
    # [cz', -cx'] so that floor_a @ turned_b.T = sum w (cx cz' - cz cx') (the numerator B)
    turned_b = np.concatenate([floor_b[:, half:], -floor_b[:, :half]], axis=1)
    out: np.ndarray = np.empty((len(clouds_a), len(b)), dtype=dtype)
    for lo in range(0, len(clouds_a), block_rows):
        floor_a, y_a, s_a = _terms(clouds_a[lo : lo + block_rows], w)
        cos_term = floor_a @ floor_b.T  # A
        sin_term = floor_a @ turned_b.T  # B
        d = s_a[:, None] + s_b[None, :] - 2.0 * (y_a @ y_b.T)
        d -= 2.0 * np.hypot(cos_term, sin_term)
        np.maximum(d, 0.0, out=d)  # rounding leaves -1e-16 where the clouds are congruent
        out[lo : lo + len(floor_a)] = d
    return out
