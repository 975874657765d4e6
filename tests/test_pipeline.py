"""End to end: simulate a short match, calibrate its rig, process it through the CLI."""

import json
import math
import re
import shutil

import pandas as pd
import pytest
from typer.testing import CliRunner

from hawkeye.cli import app
from hawkeye.live import LIVE_CALL_COLUMNS
from hawkeye.simulate import SimConfig, simulate_workspace

runner = CliRunner()
TRAJECTORY = ["frame", "time_s", "x", "y", "z", "measured",
              "u_left", "v_left", "u_right", "v_right", "rally", "shot"]
LANDINGS = ["rally", "frame", "time_s", "x_m", "y_m", "call", "margin_m", "sigma_m", "confidence"]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    config = SimConfig(rallies=1, seed=21, image_size=(480, 270), fps=120.0,
                       shots_per_rally=(2, 3))
    simulate_workspace(ws, config)
    result = runner.invoke(app, ["calibrate", str(ws / "calibration" / "sim")])
    assert result.exit_code == 0, result.output
    return ws


@pytest.fixture(scope="module")
def processed(workspace):
    result = runner.invoke(app, ["process", str(workspace / "matches" / "sim"), "--no-replay"])
    assert result.exit_code == 0, result.output
    return workspace / "reports" / "sim", result.output


def test_reports_follow_the_contract(processed):
    report, output = processed
    traj = pd.read_csv(report / "trajectory.csv")
    assert list(traj.columns) == TRAJECTORY
    assert len(traj) > 0 and set(traj["measured"].unique()) <= {0, 1}
    landings = pd.read_csv(report / "landings.csv")
    assert list(landings.columns[: len(LANDINGS)]) == LANDINGS
    assert len(landings) >= 1
    assert (report / "shots.csv").exists() and (report / "report.html").exists()
    assert "report:" in output
    # every call the stream made, provisional and final; the final ones are landings.csv's
    live = pd.read_csv(report / "live_calls.csv")
    assert list(live.columns) == LIVE_CALL_COLUMNS
    final = live[live.final].sort_values("rally").reset_index(drop=True)
    assert final.rally.tolist() == landings.rally.tolist()
    assert final.call.fillna("").tolist() == landings.call.fillna("").tolist()
    assert (live.called_at_frame >= live.frame.fillna(-1)).all()
    assert "called live, first / final (s)" in (report / "report.html").read_text()


def test_tracked_points_are_near_the_truth(processed, workspace):
    report, _ = processed
    traj = pd.read_csv(report / "trajectory.csv")
    truth = pd.read_csv(workspace / "matches" / "sim" / "truth" / "trajectory.csv")
    both = traj[traj["measured"] == 1].merge(truth, on="frame", suffixes=("", "_t"))
    assert len(both) > 50
    err = ((both[["x", "y", "z"]].to_numpy() - both[["x_t", "y_t", "z_t"]].to_numpy()) ** 2)
    err = err.sum(axis=1) ** 0.5
    # 480x270: a pixel is ~3-4 cm at mid-court; the median tracked point is within 10 cm
    assert float(pd.Series(err).median()) < 0.10


def test_missing_video_is_one_line_and_writes_nothing(workspace, tmp_path):
    match = tmp_path / "ws" / "matches" / "m"
    shutil.copytree(workspace / "matches" / "sim", match)
    shutil.copytree(workspace / "calibration", tmp_path / "ws" / "calibration")
    (match / "right.mp4").unlink()
    result = runner.invoke(app, ["process", str(match)])
    assert result.exit_code == 2
    assert "right.mp4" in result.output and len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "ws" / "reports").exists()


def test_calibration_for_another_image_size_is_refused(workspace, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(workspace / "matches", ws / "matches")
    shutil.copytree(workspace / "calibration", ws / "calibration")
    cams_path = ws / "calibration" / "sim" / "cameras.json"
    data = json.loads(cams_path.read_text())
    data["cameras"]["left"]["image_size"] = [1280, 720]
    cams_path.write_text(json.dumps(data))
    result = runner.invoke(app, ["process", str(ws / "matches" / "sim")])
    assert result.exit_code == 2 and "1280x720" in result.output
    assert not (ws / "reports").exists()


def test_a_report_folder_that_cannot_be_written_is_refused_before_the_work(workspace,
                                                                            tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the report's parent folder would be")
    out = blocker / "report"
    result = runner.invoke(app, ["process", str(workspace / "matches" / "sim"), "--out",
                                 str(out)])
    assert result.exit_code == 2 and "cannot write here" in result.output
    assert str(out) in result.output and len(result.output.strip().splitlines()) == 1
    assert "frames" not in result.output  # refused before any frame was processed


def test_start_frame_keeps_video_frame_numbers(processed, workspace, tmp_path):
    """--start-frame/--max-frames: only that span is tracked, numbered from the video's start,
    and its points are as near the truth at those frame numbers as the whole run's."""
    truth = pd.read_csv(workspace / "matches" / "sim" / "truth" / "trajectory.csv")
    start, span = int(truth.frame.min()) + 60, 240
    out = tmp_path / "span"
    result = runner.invoke(app, ["process", str(workspace / "matches" / "sim"), "--no-replay",
                                 "--out", str(out), "--start-frame", str(start),
                                 "--max-frames", str(span)])
    assert result.exit_code == 0, result.output
    assert f"frames: {span} processed" in result.output
    traj = pd.read_csv(out / "trajectory.csv")
    assert len(traj) > 0
    assert traj.frame.min() >= start and traj.frame.max() < start + span
    both = traj[traj["measured"] == 1].merge(truth, on="frame", suffixes=("", "_t"))
    assert len(both) > 0.3 * span
    err = ((both[["x", "y", "z"]].to_numpy() - both[["x_t", "y_t", "z_t"]].to_numpy()) ** 2)
    assert float(pd.Series(err.sum(axis=1) ** 0.5).median()) < 0.10  # as the whole run


def test_landmarks_from_the_match_videos(workspace, tmp_path):
    """The court lines in the videos place the floor landmarks (and points on the net tape,
    when it is found); the clicked posts stay."""
    import numpy as np

    from hawkeye import court
    from hawkeye.landmarks import landmarks_from_match
    from hawkeye.workspace import Rig, read_cameras

    rig = Rig(tmp_path / "rig")
    shutil.copytree(workspace / "calibration" / "sim", rig.path)
    truth = read_cameras(workspace / "matches" / "sim" / "truth" / "cameras.json")
    clicked = {c: rig.read_landmarks(c) for c in ("left", "right")}
    landmarks_from_match(rig.path, workspace / "matches" / "sim")
    first = {c: rig.read_landmarks(c) for c in ("left", "right")}
    for cam in ("left", "right"):
        lm = first[cam]
        assert rig.clicks_path(cam).exists()
        tape = np.isin(lm.names, [t.name for t in court.TAPE_LANDMARKS])
        clicked_raised = (lm.xyz_m[:, 2] > 0) & ~tape
        assert clicked_raised.any() and np.isnan(lm.sigma_px[clicked_raised]).all()
        assert np.isfinite(lm.sigma_px[tape]).all()
        found = np.isfinite(lm.sigma_px)
        err = np.linalg.norm(lm.uv_px[found] - truth[cam].project(lm.xyz_m[found]), axis=1)
        c = clicked[cam]
        err_c = np.linalg.norm(c.uv_px - truth[cam].project(c.xyz_m), axis=1)
        # clicks are simulated with 0.3 px noise; the line-placed ones are several times better
        assert found.sum() >= 10 and np.median(err) < 0.3 * np.median(err_c)
    landmarks_from_match(rig.path, workspace / "matches" / "sim")  # starts from the clicks
    again = rig.read_landmarks("left")
    assert again.names == first["left"].names
    np.testing.assert_allclose(again.uv_px, first["left"].uv_px, atol=1e-6)
    result = runner.invoke(app, ["calibrate", str(rig.path)])
    assert result.exit_code == 0, result.output


def test_worker_processes_and_threads_give_the_same_report(processed, workspace, tmp_path):
    """Each camera's detection runs in its own worker; processes (the default, as the CLI
    ran above) and threads see the same frames in the same order: the same trajectory.
    (Through ``hawkeye.process_match``, the function a notebook calls.)"""
    import hawkeye

    report, _ = processed
    config = hawkeye.PipelineConfig(write_report=False, replay_video=False, workers="threads")
    result = hawkeye.process_match(workspace / "matches" / "sim", out=tmp_path / "threads",
                                   config=config)
    by_cli = pd.read_csv(report / "trajectory.csv")
    by_threads = pd.read_csv(tmp_path / "threads" / "trajectory.csv")
    pd.testing.assert_frame_equal(by_cli, by_threads)
    assert result.stage_seconds["decode"] > 0 and result.stage_seconds["detect"] > 0
    assert "detect: opening and components" in result.stage_seconds
    # the steady part: every pair after the workers' first batch, inside the run's time
    from hawkeye.workers import BATCH_FRAMES

    assert result.stream_pairs == result.frames_processed - BATCH_FRAMES
    assert 0 < result.stream_start_s
    assert 0 < result.stream_seconds < result.seconds - result.stream_start_s


def _copy_with_right_video(workspace, tmp_path):
    """A copy of the module's workspace (its matches and calibration) and its right video."""
    ws = tmp_path / "ws"
    shutil.copytree(workspace / "matches", ws / "matches")
    shutil.copytree(workspace / "calibration", ws / "calibration")
    return ws, ws / "matches" / "sim" / "right.mp4"


def test_truncated_video_is_processed_as_far_as_it_reads(workspace, tmp_path):
    """A stream that breaks off (here an AVI cut at 40 %) is processed up to there; the
    summary says where reading stopped, and the report is written."""
    import cv2

    ws, right = _copy_with_right_video(workspace, tmp_path)
    cap = cv2.VideoCapture(str(right))
    fps, n = cap.get(cv2.CAP_PROP_FPS), int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    avi = tmp_path / "right.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), fps, (480, 270))
    ok, frame = cap.read()
    while ok:
        writer.write(frame)
        ok, frame = cap.read()
    writer.release()
    data = avi.read_bytes()
    right.write_bytes(data[: int(0.4 * len(data))])  # FFmpeg reads the AVI by its content
    result = runner.invoke(app, ["process", str(ws / "matches" / "sim"), "--no-replay"])
    assert result.exit_code == 0, result.output
    assert "could not be read past frame" in result.output
    stopped = int(result.output.split("could not be read past frame")[1].split()[0])
    assert 0.3 * n < stopped < 0.5 * n
    traj = pd.read_csv(ws / "reports" / "sim" / "trajectory.csv")
    assert traj.frame.max() < stopped


def test_a_stream_that_runs_on_past_the_other_is_named_in_the_summary(workspace, tmp_path):
    """A complete right video half as long as the left (not truncated: its container says
    so): the pairs are processed to its end and the summary says how many left frames had
    no partner."""
    import cv2

    ws, right = _copy_with_right_video(workspace, tmp_path)
    cap = cv2.VideoCapture(str(right))
    fps, n = cap.get(cv2.CAP_PROP_FPS), int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    frames = [cap.read()[1] for _ in range(n // 2)]
    cap.release()
    writer = cv2.VideoWriter(str(right), cv2.VideoWriter_fourcc(*"mp4v"), fps, (480, 270))
    for frame in frames:
        writer.write(frame)
    writer.release()
    result = runner.invoke(app, ["process", str(ws / "matches" / "sim"), "--no-replay"])
    assert result.exit_code == 0, result.output
    assert f"note: left.mp4 runs {n - n // 2} frames past the end" in result.output
    assert f"frames: {n // 2} processed" in result.output


def test_two_cameras_of_different_sizes_make_one_rig(processed, workspace, tmp_path):
    """The right camera films 640x360 beside the left's 480x270 (the same lens and pose: its
    video upscaled, its intrinsics scaled about the pixel centres). Each camera is checked
    against its own stream and the landings are those of the same-size rig."""
    import cv2

    ws, right = _copy_with_right_video(workspace, tmp_path)
    size, s = (640, 360), 640 / 480
    cap = cv2.VideoCapture(str(right))
    fps, n = cap.get(cv2.CAP_PROP_FPS), int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    frames = [cv2.resize(cap.read()[1], size, interpolation=cv2.INTER_LINEAR)
              for _ in range(n)]
    cap.release()
    writer = cv2.VideoWriter(str(right), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for frame in frames:
        writer.write(frame)
    writer.release()
    cams_path = ws / "calibration" / "sim" / "cameras.json"
    data = json.loads(cams_path.read_text())
    data.pop("uncertainty", None)  # its re-calibrations are of the old right camera
    cam = data["cameras"]["right"]
    cam.update(image_size=list(size), f_px=cam["f_px"] * s, cx=(cam["cx"] + 0.5) * s - 0.5,
               cy=(cam["cy"] + 0.5) * s - 0.5, kappa1=cam["kappa1"] / s**2,
               kappa2=cam.get("kappa2", 0.0) / s**4)
    cams_path.write_text(json.dumps(data))
    result = runner.invoke(app, ["process", str(ws / "matches" / "sim"), "--no-replay"])
    assert result.exit_code == 0, result.output
    mixed = pd.read_csv(ws / "reports" / "sim" / "landings.csv")
    same = pd.read_csv(processed[0] / "landings.csv")
    landed = same[same.status == "landed"]
    assert len(landed) >= 1
    for row in landed.itertuples():
        near = mixed[(mixed.status == "landed") & (abs(mixed.time_s - row.time_s) < 0.1)]
        assert len(near) == 1 and near.call.iloc[0] == row.call
        # 480x270: a pixel is 3-4 cm at mid-court; the same landing within a few of them
        assert math.hypot(near.x_m.iloc[0] - row.x_m, near.y_m.iloc[0] - row.y_m) < 0.10


def test_a_camera_knocked_mid_match_is_found_and_its_detections_shifted_back(
        processed, workspace, tmp_path):
    """At 3.5 s (the landing is at 6.8 s) the right camera's picture moves by (3, -2) px for
    good: a knock on its stand. The camera watch finds the 3.6 px, the summary says so, and
    the landing is where the steady rig puts it, within a pixel's worth (3-4 cm at
    480x270); without the shift taken back it is further off than that."""
    import cv2
    import numpy as np

    import hawkeye
    from hawkeye.detection import DetectorConfig

    ws, right = _copy_with_right_video(workspace, tmp_path)
    cap = cv2.VideoCapture(str(right))
    fps, n = cap.get(cv2.CAP_PROP_FPS), int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    frames = [cap.read()[1] for _ in range(n)]
    cap.release()
    knock = np.float32([[1, 0, 3.0], [0, 1, -2.0]])
    writer = cv2.VideoWriter(str(right), cv2.VideoWriter_fourcc(*"mp4v"), fps, (480, 270))
    for i, frame in enumerate(frames):
        writer.write(cv2.warpAffine(frame, knock, (480, 270), borderMode=cv2.BORDER_REPLICATE)
                     if i >= int(3.5 * fps) else frame)
    writer.release()
    result = runner.invoke(app, ["process", str(ws / "matches" / "sim"), "--no-replay"])
    assert result.exit_code == 0, result.output
    found = re.search(r"warning: the right camera moved ([0-9.]+) px by ([0-9.]+) s",
                      result.output)
    assert found is not None, result.output
    assert float(found.group(1)) == pytest.approx(np.hypot(3.0, 2.0), abs=0.3)
    assert 3.5 < float(found.group(2)) < 6.0  # two checks 0.5 s apart once it settles
    assert "left camera moved" not in result.output

    def landing(folder):
        rows = pd.read_csv(folder / "landings.csv")
        row = rows[rows.status == "landed"].iloc[0]
        return np.array([row.x_m, row.y_m])

    steady = landing(processed[0])
    assert np.linalg.norm(landing(ws / "reports" / "sim") - steady) < 0.03
    blind = hawkeye.PipelineConfig(replay_video=False, write_report=False,
                                   detection=DetectorConfig(downscale=0, watch_compensate_px=1e9))
    hawkeye.process_match(ws / "matches" / "sim", out=tmp_path / "blind", config=blind)
    assert np.linalg.norm(landing(tmp_path / "blind") - steady) > 0.03


def test_blas_is_single_threaded_while_a_match_is_processed(workspace, tmp_path, monkeypatch):
    """The workers have the cores: OpenBLAS's threads cost on the calls' small problems
    (50 ms for a 0.3 ms least-squares solve with the other core busy), and the limit is
    lifted again afterwards."""
    from threadpoolctl import threadpool_info

    import hawkeye
    from hawkeye import line_calls

    def blas_threads() -> list[int]:
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    seen = []
    judge = line_calls.MatchJudge.add

    def judging(*args, **kwargs):
        seen.append(blas_threads())
        return judge(*args, **kwargs)

    before = blas_threads()
    monkeypatch.setattr(line_calls.MatchJudge, "add", judging)
    config = hawkeye.PipelineConfig(replay_video=False, write_report=False, max_frames=60)
    hawkeye.process_match(workspace / "matches" / "sim", out=tmp_path / "r", config=config)
    assert seen and all(n == 1 for n in seen[0])
    assert blas_threads() == before


def test_each_landing_is_called_live_within_a_second_and_as_finally_called(workspace,
                                                                             tmp_path):
    """The stream calls a landing when the tracker first sees the shuttle at rest (or lost
    at the floor), within a second of the contact and before the rally is committed; that
    first call is the final one."""
    import hawkeye
    from hawkeye.pipeline import live_call_delays

    config = hawkeye.PipelineConfig(replay_video=False, write_report=False)
    result = hawkeye.process_match(workspace / "matches" / "sim", out=tmp_path / "r",
                                   config=config)
    delays = live_call_delays(result)
    assert len(delays) == int((result.landings.status == "landed").sum()) >= 1
    assert (delays["first_s"] < 1.0).all() and not delays["first_final"].any()
    assert delays["first_same"].all() and (delays["final_s"] > delays["first_s"]).all()
