"""``hawkeye bench landing``: first-landing accuracy and line-call reliability.

Two modes, both over the ``wide`` and ``binocular`` rigs of ``hawkeye.simulate.make_rig``:

1. 3D level (isolates the fit): rallies of physical flights (``hawkeye.flight``) from a
   serve on, sampled at 120 fps; each measured point is the blob centroid (cork minus
   ``flight.blob_offset_m()`` along the flight) plus noise drawn from the stereo
   triangulation covariance of that point for the rig (pixel noise ``sigma_px`` pushed
   through both cameras' projection Jacobians: the depth direction is the worst), missed
   detections, outliers, occlusion of the last frames before the floor and the shuttle
   lying still afterwards. ``line_calls.judge_match`` runs on the resulting Track/Shots.
2. End to end: rendered matches (``hawkeye.simulate``, 1280x720 at 120 fps, both layouts,
   ``EndToEndConfig``: several short matches per layout, so several rigs and calibrations,
   with near-line landings) through ``hawkeye calibrate`` (with its bootstrap uncertainty)
   and ``hawkeye process``, ``reports/<m>/landings.csv`` and ``shots.csv`` against
   ``truth/``. The rendered matches are cached under ``$HAWKEYE_BENCH_CACHE`` (default
   ``~/.cache/hawkeye``)/``bench-landing/``; calibration and processing run every time.

Printed per rig and overall: median/p95 landing error, calls right (all, near-line,
|margin| > 3 sigma, confidence >= 0.95), the coverage of the reported uncertainty (truth
inside the 1-sigma and 95 % error ellipses, margin error within 1 and 1.96 sigma_m, against
their nominal shares), serve calls, and the baseline. End to end also the detections'
offset from the modelled blob centroid (the centroid bias the calls allow for).

Baseline (what simple systems do): the landing is taken as the first measured point below
5 cm height (the raw blob centroid), else the lowest measured point.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hawkeye import court, flight, records
from hawkeye.camera import CameraModel

FPS = 120.0
BASELINE_HEIGHT_M = 0.05


@dataclass(frozen=True)
class Sim3DConfig:
    """Settings of the 3D-level simulation (units in the names)."""

    fps: float = FPS
    sigma_px: float = 0.5  # centroid noise per image axis (blurred blob)
    miss_fraction: float = 0.04  # frames without a 3D point
    outlier_fraction: float = 0.02
    outlier_size_m: tuple[float, float] = (0.08, 0.6)
    occluded_frames: tuple[int, int] = (0, 6)  # last frames before contact not seen
    still_frames: tuple[int, int] = (4, 30)  # frames of the shuttle lying on the floor
    near_line_fraction: float = 0.5
    near_line_sigma_m: float = 0.03  # spread of near-line landings about the line edge
    max_shots: int = 5


# --- measurement model ---------------------------------------------------------------


def point_covariance(cams: dict[str, CameraModel], xyz_m: np.ndarray, sigma_px: float,
                     eps_m: float = 1e-4) -> np.ndarray:
    """(N, 3, 3) covariance (m^2) of two-view triangulated points (N, 3).

    First-order (Hartley-Zisserman 5.2): ``C = (sum_cam J^T J / sigma_px^2)^-1``, J the
    (2, 3) numerical Jacobian of the camera's projection at each point.
    """
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    info = np.zeros((len(xyz), 3, 3))
    for cam in cams.values():
        J = np.empty((len(xyz), 2, 3))
        for a in range(3):
            d = np.zeros(3)
            d[a] = eps_m
            J[:, :, a] = (cam.project(xyz + d) - cam.project(xyz - d)) / (2 * eps_m)
        info += np.einsum("nki,nkj->nij", J, J) / sigma_px**2
    return np.linalg.inv(info)


def _noisy(rng: np.random.Generator, xyz: np.ndarray, cov: np.ndarray) -> np.ndarray:
    L = np.linalg.cholesky(cov)
    return xyz + np.einsum("nij,nj->ni", L, rng.standard_normal(xyz.shape))


# --- flights -------------------------------------------------------------------------


@dataclass(frozen=True)
class ShotFlight:
    t0_s: float  # hit time
    p0_m: np.ndarray
    v0_mps: np.ndarray
    t_end_s: float  # next hit, or floor contact for the last shot
    landing_t_s: float  # floor contact of the free flight (NaN if none)
    landing_xy_m: np.ndarray


TRUTH_STEP_S = 1e-3  # RK4 step of the simulated truth (model error < 1e-6 m)


def _states(p0: np.ndarray, v0: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cork position and velocity (K, 3) at times t_s after the hit (the flight model of
    ``hawkeye.flight``, fine RK4; checked against ``flight.integrate`` in the tests)."""
    from hawkeye.fitting import _model_states

    params = np.r_[p0, v0, flight.TERMINAL_SPEED_MPS][None]
    pos, vel = _model_states("drag", params, 0.0, np.atleast_1d(t_s), TRUTH_STEP_S, 0)
    return pos[0], vel[0]


def _landing(p0: np.ndarray, v0: np.ndarray) -> tuple[float, np.ndarray]:
    """Time after the hit and (x, y) of the first floor contact (cork centre one radius up)."""
    from hawkeye.fitting import _contact_times

    params = np.r_[p0, v0, flight.TERMINAL_SPEED_MPS][None]
    tc, pc, _ = _contact_times("drag", params, 0.0, 0.0, 10.0, TRUTH_STEP_S, 0,
                               flight.SHUTTLE.cork_radius_m)
    return float(tc[0]), pc[0, :2].copy()


def _aim_speed(p0: np.ndarray, target_xy: np.ndarray, elev_rad: float) -> np.ndarray | None:
    """Launch velocity at elevation elev_rad towards target_xy landing there (range solved
    over a batch of speeds, linear interpolation, one refinement); None if out of reach."""
    from hawkeye.fitting import _rk4_run

    d = target_xy - p0[:2]
    dist = np.linalg.norm(d)
    u = np.array([*(d / dist * np.cos(elev_rad)), np.sin(elev_rad)])
    speeds = np.geomspace(2.0, 110.0, 16)
    for _ in range(2):  # aiming needs no precision: the truth is integrated afterwards
        v = speeds[:, None] * u
        pos, _ = _rk4_run(np.tile(p0, (len(speeds), 1)), v, np.full((len(speeds), 1),
                          flight.TERMINAL_SPEED_MPS), 4e-3, 1500, stop_z=0.013)
        rng_m = np.array([_range_at_floor(pos[b], p0) for b in range(len(speeds))])
        ok = np.isfinite(rng_m)
        if not ok.any() or rng_m[ok].max() < dist or rng_m[ok].min() > dist:
            return None
        k = np.flatnonzero(ok & (rng_m >= dist))[0]
        if k == 0:
            return None
        s = np.interp(dist, rng_m[k - 1:k + 1], speeds[k - 1:k + 1])
        speeds = np.linspace(speeds[k - 1], speeds[k], 8)
    return s * u


def _range_at_floor(pos: np.ndarray, p0: np.ndarray) -> float:
    below = np.flatnonzero(pos[:, 2] <= flight.SHUTTLE.cork_radius_m)
    if len(below) == 0:
        return float("nan")
    return float(np.linalg.norm(pos[below[0], :2] - p0[:2]))


def _clears_net(p0: np.ndarray, v0: np.ndarray, t_end: float) -> bool:
    p, _ = _states(p0, v0, np.linspace(0.0, t_end, 200))
    cross = np.flatnonzero(np.sign(p[:, 1]) != np.sign(p0[1]))
    if len(cross) == 0:
        return False
    k = cross[0]
    return bool(p[k, 2] > court.net_top_height_m(p[k, 0]) + 0.05 and abs(p[k, 0]) < 3.0)


def _serve(rng: np.random.Generator, discipline: str, end: float) -> tuple | None:
    side = rng.choice([-1.0, 1.0])
    p0 = np.array([side * rng.uniform(0.3, 1.6), end * rng.uniform(2.3, 3.4),
                   rng.uniform(0.95, 1.15)])
    area = court.receiving_service_court(discipline, p0[0], p0[1])
    long_serve = rng.random() < 0.5
    tx = rng.uniform(area.x_min - 0.15, area.x_max + 0.15)
    back = abs(area.y_max if area.y_max > 0 else area.y_min)
    ty = -end * (rng.uniform(back - 0.9, back + 0.2) if long_serve else rng.uniform(1.8, 2.8))
    elev = np.deg2rad(rng.uniform(45, 60) if long_serve else rng.uniform(5, 25))
    return p0, np.array([tx, ty]), elev


def _rally_shot(rng: np.random.Generator, p0: np.ndarray, discipline: str) -> tuple:
    hx = court.rally_area(discipline).x_max
    side = np.sign(p0[1])
    target = np.array([rng.uniform(-hx - 0.2, hx + 0.2), -side * rng.uniform(1.0, 6.9)])
    if p0[2] > 2.2 and rng.random() < 0.4:
        elev = rng.uniform(-20, -6)  # smash
    elif p0[2] > 1.6:
        elev = rng.uniform(-5, 15) if rng.random() < 0.5 else rng.uniform(30, 50)  # drop/clear
    else:
        elev = rng.uniform(35, 60) if rng.random() < 0.6 else rng.uniform(0, 12)  # lift/drive
    return target, np.deg2rad(elev)


def _next_hit_time(rng: np.random.Generator, p0: np.ndarray, v0: np.ndarray,
                   t_land: float) -> float | None:
    """A time the receiver plays the shuttle: descending, between 0.4 and 2.8 m high."""
    t = np.linspace(0.05, t_land - 0.02, 200)
    p, v = _states(p0, v0, t)
    ok = (p[:, 2] > 0.4) & (p[:, 2] < 2.8) & (v[:, 2] < 0) & (np.sign(p[:, 1]) != np.sign(p0[1]))
    if not ok.any():
        return None
    return float(rng.choice(t[ok]))


def simulate_rally_flights(rng: np.random.Generator, discipline: str, t_start_s: float,
                           n_shots: int) -> list[ShotFlight]:
    """Physical flights of one rally, serve first; the last flight lands on the floor."""
    for _attempt in range(50):
        flights = _try_rally(rng, discipline, t_start_s, n_shots)
        if flights:
            return flights
    raise RuntimeError("could not build a rally")


def _try_rally(rng: np.random.Generator, discipline: str, t_start_s: float, n_shots: int
               ) -> list[ShotFlight] | None:
    end = rng.choice([-1.0, 1.0])
    p0, target, elev = _serve(rng, discipline, end)
    t0 = t_start_s
    out = []
    for k in range(n_shots):
        if k > 0:
            target, elev = _rally_shot(rng, p0, discipline)
        v0 = _aim_speed(p0, target, elev)
        if v0 is None:
            return None
        tc, xy = _landing(p0, v0)
        if not np.isfinite(tc) or not _clears_net(p0, v0, tc):
            return None
        t_hit = tc if k == n_shots - 1 else _next_hit_time(rng, p0, v0, tc)
        if t_hit is None:
            return None
        out.append(ShotFlight(t0, p0, v0, t0 + t_hit, t0 + tc, xy))
        if k < n_shots - 1:
            p_next, _ = _states(p0, v0, np.array([t_hit]))
            p0, t0 = p_next[0], t0 + t_hit
    return out


def shift_rally(flights: list[ShotFlight], shift_xy: np.ndarray) -> list[ShotFlight]:
    """The same rally translated on the floor (the physics is translation invariant)."""
    d3 = np.array([shift_xy[0], shift_xy[1], 0.0])
    return [ShotFlight(f.t0_s, f.p0_m + d3, f.v0_mps, f.t_end_s, f.landing_t_s,
                    f.landing_xy_m + shift_xy) for f in flights]


def near_line_shift(rng: np.random.Generator, xy: np.ndarray, area: court.Area,
                    sigma_m: float) -> np.ndarray:
    """Floor shift moving xy to within ~sigma_m of the nearest edge of area."""
    edges = [(abs(xy[0] - area.x_min), np.array([area.x_min - xy[0], 0.0]), np.array([1, 0])),
             (abs(xy[0] - area.x_max), np.array([area.x_max - xy[0], 0.0]), np.array([1, 0])),
             (abs(xy[1] - area.y_min), np.array([0.0, area.y_min - xy[1]]), np.array([0, 1])),
             (abs(xy[1] - area.y_max), np.array([0.0, area.y_max - xy[1]]), np.array([0, 1]))]
    _, to_edge, normal = min(edges, key=lambda e: e[0])
    return to_edge + normal * rng.normal(0.0, sigma_m)


# --- measurements --------------------------------------------------------------------


@dataclass(frozen=True)
class RallyTruth:
    rally: int
    landing_xy_m: np.ndarray
    landing_t_s: float
    call: str
    margin_m: float
    serve_call: str
    serve_margin_m: float
    baseline_xy_m: np.ndarray


def simulate_rally_3d(rng: np.random.Generator, cams: dict[str, CameraModel], discipline: str,
                      rally: int, t_start_s: float, n_shots: int,
                      config: Sim3DConfig = Sim3DConfig()
                      ) -> tuple[records.Track, records.Shots, RallyTruth]:
    """A rally as the tracker would hand it over: measured centroids with covariances."""
    flights = simulate_rally_flights(rng, discipline, t_start_s, n_shots)
    if rng.random() < config.near_line_fraction:
        for _ in range(20):
            shift = near_line_shift(rng, flights[-1].landing_xy_m, court.rally_area(discipline),
                                    config.near_line_sigma_m)
            moved = shift_rally(flights, shift)
            if np.linalg.norm(shift) < 1.2 and abs(moved[0].p0_m[0]) > 0.2 and all(
                    _clears_net(f.p0_m, f.v0_mps, f.t_end_s - f.t0_s) for f in moved):
                flights = moved
                break
    track_parts, shot_rows = [], []
    for k, f in enumerate(flights):
        last = k == len(flights) - 1
        part = measure_flight(rng, cams, f, rally, k + 1, last, config)
        track_parts.append(part)
        hit_xyz = f.p0_m + rng.normal(0.0, 0.03, 3)
        end = "still" if last else "hit"
        shot_rows.append((rally, k + 1, int(part.frame.min()), int(part.frame.max()),
                          f.t0_s * config.fps, hit_xyz, end))
    track = records.Track.concat(track_parts)
    shots = records.Shots(
        rally=np.array([r[0] for r in shot_rows]), shot=np.array([r[1] for r in shot_rows]),
        first_frame=np.array([r[2] for r in shot_rows]),
        last_frame=np.array([r[3] for r in shot_rows]),
        hit_frame=np.array([r[4] for r in shot_rows], dtype=float),
        hit_xyz_m=np.array([r[5] for r in shot_rows]),
        end=np.array([r[6] for r in shot_rows], dtype=object))
    return track, shots, _truth(flights, discipline, rally, track_parts[-1])


def _truth(flights: list[ShotFlight], discipline: str, rally: int, last_part: records.Track
           ) -> RallyTruth:
    f = flights[-1]
    m = float(court.margin_m(*f.landing_xy_m, court.rally_area(discipline)))
    serve = flights[0]
    area = court.receiving_service_court(discipline, serve.p0_m[0], serve.p0_m[1])
    sm = float(court.margin_m(*serve.landing_xy_m, area))
    return RallyTruth(rally, f.landing_xy_m, f.landing_t_s, str(court.call_for(m)), m,
                      str(court.call_for(sm)), sm, baseline_landing(last_part))


def baseline_landing(part: records.Track, height_m: float = BASELINE_HEIGHT_M) -> np.ndarray:
    """(2,) the simple systems' landing: first measured point below height_m, else lowest."""
    xyz = part.xyz_meas_m[part.measured.astype(bool)]
    if len(xyz) == 0:
        return np.full(2, np.nan)
    low = np.flatnonzero(xyz[:, 2] < height_m)
    i = low[0] if len(low) else int(np.argmin(xyz[:, 2]))
    return xyz[i, :2].copy()


def measure_flight(rng: np.random.Generator, cams: dict[str, CameraModel], f: ShotFlight,
                    rally: int, shot: int, last: bool, config: Sim3DConfig) -> records.Track:
    fps = config.fps
    frames = np.arange(int(np.floor(f.t0_s * fps)) + 1, int(np.floor(f.t_end_s * fps)) + 1)
    if last:
        n_occ = int(rng.integers(config.occluded_frames[0], config.occluded_frames[1] + 1))
        frames = frames[: len(frames) - n_occ]
    t = frames / fps
    cork, vel = _states(f.p0_m, f.v0_mps, t - f.t0_s)
    centroid = cork - flight.blob_offset_m() * vel / np.linalg.norm(vel, axis=1, keepdims=True)
    if last:
        still_frames, still_xyz = _still_points(rng, f, fps, config)
        frames = np.concatenate([frames, still_frames])
        t = frames / fps
        centroid = np.vstack([centroid, still_xyz])
    cov = point_covariance(cams, centroid, config.sigma_px)
    meas = _noisy(rng, centroid, cov)
    n_out = rng.random(len(meas)) < config.outlier_fraction
    size = rng.uniform(*config.outlier_size_m, n_out.sum())
    direction = rng.standard_normal((n_out.sum(), 3))
    meas[n_out] += direction / np.linalg.norm(direction, axis=1, keepdims=True) * size[:, None]
    keep = rng.random(len(meas)) >= config.miss_fraction
    return _track_part(frames[keep], t[keep], meas[keep], cov[keep], rally, shot)


def _still_points(rng: np.random.Generator, f: ShotFlight, fps: float, config: Sim3DConfig
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The shuttle after contact: skids a few cm on, then lies (centroid ~2 cm up)."""
    n = int(rng.integers(config.still_frames[0], config.still_frames[1] + 1))
    first = int(np.floor(f.landing_t_s * fps)) + 1
    _, v = _states(f.p0_m, f.v0_mps, np.array([f.landing_t_s - f.t0_s]))
    h = v[0, :2] / max(np.linalg.norm(v[0, :2]), 1e-9)
    rest_cork = f.landing_xy_m + h * rng.uniform(0.0, 0.06)
    rest_centroid = np.array([*(rest_cork - h * 0.03), 0.02])
    return first + np.arange(n), np.tile(rest_centroid, (n, 1))


def _track_part(frames, t, meas, cov, rally, shot) -> records.Track:
    n = len(frames)
    nan2 = np.full((n, 2), np.nan)
    return records.Track(frame=frames.astype(int), time_s=t, xyz_m=meas.copy(),
                         vel_mps=np.full((n, 3), np.nan), measured=np.ones(n, bool),
                         uv_left=nan2, uv_right=nan2.copy(), xyz_meas_m=meas, cov_meas_m2=cov,
                         rally=np.full(n, rally), shot=np.full(n, shot))


def simulate_match_3d(rng: np.random.Generator, cams: dict[str, CameraModel], discipline: str,
                      rallies: int, config: Sim3DConfig = Sim3DConfig()
                      ) -> tuple[records.Track, records.Shots, list[RallyTruth]]:
    """Several rallies, 1..max_shots shots each, 4 s apart."""
    tracks, shots, truths = [], [], []
    t = 1.0
    for r in range(1, rallies + 1):
        n_shots = int(rng.integers(1, config.max_shots + 1))
        tr, sh, truth = simulate_rally_3d(rng, cams, discipline, r, t, n_shots, config)
        tracks.append(tr)
        shots.append(sh)
        truths.append(truth)
        t = float(tr.time_s.max()) + 4.0
    return records.Track.concat(tracks), records.Shots.concat(shots), truths


# --- scoring -------------------------------------------------------------------------


def score_3d(landings: pd.DataFrame, shots: pd.DataFrame, truths: list[RallyTruth],
             discipline: str) -> pd.DataFrame:
    """One row per rally: estimate vs truth, and the baseline's."""
    area = court.rally_area(discipline)
    rows = []
    for tr in truths:
        lr = landings[landings.rally == tr.rally].iloc[0]
        sr = shots[(shots.rally == tr.rally) & (shots.shot == 1)].iloc[0]
        err = np.hypot(lr.x_m - tr.landing_xy_m[0], lr.y_m - tr.landing_xy_m[1])
        exy = np.array([lr.x_m, lr.y_m]) - tr.landing_xy_m
        cov = np.array([[lr.cov_xx_m2, lr.cov_xy_m2], [lr.cov_xy_m2, lr.cov_yy_m2]])
        chi2 = float(exy @ np.linalg.solve(cov, exy)) if np.all(np.isfinite(cov)) else np.nan
        bm = float(court.margin_m(*tr.baseline_xy_m, area))
        rows.append(dict(
            rally=tr.rally, status=lr.status, err_m=err, chi2=chi2, margin_m=lr.margin_m,
            sigma_m=lr.sigma_m, confidence=lr.confidence, call=lr.call, true_call=tr.call,
            true_margin_m=tr.margin_m, right=lr.call == tr.call,
            serve_call=sr.serve_call, true_serve_call=tr.serve_call,
            serve_right=sr.serve_call == tr.serve_call, serve_true_margin_m=tr.serve_margin_m,
            serve_extrapolated=bool(sr.serve_extrapolated),
            serve_confidence=sr.serve_confidence,
            base_err_m=float(np.hypot(*(tr.baseline_xy_m - tr.landing_xy_m))),
            base_right=str(court.call_for(bm)) == tr.call))
    return pd.DataFrame(rows)


def print_figures(title: str, s: pd.DataFrame) -> None:
    """Print one group's figures: errors, calls, coverage of sigma_m, serves, baseline."""
    landed = s[s.status == "landed"]
    statuses = ", ".join(f"{k} {v}" for k, v in s.status.value_counts().items())
    print(f"\n== {title}: {len(s)} rallies, {len(landed)} landings judged ({statuses}) ==")
    if len(landed) == 0:
        return
    e = landed.err_m.to_numpy() * 1000
    print(f"landing error   median {np.median(e):6.1f} mm   p95 {np.percentile(e, 95):6.1f} mm"
          f"   max {e.max():6.1f} mm")
    near = np.abs(landed.true_margin_m) < 0.05
    print(f"calls right: {int(landed.right.sum())}/{len(landed)} judged; near-line (|true "
          f"margin| < 5 cm): {int(landed[near].right.sum())}/{int(near.sum())}")
    sure = landed[np.abs(landed.margin_m) > 3 * landed.sigma_m]
    print(f"calls |margin| > 3 sigma: {int(sure.right.sum())}/{len(sure)} right")
    conf = landed[landed.confidence >= 0.95]
    print(f"calls confidence >= 0.95: {int(conf.right.sum())}/{len(conf)} right"
          f" ({100 * conf.right.mean() if len(conf) else float('nan'):.1f} %)")
    _print_coverage(landed)
    judged = s[s.serve_call.isin(["IN", "OUT"])]
    print(f"serve calls: {int(judged.serve_right.sum())}/{len(judged)} right "
          f"({int(judged.serve_extrapolated.sum())} extrapolated past the return), "
          f"{len(s) - len(judged)} not judged")
    if "serve_confidence" in judged.columns:
        sure = judged[judged.serve_confidence >= 0.95]
        print(f"serve calls confidence >= 0.95: {int(sure.serve_right.sum())}/{len(sure)} right")
    b = s.base_err_m.to_numpy() * 1000
    if not np.isfinite(b).any():
        return
    bl = landed.base_err_m.to_numpy() * 1000
    print(f"baseline (first measured point < 5 cm): error median {np.nanmedian(b):6.1f} mm   "
          f"p95 {np.nanpercentile(b, 95):6.1f} mm   calls {int(s.base_right.sum())}/{len(s)} "
          f"right; on the {len(landed)} judged landings: error median {np.nanmedian(bl):.1f} mm,"
          f" calls {int(landed.base_right.sum())}/{len(landed)} right")


def _print_coverage(landed: pd.DataFrame) -> None:
    """How often the truth lies inside the reported uncertainty: the 2D error ellipses
    (chi2 with 2 dof: 1 sigma holds 39.3 %, the 95 % ellipse 95 %) and the margin's own
    1-sigma ``sigma_m`` (|margin error| < sigma_m: 68.3 %, < 1.96 sigma_m: 95 %)."""
    print(f"median sigma_m {1000 * landed.sigma_m.median():.1f} mm")
    chi2 = landed.chi2.dropna().to_numpy() if "chi2" in landed.columns else np.zeros(0)
    if len(chi2):
        print(f"truth inside the 1-sigma ellipse {100 * np.mean(chi2 < 1.0):.0f} % (nominal "
              f"39 %), inside the 95 % ellipse {100 * np.mean(chi2 < 5.991):.0f} % (nominal 95 %)"
              f", {len(chi2)} landings")
    z = ((landed.margin_m - landed.true_margin_m) / landed.sigma_m).dropna().to_numpy()
    if len(z):
        print(f"margin error within 1 sigma_m {100 * np.mean(np.abs(z) < 1):.0f} % (nominal "
              f"68 %), within 1.96 sigma_m {100 * np.mean(np.abs(z) < 1.96):.0f} % (nominal 95 %)"
              f"; RMS of margin error / sigma_m {np.sqrt(np.mean(z**2)):.2f} (nominal 1)")


def run_3d(quick: bool, seed: int = 7) -> pd.DataFrame:
    from hawkeye.line_calls import CallConfig, judge_match
    from hawkeye.simulate import make_rig

    all_scores = []
    rallies = 6 if quick else 24
    for layout in ("wide", "binocular"):
        rng = np.random.default_rng(seed)
        cams = make_rig(layout, (1280, 720), rng)
        parts = []
        for discipline in ("singles", "doubles"):
            track, shots, truths = simulate_match_3d(rng, cams, discipline, rallies // 2)
            t0 = time.perf_counter()
            # no calibration error is simulated here: judge with the fit's own uncertainty
            calls = judge_match(track, shots, discipline, FPS, CallConfig(extra_sigma_m=0.0))
            dt = time.perf_counter() - t0
            print(f"[{layout}/{discipline}] judge_match: {len(shots)} shots in {dt:.1f} s "
                  f"({1000 * dt / max(len(shots), 1):.0f} ms per shot)")
            parts.append(score_3d(calls.landings, calls.shots, truths, discipline).assign(
                layout=layout, discipline=discipline))
        scores = pd.concat(parts, ignore_index=True)
        print_figures(f"3D level, {layout} rig 1280x720 @ {FPS:.0f} fps", scores)
        all_scores.append(scores)
    scores = pd.concat(all_scores, ignore_index=True)
    print_figures("3D level, both rigs", scores)
    return scores


# --- end to end ----------------------------------------------------------------------

CACHE = Path(os.environ.get("HAWKEYE_BENCH_CACHE", Path.home() / ".cache" / "hawkeye"))


@dataclass(frozen=True)
class EndToEndConfig:
    """The rendered matches of the end-to-end mode (units in the names).

    Each rig layout gets ``matches_per_rig`` matches of ``rallies`` short rallies (so many
    independent rigs, landmark clicks and calibrations: the calibration error is common to
    a match's landings, and the coverage of sigma_m needs many draws of it), alternating
    singles and doubles, with ``near_line_fraction`` of the rallies ending on a shot aimed
    within 5 cm of a line edge (the simulator's option; it needs >= 2 shots).
    landmarks : "lines" -- the simulated clicks start ``hawkeye landmarks --merge`` on each
    video, which places the floor landmarks from the court lines and keeps the clicked net
    posts and tape (what a user with the videos would do); "clicks" -- the clicks alone.
    The environment's ``HAWKEYE_BENCH_LANDMARKS`` overrides it.
    """

    layouts: tuple[str, ...] = ("wide", "binocular")
    matches_per_rig: int = 5
    rallies: int = 4
    shots_per_rally: tuple[int, int] = (2, 3)
    near_line_fraction: float = 0.6
    image_size: tuple[int, int] = (1280, 720)
    fps: float = FPS
    seed: int = 11
    landmarks: str = os.environ.get("HAWKEYE_BENCH_LANDMARKS", "lines")


def _clicks_only(rig_dir: Path) -> None:
    """Back to the simulated clicks where a run with "lines" replaced them."""
    from hawkeye.workspace import Rig

    rig = Rig(rig_dir)
    for cam in ("left", "right"):
        if rig.clicks_path(cam).exists():
            shutil.copyfile(rig.clicks_path(cam), rig.landmarks_path(cam))


def _e2e_matches(cfg: EndToEndConfig) -> list[tuple[str, str, int]]:
    """(layout, discipline, seed) of every match, the layouts interleaved."""
    return [(layout, ("singles", "doubles")[i % 2], cfg.seed + 17 * i)
            for i in range(cfg.matches_per_rig) for layout in cfg.layouts]


def _cached_match(cfg: EndToEndConfig, layout: str, discipline: str, seed: int) -> Path | None:
    """The workspace of one rendered match under ``CACHE`` (rendered on first use; the
    calibration and the report are redone on every run). None if the simulator fails."""
    from hawkeye import simulate

    w, h = cfg.image_size
    lo, hi = cfg.shots_per_rally
    ws = CACHE / "bench-landing" / (f"{layout}-{discipline}-{w}x{h}-{cfg.fps:g}fps-"
                                    f"{cfg.rallies}r-{lo}-{hi}s-near{cfg.near_line_fraction:g}"
                                    f"-seed{seed}")
    if (ws / "matches" / "bench" / "truth" / "landings.csv").exists():
        return ws
    t0 = time.perf_counter()
    try:
        simulate.simulate_workspace(ws, simulate.SimConfig(
            rallies=cfg.rallies, seed=seed, image_size=cfg.image_size, fps=cfg.fps,
            layout=layout, discipline=discipline, near_line_fraction=cfg.near_line_fraction,
            shots_per_rally=cfg.shots_per_rally), rig_name="bench", match_name="bench",
            force=True)
    except (ValueError, RuntimeError) as e:  # the match planner found no shot
        print(f"[end to end {layout}/{discipline} seed {seed}] simulate failed ({e}); skipped")
        return None
    print(f"[end to end {layout}/{discipline} seed {seed}] rendered into {ws} in "
          f"{time.perf_counter() - t0:.0f} s")
    return ws


def run_end_to_end(quick: bool, cfg: EndToEndConfig | None = None) -> pd.DataFrame | None:
    """Rendered matches through the full pipeline (simulate, calibrate from the landmarks with
    the bootstrap uncertainty, process), scored against the simulator's truth."""
    from hawkeye import calibration, pipeline
    from hawkeye.landmarks import landmarks_from_match

    if cfg is None:
        cfg = EndToEndConfig(matches_per_rig=1, rallies=2) if quick else EndToEndConfig()
    # render every match before processing any: the renderer forks worker processes,
    # which must not inherit the pipeline's threads (OpenCV pool, stereo reader)
    todo = [(lay, disc, seed, _cached_match(cfg, lay, disc, seed))
            for lay, disc, seed in _e2e_matches(cfg)]
    rows, bias, extra = [], [], []
    for layout, discipline, seed, ws in todo:
        if ws is None:
            continue
        t0 = time.perf_counter()
        rig_dir, mdir = ws / "calibration" / "bench", ws / "matches" / "bench"
        if cfg.landmarks == "lines":
            landmarks_from_match(rig_dir, mdir)
        else:
            _clicks_only(rig_dir)
        calibration.run_calibration(rig_dir, echo=lambda _line: None)
        t1 = time.perf_counter()
        config = pipeline.PipelineConfig(write_report=False, replay_video=False)
        pipeline.process_match(mdir, config=config)
        print(f"[end to end {layout}/{discipline} seed {seed}] landmarks ({cfg.landmarks}) and "
              f"calibration in {t1 - t0:.0f} s, processed in {time.perf_counter() - t1:.0f} s")
        rows.append(_score_e2e(ws, mdir).assign(layout=layout, discipline=discipline,
                                                seed=seed))
        bias.append(centroid_offsets(ws, mdir).assign(layout=layout, seed=seed))
        extra.append(rallies_of_nothing(ws, mdir).assign(layout=layout, seed=seed))
    if not rows:
        print("\nend to end: no match could be simulated")
        return None
    s = pd.concat(rows, ignore_index=True)
    for layout in cfg.layouts:
        part = s[s.layout == layout]
        if len(part):
            print_figures(f"end to end, {layout} rig {cfg.image_size[0]}x{cfg.image_size[1]} "
                          f"@ {cfg.fps:.0f} fps ({part.seed.nunique()} rigs)", part)
    print_figures("end to end, both rigs", s)
    _print_centroid_offsets(pd.concat(bias, ignore_index=True))
    _print_rallies_of_nothing(pd.concat(extra, ignore_index=True), s)
    return s


def rallies_of_nothing(ws: Path, mdir: Path, slack_s: float = 0.5) -> pd.DataFrame:
    """The report's rallies that are no true rally: none of their hit or landing times
    within slack_s of a true rally's span (its serve to its landing), or landed (a call)
    more than slack_s from every true landing (a phantom just after a true rally's end).
    Columns rally, status, points (the rally's tracked frames)."""
    report = ws / "reports" / mdir.name
    tshots = pd.read_csv(mdir / "truth" / "shots.csv")
    tland = pd.read_csv(mdir / "truth" / "landings.csv").set_index("rally")
    spans = []
    for rally, g in tshots.groupby("rally"):
        end = tland.time_s.get(rally, g.end_time_s.max())
        spans.append((g.hit_time_s.min() - slack_s, end + slack_s))
    est, eshots = pd.read_csv(report / "landings.csv"), pd.read_csv(report / "shots.csv")
    traj = pd.read_csv(report / "trajectory.csv")
    rows = []
    for r in est.itertuples():
        times = np.append(eshots.hit_time_s[eshots.rally == r.rally].to_numpy(float), r.time_s)
        times = times[np.isfinite(times)]
        phantom_call = r.status == "landed" and not (
            np.abs(tland.time_s.to_numpy(float) - r.time_s) <= slack_s).any()
        if phantom_call or not any(((times >= a) & (times <= b)).any() for a, b in spans):
            rows.append(dict(rally=int(r.rally), status=r.status,
                             points=int((traj.rally == r.rally).sum())))
    return pd.DataFrame(rows, columns=["rally", "status", "points"])


def _print_rallies_of_nothing(extra: pd.DataFrame, scored: pd.DataFrame) -> None:
    for layout in scored.layout.unique():
        e = extra[extra.layout == layout]
        what = ", ".join(f"{r.status} ({r.points} frames)" for r in e.itertuples())
        print(f"{layout}: {len(e)} report rallies that are no true rally, over "
              f"{int((scored.layout == layout).sum())} true ones" + (f": {what}" if what else ""))


def centroid_offsets(ws: Path, mdir: Path, below_m: float = 1.0) -> pd.DataFrame:
    """Per rally and camera: the median offset (px) of the detections used from the modelled
    blob centroid (the true cork minus ``flight.blob_offset_m()`` along the true velocity,
    projected by the true camera), along the flight's image direction and across it, over
    the frames with the cork below ``below_m`` (the median: a frame whose detection is
    another object is the fit's outlier, not a bias). The across part, common to a flight,
    is the centroid bias the calls' sigma allows for (``CallConfig.centroid_bias_px``)."""
    from hawkeye.workspace import read_cameras

    cams = read_cameras(mdir / "truth" / "cameras.json")
    tt = pd.read_csv(mdir / "truth" / "trajectory.csv")
    tr = pd.read_csv(ws / "reports" / mdir.name / "trajectory.csv")
    P = tt[["x", "y", "z"]].to_numpy()
    V = np.gradient(P, tt.time_s.to_numpy(), axis=0)
    at = pd.Series(np.arange(len(tt)), index=tt.frame.to_numpy())
    tr = tr[(tr.measured == 1) & tr.frame.isin(at.index)]
    k = at[tr.frame.to_numpy()].to_numpy()
    cork, v = P[k], V[k]
    speed = np.linalg.norm(v, axis=1)
    use = (speed > 2.0) & (cork[:, 2] < below_m)
    u = v / np.maximum(speed, 1e-9)[:, None]
    centroid = cork - flight.blob_offset_m() * u
    rows = []
    for cam in ("left", "right"):
        uv = tr[[f"u_{cam}", f"v_{cam}"]].to_numpy()
        pc = cams[cam].project(centroid)
        d = cams[cam].project(centroid + 0.01 * u) - pc
        d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
        r = uv - pc
        along = np.sum(r * d, axis=1)
        across = r[:, 1] * d[:, 0] - r[:, 0] * d[:, 1]
        for rally in np.unique(tr.rally.to_numpy()[use]):
            m = use & (tr.rally.to_numpy() == rally) & np.all(np.isfinite(r), axis=1)
            if m.sum() >= 3:
                rows.append(dict(rally=int(rally), camera=cam, n=int(m.sum()),
                                 along_px=float(np.median(along[m])),
                                 across_px=float(np.median(across[m]))))
    return pd.DataFrame(rows, columns=["rally", "camera", "n", "along_px", "across_px"])


def _print_centroid_offsets(b: pd.DataFrame, other_px: float = 5.0) -> None:
    """Summary of ``centroid_offsets``; a rally-camera offset by more than other_px is the
    tracker following another object (counted, not a bias)."""
    other = np.hypot(b.along_px, b.across_px) > other_px if len(b) else np.zeros(0, bool)
    b = b[~other]
    if not len(b):
        return
    a = np.abs(b.across_px.to_numpy())
    print(f"\ndetections vs the modelled blob centroid, cork below 1 m ({len(b)} rally-cameras,"
          f" {int(other.sum())} more > {other_px:.0f} px off: another object tracked):"
          f" along the flight median {b.along_px.median():+.2f} px (shifts a flight along "
          f"itself only); across it |median| median {np.median(a):.2f} px, p95 "
          f"{np.percentile(a, 95):.2f} px, RMS {np.sqrt(np.mean(a**2)):.2f} px")


def _score_e2e(ws: Path, mdir: Path) -> pd.DataFrame:
    """Per truth rally: the report's landing (matched by time; else the rally's row without a
    landing, for its status), its serve call (the report's serve nearest in hit time), and
    the baseline from the report's trajectory (first measured frame below 5 cm around the
    true landing time)."""
    report = ws / "reports" / mdir.name
    truth = pd.read_csv(mdir / "truth" / "landings.csv")
    est = pd.read_csv(report / "landings.csv")
    traj = pd.read_csv(report / "trajectory.csv")
    tshots = pd.read_csv(mdir / "truth" / "shots.csv")
    eshots = pd.read_csv(report / "shots.csv")
    area = court.rally_area(_discipline(mdir))
    rows = []
    for _, t in truth.iterrows():
        row = dict(rally=int(t.rally), status="missing", err_m=np.nan, chi2=np.nan,
                   margin_m=np.nan, sigma_m=np.nan, confidence=np.nan, call="NONE",
                   true_call=t.call, true_margin_m=t.get("margin_m", np.nan), right=False,
                   serve_call="", true_serve_call="", serve_right=False,
                   serve_extrapolated=False, serve_confidence=np.nan)
        e = _matching_landing(est, t)
        row.update(_serve_e2e(tshots, eshots, int(t.rally), int(t.rally if e is None
                                                                else e.rally)))
        if e is not None:
            row.update(status=e.status, err_m=float(np.hypot(e.x_m - t.x_m, e.y_m - t.y_m)),
                       margin_m=e.margin_m, sigma_m=e.sigma_m, confidence=e.confidence,
                       call=e.call, right=e.call == t.call)
            exy = np.array([e.x_m - t.x_m, e.y_m - t.y_m])
            cov = np.array([[e.cov_xx_m2, e.cov_xy_m2], [e.cov_xy_m2, e.cov_yy_m2]])
            if np.all(np.isfinite(cov)) and np.all(np.isfinite(exy)):
                row["chi2"] = float(exy @ np.linalg.solve(cov, exy))
        base = _baseline_e2e(traj, float(t.time_s))
        row["base_err_m"] = float(np.hypot(*(base - [t.x_m, t.y_m])))
        row["base_right"] = bool(np.all(np.isfinite(base))) and str(
            court.call_for(court.margin_m(*base, area))) == t.call
        rows.append(row)
    return pd.DataFrame(rows)


def _discipline(mdir: Path) -> str:
    import json

    return json.loads((mdir / "match.json").read_text())["discipline"]


def _matching_landing(est: pd.DataFrame, t: pd.Series, gate_s: float = 0.5):
    landed = est[np.isfinite(est.time_s)]
    if len(landed):
        k = int(np.argmin(np.abs(landed.time_s - t.time_s)))
        if abs(landed.time_s.iloc[k] - t.time_s) < gate_s:
            return landed.iloc[k]
    # no landing at that time: the report's rally of that number, if it has no landing either
    # (its status says why); a landing of another time is not this rally's
    same = est[(est.rally == t.rally) & ~np.isfinite(est.time_s)]
    return same.iloc[0] if len(same) else None


def _baseline_e2e(traj: pd.DataFrame, t_land_s: float) -> np.ndarray:
    near = traj[(traj.measured == 1) & (traj.time_s > t_land_s - 0.5)
                & (traj.time_s < t_land_s + 1.0)]
    low = near[near.z < BASELINE_HEIGHT_M]
    if len(low):
        return low[["x", "y"]].to_numpy()[0]
    if len(near):
        return near[["x", "y"]].to_numpy()[int(np.argmin(near.z.to_numpy()))]
    return np.full(2, np.nan)


def _serve_e2e(tshots: pd.DataFrame, eshots: pd.DataFrame, rally: int, est_rally: int,
               gate_s: float = 0.5) -> dict:
    """The truth rally's serve against the report's first shot of a rally hit within
    gate_s of the true serve (a report whose rallies run together has fewer serves), or,
    where the report gives no hit times, the first shot of the matching rally."""
    t = tshots[(tshots.rally == rally) & tshots.serve_call.isin(["IN", "OUT"])]
    if not len(t):
        return {}
    out = {"true_serve_call": str(t.iloc[0].serve_call)}
    first = eshots[eshots.shot == eshots.groupby("rally").shot.transform("min")]
    if len(first) and np.isfinite(first.hit_time_s.to_numpy(dtype=float)).any():
        dt = np.abs(first.hit_time_s.to_numpy(dtype=float) - float(t.iloc[0].hit_time_s))
        if not np.nanmin(dt) < gate_s:
            return out
        e = first.iloc[int(np.nanargmin(dt))]
    else:
        e = eshots[eshots.rally == est_rally]
        if not len(e):
            return out
        e = e[e.shot == e.shot.min()].iloc[0]
    sc = str(e.serve_call) if isinstance(e.serve_call, str) else "NONE"
    out.update(serve_call=sc, serve_right=sc == out["true_serve_call"],
               serve_extrapolated=bool(e.get("serve_extrapolated", False)),
               serve_confidence=e.get("serve_confidence", np.nan))
    return out


def run(quick: bool = False) -> None:
    """Print the landing/call figures (3D level, then end to end on rendered video)."""
    print("hawkeye bench landing -- the fit's figures; targets (wide, 1280x720, 120 fps): "
          "median <= 8 mm, p95 <= 25 mm, all calls |margin| > 3 sigma right, "
          ">= 95 % of calls with confidence >= 0.95 right; must beat the baseline")
    t0 = time.perf_counter()
    run_3d(quick)
    run_end_to_end(quick)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nbench landing took {time.perf_counter() - t0:.0f} s (load average {load:.1f})")
