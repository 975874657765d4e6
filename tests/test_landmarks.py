"""Tests of the court-line landmark finder (hawkeye.landmarks)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from hawkeye import court
from hawkeye.cli import app
from hawkeye.errors import InputError
from hawkeye.landmarks import (
    LandmarkConfig,
    camera_from_clicks,
    find_landmarks,
    landmarks_from_video,
    read_clicks,
)
from hawkeye.simulate import make_rig
from hawkeye.workspace import read_landmarks

NYCU = Path(__file__).resolve().parents[2] / "shared" / "data" / "nycu-cv2024-badminton-2cam"
CORNERS = ["far_left_doubles_corner", "far_right_doubles_corner",
           "near_left_doubles_corner", "near_right_doubles_corner"]
CLICK_NOISE_PX = 3.0  # a rough click
PIXEL_NOISE = 4.0  # grey levels


def _render(cam, rng, floor_bgr, line_bgr, supersample=2, net=False):
    """A background frame of the court seen by ``cam``: anti-aliased lines by supersampling,
    a few player-like blobs on the floor, another court's line, sensor noise, JPEG; with
    ``net``, the net's white tape (its visible half, sagging between the posts) in front."""
    w, h = cam.image_size
    s = supersample
    g = (np.arange(s) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    cover = np.zeros((h, w))
    for du in g:
        for dv in g:
            uv = np.column_stack([(uu + du).ravel(), (vv + dv).ravel()])
            d = cam.rays(uv)
            c = cam.centre_m
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -c[2] / d[:, 2]
            xy = c[:2] + t[:, None] * d[:, :2]
            on = court.is_on_line(xy[:, 0], xy[:, 1]) & (t > 0)
            # another court's side line 1.5 m beyond ours: a distractor
            on |= (np.abs(xy[:, 0] - 4.6) < 0.02) & (np.abs(xy[:, 1]) < 6.7) & (t > 0)
            if net:
                with np.errstate(divide="ignore", invalid="ignore"):
                    tn = -c[1] / d[:, 1]
                p = c + tn[:, None] * d
                top = court.net_top_height_m(p[:, 0])
                on |= ((tn > 0) & (np.abs(p[:, 0]) <= court.NET_POST_X_M) & (p[:, 2] <= top)
                       & (p[:, 2] >= top - court.NET_TAPE_WIDTH_M / 2))
            cover += on.reshape(h, w)
    cover /= s * s
    img = (1 - cover[..., None]) * np.array(floor_bgr) + cover[..., None] * np.array(line_bgr)
    # a floor-light gradient and two players standing on lines
    img *= (0.85 + 0.3 * uu / w)[..., None]
    for _ in range(2):
        x, y = rng.uniform([-2.5, -6.0], [2.5, 6.0])
        uv = cam.project(np.array([[x, y, 0.0], [x, y, 1.8]]))
        p0, p1 = uv[0], uv[1]
        width = max(3, int(0.25 * np.linalg.norm(p1 - p0)))
        cv2.line(img, tuple(int(a) for a in p0), tuple(int(a) for a in p1),
                 (40, 50, 60), width)
    img += rng.normal(0, PIXEL_NOISE, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def _clicks(cam, rng, names=CORNERS):
    _, xyz = court.landmark_array(names)
    uv = cam.project(xyz) + rng.normal(0, CLICK_NOISE_PX, (len(names), 2))
    return {n: (float(u), float(v)) for n, (u, v) in zip(names, uv, strict=True)}


SCENES = [("wide", 0, (60, 120, 40), (235, 235, 235)),  # green floor, white lines
          ("binocular", 1, (140, 80, 40), (60, 210, 230)),  # blue floor, yellow lines
          ("wide", 2, (50, 70, 150), (230, 230, 230))]  # red-brown floor, white lines


@pytest.mark.parametrize("layout,seed", [("wide", 2), ("binocular", 1)])
def test_the_net_tape_gives_landmarks_off_the_floor(layout, seed):
    """With the net in view its tape joins the fit: points on its top are placed (and are
    right), and the camera is right in depth as well as on the floor."""
    rng = np.random.default_rng(seed)
    cam = make_rig(layout, (800, 450), rng)["left"]
    img = _render(cam, rng, (60, 120, 40), (235, 235, 235), net=True)
    res = find_landmarks(img, LandmarkConfig(), clicks=_clicks(cam, rng))
    assert res.ok, res.reason
    names = list(res.landmarks.names)
    tape = [i for i, n in enumerate(names) if n.startswith("net_tape_x")]
    assert len(tape) >= 2
    _, xyz = court.landmark_array(names)
    err = np.linalg.norm(res.landmarks.uv_px - cam.project(xyz), axis=1)
    assert err[tape].max() < 0.3 and err.max() < 0.3
    without = find_landmarks(img, LandmarkConfig(use_net_tape=False), clicks=_clicks(cam, rng))
    above = np.array([[0.0, 0.0, 1.5], [2.0, 3.0, 2.5], [-2.0, -3.0, 2.5]])
    off = [np.linalg.norm(r.camera.project(above) - cam.project(above), axis=1).max()
           for r in (res, without)]  # how far off the cameras put points above the court
    assert off[0] < 0.5 and off[0] <= off[1] + 0.05, off


@pytest.mark.parametrize("layout,seed,floor,line", SCENES)
def test_click_seeded_landmarks_match_truth(layout, seed, floor, line):
    rng = np.random.default_rng(seed)
    cam = make_rig(layout, (800, 450), rng)["left"]
    img = _render(cam, rng, floor, line)
    res = find_landmarks(img, LandmarkConfig(), clicks=_clicks(cam, rng))
    assert res.ok, res.reason
    _, xyz = court.landmark_array(list(res.landmarks.names))
    err = np.linalg.norm(res.landmarks.uv_px - cam.project(xyz), axis=1)
    # measured over 5 seeds, both layouts, at 640x360 before the rig framed the air above
    # the court too (now 800x450 for as many): 17-22 landmarks (the far end's lines are 2-3 px
    # apart, too close to verify), RMS 0.013-0.05 px, max <= 0.11 px; line RMS 0.06-0.08 px
    # (lines 1-3 px wide, 4 grey levels of noise, JPEG)
    assert len(res.landmarks.names) >= 15
    assert not any(n.startswith("net_tape_x") for n in res.landmarks.names)  # no net here
    assert np.sqrt(np.mean(err**2)) < 0.15 and err.max() < 0.3
    assert res.rms_px < 0.2
    # each landmark's stated sigma (per axis) covers its actual error: measured 0.4-1.0x of
    # the sigma (0.05 px) on these scenes, and far below a click's
    axis_rms = np.sqrt(np.mean((res.landmarks.uv_px - cam.project(xyz)) ** 2))
    assert (res.landmarks.sigma_px > 0).all() and res.landmarks.sigma_px.max() < 0.1
    assert axis_rms < 1.5 * np.median(res.landmarks.sigma_px)
    assert res.overlay_bgr.shape == img.shape


@pytest.mark.parametrize("layout,seed,name", [("wide", 2, "left"), ("binocular", 4, "right")])
def test_automatic_landmarks_match_truth(layout, seed, name):
    rng = np.random.default_rng(seed)
    cam = make_rig(layout, (800, 450), rng)[name]
    img = _render(cam, rng, (60, 120, 40), (235, 235, 235))
    res = find_landmarks(img, LandmarkConfig())  # no clicks, no rough camera
    assert res.ok, res.reason
    _, xyz = court.landmark_array(list(res.landmarks.names))
    err = np.linalg.norm(res.landmarks.uv_px - cam.project(xyz), axis=1)
    # measured over 10 cameras (5 seeds x left/right, both layouts): every one found,
    # 17-21 landmarks, RMS 0.017-0.067 px, max <= 0.114 px; names right (camera at y < 0)
    assert len(res.landmarks.names) >= 15
    assert not any(n.startswith("net_tape_x") for n in res.landmarks.names)  # no net here
    assert np.sqrt(np.mean(err**2)) < 0.15 and err.max() < 0.3


@pytest.mark.parametrize("layout,seed", [("wide", 0), ("binocular", 3)])
def test_automatic_on_the_simulators_hall(layout, seed):
    """The simulator's own renderer: a Brown-Conrady lens (not Tsai's model, tangential
    terms too), textured floor boards, walls, net and posts."""
    from hawkeye import render

    rng = np.random.default_rng(seed)
    cam = make_rig(layout, (640, 360), rng)["left"]
    lens = render.Lens(cam, "brown", render.brown_for_camera(cam, rng))
    img = render.render_background(lens, render.make_style(rng), 2).image
    res = find_landmarks(img, LandmarkConfig())
    assert res.ok, res.reason
    _, xyz = court.landmark_array(list(res.landmarks.names))
    err = np.linalg.norm(res.landmarks.uv_px - lens.project(xyz), axis=1)
    # measured over 5 halls (seeds 0-4, both layouts, Brown and Tsai lenses): all found
    # automatically, 16-21 landmarks, RMS 0.011-0.025 px, max <= 0.045 px
    assert len(res.landmarks.names) >= 14
    assert np.sqrt(np.mean(err**2)) < 0.1 and err.max() < 0.2


def test_clicks_give_a_rough_camera():
    rng = np.random.default_rng(5)
    cam = make_rig("wide", (640, 360), rng)["right"]
    rough = camera_from_clicks(_clicks(cam, rng), cam.image_size)
    _, xyz = court.landmark_array()
    err = np.linalg.norm(rough.project(xyz) - cam.project(xyz), axis=1)
    assert np.median(err) < 15.0  # distortion ignored, 3 px clicks: tens of px at worst
    with pytest.raises(ValueError):
        camera_from_clicks({n: (1.0, 2.0) for n in CORNERS[:3]}, cam.image_size)


def test_no_court_fails_with_a_reason():
    rng = np.random.default_rng(0)
    cam = make_rig("wide", (640, 360), rng)["left"]
    blank = np.full((360, 640, 3), 90, np.uint8)
    res = find_landmarks(blank, clicks=_clicks(cam, rng))
    assert not res.ok and res.reason
    res = find_landmarks(blank)  # the automatic start finds no lines
    assert not res.ok and "automatic" in res.reason


def test_cli_writes_csv_and_overlay(tmp_path):
    rng = np.random.default_rng(3)
    cam = make_rig("binocular", (480, 270), rng)["right"]
    img_path = tmp_path / "frame.png"
    cv2.imwrite(str(img_path), _render(cam, rng, (40, 110, 60), (230, 230, 230)))
    clicks_path = tmp_path / "clicks.csv"
    rows = "\n".join(f"{n},{u},{v}" for n, (u, v) in _clicks(cam, rng).items())
    clicks_path.write_text("name,u,v\n" + rows + "\n")
    out = tmp_path / "calibration" / "rig" / "left.csv"
    overlay = tmp_path / "overlay.png"
    runner = CliRunner()
    r = runner.invoke(app, ["landmarks", str(img_path), "--out", str(out),
                            "--clicks", str(clicks_path), "--overlay", str(overlay)])
    assert r.exit_code == 0, r.output
    lm = read_landmarks(out)
    assert len(lm.names) >= 12 and set(lm.names) <= set(court.LANDMARKS_BY_NAME)
    assert cv2.imread(str(overlay)).shape == (270, 480, 3)
    # bad input: one line, exit code 2, nothing written
    bad = tmp_path / "bad.csv"
    bad.write_text("name,u,v\nnot_a_landmark,1,2\n")
    out2 = tmp_path / "x.csv"
    r = runner.invoke(app, ["landmarks", str(img_path), "--out", str(out2), "--clicks", str(bad)])
    assert r.exit_code == 2 and "not_a_landmark" in r.output and not out2.exists()
    # no clicks: the automatic start
    out3 = tmp_path / "auto.csv"
    r = runner.invoke(app, ["landmarks", str(img_path), "--out", str(out3)])
    assert r.exit_code == 0, r.output
    assert len(read_landmarks(out3).names) >= 12
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((270, 480, 3), 80, np.uint8))
    r = runner.invoke(app, ["landmarks", str(blank), "--out", str(out2),
                            "--clicks", str(clicks_path)])
    assert r.exit_code == 2 and not out2.exists()


def test_cli_merge_keeps_the_clicked_net_posts(tmp_path):
    """--merge: the clicks start the finder, their net posts and tape stay (as clicks)."""
    from hawkeye.workspace import Landmarks, write_landmarks

    rng = np.random.default_rng(5)
    cam = make_rig("wide", (640, 360), rng)["left"]
    img_path = tmp_path / "frame.png"
    cv2.imwrite(str(img_path), _render(cam, rng, (60, 120, 40), (235, 235, 235)))
    names, xyz = court.landmark_array()
    uv = cam.project(xyz) + rng.normal(0, 0.3, (len(names), 2))
    seen = cam.in_image(uv)
    clicked = Landmarks(tuple(np.array(names)[seen]), xyz[seen], uv[seen])
    out = tmp_path / "left.csv"
    write_landmarks(out, clicked)
    r = CliRunner().invoke(app, ["landmarks", str(img_path), "--out", str(out),
                                 "--merge", str(out)])
    assert r.exit_code == 0, r.output
    lm = read_landmarks(out)
    raised = [n for n in clicked.names if not court.LANDMARKS_BY_NAME[n].on_floor]
    assert raised and set(raised) <= set(lm.names)
    is_raised = np.isin(lm.names, raised)
    assert np.isnan(lm.sigma_px[is_raised]).all()
    found = np.isfinite(lm.sigma_px)
    assert found.sum() >= 12 and not (found & is_raised).any()
    err = np.linalg.norm(lm.uv_px[found] - cam.project(lm.xyz_m[found]), axis=1)
    assert np.median(err) < 0.1  # the court lines place them, not the 0.3 px clicks


def test_bad_sources(tmp_path):
    with pytest.raises(InputError, match="not found"):
        landmarks_from_video(tmp_path / "none.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(InputError):
        landmarks_from_video(junk)
    short = tmp_path / "c.csv"
    short.write_text("name,u,v\nfar_left_doubles_corner,1,2\n")
    with pytest.raises(InputError, match="at least 4"):
        read_clicks(short)


# --- real footage: NYCU two ceiling cameras, wide-angle lens, yellow lines on blue ----------

# Court-line intersections measured by hand on crops of the 20-frame median of rally
# 2024-12-19_11-46-04 (12x zoom, strip centre-lines extended to their crossing), +-1-2 px.
HAND_PX = {
    1: {"near_right_doubles_corner": (107.6, 1015.4),
        "near_left_doubles_corner": (550.5, 260.0),
        "near_centre_long_service": (441.0, 596.0),
        "near_centre_short_service": (821.3, 877.0),
        "near_right_doubles_short_service": (765.0, 1241.0)},
    2: {"far_left_doubles_corner": (1514.5, 73.0),
        "far_centre_long_service": (1655.5, 402.0),
        "far_right_doubles_short_service": (1371.1, 1073.5),
        "near_left_doubles_short_service": (1051.3, 656.0),
        "near_right_doubles_corner": (972.0, 1159.7)},
}


@pytest.mark.slow
@pytest.mark.parametrize("cam_id", [1, 2])
def test_nycu_landmarks_match_hand_measurements(cam_id):
    rally = NYCU / "2024-12-19_11-46-04"
    if not rally.is_dir():
        pytest.skip("shared NYCU data not present")
    from hawkeye.interop import read_nycu_cfg

    rough = read_nycu_cfg(rally / f"CameraReader_{cam_id}.cfg").camera  # ~15 px off
    res = landmarks_from_video(rally / f"CameraReader_{cam_id}.mp4",
                               LandmarkConfig(median_frames=8), initial_camera=rough)
    assert res.ok, res.reason
    assert res.rms_px < 0.8 and res.n_line_points > 1000 and res.line_coverage > 0.8
    assert len(res.landmarks.names) >= 20
    found = dict(zip(res.landmarks.names, res.landmarks.uv_px, strict=True))
    for name, uv in HAND_PX[cam_id].items():
        assert name in found
        assert np.linalg.norm(found[name] - np.array(uv)) < 3.0, name
