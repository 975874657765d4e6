"""``hawkeye bench calibration``: Tsai calibration against published and OpenCV figures.

1. Reg Willson's reference data (non-coplanar ncc_cd.dat, coplanar cc_cd.dat): our converged
   least squares, our reproduction of Willson's lmdif stopping rule, his published results, and
   OpenCV's ``calibrateCamera`` on the same points.
2. OpenCV's chessboard images: Tsai (coplanar) on every single view vs OpenCV's reference
   intrinsics, and the stereo baseline from each left/right pair vs the PROVENANCE figure.
3. Bailey's real stereo photo pair of a two-faced chessboard cube (26 hand-picked points seen
   by both cameras): each camera by Tsai (non-coplanar), then the rig's leave-one-out 3D
   error (both cameras calibrated without a point, the point triangulated), beside OpenCV
   ``calibrateCamera`` and the author's published result.
4. Simulated rigs (``hawkeye.simulate.make_rig``, 0.3 px landmark noise, several seeds):
   held-out reprojection error and camera-centre error vs the true camera, a planted 25 px
   outlier, beside OpenCV ``calibrateCamera`` and ``solvePnP`` with the true intrinsics.
5. The same rigs as the product calibrates them: each camera's view of the simulator's hall
   rendered (``hawkeye.render``, Tsai lens), the floor landmarks and points on the net tape
   found from the court lines and the tape (``hawkeye.landmarks``, started from the noisy
   floor clicks), the net posts kept as 0.3 px clicks; ours (weighted by each landmark's
   sigma) beside OpenCV ``calibrateCamera`` on the same landmarks.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from hawkeye import court
from hawkeye.calibration import (
    Intrinsics,
    TsaiConfig,
    board_points_m,
    calibrate_board,
    calibrate_tsai,
    euler_zyx,
    find_board_corners,
    nearest_tsai_kappa1,
)
from hawkeye.camera import CameraModel

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
WILLSON = DATA / "tsai-willson-v3.0b3"
BOARD = DATA / "opencv-stereo-chessboard"
CUBE = DATA / "bailus-tsai-stereo-cube"
CUBE_IMAGE = (3000, 3000)  # config.json: the photos padded to square
# the author's published result (reference_output.txt): per camera mean / max error over the
# 26 points (px), f (mm), R and T (world to camera, mm)
CUBE_PIXEL_MM = 1.096e-3
CUBE_AUTHOR = {
    "left": (2.508, 11.52, 1.8946,
             [[0.757959554442581, 0.016940859365460165, -0.6520815294985465],
              [-0.015973850588773823, 0.9998449658865362, 0.007408123157640411],
              [0.6521059345892902, 0.004801195196088, 0.7581126556113659]],
             [-22.11017515, 56.02545786, -243.47114396]),
    "right": (3.577, 13.52, 1.9319,
              [[0.7351430573548834, 0.023898275940176034, -0.6774906328725155],
               [-0.03532181420481261, 0.9993712590114392, -0.0030750777504884087],
               [0.6769911776856439, 0.02619082031892193, 0.7355249732448428]],
              [9.60452172, 63.09430007, -244.05432333]),
}
DPY_MM = 0.023
NOISE_PX = 0.3
OUTLIER_PX = 25.0
# how well rig.json's principal point is known in the rows that give one (1-sigma per
# axis). Not a chessboard's as such: on OpenCV's own board images two lens models put
# it 14 px apart (PROVENANCE); 1 px is a principal point known to that precision.
PP_SIGMA_PX = 1.0
REF_F_PX = 535.91573396163199  # reference/left_intrinsics.yml
REF_BASELINE_MM = 3.3449 * 25.0  # PROVENANCE: |T| = 3.3449 squares, 25 mm squares
REF_REL_ROT_DEG = float(np.degrees(np.linalg.norm([0.00029, 0.00352, -0.00413])))
OPENCV_K1_ONLY = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
OPENCV_K1_K2 = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3


def run(quick: bool = False) -> None:
    t0 = time.perf_counter()
    if WILLSON.is_dir():
        _willson("ncc", "non-coplanar, 300 points")
        _willson("cc", "coplanar, 100 points")
    else:
        print(f"(skipped Willson: {WILLSON} absent)")
    if BOARD.is_dir():
        _chessboard()
    else:
        print(f"(skipped chessboard: {BOARD} absent)")
    if CUBE.is_dir():
        _cube()
    else:
        print(f"(skipped the stereo cube: {CUBE} absent)")
    _simulated(seeds=range(3) if quick else range(10))
    _simulated_from_lines(seeds=range(2) if quick else range(10))
    print(f"\nbench calibration: {time.perf_counter() - t0:.1f} s")


# --- 1. Willson ----------------------------------------------------------------------------


def _willson_row(cam: CameraModel) -> dict:
    ang = np.degrees(euler_zyx(cam.R))
    f_mm = cam.f_px * DPY_MM
    return {"f mm": f_mm, "Tx mm": cam.T[0] * 1e3, "Ty mm": cam.T[1] * 1e3,
            "Tz mm": cam.T[2] * 1e3, "Rx deg": ang[0], "Ry deg": ang[1], "Rz deg": ang[2],
            "Cx px": cam.cx, "Cy px": cam.cy, "sx": cam.sx,
            "kappa1 1/mm2": cam.kappa1 / DPY_MM**2, "Tz/f": cam.T[2] * 1e3 / f_mm}


def _published(pub: np.ndarray) -> CameraModel:
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("ZYX", pub[[16, 15, 14]]).as_matrix()
    return CameraModel((576, 576), pub[9] / DPY_MM, pub[6], pub[7], R, pub[11:14] / 1e3,
                       sx=pub[8], kappa1=pub[10] * DPY_MM**2)


def _opencv_single_view(xyz: np.ndarray, uv: np.ndarray, size: tuple[int, int],
                        K0: np.ndarray, planar: bool) -> CameraModel | None:
    """cv2.calibrateCamera on one view, k1 only, seeded with K0; as a Tsai-like CameraModel."""
    flags = OPENCV_K1_ONLY | cv2.CALIB_USE_INTRINSIC_GUESS
    if planar:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    try:
        _, K, dist, rv, tv = cv2.calibrateCamera(
            [xyz.astype(np.float32)], [uv.astype(np.float32)], size, K0.copy(), None,
            flags=flags)
    except cv2.error:
        return None
    R = cv2.Rodrigues(rv[0])[0]
    cam = CameraModel(size, K[1, 1], K[0, 2], K[1, 2], R, tv[0].ravel(), sx=K[0, 0] / K[1, 1],
                      kappa1=nearest_tsai_kappa1(K, dist, size))
    return cam if np.isfinite(cam.f_px) else None


def _mean_err_px(cam: CameraModel | None, xyz: np.ndarray, uv: np.ndarray) -> float:
    if cam is None:
        return float("nan")
    return float(np.mean(np.linalg.norm(cam.project(xyz) - uv, axis=1)))


def _willson(name: str, what: str) -> None:
    d = np.loadtxt(WILLSON / f"{name}_cd.dat")
    xyz, uv = d[:, :3] / 1e3, d[:, 3:]
    pub = _published(np.loadtxt(WILLSON / f"{name}_cpcc.dat"))
    kw = dict(principal_point_px=(258.0, 204.0), pixel_pitch_mm=(DPY_MM, DPY_MM))
    conv = calibrate_tsai(xyz, uv, (576, 576), **kw)
    lm = calibrate_tsai(xyz, uv, (576, 576), config=TsaiConfig(optimiser="willson-lmdif"), **kw)
    f0 = conv.linear.f_px
    K0 = np.array([[f0, 0, 258.0], [0, f0, 204.0], [0, 0, 1]])
    ocv = _opencv_single_view(xyz, uv, (576, 576), K0, planar=name == "cc")
    cols = {"published full": pub, "ours converged": conv.camera,
            "ours Willson-lmdif": lm.camera, "OpenCV calib.": ocv}
    rows = {k: _willson_row(c) if c is not None else None for k, c in cols.items()}
    print(f"\n== Willson {name}_cd.dat ({what}); OpenCV seeded with Tsai's linear f ==")
    print(f"{'':14s}" + "".join(f"{k:>20s}" for k in cols))
    for key in rows["published full"]:
        vals = [r[key] if r else float("nan") for r in rows.values()]
        fmt = "{:20.4e}" if "kappa" in key else ("{:20.6f}" if key == "sx" else "{:20.4f}")
        print(f"{key:14s}" + "".join(fmt.format(v) for v in vals))
    errs = [_mean_err_px(c, xyz, uv) for c in cols.values()]
    print(f"{'mean err px':14s}" + "".join(f"{e:20.6f}" for e in errs))
    p, c, w = rows["published full"], rows["ours converged"], rows["ours Willson-lmdif"]
    for lab, r in (("converged", c), ("Willson-lmdif", w)):
        dT = max(abs(r[k] - p[k]) for k in ("Tx mm", "Ty mm", "Tz mm"))
        dA = max(abs(r[k] - p[k]) for k in ("Rx deg", "Ry deg", "Rz deg"))
        print(f"  ours {lab:14s} vs published: f {100 * (r['f mm'] / p['f mm'] - 1):+.3f} %, "
              f"T max {dT:.2f} mm, angles max {dA:.4f} deg, Cx {r['Cx px'] - p['Cx px']:+.2f} "
              f"Cy {r['Cy px'] - p['Cy px']:+.2f} px, sx {r['sx'] - p['sx']:+.1e}, "
              f"Tz/f {100 * (r['Tz/f'] / p['Tz/f'] - 1):+.4f} %")
    basic_pub = {"ncc": (68.168628, 1946.629897), "cc": (220.222296, 5375.732834)}[name]
    b = conv.basic
    print(f"  basic Tsai (f, Tz, kappa1): ours f {b.f_px * DPY_MM:.4f} mm, "
          f"Tz {b.T[2] * 1e3:.3f} mm; published f {basic_pub[0]:.4f} mm, "
          f"Tz {basic_pub[1]:.3f} mm")


# --- 2. chessboard -------------------------------------------------------------------------


def _board_views(side: str) -> dict[str, tuple[np.ndarray, tuple[int, int]]]:
    out = {}
    for p in sorted(BOARD.glob(f"{side}*.jpg")):
        found = find_board_corners(p, (9, 6))
        if found is not None:
            out[p.stem[len(side):]] = found
    return out


def _chessboard() -> None:
    obj = board_points_m((9, 6), 0.025)
    views = {s: _board_views(s) for s in ("left", "right")}
    print("\n== OpenCV chessboard images (9x6, 25 mm), single views ==")
    ours, ocv = {}, {}
    for side in ("left", "right"):
        for num, (uv, size) in views[side].items():
            r = calibrate_tsai(obj, uv, size)
            ours[side, num] = r.camera if r.success else None
            w, h = size
            K0 = np.array([[w, 0, (w - 1) / 2], [0, w, (h - 1) / 2], [0, 0, 1.0]])
            ocv[side, num] = _opencv_single_view(obj, uv, size, K0, planar=True)
    f_ours = [c.f_px for (s, _), c in ours.items() if s == "left" and c is not None]
    f_ocv = [c.f_px for (s, _), c in ocv.items() if s == "left" and c is not None]
    print(f"left f per view, Tsai : {' '.join(f'{f:.0f}' for f in f_ours)}")
    print(f"left f per view, OpenCV: {' '.join(f'{f:.0f}' for f in f_ocv)}")
    for lab, fs in (("Tsai single view", f_ours), ("OpenCV single view", f_ocv)):
        med = float(np.median(fs))
        print(f"  {lab:20s} median f {med:.1f} px ({100 * (med / REF_F_PX - 1):+.2f} % vs "
              f"OpenCV reference {REF_F_PX:.1f} px, {len(fs)} views)")
    boards = {s: calibrate_board(sorted(BOARD.glob(f"{s}*.jpg")), (9, 6), 25.0)
              for s in ("left", "right")}
    bl = boards["left"]
    print(f"  board (13 views, Zhang/OpenCV): f {bl.intrinsics.f_px:.1f} px "
          f"({100 * (bl.intrinsics.f_px / REF_F_PX - 1):+.2f} %), RMS {bl.rms_px:.3f} px, "
          f"Tsai kappa1 {bl.intrinsics.kappa1:.3e}/px^2")
    _baselines(obj, views, ours, ocv, {s: b.intrinsics for s, b in boards.items()}, boards)


def _baselines(obj, views, ours, ocv, intr: dict[str, Intrinsics], boards) -> None:
    pairs = sorted(set(views["left"]) & set(views["right"]))
    fixed = {}
    for side in ("left", "right"):
        for num in pairs:
            uv, size = views[side][num]
            r = calibrate_tsai(obj, uv, size, intrinsics=intr[side])
            fixed[side, num] = r.camera if r.success else None
    pnp = {}
    for side, b in boards.items():
        for num in pairs:
            uv, _ = views[side][num]
            ok, rv, tv = cv2.solvePnP(obj, uv, b.camera_matrix, b.dist_coeffs)
            pnp[side, num] = CameraModel((640, 480), 1.0, 0.0, 0.0, cv2.Rodrigues(rv)[0],
                                         tv.ravel()) if ok else None

    def relative(cams, num) -> tuple[float, float]:
        a, b = cams.get(("left", num)), cams.get(("right", num))
        if a is None or b is None:
            return float("nan"), float("nan")
        ang = np.degrees(np.arccos(np.clip((np.trace(b.R @ a.R.T) - 1) / 2, -1, 1)))
        return 1e3 * float(np.linalg.norm(a.centre_m - b.centre_m)), float(ang)

    print(f"stereo pairs: baseline mm (PROVENANCE: {REF_BASELINE_MM:.1f} mm) and relative "
          f"rotation deg (PROVENANCE: {REF_REL_ROT_DEG:.2f} deg)")
    table = {"Tsai single view": ours, "Tsai, board intrinsics": fixed,
             "OpenCV single view": ocv, "OpenCV solvePnP, board K": pnp}
    for lab, cams in table.items():
        rel = np.array([relative(cams, n) for n in pairs])
        med, rot = float(np.nanmedian(rel[:, 0])), float(np.nanmedian(rel[:, 1]))
        print(f"  {lab:26s} median {med:6.1f} mm ({100 * (med / REF_BASELINE_MM - 1):+.2f} %), "
              f"rotation {rot:.2f} deg;  per pair: {' '.join(f'{v:.0f}' for v in rel[:, 0])}")


# --- 3. the real stereo cube ----------------------------------------------------------------


def read_cube_points(folder: Path = CUBE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bailey's cube: (26, 3) world points (metres), (26, 2) left and right pixels.

    The author's world frame is left-handed (his f comes out negative), so its y is negated
    here: a right-handed frame in which no distance changes.
    """
    a = np.loadtxt(folder / "points.csv", delimiter=",", ndmin=2)
    return a[:, :3] * np.array([1e-3, -1e-3, 1e-3]), a[:, 3:5], a[:, 5:7]


def _opencv_cube_camera(xyz: np.ndarray, uv: np.ndarray, k2: bool) -> _OpenCVCam | None:
    """calibrateCamera (k1, or k1 and k2; square pixels) seeded with f = width, centre."""
    return _opencv_calibrate(xyz, uv, CUBE_IMAGE, OPENCV_K1_K2 if k2 else OPENCV_K1_ONLY)


def _triangulate_opencv(cams: dict, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
    """cv2.triangulatePoints on undistorted normalised pixels of two _OpenCVCam."""
    x = [cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(float), c.K, c.dist).reshape(-1, 2).T
         for c, uv in ((cams["left"], uv_l), (cams["right"], uv_r))]
    P = [np.hstack([cv2.Rodrigues(c.rv)[0], c.tv.reshape(3, 1)])
         for c in (cams["left"], cams["right"])]
    X = cv2.triangulatePoints(P[0], P[1], x[0], x[1])
    return (X[:3] / X[3]).T


def _cube_rig(method: str, xyz, uv_l, uv_r) -> dict | None:
    if method == "ours":
        cams = {side: calibrate_tsai(xyz, uv, CUBE_IMAGE).camera
                for side, uv in (("left", uv_l), ("right", uv_r))}
    else:
        cams = {side: _opencv_cube_camera(xyz, uv, method == "opencv k1 k2")
                for side, uv in (("left", uv_l), ("right", uv_r))}
    return None if any(c is None for c in cams.values()) else cams


def _cube_point(method: str, cams: dict, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
    from hawkeye.stereo import refine_points, triangulate_linear

    if method == "ours":
        return refine_points(cams, uv_l, uv_r, triangulate_linear(cams, uv_l, uv_r))[0]
    return _triangulate_opencv(cams, uv_l, uv_r)


def _cube_leave_one_out_mm(method: str, xyz, uv_l, uv_r) -> np.ndarray:
    """(N,) 3D error (mm) of each point triangulated by a rig calibrated without it."""
    err = np.full(len(xyz), np.nan)
    for i in range(len(xyz)):
        rest = np.arange(len(xyz)) != i
        cams = _cube_rig(method, xyz[rest], uv_l[rest], uv_r[rest])
        if cams is not None:
            p = _cube_point(method, cams, uv_l[i:i + 1], uv_r[i:i + 1])
            err[i] = 1e3 * float(np.linalg.norm(p[0] - xyz[i]))
    return err


def _cube() -> None:
    xyz, uv_l, uv_r = read_cube_points()
    print(f"\n== Bailey's stereo cube: a real photo pair, {len(xyz)} hand-picked points on two "
          "faces (non-coplanar), 3000x3000 px; OpenCV seeded with f = width, square pixels ==")
    print(f"{'':24s}{'left rms / max px':>20s}{'right rms / max px':>20s}{'f L / R mm':>16s}"
          f"{'centres mm':>12s}{'leave-one-out 3D mm (median / max)':>38s}")
    for method, label in (("ours", "Tsai (ours)"), ("opencv k1", "OpenCV calib., k1"),
                          ("opencv k1 k2", "OpenCV calib., k1 k2")):
        cams = _cube_rig(method, xyz, uv_l, uv_r)
        if cams is None:
            print(f"{label:24s} failed")
            continue
        errs = [np.linalg.norm(cams[s].project(xyz) - uv, axis=1)
                for s, uv in (("left", uv_l), ("right", uv_r))]
        f_mm = [CUBE_PIXEL_MM * (c.f_px if method == "ours" else c.K[1, 1])
                for c in cams.values()]
        loo = _cube_leave_one_out_mm(method, xyz, uv_l, uv_r)
        apart = 1e3 * np.linalg.norm(cams["left"].centre_m - cams["right"].centre_m)
        cells = "".join(f"{np.sqrt(np.mean(e**2)):10.2f} /{e.max():8.2f}" for e in errs)
        print(f"{label:24s}{cells}{f_mm[0]:9.3f} /{f_mm[1]:5.3f}{apart:12.1f}"
              f"{np.nanmedian(loo):26.2f} /{np.nanmax(loo):8.2f}")
    centres = {s: -np.array(a[3]).T @ np.array(a[4]) for s, a in CUBE_AUTHOR.items()}
    a_l, a_r = CUBE_AUTHOR["left"], CUBE_AUTHOR["right"]
    print(f"{'the author (published)':24s}{'mean ' + f'{a_l[0]:.2f} /{a_l[1]:8.2f}':>20s}"
          f"{'mean ' + f'{a_r[0]:.2f} /{a_r[1]:8.2f}':>20s}{a_l[2]:9.3f} /{a_r[2]:5.3f}"
          f"{np.linalg.norm(centres['left'] - centres['right']):12.1f}")
    ours = _cube_rig("ours", xyz, uv_l, uv_r)
    flip = np.array([1.0, -1.0, 1.0])  # into the author's (left-handed) world frame
    moved = [np.linalg.norm(1e3 * ours[s].centre_m * flip - centres[s]) for s in centres]
    print(f"  our camera centres are {moved[0]:.1f} / {moved[1]:.1f} mm from the author's "
          "(his printed 'baseline', 32.5 mm, is |T_left - T_right|, not the centres' distance)")


# --- 4. simulated rigs ----------------------------------------------------------------------


def _held_out_points() -> np.ndarray:
    g = np.mgrid[-3.05:3.06:0.5, -6.7:6.71:0.5].reshape(2, -1).T
    layers = [np.column_stack([g[::3], np.full(len(g[::3]), z)]) for z in (1.0, 2.0, 3.0)]
    return np.vstack([np.column_stack([g, np.zeros(len(g))]), *layers])


class _OpenCVCam:
    """A camera fitted by OpenCV (K, dist, rvec, tvec) with project() and centre_m."""

    def __init__(self, K, dist, rv, tv):
        self.K, self.dist, self.rv, self.tv = K, dist, rv, tv
        self.centre_m = -cv2.Rodrigues(rv)[0].T @ tv.ravel()

    def project(self, xyz):
        return cv2.projectPoints(xyz, self.rv, self.tv, self.K, self.dist)[0].reshape(-1, 2)


def _opencv_calibrate(xyz, uv, size, distortion_flags: int = OPENCV_K1_ONLY,
                      principal_point=None):
    """calibrateCamera on one view, square pixels, seeded with f = image width and the
    image centre; the lens terms as distortion_flags allow. ``principal_point``: (cx, cy)
    held fixed there (CALIB_FIX_PRINCIPAL_POINT)."""
    w, h = size
    cx, cy = ((w - 1) / 2, (h - 1) / 2) if principal_point is None else principal_point
    K0 = np.array([[float(w), 0, cx], [0, float(w), cy], [0, 0, 1]])
    flags = distortion_flags | cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO
    if principal_point is not None:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    try:
        _, K, d, rv, tv = cv2.calibrateCamera([xyz.astype(np.float32)],
                                              [uv.astype(np.float32)], size, K0, None,
                                              flags=flags)
    except cv2.error:
        return None
    return _OpenCVCam(K, d, rv[0], tv[0])


def _opencv_pnp_true_k(xyz, uv, truth: CameraModel) -> CameraModel | None:
    """solvePnP on the undistorted pixels with the true intrinsics, as a Tsai camera."""
    ok, rv, tv = cv2.solvePnP(xyz, truth.undistort(uv), truth.K, None)
    if not ok:
        return None
    return CameraModel(truth.image_size, truth.f_px, truth.cx, truth.cy,
                       cv2.Rodrigues(rv)[0], tv.ravel(), sx=truth.sx, kappa1=truth.kappa1)


class _BrownTruth:
    """A true camera whose lens is Brown-Conrady (OpenCV k1, k2, p1, p2), not Tsai's model:
    barrel of 2-4 % at the image corner, a small k2, decentring of a few 1e-4."""

    def __init__(self, cam: CameraModel, rng: np.random.Generator):
        w, h = cam.image_size
        rc2 = ((w / 2) ** 2 + (h / 2) ** 2) / cam.f_px**2
        k1 = -rng.uniform(0.02, 0.04) / rc2
        k2 = rng.uniform(-0.3, 0.3) * abs(k1) / rc2
        self.dist = np.array([k1, k2, *rng.uniform(-4e-4, 4e-4, 2), 0.0])
        self.cam, self.image_size, self.centre_m = cam, cam.image_size, cam.centre_m
        self.rv = cv2.Rodrigues(cam.R)[0]

    def project(self, xyz: np.ndarray) -> np.ndarray:
        return cv2.projectPoints(np.asarray(xyz, float), self.rv, self.cam.T, self.cam.K,
                                 self.dist)[0].reshape(-1, 2)

    def depth_m(self, xyz):
        return self.cam.depth_m(xyz)

    def in_image(self, uv):
        return self.cam.in_image(uv)


def _score(cam, truth: CameraModel, pts: np.ndarray) -> tuple[float, float, float]:
    """Held-out raw-pixel error median, max (px) and camera-centre error (mm)."""
    if cam is None:
        return float("nan"), float("nan"), float("nan")
    seen = (truth.depth_m(pts) > 0) & truth.in_image(truth.project(pts))
    e = np.linalg.norm(cam.project(pts[seen]) - truth.project(pts[seen]), axis=1)
    dc = 1e3 * float(np.linalg.norm(cam.centre_m - truth.centre_m))
    return float(np.median(e)), float(e.max()), dc


def _print_scores(stats: dict[tuple[str, str], list]) -> None:
    """One row per (layout, method): median / worst over the cameras of the held-out median
    and max (px) and the centre error (mm), and the share that passes all three."""
    print(f"{'layout':10s}{'method':26s}{'median px':>22s}{'max px':>22s}{'centre mm':>22s}"
          f"{'  pass':>8s}")
    print(f"{'':36s}{'(median / worst)':>22s}{'(median / worst)':>22s}{'(median / worst)':>22s}")
    for (layout, lab), v in stats.items():
        a = np.array(v, float)
        ok = np.mean((a[:, 0] <= 0.5) & (a[:, 1] <= 1.5) & (a[:, 2] <= 30.0))
        cells = "".join(f"{np.nanmedian(a[:, i]):11.2f} /{np.nanmax(a[:, i]):8.2f}"
                        for i in range(3))
        print(f"{layout:10s}{lab:26s}{cells}{100 * ok:7.0f}%")


def _simulated(seeds) -> None:
    from hawkeye.simulate import make_rig

    names, xyz = court.landmark_array()
    pts = _held_out_points()
    print(f"\n== simulated rigs, 1280x720, {len(names)} court landmarks, {NOISE_PX} px noise, "
          f"seeds {seeds.start}..{seeds.stop - 1}; held-out: floor grid + points to 3 m ==")
    print("per camera: held-out reprojection median / max px, camera centre error mm; OpenCV "
          "fits k1 only, seeded with f = image width; 'Brown lens': true lens not Tsai's model")
    stats: dict[str, list] = {}
    named = total = 0
    for layout in ("wide", "binocular"):
        for seed in seeds:
            rng = np.random.default_rng(1000 + seed)
            pp_rng = np.random.default_rng(5000 + seed)  # apart: the other rows' draws stay
            for truth in make_rig(layout, (1280, 720), rng).values():
                uv = truth.project(xyz) + rng.normal(0.0, NOISE_PX, (len(xyz), 2))
                bad = int(rng.integers(len(xyz)))
                ang = rng.uniform(0, 2 * np.pi)
                uv_out = uv.copy()
                uv_out[bad] += OUTLIER_PX * np.array([np.cos(ang), np.sin(ang)])
                r = calibrate_tsai(xyz, uv, truth.image_size, names=names)
                ro = calibrate_tsai(xyz, uv_out, truth.image_size, names=names)
                named += ro.outlier_names == (names[bad],)
                total += 1
                known = Intrinsics(truth.image_size, truth.f_px, truth.cx, truth.cy, truth.sx,
                                   truth.kappa1)
                rk = calibrate_tsai(xyz, uv, truth.image_size, intrinsics=known)
                # rig.json's principal point, known to PP_SIGMA_PX
                pp = tuple(np.array([truth.cx, truth.cy]) + pp_rng.normal(0.0, PP_SIGMA_PX, 2))
                rp = calibrate_tsai(xyz, uv, truth.image_size, names=names,
                                    principal_point_px=pp,
                                    config=TsaiConfig(principal_point_sigma_px=PP_SIGMA_PX))
                rows = {
                    "Tsai (ours)": r.camera,
                    "Tsai, true intrinsics": rk.camera,
                    f"Tsai, pp given +-{PP_SIGMA_PX:g} px": rp.camera,
                    "Tsai, 25 px outlier": ro.camera,
                    "OpenCV calibrateCamera": _opencv_calibrate(xyz, uv, truth.image_size),
                    "OpenCV calib., outlier": _opencv_calibrate(xyz, uv_out, truth.image_size),
                    "OpenCV calib., pp fixed": _opencv_calibrate(xyz, uv, truth.image_size,
                                                                 principal_point=pp),
                    "OpenCV solvePnP true K": _opencv_pnp_true_k(xyz, uv, truth),
                }
                for lab, cam in rows.items():
                    stats.setdefault((layout, lab), []).append(_score(cam, truth, pts))
                brown = _BrownTruth(truth, rng)
                uv_b = brown.project(xyz) + rng.normal(0.0, NOISE_PX, (len(xyz), 2))
                rb = calibrate_tsai(xyz, uv_b, truth.image_size, names=names)
                stats.setdefault((layout, "Tsai, Brown-Conrady lens"), []).append(
                    _score(rb.camera, brown, pts))
                stats.setdefault((layout, "OpenCV calib., Brown lens"), []).append(
                    _score(_opencv_calibrate(xyz, uv_b, truth.image_size), brown, pts))
                stats.setdefault((layout, "centre sigma"), []).append(
                    1e3 * float(np.linalg.norm(r.centre_sigma_m)))
                stats.setdefault((layout, "centre z"), []).append(
                    (r.camera.centre_m - truth.centre_m) / r.centre_sigma_m)
    _print_scores({k: v for k, v in stats.items() if not k[1].startswith("centre ")})
    for layout in ("wide", "binocular"):
        s = np.array(stats[layout, "centre sigma"])
        z = np.array(stats[layout, "centre z"])
        rms = ", ".join(f"{v:.2f}" for v in np.sqrt(np.mean(z**2, axis=0)))
        print(f"{layout}: the fit's own 1-sigma of the camera centre: median {np.median(s):.1f} "
              f"mm, range {s.min():.1f}-{s.max():.1f} mm; the centre's error in those sigmas, "
              f"RMS per axis (x, y, z) {rms} (1 if the sigma is right), "
              f"{np.mean(np.abs(z) < 1.96):.0%} within 1.96 (95 %)")
    print(f"planted {OUTLIER_PX:.0f} px outlier named and excluded: {named}/{total} cameras "
          "(pass = median <= 0.5 px, max <= 1.5 px, centre <= 30 mm)")


def _found_landmarks(truth: CameraModel, xyz: np.ndarray, uv: np.ndarray, names: list[str],
                     rng: np.random.Generator):
    """The landmarks the product would calibrate from: the rendered hall's court lines and
    net tape (found from the noisy floor clicks) plus the clicked landmarks the finder does
    not give (the net posts); None when the finder fails."""
    from hawkeye import render
    from hawkeye.landmarks import LandmarkConfig, find_landmarks, merge_clicked
    from hawkeye.workspace import Landmarks

    seen = truth.in_image(uv) & (truth.depth_m(xyz) > 0)
    clicked = Landmarks([n for n, k in zip(names, seen, strict=True) if k], xyz[seen], uv[seen])
    image = render.render_background(render.Lens(truth, "tsai"), render.make_style(rng), 2).image
    floor = {n: (float(u), float(v)) for n, (u, v) in zip(clicked.names, clicked.uv_px,
                                                          strict=True)
             if court.LANDMARKS_BY_NAME[n].on_floor}
    found = find_landmarks(image, LandmarkConfig(), clicks=floor)
    return merge_clicked(found.landmarks, clicked) if found.ok else None


def _simulated_from_lines(seeds) -> None:
    from hawkeye.simulate import make_rig

    names, xyz = court.landmark_array()
    pts = _held_out_points()
    print(f"\n== simulated rigs, 1280x720, seeds {seeds.start}..{seeds.stop - 1}, calibrated as "
          f"the product does: floor landmarks and net-tape points from the rendered hall's lines "
          f"and tape, net posts clicked ({NOISE_PX} px) ==")
    stats: dict[tuple[str, str], list] = {}
    counts: dict[str, list] = {}
    for layout in ("wide", "binocular"):
        for seed in seeds:
            rng = np.random.default_rng(1000 + seed)
            for truth in make_rig(layout, (1280, 720), rng).values():
                uv = truth.project(xyz) + rng.normal(0.0, NOISE_PX, (len(xyz), 2))
                lm = _found_landmarks(truth, xyz, uv, names, rng)
                if lm is None:
                    for lab in ("Tsai (ours)", "OpenCV calibrateCamera"):
                        stats.setdefault((layout, lab), []).append((np.nan,) * 3)
                    continue
                r = calibrate_tsai(lm.xyz_m, lm.uv_px, truth.image_size, names=list(lm.names),
                                   sigma_px=lm.sigma_px)
                stats.setdefault((layout, "Tsai (ours)"), []).append(
                    _score(r.camera, truth, pts))
                stats.setdefault((layout, "OpenCV calibrateCamera"), []).append(
                    _score(_opencv_calibrate(lm.xyz_m, lm.uv_px, truth.image_size), truth, pts))
                counts.setdefault(layout, []).append(
                    (len(lm.names), sum(n.startswith("net_tape_x") for n in lm.names)))
    _print_scores(stats)
    for layout, c in counts.items():
        c = np.array(c)
        print(f"{layout}: {len(c)} cameras found their landmarks ({c[:, 0].min()}-"
              f"{c[:, 0].max()} each, {c[:, 1].min()}-{c[:, 1].max()} on the tape)")
