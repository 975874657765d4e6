"""``hawkeye bench detection``: the shuttle detector on real footage, against the labels.

Data: ``shared/data/nycu-cv2024-badminton-2cam`` (9 rallies, two ceiling cameras, 2048x1536,
119 fps, per-frame labelled shuttle pixel; see its PROVENANCE.md). In rally 11-46-46 the two
CSV files are swapped; they are put right here. Labels may stop before the video ends;
frames without a label row are not scored.

Per rally and camera:
- recall: share of labelled-visible frames with a candidate within 8 px of the label;
- precision: share of all candidates (in labelled frames) within 8 px of a label;
- top-1 ("the tracker's choice among candidates", in 2D): one candidate per frame chosen by
  a constant-velocity gate on the previous choices; its precision and recall.
Detectors: ours without calibration (``camera=None``), in --quick also ours with the rough
camera the cfg files give (converted by ``hawkeye.interop``: it only sets the expected
shuttle size and the play volume), and OpenCV's MOG2 followed by the same connected
components. The full run scores 300 frames (2.5 s) of every rally and camera. All run at
half resolution (1024x768; the shuttle is ~6-12 px there). ms/frame is detection only; the
machine is shared, so timings are indicative.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from hawkeye.detection import DetectorConfig, ShuttleDetector, mog2_detector
from hawkeye.records import Detections
from hawkeye.video import open_video

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "nycu-cv2024-badminton-2cam"
SWAPPED_CSV_RALLY = "2024-12-19_11-46-46"
MATCH_PX = 8.0
WARMUP_FRAMES = 60  # the background is being learnt: not scored
DOWNSCALE = 2
QUICK_RALLIES = ("2024-12-19_11-46-04", "2024-12-19_11-47-21")
QUICK_FRAMES = (200, 500)  # frames scored in --quick (after the warm-up before them)
FULL_FRAMES = (WARMUP_FRAMES, WARMUP_FRAMES + 300)  # 2.5 s of every rally (2 h on 2 cores else)


def labels_for(rally_dir: Path, camera: int) -> pd.DataFrame:
    """The label table of ``CameraReader_<camera>.mp4``, indexed by frame."""
    csv = 3 - camera if rally_dir.name == SWAPPED_CSV_RALLY else camera
    df = pd.read_csv(rally_dir / f"CameraReader_{csv}.csv")
    return df.set_index("Frame")


class ConstantVelocityChooser:
    """Picks at most one candidate per frame: the one nearest the position predicted from
    the last two choices (constant velocity in the image), within a gate that grows with
    the frames since the last choice. With no track, the brightest candidate that moved a
    plausible distance from a candidate of the previous frame starts one. A track that has
    not moved for ``static_frames`` (a flickering edge) is dropped."""

    def __init__(self, gate_px: float = 25.0, max_gap: int = 6,
                 start_px: tuple[float, float] = (2.0, 80.0), static_frames: int = 12) -> None:
        self.gate_px, self.max_gap, self.start_px = gate_px, max_gap, start_px
        self.static_frames = static_frames
        self.history: list[tuple[int, np.ndarray]] = []
        self.previous: np.ndarray = np.zeros((0, 2))

    def choose(self, frame: int, uv: np.ndarray, brightness: np.ndarray) -> np.ndarray | None:
        pick = self._pick(frame, uv, brightness)
        self.previous = uv
        if pick is not None:
            self.history = (self.history + [(frame, pick)])[-self.static_frames:]
            if self._static():
                self.history = []
        return pick

    def _static(self) -> bool:
        if len(self.history) < self.static_frames:
            return False
        (f0, p0), (f1, p1) = self.history[0], self.history[-1]
        return float(np.hypot(*(p1 - p0))) < 0.5 * (f1 - f0)

    def _pick(self, frame: int, uv: np.ndarray, brightness: np.ndarray) -> np.ndarray | None:
        if len(uv) == 0:
            return None
        if self.history and frame - self.history[-1][0] <= self.max_gap:
            f1, p1 = self.history[-1]
            vel = np.zeros(2)
            if len(self.history) >= 2:
                f0, p0 = self.history[-2]
                vel = (p1 - p0) / max(f1 - f0, 1)
            gap = frame - f1
            d = np.hypot(*(uv - (p1 + vel * gap)).T)
            if d.min() <= self.gate_px * gap:
                return uv[int(d.argmin())]
        self.history = []
        if len(self.previous) == 0:
            return None
        d = np.hypot(*(uv[:, None, :] - self.previous[None, :, :]).transpose(2, 0, 1))
        moved = d.min(axis=1)
        ok = np.flatnonzero((moved >= self.start_px[0]) & (moved <= self.start_px[1]))
        if len(ok) == 0:
            return None
        return uv[int(ok[np.argmax(brightness[ok])])]


@dataclass
class Score:
    """Running counts for one detector on one camera of one rally."""

    frames: int = 0
    visible: int = 0
    hits: int = 0
    candidates: int = 0
    true_candidates: int = 0
    chosen: int = 0
    chosen_true: int = 0
    chosen_hit_visible: int = 0
    seconds: float = 0.0
    chooser: ConstantVelocityChooser = field(default_factory=ConstantVelocityChooser)

    def add(self, det: Detections, frame: int, label: pd.Series | None) -> None:
        choice = self.chooser.choose(frame, det.uv_px, det.brightness)
        if label is None:
            return
        self.frames += 1
        self.candidates += len(det)
        visible = bool(label.Visibility == 1)
        truth = np.array([label.X, label.Y], float)
        close = np.zeros(len(det), bool)
        if visible:
            close = np.hypot(*(det.uv_px - truth).T) <= MATCH_PX
        self.true_candidates += int(close.sum())
        if visible:
            self.visible += 1
            self.hits += int(close.any())
        if choice is not None:
            self.chosen += 1
            right = visible and float(np.hypot(*(choice - truth))) <= MATCH_PX
            self.chosen_true += int(right)
            self.chosen_hit_visible += int(right)

    def row(self) -> dict:
        def ratio(a: int, b: int) -> float:
            return a / b if b else float("nan")

        return {
            "frames": self.frames, "visible": self.visible,
            "recall": ratio(self.hits, self.visible),
            "precision": ratio(self.true_candidates, self.candidates),
            "cand_per_frame": ratio(self.candidates, self.frames),
            "top1_precision": ratio(self.chosen_true, self.chosen),
            "top1_recall": ratio(self.chosen_hit_visible, self.visible),
            "ms_per_frame": 1000.0 * ratio(self.seconds, self.frames + WARMUP_FRAMES),
        }


def make_detectors(rally_dir: Path, camera: int, fps: float, with_cfg: bool) -> dict:
    from hawkeye.interop import read_nycu_cfg

    config = DetectorConfig(downscale=DOWNSCALE)
    detectors = {"ours": ShuttleDetector(None, fps, config)}
    if with_cfg:
        cfg_camera = read_nycu_cfg(rally_dir / f"CameraReader_{camera}.cfg").camera
        detectors["ours+cfg camera"] = ShuttleDetector(cfg_camera, fps, config)
    # MOG2 at the same resolution; areas are full-resolution px (a shuttle ~ 30-400 px)
    detectors["MOG2"] = mog2_detector(fps, downscale=DOWNSCALE, min_area_px=8, max_area_px=4000)
    return detectors


def run_camera(rally_dir: Path, camera: int, frames: tuple[int, int] | None,
               with_cfg: bool = True) -> list[dict]:
    """Score every detector on one video; ``frames`` = (first, last) scored frames."""
    labels = labels_for(rally_dir, camera)
    stream = open_video(rally_dir / f"CameraReader_{camera}.mp4")
    first, last = frames if frames is not None else (WARMUP_FRAMES, 10**9)
    start = max(first - WARMUP_FRAMES, 0)
    detectors = make_detectors(rally_dir, camera, stream.fps, with_cfg)
    scores = {name: Score() for name in detectors}
    decode_s, t = 0.0, time.perf_counter()
    with stream:
        for i, frame in stream:
            decode_s += time.perf_counter() - t
            if i > last:
                break
            if i >= start:
                label = labels.loc[i] if i >= first and i in labels.index else None
                for name, det in detectors.items():
                    t0 = time.perf_counter()
                    out = det.detect(frame, i)
                    scores[name].seconds += time.perf_counter() - t0
                    scores[name].add(out, i, label)
            t = time.perf_counter()
    rows = []
    for name, score in scores.items():
        row = {"rally": rally_dir.name[-8:], "camera": camera, "detector": name}
        row.update(score.row())
        row["decode_ms"] = 1000.0 * decode_s / max(stream.frames_read, 1)
        rows.append(row)
    return rows


def run(quick: bool = False) -> None:
    if not DATA.is_dir():
        print(f"detection bench: data folder not found: {DATA}")
        return
    rallies = sorted(p for p in DATA.iterdir() if p.is_dir())
    if quick:
        rallies = [p for p in rallies if p.name in QUICK_RALLIES]
    rows = []
    for rally_dir in rallies:
        for camera in (1, 2):
            new = run_camera(rally_dir, camera, QUICK_FRAMES if quick else FULL_FRAMES,
                             with_cfg=quick)
            rows.extend(new)
            print(pd.DataFrame(new).to_string(index=False, float_format="%.3f"), flush=True)
    table = pd.DataFrame(rows)
    print("\nPer rally and camera (match within 8 px of the label):")
    print(table.to_string(index=False, float_format="%.3f"))
    print("\nAll rallies (frame-weighted):")
    print(summary(table).to_string(float_format="%.3f"))


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """Pooled figures per detector, weighted by visible frames / frames."""
    out = {}
    for name, g in table.groupby("detector", sort=False):
        vis, fr = g.visible, g.frames
        cand = g.cand_per_frame * fr
        out[name] = {
            "recall": float((g.recall * vis).sum() / vis.sum()),
            "precision": float((g.precision * cand).sum() / cand.sum()),
            "cand_per_frame": float(cand.sum() / fr.sum()),
            "top1_precision": float(np.nanmean(g.top1_precision)),
            "top1_recall": float((g.top1_recall * vis).sum() / vis.sum()),
            "ms_per_frame": float((g.ms_per_frame * fr).sum() / fr.sum()),
        }
    return pd.DataFrame(out).T
