"""A quick look at a frame: every view's silhouette in one PNG (matplotlib, Agg, no display)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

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
        PNG to write (its folder must exist); written under a temporary name, then renamed.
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
    if not path.parent.is_dir():
        raise FileNotFoundError(f"preview {path}: folder {path.parent} does not exist; create it")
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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=100)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
