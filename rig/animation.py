"""Keyframed animation: channels per joint and path, sampled into local pose arrays.

A `Channel` animates one path of one joint (glTF's model):

    times    (N,) float64 seconds, strictly increasing
    values   (N, k) float64 for STEP and LINEAR, (N, 3, k) for CUBICSPLINE
             (in-tangent, value, out-tangent per keyframe, as glTF stores them);
             k = 3 for translation (metres) and scale, 4 for rotation (x, y, z, w)

Sampling gives the local pose of a skeleton (shapes as in `rig.skeleton`):

    translations (J, 3), rotations (J, 4), scales (J, 3)        for one time
    translations (T, J, 3), rotations (T, J, 4), scales (T, J, 3)   for T times

Morph target (blend shape) weights are animated by `MorphChannel`s, glTF's `weights` path:
one channel drives M named targets, values (N, M), or (N, 3, M) for CUBICSPLINE (in-tangent,
value and out-tangent of every target per key, as glTF stores them), sampled into (T, M)
weights by `Animation.sample_morph_weights`; a target without a channel keeps its mesh's
default weight.

Joints without a channel keep their rest values. Outside a channel's time range the first
or last key holds (clamping). LINEAR rotations take the shortest-path slerp; CUBICSPLINE
rotations are normalised after the Hermite blend (glTF 2.0 spec, appendix C).
An `Animation` is built once and then read-only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from rig.errors import RigError
from rig.skeleton import Skeleton
from rig.transforms import quat_normalize, quat_slerp

PATHS = ("translation", "rotation", "scale")
INTERPOLATIONS = ("STEP", "LINEAR", "CUBICSPLINE")
_WIDTH = {"translation": 3, "rotation": 4, "scale": 3}


def hemisphere_signs(
    unit: np.ndarray, before: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """Signs (T, J) of +-1.0 that put each of the unit quaternions `unit` (T, J, 4) on the
    hemisphere of the joint's one in the frame before, so LINEAR playback never flips the long
    way. `before`: the frame before the first, as (its unit quaternions (J, 4), their signs
    (J,)), for frames taken in blocks (the same signs as one call over all of them); None:
    the first frame keeps its sign."""
    if before is None:
        flip = np.sum(unit[1:] * unit[:-1], axis=-1) < 0
        start = np.ones((1, unit.shape[1]))  # the first frame's own sign
    else:
        unit_before, sign_before = before
        flip = np.sum(unit * np.concatenate([unit_before[None], unit[:-1]]), axis=-1) < 0
        start = np.asarray(sign_before, dtype=np.float64)[None]  # the frame before's, dropped
    # a product of signs is exact, so blocks multiply out to the signs of one whole call
    signs = np.cumprod(np.concatenate([start, np.where(flip, -1.0, 1.0)]), axis=0)
    return signs if before is None else signs[1:]


def _checked_keys(
    label: str, times: np.ndarray, values: np.ndarray, width: int, interpolation: str
) -> tuple[np.ndarray, np.ndarray]:
    """(times (N,), values (N, width) or (N, 3, width) for CUBICSPLINE) as read-only float64,
    checked: at least one key, finite, strictly increasing times (RigError naming `label`)."""
    if interpolation not in INTERPOLATIONS:
        raise RigError(
            f"animation channel {label}: interpolation {interpolation!r} is not one of "
            f"{INTERPOLATIONS}"
        )
    times = np.array(times, dtype=np.float64).reshape(-1)
    values = np.array(values, dtype=np.float64)
    n = len(times)
    want = (n, 3, width) if interpolation == "CUBICSPLINE" else (n, width)
    if values.shape != want:
        raise RigError(
            f"animation channel {label}: values have shape {values.shape}, expected {want} "
            f"for {n} keys"
        )
    if n == 0:
        raise RigError(f"animation channel {label}: no keyframes")
    if not np.all(np.isfinite(times)) or not np.all(np.isfinite(values)):
        raise RigError(f"animation channel {label}: non-finite keys")
    if n > 1 and not np.all(np.diff(times) > 0):
        raise RigError(f"animation channel {label}: key times must strictly increase")
    times.setflags(write=False)
    values.setflags(write=False)
    return times, values


@dataclass(frozen=True, eq=False)
class Channel:
    """One animated path of one joint.

    joint          the joint's name (str) or index (int) in the skeleton it is sampled on
    path           "translation" | "rotation" | "scale"
    times          (N,) float64 seconds, strictly increasing (N >= 1)
    values         (N, k) float64, or (N, 3, k) for CUBICSPLINE (in-tangent, value, out-tangent)
    interpolation  "STEP" | "LINEAR" | "CUBICSPLINE"
    """

    joint: str | int
    path: str
    times: np.ndarray
    values: np.ndarray
    interpolation: str = "LINEAR"

    def __post_init__(self) -> None:
        if self.path not in PATHS:
            raise RigError(f"animation channel: path {self.path!r} is not one of {PATHS}")
        times, values = _checked_keys(
            f"{self.joint!r}/{self.path}",
            self.times,
            self.values,
            _WIDTH[self.path],
            self.interpolation,
        )
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    @property
    def start(self) -> float:
        return float(self.times[0])

    @property
    def end(self) -> float:
        return float(self.times[-1])

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        """The channel's value at times `t` (T,) -> (T, k); a scalar `t` gives (k,)."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = _sample_channel(self, tt)
        return out[0] if scalar else out


@dataclass(frozen=True, eq=False)
class _Packed:
    """Channels of one path and interpolation packed for sampling all of them at once.

    The key times of channel c are stored shifted by c * stride (stride > the time span of
    every channel), so one sorted array holds them all and one `searchsorted` finds every
    channel's segment for every time.

    joints  (C,) channel joints;  first, last (C,) key time range;  start, count (C,) int
    shifted (N,) all key times, shifted;  values (N, k) or (N, 3, k)
    """

    path: str
    interpolation: str
    joints: tuple
    first: np.ndarray
    last: np.ndarray
    shift: np.ndarray
    start: np.ndarray
    count: np.ndarray
    shifted: np.ndarray
    values: np.ndarray

    @staticmethod
    def build(channels: Sequence[Channel | MorphChannel]) -> _Packed:
        first = np.array([ch.start for ch in channels])
        last = np.array([ch.end for ch in channels])
        stride = float(last.max() - first.min()) + 1.0
        shift = np.arange(len(channels)) * stride
        count = np.array([len(ch.times) for ch in channels], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
        return _Packed(
            path=channels[0].path,
            interpolation=channels[0].interpolation,
            joints=tuple(ch.joint for ch in channels),
            first=first,
            last=last,
            shift=shift,
            start=start,
            count=count,
            shifted=np.concatenate([ch.times + d for ch, d in zip(channels, shift, strict=True)]),
            values=np.concatenate([ch.values for ch in channels]),
        )

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values of every channel at times t (T,) -> (T, C, k)."""
        q = np.clip(t[:, None], self.first, self.last) + self.shift  # (T, C)
        hi = self.start + np.maximum(self.count - 2, 0)
        i = np.clip(np.searchsorted(self.shifted, q, side="right") - 1, self.start, hi)
        j = np.minimum(i + 1, self.start + self.count - 1)  # == i for a single key
        dt = self.shifted[j] - self.shifted[i]
        s = np.clip((q - self.shifted[i]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
        v = self.values
        if self.interpolation == "STEP":
            # at or after the last key the last value holds; s == 1 only happens there
            return v[np.where(s >= 1.0, j, i)]
        if self.interpolation == "LINEAR":
            if self.path == "rotation":
                return quat_slerp(quat_normalize(v[i]), quat_normalize(v[j]), s)  # shortest
            return v[i] + (v[j] - v[i]) * s[..., None]
        # CUBICSPLINE: Hermite with tangents scaled by the segment length (glTF spec, appendix C)
        s2, s3 = s * s, s * s * s
        h00 = (2 * s3 - 3 * s2 + 1)[..., None]
        h10 = ((s3 - 2 * s2 + s) * dt)[..., None]
        h01 = (-2 * s3 + 3 * s2)[..., None]
        h11 = ((s3 - s2) * dt)[..., None]
        out = (
            h00 * v[i, 1]
            + h10 * v[i, 2]  # out-tangent of key i
            + h01 * v[j, 1]
            + h11 * v[j, 0]  # in-tangent of key i + 1
        )
        return quat_normalize(out) if self.path == "rotation" else out


def _sample_channel(ch: Channel | MorphChannel, t: np.ndarray) -> np.ndarray:
    return _Packed.build([ch]).sample(t)[:, 0]


@dataclass(frozen=True, eq=False)
class MorphChannel:
    """Weights of morph targets over time (glTF's `weights` path), the targets by name.

    targets        (M,) the names of the morph targets the value columns drive (M >= 1)
    times          (N,) float64 seconds, strictly increasing (N >= 1)
    values         (N, M) float64 weights, or (N, 3, M) for CUBICSPLINE (in-tangent, value,
                   out-tangent of every target)
    interpolation  "STEP" | "LINEAR" | "CUBICSPLINE"
    """

    targets: tuple[str, ...]
    times: np.ndarray
    values: np.ndarray
    interpolation: str = "LINEAR"

    path = "weights"  # what _Packed groups by (a class constant, not a field)

    def __post_init__(self) -> None:
        targets = tuple(str(t) for t in self.targets)
        if not targets or len(set(targets)) != len(targets):
            raise RigError(f"morph weights channel: targets {targets} must be unique and non-empty")
        object.__setattr__(self, "targets", targets)
        times, values = _checked_keys(
            f"weights of {', '.join(targets)}",
            self.times,
            self.values,
            len(targets),
            self.interpolation,
        )
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    @property
    def joint(self) -> str:
        """What _Packed keys a channel by: the first target's name."""
        return self.targets[0]

    @property
    def start(self) -> float:
        return float(self.times[0])

    @property
    def end(self) -> float:
        return float(self.times[-1])

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        """The weights at times `t` (T,) -> (T, M); a scalar `t` gives (M,)."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = _sample_channel(self, tt)
        return out[0] if scalar else out


@dataclass(frozen=True, eq=False)
class Animation:
    """A named clip: channels (any number per joint, one per joint and path) and a duration.

    duration  seconds; the last key time of any channel unless given
    """

    name: str
    channels: tuple[Channel, ...]
    duration: float = field(default=-1.0)
    morph_channels: tuple[MorphChannel, ...] = ()

    def __post_init__(self) -> None:
        channels = tuple(self.channels)
        morph_channels = tuple(self.morph_channels)
        driven = [t for ch in morph_channels for t in ch.targets]
        if len(set(driven)) != len(driven):
            twice = sorted({t for t in driven if driven.count(t) > 1})
            raise RigError(f"animation {self.name!r}: two channels drive morph targets {twice}")
        object.__setattr__(self, "morph_channels", morph_channels)
        seen: set[tuple[str | int, str]] = set()
        for ch in channels:
            key = (ch.joint, ch.path)
            if key in seen:
                raise RigError(
                    f"animation {self.name!r}: two channels animate {ch.joint!r}/{ch.path}"
                )
            seen.add(key)
        object.__setattr__(self, "channels", channels)
        if self.duration is None or self.duration < 0:
            ends = [ch.end for ch in channels] + [ch.end for ch in morph_channels]
            end = max(ends, default=0.0)
            object.__setattr__(self, "duration", float(end))

    @property
    def start(self) -> float:
        """The earliest key time (glTF clips may start after 0)."""
        starts = [ch.start for ch in self.channels] + [ch.start for ch in self.morph_channels]
        return min(starts, default=0.0)

    def morph_targets(self) -> list[str]:
        """The morph targets this clip's weights channels drive, in channel order."""
        return [t for ch in self.morph_channels for t in ch.targets]

    def sample_morph_weights(
        self,
        targets: Sequence[str],
        defaults: np.ndarray | Sequence[float],
        times: np.ndarray | Sequence[float] | float,
    ) -> np.ndarray:
        """Weights (T, M) float64 of the morph targets named `targets` (M,) at `times` (T,)
        (a scalar time gives (M,)): each target's weights channel where this clip has one,
        its `defaults` (M,) entry (the mesh's default weight) where it has none."""
        scalar = np.ndim(times) == 0
        tt = np.atleast_1d(np.asarray(times, dtype=np.float64)).reshape(-1)
        base = np.asarray(defaults, dtype=np.float64).reshape(-1)
        if len(base) != len(targets):
            raise RigError(
                f"animation {self.name!r}: {len(base)} default weights for {len(targets)} "
                "morph targets"
            )
        out = np.repeat(base[None], len(tt), axis=0)
        column = {name: i for i, name in enumerate(targets)}
        for ch in self.morph_channels:
            picked = [(c, column[t]) for c, t in enumerate(ch.targets) if t in column]
            if picked and len(tt):
                values = ch.sample(tt)
                src, dst = zip(*picked, strict=True)
                out[:, list(dst)] = values[:, list(src)]
        return out[0] if scalar else out

    def joint_names(self) -> list[str | int]:
        """The joints this clip animates, in channel order, without repeats."""
        return list(dict.fromkeys(ch.joint for ch in self.channels))

    @cached_property
    def _packed(self) -> tuple[_Packed, ...]:
        """The channels grouped by (path, interpolation), built once on first use."""
        groups: dict[tuple[str, str], list[Channel]] = {}
        for ch in self.channels:
            groups.setdefault((ch.path, ch.interpolation), []).append(ch)
        return tuple(_Packed.build(chs) for chs in groups.values())

    def _joint_indices(self, skeleton: Skeleton, joints: tuple) -> np.ndarray:
        """(C,) skeleton index of each channel joint, -1 where the skeleton lacks it (a name
        it does not have, e.g. a retarget's extras, is skipped; a bad index raises)."""
        index = {n: i for i, n in enumerate(skeleton.names)}
        out = np.empty(len(joints), dtype=np.int64)
        for c, joint in enumerate(joints):
            if isinstance(joint, (int, np.integer)):
                if not 0 <= int(joint) < skeleton.num_joints:
                    raise RigError(
                        f"animation {self.name!r}: channel joint index {int(joint)} out of "
                        f"range for a {skeleton.num_joints}-joint skeleton"
                    )
                out[c] = int(joint)
            else:
                out[c] = index.get(joint, -1)
        return out

    def sample_frames(
        self, skeleton: Skeleton, times: np.ndarray | Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local pose at each of `times` (T,): translations (T, J, 3), rotations (T, J, 4),
        scales (T, J, 3), float64. Rest values where no channel drives a joint/path."""
        tt = np.asarray(times, dtype=np.float64).reshape(-1)
        n = len(tt)
        translations = np.repeat(skeleton.rest_translations[None], n, axis=0)
        rotations = np.repeat(skeleton.rest_rotations[None], n, axis=0)
        scales = np.repeat(skeleton.rest_scales[None], n, axis=0)
        target = {"translation": translations, "rotation": rotations, "scale": scales}
        if n == 0:
            return translations, rotations, scales
        for group in self._packed:
            joints = self._joint_indices(skeleton, group.joints)
            keep = joints >= 0
            if np.any(keep):
                values = group.sample(tt)
                target[group.path][:, joints[keep]] = values[:, keep]
        return translations, rotations, scales

    def sample(self, skeleton: Skeleton, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local pose at time `t` seconds: translations (J, 3), rotations (J, 4), scales (J, 3)."""
        tr, rot, sc = self.sample_frames(skeleton, np.array([float(t)]))
        return tr[0], rot[0], sc[0]

    def frame_times(self, fps: float) -> np.ndarray:
        """Times (T,) from `start` to `duration` inclusive at `fps` frames per second."""
        if fps <= 0:
            raise RigError(f"animation {self.name!r}: fps must be positive, got {fps}")
        start = self.start
        n = int(np.floor((self.duration - start) * fps + 1e-6)) + 1
        return start + np.arange(max(n, 1)) / fps

    @staticmethod
    def from_frames(
        name: str,
        fps: float,
        translations: np.ndarray | None,
        rotations: np.ndarray,
        joints: Sequence[str | int] | None = None,
        translation_joints: Sequence[int] | None = None,
        interpolation: str = "LINEAR",
    ) -> Animation:
        """A clip from sampled motion (BVH, recorded takes) at `fps` frames per second.

        rotations           (T, J, 4) local rotations of every joint, every frame
        translations        (T, J, 3) local translations (metres) or None
        joints              (J,) the channel joint of each column: names, or indices by default
        translation_joints  column indices that get a translation channel; by default every
                            column whose translation changes over the frames
        """
        if fps <= 0:
            raise RigError(f"animation {name!r}: fps must be positive, got {fps}")
        rotations = np.asarray(rotations, dtype=np.float64)
        if rotations.ndim != 3 or rotations.shape[2] != 4:
            raise RigError(
                f"animation {name!r}: rotations must be (T, J, 4), got {rotations.shape}"
            )
        t_count, j_count = rotations.shape[:2]
        if t_count == 0:
            raise RigError(f"animation {name!r}: no frames")
        keys = list(joints) if joints is not None else list(range(j_count))
        if len(keys) != j_count:
            raise RigError(f"animation {name!r}: {len(keys)} joint names for {j_count} columns")
        times = np.arange(t_count, dtype=np.float64) / fps
        rotations = quat_normalize(rotations)
        rotations = rotations * hemisphere_signs(rotations)[..., None]
        channels = [
            Channel(keys[j], "rotation", times, rotations[:, j], interpolation)
            for j in range(j_count)
        ]
        if translations is not None:
            translations = np.asarray(translations, dtype=np.float64)
            if translations.shape != (t_count, j_count, 3):
                raise RigError(
                    f"animation {name!r}: translations must be {(t_count, j_count, 3)}, "
                    f"got {translations.shape}"
                )
            if translation_joints is None:
                moving = np.any(np.abs(translations - translations[:1]) > 1e-12, axis=(0, 2))
                translation_joints = [int(j) for j in np.flatnonzero(moving)]
            channels += [
                Channel(keys[j], "translation", times, translations[:, j], interpolation)
                for j in translation_joints
            ]
        return Animation(name, tuple(channels), float(times[-1]))
