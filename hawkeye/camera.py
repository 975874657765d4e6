"""Tsai's camera model (Tsai 1987), in pixel units, as ``cameras.json`` stores it.

Court to camera: ``X_cam = R @ X_court + T`` (metres). Ideal (undistorted) image
coordinates relative to the principal point, in pixels:
``x_u = f_px * X_cam / Z_cam``, ``y_u = f_px * Y_cam / Z_cam``.
Radial distortion on the distorted radius (pixels, x divided by sx):
``x_u = x_d * (1 + kappa1 * r_d^2 + kappa2 * r_d^4)``, ``r_d^2 = x_d^2 + y_d^2``.
Raw pixel: ``u = sx * x_d + cx``, ``v = y_d + cy`` (centre of the top-left pixel is (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """One calibrated camera.

    image_size : (w, h) pixels.   f_px : focal length, pixels.
    cx, cy : principal point, raw pixels.   sx : horizontal scale factor (aspect).
    kappa1 (1/px^2), kappa2 (1/px^4) : Tsai radial distortion on the distorted radius.
    R : (3, 3) rotation court -> camera.   T : (3,) translation, metres.
    """

    image_size: tuple[int, int]
    f_px: float
    cx: float
    cy: float
    R: np.ndarray
    T: np.ndarray
    sx: float = 1.0
    kappa1: float = 0.0
    kappa2: float = 0.0
    rms_px: float = float("nan")
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))
        object.__setattr__(self, "T", np.asarray(self.T, dtype=float).reshape(3))
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    # --- geometry -------------------------------------------------------------------

    @property
    def centre_m(self) -> np.ndarray:
        """(3,) camera centre in the court frame, metres: -R^T T."""
        return -self.R.T @ self.T

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix of the *undistorted* image (pixels)."""
        return np.array(
            [[self.sx * self.f_px, 0.0, self.cx], [0.0, self.f_px, self.cy], [0.0, 0.0, 1.0]]
        )

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix court -> undistorted pixels (Hartley-Zisserman 6.1)."""
        return self.K @ np.hstack([self.R, self.T[:, None]])

    def to_camera(self, xyz_m: np.ndarray) -> np.ndarray:
        """(N, 3) court frame, metres -> (N, 3) camera frame, metres."""
        return np.asarray(xyz_m, dtype=float).reshape(-1, 3) @ self.R.T + self.T

    def depth_m(self, xyz_m: np.ndarray) -> np.ndarray:
        """(N,) depth along the optical axis; negative means behind the camera."""
        return self.to_camera(xyz_m)[:, 2]

    def distort_factor(self, r2: np.ndarray) -> np.ndarray:
        """1 + kappa1 r^2 + kappa2 r^4 for distorted squared radii r2 (px^2)."""
        return 1.0 + self.kappa1 * r2 + self.kappa2 * r2 * r2

    def ideal_to_distorted(self, xy_u: np.ndarray) -> np.ndarray:
        """(N, 2) ideal image coords (px, rel. principal point, sx removed) -> distorted.

        Solves r_u = r_d (1 + k1 r_d^2 + k2 r_d^4) for r_d by Newton's method.
        """
        xy_u = np.asarray(xy_u, dtype=float).reshape(-1, 2)
        ru = np.hypot(xy_u[:, 0], xy_u[:, 1])
        rd = ru.copy()
        for _ in range(30):
            r2 = rd * rd
            g = rd * self.distort_factor(r2) - ru
            dg = 1.0 + 3.0 * self.kappa1 * r2 + 5.0 * self.kappa2 * r2 * r2
            step = g / np.where(np.abs(dg) < 1e-12, 1e-12, dg)
            rd = rd - step
            if np.all(np.abs(step) < 1e-9):
                break
        scale = np.where(ru > 1e-12, rd / np.where(ru > 1e-12, ru, 1.0), 1.0)
        return xy_u * scale[:, None]

    def project(self, xyz_m: np.ndarray) -> np.ndarray:
        """(N, 3) court frame, metres -> (N, 2) raw (distorted) pixels (u right, v down).

        Points behind the camera give NaN.
        """
        pc = self.to_camera(xyz_m)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy_u = self.f_px * pc[:, :2] / z[:, None]
        xy_u[z <= 0] = np.nan
        xy_d = self.ideal_to_distorted(xy_u)
        return np.column_stack([self.sx * xy_d[:, 0] + self.cx, xy_d[:, 1] + self.cy])

    def undistort(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 2) undistorted pixels of the ideal pinhole camera ``K``."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        xd = (uv[:, 0] - self.cx) / self.sx
        yd = uv[:, 1] - self.cy
        k = self.distort_factor(xd * xd + yd * yd)
        return np.column_stack([self.sx * xd * k + self.cx, yd * k + self.cy])

    def floor_points(self, uv_px: np.ndarray, z_m: float = 0.0) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 3) court frame, metres: where each viewing ray meets the
        plane Z = z_m (the floor by default); NaN where the ray does not reach it."""
        d = self.rays(uv_px)
        c = self.centre_m
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z_m - c[2]) / d[:, 2]
        t[~(t > 0)] = np.nan
        return c + t[:, None] * d

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 3) unit viewing directions in the court frame."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        xd = (uv[:, 0] - self.cx) / self.sx
        yd = uv[:, 1] - self.cy
        k = self.distort_factor(xd * xd + yd * yd)
        d_cam = np.column_stack([xd * k, yd * k, np.full(len(uv), self.f_px)])
        d = d_cam @ self.R  # R^T applied to each row
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def pixel_scale_m(self, xyz_m: np.ndarray) -> np.ndarray:
        """(N,) metres per pixel at the given court points (ignoring distortion)."""
        return self.depth_m(xyz_m) / self.f_px

    def in_image(self, uv_px: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(N,) True where raw pixels lie inside the image (with a margin)."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        w, h = self.image_size
        m = margin_px
        with np.errstate(invalid="ignore"):
            return (
                (uv[:, 0] >= -0.5 + m)
                & (uv[:, 0] <= w - 0.5 - m)
                & (uv[:, 1] >= -0.5 + m)
                & (uv[:, 1] <= h - 0.5 - m)
            )

    # --- cameras.json ----------------------------------------------------------------

    def to_dict(self) -> dict:
        d = {
            "image_size": list(self.image_size),
            "f_px": float(self.f_px),
            "kappa1": float(self.kappa1),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "sx": float(self.sx),
            "R": self.R.tolist(),
            "T": self.T.tolist(),
            "rms_px": None if not np.isfinite(self.rms_px) else float(self.rms_px),
        }
        if self.kappa2 != 0.0:
            d["kappa2"] = float(self.kappa2)
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        known = {"image_size", "f_px", "kappa1", "kappa2", "cx", "cy", "sx", "R", "T", "rms_px"}
        rms = d.get("rms_px")
        _check_camera_dict(d)
        return cls(
            image_size=tuple(d["image_size"]),
            f_px=float(d["f_px"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            R=np.array(d["R"], dtype=float),
            T=np.array(d["T"], dtype=float),
            sx=float(d.get("sx", 1.0)),
            kappa1=float(d.get("kappa1", 0.0)),
            kappa2=float(d.get("kappa2", 0.0)),
            rms_px=float("nan") if rms is None else float(rms),
            extra={k: v for k, v in d.items() if k not in known},
        )


def _check_camera_dict(d: dict) -> None:
    """ValueError naming the first entry of a camera's dict that cannot be a camera: a
    non-finite number, a focal length or scale not above 0, an image size not two positive
    integers, an R that is not a rotation (R^T R = I to 1e-3, det +1: the precision of
    another tool's rounded matrix), a T that is not 3 finite numbers. KeyError if one is
    missing."""
    size = np.asarray(d["image_size"], dtype=float).ravel()
    if size.shape != (2,) or not np.all(np.isfinite(size)) or np.any(size < 1) \
            or np.any(size != np.round(size)):
        raise ValueError(f"image_size must be two positive integers, not {d['image_size']}")
    for key in ("f_px", "cx", "cy", "sx", "kappa1", "kappa2"):
        if key in d and not np.isfinite(float(d[key])):
            raise ValueError(f"{key} is not a finite number")
    for key in ("f_px", "sx"):
        if key in d and not float(d[key]) > 0:
            raise ValueError(f"{key} must be positive, not {d[key]}")
    R, T = np.asarray(d["R"], dtype=float), np.asarray(d["T"], dtype=float).ravel()
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError("R must be a 3x3 matrix of finite numbers")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
        raise ValueError("R is not a rotation matrix (R^T R must be I and det(R) +1)")
    if T.shape != (3,) or not np.all(np.isfinite(T)):
        raise ValueError("T must be 3 finite numbers")


def look_at(centre_m: np.ndarray, target_m: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """(3, 3) rotation court -> camera for a camera at ``centre_m`` looking at ``target_m``.

    Camera axes: z forward, x right, y down in the image; court z is up.
    """
    c = np.asarray(centre_m, dtype=float)
    fwd = np.asarray(target_m, dtype=float) - c
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.vstack([right, down, fwd])
    if roll_rad:
        cr, sr = np.cos(roll_rad), np.sin(roll_rad)
        R = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]]) @ R
    return R


def fundamental_matrix(left: CameraModel, right: CameraModel) -> np.ndarray:
    """(3, 3) F with x_r^T F x_l = 0 for *undistorted* pixels (Hartley-Zisserman 9.2.2).

    Built from the two calibrated cameras: F = K_r^-T [t]_x R K_l^-1, with (R, t) the pose
    of the right camera relative to the left.
    """
    R_rel = right.R @ left.R.T
    t_rel = right.T - R_rel @ left.T
    t0, t1, t2 = t_rel
    tx = np.array([[0.0, -t2, t1], [t2, 0.0, -t0], [-t1, t0, 0.0]])
    F = np.linalg.inv(right.K).T @ tx @ R_rel @ np.linalg.inv(left.K)
    return F / np.linalg.norm(F)


def epipolar_distance_px(
    F: np.ndarray, uv_left_u: np.ndarray, uv_right_u: np.ndarray
) -> np.ndarray:
    """(N,) symmetric epipolar distance, pixels, of undistorted pixel pairs (N, 2) and (N, 2).

    The mean of each point's distance to the other's epipolar line (Hartley-Zisserman 11.4.3).
    """
    xl = np.column_stack([np.asarray(uv_left_u, float).reshape(-1, 2), np.ones(len(uv_left_u))])
    xr = np.column_stack([np.asarray(uv_right_u, float).reshape(-1, 2), np.ones(len(uv_right_u))])
    lr = xl @ F.T  # epipolar lines in the right image
    ll = xr @ F  # epipolar lines in the left image
    num = np.abs(np.sum(xr * lr, axis=1))
    d_r = num / np.hypot(lr[:, 0], lr[:, 1])
    d_l = num / np.hypot(ll[:, 0], ll[:, 1])
    return 0.5 * (d_r + d_l)
