"""Grey-level morphology by OpenCV's elliptic structuring element, compiled, for small crops.

The detector's bright-spot search takes the white top-hat (Meyer 1979) of a few crops a
frame, each a few thousand pixels, with discs 9 to 15 pixels wide. ``cv2.morphologyEx``
visits every pixel of the element for every pixel of the crop and builds its filter
engine on every call; here the ellipse is taken as what it is, a stack of horizontal
segments centred on the anchor (Serra 1982, ch. 2: an erosion by a union of translates is
the minimum of the erosions by each), so an erosion is a few running minima along rows
and one minimum down the rows. The results are OpenCV's to the bit, border handling
included: pixels outside the crop are ignored (OpenCV's default border value for
morphology), and the crop is taken alone, never the image around it.
"""

from __future__ import annotations

import functools

import cv2
import numba
import numpy as np

MAX_DISC_PX = 21  # the widest disc the tables hold


@functools.cache
def ellipse_half_widths(k: int) -> np.ndarray:
    """(k,) int64: the half-width of each row of ``cv2.getStructuringElement(MORPH_ELLIPSE,
    (k, k))`` (k odd): row j is set from column c - w[j] to c + w[j], c = k // 2."""
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    c = k // 2
    widths = []
    for row in element:
        cols = np.flatnonzero(row)
        half = c - int(cols[0])
        if int(cols[-1]) != c + half or len(cols) != 2 * half + 1:
            raise ValueError(f"the {k}x{k} ellipse has a row that is not one centred run")
        widths.append(half)
    return np.array(widths, np.int64)


@functools.cache
def disc_table() -> np.ndarray:
    """(MAX_DISC_PX + 1, MAX_DISC_PX) int64: row k holds :func:`ellipse_half_widths` (k) for
    odd k >= 3 (then -1), for compiled callers that pick the disc per crop."""
    table = np.full((MAX_DISC_PX + 1, MAX_DISC_PX), -1, np.int64)
    for k in range(3, MAX_DISC_PX + 1, 2):
        table[k, :k] = ellipse_half_widths(k)
    return table


@numba.njit(inline="always")
def _lower(a, b):
    return a if a < b else b


@numba.njit(inline="always")
def _upper(a, b):
    return a if a > b else b


@numba.njit(cache=True)
def _row_runs(src, half, pad, erode, runs, r):
    """runs[j, y + r, x] = min (erode) or max of src[y, x - j .. x + j], pixels outside the
    row counting as ``pad``; the r rows above and below the image are left as they are."""
    h, w = src.shape
    row = np.full(w + 2 * half, pad, np.uint8)
    for y in range(h):
        row[half:half + w] = src[y]
        runs[0, y + r] = src[y]
        for j in range(1, half + 1):
            prev, cur = runs[j - 1, y + r], runs[j, y + r]
            left, right = row[half - j:half - j + w], row[half + j:half + j + w]
            if erode:
                for x in range(w):
                    cur[x] = _lower(prev[x], _lower(left[x], right[x]))
            else:
                for x in range(w):
                    cur[x] = _upper(prev[x], _upper(left[x], right[x]))


@numba.njit(cache=True)
def _morph(src, widths, erode, out):
    """Erosion (``erode``) or dilation of src (h, w) uint8 by the element whose rows have
    half-widths ``widths`` (2r + 1,), into out (h, w); outside pixels are ignored."""
    h, w = src.shape
    r = widths.shape[0] // 2
    half = widths.max()
    pad = np.uint8(255) if erode else np.uint8(0)
    runs = np.full((half + 1, h + 2 * r, w), pad, np.uint8)
    _row_runs(src, half, pad, erode, runs, r)
    for y in range(h):
        o = out[y]
        o[:] = pad
        for dy in range(2 * r + 1):
            a = runs[widths[dy], y + dy]
            if erode:
                for x in range(w):
                    o[x] = _lower(o[x], a[x])
            else:
                for x in range(w):
                    o[x] = _upper(o[x], a[x])


@numba.njit(cache=True)
def white_top_hat(src, widths):
    """src - opening(src): ``cv2.morphologyEx(src, MORPH_TOPHAT, element)`` for the element
    of row half-widths ``widths`` (:func:`ellipse_half_widths`).

    src : (h, w) uint8 (any strides).  Returns (h, w) uint8."""
    h, w = src.shape
    eroded = np.empty((h, w), np.uint8)
    _morph(src, widths, True, eroded)
    out = np.empty((h, w), np.uint8)
    _morph(eroded, widths, False, out)
    for y in range(h):
        for x in range(w):
            out[y, x] = src[y, x] - out[y, x]  # the opening never exceeds src
    return out
