"""Capturing the puppet's pose as a key: a ring of the live pipeline's recent poses and their
average over the last ~100 ms, so a hand's tremor does not land in the key.

`PoseHistory` is fed once per displayed frame (outside the pipeline's hot path) with the
frame's mapped, filtered pose (`rig.live.LiveFrame.local_rotations`, `.root_translation`)
stamped in ns of one clock (the viewer uses the device's, `Sample.device_time_us`, the clock
a hub button press is stamped on); `average(until_ns)` gives the mean pose of the poses of
the window before `until_ns`.

The rotation mean is Markley's (Markley et al. 2007, "Averaging quaternions"): per joint the
eigenvector of the largest eigenvalue of sum q q^T, which does not depend on a quaternion's
sign; translations are the arithmetic mean.

`moved_bones` tells which bones moved since the last key (a capture of only the touched
modules, per-bone keys like an animator's "key selected").
"""

from __future__ import annotations

import numpy as np

from rig.transforms import quat_angle

__all__ = ["CAPTURE_WINDOW_S", "MOVED_DEGREES", "PoseHistory", "average_quaternions", "moved_bones"]

CAPTURE_WINDOW_S = 0.1  # the poses averaged into a key: the last 100 ms
# A bone "moved" when its rotation differs by more than this from the last key's: above the
# filtered sensor noise (a 14-bit encoder's count is 0.02 deg), below a deliberate pose change.
MOVED_DEGREES = 1.0


def average_quaternions(q: np.ndarray) -> np.ndarray:
    """The mean rotation (J, 4) of N unit quaternions per joint, q (N, J, 4) (Markley's
    eigenvector method; sign-independent), with w >= 0."""
    m = np.einsum("nji,njk->jik", q, q)  # (J, 4, 4) sum of outer products
    _, vectors = np.linalg.eigh(m)
    mean = vectors[..., :, -1]  # eigh sorts eigenvalues ascending: the largest is last
    return np.where(mean[..., 3:4] < 0, -mean, mean)


def moved_bones(
    current: np.ndarray, reference: np.ndarray, degrees: float = MOVED_DEGREES
) -> np.ndarray:
    """(J,) bool: joints whose rotation in `current` (J, 4) differs from `reference` (J, 4)
    by more than `degrees`."""
    return np.degrees(quat_angle(current, reference)) > degrees


class PoseHistory:
    """The last `capacity` poses of J joints with their host times, a ring (arrays allocated
    once, overwritten in place).

    push(time_ns, local_rotations (J, 4), root_translation (3,))   once per new sample shown
    average(until_ns) -> (rotations (J, 4), translation (3,), count) over the window
    """

    def __init__(
        self, joints: int, capacity: int = 256, window_s: float = CAPTURE_WINDOW_S
    ) -> None:
        self.window_ns = int(window_s * 1e9)
        self._times = np.zeros(capacity, dtype=np.int64)
        self._rotations = np.zeros((capacity, joints, 4))
        self._translations = np.zeros((capacity, 3))
        self._count = 0
        self._next = 0

    def __len__(self) -> int:
        return self._count

    @property
    def latest_ns(self) -> int | None:
        """The time of the newest pose (None when empty)."""
        if not self._count:
            return None
        return int(self._times[(self._next - 1) % len(self._times)])

    def push(self, time_ns: int, local_rotations: np.ndarray, root_translation: np.ndarray) -> None:
        """Add a pose (copied into the ring)."""
        i = self._next
        self._times[i] = time_ns
        self._rotations[i] = local_rotations
        self._translations[i] = root_translation
        self._next = (i + 1) % len(self._times)
        self._count = min(self._count + 1, len(self._times))

    def average(self, until_ns: int) -> tuple[np.ndarray, np.ndarray, int] | None:
        """The mean pose of the poses stamped in (until_ns - window, until_ns]: rotations
        (J, 4), root translation (3,) metres, and how many poses it averaged; the newest pose
        at or before `until_ns` alone when none is in the window; None when there is none."""
        n = self._count
        if not n:
            return None
        times = self._times[:n] if n < len(self._times) else self._times
        upto = times <= until_ns
        chosen = upto & (times > until_ns - self.window_ns)
        if not np.any(chosen):
            if not np.any(upto):
                return None
            chosen = times == times[upto].max()
        rot = self._rotations[: len(times)][chosen]
        tr = self._translations[: len(times)][chosen]
        return average_quaternions(rot), tr.mean(axis=0), int(chosen.sum())
