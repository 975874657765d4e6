"""Tests of the match simulator (hawkeye.simulate)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from hawkeye import court, flight, render
from hawkeye.cli import app
from hawkeye.errors import InputError
from hawkeye.simulate import LAYOUTS, SimConfig, design_shot, make_rig, simulate_workspace
from hawkeye.workspace import Match, Rig, read_cameras


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("seed", [None, 0, 1, 2, 3, 4])
@pytest.mark.parametrize("size", [(1280, 720), (320, 180), (640, 480)])
def test_rig_sees_all_landmarks(layout, seed, size):
    rng = None if seed is None else np.random.default_rng(seed)
    rig = make_rig(layout, size, rng)
    _, xyz = court.landmark_array()
    assert len(xyz) == 33
    for cam in rig.values():
        assert cam.image_size == size
        assert (cam.depth_m(xyz) > 0).all()
        assert cam.in_image(cam.project(xyz), margin_px=2).all()
        assert cam.sx == 1.0
        # barrel distortion of a few % at the corner, whatever the image size
        r2 = (size[0] / 2) ** 2 + (size[1] / 2) ** 2
        assert 0.005 < cam.kappa1 * r2 < 0.06
        assert abs(cam.cx - size[0] / 2) < 0.03 * size[0]
        assert 4.0 <= cam.centre_m[2] <= 6.5 and abs(cam.centre_m[1]) > court.HALF_LENGTH_M
    far_end = [name for name, cam in rig.items() if cam.centre_m[1] > 0]
    assert far_end == (["right"] if layout == "ends" else [])


def test_rig_layouts_and_jitter():
    wide = make_rig("wide")
    bino = make_rig("binocular")
    base_wide = np.linalg.norm(wide["left"].centre_m - wide["right"].centre_m)
    base_bino = np.linalg.norm(bino["left"].centre_m - bino["right"].centre_m)
    assert base_wide > 6.0 and 0.5 <= base_bino <= 1.0
    assert wide["left"].centre_m[0] < 0 < wide["right"].centre_m[0]
    ends = make_rig("ends")
    assert np.linalg.norm(ends["left"].centre_m - ends["right"].centre_m) > 20.0
    # facing each other: the optical axes (third rows of R) point opposite ways along y
    assert ends["left"].R[2, 1] > 0.5 and ends["right"].R[2, 1] < -0.5
    a = make_rig("wide", rng=np.random.default_rng(1))["left"]
    b = make_rig("wide", rng=np.random.default_rng(1))["left"]
    c = make_rig("wide", rng=np.random.default_rng(2))["left"]
    assert np.allclose(a.R, b.R) and a.f_px == b.f_px
    assert not np.allclose(a.centre_m, c.centre_m)
    with pytest.raises(ValueError):
        make_rig("tripod")


# --- background: the painted lines are where the true camera puts them ---------------------


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    mx = uv[:, 0].astype(np.float32).reshape(1, -1)
    my = uv[:, 1].astype(np.float32).reshape(1, -1)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR).reshape(-1)


def _line_offsets_m(gray, alpha, lens, X, Y, along_x: bool) -> np.ndarray:
    """Measured offsets (m) of a line's intensity centre across the line, near (X, Y).

    Profiles across the line are sampled in the image at the pixels of court points (by the
    true lens, used only to place them); the intensity centroid of each profile gives where
    the rendered line really is. Profiles crossing another line or the net's edge are skipped.
    """
    perp = np.array([0.0, 1.0]) if along_x else np.array([1.0, 0.0])
    along = np.array([1.0, 0.0]) if along_x else np.array([0.0, 1.0])
    out = []
    for s in np.r_[-np.arange(0.2, 0.9, 0.1), np.arange(0.2, 0.9, 0.1)]:
        base = np.array([X, Y]) + s * along
        if not court.is_on_line(base[0], base[1]):
            continue
        ends = lens.project(np.array([[*base, 0.0], [*(base + 0.01 * perp), 0.0],
                                      [*(base + 0.01 * along), 0.0]]))
        m_per_px = 0.01 / np.linalg.norm(ends[1] - ends[0])
        m_per_px_along = 0.01 / np.linalg.norm(ends[2] - ends[0])
        q = max(court.LINE_WIDTH_M / 2 + 3.0 * m_per_px, 0.06)
        tau = np.linspace(-q, q, int(20 * q / m_per_px) + 1)
        pts = base + tau[:, None] * perp
        outer = np.abs(tau) > court.LINE_WIDTH_M / 2 + 1e-3
        # no other line within 3 px of the profile (the pixel response reaches 1 px)
        guard = base + np.linspace(-1, 1, 61)[:, None, None] * (3.0 * m_per_px_along) * along
        guard = (guard + (tau[outer, None] * perp)[None]).reshape(-1, 2)
        if court.is_on_line(guard[:, 0], guard[:, 1]).any():
            continue
        uv = lens.project(np.column_stack([pts, np.zeros(len(tau))]))
        if not lens.camera.in_image(uv, 3).all():
            continue
        a = _sample(alpha, uv)
        if a.max() - a.min() > 1e-3:
            continue
        profile = _sample(gray, uv)
        edge = np.abs(tau) > q - 0.3 * (q - court.LINE_WIDTH_M / 2)
        profile = np.clip(profile - np.median(profile[edge]), 0.0, None)
        out.append(np.sum(profile * tau) / np.sum(profile))
    return np.array(out)


def _crossing_errors_px(lens, bg) -> np.ndarray:
    gray = cv2.cvtColor(bg.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    errors = []
    for lm in court.LANDMARKS:
        if not lm.on_floor:
            continue
        X, Y, _ = lm.xyz_m
        ox = _line_offsets_m(gray, bg.net_alpha, lens, X, Y, along_x=False)
        oy = _line_offsets_m(gray, bg.net_alpha, lens, X, Y, along_x=True)
        if len(ox) < 2 or len(oy) < 2:
            continue
        found = lens.project(np.array([[X + np.median(ox), Y + np.median(oy), 0.0]]))[0]
        errors.append(np.linalg.norm(found - lens.project(np.array([lm.xyz_m]))[0]))
    return np.array(errors)


@pytest.mark.parametrize(("layout", "model", "seed", "camera"),
                         [("wide", "tsai", 5, "left"), ("binocular", "brown", 6, "left"),
                          ("ends", "tsai", 7, "right")])
def test_rendered_line_crossings_fall_on_projected_landmarks(layout, model, seed, camera):
    rng = np.random.default_rng(seed)
    # 800x450: the rig frames the air above the court too, so at 640x360 the far crossings
    # are too close together to measure in enough places
    cam = make_rig(layout, (800, 450), rng)[camera]
    lens = render.Lens(cam, model, render.brown_for_camera(cam, rng))
    # a flat floor so that only the geometry of the lines is measured
    style = dataclasses.replace(render.make_style(rng), texture=np.zeros((8, 8)))
    bg = render.render_background(lens, style)
    err = _crossing_errors_px(lens, bg)
    assert len(err) >= 16
    # tent-filtered lines: centroids exact up to the 10x10 ray quadrature and 8-bit rounding
    assert err.max() < 0.2 and err.mean() < 0.06, err


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_camera_sees_the_net_tape(layout):
    """From either end (the "ends" rig's right camera looks back from beyond the far end)
    the net is drawn: where the middle of its tape projects, the picture is the tape's
    white (a pixel or two of rounding may land on the mesh below it)."""
    for name, cam in make_rig(layout, (640, 360), np.random.default_rng(3)).items():
        bg = render.render_background(render.Lens(cam, "tsai"), render.make_style(
            np.random.default_rng(3)), 1)
        x = np.linspace(-2.5, 2.5, 21)
        mid = court.net_top_height_m(x) - 0.5 * render.TAPE_VISIBLE_M
        u, v = np.round(cam.project(np.column_stack([x, 0 * x, mid]))).astype(int).T
        tape = (bg.net_alpha[v, u] == 1.0) & (bg.image[v, u].min(axis=1) > 200)
        assert tape.mean() >= 0.8, name


def test_what_is_beyond_the_net_depends_on_the_cameras_end():
    """Players and the shuttle beyond the net are drawn behind it (covered by the mesh):
    the far half for a camera behind the near end, the near half for one behind the far
    end."""
    from types import SimpleNamespace

    from hawkeye.simulate import _beyond_net

    rig = make_rig("ends")
    near_cam, far_cam = (SimpleNamespace(lens=SimpleNamespace(centre_m=rig[k].centre_m))
                         for k in ("left", "right"))
    assert _beyond_net(near_cam, 3.0) and not _beyond_net(near_cam, -3.0)
    assert _beyond_net(far_cam, -3.0) and not _beyond_net(far_cam, 3.0)
    assert not _beyond_net(near_cam, 0.0) and not _beyond_net(far_cam, 0.0)


def test_brown_lens_round_trip_and_tsai_fit():
    rng = np.random.default_rng(3)
    cam = make_rig("wide", (640, 360), rng)["left"]
    lens = render.Lens(cam, "brown", render.brown_for_camera(cam, rng))
    uv = np.column_stack([rng.uniform(0, 639, 50), rng.uniform(0, 359, 50)])
    back = lens.project(lens.centre_m + 7.0 * lens.rays(uv))
    assert np.abs(back - uv).max() < 1e-6
    fit, rms = render.best_tsai_fit(lens)
    assert fit.kappa1 > 0 and rms < 1.0  # barrel; the decentring terms Tsai cannot express


# --- flights ---------------------------------------------------------------------------------


def test_long_high_clear_descends_at_terminal_speed_and_clears_net():
    rng = np.random.default_rng(1)
    vt = 6.7
    hit = np.array([0.3, -5.8, 2.6])
    v0 = design_shot(hit, np.array([-0.5, 6.2]), "clear", vt, rng)
    assert v0 is not None
    ts, ps, vs, t_contact = flight.integrate_until_floor(hit, v0, vt)
    assert np.hypot(*(ps[-1, :2] - [-0.5, 6.2])) < 0.01  # lands where aimed
    speed = np.linalg.norm(vs[-1])
    assert 0.93 * vt < speed < 1.001 * vt  # falls from the apex at nearly Vt
    i = np.flatnonzero(ps[:, 1] >= 0)[0]
    assert ps[i, 2] > court.net_top_height_m(ps[i, 0]) + 0.05


# --- a small simulated workspace -----------------------------------------------------------

SMALL = SimConfig(rallies=2, seed=11, image_size=(320, 180), fps=60.0, near_line_fraction=0.5,
                  shots_per_rally=(3, 5))


@pytest.fixture(scope="module")
def small_ws(tmp_path_factory):
    ws = tmp_path_factory.mktemp("sim")
    result = simulate_workspace(ws, SMALL)
    return ws, result


def test_workspace_layout_and_landmarks(small_ws):
    ws, result = small_ws
    rig = Rig(ws / "calibration" / "sim")
    match = Match(ws / "matches" / "sim")
    assert result.rig_dir == rig.path and result.match_dir == match.path
    for name in ("left", "right"):
        assert match.video_path(name).stat().st_size > 10_000
        lm = rig.read_landmarks(name)
        df = pd.read_csv(rig.landmarks_path(name))
        assert list(df.columns) == ["name", "X", "Y", "Z", "u", "v"]
        assert len(lm.names) == 33  # all visible: net post tops and tape included
        for n, xyz in zip(lm.names, lm.xyz_m, strict=True):
            assert np.allclose(xyz, court.LANDMARKS_BY_NAME[n].xyz_m)
        cam = result.cameras[name]
        resid = lm.uv_px - cam.project(lm.xyz_m)
        assert 0.05 < np.sqrt(np.mean(resid**2)) < 0.6  # the clicking noise, 0.3 px sigma
    info = rig.read_rig_info()
    assert info["image_size"] == [320, 180]
    mi = match.read_info()
    assert mi.discipline == "singles" and mi.right_offset_frames == 0
    assert mi.rig_cameras_path == rig.cameras_path.resolve()
    truth = read_cameras(match.truth_path("cameras.json"))
    assert np.allclose(truth["left"].R, result.cameras["left"].R)
    cap = cv2.VideoCapture(str(match.video_path("left")))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == result.n_frames
    assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (
        320, 180)


def test_truth_tables_follow_the_contract_and_physics(small_ws):
    ws, result = small_ws
    truth = Match(ws / "matches" / "sim").truth_dir
    land = pd.read_csv(truth / "landings.csv")
    traj = pd.read_csv(truth / "trajectory.csv")
    shots = pd.read_csv(truth / "shots.csv")
    assert {"rally", "frame", "time_s", "x_m", "y_m", "call", "margin_m"} <= set(land.columns)
    assert {"frame", "time_s", "x", "y", "z", "rally", "shot"} <= set(traj.columns)
    assert list(land.rally) == [1, 2]
    assert np.allclose(land.frame, land.time_s * SMALL.fps)
    assert np.allclose(traj.time_s, traj.frame / SMALL.fps)
    assert traj.frame.is_monotonic_increasing and traj.frame.is_unique
    r = flight.SHUTTLE.cork_radius_m
    assert (traj.z >= r - 1e-9).all()  # cork bottom never below the floor before contact
    area = court.rally_area("singles")
    for _, row in land.iterrows():
        m = court.margin_m(row.x_m, row.y_m, area)
        assert row.margin_m == pytest.approx(m, abs=1e-6)
        assert row.call == ("IN" if m >= 0 else "OUT")
        if row.aimed_near_line:
            assert abs(m) <= 0.051  # aimed within +-5 cm of the edge, and landed there
    for _, sh in shots.iterrows():
        v0 = sh[["vx", "vy", "vz"]].to_numpy(float)
        assert np.linalg.norm(v0) == pytest.approx(sh.speed_mps)
        rows = traj[(traj.rally == sh.rally) & (traj.shot == sh.shot)]
        y, z, x = rows.y.to_numpy(), rows.z.to_numpy(), rows.x.to_numpy()
        cross = np.flatnonzero(np.diff(np.sign(y)) != 0)
        assert len(cross) == 1  # every shot crosses the net once ...
        i = cross[0]
        a = -y[i] / (y[i + 1] - y[i])
        z_net, x_net = z[i] + a * (z[i + 1] - z[i]), x[i] + a * (x[i + 1] - x[i])
        assert z_net > court.net_top_height_m(x_net) + 0.03  # ... above the tape
    last = shots.groupby("rally").tail(1)
    for (_, sh), (_, lr) in zip(last.iterrows(), land.iterrows(), strict=True):
        assert sh.end == "landed"
        hit = sh[["x", "y", "z"]].to_numpy(float)
        v0 = sh[["vx", "vy", "vz"]].to_numpy(float)
        ts, ps, vs, t_contact = flight.integrate_until_floor(hit, v0, sh.vt_mps)
        assert lr.time_s == pytest.approx(sh.hit_time_s + t_contact, abs=1e-5)
        assert np.allclose([lr.x_m, lr.y_m], ps[-1, :2], atol=1e-5)
    serves = shots[shots.is_serve == 1]
    assert len(serves) == 2 and set(serves.serve_call) <= {"IN", "OUT"}
    # the trajectory rows lie on the flights of their shots
    for _, sh in shots.iterrows():
        rows = traj[(traj.rally == sh.rally) & (traj.shot == sh.shot)]
        hit = sh[["x", "y", "z"]].to_numpy(float)
        v0 = sh[["vx", "vy", "vz"]].to_numpy(float)
        p, _ = flight.integrate(hit, v0, rows.time_s.to_numpy() - sh.hit_time_s, sh.vt_mps, 1e-3)
        assert np.abs(p - rows[["x", "y", "z"]].to_numpy()).max() < 1e-4


def test_deterministic_for_a_seed_and_refuses_existing_match(tmp_path, small_ws):
    ws, result = small_ws
    with pytest.raises(InputError, match="already holds a match"):
        simulate_workspace(ws, SMALL)
    tiny = SimConfig(rallies=1, seed=4, image_size=(160, 90), fps=24.0, shots_per_rally=(2, 3))
    a = simulate_workspace(tmp_path / "a", tiny)
    b = simulate_workspace(tmp_path / "b", tiny, processes=1)  # same output in one process
    for rel in ("matches/sim/truth/trajectory.csv", "calibration/sim/left.csv",
                "matches/sim/left.mp4", "matches/sim/right.mp4"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert a.n_frames == b.n_frames
    other = pd.read_csv(ws / "matches/sim/truth/trajectory.csv")
    assert len(other) != len(pd.read_csv(tmp_path / "a/matches/sim/truth/trajectory.csv"))
    simulate_workspace(tmp_path / "a", tiny, force=True)  # force overwrites


@pytest.mark.parametrize(
    "args",
    [["--width", "100", "--height", "50"], ["--width", "321", "--height", "180"],
     ["--fps", "10"], ["--fps", "5000"], ["--rallies", "0"], ["--rallies", "500"],
     ["--lens", "fisheye"]],
)
def test_cli_rejects_bad_settings_with_one_line(tmp_path, args):
    res = CliRunner().invoke(app, ["simulate", str(tmp_path / "ws"), *args])
    assert res.exit_code == 2
    assert len(res.output.strip().splitlines()) == 1 and "error" in res.output
    assert not (tmp_path / "ws" / "matches" / "sim").exists()


def test_cli_refuses_existing_match(small_ws):
    ws, _ = small_ws
    res = CliRunner().invoke(app, ["simulate", str(ws), "--width", "320", "--height", "180"])
    assert res.exit_code == 2 and "already holds a match" in res.output


# --- the shuttle in the picture --------------------------------------------------------------


def test_rendered_shuttle_is_a_bright_blob_of_the_expected_size():
    from hawkeye.simulate import CameraJob, _render_frame, plan_match

    cfg = SimConfig(rallies=1, seed=2, image_size=(640, 360), fps=120.0)
    rng = np.random.default_rng(2)
    cam = make_rig("wide", cfg.image_size, rng)["left"]
    lens = render.Lens(cam)
    style = render.make_style(rng)
    scene = plan_match(cfg, [render.make_player_look(rng) for _ in range(2)], rng)
    scene = dataclasses.replace(scene, players=())  # the shuttle alone
    bg = render.render_background(lens, style)
    job = CameraJob("left", lens, style, scene, cfg, 1, 0, Path("/dev/null"), rng)
    checked = 0
    times = [t for sh in scene.rallies[0].shots
             for t in np.linspace(sh.hit_time_s + 0.05, sh.end_time_s - 0.05, 4)]
    for t in times:
        pos, axis, _ = scene.shuttle_at(np.array([t]))
        uv = lens.project(pos)[0]
        if not cam.in_image(uv[None], 12).all() or pos[0, 1] > 0 or checked >= 6:
            continue
        frame = _render_frame(job, bg, float(t), 1.0)
        x, y = np.rint(uv).astype(int)
        diff = (frame.astype(float) - bg.image)[y - 10 : y + 11, x - 10 : x + 11].mean(axis=2)
        contrast = render.CORK_BGR.mean() - bg.image[y, x].mean()
        area_px = diff.clip(0).sum() / contrast  # cover-weighted area of the blob
        depth = lens.depth_m(pos)[0]
        scale = cam.f_px / depth
        g = flight.SHUTTLE
        side_area_m2 = np.pi * g.cork_radius_m**2 + 0.5 * (
            g.skirt_base_diameter_m + g.skirt_diameter_m) * g.skirt_length_m
        # seen at any angle the silhouette is between the end-on disc and the side view,
        # smeared over the exposure (area conserved by the blur)
        assert 0.25 * np.pi * (g.skirt_diameter_m / 2) ** 2 * scale**2 < area_px
        assert area_px < 1.6 * side_area_m2 * scale**2 + 2.0
        # the blob's brightest pixel lies within a few pixels of the cork's projection
        iy, ix = np.unravel_index(np.argmax(diff), diff.shape)
        assert np.hypot(ix - 10, iy - 10) < 4.0
        checked += 1
    assert checked >= 2


# --- sensor noise and redrawn boxes -----------------------------------------------------------


def test_sensor_noise_has_the_configured_sigma_and_changes_every_frame():
    from hawkeye.simulate import _noise_bank, _noise_picks

    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (90, 160, 3)).astype(np.uint8)
    sigma_dn = 2.0
    bank = _noise_bank(image, sigma_dn, rng)
    picks = _noise_picks(len(bank), 500, rng)
    assert len(bank) >= 4 and (np.diff(picks) != 0).all()
    assert set(picks.tolist()) == set(range(len(bank)))
    sigma = sigma_dn * np.sqrt((image + 10.0) / 138.0)
    inner = (image > 10) & (image < 245)  # away from saturation
    z = np.stack([(b.astype(float) - image) / sigma for b in bank])[:, inner]
    # rounding to whole DN adds 1/12 DN^2 of variance
    expected = np.sqrt(1.0 + 1.0 / (12.0 * sigma[inner] ** 2)).mean()
    n = z.size
    assert abs(z.mean()) < 5.0 / np.sqrt(n)
    assert abs(z.std() - expected) < 0.01
    # the copies are independent of each other
    assert abs(np.corrcoef(z[0], z[1])[0, 1]) < 5.0 / np.sqrt(z.shape[1])


def test_dirty_boxes_are_disjoint_and_cover_every_item():
    from hawkeye.simulate import _dirty_boxes

    rng = np.random.default_rng(3)
    w, h = 320, 180
    for _ in range(200):
        items = []
        for k in range(rng.integers(0, 6)):
            x0, y0 = rng.integers(-40, w), rng.integers(-40, h)
            box = (int(x0), int(y0), int(x0 + rng.integers(1, 80)), int(y0 + rng.integers(1, 80)))
            items.append((float(rng.uniform(1, 20)), bool(rng.random() < 0.5), box, k))
        boxes = _dirty_boxes(items, w, h)
        for i, (a, _, _) in enumerate(boxes):
            assert 0 <= a[0] < a[2] <= w and 0 <= a[1] < a[3] <= h
            for b, _, _ in boxes[i + 1 :]:
                assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]
        drawn = [it for _, far, near in boxes for it in far + near]
        visible = [it for it in items if it[2][2] > 0 and it[2][3] > 0 and it[2][0] < w
                   and it[2][1] < h]
        assert sorted(it[3] for it in drawn) == sorted(it[3] for it in visible)
        for b, far, near in boxes:
            assert all(it[1] for it in far) and not any(it[1] for it in near)
            for group in (far, near):
                assert [it[0] for it in group] == sorted((it[0] for it in group), reverse=True)
            for it in far + near:
                c = it[2]
                assert b[0] <= max(c[0], 0) and b[1] <= max(c[1], 0)
                assert min(c[2], w) <= b[2] and min(c[3], h) <= b[3]


def test_objects_are_as_noisy_as_the_floor_and_boxes_leave_no_seam():
    from hawkeye.simulate import CameraJob, _frame_items, _noise_bank, _render_frame, plan_match

    cfg = SimConfig(rallies=1, seed=6, image_size=(320, 180), fps=120.0)
    rng = np.random.default_rng(6)
    lens = render.Lens(make_rig("wide", cfg.image_size, rng)["left"])
    style = render.make_style(rng)
    scene = plan_match(cfg, [render.make_player_look(rng) for _ in range(2)], rng)
    bg = render.render_background(lens, style)
    job = CameraJob("left", lens, style, scene, cfg, 1, 0, Path("/dev/null"), rng)
    bank = _noise_bank(bg.image, cfg.noise_sigma_dn, rng)
    t = scene.rallies[0].shots[0].hit_time_s + 0.1
    items = _frame_items(job, np.array([t]))[0]
    g = 1.02
    clean = _render_frame(job, bg, t, g, items=items).astype(int)
    noisy = _render_frame(job, bg, t, g, bank[0], items=items).astype(int)
    lit_noise = cv2.convertScaleAbs(bank[0], alpha=g).astype(int) - cv2.convertScaleAbs(
        bg.image, alpha=g)
    inside = np.zeros(clean.shape[:2], bool)
    for it in items:
        x0, y0, x1, y1 = it[2]
        inside[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = True
    assert inside.sum() > 200  # the players are in the picture
    moved = (clean != cv2.convertScaleAbs(bg.image, alpha=g)).any(axis=2)  # object pixels
    # outside the objects the noise is exactly the lit background's, boxes included
    assert ((noisy - clean)[~moved] == lit_noise[~moved]).all()
    # on the objects it has the same spread (sigma follows the background's level there)
    obj = (noisy - clean)[moved & inside]
    assert obj.size > 100
    assert 0.7 < obj.std() / lit_noise[moved & inside].std() < 1.3


def test_video_bits_per_px_sets_the_encoders_rate(tmp_path):
    tiny = dict(rallies=1, seed=4, image_size=(160, 90), fps=24.0, shots_per_rally=(2, 3))
    sizes = {}
    for bpp in (None, 0.02):
        r = simulate_workspace(tmp_path / str(bpp), SimConfig(**tiny, video_bits_per_px=bpp))
        sizes[bpp] = (r.match_dir / "left.mp4").stat().st_size
        seconds = r.n_frames / tiny["fps"]
    rate_bps = 8 * sizes[0.02] / seconds
    target_bps = 0.02 * 160 * 90 * tiny["fps"]
    assert 0.5 * target_bps < rate_bps < 2.0 * target_bps  # MPEG-4 rate control, loosely
    assert sizes[0.02] < 0.7 * sizes[None]
    with pytest.raises(InputError, match="video_bits_per_px"):
        simulate_workspace(tmp_path / "bad", SimConfig(**tiny, video_bits_per_px=0.0))


def test_visibility_truth_says_when_players_hide_the_shuttle(small_ws):
    """truth/visible_<camera>.csv: a share in [0, 1] per frame, empty when no shuttle is
    drawn; where it says hidden, the video shows no white shuttle at its projection, and
    where it says seen, it does (the cork is white, the players are not)."""
    import cv2
    import pandas as pd

    from hawkeye.workspace import Match

    ws, result = small_ws
    match = Match(result.match_dir)
    traj = pd.read_csv(match.truth_path("trajectory.csv")).set_index("frame")
    cam = result.cameras["left"]
    share = pd.read_csv(match.truth_path("visible_left.csv"))["visible"].to_numpy(float)
    assert len(share) == result.n_frames
    drawn = share[np.isfinite(share)]
    assert len(drawn) > 0.5 * len(traj) and np.all((drawn >= 0) & (drawn <= 1))
    peak = {}
    cap = cv2.VideoCapture(str(match.video_path("left")))
    for i in range(result.n_frames):
        ok, frame = cap.read()
        if not ok:
            break
        if i in traj.index and np.isfinite(share[i]):
            u, v = np.rint(cam.project(traj.loc[i, ["x", "y", "z"]].to_numpy(float)[None])[0])
            grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            patch = grey[max(int(v) - 1, 0):int(v) + 2, max(int(u) - 1, 0):int(u) + 2]
            if patch.size:
                peak[i] = (share[i], int(patch.max()))
    cap.release()
    seen = [p for s, p in peak.values() if s >= 0.95]
    hidden = [p for s, p in peak.values() if s <= 0.05]
    assert len(seen) > 20 and len(hidden) >= 3  # this clip's players do hide it
    assert np.median(hidden) < np.median(seen) - 30
