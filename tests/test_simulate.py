"""Tests of the match simulator (hawkeye.simulate)."""

from __future__ import annotations

import numpy as np
import pytest

from hawkeye import court
from hawkeye.simulate import LAYOUTS, make_rig


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("seed", [None, 0, 1, 2, 3, 4])
@pytest.mark.parametrize("size", [(1280, 720), (320, 180), (640, 480)])
def test_rig_sees_all_landmarks(layout, seed, size):
    rng = None if seed is None else np.random.default_rng(seed)
    rig = make_rig(layout, size, rng)
    _, xyz = court.landmark_array()
    assert len(xyz) == 33
    for cam in rig.values():
        assert cam.image_size == size
        assert (cam.depth_m(xyz) > 0).all()
        assert cam.in_image(cam.project(xyz), margin_px=2).all()
        assert cam.sx == 1.0
        # barrel distortion of a few % at the corner, whatever the image size
        r2 = (size[0] / 2) ** 2 + (size[1] / 2) ** 2
        assert 0.005 < cam.kappa1 * r2 < 0.06
        assert abs(cam.cx - size[0] / 2) < 0.03 * size[0]
        assert 4.0 <= cam.centre_m[2] <= 6.5 and cam.centre_m[1] < -court.HALF_LENGTH_M


def test_rig_layouts_and_jitter():
    wide = make_rig("wide")
    bino = make_rig("binocular")
    base_wide = np.linalg.norm(wide["left"].centre_m - wide["right"].centre_m)
    base_bino = np.linalg.norm(bino["left"].centre_m - bino["right"].centre_m)
    assert base_wide > 6.0 and 0.5 <= base_bino <= 1.0
    assert wide["left"].centre_m[0] < 0 < wide["right"].centre_m[0]
    a = make_rig("wide", rng=np.random.default_rng(1))["left"]
    b = make_rig("wide", rng=np.random.default_rng(1))["left"]
    c = make_rig("wide", rng=np.random.default_rng(2))["left"]
    assert np.allclose(a.R, b.R) and a.f_px == b.f_px
    assert not np.allclose(a.centre_m, c.centre_m)
    with pytest.raises(ValueError):
        make_rig("tripod")
