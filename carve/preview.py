"""A picture of a carved hull for a person to check: surface voxels from three viewpoints.

Each surface voxel (:func:`carve.grid.surface_voxels`) is a dot, seen from the front (x-z),
the side (y-z) and above (x-y), far dots drawn first so the near surface is on top. The dots
are coloured by height unless the caller gives a colour per surface voxel (for the descriptor's
bins: :func:`descriptor.cylindrical.bin_colours`), so this module needs nothing above
:mod:`carve`. It draws on its own :class:`matplotlib.figure.Figure` (no pyplot, no backend
change: a notebook's inline plots are left alone) and writes the PNG atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from carve.files import atomic_output
from carve.grid import VoxelGrid, surface_voxels

__all__ = ["write_preview"]

_VIEWS = (("front (x, z)", 0, 2), ("side (y, z)", 1, 2), ("top (x, y)", 0, 1))


def _height_colours(points: np.ndarray) -> np.ndarray:
    """(n, 3) RGB in [0, 1]: the viridis colour of each point's height within the hull."""
    from matplotlib import colormaps

    if len(points) == 0:
        return np.zeros((0, 3))
    z = points[:, 2]
    span = z.max() - z.min()
    t = (z - z.min()) / span if span > 0 else np.zeros_like(z)
    return colormaps["viridis"](t)[:, :3]


def write_preview(grid: VoxelGrid, path: str | os.PathLike, *,
                  colours: np.ndarray | None = None, legend: str | None = None,
                  title: str | None = None) -> Path:
    """Draw ``grid``'s surface voxels into the PNG ``path`` (atomically).

    Parameters
    ----------
    grid : VoxelGrid
    path : path-like
        A ``.png`` file; its folder must exist.
    colours : (n_surface, 3) float in [0, 1], optional
        RGB of each surface voxel, in the order of :func:`carve.grid.surface_voxels`; default:
        by height.
    legend : str, optional
        What the colours mean, for the default title (default ``"colour = height"``).
    title : str, optional
        The whole title instead of the default (voxel counts, voxel edge and ``legend``).

    Returns
    -------
    Path
    """
    from matplotlib.figure import Figure

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: the preview must be a .png file")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such folder for the preview; create it")
    indices = surface_voxels(grid)
    m = grid.grid_to_world
    pts = indices.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    if colours is None:
        colours = _height_colours(pts)
        legend = "colour = height" if legend is None else legend
    colours = np.asarray(colours, dtype=np.float64)
    if colours.shape != (len(pts), 3):
        raise ValueError(f"colours must be (n_surface, 3) = ({len(pts)}, 3) RGB, got shape "
                         f"{colours.shape}")
    fig = Figure(figsize=(12, 4.5), dpi=100)
    for n, (name, a, b) in enumerate(_VIEWS):
        ax = fig.add_subplot(1, 3, n + 1)
        if len(pts):
            # Draw far points first so the near surface is on top.
            depth_axis = ({0, 1, 2} - {a, b}).pop()
            order = np.argsort(pts[:, depth_axis] * (-1 if depth_axis == 1 else 1))
            ax.scatter(pts[order, a], pts[order, b], s=2, c=colours[order], linewidths=0)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
    default = (f"{grid.n_occupied} occupied voxels, {len(pts)} on the surface, "
               f"{grid.voxel * 100:g} cm" + (f"; {legend}" if legend else ""))
    fig.suptitle(title or default)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
