"""The badminton court of the data contract (``shared/spec/formats.md``).

This module is the only place the court's numbers live.

Court frame: origin on the floor below the centre of the net, x along the net,
y along the court length (the net is the plane y = 0), z up; metres.
"Far" means y > 0, "near" y < 0; "left" means x < 0, "right" x > 0.

Lines are 40 mm strips and belong to the area they bound (BWF Law 1.3), so every
in-area below is given to the *outer* edges of its boundary lines. The centre line
is shared equally by the left and right service courts (BWF Laws, court diagram
note), so a service court reaches x = 0 on its inner side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

LINE_WIDTH_M = 0.04

HALF_WIDTH_DOUBLES_M = 3.05
HALF_WIDTH_SINGLES_M = 2.59
HALF_LENGTH_M = 6.70
LONG_SERVICE_DOUBLES_M = 5.94  # outer (back) edge of the doubles long service line
SHORT_SERVICE_M = 1.98  # outer (net-side) edge of the short service line

NET_HEIGHT_CENTRE_M = 1.524
NET_HEIGHT_POSTS_M = 1.55
NET_POST_X_M = HALF_WIDTH_DOUBLES_M  # posts stand on the doubles side lines
NET_TAPE_WIDTH_M = 0.075  # the white tape folded over the top cord (BWF Law 1.10)
NET_DEPTH_M = 0.76  # the net is 760 mm deep

Discipline = Literal["singles", "doubles"]
DISCIPLINES: tuple[str, ...] = ("singles", "doubles")


@dataclass(frozen=True)
class LineStrip:
    """One painted 40 mm line: an axis-aligned rectangle on the floor (metres)."""

    name: str
    x_min: float
    x_max: float
    y_min: float
    y_max: float


def _strips() -> tuple[LineStrip, ...]:
    w, hw = LINE_WIDTH_M, HALF_LENGTH_M
    xd, xs = HALF_WIDTH_DOUBLES_M, HALF_WIDTH_SINGLES_M
    strips = []
    for end, s in (("far", 1.0), ("near", -1.0)):
        for name, outer in (
            ("back_boundary", hw),
            ("doubles_long_service", LONG_SERVICE_DOUBLES_M),
        ):
            lo, hi = sorted((s * outer, s * (outer - w)))
            strips.append(LineStrip(f"{end}_{name}", -xd, xd, lo, hi))
        lo, hi = sorted((s * SHORT_SERVICE_M, s * (SHORT_SERVICE_M + w)))
        strips.append(LineStrip(f"{end}_short_service", -xd, xd, lo, hi))
        lo, hi = sorted((s * SHORT_SERVICE_M, s * hw))
        strips.append(LineStrip(f"{end}_centre", -w / 2, w / 2, lo, hi))
    for side, s in (("right", 1.0), ("left", -1.0)):
        for name, outer in (("doubles_side", xd), ("singles_side", xs)):
            lo, hi = sorted((s * outer, s * (outer - w)))
            strips.append(LineStrip(f"{side}_{name}", lo, hi, -hw, hw))
    return tuple(strips)


LINE_STRIPS: tuple[LineStrip, ...] = _strips()


@dataclass(frozen=True)
class Area:
    """An in-area: an axis-aligned rectangle on the floor, lines included (metres)."""

    name: str
    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | bool:
        """True where (x, y) lies inside or on the boundary (lines are in)."""
        return margin_m(x, y, self) >= 0.0


def rally_area(discipline: str) -> Area:
    """The in-area of a rally (not a serve) for ``singles`` or ``doubles``."""
    check_discipline(discipline)
    hx = HALF_WIDTH_SINGLES_M if discipline == "singles" else HALF_WIDTH_DOUBLES_M
    return Area(f"{discipline}_rally", -hx, hx, -HALF_LENGTH_M, HALF_LENGTH_M)


def service_court(discipline: str, end: str, side: str) -> Area:
    """A service court, lines included.

    end : ``far`` (y > 0) or ``near`` (y < 0), the half of the court it lies in.
    side : ``left`` (x < 0) or ``right`` (x > 0), in the court frame.
    Singles: long and narrow (to the back boundary, singles side line).
    Doubles: short and wide (to the doubles long service line, doubles side line).
    """
    check_discipline(discipline)
    if end not in ("far", "near") or side not in ("left", "right"):
        raise ValueError(f"service court end/side must be far|near and left|right: {end}, {side}")
    if discipline == "singles":
        hx, back = HALF_WIDTH_SINGLES_M, HALF_LENGTH_M
    else:
        hx, back = HALF_WIDTH_DOUBLES_M, LONG_SERVICE_DOUBLES_M
    x_min, x_max = (0.0, hx) if side == "right" else (-hx, 0.0)
    y_min, y_max = (SHORT_SERVICE_M, back) if end == "far" else (-back, -SHORT_SERVICE_M)
    return Area(f"{discipline}_{end}_{side}_service", x_min, x_max, y_min, y_max)


def all_areas() -> tuple[Area, ...]:
    """Every in-area: the two rally areas and the eight service courts."""
    areas = [rally_area(d) for d in DISCIPLINES]
    for d in DISCIPLINES:
        for end in ("far", "near"):
            for side in ("left", "right"):
                areas.append(service_court(d, end, side))
    return tuple(areas)


def receiving_service_court(discipline: str, server_x_m: float, server_y_m: float) -> Area:
    """The service court diagonally opposite the server standing at (x, y).

    The server's half is the sign of y; the receiving court lies in the other half
    and on the other side of the centre line, seen in the court frame.
    """
    end = "far" if server_y_m < 0 else "near"
    side = "left" if server_x_m > 0 else "right"
    return service_court(discipline, end, side)


def margin_m(x: np.ndarray | float, y: np.ndarray | float, area: Area) -> np.ndarray | float:
    """Signed distance (metres) from (x, y) to the edge of ``area``: positive inside.

    A point on the boundary, i.e. on the outer edge of a line, has margin 0 and is IN.
    Outside, the margin is minus the Euclidean distance to the rectangle, so it is
    the true distance also beyond a corner.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    dx = np.maximum(area.x_min - x, x - area.x_max)  # > 0 outside in x
    dy = np.maximum(area.y_min - y, y - area.y_max)
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    inside = -np.maximum(dx, dy)
    m = np.where((dx <= 0) & (dy <= 0), inside, -outside)
    return float(m) if m.ndim == 0 else m


def call_for(margin: np.ndarray | float) -> np.ndarray | str:
    """``IN`` where margin >= 0 (lines are in), else ``OUT``."""
    m = np.asarray(margin)
    out = np.where(m >= 0.0, "IN", "OUT")
    return str(out) if out.ndim == 0 else out


def check_discipline(discipline: str) -> None:
    if discipline not in DISCIPLINES:
        raise ValueError(f"discipline must be 'singles' or 'doubles', not {discipline!r}")


def is_on_line(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """True where the floor point lies on a painted line strip."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    on = np.zeros(np.broadcast(x, y).shape, dtype=bool)
    for s in LINE_STRIPS:
        on |= (x >= s.x_min) & (x <= s.x_max) & (y >= s.y_min) & (y <= s.y_max)
    return on


def nearest_line(x: float, y: float) -> LineStrip:
    """The painted line strip nearest to the floor point (x, y)."""

    def dist(s: LineStrip) -> float:
        dx = max(s.x_min - x, 0.0, x - s.x_max)
        dy = max(s.y_min - y, 0.0, y - s.y_max)
        return float(np.hypot(dx, dy))

    return min(LINE_STRIPS, key=dist)


# --- calibration landmarks -------------------------------------------------------------

# Centre-lines of the painted strips (the middle of each 40 mm strip).
_X_LINES = {  # lines running along y, named by their x
    "left_doubles": -(HALF_WIDTH_DOUBLES_M - LINE_WIDTH_M / 2),
    "left_singles": -(HALF_WIDTH_SINGLES_M - LINE_WIDTH_M / 2),
    "centre": 0.0,
    "right_singles": HALF_WIDTH_SINGLES_M - LINE_WIDTH_M / 2,
    "right_doubles": HALF_WIDTH_DOUBLES_M - LINE_WIDTH_M / 2,
}
_Y_LINES = {  # lines running along x, named by their |y|
    "back": HALF_LENGTH_M - LINE_WIDTH_M / 2,
    "long_service": LONG_SERVICE_DOUBLES_M - LINE_WIDTH_M / 2,
    "short_service": SHORT_SERVICE_M + LINE_WIDTH_M / 2,
}


@dataclass(frozen=True)
class Landmark:
    """A named calibration landmark in the court frame (metres)."""

    name: str
    xyz_m: tuple[float, float, float]

    @property
    def on_floor(self) -> bool:
        return self.xyz_m[2] == 0.0


def _landmarks() -> tuple[Landmark, ...]:
    out = []
    for end, s in (("far", 1.0), ("near", -1.0)):
        for yname, ay in _Y_LINES.items():
            for xname, x in _X_LINES.items():
                if yname == "back" and xname.endswith("doubles"):
                    name = f"{end}_{xname}_corner"  # e.g. far_left_doubles_corner
                else:
                    name = f"{end}_{xname}_{yname}"
                out.append(Landmark(name, (round(x, 6), round(s * ay, 6), 0.0)))
    out.append(Landmark("left_post_top", (-NET_POST_X_M, 0.0, NET_HEIGHT_POSTS_M)))
    out.append(Landmark("right_post_top", (NET_POST_X_M, 0.0, NET_HEIGHT_POSTS_M)))
    out.append(Landmark("net_tape_centre", (0.0, 0.0, NET_HEIGHT_CENTRE_M)))
    return tuple(out)


LANDMARKS: tuple[Landmark, ...] = _landmarks()


def landmark_array(names: list[str] | None = None) -> tuple[list[str], np.ndarray]:
    """Names and (N, 3) court-frame coordinates (metres) of the named landmarks (all if None)."""
    names = [lm.name for lm in LANDMARKS] if names is None else list(names)
    xyz = np.array([LANDMARKS_BY_NAME[n].xyz_m for n in names], dtype=float).reshape(-1, 3)
    return names, xyz


def net_top_height_m(x: np.ndarray | float) -> np.ndarray | float:
    """Height of the top of the net tape at position x along the net (sagging to the centre).

    Modelled as a parabola between 1.55 m at the posts and 1.524 m at the centre.
    """
    x = np.asarray(x, dtype=float)
    t = np.clip(np.abs(x) / NET_POST_X_M, 0.0, 1.0)
    h = NET_HEIGHT_CENTRE_M + (NET_HEIGHT_POSTS_M - NET_HEIGHT_CENTRE_M) * t**2
    return float(h) if h.ndim == 0 else h


# The tape's height along the net is the parabola above to within about this (a net is
# tensioned by hand; its sag and the posts' height vary by millimetres).
NET_TAPE_HEIGHT_SIGMA_M = 0.005

# Points on the top of the net tape, between the posts and the centre. Nothing marks them,
# so they are not clicked (not in LANDMARKS); the court-line finder places them where it
# fits the tape (hawkeye.landmarks).
TAPE_LANDMARKS: tuple[Landmark, ...] = tuple(
    Landmark(f"net_tape_x{x:+.1f}", (x, 0.0, round(net_top_height_m(x), 6)))
    for x in (-2.0, -1.0, 1.0, 2.0))
LANDMARKS_BY_NAME: dict[str, Landmark] = {lm.name: lm for lm in LANDMARKS + TAPE_LANDMARKS}


# A box around the court where a shuttle in play can be (metres), for rejecting
# triangulated points that cannot be a shuttle.
PLAY_VOLUME_M = {
    "x": (-HALF_WIDTH_DOUBLES_M - 2.5, HALF_WIDTH_DOUBLES_M + 2.5),
    "y": (-HALF_LENGTH_M - 3.0, HALF_LENGTH_M + 3.0),
    "z": (-0.05, 12.0),
}
