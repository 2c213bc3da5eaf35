"""What the renderer uploads, prepared on the CPU: the interleaved vertex layout
(`VERTEX_DTYPE`, `pack_vertices`), a cache-friendly triangle order, the closed-surface test
that lets closed meshes cull back faces, the floor grid's lines and the box the camera frames.
No OpenGL here (`rig.view.renderer` uploads and draws).
"""

from __future__ import annotations

import numpy as np

from rig.character import Character, SkinnedMesh
from rig.deform.bulge import NO_LIMIT, BulgeSegments
from rig.errors import RigError

VERTEX_DTYPE = np.dtype(
    [
        ("position", np.float32, 3),
        ("normal", np.float32, 3),
        ("uv", np.float32, 2),
        ("color", np.float32, 4),
        ("joints", np.int32, 8),
        ("weights", np.float32, 8),
        # the deformers' per-vertex data (see pack_vertices)
        ("center", np.float32, 3),
        ("bone_start", np.float32, 4),
        ("bone_end", np.float32, 4),
    ]
)
VERTEX_FORMAT = "3f 3f 2f 4f 4i 4i 4f 4f 3f 4f 4f"
VERTEX_ATTRIBUTES = (
    "in_position",
    "in_normal",
    "in_uv",
    "in_color",
    "in_joints0",
    "in_joints1",
    "in_weights0",
    "in_weights1",
    "in_center",
    "in_bone_start",
    "in_bone_end",
)


def pack_vertices(
    mesh: SkinnedMesh,
    num_joints: int,
    centers: np.ndarray | None = None,
    bulge: BulgeSegments | None = None,
) -> np.ndarray:
    """The mesh's vertex attributes interleaved: (V,) VERTEX_DTYPE, influences padded to 8.

    The deformers' data: centers (V, 3) metres, the centers of rotation of "cor" (default:
    each vertex's own position, for which "cor" is LBS); bulge, the bone segments of
    "dqs-bulge-free" as bone_start = (start xyz, rest distance) and bone_end = (end xyz, bone
    index as a float: exact below 2^24) (default: never corrected).

    Raises RigError naming the mesh if an influence refers to a joint the skeleton lacks."""
    v = mesh.num_vertices
    out = np.zeros(v, dtype=VERTEX_DTYPE)
    out["position"] = mesh.positions
    out["normal"] = mesh.normals
    if mesh.uvs is not None:
        out["uv"] = mesh.uvs
    # COLOR_0 multiplies the base colour in mesh.frag; white leaves it as it is
    out["color"] = 1.0 if mesh.colors is None else mesh.colors
    k = mesh.joints.shape[1]
    joints = np.asarray(mesh.joints, dtype=np.int64)
    weights = np.asarray(mesh.weights, dtype=np.float32)
    used = weights > 0
    if v and np.any(joints[used] >= num_joints):
        bad = int(joints[used].max())
        raise RigError(
            f"mesh {mesh.name!r}: a vertex is weighted to joint {bad} but the skeleton has "
            f"{num_joints} joints; re-export the character with its skin"
        )
    out["joints"][:, :k] = np.where(used, joints, 0)
    # Rows normalized as rig.skinning does; an all-zero row stays zero (the vertex stays put).
    total = weights.sum(axis=1, keepdims=True)
    out["weights"][:, :k] = np.where(total > 0, weights / np.where(total > 0, total, 1), 0)
    out["center"] = mesh.positions if centers is None else centers
    if bulge is None:
        out["bone_start"][:, 3] = NO_LIMIT
    else:
        out["bone_start"][:, :3] = bulge.start
        out["bone_start"][:, 3] = bulge.rest_distance
        out["bone_end"][:, :3] = bulge.end
        out["bone_end"][:, 3] = bulge.bone
    return out


def character_bounds(character: Character) -> tuple[np.ndarray, np.ndarray]:
    """(lower (3,), upper (3,)) metres, what the camera frames and the floor sits under: the
    box of the meshes skinned to the rest pose (`Character.bounds`; the bind-pose vertices can
    be far from where the rest pose puts them, e.g. one mesh under many skins), or for a
    character without meshes (a BVH motion) the box of its rest-pose joints and of its
    animation's first frame."""
    if character.num_vertices:
        return character.bounds()
    from rig.skeleton import forward_kinematics

    sk = character.skeleton
    joints = [forward_kinematics(sk, sk.rest_rotations)[:, :3, 3]]
    if character.animations:
        t, r, s = character.animations[0].sample(sk, character.animations[0].start)
        joints.append(forward_kinematics(sk, r, t, s)[:, :3, 3])
    points = np.concatenate(joints)
    lower, upper = points.min(axis=0), points.max(axis=0)
    pad = max(float(np.linalg.norm(upper - lower)) * 0.05, 1e-3)
    lower = lower - pad
    lower[1] += pad  # the floor stays at the lowest joint
    return lower, upper + pad


def is_closed_consistent(faces: np.ndarray) -> bool:
    """True if the triangles (F, 3) form closed surfaces with consistent winding: every directed
    edge occurs once and its reverse once. Such a mesh can be drawn with back faces culled."""
    faces = np.asarray(faces, dtype=np.int64)
    if faces.size == 0:
        return False
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = int(faces.max()) + 1
    key = directed[:, 0] * n + directed[:, 1]
    reverse = directed[:, 1] * n + directed[:, 0]
    key_sorted = np.sort(key)
    if np.any(key_sorted[1:] == key_sorted[:-1]):
        return False  # an edge used twice in the same direction: flipped or non-manifold
    found = np.searchsorted(key_sorted, reverse)
    found = np.minimum(found, len(key_sorted) - 1)
    return bool(np.all(key_sorted[found] == reverse))


def floor_grid(
    centre: tuple[float, float, float], cell: float, extent: float, segments: int = 8
) -> np.ndarray:
    """Line vertices (N, 7) float32 (x, y, z, r, g, b, a) of a floor grid around `centre`
    (metres): major lines every 10 cells out to `extent`, minor lines every `cell` out to half
    of it (25 cells at most), the X axis red and the Z axis blue. Each line is cut into `segments` pieces whose
    alpha fades with the distance from the centre (line count is what llvmpipe pays for)."""
    cx, cy, cz = centre
    rows = []
    # Minor lines reach 25 cells at most: beyond that they are sub-pixel clutter, and each
    # line costs llvmpipe a few microseconds (a wide scene would otherwise draw thousands).
    for spacing, reach, color, alpha in (
        (cell, min(extent / 2.0, 25.0 * cell), (0.40, 0.42, 0.46), 0.35),
        (cell * 10.0, extent, (0.60, 0.62, 0.67), 0.7),
    ):
        n = int(np.floor(reach / spacing))
        for axis, c_across, c_along in ((0, cx, cz), (1, cz, cx)):
            across = (np.round(c_across / spacing) + np.arange(-n, n + 1)) * spacing
            if spacing == cell:  # minor lines: skip those a major line (or an axis) covers
                across = across[np.abs(np.round(across / cell)) % 10 != 0]
            else:
                across = across[np.abs(across) > cell * 1e-3]
            along = c_along + np.linspace(-reach, reach, segments + 1)
            ends = np.stack([along[:-1], along[1:]], axis=1).reshape(-1)  # (2 * segments,)
            a, b = np.meshgrid(across, ends, indexing="ij")
            x, z = (a, b) if axis == 0 else (b, a)
            d = np.hypot(x - cx, z - cz) / reach
            fade = np.clip(1.0 - (d - 0.35) / 0.65, 0.0, 1.0) * alpha
            block = np.zeros((a.size, 7), dtype=np.float32)
            block[:, 0], block[:, 1], block[:, 2] = x.ravel(), cy, z.ravel()
            block[:, 3:6] = color
            block[:, 6] = fade.ravel()
            rows.append(block)
    # The axes through the origin, when the grid reaches them.
    along = np.linspace(-extent, extent, segments + 1)
    ends = np.stack([along[:-1], along[1:]], axis=1).reshape(-1)
    for axis, color in ((0, (0.30, 0.45, 0.85)), (1, (0.80, 0.28, 0.28))):
        fixed = cx if axis == 0 else cz
        if abs(fixed) > extent:
            continue
        x = np.zeros_like(ends) if axis == 0 else cx + ends
        z = cz + ends if axis == 0 else np.zeros_like(ends)
        d = np.hypot(x - cx, z - cz) / extent
        block = np.zeros((len(ends), 7), dtype=np.float32)
        block[:, 0], block[:, 1], block[:, 2] = x, cy, z
        block[:, 3:6] = color
        block[:, 6] = np.clip(1.0 - (d - 0.35) / 0.65, 0.0, 1.0) * 0.9
        rows.append(block)
    return np.concatenate(rows)


def cache_friendly_order(faces: np.ndarray, positions: np.ndarray, bits: int = 10) -> np.ndarray:
    """(F,) int64: an order of the triangles `faces` (F, 3) along a Morton (Z-order) curve of
    their centroids (positions (V, 3) metres), so that consecutive triangles share vertices.
    llvmpipe shades the vertices of an indexed draw per 1024-index segment through a 256-entry
    direct-mapped cache; in this order it shades about 1.4 vertices per vertex instead of ~2."""
    faces = np.asarray(faces, dtype=np.int64)
    centroid = np.asarray(positions, dtype=np.float64)[faces].mean(axis=1)
    lower = centroid.min(axis=0)
    extent = max(float(np.ptp(centroid, axis=0).max()), 1e-12)
    cell = ((centroid - lower) / extent * ((1 << bits) - 1)).astype(np.int64)
    code = np.zeros(len(faces), dtype=np.int64)
    for b in range(bits):  # interleave the bits of x, y, z
        for axis in range(3):
            code |= ((cell[:, axis] >> b) & 1) << (3 * b + axis)
    return np.argsort(code, kind="stable")
