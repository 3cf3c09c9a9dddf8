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

from descriptor.cylindrical import rotate
from tests.tracker.test_volume_model import (
    DPARAMS,
    N_TRAIN,
    PARAMS,
    angle_error,
    toy_descriptor,
    toy_model,
    toy_observations,
)
from tracker.sides import (
    TURN,
    odd_part,
    settle_by_evidence,
    settle_sides,
    settled_headings,
    side_posterior,
    unturned,
)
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

    ph, psi, obs, valid = turning
    tracker = VolumeTracker(toy_model(), replace(PARAMS, settle_sides=True,
                                                 settle_by="odd_part"))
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


def _brute_posterior(ev, p):
    """P(side 1) on every frame by summing over every path of sides (2**n of them)."""
    import itertools

    n = len(ev)
    num, den = np.zeros(n), 0.0
    for path in itertools.product((0, 1), repeat=n):
        logp = np.log(0.5) + sum(ev[t, path[t]] for t in range(n)) + sum(
            np.log(p if path[t] != path[t - 1] else 1 - p) for t in range(1, n))
        w = np.exp(logp)
        den += w
        num += w * np.array(path)
    return num / den


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 7), st.sampled_from([1e-3, 0.05, 0.3]), st.integers(0, 2**31 - 1))
def test_side_posterior_is_the_sum_over_paths(n, p, seed):
    ev = np.random.default_rng(seed).normal(0.0, 2.0, (n, 2))
    # Forward-backward against the enumeration: the same sums of at most 128 positive terms
    # (log-sum-exp in one, plain sums in the other), equal to ~1e-12.
    np.testing.assert_allclose(side_posterior(ev, p), _brute_posterior(ev, p), atol=1e-10)


def test_side_posterior_weighs_the_whole_take():
    """Ten frames that mildly prefer side 1, then ninety that prefer side 0 by as much: with a
    rare switch the whole take is side 0; with a likely one the first ten frames are side 1."""
    ev = np.zeros((100, 2))
    ev[:10, 1] = 1.0
    ev[10:, 0] = 1.0
    assert not (side_posterior(ev, 1e-6) > 0.5).any()
    np.testing.assert_array_equal(side_posterior(ev, 0.2) > 0.5, np.arange(100) < 10)


def test_unturned_by_hand():
    # A turn round between frames 1 and 2 (and back between 3 and 4): taken out; a steady
    # turn of 0.5 rad per frame is not a turn round.
    h = np.array([0.1, 0.2, 0.3 - np.pi, 0.4 - np.pi, 0.5, 0.6])
    np.testing.assert_allclose(unturned(h), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], atol=1e-12)
    steady = np.mod(0.5 * np.arange(12) + np.pi, 2 * np.pi) - np.pi
    assert 0.5 < TURN
    np.testing.assert_allclose(unturned(steady), steady, atol=1e-12)
    assert unturned(np.zeros(0)).shape == (0,)


def test_settle_by_evidence_by_hand():
    """Two bodies; body 1 is nearer the performer over the take (sum of its better side's
    distances 3 against 9), so its distances decide: side 1 on frames 0-1, side 0 after; the
    unusable frame carries nothing, whatever its distances hold."""
    d = np.zeros((5, 2, 2))
    d[:, :, 0] = [[3, 2], [3, 2], [2, 3], [2, 3], [0, 0]]
    d[:, :, 1] = [[5, 0.5], [5, 0.5], [0.5, 5], [0.5, 5], [-50, 50]]
    valid = np.array([True, True, True, True, False])
    np.testing.assert_array_equal(settle_by_evidence(d, valid, 1.0, 0.01),
                                  [True, True, False, False, False])
    assert not settle_by_evidence(d, np.zeros(5, bool), 1.0, 0.01).any()


def test_side_distances_against_numpy():
    """Each side's nearest squared distance to each body's rows, over the candidates around
    the heading and around its opposite, against numpy with ``descriptor.rotate``; the toy has
    one body, so two are made by hand (its two training cycles), as in test_volume_model."""
    from tracker.volume_model import body_runs, observation_from_descriptor

    tracker = VolumeTracker(toy_model(), PARAMS)
    vm, params = tracker.filter.model, tracker.filter.params
    bodies = np.repeat([0, 1], N_TRAIN // 2)
    two = replace(vm, body_runs=body_runs(bodies), params=replace(vm.params, front_back=True))
    assert two.by_body
    d = toy_descriptor(2.0, 0.3)
    train_V = np.asarray(toy_model().backmap.X, np.float64)
    offsets = np.asarray(vm.params.psi_offsets(), np.float32)
    heading = np.float32(0.25)
    ref = np.zeros((2, 2))
    for side in (0, 1):
        psis = heading + np.float32(side * np.pi) + offsets
        V = rotate(d, -psis.astype(np.float64))
        d2 = np.sum((V[:, None, :] - train_V[None]) ** 2, axis=-1)
        ref[side] = [d2[:, bodies == g].min() for g in (0, 1)]
    obs = observation_from_descriptor(d)
    got = np.asarray(two.side_distances(params, obs, heading))
    # float32 rotation and distances (|a|^2 - 2 a.b + |b|^2 of features summing to 1).
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-6)
    one = np.asarray(vm.side_distances(params, obs, heading))  # one body: every row
    np.testing.assert_allclose(one[:, 0], ref.min(axis=1), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("chunk", [256, 7])
def test_guided_by_evidence(turning, chunk, monkeypatch):
    """``settle_by="evidence"``: the first pass's headings with their turns round taken out,
    both sides' distances there, the whole take's HMM, and the settled headings as guides,
    worked out again with ``side_distances`` frame by frame and the numpy functions; the first
    pass here had frames 12-27 half a turn off, and the evidence undoes them. The take's
    distances come the same in chunks of 7 frames (the last one padded) as in one."""
    from tracker import tracking

    monkeypatch.setattr(tracking, "SIDE_CHUNK", chunk)
    ph, psi, obs, valid = turning
    tracker = VolumeTracker(toy_model(), replace(PARAMS, settle_sides=True))
    assert tracker.params.settle_by == "evidence"
    vm, params = tracker.filter.model, tracker.filter.params
    first = psi.copy()
    first[12:28] += np.pi
    guided = tracker.guided(obs, valid, first)
    base = unturned(first)
    d = np.stack([np.asarray(vm.side_distances(params, jax.tree.map(lambda a, t=t: a[t], obs),
                                               np.float32(base[t])))
                  for t in range(T)])
    width = float(params["w"]) * tracker.params.settle_temperature
    ref = settled_headings(base, settle_by_evidence(d, valid, width,
                                                    tracker.params.settle_switch_prob))
    np.testing.assert_allclose(np.degrees(angle_error(np.asarray(guided.guide), ref)), 0.0,
                               atol=1e-3)
    assert np.degrees(angle_error(np.asarray(guided.guide), psi)).max() < 10.0


@pytest.mark.parametrize("temperature", [1.0, 10.0])
def test_settle_temperature_weighs_the_evidence(turning, temperature, monkeypatch):
    """The whole take's evidence is each side's distance over ``settle_temperature`` times the
    heading term's width: what ``guided`` hands the HMM, and what the HMM then decides with
    hand-made distances. A run of 16 frames whose evidence favours the other side flips at 1
    (its 32 nats outweigh two changes of side) and stays put at 10 (3.2 nats do not)."""
    import tracker.sides as sides

    ph, psi, obs, valid = turning
    tracker = VolumeTracker(toy_model(), replace(PARAMS, settle_sides=True,
                                                 settle_temperature=temperature))
    seen = []
    settle = sides.settle_by_evidence

    def spy(d, ok, width, switch_prob):
        seen.append(width)
        return settle(d, ok, width, switch_prob)

    monkeypatch.setattr(sides, "settle_by_evidence", spy)
    tracker.guided(obs, valid, psi)
    w = float(tracker.filter.params["w"])
    np.testing.assert_allclose(seen, [w * temperature], rtol=1e-12)
    # 16 frames each 2 nats for side 1 (distances 2 apart, at width 1) amid 24 frames as much
    # for side 0: 32 nats against two changes of side at 1e-4 (18.4 nats); at width 10, 3.2.
    d = np.zeros((40, 2, 1))
    d[:, 1, 0] = 2.0
    d[12:28] = [[2.0], [0.0]]
    flips = settle(d, np.ones(40, bool), temperature, 1e-4)
    assert flips[12:28].all() == (temperature == 1.0) and not flips[:12].any()
