"""Figures of an :class:`tracker.evaluation.Evaluation` (matplotlib, Agg, written atomically).

- :func:`plot_error_over_time`: RMS joint-angle error (degrees) and MPJPE (mm) per frame;
- :func:`plot_per_joint`: per-joint bars of the RMS joint-angle and geodesic errors;
- :func:`plot_heading`: estimated and true heading over time, and their difference;
- :func:`write_plots`: all three into a folder.

Figures are built on :class:`matplotlib.figure.Figure` with an Agg canvas, never through
``pyplot``: no global figure state, no interactive backend, safe in threads and in tests.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tracker.evaluation import Evaluation
from tracker.metrics import wrap_degrees
from tracker.output import atomic_output

__all__ = ["plot_error_over_time", "plot_per_joint", "plot_heading", "write_plots", "PLOT_NAMES"]

#: File names :func:`write_plots` uses.
PLOT_NAMES: tuple[str, ...] = ("error_over_time.png", "per_joint.png", "heading.png")

_DPI = 110


def _figure(width: float, height: float, rows: int = 1) -> tuple[Figure, list]:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(rows, 1, r + 1) for r in range(rows)]
    return fig, axes


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=_DPI, format=path.suffix.lstrip(".").lower() or "png")
    return path


def _seconds(evaluation: Evaluation) -> np.ndarray:
    return np.arange(evaluation.n_frames) / evaluation.fps


def plot_error_over_time(evaluation: Evaluation, path: str | os.PathLike) -> Path:
    """RMS joint-angle error and root-aligned MPJPE of every frame.

    Parameters
    ----------
    evaluation : Evaluation
    path : path-like
        Image file (``.png``, ``.pdf`` or ``.svg``).

    Returns
    -------
    Path
    """
    fig, (top, bottom) = _figure(8.0, 5.0, rows=2)
    t = _seconds(evaluation)
    top.plot(t, evaluation.rms_per_frame, color="C0", lw=1.2)
    top.axhline(evaluation.rms_deg, color="C0", ls="--", lw=0.8,
                label=f"mean {evaluation.rms_deg:.2f} deg")
    top.set_ylabel("RMS joint angle (deg)")
    top.legend(loc="upper right")
    bottom.plot(t, evaluation.mpjpe_per_frame, color="C1", lw=1.2)
    bottom.axhline(evaluation.mpjpe_mm, color="C1", ls="--", lw=0.8,
                   label=f"mean {evaluation.mpjpe_mm:.1f} mm")
    bottom.set_ylabel("MPJPE, root aligned (mm)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right")
    for ax in (top, bottom):
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    top.set_title("Error over time")
    return _save(fig, path)


def plot_per_joint(evaluation: Evaluation, path: str | os.PathLike) -> Path:
    """Per-joint bars: RMS joint-angle error and geodesic error, in degrees.

    Parameters
    ----------
    evaluation : Evaluation
    path : path-like

    Returns
    -------
    Path
    """
    fig, (ax,) = _figure(9.0, 4.0)
    x = np.arange(len(evaluation.joints))
    width = 0.4
    ax.bar(x - width / 2, evaluation.rms_per_joint, width, label="RMS joint angle")
    ax.bar(x + width / 2, evaluation.geodesic_per_joint, width, label="geodesic (local)")
    ax.set_xticks(x, evaluation.joints, rotation=60, ha="right")
    ax.set_ylabel("error (deg)")
    ax.set_title("Error per joint")
    ax.grid(axis="y", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_heading(evaluation: Evaluation, path: str | os.PathLike) -> Path:
    """Estimated and true root heading over time (degrees) and the heading error.

    The true heading is unwrapped so a turning subject draws a continuous line; the estimate is
    drawn as truth plus the wrapped difference, i.e. the error the metric scores.

    Parameters
    ----------
    evaluation : Evaluation
    path : path-like

    Returns
    -------
    Path
    """
    fig, (top, bottom) = _figure(8.0, 5.0, rows=2)
    t = _seconds(evaluation)
    truth = np.rad2deg(np.unwrap(np.deg2rad(evaluation.heading_truth_deg)))
    diff = wrap_degrees(evaluation.heading_estimate_deg - evaluation.heading_truth_deg)
    top.plot(t, truth, color="k", lw=1.5, label="truth")
    top.plot(t, truth + diff, color="C2", lw=1.0, label="estimate")
    top.set_ylabel("heading (deg)")
    top.legend(loc="best")
    top.set_title("Root heading")
    bottom.plot(t, evaluation.heading_per_frame, color="C3", lw=1.0)
    bottom.set_ylabel("heading error (deg)")
    bottom.set_xlabel("time (s)")
    bottom.set_ylim(bottom=0.0)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    return _save(fig, path)


def write_plots(evaluation: Evaluation, directory: str | os.PathLike) -> list[Path]:
    """Write the three figures (:data:`PLOT_NAMES`) into ``directory`` (created if needed).

    Parameters
    ----------
    evaluation : Evaluation
    directory : path-like

    Returns
    -------
    list of Path
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise NotADirectoryError(f"{directory}: exists and is not a folder; pick another --plot")
    directory.mkdir(parents=True, exist_ok=True)
    makers = (plot_error_over_time, plot_per_joint, plot_heading)
    return [make(evaluation, directory / name)
            for make, name in zip(makers, PLOT_NAMES, strict=True)]
