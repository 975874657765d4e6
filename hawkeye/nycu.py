"""A workspace for the real NYCU two-camera rig (``shared/data/nycu-cv2024-badminton-2cam``).

``make_workspace(shared, ws)`` lays out ``ws/calibration/nycu/`` and one
``ws/matches/nycu-<rally>/`` per rally, with the videos linked (not copied) from the shared
folder. CameraReader_1 is the ``left`` camera, CameraReader_2 the ``right``. The rig starts
from the dataset's own (rough) OpenCV calibration, imported into the Tsai model; a
calibration from the court lines (``hawkeye landmarks`` + ``hawkeye calibrate``) replaces it.

The labels (``CameraReader_N.csv``: Frame, Visibility, X, Y) are linked as
``labels_left.csv`` / ``labels_right.csv``. Rally ``2024-12-19_11-46-46`` has its two CSVs
swapped in the dataset (PROVENANCE.md); they are linked the right way round here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hawkeye.errors import InputError
from hawkeye.interop import read_nycu_cfg
from hawkeye.workspace import Match, Rig

RIG_NAME = "nycu"
CAMERA_FILES = {"left": "CameraReader_1", "right": "CameraReader_2"}
SWAPPED_LABELS = {"2024-12-19_11-46-46"}


@dataclass(frozen=True)
class Labels:
    """One camera's shuttle labels: frame (N,) int, visible (N,) bool, uv_px (N, 2) raw px."""

    frame: np.ndarray
    visible: np.ndarray
    uv_px: np.ndarray


def rally_folders(shared: Path) -> list[Path]:
    """The rally folders of the dataset, in time order."""
    folders = sorted(p for p in Path(shared).iterdir() if (p / "CameraReader_1.mp4").exists())
    if not folders:
        raise InputError(shared, "no rally folders with CameraReader_1.mp4")
    return folders


def label_file(rally: Path, camera: str) -> Path:
    """The label CSV that belongs to ``camera``'s video (swapped rallies corrected)."""
    name = CAMERA_FILES[camera]
    if rally.name in SWAPPED_LABELS:
        name = CAMERA_FILES["right" if camera == "left" else "left"]
    return rally / f"{name}.csv"


def read_labels(path: Path) -> Labels:
    """Read a ``Frame,Visibility,X,Y,...`` label file."""
    try:
        df = pd.read_csv(path)
        frame = df["Frame"].to_numpy(int)
        visible = df["Visibility"].to_numpy(int) == 1
        uv = df[["X", "Y"]].to_numpy(float)
    except (OSError, KeyError, ValueError) as e:
        raise InputError(path, f"not a shuttle label file ({e})") from None
    return Labels(frame, visible, uv)


def _link(target: Path, link: Path) -> None:
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(os.path.relpath(target.resolve(), link.parent.resolve()))


def make_workspace(
    shared: str | Path, workspace: str | Path, discipline: str = "singles"
) -> list[Path]:
    """Lay out the real rig and its rallies in ``workspace``; returns the match folders."""
    shared, ws = Path(shared), Path(workspace)
    rallies = rally_folders(shared)
    rig = Rig(ws / "calibration" / RIG_NAME)
    rig.path.mkdir(parents=True, exist_ok=True)
    cams = {k: read_nycu_cfg(rallies[0] / f"{v}.cfg").camera for k, v in CAMERA_FILES.items()}
    rig.write_rig_info({"image_size": list(cams["left"].image_size)})
    if not rig.cameras_path.exists():
        rig.write_cameras(cams, extra={"source": "imported from the dataset's OpenCV cfg"})
    matches = []
    for rally in rallies:
        match = Match(ws / "matches" / f"nycu-{rally.name}")
        match.path.mkdir(parents=True, exist_ok=True)
        for cam, stem in CAMERA_FILES.items():
            _link(rally / f"{stem}.mp4", match.video_path(cam))
            _link(label_file(rally, cam), match.path / f"labels_{cam}.csv")
        match.write_info(rig.cameras_path, discipline, 0)
        matches.append(match.path)
    return matches
