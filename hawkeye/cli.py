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


def main() -> None:  # pragma: no cover
    sys.exit(app())


_ = Path  # keep the import for commands that take paths
