"""The output poses of a whole take smoothed over time (offline: it looks ahead).

The tracker's per-frame pose jitters: each frame's estimate is a fresh draw of particles and a
fresh local fit on that frame's descriptor, and the hull's errors differ from frame to frame.
A real body's joint angles change smoothly at the capture's frame rate. Over a whole take,
:func:`smooth_angles` replaces each frame's joint angles by the mean direction of the angles
of the ``window`` frames centred on it (each angle as the point ``(cos, sin)`` on the unit
circle, so that a channel near +-pi does not average to 0).

The window never reaches across a frame without an estimate or a re-initialisation (there the
tracker jumped: the frames before and after are different hypotheses), and it is cut short at
a run's ends, so those frames are the mean of the frames of their own run within reach.
:attr:`tracker.params.TrackingParams.smooth_window` sets the window; the live step, which
cannot look ahead, is never smoothed.
"""

from __future__ import annotations

import numpy as np

from tracker.sides import turns

__all__ = ["smooth_angles", "smooth_headings", "runs"]


def runs(has_estimate: np.ndarray, reinitialised: np.ndarray) -> np.ndarray:
    """Each frame's run number ``(n,)`` int: consecutive frames with an estimate share one, a
    re-initialisation starts a new one; frames without an estimate get -1.

    Parameters
    ----------
    has_estimate, reinitialised : (n,) bool
    """
    has = np.asarray(has_estimate, bool)
    re = np.asarray(reinitialised, bool)
    start = has & (re | ~np.r_[False, has[:-1]])
    ids = np.cumsum(start) - 1
    return np.where(has, ids, -1)


def smooth_angles(angles: np.ndarray, has_estimate: np.ndarray, reinitialised: np.ndarray,
                  window: int) -> np.ndarray:
    """Joint angles ``(n, c)`` (radians) smoothed over a centred window of frames of their run.

    Parameters
    ----------
    angles : (n, c) float
        One take's estimates, in frame order.
    has_estimate, reinitialised : (n,) bool
        From the tracker (:class:`tracker.tracking.FrameEstimate`).
    window : int
        Frames averaged, odd (0 or 1: the angles are returned as they are).

    Returns
    -------
    (n, c) float64
        Radians in (-pi, pi]; frames without an estimate unchanged.
    """
    a = np.asarray(angles, np.float64)
    window = int(window)
    if window < 0 or (window > 1 and window % 2 == 0):
        raise ValueError(f"smooth_angles: window must be 0 or an odd number of frames, "
                         f"got {window}")
    if window <= 1 or a.shape[0] == 0:
        return a.copy()
    half = window // 2
    run = runs(has_estimate, reinitialised)
    n, c = a.shape
    # A run's frames are consecutive: each frame's run spans [first, last + 1), and its window
    # is the centred one clipped to that span, one running sum over the whole take serving all.
    t = np.arange(n)
    new_run = np.r_[True, run[1:] != run[:-1]]
    first = np.maximum.accumulate(np.where(new_run, t, 0))
    end = np.minimum.accumulate(np.where(np.r_[new_run[1:], True], t + 1, n)[::-1])[::-1]
    lo, hi = np.maximum(t - half, first), np.minimum(t + half + 1, end)
    f = np.concatenate([np.cos(a), np.sin(a)], axis=1)
    csum = np.concatenate([np.zeros((1, 2 * c)), np.cumsum(f, axis=0)])
    mean = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    has = run >= 0
    out = a.copy()
    out[has] = np.arctan2(mean[has, c:], mean[has, :c])
    return out


def smooth_headings(heading: np.ndarray, has_estimate: np.ndarray, reinitialised: np.ndarray,
                    window: int) -> np.ndarray:
    """Headings ``(n,)`` (radians) smoothed as :func:`smooth_angles` smooths joint angles, the
    runs also broken where the heading jumps by more than :data:`tracker.sides.TURN` from one
    frame to the next (the tracker turned round there: the frames on either side are two
    hypotheses, and averaging them would give a sideways heading).

    Returns
    -------
    (n,) float64
        Radians in (-pi, pi]; frames without an estimate unchanged.
    """
    h = np.asarray(heading, np.float64)
    breaks = np.asarray(reinitialised, bool) | turns(h)
    return smooth_angles(h[:, None], has_estimate, breaks, window)[:, 0]
