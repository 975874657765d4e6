"""The calls a stream made as it went (``live_calls.csv``) and how long after each floor
contact they came. Pure tables: the pipeline writes them, the report reads them."""

from __future__ import annotations

import numpy as np
import pandas as pd

# a call made during the stream (a row of the report's live_calls.csv): the landing row's
# rally (provisional ones count on from the rallies called before), status, floor contact
# frame, call, x_m, y_m, margin_m; the last frame of the batch it was made in
# (called_at_frame), the seconds it took (compute_s), and whether it is the final call
# (made once the rally is committed)
LIVE_CALL_COLUMNS = ["rally", "status", "frame", "call", "x_m", "y_m", "margin_m",
                     "called_at_frame", "compute_s", "final"]

LIVE_DELAY_COLUMNS = ["rally", "first_s", "final_s", "first_compute_s", "final_compute_s",
                      "first_final", "first_same"]


def call_delays(live_calls: pd.DataFrame, landings: pd.DataFrame, fps: float) -> pd.DataFrame:
    """Per landed rally of ``landings`` (the final calls): the stream seconds from its floor
    contact to its first and to its final call among ``live_calls`` (LIVE_CALL_COLUMNS;
    ``first_s``, ``final_s``: to the batch each came after), the seconds each call took
    (``first_compute_s``, ``final_compute_s``), and whether the first is the final call
    (``first_same``: the same call and contact point within a mm). A call is the rally's
    when its contact frame is within a frame of the landing's. ``fps``: the left stream's."""
    rows = []
    if live_calls.empty or "status" not in landings.columns or not np.isfinite(fps):
        return pd.DataFrame(rows, columns=LIVE_DELAY_COLUMNS)
    # read back from a CSV, final is the text True / False
    calls = live_calls.reset_index(drop=True).assign(
        final=live_calls["final"].astype(str).str.lower().isin(["true", "1", "1.0"]).to_numpy())
    for row in landings[landings["status"] == "landed"].itertuples():
        same = calls[np.abs(calls["frame"].astype(float) - float(row.frame)) < 1.0]
        final = same[same["final"]]
        if same.empty or final.empty:
            continue
        first = same.sort_values("called_at_frame").iloc[0]
        last = final.iloc[0]
        rows.append({"rally": row.rally,
                     "first_s": (float(first["called_at_frame"]) - row.frame) / fps,
                     "final_s": (float(last["called_at_frame"]) - row.frame) / fps,
                     "first_compute_s": float(first["compute_s"]),
                     "final_compute_s": float(last["compute_s"]),
                     "first_final": bool(first["final"]),
                     "first_same": bool(first["call"] == row.call
                                        and abs(first["x_m"] - row.x_m) < 1e-3
                                        and abs(first["y_m"] - row.y_m) < 1e-3)})
    return pd.DataFrame(rows, columns=LIVE_DELAY_COLUMNS)
