"""``hawkeye bench speed``: throughput of the whole pipeline on a 1080p 120 fps stereo match.

Prints, in one run: stereo frame pairs per second and the factor of real time; the
decode-only rate of the same two files (reading frames and nothing else: the floor no
pipeline can beat), both as OpenCV reads them (BGR) and as the pipeline's workers do (grey
at the working resolution, a process per file; with the pipeline's decoder right before and
right after the pipeline's run, as the machine's speed drifts), and the ratios (against the
mean of those two); busy time per stage (in the
camera workers and in the main process); peak memory of the processing processes (run in a
child process, so the simulation does not count; plus the two camera workers) for the first half
and for the whole match (flat means it does not grow with the length), after a short warm-up
run (which shows the first run's compiler memory: numba compiles on first use); and the latency from
each rally's floor contact to the first call the stream made for it (the pipeline calls a
rally provisionally when the tracker first sees its shuttle at rest, and for good once the
rally is committed): the stream time to the batch the call came after, plus the batch's
processing and the call's compute.

The match is simulated once (``hawkeye.simulate``, 1920x1080, 120 fps, >= 60 s) and kept in
a cache folder so later runs measure the same files; ``--quick`` uses a 1-rally match.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

CACHE = Path(os.environ.get("HAWKEYE_BENCH_CACHE", Path.home() / ".cache" / "hawkeye"))
SIZE = (1920, 1080)
FPS = 120.0
SEEDS = (77, 78, 79, 4)  # the first one that simulates is used
WARM_UP_FRAMES = 240


def _match(quick: bool) -> Path:
    """The cached benchmark match (simulated on first use)."""
    from hawkeye import calibration, simulate

    rallies = 1 if quick else 6  # 5 rallies came to 53 s; the issue asks for >= 60 s
    ws = CACHE / f"bench-speed-{SIZE[0]}x{SIZE[1]}-{rallies}r"
    match = ws / "matches" / "speed"
    if not (match / "match.json").exists():
        print(f"simulating a {rallies}-rally {SIZE[0]}x{SIZE[1]} {FPS:.0f} fps match into {ws} ...")
        t0 = time.perf_counter()
        for seed in SEEDS:
            config = simulate.SimConfig(rallies=rallies, seed=seed, image_size=SIZE, fps=FPS)
            try:
                simulate.simulate_workspace(ws, config, rig_name="speed", match_name="speed",
                                            force=True)
                break
            except ValueError as e:  # the match planner found no shot (a simulate bug)
                print(f"  simulate failed with seed {seed} ({e}); next seed")
        else:
            raise RuntimeError(f"simulate failed with every seed of {SEEDS}")
        calibration.run_calibration(ws / "calibration" / "speed", echo=lambda _line: None)
        print(f"  simulated in {time.perf_counter() - t0:.0f} s")
    return match


def _process_child(match: str, max_frames: int | None, queue, downscale: int | None,
                   decoder: str) -> None:
    from hawkeye.detection import DetectorConfig
    from hawkeye.pipeline import PipelineConfig, live_call_delays, process_match
    from hawkeye.workers import peak_rss_mb

    detection = None if downscale is None else DetectorConfig(downscale=downscale)
    config = PipelineConfig(write_report=False, replay_video=False, max_frames=max_frames,
                            detection=detection, decoder=decoder)
    t0 = time.perf_counter()
    result = process_match(match, out=Path(match).parent.parent / "reports" / "speed-bench",
                           config=config)
    wall = time.perf_counter() - t0
    peak_mb = peak_rss_mb()
    queue.put({
        "worker_peak_mb": dict(result.worker_peak_mb),
        "frames": result.frames_processed,
        "wall_s": wall,
        "stream_pairs": result.stream_pairs,
        "stream_s": result.stream_seconds,
        "first_batch_s": result.stream_start_s,
        "after_stream_s": wall - result.stream_start_s - result.stream_seconds,
        "stages": dict(result.stage_seconds),
        "peak_mb": peak_mb,
        "landings": result.landings,
        "live_delays": live_call_delays(result),
        "trajectory": result.trajectory,
        "shots": result.shots,
    })


def _grey_decode_child(path: str, downscale: int, frames: int, decoder: str, queue) -> None:
    from hawkeye.video import open_video

    stream = open_video(path)
    t0, n = time.perf_counter(), 0
    for _ in stream.grey_frames(0, downscale, threads=1, decoder=decoder):
        n += 1
        if n >= frames:
            break
    queue.put((n, time.perf_counter() - t0))


def grey_decode_rate(left: Path, right: Path, downscale: int, frames: int,
                     decoder: str = "opencv") -> float:
    """Stereo pairs/s of the pipeline's own reading and nothing else: each video decoded to
    grey at the working resolution (``VideoStream.grey_frames``) in its own process, the two
    at once, as the pipeline's workers do."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_grey_decode_child,
                         args=(str(p), downscale, frames, decoder, queue))
             for p in (left, right)]
    for p in procs:
        p.start()
    out = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return min(n for n, _ in out) / max(s for _, s in out)


def _run_child(match: Path, max_frames: int | None, downscale: int | None = None,
               decoder: str | None = None) -> dict:
    """One pipeline run in a child process (``decoder``: None, the pipeline's default)."""
    if decoder is None:
        decoder = _default_decoder()
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_process_child,
                       args=(str(match), max_frames, queue, downscale, decoder))
    proc.start()
    out = queue.get()
    proc.join()
    return out


def _latency(run: dict) -> pd.DataFrame:
    """Per landing, the calls the stream made for its floor contact
    (``pipeline.live_call_delays``): the first (provisional: when the tracker first saw the
    shuttle at rest) and the final one (the rally committed). Each is made after the
    stereo batch whose last frame it came after; a live worker sends a batch when it is
    full, so the wait for the batch is inside the stream time from the contact. To that
    come the batch's detection (a worker searches a batch's frames once they are all
    decoded: the run's mean per batch and camera), the batch's own processing in the main
    process (stereo and filter, the run's mean per batch) and the call's compute."""
    from hawkeye.workers import BATCH_FRAMES

    delays, stages = run["live_delays"], run["stages"]
    n_batches = max(run["frames"] / BATCH_FRAMES, 1.0)
    detect_s = stages.get("detect", 0.0) / 2.0 / n_batches  # summed over the two cameras
    batch_s = (stages.get("stereo", 0.0) + stages.get("filter", 0.0)) / n_batches
    waits = detect_s + batch_s
    return pd.DataFrame({
        "rally": delays["rally"], "stream_to_call_s": delays["first_s"], "detect_s": detect_s,
        "batch_s": batch_s, "compute_s": delays["first_compute_s"],
        "latency_s": delays["first_s"] + waits + delays["first_compute_s"],
        "first_call_final": delays["first_final"], "first_call_same": delays["first_same"],
        "final_call_s": delays["final_s"] + waits + delays["final_compute_s"]})


def run(quick: bool = False) -> None:
    from hawkeye.video import DECODERS, decode_only_rate
    from hawkeye.workspace import Match

    match_path = _match(quick)
    match = Match(match_path)
    n_total = int(pd.read_csv(match.truth_path("trajectory.csv"))["frame"].max()) + 1
    print(f"match: {match_path} ({n_total} frames at least, {n_total / FPS:.0f} s)")
    if not quick and n_total / FPS < 60.0:
        print("  note: shorter than the 60 s the benchmark should cover")

    t0 = time.perf_counter()
    bgr_fps = decode_only_rate(match.video_path("left"), match.video_path("right"),
                               max_frames=10**9)
    print(f"decode only, OpenCV BGR frames (a thread per file): {bgr_fps:.1f} stereo pairs/s"
          f" ({time.perf_counter() - t0:.0f} s)")
    default = _default_decoder()
    other = next(d for d in DECODERS if d != default)
    other_fps = _print_grey_decode(match, other)

    # numba compiles its kernels on the first run after an install (and writes them to its
    # cache): that run's peak memory is one-off compiler memory, not the match's
    t0 = time.perf_counter()
    warm = _run_child(match_path, WARM_UP_FRAMES)
    print(f"warm-up ({WARM_UP_FRAMES} pairs; the first run after an install compiles the"
          f" kernels): {time.perf_counter() - t0:.0f} s, peak {_peak(warm):.0f} MB")
    half = _run_child(match_path, n_total // 2)
    # the machine's speed drifts by a quarter over minutes: the pipeline's own reading is
    # timed right before and right after the run, and the ratios are against their mean
    before = _print_grey_decode(match, default, "right before the pipeline run")
    full = _run_child(match_path, None)
    after = _print_grey_decode(match, default, "right after it")
    decode_fps = 0.5 * (before + after)
    pairs_s = full["frames"] / full["wall_s"]
    print(f"pipeline: {full['frames']} pairs in {full['wall_s']:.1f} s = {pairs_s:.1f} pairs/s,"
          f" {pairs_s / FPS:.2f}x real time at {FPS:.0f} fps;"
          f" {pairs_s / decode_fps:.2f} of the pipeline reader's decode-only rate"
          f" (--decoder {default}, the mean {decode_fps:.1f} of the two runs; against each"
          f" alone {pairs_s / before:.2f} / {pairs_s / after:.2f}),"
          f" {pairs_s / bgr_fps:.2f} of OpenCV's BGR reading")
    _print_streaming(full, decode_fps, (before, after))
    _print_alternated(match, default)
    _print_stages(full)
    print(f"peak memory (main process + the two camera workers): {_peak(half):.0f} MB for"
          f" {half['frames']} pairs, {_peak(full):.0f} MB for {full['frames']} pairs")
    lat = _latency(full)
    if lat.empty:
        print("latency: no landing was called")
    else:
        print("latency from floor contact to the first call the stream made (the stream to the"
              " batch it was made after, that batch's detection and processing, the call's"
              " compute), s; first_call_same: it is the final call (within a mm);"
              " final_call_s: when the rally was committed:")
        print(lat.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
        print(f"  median {lat['latency_s'].median():.2f} s, max {lat['latency_s'].max():.2f} s;"
              f" first calls the same as the final: {int(lat['first_call_same'].sum())}"
              f"/{len(lat)}; final calls median {lat['final_call_s'].median():.2f} s")
    _print_tracker_memory(1.0 if quick else 10.0)
    _compare_decoder(match_path, full, other, other_fps)
    _compare_full_resolution(match_path, full, decode_fps)


def _tracker_memory_child(minutes: float, queue) -> None:
    """Feed the tracker a synthetic match of ``minutes`` (rallies of drag flights with
    clutter and false pairings, ``benchmarks.tracking``) in the pipeline's batches; put the
    process's RSS (MB) after each simulated minute, and the rallies found and committed."""
    from hawkeye import stereo
    from hawkeye.benchmarks.tracking import synthetic_detections, synthetic_match
    from hawkeye.pipeline import STEREO_BATCH_FRAMES
    from hawkeye.simulate import make_rig
    from hawkeye.tracking import TrackerFeed
    from hawkeye.workers import rss_mb

    rng = np.random.default_rng(7)
    cams = make_rig("wide", (1280, 720), rng)
    truth = synthetic_match(rng, FPS, rallies=max(1, int(np.ceil(minutes * 60 / 3.0))))
    dets, _ = synthetic_detections(cams, truth, rng)
    points = stereo.match_frames(cams, dets["left"], dets["right"])
    n = min(truth.n_frames, int(minutes * 60 * FPS))
    feed, rss, minute = TrackerFeed(FPS), [], int(60 * FPS)
    starts = np.searchsorted(points.frame, np.arange(0, n + STEREO_BATCH_FRAMES,
                                                     STEREO_BATCH_FRAMES))
    for k, first in enumerate(range(0, n, STEREO_BATCH_FRAMES)):
        last = min(first + STEREO_BATCH_FRAMES, n) - 1
        feed.add(points.select(np.arange(starts[k], starts[k + 1])), last)
        if (last + 1) % minute < STEREO_BATCH_FRAMES:
            rss.append(rss_mb())
    committed = feed.tracker.committed_rallies
    result = feed.finish(n)
    queue.put((rss, committed, len(set(result.track.rally.tolist()))))


def _print_tracker_memory(minutes: float) -> None:
    """Memory of the tracker over a long match (the video match above is one minute)."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    t0 = time.perf_counter()
    proc = ctx.Process(target=_tracker_memory_child, args=(minutes, queue))
    proc.start()
    rss, committed, rallies = queue.get()
    proc.join()
    marks = ", ".join(f"{m + 1} min {v:.0f}" for m, v in enumerate(rss))
    print(f"tracker alone over a {minutes:g}-minute synthetic match ({FPS:.0f} fps, clutter and"
          f" false pairings, fed in the pipeline's batches; a child process), RSS MB: {marks};"
          f" {rallies} rallies, {committed} of them segmented and released while the match"
          f" went on ({time.perf_counter() - t0:.0f} s)")


def _default_decoder() -> str:
    from hawkeye.pipeline import PipelineConfig

    return PipelineConfig().decoder


def _compare_decoder(match_path: Path, full: dict, decoder: str, decode_fps: float) -> None:
    """The same match with the other ``--decoder`` (hawkeye.video.DECODERS): speed, calls."""
    other = _run_child(match_path, None, decoder=decoder)
    pairs_s = other["frames"] / other["wall_s"]
    print(f"with --decoder {decoder}: {pairs_s:.1f} pairs/s, {pairs_s / FPS:.2f}x real time,"
          f" {pairs_s / decode_fps:.2f} of its decode-only rate; decode"
          f" {1000 * other['stages'].get('decode', 0.0) / max(other['frames'], 1):.2f} ms/pair"
          f" (workers); peak {_peak(other):.0f} MB; frames with a point"
          f" {int(other['trajectory']['measured'].sum())} vs"
          f" {int(full['trajectory']['measured'].sum())} by default")
    _print_calls(full, other, f"with --decoder {decoder}")


# 25 s of the match (rallies 1 and 2), 6 times: the machine's speed drifts by up to 40 %
# within a minute, so many rounds; not shorter ones: a round of 1200 pairs carries a 2.5
# times larger share of the main process's first use of its compiled code (its medians were
# 0.58 and 0.64 where rounds of 3000 gave 0.61 and 0.75)
ALTERNATED_ROUNDS, ALTERNATED_PAIRS = 6, 3000


def _print_alternated(match, decoder: str) -> None:
    """The streaming ratio measured close in time: ALTERNATED_ROUNDS rounds of the first
    ALTERNATED_PAIRS pairs, each the pipeline's own reading alone and the pipeline (its
    streaming rate), the two in turn (reading first in every other round, so a steady
    drift of the machine's speed cancels); the ratio of each round and their median."""
    ratios = []
    for k in range(ALTERNATED_ROUNDS):
        steps = ("decode", "pipeline") if k % 2 == 0 else ("pipeline", "decode")
        rate = {}
        for step in steps:
            if step == "decode":
                rate[step] = _grey_rate(match, decoder, ALTERNATED_PAIRS)
            else:
                run = _run_child(match.path, ALTERNATED_PAIRS)
                rate[step] = run["stream_pairs"] / run["stream_s"]
        ratios.append(rate["pipeline"] / rate["decode"])
    print(f"  alternated ({ALTERNATED_ROUNDS} rounds of {ALTERNATED_PAIRS} pairs, the reading"
          f" alone and the pipeline streaming in turn): ratios"
          f" {', '.join(f'{r:.2f}' for r in ratios)}; median {np.median(ratios):.2f}")


def _grey_rate(match, decoder: str, frames: int) -> float:
    """:func:`grey_decode_rate` of the match's two videos at the working resolution."""
    return grey_decode_rate(match.video_path("left"), match.video_path("right"),
                            _downscale(match), frames, decoder)


def _print_grey_decode(match, decoder: str, when: str = "") -> float:
    """The pipeline's own reading alone (:func:`grey_decode_rate`), printed; pairs/s."""
    t0 = time.perf_counter()
    rate = _grey_rate(match, decoder, 10**9)
    print(f"decode only, the pipeline's reader with --decoder {decoder} (grey at the working"
          f" resolution, a process per file){', ' + when if when else ''}: {rate:.1f} stereo"
          f" pairs/s ({time.perf_counter() - t0:.0f} s)")
    return rate


def _print_streaming(run: dict, decode_fps: float, each: tuple[float, float]) -> None:
    """The steady rate: the pairs after the workers' first batch over the time to the last,
    timed as the decode-only rate is (after its processes have started): without the
    workers' start-up (spawn, imports, loading the compiled kernels) and the work after the
    stream (the rest of the calls). ``each``: the decode-only runs before and after."""
    if not run["stream_pairs"]:
        return
    rate = run["stream_pairs"] / run["stream_s"]
    print(f"  of which streaming (from the workers' first batch to their last, timed as"
          f" decode-only is): {run['stream_pairs']} pairs in {run['stream_s']:.1f} s ="
          f" {rate:.1f} pairs/s, {rate / FPS:.2f}x real time, {rate / decode_fps:.2f} of the"
          f" decode-only rate ({rate / each[0]:.2f} / {rate / each[1]:.2f}); before it"
          f" {run['first_batch_s']:.1f} s (start-up), after it {run['after_stream_s']:.1f} s"
          f" (the calls)")


WORKER_STAGES = ("decode", "detect")  # and "detect: <part>": timed in the camera workers


def _print_stages(run: dict) -> None:
    """Busy time per stage: the camera workers' (summed over both cameras; they run in
    parallel with each other and with the main process) and the main process's."""
    n = max(run["frames"], 1)
    print("time per stage, ms per stereo pair (workers: summed over the two cameras):")
    for name, sec in run["stages"].items():
        where = "workers" if name.split(":")[0] in WORKER_STAGES else "main"
        print(f"  {name:34s} {where:8s} {sec:7.1f} s  {1000 * sec / n:6.2f} ms/pair")


def _peak(run: dict) -> float:
    return run["peak_mb"] + sum(run["worker_peak_mb"].values())


def _downscale(match) -> int:
    from hawkeye.pipeline import PipelineConfig, _detector_config

    return _detector_config(PipelineConfig(), match.read_cameras(), FPS).downscale


def _compare_full_resolution(match_path: Path, full: dict, decode_fps: float) -> None:
    """The same match with the detector at full resolution (``DetectorConfig(downscale=1)``;
    the default picks 2 at 1080p, ``detection.auto_downscale``): speed and calls."""
    other = _run_child(match_path, None, downscale=1)
    pairs_s = other["frames"] / other["wall_s"]
    detect_ms = 1000 * other["stages"].get("detect", 0.0) / max(other["frames"], 1)
    print(f"detector at full resolution: {pairs_s:.1f} pairs/s, {pairs_s / FPS:.2f}x real time,"
          f" {pairs_s / decode_fps:.2f} of decode-only; detect {detect_ms:.2f} ms/pair;"
          f" peak {_peak(other):.0f} MB; frames with a point"
          f" {int(other['trajectory']['measured'].sum())} vs"
          f" {int(full['trajectory']['measured'].sum())} by default")
    _print_calls(full, other, "at full resolution")


def _print_calls(full: dict, other: dict, what: str) -> None:
    cols = [c for c in ("rally", "call", "x_m", "y_m", "margin_m") if c in full["landings"]]
    print(f"calls by default / {what}:")
    print(full["landings"][cols].to_string(index=False))
    print(other["landings"][cols].to_string(index=False))
