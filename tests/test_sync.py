"""Stream offset from the shuttle's motion: a known offset is recovered from detections."""

import numpy as np
import pytest

from hawkeye.camera import CameraModel, look_at
from hawkeye.flight import integrate
from hawkeye.records import Detections
from hawkeye.sync import estimate_offset


def _cam(centre):
    R = look_at(centre, [0.0, 0.0, 1.0])
    return CameraModel((1280, 720), 900.0, 640.0, 360.0, R, -R @ np.asarray(centre, float),
                       kappa1=3e-8)


def _detections(cam, times, p0, v0, rng, noise_px, clutter):
    pos, _ = integrate(p0, v0, times)
    uv = cam.project(pos) + rng.normal(0, noise_px, (len(times), 2))
    frames = np.arange(len(times))
    static = rng.uniform([0, 0], [1280, 720], (clutter, 2))  # lines, lamps: never move
    uv_all = np.vstack([uv, np.repeat(static, len(times), axis=0)])
    fr_all = np.concatenate([frames, np.tile(frames, clutter)])
    n = len(fr_all)
    return Detections(fr_all, uv_all, np.ones(n), np.ones(n), np.zeros(n), np.ones(n))


@pytest.mark.parametrize("offset", [7.3, -12.0, 0.45])
def test_known_offset_is_recovered(offset):
    rng = np.random.default_rng(5)
    cams = {"left": _cam([-4.0, -11.0, 5.0]), "right": _cam([4.0, -11.0, 5.0])}
    fps = 120.0
    n = 240
    p0, v0 = np.array([-1.0, -5.0, 1.0]), np.array([1.0, 18.0, 9.0])
    left = _detections(cams["left"], np.arange(n) / fps, p0, v0, rng, 0.2, 3)
    # right frame j shows the instant (j - offset) / fps of the left stream
    t_right = (np.arange(n) - offset) / fps
    keep = t_right >= 0
    right = _detections(cams["right"], t_right[keep], p0, v0, rng, 0.2, 3)
    right = Detections(right.frame + np.argmax(keep), right.uv_px, right.area_px,
                       right.elongation, right.angle_rad, right.brightness)
    result = estimate_offset(left, right, cams)
    assert result.ok
    whole = int(np.round(offset))
    assert result.offset_frames == whole
    assert result.remainder_frames == pytest.approx(offset - whole, abs=0.1)


def test_too_little_motion_says_why():
    cams = {"left": _cam([-4.0, -11.0, 5.0]), "right": _cam([4.0, -11.0, 5.0])}
    empty = Detections.empty()
    result = estimate_offset(empty, empty, cams)
    assert not result.ok and "fewer than 10 frames" in result.reason


@pytest.fixture(scope="module")
def offset_clip(tmp_path_factory):
    """A short simulated rally whose right stream runs 3 frames behind the left one, with
    the rig's cameras.json taken from the truth (this tests sync, not calibration)."""
    from hawkeye.simulate import SimConfig, simulate_workspace
    from hawkeye.workspace import Match, Rig, read_cameras

    ws = tmp_path_factory.mktemp("sync")
    config = SimConfig(rallies=1, seed=3, image_size=(640, 360), right_offset_frames=3,
                       shots_per_rally=(2, 3))
    result = simulate_workspace(ws, config)
    match = Match(result.match_dir)
    Rig(result.rig_dir).write_cameras(read_cameras(match.truth_path("cameras.json")))
    return match


def test_sync_match_finds_the_simulated_offset(offset_clip):
    from hawkeye.sync import sync_match

    result = sync_match(offset_clip.path, max_frames=360)
    assert result.ok, result.reason
    assert result.offset_frames == 3
    assert abs(result.remainder_frames) <= 0.25


def test_sync_match_cli_writes_the_offset(offset_clip):
    from typer.testing import CliRunner

    from hawkeye.cli import app

    before = offset_clip.read_info()
    out = CliRunner().invoke(app, ["sync", str(offset_clip.path), "--max-frames", "360",
                                   "--write"])
    assert out.exit_code == 0, out.output
    assert "offset 3" in out.output
    after = offset_clip.read_info()
    assert after.right_offset_frames == 3
    assert after.rig_cameras_path == before.rig_cameras_path
    assert after.discipline == before.discipline


def test_sync_match_missing_folder_is_an_input_error(tmp_path):
    from hawkeye.errors import InputError
    from hawkeye.sync import sync_match

    with pytest.raises(InputError):
        sync_match(tmp_path / "nowhere")
