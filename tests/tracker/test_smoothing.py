"""The output poses smoothed over a take (tracker/smoothing.py, TrackingParams.smooth_window)
against a slow per-frame reference, by hand, and through the tracker on the toy performer."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.tracker.test_volume_model import PARAMS, toy_model, toy_observations
from tracker.params import TrackingParams
from tracker.sides import TURN
from tracker.smoothing import runs, smooth_angles, smooth_headings
from tracker.tracking import VolumeTracker


def _reference(angles, has, re, window):
    """Frame by frame: the mean (cos, sin) of the frames within ``window // 2`` of it that a
    walk from it meets without crossing a frame without an estimate or a re-initialisation."""
    n = len(angles)
    half = window // 2
    out = np.array(angles, np.float64)
    length = np.ones_like(out)  # the mean resultant length of each frame's members
    for t in range(n):
        if not has[t]:
            continue
        members = [t]
        for s in range(t - 1, max(t - half, 0) - 1, -1):  # back: stop at a gap or at a
            if not has[s] or re[s + 1]:                      # re-initialisation after s
                break
            members.append(s)
        for s in range(t + 1, min(t + half, n - 1) + 1):
            if not has[s] or re[s]:
                break
            members.append(s)
        a = np.asarray(angles, np.float64)[members]
        out[t] = np.arctan2(np.sin(a).mean(0), np.cos(a).mean(0))
        length[t] = np.hypot(np.sin(a).mean(0), np.cos(a).mean(0))
    return out, length


def test_runs_by_hand():
    has = np.array([1, 1, 0, 1, 1, 1, 0, 0, 1], bool)
    re = np.array([1, 0, 0, 0, 0, 1, 0, 0, 0], bool)
    np.testing.assert_array_equal(runs(has, re), [0, 0, -1, 1, 1, 2, -1, -1, 3])
    np.testing.assert_array_equal(runs(np.zeros(3, bool), np.zeros(3, bool)), [-1, -1, -1])


def test_smooth_angles_by_hand():
    # One run of five frames, window 3: the ends average two frames, the others three.
    a = np.array([[0.0], [0.3], [0.6], [1.5], [1.5]])
    out = smooth_angles(a, np.ones(5, bool), np.zeros(5, bool), 3)
    mean = lambda *v: np.arctan2(np.sin(v).mean(), np.cos(v).mean())  # noqa: E731
    np.testing.assert_allclose(out.ravel(), [mean(0.0, 0.3), mean(0.0, 0.3, 0.6),
                                             mean(0.3, 0.6, 1.5), mean(0.6, 1.5, 1.5),
                                             1.5], atol=1e-12)
    # Near +-pi the mean stays there (an arithmetic mean would give 0).
    w = smooth_angles(np.array([[np.pi - 0.1], [np.pi], [-np.pi + 0.1]]),
                      np.ones(3, bool), np.zeros(3, bool), 3)
    np.testing.assert_allclose(np.abs(w[1]), np.pi, atol=1e-12)


def test_window_never_crosses_a_gap_or_a_reinitialisation():
    rng = np.random.default_rng(0)
    a = rng.uniform(-np.pi, np.pi, (12, 4))
    has = np.ones(12, bool)
    has[4] = False
    re = np.zeros(12, bool)
    re[8] = True
    out = smooth_angles(a, has, re, 7)
    b = a.copy()
    b[[4, 8, 9, 10, 11]] = rng.uniform(-np.pi, np.pi, (5, 4))  # the gap and the next runs
    # Frames 0-3 see none of the changed frames: the same; the gap frame is left as it was.
    np.testing.assert_array_equal(smooth_angles(b, has, re, 7)[:4], out[:4])
    np.testing.assert_array_equal(out[4], a[4])


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 30), st.sampled_from([0, 1, 3, 5, 9]), st.integers(0, 2**31 - 1))
def test_smooth_angles_matches_the_reference(n, window, seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi, np.pi, (n, 3))
    has = rng.random(n) > 0.2
    re = rng.random(n) > 0.8
    out = smooth_angles(a, has, re, window)
    ref, R = _reference(a, has, re, window)
    # Directions compared weighted by the mean resultant length R: where the members' angles
    # nearly cancel (R near 0) the direction is ill-conditioned, R (cos, sin) is not. Running
    # sums of at most 30 unit vectors differ from direct sums by ~30 eps, so R times the
    # angle between the two is within 1e-12.
    d = np.angle(np.exp(1j * (out - ref)))
    assert np.all(np.abs(d) * R <= 1e-12), np.max(np.abs(d) * R)
    np.testing.assert_array_equal(out[~has], a[~has])


def test_smooth_headings_breaks_at_a_turn_round():
    """Headings smoothed like angles, the run broken where the heading jumps by more than
    TURN between frames: the frames either side of a turn round are not averaged."""
    h = np.array([0.0, 0.1, 0.2, 0.2 + np.pi, 0.3 + np.pi, 0.4 + np.pi])
    has, re = np.ones(6, bool), np.zeros(6, bool)
    out = smooth_headings(h, has, re, 3)
    ref = np.r_[smooth_angles(h[:3, None], has[:3], re[:3], 3)[:, 0],
                smooth_angles(h[3:, None], has[3:], re[3:], 3)[:, 0]]
    np.testing.assert_allclose(out, np.angle(np.exp(1j * ref)), atol=1e-12)
    np.testing.assert_allclose(out[[0, 1, 2]], [0.05, 0.1, 0.15], atol=1e-3)
    # Below the break the frames are averaged across the step.
    step = np.array([0.0, 0.0, TURN - 0.01, TURN - 0.01])
    np.testing.assert_allclose(smooth_headings(step, np.ones(4, bool), np.zeros(4, bool), 3),
                               smooth_angles(step[:, None], np.ones(4, bool), np.zeros(4, bool),
                                             3)[:, 0], atol=1e-12)


def test_bad_window_is_refused():
    with pytest.raises(ValueError, match="odd number of frames"):
        smooth_angles(np.zeros((3, 2)), np.ones(3, bool), np.zeros(3, bool), 4)
    with pytest.raises(ValueError, match="smooth_window must be 0 or an odd"):
        TrackingParams(smooth_window=2)
    with pytest.raises(ValueError, match="smooth_window must be 0 or an odd"):
        TrackingParams(smooth_window=-1)


def test_tracker_smooths_whole_sequences_only():
    """``run`` and ``run_batch`` smooth a whole sequence's angles and headings exactly as
    :func:`smooth_angles` and :func:`smooth_headings` do the unsmoothed tracker's; a sequence
    continued from a given belief (the live path) is not smoothed."""
    T = 24
    ph = 2 * np.pi * (0.5 + np.arange(T)) / 30
    psi = 0.4 + np.radians(3.0) * np.arange(T)
    obs, valid = toy_observations(ph, psi)
    key = jax.random.key(3)
    plain = VolumeTracker(toy_model(), replace(PARAMS, smooth_window=0))
    smooth = VolumeTracker(toy_model(), replace(PARAMS, smooth_window=5))
    _, a = plain.run(obs, valid, key)
    _, b = smooth.run(obs, valid, key)
    ref = smooth_angles(np.asarray(a.angles), np.asarray(a.has_estimate),
                        np.asarray(a.reinitialised), 5)
    # float32 angles in and out: the same to float32 rounding.
    np.testing.assert_allclose(np.asarray(b.angles), ref, atol=1e-6)
    heading = smooth_headings(np.asarray(a.heading), np.asarray(a.has_estimate),
                              np.asarray(a.reinitialised), 5)
    np.testing.assert_allclose(np.angle(np.exp(1j * (np.asarray(b.heading) - heading))), 0.0,
                               atol=1e-6)
    assert np.abs(np.asarray(b.angles) - np.asarray(a.angles)).max() > 1e-3  # it did smooth
    batch = jax.tree.map(lambda x: np.stack([x, x]), obs)
    _, c = smooth.run_batch(batch, np.stack([valid, valid]), jax.random.split(key, 2))
    _, d = plain.run_batch(batch, np.stack([valid, valid]), jax.random.split(key, 2))
    for i in range(2):
        np.testing.assert_allclose(
            np.asarray(c.angles[i]),
            smooth_angles(np.asarray(d.angles[i]), np.asarray(d.has_estimate[i]),
                          np.asarray(d.reinitialised[i]), 5), atol=1e-6)
    state = plain.initial_state(obs, valid, key)
    _, e = smooth.run(obs, valid, key, state=state)
    _, f = plain.run(obs, valid, key, state=state)
    np.testing.assert_array_equal(np.asarray(e.angles), np.asarray(f.angles))
