"""Every figure of volpose, as :class:`matplotlib.figure.Figure` objects on an Agg canvas.

Scores of one estimate (:class:`tracker.evaluation.Evaluation`, ``volpose eval --plot``):

- :func:`plot_error_over_time`: RMS joint-angle error (degrees) and MPJPE (mm) per frame;
- :func:`plot_per_joint`: per-joint bars of the RMS joint-angle and geodesic errors;
- :func:`plot_heading`: estimated and true heading over time, and their difference;
- :func:`write_plots`: all three into a folder.

Tracking a capture (the seed's Figures 3 and 4, ``volpose demo``):

- :func:`latent_figure`: the learned training trajectory in the latent space, the raw
  back-mapped inputs of a test sequence (:func:`backmapped_latent`) and the tracked estimates;
  :func:`latent_tracking_figure` builds it from a model, a track and the ground truth;
- :func:`skeleton_strip_figure`: frames of one camera's silhouettes with the estimated skeleton
  (red) and the ground truth (green) projected into them; :func:`skeleton_strip` draws it for a
  tracked capture.

:func:`save_figure` writes any of them atomically (PNG, PDF or SVG by the suffix). Figures are
never made through ``pyplot``: no global figure state, no interactive backend, safe in tests and
threads; a notebook shows them with ``display(fig)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from carve.cameras import Camera, project
from carve.files import atomic_output
from tracker.evaluation import Evaluation
from tracker.metrics import wrap_degrees

__all__ = ["plot_error_over_time", "plot_per_joint", "plot_heading", "write_plots", "PLOT_NAMES",
           "latent_figure", "backmapped_latent", "latent_tracking_figure",
           "skeleton_strip_figure", "skeleton_strip", "strip_frames", "save_figure"]

#: File names :func:`write_plots` uses.
PLOT_NAMES: tuple[str, ...] = ("error_over_time.png", "per_joint.png", "heading.png")

_DPI = 110
_ESTIMATE_COLOUR = "tab:red"
_TRUTH_COLOUR = "tab:green"


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _axes(width: float, height: float, rows: int = 1) -> tuple[Figure, list]:
    fig = _figure(width, height)
    return fig, [fig.add_subplot(rows, 1, r + 1) for r in range(rows)]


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
    fig, (top, bottom) = _axes(8.0, 5.0, rows=2)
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
    return save_figure(fig, path)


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
    fig, (ax,) = _axes(9.0, 4.0)
    x = np.arange(len(evaluation.joints))
    width = 0.4
    ax.bar(x - width / 2, evaluation.rms_per_joint, width, label="RMS joint angle")
    ax.bar(x + width / 2, evaluation.geodesic_per_joint, width, label="geodesic (local)")
    ax.set_xticks(x, evaluation.joints, rotation=60, ha="right")
    ax.set_ylabel("error (deg)")
    ax.set_title("Error per joint")
    ax.grid(axis="y", alpha=0.3)
    ax.legend()
    return save_figure(fig, path)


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
    fig, (top, bottom) = _axes(8.0, 5.0, rows=2)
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
    return save_figure(fig, path)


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


def backmapped_latent(model, descriptors: Sequence, truth) -> tuple[np.ndarray, np.ndarray]:
    """The raw inputs of the seed's Figure 4: each frame's descriptor turned into the body
    frame by minus the *true* heading and mapped to the latent space by the back-mapping GP
    alone (no dynamics, no heading search).

    Parameters
    ----------
    model : gpdm_jax.model.Model
    descriptors : sequence of descriptor.Descriptor
        One per frame, as tracking computed them
        (:func:`tracker.live.track_capture` with ``keep_descriptors=True``).
    truth : mocap.Motion
        The capture's ground truth (its root heading), one frame per descriptor.

    Returns
    -------
    latent : (n_frames, q) float64
        NaN for frames without a usable hull.
    valid : (n_frames,) bool
        Frames with a usable hull (:func:`descriptor.sequence.usable`).
    """
    import mocap
    from descriptor.cylindrical import rotate
    from descriptor.sequence import usable

    descriptors = list(descriptors)
    if len(descriptors) != truth.n_frames:
        raise ValueError(f"backmapped_latent: {len(descriptors)} descriptors but the ground "
                         f"truth has {truth.n_frames} frames")
    _, heading, _ = mocap.root_trajectory(truth)
    valid = np.array([usable(d) for d in descriptors], dtype=bool)
    n_features = descriptors[0].params.n_features if descriptors else 0
    rows = np.zeros((len(descriptors), n_features))
    for i in np.flatnonzero(valid):
        rows[i] = rotate(descriptors[i], np.array([-heading[i]]))[0]
    latent = np.full((len(descriptors), model.latent_dim), np.nan)
    if valid.any():
        latent[valid] = model.descriptor_to_latent(rows[valid])[0]
    return latent, valid


def latent_tracking_figure(model, estimates, descriptors: Sequence, truth, *,
                           title: str = "") -> Figure:
    """:func:`latent_figure` of a tracked capture.

    Parameters
    ----------
    model : gpdm_jax.model.Model
    estimates : tracker.output.PoseEstimates
        The track (its latent estimates).
    descriptors : sequence of descriptor.Descriptor
        The track's per-frame descriptors (``TrackResult.descriptors``).
    truth : mocap.Motion
        The capture's ground truth.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    backmapped, valid = backmapped_latent(model, descriptors, truth)
    return latent_figure(np.asarray(model.gpdm.latent), backmapped, estimates.latent,
                         training_lengths=model.metadata.get("training", {}).get("sequences"),
                         backmapped_valid=valid, tracked_valid=estimates.has_estimate,
                         title=title)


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


def skeleton_strip(estimates, capture, *, view: int = 0, count: int = 6,
                   title: str = "") -> Figure | None:
    """:func:`skeleton_strip_figure` of a tracked capture: ``count`` frames of camera ``view``
    with the estimated skeleton (on the test subject's bones, at the estimated root) and the
    truth.

    Parameters
    ----------
    estimates : tracker.output.PoseEstimates
    capture : path or carve.capture.Capture
        With ground truth.
    view : int
    count : int
    title : str

    Returns
    -------
    matplotlib.figure.Figure or None
        None when no frame has an estimate.
    """
    import mocap
    from carve.capture import open_capture
    from tracker.output import estimates_to_motion

    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    truth = cap.ground_truth()
    if truth is None:
        raise ValueError(f"{cap.root}: the capture has no ground truth to draw")
    if not 0 <= view < len(cap.cameras):
        raise ValueError(f"{cap.root}: no camera {view}; it has {len(cap.cameras)}")
    frames = strip_frames(estimates.has_estimate, count)
    if frames.size == 0:
        return None
    sils = np.stack([cap.read_frame(int(i))[view] for i in frames])
    est_kin = mocap.forward_kinematics(estimates_to_motion(estimates, truth.skeleton,
                                                           fps=cap.fps))
    true_kin = mocap.forward_kinematics(truth)
    return skeleton_strip_figure(sils, cap.cameras[view], frames.tolist(),
                                 est_kin.positions[frames], true_kin.positions[frames],
                                 est_kin.parents, truth_parents=true_kin.parents, title=title)
