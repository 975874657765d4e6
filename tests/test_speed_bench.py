"""The speed bench's long-match memory figure runs (the bench itself is not run in CI)."""

from __future__ import annotations

from hawkeye.benchmarks import speed


def test_tracker_memory_figure_reports_each_minute(capsys):
    speed._print_tracker_memory(1.0)
    out = capsys.readouterr().out
    assert "RSS MB: 1 min" in out
    assert "segmented and released while the match went on" in out


def test_latency_is_from_the_contact_to_the_first_call_the_stream_made():
    """The first call (here the provisional one) counts: the stream from the contact to the
    batch it was made after, the batch's processing, the call's compute."""
    import pandas as pd

    from hawkeye.workers import BATCH_FRAMES

    landing = {"rally": 1, "frame": 100.0, "call": "IN", "x_m": 1.0, "y_m": 2.0}
    live = pd.DataFrame([dict(landing, called_at_frame=f, compute_s=c, final=final)
                         for f, c, final in ((143, 0.04, False), (287, 0.03, True))])
    other = dict(landing, frame=500.0, called_at_frame=520, compute_s=0.01, final=True)
    live = pd.concat([live, pd.DataFrame([other])], ignore_index=True)
    run = {"landings": pd.DataFrame([landing]), "live_calls": live,
           "frames": 10 * BATCH_FRAMES, "stages": {"stereo": 0.1, "filter": 0.2}}
    lat = speed._latency(run, 120.0).iloc[0]
    assert lat["stream_to_call_s"] == 43 / 120.0 and abs(lat["batch_s"] - 0.03) < 1e-12
    assert abs(lat["latency_s"] - (43 / 120.0 + 0.03 + 0.04)) < 1e-12
    assert lat["first_call_same"] and not lat["first_call_final"]
    assert abs(lat["final_call_s"] - (187 / 120.0 + 0.03 + 0.03)) < 1e-12
