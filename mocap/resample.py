"""Change a motion's frame rate.

* Integer ratios (120 -> 30, 60 -> 30) decimate: frames ``0, k, 2k, ...`` with ``k = fps_in /
  fps``. No filtering: mocap is smooth at these rates and the kept frames are exactly the
  recorded ones (so the ground truth of a capture is real data, not an interpolation).
* Any other ratio (including up-sampling) interpolates each channel linearly at times
  ``i / fps`` within ``[0, duration]``. Rotation channels are unwrapped first (so 179 -> -179
  interpolates through 180, not through 0) and wrapped back to [-180, 180). Per-channel Euler
  interpolation is not a slerp: fine between close frames, approximate for large steps.
"""

from __future__ import annotations

import numpy as np

from .skeleton import Motion

__all__ = ["resample"]

_RATIO_TOL = 1e-6


def resample(motion: Motion, fps: float) -> Motion:
    """Resample ``motion`` to ``fps`` frames per second (see the module docstring).

    Parameters
    ----------
    motion : Motion
    fps : float
        Target rate (> 0).

    Returns
    -------
    Motion
        Frame ``i`` is at time ``i / fps`` from the first frame.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"resample: fps must be positive, got {fps}")
    ratio = motion.fps / fps
    k = round(ratio)
    if k >= 1 and abs(ratio - k) < _RATIO_TOL * ratio:
        return motion.replace(values=motion.values[::k], fps=float(fps))
    n_out = int(np.floor(motion.duration * fps + 1e-9)) + 1
    t_out = np.arange(n_out) / fps
    t_in = np.arange(motion.n_frames) / motion.fps
    rot = np.array([c.rsplit(".", 1)[1][0] == "r" for c in motion.skeleton.channels], dtype=bool)
    src = motion.values.copy()
    src[:, rot] = np.unwrap(src[:, rot], period=360.0, axis=0)
    out = np.empty((n_out, src.shape[1]))
    for c in range(src.shape[1]):
        out[:, c] = np.interp(t_out, t_in, src[:, c])
    out[:, rot] = (out[:, rot] + 180.0) % 360.0 - 180.0
    return motion.replace(values=out, fps=float(fps))
