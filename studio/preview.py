"""A quick look at a frame: every view's silhouette in one PNG.

Drawn on its own :class:`matplotlib.figure.Figure` with an Agg canvas (no pyplot, no display,
no change to matplotlib's backend) and written atomically (:func:`carve.files.atomic_output`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from carve.files import atomic_output

__all__ = ["write_preview"]


def write_preview(
    path: str | os.PathLike,
    silhouettes: np.ndarray,
    names: Sequence[str],
    *,
    title: str = "",
    columns: int = 4,
) -> Path:
    """Draw the silhouettes of one frame in a grid (2 x 4 for 8 views) and save it atomically.

    Parameters
    ----------
    path : path-like
        PNG to write (its folder must exist).
    silhouettes : (n_views, height, width) bool
    names : sequence of str
        Camera names, one per view (the panel titles).
    title : str
        Figure title.
    columns : int
        Panels per row.

    Returns
    -------
    Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    silhouettes = np.asarray(silhouettes, dtype=bool)
    if silhouettes.ndim != 3 or len(names) != len(silhouettes):
        raise ValueError(
            f"preview needs (n_views, height, width) silhouettes and one name per view, got "
            f"{silhouettes.shape} and {len(names)} names"
        )
    if path.suffix.lower() != ".png":
        raise ValueError(f"preview {path}: the preview is a PNG; give a file name ending in .png")
    n = len(names)
    cols = min(columns, n)
    rows = -(-n // cols)
    height, width = silhouettes.shape[1:]
    fig = Figure(figsize=(3.2 * cols, rows * (3.2 * height / width + 0.45) + 0.5))
    FigureCanvasAgg(fig)
    for v in range(n):
        ax = fig.add_subplot(rows, cols, v + 1)
        ax.imshow(silhouettes[v], cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.set_title(str(names[v]), fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path
