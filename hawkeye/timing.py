"""Per-stage wall-clock accounting shared by the detector, the camera workers and the pipeline."""

from __future__ import annotations

import time


def add_time(timings: dict, name: str, t0: float) -> float:
    """Add the seconds since t0 to ``timings[name]``; returns now (the next stage's t0)."""
    now = time.perf_counter()
    timings[name] = timings.get(name, 0.0) + now - t0
    return now
