"""``hawkeye bench tracking``: stereo matching + 3D tracking figures.

Two parts. (1) End to end from video (when ``hawkeye.simulate.simulate_workspace`` and
``hawkeye.detection`` are available): simulated matches of both rig layouts, detector ->
stereo -> tracker, scored against ``truth/``. (2) Synthetic detections (always): flights of
``hawkeye.flight`` projected through ``simulate.make_rig`` cameras with pixel noise, dropouts,
occlusions and clutter; this isolates stereo + tracking from the detector.

The synthetic generators below are also used by the tests.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace

import numpy as np

from hawkeye import flight
from hawkeye.camera import CameraModel
from hawkeye.records import Detections
from hawkeye.stereo import blob_points, cork_from_blob

# --- synthetic matches ---------------------------------------------------------------------------

SHOT_TYPES = {  # (speed m/s, elevation deg) ranges off the racket
    "serve_low": ((7.0, 9.0), (12.0, 22.0)),
    "serve_high": ((20.0, 26.0), (50.0, 60.0)),
    "clear": ((22.0, 32.0), (38.0, 52.0)),
    "smash": ((40.0, 75.0), (-16.0, -6.0)),
    "drop": ((8.0, 12.0), (0.0, 18.0)),
    "drive": ((16.0, 24.0), (0.0, 8.0)),
}


@dataclass(frozen=True)
class SyntheticMatch:
    """Truth of a synthetic match, per left-stream frame.

    frame : (N,) frames where the shuttle exists.  xyz_m : (N, 3) blob centroid.
    rally : (N,) 1-based.  still : (N,) bool, lying on the floor.
    hits : (H, 5) rows [rally, shot, hit frame (fractional), x, y ... ] as (rally, shot,
    frame, xyz) tuples.  n_frames : length of the stream.  fps : frame rate.
    """

    frame: np.ndarray
    xyz_m: np.ndarray
    rally: np.ndarray
    still: np.ndarray
    hits: list
    n_frames: int
    fps: float


def _launch(rng, p: np.ndarray, shot: str, toward_y: float) -> np.ndarray:
    (s0, s1), (e0, e1) = SHOT_TYPES[shot]
    speed, elev = rng.uniform(s0, s1), np.deg2rad(rng.uniform(e0, e1))
    target = np.array([rng.uniform(-2.4, 2.4), toward_y * rng.uniform(2.5, 6.3)])
    d = (target - p[:2]) / np.linalg.norm(target - p[:2])
    return speed * np.array([d[0] * np.cos(elev), d[1] * np.cos(elev), np.sin(elev)])


def _rally_flights(rng, max_shots: int):
    """[(t_start s, p0, v0, duration s)] of one rally; the last flight lands."""
    side = rng.choice([-1.0, 1.0])
    p = np.array([rng.uniform(-1.5, 1.5), side * rng.uniform(2.3, 3.5), rng.uniform(0.9, 1.15)])
    out, t = [], 0.0
    shot = str(rng.choice(["serve_low", "serve_high"]))
    for k in range(max_shots):
        v = _launch(rng, p, shot, -np.sign(p[1]))
        ts, ps, _, t_land = flight.integrate_until_floor(p, v, step_s=4e-3)
        last = k == max_shots - 1
        ok = (ps[:, 2] > 0.6) & (ps[:, 2] < 2.9) & (np.sign(ps[:, 1]) != np.sign(p[1])) & (
            np.abs(ps[:, 1]) > 1.2) & (ts > 0.3) & (np.diff(ps[:, 2], prepend=ps[0, 2]) < 0)
        if last or not ok.any():
            out.append((t, p, v, t_land))
            return out
        i = int(rng.choice(np.flatnonzero(ok)))
        t_hit = ts[i] + rng.uniform(0, 4e-3)  # hits fall between frames
        out.append((t, p, v, t_hit))
        p = flight.integrate(p, v, [t_hit], max_step_s=4e-3)[0][0]
        t += t_hit
        shot = str(rng.choice(["smash", "clear", "drop", "drive"] if p[2] > 2.0 else
                              ["clear", "drop", "drive"]))
    return out


def synthetic_match(
    rng: np.random.Generator, fps: float = 60.0, rallies: int = 3, max_shots: int = 6
) -> SyntheticMatch:
    """Rallies of drag flights (serve, clears, smashes, drops, drives, landing), each followed
    by the shuttle lying still on the floor for ~1 s and a pause with no shuttle.
    The blob centroid is the cork centre shifted back by ``flight.blob_offset_m()``."""
    offset = flight.blob_offset_m()
    frames, xyz, rally_of, still, hits = [], [], [], [], []
    t_now = rng.uniform(0.3, 0.6)
    for r in range(1, rallies + 1):
        for s, (t0, p0, v0, dur) in enumerate(_rally_flights(rng, max_shots), start=1):
            hits.append((r, s, (t_now + t0) * fps, p0 - offset * v0 / np.linalg.norm(v0)))
            f = np.arange(np.ceil((t_now + t0) * fps), np.floor((t_now + t0 + dur) * fps) + 1)
            f = f[(f / fps > t_now + t0) & (f / fps < t_now + t0 + dur)]
            pos, vel = flight.integrate(p0, v0, f / fps - t_now - t0, max_step_s=4e-3)
            frames.append(f)
            xyz.append(pos - offset * vel / np.linalg.norm(vel, axis=1, keepdims=True))
            rally_of.append(np.full(len(f), r))
            still.append(np.zeros(len(f), bool))
            end = t_now + t0 + dur
        rest = flight.integrate(p0, v0, [dur], max_step_s=4e-3)[0][0]
        f = np.arange(np.floor(end * fps) + 1, np.floor((end + rng.uniform(0.9, 1.4)) * fps))
        frames.append(f)
        xyz.append(np.tile(rest * [1, 1, 0] + [0, 0, 0.02], (len(f), 1)))
        rally_of.append(np.full(len(f), r))
        still.append(np.ones(len(f), bool))
        t_now = f[-1] / fps + rng.uniform(0.6, 1.2)
    n_frames = int(np.ceil(t_now * fps))
    return SyntheticMatch(np.concatenate(frames).astype(int), np.vstack(xyz),
                          np.concatenate(rally_of), np.concatenate(still), hits, n_frames, fps)


def _det(frame: np.ndarray, uv: np.ndarray, area_px: np.ndarray) -> Detections:
    z = np.ones(len(frame))
    return Detections(np.asarray(frame, int), uv, area_px, z, 0 * z, 30 * z)


def _area_px(cam: CameraModel, xyz_m: np.ndarray, size_m: float) -> np.ndarray:
    """Blob area (pixels) of a disc of size_m at the court points (clutter: any size)."""
    return np.pi / 4 * (size_m * cam.f_px / np.maximum(cam.depth_m(xyz_m), 0.1)) ** 2


def synthetic_detections(
    cams: dict[str, CameraModel],
    truth: SyntheticMatch,
    rng: np.random.Generator,
    noise_px: float = 0.4,
    dropout: float = 0.02,
    occlusions_per_s: float = 0.3,
    clutter_per_frame: float = 2.0,
    ghosts_per_frame: float = 0.3,
) -> tuple[dict[str, Detections], np.ndarray]:
    """Per-camera detections of a synthetic match and (N,) bool "shuttle detected in both".

    noise_px : centroid noise.  dropout : chance a camera misses the shuttle in a frame.
    occlusions_per_s : occlusions (3-12 frames, one camera) per second.
    clutter_per_frame : random false blobs per image per frame (Poisson).
    ghosts_per_frame : false right-image blobs on the epipolar line of the true left shuttle
    (a wrong depth) per frame, plus as many epipolar-consistent random 3D false points.
    """
    out, seen = {}, {}
    n = len(truth.frame)
    for name, cam in cams.items():
        uv = cam.project(truth.xyz_m) + rng.normal(0, noise_px, (n, 2))
        vis = cam.in_image(uv, 2.0) & (rng.random(n) > dropout)
        for _ in range(rng.poisson(occlusions_per_s * truth.n_frames / truth.fps)):
            f0 = rng.integers(0, truth.n_frames)
            vis &= ~((truth.frame >= f0) & (truth.frame < f0 + rng.integers(3, 13)))
        size = 0.08 * rng.uniform(0.8, 1.25, n)
        parts = [(truth.frame[vis], uv[vis], _area_px(cam, truth.xyz_m[vis], 1.0) * size[vis]**2)]
        k = rng.poisson(clutter_per_frame * truth.n_frames)
        w, h = cam.image_size
        parts.append((rng.integers(0, truth.n_frames, k),
                      rng.uniform([0, 0], [w - 1, h - 1], (k, 2)),
                      np.exp(rng.uniform(np.log(2), np.log(400), k))))  # any size
        out[name], seen[name] = parts, vis
    k = rng.poisson(ghosts_per_frame * truth.n_frames)  # consistent 3D false points
    f = rng.integers(0, truth.n_frames, k)
    xyz = rng.uniform([-3.5, -7.5, 0.0], [3.5, 7.5, 4.0], (k, 3))
    for name, cam in cams.items():
        out[name].append((f, cam.project(xyz) + rng.normal(0, noise_px, (k, 2)),
                          _area_px(cam, xyz, 0.08)))  # shuttle-sized, the hardest case
    k = rng.poisson(ghosts_per_frame * n)  # right ghosts on the true shuttle's left ray
    idx = rng.integers(0, n, k)
    left, right = cams["left"], cams["right"]
    ray = left.rays(left.project(truth.xyz_m[idx]))
    depth = np.linalg.norm(truth.xyz_m[idx] - left.centre_m, axis=1)
    ghost = left.centre_m + ray * (depth * rng.uniform(0.6, 1.4, k))[:, None]
    uv = right.project(ghost)
    okg = right.in_image(uv)
    out["right"].append((truth.frame[idx][okg], uv[okg], _area_px(right, ghost[okg], 0.08)))
    dets = {}
    for name, parts in out.items():
        fr = np.concatenate([p[0] for p in parts])
        uv = np.vstack([p[1] for p in parts])
        area = np.concatenate([p[2] for p in parts])
        order = np.argsort(fr, kind="stable")
        dets[name] = _det(fr[order], uv[order], area[order])
    return dets, seen["left"] & seen["right"]


# --- scoring ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scores:
    """Figures of one run (shares in [0, 1], errors in metres)."""

    both_visible_frames: int
    stereo_recall: float  # both-visible frames with some 3D candidate near the truth
    track_recall: float  # both-visible frames whose track row uses a point near the truth
    false_point_share: float  # track's measured points farther than false_m from the truth
    rms_error_m: float  # measured points used by the track vs truth (true ones only)
    hits_within_1_frame: float  # truth hits (serves included) matched within one frame
    rally_hits_within_1_frame: float  # the same without serves
    rallies_true: int
    rallies_found: int


def score(truth_frame, truth_xyz, both_visible, hits, n_rallies, points, result,
          false_m: float = 0.10, rms_frames=None) -> Scores:
    """Compare 3D candidates and a TrackingResult with the truth (blob centroids).

    rms_frames : frames whose points enter the RMS error (default: all truth frames)."""
    pos = {int(f): x for f, x in zip(truth_frame, truth_xyz, strict=True)}
    vis_frames = set(int(f) for f in np.asarray(truth_frame)[both_visible])

    def err(frames, xyz):
        return np.array([np.linalg.norm(x - pos[int(f)]) if int(f) in pos else np.inf
                         for f, x in zip(frames, xyz, strict=True)])

    e_pts = err(points.frame, points.xyz_m)
    stereo_ok = {int(f) for f, e in zip(points.frame, e_pts, strict=True) if e <= false_m}
    tr = result.track
    m = tr.measured
    e_tr = err(tr.frame[m], tr.xyz_meas_m[m])
    track_ok = {int(f) for f, e in zip(tr.frame[m], e_tr, strict=True) if e <= false_m}
    in_rms = np.ones(len(e_tr), bool) if rms_frames is None else np.isin(tr.frame[m], rms_frames)
    good = e_tr[(e_tr <= false_m) & in_rms]
    found = np.asarray(result.shots.hit_frame, float)

    def hit_share(rows):
        if not rows:
            return float("nan")
        ok = [len(found) and np.min(np.abs(found - h[2])) <= 1.0 for h in rows]
        return float(np.mean(ok))

    nv = max(len(vis_frames), 1)
    return Scores(
        both_visible_frames=len(vis_frames),
        stereo_recall=len(vis_frames & stereo_ok) / nv,
        track_recall=len(vis_frames & track_ok) / nv,
        false_point_share=float(np.mean(e_tr > false_m)) if len(e_tr) else float("nan"),
        rms_error_m=float(np.sqrt(np.mean(good**2))) if len(good) else float("nan"),
        hits_within_1_frame=hit_share(hits),
        rally_hits_within_1_frame=hit_share([h for h in hits if h[1] > 1]),
        rallies_true=n_rallies,
        rallies_found=len(set(result.shots.rally.tolist())),
    )


# --- end to end from video -------------------------------------------------------------------


@dataclass(frozen=True)
class VideoTruth:
    """Truth of a simulated match, per left frame in flight: the cork centre and the blob
    centroid a perfect detector triangulates (``stereo.blob_points``: each camera's picture
    centroid, behind the cork by ``flight.silhouette_offset_m`` of its view angle).
    both_visible: the cork projects inside both images and the shuttle is at least half
    unhidden in both (the simulator's truth/visible_*.csv, where present)."""

    frame: np.ndarray
    cork_m: np.ndarray
    centroid_m: np.ndarray
    both_visible: np.ndarray
    hits: list
    rallies: int
    landings: np.ndarray  # (R, 3) [frame, x, y]
    side_centroid_m: np.ndarray  # cork - flight.blob_offset_m() along the flight (any view)


def read_video_truth(match, cams: dict[str, CameraModel]) -> VideoTruth:
    """Truth tables of a simulated match folder (``hawkeye.workspace.Match``)."""
    import pandas as pd

    traj = pd.read_csv(match.truth_path("trajectory.csv"))
    shots = pd.read_csv(match.truth_path("shots.csv"))
    land = pd.read_csv(match.truth_path("landings.csv"))
    cork = traj[["x", "y", "z"]].to_numpy(float)
    vel = np.zeros_like(cork)
    for _, idx in traj.groupby(["rally", "shot"]).indices.items():
        if len(idx) >= 2:
            vel[idx] = np.gradient(cork[idx], traj["frame"].to_numpy(float)[idx], axis=0)
    unit = vel / np.maximum(np.linalg.norm(vel, axis=1, keepdims=True), 1e-9)
    # what a perfect detector triangulates: each camera's picture centroid sits further back
    # along the flight the more the camera looks along it (flight.silhouette_offset_m)
    centroid = blob_points(cams, cork, unit)
    vis = np.ones(len(cork), bool)
    for cam in cams.values():
        vis &= cam.in_image(cam.project(cork), 2.0)
    vis &= _unhidden(match, traj["frame"].to_numpy(int))
    hits = [(int(r.rally), int(r.shot), float(r.hit_frame), None) for r in shots.itertuples()]
    landings = land[["frame", "x_m", "y_m"]].to_numpy(float)
    return VideoTruth(traj["frame"].to_numpy(int), cork, centroid, vis, hits,
                      int(land["rally"].nunique()), landings,
                      cork - flight.blob_offset_m() * unit)


VISIBLE_SHARE = 0.5  # a shuttle at least half unhidden counts as visible


def _unhidden(match, frames: np.ndarray) -> np.ndarray:
    """(N,) bool: at these left-stream frames the shuttle is at least VISIBLE_SHARE unhidden
    in both cameras (players, the net's mesh), from the simulator's truth/visible_*.csv;
    all True for a match simulated before those files existed."""
    import pandas as pd

    offset = int(round(match.read_info().right_offset_frames))
    out = np.ones(len(frames), bool)
    for name, shift in (("left", 0), ("right", offset)):
        path = match.truth_path(f"visible_{name}.csv")
        if not path.exists():
            continue
        share = pd.read_csv(path)["visible"].to_numpy(float)
        idx = frames + shift
        ok = (idx >= 0) & (idx < len(share))
        seen = np.zeros(len(frames), bool)
        seen[ok] = np.nan_to_num(share[idx[ok]]) >= VISIBLE_SHARE
        out &= seen
    return out


def _truth_with_rest(truth: VideoTruth, n_frames: int):
    """Frames and centroids including the shuttle lying at its landing spot after a rally
    (the truth trajectory stops at the landing) until the next rally's first frame."""
    frames, xyz = [truth.frame], [truth.centroid_m]
    starts = [truth.frame[truth.frame > f].min() if np.any(truth.frame > f) else n_frames
              for f in truth.landings[:, 0]]
    for (f_land, x, y), end in zip(truth.landings, starts, strict=True):
        f = np.arange(int(np.ceil(f_land)), int(end))
        frames.append(f)
        xyz.append(np.tile([x, y, flight.SHUTTLE.cork_radius_m + 0.01], (len(f), 1)))
    return np.concatenate(frames), np.vstack(xyz)


def _detect_video(match, cams):
    """Both detectors over the match videos: {name: {"left": Detections, "right": ...}},
    per-frame detection milliseconds (both cameras), frame count, fps. Ours sees the grey
    frames ``hawkeye process`` reads (the pipeline's default decoder); MOG2, OpenCV's BGR
    frames, as a user of OpenCV would feed it."""
    from hawkeye import detection, video
    from hawkeye.pipeline import PipelineConfig

    info = match.read_info()
    offset = int(round(info.right_offset_frames))
    reader = video.StereoReader(match.video_path("left"), match.video_path("right"), offset)
    decoder = PipelineConfig().decoder
    # OpenCV's grey is the BGR frames made grey; another decoder's is read on its own
    greys = None if decoder == "opencv" else _paired_grey(match, reader.first_left, offset,
                                                          decoder)
    out = {"hawkeye": {"left": [], "right": []}, "mog2": {"left": [], "right": []}}
    ms = {"hawkeye": 0.0, "mog2": 0.0}
    n = 0
    with reader:
        fps = reader.fps
        ours = {k: detection.ShuttleDetector(cams[k], fps, detection.DetectorConfig())
                for k in ("left", "right")}
        mog = {k: detection.mog2_detector(fps) for k in ("left", "right")}
        for i, left, right in reader:
            if greys is None:
                j, grey_left, grey_right = i, video.reduce_grey(left), video.reduce_grey(right)
            else:  # the streams may end a frame apart: the shorter ends the pairs
                j, grey_left, grey_right = next(greys, (None, None, None))
                if j is None:
                    break
            if i != j:
                raise RuntimeError(f"grey frame {j} read beside BGR frame {i}")
            for name, dets, a, b in (("hawkeye", ours, grey_left, grey_right),
                                     ("mog2", mog, left, right)):
                t0 = time.perf_counter()
                out[name]["left"].append(dets["left"].detect(a, i))
                out[name]["right"].append(dets["right"].detect(b, i))
                ms[name] += 1000 * (time.perf_counter() - t0)
            n += 1
    dets = {name: {k: Detections.concat(v) for k, v in d.items()} for name, d in out.items()}
    return dets, {k: v / max(n, 1) for k, v in ms.items()}, n, fps


def _paired_grey(match, first_left: int, offset: int, decoder: str):
    """(left index, left grey, right grey) at full resolution from ``decoder``, paired as
    ``video.StereoReader`` pairs the BGR frames (right frame = left frame + offset)."""
    from hawkeye.video import open_video

    left = open_video(match.video_path("left")).grey_frames(first_left, 1, decoder=decoder)
    right = open_video(match.video_path("right")).grey_frames(first_left + offset, 1,
                                                              decoder=decoder)
    for (i, a), (_, b) in zip(left, right, strict=False):  # the shorter stream ends it
        yield i, a, b


def _cameras_for(match, rig_dir, echo) -> dict[str, CameraModel]:
    """Calibrated cameras: the floor landmarks from the court lines in the match's videos
    (started from the simulated clicks, whose net posts are kept), then Tsai; else the truth."""
    from hawkeye.workspace import Rig, read_cameras

    try:
        from hawkeye import calibration
        from hawkeye.landmarks import landmarks_from_match

        found = landmarks_from_match(rig_dir, match.path)
        cams = calibration.calibrate_rig(Rig(rig_dir)).cameras
        n = "/".join(str(len(r.landmarks.names)) for r in found.values())
        echo(f"  cameras: calibrated (hawkeye.calibration) from {n} landmarks, the floor ones "
             "from the court lines in the videos, the net posts clicked")
        return cams
    except Exception as e:  # noqa: BLE001 - any failure falls back to the truth, said aloud
        echo(f"  cameras: TRUE cameras from truth/cameras.json (calibration unavailable: {e})")
        return read_cameras(match.truth_path("cameras.json"))


def _score_video(truth: VideoTruth, points, result, n_frames, false_m=0.10):
    frames, xyz = _truth_with_rest(truth, n_frames)
    both = np.zeros(len(frames), bool)
    both[: len(truth.frame)] = truth.both_visible  # flight frames only, not the rest
    return score(frames, xyz, both, truth.hits, truth.rallies, points, result, false_m,
                 rms_frames=truth.frame)


NOT_SHUTTLE_PX = 8.0  # a point whose pixel is farther than this from the shuttle's image


def not_shuttle_share(truth: VideoTruth, true_cams: dict[str, CameraModel], result,
                      n_frames: int, tol_px: float = NOT_SHUTTLE_PX) -> float:
    """Share of the track's measured points that are not the shuttle in both images: in
    some camera the pixel used is more than tol_px from the true blob centroid's image (or
    there is no shuttle then). Unlike a 3D distance this does not count a right pairing whose
    depth is imprecise (a short baseline) as false."""
    m = np.flatnonzero(result.track.measured)
    if not len(m):
        return float("nan")
    return float(np.mean(_off_shuttle(truth, true_cams, result.track, m, n_frames, tol_px)))


def _off_shuttle(truth: VideoTruth, true_cams: dict[str, CameraModel], tr, rows: np.ndarray,
                 n_frames: int, tol_px: float) -> np.ndarray:
    """(len(rows),) bool: in some camera the track row's pixel (where it has one) is more
    than tol_px from the true blob centroid's image, or there is no shuttle then."""
    frames, xyz = _truth_with_rest(truth, n_frames)
    where = {int(f): k for k, f in enumerate(frames)}
    k = np.array([where.get(int(f), -1) for f in tr.frame[rows]])
    far = k < 0
    for cam, uv in ((true_cams["left"], tr.uv_left[rows]), (true_cams["right"], tr.uv_right[rows])):
        d = np.linalg.norm(cam.project(xyz[np.maximum(k, 0)]) - uv, axis=1)
        far |= np.isfinite(uv[:, 0]) & (d > tol_px)
    return far


def on_shuttle_recall(truth: VideoTruth, true_cams: dict[str, CameraModel], result,
                      n_frames: int, tol_px: float = NOT_SHUTTLE_PX) -> float:
    """Share of the both-visible frames whose track row has a triangulated point that is the
    shuttle in both images (each camera's pixel within tol_px of its true image): the recall
    that, like :func:`not_shuttle_share`, does not count a right pairing whose depth is
    imprecise (a short baseline) as a miss."""
    tr = result.track
    m = np.flatnonzero(tr.measured)
    vis = set(truth.frame[truth.both_visible].tolist())
    if not vis:
        return float("nan")
    on = ~_off_shuttle(truth, true_cams, tr, m, n_frames, tol_px)
    return len(vis & set(tr.frame[m[on]].tolist())) / len(vis)


def sightings_off_shuttle(truth: VideoTruth, true_cams: dict[str, CameraModel], result,
                          n_frames: int, tol_px: float = NOT_SHUTTLE_PX) -> tuple[int, float]:
    """The track's single-camera sightings (rows with one camera's pixel and no triangulated
    point): how many, and the share whose pixel is more than tol_px from the shuttle's true
    image in that camera (or that come when there is no shuttle)."""
    tr = result.track
    rows = np.flatnonzero(~tr.measured.astype(bool) & np.isfinite(tr.xyz_meas_m[:, 0]))
    if not len(rows):
        return 0, float("nan")
    return len(rows), float(np.mean(_off_shuttle(truth, true_cams, tr, rows, n_frames, tol_px)))


def observable_hits(truth: VideoTruth, margin_frames: int = 3) -> list:
    """Truth hits with the shuttle in both images for margin_frames after the hit (and, but
    for serves, before it): the others happen out of sight and no tracker can time them."""
    seen = set(truth.frame[truth.both_visible].tolist())
    out = []
    for h in truth.hits:
        after = [int(np.ceil(h[2])) + k for k in range(margin_frames)]
        before = [int(np.floor(h[2])) - k for k in range(margin_frames)] if h[1] > 1 else []
        if all(f in seen for f in after + before):
            out.append(h)
    return out


def _rms_vs_cork(truth: VideoTruth, result, cams: dict[str, CameraModel] | None = None,
                 false_m: float = 0.10) -> float:
    """RMS of the measured points used against the true cork centre: as measured (cams None)
    or moved to the cork as ``hawkeye process`` does (``stereo.cork_from_blob`` with cams and
    the track's velocity). Points farther than false_m from the cork before the move are out."""
    where = {int(f): k for k, f in enumerate(truth.frame)}
    tr = result.track
    rows = np.flatnonzero(tr.measured.astype(bool) & np.isin(tr.frame, truth.frame))
    if not len(rows):
        return float("nan")
    true_cork = truth.cork_m[[where[int(f)] for f in tr.frame[rows]]]
    xyz = tr.xyz_meas_m[rows]
    near = np.linalg.norm(xyz - true_cork, axis=1) <= false_m
    if cams is not None:
        xyz = cork_from_blob(cams, xyz, tr.vel_mps[rows])
    e = np.linalg.norm(xyz - true_cork, axis=1)[near]
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


def _baseline_m(cams: dict[str, CameraModel]) -> float:
    return float(np.linalg.norm(cams["left"].centre_m - cams["right"].centre_m))


def _print_scores(label: str, s: Scores, echo) -> None:
    echo(f"  {label}: both-visible frames {s.both_visible_frames}; 3D point in "
         f"{100 * s.stereo_recall:.1f} % (stereo) / {100 * s.track_recall:.1f} % (track); "
         f"false points {100 * s.false_point_share:.2f} %; RMS {1000 * s.rms_error_m:.1f} mm; "
         f"hits within 1 frame {100 * s.hits_within_1_frame:.0f} % "
         f"(without serves {100 * s.rally_hits_within_1_frame:.0f} %); "
         f"rallies {s.rallies_found}/{s.rallies_true}")


def bench_video(layout: str, quick: bool, workdir, echo=print) -> None:
    """Simulate one match of ``layout``, detect, triangulate, track and print the figures."""
    from pathlib import Path

    from hawkeye.simulate import SimConfig, simulate_workspace
    from hawkeye.workspace import Match

    size = (640, 360) if quick else (1280, 720)
    cfg = SimConfig(rallies=1, seed=1 if layout == "wide" else 2, image_size=size,
                    layout=layout)
    ws = Path(workdir) / f"{layout}_{size[0]}x{size[1]}_r{cfg.rallies}_s{cfg.seed}"
    match_dir = ws / "matches" / "sim"
    t0 = time.perf_counter()
    if not (match_dir / "right.mp4").exists():
        simulate_workspace(ws, cfg, force=True, processes=1 if quick else 2)
    echo(f"{layout} rig, {size[0]}x{size[1]} @ {cfg.fps:g} fps, {cfg.rallies} rallies "
         f"(simulated in {time.perf_counter() - t0:.0f} s, {ws})")
    match = Match(match_dir)
    cams = _cameras_for(match, ws / "calibration" / "sim", echo)
    score_match(match, cams, echo)


def score_match(match, cams: dict[str, CameraModel], echo=print) -> None:
    """Detect (ours and MOG2), triangulate, track and score one simulated match folder."""
    from hawkeye import stereo, tracking
    from hawkeye.workspace import read_cameras

    true_cams = read_cameras(match.truth_path("cameras.json"))
    truth = read_video_truth(match, true_cams)
    dets, ms, n, fps = _detect_video(match, cams)
    for name in ("hawkeye", "mog2"):
        t1 = time.perf_counter()
        pts = stereo.match_frames(cams, dets[name]["left"], dets[name]["right"])
        rays = stereo.detection_rays(cams, dets[name]["left"], dets[name]["right"])
        t2 = time.perf_counter()
        res = tracking.track_points(pts, fps, n, rays=rays)
        t3 = time.perf_counter()
        s = _score_video(truth, pts, res, n)
        _print_scores(f"{name} detector", s, echo)
        if _baseline_m(cams) < 2.0:
            s30 = _score_video(truth, pts, res, n, false_m=0.30)
            echo(f"    binocular, false = farther than 30 cm: false points "
                 f"{100 * s30.false_point_share:.2f} %, "
                 f"track recall {100 * s30.track_recall:.1f} %")
        echo(f"    not the shuttle (a camera's pixel > {NOT_SHUTTLE_PX:g} px from its true image):"
             f" {100 * not_shuttle_share(truth, true_cams, res, n):.2f} % of the track's points;"
             f" track recall by the same test (the shuttle in both images): "
             f"{100 * on_shuttle_recall(truth, true_cams, res, n):.1f} %")
        n_sight, off = sightings_off_shuttle(truth, true_cams, res, n)
        echo(f"    single-camera sightings in the track: {n_sight} rows, "
             f"{100 * off:.1f} % not the shuttle (> {NOT_SHUTTLE_PX:g} px from its true image)")
        echo(f"    RMS of the points against the true cork centre: as measured "
             f"{1000 * _rms_vs_cork(truth, res):.1f} mm; moved to the cork with the track's "
             f"velocity (stereo.cork_from_blob, as hawkeye process moves its track) "
             f"{1000 * _rms_vs_cork(truth, res, cams):.1f} mm")
        side_rms = _score_video(replace(truth, centroid_m=truth.side_centroid_m), pts, res,
                                n).rms_error_m
        echo(f"    RMS against the side-view centroid (cork - {1000 * flight.blob_offset_m():.1f}"
             f" mm along the flight, in any view): {1000 * side_rms:.1f} mm")
        seen = observable_hits(truth)
        found = np.asarray(res.shots.hit_frame, float)
        nearest = [found[np.argmin(np.abs(found - h[2]))] if len(found) else np.nan
                   for h in seen]
        ok = [abs(f - h[2]) <= 1.0 for f, h in zip(nearest, seen, strict=True)]
        pairs = ", ".join(f"{h[2]:.1f}->{f:.1f}" for f, h in zip(nearest, seen, strict=True))
        echo(f"    hits in sight of both cameras: {len(seen)} of {len(truth.hits)}; found within "
             f"1 frame: {100 * np.mean(ok) if ok else float('nan'):.0f} % (true -> nearest "
             f"found frame: {pairs})")
        echo(f"    detection {ms[name]:.1f} ms/frame (both cameras), stereo "
             f"{1000 * (t2 - t1) / n:.2f} ms/frame, tracking {1000 * (t3 - t2) / n:.2f} "
             f"ms/frame; candidates/frame {len(dets[name]['left']) / n:.1f} left, "
             f"{len(dets[name]['right']) / n:.1f} right; 3D candidates {len(pts) / n:.2f}/frame")


def bench_synthetic(quick: bool, echo=print) -> None:
    """Stereo + tracking on synthetic detections (no detector): both rigs, several seeds."""
    from hawkeye import stereo, tracking
    from hawkeye.simulate import make_rig

    seeds = range(2) if quick else range(6)
    for layout in ("wide", "binocular"):
        rows, loose = [], []
        for seed in seeds:
            rng = np.random.default_rng(1000 + seed)
            cams = make_rig(layout, (1280, 720), rng)
            truth = synthetic_match(rng, 120.0, rallies=3)
            dets, both = synthetic_detections(cams, truth, rng, noise_px=0.3)
            pts = stereo.match_frames(cams, dets["left"], dets["right"])
            rays = stereo.detection_rays(cams, dets["left"], dets["right"])
            res = tracking.track_points(pts, truth.fps, truth.n_frames, rays=rays)
            rows.append(score(truth.frame, truth.xyz_m, both & ~truth.still, truth.hits, 3,
                              pts, res))
            loose.append(score(truth.frame, truth.xyz_m, both & ~truth.still, truth.hits, 3,
                               pts, res, false_m=0.30))
        with warnings.catch_warnings():  # a share over no hits is NaN, not an error
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = Scores(*[float(np.nanmean([getattr(r, f) for r in rows]))
                            for f in Scores.__dataclass_fields__])
        _print_scores(f"synthetic {layout} 720p 120 fps 0.3 px, {len(rows)} matches (mean)",
                      mean, echo)
        if layout == "binocular":  # depth sigma is decimetres here: "false" at 10 cm misleads
            echo(f"    with false = farther than 30 cm: false points "
                 f"{100 * np.mean([r.false_point_share for r in loose]):.2f} %, track recall "
                 f"{100 * np.mean([r.track_recall for r in loose]):.1f} %")


def run(quick: bool = False, workdir: str | None = None) -> None:
    """Print the tracking figures (see the module docstring). ``workdir`` (or the
    environment variable HAWKEYE_BENCH_DIR) keeps the simulated workspaces and reuses them;
    by default they go to a temporary folder, removed afterwards."""
    import os
    import tempfile

    t0 = time.perf_counter()
    print(f"tracking bench ({'quick' if quick else 'full'})")
    bench_synthetic(quick)
    workdir = workdir or os.environ.get("HAWKEYE_BENCH_DIR")
    with tempfile.TemporaryDirectory(prefix="hawkeye-bench-tracking-") as tmp:
        for layout in ("wide", "binocular"):
            bench_video(layout, quick, workdir or tmp)
    print(f"done in {time.perf_counter() - t0:.0f} s")
