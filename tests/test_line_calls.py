"""Line calls: margins at lines, sigma along the edge normal, calibrated confidence, and
whole simulated rallies (landings, serves, the rows that say why there is no call)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from hawkeye import court, flight, records
from hawkeye.benchmarks.landing import (
    ShotFlight,
    Sim3DConfig,
    measure_flight,
    rallies_of_nothing,
    score_3d,
    simulate_match_3d,
)
from hawkeye.calibration import CalibrationSpread
from hawkeye.fitting import contact, fit_flight
from hawkeye.line_calls import (
    LANDING_COLUMNS,
    SHOT_COLUMNS,
    CallConfig,
    judge_landing,
    judge_match,
    systematic_cov_xy,
)
from hawkeye.simulate import make_rig

FPS = 120.0
FIT_ONLY = CallConfig(extra_sigma_m=0.0)  # the simulations here have no calibration error
CONTRACT_LANDING = ["rally", "frame", "time_s", "x_m", "y_m", "call", "margin_m", "sigma_m",
                    "confidence"]


@pytest.fixture(scope="module")
def rig():
    return make_rig("wide", (1280, 720), np.random.default_rng(3))


def test_landing_exactly_on_a_line_is_in():
    area = court.rally_area("singles")
    cov = np.eye(2) * 0.002**2
    on_edge = judge_landing(np.array([court.HALF_WIDTH_SINGLES_M, 3.0]), cov, area)
    assert on_edge.call == "IN" and on_edge.margin_m == 0.0 and on_edge.close
    on_strip = judge_landing(np.array([2.57, 3.0]), cov, area)  # on the painted strip
    assert on_strip.call == "IN" and on_strip.margin_m == pytest.approx(0.02)
    back = judge_landing(np.array([0.0, -court.HALF_LENGTH_M]), cov, area)
    assert back.call == "IN"
    out = judge_landing(np.array([2.60, 3.0]), cov, area)
    assert out.call == "OUT" and out.margin_m == pytest.approx(-0.01)
    corner = judge_landing(np.array([2.59 + 0.03, 6.70 + 0.04]), cov, area)
    assert corner.call == "OUT" and corner.margin_m == pytest.approx(-0.05)


def test_sigma_is_along_the_normal_of_the_nearest_edge():
    area = court.rally_area("doubles")
    cov = np.diag([0.003**2, 0.012**2])
    side = judge_landing(np.array([3.04, 0.5]), cov, area)
    assert side.sigma_m == pytest.approx(0.003)
    back = judge_landing(np.array([0.3, -6.69]), cov, area)
    assert back.sigma_m == pytest.approx(0.012)
    assert back.confidence == pytest.approx(norm.cdf(0.01 / 0.012))
    assert back.close
    far_in = judge_landing(np.array([0.0, 3.0]), cov, area)
    assert far_in.confidence == pytest.approx(1.0) and not far_in.close


def test_confidence_is_calibrated_for_gaussian_contact_errors():
    rng = np.random.default_rng(0)
    area = court.rally_area("singles")
    right, conf = [], []
    for _ in range(3000):
        sx, sy = rng.uniform(0.001, 0.01, 2)
        rho = rng.uniform(-0.8, 0.8)
        cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
        true = np.array([2.59 + rng.normal(0, 0.01), rng.uniform(-6.5, 6.5)])
        est = rng.multivariate_normal(true, cov)
        lc = judge_landing(est, cov, area)
        right.append(lc.call == court.call_for(court.margin_m(*true, area)))
        conf.append(lc.confidence)
    right, conf = np.array(right), np.array(conf)
    sure = conf >= 0.95
    assert sure.sum() > 500
    assert right[sure].mean() >= 0.95
    for lo, hi in ((0.5, 0.7), (0.7, 0.9), (0.9, 1.0)):  # reliability per bin
        sel = (conf >= lo) & (conf < hi)
        assert abs(right[sel].mean() - conf[sel].mean()) < 0.06


@pytest.fixture(scope="module")
def simulated_match(rig):
    rng = np.random.default_rng(21)
    config = Sim3DConfig(near_line_fraction=0.7, max_shots=3)
    track, shots, truths = simulate_match_3d(rng, rig, "doubles", 6, config)
    calls = judge_match(track, shots, "doubles", FPS, FIT_ONLY)
    return calls, truths, score_3d(calls.landings, calls.shots, truths, "doubles")


def test_match_tables_follow_the_contract(simulated_match):
    calls, truths, _ = simulated_match
    assert list(calls.landings.columns[:9]) == CONTRACT_LANDING
    assert list(calls.landings.columns) == LANDING_COLUMNS
    assert list(calls.shots.columns) == SHOT_COLUMNS
    assert list(calls.landings.rally) == [t.rally for t in truths]
    landed = calls.landings[calls.landings.status == "landed"]
    np.testing.assert_allclose(landed.time_s, landed.frame / FPS)
    assert set(landed.call) <= {"IN", "OUT"}
    assert set(calls.shots.end) <= {"hit", "landed", "net", "lost"}
    # each shot's hit time and frame: the segmentation's hit frame, on the left-stream clock
    assert np.all(np.isfinite(calls.shots.hit_time_s))
    np.testing.assert_allclose(calls.shots.hit_time_s, calls.shots.hit_frame / FPS)


def test_simulated_rallies_are_called_right(simulated_match):
    calls, truths, s = simulated_match
    assert (s.status == "landed").all()
    sure = s[np.abs(s.margin_m) > 3 * s.sigma_m]
    assert sure.right.all()
    # landing errors within what the noise allows: the 99.9 % error ellipse
    assert (s.chi2 < 13.8).all(), s.chi2.to_numpy()
    assert np.median(s.err_m) < 0.008
    # speeds off the racket and apexes are physical
    assert (calls.shots.speed_mps.between(2.0, 120.0)).all()
    assert (calls.shots.apex_z_m.between(0.3, 12.0)).all()


def test_serves_are_judged_against_the_receiving_service_court(simulated_match):
    calls, truths, s = simulated_match
    serves = calls.shots[calls.shots.shot == 1]
    assert serves.serve_call.isin(["IN", "OUT"]).all()
    clear = np.abs(s.serve_true_margin_m) > 0.02
    assert s[clear].serve_right.all()
    # a returned serve is extrapolated to the floor, one that landed is judged at contact
    single = calls.shots.groupby("rally").shot.count() == 1
    for rally, only_serve in single.items():
        row = serves[serves.rally == rally].iloc[0]
        assert bool(row.serve_extrapolated) == (not only_serve)
    assert (calls.shots[calls.shots.shot > 1].serve_call == "").all()


def _junk_track(frame0: int, n: int, y_m: float) -> records.Track:
    """A tracked object that is not the shuttle in play: a hand or racket moving ~1.5 m/s
    at 1 m height on one side of the net (no flight fits it)."""
    t = (frame0 + np.arange(n)) / FPS
    xyz = np.c_[1.5 * (t - t[0]), np.full(n, y_m), 1.0 + 0.1 * np.sin(8 * (t - t[0]))]
    cov = np.tile(np.eye(3) * 0.01**2, (n, 1, 1))
    nan2 = np.full((n, 2), np.nan)
    return records.Track(frame0 + np.arange(n), t, xyz, np.zeros((n, 3)), np.ones(n, bool),
                         nan2, nan2, xyz, cov, np.ones(n, int), np.ones(n, int))


def test_rallies_the_tracker_ran_together_are_split_at_the_landing(rig):
    """Two rallies and a junk track between them handed over as one tracked rally: the
    rally ends at its floor contact, the junk is no play (rally 0), and the next rally
    starts with its serve, judged as a serve."""
    rng = np.random.default_rng(12)
    track, shots, truths = simulate_match_3d(rng, rig, "singles", 2, Sim3DConfig(max_shots=2))
    gap = (int(track.frame[track.rally == 1].max()) + int(track.frame[track.rally == 2].min()))
    junk = _junk_track(gap // 2, 40, -3.0)
    merged = records.Track.concat([track.select(track.rally == 1), junk,
                                   track.select(track.rally == 2)])
    n1 = int(shots.shot[shots.rally == 1].max())
    shot = np.r_[track.shot[track.rally == 1], np.full(len(junk), n1 + 1),
                 track.shot[track.rally == 2] + n1 + 1]
    merged = replace(merged, rally=np.ones(len(merged), int), shot=shot)
    one = records.Shots(
        np.ones(len(shots) + 1, int), np.arange(1, len(shots) + 2),
        np.r_[shots.first_frame[:n1], junk.frame[0], shots.first_frame[n1:]],
        np.r_[shots.last_frame[:n1], junk.frame[-1], shots.last_frame[n1:]],
        np.r_[shots.hit_frame[:n1], junk.frame[0], shots.hit_frame[n1:]],
        np.vstack([shots.hit_xyz_m[:n1], junk.xyz_m[:1], shots.hit_xyz_m[n1:]]),
        np.array(["hit"] * len(shots) + ["still"], dtype=object))
    calls = judge_match(merged, one, "singles", FPS, FIT_ONLY)
    apart = judge_match(track, shots, "singles", FPS, FIT_ONLY)
    assert list(calls.landings.status) == ["landed", "landed"]
    np.testing.assert_allclose(calls.landings[["x_m", "y_m"]], apart.landings[["x_m", "y_m"]])
    pd.testing.assert_series_equal(calls.shots.serve_call, apart.shots.serve_call)
    assert list(calls.shots.rally) == list(apart.shots.rally)
    is_junk = np.isin(calls.track.frame, junk.frame)
    assert (calls.track.rally[is_junk] == 0).all() and (calls.track.shot[is_junk] == 0).all()
    np.testing.assert_array_equal(calls.track.rally[~is_junk], track.rally)
    np.testing.assert_array_equal(calls.track.shot[~is_junk], track.shot)


def test_rallies_run_together_are_split_where_the_first_is_lost_from_sight(rig):
    """The first rally's last flight is lost 1.5 m above the floor (out of view) and the
    tracker hands both rallies over as one: the first gets a row saying its landing was not
    seen, the second keeps its own landing and its serve call."""
    rng = np.random.default_rng(12)
    track, shots, _ = simulate_match_3d(rng, rig, "singles", 2, Sim3DConfig(max_shots=2))
    first = track.select(track.rally == 1)
    last = first.shot == first.shot.max()
    hidden = last & (first.xyz_meas_m[:, 2] < 1.5) & (first.frame > first.frame[last][0] + 10)
    first = first.select(~hidden)
    second = track.select(track.rally == 2)
    assert (second.frame.min() - first.frame.max()) / FPS > 1.5  # the players' pause
    n1 = int(first.shot.max())
    merged = records.Track.concat([first, second])
    merged = replace(merged, rally=np.ones(len(merged), int),
                     shot=np.r_[first.shot, second.shot + n1])
    one = records.Shots(np.ones(len(shots), int), np.arange(1, len(shots) + 1),
                        shots.first_frame, shots.last_frame, shots.hit_frame,
                        shots.hit_xyz_m, np.array(["hit"] * len(shots), dtype=object))
    calls = judge_match(merged, one, "singles", FPS, FIT_ONLY)
    apart = judge_match(track, shots, "singles", FPS, FIT_ONLY)
    assert list(calls.landings.status) == ["lost", "landed"]
    assert calls.landings.call.iloc[0] == "NONE"
    np.testing.assert_allclose(calls.landings[["x_m", "y_m"]].iloc[1],
                               apart.landings[["x_m", "y_m"]].iloc[1])
    serves = calls.shots[calls.shots.shot == 1]
    assert list(serves.serve_call) == list(apart.shots[apart.shots.shot == 1].serve_call)


def _single_shot_rally(rng, cams, p0, v0, keep=slice(None), occluded=(0, 6)):
    p0, v0 = np.asarray(p0, float), np.asarray(v0, float)
    _, ps, _, tc = flight.integrate_until_floor(p0, v0)
    f = ShotFlight(1.0, p0, v0, 1.0 + tc, 1.0 + tc, ps[-1, :2].copy())
    config = Sim3DConfig(outlier_fraction=0.0, occluded_frames=occluded)
    part = measure_flight(rng, cams, f, 1, 1, True, config)
    part = part.select(np.arange(len(part))[keep])
    shots = records.Shots(np.array([1]), np.array([1]), np.array([part.frame.min()]),
                          np.array([part.frame.max()]), np.array([1.0 * FPS]),
                          p0[None].copy(), np.array(["lost"], dtype=object))
    return part, shots


def test_a_serve_seen_late_is_judged_from_its_fitted_hit(rig):
    """A long serve unseen for its first 8 frames (0.07 s, a metre of climb) is first seen
    above the serve height; the fitted flight at the hit is below it, so it is judged."""
    rng = np.random.default_rng(5)
    p0, v0 = [1.0, -2.5, 1.0], [-1.0, 14.0, 15.0]
    part, shots = _single_shot_rally(rng, rig, p0, v0, keep=slice(8, None))
    assert part.xyz_meas_m[part.measured.astype(bool), 2][0] > 1.6
    row = judge_match(part, shots, "singles", FPS, FIT_ONLY).shots.iloc[0]
    _, ps, _, _ = flight.integrate_until_floor(np.asarray(p0), np.asarray(v0))
    area = court.receiving_service_court("singles", p0[0], p0[1])
    assert row.serve_call == court.call_for(court.margin_m(*ps[-1, :2], area))


def test_a_serve_first_seen_at_its_apex_is_not_judged(rig):
    """A short serve hit at 0.96 m just right of the centre line, unseen for its first
    0.2 s (the tracker starts it near its apex, 1.5 m up, over the other half): where it
    was hit, and so which court receives it, is not known, so there is no serve call
    rather than a confident one against the wrong court (the rule before called it OUT).
    Seen from 0.05 s after its hit, the same serve is judged, and right."""
    p0, v0 = [0.24, 2.14, 0.96], [-4.2, -9.1, 4.5]
    _, ps, _, _ = flight.integrate_until_floor(np.asarray(p0), np.asarray(v0))
    area = court.receiving_service_court("doubles", p0[0], p0[1])
    for unseen_frames, judged in ((24, False), (6, True)):
        part, shots = _single_shot_rally(np.random.default_rng(8), rig, p0, v0,
                                         keep=slice(unseen_frames, None), occluded=(0, 0))
        first = float(part.frame[part.measured.astype(bool)][0])
        shots = replace(shots, hit_frame=np.array([first]))  # the tracker's: its first point
        row = judge_match(part, shots, "doubles", FPS, FIT_ONLY).shots.iloc[0]
        if judged:
            assert row.serve_call == court.call_for(court.margin_m(*ps[-1, :2], area))
        else:
            assert row.serve_call == "NONE"


def test_calibration_sigma_widens_the_contact_uncertainty(rig):
    """The default config adds the calibration's error (common to the whole flight, absent
    from the triangulation covariances) in quadrature to the fit's."""
    part, shots = _single_shot_rally(np.random.default_rng(6), rig, [0.5, -5.0, 2.6],
                                     [0.0, 13.0, 11.0])
    fit_only = judge_match(part, shots, "singles", FPS, FIT_ONLY).landings.iloc[0]
    default = judge_match(part, shots, "singles", FPS).landings.iloc[0]
    extra = CallConfig().extra_sigma_m
    assert extra > 0 and fit_only.sigma_m < extra
    assert default.sigma_m == pytest.approx(np.hypot(fit_only.sigma_m, extra), rel=1e-6)
    assert default.x_m == fit_only.x_m and default.call == fit_only.call


def test_too_few_points_gives_a_row_that_says_why(rig):
    part, shots = _single_shot_rally(np.random.default_rng(1), rig, [0.5, -5.0, 2.6],
                                     [0.0, 13.0, 11.0], keep=slice(-7, -4))
    # three points are below the evidence a row of nothing in play needs by default
    calls = judge_match(part, shots, "singles", FPS, CallConfig(unplayed_min_points=0))
    row = calls.landings.iloc[0]
    assert row.status == "too_few_points" and "too few points" in row.reason
    assert row.call == "NONE" and np.isnan(row.x_m)
    assert calls.shots.iloc[0].end == "lost"


def test_a_short_track_that_never_crosses_the_net_is_not_a_rally():
    """A hand or racket followed for a few frames between rallies (no flight over the net,
    no landing) gets no rally row: with fewer than unplayed_min_points points it is more
    likely not the shuttle than a rally seen that little; longer, it gets a row that says
    what was tracked. Its frames are no rally's (rally 0)."""
    n = CallConfig().unplayed_min_points
    for points, rows in ((n // 2, 0), (n, 1)):
        junk = _junk_track(100, points, 3.0)
        shots = records.Shots(np.array([1]), np.array([1]), np.array([100]),
                              np.array([100 + points - 1]), np.array([99.5]),
                              junk.xyz_meas_m[:1].copy(), np.array(["lost"], dtype=object))
        calls = judge_match(junk, shots, "singles", FPS)
        assert len(calls.landings) == rows
        if rows:
            assert calls.landings.iloc[0].call == "NONE"
        else:
            assert np.all(calls.track.rally == 0) and len(calls.shots) == 0


def test_the_landing_bench_counts_report_rallies_that_are_no_true_rally(tmp_path):
    """Two true rallies (serve to landing, 1-3 s and 10-12 s); the report has them, one
    more between them (a lost track at 6 s) and a call 0.9 s after the second landing (a
    phantom hit within 0.5 s of that rally): those two are counted, with their frames."""
    truth, report = tmp_path / "matches" / "m" / "truth", tmp_path / "reports" / "m"
    truth.mkdir(parents=True)
    report.mkdir(parents=True)
    pd.DataFrame({"rally": [1, 1, 2], "hit_time_s": [1.0, 2.0, 10.0],
                  "end_time_s": [2.0, 3.0, 12.0]}).to_csv(truth / "shots.csv", index=False)
    pd.DataFrame({"rally": [1, 2], "time_s": [3.0, 12.0]}).to_csv(truth / "landings.csv",
                                                                  index=False)
    pd.DataFrame({"rally": [1, 2, 3, 4], "time_s": [3.01, np.nan, 11.98, 12.9],
                  "status": ["landed", "lost", "landed", "landed"]}).to_csv(
        report / "landings.csv", index=False)
    pd.DataFrame({"rally": [1, 2, 3, 4], "hit_time_s": [1.02, 6.0, 10.01, 12.4]}).to_csv(
        report / "shots.csv", index=False)
    pd.DataFrame({"rally": [1] * 5 + [2] * 3 + [3] * 4 + [4] * 8}).to_csv(
        report / "trajectory.csv", index=False)
    extra = rallies_of_nothing(tmp_path, tmp_path / "matches" / "m")
    assert extra.to_dict("records") == [{"rally": 2, "status": "lost", "points": 3},
                                        {"rally": 4, "status": "landed", "points": 8}]


def test_polynomial_fallback_is_labelled_in_the_output(rig):
    part, shots = _single_shot_rally(np.random.default_rng(2), rig, [0.5, -5.0, 2.6],
                                     [0.0, 13.0, 11.0], occluded=(0, 0))
    last = np.flatnonzero(part.xyz_meas_m[:, 2] > 0.1)[-1]
    part = part.select(np.arange(last - 5, last + 1))  # six points close to the floor
    calls = judge_match(part, shots, "singles", FPS)
    row = calls.landings.iloc[0]
    assert row.model == "poly" and calls.shots.iloc[0].model == "poly"
    assert row.status == "landed" and row.call in ("IN", "OUT")


def test_spurious_hit_before_a_short_last_shot_is_merged_back(rig):
    """The tracker cut the final descent after a false hit: the last 'shot' has too few
    points, but with the previous one it is one drag flight, so the landing is called."""
    part, shots = _single_shot_rally(np.random.default_rng(7), rig, [0.5, -5.0, 2.6],
                                     [0.0, 13.0, 11.0], occluded=(0, 0))
    flight_rows = np.flatnonzero(part.xyz_meas_m[:, 2] > 0.1)
    cut = flight_rows[-4]  # the last four flight points (and the rest) become shot 2
    shot = np.where(np.arange(len(part)) >= cut, 2, 1)
    part = records.Track(**{**{f: getattr(part, f) for f in part.__dataclass_fields__},
                            "shot": shot})
    two = records.Shots(np.array([1, 1]), np.array([1, 2]),
                        np.array([part.frame[0], part.frame[cut]]),
                        np.array([part.frame[cut - 1], part.frame[-1]]),
                        np.array([FPS, float(part.frame[cut])]),
                        np.vstack([shots.hit_xyz_m, part.xyz_meas_m[cut]]),
                        np.array(["hit", "still"], dtype=object))
    row = judge_match(part, two, "singles", FPS).landings.iloc[0]
    assert row.status == "landed" and row.model == "drag"
    _, ps, _, _ = flight.integrate_until_floor(np.array([0.5, -5.0, 2.6]),
                                               np.array([0.0, 13.0, 11.0]))
    err = np.hypot(row.x_m - ps[-1, 0], row.y_m - ps[-1, 1])
    assert err < 4 * row.sigma_m


def test_track_lost_high_up_gives_no_landing(rig):
    part, shots = _single_shot_rally(np.random.default_rng(3), rig, [0.5, -5.0, 2.6],
                                     [0.0, 13.0, 11.0])
    high = np.flatnonzero(part.xyz_meas_m[:, 2] > 3.0)
    part = part.select(np.arange(0, high[-1] + 1))  # track ends 3 m up, still rising/falling
    calls = judge_match(part, shots, "singles", FPS)
    row = calls.landings.iloc[0]
    assert row.status == "lost" and row.call == "NONE" and np.isnan(row.x_m)


def _lost_from(part, z_m):
    """The track up to its last point above ``z_m`` (lost from sight there, coming down)."""
    return part.select(np.arange(0, np.flatnonzero(part.xyz_meas_m[:, 2] > z_m)[-1] + 1))


def test_a_lift_lost_a_metre_up_coming_down_steeply_is_called(rig):
    """A lift falls near terminal speed at the end (6 m/s): lost 0.82-0.87 m up, it meets
    the floor within max_landing_gap_s of its last point, and the time is what limits the
    extrapolation: it is called, its contact within 4 sigma of the true one."""
    p0, v0 = [0.5, -5.0, 1.0], [0.0, 14.0, 14.0]
    part, shots = _single_shot_rally(np.random.default_rng(5), rig, p0, v0, occluded=(0, 0))
    part = _lost_from(part, 0.82)
    calls = judge_match(part, shots, "singles", FPS)
    row = calls.landings.iloc[0]
    assert row.status == "landed" and 0.12 < row.extrapolated_s <= 0.15
    _, ps, _, _ = flight.integrate_until_floor(np.array(p0), np.array(v0))
    assert np.hypot(row.x_m - ps[-1, 0], row.y_m - ps[-1, 1]) < 4 * row.sigma_m


def test_a_smash_lost_higher_than_a_shuttle_falls_in_the_gap_is_not_called(rig):
    """A steep smash lost 1.1-1.2 m up meets the floor within max_landing_gap_s too, but
    faster than any shuttle falls on its own: a defender may yet return it unseen. No call."""
    part, shots = _single_shot_rally(np.random.default_rng(6), rig, [0.0, -1.0, 3.2],
                                     [0.0, 18.0, -16.0], occluded=(0, 0))
    part = _lost_from(part, 1.1)
    calls = judge_match(part, shots, "singles", FPS)
    row = calls.landings.iloc[0]
    assert row.status == "lost" and row.call == "NONE"
    c = contact(fit_flight(part.frame / FPS, part.xyz_meas_m), FPS, 0.0)
    assert c.ok and c.extrapolated_s <= CallConfig().max_landing_gap_s


def test_shuttle_into_the_net_is_not_called(rig):
    part, shots = _single_shot_rally(np.random.default_rng(4), rig, [0.0, -3.0, 1.0],
                                     [0.0, 5.0, 1.0])  # falls short of the net
    calls = judge_match(part, shots, "singles", FPS)
    row = calls.landings.iloc[0]
    assert row.status == "net" and row.call == "NONE"
    assert calls.shots.iloc[0].end == "net" and calls.shots.iloc[0].serve_call == "NONE"


def test_confidence_of_fitted_landings_is_calibrated():
    """Seeded trials of whole fits landing within millimetres of a line (binocular rig: the
    worst depth): of the calls made with confidence >= 0.95, at least ~95 % are right."""
    rng = np.random.default_rng(8)
    cams = make_rig("binocular", (1280, 720), rng)
    area = court.rally_area("doubles")
    # clear and smash to the back line, drop and smash to a side line
    bases = [([0.5, -5.2, 2.6], [-0.3, 30.0, 20.0]), ([0.3, 2.0, 2.8], [0.5, -40.0, -6.0]),
             ([-1.0, -3.0, 2.7], [0.8, 12.0, 1.5]), ([0.5, -4.0, 2.9], [1.5, 45.0, -10.0])]
    right, conf, inside = [], [], []
    for trial in range(32):
        p0, v0 = bases[trial % len(bases)]
        p0, v0 = np.asarray(p0, float), np.asarray(v0, float)
        _, ps, _, tc = flight.integrate_until_floor(p0, v0, step_s=1e-3)
        landing = ps[-1, :2]
        # move the flight (translation invariant) to land near the side or back line
        if trial % 4 >= 2:
            edge = np.array([np.sign(landing[0] + 1e-9) * area.x_max, landing[1]])
        else:
            edge = np.array([landing[0], np.sign(landing[1]) * area.y_max])
        shift = edge - landing + rng.uniform(-0.05, 0.05, 2)
        p0 = p0 + np.r_[shift, 0.0]
        f = ShotFlight(1.0, p0, v0, 1.0 + tc, 1.0 + tc, landing + shift)
        part = measure_flight(rng, cams, f, 1, 1, True, Sim3DConfig())
        shots = records.Shots(np.array([1]), np.array([1]), np.array([part.frame.min()]),
                              np.array([part.frame.max()]), np.array([FPS]), p0[None],
                              np.array(["still"], dtype=object))
        row = judge_match(part, shots, "doubles", FPS, FIT_ONLY).landings.iloc[0]
        assert row.status == "landed", row.reason
        true_call = court.call_for(court.margin_m(*f.landing_xy_m, area))
        right.append(row.call == true_call)
        conf.append(row.confidence)
        e = np.array([row.x_m, row.y_m]) - f.landing_xy_m
        cov = np.array([[row.cov_xx_m2, row.cov_xy_m2], [row.cov_xy_m2, row.cov_yy_m2]])
        inside.append(e @ np.linalg.solve(cov, e) < 5.991)  # the 95 % error ellipse
    right, conf = np.array(right), np.array(conf)
    sure = conf >= 0.95
    assert sure.sum() >= 12 and (~sure).sum() >= 6  # the trials do probe the close calls
    assert right[sure].mean() >= 0.9  # ~95 %, with the slack a few dozen trials need
    assert np.mean(inside) >= 0.85


# --- the systematic errors: calibration (bootstrap re-calibrations) and centroid bias ---


def _shifted_world(cam, delta_m: np.ndarray):
    """The camera as it would be calibrated if the court frame were off by delta (m): it
    maps court point X where the nominal camera maps X - delta (T' = T - R delta)."""
    from dataclasses import replace

    return replace(cam, T=cam.T - cam.R @ delta_m)


def _crossing_shift(v: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Where a flight translated by D (3,) crosses the floor, relative to where it did:
    ``D_xy - v_xy D_z / v_z`` (v the velocity at the crossing; first order)."""
    return D[:2] - v[:2] * D[2] / v[2]


def test_systematic_cov_of_translated_courts_is_the_translated_crossing(rig):
    """Re-calibrations that each see the court frame off by a known delta_k re-triangulate
    every point at X + delta_k, so the flight (translation invariant) is translated and its
    contact moves by the crossing shift: the covariance is their mean square."""
    rng = np.random.default_rng(5)
    part, _ = _single_shot_rally(rng, rig, [0.5, -5.0, 2.6], [0.0, 13.0, 11.0])
    data = (part.time_s, part.xyz_meas_m, part.cov_meas_m2)
    fit = fit_flight(*data)
    c = contact(fit, FPS)
    deltas = rng.normal(0.0, [0.004, 0.009, 0.003], (40, 3))
    samples = {k: tuple(_shifted_world(rig[k], d) for d in deltas) for k in ("left", "right")}
    spread = CalibrationSpread(dict(rig), samples, {"left": 0.3, "right": 0.3})
    shifts = np.array([_crossing_shift(c.vel_mps, d) for d in deltas])
    expected = shifts.T @ shifts / len(shifts)
    got = systematic_cov_xy(spread, fit, c, data, centroid_bias_px=0.0)
    assert np.allclose(got, expected, rtol=0.02, atol=1e-9)
    # the centroid bias alone: four pixel axes, each a small extra term
    still = {k: (rig[k], rig[k]) for k in ("left", "right")}
    bias = systematic_cov_xy(CalibrationSpread(dict(rig), still, {}), fit, c, data, 0.2)
    assert np.all(np.isfinite(bias)) and 0 < np.sqrt(np.trace(bias)) < 0.01


def _retriangulated(part, truth, cal):
    """The flight as a rig calibrated as ``cal`` sees it: the true cameras' pixels of every
    measured point triangulated with cal."""
    from dataclasses import replace

    from hawkeye.stereo import refine_points

    xyz = part.xyz_meas_m
    moved = refine_points(cal, truth["left"].project(xyz), truth["right"].project(xyz), xyz,
                          iterations=4)[0]
    return replace(part, xyz_meas_m=moved)


def test_bootstrap_predicts_the_landing_error_of_repeated_calibrations(rig):
    """The bootstrap of one calibration, pushed through the fit, predicts how the called
    landing moves over independent re-clicks of the landmarks (each re-calibrated, the same
    flight re-triangulated and refitted): mean chi2 (2 dof) of the actual shifts ~2."""
    from hawkeye import render
    from hawkeye.calibration import calibrate_tsai, resample_camera
    from hawkeye.simulate import _landmarks_for

    rng = np.random.default_rng(21)
    part, shots = _single_shot_rally(rng, rig, [-1.0, 5.0, 2.7], [-1.5, -13.0, 10.0])
    lens = {k: render.Lens(rig[k]) for k in ("left", "right")}

    def calibrate():
        out = {}
        for k in ("left", "right"):
            lm = _landmarks_for(lens[k], rng, 0.4)
            out[k] = (calibrate_tsai(lm.xyz_m, lm.uv_px, (1280, 720), names=lm.names,
                                     principal_point_px=(639.5, 359.5)), lm)
        return out

    first = calibrate()
    samples = {k: tuple(resample_camera(r, lm.xyz_m, 48, rng)[0]) for k, (r, lm) in first.items()}
    spread = CalibrationSpread({k: r.camera for k, (r, _) in first.items()}, samples, {})
    no_cal = CallConfig(extra_sigma_m=0.0, centroid_bias_px=0.0)
    base = judge_match(part, shots, "singles", FPS, no_cal).landings.iloc[0]
    with_cal = judge_match(part, shots, "singles", FPS, no_cal, spread).landings.iloc[0]

    def cov(row):
        return np.array([[row.cov_xx_m2, row.cov_xy_m2], [row.cov_xy_m2, row.cov_yy_m2]])

    C = cov(with_cal) - cov(base)
    chi2 = []
    for _ in range(12):
        cal = {k: r.camera for k, (r, _) in calibrate().items()}
        row = judge_match(_retriangulated(part, rig, cal), shots, "singles", FPS,
                          no_cal).landings.iloc[0]
        e = np.array([row.x_m - base.x_m, row.y_m - base.y_m])
        chi2.append(e @ np.linalg.solve(C, e))
    # mean of 12 chi2(2) draws: sd 2 / sqrt(12) = 0.58; a covariance from 48 samples about one
    # noisy calibration is itself good to ~30 %: at most 2 * 1.7 + 3 sd; below 0.4 only if
    # the covariance were several times too large (P < 1e-3 at 1.7 times)
    assert 0.4 < np.mean(chi2) < 2 * 1.7 + 1.7, chi2


def test_calibration_uncertainty_round_trips_through_cameras_json(tmp_path, rig):
    from hawkeye import render
    from hawkeye.calibration import read_uncertainty, run_calibration
    from hawkeye.simulate import _landmarks_for
    from hawkeye.workspace import Rig

    rng = np.random.default_rng(8)
    r = Rig(tmp_path / "r")
    r.path.mkdir()
    for c in ("left", "right"):
        r.write_landmarks(c, _landmarks_for(render.Lens(rig[c]), rng, 0.3))
    r.write_rig_info({"image_size": [1280, 720], "principal_point_px": [639.5, 359.5]})
    rc = run_calibration(r.path, echo=lambda _line: None, n_uncertainty_samples=6)
    spread = read_uncertainty(r.cameras_path, r.read_cameras())
    assert spread.n_samples == 6 and 0.15 < spread.sigma_px["left"] < 0.6
    X = np.array([[1.0, 4.0, 0.0]])
    for c in ("left", "right"):
        nominal = rc.cameras[c].project(X)
        moved = np.array([s.project(X)[0] for s in spread.samples[c]])
        # the samples differ from the fit by a fraction of a pixel, not at all or wildly
        assert 1e-4 < np.abs(moved - nominal).max() < 2.0
    assert read_uncertainty(tmp_path / "r" / "cameras.json", rc.cameras) is not None
    with_spread = judge_match(*_single_shot_rally(np.random.default_rng(6), rig,
                                                  [0.5, -5.0, 2.6], [0.0, 13.0, 11.0]),
                              "singles", FPS, calibration=spread).landings.iloc[0]
    fit_only = judge_match(*_single_shot_rally(np.random.default_rng(6), rig,
                                               [0.5, -5.0, 2.6], [0.0, 13.0, 11.0]),
                           "singles", FPS, FIT_ONLY).landings.iloc[0]
    assert with_spread.sigma_m > fit_only.sigma_m and with_spread.call == fit_only.call


def test_a_first_shot_landing_far_outside_the_court_gets_no_serve_call(rig):
    """A segmentation whose first 'shot' would meet the floor 3 m behind the court (a
    fragment of another flight, not a serve anyone played) gets serve_call NONE, not a
    confident OUT; the same rally with a real serve is judged."""
    rng = np.random.default_rng(12)
    config = Sim3DConfig(outlier_fraction=0.0)
    parts = []
    for v0 in ([-2.0, -50.0, 20.0], [-2.0, -14.0, 12.0]):  # lands at y ~ -10.0 / inside
        p0 = np.array([0.5, 2.5, 1.0])
        _, ps, _, tc = flight.integrate_until_floor(p0, np.array(v0))
        serve = ShotFlight(1.0, p0, np.array(v0), 1.0 + 0.5 * tc, 1.0 + tc, ps[-1, :2].copy())
        p1, v1 = ps[len(ps) // 2], np.array([0.5, 12.0, 9.0])  # returned half way
        _, ps2, _, tc2 = flight.integrate_until_floor(p1, v1)
        back = ShotFlight(serve.t_end_s, p1, v1, serve.t_end_s + tc2, serve.t_end_s + tc2,
                          ps2[-1, :2].copy())
        track = records.Track.concat([measure_flight(rng, rig, serve, 1, 1, False, config),
                                      measure_flight(rng, rig, back, 1, 2, True, config)])
        first = track.frame[track.shot == 2].min()
        shots = records.Shots(np.array([1, 1]), np.array([1, 2]),
                              np.array([track.frame.min(), first]),
                              np.array([first - 1, track.frame.max()]),
                              np.array([FPS, float(first)]), np.vstack([p0, p1]),
                              np.array(["hit", "still"], dtype=object))
        parts.append([judge_match(track, shots, "singles", FPS, cfg).shots.iloc[0] for cfg in
                      (FIT_ONLY, CallConfig(extra_sigma_m=0.0, serve_max_outside_m=10.0))])
    (far, far_unchecked), (real, _) = parts
    assert far.serve_call == "NONE"
    assert far_unchecked.serve_call == "OUT"  # what it would have been called without the gate
    assert real.serve_call == "IN" and bool(real.serve_extrapolated)


BROADCAST = Path(__file__).resolve().parents[2] / "shared" / "data" / \
    "coachai-broadcast-denmark-open-2019"


@pytest.mark.skipif(not BROADCAST.is_dir(), reason="shared broadcast data absent")
def test_real_broadcast_landings_are_called_as_the_umpires_did():
    """A real broadcast court (Denmark Open 2019): the camera from its court lines, and the
    annotated landing pixels of the 25 rallies of set 1 that ended on a landing put on the
    floor and called against the singles in-area. The annotated outcomes agree except for one
    landing the annotation puts 9-11 cm inside a sideline (a 1 px click there is 16 mm, so
    the click or the outcome is wrong there, not the call); our floor points agree with the
    dataset's own homography to within a few annotation pixels."""
    from hawkeye.benchmarks.broadcast import (
        annotated_landings,
        broadcast_camera,
        homography_floor_m,
    )

    cam = broadcast_camera(BROADCAST)
    assert not isinstance(cam, str), cam
    rows = annotated_landings(BROADCAST)
    assert len(rows) == 25 and set(rows["outcome"]) == {"IN", "OUT"}
    uv = rows[["u_px", "v_px"]].to_numpy()
    xy = cam.floor_points(uv)[:, :2]
    area = court.rally_area("singles")
    margin = court.margin_m(xy[:, 0], xy[:, 1], area)
    calls = court.call_for(margin)
    wrong = calls != rows["outcome"].to_numpy()
    assert wrong.sum() <= 1 and np.all(np.abs(margin[wrong]) < 0.15), rows[wrong]
    assert np.all(np.linalg.norm(xy - homography_floor_m(BROADCAST, uv), axis=1) < 0.1)


def test_a_shuttle_lying_on_the_floor_does_not_count_as_a_rally_of_nothing_s_flight():
    """A hand followed for 12 frames, falling, then lost; later the last rally's shuttle lying
    where it landed joins the same track (as on a 360p wide rig), moving away from the net.
    The points at rest come after the flight's fitted floor contact and only the 12 count:
    too few for a flight first seen leaving the net, or for a row of nothing in play."""
    t_fly = np.arange(12) / FPS
    pos, _ = flight.integrate(np.array([1.2, 2.4, 0.9]), np.array([5.0, 0.0, 0.0]), t_fly)
    t_rest = (70 + np.arange(40)) / FPS
    rest = np.tile([[3.4, 2.4, 0.03]], (40, 1))  # its blob's centroid, 3 cm up
    t = np.r_[t_fly, t_rest] + 10.0
    xyz = np.vstack([pos, rest])
    n = len(t)
    cov = np.tile(np.eye(3) * 0.005**2, (n, 1, 1))
    nan2 = np.full((n, 2), np.nan)
    frames = np.round(t * FPS).astype(int)
    track = records.Track(frames, t, xyz, np.zeros((n, 3)), np.ones(n, bool), nan2, nan2,
                          xyz, cov, np.ones(n, int), np.ones(n, int))
    shots = records.Shots(np.array([1]), np.array([1]), np.array([frames[0]]),
                          np.array([frames[-1]]), np.array([frames[0] - 0.5]),
                          xyz[:1].copy(), np.array(["still"], dtype=object))
    assert n >= CallConfig().unplayed_min_points > 12
    calls = judge_match(track, shots, "singles", FPS)
    assert len(calls.landings) == 0 and np.all(calls.track.rally == 0)


def test_a_flight_followed_only_from_the_net_tape_falls_back_on_the_hitters_side(rig):
    """A shot from the far half (y > 0) touches the net tape and drops back into that half.
    The tracker followed the approach, lost the shuttle at the tape, and its next track (the
    drop from the tape, first seen just past the net plane) was taken for a new shot whose
    hit the fit puts below the floor. Seen alone, that drop leaves the net: a landing IN.
    No racket hits below the floor: the drop is the far shot's, and a net fault. (The real
    rally 11-47-21 of the NYCU rig, as its labels show it.)"""
    rng = np.random.default_rng(11)
    approach, _ = _single_shot_rally(rng, rig, [0.3, 4.0, 2.2], [0.0, -10.0, 2.0],
                                     occluded=(0, 0))
    approach = approach.select(np.flatnonzero(approach.xyz_meas_m[:, 1] > 0.6))
    drop, _ = _single_shot_rally(rng, rig, [0.05, 0.03, 1.40], [0.0, 1.2, 2.5],
                                 occluded=(0, 0))  # bounced up off the tape
    later = int(approach.frame.max()) + 60 - int(drop.frame.min())
    drop = records.Track(**{**{f: getattr(drop, f) for f in drop.__dataclass_fields__},
                            "frame": drop.frame + later, "time_s": drop.time_s + later / FPS,
                            "shot": np.full(len(drop), 2)})
    track = records.Track.concat([approach, drop])
    hits = records.Shots(
        np.array([1, 1]), np.array([1, 2]),
        np.array([approach.frame.min(), drop.frame.min()]),
        np.array([approach.frame.max(), drop.frame.max()]),
        np.array([FPS, float(drop.frame.min()) - 48.0]),  # where the two fits met
        np.array([[0.3, 4.0, 2.2], [0.1, -0.4, -0.2]]),
        np.array(["hit", "still"], dtype=object))
    calls = judge_match(track, hits, "singles", FPS)
    assert calls.shots.iloc[1].hit_z_m < 0  # the drop's "hit", fitted below the floor
    row = calls.landings.iloc[0]
    assert row.status == "net" and row.call == "NONE", row.reason
    # a hit that a racket can make (above the floor) leaves the drop a shot of its own
    raised = records.Shots(hits.rally, hits.shot, hits.first_frame, hits.last_frame,
                           np.array([FPS, float(drop.frame.min()) - 1.0]), hits.hit_xyz_m,
                           hits.end)
    assert judge_match(track, raised, "singles", FPS).landings.iloc[0].status == "landed"


def test_a_hand_followed_before_the_serve_is_no_shot_the_serve_falls_back_to(rig):
    """A hand carrying the shuttle in the far half (6 points, 0.8 m up) is followed 1 s
    before a long serve from the near half. The tracker's hit of the serve is then put
    below the floor (a rendered match of the landing bench: a serve climbing at 32 m/s,
    hit fitted 0.28 m under the floor). The serve lands in the far half, on the hand's side:
    that is no net fault, as the serve does not come down from the hand's track (which
    ended 0.9 s before the serve was first seen)."""
    rng = np.random.default_rng(12)
    p0, v0 = [0.8, -1.9, 1.0], [-1.5, 13.0, 20.0]
    serve, _ = _single_shot_rally(rng, rig, p0, v0, occluded=(0, 0))
    hand, _ = _single_shot_rally(rng, rig, [2.7, 5.4, 0.8], [0.3, 0.2, 0.1], keep=slice(0, 6),
                                 occluded=(0, 0))
    earlier = int(serve.frame.min()) - int(hand.frame.max()) - 110
    hand = records.Track(**{**{f: getattr(hand, f) for f in hand.__dataclass_fields__},
                            "frame": hand.frame + earlier, "time_s": hand.time_s + earlier / FPS})
    serve = records.Track(**{**{f: getattr(serve, f) for f in serve.__dataclass_fields__},
                             "shot": np.full(len(serve), 2)})
    track = records.Track.concat([hand, serve])
    first = float(serve.frame.min())
    hits = records.Shots(
        np.array([1, 1]), np.array([1, 2]), np.array([hand.frame.min(), serve.frame.min()]),
        np.array([hand.frame.max(), serve.frame.max()]),
        np.array([float(hand.frame.min()) - 0.5, first - 8.0]),  # 8 frames early: z < 0
        np.array([[2.7, 5.4, 0.8], [0.8, -2.3, -0.3]]), np.array(["hit", "lost"], dtype=object))
    calls = judge_match(track, hits, "singles", FPS)
    assert calls.shots.iloc[-1].hit_z_m < 0  # the serve's "hit", fitted below the floor
    _, ps, _, _ = flight.integrate_until_floor(np.asarray(p0, float), np.asarray(v0, float))
    assert ps[-1, 1] > 0  # the hand's side
    row = calls.landings.iloc[0]
    assert row.status == "landed", row.reason
    assert np.hypot(row.x_m - ps[-1, 0], row.y_m - ps[-1, 1]) < 0.05


def test_a_flight_faster_than_any_shuttle_does_not_start_play(rig):
    """13 points crossing the net plane, first seen at about 200 m/s (faster than the
    fastest smash measured, 157 m/s), then lost 2 m up: a binocular rig's false pairing at
    metre-wide depth errors (one was fitted at 316 m/s), not a serve, so no rally. The
    same 13 points at a shuttle's speed are one (its row says it was lost)."""
    def rally_rows(y0, v0):
        part, shots = _single_shot_rally(np.random.default_rng(13), rig, [1.0, y0, 2.4], v0,
                                         keep=slice(0, 13), occluded=(0, 0))
        assert part.xyz_meas_m[:, 1].min() < 0 < part.xyz_meas_m[:, 1].max()
        return judge_match(part, shots, "singles", FPS).landings

    assert len(rally_rows(-3.0, [10.0, 300.0, -5.0])) == 0
    slower = rally_rows(-0.6, [2.0, 30.0, -1.0])
    assert len(slower) == 1 and slower.iloc[0].status == "lost"


def _glimpse_after(rig, track, shots, rally, after_s):
    """The last 8 points before the floor of a short drop on the far court (never near the
    net), as tracked rally ``rally``, starting ``after_s`` after the end of ``track``."""
    part, _ = _single_shot_rally(np.random.default_rng(7), rig, [-1.0, 4.5, 1.2],
                                 [0.0, 2.0, -2.0], occluded=(0, 0))
    airborne = np.flatnonzero(part.xyz_m[:, 2] > 0.05)
    part = part.select(airborne[-8:])
    shift = int(track.frame.max() + after_s * FPS) - int(part.frame.min())
    part = replace(part, frame=part.frame + shift, time_s=part.time_s + shift / FPS,
                   rally=np.full(len(part), rally), shot=np.ones(len(part), int))
    glimpse = records.Shots(np.array([rally]), np.array([1]), part.frame[:1].copy(),
                            part.frame[-1:].copy(), part.frame[:1].astype(float),
                            part.xyz_meas_m[:1].copy(), np.array(["lost"], dtype=object))
    return records.Track.concat([track, part]), records.Shots.concat([shots, glimpse])


@pytest.mark.parametrize("after_s, rallies", [(0.4, 1), (1.5, 1), (3.0, 2)])
def test_a_glimpse_landing_just_after_a_landing_is_no_rally(rig, after_s, rallies):
    """A rally lands; 0.4 or 1.5 s later 8 points come down to the floor on the far court,
    never near the net (a false pairing, a player, the shuttle picked up): nobody serves
    that soon after a landing, so no rally row and no call. 3 s later the same glimpse is a
    rally seen only at its landing, and is called."""
    rng = np.random.default_rng(12)
    track, shots, _ = simulate_match_3d(rng, rig, "singles", 1, Sim3DConfig(max_shots=2))
    track, shots = _glimpse_after(rig, track, shots, 2, after_s)
    calls = judge_match(track, shots, "singles", FPS, FIT_ONLY)
    assert len(calls.landings) == rallies
    assert list(calls.landings.status) == ["landed"] * rallies


def _approach_and_drop(rig, rng, approach_p0, approach_v0, keep_y, drop_p0, drop_v0,
                       gap_frames=60):
    """Two shots of one rally: an approach (its points where keep_y(y) holds) and, gap_frames
    after its last point, a second flight from drop_p0; the tracker's hit of the second at
    its first point (as when the two are out of sight of each other)."""
    first, _ = _single_shot_rally(rng, rig, approach_p0, approach_v0, occluded=(0, 0))
    first = first.select(np.flatnonzero(keep_y(first.xyz_m[:, 1])
                                        & (first.xyz_m[:, 2] > 0.05)))
    second, _ = _single_shot_rally(rng, rig, drop_p0, drop_v0, occluded=(0, 0))
    later = int(first.frame.max()) + gap_frames - int(second.frame.min())
    second = replace(second, frame=second.frame + later, time_s=second.time_s + later / FPS,
                     shot=np.full(len(second), 2))
    track = records.Track.concat([first, second])
    shots = records.Shots(
        np.array([1, 1]), np.array([1, 2]),
        np.array([first.frame.min(), second.frame.min()]),
        np.array([first.frame.max(), second.frame.max()]),
        np.array([FPS, float(second.frame.min()) - 0.5]),
        np.array([approach_p0, drop_p0], float), np.array(["hit", "lost"], dtype=object))
    return track, shots


@pytest.mark.parametrize("drop_y, status", [(1.0, "net"), (-1.0, "landed")])
def test_a_shuttle_off_the_net_below_the_tape_is_a_fault_on_its_hitters_side(rig, drop_y,
                                                                             status):
    """A shot from the far half (y > 0) flies into the net under the tape; the tracker
    follows it to the net, loses it while it hangs there (0.5 s), and follows the drop from
    the net as a new flight (the NYCU rally 11-47-21, as its labels show it). Coming down
    in the hitter's half, it is a fault (`net`); rolled over and coming down on the far
    side, it is called on the lines."""
    rng = np.random.default_rng(21)
    track, shots = _approach_and_drop(
        rig, rng, [0.3, 3.5, 1.8], [0.0, -12.0, 1.0], lambda y: y > 0.02,
        [0.05, 0.03 * np.sign(drop_y), 1.40], [0.0, 0.6 * drop_y, -1.5])
    calls = judge_match(track, shots, "singles", FPS)
    row = calls.landings.iloc[0]
    assert row.status == status, row.reason
    assert (row.call == "NONE") == (status == "net")


def test_a_net_shot_taken_just_past_the_net_is_no_fault(rig):
    """The incoming shot crosses the net and is lost 10 cm past it; the net shot played
    from 12 cm off the net, at the tape's height, lifts back over and comes down in the
    first hitter's half: a shot like any other, called on the lines (the flight before it
    crossed the net, so the shuttle did not come off the net)."""
    rng = np.random.default_rng(22)
    track, shots = _approach_and_drop(
        rig, rng, [0.3, -3.5, 1.8], [0.0, 12.0, 1.0], lambda y: y < 0.10,
        [0.1, 0.12, 1.45], [0.0, -2.5, 5.0], gap_frames=6)
    row = judge_match(track, shots, "singles", FPS).landings.iloc[0]
    assert row.status == "landed" and row.call in ("IN", "OUT"), row.reason


def test_a_glimpse_just_after_a_net_fault_is_no_rally(rig):
    """A rally ends in the net; 1 s later 8 points come down to the floor (the shuttle
    picked up, a player): no rally row, as after a landing."""
    part, shots = _single_shot_rally(np.random.default_rng(4), rig, [0.0, -3.0, 1.0],
                                     [0.0, 5.0, 1.0])  # falls short of the net
    track, shots = _glimpse_after(rig, part, shots, 2, 1.0)
    calls = judge_match(track, shots, "singles", FPS)
    assert list(calls.landings.status) == ["net"]


def test_calls_made_as_the_tracker_commits_rallies_equal_the_calls_at_the_end():
    """The pipeline calls each rally once the tracker has committed it, during the match;
    the landings, shots and renumbered track are those of judge_match on the whole. Each
    was called provisionally before that, when its shuttle was first seen at rest (these
    synthetic rallies end at the net: the landings' provisional calls are checked on a
    rendered match in test_pipeline)."""
    from hawkeye import stereo, tracking
    from hawkeye.benchmarks.tracking import synthetic_detections, synthetic_match
    from hawkeye.line_calls import MatchJudge

    rng = np.random.default_rng(7)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=4)
    dets, _ = synthetic_detections(cams, truth, rng, clutter_per_frame=2.0)
    points = stereo.match_frames(cams, dets["left"], dets["right"])
    feed, judge, parts = tracking.TrackerFeed(FPS), MatchJudge("doubles", FPS), 0
    first_word = []  # (batch's last frame, provisional landing row)
    for last in range(23, truth.n_frames, 24):
        feed.add(points.select(np.flatnonzero((points.frame > last - 24)
                                              & (points.frame <= last))), last)
        for part in feed.take_provisional():
            first_word += [(last, row) for row in judge.preview(part.track, part.shots)]
        for part in feed.take_committed():
            judge.add(part.track, part.shots)
            parts += 1
    called_live = len(judge.landing_rows)
    result = feed.finish(truth.n_frames)
    judge.add(result.track, result.shots)
    live = judge.result(result.track)
    at_end = judge_match(result.track, result.shots, "doubles", FPS)
    assert parts >= 2 and called_live >= 3 and len(at_end.landings) >= 4
    # each rally had its first word before it was committed, with the final's status
    assert len(first_word) >= len(at_end.landings)
    for row in at_end.landings.itertuples():
        early = [r for _, r in first_word if r["rally"] == row.rally]
        assert early and early[0]["status"] == row.status
    pd.testing.assert_frame_equal(live.landings, at_end.landings)
    pd.testing.assert_frame_equal(live.shots, at_end.shots)
    np.testing.assert_array_equal(live.track.rally, at_end.track.rally)
    np.testing.assert_array_equal(live.track.shot, at_end.track.shot)


def test_provisional_calls_are_numbered_after_the_rallies_not_yet_committed():
    """A rally called provisionally while the one before it still waits for its commit is
    numbered after that one (its provisional call said rally 2 for the third rally)."""
    from hawkeye import stereo, tracking
    from hawkeye.benchmarks.tracking import synthetic_detections, synthetic_match
    from hawkeye.line_calls import MatchJudge

    rng = np.random.default_rng(7)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=3)
    dets, _ = synthetic_detections(cams, truth, rng, clutter_per_frame=2.0)
    points = stereo.match_frames(cams, dets["left"], dets["right"])
    whole = tracking.track_points(points, FPS, truth.n_frames)
    at_end = judge_match(whole.track, whole.shots, "doubles", FPS).landings
    assert len(at_end) == 3

    def part(k):
        return whole.track.select(whole.track.rally == k), whole.shots.select(
            whole.shots.rally == k)

    judge = MatchJudge("doubles", FPS)
    assert [r["rally"] for r in judge.preview(*part(1))] == [1]
    assert [r["rally"] for r in judge.preview(*part(2))] == [2]  # rally 1 not added yet
    assert [r["rally"] for r in judge.preview(*part(2))] == [2]  # previewed again
    judge.add(*part(1))
    assert [r["rally"] for r in judge.preview(*part(3))] == [3]
    judge.add(*part(2))
    judge.add(*part(3))
    assert [r["rally"] for r in judge.landing_rows] == [1, 2, 3]
