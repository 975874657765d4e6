"""The compiled top-hat against OpenCV's, on crops of a textured image."""

import cv2
import numpy as np
import pytest

from hawkeye.morphology import disc_table, ellipse_half_widths, white_top_hat


def _textured(rng: np.random.Generator) -> np.ndarray:
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320)).astype(np.uint8), (5, 5), 2)
    img[rng.random(img.shape) < 0.02] = 255  # bright specks: what a top-hat keeps
    img[rng.random(img.shape) < 0.02] = 0
    return img


@pytest.mark.parametrize("k", range(3, 22, 2))
def test_white_top_hat_is_opencvs(k: int) -> None:
    rng = np.random.default_rng(k)
    img = _textured(rng)
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    for _ in range(25):  # crops from 1 px to wider than the disc, views of the image
        h, w = (int(v) for v in rng.integers(1, 70, 2))
        y, x = int(rng.integers(0, 240 - h)), int(rng.integers(0, 320 - w))
        crop = img[y:y + h, x:x + w]
        expected = cv2.morphologyEx(crop, cv2.MORPH_TOPHAT, element)
        np.testing.assert_array_equal(white_top_hat(crop, ellipse_half_widths(k)), expected)


def test_disc_table_rows() -> None:
    table = disc_table()
    for k in range(3, 22, 2):
        np.testing.assert_array_equal(table[k, :k], ellipse_half_widths(k))
        assert (table[k, k:] == -1).all()
