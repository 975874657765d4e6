"""``hawkeye bench variety``: the whole product path on matches unlike the other benches'.

The landing and tracking benches render 1280x720 at 120 fps. Here each match differs from
them in what a user's footage may differ in, one simulated match (4 rallies) per row:

- ``1080p60-doubles-brown-jpeg``: 1920x1080 at 60 fps, doubles (four players), a
  Brown-Conrady lens (not Tsai's model), an extra JPEG pass at quality 70, 1/250 s shutter;
- ``360p-binocular``: 640x360 at 120 fps, the 0.7 m binocular rig;
- ``720p100-offset3-lowbitrate-flicker``: 100 fps, the right stream 3 frames late (found
  by ``hawkeye sync``), 0.1 bit a pixel (strong compression), 5 % light flicker;
- ``720p50``: 50 fps;
- ``360p60``: 640x360 at 60 fps (a phone's slow setting, the size of small test videos);
- ``180p``: 320x180 at 120 fps (the shuttle under a pixel across at the far court);
- ``720p-ends``: one camera behind each end, facing each other (``make_rig("ends")``).

Each: ``hawkeye landmarks --merge`` on both videos (from the simulated clicks; where the
court lines are not found, as at 180p, the clicks alone, as a user would), ``hawkeye
calibrate``, ``hawkeye sync --write`` where the streams are offset, ``hawkeye process``;
scored as ``bench landing`` scores its matches (``landing._score_e2e``), with the report's
rallies that are no true rally. Renders are cached under ``$HAWKEYE_BENCH_CACHE``
(default ``~/.cache/hawkeye``)/``bench-variety/``.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from hawkeye.benchmarks.landing import CACHE, _score_e2e, rallies_of_nothing
from hawkeye.errors import InputError
from hawkeye.workspace import Rig

MATCHES = {
    "1080p60-doubles-brown-jpeg": dict(image_size=(1920, 1080), fps=60.0, discipline="doubles",
                                       lens="brown", jpeg_quality=70, exposure_s=1 / 250,
                                       seed=7),
    "360p-binocular": dict(image_size=(640, 360), fps=120.0, layout="binocular", seed=3),
    "720p100-offset3-lowbitrate-flicker": dict(image_size=(1280, 720), fps=100.0,
                                               right_offset_frames=3, video_bits_per_px=0.1,
                                               flicker_fraction=0.05, seed=11),
    "720p50": dict(image_size=(1280, 720), fps=50.0, seed=5),
    "360p60": dict(image_size=(640, 360), fps=60.0, seed=31),
    "180p": dict(image_size=(320, 180), fps=120.0, seed=32),
    "720p-ends": dict(image_size=(1280, 720), layout="ends", seed=35),
}
RALLIES = 4


def _workspace(name: str) -> Path:
    from hawkeye import simulate

    ws = CACHE / "bench-variety" / name
    if not (ws / "matches" / "bench" / "truth" / "landings.csv").exists():
        t0 = time.perf_counter()
        simulate.simulate_workspace(ws, simulate.SimConfig(rallies=RALLIES, **MATCHES[name]),
                                    rig_name="bench", match_name="bench", force=True)
        print(f"[{name}] rendered in {time.perf_counter() - t0:.0f} s", flush=True)
    return ws


def _process(name: str, ws: Path) -> tuple[float, int]:
    """The product path on one workspace: seconds of processing and frames processed."""
    from hawkeye import calibration, pipeline, sync
    from hawkeye.landmarks import landmarks_from_match

    rig_dir, mdir = ws / "calibration" / "bench", ws / "matches" / "bench"
    try:
        landmarks_from_match(rig_dir, mdir)
    except InputError as e:  # what a user does then: calibrate from the clicks alone
        print(f"[{name}] court lines not used ({e}); calibrated from the clicked landmarks",
              flush=True)
        rig = Rig(rig_dir)
        for cam in ("left", "right"):  # a camera not reached still has its clicks
            if rig.clicks_path(cam).exists():
                shutil.copyfile(rig.clicks_path(cam), rig.landmarks_path(cam))
    calibration.run_calibration(rig_dir, echo=lambda _line: None)
    if MATCHES[name].get("right_offset_frames"):
        print(f"[{name}] {sync.write_offset_line(mdir, 600, True)}", flush=True)
    t0 = time.perf_counter()
    res = pipeline.process_match(mdir, config=pipeline.PipelineConfig(replay_video=False))
    return time.perf_counter() - t0, res.frames_processed


def run(quick: bool = False) -> None:
    names = list(MATCHES)[:2] if quick else list(MATCHES)
    workspaces = {name: _workspace(name) for name in names}  # render before processing
    print(f"{'match':36s}{'landed':>8s}{'right':>7s}{'err med / max mm':>20s}"
          f"{'no true rally':>15s}{'pairs/s':>9s}  not landed")
    for name, ws in workspaces.items():
        seconds, frames = _process(name, ws)
        mdir = ws / "matches" / "bench"
        s = _score_e2e(ws, mdir)
        landed = s[s.status == "landed"]
        extra = rallies_of_nothing(ws, mdir)
        err = 1e3 * landed.err_m.to_numpy(float)
        others = ", ".join(f"{r.rally}: {r.status}" for r in s[s.status != "landed"].itertuples())
        errs = f"{np.median(err):.1f} / {err.max():.1f}" if len(err) else "-"
        print(f"{name:36s}{len(landed):>5d}/{len(s)}{int(landed.right.sum()):>7d}{errs:>20s}"
              f"{len(extra):>15d}{frames / seconds:>9.0f}  {others}", flush=True)
