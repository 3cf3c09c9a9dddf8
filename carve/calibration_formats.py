"""Calibration files of other tools, read into (and written from) a :class:`Calibration`.

Studios calibrate with their own tools; volpose reads what they write, by the file's name:

========================  ===========================================================  =====
format                    file                                                         write
========================  ===========================================================  =====
volpose                   ``calibration.json`` (:mod:`carve.calibration`)              yes
Pose2Sim / anipose        ``*.toml``: one table per camera, ``size`` (width, height),  yes
                          ``matrix`` (K), ``distortions`` (k1, k2, p1, p2[, k3]),
                          ``rotation`` (Rodrigues vector), ``translation`` (m)
OpenCV FileStorage YAML   ``intri.yml`` + ``extri.yml`` (EasyMocap): ``names``,        yes
                          ``K_<name>``, ``dist_<name>``, ``R_<name>`` (Rodrigues) or
                          ``Rot_<name>``, ``T_<name>`` (m); image size ``W_<name>`` /
                          ``H_<name>`` when present
Qualisys QCA XML          ``*.qca``, ``*.qca.txt``, ``*.xml`` (QTM's calibration)      no
========================  ===========================================================  =====

Every camera model is OpenCV's (``x_cam = R X + t``, radial-tangential distortion); the world
frame is the file's own (volpose expects z up, metres: docs/formats.md). QTM gives the camera
pose (camera to world, millimetres, its camera axes x right, y up, z backwards) and intrinsics
in sensor units of 1/64 pixel: they are converted as Pose2Sim converts them (every intrinsic,
distortion coefficients included, divided by 64; the principal point taken relative to the
video field of view), so that a QCA and the TOML Pose2Sim made from it project alike.

Errors are one-line ``ValueError`` naming the file, the camera and the fix.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from carve.calibration import Calibration, read_calibration, write_calibration
from carve.cameras import Camera
from carve.files import atomic_text

__all__ = ["CALIBRATION_FORMATS", "opencv_folder", "read_any_calibration", "write_any_calibration",
           "read_toml_calibration", "write_toml_calibration", "read_opencv_calibration",
           "write_opencv_calibration", "read_qca_calibration", "calibration_format"]

#: Formats by name, with the file names that select them.
CALIBRATION_FORMATS = {
    "json": "calibration.json (volpose)",
    "toml": "*.toml (Pose2Sim, anipose)",
    "opencv": "intri.yml + extri.yml (OpenCV FileStorage, EasyMocap)",
    "qca": "*.qca, *.qca.txt, *.xml (Qualisys QTM)",
}
_WRITABLE = ("json", "toml", "opencv")
#: QTM's sensor units per pixel.
_QCA_SUBPIXELS = 64.0


def calibration_format(path: str | os.PathLike) -> str:
    """The format of a calibration file (a key of :data:`CALIBRATION_FORMATS`), from its name;
    a folder holding ``intri.yml`` is the OpenCV format."""
    p = Path(path)
    name = p.name.lower()
    if p.is_dir():
        if (p / "intri.yml").is_file() or (p / "intri.yaml").is_file():
            return "opencv"
        if (p / "calibration.json").is_file():
            return "json"
    if name.endswith(".json"):
        return "json"
    if name.endswith(".toml"):
        return "toml"
    if name.endswith((".yml", ".yaml")):
        return "opencv"
    if name.endswith((".qca", ".qca.txt", ".xml")):
        return "qca"
    known = "; ".join(CALIBRATION_FORMATS.values())
    raise ValueError(f"{p}: unknown calibration format; give one of {known}")


def read_any_calibration(path: str | os.PathLike, *, fps: float | None = None) -> Calibration:
    """Read a calibration in any of :data:`CALIBRATION_FORMATS` (chosen by the file's name).

    ``fps``: the frame rate, for formats that do not store one (default 30; a
    ``calibration.json`` keeps its own unless ``fps`` is given).
    """
    p = Path(path)
    kind = calibration_format(p)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such calibration file; check the path")
    if kind == "json":
        calib = read_calibration(p / "calibration.json" if p.is_dir() else p)
        return calib if fps is None else Calibration(calib.cameras, fps=fps)
    reader = {"toml": read_toml_calibration, "opencv": read_opencv_calibration,
              "qca": read_qca_calibration}[kind]
    return reader(p, fps=30.0 if fps is None else fps)


def write_any_calibration(path: str | os.PathLike, calibration: Calibration) -> Path:
    """Write ``calibration`` in the format ``path``'s name selects (json, toml or OpenCV YAML:
    ``.../intri.yml``, with ``extri.yml`` beside it); returns the path."""
    p = Path(path)
    kind = calibration_format(p) if not p.is_dir() else "folder"
    if kind not in _WRITABLE:
        raise ValueError(f"{p}: volpose cannot write {CALIBRATION_FORMATS.get(kind, kind)}; "
                         "write calibration.json, a .toml or intri.yml")
    if kind == "json":
        write_calibration(p, calibration)
    elif kind == "toml":
        write_toml_calibration(p, calibration)
    else:
        write_opencv_calibration(p, calibration)
    return p


# --- Pose2Sim / anipose TOML ------------------------------------------------------------------


def _finite(source: Path, camera: str, key: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: camera {camera!r}: {key} is not a list of numbers; fix the "
                         "file") from None
    if arr.size != math.prod(shape):
        raise ValueError(f"{source}: camera {camera!r}: {key} must hold {math.prod(shape)} "
                         f"numbers, got {arr.size}; fix the file")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{source}: camera {camera!r}: {key} has a non-finite value; fix the "
                         "file")
    return arr.reshape(shape)


def _camera(source: Path, name: str, K, dist, R, t, size) -> Camera:
    try:
        return Camera(name=name, K=K, R=R, t=t, width=int(round(size[0])),
                      height=int(round(size[1])), dist=dist)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None


def _calibration(source: Path, cameras: list[Camera], fps: float, none: str) -> Calibration:
    """The cameras read from ``source`` as a :class:`Calibration` (``none``: the message when
    there are none), its errors naming the file."""
    if not cameras:
        raise ValueError(f"{source}: {none}")
    try:
        return Calibration(tuple(cameras), fps=fps)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None


def _rodrigues(vector: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle, radians) -> rotation matrix (Rodrigues' formula)."""
    r = np.asarray(vector, np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    k = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + k
    k /= theta
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def _rodrigues_vector(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> rotation vector, through the unit quaternion (Shepperd's choice of
    the largest component), accurate to rounding at every angle, half a turn included (where
    the textbook ``acos((trace - 1) / 2)`` loses half the digits)."""
    m = np.asarray(R, np.float64)
    t = np.trace(m)
    i = int(np.argmax([t, m[0, 0], m[1, 1], m[2, 2]]))
    if i == 0:
        w = math.sqrt(1.0 + t) / 2.0
        q = np.array([w, (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w),
                      (m[1, 0] - m[0, 1]) / (4 * w)])
    else:
        a = i - 1
        b, c = (a + 1) % 3, (a + 2) % 3
        s = math.sqrt(max(1.0 + m[a, a] - m[b, b] - m[c, c], 0.0)) * 2.0
        q = np.zeros(4)
        q[0] = (m[c, b] - m[b, c]) / s
        q[1 + a] = s / 4.0
        q[1 + b] = (m[a, b] + m[b, a]) / s
        q[1 + c] = (m[a, c] + m[c, a]) / s
    if q[0] < 0:
        q = -q
    v = q[1:]
    sin_half = float(np.linalg.norm(v))
    if sin_half < 1e-300:
        return np.zeros(3)
    return v * (2.0 * math.atan2(sin_half, q[0]) / sin_half)


def read_toml_calibration(path: str | os.PathLike, *, fps: float = 30.0) -> Calibration:
    """A Pose2Sim / anipose TOML calibration: every table with a ``matrix`` is a camera, named by
    its ``name`` key (else the table's name); other tables (``[metadata]``) are ignored."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{p}: not a readable TOML file ({err}); fix the file") from None
    cameras = []
    for key, table in data.items():
        if not isinstance(table, dict) or "matrix" not in table:
            continue
        name = str(table.get("name", key))
        for field in ("size", "distortions", "rotation", "translation"):
            if field not in table:
                raise ValueError(f"{p}: camera {name!r}: no {field!r}; every camera needs size, "
                                 "matrix, distortions, rotation and translation")
        if table.get("fisheye", False):
            raise ValueError(f"{p}: camera {name!r}: fisheye cameras are not supported (volpose "
                             "uses OpenCV's pinhole model with radial-tangential distortion)")
        cameras.append(_camera(
            p, name, _finite(p, name, "matrix", table["matrix"], (3, 3)),
            _finite(p, name, "distortions", table["distortions"],
                    (np.size(table["distortions"]),)),
            _rodrigues(_finite(p, name, "rotation", table["rotation"], (3,))),
            _finite(p, name, "translation", table["translation"], (3,)),
            _finite(p, name, "size", table["size"], (2,))))
    return _calibration(p, cameras, fps, "no camera table (with a 'matrix') in this TOML; is "
                        "it a Pose2Sim or anipose calibration?")


def _toml_list(values) -> str:
    return "[ " + ", ".join(repr(float(v)) for v in np.ravel(values)) + "]"


def write_toml_calibration(path: str | os.PathLike, calibration: Calibration) -> Path:
    """Write ``calibration`` as a Pose2Sim / anipose TOML (atomically); returns the path."""
    lines = []
    for cam in calibration.cameras:
        K = np.asarray(cam.K)
        dist = np.asarray(cam.dist)
        dist = dist[:4] if dist[4] == 0.0 else dist  # Pose2Sim writes k1, k2, p1, p2
        quoted = json.dumps(cam.name)  # a TOML basic string: JSON's escapes
        key = cam.name if re.fullmatch(r"[A-Za-z0-9_-]+", cam.name) else quoted
        lines += [
            f"[{key}]",
            f"name = {quoted}",
            f"size = {_toml_list([cam.width, cam.height])}",
            "matrix = [ " + ", ".join(_toml_list(row) for row in K) + "]",
            f"distortions = {_toml_list(dist)}",
            f"rotation = {_toml_list(_rodrigues_vector(cam.R))}",
            f"translation = {_toml_list(cam.t)}",
            "fisheye = false",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    return atomic_text(path, "\n".join(lines))


# --- OpenCV FileStorage YAML (EasyMocap) ----------------------------------------------------


def _pair(path: Path) -> tuple[Path, Path]:
    """``(intri.yml, extri.yml)`` of a folder or of either file."""
    folder = path if path.is_dir() else path.parent
    for ext in (".yml", ".yaml"):
        intri, extri = folder / f"intri{ext}", folder / f"extri{ext}"
        if intri.is_file() or extri.is_file():
            break
    if not intri.is_file() or not extri.is_file():
        raise FileNotFoundError(f"{folder}: an OpenCV (EasyMocap) calibration is intri.yml and "
                                "extri.yml side by side; one or both are missing")
    return intri, extri


def _node_values(fs, source: Path, key: str, camera: str) -> np.ndarray | None:
    """The numbers of node ``key`` (an ``!!opencv-matrix`` or a plain list), flat; None when
    the file has no such node."""
    node = fs.getNode(key)
    if node.empty():
        return None
    if node.isSeq():
        return np.asarray([node.at(i).real() for i in range(node.size())])
    value = node.mat()
    if value is None:
        raise ValueError(f"{source}: camera {camera!r}: {key} is not a matrix; fix the file")
    return np.ravel(value)


def _node_matrix(fs, source: Path, key: str, camera: str, shape: tuple[int, ...]):
    value = _node_values(fs, source, key, camera)
    if value is None:
        raise ValueError(f"{source}: camera {camera!r}: no {key!r}; fix the file")
    return _finite(source, camera, key, value, shape)


def read_opencv_calibration(path: str | os.PathLike, *, fps: float = 30.0) -> Calibration:
    """An OpenCV FileStorage calibration (EasyMocap's ``intri.yml`` / ``extri.yml``)."""
    import warnings

    import cv2

    intri_path, extri_path = _pair(Path(path))
    intri = cv2.FileStorage(str(intri_path), cv2.FILE_STORAGE_READ)
    extri = cv2.FileStorage(str(extri_path), cv2.FILE_STORAGE_READ)
    try:
        if not intri.isOpened() or not extri.isOpened():
            raise ValueError(f"{intri_path.parent}: intri.yml / extri.yml are not OpenCV "
                             "FileStorage files; fix them")
        names_node = intri.getNode("names")
        if names_node.empty() or not names_node.isSeq():
            raise ValueError(f"{intri_path}: no 'names' list of cameras; fix the file")
        names = [names_node.at(i).string() for i in range(names_node.size())]
        cameras = []
        for name in names:
            K = _node_matrix(intri, intri_path, f"K_{name}", name, (3, 3))
            dist = _node_values(intri, intri_path, f"dist_{name}", name)
            dist = (np.zeros(5) if dist is None
                    else _finite(intri_path, name, f"dist_{name}", dist, (dist.size,)))
            rot = extri.getNode(f"Rot_{name}")
            R = (_finite(extri_path, name, f"Rot_{name}", rot.mat(), (3, 3)) if not rot.empty()
                 else _rodrigues(_node_matrix(extri, extri_path, f"R_{name}", name, (3,))))
            t = _node_matrix(extri, extri_path, f"T_{name}", name, (3,))
            w, h = intri.getNode(f"W_{name}"), intri.getNode(f"H_{name}")
            if w.empty() or h.empty():
                size = (round(2 * K[0, 2]), round(2 * K[1, 2]))
                warnings.warn(f"{intri_path}: camera {name!r} has no W_/H_ image size; assumed "
                              f"{size[0]}x{size[1]} from the principal point", stacklevel=2)
            else:
                size = (w.real(), h.real())
            cameras.append(_camera(intri_path, name, K, dist, R, t, size))
    finally:
        intri.release()
        extri.release()
    return _calibration(intri_path, cameras, fps, "no camera in 'names'")


def opencv_folder(path: str | os.PathLike) -> Path:
    """The folder an OpenCV (EasyMocap) calibration goes to: ``path`` itself, or the folder of
    ``.../intri.yml`` / ``.../extri.yml``; any other ``.yml`` name is refused (the format is
    two files with fixed names)."""
    p = Path(path)
    if p.suffix.lower() not in (".yml", ".yaml"):
        return p
    if p.stem.lower() not in ("intri", "extri"):
        raise ValueError(f"{p}: an OpenCV (EasyMocap) calibration is two files; give "
                         ".../intri.yml (extri.yml is written beside it) or a folder")
    return p.parent


def write_opencv_calibration(path: str | os.PathLike, calibration: Calibration) -> Path:
    """Write ``intri.yml`` and ``extri.yml`` (EasyMocap's layout, plus ``W_`` / ``H_`` image
    sizes) into the folder ``path`` (or beside ``path`` when it names one of them); returns the
    ``intri.yml`` path. Each file is written atomically."""
    import cv2

    from carve.files import atomic_output

    p = Path(path)
    folder = opencv_folder(p)
    names = [cam.name for cam in calibration.cameras]
    bad = [n for n in names if not re.fullmatch(r"[A-Za-z0-9_-]+", n)]
    if bad:
        raise ValueError(f"{p}: camera name(s) {bad} cannot be OpenCV FileStorage keys (K_<name>: "
                         "letters, digits, '_' and '-' only); rename the cameras first")
    out = folder / "intri.yml"
    with atomic_output(out) as tmp_i, atomic_output(folder / "extri.yml") as tmp_e:
        intri = cv2.FileStorage(str(tmp_i), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        extri = cv2.FileStorage(str(tmp_e), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        for fs in (intri, extri):  # names quoted, so that "01" stays a string
            fs.startWriteStruct("names", cv2.FILE_NODE_SEQ)
            for name in names:
                fs.write("", name)
            fs.endWriteStruct()
        for cam in calibration.cameras:
            intri.write(f"K_{cam.name}", np.asarray(cam.K))
            intri.write(f"dist_{cam.name}", np.asarray(cam.dist).reshape(1, 5))
            intri.write(f"W_{cam.name}", int(cam.width))
            intri.write(f"H_{cam.name}", int(cam.height))
            extri.write(f"R_{cam.name}", _rodrigues_vector(cam.R).reshape(3, 1))
            extri.write(f"Rot_{cam.name}", np.asarray(cam.R))
            extri.write(f"T_{cam.name}", np.asarray(cam.t).reshape(3, 1))
        intri.release()
        extri.release()
    return out


# --- Qualisys QCA XML -------------------------------------------------------------------------


def _attr(source: Path, element, key: str, camera: str) -> float:
    try:
        value = float(element.attrib[key])
    except KeyError:
        raise ValueError(f"{source}: camera {camera!r}: <{element.tag}> has no {key!r}; fix the "
                         "file") from None
    except ValueError:
        raise ValueError(f"{source}: camera {camera!r}: {key}={element.attrib[key]!r} is not a "
                         "number; fix the file") from None
    if not math.isfinite(value):
        raise ValueError(f"{source}: camera {camera!r}: {key} is not finite; fix the file")
    return value


def read_qca_calibration(path: str | os.PathLike, *, fps: float = 30.0) -> Calibration:
    """A Qualisys QTM calibration (QCA XML); cameras are named by their ``serial``.

    Conversions (see the module docstring): ``R = diag(1, -1, -1) M`` with ``M`` the
    ``transform``'s ``r11 .. r33`` read row by row, ``t = -R c`` with ``c`` its ``x, y, z``
    (mm -> m); ``fx, fy, cx, cy`` and the distortions ``radialDistortion1..3``,
    ``tangentalDistortion1..2`` divided by 64, the principal point relative to ``fov_video``'s
    top-left, and the image size that of ``fov_video``.
    """
    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except (ET.ParseError, UnicodeDecodeError) as err:
        raise ValueError(f"{p}: not a readable QCA XML file ({err}); fix the file") from None
    cameras = []
    for element in root.iter("camera"):
        name = element.attrib.get("serial") or f"cam{len(cameras) + 1:02d}"
        if element.attrib.get("active", "1") == "0":
            continue
        if element.attrib.get("viewrotation", "0") not in ("0", ""):
            raise ValueError(f"{p}: camera {name!r}: viewrotation="
                             f"{element.attrib['viewrotation']} is not supported; export the "
                             "calibration with the camera view unrotated")
        parts = {tag: element.find(tag) for tag in ("transform", "intrinsic", "fov_video")}
        for tag, part in parts.items():
            if part is None:
                raise ValueError(f"{p}: camera {name!r}: no <{tag}>; fix the file")
        tr, intr, fov = parts["transform"], parts["intrinsic"], parts["fov_video"]
        M = np.array([[_attr(p, tr, f"r{i}{j}", name) for j in (1, 2, 3)] for i in (1, 2, 3)])
        centre = np.array([_attr(p, tr, k, name) for k in "xyz"]) / 1000.0
        R = np.diag([1.0, -1.0, -1.0]) @ M
        # Printed rotations are not exactly orthonormal: the nearest rotation (SVD).
        u, _, vt = np.linalg.svd(R)
        R = u @ vt
        left, top = _attr(p, fov, "left", name), _attr(p, fov, "top", name)
        width = _attr(p, fov, "right", name) - left + 1
        height = _attr(p, fov, "bottom", name) - top + 1
        s = _QCA_SUBPIXELS
        K = np.array([[_attr(p, intr, "focalLengthU", name) / s, 0.0,
                       _attr(p, intr, "centerPointU", name) / s - left],
                      [0.0, _attr(p, intr, "focalLengthV", name) / s,
                       _attr(p, intr, "centerPointV", name) / s - top],
                      [0.0, 0.0, 1.0]])
        k = [_attr(p, intr, f"radialDistortion{i}", name) / s for i in (1, 2, 3)]
        tang = [_attr(p, intr, f"tangentalDistortion{i}", name) / s for i in (1, 2)]
        cameras.append(_camera(p, name, K, [k[0], k[1], tang[0], tang[1], k[2]], R,
                               -R @ centre, (width, height)))
    return _calibration(p, cameras, fps, "no active <camera> in this file; is it a Qualisys QCA "
                        "calibration?")
