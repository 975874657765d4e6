"""Errors that reach the user as one line naming the file and what is wrong."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input: a file is missing, unreadable or inconsistent. The CLI exits with code 2."""

    def __init__(self, path: str | Path | None, problem: str) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)
