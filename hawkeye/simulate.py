"""Realistic stereo simulator of badminton matches (rigs, flights, players, rendered videos).

``make_rig`` builds a plausible two-camera rig around the court of ``hawkeye.court``;
``simulate_workspace`` writes a whole workspace of the data contract with its truth.
"""

from __future__ import annotations

import numpy as np

from hawkeye import court
from hawkeye.camera import CameraModel, look_at

LAYOUTS: tuple[str, ...] = ("wide", "binocular")

# Barrel distortion at the image corner, as a fraction of the corner radius: r_u = r_d (1 + d).
CORNER_DISTORTION_FRACTION = 0.03
IMAGE_MARGIN_FRACTION = 0.06  # free border around the court's bounding box in the image


def _framing_points_m() -> np.ndarray:
    """(N, 3) court points every camera must see: landmarks, outer corners, posts top and foot."""
    _, lm = court.landmark_array()
    hx, hy = court.HALF_WIDTH_DOUBLES_M, court.HALF_LENGTH_M
    corners = np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    posts = np.array([[sx * court.NET_POST_X_M, 0.0, z] for sx in (-1, 1) for z in (0.0, 1.55)])
    return np.vstack([lm, corners, posts])


def _aim(centre_m: np.ndarray, target_m: np.ndarray, roll_rad: float) -> np.ndarray:
    """Rotation looking from centre_m so the framing points' box is centred on the axis."""
    pts = _framing_points_m()
    R = look_at(centre_m, target_m, roll_rad)
    for _ in range(4):  # re-aim at the centre of the normalised bounding box
        pc = (pts - centre_m) @ R.T
        xy = pc[:, :2] / pc[:, 2:3]
        mid = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
        d = R.T @ np.array([mid[0], mid[1], 1.0])
        R = look_at(centre_m, centre_m + d, roll_rad)
    return R


def _fit_focal_px(centre_m, R, image_size, cx, cy, margin_frac) -> float:
    """Largest focal length (px) that keeps every framing point inside the image with a margin.

    Barrel distortion only pulls points inwards, so fitting the ideal image is sufficient.
    """
    w, h = image_size
    pc = (_framing_points_m() - centre_m) @ R.T
    xy = pc[:, :2] / pc[:, 2:3]  # normalised ideal coordinates
    m = margin_frac * min(w, h)
    limits = []
    for axis, lo, hi in ((0, -cx + m, w - 1 - cx - m), (1, -cy + m, h - 1 - cy - m)):
        v = xy[:, axis]
        limits.append(np.min(np.where(v > 0, hi / np.maximum(v, 1e-12), np.inf)))
        limits.append(np.min(np.where(v < 0, lo / np.minimum(v, -1e-12), np.inf)))
    return float(min(limits))


def _small_rotation(jit) -> np.ndarray:
    """(3, 3) rotation by a fraction of a degree about each axis (mounting error)."""
    ax, ay, az = np.deg2rad([jit(0.3), jit(0.3), jit(0.3)])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def make_rig(
    layout: str,
    image_size: tuple[int, int] = (1280, 720),
    rng: np.random.Generator | None = None,
) -> dict[str, CameraModel]:
    """A plausible true rig {"left", "right"} behind the near end (y < 0) of the court.

    layout : ``wide`` -- two cameras 4-6 m high behind the two near corners, each seeing
    the whole court; ``binocular`` -- a side-by-side pair (baseline about 0.7 m) behind
    the centre of the near end. image_size : (w, h) pixels. rng : jitters positions,
    aim, roll, focal length, principal point and distortion (a different rig per seed);
    None gives the nominal rig. Distortion is Tsai barrel (kappa1 > 0 in the contract's
    ``x_u = x_d (1 + kappa1 r_d^2)``), scaled so the corner of any image size is a few % in.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, not {layout!r}")
    w, h = int(image_size[0]), int(image_size[1])

    def jit(scale: float, size: int | None = None) -> np.ndarray | float:
        if rng is None:
            return np.zeros(size) if size else 0.0
        return rng.uniform(-scale, scale, size) if size else float(rng.uniform(-scale, scale))

    if layout == "wide":
        base = [np.array([-4.3, -10.6, 5.0]), np.array([4.3, -10.6, 5.0])]
        jitter_pos = np.array([0.4, 0.6, 0.6])
    else:
        half_b = 0.35 + jit(0.1)
        mid = np.array([0.0, -11.8, 5.3]) + jit(1.0, 3) * np.array([0.3, 0.6, 0.6])
        base = [mid - [half_b, 0, 0], mid + [half_b, 0, 0]]
        jitter_pos = np.array([0.02, 0.02, 0.02])
    cams = {}
    for name, nominal in zip(("left", "right"), base, strict=True):
        centre = nominal + jit(1.0, 3) * jitter_pos
        if layout == "wide" or name == "left":
            target = np.array([0.0, 0.0, 0.0]) + jit(1.0, 3) * np.array([0.5, 0.8, 0.3])
            R_shared = _aim(centre, target, np.deg2rad(jit(1.5)))
        # a binocular pair is mounted (nearly) parallel: the right camera shares the aim
        R = R_shared if name == "left" or layout == "wide" else _small_rotation(jit) @ R_shared
        pp_default = (0.006, -0.004) if name == "left" else (-0.005, 0.005)
        pp = np.array(pp_default) if rng is None else rng.uniform(-0.012, 0.012, 2)
        cx, cy = (w - 1) / 2 + pp[0] * w, (h - 1) / 2 + pp[1] * h
        margin = IMAGE_MARGIN_FRACTION + (0.0 if rng is None else rng.uniform(0.0, 0.05))
        f = _fit_focal_px(centre, R, (w, h), cx, cy, margin)
        corner_r2 = (w / 2) ** 2 + (h / 2) ** 2
        kappa1 = (CORNER_DISTORTION_FRACTION + jit(0.015)) / corner_r2
        cams[name] = CameraModel(
            image_size=(w, h), f_px=f, cx=cx, cy=cy, R=R, T=-R @ centre, sx=1.0, kappa1=kappa1
        )
    return cams
