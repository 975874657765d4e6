"""Workspace files: landmark and camera round trips, atomic writes, clear errors."""

import json

import numpy as np
import pytest

from hawkeye.camera import CameraModel, look_at
from hawkeye.errors import InputError
from hawkeye.workspace import Landmarks, Match, Rig, atomic_dir, atomic_file, read_landmarks


def _camera():
    R = look_at([0, -12, 4], [0, 0, 0])
    return CameraModel((640, 360), 500.0, 320.0, 180.0, R, -R @ np.array([0, -12, 4.0]))


def test_landmarks_round_trip(tmp_path):
    rig = Rig(tmp_path / "calibration" / "r")
    lm = Landmarks(("a", "b"), np.array([[0, 1, 0], [1, 2, 0.5]], float),
                   np.array([[10.5, 20.25], [30, 40]], float))
    rig.write_landmarks("left", lm)
    back = rig.read_landmarks("left")
    assert back.names == ("a", "b")
    np.testing.assert_allclose(back.uv_px, lm.uv_px)
    assert list(read_landmarks(rig.landmarks_path("left")).to_frame().columns) == [
        "name", "X", "Y", "Z", "u", "v"]


def test_landmark_sigma_column_round_trip(tmp_path):
    path = tmp_path / "left.csv"
    lm = Landmarks(("a", "b"), np.zeros((2, 3)), np.ones((2, 2)), np.array([0.02, np.nan]))
    from hawkeye.workspace import write_landmarks

    write_landmarks(path, lm)
    back = read_landmarks(path)
    assert back.sigma_px[0] == pytest.approx(0.02) and np.isnan(back.sigma_px[1])
    path.write_text("name,X,Y,Z,u,v\na,0,0,0,1,2\n")
    assert read_landmarks(path).sigma_px is None  # the contract's six columns: all clicks


@pytest.mark.parametrize(
    "text, problem",
    [
        ("name,X,Y,Z,u\na,0,0,0,1\n", "missing columns: v"),
        ("name,X,Y,Z,u,v\na,0,0,0,1,\n", "NaN"),
        ("name,X,Y,Z,u,v\na,0,0,0,1,2\na,1,0,0,3,4\n", "repeated"),
        ("name,X,Y,Z,u,v,sigma_px\na,0,0,0,1,2,-0.1\n", "sigma_px"),
        ("name,X,Y,Z,u,v,sigma_px\na,0,0,0,1,2,x\n", "sigma_px"),
    ],
)
def test_bad_landmark_files_name_the_file(tmp_path, text, problem):
    path = tmp_path / "left.csv"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        read_landmarks(path)
    assert str(path) in str(e.value) and problem in str(e.value)


def test_missing_landmark_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_landmarks(tmp_path / "right.csv")


def test_cameras_round_trip_and_match_json(tmp_path):
    rig = Rig(tmp_path / "calibration" / "r")
    rig.write_cameras({"left": _camera(), "right": _camera()})
    match = Match(tmp_path / "matches" / "m")
    match.path.mkdir(parents=True)
    match.write_info(rig.cameras_path, "doubles", 2)
    data = json.loads(match.match_json_path.read_text())
    assert data["rig"] == "../../calibration/r/cameras.json"
    info = match.read_info()
    assert info.discipline == "doubles" and info.right_offset_frames == 2
    assert match.read_cameras()["left"].f_px == 500.0
    assert match.report_dir == (tmp_path / "reports" / "m").resolve()


def test_bad_match_json(tmp_path):
    match = Match(tmp_path / "matches" / "m")
    match.path.mkdir(parents=True)
    match.match_json_path.write_text('{"rig": "x.json", "discipline": "mixed"}')
    with pytest.raises(InputError, match="discipline"):
        match.read_info()
    match.match_json_path.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        match.read_info()


    match.match_json_path.write_text('{"rig": "x.json", "right_offset_frames": NaN}')
    with pytest.raises(InputError, match="finite"):
        match.read_info()


def _flipped(d):
    """The camera turned to face away from the court, about its own centre."""
    R, T = np.array(d["R"]), np.array(d["T"])
    turn = np.diag([-1.0, 1.0, -1.0]) @ R
    return {"R": turn.tolist(), "T": (turn @ (R.T @ T)).tolist()}


@pytest.mark.parametrize("change, problem", [
    ({"f_px": float("nan")}, "f_px is not a finite number"),
    ({"f_px": -500.0}, "f_px must be positive"),
    ({"image_size": [640.5, 360]}, "image_size must be two positive integers"),
    ({"R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "R is not a rotation"),
    ({"R": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "R is not a rotation"),
    ({"T": [1.0, 2.0]}, "T must be 3 finite numbers"),
    (_flipped, "whole court behind it"),
])
def test_a_camera_file_that_cannot_be_a_camera_names_the_camera_and_the_problem(
        tmp_path, change, problem):
    rig = Rig(tmp_path / "calibration" / "r")
    rig.write_cameras({"left": _camera(), "right": _camera()})
    data = json.loads(rig.cameras_path.read_text())
    right = data["cameras"]["right"]
    right.update(change(right) if callable(change) else change)
    rig.cameras_path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=f"camera 'right'.*{problem}") as e:
        rig.read_cameras()
    assert str(rig.cameras_path) in str(e.value)


def test_atomic_file_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.csv"
    with pytest.raises(RuntimeError), atomic_file(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_replaces_only_when_complete(tmp_path):
    target = tmp_path / "reports" / "m"
    with atomic_dir(target) as tmp:
        (tmp / "a.csv").write_text("1")
    assert (target / "a.csv").read_text() == "1"
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "a.csv").write_text("2")
        raise RuntimeError("boom")
    assert (target / "a.csv").read_text() == "1"
    assert sorted(p.name for p in target.parent.iterdir()) == ["m"]
