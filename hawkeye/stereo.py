"""Stereo matching and triangulation of shuttle candidates (two calibrated Tsai cameras).

Pipeline per frame: every left candidate is paired with every right candidate of the same
(left-stream) frame; pairs whose symmetric epipolar distance on *undistorted* pixels is small
are triangulated linearly (DLT, Hartley-Zisserman 12.2), refined by Gauss-Newton on the
reprojection error in *raw* pixels (through the Tsai distortion), given a covariance
``(J^T J)^-1 sigma_px^2`` (first-order propagation, Hartley-Zisserman 5.2), and rejected when
behind a camera, outside ``court.PLAY_VOLUME_M`` or badly reprojected. Several 3D candidates
per frame may survive (a left blob on the epipolar line of two right blobs); the tracker
chooses among them.

All 3D is the court frame in metres; all pixels raw unless a name says ``_u`` (undistorted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hawkeye import court
from hawkeye.camera import CameraModel, epipolar_distance_px, fundamental_matrix
from hawkeye.flight import blob_offset_m, silhouette_offset_m
from hawkeye.linalg3 import solve3_inplace
from hawkeye.records import Detections, Points3D, Rays


@dataclass(frozen=True)
class StereoConfig:
    """Thresholds of stereo matching.

    max_epipolar_px : largest symmetric epipolar distance of a pair (undistorted pixels);
        None (the default): from the rig, :func:`epipolar_gate_px` (gate_sigmas times the
        spread expected from the calibration's measured error and the centroid noise).
    gate_sigmas : the gate in standard deviations of a true pair's epipolar distance.
    max_reproj_px : largest RMS reprojection error (both cameras) after refinement; None:
        half the epipolar gate (to first order the optimal correction moves each view's
        point by half the epipolar distance, Hartley-Zisserman 12.5, and the RMS over the
        two views is then d / 2: the same test on the refined point).
    pixel_sigma_px : 1-sigma noise of a blob centroid, for the point covariance.
    centroid_sigma_px : 1-sigma disagreement of the two views' blob centroids with the
        projections of one 3D point, per image coordinate at full resolution, for the
        gate. Measured: true pairs of a simulated 720p match (wide rig, detector at full
        resolution) have a median epipolar distance of 1.06 px under their calibration
        (landmark epipolar RMS 0.46 px), i.e. sigma ~1.6 px, so ~1.0 px per centroid
        coordinate: an extended, blurred blob's centroid is not one 3D point seen from two
        directions. pixel_sigma_px (0.5) stays the covariance's figure.
    min_depth_m : a point must be at least this far in front of both cameras.
    refine_iterations : Gauss-Newton iterations of the reprojection refinement.
    max_pairs_per_frame : cap on candidate pairs tried in one frame (clutter guard); the
        pairs with the smallest epipolar distance are kept.
    blob_size_m : range of a blob's size in metres at the point's depth (the diameter of the
        disc of the blob's area, times depth / f). A shuttle's silhouette is 3-9 cm, up to
        ~20 cm when motion-blurred; a head, a shirt or a racket is larger. Blobs with no
        area (area_px <= 0) are not checked.
    max_size_ratio : the two cameras' blob sizes (metres) must agree within this factor.
    """

    max_epipolar_px: float | None = None
    gate_sigmas: float = 3.0
    max_reproj_px: float | None = None
    pixel_sigma_px: float = 0.5
    centroid_sigma_px: float = 1.0
    min_depth_m: float = 0.5
    refine_iterations: int = 4
    max_pairs_per_frame: int = 64
    blob_size_m: tuple[float, float] = (0.03, 0.25)
    max_size_ratio: float = 2.0


# --- geometry -----------------------------------------------------------------------------


def _dlt(P_l: np.ndarray, P_r: np.ndarray, x_l: np.ndarray, x_r: np.ndarray) -> np.ndarray:
    """(N, 3) points from (N, 2) undistorted pixels in two views, homogeneous DLT.

    Each view gives the rows ``u P3 - P1`` and ``v P3 - P2``; the point is the right singular
    vector of the smallest singular value (Hartley-Zisserman 12.2). Rows are scaled to unit
    norm for conditioning.
    """
    rows = []
    for P, x in ((P_l, x_l), (P_r, x_r)):
        rows.append(x[:, 0:1] * P[2] - P[0])
        rows.append(x[:, 1:2] * P[2] - P[1])
    A = np.stack(rows, axis=1)  # (N, 4, 4)
    A /= np.linalg.norm(A, axis=2, keepdims=True)
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[:, :3] / X[:, 3:4]


def _normalising_transform(K: np.ndarray) -> np.ndarray:
    """(3, 3) map from pixels to roughly unit coordinates around the principal point."""
    f = K[1, 1]
    return np.array([[1.0 / f, 0.0, -K[0, 2] / f], [0.0, 1.0 / f, -K[1, 2] / f], [0, 0, 1.0]])


def triangulate_linear(
    cams: dict[str, CameraModel], uv_left: np.ndarray, uv_right: np.ndarray
) -> np.ndarray:
    """Linear (DLT) triangulation of raw-pixel pairs.

    cams : {"left", "right"} calibrated cameras.   uv_left, uv_right : (N, 2) raw pixels.
    Returns (N, 3) court frame, metres. The pixels are undistorted with the Tsai model
    (``CameraModel.undistort``) and normalised by K before the DLT (Hartley-Zisserman 12.2).
    """
    left, right = cams["left"], cams["right"]
    xs, Ps = [], []
    for cam, uv in ((left, uv_left), (right, uv_right)):
        N = _normalising_transform(cam.K)
        xu = cam.undistort(np.asarray(uv, float).reshape(-1, 2))
        xs.append(xu @ N[:2, :2].T + N[:2, 2])
        Ps.append(N @ cam.P)
    return _dlt(Ps[0], Ps[1], xs[0], xs[1])


def blob_points(cams: dict[str, CameraModel], cork_m: np.ndarray,
                dir_unit: np.ndarray) -> np.ndarray:
    """(N, 3) court frame, m: the point a perfect detector triangulates for a shuttle whose
    cork is at cork_m (N, 3) flying along dir_unit (N, 3): each camera sees its picture's
    centroid at the image of cork - d u, d = ``flight.silhouette_offset_m`` of its own view
    angle (larger seen along the flight), and the two images are triangulated (DLT)."""
    uv = {}
    for name in ("left", "right"):
        sight = cork_m - cams[name].centre_m
        sight /= np.linalg.norm(sight, axis=1, keepdims=True)
        sin_view = np.linalg.norm(np.cross(sight, dir_unit), axis=1)
        uv[name] = cams[name].project(cork_m - silhouette_offset_m(sin_view)[:, None] * dir_unit)
    return triangulate_linear(cams, uv["left"], uv["right"])


def cork_from_blob(cams: dict[str, CameraModel], xyz_m: np.ndarray, vel_mps: np.ndarray,
                   iterations: int = 3) -> np.ndarray:
    """(N, 3) cork centres, court frame, m, from triangulated blob centroids xyz_m (N, 3) and
    the flight's velocity vel_mps (N, 3), m/s: the cork is moved until :func:`blob_points`
    of it is the measured point (fixed-point iteration from the side-view offset). Where the
    speed is ~0 or a value is not finite the direction is unknown and no shift is made."""
    xyz = np.asarray(xyz_m, float).reshape(-1, 3)
    vel = np.asarray(vel_mps, float).reshape(-1, 3)
    speed = np.linalg.norm(vel, axis=1)
    ok = np.isfinite(speed) & (speed > 1e-6) & np.all(np.isfinite(xyz), axis=1)
    out = xyz.copy()
    if not ok.any():
        return out
    x, u = xyz[ok], vel[ok] / speed[ok, None]
    cork = x + blob_offset_m() * u
    for _ in range(iterations):
        cork = cork + (x - blob_points(cams, cork, u))
    out[ok] = cork
    return out


def _camera_row(cam: CameraModel) -> np.ndarray:
    """(18,) the model as :func:`_project_point` reads it: R (row-major), T, f, sx, cx, cy,
    kappa1, kappa2."""
    return np.concatenate([cam.R.ravel(), cam.T, [cam.f_px, cam.sx, cam.cx, cam.cy,
                                                  cam.kappa1, cam.kappa2]])


@numba.njit(cache=True)
def _project_point(cam, x, y, z):
    """CameraModel.project of one point (court frame, m) -> raw pixel (u, v); NaN behind the
    camera. The radial distortion is inverted by Newton's method on r_d, as
    ``ideal_to_distorted`` does (stopping once the step is below 1e-9 px)."""
    xc = cam[0] * x + cam[1] * y + cam[2] * z + cam[9]
    yc = cam[3] * x + cam[4] * y + cam[5] * z + cam[10]
    zc = cam[6] * x + cam[7] * y + cam[8] * z + cam[11]
    if not zc > 0.0:
        return np.nan, np.nan
    f, sx, cx, cy, k1, k2 = cam[12], cam[13], cam[14], cam[15], cam[16], cam[17]
    xu, yu = f * xc / zc, f * yc / zc
    ru = np.hypot(xu, yu)
    rd = ru
    for _ in range(30):
        r2 = rd * rd
        g = rd * (1.0 + k1 * r2 + k2 * r2 * r2) - ru
        dg = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        step = g / (1e-12 if abs(dg) < 1e-12 else dg)
        rd = rd - step
        if abs(step) < 1e-9:
            break
    scale = rd / ru if ru > 1e-12 else 1.0
    return sx * xu * scale + cx, yu * scale + cy


@numba.njit(cache=True)
def _pixel_derivatives(cam, x, y, z, a, step_m):
    """d(u, v)/d(axis a) of camera cam (18,) at the point (x, y, z) m by central differences
    of step_m; px/m. Scalars only: the refinement calls it six times per point and pass."""
    if a == 0:
        uh, vh = _project_point(cam, x + step_m, y, z)
        ul, vl = _project_point(cam, x - step_m, y, z)
    elif a == 1:
        uh, vh = _project_point(cam, x, y + step_m, z)
        ul, vl = _project_point(cam, x, y - step_m, z)
    else:
        uh, vh = _project_point(cam, x, y, z + step_m)
        ul, vl = _project_point(cam, x, y, z - step_m)
    return (uh - ul) / (2 * step_m), (vh - vl) / (2 * step_m)


@numba.njit(cache=True)
def _normal_equations(cams, uv, p, step_m, JtJ, Jtr):
    """J^T J (3, 3) and J^T r (3,) of point p (3,) over the two cameras (cams (2, 18), uv
    (2, 2) their observed raw pixels), J by central differences of step_m (m); returns the
    sum of squared residuals, px^2."""
    JtJ[:] = 0.0
    Jtr[:] = 0.0
    sq = 0.0
    x, y, z = p[0], p[1], p[2]
    for c in range(2):
        cam = cams[c]
        u0, v0 = _project_point(cam, x, y, z)
        du0, dv0 = _pixel_derivatives(cam, x, y, z, 0, step_m)
        du1, dv1 = _pixel_derivatives(cam, x, y, z, 1, step_m)
        du2, dv2 = _pixel_derivatives(cam, x, y, z, 2, step_m)
        du, dv = (du0, du1, du2), (dv0, dv1, dv2)  # the rows of J^T
        ru, rv = uv[c, 0] - u0, uv[c, 1] - v0
        for a in range(3):
            for b in range(3):
                JtJ[a, b] += du[a] * du[b] + dv[a] * dv[b]
            Jtr[a] += du[a] * ru + dv[a] * rv
        sq += ru * ru + rv * rv
    return sq


@numba.njit(cache=True)
def _all_finite(a):
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True


@numba.njit(cache=True)
def _refine_kernel(cams, uv_left, uv_right, xyz, iterations, sigma_px, cov, reproj):
    """:func:`refine_points`' work, point by point: xyz (N, 3) refined in place, cov
    (N, 3, 3) and reproj (N,) written (NaN where it fails). With cov and reproj empty
    (0 rows), only the points: their last evaluation, there for those, is skipped."""
    lam = 1e-9  # tiny Levenberg damping keeps near-singular systems solvable
    JtJ, Jtr, uv, A = np.empty((3, 3)), np.empty(3), np.empty((2, 2)), np.empty((3, 3))
    step = np.empty(3)
    eye = np.eye(3)
    want_cov = cov.shape[0] > 0
    for i in range(xyz.shape[0]):
        uv[0], uv[1] = uv_left[i], uv_right[i]
        p = xyz[i]
        sq = np.nan
        for it in range(iterations + 1):
            if it == iterations and not want_cov:
                break
            sq = _normal_equations(cams, uv, p, 1e-4, JtJ, Jtr)
            if it == iterations:
                break
            scale = (JtJ[0, 0] + JtJ[1, 1] + JtJ[2, 2]) / 3.0
            damping = lam * (1.0 if np.isnan(scale) else scale)
            for r in range(3):  # A = JtJ + damping * eye, in place
                for c in range(3):
                    A[r, c] = JtJ[r, c] + damping * eye[r, c]
            if _all_finite(A) and _all_finite(Jtr):
                step[:] = Jtr
                solve3_inplace(A, step)  # np.linalg.solve(A, Jtr) to the bit, in place
                p += step
            else:
                p[:] = np.nan
        if want_cov and _all_finite(JtJ) and abs(np.linalg.det(JtJ)) > 0:
            cov[i] = np.linalg.inv(JtJ) * sigma_px**2
            reproj[i] = np.sqrt(sq / 2.0)


def refine_points(
    cams: dict[str, CameraModel],
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    xyz0_m: np.ndarray,
    pixel_sigma_px: float = 0.5,
    iterations: int = 4,
    covariance: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise the raw-pixel reprojection error of each point (Gauss-Newton, compiled, the
    Jacobian by central differences of 0.1 mm).

    uv_left, uv_right : (N, 2) raw pixels.   xyz0_m : (N, 3) start (e.g. the DLT point).
    pixel_sigma_px : 1-sigma centroid noise per image coordinate.
    Returns xyz_m (N, 3), cov_m2 (N, 3, 3) = (J^T J)^-1 sigma^2 (first-order propagation,
    Hartley-Zisserman 5.2) and reproj_px (N,), the RMS pixel distance over the two cameras.
    Points that cannot be refined (behind a camera, singular geometry) come back with NaN.
    covariance=False: only xyz_m (the same points), cov_m2 and reproj_px all NaN, at about
    two thirds of the cost (no evaluation at the final point).
    """
    xyz = np.array(xyz0_m, float).reshape(-1, 3)
    cov, reproj = np.full((len(xyz), 3, 3), np.nan), np.full(len(xyz), np.nan)
    if len(xyz):
        # empty outputs tell the kernel to skip them
        cov_out, reproj_out = (cov, reproj) if covariance else (cov[:0], reproj[:0])
        rig = np.stack([_camera_row(cams["left"]), _camera_row(cams["right"])])
        _refine_kernel(rig, np.ascontiguousarray(uv_left, float).reshape(-1, 2),
                       np.ascontiguousarray(uv_right, float).reshape(-1, 2), xyz,
                       int(iterations), float(pixel_sigma_px), cov_out, reproj_out)
    return xyz, cov, reproj


# (2, 3) the play volume's lower and upper corners, m (court.PLAY_VOLUME_M, made once: the
# tracker tests a few points every frame)
_PLAY_VOLUME_LO_HI_M = np.array([court.PLAY_VOLUME_M[key] for key in "xyz"]).T


def in_play_volume(xyz_m: np.ndarray) -> np.ndarray:
    """(N,) True where (N, 3) court points lie inside ``court.PLAY_VOLUME_M``."""
    xyz = np.asarray(xyz_m, float).reshape(-1, 3)
    lo, hi = _PLAY_VOLUME_LO_HI_M
    # NaN lies outside (numpy 2 compares NaN without a floating-point error: no errstate,
    # which would cost more than the test for the tracker's few points a frame)
    return np.all((xyz >= lo) & (xyz <= hi), axis=1)


# --- matching ------------------------------------------------------------------------------


def calibration_epipolar_sigma_px(cams: dict[str, CameraModel],
                                  landmark_epipolar_px: np.ndarray | None = None) -> float:
    """1-sigma epipolar distance (pixels) that the calibration itself leaves on true pairs.

    landmark_epipolar_px : (M,) the symmetric epipolar distances of the landmarks both
    cameras see (``cameras.json`` ``rig.epipolar_px.per_landmark``, written by
    ``hawkeye calibrate``); their RMS is the measured figure. Without them, the cameras'
    landmark reprojection RMS (``rms_px``, 2D) stands in: the component of a residual across
    the epipolar line has half its mean square, and the two views' components add, so
    sigma^2 ~ (rms_l^2 + rms_r^2) / 2. An unknown RMS (NaN, true cameras) counts 0.
    """
    if landmark_epipolar_px is not None and len(landmark_epipolar_px):
        d = np.asarray(landmark_epipolar_px, float)
        return float(np.sqrt(np.mean(d[np.isfinite(d)] ** 2)))
    rms = [float(cams[k].rms_px) for k in ("left", "right")]
    return float(np.sqrt(sum(r * r for r in rms if np.isfinite(r)) / 2.0))


def epipolar_gate_px(cams: dict[str, CameraModel], config: StereoConfig = StereoConfig(),
                     landmark_epipolar_px: np.ndarray | None = None,
                     downscale: int = 1) -> float:
    """The pairing gate in undistorted pixels: ``config.max_epipolar_px`` if set, else
    ``gate_sigmas * sqrt(sigma_cal^2 + 2 (centroid_sigma_px * downscale)^2)``.

    A true pair's symmetric epipolar distance has two independent parts (first order,
    Hartley-Zisserman 11.4.3 and 5.2): the calibration's error, sigma_cal, measured on the
    landmarks (:func:`calibration_epipolar_sigma_px`), and the two centroids' noise, each
    centroid_sigma_px per coordinate at full resolution and scaled by the detector's downscale
    (a centroid on a grid d times coarser), of which the components across the epipolar
    line add in the two views (hence the 2). Left out: a sub-frame time offset between the
    streams (the contract pairs whole frames; a shuttle moving w px/frame across the
    epipolar line adds up to |offset| * w) and label-free errors off the landmarks' plane.
    """
    if config.max_epipolar_px is not None:
        return float(config.max_epipolar_px)
    sigma_cal = calibration_epipolar_sigma_px(cams, landmark_epipolar_px)
    sigma_c = config.centroid_sigma_px * max(int(downscale), 1)
    return float(config.gate_sigmas * np.sqrt(sigma_cal**2 + 2.0 * sigma_c**2))


def with_gate(cams: dict[str, CameraModel], config: StereoConfig,
              landmark_epipolar_px: np.ndarray | None = None, downscale: int = 1
              ) -> StereoConfig:
    """``config`` with a definite ``max_epipolar_px`` (:func:`epipolar_gate_px`) and
    ``max_reproj_px`` (:func:`reproj_gate_px`)."""
    from dataclasses import replace

    gate = epipolar_gate_px(cams, config, landmark_epipolar_px, downscale)
    return replace(config, max_epipolar_px=gate,
                   max_reproj_px=reproj_gate_px(replace(config, max_epipolar_px=gate)))


def reproj_gate_px(config: StereoConfig, cams: dict[str, CameraModel] | None = None) -> float:
    """``config.max_reproj_px`` if set, else half the epipolar gate (see StereoConfig)."""
    if config.max_reproj_px is not None:
        return float(config.max_reproj_px)
    gate = config.max_epipolar_px
    if gate is None:
        gate = epipolar_gate_px(cams, config)
    return 0.5 * float(gate)


def shift_right_frames(det_right: Detections, right_offset_frames: int) -> Detections:
    """Renumber right-stream detections to left-stream frames: left = right - offset.

    The contract's ``right_offset_frames``: right frame i + offset shows the instant of left
    frame i. Only whole frames can be renumbered; a fractional offset raises ValueError.
    """
    if float(right_offset_frames) != int(round(float(right_offset_frames))):
        raise ValueError(f"right_offset_frames must be a whole number, not {right_offset_frames}")
    off = int(round(float(right_offset_frames)))
    if off == 0:
        return det_right
    return Detections(det_right.frame - off, det_right.uv_px, det_right.area_px,
                      det_right.elongation, det_right.angle_rad, det_right.brightness)


def _candidate_pairs(frame_l: np.ndarray, frame_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i_left, i_right) of every left/right detection of the same frame."""
    order_r = np.argsort(frame_r, kind="stable")
    fr = frame_r[order_r]
    lo = np.searchsorted(fr, frame_l, side="left")
    hi = np.searchsorted(fr, frame_l, side="right")
    counts = hi - lo
    il = np.repeat(np.arange(len(frame_l)), counts)
    start = np.repeat(lo, counts)
    within = np.arange(len(il)) - np.repeat(np.cumsum(counts) - counts, counts)
    return il, order_r[start + within]


def _cap_pairs(frame: np.ndarray, epi: np.ndarray, cap: int) -> np.ndarray:
    """Boolean mask keeping at most ``cap`` pairs (smallest epipolar distance) per frame."""
    order = np.lexsort((epi, frame))
    f_sorted = frame[order]
    first = np.searchsorted(f_sorted, f_sorted, side="left")
    rank = np.arange(len(order)) - first
    keep = np.zeros(len(frame), bool)
    keep[order[rank < cap]] = True
    return keep


def blob_size_m(cam: CameraModel, xyz_m: np.ndarray, area_px: np.ndarray) -> np.ndarray:
    """(N,) size in metres of blobs of area_px (pixels) seen at court points xyz_m (N, 3):
    the diameter of the disc of that area, scaled by depth / f (pinhole, no distortion)."""
    return np.sqrt(4.0 * np.asarray(area_px, float) / np.pi) * cam.depth_m(xyz_m) / cam.f_px


def _size_plausible(cams, xyz, area_l, area_r, config: StereoConfig) -> np.ndarray:
    """(N,) True where both blobs have a shuttle's size at the point's depth, and agree."""
    lo, hi = config.blob_size_m
    ok = np.ones(len(xyz), bool)
    sizes = []
    for cam, area in ((cams["left"], area_l), (cams["right"], area_r)):
        size = blob_size_m(cam, xyz, area)
        known = np.asarray(area, float) > 0
        ok &= ~known | ((size >= lo) & (size <= hi))
        sizes.append(np.where(known, size, np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.maximum(sizes[0] / sizes[1], sizes[1] / sizes[0])
    return ok & ~(ratio > config.max_size_ratio)


def match_frames(
    cams: dict[str, CameraModel],
    det_left: Detections,
    det_right: Detections,
    config: StereoConfig = StereoConfig(),
) -> Points3D:
    """3D shuttle candidates of many frames at once.

    det_left, det_right : candidates with frame numbers of the *left* stream (renumber the
    right ones with :func:`shift_right_frames` first). Returns every plausible pair's point
    (frame order), with covariance and the raw pixels used; see the module docstring.
    """
    if len(det_left) == 0 or len(det_right) == 0:
        return Points3D.empty()
    left, right = cams["left"], cams["right"]
    il, ir = _candidate_pairs(np.asarray(det_left.frame), np.asarray(det_right.frame))
    if len(il) == 0:
        return Points3D.empty()
    uv_l, uv_r = det_left.uv_px[il], det_right.uv_px[ir]
    F = fundamental_matrix(left, right)
    epi = epipolar_distance_px(F, left.undistort(uv_l), right.undistort(uv_r))
    frame = np.asarray(det_left.frame)[il]
    gate = epipolar_gate_px(cams, config)
    keep = (epi <= gate) & _cap_pairs(frame, epi, config.max_pairs_per_frame)
    frame, uv_l, uv_r = frame[keep], uv_l[keep], uv_r[keep]
    area_l, area_r = det_left.area_px[il][keep], det_right.area_px[ir][keep]
    xyz0 = triangulate_linear(cams, uv_l, uv_r)
    front = (left.depth_m(xyz0) > config.min_depth_m) & (right.depth_m(xyz0) > config.min_depth_m)
    frame, uv_l, uv_r, xyz0 = frame[front], uv_l[front], uv_r[front], xyz0[front]
    sized = _size_plausible(cams, xyz0, area_l[front], area_r[front], config)
    frame, uv_l, uv_r, xyz0 = frame[sized], uv_l[sized], uv_r[sized], xyz0[sized]
    xyz, cov, reproj = refine_points(
        cams, uv_l, uv_r, xyz0, config.pixel_sigma_px, config.refine_iterations
    )
    with np.errstate(invalid="ignore"):
        good = (
            np.isfinite(reproj)
            & (reproj <= reproj_gate_px(config, cams))
            & in_play_volume(xyz)
            & (left.depth_m(xyz) > config.min_depth_m)
            & (right.depth_m(xyz) > config.min_depth_m)
        )
    order = np.argsort(frame[good], kind="stable")
    sel = np.flatnonzero(good)[order]
    return Points3D(frame[sel].astype(int), xyz[sel], cov[sel], uv_l[sel], uv_r[sel], reproj[sel])


def detection_rays(cams: dict[str, CameraModel], det_left: Detections, det_right: Detections,
                   config: StereoConfig = StereoConfig()) -> Rays:
    """Every candidate of both cameras as a viewing ray (left-stream frame numbers, the right
    ones already shifted), frame order: for the tracker to follow a flight that only one
    camera sees. sigma_rad is ``pixel_sigma_px`` (the point covariance's figure) over f; the
    depth range is where the blob's size matches ``blob_size_m`` (:func:`blob_size_m`;
    blobs without an area are allowed any depth beyond ``min_depth_m``)."""
    parts = []
    for k, (cam, det) in enumerate(((cams["left"], det_left), (cams["right"], det_right))):
        n = len(det)
        if n == 0:
            continue
        diameter_px = np.sqrt(4.0 * np.asarray(det.area_px, float) / np.pi)
        with np.errstate(divide="ignore"):
            near = np.where(diameter_px > 0, config.blob_size_m[0] * cam.f_px / diameter_px, 0.0)
            far = np.where(diameter_px > 0, config.blob_size_m[1] * cam.f_px / diameter_px,
                           np.inf)
        parts.append(Rays(np.asarray(det.frame, int), np.full(n, k), det.uv_px,
                          np.broadcast_to(cam.centre_m, (n, 3)).copy(), cam.rays(det.uv_px),
                          np.full(n, config.pixel_sigma_px / cam.f_px),
                          np.maximum(near, config.min_depth_m), far))
    rays = Rays.concat(parts)
    return rays.select(np.argsort(rays.frame, kind="stable"))


def match_frame(
    cams: dict[str, CameraModel],
    det_left: Detections,
    det_right: Detections,
    config: StereoConfig = StereoConfig(),
) -> Points3D:
    """3D shuttle candidates of one frame (right detections already in left frame numbers).

    Same as :func:`match_frames`; pairs are only formed between detections of equal frame.
    """
    return match_frames(cams, det_left, det_right, config)
