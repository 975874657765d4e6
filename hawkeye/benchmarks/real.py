"""``hawkeye bench real``: the whole chain on real footage, the NYCU two-camera rig.

Data: ``shared/data/nycu-cv2024-badminton-2cam`` (9 rallies, two ceiling cameras, 2048x1536,
119 fps, wide-angle lens, a labelled shuttle pixel per frame and camera; PROVENANCE.md). The
workspace is built as the README says (``hawkeye landmarks-nycu`` = ``make_nycu_landmarks``,
then ``hawkeye calibrate``) in a temporary folder, once, and reused while it holds our own
calibration.

Per rally:
1. Epipolar error of the labelled shuttle pairs (both cameras visible in the same frame;
   pixels undistorted with each calibration's own lens; symmetric distance,
   Hartley-Zisserman 11.4.3), median and 90th percentile, under hawkeye's calibration, under
   the shipped cfg calibration (imported by ``hawkeye.interop``) and under a fundamental
   matrix fitted to the labels themselves by RANSAC (3 px, on our undistorted pixels: the
   floor any calibration could reach on these labels). Also the label offset that minimises
   the median (are the two videos in step?).
2. Detection against the labels (within 8 px): our detector (``ShuttleDetector`` with our
   camera) per camera, recall (labelled-visible frames with a candidate near the label) and
   precision (candidates near a label / all candidates); the stereo matcher on those
   candidates (frames with a 3D candidate, share whose two pixels are both on the labels);
   ``hawkeye.sync.estimate_offset`` on the same candidates; and after the tracker's choice
   (the pixels of trajectory.csv written by ``process_match``): precision and recall.
3. ``process_match`` on the rally (replay video off): frames with a 3D point, the z range of
   the trajectory, the landings (on or near the court: within 0.5 m of the doubles court)
   and the report page.
   Each rally is processed twice: as ``hawkeye process`` does (default stereo gate, 3 px)
   and with the stereo gate widened to the calibration's measured error (WIDE_GATE), with
   ``right_offset_frames`` set from the sync estimate as ``hawkeye sync --write`` does.
Frames: the first ``--quick`` 450 of 2 rallies, else the first FULL_FRAMES of every rally
(the full length takes ~5 min a rally at full resolution on this shared 2-core machine).
Detection runs at DOWNSCALE (the videos are read at their native 2048x1536).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from hawkeye.camera import CameraModel, epipolar_distance_px, fundamental_matrix
from hawkeye.records import Detections
from hawkeye.workspace import Match, Rig

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "nycu-cv2024-badminton-2cam"
WORKSPACE = Path(tempfile.gettempdir()) / "hawkeye-bench-real"
MATCH_PX = 8.0
DOWNSCALE = 2
QUICK_RALLIES = ("2024-12-19_11-47-21", "2024-12-19_11-48-00")  # in flight early
QUICK_FRAMES = 450
FULL_FRAMES = 600
NEAR_COURT_M = 0.5
# the stereo gate widened to the calibration's measured epipolar error on the labels
# (median ~3 px, 90th percentile ~8 px), for comparison with the default 3 px
WIDE_GATE = {"max_epipolar_px": 8.0, "max_reproj_px": 5.0}


def build_workspace(ws: Path = WORKSPACE) -> Rig:
    """The README's sequence: landmarks of both cameras, then our calibration."""
    from hawkeye.calibration import run_calibration
    from hawkeye.landmarks import make_nycu_landmarks
    from hawkeye.workspace import read_json

    rig = Rig(ws / "calibration" / "nycu")
    if rig.cameras_path.exists() and "rig" in read_json(rig.cameras_path):
        return rig  # already calibrated by us (the import writes no "rig" entry)
    make_nycu_landmarks(DATA, ws)
    run_calibration(rig.path)
    return rig


def shipped_cameras() -> dict[str, CameraModel]:
    from hawkeye.interop import read_nycu_cfg
    from hawkeye.nycu import CAMERA_FILES, rally_folders

    first = rally_folders(DATA)[0]
    return {k: read_nycu_cfg(first / f"{v}.cfg").camera for k, v in CAMERA_FILES.items()}


@dataclass(frozen=True)
class LabelPairs:
    """Both-visible label pairs: frame (N,), uv_left (N, 2), uv_right (N, 2), raw pixels."""

    frame: np.ndarray
    uv_left: np.ndarray
    uv_right: np.ndarray


def label_tables(match: Match) -> dict[str, pd.DataFrame]:
    """Per camera: visible labels indexed by frame (columns X, Y)."""
    from hawkeye.nycu import read_labels

    out = {}
    for cam in ("left", "right"):
        lab = read_labels(match.path / f"labels_{cam}.csv")
        out[cam] = pd.DataFrame(lab.uv_px[lab.visible], index=lab.frame[lab.visible],
                                columns=["X", "Y"])
    return out


def label_pairs(labels: dict[str, pd.DataFrame], shift: int = 0) -> LabelPairs:
    """Left label frame i with right label frame i + shift, both visible."""
    left, right = labels["left"], labels["right"]
    frames = np.intersect1d(left.index, right.index - shift)
    return LabelPairs(frames, left.loc[frames].to_numpy(float),
                      right.loc[frames + shift].to_numpy(float))


def epipolar_px(cams: dict[str, CameraModel], pairs: LabelPairs) -> np.ndarray:
    """(N,) symmetric epipolar distance of the pairs under the cameras, undistorted pixels."""
    F = fundamental_matrix(cams["left"], cams["right"])
    return epipolar_distance_px(F, cams["left"].undistort(pairs.uv_left),
                                cams["right"].undistort(pairs.uv_right))


def ransac_epipolar_px(cams: dict[str, CameraModel], pairs: LabelPairs) -> np.ndarray:
    """(N,) distances under a fundamental matrix fitted to the pairs (RANSAC, 3 px)."""
    a = cams["left"].undistort(pairs.uv_left)
    b = cams["right"].undistort(pairs.uv_right)
    F, _ = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, 3.0, 0.999, 5000)
    if F is None or F.shape != (3, 3):
        return np.full(len(a), np.nan)
    return epipolar_distance_px(F, a, b)


def epipolar_rows(name: str, ours: dict, shipped: dict, labels: dict) -> dict:
    pairs = label_pairs(labels)
    row = {"rally": name[-8:], "pairs": len(pairs.frame)}
    for key, d in (("ours", epipolar_px(ours, pairs)), ("cfg", epipolar_px(shipped, pairs)),
                   ("ransacF", ransac_epipolar_px(ours, pairs))):
        row[f"{key}_med"] = float(np.nanmedian(d))
        row[f"{key}_p90"] = float(np.nanpercentile(d, 90))
    row["ours_le3px"] = float(np.mean(epipolar_px(ours, pairs) <= 3.0))
    shifts = range(-3, 4)
    meds = [float(np.median(epipolar_px(ours, label_pairs(labels, s)))) for s in shifts]
    best = int(np.argmin(meds))
    row["label_offset"] = list(shifts)[best]
    row["ours_med@offset"] = meds[best]
    return row


def detect_streams(match: Match, cams: dict, n_frames: int) -> dict[str, Detections]:
    """Our detector over the first n_frames of both streams (each in its own frame numbers)."""
    from hawkeye.detection import DetectorConfig, ShuttleDetector
    from hawkeye.video import StereoReader

    parts: dict[str, list] = {"left": [], "right": []}
    with StereoReader(match.video_path("left"), match.video_path("right"), 0) as reader:
        dets = {k: ShuttleDetector(cams[k], reader.fps, DetectorConfig(downscale=DOWNSCALE))
                for k in cams}
        for i, a, b in reader:
            parts["left"].append(dets["left"].detect(a, i))
            parts["right"].append(dets["right"].detect(b, i))
            if i + 1 >= n_frames:
                break
    return {k: Detections.concat(v) for k, v in parts.items()}


def _near_label(frame: np.ndarray, uv: np.ndarray, labels: pd.DataFrame) -> np.ndarray:
    """(N,) bool: the pixel is within MATCH_PX of a visible label of its frame."""
    ok = np.isin(frame, labels.index) & np.isfinite(uv).all(axis=1)
    out = np.zeros(len(frame), bool)
    if ok.any():
        truth = labels.loc[frame[ok]].to_numpy(float)
        out[ok] = np.hypot(*(uv[ok] - truth).T) <= MATCH_PX
    return out


def detection_row(det: Detections, labels: pd.DataFrame, n_frames: int) -> dict:
    visible = labels.index[labels.index < n_frames]
    close = _near_label(det.frame.astype(int), det.uv_px, labels)
    scored = np.isin(det.frame.astype(int), visible)
    hit_frames = np.unique(det.frame[close].astype(int))
    return {"recall": len(hit_frames) / max(len(visible), 1),
            "precision": float(close.sum() / max(scored.sum(), 1)),
            "cand/frame": len(det) / max(n_frames, 1)}


def stereo_row(cams: dict, det: dict[str, Detections], labels: dict) -> dict:
    from hawkeye.stereo import match_frames

    pts = match_frames(cams, det["left"], det["right"])
    f = pts.frame.astype(int)
    both = _near_label(f, pts.uv_left, labels["left"]) & _near_label(f, pts.uv_right,
                                                                      labels["right"])
    return {"3d_frames": len(np.unique(f)), "3d_pts": len(pts),
            "3d_on_labels": float(both.mean()) if len(pts) else float("nan"),
            "3d_label_frames": len(np.unique(f[both]))}


def tracked_row(traj: pd.DataFrame, labels: dict, n_frames: int, offset: int) -> dict:
    """The tracker's choice (trajectory.csv pixels) against the labels, per camera; the
    right pixel of left frame i is from right frame i + offset."""
    row = {}
    for cam in ("left", "right"):
        uv = traj[[f"u_{cam}", f"v_{cam}"]].to_numpy(float)
        used = np.isfinite(uv).all(axis=1)
        f = traj.frame.to_numpy(int) + (offset if cam == "right" else 0)
        close = _near_label(f, uv, labels[cam])
        visible = labels[cam].index[labels[cam].index < n_frames]
        row[f"trk_prec_{cam}"] = float(close.sum() / used.sum()) if used.any() else float("nan")
        row[f"trk_rec_{cam}"] = len(np.unique(f[close])) / max(len(visible), 1)
    return row


def process_row(match: Match, n_frames: int, wide_gate: bool = False
                ) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    from hawkeye.detection import DetectorConfig
    from hawkeye.pipeline import PipelineConfig, process_match
    from hawkeye.stereo import StereoConfig

    out = WORKSPACE / "reports" / (match.name + ("-wide-gate" if wide_gate else ""))
    config = PipelineConfig(replay_video=False, max_frames=n_frames,
                            detection=DetectorConfig(downscale=DOWNSCALE),
                            stereo=StereoConfig(**WIDE_GATE) if wide_gate else None)
    r = process_match(match.path, out, config)
    z = r.trajectory.z.to_numpy(float)
    land = r.landings
    near = 0
    if len(land):
        near = int(np.count_nonzero((np.abs(land.x_m) <= 3.05 + NEAR_COURT_M)
                                    & (np.abs(land.y_m) <= 6.70 + NEAR_COURT_M)))
    row = {"gate_px": WIDE_GATE["max_epipolar_px"] if wide_gate else 3.0,
           "frames": r.frames_processed,
           "pt_share": r.frames_with_point / max(r.frames_processed, 1),
           "z_min": float(np.nanmin(z)) if len(z) else float("nan"),
           "z_max": float(np.nanmax(z)) if len(z) else float("nan"),
           "landings": len(land), "near_court": near, "seconds": r.seconds,
           "report": str(out / "report.html")}
    return row, r.trajectory, land


def run(quick: bool = False) -> None:
    from hawkeye.sync import estimate_offset, whole_offset_frames

    if not DATA.is_dir():
        print(f"real bench: data folder not found: {DATA}")
        return
    t0 = time.perf_counter()
    rig = build_workspace()
    ours, shipped = rig.read_cameras(), shipped_cameras()
    print(f"workspace {WORKSPACE} (calibrated in {time.perf_counter() - t0:.0f} s);"
          f" detection at 1/{DOWNSCALE} of 2048x1536")
    matches = sorted((WORKSPACE / "matches").glob("nycu-*"))
    if quick:
        matches = [m for m in matches if m.name.removeprefix("nycu-") in QUICK_RALLIES]
    n_frames = QUICK_FRAMES if quick else FULL_FRAMES
    print(f"frames per rally: the first {n_frames} (of ~760-1810)")
    epi, det_rows, proc_rows, landings = [], [], [], []
    for path in matches:
        match = Match(path)
        labels = label_tables(match)
        epi.append(epipolar_rows(match.name, ours, shipped, labels))
        det = detect_streams(match, ours, n_frames)
        row = {"rally": match.name[-8:]}
        for cam in ("left", "right"):
            row.update({f"{k}_{cam}": v for k, v in
                        detection_row(det[cam], labels[cam], n_frames).items()})
        row.update(stereo_row(ours, det, labels))
        s = estimate_offset(det["left"], det["right"], ours)
        row["sync"] = f"{s.offset_frames}{s.remainder_frames:+.2f}" if s.ok else "failed"
        offset = whole_offset_frames(s) if s.ok else 0
        info = match.read_info()  # as `hawkeye sync --write` does
        match.write_info(info.rig_cameras_path, info.discipline, offset)
        for wide in (False, True):
            proc, traj, land = process_row(match, n_frames, wide)
            name = match.name[-8:] + (" wide" if wide else "")
            row.update({f"{k}{'_wide' if wide else ''}": v
                        for k, v in tracked_row(traj, labels, n_frames, offset).items()})
            proc_rows.append({"rally": name} | proc)
            for lr in land.itertuples():
                landings.append(f"  {name} rally {lr.rally}: ({lr.x_m:+.2f}, {lr.y_m:+.2f}) m"
                                f" {lr.call} status {getattr(lr, 'status', '')}")
        det_rows.append(row)
        print(f"{match.name}: done ({time.perf_counter() - t0:.0f} s)", epi[-1], row,
              proc_rows[-2:], flush=True)
    _print_tables(epi, det_rows, proc_rows, landings)


def _print_tables(epi: list, det_rows: list, proc_rows: list, landings: list) -> None:
    fmt = "%.3f"
    print("\n1. Epipolar error of labelled pairs, px (ours = hawkeye Tsai+kappa2 from the court"
          " lines; cfg = shipped; ransacF = F fitted to the labels):")
    table = pd.DataFrame(epi)
    print(table.to_string(index=False, float_format="%.2f"))
    print(f"   all rallies: median of medians ours {table.ours_med.median():.2f} px,"
          f" cfg {table.cfg_med.median():.2f} px, ransacF {table.ransacF_med.median():.2f} px")
    print("\n2. Detection against the labels (8 px), our detector, then the stereo matcher,"
          " the sync estimate, and the tracker's choice (trajectory.csv):")
    det = pd.DataFrame(det_rows)
    cols = [c for c in det.columns if c.startswith("trk_")]
    print(det.drop(columns=cols).to_string(index=False, float_format=fmt))
    print("   tracker's choice (trajectory.csv pixels; _wide: the wider stereo gate):")
    print(det[["rally"] + cols].to_string(index=False, float_format=fmt))
    print("\n3. process_match (replay off; right_offset_frames from the sync estimate):")
    print(pd.DataFrame(proc_rows).to_string(index=False, float_format=fmt))
    print("landings:" if landings else "landings: none")
    print("\n".join(landings))
