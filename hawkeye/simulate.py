"""Realistic stereo simulator of badminton matches (rigs, flights, players, rendered videos).

``make_rig`` builds a plausible two-camera rig around the court of ``hawkeye.court``;
``simulate_workspace`` writes a whole workspace of the data contract with its truth.

Time: left frame i shows the instant i / fps (its exposure is centred there); right frame j
shows (j - right_offset_frames) / fps. A rally: the server holds the shuttle still for
0.6-0.9 s, serves (legal about 90 % of the time), the players exchange 3-10 shots (each
designed to land at an aimed point and clear the net, flown with quadratic drag at a Vt of
6.3-7.0 m/s per rally), the last shot lands (IN, OUT, or aimed within 5 cm of a line edge),
lies still about 1.5 s, is picked up (vanishes), and 0.3-0.5 s later the next server holds one.
The landing truth is the cork's floor contact from ``hawkeye.flight.integrate_until_floor``.

Truth files (matches/<match>/truth/): landings.csv (rally, frame, time_s, x_m, y_m, call,
margin_m, aimed_near_line), trajectory.csv (frame, time_s, x, y, z of the cork centre, rally,
shot; one row per left frame in flight), shots.csv (rally, shot, hit_frame, hit_time_s, x, y,
z, vx, vy, vz, speed_mps, type, is_serve, vt_mps, apex_z_m, end, end_time_s, serve_call,
serve_margin_m; the serve call is for where the serve lands or would have landed, against
the service court diagonally opposite the server), cameras.json (the true cameras).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from hawkeye import court, flight
from hawkeye.camera import CameraModel, look_at
from hawkeye.errors import InputError

LAYOUTS: tuple[str, ...] = ("wide", "binocular", "ends")

# Barrel distortion at the image corner, as a fraction of the corner radius: r_u = r_d (1 + d).
CORNER_DISTORTION_FRACTION = 0.03
IMAGE_MARGIN_FRACTION = 0.06  # free border around the court's bounding box in the image


def _framing_points_m() -> np.ndarray:
    """(N, 3) points every camera must see: landmarks, outer corners, posts, air above the court."""
    _, lm = court.landmark_array()
    hx, hy = court.HALF_WIDTH_DOUBLES_M, court.HALF_LENGTH_M
    corners = np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    posts = np.array([[sx * court.NET_POST_X_M, 0.0, z] for sx in (-1, 1) for z in (0.0, 1.55)])
    # the heads of players standing just behind the far corners
    heads = np.array([[sx * hx, hy + 0.3, 1.9] for sx in (-1, 1)])
    # the air the shuttle flies through: without it the image ends just above the far
    # players and most of every clear is out of view (a tracker then sees only fragments);
    # the apex of the highest clears (6-8 m) may still leave the image for a moment
    air = np.array([[0.0, 0.0, 5.0], [-2.6, 0.0, 4.5], [2.6, 0.0, 4.5],
                    [0.0, -4.0, 4.5], [0.0, 4.0, 4.5]])
    return np.vstack([lm, corners, posts, heads, air])


def _aim(centre_m: np.ndarray, target_m: np.ndarray, roll_rad: float) -> np.ndarray:
    """Rotation looking from centre_m so the framing points' box is centred on the axis."""
    pts = _framing_points_m()
    R = look_at(centre_m, target_m, roll_rad)
    for _ in range(4):  # re-aim at the centre of the normalised bounding box
        pc = (pts - centre_m) @ R.T
        xy = pc[:, :2] / pc[:, 2:3]
        mid = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
        d = R.T @ np.array([mid[0], mid[1], 1.0])
        R = look_at(centre_m, centre_m + d, roll_rad)
    return R


def _fit_focal_px(centre_m, R, image_size, cx, cy, margin_frac) -> float:
    """Largest focal length (px) that keeps every framing point inside the image with a margin.

    Barrel distortion only pulls points inwards, so fitting the ideal image is sufficient.
    """
    w, h = image_size
    pc = (_framing_points_m() - centre_m) @ R.T
    xy = pc[:, :2] / pc[:, 2:3]  # normalised ideal coordinates
    m = margin_frac * min(w, h)
    limits = []
    for axis, lo, hi in ((0, -cx + m, w - 1 - cx - m), (1, -cy + m, h - 1 - cy - m)):
        v = xy[:, axis]
        limits.append(np.min(np.where(v > 0, hi / np.maximum(v, 1e-12), np.inf)))
        limits.append(np.min(np.where(v < 0, lo / np.minimum(v, -1e-12), np.inf)))
    return float(min(limits))


def _small_rotation(jit) -> np.ndarray:
    """(3, 3) rotation by a fraction of a degree about each axis (mounting error)."""
    ax, ay, az = np.deg2rad([jit(0.3), jit(0.3), jit(0.3)])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def make_rig(
    layout: str,
    image_size: tuple[int, int] = (1280, 720),
    rng: np.random.Generator | None = None,
) -> dict[str, CameraModel]:
    """A plausible true rig {"left", "right"}, each camera seeing the whole court.

    layout : ``wide`` -- two cameras 4-6 m high behind the two near corners (y < 0);
    ``binocular`` -- a side-by-side pair (baseline about 0.7 m) behind the centre of the
    near end; ``ends`` -- one camera behind each end ("left" behind the near end, "right"
    behind the far end, facing each other across the court). image_size : (w, h) pixels.
    rng : jitters positions, aim, roll, focal length, principal point and distortion (a
    different rig per seed); None gives the nominal rig. Distortion is Tsai barrel (kappa1
    > 0 in the contract's ``x_u = x_d (1 + kappa1 r_d^2)``), scaled so the corner of any
    image size is a few % in.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, not {layout!r}")
    w, h = int(image_size[0]), int(image_size[1])

    def jit(scale: float, size: int | None = None) -> np.ndarray | float:
        if rng is None:
            return np.zeros(size) if size else 0.0
        return rng.uniform(-scale, scale, size) if size else float(rng.uniform(-scale, scale))

    if layout == "wide":
        base = [np.array([-4.3, -10.6, 5.0]), np.array([4.3, -10.6, 5.0])]
        jitter_pos = np.array([0.4, 0.6, 0.6])
    elif layout == "ends":
        base = [np.array([-1.5, -11.0, 5.0]), np.array([1.5, 11.0, 5.0])]
        jitter_pos = np.array([0.8, 0.6, 0.6])
    else:
        half_b = 0.35 + jit(0.1)
        mid = np.array([0.0, -11.8, 5.3]) + jit(1.0, 3) * np.array([0.3, 0.6, 0.6])
        base = [mid - [half_b, 0, 0], mid + [half_b, 0, 0]]
        jitter_pos = np.array([0.02, 0.02, 0.02])
    cams = {}
    for name, nominal in zip(("left", "right"), base, strict=True):
        centre = nominal + jit(1.0, 3) * jitter_pos
        if layout != "binocular" or name == "left":
            target = np.array([0.0, 0.0, 0.0]) + jit(1.0, 3) * np.array([0.5, 0.8, 0.3])
            R_shared = _aim(centre, target, np.deg2rad(jit(1.5)))
        # a binocular pair is mounted (nearly) parallel: the right camera shares the aim
        R = R_shared if name == "left" or layout != "binocular" \
            else _small_rotation(jit) @ R_shared
        pp_default = (0.006, -0.004) if name == "left" else (-0.005, 0.005)
        pp = np.array(pp_default) if rng is None else rng.uniform(-0.012, 0.012, 2)
        cx, cy = (w - 1) / 2 + pp[0] * w, (h - 1) / 2 + pp[1] * h
        margin = IMAGE_MARGIN_FRACTION + (0.0 if rng is None else rng.uniform(0.0, 0.05))
        f = _fit_focal_px(centre, R, (w, h), cx, cy, margin)
        corner_r2 = (w / 2) ** 2 + (h / 2) ** 2
        kappa1 = (CORNER_DISTORTION_FRACTION + jit(0.015)) / corner_r2
        cams[name] = CameraModel(
            image_size=(w, h), f_px=f, cx=cx, cy=cy, R=R, T=-R @ centre, sx=1.0, kappa1=kappa1
        )
    return cams


# === the match: rallies, shots, players ==================================================

SHOT_SPEED_MPS = {  # speed off the racket; drag (Vt ~ 6.7 m/s) needs ~50 m/s for 12 m
    "serve_short": (9.0, 14.0),
    "serve_long": (30.0, 45.0),
    "clear": (35.0, 60.0),
    "lift": (25.0, 50.0),
    "drop": (9.0, 20.0),
    "smash": (40.0, 110.0),
    "net": (3.5, 8.0),
    "drive": (18.0, 35.0),
}
SHOT_ELEVATION_DEG = {  # range searched for the launch angle, and which root is preferred
    "serve_short": ((-10.0, 60.0), "low"),
    "serve_long": ((10.0, 80.0), "high"),
    "clear": ((5.0, 80.0), "high"),
    "lift": ((5.0, 85.0), "high"),
    "drop": ((-45.0, 60.0), "low"),
    "smash": ((-60.0, 10.0), "low"),
    "net": ((-20.0, 85.0), "low"),
    "drive": ((-25.0, 30.0), "low"),
}
HIT_HEIGHT_M = {  # where the receiver meets each shot on its way down
    "serve_short": (0.5, 1.1),
    "serve_long": (2.2, 2.8),
    "clear": (2.2, 2.9),
    "lift": (2.1, 2.8),
    "drop": (0.3, 0.9),
    "smash": (0.4, 1.2),
    "net": (0.35, 1.0),
    "drive": (0.9, 1.7),
}
NET_CLEARANCE_M = 0.06  # cork centre above the tape: skirt radius plus a little
CEILING_CLEARANCE_M = 7.5
HIGH_HIT_M = 1.9  # above this a player can smash, clear or drop


@dataclass(frozen=True)
class Shot:
    """One shot as flown: hit (time s, point m, velocity m/s), its flight, how it ended.

    times_s (K,), pos_m (K, 3), vel_mps (K, 3): the flight on the integrator's fine grid
    (absolute times), from the hit to where it ends (the next hit or floor contact).
    """

    rally: int
    shot: int
    kind: str
    hitter: int
    hit_time_s: float
    hit_m: np.ndarray
    v0_mps: np.ndarray
    vt_mps: float
    times_s: np.ndarray
    pos_m: np.ndarray
    vel_mps: np.ndarray
    end: str  # "hit" (returned by the next player) or "landed"
    serve_landing_m: np.ndarray | None = None  # serves: where it lands (or would have)

    @property
    def is_serve(self) -> bool:
        return self.kind.startswith("serve")

    @property
    def end_time_s(self) -> float:
        return float(self.times_s[-1])


@dataclass(frozen=True)
class Rally:
    """A rally: shots in order, the landing (time s, cork-contact point m), when the shuttle
    is held before the serve and picked up after landing, and the server."""

    number: int
    shots: tuple[Shot, ...]
    hold_from_s: float
    landing_time_s: float
    landing_m: np.ndarray
    pickup_time_s: float
    server: int
    aimed_near_line: bool


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _fly_2d(z0, u0, w0, k, dt, s_net, z_floor, t_max=8.0):
    """Scalar RK4 of the drag flight in its vertical plane (s along the ground, z up).

    Returns (s at floor contact, z when s = s_net (nan if never), apex z). Pure floats:
    fast enough to search launch angles; the flown shot is then integrated by hawkeye.flight.
    """
    g = 9.81
    s, z, u, w = 0.0, z0, u0, w0
    z_net, apex, t = float("nan"), z0, 0.0

    def acc(u, w):
        sp = math.sqrt(u * u + w * w)
        return -k * sp * u, -g - k * sp * w

    while t < t_max:
        a1 = acc(u, w)
        a2 = acc(u + 0.5 * dt * a1[0], w + 0.5 * dt * a1[1])
        a3 = acc(u + 0.5 * dt * a2[0], w + 0.5 * dt * a2[1])
        a4 = acc(u + dt * a3[0], w + dt * a3[1])
        ds = dt * (u + dt * (a1[0] + a2[0] + a3[0]) / 6.0)
        dz = dt * (w + dt * (a1[1] + a2[1] + a3[1]) / 6.0)
        u += dt * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0]) / 6.0
        w += dt * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1]) / 6.0
        s_new, z_new = s + ds, z + dz
        if s < s_net <= s_new:
            z_net = z + (z_new - z) * (s_net - s) / (s_new - s)
        if z_new <= z_floor and w < 0:
            return s + (s_new - s) * (z - z_floor) / (z - z_new), z_net, apex
        s, z, t = s_new, z_new, t + dt
        apex = max(apex, z)
    return float("nan"), z_net, apex


def _launch_angle(p0, target_xy, speed, kind, vt) -> tuple[float | None, float]:
    """Elevation (rad) that lands a shot of ``speed`` from p0 at target_xy, clearing the net.

    Scans the shot's angle range, brackets the roots of range(angle) - distance and refines
    the preferred one (high or low arc) by Brent's method. Returns the angle (None if no
    angle works) and the longest range found (m).
    """
    from scipy.optimize import brentq

    d = np.asarray(target_xy, float) - p0[:2]
    dist = float(np.hypot(*d))
    direction = d / dist
    s_net = -p0[1] / direction[1] if direction[1] * p0[1] < 0 else float("inf")
    x_net = p0[0] + s_net * direction[0] if np.isfinite(s_net) else 0.0
    need_z = float(court.net_top_height_m(x_net)) + NET_CLEARANCE_M
    k = 9.81 / vt**2
    r = flight.SHUTTLE.cork_radius_m
    (lo, hi), prefer = SHOT_ELEVATION_DEG[kind]

    def miss(theta, dt=2e-3):
        s, z_net, apex = _fly_2d(
            p0[2], speed * math.cos(theta), speed * math.sin(theta), k, dt, s_net, r
        )
        return (s if np.isfinite(s) else -1.0) - dist, z_net, apex

    thetas = np.deg2rad(np.linspace(lo, hi, 12))
    vals = [miss(t, 1e-2) for t in thetas]
    roots = []
    for i in range(len(thetas) - 1):
        if vals[i][0] * vals[i + 1][0] < 0 and vals[i][0] > -dist and vals[i + 1][0] > -dist:
            roots.append((thetas[i], thetas[i + 1]))
    if prefer == "high":
        roots = roots[::-1]
    for a, b in roots:
        try:
            theta = brentq(lambda t: miss(t)[0], a, b, xtol=1e-6)
        except ValueError:  # the bracket came from the coarse step; the fine one disagrees
            continue
        _, z_net, apex = miss(theta)
        clears = not np.isfinite(s_net) or (np.isfinite(z_net) and z_net >= need_z)
        if clears and apex < CEILING_CLEARANCE_M:
            return float(theta), dist + max(v[0] for v in vals)
    return None, dist + max(v[0] for v in vals)


def _hermite(times, pos, vel, t) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation of positions (and velocities) on a fine grid at times t."""
    t = np.atleast_1d(np.asarray(t, float))
    i = np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2)
    h = times[i + 1] - times[i]
    s = ((t - times[i]) / h)[:, None]
    p0, p1, m0, m1 = pos[i], pos[i + 1], vel[i] * h[:, None], vel[i + 1] * h[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    p = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
    dp = (
        (6 * s**2 - 6 * s) * p0
        + (3 * s**2 - 4 * s + 1) * m0
        + (-6 * s**2 + 6 * s) * p1
        + (3 * s**2 - 2 * s) * m1
    ) / h[:, None]
    return p, dp


_FACING = {-1: np.array([0.0, 1.0, 0.0]), 1: np.array([0.0, -1.0, 0.0])}
_RIGHT = {-1: np.array([1.0, 0.0, 0.0]), 1: np.array([-1.0, 0.0, 0.0])}  # facing x up


def _facing(side: int) -> np.ndarray:
    """Horizontal unit vector a player on ``side`` (-1 near, +1 far) faces: the net."""
    return _FACING[int(side)]


def _right_of(side: int) -> np.ndarray:
    """The racket-hand side of a player on ``side`` (facing x up)."""
    return _RIGHT[int(side)]


def _feet_for_hit(hit_m: np.ndarray, side: int) -> np.ndarray:
    """Where a right-handed player stands to meet the shuttle at hit_m (racket side, behind)."""
    low = hit_m[2] < 1.2
    back = 0.35 if low else 0.12
    xy = hit_m[:2] - 0.5 * _right_of(side)[:2] - back * _facing(side)[:2]
    xy[1] = side * max(side * xy[1], 0.35)
    return xy


@dataclass(frozen=True)
class PlayerTrack:
    """One player over the whole match: feet key positions (m) and racket hits."""

    side: int  # -1 near end (y < 0), +1 far end
    look: object  # render.PlayerLook
    key_times_s: np.ndarray
    key_xy_m: np.ndarray
    hit_times_s: np.ndarray
    hit_m: np.ndarray

    def feet_at(self, t: float | np.ndarray) -> np.ndarray:
        """Feet (2,) m at time t (s), or (T, 2) at times t (T,)."""
        tt = np.asarray(t, float)
        kt = self.key_times_s
        i = np.clip(np.searchsorted(kt, tt) - 1, 0, len(kt) - 2)
        a = np.clip((tt - kt[i]) / np.maximum(kt[i + 1] - kt[i], 1e-9), 0.0, 1.0)[..., None]
        a = a * a * (3 - 2 * a)  # ease in and out between key positions
        return (1 - a) * self.key_xy_m[i] + a * self.key_xy_m[i + 1]

    def poses(self, t: np.ndarray) -> dict:
        """The pose at times t (T,) s: feet (T, 2), facing (3,), hand and racket head
        (T, 3) m, stride (T,) m. The racket swings to each hit point within 0.3 s of it."""
        t = np.asarray(t, float)
        feet = self.feet_at(t)
        speed = np.linalg.norm(self.feet_at(t + 0.02) - self.feet_at(t - 0.02), axis=1) / 0.04
        h = self.look.height_m
        fac, right = _facing(self.side), _right_of(self.side)
        shoulder = np.column_stack([feet, np.full(len(t), 0.82 * h)]) + 0.21 * right
        ready = shoulder + 0.35 * fac + 0.1 * right + np.array([0.0, 0.0, 0.15])
        head = ready
        if len(self.hit_times_s):
            j = np.argmin(np.abs(self.hit_times_s[None, :] - t[:, None]), axis=1)
            w = np.maximum(0.0, 1.0 - np.abs(t - self.hit_times_s[j]) / 0.3)[:, None]
            head = np.where(w > 0, (1 - w) * ready + w * self.hit_m[j], ready)
        reach = head - shoulder
        dist = np.linalg.norm(reach, axis=1, keepdims=True)
        hand = shoulder + reach * np.minimum(0.62, np.maximum(dist - 0.45, 0.2)) / np.maximum(
            dist, 1e-6)
        close = np.linalg.norm(head - hand, axis=1, keepdims=True) < 0.3
        head = np.where(close, hand + 0.45 * reach / np.maximum(dist, 1e-12), head)
        stride = 0.22 * np.sin(2 * np.pi * 2.2 * t) * np.minimum(speed / 3.0, 1.0)
        return {"feet": feet, "facing": fac, "hand": hand, "head": head, "stride": stride}


@dataclass(frozen=True)
class Scene:
    """Everything that moves, over [0, duration_s]: rallies (shuttle) and players."""

    rallies: tuple[Rally, ...]
    players: tuple[PlayerTrack, ...]
    duration_s: float
    discipline: str

    def shuttle_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cork centres (K, 3) m, unit axes cork -> skirt (K, 3), visible (K,) at times t_s."""
        t = np.atleast_1d(np.asarray(t_s, float))
        pos = np.full((len(t), 3), np.nan)
        axis = np.tile([0.0, 0.0, 1.0], (len(t), 1))
        starts = np.array([r.hold_from_s for r in self.rallies])
        for ri in np.unique(np.searchsorted(starts, t, side="right") - 1):
            if ri >= 0:
                self._rally_shuttle(self.rallies[ri], t, pos, axis)
        return pos, axis, np.isfinite(pos[:, 0])

    @staticmethod
    def _rally_shuttle(r: Rally, t: np.ndarray, pos: np.ndarray, axis: np.ndarray) -> None:
        serve = r.shots[0]
        held = (t >= r.hold_from_s) & (t < serve.hit_time_s)
        pos[held] = serve.hit_m
        for sh in r.shots:
            m = (t >= sh.hit_time_s) & (t <= sh.end_time_s)
            if m.any():
                p, v = _hermite(sh.times_s, sh.pos_m, sh.vel_mps, t[m])
                pos[m] = p
                axis[m] = -v / np.linalg.norm(v, axis=1, keepdims=True)
        lying = (t > r.landing_time_s) & (t < r.pickup_time_s)
        if lying.any():
            v = r.shots[-1].vel_mps[-1]
            back = -_unit([v[0], v[1], 0.0])
            tilt = math.radians(16.0)
            pos[lying] = r.landing_m
            axis[lying] = math.cos(tilt) * back + math.sin(tilt) * np.array([0, 0, 1.0])


def _serve_setup(discipline: str, side: int, rng: np.random.Generator, n_players: int):
    """Feet of all players for a serve from ``side``; server, receiver; hit point (m)."""
    sx = rng.choice([-1.0, 1.0])  # which service court the server stands in
    singles = discipline == "singles"
    server_xy = (
        np.array([sx * rng.uniform(0.4, 1.1), side * rng.uniform(2.6, 3.4)])
        if singles
        else np.array([sx * rng.uniform(0.3, 0.9), side * rng.uniform(2.2, 2.6)])
    )
    area = court.receiving_service_court(discipline, server_xy[0], server_xy[1])
    rx = 0.5 * (area.x_min + area.x_max) * rng.uniform(0.6, 0.9)
    ry = -side * (rng.uniform(2.8, 3.6) if singles else rng.uniform(2.3, 2.8))
    receiver_xy = np.array([rx, ry])
    feet = {}
    per_side = n_players // 2
    near = list(range(per_side))
    far = list(range(per_side, n_players))
    servers, receivers = (near, far) if side < 0 else (far, near)
    server = servers[int(rng.integers(per_side))]
    receiver = receivers[int(rng.integers(per_side))]
    feet[server] = server_xy
    feet[receiver] = receiver_xy
    for p in servers:
        if p != server:
            feet[p] = np.array([-sx * 0.7, side * 4.4])
    for p in receivers:
        if p != receiver:
            feet[p] = np.array([-np.sign(rx) * 0.8, -side * 4.6])
    hit = np.array(
        [
            *(server_xy + 0.35 * _facing(side)[:2] + 0.3 * _right_of(side)[:2]),
            rng.uniform(0.85, 1.1),
        ]
    )
    return feet, server, receiver, hit, area


def _serve_target(discipline, area, side, rng, fault: bool) -> np.ndarray:
    """A serve's aim: inside the receiving court ``area`` or, for a fault, just outside it."""
    rs = -side  # receiving half
    x = rng.uniform(area.x_min + 0.25, area.x_max - 0.25)
    long = rng.random() < (0.55 if discipline == "singles" else 0.2)
    back = area.y_max if rs > 0 else -area.y_min
    y = rng.uniform(back - 0.9, back - 0.2) if long else rng.uniform(2.1, 2.6)
    if fault:
        how = rng.choice(["short", "wide", "long"])
        if how == "short":
            y = rng.uniform(1.5, 1.93)
        elif how == "long":
            y = back + rng.uniform(0.05, 0.4)
        else:
            outer = area.x_max if area.x_min >= 0 else area.x_min
            x = outer + np.sign(outer) * rng.uniform(0.05, 0.4)
    return np.array([x, rs * y])


def _final_target(discipline, side_to, rng, near_line: bool) -> tuple[np.ndarray, bool]:
    """Where the rally's last shot is aimed on half ``side_to``: IN, OUT or at a line edge."""
    area = court.rally_area(discipline)
    hx = area.x_max
    if near_line:
        o = rng.uniform(-0.05, 0.05)  # outwards from the edge: o <= 0 lands IN
        if rng.random() < 0.6:
            sx = rng.choice([-1.0, 1.0])
            return np.array([sx * (hx + o), side_to * rng.uniform(1.2, 6.3)]), True
        return np.array(
            [rng.uniform(-hx + 0.3, hx - 0.3), side_to * (court.HALF_LENGTH_M + o)]
        ), True
    if rng.random() < 0.6:
        return np.array(
            [rng.uniform(-hx + 0.15, hx - 0.15), side_to * rng.uniform(0.8, 6.5)]
        ), False
    if rng.random() < 0.5:
        sx = rng.choice([-1.0, 1.0])
        return np.array(
            [sx * (hx + rng.uniform(0.08, 0.9)), side_to * rng.uniform(1.5, 6.5)]
        ), False
    return np.array(
        [rng.uniform(-hx, hx), side_to * (court.HALF_LENGTH_M + rng.uniform(0.08, 0.9))]
    ), False


def _rally_target(discipline, side_to, rng) -> np.ndarray:
    hx = court.rally_area(discipline).x_max
    return np.array([rng.uniform(-hx + 0.35, hx - 0.35), side_to * rng.uniform(1.0, 6.3)])


def _kinds_for(hit_m: np.ndarray, target: np.ndarray, rng) -> list[str]:
    """Shot types that fit a hit height and a target depth, most likely first."""
    depth = abs(target[1])
    if hit_m[2] >= HIGH_HIT_M:
        first = "clear" if depth > 4.8 else ("smash" if depth > 2.8 else "drop")
        if first == "smash" and rng.random() < 0.25:
            first = "drive"
        return [first, "smash" if depth > 2.5 else "drop", "clear", "drive"]
    if depth > 4.8:
        return ["lift", "drive", "clear"]
    if depth > 2.8:
        return ["drive", "lift", "drop"]
    return ["net" if abs(hit_m[1]) < 3.0 else "drop", "drop", "lift", "net"]


def design_shot(
    hit_m: np.ndarray, target_xy: np.ndarray, kind: str, vt_mps: float, rng: np.random.Generator
) -> np.ndarray | None:
    """(3,) launch velocity (m/s) of a shot of ``kind`` (a key of SHOT_SPEED_MPS) from hit_m
    (3,) court frame that lands (cork bottom on the floor) at target_xy (2,) and clears the
    net; the speed is drawn from the kind's range. None if no speed/angle tried works."""
    out = _design(np.asarray(hit_m, float), np.asarray(target_xy, float), [kind], vt_mps, rng)
    return None if out is None else out[1]


def _design(hit_m, target, kinds, vt, rng, tries: int = 4):
    """(kind, v0 (3,)) of a shot from hit_m landing at target (x, y), or None."""
    d = _unit([target[0] - hit_m[0], target[1] - hit_m[1], 0.0])
    for kind in kinds:
        lo, hi = SHOT_SPEED_MPS[kind]
        for _ in range(tries):
            speed = float(rng.uniform(lo, hi))
            theta, longest = _launch_angle(hit_m, target, speed, kind, vt)
            if theta is None and longest < np.hypot(*(target - hit_m[:2])):
                lo = speed  # too slow to get there: try faster
            if theta is not None:
                v0 = speed * (math.cos(theta) * d + math.sin(theta) * np.array([0, 0, 1.0]))
                return kind, v0
    return None


def _intercept(ts, ps, kind, side_to, reach_x, rng) -> int | None:
    """Index on the fine grid where the receiver meets the shuttle on its way down."""
    lo, hi = HIT_HEIGHT_M[kind]
    h = rng.uniform(lo, hi)
    if kind in ("clear", "lift", "serve_long") and rng.random() < 0.3:
        h = rng.uniform(0.9, 1.8)  # let it drop and play it from below
    vz = np.gradient(ps[:, 2], ts)
    while h >= 0.3:
        ok = (
            (ps[:, 2] <= h)
            & (vz < 0)
            & (side_to * ps[:, 1] >= 0.7)
            & (side_to * ps[:, 1] <= 7.3)
            & (np.abs(ps[:, 0]) <= reach_x)
        )
        idx = np.flatnonzero(ok)
        if idx.size and idx[0] > 0:
            return int(idx[0])
        h -= 0.3
    return None


def _fly(hit_m, v0, vt, t_hit, exact: bool, step_s: float = 1e-3, t_max_s: float = 10.0):
    """A shot's flight to the floor: absolute times (K,), positions (K, 3), velocities (K, 3).

    exact: hawkeye.flight.integrate_until_floor (its contact time and point are the truth of
    a landing). Otherwise the same RK4 of the same drag law in plain floats with ``step_s``
    (for shots the next player meets; Hermite interpolation on it is good to ~1e-9 m).
    """
    if exact:
        ts, ps, vs, _ = flight.integrate_until_floor(hit_m, v0, vt, t_max_s=t_max_s)
        return ts + t_hit, ps, vs
    k, g, dt = flight.G_MPS2 / vt**2, flight.G_MPS2, step_s
    floor = flight.SHUTTLE.cork_radius_m
    px, py, pz = (float(c) for c in hit_m)
    vx, vy, vz = (float(c) for c in v0)

    def acc(vx, vy, vz):
        sp = math.sqrt(vx * vx + vy * vy + vz * vz)
        return -k * sp * vx, -k * sp * vy, -g - k * sp * vz

    out = [(0.0, px, py, pz, vx, vy, vz)]
    t = 0.0
    while t < t_max_s and not (pz <= floor and vz < 0):
        a1 = acc(vx, vy, vz)
        a2 = acc(vx + 0.5 * dt * a1[0], vy + 0.5 * dt * a1[1], vz + 0.5 * dt * a1[2])
        a3 = acc(vx + 0.5 * dt * a2[0], vy + 0.5 * dt * a2[1], vz + 0.5 * dt * a2[2])
        a4 = acc(vx + dt * a3[0], vy + dt * a3[1], vz + dt * a3[2])
        px += dt * (vx + dt * (a1[0] + a2[0] + a3[0]) / 6.0)
        py += dt * (vy + dt * (a1[1] + a2[1] + a3[1]) / 6.0)
        pz += dt * (vz + dt * (a1[2] + a2[2] + a3[2]) / 6.0)
        vx += dt * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0]) / 6.0
        vy += dt * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1]) / 6.0
        vz += dt * (a1[2] + 2 * a2[2] + 2 * a3[2] + a4[2]) / 6.0
        t += dt
        out.append((t, px, py, pz, vx, vy, vz))
    a = np.array(out)
    return a[:, 0] + t_hit, a[:, 1:4], a[:, 4:7]


def _plan_rally(number, t_hold, side, cfg, rng, n_players, keys, aim_near_line=False):
    """One rally from the server holding the shuttle to its pick-up. Appends player keys."""
    vt = float(rng.uniform(6.3, 7.0))
    feet, server, receiver, hit, area = _serve_setup(cfg.discipline, side, rng, n_players)
    t_serve = t_hold + rng.uniform(0.6, 0.9)
    for p, xy in feet.items():
        keys[p].append((t_hold, xy))
        keys[p].append((t_serve, xy))
    fault = rng.random() < 0.1
    lo, hi = cfg.shots_per_rally
    n_shots = 1 if fault else int(rng.integers(lo, hi + 1))
    shots, hitter, t, near_line = [], server, t_serve, False
    hitter_side = side
    reach_x = court.rally_area(cfg.discipline).x_max + 0.6
    for k in range(n_shots):
        side_to = -hitter_side
        last = k == n_shots - 1
        design = None
        for _ in range(6):
            if k == 0:
                target = _serve_target(cfg.discipline, area, hitter_side, rng, fault)
                kinds = ["serve_long" if abs(target[1]) > 4.0 else "serve_short"]
            elif last:
                target, near_line = _final_target(cfg.discipline, side_to, rng, aim_near_line)
                kinds = _kinds_for(hit, target, rng)
            else:
                target = _rally_target(cfg.discipline, side_to, rng)
                kinds = _kinds_for(hit, target, rng)
            design = _design(hit, target, kinds, vt, rng)
            if design is not None:
                break
        if design is None:  # nothing reaches from here: the previous shot lands instead
            if not shots:
                raise RuntimeError("could not design a serve")  # pragma: no cover
            break
        kind, v0 = design
        ts, ps, vs = _fly(hit, v0, vt, t, exact=False)
        end_i = None if last else _intercept(ts - t, ps, kind, side_to, reach_x, rng)
        serve_landing = ps[-1].copy() if k == 0 else None
        if end_i is None:  # a landing: its last 0.3 s by hawkeye.flight, for the exact contact
            j = max(0, int(np.searchsorted(ts, ts[-1] - 0.3)))
            ts_x, ps_x, vs_x = _fly(ps[j], vs[j], vt, ts[j], exact=True)
            ts = np.concatenate([ts[:j], ts_x])
            ps, vs = np.concatenate([ps[:j], ps_x]), np.concatenate([vs[:j], vs_x])
            if k == 0:
                serve_landing = ps[-1].copy()
            shots.append(
                Shot(
                    number,
                    k + 1,
                    kind,
                    hitter,
                    t,
                    hit.copy(),
                    v0,
                    vt,
                    ts,
                    ps,
                    vs,
                    "landed",
                    serve_landing,
                )
            )
            break
        ts, ps, vs = ts[: end_i + 1], ps[: end_i + 1], vs[: end_i + 1]
        shots.append(
            Shot(
                number, k + 1, kind, hitter, t, hit.copy(), v0, vt, ts, ps, vs, "hit", serve_landing
            )
        )
        # the receiver nearest to the meeting point plays it
        t, hit = float(ts[-1]), ps[-1].copy()
        same_side = [p for p in range(n_players) if _player_side(p, n_players) == side_to]
        hitter = min(same_side, key=lambda p: np.linalg.norm(keys[p][-1][1] - hit[:2]))
        hitter_side = side_to
        keys[hitter].append((t, _feet_for_hit(hit, side_to)))
    if shots[-1].end != "landed":  # pragma: no cover - the loop always ends with a landing
        raise RuntimeError("rally did not end on the floor")
    last_shot = shots[-1]
    landing = last_shot.pos_m[-1]
    t_land = last_shot.end_time_s
    t_pick = t_land + rng.uniform(1.3, 1.7)
    land_side = 1 if landing[1] > 0 else -1
    picker = min(
        [p for p in range(n_players) if _player_side(p, n_players) == land_side],
        key=lambda p: np.linalg.norm(keys[p][-1][1] - landing[:2]),
    )
    keys[picker].append((t_land + 0.25, keys[picker][-1][1]))
    toward = _unit(keys[picker][-1][1] - landing[:2] + 1e-6)
    keys[picker].append((t_pick, landing[:2] + 0.45 * toward))
    rally = Rally(number, tuple(shots), t_hold, t_land, landing.copy(), t_pick, server, near_line)
    return rally, t_pick


def _player_side(p: int, n_players: int) -> int:
    return -1 if p < n_players // 2 else 1


def _home(p: int, n_players: int) -> np.ndarray:
    side = _player_side(p, n_players)
    if n_players == 2:
        return np.array([0.0, side * 3.8])
    return np.array([(-1.3 if p % 2 == 0 else 1.3), side * 3.8])


def _player_tracks(rallies, keys, n_players, looks, duration) -> tuple[PlayerTrack, ...]:
    """Feet tracks from the key positions, with recoveries home between a player's hits."""
    tracks = []
    for p in range(n_players):
        side = _player_side(p, n_players)
        home = _home(p, n_players)
        ks = sorted(keys[p], key=lambda k: k[0])
        hits = [(sh.hit_time_s, sh.hit_m) for r in rallies for sh in r.shots[1:] if sh.hitter == p]
        hits += [(r.shots[0].hit_time_s, r.shots[0].hit_m) for r in rallies if r.server == p]
        hits.sort(key=lambda h: h[0])
        out = [(0.0, ks[0][1])] if ks else [(0.0, home)]
        for i, (t, xy) in enumerate(ks):
            if i and t - ks[i - 1][0] > 1.4 and not np.allclose(ks[i - 1][1], xy):
                # between two far-apart key positions the player recovers towards home
                out.append((0.5 * (t + ks[i - 1][0]), 0.6 * home + 0.2 * (xy + ks[i - 1][1])))
            out.append((t, xy))
        out.append((max(duration, out[-1][0] + 1.0), out[-1][1]))
        times = np.array([o[0] for o in out])
        times = np.maximum.accumulate(times + np.arange(len(times)) * 1e-6)
        tracks.append(
            PlayerTrack(
                side,
                looks[p],
                times,
                np.array([o[1] for o in out]),
                np.array([h[0] for h in hits]),
                np.array([h[1] for h in hits]).reshape(-1, 3),
            )
        )
    return tuple(tracks)


LEAD_IN_S = 0.6
TAIL_S = 0.6


def plan_match(config: SimConfig, looks: list, rng: np.random.Generator) -> Scene:
    """The whole match: ``config.rallies`` rallies one after the other, players moving."""
    n_players = config.n_players
    keys: dict[int, list] = {p: [] for p in range(n_players)}
    rallies = []
    t = LEAD_IN_S
    # exactly the share asked for (rounded) of rallies end on a shot aimed at a line edge
    n_near = int(round(config.near_line_fraction * config.rallies))
    near = set((rng.choice(config.rallies, n_near, replace=False) + 1).tolist())
    for r in range(1, config.rallies + 1):
        side = -1 if rng.random() < 0.5 else 1
        rally, t_pick = _plan_rally(r, t, side, config, rng, n_players, keys, r in near)
        rallies.append(rally)
        t = t_pick + rng.uniform(0.3, 0.5)
    duration = rallies[-1].pickup_time_s + TAIL_S
    tracks = _player_tracks(rallies, keys, n_players, looks, duration)
    return Scene(tuple(rallies), tracks, duration, config.discipline)


# === configuration, truth tables, workspace ==============================================


@dataclass(frozen=True)
class SimConfig:
    """What to simulate. Sizes in pixels, times in seconds, noise in digital numbers (0-255).

    near_line_fraction : share of the rallies whose last shot is aimed within +-5 cm of a line
    edge (exactly round(share * rallies) of them; a rally ended by a fault serve has none).
    landmark_noise_px : sigma of the simulated clicking of the calibration landmarks.
    lens : ``tsai`` (the rendering lens is exactly Tsai's model) or ``brown`` (Brown-Conrady
    k1, k2, p1, p2; truth/cameras.json then holds the best-fit Tsai kappa1/kappa2 with the
    exact pinhole part, and the Brown parameters under ``render_lens``).
    right_offset_frames : right frame i + offset shows the instant of left frame i.
    exposure_s : shutter time (motion blur). flicker_fraction : amplitude of the 100 Hz
    light flicker; drift_fraction : slow brightness drift. jpeg_quality : an extra lossy
    JPEG pass per frame before the mp4 encoder (None: the encoder's loss only).
    video_bits_per_px : the mp4v encoder's target bit rate per pixel and frame (None:
    OpenCV's default, so high that the quantiser stays at its floor, qmin 3).
    players : 2 or 4 (None: 2 for singles, 4 for doubles). supersample : background
    sub-pixel rays per axis. shots_per_rally : (min, max) shots of a rally whose serve is
    not a fault (a fault serve ends the rally at once).
    """

    rallies: int = 3
    seed: int = 0
    image_size: tuple[int, int] = (1280, 720)
    fps: float = 120.0
    layout: str = "wide"
    discipline: str = "singles"
    near_line_fraction: float = 0.3
    landmark_noise_px: float = 0.3
    lens: str = "tsai"
    right_offset_frames: int = 0
    exposure_s: float = 1.0 / 400.0
    noise_sigma_dn: float = 2.0
    flicker_fraction: float = 0.015
    drift_fraction: float = 0.03
    jpeg_quality: int | None = None
    video_bits_per_px: float | None = None
    players: int | None = None
    supersample: int = 3
    shots_per_rally: tuple[int, int] = (3, 10)

    @property
    def n_players(self) -> int:
        if self.players is not None:
            return int(self.players)
        return 2 if self.discipline == "singles" else 4


def validate_config(config: SimConfig) -> None:
    """Raise InputError (one line) for a configuration that cannot be simulated."""
    from hawkeye.render import LENSES

    def bad(problem: str):
        raise InputError(None, f"simulate: {problem}")

    try:
        w, h = (int(v) for v in config.image_size)
        ok_size = all(float(v) == int(v) for v in config.image_size)
    except (TypeError, ValueError):
        bad(f"image size must be two integers, not {config.image_size!r}")
    if not ok_size or not (160 <= w <= 3840 and 90 <= h <= 2160):
        bad(f"image size {config.image_size} outside 160x90 .. 3840x2160")
    if w % 2 or h % 2:
        bad(f"image size {w}x{h} must be even (the video encoder needs it)")
    if not (isinstance(config.fps, int | float) and 24 <= config.fps <= 1000):
        bad(f"fps {config.fps!r} outside 24 .. 1000")
    if not (isinstance(config.rallies, int) and 1 <= config.rallies <= 200):
        bad(f"rallies {config.rallies!r} outside 1 .. 200")
    if config.layout not in LAYOUTS:
        bad(f"layout {config.layout!r} is not one of {', '.join(LAYOUTS)}")
    if config.discipline not in court.DISCIPLINES:
        bad(f"discipline {config.discipline!r} is not singles or doubles")
    if config.lens not in LENSES:
        bad(f"lens {config.lens!r} is not one of {', '.join(LENSES)}")
    if not 0.0 <= config.near_line_fraction <= 1.0:
        bad(f"near_line_fraction {config.near_line_fraction} outside 0 .. 1")
    if not 0.0 < config.exposure_s <= 1.0 / config.fps:
        bad(f"exposure {config.exposure_s} s must be positive and at most one frame")
    if (
        not isinstance(config.right_offset_frames, int)
        or abs(config.right_offset_frames) > 10 * config.fps
    ):
        bad(f"right_offset_frames {config.right_offset_frames!r} must be an integer within 10 s")
    if config.n_players not in (2, 4):
        bad(f"players {config.players} must be 2 or 4")
    if config.landmark_noise_px < 0 or config.noise_sigma_dn < 0:
        bad("noise levels must not be negative")
    if config.jpeg_quality is not None and not 5 <= config.jpeg_quality <= 100:
        bad(f"jpeg_quality {config.jpeg_quality} outside 5 .. 100")
    if config.video_bits_per_px is not None and not 0.001 <= config.video_bits_per_px <= 10:
        bad(f"video_bits_per_px {config.video_bits_per_px} outside 0.001 .. 10")
    lo, hi = config.shots_per_rally
    if not 1 <= lo <= hi <= 40:
        bad(f"shots_per_rally {config.shots_per_rally} must be 1 <= min <= max <= 40")
    if not 1 <= config.supersample <= 8:
        bad(f"supersample {config.supersample} outside 1 .. 8")


@dataclass(frozen=True)
class SimResult:
    """Where the simulation wrote, and a summary."""

    rig_dir: Path
    match_dir: Path
    cameras: dict  # true {"left", "right"}: CameraModel (Tsai; best fit for a Brown lens)
    n_frames: int
    duration_s: float
    elapsed_s: float
    landings: pd.DataFrame


def truth_tables(scene: Scene, fps: float) -> dict[str, pd.DataFrame]:
    """landings, trajectory (one row per left frame in flight) and shots tables of the truth."""
    area = court.rally_area(scene.discipline)
    land_rows, traj, shot_rows = [], [], []
    for r in scene.rallies:
        x, y = float(r.landing_m[0]), float(r.landing_m[1])
        m = float(court.margin_m(x, y, area))
        land_rows.append(
            {
                "rally": r.number,
                "frame": r.landing_time_s * fps,
                "time_s": r.landing_time_s,
                "x_m": x,
                "y_m": y,
                "call": court.call_for(m),
                "margin_m": m,
                "aimed_near_line": int(r.aimed_near_line),
            }
        )
        for sh in r.shots:
            f0 = math.ceil(sh.hit_time_s * fps - 1e-9)
            f1 = math.floor(sh.end_time_s * fps)
            frames = np.arange(f0, f1 + 1)
            if sh.end == "hit":
                frames = frames[frames / fps < sh.end_time_s]  # that instant belongs to the next
            if len(frames):
                p, _ = _hermite(sh.times_s, sh.pos_m, sh.vel_mps, frames / fps)
                traj.append(
                    pd.DataFrame(
                        {
                            "frame": frames,
                            "time_s": frames / fps,
                            "x": p[:, 0],
                            "y": p[:, 1],
                            "z": p[:, 2],
                            "rally": r.number,
                            "shot": sh.shot,
                        }
                    )
                )
            row = {
                "rally": r.number,
                "shot": sh.shot,
                "hit_frame": sh.hit_time_s * fps,
                "hit_time_s": sh.hit_time_s,
                "x": sh.hit_m[0],
                "y": sh.hit_m[1],
                "z": sh.hit_m[2],
                "vx": sh.v0_mps[0],
                "vy": sh.v0_mps[1],
                "vz": sh.v0_mps[2],
                "speed_mps": float(np.linalg.norm(sh.v0_mps)),
                "type": sh.kind,
                "is_serve": int(sh.is_serve),
                "vt_mps": sh.vt_mps,
                "apex_z_m": float(sh.pos_m[:, 2].max()),
                "end": sh.end,
                "end_time_s": sh.end_time_s,
                "serve_call": "",
                "serve_margin_m": np.nan,
            }
            if sh.is_serve:
                server_feet = scene.players[sh.hitter].feet_at(sh.hit_time_s)
                court_area = court.receiving_service_court(scene.discipline, *server_feet)
                sm = float(court.margin_m(*sh.serve_landing_m[:2], court_area))
                row["serve_call"] = court.call_for(sm)
                row["serve_margin_m"] = sm
            shot_rows.append(row)
    return {
        "landings": pd.DataFrame(land_rows),
        "trajectory": pd.concat(traj, ignore_index=True),
        "shots": pd.DataFrame(shot_rows),
    }


# === rendering the videos ================================================================

NOISE_BANK_MAX = 16  # noisy copies of each camera's background
NOISE_BANK_BYTES = 200_000_000  # ... but at most this much memory for them (4K: 8 copies)
MAINS_LIGHT_HZ = 100.0  # lights flicker at twice the 50 Hz mains
ITEM_BATCH_FRAMES = 120  # frames whose moving objects are built together


@dataclass(frozen=True)
class CameraJob:
    """What one worker process needs to render one camera's video."""

    name: str
    lens: object  # render.Lens
    style: object  # render.SceneStyle
    scene: Scene
    config: SimConfig
    n_frames: int
    time_offset_frames: int  # this stream's frame j shows the instant (j - offset) / fps
    video_path: Path
    rng: np.random.Generator


def _noise_bank(image: np.ndarray, sigma_dn: float, rng: np.random.Generator):
    """Noisy copies (uint8, like ``image`` (h, w, 3)) of the background: image + n, n Gaussian
    and independent per pixel, channel and copy, rounded and saturated.

    sigma grows with the square root of the signal (shot noise over a read-noise floor),
    sigma_dn (DN) at mid grey; 2 DN is the temporal noise of a machine-vision CMOS sensor at
    moderate gain, 8-bit (EMVA 1288 data sheets). A frame starts from one copy picked by
    :func:`_noise_picks`, so the noise costs no whole-frame pass of its own.
    """
    n_bank = int(np.clip(NOISE_BANK_BYTES // image.nbytes, 4, NOISE_BANK_MAX))
    level = image.astype(np.float32)
    sigma = sigma_dn * np.sqrt((level + 10.0) / 138.0)
    bank = []
    for _ in range(n_bank):
        n = rng.standard_normal(image.shape, dtype=np.float32)
        n *= sigma
        n += level
        bank.append(np.clip(np.rint(n), 0, 255).astype(np.uint8))
    return bank


def _noise_picks(n_bank: int, n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """(n_frames,) bank copy of each frame, never the same one twice in a row (a still
    pixel's noise must change from one frame to the next, as a sensor's does)."""
    return np.cumsum(rng.integers(1, n_bank, n_frames)) % n_bank


def _gain(t: float, cfg: SimConfig, phases: np.ndarray) -> float:
    """Brightness at time t: slow drift plus mains flicker averaged over the exposure."""
    e = cfg.exposure_s
    x = math.pi * MAINS_LIGHT_HZ * e
    flicker_seen = math.sin(x) / x if x else 1.0  # a sine averaged over the open shutter
    flicker = (
        cfg.flicker_fraction * flicker_seen * math.sin(2 * math.pi * MAINS_LIGHT_HZ * t + phases[0])
    )
    drift = cfg.drift_fraction * (
        0.6 * math.sin(2 * math.pi * t / 23.0 + phases[1])
        + 0.4 * math.sin(2 * math.pi * t / 7.3 + phases[2])
    )
    return 1.0 + flicker + drift


def _shuttle_items(job: CameraJob, times: np.ndarray) -> list:
    """The shuttle's blurred cover in each frame at times (T,) s, or None where it is not
    in the picture. The exposure of a frame is sampled every half pixel of the shuttle's
    image motion (1-32 instants); all instants of all frames are placed and projected at once.
    """
    from hawkeye import render

    e = job.config.exposure_s
    n = len(times)
    ends, _, vis_end = job.scene.shuttle_at(np.concatenate([times - e / 2, times + e / 2]))
    uv_ends = job.lens.project(np.nan_to_num(ends)).reshape(2, n, 2)
    seen = vis_end.reshape(2, n)
    blur_px = np.where(seen.all(axis=0), np.linalg.norm(uv_ends[1] - uv_ends[0], axis=1), 0.0)
    k = np.clip(np.ceil(np.nan_to_num(blur_px) / 0.5) + 1, 1, 32).astype(int)
    k[~seen.any(axis=0)] = 0
    frame = np.repeat(np.arange(n), k)
    start = np.concatenate([[0], np.cumsum(k)])
    step = np.arange(len(frame)) - start[frame]
    sub_t = times[frame] + e * ((step + 0.5) / k[frame] - 0.5)
    pos, axis, vis = job.scene.shuttle_at(sub_t)
    pos, axis, frame = pos[vis], axis[vis], frame[vis]
    items: list = [None] * n
    if len(pos) == 0:
        return items
    cork, skirt = render.shuttle_outline_m(pos, axis, job.lens.centre_m)
    n_c, n_s, m = cork.shape[1], skirt.shape[1], len(pos)
    uv = job.lens.project(np.concatenate([cork.reshape(-1, 3), skirt.reshape(-1, 3)]))
    cork_uv, skirt_uv = uv[: m * n_c].reshape(m, n_c, 2), uv[m * n_c :].reshape(m, n_s, 2)
    near_eye = job.lens.depth_m(pos) < 0.2
    bounds = np.searchsorted(frame, np.arange(n + 1))
    for f in np.flatnonzero(bounds[1:] > bounds[:-1]):
        sl = slice(bounds[f], bounds[f + 1])
        if near_eye[sl].any():
            continue
        cover = render.shuttle_coverage(cork_uv[sl], skirt_uv[sl])
        if cover is None:
            continue
        (x0, y0), c, _ = cover
        bbox = (x0, y0, x0 + c.shape[1], y0 + c.shape[0])
        depth = float(np.linalg.norm(pos[sl].mean(axis=0) - job.lens.centre_m))
        items[f] = (depth, _beyond_net(job, pos[sl, 1].mean()), bbox, ("shuttle", cover))
    return items


def _beyond_net(job: CameraJob, y_m: float) -> bool:
    """Whether court position y_m is on the far side of the net from this camera (drawn
    behind the net and covered by it)."""
    return bool(np.sign(y_m) == -np.sign(job.lens.centre_m[1]) != 0)


def _frame_items(job: CameraJob, times: np.ndarray) -> list[list]:
    """What moves in each frame at times (T,) s: lists of (depth m, beyond the net,
    box (x0, y0, x1, y1) px, (kind, data)). The players of all T frames are posed and
    projected together."""
    from hawkeye import render

    per_frame: list[list] = [[] for _ in times]
    for pl in job.scene.players:
        p = pl.poses(times)
        fr = render.player_frames(
            job.lens, p["feet"], p["facing"], p["hand"], p["head"], p["stride"], pl.look
        )
        boxes = fr.bboxes()
        for k in np.flatnonzero(fr.ok):
            box = tuple(boxes[k].tolist())
            per_frame[k].append((float(fr.depth_m[k]), _beyond_net(job, pl.side), box,
                                 ("player", (fr, k))))
    for k, item in enumerate(_shuttle_items(job, times)):
        if item is not None:
            per_frame[k].append(item)
    return per_frame


def _draw(img, origin, job, item, g) -> None:
    from hawkeye import render

    kind, data = item
    if kind == "shuttle":
        render.composite_shuttle(img, origin, data, g)
    else:
        render.draw_player(img, origin, data[0], int(data[1]), g)


def _gain_lut(g: float) -> np.ndarray:
    """(256,) uint8 table multiplying by g with rounding and saturation (cheaper than maths)."""
    return np.clip(np.rint(np.arange(256) * g), 0, 255).astype(np.uint8)


def _overlap(a: tuple, b: tuple) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _dirty_boxes(items: list, w: int, h: int) -> list:
    """Disjoint boxes [(x0, y0, x1, y1) px, far items, near items] to redraw: each item's
    box clipped to the image, overlapping boxes merged; items far to near in each list."""
    boxes = []
    for it in items:
        b = (max(0, it[2][0]), max(0, it[2][1]), min(w, it[2][2]), min(h, it[2][3]))
        if b[0] < b[2] and b[1] < b[3]:
            boxes.append([b, [it] if it[1] else [], [] if it[1] else [it]])
    i = 0
    while i < len(boxes):
        j = next((j for j in range(i + 1, len(boxes)) if _overlap(boxes[i][0], boxes[j][0])),
                 None)
        if j is None:
            i += 1
            continue
        (a, fa, na), (b, fb, nb) = boxes[i], boxes.pop(j)
        union = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
        boxes[i] = [union, fa + fb, na + nb]
        i = 0  # the grown box may now overlap an earlier one
    for box in boxes:
        box[1].sort(key=lambda it: -it[0])
        box[2].sort(key=lambda it: -it[0])
    return boxes


def _render_frame(
    job: CameraJob, bg, t: float, g: float, noisy: np.ndarray | None = None,
    out: np.ndarray | None = None, items: list | None = None,
) -> np.ndarray:
    """One frame (h, w, 3) uint8 at time t (s), brightness g.

    The whole frame is the background (``noisy``: one noisy copy of bg.image from
    :func:`_noise_bank`; None: noise-free) times g. Only the boxes around the moving
    objects are redrawn: from the clean background, far objects drawn behind the net and
    re-covered by it, then the near objects, and the box gets back the noise the frame had
    there (so objects are as noisy as the floor and the box leaves no seam).
    items : this frame's list from :func:`_frame_items` (None: made here). out : (h, w, 3)
    uint8 to write into.
    """
    w, h = job.lens.image_size
    lut = _gain_lut(g)
    src = bg.image if noisy is None else noisy
    frame = src.copy() if out is None else out
    if out is not None:
        np.copyto(frame, src)
    # the table's rounding; in place on a fresh copy: reading a bank copy that is not in
    # the cache costs convertScaleAbs (and cv2.LUT) twice as much as memcpy + in place
    cv2.convertScaleAbs(frame, dst=frame, alpha=g)
    if items is None:
        items = _frame_items(job, np.array([t]))[0]
    for (x0, y0, x1, y1), far, near in _dirty_boxes(items, w, h):
        if far:  # drawn on the floor behind the net, then covered by it
            region = cv2.LUT(bg.behind[y0:y1, x0:x1], lut)
            for it in far:
                _draw(region, (x0, y0), job, it[3], g)
            a = bg.net_alpha[y0:y1, x0:x1, None]
            out_far = region.astype(np.float32) * (1.0 - a) + g * bg.net_premult[y0:y1, x0:x1]
            region = np.clip(out_far + 0.5, 0, 255).astype(np.uint8)
        else:
            region = cv2.LUT(bg.image[y0:y1, x0:x1], lut)
        for it in near:
            _draw(region, (x0, y0), job, it[3], g)
        if noisy is not None:  # the noise the frame has here, on the clean lit background
            noise = frame[y0:y1, x0:x1].astype(np.int16) - cv2.LUT(bg.image[y0:y1, x0:x1], lut)
            region = np.clip(region + noise, 0, 255)
        frame[y0:y1, x0:x1] = region
    return frame


def render_camera(job: CameraJob) -> None:
    """Render one camera's whole video to job.video_path (mp4v)."""

    _render_video(job)


def _render_video(job: CameraJob) -> None:
    from hawkeye import render

    rng = job.rng
    cfg = job.config
    bg = render.render_background(job.lens, job.style, cfg.supersample)
    bank = _noise_bank(bg.image, cfg.noise_sigma_dn, rng)
    phases = rng.uniform(0, 2 * np.pi, 3)
    w, h = job.lens.image_size
    params = []
    if cfg.video_bits_per_px is not None:
        bps = cfg.video_bits_per_px * w * h * cfg.fps
        params = [cv2.VIDEOWRITER_PROP_BITRATE, int(round(bps))]
    writer = cv2.VideoWriter(
        str(job.video_path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"mp4v"), float(cfg.fps),
        (w, h), params,
    )
    if not writer.isOpened():  # pragma: no cover - depends on the OpenCV build
        raise RuntimeError(f"cannot open a video writer for {job.video_path}")
    picks = _noise_picks(len(bank), job.n_frames, rng)
    frame = np.empty((h, w, 3), np.uint8)
    visible = np.full(job.n_frames, np.nan)
    try:
        for j in range(job.n_frames):
            if j % ITEM_BATCH_FRAMES == 0:
                js = np.arange(j, min(j + ITEM_BATCH_FRAMES, job.n_frames))
                batch = _frame_items(job, (js - job.time_offset_frames) / cfg.fps)
            t = (j - job.time_offset_frames) / cfg.fps
            g = _gain(t, cfg, phases)
            items = batch[j % ITEM_BATCH_FRAMES]
            visible[j] = _shuttle_visible(job, bg, items)
            _render_frame(job, bg, t, g, bank[picks[j]], out=frame, items=items)
            if cfg.jpeg_quality is not None:
                ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
                writer.write(cv2.imdecode(buf, cv2.IMREAD_COLOR))
            else:
                writer.write(frame)
    finally:
        writer.release()
    _write_visibility(job, visible)


def _shuttle_visible(job: CameraJob, bg, items: list) -> float:
    """Share (0..1) of the drawn shuttle (cork + skirt cover) that the camera sees: not
    behind a nearer player, and through the net's mesh where the shuttle is beyond the net.
    NaN when no shuttle is drawn (out of the image, or none in play)."""
    shuttle = next((it for it in items if it[3][0] == "shuttle"), None)
    if shuttle is None:
        return float("nan")
    (x0, y0), cork, skirt = shuttle[3][1]
    cover = np.clip(cork + skirt, 0.0, 1.0)
    ph, pw = cover.shape
    w, h = job.lens.image_size
    ax0, ay0, ax1, ay1 = max(x0, 0), max(y0, 0), min(x0 + pw, w), min(y0 + ph, h)
    if ax0 >= ax1 or ay0 >= ay1 or cover.sum() <= 0:
        return float("nan")
    seen = np.zeros_like(cover)
    seen[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0] = 1.0  # inside the image
    box = (x0, y0, x0 + pw, y0 + ph)
    mask = np.zeros((ph, pw, 3), np.uint8)
    for depth, _, pbox, item in items:
        if item[0] == "player" and depth < shuttle[0] and _overlap(pbox, box):
            _draw(mask, (x0, y0), job, item, 1.0)
    seen *= mask.max(axis=2) == 0  # anti-aliased edges count as hidden
    if shuttle[1]:  # beyond the net: its mesh hides part
        net = np.zeros_like(cover)
        net[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0] = bg.net_alpha[ay0:ay1, ax0:ax1]
        seen *= 1.0 - net
    return float((cover * np.clip(seen, 0.0, 1.0)).sum() / cover.sum())


def _write_visibility(job: CameraJob, visible: np.ndarray) -> None:
    """truth/visible_<camera>.csv: frame (this stream's), visible (share of the shuttle
    the camera sees, empty when none is drawn). Not in the data contract: it lets a
    benchmark count only frames where the shuttle can be seen (players hide it)."""
    import pandas as pd

    from hawkeye.workspace import write_csv

    table = pd.DataFrame({"frame": np.arange(len(visible)), "visible": np.round(visible, 3)})
    write_csv(job.video_path.parent / "truth" / f"visible_{job.name}.csv", table)


def _landmarks_for(lens, rng: np.random.Generator, noise_px: float):
    """The court landmarks each camera sees, projected by the true lens, plus clicking noise."""
    from hawkeye.workspace import Landmarks

    names, xyz = court.landmark_array()
    uv = lens.project(xyz)
    keep = (lens.depth_m(xyz) > 0) & lens.camera.in_image(uv, margin_px=1.0)
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    keep &= lens.camera.in_image(uv)
    return Landmarks(tuple(n for n, k in zip(names, keep, strict=True) if k), xyz[keep], uv[keep])


def _holds_match(match_dir: Path) -> bool:
    if not match_dir.exists():
        return False
    return any((match_dir / n).exists() for n in ("match.json", "left.mp4", "right.mp4", "truth"))


def simulate_workspace(
    workspace: Path,
    config: SimConfig,
    rig_name: str = "sim",
    match_name: str = "sim",
    force: bool = False,
    processes: int = 2,
) -> SimResult:
    """Simulate a rig and a match into ``workspace`` (the data contract's layout).

    Writes calibration/<rig>/ (left.csv, right.csv, rig.json) and matches/<match>/ (left.mp4,
    right.mp4, match.json, truth/{landings,trajectory,shots}.csv, truth/cameras.json), each
    folder atomically. Refuses (InputError) a match folder that already holds a match, or a
    rig folder with landmark files, unless ``force``. Deterministic for config.seed: one
    Generator drives everything; the two cameras render in ``processes`` processes with
    their own child generators.
    """
    from hawkeye import render
    from hawkeye.workspace import Match, Rig, atomic_dir, write_cameras, write_csv

    started = time.perf_counter()
    validate_config(config)
    workspace = Path(workspace)
    rig_dir = workspace / "calibration" / rig_name
    match_dir = workspace / "matches" / match_name
    if not force:
        if _holds_match(match_dir):
            raise InputError(match_dir, "already holds a match (use --force to overwrite)")
        if any((rig_dir / f"{c}.csv").exists() for c in ("left", "right")):
            raise InputError(rig_dir, "already holds a rig's landmarks (use --force)")
    rng = np.random.default_rng(config.seed)
    size = (int(config.image_size[0]), int(config.image_size[1]))
    rig = make_rig(config.layout, size, rng)
    lenses, truth_cams = {}, {}
    for name, cam in rig.items():
        if config.lens == "brown":
            lens = render.Lens(cam, "brown", render.brown_for_camera(cam, rng))
            fit, rms = render.best_tsai_fit(lens)
            k1, k2, p1, p2 = lens.brown
            extra = {
                "render_lens": {
                    "model": "brown-conrady",
                    "k1": k1,
                    "k2": k2,
                    "p1": p1,
                    "p2": p2,
                    "note": "normalised ideal coordinates",
                },
                "tsai_fit_rms_px": rms,
            }
            truth_cams[name] = CameraModel(
                fit.image_size,
                fit.f_px,
                fit.cx,
                fit.cy,
                fit.R,
                fit.T,
                fit.sx,
                fit.kappa1,
                fit.kappa2,
                extra=extra,
            )
        else:
            lens = render.Lens(cam)
            truth_cams[name] = cam
        lenses[name] = lens
    style = render.make_style(rng)
    style = dataclasses.replace(style, white_balance=np.ones(3))
    looks = [render.make_player_look(rng) for _ in range(config.n_players)]
    scene = plan_match(config, looks, rng)
    landmarks = {n: _landmarks_for(lenses[n], rng, config.landmark_noise_px) for n in lenses}
    cam_rngs = rng.spawn(2)
    n_frames = int(math.ceil(scene.duration_s * config.fps))
    tables = truth_tables(scene, config.fps)
    with atomic_dir(rig_dir) as rig_tmp, atomic_dir(match_dir) as match_tmp:
        rig_out, match_out = Rig(rig_tmp), Match(match_tmp)
        for n in ("left", "right"):
            rig_out.write_landmarks(n, landmarks[n])
        w, h = size
        rig_out.write_rig_info(
            {"image_size": [w, h], "principal_point_px": [(w - 1) / 2, (h - 1) / 2]}
        )
        match_out.write_info(
            Rig(rig_dir).cameras_path, config.discipline, int(config.right_offset_frames)
        )
        write_cameras(
            match_out.truth_path("cameras.json"),
            truth_cams,
            {"lens_model": config.lens, "seed": config.seed},
        )
        write_csv(match_out.truth_path("landings.csv"), tables["landings"])
        write_csv(match_out.truth_path("trajectory.csv"), tables["trajectory"])
        write_csv(match_out.truth_path("shots.csv"), tables["shots"])
        jobs = []
        for i, n in enumerate(("left", "right")):
            wb = cam_rngs[i].uniform(0.96, 1.04, 3)
            jobs.append(
                CameraJob(
                    n,
                    lenses[n],
                    dataclasses.replace(style, white_balance=wb),
                    scene,
                    config,
                    n_frames,
                    config.right_offset_frames if n == "right" else 0,
                    match_out.video_path(n),
                    cam_rngs[i],
                )
            )
        _run_jobs(jobs, processes)
    return SimResult(
        rig_dir,
        match_dir,
        truth_cams,
        n_frames,
        scene.duration_s,
        time.perf_counter() - started,
        tables["landings"],
    )


def _run_jobs(jobs: list[CameraJob], processes: int) -> None:
    if processes <= 1:
        for job in jobs:
            render_camera(job)
        return
    import multiprocessing as mp

    # fork: works from any caller (no __main__ guard needed); the children must then not
    # reconfigure OpenCV's thread pool, which a fork leaves in an undefined state
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(min(processes, len(jobs))) as pool:
        pool.map(render_camera, jobs)
