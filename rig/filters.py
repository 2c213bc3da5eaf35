"""One Euro filtering of joint angles (Casiez, Roussel and Vogel, CHI 2012), vectorized.

The One Euro filter is a first-order low-pass whose cutoff rises with the signal's speed:

    alpha(dt, fc) = r / (1 + r),  r = 2 pi fc dt
    dx_hat  += alpha(dt, d_cutoff) * ((x - x_hat) / dt - dx_hat)    (smoothed speed)
    cutoff   = min_cutoff + beta * |dx_hat|
    x_hat   += alpha(dt, cutoff) * (x - x_hat)

so a puppet held still is smoothed hard (jitter of the encoders disappears) and a puppet moved
quickly follows with little lag. One filter instance covers every channel of a topology: its
state is three (C,) arrays, and a step is a handful of numpy operations over them.

A step is one compiled loop over the channels (`_step_rows`, rig.compiled: it runs on the
driver's reader thread for every sample, and releases the GIL) when rig.compiled.ENABLED; the
numpy step (`_step_numpy`) is the fallback and the reference it is tested against.

Angles wrap at +-pi; the filter runs in unwrapped space (each new reading is placed within pi
of the previous one), so a joint crossing the seam is not dragged the long way round. Outputs
are wrapped back to [-pi, pi).

Defaults (angles in radians, seconds): `min_cutoff = 1.0 Hz`, `beta = 1.5 s/rad`,
`d_cutoff = 1.0 Hz`, tuned on 14-bit encoder noise (sigma 2 mrad, about 5 counts):

    update rate   jitter left (std)   lag at 0.2 rad/s   at 1 rad/s   at 4 rad/s
    60 Hz         16 %                0.013 rad          0.030 rad    0.054 rad
    1 kHz          6 %                0.004 rad          0.010 rad    0.018 rad

Lower `min_cutoff` (0.5 Hz) for steadier holds (60 Hz: 10 % jitter), raise `beta` (3.0) for
less lag when moving fast (60 Hz: 0.033 rad at 4 rad/s) at the cost of a little more jitter.
"""

from __future__ import annotations

import math

import numpy as np

from rig import compiled

TWO_PI = 2.0 * math.pi

DEFAULT_MIN_CUTOFF_HZ = 1.0
DEFAULT_BETA = 1.5
DEFAULT_D_CUTOFF_HZ = 1.0


def wrap_angle(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Angles (...,) radians wrapped to [-pi, pi)."""
    out = np.add(x, math.pi, out=out)
    np.mod(out, TWO_PI, out=out)
    out -= math.pi
    return out


def smoothing_factor(dt: np.ndarray | float, cutoff_hz: np.ndarray | float) -> np.ndarray:
    """The exponential smoothing factor alpha (...,) of a first-order low-pass with cutoff
    `cutoff_hz` sampled after `dt` seconds."""
    r = TWO_PI * np.asarray(cutoff_hz) * dt
    return r / (1.0 + r)


class OneEuroFilter:
    """Per-channel One Euro filter over (C,) angle vectors.

    `min_cutoff`, `beta` and `d_cutoff` are scalars or (C,) arrays. Call `step(x, t_s)` with the
    readings (C,) radians and their time in seconds (any monotonic clock; dt may vary). The
    first step after construction or `reset` passes the reading through. A step with a time not
    after the previous one returns the previous output unchanged (the same sample seen twice).
    `enabled = False` makes `step` return the raw readings while the state keeps tracking, so
    switching the filter back on does not jump.
    """

    def __init__(
        self,
        channels: int,
        min_cutoff: float | np.ndarray = DEFAULT_MIN_CUTOFF_HZ,
        beta: float | np.ndarray = DEFAULT_BETA,
        d_cutoff: float | np.ndarray = DEFAULT_D_CUTOFF_HZ,
        wrap: bool = True,
        enabled: bool = True,
    ) -> None:
        self.min_cutoff = np.broadcast_to(np.asarray(min_cutoff, dtype=np.float64), (channels,))
        self.beta = np.broadcast_to(np.asarray(beta, dtype=np.float64), (channels,))
        self.d_cutoff = np.broadcast_to(np.asarray(d_cutoff, dtype=np.float64), (channels,))
        if np.any(self.min_cutoff <= 0) or np.any(self.d_cutoff <= 0) or np.any(self.beta < 0):
            raise ValueError("OneEuroFilter: cutoffs must be > 0 and beta >= 0")
        self.wrap = wrap
        self.enabled = enabled
        self.channels = channels
        self._raw = np.zeros(channels)  # last reading, unwrapped
        self._x_hat = np.zeros(channels)  # filtered value, unwrapped
        self._dx_hat = np.zeros(channels)  # filtered speed, rad/s
        self._tmp = np.zeros(channels)
        self._alpha = np.zeros(channels)
        self._out = np.zeros(channels)
        self._t_prev = 0.0
        self._started = False
        if compiled.ENABLED:
            # load the compiled step now (a filter is made per topology, off the reader's
            # per-sample path), so the first sample does not compile
            _step_rows(
                self._raw.copy(), self._raw.copy(), self._raw.copy(), self._raw.copy(),
                self.min_cutoff, self.beta, self.d_cutoff, 0.001, bool(self.wrap),
                self._raw.copy(), bool(self.enabled),
            )  # fmt: skip

    @property
    def started(self) -> bool:
        return self._started

    def reset(self) -> None:
        """Forget the history (a new topology, a reconnect): the next step passes through."""
        self._started = False

    def step(self, x: np.ndarray, t_s: float) -> np.ndarray:
        """Filter readings `x` (C,) radians taken at `t_s` seconds -> filtered (C,) radians.

        Returns an internal buffer (overwritten by the next step); copy it to keep it."""
        if x.shape != (self.channels,):
            raise ValueError(f"OneEuroFilter: expected ({self.channels},) readings, got {x.shape}")
        if not self._started:
            self._raw[:] = x
            self._x_hat[:] = x
            self._dx_hat[:] = 0.0
            self._t_prev = t_s
            self._started = True
            return self._output(x)
        dt = t_s - self._t_prev
        if dt <= 0.0:
            return self._output(x)
        self._t_prev = t_s
        if compiled.ENABLED:
            _step_rows(
                x, self._raw, self._x_hat, self._dx_hat,
                self.min_cutoff, self.beta, self.d_cutoff, dt, bool(self.wrap),
                self._out, bool(self.enabled),
            )  # fmt: skip
            return self._out
        self._step_numpy(x, dt)
        return self._output(x)

    def _step_numpy(self, x: np.ndarray, dt: float) -> None:
        """One filter step in numpy after dt > 0 seconds: the fallback, and the reference the
        compiled `_step_rows` is tested against (the state arrays are updated in place)."""
        tmp = self._tmp
        if self.wrap:
            # place the reading within pi of the previous one (unwrapped space)
            np.subtract(x, self._raw, out=tmp)
            wrap_angle(tmp, out=tmp)
            self._raw += tmp
        else:
            self._raw[:] = x
        # smoothed speed
        np.subtract(self._raw, self._x_hat, out=tmp)
        tmp /= dt
        a = self._alpha
        np.multiply(self.d_cutoff, TWO_PI * dt, out=a)
        a /= 1.0 + a
        tmp -= self._dx_hat
        tmp *= a
        self._dx_hat += tmp
        # speed-dependent cutoff, then the value
        np.abs(self._dx_hat, out=a)
        a *= self.beta
        a += self.min_cutoff
        a *= TWO_PI * dt
        a /= 1.0 + a
        np.subtract(self._raw, self._x_hat, out=tmp)
        tmp *= a
        self._x_hat += tmp
        if self.wrap:
            # keep the unwrapped state near zero so it cannot lose precision over many turns
            np.multiply(self._raw, 1.0 / TWO_PI, out=tmp)
            np.round(tmp, out=tmp)
            tmp *= TWO_PI
            self._raw -= tmp
            self._x_hat -= tmp

    def _output(self, x: np.ndarray) -> np.ndarray:
        if not self.enabled:
            self._out[:] = x
        elif self.wrap:
            wrap_angle(self._x_hat, out=self._out)
        else:
            self._out[:] = self._x_hat
        return self._out

    @property
    def value(self) -> np.ndarray:
        """The current filtered value (C,) (wrapped when `wrap`), whatever `enabled` says."""
        return wrap_angle(self._x_hat) if self.wrap else self._x_hat.copy()

    @property
    def speed(self) -> np.ndarray:
        """The filtered speed estimate (C,) rad/s."""
        return self._dx_hat.copy()


@compiled.jit
def _step_rows(
    x: np.ndarray,
    raw: np.ndarray,
    x_hat: np.ndarray,
    dx_hat: np.ndarray,
    min_cutoff: np.ndarray,
    beta: np.ndarray,
    d_cutoff: np.ndarray,
    dt: float,
    wrap: bool,
    out: np.ndarray,
    enabled: bool,
) -> None:
    """Compiled One Euro step (the steps of `OneEuroFilter._step_numpy` then `_output`,
    channel by channel): readings x (C,) radians after dt > 0 seconds update the filter's
    state in place: raw (C,) the last reading and x_hat (C,) the value (unwrapped, radians),
    dx_hat (C,) the speed (rad/s); min_cutoff (C,) Hz, beta (C,) s/rad, d_cutoff (C,) Hz
    (any strides). out (C,): the output (x_hat wrapped to [-pi, pi) when wrap; x itself when
    not enabled)."""
    for i in range(x.shape[0]):
        if wrap:  # place the reading within pi of the previous one (unwrapped space)
            r = raw[i] + ((x[i] - raw[i] + np.pi) % TWO_PI - np.pi)
        else:
            r = x[i]
        a = d_cutoff[i] * (TWO_PI * dt)
        a /= 1.0 + a
        dx = dx_hat[i] + ((r - x_hat[i]) / dt - dx_hat[i]) * a
        a = (np.abs(dx) * beta[i] + min_cutoff[i]) * (TWO_PI * dt)
        a /= 1.0 + a
        xh = x_hat[i] + (r - x_hat[i]) * a
        if wrap:  # keep the unwrapped state near zero (precision over many turns)
            turns = np.rint(r * (1.0 / TWO_PI)) * TWO_PI
            r -= turns
            xh -= turns
        raw[i], x_hat[i], dx_hat[i] = r, xh, dx
        if not enabled:
            out[i] = x[i]
        elif wrap:  # as wrap_angle
            out[i] = (xh + np.pi) % TWO_PI - np.pi
        else:
            out[i] = xh
