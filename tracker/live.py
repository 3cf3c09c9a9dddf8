"""Tracking a capture live-style: read, carve, describe and step, one frame at a time.

:func:`track_capture` feeds every frame of a capture (a folder, or any source of silhouettes)
through :func:`descriptor.sequence.describe_frames` (carving pipelined on a worker thread) and
the tracker's live step, with no look-ahead, timing each stage as a live studio would see it.
With :attr:`TrackingParams.settle_sides` the whole take is then tracked a second time, its
front and back settled over every frame (:meth:`VolumeTracker.settle`); ``settle=False`` keeps
the live pass alone. Then the joint angles and headings are smoothed over the take
(:attr:`TrackingParams.smooth_window`, :mod:`tracker.smoothing`; ``smooth=False``: not). The
pose estimates come back as :class:`tracker.output.PoseEstimates`, with the root position from
the hull's centroid.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from gpdm_jax.model import Model
from tracker.output import PoseEstimates
from tracker.tracking import FrameEstimate, VolumeTracker
from tracker.volume_model import observation_from_descriptor

__all__ = ["TrackResult", "track_capture", "root_positions"]


@dataclass(frozen=True)
class TrackResult:
    """What :func:`track_capture` returns.

    Attributes
    ----------
    estimates : tracker.output.PoseEstimates
    timings : dict
        Median milliseconds per frame of each stage (``read``, ``carve``, ``describe``,
        ``track``) after the first frame (``<stage>_ms``, ``<stage>_fps``),
        ``end_to_end_fps`` (1 / median of the summed stage times), ``compile_s`` (the first
        frame's calls), ``wall_fps`` over ``wall_s`` seconds (the loop's own rate, stages
        overlapping when pipelined), ``cpu_ms_per_frame`` (every thread of the process),
        ``frames``, ``pipeline`` and ``threads`` (:func:`tracker.runtime.describe`), and
        ``settle_s``: the second pass's seconds (None without one; compile included).
    reinitialised : (n_frames,) bool
    descriptors : tuple of descriptor.Descriptor, or None
        Each frame's descriptor, with ``keep_descriptors=True``.
    """

    estimates: PoseEstimates
    timings: dict
    reinitialised: np.ndarray
    descriptors: tuple | None = None


def root_positions(model: Model, centroids: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Root (pelvis) positions ``(n, 3)`` (m) from hull centroids ``(n, 3)`` and headings
    ``(n,)`` (radians): ``centroid + Rz(heading) @ offset``, the offset being the mean
    body-frame offset between root and hull centroid in the training data."""
    off = np.asarray(model.metadata.get("root_offset", [0.0, 0.0, 0.0]), dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    world = np.stack([c * off[0] - s * off[1], s * off[0] + c * off[1],
                      np.full_like(heading, off[2])], axis=-1)
    return centroids + world


def track_capture(tracker: VolumeTracker, capture, *, seed: int = 0, box=None,
                  progress: bool = True, pipeline: bool = True,
                  keep_descriptors: bool = False, settle: bool | None = None,
                  smooth: bool = True) -> TrackResult:
    """Track every frame of a capture, live-style (one frame at a time, no look-ahead), then
    settle front and back over the take (a second pass) if asked, and smooth the poses over
    time (:attr:`TrackingParams.smooth_window`).

    Parameters
    ----------
    tracker : VolumeTracker
    capture : path or carve.capture.Capture
        Or any object with ``cameras``, ``n_frames`` and ``iter_frames()`` yielding
        ``(i, (n_views, H, W) bool)`` in order (e.g. masks already in memory).
    seed : int
        Seeds the particle filter.
    box : (6,) float, optional
        Carving box (default: from the cameras).
    progress : bool
        A progress bar with frames per second.
    pipeline : bool
        Carve frame ``t + 1`` on a worker thread while frame ``t`` is described and tracked
        (default True). The estimates are the same as with ``pipeline=False``.
    keep_descriptors : bool
        Also return each frame's descriptor (e.g. to draw the back-mapped latent points
        without carving again).
    settle : bool, optional
        Track the take a second time with its sides settled (:meth:`VolumeTracker.settle`;
        the frames' observations are kept for it, 4 bytes per surface voxel). Default:
        ``tracker.settles`` (:attr:`TrackingParams.settle_sides` with ``front_back``).
    smooth : bool
        Smooth the joint angles and headings over the take as :meth:`VolumeTracker.smoothed`
        does (default True; nothing changes when the window is 0 or 1). False: the estimates
        unsmoothed.

    Returns
    -------
    TrackResult
    """
    from tqdm import tqdm

    from carve.capture import open_capture
    from descriptor.sequence import capture_frames
    from tracker.settings import settings_of

    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    settle = tracker.settles if settle is None else bool(settle)
    observations: list = []  # kept for the second pass
    usable: list[bool] = []
    settings = settings_of(tracker.model)
    capacity = settings.descriptor.capacity
    key = jax.random.key(seed)
    state = None
    times: dict[str, list[float]] = {"read": [], "carve": [], "describe": [], "track": []}
    out: list[FrameEstimate] = []
    kept: list = []
    centroids = np.full((cap.n_frames, 3), np.nan)
    frames = capture_frames(cap, settings.carving, settings.descriptor, box=box,
                            pipeline=pipeline)
    bar = tqdm(total=cap.n_frames, desc="track", unit="frame", disable=not progress)
    wall = [time.perf_counter()]  # after frame 0 (compile) and after the last frame
    cpu = [time.process_time()]  # the same, in CPU seconds of the whole process
    try:
        for n, frame in enumerate(frames):
            t2 = time.perf_counter()
            obs = observation_from_descriptor(frame.descriptor, capacity)
            valid = frame.usable
            t3 = time.perf_counter()
            if state is None:
                state = tracker.init(obs, key) if valid else tracker.init_blank()
            state, est = tracker.step(state, obs, valid, key)
            est = jax.device_get(est)
            t4 = time.perf_counter()
            if settle:
                observations.append(obs)
                usable.append(bool(valid))
            if valid:
                centroids[n] = frame.descriptor.centroid
            out.append(est)
            if keep_descriptors:
                kept.append(frame.descriptor)
            for name, dt in (("read", frame.read_s), ("carve", frame.carve_s),
                             ("describe", frame.describe_s + t3 - t2), ("track", t4 - t3)):
                times[name].append(dt)
            if n == 0:
                wall[0], cpu[0] = t4, time.process_time()
            bar.update(1)
            if n % 10 == 0 and n > 0:
                bar.set_postfix(fps=f"{n / (t4 - wall[0]):.0f}")
        wall.append(time.perf_counter())
        cpu.append(time.process_time())
    finally:
        frames.close()  # stops the carving thread (and the decoding) on an error
        bar.close()
    if len(out) != cap.n_frames:
        raise ValueError(f"{getattr(cap, 'root', 'capture')}: {len(out)} frames read, "
                         f"{cap.n_frames} expected")
    stacked = jax.tree.map(lambda *a: np.stack(a), *out)
    settle_s = None
    if settle:
        from tracker.volume_model import stack_observations

        if progress:
            print(f"settling front and back over {cap.n_frames} frames (a second pass)",
                  flush=True)
        t5 = time.perf_counter()
        _, again = tracker.settle(stack_observations(observations), np.array(usable),
                                  stacked.heading, key)
        stacked = jax.device_get(again)
        settle_s = time.perf_counter() - t5
    if smooth:
        stacked = jax.device_get(tracker.smoothed(stacked))
    # Frames without a hull take the last known centroid (the person stood there).
    for i in range(1, cap.n_frames):
        if np.isnan(centroids[i, 0]):
            centroids[i] = centroids[i - 1]
    centroids = np.where(np.isnan(centroids), 0.0, centroids)
    heading = np.asarray(stacked.heading, np.float64)
    estimates = PoseEstimates(
        angles=np.asarray(stacked.angles, np.float64),
        heading=heading,
        root_position=root_positions(tracker.model, centroids, heading),
        has_estimate=np.asarray(stacked.has_estimate, bool),
        confidence=np.asarray(stacked.confidence, np.float64),
        latent=np.asarray(stacked.latent, np.float64),
    )
    timings = _timings(times, pipeline, wall, cpu, cap.n_frames - 1)
    timings["settle_s"] = settle_s
    return TrackResult(estimates=estimates, timings=timings,
                       reinitialised=np.asarray(stacked.reinitialised, bool),
                       descriptors=tuple(kept) if keep_descriptors else None)


def _timings(times: dict[str, list[float]], pipeline: bool, wall: list[float],
             cpu: list[float], n_warm: int) -> dict[str, Any]:
    from tracker.runtime import describe

    # The first frame's carve, describe and step calls compile.
    compile_s = sum(times[k][0] for k in ("carve", "describe", "track")) if times["track"] \
        else 0.0
    out: dict[str, Any] = {"compile_s": compile_s, "threads": describe()}
    total = None
    for name, ts in times.items():
        a = np.asarray(ts[1:] if len(ts) > 1 else ts)
        out[f"{name}_ms"] = float(np.median(a) * 1e3)
        out[f"{name}_fps"] = float(1.0 / np.median(a)) if np.median(a) > 0 else float("inf")
        total = a if total is None else total + a
    # The rate of the stages run one after another (pipelined, the loop beats this).
    out["end_to_end_fps"] = float(1.0 / np.median(total)) if total is not None else 0.0
    out["frames"] = len(times["track"])
    out["pipeline"] = bool(pipeline)
    wall_s = float(wall[-1] - wall[0]) if n_warm > 0 else 0.0
    out["wall_s"] = wall_s
    out["wall_fps"] = n_warm / wall_s if wall_s > 0 else 0.0
    out["cpu_ms_per_frame"] = 1e3 * (cpu[-1] - cpu[0]) / n_warm if n_warm > 0 else 0.0
    return out
