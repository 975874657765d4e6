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
   floor any calibration could reach on these labels). Also the whole-frame label offset
   that minimises the median, and the sub-frame one (right labels interpolated linearly
   between frames): are the two videos in step?
2. Detection against the labels (within 8 px): our detector (``ShuttleDetector`` with our
   camera) per camera over the whole rally, recall (labelled-visible frames with a candidate
   near the label) and precision (candidates near a label / all candidates); the stereo
   matcher on those candidates at the rig's gate; ``hawkeye.sync.estimate_offset`` on the
   same candidates and on the labels themselves (perfect detections: can the method work
   on this rig at all?).
3. ``process_match`` on the whole rally, as ``hawkeye process`` does (stereo gate from the
   rig, ``stereo.epipolar_gate_px``; replay video off; detection at DOWNSCALE), with
   ``right_offset_frames`` set from the sync estimate as ``hawkeye sync --write`` does:
   frames with a 3D point, the z range of the measured points, the landings (on or near
   the court: within NEAR_COURT_M of the doubles court), the tracker's pixels against the
   labels, and the report page. The same candidates are also matched and tracked with the
   old constant gate (3 px, reprojection 2.5 px) and 5 px, without re-reading the videos.
Frames: the first ``--quick`` 450 of 2 rallies, else every frame of every rally (11,867
pairs at 2048x1536: 36 min on the shared 2-core machine at load average 8-12).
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
NEAR_COURT_M = 0.5
# constant gates compared with the rig's (epipolar px, reprojection px): the old defaults,
# and one between them and the rig's (~8.8 px at DOWNSCALE 2)
OTHER_GATES = {"3px": {"max_epipolar_px": 3.0, "max_reproj_px": 2.5},
               "5px": {"max_epipolar_px": 5.0, "max_reproj_px": 2.5}}
SUBFRAME_SHIFTS = np.round(np.arange(-2.0, 2.001, 0.1), 2)
LABEL_FLOOR_M = 0.15  # the labelled shuttle's triangulated height at the floor is below this
LABEL_LANDING_FRAMES = 12  # our landing this close in time is the labels' landing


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
    sub = [subframe_median_px(ours, labels, float(a)) for a in SUBFRAME_SHIFTS]
    b = int(np.nanargmin(sub))
    row["label_subframe"] = float(SUBFRAME_SHIFTS[b])
    row["ours_med@subframe"] = sub[b]
    return row


def subframe_median_px(cams: dict[str, CameraModel], labels: dict, shift: float) -> float:
    """Median epipolar distance of left label i and the right label at i + shift, linearly
    interpolated between the two whole frames around it (both labelled)."""
    k = int(np.floor(shift))
    a = shift - k
    left, right = labels["left"], labels["right"]
    frames = np.intersect1d(np.intersect1d(left.index, right.index - k), right.index - k - 1)
    if not len(frames):
        return float("nan")
    ur = cams["right"].undistort(right.loc[frames + k].to_numpy(float))
    ur1 = cams["right"].undistort(right.loc[frames + k + 1].to_numpy(float))
    F = fundamental_matrix(cams["left"], cams["right"])
    ul = cams["left"].undistort(left.loc[frames].to_numpy(float))
    return float(np.median(epipolar_distance_px(F, ul, (1 - a) * ur + a * ur1)))


def detect_streams(match: Match, cams: dict, n_frames: int | None
                   ) -> tuple[dict[str, Detections], int, float]:
    """Our detector over the first n_frames (None: all) of both streams (each in its own
    frame numbers); also the frames read and the fps."""
    from hawkeye.detection import DetectorConfig, ShuttleDetector
    from hawkeye.video import StereoReader

    parts: dict[str, list] = {"left": [], "right": []}
    n = 0
    with StereoReader(match.video_path("left"), match.video_path("right"), 0) as reader:
        fps = reader.fps
        dets = {k: ShuttleDetector(cams[k], reader.fps, DetectorConfig(downscale=DOWNSCALE))
                for k in cams}
        for i, a, b in reader:
            parts["left"].append(dets["left"].detect(a, i))
            parts["right"].append(dets["right"].detect(b, i))
            n = i + 1
            if n_frames is not None and n >= n_frames:
                break
    return {k: Detections.concat(v) for k, v in parts.items()}, n, fps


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


def stereo_row(cams: dict, det: dict[str, Detections], labels: dict, config) -> dict:
    """The stereo matcher on the candidates (streams paired frame for frame, offset 0)."""
    from hawkeye.stereo import match_frames

    pts = match_frames(cams, det["left"], det["right"], config)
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


def process_row(match: Match, n_frames: int | None) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    """``process_match`` as ``hawkeye process --no-replay`` runs it (detection at DOWNSCALE)."""
    from hawkeye.detection import DetectorConfig
    from hawkeye.pipeline import PipelineConfig, process_match

    out = WORKSPACE / "reports" / match.name
    config = PipelineConfig(replay_video=False, max_frames=n_frames,
                            detection=DetectorConfig(downscale=DOWNSCALE))
    r = process_match(match.path, out, config)
    row = {"gate_px": r.epipolar_gate_px, "frames": r.frames_processed,
           "pt_share": r.frames_with_point / max(r.frames_processed, 1)}
    row |= height_landing_row(r.trajectory, r.landings)
    row |= {"seconds": r.seconds, "report": str(out / "report.html")}
    return row, r.trajectory, r.landings


def label_landing(cams: dict[str, CameraModel], labels: dict, offset: int) -> dict | None:
    """Where the labelled shuttle first comes down to the floor: the label pairs (right
    shifted by ``offset``) triangulated through ``cams``, the first point below
    LABEL_FLOOR_M that none of the next 6 is below and after which the shuttle bounces
    (rises 5 cm) or stays that low (lies still). That frame's point, not the contact itself
    (at 119 fps a falling shuttle moves ~5 cm a frame). None where it never comes down."""
    from hawkeye.stereo import refine_points, triangulate_linear

    p = label_pairs(labels, offset)
    if not len(p.frame):
        return None
    xyz = refine_points(cams, p.uv_left, p.uv_right,
                        triangulate_linear(cams, p.uv_left, p.uv_right))[0]
    z = xyz[:, 2]
    for i in np.flatnonzero(z < LABEL_FLOOR_M):
        after = z[i + 1:i + 7]
        if len(after) == 6 and after.min() >= z[i] and (
                after.max() - z[i] >= 0.05 or bool((after < LABEL_FLOOR_M).all())):
            return {"frame": float(p.frame[i]), "x_m": float(xyz[i, 0]),
                    "y_m": float(xyz[i, 1]), "z_m": float(z[i])}
    return None


def landing_vs_labels(name: str, label: dict | None, land: pd.DataFrame,
                      discipline: str) -> dict | None:
    """Our landed row nearest in time to the labels' landing (within LABEL_LANDING_FRAMES):
    its distance from the labels' point and both calls."""
    if label is None:
        return None
    from hawkeye import court

    area = court.rally_area(discipline)
    row = {"rally": name, "label_frame": label["frame"], "label_x_m": label["x_m"],
           "label_y_m": label["y_m"], "label_call": str(court.call_for(court.margin_m(
               label["x_m"], label["y_m"], area))), "frame": np.nan, "error_m": np.nan,
           "call": "NONE", "margin_m": np.nan}
    landed = land[(land.status == "landed") & np.isfinite(land.frame)]
    if len(landed):
        k = int(np.argmin(np.abs(landed.frame.to_numpy(float) - label["frame"])))
        e = landed.iloc[k]
        if abs(e.frame - label["frame"]) <= LABEL_LANDING_FRAMES:
            row.update(frame=float(e.frame), call=e.call, margin_m=float(e.margin_m),
                       error_m=float(np.hypot(e.x_m - label["x_m"], e.y_m - label["y_m"])))
    return row


def height_landing_row(traj: pd.DataFrame, land: pd.DataFrame) -> dict:
    """z range of the measured frames (5th-95th percentile and extremes) and the landings
    on or near the court (within NEAR_COURT_M of the doubles court)."""
    from hawkeye import court

    z = traj.z.to_numpy(float)[traj.measured.to_numpy(int) == 1]
    near = 0
    if len(land):
        near = int(np.count_nonzero(
            (np.abs(land.x_m) <= court.HALF_WIDTH_DOUBLES_M + NEAR_COURT_M)
            & (np.abs(land.y_m) <= court.HALF_LENGTH_M + NEAR_COURT_M)))
    q = np.percentile(z, [0, 5, 95, 100]) if len(z) else np.full(4, np.nan)
    return {"z_min": q[0], "z_p5": q[1], "z_p95": q[2], "z_max": q[3],
            "landings": len(land), "near_court": near}


def gate_rows(cams: dict, det: dict[str, Detections], labels: dict, fps: float,
              n_frames: int, offset: int) -> dict:
    """The cached candidates matched (right renumbered by ``offset``) and tracked under the
    constant OTHER_GATES: frames with a 3D point and the tracker's pixels vs the labels."""
    from hawkeye.stereo import StereoConfig, detection_rays, match_frames, shift_right_frames
    from hawkeye.tracking import track_points

    row = {}
    right = shift_right_frames(det["right"], offset)
    for name, gate in OTHER_GATES.items():
        pts = match_frames(cams, det["left"], right, StereoConfig(**gate))
        rays = detection_rays(cams, det["left"], right, StereoConfig(**gate))
        track = track_points(pts, fps, n_frames, rays=rays).track
        traj = pd.DataFrame({"frame": track.frame.astype(int),
                             "u_left": track.uv_left[:, 0], "v_left": track.uv_left[:, 1],
                             "u_right": track.uv_right[:, 0], "v_right": track.uv_right[:, 1]})
        row[f"pt_share_{name}"] = int(np.count_nonzero(track.measured)) / max(n_frames, 1)
        row |= {f"{k}_{name}": v for k, v in tracked_row(traj, labels, n_frames, offset).items()}
    return row


def both_visible_share(traj: pd.DataFrame, labels: dict, offset: int) -> float:
    """Share of the frames where both cameras' labels are visible (left i, right i + offset)
    that have a measured 3D point in trajectory.csv."""
    both = label_pairs(labels, offset).frame
    measured = traj.frame.to_numpy(int)[traj.measured.to_numpy(int) == 1]
    return float(np.isin(both, measured).mean()) if len(both) else float("nan")


def label_sync(cams: dict, labels: dict) -> str:
    """``estimate_offset`` on the labels as if they were perfect detections."""
    from hawkeye.sync import estimate_offset

    def as_det(tab: pd.DataFrame) -> Detections:
        z = np.zeros(len(tab))
        return Detections(tab.index.to_numpy(int), tab.to_numpy(float), z, z, z, z)

    s = estimate_offset(as_det(labels["left"]), as_det(labels["right"]), cams)
    return f"{s.offset_frames}{s.remainder_frames:+.2f}" if s.ok else "failed"


def sync_margin(s) -> float:
    """How clearly the chosen offset wins: frames agreeing at the best offset over the most
    agreeing at any offset 3 or more frames away (1: no better than a wrong offset)."""
    far = np.abs(s.offsets - s.offset_frames) >= 3
    best = s.scores[s.offsets == s.offset_frames]
    return float(best[0] / max(s.scores[far].max(), 1)) if len(best) else float("nan")


def run(quick: bool = False) -> None:
    from hawkeye.stereo import StereoConfig, with_gate
    from hawkeye.sync import estimate_offset, whole_offset_frames

    if not DATA.is_dir():
        print(f"real bench: data folder not found: {DATA}")
        return
    t0 = time.perf_counter()
    rig = build_workspace()
    ours, shipped = rig.read_cameras(), shipped_cameras()
    from hawkeye.pipeline import rig_landmark_epipolar_px

    gate_cfg = with_gate(ours, StereoConfig(), rig_landmark_epipolar_px(rig.cameras_path),
                         DOWNSCALE)
    print(f"workspace {WORKSPACE} (calibrated in {time.perf_counter() - t0:.0f} s);"
          f" detection at 1/{DOWNSCALE} of 2048x1536; rig stereo gate"
          f" {gate_cfg.max_epipolar_px:.2f} px", flush=True)
    matches = sorted((WORKSPACE / "matches").glob("nycu-*"))
    if quick:
        matches = [m for m in matches if m.name.removeprefix("nycu-") in QUICK_RALLIES]
    n_frames = QUICK_FRAMES if quick else None
    print(f"frames per rally: {f'the first {n_frames}' if quick else 'all'}", flush=True)
    epi, det_rows, proc_rows, landings, label_rows = [], [], [], [], []
    for path in matches:
        match = Match(path)
        labels = label_tables(match)
        epi.append(epipolar_rows(match.name, ours, shipped, labels))
        det, n_read, fps = detect_streams(match, ours, n_frames)
        labels = {k: v[v.index < n_read] for k, v in labels.items()}
        row = {"rally": match.name[-8:], "frames": n_read}
        for cam in ("left", "right"):
            row.update({f"{k}_{cam}": v for k, v in
                        detection_row(det[cam], labels[cam], n_read).items()})
        row.update(stereo_row(ours, det, labels, gate_cfg))
        s = estimate_offset(det["left"], det["right"], ours)
        row["sync"] = f"{s.offset_frames}{s.remainder_frames:+.2f}" if s.ok else "failed"
        row["sync_margin"] = sync_margin(s)
        row["sync_labels"] = label_sync(ours, labels)
        offset = whole_offset_frames(s) if s.ok else 0
        info = match.read_info()  # as `hawkeye sync --write` does
        match.write_info(info.rig_cameras_path, info.discipline, offset)
        proc, traj, land = process_row(match, n_frames)
        proc["pt_share_both_vis"] = both_visible_share(traj, labels, offset)
        row.update(tracked_row(traj, labels, n_read, offset))
        row.update(gate_rows(ours, det, labels, fps, n_read, offset))
        proc_rows.append({"rally": match.name[-8:], "offset": offset} | proc)
        vs = landing_vs_labels(match.name[-8:], label_landing(ours, labels, offset), land,
                               info.discipline)
        if vs is not None:
            label_rows.append(vs)
        for lr in land.itertuples():
            landings.append(f"  {match.name[-8:]} rally {lr.rally}: ({lr.x_m:+.2f},"
                            f" {lr.y_m:+.2f}) m {lr.call} status {getattr(lr, 'status', '')}")
        det_rows.append(row)
        print(f"{match.name}: done ({time.perf_counter() - t0:.0f} s)", epi[-1], row,
              proc_rows[-1], flush=True)
    _print_tables(epi, det_rows, proc_rows, landings)
    _print_label_landings(label_rows, len(matches))


def _print_label_landings(rows: list[dict], n_rallies: int) -> None:
    print(f"\n4. Landings against the labels: the labelled shuttle comes down to the floor in "
          f"{len(rows)} of {n_rallies} rallies (its lowest labelled point before a bounce or a"
          f" rest, triangulated through our rig):")
    if not rows:
        return
    t = pd.DataFrame(rows)
    print(t.to_string(index=False, float_format="%.3f"))
    found = t[np.isfinite(t.error_m)]
    err = 100 * found.error_m.to_numpy()
    print(f"   ours landed within {LABEL_LANDING_FRAMES} frames of it in {len(found)} of "
          f"{len(t)}" + (f": {err.min():.0f}-{err.max():.0f} cm from the labels' point "
                         f"(median {np.median(err):.0f}); calls agree with the call at the "
                         f"labels' point {int((found.call == found.label_call).sum())}/"
                         f"{len(found)}" if len(found) else ""))


def _print_tables(epi: list, det_rows: list, proc_rows: list, landings: list) -> None:
    fmt = "%.3f"
    print("\n1. Epipolar error of labelled pairs, px (ours = hawkeye Tsai+kappa2 from the court"
          " lines; cfg = shipped; ransacF = F fitted to the labels):")
    table = pd.DataFrame(epi)
    print(table.to_string(index=False, float_format="%.2f"))
    print(f"   all rallies: median of medians ours {table.ours_med.median():.2f} px,"
          f" cfg {table.cfg_med.median():.2f} px, ransacF {table.ransacF_med.median():.2f} px")
    print("\n2. Detection against the labels (8 px), our detector, then the stereo matcher"
          " (rig gate), the sync estimate (on our candidates; on the labels):")
    det = pd.DataFrame(det_rows)
    cols = [c for c in det.columns if c.startswith(("trk_", "pt_share"))]
    print(det.drop(columns=cols).to_string(index=False, float_format=fmt))
    print("   tracker's choice (trajectory.csv pixels at the rig gate; _3px, _5px: the same"
          " candidates under constant gates):")
    print(det[["rally"] + cols].to_string(index=False, float_format=fmt))
    print("\n3. process_match (replay off; right_offset_frames from the sync estimate):")
    print(pd.DataFrame(proc_rows).to_string(index=False, float_format=fmt))
    print("landings:" if landings else "landings: none")
    print("\n".join(landings))
