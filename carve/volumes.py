"""Carved volumes on disk: ``volumes/<frame, 6 digits>.npz`` (docs/formats.md).

Each file holds ``occupancy (nx, ny, nz) bool`` and ``grid_to_world (4, 4) float64`` (voxel
index ``(i, j, k, 1)`` -> centre in metres) plus ``voxel`` (m). Writes are atomic
(:func:`carve.files.atomic_output`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from carve.files import atomic_output
from carve.grid import VoxelGrid

if TYPE_CHECKING:
    from carve.hull import CarvingParams

__all__ = ["volume_path", "write_volume", "read_volume"]


def volume_path(folder: str | os.PathLike, frame: int) -> Path:
    """``folder / f"{frame:06d}.npz"``."""
    if int(frame) < 0:
        raise ValueError(f"frame index must be >= 0, got {frame}")
    return Path(folder) / f"{int(frame):06d}.npz"


def write_volume(path: str | os.PathLike, grid: VoxelGrid) -> Path:
    """Write ``grid`` to ``path`` (.npz, compressed) atomically; creates the parent folder."""
    path = Path(path)
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        # A file object: np.savez_compressed would append ".npz" to a name without it.
        np.savez_compressed(f, occupancy=grid.occupancy, grid_to_world=grid.grid_to_world,
                            voxel=np.float64(grid.voxel))
    return path


def read_volume(path: str | os.PathLike) -> VoxelGrid:
    """Read a volume file; ``voxel`` defaults to the scale of ``grid_to_world`` if absent."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such volume file; run `volpose carve` first")
    try:
        with np.load(path) as data:
            occ = np.asarray(data["occupancy"])
            m = np.asarray(data["grid_to_world"], dtype=np.float64)
            voxel = float(data["voxel"]) if "voxel" in data.files else float(m[0, 0])
    except (KeyError, ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a volume file (occupancy + grid_to_world): {exc}") from exc
    try:
        return VoxelGrid(occ.astype(bool) if occ.dtype != np.bool_ else occ, m, voxel)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def carve_capture(
    capture,
    out: str | os.PathLike,
    *,
    carving: CarvingParams | None = None,
    box=None,
    preview: str | os.PathLike | None = None,
    preview_colours: Callable[[VoxelGrid], tuple[np.ndarray, str]] | None = None,
    mesh: str | os.PathLike | None = None,
    mesh_format: str = "ply",
    batch: int = 8,
    progress: bool = True,
) -> dict:
    """Carve every frame of a capture into ``out/<frame>.npz``.

    Parameters
    ----------
    capture : carve.capture.Capture or path-like
    out : path-like
        The volumes folder (created).
    carving : carve.hull.CarvingParams, optional
        How to carve: voxel, ``max_missing``, ``min_views`` (default ``CarvingParams()``).
    box : (6,) float, optional
        As :func:`carve.hull.build_tables`.
    preview : path-like, optional
        A PNG of the first non-empty frame's surface voxels (:mod:`carve.preview`).
    preview_colours : callable, optional
        ``grid -> (colours (n_surface, 3), legend)`` for the preview (e.g.
        :func:`descriptor.cylindrical.bin_colours`); default: coloured by height.
    mesh : path-like, optional
        Also write each hull as a mesh, ``mesh/<frame>.<mesh_format>`` (:mod:`carve.mesh`).
    mesh_format : {"ply", "glb", "obj", "stl"}
    batch : int
        Frames per jitted call.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    dict
        ``n_frames``, ``n_empty``, ``shape``, ``box``, ``table_mib``, ``occupied`` (per-frame
        counts).
    """
    from tqdm import tqdm

    from carve.capture import open_capture
    from carve.hull import build_tables, carve_batch

    if not hasattr(capture, "iter_frames"):
        capture = open_capture(capture)
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    if preview is not None and Path(preview).suffix.lower() != ".png":
        raise ValueError(f"{preview}: the preview must be a .png file")
    from carve.mesh import MESH_FORMATS, write_mesh

    if mesh_format not in MESH_FORMATS:
        raise ValueError(f"mesh format {mesh_format!r} is not one of {', '.join(MESH_FORMATS)}")
    tables = build_tables(capture.cameras, box=box, params=carving)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    occupied = []
    shown = None

    def flush(indices, frames):
        nonlocal shown
        for i, grid in zip(indices, carve_batch(np.stack(frames), tables), strict=False):
            write_volume(volume_path(out, i), grid)
            if mesh is not None:
                write_mesh(grid, volume_path(mesh, i).with_suffix(f".{mesh_format}"))
            occupied.append(grid.n_occupied)
            if shown is None and not grid.is_empty:
                shown = grid

    indices, frames = [], []
    for i, frame in tqdm(capture.iter_frames(), total=capture.n_frames, desc="carve",
                         unit="frame", disable=not progress):
        indices.append(i)
        frames.append(frame)
        if len(frames) == batch:
            flush(indices, frames)
            indices, frames = [], []
    if frames:
        flush(indices, frames)
    if preview is not None:
        from carve.preview import write_preview

        if shown is None:
            shown = carve_batch(np.zeros((1, tables.n_views, *tables.image_shape), bool),
                                tables)[0]
        colours, legend = (None, None) if preview_colours is None else preview_colours(shown)
        write_preview(shown, preview, colours=colours, legend=legend)
    return {
        "n_frames": len(occupied),
        "n_empty": int(sum(n == 0 for n in occupied)),
        "shape": tables.spec.shape,
        "box": tables.spec.box,
        "table_mib": tables.nbytes / 2**20,
        "occupied": occupied,
    }
