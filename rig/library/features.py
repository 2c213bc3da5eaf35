"""Per-frame features of motion on the library's reference skeleton (the default character's:
21 joints named as in `rig.formats.default`).

A clip from any skeleton is first retargeted onto the reference by the joint-name aliases of
`rig.formats.retarget` (so CMU, Mixamo or our own clips share one feature space), sampled at
the library's frame rate, with the feet grounded. From its local pose (rotations (T, J, 4),
root translation (T, 3) metres) come:

    world positions     (T, J, 3) metres, model space (Y up)
    heading yaw         (T,) radians: the root's forward (+Z) projected on the floor,
                        yaw = atan2(f_x, f_z), so Ry(yaw) (0, 0, 1) is the forward direction
    heading-frame       (T, J, 3) metres: positions relative to the root's floor point
      positions         (x, 0, z), turned by -yaw (the character faces +Z at every frame)
    velocities          (T, J, 3) metres / second of the world positions, in the heading
                        frame (central differences, one-sided at the ends)

`rotate_y` is the one rotation about the vertical axis the library uses: Ry(theta) maps
(x, z) to (x cos + z sin, -x sin + z cos), the right-handed rotation about +Y.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.animation import Animation
from rig.errors import FormatError
from rig.formats.retarget import FootContacts, match_joints, retarget
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import quat_from_axis_angle, quat_mul, quat_rotate

__all__ = [
    "ClipMotion",
    "clip_motions",
    "heading_frame",
    "heading_yaw",
    "motion_on_reference",
    "place_root",
    "rotate_y",
    "velocities",
    "world_positions",
    "yaw_quaternion",
]


@dataclass(frozen=True, eq=False)
class ClipMotion:
    """One clip on the reference skeleton at `fps`.

    rotations       (T, J, 4) local rotations (x, y, z, w)
    root            (T, 3) metres, the root joint's local (= model-space) translation
    matched_joints  (J,) bool: reference joints the source clip drives (by the alias table);
                    the others stay at rest
    source_fps      the file's frame rate (None for keyframed glTF clips)
    """

    name: str
    fps: float
    rotations: np.ndarray
    root: np.ndarray
    matched_joints: np.ndarray
    source_fps: float | None


def rotate_y(points: np.ndarray, theta: np.ndarray | float) -> np.ndarray:
    """`points` (..., 3) turned by `theta` (...) radians about +Y (see the module doc)."""
    th = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(th), np.sin(th)
    out = np.array(points, dtype=np.float64, copy=True)
    x, z = points[..., 0], points[..., 2]
    out[..., 0] = x * c + z * s
    out[..., 2] = -x * s + z * c
    return out


def yaw_quaternion(theta: np.ndarray | float) -> np.ndarray:
    """(..., 4) the rotation by `theta` (...) radians about +Y, as `rotate_y` turns points."""
    th = np.asarray(theta, dtype=np.float64)
    return quat_from_axis_angle(np.broadcast_to([0.0, 1.0, 0.0], (*th.shape, 3)), th)


def world_positions(skeleton: Skeleton, rotations: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(T, J, 3) metres: joint positions of local `rotations` (T, J, 4) with the root joint at
    local translation `root` (T, 3), the other joints at their rest translations."""
    t = np.repeat(skeleton.rest_translations[None], len(rotations), axis=0)
    t[:, _root_index(skeleton)] = root
    return forward_kinematics(skeleton, rotations, t)[..., :3, 3]


def heading_yaw(root_rotations: np.ndarray) -> np.ndarray:
    """(T,) radians: the heading of root rotations (T, 4) (their +Z on the floor)."""
    forward = quat_rotate(root_rotations, np.array([0.0, 0.0, 1.0]))
    return np.arctan2(forward[..., 0], forward[..., 2])


def heading_frame(positions: np.ndarray, root: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(T, J, 3) positions (T, J, 3) relative to the floor point under `root` (T, 3), turned by
    -`yaw` (T,): the pose as seen from the character's own heading."""
    floor = root * np.array([1.0, 0.0, 1.0])
    return rotate_y(positions - floor[:, None], -yaw[:, None])


def velocities(positions: np.ndarray, yaw: np.ndarray, fps: float) -> np.ndarray:
    """(T, J, 3) m/s: the time derivative of world `positions` (T, J, 3) at `fps`, expressed in
    the heading frame of each frame (`yaw` (T,)). Zeros for a single frame."""
    if len(positions) < 2:
        return np.zeros_like(positions)
    v = np.gradient(positions, 1.0 / fps, axis=0)
    return rotate_y(v, -yaw[:, None])


def motion_on_reference(
    skeleton: Skeleton,
    animation: Animation,
    reference: Skeleton,
    fps: float,
    contacts: FootContacts | None = None,
    source_fps: float | None = None,
) -> ClipMotion:
    """`animation` of `skeleton` retargeted onto `reference` at `fps` (feet grounded at
    `contacts`, see `rig.formats.retarget`). FormatError when fewer than two joints match."""
    mapping = match_joints(skeleton, reference)
    clip = retarget(
        skeleton, animation, reference, fps=fps, mapping=mapping, ground=True, contacts=contacts
    )
    times = clip.frame_times(fps)
    tr, rot, _ = clip.sample_frames(reference, times)
    matched = np.zeros(reference.num_joints, dtype=bool)
    matched[list(mapping)] = True
    return ClipMotion(
        clip.name, fps, rot, tr[:, _root_index(reference)].copy(), matched, source_fps
    )


def clip_motions(
    path: Path, reference: Skeleton, fps: float, contacts: FootContacts | None = None
) -> list[ClipMotion]:
    """Every clip of a .bvh (one) or .glb/.gltf file (each animation) on `reference` at `fps`.
    FormatError (naming the file) for a file that cannot be read or matched."""
    from rig.errors import RigError
    from rig.formats import load_motion

    try:
        motion = load_motion(path)
        if not motion.animations:
            raise FormatError(f"{path}: has no animations")
        out = []
        for k, anim in enumerate(motion.animations):
            clip = motion_on_reference(motion.skeleton, anim, reference, fps, contacts, motion.fps)
            name = path.stem if len(motion.animations) == 1 else f"{path.stem}:{anim.name or k}"
            first = _first_real_frame(reference, clip)
            out.append(
                ClipMotion(
                    name,
                    fps,
                    clip.rotations[first:],
                    clip.root[first:],
                    clip.matched_joints,
                    motion.fps,
                )
            )
        return out
    except FormatError:
        raise
    except (RigError, OSError, ValueError, KeyError, IndexError) as exc:
        raise FormatError(f"{path}: {exc}") from exc


REFERENCE_FRAME_JUMP_M = 0.2
REFERENCE_FRAME_RATIO = 2.0
REFERENCE_FRAME_SEARCH = 3


def _first_real_frame(reference: Skeleton, clip: ClipMotion) -> int:
    """The first frame after a leading reference pose (0 when there is none). Mocap
    conversions (CMU's MotionBuilder-friendly BVH files among them) put a T-pose in the first
    frame(s): the largest joint jump between frames i and i + 1 among the first
    REFERENCE_FRAME_SEARCH frames that is over REFERENCE_FRAME_JUMP_M metres and over
    REFERENCE_FRAME_RATIO times the largest jump after them makes frame i + 1 the first."""
    if len(clip.rotations) < 4 * REFERENCE_FRAME_SEARCH:
        return 0
    p = world_positions(reference, clip.rotations, clip.root)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=-1).max(axis=1)
    head, rest = steps[:REFERENCE_FRAME_SEARCH], float(steps[REFERENCE_FRAME_SEARCH:].max())
    i = int(np.argmax(head))
    jump = float(head[i])
    return i + 1 if jump > REFERENCE_FRAME_JUMP_M and jump > REFERENCE_FRAME_RATIO * rest else 0


def place_root(
    root_rotations: np.ndarray, root: np.ndarray, theta: float, offset: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Root rotations (T, 4) and translations (T, 3) metres placed on the floor by the 2D
    rigid transform: turned by `theta` radians about +Y, then moved by `offset` (2,) metres
    (x, z) -> (rotations (T, 4), translations (T, 3))."""
    q = quat_mul(yaw_quaternion(np.full(len(root_rotations), theta)), root_rotations)
    p = rotate_y(root, theta)
    p[:, 0] += offset[0]
    p[:, 2] += offset[1]
    return q, p


def _root_index(skeleton: Skeleton) -> int:
    roots = np.flatnonzero(skeleton.parents < 0)
    if len(roots) != 1:
        raise FormatError(
            f"the reference skeleton has {len(roots)} roots; a motion library needs one"
        )
    return int(roots[0])
