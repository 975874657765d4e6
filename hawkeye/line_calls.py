"""Line calls: each rally's first floor contact judged IN/OUT, and every serve judged.

For each shot of the tracker's segmentation (``records.Shots``) the measured blob
centroids (``records.Track.xyz_meas_m``/``cov_meas_m2``) are fitted
(``fitting.fit_flight``). A tracked rally is cut after every shot whose flight meets the
floor before the next shot starts (a rally ends at its first floor contact), and each part
starts at its first flight over the net (what came before is no play: rally 0 in the
returned track). The last shot of a rally gives the rally's landing
(``fitting.contact``), judged against ``court.rally_area``; the first shot is the serve,
judged against the service court diagonally opposite the server
(``court.receiving_service_court``) at its contact, or, when the receiver returned it, at
the floor contact of its fitted flight extrapolated past the return (marked so).

Uncertainty of a call: ``sigma_m`` is the 1-sigma of the *margin*, i.e. of the contact
point along the normal of the nearest edge of the in-area
(``sqrt(n^T C n)``, C the contact point's 2x2 covariance, n the unit gradient of
``court.margin_m``). ``confidence = Phi(|margin| / sigma_m)`` (normal approximation), the
probability that the call is right; a call with ``|margin| < close_sigma * sigma_m``
is marked ``close``.

The contact point's covariance is the fit's (``fitting.contact``: the measurement noise the
flight fit sees) plus the errors common to every point of the flight, which no fit can
average away (:func:`systematic_cov_xy`):

- the calibration: each of the rig's bootstrap re-calibrations
  (``calibration.CalibrationSpread``, from cameras.json's ``uncertainty`` entry)
  re-triangulates the pixels of every point the flight was fitted to, a displacement field
  over the whole flight (a calibration error deforms space smoothly, by more high up and far
  away than at the floor); the linearised fit (``fitting.fit_response``) and the contact's
  parameter Jacobian turn each field into a shift of the contact point, whose mean square
  over the samples is the calibration's 2x2 covariance;
- the detector's centroid bias across the flight: a pixel offset of
  ``CallConfig.centroid_bias_px`` on each image axis of each camera, common to the flight,
  propagated the same way (four independent terms).

A rig without samples (an imported camera) gets ``CallConfig.extra_sigma_m`` per axis in
their place.

``landings.status`` (``call`` is ``NONE`` unless ``landed``; ``reason`` says why):
``landed`` (a floor contact from the fitted flight, at most ``max_landing_gap_s`` past a
last point no higher than ``max_landing_height_m``), ``net`` (the flight does not get over
the net), ``lost`` (the track ends high up or the flight never reaches the floor),
``too_few_points``, ``fit_failed``, ``no_track``. ``model`` says which fit gave it
(``drag``, or the ``poly`` fallback).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy.stats import norm

from hawkeye import court, flight, records
from hawkeye.calibration import CalibrationSpread
from hawkeye.fitting import (
    Contact,
    FitConfig,
    FlightFit,
    apex_z_m,
    contact,
    fit_flight,
    fit_response,
)

LANDING_COLUMNS = ["rally", "frame", "time_s", "x_m", "y_m", "call", "margin_m", "sigma_m",
                   "confidence", "close", "status", "reason", "model", "n_points",
                   "extrapolated_s", "cov_xx_m2", "cov_xy_m2", "cov_yy_m2"]
SHOT_COLUMNS = ["rally", "shot", "hit_frame", "hit_time_s", "hit_x_m", "hit_y_m", "hit_z_m",
                "speed_mps", "apex_z_m", "end", "serve_call", "serve_margin_m",
                "serve_sigma_m", "serve_confidence", "serve_close", "serve_extrapolated",
                "model", "n_points", "rms_m", "status"]


NET_APPROACH_MIN_MPS = 1.0  # along-court speed towards the net that means "heading for it"


@dataclass(frozen=True)
class CallConfig:
    """Settings of the line calls (units in the names)."""

    fit: FitConfig = field(default_factory=FitConfig)
    close_sigma: float = 2.0  # |margin| below this many sigma: a close call
    # Where the rig carries no bootstrap samples (an imported camera): added per axis to the
    # contact point's covariance for the calibration's error, common to every point of a
    # flight. About 5 mm for a landmark calibration (RMS 0.3-0.5 px over ~30 landmarks,
    # 1-2.5 cm per pixel on the far court); 0 isolates the fit (the bench's 3D level).
    extra_sigma_m: float = 0.005
    # The detector's centroid error common to a whole flight, across the flight direction
    # (along it only shifts the flight along itself and not its floor point): 1 sigma per
    # image axis and camera. Measured on rendered 720p flights below 1 m: the mean across-
    # flight offset of the detections from the modelled centroid was 0.01-0.07 px per rally
    # and camera (hawkeye bench landing prints it); 0.1 px covers that.
    centroid_bias_px: float = 0.1
    max_landing_gap_s: float = 0.15  # a landing may be extrapolated this far past the data
    # ... from a last point no higher than this: what a shuttle falling at terminal
    # speed (7 m/s at most) covers in max_landing_gap_s, so the time is what binds for a
    # clear or lift coming down steeply; a fast flight lost higher up (a smash at 1.5 m,
    # which a defender may still return unseen) is not called. (It was 0.8 m: a lift
    # lost 0.87 m up, 0.14 s before the floor, got no call, in a 360p rig.)
    max_landing_height_m: float = 1.05
    serve_horizon_s: float = 3.0  # how far a returned serve may be extrapolated
    # a "serve" whose flight meets the floor farther than this outside the doubles court is
    # not one the players played (a segmentation whose first shot is a fragment of another
    # flight): no serve call rather than a confident wrong one
    serve_max_outside_m: float = 1.5
    centre_ambiguity_m: float = 0.25  # serve hit this close to the centre line: side from vx
    # a shot whose flight meets the floor this long before the next shot starts ends the
    # rally (hit times are known to a frame or two; a shuttle on the floor is not played)
    landing_split_s: float = 0.05
    # ... and so does a shot lost from sight before the floor (out of view, hidden) whose
    # flight meets it within unseen_max_s of its last point and this long before the next
    # shot: nobody returns a shuttle a second after it has landed. Its rally gets a row
    # that says the landing was not seen, not the next rally's serve.
    unseen_split_s: float = 1.0
    # what starts less than this after a called landing, with no flight over the net, is
    # no rally (_just_after_a_landing): the shuttle is picked up and nobody serves for
    # seconds (real matches: 10-20 s; the simulator: the pick-up 1.3-1.7 s after the
    # landing, the serve 2.2-3.1 s)
    after_landing_quiet_s: float = 2.0
    # a flight that starts within net_contact_m of the net plane, no higher than the tape,
    # less than net_hang_max_s after a shot ended there, came off the net (_off_the_net):
    # the shuttle's length (7-9 cm) plus a few cm of the points' error; it may hang on the
    # tape a while (0.5 s in a real NYCU rally, 11-47-21)
    net_contact_m: float = 0.15
    net_hang_max_s: float = 2.0
    net_drop_max_mps: float = 4.0  # 11-47-21's drop: 2.0 m/s when first seen
    unseen_max_s: float = 0.5
    # a flight over the net starts the play of a rally: a physical fit of at least this many
    # points, crossing the net plane or first seen leaving it at least this fast
    serve_min_points: int = 10
    serve_min_speed_mps: float = 4.0
    first_seen_from_net_m: float = 3.0
    # a serve is judged only if seen crossing the net and seen from near its hit: its fitted
    # flight, followed back at most serve_max_unseen_s from its first point, comes down to
    # serve_max_hit_z_m (the rules: 1.15 m at the hit, plus 0.1 m for the fit's error). A
    # serve first seen at its apex (its first 0.3 s unseen) says little about where it was
    # hit, and so about the server's half and the receiving court.
    serve_max_hit_z_m: float = 1.25
    serve_max_unseen_s: float = 0.1
    # a tracked rally with nothing in play (no flight over the net, no landing) gets a row
    # that says what was tracked only if its flights have at least this many points: a few
    # points that never cross the net are a player's arm or racket followed between
    # rallies more often than a rally, and a rally seen so little cannot be called anyway
    # (points after a flight's fitted floor contact, a shuttle lying there, do not count)
    unplayed_min_points: int = 20


@dataclass(frozen=True)
class LineCall:
    """A judged floor point: ``call`` IN/OUT, ``margin_m`` (positive inside),
    ``sigma_m`` (1-sigma of the margin), ``confidence`` (P(call right)), ``close``."""

    call: str
    margin_m: float
    sigma_m: float
    confidence: float
    close: bool


@dataclass(frozen=True)
class MatchCalls:
    """``landings``: one row per rally (LANDING_COLUMNS). ``shots``: one row per shot
    (SHOT_COLUMNS). ``fits``: (rally, shot) -> FlightFit, for trajectory output.
    ``track``: the tracker's track renumbered to these rallies and shots (frames outside
    any played rally: rally 0, shot 0). ``call_seconds``: rally -> compute seconds of
    what its call needs once the shuttle is down (the last shot's fit and the landing row
    with its uncertainty); a live system fits the earlier shots during the rally."""

    landings: pd.DataFrame
    shots: pd.DataFrame
    track: records.Track  # the input track with the played rallies' numbers
    fits: dict = field(default_factory=dict)
    call_seconds: dict = field(default_factory=dict)


def margin_normal(xy_m: np.ndarray, area: court.Area, eps_m: float = 1e-5) -> np.ndarray:
    """(2,) unit gradient of ``court.margin_m`` at xy (inward normal of the nearest edge)."""
    x, y = float(xy_m[0]), float(xy_m[1])
    g = np.array([court.margin_m(x + eps_m, y, area) - court.margin_m(x - eps_m, y, area),
                  court.margin_m(x, y + eps_m, area) - court.margin_m(x, y - eps_m, area)])
    n = np.linalg.norm(g)
    return g / n if n > 0 else np.array([1.0, 0.0])


def judge_landing(xy_m: np.ndarray, cov_xy_m2: np.ndarray, area: court.Area,
                  close_sigma: float = 2.0) -> LineCall:
    """Call a floor contact point against an in-area (lines are IN).

    xy_m : (2,) court frame, m.   cov_xy_m2 : (2, 2) its covariance, m^2.
    sigma_m is the 1-sigma along the normal of the nearest edge; NaN covariance gives
    NaN sigma and confidence (the call itself stands).
    """
    xy = np.asarray(xy_m, dtype=float).reshape(2)
    margin = float(court.margin_m(xy[0], xy[1], area))
    n = margin_normal(xy, area)
    var = float(n @ np.asarray(cov_xy_m2, dtype=float).reshape(2, 2) @ n)
    sigma = float(np.sqrt(max(var, 0.0))) if np.isfinite(var) else float("nan")
    if not np.isfinite(sigma):
        confidence = float("nan")
    elif sigma == 0.0:
        confidence = 1.0
    else:
        confidence = float(norm.cdf(abs(margin) / sigma))
    close = bool(np.isfinite(sigma) and abs(margin) < close_sigma * sigma)
    return LineCall(str(court.call_for(margin)), margin, sigma, confidence, close)


# --- a match -------------------------------------------------------------------------


@dataclass(frozen=True)
class _ShotFit:
    rally: int
    shot: int
    fit: FlightFit
    hit_t: float
    t_end: float  # time of the shot's last tracked point
    n_points: int
    tracker_end: str
    hit_xyz: np.ndarray
    data: tuple = ()  # (time_s, xyz_m, cov_m2) the fit saw
    fit_s: float = 0.0  # compute seconds of the fit


def judge_match(track: records.Track, shots: records.Shots, discipline: str, fps: float,
                config: CallConfig = CallConfig(),
                calibration: CalibrationSpread | None = None) -> MatchCalls:
    """Fit every shot, judge every rally's landing and every serve.

    track : the tracked frames (``measured``, ``xyz_meas_m``, ``cov_meas_m2``, ``rally``,
    ``shot``, ``frame``, ``time_s``).   shots : the tracker's segmentation.
    discipline : ``singles``/``doubles``.   fps : left-stream frame rate (frame = t * fps).
    calibration : the rig's re-calibrations, for the calibration's share of ``sigma_m``
    (None: ``config.extra_sigma_m``).
    """
    judge = MatchJudge(discipline, fps, config, calibration)
    judge.add(track, shots)
    return judge.result(track)


class MatchJudge:
    """:func:`judge_match` rally by rally, as the tracker commits them during a match.

    ``add(track, shots)`` judges the tracker's rallies in ``track``/``shots`` that it has
    not judged yet, in rally order (the tracker's rallies are numbered in time order; a
    rally's call depends only on the rallies before it). ``result(track)``: the MatchCalls
    of everything added, ``track`` the whole match's track (renumbered to the played
    rallies). Adding the match in parts gives what :func:`judge_match` gives on the whole.
    """

    def __init__(self, discipline: str, fps: float, config: CallConfig = CallConfig(),
                 calibration: CalibrationSpread | None = None) -> None:
        court.check_discipline(discipline)
        self.discipline, self.fps, self.config = discipline, fps, config
        self.calibration = calibration
        self.frame0: float | None = None  # the track's clock: from the first rows added
        self.landing_rows: list[dict] = []
        self.shot_rows: list[dict] = []
        self.fits: dict = {}
        self.renumber: dict = {}
        self.call_s: dict = {}
        self.ended_s = -np.inf  # when the last rally kept came down (a landing, a net fault)
        self.judged: set[int] = set()
        self.fits_seen: dict = {}  # the shot fits of previews, until the next add
        self.shot_rows_wanted = True
        # first track frame of each rally previewed but not added yet -> its landing rows
        # (the rallies previewed after it are numbered after them)
        self.previewed_rows: dict[int, int] = {}

    def add(self, track: records.Track, shots: records.Shots) -> None:
        if self.frame0 is None and len(track):
            self.frame0 = _frame0(track, self.fps)
        for tracked in _rallies(track, shots):
            if tracked not in self.judged:
                self.judged.add(tracked)
                self._judge_rally(track, shots, tracked)
        if self.shot_rows_wanted:  # a final add: the previews' fits are used or stale
            self.fits_seen.clear()
            last = int(track.frame[-1]) if len(track) else -1
            self.previewed_rows = {f: n for f, n in self.previewed_rows.items() if f > last}

    def preview(self, track: records.Track, shots: records.Shots) -> list[dict]:
        """The landing rows ``add`` would give for these rallies now (a provisional call
        before the tracker commits the rally), without their shot rows; the judge is left
        as it was but for the shot fits it keeps for the final call (``fits_seen``). Each
        row's ``compute_s``: the seconds its call needs, as ``MatchCalls.call_seconds``.
        The rallies are numbered after those added and those previewed before them (a
        rally previewed but not yet committed still counts)."""
        first = int(track.frame[0]) if len(track) else -1
        self.previewed_rows.pop(first, None)  # previewed again, seen longer
        pending = sum(n for f, n in self.previewed_rows.items() if f < first)
        trial = copy.copy(self)  # shares fits_seen: the final call reuses these fits
        # only the number of landing rows before numbers the new ones
        trial.landing_rows = list(self.landing_rows) + [{}] * pending
        trial.shot_rows, trial.fits, trial.renumber, trial.call_s = [], {}, {}, {}
        trial.judged, trial.shot_rows_wanted = set(), False
        trial.add(track, shots)
        rows = trial.landing_rows[len(self.landing_rows) + pending:]
        if len(track):
            self.previewed_rows[first] = len(rows)
        return [dict(row, compute_s=trial.call_s.get(row["rally"], float("nan")))
                for row in rows]

    def result(self, track: records.Track) -> MatchCalls:
        landings = pd.DataFrame(self.landing_rows, columns=LANDING_COLUMNS)
        shot_df = pd.DataFrame(self.shot_rows, columns=SHOT_COLUMNS)
        return MatchCalls(landings=landings, shots=shot_df, fits=dict(self.fits),
                          track=_renumbered(track, self.renumber),
                          call_seconds=dict(self.call_s))

    def _judge_rally(self, track: records.Track, shots: records.Shots, tracked: int) -> None:
        discipline, fps, config, calibration = (self.discipline, self.fps, self.config,
                                                self.calibration)
        frame0 = 0.0 if self.frame0 is None else self.frame0
        shot_fits = _fit_rally(track, shots, tracked, fps, frame0, config, self.fits_seen)
        rallies, groups = [], _split_at_landings(track, shot_fits, fps, frame0, config)
        for group in groups:
            t0 = time.perf_counter()
            landing, land_contact = _landing_row(0, group, discipline, fps, frame0, config,
                                                 calibration)
            landing_s = time.perf_counter() - t0 + group[-1].fit_s
            played = _in_play(group, landing["status"] == "landed", config)
            if played and not _just_after_a_landing(played, self.ended_s, config):
                rallies.append((played, landing, land_contact, landing_s))
                self.ended_s = max(self.ended_s, _came_down_s(played, landing, land_contact))
        whole = [sf for g in groups for sf in g]
        if (not rallies and not _just_after_a_landing(whole, self.ended_s, config)
                and sum(_flight_points(sf) for sf in whole) >= config.unplayed_min_points):
            # nothing in play: one row that says what was tracked
            landing, land_contact = _landing_row(0, whole, discipline, fps, frame0, config,
                                                 calibration)
            rallies = [(whole, landing, land_contact, float("nan"))]
            self.ended_s = max(self.ended_s, _came_down_s(whole, landing, land_contact))
        for played, landing, land_contact, landing_s in rallies:
            rally = len(self.landing_rows) + 1  # numbered once kept
            landing["rally"] = rally
            self.call_s[rally] = landing_s
            self.renumber.update({(sf.rally, sf.shot): (rally, k)
                                  for k, sf in enumerate(played, 1)})
            played = [replace(sf, rally=rally, shot=k) for k, sf in enumerate(played, start=1)]
            self.fits.update({(sf.rally, sf.shot): sf.fit for sf in played})
            self.landing_rows.append(landing)
            if self.shot_rows_wanted:
                self.shot_rows += _shot_rows(played, landing, land_contact, discipline, fps,
                                             frame0, config, calibration)


def _flight_points(sf: _ShotFit) -> int:
    """The shot's points before its fitted floor contact: a shuttle lying on the floor after
    it is not flight (a hand followed for 12 frames onto the last rally's shuttle at rest
    had 53 points, 41 of them the shuttle lying there)."""
    return sf.n_points - int(np.count_nonzero(sf.fit.after_contact))


def _renumbered(track: records.Track, renumber: dict) -> records.Track:
    """The track with the played rallies' numbers; frames of no played rally get 0, 0."""
    keys = zip(track.rally.tolist(), track.shot.tolist(), strict=True)
    pairs = np.array([renumber.get(k, (0, 0)) for k in keys], dtype=int).reshape(-1, 2)
    return replace(track, rally=pairs[:, 0], shot=pairs[:, 1])


def _split_at_landings(track: records.Track, shot_fits: list[_ShotFit], fps: float,
                       frame0: float, config: CallConfig) -> list[list[_ShotFit]]:
    """A tracked rally cut after every shot whose fitted flight reaches the floor before the
    next shot starts: a rally ends at its first floor contact, so whatever the tracker
    followed after it (the next serve, players) belongs to another rally. A last shot too
    short for the physics is first joined to the one before (:func:`_merged_last`)."""
    groups: list[list[_ShotFit]] = [[]]
    for k, sf in enumerate(shot_fits):
        group = groups[-1]
        group.append(sf)
        if len(group) >= 2 and not (sf.fit.ok and sf.fit.model == "drag"):
            group[-1] = _merged_last(track, group[-2], sf, config)
        if k + 1 < len(shot_fits) and _lands_before(group[-1], shot_fits[k + 1].hit_t, fps,
                                                    frame0, config):
            groups.append([])
    return [g for g in groups if g]


def _lands_before(sf: _ShotFit, next_hit_t: float, fps: float, frame0: float,
                  config: CallConfig) -> bool:
    """The shot's drag flight meets the floor before ``next_hit_t``: as a landing
    (``_landing_row``'s rules: near the data, from a low last point) at least
    ``landing_split_s`` before it; or, lost from sight with at least ``serve_min_points``
    points, within ``unseen_max_s`` of its last point and ``unseen_split_s`` before it."""
    fit = sf.fit
    if not (fit.ok and fit.model == "drag" and np.isfinite(next_hit_t)):
        return False
    # the first contact within the longer horizon is the first within the shorter one too
    c = contact(fit, fps, frame0, horizon_s=max(config.max_landing_gap_s, config.unseen_max_s),
                floor_z_m=config.fit.floor_z_m)
    if not c.ok:
        return False
    seen = _near_the_data(c, config) and c.t_s + config.landing_split_s < next_hit_t
    unseen = (sf.n_points >= config.serve_min_points
              and c.extrapolated_s <= config.unseen_max_s
              and c.t_s + config.unseen_split_s < next_hit_t)
    return bool(seen or unseen)


def _near_the_data(c: Contact, config: CallConfig) -> bool:
    """A contact a landing may be called at: at most ``max_landing_gap_s`` past a last point
    no higher than ``max_landing_height_m``."""
    return bool(c.extrapolated_s <= config.max_landing_gap_s
                and c.last_z_m <= config.max_landing_height_m)


def _in_play(group: list[_ShotFit], landed: bool, config: CallConfig) -> list[_ShotFit]:
    """The shots of a rally from its first flight over the net on. Tracks before it (a
    player's racket or hand followed before the serve) are not play; a group with no such
    flight is not a rally unless it ends on the floor (``judge_match`` still gives a tracked
    rally with nothing in play one row, which says what was tracked, if its flights have
    ``unplayed_min_points``)."""
    first = next((k for k, sf in enumerate(group) if _over_the_net(sf, config)), None)
    if first is None:
        return list(group) if landed else []
    return group[first:]


def _came_down_s(played: list[_ShotFit], landing: dict, land_contact: Contact | None
                 ) -> float:
    """When a rally's shuttle came down: its landing's contact; for a net fault, its last
    tracked point (it falls from the net soon after); else -inf (not known to be down)."""
    if landing["status"] == "landed" and land_contact is not None:
        return float(land_contact.t_s)
    if landing["status"] == "net":
        return float(played[-1].t_end)
    return -np.inf


def _just_after_a_landing(group: list[_ShotFit], ended_s: float, config: CallConfig
                          ) -> bool:
    """No flight of ``group`` goes over the net and it starts less than
    ``after_landing_quiet_s`` after the last rally came down (``ended_s``: a landing, or a
    net fault): nobody serves that soon after, so what was followed then is the shuttle
    picked up, a player, or a false pairing (a binocular rig's 8-point "flight" called IN
    1.2 s after a landing; a 360p doubles match's pick-up called IN 2.1 s after one; a
    real NYCU rally's, 1.0 s after its net fault)."""
    if not group or any(_over_the_net(sf, config) for sf in group):
        return False
    starts = [t for sf in group for t in (sf.hit_t, sf.fit.t_first_s) if np.isfinite(t)]
    return bool(starts and min(starts) < ended_s + config.after_landing_quiet_s)


def _over_the_net(sf: _ShotFit, config: CallConfig) -> bool:
    """A physical flight (no faster than a shuttle flies) of at least ``serve_min_points``
    points (before its fitted floor contact: not the shuttle lying there after it) that
    crosses the net plane within its data; or, with twice as many points, one first seen
    leaving the net at ``serve_min_speed_mps`` within ``first_seen_from_net_m`` of it (a
    flight whose start the tracker missed; a racket swung away from the net is shorter or
    farther back)."""
    fit, n_flight = sf.fit, _flight_points(sf)
    if not (fit.ok and fit.model == "drag" and n_flight >= config.serve_min_points
            and _physical_speed(fit)):
        return False
    if _crosses_net_plane(fit):
        return True
    y0 = _measured_span(fit)[0, 1]
    v0 = fit.velocity(np.array([fit.t_first_s]))[0]
    return bool(n_flight >= 2 * config.serve_min_points
                and abs(y0) <= config.first_seen_from_net_m and v0[1] * np.sign(y0) > 0
                and np.linalg.norm(v0) >= config.serve_min_speed_mps)


def _physical_speed(fit: FlightFit) -> bool:
    """The fitted flight is no faster than a shuttle flies (``flight.MAX_SPEED_MPS``) over
    its measured span (a 13-point track of metre-wide depth errors was fitted at 316 m/s)."""
    speed = np.linalg.norm(fit.velocity(_measured_times(fit)), axis=1)
    return bool(np.all(speed <= flight.MAX_SPEED_MPS))


def _measured_times(fit: FlightFit, step_s: float = 0.004) -> np.ndarray:
    """Times over the measured span, its ends included, about every step_s."""
    n = max(3, int((fit.t_last_s - fit.t_first_s) / step_s))
    return np.linspace(fit.t_first_s, fit.t_last_s, n)


def _measured_span(fit: FlightFit, step_s: float = 0.004) -> np.ndarray:
    """(K, 3) fitted positions over the measured span, every step_s."""
    return fit.position(_measured_times(fit, step_s))


def _crosses_net_plane(fit: FlightFit) -> bool:
    y = _measured_span(fit)[:, 1]
    return bool(np.any(np.sign(y) != np.sign(y[0])))


def _serve_seen_from_hit(sf: _ShotFit, config: CallConfig) -> bool:
    """The serve's flight is seen crossing the net and seen from near its hit: followed back
    at most ``serve_max_unseen_s`` from its first point, the fitted flight comes down to
    ``serve_max_hit_z_m``. Only then does its start say where the server stood."""
    fit = sf.fit
    if not (fit.ok and fit.model == "drag" and _crosses_net_plane(fit)):
        return False
    t = np.linspace(fit.t_first_s - config.serve_max_unseen_s, fit.t_first_s, 13)
    return bool(np.nanmin(fit.position(t)[:, 2]) <= config.serve_max_hit_z_m)


def _frame0(track: records.Track, fps: float) -> float:
    """Frame at time 0 of the track's clock (0 when time_s = frame / fps)."""
    if len(track) == 0:
        return 0.0
    return float(np.median(track.frame - track.time_s * fps))


def _rallies(track: records.Track, shots: records.Shots) -> list[int]:
    have = set(np.asarray(shots.rally).tolist()) | set(np.asarray(track.rally).tolist())
    return sorted(int(r) for r in have if r > 0)


def _fit_rally(track: records.Track, shots: records.Shots, rally: int, fps: float,
               frame0: float, config: CallConfig, seen: dict | None = None) -> list[_ShotFit]:
    """Each shot's fit. ``seen`` (optional): (fit, seconds) by the fit's input data, kept
    and reused (the provisional call's fits serve the final one when the data is the same:
    the fit is deterministic)."""
    rows = np.flatnonzero(np.asarray(shots.rally) == rally)
    rows = rows[np.argsort(np.asarray(shots.shot)[rows])]
    out = []
    for i in rows:
        s = int(shots.shot[i])
        sel = ((track.rally == rally) & (track.shot == s)
               & np.all(np.isfinite(track.xyz_meas_m), axis=1))  # triangulated or sighted
        t = track.time_s[sel]
        data = (t, track.xyz_meas_m[sel], track.cov_meas_m2[sel])
        key = None if seen is None else tuple(np.ascontiguousarray(a).tobytes() for a in data)
        if key is not None and key in seen:
            fit, fit_s = seen[key]
        else:
            t0 = time.perf_counter()
            fit = fit_flight(*data, config.fit)
            fit_s = time.perf_counter() - t0
            if key is not None:
                seen[key] = (fit, fit_s)
        hit_frame = float(shots.hit_frame[i])
        hit_t = (hit_frame - frame0) / fps if np.isfinite(hit_frame) else (
            float(t.min()) if len(t) else float("nan"))
        t_end = float(t.max()) if len(t) else float("nan")
        out.append(_ShotFit(rally, s, fit, hit_t, t_end, int(sel.sum()), str(shots.end[i]),
                            np.asarray(shots.hit_xyz_m[i], dtype=float), data, fit_s))
    return out


def _merged_last(track: records.Track, prev: _ShotFit, last: _ShotFit, config: CallConfig
                 ) -> _ShotFit:
    """A last shot too short for the physics may be the tail of the previous flight cut by
    a spurious hit: if both together fit one drag flight, use it for the landing."""
    sel = ((track.rally == last.rally) & np.isin(track.shot, [prev.shot, last.shot])
           & np.all(np.isfinite(track.xyz_meas_m), axis=1))
    t0 = time.perf_counter()
    fit = fit_flight(track.time_s[sel], track.xyz_meas_m[sel], track.cov_meas_m2[sel],
                     config.fit)
    fit_s = last.fit_s + time.perf_counter() - t0
    in_last = track.shot[sel] == last.shot
    explained = fit.inliers[in_last].sum() >= 0.8 * (~fit.after_contact[in_last]).sum()
    if not (fit.ok and fit.model == "drag" and explained):
        return last
    fit = replace(fit, reason=f"shots {prev.shot} and {last.shot} fitted as one flight")
    return replace(last, fit=fit, n_points=int(sel.sum()), fit_s=fit_s,
                   data=(track.time_s[sel], track.xyz_meas_m[sel], track.cov_meas_m2[sel]))


def _displacement_fields(spread: CalibrationSpread, xyz_m: np.ndarray, bias_px: float
                         ) -> np.ndarray:
    """(K + 4, N, 3) m: how the measured points xyz_m (N, 3) move under each re-calibration
    (their pixels in the calibrated cameras triangulated with sample k's), then under a
    pixel offset ``bias_px`` on u_left, v_left, u_right, v_right in turn. NaN where a point
    cannot be re-triangulated."""
    from hawkeye.stereo import refine_points

    cams = spread.cameras
    uv = [cams["left"].project(xyz_m), cams["right"].project(xyz_m)]
    fields = list(spread.displacements_m(xyz_m))
    for cam in (0, 1):
        for axis in (0, 1):
            moved = [u.copy() for u in uv]
            moved[cam][:, axis] += bias_px
            fields.append(refine_points(cams, moved[0], moved[1], xyz_m, iterations=2,
                                        covariance=False)[0]
                          - xyz_m)
    return np.array(fields)


def systematic_cov_xy(spread: CalibrationSpread, fit: FlightFit, c: Contact,
                      data: tuple, centroid_bias_px: float,
                      fit_config: FitConfig | None = None) -> np.ndarray:
    """(2, 2) covariance (m^2) of a contact point from the errors common to its whole flight:
    the calibration (the spread's re-calibrations) and the detector's centroid bias.

    fit, c : the flight and its contact (``c.jac_xy``).   data : (time_s (N,), xyz_m (N, 3),
    cov_m2 (N, 3, 3)) the points the fit saw. Each displacement field of the fit's inliers
    (:func:`_displacement_fields`) becomes a contact shift ``s = J_c d_theta``
    (``fitting.fit_response``); the calibration term is the mean of ``s s^T`` over the
    samples, the bias term the sum over the four pixel axes. NaN if it cannot be formed.
    """
    t, xyz, cov = data
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    inl = np.asarray(fit.inliers, bool)
    if not (fit.ok and c.ok and inl.any() and np.all(np.isfinite(c.jac_xy))):
        return np.full((2, 2), np.nan)
    fields = _displacement_fields(spread, xyz[inl], centroid_bias_px)
    delta = np.zeros((len(fields), len(xyz), 3))
    bad = ~np.all(np.isfinite(fields), axis=(1, 2))
    delta[:, inl] = np.nan_to_num(fields)
    shift = fit_response(fit, t, xyz, cov, delta, fit_config or FitConfig()) @ c.jac_xy.T
    k = spread.n_samples
    cal = shift[:k][~bad[:k]]
    if len(cal) < 2:
        return np.full((2, 2), np.nan)
    total = cal.T @ cal / len(cal) + shift[k:].T @ shift[k:]
    return 0.5 * (total + total.T)


def contact_cov(c: Contact, sf: _ShotFit, config: CallConfig,
                spread: CalibrationSpread | None) -> np.ndarray:
    """(2, 2) total covariance of a contact point of shot ``sf``'s flight: the fit's plus the
    systematic errors (:func:`systematic_cov_xy`), or plus ``extra_sigma_m`` per axis
    without a spread (or where the propagation cannot be formed)."""
    fallback = c.cov_xy_m2 + np.eye(2) * config.extra_sigma_m**2
    if spread is None:
        return fallback
    sys_cov = systematic_cov_xy(spread, sf.fit, c, sf.data, config.centroid_bias_px,
                                config.fit)
    return c.cov_xy_m2 + sys_cov if np.all(np.isfinite(sys_cov)) else fallback


def _falls_back(shot_fits: list[_ShotFit], c: Contact, config: CallConfig) -> bool:
    """The last shot's hit was fitted below the floor, which no racket reaches: it is no
    hit but a change of flight without one (the shuttle touching the net tape, followed
    only from there). The shuttle then comes down from the shot before, and landing on
    the side that shot was hit from, it did not cross the net. The shot before must end
    less than ``unseen_max_s`` before the last flight is first seen: the shuttle comes
    down from it (a hand followed 1 s before a serve is no such shot)."""
    if len(shot_fits) < 2:
        return False
    last = _hit_point(shot_fits[-1])
    if not (np.isfinite(last[2]) and last[2] < 0.0):
        return False
    return _down_on_its_side(shot_fits[-2], shot_fits[-1], c, config.unseen_max_s)


def _down_on_its_side(before: _ShotFit, last: _ShotFit, c: Contact, max_gap_s: float
                      ) -> bool:
    """The last flight is first seen at most ``max_gap_s`` after the shot before ends, and
    comes down on the side that shot was hit from (what :func:`_falls_back` and
    :func:`_off_the_net` call a shuttle that did not cross the net)."""
    side = np.sign(_hit_point(before)[1])
    return bool(last.fit.t_first_s - before.t_end <= max_gap_s
                and np.isfinite(side) and side != 0 and np.sign(c.xy_m[1]) == side)


def _off_the_net(shot_fits: list[_ShotFit], c: Contact, config: CallConfig) -> bool:
    """The last flight starts at the net (its hit within ``net_contact_m`` of the net plane,
    between the posts, no higher than the tape), slowly (at most ``net_drop_max_mps`` when
    first seen), after a shot that came to the net without crossing it (its fitted flight
    ends within ``net_contact_m`` of the plane, on its hitter's side) less than
    ``net_hang_max_s`` before: the shuttle hit the net and came off it, no racket hit it
    there. Coming down on the side that shot was hit from, it did not cross: a fault. (One
    that rolls over the tape comes down on the far side and is called on the lines.) A net
    shot is no such pair: the flight before it crossed."""
    if len(shot_fits) < 2:
        return False
    last, before = shot_fits[-1], shot_fits[-2]
    start = _hit_point(last)
    if not (before.fit.ok and np.all(np.isfinite(start))):
        return False
    at_net = (abs(start[1]) <= config.net_contact_m and abs(start[0]) <= court.NET_POST_X_M
              and start[2] <= court.net_top_height_m(start[0]) + config.net_contact_m)
    if not at_net:
        return False
    if np.linalg.norm(last.fit.velocity(np.array([last.fit.t_first_s]))[0]) > \
            config.net_drop_max_mps:
        return False  # hit on by a racket, not falling off the net
    end = before.fit.position(np.array([before.fit.t_last_s]))[0]
    side = np.sign(_hit_point(before)[1])
    # up to the net, not across it (but for the cork, which leads the blob into the mesh):
    # an incoming shot taken just past the net crossed
    reached = abs(end[1]) <= config.net_contact_m and (
        np.sign(end[1]) == side or abs(end[1]) <= before.fit.blob_offset_m)
    return bool(reached and _down_on_its_side(before, last, c, config.net_hang_max_s))


def _hit_point(sf: _ShotFit) -> np.ndarray:
    """(3,) where the shot was hit: its fitted flight at the tracker's hit time (what the
    shots table reports), else the tracker's hit point."""
    if sf.fit.ok and np.isfinite(sf.hit_t):
        return sf.fit.position(np.array([sf.hit_t]))[0]
    return np.asarray(sf.hit_xyz, dtype=float)


def _crossed_net(fit: FlightFit, t_contact: float, tolerance_m: float = 0.05) -> bool:
    """True unless the fitted flight shows the shuttle failing to cross the net.

    Judged from the flight itself, not from the tracker's hit point (a segmentation may
    start a shot late): heading for the net and coming down on its own side, or crossing
    the net plane within the measured span below the tape (less ``tolerance_m``), is
    ``net``; a flight first seen moving away from the net has already crossed it.
    """
    p0 = fit.position(np.array([fit.t_first_s]))[0]
    v0 = fit.velocity(np.array([fit.t_first_s]))[0]
    side = np.sign(p0[1])
    if side == 0:
        return True
    end = fit.position(np.array([t_contact]))[0]
    if np.sign(end[1]) == side:  # net only if clearly heading for it (short fits are noisy)
        return bool(v0[1] * side > -NET_APPROACH_MIN_MPS)
    t = np.linspace(fit.t_first_s, min(fit.t_last_s, t_contact),
                    max(3, int((fit.t_last_s - fit.t_first_s) / 0.004)))
    p = fit.position(t)
    over = np.flatnonzero(np.sign(p[:, 1]) != side)
    if len(over) == 0 or over[0] == 0:  # crossing not in the measured span: not judged
        return True
    k = over[0]
    return bool(p[k, 2] > court.net_top_height_m(p[k, 0]) - tolerance_m)


def _landing_row(rally: int, shot_fits: list[_ShotFit], discipline: str, fps: float,
                 frame0: float, config: CallConfig, spread: CalibrationSpread | None
                 ) -> tuple[dict, Contact | None]:
    row = {c: np.nan for c in LANDING_COLUMNS}
    row.update(rally=rally, call="NONE", close=False, model="none", reason="",
               n_points=0, status="")
    if not shot_fits:
        row.update(status="no_track", reason="no shots tracked in this rally")
        return row, None
    last = shot_fits[-1]
    fit = last.fit
    row.update(model=fit.model, n_points=last.n_points)
    if not fit.ok:
        status = "too_few_points" if fit.reason.startswith("too few") else "fit_failed"
        row.update(status=status, reason=fit.reason)
        return row, None
    c = contact(fit, fps, frame0, horizon_s=config.fit.contact_horizon_s,
                floor_z_m=config.fit.floor_z_m)
    if not c.ok:
        row.update(status="lost", reason=c.reason)
        return row, None
    if not _crossed_net(fit, c.t_s):
        row.update(status="net", reason="the flight does not cross over the net")
        return row, None
    if _falls_back(shot_fits, c, config):
        row.update(status="net", reason="no hit before the last flight (fitted below the"
                   " floor): it falls on the side the shot before was hit from")
        return row, None
    if _off_the_net(shot_fits, c, config):
        row.update(status="net", reason="the shot before ends at the net and the last flight"
                   " starts there, below the tape: it fell back on its hitter's side")
        return row, None
    if not _near_the_data(c, config):
        row.update(status="lost", reason=f"track ends {c.last_z_m:.2f} m up, "
                                         f"{c.extrapolated_s:.2f} s before the floor")
        return row, None
    cov = contact_cov(c, last, config, spread)
    lc = judge_landing(c.xy_m, cov, court.rally_area(discipline), config.close_sigma)
    row.update(frame=c.frame, time_s=c.frame / fps, x_m=c.xy_m[0], y_m=c.xy_m[1],
               call=lc.call, margin_m=lc.margin_m, sigma_m=lc.sigma_m,
               confidence=lc.confidence, close=lc.close, status="landed",
               extrapolated_s=max(c.extrapolated_s, 0.0), cov_xx_m2=cov[0, 0],
               cov_xy_m2=cov[0, 1], cov_yy_m2=cov[1, 1])
    return row, c


def _shot_rows(shot_fits: list[_ShotFit], landing: dict, land_contact: Contact | None,
               discipline: str, fps: float, frame0: float, config: CallConfig,
               spread: CalibrationSpread | None) -> list[dict]:
    rows = []
    for k, sf in enumerate(shot_fits):
        is_last = k == len(shot_fits) - 1
        row = _shot_basics(sf, land_contact if is_last else None, fps, frame0)
        row["end"] = _shot_end(landing["status"]) if is_last else "hit"
        if k == 0:
            row.update(_serve_call(sf, is_last, landing, land_contact, discipline, fps,
                                   frame0, config, spread))
        rows.append(row)
    return rows


def _shot_end(landing_status: str) -> str:
    return {"landed": "landed", "net": "net"}.get(landing_status, "lost")


def _shot_basics(sf: _ShotFit, land_contact: Contact | None, fps: float, frame0: float
                 ) -> dict:
    fit = sf.fit
    row = {c: np.nan for c in SHOT_COLUMNS}
    # the tracker's hit frame, else the shot's first tracked point
    row.update(hit_time_s=sf.hit_t, hit_frame=frame0 + sf.hit_t * fps)
    row.update(rally=sf.rally, shot=sf.shot, model=fit.model, n_points=sf.n_points,
               serve_call="", serve_close=False, serve_extrapolated=False,
               status="ok" if fit.ok else fit.reason, rms_m=fit.rms_m)
    hit_xyz = _hit_point(sf)
    if fit.ok and np.isfinite(sf.hit_t):
        v = fit.velocity(np.array([sf.hit_t]))[0]
        row["speed_mps"] = float(np.linalg.norm(v))
        t_to = land_contact.t_s if land_contact is not None else sf.t_end
        row["apex_z_m"] = apex_z_m(fit, sf.hit_t, t_to)
    row.update(hit_x_m=hit_xyz[0], hit_y_m=hit_xyz[1], hit_z_m=hit_xyz[2])
    return row


def _server_position(sf: _ShotFit, config: CallConfig) -> np.ndarray:
    """(3,) where the serve starts, standing in for the server: the fitted flight at the
    hit (at most ``serve_max_unseen_s`` before its first point; the tracker's hit point is
    where this flight met the track before it, which for a serve is no flight at all), else
    the tracker's hit point. A hit within ``centre_ambiguity_m`` of the centre line says
    little about the server's half (the racket reaches across it), so there the side comes
    from the flight: serves go cross-court, so the server's side is opposite to the shuttle's
    sideways velocity."""
    fit = sf.fit
    p = np.asarray(sf.hit_xyz, dtype=float).copy()
    if fit.ok:
        t_hit = sf.hit_t if np.isfinite(sf.hit_t) else fit.t_first_s
        earliest = fit.t_first_s - config.serve_max_unseen_s
        p = fit.position(np.array([np.clip(t_hit, earliest, fit.t_first_s)]))[0]
    if fit.ok and np.isfinite(p[0]) and abs(p[0]) < config.centre_ambiguity_m:
        vx = fit.velocity(np.array([fit.t_first_s]))[0, 0]
        if abs(vx) > 0.1:
            p[0] = -np.sign(vx) * config.centre_ambiguity_m
    return p


def _serve_call(sf: _ShotFit, is_last: bool, landing: dict, land_contact: Contact | None,
                discipline: str, fps: float, frame0: float, config: CallConfig,
                spread: CalibrationSpread | None) -> dict:
    """Judge the serve against the receiving service court: at its landing if the rally
    ended with it, else at the floor contact of its flight extrapolated past the return."""
    fit = sf.fit
    server = _server_position(sf, config)
    if not (np.all(np.isfinite(server[:2])) and _serve_seen_from_hit(sf, config)):
        return {"serve_call": "NONE"}
    area = court.receiving_service_court(discipline, float(server[0]), float(server[1]))
    if is_last:
        if landing["status"] != "landed" or land_contact is None:
            return {"serve_call": "NONE"}
        c, extrapolated = land_contact, False
    else:
        if not fit.ok or fit.model != "drag":  # only physics may be extrapolated that far
            return {"serve_call": "NONE"}
        c = contact(fit, fps, frame0, horizon_s=config.serve_horizon_s,
                    floor_z_m=config.fit.floor_z_m)
        if not c.ok or not _crossed_net(fit, c.t_s):
            return {"serve_call": "NONE"}
        if court.margin_m(c.xy_m[0], c.xy_m[1], court.rally_area("doubles")) < \
                -config.serve_max_outside_m:  # not a serve the players played
            return {"serve_call": "NONE"}
        extrapolated = True
    lc = judge_landing(c.xy_m, contact_cov(c, sf, config, spread), area, config.close_sigma)
    return {"serve_call": lc.call, "serve_margin_m": lc.margin_m, "serve_sigma_m": lc.sigma_m,
            "serve_confidence": lc.confidence, "serve_close": lc.close,
            "serve_extrapolated": extrapolated}
