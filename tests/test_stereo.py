"""Stereo matching and triangulation: round trips through simulated Tsai rigs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hawkeye import stereo
from hawkeye.camera import CameraModel, epipolar_distance_px, fundamental_matrix, look_at
from hawkeye.records import Detections
from hawkeye.simulate import make_rig

NOISE_PX = 0.5


def _points(rng, n):
    return np.column_stack([rng.uniform(-3.0, 3.0, n), rng.uniform(-6.5, 6.5, n),
                            rng.uniform(0.1, 5.0, n)])


def _visible(cams, xyz):
    ok = np.ones(len(xyz), bool)
    for cam in cams.values():
        ok &= cam.in_image(cam.project(xyz), 1.0)
    return xyz[ok]


def _det(frame, uv, area_px=None):
    z = np.ones(len(frame))
    area = np.zeros(len(frame)) if area_px is None else np.asarray(area_px, float)  # 0: unknown
    return Detections(np.asarray(frame, int), np.asarray(uv, float).reshape(-1, 2), area, z, z,
                      z)


@pytest.mark.parametrize("layout", ["wide", "binocular"])
def test_linear_triangulation_is_exact_without_noise(layout):
    rng = np.random.default_rng(11)
    cams = make_rig(layout, (1280, 720), rng)
    xyz = _visible(cams, _points(rng, 300))
    got = stereo.triangulate_linear(cams, cams["left"].project(xyz), cams["right"].project(xyz))
    assert np.max(np.linalg.norm(got - xyz, axis=1)) < 1e-6


def test_the_refinement_projects_as_the_camera_model_does():
    """refine_points' compiled projection is CameraModel.project written out per point: the
    same pixels, with strong two-term distortion and sx != 1, and NaN behind the camera."""
    rng = np.random.default_rng(5)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    cam = CameraModel(cam.image_size, cam.f_px, cam.cx + 7.0, cam.cy - 5.0, cam.R, cam.T,
                      sx=1.02, kappa1=-3e-7, kappa2=4e-14)
    xyz = np.vstack([_points(rng, 200), cam.centre_m + 2.0 * (cam.centre_m - [0.0, 0.0, 1.0])])
    row = stereo._camera_row(cam)
    got = np.array([stereo._project_point(row, *p) for p in xyz])
    want = cam.project(xyz)
    assert np.all(np.isnan(got[-1])) and np.all(np.isnan(want[-1]))
    assert np.allclose(got[:-1], want[:-1], rtol=0.0, atol=1e-6)


@pytest.mark.parametrize("layout,seed", [("wide", 1), ("binocular", 2), ("wide", 3)])
def test_refined_points_errors_follow_their_covariance(layout, seed):
    rng = np.random.default_rng(seed)
    cams = make_rig(layout, (1280, 720), rng)
    xyz = _visible(cams, _points(rng, 3000))
    uv_l = cams["left"].project(xyz) + rng.normal(0, NOISE_PX, (len(xyz), 2))
    uv_r = cams["right"].project(xyz) + rng.normal(0, NOISE_PX, (len(xyz), 2))
    x0 = stereo.triangulate_linear(cams, uv_l, uv_r)
    got, cov, reproj = stereo.refine_points(cams, uv_l, uv_r, x0, NOISE_PX)
    e = got - xyz
    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)
    # Mahalanobis^2 of a 3D Gaussian error is chi-square(3): mean 3, variance 6
    assert abs(d2.mean() - 3.0) < 5 * np.sqrt(6 / len(d2))
    assert np.mean(d2 > 16.27) < 0.004  # the 99.9 % quantile
    # residual of a 3-parameter fit to 4 coordinates: E[|r|^2] = (4 - 3) sigma^2 per point
    assert np.mean(2 * reproj**2) == pytest.approx(NOISE_PX**2, rel=0.1)


def test_refinement_beats_linear_under_strong_distortion():
    rng = np.random.default_rng(5)
    cams = make_rig("wide", (1280, 720), rng)
    cams = {k: CameraModel(c.image_size, c.f_px, c.cx, c.cy, c.R, c.T, kappa1=c.kappa1 * 4)
            for k, c in cams.items()}
    xyz = _visible(cams, _points(rng, 1000))
    uv_l = cams["left"].project(xyz) + rng.normal(0, NOISE_PX, (len(xyz), 2))
    uv_r = cams["right"].project(xyz) + rng.normal(0, NOISE_PX, (len(xyz), 2))
    x0 = stereo.triangulate_linear(cams, uv_l, uv_r)
    x1, _, _ = stereo.refine_points(cams, uv_l, uv_r, x0, NOISE_PX)
    rms0 = np.sqrt(np.mean(np.sum((x0 - xyz) ** 2, axis=1)))
    rms1 = np.sqrt(np.mean(np.sum((x1 - xyz) ** 2, axis=1)))
    assert rms1 <= rms0 * 1.001


def test_match_frames_finds_true_pairs_among_clutter():
    rng = np.random.default_rng(7)
    cams = make_rig("wide", (1280, 720), rng)
    n = 400
    xyz = _visible(cams, _points(rng, n))
    n = len(xyz)
    frames = np.arange(n)
    uv_l = cams["left"].project(xyz) + rng.normal(0, NOISE_PX, (n, 2))
    uv_r = cams["right"].project(xyz) + rng.normal(0, NOISE_PX, (n, 2))
    k = 3 * n  # three random blobs per image per frame
    cl_f = rng.integers(0, n, (2, k))
    cl_uv = rng.uniform([0, 0], [1279, 719], (2, k, 2))
    det_l = _det(np.concatenate([frames, cl_f[0]]), np.vstack([uv_l, cl_uv[0]]))
    det_r = _det(np.concatenate([frames, cl_f[1]]), np.vstack([uv_r, cl_uv[1]]))
    pts = stereo.match_frames(cams, det_l, det_r)
    assert np.all(np.diff(pts.frame) >= 0)
    err = np.linalg.norm(pts.xyz_m - xyz[pts.frame], axis=1)
    found = np.unique(pts.frame[err < 0.1])
    assert len(found) >= 0.99 * n
    assert np.all(stereo.in_play_volume(pts.xyz_m))
    assert np.all(pts.reproj_px <= stereo.reproj_gate_px(stereo.StereoConfig(), cams))
    # the true point's pixels are the detections used
    true_rows = err < 0.1
    assert np.allclose(pts.uv_left[true_rows], uv_l[pts.frame[true_rows]])
    # the per-frame call gives the same points
    f = int(found[0])
    one = stereo.match_frame(cams, det_l.select(det_l.frame == f), det_r.select(det_r.frame == f))
    assert np.allclose(one.xyz_m, pts.xyz_m[pts.frame == f])


def test_match_rejects_points_outside_the_volume_and_far_epipolar_pairs():
    rng = np.random.default_rng(8)
    cams = make_rig("wide", (1280, 720), rng)
    outside = np.array([[0.0, 0.0, 13.0], [9.0, 0.0, 1.0]])  # above / beside the play volume
    inside = np.array([[0.5, 1.0, 2.0]])
    xyz = np.vstack([outside, inside])
    uv_l, uv_r = cams["left"].project(xyz), cams["right"].project(xyz)
    f = np.zeros(3, int)
    pts = stereo.match_frame(cams, _det(f, uv_l), _det(f, uv_r))
    assert len(pts) == 1 and np.allclose(pts.xyz_m[0], inside[0], atol=1e-6)
    shifted = uv_r[2:] + [0.0, 10.0]  # 10 px off the epipolar line
    assert len(stereo.match_frame(cams, _det(f[:1], uv_l[2:]), _det(f[:1], shifted))) == 0


def test_points_behind_a_camera_are_rejected():
    # two cameras facing each other across the court: a pair can triangulate behind one
    c1, c2 = np.array([0.0, -9.0, 3.0]), np.array([0.0, 9.0, 3.0])
    cams = {}
    for name, c, target in (("left", c1, c2), ("right", c2, c1)):
        R = look_at(c, target)
        cams[name] = CameraModel((1280, 720), 1000.0, 639.5, 359.5, R, -R @ c)
    behind = np.array([[0.3, -10.0, 3.2]])  # behind the left camera
    uv_l = cams["left"].project(2 * c1 - behind)  # the same ray through the left centre
    uv_r = cams["right"].project(behind)
    pts = stereo.match_frame(cams, _det([0], uv_l), _det([0], uv_r))
    assert len(pts) == 0


def test_empty_and_unpaired_inputs():
    cams = make_rig("wide", (1280, 720), None)
    assert len(stereo.match_frames(cams, Detections.empty(), Detections.empty())) == 0
    one = _det([3], [[600.0, 300.0]])
    other = _det([4], [[600.0, 300.0]])
    assert len(stereo.match_frames(cams, one, other)) == 0


def test_shift_right_frames():
    det = _det([10, 11, 12], np.zeros((3, 2)))
    assert stereo.shift_right_frames(det, 2).frame.tolist() == [8, 9, 10]
    assert stereo.shift_right_frames(det, -1).frame.tolist() == [11, 12, 13]
    assert stereo.shift_right_frames(det, 0) is det
    with pytest.raises(ValueError):
        stereo.shift_right_frames(det, 0.5)


def test_blob_size_gate_keeps_shuttle_sized_blobs_only():
    rng = np.random.default_rng(9)
    cams = make_rig("wide", (1280, 720), rng)
    xyz = np.array([[0.5, 1.0, 2.0]])
    uv_l, uv_r = cams["left"].project(xyz), cams["right"].project(xyz)

    def area(cam, size_m):
        return [np.pi / 4 * (size_m * cam.f_px / cam.depth_m(xyz)[0]) ** 2]

    def n_points(size_l, size_r):
        return len(stereo.match_frame(cams, _det([0], uv_l, area(cams["left"], size_l)),
                                      _det([0], uv_r, area(cams["right"], size_r))))

    assert n_points(0.08, 0.09) == 1  # a shuttle
    assert n_points(0.4, 0.35) == 0  # a head or a shirt
    assert n_points(0.01, 0.01) == 0  # a speck
    assert n_points(0.05, 0.2) == 0  # sizes disagree between the cameras
    got = stereo.blob_size_m(cams["left"], xyz, area(cams["left"], 0.08))
    assert got[0] == pytest.approx(0.08)


@pytest.mark.parametrize("layout,seed", [("wide", 31), ("binocular", 32)])
def test_rig_gate_keeps_true_pairs_under_centroid_and_calibration_error(layout, seed):
    """The gate from the rig (gate_sigmas = 3) keeps ~99.7 % of true pairs whose centroids
    carry centroid_sigma_px noise, measured under a calibration that is itself off: the right
    camera turned by a small angle, its error measured on floor landmarks as
    ``hawkeye calibrate`` does, and fed in as the landmarks' epipolar distances."""
    rng = np.random.default_rng(seed)
    true = make_rig(layout, (1280, 720), rng)
    config = stereo.StereoConfig()
    # noise only, true cameras (rms unknown -> sigma_cal 0): gate = 3 sqrt(2) sigma
    gate = stereo.epipolar_gate_px(true, config)
    sigma = config.centroid_sigma_px
    assert gate == pytest.approx(3 * np.sqrt(2) * sigma)
    xyz = _visible(true, _points(rng, 20000))
    uv_l = true["left"].project(xyz) + rng.normal(0, sigma, (len(xyz), 2))
    uv_r = true["right"].project(xyz) + rng.normal(0, sigma, (len(xyz), 2))
    F = fundamental_matrix(true["left"], true["right"])
    d = epipolar_distance_px(F, true["left"].undistort(uv_l), true["right"].undistort(uv_r))
    # |N(0, s)| beyond 3 s: 0.27 %; the two views' magnifications differ a little (x1.5)
    assert np.mean(d > gate) < 1.5 * 0.0027 + 5 * np.sqrt(0.0027 / len(d))
    # a calibration 0.1 deg off: its landmark errors widen the gate as much as needed
    c = true["right"]
    turn = Rotation.from_euler("xy", [0.08, 0.08], degrees=True).as_matrix()
    off = {"left": true["left"],
           "right": CameraModel(c.image_size, c.f_px, c.cx, c.cy, turn @ c.R, turn @ c.T,
                                kappa1=c.kappa1)}
    floor = _visible(true, np.column_stack([rng.uniform(-3, 3, 30), rng.uniform(-6.7, 6.7, 30),
                                            np.zeros(30)]))
    F_off = fundamental_matrix(off["left"], off["right"])
    lm = epipolar_distance_px(F_off, off["left"].undistort(true["left"].project(floor)),
                              off["right"].undistort(true["right"].project(floor)))
    wider = stereo.epipolar_gate_px(off, config, landmark_epipolar_px=lm)
    assert wider == pytest.approx(3 * np.sqrt(np.mean(lm**2) + 2 * sigma**2))
    d_off = epipolar_distance_px(F_off, off["left"].undistort(uv_l), off["right"].undistort(uv_r))
    assert np.mean(d_off > gate) > 2 * np.mean(d > gate)  # the noise-only gate loses pairs
    assert np.mean(d_off > wider) < 0.01
    # downscale d: centroids d times coarser
    assert stereo.epipolar_gate_px(true, config, downscale=2) == pytest.approx(2 * gate)
    assert stereo.epipolar_gate_px(true, stereo.StereoConfig(max_epipolar_px=7.0)) == 7.0


def _picture_centroid_px(cam, cork_m, dir_unit):
    """Centroid of the simulator's picture of a still shuttle (cork, and feathers weighted
    by their opacity), raw pixels."""
    from hawkeye import render
    from hawkeye.flight import SHUTTLE

    cork, skirt = render.shuttle_outline_m(cork_m[None], -dir_unit[None], cam.centre_m)
    cover = render.shuttle_coverage(cam.project(cork[0])[None], cam.project(skirt[0])[None])
    (x0, y0), c, s = cover
    w = c + SHUTTLE.feather_opacity * s
    yy, xx = np.mgrid[0 : w.shape[0], 0 : w.shape[1]]
    return np.array([(w * xx).sum() / w.sum() + x0, (w * yy).sum() / w.sum() + y0])


@pytest.mark.parametrize("layout", ["wide", "binocular"])
def test_blob_points_are_the_pictures_centroids_and_cork_from_blob_inverts_them(layout):
    """Each camera sees the centroid of the shuttle's picture where flight.silhouette_offset_m
    of its view angle puts it (within the rasterisation's 0.15 px; the side-view offset is
    off by up to a pixel when a camera looks along the flight); cork_from_blob recovers the
    cork from the triangulated centroid."""
    from hawkeye.flight import blob_offset_m, silhouette_offset_m

    rng = np.random.default_rng(3)
    cams = make_rig(layout, (1280, 720), rng)
    cork = rng.uniform([-2.5, -5.5, 0.5], [2.5, 5.5, 4.0], (12, 3))
    u = rng.normal(size=(12, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    worst_model, worst_side = 0.0, 0.0
    for cam in cams.values():
        for c, d in zip(cork, u, strict=True):
            seen = _picture_centroid_px(cam, c, d)
            sight = (c - cam.centre_m) / np.linalg.norm(c - cam.centre_m)
            off = silhouette_offset_m(np.linalg.norm(np.cross(sight, d)))
            worst_model = max(worst_model, np.linalg.norm(cam.project(c - off * d) - seen))
            worst_side = max(worst_side,
                             np.linalg.norm(cam.project(c - blob_offset_m() * d) - seen))
    assert worst_model < 0.15 < worst_side
    blob = stereo.blob_points(cams, cork, u)
    np.testing.assert_allclose(stereo.cork_from_blob(cams, blob, 8.0 * u), cork, atol=1e-5)
    # at rest (no direction) no shift is made
    np.testing.assert_array_equal(stereo.cork_from_blob(cams, blob, 0.0 * u), blob)


def test_detection_rays_pass_through_the_points_seen_and_bound_their_depth():
    rng = np.random.default_rng(13)
    cams = make_rig("wide", (1280, 720), rng)
    xyz = _visible(cams, _points(rng, 40))
    n = len(xyz)
    frames = np.arange(n)[::-1]  # given out of order: the rays come in frame order
    dets = {}
    for name, cam in cams.items():
        area = np.pi / 4 * (0.08 * cam.f_px / cam.depth_m(xyz)) ** 2  # an 8 cm blob
        dets[name] = _det(frames, cam.project(xyz), area)
    rays = stereo.detection_rays(cams, dets["left"], dets["right"])
    assert len(rays) == 2 * n and np.all(np.diff(rays.frame) >= 0)
    point = xyz[n - 1 - rays.frame]  # frames were given reversed
    along = np.einsum("ij,ij->i", point - rays.origin_m, rays.dir_unit)
    off = np.linalg.norm(rays.origin_m + along[:, None] * rays.dir_unit - point, axis=1)
    assert off.max() < 1e-6  # through the point, through the lens distortion
    assert np.all((rays.min_depth_m < along) & (along < rays.max_depth_m))
    for k, name in enumerate(("left", "right")):
        mine = rays.camera == k
        assert np.allclose(rays.origin_m[mine], cams[name].centre_m)
        assert np.allclose(rays.sigma_rad[mine], stereo.StereoConfig().pixel_sigma_px
                           / cams[name].f_px)
    # the depth range is where the blob has a shuttle's size (3-25 cm)
    lo, hi = stereo.StereoConfig().blob_size_m
    size_near = stereo.blob_size_m(cams["left"], xyz[:1], dets["left"].area_px[-1:])
    depth = cams["left"].depth_m(xyz[:1])[0]
    assert rays.min_depth_m[rays.camera == 0][0] == pytest.approx(
        max(lo / size_near[0] * depth, 0.5), rel=1e-9)
    assert rays.max_depth_m[rays.camera == 0][0] == pytest.approx(hi / size_near[0] * depth,
                                                                  rel=1e-9)
    assert len(stereo.detection_rays(cams, _det([], np.zeros((0, 2))),
                                     _det([], np.zeros((0, 2))))) == 0
