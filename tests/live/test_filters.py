"""One Euro filter: jitter, lag, wrap-around, variable dt, reset, switching."""

from __future__ import annotations

import numpy as np
import pytest

from rig.filters import OneEuroFilter, smoothing_factor, wrap_angle


def run(f: OneEuroFilter, xs: np.ndarray, ts: np.ndarray) -> np.ndarray:
    return np.array([f.step(x, t).copy() for x, t in zip(xs, ts, strict=True)])


@pytest.mark.parametrize("rate_hz", [60.0, 1000.0])
def test_reduces_jitter_on_a_noisy_constant(rate_hz):
    rng = np.random.default_rng(1)
    n, c = 2000, 8
    ts = np.arange(n) / rate_hz
    truth = np.linspace(-2.0, 2.0, c)
    noise = rng.normal(0.0, 0.002, (n, c))  # ~5 counts of a 14-bit encoder
    out = run(OneEuroFilter(c), truth + noise, ts)
    settled = out[n // 4 :] - truth
    assert np.all(settled.std(axis=0) < 0.35 * noise.std(axis=0))
    assert np.all(np.abs(settled.mean(axis=0)) < 5e-4)


@pytest.mark.parametrize("rate_hz", [60.0, 1000.0])
def test_lag_on_a_ramp_is_bounded(rate_hz):
    speed = 1.0  # rad/s
    ts = np.arange(int(3 * rate_hz)) / rate_hz
    xs = (speed * ts - 1.5)[:, None]
    out = run(OneEuroFilter(1), xs, ts)
    lag = xs[len(ts) // 2 :, 0] - out[len(ts) // 2 :, 0]
    assert np.all(lag > 0)  # behind, never ahead, on a ramp
    assert lag.max() < 0.12  # radians at 1 rad/s (about 0.1 s)
    # no filter: no lag at all
    f = OneEuroFilter(1, enabled=False)
    assert np.allclose(run(f, xs, ts), xs)


def test_wrap_around_is_safe():
    """A joint turning through +-pi is filtered along the short way round."""
    ts = np.arange(600) / 60.0
    truth = wrap_angle(np.pi - 0.5 + 0.5 * ts)  # crosses pi at t = 1 s
    out = run(OneEuroFilter(1), truth[:, None], ts)[:, 0]
    err = np.abs(wrap_angle(out - truth))
    assert err.max() < 0.1
    assert np.all(out >= -np.pi) and np.all(out < np.pi)
    # jitter right at the seam does not average to 0 (the far side of the circle)
    rng = np.random.default_rng(2)
    seam = wrap_angle(np.pi + rng.normal(0, 0.01, 500))
    out = run(OneEuroFilter(1), seam[:, None], np.arange(500) / 1000.0)[:, 0]
    assert np.all(np.abs(wrap_angle(out - np.pi)) < 0.03)


def test_variable_dt_and_repeated_timestamps():
    rng = np.random.default_rng(4)
    dts = rng.uniform(0.001, 0.05, 400)
    ts = np.cumsum(dts)
    xs = np.full((400, 2), 0.7)
    xs[0] = 0.0
    out = run(OneEuroFilter(2), xs, ts)
    assert np.allclose(out[-1], 0.7, atol=1e-3)
    f = OneEuroFilter(1)
    a = f.step(np.array([0.0]), 1.0).copy()
    b = f.step(np.array([1.0]), 1.0).copy()  # same time: nothing new
    assert np.allclose(a, b)


def test_reset_passes_the_next_reading_through():
    f = OneEuroFilter(3)
    for i in range(50):
        f.step(np.full(3, 0.2), i / 60.0)
    f.reset()
    assert np.allclose(f.step(np.array([1.0, -1.0, 3.0]), 10.0), [1.0, -1.0, 3.0])


def test_switching_keeps_tracking():
    f = OneEuroFilter(1)
    f.step(np.array([0.0]), 0.0)
    f.enabled = False
    for i in range(1, 200):
        raw = f.step(np.array([1.0]), i / 60.0)
    assert raw[0] == 1.0
    f.enabled = True
    assert abs(f.step(np.array([1.0]), 200 / 60.0)[0] - 1.0) < 0.01


def test_smoothing_factor_and_bad_parameters():
    assert np.isclose(smoothing_factor(1.0, 1 / (2 * np.pi)), 0.5)
    with pytest.raises(ValueError):
        OneEuroFilter(2, min_cutoff=0.0)
    with pytest.raises(ValueError, match="expected"):
        OneEuroFilter(2).step(np.zeros(3), 0.0)
