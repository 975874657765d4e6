"""Least-squares fit of one shot's flight and its first floor contact.

The measured 3D points are the triangulated *blob centroids*; the shuttle's cork leads
the centroid along the flight by ``d`` (``flight.blob_offset_m()``, about 3.3 cm), so the
model predicts ``centroid(t) = cork(t) - d * v(t) / |v(t)|``.

Models (``FlightFit.model``):

- ``drag``: the physical flight, quadratic drag (``hawkeye.flight``; Cohen et al. 2015),
  parameters ``[x0, y0, z0, vx0, vy0, vz0, Vt]``: the cork's position (m) and velocity (m/s)
  at ``t_ref_s`` and the terminal speed, bounded by ``flight.TERMINAL_SPEED_BOUNDS_MPS``.
  Integrated by fixed-step RK4 on a grid of ``FitConfig.step_s`` (default 8 ms: under
  0.05 mm model error even for a 90 m/s smash, tested against ``flight.integrate``),
  evaluated between grid nodes by cubic Hermite interpolation on the nodes' positions and
  velocities (4th-order accurate). The Jacobian is a forward difference over a batch of
  perturbed parameter vectors integrated together; a shot fits in a few tenths of a second.
- ``poly``: the fallback where physics cannot fit (too few points, or a flight the drag
  model does not explain): the cork as a polynomial in ``t - t_ref_s`` per axis. Before
  it, where the drag model does not explain a whole flight, it is fitted to the flight's
  last ``tail_s`` (the descent decides the landing; a real shuttle's drag is not one
  constant Vt from a fast clear to its fall).

Fit: residuals whitened by each point's covariance (``r = L^-1 (meas - pred)``,
``cov = L L^T``), so they are in units of sigma. A robust pass (soft-L1 loss, Triggs et al.
2000 / scipy ``least_squares``) on the points before any that may be the shuttle at rest
(low and slow, a long low run, or the bottom of a bounce), then points farther than
``reject_sigma`` (Mahalanobis) and points after the fitted floor contact are dropped
(the rest points are taken back where they fit before the contact) and the fit repeated
with a plain quadratic loss until the inlier set is stable. Parameter covariance
``(J^T J)^-1 * max(1, chi2 / dof)`` (Gauss-Newton). The contact point's covariance is that
covariance pushed through the numerical Jacobian of the map parameters -> contact (x, y)
(kept as ``Contact.jac_xy``). Errors the fit cannot see (a calibration error moves every
point of a flight together) are propagated by ``fit_response``: the linearised fit's answer
to a displacement of the measured points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from scipy.optimize import least_squares

from hawkeye import flight

CORK_RADIUS_M = flight.SHUTTLE.cork_radius_m
G_MPS2 = flight.G_MPS2  # a module constant, so the compiled kernels see it as one


@dataclass(frozen=True)
class FitConfig:
    """Settings of the flight fit (units in the names)."""

    step_s: float = 0.008  # RK4 step of the drag model (<= 0.05 mm model error at 90 m/s)
    blob_offset_m: float = flight.blob_offset_m()  # cork centre ahead of the blob centroid
    loss: str = "soft_l1"  # robust first pass
    loss_scale_sigma: float = 2.0  # robust loss scale, in sigma (whitened residual units)
    reject_sigma: float = 4.0  # Mahalanobis distance beyond which a point is an outlier
    max_refits: int = 5
    min_points_drag: int = 8
    min_points_poly: int = 5
    poly_degree: int = 3
    default_sigma_m: float = 0.01  # per-axis sigma where no covariance is given
    min_sigma_m: float = 5e-4  # floor on each point's sigma (guards singular covariances)
    max_rms_sigma: float = 3.0  # normalised RMS above which the drag model is rejected
    min_inlier_fraction: float = 0.5
    # where the drag model does not explain a whole flight (a real shuttle's drag is not
    # one constant Vt from a 25 m/s clear to its fall), it is fitted to the last tail_s of
    # it before the polynomial is tried: the descent is what decides the landing
    tail_s: float = 0.5
    vt_init_mps: float = flight.TERMINAL_SPEED_MPS
    vt_bounds_mps: tuple[float, float] = flight.TERMINAL_SPEED_BOUNDS_MPS
    still_height_m: float = 0.12  # the shuttle at rest on the floor lies below this
    still_speed_mps: float = 1.0  # ... and moves slower than this
    still_run_points: int = 6  # ... or stays that low for this many points
    # ... or, a point that low, the lowest of a bounce: none of the next bounce_points is
    # lower and they rise at least bounce_rise_m (a cork bounces off the floor; a flight
    # does not turn up there unless it was hit, which ends it too)
    bounce_points: int = 6
    bounce_rise_m: float = 0.05
    cut_after_contact: bool = True  # drop points after the fitted floor contact
    contact_horizon_s: float = 3.0  # how far past the last point to look for the floor
    floor_z_m: float = CORK_RADIUS_M  # cork centre height at contact


@dataclass(frozen=True)
class FlightFit:
    """A fitted flight of one shot. Times are on the caller's clock (seconds).

    ok / reason : success, or why not.   model : ``drag``, ``poly`` or ``none``.
    params : (P,) see the module doc.   param_cov : (P, P).
    inliers : (N,) bool, the points of the final fit (in the caller's order).
    after_contact : (N,) bool, points cut as on/after the floor contact.
    rms_m : RMS 3D residual of the inliers.   rms_sigma : RMS whitened residual per axis.
    vt_mps : terminal speed (NaN for poly).   t_ref_s : time of the parameters.
    t_first_s, t_last_s : time span of the inliers.
    """

    ok: bool
    reason: str
    model: str
    params: np.ndarray = field(default_factory=lambda: np.zeros(0))
    param_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    after_contact: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    rms_m: float = float("nan")
    rms_sigma: float = float("nan")
    vt_mps: float = float("nan")
    t_ref_s: float = float("nan")
    t_first_s: float = float("nan")
    t_last_s: float = float("nan")
    n_points: int = 0
    blob_offset_m: float = flight.blob_offset_m()
    step_s: float = 0.008
    poly_degree: int = 0

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))

    def states(self, t_s: np.ndarray, params: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Cork centre (B, K, 3) m and velocity (B, K, 3) m/s at times t_s (K,) for a
        batch of parameter vectors (B, P) (default: the fitted one, B = 1)."""
        p = self.params[None] if params is None else np.atleast_2d(params)
        return _model_states(self.model, p, self.t_ref_s, np.atleast_1d(t_s), self.step_s,
                             self.poly_degree)

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) cork-centre position (court frame, m) at times t_s (K,)."""
        return self.states(t_s)[0][0]

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) velocity (m/s) at times t_s (K,)."""
        return self.states(t_s)[1][0]


@dataclass(frozen=True)
class Contact:
    """First floor contact of a fitted flight (the cork's lowest point reaches z = 0).

    t_s : time (caller's clock).   frame : fractional left-stream frame.
    xy_m : (2,) contact point, court frame.   cov_xy_m2 : (2, 2) its covariance.
    vel_mps : (3,) velocity at contact.
    extrapolated_s : time from the last inlier point to the contact (>0: beyond the data).
    last_z_m : cork height at the last inlier point.
    jac_xy : (2, P) d(contact xy)/d(fit parameters), for propagating other errors.
    """

    ok: bool
    reason: str
    t_s: float = float("nan")
    frame: float = float("nan")
    xy_m: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    cov_xy_m2: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    vel_mps: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    extrapolated_s: float = float("nan")
    last_z_m: float = float("nan")
    jac_xy: np.ndarray = field(default_factory=lambda: np.full((2, 0), np.nan))


# --- geometry helpers ----------------------------------------------------------------


def cork_from_centroid(xyz_m: np.ndarray, vel_mps: np.ndarray,
                       offset_m: float = flight.blob_offset_m()) -> np.ndarray:
    """Cork centre from the blob centroid: ``cork = centroid + d * v / |v|``.

    xyz_m : (N, 3) or (3,) blob centroid, court frame, m.   vel_mps : same shape, m/s.
    Where the speed is ~0 (shuttle at rest) the direction is unknown and no shift is made.
    """
    xyz = np.asarray(xyz_m, dtype=float)
    return xyz + offset_m * _unit(np.asarray(vel_mps, dtype=float))


def _unit(v: np.ndarray) -> np.ndarray:
    # a diverged trial state of a fit (a speed past 1e154 m/s, or NaN) stays inf or NaN,
    # quietly: the solver rejects the step
    with np.errstate(invalid="ignore", over="ignore"):
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        return np.where(speed > 1e-6, v / np.maximum(speed, 1e-12), 0.0)


def whitening(cov_m2: np.ndarray | None, n: int, config: FitConfig) -> np.ndarray:
    """(N, 3, 3) matrices W with W cov W^T = I (W = L^-1, cov = L L^T)."""
    if cov_m2 is None:
        return np.broadcast_to(np.eye(3) / config.default_sigma_m, (n, 3, 3)).copy()
    cov = np.asarray(cov_m2, dtype=float).reshape(n, 3, 3)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2)) + np.eye(3) * config.min_sigma_m**2
    bad = ~np.all(np.isfinite(cov), axis=(1, 2))
    cov[bad] = np.eye(3) * config.default_sigma_m**2
    return np.linalg.inv(np.linalg.cholesky(cov))


# --- models --------------------------------------------------------------------------


def _drag_grid(params: np.ndarray, t_ref: float, t_lo: float, t_hi: float, h: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RK4 grid of the drag flight for a batch of parameters (B, 7), covering [t_lo, t_hi].

    Returns grid times (K,), positions (B, K, 3), velocities (B, K, 3).
    """
    n_fwd = max(1, int(np.ceil((t_hi - t_ref) / h - 1e-9)))
    n_bwd = max(0, int(np.ceil((t_ref - t_lo) / h - 1e-9)))
    p0, v0, vt = params[:, 0:3], params[:, 3:6], params[:, 6:7]
    fwd_p, fwd_v = _rk4_run(p0, v0, vt, h, n_fwd)
    if n_bwd:
        bwd_p, bwd_v = _rk4_run(p0, v0, vt, -h, n_bwd)
        pos = np.concatenate([bwd_p[:, :0:-1], fwd_p], axis=1)
        vel = np.concatenate([bwd_v[:, :0:-1], fwd_v], axis=1)
    else:
        pos, vel = fwd_p, fwd_v
    times = t_ref + h * np.arange(-n_bwd, n_fwd + 1)
    return times, pos, vel


def _rk4_run(p: np.ndarray, v: np.ndarray, vt: np.ndarray, h: float, n: int,
             stop_z: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """n fixed RK4 steps of size h (may be negative) for a batch; (B, n+1, 3) states.

    p, v : (B, 3) start states; vt : (B, 1) terminal speeds. With stop_z, may stop early
    once every member's z is below stop_z (the rows after a member's own crossing are
    then not meaningful, only its first crossing is). Small batches run member by member
    in a compiled loop (:func:`_rk4_members`), large ones vectorised across the batch.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # a wild trial step: inf, rejected
        if len(p) <= 16:
            return _rk4_run_scalar(p, v, vt, h, n, stop_z)
        return _rk4_run_numpy(p, v, vt, h, n, stop_z)


def _rk4_run_scalar(p: np.ndarray, v: np.ndarray, vt: np.ndarray, h: float, n: int,
                    stop_z: float | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_rk4_run` member by member: positions and velocities (B, m, 3), m the longest
    member's run (each member's rows after its own stop repeat its last row)."""
    out = np.empty((len(p), n + 1, 6))
    # the drag constants g / Vt^2 as Python computes them (its float ** 2 is C's pow, which
    # can differ from Vt * Vt in the last bit)
    k = np.array([G_MPS2 / float(w) ** 2 for w in np.asarray(vt, float).reshape(-1)])
    lengths = _rk4_members(np.ascontiguousarray(p, float).reshape(-1, 3),
                           np.ascontiguousarray(v, float).reshape(-1, 3), k, float(h), int(n),
                           stop_z is not None, float(stop_z) if stop_z is not None else 0.0,
                           out)
    out = out[:, :int(lengths.max())] if len(p) else out[:, :1]
    return out[:, :, :3], out[:, :, 3:]


@numba.njit(cache=True)
def _rk4_members(p, v, k, h, n, stop, stop_z, out):
    """RK4 of the drag flight per member b of p, v (B, 3) m, m/s with drag constants
    k = g / Vt^2 (B,) 1/m: out[b, :] (B, n + 1, 6) the rows [x, y, z, vx, vy, vz] every h
    seconds (stopping after the first row with z < stop_z when ``stop``; later rows repeat
    the last one, up to the longest run). Returns each member's run length (B,). The
    arithmetic is that of plain Python floats, term by term in the order written."""
    g, hh, h6 = G_MPS2, 0.5 * h, h / 6.0
    lengths = np.empty(p.shape[0], np.int64)
    for b in range(p.shape[0]):
        kb = k[b]
        x, y, z = p[b, 0], p[b, 1], p[b, 2]
        a, bb, c = v[b, 0], v[b, 1], v[b, 2]
        out[b, 0, 0], out[b, 0, 1], out[b, 0, 2] = x, y, z
        out[b, 0, 3], out[b, 0, 4], out[b, 0, 5] = a, bb, c
        rows = 1
        for _ in range(n):
            s = kb * math.sqrt(a * a + bb * bb + c * c)
            a1x, a1y, a1z = -s * a, -s * bb, -g - s * c
            a2, b2, c2 = a + hh * a1x, bb + hh * a1y, c + hh * a1z
            s = kb * math.sqrt(a2 * a2 + b2 * b2 + c2 * c2)
            a2x, a2y, a2z = -s * a2, -s * b2, -g - s * c2
            a3, b3, c3 = a + hh * a2x, bb + hh * a2y, c + hh * a2z
            s = kb * math.sqrt(a3 * a3 + b3 * b3 + c3 * c3)
            a3x, a3y, a3z = -s * a3, -s * b3, -g - s * c3
            a4, b4, c4 = a + h * a3x, bb + h * a3y, c + h * a3z
            s = kb * math.sqrt(a4 * a4 + b4 * b4 + c4 * c4)
            a4x, a4y, a4z = -s * a4, -s * b4, -g - s * c4
            x += h6 * (a + 2 * a2 + 2 * a3 + a4)
            y += h6 * (bb + 2 * b2 + 2 * b3 + b4)
            z += h6 * (c + 2 * c2 + 2 * c3 + c4)
            a += h6 * (a1x + 2 * a2x + 2 * a3x + a4x)
            bb += h6 * (a1y + 2 * a2y + 2 * a3y + a4y)
            c += h6 * (a1z + 2 * a2z + 2 * a3z + a4z)
            out[b, rows, 0], out[b, rows, 1], out[b, rows, 2] = x, y, z
            out[b, rows, 3], out[b, rows, 4], out[b, rows, 5] = a, bb, c
            rows += 1
            if stop and z < stop_z:
                break
        lengths[b] = rows
    longest = 0
    for b in range(p.shape[0]):
        longest = max(longest, lengths[b])
    for b in range(p.shape[0]):
        for r in range(lengths[b], longest):  # past its own crossing: held
            for i in range(6):
                out[b, r, i] = out[b, lengths[b] - 1, i]
    return lengths


def _rk4_run_numpy(p: np.ndarray, v: np.ndarray, vt: np.ndarray, h: float, n: int,
                   stop_z: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """n fixed RK4 steps of size h (may be negative) for a batch; (B, n+1, 3) states.

    p, v : (B, 3) start states; vt : (B, 1) terminal speeds. With stop_z, stops early once
    every member's z is below stop_z. Works on (3, B) arrays: fewer, larger numpy calls.
    """
    k = (flight.G_MPS2 / vt**2).ravel()
    g = -flight.GRAVITY[:, None]

    def acc(vv: np.ndarray) -> np.ndarray:
        return -(k * np.sqrt((vv * vv).sum(0))) * vv - g

    P, V = p.T.copy(), v.T.copy()
    out_p = np.empty((n + 1, 3, len(k)))
    out_v = np.empty_like(out_p)
    out_p[0], out_v[0] = P, V
    last = n
    for i in range(n):
        a1 = acc(V)
        v2 = V + 0.5 * h * a1
        a2 = acc(v2)
        v3 = V + 0.5 * h * a2
        a3 = acc(v3)
        v4 = V + h * a3
        a4 = acc(v4)
        P = P + (h / 6.0) * (V + 2 * v2 + 2 * v3 + v4)
        V = V + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
        out_p[i + 1], out_v[i + 1] = P, V
        if stop_z is not None and np.all(P[2] < stop_z):
            last = i + 1
            break
    return (np.transpose(out_p[:last + 1], (2, 0, 1)),
            np.transpose(out_v[:last + 1], (2, 0, 1)))


def _hermite(times: np.ndarray, pos: np.ndarray, vel: np.ndarray, t: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation of grid states (B, K, 3) at times t (M,)."""
    h = times[1] - times[0]
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = ((t - times[i]) / h)[None, :, None]
    p0, p1, m0, m1 = pos[:, i], pos[:, i + 1], vel[:, i] * h, vel[:, i + 1] * h
    s2, s3 = s * s, s * s * s
    # a wild trial step of the fit can integrate to inf or NaN states (the compiled
    # integrator gives them without a warning): left to the fit's own checks, unwarned
    with np.errstate(invalid="ignore", over="ignore"):
        p = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 \
            + (s3 - s2) * m1
        dp = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1
              + (3 * s2 - 2 * s) * m1) / h
    return p, dp


def _poly_states(params: np.ndarray, t_ref: float, t: np.ndarray, degree: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    coef = params.reshape(len(params), 3, degree + 1)  # (B, axis, power)
    dt = t - t_ref
    powers = dt[:, None] ** np.arange(degree + 1)  # (M, D)
    dpowers = np.zeros_like(powers)
    dpowers[:, 1:] = np.arange(1, degree + 1) * dt[:, None] ** np.arange(degree)
    return np.einsum("bad,md->bma", coef, powers), np.einsum("bad,md->bma", coef, dpowers)


def _model_states(model: str, params: np.ndarray, t_ref: float, t: np.ndarray, step_s: float,
                  degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Cork positions and velocities (B, M, 3) at times t (M,) for parameters (B, P)."""
    if model == "poly":
        return _poly_states(params, t_ref, t, degree)
    if model != "drag":
        raise ValueError(f"no flight model {model!r}")
    grid = _drag_grid(params, t_ref, float(t.min()), float(t.max()), step_s)
    return _hermite(*grid, t)


def _drag_residuals(params: np.ndarray, t_ref: float, t: np.ndarray, xyz: np.ndarray,
                    W: np.ndarray, step_s: float, offset_m: float) -> np.ndarray:
    """Whitened residuals (B, 3 * M) of the drag model for parameters (B, 7) at the
    measured centroids xyz (M, 3) m at times t (M,) s, whitening W (M, 3, 3):
    ``W (xyz - (cork - offset_m * v / |v|))``, the cork on :func:`_drag_grid`'s RK4 grid
    interpolated as :func:`_hermite` does. The fit's hot path: one compiled call (grid,
    interpolation, whitening) instead of a few dozen numpy calls, the same arithmetic."""
    if len(params) > 16:  # _rk4_run integrates such batches vectorised, not member-wise
        times, pos, vel = _drag_grid(params, t_ref, float(t.min()), float(t.max()), step_s)
        pos = pos - offset_m * _unit(vel)
        return np.einsum("nij,bnj->bni", W, xyz[None] - pos).reshape(len(params), -1)
    t_lo, t_hi = float(t.min()), float(t.max())  # (no points: _drag_grid's ValueError)
    n_fwd = max(1, int(np.ceil((t_hi - t_ref) / step_s - 1e-9)))
    n_bwd = max(0, int(np.ceil((t_ref - t_lo) / step_s - 1e-9)))
    # the drag constants g / Vt^2 as _rk4_run_scalar computes them (Python's float ** 2)
    k = np.array([G_MPS2 / w**2 for w in params[:, 6].tolist()])
    out = np.empty((len(params), len(t), 3))
    _drag_residuals_kernel(np.ascontiguousarray(params, float), k, float(t_ref),
                           float(step_s), n_fwd, n_bwd, t, np.ascontiguousarray(xyz),
                           np.ascontiguousarray(W), float(offset_m), out)
    return out.reshape(len(params), -1)


@numba.njit(cache=True)
def _drag_grid_kernel(params, k, t_ref, h, n_fwd, n_bwd):
    """:func:`_drag_grid` compiled, for parameters (B, 7) with drag constants k (B,):
    grid times (K,) and states (B, K, 6) [x, y, z, vx, vy, vz], K = n_bwd + n_fwd + 1."""
    B = params.shape[0]
    p, v = params[:, 0:3].copy(), params[:, 3:6].copy()
    fwd = np.empty((B, n_fwd + 1, 6))
    _rk4_members(p, v, k, h, n_fwd, False, 0.0, fwd)
    states = np.empty((B, n_bwd + n_fwd + 1, 6))
    if n_bwd:
        bwd = np.empty((B, n_bwd + 1, 6))
        _rk4_members(p, v, k, -h, n_bwd, False, 0.0, bwd)
        for g in range(n_bwd):
            states[:, g] = bwd[:, n_bwd - g]
    states[:, n_bwd:] = fwd
    times = np.empty(n_bwd + n_fwd + 1)
    for g in range(times.shape[0]):
        times[g] = t_ref + h * float(g - n_bwd)
    return times, states


@numba.njit(cache=True)
def _drag_residuals_kernel(params, kd, t_ref, step_s, n_fwd, n_bwd, t, xyz, W, offset, out):
    """:func:`_drag_residuals`' work: out (B, M, 3) for the points' times t (M,) on the
    grid of :func:`_drag_grid_kernel`. Each expression is :func:`_hermite`'s,
    :func:`_unit`'s and the whitening einsum's, in their order (the results are
    bit-identical to the numpy path)."""
    times, states = _drag_grid_kernel(params, kd, t_ref, step_s, n_fwd, n_bwd)
    i = np.searchsorted(times, t, side="right") - 1
    h = times[1] - times[0]
    err, v = np.empty(3), np.empty(3)
    for b in range(states.shape[0]):
        for m in range(t.shape[0]):
            k = min(max(i[m], 0), len(times) - 2)
            s = (t[m] - times[k]) / h
            s2, s3 = s * s, s * s * s
            w0, w1, w2, w3 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
            d0, d1 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1
            d2, d3 = -6 * s2 + 6 * s, 3 * s2 - 2 * s
            for a in range(3):
                p0, p1 = states[b, k, a], states[b, k + 1, a]
                m0, m1 = states[b, k, 3 + a] * h, states[b, k + 1, 3 + a] * h
                err[a] = w0 * p0 + w1 * m0 + w2 * p1 + w3 * m1  # the cork, for now
                v[a] = (d0 * p0 + d1 * m0 + d2 * p1 + d3 * m1) / h
            speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            for a in range(3):
                u = v[a] / max(speed, 1e-12) if speed > 1e-6 else 0.0
                err[a] = xyz[m, a] - (err[a] - offset * u)  # measured - centroid
            for a in range(3):
                # numpy's einsum sums the three products as (0 + 2) + 1 (two SIMD lanes)
                out[b, m, a] = (W[m, a, 0] * err[0] + W[m, a, 2] * err[2]) + W[m, a, 1] * err[1]


# --- the fit -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Problem:
    """One model's least-squares problem on a fixed set of measured points."""

    model: str
    t: np.ndarray  # (N,) s
    xyz: np.ndarray  # (N, 3) measured centroids
    W: np.ndarray  # (N, 3, 3) whitening
    t_ref: float
    config: FitConfig
    degree: int

    def residuals_batch(self, params: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Whitened residuals (B, 3 * n) of points idx for parameters (B, P)."""
        if self.model == "drag":
            return _drag_residuals(params, self.t_ref, self.t[idx], self.xyz[idx],
                                   self.W[idx], self.config.step_s,
                                   self.config.blob_offset_m)
        pos, vel = _model_states(self.model, params, self.t_ref, self.t[idx],
                                 self.config.step_s, self.degree)
        centroid = pos - self.config.blob_offset_m * _unit(vel)
        err = self.xyz[idx][None] - centroid
        return np.einsum("nij,bnj->bni", self.W[idx], err).reshape(len(params), -1)

    def solve(self, x0: np.ndarray, idx: np.ndarray, loss: str):
        def fun(x):
            return self.residuals_batch(x[None], idx)[0]

        def jac(x):
            step = 1e-6 * np.maximum(1.0, np.abs(x))
            batch = np.vstack([x, x + np.diag(step)])
            r = self.residuals_batch(batch, idx)
            return ((r[1:] - r[0]) / step[:, None]).T

        lo, hi = self.bounds()
        x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
        return least_squares(fun, x0, jac=jac, bounds=(lo, hi), loss=loss,
                             f_scale=self.config.loss_scale_sigma, x_scale="jac",
                             method="trf", max_nfev=200, ftol=1e-6, xtol=1e-7)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        n = 7 if self.model == "drag" else 3 * (self.degree + 1)
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        if self.model == "drag":
            lo[6], hi[6] = self.config.vt_bounds_mps
        return lo, hi


def _initial_guess(model: str, t: np.ndarray, xyz: np.ndarray, t_ref: float,
                   config: FitConfig, degree: int) -> np.ndarray:
    """Drag: position and velocity from a quadratic through the first points (finite
    differences, smoothed), cork ahead by the blob offset, Vt = config.vt_init_mps.
    Poly: per-axis polynomial through all points."""
    if model == "poly":
        coef = [np.polyfit(t - t_ref, xyz[:, a], degree)[::-1] for a in range(3)]
        return np.concatenate(coef)
    n = min(len(t), 10)
    dt = t[:n] - t_ref
    coef = [np.polyfit(dt, xyz[:n, a], 2 if n >= 5 else 1) for a in range(3)]
    p0 = np.array([np.polyval(c, 0.0) for c in coef])
    v0 = np.array([np.polyval(np.polyder(c), 0.0) for c in coef])
    p0 = p0 + config.blob_offset_m * _unit(v0)
    return np.concatenate([p0, v0, [config.vt_init_mps]])


def _still_points(t: np.ndarray, xyz: np.ndarray, config: FitConfig) -> np.ndarray:
    """(N,) bool: provisionally the shuttle at rest on the floor, and everything after the
    first such point: low and slow (speed from the displacement over up to 4 frames, to be
    robust to noise), or the start of a run of ``still_run_points`` low points (a flight
    spends only a frame or two that low; with noisy depth the speed test fails), or the
    lowest point of a bounce (:func:`_bounces`). The fit takes back the points before its
    own floor contact."""
    n = len(t)
    still = np.zeros(n, bool)
    low = xyz[:, 2] < config.still_height_m
    run = config.still_run_points
    for i in np.flatnonzero(low):
        j = min(i + 4, n - 1)
        if j == i:
            break
        speed = np.linalg.norm(xyz[j] - xyz[i]) / max(t[j] - t[i], 1e-9)
        if (speed < config.still_speed_mps or (i + run <= n and low[i:i + run].all())
                or _bounces(xyz[:, 2], i, config)):
            still[i:] = True
            break
    return still


def _bounces(z_m: np.ndarray, i: int, config: FitConfig) -> bool:
    """Point i is the lowest of a bounce: none of the next ``bounce_points`` heights is
    lower, and they rise at least ``bounce_rise_m`` above it."""
    after = z_m[i + 1:i + 1 + config.bounce_points]
    return bool(len(after) == config.bounce_points and after.min() >= z_m[i]
                and after.max() - z_m[i] >= config.bounce_rise_m)


def _mahalanobis(problem: _Problem, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    r = problem.residuals_batch(x[None], idx)[0].reshape(-1, 3)
    return np.linalg.norm(r, axis=1)


def fit_flight(time_s: np.ndarray, xyz_m: np.ndarray, cov_m2: np.ndarray | None = None,
               config: FitConfig = FitConfig()) -> FlightFit:
    """Fit one shot's flight to its measured blob centroids.

    time_s : (N,) seconds.   xyz_m : (N, 3) measured centroids, court frame, m (NaN rows
    are ignored).   cov_m2 : (N, 3, 3) their covariances, m^2 (None: isotropic
    ``config.default_sigma_m``). Points still on the floor, outliers and points after the
    fitted contact are excluded (``inliers``/``after_contact``). Tries the drag model, then
    the polynomial. Never raises on bad data: returns ``ok=False`` with a reason.
    """
    t = np.asarray(time_s, dtype=float).ravel()
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    n = len(t)
    if xyz.shape[0] != n:
        raise ValueError(f"time_s has {n} rows but xyz_m {xyz.shape[0]}")
    finite = np.isfinite(t) & np.all(np.isfinite(xyz), axis=1)
    order = np.argsort(np.where(finite, t, np.inf), kind="stable")
    W = whitening(None if cov_m2 is None else np.asarray(cov_m2)[order], n, config)
    ts, ps, ok_rows = t[order], xyz[order], finite[order]
    still = np.zeros(n, bool)
    still[ok_rows] = _still_points(ts[ok_rows], ps[ok_rows], config)
    first = ok_rows & ~still  # the first pass never sees points that may lie on the floor
    n_use = int(first.sum())
    if n_use < config.min_points_poly:
        return _failure(f"too few points ({n_use} < {config.min_points_poly})", n)
    models = ["drag", "tail", "poly"] if n_use >= config.min_points_drag else ["poly"]
    reasons = []
    for model in models:
        use, candidates = first, ok_rows
        if model == "tail":  # the drag model on the flight's last tail_s
            use = first & (ts >= ts[first].max() - config.tail_s)
            if use.sum() < config.min_points_drag or use.sum() == first.sum():
                continue
            candidates = ok_rows & (ts >= ts[use].min())
        elif model == "poly":  # a polynomial would bend to follow provisionally still points
            candidates = first
        # the physics may take provisionally still points back where they fit before
        # its floor contact
        fit = _fit_model("poly" if model == "poly" else "drag", ts, ps, W, use, candidates,
                         still, config)
        if fit.ok:
            if model == "tail":
                fit = replace(fit, reason=f"drag on the last {config.tail_s:g} s only, after "
                                          f"{'; '.join(reasons)}")
            elif reasons:
                fit = _replace_reason(fit, "; ".join(reasons))
            return _reorder(fit, order)
        reasons.append(f"{model}: {fit.reason}")
    return _failure("; ".join(reasons), n)


def _failure(reason: str, n: int) -> FlightFit:
    return FlightFit(ok=False, reason=reason, model="none", inliers=np.zeros(n, bool),
                     after_contact=np.zeros(n, bool), n_points=n)


def _replace_reason(fit: FlightFit, reason: str) -> FlightFit:
    return replace(fit, reason=f"fallback after {reason}")


def _reorder(fit: FlightFit, order: np.ndarray) -> FlightFit:
    inl, after = np.zeros_like(fit.inliers), np.zeros_like(fit.after_contact)
    inl[order], after[order] = fit.inliers, fit.after_contact
    return replace(fit, inliers=inl, after_contact=after)


def _fit_model(model: str, t: np.ndarray, xyz: np.ndarray, W: np.ndarray, first: np.ndarray,
               candidates: np.ndarray, still: np.ndarray, config: FitConfig) -> FlightFit:
    """Robust pass on ``first``, then reject/cut and refit (quadratic loss) over
    ``candidates`` until the inlier set is stable."""
    n_use = int(first.sum())
    degree = int(min(config.poly_degree, max(1, n_use // 2 - 1)))
    t_ref = float(t[first][0])
    problem = _Problem(model, t, xyz, W, t_ref, config, degree)
    cand_idx = np.flatnonzero(candidates)
    x = _initial_guess(model, t[first], xyz[first], t_ref, config, degree)
    try:
        x = problem.solve(x, np.flatnonzero(first), config.loss).x
        inl, after_fit, res = first.copy(), np.zeros(len(t), bool), None
        for _ in range(config.max_refits):
            d = np.full(len(t), np.inf)
            d[cand_idx] = _mahalanobis(problem, x, cand_idx)
            after_fit = _after_contact(model, x, t, t_ref, config, degree) & candidates
            new_inl = candidates & (d < config.reject_sigma) & ~after_fit
            if res is not None and np.array_equal(new_inl, inl):
                break
            inl = new_inl
            if inl.sum() < config.min_points_poly:
                return _failure(f"only {int(inl.sum())} inliers", len(t))
            res = problem.solve(x, np.flatnonzero(inl), "linear")
            x = res.x
    except (np.linalg.LinAlgError, ValueError) as e:
        return _failure(f"solver failed: {e}", len(t))
    return _finish(problem, res, x, inl, after_fit | still, n_use, config)


def _after_contact(model: str, x: np.ndarray, t: np.ndarray, t_ref: float,
                   config: FitConfig, degree: int) -> np.ndarray:
    """(N,) bool: points later than the fitted flight's first floor contact."""
    if not config.cut_after_contact:
        return np.zeros(len(t), bool)
    t_hi = float(np.nanmax(t)) + 0.05
    tc = _contact_times(model, x[None], t_ref, t_ref, t_hi, config.step_s, degree,
                        config.floor_z_m)[0][0]
    return np.isfinite(t) & (t > tc) if np.isfinite(tc) else np.zeros(len(t), bool)


def _finish(problem: _Problem, res, x: np.ndarray, inl: np.ndarray, after: np.ndarray,
            n_use: int, config: FitConfig) -> FlightFit:
    idx = np.flatnonzero(inl)
    r = res.fun.reshape(-1, 3)
    dof = max(r.size - len(x), 1)
    chi2 = float(np.sum(r**2))
    J = res.jac
    cov = np.linalg.pinv(J.T @ J) * max(1.0, chi2 / dof)
    err = problem.xyz[idx] - _centroid(problem, x, idx)
    rms_m = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    rms_sigma = float(np.sqrt(chi2 / r.size))
    common = dict(model=problem.model, params=x, param_cov=cov, inliers=inl,
                  after_contact=after & ~inl, rms_m=rms_m, rms_sigma=rms_sigma,
                  vt_mps=float(x[6]) if problem.model == "drag" else float("nan"),
                  t_ref_s=problem.t_ref, t_first_s=float(problem.t[idx].min()),
                  t_last_s=float(problem.t[idx].max()), n_points=len(inl),
                  blob_offset_m=config.blob_offset_m, step_s=config.step_s,
                  poly_degree=problem.degree)
    reason = ""
    if not res.success:
        reason = f"did not converge: {res.message}"
    elif len(idx) < config.min_inlier_fraction * n_use:
        reason = f"only {len(idx)} of {n_use} points fit"
    elif problem.model == "drag" and rms_sigma > config.max_rms_sigma:
        reason = f"residuals {rms_sigma:.1f} sigma, not a free flight"
    return FlightFit(ok=not reason, reason=reason, **common)


def _centroid(problem: _Problem, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    pos, vel = _model_states(problem.model, x[None], problem.t_ref, problem.t[idx],
                             problem.config.step_s, problem.degree)
    return (pos - problem.config.blob_offset_m * _unit(vel))[0]


# --- contact -------------------------------------------------------------------------


def _contact_times(model: str, params: np.ndarray, t_ref: float, t_from: float, t_to: float,
                   step_s: float, degree: int, floor_z_m: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First downward crossing of z = floor_z_m after t_from, for a batch (B, P).

    Returns times (B,) (NaN where none before t_to), positions (B, 3), velocities (B, 3).
    """
    if model == "drag":
        t0 = min(t_from, t_ref)
        n_bwd = max(0, int(np.ceil((t_ref - t0) / step_s - 1e-9)))
        fwd_p, fwd_v = _rk4_run(params[:, :3], params[:, 3:6], params[:, 6:7], step_s,
                                max(1, int(np.ceil((t_to - t_ref) / step_s))),
                                stop_z=floor_z_m)
        times = t_ref + step_s * np.arange(fwd_p.shape[1])
        pos, vel = fwd_p, fwd_v
        if n_bwd:
            grid = _drag_grid(params, t_ref, t0, t_ref + step_s, step_s)
            pos = np.concatenate([grid[1][:, :n_bwd], pos], axis=1)
            vel = np.concatenate([grid[2][:, :n_bwd], vel], axis=1)
            times = np.concatenate([grid[0][:n_bwd], times])
    else:
        times = np.arange(t_from, t_to + step_s, step_s)
        pos, vel = _poly_states(params, t_ref, times, degree)
    return _first_crossing(times, pos, vel, t_from, floor_z_m)


def _first_crossing(times: np.ndarray, pos: np.ndarray, vel: np.ndarray, t_from: float,
                    z0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    B = pos.shape[0]
    z = pos[:, :, 2]
    cross = (z[:, :-1] > z0) & (z[:, 1:] <= z0) & (times[None, 1:] > t_from)
    has = cross.any(axis=1)
    k = np.argmax(cross, axis=1)
    tc = np.full(B, np.nan)
    pc, vc = np.full((B, 3), np.nan), np.full((B, 3), np.nan)
    for b in np.flatnonzero(has):
        i = k[b]
        tc[b] = _bisect_crossing(times[i], times[i + 1], pos[b, i:i + 2], vel[b, i:i + 2], z0)
        pc[b], vc[b] = _hermite_at(times[i], times[i + 1], pos[b, i:i + 2], vel[b, i:i + 2],
                                   tc[b])
    return tc, pc, vc


# The crossing's bisection evaluates the cubic of one grid interval 41 times: compiled
# scalar loops, with the arithmetic of :func:`_hermite` on that interval term by term.


@numba.njit(cache=True)
def _hermite_weights(t0, t1, t):
    """The Hermite basis at time t of the interval [t0, t1] (s) as :func:`_hermite` forms
    it: (position weights of p0, m0, p1, m1; velocity weights of the same, per h; h)."""
    h = t1 - t0
    s = (t - t0) / h
    s2, s3 = s * s, s * s * s
    wp = (2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2)
    wv = (6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s)
    return wp, wv, h


@numba.njit(cache=True)
def _bisect_crossing(t0, t1, pos, vel, z0):
    """Time (s) in the grid interval [t0, t1] where the Hermite cubic through the nodes'
    positions pos (2, 3) m and velocities vel (2, 3) m/s comes down to z = z0 (40
    bisections of the interval, from a node above z0 to one at or below it)."""
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        wp, _, h = _hermite_weights(t0, t1, t0 + mid * (t1 - t0))
        z = (wp[0] * pos[0, 2] + wp[1] * (vel[0, 2] * h) + wp[2] * pos[1, 2]
             + wp[3] * (vel[1, 2] * h))
        if z > z0:
            lo = mid
        else:
            hi = mid
    return t0 + 0.5 * (lo + hi) * (t1 - t0)


@numba.njit(cache=True)
def _hermite_at(t0, t1, pos, vel, t):
    """(3,) position (m) and (3,) velocity (m/s) at time t of the Hermite cubic through the
    interval's nodes (pos, vel (2, 3)), as :func:`_hermite` gives them."""
    wp, wv, h = _hermite_weights(t0, t1, t)
    p, v = np.empty(3), np.empty(3)
    for a in range(3):
        m0, m1 = vel[0, a] * h, vel[1, a] * h
        p[a] = wp[0] * pos[0, a] + wp[1] * m0 + wp[2] * pos[1, a] + wp[3] * m1
        v[a] = (wv[0] * pos[0, a] + wv[1] * m0 + wv[2] * pos[1, a] + wv[3] * m1) / h
    return p, v


def contact(fit: FlightFit, fps: float, frame0: float = 0.0, horizon_s: float = 3.0,
            floor_z_m: float = CORK_RADIUS_M) -> Contact:
    """First instant after the fit's first inlier at which the cork's lowest point reaches
    the floor (cork centre at ``floor_z_m`` = the cork radius), with its covariance.

    fps : frames per second of the left stream.   frame0 : the frame at time 0 of the
    fit's clock (frame = frame0 + t_s * fps).   horizon_s : how far past the last inlier
    to search. ``cov_xy_m2`` = J C J^T, J the numerical (central-difference, steps of
    0.1 sigma per parameter) Jacobian of parameters -> contact (x, y), C ``fit.param_cov``.
    """
    if not fit.ok:
        return Contact(ok=False, reason=f"no flight: {fit.reason}")
    t_to = fit.t_last_s + horizon_s
    sig = np.sqrt(np.clip(np.diag(fit.param_cov), 0.0, None))
    step = np.maximum(0.1 * sig, 1e-7 * np.maximum(1.0, np.abs(fit.params)))
    if fit.model == "drag":  # keep perturbed terminal speeds positive
        step[6] = min(step[6], 0.5 * fit.params[6])
    batch = np.vstack([fit.params, fit.params + np.diag(step), fit.params - np.diag(step)])
    tc, pc, vc = _contact_times(fit.model, batch, fit.t_ref_s, fit.t_first_s, t_to,
                                fit.step_s, fit.poly_degree, floor_z_m)
    if not np.isfinite(tc[0]):
        return Contact(ok=False, reason=f"the fitted flight does not reach the floor within "
                                        f"{horizon_s:.1f} s of its last point")
    P = len(fit.params)
    plus, minus = pc[1:P + 1, :2], pc[P + 1:, :2]
    if not (np.all(np.isfinite(plus)) and np.all(np.isfinite(minus))):
        J = np.full((2, P), np.nan)
        cov = np.full((2, 2), np.nan)
    else:
        J = ((plus - minus) / (2 * step[:, None])).T  # (2, P)
        cov = J @ fit.param_cov @ J.T
    last_z = float(fit.position(np.array([fit.t_last_s]))[0, 2])
    return Contact(ok=True, reason="", t_s=float(tc[0]), frame=frame0 + float(tc[0]) * fps,
                   xy_m=pc[0, :2].copy(), cov_xy_m2=0.5 * (cov + cov.T), vel_mps=vc[0].copy(),
                   extrapolated_s=float(tc[0]) - fit.t_last_s, last_z_m=last_z, jac_xy=J)


def fit_response(fit: FlightFit, time_s: np.ndarray, xyz_m: np.ndarray,
                 cov_m2: np.ndarray | None, delta_m: np.ndarray,
                 config: FitConfig = FitConfig()) -> np.ndarray:
    """(K, P) first-order change of ``fit.params`` when the measured points move by
    ``delta_m`` (K, N, 3) m: K displacement fields, e.g. the same flight seen through K
    plausible calibrations. One Gauss-Newton step from the fitted parameters on the fit's
    inliers with its whitening W: ``d_theta = (J^T J)^-1 J^T W delta``, J the whitened
    Jacobian of the predicted centroids (forward differences), i.e. the linearised
    least-squares estimator applied to the displacement (Hartley-Zisserman 5.2).

    time_s, xyz_m, cov_m2 : (N,), (N, 3), (N, 3, 3) as given to :func:`fit_flight`.
    """
    t = np.asarray(time_s, dtype=float).ravel()
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    delta = np.asarray(delta_m, dtype=float).reshape(-1, len(t), 3)
    idx = np.flatnonzero(fit.inliers)
    if not fit.ok or len(idx) == 0:
        return np.full((len(delta), len(fit.params)), np.nan)
    W = whitening(None if cov_m2 is None else np.asarray(cov_m2), len(t), config)
    cfg = replace(config, blob_offset_m=fit.blob_offset_m, step_s=fit.step_s)
    problem = _Problem(fit.model, t, xyz, W, fit.t_ref_s, cfg, fit.poly_degree)
    x = fit.params
    step = 1e-6 * np.maximum(1.0, np.abs(x))
    r = problem.residuals_batch(np.vstack([x, x + np.diag(step)]), idx)
    J = -((r[1:] - r[0]) / step[:, None]).T  # d(W centroid)/d(params), (3n, P)
    wd = np.einsum("nij,knj->kni", W[idx], delta[:, idx]).reshape(len(delta), -1)
    return np.linalg.lstsq(J, wd.T, rcond=None)[0].T


def apex_z_m(fit: FlightFit, t_from_s: float, t_to_s: float) -> float:
    """Highest cork-centre height of the fitted flight between two times (m)."""
    if not fit.ok or not t_to_s > t_from_s:
        return float("nan")
    t = np.linspace(t_from_s, t_to_s, max(3, int((t_to_s - t_from_s) / 0.005)))
    return float(fit.position(t)[:, 2].max())
