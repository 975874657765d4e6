"""``hawkeye bench broadcast``: line calls on a real broadcast court against the umpires.

Data: ``shared/data/coachai-broadcast-denmark-open-2019`` (PROVENANCE.md): BWF broadcast
video of rallies of the Denmark Open 2019 quarter-final (1280x720, 25 fps) and the CoachAI
lab's human shot-by-shot annotation of the whole first set, with each stroke's landing pixel
and, for a rally's last stroke, why the rally ended. Single camera: no 3D flight, so this
tests the calibration of a real court and the line call, not the landing's contact point.

1. The court: ``hawkeye.landmarks.find_landmarks`` on the median of the rally-1 video's frames
   (its automatic start: no clicks, as ``hawkeye landmarks VIDEO`` does), then Tsai
   (coplanar) on the landmarks it places.
2. Every rally whose outcome is a landing: out (出界) or landed in (對手落地致勝). The
   annotated landing pixel is put on the floor through our camera
   (``CameraModel.floor_points``) and called against the singles rally in-area
   (``court.margin_m`` and ``court.call_for`` on ``court.rally_area``: lines are in);
   the same pixel through the dataset's own image-to-court homography (match id 29) beside
   it. Printed: the calls that agree with the annotated outcome, each landing's margin, how
   far a 1 px error of the annotation moves the margin there, and the distance between our
   floor point and the homography's.
3. Detection on the two clips' video (``ShuttleDetector`` with our camera, every frame)
   against the dataset's shuttle track, which is TrackNetV2's output (a learned detector's,
   not hand labels): the share of its visible frames with one of our candidates within
   MATCH_PX, candidates a frame, and the share of them near its shuttle.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from hawkeye import court
from hawkeye.camera import CameraModel

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / \
    "coachai-broadcast-denmark-open-2019"
MATCH_ID = 29  # homography_matrix.csv: CHEN_Long_CHOU_Tien_Chen_Denmark_Open_2019_QuarterFinal
OUTCOMES = {"出界": "OUT", "對手落地致勝": "IN"}  # lose_reason of a rally's last stroke
# the homography's court model: the outer doubles corners at these model units
MODEL_X = (25.0, 325.0)  # left, right sideline
MODEL_Y = (150.0, 810.0)  # far, near baseline
CLIPS = ("1_00_01", "1_01_01")
FPS = 25.0
MATCH_PX = 8.0


def broadcast_camera(folder: Path = DATA) -> CameraModel | str:
    """Our camera of the broadcast view, or why it could not be made."""
    from hawkeye.calibration import calibrate_tsai
    from hawkeye.landmarks import LandmarkConfig, find_landmarks, read_source_image

    image = read_source_image(folder / "1_00_01.mp4")
    found = find_landmarks(image, LandmarkConfig())
    if not found.ok:
        return f"court lines not found: {found.reason}"
    lm = found.landmarks
    h, w = image.shape[:2]
    res = calibrate_tsai(lm.xyz_m, lm.uv_px, (w, h), names=list(lm.names),
                         sigma_px=lm.sigma_px)
    return res.camera if res.success else f"calibration failed: {res.reason}"


def annotated_landings(folder: Path = DATA) -> pd.DataFrame:
    """One row per rally of set 1 that ended on a landing: rally, outcome (IN / OUT),
    u_px, v_px (the annotated landing pixel of its last stroke)."""
    strokes = pd.read_csv(folder / "label" / "set1.csv")
    last = strokes.groupby("rally").tail(1)
    last = last[last["lose_reason"].isin(list(OUTCOMES))]
    return pd.DataFrame({"rally": last["rally"].to_numpy(int),
                         "outcome": last["lose_reason"].map(OUTCOMES).to_numpy(),
                         "u_px": last["landing_x"].to_numpy(float),
                         "v_px": last["landing_y"].to_numpy(float)})


def homography_floor_m(folder: Path, uv_px: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) court-frame metres through the dataset's homography."""
    table = pd.read_csv(folder / "homography_matrix.csv").set_index("id")
    H = np.array(pd.eval(table.loc[MATCH_ID, "homography_matrix"]), float).reshape(3, 3)
    q = np.column_stack([uv_px, np.ones(len(uv_px))]) @ H.T
    q = q[:, :2] / q[:, 2:]
    hw, hl = court.HALF_WIDTH_DOUBLES_M, court.HALF_LENGTH_M
    x = -hw + 2 * hw * (q[:, 0] - MODEL_X[0]) / (MODEL_X[1] - MODEL_X[0])
    y = hl - 2 * hl * (q[:, 1] - MODEL_Y[0]) / (MODEL_Y[1] - MODEL_Y[0])
    return np.column_stack([x, y])


def margin_per_px_mm(cam: CameraModel, uv_px: np.ndarray, area: court.Area) -> np.ndarray:
    """(N,) the largest change of the margin (mm) a 1 px move of the pixel makes."""
    from hawkeye.line_calls import margin_normal

    out = np.empty(len(uv_px))
    for i, uv in enumerate(uv_px):
        xy = cam.floor_points(uv[None])[0, :2]
        J = np.column_stack([(cam.floor_points((uv + d)[None])[0, :2]
                              - cam.floor_points((uv - d)[None])[0, :2]) / 2.0
                             for d in np.eye(2)])
        out[i] = 1e3 * float(np.linalg.norm(margin_normal(xy, area) @ J))
    return out


def run(quick: bool = False) -> None:
    if not DATA.is_dir():
        print(f"broadcast bench: data folder not found: {DATA}")
        return
    t0 = time.perf_counter()
    cam = broadcast_camera()
    if isinstance(cam, str):
        print(f"broadcast bench: {cam}")
        return
    print(f"== broadcast court (Denmark Open 2019 QF, 1280x720): camera from the court lines "
          f"of the rally-1 video's median frame, f {cam.f_px:.0f} px, centre "
          f"({', '.join(f'{v:.2f}' for v in cam.centre_m)}) m, "
          f"{time.perf_counter() - t0:.1f} s ==")
    rows = annotated_landings()
    uv = rows[["u_px", "v_px"]].to_numpy()
    area = court.rally_area("singles")
    ours = cam.floor_points(uv)[:, :2]
    theirs = homography_floor_m(DATA, uv)
    margin, their_margin = (court.margin_m(p[:, 0], p[:, 1], area) for p in (ours, theirs))
    rows["ours"], rows["margin_mm"] = court.call_for(margin), 1e3 * margin
    rows["mm_per_px"] = margin_per_px_mm(cam, uv, area)
    rows["homography"] = court.call_for(their_margin)
    rows["homography_margin_mm"] = 1e3 * their_margin
    rows["apart_mm"] = 1e3 * np.linalg.norm(ours - theirs, axis=1)
    print(rows.drop(columns=["u_px", "v_px"]).to_string(index=False, float_format="%.0f"))
    for col, margin in (("ours", "margin_mm"), ("homography", "homography_margin_mm")):
        right = rows[col] == rows["outcome"]
        wrong = ", ".join(f"rally {r.rally} ({r[margin]:+.0f} mm)"
                          for _, r in rows[~right].iterrows())
        print(f"{col}: {int(right.sum())}/{len(rows)} calls agree with the annotated outcome"
              + (f"; not: {wrong}" if wrong else ""))
    print(f"our floor points vs the homography's: median {rows['apart_mm'].median():.0f} mm, "
          f"max {rows['apart_mm'].max():.0f} mm; a 1 px annotation error moves a margin by "
          f"{rows['mm_per_px'].min():.0f}-{rows['mm_per_px'].max():.0f} mm")
    for clip in CLIPS:
        print(detection_row(cam, clip))
    print(f"\nbench broadcast: {time.perf_counter() - t0:.1f} s")


def detection_row(cam: CameraModel, clip: str, folder: Path = DATA) -> str:
    """Our detector on one clip against the dataset's (TrackNetV2's) shuttle track."""
    from hawkeye.detection import DetectorConfig, ShuttleDetector
    from hawkeye.video import open_video

    track = pd.read_csv(folder / f"set_{clip}.csv")  # row i = video frame i (PROVENANCE)
    detector = ShuttleDetector(cam, FPS, DetectorConfig())
    seen = found = candidates = near = frames = 0
    with open_video(folder / f"{clip}.mp4") as video:
        for i, frame in video.frames():
            det = detector.detect(frame, i)
            frames, candidates = frames + 1, candidates + len(det)
            if i >= len(track) or track["Visibility"].iat[i] != 1:
                continue
            seen += 1
            d = np.linalg.norm(det.uv_px - track[["X", "Y"]].to_numpy(float)[i], axis=1)
            found += bool(len(d) and d.min() < MATCH_PX)
            near += int((d < MATCH_PX).sum())
    return (f"clip {clip}: {frames} frames, the track's shuttle visible in {seen}: ours within "
            f"{MATCH_PX:.0f} px in {found / max(seen, 1):.1%} of them; "
            f"{candidates / max(frames, 1):.1f} candidates a frame, {near / max(candidates, 1):.1%}"
            " near its shuttle")
