"""Round trips of the Tsai camera model."""

import numpy as np
import pytest

from hawkeye.camera import CameraModel, epipolar_distance_px, fundamental_matrix, look_at


def _camera(centre, kappa1=4e-8, kappa2=0.0, sx=1.0):
    R = look_at(centre, [0.0, 0.0, 0.0])
    T = -R @ np.asarray(centre, float)
    return CameraModel((1280, 720), 1100.0, 645.0, 355.0, R, T, sx, kappa1, kappa2)


@pytest.fixture
def points():
    rng = np.random.default_rng(1)
    return rng.uniform([-3, -6.7, 0], [3, 6.7, 3], size=(200, 3))


def test_project_undistort_round_trip(points):
    cam = _camera([-3.5, -11.0, 5.0], kappa1=5e-8, kappa2=1e-14, sx=1.001)
    uv = cam.project(points)
    ideal = points @ cam.P[:, :3].T + cam.P[:, 3]
    ideal = ideal[:, :2] / ideal[:, 2:]
    np.testing.assert_allclose(cam.undistort(uv), ideal, atol=1e-6)


def test_rays_point_at_the_points(points):
    cam = _camera([3.5, -11.0, 5.0])
    d = cam.rays(cam.project(points))
    expected = points - cam.centre_m
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(d, expected, atol=1e-9)


def test_floor_points_put_pixels_back_on_their_plane(points):
    cam = _camera([3.5, -11.0, 5.0], kappa1=5e-8)
    for z in (0.0, 1.55):
        on_plane = points.copy()
        on_plane[:, 2] = z
        np.testing.assert_allclose(cam.floor_points(cam.project(on_plane), z), on_plane,
                                   atol=1e-7)
    sky = cam.project(np.array([[0.0, 30.0, 12.0]]))  # a ray that rises never meets the floor
    assert np.isnan(cam.floor_points(sky)).all()


def test_look_at_conventions():
    cam = _camera([0.0, -12.0, 4.0], kappa1=0.0)
    np.testing.assert_allclose(cam.centre_m, [0.0, -12.0, 4.0], atol=1e-12)
    u, v = cam.project(np.array([[0.0, 0.0, 0.0]]))[0]
    assert u == pytest.approx(645.0) and v == pytest.approx(355.0)
    right, up = cam.project(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    assert right[0] > 645.0  # court +x appears to the right from behind the near end
    assert up[1] < 355.0  # up is up in the image


def test_behind_camera_is_nan():
    cam = _camera([0.0, -12.0, 4.0])
    assert np.isnan(cam.project(np.array([[0.0, -20.0, 0.0]]))).all()


def test_dict_round_trip():
    cam = _camera([0.0, -12.0, 4.0], kappa2=2e-15)
    back = CameraModel.from_dict(cam.to_dict())
    assert back.f_px == cam.f_px and back.kappa2 == cam.kappa2
    np.testing.assert_allclose(back.R, cam.R)
    assert "kappa2" not in _camera([0, -12, 4]).to_dict()


def test_fundamental_matrix(points):
    left, right = _camera([-3.5, -11.0, 5.0]), _camera([3.5, -11.0, 5.0])
    F = fundamental_matrix(left, right)
    ul, ur = left.undistort(left.project(points)), right.undistort(right.project(points))
    assert epipolar_distance_px(F, ul, ur).max() < 1e-6
    assert np.median(epipolar_distance_px(F, ul, ur[::-1])) > 5.0
