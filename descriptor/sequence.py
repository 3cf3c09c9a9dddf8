"""Descriptor sequences of whole captures, written as one ``.npz`` (``volpose describe``).

The file holds ``descriptors (n_frames, n_features) float32``, ``empty (n_frames,) bool``,
``centroids (n_frames, 3) float64`` (NaN for empty frames), ``n_surface (n_frames,) int64``,
``bins (3,) int64`` = ``(nz, na, nr)``, ``voxel`` (m) and ``box (6,)`` (m).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from descriptor.cylindrical import DescriptorParams, describe

__all__ = ["describe_capture", "write_descriptors", "read_descriptors"]


def describe_capture(
    capture,
    *,
    params: DescriptorParams | None = None,
    voxel: float = 0.02,
    box=None,
    max_missing: int = 0,
    batch: int = 8,
    progress: bool = True,
) -> dict[str, np.ndarray]:
    """Carve and describe every frame of a capture.

    Returns
    -------
    dict of arrays, the contents of the descriptor file (see the module docstring).
    """
    from tqdm import tqdm

    from carve.capture import open_capture
    from carve.hull import build_tables, carve_batch

    params = DescriptorParams() if params is None else params
    if not hasattr(capture, "iter_frames"):
        capture = open_capture(capture)
    tables = build_tables(capture.cameras, box=box, voxel=voxel)
    rows = []

    def flush(frames):
        for grid in carve_batch(np.stack(frames), tables, max_missing=max_missing):
            rows.append(describe(grid, params))

    frames = []
    for _, frame in tqdm(capture.iter_frames(), total=capture.n_frames, desc="describe",
                         unit="frame", disable=not progress):
        frames.append(frame)
        if len(frames) == batch:
            flush(frames)
            frames = []
    if frames:
        flush(frames)
    return {
        "descriptors": np.stack([d.features for d in rows]).astype(np.float32)
        if rows else np.zeros((0, params.n_features), np.float32),
        "empty": np.array([d.empty for d in rows], dtype=bool),
        "centroids": np.stack([d.centroid for d in rows]) if rows else np.zeros((0, 3)),
        "n_surface": np.array([d.n_surface for d in rows], dtype=np.int64),
        "bins": np.array(params.bins, dtype=np.int64),
        "voxel": np.float64(voxel),
        "box": np.array(tables.spec.box, dtype=np.float64),
    }


def write_descriptors(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write a descriptor file atomically (temporary name, then ``os.replace``)."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise ValueError(f"{path}: the descriptor file must end in .npz")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such folder; create it first")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz.tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_descriptors(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a descriptor file written by :func:`write_descriptors`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such descriptor file; run `volpose describe`")
    with np.load(path) as data:
        out = {k: data[k] for k in data.files}
    if "descriptors" not in out:
        raise ValueError(f"{path}: not a descriptor file (no 'descriptors' array)")
    return out
