"""The speed bench's long-match memory figure runs (the bench itself is not run in CI)."""

from __future__ import annotations

from hawkeye.benchmarks import speed


def test_tracker_memory_figure_reports_each_minute(capsys):
    speed._print_tracker_memory(1.0)
    out = capsys.readouterr().out
    assert "RSS MB: 1 min" in out
    assert "segmented and released while the match went on" in out
