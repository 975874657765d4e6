"""Cameras calibrated elsewhere: OpenCV-style (K, distortion, R, t) into hawkeye's Tsai model.

OpenCV's model (Brown-Conrady) distorts *ideal* normalised coordinates:
``x'' = x' (1 + k1 r'^2 + k2 r'^4 + k3 r'^6) + tangential``, ``u = fx x'' + cx``.
Tsai's model, as ``cameras.json`` stores it, undistorts *distorted* pixels:
``x_u = x_d (1 + kappa1 r_d^2 + kappa2 r_d^4)``. The two radial curves are matched by linear
least squares over the radii the image covers (tangential terms are dropped; the fit
residual, in pixels over the image, is returned so a user sees what the conversion cost).

Readers: OpenCV FileStorage files (YAML/XML/JSON with ``K``/``camera_matrix``,
``dist``/``distortion_coefficients``, ``R`` or ``rvec``, ``t``/``T``/``tvec``) and the
INI-style ``.cfg`` of the NYCU rig (``ks``, ``dist``, ``extrinsic_mat``).
"""

from __future__ import annotations

import ast
import configparser
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hawkeye.camera import CameraModel
from hawkeye.errors import InputError


@dataclass(frozen=True)
class ImportedCamera:
    """A converted camera and the pixel error of the conversion over the image (max, RMS)."""

    camera: CameraModel
    conversion_max_px: float
    conversion_rms_px: float


def _image_grid(image_size: tuple[int, int], n: int = 25) -> np.ndarray:
    w, h = image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.column_stack([u.ravel(), v.ravel()])


def camera_from_opencv(
    K: np.ndarray,
    dist: np.ndarray,
    R: np.ndarray,
    t_m: np.ndarray,
    image_size: tuple[int, int],
) -> ImportedCamera:
    """Convert an OpenCV camera to the Tsai model of ``cameras.json``.

    K : (3, 3) intrinsics (pixels).  dist : (k1, k2, p1, p2[, k3]) OpenCV distortion.
    R : (3, 3) rotation or (3,) Rodrigues vector, world -> camera.  t_m : (3,) metres.
    image_size : (w, h).  f_px = fy, sx = fx / fy; kappa1, kappa2 fitted to the radial part.
    """
    K = np.asarray(K, dtype=float).reshape(3, 3)
    d = np.zeros(5)
    dd = np.asarray(dist, dtype=float).ravel()
    d[: min(5, dd.size)] = dd[:5]
    R = np.asarray(R, dtype=float)
    R = cv2.Rodrigues(R.reshape(3))[0] if R.size == 3 else R.reshape(3, 3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    grid = _image_grid(image_size)
    rd_grid = np.hypot((grid[:, 0] - cx) / fx, (grid[:, 1] - cy) / fy)  # distorted, normalised
    # OpenCV's radial curve r_dist(r_ideal), up to where it stops increasing (beyond that
    # the polynomial is not a lens any more) and no farther than the image reaches
    r_ideal = np.linspace(0.0, 5.0, 5001)[1:]
    r2 = r_ideal**2
    r_dist = r_ideal * (1 + d[0] * r2 + d[1] * r2**2 + d[4] * r2**3)
    rising = np.diff(r_dist, prepend=0.0) > 0
    valid = np.cumprod(rising).astype(bool) & (r_dist <= rd_grid.max() * 1.02)
    r_ideal, r_dist = r_ideal[valid], r_dist[valid]
    rd_px = fy * r_dist
    # r_u / r_d - 1 = kappa1 rd^2 + kappa2 rd^4, linear in (kappa1, kappa2); columns scaled
    scale = rd_px.max()
    A = np.column_stack([(rd_px / scale) ** 2, (rd_px / scale) ** 4])
    coef = np.linalg.lstsq(A, r_ideal / r_dist - 1.0, rcond=None)[0]
    kappa = coef / np.array([scale**2, scale**4])
    cam = CameraModel(tuple(image_size), fy, cx, cy, R, np.asarray(t_m, float).reshape(3),
                      sx=fx / fy, kappa1=float(kappa[0]), kappa2=float(kappa[1]))
    # the conversion's error where OpenCV's model is valid: project the rays OpenCV gives
    # each grid pixel with our model and compare with the pixel
    inside = rd_grid <= r_dist.max()
    ideal = cv2.undistortPoints(grid[inside].reshape(-1, 1, 2), K, d).reshape(-1, 2)
    world_dirs = np.column_stack([ideal, np.ones(len(ideal))]) @ R  # camera ray -> world dir
    err = np.linalg.norm(cam.project(cam.centre_m + world_dirs) - grid[inside], axis=1)
    return ImportedCamera(cam, float(err.max()), float(np.sqrt(np.mean(err**2))))


def _parse_list(text: str, path: Path, key: str) -> np.ndarray:
    try:
        return np.array(ast.literal_eval(text.strip()), dtype=float)
    except (ValueError, SyntaxError):
        raise InputError(path, f"'{key}' is not a list of numbers") from None


def read_nycu_cfg(path: str | Path) -> ImportedCamera:
    """Read an INI-style NYCU camera ``.cfg`` ([Camera] RecordResolution, [Other] ks, dist,
    extrinsic_mat world->camera in metres)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "camera file not found")
    cfg = configparser.ConfigParser()
    try:
        cfg.read(path)
        other = cfg["Other"]
        size = tuple(int(v) for v in _parse_list(cfg["Camera"]["RecordResolution"], path, "size"))
        K = _parse_list(other["ks"], path, "ks")
        dist = _parse_list(other["dist"], path, "dist")
        ext = _parse_list(other["extrinsic_mat"], path, "extrinsic_mat").reshape(3, 4)
    except (KeyError, configparser.Error) as e:
        raise InputError(path, f"not a camera cfg with ks, dist, extrinsic_mat ({e})") from None
    return camera_from_opencv(K, dist, ext[:, :3], ext[:, 3], size)


def _node(fs: cv2.FileStorage, *names: str) -> np.ndarray | None:
    for name in names:
        node = fs.getNode(name)
        if not node.empty():
            m = node.mat()
            if m is not None:
                return m
            if node.isSeq():
                return np.array([node.at(i).real() for i in range(node.size())])
    return None


def read_opencv_file(path: str | Path, image_size: tuple[int, int] | None = None) -> ImportedCamera:
    """Read an OpenCV FileStorage camera (YAML, XML or JSON) with K, distortion, R and t.

    Accepted names: K/camera_matrix/M1, dist/D/distortion_coefficients/D1, R/rvec, t/T/tvec,
    and image_size/image_width+image_height (or pass ``image_size``).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "camera file not found")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise InputError(path, "not an OpenCV YAML/XML/JSON file")
    K = _node(fs, "K", "camera_matrix", "cameraMatrix", "M1")
    dist = _node(fs, "dist", "D", "distortion_coefficients", "distCoeffs", "D1")
    R = _node(fs, "R", "rvec", "rotation")
    t = _node(fs, "t", "T", "tvec", "translation")
    if image_size is None:
        size = _node(fs, "image_size")
        if size is None and not fs.getNode("image_width").empty():
            size = np.array([fs.getNode("image_width").real(), fs.getNode("image_height").real()])
        image_size = None if size is None else tuple(int(v) for v in np.ravel(size)[:2])
    fs.release()
    missing = [n for n, v in (("K", K), ("distortion", dist), ("R", R), ("t", t)) if v is None]
    if missing or image_size is None:
        missing += [] if image_size is not None else ["image_size"]
        raise InputError(path, f"missing {', '.join(missing)}")
    return camera_from_opencv(K, dist, R, t, image_size)


def read_camera_file(path: str | Path, image_size: tuple[int, int] | None = None) -> ImportedCamera:
    """Read a camera calibrated elsewhere, by its kind: NYCU ``.cfg`` or OpenCV FileStorage."""
    path = Path(path)
    if path.suffix.lower() == ".cfg":
        return read_nycu_cfg(path)
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(path, f"not valid JSON ({e})") from None
        keys = {"K", "dist", "R", "t"}
        if keys <= set(data):
            size = image_size or tuple(data.get("image_size", ()))
            if len(size) != 2:
                raise InputError(path, "missing image_size")
            return camera_from_opencv(data["K"], data["dist"], data["R"], data["t"], size)
    return read_opencv_file(path, image_size)


def import_into_rig(
    rig_path: str | Path, camera: str, source: str | Path, image_size: tuple[int, int] | None = None
) -> ImportedCamera:
    """Convert ``source`` and store it as ``camera`` (left/right) in the rig's cameras.json,
    keeping the other camera if the file already has it."""
    from hawkeye.workspace import CAMERAS, Rig, read_json

    if camera not in CAMERAS:
        raise InputError(source, f"camera must be left or right, not {camera!r}")
    rig = Rig(rig_path)
    imported = read_camera_file(source, image_size)
    data = read_json(rig.cameras_path) if rig.cameras_path.exists() else {"cameras": {}}
    data.setdefault("cameras", {})[camera] = imported.camera.to_dict() | {
        "source": f"imported from {Path(source).name}",
        "conversion_max_px": imported.conversion_max_px,
    }
    from hawkeye.workspace import write_json

    rig.path.mkdir(parents=True, exist_ok=True)
    write_json(rig.cameras_path, data)
    return imported
