"""The capture's ``calibration.json``: a set of cameras and the frame rate.

The file (docs/formats.md, "Capture folder") is JSON::

    {"units": "m", "up": [0, 0, 1], "fps": 30,
     "cameras": [{"name": "cam0", "width": 1024, "height": 768,
                  "K": [[1000, 0, 512], [0, 1000, 384], [0, 0, 1]],
                  "dist": [0, 0, 0, 0, 0],
                  "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 3]}]}

Each camera gives either ``K``, ``R``, ``t`` (``dist`` optional, OpenCV ``[k1, k2, p1, p2, k3]``,
fewer coefficients are padded with zeros) or ``P``, a 3x4 projection matrix with
``pixel ~ P [X, 1]`` that is decomposed with :func:`carve.cameras.from_projection_matrix`
(``dist`` may accompany it). ``units`` (default ``"m"``) may be ``"m"``, ``"dm"``, ``"cm"`` or
``"mm"``: translations (and the last column of ``P``) are converted to metres on read; files
are always written in metres. ``up`` (default ``[0, 0, 1]``) must be +z: the toolkit's world
is z up, so a calibration in another frame must be rotated first. ``fps`` defaults to 30. Other
keys are ignored.

``R`` must be a rotation. Values printed with a few decimals are not exactly orthonormal, so an
``R`` within :data:`ROTATION_TOLERANCE` of a rotation is projected onto the nearest one (SVD);
anything further off is an error.

Every error is a :class:`ValueError` (or :class:`FileNotFoundError`) whose one-line message
names the file, the camera and the fix.

Examples
--------
>>> import tempfile, pathlib
>>> from carve.cameras import look_at
>>> cam = look_at("cam0", eye=[0, -3, 1], target=[0, 0, 1], focal=1000.0, width=1024,
...               height=768)
>>> path = pathlib.Path(tempfile.mkdtemp()) / "calibration.json"
>>> write_calibration(path, Calibration((cam,), fps=30.0))
>>> calib = read_calibration(path)
>>> calib.names, calib.fps
(('cam0',), 30.0)
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carve.cameras import Camera, from_projection_matrix
from carve.files import atomic_text

__all__ = [
    "Calibration",
    "read_calibration",
    "write_calibration",
    "calibration_to_dict",
    "calibration_from_dict",
    "UNITS",
    "ROTATION_TOLERANCE",
]

#: Length units accepted in ``calibration.json`` and their size in metres.
UNITS: dict[str, float] = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001}

#: Largest ``max |R R^T - I|`` that is taken for rounding and re-orthonormalised on read.
ROTATION_TOLERANCE = 1e-4

# Below this, R is already orthonormal to float precision and is kept bit for bit (so a
# write -> read round trip is exact).
_ORTHONORMAL_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class Calibration:
    """The cameras of a capture and its frame rate.

    Parameters
    ----------
    cameras : tuple of Camera
        At least one camera; names must be unique (they name the silhouette folders).
    fps : float
        Capture frame rate in frames per second (positive, finite).
    """

    cameras: tuple[Camera, ...]
    fps: float = 30.0

    def __post_init__(self) -> None:
        cameras = tuple(self.cameras)
        if not cameras:
            raise ValueError("a calibration needs at least one camera")
        for cam in cameras:
            if not isinstance(cam, Camera):
                raise TypeError(f"cameras must be carve.cameras.Camera, got {type(cam).__name__}")
        names = [cam.name for cam in cameras]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"duplicate camera names {duplicates}; give every camera its own name")
        fps = float(self.fps)
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive and finite, got {self.fps!r}")
        object.__setattr__(self, "cameras", cameras)
        object.__setattr__(self, "fps", fps)

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names, in order."""
        return tuple(cam.name for cam in self.cameras)

    @property
    def n_views(self) -> int:
        return len(self.cameras)

    def camera(self, name: str) -> Camera:
        """The camera called ``name`` (KeyError if there is none)."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera named {name!r}; cameras are {list(self.names)}")


# --- reading --------------------------------------------------------------------------------


class _Where:
    """Builds error messages that name the file and the camera."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, what: str, fix: str, camera: str | None = None) -> ValueError:
        where = self.source if camera is None else f"{self.source}: camera {camera!r}"
        return ValueError(f"{where}: {what}; {fix}")


def _matrix(where: _Where, entry: dict, key: str, shape: tuple[int, ...], camera: str):
    try:
        arr = np.asarray(entry[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise where.error(f"{key} is not a numeric array", f"write {key} as nested lists of "
                          f"numbers of shape {shape}", camera) from None
    if arr.shape != shape:
        raise where.error(f"{key} has shape {arr.shape}, expected {shape}",
                          f"write {key} as a {'x'.join(map(str, shape))} array", camera)
    if not np.all(np.isfinite(arr)):
        raise where.error(f"{key} has non-finite entries (NaN or inf)",
                          "fix the calibration values", camera)
    return arr


def _rotation(where: _Where, R: np.ndarray, camera: str) -> np.ndarray:  # noqa: N803
    deviation = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if deviation > ROTATION_TOLERANCE or np.linalg.det(R) <= 0:
        raise where.error(
            f"R is not a rotation matrix (max |R R^T - I| = {deviation:.2g}, "
            f"det = {np.linalg.det(R):.3g})",
            "give an orthonormal world-to-camera rotation with det +1", camera)
    if deviation > _ORTHONORMAL_EPS:
        u, _, vt = np.linalg.svd(R)  # nearest rotation in the Frobenius norm
        R = u @ vt  # noqa: N806
    return R


def _size(where: _Where, entry: dict, key: str, camera: str) -> int:
    value = entry[key]
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value) or value != int(value) or value <= 0:
        raise where.error(f"{key} must be a positive integer, got {value!r}",
                          f"give the image {key} in pixels", camera)
    return int(value)


def _camera(where: _Where, entry, index: int, scale: float) -> Camera:
    if not isinstance(entry, dict):
        raise where.error(f"cameras[{index}] is not an object",
                          "write each camera as {\"name\": ..., \"K\": ...}")
    if "name" not in entry:
        raise where.error(f"cameras[{index}] has no 'name'", "give every camera a name")
    name = entry["name"]
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in {".", ".."}:
        raise where.error(f"cameras[{index}] has an invalid name {name!r}",
                          "use a non-empty string usable as a folder name")
    missing = [k for k in ("width", "height") if k not in entry]
    has_p = "P" in entry
    has_krt = any(k in entry for k in ("K", "R", "t"))
    if has_p and has_krt:
        raise where.error("gives both P and K/R/t", "give either P or K, R and t", name)
    if not has_p:
        missing += [k for k in ("K", "R", "t") if k not in entry]
    if missing:
        raise where.error(f"missing key(s) {missing}",
                          "give name, width, height and K, R, t (or a 3x4 P)", name)
    width = _size(where, entry, "width", name)
    height = _size(where, entry, "height", name)
    dist = np.zeros(5)
    if "dist" in entry:
        try:
            dist = np.ravel(np.asarray(entry["dist"], dtype=np.float64))
        except (TypeError, ValueError):
            raise where.error("dist is not a numeric array",
                              "write dist as a list of up to 5 numbers", name) from None
        if dist.size > 5:
            raise where.error(f"dist has {dist.size} coefficients",
                              "give at most 5 ([k1, k2, p1, p2, k3])", name)
        if not np.all(np.isfinite(dist)):
            raise where.error("dist has non-finite entries", "fix the calibration values", name)
    try:
        if has_p:
            P = _matrix(where, entry, "P", (3, 4), name).copy()  # noqa: N806
            P[:, 3] *= scale  # P = K [R | t]: the last column carries the units of t
            if np.linalg.matrix_rank(P[:, :3]) < 3:
                raise where.error("P's left 3x3 block is singular",
                                  "give a finite camera's projection matrix", name)
            return from_projection_matrix(P, name=name, width=width, height=height, dist=dist)
        K = _matrix(where, entry, "K", (3, 3), name)  # noqa: N806
        R = _rotation(where, _matrix(where, entry, "R", (3, 3), name), name)  # noqa: N806
        t = _matrix(where, entry, "t", (3,), name) * scale
        return Camera(name=name, K=K, R=R, t=t, width=width, height=height, dist=dist)
    except ValueError as exc:
        if str(exc).startswith(where.source):
            raise
        # Camera's own checks (e.g. K's focal lengths) already name the camera; add the file.
        raise ValueError(f"{where.source}: {exc}") from None


def calibration_from_dict(data, *, source: str = "calibration") -> Calibration:
    """Build a :class:`Calibration` from the parsed JSON object.

    Parameters
    ----------
    data : dict
        The parsed ``calibration.json``.
    source : str
        Where it came from, for error messages (the file name).
    """
    where = _Where(source)
    if not isinstance(data, dict):
        raise where.error("the top level is not a JSON object", "write {\"cameras\": [...]}")
    units = data.get("units", "m")
    if units not in UNITS:
        raise where.error(f"unsupported units {units!r}",
                          f"use one of {sorted(UNITS)} (metres preferred)")
    up = data.get("up", [0, 0, 1])
    try:
        up_arr = np.asarray(up, dtype=np.float64)
    except (TypeError, ValueError):
        up_arr = np.zeros(0)
    if up_arr.shape != (3,) or not np.all(np.isfinite(up_arr)) or up_arr[2] <= 0 \
            or np.linalg.norm(up_arr[:2]) > 1e-9 * up_arr[2]:
        raise where.error(f"up is {up!r}, but the world must be z up",
                          "rotate the calibration into a z-up world and write up: [0, 0, 1]")
    fps = data.get("fps", 30.0)
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) \
            or fps <= 0:
        raise where.error(f"fps must be a positive number, got {fps!r}",
                          "give the capture frame rate, e.g. 30")
    if "cameras" not in data:
        raise where.error("missing key 'cameras'", "list the cameras under \"cameras\"")
    entries = data["cameras"]
    if not isinstance(entries, list) or not entries:
        raise where.error("'cameras' must be a non-empty list", "list at least one camera")
    cameras = [_camera(where, entry, i, UNITS[units]) for i, entry in enumerate(entries)]
    names = [cam.name for cam in cameras]
    for name in names:
        if names.count(name) > 1:
            raise where.error("duplicate camera name", "give every camera its own name", name)
    return Calibration(tuple(cameras), fps=float(fps))


def read_calibration(path: str | os.PathLike) -> Calibration:
    """Read ``calibration.json``.

    Parameters
    ----------
    path : path-like
        The JSON file (or a capture folder holding ``calibration.json``).

    Returns
    -------
    Calibration

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        Malformed JSON, missing keys, bad shapes, non-finite values, a non-rotation ``R``,
        duplicate names, unsupported units; the message names the file and the camera.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "calibration.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calibration file; write a calibration.json "
                                "(see docs/formats.md)")
    try:
        text = path.read_text(encoding="utf-8")
        data = json.loads(text)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason}); write the calibration as "
                         "JSON") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno} "
                         f"({exc.msg}); fix the file") from None
    return calibration_from_dict(data, source=str(path))


# --- writing --------------------------------------------------------------------------------


def _camera_to_dict(cam: Camera) -> dict:
    return {
        "name": cam.name,
        "width": cam.width,
        "height": cam.height,
        "K": cam.K.tolist(),
        "dist": cam.dist.tolist(),
        "R": cam.R.tolist(),
        "t": cam.t.tolist(),
    }


def calibration_to_dict(calibration: Calibration) -> dict:
    """The JSON object of ``calibration`` (metres, z up, K/R/t/dist per camera)."""
    return {
        "units": "m",
        "up": [0, 0, 1],
        "fps": calibration.fps,
        "cameras": [_camera_to_dict(cam) for cam in calibration.cameras],
    }


def write_calibration(path: str | os.PathLike, calibration: Calibration) -> None:
    """Write ``calibration`` as JSON, atomically (:func:`carve.files.atomic_text`).

    Floats are written with Python's shortest round-trip repr, so reading the file back gives
    the same matrices bit for bit.

    Parameters
    ----------
    path : path-like
        Target file (its folder must exist).
    calibration : Calibration
    """
    path = Path(path)
    if not isinstance(calibration, Calibration):
        raise TypeError(f"expected a Calibration, got {type(calibration).__name__}")
    text = json.dumps(calibration_to_dict(calibration), indent=1) + "\n"
    atomic_text(path, text)

