"""The skeleton side of bone heat: bone segments (one per parent-child pair, plus a guessed
one per leaf joint), the squared distances from vertices to them, and bones given either as a
`Skeleton` or as segments.
"""

from __future__ import annotations

import numpy as np

from rig.errors import RigError
from rig.skeleton import Skeleton, bind_pose_world


def bone_segments(
    parents, joint_positions, leaf_fraction: float = 0.5, deforming=None
) -> tuple[np.ndarray, np.ndarray]:
    """The bone segments of a skeleton.

    parents          (J,) parent index per joint (-1 for a root)
    joint_positions  (J, 3) model-space joint positions at bind time
    leaf_fraction    a leaf joint's segment starts at the joint and runs `leaf_fraction` times
                     its parent bone's length further along the parent bone's direction (a point
                     if it has no parent or the fraction is 0)
    deforming        optional (J,) bool: joints that get weights (default all)
    Returns (segments (B, 2, 3) float64 start/end points, bone_joints (B,) int64): one segment
    from each joint to each of its children (so a joint with several children owns several
    segments) plus one per deforming leaf joint."""
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    pos = np.asarray(joint_positions, dtype=np.float64)
    j = len(parents)
    if pos.shape != (j, 3):
        raise RigError(f"bone segments: joint positions must be (J={j}, 3), got {pos.shape}")
    if np.any(parents >= j) or np.any(parents < -1):
        raise RigError(f"bone segments: parent indices must be -1..{j - 1}")
    deform = np.ones(j, dtype=bool) if deforming is None else np.asarray(deforming, dtype=bool)
    if deform.shape != (j,):
        raise RigError(f"bone segments: deforming must be (J={j},) booleans, got {deform.shape}")
    segments: list[np.ndarray] = []
    owners: list[int] = []
    has_child = np.zeros(j, dtype=bool)
    for child in range(j):
        p = int(parents[child])
        if p >= 0:
            has_child[p] = True
            if deform[p]:
                segments.append(np.stack([pos[p], pos[child]]))
                owners.append(p)
    for leaf in np.flatnonzero(~has_child & deform):
        p = int(parents[leaf])
        start = pos[leaf]
        end = start if p < 0 else start + leaf_fraction * (start - pos[p])
        segments.append(np.stack([start, end]))
        owners.append(int(leaf))
    if not segments:
        raise RigError("bone segments: the skeleton has no deforming joints")
    return np.array(segments), np.array(owners, dtype=np.int64)


def point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on segments a-b to points p, all broadcasting (..., 3).
    Returns (closest points (..., 3), squared distances (...))."""
    ab = b - a
    den = np.sum(ab * ab, axis=-1)
    t = np.sum((p - a) * ab, axis=-1) / np.where(den > 0, den, 1.0)
    t = np.clip(t, 0.0, 1.0)
    c = a + t[..., None] * ab
    d = p - c
    return c, np.sum(d * d, axis=-1)


def bone_distances(vertices: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Squared distances (V, B) from every vertex to every bone segment (chunked)."""
    v = len(vertices)
    out = np.empty((v, len(segments)))
    step = max(1, 2_000_000 // max(1, len(segments)))
    a, b = segments[None, :, 0], segments[None, :, 1]
    for s in range(0, v, step):
        _, out[s : s + step] = point_segment(vertices[s : s + step, None, :], a, b)
    return out


def resolve_bones(bones, joint_positions, bone_joints, leaf_fraction, deforming=None):
    if isinstance(bones, Skeleton):
        pos = (
            bind_pose_world(bones)[:, :3, 3]
            if joint_positions is None
            else np.asarray(joint_positions, dtype=np.float64)
        )
        segments, owners = bone_segments(bones.parents, pos, leaf_fraction, deforming)
        has_child = np.zeros(bones.num_joints, dtype=bool)
        has_child[bones.parents[bones.parents >= 0]] = True
        leaves = ~has_child[owners]
        return segments, owners, bones.num_joints, leaves
    segments = np.asarray(bones, dtype=np.float64)
    if segments.ndim == 2 and segments.shape[1] == 3:  # points
        segments = np.repeat(segments[:, None, :], 2, axis=1)
    if segments.ndim != 3 or segments.shape[1:] != (2, 3) or len(segments) == 0:
        raise RigError(
            f"bone heat weights: bones must be a Skeleton or (B, 2, 3) segments, got shape "
            f"{segments.shape}"
        )
    if not np.all(np.isfinite(segments)):
        raise RigError("bone heat weights: bone segments contain NaN or infinity")
    owners = (
        np.arange(len(segments))
        if bone_joints is None
        else np.asarray(bone_joints, dtype=np.int64).reshape(-1)
    )
    if owners.shape != (len(segments),) or owners.min() < 0:
        raise RigError(
            f"bone heat weights: bone_joints must give a joint index >= 0 for each of the "
            f"{len(segments)} segments"
        )
    return segments, owners, int(owners.max()) + 1, np.zeros(len(segments), dtype=bool)
