"""The speed bench's long-match memory figure runs (the bench itself is not run in CI)."""

from __future__ import annotations

from hawkeye.benchmarks import speed


def test_tracker_memory_figure_reports_each_minute(capsys):
    speed._print_tracker_memory(1.0)
    out = capsys.readouterr().out
    assert "RSS MB: 1 min" in out
    assert "segmented and released while the match went on" in out


def test_latency_counts_the_wait_for_the_batch():
    """A live call waits for the stream after the contact, for its frame's batch (at most
    BATCH_FRAMES - 1 frames), then for its compute."""
    import pandas as pd

    from hawkeye.workers import BATCH_FRAMES

    run = {"landings": pd.DataFrame({"rally": [1], "frame": [100.0]}),
           "trajectory": pd.DataFrame({"rally": [1, 1, 1], "frame": [90, 100, 136]}),
           "call_seconds": {1: 0.05}}
    lat = speed._latency(run, 120.0)
    assert lat["wait_after_contact_s"].iloc[0] == 36 / 120.0
    assert lat["batch_s"].iloc[0] == (BATCH_FRAMES - 1) / 120.0
    assert abs(lat["latency_s"].iloc[0] - (36 + BATCH_FRAMES - 1) / 120.0 - 0.05) < 1e-12
