"""Front and back settled over a take (tracker/sides.py) and the guided second pass
(TrackingParams.settle_sides) on the toy performer of tests/tracker/test_volume_model.py."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.tracker.test_volume_model import (
    DPARAMS,
    PARAMS,
    angle_error,
    toy_descriptor,
    toy_model,
    toy_observations,
)
from tracker.sides import odd_part, settle_sides, settled_headings
from tracker.tracking import VolumeTracker
from tracker.volume_model import GuidedObservation

T = 40


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 5), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_a_half_turn_flips_the_odd_part(nz, half, nr, seed):
    na = 2 * half
    V = np.random.default_rng(seed).uniform(0.0, 1.0, (3, nz * na * nr))
    turned = np.roll(V.reshape(3, nz, na, nr), half, axis=2).reshape(3, -1)
    a, b = odd_part(V, (nz, na, nr)), odd_part(turned, (nz, na, nr))
    assert a.shape == (3, nz * half * nr)
    # Exact: the same halved differences, negated.
    np.testing.assert_array_equal(b, -a)
    # A body alike from both sides has no odd part.
    np.testing.assert_array_equal(odd_part(V + turned, (nz, na, nr)), 0.0)


def test_odd_part_needs_even_azimuth_bins():
    with pytest.raises(ValueError, match="azimuth bins must be even"):
        odd_part(np.zeros((1, 3)), (1, 3, 1))


def test_odd_part_by_hand():
    # bins (1, 4, 1): [a, b, c, d] -> ((a - c) / 2, (b - d) / 2).
    np.testing.assert_array_equal(odd_part(np.array([[4.0, 1.0, 2.0, 7.0]]), (1, 4, 1)),
                                  [[1.0, -3.0]])


@pytest.mark.parametrize("seed", range(5))
def test_settle_sides_finds_the_frames_tracked_turned(seed):
    """A performer whose odd part varies around one template (noise as large as the template
    on a third of its dimensions); the tracker had frames 10-21 turned round (their odd parts
    negated) and one frame with no hull: exactly those twelve are flipped, never the empty
    one."""
    rng = np.random.default_rng(seed)
    template = rng.normal(size=40)
    odd = template + 0.5 * rng.normal(size=(T, 40))
    wrong = np.zeros(T, bool)
    wrong[10:22] = True
    tracked = np.where(wrong[:, None], -odd, odd)
    valid = np.ones(T, bool)
    valid[30] = False
    tracked[30] = -10 * template  # whatever an empty frame holds, it weighs nothing
    flip = settle_sides(tracked, valid)
    np.testing.assert_array_equal(flip, wrong)


def test_settle_sides_keeps_the_majority_sign():
    """The overall sign is the tracker's: with most frames turned, the others are flipped (the
    performer's own odd part cannot say which side is the front; the module docstring)."""
    odd = np.tile([1.0, 2.0], (10, 1))
    odd[:3] *= -1
    np.testing.assert_array_equal(settle_sides(odd, np.ones(10, bool)), [True] * 3 + [False] * 7)
    assert not settle_sides(np.zeros((4, 2)), np.ones(4, bool)).any()
    assert not settle_sides(np.ones((3, 2)), np.zeros(3, bool)).any()


def test_settled_headings_by_hand():
    h = settled_headings(np.array([0.5, 3.0, -3.0, 1.0]), np.array([True, True, False, False]))
    np.testing.assert_allclose(h, [0.5 - np.pi, 3.0 - np.pi, -3.0, 1.0], atol=1e-15)


@pytest.fixture(scope="module")
def turning():
    """The toy turning at 3 degrees per frame from 0.4 rad (as in test_tracking.py)."""
    ph = 2 * np.pi * (0.5 + np.arange(T)) / 30
    psi = 0.4 + np.radians(3.0) * np.arange(T)
    obs, valid = toy_observations(ph, psi)
    return ph, psi, obs, valid


def test_guided_candidates_stay_round_the_guide(turning):
    """With a guide, every frame's heading is within the window of its guide, whatever the
    first pass thought (here half a turn off on every frame)."""
    ph, psi, obs, valid = turning
    tracker = VolumeTracker(toy_model(), PARAMS)
    guided = GuidedObservation(obs.keys, obs.n, jnp.asarray(psi, jnp.float32))
    _, est = tracker.run(guided, valid, jax.random.key(0))
    err = np.degrees(angle_error(est.heading, psi))
    assert np.all(err <= np.degrees(PARAMS.psi_window) + 1e-3), np.round(err)
    # Guided half a turn off, the tracker is held there: the guide wins over the evidence.
    guided = GuidedObservation(obs.keys, obs.n, jnp.asarray(psi + np.pi, jnp.float32))
    _, est = tracker.run(guided, valid, jax.random.key(0))
    err = np.degrees(angle_error(est.heading, psi + np.pi))
    assert np.all(err <= np.degrees(PARAMS.psi_window) + 1e-3), np.round(err)


def test_guided_settles_the_first_pass_headings(turning):
    """``guided``: each frame's descriptor turned to its first-pass heading (worked out again
    with ``descriptor.rotate``), its odd part, the EM's flips, and the settled headings as the
    guides; ``settle`` then tracks every frame within the window of its guide.

    The first pass here had frames 12-27 half a turn off. On this toy the EM does not undo all
    of them: its arm swings from the front to the back, so its odd part changes sign with the
    phase and the split follows the pose (the limit the module docstring gives)."""
    from descriptor.cylindrical import rotate

    ph, psi, obs, valid = turning
    tracker = VolumeTracker(toy_model(), replace(PARAMS, settle_sides=True))
    first = psi.copy()
    first[12:28] += np.pi
    guided = tracker.guided(obs, valid, first)
    V = np.stack([rotate(toy_descriptor(p, s), [-float(np.float32(h))])[0]
                  for p, s, h in zip(ph, psi, first, strict=True)])
    ref = settled_headings(first, settle_sides(odd_part(V, DPARAMS.bins), valid))
    # float32 descriptors and headings: the same flips, the guides within float32 rounding.
    np.testing.assert_allclose(np.degrees(angle_error(np.asarray(guided.guide), ref)), 0.0,
                               atol=1e-3)
    _, est = tracker.settle(obs, valid, first, jax.random.key(0))
    err = np.degrees(angle_error(est.heading, ref))
    assert np.all(err <= np.degrees(PARAMS.psi_window) + 1e-3), np.round(err)


def test_run_settles_whole_sequences_only(turning):
    """``run`` settles a sequence from its start; continued from a given belief it does not
    (its one pass is the live step's), and the live path never does."""
    ph, psi, obs, valid = turning
    key = jax.random.key(1)
    settling = VolumeTracker(toy_model(), replace(PARAMS, settle_sides=True))
    plain = VolumeTracker(toy_model(), PARAMS)
    _, a = settling.run(obs, valid, key)
    _, b = settling.settle(obs, valid, plain.run(obs, valid, key)[1].heading, key)
    np.testing.assert_array_equal(np.asarray(a.heading), np.asarray(b.heading))
    state = plain.initial_state(obs, valid, key)
    _, c = settling.run(obs, valid, key, state=state)
    _, d = plain.run(obs, valid, key, state=state)
    np.testing.assert_array_equal(np.asarray(c.heading), np.asarray(d.heading))
