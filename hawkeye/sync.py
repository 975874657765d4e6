"""Estimate the frame offset between the two streams from the shuttle's motion.

For a candidate offset k, left frame i is paired with right frame i + k, and each pair
of frames scores the smallest symmetric epipolar distance between their candidates
(undistorted pixels, Hartley-Zisserman 11.4.3). The offset whose pairs agree best (the
smallest sum of distances truncated at a threshold, MSAC) wins. The sub-frame
remainder comes from interpolating the right candidate between frames i + k and
i + k + 1 (the shuttle moves nearly linearly over 1/120 s) and minimising the same score
over the fraction. Only the moving shuttle tells time, so candidates that stay put
(lines, a shuttle lying still) carry no information and are dropped first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hawkeye.camera import CameraModel, epipolar_distance_px, fundamental_matrix
from hawkeye.errors import InputError
from hawkeye.records import Detections


@dataclass(frozen=True)
class SyncConfig:
    max_offset_frames: int = 60
    inlier_px: float = 3.0
    # a candidate must be at least min_motion_px from every candidate of the frames this
    # many before it: lines and lamps stay put, a slow or far shuttle moves less than
    # 1.5 px a frame (against the frame just before, such a shuttle was dropped and only
    # clutter was left in its frames: on a 640x360 clip the right offset beat the next
    # by 0.1 % of the cost, with these lags by 12 %)
    min_motion_px: float = 1.5
    motion_lag_frames: tuple[int, ...] = (4, 5, 6)


@dataclass(frozen=True)
class SyncResult:
    """ok, reason; offset_frames (int) and remainder_frames in [-0.5, 0.5]; per offset the
    count of frames agreeing (scores: (2K+1,)) and the frames used."""

    ok: bool
    reason: str
    offset_frames: int
    remainder_frames: float
    offsets: np.ndarray
    scores: np.ndarray
    median_epipolar_px: float


def _by_frame(det: Detections, cam: CameraModel) -> dict[int, np.ndarray]:
    """Undistorted candidate pixels grouped by frame."""
    uv = cam.undistort(det.uv_px) if len(det) else np.zeros((0, 2))
    out: dict[int, list] = {}
    for f, p in zip(det.frame.astype(int), uv, strict=True):
        out.setdefault(int(f), []).append(p)
    return {f: np.array(v) for f, v in out.items()}


def _moving(frames: dict[int, np.ndarray], min_motion_px: float,
            lags: tuple[int, ...]) -> dict[int, np.ndarray]:
    """Keep the candidates at least ``min_motion_px`` from every candidate of the frames
    ``lags`` before (all of a frame's when none of those frames has one)."""
    kept = {}
    for f, pts in frames.items():
        earlier = [frames[f - j] for j in lags if f - j in frames]
        if not earlier:
            kept[f] = pts
            continue
        prev = np.vstack(earlier)
        d = np.linalg.norm(pts[:, None, :] - prev[None, :, :], axis=2).min(axis=1)
        if np.any(d >= min_motion_px):
            kept[f] = pts[d >= min_motion_px]
    return kept


def _min_distance(F: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return float(epipolar_distance_px(F, a[ia.ravel()], b[ib.ravel()]).min())


def _score(F, left, right, k: int, inlier_px: float) -> tuple[int, float, float]:
    """Frames agreeing, median distance, and the truncated cost (MSAC, Torr & Zisserman
    2000): sum over left frames of min(d, inlier_px), a frame without a partner costing
    inlier_px. The cost sees an inlier get closer, which a count does not: when the
    shuttle flies towards a camera it moves along the epipolar lines and neighbouring
    offsets all count nearly the same frames below the threshold."""
    d = [_min_distance(F, pts, right[f + k]) for f, pts in left.items() if f + k in right]
    if not d:
        return 0, np.inf, inlier_px * len(left)
    d = np.array(d)
    cost = float(np.minimum(d, inlier_px).sum() + inlier_px * (len(left) - len(d)))
    return int(np.count_nonzero(d < inlier_px)), float(np.median(d)), cost


def _nearest_each(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), 2): for each point of a, the nearest point of b (image distance)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return b[np.argmin(d, axis=1)]


def _remainder(F, left, right, k: int, inlier_px: float) -> float:
    """The fraction in [-0.5, 0.5] that minimises the interpolated epipolar distances: each
    right candidate of frame i + k moves towards its nearest candidate of the frame before
    or after (several candidates a frame are normal; the left point's best partner among
    them counts), over the left frames whose best partner at the whole offset agrees."""
    fractions = np.linspace(-0.5, 0.5, 41)
    totals = np.zeros(len(fractions))
    for f, pts in left.items():
        before, a, b = (right.get(f + k + j) for j in (-1, 0, 1))
        if before is None or a is None or b is None or _min_distance(F, pts, a) >= inlier_px:
            continue
        back, ahead = _nearest_each(a, before), _nearest_each(a, b)
        for j, frac in enumerate(fractions):
            q = a + frac * (ahead - a) if frac >= 0 else a + frac * (a - back)
            totals[j] += min(_min_distance(F, pts, q), inlier_px)
    return float(fractions[np.argmin(totals)]) if totals.any() else 0.0


def estimate_offset(
    det_left: Detections,
    det_right: Detections,
    cams: dict[str, CameraModel],
    config: SyncConfig = SyncConfig(),
) -> SyncResult:
    """``right_offset_frames``: right frame i + offset shows the instant of left frame i.

    det_left, det_right : candidates per frame in each stream's own frame numbers.
    """
    F = fundamental_matrix(cams["left"], cams["right"])
    left = _moving(_by_frame(det_left, cams["left"]), config.min_motion_px,
                   config.motion_lag_frames)
    right = _moving(_by_frame(det_right, cams["right"]), config.min_motion_px,
                    config.motion_lag_frames)
    offsets = np.arange(-config.max_offset_frames, config.max_offset_frames + 1)
    if len(left) < 10 or len(right) < 10:
        return SyncResult(False, "fewer than 10 frames with a moving candidate in a stream",
                          0, 0.0, offsets, np.zeros(len(offsets)), np.nan)
    results = [_score(F, left, right, int(k), config.inlier_px) for k in offsets]
    counts = np.array([c for c, _, _ in results])
    medians = np.array([m for _, m, _ in results])
    best = int(np.argmin([cost for _, _, cost in results]))
    k = int(offsets[best])
    if counts[best] < 5:
        return SyncResult(False, "no offset makes the two streams' candidates agree",
                          k, 0.0, offsets, counts, float(medians[best]))
    frac = _remainder(F, left, right, k, config.inlier_px)
    return SyncResult(True, "", k, frac, offsets, counts, float(medians[best]))


def sync_match(
    match_path: str | Path,
    max_frames: int | None = 600,
    config: SyncConfig = SyncConfig(),
    detection: object | None = None,
) -> SyncResult:
    """Run the shuttle detector over both streams of a match and estimate the offset.

    Both streams are read from their first frame (the offset in match.json is ignored: it
    is what is being measured), at most ``max_frames`` frames each (None: to the end).
    ``detection``: a ``hawkeye.detection.DetectorConfig`` (default settings if None). The
    detectors and the epipolar test use the rig's cameras from match.json.
    """
    from hawkeye import detection as det_module
    from hawkeye.video import StereoReader
    from hawkeye.workspace import Match

    match = Match(match_path)
    if not match.path.is_dir():
        raise InputError(match.path, "match folder not found")
    cams = match.read_cameras()
    det_cfg = detection or det_module.DetectorConfig()
    parts: dict[str, list[Detections]] = {"left": [], "right": []}
    with StereoReader(match.video_path("left"), match.video_path("right"), 0) as reader:
        detectors = {k: det_module.ShuttleDetector(cams[k], reader.fps, det_cfg) for k in cams}
        for i, left_frame, right_frame in reader:
            parts["left"].append(detectors["left"].detect(left_frame, i))
            parts["right"].append(detectors["right"].detect(right_frame, i))
            if max_frames is not None and i + 1 >= max_frames:
                break
    return estimate_offset(Detections.concat(parts["left"]), Detections.concat(parts["right"]),
                           cams, config)


def whole_offset_frames(result: SyncResult) -> int:
    """The whole-frame offset nearest the estimate (offset + sub-frame remainder)."""
    return int(np.floor(result.offset_frames + result.remainder_frames + 0.5))


def write_offset_line(match_path: str | Path, max_frames: int | None, write: bool) -> str:
    """``hawkeye sync``: estimate the offset, optionally store it in match.json (whole
    frames: the reader pairs whole frames), and return the line to print."""
    from hawkeye.workspace import Match

    r = sync_match(match_path, max_frames)
    if not r.ok:
        raise InputError(Match(match_path).match_json_path, f"no offset found: {r.reason}")
    line = (f"right_offset_frames: offset {whole_offset_frames(r)} (best {r.offset_frames}"
            f" {r.remainder_frames:+.2f}), {int(r.scores.max())} frames agree, median"
            f" epipolar {r.median_epipolar_px:.2f} px")
    if write:
        match = Match(match_path)
        info = match.read_info()
        match.write_info(info.rig_cameras_path, info.discipline, whole_offset_frames(r))
        line += f"; written to {match.match_json_path}"
    return line
