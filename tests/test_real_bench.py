"""The real-footage bench's label figures on synthetic labels with a known time offset."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hawkeye.benchmarks import real
from hawkeye.simulate import make_rig

FPS = 120.0


def _flight(t_s: np.ndarray) -> np.ndarray:
    """(N, 3) a lob across the net, metres, at times t_s (N,) seconds."""
    p0, v0, g = np.array([-1.0, -5.0, 1.0]), np.array([1.5, 8.0, 7.0]), 9.81
    xyz = p0 + np.outer(t_s, v0)
    xyz[:, 2] -= 0.5 * g * t_s**2
    return xyz


def _labels(cams, offset_frames: float, noise_px: float, rng) -> dict[str, pd.DataFrame]:
    """Left frame i at time i / FPS; right frame j shows the instant of left frame
    j - offset_frames (so right frame i + offset shows left frame i, as match.json says)."""
    frames = np.arange(0, 150)
    out = {}
    for cam, shift in (("left", 0.0), ("right", offset_frames)):
        uv = cams[cam].project(_flight((frames - shift) / FPS))
        uv = uv + rng.normal(0, noise_px, uv.shape)
        out[cam] = pd.DataFrame(uv, index=frames, columns=["X", "Y"])
    return out


@pytest.mark.parametrize("offset", [0.4, -0.7, 1.3])
def test_subframe_offset_of_the_labels_is_found(offset):
    rng = np.random.default_rng(3)
    cams = make_rig("wide", (1280, 720), rng)
    labels = _labels(cams, offset, 0.3, rng)
    meds = np.array([real.subframe_median_px(cams, labels, float(s))
                     for s in real.SUBFRAME_SHIFTS])
    best = float(real.SUBFRAME_SHIFTS[int(np.nanargmin(meds))])
    # grid step 0.1 frame; linear interpolation of a curved flight errs far below that
    assert best == pytest.approx(offset, abs=0.1 + 1e-9)
    # at the best shift only the label noise is left (|N| median 0.67 sigma, ~0.3 px here)
    assert np.nanmin(meds) < 0.6
    assert real.subframe_median_px(cams, labels, 0.0) > 3 * np.nanmin(meds)


def test_both_visible_share_counts_measured_frames_only():
    idx = np.arange(10)
    labels = {"left": pd.DataFrame(np.ones((10, 2)), index=idx, columns=["X", "Y"]),
              "right": pd.DataFrame(np.ones((8, 2)), index=idx[2:], columns=["X", "Y"])}
    traj = pd.DataFrame({"frame": [0, 1, 2, 3, 4], "measured": [1, 1, 1, 0, 1]})
    # offset 0: both visible in frames 2..9; measured among them: 2, 4
    assert real.both_visible_share(traj, labels, 0) == pytest.approx(2 / 8)
    # offset 1: left i with right i + 1, both visible for i in 1..8; measured: 1, 2, 4
    assert real.both_visible_share(traj, labels, 1) == pytest.approx(3 / 8)


def test_the_labels_landing_is_their_lowest_point_before_the_bounce():
    """Labels of a shuttle falling to the floor at frame 40 and bouncing 20 cm: the labels'
    landing is that frame's point; our landed row 2 frames later, 3 cm off, is matched to
    it with both calls; a label track that stays in the air gives none."""
    cams = make_rig("wide", (1280, 720), np.random.default_rng(4))
    frames = np.arange(80)
    s = np.maximum(frames - 40, 0) / FPS
    xyz = np.column_stack([np.full(80, 2.0), 3.0 + 0.02 * frames,
                           np.where(frames <= 40, 0.06 + 0.03 * (40 - frames),
                                    0.06 + 2.0 * s - 4.9 * s**2)])
    labels = {cam: pd.DataFrame(cams[cam].project(xyz), index=frames, columns=["X", "Y"])
              for cam in ("left", "right")}
    found = real.label_landing(cams, labels, 0)
    assert found["frame"] == 40 and abs(found["y_m"] - 3.8) < 1e-3
    land = pd.DataFrame({"status": ["landed"], "frame": [42.0], "x_m": [2.0],
                         "y_m": [3.83], "call": ["IN"], "margin_m": [0.59]})
    row = real.landing_vs_labels("r", found, land, "singles")
    assert abs(row["error_m"] - 0.03) < 1e-3 and row["call"] == row["label_call"] == "IN"
    xyz[:, 2] += 1.0
    high = {cam: pd.DataFrame(cams[cam].project(xyz), index=frames, columns=["X", "Y"])
            for cam in ("left", "right")}
    assert real.label_landing(cams, high, 0) is None
