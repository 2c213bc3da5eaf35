"""Evaluating keyed animations: the pose of every joint at any times.

Each bone's keys become a curve, segment by segment, the mode of a segment being the
interpolation of the key that starts it (`rig.animate.keys`):

    step    the segment's first value until the next key
    linear  rotations: slerp (shortest path, constant angular speed); translations: lerp
    cubic   cubic Hermite per component, the glTF CUBICSPLINE curve: p(s) = h00 v_k +
            h10 dt m_k + h01 v_k+1 + h11 dt m_k+1 with s in [0, 1], dt the segment's length and
            m the tangents (value per second); rotations are normalised after the blend

Tangents are monotone (Fritsch and Carlson 1980, the weighted harmonic mean of PCHIP): at an
inner key the tangent is zero where the neighbouring slopes differ in sign (a local extremum
stays a key's value) and otherwise their harmonic mean weighted by the segment lengths, which
keeps every component within its two keys on every segment: no overshoot. The first and last
keys of a bone get a zero tangent (clamped: the curve eases in and out of the ends). The
tangents depend on the keys' times and values only (not on the modes), so glTF CUBICSPLINE
reproduces the curve exactly and a re-imported file evaluates the same.

Quaternions of a bone are put on one hemisphere key by key first (each key's sign flipped to
the side of the key before), so no segment takes the long way round.

Before its first key a bone holds the first key, after its last the last; a bone without keys
keeps the skeleton's rest rotation (and the root its rest translation).

`CompiledKeys` is built once per animation state (`compile_keys`) and then read-only;
`evaluate(times)` is batched over times.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from rig.animate.keys import INTERPOLATIONS, KeyedAnimation
from rig.skeleton import Skeleton
from rig.transforms import quat_normalize, quat_slerp

__all__ = ["BoneCurve", "CompiledKeys", "compile_keys", "monotone_tangents"]

_STEP, _LINEAR, _CUBIC = (INTERPOLATIONS.index(m) for m in ("step", "linear", "cubic"))


def monotone_tangents(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson tangents (N, k) (value per second) of keys at `times` (N,) seconds with
    `values` (N, k): zero at the ends and where the slopes on either side differ in sign,
    else the weighted harmonic mean of the two slopes (PCHIP's interior formula)."""
    n = len(times)
    out = np.zeros_like(values, dtype=np.float64)
    if n < 3:
        return out
    h = np.diff(times)[:, None]  # (N-1, 1)
    delta = np.diff(values, axis=0) / h  # (N-1, k) the slopes of the segments
    d0, d1 = delta[:-1], delta[1:]
    h0, h1 = h[:-1], h[1:]
    w0, w1 = 2.0 * h1 + h0, h1 + 2.0 * h0
    same = d0 * d1 > 0
    safe0 = np.where(same, d0, 1.0)
    safe1 = np.where(same, d1, 1.0)
    out[1:-1] = np.where(same, (w0 + w1) / (w0 / safe0 + w1 / safe1), 0.0)
    return out


def hemisphere_aligned(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4), each with the sign that puts it on the side of the one before."""
    unit = quat_normalize(rotations)
    if len(unit) < 2:
        return unit
    flips = np.sum(unit[1:] * unit[:-1], axis=-1) < 0
    signs = np.cumprod(np.concatenate([[1.0], np.where(flips, -1.0, 1.0)]))
    return unit * signs[:, None]


@dataclass(frozen=True, eq=False)
class BoneCurve:
    """One bone's keys as arrays.

    times     (N,) float64 seconds, strictly increasing (N >= 1)
    modes     (N,) int8 index into INTERPOLATIONS, the mode of the segment each key starts
    values    (N, k) float64: rotations (k = 4, hemisphere-aligned unit quaternions) or, for
              the root, rotation then translation (k = 7)
    tangents  (N, k) float64 monotone tangents, value per second
    """

    times: np.ndarray
    modes: np.ndarray
    values: np.ndarray
    tangents: np.ndarray


def bone_curve(anim: KeyedAnimation, joint: int) -> BoneCurve | None:
    """The curve of joint `joint`'s keys, None without keys."""
    track = anim.tracks[joint]
    if not track:
        return None
    times = np.array([k.time for k in track], dtype=np.float64)
    modes = np.array([INTERPOLATIONS.index(k.interpolation) for k in track], dtype=np.int8)
    rot = hemisphere_aligned(np.array([k.rotation for k in track], dtype=np.float64))
    if joint == anim.root:
        tr = np.array([k.translation for k in track], dtype=np.float64)
        values = np.concatenate([rot, tr], axis=1)
    else:
        values = rot
    for arr in (times, modes, values):
        arr.setflags(write=False)
    tangents = monotone_tangents(times, values)
    tangents.setflags(write=False)
    return BoneCurve(times, modes, values, tangents)


@dataclass(frozen=True, eq=False)
class _Packed:
    """The keys of every keyed bone in one set of arrays, for evaluating them all at once
    (B keyed bones, N keys in all; rotation then translation per key, k = 7, the translation
    columns zero except on the root).

    The key times of keyed bone b are stored shifted by b * stride (stride > every time
    span), so one sorted array holds them all and one `searchsorted` finds every bone's
    segment at every time (as `rig.animation`'s packed channels do).

    joints (B,) skeleton index of each keyed bone;  first, last, shift (B,) seconds;
    start, count (B,) int;  shifted (N,);  values, tangents (N, 7);  modes (N,) int8
    """

    joints: np.ndarray
    first: np.ndarray
    last: np.ndarray
    shift: np.ndarray
    start: np.ndarray
    count: np.ndarray
    shifted: np.ndarray
    values: np.ndarray
    tangents: np.ndarray
    modes: np.ndarray

    @staticmethod
    def build(curves: tuple[BoneCurve | None, ...]) -> _Packed | None:
        keyed = [(j, c) for j, c in enumerate(curves) if c is not None]
        if not keyed:
            return None
        joints = np.array([j for j, _ in keyed], dtype=np.int64)
        first = np.array([c.times[0] for _, c in keyed])
        last = np.array([c.times[-1] for _, c in keyed])
        stride = float(last.max() - first.min()) + 1.0
        shift = np.arange(len(keyed)) * stride
        count = np.array([len(c.times) for _, c in keyed], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)

        def seven(a: np.ndarray) -> np.ndarray:
            return a if a.shape[1] == 7 else np.pad(a, ((0, 0), (0, 7 - a.shape[1])))

        return _Packed(
            joints=joints,
            first=first,
            last=last,
            shift=shift,
            start=start,
            count=count,
            shifted=np.concatenate([c.times + d for (_, c), d in zip(keyed, shift, strict=True)]),
            values=np.concatenate([seven(c.values) for _, c in keyed]),
            tangents=np.concatenate([seven(c.tangents) for _, c in keyed]),
            modes=np.concatenate([c.modes for _, c in keyed]),
        )

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values (T, B, 7) of every keyed bone at times t (T,) seconds (module docstring):
        rotations normalised, each segment by its first key's mode, the ends held."""
        q = np.clip(t[:, None], self.first, self.last) + self.shift  # (T, B)
        hi = self.start + np.maximum(self.count - 2, 0)
        i = np.clip(np.searchsorted(self.shifted, q, side="right") - 1, self.start, hi)
        j = np.minimum(i + 1, self.start + self.count - 1)  # == i for a bone of one key
        dt = self.shifted[j] - self.shifted[i]
        s = np.clip((q - self.shifted[i]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
        v, m = self.values, self.tangents
        a, b = v[i], v[j]
        s2, s3 = s * s, s * s * s
        h00 = (2 * s3 - 3 * s2 + 1)[..., None]
        h10 = ((s3 - 2 * s2 + s) * dt)[..., None]
        h01 = (-2 * s3 + 3 * s2)[..., None]
        h11 = ((s3 - s2) * dt)[..., None]
        out = h00 * a + h10 * m[i] + h01 * b + h11 * m[j]  # cubic
        mode = self.modes[i]
        linear = mode == _LINEAR
        if np.any(linear):
            out[linear, :4] = quat_slerp(a[linear, :4], b[linear, :4], s[linear])
            out[linear, 4:] = a[linear, 4:] + (b[linear, 4:] - a[linear, 4:]) * s[linear, None]
        step = (mode == _STEP) & (s < 1.0)  # s == 1 only at or after the last key
        out[step] = a[step]
        out[..., :4] = quat_normalize(out[..., :4])
        return out


@dataclass(frozen=True, eq=False)
class CompiledKeys:
    """A `KeyedAnimation` ready to evaluate on `skeleton`: one `BoneCurve` per keyed joint,
    packed for evaluating them together. Built once per animation state (`compile_keys`),
    read-only."""

    animation: KeyedAnimation
    skeleton: Skeleton
    curves: tuple[BoneCurve | None, ...]

    @cached_property
    def _packed(self) -> _Packed | None:
        return _Packed.build(self.curves)

    def evaluate(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """The pose at `times` (T,) seconds: local rotations (T, J, 4) and the root's local
        translation (T, 3) metres, new arrays; a scalar time gives (J, 4) and (3,)."""
        scalar = np.ndim(times) == 0
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        sk = self.skeleton
        root = self.animation.root
        rotations = np.repeat(sk.rest_rotations[None], len(t), axis=0)
        translation = np.repeat(sk.rest_translations[root][None], len(t), axis=0)
        packed = self._packed
        if packed is not None:
            values = packed.sample(t)
            rotations[:, packed.joints] = values[..., :4]
            at_root = np.flatnonzero(packed.joints == root)
            if len(at_root):
                translation[:] = values[:, at_root[0], 4:7]
        if scalar:
            return rotations[0], translation[0]
        return rotations, translation


def compile_keys(
    anim: KeyedAnimation, skeleton: Skeleton, previous: CompiledKeys | None = None
) -> CompiledKeys:
    """`anim` ready to evaluate on `skeleton`, whose joint names it must have in its order.
    `previous`: the compiled state before an edit, whose curves are reused for the tracks the
    edit left as they were (edits keep an unchanged track's tuple: the same object)."""
    from rig.errors import RigError

    if tuple(skeleton.names) != anim.joint_names:
        raise RigError(
            f"animation {anim.name!r} keys the joints {list(anim.joint_names)[:4]}..., not this "
            f"skeleton's ({list(skeleton.names)[:4]}...): load it with its own character"
        )
    same = previous is not None and previous.skeleton is skeleton
    old = previous.animation if previous is not None and same else None
    curves = tuple(
        previous.curves[j]  # type: ignore[union-attr]
        if old is not None and old.root == anim.root and old.tracks[j] is track
        else bone_curve(anim, j)
        for j, track in enumerate(anim.tracks)
    )
    return CompiledKeys(anim, skeleton, curves)
