"""The demo's figures (the seed's Figures 3 and 4), built with matplotlib's Agg canvas.

- :func:`latent_figure`: the learned training trajectory in the latent space (first three
  dimensions), the raw back-mapped inputs of a test sequence (each frame's descriptor, turned
  into the body frame and mapped to the latent space by the back-mapping GP alone, no dynamics)
  and the tracked estimates (the particle filter's weighted means): the seed's Figure 4;
- :func:`skeleton_strip_figure`: a strip of frames of one camera's silhouettes with the estimated
  skeleton (red) and the ground truth (green) projected into them: the seed's Figure 3;
- :func:`save_figure`: write any of them atomically (PNG, PDF or SVG by the suffix).

The per-joint error bars are :func:`tracker.plots.plot_per_joint`.

Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas, never ``pyplot``: no
global figure state, safe in tests and threads; a notebook shows them with ``display(fig)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from carve.cameras import Camera, project
from tracker.output import atomic_output

__all__ = ["latent_figure", "skeleton_strip_figure", "save_figure", "strip_frames"]

_DPI = 110
_ESTIMATE_COLOUR = "tab:red"
_TRUTH_COLOUR = "tab:green"


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` to ``path`` atomically (format from the suffix: png, pdf, svg).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path-like
        Its folder must exist.

    Returns
    -------
    Path
    """
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=_DPI, format=path.suffix.lstrip(".").lower() or "png")
    return path


def _segments(lengths: Sequence[int], n: int) -> list[tuple[int, int]]:
    bounds = np.concatenate([[0], np.cumsum(np.asarray(lengths, dtype=int))])
    if bounds[-1] != n:
        raise ValueError(f"latent_figure: training sequence lengths {list(lengths)} add up to "
                         f"{bounds[-1]}, but the training latent has {n} points")
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def latent_figure(training: np.ndarray, backmapped: np.ndarray, tracked: np.ndarray, *,
                  training_lengths: Sequence[int] | None = None,
                  backmapped_valid: np.ndarray | None = None,
                  tracked_valid: np.ndarray | None = None, title: str = "") -> Figure:
    """The seed's Figure 4: training trajectory, raw back-mapped inputs, tracked estimates.

    Parameters
    ----------
    training : (n_train, q) float
        The learned latent points of the training frames (``model.gpdm.latent``).
    backmapped : (n_frames, q) float
        The test frames' descriptors mapped to the latent space by the back-mapping alone.
    tracked : (n_frames, q) float
        The tracker's latent estimates (``PoseEstimates.latent``).
    training_lengths : sequence of int, optional
        Lengths of the training sequences (drawn as separate lines); default one sequence.
    backmapped_valid, tracked_valid : (n_frames,) bool, optional
        Frames to draw (default all): frames without a hull or an estimate are left out.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
        Left: the first three latent dimensions in 3D; right: dimensions 1 and 2.
    """
    training = np.asarray(training, dtype=np.float64)
    backmapped = np.asarray(backmapped, dtype=np.float64)
    tracked = np.asarray(tracked, dtype=np.float64)
    for name, arr in (("training", training), ("backmapped", backmapped), ("tracked", tracked)):
        if arr.ndim != 2 or arr.shape[1] < 2:
            raise ValueError(f"latent_figure: {name} must be (n, q) with q >= 2, got {arr.shape}")
    if not training.shape[1] == backmapped.shape[1] == tracked.shape[1]:
        raise ValueError("latent_figure: training, backmapped and tracked must have the same "
                         f"latent dimension, got {training.shape[1]}, {backmapped.shape[1]}, "
                         f"{tracked.shape[1]}")
    bm_ok = (np.ones(len(backmapped), bool) if backmapped_valid is None
             else np.asarray(backmapped_valid, bool))
    tr_ok = (np.ones(len(tracked), bool) if tracked_valid is None
             else np.asarray(tracked_valid, bool))
    segments = _segments(training_lengths or [len(training)], len(training))
    three = training.shape[1] >= 3
    fig = _figure(11.0, 4.8)
    panels = []
    if three:
        ax3 = fig.add_subplot(1, 2, 1, projection="3d")
        panels.append((ax3, slice(0, 3)))
    ax2 = fig.add_subplot(1, 2, 2 if three else 1)
    panels.append((ax2, slice(0, 2)))
    for ax, dims in panels:
        for k, (a, b) in enumerate(segments):
            ax.plot(*training[a:b, dims].T, color="0.55", lw=1.0,
                    label="learned training trajectory" if k == 0 else None)
        ax.plot(*backmapped[bm_ok][:, dims].T, ".", color="tab:blue", ms=3.5, alpha=0.7,
                label="raw back-mapped inputs (no dynamics)")
        # NaN breaks the tracked line at frames without an estimate.
        line = np.where(tr_ok[:, None], tracked, np.nan)
        ax.plot(*line[:, dims].T, color=_ESTIMATE_COLOUR, lw=1.4, label="tracked estimates")
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
    if three:
        ax3.set_zlabel("x3")
        ax3.set_title("latent dimensions 1-3")
        ax3.tick_params(labelsize=7)  # three crowded axes
    ax2.set_title("latent dimensions 1-2")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def strip_frames(has_estimate: np.ndarray, n: int = 6) -> np.ndarray:
    """``n`` frames spread evenly over the frames that have an estimate (fewer if there are
    fewer such frames).

    Parameters
    ----------
    has_estimate : (n_frames,) bool
    n : int

    Returns
    -------
    (m,) int
    """
    frames = np.flatnonzero(np.asarray(has_estimate, bool))
    if frames.size == 0:
        return frames
    pick = np.unique(np.round(np.linspace(0, frames.size - 1, min(n, frames.size))).astype(int))
    return frames[pick]


def _bones(parents: Sequence[int]) -> list[tuple[int, int]]:
    return [(p, j) for j, p in enumerate(parents) if p >= 0]


def skeleton_strip_figure(silhouettes: np.ndarray, camera: Camera, frames: Sequence[int],
                          estimate_positions: np.ndarray, truth_positions: np.ndarray,
                          parents: Sequence[int], *, truth_parents: Sequence[int] | None = None,
                          title: str = "", margin: float = 0.12) -> Figure:
    """The seed's Figure 3: estimated (red) and true (green) skeletons over one camera's masks.

    Parameters
    ----------
    silhouettes : (n_shown, H, W) bool
        The camera's silhouette of each frame shown (``capture.read_frame(i)[view]``).
    camera : carve.cameras.Camera
        The camera that saw them (the capture's calibration).
    frames : sequence of int
        The capture frame index of each silhouette (panel titles).
    estimate_positions, truth_positions : (n_shown, n_joints, 3) float
        World joint positions (metres, ``mocap.forward_kinematics(...).positions``) of the
        estimate and of the ground truth at those frames.
    parents : sequence of int
        Parent of each estimated joint (-1 for the root), ``Kinematics.parents``.
    truth_parents : sequence of int, optional
        Parents of the truth's joints (default ``parents``).
    title : str
    margin : float
        Crop around the silhouette and both skeletons, as a fraction of their extent.

    Returns
    -------
    matplotlib.figure.Figure
    """
    silhouettes = np.asarray(silhouettes, dtype=bool)
    est = np.asarray(estimate_positions, dtype=np.float64)
    tru = np.asarray(truth_positions, dtype=np.float64)
    frames = list(frames)
    n = len(frames)
    if n == 0:
        raise ValueError("skeleton_strip_figure: no frames to show (no frame has an estimate)")
    if silhouettes.ndim != 3 or silhouettes.shape[0] != n or est.shape[0] != n \
            or tru.shape[0] != n:
        raise ValueError(f"skeleton_strip_figure: expected {n} silhouettes (n, H, W) and {n} "
                         f"frames of positions, got {silhouettes.shape}, {est.shape}, "
                         f"{tru.shape}")
    est_px = project(camera, est)[0]
    tru_px = project(camera, tru)[0]
    fig = _figure(2.2 * n, 3.4)
    axes = [fig.add_subplot(1, n, k + 1) for k in range(n)]
    for k, ax in enumerate(axes):
        sil = silhouettes[k]
        ax.imshow(sil, cmap="gray_r", vmin=0, vmax=2.5, interpolation="nearest")
        for px, bones, colour in ((tru_px[k], _bones(truth_parents or parents), _TRUTH_COLOUR),
                                  (est_px[k], _bones(parents), _ESTIMATE_COLOUR)):
            for a, b in bones:
                ax.plot(px[[a, b], 0], px[[a, b], 1], color=colour, lw=1.6,
                        solid_capstyle="round")
        rows, cols = np.nonzero(sil)
        pts = np.concatenate([est_px[k], tru_px[k]])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        us = np.concatenate([cols, pts[:, 0]]) if cols.size else pts[:, 0]
        vs = np.concatenate([rows, pts[:, 1]]) if rows.size else pts[:, 1]
        if us.size:
            pad = margin * max(np.ptp(us), np.ptp(vs), 10.0)
            ax.set_xlim(max(us.min() - pad, 0), min(us.max() + pad, sil.shape[1] - 1))
            ax.set_ylim(min(vs.max() + pad, sil.shape[0] - 1), max(vs.min() - pad, 0))
        ax.set_title(f"frame {frames[k]}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].plot([], [], color=_ESTIMATE_COLOUR, label="estimate")
    axes[0].plot([], [], color=_TRUTH_COLOUR, label="ground truth")
    axes[0].legend(loc="lower left", fontsize=7)
    fig.suptitle(title or f"camera {camera.name}: estimated (red) and true (green) skeletons")
    return fig
