"""Court landmarks from a real frame: find the painted lines, fit the court, write ``left.csv``.

Method (model-based line fitting, in the spirit of Farin et al. 2004, "Robust camera
calibration for sport videos using court models", refined as in Tsai 1987):

1. Background: the median of frames spread over the video (players vanish), or the image.
2. Line evidence: court lines are thin strips brighter than the floor in some colour channel
   (white, yellow, ... on any floor): the per-channel white top-hat (image minus its
   morphological opening with a disc wider than a line), maximum over the channels.
3. Initial pose: a camera given by the user (another calibration), or one computed from a
   few rough clicks (floor -> image homography, Zhang's focal-length constraint).
4. Coarse fit: the court model's centre-lines, sampled and projected, are pulled onto the
   line evidence by minimising the truncated distance transform of the thresholded evidence
   (a chamfer match) at a reduced resolution -- robust to a pose tens of pixels off.
5. Fine fit, full resolution: along each projected centre-line, a perpendicular profile of
   the evidence gives the strip's sub-pixel centre (centroid around the peak); a pinhole
   camera with Tsai radial distortion (kappa1, and kappa2 for a wide-angle lens) is fitted by
   robust least squares to the point-to-projected-line distances, outliers (players, other
   courts, the net) rejected, with a shrinking search window.
6. The net tape, the one white strip off the floor, searched where the floor fit puts it
   (away from floor lines in the image) and fitted with the floor lines when enough of it is
   found and it agrees: the floor alone leaves the camera's focal length, principal point
   and distance poorly separated (a camera centre tens of millimetres off), the tape, 1.5 m
   up, separates them.
7. Landmarks: ``hawkeye.court.LANDMARKS`` on the floor projected through the fitted camera,
   kept where they lie inside the image and both their lines were seen near them; and
   ``court.TAPE_LANDMARKS`` (points on the tape's top) where the tape was fitted.

Pixel convention as in the contract: the centre of the top-left pixel is (0, 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from hawkeye import court
from hawkeye.camera import CameraModel
from hawkeye.errors import InputError
from hawkeye.workspace import Landmarks, atomic_file, write_landmarks

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}
_CLEARANCE_M = 0.10  # sample points this close to a crossing line are skipped (ambiguous profile)
_X_HALF_M = court.HALF_WIDTH_DOUBLES_M - court.LINE_WIDTH_M / 2  # doubles side centre-line
_Y_HALF_M = court.HALF_LENGTH_M - court.LINE_WIDTH_M / 2  # back boundary centre-line


@dataclass(frozen=True)
class LandmarkConfig:
    """Settings of the court-line finder (pixels refer to the full-resolution image)."""

    median_frames: int = 25  # frames spread over a video for the background median
    tophat_kernel_px: int = 0  # disc diameter of the top-hat; 0 = 1 % of the image width
    coarse_max_side_px: int = 1024  # the chamfer stage runs on an image this large at most
    chamfer_truncate_px: tuple[float, ...] = (40.0, 16.0, 6.0)  # at the coarse resolution
    search_halfwidth_px: tuple[float, ...] = (12.0, 6.0, 3.0, 3.0)  # fine-stage windows
    sample_spacing_px: float = 4.0  # spacing of the sample points along the projected lines
    outlier_sigma: float = 3.0  # residuals beyond this many robust sigmas are dropped
    min_peak_contrast: float = 4.0  # profile peak over the evidence's noise level (sigmas)
    fit_kappa2: bool | None = None  # None: fit kappa2 for a wide-angle lens (is_wide_angle)
    principal_point_prior_fraction: float = 0.05  # 1-sigma of (cx, cy) about the start, of w
    min_line_points: int = 40  # fewer accepted line points and the fit fails
    use_net_tape: bool = True  # the net tape's strip joins the fine fit (the court in depth)
    min_tape_points: int = 12  # accepted tape points for the tape landmarks to be given
    min_line_coverage: float = 0.6  # the fit fails if fewer of its line samples are found
    max_rms_px: float = 2.5  # a fit with a larger line RMS is reported as failed
    min_landmark_support_m: float = 0.8  # each line of a landmark seen within this distance
    landmark_margin_px: float = 2.0  # landmarks this close to the border are left out
    local_override_px: float = 1.0  # where the lines are measured to cross farther than this
    # (and 3 line RMS, 4 standard errors) from the model's projection, the crossing is used
    auto_max_lines: int = 20  # straight lines tried by the automatic start
    auto_camera_end: str = "near"  # automatic start: the camera stands beyond this end
    local_crossings: bool | None = None  # None: only for a wide-angle lens (kappa2 fitted),
    # whose rim Tsai's two-term model does not follow; a mild lens is followed exactly


@dataclass(frozen=True)
class LandmarkResult:
    """The finder's outcome. ``ok`` False comes with ``reason``; the rest may then be partial.

    landmarks : the visible court landmarks (names, court xyz metres, raw pixels).
    camera : the fitted camera (full resolution).  rms_px : RMS distance of the accepted line
    points to the projected centre-lines.  n_line_points : accepted line points.
    overlay_bgr : (h, w, 3) uint8, the fitted court drawn on the frame.
    model_gap_px : (N,) distance of each landmark (where its lines are measured to cross)
    from its projection through ``camera``: how well the lens model fits near it.
    line_coverage : fraction of the court-line samples in view found where the fit puts them.
    """

    ok: bool
    reason: str
    landmarks: Landmarks
    camera: CameraModel | None
    rms_px: float
    n_line_points: int
    overlay_bgr: np.ndarray
    model_gap_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    line_coverage: float = float("nan")


# --- background and line evidence -------------------------------------------------------


def median_background(path: str | Path, n_frames: int = 25) -> np.ndarray:
    """(h, w, 3) uint8 BGR median of ``n_frames`` frames spread evenly over the video."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "video file not found")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(path, "not a readable video (FFmpeg cannot open it)")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        frames = []
        for i in np.unique(np.linspace(0, max(count - 1, 0), max(n_frames, 1)).astype(int)):
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, frame = cap.read()
            if ok and frame is not None:
                frames.append(frame)
    finally:
        cap.release()
    if not frames:
        raise InputError(path, "video has no readable frames")
    return np.median(np.stack(frames), axis=0).astype(np.uint8)


def read_source_image(path: str | Path, n_frames: int = 25) -> np.ndarray:
    """The background of SOURCE: the image itself, or the median of a video's frames."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(path, "not a readable image")
        return image
    return median_background(path, n_frames)


def line_evidence(image_bgr: np.ndarray, kernel_px: int) -> np.ndarray:
    """(h, w) float32: how much brighter than the surrounding floor each pixel is.

    The white top-hat per colour channel (image minus its opening by a disc of diameter
    ``kernel_px``; structures narrower than the disc survive), maximum over the channels, so
    white and coloured lines on any floor colour respond.
    """
    k = max(3, int(kernel_px) | 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    img = cv2.GaussianBlur(image_bgr, (3, 3), 0.7)
    tophats = [cv2.morphologyEx(img[:, :, c], cv2.MORPH_TOPHAT, disc) for c in range(3)]
    return np.max(np.stack(tophats), axis=0).astype(np.float32)


def _noise_level(evidence: np.ndarray) -> float:
    """Robust spread of the evidence over the floor (most pixels are not lines)."""
    med = float(np.median(evidence))
    mad = float(np.median(np.abs(evidence - med)))
    return max(1.4826 * mad, 0.5)


def line_mask(evidence: np.ndarray, contrast_fraction: float = 0.3) -> np.ndarray:
    """(h, w) uint8 0/1: pixels standing clearly out as line: above the noise (4 sigma) and
    above ``contrast_fraction`` of the strong lines' contrast (99.5th percentile), so the
    weak ridges of a textured floor (boards, tiles) do not count."""
    strong = float(np.percentile(evidence, 99.5))
    thr = max(float(np.median(evidence)) + 4.0 * _noise_level(evidence), contrast_fraction * strong)
    return (evidence > thr).astype(np.uint8)


# --- the court model ---------------------------------------------------------------------


def _centre_lines() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, start (3,), end (3,)) of every strip's centre-line on the floor, metres."""
    out = []
    for s in court.LINE_STRIPS:
        xm, ym = 0.5 * (s.x_min + s.x_max), 0.5 * (s.y_min + s.y_max)
        if s.x_max - s.x_min > s.y_max - s.y_min:
            a, b = (s.x_min, ym), (s.x_max, ym)
        else:
            a, b = (xm, s.y_min), (xm, s.y_max)
        out.append((s.name, np.array([*a, 0.0]), np.array([*b, 0.0])))
    return out


CENTRE_LINES = _centre_lines()


def _clear_of_other_lines(xyz: np.ndarray, own: str) -> np.ndarray:
    """(N,) True where floor points are farther than _CLEARANCE_M from every other strip."""
    ok = np.ones(len(xyz), dtype=bool)
    for s in court.LINE_STRIPS:
        if s.name == own:
            continue
        dx = np.maximum.reduce([s.x_min - xyz[:, 0], np.zeros(len(xyz)), xyz[:, 0] - s.x_max])
        dy = np.maximum.reduce([s.y_min - xyz[:, 1], np.zeros(len(xyz)), xyz[:, 1] - s.y_max])
        ok &= np.hypot(dx, dy) > _CLEARANCE_M
    return ok


def model_samples(camera: CameraModel, spacing_px: float, margin_px: float) -> dict:
    """Points along the court's centre-lines, about ``spacing_px`` apart in the image.

    Returns arrays: xyz (N, 3) court metres, dir (N, 3) unit line direction, line (N,) index
    into CENTRE_LINES. Only points in front of the camera, inside the image by
    ``margin_px`` and clear of crossing lines are kept.
    """
    xyz_all, dir_all, idx_all = [], [], []
    for i, (name, a, b) in enumerate(CENTRE_LINES):
        length = float(np.linalg.norm(b - a))
        t = np.linspace(0.0, 1.0, max(int(length / 0.01), 2))
        pts = a + t[:, None] * (b - a)
        uv = camera.project(pts)
        front = camera.depth_m(pts) > 0
        j = _evenly_spaced(uv, spacing_px)
        if j is None:
            continue
        keep = front[j] & camera.in_image(uv[j], margin_px) & _clear_of_other_lines(pts[j], name)
        j = j[keep]
        xyz_all.append(pts[j])
        dir_all.append(np.repeat(((b - a) / length)[None], len(j), axis=0))
        idx_all.append(np.full(len(j), i))
    if not xyz_all:
        return {"xyz": np.zeros((0, 3)), "dir": np.zeros((0, 3)), "line": np.zeros(0, int)}
    return {"xyz": np.vstack(xyz_all), "dir": np.vstack(dir_all),
            "line": np.concatenate(idx_all)}


def _evenly_spaced(uv: np.ndarray, spacing_px: float) -> np.ndarray | None:
    """Indices into a densely sampled projected curve uv (N, 2) about ``spacing_px`` apart
    along it in the image (non-finite steps count as 0); None if it is shorter than two."""
    step = np.linalg.norm(np.diff(uv, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(np.where(np.isfinite(step), step, 0.0))])
    if arc[-1] < 2 * spacing_px:
        return None
    targets = np.arange(0.5 * spacing_px, arc[-1], spacing_px)
    return np.clip(np.searchsorted(arc, targets), 0, len(uv) - 1)


TAPE_LINE = -1  # the ``line`` index of net-tape samples (not one of CENTRE_LINES)
_TAPE_CLEAR_OF_POSTS_M = 0.15


def _tape_centre(x: np.ndarray) -> np.ndarray:
    """(N, 3) points of the net tape's visible strip centre-line (the tape is doubled over
    the top cord: a strip of half its width below the top), at positions x along the net."""
    z = court.net_top_height_m(x) - court.NET_TAPE_WIDTH_M / 4
    return np.column_stack([x, np.zeros(len(x)), z])


def tape_samples(camera: CameraModel, spacing_px: float, margin_px: float) -> dict:
    """Points along the net tape's strip, about ``spacing_px`` apart in the image, like
    :func:`model_samples` (``line`` = TAPE_LINE): the one court line off the floor, so the
    fit sees the court in depth too. Clear of the posts; in front of the camera and inside
    the image only."""
    half = court.NET_POST_X_M - _TAPE_CLEAR_OF_POSTS_M
    x = np.linspace(-half, half, int(2 * half / 0.01) + 1)
    pts = _tape_centre(x)
    uv = camera.project(pts)
    j = _evenly_spaced(uv, spacing_px)
    if j is None:
        return {"xyz": np.zeros((0, 3)), "dir": np.zeros((0, 3)), "line": np.zeros(0, int)}
    j = np.clip(j, 1, len(pts) - 2)  # both neighbours exist, for the direction
    j = j[(camera.depth_m(pts[j]) > 0) & camera.in_image(uv[j], margin_px)]
    direc = pts[j + 1] - pts[j - 1]
    direc /= np.linalg.norm(direc, axis=1, keepdims=True)
    return {"xyz": pts[j], "dir": direc, "line": np.full(len(j), TAPE_LINE)}


# --- camera parametrisation ----------------------------------------------------------------


class _Params:
    """Camera <-> parameter vector (rvec, T, f, cx, cy, kappa1 r0^2, kappa2 r0^4).

    Distortion terms are scaled by the half-diagonal r0 so every parameter is O(1)..O(1e3).
    ``free`` selects the parameters being fitted; the others stay at the start camera's.
    """

    NAMES = ("r0", "r1", "r2", "t0", "t1", "t2", "f", "cx", "cy", "k1", "k2")

    def __init__(self, start: CameraModel, free: tuple[str, ...]) -> None:
        self.start = start
        w, h = start.image_size
        self.r0 = 0.5 * float(np.hypot(w, h))
        self.full = self.to_vector(start)
        self.free = np.array([n in free for n in self.NAMES])

    def to_vector(self, cam: CameraModel) -> np.ndarray:
        rvec = cv2.Rodrigues(cam.R)[0].ravel()
        return np.concatenate([rvec, cam.T, [cam.f_px, cam.cx, cam.cy,
                                             cam.kappa1 * self.r0**2, cam.kappa2 * self.r0**4]])

    def camera(self, x_free: np.ndarray) -> CameraModel:
        v = self.full.copy()
        v[self.free] = x_free
        return replace(self.start, R=cv2.Rodrigues(v[:3])[0], T=v[3:6], f_px=float(v[6]),
                       cx=float(v[7]), cy=float(v[8]), kappa1=float(v[9] / self.r0**2),
                       kappa2=float(v[10] / self.r0**4))

    @property
    def x0(self) -> np.ndarray:
        return self.full[self.free]


def scaled_camera(camera: CameraModel, scale: float) -> CameraModel:
    """The same camera for the image resized by ``scale`` (pixel centres kept: u' = (u+.5)s-.5)."""
    w, h = camera.image_size
    return replace(camera, image_size=(round(w * scale), round(h * scale)),
                   f_px=camera.f_px * scale, cx=(camera.cx + 0.5) * scale - 0.5,
                   cy=(camera.cy + 0.5) * scale - 0.5, kappa1=camera.kappa1 / scale**2,
                   kappa2=camera.kappa2 / scale**4)


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N,) values of a float32 image at (N, 2) sub-pixel positions (edge values outside)."""
    n = len(uv)
    if n == 0:
        return np.zeros(0, dtype=np.float32)
    cols = 1024  # remap maps must stay below 32767 rows
    pad = np.zeros((-n % cols, 2))
    m = np.vstack([uv, pad]).astype(np.float32).reshape(-1, cols, 2)
    out = cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:n]


# --- initial pose from clicks ---------------------------------------------------------------


def camera_from_clicks(clicks: dict[str, tuple[float, float]],
                       image_size: tuple[int, int]) -> CameraModel:
    """A rough pinhole camera from >= 4 clicked floor landmarks {name: (u, v) raw pixels}.

    The floor -> image homography (DLT, distortion ignored) is decomposed with the principal
    point at the image centre and square pixels; the focal length comes from the two
    orthogonality constraints on the rotation's first columns (Zhang 2000, sec. 3.1), the
    pose from the homography's columns (Hartley-Zisserman 8.8), then all of it is refined on
    the clicks by least squares. Raises ValueError if the clicks are degenerate.
    """
    names = [n for n in clicks if n in court.LANDMARKS_BY_NAME]
    unknown = [n for n in clicks if n not in court.LANDMARKS_BY_NAME]
    if unknown:
        raise ValueError(f"unknown landmark name(s): {', '.join(unknown)}")
    _, xyz = court.landmark_array(names)
    if len(names) < 4 or not np.all(xyz[:, 2] == 0.0):
        raise ValueError("need at least 4 clicked floor landmarks")
    uv = np.array([clicks[n] for n in names], dtype=float)
    H, _ = cv2.findHomography(xyz[:, :2], uv, 0)
    if H is None or not np.all(np.isfinite(H)):
        raise ValueError("the clicked points are degenerate (three on a line?)")
    w, h = image_size
    cx, cy = (w - 1) / 2, (h - 1) / 2
    G = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]]) @ H
    g1, g2 = G[:, 0], G[:, 1]
    cands = []
    den = g1[2] * g2[2]
    if abs(den) > 1e-12:
        cands.append(-(g1[0] * g2[0] + g1[1] * g2[1]) / den)
    den = g1[2] ** 2 - g2[2] ** 2
    if abs(den) > 1e-12:
        cands.append(-(g1[0] ** 2 + g1[1] ** 2 - g2[0] ** 2 - g2[1] ** 2) / den)
    good = [c for c in cands if c > 0]
    f = float(np.sqrt(np.median(good))) if good else float(w)
    f = float(np.clip(f, 0.2 * w, 10 * w))
    Kinv = np.diag([1 / f, 1 / f, 1.0])
    a1, a2, a3 = Kinv @ G[:, 0], Kinv @ G[:, 1], Kinv @ G[:, 2]
    lam = 2.0 / (np.linalg.norm(a1) + np.linalg.norm(a2))
    if (lam * a3)[2] < 0:  # the court must lie in front of the camera
        lam = -lam
    r1, r2, t = lam * a1, lam * a2, lam * a3
    U, _, Vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1, 1, -1]) @ Vt
    cam = CameraModel(image_size, f, cx, cy, R, t)
    p = _Params(cam, ("r0", "r1", "r2", "t0", "t1", "t2", "f"))

    def resid(x):
        return (p.camera(x).project(xyz) - uv).ravel()

    sol = least_squares(resid, p.x0, method="lm" if len(names) >= 4 else "trf")
    out = p.camera(sol.x)
    if not np.all(np.isfinite(out.project(xyz))):
        raise ValueError("no camera explains the clicked points")
    return out


# --- automatic initial pose: Hough lines and court-line hypotheses ------------------------


def _hough_lines(mask: np.ndarray, max_lines: int) -> np.ndarray:
    """(N, 2) distinct straight lines (rho px, theta rad) of a binary mask, strongest first.

    Sequential Hough transform: take the strongest line, erase the mask pixels along it (a
    band a few pixels wide, so a thick or slightly bent line is not found twice), repeat.
    """
    h, w = mask.shape
    work = mask.copy()
    threshold = max(15, int(0.05 * min(w, h)))
    band = max(3, round(0.008 * max(w, h)))
    kept = []
    for _ in range(max_lines):
        lines = cv2.HoughLines(work, 1, np.pi / 360, threshold)
        if lines is None or len(lines) == 0:
            break
        rho, theta = (float(x) for x in lines[0, 0])
        kept.append((rho, theta))
        a, b = np.cos(theta), np.sin(theta)
        x0, y0, far = a * rho, b * rho, 4.0 * (w + h)
        p1 = (int(round(x0 - far * b)), int(round(y0 + far * a)))
        p2 = (int(round(x0 + far * b)), int(round(y0 - far * a)))
        cv2.line(work, p1, p2, 0, 2 * band + 1)
    return np.array(kept).reshape(-1, 2)


def _homogeneous(rho_theta: np.ndarray) -> np.ndarray:
    """(N, 3) lines a u + b v = c as homogeneous (cos, sin, -rho)."""
    return np.column_stack([np.cos(rho_theta[:, 1]), np.sin(rho_theta[:, 1]), -rho_theta[:, 0]])


def _court_outline_samples(spacing_m: float) -> np.ndarray:
    """(N, 2) floor points (metres) along every centre-line, ``spacing_m`` apart."""
    pts = []
    for _, a, b in CENTRE_LINES:
        t = np.linspace(0, 1, max(2, int(np.linalg.norm(b - a) / spacing_m)))
        pts.append((a + t[:, None] * (b - a))[:, :2])
    return np.vstack(pts)


def auto_clicks(image_bgr: np.ndarray, config: LandmarkConfig) -> dict[str, tuple[float, float]]:
    """The four doubles corners found without help: a floor -> image homography hypothesis.

    Straight lines of the line evidence (Hough) are split into two directions; every pair
    of lines of one direction, taken as the back boundaries, with every pair of the other,
    taken as the doubles side lines, gives a homography; the one whose projected court covers
    the most line pixels, less the court pixels off the lines, wins (an Hough-and-model
    search as in Farin et al. 2004). The court is symmetric, so
    which end is "near" comes from ``config.auto_camera_end`` (the camera stands beyond that
    end; +x is then to the camera's right). Raises ValueError if no hypothesis fits.
    """
    h, w = image_bgr.shape[:2]
    scale = min(1.0, config.coarse_max_side_px / max(w, h))
    small = cv2.resize(image_bgr, (round(w * scale), round(h * scale)),
                       interpolation=cv2.INTER_AREA) if scale < 1 else image_bgr
    kernel = config.tophat_kernel_px or max(5, round(w / 100))
    ev = line_evidence(small, max(5, round(kernel * scale)))
    mask = line_mask(ev, 0.15)  # strong lines only: a textured floor's ridges make no Hough lines
    lines = _hough_lines(mask, config.auto_max_lines)
    if len(lines) < 4:
        raise ValueError(f"only {len(lines)} straight lines found")
    ang = np.column_stack([np.cos(2 * lines[:, 1]), np.sin(2 * lines[:, 1])]).astype(np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    _, label, _ = cv2.kmeans(ang, 2, None, crit, 5, cv2.KMEANS_PP_CENTERS)
    label = label.ravel()
    fams = [_homogeneous(lines[label == k]) for k in (0, 1)]
    if min(len(f) for f in fams) < 2:
        raise ValueError("court lines of only one direction found")
    # scored on every line pixel above the noise (the far, faint lines count too)
    dist = cv2.distanceTransform(1 - line_mask(ev, 0.0), cv2.DIST_L2, 5)
    near_line = (dist < 2.0).ravel()  # Hough lines miss the lens's slight bending
    outline = _court_outline_samples(0.05)
    floor_pts = np.column_stack([outline, np.ones(len(outline))])
    X, Y = _X_HALF_M, _Y_HALF_M
    court_quad = np.array([[-X, -Y], [X, -Y], [X, Y], [-X, Y]], dtype=np.float64)
    best = (0, None)
    sh, sw = small.shape[:2]
    min_area, min_side = 0.04 * sh * sw, 0.05 * np.hypot(sh, sw)
    for ys, xs in ((fams[0], fams[1]), (fams[1], fams[0])):
        cross = np.cross(ys[:, None, :], xs[None, :, :])  # (ny, nx, 3) all intersections
        with np.errstate(divide="ignore", invalid="ignore"):
            meet = cross[..., :2] / cross[..., 2:3]
        for i in range(len(ys)):
            for j in range(i + 1, len(ys)):
                for k in range(len(xs)):
                    for m in range(k + 1, len(xs)):
                        quad = _quad(meet[[i, i, j, j], [k, m, m, k]], min_area, min_side)
                        if quad is None:
                            continue
                        H = cv2.getPerspectiveTransform(court_quad.astype(np.float32),
                                                        quad.astype(np.float32))
                        q = floor_pts @ H.T
                        if np.any(q[:, 2] <= 0):
                            continue
                        uv = np.round(q[:, :2] / q[:, 2:3])
                        inside = (uv[:, 0] >= 0) & (uv[:, 0] < sw) & (uv[:, 1] >= 0) & (
                            uv[:, 1] < sh)
                        if inside.mean() < 0.5:
                            continue
                        idx = np.unique(uv[inside, 1].astype(int) * sw + uv[inside, 0].astype(int))
                        hits = int(np.count_nonzero(near_line[idx]))
                        score = hits - (len(idx) - hits)  # court pixels on lines minus off
                        if score > best[0]:
                            best = (score, quad)
    if best[1] is None or best[0] <= 0:
        raise ValueError("no court-shaped set of lines found")
    quad = (best[1] + 0.5) / scale - 0.5
    names = ["near_left_doubles_corner", "near_right_doubles_corner",
             "far_right_doubles_corner", "far_left_doubles_corner"]
    clicks = {n: (float(u), float(v)) for n, (u, v) in zip(names, quad, strict=True)}
    cam = camera_from_clicks(clicks, (w, h))
    if (cam.centre_m[1] > 0) != (config.auto_camera_end == "far"):
        rotated = [names[2], names[3], names[0], names[1]]  # the court turned by 180 degrees
        clicks = {n: (float(u), float(v)) for n, (u, v) in zip(rotated, quad, strict=True)}
    return clicks


def _quad(quad: np.ndarray, min_area_px2: float, min_side_px: float) -> np.ndarray | None:
    """(4, 2) image corners of the court quad from the crossings of two 'back' and two
    'side' lines, ordered as the court corners (-X,-Y), (X,-Y), (X,Y), (-X,Y) with the
    proper orientation; None for a degenerate or self-crossing quad."""
    if not np.all(np.isfinite(quad)):
        return None
    u, v = quad[:, 0], quad[:, 1]
    area = 0.5 * np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v)
    sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
    if abs(area) < min_area_px2 or sides.min() < min_side_px:
        return None  # a sliver or a speck: not a whole court filling part of the view
    if area > 0:  # a court seen from above has negative area in (u, v down): mirror it
        quad = quad[[1, 0, 3, 2]]
    # reject self-intersecting quads (lines of a pair crossing inside the court)
    d = np.roll(quad, -1, axis=0) - quad
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    if not (np.all(cross < 0) or np.all(cross > 0)):
        return None
    return quad


# --- coarse stage: chamfer match ------------------------------------------------------------


def _chamfer_fit(camera: CameraModel, evidence: np.ndarray, config: LandmarkConfig,
                 fit_kappa2: bool) -> CameraModel:
    """Pull the projected centre-lines onto the thresholded evidence (distance transform)."""
    mask = line_mask(evidence, 0.0)  # every line pixel above the noise: the faint far lines too
    dist = cv2.distanceTransform(1 - mask, cv2.DIST_L2, 5).astype(np.float32)
    free = ["r0", "r1", "r2", "t0", "t1", "t2", "f", "k1"] + (["k2"] if fit_kappa2 else [])
    samples = model_samples(camera, 3.0, 0.0)
    for trunc in config.chamfer_truncate_px:
        p = _Params(camera, tuple(free))

        def resid(x, p=p, trunc=trunc, xyz=samples["xyz"]):
            cam = p.camera(x)
            uv = cam.project(xyz)
            inside = cam.in_image(uv) & np.isfinite(uv).all(axis=1)
            r = np.full(len(uv), trunc, dtype=float)
            r[inside] = np.minimum(_bilinear(dist, uv[inside]), trunc)
            return r / np.sqrt(len(r))

        sol = least_squares(resid, p.x0, diff_step=1e-4, x_scale="jac", max_nfev=60 * len(free))
        camera = p.camera(sol.x)
        samples = model_samples(camera, 3.0, 0.0)
    return camera


# --- fine stage: sub-pixel ridge points and the line fit -------------------------------------


def _projected_normals(camera: CameraModel, xyz: np.ndarray, direc: np.ndarray,
                       step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Projected points (N, 2) and the unit image normals (N, 2) of the lines through them."""
    uv = camera.project(xyz)
    tan = camera.project(xyz + step_m * direc) - camera.project(xyz - step_m * direc)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    return uv, np.column_stack([-tan[:, 1], tan[:, 0]])


def ridge_points(evidence: np.ndarray, uv: np.ndarray, normal: np.ndarray,
                 halfwidth_px: np.ndarray | float,
                 min_contrast: float) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel centres of the bright ridge crossing each perpendicular profile.

    uv, normal : (N, 2) profile centres and unit directions (raw pixels).
    halfwidth_px : scalar or (N,), how far from uv the ridge may be searched.
    Returns offsets (N,) along the normal (pixels) and a validity mask (N,): the profile's
    peak must stand ``min_contrast`` over the profile's low end, and not at the window's end.
    The centre is the centroid of the evidence above half the peak, around the peak (and
    within the window), which is unbiased for any symmetric strip profile.
    """
    hw = np.broadcast_to(np.asarray(halfwidth_px, dtype=float), (len(uv),))
    step = 0.25
    reach = float(hw.max()) + 4.0 if len(uv) else 4.0
    t = np.arange(-reach, reach + 1e-9, step)
    pts = uv[:, None, :] + t[None, :, None] * normal[:, None, :]
    prof = _bilinear(evidence, pts.reshape(-1, 2)).reshape(len(uv), len(t)).astype(float)
    inner = np.abs(t)[None, :] <= hw[:, None]
    k = np.argmax(np.where(inner, prof, -np.inf), axis=1)
    rows = np.arange(len(uv))
    peak = prof[rows, k]
    base = np.percentile(prof, 20, axis=1)
    valid = (peak - base > min_contrast) & (np.abs(t[k]) < hw - 0.5 * step)
    half = base + 0.5 * (peak - base)
    offsets = np.full(len(uv), np.nan)
    for i in np.nonzero(valid)[0]:
        lo = k[i]
        lim = hw[i] + 1.0
        while lo > 0 and prof[i, lo - 1] > half[i] and t[lo - 1] >= -lim:
            lo -= 1
        hi = k[i]
        while hi < len(t) - 1 and prof[i, hi + 1] > half[i] and t[hi + 1] <= lim:
            hi += 1
        wts = prof[i, lo : hi + 1] - half[i]
        if lo == 0 or hi == len(t) - 1 or wts.sum() <= 0:
            valid[i] = False
            continue
        offsets[i] = float(np.sum(wts * t[lo : hi + 1]) / wts.sum())
    return offsets, valid


def _parallel_gap_m(xyz: np.ndarray, direc: np.ndarray) -> np.ndarray:
    """(N,) floor distance (metres) from each centre-line point to the nearest parallel line."""
    along_x = np.abs(direc[:, 0]) > 0.5
    ys = sorted({round(float(a[1]), 6) for _, a, b in CENTRE_LINES if a[1] == b[1]})
    xs = sorted({round(float(a[0]), 6) for _, a, b in CENTRE_LINES if a[0] == b[0]})
    out = np.empty(len(xyz))
    for i, (p, ax) in enumerate(zip(xyz, along_x, strict=True)):
        own, others = (p[1], ys) if ax else (p[0], xs)
        gaps = [abs(o - own) for o in others if abs(o - own) > 1e-6]
        out[i] = min(gaps)
    return out


def search_halfwidths_px(camera: CameraModel, xyz: np.ndarray, direc: np.ndarray,
                         halfwidth_px: float) -> np.ndarray:
    """(N,) ridge search half-widths: ``halfwidth_px``, but under half the image distance to
    the nearest parallel line, so the search never reaches the neighbouring line."""
    gap = _parallel_gap_m(xyz, direc)
    perp = np.column_stack([-direc[:, 1], direc[:, 0], np.zeros(len(direc))])
    d_px = np.linalg.norm(camera.project(xyz + gap[:, None] * perp) - camera.project(xyz), axis=1)
    d_px = np.where(np.isfinite(d_px), d_px, 0.0)
    return np.minimum(halfwidth_px, 0.45 * d_px)


def _line_fit(camera: CameraModel, xyz: np.ndarray, direc: np.ndarray, targets: np.ndarray,
              free: tuple[str, ...], prior_sigma_px: float) -> CameraModel:
    """Fit the camera to image points ``targets`` (N, 2) lying on the centre-lines at ``xyz``.

    Residual: the distance of each target to the projected line, measured along the
    projected line's normal at the model point (sliding along the line costs nothing).
    A weak Gaussian prior keeps the principal point near the start.
    """
    p = _Params(camera, free)
    c0 = np.array([camera.cx, camera.cy])

    def resid(x):
        cam = p.camera(x)
        uv, n = _projected_normals(cam, xyz, direc)
        r = np.sum((targets - uv) * n, axis=1)
        prior = (np.array([cam.cx, cam.cy]) - c0) / prior_sigma_px
        return np.concatenate([np.nan_to_num(r, nan=1e3), prior])

    sol = least_squares(resid, p.x0, loss="soft_l1", f_scale=1.0, x_scale="jac", max_nfev=200)
    return p.camera(sol.x)


def _fine_fit(camera: CameraModel, evidence: np.ndarray, config: LandmarkConfig,
              fit_kappa2: bool) -> tuple[CameraModel, dict]:
    """Iterate: sample the lines, find the ridge centres, reject outliers, fit the camera."""
    noise = _noise_level(evidence)
    w = camera.image_size[0]
    prior = config.principal_point_prior_fraction * w
    last: dict = {}
    for hw in config.search_halfwidth_px:
        s = model_samples(camera, config.sample_spacing_px, hw + 5.0)
        if len(s["xyz"]) == 0:
            break
        uv, n = _projected_normals(camera, s["xyz"], s["dir"])
        hws = search_halfwidths_px(camera, s["xyz"], s["dir"], hw)
        off, valid = ridge_points(evidence, uv, n, hws, config.min_peak_contrast * noise)
        if valid.sum() < config.min_line_points:
            last = {"n": int(valid.sum())}
            break
        xyz, direc = s["xyz"][valid], s["dir"][valid]
        targets = uv[valid] + off[valid, None] * n[valid]
        free = ("r0", "r1", "r2", "t0", "t1", "t2", "f", "cx", "cy", "k1") + (
            ("k2",) if fit_kappa2 else ())
        keep = np.ones(len(xyz), dtype=bool)
        for _ in range(3):  # fit, drop outliers, refit
            camera = _line_fit(camera, xyz[keep], direc[keep], targets[keep], free, prior)
            p_uv, p_n = _projected_normals(camera, xyz, direc)
            r = np.sum((targets - p_uv) * p_n, axis=1)
            sigma = max(1.4826 * np.median(np.abs(r[keep])), 0.1)
            new_keep = np.abs(r) < config.outlier_sigma * sigma
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        last = {"xyz": xyz[keep], "dir": direc[keep], "uv": targets[keep],
                "line": s["line"][valid][keep], "resid": r[keep], "n": int(keep.sum()),
                "coverage": float(keep.sum() / len(s["xyz"]))}
    if config.use_net_tape and "resid" in last:
        camera, last = _with_tape(camera, evidence, config, last, free, prior, noise)
    return camera, last


def _with_tape(camera: CameraModel, evidence: np.ndarray, config: LandmarkConfig, fit: dict,
               free: tuple[str, ...], prior: float, noise: float) -> tuple[CameraModel, dict]:
    """Add the net tape to a finished floor fit, if it is there: its strip is searched in a
    narrow window around the floor fit's projection, away from any floor line's image (no
    ambiguity), and accepted only when enough of it is found, the joint fit keeps it within
    the floor's residual spread, and the floor's own residuals do not grow. Else the floor
    fit stands unchanged (a court seen without its net, or the tape hidden)."""
    hw = config.search_halfwidth_px[-1]
    t = tape_samples(camera, config.sample_spacing_px, hw + 5.0)
    if len(t["xyz"]) < config.min_tape_points:
        return camera, fit
    uv, n = _projected_normals(camera, t["xyz"], t["dir"])
    clear = _clear_of_floor_lines_px(camera, uv, hw + 3.0)  # no floor line in the window
    off, valid = ridge_points(evidence, uv, n, hw, config.min_peak_contrast * noise)
    valid &= clear
    if valid.sum() < max(config.min_tape_points, 0.5 * clear.sum()):
        return camera, fit
    xyz = np.vstack([fit["xyz"], t["xyz"][valid]])
    direc = np.vstack([fit["dir"], t["dir"][valid]])
    targets = np.vstack([fit["uv"], uv[valid] + off[valid, None] * n[valid]])
    joint = _line_fit(camera, xyz, direc, targets, free, prior)
    p_uv, p_n = _projected_normals(joint, xyz, direc)
    r = np.sum((targets - p_uv) * p_n, axis=1)
    floor = np.arange(len(xyz)) < len(fit["xyz"])
    floor_rms, old_rms = np.sqrt(np.mean(r[floor] ** 2)), np.sqrt(np.mean(fit["resid"] ** 2))
    sigma = max(1.4826 * np.median(np.abs(r[floor])), 0.1)
    if floor_rms > 1.2 * old_rms or np.any(np.abs(r[~floor]) > config.outlier_sigma * sigma):
        return camera, fit
    line = np.concatenate([fit["line"], np.full(int((~floor).sum()), TAPE_LINE)])
    return joint, {**fit, "xyz": xyz, "dir": direc, "uv": targets, "line": line, "resid": r,
                   "n": len(xyz), "tape_points": int((~floor).sum())}


def _clear_of_floor_lines_px(camera: CameraModel, uv: np.ndarray, clearance_px: float
                             ) -> np.ndarray:
    """(N,) True where image points are farther than clearance_px from every projected floor
    centre-line (in front of the camera)."""
    pts = np.vstack([a + np.linspace(0, 1, max(int(np.linalg.norm(b - a) / 0.02), 2))[:, None]
                     * (b - a) for _, a, b in CENTRE_LINES])
    pts = pts[camera.depth_m(pts) > 0]
    q = camera.project(pts)
    q = q[np.all(np.isfinite(q), axis=1)]
    if len(q) == 0:
        return np.ones(len(uv), bool)
    d2 = ((uv[:, None, :] - q[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    return d2 > clearance_px**2


# --- landmarks and overlay -----------------------------------------------------------------


def _lines_through(xyz: np.ndarray) -> list[int]:
    """Indices into CENTRE_LINES of the centre-lines passing through a floor point."""
    out = []
    for i, (_, a, b) in enumerate(CENTRE_LINES):
        d = b - a
        t = np.clip(np.dot(xyz - a, d) / np.dot(d, d), 0, 1)
        if np.linalg.norm(a + t * d - xyz) < 1e-6:
            out.append(i)
    return out


def _local_correction(camera: CameraModel, evidence: np.ndarray, p: np.ndarray, line: int,
                      config: LandmarkConfig, min_contrast: float) -> np.ndarray | None:
    """(a, b, se_a): the line's measured offset from its projection near floor point ``p``.

    Ridge offsets o (pixels, along the projected normal) at signed distances s (metres) along
    the line, for s in [clearance, support], fitted robustly by o = a + b s. None if fewer
    than 8 points (or under 60 % of the samples) lie on the fitted line: not seen near p.
    """
    _, a, b = CENTRE_LINES[line]
    d = (b - a) / np.linalg.norm(b - a)
    s = np.arange(-config.min_landmark_support_m, config.min_landmark_support_m + 1e-9, 0.02)
    s = s[np.abs(s) > 2 * _CLEARANCE_M]
    pts = p + s[:, None] * d
    inside = (np.dot(pts - a, d) >= 0) & (np.dot(pts - a, d) <= np.linalg.norm(b - a))
    pts, s = pts[inside], s[inside]
    if len(s) < 5:
        return None
    uv, n = _projected_normals(camera, pts, np.repeat(d[None], len(s), axis=0))
    ok = camera.in_image(uv, config.search_halfwidth_px[0] + 5.0)
    dirs = np.repeat(d[None], len(s), axis=0)
    hws = search_halfwidths_px(camera, pts, dirs, config.search_halfwidth_px[1])
    off, valid = ridge_points(evidence, uv, n, hws, min_contrast)
    valid &= ok
    if valid.sum() < 5:
        return None
    o, ss = off[valid], s[valid]
    keep = np.ones(len(o), dtype=bool)
    for _ in range(3):
        coef = np.polyfit(ss[keep], o[keep], 1)
        r = o - np.polyval(coef, ss)
        sigma = max(1.4826 * np.median(np.abs(r[keep])), 0.1)
        keep = np.abs(r) < 3.0 * sigma
        if keep.sum() < 8 or keep.sum() < 0.6 * len(s):
            return None  # too few, or too many points off a line: occluded or cluttered
    sk = ss[keep]
    # standard error of the offset at the landmark (s = 0), extrapolated for a corner
    se = sigma * np.sqrt(1.0 / len(sk) + sk.mean() ** 2 / max(np.sum((sk - sk.mean()) ** 2),
                                                               1e-12))
    return np.array([coef[1], coef[0], se])


def _measured_intersection(camera: CameraModel, evidence: np.ndarray, p: np.ndarray,
                           lines: list[int], config: LandmarkConfig,
                           min_contrast: float) -> tuple[np.ndarray, float] | None:
    """(2,) raw pixel where the two lines through ``p``, as measured nearby, cross, and its
    standard error (px); None where a line is not measured.

    Each line near p is its projection moved by its local correction a + b s along the
    normal; the crossing is solved to first order about the projection of p.
    """
    if len(lines) != 2:
        return None
    q = camera.project(p[None])[0]
    rows, ses = [], []
    for li in lines:
        corr = _local_correction(camera, evidence, p, li, config, min_contrast)
        if corr is None:
            return None
        _, a, b = CENTRE_LINES[li]
        d = (b - a) / np.linalg.norm(b - a)
        uv, n = _projected_normals(camera, p[None], d[None])
        g = camera.project((p + 0.01 * d)[None])[0] - camera.project((p - 0.01 * d)[None])[0]
        g /= 0.02  # pixels per metre along the line, image direction
        rows.append((g + corr[1] * n[0], n[0], corr[0]))
        ses.append(corr[2])
    (ga, na, oa), (gb, nb, ob) = rows
    M = np.column_stack([ga, -gb])
    if abs(np.linalg.det(M)) < 1e-9:
        return None

    def crossing(oa: float, ob: float) -> np.ndarray:
        # q + sA ga + oa na = q + sB gb + ob nb, solved for sA
        sa, _ = np.linalg.solve(M, ob * nb - oa * na)
        return q + sa * ga + oa * na

    m = crossing(oa, ob)
    # error propagation: lines crossing at a shallow angle magnify the offsets' errors
    ja = np.linalg.norm(crossing(oa + 1.0, ob) - m)
    jb = np.linalg.norm(crossing(oa, ob + 1.0) - m)
    return m, float(np.hypot(ja * ses[0], jb * ses[1]))


def visible_landmarks(camera: CameraModel, fit: dict, evidence: np.ndarray,
                      config: LandmarkConfig, use_local: bool) -> tuple[Landmarks, np.ndarray]:
    """Floor landmarks inside the image whose two lines both have accepted points nearby,
    and the points on the net tape's top where the fit used the tape (_tape_landmarks).

    Each is placed at the fitted camera's projection, unless its two lines are measured
    (locally) to cross clearly elsewhere -- farther than ``local_override_px`` and 3 line
    RMS -- where the lens model does not follow the real lens (a wide-angle image's rim);
    then at the measured crossing. Also returns (N,) measured-vs-model px (NaN: not measured).
    Each landmark carries its ``sigma_px`` (:func:`projected_landmark_sigma_px`, or the
    measured crossing's standard error where that is larger).
    """
    names, xyz, uv, gaps, sigmas = [], [], [], [], []
    rms = float(np.sqrt(np.mean(fit["resid"] ** 2)))
    model_sigma = projected_landmark_sigma_px(rms, len(fit["resid"]), camera.kappa2 != 0.0)
    min_contrast = config.min_peak_contrast * _noise_level(evidence)
    for lm in court.LANDMARKS:
        if not lm.on_floor:
            continue  # net-post tops and tape: not verified in the image, left out
        p = np.array(lm.xyz_m)
        q = camera.project(p[None])[0]
        if camera.depth_m(p[None])[0] <= 0 or not camera.in_image(q, config.landmark_margin_px):
            continue
        lines = _lines_through(p)
        supported = True
        for li in lines:
            on_line = fit["line"] == li
            near = np.linalg.norm(fit["xyz"][on_line] - p, axis=1) < config.min_landmark_support_m
            supported &= int(near.sum()) >= 3
        if not supported:
            continue
        meas = None
        if use_local:
            meas = _measured_intersection(camera, evidence, p, lines, config, min_contrast)
        m, se = meas if meas is not None else (q, np.inf)
        gap = float(np.linalg.norm(m - q)) if meas is not None else np.inf
        floor_px = max(config.local_override_px, 3.0 * rms, 4.0 * se)
        local = floor_px < gap < config.search_halfwidth_px[1]
        q_out = m if local else q
        names.append(lm.name)
        xyz.append(p)
        uv.append(q_out)
        gaps.append(gap if np.isfinite(gap) else float("nan"))
        sigmas.append(max(model_sigma, float(se)) if local else model_sigma)
    for name, p in _tape_landmarks(camera, fit, config):
        names.append(name)
        xyz.append(p)
        uv.append(camera.project(p[None])[0])
        gaps.append(float("nan"))
        # the tape's own height is known to NET_TAPE_HEIGHT_SIGMA_M only, in pixels there
        height_px = camera.f_px * court.NET_TAPE_HEIGHT_SIGMA_M / camera.depth_m(p[None])[0]
        sigmas.append(max(model_sigma, float(height_px)))
    lms = Landmarks(tuple(names), np.array(xyz).reshape(-1, 3), np.array(uv).reshape(-1, 2),
                    np.array(sigmas, dtype=float))
    return lms, np.array(gaps)


def _tape_landmarks(camera: CameraModel, fit: dict, config: LandmarkConfig) -> list:
    """(name, xyz) of the points on the top of the net tape (``court.TAPE_LANDMARKS``) that
    the fitted tape supports: min_tape_points tape points accepted, 3 of them near it."""
    tape = fit["xyz"][fit["line"] == TAPE_LINE]
    if len(tape) < config.min_tape_points:
        return []
    out = []
    for lm in court.TAPE_LANDMARKS:
        p = np.array(lm.xyz_m)
        q = camera.project(p[None])[0]
        near = np.abs(tape[:, 0] - p[0]) < config.min_landmark_support_m
        if near.sum() >= 3 and camera.in_image(q, config.landmark_margin_px):
            out.append((lm.name, p))
    return out


LINE_POINTS_PER_INDEPENDENT = 16  # see projected_landmark_sigma_px


def projected_landmark_sigma_px(rms_px: float, n_points: int, with_kappa2: bool) -> float:
    """1-sigma per axis of a landmark placed by projecting the fitted court (pixels).

    A least-squares fit of p parameters to n independent points of residual RMS s predicts
    the model at the data with a mean variance s^2 p / n. Points 4 px apart along a painted
    strip are not independent (the strip's blur and its edges' texture span many of them):
    on the simulated rigs the landmarks' actual error was 0.8-6x that formula (median 1.6x),
    so n counts as n / LINE_POINTS_PER_INDEPENDENT (4x the formula). Errors of the court
    itself (lines painted off their nominal place) are not in it.
    """
    n_par = 11 if with_kappa2 else 10  # pose 6, f, kappa1, principal point 2 (+ kappa2)
    n_eff = max(n_points / LINE_POINTS_PER_INDEPENDENT, n_par + 1.0)
    return float(rms_px * np.sqrt(n_par / n_eff))


def merge_clicked(found: Landmarks, clicked: Landmarks) -> Landmarks:
    """The found landmarks plus the clicked ones the finder does not give (net-post tops and
    tape, crossings it could not verify), those without a ``sigma_px`` of their own (clicks)."""
    have = set(found.names)
    extra = np.array([n not in have for n in clicked.names], dtype=bool)
    more = clicked.subset(extra)

    def sigma(lm: Landmarks) -> np.ndarray:  # NaN: a click
        return lm.sigma_px if lm.sigma_px is not None else np.full(len(lm.names), np.nan)

    return Landmarks(found.names + more.names, np.r_[found.xyz_m, more.xyz_m].reshape(-1, 3),
                     np.r_[found.uv_px, more.uv_px].reshape(-1, 2),
                     np.r_[sigma(found), sigma(more)])


def draw_overlay(image_bgr: np.ndarray, camera: CameraModel | None,
                 landmarks: Landmarks | None) -> np.ndarray:
    """(h, w, 3) uint8: the fitted court's centre-lines (thin red) and landmark crosses."""
    out = image_bgr.copy()
    if camera is None:
        return out
    w = camera.image_size[0]
    thick = max(1, round(w / 1500))
    for _, a, b in CENTRE_LINES:
        pts = a + np.linspace(0, 1, 200)[:, None] * (b - a)
        uv = camera.project(pts)
        ok = (camera.depth_m(pts) > 0) & np.isfinite(uv).all(axis=1)
        ok &= camera.in_image(uv, -0.2 * w)
        if ok.sum() >= 2:
            poly = np.round(uv[ok] * 16).astype(np.int32)  # 4 fractional bits
            cv2.polylines(out, [poly], False, (0, 0, 255), thick, cv2.LINE_AA, shift=4)
    if landmarks is not None:
        size = max(4, round(w / 200))
        for name, (u, v) in zip(landmarks.names, landmarks.uv_px, strict=True):
            c = (int(round(u)), int(round(v)))
            cv2.drawMarker(out, c, (0, 255, 0), cv2.MARKER_CROSS, size, thick)
            cv2.putText(out, name, (c[0] + 3, c[1] - 3), cv2.FONT_HERSHEY_SIMPLEX,
                        0.25 * thick + 0.1, (0, 255, 255), 1, cv2.LINE_AA)
    return out


def is_wide_angle(camera: CameraModel, corner_fraction: float = 0.08) -> bool:
    """True where radial distortion moves the image corner by more than ``corner_fraction``
    of its radius: then kappa2 is fitted too, and Tsai's two terms may still miss the rim."""
    r0 = 0.5 * float(np.hypot(*camera.image_size))
    return abs(camera.kappa1 * r0**2 + camera.kappa2 * r0**4) > corner_fraction


# --- the finder ----------------------------------------------------------------------------


def _empty_landmarks() -> Landmarks:
    return Landmarks((), np.zeros((0, 3)), np.zeros((0, 2)))


def _failure(image_bgr: np.ndarray, reason: str, camera: CameraModel | None = None,
             rms: float = float("nan"), n: int = 0) -> LandmarkResult:
    return LandmarkResult(False, reason, _empty_landmarks(), camera, rms, n,
                          draw_overlay(image_bgr, camera, None))


def find_landmarks(image_bgr: np.ndarray, config: LandmarkConfig | None = None,
                   clicks: dict[str, tuple[float, float]] | None = None,
                   initial_camera: CameraModel | None = None) -> LandmarkResult:
    """Find the court lines in a background frame and return the visible landmarks.

    image_bgr : (h, w, 3) uint8 BGR frame (players may be in it; a median is better).
    clicks : {landmark name: (u, v) raw pixels}, >= 4 rough floor landmarks; or
    initial_camera : a rough camera of this view (e.g. another tool's calibration); or
    neither: the automatic start (``auto_clicks``; straight court lines needed, so it works
    for ordinary lenses, not for a strongly bending wide-angle one).
    Never raises on a fit that cannot succeed: ``ok`` is False with ``reason``.
    """
    config = config or LandmarkConfig()
    if image_bgr is None or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise ValueError("image_bgr must be an (h, w, 3) BGR image")
    h, w = image_bgr.shape[:2]
    if initial_camera is not None:
        camera = initial_camera
        if tuple(camera.image_size) != (w, h):
            s = w / camera.image_size[0]
            camera = scaled_camera(camera, s)
    elif clicks:
        try:
            camera = camera_from_clicks(clicks, (w, h))
        except ValueError as e:
            return _failure(image_bgr, f"clicks: {e}")
    else:
        try:
            camera = camera_from_clicks(auto_clicks(image_bgr, config), (w, h))
        except ValueError as e:
            return _failure(image_bgr, f"automatic start failed ({e}): give 4 clicks or a "
                                       "rough camera")
    kernel = config.tophat_kernel_px or max(5, round(w / 100))
    scale = min(1.0, config.coarse_max_side_px / max(w, h))
    small = cv2.resize(image_bgr, (round(w * scale), round(h * scale)),
                       interpolation=cv2.INTER_AREA) if scale < 1 else image_bgr
    coarse_ev = line_evidence(small, max(5, round(kernel * scale)))
    wide = config.fit_kappa2 if config.fit_kappa2 is not None else is_wide_angle(camera)
    coarse = _chamfer_fit(scaled_camera(camera, scale), coarse_ev, config, wide)
    camera = scaled_camera(coarse, 1.0 / scale)
    if config.fit_kappa2 is None:
        wide = is_wide_angle(camera)
    evidence = line_evidence(image_bgr, kernel)
    camera, fit = _fine_fit(camera, evidence, config, wide)
    n = fit.get("n", 0)
    if "resid" not in fit or n < config.min_line_points:
        return _failure(image_bgr, f"only {n} line points found along the court model", camera)
    rms = float(np.sqrt(np.mean(fit["resid"] ** 2)))
    camera = replace(camera, rms_px=rms)
    if fit["coverage"] < config.min_line_coverage:
        # a court fitted one line off explains only part of its own lines
        return _failure(image_bgr, f"only {fit['coverage']:.0%} of the court's visible lines "
                                   "found where the fit puts them", camera, rms, n)
    if rms > config.max_rms_px:
        return _failure(image_bgr, f"court lines fit poorly (RMS {rms:.2f} px)", camera, rms, n)
    use_local = config.local_crossings
    if use_local is None:
        use_local = is_wide_angle(camera)
    lms, gaps = visible_landmarks(camera, fit, evidence, config, use_local)
    if len(lms.names) < 4:
        return _failure(image_bgr, f"only {len(lms.names)} landmarks verified", camera, rms, n)
    return LandmarkResult(True, "", lms, camera, rms, n, draw_overlay(image_bgr, camera, lms),
                          gaps, fit["coverage"])


def landmarks_from_video(path: str | Path, config: LandmarkConfig | None = None,
                         clicks: dict[str, tuple[float, float]] | None = None,
                         initial_camera: CameraModel | None = None) -> LandmarkResult:
    """``find_landmarks`` on a video's background median (or on an image file)."""
    config = config or LandmarkConfig()
    image = read_source_image(path, config.median_frames)
    return find_landmarks(image, config, clicks, initial_camera)


# --- files ---------------------------------------------------------------------------------


def read_clicks(path: str | Path) -> dict[str, tuple[float, float]]:
    """Read a clicks CSV ``name,u,v`` (>= 4 named floor landmarks). InputError on bad input."""
    from hawkeye.workspace import read_table

    path = Path(path)
    df = read_table(path, ["name", "u", "v"], "clicks")
    try:
        uv = df[["u", "v"]].to_numpy(dtype=float)
    except ValueError:
        raise InputError(path, "non-numeric u or v") from None
    names = [str(n).strip() for n in df["name"]]
    unknown = [n for n in names if n not in court.LANDMARKS_BY_NAME]
    if unknown:
        raise InputError(path, f"unknown landmark name(s): {', '.join(unknown[:5])}")
    if not np.isfinite(uv).all():
        raise InputError(path, "NaN or missing u, v")
    if len(set(names)) < 4 or any(not court.LANDMARKS_BY_NAME[n].on_floor for n in names):
        raise InputError(path, "need at least 4 distinct floor landmarks")
    return {n: (float(u), float(v)) for n, (u, v) in zip(names, uv, strict=True)}


def _floor_clicks(path: str | Path, clicked: Landmarks) -> dict[str, tuple[float, float]]:
    """The floor landmarks of a landmark file as the finder's start (>= 4 needed)."""
    floor = {n: (float(u), float(v)) for n, xyz, (u, v)
             in zip(clicked.names, clicked.xyz_m, clicked.uv_px, strict=True)
             if n in court.LANDMARKS_BY_NAME and court.LANDMARKS_BY_NAME[n].on_floor}
    if len(floor) < 4:
        raise InputError(path, f"only {len(floor)} known floor landmarks; the start needs 4")
    return floor


def run_landmarks(source: str | Path, out: str | Path, clicks_path: str | Path | None = None,
                  overlay_path: str | Path | None = None, frames: int | None = None,
                  camera_path: str | Path | None = None,
                  config: LandmarkConfig | None = None,
                  camera_end: str | None = None,
                  merge_path: str | Path | None = None) -> LandmarkResult:
    """The ``hawkeye landmarks`` command: find, then write the CSV (and overlay) atomically.

    Without clicks or a rough camera the start is automatic; ``camera_end`` (near|far) then
    says beyond which end of the court the camera stands (the court looks the same from both).
    ``merge_path`` : a landmark CSV of clicks (e.g. the rig's own): its floor landmarks are
    the start when neither clicks nor a camera are given, and the written file keeps those of
    its landmarks the finder does not give (:func:`merge_clicked`). It may be ``out`` itself.
    Raises InputError (naming SOURCE) when the court cannot be fitted; nothing is written then.
    """
    config = config or LandmarkConfig()
    if frames is not None:
        config = replace(config, median_frames=int(frames))
    if camera_end is not None:
        if camera_end not in ("near", "far"):
            raise InputError(None, f"--end must be near or far, not {camera_end!r}")
        config = replace(config, auto_camera_end=camera_end)
    clicks = read_clicks(clicks_path) if clicks_path is not None else None
    clicked = None
    if merge_path is not None:
        from hawkeye.workspace import read_landmarks

        clicked = read_landmarks(Path(merge_path))
    initial = None
    if camera_path is not None:
        from hawkeye.interop import read_camera_file

        initial = read_camera_file(camera_path).camera
    if clicks is None and initial is None and clicked is not None:
        clicks = _floor_clicks(merge_path, clicked)
    result = landmarks_from_video(source, config, clicks, initial)
    if not result.ok:
        raise InputError(source, f"court not found: {result.reason}")
    if clicked is not None:
        result = replace(result, landmarks=merge_clicked(result.landmarks, clicked))
    encoded = None
    if overlay_path is not None:
        overlay_path = Path(overlay_path)
        ok, encoded = cv2.imencode(overlay_path.suffix or ".png", result.overlay_bgr)
        if not ok:
            raise InputError(overlay_path, "cannot encode the overlay image (unknown suffix?)")
    write_landmarks(Path(out), result.landmarks)
    if encoded is not None:
        with atomic_file(overlay_path) as tmp:
            tmp.write_bytes(encoded.tobytes())
    return result


def landmarks_from_match(rig_path: str | Path, match_path: str | Path,
                         config: LandmarkConfig | None = None) -> dict[str, LandmarkResult]:
    """Both cameras' landmark files from the court lines in a match's videos, started from
    the rig's clicked landmarks, whose net posts and tape are kept (:func:`run_landmarks`
    with ``merge_path``). The first time, the clicks are saved as ``<camera>.clicks.csv``;
    later runs start from that file again, so repeating this is idempotent."""
    import shutil

    from hawkeye.workspace import Match, Rig

    rig, match = Rig(rig_path), Match(match_path)
    out = {}
    for cam in ("left", "right"):
        clicks = rig.clicks_path(cam)
        if not clicks.exists():
            shutil.copyfile(rig.landmarks_path(cam), clicks)
        out[cam] = run_landmarks(match.video_path(cam), rig.landmarks_path(cam),
                                 config=config, merge_path=clicks)
    return out


def make_nycu_landmarks(shared_dir: str | Path, workspace: str | Path,
                        config: LandmarkConfig | None = None) -> dict[str, LandmarkResult]:
    """Landmarks of the real NYCU rig (``shared/data/nycu-cv2024-badminton-2cam``).

    Lays out the workspace with ``hawkeye.nycu.make_workspace`` (rig ``nycu``, one match per
    rally), then, per camera, fits the court on the median of the first rally's video
    starting from the dataset's rough cfg calibration, and writes
    ``calibration/nycu/left.csv`` / ``right.csv`` and ``overlay_left.png`` / ``_right.png``.
    Next: ``hawkeye calibrate WS/calibration/nycu``. Raises InputError if a camera fails.
    """
    from hawkeye import nycu
    from hawkeye.interop import read_nycu_cfg
    from hawkeye.workspace import Rig

    config = config or LandmarkConfig()
    nycu.make_workspace(shared_dir, workspace)
    rally = nycu.rally_folders(Path(shared_dir))[0]
    rig = Rig(Path(workspace) / "calibration" / nycu.RIG_NAME)
    results = {}
    for cam, stem in nycu.CAMERA_FILES.items():
        rough = read_nycu_cfg(rally / f"{stem}.cfg").camera
        result = landmarks_from_video(rally / f"{stem}.mp4", config, initial_camera=rough)
        if not result.ok:
            raise InputError(rally / f"{stem}.mp4", f"court not found: {result.reason}")
        rig.write_landmarks(cam, result.landmarks)
        ok, buf = cv2.imencode(".png", result.overlay_bgr)
        with atomic_file(rig.path / f"overlay_{cam}.png") as tmp:
            tmp.write_bytes(buf.tobytes())
        results[cam] = result
    return results
