"""3D shuttle tracking: an extended Kalman filter with quadratic drag, gating, shots and rallies.

The state is the blob centroid's position and velocity (court frame, metres, m/s); the motion
model is the drag flight of :func:`hawkeye.flight.acceleration` integrated by RK4 between frames
(constant acceleration is wrong for a shuttle: at 60 m/s drag decelerates it at ~800 m/s^2).
The filter is filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter` with the state
transition and its Jacobian computed from the RK4 propagation (central differences).

Per frame (online, :class:`ShuttleTracker`): predict every live track (up to ``max_tracks``:
the shuttle, but also a player's hand or head that happens to triangulate); give each track
the candidate with the smallest Mahalanobis distance inside the chi-square gate (greedy, one
candidate per track); tracks without one coast. Tracks start from ``init_frames`` points in
consecutive frames that obey the drag model (second and third differences gated against
their own covariance, then a least-squares drag flight through them), coast through gaps of up
to ``max_coast_s`` (a player in the way) and end when lost, when leaving the play volume, or
when the shuttle lies still. Which tracks were the shuttle is decided when they have ended
(fast enough, long enough, their first ``flight_check_s`` on one drag flight), so the online
``FrameState`` is provisional.

A hit is an abrupt velocity change: the filter loses the shuttle and a new track starts close by
in space and time. When a rally has closed (its shuttle lies still, and no track around that
moment ties it to what follows) and at the end (:func:`segment_tracks`), consecutive tracks are
joined into rallies (split where the shuttle lay still or was gone longer than
``rally_gap_s``), the boundary between two flights is re-placed by fitting a drag flight to
each side, and the hit time is where the two fitted curves meet (closest approach), to a
fraction of a frame. A closed rally's rows and points are then released, so memory stays flat
in the length of the match.

What is tracked is the blob centroid, which lies a few centimetres behind the cork along the
flight; converting it to the cork centre is the caller's job
(:func:`hawkeye.flight.blob_offset_m`).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field, replace

import numba
import numpy as np
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter
from scipy.optimize import brentq
from scipy.stats import chi2

from hawkeye import flight
from hawkeye.linalg3 import solve3_inplace
from hawkeye.records import Points3D, Rays, Shots, Track
from hawkeye.stereo import in_play_volume

CHI2_3DOF_999 = 16.27  # 99.9 % quantile of chi-square with 3 degrees of freedom
CHI2_2DOF_999 = 13.82  # ... with 2 (a single camera's sighting: across its ray only)
# A chain extension is tried (solved) unless |y|^2 > margin * gate * trace(S), a bound by
# which its Mahalanobis distance is beyond the gate with room to spare for rounding.
_GATE_BOUND_MARGIN = 1.0 + 1e-6
_SETTLE_ITERATIONS = 20  # fit steps when a track's first, rough, state starts the fit
_LOST_PREVIEW_S = 0.5  # a track lost at the floor is called provisionally this much later
_LOST_FALL_MPS = 1.0  # ... when it was falling at least this fast (a landing, not a roll)
_REST_AFTER_S = 1.0  # a flight's rest (the still track where it came to rest) starts within this
_DIVERGED_SIGMA_M = 10.0  # a track whose position is less sure than this has lost the shuttle


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (units in the names).

    terminal_speed_mps : drag model of the flight (``flight.acceleration``).
    accel_sigma_mps2 : unmodelled acceleration, white noise, 1 sigma per axis.
    drag_sigma_fraction : relative uncertainty of the drag acceleration (shuttle to shuttle,
        tumbling after a hit); adds ``fraction * |drag|`` to the acceleration sigma.
    meas_inflation : R = inflation * cov_m2 + meas_floor_m^2 I (the triangulated covariance
        ignores blob-shape jitter and calibration error).
    gate_chi2 : Mahalanobis gate for a measurement (3 dof).
    init_frames : points, in consecutive frames but for gaps of up to init_gap_frames,
        that start a track.
    init_max_speed_mps : fastest shuttle considered when pairing the first two points.
    max_coast_s : longest gap the filter bridges without a measurement.
    max_tracks : live tracks at once (the shuttle, players' hands and heads, rackets ...);
        which of them are shuttle flights is decided when they end.
    still_speed_mps, still_height_m, still_s : the shuttle is "still" (on the floor) when slower
        than still_speed_mps below still_height_m for still_s; the track then ends.
    still_zone_m, still_zone_expiry_s : while a still shuttle stays there (seen within the
        last still_zone_expiry_s), candidates within still_zone_m of it start no new track.
    min_flight_speed_mps : a track never faster than this (a shuttle carried in a hand, a
        foot) is not a flight and is dropped unless it is the landing of a flight.
    skim_height_m, max_skim_s : a track whose points all lie below skim_height_m for longer
        than max_skim_s is not a flight (a foot, a shuttle pushed along the floor): a
        shuttle falls through the last 15 cm in ~0.06 s even on a flat drive.
    flight_check_s : a track's first points over this long must fit one drag flight.
    min_image_motion_px : a flight's triangulated points move at least this far (raw
        pixels, the diagonal of their bounding box) in one camera's image: a track that
        stays put in both images is a fixed thing (the net tape, a logo) whose depth wanders
        along the line of sight, metres on a short baseline, and so seems to fly.
    min_image_motion_each_px : and at least this far in each camera's image: a track that
        stays put in one image only is a fixed thing there (the last rally's shuttle lying
        on the floor) paired with something moving in the other image along its epipolar
        line, so it runs along the first camera's ray; a flight stays within a few pixels
        of one camera's ray for its whole track only if it flies straight at that camera.
    min_flight_s, slow_flight_speed_mps, min_slow_flight_s : a track that no other flight
        adjoins (within max_coast_s) needs measured points over at least min_flight_s
        (min_slow_flight_s if never faster than slow_flight_speed_mps), and must not lie on
        a straight line travelled at slow_flight_speed_mps or less, to count as a flight;
        adjoining also means the shuttle could have got from one track's end to the other's
        start: within both speeds times the gap plus meet_slack_m.
    body_height_span_m : ... unless its points' heights span more than this (10th to 90th
        percentile): no hand, racket or head moves straight up or down that far, but a
        shuttle falling at terminal speed (6-7 m/s) is a straight line too, which the
        5 m/s bound fits when the depth is uncertain (a 360p binocular rig, depth sigma
        1 m: a clear's last 5.8 m down to the floor was dropped as slow motion).
    rally_gap_s : tracks further apart in time than this belong to different rallies.
    (a new track whose first init_frames points the previous track's filter accepts within
        gate_chi2 continues the same shot: the track was lost, not hit.)
    mono_min_points, mono_max_s, mono_max_gap_frames, mono_gate_chi2, mono_along_sigma_m :
        a track with at least mono_min_points triangulated points that is lost (no point
        for max_coast_s, no new track started near it, none within mono_max_s away from
        its path: a hit) is carried on with one camera's
        sightings (rays, :class:`~hawkeye.records.Rays`) for up to mono_max_s after its last
        triangulated point, bridging at most mono_max_gap_frames without one: in each frame
        the ray's point nearest the filter's prediction, inside mono_gate_chi2 (2 dof:
        across the ray), with mono_along_sigma_m along the ray (the depth is the filter's).
        Near the floor one camera's view is often blocked by a player, or the shuttle's blob
        merges with one. Sightings carry a flight on; they never decide that a track is a
        flight, and a hit's new flight takes the frames from its start (``_resplit``).
    backward_points : a new track takes up to this many earlier free points that its
        flight, run backwards, predicts.
    landed_min_points, hit_reach_m : a flight lost within max_coast_s of the floor, with at
        least landed_min_points triangulated points, whose path meets the next flight's
        only after reaching the floor, or never comes within hit_reach_m of it (a player's
        hand or foot tracked while the shuttle falls unseen), ends its rally (the landing
        unseen; :func:`_landed_before`). On the landing bench's rendered matches (with a
        looser stereo size test, not kept) the flights taken as the hit of one lost near
        the floor came within 0.2-0.93 m of it, one binocular within 2.0 m (depth errors of
        decimetres), and a player's track that had taken a landing was 3.5 m away: 2 m is
        a first choice, not a measured optimum.
    landed_overlap_z_m : ... unless the next flight, first seen within max_coast_s of that
        flight's last point and followed at least as long, was higher than this then (its
        fit run back to that frame): one shuttle cannot be on its way to the floor and
        metres up at once, and the one followed less is taken for not the shuttle (a
        player's head followed while a lift was out of view above; 360p binocular rig).
    hit_window_frames : measured points on each side of a hit that fit the two flights
        (those within this many frames plus max_coast_s of the break: a flight often coasts
        unseen, behind the hitter, just before a low hit).
    hit_search_frames : how far the split between the flights may move from the track break.
    substep_s : RK4 step of the motion model.
    """

    terminal_speed_mps: float = flight.TERMINAL_SPEED_MPS
    accel_sigma_mps2: float = 4.0
    drag_sigma_fraction: float = 0.15
    meas_inflation: float = 1.5
    meas_floor_m: float = 0.004
    gate_chi2: float = CHI2_3DOF_999
    init_frames: int = 4
    init_gap_frames: int = 1
    init_max_speed_mps: float = 120.0
    max_coast_s: float = 0.25
    max_tracks: int = 8
    still_speed_mps: float = 0.6
    still_height_m: float = 0.25
    still_s: float = 0.3
    still_zone_m: float = 0.25
    still_zone_expiry_s: float = 0.5
    min_flight_speed_mps: float = 3.0
    skim_height_m: float = 0.15
    max_skim_s: float = 0.08
    flight_check_s: float = 0.25
    min_image_motion_px: float = 10.0
    min_image_motion_each_px: float = 3.0
    min_flight_s: float = 0.06
    meet_slack_m: float = 0.3
    slow_flight_speed_mps: float = 5.0
    body_height_span_m: float = 2.5
    min_slow_flight_s: float = 0.15
    rally_gap_s: float = 4.0
    mono_min_points: int = 10
    mono_max_s: float = 0.25
    mono_max_gap_frames: int = 3
    mono_gate_chi2: float = CHI2_2DOF_999
    mono_along_sigma_m: float = 10.0
    backward_points: int = 3
    landed_min_points: int = 10
    hit_reach_m: float = 2.0
    landed_overlap_z_m: float = 2.0
    hit_window_frames: int = 10
    hit_search_frames: int = 2
    substep_s: float = 0.01


@dataclass(frozen=True)
class TrackingResult:
    """The tracked shuttle: ``track`` (one row per tracked frame) and ``shots``."""

    track: Track
    shots: Shots


@dataclass(frozen=True)
class FrameState:
    """What the online tracker knows after one frame (blob centroid, court frame)."""

    frame: int
    xyz_m: np.ndarray
    vel_mps: np.ndarray
    measured: bool
    track_id: int


# --- motion model ----------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _model(cfg: TrackerConfig) -> np.ndarray:
    """The motion model's constants for the compiled kernels: [drag k = g / Vt^2 (1/m), g
    (m/s^2), still height (m), still speed (m/s), RK4 step (s)] (cached per config, read-only)."""
    model = np.array([flight.G_MPS2 / cfg.terminal_speed_mps**2, flight.G_MPS2,
                      cfg.still_height_m, cfg.still_speed_mps, cfg.substep_s])
    model.setflags(write=False)
    return model


def propagate(states: np.ndarray, dt_s: float, cfg: TrackerConfig) -> np.ndarray:
    """(M, 6) states [x, y, z, vx, vy, vz] -> states dt_s later (negative runs backwards).

    RK4 on the drag flight with steps no longer than ``cfg.substep_s`` (runaway backwards
    flights give inf or NaN).
    """
    s = np.array(states, dtype=float, copy=True).reshape(-1, 6)
    if dt_s == 0:
        return s
    _propagate_rows(s, float(dt_s), _model(cfg))
    return s


# The motion model runs thousands of times a frame on a handful of states (gating, chain
# fits, Gauss-Newton Jacobians): compiled loops instead of numpy calls on tiny arrays. The
# arithmetic is the drag flight of flight.acceleration, in the same order as numpy would
# do it element-wise.


@numba.njit(cache=True)
def _gravity_and_drag(vx, vy, vz, model):
    """flight.acceleration of one velocity (m/s): gravity plus quadratic drag, m/s^2
    (model: see :func:`_model`; no still rule, unlike _accel_one)."""
    k = model[0] * np.sqrt(vx * vx + vy * vy + vz * vz)
    return 0.0 - k * vx, 0.0 - k * vy, -model[1] - k * vz


@numba.njit(cache=True)
def _accel_one(z, vx, vy, vz, model):
    """:func:`_gravity_and_drag`, or none for a shuttle at rest (low and slow: the still
    rule)."""
    if z < model[2] and np.sqrt(vx * vx + vy * vy + vz * vz) < model[3]:
        return 0.0, 0.0, 0.0
    return _gravity_and_drag(vx, vy, vz, model)


@numba.njit(cache=True)
def _rk4_row(s, i, h, n, model):
    """Advance row i of (M, 6) s in place: n RK4 steps of h seconds."""
    x, y, z, vx, vy, vz = s[i, 0], s[i, 1], s[i, 2], s[i, 3], s[i, 4], s[i, 5]
    for _ in range(n):
        a1x, a1y, a1z = _accel_one(z, vx, vy, vz, model)
        v2x, v2y, v2z = vx + 0.5 * h * a1x, vy + 0.5 * h * a1y, vz + 0.5 * h * a1z
        a2x, a2y, a2z = _accel_one(z + 0.5 * h * vz, v2x, v2y, v2z, model)
        v3x, v3y, v3z = vx + 0.5 * h * a2x, vy + 0.5 * h * a2y, vz + 0.5 * h * a2z
        a3x, a3y, a3z = _accel_one(z + 0.5 * h * v2z, v3x, v3y, v3z, model)
        v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
        a4x, a4y, a4z = _accel_one(z + h * v3z, v4x, v4y, v4z, model)
        x = x + h * (vx + 2 * v2x + 2 * v3x + v4x) / 6.0
        y = y + h * (vy + 2 * v2y + 2 * v3y + v4y) / 6.0
        z = z + h * (vz + 2 * v2z + 2 * v3z + v4z) / 6.0
        vx = vx + h * (a1x + 2 * a2x + 2 * a3x + a4x) / 6.0
        vy = vy + h * (a1y + 2 * a2y + 2 * a3y + a4y) / 6.0
        vz = vz + h * (a1z + 2 * a2z + 2 * a3z + a4z) / 6.0
    s[i, 0], s[i, 1], s[i, 2], s[i, 3], s[i, 4], s[i, 5] = x, y, z, vx, vy, vz


@numba.njit(cache=True)
def _propagate_rows(s, dt_s, model):
    """(M, 6) states advanced dt_s in place, in steps of at most model[4] seconds."""
    n = max(1, int(np.ceil(abs(dt_s) / model[4])))
    h = dt_s / n
    for i in range(s.shape[0]):
        _rk4_row(s, i, h, n, model)


@numba.njit(cache=True)
def _curve_kernel(states, t0, t, fps, model, out):
    """out (M, K, 6): the flights through states (M, 6) at frame t0, at frames t (K,)."""
    for sign in (1.0, -1.0):
        order = np.argsort((t - t0) * sign, kind="mergesort")
        s = states.copy()
        now = t0
        for k in order:
            if (t[k] - t0) * sign < 0:
                continue
            dt_s = (t[k] - now) / fps
            if dt_s != 0:
                _propagate_rows(s, dt_s, model)
            now = t[k]
            out[:, k] = s


def _diverged(kf: ExtendedKalmanFilter) -> bool:
    """The filter's state or covariance is not finite, or its position is uncertain by more
    than _DIVERGED_SIGMA_M: a wild start (a fast false pairing) whose drag Jacobian blew the
    covariance up (seen on a real rally: 10^9 m), which no measurement can gate."""
    return _diverged_kernel(kf.x, kf.P, _DIVERGED_SIGMA_M**2)


@numba.njit(cache=True)
def _diverged_kernel(x, P, max_variance_m2):
    """:func:`_diverged` of the state x (6, 1) and covariance P (6, 6) (compiled: it runs
    for every live track every frame)."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        return True
    return not P[0, 0] + P[1, 1] + P[2, 2] <= max_variance_m2


def _mahalanobis2(y: np.ndarray, S: np.ndarray) -> np.ndarray:
    """(...) squared Mahalanobis distances y^T S^-1 y of (..., 3) residuals y under (..., 3, 3)
    covariances S (one batched solve)."""
    return (y * np.linalg.solve(S, y[..., None])[..., 0]).sum(axis=-1)


@numba.njit(cache=True)
def _gate_d2(x, P, z, R):
    """(T, K) :func:`_mahalanobis2` of the points z (K, 3), m, of covariances R (K, 3, 3)
    from the tracks' predictions x (T, 3), m, of covariances P (T, 3, 3): y = z - x under
    S = P + R, compiled (every frame, a few tracks and points). The same solve (LAPACK's
    dgesv, as numpy's batched one calls it: :func:`hawkeye.linalg3.solve3_inplace`) and sum
    order, so the same distances to the bit; NaN where an input is not finite (numpy's
    solve gives NaN there)."""
    out = np.empty((x.shape[0], z.shape[0]))
    y, S, v = np.empty(3), np.empty((3, 3)), np.empty(3)
    for t in range(x.shape[0]):
        for k in range(z.shape[0]):
            for a in range(3):
                y[a] = z[k, a] - x[t, a]
                for b in range(3):
                    S[a, b] = P[t, a, b] + R[k, a, b]
            if not (np.all(np.isfinite(y)) and np.all(np.isfinite(S))):
                out[t, k] = np.nan
                continue
            v[:] = y
            solve3_inplace(S, v)
            out[t, k] = y[0] * v[0] + y[1] * v[1] + y[2] * v[2]
    return out


@numba.njit(cache=True)
def _pairs_d2(y, S):
    """(N,) y_n^T S_n^-1 y_n of residuals y (N, 3) under covariances S (N, 3, 3), as
    ``np.einsum("ni,ni->n", y, np.linalg.solve(S, y[..., None])[..., 0])`` gives them to the
    bit (:func:`hawkeye.linalg3.solve3_inplace`; einsum adds the three products as
    (0 + 2) + 1); NaN where an input is not finite."""
    out = np.empty(y.shape[0])
    a, v = np.empty((3, 3)), np.empty(3)
    for n in range(y.shape[0]):
        a[:] = S[n]
        v[:] = y[n]
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(v))):
            out[n] = np.nan
            continue
        solve3_inplace(a, v)
        out[n] = (y[n, 0] * v[0] + y[n, 2] * v[2]) + y[n, 1] * v[1]
    return out


def measurement_cov(cov_m2: np.ndarray, cfg: TrackerConfig) -> np.ndarray:
    """(..., 3, 3) covariance the filter gives a measured point: its triangulation
    covariance ``cov_m2`` (..., 3, 3), m^2, inflated, plus a floor."""
    return cfg.meas_inflation * cov_m2 + _floor_cov(cfg.meas_floor_m)


@functools.lru_cache(maxsize=16)
def _floor_cov(floor_m: float) -> np.ndarray:
    """(3, 3) floor_m^2 I, m^2 (cached, read-only: measurement_cov runs for every point)."""
    floor = floor_m**2 * np.eye(3)
    floor.setflags(write=False)
    return floor


def sighting_cov(dir_unit: np.ndarray, across_sigma_m: np.ndarray, along_sigma_m: float
                 ) -> np.ndarray:
    """(N, 3, 3) covariance, m^2, of the point a ray places at a given depth: across_sigma_m
    (N,) in the two directions across the ray (dir_unit (N, 3)), along_sigma_m along it."""
    d = np.asarray(dir_unit, float).reshape(-1, 3)
    dd = d[:, :, None] * d[:, None, :]
    across = np.asarray(across_sigma_m, float).reshape(-1, 1, 1) ** 2
    return across * (np.eye(3) - dd) + along_sigma_m**2 * dd


def _sighting_d2(p: np.ndarray, P: np.ndarray, rays: Rays, k: np.ndarray,
                 cfg: TrackerConfig) -> tuple[np.ndarray, ...]:
    """Rays k (M,) as sightings of a prediction p (3,), P (3, 3): each ray's point nearest
    p, z (M, 3), its covariance (long along the ray, mono_along_sigma_m) and measurement
    covariance R (M, 3, 3), and the squared Mahalanobis distance d2 (M,). Returns
    (d2, z, cov, R)."""
    d = rays.dir_unit[k]
    r = np.einsum("ij,ij->i", p - rays.origin_m[k], d)
    z = rays.origin_m[k] + r[:, None] * d
    cov = sighting_cov(d, rays.sigma_rad[k] * r, cfg.mono_along_sigma_m)
    R = measurement_cov(cov, cfg)
    return _mahalanobis2(z - p, P[None] + R), z, cov, R


@functools.lru_cache(maxsize=64)
def _model_with_terminal_speed(cfg: TrackerConfig, terminal_speed_mps: float) -> np.ndarray:
    """:func:`_model` of cfg with another terminal speed (m/s)."""
    return _model(replace(cfg, terminal_speed_mps=terminal_speed_mps))


# Perturbations of the numerical Jacobians: position (m) and velocity (m/s) components.
_JACOBIAN_EPS = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3])
_JACOBIAN_EPS.setflags(write=False)


@numba.njit(cache=True)
def _perturbed_states(x, eps, central):
    """The state x (6,) and its perturbations for numerical Jacobians: (7, 6) rows
    [x, x + eps_j e_j for j < 6], or with ``central`` (13, 6) rows [..., x - eps_j e_j]."""
    n = 13 if central else 7
    s = np.empty((n, 6))
    for r in range(n):
        for i in range(6):
            s[r, i] = x[i]
    for j in range(6):
        s[1 + j, j] = x[j] + eps[j]
        if central:
            s[7 + j, j] = x[j] + -eps[j]
    return s


@numba.njit(cache=True)
def _transition_kernel(x, dt_s, model, eps):
    """x (6,) state -> (6,) state dt_s later and the (6, 6) Jacobian d x(t+dt) / d x(t),
    by central differences with steps eps (6,): the state and its 12 perturbations are
    propagated together, as (13, 6) rows [x, x + eps_j e_j ..., x - eps_j e_j ...]."""
    s = _perturbed_states(x, eps, True)
    if dt_s != 0:
        _propagate_rows(s, dt_s, model)
    F = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            F[i, j] = (s[1 + j, i] - s[7 + j, i]) / (2 * eps[j])
    return s[0].copy(), F


def _transition(x: np.ndarray, dt_s: float, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Propagated (6,) state and (6, 6) Jacobian d x(t+dt) / d x(t) (central differences)."""
    return _transition_kernel(np.ascontiguousarray(x, float), float(dt_s), _model(cfg),
                              _JACOBIAN_EPS)


def _predicted(x: np.ndarray, P: np.ndarray, dt_s: float, cfg: TrackerConfig
               ) -> tuple[np.ndarray, np.ndarray]:
    """State (6,) and covariance (6, 6) of the flight from (x, P) dt_s later (or earlier:
    dt_s < 0), with the process noise of |dt_s|."""
    x_next, F = _transition(x, dt_s, cfg)
    return x_next, F @ P @ F.T + _process_noise(x, abs(dt_s), cfg)


@functools.lru_cache(maxsize=16)
def _unit_process_noise(dt_s: float) -> np.ndarray:
    """(6, 6) white-noise-acceleration Q of dt_s seconds for a unit sigma (1 m/s^2):
    [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]] (cached, read-only)."""
    q = np.zeros((6, 6))
    for i in range(3):
        q[i, i] = dt_s**4 / 4
        q[i, 3 + i] = q[3 + i, i] = dt_s**3 / 2
        q[3 + i, 3 + i] = dt_s**2
    q.setflags(write=False)
    return q


def _process_noise(x: np.ndarray, dt_s: float, cfg: TrackerConfig) -> np.ndarray:
    """(6, 6) discrete white-noise-acceleration Q for the (6,) state x, sigma (m/s^2)
    growing with the drag deceleration |flight.acceleration(v) - g|."""
    return _unit_process_noise(float(dt_s)) * _process_sigma2(x, cfg)


def _process_sigma2(x: np.ndarray, cfg: TrackerConfig) -> float:
    """sigma^2 (m^2/s^4) of :func:`_process_noise` for the (6,) state x. Python floats:
    its ``** 2`` is C's pow, which can differ from sigma * sigma in the last bit."""
    vx, vy, vz = x[3:6].tolist()
    k = flight.G_MPS2 / cfg.terminal_speed_mps**2 * math.sqrt(vx * vx + vy * vy + vz * vz)
    # the drag alone, as flight.acceleration(v) - GRAVITY (same rounding)
    dz = (-flight.G_MPS2 - k * vz) + flight.G_MPS2
    drag = math.sqrt(k * vx * (k * vx) + k * vy * (k * vy) + dz * dz)
    sigma = cfg.accel_sigma_mps2 + cfg.drag_sigma_fraction * drag
    return sigma**2


class _DragEKF(ExtendedKalmanFilter):
    """filterpy EKF whose state prediction is the RK4 drag propagation.

    The tracker runs thousands of predictions and updates a second, so :meth:`predict_dt`
    and :meth:`update_point` are filterpy's predict and update, the same operations in the
    same order (the same results to the bit), without its bookkeeping (priors, posteriors,
    likelihood caches, argument checks), which nothing here reads. The matrix products are
    compiled (:func:`_ekf_predict`, :func:`_ekf_update`: numba's np.dot calls the same
    OpenBLAS kernels as numpy's); the inverse of S stays scipy's.
    """

    def __init__(self, cfg: TrackerConfig) -> None:
        super().__init__(dim_x=6, dim_z=3)
        self.cfg = cfg
        self._model = _model(cfg)  # hashing the config for every prediction costs more

    def predict_dt(self, dt_s: float) -> None:
        """Predict dt_s seconds on: x, and P = F P F^T + Q (filterpy's predict; its F and
        Q are not kept, nothing reads them)."""
        x = np.ascontiguousarray(self.x[:, 0], float)
        self.x, self.P = _ekf_predict(x, self.P, float(dt_s), self._model, _JACOBIAN_EPS,
                                      _unit_process_noise(float(dt_s)),
                                      _process_sigma2(x, self.cfg))

    def update_point(self, z: np.ndarray, R: np.ndarray) -> None:
        """Update with a measured position z (3,), m, of covariance R (3, 3), m^2
        (filterpy's update with H = [I 0], Joseph form)."""
        R = np.ascontiguousarray(R, float)
        # scipy's inverse stays: it picks its method (Cholesky where S is symmetric positive
        # definite) and so its rounding by the matrix; the products around it are compiled
        S_inv = scipy.linalg.inv(_ekf_innovation_cov(self.P, R, _H))
        self.x, self.P = _ekf_update(self.x, self.P, np.ascontiguousarray(z, float), R,
                                     _H, self._I, S_inv)


_H = np.hstack([np.eye(3), np.zeros((3, 3))])


@numba.njit(cache=True)
def _ekf_predict(x, P, dt_s, model, eps, q_unit, sigma2):
    """The state (6, 1) and covariance F P F^T + Q (6, 6) dt_s seconds after x (6,), P
    (6, 6), as filterpy's predict forms them: F by :func:`_transition_kernel`, Q = q_unit
    (6, 6) (:func:`_unit_process_noise`) * sigma2 (:func:`_process_sigma2`)."""
    x_next, F = _transition_kernel(x, dt_s, model, eps)
    return x_next.reshape(6, 1), np.dot(np.dot(F, P), F.T) + q_unit * sigma2


@numba.njit(cache=True)
def _ekf_innovation_cov(P, R, H):
    """S = H P H^T + R (3, 3), as filterpy's update forms it."""
    return np.dot(H, np.dot(P, H.T)) + R


@numba.njit(cache=True)
def _ekf_update(x, P, z, R, H, eye6, S_inv):
    """filterpy's update with H (3, 6), Joseph form: the new state (6, 1) and covariance
    (6, 6) from x (6, 1), P (6, 6), the measurement z (3,) m, its covariance R (3, 3) and
    the inverse S_inv (3, 3) of :func:`_ekf_innovation_cov`."""
    K = np.dot(np.dot(P, H.T), S_inv)
    y = z - x[:3, 0]
    x_new = x + np.dot(K, y).reshape(6, 1)
    I_KH = eye6 - np.dot(K, H)
    return x_new, np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(np.dot(K, R), K.T)


# --- candidate chains (track initiation) -----------------------------------------------------

# Every frame each candidate chain (a few hundred) is scored against each free point (a few
# dozen): compiled loops instead of numpy calls on arrays of a few rows. The arithmetic is
# that of the numpy expressions they replaced, operation for operation in the same order
# (so the scores are the same to the bit); the Mahalanobis solves stay numpy's batched solve.


@numba.njit(cache=True)
def _second_difference(o, q, f_p, dt, accel_sigma, model, pred, S):
    """A two-point chain's prediction at frame f_p: the drag flight from its points o, q
    (packed (13,) rows, see ShuttleTracker._rows), written to pred (3,), m, and the
    covariance of the second difference without the new point's own, to S (3, 3), m^2."""
    dt1 = (q[0] - o[0]) * dt
    dt2 = (f_p - q[0]) * dt
    vx, vy, vz = (q[1] - o[1]) / dt1, (q[2] - o[2]) / dt1, (q[3] - o[3]) / dt1
    ax, ay, az = _gravity_and_drag(vx, vy, vz, model)
    dz = az - -model[1]  # the drag alone: acceleration - GRAVITY
    drag = np.sqrt(ax * ax + ay * ay + dz * dz)
    model_m = (accel_sigma + 0.5 * drag) * dt2 * (dt1 + dt2) / 2
    r = dt2 / dt1
    w_q, w_o, w_model = (1 + r) * (1 + r), r * r, model_m * model_m
    for a in range(3):
        for b in range(3):
            S[a, b] = (w_q * q[4 + 3 * a + b] + w_o * o[4 + 3 * a + b]
                       + w_model * (1.0 if a == b else 0.0))
    start = np.empty((1, 6))
    start[0, 0], start[0, 1], start[0, 2] = q[1], q[2], q[3]
    start[0, 3], start[0, 4], start[0, 5] = (vx + 0.5 * dt1 * ax, vy + 0.5 * dt1 * ay,
                                             vz + 0.5 * dt1 * az)
    _propagate_rows(start, dt2, model)
    pred[0], pred[1], pred[2] = start[0, 0], start[0, 1], start[0, 2]


@numba.njit(cache=True)
def _third_difference(x, f_p, dt, accel_sigma, model, pred, S):
    """A longer chain's prediction at frame f_p from its last three points x (3, 13) (packed
    rows): the quadratic through them extrapolated plus the drag flight's jerk, written to
    pred (3,), m, and its covariance without the new point's own, to S (3, 3), m^2."""
    t0, t1, t2 = x[0, 0] * dt, x[1, 0] * dt, x[2, 0] * dt
    tp = f_p * dt
    # Lagrange weights of the quadratic through the three points, at tp
    w0 = (tp - t1) / (t0 - t1) * ((tp - t2) / (t0 - t2))
    w1 = (tp - t0) / (t1 - t0) * ((tp - t2) / (t1 - t2))
    w2 = (tp - t0) / (t2 - t0) * ((tp - t1) / (t2 - t1))
    dt21 = t2 - t1
    vx, vy, vz = (x[2, 1] - x[1, 1]) / dt21, (x[2, 2] - x[1, 2]) / dt21, (x[2, 3] - x[1, 3]) / dt21
    h = 1e-3
    ax, ay, az = _gravity_and_drag(vx, vy, vz, model)
    bx, by, bz = _gravity_and_drag(vx + h * ax, vy + h * ay, vz + h * az, model)
    jx, jy, jz = (bx - ax) / h, (by - ay) / h, (bz - az) / h
    span = (tp - t0) * (tp - t1) * (tp - t2)  # s^3
    model_m = (accel_sigma * dt * dt
               + 0.5 * np.sqrt(jx * jx + jy * jy + jz * jz) * np.abs(span) / 6)
    for a in range(3):
        for b in range(3):
            S[a, b] = model_m * model_m * (1.0 if a == b else 0.0)
    for k, w in ((0, w0), (1, w1), (2, w2)):
        for a in range(3):
            for b in range(3):
                S[a, b] = S[a, b] + w * w * x[k, 4 + 3 * a + b]
    for a, j in ((0, jx), (1, jy), (2, jz)):
        pred[a] = w0 * x[0, 1 + a] + w1 * x[1, 1 + a] + w2 * x[2, 1 + a] + j * span / 6


@numba.njit(cache=True)
def _chain_prediction(rows, length, f_p, dt, accel_sigma, model, pred, S):
    """Where a chain of two or more points (packed rows (L, 13), the first ``length`` used)
    predicts its next point at frame f_p: pred (3,), m, and S (3, 3), m^2, written. Two
    points: the drag flight from them (:func:`_second_difference`); more: the quadratic
    through the last three plus the drag jerk (:func:`_third_difference`)."""
    if length == 2:
        _second_difference(rows[0], rows[1], f_p, dt, accel_sigma, model, pred, S)
    else:
        _third_difference(rows[length - 3:length], f_p, dt, accel_sigma, model, pred, S)


@numba.njit(cache=True)
def _chain_predictions_kernel(rows, length, f_p, dt, accel_sigma, model):
    """(C, 3) predictions and (C, 3, 3) covariances of :func:`_chain_prediction` for C chains
    (rows (C, L, 13), length (C,), all at least 2)."""
    pred = np.empty((rows.shape[0], 3))
    S = np.empty((rows.shape[0], 3, 3))
    for c in range(rows.shape[0]):
        _chain_prediction(rows[c], length[c], f_p, dt, accel_sigma, model, pred[c], S[c])
    return pred, S


@numba.njit(cache=True)
def _chain_candidates(rows, length, points, f_p, dt, limits, model):
    """Extension scores of C chains by K free points of frame f_p, as far as they are known
    without a solve, and the pairs left to solve.

    rows (C, L, 13) : the chains' packed point rows (the first ``length`` (C,) of each).
    points (K, 13) : the free points' packed rows.   limits : [init_max_speed_mps,
    accel_sigma_mps2, bound (1/m^2 units of chi-square: margin * gate)].
    Returns scores (C, K) (0 where a one-point chain reaches the point, inf elsewhere) and
    the N pairs a longer chain's prediction leaves inside the trace bound: chain (N,),
    point (N,), residual y (N, 3), m, covariance S (N, 3, 3), m^2 (see
    ShuttleTracker._extension_scores for the tests).
    """
    n_c, n_k = rows.shape[0], points.shape[0]
    scores = np.full((n_c, n_k), np.inf)
    pair_c = np.empty(n_c * n_k, np.int64)
    pair_k = np.empty(n_c * n_k, np.int64)
    y = np.empty((n_c * n_k, 3))
    S = np.empty((n_c * n_k, 3, 3))
    pred = np.empty(3)
    S0 = np.empty((3, 3))
    trace_R = np.empty(n_k)
    for k in range(n_k):
        trace_R[k] = points[k, 4] + points[k, 8] + points[k, 12]
    n = 0
    for c in range(n_c):
        if length[c] == 1:  # within reach of the fastest shuttle
            q = rows[c, 0]
            reach = limits[0] * (f_p - q[0]) * dt
            for k in range(n_k):
                dx, dy, dz = points[k, 1] - q[1], points[k, 2] - q[2], points[k, 3] - q[3]
                if np.sqrt(dx * dx + dy * dy + dz * dz) <= reach:
                    scores[c, k] = 0.0
            continue
        _chain_prediction(rows[c], length[c], f_p, dt, limits[1], model, pred, S0)
        trace_S0 = S0[0, 0] + S0[1, 1] + S0[2, 2]
        for k in range(n_k):
            y0, y1, y2 = points[k, 1] - pred[0], points[k, 2] - pred[1], points[k, 3] - pred[2]
            # y^T S^-1 y >= |y|^2 / trace(S) (S positive definite): beyond the gate unsolved
            if y0 * y0 + y1 * y1 + y2 * y2 > limits[2] * (trace_S0 + trace_R[k]):
                continue
            pair_c[n], pair_k[n] = c, k
            y[n, 0], y[n, 1], y[n, 2] = y0, y1, y2
            for a in range(3):
                for b in range(3):
                    S[n, a, b] = S0[a, b] + points[k, 4 + 3 * a + b]
            n += 1
    return scores, pair_c[:n], pair_k[:n], y[:n], S[:n]


@numba.njit(cache=True)
def _growing_chains(rows, length, oldest_frame, max_length):
    """Indices (G,) of the chains (rows (C, L, 13), length (C,)) that may still grow: last
    point at oldest_frame or later, fewer than max_length points."""
    keep = np.empty(rows.shape[0], np.int64)
    n = 0
    for c in range(rows.shape[0]):
        if rows[c, length[c] - 1, 0] >= oldest_frame and length[c] < max_length:
            keep[n] = c
            n += 1
    return keep[:n]


@numba.njit(cache=True)
def _next_chains(ids, rows, length, scores, free_ids, free_rows, keep):
    """The candidate chains after a frame, best first: the G chains (ids (G, L), rows
    (G, L, 13), length (G,)) each extended by every free point (ids (K,), rows (K, 13)) of
    finite score (scores (G, K)), longest first, then lowest score, ties in chain then point
    order (at most keep of them); then the first keep of the G chains as they were; then
    each free point alone. Returns ids, rows and length of the new chains."""
    n_g, n_k = scores.shape
    pair_c = np.empty(n_g * n_k, np.int64)
    pair_k = np.empty(n_g * n_k, np.int64)
    pair_score = np.empty(n_g * n_k)
    n = 0
    for c in range(n_g):
        for k in range(n_k):
            if np.isfinite(scores[c, k]):
                pair_c[n], pair_k[n], pair_score[n] = c, k, scores[c, k]
                n += 1
    # two stable sorts: by score, then by length (longest first)
    order = np.argsort(pair_score[:n], kind="mergesort")
    order = order[np.argsort(-length[pair_c[order]], kind="mergesort")]
    n_grown, n_kept = min(n, keep), min(n_g, keep)
    total = n_grown + n_kept + n_k
    new_ids = np.full((total, ids.shape[1]), -1, np.int64)
    new_rows = np.zeros((total, ids.shape[1], 13))
    new_length = np.empty(total, np.int64)
    for j in range(n_grown):
        c, k = pair_c[order[j]], pair_k[order[j]]
        m = length[c]
        new_ids[j, :m] = ids[c, :m]
        new_rows[j, :m] = rows[c, :m]
        new_ids[j, m] = free_ids[k]
        new_rows[j, m] = free_rows[k]
        new_length[j] = m + 1
    for j in range(n_kept):
        new_ids[n_grown + j] = ids[j]
        new_rows[n_grown + j] = rows[j]
        new_length[n_grown + j] = length[j]
    for k in range(n_k):
        j = n_grown + n_kept + k
        new_ids[j, 0] = free_ids[k]
        new_rows[j, 0] = free_rows[k]
        new_length[j] = 1
    return new_ids, new_rows, new_length


@dataclass
class _Chains:
    """Candidate chains of free points (a track's possible start), one per row, best first.

    ids : (C, L) int point ids (L = init_frames), the first ``length`` of each row (-1 after).
    rows : (C, L, 13) those points' packed rows (see ``ShuttleTracker._rows``), carried along
        so that scoring a frame's points needs no look-ups.
    length : (C,) int points in each chain.
    """

    ids: np.ndarray
    rows: np.ndarray
    length: np.ndarray

    @classmethod
    def empty(cls, width: int) -> _Chains:
        """No chains, of up to ``width`` points."""
        return cls(np.full((0, width), -1, np.int64), np.zeros((0, width, 13)),
                   np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.length)

    def select(self, index: np.ndarray | slice) -> _Chains:
        return _Chains(self.ids[index], self.rows[index], self.length[index])

    def last_frames(self) -> np.ndarray:
        """(C,) frame of each chain's last point."""
        return self.rows[np.arange(len(self)), self.length - 1, 0]

    def chain(self, c: int) -> list[int]:
        """Chain c's point ids."""
        return self.ids[c, : self.length[c]].tolist()


# --- online tracker --------------------------------------------------------------------------


@dataclass
class _Row:
    frame: int
    x: np.ndarray  # (6,) filtered state
    point: int  # index into the tracker's point store, -1 when coasted
    P: np.ndarray | None = None  # (6, 6) its covariance
    sighting: bool = False  # the point is one camera's sighting, not a triangulated point


@dataclass
class _Segment:
    """One continuous track (a flight, or a piece of one)."""

    track_id: int
    kf: _DragEKF | None  # None once ended
    rows: list[_Row] = field(default_factory=list)
    end: str = "open"
    still_rows: int = 0
    n_measured: int = 0

    @property
    def last_measured_frame(self) -> int:
        return next(r.frame for r in reversed(self.rows) if r.point >= 0)


class ShuttleTracker:
    """Online tracker: call :meth:`update` once per left-stream frame, in order.

    fps : frame rate of the left stream.  ``update(frame, points)`` takes the 3D candidates of
    that frame (``Points3D`` rows, any number) and returns the current :class:`FrameState`
    (or None when no track is active). :meth:`finish` closes the open track and returns the
    :class:`TrackingResult` of everything seen (see :func:`segment_tracks`).
    """

    def __init__(self, fps: float, config: TrackerConfig = TrackerConfig()) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be positive, not {fps}")
        self.fps = float(fps)
        self.dt = 1.0 / self.fps
        self.cfg = config
        self.segments: list[_Segment] = []  # ended, not yet committed
        self.tracks: list[_Segment] = []  # live tracks
        self._chains = self._no_chains()
        self._model = _model(config)  # looked up once: hashing the config costs microseconds
        # the chain scores' limits (see _chain_candidates)
        self._chain_limits = np.array([config.init_max_speed_mps, config.accel_sigma_mps2,
                                       _GATE_BOUND_MARGIN * config.gate_chi2])
        self._still_spots: list[list] = []  # [xyz, last frame seen]
        self._store: dict[int, tuple] = {}  # point id -> (frame, xyz, cov, uv_l, uv_r)
        self._R: dict[int, np.ndarray] = {}  # each stored point's measurement covariance
        # each stored point as one (13,) row [frame, x, y, z, R (9, row-major)], so that
        # the chain scores gather many points' frames, positions and covariances at once
        self._rows: dict[int, np.ndarray] = {}
        self._next_point = 0
        self._last_frame: int | None = None
        self._next_id = 0
        self._free_by_frame: dict[int, list[int]] = {}
        # memory stays flat: a point no track took within forget_frames is dropped from
        # the store (only the tracks' own points are needed afterwards)
        self.forget_frames = (config.init_frames + 1) * (config.init_gap_frames + 1) + 4
        self._taken: set[int] = set()
        self._recent: deque[tuple[int, list[int]]] = deque()
        # rallies are committed (segmented, and their rows and points released) as soon as
        # nothing later can change them; see _commit_closed_rallies
        self._committed: list[TrackingResult] = []
        self._n_committed_rallies = 0
        self._rests: list[int] = []  # last frames of ended still tracks not yet tried
        # last frames of tracks lost at the floor: their rally is tried once rally_gap_s has
        # passed (see _commit_closed_rallies), where no rest is seen
        self._lost_ends: list[int] = []
        self._rally_gap_frames = int(np.ceil(config.rally_gap_s * self.fps))
        # (frame, due frame) of the rests and the tracks lost at the floor not yet previewed
        # (provisional_rallies): a rest at once, a track lost at the floor _LOST_PREVIEW_S
        # later if no rest has ended since (a rest's data is the final call's, so its fits
        # serve that call too)
        self._unpreviewed_rests: list[tuple[int, int]] = []
        self._lost_preview_frames = int(round(_LOST_PREVIEW_S * self.fps))
        self._previewed: set[tuple[int, int]] = set()  # (rally's, last shot's first frame)
        self._rests_tried_until = -1
        self._quiet_frames = int(np.ceil(max(config.max_coast_s, _REST_AFTER_S) * self.fps)) + 1
        # the last frames' single-camera sightings, for a lost track's continuation (it is
        # lost max_coast_s after its last point, and carried on from there)
        self._rays: deque[tuple[int, Rays | None]] = deque()
        self._rays_kept_frames = int(np.ceil(max(config.max_coast_s, config.mono_max_s)
                                             * self.fps)) + 2

    # -- per frame ---------------------------------------------------------------------------

    def update(self, frame: int, points: Points3D, rays: Rays | None = None
               ) -> FrameState | None:
        """Process one frame; frames skipped since the last call count as empty. rays:
        this frame's single-camera sightings (optional; see ``TrackerConfig.mono_*``)."""
        frame = int(frame)
        if self._last_frame is not None:
            if frame <= self._last_frame:
                raise ValueError(f"frames must increase: {frame} after {self._last_frame}")
            for f in range(self._last_frame + 1, frame):
                self._keep_rays(f, None)
                self._step(f, [], np.zeros((0, 13)))
        self._last_frame = frame
        self._keep_rays(frame, rays)
        ids, rows = self._store_frame(frame, points)
        state = self._step(frame, ids, rows)
        self._forget_untaken(frame, ids)
        self._commit_closed_rallies(frame)
        return state

    def _keep_rays(self, frame: int, rays: Rays | None) -> None:
        self._rays.append((frame, rays))  # None: no sightings in that frame
        while self._rays[0][0] < frame - self._rays_kept_frames:
            self._rays.popleft()

    def _store_frame(self, frame: int, points: Points3D) -> tuple[list[int], np.ndarray]:
        """Keep frame's points: the point itself (``_store``), its measurement covariance
        (``_R``) and its packed row (``_rows``). Returns their ids, in order, and their packed
        rows (K, 13)."""
        n = len(points)
        ids = list(range(self._next_point, self._next_point + n))
        self._next_point += n
        if not n:
            return ids, np.zeros((0, 13))
        rows = np.empty((n, 13))
        rows[:, 0] = frame
        rows[:, 1:4] = points.xyz_m
        R = rows[:, 4:].reshape(n, 3, 3)  # a view of the rows
        R[:] = measurement_cov(points.cov_m2, self.cfg)
        # the points are views of copies of this frame's columns: a kept point must not keep
        # the caller's (a whole batch's) arrays
        xyz, cov, uv_l, uv_r = (a.copy() for a in (points.xyz_m, points.cov_m2,
                                                  points.uv_left, points.uv_right))
        for k, i in enumerate(ids):
            self._store[i] = (frame, xyz[k], cov[k], uv_l[k], uv_r[k])
            self._rows[i] = rows[k]
            self._R[i] = R[k]  # a view: R is kept once
        return ids, rows

    def _forget_untaken(self, frame: int, ids: list[int]) -> None:
        """Drop the points of frames forget_frames back that no track took: by then no chain
        (init_frames points, gaps of init_gap_frames) nor a track's backward extension can
        still reach them."""
        self._recent.append((frame, ids))
        while self._recent and self._recent[0][0] < frame - self.forget_frames:
            for i in self._recent.popleft()[1]:
                if i in self._taken:
                    self._taken.discard(i)
                else:
                    self._store.pop(i, None)
                    self._R.pop(i, None)
                    self._rows.pop(i, None)

    def _ends_low(self, seg: _Segment) -> bool:
        """A track of at least init_frames points whose last point is below still_height_m,
        falling faster than _LOST_FALL_MPS there: lost as it met the floor (the shuttle
        lying there may not be seen)."""
        rows = [r for r in seg.rows if r.point >= 0]
        return (len(rows) >= self.cfg.init_frames and rows[-1].point in self._store
                and float(self._store[rows[-1].point][1][2]) < self.cfg.still_height_m
                and float(rows[-1].x[5]) < -_LOST_FALL_MPS)

    def provisional_rallies(self, now: int | None = None) -> list[TrackingResult]:
        """The rallies whose shuttle came to rest (or whose track was lost at the floor)
        since the last call, segmented from what is known now (each its own
        TrackingResult): a live call's first word. The rally is committed, and so called
        for good, once nothing later can change it (:meth:`_commit_closed_rallies`: a
        second or so after a rest; where no rest is seen, once a later rally has begun or
        rally_gap_s has passed, or at the end). ``now``: the last frame
        stepped through (None: every pending one is due)."""
        out, due = [], [r for r, at in self._unpreviewed_rests if now is None or at <= now]
        self._unpreviewed_rests = [(r, at) for r, at in self._unpreviewed_rests
                                   if not (now is None or at <= now)]
        for rest in due:
            rallies = self._rallies_up_to(rest)
            last = rallies[-1][-1] if rallies else None
            if last is None or last.rows[-1].frame != rest:
                continue
            shot = (rallies[-1][0].rows[0].frame, last.rows[0].frame)
            if shot in self._previewed:  # the same last shot, seen longer: no new word
                continue
            self._previewed.add(shot)
            out.append(_rallies_result(rallies[-1:], self._store, self.fps, self.cfg,
                                       self._n_committed_rallies + len(rallies) - 1))
        return out

    def _rallies_up_to(self, last_frame: int) -> list[list[_Flight]]:
        """The ended segments whose last row is at or before last_frame, grouped into
        rallies as the whole match would be (copies: grouping splits their rows)."""
        ready = sorted((replace(s, rows=list(s.rows)) for s in self.segments
                        if s.rows[-1].frame <= last_frame), key=lambda s: s.rows[0].frame)
        return _group_rallies(ready, self._store, self.fps, self.cfg)

    def committed_results(self, start: int = 0) -> list[TrackingResult]:
        """The parts committed so far, from the ``start``-th on: one TrackingResult per
        commit, in time order (final: nothing later changes them)."""
        return self._committed[start:]

    @property
    def committed_rallies(self) -> int:
        """Rallies already segmented and released (see _commit_closed_rallies)."""
        return self._n_committed_rallies

    @property
    def oldest_held_frame(self) -> int | None:
        """The earliest frame whose point or track row the tracker still holds (None if none):
        everything before it has been committed or forgotten."""
        frames = [p[0] for p in self._store.values()]
        frames += [s.rows[0].frame for s in self.segments + self.tracks]
        return min(frames) if frames else None

    @property
    def active(self) -> _Segment | None:
        """The most established live track (most measured rows), or None."""
        if not self.tracks:
            return None
        return max(self.tracks, key=lambda s: (s.rows[-1].point >= 0, s.n_measured))

    def _step(self, frame: int, ids: list[int], rows: np.ndarray) -> FrameState | None:
        """One frame: its points' ids (K,) and packed rows (K, 13)."""
        used = self._advance_tracks(frame, ids, rows)
        is_free = [i not in used and not self._near_still_spot(i, frame) for i in ids]
        free = [i for i, f in zip(ids, is_free, strict=True) if f]
        self._grow_chains(frame, free, rows[np.array(is_free, bool)])
        self._free_by_frame[frame] = free
        self._free_by_frame.pop(frame - self.cfg.init_gap_frames - self.cfg.init_frames - 2, None)
        chain = self._confirmed_chain(frame) if len(self.tracks) < self.cfg.max_tracks else None
        if chain is not None:
            self._end_coasting_near(self._store[chain[-1]][1])
            self._start_segment(chain)
        self._expire_still_spots(frame)
        best = self.active
        if best is None:
            return None
        row = best.rows[-1]
        return FrameState(row.frame, row.x[:3].copy(), row.x[3:].copy(), row.point >= 0,
                          best.track_id)

    def _no_chains(self) -> _Chains:
        return _Chains.empty(self.cfg.init_frames)

    def _packed_rows(self, ids: list[int]) -> np.ndarray:
        """(K, 13) the points ids' packed rows (see ``_rows``)."""
        return np.array([self._rows[i] for i in ids]).reshape(-1, 13)

    def _point_rows(self, ids: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points ids' frames (K,), positions (K, 3), m, and measurement covariances
        (K, 3, 3), m^2, gathered from their packed rows in one array."""
        rows = self._packed_rows(ids)
        return rows[:, 0], rows[:, 1:4], rows[:, 4:].reshape(-1, 3, 3)

    def _measurement(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Point i's position and measurement covariance: its triangulation covariance,
        inflated, plus a floor (computed once, when the point is stored)."""
        return self._store[i][1], self._R[i]

    def _advance_tracks(self, frame: int, ids: list[int], rows: np.ndarray) -> set[int]:
        """Predict every live track, give each at most one candidate (greedy on the
        Mahalanobis distance inside the gate, each candidate to one track), update."""
        for seg in list(self.tracks):
            seg.kf.predict_dt(self.dt)
            if _diverged(seg.kf):
                self._end(seg, "lost")
        pairs = []
        if self.tracks and ids:
            z, R = rows[:, 1:4], rows[:, 4:].reshape(-1, 3, 3)  # (K, 3), (K, 3, 3)
            x = np.array([seg.kf.x[:3, 0] for seg in self.tracks])  # (T, 3) predicted
            P = np.array([seg.kf.P[:3, :3] for seg in self.tracks])  # (T, 3, 3)
            d2 = _gate_d2(x, P, np.ascontiguousarray(z), np.ascontiguousarray(R))  # (T, K)
            for t, k in zip(*np.nonzero(d2 <= self.cfg.gate_chi2), strict=True):
                pairs.append((float(d2[t, k]), int(t), ids[k]))
        pairs.sort()
        taken_t, used = set(), set()
        choice = {}
        for _, t, i in pairs:
            if t not in taken_t and i not in used:
                taken_t.add(t)
                used.add(i)
                choice[t] = i
                self._taken.add(i)
        tracks = list(self.tracks)
        for t, seg in enumerate(tracks):
            i = choice.get(t, -1)
            if i >= 0:
                z, R = self._measurement(i)
                seg.kf.update_point(z, R)
                seg.n_measured += 1
            seg.rows.append(_Row(frame, seg.kf.x[:, 0].copy(), i, seg.kf.P.copy()))
        if tracks:
            inside = in_play_volume(np.array([seg.rows[-1].x[:3] for seg in tracks]))
            for seg, seg_inside in zip(tracks, inside, strict=True):
                self._check_end(seg, frame, bool(seg_inside))
        return used

    def _carry_on_with_sightings(self, seg: _Segment) -> None:
        """Append to a lost track (its trailing coasting rows already removed) the rows of
        its flight run on through the buffered single-camera sightings (see
        ``TrackerConfig.mono_*``); trailing rows without a sighting are not kept."""
        cfg = self.cfg
        if seg.n_measured < cfg.mono_min_points or not seg.rows or self._hit_after(seg):
            return
        last = seg.rows[-1]
        kf = _DragEKF(cfg)
        kf.x, kf.P = last.x.reshape(6, 1).copy(), last.P.copy()
        rays_at = {f: r for f, r in self._rays if f > last.frame}
        rows: list[_Row] = []
        misses = 0
        for frame in range(last.frame + 1, last.frame + int(cfg.mono_max_s * self.fps) + 1):
            if frame not in rays_at:
                break
            kf.predict_dt(self.dt)
            x = kf.x[:, 0]
            if not (np.all(np.isfinite(x)) and in_play_volume(x[None, :3])[0]):
                break
            i = self._sighting(kf, frame, rays_at[frame])
            if i >= 0:
                z, R = self._measurement(i)
                kf.update_point(z, R)
                misses = 0
            else:
                misses += 1
                if misses > cfg.mono_max_gap_frames:
                    break
            rows.append(_Row(frame, kf.x[:, 0].copy(), i, kf.P.copy(), sighting=i >= 0))
        while rows and rows[-1].point < 0:
            rows.pop()
        seg.rows += rows

    def _hit_after(self, seg: _Segment) -> bool:
        """Another track starts within mono_max_s after seg's last point, away from where
        seg's flight would be then (outside gate_chi2): the shuttle was hit, and sightings in
        between could belong to either flight. A track that stays put in either camera's
        image (within min_image_motion_each_px) is no flight off a racket but a fixed thing
        there paired with something (in the other image, often the falling shuttle itself):
        it says nothing about a hit."""
        cfg, last = self.cfg, seg.rows[-1]
        horizon = last.frame + cfg.mono_max_s * self.fps
        for other in self.tracks + self.segments:
            first = other.rows[0]
            if other is seg or not last.frame < first.frame <= horizon or first.point < 0:
                continue
            moved = _image_motion_px(other.rows, self._store)
            if np.any(moved[np.isfinite(moved)] < cfg.min_image_motion_each_px):
                continue
            x, P = _predicted(last.x, last.P, (first.frame - last.frame) * self.dt, cfg)
            z, R = self._measurement(first.point)
            y = z - x[:3]
            if float(y @ np.linalg.solve(P[:3, :3] + R, y)) > cfg.gate_chi2:
                return True
        return False

    def _sighting(self, kf: _DragEKF, frame: int, rays: Rays | None) -> int:
        """The single-camera sighting of this frame that the filter's prediction accepts
        (stored as a point, its id returned), or -1: the ray passing nearest the prediction
        within mono_gate_chi2, at a depth where its blob has a shuttle's size."""
        cfg = self.cfg
        if rays is None or not len(rays):
            return -1
        p, P = kf.x[:3, 0], kf.P[:3, :3]
        depth = np.einsum("ij,ij->i", p - rays.origin_m, rays.dir_unit)
        ok = (depth >= rays.min_depth_m) & (depth <= rays.max_depth_m)
        if not ok.any():
            return -1
        k_ok = np.flatnonzero(ok)
        d2, z, cov, R = _sighting_d2(p, P, rays, k_ok, cfg)
        best = int(np.argmin(d2))
        if not d2[best] <= cfg.mono_gate_chi2:
            return -1
        k = int(k_ok[best])
        uv = [np.full(2, np.nan), np.full(2, np.nan)]
        uv[int(rays.camera[k])] = np.asarray(rays.uv_px[k], float)
        return self._store_one(frame, z[best], cov[best], R[best], uv[0], uv[1])

    def _store_one(self, frame: int, xyz: np.ndarray, cov: np.ndarray, R: np.ndarray,
                   uv_l: np.ndarray, uv_r: np.ndarray) -> int:
        """Store a taken sighting (cov, and R its measurement covariance) as a point of its
        frame (released with its rally); its id."""
        i = self._next_point
        self._next_point += 1
        self._store[i] = (frame, xyz.copy(), cov.copy(), uv_l, uv_r)
        self._R[i] = R.copy()
        return i

    def _end_coasting_near(self, xyz: np.ndarray) -> None:
        """A new track starting where a coasting one is: the old flight was hit (or lost)."""
        for seg in list(self.tracks):
            if seg.rows[-1].point < 0 and np.linalg.norm(seg.rows[-1].x[:3] - xyz) < 1.5:
                self._end(seg, "lost")

    def _check_end(self, seg: _Segment, frame: int, inside: bool) -> None:
        """End the track if its last row (frame) left the play volume (``inside`` False),
        has coasted too long, or lies still."""
        cfg = self.cfg
        x = seg.rows[-1].x
        if not inside:  # coasted into the floor, or out of the hall
            self._end(seg, "lost", carry_on=True)
            return
        if frame - seg.last_measured_frame > cfg.max_coast_s * self.fps:
            self._end(seg, "lost", carry_on=True)
            return
        span = math.ceil(cfg.still_s * self.fps)
        if len(seg.rows) >= span and _rows_still(seg.rows[-span:], self._store, self.fps, cfg):
            self._still_spots.append([x[:3].copy(), frame])
            self._end(seg, "still")

    def _end(self, seg: _Segment, reason: str, carry_on: bool = False) -> None:
        """End a live track; ``carry_on``: it was lost (no new track near it), so one
        camera's sightings may carry it on (:meth:`_carry_on_with_sightings`)."""
        while seg.rows and seg.rows[-1].point < 0:  # trailing coasting is not tracking
            seg.rows.pop()
        if carry_on:
            self._carry_on_with_sightings(seg)
        seg.end = reason
        seg.kf = None  # the rows keep what later steps need
        if seg.rows:
            self.segments.append(seg)
            if reason == "still":
                last = seg.rows[-1].frame
                self._rests.append(last)
                # this rest stands for the tracks lost at the floor before it
                self._unpreviewed_rests = [(r, at) for r, at in self._unpreviewed_rests
                                           if r == at] + [(last, last)]
            elif reason == "lost" and self._ends_low(seg):
                last = seg.rows[-1].frame
                self._unpreviewed_rests.append((last, last + self._lost_preview_frames))
                self._lost_ends.append(last)
        self.tracks.remove(seg)

    # -- still shuttles ---------------------------------------------------------------------

    def _near_still_spot(self, i: int, frame: int) -> bool:
        xyz = self._store[i][1]
        for spot in self._still_spots:
            if np.linalg.norm(xyz - spot[0]) < self.cfg.still_zone_m:
                spot[1] = frame
                return True
        return False

    def _expire_still_spots(self, frame: int) -> None:
        keep = self.cfg.still_zone_expiry_s * self.fps
        self._still_spots = [s for s in self._still_spots if frame - s[1] <= keep]

    # -- track initiation ---------------------------------------------------------------------

    def _extension_scores(self, chains: _Chains, points: np.ndarray, f_p: int) -> np.ndarray:
        """(len(chains), K) chi-square scores of appending each of the K free points of frame
        f_p (packed rows (K, 13), see ``_rows``) to each chain (inf where implausible).

        Two points: within reach of the fastest shuttle. Three: the drag prediction from the
        last two, gated with the covariance of the second difference and a generous model
        error (the terminal speed is not known well). Four and more: the quadratic through
        the last three points extrapolated, corrected by the drag flight's jerk; this test
        does not depend on the drag coefficient and is tight (see :func:`_chain_prediction`).

        Most pairs are far outside the gate, which a bound shows without a solve: for the
        covariance S = S0 + R (symmetric positive definite) y^T S^-1 y >= |y|^2 / trace(S),
        the trace being at least the largest eigenvalue. Only the pairs the bound leaves
        (with a margin far above rounding) are solved (:func:`_chain_candidates`).
        """
        scores, c, k, y, S = _chain_candidates(chains.rows, chains.length, points, float(f_p),
                                               self.dt, self._chain_limits, self._model)
        if len(c):
            d2 = _pairs_d2(y, S)
            scores[c, k] = np.where(d2 <= self.cfg.gate_chi2, d2, np.inf)
        return scores

    def _chain_predictions(self, chains: _Chains, f_p: int) -> tuple[np.ndarray, np.ndarray]:
        """For chains of two or more points: the (C, 3) predicted positions at frame f_p, m,
        and their (C, 3, 3) covariances without the new point's, m^2."""
        return _chain_predictions_kernel(chains.rows, chains.length, float(f_p), self.dt,
                                         self.cfg.accel_sigma_mps2, self._model)

    def _grow_chains(self, frame: int, free: list[int], free_rows: np.ndarray) -> None:
        """Extend candidate chains with this frame's free points (ids, packed rows (K, 13));
        gaps up to init_gap_frames. The chains grown are kept best first (longest, then
        lowest score; at most 200), then the 200 first of those that could grow, as they
        were, then the free points as new chains."""
        cfg = self.cfg
        chains = self._chains
        growing = chains.select(_growing_chains(chains.rows, chains.length,
                                                frame - 1 - cfg.init_gap_frames, cfg.init_frames))
        if free and len(growing):
            scores = self._extension_scores(growing, free_rows, frame)
        else:
            scores = np.full((len(growing), len(free)), np.inf)
        self._chains = _Chains(*_next_chains(growing.ids, growing.rows, growing.length, scores,
                                             np.asarray(free, np.int64), free_rows, 200))

    def _confirmed_chain(self, frame: int) -> list[int] | None:
        chains = self._chains
        done = np.flatnonzero((chains.length >= self.cfg.init_frames)
                              & (chains.last_frames() == frame))
        for c in done[:5]:  # _grow_chains sorted them best first
            chain = chains.chain(c)
            if self._fits_one_flight(chain) and not self._mispaired_continuation(chain):
                self._chains = self._no_chains()
                return chain
        return None

    def _mispaired_continuation(self, chain: list[int]) -> bool:
        """The chain is a coasting track's own flight, seen by one camera and paired in the
        other with something that stays put there (a spot on the player whose blob the
        shuttle's merged with): in one camera its every pixel's ray passes that track's
        prediction for its frame within mono_gate_chi2 (2 dof, as a sighting), and in the
        other its pixels stay within min_image_motion_each_px. Started, such a chain is a
        flight along the first camera's rays at the wrong depth, taken for a hit that ends
        the true flight; left alone, the coasting track is carried on by its sightings."""
        coasting = [s for s in self.tracks if s.rows[-1].point < 0]
        if not coasting:
            return False
        frames = [self._store[i][0] for i in chain]
        uv = np.array([[self._store[i][3], self._store[i][4]] for i in chain])  # (K, 2, 2)
        rays_at = dict(self._rays)
        for cam in (0, 1):
            still = uv[:, 1 - cam]
            if not (np.isfinite(still).all() and np.hypot(*np.ptp(still, axis=0))
                    < self.cfg.min_image_motion_each_px):
                continue
            if any(self._follows(seg, frames, uv[:, cam], cam, rays_at) for seg in coasting):
                return True
        return False

    def _follows(self, seg: _Segment, frames: list[int], uv: np.ndarray, cam: int,
                 rays_at: dict) -> bool:
        """Camera cam's pixels uv (K, 2) of frames (K,) are sightings of seg's predicted
        flight (its rows hold the prediction of every frame it has coasted through)."""
        first = seg.rows[0].frame
        for frame, pixel in zip(frames, uv, strict=True):
            k = frame - first
            rays = rays_at.get(frame)
            if not (0 <= k < len(seg.rows)) or rays is None:
                return False
            mine = np.flatnonzero((rays.camera == cam)
                                  & (np.abs(rays.uv_px - pixel).max(axis=1) < 1e-6))
            row = seg.rows[k]
            if not len(mine) or not (_sighting_d2(row.x[:3], row.P[:3, :3], rays, mine,
                                                  self.cfg)[0].min() <= self.cfg.mono_gate_chi2):
                return False
        return True

    def _fits_one_flight(self, chain: list[int]) -> bool:
        """The chain's points lie on one drag flight (least squares, terminal speed free among
        the plausible ones), chi-square within the 99.9 % quantile of its degrees of freedom."""
        f = np.array([self._store[i][0] for i in chain], float)
        xyz = np.array([self._store[i][1] for i in chain])
        cov = np.array([self._store[i][2] for i in chain])
        v0 = (xyz[1] - xyz[0]) / ((f[1] - f[0]) * self.dt)
        return _one_flight(f, xyz, cov, np.hstack([xyz[0], v0]), self.fps, self.cfg)

    def _start_segment(self, chain: list[int]) -> None:
        cfg, dt = self.cfg, self.dt
        self._taken.update(chain)
        f = [self._store[i][0] for i in chain]
        p = [self._store[i][1] for i in chain]
        dt01 = (f[1] - f[0]) * dt
        v_mid = (p[1] - p[0]) / dt01
        v0 = v_mid - 0.5 * dt01 * flight.acceleration(v_mid, cfg.terminal_speed_mps)
        kf = _DragEKF(cfg)
        R0 = self._measurement(chain[0])[1]
        R1 = self._measurement(chain[1])[1]
        a = np.linalg.norm(flight.acceleration(v_mid, cfg.terminal_speed_mps))
        kf.x = np.hstack([p[0], v0]).reshape(6, 1)
        kf.P = np.zeros((6, 6))
        kf.P[:3, :3] = R0
        kf.P[3:, 3:] = (R0 + R1) / dt01**2 + (a * dt01) ** 2 * np.eye(3)
        self._next_id += 1
        seg = _Segment(self._next_id, kf)
        seg.rows.append(_Row(f[0], kf.x[:, 0].copy(), chain[0], kf.P.copy()))
        for frame in range(f[0] + 1, f[-1] + 1):
            kf.predict_dt(dt)
            i = chain[f.index(frame)] if frame in f else -1
            if i >= 0:
                z, R = self._measurement(i)
                kf.update_point(z, R)
            seg.rows.append(_Row(frame, kf.x[:, 0].copy(), i, kf.P.copy()))
        self._extend_backwards(seg)
        seg.n_measured = sum(r.point >= 0 for r in seg.rows)
        self.tracks.append(seg)

    def _extend_backwards(self, seg: _Segment) -> None:
        """Prepend earlier free points that the new track's flight, run backwards, predicts
        (the first frames of a flight are often missed while the chain is being built), up
        to backward_points of them, each gap at most init_gap_frames."""
        first = seg.rows[0]
        x, P = first.x.copy(), first.P.copy()
        for _ in range(self.cfg.backward_points):
            found = self._point_before(first.frame, x, P)
            if found is None:
                return
            frame, best, x_b, P_b = found
            z, R = self._measurement(best)
            gain = P_b[:, :3] @ np.linalg.inv(P_b[:3, :3] + R)
            x = x_b + gain @ (z - x_b[:3])
            P = P_b - gain @ P_b[:3, :]
            gap = [_Row(f, x_b, -1, P_b) for f in range(frame + 1, first.frame)]
            seg.rows[:0] = [_Row(frame, x.copy(), best, P.copy())] + gap
            self._taken.add(best)
            first = seg.rows[0]

    def _point_before(self, frame0: int, x: np.ndarray, P: np.ndarray):
        """The free point nearest (Mahalanobis, inside the gate) to the state (x, P) at
        frame0 run backwards, in the first of the init_gap_frames + 1 frames before it that
        has one: (frame, point id, predicted x, predicted P), or None."""
        for back in range(1, self.cfg.init_gap_frames + 2):
            # run backwards, quadratic drag makes the speed grow without bound: a track
            # started with a wild velocity can overflow within a few frames (no point then)
            with np.errstate(over="ignore", invalid="ignore"):
                x_b, P_b = _predicted(x, P, -self.dt * back, self.cfg)
            if not (np.all(np.isfinite(x_b)) and np.all(np.isfinite(P_b))):
                return None
            best, best_d2 = -1, self.cfg.gate_chi2
            ids = [i for i in self._free_by_frame.get(frame0 - back, []) if i not in self._taken]
            if ids:  # one batched solve (the same per matrix), then each distance as before
                _, z, R = self._point_rows(ids)
                y = z - x_b[:3]
                solved = np.linalg.solve(P_b[:3, :3] + R, y[..., None])[..., 0]
                for i, y_i, s_i in zip(ids, y, solved, strict=True):
                    d2 = float(y_i @ s_i)
                    if d2 <= best_d2:
                        best, best_d2 = i, d2
            if best >= 0:
                return frame0 - back, best, x_b, P_b
        return None

    # -- end --------------------------------------------------------------------------------

    def finish(self) -> TrackingResult:
        """Close the open track and segment everything into rallies and shots."""
        for seg in list(self.tracks):
            self._end(seg, "lost", carry_on=True)
        self.segments.sort(key=lambda s: s.rows[0].frame)
        rallies = _group_rallies(self.segments, self._store, self.fps, self.cfg)
        last = _rallies_result(rallies, self._store, self.fps, self.cfg,
                               self._n_committed_rallies)
        return _concat_results(self._committed + [last])

    # -- rallies committed as the match goes --------------------------------------------------

    def _commit_closed_rallies(self, frame: int) -> None:
        """Segment and release the rallies that nothing later can change (memory stays flat).

        A rally is closed at a clean cut B, its last frame (see :meth:`_clean_cut`), when
        its shuttle came to rest (the next flight starts a new rally), or when its track was
        lost and a later rally has begun or rally_gap_s has passed with no flight (the rest
        was not seen: the next flight starts a new rally too). The rallies up to B then
        segment as the whole match would; only a glimpse just after B (too short to stand
        alone) is judged without the flights before B. Tracks that start before B and were
        not kept are dropped. Each new rest is tried once, when every track that could
        start near it has started (``_horizon``); each track lost at the floor once,
        rally_gap_s after that.
        """
        if not (self._rests or self._lost_ends):  # most frames: nothing came to rest
            return
        horizon = self._horizon(frame)
        q = self._quiet_frames
        gap_passed = horizon - q - self._rally_gap_frames  # ended before: rally_gap_s ago
        rests = [r for r in self._rests if self._rests_tried_until < r < horizon - q]
        if not (rests or any(r < gap_passed for r in self._lost_ends)):
            return
        if rests:
            self._rests_tried_until = max(rests)
            self._rests = [r for r in self._rests if r > self._rests_tried_until]
        self._lost_ends = [r for r in self._lost_ends if r >= gap_passed]
        rallies = self._rallies_up_to(horizon - 1)
        for k in range(len(rallies) - 1, -1, -1):
            cut = rallies[k][-1].rows[-1].frame
            if (cut < horizon - q and _rally_over(rallies, k, gap_passed)
                    and self._clean_cut(cut)):
                self._commit(rallies[: k + 1], cut)
                return

    def _horizon(self, frame: int) -> int:
        """No track that starts from now on has a row before this frame (a chain's points
        are recent; a new track reaches back init_gap_frames + 1 frames before them)."""
        first = [frame] + [s.rows[0].frame for s in self.tracks]
        first += [self._store[i][0] for i in self._chains.ids[:, 0].tolist() if i in self._store]
        return min(first) - self.cfg.init_gap_frames - 2

    def _clean_cut(self, cut: int) -> bool:
        """Nothing around the cut ties the rallies before it to what comes after: no still
        track or solid flight spans it, no still track starts within _REST_AFTER_S after
        it (a flight before could come to rest there) and no solid flight within
        max_coast_s (it could adjoin or bridge a flight before). Glimpses (flights too short
        to stand alone) after the cut are judged against the flights after it only."""
        cfg, fps = self.cfg, self.fps
        for s in self.segments + self.tracks:
            first, last = s.rows[0].frame, s.rows[-1].frame
            spans = first <= cut < last
            if not (spans or cut < first <= cut + self._quiet_frames):
                continue
            if s in self.tracks or _is_still(s, self._store, fps, cfg):
                return False
            near = spans or first <= cut + cfg.max_coast_s * fps + 1
            if (near and _solid(s, self._store, fps, cfg)
                    and _is_flight(replace(s, rows=list(s.rows)), self._store, fps, cfg)):
                return False
        return True

    def _commit(self, rallies: list[list[_Flight]], cut: int) -> None:
        self._committed.append(_rallies_result(rallies, self._store, self.fps, self.cfg,
                                               self._n_committed_rallies))
        self._n_committed_rallies += len(rallies)
        self.segments = [s for s in self.segments if s.rows[0].frame > cut]
        self._previewed = {p for p in self._previewed if p[0] > cut}
        self._unpreviewed_rests = [(r, at) for r, at in self._unpreviewed_rests if r > cut]
        self._lost_ends = [r for r in self._lost_ends if r > cut]
        for i in [i for i, p in self._store.items() if p[0] <= cut]:
            del self._store[i]
            self._R.pop(i, None)
            self._rows.pop(i, None)
            self._taken.discard(i)


# --- batch ------------------------------------------------------------------------------------


def track_points(
    points: Points3D, fps: float, n_frames: int, config: TrackerConfig = TrackerConfig(),
    rays: Rays | None = None,
) -> TrackingResult:
    """Track the shuttle through a whole match.

    points : every 3D candidate (several per frame allowed), left-stream frames.
    fps : left-stream frame rate.   n_frames : frames in the stream (0 .. n_frames - 1).
    rays : the single-camera sightings (optional, ``stereo.detection_rays``).
    Drives :class:`ShuttleTracker` frame by frame and segments the tracks into shots.
    """
    feed = TrackerFeed(fps, config)
    feed.add(points, max(int(n_frames), int(points.frame.max()) + 1 if len(points) else 0) - 1,
             rays)
    return feed.finish(n_frames)


class TrackerFeed:
    """Feeds a :class:`ShuttleTracker` with the 3D candidates batch by batch, as the
    pipeline matches them, so tracking runs while the next frames are being detected.
    ``add(points, last_frame, rays)``: every frame up to last_frame is complete (frames with
    no candidate count as empty). The result equals :func:`track_points` on all of them."""

    def __init__(self, fps: float, config: TrackerConfig = TrackerConfig()) -> None:
        self.tracker = ShuttleTracker(fps, config)
        self.next_frame = 0
        self._handed_out = 0  # committed parts already given by take_committed

    def add(self, points: Points3D, last_frame: int, rays: Rays | None = None) -> None:
        pts = points.select(np.argsort(points.frame, kind="stable"))
        span = np.arange(self.next_frame, int(last_frame) + 2)
        starts = np.searchsorted(np.asarray(pts.frame, int), span).tolist()
        if rays is not None:
            rays = rays.select(np.argsort(rays.frame, kind="stable"))
            ray_starts = np.searchsorted(np.asarray(rays.frame, int), span).tolist()
        for k, f in enumerate(span[:-1].tolist()):  # each frame's rows: a slice (views)
            frame_rays = (None if rays is None
                          else rays.select(slice(ray_starts[k], ray_starts[k + 1])))
            self.tracker.update(f, pts.select(slice(starts[k], starts[k + 1])), frame_rays)
        self.next_frame = max(self.next_frame, int(last_frame) + 1)

    def take_provisional(self) -> list[TrackingResult]:
        """The rallies that came to rest (or were lost at the floor) since the last call, as
        far as they are known (:meth:`ShuttleTracker.provisional_rallies`), before they are
        committed."""
        return self.tracker.provisional_rallies(self.next_frame - 1)

    def take_committed(self) -> list[TrackingResult]:
        """The rallies committed since the last call (segmented for good while the match
        goes on), for a consumer that calls them live; ``finish`` still returns them all."""
        parts = self.tracker.committed_results(self._handed_out)
        self._handed_out += len(parts)
        return parts

    def finish(self, n_frames: int) -> TrackingResult:
        """Step through the remaining frames up to n_frames - 1 and close the tracks."""
        self.add(Points3D.empty(), int(n_frames) - 1)
        return self.tracker.finish()


# --- segmentation into rallies and shots ----------------------------------------------------


@dataclass
class _Flight:
    """A shot under construction: rows (frame, state, point index) and how it ended."""

    rows: list[_Row]
    end: str


def _rows_still(rows: list[_Row], store: dict, fps: float, cfg: TrackerConfig) -> bool:
    """The measured points of these rows stay low and move slower than still_speed_mps:
    the displacement between the means of the first and the last third, over the time
    between them (robust to the depth noise that makes filtered speeds jitter)."""
    m = [r for r in rows if r.point >= 0]
    if len(m) < 6:
        return False
    # the median height is below still_height_m only if at least half of the points are
    # (the lower middle one is): a flight's rows fail here before any array is formed
    low = sum(1 for r in m if store[r.point][1][2] < cfg.still_height_m)
    if low < (len(m) + 1) // 2:
        return False
    xyz = np.array([store[r.point][1] for r in m])
    t = np.array([r.frame for r in m], float) / fps
    k = len(m) // 3
    dt_s = t[-k:].mean() - t[:k].mean()
    moved = np.linalg.norm(xyz[-k:].mean(axis=0) - xyz[:k].mean(axis=0))
    return bool(np.median(xyz[:, 2]) < cfg.still_height_m and moved < cfg.still_speed_mps * dt_s)


def _is_still(seg: _Segment, store: dict, fps: float, cfg: TrackerConfig) -> bool:
    return _rows_still(seg.rows, store, fps, cfg)


def _max_speed(seg: _Segment) -> float:
    # np.linalg.norm of a vector is sqrt(v.dot(v)); called directly, without its checks
    return float(max(math.sqrt(v.dot(v)) for v in (r.x[3:] for r in seg.rows)))


def _continues(a: _Segment, b: _Segment, store: dict, fps: float, cfg: TrackerConfig) -> bool:
    """True when a's filter, run on, accepts b's first few measured points (no hit between).

    One point is not enough: just after a hit the shuttle has barely left the old path.
    """
    last = a.rows[-1]
    kf = _DragEKF(cfg)
    kf.x, kf.P = last.x.reshape(6, 1).copy(), last.P.copy()
    frame = last.frame
    checked = 0
    for row in b.rows:
        if row.point < 0 or row.frame <= frame:
            continue
        for _ in range(row.frame - frame):
            kf.predict_dt(1.0 / fps)
        frame = row.frame
        xyz, cov = store[row.point][1], store[row.point][2]
        R = measurement_cov(cov, cfg)
        y = xyz - kf.x[:3, 0]
        if float(y @ np.linalg.solve(kf.P[:3, :3] + R, y)) > cfg.gate_chi2:
            return False
        kf.update_point(xyz, R)
        checked += 1
        if checked >= cfg.init_frames:
            break
    return checked > 0


def _one_flight_across(a: _Segment, b: _Segment, store: dict, fps: float,
                       cfg: TrackerConfig) -> bool:
    """b is a's flight seen again after a gap longer than max_coast_s (out of the picture
    above the cameras, behind a player): a's last and b's first flight_check_s of
    triangulated points lie on one drag flight (:func:`_one_flight`)."""
    ta, xa, ca = _measured(a.rows, store, sightings=False)
    tb, xb, cb = _measured(b.rows, store, sightings=False)
    if not len(ta) or not len(tb) or tb[0] - ta[-1] <= cfg.max_coast_s * fps:
        return False
    span = cfg.flight_check_s * fps
    near_a, near_b = ta >= ta[-1] - span, tb <= tb[0] + span
    if near_a.sum() < cfg.init_frames or near_b.sum() < cfg.init_frames:
        return False
    t = np.concatenate([ta[near_a], tb[near_b]])
    state0 = next(r.x for r in a.rows if r.frame == int(t[0]))
    return _one_flight(t, np.concatenate([xa[near_a], xb[near_b]]),
                       np.concatenate([ca[near_a], cb[near_b]]), state0, fps, cfg)


@functools.lru_cache(maxsize=256)
def _chi2_999(dof: int) -> float:
    """99.9 % quantile of chi-square with dof degrees of freedom."""
    return float(chi2.ppf(0.999, dof))


def _one_flight(t_frames, xyz_m, cov_m2, state0, fps: float, cfg: TrackerConfig,
                iterations: int = 5) -> bool:
    """Measured points lie on one drag flight: the least-squares chi-square, for the nominal
    or an extreme terminal speed, within the 99.9 % quantile of its degrees of freedom
    (at most ``iterations`` Levenberg-Marquardt steps from state0 each)."""
    limit = _chi2_999(3 * len(t_frames) - 6)
    W = np.linalg.inv(measurement_cov(cov_m2, cfg))  # the same for every terminal speed
    lo, hi = flight.TERMINAL_SPEED_BOUNDS_MPS
    for vt in (cfg.terminal_speed_mps, lo, hi):
        model = _model_with_terminal_speed(cfg, vt)
        c = _fit_flight_weighted(t_frames, xyz_m, W, t_frames[0], state0, fps, model,
                                 iterations)[1]
        if c <= limit:
            return True
    return False


def _is_flight(seg: _Segment, store: dict, fps: float, cfg: TrackerConfig) -> bool:
    """A shuttle flight (not a hand, head or racket): fast enough somewhere, and its first
    flight_check_s of points on one drag flight (a player's body does not fall like one).
    The first point or two may belong to the flight before a hit: then they are dropped."""
    if _max_speed(seg) < cfg.min_flight_speed_mps:
        return False
    moved = _image_motion_px(seg.rows, store)  # [left, right], NaN where not known
    known = moved[np.isfinite(moved)]
    if len(known) and known.max() < cfg.min_image_motion_px:
        return False
    if len(known) == 2 and known.min() < cfg.min_image_motion_each_px:
        return False
    # a single camera's sightings carry a flight on, they do not make one: only the
    # triangulated points decide which tracks are flights (also in _solid, _drop_lone_glimpses)
    t, xyz, cov = _measured(seg.rows, store, sightings=False)
    if np.all(xyz[:, 2] < cfg.skim_height_m) and t[-1] - t[0] > cfg.max_skim_s * fps:
        return False
    states = {r.frame: r.x for r in seg.rows}
    span = cfg.flight_check_s * fps
    for k0 in range(min(3, len(t))):
        window = (t >= t[k0]) & (t <= t[k0] + span)
        if window.sum() < cfg.init_frames:
            window = t >= t[k0]
        if window.sum() < 3:
            return False
        if _on_one_flight(t[window], xyz[window], cov[window], states[int(t[k0])], fps, cfg):
            seg.rows = [r for r in seg.rows if r.frame >= t[k0]]
            return True
    # just after a hit the blob may merge with the racket or the hitter for a tenth of a
    # second (points centimetres off): a long track whose next flight_check_s lies on one
    # drag flight is a flight too (its first points are kept: the shot's fit weighs them)
    later = (t >= t[0] + span) & (t <= t[0] + 2 * span)
    if t[-1] - t[0] >= 3 * span and later.sum() >= cfg.init_frames:
        first = int(t[later][0])
        return _on_one_flight(t[later], xyz[later], cov[later], states[first], fps, cfg)
    return False


def _on_one_flight(t_frames, xyz_m, cov_m2, state0, fps: float, cfg: TrackerConfig) -> bool:
    """:func:`_one_flight` with the settling steps, from the track's state at the first
    point and, if that fails, from a ballistic line through the first points: a track's
    first state has the velocity of its first two points, metres per second (on a short
    baseline tens of them) off, which the steps may not walk back."""
    if _one_flight(t_frames, xyz_m, cov_m2, state0, fps, cfg, iterations=_SETTLE_ITERATIONS):
        return True
    start = _ballistic_start(t_frames, xyz_m, cov_m2, fps, cfg)
    return _one_flight(t_frames, xyz_m, cov_m2, start, fps, cfg, iterations=_SETTLE_ITERATIONS)


def _ballistic_start(t_frames, xyz_m, cov_m2, fps: float, cfg: TrackerConfig,
                     max_points: int = 12) -> np.ndarray:
    """(6,) position and velocity at t_frames[0] of the weighted least-squares parabola under
    gravity alone, x = p + v tau + g tau^2 / 2, through the first max_points points: a start
    for the drag fit that no single point's depth error throws far off."""
    k = min(len(t_frames), max_points)
    tau = (np.asarray(t_frames[:k], float) - t_frames[0]) / fps
    W = np.linalg.inv(measurement_cov(cov_m2[:k], cfg))
    N, b = _line_normal_equations(tau, W, xyz_m[:k] - 0.5 * np.outer(tau**2, flight.GRAVITY))
    try:
        return np.linalg.solve(N, b)
    except np.linalg.LinAlgError:
        return np.r_[xyz_m[0], 0.0, 0.0, 0.0]


def _line_normal_equations(tau: np.ndarray, W: np.ndarray, y: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations (6, 6), (6,) of the weighted least-squares line y = p + v tau through
    points y (K, 3) at times tau (K,) with weights W (K, 3, 3), unknowns (p, v)."""
    n_pp, n_pv, n_vv = W.sum(0), np.einsum("k,kij->ij", tau, W), np.einsum("k,kij->ij", tau**2, W)
    b = np.r_[np.einsum("kij,kj->i", W, y), np.einsum("k,kij,kj->i", tau, W, y)]
    return np.block([[n_pp, n_pv], [n_pv, n_vv]]), b


def _image_motion_px(rows: list[_Row], store: dict) -> np.ndarray:
    """How far a track's triangulated points move in each camera's image: the diagonal of
    their pixels' bounding box, (2,) [left, right] (NaN where a camera's pixels are not
    known)."""
    ids = [r.point for r in rows if r.point >= 0 and not r.sighting]
    moved = np.full(2, np.nan)
    for k, column in enumerate((3, 4)):  # the store's uv_left, uv_right
        uv = np.array([store[i][column] for i in ids], float).reshape(-1, 2)
        if len(uv) and np.isfinite(uv).all():
            moved[k] = float(np.hypot(*np.ptp(uv, axis=0)))
    return moved


def _measured_frames(seg: _Segment) -> set[int]:
    """Frames of the segment's triangulated points."""
    return {r.frame for r in seg.rows if r.point >= 0 and not r.sighting}


def _select_flights(segments: list[_Segment], store: dict, fps: float,
                    cfg: TrackerConfig) -> tuple[list[_Segment], list[_Segment]]:
    """Shuttle flights (overlaps resolved in favour of the longer track) and still segments."""
    stills = [s for s in segments if _is_still(s, store, fps, cfg)]
    flights = [s for s in segments
               if s not in stills and _is_flight(s, store, fps, cfg)]
    kept: list[_Segment] = []
    taken: set[int] = set()
    for seg in sorted(flights, key=lambda s: -s.n_measured):
        mine = _measured_frames(seg)
        shared = mine & taken
        if len(shared) > 0.5 * len(mine):
            continue
        if shared:  # trim the frames a longer track already explains
            seg.rows = [r for r in seg.rows if r.frame not in shared]
            while seg.rows and seg.rows[-1].point < 0:
                seg.rows.pop()
            while seg.rows and seg.rows[0].point < 0:
                seg.rows.pop(0)
        if seg.rows:
            kept.append(seg)
            taken |= _measured_frames(seg)
    kept.sort(key=lambda s: s.rows[0].frame)
    solid = {id(s) for s in kept if _solid(s, store, fps, cfg)}  # judged once, kept after
    flights = _absorb_flight_starts(kept, solid, store, fps, cfg)
    flights = _absorb_flight_ends(flights, solid, store, fps, cfg)
    return _drop_lone_glimpses(flights, solid, store, fps, cfg), stills


def _absorb_flight_starts(flights: list[_Segment], solid: set[int], store: dict, fps: float,
                          cfg: TrackerConfig) -> list[_Segment]:
    """A glimpse (too short to stand alone) that ends within max_coast_s before a solid
    flight starts, and that one drag flight fits together with that flight's first
    flight_check_s (its first point or two may be something else), is that flight's start:
    just after a hit the tracker often takes a point of the racket or the hitter's body,
    loses the shuttle and finds it again a few frames later."""
    out = []
    for seg in flights:
        if id(seg) in solid:
            out.append(seg)
            continue
        end = _last_triangulated(seg).frame
        later = [o for o in flights if id(o) in solid
                 and 0 < o.rows[0].frame - end <= cfg.max_coast_s * fps]
        nxt = min(later, key=lambda o: o.rows[0].frame, default=None)
        first = None if nxt is None else _start_of(seg, nxt, store, fps, cfg)
        if first is None:
            out.append(seg)
            continue
        nxt.rows[:0] = [r for r in seg.rows if first <= r.frame < nxt.rows[0].frame]
        nxt.n_measured = sum(r.point >= 0 for r in nxt.rows)
    return out


def _absorb_flight_ends(flights: list[_Segment], solid: set[int], store: dict, fps: float,
                        cfg: TrackerConfig) -> list[_Segment]:
    """A glimpse (too short to stand alone) that starts within max_coast_s after a solid
    flight's last point, and whose points from its first few on lie on one drag flight
    with that flight's last flight_check_s, is that flight's end (its first points left
    out): on a short baseline the shuttle passing a player pairs, for a few frames, with
    something at a depth a metre off; the track takes them, is lost, and a new track starts
    from them and finds the shuttle again (the landing bench's binocular rally lost that
    way 1.47 m up, once the background learnt the frame over its gain)."""
    out: list[_Segment] = []
    for seg in flights:
        start = seg.rows[0].frame
        before = [o for o in out if id(o) in solid
                  and 0 < start - _last_triangulated(o).frame <= cfg.max_coast_s * fps]
        prev = max(before, key=lambda o: o.rows[-1].frame, default=None)
        first = None if prev is None or id(seg) in solid else _end_of(prev, seg, store, fps,
                                                                       cfg)
        if first is None:
            out.append(seg)
            continue
        prev.rows += [r for r in seg.rows if r.frame >= first and r.frame > prev.rows[-1].frame]
        prev.n_measured = sum(r.point >= 0 for r in prev.rows)
    return out


def _end_of(flight_seg: _Segment, glimpse: _Segment, store: dict, fps: float,
            cfg: TrackerConfig, max_skipped: int = 6) -> int | None:
    """The frame from which the glimpse's triangulated points (over flight_check_s) and the
    flight's last flight_check_s lie on one drag flight (up to max_skipped of the glimpse's
    first points left out), or None."""
    tf, xf, cf = _measured(flight_seg.rows, store, sightings=False)
    tg, xg, cg = _measured(glimpse.rows, store, sightings=False)
    span = cfg.flight_check_s * fps
    near = tf >= tf[-1] - span
    if near.sum() < cfg.init_frames:
        return None
    state0 = next(r.x for r in flight_seg.rows if r.frame == int(tf[near][0]))
    for k0 in range(min(max_skipped + 1, len(tg) - cfg.init_frames + 1)):
        part = (tg >= tg[k0]) & (tg <= tg[k0] + span)
        t = np.concatenate([tf[near], tg[part]])
        if _one_flight(t, np.concatenate([xf[near], xg[part]]),
                       np.concatenate([cf[near], cg[part]]), state0, fps, cfg):
            return int(tg[k0])
    return None


def _start_of(glimpse: _Segment, flight_seg: _Segment, store: dict, fps: float,
              cfg: TrackerConfig) -> int | None:
    """The frame from which the glimpse's triangulated points and the flight's first
    flight_check_s lie on one drag flight (the glimpse's first point or two may be left
    out, as in _is_flight), or None."""
    tg, xg, cg = _measured(glimpse.rows, store, sightings=False)
    tf, xf, cf = _measured(flight_seg.rows, store, sightings=False)
    near = tf <= tf[0] + cfg.flight_check_s * fps
    states = {r.frame: r.x for r in glimpse.rows}
    for k0 in range(min(3, len(tg) - 2)):
        t = np.concatenate([tg[k0:], tf[near]])
        if _one_flight(t, np.concatenate([xg[k0:], xf[near]]),
                       np.concatenate([cg[k0:], cf[near]]), states[int(tg[k0])], fps, cfg):
            return int(tg[k0])
    return None


def _solid(seg: _Segment, store: dict, fps: float, cfg: TrackerConfig) -> bool:
    """Long enough to count as a flight on its own (see _drop_lone_glimpses), and not a
    slow straight motion: tracks the filter finds slow must be longer (min_slow_flight_s),
    and no track that a straight line at slow_flight_speed_mps or less explains counts
    (:func:`_slow_motion_fits`): a hand or a racket moving about, which on a short
    baseline's depth noise seems to fly at several m/s; a slow flight long enough to stand
    alone bends under gravity. A track whose heights span more than body_height_span_m is
    no such motion."""
    n = len(_measured_frames(seg))
    if n < cfg.min_flight_s * fps:
        return False
    if n < cfg.min_slow_flight_s * fps and _max_speed(seg) < cfg.slow_flight_speed_mps:
        return False
    t, xyz, cov = _measured(seg.rows, store, sightings=False)
    low, high = np.quantile(xyz[:, 2], [0.1, 0.9])  # n > 0 points, checked above
    if high - low > cfg.body_height_span_m:  # falls (or climbs) farther than a body moves
        return True
    return not _slow_motion_fits(t / fps, xyz, measurement_cov(cov, cfg),
                                 cfg.slow_flight_speed_mps)


def _slow_motion_fits(t_s: np.ndarray, xyz_m: np.ndarray, cov_m2: np.ndarray,
                      max_speed_mps: float) -> bool:
    """Points (K, 3) at times t_s (K,) with covariances (K, 3, 3) lie on a straight line
    travelled at no more than max_speed_mps: the weighted least-squares chi-square with the
    speed so bounded is within the 99.9 % quantile of its 3K - 6 degrees of freedom.

    The line x = p + v (t - mean t) is linear in (p, v); profiling out p leaves
    chi2(v) = chi2_min + (v - v_hat)' F (v - v_hat), minimised over |v| <= max_speed_mps
    by the trust-region secular equation (Nocedal & Wright 4.3)."""
    if len(t_s) < 3:
        return True
    W = np.linalg.inv(cov_m2)
    tau = t_s - t_s.mean()
    N, b = _line_normal_equations(tau, W, xyz_m)
    theta = np.linalg.solve(N, b)
    res = xyz_m - theta[:3] - tau[:, None] * theta[3:]
    chi2_min = float(np.einsum("ki,kij,kj->", res, W, res))
    fisher = N[3:, 3:] - N[3:, :3] @ np.linalg.solve(N[:3, :3], N[:3, 3:])
    lam, q = np.linalg.eigh(fisher)
    u = q.T @ theta[3:]
    if np.linalg.norm(u) > max_speed_mps:
        def excess(mu: float) -> float:
            return float(np.linalg.norm(lam * u / (lam + mu))) - max_speed_mps
        hi = 1.0
        while excess(hi) > 0:
            hi *= 10.0
        mu = brentq(excess, 0.0, hi)
        chi2_min += float(np.sum(lam * (u - lam * u / (lam + mu)) ** 2))
    return chi2_min <= _chi2_999(3 * len(t_s) - 6)


def _drop_lone_glimpses(flights: list[_Segment], solid: set[int], store: dict, fps: float,
                        cfg: TrackerConfig) -> list[_Segment]:
    """Drop short tracks that no longer flight adjoins (ends within max_coast_s of it, where
    the shuttle could have got to in the gap), or that sit between two flights which meet
    each other (also across a long gap: _one_flight_across): a few points of a hand, a head
    or a racket fit a drag flight as well as a shuttle's. ``solid``: the ids of the flights
    that stand alone (:func:`_solid`)."""
    strong = [s for s in flights if id(s) in solid]
    reach = cfg.max_coast_s * fps

    def meets(end: _Row, start: _Row) -> bool:
        # the shuttle cannot jump: from one track's end to the other's start it covers at
        # most both speeds times the gap (a hit in between), plus the filters' slack
        gap_frames = start.frame - end.frame
        if not 0 <= gap_frames <= reach:
            return False
        speeds = np.linalg.norm(end.x[3:]) + np.linalg.norm(start.x[3:])
        reach_m = speeds * max(gap_frames, 1) / fps + cfg.meet_slack_m
        return bool(np.linalg.norm(start.x[:3] - end.x[:3]) <= reach_m)

    def adjoins(seg: _Segment) -> bool:
        return any(meets(_last_triangulated(o), seg.rows[0])
                   or meets(_last_triangulated(seg), o.rows[0]) for o in strong)

    def bridged(seg: _Segment) -> bool:
        # the strong flights before and after it meet each other: one hit explains the
        # gap, so the glimpse is something else (a racket, a hand near the hitter)
        before = [o for o in strong if o.rows[-1].frame <= seg.rows[0].frame]
        after = [o for o in strong if o.rows[0].frame >= seg.rows[-1].frame]
        if not before or not after:
            return False
        a = max(before, key=lambda o: o.rows[-1].frame)
        b = min(after, key=lambda o: o.rows[0].frame)
        return meets(_last_triangulated(a), b.rows[0]) or _one_flight_across(a, b, store,
                                                                              fps, cfg)

    return [s for s in flights if s in strong or (adjoins(s) and not bridged(s))]


def _last_triangulated(seg: _Segment) -> _Row:
    """The segment's last row with a triangulated point (its last row if it has none)."""
    return next((r for r in reversed(seg.rows) if r.point >= 0 and not r.sighting),
                seg.rows[-1])


def _rally_over(rallies: list[list[_Flight]], k: int, gap_passed: int) -> bool:
    """Nothing later can carry on rally k of ``rallies`` (the rallies up to a horizon): its
    shuttle came to rest; or it was lost and the grouping started a new rally after it
    (the next flight was not its hit), or it ended before ``gap_passed`` with no flight
    since (rally_gap_s: any later one is a new rally)."""
    end = rallies[k][-1]
    if end.end == "still":
        return True
    return end.end == "lost" and (k + 1 < len(rallies) or end.rows[-1].frame < gap_passed)


def _rest_after(seg: _Segment, stills: list[_Segment], flights: list[_Segment], store: dict,
                fps: float, cfg: TrackerConfig):
    """The still segment where this flight came to rest: it starts soon after, close by,
    and no solid flight starts in between (then the shuttle was hit on, low, and the still
    thing is something else: a shoe, a racket head near the floor)."""
    end = seg.rows[-1]
    for st in stills:
        first = st.rows[0]
        dt_s = (first.frame - end.frame) / fps
        close = np.linalg.norm(first.x[:3] - end.x[:3]) < 1.0
        if not (-cfg.max_coast_s <= dt_s <= _REST_AFTER_S and close):
            continue
        if any(o is not seg and end.frame < o.rows[0].frame <= first.frame
               and _solid(o, store, fps, cfg) for o in flights):
            continue
        stills.remove(st)  # a rest ends one flight only
        return st
    return None


def _group_rallies(
    segments: list[_Segment], store: dict, fps: float, cfg: TrackerConfig
) -> list[list[_Flight]]:
    """Rallies as lists of flights (shots), in time order."""
    flights, stills = _select_flights(segments, store, fps, cfg)
    rallies: list[list[_Flight]] = []
    prev: _Segment | None = None
    prev_still = False
    rest_until = -1
    for seg in flights:
        if seg.rows[0].frame <= rest_until:  # jitter of the shuttle at rest, not a flight
            continue
        gap_s = (seg.rows[0].frame - prev.rows[-1].frame) / fps if prev else np.inf
        new_rally = prev is None or prev_still or gap_s > cfg.rally_gap_s
        same_flight = not new_rally and (_continues(prev, seg, store, fps, cfg)
                                         or _one_flight_across(prev, seg, store, fps, cfg))
        if not new_rally and not same_flight:
            new_rally = _landed_before(rallies[-1][-1], seg, store, fps, cfg)
        if new_rally:
            if not _solid(seg, store, fps, cfg):
                # a glimpse adjoins only what comes after it: a server's hand or racket
                # before the serve, a player after the landing; a rally starts with a flight
                continue
            rallies.append([_Flight(list(seg.rows), seg.end)])
        elif same_flight:
            rallies[-1][-1].rows.extend(r for r in seg.rows if r.frame > prev.rows[-1].frame)
            rallies[-1][-1].end = seg.end
        else:
            rallies[-1][-1].end = "hit"
            rallies[-1].append(_Flight(list(seg.rows), seg.end))
        prev, prev_still = seg, seg.end == "still"
        rest = _rest_after(seg, stills, flights, store, fps, cfg)
        if rest is not None:  # the landing: it came to rest
            last = rallies[-1][-1]
            last.rows.extend(r for r in rest.rows if r.frame > last.rows[-1].frame)
            last.end = "still"
            prev, prev_still = rest, True
            rest_until = rest.rows[-1].frame
    return rallies


def _landed_before(a: _Flight, b: _Segment, store: dict, fps: float, cfg: TrackerConfig
                   ) -> bool:
    """a's shuttle was on the floor before anything could have hit it on to b: a's path, run
    on from its last row, takes the blob centroid below the floor within max_coast_s (b may
    start before that), and the two fitted flights come closest (:func:`_hit_between`)
    more than a frame after that, or never within hit_reach_m of each other (the rally
    ended unseen: the shuttle landed out of sight or lying still too briefly to be seen
    still, and what followed was not its hit). Not when b was high up meanwhile
    (:func:`_high_up_meanwhile`)."""
    # a few points of a player's hand after a landing also fall to the floor: only an
    # established flight is known to have come down (its own rally row would be a call)
    if len(_measured_frames(a)) < cfg.landed_min_points:
        return False
    last = a.rows[-1]
    # only a flight lost close to the floor (within max_coast_s of reaching it) is known to
    # have come down: one lost higher up may have been hit, unseen, before it got there
    grid = np.arange(last.frame, last.frame + np.floor(cfg.max_coast_s * fps) + 1)
    with np.errstate(all="ignore"):
        z = _curve(last.x, float(last.frame), grid, fps, cfg)[0, :, 2]
    below = np.flatnonzero(z <= 0.0)
    if not len(below):
        return False
    if _high_up_meanwhile(a, b, store, fps, cfg):
        return False
    hit_frame, _, _, gap_m = _hit_between(a, _Flight(list(b.rows), b.end), store, fps, cfg)
    return bool(hit_frame > grid[below[0]] + 1.0 or gap_m > cfg.hit_reach_m)


def _high_up_meanwhile(a: _Flight, b: _Segment, store: dict, fps: float, cfg: TrackerConfig
                       ) -> bool:
    """b, first seen within max_coast_s of a's last point and followed at least as long as a,
    was above ``landed_overlap_z_m`` at that point (its first points' drag flight, run back
    to that frame): a shuttle coming down to the floor and one metres up at once are not
    one shuttle, so a (the shorter) is not the shuttle landing."""
    last = float(a.rows[-1].frame)
    tb, xb, cb = _measured(b.rows, store, sightings=False)
    if len(tb) < max(len(_measured_frames(a)), 3) or tb[0] - last > cfg.max_coast_s * fps:
        return False
    k = min(len(tb), cfg.hit_window_frames)
    state0 = next(r.x for r in b.rows if r.frame == tb[0])
    state, chi2 = fit_flight(tb[:k], xb[:k], cb[:k], tb[0], state0, fps, cfg)
    if not np.isfinite(chi2):
        return False
    with np.errstate(all="ignore"):
        z = _curve(state, tb[0], np.array([last]), fps, cfg)[0, 0, 2]
    return bool(z > cfg.landed_overlap_z_m)


def _measured(rows: list[_Row], store: dict, sightings: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames (K,), points (K, 3) and covariances (K, 3, 3) of the measured rows (without
    single-camera sightings if ``sightings`` is False)."""
    m = [r for r in rows if r.point >= 0 and (sightings or not r.sighting)]
    t = np.array([r.frame for r in m], float)
    xyz = np.array([store[r.point][1] for r in m]).reshape(-1, 3)
    cov = np.array([store[r.point][2] for r in m]).reshape(-1, 3, 3)
    return t, xyz, cov


def _curve(states: np.ndarray, t0: float, t: np.ndarray, fps: float, cfg: TrackerConfig):
    """(M, K, 6) states of the flights through (M, 6) ``states`` at frame t0, at frames t."""
    states = np.ascontiguousarray(states, float).reshape(-1, 6)
    t = np.ascontiguousarray(t, float).reshape(-1)
    out = np.empty((len(states), len(t), 6))
    _curve_kernel(states, float(t0), t, float(fps), _model(cfg), out)
    return out


def fit_flight(
    t_frames: np.ndarray,
    xyz_m: np.ndarray,
    cov_m2: np.ndarray,
    t_ref: float,
    state0: np.ndarray,
    fps: float,
    cfg: TrackerConfig = TrackerConfig(),
    iterations: int = 5,
) -> tuple[np.ndarray, float]:
    """Weighted least-squares drag flight through measured points (Gauss-Newton).

    t_frames : (K,) frames.  xyz_m : (K, 3).  cov_m2 : (K, 3, 3).  t_ref : frame at which the
    state is estimated.  state0 : (6,) start [position m, velocity m/s] at t_ref.
    Returns the (6,) state at t_ref and the chi-square of the fit (sum of Mahalanobis^2).
    """
    W = np.linalg.inv(measurement_cov(cov_m2, cfg))
    return _fit_flight_weighted(t_frames, xyz_m, W, t_ref, state0, fps, _model(cfg), iterations)


def _fit_flight_weighted(t_frames, xyz_m, W, t_ref, state0, fps, model, iterations=5):
    """:func:`fit_flight` with the (K, 3, 3) weights W (inverse measurement covariances,
    1/m^2) and the motion model's constants (see :func:`_model`) given."""
    x, c = _levenberg_marquardt_flight(
        np.ascontiguousarray(t_frames, float).reshape(-1),
        np.ascontiguousarray(xyz_m, float).reshape(-1, 3),
        np.ascontiguousarray(W, float).reshape(-1, 3, 3), float(t_ref),
        np.array(state0, float).reshape(6), float(fps), model, _JACOBIAN_EPS, int(iterations))
    return x, float(c)


@numba.njit(cache=True)
def _flight_residuals_and_jacobian(x, t_frames, xyz_m, t_ref, fps, model, eps):
    """Residuals r (K, 3), m, of the points xyz_m (K, 3) at frames t_frames (K,) from the
    flight through the state x (6,) at frame t_ref, and the Jacobian J (K, 3, 6) of the
    flight's positions d p / d x (forward differences with steps eps (6,)). The state and
    its 6 perturbations are propagated together."""
    states = _perturbed_states(x, eps, False)
    k_pts = t_frames.shape[0]
    out = np.empty((7, k_pts, 6))
    _curve_kernel(states, t_ref, t_frames, fps, model, out)
    res = np.empty((k_pts, 3))
    jac = np.empty((k_pts, 3, 6))
    for k in range(k_pts):
        for a in range(3):
            res[k, a] = xyz_m[k, a] - out[0, k, a]
            for j in range(6):
                jac[k, a, j] = (out[1 + j, k, a] - out[0, k, a]) / eps[j]
    return res, jac


@numba.njit(cache=True)
def _weighted_cost(res, W):
    """Chi-square sum_k r_k^T W_k r_k of residuals res (K, 3) under weights W (K, 3, 3)
    (inf when a residual is not finite: a diverged trial flight)."""
    if not np.all(np.isfinite(res)):
        return np.inf
    c = 0.0
    for k in range(res.shape[0]):
        for a in range(3):
            for b in range(3):
                c += res[k, a] * W[k, a, b] * res[k, b]
    return c


@numba.njit(cache=True)
def _normal_equations(jac, W, res):
    """A = sum_k J_k^T W_k J_k (6, 6) and b = sum_k J_k^T W_k r_k (6,) from the Jacobian
    jac (K, 3, 6), weights W (K, 3, 3) and residuals res (K, 3)."""
    A = np.zeros((6, 6))
    b = np.zeros(6)
    wj = np.empty((3, 6))
    wr = np.empty(3)
    for k in range(jac.shape[0]):
        for a in range(3):
            wr[a] = 0.0
            for j in range(6):
                wj[a, j] = 0.0
            for c in range(3):
                wr[a] += W[k, a, c] * res[k, c]
                for j in range(6):
                    wj[a, j] += W[k, a, c] * jac[k, c, j]
        for i in range(6):
            for a in range(3):
                b[i] += jac[k, a, i] * wr[a]
                for j in range(6):
                    A[i, j] += jac[k, a, i] * wj[a, j]
    return A, b


@numba.njit(cache=True)
def _levenberg_marquardt_flight(t_frames, xyz_m, W, t_ref, state0, fps, model, eps,
                                iterations):
    """The drag flight (state (6,) at frame t_ref) through the points xyz_m (K, 3) at frames
    t_frames (K,) with weights W (K, 3, 3): at most ``iterations`` Levenberg-Marquardt steps
    from state0 (6,), damped when a step does not pay. Returns the state and its chi-square."""
    x = state0.copy()
    res, jac = _flight_residuals_and_jacobian(x, t_frames, xyz_m, t_ref, fps, model, eps)
    c, lam = _weighted_cost(res, W), 1e-6
    for _ in range(iterations):
        A, b = _normal_equations(jac, W, res)
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            break
        damped = A.copy()
        for i in range(6):
            damped[i, i] += lam * (A[i, i] + 1e-12)
        step = np.linalg.solve(damped, b)
        x_new = x + step
        res_new, jac_new = _flight_residuals_and_jacobian(x_new, t_frames, xyz_m, t_ref, fps,
                                                          model, eps)
        c_new = _weighted_cost(res_new, W)
        if c_new < c:
            x, res, jac, c, lam = x_new, res_new, jac_new, c_new, lam * 0.1
            if np.all(np.abs(step[:3]) < 1e-5):
                break
        else:
            lam *= 10.0
    return x, c


def _hit_between(
    a: _Flight, b: _Flight, store: dict, fps: float, cfg: TrackerConfig
) -> tuple[float, np.ndarray, int, float]:
    """Fractional hit frame, hit position, the first frame of the new flight and how far
    apart (metres) the two fitted curves are there (NaN if not fitted).

    The measured points around the break are re-split where two drag flights fit best; the
    hit is where the two fitted curves come closest in time between their points.
    """
    w = cfg.hit_window_frames
    ta, xa, ca = _measured(a.rows, store)
    tb, xb, cb = _measured(b.rows, store)
    # the last w measured points of a and the first w of b, close in time (a flight may span
    # a long gap): within w frames plus max_coast_s of the break, as a flight often coasts
    # unseen just before a low hit (before, with only the points within w frames, one such
    # flight kept a single point and its hit was taken for a landing)
    span = w + cfg.max_coast_s * fps
    near_a = (np.arange(len(ta)) >= len(ta) - w) & (ta > ta[-1] - span)
    near_b = (np.arange(len(tb)) < w) & (tb < tb[0] + span)
    ta, xa, ca, tb, xb, cb = ta[near_a], xa[near_a], ca[near_a], tb[near_b], xb[near_b], cb[near_b]
    t = np.concatenate([ta, tb])
    xyz = np.concatenate([xa, xb])
    cov = np.concatenate([ca, cb])
    states = {int(r.frame): r.x for r in a.rows + b.rows}
    boundary = len(ta)
    reach = cfg.hit_search_frames
    if tb[0] - ta[-1] > cfg.max_coast_s * fps:  # out of sight in between: keep the break
        reach = 0
    best = None
    for split in range(boundary - reach, boundary + reach + 1):
        if split < 3 or len(t) - split < 3:
            continue
        # both flights are referenced at their first point: integrating a fast shuttle
        # backwards in time diverges (the speed grows without bound)
        s1, c1 = fit_flight(t[:split], xyz[:split], cov[:split], t[0], states[int(t[0])],
                            fps, cfg)
        t2 = t[split]
        s2, c2 = fit_flight(t[split:], xyz[split:], cov[split:], t2, states[int(t2)], fps, cfg)
        if best is None or c1 + c2 < best[0]:
            best = (c1 + c2, split, s1, s2)
    if best is None or not np.isfinite(best[0]):  # too few points: the hit is at the break
        return float(tb[0]) - 0.5, xb[0], int(tb[0]), float("nan")
    _, split, s1, s2 = best
    t1, t2 = t[split - 1], t[split]
    # the search starts a frame before the old flight's last point: a point or two just
    # after the hit, while the shuttle leaves the racket slowly, often still fit the old
    # flight (then the curves meet before that point, not at it)
    # "closest" in the metric of the points' own errors there: a short baseline's depth error
    # (decimetres) must not outweigh what the cameras see across their rays (millimetres)
    near = slice(max(split - 3, 0), split + 3)
    metric = np.linalg.inv(np.mean(measurement_cov(cov[near], cfg), axis=0))
    hit, xyz_hit, gap_m = _closest_approach(s1, t[0], s2, t2, t1 - 1.5, t2 + 0.5, fps, cfg,
                                            metric)
    if reach == 0 and not gap_m <= cfg.hit_reach_m:
        # out of sight in between and the curves never meet: no hit joins them (a hand
        # followed before the serve, 1 s and 7 m from it). The new flight starts where it
        # was first seen; the curves' closest approach, run back 30 ms up a serve, had put
        # its hit 0.3-1.5 m below the floor.
        return float(tb[0]) - 0.5, xb[0], int(tb[0]), gap_m
    return hit, xyz_hit, int(t2), gap_m


def _closest_approach(s1, t_ref1, s2, t_ref2, lo, hi, fps, cfg, metric=None):
    """Frame in [lo, hi] where two flights come closest (coarse grid, then 0.02 frame), in
    the norm of ``metric`` (3, 3) (Euclidean if None): (frame, the mid-point of the two
    curves there, their distance there in metres; NaN if a curve diverged)."""
    metric = np.eye(3) if metric is None else metric
    best_t = lo
    for step in (1.0, 0.02):
        a, b = (lo, hi) if step == 1.0 else (max(lo, best_t - 1), min(hi, best_t + 1))
        grid = np.append(np.arange(a, b, step), b)
        with np.errstate(all="ignore"):
            p1 = _curve(s1, t_ref1, grid, fps, cfg)[0, :, :3]
            p2 = _curve(s2, t_ref2, grid, fps, cfg)[0, :, :3]
            diff = p1 - p2
            d = np.einsum("ki,ij,kj->k", diff, metric, diff)
        if not np.isfinite(d).any():
            return float(lo + 0.5), p1[0], float("nan")
        k = int(np.nanargmin(np.where(np.isfinite(d), d, np.nan)))
        best_t, best_xyz = float(grid[k]), 0.5 * (p1[k] + p2[k])
        gap_m = float(np.linalg.norm(p1[k] - p2[k]))
        if not np.all(np.isfinite(best_xyz)):
            best_xyz = p1[k] if np.all(np.isfinite(p1[k])) else p2[k]
    return best_t, best_xyz, gap_m


def _track_rows(rallies: list[list[_Flight]], store: dict, fps: float,
                first_rally: int = 0) -> Track:
    frames, xs, meas, uvl, uvr, xyzm, covm, rally, shot = ([] for _ in range(9))
    nan2, nan3, nan33 = np.full(2, np.nan), np.full(3, np.nan), np.full((3, 3), np.nan)
    for r_i, flights in enumerate(rallies, start=first_rally + 1):
        for s_i, fl in enumerate(flights, start=1):
            for row in fl.rows:
                frames.append(row.frame)
                xs.append(row.x)
                m = row.point >= 0
                _, xyz, cov, ul, ur = store[row.point] if m else (0, nan3, nan33, nan2, nan2)
                meas.append(m and not row.sighting)
                uvl.append(ul)
                uvr.append(ur)
                xyzm.append(xyz)
                covm.append(cov)
                rally.append(r_i)
                shot.append(s_i)
    if not frames:
        return Track.empty()
    x = np.array(xs)
    f = np.array(frames, int)
    return Track(f, f / fps, x[:, :3], x[:, 3:], np.array(meas, bool), np.array(uvl),
                 np.array(uvr), np.array(xyzm), np.array(covm), np.array(rally, int),
                 np.array(shot, int))


def _resplit(rows_a: list[_Row], rows_b: list[_Row], first_b: int):
    """Rows of two flights re-divided at frame first_b (b's rows win on shared frames)."""
    frames_a = {r.frame for r in rows_a if r.frame < first_b}
    frames_b = {r.frame for r in rows_b if r.frame >= first_b}
    new_a = [r for r in rows_a if r.frame < first_b]
    new_a += [r for r in rows_b if r.frame < first_b and r.frame not in frames_a]
    new_b = [r for r in rows_a if r.frame >= first_b and r.frame not in frames_b]
    new_b += [r for r in rows_b if r.frame >= first_b]
    return sorted(new_a, key=lambda r: r.frame), sorted(new_b, key=lambda r: r.frame)


def segment_tracks(
    segments: list[_Segment], store: dict, fps: float, cfg: TrackerConfig = TrackerConfig()
) -> TrackingResult:
    """Rallies and shots from the online tracker's segments (see the module docstring)."""
    return _rallies_result(_group_rallies(segments, store, fps, cfg), store, fps, cfg)


def _rallies_result(rallies: list[list[_Flight]], store: dict, fps: float, cfg: TrackerConfig,
                    first_rally: int = 0) -> TrackingResult:
    """Hits and shots of grouped rallies, numbered from first_rally + 1."""
    shot_rows = []
    for r_i, flights in enumerate(rallies, start=first_rally + 1):
        first = flights[0].rows[0]
        # a serve (or a rally seen first in mid-flight): the hit lies between the first
        # tracked frame and the one before
        hits = [(float(first.frame) - 0.5, first.x[:3].copy())]
        for k in range(1, len(flights)):
            a, b = flights[k - 1], flights[k]
            hit_frame, hit_xyz, new_first, _ = _hit_between(a, b, store, fps, cfg)
            a.rows, b.rows = _resplit(a.rows, b.rows, new_first)
            hits.append((hit_frame, hit_xyz))
        for s_i, (fl, (hf, hx)) in enumerate(zip(flights, hits, strict=True), start=1):
            if not fl.rows:
                continue
            shot_rows.append((r_i, s_i, fl.rows[0].frame, fl.rows[-1].frame, hf, hx, fl.end))
    track = _track_rows(rallies, store, fps, first_rally)
    if not shot_rows:
        return TrackingResult(track, Shots.empty())
    cols = list(zip(*shot_rows, strict=True))
    shots = Shots(np.array(cols[0], int), np.array(cols[1], int), np.array(cols[2], int),
                  np.array(cols[3], int), np.array(cols[4], float), np.array(cols[5]),
                  np.array(cols[6], dtype=object))
    return TrackingResult(track, shots)


def _concat_results(parts: list[TrackingResult]) -> TrackingResult:
    return TrackingResult(Track.concat([p.track for p in parts]),
                          Shots.concat([p.shots for p in parts]))
