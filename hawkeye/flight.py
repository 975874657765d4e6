"""Shuttle flight physics and geometry, shared by the simulator and the flight fit.

Quadratic drag: ``a = g - (g / Vt^2) |v| v`` (Cohen et al. 2015, "The physics of
badminton"), Vt the terminal speed (about 6.3-7.0 m/s for a feather shuttle).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.81
GRAVITY = np.array([0.0, 0.0, -G_MPS2])
TERMINAL_SPEED_MPS = 6.7
TERMINAL_SPEED_BOUNDS_MPS = (5.5, 8.0)
# no shuttle flies faster: the fastest smash measured, 565 km/h (157 m/s; Guinness World
# Records, 2023), with a margin
MAX_SPEED_MPS = 160.0


@dataclass(frozen=True)
class ShuttleGeometry:
    """Shuttle dimensions (metres). The cork is modelled as a sphere of the cork diameter
    at the nose; the skirt as a truncated cone behind it, opening to the skirt diameter."""

    cork_diameter_m: float = 0.026
    skirt_length_m: float = 0.066  # from the cork centre to the rim of the skirt
    skirt_diameter_m: float = 0.064
    skirt_base_diameter_m: float = 0.020  # where the feathers leave the cork
    skirt_base_m: float = 0.0065  # from the cork centre to where the feathers leave it
    feather_opacity: float = 0.85  # feathers let a little of the background through

    @property
    def cork_radius_m(self) -> float:
        return self.cork_diameter_m / 2


SHUTTLE = ShuttleGeometry()


def acceleration(v_mps: np.ndarray, vt_mps: float) -> np.ndarray:
    """(N, 3) or (3,) velocity, m/s -> acceleration, m/s^2, under gravity and quadratic drag."""
    v = np.asarray(v_mps, dtype=float)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return GRAVITY - (G_MPS2 / vt_mps**2) * speed * v


def _rk4_step(p: np.ndarray, v: np.ndarray, dt: float, vt: float) -> tuple[np.ndarray, np.ndarray]:
    a1 = acceleration(v, vt)
    v2 = v + 0.5 * dt * a1
    a2 = acceleration(v2, vt)
    v3 = v + 0.5 * dt * a2
    a3 = acceleration(v3, vt)
    v4 = v + dt * a3
    a4 = acceleration(v4, vt)
    p_new = p + dt * (v + 2 * v2 + 2 * v3 + v4) / 6.0
    v_new = v + dt * (a1 + 2 * a2 + 2 * a3 + a4) / 6.0
    return p_new, v_new


def integrate(
    p0_m: np.ndarray,
    v0_mps: np.ndarray,
    t_s: np.ndarray,
    vt_mps: float = TERMINAL_SPEED_MPS,
    max_step_s: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities at times ``t_s`` (seconds after the start, >= 0, any order).

    p0_m, v0_mps : (3,) start position (m) and velocity (m/s), court frame.
    Returns (N, 3) positions and (N, 3) velocities. Fixed-step RK4 no coarser than
    ``max_step_s``, landing exactly on every requested time.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    order = np.argsort(t)
    pos = np.empty((len(t), 3))
    vel = np.empty((len(t), 3))
    p = np.asarray(p0_m, dtype=float).copy()
    v = np.asarray(v0_mps, dtype=float).copy()
    now = 0.0
    for i in order:
        span = t[i] - now
        if span > 0:
            n = int(np.ceil(span / max_step_s))
            dt = span / n
            for _ in range(n):
                p, v = _rk4_step(p, v, dt, vt_mps)
            now = t[i]
        pos[i], vel[i] = p, v
    return pos, vel


def integrate_until_floor(
    p0_m: np.ndarray,
    v0_mps: np.ndarray,
    vt_mps: float = TERMINAL_SPEED_MPS,
    step_s: float = 2e-4,
    t_max_s: float = 10.0,
    floor_z_m: float = SHUTTLE.cork_radius_m,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Integrate from (p0, v0) until the cork centre descends to ``floor_z_m``.

    The cork's lowest point touches the floor when its centre is one cork radius up.
    Returns times (K,), positions (K, 3), velocities (K, 3) on the fine grid, and the
    contact time in seconds (refined by a fractional RK4 step; NaN if none by t_max_s).
    """
    p = np.asarray(p0_m, dtype=float).copy()
    v = np.asarray(v0_mps, dtype=float).copy()
    ts, ps, vs = [0.0], [p.copy()], [v.copy()]
    t = 0.0
    while t < t_max_s:
        p_new, v_new = _rk4_step(p, v, step_s, vt_mps)
        if p_new[2] <= floor_z_m and v_new[2] < 0:
            lo, hi = 0.0, step_s  # bisection on the sub-step for the exact crossing
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                pm, _vm = _rk4_step(p, v, mid, vt_mps)
                lo, hi = (mid, hi) if pm[2] > floor_z_m else (lo, mid)
            pc, vc = _rk4_step(p, v, hi, vt_mps)
            ts.append(t + hi)
            ps.append(pc)
            vs.append(vc)
            return np.array(ts), np.array(ps), np.array(vs), t + hi
        p, v, t = p_new, v_new, t + step_s
        ts.append(t)
        ps.append(p.copy())
        vs.append(v.copy())
    return np.array(ts), np.array(ps), np.array(vs), float("nan")


def blob_offset_m(geometry: ShuttleGeometry = SHUTTLE) -> float:
    """Distance (m) from the cork centre back to the centroid of the shuttle's silhouette
    seen from the side (the typical case; see :func:`silhouette_offset_m` for any view).

    The silhouette is cork (disc) plus skirt (trapezoid in side view); its area-weighted
    centroid lies behind the cork along the flight direction.
    """
    r = geometry.cork_radius_m
    cork_area = np.pi * r * r
    L = geometry.skirt_length_m
    a, b = geometry.skirt_base_diameter_m, geometry.skirt_diameter_m
    skirt_area = 0.5 * (a + b) * L
    # centroid of a trapezoid from the narrow side: L (a + 2b) / (3 (a + b))
    skirt_centroid = L * (a + 2 * b) / (3 * (a + b))
    return float(skirt_area * skirt_centroid / (cork_area + skirt_area))


def silhouette_offset_m(sin_view: np.ndarray, geometry: ShuttleGeometry = SHUTTLE) -> np.ndarray:
    """(N,) distance (m) along the shuttle's axis, back from the cork centre, of the point
    whose image is the centroid of the shuttle's picture, seen at angle theta between the
    axis and the line of sight; sin_view : (N,) sin(theta), 1 = side view.

    The picture (orthographic) is the cork's disc in front of the skirt, the convex hull of
    the two rings where the feathers leave the cork and at the rim, feathers weighted by their
    opacity. Seen from the side the centroid is on the skirt's body; seen along the axis the
    rim's disc dominates and the centroid moves back towards the rim (but its image offset,
    d sin(theta), shrinks). Tabulated once on a 0.25 mm grid, interpolated in sin(theta).
    """
    s_tab, d_tab = _silhouette_table(geometry)
    return np.interp(np.clip(np.asarray(sin_view, float), s_tab[0], 1.0), s_tab, d_tab)


def _in_convex_hull(equations: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(rows, cols) grid points (X, Y, each row of X the same xs) inside a convex polygon
    given by its half-planes a x + b y + c <= 0 (``ConvexHull.equations``): each row's
    inside is an interval of x, found from the half-planes (no test of every point)."""
    a, b, c = equations[:, 0], equations[:, 1], equations[:, 2]
    rest = b[None, :] * Y[:, :1] + c[None, :]  # (rows, planes): b y + c
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -rest / a[None, :]
    lo = np.max(np.where(a < 0, bound, -np.inf), axis=1, initial=-np.inf)
    hi = np.min(np.where(a > 0, bound, np.inf), axis=1, initial=np.inf)
    flat = np.all(np.where(a == 0, rest <= 0.0, True), axis=1)  # planes parallel to x
    return (X >= lo[:, None]) & (X <= hi[:, None]) & flat[:, None]


@functools.lru_cache(maxsize=4)
def _silhouette_table(geometry: ShuttleGeometry, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull

    g = geometry
    sins = np.linspace(0.05, 1.0, n)
    ang = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    step = 2.5e-4
    xs = np.arange(-g.cork_radius_m - step, g.skirt_length_m + g.skirt_diameter_m / 2, step)
    ys = np.arange(-g.skirt_diameter_m / 2 - step, g.skirt_diameter_m / 2 + 2 * step, step)
    X, Y = np.meshgrid(xs, ys)
    cork = X**2 + Y**2 <= g.cork_radius_m**2
    cork_n, cork_x = float(cork.sum()), float(X[cork].sum())
    out = []
    for s in sins:
        c = np.sqrt(1.0 - s * s)  # a ring perpendicular to the axis is an ellipse c high
        rings = [np.c_[d * s + 0.5 * w * c * np.cos(ang), 0.5 * w * np.sin(ang)]
                 for d, w in ((g.skirt_base_m, g.skirt_base_diameter_m),
                              (g.skirt_length_m, g.skirt_diameter_m))]
        inside = _in_convex_hull(ConvexHull(np.vstack(rings)).equations, X, Y) & ~cork
        n_skirt, x_skirt = float(inside.sum()), float(X[inside].sum())
        w_sum = cork_n + g.feather_opacity * n_skirt
        out.append((cork_x + g.feather_opacity * x_skirt) / w_sum / s)  # image offset / sin
    return sins, np.array(out)
