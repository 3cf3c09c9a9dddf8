"""Front and back settled over a whole sequence (offline: it looks ahead).

A body seen from above looks alike turned by half a turn. The live tracker weighs each side's
evidence frame by frame and turns round when the evidence so far says so; a run of frames
whose evidence points the wrong way turns it round for that run, and the first frames' side
is decided by those frames alone. Over a whole take two rules settle the sides again, and
:meth:`tracker.tracking.VolumeTracker.settle` then tracks the take a second time around the
settled headings (:attr:`TrackingParams.settle_sides`, with :attr:`TrackingParams.settle_by`).

``"evidence"`` (:func:`settle_by_evidence`): the tracker's own turns round are taken out of its
headings (:func:`unturned`), which leaves one continuous heading on one side; on every frame
the volume turned to it and to its opposite is compared with the training rows of the body
nearest the performer over the whole take (the live tracker can only know the body nearest so
far); and a two-state hidden Markov model that rarely changes side weighs every frame's
evidence with every other's, before and after it (:func:`side_posterior`, forward-backward).
A run of misleading frames amid a take that points the other way is outvoted, and the start
of the take is decided by the whole take.

``"odd_part"`` (:func:`settle_sides`): a half turn moves every azimuth ring of the descriptor
by half its bins, which flips the sign of the ring's odd part (:func:`odd_part`: the odd
Fourier harmonics). The training rows' odd part follows their bodies and clothes and says
little about another performer's; but a performer's own odd part keeps its sign pattern from
frame to frame. So: start from the tracker's sides, take the performer's template as the mean
odd part with each frame's side applied, give every frame the side its odd part agrees with,
and repeat until no side changes (a two-class EM in the odd part's sign). Its limits: when most
of a take was tracked turned round, the EM keeps that; and when the motion's own front-back
asymmetry changes sign within the take (an arm swinging from the front to the back and a body
otherwise alike from both sides), the split can follow the pose instead of the side.
"""

from __future__ import annotations

import numpy as np

__all__ = ["odd_part", "settle_sides", "settled_headings", "turns", "unturned",
           "side_posterior", "settle_by_evidence", "TURN"]

#: A heading change between consecutive frames larger than this (radians) is a turn round of
#: the tracker (:func:`unturned`): no performer turns by a quarter turn in one frame.
TURN = np.pi / 2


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


def turns(heading: np.ndarray) -> np.ndarray:
    """Where the tracker turned round ``(n,)`` bool: the heading (radians) jumped by more than
    :data:`TURN` from the frame before (never the first frame)."""
    h = np.asarray(heading, np.float64)
    return np.r_[False, np.abs(np.angle(np.exp(1j * np.diff(h)))) > TURN] if h.size else \
        np.zeros(0, bool)


def unturned(heading: np.ndarray) -> np.ndarray:
    """The tracked headings ``(n,)`` (radians) with the tracker's own turns round taken out:
    after every jump by more than :data:`TURN` between consecutive frames, the headings that
    follow are turned back by half a turn. The result follows the performer's turning
    continuously, on the first frame's side throughout; wrapped into [-pi, pi)."""
    h = np.asarray(heading, np.float64)
    return settled_headings(h, (np.cumsum(turns(h)) % 2).astype(bool))


def side_posterior(log_evidence: np.ndarray, switch_prob: float) -> np.ndarray:
    """The probability ``(n,)`` of the second side on every frame, given every frame's
    evidence: the forward-backward recursion of a two-state hidden Markov model whose state
    changes with probability ``switch_prob`` per frame (even odds on the first frame).

    Parameters
    ----------
    log_evidence : (n, 2) float
        Each frame's log-likelihood of the two sides (a frame with no evidence: equal values).
    switch_prob : float
        In (0, 0.5).
    """
    ev = np.asarray(log_evidence, np.float64)
    n = len(ev)
    if n == 0:
        return np.zeros(0)
    stay, move = np.log1p(-switch_prob), np.log(switch_prob)
    trans = np.array([[stay, move], [move, stay]])  # [from, to]

    def norm(v):
        return v - np.logaddexp(v[0], v[1])

    fwd = np.empty((n, 2))
    fwd[0] = norm(ev[0])
    for t in range(1, n):
        prior = np.logaddexp(fwd[t - 1][0] + trans[0], fwd[t - 1][1] + trans[1])
        fwd[t] = norm(ev[t] + prior)
    bwd = np.zeros((n, 2))
    for t in range(n - 2, -1, -1):
        nxt = trans + (ev[t + 1] + bwd[t + 1])[None, :]
        bwd[t] = norm(np.logaddexp(nxt[:, 0], nxt[:, 1]))
    post = fwd + bwd
    return np.exp(post[:, 1] - np.logaddexp(post[:, 0], post[:, 1]))


def settle_by_evidence(distances: np.ndarray, valid: np.ndarray, width: float,
                       switch_prob: float) -> np.ndarray:
    """Which frames to turn by half a turn ``(n,)`` bool, from the heading term of both sides
    weighed over the whole take.

    ``distances[t, s, g]`` is frame ``t``'s nearest squared distance to the training rows of
    body ``g`` turned to side ``s`` (0: the :func:`unturned` heading, 1: half a turn from it).
    The body is the one nearest the performer over the whole take (the least sum over the
    usable frames of its better side's distance); a side's log-evidence on a frame is minus
    its distance to that body over ``width`` (the tracker passes the heading term's width
    times :attr:`TrackingParams.settle_temperature`), and :func:`side_posterior` weighs every
    frame's evidence with every other's.

    Parameters
    ----------
    distances : (n, 2, G) float
    valid : (n,) bool
        Frames with a usable hull (the others carry no evidence).
    width : float
        Positive.
    switch_prob : float
        The chance per frame that the side changes, in (0, 0.5).
    """
    d = np.asarray(distances, np.float64)
    ok = np.asarray(valid, bool)
    if not ok.any():
        return np.zeros(len(d), bool)
    body = int(np.argmin(d[ok].min(axis=1).sum(axis=0)))
    ev = np.where(ok[:, None], -d[:, :, body] / float(width), 0.0)
    return side_posterior(ev, switch_prob) > 0.5
