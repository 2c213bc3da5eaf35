"""The skeleton: joints in parent-before-child order, rest pose and inverse bind matrices.

Conventions are those of `rig.transforms` (quaternions (x, y, z, w), column vectors, right-handed,
Y up, metres, radians). A `Skeleton` is built once and then read-only; poses are plain arrays:

    local_rotations     (..., J, 4)  unit quaternions, joint space relative to the parent
    local_translations  (..., J, 3)  metres, in the parent's space
    local_scales        (..., J, 3)

A leading `...` is any batch shape (frames). `joint_world` is (..., J, 4, 4): the transform from
joint space to model space.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.errors import RigError


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy with its rest (bind) pose.

    names               (J,) joint names, unique
    parents             (J,) int32, parent index or -1 for a root; parents[j] < j for every j
    rest_translations   (J, 3) float64, local rest translations (metres)
    rest_rotations      (J, 4) float64, local rest rotations (unit quaternions, x y z w)
    rest_scales         (J, 3) float64, local rest scales
    inverse_bind        (J, 4, 4) float64, model space -> joint space at bind time
    limits              (J, 3, 2) float64 radians: min/max of the joint's XYZ Euler angles
                        relative to its rest rotation; NaN where an axis is unlimited
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest_translations: np.ndarray
    rest_rotations: np.ndarray
    rest_scales: np.ndarray
    inverse_bind: np.ndarray
    limits: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        j = len(self.names)
        parents = np.asarray(self.parents, dtype=np.int32).reshape(-1)
        if parents.shape != (j,):
            raise RigError(f"skeleton: {j} names but {parents.size} parents")
        if len(set(self.names)) != j:
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise RigError(f"skeleton: duplicate joint names {dup}")
        bad = [i for i in range(j) if not (-1 <= parents[i] < i)]
        if bad:
            raise RigError(
                f"skeleton: joints {bad[:5]} do not have their parent before them "
                "(build it with Skeleton.from_unordered to sort the joints)"
            )

        def arr(value, shape, default):
            if value is None:
                value = np.broadcast_to(default, shape)
            value = np.array(value, dtype=np.float64)
            if value.shape != shape:
                raise RigError(f"skeleton: expected shape {shape}, got {value.shape}")
            value.setflags(write=False)
            return value

        parents.setflags(write=False)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rest_translations", arr(self.rest_translations, (j, 3), 0.0))
        object.__setattr__(
            self, "rest_rotations", arr(self.rest_rotations, (j, 4), [0.0, 0.0, 0.0, 1.0])
        )
        object.__setattr__(self, "rest_scales", arr(self.rest_scales, (j, 3), 1.0))
        object.__setattr__(self, "inverse_bind", arr(self.inverse_bind, (j, 4, 4), np.eye(4)))
        object.__setattr__(self, "limits", arr(self.limits, (j, 3, 2), np.nan))

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """The index of the joint called `name` (RigError naming the known joints if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise RigError(
                f"skeleton has no joint {name!r}; joints: {', '.join(self.names[:12])}"
                + (" ..." if len(self.names) > 12 else "")
            ) from None

    def children(self, joint: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == joint)]

    def chain(self, tip: int, length: int | None = None) -> list[int]:
        """Joint indices from `tip` up towards the root (tip first), at most `length` joints."""
        out = []
        j = tip
        while j >= 0 and (length is None or len(out) < length):
            out.append(j)
            j = int(self.parents[j])
        return out

    @staticmethod
    def from_unordered(
        names, parents, rest_translations=None, rest_rotations=None, rest_scales=None,
        inverse_bind=None, limits=None,
    ) -> tuple[Skeleton, np.ndarray]:
        """Build a skeleton from joints in any order; returns it and `order` (J,), the original
        index of each new joint (new_j = position in order). Raises RigError on a cycle."""
        names = list(names)
        parents = [int(p) for p in parents]
        n = len(names)
        children: list[list[int]] = [[] for _ in range(n)]
        roots = []
        for i, p in enumerate(parents):
            if p < 0:
                roots.append(i)
            elif p >= n:
                raise RigError(f"skeleton: joint {names[i]!r} has parent index {p} out of range")
            else:
                children[p].append(i)
        order: list[int] = []
        stack = list(reversed(roots))
        while stack:
            i = stack.pop()
            order.append(i)
            stack.extend(reversed(children[i]))
        if len(order) != n:
            raise RigError("skeleton: the parent links contain a cycle")
        order_arr = np.array(order, dtype=np.int64)
        new_index = np.empty(n, dtype=np.int64)
        new_index[order_arr] = np.arange(n)
        new_parents = [int(new_index[parents[i]]) if parents[i] >= 0 else -1 for i in order]

        def take(a):
            return None if a is None else np.asarray(a)[order_arr]

        sk = Skeleton(
            names=tuple(names[i] for i in order),
            parents=np.array(new_parents, dtype=np.int32),
            rest_translations=take(rest_translations),
            rest_rotations=take(rest_rotations),
            rest_scales=take(rest_scales),
            inverse_bind=take(inverse_bind),
            limits=take(limits),
        )
        return sk, order_arr
