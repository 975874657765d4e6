"""Per-camera shuttle detection: adaptive background differencing, opening, components.

For every frame of one camera, :class:`ShuttleDetector` returns the shuttle candidates
(several per frame is normal; the tracker chooses). The steps, whole-image OpenCV work where the
whole image is needed, on an 8-bit grey image at a working resolution (``downscale``):

1. Global gain against flicker: the median ratio frame / background over background
   pixels (a sparse grid), applied to the background before differencing.
2. Difference ``|frame - gain * background|``; the threshold is ``threshold_sigma`` times
   the measured noise, never a constant: the robust MAD of the difference over background
   pixels, or its tail where the video is compressed (at most ``max_false_pixel_frac`` of
   background pixels above threshold), tracked over time; or the pixel's own RMS
   difference where that is larger (flickering edges, textured or compressed areas).
3. Morphological opening sized to the shuttle's expected size in that part of the image,
   known from the calibration (a ray from the camera through the play volume gives the
   nearest and farthest depth at a coarse grid of image positions): small kernels where a
   far shuttle is only 3-4 px so it survives, bigger ones where it is near. It is a true
   opening (OpenCV's ``MORPH_OPEN`` moves the mask a pixel for an even kernel), computed
   only at the mask's foreground pixels (``SparseOpening``).
4. Connected components (8-connected, as ``cv2.connectedComponentsWithStats``, by
   union-find over the foreground pixels; fragments closer than ``group_gap_px`` grouped
   into one object) become
   candidates with a sub-pixel centroid weighted by the difference image, area,
   elongation and the direction of the major axis (second moments: motion blur),
   brightness. Blobs far bigger, wider or longer than a (motion-blurred) shuttle at that
   position are players and are rejected; a candidate must also stand
   ``min_contrast_sigma`` above the local noise (hysteresis).
5. Selective background update (Wren et al. 1997 running average, masked) of the frame
   divided by its gain (the background keeps one lighting level; the gain carries flicker
   and drift): background pixels follow it; pixels of objects only at a very slow rate,
   so a player standing still does not burn in; small blobs that stay put (a shuttle
   lying on the floor) are blended into the background after ``absorb_still_s``; big blobs
   whose rim has edges in the background but not in the frame are ghosts (something that
   left) and are blended in.

``mog2_detector`` is the baseline a user would try first: OpenCV's MOG2 (Zivkovic 2004)
followed by the same connected components and measurements.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import cv2
import numba
import numpy as np

from hawkeye.camera import CameraModel
from hawkeye.court import PLAY_VOLUME_M
from hawkeye.morphology import disc_table, white_top_hat
from hawkeye.records import Detections
from hawkeye.timing import add_time
from hawkeye.video import reduce_grey

_GRID = (32, 18)  # coarse grid of image positions for the expected shuttle size
_SUBSAMPLE_STEP = 7  # pixels between samples for the gain and noise statistics
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class DetectorConfig:
    """Shuttle detector settings. Pixel sizes are full-resolution raw pixels unless named
    ``_work_px`` (the working, downscaled, resolution)."""

    downscale: int = 1  # detect on a frame reduced by this factor (INTER_AREA); 0: auto
    # automatic downscale (downscale=0, needs a camera): the largest factor that keeps the
    # farthest shuttle at a typical image position (median over the size map of its
    # smallest silhouette) at least this many working pixels across
    # 2.4, at most 2: measured on simulated 1080p clips (two rigs, far shuttle 4.9 and
    # 6 px), d=2 gave the same calls (within 1-6 mm), as many 3D frames or more, 2-3x
    # faster; d=3 lost 5 % recall on one camera. At 720p (far shuttle 4 px: 2 working px)
    # d=2 also called the same but tracked 12 % fewer frames: 720p stays at d=1.
    auto_far_work_px: float = 2.4
    max_auto_downscale: int = 2
    bg_time_constant_s: float = 0.5  # background follows lighting drift this fast
    fg_time_constant_s: float = 30.0  # foreground pixels burn in this slowly (ghosts fade)
    noise_time_constant_s: float = 1.0  # per-pixel noise and global MAD tracking
    # the per-pixel noise, the threshold map and the objects' slow background blend are
    # refreshed this often (their time constants are 1 s and more): 4 frames at 120 fps
    # (every 8 frames saved ~0.2 ms a 1080p frame but moved one near-line binocular call
    # of the landing bench the wrong way)
    slow_update_s: float = 0.0333
    threshold_sigma: float = 4.0  # foreground if |diff| > threshold_sigma * noise sigma
    # a candidate's mean |diff| must reach this x the local noise sigma (hysteresis: the
    # low threshold gives the blob's extent, this one accepts it; compression junk and
    # flickering edges stay below)
    min_contrast_sigma: float = 5.0
    min_noise_gray: float = 1.0  # floor on the noise sigma (8-bit quantisation)
    max_false_pixel_frac: float = 2e-3  # of background pixels above the threshold
    max_measured: int = 200  # components measured per frame (most compact first)
    search_in_players: bool = True  # look for a bright shuttle-sized spot inside players
    max_players_searched: int = 6
    spot_contrast_sigma: float = 10.0  # a spot stands this x the local noise above the player
    spot_moved_sigma: float = 10.0  # and changed this x the local noise in the last 2 frames
    group_gap_px: float = 6.0  # foreground fragments closer than this are one object
    absorb_still_s: float = 1.0  # a small blob that stays put this long becomes background
    shuttle_size_m: tuple[float, float] = (0.06, 0.09)  # smallest / largest silhouette
    max_speed_mps: float = 60.0  # for the longest motion-blur streak expected
    # A blob larger than this x a typical shuttle there (see SizeMap.typical_px) may still
    # be a near, fast shuttle, but is most likely a player: it stays a candidate (stereo
    # checks its size in metres) and is also searched for a shuttle-sized bright spot, which
    # replaces it when found (a shuttle passing a racket or a shirt merges with it).
    typical_speed_mps: float = 15.0
    search_factor_of_typical: float = 2.0
    exposure_frac_of_frame: float = 0.5  # shutter open time / frame interval
    opening_frac_of_size: float = 0.5  # opening kernel = this x the smallest expected size
    max_opening_px: int = 7
    min_area_work_px: int = 2
    max_area_factor: float = 3.0  # reject blobs larger than this x the largest expected area
    max_width_factor: float = 2.5  # reject blobs wider than this x the largest expected size
    fallback_shuttle_px: tuple[float, float] = (3.0, 40.0)  # without a camera: size range
    fallback_blur_px: float = 80.0  # without a camera: longest streak
    max_candidates: int = 20
    ghost_check_s: float = 0.25  # how often big blobs are tested for being ghosts
    ghost_edge_ratio: float = 0.9  # ghost if the frame's edges on its rim < this x the bg's
    gain_limits: tuple[float, float] = (0.5, 2.0)
    gain_rescale_frac: float = 0.05  # rescale the background when the mean gain moves this far
    # camera movement (CameraWatch): the background every check_s against the first one,
    # reference_s in, on a copy this many pixels wide; a shift of at least compensate_px
    # (full-resolution px) found twice in a row is taken out of the detections' pixels
    # (when the correlation peak's response reaches min_response). On 12 simulated
    # cameras that did not move (720p and 1080p, 2 and 4 players, flicker, drift) the
    # checks found at most 0.36 px at 640 px wide (1.04 px at 320). The copy is reduced by
    # an integer factor (so 480 px wide at 1080p, where the working image is 960): on the
    # four unmoved 1080p cameras of bench speed and bench variety at most 0.52 px (0.36 px
    # at 640 wide), for a third of the cost.
    watch_check_s: float = 0.5
    watch_reference_s: float = 1.0
    watch_width_px: int = 640
    watch_compensate_px: float = 1.0
    watch_min_response: float = 0.2


# --- expected shuttle size from the calibration ---------------------------------------


def _ray_box_depths(centre_m: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Near/far distances (m) where rays (N, 3) from ``centre_m`` cross the play volume
    (slab method, Kay & Kajiya 1986); NaN where a ray misses it."""
    lo = np.array([PLAY_VOLUME_M["x"][0], PLAY_VOLUME_M["y"][0], 0.0])
    hi = np.array([PLAY_VOLUME_M["x"][1], PLAY_VOLUME_M["y"][1], PLAY_VOLUME_M["z"][1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - centre_m) / dirs
        t2 = (hi - centre_m) / dirs
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    t_near = np.maximum(t_near, 0.3)  # nothing is detected closer than 0.3 m
    miss = ~(t_far > t_near)
    t_near[miss] = np.nan
    t_far[miss] = np.nan
    return t_near, t_far


@dataclass(frozen=True)
class SizeMap:
    """Expected shuttle size on a coarse grid of image positions (full-resolution px).

    u_px (gx,), v_px (gy,) : grid positions.   min_px, max_px (gy, gx) : silhouette size of
    the farthest / nearest shuttle.   blur_px (gy, gx) : longest motion streak.
    typical_px (gy, gx) : extent of a typical shuttle there (largest silhouette plus the
    streak of ``typical_speed_mps``, at the middle of the ray's stretch in the play volume).
    valid (gy, gx) : the ray through that position crosses the play volume.
    """

    u_px: np.ndarray
    v_px: np.ndarray
    min_px: np.ndarray
    max_px: np.ndarray
    blur_px: np.ndarray
    typical_px: np.ndarray
    valid: np.ndarray

    def lookup(self, uv_px: np.ndarray) -> tuple[np.ndarray, ...]:
        """(N, 2) full-resolution pixels -> (min_px, max_px, blur_px, valid, typical_px),
        each (N,)."""
        iu = _grid_index(uv_px[:, 0], self.u_px)
        iv = _grid_index(uv_px[:, 1], self.v_px)
        return (self.min_px[iv, iu], self.max_px[iv, iu], self.blur_px[iv, iu],
                self.valid[iv, iu], self.typical_px[iv, iu])


def _grid_index(x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the nearest grid node (grid ascending) for each x, clipped to the grid."""
    i = np.round(np.interp(x, grid, np.arange(len(grid), dtype=float)))
    return np.minimum(np.maximum(i, 0), len(grid) - 1).astype(int)


def expected_size_map(camera: CameraModel | None, image_size: tuple[int, int], fps: float,
                      config: DetectorConfig) -> SizeMap:
    """The shuttle's expected image size over a coarse grid, from the camera model.

    For each grid position the viewing ray is cut by the play volume (court.PLAY_VOLUME_M,
    floor to ceiling height); the shuttle lies between the near and far crossing. Size in
    px = f_px * size_m / distance, scaled by the local radial distortion (barrel distortion
    shrinks objects at the edge). Without a camera, ``fallback_shuttle_px`` everywhere.
    """
    w, h = image_size
    gx, gy = _GRID
    u = (np.arange(gx) + 0.5) * w / gx - 0.5
    v = (np.arange(gy) + 0.5) * h / gy - 0.5
    shape = (gy, gx)
    if camera is None:
        lo, hi = config.fallback_shuttle_px
        return SizeMap(u, v, np.full(shape, lo), np.full(shape, hi),
                       np.full(shape, config.fallback_blur_px), np.full(shape, np.inf),
                       np.ones(shape, bool))
    uu, vv = np.meshgrid(u, v)
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    t_near, t_far = _ray_box_depths(camera.centre_m, camera.rays(uv))
    xd = (uv[:, 0] - camera.cx) / camera.sx
    yd = uv[:, 1] - camera.cy
    shrink = 1.0 / camera.distort_factor(xd * xd + yd * yd)
    f = camera.f_px * shrink
    small, large = config.shuttle_size_m
    blur_m = config.max_speed_mps * config.exposure_frac_of_frame / fps
    typical_blur_m = config.typical_speed_mps * config.exposure_frac_of_frame / fps
    valid = np.isfinite(t_near)
    far = np.where(valid, t_far, 1.0)
    near = np.where(valid, t_near, 1.0)
    mid = 0.5 * (near + far)
    return SizeMap(u, v, (f * small / far).reshape(shape), (f * large / near).reshape(shape),
                   (f * blur_m / near).reshape(shape),
                   (f * (large + typical_blur_m) / mid).reshape(shape), valid.reshape(shape))


def auto_downscale(camera: CameraModel | None, config: DetectorConfig = DetectorConfig(),
                   fps: float = 120.0) -> int:
    """The working-resolution factor for ``camera``: the largest integer d <=
    ``max_auto_downscale`` with median(far silhouette px) / d >= ``auto_far_work_px``.

    The far silhouette is the smallest expected size (``shuttle_size_m[0]`` at the farthest
    depth of the play volume) on the size map's grid. Box-filter (INTER_AREA) reduction
    keeps a blob's first moments, so the centroid stays sub-pixel while a 1080p frame costs
    a quarter of the work at d=2. Without a camera: 1 (nothing known about the size).
    """
    if camera is None:
        return 1
    sizes = expected_size_map(camera, tuple(camera.image_size), fps, config)
    if not sizes.valid.any():
        return 1
    far_px = float(np.median(sizes.min_px[sizes.valid]))
    return int(np.clip(np.floor(far_px / config.auto_far_work_px), 1, config.max_auto_downscale))


# --- connected components -> candidates ------------------------------------------------


@dataclass(frozen=True)
class _Blob:
    u: float
    v: float
    area: float
    elongation: float
    angle: float
    brightness: float
    width: float  # minor-axis full width, working px
    length: float  # major-axis full length, working px
    box: tuple[int, int, int, int] = (0, 0, 0, 0)  # x0, y0, x1, y1 (working px, +1 px rim)


def measure_components(fg: np.ndarray, labels: np.ndarray, stats: np.ndarray,
                       ids: np.ndarray, diff: np.ndarray, floor: float) -> list[_Blob]:
    """Measure the components ``ids`` (labels in ``labels``, boxes in ``stats``).

    fg : (h, w) uint8 foreground (non-zero = in).  diff : (h, w) uint8 weights.  Each
    component's pixels are its foreground pixels plus the one-pixel rim around them (its
    faint edge, and so that an opening that clipped one side does not shift the centroid);
    a rim pixel belongs to the highest label among its 8 neighbours. Centroid weighted by
    ``diff - floor`` (box-filter downscaling preserves first moments, so it stays
    sub-pixel); second moments give the axes (elongation, blur direction); brightness is
    the mean ``diff`` of the foreground pixels. Positions are working-resolution pixels.
    """
    rows, boxes = component_moments(fg, labels, stats, ids, diff, floor)
    return _blobs(rows, boxes)


# the columns of component_moments' rows (the fields of _Blob, in order)
_U, _V, _AREA, _ELONGATION, _ANGLE, _BRIGHTNESS, _WIDTH, _LENGTH = range(8)


def component_moments(fg: np.ndarray, labels: np.ndarray, stats: np.ndarray,
                      ids: np.ndarray, diff: np.ndarray, floor: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`measure_components` as arrays: rows (len(ids), 8) float64 -- u, v, area,
    elongation, angle (rad), brightness, width, length (working px; the columns ``_U`` ..
    ``_LENGTH``) -- and boxes (len(ids), 4) int64 x0, y0, x1, y1 (with the rim, clipped).
    The callers filter on the arrays and build a _Blob only for what they keep."""
    ids = np.asarray(ids, np.int64).reshape(-1)
    rows, boxes = np.empty((len(ids), 8)), np.empty((len(ids), 4), np.int64)
    if len(ids):
        _component_rows(np.ascontiguousarray(fg), np.ascontiguousarray(labels, np.int32),
                        np.ascontiguousarray(diff), stats, ids, float(floor), rows, boxes)
    return rows, boxes


@numba.njit(cache=True, error_model="numpy")  # 0 / 0 -> NaN, as in numpy
def _component_rows(fg, labels, diff, stats, ids, floor, rows, boxes):
    """:func:`component_moments`' work: each component's box with its one-pixel rim,
    clipped to the image, its sums (:func:`_moments_kernel`), and from them the row."""
    h, w = labels.shape
    for j in range(ids.shape[0]):
        x, y, bw, bh = stats[ids[j], 0], stats[ids[j], 1], stats[ids[j], 2], stats[ids[j], 3]
        boxes[j, 0], boxes[j, 1] = max(x - 1, 0), max(y - 1, 0)
        boxes[j, 2], boxes[j, 3] = min(x + bw + 1, w), min(y + bh + 1, h)
    sums = np.zeros((ids.shape[0], 8))
    _moments_kernel(fg, labels, diff, boxes, ids, floor, sums)
    for j in range(ids.shape[0]):
        mx, my, cxx, cyy, cxy = sums[j, 1], sums[j, 2], sums[j, 3], sums[j, 4], sums[j, 5]
        count, diff_sum = sums[j, 6], sums[j, 7]
        half_tr = 0.5 * (cxx + cyy)
        root = np.hypot(0.5 * (cxx - cyy), cxy)
        l1 = half_tr + root + 1.0 / 12.0  # a pixel's own variance floors the minor axis
        l2 = _weight(half_tr - root, 0.0) + 1.0 / 12.0
        rows[j, 0], rows[j, 1], rows[j, 2] = mx, my, count
        rows[j, 3] = np.sqrt(l1 / l2)
        rows[j, 4] = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
        rows[j, 5] = diff_sum / max(count, 1.0)
        rows[j, 6], rows[j, 7] = 4.0 * np.sqrt(l2), 4.0 * np.sqrt(l1)


@numba.njit(cache=True)
def _centre_pixel(row, h, w):
    """Row and column of the pixel a measured row's (u, v) falls in, clipped to (h, w)."""
    return (min(max(np.int64(row[_V] + 0.5), 0), h - 1),
            min(max(np.int64(row[_U] + 0.5), 0), w - 1))


@numba.njit(cache=True, error_model="numpy")
def _candidates_kernel(stats, fg, labels, diff, threshold, iu_table, iv_table, max_grid,
                       blur_grid, valid_grid, typical_grid, d, grow, max_area_factor,
                       max_width_factor, search_factor, max_measured, min_contrast_sigma,
                       threshold_sigma, min_area, sigma):
    """:meth:`ShuttleDetector._candidates`' work on the components of ``stats`` (rows 1..):
    the expected sizes at each box's centre (a half working pixel: the grid nodes come from
    the tables ``iu_table``, ``iv_table``, see ``_half_pixel_nodes``), which components are
    too big to be a shuttle, which are player-sized, the moments of the rest (the
    ``max_measured`` most compact when there are more) and which of them pass the size,
    area and contrast tests. Returns (rows (M, 8), boxes (M, 4), their labels (M,), whether
    each is player-sized (M,), the labels of what is not a shuttle: the too big, then the
    measured but too big, wide or long). The arithmetic of the numpy steps it replaced, in
    their order: the same values to the bit."""
    m = stats.shape[0] - 1
    smax_w, blur_w = np.empty(m), np.empty(m)
    extent = np.empty(m, np.int64)
    big, player = np.zeros(m, np.bool_), np.zeros(m, np.bool_)
    keep = np.empty(m, np.int64)
    n_keep = n_big = 0
    for j in range(m):
        x, y, w, h = stats[j + 1, 0], stats[j + 1, 1], stats[j + 1, 2], stats[j + 1, 3]
        iu, iv = iu_table[2 * x + w - 1], iv_table[2 * y + h - 1]  # twice the box centre
        smax_w[j], blur_w[j] = max_grid[iv, iu] / d, blur_grid[iv, iu] / d
        extent[j] = max(w, h) - grow
        big[j] = extent[j] > 1.5 * (smax_w[j] + blur_w[j] + 4.0)
        player[j] = extent[j] > search_factor * typical_grid[iv, iu] / d + 2.0
        if big[j]:
            n_big += 1
        elif valid_grid[iv, iu]:
            keep[n_keep] = j
            n_keep += 1
    keep = keep[:n_keep]
    if n_keep > max_measured:  # a busy frame: measure the most compact only
        keep = keep[np.argsort(extent[keep], kind="mergesort")[:max_measured]]
    rows, boxes = np.empty((keep.shape[0], 8)), np.empty((keep.shape[0], 4), np.int64)
    _component_rows(fg, labels, diff, stats, keep + 1, sigma, rows, boxes)
    hgt, wid = threshold.shape
    ok = np.zeros(keep.shape[0], np.bool_)
    too_big = np.zeros(keep.shape[0], np.bool_)
    for i in range(keep.shape[0]):
        j = keep[i]
        max_area = max_area_factor * smax_w[j] * (smax_w[j] + blur_w[j]) + 4.0
        too_big[i] = (rows[i, _AREA] > max_area
                      or rows[i, _WIDTH] > max_width_factor * smax_w[j] + 2.0
                      or rows[i, _LENGTH] > smax_w[j] + blur_w[j] + 4.0)
        vi, ui = _centre_pixel(rows[i], hgt, wid)
        local_sigma = threshold[vi, ui] / threshold_sigma
        faint = rows[i, _BRIGHTNESS] < min_contrast_sigma * local_sigma
        ok[i] = not too_big[i] and not (faint or rows[i, _AREA] < min_area)
    not_shuttle = np.empty(n_big + int(too_big.sum()), np.int64)
    k = 0
    for j in range(m):
        if big[j]:
            not_shuttle[k] = j + 1
            k += 1
    for i in range(keep.shape[0]):
        if too_big[i]:
            not_shuttle[k] = keep[i] + 1
            k += 1
    kept = keep[ok]
    return rows[ok], boxes[ok], kept + 1, player[kept], not_shuttle


def _blobs(rows: np.ndarray, boxes: np.ndarray) -> list[_Blob]:
    """_Blobs of component_moments' rows (one conversion to Python values for them all)."""
    return [_Blob(*row, box=tuple(box))
            for row, box in zip(rows.tolist(), boxes.tolist(), strict=True)]


@numba.njit(cache=True)
def _rim_label(fg, labels, y, x, h, w):
    """Label a pixel takes as rim (the highest of its 8 neighbours' labels, neighbours
    clipped to the image: at an edge the clipped "neighbour" can be the pixel itself) or -1
    if it is not rim (no neighbour brighter in ``fg``: the 3x3 dilation of ``fg``, in-image
    neighbours only, does not exceed the pixel). h, w: the image's shape."""
    own = fg[y, x]
    if own == 255:  # nothing in uint8 is brighter: most pixels of a binary mask's blob
        return -1
    rim = False
    for yy in range(max(y - 1, 0), min(y + 2, h)):
        for xx in range(max(x - 1, 0), min(x + 2, w)):
            if fg[yy, xx] > own:
                rim = True
                break
        if rim:
            break
    if not rim:
        return -1
    r0, r2 = max(y - 1, 0), min(y + 1, h - 1)
    c0, c2 = max(x - 1, 0), min(x + 1, w - 1)
    return max(labels[r0, c0], labels[r0, x], labels[r0, c2], labels[y, c0], labels[y, c2],
               labels[r2, c0], labels[r2, x], labels[r2, c2])


@numba.njit(cache=True, error_model="numpy")  # 0 / 0 -> NaN, as in numpy
def _moments_kernel(fg, labels, diff, boxes, ids, floor, out):
    """Per component j (label ids[j], its box with the rim, clipped, (x0, y0, x1, y1)
    boxes[j]): out[j] = (sum of weights, weighted mean x, mean y, weighted central second
    moments xx, yy, xy, foreground pixel count, sum of diff over the foreground pixels).
    Weights max(diff - floor, 0), plus 1e-6 on foreground pixels. Pixels are summed
    foreground first, then rim, each in row-major order (the order of a whole-image pass)."""
    h, w = labels.shape
    size = 0
    for j in range(ids.shape[0]):
        size = max(size, (boxes[j, 2] - boxes[j, 0]) * (boxes[j, 3] - boxes[j, 1]))
    px_x = np.empty(size, np.int64)
    px_y = np.empty(size, np.int64)
    px_w = np.empty(size, np.float64)
    for j in range(ids.shape[0]):
        k = ids[j]
        x0, y0, x1, y1 = boxes[j, 0], boxes[j, 1], boxes[j, 2], boxes[j, 3]
        n = 0
        count = diff_sum = 0.0
        for y in range(y0, y1):  # the component's own pixels
            for x in range(x0, x1):
                if fg[y, x] != 0 and labels[y, x] == k:
                    px_x[n], px_y[n], px_w[n] = x, y, _weight(diff[y, x], floor) + 1e-6
                    n += 1
                    count += 1.0
                    diff_sum += float(diff[y, x])
        for y in range(y0, y1):  # then its rim
            for x in range(x0, x1):
                if _rim_label(fg, labels, y, x, h, w) == k:
                    px_x[n], px_y[n], px_w[n] = x, y, _weight(diff[y, x], floor) + 0.0
                    n += 1
        sw = sx = sy = 0.0
        for i in range(n):
            sw += px_w[i]
            sx += px_w[i] * px_x[i]
            sy += px_w[i] * px_y[i]
        mx, my = sx / sw, sy / sw
        cxx = cyy = cxy = 0.0
        for i in range(n):
            dx, dy = px_x[i] - mx, px_y[i] - my
            cxx += px_w[i] * dx * dx
            cyy += px_w[i] * dy * dy
            cxy += px_w[i] * dx * dy
        out[j, 0], out[j, 1], out[j, 2] = sw, mx, my
        out[j, 3], out[j, 4], out[j, 5] = cxx / sw, cyy / sw, cxy / sw
        out[j, 6], out[j, 7] = count, diff_sum


@numba.njit(cache=True)
def _weight(d, floor):
    """max(d - floor, 0) as np.maximum gives it (NaN stays NaN)."""
    t = float(d) - floor
    return t if (t > 0.0 or t != t) else 0.0


def connected_components(mask: np.ndarray, labels: np.ndarray | None = None,
                         row_spans: tuple[np.ndarray, np.ndarray] | None = None
                         ) -> tuple[int, np.ndarray, np.ndarray]:
    """``cv2.connectedComponentsWithStats`` (8-connected) of a sparse mask, computed from its
    foreground pixels only (union-find over ``cv2.findNonZero``'s raster-order list, so the
    labels come in the same raster order of each component's first pixel). Returns (n,
    labels (h, w) int32, stats (n, 5)); row 0 is the background, as in OpenCV. ``labels``
    (optional) is an all-zero int32 buffer to reuse; the caller zeroes it again through
    ``clear_labels``. ``row_spans`` (optional, (lo, hi) (h,) int32): every set pixel of
    row y lies in columns lo[y] .. hi[y] (none when lo > hi); the components are then
    found from the runs of set pixels there (:func:`_label_runs`, the same labels and
    stats) and the spans are emptied for the next frame."""
    h, w = mask.shape
    if labels is None:
        labels = np.zeros((h, w), np.int32)
    if row_spans is not None:
        stats = _label_runs(mask, labels, *row_spans)
        return len(stats), labels, stats
    pts = cv2.findNonZero(mask)
    if pts is None:
        return 1, labels, np.zeros((1, 5), np.int32)
    stats = _label_points(pts.reshape(-1, 2), labels)
    return len(stats), labels, stats


@numba.njit(cache=True)
def _label_runs(mask, labels, span_lo, span_hi):
    """:func:`_label_points`' labels and stats, from the runs of set pixels of ``mask`` in
    each row's span (Rosenfeld & Pfaltz 1966's two passes, on runs: a run joins the runs
    of the row above that overlap it or touch it diagonally); the spans are reset to empty.
    Components are numbered in the raster order of their first pixel, which starts their
    first run."""
    h, w = mask.shape
    n_runs = 0
    for y in range(h):
        if span_lo[y] <= span_hi[y]:
            n_runs += (span_hi[y] - span_lo[y]) // 2 + 1  # at most this many runs in a span
    starts, ends = np.empty(n_runs, np.int64), np.empty(n_runs, np.int64)
    rows = np.empty(n_runs, np.int64)
    n = 0
    for y in range(h):
        x, x_end = span_lo[y], span_hi[y] + 1
        span_lo[y], span_hi[y] = w, -1
        row = mask[y]
        while x < x_end:
            if row[x] == 0:
                x += 1
                continue
            starts[n], rows[n] = x, y
            while x < x_end and row[x] != 0:
                x += 1
            ends[n] = x - 1
            n += 1
    parent = np.arange(n)
    above, above_end = 0, 0  # the runs of the row above: above .. above_end - 1
    i = 0
    while i < n:
        y = rows[i]
        j = i
        while j < n and rows[j] == y:
            j += 1
        if i == 0 or rows[i - 1] != y - 1:
            above, above_end = i, i  # no run on the row above
        q = above
        for r in range(i, j):
            while q < above_end and ends[q] < starts[r] - 1:
                q += 1
            t = q
            while t < above_end and starts[t] <= ends[r] + 1:
                a, b = _find(parent, r), _find(parent, t)
                if a != b:
                    parent[max(a, b)] = min(a, b)  # the root is a component's first run
                t += 1
        above, above_end = i, j
        i = j
    return _number_runs(parent, starts[:n], ends[:n], rows[:n], labels)


@numba.njit(cache=True)
def _number_runs(parent, starts, ends, rows, labels):
    """Number the components of runs (row ``rows[r]``, columns ``starts[r]`` .. ``ends[r]``,
    in raster order; ``parent`` their union-find forest, each root its component's first
    run) 1, 2, .. in the order of their first run, write the numbers into ``labels``, and
    return the (n + 1, 5) int32 stats (x, y, width, height, area), row 0 the background's
    (zeros)."""
    n = starts.shape[0]
    comp = np.full(n, -1, np.int64)
    box = np.zeros((n + 1, 5), np.int64)  # x0, y0, x1, y1, area per component
    k = 0
    for r in range(n):
        root = _find(parent, r)
        if comp[root] < 0:
            k += 1
            comp[root] = k
            box[k, 0], box[k, 1], box[k, 2] = starts[r], rows[r], ends[r]
        c = comp[root]
        box[c, 0], box[c, 2] = min(box[c, 0], starts[r]), max(box[c, 2], ends[r])
        box[c, 3] = rows[r]
        box[c, 4] += ends[r] - starts[r] + 1
        labels[rows[r], starts[r]:ends[r] + 1] = c
    stats = np.zeros((k + 1, 5), np.int32)
    for c in range(1, k + 1):
        stats[c, 0], stats[c, 1] = box[c, 0], box[c, 1]
        stats[c, 2], stats[c, 3] = box[c, 2] - box[c, 0] + 1, box[c, 3] - box[c, 1] + 1
        stats[c, 4] = box[c, 4]
    return stats


@numba.njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True)
def _label_points(pts, labels):
    """Label the foreground pixels ``pts`` ((N, 2) x, y in raster order) 8-connected into
    ``labels`` (all zero on entry); returns the (n + 1, 5) stats (x, y, width, height,
    area), row 0 the background's (zeros)."""
    n = pts.shape[0]
    h, w = labels.shape
    parent = np.arange(n)
    for i in range(n):
        labels[pts[i, 1], pts[i, 0]] = i + 1
    for i in range(n):
        x, y = pts[i, 0], pts[i, 1]
        for dx, dy in ((-1, 0), (-1, -1), (0, -1), (1, -1)):  # neighbours seen before
            xx, yy = x + dx, y + dy
            if 0 <= xx < w and yy >= 0 and labels[yy, xx] > 0:
                a, b = _find(parent, i), _find(parent, labels[yy, xx] - 1)
                if a != b:
                    parent[max(a, b)] = min(a, b)  # the root is a component's first pixel
    xs = pts[:, 0].astype(np.int64)  # each pixel a run of one
    return _number_runs(parent, xs, xs, pts[:, 1].astype(np.int64), labels)


def opening(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Morphological opening of a uint8 mask: the union of the kernel's translates that fit
    inside it (Serra 1982). ``cv2.morphologyEx(MORPH_OPEN)`` erodes and dilates with the same
    anchor, which for an even-sized kernel moves the result by a pixel down and right (a
    4x4 square opened by a 2x2 kernel comes out one pixel off): a bias in every centroid.
    Here the dilation uses the kernel reflected about its anchor, so nothing moves."""
    kh, kw = kernel.shape
    ax, ay = kw // 2, kh // 2
    eroded = cv2.erode(mask, kernel, anchor=(ax, ay))
    return cv2.dilate(eroded, np.ascontiguousarray(kernel[::-1, ::-1]),
                      anchor=(kw - 1 - ax, kh - 1 - ay))


class SparseOpening:
    """The opening of a mask by a kernel that varies over the image, computed only at its
    foreground pixels (a frame's mask is mostly empty: well under 1 % set).

    region : (h, w) uint8, the index into ``kernels`` of each pixel's kernel.  ``apply(mask)``
    equals, at every pixel, :func:`opening` of the whole mask by that pixel's kernel (pixels
    outside the image count as set, as in OpenCV's erosion); a 1x1 kernel keeps the mask."""

    def __init__(self, region: np.ndarray, kernels: list[np.ndarray]) -> None:
        self.region = np.ascontiguousarray(region, np.uint8)
        offsets, starts = [], [0]
        for k in kernels:
            dy, dx = np.nonzero(k)
            # the opening does not depend on the anchor: any pixel of the kernel serves
            ay, ax = (k.shape[0] // 2, k.shape[1] // 2) if k[k.shape[0] // 2, k.shape[1] // 2] \
                else (dy[0], dx[0])
            offsets.append(np.column_stack([dy - ay, dx - ax]))
            starts.append(starts[-1] + len(dy))
        self.offsets = np.ascontiguousarray(np.vstack(offsets), np.int32)
        self.starts = np.array(starts, np.int64)
        self.sizes = np.array([max(k.shape) for k in kernels], np.int64)  # side, px
        self.boxes = np.array([self._box(i, k) for i, k in enumerate(kernels)], np.int64)
        self.spans: tuple[np.ndarray, np.ndarray] | None = None  # kept for the grouping
        self.row_spans: tuple[np.ndarray, np.ndarray] | None = None

    def _box(self, index: int, kernel: np.ndarray) -> tuple[int, int, int, int]:
        """x0, y0, x1, y1 of this kernel's region grown by the kernel's reach."""
        x, y, bw, bh = cv2.boundingRect((self.region == index).astype(np.uint8))
        pad = max(kernel.shape)
        return x - pad, y - pad, x + bw + pad, y + bh + pad

    def apply(self, mask: np.ndarray) -> np.ndarray:
        return self.apply_and_group(mask, 1)[0]

    def apply_and_group(self, mask: np.ndarray, group_px: int,
                        buffers: tuple[np.ndarray, np.ndarray] | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
        """The opened mask and its dilation by a ``group_px`` square (as ``cv2.dilate`` with
        its default anchor gives it; the opened mask itself when ``group_px`` <= 1).
        ``buffers`` (optional): two all-zero arrays of the mask's shape and type to write
        them to (a fresh frame-sized array costs its page faults every frame); the grouped
        mask covers the opened one, so zeroing the grouped one's component boxes
        (:func:`clear_labels`) clears both. When grouping, ``row_spans`` is left holding
        where the grouped mask's set pixels lie (see :func:`connected_components`; None
        otherwise), for the labelling to read only there."""
        out, grouped = buffers if buffers is not None else (np.zeros_like(mask), None)
        self.row_spans = None
        if group_px <= 1:
            grouped = out
        else:
            if grouped is None:
                grouped = np.zeros_like(mask)
            if self.spans is None or self.spans[0].shape[0] != mask.shape[0]:
                self.spans = _empty_spans(mask.shape)
            self.row_spans = self.spans
        pts = cv2.findNonZero(mask)
        if pts is not None:
            pts = pts.reshape(-1, 2)
            _open_at(mask, self.region, pts, self.sizes, self.offsets, self.starts,
                     self.boxes, out)
            if group_px > 1:
                _dilate_at(out, pts, int(group_px), grouped, *self.spans)
        return out, grouped


@numba.njit(cache=True)
def _open_at(mask, region, pts, sizes, offsets, starts, boxes, out):
    """:meth:`SparseOpening.apply`'s work: for each kernel, each foreground pixel p of its
    (grown) region whose translate of the kernel fits in the mask sets the translate's
    pixels that belong to the region."""
    h, w = mask.shape
    for i in range(pts.shape[0]):
        x, y = pts[i, 0], pts[i, 1]
        if sizes[region[y, x]] <= 1:
            out[y, x] = 255
    for k in range(sizes.shape[0]):
        if sizes[k] <= 1:
            continue
        x0, y0, x1, y1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        for i in range(pts.shape[0]):
            x, y = pts[i, 0], pts[i, 1]
            if x < x0 or x >= x1 or y < y0 or y >= y1:
                continue
            fits = True
            for j in range(starts[k], starts[k + 1]):
                yy, xx = y + offsets[j, 0], x + offsets[j, 1]
                if 0 <= yy < h and 0 <= xx < w and mask[yy, xx] == 0:
                    fits = False
                    break
            if not fits:
                continue
            for j in range(starts[k], starts[k + 1]):
                yy, xx = y + offsets[j, 0], x + offsets[j, 1]
                if 0 <= yy < h and 0 <= xx < w and region[yy, xx] == k:
                    out[yy, xx] = 255


@numba.njit(cache=True)
def _dilate_at(mask, pts, k, out, span_lo, span_hi):
    """``out`` |= ``cv2.dilate(mask, ones((k, k)))`` (anchor k // 2), from the candidate
    pixels ``pts`` (every set pixel of ``mask`` among them); each row's span (span_lo[y]
    .. span_hi[y], (h,) int32) is widened to cover what is set in it."""
    h, w = mask.shape
    a = k // 2
    for i in range(pts.shape[0]):
        x, y = pts[i, 0], pts[i, 1]
        if mask[y, x] == 0:
            continue
        x0, x1 = max(x + a - k + 1, 0), min(x + a + 1, w)
        for yy in range(max(y + a - k + 1, 0), min(y + a + 1, h)):
            span_lo[yy], span_hi[yy] = min(span_lo[yy], x0), max(span_hi[yy], x1 - 1)
            for xx in range(x0, x1):
                out[yy, xx] = 255


def _empty_spans(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Row spans (lo, hi) (h,) int32 that hold nothing (lo > hi on every row)."""
    return np.full(shape[0], shape[1], np.int32), np.full(shape[0], -1, np.int32)


def clear_labels(labels: np.ndarray, stats: np.ndarray, *more: np.ndarray) -> None:
    """Zero the boxes of the components in ``stats`` (rows 1..) of a reused label buffer
    (and of the buffers ``more``, of its shape)."""
    if len(stats) > 200:
        for a in (labels, *more):
            a.fill(0)
        return
    for a in (labels, *more):
        _zero_boxes(a, stats)


@numba.njit(cache=True)
def _zero_boxes(image, stats):
    """Zero the boxes (x, y, w, h) of stats' rows 1.. in image."""
    for k in range(1, stats.shape[0]):
        x, y, w, h = stats[k, 0], stats[k, 1], stats[k, 2], stats[k, 3]
        for yy in range(y, y + h):
            image[yy, x:x + w] = 0


def _gradient(img: np.ndarray) -> np.ndarray:
    """Sobel gradient magnitude of a float32 image."""
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.magnitude(gx, gy)


def _uint8_quantiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """``np.quantile(values, q)`` (linear interpolation) of uint8 values for each q, from
    their histogram: no sort of the sample."""
    return _histogram_quantiles(np.bincount(values.ravel(), minlength=256), qs)


def _histogram_quantiles(hist: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """:func:`_uint8_quantiles` of the values whose (256,) histogram is ``hist``."""
    return _histogram_quantiles_kernel(np.asarray(hist, np.int64), np.array(qs, float)).tolist()


@numba.njit(cache=True)
def _histogram_quantiles_kernel(hist, qs):
    """:func:`_histogram_quantiles`' work, compiled (it runs every frame): for each q the
    linear interpolation between the order statistics around q (n - 1), read off the
    cumulative histogram."""
    cum = np.cumsum(hist)
    n = cum[-1]
    out = np.empty(qs.shape[0])
    for i in range(qs.shape[0]):
        pos = qs[i] * (n - 1)
        k = np.int64(np.floor(pos))
        a = np.searchsorted(cum, k + 1)
        b = np.searchsorted(cum, min(k + 2, n))
        t = pos - k
        out[i] = a + (b - a) * t if t < 0.5 else b - (b - a) * (1.0 - t)
    return out


@numba.njit(cache=True)
def _moved_pixels(fg, labels, gray, prev0, prev1, threshold, bg, gain, label, x0, y0, factor,
                  out):
    """Set ``out`` (the box at x0, y0 of out's shape) where a pixel is foreground of
    ``label``, brighter than the background ``bg`` x ``gain`` (float32 arithmetic, as numpy
    does it) and differs from one of the last two frames by more than ``factor`` x its
    threshold; returns the set pixels' bounding box (x0, y0, x1, y1 inclusive, box
    coordinates) and their count, or (-1, -1, -1, -1, 0) if none is."""
    bx0, by0, bx1, by1 = out.shape[1], out.shape[0], -1, -1
    count = 0
    gain32 = np.float32(gain)
    for j in range(out.shape[0]):
        y = y0 + j
        for i in range(out.shape[1]):
            x = x0 + i
            if fg[y, x] == 0 or labels[y, x] != label:
                continue
            if not np.float32(gray[y, x]) > gain32 * bg[y, x]:
                continue
            g = np.int32(gray[y, x])
            moved = max(abs(g - np.int32(prev0[y, x])), abs(g - np.int32(prev1[y, x])))
            if moved > factor * np.float64(threshold[y, x]):
                out[j, i] = True
                count += 1
                bx0, by0, bx1, by1 = min(bx0, i), min(by0, j), max(bx1, i), max(by1, j)
    if bx1 < 0:
        return -1, -1, -1, -1, 0
    return bx0, by0, bx1, by1, count


@numba.njit(cache=True)
def _spots_kernel(maybe, hat, threshold, diff, threshold_sigma, spot_contrast_sigma,
                  min_contrast_sigma, min_area, limit_px):
    """:meth:`ShuttleDetector._bright_spots_in`'s work on one crop (all (h, w), the crop's
    pixels): the spots -- 8-connected components of ``maybe`` & (top-hat ``hat`` >
    ``spot_contrast_sigma`` x the local sigma, ``threshold`` / ``threshold_sigma``) with at
    least ``min_area`` pixels and no side longer than ``limit_px`` -- measured as
    :func:`component_moments` does (weights ``hat``, floor 0), their brightness the mean
    ``diff`` of the pixels of the spot the centroid falls in (0 outside every spot), kept
    when it is not below ``min_contrast_sigma`` x the local sigma at the centroid. Returns
    (rows (M, 8), boxes (M, 4)) in crop coordinates (the arithmetic of the numpy steps it
    replaced, in their order: the same values to the bit)."""
    h, w = hat.shape
    accept = np.zeros((h, w), np.uint8)
    n = 0
    for y in range(h):
        for x in range(w):
            local_sigma = threshold[y, x] / threshold_sigma
            if maybe[y, x] and hat[y, x] > spot_contrast_sigma * local_sigma:
                accept[y, x] = 1
                n += 1
    if n == 0:
        return np.empty((0, 8)), np.empty((0, 4), np.int64)
    pts = np.empty((n, 2), np.int32)  # raster order, as cv2.findNonZero lists them
    i = 0
    for y in range(h):
        for x in range(w):
            if accept[y, x]:
                pts[i, 0], pts[i, 1] = x, y
                i += 1
    labels = np.zeros((h, w), np.int32)
    stats = _label_points(pts, labels)
    ok = np.empty(stats.shape[0] - 1, np.int64)
    m = 0
    for j in range(1, stats.shape[0]):
        if stats[j, 4] >= min_area and max(stats[j, 2], stats[j, 3]) <= limit_px:
            ok[m] = j
            m += 1
    rows, boxes = np.empty((m, 8)), np.empty((m, 4), np.int64)
    if m == 0:
        return rows, boxes
    _component_rows(accept, labels, hat, stats, ok[:m], 0.0, rows, boxes)
    diff_sum = np.zeros(stats.shape[0])
    for y in range(h):
        for x in range(w):
            diff_sum[labels[y, x]] += diff[y, x]
    keep = np.zeros(m, np.bool_)
    for j in range(m):
        vi, ui = _centre_pixel(rows[j], h, w)
        inside = labels[vi, ui]
        mean = diff_sum[inside] / max(stats[inside, 4], 1)
        rows[j, _BRIGHTNESS] = mean if inside > 0 else 0.0
        local_sigma = threshold[vi, ui] / threshold_sigma
        keep[j] = not rows[j, _BRIGHTNESS] < min_contrast_sigma * local_sigma
    return rows[keep], boxes[keep]


@numba.njit(cache=True)
def _spot_search_kernel(players, stats, fg, labels, gray, prev0, prev1, threshold, bg, gain,
                        diff, iu_table, iv_table, max_grid, typical_grid, d, discs,
                        max_players, moved_factor, threshold_sigma, spot_contrast_sigma,
                        min_contrast_sigma, min_area):
    """:meth:`ShuttleDetector._bright_spots_in`'s work: the ``max_players`` largest of the
    labels ``players`` (by area; ties in the given order), each searched in its box grown
    by 2 px (clipped), with a disc of ``discs[k]`` (morphology.disc_table), k from the
    expected size at the box's centre: the moved pixels (:func:`_moved_pixels`), the top-hat
    of the frame's crop around them (morphology.white_top_hat), and the spots in it
    (:func:`_spots_kernel`). Returns (rows (M, 8), boxes (M, 4)) in image coordinates, the
    players' spots in search order."""
    hgt, wid = diff.shape
    areas = np.empty(players.shape[0], np.int64)
    for i in range(players.shape[0]):
        areas[i] = -np.int64(stats[players[i], 4])
    order = players[np.argsort(areas, kind="mergesort")[:max_players]]
    all_rows, all_boxes = [], []
    total = 0
    for label in order:
        x, y, w, h = stats[label, 0], stats[label, 1], stats[label, 2], stats[label, 3]
        x0, y0 = max(x - 2, 0), max(y - 2, 0)
        x1, y1 = min(x + w + 2, wid), min(y + h + 2, hgt)
        iu, iv = iu_table[x0 + x1], iv_table[y0 + y1]  # twice the grown box's centre
        size = min(max_grid[iv, iu] / d, typical_grid[iv, iu] / d)
        k = min(max(np.int64(np.rint(size)) + 2 | 1, 3), discs.shape[1])  # the widest held
        # only foreground pixels of this blob, brighter than the background model there,
        # that moved in the last two frames (see _bright_spots_in)
        maybe = np.zeros((y1 - y0, x1 - x0), np.bool_)
        bx0, by0, bx1, by1, count = _moved_pixels(fg, labels, gray, prev0, prev1, threshold,
                                                  bg, gain, label, x0, y0, moved_factor, maybe)
        if count < max(min_area, 1):
            continue  # too few such pixels for a spot (or none)
        # the top-hat only where a spot can be: an opening with a k-disc reads pixels up to
        # k - 1 away (erode, then dilate), so on this crop (clipped to the box, as the whole
        # box's was) it equals the whole box's on the pixels that matter; one more for the
        # rim (see measure_components)
        cx0, cy0 = max(bx0 - k, 0), max(by0 - k, 0)
        cx1, cy1 = min(bx1 + 1 + k, x1 - x0), min(by1 + 1 + k, y1 - y0)
        x0, y0, x1, y1 = x0 + cx0, y0 + cy0, x0 + cx1, y0 + cy1
        hat = white_top_hat(gray[y0:y1, x0:x1], discs[k, :k])
        rows, boxes = _spots_kernel(maybe[cy0:cy1, cx0:cx1], hat, threshold[y0:y1, x0:x1],
                                    diff[y0:y1, x0:x1], threshold_sigma, spot_contrast_sigma,
                                    min_contrast_sigma, min_area, size + 2.0)
        for j in range(rows.shape[0]):
            rows[j, _U] += x0
            rows[j, _V] += y0
            boxes[j, 0] += x0
            boxes[j, 1] += y0
            boxes[j, 2] += x0
            boxes[j, 3] += y0
        all_rows.append(rows)
        all_boxes.append(boxes)
        total += rows.shape[0]
    out_rows, out_boxes = np.empty((total, 8)), np.empty((total, 4), np.int64)
    i = 0
    for j in range(len(all_rows)):
        n = all_rows[j].shape[0]
        out_rows[i:i + n] = all_rows[j]
        out_boxes[i:i + n] = all_boxes[j]
        i += n
    return out_rows, out_boxes


@numba.njit(cache=True)
def _difference(gray, bg, gain, threshold, diff, raw):
    """``diff = |gray - bg x gain|`` and ``raw = 255 where diff > threshold`` (all (h, w);
    ``raw`` 0 elsewhere) in one pass: what ``cv2.absdiff(gray, cv2.convertScaleAbs(bg,
    alpha=gain))`` and ``cv2.compare(.., CMP_GT)`` give (bg x gain in float32, rounded half
    to even and saturated), reading the float background once."""
    g = np.float32(gain)
    for y in range(gray.shape[0]):
        src, b, t, d, r = gray[y], bg[y], threshold[y], diff[y], raw[y]
        for x in range(src.shape[0]):
            level = np.int32(min(np.rint(abs(b[x] * g)), np.float32(255.0)))
            v = abs(np.int32(src[x]) - level)
            d[x] = v
            r[x] = 255 if v > t[x] else 0


@numba.njit(cache=True)
def _repaint_boxes(mask, old, new):
    """Set mask to 255 in the boxes ``old`` and then to 0 in the boxes ``new`` ((M, 4) x0,
    y0, x1, y1 each, clipped to the image)."""
    h, w = mask.shape
    for boxes, value in ((old, np.uint8(255)), (new, np.uint8(0))):
        for k in range(boxes.shape[0]):
            x0, x1 = max(boxes[k, 0], 0), min(boxes[k, 2], w)
            for y in range(max(boxes[k, 1], 0), min(boxes[k, 3], h)):
                mask[y, x0:x1] = value


@numba.njit(cache=True)
def _grid_gain_ratios(gray, bg, update_mask, start, step, every, out):
    """Frame / background ratios (float32) at the grid pixels (rows and columns start,
    start + step, ...) that are background (``update_mask`` set) and not dark (bg > 8):
    the 0th, every-th, 2 every-th, ... of them in row-major order, written to ``out``;
    returns how many grid pixels qualify and how many ratios were written."""
    n = m = 0
    wait = 0  # qualifying pixels to pass before the next ratio (a modulo costs more)
    for y in range(start, gray.shape[0], step):
        for x in range(start, gray.shape[1], step):
            if update_mask[y, x] > 0 and bg[y, x] > 8.0:
                if wait == 0:
                    out[m] = np.float32(gray[y, x]) / bg[y, x]
                    m += 1
                    wait = every
                wait -= 1
                n += 1
    return n, m


@numba.njit(cache=True)
def _median(values):
    """``np.median`` of a float32 array, compiled: a radix select on the bit patterns (on
    the speed match's 3500 gain ratios a frame 18 us, numba's quickselect 39 us, which
    mispredicts its branches, numpy 48 us), numba's own median where a value is negative
    or NaN. The mean
    of the two middle values comes out in float64; as np.float32 it equals numpy's float32
    result (halving is exact, so one rounding either way)."""
    n = values.shape[0]
    bits = values.view(np.uint32)
    for i in range(n):
        if bits[i] >= np.uint32(0x7F800000):  # negative (sign bit), inf or NaN
            return np.median(values)
    upper = _float32_of_bits(_rank_bits(bits, n // 2))
    if n % 2:
        return np.float64(upper)
    lower = _float32_of_bits(_rank_bits(bits, n // 2 - 1))
    return (np.float64(lower) + np.float64(upper)) / 2.0


@numba.njit(cache=True)
def _rank_bits(bits, k):
    """The k-th smallest (0-based) of the uint32 ``bits``: a radix select, 11 + 11 + 10
    bits a pass (for non-negative finite float32 values their bit patterns sort as they
    do)."""
    prefix = np.uint32(0)
    mask = np.uint32(0)
    for shift, width in ((21, 11), (10, 11), (0, 10)):
        hist = np.zeros(1 << width, np.int64)
        digit = np.uint32((1 << width) - 1)
        for i in range(bits.shape[0]):
            if (bits[i] & mask) == prefix:
                hist[(bits[i] >> np.uint32(shift)) & digit] += 1
        below = 0
        for d in range(1 << width):
            if below + hist[d] > k:
                k -= below
                prefix |= np.uint32(d) << np.uint32(shift)
                mask |= digit << np.uint32(shift)
                break
            below += hist[d]
    return prefix


@numba.njit(cache=True)
def _float32_of_bits(b):
    """The float32 whose bit pattern is the uint32 ``b``."""
    return np.array([b], np.uint32).view(np.float32)[0]


@numba.njit(cache=True)
def _grid_histogram(diff, update_mask, start, step):
    """(256,) histogram of ``diff`` at the grid pixels (as :func:`_grid_gain_ratios`) that
    are background; of all the grid pixels when fewer than 50 are."""
    background = np.zeros(256, np.int64)
    every = np.zeros(256, np.int64)
    n = 0
    for y in range(start, diff.shape[0], step):
        for x in range(start, diff.shape[1], step):
            every[diff[y, x]] += 1
            if update_mask[y, x] > 0:
                background[diff[y, x]] += 1
                n += 1
    return background if n >= 50 else every


@numba.njit(cache=True)
def _threshold_from_noise(noise, k, floor, out):
    """``out = max(round(k sqrt(noise)), floor)``, saturated to uint8 (as
    ``cv2.max(cv2.convertScaleAbs(cv2.sqrt(noise), alpha=k), floor)``: float32, halves
    rounded to even)."""
    k32 = np.float32(k)
    for y in range(noise.shape[0]):
        for x in range(noise.shape[1]):
            v = min(np.rint(np.sqrt(noise[y, x]) * k32), np.float32(255.0))
            out[y, x] = max(np.int32(v), floor)
    return out


@numba.njit(cache=True, fastmath={"contract"})  # a * b + c as one fused multiply-add
def _blend_background(gray, diff, update_mask, bg, noise, inv_gain, a_bg, a_object, a_noise):
    """One pass of step 5's running averages (Wren et al. 1997): with ``a = a_bg`` where
    ``update_mask`` is set (background) and ``a_object`` elsewhere, ``bg += a (gray x
    inv_gain - bg)``; and ``noise += a_noise (diff^2 - noise)`` on background pixels; a
    weight of 0 leaves a pixel as it is. What ``cv2.multiply(gray, inv_gain,
    dtype=CV_32F)`` and three masked ``cv2.accumulateWeighted`` give (float32 ``dst + (src -
    dst) a`` with one rounding: bit for bit where the CPU has fused multiply-add, as OpenCV
    uses it; else within a unit in the last place), at a fifth of their cost and without
    the two float images made for them."""
    ab, ao, an = np.float32(a_bg), np.float32(a_object), np.float32(a_noise)
    for y in range(gray.shape[0]):
        for x in range(gray.shape[1]):
            level = np.float32(np.float64(gray[y, x]) * inv_gain)  # as cv2.multiply rounds
            b = bg[y, x]
            bg[y, x] = (level - b) * (ab if update_mask[y, x] != 0 else ao) + b
    if a_noise == 0.0:
        return
    for y in range(gray.shape[0]):
        for x in range(gray.shape[1]):
            q = noise[y, x]
            d2 = np.float32(np.int32(diff[y, x]) * np.int32(diff[y, x]))
            noise[y, x] = (d2 - q) * (an if update_mask[y, x] != 0 else np.float32(0.0)) + q


def _to_full(uv_work: np.ndarray, downscale: int) -> np.ndarray:
    """Working-resolution pixel centres -> full-resolution raw pixels (pixel centre (0,0))."""
    return (uv_work + 0.5) * downscale - 0.5


def _detections(blobs: list[_Blob], frame_index: int, downscale: int,
                shift_px: np.ndarray | None = None) -> Detections:
    """The blobs as Detections in full-resolution raw pixels, less the camera's measured
    shift (``shift_px`` (2,); see CameraWatch)."""
    if not blobs:
        return Detections.empty()
    columns = np.array([(b.u, b.v, b.area, b.elongation, b.angle, b.brightness)
                        for b in blobs], float).T.copy()  # one conversion, rows contiguous
    uv = _to_full(np.ascontiguousarray(columns[:2].T), downscale)
    if shift_px is not None and shift_px.any():
        uv -= shift_px
    return Detections(
        frame=np.full(len(blobs), frame_index, int),
        uv_px=uv,
        area_px=columns[2] * downscale**2,
        elongation=columns[3],
        angle_rad=columns[4],
        brightness=columns[5],
    )


def to_gray(frame: np.ndarray, downscale: int = 1) -> np.ndarray:
    """BGR (or already grey) uint8 frame -> grey uint8 at 1/downscale (area averaging)."""
    return reduce_grey(frame, downscale)


# --- camera movement -----------------------------------------------------------------------


class CameraWatch:
    """Did the camera move since the start (a knock on the stand, a head that slipped)?

    Every ``watch_check_s`` the detector's background model (the scene without its moving
    players) is compared with the first settled one, ``watch_reference_s`` into the video,
    by phase correlation (Kuglin & Hines 1975; ``cv2.phaseCorrelate``, Hanning window,
    sub-pixel peak) on a copy at most ``watch_width_px`` wide, reduced by an integer
    factor. A small pan or tilt moves the whole image by nearly one shift, so the
    calibration holds again once the detections' pixels are shifted back: ``shift_px``
    (2,), full-resolution px, the latest shift of at least ``watch_compensate_px`` found
    twice in a row (:meth:`_decide`), or zero.
    ``seen`` lists every check: (frame, dx_px, dy_px, response, and the shift applied from
    then on, x and y). The shift lags a move by up to two checks and the background's
    settling (``bg_time_constant_s``)."""

    def __init__(self, work_size: tuple[int, int], full_size: tuple[int, int], fps: float,
                 config: DetectorConfig) -> None:
        ww, wh = work_size
        # an integer reduction: INTER_AREA's fast path (960 -> 640 px, a factor of 1.5,
        # cost 0.74 ms against 0.08 for 960 -> 480), and a third of the pixels to correlate
        f = max(-(-int(ww) // max(int(config.watch_width_px), 1)), 1)
        self.size = (max(int(ww) // f, 8), max(int(wh) // f, 8))
        self.scale = np.array([full_size[0] / self.size[0], full_size[1] / self.size[1]])
        self.every = max(int(round(config.watch_check_s * fps)), 1)
        self.reference_at = max(int(round(config.watch_reference_s * fps)), 1)
        self.config = config
        self.reference: np.ndarray | None = None
        self.window = cv2.createHanningWindow(self.size, cv2.CV_32F)
        self.shift_px = np.zeros(2)
        self.seen: list[tuple[int, float, float, float, float, float]] = []

    def look(self, background: np.ndarray, frame_index: int, frames_seen: int) -> None:
        """Check the background of frame ``frame_index`` (the detector's frames_seen-th)."""
        if frames_seen < self.reference_at or (frames_seen - self.reference_at) % self.every:
            return
        small = cv2.resize(background, self.size, interpolation=cv2.INTER_AREA)
        if self.reference is None:
            self.reference = small
            return
        (dx, dy), response = cv2.phaseCorrelate(self.reference, small, self.window)
        shift = np.array([dx, dy]) * self.scale
        self.seen.append((int(frame_index), float(shift[0]), float(shift[1]), float(response)))
        self._decide()
        self.seen[-1] += (float(self.shift_px[0]), float(self.shift_px[1]))

    def _decide(self) -> None:
        """Compensate when two checks in a row find the same shift of at least
        watch_compensate_px (within half of it), stop when two find none; else keep what
        is applied. A single check can be off (a background still settling after a
        player left, a flash)."""
        c = self.config
        good = [s[:4] for s in self.seen[-2:] if s[3] >= c.watch_min_response]
        if len(good) < 2:
            return
        (_, x0, y0, _), (_, x1, y1, _) = good
        big = [np.hypot(x0, y0) >= c.watch_compensate_px, np.hypot(x1, y1) >= c.watch_compensate_px]
        if all(big) and np.hypot(x1 - x0, y1 - y0) <= 0.5 * c.watch_compensate_px:
            self.shift_px = np.array([x1, y1])
        elif not any(big):
            self.shift_px = np.zeros(2)


# --- the detector ------------------------------------------------------------------------


@dataclass
class _StillBlob:
    """A small blob seen at the same place in consecutive frames (working px)."""

    u: float
    v: float
    box: tuple[int, int, int, int]  # x0, y0, x1, y1
    frames: int


class ShuttleDetector:
    """Stateful shuttle detector for one camera; see the module docstring.

    camera : the calibrated camera (or None: fixed fallback sizes).   fps : frame rate.
    ``detect(frame, frame_index)`` -> Detections in full-resolution raw pixels; ``frame``
    is BGR uint8 (h, w, 3) or already grey (h, w), at full resolution, or (with a camera)
    grey already reduced to the working resolution, ``to_gray(frame, detector.d)``: that
    work can then be done in a decoding thread (``video.StereoReader(transform=...)``).
    ``config.downscale == 0`` picks the factor from the camera (:func:`auto_downscale`).
    """

    STILL_RADIUS_WORK_PX = 1.5  # a blob within this of last frame's "stayed put"
    BG_UPDATE_EVERY = 2  # frames between the background pixels' updates

    def __init__(self, camera: CameraModel | None, fps: float,
                 config: DetectorConfig = DetectorConfig()) -> None:
        if fps <= 0:
            raise ValueError("fps must be positive")
        self.camera = camera
        self.fps = float(fps)
        self.config = config
        if int(config.downscale) == 0:
            self.d = auto_downscale(camera, config, fps)
        else:
            self.d = max(int(config.downscale), 1)
        self.frames_seen = 0
        self.sigma = float("nan")  # tracked global noise sigma, grey levels (working res)
        self.gain = 1.0
        self.level = 1.0  # running mean of the gain (see _track_level)
        self.bg: np.ndarray | None = None
        self.still: list[_StillBlob] = []
        self.watch: CameraWatch | None = None  # made with the background (first frame)
        # seconds spent in each part of detect() (difference and threshold; opening and
        # components; candidates; background update), for the speed benchmark
        self.timings: dict[str, float] = {}

    def _alpha(self, tau_s: float, every: int = 1) -> float:
        """Per-update blending weight for a time constant, updating every ``every`` frames."""
        return float(min(1.0, every / max(tau_s * self.fps, 1.0)))

    def _setup(self, gray: np.ndarray, full_size: tuple[int, int]) -> None:
        c = self.config
        if self.camera is not None and tuple(self.camera.image_size) != full_size:
            raise ValueError(f"frame is {full_size[0]}x{full_size[1]} but the camera is"
                             f" calibrated for {self.camera.image_size}")
        self.full_size = full_size
        self.sizes = expected_size_map(self.camera, full_size, self.fps, c)
        h, w = gray.shape
        self.bg = gray.astype(np.float32)
        self.prev_gray = (gray, gray)  # the last two frames
        self.noise = np.zeros((h, w), np.float32)  # mean squared difference, grey^2
        self.labels = np.zeros((h, w), np.int32)
        self.masks = (np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8))  # fg, grouped
        self.diff_raw = (np.empty((h, w), np.uint8), np.empty((h, w), np.uint8))
        self.update_mask = np.full((h, w), 255, np.uint8)  # 0 on objects
        self.object_boxes = np.zeros((0, 4), np.int64)  # x0, y0, x1, y1: where it is 0
        self.absorb_frames = max(int(round(c.absorb_still_s * self.fps)), 1)
        self.ghost_every = max(int(round(c.ghost_check_s * self.fps)), 1)
        self.slow_every = max(int(round(c.slow_update_s * self.fps)), 1)
        self._setup_opening(w, h)
        self.half_pixel_nodes = self._half_pixel_nodes(w, h)
        gap = c.group_gap_px
        if self.camera is not None:  # no wider than a far shuttle: keep it off a player
            gap = min(gap, float(np.median(self.sizes.min_px[self.sizes.valid])))
        # reduction blurs every object's edge outward by up to a working pixel: a shuttle
        # passing a player would be grouped with him, so one pixel less when reduced
        k = int(round(gap / self.d)) - (1 if self.d > 1 else 0)
        self.group_px = max(k, 1)  # the grouping dilation's square, working px
        step = max(_SUBSAMPLE_STEP, int(np.sqrt(h * w / 12000.0)))  # ~12k samples
        self.grid_start, self.grid_step = step // 2, step  # rows and columns
        self.ratios = np.empty(len(range(step // 2, h, step)) * len(range(step // 2, w, step)),
                               np.float32)
        self.threshold = None
        self.watch = CameraWatch((w, h), full_size, self.fps, c)

    def _half_pixel_nodes(self, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
        """The size map's grid node (column, row) of each half working pixel 0, 0.5, ..,
        w (or h), the nodes ``self.sizes.lookup`` takes there, indexed by twice the pixel:
        tables for the compiled candidate tests, whose box centres fall on half pixels."""
        u = _to_full(np.arange(2 * w + 1) / 2.0, self.d)
        v = _to_full(np.arange(2 * h + 1) / 2.0, self.d)
        return _grid_index(u, self.sizes.u_px), _grid_index(v, self.sizes.v_px)

    def _setup_opening(self, w: int, h: int) -> None:
        """Per-region opening kernels (working px) from the smallest expected size."""
        c = self.config
        k = np.clip(np.round(c.opening_frac_of_size * self.sizes.min_px / self.d),
                    1, c.max_opening_px).astype(np.uint8)
        kmap = cv2.resize(k, (w, h), interpolation=cv2.INTER_NEAREST)
        kernels = []
        for size in np.unique(kmap):
            shape = cv2.MORPH_RECT if size <= 3 else cv2.MORPH_ELLIPSE
            kernels.append(cv2.getStructuringElement(shape, (int(size), int(size))))
        self.opening = SparseOpening(np.searchsorted(np.unique(kmap), kmap).astype(np.uint8),
                                     kernels)

    def _gain(self, gray: np.ndarray) -> float:
        """Median frame/background ratio over background pixels of a sparse grid."""
        # every third sample (~4000): the median's standard error stays ~1e-3 of the gain
        # at a few % ratio spread, and the median is the step's largest cost
        n, m = _grid_gain_ratios(gray, self.bg, self.update_mask, self.grid_start,
                                 self.grid_step, 3, self.ratios)
        if n < 50:
            return 1.0
        lo, hi = self.config.gain_limits
        return float(np.clip(np.float32(_median(self.ratios[:m])), lo, hi))

    def _track_noise(self, diff: np.ndarray) -> None:
        """Robust global sigma: MAD of |diff| over background pixels, averaged over time."""
        c = self.config
        hist = _grid_histogram(diff, self.update_mask, self.grid_start, self.grid_step)
        median, tail = _histogram_quantiles(hist, (0.5, 1.0 - c.max_false_pixel_frac))
        sigma = max(MAD_TO_SIGMA * median, c.min_noise_gray)
        # Compressed video: most differences are 0 but the tail is heavy (blocks, ringing
        # at lines). The noise is then also measured by its tail: the threshold must leave
        # at most ``max_false_pixel_frac`` of background pixels above it.
        sigma = max(sigma, tail / c.threshold_sigma)
        if not np.isfinite(self.sigma):
            self.sigma = sigma
            self.noise[:] = sigma * sigma
        else:
            self.sigma += self._alpha(self.config.noise_time_constant_s) * (sigma - self.sigma)

    def _threshold_map(self) -> np.ndarray:
        """Per-pixel threshold: threshold_sigma x max(global sigma, the pixel's own noise).
        Refreshed every few frames (noise changes slowly)."""
        if self.threshold is None or self.frames_seen % self.slow_every == 0:
            k = self.config.threshold_sigma
            floor = min(int(np.ceil(k * self.sigma)), 255)
            self.threshold = _threshold_from_noise(self.noise, k, floor,
                                                   np.empty(self.noise.shape, np.uint8))
        return self.threshold

    def detect(self, frame: np.ndarray, frame_index: int) -> Detections:
        """Candidates in this frame (full-resolution raw pixels); updates the background."""
        if self._is_reduced(frame):
            gray, full_size = frame, tuple(int(v) for v in self.camera.image_size)
        else:
            full_size = (int(frame.shape[1]), int(frame.shape[0]))
            gray = to_gray(frame, self.d)
        self.frames_seen += 1
        if self.bg is None:
            self._setup(gray, full_size)
            return Detections.empty()
        t0 = time.perf_counter()
        self.gain = self._gain(gray)
        diff, raw = self.diff_raw
        threshold = self.threshold
        if threshold is None:  # the first frame: no noise level yet
            threshold = np.full(gray.shape, 255, np.uint8)
        _difference(gray, self.bg, self.gain, threshold, diff, raw)
        self._track_noise(diff)
        if self._threshold_map() is not threshold:  # refreshed with this frame's noise
            cv2.compare(diff, self.threshold, cv2.CMP_GT, dst=raw)
        t0 = add_time(self.timings, "difference", t0)
        # fragments closer than group_gap_px are one object (a dark-clad player breaks up)
        fg, grouped = self.opening.apply_and_group(raw, self.group_px, self.masks)
        n, labels, stats = connected_components(grouped, self.labels,
                                                self.opening.row_spans)
        t0 = add_time(self.timings, "opening and components", t0)
        blobs, big, searched = self._candidates(n, fg, labels, stats, diff)
        if self.config.search_in_players:
            blobs = self._with_spots(blobs, big, searched, labels, stats, gray, diff, fg)
        t0 = add_time(self.timings, "candidates", t0)
        self._mark_objects(blobs, stats, big + list(searched))
        self._update(gray, diff)
        self.prev_gray = (gray, self.prev_gray[0])
        self._absorb_still(gray, blobs)
        if big and self.frames_seen % self.ghost_every == 0:
            self._absorb_ghosts(gray, fg, labels, stats, big)
        clear_labels(labels, stats, *self.masks)
        self.watch.look(self.bg, frame_index, self.frames_seen)
        add_time(self.timings, "background update", t0)
        blobs.sort(key=lambda b: -b.brightness)
        return _detections(blobs[: self.config.max_candidates], frame_index, self.d,
                           self.watch.shift_px)

    def _is_reduced(self, frame: np.ndarray) -> bool:
        """A grey frame already at the working resolution of the calibrated size."""
        if self.d == 1 or self.camera is None or frame.ndim != 2:
            return False
        w, h = (int(v) for v in self.camera.image_size)
        return frame.shape == (h // self.d, w // self.d)

    def _candidates(self, n: int, fg: np.ndarray, labels: np.ndarray, stats: np.ndarray,
                    diff: np.ndarray) -> tuple[list[_Blob], list[int], dict[int, _Blob]]:
        """Shuttle-like components, the labels too big to be a shuttle (players), and the
        player-sized candidates by label (also searched for a bright spot); the work is
        :func:`_candidates_kernel`'s."""
        c = self.config
        if n <= 1:
            return [], [], {}
        z = self.sizes
        rows, boxes, kept, player, not_shuttle = _candidates_kernel(
            stats, fg, labels, diff, self.threshold, *self.half_pixel_nodes, z.max_px,
            z.blur_px, z.valid, z.typical_px, self.d, self.group_px - 1,
            float(c.max_area_factor), float(c.max_width_factor),
            float(c.search_factor_of_typical), int(c.max_measured),
            float(c.min_contrast_sigma), float(c.threshold_sigma), int(c.min_area_work_px),
            float(self.sigma))
        blobs = _blobs(rows, boxes)
        searched = {label: b for label, b, p in
                    zip(kept.tolist(), blobs, player.tolist(), strict=True) if p}
        return blobs, not_shuttle.tolist(), searched

    def _with_spots(self, blobs: list[_Blob], big: list[int], searched: dict[int, _Blob],
                    labels: np.ndarray, stats: np.ndarray, gray: np.ndarray,
                    diff: np.ndarray, fg: np.ndarray) -> list[_Blob]:
        """The candidates plus the bright spots found inside players; a player-sized
        candidate in which a spot is found is replaced by its spots (the blob was the
        shuttle merged with a player, or the player alone: either way not the shuttle)."""
        spots = self._bright_spots_in(list(searched) + big, labels, stats, gray, diff, fg)
        if not spots:
            return blobs
        owners = {int(labels[int(s.v + 0.5), int(s.u + 0.5)]) for s in spots}
        replaced = {id(b) for label, b in searched.items() if label in owners}
        return [b for b in blobs if id(b) not in replaced] + spots

    def _bright_spots_in(self, players: list[int], labels: np.ndarray, stats: np.ndarray,
                         gray: np.ndarray, diff: np.ndarray, fg: np.ndarray) -> list[_Blob]:
        """Shuttle-sized bright spots inside player-sized blobs (a white shuttle in the
        server's hand, or just off the racket): the white top-hat of the frame (Meyer 1979)
        over the blob, with a disc two pixels wider than the largest expected shuttle (a
        blurred streak fits no disc wider than itself, however long it is), keeps what is
        small and brighter than its surroundings; a spot must stand ``spot_contrast_sigma``
        x the local noise above them, and be brighter than the background model (a white
        shuttle in front of a player is brighter than the floor or wall it hides; the
        anti-aliased rim of a dark racket frame around a shuttle on its strings, and the
        wall seen through the frame, which the disc makes look bright, are not). Its
        brightness is its mean difference from the background. (The disc was twice the
        shuttle's size: it reached more of a player's parts, and a racket frame.)"""
        c = self.config
        if not players:
            return []
        z = self.sizes
        rows, boxes = _spot_search_kernel(
            np.array(players, np.int64), stats, fg, labels, gray, self.prev_gray[0],
            self.prev_gray[1], self.threshold, self.bg, float(self.gain), diff,
            *self.half_pixel_nodes, z.max_px, z.typical_px, self.d, disc_table(),
            int(c.max_players_searched), float(c.spot_moved_sigma / c.threshold_sigma),
            float(c.threshold_sigma), float(c.spot_contrast_sigma), float(c.min_contrast_sigma),
            int(c.min_area_work_px))
        return _blobs(rows, boxes)

    def _mark_objects(self, blobs: list[_Blob], stats: np.ndarray, big: list[int]) -> None:
        """``update_mask``: 0 where there is an object -- the boxes (+2 px) of the
        candidates and of the blobs too big to be a shuttle or player-sized -- and 255
        elsewhere. Isolated noise specks are not objects: their pixels keep being learnt
        (else they would never heal) and count in the noise statistics. Only the last
        frame's boxes are reset (the rest of the mask is already 255)."""
        boxes = np.empty((len(blobs) + len(big), 4), np.int64)
        if blobs:
            boxes[:len(blobs)] = [b.box for b in blobs]
        if big:
            xywh = stats[big, :4]
            boxes[len(blobs):, :2] = xywh[:, :2]
            boxes[len(blobs):, 2:] = xywh[:, :2] + xywh[:, 2:]
        boxes[:, :2] -= 2
        boxes[:, 2:] += 2
        _repaint_boxes(self.update_mask, self.object_boxes, boxes)
        self.object_boxes = boxes

    def _update(self, gray: np.ndarray, diff: np.ndarray) -> None:
        """Selective running average: background pixels at ``bg_time_constant_s``; pixels
        of objects only at ``fg_time_constant_s`` (a still player stays out); the per-pixel
        noise (mean squared difference: rare large spikes of compression weigh in) of
        background pixels at ``noise_time_constant_s``.

        The background learns the frame divided by its gain: it holds the scene at one
        lighting level, and the gain carries the flicker and the drift. (Learning the raw
        frame, a region an object kept from learning stayed at the level of the frame it
        was last learnt in; under a 20 % flicker the whole region then differed from every
        later frame, became one big foreground blob, and so was never learnt again.)"""
        c = self.config
        self._track_level()
        fast = self.frames_seen % self.BG_UPDATE_EVERY == 0
        slow = self.frames_seen % self.slow_every == 0
        if not (fast or slow):
            return
        # background pixels every other frame at twice the weight (the same time constant,
        # a small fraction of bg_time_constant_s apart, for half the work); objects' pixels
        # and the noise every slow_update_s
        _blend_background(gray, diff, self.update_mask, self.bg, self.noise, 1.0 / self.gain,
                          self._alpha(c.bg_time_constant_s, self.BG_UPDATE_EVERY) if fast else 0.0,
                          self._alpha(c.fg_time_constant_s, self.slow_every) if slow else 0.0,
                          self._alpha(c.noise_time_constant_s, self.slow_every) if slow else 0.0)

    def _track_level(self) -> None:
        """Keep the background near the scene's mean lighting: when the gain's running
        mean (over ``bg_time_constant_s``) drifts more than ``gain_rescale_frac`` from 1,
        the whole background is rescaled by it (every pixel alike, objects' too), so the
        gain stays near 1 and inside ``gain_limits`` however far the lights drift."""
        c = self.config
        self.level += self._alpha(c.bg_time_constant_s) * (self.gain - self.level)
        if abs(self.level - 1.0) > c.gain_rescale_frac:
            cv2.multiply(self.bg, self.level, dst=self.bg)
            self.gain /= self.level
            self.level = 1.0

    def _absorb_still(self, gray: np.ndarray, blobs: list[_Blob]) -> None:
        """Blend small blobs that stayed put ``absorb_still_s`` (a shuttle lying on the
        floor) into the background. Only shuttle-sized blobs are followed, so a player
        standing still is never absorbed this way."""
        r2 = self.STILL_RADIUS_WORK_PX**2
        previous = self.still
        self.still = []
        hgt, wid = gray.shape
        if not blobs:
            return
        for b in blobs:
            # the nearest of the last frame's (the first of equals), compared with where it
            # was first seen, so a slow flight does not count (a few blobs: plain loops
            # cost less than arrays)
            anchor, nearest = None, np.inf
            for s in previous:
                d2 = (b.u - s.u) ** 2 + (b.v - s.v) ** 2
                if d2 < nearest:
                    anchor, nearest = s, d2
            if nearest > r2:
                anchor = None
            if anchor is None:
                self.still.append(_StillBlob(b.u, b.v, b.box, 1))
            elif anchor.frames + 1 >= self.absorb_frames:
                x0, y0, x1, y1 = b.box
                x0, y0, x1, y1 = max(x0 - 2, 0), max(y0 - 2, 0), min(x1 + 2, wid), min(y1 + 2, hgt)
                self.bg[y0:y1, x0:x1] = gray[y0:y1, x0:x1] / self.gain
            else:
                self.still.append(_StillBlob(anchor.u, anchor.v, b.box, anchor.frames + 1))

    def _absorb_ghosts(self, gray: np.ndarray, fg: np.ndarray, labels: np.ndarray,
                       stats: np.ndarray, big: list[int]) -> None:
        """Blend in big blobs that are ghosts: where something that was in the background
        (a player in the first frame, or one who stood still a long time) has gone. The
        rim of a real object has edges in the frame; the rim of a ghost has them only in
        the background (the cue of Cucchiara et al. 2003)."""
        hgt, wid = gray.shape
        for label in big:
            x, y, w, h = (int(s) for s in stats[label, :4])
            x0, y0 = max(x - 2, 0), max(y - 2, 0)
            x1, y1 = min(x + w + 2, wid), min(y + h + 2, hgt)
            # the blob's own foreground pixels (the grouped label reaches past its edge)
            own = ((labels[y0:y1, x0:x1] == label) & (fg[y0:y1, x0:x1] > 0)).astype(np.uint8)
            rim = cv2.morphologyEx(own, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
            if rim.sum() < 8:
                continue
            frame_edges = _gradient(gray[y0:y1, x0:x1].astype(np.float32))[rim].mean()
            bg_edges = _gradient(self.bg[y0:y1, x0:x1] * self.gain)[rim].mean()
            if frame_edges < self.config.ghost_edge_ratio * bg_edges:
                region = cv2.dilate(own, np.ones((5, 5), np.uint8)) > 0
                self.bg[y0:y1, x0:x1][region] = gray[y0:y1, x0:x1][region] / self.gain


# --- the MOG2 baseline -------------------------------------------------------------------


class Mog2Detector:
    """OpenCV's MOG2 background subtractor (Zivkovic 2004) followed by a 3x3 opening and
    the same connected components and measurements as ShuttleDetector (fixed size limits:
    no calibration). Same ``detect`` interface."""

    def __init__(self, fps: float, downscale: int = 1, history_s: float = 4.0,
                 var_threshold: float = 16.0, min_area_px: float = 4.0,
                 max_area_px: float = 2000.0, max_candidates: int = 20) -> None:
        self.d = max(int(downscale), 1)
        self.mog = cv2.createBackgroundSubtractorMOG2(
            history=max(int(history_s * fps), 10), varThreshold=var_threshold,
            detectShadows=False)
        self.min_area = min_area_px / self.d**2
        self.max_area = max_area_px / self.d**2
        self.max_candidates = max_candidates
        self.kernel = np.ones((3, 3), np.uint8) if self.d == 1 else None

    def detect(self, frame_bgr: np.ndarray, frame_index: int) -> Detections:
        gray = to_gray(frame_bgr, self.d)
        mask = self.mog.apply(gray)
        if self.kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.kernel)
        n, labels, stats = connected_components(mask)
        area = stats[1:, cv2.CC_STAT_AREA]
        keep = np.flatnonzero((area >= self.min_area) & (area <= self.max_area)) + 1
        blobs = measure_components(mask, labels, stats, keep, mask, 0.0)
        for i, b in enumerate(blobs):  # brightness: the grey level, MOG2 gives no difference
            blobs[i] = replace(b, brightness=float(gray[int(round(b.v)), int(round(b.u))]))
        blobs.sort(key=lambda b: -b.brightness)
        return _detections(blobs[: self.max_candidates], frame_index, self.d)


def mog2_detector(fps: float, downscale: int = 1, **kwargs) -> Mog2Detector:
    """The MOG2 baseline detector (see Mog2Detector) for benchmarks."""
    return Mog2Detector(fps, downscale=downscale, **kwargs)
