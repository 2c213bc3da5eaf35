"""Orbit camera: yaw/pitch/distance around a target, pan and zoom, framed on a bounding box.

Conventions of `rig.transforms`: right-handed, Y up, metres, radians, column vectors. The
matrices are float32 (4, 4) in numpy's row-major layout with `p_clip = M @ p`; `gl_bytes()` gives
them transposed (column-major) the way GLSL reads a plain `uniform mat4`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def perspective(fov_y: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection (4, 4) float64; fov_y in radians."""
    f = 1.0 / math.tan(fov_y / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World -> camera view matrix (4, 4) float64; eye/target/up (3,) metres."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    side = np.cross(forward, up)
    side = side / np.linalg.norm(side)
    true_up = np.cross(side, forward)
    m = np.eye(4)
    m[0, :3] = side
    m[1, :3] = true_up
    m[2, :3] = -forward
    m[:3, 3] = -m[:3, :3] @ eye
    return m


@dataclass
class OrbitCamera:
    """A camera orbiting `target`. yaw about +Y (0 looks along -Z from +Z), pitch up from the
    floor plane, both radians; `distance` metres from the target."""

    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.5
    pitch: float = 0.25
    distance: float = 3.0
    fov_y: float = math.radians(40.0)
    aspect: float = 16.0 / 9.0
    min_distance: float = 0.05
    max_distance: float = 1000.0
    # view_projection_bytes() and eye_tuple() of the camera state `_cache_state`
    _cache_state: tuple | None = field(default=None, init=False, repr=False, compare=False)
    _cache_vp: bytes = field(default=b"", init=False, repr=False, compare=False)
    _cache_eye: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), init=False, repr=False, compare=False
    )

    def frame(self, lower: np.ndarray, upper: np.ndarray, margin: float = 1.15) -> None:
        """Aim at the centre of the box (lower (3,), upper (3,)) from far enough to see all of it."""
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        self.target = (lower + upper) / 2.0
        radius = max(float(np.linalg.norm(upper - lower)) / 2.0, 1e-3)
        half_fov = min(self.fov_y, self.fov_y * self.aspect) / 2.0
        self.distance = radius / math.sin(half_fov) * margin
        self.min_distance = radius * 0.05
        self.max_distance = radius * 200.0

    @property
    def eye(self) -> np.ndarray:
        """Camera position (3,) metres."""
        cp = math.cos(self.pitch)
        offset = np.array([math.sin(self.yaw) * cp, math.sin(self.pitch), math.cos(self.yaw) * cp])
        return self.target + offset * self.distance

    def view(self) -> np.ndarray:
        return look_at(self.eye, self.target, np.array([0.0, 1.0, 0.0]))

    def projection(self) -> np.ndarray:
        near = max(self.distance * 0.01, 1e-4)
        far = self.distance * 100.0
        return perspective(self.fov_y, self.aspect, near, far)

    def view_projection(self) -> np.ndarray:
        """Projection @ view (4, 4) float64."""
        return self.projection() @ self.view()

    def _state(self) -> tuple:
        t = self.target
        return (float(t[0]), float(t[1]), float(t[2]), self.yaw, self.pitch, self.distance,
                self.fov_y, self.aspect)  # fmt: skip

    def view_projection_bytes(self) -> bytes:
        """view_projection() as GLSL mat4 bytes, recomputed only when the camera moved."""
        state = self._state()
        if self._cache_state != state:
            self._cache_state = state
            self._cache_vp = gl_bytes(self.view_projection())
            eye = self.eye
            self._cache_eye = (float(eye[0]), float(eye[1]), float(eye[2]))
        return self._cache_vp

    def eye_tuple(self) -> tuple[float, float, float]:
        self.view_projection_bytes()
        return self._cache_eye

    # -- interaction (pixels in, from mouse drags and the wheel) ----------------------------
    def orbit(self, dx_px: float, dy_px: float, speed: float = 0.008) -> None:
        self.yaw -= dx_px * speed
        self.pitch = float(np.clip(self.pitch + dy_px * speed, -1.55, 1.55))

    def pan(self, dx_px: float, dy_px: float, viewport_height_px: float) -> None:
        """Move the target in the view plane so the point under the cursor follows it."""
        view = self.view()
        side, up = view[0, :3], view[1, :3]
        metres_per_px = (
            2.0 * self.distance * math.tan(self.fov_y / 2.0) / max(viewport_height_px, 1)
        )
        self.target = self.target + (-dx_px * side + dy_px * up) * metres_per_px

    def zoom(self, steps: float) -> None:
        """Positive steps move closer (one wheel notch = 10 %)."""
        self.distance = float(
            np.clip(self.distance * 0.9**steps, self.min_distance, self.max_distance)
        )


def gl_bytes(matrix: np.ndarray) -> bytes:
    """A (4, 4) matrix as the 64 bytes of a GLSL column-major mat4."""
    return np.ascontiguousarray(np.asarray(matrix, dtype=np.float32).T).tobytes()
