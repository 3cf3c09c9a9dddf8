"""A picture of a carved hull for a person to check: surface voxels from three viewpoints.

Each surface voxel is a dot coloured by its descriptor bin (azimuth bin as the hue, height bin
as alternating light and dark), seen from the front (x-z), the side (y-z) and above (x-y).
Drawn with matplotlib's Agg backend and written atomically.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from carve.grid import VoxelGrid

__all__ = ["write_preview"]


def write_preview(grid: VoxelGrid, path: str | os.PathLike, *, params=None,
                  title: str | None = None) -> Path:
    """Draw ``grid``'s surface voxels into the PNG ``path`` (atomically).

    Parameters
    ----------
    grid : VoxelGrid
    path : path-like
        A ``.png`` file; its folder must exist.
    params : descriptor.DescriptorParams, optional
        The bins to colour by (default 5 x 16 x 2).
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from descriptor.cylindrical import DescriptorParams, voxel_bins

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: the preview must be a .png file")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such folder for the preview; create it")
    params = DescriptorParams() if params is None else params
    indices, bins = voxel_bins(grid, params)
    m = grid.grid_to_world
    pts = indices.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    fig = Figure(figsize=(12, 4.5), dpi=100)
    views = (("front (x, z)", 0, 2), ("side (y, z)", 1, 2), ("top (x, y)", 0, 1))
    hue = bins[:, 1] / max(params.na - 1, 1)
    shade = 0.55 + 0.45 * (bins[:, 0] % 2)
    import matplotlib.cm as cm

    colours = cm.hsv(hue)[:, :3] * shade[:, None] if len(bins) else np.zeros((0, 3))
    for n, (name, a, b) in enumerate(views):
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
    n_occ = grid.n_occupied
    fig.suptitle(title or f"{n_occ} occupied voxels, {len(pts)} on the surface, "
                 f"{grid.voxel * 100:g} cm; colour = descriptor azimuth bin, shade = height bin")
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
