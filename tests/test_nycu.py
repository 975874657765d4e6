"""The real NYCU rig's workspace: layout, linked videos, swapped labels put right."""

from pathlib import Path

import pytest

from hawkeye.nycu import make_workspace, read_labels
from hawkeye.workspace import Match

NYCU = Path(__file__).resolve().parents[2] / "shared" / "data" / "nycu-cv2024-badminton-2cam"


@pytest.mark.skipif(not NYCU.is_dir(), reason="shared data not present")
def test_make_workspace(tmp_path):
    matches = make_workspace(NYCU, tmp_path)
    assert len(matches) == 9
    match = Match(matches[2])
    assert match.name == "nycu-2024-12-19_11-46-46"
    assert match.video_path("left").resolve().name == "CameraReader_1.mp4"
    # the dataset's swapped CSVs are linked the right way round
    assert (match.path / "labels_left.csv").resolve().name == "CameraReader_2.csv"
    cams = match.read_cameras()
    assert cams["left"].image_size == (2048, 1536)
    labels = read_labels(match.path / "labels_left.csv")
    # PROVENANCE lists by file name: CameraReader_2.csv of 11-46-46 has 722 visible rows
    assert labels.visible.sum() == 722
    assert (tmp_path / "calibration" / "nycu" / "rig.json").exists()
