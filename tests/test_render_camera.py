"""Camera and render settings: matrices, projection, interaction."""
import math

import numpy as np
import pytest

from isoflow.errors import ParamError, RenderError
from isoflow.render import Camera, RenderSettings


def test_view_matrix_is_rigid_and_looks_down_minus_z():
    cam = Camera(position=(1.0, 2.0, 3.0), target=(0.0, 0.5, 0.0))
    v = cam.view_matrix()
    r = v[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    eye = v @ np.array([1.0, 2.0, 3.0, 1.0])
    assert np.allclose(eye[:3], 0.0, atol=1e-12)
    tgt = v @ np.array([0.0, 0.5, 0.0, 1.0])
    assert tgt[2] == pytest.approx(-cam.distance) and abs(tgt[0]) < 1e-12 and abs(tgt[1]) < 1e-12


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_project_matches_projection_matrix(projection):
    cam = Camera(position=(0.3, 1.0, 4.0), target=(0.0, 0.2, 0.0), projection=projection, ortho_size=3.0)
    W, H = 320, 240
    pts = np.array([[0.0, 0.2, 0.0], [-0.8, 0.9, 0.3], [0.5, -0.4, -0.7]])
    xy, depth = cam.project(pts, W, H)
    clip = (cam.projection_matrix(W / H) @ cam.view_matrix() @ np.c_[pts, np.ones(3)].T).T
    ndc = clip[:, :3] / clip[:, 3:]
    assert np.allclose(xy[:, 0], (ndc[:, 0] + 1) * 0.5 * W)
    assert np.allclose(xy[:, 1], (1 - ndc[:, 1]) * 0.5 * H)   # rows from the top
    assert np.allclose(xy[0], [W / 2, H / 2])
    assert np.all(depth > 0)


def test_project_orientation_and_behind():
    cam = Camera(position=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0))
    xy, _ = cam.project([[-1.0, 1.0, 0.0], [0.0, 0.0, 9.0]], 160, 120)
    assert xy[0, 0] < 80 and xy[0, 1] < 60        # up-left in the world -> up-left in the image
    assert np.isnan(xy[1]).all()                  # behind the camera


def test_orbit_keeps_distance_and_clamps_pitch():
    cam = Camera(position=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0))
    cam.orbit(math.pi / 2, 0.0)
    assert cam.distance == pytest.approx(4.0)
    assert np.allclose(cam.position, (4.0, 0.0, 0.0), atol=1e-9)   # +yaw: counter-clockwise from above
    cam.orbit(0.0, 10.0)                                            # far past the pole
    assert cam.distance == pytest.approx(4.0)
    elev = math.degrees(math.asin(cam.position[1] / 4.0))
    assert elev == pytest.approx(89.0, abs=1e-6)
    cam.view_matrix()                                              # still well defined


def test_zoom_and_pan():
    cam = Camera(position=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), ortho_size=2.0)
    cam.zoom(0.5)
    assert cam.distance == pytest.approx(2.0) and cam.ortho_size == pytest.approx(1.0)
    h = cam.view_height()
    cam.pan(0.5, -0.25)
    assert np.allclose(cam.target, (0.5 * h, -0.25 * h, 0.0))
    assert cam.distance == pytest.approx(2.0)
    with pytest.raises(ParamError):
        cam.zoom(0.0)


def test_degenerate_camera_errors():
    cam = Camera(position=(1.0, 1.0, 1.0), target=(1.0, 1.0, 1.0))
    with pytest.raises(ParamError, match="camera.position"):
        cam.view_matrix()
    cam = Camera(position=(0.0, 5.0, 0.0), target=(0.0, 0.0, 0.0))   # looking along up: still works
    r = cam.view_matrix()[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3))


def test_look_at_bounds_fits():
    cam = Camera()
    cam.look_at_bounds((-1, 0, -1), (1, 2, 1))
    xy, _ = cam.project([[-1, 0, -1], [1, 2, 1], [1, 0, -1], [-1, 2, 1]], 320, 240)
    assert np.all((xy >= 0) & (xy[:, :1] <= 320) & (xy[:, 1:] <= 240))


def test_render_settings():
    s = RenderSettings()
    assert (s.width, s.height, s.fps, s.shader, s.backend) == (1280, 720, 30, "velocity", "ggui")
    assert s.frame_count() == 300
    assert RenderSettings(frames=7).frame_count() == 7
    for name, p in RenderSettings.params().items():
        assert p.doc, name
    with pytest.raises(ParamError, match="render.backend"):
        RenderSettings(backend="opengl")
    with pytest.raises(RenderError, match="even"):
        RenderSettings(width=641).check_video_size()
    for name, p in Camera.params().items():
        assert p.doc, name
