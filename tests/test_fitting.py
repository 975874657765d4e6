"""Flight fit and floor contact: round trips through simulated, noisy measurements."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from hawkeye import flight
from hawkeye.benchmarks.landing import ShotFlight, Sim3DConfig, measure_flight
from hawkeye.fitting import (
    CORK_RADIUS_M,
    FitConfig,
    _first_crossing,
    _hermite,
    _model_states,
    _rk4_run_numpy,
    _rk4_run_scalar,
    contact,
    cork_from_centroid,
    fit_flight,
    fit_response,
)
from hawkeye.simulate import make_rig

FPS = 120.0
D = flight.blob_offset_m()

# (name, hit position, launch velocity): the shot families of a match
SHOTS = [
    ("clear", [0.8, -5.2, 2.6], [-0.5, 13.0, 11.0]),
    ("drop", [-1.0, -5.0, 2.7], [0.8, 9.0, 0.5]),
    ("smash", [0.5, -4.0, 2.9], [1.5, 45.0, -10.0]),
    ("drive", [1.5, 3.0, 1.3], [-2.0, -22.0, 1.0]),
    ("lift", [0.0, 2.2, 0.4], [1.0, -10.0, 12.0]),
]


@pytest.fixture(scope="module")
def rig():
    return make_rig("wide", (1280, 720), np.random.default_rng(3))


def _shot(p0, v0, t0=1.0) -> ShotFlight:
    p0, v0 = np.asarray(p0, float), np.asarray(v0, float)
    _, ps, _, tc = flight.integrate_until_floor(p0, v0)
    return ShotFlight(t0, p0, v0, t0 + tc, t0 + tc, ps[-1, :2].copy())


def _measured(rng, cams, f: ShotFlight, config: Sim3DConfig | None = None):
    part = measure_flight(rng, cams, f, 1, 1, True, config or Sim3DConfig())
    return part.time_s, part.xyz_meas_m, part.cov_meas_m2


def test_cork_from_centroid_inverts_the_blob_offset():
    v = np.array([[3.0, -4.0, 0.0], [0.0, 0.0, -6.0], [0.0, 0.0, 0.0]])
    cork = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.02]])
    centroid = cork - D * np.array([[0.6, -0.8, 0.0], [0, 0, -1.0], [0, 0, 0]])
    np.testing.assert_allclose(cork_from_centroid(centroid, v, D), cork, atol=1e-12)


@pytest.mark.parametrize("name,p0,v0", SHOTS)
def test_coarse_rk4_model_matches_fine_integration(name, p0, v0):
    f = _shot(p0, v0, t0=0.0)
    t = np.linspace(0.0, f.landing_t_s, 97)
    fine, _ = flight.integrate(np.array(p0), np.array(v0), t, max_step_s=1e-4)
    pos, _ = _model_states("drag", np.r_[p0, v0, flight.TERMINAL_SPEED_MPS][None], 0.0, t,
                           FitConfig().step_s, 0)
    assert np.abs(pos[0] - fine).max() < 1e-4  # 0.1 mm: far below the measurement noise


def test_compiled_rk4_matches_the_vectorised_one_and_stops_at_the_floor():
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.normal(0, 3, (6, 2)), rng.uniform(0.1, 3, 6)])
    v = rng.normal(0, 20, (6, 3))
    vt = rng.uniform(5.5, 8.0, (6, 1))
    # backwards in time a fast shuttle's speed diverges within ~Vt^2 / (g |v|): a short run
    for h, n_steps, stop_z in ((0.008, 300, None), (-0.008, 5, None), (0.004, 2000, 0.0125)):
        pos_c, vel_c = _rk4_run_scalar(p, v, vt, h, n_steps, stop_z)
        pos_v, vel_v = _rk4_run_numpy(p, v, vt, h, n_steps, None)
        k = pos_c.shape[1]
        if stop_z is None:
            assert k == n_steps + 1
        else:  # stopped once every member is below the floor, each held after its own
            assert k < n_steps + 1 and np.all(pos_c[:, -1, 2] < stop_z)
        for b in range(len(p)):
            first_below = np.flatnonzero(pos_v[b, :, 2] < stop_z)[0] if stop_z else k - 1
            n = min(k - 1, first_below)
            np.testing.assert_allclose(pos_c[b, :n + 1], pos_v[b, :n + 1], rtol=1e-12,
                                       atol=1e-12)
            np.testing.assert_allclose(vel_c[b, :n + 1], vel_v[b, :n + 1], rtol=1e-12,
                                       atol=1e-12)
            assert np.all(pos_c[b, n:] == pos_c[b, n])


def test_floor_crossing_lies_on_the_hermite_cubic():
    times = np.arange(0.0, 2.0, 0.008)
    p0, v0 = np.array([[0.0, -4.0, 1.5]]), np.array([[0.5, 12.0, 1.0]])
    pos, vel = _rk4_run_scalar(p0, v0, np.array([[6.7]]), 0.008, len(times) - 1, None)
    tc, pc, vc = _first_crossing(times, pos, vel, 0.0, CORK_RADIUS_M)
    assert np.isfinite(tc[0])
    p, dp = _hermite(times, pos, vel, tc)
    assert pc[0, 2] == pytest.approx(CORK_RADIUS_M, abs=1e-9)
    np.testing.assert_allclose(pc[0], p[0, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(vc[0], dp[0, 0], rtol=1e-12, atol=1e-12)


def test_noiseless_fit_recovers_the_flight_and_contact():
    f = _shot(*SHOTS[0][1:])
    t = np.arange(np.ceil(f.t0_s * FPS), np.floor(f.landing_t_s * FPS) + 1) / FPS
    cork, vel = flight.integrate(f.p0_m, f.v0_mps, t - f.t0_s, max_step_s=1e-4)
    centroid = cork - D * vel / np.linalg.norm(vel, axis=1, keepdims=True)
    fit = fit_flight(t, centroid, None)
    assert fit.ok and fit.model == "drag"
    np.testing.assert_allclose(fit.vt_mps, flight.TERMINAL_SPEED_MPS, atol=1e-3)
    c = contact(fit, FPS)
    assert c.ok
    np.testing.assert_allclose(c.xy_m, f.landing_xy_m, atol=1e-4)
    assert abs(c.t_s - f.landing_t_s) < 1e-4
    assert abs(c.frame - c.t_s * FPS) < 1e-9
    np.testing.assert_allclose(fit.position(np.array([c.t_s]))[0, 2], CORK_RADIUS_M, atol=1e-6)


def test_round_trip_landing_errors_match_the_reported_uncertainty(rig):
    """Noisy, anisotropic, outliers, occlusion before contact, still points after: the
    landing errors normalised by the reported covariance are chi-square with 2 dof."""
    rng = np.random.default_rng(11)
    d2, errs = [], []
    for trial in range(10):
        _, p0, v0 = SHOTS[trial % len(SHOTS)]
        f = _shot(np.add(p0, [rng.uniform(-0.3, 0.3), 0, 0]), v0)
        t, xyz, cov = _measured(rng, rig, f)
        fit = fit_flight(t, xyz, cov)
        assert fit.ok and fit.model == "drag", fit.reason
        assert fit.after_contact.sum() >= Sim3DConfig().still_frames[0]  # cut the still ones
        c = contact(fit, FPS)
        assert c.ok
        e = c.xy_m - f.landing_xy_m
        d2.append(float(e @ np.linalg.solve(c.cov_xy_m2, e)))
        errs.append(np.linalg.norm(e))
    d2 = np.array(d2)
    assert np.all(d2 < chi2.ppf(0.999, 2)), d2
    assert 0.4 < d2.mean() < 4.0  # E = 2 for a calibrated covariance
    assert np.median(errs) < 0.008


def test_fit_rejects_outliers():
    rng = np.random.default_rng(5)
    f = _shot(*SHOTS[1][1:])
    t = np.arange(np.ceil(f.t0_s * FPS), np.floor(f.landing_t_s * FPS)) / FPS
    cork, vel = flight.integrate(f.p0_m, f.v0_mps, t - f.t0_s, max_step_s=1e-3)
    xyz = cork - D * vel / np.linalg.norm(vel, axis=1, keepdims=True)
    xyz = xyz + rng.normal(0.0, 0.005, xyz.shape)
    bad = np.arange(5, len(t), 9)
    xyz[bad] += np.array([0.3, -0.2, 0.25])
    fit = fit_flight(t, xyz, np.broadcast_to(np.eye(3) * 0.005**2, (len(t), 3, 3)))
    assert fit.ok
    assert not fit.inliers[bad].any()
    assert fit.inliers.sum() >= len(t) - len(bad) - 3
    assert fit.rms_m < 0.015


def test_too_few_points_says_why():
    t = np.arange(3) / FPS
    fit = fit_flight(t, np.array([[0, 0, 1.0], [0, 0.1, 1.0], [0, 0.2, 1.0]]), None)
    assert not fit.ok and "too few points" in fit.reason
    c = contact(fit, FPS)
    assert not c.ok and "too few points" in c.reason


def test_polynomial_fallback_is_labelled():
    f = _shot(*SHOTS[3][1:])
    t = (np.floor(f.landing_t_s * FPS) - np.arange(6)[::-1]) / FPS  # 6 points before contact
    cork, vel = flight.integrate(f.p0_m, f.v0_mps, t - f.t0_s, max_step_s=1e-3)
    xyz = cork - D * vel / np.linalg.norm(vel, axis=1, keepdims=True)
    fit = fit_flight(t, xyz, None)
    assert fit.ok and fit.model == "poly"
    c = contact(fit, FPS)
    assert c.ok
    assert np.linalg.norm(c.xy_m - f.landing_xy_m) < 0.05


def test_non_physical_path_falls_back_to_polynomial():
    """Accelerating upwards is no free flight: the drag fit is refused, the polynomial
    fits, and the fit says which model was used and why."""
    t = np.arange(40) / FPS
    xyz = np.column_stack([np.zeros(40), 6.0 * t, 1.0 + 6.0 * t**2])
    fit = fit_flight(t, xyz, np.broadcast_to(np.eye(3) * 0.003**2, (40, 3, 3)))
    assert fit.ok and fit.model == "poly"
    assert "drag" in fit.reason
    assert fit.rms_m < 0.003


def test_a_bounce_off_the_floor_is_cut_from_the_flight():
    """A real cork bounces (the NYCU rallies: down to 6-8 cm, up to 25 cm within a tenth of
    a second, moving on at ~1 m/s: neither still nor a run of low points). Behind a flight
    the drag model does not explain (falling at 1.5 g, as a bent calibration makes real
    flights look), the bounce took the polynomial down too: no fit at all. Cut at the
    bounce's lowest point, the polynomial fits the flight and meets the floor where it
    does."""
    rng = np.random.default_rng(5)
    t1 = np.arange(60) / FPS
    xyz1 = np.column_stack([np.zeros(60), 2.0 + 4.0 * t1, 1.3 + 0.1 * t1 - 7.35 * t1**2])
    t1, xyz1 = t1[xyz1[:, 2] > 0.05], xyz1[xyz1[:, 2] > 0.05]
    s = np.arange(1, 91) / FPS  # the bounce: up at 2.2 m/s to 0.31 m, then about there
    zb = np.where(s < 2.2 / 9.81, 0.06 + 2.2 * s - 4.9 * s**2, 0.06 + 2.2**2 / 19.62)
    xyzb = np.column_stack([np.zeros(90), xyz1[-1, 1] + 0.7 * np.minimum(s, 0.2), zb])
    t, xyz = np.r_[t1, t1[-1] + s], np.r_[xyz1, xyzb] + rng.normal(0, 0.003, (len(t1) + 90, 3))
    cov = np.broadcast_to(np.eye(3) * 0.003**2, (len(t), 3, 3))
    assert not fit_flight(t, xyz, cov, FitConfig(bounce_rise_m=np.inf)).ok  # the old rule
    fit = fit_flight(t, xyz, cov)
    assert fit.ok and fit.model == "poly" and fit.after_contact[len(t1):].all()
    t_floor = (0.1 + np.sqrt(0.01 + 4 * 7.35 * (1.3 - CORK_RADIUS_M))) / (2 * 7.35)
    c = contact(fit, FPS)
    assert c.ok and abs(c.xy_m[1] - (2.0 + 4.0 * t_floor)) < 0.03 and abs(c.xy_m[0]) < 0.01


def test_a_flight_the_drag_model_explains_only_at_its_end_lands_from_its_tail():
    """A clear whose first 0.8 s fly with less drag (Vt 8.5 m/s, a shuttle not yet turned
    over) and the rest at Vt 6.5 m/s: no single drag flight or cubic explains it all (the
    real NYCU clears do the same), the drag model on its last tail_s does, and lands it."""
    rng = np.random.default_rng(2)
    p0, v0 = np.array([-0.4, 5.5, 2.4]), np.array([0.5, -22.0, 12.0])
    ta = np.arange(96) / FPS
    pa, va = flight.integrate(p0, v0, ta, vt_mps=8.5, max_step_s=1e-4)
    _, ps, _, tc = flight.integrate_until_floor(pa[-1], va[-1], vt_mps=6.5)
    tb = np.arange(1, int(tc * FPS) + 1) / FPS
    pb, vb = flight.integrate(pa[-1], va[-1], tb, vt_mps=6.5, max_step_s=1e-4)
    t, p, v = np.r_[ta, ta[-1] + tb], np.r_[pa, pb], np.r_[va, vb]
    xyz = p - D * v / np.linalg.norm(v, axis=1, keepdims=True) + rng.normal(0, 0.004, p.shape)
    cov = np.broadcast_to(np.eye(3) * 0.004**2, (len(t), 3, 3))
    assert not fit_flight(t, xyz, cov, FitConfig(tail_s=0.0)).ok
    fit = fit_flight(t, xyz, cov)
    assert fit.ok and fit.model == "drag" and "last 0.5 s" in fit.reason
    assert fit.t_first_s >= t[-1] - 0.5 - 1e-9
    c = contact(fit, FPS)
    e = c.xy_m - ps[-1, :2]
    assert e @ np.linalg.solve(c.cov_xy_m2, e) < chi2.ppf(0.999, 2)


def test_long_rest_on_the_floor_with_noisy_depth_is_cut():
    """Binocular rig (depth sigma of decimetres: the speed test for 'still' fails) and the
    shuttle lying for 1.5-2 s: the rest points are cut, the landing stays unbiased."""
    rng = np.random.default_rng(4)
    cams = make_rig("binocular", (1280, 720), rng)
    f = _shot([0.5, -5.2, 2.6], [-0.3, 30.0, 20.0])
    for _ in range(2):
        t, xyz, cov = _measured(rng, cams, f, Sim3DConfig(still_frames=(180, 240)))
        fit = fit_flight(t, xyz, cov)
        assert fit.ok and fit.model == "drag"
        assert fit.after_contact.sum() >= 170
        c = contact(fit, FPS)
        e = c.xy_m - f.landing_xy_m
        assert e @ np.linalg.solve(c.cov_xy_m2, e) < chi2.ppf(0.999, 2)


@pytest.mark.parametrize("name, p0, v0", SHOTS[:3])
def test_fit_response_predicts_the_refit_under_a_smooth_deformation(rig, name, p0, v0):
    """A calibration error deforms space smoothly (an offset plus a few mm per metre): the
    linearised fit response times the contact Jacobian predicts the refitted contact."""
    rng = np.random.default_rng(len(name))
    f = _shot(p0, v0)
    t, xyz, cov = _measured(rng, rig, f, Sim3DConfig(outlier_fraction=0.0))
    fit = fit_flight(t, xyz, cov)
    c = contact(fit, FPS)
    a = rng.normal(0.0, 0.005, 3)
    G = rng.normal(0.0, 0.003, (3, 3))
    delta = a + xyz @ G.T
    refit = fit_flight(t, xyz + delta, cov)
    moved = contact(refit, FPS).xy_m - c.xy_m
    predicted = c.jac_xy @ fit_response(fit, t, xyz, cov, delta[None])[0]
    assert np.linalg.norm(moved) > 0.002  # the deformation does move the landing
    assert np.linalg.norm(predicted - moved) < 0.05 * np.linalg.norm(moved) + 2e-4, (
        moved, predicted)
