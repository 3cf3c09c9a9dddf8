"""Front and back settled over a whole sequence, from the performer's own odd part.

A body seen from above looks alike turned by half a turn. A half turn moves every azimuth
ring of the descriptor by half its bins, which flips the sign of the ring's odd part
(:func:`odd_part`: the odd Fourier harmonics), so all the evidence on which side faces the
front is in that part. The training rows' odd part follows their bodies and clothes and says
little about another performer's; but a performer's own odd part keeps its sign pattern from
frame to frame. So, offline, over the frames of one take turned to the tracker's headings:
start from the tracker's sides, take the performer's template as the mean odd part with each
frame's side applied, give every frame the side its odd part agrees with, and repeat until no
side changes (:func:`settle_sides`, a two-class EM in the odd part's sign). The split that
results is the performer's own; its overall sign is the one most of the tracker's frames had.

Its limits: when most of a take was tracked turned round, the EM keeps that; and when the
motion's own front-back asymmetry changes sign within the take (an arm swinging from the front
to the back and a body otherwise alike from both sides), the split can follow the pose instead
of the side.

With :attr:`TrackingParams.settle_sides` (off by default, for those limits),
:meth:`tracker.tracking.VolumeTracker.run` then tracks the take again with each frame's
heading candidates around the settled heading.
"""

from __future__ import annotations

import numpy as np

__all__ = ["odd_part", "settle_sides", "settled_headings"]


def odd_part(V: np.ndarray, bins: tuple[int, int, int]) -> np.ndarray:
    """The odd part of descriptors under a half turn, ``(n, nz * na / 2 * nr)``.

    A half turn moves every azimuth ring by ``na / 2`` bins; ``(V - V_half) / 2`` is the part
    that changes sign under it (the odd Fourier harmonics of each ring), and its first
    ``na / 2`` azimuth bins hold all of it.

    Parameters
    ----------
    V : (n, nz * na * nr) float
        Descriptors, ``(height, azimuth, radius)`` bins in C order.
    bins : (nz, na, nr)
        The descriptor's bins; ``na`` must be even.
    """
    nz, na, nr = bins
    if na % 2:
        raise ValueError(f"odd_part: the azimuth bins must be even, got {na}")
    V = np.asarray(V, np.float64)
    R = V.reshape(len(V), nz, na, nr)
    half = (R - np.roll(R, na // 2, axis=2)) / 2.0
    return half[:, :, : na // 2, :].reshape(len(V), -1)


def settle_sides(odd: np.ndarray, valid: np.ndarray, *, max_iter: int = 100) -> np.ndarray:
    """Which frames to turn by half a turn ``(n,)`` bool, by the EM of the module docstring.

    Parameters
    ----------
    odd : (n, F) float
        Each frame's :func:`odd_part`, turned to the tracker's heading.
    valid : (n,) bool
        Frames with a usable hull (the others are never turned and weigh nothing).
    max_iter : int
        At most this many rounds (the sides stop changing within a few).

    Returns
    -------
    (n,) bool
        True where the frame's tracked heading is the wrong side.
    """
    odd = np.asarray(odd, np.float64)
    valid = np.asarray(valid, bool)
    side = np.ones(len(odd))  # the tracker's own sides
    a = odd[valid]
    s = side[valid]
    for _ in range(max_iter):
        template = (s[:, None] * a).mean(axis=0) if len(a) else np.zeros(odd.shape[1])
        new = np.where(a @ template < 0.0, -1.0, 1.0)
        if np.array_equal(new, s):
            break
        s = new
    side[valid] = s
    return side < 0


def settled_headings(heading: np.ndarray, flip: np.ndarray) -> np.ndarray:
    """The tracked headings ``(n,)`` (radians) with the flipped frames turned by half a turn,
    wrapped into [-pi, pi)."""
    h = np.asarray(heading, np.float64) + np.pi * np.asarray(flip, bool)
    return np.mod(h + np.pi, 2 * np.pi) - np.pi
