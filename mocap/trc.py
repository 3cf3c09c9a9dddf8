"""Joint (or marker) positions over time as TRC and C3D, the files biomechanics tools read.

TRC is the tab-separated text of OpenSim and Pose2Sim: a ``PathFileType 4 (X/Y/Z)`` line, the
``DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame
OrigNumFrames`` header and its values, the ``Frame# Time <name> ...`` line with
``X1 Y1 Z1 X2 ...`` under it, then one row per frame (frames numbered from 1, time in
seconds). C3D is the binary motion-capture standard, written with the ``c3d`` package (the
optional extra ``volpose[c3d]``). Both are written in millimetres, in the frame of the
positions given (volpose's world: z up); the readers return metres.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np

from ._io import atomic_write_text, format_error, read_text

__all__ = ["write_trc", "read_trc", "write_c3d", "read_c3d", "require_c3d"]

_MM = 1000.0


def _check(names, positions, fps: float) -> tuple[list[str], np.ndarray, float]:
    names = [str(n) for n in names]
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
        raise ValueError(f"positions must be (n_frames, {len(names)}, 3) for {len(names)} "
                         f"names, got {pos.shape}")
    if len(set(names)) != len(names) or any(not n or any(c.isspace() for c in n)
                                            for n in names):
        raise ValueError("names must be unique, non-empty and without spaces")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive and finite, got {fps!r}")
    return names, pos, float(fps)


def write_trc(path: str | os.PathLike, names, positions: np.ndarray, *, fps: float) -> Path:
    """Write positions ``(n_frames, n_names, 3)`` in metres as a TRC file in millimetres
    (atomically); a non-finite position is written as an empty cell, as OpenSim expects for a
    missing marker."""
    names, pos, fps = _check(names, positions, fps)
    path = Path(path)
    n, m = pos.shape[:2]
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
        "OrigDataStartFrame\tOrigNumFrames",
        f"{fps:g}\t{fps:g}\t{n}\t{m}\tmm\t{fps:g}\t1\t{n}",
        "Frame#\tTime\t" + "\t".join(f"{name}\t\t" for name in names).rstrip("\t"),
        "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, m + 1)),
        "",
    ]
    mm = pos * _MM
    for i in range(n):
        cells = ["" if not np.isfinite(v) else f"{v:.6f}" for v in mm[i].ravel()]
        lines.append(f"{i + 1}\t{i / fps:.6f}\t" + "\t".join(cells))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def read_trc(path: str | os.PathLike) -> tuple[list[str], np.ndarray, float]:
    """``(names, positions (n_frames, n_names, 3) metres, fps)`` of a TRC file (units m, mm or
    cm; an empty cell reads as NaN)."""
    path = Path(path)
    rows = read_text(path, "TRC").splitlines()
    if len(rows) < 5 or not rows[0].startswith("PathFileType"):
        raise format_error(path, "line 1", "not a TRC file (no PathFileType line)",
                           "give a .trc file written by OpenSim, Pose2Sim or volpose")
    keys, values = rows[1].split("\t"), rows[2].split("\t")
    header = dict(zip(keys, values, strict=False))
    try:
        fps = float(header["DataRate"])
        n_markers = int(header["NumMarkers"])
        scale = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}[header.get("Units", "mm").strip()]
    except (KeyError, ValueError) as err:
        raise format_error(path, "lines 2-3", f"bad TRC header ({err})",
                           "check DataRate, NumMarkers and Units") from None
    names = [c for c in rows[3].split("\t")[2:] if c.strip()]
    if len(names) != n_markers:
        raise format_error(path, "line 4", f"{len(names)} names for NumMarkers {n_markers}",
                           "fix the header")
    frames = []
    for lineno, row in enumerate(rows[5:], start=6):
        if not row.strip():
            continue
        cells = row.split("\t")[2:2 + 3 * n_markers]
        cells += [""] * (3 * n_markers - len(cells))
        try:
            frames.append([float(c) if c.strip() else math.nan for c in cells])
        except ValueError:
            raise format_error(path, f"line {lineno}", "a cell is not a number",
                               "fix the row") from None
    pos = np.asarray(frames, dtype=np.float64).reshape(-1, n_markers, 3) * scale
    return names, pos, fps


def require_c3d():
    """The `c3d` package, or a one-line error saying how to install it."""
    try:
        import c3d
    except ImportError:
        raise ValueError("writing or reading C3D needs the c3d package: pip install "
                         "'volpose[c3d]' (or pip install c3d)") from None
    return c3d


def write_c3d(path: str | os.PathLike, names, positions: np.ndarray, *, fps: float) -> Path:
    """Write positions ``(n_frames, n_names, 3)`` in metres as a C3D file in millimetres
    (atomically); a non-finite position is marked invalid (residual -1)."""
    from carve.files import atomic_output

    c3d = require_c3d()
    names, pos, fps = _check(names, positions, fps)
    writer = c3d.Writer(point_rate=fps, point_units="mm  ")
    writer.set_point_labels(names)
    frames = []
    for frame in pos * _MM:
        ok = np.all(np.isfinite(frame), axis=1)
        points = np.zeros((len(names), 5), np.float32)
        points[ok, :3] = frame[ok]
        points[~ok, 3] = -1.0  # residual -1: no point in this frame
        frames.append((points, np.zeros((0, 0), np.float32)))
    writer.add_frames(frames)
    path = Path(path)
    with atomic_output(path) as tmp, open(tmp, "wb") as fh, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No analog data found")  # positions only
        writer.write(fh)
    return path


def read_c3d(path: str | os.PathLike) -> tuple[list[str], np.ndarray, float]:
    """``(names, positions (n_frames, n_points, 3) metres, fps)`` of a C3D file; invalid
    points (negative residual) read as NaN."""
    c3d = require_c3d()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such C3D file; check the path")
    with open(path, "rb") as fh, warnings.catch_warnings():
        # A positions-only file has no analog channels, which the reader warns about.
        warnings.filterwarnings("ignore", message="No analog data found")
        try:
            reader = c3d.Reader(fh)
        except (ValueError, AssertionError, OSError) as err:
            raise format_error(path, "header", f"not a readable C3D file ({err})",
                               "give a .c3d file") from None
        units = reader.get("POINT:UNITS")
        unit = units.string_value.strip() if units is not None else "mm"
        scale = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}.get(unit, 1e-3)
        names = [str(n).strip() for n in reader.point_labels]
        frames = []
        for _, points, _ in reader.read_frames():
            xyz = np.asarray(points[:, :3], np.float64) * scale
            xyz[points[:, 3] < 0] = np.nan
            frames.append(xyz)
        fps = float(reader.point_rate)
    return names, np.asarray(frames).reshape(-1, len(names), 3), fps
