"""Importing cameras calibrated elsewhere (OpenCV model) into the Tsai model."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from hawkeye.errors import InputError
from hawkeye.interop import camera_from_opencv, read_camera_file, read_nycu_cfg

NYCU = Path(__file__).resolve().parents[2] / "shared" / "data" / "nycu-cv2024-badminton-2cam"


def _opencv_camera(k1):
    K = np.array([[1000.0, 0, 650], [0, 1000.0, 350], [0, 0, 1]])
    dist = np.array([k1, 0.01, 0.0, 0.0, 0.0])
    rvec = np.array([1.9, 0.1, -0.1])
    t = np.array([0.2, 1.5, 12.0])
    return K, dist, rvec, t


@pytest.mark.parametrize("k1", [-0.08, 0.0, 0.05])
def test_moderate_lens_converts_to_sub_pixel(k1):
    K, dist, rvec, t = _opencv_camera(k1)
    imported = camera_from_opencv(K, dist, rvec, t, (1280, 720))
    cam = imported.camera
    X = np.random.default_rng(3).uniform([-3, -6.7, 0], [3, 6.7, 3], (300, 3))
    uv_cv = cv2.projectPoints(X, rvec, t, K, dist)[0].reshape(-1, 2)
    ok = cam.in_image(uv_cv) & (cam.depth_m(X) > 0)
    err = np.linalg.norm(cam.project(X[ok]) - uv_cv[ok], axis=1)
    assert ok.sum() > 50
    assert err.max() < 0.5 and imported.conversion_max_px < 0.5


def test_json_camera_file(tmp_path):
    K, dist, rvec, t = _opencv_camera(-0.05)
    R = cv2.Rodrigues(rvec)[0]
    path = tmp_path / "cam.json"
    import json

    path.write_text(json.dumps({"K": K.tolist(), "dist": dist.tolist(), "R": R.tolist(),
                                "t": t.tolist(), "image_size": [1280, 720]}))
    cam = read_camera_file(path).camera
    np.testing.assert_allclose(cam.R, R)
    assert cam.image_size == (1280, 720)


def test_opencv_yaml_needs_image_size(tmp_path):
    K, dist, rvec, t = _opencv_camera(0.0)
    path = tmp_path / "cam.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist.reshape(1, 5))
    fs.write("rvec", rvec.reshape(3, 1))
    fs.write("tvec", t.reshape(3, 1))
    fs.release()
    with pytest.raises(InputError, match="image_size"):
        read_camera_file(path)
    cam = read_camera_file(path, image_size=(1280, 720)).camera
    assert cam.f_px == pytest.approx(1000.0)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_camera_file(tmp_path / "nope.cfg")


@pytest.mark.skipif(not NYCU.is_dir(), reason="shared data not present")
def test_nycu_cfg_reads_the_real_rig():
    cam = read_nycu_cfg(NYCU / "2024-12-19_11-46-04" / "CameraReader_1.cfg").camera
    assert cam.image_size == (2048, 1536)
    # PROVENANCE: the camera centre from extrinsic_mat is (3.615, -7.045, 3.652) m
    np.testing.assert_allclose(cam.centre_m, [3.615, -7.045, 3.652], atol=2e-3)
    assert cam.kappa1 > 0  # barrel distortion in Tsai's convention
