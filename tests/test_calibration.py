"""Tests of Tsai calibration (hawkeye.calibration) and the calibrate / calibrate-board commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hawkeye import court
from hawkeye.calibration import (
    Intrinsics,
    TsaiConfig,
    calibrate_rig,
    calibrate_tsai,
    euler_zyx,
    nearest_tsai_kappa1,
)
from hawkeye.cli import app
from hawkeye.simulate import make_rig
from hawkeye.workspace import Landmarks, Rig

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
WILLSON = DATA / "tsai-willson-v3.0b3"
BOARD = DATA / "opencv-stereo-chessboard"
NOISE_PX = 0.3
DPY_MM = 0.023  # Willson's Photometrics Star I pixel pitch


def held_out_points() -> np.ndarray:
    """(N, 3) a floor grid over the court and points up to 3 m high (not landmarks)."""
    g = np.mgrid[-3.05:3.06:0.5, -6.7:6.71:0.5].reshape(2, -1).T
    layers = [np.column_stack([g[::3], np.full(len(g[::3]), z)]) for z in (1.0, 2.0, 3.0)]
    return np.vstack([np.column_stack([g, np.zeros(len(g))]), *layers])


def held_out_error_px(est, truth) -> np.ndarray:
    pts = held_out_points()
    seen = (truth.depth_m(pts) > 0) & truth.in_image(truth.project(pts))
    return np.linalg.norm(est.project(pts[seen]) - truth.project(pts[seen]), axis=1)


def noisy_landmarks(cam, rng, names=None):
    names, xyz = court.landmark_array(names)
    return names, xyz, cam.project(xyz) + rng.normal(0.0, NOISE_PX, (len(xyz), 2))


# --- Willson's reference data -------------------------------------------------------------


def willson(name: str):
    if not WILLSON.is_dir():
        pytest.skip("shared Willson data absent")
    d = np.loadtxt(WILLSON / f"{name}_cd.dat")
    pub = np.loadtxt(WILLSON / f"{name}_cpcc.dat")
    return d[:, :3] / 1000.0, d[:, 3:], pub


def run_willson(xyz, uv, optimiser: str):
    return calibrate_tsai(xyz, uv, (576, 576), principal_point_px=(258.0, 204.0),
                          pixel_pitch_mm=(DPY_MM, DPY_MM), config=TsaiConfig(optimiser=optimiser))


def willson_sse_mm2(cam, xyz, uv) -> float:
    """Willson's own objective: squared undistorted sensor-plane error (mm^2)."""
    pc = cam.to_camera(xyz)
    xd, yd = (uv[:, 0] - cam.cx) / cam.sx, uv[:, 1] - cam.cy
    k = 1.0 + cam.kappa1 * (xd * xd + yd * yd)
    ex = cam.f_px * pc[:, 0] / pc[:, 2] - xd * k
    ey = cam.f_px * pc[:, 1] / pc[:, 2] - yd * k
    return float(np.sum(ex * ex + ey * ey) * DPY_MM**2)


def published_camera(pub) -> tuple:
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("ZYX", pub[[16, 15, 14]]).as_matrix()
    from hawkeye.camera import CameraModel

    return CameraModel((576, 576), pub[9] / DPY_MM, pub[6], pub[7], R, pub[11:14] / 1000.0,
                       sx=pub[8], kappa1=pub[10] * DPY_MM**2)


def test_willson_noncoplanar_lmdif_matches_published():
    xyz, uv, pub = willson("ncc")
    r = run_willson(xyz, uv, "willson-lmdif")
    c = r.camera
    assert r.success and r.model == "non-coplanar" and not r.outliers
    assert abs(c.f_px * DPY_MM / pub[9] - 1) < 1e-3
    assert np.abs(c.T * 1000 - pub[11:14]).max() < 1.0
    assert np.abs(np.degrees(euler_zyx(c.R) - pub[14:17])).max() < 0.02
    assert abs(c.cx - pub[6]) < 1 and abs(c.cy - pub[7]) < 1
    assert abs(c.sx - pub[8]) < 1e-4


def test_willson_noncoplanar_converged_is_at_least_as_good_as_published():
    xyz, uv, pub = willson("ncc")
    r = run_willson(xyz, uv, "converged")
    c = r.camera
    # the converged least squares lies lower than Willson's early-stopped lmdif, in his metric
    assert willson_sse_mm2(c, xyz, uv) <= willson_sse_mm2(published_camera(pub), xyz, uv)
    # ... and differs only along the flat f-Tz valley
    assert abs(c.f_px * DPY_MM / pub[9] - 1) < 3e-3
    assert np.abs(c.T * 1000 - pub[11:14]).max() < 4.0
    assert abs(c.T[2] / (c.f_px * DPY_MM) * 1000 / (pub[13] / pub[9]) - 1) < 2e-4
    assert np.abs(np.degrees(euler_zyx(c.R) - pub[14:17])).max() < 0.02
    assert abs(c.cx - pub[6]) < 1 and abs(c.cy - pub[7]) < 1 and abs(c.sx - pub[8]) < 1e-4
    # Willson's basic calibration (nccal.log): f 68.168628 mm, Tz 1946.629897 mm
    assert abs(r.basic.f_px * DPY_MM / 68.168628 - 1) < 1e-3
    assert abs(r.basic.T[2] * 1000 - 1946.629897) < 2.0


@pytest.mark.parametrize("optimiser", ["converged", "willson-lmdif"])
def test_willson_coplanar(optimiser):
    xyz, uv, pub = willson("cc")
    r = run_willson(xyz, uv, optimiser)
    c = r.camera
    assert r.success and r.model == "coplanar" and c.sx == 1.0
    f_mm = c.f_px * DPY_MM
    assert abs((c.T[2] * 1000 / f_mm) / (pub[13] / pub[9]) - 1) < 1e-3
    assert abs(f_mm / pub[9] - 1) < 0.02
    assert np.abs(np.degrees(euler_zyx(c.R) - pub[14:17])).max() < 0.1
    # basic (ccal.log): f 220.222296 mm
    assert abs(r.basic.f_px * DPY_MM / 220.222296 - 1) < 2e-3


# --- simulated rigs ------------------------------------------------------------------------


@pytest.mark.parametrize("layout,seed", [("wide", 11), ("binocular", 12), ("wide", 13)])
def test_simulated_rig_accuracy_and_outlier(layout, seed):
    rng = np.random.default_rng(seed)
    for cam in make_rig(layout, (1280, 720), rng).values():
        names, xyz, uv = noisy_landmarks(cam, rng)
        bad = int(rng.integers(len(names)))
        ang = rng.uniform(0, 2 * np.pi)
        uv[bad] += 25.0 * np.array([np.cos(ang), np.sin(ang)])
        r = calibrate_tsai(xyz, uv, cam.image_size, names=names)
        assert r.success, r.reason
        assert r.outlier_names == (names[bad],)
        err = held_out_error_px(r.camera, cam)
        assert np.median(err) < 0.5 and err.max() < 2.5
        # centre within 4 sigma of the fit's own uncertainty (0.3 px noise gives 15-30 mm)
        d = np.abs(r.camera.centre_m - cam.centre_m)
        assert (d < 4 * r.centre_sigma_m + 1e-3).all() and np.linalg.norm(d) < 0.1
        assert abs(r.camera.rms_px - NOISE_PX * np.sqrt(2)) < 0.15
        assert r.residual_norm_px[bad] > 15.0


@pytest.mark.parametrize("landmark,offset_px", [
    ("right_post_top", (-25.0, 0.0)),  # one of only three off-floor points: stage 1 hinges on it
    ("near_right_doubles_corner", (0.0, -300.0)),  # gross, where distortion is largest
    ("far_centre_back", (60.0, 60.0)),
])
def test_single_gross_outlier_cannot_corrupt_the_fit(landmark, offset_px):
    rng = np.random.default_rng(51)
    for cam in make_rig("binocular", (1280, 720), rng).values():
        names, xyz, uv = noisy_landmarks(cam, rng)
        i = names.index(landmark)
        uv[i] = np.clip(uv[i] + offset_px, [0, 0], [1279, 719])
        r = calibrate_tsai(xyz, uv, cam.image_size, names=names)
        assert r.success and r.outlier_names == (landmark,), (r.reason, r.outlier_names)
        assert np.median(held_out_error_px(r.camera, cam)) < 0.5


def test_two_outliers_are_both_found():
    rng = np.random.default_rng(8)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    names, xyz, uv = noisy_landmarks(cam, rng)
    uv[3] += [20.0, 5.0]
    uv[20] += [-8.0, 40.0]
    r = calibrate_tsai(xyz, uv, cam.image_size, names=names)
    assert sorted(r.outliers) == [3, 20]


def test_noise_free_round_trip_is_exact():
    rng = np.random.default_rng(3)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    names, xyz = court.landmark_array()
    r = calibrate_tsai(xyz, cam.project(xyz), cam.image_size, names=names)
    assert r.camera.rms_px < 1e-5
    assert held_out_error_px(r.camera, cam).max() < 1e-3
    assert abs(r.camera.kappa1 / cam.kappa1 - 1) < 1e-4


def test_floor_only_landmarks_use_the_coplanar_model():
    rng = np.random.default_rng(4)
    cam = make_rig("binocular", (1280, 720), rng)["right"]
    floor = [lm.name for lm in court.LANDMARKS if lm.on_floor]
    names, xyz, uv = noisy_landmarks(cam, rng, floor)
    r = calibrate_tsai(xyz, uv, cam.image_size, names=names)
    assert r.success and r.model == "coplanar"
    assert np.median(held_out_error_px(r.camera, cam)) < 1.0


@pytest.mark.parametrize("extra", [["net_tape_centre"], ["left_post_top", "right_post_top"]])
def test_floor_plus_one_or_two_raised_landmarks(extra):
    rng = np.random.default_rng(6)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    floor = [lm.name for lm in court.LANDMARKS if lm.on_floor]
    names, xyz, uv = noisy_landmarks(cam, rng, floor + extra)
    r = calibrate_tsai(xyz, uv, cam.image_size, names=names)
    assert r.success and r.model == "non-coplanar" and r.outliers == ()
    assert np.median(held_out_error_px(r.camera, cam)) < 0.5


def test_fixed_intrinsics_fit_only_the_pose():
    rng = np.random.default_rng(5)
    cam = make_rig("wide", (1280, 720), rng)["right"]
    names, xyz, uv = noisy_landmarks(cam, rng)
    intr = Intrinsics(cam.image_size, cam.f_px, cam.cx, cam.cy, cam.sx, cam.kappa1)
    r = calibrate_tsai(xyz, uv, cam.image_size, names=names, intrinsics=intr)
    assert r.success and r.model == "fixed-intrinsics"
    assert (r.camera.f_px, r.camera.cx, r.camera.kappa1) == (cam.f_px, cam.cx, cam.kappa1)
    assert np.linalg.norm(r.camera.centre_m - cam.centre_m) < 0.03


def test_coplanar_landmarks_on_any_plane():
    """A board on a tilted wall: the plane is rotated to Z = 0 and the pose mapped back."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(9)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    g = np.mgrid[-2.0:2.01:0.5, 0:3.01:0.5].reshape(2, -1).T
    Q = Rotation.from_euler("xyz", [70.0, 10.0, 5.0], degrees=True).as_matrix()
    xyz = np.column_stack([g, np.zeros(len(g))]) @ Q.T + [0.3, 1.0, 1.0]
    xyz = xyz[cam.in_image(cam.project(xyz), margin_px=5)]
    assert len(xyz) > 20
    uv = cam.project(xyz) + rng.normal(0.0, NOISE_PX, (len(xyz), 2))
    r = calibrate_tsai(xyz, uv, cam.image_size)
    assert r.success and r.model == "coplanar"
    assert np.median(np.linalg.norm(r.camera.project(xyz) - cam.project(xyz), axis=1)) < 0.5


def test_seeded_intrinsics_are_refined():
    rng = np.random.default_rng(10)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    names, xyz, uv = noisy_landmarks(cam, rng)
    seed = Intrinsics(cam.image_size, cam.f_px * 1.05, cam.cx + 10, cam.cy - 8, 1.0, 0.0)
    r = calibrate_tsai(xyz, uv, cam.image_size, intrinsics=seed, fix_intrinsics=False)
    assert r.success and r.model == "non-coplanar" and r.camera.f_px != seed.f_px
    assert np.median(held_out_error_px(r.camera, cam)) < 0.5


def test_rig_without_rig_json_and_with_pixel_pitch(tmp_path):
    rig = write_rig(tmp_path / "a")
    rig.rig_json_path.unlink()
    rc = calibrate_rig(rig)  # size guessed from the pixels: 1280x720
    assert rc.cameras["left"].image_size == (1280, 720)
    rig = write_rig(tmp_path / "b")
    rig.write_rig_info({"image_size": [1280, 720], "pixel_pitch_mm": [0.003, 0.003]})
    c = calibrate_rig(rig).cameras["right"]
    assert c.extra["calibration"]["f_mm"] == pytest.approx(c.f_px * 0.003)


def test_failure_reasons_are_returned_not_raised():
    names, xyz = court.landmark_array()
    uv = np.full((len(xyz), 2), 100.0) + np.arange(len(xyz))[:, None]  # collinear pixels
    r = calibrate_tsai(xyz, uv, (1280, 720), names=names)
    assert not r.success and "collinear" in r.reason and r.camera is None
    r = calibrate_tsai(xyz[:4], uv[:4], (1280, 720), names=names[:4])
    assert not r.success and "at least" in r.reason


def test_nearest_kappa1_matches_small_opencv_distortion():
    K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    k1 = -0.005  # OpenCV: r_d = r_u (1 + k1 r_u^2), normalised; Tsai: r_u = r_d (1 + kappa r_d^2)
    kappa = nearest_tsai_kappa1(K, np.array([k1, 0, 0, 0, 0]), (1280, 720))
    assert kappa == pytest.approx(-k1 / 1000.0**2, rel=0.01)


# --- the rig and the CLI -------------------------------------------------------------------


def write_rig(path: Path, seed: int = 7, image_size=(1280, 720), mutate=None) -> Rig:
    rng = np.random.default_rng(seed)
    rig = Rig(path)
    for name, cam in make_rig("wide", image_size, rng).items():
        names, xyz, uv = noisy_landmarks(cam, rng)
        lm = Landmarks(tuple(names), xyz, uv)
        if mutate is not None:
            lm = mutate(name, lm)
        rig.write_landmarks(name, lm)
    rig.write_rig_info({"image_size": list(image_size)})
    return rig


def test_calibrate_command_writes_cameras_json(tmp_path):
    rig = write_rig(tmp_path / "calibration" / "r")
    res = CliRunner().invoke(app, ["calibrate", str(rig.path)])
    assert res.exit_code == 0, res.output
    assert "left:" in res.output and "worst:" in res.output and "epipolar" in res.output
    cams = rig.read_cameras()
    assert set(cams) == {"left", "right"} and cams["left"].rms_px < 1.0
    import json

    info = json.loads(rig.cameras_path.read_text())["rig"]
    assert info["epipolar_px"]["median"] < 1.0 and 7.0 < info["baseline_m"] < 10.5


def test_calibrate_rig_names_the_outlier(tmp_path):
    def click_wrong(name, lm):
        if name == "left":
            lm.uv_px[5] += [30.0, -10.0]
        return lm

    rc = calibrate_rig(write_rig(tmp_path / "r", mutate=click_wrong))
    assert rc.results["left"].outlier_names == (court.LANDMARKS[5].name,)
    assert rc.results["right"].outliers == ()
    assert court.LANDMARKS[5].name not in rc.info["epipolar_px"]["per_landmark"]


def test_calibrate_with_board_intrinsics_file(tmp_path):
    import json

    rng = np.random.default_rng(7)
    truth = make_rig("wide", (1280, 720), rng)
    rig = write_rig(tmp_path / "r", seed=7)
    c = truth["left"]
    board = {"image_size": [1280, 720], "f_px": c.f_px, "cx": c.cx, "cy": c.cy, "sx": 1.0,
             "kappa1": c.kappa1}
    (tmp_path / "board.json").write_text(json.dumps(board))
    res = CliRunner().invoke(app, ["calibrate", str(rig.path), "--intrinsics-left",
                                   str(tmp_path / "board.json")])
    assert res.exit_code == 0, res.output
    assert "fixed-intrinsics" in res.output
    assert rig.read_cameras()["left"].f_px == pytest.approx(c.f_px)


def _drop_to(n):
    def mutate(name, lm):
        return Landmarks(lm.names[:n], lm.xyz_m[:n], lm.uv_px[:n])
    return mutate


def _collinear(name, lm):
    keep = [i for i, n in enumerate(lm.names) if "centre" in n and "post" not in n]
    xyz = lm.xyz_m[keep].copy()
    xyz[:, 2] = 0.0
    return Landmarks(tuple(lm.names[i] for i in keep), xyz, lm.uv_px[keep])


def _repeat(name, lm):
    lm.xyz_m[3] = lm.xyz_m[2]
    return lm


def _outside(name, lm):
    lm.uv_px[0] = [1400.0, 100.0]
    return lm


def _mirror(name, lm):  # left and right swapped: the court would be behind the camera
    return Landmarks(lm.names, lm.xyz_m * np.array([-1.0, 1.0, 1.0]), lm.uv_px)


def _floor_mirror(name, lm):
    keep = [i for i, n in enumerate(lm.names) if "post" not in n and "tape" not in n]
    return _mirror(name, Landmarks(tuple(lm.names[i] for i in keep), lm.xyz_m[keep],
                                   lm.uv_px[keep]))


@pytest.mark.parametrize("mutate,needle", [
    (_drop_to(5), "at least"),
    (_collinear, "collinear"),
    (_repeat, "same court point"),
    (_outside, "outside"),
    (_mirror, "mirror"),
    (_floor_mirror, "behind"),
])
def test_bad_landmarks_exit_2_without_writing(tmp_path, mutate, needle):
    rig = write_rig(tmp_path / "r", mutate=mutate)
    res = CliRunner().invoke(app, ["calibrate", str(rig.path)])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "left.csv" in lines[0] and needle in lines[0], res.output
    assert not rig.cameras_path.exists()


@pytest.mark.parametrize("edit,needle", [
    (lambda p: p.write_text(p.read_text().replace(",u,", ",uu,")), "missing columns"),
    (lambda p: p.write_text(p.read_text().replace("\n", "\nx,nan,1,0,5,5\n", 1)), "NaN"),
    (lambda p: p.unlink(), "not found"),
])
def test_bad_files_exit_2_without_writing(tmp_path, edit, needle):
    rig = write_rig(tmp_path / "r")
    edit(rig.landmarks_path("right"))
    res = CliRunner().invoke(app, ["calibrate", str(rig.path)])
    assert res.exit_code == 2 and "right.csv" in res.output and needle in res.output, res.output
    assert not rig.cameras_path.exists()


# --- OpenCV's chessboard images -------------------------------------------------------------


def test_board_calibration_and_single_view_tsai(tmp_path):
    if not BOARD.is_dir():
        pytest.skip("shared chessboard data absent")
    lefts = sorted(BOARD.glob("left*.jpg"))
    out = tmp_path / "board.json"
    res = CliRunner().invoke(app, ["calibrate-board", *map(str, lefts), "--board", "9x6",
                                   "--square-mm", "25", "--out", str(out)])
    assert res.exit_code == 0, res.output
    from hawkeye.calibration import board_points_m, find_board_corners, read_intrinsics

    intr = read_intrinsics(out)
    assert abs(intr.f_px / 535.9157 - 1) < 0.01  # OpenCV's reference/left_intrinsics.yml
    assert intr.kappa1 > 0  # barrel
    corners, size = find_board_corners(lefts[0], (9, 6))
    r = calibrate_tsai(board_points_m((9, 6), 0.025), corners, size)
    assert r.success and r.model == "coplanar"
    assert abs(r.camera.f_px / 535.9157 - 1) < 0.1 and r.camera.rms_px < 1.0


def test_bad_rig_json_and_bad_board_images_exit_2(tmp_path):
    rig = write_rig(tmp_path / "r")
    rig.write_rig_info({"image_size": ["wide", 720]})
    res = CliRunner().invoke(app, ["calibrate", str(rig.path)])
    assert res.exit_code == 2 and "rig.json" in res.output and "image_size" in res.output
    assert not rig.cameras_path.exists()
    junk = tmp_path / "not_an_image.jpg"
    junk.write_text("hello")
    res = CliRunner().invoke(app, ["calibrate-board", str(junk), "--square-mm", "25"])
    assert res.exit_code == 2 and "not_an_image.jpg" in res.output and "cannot read" in res.output
    res = CliRunner().invoke(app, ["calibrate-board", str(junk), "--board", "nine"])
    assert res.exit_code == 2 and "--board" in res.output


CUBE = DATA / "bailus-tsai-stereo-cube"


@pytest.mark.skipif(not CUBE.is_dir(), reason="shared stereo cube absent")
def test_real_stereo_cube_calibrates_to_the_click_precision():
    """Bailey's real photo pair of a two-faced chessboard cube (26 hand-picked points): each
    camera fits to about the precision of a click (the author's own fit: mean 2.5 / 3.6 px),
    a point left out of both calibrations triangulates within a millimetre or so of where it
    is at 250 mm, and the camera centres agree with the author's to a few mm."""
    from hawkeye.benchmarks.calibration import CUBE_AUTHOR, CUBE_IMAGE, read_cube_points
    from hawkeye.stereo import refine_points, triangulate_linear

    xyz, uv_l, uv_r = read_cube_points(CUBE)

    def rig(keep):
        res = {s: calibrate_tsai(xyz[keep], uv[keep], CUBE_IMAGE)
               for s, uv in (("left", uv_l), ("right", uv_r))}
        assert all(r.success and r.model == "non-coplanar" for r in res.values())
        return {s: r.camera for s, r in res.items()}

    cams = rig(np.ones(len(xyz), bool))
    for side in ("left", "right"):
        assert cams[side].rms_px < 1.0
        author = -np.array(CUBE_AUTHOR[side][3]).T @ np.array(CUBE_AUTHOR[side][4])
        assert np.linalg.norm(1e3 * cams[side].centre_m * [1, -1, 1] - author) < 5.0
    err_mm = []
    for i in range(0, len(xyz), 3):
        c = rig(np.arange(len(xyz)) != i)
        p = refine_points(c, uv_l[i:i + 1], uv_r[i:i + 1],
                          triangulate_linear(c, uv_l[i:i + 1], uv_r[i:i + 1]))[0]
        err_mm.append(1e3 * np.linalg.norm(p[0] - xyz[i]))
    assert np.median(err_mm) < 1.0 and max(err_mm) < 3.0, err_mm


NYCU_CFG = DATA / "nycu-cv2024-badminton-2cam" / "2024-12-19_11-46-04" / "CameraReader_1.cfg"


@pytest.mark.skipif(not NYCU_CFG.exists(), reason="shared data not present")
def test_wide_angle_lens_gets_a_second_radial_term():
    """A real wide-angle lens (the NYCU rig's, converted to Tsai's model with kappa2): one
    radial term leaves pixels of error; the auto kappa2 brings the landmark RMS to the noise."""
    from hawkeye.interop import read_nycu_cfg

    truth = read_nycu_cfg(NYCU_CFG).camera
    names, xyz = court.landmark_array()
    uv = truth.project(xyz) + np.random.default_rng(11).normal(0, 0.3, (len(xyz), 2))
    one = calibrate_tsai(xyz, uv, truth.image_size, names=names,
                         config=TsaiConfig(fit_kappa2="never"))
    two = calibrate_tsai(xyz, uv, truth.image_size, names=names)
    assert one.camera.kappa2 == 0.0 and one.rms_px > 1.0
    assert two.camera.kappa2 == pytest.approx(truth.kappa2, rel=0.1)
    assert two.rms_px < 0.6  # 0.3 px noise per axis, 33 landmarks, ~14 parameters
    assert "kappa2" in two.camera.to_dict()


# --- landmarks of known precision (weighted least squares) ----------------------------------

PRECISE_PX = 0.02  # landmarks placed from the court lines (hawkeye.landmarks)


def mixed_landmarks(cam, rng):
    """Floor landmarks of PRECISE_PX noise carrying that sigma; raised ones clicked (0.3 px)."""
    names, xyz = court.landmark_array()
    floor = xyz[:, 2] == 0
    noise = np.where(floor, PRECISE_PX, NOISE_PX)[:, None]
    uv = cam.project(xyz) + rng.normal(0.0, 1.0, (len(xyz), 2)) * noise
    return names, xyz, uv, np.where(floor, PRECISE_PX, np.nan)


def test_precise_landmarks_weigh_more():
    floor = held_out_points()[:, 2] == 0
    total_w = total_p = 0.0
    for layout, seed in [("wide", 21), ("binocular", 22)]:
        rng = np.random.default_rng(seed)
        for cam in make_rig(layout, (1280, 720), rng).values():
            names, xyz, uv, sigma = mixed_landmarks(cam, rng)
            weighted = calibrate_tsai(xyz, uv, cam.image_size, names=names, sigma_px=sigma)
            plain = calibrate_tsai(xyz, uv, cam.image_size, names=names)
            assert weighted.success and plain.success and not weighted.outliers
            pts = held_out_points()[floor]
            seen = cam.in_image(cam.project(pts))
            err = np.linalg.norm(weighted.camera.project(pts[seen]) - cam.project(pts[seen]),
                                 axis=1)
            assert np.median(err) < 3 * PRECISE_PX  # the floor is fixed by the precise ones
            total_w += held_out_error_px(weighted.camera, cam).mean()
            total_p += held_out_error_px(plain.camera, cam).mean()
    # weights 1/sigma give the efficient estimate; equal weights let the clicks' noise into
    # the fit of the whole camera, off the floor most (measured: mean held-out error 0.33 px
    # weighted, 0.76 px plain over these 4 cameras)
    assert total_w < 0.7 * total_p


def test_a_precise_landmark_off_by_two_pixels_is_an_outlier():
    rng = np.random.default_rng(23)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    names, xyz, uv, sigma = mixed_landmarks(cam, rng)
    seen = [i for i in range(len(names)) if xyz[i, 2] == 0 and cam.in_image(uv[i])]
    bad = seen[len(seen) // 2]
    uv[bad] += [2.0, 0.0]  # a click's error, but 100 sigma of a line-placed landmark
    r = calibrate_tsai(xyz, uv, cam.image_size, names=names, sigma_px=sigma)
    assert r.success and r.outlier_names == (names[bad],)


def test_bootstrap_draws_each_landmarks_own_noise():
    from hawkeye.calibration import resample_camera

    rng = np.random.default_rng(24)
    cam = make_rig("wide", (1280, 720), rng)["right"]
    names, xyz, uv, sigma = mixed_landmarks(cam, rng)
    r = calibrate_tsai(xyz, uv, cam.image_size, names=names, sigma_px=sigma)
    samples, click_sigma = resample_camera(r, xyz, 24, np.random.default_rng(0), sigma_px=sigma)
    assert click_sigma >= TsaiConfig().click_sigma_px  # stated sigmas are never shrunk
    floor = xyz[:, 2] == 0
    spread = np.std([s.project(xyz) for s in samples], axis=0)  # (N, 2) px
    # a floor landmark moves by about its own sigma across the samples, not by a click's
    assert np.median(spread[floor]) < 2 * PRECISE_PX
    clicks_only, _ = resample_camera(calibrate_tsai(xyz, uv, cam.image_size, names=names),
                                     xyz, 24, np.random.default_rng(0))
    assert np.median(np.std([s.project(xyz) for s in clicks_only], axis=0)[floor]) > \
        3 * np.median(spread[floor])


def test_stated_sigmas_are_a_floor_for_the_fits_own_uncertainty():
    """Landmarks placed from a fitted model agree with a camera by construction: the centre's
    1-sigma must not shrink below what their stated sigmas give."""
    rng = np.random.default_rng(25)
    cam = make_rig("wide", (1280, 720), rng)["left"]
    names, xyz, _, sigma = mixed_landmarks(cam, rng)
    exact = cam.project(xyz)  # no noise at all: the residual variance is ~0
    r = calibrate_tsai(xyz, exact, cam.image_size, names=names, sigma_px=sigma)
    noisy = mixed_landmarks(cam, np.random.default_rng(26))[2]
    r_noisy = calibrate_tsai(xyz, noisy, cam.image_size, names=names, sigma_px=sigma)
    assert r.success and r_noisy.success
    # the same design and stated sigmas: the same order of uncertainty, not ~0
    ratio = np.linalg.norm(r.centre_sigma_m) / np.linalg.norm(r_noisy.centre_sigma_m)
    assert 0.5 < ratio < 2.0


# --- a principal point known beforehand (rig.json's principal_point_sigma_px) -------------


def _centre_errors_mm(pp_sigma_px: float | None, seeds=range(4)) -> tuple[np.ndarray, list]:
    """Camera-centre errors (mm) of clicked court landmarks (0.3 px) on simulated wide and
    binocular cameras, each given its principal point to pp_sigma_px (None: not given), and
    the fitted principal points' errors (px)."""
    errs, pp_errs = [], []
    for layout in ("wide", "binocular"):
        for seed in seeds:
            rng = np.random.default_rng(300 + seed)
            for truth in make_rig(layout, (1280, 720), rng).values():
                names, xyz, uv = noisy_landmarks(truth, rng)
                kw = {}
                if pp_sigma_px is not None:
                    kw = dict(principal_point_px=tuple(np.array([truth.cx, truth.cy])
                                                       + rng.normal(0, pp_sigma_px, 2)),
                              config=TsaiConfig(principal_point_sigma_px=pp_sigma_px))
                cam = calibrate_tsai(xyz, uv, truth.image_size, names=names, **kw).camera
                errs.append(1e3 * np.linalg.norm(cam.centre_m - truth.centre_m))
                pp_errs.append(np.hypot(cam.cx - truth.cx, cam.cy - truth.cy))
    return np.array(errs), pp_errs


def test_a_principal_point_known_to_a_pixel_pins_the_camera_centre():
    """Court landmarks, nearly one plane, leave the principal point loose, and the camera
    centre with it (the fit's own sigma 29-62 mm). Given to 1 px, the principal point stays
    within 3 px of the truth (the prior's 1 px, per axis, combined with the landmarks'), and
    the centre errors shrink: their RMS over 16 cameras to under 0.6 of the free fit's."""
    free, _ = _centre_errors_mm(None)
    given, pp_errs = _centre_errors_mm(1.0)
    assert max(pp_errs) < 3.0 * np.sqrt(2)
    assert np.sqrt(np.mean(given**2)) < 0.6 * np.sqrt(np.mean(free**2)), (given, free)


def test_a_principal_point_prior_does_not_move_what_the_landmarks_fix():
    """Willson's non-coplanar target determines the principal point to under a pixel: a
    prior at 3 px moves the converged fit towards it by under a tenth of the way (the pull
    is the landmarks' variance over the sum of theirs and the prior's), and the fit still
    matches the published Cx, Cy within 1 px, although the prior is 4 and 16 px away."""
    xyz, uv, pub = willson("ncc")
    free = run_willson(xyz, uv, "converged").camera
    r = calibrate_tsai(xyz, uv, (576, 576), principal_point_px=(258.0 + 8.0, 204.0 - 8.0),
                       pixel_pitch_mm=(DPY_MM, DPY_MM),
                       config=TsaiConfig(principal_point_sigma_px=3.0))
    c = r.camera
    assert abs(c.cx - free.cx) < 0.1 * abs(266.0 - free.cx)
    assert abs(c.cy - free.cy) < 0.1 * abs(196.0 - free.cy)
    assert abs(c.cx - pub[6]) < 1 and abs(c.cy - pub[7]) < 1
    assert r.principal_point_prior_px == (266.0, 196.0)


def test_rig_json_principal_point_sigma(tmp_path):
    """rig.json's principal_point_sigma_px reaches the fit and its bootstrap (the samples'
    principal points spread no wider than the prior allows); one without a principal point,
    or not a positive number, is a one-line error naming rig.json, exit 2, nothing
    written."""
    rig = write_rig(tmp_path / "ok")
    truth = make_rig("wide", (1280, 720), np.random.default_rng(7))["left"]
    rig.write_rig_info({"image_size": [1280, 720], "principal_point_px": [truth.cx, truth.cy],
                        "principal_point_sigma_px": 1.0})
    res = CliRunner().invoke(app, ["calibrate", str(rig.path)])
    assert res.exit_code == 0, res.output
    data = json.loads(rig.cameras_path.read_text())["uncertainty"]
    assert data["layout"][:4] == ["rvec", "T", "f_px", "cx"]
    cx = np.array(data["samples"]["left"])[:, 3 + 3 + 1]  # after rvec (3), T (3), f_px
    assert 0.2 < np.std(cx) < 1.5
    for info, needle in (({"principal_point_sigma_px": 1.0}, "without principal_point_px"),
                         ({"principal_point_px": [640, 360], "principal_point_sigma_px": -1},
                          "positive number")):
        bad = write_rig(tmp_path / needle.split()[0])
        bad.write_rig_info({"image_size": [1280, 720], **info})
        res = CliRunner().invoke(app, ["calibrate", str(bad.path)])
        assert res.exit_code == 2 and "rig.json" in res.output and needle in res.output
        assert not bad.cameras_path.exists()
