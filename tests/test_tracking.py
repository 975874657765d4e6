"""3D tracker: round trips on synthetic matches projected through simulated rigs."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from hawkeye import flight, line_calls, stereo, tracking
from hawkeye.benchmarks.tracking import score, synthetic_detections, synthetic_match
from hawkeye.records import Detections, Points3D
from hawkeye.simulate import make_rig

FPS = 60.0


def _points_of_flight(p0, v0, frames, rng, sigma_m=0.005):
    pos, _ = flight.integrate(p0, v0, frames / FPS)
    n = len(frames)
    cov = np.tile(np.eye(3) * sigma_m**2, (n, 1, 1))
    meas = pos + rng.normal(0, sigma_m, (n, 3))
    unknown = np.full((n, 2), np.nan)  # pixels not simulated
    return pos, Points3D(frames.astype(int), meas, cov, unknown, unknown.copy(), np.zeros(n))


def test_propagate_matches_the_flight_integrator():
    cfg = tracking.TrackerConfig()
    p0, v0 = np.array([0.0, -5.0, 2.5]), np.array([2.0, 40.0, -8.0])
    pos, vel = flight.integrate(p0, v0, [0.1, 0.3])
    s = tracking.propagate(np.hstack([p0, v0])[None], 0.1, cfg)[0]
    assert np.allclose(s[:3], pos[0], atol=1e-5) and np.allclose(s[3:], vel[0], atol=1e-4)
    back = tracking.propagate(s[None], -0.1, cfg)[0]
    assert np.allclose(back, np.hstack([p0, v0]), atol=1e-4)


def test_propagate_runs_each_state_on_its_own_and_a_resting_shuttle_does_not_fall():
    cfg = tracking.TrackerConfig()
    rng = np.random.default_rng(5)
    states = np.hstack([rng.uniform([-3, -6, 0.5], [3, 6, 4], (8, 3)),
                        rng.uniform(-30, 30, (8, 3))])
    together = tracking.propagate(states, 0.05, cfg)
    alone = np.vstack([tracking.propagate(s[None], 0.05, cfg) for s in states])
    assert np.array_equal(together, alone)
    for s, out in zip(states, together, strict=True):
        pos, vel = flight.integrate(s[:3], s[3:], [0.05])
        assert np.allclose(out[:3], pos[0], atol=1e-5) and np.allclose(out[3:], vel[0], atol=1e-4)
    resting = np.array([[1.0, 2.0, 0.02, 0.1, 0.0, 0.0]])  # on the floor, barely moving:
    out = tracking.propagate(resting, 0.5, cfg)[0]  # no gravity, no drag
    assert np.allclose(out, [1.05, 2.0, 0.02, 0.1, 0.0, 0.0], atol=1e-12)
    assert np.array_equal(tracking.propagate(states, 0.0, cfg), states)


@pytest.mark.parametrize("seed", [0, 1])
def test_filter_on_one_flight_is_better_than_the_measurements(seed):
    rng = np.random.default_rng(seed)
    v0 = np.array([rng.uniform(-2, 2), rng.uniform(18, 30), rng.uniform(5, 15)])
    p0 = np.array([0.5, -5.0, 1.2])
    _, _, _, t_land = flight.integrate_until_floor(p0, v0)
    frames = np.arange(0, int(t_land * FPS))
    truth, pts = _points_of_flight(p0, v0, frames, rng)
    res = tracking.track_points(pts, FPS, 80)
    tr = res.track
    assert len(tr) == len(frames) and tr.measured.all()
    err_f = np.linalg.norm(tr.xyz_m[10:] - truth[10:], axis=1)
    err_m = np.linalg.norm(pts.xyz_m[10:] - truth[10:], axis=1)
    assert np.sqrt(np.mean(err_f**2)) < 0.8 * np.sqrt(np.mean(err_m**2))
    assert len(res.shots) == 1 and res.shots.rally[0] == 1


def test_coasts_through_an_occlusion_and_ends_after_a_long_gap():
    rng = np.random.default_rng(3)
    frames = np.arange(0, 60)
    truth, pts = _points_of_flight(np.array([0.0, -5.0, 1.0]), np.array([0.5, 22.0, 12.0]),
                                   frames, rng)
    gap = (frames >= 25) & (frames < 35)  # 10 frames = 0.17 s behind a player
    tracker = tracking.ShuttleTracker(FPS)
    ids = set()
    for f in range(60):
        state = tracker.update(f, pts.select(pts.frame == f) if not gap[f] else Points3D.empty())
        if state is not None:
            ids.add(state.track_id)
            if gap[f]:
                assert not state.measured
                assert np.linalg.norm(state.xyz_m - truth[f]) < 0.1
    assert len(ids) == 1
    res = tracker.finish()
    assert res.track.frame.tolist() == list(range(60))
    # a gap longer than max_coast_s ends the track: the frames after it are a new track
    long_gap = (frames >= 20) & (frames < 40)
    res2 = tracking.track_points(pts.select(~long_gap[pts.frame]), FPS, 60)
    assert not np.any((res2.track.frame >= 20) & (res2.track.frame < 40))


def test_picks_the_shuttle_among_epipolar_consistent_clutter():
    rng = np.random.default_rng(4)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=2)
    dets, both = synthetic_detections(cams, truth, rng, clutter_per_frame=4.0,
                                      ghosts_per_frame=1.0)
    pts = stereo.match_frames(cams, dets["left"], dets["right"])
    assert len(pts) > len(truth.frame)  # there is clutter to reject
    res = tracking.track_points(pts, FPS, truth.n_frames)
    s = score(truth.frame, truth.xyz_m, both & ~truth.still, truth.hits, 2, pts, res)
    assert s.false_point_share <= 0.01
    assert s.track_recall >= 0.95


def _hit_match(rng, t_hit_s, v_in, v_out):
    """One flight hit back at t_hit_s; returns truth frames/positions and the hit frame."""
    return _hit_match_at(FPS, np.array([0.2, -4.0, 1.0]), v_in, v_out, t_hit_s, n_after=40)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_hits_are_found_within_one_frame(seed):
    rng = np.random.default_rng(seed)
    t_hit = rng.uniform(0.55, 0.75)
    v_in = np.array([rng.uniform(-1, 1), rng.uniform(12, 20), rng.uniform(4, 9)])
    kind = seed % 2
    v_out = (np.array([rng.uniform(-3, 3), -rng.uniform(40, 60), -rng.uniform(5, 12)]) if kind
             else np.array([rng.uniform(-1, 1), -rng.uniform(6, 10), rng.uniform(1, 4)]))
    frames, pos, hit_frame = _hit_match(rng, t_hit, v_in, v_out)
    n = len(frames)
    sigma = 0.006
    pts = Points3D(frames, pos + rng.normal(0, sigma, (n, 3)),
                   np.tile(np.eye(3) * sigma**2, (n, 1, 1)), np.full((n, 2), np.nan),
                   np.full((n, 2), np.nan), np.zeros(n))
    res = tracking.track_points(pts, FPS, int(frames[-1]) + 5)
    assert len(res.shots) == 2, res.shots
    assert abs(res.shots.hit_frame[1] - hit_frame) <= 1.0
    assert res.shots.end[0] == "hit"
    on_second = res.track.shot == 2
    assert res.track.frame[on_second].min() >= np.floor(hit_frame)
    assert np.linalg.norm(res.shots.hit_xyz_m[1] - flight.integrate(
        np.array([0.2, -4.0, 1.0]), v_in, [t_hit])[0][0]) < 0.1


def test_hits_are_timed_in_the_metric_of_the_points_errors():
    """A short baseline's points: 12 cm depth error along the line of sight, 3 mm across it.
    The hit is where the two fitted flights meet as the cameras see it (across the rays),
    so the depth noise does not move it by frames."""
    rng = np.random.default_rng(7)
    sight = np.array([0.0, 0.9, -0.3]) / np.linalg.norm([0.0, 0.9, -0.3])  # from behind
    cov = 0.003**2 * np.eye(3) + (0.12**2 - 0.003**2) * np.outer(sight, sight)
    errors = []
    for _ in range(12):
        t_hit = rng.uniform(0.55, 0.75)
        v_in = np.array([rng.uniform(-1, 1), rng.uniform(12, 20), rng.uniform(4, 9)])
        v_out = np.array([rng.uniform(-3, 3), -rng.uniform(15, 40), rng.uniform(-5, 8)])
        frames, pos, hit_frame = _hit_match(rng, t_hit, v_in, v_out)
        n = len(frames)
        noise = rng.multivariate_normal(np.zeros(3), cov, n)
        pts = Points3D(frames, pos + noise, np.tile(cov, (n, 1, 1)), np.full((n, 2), np.nan),
                       np.full((n, 2), np.nan), np.zeros(n))
        res = tracking.track_points(pts, FPS, int(frames[-1]) + 5)
        found = np.asarray(res.shots.hit_frame, float)[1:]
        errors.append(np.min(np.abs(found - hit_frame)) if len(found) else np.inf)
    # across the rays 3 mm at 0.25-0.7 m a frame is ~0.01 frame; the depth noise alone would
    # put it 0.1-0.3 frame off (Euclidean closest approach: median 0.15, max 0.34 here)
    assert max(errors) <= 0.1, errors


@pytest.mark.parametrize("seed,layout", [(10, "wide"), (11, "wide"), (12, "binocular")])
def test_round_trip_synthetic_match(seed, layout):
    rng = np.random.default_rng(seed)
    cams = make_rig(layout, (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=3)
    noise = 0.4 if layout == "wide" else 0.25
    dets, both = synthetic_detections(cams, truth, rng, noise_px=noise)
    pts = stereo.match_frames(cams, dets["left"], dets["right"])
    res = tracking.track_points(pts, FPS, truth.n_frames)
    false_m = 0.10 if layout == "wide" else 0.5  # binocular depth error is ~10x larger
    s = score(truth.frame, truth.xyz_m, both & ~truth.still, truth.hits, 3, pts, res, false_m)
    assert s.stereo_recall >= 0.99
    assert s.track_recall >= 0.95
    assert s.false_point_share <= 0.01
    assert s.rallies_found == 3
    if layout == "wide":  # ~1 cm points: hits stand out; binocular depth noise hides soft ones
        assert s.rms_error_m < 0.02
        assert s.rally_hits_within_1_frame >= 0.8
    # every rally ends with the shuttle still on the floor
    assert set(res.shots.end[np.r_[np.diff(res.shots.rally) > 0, True]]) == {"still"}
    # rows are ordered and carry the pixels of the points used
    assert np.all(np.diff(res.track.frame) > 0)
    m = res.track.measured
    assert np.all(np.isfinite(res.track.uv_left[m])) and np.all(np.isnan(res.track.uv_left[~m]))


def test_rallies_split_where_the_shuttle_lies_still():
    rng = np.random.default_rng(21)
    parts, start = [], 0
    for vx in (0.3, 0.5):  # both land within a few cm: the first still spot must expire
        p0, v0 = np.array([0.0, -5.0, 1.0]), np.array([vx, 14.0, 8.0])
        n_fly = int(flight.integrate_until_floor(p0, v0)[3] * FPS)
        frames = np.arange(start, start + n_fly)
        _, pts = _points_of_flight(p0, v0, frames - start, rng)
        pts = Points3D(frames, pts.xyz_m, pts.cov_m2, pts.uv_left, pts.uv_right, pts.reproj_px)
        rest = pts.xyz_m[-1] * [1, 1, 0] + [0, 0, 0.02]
        still_frames = np.arange(start + n_fly, start + n_fly + 60)
        k = len(still_frames)
        still = Points3D(still_frames, rest + rng.normal(0, 0.005, (k, 3)),
                         np.tile(np.eye(3) * 0.005**2, (k, 1, 1)), np.full((k, 2), np.nan),
                         np.full((k, 2), np.nan), np.zeros(k))
        parts += [pts, still]
        start += 150
    res = tracking.track_points(Points3D.concat(parts), FPS, start)
    assert res.shots.rally.tolist() == [1, 2]
    assert res.shots.end.tolist() == ["still", "still"]


def test_empty_input_gives_empty_result():
    res = tracking.track_points(Points3D.empty(), FPS, 100)
    assert len(res.track) == 0 and len(res.shots) == 0
    with pytest.raises(ValueError):
        tracking.ShuttleTracker(0.0)


def test_feeding_the_tracker_in_batches_equals_tracking_all_points():
    """The pipeline feeds the tracker each stereo batch as it is matched; the result is the
    same as tracking every point at once."""
    from hawkeye.tracking import TrackerFeed

    rng = np.random.default_rng(5)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=2)
    dets, _ = synthetic_detections(cams, truth, rng, clutter_per_frame=2.0)
    points, n_frames = stereo.match_frames(cams, dets["left"], dets["right"]), truth.n_frames
    whole = tracking.track_points(points, FPS, n_frames)
    assert len(whole.shots) >= 2
    feed = TrackerFeed(FPS)
    for last in range(11, n_frames, 12):
        feed.add(points.select(np.flatnonzero((points.frame > last - 12)
                                              & (points.frame <= last))), last)
    batched = feed.finish(n_frames)
    np.testing.assert_array_equal(whole.track.frame, batched.track.frame)
    np.testing.assert_array_equal(whole.track.xyz_m, batched.track.xyz_m)
    assert len(whole.shots) == len(batched.shots)


def test_closed_rallies_are_committed_as_the_match_goes_and_segment_as_a_whole():
    """Memory stays flat: once a rally's shuttle lies still and nothing later can change the
    rally, it is segmented and its rows and points are released. The result is the same as
    segmenting every track at the end."""
    rng = np.random.default_rng(7)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=4)
    dets, _ = synthetic_detections(cams, truth, rng, clutter_per_frame=2.0)
    points = stereo.match_frames(cams, dets["left"], dets["right"])
    tracker = tracking.ShuttleTracker(FPS)
    oldest_after_rally = {}
    for f in range(truth.n_frames):
        tracker.update(f, points.select(np.flatnonzero(points.frame == f)))
        oldest_after_rally.setdefault(tracker.committed_rallies, tracker.oldest_held_frame)
    online = tracker.finish()
    assert tracker.committed_rallies >= 3
    # once rally k is committed, nothing of its flights is held any more
    for k in range(1, tracker.committed_rallies + 1):
        landing = truth.frame[(truth.rally == k) & ~truth.still].max()
        assert oldest_after_rally[k] is None or oldest_after_rally[k] > landing
    _assert_segmented_as_at_the_end(online, points, truth.n_frames)


def _assert_segmented_as_at_the_end(online, points, n_frames: int,
                                    cfg: tracking.TrackerConfig | None = None):
    """``online`` (a tracker's result with its rallies committed as it went) equals tracking
    the same ``points`` frame by frame and segmenting every track at the end."""

    class Uncommitted(tracking.ShuttleTracker):
        def _commit_closed_rallies(self, frame: int) -> None:
            pass

    whole = Uncommitted(FPS, cfg or tracking.TrackerConfig())
    for f in range(n_frames):
        whole.update(f, points.select(np.flatnonzero(points.frame == f)))
    at_end = whole.finish()
    np.testing.assert_array_equal(online.track.frame, at_end.track.frame)
    np.testing.assert_array_equal(online.track.rally, at_end.track.rally)
    np.testing.assert_array_equal(online.track.shot, at_end.track.shot)
    np.testing.assert_allclose(online.track.xyz_m, at_end.track.xyz_m, atol=1e-9)
    np.testing.assert_allclose(online.shots.hit_frame, at_end.shots.hit_frame, atol=1e-9)
    assert online.shots.end.tolist() == at_end.shots.end.tolist()


def test_rallies_whose_rest_is_never_seen_are_committed_after_the_rally_gap():
    """A shuttle lost as it meets the floor and not seen lying there (out of view, or lying
    still too briefly): its rally is committed once a later rally has begun or rally_gap_s
    has passed (the next flight is a new rally either way), not only at the end; the result
    is the same as segmenting every track at the end."""
    rng = np.random.default_rng(11)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=3)
    dets, _ = synthetic_detections(cams, truth, rng, clutter_per_frame=2.0)
    points = stereo.match_frames(cams, dets["left"], dets["right"])
    points = points.select(np.flatnonzero(~np.isin(points.frame, truth.frame[truth.still])))
    cfg = tracking.TrackerConfig()
    n_frames = truth.n_frames + int((cfg.rally_gap_s + 2.0) * FPS)  # quiet after the last
    committed_at = {}
    tracker = tracking.ShuttleTracker(FPS, cfg)
    for f in range(n_frames):
        tracker.update(f, points.select(np.flatnonzero(points.frame == f)))
        committed_at.setdefault(tracker.committed_rallies, f)
    online = tracker.finish()
    assert tracker.committed_rallies == 3
    for k in range(1, 4):
        landing = truth.frame[(truth.rally == k) & ~truth.still].max()
        # tried (rally_gap_s + 1 s) after the loss, the open tracks then (the next rally's
        # flight) holding the horizon back a little more: 5.1-5.7 s after
        assert committed_at[k] - landing <= (cfg.rally_gap_s + 2.0) * FPS, k
    _assert_segmented_as_at_the_end(online, points, n_frames, cfg)
    last_shots = [np.flatnonzero(online.shots.rally == k)[-1] for k in (1, 2, 3)]
    assert online.shots.end[last_shots].tolist() == ["lost"] * 3  # no rest was seen


def test_a_track_skimming_the_floor_is_not_a_flight():
    """After the landing a foot (or the shuttle pushed along) moves over the floor: no flight
    stays within 15 cm of it that long, so it starts no rally (with depth noise like a short
    baseline's, 0.17 s of it would fit a drag flight)."""
    rng = np.random.default_rng(9)
    p0, v0 = np.array([0.0, -5.0, 1.0]), np.array([0.3, 14.0, 8.0])
    n_fly = int(flight.integrate_until_floor(p0, v0)[3] * FPS)
    _, shot = _points_of_flight(p0, v0, np.arange(n_fly), rng)
    rest = shot.xyz_m[-1] * [1, 1, 0] + [0, 0, 0.02]

    def track(frames, xyz, sigma_m):
        k = len(frames)
        return Points3D(frames, xyz + rng.normal(0, sigma_m, (k, 3)),
                        np.tile(np.eye(3) * sigma_m**2, (k, 1, 1)), np.full((k, 2), np.nan),
                        np.full((k, 2), np.nan), np.zeros(k))

    lying = track(np.arange(n_fly, n_fly + 60), np.tile(rest, (60, 1)), 0.005)
    start, n = n_fly + 120, 10
    t = np.arange(n) / FPS  # at 6 m/s, 6 cm above the floor, 3 m from the rest
    foot = track(np.arange(start, start + n),
                 rest + [3.0, 0.0, 0.04] + np.outer(t, [-6.0, 0.5, 0.0]), 0.02)
    points = Points3D.concat([shot, lying, foot])
    res = tracking.track_points(points, FPS, start + 60)
    assert res.shots.rally.tolist() == [1]
    assert not np.any(res.track.frame >= start)
    # the same track a metre up is a flight (a glimpse of a shuttle)
    up = Points3D(foot.frame, foot.xyz_m + [0, 0, 1.0], foot.cov_m2, foot.uv_left,
                  foot.uv_right, foot.reproj_px)
    res_up = tracking.track_points(Points3D.concat([shot, lying, up]), FPS, start + 60)
    assert res_up.shots.rally.tolist() == [1, 2]


def test_a_glimpse_does_not_start_a_rally():
    """Before the serve the server's hand and racket move towards the hit point, and after the
    landing a player moves about: a few points of either fit a drag flight and adjoin the
    serve or the landing, but a rally starts with a flight that stands on its own."""
    rng = np.random.default_rng(12)

    def track(frames, xyz, sigma_m=0.01):
        k = len(frames)
        return Points3D(frames, xyz + rng.normal(0, sigma_m, (k, 3)),
                        np.tile(np.eye(3) * sigma_m**2, (k, 1, 1)), np.full((k, 2), np.nan),
                        np.full((k, 2), np.nan), np.zeros(k))

    hit, p0, v0 = 30, np.array([0.5, -2.6, 1.0]), np.array([-0.5, 9.0, 7.0])
    n_fly = int(flight.integrate_until_floor(p0, v0)[3] * FPS)
    _, serve = _points_of_flight(p0, v0, np.arange(n_fly), rng)
    serve = Points3D(serve.frame + hit, serve.xyz_m, serve.cov_m2, serve.uv_left,
                     serve.uv_right, serve.reproj_px)
    t = np.arange(6) / FPS  # a racket head coming down to the hit point at 3.5 m/s
    racket = track(np.arange(hit - 12, hit - 6), p0 + [0.1, 0.0, 0.5]
                   + np.outer(t, [-0.3, 0.0, -3.5]))
    land = serve.xyz_m[-1] * [1, 1, 0] + [0, 0, 0.02]
    end = hit + n_fly
    lying = track(np.arange(end, end + 40), np.tile(land, (40, 1)), 0.005)
    t = np.arange(3) / FPS  # a player's racket above the shuttle at rest, 12 m/s
    player = track(np.arange(end + 50, end + 53), land + [0.8, -1.0, 1.5]
                   + np.outer(t, [-12.0, 1.0, 0.5]))
    points = Points3D.concat([racket, serve, lying, player])
    res = tracking.track_points(points, FPS, end + 80)
    assert res.shots.rally.tolist() == [1]
    assert res.track.frame[res.track.measured].min() >= hit
    assert res.track.frame.max() < end + 50


def test_transition_is_the_propagation_and_its_central_difference_jacobian():
    cfg = tracking.TrackerConfig()
    x = np.array([0.3, -4.0, 2.1, 3.0, 35.0, -6.0])
    eps = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3])
    for dt_s in (1 / FPS, -2 / FPS):
        x_next, F = tracking._transition(x, dt_s, cfg)
        assert np.array_equal(x_next, tracking.propagate(x[None], dt_s, cfg)[0])
        plus = tracking.propagate(x + np.diag(eps), dt_s, cfg)
        minus = tracking.propagate(x - np.diag(eps), dt_s, cfg)
        assert np.allclose(F, ((plus - minus) / (2 * eps[:, None])).T, rtol=1e-12, atol=1e-12)


def test_process_noise_is_white_noise_acceleration_scaled_by_the_drag():
    cfg = tracking.TrackerConfig()
    x = np.array([0.0, 0.0, 2.0, 4.0, -30.0, 10.0])
    dt_s = 1 / FPS
    drag = np.linalg.norm(flight.acceleration(x[3:], cfg.terminal_speed_mps) - flight.GRAVITY)
    sigma = cfg.accel_sigma_mps2 + cfg.drag_sigma_fraction * drag
    q = np.array([[dt_s**4 / 4, dt_s**3 / 2], [dt_s**3 / 2, dt_s**2]]) * sigma**2
    assert np.allclose(tracking._process_noise(x, dt_s, cfg), np.kron(q, np.eye(3)),
                       rtol=1e-14, atol=0)


def test_fit_flight_recovers_a_noise_free_flight_from_a_rough_start():
    cfg = tracking.TrackerConfig()
    truth = np.array([0.5, -5.0, 1.5, 1.0, 30.0, 8.0])
    frames = np.arange(10.0, 22.0)
    xyz = tracking._curve(truth, frames[0], frames, FPS, cfg)[0, :, :3]
    cov = np.tile(np.eye(3) * 0.005**2, (len(frames), 1, 1))
    start = truth + np.array([0.02, -0.03, 0.01, 1.5, -2.0, 1.0])
    state, chi2 = tracking.fit_flight(frames, xyz, cov, frames[0], start, FPS, cfg)
    assert np.allclose(state, truth, atol=1e-4) and chi2 < 1e-3


def _stored_chains(tracker, xyz, chains):
    """Store the points xyz (K, 3) as frames 0 .. K-1 of tracker and return tracking._Chains
    of the point ids in chains (lists)."""
    for i, p in enumerate(xyz):
        assert tracker._store_frame(i, Points3D(
            np.array([i]), p[None], np.eye(3)[None] * 1e-6, np.zeros((1, 2)),
            np.zeros((1, 2)), np.zeros(1)))[0] == [i]
    width = max(len(c) for c in chains)
    ids = np.full((len(chains), width), -1, np.int64)
    rows = np.zeros((len(chains), width, 13))
    for j, c in enumerate(chains):
        ids[j, : len(c)] = c
        rows[j, : len(c)] = tracker._packed_rows(c)
    return tracking._Chains(ids, rows, np.array([len(c) for c in chains], np.int64))


def test_extension_scores_solve_only_what_the_trace_bound_leaves():
    """The scores equal the full batched Mahalanobis computation, pair for pair (the bound
    only skips pairs that are beyond the gate anyway)."""
    cfg = tracking.TrackerConfig()
    tracker = tracking.ShuttleTracker(FPS, cfg)
    rng = np.random.default_rng(5)
    truth = np.array([0.5, -5.0, 1.5, 1.0, 30.0, 8.0])
    xyz = tracking._curve(truth, 0.0, np.arange(0.0, 4.0), FPS, cfg)[0, :, :3]
    chains = _stored_chains(tracker, xyz + rng.normal(0.0, 0.002, xyz.shape),
                            [[0, 1, 2], [0, 2], [1, 2], [0, 1, 2], [0, 1]] * 8)
    target = tracking._curve(truth, 0.0, np.array([4.0]), FPS, cfg)[0, :, :3]
    n_points = 12
    p = np.vstack([target + rng.normal(0.0, 0.01, (4, 3)),  # some close to the prediction
                   target + rng.normal(0.0, 1.0, (n_points - 4, 3))])
    R = tracking.measurement_cov(np.broadcast_to(np.eye(3) * 1e-4, (n_points, 3, 3)), cfg)
    rows = np.hstack([np.full((n_points, 1), 4.0), p, R.reshape(-1, 9)])
    scores = tracker._extension_scores(chains, rows, 4)
    pred, S0 = tracker._chain_predictions(chains, 4)
    y = p[None] - pred[:, None]
    S = S0[:, None] + R[None]
    d2 = np.einsum("cki,cki->ck", y, np.linalg.solve(S, y[..., None])[..., 0])
    full = np.where(d2 <= cfg.gate_chi2, d2, np.inf)
    assert np.isfinite(full).sum() >= 6 and np.isinf(full).sum() > len(chains) * n_points / 2
    assert np.array_equal(scores, full)


def test_chain_predictions_of_chains_on_one_flight():
    cfg = tracking.TrackerConfig()
    tracker = tracking.ShuttleTracker(FPS, cfg)
    truth = np.array([0.5, -5.0, 1.5, 1.0, 30.0, 8.0])
    frames = np.arange(0.0, 5.0)
    xyz = tracking._curve(truth, 0.0, frames, FPS, cfg)[0, :, :3]
    # chains at once (one skips a frame; two points: the drag flight from them), each
    # predicted as it would be alone
    lists = [[0, 1, 2, 3], [0, 1, 3], [2, 3]]
    chains = _stored_chains(tracker, xyz, lists)
    pred, S = tracker._chain_predictions(chains, 4)
    for c, (p, s) in enumerate(zip(pred, S, strict=True)):
        alone_p, alone_s = tracker._chain_predictions(chains.select([c]), 4)
        assert np.array_equal(p, alone_p[0]) and np.array_equal(s, alone_s[0])
        assert np.linalg.norm(p - xyz[4]) < 0.01  # within a centimetre of the flight
        assert np.all(np.linalg.eigvalsh(s) > 0)


def _far_court_flight(seed):
    """A random flight onto the far court at 120 fps through a wide rig: (rng, cams, fps,
    frames, truth (the blob centroid the cameras see, behind the cork along the flight),
    the contact point (x, y))."""
    rng = np.random.default_rng(seed)
    cams = make_rig("wide", (1280, 720), rng)
    fps = 120.0
    p0 = np.array([rng.uniform(-1, 1), -4.0, 2.2])
    v0 = np.array([rng.uniform(-2, 2), rng.uniform(15, 19), rng.uniform(4, 8)])
    _, _, _, t_land = flight.integrate_until_floor(p0, v0)
    frames = np.arange(int(t_land * fps))
    cork, vel = flight.integrate(p0, v0, frames / fps)
    truth = cork - flight.blob_offset_m() * vel / np.linalg.norm(vel, axis=1, keepdims=True)
    contact_xy = flight.integrate(p0, v0, [t_land])[0][0, :2]
    return rng, cams, fps, frames, truth, contact_xy


def _one_camera_at_the_end(seed, hide_s=0.2, clutter=6):
    """A flight onto the far court at 120 fps through a wide rig: both cameras see it but
    for its last hide_s, which only the right camera sees; shuttle-sized clutter in both."""
    rng, cams, fps, frames, truth, contact_xy = _far_court_flight(seed)
    noise_px = 0.3
    hidden = frames >= frames[-1] - hide_s * fps
    dets = {}
    for name, cam in cams.items():
        seen = ~hidden if name == "left" else np.ones(len(frames), bool)
        uv = cam.project(truth) + rng.normal(0, noise_px, (len(frames), 2))
        area = np.pi / 4 * (0.08 * cam.f_px / cam.depth_m(truth)) ** 2
        k = clutter * len(frames)
        f = np.r_[frames[seen], rng.integers(0, len(frames), k)]
        w, h = cam.image_size
        uv = np.vstack([uv[seen], rng.uniform([0, 0], [w - 1, h - 1], (k, 2))])
        area = np.r_[area[seen], rng.uniform(4, 60, k)]
        order = np.argsort(f, kind="stable")
        dets[name] = Detections(f[order], uv[order], area[order], np.ones(len(f)),
                                np.zeros(len(f)), np.full(len(f), 30.0))
    pts = stereo.match_frames(cams, dets["left"], dets["right"])
    rays = stereo.detection_rays(cams, dets["left"], dets["right"])
    return SimpleNamespace(cams=cams, fps=fps, frames=frames, truth=truth, hidden=hidden,
                           pts=pts, rays=rays, noise_px=noise_px, contact_xy=contact_xy)


@pytest.mark.parametrize("seed", [40, 41, 42])
def test_one_camera_carries_a_flight_to_the_floor(seed):
    m = _one_camera_at_the_end(seed)
    cams, fps, frames, truth, hidden, pts, rays = (m.cams, m.fps, m.frames, m.truth, m.hidden,
                                                   m.pts, m.rays)
    n = len(frames) + 10
    with_rays = tracking.track_points(pts, fps, n, rays=rays).track
    without = tracking.track_points(pts, fps, n).track
    last_both = frames[~hidden][-1]
    assert without.frame[without.measured].max() <= last_both  # stereo alone stops there
    sighted = np.isin(with_rays.frame, frames[hidden]) & np.isfinite(with_rays.xyz_meas_m[:, 0])
    assert sighted.sum() >= 0.9 * hidden.sum()  # one camera carries it almost to the floor
    rows = np.flatnonzero(sighted)
    assert not with_rays.measured[rows].any()  # not triangulated points
    assert np.isnan(with_rays.uv_left[rows]).all()
    true_uv = cams["right"].project(truth[with_rays.frame[rows]])
    # the shuttle's own detections, not clutter: within 5 sigma of the centroid noise
    assert np.abs(with_rays.uv_right[rows] - true_uv).max() < 5 * m.noise_px
    # across its ray a sighting is as good as the right camera's pixel; the filter's depth
    # comes from the flight, which stays within a centimetre or two over 0.2 s
    err = np.linalg.norm(with_rays.xyz_m[rows] - truth[with_rays.frame[rows]], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.02
    # a sighting's covariance is long along its ray only
    cov = with_rays.cov_meas_m2[rows[-1]]
    sigmas = np.sqrt(np.linalg.eigvalsh(cov))
    assert sigmas[-1] == pytest.approx(tracking.TrackerConfig().mono_along_sigma_m)
    r = np.linalg.norm(with_rays.xyz_meas_m[rows[-1]] - cams["right"].centre_m)
    across = stereo.StereoConfig().pixel_sigma_px / cams["right"].f_px * r
    assert sigmas[:2] == pytest.approx([across, across], rel=1e-6)


def test_a_landing_seen_by_one_camera_is_called_from_the_sightings():
    for seed in (45, 46):
        m = _one_camera_at_the_end(seed)
        assert m.truth[m.hidden][0, 2] > 0.9  # stereo alone ends ~1 m up, 0.2 s to the floor
        rows = {}
        for name, rays in (("rays", m.rays), ("stereo only", None)):
            res = tracking.track_points(m.pts, m.fps, len(m.frames) + 10, rays=rays)
            calls = line_calls.judge_match(res.track, res.shots, "singles", m.fps)
            rows[name] = calls.landings.iloc[-1]
        assert rows["stereo only"].status == "lost"  # too far to extrapolate
        got = rows["rays"]
        assert got.status == "landed" and got.extrapolated_s < 0.02
        err = np.hypot(*(np.array([got.x_m, got.y_m]) - m.contact_xy))
        assert err < 3 * got.sigma_m + 0.003, (err, got.sigma_m)


def test_a_fixed_thing_starting_a_track_is_no_hit_that_stops_the_sightings():
    """While only the right camera sees the falling shuttle, something fixed (a head, a
    post) pairs in both images and starts a track 1.5 m from the flight: it stays put in
    both images, so it is no new flight off a racket, and the right camera's sightings
    still carry the flight to the floor. (Taken for a hit, it stopped them: no landing.)"""
    m = _one_camera_at_the_end(45)
    frames = m.frames[m.hidden]
    spot = m.truth[m.hidden][0] + np.array([1.0, 1.0, 0.5])
    rng = np.random.default_rng(1)
    xyz = spot + rng.normal(0, 0.005, (len(frames), 3))
    uv = {k: np.repeat(c.project(spot[None]), len(frames), axis=0) for k, c in m.cams.items()}
    fixed = Points3D(frames, xyz, np.repeat(0.005**2 * np.eye(3)[None], len(frames), axis=0),
                     uv["left"], uv["right"], np.zeros(len(frames)))
    pts = Points3D.concat([m.pts, fixed])
    pts = pts.select(np.argsort(pts.frame, kind="stable"))
    rows = {}
    for name, cfg in (("rule", tracking.TrackerConfig()),
                      ("blind", tracking.TrackerConfig(min_image_motion_each_px=0.0))):
        res = tracking.track_points(pts, m.fps, len(m.frames) + 10, cfg, rays=m.rays)
        rows[name] = line_calls.judge_match(res.track, res.shots, "singles",
                                            m.fps).landings.iloc[0]
    assert rows["blind"].status != "landed"  # the fixed thing's track taken for a hit
    got = rows["rule"]
    assert got.status == "landed"
    err = np.hypot(*(np.array([got.x_m, got.y_m]) - m.contact_xy))
    assert err < 3 * got.sigma_m + 0.003, (err, got.sigma_m)


def test_sightings_do_not_start_or_feed_a_short_track():
    m = _one_camera_at_the_end(43)
    few = m.pts.select(m.pts.frame >= m.frames[~m.hidden][-1] - 5)  # 6 triangulated points
    track = tracking.track_points(few, m.fps, len(m.frames) + 10, rays=m.rays).track
    assert np.all(track.measured | ~np.isfinite(track.xyz_meas_m[:, 0]))
    alone = tracking.track_points(Points3D.empty(), m.fps, len(m.frames), rays=m.rays).track
    assert len(alone) == 0


def test_sightings_do_not_carry_on_a_flight_that_was_hit():
    """A hit whose new flight is first seen 2 m away (the hitter hid its start): the old
    flight's lost track could be carried on by an object on its predicted path in one
    camera (a racket, the worst case); the new flight starting nearby says it was hit, so
    no sighting carries it, and the new flight keeps its points."""
    rng = np.random.default_rng(44)
    cams = make_rig("wide", (1280, 720), rng)
    fps, noise_px = 120.0, 0.3
    a0, va = np.array([0.5, 4.0, 3.0]), np.array([0.0, -14.0, -2.0])
    hit = 40
    frames_a = np.arange(hit)
    pos_a, vel_a = flight.integrate(a0, va, frames_a / fps)
    frames_b = np.arange(hit + 8, hit + 60)  # the new flight, unseen for its first 8 frames
    pos_b, _ = flight.integrate(pos_a[-1], np.array([3.0, 18.0, 14.0]),
                                (frames_b - hit + 1) / fps)
    after = np.arange(hit, hit + 30)  # the old flight's path run on: the racket's pixels
    ghost, _ = flight.integrate(pos_a[-1], vel_a[-1], (after - hit + 1) / fps)
    dets = {}
    for name, cam in cams.items():
        f = np.r_[frames_a, frames_b] if name == "right" else np.r_[frames_a, frames_b, after]
        xyz = np.vstack([pos_a, pos_b] if name == "right" else [pos_a, pos_b, ghost])
        uv = cam.project(xyz) + rng.normal(0, noise_px, (len(f), 2))
        area = np.pi / 4 * (0.08 * cam.f_px / cam.depth_m(xyz)) ** 2
        o = np.argsort(f, kind="stable")
        dets[name] = Detections(f[o], uv[o], area[o], np.ones(len(f)), np.zeros(len(f)),
                                np.full(len(f), 30.0))
    pts = stereo.match_frames(cams, dets["left"], dets["right"])
    rays = stereo.detection_rays(cams, dets["left"], dets["right"])
    res = tracking.track_points(pts, fps, hit + 70, rays=rays)
    tr = res.track
    sighted = ~tr.measured & np.isfinite(tr.xyz_meas_m[:, 0])
    assert not sighted.any()
    assert abs(res.shots.hit_frame[1] - (hit - 1)) <= 1.0  # B leaves from frame hit - 1
    # without the new flight the same object does carry the old one on (the worst case)
    alone = tracking.track_points(pts.select(pts.frame < hit), fps, hit + 70, rays=rays)
    assert (~alone.track.measured & np.isfinite(alone.track.xyz_meas_m[:, 0])).any()
    new_shot = tr.shot[tr.frame == frames_b[10]][0]
    mine = tr.shot == new_shot
    assert set(frames_b[4:].tolist()) <= set(tr.frame[mine & tr.measured].tolist())


def _merged_in_one_camera(seed, merged_frames=24):
    """A flight onto the far court that both cameras see, but for its last merged_frames
    frames but two the right camera's blob of it merges with a player: there,
    right, only a fixed spot on the player where the shuttle went in, which the stereo
    matcher pairs with the left camera's shuttle (a point on the left ray at the wrong
    depth). Returns what the tracker gets and the flight's contact point."""
    rng, cams, fps, frames, truth, contact_xy = _far_court_flight(seed)
    noise_px = 0.3
    start = frames[-1] - 2 - merged_frames
    merged = (frames >= start) & (frames < start + merged_frames)
    uv = {k: c.project(truth) + rng.normal(0, noise_px, (len(frames), 2))
          for k, c in cams.items()}
    spot = uv["right"][start - 1] + [-1.5, 0.5]  # where the blob went into the player
    uv_spot = spot + rng.normal(0, noise_px, (merged.sum(), 2))
    dets = {}
    for name, cam in cams.items():
        seen = ~merged if name == "right" else np.ones(len(frames), bool)
        area = np.pi / 4 * (0.08 * cam.f_px / cam.depth_m(truth)) ** 2
        f, xy, a = frames[seen], uv[name][seen], area[seen]
        if name == "right":
            f, xy, a = np.r_[f, frames[merged]], np.vstack([xy, uv_spot]), np.r_[a, area[merged]]
        o = np.argsort(f, kind="stable")
        dets[name] = Detections(f[o], xy[o], a[o], np.ones(len(f)), np.zeros(len(f)),
                                np.full(len(f), 30.0))
    pts = stereo.match_frames(cams, dets["left"], dets["right"])
    # the pairs of the left shuttle with the spot (the matcher's epipolar gate is what a
    # real rig's calibration allows; here they are made outright)
    xyz0 = stereo.triangulate_linear(cams, uv["left"][merged], uv_spot)
    xyz, cov, reproj = stereo.refine_points(cams, uv["left"][merged], uv_spot, xyz0)
    wrong = Points3D(frames[merged], xyz, cov, uv["left"][merged], uv_spot, reproj)
    pts = Points3D.concat([pts.select(~np.isin(pts.frame, frames[merged])), wrong])
    pts = pts.select(np.argsort(pts.frame, kind="stable"))
    rays = stereo.detection_rays(cams, dets["left"], dets["right"])
    return SimpleNamespace(pts=pts, rays=rays, fps=fps, n=len(frames) + 10, wrong=wrong,
                           truth=truth, frames=frames, merged=merged, contact_xy=contact_xy)


@pytest.mark.parametrize("seed", [60, 61, 62])
def test_a_shuttle_merged_with_a_player_in_one_camera_is_no_hit(seed):
    """The left shuttle paired with a fixed spot in the right image runs along the left
    camera's rays at the wrong depth (0.5-0.7 m off at the end), like a new flight off the
    player. It is the old flight seen by one camera (its left pixels are that flight's
    sightings) paired with something that stays put: no new track; the left camera's
    sightings carry the flight on to the floor and the landing is called where it is.
    (Started, the wrong track blocked the sightings: no landing, "lost", on 8 of 8 seeds;
    the 2026-12-15 sweep's 30 % drift match called a landing 0.8 m off this way.)"""
    m = _merged_in_one_camera(seed)
    assert np.linalg.norm(m.wrong.xyz_m - m.truth[m.merged], axis=1).max() > 0.5
    res = tracking.track_points(m.pts, m.fps, m.n, rays=m.rays)
    assert len(res.shots) == 1  # one flight, no hit
    tr = res.track
    during = np.isin(tr.frame, m.frames[m.merged])
    assert during.sum() >= 0.9 * m.merged.sum()
    assert np.linalg.norm(tr.xyz_m[during] - m.truth[tr.frame[during]], axis=1).max() < 0.2
    call = line_calls.judge_match(res.track, res.shots, "singles", m.fps).landings.iloc[-1]
    assert call.status == "landed"
    # the sightings' depth comes from the flight: the contact within a centimetre
    assert np.hypot(*(np.array([call.x_m, call.y_m]) - m.contact_xy)) < 0.01


def _segments_of(pts, fps, first_id):
    """The ended tracks (segments) and point store of a tracker fed pts alone."""
    tracker = tracking.ShuttleTracker(fps)
    tracker._next_point = first_id  # ids apart from another tracker's
    for f in range(int(pts.frame.min()), int(pts.frame.max()) + 1):
        tracker.update(f, pts.select(pts.frame == f))
    for seg in list(tracker.tracks):
        tracker._end(seg, "lost")
    return tracker.segments, tracker._store


@pytest.mark.parametrize("seed", [0, 1])
def test_a_flight_found_again_after_points_at_a_wrong_depth_is_one_flight(seed):
    """Short baseline, the last 0.28 s of a flight: for 5 frames the shuttle pairs with
    something 1.4 m further along the line of sight (passing a player); the track is lost
    there, and a new one starts from those points and finds the shuttle again, falling at
    5 m/s to the floor (too slow and straight to stand alone as a flight). Its points after
    the wrong ones are the first flight's end: one flight to the floor (before, the rest
    was dropped as a glimpse, or kept as a second flight: a hit that never was)."""
    rng = np.random.default_rng(seed)
    fps, camera = 120.0, np.array([0.0, -16.0, 1.5])
    p0, v0 = np.array([-2.0, -4.0, 1.0]), np.array([-1.0, 13.0, 9.0])
    frames = np.arange(int(flight.integrate_until_floor(p0, v0)[3] * fps))
    pos, _ = flight.integrate(p0, v0, frames / fps)
    lost = len(frames) - 34
    pts = _line_of_sight_points(frames, pos, rng, camera, 0.08)
    los = pos - camera
    los /= np.linalg.norm(los, axis=1, keepdims=True)
    wrong = (frames > lost) & (frames <= lost + 5)
    xyz = pts.xyz_m.copy()
    xyz[wrong] += 1.4 * los[wrong]
    pts = Points3D(pts.frame, xyz, pts.cov_m2, pts.uv_left, pts.uv_right, pts.reproj_px)
    # the track lost there, and the new one (what the landing bench's binocular rig gave)
    first, store_a = _segments_of(pts.select(frames <= lost), fps, 0)
    again, store_b = _segments_of(pts.select(frames > lost), fps, 10**6)
    store, cfg = {**store_a, **store_b}, tracking.TrackerConfig()
    assert len(first) == 1 and not any(tracking._solid(s, store, fps, cfg) for s in again)
    flights, _ = tracking._select_flights(first + again, store, fps, cfg)
    assert len(flights) == 1
    assert flights[0].rows[0].frame == 0 and flights[0].rows[-1].frame == frames[-1]


def test_a_fixed_thing_whose_depth_wanders_is_not_a_flight(monkeypatch):
    """The net tape seen by a binocular rig: its pixels stay put in the left image and
    drift 6 px in the right one (a changing disparity, as a flickering edge gives), so
    its triangulated point slides metres along the line of sight, fast enough to pass
    for a flight. It does not move in either image: no flight."""
    rng = np.random.default_rng(8)
    cams = make_rig("binocular", (1280, 720), rng)
    fps, n = 120.0, 14
    tape = np.array([[1.8, 0.0, 1.53]])
    frames = np.arange(20, 20 + n)
    uv_l = cams["left"].project(tape) + rng.normal(0, 0.3, (n, 2))
    uv_r = cams["right"].project(tape) + rng.normal(0, 0.3, (n, 2))
    uv_r[:, 0] += np.linspace(-3.0, 3.0, n)
    area = np.full(n, 30.0)
    ones = np.ones(n)
    left = Detections(frames, uv_l, area, ones, 0 * ones, 30 * ones)
    right = Detections(frames, uv_r, area, ones, 0 * ones, 30 * ones)
    pts = stereo.match_frames(cams, left, right)
    assert len(pts) >= n - 1
    slide = np.linalg.norm(pts.xyz_m[-1] - pts.xyz_m[0])
    assert slide > 1.0  # metres along the line of sight in 0.11 s: "fast"
    res = tracking.track_points(pts, fps, 60)
    assert len(res.track) == 0 and len(res.shots) == 0
    # the straight-line rule (_solid) catches it too, and so does the rule for a thing fixed
    # in one image (the left); without all three, its physics let it pass
    monkeypatch.setattr(tracking, "_slow_motion_fits", lambda *args: False)
    blind = tracking.TrackerConfig(min_image_motion_px=0.0, min_image_motion_each_px=0.0)
    assert len(tracking.track_points(pts, fps, 60, blind).shots) == 1


def _line_of_sight_points(frames, xyz, rng, camera_m, along_m, across_m=0.003):
    """Points seen by a short-baseline rig at camera_m: along_m depth error along the line
    of sight, across_m across it (what stereo.triangulate's covariance says)."""
    k = len(frames)
    los = xyz - camera_m
    los /= np.linalg.norm(los, axis=1, keepdims=True)
    cov = across_m**2 * np.eye(3) + (along_m**2 - across_m**2) * np.einsum("ki,kj->kij", los, los)
    noise = np.einsum("kij,kj->ki", np.linalg.cholesky(cov), rng.normal(size=(k, 3)))
    unknown = np.full((k, 2), np.nan)
    return Points3D(frames, xyz + noise, cov, unknown, unknown.copy(), np.zeros(k))


def test_slow_straight_motion_is_told_apart_from_a_flight_despite_depth_noise():
    """On a 0.7 m baseline 14 m away the depth error is 20 cm: a racket raised at 1 m/s
    seems, frame to frame, to move at tens of m/s. A straight line at 5 m/s or less explains
    its points; it does not explain a shuttle's at 12 m/s, nor one at rest at 6 m/s off."""
    rng = np.random.default_rng(3)
    camera = np.array([0.0, 16.0, 1.5])
    t = np.arange(10) / 120.0
    for speed, slow in ((1.0, True), (4.0, True), (12.0, False)):
        fits = []
        for _ in range(20):
            xyz = np.array([0.2, 2.2, 1.4]) + np.outer(t, [0.0, 0.0, speed])
            pts = _line_of_sight_points(np.arange(10), xyz, rng, camera, along_m=0.2)
            fits.append(tracking._slow_motion_fits(t, pts.xyz_m, pts.cov_m2, 5.0))
        assert np.mean(fits) >= 0.9 if slow else np.mean(fits) <= 0.1, (speed, fits)


def test_a_racket_raised_before_the_serve_does_not_start_the_rally():
    """Short baseline: the server's racket, raised slowly 20 frames before the serve, is
    tracked for 10 frames that fit a drag flight and adjoin the serve; it must not become the
    rally's first shot, and the serve is timed from its own first points."""
    rng = np.random.default_rng(5)
    fps, camera = 120.0, np.array([0.0, 16.0, 1.5])
    hit_frame, p0, v0 = 60, np.array([0.2, 2.3, 1.0]), np.array([-0.5, -25.0, 12.0])
    t_fly = np.arange(0, 60) / fps
    serve_xyz, _ = flight.integrate(p0, v0, t_fly + 0.5 / fps)
    serve = _line_of_sight_points(hit_frame + np.arange(60), serve_xyz, rng, camera, 0.05)
    t = np.arange(10) / fps
    racket_xyz = p0 + [0.0, 0.0, 0.5] + np.outer(t, [0.0, 0.3, 1.0])
    racket = _line_of_sight_points(np.arange(30, 40), racket_xyz, rng, camera, 0.2)
    res = tracking.track_points(Points3D.concat([racket, serve]), fps, 200)
    assert res.shots.rally.tolist() == [1]
    assert res.track.frame.min() >= hit_frame
    assert abs(res.shots.hit_frame[0] - (hit_frame - 0.5)) <= 1.0


def test_a_flight_out_of_the_picture_and_back_is_one_shot():
    """Short baseline: a clear climbs out of the top of the picture for 0.75 s and comes
    back down. One shot, no hit in the gap (the filter, coasting that long, no longer
    gates the returning points; a drag flight through both sides does), and a player's hand
    glimpsed just before the shuttle comes back, close enough to it to seem a hit, is not
    the shuttle."""
    rng = np.random.default_rng(9)
    fps, camera = 120.0, np.array([0.0, -16.0, 1.5])
    p0, v0 = np.array([0.5, -5.5, 1.2]), np.array([0.2, 14.0, 16.0])
    frames = np.arange(int(flight.integrate_until_floor(p0, v0)[3] * fps))
    pos, _ = flight.integrate(p0, v0, frames / fps)
    seen = pos[:, 2] < 4.0
    assert (~seen).sum() > 0.7 * fps  # long out of view: far beyond any coasting
    clear = _line_of_sight_points(frames[seen], pos[seen], rng, camera, along_m=0.1)
    back = frames[seen][frames[seen] > frames[~seen][0]][0]
    hand_frames = np.arange(back - 25, back - 20)  # 5 frames: a glimpse
    hand_xyz = pos[back] * [1, 1, 0] + [-0.6, 0.3, 1.0] + np.outer(
        np.arange(5) / fps, [1.0, -3.0, 8.0])
    hand = _line_of_sight_points(hand_frames, hand_xyz, rng, camera, along_m=0.1)
    res = tracking.track_points(Points3D.concat([clear, hand]), fps, len(frames) + 60)
    assert len(res.shots) == 1, res.shots
    assert not np.isin(res.track.frame[res.track.measured], hand_frames).any()
    assert res.track.frame.max() >= frames[seen][-1] - 1


def _segment_of(frames, xyz, v, store, sigma):
    """A finished tracker segment through points xyz (K, 3) at frames, velocity v (K, 3),
    its points added to store."""
    seg = tracking._Segment(len(store), None, end="lost")
    for f, x, vel in zip(frames, xyz, v, strict=True):
        i = len(store)
        store[i] = (int(f), x, np.eye(3) * sigma**2, np.full(2, np.nan), np.full(2, np.nan))
        seg.rows.append(tracking._Row(int(f), np.r_[x, vel], i, np.eye(6) * sigma**2))
    seg.n_measured = len(frames)
    return seg


def test_a_lost_start_of_the_new_flight_after_a_hit_is_kept():
    """Just after a hit the tracker took a point of the racket, lost the shuttle after 5
    frames and found it again 6 frames later: the glimpse between the old flight and the
    new one, which meet, is the new flight's start, not a racket: one drag flight fits it
    with what follows (its first, wrong, point left out)."""
    rng = np.random.default_rng(4)
    fps, sigma = 120.0, 0.006
    frames, pos, hit_frame = _hit_match_at(fps, np.array([0.3, -4.0, 1.2]),
                                           np.array([0.0, 12.0, 6.0]),
                                           np.array([2.0, -14.0, 5.0]), 0.5, 80)
    vel = np.gradient(pos, axis=0) * fps
    xyz = pos + rng.normal(0, sigma, pos.shape)
    first_after = int(frames[frames > hit_frame][0])
    xyz[frames == first_after] += [0.0, 0.12, 0.0]  # the racket's point, not the shuttle's
    store: dict = {}
    before = frames < first_after
    glimpse = (frames >= first_after) & (frames < first_after + 5)
    found = frames >= first_after + 11
    segs = [_segment_of(frames[m], xyz[m], vel[m], store, sigma)
            for m in (before, glimpse, found)]
    cfg = tracking.TrackerConfig()
    flights, _ = tracking._select_flights(segs, store, fps, cfg)
    assert len(flights) == 2
    kept = [r.frame for r in flights[1].rows]
    assert kept[0] == first_after + 1  # from the glimpse's second point on
    # a glimpse that no drag flight fits with what follows (a racket moving across) goes
    wrong = xyz.copy()
    wrong[glimpse] += np.outer(np.arange(5), [0.0, 0.0, 0.04])
    store = {}
    parts = (before, glimpse, found)
    segs = [_segment_of(frames[m], wrong[m], vel[m], store, sigma) for m in parts]
    flights, _ = tracking._select_flights(segs, store, fps, cfg)
    assert [f.rows[0].frame for f in flights] == [frames[0], first_after + 11]


def _hit_match_at(fps, p0, v_in, v_out, t_hit_s, n_after):
    """One flight hit back at t_hit_s (frames at fps): frames, positions and the hit frame."""
    f1 = np.arange(1, int(np.floor(t_hit_s * fps)) + 1)
    pos1, _ = flight.integrate(p0, v_in, f1 / fps)
    p_hit, _ = flight.integrate(p0, v_in, [t_hit_s])
    f2 = np.arange(f1[-1] + 1, f1[-1] + n_after)
    pos2, _ = flight.integrate(p_hit[0], v_out, f2 / fps - t_hit_s)
    return np.concatenate([f1, f2]), np.vstack([pos1, pos2]), t_hit_s * fps


def _noisy_points(frames, xyz, rng, sigma_m):
    """Points3D at frames: xyz_m (N, 3) plus Gaussian noise of sigma_m, with that covariance
    (pixels not simulated)."""
    k = len(frames)
    return Points3D(np.asarray(frames, int), xyz + rng.normal(0, sigma_m, (k, 3)),
                    np.tile(np.eye(3) * sigma_m**2, (k, 1, 1)), np.full((k, 2), np.nan),
                    np.full((k, 2), np.nan), np.zeros(k))


def test_a_landing_not_seen_at_rest_still_ends_the_rally():
    """The shuttle lands and is never seen lying still (a player stands over it); 1.5 s
    later the next serve. Gone less than rally_gap_s, but it was on the floor before
    anything could have hit it on: two rallies, not a hit."""
    rng = np.random.default_rng(2)
    fps, sigma = 120.0, 0.006
    p0, v0 = np.array([0.4, -2.5, 1.1]), np.array([-0.3, 9.0, 5.0])
    t_end = flight.integrate_until_floor(p0, v0)[3]
    f1 = np.arange(10, 10 + int(t_end * fps))
    first, _ = flight.integrate(p0, v0, (f1 - 10) / fps)
    start2 = int(f1[-1] + 1.5 * fps)
    p1, v1 = np.array([-0.4, 2.5, 1.1]), np.array([0.3, -9.0, 5.0])
    f2 = np.arange(start2, start2 + 60)
    second, _ = flight.integrate(p1, v1, (f2 - start2) / fps)
    frames, xyz = np.concatenate([f1, f2]), np.vstack([first, second])
    pts = _noisy_points(frames, xyz, rng, sigma)
    res = tracking.track_points(pts, fps, int(f2[-1]) + 10)
    assert res.shots.rally.tolist() == [1, 2], res.shots
    assert abs(res.shots.hit_frame[1] - (start2 - 0.5)) <= 1.0


def test_a_flight_is_told_from_its_points_not_its_first_rough_state():
    """A short baseline's track starts with the velocity of its first two points, which
    depth errors can make hundreds of m/s: the flight test fits from there (or from a
    ballistic line through the first points) and still recognises the flight, and still
    rejects a zigzag."""
    rng = np.random.default_rng(6)
    fps, sigma = 120.0, 0.01
    p0, v0 = np.array([0.2, -3.0, 1.5]), np.array([0.5, 14.0, 4.0])
    frames = np.arange(40)
    pos, vel = flight.integrate(p0, v0, frames / fps)
    xyz = pos + rng.normal(0, sigma, pos.shape)
    wild = vel.copy()
    wild[:3] = [[150.0, -900.0, 400.0]] * 3  # the filter's first states
    store: dict = {}
    seg = _segment_of(frames, xyz, wild, store, sigma)
    cfg = tracking.TrackerConfig()
    assert tracking._is_flight(seg, store, fps, cfg)
    zigzag = xyz + np.outer((-1.0) ** frames, [0.0, 0.0, 0.08])
    store = {}
    assert not tracking._is_flight(_segment_of(frames, zigzag, wild, store, sigma), store,
                                   fps, cfg)


def _low_lift(rng, fps, sigma):
    """A shuttle falling to a low hit (z ~ 0.35 m) and lifted back high, 1.2 s after:
    frames, true positions, velocities, measured positions and the first frame after the
    hit."""
    frames, pos, hit_frame = _hit_match_at(fps, np.array([0.3, -1.0, 2.0]),
                                           np.array([0.0, 9.0, -2.0]),
                                           np.array([0.5, -8.0, 9.0]), 0.5, 150)
    vel = np.gradient(pos, axis=0) * fps
    return frames, pos, vel, pos + rng.normal(0, sigma, pos.shape), frames[frames > hit_frame][0]


def test_a_still_thing_near_a_low_hit_is_not_the_shuttle_at_rest():
    """A low lift near a player's shoe: the shoe, seen still from 15 frames after the hit,
    0.6 m from the shuttle, is not where the shuttle came to rest; the flight that started
    in between (the lift) continues the rally."""
    rng = np.random.default_rng(5)
    fps, sigma = 120.0, 0.006
    frames, pos, vel, xyz, first_after = _low_lift(rng, fps, sigma)
    store: dict = {}
    before, after = frames < first_after, frames >= first_after
    segs = [_segment_of(frames[m], xyz[m], vel[m], store, sigma) for m in (before, after)]
    shoe_frames = np.arange(first_after + 15, first_after + 45)
    shoe = pos[before][-1] * [1, 1, 0] + [0.0, 0.6, 0.1] + rng.normal(0, sigma, (30, 3))
    still = _segment_of(shoe_frames, shoe, np.zeros_like(shoe), store, sigma)
    still.end = "still"
    rallies = tracking._group_rallies([*segs, still], store, fps, tracking.TrackerConfig())
    assert len(rallies) == 1 and len(rallies[0]) == 2


def test_a_long_flight_whose_first_points_are_off_is_a_flight():
    """Just after a hit the blob merges with the racket: a tenth of a second of points
    5 sigma off. The track is still a flight (its next quarter second is one)."""
    rng = np.random.default_rng(6)
    fps, sigma = 120.0, 0.006
    frames, pos, vel, xyz, first_after = _low_lift(rng, fps, sigma)
    after = frames >= first_after
    xyz = xyz[after]
    xyz[3:15] += rng.choice([-1.0, 1.0], (12, 3)) * 5 * sigma  # the racket's pull
    store: dict = {}
    seg = _segment_of(frames[after], xyz, vel[after], store, sigma)
    cfg = tracking.TrackerConfig()
    assert tracking._is_flight(seg, store, fps, cfg)
    # a track that is nowhere one drag flight stays out
    wobble = xyz + np.outer(np.sin(np.arange(len(xyz)) / 3.0), [0.0, 0.0, 0.1])
    seg = _segment_of(frames[after], wobble, vel[after], store, sigma)
    assert not tracking._is_flight(seg, store, fps, cfg)


def test_a_flight_far_from_where_the_shuttle_fell_unseen_is_not_its_hit():
    """The shuttle's last 0.4 m to the floor are unseen; a few frames before it lands, a
    flight starts 3 m away (a player's hand, a second shuttle): the two paths never come
    within reach of each other, so the rally ended in a landing, not a hit."""
    rng = np.random.default_rng(5)
    fps, sigma = 120.0, 0.006
    p0, v0 = np.array([0.4, -2.5, 1.1]), np.array([-0.3, 9.0, 5.0])
    t_floor = flight.integrate_until_floor(p0, v0)[3]
    t_all = np.arange(0, t_floor, 1 / fps)
    pos_a, _ = flight.integrate(p0, v0, t_all)
    seen = ~((t_all > t_all[np.argmax(pos_a[:, 2])]) & (pos_a[:, 2] < 0.4))
    f_a = 10 + np.flatnonzero(seen)
    f_floor = 10 + t_floor * fps
    start_b = int(f_floor) - 4
    p_b = pos_a[-1] + np.array([2.5, -2.0, 1.0])
    f_b = np.arange(start_b, start_b + 60)
    pos_b, _ = flight.integrate(p_b, np.array([0.5, -8.0, 4.0]), (f_b - start_b) / fps)
    frames, xyz = np.concatenate([f_a, f_b]), np.vstack([pos_a[seen], pos_b])
    order = np.argsort(frames, kind="stable")
    frames, xyz = frames[order], xyz[order]
    pts = _noisy_points(frames, xyz, rng, sigma)
    res = tracking.track_points(pts, fps, int(f_b[-1]) + 10)
    assert res.shots.rally.tolist() == [1, 2], res.shots
    assert res.shots.end[0] != "hit"


def test_a_low_hit_after_the_shuttle_was_hidden_stays_in_the_rally():
    """The shuttle comes down behind the hitter (hidden for 0.15 s but for one glimpse just
    before the hit), is lifted from 0.35 m and seen again 0.12 s later: one rally, and the
    hit timed from the flights' points, not from where the new flight was first seen."""
    rng = np.random.default_rng(8)
    fps, sigma = 120.0, 0.005
    p0, v_in = np.array([0.3, -4.0, 2.6]), np.array([0.2, 11.0, 2.0])
    t = np.arange(0, 3, 1 / fps)
    pos, _ = flight.integrate(p0, v_in, t)
    falling = np.flatnonzero((pos[:, 2] < 0.35) & (np.gradient(pos[:, 2]) < 0))
    t_hit_s = float(t[falling[0]]) + 0.3 / fps
    frames, xyz, hit = _hit_match_at(fps, p0, v_in, np.array([-0.3, -7.0, 9.0]), t_hit_s, 80)
    h = int(np.floor(hit))
    seen = ~(((frames > h - 20) & (frames < h)) | ((frames > h) & (frames <= h + 14)))
    frames, xyz = frames[seen], xyz[seen]
    pts = _noisy_points(frames, xyz, rng, sigma)
    res = tracking.track_points(pts, fps, int(frames[-1]) + 10)
    assert res.shots.rally.tolist() == [1, 1], res.shots
    assert abs(res.shots.hit_frame[1] - hit) <= 1.0


def test_a_diverged_filter_ends_its_track_instead_of_breaking_the_gate():
    """A track whose covariance blew up (a wild start's drag Jacobian; 10^9 m was seen on a
    real rally) is ended as lost when predicted; the next frame's gating goes on."""
    rng = np.random.default_rng(9)
    frames = np.arange(0, 40)
    pos, pts = _points_of_flight(np.array([0.0, -4.0, 1.5]), np.array([0.5, 12.0, 6.0]),
                                 frames, rng)
    tracker = tracking.ShuttleTracker(FPS)
    for f in frames[:20]:
        tracker.update(int(f), pts.select(pts.frame == f))
    assert len(tracker.tracks) == 1
    u = np.array([0.06, -0.006, 0.998, 0.0, 0.0, 0.0])  # one direction 10^9 m unsure
    tracker.tracks[0].kf.P = tracker.tracks[0].kf.P + 1e18 * np.outer(u, u)
    for f in frames[20:]:
        tracker.update(int(f), pts.select(pts.frame == f))
    result = tracker.finish()
    assert len(result.track) > 0 and np.all(np.isfinite(result.track.xyz_m))


def test_a_wild_start_run_backwards_finds_no_earlier_point_and_raises_no_warning():
    """Run backwards, quadratic drag makes a wild start's speed grow without bound (a 5 km/s
    first estimate overflows within two frames, as on a 360p binocular rally): the search
    for an earlier point gives up instead of gating with an infinite covariance."""
    rng = np.random.default_rng(4)
    frames = np.arange(7, 10)
    _, pts = _points_of_flight(np.array([0.0, 0.0, 2.0]), np.array([0.0, 5.0, 0.0]),
                               frames, rng)
    tracker = tracking.ShuttleTracker(FPS)
    for f in frames:  # free points in the frames the backward search looks at
        tracker.update(int(f), pts.select(pts.frame == f))
    assert not tracker.tracks and all(tracker._free_by_frame.get(int(f)) for f in frames)
    x, P = np.array([0.0, 0.0, 2.0, 0.0, 5000.0, 0.0]), np.eye(6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tracker._point_before(10, x, P) is None


def test_a_thing_fixed_in_one_image_paired_with_motion_in_the_other_is_not_a_flight():
    """After a landing the shuttle lies still in the left image while, in the right one,
    something moves along its epipolar line (a player's foot; seen on a 360p 60 fps wide
    rig): the pairs triangulate along the left camera's ray, 7 m/s and falling like a
    flight, and called a landing. Fixed in one image: no flight."""
    rng = np.random.default_rng(0)
    cams = make_rig("wide", (640, 360), rng)
    fps, n = 60.0, 13
    rest = np.array([1.97, 6.6, 0.02])
    centre = cams["left"].centre_m
    ray = (rest - centre) / np.linalg.norm(rest - centre)
    depth = np.linalg.norm(rest - centre) - 6.0 + 7.0 * np.arange(n) / fps
    along_ray = centre + depth[:, None] * ray
    frames = np.arange(20, 20 + n)
    uv_l = cams["left"].project(np.repeat(rest[None], n, 0)) + rng.normal(0, 0.2, (n, 2))
    uv_r = cams["right"].project(along_ray) + rng.normal(0, 0.2, (n, 2))
    area, ones = np.full(n, 4.0), np.ones(n)
    left = Detections(frames, uv_l, area, ones, 0 * ones, 30 * ones)
    right = Detections(frames, uv_r, area, ones, 0 * ones, 30 * ones)
    pts = stereo.match_frames(cams, left, right)
    assert len(pts) == n
    assert len(tracking.track_points(pts, fps, 60).shots) == 0
    blind = tracking.TrackerConfig(min_image_motion_each_px=0.0)
    assert len(tracking.track_points(pts, fps, 60, blind).shots) == 1


def _flight_rows(xyz: np.ndarray, v: np.ndarray, frames: np.ndarray, store: dict):
    """A tracking._Flight through points ``xyz`` (K, 3) at ``frames`` (see _segment_of)."""
    return tracking._Flight(_segment_of(frames, xyz, v, store, 0.01).rows, "hit")


def test_flights_that_never_meet_across_a_gap_have_no_hit_between_them():
    """A hand carrying the shuttle in the far half, then 110 frames unseen, then a serve
    climbing at 20 m/s from the near half: no racket joins them (their curves never come
    within hit_reach_m), so the serve's hit is at its first point, not where the curves
    come closest (the serve run back 30 ms, 0.3-1.5 m below the floor on a rendered match).
    Two flights that meet at a hit across a short gap still have it where they meet."""
    fps, cfg, store = 120.0, tracking.TrackerConfig(), {}
    hand_f = np.arange(100, 106)
    hand = _flight_rows(np.array([[2.7, 5.4, 0.8]]) + 0.002 * np.arange(6)[:, None],
                        np.tile([0.2, 0.2, 0.0], (6, 1)), hand_f, store)
    t = np.arange(60) / fps
    p, v = flight.integrate(np.array([0.8, -1.9, 1.0]), np.array([-1.5, 13.0, 20.0]), t)
    serve = _flight_rows(p, v, 216 + np.arange(60), store)
    hit, xyz, first, gap_m = tracking._hit_between(hand, serve, store, fps, cfg)
    assert gap_m > cfg.hit_reach_m
    assert hit == pytest.approx(215.5) and first == 216
    np.testing.assert_allclose(xyz, p[0])
    # a clear hit back at frame 41 from where the approaching flight was last seen (frame
    # 39), first seen at frame 43
    pa, va = flight.integrate(np.array([0.5, 4.0, 3.0]), np.array([0.0, -12.0, -2.0]),
                              np.arange(40) / fps)
    pb, vb = flight.integrate(pa[-1], np.array([0.0, 14.0, 12.0]), (2 + np.arange(40)) / fps)
    store = {}
    a = _flight_rows(pa, va, np.arange(40), store)
    b = _flight_rows(pb, vb, 43 + np.arange(40), store)
    hit, _, _, gap_m = tracking._hit_between(a, b, store, fps, cfg)
    assert 39.0 <= hit <= 43.0 and gap_m < cfg.hit_reach_m


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_a_track_landing_while_the_shuttle_is_high_up_does_not_end_the_rally(seed):
    """Short baseline: a clear climbs out of the top of the picture; meanwhile something
    tossed on the near court (a player's head or racket, as a 360p binocular rig saw it)
    is followed as it comes down, lost 0.9 m up, its path reaching the floor in 0.2 s;
    10 frames later the clear comes back into view 3.5 m up. One shuttle cannot be coming
    down to the floor and metres up at once: the rally goes on, one rally to the clear's
    landing, not a landing and a new rally."""
    rng = np.random.default_rng(seed)
    fps, camera = 120.0, np.array([0.0, -16.0, 1.5])
    p0, v0 = np.array([0.5, -5.5, 1.2]), np.array([0.2, 14.0, 16.0])
    frames = np.arange(int(flight.integrate_until_floor(p0, v0)[3] * fps))
    pos, _ = flight.integrate(p0, v0, frames / fps)
    seen = pos[:, 2] < 3.5
    clear = _line_of_sight_points(frames[seen], pos[seen], rng, camera, along_m=0.1)
    back = frames[seen][frames[seen] > frames[~seen][0]][0]
    toss_frames = np.arange(back - 10 - 64, back - 10 + 1)
    toss_xyz, toss_v = flight.integrate(np.array([0.8, -4.0, 1.2]), np.array([0.5, -1.0, 2.0]),
                                        (toss_frames - toss_frames[0]) / fps)
    assert 0.8 < toss_xyz[-1, 2] < 1.0
    assert flight.integrate_until_floor(toss_xyz[-1], toss_v[-1])[3] < 0.25  # max_coast_s
    toss = _line_of_sight_points(toss_frames, toss_xyz, rng, camera, along_m=0.1)
    res = tracking.track_points(Points3D.concat([clear, toss]), fps, len(frames) + 60)
    assert set(res.shots.rally) == {1}, res.shots
    assert res.track.frame[res.track.measured].max() >= frames[seen][-1] - 1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_clear_falling_from_out_of_view_is_a_flight_despite_a_metre_of_depth_error(seed):
    """A 360p binocular rig sees a clear only on its way down at the far end, 15-20 m away:
    depth sigma 1.3 m, 12 cm across (what its stereo gave). It falls 5.5 m, speeding up to
    its terminal speed, nearly a straight line, which a 5 m/s bound fits in that noise; but
    no hand or racket moves 5 m up or down: it is the rally's flight, followed to the
    floor."""
    rng = np.random.default_rng(seed)
    fps, camera = 120.0, np.array([0.5, -11.0, 4.5])
    p0, v0 = np.array([-0.5, -3.5, 2.6]), np.array([1.0, 24.0, 18.0])
    frames = np.arange(int(flight.integrate_until_floor(p0, v0)[3] * fps))
    pos, _ = flight.integrate(p0, v0, frames / fps)
    apex = np.argmax(pos[:, 2])
    down = (frames > apex) & (pos[:, 2] < pos[apex, 2] - 0.3)  # out of view above that
    assert np.ptp(pos[down, 2]) > 5.0
    pts = _line_of_sight_points(frames[down], pos[down], rng, camera, along_m=1.3,
                                across_m=0.12)
    res = tracking.track_points(pts, fps, len(frames) + 60)
    assert len(res.shots) == 1, res.shots
    measured = res.track.frame[res.track.measured]
    assert measured.min() <= frames[down][5] and measured.max() >= frames[down][-3]
