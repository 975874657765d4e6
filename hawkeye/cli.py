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
) -> None:
    """Process a match: track the shuttle, call the landings, write the report."""
    from hawkeye.pipeline import PipelineConfig, print_summary, process_match_with_progress

    result = process_match_with_progress(match, out, PipelineConfig(replay_video=replay))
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


def main() -> None:  # pragma: no cover
    sys.exit(app())
