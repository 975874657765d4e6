"""The speed bench's long-match memory figure runs (the bench itself is not run in CI)."""

from __future__ import annotations

from hawkeye.benchmarks import speed


def test_tracker_memory_figure_reports_each_minute(capsys):
    speed._print_tracker_memory(1.0)
    out = capsys.readouterr().out
    assert "RSS MB: 1 min" in out
    assert "segmented and released while the match went on" in out


def test_latency_adds_the_batch_detection_processing_and_compute_to_the_stream_wait():
    """The first call (here the provisional one) counts: the stream from the contact to the
    batch it was made after, the batch's detection (a worker searches a batch once it is
    decoded) and processing, the call's compute."""
    import pandas as pd

    from hawkeye.workers import BATCH_FRAMES

    delays = pd.DataFrame([{"rally": 1, "first_s": 0.36, "final_s": 1.56,
                            "first_compute_s": 0.04, "final_compute_s": 0.03,
                            "first_final": False, "first_same": True}])
    run = {"live_delays": delays, "frames": 10 * BATCH_FRAMES,
           "stages": {"stereo": 0.1, "filter": 0.2, "detect": 0.8}}  # detect: both cameras
    lat = speed._latency(run).iloc[0]
    assert abs(lat["batch_s"] - 0.03) < 1e-12
    assert abs(lat["detect_s"] - 0.04) < 1e-12
    assert abs(lat["latency_s"] - (0.36 + 0.04 + 0.03 + 0.04)) < 1e-12
    assert lat["first_call_same"] and not lat["first_call_final"]
    assert abs(lat["final_call_s"] - (1.56 + 0.04 + 0.03 + 0.03)) < 1e-12
