"""Picking on a posed character: rays through pixels, the surface under the mouse, joints
near the cursor, and mouse tools taking a gesture from the camera."""

from __future__ import annotations

import numpy as np

from rig.view.camera import OrbitCamera
from rig.view.picking import pick_point, pick_surface, pixel_ray, project_points


def _camera() -> OrbitCamera:
    camera = OrbitCamera(yaw=0.3, pitch=0.2, distance=4.0, aspect=640 / 480)
    camera.target = np.array([0.1, 0.9, -0.2])
    return camera


def test_a_projected_point_unprojects_onto_its_ray() -> None:
    camera = _camera()
    vp = camera.view_projection()
    point = np.array([0.4, 1.2, 0.3])
    pixels, w = project_points(vp, (640, 480), point[None])
    assert w[0] > 0
    ray = pixel_ray(vp, (640, 480), *pixels[0])
    # the point lies on the ray: its distance from the line is ~0
    offset = point - ray.origin
    along = offset @ ray.direction
    assert along > 0
    assert np.linalg.norm(offset - along * ray.direction) < 1e-9
    assert np.isclose(np.linalg.norm(ray.direction), 1.0)


def test_the_centre_pixel_looks_at_the_target() -> None:
    camera = _camera()
    ray = pixel_ray(camera.view_projection(), (640, 480), 320, 240)
    to_target = camera.target - ray.origin
    assert np.allclose(ray.direction, to_target / np.linalg.norm(to_target), atol=1e-9)


def _quad(z: float) -> tuple[np.ndarray, np.ndarray]:
    positions = np.array([[-1, -1, z], [1, -1, z], [1, 1, z], [-1, 1, z]], dtype=np.float64)
    return positions, np.array([[0, 1, 2], [0, 2, 3]])


def test_pick_surface_finds_the_nearest_of_two_layers() -> None:
    front, faces = _quad(0.5)
    back, _ = _quad(-0.5)
    positions = np.concatenate([back, front])
    faces = np.concatenate([faces, faces + 4])
    from rig.view.picking import Ray

    ray = Ray(origin=np.array([0.2, 0.3, 5.0]), direction=np.array([0.0, 0.0, -1.0]))
    hit = pick_surface(positions, faces, ray)
    assert hit is not None
    assert hit.triangle in (2, 3)  # the front quad's triangles
    assert np.allclose(hit.point, [0.2, 0.3, 0.5])
    assert np.isclose(hit.distance, 4.5)
    corners = positions[faces[hit.triangle]]
    assert np.allclose(hit.barycentric @ corners, hit.point)
    assert np.isclose(hit.barycentric.sum(), 1.0)
    assert hit.vertex in faces[hit.triangle]
    # seen from behind, the back quad is nearer
    ray_back = Ray(origin=np.array([0.2, 0.3, -5.0]), direction=np.array([0.0, 0.0, 1.0]))
    hit_back = pick_surface(positions, faces, ray_back)
    assert hit_back is not None and hit_back.triangle in (0, 1)


def test_pick_surface_misses() -> None:
    positions, faces = _quad(0.0)
    from rig.view.picking import Ray

    away = Ray(origin=np.array([0.0, 0.0, 5.0]), direction=np.array([0.0, 0.0, 1.0]))
    beside = Ray(origin=np.array([3.0, 0.0, 5.0]), direction=np.array([0.0, 0.0, -1.0]))
    assert pick_surface(positions, faces, away) is None
    assert pick_surface(positions, faces, beside) is None


def test_pick_point_takes_the_one_in_front_and_respects_the_radius() -> None:
    camera = _camera()
    vp = camera.view_projection()
    ray = pixel_ray(vp, (640, 480), 200, 150)
    near, far = ray.at(1.0), ray.at(3.0)
    other = np.array([5.0, 5.0, 5.0])
    points = np.stack([far, other, near])
    assert pick_point(vp, (640, 480), points, 200, 150) == 2
    assert pick_point(vp, (640, 480), points, 200 + 30, 150, radius_px=12) is None
    assert pick_point(vp, (640, 480), np.zeros((0, 3)), 200, 150) is None


class _RecordingTool:
    def __init__(self, claims: bool) -> None:
        self.claims = claims
        self.events: list[tuple] = []

    def press(self, viewer, x, y, button, shift) -> bool:
        self.events.append(("press", x, y, button, shift))
        return self.claims

    def drag(self, viewer, x, y, dx, dy, button, shift) -> None:
        self.events.append(("drag", x, y, dx, dy))

    def release(self, viewer, x, y, button) -> None:
        self.events.append(("release", x, y))


def test_a_tool_that_takes_the_press_gets_the_gesture_and_the_camera_stays(gl, cylinder) -> None:
    from rig.view.app import Viewer, ViewOptions
    from rig.view.sources import RestPoseSource

    fbo = gl.simple_framebuffer((320, 240))
    fbo.use()
    viewer = Viewer(gl, cylinder, RestPoseSource(cylinder), ViewOptions(size=(320, 240)))
    viewer.draw((320, 240))
    declining, claiming = _RecordingTool(False), _RecordingTool(True)
    viewer.tools.extend([declining, claiming])
    yaw = viewer.camera.yaw
    viewer.mouse_press(100, 100, 1, True)
    viewer.mouse_drag(110, 100, 10, 0, 1)
    viewer.mouse_release(110, 100, 1)
    assert viewer.camera.yaw == yaw
    assert [e[0] for e in claiming.events] == ["press", "drag", "release"]
    assert claiming.events[0][-1] is True  # shift reached the tool
    assert [e[0] for e in declining.events] == ["press"]
    # with no tool claiming, a drag orbits the camera again
    viewer.tools.clear()
    viewer.mouse_press(100, 100, 1)
    viewer.mouse_drag(110, 100, 10, 0, 1)
    assert viewer.camera.yaw != yaw
    viewer.release()
    fbo.release()


def test_picking_the_posed_surface_of_a_drawn_character(gl, cylinder) -> None:
    """The ray through a pixel of the drawn (GPU-skinned) cylinder hits its surface, and an
    overlay is drawn each frame."""
    from rig.view.app import Viewer, ViewOptions
    from rig.view.picking import concatenated_faces
    from rig.view.sources import RestPoseSource

    size = (320, 240)
    fbo = gl.simple_framebuffer(size)
    fbo.use()
    viewer = Viewer(gl, cylinder, RestPoseSource(cylinder), ViewOptions(size=size))
    drawn: list[int] = []

    class Counter:
        def draw(self, viewer) -> None:
            drawn.append(1)

    viewer.overlays.append(Counter())
    viewer.draw(size)
    positions, _ = viewer.renderer.skinned_vertices()
    faces = concatenated_faces(cylinder)
    centre = positions.mean(axis=0)
    vp = viewer.camera.view_projection()
    pixel, _ = project_points(vp, size, centre[None])
    hit = pick_surface(positions, faces, pixel_ray(vp, size, *pixel[0]))
    assert hit is not None
    # the hit is on the near side of the surface, between the camera and the centre
    assert np.linalg.norm(hit.point - viewer.camera.eye) < np.linalg.norm(
        centre - viewer.camera.eye
    )
    assert drawn == [1]
    # a corner pixel misses the character
    assert pick_surface(positions, faces, pixel_ray(vp, size, 1, 1)) is None
    viewer.release()
    fbo.release()
