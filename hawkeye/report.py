"""The match report: one self-contained HTML page, coaching replays, line-call review.

``write_report`` is the pipeline's last step; ``write_report_from_folder`` rebuilds the page
(or one rally's review page) from an already processed match's CSV files.

The page embeds every figure as a base64 PNG (no external resource, opens offline). It shows:

- a match summary (software version, discipline, calls, the rig's calibration RMS and the share
  of frames with a 3D point);
- a landing map of the court to scale (every 40 mm line strip of :data:`court.LINE_STRIPS`),
  landings coloured by call with 1-sigma ellipses, split by the half that hit the shot (the
  half opposite the landing), a landing heat map per half, and a table of the rallies;
- per rally, a coaching replay: top and side views of the fitted 3D flight with the shots
  marked, the speed along the flight, apex heights, net clearance and a shot type from simple
  rules (:func:`classify_shot`);
- per landing, a line-call close-up in the manner of the broadcast Hawk-Eye: the nearest line
  at millimetre scale with the cork's 26 mm footprint, the margin and the confidence, beside
  both cameras' crops of the last frame before contact with the detected centroids and the
  fitted flight reprojected onto them;
- a replay video of the left stream with the fitted flight and the landing markers drawn
  on it (``replay_left.mp4``, H.264, written frame by frame), played in the page, and
  beside each landing its stretch around the contact slowed down (``replay_before_s``,
  ``replay_after_s``, ``replay_slow_rate``).

This is the only module that imports matplotlib; it uses the Agg canvas directly (no pyplot,
no global figure state).
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse, Rectangle

import hawkeye
from hawkeye import court
from hawkeye.camera import CameraModel
from hawkeye.errors import InputError
from hawkeye.flight import SHUTTLE
from hawkeye.live import LIVE_CALL_COLUMNS, call_delays
from hawkeye.video import VideoWriter
from hawkeye.workspace import Match, atomic_file, read_json

# --- colours (kept distinct so the tests can find the markers by colour) -------------------
CALL_COLOURS = {"IN": "#00c8ff", "OUT": "#ff2050"}
FLOOR_COLOUR = "#2f7a58"
SURROUND_COLOUR = "#d8d8d8"
LINE_COLOUR = "#ffffff"
CLOSE_RING_COLOUR = "#ffd400"
EDGE_COLOUR = "#ff8c00"  # the in-area's edge for the match's discipline
REPLAY_FILE = "replay_left.mp4"
REPORT_FILE = "report.html"

Progress = Callable[[str, int, int], None]  # (step description, done, total)


@dataclass(frozen=True)
class ReportConfig:
    """What the report draws and how big.

    replay_video : write ``replay_left.mp4`` (slow for long matches: it decodes every frame).
    replay_trail_frames : how many past frames of the flight the replay draws.
    replay_hold_s : how long the landing marker stays in the replay after contact.
    replay_before_s, replay_after_s, replay_slow_rate : each rally's landing replay in the
    page: that stretch of the replay video around the floor contact, at this speed.
    review_frames_before : frames before contact whose detections the crops show.
    crop_min_half_px, crop_max_half_px : half-size bounds of the camera crops (raw pixels).
    closeup_half_mm : half-size of the line close-up window around the contact point.
    dpi : resolution of every figure.
    """

    replay_video: bool = True
    replay_trail_frames: int = 20
    replay_hold_s: float = 2.0
    replay_before_s: float = 1.0
    replay_after_s: float = 0.5
    replay_slow_rate: float = 0.25
    review_frames_before: int = 8
    crop_min_half_px: int = 32
    crop_max_half_px: int = 120
    closeup_half_mm: float = 120.0
    dpi: int = 100


@dataclass(frozen=True)
class ShotRules:
    """Thresholds of the shot-type rules (coaching conventions, not court dimensions).

    Front court means |y| below ``front_max_abs_y_m``, rear court |y| above
    ``rear_min_abs_y_m``; heights are of the cork centre; speeds off the racket.
    """

    front_max_abs_y_m: float = 2.6
    rear_min_abs_y_m: float = 4.0
    overhead_min_z_m: float = 1.8
    high_apex_min_z_m: float = 3.5
    smash_min_speed_mps: float = 30.0
    smash_max_rise_m: float = 0.25  # used when the launch angle is unknown
    net_shot_max_speed_mps: float = 10.0
    net_shot_max_apex_m: float = 2.8
    drop_max_speed_mps: float = 20.0
    drive_min_speed_mps: float = 15.0
    drive_max_apex_m: float = 3.0
    drive_max_launch_deg: float = 25.0


# --- formatting -------------------------------------------------------------------------


def format_margin_mm(margin_m: float) -> str:
    """The margin as the page prints it everywhere, e.g. ``+12 mm``; ``—`` if unknown."""
    if margin_m is None or not np.isfinite(margin_m):
        return "—"
    return f"{margin_m * 1000:+.0f} mm"


def format_confidence(confidence: float) -> str:
    """``97.3%``; ``—`` if unknown."""
    if confidence is None or not np.isfinite(confidence):
        return "—"
    return f"{100 * confidence:.1f}%"


def _num(value, default: float = float("nan")) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return default
    return out


def _as_bool(value) -> bool:
    if isinstance(value, str):
        return value.strip().lower() in ("true", "1", "yes")
    try:
        return bool(value) and not (isinstance(value, float) and math.isnan(value))
    except (TypeError, ValueError):
        return False


# --- pure analysis ----------------------------------------------------------------------


def hitting_side(y_m: float) -> str:
    """The half that hit a shot landing at ``y_m``: the opposite half (``near`` is y < 0)."""
    return "near" if y_m >= 0 else "far"


def is_close(margin_m: float, sigma_m: float) -> bool:
    """A close call: |margin| < 2 sigma."""
    return bool(np.isfinite(margin_m) and np.isfinite(sigma_m) and abs(margin_m) < 2 * sigma_m)


def flight_speed_mps(trajectory: pd.DataFrame) -> np.ndarray:
    """(N,) speed (m/s) along the flight from differences of x, y, z over time_s.

    Central differences (``numpy.gradient``) within each (rally, shot), so a hit's change of
    direction never blurs into the speed; NaN where a shot has a single row.
    """
    n = len(trajectory)
    speed = np.full(n, np.nan)
    if n == 0 or not {"x", "y", "z", "time_s"} <= set(trajectory.columns):
        return speed
    keys = [c for c in ("rally", "shot") if c in trajectory.columns]
    groups = trajectory.groupby(keys, sort=False).indices if keys else {0: np.arange(n)}
    xyz = trajectory[["x", "y", "z"]].to_numpy(float)
    t = trajectory["time_s"].to_numpy(float)
    for idx in groups.values():
        idx = np.asarray(idx)
        idx = idx[np.argsort(t[idx])]
        tt = t[idx]
        if len(idx) < 2 or np.any(np.diff(tt) <= 0):
            continue
        v = np.gradient(xyz[idx], tt, axis=0)
        speed[idx] = np.linalg.norm(v, axis=1)
    return speed


def net_crossing(xyz_m: np.ndarray) -> tuple[float, float, float]:
    """Where a flight crosses the net plane y = 0, and by how much it clears the tape.

    xyz_m : (N, 3) cork centre in the court frame, metres, in time order.
    Returns (x_m, z_m, clearance_m) at the first change of side, linearly interpolated;
    clearance is the cork's lowest point (centre minus the cork radius) above
    :func:`court.net_top_height_m` at that x. All NaN if the flight does not cross.
    """
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    ok = np.isfinite(xyz).all(axis=1)
    xyz = xyz[ok]
    if len(xyz) < 2:
        return (math.nan, math.nan, math.nan)
    y = xyz[:, 1]
    crossing = np.nonzero((y[:-1] < 0) != (y[1:] < 0))[0]  # y = 0 itself counts once
    if len(crossing) == 0:
        return (math.nan, math.nan, math.nan)
    i = int(crossing[0])
    f = y[i] / (y[i] - y[i + 1])
    x, z = xyz[i, 0] + f * (xyz[i + 1, 0] - xyz[i, 0]), xyz[i, 2] + f * (xyz[i + 1, 2] - xyz[i, 2])
    clearance = z - SHUTTLE.cork_radius_m - court.net_top_height_m(x)
    return (float(x), float(z), float(clearance))


def classify_shot(
    hit_y_m: float,
    hit_z_m: float,
    end_y_m: float,
    speed_mps: float,
    apex_z_m: float,
    launch_deg: float = math.nan,
    is_serve: bool = False,
    rules: ShotRules = ShotRules(),
) -> str:
    """A shot type from where it was hit, how fast, how high and where it went.

    hit_y_m, hit_z_m : hit point's court y and height (m).   end_y_m : where the flight ended
    (landing, or the next hit), court y (m).   speed_mps : speed off the racket.
    apex_z_m : highest cork-centre height of the flight.   launch_deg : elevation of the
    velocity off the racket (positive up; NaN if unknown).
    Returns one of ``short serve``, ``long serve``, ``smash``, ``net shot``, ``drop``,
    ``clear``, ``lift``, ``drive``, ``other``, or ``unknown`` if the inputs are missing.

    Simple rules in the usual coaching terms, first match wins: a smash is hit overhead,
    fast and downward; a net shot is a slow, low shot from front court to front court; a drop
    is a slow shot into the front court; a clear (hit overhead) or a lift (hit from below)
    flies high; a drive is fast and flat.
    """
    values = (hit_y_m, hit_z_m, end_y_m, apex_z_m)
    if any(v is None or not np.isfinite(v) for v in values):
        return "unknown"
    if is_serve:
        return "long serve" if abs(end_y_m) >= rules.rear_min_abs_y_m else "short serve"
    speed = speed_mps if speed_mps is not None and np.isfinite(speed_mps) else math.nan
    launch = launch_deg if launch_deg is not None and np.isfinite(launch_deg) else math.nan
    downward = launch < 0 if np.isfinite(launch) else apex_z_m - hit_z_m <= rules.smash_max_rise_m
    flat = abs(launch) <= rules.drive_max_launch_deg if np.isfinite(launch) else True
    hit_front = abs(hit_y_m) <= rules.front_max_abs_y_m
    end_front = abs(end_y_m) <= rules.front_max_abs_y_m
    overhead = hit_z_m >= rules.overhead_min_z_m
    if overhead and downward and speed >= rules.smash_min_speed_mps:
        return "smash"
    if (hit_front and end_front and apex_z_m <= rules.net_shot_max_apex_m
            and speed <= rules.net_shot_max_speed_mps):
        return "net shot"
    if end_front and speed <= rules.drop_max_speed_mps:
        return "drop"
    if apex_z_m >= rules.high_apex_min_z_m:
        return "clear" if overhead else "lift"
    if speed >= rules.drive_min_speed_mps and apex_z_m <= rules.drive_max_apex_m and flat:
        return "drive"
    return "other"


def _column(df: pd.DataFrame, name: str, default=np.nan) -> np.ndarray:
    if name in df.columns:
        return df[name].to_numpy()
    return np.full(len(df), default, dtype=object if isinstance(default, str) else float)


def rally_shot_table(
    trajectory: pd.DataFrame, shots: pd.DataFrame, landing: pd.Series | None
) -> pd.DataFrame:
    """One row per shot of one rally: hit time and place, speed, apex, net clearance, type.

    trajectory, shots : this rally's rows of ``trajectory.csv`` / ``shots.csv`` (either may be
    empty or lack optional columns). landing : this rally's ``landings.csv`` row or None.
    Values missing from ``shots`` are measured on the trajectory (the first rows of a shot
    for its speed, the highest row for its apex).
    Columns: shot, hit_time_s, hit_x_m, hit_y_m, hit_z_m, from, speed_mps, apex_z_m,
    apex_y_m (where the flight peaks, NaN without a trajectory), net_clearance_m, net_z_m
    (cork-centre height over the net), end_y_m, launch_deg (elevation of the first step of
    the flight), type, call (the serve's and the landing's calls).
    """
    ids = set()
    if "shot" in trajectory.columns:
        ids |= set(pd.to_numeric(trajectory["shot"], errors="coerce").dropna().astype(int))
    if "shot" in shots.columns:
        ids |= set(pd.to_numeric(shots["shot"], errors="coerce").dropna().astype(int))
    speed = flight_speed_mps(trajectory)
    rows = []
    for shot_id in sorted(ids):
        rows.append(_shot_row(shot_id, trajectory, speed, shots))
    table = pd.DataFrame(rows, columns=[
        "shot", "hit_time_s", "hit_x_m", "hit_y_m", "hit_z_m", "from", "speed_mps",
        "apex_z_m", "apex_y_m", "net_clearance_m", "net_z_m", "end_y_m", "launch_deg", "type",
        "call",
    ])
    if table.empty:
        return table
    land_y = _num(landing.get("y_m")) if landing is not None else math.nan
    ends = list(table["hit_y_m"].iloc[1:]) + [land_y]
    for i, end in enumerate(ends):
        if np.isfinite(end):
            table.loc[i, "end_y_m"] = end
    table["type"] = [
        classify_shot(r.hit_y_m, r.hit_z_m, r.end_y_m, r.speed_mps, r.apex_z_m,
                      r.launch_deg, is_serve=(r.shot == 1))
        for r in table.itertuples()
    ]
    if landing is not None and np.isfinite(land_y):
        landed = f"landed {_call_of(landing)} {format_margin_mm(_num(landing.get('margin_m')))}"
        last = len(table) - 1
        table.loc[last, "call"] = "; ".join(c for c in (table.loc[last, "call"], landed) if c)
    return table


def _shot_row(shot_id: int, trajectory: pd.DataFrame, speed: np.ndarray,
              shots: pd.DataFrame) -> dict:
    if "shot" in trajectory.columns:
        in_shot = pd.to_numeric(trajectory["shot"], errors="coerce").to_numpy() == shot_id
    else:
        in_shot = np.zeros(len(trajectory), bool)
    flight = trajectory[in_shot]
    if "time_s" in flight.columns:
        flight = flight.sort_values("time_s")
    has_xyz = {"x", "y", "z"} <= set(flight.columns)
    xyz = flight[["x", "y", "z"]].to_numpy(float) if len(flight) and has_xyz \
        else np.zeros((0, 3))
    listed = shots[pd.to_numeric(shots["shot"], errors="coerce") == shot_id] \
        if "shot" in shots.columns else shots.iloc[0:0]
    first = listed.iloc[0] if len(listed) else pd.Series(dtype=object)
    hit = [_num(first.get(k)) for k in ("hit_x_m", "hit_y_m", "hit_z_m")]
    if not np.all(np.isfinite(hit)) and len(xyz):
        hit = list(xyz[0])
    hit_t = _num(first.get("hit_time_s"))
    if not np.isfinite(hit_t) and len(flight) and "time_s" in flight.columns:
        hit_t = float(flight["time_s"].iloc[0])
    v0 = _num(first.get("speed_mps"))
    if not np.isfinite(v0) and len(flight):
        early = speed[in_shot][:3]
        v0 = float(np.nanmax(early)) if np.isfinite(early).any() else math.nan
    apex = _num(first.get("apex_z_m"))
    if not np.isfinite(apex) and len(xyz):
        apex = float(np.nanmax(xyz[:, 2]))
    serve = _text(first.get("serve_call")).upper()
    serve = f"serve {serve} {format_margin_mm(_num(first.get('serve_margin_m')))}" \
        if serve in CALL_COLOURS else ""
    end_y = float(xyz[-1, 1]) if len(xyz) else math.nan
    apex_y = float(xyz[np.nanargmax(xyz[:, 2]), 1]) if len(xyz) else math.nan
    launch = math.nan
    if len(xyz) >= 2 and np.isfinite(xyz[:2]).all():
        d = xyz[1] - xyz[0]
        launch = math.degrees(math.atan2(d[2], math.hypot(d[0], d[1])))
    _, net_z, clearance = net_crossing(xyz)
    return {
        "shot": shot_id, "hit_time_s": hit_t, "hit_x_m": hit[0], "hit_y_m": hit[1],
        "hit_z_m": hit[2], "from": hitting_side(-hit[1]) if np.isfinite(hit[1]) else "—",
        "speed_mps": v0, "apex_z_m": apex, "apex_y_m": apex_y, "net_clearance_m": clearance,
        "net_z_m": net_z, "end_y_m": end_y, "launch_deg": launch, "type": "", "call": serve,
    }


def nearest_edge_point(x_m: float, y_m: float, area: court.Area) -> tuple[float, float]:
    """The point of the area's boundary nearest to (x, y) (metres), inside or outside."""
    if area.contains(x_m, y_m):
        gaps = {
            (area.x_min, y_m): x_m - area.x_min,
            (area.x_max, y_m): area.x_max - x_m,
            (x_m, area.y_min): y_m - area.y_min,
            (x_m, area.y_max): area.y_max - y_m,
        }
        return min(gaps, key=gaps.get)
    return (float(np.clip(x_m, area.x_min, area.x_max)),
            float(np.clip(y_m, area.y_min, area.y_max)))


# --- figures ----------------------------------------------------------------------------


def _figure(width_in: float, height_in: float, dpi: int) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return buf.getvalue()


def _png_affine(ax, fig: Figure) -> np.ndarray:
    """(2, 3) affine from data coordinates to PNG pixel centres (column, row), after a draw.

    Display coordinates start at the bottom-left corner of the figure; a PNG pixel's centre
    is half a pixel in, rows counted from the top.
    """
    height = fig.bbox.height
    pts = ax.transData.transform(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    col = pts[:, 0] - 0.5
    row = height - pts[:, 1] - 0.5
    origin = np.array([col[0], row[0]])
    ex = np.array([col[1], row[1]]) - origin
    ey = np.array([col[2], row[2]]) - origin
    return np.column_stack([ex, ey, origin])


def _draw_court(ax, discipline: str, line_width_scale: float = 1.0) -> None:
    """The floor, every 40 mm line strip to scale, the net and the in-area edge."""
    hx, hy = court.HALF_WIDTH_DOUBLES_M, court.HALF_LENGTH_M
    ax.set_facecolor(SURROUND_COLOUR)
    ax.add_patch(Rectangle((-hx, -hy), 2 * hx, 2 * hy, facecolor=FLOOR_COLOUR,
                           edgecolor="none", zorder=0))
    for s in court.LINE_STRIPS:
        ax.add_patch(Rectangle((s.x_min, s.y_min), s.x_max - s.x_min, s.y_max - s.y_min,
                               facecolor=LINE_COLOUR, edgecolor="none", zorder=1))
    ax.plot([-court.NET_POST_X_M, court.NET_POST_X_M], [0, 0], color="#222222",
            lw=1.5 * line_width_scale, zorder=2)
    area = court.rally_area(discipline)
    ax.add_patch(Rectangle((area.x_min, area.y_min), area.x_max - area.x_min,
                           area.y_max - area.y_min, facecolor="none", edgecolor=EDGE_COLOUR,
                           lw=0.8 * line_width_scale, ls="--", zorder=2))
    ax.set_aspect("equal", adjustable="box")


@dataclass(frozen=True)
class Rendered:
    """A rendered figure and, per named panel, the (2, 3) affine from the panel's data
    coordinates to PNG pixel centres (column, row)."""

    png: bytes
    affines: dict

    def pixel(self, panel: str, x: float, y: float) -> np.ndarray:
        """(2,) PNG pixel (column, row) of the data point (x, y) of ``panel``."""
        a = self.affines[panel]
        return a[:, :2] @ np.array([x, y]) + a[:, 2]


@dataclass(frozen=True)
class CourtMap(Rendered):
    """The landing map: panels ``near`` and ``far`` (the half that hit), court metres."""

    def pixel_of(self, x_m: float, y_m: float) -> np.ndarray:
        """(2,) PNG pixel (column, row) where a landing at (x, y) is drawn."""
        a = self.affines[hitting_side(y_m)]
        return a[:, :2] @ np.array([x_m, y_m]) + a[:, 2]


def _landed(landings: pd.DataFrame) -> pd.DataFrame:
    if landings.empty or not {"x_m", "y_m"} <= set(landings.columns):
        return landings.iloc[0:0]
    x = pd.to_numeric(landings["x_m"], errors="coerce")
    y = pd.to_numeric(landings["y_m"], errors="coerce")
    return landings[np.isfinite(x) & np.isfinite(y)]


def _call_of(row) -> str:
    call = str(row.get("call", "")).upper()
    return call if call in CALL_COLOURS else "OUT" if _num(row.get("margin_m")) < 0 else "IN"


def _sigma_ellipse(row) -> Ellipse | Circle | None:
    """The 1-sigma ellipse if the row has the contact's covariance (cov_xx_m2, cov_xy_m2,
    cov_yy_m2, or sigma_x_m, sigma_y_m), else a circle of sigma_m."""
    x, y = _num(row.get("x_m")), _num(row.get("y_m"))
    cxx, cyy = _num(row.get("cov_xx_m2")), _num(row.get("cov_yy_m2"))
    if not (np.isfinite(cxx) and np.isfinite(cyy)):
        cxx, cyy = _num(row.get("sigma_x_m")) ** 2, _num(row.get("sigma_y_m")) ** 2
    colour = CALL_COLOURS[_call_of(row)]
    style = dict(facecolor="none", edgecolor=colour, alpha=0.6, lw=0.8, zorder=3)
    if np.isfinite(cxx) and np.isfinite(cyy):
        cxy = _num(row.get("cov_xy_m2"), 0.0)
        cxy = cxy if np.isfinite(cxy) else 0.0
        vals, vecs = np.linalg.eigh(np.array([[cxx, cxy], [cxy, cyy]]))
        angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        return Ellipse((x, y), 2 * math.sqrt(vals[1]), 2 * math.sqrt(max(vals[0], 0.0)),
                       angle=angle, **style)
    sigma = _num(row.get("sigma_m"))
    return Circle((x, y), sigma, **style) if np.isfinite(sigma) and sigma > 0 else None


def render_landing_map(landings: pd.DataFrame, discipline: str, dpi: int = 100) -> CourtMap:
    """The court to scale, landings coloured by call with 1-sigma ellipses, one panel per
    half that hit. Rows without a contact point (NaN x_m/y_m) are left out."""
    fig = _figure(8.0, 7.8, dpi)
    landed = _landed(landings)
    axes = {}
    for i, side in enumerate(("near", "far")):
        ax = fig.add_axes([0.05 + 0.5 * i, 0.035, 0.43, 0.915])
        _draw_court(ax, discipline)
        rows = [r for _, r in landed.iterrows() if hitting_side(float(r["y_m"])) == side]
        for r in rows:
            patch = _sigma_ellipse(r)
            if patch is not None:
                ax.add_patch(patch)
            if _as_bool(r.get("close", is_close(_num(r.get("margin_m")),
                                                 _num(r.get("sigma_m"))))):
                ax.scatter([r["x_m"]], [r["y_m"]], s=110, facecolors="none",
                           edgecolors=CLOSE_RING_COLOUR, linewidths=1.2, zorder=4)
            ax.scatter([r["x_m"]], [r["y_m"]], s=30, c=CALL_COLOURS[_call_of(r)],
                       edgecolors="none", zorder=5)
            ax.annotate(str(r.get("rally", "")), (r["x_m"], r["y_m"]), xytext=(5, 4),
                        textcoords="offset points", fontsize=7, color="black", zorder=6)
        _court_limits(ax)
        ax.set_title(f"hit from the {side} half: {len(rows)} landing(s)", fontsize=10)
        axes[side] = ax
    png = _png(fig)
    return CourtMap(png, {side: _png_affine(ax, fig) for side, ax in axes.items()})


def _court_limits(ax, pad_m: float = 0.6) -> None:
    ax.set_xlim(-court.HALF_WIDTH_DOUBLES_M - pad_m, court.HALF_WIDTH_DOUBLES_M + pad_m)
    ax.set_ylim(-court.HALF_LENGTH_M - pad_m, court.HALF_LENGTH_M + pad_m)
    ax.tick_params(labelsize=7)


def heatmap_edges(pad_m: float = 0.6, cell_m: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges (x, y; metres) of the heat-map grid: the doubles court and ``pad_m``
    around it, cut into cells of about ``cell_m``."""
    hx, hy = court.HALF_WIDTH_DOUBLES_M + pad_m, court.HALF_LENGTH_M + pad_m
    return (np.linspace(-hx, hx, int(round(2 * hx / cell_m)) + 1),
            np.linspace(-hy, hy, int(round(2 * hy / cell_m)) + 1))


def render_heatmaps(landings: pd.DataFrame, discipline: str, dpi: int = 100,
                   pad_m: float = 0.6) -> CourtMap:
    """Landing counts per half that hit, on a grid of about 0.6 m over the court and
    ``pad_m`` around it (so that OUT landings count too); each cell is labelled."""
    fig = _figure(8.0, 7.8, dpi)
    landed = _landed(landings)
    axes = {}
    x_edges, y_edges = heatmap_edges(pad_m)
    hx, hy = x_edges[-1], y_edges[-1]
    x = landed["x_m"].to_numpy(float) if len(landed) else np.zeros(0)
    y = landed["y_m"].to_numpy(float) if len(landed) else np.zeros(0)
    for i, side in enumerate(("near", "far")):
        ax = fig.add_axes([0.05 + 0.5 * i, 0.035, 0.43, 0.915])
        _draw_court(ax, discipline)
        mine = np.array([hitting_side(v) == side for v in y], bool)
        counts, _, _ = np.histogram2d(x[mine], y[mine], bins=[x_edges, y_edges])
        top = max(1.0, float(counts.max(initial=0)))
        ax.imshow(np.where(counts > 0, counts, np.nan).T, origin="lower", cmap="YlOrRd",
                  alpha=0.9, zorder=0.5, extent=(-hx, hx, -hy, hy), vmin=0, vmax=top)
        for ix, iy in zip(*np.nonzero(counts), strict=True):
            ax.text(0.5 * (x_edges[ix] + x_edges[ix + 1]), 0.5 * (y_edges[iy] + y_edges[iy + 1]),
                    str(int(counts[ix, iy])), ha="center", va="center", fontsize=7, zorder=3)
        _court_limits(ax, pad_m)
        ax.set_title(f"hit from the {side} half: {int(mine.sum())} landing(s)", fontsize=10)
        axes[side] = ax
    png = _png(fig)
    return CourtMap(png, {side: _png_affine(ax, fig) for side, ax in axes.items()})


def render_rally_flight(trajectory: pd.DataFrame, shot_table: pd.DataFrame,
                        landing: pd.Series | None, discipline: str, dpi: int = 100) -> bytes:
    """Top and side views of one rally's fitted flight, shots marked, and its speed."""
    fig = _figure(10.0, 6.0, dpi)
    ax_top = fig.add_axes([0.03, 0.07, 0.27, 0.86])
    ax_side = fig.add_axes([0.37, 0.58, 0.61, 0.35])
    ax_speed = fig.add_axes([0.37, 0.08, 0.61, 0.37])
    _draw_court(ax_top, discipline)
    _court_limits(ax_top)
    speed = flight_speed_mps(trajectory)
    colours = colormaps["tab10"]
    shot_ids = trajectory["shot"].to_numpy() if "shot" in trajectory.columns \
        else np.ones(len(trajectory))
    for k, shot_id in enumerate(pd.unique(shot_ids)):
        sel = shot_ids == shot_id
        part = trajectory[sel]
        c = colours(k % 10)
        ax_top.plot(part["x"], part["y"], color=c, lw=1.2, zorder=4)
        ax_side.plot(part["y"], part["z"], color=c, lw=1.2, label=f"shot {shot_id}")
        ax_speed.plot(part["time_s"], speed[sel], color=c, lw=1.2)
    _mark_shots(ax_top, ax_side, shot_table)
    if landing is not None and np.isfinite(_num(landing.get("x_m"))):
        colour = CALL_COLOURS[_call_of(landing)]
        ax_top.scatter([landing["x_m"]], [landing["y_m"]], marker="X", s=60, c=colour,
                       edgecolors="black", linewidths=0.5, zorder=6)
        ax_side.scatter([landing["y_m"]], [0.0], marker="X", s=60, c=colour,
                        edgecolors="black", linewidths=0.5, zorder=6)
    z = trajectory["z"].to_numpy(float)
    _side_view_frame(ax_side, float(np.nanmax(z)) if np.isfinite(z).any() else 0.0)
    ax_speed.set_xlabel("time (s)", fontsize=8)
    ax_speed.set_ylabel("speed (m/s)", fontsize=8)
    ax_speed.tick_params(labelsize=7)
    ax_speed.grid(alpha=0.3)
    ax_top.set_title("top view", fontsize=9)
    return _png(fig)


def _mark_shots(ax_top, ax_side, shot_table: pd.DataFrame, max_named: int = 8) -> None:
    """Hit points numbered; with few shots also their types, apexes and net clearances
    (the table below the figure has them all)."""
    detailed = len(shot_table) <= max_named
    for r in shot_table.itertuples():
        if not np.isfinite(r.hit_y_m):
            continue
        ax_top.scatter([r.hit_x_m], [r.hit_y_m], s=28, c="white", edgecolors="black", zorder=5)
        ax_top.annotate(str(r.shot), (r.hit_x_m, r.hit_y_m), xytext=(4, 3), fontsize=7,
                        textcoords="offset points", zorder=6)
        ax_side.scatter([r.hit_y_m], [r.hit_z_m], s=28, c="white", edgecolors="black", zorder=5)
        ax_side.annotate(f"{r.shot}: {r.type}" if detailed else str(r.shot),
                         (r.hit_y_m, r.hit_z_m), xytext=(4, 4), textcoords="offset points",
                         fontsize=7)
        if not detailed:
            continue
        if np.isfinite(r.apex_y_m) and r.apex_z_m > r.hit_z_m + 0.1:
            ax_side.scatter([r.apex_y_m], [r.apex_z_m], marker="^", s=22, c="dimgrey",
                            zorder=5)
            ax_side.annotate(f"apex {r.apex_z_m:.2f} m", (r.apex_y_m, r.apex_z_m),
                             xytext=(4, 2), textcoords="offset points", fontsize=7,
                             color="dimgrey")
        if np.isfinite(r.net_clearance_m):
            ax_side.scatter([0.0], [r.net_z_m], marker="_", s=60, c="black", zorder=5)
            ax_side.annotate(f"net +{100 * r.net_clearance_m:.0f} cm"
                             if r.net_clearance_m >= 0 else
                             f"net {100 * r.net_clearance_m:.0f} cm", (0.0, r.net_z_m),
                             xytext=(4, -9), textcoords="offset points", fontsize=7)


def _side_view_frame(ax, top_m: float) -> None:
    ax.plot([0, 0], [0, court.NET_HEIGHT_CENTRE_M], color="black", lw=2)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlim(-court.HALF_LENGTH_M - 0.6, court.HALF_LENGTH_M + 0.6)
    ax.set_ylim(0, max(top_m, court.NET_HEIGHT_POSTS_M) * 1.15 + 0.1)
    ax.set_xlabel("y along the court (m), net at 0", fontsize=8)
    ax.set_ylabel("height (m)", fontsize=8)
    ax.set_title("side view", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)


@dataclass(frozen=True)
class CameraCrop:
    """A crop of one camera's frame for the line-call review, with what to draw on it.

    image_rgb : (h, w, 3) uint8 or None if the frame could not be read.
    origin_px : (u0, v0) raw pixel of the crop's top-left pixel centre.
    detections_px : (K, 2) detected centroids (raw pixels) of the last frames before contact.
    flight_px : (M, 2) the fitted flight reprojected (raw pixels), up to the contact point.
    contact_px : (2,) the contact point reprojected.
    """

    camera: str
    frame: int
    image_rgb: np.ndarray | None
    origin_px: tuple[int, int]
    detections_px: np.ndarray
    flight_px: np.ndarray
    contact_px: np.ndarray


def render_line_review(landing: pd.Series, discipline: str, crops: list[CameraCrop],
                       config: ReportConfig = ReportConfig()) -> Rendered:
    """The broadcast-style close-up of one landing, beside the cameras' crops.

    Panel ``closeup`` is in millimetres from the contact point (court x, y directions);
    panels ``left``/``right`` are in the camera's raw pixels.
    """
    n = 1 + len(crops)
    fig = _figure(3.6 * n, 3.9, config.dpi)
    ax = fig.add_axes([0.06 / n, 0.12, 0.82 / n, 0.72])
    _draw_closeup(ax, landing, discipline, _closeup_half_mm(landing, config))
    axes = {"closeup": ax}
    for i, crop in enumerate(crops):
        axes[crop.camera] = fig.add_axes([(i + 1 + 0.06) / n, 0.12, 0.86 / n, 0.72])
        _draw_crop(axes[crop.camera], crop, CALL_COLOURS[_call_of(landing)])
    png = _png(fig)
    return Rendered(png, {name: _png_affine(a, fig) for name, a in axes.items()})


def _closeup_half_mm(landing: pd.Series, config: ReportConfig) -> float:
    """Half-size of the close-up: the configured size, widened (up to 0.6 m) so that the
    nearest line and the in-area edge are in view."""
    x, y = _num(landing.get("x_m")), _num(landing.get("y_m"))
    s = court.nearest_line(x, y)
    to_line = math.hypot(max(s.x_min - x, 0.0, x - s.x_max), max(s.y_min - y, 0.0, y - s.y_max))
    need_m = max(to_line, min(abs(_num(landing.get("margin_m"), 0.0)), 0.6)) + 0.03
    return float(np.clip(1000 * need_m, config.closeup_half_mm, 600.0))


def _draw_closeup(ax, landing: pd.Series, discipline: str, half_mm: float) -> None:
    """Millimetre scale around the contact point: strips, in-area edge, cork footprint."""
    x0, y0 = _num(landing.get("x_m")), _num(landing.get("y_m"))

    def mm(x, y):
        return ((x - x0) * 1000.0, (y - y0) * 1000.0)

    ax.set_facecolor(FLOOR_COLOUR)
    for s in court.LINE_STRIPS:
        (ax_, ay_), (bx, by) = mm(s.x_min, s.y_min), mm(s.x_max, s.y_max)
        ax.add_patch(Rectangle((ax_, ay_), bx - ax_, by - ay_, facecolor=LINE_COLOUR,
                               edgecolor="none", zorder=1))
    area = court.rally_area(discipline)
    (ex, ey), (fx, fy) = mm(area.x_min, area.y_min), mm(area.x_max, area.y_max)
    ax.add_patch(Rectangle((ex, ey), fx - ex, fy - ey, facecolor="none", edgecolor=EDGE_COLOUR,
                           lw=1.0, ls="--", zorder=2))
    ax.text(0.02, 0.02, "dashed: edge of the in-area", transform=ax.transAxes, fontsize=6,
            color=EDGE_COLOUR)
    call = _call_of(landing)
    colour = CALL_COLOURS[call]
    ax.add_patch(Circle((0, 0), SHUTTLE.cork_radius_m * 1000, facecolor=colour,
                        edgecolor="none", zorder=4))
    sigma = _num(landing.get("sigma_m"))
    if np.isfinite(sigma) and sigma > 0:
        ax.add_patch(Circle((0, 0), sigma * 1000, facecolor="none", edgecolor="white",
                            lw=0.8, ls=":", zorder=3))
    px, py = mm(*nearest_edge_point(x0, y0, area))
    ax.plot([0, px], [0, py], color="black", lw=0.8, zorder=5)
    line = court.nearest_line(x0, y0)
    margin = format_margin_mm(_num(landing.get("margin_m")))
    ax.set_xlim(-half_mm, half_mm)
    ax.set_ylim(-half_mm, half_mm)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x from contact (mm)", fontsize=7)
    ax.set_ylabel("y from contact (mm)", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.set_title(f"nearest line: {line.name.replace('_', ' ')}\n{call} {margin}, confidence "
                 f"{format_confidence(_num(landing.get('confidence')))}", fontsize=8)


def _draw_crop(ax, crop: CameraCrop, colour: str) -> None:
    ax.set_title(f"{crop.camera} camera, frame {crop.frame}", fontsize=8)
    ax.tick_params(labelsize=6)
    if crop.image_rgb is None:
        ax.text(0.5, 0.5, "video frame not available", ha="center", va="center",
                transform=ax.transAxes, fontsize=8)
        return
    h, w = crop.image_rgb.shape[:2]
    u0, v0 = crop.origin_px
    ax.imshow(crop.image_rgb, extent=(u0 - 0.5, u0 + w - 0.5, v0 + h - 0.5, v0 - 0.5),
              interpolation="nearest")
    if len(crop.flight_px):
        ax.plot(crop.flight_px[:, 0], crop.flight_px[:, 1], color="#00ff66", lw=0.9,
                label="fitted flight")
    if len(crop.detections_px):
        ax.scatter(crop.detections_px[:, 0], crop.detections_px[:, 1], marker="+", s=30,
                   c="#ffee00", linewidths=0.9, label="detections")
    if np.isfinite(crop.contact_px).all():
        ax.scatter([crop.contact_px[0]], [crop.contact_px[1]], marker="o", s=40,
                   facecolors="none", edgecolors=colour, linewidths=1.2)
    ax.set_xlim(u0 - 0.5, u0 + w - 0.5)
    ax.set_ylim(v0 + h - 0.5, v0 - 0.5)


# --- video ------------------------------------------------------------------------------


def _review_window(trajectory: pd.DataFrame, landing: pd.Series, frames_before: int):
    """This landing's last trajectory rows before contact, and its contact frame index."""
    frame = _num(landing.get("frame"))
    last = int(math.floor(frame)) if np.isfinite(frame) else -1
    if trajectory.empty or last < 0:
        return trajectory.iloc[0:0], last
    f = trajectory["frame"].to_numpy(float)
    sel = (f <= frame) & (f >= last - frames_before)
    if "rally" in trajectory.columns and "rally" in landing.index:
        sel &= trajectory["rally"].to_numpy() == landing["rally"]
    return trajectory[sel].sort_values("frame"), last


def _crop_plan(camera_name: str, camera: CameraModel, window: pd.DataFrame,
               landing: pd.Series, frame: int, config: ReportConfig) -> dict:
    """Where to cut one camera's crop and what to draw on it (no video read yet)."""
    contact = np.array([[_num(landing.get("x_m")), _num(landing.get("y_m")),
                         SHUTTLE.cork_radius_m]])
    xyz = window[["x", "y", "z"]].to_numpy(float) if len(window) else np.zeros((0, 3))
    flight = camera.project(np.vstack([xyz, contact])) if np.isfinite(contact).all() \
        else camera.project(xyz)
    cols = [f"u_{camera_name}", f"v_{camera_name}"]
    det = window[cols].to_numpy(float) if set(cols) <= set(window.columns) \
        else np.zeros((0, 2))
    det = det[np.isfinite(det).all(axis=1)]
    contact_px = camera.project(contact)[0]
    pts = np.vstack([flight, det]) if len(det) else flight
    pts = pts[np.isfinite(pts).all(axis=1) & camera.in_image(pts)]
    w, h = camera.image_size
    centre = contact_px if np.isfinite(contact_px).all() and camera.in_image(contact_px)[0] \
        else (pts.mean(axis=0) if len(pts) else np.array([w / 2, h / 2]))
    reach = np.abs(pts - centre).max(initial=0.0) + 8 if len(pts) else 0.0
    half = int(np.clip(reach, config.crop_min_half_px, config.crop_max_half_px))
    u0 = int(np.clip(round(centre[0]) - half, 0, max(w - 2 * half, 0)))
    v0 = int(np.clip(round(centre[1]) - half, 0, max(h - 2 * half, 0)))
    return {"camera": camera_name, "frame": frame, "box": (u0, v0, 2 * half, 2 * half),
            "detections": det, "flight": flight[np.isfinite(flight).all(axis=1)],
            "contact": contact_px}


def read_video_frames(path: Path, wanted: dict[int, list[Callable[[np.ndarray], None]]],
                      max_skip_frames: int = 90) -> int:
    """Decode the wanted frame indices of a video in order and hand each to its consumers.

    wanted : {frame index: [callback(frame_bgr)]}. Short gaps are skipped by decoding
    forward (exact); longer ones seek with CAP_PROP_POS_FRAMES. Only one frame is held at a
    time. Returns how many frames were delivered.
    """
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        return 0
    delivered, position = 0, 0  # position: the index the next read() returns
    try:
        for index in sorted(i for i in wanted if i >= 0):
            gap = index - position
            if gap < 0 or gap > max_skip_frames:
                cap.set(cv2.CAP_PROP_POS_FRAMES, index)
            else:
                for _ in range(gap):
                    cap.grab()
            ok, image = cap.read()
            position = index + 1
            if not ok:
                continue
            for consume in wanted[index]:
                consume(image)
            delivered += 1
    finally:
        cap.release()
    return delivered


def camera_crops(landings: pd.DataFrame, trajectory: pd.DataFrame,
                 cameras: dict[str, CameraModel], video_paths: dict[str, Path] | None,
                 right_offset_frames: float = 0.0,
                 config: ReportConfig = ReportConfig()) -> dict[int, list[CameraCrop]]:
    """{landings row position: [CameraCrop per camera]} for every landing with a contact.

    The left crop is of the last frame at or before contact; the right camera's frame is
    that index plus ``right_offset_frames`` (match.json). Frames are read in order, one at a
    time; only the crops are kept.
    """
    plans: dict[int, list[dict]] = {}
    for pos, (_, landing) in enumerate(landings.iterrows()):
        if not np.isfinite(_num(landing.get("x_m"))):
            continue
        window, frame = _review_window(trajectory, landing, config.review_frames_before)
        if frame < 0:
            continue
        plans[pos] = []
        for name, cam in cameras.items():
            f = frame + (int(round(right_offset_frames)) if name == "right" else 0)
            plans[pos].append(_crop_plan(name, cam, window, landing, f, config))
    images: dict[tuple[int, str], np.ndarray] = {}
    for name in cameras:
        path = (video_paths or {}).get(name)
        if path is None or not Path(path).is_file():
            continue
        wanted: dict[int, list] = {}
        for pos, items in plans.items():
            for plan in items:
                if plan["camera"] == name:
                    wanted.setdefault(plan["frame"], []).append(_cutter(images, pos, plan))
        read_video_frames(Path(path), wanted)
    return {pos: [_crop_from_plan(p, images.get((pos, p["camera"]))) for p in items]
            for pos, items in plans.items()}


def _cutter(images: dict, pos: int, plan: dict) -> Callable[[np.ndarray], None]:
    def cut(frame_bgr: np.ndarray) -> None:
        u0, v0, w, h = plan["box"]
        piece = frame_bgr[v0:v0 + h, u0:u0 + w]
        images[(pos, plan["camera"])] = cv2.cvtColor(piece, cv2.COLOR_BGR2RGB)

    return cut


def _crop_from_plan(plan: dict, image: np.ndarray | None) -> CameraCrop:
    u0, v0, _, _ = plan["box"]
    return CameraCrop(plan["camera"], plan["frame"], image, (u0, v0), plan["detections"],
                      plan["flight"], plan["contact"])


def write_replay_video(out_path: Path, video_path: Path, camera: CameraModel,
                       trajectory: pd.DataFrame, landings: pd.DataFrame,
                       config: ReportConfig = ReportConfig(),
                       progress: Progress | None = None) -> Path | None:
    """The camera's stream with the fitted flight and the landing markers drawn on it.

    Streams frame by frame (memory flat in the match length) into an H.264 file that web
    browsers play (``video.VideoWriter``; MPEG-4 part 2 where PyAV has no libx264), written
    under a temporary name and renamed when complete.
    Returns the path, or None if the video cannot be read or written.
    """
    cap = cv2.VideoCapture(str(video_path))
    if not cap.isOpened():
        return None
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    overlay = _ReplayOverlay(camera, trajectory, landings, fps, config)
    tmp = out_path.with_name(f".{out_path.stem}.partial{out_path.suffix}")
    writer = None
    index = 0
    try:
        while True:
            ok, image = cap.read()
            if not ok:
                break
            if writer is None:
                writer = VideoWriter(tmp, fps, image.shape[1::-1])
                if not writer.opened:
                    return None
            overlay.draw(image, index)
            writer.write(image)
            index += 1
            if progress is not None and index % 25 == 0:
                progress("replay video", index, total)
    finally:
        cap.release()
        if writer is not None:
            writer.close()
    if writer is None or index == 0:
        tmp.unlink(missing_ok=True)
        return None
    os.replace(tmp, out_path)
    return out_path


class _ReplayOverlay:
    """Per-frame drawing for the replay: the flight trail and the landing markers."""

    def __init__(self, camera: CameraModel, trajectory: pd.DataFrame, landings: pd.DataFrame,
                 fps: float, config: ReportConfig) -> None:
        self.trail = config.replay_trail_frames
        traj = trajectory.sort_values("frame") if len(trajectory) else trajectory
        self.frames = traj["frame"].to_numpy(float) if len(traj) else np.zeros(0)
        self.rally = traj["rally"].to_numpy() if "rally" in traj.columns \
            else np.zeros(len(traj))
        xyz = traj[["x", "y", "z"]].to_numpy(float) if len(traj) else np.zeros((0, 3))
        self.uv = camera.project(xyz)
        self.markers = []
        hold = int(round(config.replay_hold_s * fps))
        for _, r in _landed(landings).iterrows():
            ring = _floor_ring(float(r["x_m"]), float(r["y_m"]),
                               max(_num(r.get("sigma_m"), 0.0), SHUTTLE.cork_radius_m))
            uv = camera.project(ring)
            if not np.isfinite(uv).all():
                continue
            call = _call_of(r)
            start = _num(r.get("frame"), -1)
            text = f"{call} {format_margin_mm(_num(r.get('margin_m')))}"
            self.markers.append((start, start + hold, uv, _bgr(CALL_COLOURS[call]), text))

    def draw(self, image: np.ndarray, index: int) -> None:
        scale = max(1, round(image.shape[0] / 360))  # line widths and text grow with the image
        lo, hi = np.searchsorted(self.frames, [index - self.trail, index], side="right")
        if hi > lo:
            same = self.rally[lo:hi] == self.rally[hi - 1]
            pts = self.uv[lo:hi][same]
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts):
                fixed = np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2)
                cv2.polylines(image, [fixed], False, (0, 255, 102), scale, cv2.LINE_AA,
                              shift=4)
                cv2.circle(image, tuple(int(v) for v in np.round(pts[-1])), 3 * scale,
                           (0, 255, 255), scale, cv2.LINE_AA)
            cv2.putText(image, f"rally {self.rally[hi - 1]}", (8 * scale, 16 * scale),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, (255, 255, 255), scale,
                        cv2.LINE_AA)
        for start, end, uv, colour, text in self.markers:
            if start <= index <= end:
                ring = np.round(uv).astype(np.int32).reshape(-1, 1, 2)
                cv2.polylines(image, [ring], True, colour, 2 * scale, cv2.LINE_AA)
                org = (int(uv[:, 0].max()) + 4 * scale, int(uv[:, 1].min()))
                cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale, colour,
                            scale, cv2.LINE_AA)


def _floor_ring(x_m: float, y_m: float, radius_m: float, n: int = 24) -> np.ndarray:
    """(n, 3) points of a circle on the floor (court frame, metres)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([x_m + radius_m * np.cos(a), y_m + radius_m * np.sin(a),
                            np.zeros(n)])


def _bgr(hex_colour: str) -> tuple[int, int, int]:
    h = hex_colour.lstrip("#")
    r, g, b = (int(h[i:i + 2], 16) for i in (0, 2, 4))
    return (b, g, r)


# --- the page ---------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;max-width:1280px;color:#222}
h1{margin-bottom:4px} h2{border-bottom:1px solid #ccc;padding-bottom:2px;margin-top:32px}
table.data{border-collapse:collapse;font-size:13px;margin:8px 0}
table.data td,table.data th{border:1px solid #ccc;padding:2px 8px;text-align:right}
img{max-width:100%;height:auto;display:block;margin:8px 0}
video{max-width:100%;display:block;margin:8px 0;background:#000}
video.landing-replay{width:640px;aspect-ratio:16/9}
.IN{color:#0077aa;font-weight:bold}.OUT{color:#cc0033;font-weight:bold}
.close{background:#ffd400;padding:0 4px;border-radius:3px}
.muted{color:#666;font-size:13px}
"""

# Sets body[data-images] once the page has loaded: "ok N" if every image decoded, else
# "broken K of N". Harmless for a reader; the headless-browser test reads it.
_IMAGE_CHECK = """<script>
window.addEventListener("load", function () {
  var imgs = document.images, broken = 0;
  for (var i = 0; i < imgs.length; i++) {
    if (!(imgs[i].complete && imgs[i].naturalWidth > 0)) { broken++; }
  }
  document.body.setAttribute("data-images",
    broken ? "broken " + broken + " of " + imgs.length : "ok " + imgs.length);
});
// each landing's replay plays slowed down
document.querySelectorAll("video.landing-replay").forEach(function (v) {
  var rate = parseFloat(v.getAttribute("data-rate")) || 1;
  v.defaultPlaybackRate = rate;
  v.playbackRate = rate;
});
// how far the match's replay video got (a test opens the page and reads this)
(function () {
  var v = document.getElementById("replay");
  if (!v) { return; }
  function mark(state) {
    document.body.setAttribute("data-replay", state + " " + v.videoWidth + "x" +
      v.videoHeight + " " + (v.duration || 0).toFixed(2) + " s");
  }
  v.addEventListener("loadedmetadata", function () { mark("metadata"); });
  v.addEventListener("loadeddata", function () { mark("loaded"); });
  v.addEventListener("error", function () {
    document.body.setAttribute("data-replay", "error " + (v.error ? v.error.code : ""));
  });
  if (v.readyState >= 2) { mark("loaded"); } else if (v.readyState >= 1) { mark("metadata"); }
})();
</script>"""


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _table(df: pd.DataFrame) -> str:
    return df.to_html(index=False, escape=True, na_rep="—", classes="data", border=0)


def _info_value(info: dict, *fragments: str):
    for key, value in info.items():
        if any(f in key.lower() for f in fragments):
            return value
    return None


def summary_table(match_name: str, landings: pd.DataFrame, trajectory: pd.DataFrame,
                  cameras: dict[str, CameraModel], info: dict) -> pd.DataFrame:
    """The match summary as (item, value) rows, every value already a string."""
    calls = landings["call"].astype(str).str.upper() if "call" in landings.columns \
        else pd.Series(dtype=str)
    n_in, n_out = int((calls == "IN").sum()), int((calls == "OUT").sum())
    close = sum(_row_close(r) for _, r in landings.iterrows())
    rms = _info_value(info, "rms")
    rms = dict(rms) if isinstance(rms, dict) else ({} if rms is None else {"rig": rms})
    for name, cam in cameras.items():
        rms.setdefault(name, cam.rms_px)
    processed = _num(_info_value(info, "processed"))
    with_point = _num(_info_value(info, "with_point", "with_3d", "3d"))
    if not np.isfinite(with_point) and "measured" in trajectory.columns:
        with_point = float(pd.to_numeric(trajectory["measured"], errors="coerce").sum())
    share = f"{with_point:.0f} of {processed:.0f} ({100 * with_point / processed:.1f}%)" \
        if np.isfinite(processed) and processed > 0 and np.isfinite(with_point) \
        else (f"{with_point:.0f}" if np.isfinite(with_point) else "—")
    rows = [
        ("match", match_name),
        ("software version", str(_info_value(info, "version") or hawkeye.__version__)),
        ("discipline", str(info.get("discipline", "—"))),
        ("frame rate", f"{_num(info.get('fps')):.2f} fps" if "fps" in info else "—"),
        ("rallies", str(len(landings))),
        ("calls", f"{n_in} IN, {n_out} OUT, {len(landings) - n_in - n_out} without a call"),
        ("close calls (|margin| < 2 sigma)", str(close)),
    ]
    rows += [(f"calibration RMS, {k}", f"{_num(v):.2f} px" if np.isfinite(_num(v)) else "—")
             for k, v in rms.items()]
    rows.append(("frames with a 3D point", share))
    known = ("version", "discipline", "fps", "rms", "processed", "with_point")
    rows += [(k, str(v)) for k, v in info.items()
             if v is not None and not any(s in k for s in known)]
    return pd.DataFrame(rows, columns=["item", "value"])


def _text(value) -> str:
    return "" if value is None or (not isinstance(value, str) and pd.isna(value)) \
        else str(value)


def _row_close(row) -> bool:
    if "close" in row.index and not pd.isna(row["close"]):
        return _as_bool(row["close"])
    return is_close(_num(row.get("margin_m")), _num(row.get("sigma_m")))


def rallies_table(landings: pd.DataFrame, delays: pd.DataFrame | None = None) -> pd.DataFrame:
    """The rally table of the page: call, margin in mm, sigma, confidence, close, status;
    with ``delays`` (live.call_delays), when the stream first and finally called each
    landing (seconds after the floor contact)."""
    rows = []
    called = {} if delays is None else {
        d.rally: f"{d.first_s:.2f} / {d.final_s:.2f}" + ("" if d.first_same else " (changed)")
        for d in delays.itertuples()}
    for _, r in landings.iterrows():
        y = _num(r.get("y_m"))
        rows.append({
            "rally": r.get("rally", ""),
            "time (s)": f"{_num(r.get('time_s')):.2f}",
            "x (m)": f"{_num(r.get('x_m')):.3f}",
            "y (m)": f"{y:.3f}",
            "hit from": hitting_side(y) if np.isfinite(y) else "—",
            "call": str(r.get("call", "—")) if not pd.isna(r.get("call")) else "—",
            "margin": format_margin_mm(_num(r.get("margin_m"))),
            "sigma": format_margin_mm(_num(r.get("sigma_m"))).lstrip("+"),
            "confidence": format_confidence(_num(r.get("confidence"))),
            "close": "close" if _row_close(r) else "",
            "status": _text(r.get("status")) + (f" ({_text(r.get('reason'))})"
                                                 if _text(r.get("reason")) else ""),
        })
        if called:
            rows[-1]["called live, first / final (s)"] = called.get(r.get("rally"), "—")
    return pd.DataFrame(rows).replace("nan", "—")


def _rally_rows(df: pd.DataFrame, rally) -> pd.DataFrame:
    if df.empty or "rally" not in df.columns:
        return df.iloc[0:0]
    return df[pd.to_numeric(df["rally"], errors="coerce") == rally]


def _rally_section(landing: pd.Series, trajectory: pd.DataFrame, shots: pd.DataFrame,
                   crops: list[CameraCrop] | None, discipline: str,
                   config: ReportConfig, replay_link: str | None = None) -> str:
    rally = landing.get("rally")
    traj = _rally_rows(trajectory, rally)
    if "time_s" in traj.columns:
        traj = traj.sort_values("time_s")
    table = rally_shot_table(traj, _rally_rows(shots, rally), landing)
    call = _call_of(landing) if np.isfinite(_num(landing.get("x_m"))) else None
    parts = [f'<section id="rally-{html.escape(str(rally))}"><h2>Rally {html.escape(str(rally))}'
             "</h2>", _call_line(landing, call)]
    if len(traj) and {"x", "y", "z"} <= set(traj.columns):
        parts.append(_img(render_rally_flight(traj, table, landing, discipline, config.dpi),
                          f"rally {rally} flight"))
    if len(table):
        parts.append(_table(_shot_display(table)))
    if call is not None:
        parts.append("<h3>Line-call review</h3>")
        parts.append(_img(render_line_review(landing, discipline, crops or [], config).png,
                          f"rally {rally} line-call review"))
    parts.append(_landing_replay(landing, replay_link, config))
    parts.append("</section>")
    return "\n".join(parts)


def _landing_replay(landing: pd.Series, replay_link: str | None, config: ReportConfig) -> str:
    """The replay video's stretch around this rally's floor contact (a media fragment
    ``#t=start,end``, so only that stretch plays), at ``replay_slow_rate``; empty without a
    replay or a contact time."""
    t = _num(landing.get("time_s"))
    if not replay_link or not np.isfinite(t):
        return ""
    start, end = max(t - config.replay_before_s, 0.0), t + config.replay_after_s
    rate = config.replay_slow_rate
    return (f'<p class="muted">The landing in the replay video, {start:.2f}-{end:.2f} s, at '
            f"{rate:g}x speed:</p>"
            f'<video class="landing-replay" controls muted preload="none" '
            f'data-rate="{rate:g}" src="{html.escape(replay_link)}#t={start:.3f},{end:.3f}">'
            "</video>")


def _call_line(landing: pd.Series, call: str | None) -> str:
    if call is None:
        status = landing.get("status", "no contact")
        return f'<p class="muted">No floor contact: {html.escape(str(status))}</p>'
    close = ' <span class="close">CLOSE</span>' if _row_close(landing) else ""
    line = court.nearest_line(float(landing["x_m"]), float(landing["y_m"]))
    return (f'<p><span class="{call}">{call}</span> '
            f'margin <span class="margin">{format_margin_mm(_num(landing.get("margin_m")))}'
            f"</span>, sigma {format_margin_mm(_num(landing.get('sigma_m'))).lstrip('+')}, "
            f"confidence {format_confidence(_num(landing.get('confidence')))}{close}; "
            f"nearest line: {html.escape(line.name.replace('_', ' '))}; contact at x = "
            f"{float(landing['x_m']):.3f} m, y = {float(landing['y_m']):.3f} m, "
            f"frame {_num(landing.get('frame')):.2f}</p>")


def _shot_display(table: pd.DataFrame) -> pd.DataFrame:
    def fmt(values, spec, scale=1.0):
        return [format(v * scale, spec) if np.isfinite(v) else "—" for v in values]

    return pd.DataFrame({
        "shot": table["shot"],
        "hit at (s)": fmt(table["hit_time_s"], ".2f"),
        "from": table["from"],
        "hit height (m)": fmt(table["hit_z_m"], ".2f"),
        "speed off racket (km/h)": fmt(table["speed_mps"], ".0f", 3.6),
        "apex (m)": fmt(table["apex_z_m"], ".2f"),
        "net clearance (cm)": fmt(table["net_clearance_m"], "+.0f", 100.0),
        "type": table["type"],
        "call": table["call"],
    })


def _page(title: str, body: list[str]) -> str:
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        *body, _IMAGE_CHECK, "</body></html>",
    ])


def _footer(summary: pd.DataFrame) -> str:
    items = dict(zip(summary["item"], summary["value"], strict=True))
    rms = ", ".join(f"{k.split(', ')[1]} {v}" for k, v in items.items()
                    if k.startswith("calibration RMS"))
    return (f'<p class="muted">hawkeye {html.escape(items["software version"])}; rig '
            f"calibration RMS {html.escape(rms)}; frames with a 3D point: "
            f"{html.escape(items['frames with a 3D point'])}.</p>")


class _Steps:
    """Adapts a Rich ``Progress`` or a ``(description, done, total)`` callback."""

    def __init__(self, progress) -> None:
        self.progress = progress
        self.tasks: dict[str, object] = {}

    def __call__(self, description: str, done: int, total: int) -> None:
        if self.progress is None:
            return
        if hasattr(self.progress, "add_task"):
            if description not in self.tasks:
                self.tasks[description] = self.progress.add_task(description, total=total)
            self.progress.update(self.tasks[description], completed=done, total=total or None)
        else:
            self.progress(description, done, total)


def _clean(df: pd.DataFrame | None) -> pd.DataFrame:
    return pd.DataFrame() if df is None else df.reset_index(drop=True)


def build_page(match_name: str, landings: pd.DataFrame, trajectory: pd.DataFrame,
               shots: pd.DataFrame, cameras: dict[str, CameraModel], info: dict,
               video_paths: dict[str, Path] | None = None, *, rallies: list | None = None,
               replay_link: str | None = None, config: ReportConfig = ReportConfig(),
               progress=None, live_calls: pd.DataFrame | None = None) -> str:
    """The HTML page: summary, map and tables, and a section per rally (all, or ``rallies``).

    With ``rallies`` given the page is a review page: no match-wide map, only those rallies.
    ``live_calls`` (live.LIVE_CALL_COLUMNS, optional): the calls the stream made; the rally
    table then says when each landing was first and finally called.
    """
    steps = _Steps(progress)
    landings, trajectory, shots = _clean(landings), _clean(trajectory), _clean(shots)
    discipline = str(info.get("discipline", "singles"))
    summary = summary_table(match_name, landings, trajectory, cameras, info)
    chosen = landings if rallies is None else landings[landings["rally"].isin(rallies)]
    title = f"hawkeye: {match_name}" + ("" if rallies is None else
                                         f", review of rally {', '.join(map(str, rallies))}")
    body = [f"<h1>{html.escape(title)}</h1>", "<h2>Match summary</h2>", _table(summary)]
    if rallies is None:
        delays = None if live_calls is None else call_delays(
            live_calls, landings, _num(info.get("fps")))
        body += _map_sections(landings, discipline, config, replay_link, delays)
    steps("camera crops", 0, 1)
    crops = camera_crops(chosen, trajectory, cameras, video_paths,
                         _num(info.get("right_offset_frames"), 0.0), config)
    steps("camera crops", 1, 1)
    for k, (_, landing) in enumerate(chosen.iterrows()):
        body.append(_rally_section(landing, trajectory, shots, crops.get(k), discipline,
                                   config, replay_link))
        steps("rally pages", k + 1, len(chosen))
    body.append(_footer(summary))
    return _page(title, body)


def _map_sections(landings: pd.DataFrame, discipline: str, config: ReportConfig,
                  replay_link: str | None, delays: pd.DataFrame | None = None) -> list[str]:
    legend = " ".join(f'<span class="{c}">&#9679; {c}</span>' for c in CALL_COLOURS)
    out = ["<h2>Landing map</h2>",
           f'<p class="muted">{legend}; rings: 1 sigma; yellow ring: close call '
           "(|margin| &lt; 2 sigma). Lines drawn to scale (40 mm).</p>",
           _img(render_landing_map(landings, discipline, config.dpi).png, "landing map"),
           "<h2>Landing heat map</h2>",
           _img(render_heatmaps(landings, discipline, config.dpi).png, "landing heat map"),
           "<h2>Rallies</h2>"]
    out.append(_table(rallies_table(landings, delays)) if len(landings)
               else '<p class="muted">No rallies.</p>')
    if delays is not None and len(delays):
        out.append('<p class="muted">Called live: seconds of stream from the floor contact to'
                   " the first call (provisional, when the shuttle was seen at rest or its"
                   " track lost at the floor) and to the final call (the rally over for"
                   " good); (changed): the first call differed from the final one.</p>")
    if "rally" in landings.columns and len(landings):
        links = " ".join(f'<a href="#rally-{html.escape(str(r))}">{html.escape(str(r))}</a>'
                         for r in landings["rally"])
        out.append(f"<p>Coaching replay and line-call review of rally: {links}</p>")
    if replay_link:
        out += ["<h2>Replay video</h2>",
                f'<p class="muted">The left camera with the fitted flight and the landings drawn'
                f' (<a href="{html.escape(replay_link)}">{html.escape(replay_link)}</a>); each'
                " rally below replays its landing slowed down.</p>",
                f'<video id="replay" controls preload="metadata" '
                f'src="{html.escape(replay_link)}"></video>']
    return out


def write_report(
    report_dir: Path,
    *,
    match_name: str,
    landings: pd.DataFrame,
    trajectory: pd.DataFrame,
    shots: pd.DataFrame,
    cameras: dict[str, CameraModel],
    info: dict,
    video_paths: dict[str, Path] | None = None,
    progress=None,
    config: ReportConfig = ReportConfig(),
    live_calls: pd.DataFrame | None = None,
) -> Path:
    """Write ``report_dir/report.html`` (and ``replay_left.mp4`` when videos are given and
    ``config.replay_video``). Returns the page's path.

    info : ``version``, ``discipline``, ``fps``, ``calibration_rms_px`` ({camera: px}),
    ``frames_processed``, ``frames_with_point``, ``right_offset_frames`` (else read from the
    match.json beside the left video); any other entry is listed in the summary.
    progress : a Rich ``Progress`` or a callback ``(description, done, total)``.
    live_calls : the calls the stream made (see :func:`build_page`), or None.
    """
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    steps = _Steps(progress)
    if "right_offset_frames" not in info and (video_paths or {}).get("left") is not None:
        info = {**info, "right_offset_frames": _offset_beside(Path(video_paths["left"]))}
    replay = None
    left = (video_paths or {}).get("left")
    if config.replay_video and left is not None and "left" in cameras:
        replay = write_replay_video(report_dir / REPLAY_FILE, Path(left), cameras["left"],
                                    _clean(trajectory), _clean(landings), config, steps)
    page = build_page(match_name, landings, trajectory, shots, cameras, info, video_paths,
                      replay_link=REPLAY_FILE if replay else None, config=config,
                      progress=steps, live_calls=live_calls)
    return _write_text(report_dir / REPORT_FILE, page)


def _offset_beside(left_video: Path) -> float:
    """right_offset_frames of the match.json beside the left video (0 if none): which right
    frame the review crops show."""
    try:
        return Match(left_video.parent).read_info().right_offset_frames
    except InputError:
        return 0.0


def _write_text(path: Path, text: str) -> Path:
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


# --- from an already processed match ----------------------------------------------------


def _read_table(path: Path, required: tuple[str, ...], must_exist: bool) -> pd.DataFrame:
    if not path.is_file():
        if must_exist:
            raise InputError(path, "not found: the match has not been processed yet "
                             "(run `hawkeye process` first)")
        return pd.DataFrame()
    try:
        df = pd.read_csv(path)
    except pd.errors.EmptyDataError:
        df = pd.DataFrame()
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise InputError(path, f"cannot read CSV ({e})") from None
    missing = [c for c in required if c not in df.columns]
    if missing and (must_exist or len(df)):
        raise InputError(path, f"missing columns: {', '.join(missing)}")
    return df


def _folder_info(match: Match, trajectory: pd.DataFrame, cameras: dict) -> dict:
    """The run facts a processed folder can tell: discipline, fps, frames, RMS."""
    meta = match.read_info()
    info = {"version": hawkeye.__version__, "discipline": meta.discipline,
            "right_offset_frames": meta.right_offset_frames,
            "calibration_rms_px": {k: c.rms_px for k, c in cameras.items()}}
    cap = cv2.VideoCapture(str(match.video_path("left")))
    if cap.isOpened():
        info["fps"] = cap.get(cv2.CAP_PROP_FPS)
        info["frames_processed"] = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    if "fps" not in info and len(trajectory) > 1:
        t, f = trajectory["time_s"].to_numpy(float), trajectory["frame"].to_numpy(float)
        info["fps"] = float(np.polyfit(t, f, 1)[0])
    if "measured" in trajectory.columns:
        info["frames_with_point"] = int(pd.to_numeric(trajectory["measured"]).sum())
    extra = match.report_path("info.json")
    if extra.is_file():
        info.update(read_json(extra))
    return info


def write_report_from_folder(match: Match, *, rally: int | None = None,
                             config: ReportConfig = ReportConfig(), progress=None) -> Path:
    """Rebuild a processed match's page from ``reports/<m>/{landings,trajectory,shots}.csv``,
    the match's cameras and videos.

    rally None: ``reports/<m>/report.html`` (and the replay video if ``config.replay_video``).
    rally N: ``reports/<m>/review_rally_N.html``, that rally's coaching replay and review.
    Raises InputError if the match has not been processed or has no such rally.
    """
    landings_path = match.report_path("landings.csv")
    landings = _read_table(landings_path, ("rally", "x_m", "y_m", "call", "margin_m"), True)
    trajectory = _read_table(match.report_path("trajectory.csv"),
                             ("frame", "time_s", "x", "y", "z"), False)
    shots = _read_table(match.report_path("shots.csv"), ("rally", "shot"), False)
    cameras = match.read_cameras()
    info = _folder_info(match, trajectory, cameras)
    videos = {k: match.video_path(k) for k in cameras if match.video_path(k).is_file()}
    if rally is None:
        live = _read_table(match.report_path("live_calls.csv"), tuple(LIVE_CALL_COLUMNS),
                           False)
        return write_report(match.report_dir, match_name=match.name, landings=landings,
                            trajectory=trajectory, shots=shots, cameras=cameras, info=info,
                            video_paths=videos, progress=progress, config=config,
                            live_calls=live if len(live) else None)
    known = pd.to_numeric(landings["rally"], errors="coerce").dropna().astype(int).tolist()
    if rally not in known:
        span = f"rallies {min(known)}..{max(known)}" if known else "no rallies"
        raise InputError(landings_path, f"no rally {rally} ({span})")
    replay = REPLAY_FILE if match.report_path(REPLAY_FILE).is_file() else None
    page = build_page(match.name, landings, trajectory, shots, cameras, info, videos,
                      rallies=[rally], replay_link=replay, config=config, progress=progress)
    return _write_text(match.report_path(f"review_rally_{rally}.html"), page)

