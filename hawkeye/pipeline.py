"""The whole run for one match: videos -> detections -> 3D points -> track -> calls -> report.

``process_match(path)`` does what ``hawkeye process`` does. It streams the two videos
frame by frame (memory stays flat in the length of the match); only the small per-frame
candidate lists are kept. The tracker runs batch by batch as the workers send detections,
and the calls are made during the match: provisionally when the tracker first sees a
rally's shuttle at rest (or lost as it met the floor), for good once it has committed the
rally (nothing later can change it); the last ones at the end. Every file is read and
written through
:class:`hawkeye.workspace.Match`, and the report folder is written under a temporary name
and renamed when complete.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

import hawkeye
from hawkeye.camera import CameraModel
from hawkeye.errors import InputError
from hawkeye.live import LIVE_CALL_COLUMNS, call_delays
from hawkeye.records import Points3D, Rays, Track
from hawkeye.timing import add_time as _stage
from hawkeye.workers import BATCH_FRAMES
from hawkeye.workspace import Match, atomic_dir, check_writable, write_csv

TRAJECTORY_COLUMNS = [
    "frame", "time_s", "x", "y", "z", "measured",
    "u_left", "v_left", "u_right", "v_right", "rally", "shot",
]


@dataclass(frozen=True)
class PipelineConfig:
    """Configuration of every stage; each stage's own config dataclass is used as is."""

    detection: object | None = None  # hawkeye.detection.DetectorConfig
    stereo: object | None = None  # hawkeye.stereo.StereoConfig
    tracking: object | None = None  # hawkeye.tracking.TrackerConfig
    calls: object | None = None  # hawkeye.line_calls config
    write_report: bool = True
    replay_video: bool = True
    # the left-stream frames processed: max_frames of them from start_frame on (None: to the
    # end); frame numbers in every output still count from the video's first frame
    start_frame: int = 0
    max_frames: int | None = None
    # each camera's decoding and detection runs in a worker: "processes" (both cores) or
    # "threads" (no start-up cost; they share Python's lock)
    workers: str = "processes"
    # how frames become grey: "pyav" (the decoder's own luma plane stretched to full range,
    # no colour conversion: 1.4x the pipeline's speed at 1080p) or "opencv" (OpenCV's BGR
    # frames made grey: the same luma but for rounding, grey levels 1-2 apart, which flips
    # marginal track decisions either way: see README; hawkeye.video.DECODERS)
    decoder: str = "pyav"


@dataclass(frozen=True)
class MatchResult:
    """What ``process_match`` produced (the tables are also written as CSV)."""

    report_dir: Path
    trajectory: pd.DataFrame
    landings: pd.DataFrame
    shots: pd.DataFrame
    frames_processed: int
    frames_with_point: int
    stopped_early_at: int | None
    seconds: float
    stage_seconds: dict = field(default_factory=dict)
    epipolar_gate_px: float = float("nan")  # the stereo pairing gate used (undistorted px)
    call_seconds: dict = field(default_factory=dict)  # rally -> compute its call needs after
    # the floor contact (line_calls.MatchCalls.call_seconds)
    worker_peak_mb: dict = field(default_factory=dict)  # camera -> its worker's peak memory
    # (video file name, frames) of a stream that runs on past the other's end (by the
    # containers' frame counts): those frames have no partner and were not processed
    unpaired_tail: tuple[str, int] | None = None
    # camera -> its movement since the start (see camera_movement), where it moved at all
    camera_movement: dict = field(default_factory=dict)
    # the steady part of the run: the stereo pairs that came after the workers' first batch,
    # the seconds from that batch to the last (no start-up, no work after the stream), and
    # the seconds from the start of process_match to the first batch
    stream_pairs: int = 0
    stream_seconds: float = float("nan")
    stream_start_s: float = float("nan")
    # every call as the stream made it (LIVE_CALL_COLUMNS): the provisional one when the
    # tracker first saw the shuttle at rest (or lost at the floor), and the final one when
    # it committed the rally
    live_calls: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(
        columns=LIVE_CALL_COLUMNS))
    fps: float = float("nan")  # the left stream's frame rate


def camera_movement(ends: dict, fps: float) -> dict:
    """Per camera that moved (its ``detection.CameraWatch`` shifted its detections back):
    the largest shift applied (px), the frame and time it was first applied, and the text
    for the summary. ``ends``: camera -> workers.WorkerEnd."""
    moved = {}
    for name, end in ends.items():
        seen = np.array(end.camera_shifts, float).reshape(-1, 6)
        applied = np.hypot(seen[:, 4], seen[:, 5])
        on = np.flatnonzero(applied > 0)
        if not len(on):
            continue
        frame = int(seen[on[0], 0])
        moved[name] = {"max_px": float(applied.max()), "frame": frame, "time_s": frame / fps,
                       "text": f"the {name} camera moved {applied[on[0]]:.1f} px by"
                               f" {frame / fps:.2f} s (at most {applied.max():.1f} px); its"
                               " detections are shifted back from then on"}
    return moved


def _check_cameras(
    rig_path: Path, match: Match, cams: dict[str, CameraModel], sizes: dict[str, tuple]
) -> None:
    """Each camera must be calibrated for its own stream's frame size (``sizes``: camera ->
    (w, h); the two cameras may differ)."""
    for name, cam in cams.items():
        size = sizes[name]
        if tuple(cam.image_size) != tuple(size):
            raise InputError(
                rig_path,
                f"camera '{name}' is calibrated for {cam.image_size[0]}x{cam.image_size[1]}"
                f" but {match.video_path(name).name} is {size[0]}x{size[1]}",
            )


# frames matched at once: the workers' batch, so that a batch is matched as soon as both
# cameras' have come, and a live call waits for no other
STEREO_BATCH_FRAMES = BATCH_FRAMES


def _detector_config(config: PipelineConfig, cams: dict[str, CameraModel], fps: float):
    """The detector config with a definite downscale, one for both cameras (the decoding
    threads share one transform): ``downscale=0`` (the default here) picks the smaller of
    the two cameras' automatic factors (``detection.auto_downscale``)."""
    from dataclasses import replace

    from hawkeye import detection

    det_cfg = config.detection or detection.DetectorConfig(downscale=0)
    if int(det_cfg.downscale) == 0:
        d = min(detection.auto_downscale(cam, det_cfg, fps) for cam in cams.values())
        det_cfg = replace(det_cfg, downscale=d)
    return det_cfg


def rig_landmark_epipolar_px(cameras_path: Path) -> np.ndarray | None:
    """(M,) the landmarks' epipolar distances that ``hawkeye calibrate`` measured and wrote
    in ``cameras.json`` (``rig.epipolar_px.per_landmark``), or None (an imported rig)."""
    from hawkeye.workspace import read_json

    per = read_json(cameras_path).get("rig", {}).get("epipolar_px", {}).get("per_landmark")
    if not isinstance(per, dict) or not per:
        return None
    return np.array([float(v) for v in per.values()])


def _match_batch(cams: dict[str, CameraModel], batch: tuple[list, list], st_cfg,
                 parts: list[Points3D] | None, rays: bool = True) -> tuple[Points3D, Rays]:
    """Stereo-match the buffered frames' detections in one vectorised call (the same
    points as frame by frame: pairs only form within a frame), then empty the buffer; the
    points, and (``rays``) every detection as a single camera's ray."""
    from hawkeye import stereo
    from hawkeye.records import Detections

    if not batch[0]:
        return Points3D.empty(), Rays.empty()
    left, right = Detections.concat(batch[0]), Detections.concat(batch[1])
    pts = stereo.match_frames(cams, left, right, st_cfg)
    sightings = stereo.detection_rays(cams, left, right, st_cfg) if rays else Rays.empty()
    if len(pts) and parts is not None:
        parts.append(pts)
    batch[0].clear()
    batch[1].clear()
    return pts, sightings


def _unpaired_tail(reader) -> tuple[str, int] | None:
    """(file name, frames) of the stream that the containers say runs on for more than a
    second after the other ends (a second: a stream a few frames longer is normal)."""
    left, right = reader.left, reader.right
    if not (left.frame_count and right.frame_count):
        return None
    end = reader.first_left + reader.frame_count  # the first left index with no partner
    tails = {left.path.name: left.frame_count - end,
             right.path.name: right.frame_count - (end + reader.offset)}
    name, frames = max(tails.items(), key=lambda kv: kv[1])
    return (name, int(frames)) if frames > reader.fps else None


def _camera_jobs(match: Match, cams: dict[str, CameraModel], det_cfg, fps: float,
                 first_left: int, offset: int, config: PipelineConfig) -> list:
    from hawkeye.workers import CameraJob

    threads = 1 if config.workers == "processes" else 0
    return [CameraJob(name, match.video_path(name), cams[name], fps, det_cfg,
                      start=first_left + shift, label_shift=shift,
                      max_frames=config.max_frames, decode_threads=threads,
                      decoder=config.decoder)
            for name, shift in (("left", 0), ("right", offset))]


def detect_and_triangulate(
    match: Match,
    cams: dict[str, CameraModel],
    config: PipelineConfig,
    progress: Callable[[int, int], None] | None = None,
    timings: dict | None = None,
    used: dict | None = None,
    on_points: Callable[[Points3D, int, float, Rays], None] | None = None,
    keep_points: bool = True,
) -> tuple[Points3D, int, float, int | None]:
    """Stream both videos; return all 3D candidates, frames read, fps, and where reading
    stopped early (None if the videos were read to the end). Reading starts at left frame
    ``config.start_frame`` (or the first frame with a right partner, if later). Each camera
    is decoded and searched in its own worker (``hawkeye.workers``, ``config.workers``).
    ``used`` (optional) receives the settings chosen from the rig: epipolar_gate_px,
    downscale, the workers' own figures (``workers``: per camera, a WorkerEnd) and the
    steady part of the stream (``stream``: the pairs after the first batch, and the
    perf_counter times the first and the last batch came).
    ``on_points(points, last_frame, fps, rays)`` (optional) is called with each batch of 3D
    candidates (and every detection as a single camera's ray, ``stereo.detection_rays``) as
    soon as it is matched (frames up to ``last_frame`` are complete); with
    ``keep_points=False`` the candidates are only passed on, and the returned set is empty
    (memory then stays flat in the length of the match)."""
    from hawkeye import stereo, video
    from hawkeye.workers import CameraWorkers

    info = match.read_info()
    offset = int(round(info.right_offset_frames))
    timings = {} if timings is None else timings
    with video.StereoReader(match.video_path("left"), match.video_path("right"), offset,
                            start_frame=config.start_frame) as reader:  # the checks only
        _check_cameras(info.rig_cameras_path, match, cams, reader.sizes)
        fps, first_left, total = reader.fps, reader.first_left, reader.frame_count
        if used is not None:
            used["unpaired_tail"] = _unpaired_tail(reader)
    det_cfg = _detector_config(config, cams, fps)
    st_cfg = stereo.with_gate(cams, config.stereo or stereo.StereoConfig(),
                              rig_landmark_epipolar_px(info.rig_cameras_path),
                              det_cfg.downscale)
    if used is not None:
        used.update(epipolar_gate_px=st_cfg.max_epipolar_px, downscale=det_cfg.downscale)
    parts: list[Points3D] | None = [] if keep_points else None
    batch: tuple[list, list] = ([], [])
    n = 0
    jobs = _camera_jobs(match, cams, det_cfg, fps, first_left, offset, config)
    with CameraWorkers(jobs, config.workers) as workers:
        if on_points is not None:  # the frames before the first read have no candidate;
            # the consumer's set-up (imports, its state) runs while the workers start
            on_points(Points3D.empty(), first_left - 1, fps, None)
        left, right = workers.streams()
        t0 = time.perf_counter()
        for det_left, det_right in zip(left, right, strict=False):  # the shorter ends it
            t0 = _stage(timings, "waiting for the workers", t0)
            if n == 0:
                first = t0
            last = t0
            batch[0].append(det_left)
            batch[1].append(det_right)
            n += 1
            if len(batch[0]) >= STEREO_BATCH_FRAMES:
                pts, rays = _match_batch(cams, batch, st_cfg, parts, on_points is not None)
                t0 = _stage(timings, "stereo", t0)
                if on_points is not None:
                    on_points(pts, first_left + n - 1, fps, rays)
                    t0 = time.perf_counter()
            if progress is not None and n % 30 == 0:
                progress(n, total)
        pts, rays = _match_batch(cams, batch, st_cfg, parts, on_points is not None)
        t0 = _stage(timings, "stereo", t0)
        if on_points is not None:
            on_points(pts, first_left + n - 1, fps, rays)
    ends = workers.ends  # complete once the workers are closed
    if used is not None and n > BATCH_FRAMES:
        # the workers send BATCH_FRAMES frames at once: the steady rate is that of the pairs
        # after the first batch, over the time from its arrival to the last one's
        used["stream"] = (n - BATCH_FRAMES, first, last)
    for end in ends.values():
        for stage, seconds in end.timings.items():
            timings[stage] = timings.get(stage, 0.0) + seconds
    if used is not None:
        used["workers"] = ends
    truncated = any(e.stopped_early for e in ends.values())
    return Points3D.concat(parts or []), n, fps, (first_left + n) if truncated else None


def trajectory_table(track: Track, cork_xyz_m: np.ndarray) -> pd.DataFrame:
    """The contract's ``trajectory.csv`` rows: the cork centre plus the pixels used."""
    return pd.DataFrame(
        {
            "frame": track.frame.astype(int),
            "time_s": track.time_s,
            "x": cork_xyz_m[:, 0],
            "y": cork_xyz_m[:, 1],
            "z": cork_xyz_m[:, 2],
            "measured": track.measured.astype(int),
            "u_left": track.uv_left[:, 0],
            "v_left": track.uv_left[:, 1],
            "u_right": track.uv_right[:, 0],
            "v_right": track.uv_right[:, 1],
            "rally": track.rally.astype(int),
            "shot": track.shot.astype(int),
        },
        columns=TRAJECTORY_COLUMNS,
    )


def process_match(
    path: str | Path,
    out: str | Path | None = None,
    config: PipelineConfig = PipelineConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> MatchResult:
    """Process one match folder and write its report folder; see the module docstring.

    BLAS runs single-threaded meanwhile (``threadpoolctl``): the camera workers have the
    cores, and OpenBLAS's threads on this pipeline's small problems only cost. On the speed
    bench's match one ``numpy.linalg.lstsq`` of the calls' calibration term ((435, 7) with
    68 right-hand sides) took 50 ms with two threads while the other core was busy, 0.3 ms
    with one; the calls took 1.84 s, against 0.72 s, with the same results to the bit."""
    start = time.perf_counter()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _process_match(path, out, config, progress, start)


def _process_match(path: str | Path, out: str | Path | None, config: PipelineConfig,
                   progress: Callable[[int, int], None] | None, start: float) -> MatchResult:
    match = Match(path, report_dir=out)
    if not match.path.is_dir():
        raise InputError(match.path, "match folder not found")
    info = match.read_info()
    cams = match.read_cameras()
    check_writable(match.report_dir)
    timings: dict = {}
    used: dict = {}
    live: dict = {}  # the tracking.TrackerFeed and the line_calls.MatchJudge
    live_calls: list[dict] = []

    def track_batch(points: Points3D, last_frame: int, fps: float,
                    rays: Rays | None = None) -> None:
        if not live:  # the first call comes as the workers start: these imports (filterpy,
            # scipy.stats: 0.8 s) run while they start theirs, not before they are spawned
            live.update(_live_stages(info, cams, fps, config))
        t0 = time.perf_counter()
        live["feed"].add(points, last_frame, rays)
        t0 = _stage(timings, "filter", t0)
        live_calls.extend(_calls_now(live["feed"], live["judge"], last_frame))
        _stage(timings, "fit", t0)

    _, n_frames, fps, stopped = detect_and_triangulate(match, cams, config, progress, timings,
                                                       used, track_batch, keep_points=False)
    from hawkeye import stereo

    if not live:
        track_batch(Points3D.empty(), -1, fps)
    t0 = time.perf_counter()
    # the tracker steps through frames 0 .. start + n - 1 (none before start has a point)
    result = live["feed"].finish(max(int(config.start_frame), 0) + n_frames)
    t0 = _stage(timings, "filter", t0)
    last = max(int(config.start_frame), 0) + n_frames - 1  # the rallies after the last commit
    live_calls.extend(_final_calls(live["judge"], result, last))
    calls = live["judge"].result(result.track)
    t0 = _stage(timings, "fit", t0)
    track = calls.track
    cork = stereo.cork_from_blob(cams, track.xyz_m, track.vel_mps)
    trajectory = trajectory_table(track, cork)
    frames_with_point = int(np.count_nonzero(track.measured))
    moved = camera_movement(used.get("workers", {}), fps)
    live_table = pd.DataFrame(live_calls, columns=LIVE_CALL_COLUMNS)

    with atomic_dir(match.report_dir) as tmp:
        write_csv(tmp / "trajectory.csv", trajectory)
        write_csv(tmp / "landings.csv", calls.landings)
        write_csv(tmp / "shots.csv", calls.shots)
        write_csv(tmp / "live_calls.csv", live_table)
        if config.write_report:
            from hawkeye import report

            report.write_report(
                tmp,
                match_name=match.name,
                landings=calls.landings,
                trajectory=trajectory,
                shots=calls.shots,
                cameras=cams,
                info={
                    "version": hawkeye.__version__,
                    "discipline": info.discipline,
                    "fps": fps,
                    "calibration_rms_px": {k: c.rms_px for k, c in cams.items()},
                    "frames_processed": n_frames,
                    "frames_with_point": frames_with_point,
                    "right_offset_frames": int(round(info.right_offset_frames)),
                    "stopped_early_at": stopped,
                    "camera movement": "; ".join(m["text"] for m in moved.values())
                    or "none found",
                },
                video_paths={k: match.video_path(k) for k in cams},
                config=report.ReportConfig(replay_video=config.replay_video),
                live_calls=live_table,
            )
        _stage(timings, "report", t0)
    return MatchResult(
        report_dir=match.report_dir,
        trajectory=trajectory,
        landings=calls.landings,
        shots=calls.shots,
        frames_processed=n_frames,
        frames_with_point=frames_with_point,
        stopped_early_at=stopped,
        seconds=time.perf_counter() - start,
        stage_seconds=timings,
        epipolar_gate_px=float(used.get("epipolar_gate_px", float("nan"))),
        call_seconds=dict(calls.call_seconds),
        worker_peak_mb={k: e.peak_rss_mb for k, e in used.get("workers", {}).items()},
        unpaired_tail=used.get("unpaired_tail"),
        camera_movement=moved,
        **_stream_figures(used.get("stream"), start),
        live_calls=live_table,
        fps=float(fps),
    )


def _live_stages(info, cams: dict[str, CameraModel], fps: float,
                 config: PipelineConfig) -> dict:
    """The tracker fed batch by batch and the judge of the rallies it commits; the calls
    carry the calibration's uncertainty from the rig's bootstrap re-calibrations."""
    from hawkeye import line_calls, tracking
    from hawkeye.calibration import read_uncertainty

    spread = read_uncertainty(info.rig_cameras_path, cams)
    return {"feed": tracking.TrackerFeed(fps, config.tracking or tracking.TrackerConfig()),
            "judge": line_calls.MatchJudge(info.discipline, fps,
                                           config.calls or line_calls.CallConfig(), spread)}


def _calls_now(feed, judge, last_frame: int) -> list[dict]:
    """Call what the tracker has to call after the batch up to ``last_frame``: the rallies
    that came to rest (provisional: the judge is left as it was) and the rallies committed
    (final: judged for good); the live-call rows of both."""
    rows = []
    for part in feed.take_provisional():
        rows += [_live_row(row, last_frame, False) for row in judge.preview(part.track,
                                                                            part.shots)]
    for part in feed.take_committed():
        rows += _final_calls(judge, part, last_frame)
    return rows


def _final_calls(judge, part, last_frame: int) -> list[dict]:
    """Judge the rallies of ``part`` (a tracking.TrackingResult) for good; their live-call
    rows."""
    judged = len(judge.landing_rows)
    judge.add(part.track, part.shots)
    return [_live_row(row, last_frame, True, judge.call_s.get(row["rally"]))
            for row in judge.landing_rows[judged:]]


def _live_row(landing: dict, called_at_frame: int, final: bool,
              compute_s: float | None = None) -> dict:
    """A LIVE_CALL_COLUMNS row of a landing row (``compute_s``: else the row's own)."""
    row = {k: landing.get(k) for k in LIVE_CALL_COLUMNS[:7]}
    seconds = landing.get("compute_s") if compute_s is None else compute_s
    return dict(row, called_at_frame=int(called_at_frame), final=final,
                compute_s=float("nan") if seconds is None else float(seconds))


def _stream_figures(stream: tuple | None, start: float) -> dict:
    """MatchResult's stream_* fields from detect_and_triangulate's ``used["stream"]``."""
    if stream is None:
        return {}
    pairs, first, last = stream
    return {"stream_pairs": int(pairs), "stream_seconds": last - first,
            "stream_start_s": first - start}


def process_match_with_progress(
    path: str | Path, out: str | Path | None = None, config: PipelineConfig = PipelineConfig()
) -> MatchResult:
    """``process_match`` with a Rich progress bar over the frames (for the CLI)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, transient=True) as bar:
        task = bar.add_task(f"processing {Path(path).name}", total=None)

        def advance(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total or None)

        return process_match(path, out, config, progress=advance)


def live_call_delays(result: MatchResult) -> pd.DataFrame:
    """Per landed rally: how long after its floor contact its first and its final call
    came (``live.call_delays`` of the result's live calls and landings)."""
    return call_delays(result.live_calls, result.landings, result.fps)


def print_summary(result: MatchResult) -> None:
    """One block of text: where the report is, frames, calls."""
    lines = [f"report: {result.report_dir}"]
    share = result.frames_with_point / max(result.frames_processed, 1)
    lines.append(
        f"frames: {result.frames_processed} processed, {result.frames_with_point} with a 3D point"
        f" ({100 * share:.1f} %), {result.seconds:.1f} s; stereo gate"
        f" {result.epipolar_gate_px:.2f} px"
    )
    if result.stopped_early_at is not None:
        lines.append(f"warning: a video could not be read past frame {result.stopped_early_at}")
    if result.unpaired_tail is not None:
        name, frames = result.unpaired_tail
        lines.append(f"note: {name} runs {frames} frames past the end of the other stream;"
                     " they have no partner and were not processed")
    for moved in result.camera_movement.values():
        lines.append(f"warning: {moved['text']}")
    live = live_call_delays(result)
    if len(live):
        same = int(live["first_same"].sum())
        lines.append(
            f"called live: each landing first {live['first_s'].min():.2f}-"
            f"{live['first_s'].max():.2f} s of stream after its floor contact, {same}/{len(live)}"
            f" as finally called ({live['final_s'].min():.2f}-{live['final_s'].max():.2f} s"
            " after, once the rally was over for good)")
    for row in result.landings.itertuples():
        if isinstance(row.call, str) and row.call in ("IN", "OUT"):
            lines.append(
                f"rally {row.rally}: {row.call} at ({row.x_m:+.3f}, {row.y_m:+.3f}) m, margin"
                f" {1000 * row.margin_m:+.0f} mm, sigma {1000 * row.sigma_m:.0f} mm,"
                f" confidence {row.confidence:.3f}"
            )
        else:
            lines.append(f"rally {row.rally}: no call ({getattr(row, 'status', 'no contact')})")
    print("\n".join(lines))


def run_demo(workspace: str | Path, rallies: int = 4, seed: int = 2026) -> Path:
    """Simulate a match and its rig into ``workspace``, place the floor landmarks from the
    court lines in its videos (keeping the clicked net posts), calibrate the rig, process the
    match, and print the report's path. Returns that path."""
    from hawkeye import calibration, simulate
    from hawkeye.landmarks import landmarks_from_match

    ws = Path(workspace)
    config = simulate.SimConfig(rallies=rallies, seed=seed, image_size=(1280, 720), fps=120.0)
    t0 = time.perf_counter()
    simulate.simulate_workspace(ws, config, rig_name="demo", match_name="demo", force=True)
    print(f"simulated {rallies} rallies in {time.perf_counter() - t0:.1f} s")
    for cam, r in landmarks_from_match(ws / "calibration" / "demo", ws / "matches" / "demo"
                                       ).items():
        print(f"{cam}: {len(r.landmarks.names)} landmarks from the court lines (line fit RMS "
              f"{r.rms_px:.2f} px over {r.n_line_points} points) and the clicked net posts")
    calibration.run_calibration(ws / "calibration" / "demo")
    result = process_match_with_progress(ws / "matches" / "demo")
    print_summary(result)
    report = result.report_dir / "report.html"
    print(f"demo report: {report.resolve()}")
    return report
