"""Camera calibration from named landmarks: Tsai (1987), plus Zhang's chessboard path (OpenCV).

Tsai, R. Y. (1987), "A versatile camera calibration technique for high-accuracy 3D machine
vision metrology using off-the-shelf TV cameras and lenses", IEEE J. Robotics and Automation
RA-3(4). Reg Willson's reference implementation (v3.0b3) fixes the conventions used here.

Everything is in pixels, the model of :class:`hawkeye.camera.CameraModel`:
``X_cam = R @ X_court + T``; ideal image ``x_u = f_px X_cam / Z_cam``; Tsai's radial term on the
distorted radius ``x_u = x_d (1 + kappa1 r_d^2)``; raw pixel ``u = sx x_d + cx``, ``v = y_d + cy``.
With a pixel pitch (dx, dy) in mm the model stays in pixels of height dy: f_mm = f_px * dy,
kappa1 [1/mm^2] = kappa1 [1/px^2] / dy^2, and Tsai's sx (on dx) is ours times dx / dy.

Per camera:

1. Radial alignment constraint (RAC), solved linearly in its homogeneous form (SVD; this also
   works where Tsai's inhomogeneous form divides by Ty ~ 0, i.e. when the world origin lies near
   the image's centre row). Coplanar landmarks (one plane, rotated to Z = 0): 5 unknowns with sx
   known, full R recovered from the 2x2 block as Tsai does (|Ty| = 1 / largest singular value of
   the block, which is Tsai's closed form). Non-coplanar: 7 unknowns, which also give sx (with
   fewer than 3 landmarks off the main plane, e.g. floor + one post top, stage 1 uses the plane).
   The sign of Ty from the landmark farthest from the image centre; R orthonormalised by SVD.
2. f and Tz linearly (kappa1 = 0); if f < 0 the coplanar solution is on the wrong branch and
   r3, r6, r7, r8 change sign (as in Tsai's paper and Willson's code). Then f, Tz, kappa1 by
   non-linear least squares (Willson's "basic" calibration), then all parameters (R as a
   rotation vector, T, f, kappa1, cx, cy, and sx for non-coplanar landmarks where they
   determine it) minimising the raw-pixel reprojection error, converged
   (``TsaiConfig.optimiser = "willson-lmdif"`` reproduces Willson's own optimiser instead).
3. Outliers (a wrongly clicked landmark): fit with a soft-L1 loss, normalise the residuals by a
   robust scale (median norm), leave out the worst one above the threshold, refit from stage 1,
   repeat; the final fit on the kept landmarks is plain least squares. If even the first fit
   fails, each landmark is left out of stage 1 in turn (leave-one-out).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from hawkeye.camera import CameraModel, epipolar_distance_px, fundamental_matrix
from hawkeye.errors import InputError
from hawkeye.workspace import CAMERAS, Landmarks, Rig, read_json, write_json

MIN_OFF_PLANE = 3  # landmarks off the main plane that non-coplanar stage 1 needs
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))  # median of |N(0, I_2)|
COMMON_IMAGE_SIZES = ((640, 360), (640, 480), (800, 600), (1280, 720), (1280, 960),
                      (1920, 1080), (2560, 1440), (3840, 2160))


@dataclass(frozen=True)
class TsaiConfig:
    """Settings of :func:`calibrate_tsai`.

    outlier_threshold_sigma : a landmark whose residual norm exceeds this many robust sigmas
        (sigma = median residual norm / 1.1774, the Rayleigh median) and ``outlier_min_px``
        is left out and the fit redone.
    max_outlier_fraction : at most this share of the landmarks is dropped.
    robust_scale_px : scale of the soft-L1 loss of the fits that look for outliers (the final
        fit on the kept landmarks is plain least squares).
    coplanar_thickness_ratio : landmarks whose smallest principal extent is below this fraction
        of the largest are treated as coplanar.
    fit_principal_point_px / fit_sx : let the full optimisation move cx, cy / sx (sx only ever
        for non-coplanar landmarks, as in Willson's code, and only where the landmarks
        determine it: its 1-sigma from the fit must be at most ``sx_max_sigma``).
    fit_kappa2 : the wide-angle extension, a second radial term kappa2 (1/px^4) in the final
        refinement: "auto" keeps it where it exceeds ``kappa2_min_sigma`` of its uncertainty.
    click_sigma_px : the precision assumed for a landmark without its own ``sigma_px`` (a
        click), which sets the weights 1/sigma when some landmarks carry one; the weights of a
        file of clicks alone are equal whatever this is, and their noise is estimated.
    principal_point_sigma_px : 1-sigma per axis of the starting principal point (rig.json's
        ``principal_point_sigma_px``, e.g. a chessboard's): the full refinement then holds
        cx, cy to it as a Gaussian prior: two more least-squares residuals beside the
        landmarks' (the maximum a posteriori fit, as priors enter bundle adjustment, Triggs
        et al. 2000). Where the landmarks
        determine the principal point better, they move it; where they do not (court lines,
        nearly one plane, whose camera centre then wanders tens of mm) it stays near the
        given one. None: the start only, as Tsai and Willson have it.
    """

    outlier_threshold_sigma: float = 5.0
    outlier_min_px: float = 3.0
    max_outlier_fraction: float = 0.2
    coplanar_thickness_ratio: float = 1e-3
    fit_principal_point_px: bool = True
    fit_sx: bool = True
    min_sigma_px: float = 0.05
    max_nfev: int = 100
    robust_scale_px: float = 1.0
    sx_max_sigma: float = 2e-4
    optimiser: str = "converged"  # or "willson-lmdif", see _refine_willson
    fit_kappa2: str = "auto"  # "auto" (where significant), "always" or "never"
    kappa2_min_sigma: float = 4.0
    click_sigma_px: float = 0.5  # assumed 1-sigma of a click, against landmarks' own sigma_px
    principal_point_sigma_px: float | None = None


@dataclass(frozen=True)
class Intrinsics:
    """Known interior parameters (e.g. from a chessboard): pixels, Tsai's kappa1 in 1/px^2."""

    image_size: tuple[int, int]
    f_px: float
    cx: float
    cy: float
    sx: float = 1.0
    kappa1: float = 0.0

    def to_dict(self) -> dict:
        return {"image_size": list(self.image_size), "f_px": self.f_px, "cx": self.cx,
                "cy": self.cy, "sx": self.sx, "kappa1": self.kappa1}

    @classmethod
    def from_dict(cls, d: dict) -> Intrinsics:
        return cls(tuple(int(v) for v in d["image_size"]), float(d["f_px"]), float(d["cx"]),
                   float(d["cy"]), float(d.get("sx", 1.0)), float(d.get("kappa1", 0.0)))


def read_intrinsics(path: Path) -> Intrinsics:
    """Read a board-calibration JSON (``hawkeye calibrate-board --out``). InputError if bad."""
    data = read_json(path)
    try:
        return Intrinsics.from_dict(data)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(path, f"not an intrinsics file (needs image_size, f_px, cx, cy; {e})") \
            from None


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate_tsai` found for one camera.

    success / reason : False and why, when no camera could be fitted (camera is then None).
    model : "coplanar", "non-coplanar" or "fixed-intrinsics".
    residuals_px : (N, 2) raw-pixel residual (projected - measured) of every landmark given,
        outliers included (NaN on failure).   outliers : indices of the landmarks left out.
    linear : stage 1 + linear f, Tz (kappa1 = 0, cx, cy fixed at the start).
    basic : Willson's basic calibration (f, Tz, kappa1 optimised; R, Tx, Ty from stage 1).
    centre_sigma_m : (3,) 1-sigma of the camera centre (court frame, metres) from the fit.
    principal_point_prior_px : the (cx, cy) the fit was held to (``TsaiConfig.
        principal_point_sigma_px``), or None.
    """

    success: bool
    reason: str = ""
    camera: CameraModel | None = None
    model: str = ""
    names: tuple[str, ...] = ()
    residuals_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    outliers: tuple[int, ...] = ()
    linear: CameraModel | None = None
    basic: CameraModel | None = None
    centre_sigma_m: np.ndarray | None = None
    principal_point_prior_px: tuple[float, float] | None = None

    @property
    def residual_norm_px(self) -> np.ndarray:
        """(N,) Euclidean residual per landmark, pixels."""
        return np.hypot(self.residuals_px[:, 0], self.residuals_px[:, 1])

    @property
    def outlier_names(self) -> tuple[str, ...]:
        return tuple(self.names[i] for i in self.outliers)

    @property
    def rms_px(self) -> float:
        return float("nan") if self.camera is None else self.camera.rms_px

    def worst(self, k: int = 3) -> list[tuple[str, float]]:
        """The k landmarks fitted worst (outliers excluded): (name, residual px)."""
        norm = self.residual_norm_px
        kept = [i for i in np.argsort(-norm) if i not in self.outliers]
        return [(self.names[i], float(norm[i])) for i in kept[:k]]


def _fail(reason: str, names: Sequence[str]) -> CalibrationResult:
    return CalibrationResult(False, reason, names=tuple(names),
                             residuals_px=np.full((len(names), 2), np.nan))


# --- input checks --------------------------------------------------------------------------


def is_coplanar(xyz_m: np.ndarray, thickness_ratio: float = 1e-3) -> bool:
    """True if the (N, 3) points lie in one plane (smallest principal extent tiny)."""
    s = np.linalg.svd(xyz_m - xyz_m.mean(axis=0), compute_uv=False)
    return bool(s[2] <= thickness_ratio * s[0])


def min_landmarks(coplanar: bool, fixed_intrinsics: bool = False) -> int:
    """Landmarks needed: stage-1 unknowns (5 coplanar, 7 non-coplanar) plus one to check.

    Known intrinsics need no more: stage 1 still comes first.
    """
    return 6 if coplanar else 8


def check_landmarks(
    xyz_m: np.ndarray, uv_px: np.ndarray, image_size: tuple[int, int] | None,
    names: Sequence[str], thickness_ratio: float = 1e-3,
) -> str | None:
    """Why these landmarks cannot be calibrated on (one line), or None if they can."""
    if xyz_m.ndim != 2 or xyz_m.shape[1] != 3 or uv_px.shape != (len(xyz_m), 2):
        return f"expected (N, 3) and (N, 2) arrays, got {xyz_m.shape} and {uv_px.shape}"
    bad = ~(np.isfinite(xyz_m).all(axis=1) & np.isfinite(uv_px).all(axis=1))
    if bad.any():
        return f"NaN or infinite coordinates for {_name_list(names, bad)}"
    if image_size is not None:
        w, h = image_size
        outside = ((uv_px[:, 0] < -0.5) | (uv_px[:, 0] > w - 0.5)
                   | (uv_px[:, 1] < -0.5) | (uv_px[:, 1] > h - 0.5))
        if outside.any():
            return f"pixel outside the {w}x{h} image for {_name_list(names, outside)}"
    for what, arr in (("court point", xyz_m), ("pixel", uv_px)):
        dup = _repeated(arr)
        if dup:
            i, j = dup
            return f"landmarks {names[i]} and {names[j]} have the same {what}"
    n_min = min_landmarks(is_coplanar(xyz_m, thickness_ratio))
    if len(xyz_m) < n_min:
        return f"only {len(xyz_m)} landmarks, the model needs at least {n_min}"
    s = np.linalg.svd(xyz_m - xyz_m.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-6 * s[0]:
        return "the landmarks' court points are collinear"
    s = np.linalg.svd(uv_px - uv_px.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-4 * s[0]:
        return "the landmarks' pixels are collinear"
    return None


def _name_list(names: Sequence[str], mask: np.ndarray) -> str:
    picked = [names[i] for i in np.flatnonzero(mask)]
    more = f" (+{len(picked) - 5} more)" if len(picked) > 5 else ""
    return ", ".join(picked[:5]) + more


def _repeated(arr: np.ndarray, tol: float = 1e-9) -> tuple[int, int] | None:
    d = np.linalg.norm(arr[:, None, :] - arr[None, :, :], axis=2)
    scale = max(float(np.ptp(arr, axis=0).max()), 1e-12)
    d[np.tril_indices(len(arr))] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape) if len(arr) > 1 else (0, 0)
    return (int(i), int(j)) if len(arr) > 1 and d[i, j] <= tol * scale else None


# --- stage 1: the radial alignment constraint -----------------------------------------------


@dataclass(frozen=True)
class _Frame:
    """Normalised world frame: X_n = Q (X - c) / s (Q a rotation; the plane is Z_n = 0)."""

    Q: np.ndarray
    c: np.ndarray
    s: float

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        return (xyz - self.c) @ self.Q.T / self.s

    def pose_to_world(self, R_n: np.ndarray, T_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X_cam / s = R_n X_n + T_n  ->  X_cam = R X + T."""
        R = R_n @ self.Q
        return R, self.s * T_n - R @ self.c


def _normalised_frame(xyz: np.ndarray, coplanar: bool) -> _Frame:
    c = xyz.mean(axis=0)
    d = xyz - c
    s = float(np.sqrt((d * d).sum(axis=1).mean())) or 1.0
    Q = np.eye(3)
    if coplanar and np.ptp(xyz[:, 2]) > 1e-9 * s:  # not already the plane Z = 0
        _, _, vt = np.linalg.svd(d)
        Q = vt if np.linalg.det(vt) > 0 else vt * np.array([[1.0], [1.0], [-1.0]])
    elif coplanar:
        c = np.array([c[0], c[1], 0.0])
    return _Frame(Q, c, s)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def _null_vector(A: np.ndarray) -> np.ndarray:
    return np.linalg.svd(A)[2][-1]


def _sign_from_farthest(xy: np.ndarray, cam_xy: np.ndarray) -> float:
    """+1 if the landmark farthest from the image centre lies on the predicted side, else -1."""
    k = int(np.argmax(np.hypot(xy[:, 0], xy[:, 1])))
    return 1.0 if float(xy[k] @ cam_xy[k]) > 0 else -1.0


def rac_noncoplanar(xyz_n: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """Tsai's stage 1 for non-coplanar points.

    xyz_n : (N, 3) world points (any frame).  xy : (N, 2) pixels relative to the principal
    point, sx not removed (x = sx x_d). Returns R (3, 3) orthonormal, Tx, Ty, sx.
    Solves y (sx r1 X + sx r2 Y + sx r3 Z + sx Tx) - x (r4 X + r5 Y + r6 Z + Ty) = 0.
    """
    x, y = xy[:, 0:1], xy[:, 1:2]
    h = np.column_stack([xyz_n, np.ones(len(xyz_n))])
    m = _null_vector(np.hstack([y * h, -x * h]))
    m = m / np.linalg.norm(m[4:7])
    sx = float(np.linalg.norm(m[0:3]))
    r1, tx, r2, ty = m[0:3] / sx, m[3] / sx, m[4:7], m[7]
    sign = _sign_from_farthest(xy, np.column_stack([xyz_n @ r1 + tx, xyz_n @ r2 + ty]))
    r1, r2, tx, ty = sign * r1, sign * r2, sign * tx, sign * ty
    R = _orthonormal(np.vstack([r1, r2, np.cross(r1, r2)]))
    return R, float(tx), float(ty), sx


def _main_plane(xyz: np.ndarray) -> np.ndarray:
    """(N,) mask of the landmarks at the most common height Z (the floor, for a court)."""
    z = np.round(xyz[:, 2] / max(float(np.ptp(xyz)), 1e-12), 6)
    values, counts = np.unique(z, return_counts=True)
    return z == values[np.argmax(counts)]


def rac_coplanar(xy_n: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Tsai's stage 1 for points on the plane Z = 0.

    xy_n : (N, 2) plane coordinates.  xy : (N, 2) pixels relative to the principal point with
    sx removed. Returns R (3, 3) (one of Tsai's two branches, r3 >= 0), Tx, Ty.
    The block [[r1, r2], [r4, r5]] is known up to scale; its largest singular value is 1/|Ty|
    in Tsai's inhomogeneous form, i.e. Ty^2 = (Sr - sqrt(Sr^2 - 4 det^2)) / (2 det^2).
    """
    x, y = xy[:, 0:1], xy[:, 1:2]
    h = np.column_stack([xy_n, np.ones(len(xy_n))])
    m = _null_vector(np.hstack([y * h, -x * h]))  # [r1, r2, Tx, r4, r5, Ty] * k
    m = m / np.linalg.svd(np.array([[m[0], m[1]], [m[3], m[4]]]), compute_uv=False)[0]
    sign = _sign_from_farthest(xy, np.column_stack([h @ m[0:3], h @ m[3:6]]))
    r1, r2, tx, r4, r5, ty = sign * m
    r3 = np.sqrt(max(0.0, 1.0 - r1 * r1 - r2 * r2))
    r6 = -np.sign(r1 * r4 + r2 * r5) * np.sqrt(max(0.0, 1.0 - r4 * r4 - r5 * r5))
    a, b = np.array([r1, r2, r3]), np.array([r4, r5, r6])
    R = _orthonormal(np.vstack([a, b, np.cross(a, b)]))
    return R, float(tx), float(ty)


def linear_f_tz(R: np.ndarray, tx: float, ty: float, xyz: np.ndarray,
                xy: np.ndarray) -> tuple[float, float]:
    """Tsai's linear f and Tz with kappa1 = 0: f (r.X + t) - x Tz = x (r7 X + r8 Y + r9 Z).

    xy : (N, 2) pixels relative to the principal point, sx removed. Both image rows are used.
    """
    pc = xyz @ R.T + np.array([tx, ty, 0.0])
    A = np.vstack([np.column_stack([pc[:, 0], -xy[:, 0]]), np.column_stack([pc[:, 1], -xy[:, 1]])])
    b = np.concatenate([xy[:, 0] * pc[:, 2], xy[:, 1] * pc[:, 2]])
    f, tz = np.linalg.lstsq(A, b, rcond=None)[0]
    return float(f), float(tz)


def _flip_branch(R: np.ndarray) -> np.ndarray:
    """Tsai's other coplanar solution: r3, r6, r7, r8 change sign."""
    return R * np.array([[1.0, 1.0, -1.0], [1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])


# --- projection and least squares -----------------------------------------------------------


def distort_px(xy_u: np.ndarray, kappa1: float, kappa2: float = 0.0) -> np.ndarray | None:
    """(N, 2) ideal pixels -> distorted, solving r_u = r_d (1 + k1 r_d^2 + k2 r_d^4) (Newton).

    None if some r_u lies beyond the largest r_u the model reaches (the curve folds).
    """
    ru = np.hypot(xy_u[:, 0], xy_u[:, 1])
    if kappa2 == 0.0 and kappa1 < 0 and ru.max() ** 2 * -kappa1 * 27.0 / 4.0 >= 1.0:
        return None  # max of r (1 + k r^2) is 2 / (3 sqrt(-3k)); ru^2 >= 4 / (-27 k) folds
    rd = ru.copy()
    for _ in range(50):
        r2 = rd * rd
        slope = 1.0 + 3.0 * kappa1 * r2 + 5.0 * kappa2 * r2 * r2
        if (slope <= 0).any():
            return None
        step = (rd * (1.0 + kappa1 * r2 + kappa2 * r2 * r2) - ru) / slope
        rd -= step
        if np.abs(step).max() < 1e-10:
            break
    else:
        return None
    scale = np.where(ru > 0, rd / np.where(ru > 0, ru, 1.0), 1.0)
    return xy_u * scale[:, None]


def project_px(xyz: np.ndarray, R: np.ndarray, T: np.ndarray, f: float, cx: float, cy: float,
               sx: float, kappa1: float, kappa2: float = 0.0) -> np.ndarray | None:
    """(N, 3) -> (N, 2) raw pixels with Tsai's model; None if a point is behind the camera."""
    pc = xyz @ R.T + T
    if (pc[:, 2] <= 0).any():
        return None
    xy_d = distort_px(f * pc[:, :2] / pc[:, 2:3], kappa1, kappa2)
    if xy_d is None:
        return None
    return np.column_stack([sx * xy_d[:, 0] + cx, xy_d[:, 1] + cy])


@dataclass(frozen=True)
class _Params:
    R: np.ndarray
    T: np.ndarray
    f: float
    cx: float
    cy: float
    sx: float
    kappa1: float
    kappa2: float = 0.0

    def project(self, xyz: np.ndarray) -> np.ndarray | None:
        return project_px(xyz, self.R, self.T, self.f, self.cx, self.cy, self.sx, self.kappa1,
                          self.kappa2)

    def camera(self, image_size: tuple[int, int], rms: float = float("nan"),
               extra: dict | None = None) -> CameraModel:
        return CameraModel(image_size, self.f, self.cx, self.cy, self.R, self.T, sx=self.sx,
                           kappa1=self.kappa1, kappa2=self.kappa2, rms_px=rms,
                           extra=extra or {})


PENALTY_PX = 1e4  # residual for a parameter vector that puts a landmark behind the camera


def _refine(p: _Params, xyz: np.ndarray, uv: np.ndarray, free: Sequence[str], r0: float,
            max_nfev: int, with_cov: bool = False, robust_px: float = 0.0,
            weights: np.ndarray | None = None, var_floor: float = 0.0,
            pp_prior: tuple[float, float, float] | None = None
            ) -> _Params | tuple[_Params, np.ndarray]:
    """Least squares on the named parameters (rvec, T, f, kappa1, cx, cy, sx, tz).

    weights : (N,) per landmark, click sigma / landmark sigma (None: all 1); residuals are
    multiplied by them, so s^2 below is the variance of a click, at least ``var_floor``.
    with_cov : also return the (n, n) covariance of the free parameters, s^2 (J^T J)^-1 with
    s^2 the residual variance (Gauss-Newton approximation at the minimum).
    robust_px : > 0 uses the soft-L1 loss with this scale (pixels), so that a wrongly clicked
    landmark barely pulls the fit while the outliers are being looked for.
    pp_prior : (cx0, cy0, scale): two more residuals, scale * (cx - cx0) and scale * (cy - cy0)
    (scale = click sigma / prior sigma, so they count as the landmarks' do), when cx, cy are
    free.
    """
    rv0 = Rotation.from_matrix(p.R).as_rotvec()
    layout = {"rvec": 3, "T": 3, "tz": 1, "f": 1, "kappa1": 1, "cx": 1, "cy": 1, "sx": 1,
              "kappa2": 1}
    start = {"rvec": rv0, "T": p.T, "tz": p.T[2:3], "f": [p.f], "kappa1": [p.kappa1 * r0**2],
             "cx": [p.cx], "cy": [p.cy], "sx": [p.sx], "kappa2": [p.kappa2 * r0**4]}
    x0 = np.concatenate([np.asarray(start[k], float) for k in free])

    def unpack(x: np.ndarray) -> _Params:
        vals, i = {}, 0
        for k in free:
            vals[k] = x[i:i + layout[k]]
            i += layout[k]
        T = vals.get("T", p.T.copy())
        if "tz" in vals:
            T = np.array([p.T[0], p.T[1], vals["tz"][0]])
        R = Rotation.from_rotvec(vals["rvec"]).as_matrix() if "rvec" in vals else p.R
        return _Params(R, np.asarray(T, float), float(vals.get("f", [p.f])[0]),
                       float(vals.get("cx", [p.cx])[0]), float(vals.get("cy", [p.cy])[0]),
                       float(vals.get("sx", [p.sx])[0]),
                       float(vals["kappa1"][0]) / r0**2 if "kappa1" in vals else p.kappa1,
                       float(vals["kappa2"][0]) / r0**4 if "kappa2" in vals else p.kappa2)

    w2 = np.ones(uv.size) if weights is None else np.repeat(np.asarray(weights, float), 2)

    prior = pp_prior if pp_prior is not None and "cx" in free else None

    def residuals(x: np.ndarray) -> np.ndarray:
        q = unpack(x)
        uv_hat = q.project(xyz)
        r = np.full(uv.size, PENALTY_PX) if uv_hat is None else (uv_hat - uv).ravel() * w2
        if prior is None:
            return r
        return np.append(r, [prior[2] * (q.cx - prior[0]), prior[2] * (q.cy - prior[1])])

    # max_nfev: trf counts residual evaluations only, lm also those of its Jacobian
    if robust_px > 0 or uv.size + (2 if prior else 0) <= len(x0):
        sol = least_squares(residuals, x0, method="trf", x_scale="jac", max_nfev=max_nfev,
                            loss="soft_l1" if robust_px > 0 else "linear",
                            f_scale=robust_px if robust_px > 0 else 1.0)
    else:
        sol = least_squares(residuals, x0, method="lm", x_scale="jac",
                            max_nfev=max_nfev * (len(x0) + 1))
    if not with_cov:
        return unpack(sol.x)
    dof = max(uv.size + (2 if prior else 0) - len(x0), 1)
    with np.errstate(all="ignore"):
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) * max(2.0 * sol.cost / dof, var_floor)
    return unpack(sol.x), cov


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """(Rx, Ry, Rz) radians of Willson's convention R = Rz(Rz) Ry(Ry) Rx(Rx)."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1, 1)),
                     np.arctan2(R[1, 0], R[0, 0])])


def _refine_willson(p: _Params, xyz: np.ndarray, uv: np.ndarray, free: Sequence[str]) -> _Params:
    """Reproduces Reg Willson's v3.0b3 optimiser, to compare with his published numbers.

    His error per landmark is the Euclidean distance in the *undistorted* sensor plane between
    the projection and the undistorted measurement (closed form), and MINPACK lmdif stops at
    ftol = 1e-5, xtol = 1e-7 (epsfcn = 1e-16, factor = 100, Euler angles): in the flat f-Tz
    valley this stops short of the least-squares minimum that :func:`_refine` reaches.
    """
    from scipy.optimize import leastsq

    layout = {"euler": 3, "T": 3, "tz": 1, "f": 1, "kappa1": 1, "sx": 1, "cx": 1, "cy": 1}
    start = {"euler": euler_zyx(p.R), "T": p.T, "tz": p.T[2:3], "f": [p.f],
             "kappa1": [p.kappa1], "sx": [p.sx], "cx": [p.cx], "cy": [p.cy]}
    x0 = np.concatenate([np.asarray(start[k], float) for k in free])

    def unpack(x: np.ndarray) -> _Params:
        v, i = dict(start), 0
        for k in free:
            v[k] = x[i:i + layout[k]]
            i += layout[k]
        T = np.array([p.T[0], p.T[1], v["tz"][0]]) if "tz" in free else np.asarray(v["T"])
        rx, ry, rz = v["euler"]
        R = Rotation.from_euler("ZYX", [rz, ry, rx]).as_matrix()
        return _Params(R, T, float(v["f"][0]), float(v["cx"][0]), float(v["cy"][0]),
                       float(v["sx"][0]), float(v["kappa1"][0]))

    def err(x: np.ndarray) -> np.ndarray:
        q = unpack(x)
        pc = xyz @ q.R.T + q.T
        xd, yd = (uv[:, 0] - q.cx) / q.sx, uv[:, 1] - q.cy
        k = 1.0 + q.kappa1 * (xd * xd + yd * yd)
        return np.hypot(q.f * pc[:, 0] / pc[:, 2] - xd * k, q.f * pc[:, 1] / pc[:, 2] - yd * k)

    x = leastsq(err, x0, ftol=1e-5, xtol=1e-7, gtol=0.0, epsfcn=1e-16, factor=100.0,
                maxfev=1000 * len(x0))[0]
    return unpack(x)


# --- one fit --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Fit:
    ok: bool
    reason: str = ""
    params: _Params | None = None
    linear: _Params | None = None
    basic: _Params | None = None
    model: str = ""
    centre_sigma_m: np.ndarray | None = None


def _stage1(xyz: np.ndarray, uv: np.ndarray, cx: float, cy: float, sx0: float,
            coplanar: bool) -> tuple[np.ndarray, np.ndarray, float, float] | str:
    """Stage 1 + linear f, Tz in the normalised frame. Returns R, T (world), f, sx, or why not."""
    frame = _normalised_frame(xyz, coplanar)
    xyz_n = frame.apply(xyz)
    xy = np.column_stack([uv[:, 0] - cx, uv[:, 1] - cy])
    if coplanar:
        xy[:, 0] /= sx0
        R_n, tx, ty = rac_coplanar(xyz_n[:, :2], xy)
        sx = sx0
        f, tz = linear_f_tz(R_n, tx, ty, xyz_n, xy)
        if f < 0:
            R_n = _flip_branch(R_n)
            f, tz = linear_f_tz(R_n, tx, ty, xyz_n, xy)
    elif (~_main_plane(xyz)).sum() < MIN_OFF_PLANE and \
            _main_plane(xyz).sum() >= min_landmarks(True):
        # one or two off-floor landmarks (e.g. a post top) leave the 7-unknown system nearly
        # undetermined: start from the main plane; the later stages use every landmark
        plane = _main_plane(xyz)
        return _stage1(xyz[plane], uv[plane], cx, cy, sx0, True)
    else:
        R_n, tx, ty, sx = rac_noncoplanar(xyz_n, xy)
        xy[:, 0] /= sx
        f, tz = linear_f_tz(R_n, tx, ty, xyz_n, xy)
    if not np.isfinite(f) or f <= 0:
        return ("no camera with a positive focal length fits: the landmarks look mirrored "
                "(court X or image u reversed?)")
    R, T = frame.pose_to_world(R_n, np.array([tx, ty, tz]))
    if ((xyz @ R.T + T)[:, 2] <= 0).any():
        return "the fitted camera sees some landmarks behind it (court behind the camera?)"
    return R, T, f, sx


def _fit_once(xyz: np.ndarray, uv: np.ndarray, start: Intrinsics, fixed: bool,
              config: TsaiConfig, robust: bool = False, w: np.ndarray | None = None) -> _Fit:
    coplanar = is_coplanar(xyz, config.coplanar_thickness_ratio)
    model = "fixed-intrinsics" if fixed else ("coplanar" if coplanar else "non-coplanar")
    uv_s1 = uv
    if fixed:  # remove the known distortion so stage 1 sees ideal pixels
        cam = CameraModel(start.image_size, start.f_px, start.cx, start.cy, np.eye(3),
                          np.zeros(3), sx=start.sx, kappa1=start.kappa1)
        uv_s1 = cam.undistort(uv)
    s1 = _stage1(xyz, uv_s1, start.cx, start.cy, start.sx, coplanar)
    if isinstance(s1, str):
        return _Fit(False, s1, model=model)
    R, T, f, sx = s1
    r0 = 0.5 * float(np.hypot(*start.image_size))
    rob = config.robust_scale_px if robust else 0.0
    # landmarks with their own sigma (weights != 1): a fit better than the stated sigmas does
    # not shrink the covariance (line-placed landmarks agree with a camera model by making)
    vf = config.click_sigma_px**2 if w is not None and np.any(w != 1.0) else 0.0
    if fixed:
        p = _Params(R, T, start.f_px, start.cx, start.cy, start.sx, start.kappa1)
        xy = np.column_stack([(uv_s1[:, 0] - p.cx) / p.sx, uv_s1[:, 1] - p.cy])
        pc = xyz @ R.T + T
        # Tz with f known, both image rows: x Tz = f Xc - x (Zc - Tz)
        zc0 = pc[:, 2] - T[2]
        num = (xy[:, 0] * (p.f * pc[:, 0] - xy[:, 0] * zc0)).sum() + \
            (xy[:, 1] * (p.f * pc[:, 1] - xy[:, 1] * zc0)).sum()
        tz = num / float((xy * xy).sum())
        p = _Params(R, np.array([T[0], T[1], tz]), p.f, p.cx, p.cy, p.sx, p.kappa1)
        if p.project(xyz) is None:
            return _Fit(False, "the court lies behind the camera with these intrinsics",
                        model=model)
        full, cov = _refine(p, xyz, uv, ["rvec", "T"], r0, config.max_nfev, True, rob, w, vf)
        return _finish(full, p, p, xyz, model, _centre_sigma(full, cov))
    linear = _Params(R, T, f, start.cx, start.cy, sx, 0.0)
    if config.optimiser == "willson-lmdif":
        return _willson_sequence(linear, xyz, uv, coplanar, model)
    basic = _refine(_Params(R, T, f, start.cx, start.cy, sx, start.kappa1), xyz, uv,
                    ["f", "tz", "kappa1"], r0, config.max_nfev, robust_px=rob, weights=w)
    free = ["rvec", "T", "f", "kappa1"]
    if config.fit_principal_point_px:
        free += ["cx", "cy"]
    known_sx = _Params(basic.R, basic.T, basic.f, basic.cx, basic.cy, start.sx, basic.kappa1)
    full, cov = _refine(known_sx, xyz, uv, free, r0, config.max_nfev, True, rob, w, vf)
    prior = _pp_prior(full, start, xyz, uv, w, len(cov), config) if "cx" in free else None
    if prior is not None:
        full, cov = _refine(known_sx, xyz, uv, free, r0, config.max_nfev, True, rob, w, vf,
                            prior)
    if config.fit_sx and not coplanar:
        with_sx, cov_sx = _refine(basic, xyz, uv, free + ["sx"], r0, config.max_nfev, True,
                                  rob, w, vf, prior)
        # fit sx only where the landmarks determine it (a few off-plane points do not)
        if np.sqrt(cov_sx[-1, -1]) <= config.sx_max_sigma:
            full, cov = with_sx, cov_sx
            free = free + ["sx"]
    full, cov = _maybe_kappa2(full, cov, free, xyz, uv, r0, config, rob, w, vf, prior)
    return _finish(full, linear, basic, xyz, model, _centre_sigma(full, cov))


def _pp_prior(fit: _Params, start: Intrinsics, xyz, uv, w: np.ndarray | None, n_params: int,
              config: TsaiConfig) -> tuple[float, float, float] | None:
    """(cx0, cy0, scale) of the principal point's prior (``TsaiConfig.
    principal_point_sigma_px``) for :func:`_refine`: scale = the landmarks' own sigma (in
    clicks' pixels, from the fit without the prior) / the prior's."""
    if config.principal_point_sigma_px is None:
        return None
    uv_hat = fit.project(xyz)
    if uv_hat is None:
        return None
    wt = np.ones(len(xyz)) if w is None else np.asarray(w, float)
    r = (uv_hat - uv) * wt[:, None]
    click = max(float(np.sqrt(np.sum(r**2) / max(r.size - n_params, 1))), config.min_sigma_px)
    return start.cx, start.cy, click / float(config.principal_point_sigma_px)


def _maybe_kappa2(full: _Params, cov: np.ndarray, free: list[str], xyz, uv, r0: float,
                  config: TsaiConfig, rob: float, w: np.ndarray | None = None,
                  vf: float = 0.0, prior: tuple[float, float, float] | None = None
                  ) -> tuple[_Params, np.ndarray]:
    """A second radial term for wide-angle lenses, fitted in the final refinement.

    ``fit_kappa2 = "auto"`` keeps it only where the landmarks determine it: its value must
    exceed ``kappa2_min_sigma`` standard deviations of its own fitted uncertainty, so a lens
    that one coefficient describes keeps Tsai's original model.
    """
    if config.fit_kappa2 == "never":
        return full, cov
    with_k2, cov_k2 = _refine(full, xyz, uv, free + ["kappa2"], r0, config.max_nfev, True,
                              rob, w, vf, prior)
    value, sigma = with_k2.kappa2 * r0**4, float(np.sqrt(max(cov_k2[-1, -1], 0.0)))
    if with_k2.project(xyz) is None:
        return full, cov
    if config.fit_kappa2 == "always" or abs(value) > config.kappa2_min_sigma * sigma:
        return with_k2, cov_k2
    return full, cov


def _willson_sequence(linear: _Params, xyz, uv, coplanar: bool, model: str) -> _Fit:
    """Willson's v3.0b3 optimisation sequence (basic -> [5 parm] -> nic -> full)."""
    basic = _refine_willson(linear, xyz, uv, ["f", "tz", "kappa1"])
    p = basic
    if coplanar:
        p = _refine_willson(p, xyz, uv, ["f", "tz", "kappa1", "cx", "cy"])
    nic = ["euler", "T", "kappa1", "f"] + ([] if coplanar else ["sx"])
    p = _refine_willson(p, xyz, uv, nic)
    full = _refine_willson(p, xyz, uv, nic + ["cx", "cy"])
    return _finish(full, linear, basic, xyz, model)


def _centre_sigma(p: _Params, cov: np.ndarray) -> np.ndarray:
    """(3,) 1-sigma of the camera centre -R^T T (metres) from the covariance of rvec, T."""
    x0 = np.concatenate([Rotation.from_matrix(p.R).as_rotvec(), p.T])
    J = np.zeros((3, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = 1e-7
        a, b = x0 + d, x0 - d
        ca = -Rotation.from_rotvec(a[:3]).as_matrix().T @ a[3:]
        cb = -Rotation.from_rotvec(b[:3]).as_matrix().T @ b[3:]
        J[:, i] = (ca - cb) / 2e-7
    return np.sqrt(np.clip(np.diag(J @ cov[:6, :6] @ J.T), 0.0, None))


def _finish(full: _Params, linear: _Params, basic: _Params, xyz: np.ndarray,
            model: str, centre_sigma: np.ndarray | None = None) -> _Fit:
    if full.project(xyz) is None or full.f <= 0:
        return _Fit(False, "the optimisation put landmarks behind the camera", model=model)
    return _Fit(True, params=full, linear=linear, basic=basic, model=model,
                centre_sigma_m=centre_sigma)


# --- public API -----------------------------------------------------------------------------


def calibrate_tsai(
    xyz_m: np.ndarray,
    uv_px: np.ndarray,
    image_size: tuple[int, int],
    *,
    names: Sequence[str] | None = None,
    principal_point_px: tuple[float, float] | None = None,
    pixel_pitch_mm: tuple[float, float] | None = None,
    intrinsics: Intrinsics | None = None,
    fix_intrinsics: bool = True,
    config: TsaiConfig = TsaiConfig(),
    sigma_px: np.ndarray | None = None,
) -> CalibrationResult:
    """Calibrate one camera from landmarks by Tsai's method (see the module docstring).

    xyz_m : (N, 3) landmark positions, world (court) frame, metres.
    uv_px : (N, 2) their raw (distorted) pixels, u right, v down.
    image_size : (w, h) pixels.  principal_point_px : start (cx, cy) [image centre].
    pixel_pitch_mm : (dx, dy) sensor pitch; only the aspect dy/dx is used (the known sx of the
        coplanar case); results stay in pixels (f_mm = f_px * dy).
    intrinsics : known f, cx, cy, sx, kappa1 (e.g. from a chessboard). With fix_intrinsics only
        the pose is fitted; otherwise they seed the principal point, sx and kappa1.
    sigma_px : (N,) each landmark's own 1-sigma per axis (NaN: a click, ``config.
        click_sigma_px``); the fits weight residuals by 1/sigma (weighted least squares).
    Returns a :class:`CalibrationResult`; on failure ``success`` is False with the reason.
    """
    xyz = np.asarray(xyz_m, dtype=float)
    uv = np.asarray(uv_px, dtype=float)
    names = tuple(names) if names is not None else tuple(f"#{i}" for i in range(len(xyz)))
    w, h = int(image_size[0]), int(image_size[1])
    if len(names) != len(xyz) or w <= 0 or h <= 0:
        return _fail(f"{len(names)} names for {len(xyz)} landmarks, image {w}x{h}",
                     names[:len(xyz)])
    problem = check_landmarks(xyz, uv, (w, h), names, config.coplanar_thickness_ratio)
    if problem:
        return _fail(problem, names)
    start = _start_intrinsics((w, h), principal_point_px, pixel_pitch_mm, intrinsics)
    fixed = intrinsics is not None and fix_intrinsics
    wt = landmark_weights(sigma_px, len(xyz), config)
    keep = np.ones(len(xyz), bool)
    fit = _fit_once(xyz, uv, start, fixed, config, robust=True, w=wt)
    if not fit.ok:
        fit, keep = _leave_one_out(xyz, uv, start, fixed, config, fit, wt)
    if not fit.ok:
        return _fail(fit.reason, names)
    fit, keep = _drop_outliers(fit, keep, xyz, uv, start, fixed, config, wt)
    final = _fit_once(xyz[keep], uv[keep], start, fixed, config, w=wt[keep])  # plain LS
    fit = final if final.ok else fit
    result = _result(fit, _residuals(fit, xyz, uv), keep, names, (w, h), pixel_pitch_mm)
    if (result.success and not fixed and config.fit_principal_point_px
            and config.principal_point_sigma_px is not None):
        result = replace(result, principal_point_prior_px=(start.cx, start.cy))
    return result


def landmark_weights(sigma_px: np.ndarray | None, n: int, config: TsaiConfig) -> np.ndarray:
    """(n,) least-squares weights, click sigma / landmark sigma (1 for a click)."""
    if sigma_px is None:
        return np.ones(n)
    sigma = np.asarray(sigma_px, dtype=float)
    if sigma.shape != (n,):
        raise ValueError(f"sigma_px has shape {sigma.shape}, expected ({n},)")
    return np.where(np.isfinite(sigma) & (sigma > 0), config.click_sigma_px / sigma, 1.0)


def _residuals(fit: _Fit, xyz: np.ndarray, uv: np.ndarray) -> np.ndarray:
    uv_hat = fit.params.project(xyz)
    return np.full_like(uv, np.nan) if uv_hat is None else uv_hat - uv


def _drop_outliers(fit: _Fit, keep: np.ndarray, xyz, uv, start, fixed,
                   config: TsaiConfig, wt: np.ndarray) -> tuple[_Fit, np.ndarray]:
    """Greedy: leave out the worst landmark above the robust threshold, refit, repeat.
    Residuals are compared weighted (in clicks' pixels), so a precise landmark counts as off
    sooner than a click.

    If the refit without the worst one fails, the next candidates are tried (a gross outlier
    can make an innocent landmark look worst in the fit it spoiled).
    """
    max_out = int(config.max_outlier_fraction * len(xyz))
    while (~keep).sum() < max_out:
        n_min = min_landmarks(is_coplanar(xyz[keep], config.coplanar_thickness_ratio), fixed)
        if keep.sum() - 1 < n_min + 1:
            break
        weighted = _residuals(fit, xyz, uv) * wt[:, None]
        for i in _outlier_candidates(weighted, keep, config)[:3]:
            trial = keep.copy()
            trial[i] = False
            refit = _fit_once(xyz[trial], uv[trial], start, fixed, config, robust=True,
                              w=wt[trial])
            if refit.ok:
                fit, keep = refit, trial
                break
        else:
            break
    return fit, keep


def _start_intrinsics(size, principal_point_px, pixel_pitch_mm, intrinsics) -> Intrinsics:
    if intrinsics is not None:
        return Intrinsics(size, intrinsics.f_px, intrinsics.cx, intrinsics.cy, intrinsics.sx,
                          intrinsics.kappa1)
    cx, cy = ((size[0] - 1) / 2, (size[1] - 1) / 2) if principal_point_px is None \
        else principal_point_px
    sx = 1.0 if pixel_pitch_mm is None else float(pixel_pitch_mm[1]) / float(pixel_pitch_mm[0])
    return Intrinsics(size, float("nan"), float(cx), float(cy), sx, 0.0)


def _outlier_candidates(res: np.ndarray, keep: np.ndarray, config: TsaiConfig) -> list[int]:
    """Kept landmarks whose residual exceeds the robust threshold, worst first."""
    norm = np.hypot(res[:, 0], res[:, 1])
    if not np.isfinite(norm[keep]).all():
        return []
    sigma = max(float(np.median(norm[keep])) / RAYLEIGH_MEDIAN, config.min_sigma_px)
    limit = max(config.outlier_threshold_sigma * sigma, config.outlier_min_px)
    order = np.argsort(-np.where(keep, norm, -np.inf))
    return [int(i) for i in order if keep[i] and norm[i] > limit]


def _leave_one_out(xyz, uv, start, fixed, config, failed: _Fit,
                   wt: np.ndarray) -> tuple[_Fit, np.ndarray]:
    """When the fit on all landmarks fails, leave each one out of the (cheap, linear) stage 1;
    fully fit the few removals whose stage 1 works best and keep the best fit."""
    coplanar = is_coplanar(xyz, config.coplanar_thickness_ratio)
    scored = []
    for i in range(len(xyz)):
        keep = np.arange(len(xyz)) != i
        s1 = _stage1(xyz[keep], uv[keep], start.cx, start.cy, start.sx, coplanar)
        if not isinstance(s1, str):
            R, T, f, sx = s1
            p = _Params(R, T, f, start.cx, start.cy, sx, 0.0).project(xyz[keep])
            if p is not None:
                scored.append((float(np.median(np.abs(p - uv[keep]))), i))
    best, best_keep, best_rms = failed, np.ones(len(xyz), bool), np.inf
    for _, i in sorted(scored)[:3]:
        keep = np.arange(len(xyz)) != i
        fit = _fit_once(xyz[keep], uv[keep], start, fixed, config, robust=True, w=wt[keep])
        if fit.ok:
            rms = float(np.sqrt(np.mean((_residuals(fit, xyz[keep], uv[keep])) ** 2)))
            if rms < best_rms:
                best, best_keep, best_rms = fit, keep, rms
    return best, best_keep


def _result(fit: _Fit, res, keep, names, size, pixel_pitch_mm) -> CalibrationResult:
    rms = float(np.sqrt(np.mean(res[keep] ** 2) * 2)) if keep.any() else float("nan")
    outliers = tuple(int(i) for i in np.flatnonzero(~keep))
    extra = {"calibration": {
        "method": f"Tsai 1987 ({fit.model})",
        "landmarks_used": int(keep.sum()),
        "outliers": [names[i] for i in outliers],
    }}
    if pixel_pitch_mm is not None:
        extra["calibration"]["f_mm"] = float(fit.params.f * pixel_pitch_mm[1])
    if fit.centre_sigma_m is not None:
        extra["calibration"]["centre_sigma_m"] = [float(v) for v in fit.centre_sigma_m]
    return CalibrationResult(
        True, "", fit.params.camera(size, rms, extra), fit.model, tuple(names), res, outliers,
        fit.linear.camera(size) if fit.linear else None,
        fit.basic.camera(size) if fit.basic else None, fit.centre_sigma_m,
    )


# --- the rig --------------------------------------------------------------------------------


@dataclass(frozen=True)
class RigCalibration:
    """Both cameras of a rig, their relative pose, F and the landmarks' epipolar error.

    results : {"left", "right"} -> CalibrationResult.   info : the "rig" entry of cameras.json
    (baseline_m, R and t of right relative to left, F on undistorted pixels, epipolar_px
    statistics over the landmarks both cameras see).
    """

    results: dict[str, CalibrationResult]
    info: dict

    @property
    def cameras(self) -> dict[str, CameraModel]:
        return {k: r.camera for k, r in self.results.items()}


def rig_geometry(left: CameraModel, right: CameraModel, common_names: Sequence[str],
                 uv_left_px: np.ndarray, uv_right_px: np.ndarray) -> dict:
    """Relative pose (right from left: X_r = R X_l + t), F, and epipolar distances (pixels)."""
    R_rel = right.R @ left.R.T
    t_rel = right.T - R_rel @ left.T
    F = fundamental_matrix(left, right)
    info = {
        "baseline_m": float(np.linalg.norm(left.centre_m - right.centre_m)),
        "R_right_from_left": R_rel.tolist(),
        "t_right_from_left_m": t_rel.tolist(),
        "relative_angle_deg": float(np.degrees(Rotation.from_matrix(R_rel).magnitude())),
        "F": F.tolist(),
        "F_note": "x_right^T F x_left = 0 on undistorted pixels",
    }
    if len(common_names):
        d = epipolar_distance_px(F, left.undistort(uv_left_px), right.undistort(uv_right_px))
        info["epipolar_px"] = {"median": float(np.median(d)), "max": float(d.max()),
                               "per_landmark": dict(zip(common_names, map(float, d),
                                                        strict=True))}
    return info


def _rig_settings(rig: Rig) -> tuple[tuple[int, int] | None, tuple | None, tuple | None]:
    info = rig.read_rig_info()
    path = rig.rig_json_path

    def pair(key: str) -> tuple[float, float] | None:
        if key not in info:
            return None
        v = info[key]
        ok = isinstance(v, list | tuple) and len(v) == 2 and all(
            isinstance(a, int | float) and np.isfinite(a) and a > 0 for a in v)
        if not ok:
            raise InputError(path, f"{key} must be two positive numbers, got {v!r}")
        return float(v[0]), float(v[1])

    size = pair("image_size")
    return (None if size is None else (int(size[0]), int(size[1])),
            pair("pixel_pitch_mm"), pair("principal_point_px"))


def _rig_config(rig: Rig, config: TsaiConfig) -> TsaiConfig:
    """``config`` with rig.json's ``principal_point_sigma_px`` (our extension: how well the
    given ``principal_point_px`` is known, 1-sigma per axis), if it gives one."""
    info = rig.read_rig_info()
    if "principal_point_sigma_px" not in info:
        return config
    v = info["principal_point_sigma_px"]
    if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
        raise InputError(rig.rig_json_path,
                         f"principal_point_sigma_px must be a positive number, got {v!r}")
    if "principal_point_px" not in info:
        raise InputError(rig.rig_json_path,
                         "principal_point_sigma_px is given without principal_point_px")
    return replace(config, principal_point_sigma_px=float(v))


def guess_image_size(uv_px: np.ndarray) -> tuple[int, int]:
    """The smallest common video size that holds every pixel (rig.json gave none)."""
    umax, vmax = np.max(uv_px, axis=0)
    for w, h in COMMON_IMAGE_SIZES:
        if umax <= w - 0.5 and vmax <= h - 0.5:
            return w, h
    return int(np.ceil(umax + 0.5)), int(np.ceil(vmax + 0.5))


def calibrate_rig(
    rig: Rig,
    intrinsics: dict[str, Intrinsics] | None = None,
    fix_intrinsics: bool = True,
    config: TsaiConfig = TsaiConfig(),
) -> RigCalibration:
    """Calibrate both cameras of ``rig`` from ``left.csv``/``right.csv`` and ``rig.json``.

    Raises InputError naming the file when a camera cannot be calibrated. Cameras must stand
    above the floor (a camera found below it means mirrored landmarks).
    """
    size, pitch, pp = _rig_settings(rig)
    config = _rig_config(rig, config)
    results, lms = {}, {}
    for cam in CAMERAS:
        lm = rig.read_landmarks(cam)
        lms[cam] = lm
        intr = None if intrinsics is None else intrinsics.get(cam)
        if intr is not None and size is not None and tuple(intr.image_size) != size:
            raise InputError(rig.rig_json_path, f"image_size {size[0]}x{size[1]} differs from "
                             f"the {cam} intrinsics' {intr.image_size[0]}x{intr.image_size[1]}")
        cam_size = size or (intr.image_size if intr else guess_image_size(lm.uv_px))
        res = calibrate_tsai(lm.xyz_m, lm.uv_px, cam_size, names=lm.names,
                             principal_point_px=pp, pixel_pitch_mm=pitch, intrinsics=intr,
                             fix_intrinsics=fix_intrinsics, config=config,
                             sigma_px=lm.sigma_px)
        if not res.success:
            raise InputError(rig.landmarks_path(cam), res.reason)
        if res.camera.centre_m[2] <= 0:
            raise InputError(rig.landmarks_path(cam),
                             "the fitted camera is below the floor: the court would be behind "
                             "it (left/right or u mirrored?)")
        results[cam] = res
    return RigCalibration(results, _rig_info(results, lms))


def _rig_info(results: dict[str, CalibrationResult], lms: dict[str, Landmarks]) -> dict:
    left, right = lms["left"], lms["right"]
    out = {n for cam in CAMERAS for n in results[cam].outlier_names}
    common = [n for n in left.names if n in set(right.names) and n not in out]
    il = [left.names.index(n) for n in common]
    ir = [right.names.index(n) for n in common]
    return rig_geometry(results["left"].camera, results["right"].camera, common,
                        left.uv_px[il], right.uv_px[ir])


def format_report(rc: RigCalibration, worst: int = 3) -> list[str]:
    """Lines to print: per camera RMS, worst landmarks, outliers; then the rig."""
    lines = []
    for cam, r in rc.results.items():
        c = r.camera
        lines.append(f"{cam}: {r.model}, {len(r.names) - len(r.outliers)} landmarks, "
                     f"RMS {c.rms_px:.3f} px, f {c.f_px:.1f} px, cx {c.cx:.1f}, cy {c.cy:.1f}, "
                     f"sx {c.sx:.5f}, kappa1 {c.kappa1:.3e}/px^2, "
                     + (f"kappa2 {c.kappa2:.3e}/px^4 (wide-angle), " if c.kappa2 else "")
                     + "centre "
                     f"({c.centre_m[0]:+.3f}, {c.centre_m[1]:+.3f}, {c.centre_m[2]:+.3f}) m")
        lines.append("  worst: " + ", ".join(f"{n} {e:.2f} px" for n, e in r.worst(worst)))
        if r.centre_sigma_m is not None:
            sig = 1e3 * float(np.linalg.norm(r.centre_sigma_m))
            hint = " (a chessboard calibration, --intrinsics, would pin f and cx, cy)" \
                if sig > 20.0 and r.model != "fixed-intrinsics" else ""
            lines.append(f"  camera centre uncertainty (1 sigma): {sig:.0f} mm{hint}")
        for i in r.outliers:
            lines.append(f"  OUTLIER left out: {r.names[i]} ({r.residual_norm_px[i]:.1f} px off)")
    info = rc.info
    line = f"rig: baseline {info['baseline_m']:.3f} m, relative rotation " \
           f"{info['relative_angle_deg']:.2f} deg"
    if "epipolar_px" in info:
        e = info["epipolar_px"]
        line += f", epipolar error median {e['median']:.3f} px, max {e['max']:.3f} px " \
                f"({len(e['per_landmark'])} common landmarks)"
    return lines + [line]


# --- uncertainty of the calibration (parametric bootstrap) ----------------------------------

UNCERTAINTY_SAMPLES = 64  # re-calibrations per camera (variance known to ~18 %, 1 sigma)
PARAM_KEYS = ("rvec", "T", "f_px", "cx", "cy", "sx", "kappa1", "kappa2")  # a sample's layout


def _free_parameters(result: CalibrationResult, start_sx: float, config: TsaiConfig
                     ) -> list[str]:
    """The parameters the final refinement of ``calibrate_tsai`` left free for this result
    (sx and kappa2 count as fitted where they moved from their start, 1 and 0)."""
    if result.model == "fixed-intrinsics":
        return ["rvec", "T"]
    free = ["rvec", "T", "f", "kappa1"]
    if config.fit_principal_point_px:
        free += ["cx", "cy"]
    if result.camera.sx != start_sx:
        free.append("sx")
    if result.camera.kappa2 != 0.0:
        free.append("kappa2")
    return free


def _camera_params(cam: CameraModel) -> _Params:
    return _Params(cam.R, cam.T, cam.f_px, cam.cx, cam.cy, cam.sx, cam.kappa1, cam.kappa2)


def resample_camera(result: CalibrationResult, xyz_m: np.ndarray, n_samples: int,
                    rng: np.random.Generator, start_sx: float = 1.0,
                    config: TsaiConfig = TsaiConfig(),
                    sigma_px: np.ndarray | None = None) -> tuple[list[CameraModel], float]:
    """Re-calibrations of one camera as its landmark clicks could have come out.

    Parametric bootstrap (Efron & Tibshirani 1993, ch. 6; the Monte Carlo counterpart of
    Hartley-Zisserman 5.2's first-order covariance): the fitted camera's projections of the
    kept landmarks plus Gaussian noise of ``sigma`` per pixel axis, ``sigma^2 = RSS / (2N - p)``
    (the landmarks' residual variance, p the free parameters), each refitted by the final
    least-squares refinement of :func:`calibrate_tsai` (same free parameters and outliers).
    The spread of the re-calibrations about the fit stands for the spread of the fit about
    the true camera: non-linear effects (the flat f-Tz valley) are kept, and any intrinsics
    held fixed count as exact.

    xyz_m : (N, 3) the landmarks the result was fitted to (outliers included, as given).
    sigma_px : (N,) their own sigmas as given to :func:`calibrate_tsai` (None: clicks only).
    With landmarks of known sigma, each landmark's noise is its sigma times
    s = max(1, sqrt(weighted RSS / (2N - p)) / click sigma): a fit worse than the stated
    sigmas widens them all, a better one does not shrink them (landmarks projected from a
    line fit agree with a camera model by construction).
    Returns the sampled cameras and sigma (px) of a click.
    """
    cam = result.camera
    keep = np.ones(len(xyz_m), bool)
    keep[list(result.outliers)] = False
    xyz = np.asarray(xyz_m, float)[keep]
    free = _free_parameters(result, start_sx, config)
    p_hat = _camera_params(cam)
    uv_hat = p_hat.project(xyz)
    n_par = {"rvec": 3, "T": 3}
    p = sum(n_par.get(k, 1) for k in free)
    wt = landmark_weights(sigma_px, len(xyz_m), config)[keep]
    res = result.residuals_px[keep] * wt[:, None]
    sigma = float(np.sqrt(np.sum(res**2) / max(res.size - p, 1)))
    if sigma_px is not None and np.isfinite(np.asarray(sigma_px, float)).any():
        sigma = max(sigma, config.click_sigma_px)
    r0 = 0.5 * float(np.hypot(*cam.image_size))
    pp0, pp_sigma = result.principal_point_prior_px, config.principal_point_sigma_px
    out = []
    for _ in range(n_samples):
        uv = uv_hat + rng.normal(0.0, 1.0, uv_hat.shape) * (sigma / wt)[:, None]
        prior = None
        if pp0 is not None and pp_sigma is not None and "cx" in free:
            # the prior is a measurement too: its mean resampled within its sigma
            cx0, cy0 = np.asarray(pp0, float) + rng.normal(0.0, pp_sigma, 2)
            prior = (float(cx0), float(cy0), sigma / pp_sigma)
        out.append(_refine(p_hat, xyz, uv, free, r0, config.max_nfev, weights=wt,
                           pp_prior=prior).camera(cam.image_size))
    return out, sigma


def _as_vector(cam: CameraModel) -> list[float]:
    return [*Rotation.from_matrix(cam.R).as_rotvec(), *cam.T, cam.f_px, cam.cx, cam.cy,
            cam.sx, cam.kappa1, cam.kappa2]


def _from_vector(v: Sequence[float], like: CameraModel) -> CameraModel:
    v = np.asarray(v, dtype=float)
    return CameraModel(like.image_size, v[6], v[7], v[8], Rotation.from_rotvec(v[:3]).as_matrix(),
                       v[3:6], sx=v[9], kappa1=v[10], kappa2=v[11])


def rig_uncertainty(rc: RigCalibration, rig: Rig, n_samples: int = UNCERTAINTY_SAMPLES,
                    seed: int = 0, config: TsaiConfig = TsaiConfig()) -> dict:
    """The ``uncertainty`` entry of cameras.json: ``n_samples`` bootstrap re-calibrations of
    each camera (:func:`resample_camera`), each a vector laid out as ``PARAM_KEYS`` (rvec
    rad, T m, f, cx, cy px, sx, kappa1 1/px^2, kappa2 1/px^4), and the click noise used.
    Deterministic for ``seed`` (one Generator per rig)."""
    rng = np.random.default_rng(seed)
    _, pitch, _ = _rig_settings(rig)
    config = _rig_config(rig, config)
    start_sx = 1.0 if pitch is None else float(pitch[1]) / float(pitch[0])
    samples, sigmas = {}, {}
    for cam, res in rc.results.items():
        lm = rig.read_landmarks(cam)
        sx0 = res.camera.sx if res.model == "fixed-intrinsics" else start_sx
        cams, sigmas[cam] = resample_camera(res, lm.xyz_m, n_samples, rng, sx0, config,
                                            lm.sigma_px)
        samples[cam] = [_as_vector(c) for c in cams]
    return {"method": "parametric bootstrap of the landmark calibration "
                      "(hawkeye.calibration.resample_camera)",
            "sigma_px": sigmas, "layout": list(PARAM_KEYS), "samples": samples}


@dataclass(frozen=True)
class CalibrationSpread:
    """The calibrated rig and re-calibrations drawn from its uncertainty.

    cameras : {"left", "right"} the calibration used.   samples : {"left", "right"} -> K
    cameras each, sample k of both cameras together being one plausible rig.
    sigma_px : the landmark click noise the samples were drawn with, per camera.
    """

    cameras: dict[str, CameraModel]
    samples: dict[str, tuple[CameraModel, ...]]
    sigma_px: dict[str, float]

    @property
    def n_samples(self) -> int:
        return min(len(s) for s in self.samples.values())

    def displacements_m(self, xyz_m: np.ndarray) -> np.ndarray:
        """(K, N, 3) m: how court points xyz_m (N, 3) move when their pixels in the
        calibrated cameras are triangulated with each sample rig (NaN where they cannot)."""
        from hawkeye.stereo import refine_points

        uv = [self.cameras[c].project(xyz_m) for c in CAMERAS]
        out = []
        for k in range(self.n_samples):
            rig = {c: self.samples[c][k] for c in CAMERAS}
            out.append(refine_points(rig, uv[0], uv[1], xyz_m, iterations=2,
                                     covariance=False)[0] - xyz_m)
        return np.array(out).reshape(-1, len(xyz_m), 3)


def floor_point_sigma_m(spread: CalibrationSpread) -> np.ndarray:
    """(N,) RMS 3D displacement (m) of the court's floor landmarks (``court.landmark_array``,
    z = 0) when their pixels in the calibrated cameras are triangulated with each sample rig:
    the calibration's error at the floor, NaN where a camera does not see the point."""
    from hawkeye import court

    _, xyz = court.landmark_array()
    xyz = xyz[xyz[:, 2] == 0.0]
    seen = np.all([spread.cameras[c].in_image(spread.cameras[c].project(xyz))
                   for c in CAMERAS], axis=0)
    d2 = np.sum(spread.displacements_m(xyz) ** 2, axis=2).mean(axis=0)
    return np.where(seen, np.sqrt(d2), np.nan)


def read_uncertainty(path: Path, cameras: dict[str, CameraModel]) -> CalibrationSpread | None:
    """The ``uncertainty`` entry of a cameras.json (None where absent, e.g. an imported
    camera). InputError if present but malformed."""
    data = read_json(path).get("uncertainty")
    if data is None:
        return None
    try:
        samples = {k: tuple(_from_vector(v, cameras[k]) for v in data["samples"][k])
                   for k in CAMERAS}
        sigma = {k: float(data["sigma_px"][k]) for k in CAMERAS}
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise InputError(path, f"malformed 'uncertainty' entry ({e})") from None
    if min(len(s) for s in samples.values()) < 2:
        raise InputError(path, "'uncertainty' needs at least 2 samples per camera")
    return CalibrationSpread(dict(cameras), samples, sigma)


def run_calibration(
    rig_path: str | Path,
    intrinsics: dict[str, Intrinsics] | None = None,
    fix_intrinsics: bool = True,
    echo: Callable[[str], None] = print,
    n_uncertainty_samples: int = UNCERTAINTY_SAMPLES,
) -> RigCalibration:
    """``hawkeye calibrate``: calibrate the rig, write ``cameras.json``, print the figures.

    cameras.json also gets an ``uncertainty`` entry (beyond the contract's minimum):
    ``n_uncertainty_samples`` bootstrap re-calibrations per camera (:func:`rig_uncertainty`),
    which ``hawkeye process`` propagates to each landing (0: none written).
    """
    rig = Rig(rig_path)
    rc = calibrate_rig(rig, intrinsics, fix_intrinsics)
    extra = {"rig": rc.info}
    if n_uncertainty_samples > 0:
        extra["uncertainty"] = rig_uncertainty(rc, rig, n_uncertainty_samples)
    rig.write_cameras(rc.cameras, extra)
    for line in format_report(rc):
        echo(line)
    if n_uncertainty_samples > 0:
        spread = read_uncertainty(rig.cameras_path, rc.cameras)
        sd = floor_point_sigma_m(spread)
        echo(f"uncertainty: {spread.n_samples} bootstrap re-calibrations per camera (click "
             f"noise {spread.sigma_px['left']:.2f} / {spread.sigma_px['right']:.2f} px); a "
             f"floor point's 1-sigma over the court lines' landmarks: median "
             f"{1e3 * np.nanmedian(sd):.1f} mm, max {1e3 * np.nanmax(sd):.1f} mm")
    echo(f"wrote {rig.cameras_path}")
    return rc


# --- chessboard (Zhang 2000, through OpenCV) ------------------------------------------------


@dataclass(frozen=True)
class BoardCalibration:
    """OpenCV chessboard calibration and its nearest Tsai intrinsics.

    intrinsics : f_px = fy, sx = fx / fy, cx, cy, kappa1 fitted to OpenCV's distortion.
    camera_matrix (3, 3), dist_coeffs (5,), rms_px, views : images used, rvecs/tvecs per view
    (board frame, metres).
    """

    intrinsics: Intrinsics
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rms_px: float
    views: tuple[str, ...]
    rvecs: tuple[np.ndarray, ...]
    tvecs: tuple[np.ndarray, ...]

    def to_dict(self) -> dict:
        d = self.intrinsics.to_dict()
        d.update({"rms_px": self.rms_px, "views": list(self.views),
                  "opencv": {"camera_matrix": self.camera_matrix.tolist(),
                             "dist_coeffs": self.dist_coeffs.ravel().tolist()}})
        return d


def board_points_m(board: tuple[int, int], square_m: float) -> np.ndarray:
    """(cols*rows, 3) inner-corner positions on the board plane Z = 0, in OpenCV's order."""
    cols, rows = board
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return np.column_stack([g, np.zeros(len(g))])


def find_board_corners(path: Path, board: tuple[int, int]) -> tuple[np.ndarray, tuple] | None:
    """(cols*rows, 2) sub-pixel inner corners of one image and its (w, h), None if not found.

    Raises InputError if the image cannot be read.
    """
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(path, "cannot read the image")
    ok, corners = cv2.findChessboardCorners(img, board)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-4)
    corners = cv2.cornerSubPix(img, corners, (11, 11), (-1, -1), crit)
    return corners.reshape(-1, 2).astype(float), (img.shape[1], img.shape[0])


def nearest_tsai_kappa1(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int]) -> float:
    """Tsai's kappa1 (1/px^2, on the distorted radius) closest to OpenCV's distortion.

    Samples ideal points over the image, distorts them with OpenCV's model, and fits
    r_u = r_d (1 + kappa1 r_d^2) by least squares over the samples that land in the image.
    """
    import cv2

    w, h = image_size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    gx, gy = np.meshgrid(np.linspace(-cx, w - cx, 41) / fx, np.linspace(-cy, h - cy, 31) / fy)
    xn = np.column_stack([gx.ravel(), gy.ravel(), np.ones(gx.size)]) * 1.3
    xn[:, 2] = 1.0
    uv, _ = cv2.projectPoints(xn, np.zeros(3), np.zeros(3), K, dist)
    uv = uv.reshape(-1, 2)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    ru = fy * np.hypot(xn[inside, 0], xn[inside, 1])
    rd = np.hypot((uv[inside, 0] - cx) * fy / fx, uv[inside, 1] - cy)
    # drop the fold-back zone of the polynomial (r_d no longer growing with r_u)
    order = np.argsort(ru)
    mono = np.maximum.accumulate(rd[order]) <= rd[order] + 1e-9
    ru, rd = ru[order][mono], rd[order][mono]
    return float(np.sum((ru - rd) * rd**3) / np.sum(rd**6))


def calibrate_board(images: Sequence[Path], board: tuple[int, int],
                    square_mm: float) -> BoardCalibration:
    """Zhang's method through OpenCV on chessboard views (``findChessboardCorners``,
    ``cornerSubPix``, ``calibrateCamera`` with a fixed aspect ratio).

    board : inner corners (cols, rows), e.g. (9, 6).  square_mm : square size. Raises
    InputError when an image is unreadable, sizes differ, or fewer than 3 views show the board.
    """
    import cv2

    obj, img_pts, used, size = [], [], [], None
    for p in images:
        found = find_board_corners(Path(p), board)
        if found is None:
            continue
        corners, s = found
        if size is not None and s != size:
            raise InputError(p, f"image size {s[0]}x{s[1]} differs from {size[0]}x{size[1]}")
        size = s
        obj.append(board_points_m(board, square_mm / 1000.0).astype(np.float32))
        img_pts.append(corners.astype(np.float32))
        used.append(str(p))
    if len(used) < 3:
        where = images[0] if images else None
        raise InputError(where, f"the {board[0]}x{board[1]} board was found in {len(used)} "
                         "image(s); need at least 3")
    K0 = np.eye(3)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img_pts, size, K0, None,
                                                     flags=cv2.CALIB_FIX_ASPECT_RATIO)
    k1 = nearest_tsai_kappa1(K, dist, size)
    intr = Intrinsics(size, float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                      float(K[0, 0] / K[1, 1]), k1)
    return BoardCalibration(intr, K, dist.ravel(), float(rms), tuple(used),
                            tuple(r.ravel() for r in rvecs), tuple(t.ravel() for t in tvecs))


def run_board_calibration(images: Sequence[Path], board: str, square_mm: float,
                          out: Path | None, echo: Callable[[str], None] = print) -> Intrinsics:
    """``hawkeye calibrate-board``: print the result; write it to ``out`` if given."""
    try:
        cols, rows = (int(v) for v in board.lower().split("x"))
    except ValueError:
        raise InputError(None, f"--board must look like 9x6, not {board!r}") from None
    if square_mm <= 0:
        raise InputError(None, "--square-mm must be positive")
    bc = calibrate_board([Path(p) for p in images], (cols, rows), square_mm)
    i = bc.intrinsics
    echo(f"{len(bc.views)} views, RMS {bc.rms_px:.3f} px: f {i.f_px:.2f} px, sx {i.sx:.5f}, "
         f"cx {i.cx:.2f}, cy {i.cy:.2f}, OpenCV k1..k3 "
         f"{bc.dist_coeffs[0]:+.4f} {bc.dist_coeffs[1]:+.4f} {bc.dist_coeffs[4]:+.4f} "
         f"-> Tsai kappa1 {i.kappa1:.4e}/px^2")
    if out is not None:
        write_json(out, bc.to_dict())
        echo(f"wrote {out}")
    return i


def intrinsics_options(both: Path | None, left: Path | None,
                       right: Path | None) -> dict[str, Intrinsics] | None:
    """The CLI's --intrinsics / --intrinsics-left / --intrinsics-right as {camera: Intrinsics}."""
    paths = {"left": left or both, "right": right or both}
    given = {k: read_intrinsics(p) for k, p in paths.items() if p is not None}
    return given or None
