"""The report: drawings checked against the data, the page checked in headless Chromium."""

import io
import math
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from rich.console import Console
from rich.progress import Progress
from typer.testing import CliRunner

from hawkeye import court, report
from hawkeye.camera import CameraModel, look_at
from hawkeye.cli import app
from hawkeye.flight import SHUTTLE, integrate_until_floor
from hawkeye.workspace import Match, Rig, write_csv

FPS = 30.0
SIZE = (320, 180)
SIGMA_M = 0.015
ENSURE_CHROMIUM = Path(__file__).resolve().parent / "ensure_chromium.sh"


# --- a small synthetic match --------------------------------------------------------------


def _camera(centre, target, f_px, kappa1=-2e-7):
    R = look_at(centre, target)
    cam = CameraModel(SIZE, f_px, SIZE[0] / 2 + 1.5, SIZE[1] / 2 - 1.0, R,
                      -R @ np.asarray(centre, float), kappa1=kappa1, rms_px=0.42)
    return cam


def _cameras():
    return {"left": _camera([-1.0, -13.0, 6.0], [0.0, 0.5, 0.0], 150.0),
            "right": _camera([10.0, 1.5, 5.0], [0.0, 0.0, 0.5], 120.0)}


def _flight(p0, v0, start_frame, until_z=None):
    """Frames, times and cork positions of one shot, sampled at FPS; and the contact."""
    ts, ps, _, t_contact = integrate_until_floor(np.array(p0, float), np.array(v0, float),
                                                 step_s=1e-3)
    t0 = start_frame / FPS
    frames = np.arange(math.ceil(start_frame), math.floor(start_frame + ts[-1] * FPS) + 1)
    t_rel = frames / FPS - t0
    xyz = np.column_stack([np.interp(t_rel, ts, ps[:, k]) for k in range(3)])
    if until_z is not None:  # the shot is intercepted on the way down at this height
        stop = np.nonzero((np.diff(xyz[:, 2]) < 0) & (xyz[1:, 2] < until_z))[0]
        keep = stop[0] + 2 if len(stop) else len(xyz)
        frames, xyz = frames[:keep], xyz[:keep]
    return frames, xyz, t0 + t_contact


def _synthetic_match(rng):
    """Three rallies: a high serve smashed back IN, a clear landing 2 cm beyond the back
    boundary (a close OUT), and a net shot with no floor contact. Velocities were aimed
    offline (bisection on the speed) at those landing points."""
    rallies = []
    # rally 1: serve from the near half, smashed back from the far rear court
    f1, x1, _ = _flight([0.4, -3.0, 1.0], [-1.342, 18.795, 26.85], 10, until_z=2.6)
    f2, x2, c2 = _flight(x1[-1], [2.351, -47.027, -10.346], f1[-1] + 1)
    rallies.append([(f1, x1), (f2, x2), c2])
    # rally 2: a clear from the far half landing just beyond the near back boundary
    f3, x3, c3 = _flight([0.3, 5.0, 2.4], [-0.7861, -39.3041, 31.4433], f2[-1] + 30)
    rallies.append([(f3, x3), c3])
    # rally 3: into the net, no floor contact
    f4, x4, _ = _flight([-0.5, -2.5, 0.9], [0.2, 5.0, 2.0], f3[-1] + 30)
    f4, x4 = f4[x4[:, 1] < -0.05], x4[x4[:, 1] < -0.05]
    rallies.append([(f4, x4), math.nan])
    return rallies


def _tables(rallies, cams, rng):
    traj, landings, shots = [], [], []
    for r, rally in enumerate(rallies, start=1):
        *flights, t_contact = rally
        for s, (frames, xyz) in enumerate(flights, start=1):
            df = pd.DataFrame({"frame": frames, "time_s": frames / FPS, "x": xyz[:, 0],
                               "y": xyz[:, 1], "z": xyz[:, 2]})
            measured = rng.random(len(df)) > 0.1
            df["measured"] = measured.astype(int)
            for name, cam in cams.items():
                uv = cam.project(xyz) + rng.normal(0, 0.3, (len(xyz), 2))
                uv[~measured] = np.nan
                df[f"u_{name}"], df[f"v_{name}"] = uv[:, 0], uv[:, 1]
            df["rally"], df["shot"] = r, s
            traj.append(df)
            v0 = (xyz[1] - xyz[0]) * FPS
            shots.append({"rally": r, "shot": s, "hit_frame": frames[0],
                          "hit_time_s": frames[0] / FPS, "hit_x_m": xyz[0, 0],
                          "hit_y_m": xyz[0, 1], "hit_z_m": xyz[0, 2],
                          "speed_mps": float(np.linalg.norm(v0)), "apex_z_m": xyz[:, 2].max(),
                          "end": "hit" if s < len(flights) else "landed",
                          "serve_call": "IN" if s == 1 else None,
                          "serve_margin_m": 0.5 if s == 1 else math.nan,
                          "serve_confidence": 0.99 if s == 1 else math.nan, "model": "drag"})
        landings.append(_landing_row(r, flights[-1][1], t_contact))
    return pd.concat(traj, ignore_index=True), pd.DataFrame(landings), pd.DataFrame(shots)


def _landing_row(rally, xyz, t_contact):
    if not np.isfinite(t_contact):
        return {"rally": rally, "frame": math.nan, "time_s": math.nan, "x_m": math.nan,
                "y_m": math.nan, "call": "NONE", "margin_m": math.nan, "sigma_m": math.nan,
                "confidence": math.nan, "close": False, "status": "no_contact: net",
                "model": "drag"}
    x, y = xyz[-1, 0], xyz[-1, 1]
    margin = float(court.margin_m(x, y, court.rally_area("singles")))
    conf = 0.5 * (1 + math.erf(abs(margin) / SIGMA_M / math.sqrt(2)))
    return {"rally": rally, "frame": t_contact * FPS, "time_s": t_contact, "x_m": x, "y_m": y,
            "call": court.call_for(margin), "margin_m": margin, "sigma_m": SIGMA_M,
            "confidence": conf, "close": abs(margin) < 2 * SIGMA_M, "status": "landed",
            "model": "drag"}


def _write_video(path, cam, traj, n_frames):
    """Dark floor with the court lines, the cork a bright dot where the camera sees it."""
    base = np.full((SIZE[1], SIZE[0], 3), 50, np.uint8)
    for s in court.LINE_STRIPS:
        ends = np.array([[s.x_min, s.y_min, 0], [s.x_max, s.y_max, 0]])
        uv = np.round(cam.project(ends)).astype(int)
        cv2.line(base, tuple(uv[0]), tuple(uv[1]), (200, 200, 200), 1)
    uv = cam.project(traj[["x", "y", "z"]].to_numpy(float))
    at = dict(zip(traj["frame"].astype(int), uv, strict=True))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, SIZE)
    for i in range(n_frames):
        img = base.copy()
        if i in at and np.isfinite(at[i]).all():
            cv2.circle(img, tuple(int(v) for v in np.round(at[i])), 2, (255, 255, 255), -1)
        writer.write(img)
    writer.release()


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A processed synthetic match: rig, match folder with videos, reports/<m>/*.csv."""
    ws = tmp_path_factory.mktemp("ws")
    rng = np.random.default_rng(7)
    cams = _cameras()
    traj, landings, shots = _tables(_synthetic_match(rng), cams, rng)
    rig = Rig(ws / "calibration" / "rig")
    rig.write_cameras(cams)
    match = Match(ws / "matches" / "m1")
    match.path.mkdir(parents=True)
    match.write_info(rig.cameras_path, "singles")
    n_frames = int(traj["frame"].max()) + 10
    for name, cam in cams.items():
        _write_video(match.video_path(name), cam, traj, n_frames)
    for name, df in (("landings", landings), ("trajectory", traj), ("shots", shots)):
        write_csv(match.report_path(f"{name}.csv"), df)
    return {"ws": ws, "match": match, "cams": cams, "traj": traj, "landings": landings,
            "shots": shots, "n_frames": n_frames}


def _info(n_frames, traj):
    return {"version": "9.9.9-test", "discipline": "singles", "fps": FPS,
            "calibration_rms_px": {"left": 0.42, "right": 0.42}, "frames_processed": n_frames,
            "frames_with_point": int(traj["measured"].sum())}


# --- pure functions -----------------------------------------------------------------------


@pytest.mark.parametrize("args, expected", [
    ((-5.5, 2.6, 3.0, 45.0, 2.7), "smash"),  # overhead, fast, never rises
    ((-5.0, 2.4, 3.5, 45.0, 2.4, -8.0), "smash"),  # ... launched downward
    ((-5.0, 2.4, 3.5, 28.0, 2.5, 5.0), "drive"),  # overhead but flat, upward: a drive
    ((-5.5, 2.5, 5.8, 40.0, 6.0), "clear"),  # overhead, high
    ((-1.5, 0.4, 5.5, 30.0, 5.5), "lift"),  # from below, high
    ((-1.5, 0.4, 3.2, 30.0, 5.5), "lift"),  # ... met early, mid court
    ((-5.0, 2.3, 1.8, 14.0, 2.6), "drop"),  # slow into the front court
    ((-1.2, 0.6, 1.0, 6.0, 1.7), "net shot"),  # front court to front court, slow, low
    ((-3.5, 1.2, 4.5, 25.0, 1.5), "drive"),  # flat and fast, mid court
    ((-3.5, 1.2, 3.5, 12.0, 3.2), "other"),
    ((math.nan, 1.2, 2.2, 2.0, 3.0), "unknown"),
])
def test_classify_shot(args, expected):
    assert report.classify_shot(*args) == expected


def test_classify_serve_by_depth():
    assert report.classify_shot(-2.5, 1.1, 2.4, 8.0, 1.9, is_serve=True) == "short serve"
    assert report.classify_shot(-2.5, 1.1, 6.4, 15.0, 4.5, is_serve=True) == "long serve"


def test_net_crossing_of_a_straight_flight():
    # straight line from (1, -1, 1.6) to (1, 1, 2.0): crosses y = 0 at z = 1.8, x = 1
    xyz = np.column_stack([np.ones(5), np.linspace(-1, 1, 5), np.linspace(1.6, 2.0, 5)])
    x, z, clearance = report.net_crossing(xyz)
    assert x == pytest.approx(1.0) and z == pytest.approx(1.8)
    assert clearance == pytest.approx(1.8 - SHUTTLE.cork_radius_m - court.net_top_height_m(1.0))
    assert all(math.isnan(v) for v in report.net_crossing(xyz[xyz[:, 1] < 0]))


def test_flight_speed_is_the_true_speed_and_does_not_blur_across_hits():
    t = np.arange(10) / FPS
    v1, v2 = np.array([1.0, 8.0, 4.0]), np.array([0.0, -20.0, -3.0])
    xyz = np.vstack([np.outer(t[:5], v1), np.outer(t[5:] - t[5], v2) + 5 * v1 / FPS])
    traj = pd.DataFrame({"time_s": t, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                         "rally": 1, "shot": [1] * 5 + [2] * 5})
    speed = report.flight_speed_mps(traj)
    np.testing.assert_allclose(speed[:5], np.linalg.norm(v1), rtol=1e-9)
    np.testing.assert_allclose(speed[5:], np.linalg.norm(v2), rtol=1e-9)


def test_rally_shot_table_reads_the_flight(workspace):
    traj, shots, landings = workspace["traj"], workspace["shots"], workspace["landings"]
    table = report.rally_shot_table(traj[traj.rally == 1], shots[shots.rally == 1],
                                    landings.iloc[0])
    assert list(table["shot"]) == [1, 2]
    assert list(table["from"]) == ["near", "far"]
    assert table["type"].iloc[0] in ("short serve", "long serve")
    assert table["type"].iloc[1] == "smash"
    # the serve rises over the net from the near half; the smash crosses it going down
    assert np.isfinite(table["net_clearance_m"]).all()
    # without shots.csv the same numbers come from the trajectory
    alone = report.rally_shot_table(traj[traj.rally == 1], pd.DataFrame(), landings.iloc[0])
    np.testing.assert_allclose(alone["apex_z_m"], table["apex_z_m"], atol=1e-9)
    np.testing.assert_allclose(alone["speed_mps"], table["speed_mps"], rtol=0.05)


def test_format_margin():
    assert report.format_margin_mm(0.0123) == "+12 mm"
    assert report.format_margin_mm(-0.0035) == "-4 mm"
    assert report.format_margin_mm(math.nan) == "—"


# --- drawings against the data ------------------------------------------------------------


def _colour_centroid(png, hex_colour, tol=12):
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    b, g, r = report._bgr(hex_colour)
    mask = np.all(np.abs(img.astype(int) - [b, g, r]) <= tol, axis=2)
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()]), len(rows), img


def test_landing_map_draws_each_landing_at_its_court_position():
    landings = pd.DataFrame({
        "rally": [1, 2, 3], "x_m": [1.2, -2.65, math.nan], "y_m": [4.5, -6.9, math.nan],
        "call": ["IN", "OUT", None], "margin_m": [1.39, -0.2, math.nan],
        "sigma_m": [0.02, 0.03, math.nan], "close": [False, False, False]})
    cmap = report.render_landing_map(landings, "singles", dpi=100)
    for (x, y), call in (((1.2, 4.5), "IN"), ((-2.65, -6.9), "OUT")):
        centroid, n, img = _colour_centroid(cmap.png, report.CALL_COLOURS[call])
        assert n > 10, f"{call} marker not found"
        np.testing.assert_allclose(centroid, cmap.pixel_of(x, y), atol=1.0)
    # the transform agrees with the drawing itself: floor inside the court, surround outside
    floor = np.array(report._bgr(report.FLOOR_COLOUR))
    surround = np.array(report._bgr(report.SURROUND_COLOUR))
    for (x, y), expected in (((0.7, 3.3), floor), ((3.4, 3.3), surround),
                             ((-1.5, -4.0), floor), ((0.0, -7.1), surround)):
        col, row = np.round(cmap.pixel_of(x, y)).astype(int)
        np.testing.assert_allclose(img[row, col], expected, atol=3)
    # a landing in the far half was hit from the near half: it is drawn in the left panel
    assert cmap.pixel_of(1.2, 4.5)[0] < img.shape[1] / 2 < cmap.pixel_of(-2.65, -6.9)[0]
    # the heat map colours the cells that hold a landing, OUT ones beyond the lines too
    heat = report.render_heatmaps(landings, "singles", dpi=100)
    himg = cv2.imdecode(np.frombuffer(heat.png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    x_edges, y_edges = report.heatmap_edges()
    for (x, y), hot in (((1.2, 4.5), True), ((-2.65, -6.9), True), ((1.2, -4.5), False),
                        ((-2.65, 6.9), False)):
        # a quarter into the landing's cell, clear of the count printed at its centre
        ix, iy = np.searchsorted(x_edges, x) - 1, np.searchsorted(y_edges, y) - 1
        corner = (0.75 * x_edges[ix] + 0.25 * x_edges[ix + 1],
                  0.75 * y_edges[iy] + 0.25 * y_edges[iy + 1])
        col, row = np.round(heat.pixel(report.hitting_side(y), *corner)).astype(int)
        b, g, r = himg[row, col]
        assert (r > g + 40 and r > b + 40) == hot, (x, y, (b, g, r))


def test_sigma_ellipse_follows_the_contact_covariance():
    a, b, angle = 0.30, 0.05, math.radians(30)
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    cov = rot @ np.diag([a * a, b * b]) @ rot.T
    row = pd.Series({"x_m": 1.0, "y_m": 2.0, "call": "IN", "sigma_m": 0.02,
                     "cov_xx_m2": cov[0, 0], "cov_xy_m2": cov[0, 1], "cov_yy_m2": cov[1, 1]})
    ellipse = report._sigma_ellipse(row)
    assert (ellipse.width, ellipse.height) == (pytest.approx(2 * a), pytest.approx(2 * b))
    assert ellipse.angle % 180 == pytest.approx(30.0)
    circle = report._sigma_ellipse(row.drop(["cov_xx_m2", "cov_xy_m2", "cov_yy_m2"]))
    assert circle.radius == pytest.approx(0.02)


def test_line_closeup_is_to_millimetre_scale():
    # 19 mm beyond the near back boundary (its strip: y in [-6.70, -6.66])
    landing = pd.Series({"rally": 2, "frame": 100.0, "x_m": 0.3, "y_m": -6.719, "call": "OUT",
                         "margin_m": -0.019, "sigma_m": 0.015, "confidence": 0.9})
    drawn = report.render_line_review(landing, "singles", [])
    img = cv2.imdecode(np.frombuffer(drawn.png, np.uint8), cv2.IMREAD_COLOR)
    px_per_mm = np.linalg.norm(drawn.affines["closeup"][:, 0])
    centroid, n, _ = _colour_centroid(drawn.png, report.CALL_COLOURS["OUT"], tol=4)
    np.testing.assert_allclose(centroid, drawn.pixel("closeup", 0, 0), atol=1.0)
    footprint_mm2 = np.pi * (1000 * SHUTTLE.cork_radius_m) ** 2
    assert n / px_per_mm**2 == pytest.approx(footprint_mm2, rel=0.15)
    white, floor = np.array([255, 255, 255]), np.array(report._bgr(report.FLOOR_COLOUR))
    for dy_mm, expected in ((10, floor), (25, white), (53, white), (65, floor)):
        col, row = np.round(drawn.pixel("closeup", 40.0, dy_mm)).astype(int)
        np.testing.assert_allclose(img[row, col], expected, atol=3, err_msg=str(dy_mm))


def test_read_video_frames_seeks_the_right_frames(tmp_path):
    path = tmp_path / "grey.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, SIZE)
    for i in range(60):
        writer.write(np.full((SIZE[1], SIZE[0], 3), 4 * i, np.uint8))
    writer.release()
    for max_skip in (90, 0):  # decoding forward, and seeking every time
        seen = {}
        wanted = {i: [lambda img, i=i, seen=seen: seen.__setitem__(i, img.mean())]
                  for i in (51, 3, 4, 30)}
        assert report.read_video_frames(path, wanted, max_skip_frames=max_skip) == 4
        for i, level in seen.items():
            assert level == pytest.approx(4 * i, abs=3), (i, max_skip)


def test_crops_show_the_shuttle_where_it_was_detected(workspace):
    w = workspace
    crops = report.camera_crops(w["landings"], w["traj"], w["cams"],
                                {k: w["match"].video_path(k) for k in w["cams"]})
    assert sorted(crops) == [0, 1]  # rally 3 has no contact
    checked = 0
    for items in crops.values():
        for crop in items:
            assert crop.image_rgb is not None and len(crop.detections_px)
            # the brightest pixel of the crop is the cork in that frame; the overlay's
            # newest detection (same frame, 0.3 px noise) lies on it
            grey = crop.image_rgb.astype(int).sum(axis=2)
            v, u = np.unravel_index(np.argmax(grey), grey.shape)
            cork = np.array([u + crop.origin_px[0], v + crop.origin_px[1]])
            frame_rows = w["traj"][w["traj"].frame == crop.frame]
            if frame_rows.empty or not np.isfinite(frame_rows[f"u_{crop.camera}"]).all():
                continue
            assert np.linalg.norm(cork - crop.detections_px[-1]) < 3.0
            checked += 1
    assert checked >= 2


def test_report_from_folder_prints_the_csv_margins(workspace):
    match = workspace["match"]
    page = report.write_report_from_folder(match, config=report.ReportConfig(
        replay_video=False))
    text = page.read_text()
    csv = pd.read_csv(match.report_path("landings.csv"))
    for m in csv["margin_m"].dropna():
        assert f'<span class="margin">{report.format_margin_mm(m)}</span>' in text
    assert "no_contact: net" in text
    assert text.count("<img ") == 2 + 3 + 2  # map, heat map, 3 flights, 2 reviews
    assert "OUT" in text and "CLOSE" in text  # rally 2 lands just out


def test_report_from_folder_says_when_the_stream_called_each_landing(workspace):
    """With live_calls.csv beside the landings (what `hawkeye process` writes), the rally
    table says when each landing was first and finally called; without it, nothing."""
    from hawkeye.live import LIVE_CALL_COLUMNS

    match = workspace["match"]
    landings = pd.read_csv(match.report_path("landings.csv"))
    landed = landings[landings.status == "landed"]
    final = landed.assign(called_at_frame=landed.frame.astype(int) + 60, compute_s=0.05,
                          final=True)
    live_path = match.report_path("live_calls.csv")
    final[LIVE_CALL_COLUMNS].to_csv(live_path, index=False)
    try:
        text = report.write_report_from_folder(match, config=report.ReportConfig(
            replay_video=False)).read_text()
    finally:
        live_path.unlink()
    assert "called live, first / final (s)" in text and "Called live:" in text
    assert text.count("<td>—</td>") >= 1  # the rally with no contact
    again = report.write_report_from_folder(match, config=report.ReportConfig(
        replay_video=False)).read_text()
    assert "called live" not in again


def test_review_cli(workspace):
    match = workspace["match"]
    runner = CliRunner()
    result = runner.invoke(app, ["review", str(match.path), "--rally", "2"])
    assert result.exit_code == 0, result.output
    page = match.report_path("review_rally_2.html")
    assert page.is_file() and str(page.name) in result.output
    margin = report.format_margin_mm(float(workspace["landings"].iloc[1]["margin_m"]))
    assert margin in page.read_text()
    # the review page plays its landing from the match's replay video when there is one
    player = '<video class="landing-replay"'
    assert not match.report_path(report.REPLAY_FILE).exists() and player not in page.read_text()
    match.report_path(report.REPLAY_FILE).touch()
    try:
        assert runner.invoke(app, ["review", str(match.path), "--rally", "2"]).exit_code == 0
        assert page.read_text().count(player) == 1
    finally:
        match.report_path(report.REPLAY_FILE).unlink()
    bad = runner.invoke(app, ["review", str(match.path), "--rally", "9"])
    assert bad.exit_code == 2 and "no rally 9" in bad.output


def test_review_of_an_unprocessed_match(tmp_path, workspace):
    match = Match(tmp_path / "matches" / "fresh")
    match.path.mkdir(parents=True)
    match.write_info(Rig(workspace["ws"] / "calibration" / "rig").cameras_path, "singles")
    result = CliRunner().invoke(app, ["review", str(match.path), "--rally", "1"])
    assert result.exit_code == 2 and "not been processed" in result.output


def test_report_tolerates_empty_and_partial_tables(tmp_path, workspace):
    cams = workspace["cams"]
    out = report.write_report(tmp_path / "empty", match_name="empty", landings=pd.DataFrame(),
                              trajectory=pd.DataFrame(), shots=pd.DataFrame(), cameras=cams,
                              info={})
    assert "No rallies" in out.read_text()
    landings = workspace["landings"][["rally", "x_m", "y_m", "margin_m"]]  # no call, no sigma
    traj = workspace["traj"][["frame", "time_s", "x", "y", "z"]]  # no rally, no shot
    console = Console(file=io.StringIO(), force_terminal=False)
    with Progress(console=console) as bar:  # a Rich progress bar is driven too
        out = report.write_report(tmp_path / "partial", match_name="partial",
                                  landings=landings, trajectory=traj, shots=pd.DataFrame(),
                                  cameras=cams, info={"discipline": "doubles"},
                                  video_paths={"left": tmp_path / "missing.mp4"}, progress=bar)
        assert {t.description for t in bar.tasks} >= {"camera crops", "rally pages"}
        assert all(t.finished for t in bar.tasks)
    assert report.format_margin_mm(float(landings["margin_m"].iloc[0])) in out.read_text()


# --- the whole page in a browser ----------------------------------------------------------


def _chromium() -> str:
    if shutil.which("chromium") is None:
        done = subprocess.run(["sh", str(ENSURE_CHROMIUM)], capture_output=True, text=True,
                              timeout=900)
        if done.returncode != 0 or shutil.which("chromium") is None:
            pytest.skip("chromium is absent and could not be installed by "
                        f"{ENSURE_CHROMIUM.name}: {done.stderr.strip()[-300:]}")
    return shutil.which("chromium")


def _open_in_chromium(page: Path, profile: Path, *extra: str) -> subprocess.CompletedProcess:
    args = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", f"--user-data-dir={profile}", "--enable-logging=stderr",
            "--v=0", "--virtual-time-budget=5000", *extra, page.resolve().as_uri()]
    return subprocess.run(args, capture_output=True, text=True, timeout=60)


def _console_messages(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if ":CONSOLE" in line]


def _image_state(dom: str) -> str:
    found = re.search(r'<body[^>]*data-images="([^"]*)"', dom)
    return found.group(1) if found else "no marker"


def test_page_opens_in_chromium_with_every_image_decoded(tmp_path, workspace, capsys):
    w = workspace
    report_dir = tmp_path / "reports" / "m1"
    progress_calls = []
    page = report.write_report(
        report_dir, match_name="m1", landings=w["landings"], trajectory=w["traj"],
        shots=w["shots"], cameras=w["cams"], info=_info(w["n_frames"], w["traj"]),
        video_paths={k: w["match"].video_path(k) for k in w["cams"]},
        progress=lambda *a: progress_calls.append(a))
    assert {c[0] for c in progress_calls} >= {"replay video", "rally pages"}
    text = page.read_text()
    assert "9.9.9-test" in text and "0.42 px" in text and "frames with a 3D point" in text
    assert not re.search(r'(src|href)="(https?:)?//', text)  # nothing external
    _check_replay(report_dir / report.REPLAY_FILE, w)
    _check_landing_replays(text, w["landings"])

    dom = _open_in_chromium(page, tmp_path / "profile", "--dump-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert _image_state(dom.stdout) == f"ok {text.count('<img ')}"
    assert _console_messages(dom.stderr) == []
    # the browser decodes the replay (it could not play the MPEG-4 part 2 one: error 4)
    state = re.search(r'<body[^>]*data-replay="([^"]*)"', dom.stdout)
    assert state is not None, "the page has no replay video"
    w_px, h_px = w["cams"]["left"].image_size
    assert re.fullmatch(rf"(metadata|loaded) {w_px}x{h_px} {w['n_frames'] / FPS:.2f} s",
                        state.group(1)), state.group(1)
    shot = report_dir / "screenshot.png"
    snap = _open_in_chromium(page, tmp_path / "profile2", f"--screenshot={shot}",
                             "--window-size=1280,2000")
    assert snap.returncode == 0 and shot.is_file(), snap.stderr[-2000:]
    assert _console_messages(snap.stderr) == []
    img = cv2.imread(str(shot))
    assert img.shape[:2] == (2000, 1280) and img.std() > 10  # something was drawn
    with capsys.disabled():
        print(f"\nreport screenshot: {shot}")


def test_chromium_check_catches_a_broken_page(tmp_path):
    # the same check on a page with a broken image and a script error must fail
    bad = tmp_path / "bad.html"
    good_png = report._png(report._figure(1, 1, 20))
    bad.write_text(report._page("bad", [report._img(good_png, "ok"),
                                        '<img alt="x" src="data:image/png;base64,AAAA">',
                                        "<script>undefinedFunction();</script>"]))
    dom = _open_in_chromium(bad, tmp_path / "profile", "--dump-dom")
    assert _image_state(dom.stdout) == "broken 1 of 2"
    assert any("undefinedFunction" in m for m in _console_messages(dom.stderr))


def _check_landing_replays(text: str, landings: pd.DataFrame):
    """Each landed rally's section plays the replay's stretch around its contact, slowed."""
    stretches = re.findall(r'<video class="landing-replay"[^>]*data-rate="([^"]+)"[^>]*'
                           r'src="replay_left\.mp4#t=([0-9.]+),([0-9.]+)"', text)
    contacts = landings["time_s"].dropna().to_numpy(float)
    assert len(stretches) == len(contacts) > 0
    cfg = report.ReportConfig()
    for (rate, start, end), t in zip(stretches, contacts, strict=True):
        assert float(rate) == cfg.replay_slow_rate
        assert float(start) == pytest.approx(max(t - cfg.replay_before_s, 0.0), abs=1e-3)
        assert float(end) == pytest.approx(t + cfg.replay_after_s, abs=1e-3)


def _check_replay(path: Path, w):
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == w["n_frames"]
    landing = w["landings"].iloc[0]
    index = int(math.ceil(landing["frame"])) + 2  # the landing marker is on
    cap.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, img = cap.read()
    cap.release()
    assert ok
    uv = w["cams"]["left"].project(np.array([[landing["x_m"], landing["y_m"], 0.0]]))[0]
    b, g, r = report._bgr(report.CALL_COLOURS[landing["call"]])
    near = img[int(uv[1]) - 12:int(uv[1]) + 13, int(uv[0]) - 12:int(uv[0]) + 13].astype(int)
    hue = (near[..., 0] > near[..., 2] + 60) if b > r else (near[..., 2] > near[..., 0] + 60)
    assert hue.sum() >= 5, "landing marker not drawn at the contact point"
