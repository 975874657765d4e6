"""The ``hawkeye`` command line. Each command is a few lines calling one pipeline function."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from hawkeye.errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Badminton Hawk-Eye: two cameras, shuttle tracking, line calls.")


def reports_input_errors(func: Callable) -> Callable:
    """Turn an InputError into one line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except InputError as e:
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(code=2) from None

    return wrapper


@app.command()
@reports_input_errors
def bench(
    name: Annotated[str, typer.Argument(help="calibration | tracking | landing | speed")],
    quick: Annotated[bool, typer.Option(help="smaller inputs, for a smoke run")] = False,
) -> None:
    """Run a benchmark and print its figures."""
    import importlib

    try:
        module = importlib.import_module(f"hawkeye.benchmarks.{name}")
    except ModuleNotFoundError:
        raise InputError(None, f"no benchmark named {name!r}") from None
    module.run(quick=quick)


@app.command()
@reports_input_errors
def process(
    match: Annotated[Path, typer.Argument(help="the match folder, WS/matches/<match>")],
    out: Annotated[Path | None, typer.Option(help="report folder [WS/reports/<match>]")] = None,
    replay: Annotated[bool, typer.Option(help="also write the replay video")] = True,
    start_frame: Annotated[int, typer.Option(help="first left-stream frame processed")] = 0,
    max_frames: Annotated[int, typer.Option(help="frames processed (0: to the end)")] = 0,
    decoder: Annotated[str | None, typer.Option(
        help="grey frames from 'opencv' (BGR then grey) or 'pyav' (the decoder's luma"
             " plane: faster, grey levels 1-2 apart) [default: the pipeline's,"
             " PipelineConfig.decoder]")] = None,
) -> None:
    """Process a match: track the shuttle, call the landings, write the report.

    Frame numbers in the report count from the videos' first frame, whatever --start-frame."""
    from hawkeye.pipeline import PipelineConfig, print_summary, process_match_with_progress
    from hawkeye.video import DECODERS

    if decoder is not None and decoder not in DECODERS:
        raise typer.BadParameter(f"one of {', '.join(DECODERS)}", param_hint="--decoder")
    config = PipelineConfig(replay_video=replay, start_frame=start_frame,
                            max_frames=max_frames or None,
                            decoder=decoder or PipelineConfig.decoder)
    result = process_match_with_progress(match, out, config)
    print_summary(result)


@app.command()
@reports_input_errors
def demo(
    workspace: Annotated[Path, typer.Argument(help="workspace to write the demo into")] = Path("."),
    rallies: Annotated[int, typer.Option(help="rallies to simulate")] = 4,
) -> None:
    """Simulate a demo match, calibrate its rig, process it and print the report's path."""
    from hawkeye.pipeline import run_demo

    run_demo(workspace, rallies=rallies)


@app.command()
@reports_input_errors
def review(
    match: Annotated[Path, typer.Argument(help="a processed match folder, WS/matches/<match>")],
    rally: Annotated[int | None, typer.Option(help="rally to review [all: rebuild report]")] = None,
    replay: Annotated[bool, typer.Option(help="rebuild the replay video (no --rally)")] = False,
) -> None:
    """Write one rally's review page (or rebuild the report) from a processed match."""
    from hawkeye.report import ReportConfig, write_report_from_folder
    from hawkeye.workspace import Match

    config = ReportConfig(replay_video=replay)
    typer.echo(str(write_report_from_folder(Match(match), rally=rally, config=config)))


@app.command("import-camera")
@reports_input_errors
def import_camera(
    source: Annotated[Path, typer.Argument(help="OpenCV YAML/XML/JSON or NYCU .cfg camera file")],
    rig: Annotated[Path, typer.Option(help="rig folder, WS/calibration/<rig>")],
    camera: Annotated[str, typer.Option(help="left or right")],
) -> None:
    """Import a camera calibrated elsewhere (K, distortion, R, t) into the rig's cameras.json."""
    from hawkeye.interop import import_into_rig

    imported = import_into_rig(rig, camera, source)
    typer.echo(f"{camera}: imported {source.name}; Tsai conversion error over the image "
               f"max {imported.conversion_max_px:.2f} px, RMS {imported.conversion_rms_px:.2f} px")


@app.command("import-nycu")
@reports_input_errors
def import_nycu(
    shared: Annotated[Path, typer.Argument(help="shared/data/nycu-cv2024-badminton-2cam")],
    workspace: Annotated[Path, typer.Argument(help="workspace to create the rig and rallies in")],
) -> None:
    """Make a workspace for the real NYCU rig: its rig and one match per rally (videos linked)."""
    from hawkeye.nycu import make_workspace

    for path in make_workspace(shared, workspace):
        typer.echo(str(path))


@app.command("landmarks-nycu")
@reports_input_errors
def landmarks_nycu(
    shared: Annotated[Path, typer.Argument(help="shared/data/nycu-cv2024-badminton-2cam")],
    workspace: Annotated[Path, typer.Argument(help="workspace (made by import-nycu if new)")],
) -> None:
    """Find the court landmarks of the real NYCU rig in both cameras (left.csv, right.csv)."""
    from hawkeye.landmarks import make_nycu_landmarks

    for cam, r in make_nycu_landmarks(shared, workspace).items():
        typer.echo(f"{cam}: {len(r.landmarks.names)} landmarks, line fit RMS {r.rms_px:.2f} px")


@app.command()
@reports_input_errors
def sync(
    match: Annotated[Path, typer.Argument(help="the match folder, WS/matches/<match>")],
    max_frames: Annotated[int, typer.Option(help="frames read per stream (0: all)")] = 600,
    write: Annotated[bool, typer.Option(help="store right_offset_frames in match.json")] = False,
) -> None:
    """Estimate the frame offset between the two streams from the shuttle's motion."""
    from hawkeye.sync import write_offset_line

    typer.echo(write_offset_line(match, max_frames or None, write))


@app.command()
@reports_input_errors
def calibrate(
    rig: Annotated[Path, typer.Argument(help="the rig folder, WS/calibration/<rig>")],
    intrinsics: Annotated[Path | None, typer.Option(help="board JSON, both cameras")] = None,
    intrinsics_left: Annotated[Path | None, typer.Option(help="board JSON, left camera")] = None,
    intrinsics_right: Annotated[Path | None, typer.Option(help="board JSON, right camera")] = None,
    fix_intrinsics: Annotated[bool, typer.Option(help="fit only the pose (else: seed)")] = True,
) -> None:
    """Calibrate both cameras (Tsai 1987) from left.csv/right.csv; write cameras.json."""
    from hawkeye.calibration import intrinsics_options, run_calibration

    given = intrinsics_options(intrinsics, intrinsics_left, intrinsics_right)
    run_calibration(rig, given, fix_intrinsics, echo=typer.echo)


@app.command("calibrate-board")
@reports_input_errors
def calibrate_board(
    images: Annotated[list[Path], typer.Argument(help="chessboard images of one camera")],
    board: Annotated[str, typer.Option(help="inner corners, COLSxROWS")] = "9x6",
    square_mm: Annotated[float, typer.Option(help="square size, mm")] = 25.0,
    out: Annotated[Path | None, typer.Option(help="write the intrinsics JSON here")] = None,
) -> None:
    """Chessboard calibration (Zhang, via OpenCV) -> intrinsics for `calibrate --intrinsics`."""
    from hawkeye.calibration import run_board_calibration

    run_board_calibration(images, board, square_mm, out, echo=typer.echo)


@app.command()
@reports_input_errors
def landmarks(
    source: Annotated[Path, typer.Argument(help="a video (its median frame is used) or an image")],
    out: Annotated[Path, typer.Option(help="landmark CSV, WS/calibration/<rig>/left.csv")],
    clicks: Annotated[Path | None, typer.Option(help="CSV name,u,v of >= 4 landmarks")] = None,
    camera: Annotated[Path | None, typer.Option(help="a rough camera file instead")] = None,
    overlay: Annotated[Path | None, typer.Option(help="PNG of the fitted court")] = None,
    frames: Annotated[int | None, typer.Option(help="frames in the background median")] = None,
    end: Annotated[str, typer.Option(help="automatic start: camera beyond near|far end")] = "near",
    merge: Annotated[Path | None, typer.Option(
        help="clicked landmark CSV: the start, and its net posts etc. are kept")] = None,
) -> None:
    """Find the court lines, fit the court with lens distortion, write the landmark CSV."""
    from hawkeye.landmarks import run_landmarks

    r = run_landmarks(source, out, clicks, overlay, frames, camera, camera_end=end,
                      merge_path=merge)
    typer.echo(f"{len(r.landmarks.names)} landmarks -> {out}; line fit RMS {r.rms_px:.2f} px "
               f"over {r.n_line_points} line points")


@app.command()
@reports_input_errors
def simulate(
    workspace: Annotated[Path, typer.Argument(help="workspace to write calibration/ and matches/")],
    rallies: int = 3, seed: int = 0, width: int = 1280, height: int = 720, fps: float = 120.0,
    layout: str = "wide", discipline: str = "singles", near_line_fraction: float = 0.3,
    lens: str = "tsai", right_offset_frames: int = 0, rig_name: str = "sim",
    match_name: str = "sim", force: bool = False,
) -> None:
    """Simulate a rig and a match (videos, landmarks, truth) into WORKSPACE."""
    from hawkeye.simulate import SimConfig, simulate_workspace

    cfg = SimConfig(rallies=rallies, seed=seed, image_size=(width, height), fps=fps,
                    layout=layout, discipline=discipline, near_line_fraction=near_line_fraction,
                    lens=lens, right_offset_frames=right_offset_frames)
    r = simulate_workspace(workspace, cfg, rig_name, match_name, force)
    typer.echo(f"{r.rig_dir} and {r.match_dir}: {r.n_frames} frames ({r.duration_s:.1f} s) "
               f"in {r.elapsed_s:.1f} s")


def main() -> None:  # pragma: no cover
    sys.exit(app())
