"""Columnar records passed between stages: frozen dataclasses of equal-length arrays.

Every array's first axis is the row. Pixels are raw (distorted) image pixels unless a
name says otherwise; 3D is the court frame in metres.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import numpy as np


@functools.cache
def _column_names(cls: type) -> tuple[str, ...]:
    """A record class's field names, in order (dataclasses.fields is slow for the tracker,
    which selects each frame's rows)."""
    return tuple(f.name for f in fields(cls))


class _Columnar:
    """Shared helpers: length, boolean/index selection, concatenation."""

    def __len__(self) -> int:
        return len(getattr(self, _column_names(type(self))[0]))

    def select(self, index: np.ndarray | slice):
        """The rows at ``index`` (boolean mask or indices: copies; a slice: views)."""
        return type(self)(*(getattr(self, name)[index] for name in _column_names(type(self))))

    @classmethod
    def concat(cls, parts: list):
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, name) for p in parts])
                     for name in _column_names(cls)))


@dataclass(frozen=True)
class Detections(_Columnar):
    """Shuttle candidates in one camera's frames.

    frame : (N,) int frame index in that camera's stream.
    uv_px : (N, 2) sub-pixel centroid (weighted by the difference image), raw pixels.
    area_px : (N,) blob area.   elongation : (N,) major/minor axis ratio (>= 1).
    angle_rad : (N,) direction of the major axis (blur / flight direction) in the image.
    brightness : (N,) mean absolute difference from the background inside the blob.
    """

    frame: np.ndarray
    uv_px: np.ndarray
    area_px: np.ndarray
    elongation: np.ndarray
    angle_rad: np.ndarray
    brightness: np.ndarray

    @classmethod
    def empty(cls) -> Detections:
        z = np.zeros(0)
        return cls(np.zeros(0, int), np.zeros((0, 2)), z, z, z, z)


@dataclass(frozen=True)
class Points3D(_Columnar):
    """Triangulated shuttle points (blob centroids, not yet the cork).

    frame : (N,) int left-stream frame.   xyz_m : (N, 3) court frame, metres.
    cov_m2 : (N, 3, 3) covariance of xyz_m.   uv_left, uv_right : (N, 2) raw pixels used.
    reproj_px : (N,) RMS reprojection error over both cameras.
    """

    frame: np.ndarray
    xyz_m: np.ndarray
    cov_m2: np.ndarray
    uv_left: np.ndarray
    uv_right: np.ndarray
    reproj_px: np.ndarray

    @classmethod
    def empty(cls) -> Points3D:
        return cls(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                   np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


@dataclass(frozen=True)
class Rays(_Columnar):
    """Single-camera sightings: every candidate of one camera as a viewing ray, for the
    frames where only one camera sees the shuttle (the other's view blocked by a player,
    or its blob merged with one).

    frame : (N,) int left-stream frame.   camera : (N,) int, 0 left, 1 right.
    uv_px : (N, 2) raw pixels.   origin_m : (N, 3) the camera centre, court frame, metres.
    dir_unit : (N, 3) unit viewing direction, court frame.
    sigma_rad : (N,) 1-sigma angle of the centroid's error across the ray (radians).
    min_depth_m, max_depth_m : (N,) the depths (metres) at which the blob has a shuttle's
    size, on the pinhole's depth / f scale (``stereo.blob_size_m``); a loose bound.
    """

    frame: np.ndarray
    camera: np.ndarray
    uv_px: np.ndarray
    origin_m: np.ndarray
    dir_unit: np.ndarray
    sigma_rad: np.ndarray
    min_depth_m: np.ndarray
    max_depth_m: np.ndarray

    @classmethod
    def empty(cls) -> Rays:
        z = np.zeros(0)
        return cls(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 3)),
                   np.zeros((0, 3)), z, z, z)


@dataclass(frozen=True)
class Track(_Columnar):
    """The filtered shuttle trajectory, one row per tracked left-stream frame.

    frame : (N,) int.   time_s : (N,).   xyz_m : (N, 3) blob centroid after filtering.
    vel_mps : (N, 3).   measured : (N,) bool, a triangulated point was used in this frame.
    uv_left, uv_right : (N, 2) raw pixels used (NaN where none: both NaN where the filter
    coasted, one NaN where only one camera's sighting was used, see :class:`Rays`).
    xyz_meas_m : (N, 3) the measurement used (NaN where none): the triangulated point, or
    for a single camera's sighting the point of its ray nearest the filter's prediction.
    cov_meas_m2 : (N, 3, 3) its covariance (NaN where none); a sighting's is long along its
    ray (it says nothing about the depth).
    rally, shot : (N,) int, 1-based.
    """

    frame: np.ndarray
    time_s: np.ndarray
    xyz_m: np.ndarray
    vel_mps: np.ndarray
    measured: np.ndarray
    uv_left: np.ndarray
    uv_right: np.ndarray
    xyz_meas_m: np.ndarray
    cov_meas_m2: np.ndarray
    rally: np.ndarray
    shot: np.ndarray

    @classmethod
    def empty(cls) -> Track:
        z = np.zeros(0)
        return cls(np.zeros(0, int), z, np.zeros((0, 3)), np.zeros((0, 3)),
                   np.zeros(0, bool), np.zeros((0, 2)), np.zeros((0, 2)),
                   np.zeros((0, 3)), np.zeros((0, 3, 3)),
                   np.zeros(0, int), np.zeros(0, int))


@dataclass(frozen=True)
class Shots(_Columnar):
    """Shots found by the tracker, one row per shot (a flight between two hits).

    rally, shot : (N,) int, 1-based.   first_frame, last_frame : (N,) int left-stream frames.
    hit_frame : (N,) float, fractional frame of the hit that starts the shot.
    hit_xyz_m : (N, 3) where it was hit (court frame, metres; NaN if unknown).
    end : (N,) str, how the tracked flight ended: ``hit`` (another hit follows),
    ``still`` (the shuttle came to rest), ``lost`` (the track ended otherwise).
    """

    rally: np.ndarray
    shot: np.ndarray
    first_frame: np.ndarray
    last_frame: np.ndarray
    hit_frame: np.ndarray
    hit_xyz_m: np.ndarray
    end: np.ndarray

    @classmethod
    def empty(cls) -> Shots:
        i = np.zeros(0, int)
        return cls(i, i, i, i, np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=object))
