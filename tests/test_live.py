"""The live calls' table and their delays (hawkeye.live)."""

import pandas as pd

from hawkeye.live import LIVE_CALL_COLUMNS, call_delays
from hawkeye.report import rallies_table

LANDING = {"rally": 1, "status": "landed", "frame": 100.0, "call": "IN", "x_m": 1.0,
           "y_m": 2.0, "margin_m": 0.1}


def _calls() -> pd.DataFrame:
    calls = [dict(LANDING, called_at_frame=143, compute_s=0.04, final=False),
             dict(LANDING, called_at_frame=287, compute_s=0.03, final=True),
             dict(LANDING, frame=900.0, called_at_frame=950, compute_s=0.01, final=True)]
    return pd.DataFrame(calls, columns=LIVE_CALL_COLUMNS)


def test_delays_are_from_the_contact_to_each_call():
    """The first call of a landing is the earliest the stream made for its contact (within
    a frame); the final one is the committed rally's; a later rally's calls do not count."""
    row = call_delays(_calls(), pd.DataFrame([LANDING]), 120.0).iloc[0]
    assert row["first_s"] == 43 / 120.0 and row["final_s"] == 187 / 120.0
    assert row["first_compute_s"] == 0.04 and row["final_compute_s"] == 0.03
    assert row["first_same"] and not row["first_final"]


def test_delays_read_back_from_the_csv_are_the_same(tmp_path):
    path = tmp_path / "live_calls.csv"
    _calls().to_csv(path, index=False)
    back = pd.read_csv(path)
    landings = pd.DataFrame([LANDING])
    pd.testing.assert_frame_equal(call_delays(back, landings, 120.0),
                                  call_delays(_calls(), landings, 120.0))


def test_the_rally_table_says_when_each_landing_was_called():
    landings = pd.DataFrame([dict(LANDING, sigma_m=0.003, confidence=0.99, time_s=0.8),
                             dict(LANDING, rally=2, status="net", call=None, frame=None)])
    table = rallies_table(landings, call_delays(_calls(), landings, 120.0))
    assert table["called live, first / final (s)"].tolist() == ["0.36 / 1.56", "—"]
    assert "called live, first / final (s)" not in rallies_table(landings).columns
    wrong_first = _calls()
    wrong_first.loc[0, "call"] = "OUT"
    table = rallies_table(landings, call_delays(wrong_first, landings, 120.0))
    assert table["called live, first / final (s)"].iloc[0] == "0.36 / 1.56 (changed)"
