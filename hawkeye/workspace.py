"""The workspace: every file path of the data contract lives here (``shared/spec/formats.md``).

A workspace holds ``calibration/<rig>/``, ``matches/<match>/`` and ``reports/<match>/``.
Stages read and write through :class:`Rig` and :class:`Match`; none builds a path itself.
Writes are atomic: a file (or a whole report folder) is written under a temporary name
and renamed when complete, so a failure leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hawkeye.camera import CameraModel
from hawkeye.court import check_discipline, landmark_array
from hawkeye.errors import InputError

CAMERAS = ("left", "right")
_UMASK = os.umask(0)
os.umask(_UMASK)
LANDMARK_COLUMNS = ["name", "X", "Y", "Z", "u", "v"]


@contextlib.contextmanager
def _writable(path: Path) -> Iterator[None]:
    """InputError(path, ...) where the folder for ``path`` cannot be made or written."""
    try:
        yield
    except OSError as e:
        raise InputError(path, f"cannot write here ({e.strerror or e})") from None


def check_writable(path: Path) -> None:
    """InputError(path, ...) now, rather than after the work, where ``path`` could not be
    written by :func:`atomic_dir` or :func:`atomic_file`. Leaves nothing behind: parent
    folders made for the test are removed again."""
    path = Path(path).absolute()
    missing = [p for p in path.parents if not p.exists()]
    with _writable(path):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tempfile.TemporaryDirectory(prefix=f".{path.name}.", dir=path.parent).cleanup()
        finally:
            for folder in missing:  # innermost first
                with contextlib.suppress(OSError):
                    folder.rmdir()


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` only on success."""
    path = Path(path)
    with _writable(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; it replaces ``path`` only on success."""
    path = Path(path)
    with _writable(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial",
                                    dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_UMASK)  # mkdtemp makes 0700; give the usual mode
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def write_json(path: Path, data: dict) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")


def read_json(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a JSON object")
    return data


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    with atomic_file(path) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.6f")


@dataclass(frozen=True)
class Landmarks:
    """One camera's landmark file: names (N,), xyz_m (N, 3) court frame, uv_px (N, 2) raw.

    sigma_px : (N,) or None, the 1-sigma of each pixel position per axis where it is known
    (the optional ``sigma_px`` column, beyond the contract's six: landmarks measured from the
    court lines are far more precise than clicks); NaN or None: a click of unknown precision.
    """

    names: tuple[str, ...]
    xyz_m: np.ndarray
    uv_px: np.ndarray
    sigma_px: np.ndarray | None = None

    def to_frame(self) -> pd.DataFrame:
        frame = pd.DataFrame(
            {
                "name": list(self.names),
                "X": self.xyz_m[:, 0],
                "Y": self.xyz_m[:, 1],
                "Z": self.xyz_m[:, 2],
                "u": self.uv_px[:, 0],
                "v": self.uv_px[:, 1],
            }
        )
        if self.sigma_px is not None:
            frame["sigma_px"] = self.sigma_px
        return frame

    def subset(self, keep: np.ndarray) -> Landmarks:
        """The landmarks where the boolean mask ``keep`` (N,) is true."""
        names = tuple(n for n, k in zip(self.names, keep, strict=True) if k)
        sigma = None if self.sigma_px is None else self.sigma_px[keep]
        return Landmarks(names, self.xyz_m[keep], self.uv_px[keep], sigma)


def read_table(path: Path, columns: list[str], what: str) -> pd.DataFrame:
    """Read a CSV that must have ``columns``; InputError naming the file if it cannot."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} file not found")
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise InputError(path, f"cannot read {what} CSV ({e})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(path, f"missing columns: {', '.join(missing)}")
    return df


def read_landmarks(path: Path) -> Landmarks:
    """Read a landmark CSV (name,X,Y,Z,u,v). Raises InputError naming the file."""
    path = Path(path)
    df = read_table(path, LANDMARK_COLUMNS, "landmark")
    try:
        xyz = df[["X", "Y", "Z"]].to_numpy(dtype=float)
        uv = df[["u", "v"]].to_numpy(dtype=float)
    except ValueError as e:
        raise InputError(path, f"non-numeric coordinates ({e})") from None
    bad = ~np.isfinite(xyz).all(axis=1) | ~np.isfinite(uv).all(axis=1)
    if bad.any():
        names = ", ".join(df["name"].astype(str)[bad].tolist()[:5])
        raise InputError(path, f"NaN or missing coordinates for landmark(s) {names}")
    names = tuple(df["name"].astype(str))
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(path, f"repeated landmark name(s): {', '.join(dup)}")
    return Landmarks(names, xyz, uv, _read_sigma(path, df))


def _read_sigma(path: Path, df: pd.DataFrame) -> np.ndarray | None:
    """The optional ``sigma_px`` column: positive where given, NaN (a click) where empty."""
    if "sigma_px" not in df.columns:
        return None
    sigma = pd.to_numeric(df["sigma_px"], errors="coerce").to_numpy(dtype=float)
    given = df["sigma_px"].notna().to_numpy()
    if (given & ~(sigma > 0)).any():
        raise InputError(path, "sigma_px must be a positive number where given")
    return sigma


def write_landmarks(path: Path, landmarks: Landmarks) -> None:
    write_csv(path, landmarks.to_frame())


def read_cameras(path: Path) -> dict[str, CameraModel]:
    """Read ``cameras.json`` into {"left": CameraModel, "right": CameraModel}."""
    data = read_json(path)
    cams = data.get("cameras")
    if not isinstance(cams, dict):
        raise InputError(path, "no 'cameras' object")
    out = {}
    for name in CAMERAS:
        if name not in cams:
            raise InputError(path, f"no '{name}' camera")
        try:
            out[name] = CameraModel.from_dict(cams[name])
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(path, f"camera '{name}' is incomplete or malformed ({e})") from None
        if not np.any(out[name].depth_m(landmark_array()[1]) > 0):
            raise InputError(path, f"camera '{name}' has the whole court behind it (R, T)")
    return out


def write_cameras(path: Path, cameras: dict[str, CameraModel], extra: dict | None = None) -> None:
    data = {"cameras": {k: c.to_dict() for k, c in cameras.items()}}
    if extra:
        data.update(extra)
    write_json(path, data)


class Rig:
    """A rig folder ``calibration/<rig>/``: landmark files, ``rig.json``, ``cameras.json``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = self.path.name

    def landmarks_path(self, camera: str) -> Path:
        return self.path / f"{camera}.csv"

    @property
    def rig_json_path(self) -> Path:
        return self.path / "rig.json"

    @property
    def cameras_path(self) -> Path:
        return self.path / "cameras.json"

    def read_landmarks(self, camera: str) -> Landmarks:
        return read_landmarks(self.landmarks_path(camera))

    def clicks_path(self, camera: str) -> Path:
        """``<camera>.clicks.csv``: the clicked landmarks kept when the court lines replace
        them in ``<camera>.csv`` (``hawkeye.landmarks.landmarks_from_match``)."""
        return self.path / f"{camera}.clicks.csv"

    def write_landmarks(self, camera: str, landmarks: Landmarks) -> None:
        write_landmarks(self.landmarks_path(camera), landmarks)

    def read_rig_info(self) -> dict:
        """``rig.json`` if present (image_size, pixel_pitch_mm, principal_point_px), else {}."""
        return read_json(self.rig_json_path) if self.rig_json_path.exists() else {}

    def write_rig_info(self, info: dict) -> None:
        write_json(self.rig_json_path, info)

    def read_cameras(self) -> dict[str, CameraModel]:
        return read_cameras(self.cameras_path)

    def write_cameras(self, cameras: dict[str, CameraModel], extra: dict | None = None) -> None:
        write_cameras(self.cameras_path, cameras, extra)


@dataclass(frozen=True)
class MatchInfo:
    """``match.json``: the rig's cameras.json (absolute), discipline, right offset (frames)."""

    rig_cameras_path: Path
    discipline: str
    right_offset_frames: float = 0.0


class Match:
    """A match folder ``matches/<match>/`` and where its report goes."""

    def __init__(self, path: str | Path, report_dir: str | Path | None = None) -> None:
        self.path = Path(path)
        self.name = self.path.resolve().name
        self._report_dir = None if report_dir is None else Path(report_dir)

    @property
    def workspace(self) -> Path:
        """The workspace holding ``matches/`` (the match folder's grandparent)."""
        return self.path.resolve().parent.parent

    def video_path(self, camera: str) -> Path:
        return self.path / f"{camera}.mp4"

    @property
    def match_json_path(self) -> Path:
        return self.path / "match.json"

    @property
    def truth_dir(self) -> Path:
        return self.path / "truth"

    @property
    def report_dir(self) -> Path:
        if self._report_dir is not None:
            return self._report_dir
        return self.workspace / "reports" / self.name

    def read_info(self) -> MatchInfo:
        path = self.match_json_path
        data = read_json(path)
        if "rig" not in data:
            raise InputError(path, "no 'rig' entry (path of the rig's cameras.json)")
        discipline = data.get("discipline", "singles")
        try:
            check_discipline(discipline)
        except ValueError as e:
            raise InputError(path, str(e)) from None
        try:
            offset = float(data.get("right_offset_frames", 0))
        except (TypeError, ValueError):
            raise InputError(path, "right_offset_frames must be a number") from None
        if not np.isfinite(offset):
            raise InputError(path, "right_offset_frames must be a finite number")
        return MatchInfo((self.path / data["rig"]).resolve(), discipline, offset)

    def write_info(self, rig_cameras_path: Path, discipline: str, offset: float = 0) -> None:
        rel = os.path.relpath(Path(rig_cameras_path).resolve(), self.path.resolve())
        data = {"rig": rel, "discipline": discipline, "right_offset_frames": offset}
        write_json(self.match_json_path, data)

    def read_cameras(self) -> dict[str, CameraModel]:
        return read_cameras(self.read_info().rig_cameras_path)

    def truth_path(self, name: str) -> Path:
        return self.truth_dir / name

    def report_path(self, name: str) -> Path:
        return self.report_dir / name
