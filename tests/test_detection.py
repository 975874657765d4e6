"""Shuttle detector on synthetic frames (textured floor, noise, flicker, motion blur,
players, a shuttle that comes to rest), the size map from a camera, the MOG2 baseline, and
a short stretch of a real NYCU rally."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from hawkeye.camera import CameraModel, look_at
from hawkeye.detection import (
    DetectorConfig,
    ShuttleDetector,
    SparseOpening,
    _blend_background,
    _median,
    _threshold_from_noise,
    _uint8_quantiles,
    auto_downscale,
    connected_components,
    expected_size_map,
    measure_components,
    mog2_detector,
    opening,
    to_gray,
)

FPS = 120.0
W, H = 320, 180
NOISE_SIGMA = 3.0  # grey levels of sensor noise put into every frame
SHUTTLE_SIGMA_PX = 1.1  # Gaussian blob: about 3-4 px across, as a far shuttle
SHUTTLE_AMP = 110.0
# fixed sizes for a 320x180 frame with no camera
CONFIG = DetectorConfig(fallback_shuttle_px=(3.0, 20.0), fallback_blur_px=20.0)
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "nycu-cv2024-badminton-2cam"


class Scene:
    """A textured floor seen by a noisy, flickering camera; objects drawn per frame."""

    def __init__(self, rng: np.random.Generator, flicker: float = 0.06) -> None:
        self.rng = rng
        tex = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 2.0)
        self.floor = np.clip(90 + tex / tex.std() * 18.0, 0, 255).astype(np.float32)
        self.flicker = flicker
        self.ys, self.xs = np.mgrid[0:H, 0:W].astype(np.float32)

    def blob(self, img: np.ndarray, centre, blur_px=(0.0, 0.0), samples: int = 9,
             amp: float = SHUTTLE_AMP) -> None:
        """A Gaussian blob smeared along ``blur_px`` (the exposure), centred on ``centre``."""
        r = int(5 * SHUTTLE_SIGMA_PX + abs(blur_px[0]) + abs(blur_px[1])) + 2
        x0, x1 = max(int(centre[0]) - r, 0), min(int(centre[0]) + r + 1, W)
        y0, y1 = max(int(centre[1]) - r, 0), min(int(centre[1]) + r + 1, H)
        if x1 <= x0 or y1 <= y0:
            return
        xs, ys = self.xs[y0:y1, x0:x1], self.ys[y0:y1, x0:x1]
        acc = np.zeros_like(xs)
        for s in np.linspace(-0.5, 0.5, samples):
            px, py = centre[0] + s * blur_px[0], centre[1] + s * blur_px[1]
            acc += np.exp(-((xs - px) ** 2 + (ys - py) ** 2) / (2 * SHUTTLE_SIGMA_PX**2))
        img[y0:y1, x0:x1] += amp * acc / samples

    def player(self, img: np.ndarray, centre, value: float = 40.0) -> None:
        m = np.zeros((H, W), np.uint8)
        cv2.ellipse(m, (int(centre[0]), int(centre[1])), (12, 30), 0, 0, 360, 255, -1)
        m = cv2.GaussianBlur(m.astype(np.float32) / 255, (0, 0), 1.0)
        img[:] = img * (1 - m) + value * m

    def render(self, i: int, shuttle=None, player=None, still=None,
               amp: float = SHUTTLE_AMP) -> np.ndarray:
        img = self.floor.copy()
        if player is not None:
            self.player(img, player)
        if shuttle is not None:
            self.blob(img, *shuttle, amp=amp)
        if still is not None:
            self.blob(img, still)
        gain = 1.0 + self.flicker * np.sin(2 * np.pi * 0.37 * i)  # aliased mains flicker
        img = img * gain + self.rng.normal(0, NOISE_SIGMA, img.shape)
        gray = np.clip(np.round(img), 0, 255).astype(np.uint8)
        return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)


def flight(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Shuttle centre (px) at frame i and its blur vector over the exposure."""
    t = i - 40
    p = np.array([20 + 1.1 * t, 150 - 0.5 * t + 0.002 * t * t])
    v = np.array([1.1, -0.5 + 0.004 * t]) * 4.0  # a streak of ~4.8 px
    return p, v


def nearest(det, uv) -> tuple[float, int]:
    if len(det) == 0:
        return np.inf, -1
    d = np.hypot(*(det.uv_px - np.asarray(uv)).T)
    return float(d.min()), int(d.argmin())


def run_flight(seed: int):
    rng = np.random.default_rng(seed)
    scene = Scene(rng)
    det = ShuttleDetector(None, FPS, CONFIG)
    errors, hits, frames, false = [], 0, 0, 0
    for i in range(300):
        player = (60 + 100 * np.sin(i / 50), 90)
        shuttle = flight(i) if 40 <= i < 290 else None
        out = det.detect(scene.render(i, shuttle, player), i)
        if shuttle is None or i < 50:
            continue
        far_from_player = abs(shuttle[0][0] - player[0]) > 30
        dist, k = nearest(out, shuttle[0])
        frames += far_from_player
        if dist < 2.0:
            hits += far_from_player
            errors.append(out.uv_px[k] - shuttle[0])
        false += int(np.sum(np.hypot(*(out.uv_px - shuttle[0]).T) >= 2.0))
    return hits / frames, np.array(errors), false / 240


@pytest.mark.parametrize("seed", [1, 2])
def test_recall_and_subpixel_centroid(seed):
    recall, errors, false_per_frame = run_flight(seed)
    assert recall > 0.99
    # the centroid's noise from NOISE_SIGMA over a ~110-level blob is ~0.05 px; allow for
    # the thresholded rim and 8-bit rounding of the background: 0.3 px RMS per axis
    rms = np.sqrt((errors**2).mean(axis=0))
    assert np.all(rms < 0.3), rms
    # no bias: an opening that moved the mask a pixel (OpenCV's, even kernel) gave 0.15 px
    assert np.all(np.abs(errors.mean(axis=0)) < 0.1)
    # bright spots found at the dark player's blurred, moving edge (0.5-0.8 a frame over
    # seeds 1-4); the tracker's gating drops them
    assert false_per_frame < 1.0


def test_blur_direction_and_elongation():
    rng = np.random.default_rng(3)
    scene = Scene(rng, flicker=0.0)
    det = ShuttleDetector(None, FPS, CONFIG)
    blur = np.array([10.0, 5.0])  # an 11 px streak: its peak is ~1/4 of a still blob's
    found = []
    for i in range(40):
        centre = np.array([40 + 6.0 * i, 30.0 + 3.0 * i])
        out = det.detect(scene.render(i, (centre, blur), amp=3 * SHUTTLE_AMP), i)
        dist, k = nearest(out, centre)
        if i > 5 and dist < 2:
            found.append((out.elongation[k], out.angle_rad[k]))
    found = np.array(found)
    assert len(found) > 25
    assert np.median(found[:, 0]) > 2.0
    angle = np.arctan2(blur[1], blur[0])
    diff = np.angle(np.exp(2j * (found[:, 1] - angle))) / 2  # axis: modulo pi
    assert np.median(np.abs(diff)) < np.deg2rad(5)


def test_player_is_rejected():
    rng = np.random.default_rng(4)
    scene = Scene(rng)
    det = ShuttleDetector(None, FPS, CONFIG)
    on_player = 0
    for i in range(200):
        centre = (100 + 80 * np.sin(i / 30), 90)
        out = det.detect(scene.render(i, player=centre), i)
        if i > 10 and len(out):
            inside = (((out.uv_px[:, 0] - centre[0]) / 10) ** 2
                      + ((out.uv_px[:, 1] - centre[1]) / 26) ** 2) < 1
            on_player += int(inside.any())
    assert on_player <= 5  # the player's body is never a candidate (edge fragments aside)


def test_still_shuttle_is_absorbed_after_the_configured_time():
    rng = np.random.default_rng(5)
    scene = Scene(rng)
    config = DetectorConfig(fallback_shuttle_px=(3.0, 20.0), fallback_blur_px=20.0,
                            absorb_still_s=0.5)
    det = ShuttleDetector(None, FPS, config)
    spot = (200.3, 60.7)
    seen = {}
    for i in range(200):
        out = det.detect(scene.render(i, still=spot if i >= 40 else None), i)
        seen[i] = nearest(out, spot)[0] < 1.5
    absorb = 40 + int(0.5 * FPS)
    assert all(seen[i] for i in range(42, absorb - 2))
    assert not any(seen[i] for i in range(absorb + 2, 200))


def test_still_player_does_not_burn_in():
    rng = np.random.default_rng(6)
    scene = Scene(rng)
    det = ShuttleDetector(None, FPS, CONFIG)
    spot = (160, 90)
    for i in range(60 + int(2.0 * FPS)):
        x = 40 + 2 * i if i < 60 else spot[0]  # walks in, then stands still for 2 s
        det.detect(scene.render(i, player=(x, spot[1])), i)
    core = (slice(80, 100), slice(155, 165))
    burnt = np.abs(det.bg[core] - scene.floor[core]).mean()
    assert burnt < 10.0  # the player is 50 grey levels off the floor; < 20 % blended in
    # and a shuttle flying past the still player is still found
    hits = 0
    for i in range(60 + int(2.0 * FPS), 60 + int(2.0 * FPS) + 30):
        p = np.array([60.0 + 3.0 * (i % 30), 40.0])
        out = det.detect(scene.render(i, shuttle=(p, (3.0, 0.0)), player=spot), i)
        hits += nearest(out, p)[0] < 2.0
    assert hits >= 26


def test_flicker_and_lighting_drift_give_no_false_detections():
    rng = np.random.default_rng(7)
    scene = Scene(rng, flicker=0.12)
    det = ShuttleDetector(None, FPS, CONFIG)
    total = 0
    for i in range(240):
        frame = scene.render(i).astype(np.float32)
        frame *= 1.0 + 0.25 * i / 240  # the hall lights come up by 25 % over 2 s
        out = det.detect(np.clip(frame, 0, 255).astype(np.uint8), i)
        total += len(out) if i > 5 else 0
    assert total / 240 < 0.05


def test_under_strong_flicker_a_place_a_player_left_is_background_again():
    """A player stands (swaying) at one place for 1.5 s under a 20 % flicker, then walks
    off. The background learns the frame divided by its gain, so the place he left matches
    the floor at every flicker phase and a shuttle crossing it is found. (Learning the raw
    frame, the place kept the lighting of the frames before he came, differed from every
    later frame by up to 20 %, became one foreground blob with him, and took him into the
    background: 45 grey levels off the floor, 103 of 120 shuttle frames found.)"""
    rng = np.random.default_rng(9)
    scene = Scene(rng, flicker=0.2)
    det = ShuttleDetector(None, FPS, CONFIG)
    stood = (100, 90)
    place = (slice(62, 118), slice(90, 111))
    hits = 0
    for i in range(1, 400):  # (frame 1: a bright phase)
        x = 300 if i < 5 else stood[0] + 4 * np.sin(i / 6) if i < 180 else \
            min(stood[0] + 6 * (i - 180), 280)
        p = np.array([70.0 + 2.0 * (i % 30), 80.0])  # through the place, from frame 280
        shuttle = (p, (2.0, 0.0)) if i >= 280 else None
        out = det.detect(scene.render(i, shuttle=shuttle, player=(x, stood[1])), i)
        hits += shuttle is not None and nearest(out, p)[0] < 2.0
    flicker = 1.0 + scene.flicker * np.sin(2 * np.pi * 0.37 * 399)
    off = np.abs(det.bg[place] * det.gain - scene.floor[place] * flicker).mean()
    assert off < 3 * NOISE_SIGMA
    assert hits >= 114


def test_threshold_follows_the_noise():
    for sigma in (1.5, 6.0):
        rng = np.random.default_rng(8)
        det = ShuttleDetector(None, FPS, CONFIG)
        base = np.full((H // 2, W // 2), 100.0)
        for i in range(480):  # background and noise estimate settle over a few time constants
            det.detect(np.round(np.clip(base + rng.normal(0, sigma, base.shape), 0, 255))
                       .astype(np.uint8), i)
        assert det.sigma == pytest.approx(sigma, rel=0.2)


def test_expected_size_map_from_a_camera():
    w, h = 1280, 720
    centre = np.array([0.0, -11.0, 5.0])
    cam = CameraModel((w, h), 1100.0, (w - 1) / 2, (h - 1) / 2,
                      look_at(centre, [0.0, 0.0, 0.0]), -look_at(centre, [0, 0, 0]) @ centre)
    sizes = expected_size_map(cam, (w, h), FPS, DetectorConfig())
    ok = sizes.valid
    assert ok.mean() > 0.5
    assert np.all(sizes.max_px[ok] > sizes.min_px[ok])
    # the far end of the court is ~20 m away: a 6 cm shuttle is ~3 px there
    far = sizes.lookup(cam.project([[0.0, 6.7, 0.0]]))[0][0]
    assert 2.0 < far < 5.0
    det = ShuttleDetector(cam, FPS)
    det.detect(np.zeros((h, w, 3), np.uint8), 0)
    kernels = set(det.opening.sizes.tolist())
    assert min(kernels) <= 2  # a far shuttle survives the opening
    # the tables of half working pixels give lookup's grid nodes (the candidate kernels
    # read the sizes at box centres through them)
    rng = np.random.default_rng(5)
    twice = np.column_stack([rng.integers(0, 2 * (w // det.d) + 1, 500),
                             rng.integers(0, 2 * (h // det.d) + 1, 500)])
    iu_table, iv_table = det.half_pixel_nodes
    full = (twice / 2.0 + 0.5) * det.d - 0.5
    expected = sizes.lookup(full)
    got = [a[iv_table[twice[:, 1]], iu_table[twice[:, 0]]]
           for a in (sizes.min_px, sizes.max_px, sizes.blur_px, sizes.valid, sizes.typical_px)]
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_array_equal(g, e)


def test_connected_components_match_opencv():
    rng = np.random.default_rng(9)
    for _ in range(10):
        h, w = rng.integers(40, 200, 2)
        mask = ((rng.random((h, w)) < rng.uniform(0.002, 0.2)) * 255).astype(np.uint8)
        mask = cv2.dilate(mask, np.ones((2, 2), np.uint8))
        n, labels, stats = connected_components(mask)
        n_cv, labels_cv, stats_cv, _ = cv2.connectedComponentsWithStats(
            mask, connectivity=8, ltype=cv2.CV_32S)
        assert n == n_cv
        assert sorted(map(tuple, stats[1:].tolist())) == sorted(map(tuple, stats_cv[1:].tolist()))
        assert np.array_equal(labels > 0, labels_cv > 0)


def test_run_labelling_equals_pixel_labelling():
    """Labels from row spans' runs: the same numbering, labels and stats as the labelling
    of the listed pixels, also with spans wider than the pixels; the spans are emptied."""
    rng = np.random.default_rng(19)
    for _ in range(30):
        h, w = (int(v) for v in rng.integers(20, 160, 2))
        mask = ((rng.random((h, w)) < rng.uniform(0.002, 0.5)) * 255).astype(np.uint8)
        mask = cv2.dilate(mask, np.ones((2, 2), np.uint8)) if rng.random() < 0.5 else mask
        ys, xs = np.nonzero(mask)
        lo, hi = np.full(h, w, np.int32), np.full(h, -1, np.int32)
        np.minimum.at(lo, ys, np.maximum(xs - rng.integers(0, 4, len(xs)), 0).astype(np.int32))
        np.maximum.at(hi, ys, np.minimum(xs + rng.integers(0, 4, len(xs)), w - 1).astype(np.int32))
        n, labels, stats = connected_components(mask)
        n_runs, labels_runs, stats_runs = connected_components(mask, row_spans=(lo, hi))
        assert n_runs == n
        np.testing.assert_array_equal(labels_runs, labels)
        np.testing.assert_array_equal(stats_runs, stats)
        assert (lo == w).all() and (hi == -1).all()


def _opening_by_translates(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The definition: every translate of the kernel that fits in the mask (pixels outside
    the image count as set), brute force."""
    out = np.zeros_like(mask)
    ky, kx = np.nonzero(kernel)
    h, w = mask.shape
    for y in range(-kernel.shape[0], h):
        for x in range(-kernel.shape[1], w):
            ys, xs = ky + y, kx + x
            inside = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
            if np.all(mask[ys[inside], xs[inside]] > 0):
                out[ys[inside], xs[inside]] = 255
    return out


def test_opening_is_the_union_of_fitting_translates_and_does_not_move_a_blob():
    square = np.zeros((12, 12), np.uint8)
    square[3:7, 3:7] = 255
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2, 2))
    assert np.array_equal(opening(square, kernel), square)  # OpenCV's moves it a pixel
    rng = np.random.default_rng(3)
    for size in (2, 3, 4, 5, 6, 7):
        for shape in (cv2.MORPH_RECT, cv2.MORPH_ELLIPSE):
            kernel = cv2.getStructuringElement(shape, (size, size))
            mask = ((rng.random((30, 40)) < 0.6) * 255).astype(np.uint8)
            mask = cv2.dilate(mask, np.ones((2, 2), np.uint8))
            # away from the border, where translates anchored outside the image differ
            inner = np.s_[size:-size, size:-size]
            assert np.array_equal(opening(mask, kernel)[inner],
                                  _opening_by_translates(mask, kernel)[inner])


def test_sparse_opening_equals_each_regions_whole_image_opening():
    rng = np.random.default_rng(4)
    h, w = 90, 160
    region = np.zeros((h, w), np.uint8)
    region[:, 50:], region[40:, 100:], region[70:, :30] = 1, 2, 3
    sizes = (1, 2, 4, 7)
    kernels = [cv2.getStructuringElement(cv2.MORPH_RECT if s <= 3 else cv2.MORPH_ELLIPSE,
                                         (s, s)) for s in sizes]
    sparse = SparseOpening(region, kernels)
    for _ in range(10):
        mask = ((rng.random((h, w)) < rng.uniform(0.05, 0.7)) * 255).astype(np.uint8)
        mask = cv2.dilate(mask, np.ones((2, 2), np.uint8))
        expected = np.zeros_like(mask)
        for i, (size, kernel) in enumerate(zip(sizes, kernels, strict=True)):
            opened = mask if size == 1 else opening(mask, kernel)
            expected[region == i] = opened[region == i]
        assert np.array_equal(sparse.apply(mask), expected)
        for group in (2, 3, 6):
            opened, grouped = sparse.apply_and_group(mask, group)
            assert np.array_equal(opened, expected)
            assert np.array_equal(grouped, cv2.dilate(expected, np.ones((group, group), np.uint8)))
            lo, hi = sparse.row_spans  # every set pixel of a row lies in its span
            ys, xs = np.nonzero(grouped)
            assert (xs >= lo[ys]).all() and (xs <= hi[ys]).all()
            assert connected_components(grouped, row_spans=sparse.row_spans)[0] == \
                connected_components(grouped)[0]


def test_noise_quantiles_from_the_histogram_equal_numpys():
    rng = np.random.default_rng(12)
    for n in (50, 51, 1000, 12000):
        for _ in range(20):
            values = rng.integers(0, rng.integers(1, 256), n).astype(np.uint8)
            values[rng.random(n) < rng.uniform(0, 0.95)] = 0  # compressed: mostly zeros
            qs = (0.0, 0.3, 0.5, 0.998, 1.0)
            assert _uint8_quantiles(values, qs) == [float(np.quantile(values, q)) for q in qs]


def test_background_blend_equals_opencvs_masked_running_averages():
    """The one-pass blend is the three masked ``cv2.accumulateWeighted`` of
    the frame / gain (background and object pixels at their weights) and of diff^2
    (background pixels); a weight of 0 leaves the pixels as they are."""
    rng = np.random.default_rng(3)
    gray = rng.integers(0, 256, (H, W), dtype=np.uint8)
    diff = rng.integers(0, 256, (H, W), dtype=np.uint8)
    mask = np.full((H, W), 255, np.uint8)
    mask[40:90, 100:160] = 0
    bg0 = rng.uniform(0, 255, (H, W)).astype(np.float32)
    noise0 = rng.uniform(0, 50, (H, W)).astype(np.float32)
    for gain, a_bg, a_obj, a_noise in ((1.07, 0.033, 0.0006, 0.017), (1.0, 0.033, 0.0, 0.0)):
        bg, noise = bg0.copy(), noise0.copy()
        _blend_background(gray, diff, mask, bg, noise, 1.0 / gain, a_bg, a_obj, a_noise)
        level = cv2.multiply(gray, 1.0 / gain, dtype=cv2.CV_32F)
        bg_cv, noise_cv = bg0.copy(), noise0.copy()
        cv2.accumulateWeighted(level, bg_cv, a_bg, mask=mask)
        if a_obj:
            cv2.accumulateWeighted(level, bg_cv, a_obj, mask=cv2.bitwise_not(mask))
            cv2.accumulateWeighted(cv2.multiply(diff, diff, dtype=cv2.CV_32F), noise_cv,
                                   a_noise, mask=mask)
        # bit for bit where the CPU has fused multiply-add (as OpenCV uses it)
        np.testing.assert_array_max_ulp(bg, bg_cv, maxulp=1)
        np.testing.assert_array_max_ulp(noise, noise_cv, maxulp=1)


def test_threshold_from_noise_equals_opencvs():
    rng = np.random.default_rng(4)
    noise = np.concatenate([rng.uniform(0, 40, (H // 2, W)),
                            rng.uniform(0, 5000, (H - H // 2, W))]).astype(np.float32)
    out = _threshold_from_noise(noise, 4.0, 7, np.empty((H, W), np.uint8))
    expected = cv2.max(cv2.convertScaleAbs(cv2.sqrt(noise), alpha=4.0), 7)
    assert np.array_equal(out, expected)  # saturated at 255 in the noisy half too


def test_mog2_baseline_finds_the_shuttle():
    rng = np.random.default_rng(10)
    scene = Scene(rng, flicker=0.0)
    det = mog2_detector(FPS, min_area_px=3, max_area_px=400)
    hits = 0
    for i in range(120):
        shuttle = flight(i + 40)
        out = det.detect(scene.render(i, shuttle), i)
        hits += i > 30 and nearest(out, shuttle[0])[0] < 3.0
    assert hits > 60


def _nycu_labels(rally: str, camera: int) -> pd.DataFrame:
    # PROVENANCE.md: the 11-46-46 rally has its two CSV files swapped
    csv = 3 - camera if rally == "2024-12-19_11-46-46" else camera
    return pd.read_csv(DATA / rally / f"CameraReader_{csv}.csv")


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason="shared NYCU data not present")
def test_real_rally_recall_floor():
    """200 frames of a real rally (2048x1536, detected at half resolution, no calibration):
    share of labelled-visible frames with a candidate within 8 px of the label."""
    rally, camera = "2024-12-19_11-48-00", 1  # the shuttle is in play from frame 0
    labels = _nycu_labels(rally, camera).set_index("Frame")
    det = ShuttleDetector(None, 119.0, DetectorConfig(downscale=2))
    visible = hits = 0
    cap = cv2.VideoCapture(str(DATA / rally / f"CameraReader_{camera}.mp4"))
    for i in range(200):
        ok, frame = cap.read()
        if not ok:
            break
        out = det.detect(frame, i)
        row = labels.loc[i]
        if i >= 40 and row.Visibility == 1:  # after 1/3 s of background learning
            visible += 1
            hits += nearest(out, (row.X, row.Y))[0] <= 8.0
    cap.release()
    assert visible > 100
    assert hits / visible > RECALL_FLOOR


RECALL_FLOOR = 0.45  # measured 0.59 (11-48-00 camera 1, frames 40-199); see the report


@pytest.mark.slow
def test_simulated_clip_recall_against_projected_truth(tmp_path):
    """A short simulated rally (hawkeye.simulate): the detector, given the true camera,
    finds the projected cork centre in most in-image frames. The blob centroid lies ~3 cm
    behind the cork along the flight (about 1 px here), so the match radius is 4 px."""
    from hawkeye.simulate import SimConfig, simulate_workspace
    from hawkeye.video import open_video
    from hawkeye.workspace import read_json

    sim = simulate_workspace(tmp_path, SimConfig(rallies=1, seed=3, image_size=(480, 270),
                                                 shots_per_rally=(1, 2)))
    truth = sim.match_dir / "truth"
    cam = CameraModel.from_dict(read_json(truth / "cameras.json")["cameras"]["left"])
    traj = pd.read_csv(truth / "trajectory.csv").set_index("frame")
    uv = cam.project(traj[["x", "y", "z"]].to_numpy())
    inside = cam.in_image(uv, margin_px=2.0)
    truth_uv = {int(f): p for f, p, ok in zip(traj.index, uv, inside, strict=True) if ok}
    det = ShuttleDetector(cam, SIM_FPS)
    visible = hits = false = frames = 0
    for i, frame in open_video(sim.match_dir / "left.mp4"):
        out = det.detect(frame, i)
        if i < 30:
            continue
        frames += 1
        d = np.hypot(*(out.uv_px - truth_uv.get(i, (np.inf, np.inf))).T)
        false += int(np.sum(d > 4.0))
        if i in truth_uv:
            visible += 1
            hits += bool(len(d) and d.min() <= 4.0)
    assert visible > 100
    assert hits / visible > SIM_RECALL_FLOOR
    assert false / frames < 5.0


SIM_FPS = 120.0
SIM_RECALL_FLOOR = 0.6  # measured 0.84 at 640x360 (seed 1) with the true camera


def _camera(w: int, h: int, f_px: float) -> CameraModel:
    centre = np.array([0.0, -11.0, 5.0])
    R = look_at(centre, [0.0, 0.0, 0.0])
    return CameraModel((w, h), f_px, (w - 1) / 2, (h - 1) / 2, R, -R @ centre)


def test_auto_downscale_keeps_the_far_shuttle_a_few_working_pixels():
    cfg = DetectorConfig()
    assert auto_downscale(None, cfg) == 1
    for scale in (0.5, 1.0, 1.5, 3.0):
        cam = _camera(int(1280 * scale), int(720 * scale), 1100.0 * scale)
        d = auto_downscale(cam, cfg, FPS)
        far = np.median(expected_size_map(cam, cam.image_size, FPS, cfg).min_px)
        assert 1 <= d <= cfg.max_auto_downscale
        assert far / d >= cfg.auto_far_work_px or d == 1
        assert far / (d + 1) < cfg.auto_far_work_px or d == cfg.max_auto_downscale
    assert ShuttleDetector(_camera(3840, 2160, 3300.0), FPS, DetectorConfig(downscale=0)).d >= 2


def test_reduced_grey_input_gives_the_same_detections():
    """A frame reduced in a decoding thread (to_gray(frame, d)) is detected exactly as the
    full BGR frame is."""
    rng = np.random.default_rng(5)
    scene = Scene(rng)
    cam = _camera(W, H, 300.0)
    cfg = replace(CONFIG, downscale=2)
    full, reduced = ShuttleDetector(cam, FPS, cfg), ShuttleDetector(cam, FPS, cfg)
    found = 0
    for i in range(60):
        frame = scene.render(i, flight(i + 60), (60, 90))
        a, b = full.detect(frame, i), reduced.detect(to_gray(frame, 2), i)
        np.testing.assert_array_equal(a.uv_px, b.uv_px)
        found += len(a)
    assert found > 30


def test_centroid_at_half_resolution_stays_subpixel(monkeypatch):
    """The box-filter reduction keeps the blob's first moment: a shuttle ~7 px across
    (a far one at 1080p is 3-6 px) detected at downscale 2 has the same centroid accuracy
    (full-resolution px) as at full resolution, within the noise."""
    rng = np.random.default_rng(11)
    scene = Scene(rng, flicker=0.03)
    cfg = DetectorConfig(fallback_shuttle_px=(4.0, 24.0), fallback_blur_px=24.0)
    dets = {d: ShuttleDetector(None, FPS, replace(cfg, downscale=d)) for d in (1, 2)}
    errors: dict[int, list] = {1: [], 2: []}
    monkeypatch.setitem(globals(), "SHUTTLE_SIGMA_PX", 1.8)  # a bigger blob, this test only
    for i in range(200):
        shuttle = flight(i) if i >= 40 else None
        frame = scene.render(i, shuttle)
        for d, det in dets.items():
            out = det.detect(frame, i)
            if shuttle is not None and i >= 50:
                dist, k = nearest(out, shuttle[0])
                if dist < 2.0:
                    errors[d].append(out.uv_px[k] - shuttle[0])
    rms = {d: np.sqrt((np.array(e) ** 2).mean(axis=0)) for d, e in errors.items()}
    assert len(errors[2]) >= 0.97 * len(errors[1]) and len(errors[1]) > 140
    assert np.all(rms[2] < 0.2), rms  # measured 0.06 (0.13 at full resolution)
    assert np.all(rms[2] < rms[1] + 0.1), rms


def _moments_by_whole_image_pass(fg, labels, ids, diff, floor):
    """The components' weighted centroids, central second moments and brightness from one
    whole-image pass (foreground pixels, then their rim: dilation minus foreground, each rim
    pixel given its neighbours' highest label): the definition measure_components follows."""
    ys, xs = np.nonzero(fg)
    rim = cv2.subtract(cv2.dilate(fg, np.ones((3, 3), np.uint8)), fg)
    ry, rx = np.nonzero(rim)
    padded = np.pad(labels, 1, mode="edge")
    rim_lab = np.max([padded[ry + 1 + dy, rx + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                      if dy or dx], axis=0)
    out = {}
    for k in ids:
        inner = labels[ys, xs] == k
        mine = rim_lab == k
        x = np.concatenate([xs[inner], rx[mine]]).astype(float)
        y = np.concatenate([ys[inner], ry[mine]]).astype(float)
        d = np.concatenate([diff[ys, xs][inner], diff[ry, rx][mine]]).astype(float)
        w = np.maximum(d - floor, 0.0) + 1e-6 * (np.arange(len(x)) < inner.sum())
        mx, my = (w * x).sum() / w.sum(), (w * y).sum() / w.sum()
        cov = [(w * (x - mx) ** 2).sum() / w.sum(), (w * (y - my) ** 2).sum() / w.sum(),
               (w * (x - mx) * (y - my)).sum() / w.sum()]
        out[k] = (mx, my, cov, d[: inner.sum()].mean(), inner.sum())
    return out


def test_component_moments_match_a_whole_image_pass():
    rng = np.random.default_rng(5)
    fg = np.zeros((60, 90), np.uint8)
    for _ in range(25):  # blobs of all sizes, some touching the border or each other
        x, y = int(rng.integers(0, 90)), int(rng.integers(0, 60))
        fg[y:y + int(rng.integers(1, 6)), x:x + int(rng.integers(1, 7))] = 255
    diff = rng.integers(0, 256, fg.shape).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8, ltype=cv2.CV_32S)
    ids = np.arange(1, n)
    blobs = measure_components(fg, labels, stats, ids, diff, 20.0)
    want = _moments_by_whole_image_pass(fg, labels, ids, diff, 20.0)
    assert len(blobs) == n - 1
    for k, b in zip(ids, blobs, strict=True):
        mx, my, (cxx, cyy, cxy), bright, count = want[k]
        assert b.u == pytest.approx(mx, abs=1e-9) and b.v == pytest.approx(my, abs=1e-9)
        assert b.brightness == pytest.approx(bright) and b.area == count
        half, root = 0.5 * (cxx + cyy), np.hypot(0.5 * (cxx - cyy), cxy)
        assert b.length == pytest.approx(4 * np.sqrt(half + root + 1 / 12), rel=1e-9)


@pytest.mark.parametrize("dx_px", [0.0, 2.0])
def test_the_spot_search_finds_a_shuttle_in_a_racket_frame_and_nothing_else(dx_px):
    """A white shuttle inside a dark, anti-aliased racket frame, on a plain wall, all of it
    one object that has just moved in: the spot search finds the shuttle, and neither the
    wall seen through the frame (bright beside the frame, as the wall it is) nor the
    frame's rim."""
    rng = np.random.default_rng(7)
    det = ShuttleDetector(_camera(W, H, 400.0), FPS, DetectorConfig())
    wall = np.full((H, W), 140.0, np.float32)
    for i in range(10):  # the background: the wall, and its noise
        noisy = np.clip(np.round(wall + rng.normal(0, NOISE_SIGMA, wall.shape)), 0, 255)
        det.detect(noisy.astype(np.uint8), i)
    q = 16  # OpenCV's shift 4: the frame drawn at sub-pixel positions, anti-aliased
    rim = np.zeros((H, W), np.uint8)
    cv2.circle(rim, (int(160.3 * q), int(80.4 * q)), 5 * q, 255, 1, cv2.LINE_AA, 4)
    cv2.line(rim, (int(156.5 * q), int(83.5 * q)), (130 * q, 110 * q), 255, 1, cv2.LINE_AA, 4)
    frame = wall + (35.0 - wall) * (rim.astype(np.float32) / 255)
    shuttle = np.array([160.0 + dx_px, 80.6])
    ys, xs = np.mgrid[0:H, 0:W]
    frame += 80.0 * np.exp(-((xs - shuttle[0]) ** 2 + (ys - shuttle[1]) ** 2) / (2 * 1.4**2))
    gray = np.clip(np.round(frame + rng.normal(0, NOISE_SIGMA, wall.shape)), 0, 255)
    gray = gray.astype(np.uint8)
    diff = cv2.absdiff(gray, cv2.convertScaleAbs(det.bg, alpha=det.gain))
    fg = np.where(diff > det.threshold, 255, 0).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8, ltype=cv2.CV_32S)
    label = int(labels[int(shuttle[1] + 0.5), int(shuttle[0] + 0.5)])
    assert label > 0 and labels[110, 130] == label  # the shuttle, the frame and its shaft
    before = np.full((H, W), 140, np.uint8)
    det.prev_gray = (before, before)
    spots = det._bright_spots_in([label], labels, stats, gray, diff, fg)
    assert len(spots) == 1
    assert np.hypot(spots[0].u - shuttle[0], spots[0].v - shuttle[1]) < 0.5


def test_compiled_median_is_numpys_to_the_bit():
    """The gain's median (a radix select on float32 bit patterns) gives np.median's float32
    value: odd and even counts, ties, zeros, one value; a negative or NaN value falls back
    to numba's median (NaN as numpy gives it)."""
    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(1, 5000))
        v = (rng.random(n) * rng.choice([1e-3, 1.0, 300.0])).astype(np.float32)
        if rng.random() < 0.3:
            v = np.round(v, 1).astype(np.float32)  # many ties
        if rng.random() < 0.2:
            v[: n // 2] = 0.0
        assert np.float32(_median(v)) == np.median(v)
    signed = np.array([-1.5, 2.0, -0.25, 4.0], np.float32)
    assert np.float32(_median(signed)) == np.median(signed)
    assert np.isnan(_median(np.array([1.0, np.nan, 2.0], np.float32)))


def test_camera_watch_reduces_by_an_integer_factor_to_at_most_its_width():
    """INTER_AREA's fast path (an integer factor) and no wider than watch_width_px."""
    from hawkeye.detection import CameraWatch, DetectorConfig

    config = DetectorConfig(watch_width_px=640)
    for work, expected in (((960, 540), (480, 270)), ((1280, 720), (640, 360)),
                           ((480, 270), (480, 270)), ((1920, 1080), (640, 360))):
        watch = CameraWatch(work, (2 * work[0], 2 * work[1]), 120.0, config)
        assert watch.size == expected
        assert np.allclose(watch.scale, [2 * work[0] / expected[0], 2 * work[1] / expected[1]])
