"""The generic particle filter: against an exact Kalman filter, scan == steps, vmap == each alone,
invalid frames and recovery after a gap through the re-initialisation hook."""

from __future__ import annotations

import math
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.reference.tracker_ref import kalman_filter
from tracker.filter import (
    Estimate,
    FilterParams,
    FunctionModel,
    ParticleFilter,
    stack_states,
)

# --- one toy model for every test: a 1-D random walk observed with Gaussian noise ---------------
# x_t = x_{t-1} + N(0, q^2), y_t = x_t + N(0, r^2): linear-Gaussian, so the exact posterior is a
# Kalman filter's. It also has a re-initialisation hook (draw around the observation) and an aux
# (the last valid observation and a count of weighted frames) to check that the per-frame memory
# flows and is held on frames without an estimate. All tests share its shapes (N_PARTICLES
# particles, N_FRAMES frames), so the step, the scan and the vmap compile once each.

N_PARTICLES = 1000
N_FRAMES = 40
Q_SD = 0.1
R_SD = 0.2
P0_SD = 0.3  # initial belief N(0, P0_SD^2)


def rw_propagate(params, x, key):
    return x + params["q"] * jax.random.normal(key, x.shape, x.dtype)


def rw_log_likelihood(params, x, y, aux):
    # The full Gaussian log density (with its constant), so that log_marginal is log p(y_t | y_<t).
    r = params["r"]
    ll = -0.5 * ((y[0] - x[:, 0]) / r) ** 2 - jnp.log(r) - 0.5 * math.log(2 * math.pi)
    return ll, {"last": y[0], "count": aux["count"] + 1}


def rw_reinit(params, y, aux, key):
    # Draw around the observation alone (for volpose: around the back-mapped latent points).
    n = params["n"].shape[0]
    return y[0] + params["r"] * jax.random.normal(key, (n, 1), jnp.float32), aux


RW_PARAMS = {"q": jnp.float32(Q_SD), "r": jnp.float32(R_SD), "n": jnp.zeros(N_PARTICLES)}
RW_AUX = {"last": jnp.float32(0.0), "count": jnp.int32(0)}
# Re-initialise when the best particle is more than ~6 observation sds away
# (-0.5 * 6^2 - log(r sqrt(2 pi)) ~ -17). Resample only below ESS = n/2, so that frames which
# carry weights over are exercised too.
RW_CONFIG = FilterParams(resample_threshold=0.5, reinit_log_likelihood=-17.0)
RW_MODEL = FunctionModel(rw_propagate, rw_log_likelihood, rw_reinit)
RW_MODEL_NO_REINIT = FunctionModel(rw_propagate, rw_log_likelihood)


@pytest.fixture(scope="module")
def rw_filter():
    return ParticleFilter(RW_MODEL, RW_PARAMS, config=RW_CONFIG)


def init_rw(pf, rng):
    return pf.init(P0_SD * rng.normal(size=(N_PARTICLES, 1)), aux=RW_AUX)


def test_matches_kalman_filter(rw_filter, global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    x = P0_SD * rng.normal() + np.cumsum(Q_SD * rng.normal(size=N_FRAMES))
    ys = (x + R_SD * rng.normal(size=N_FRAMES))[:, None]
    means, covs, loglik = kalman_filter([[1.0]], [[Q_SD**2]], [[1.0]], [[R_SD**2]], [0.0],
                                        [[P0_SD**2]], ys)
    # The hook off (threshold -inf; the thresholds are traced, so this reuses the compiled run):
    # the comparison is with the plain bootstrap filter.
    pf = replace(rw_filter, config=replace(RW_CONFIG, reinit_log_likelihood=-math.inf))
    _, est = pf.run(init_rw(pf, rng), jnp.asarray(ys, jnp.float32), np.ones(N_FRAMES, bool),
                    jax.random.key(global_random_seed))
    sd = np.sqrt(covs[:, 0, 0])  # exact posterior sd, ~0.08 after a few frames
    z = (np.asarray(est.mean)[:, 0] - means[:, 0]) / sd
    # Monte Carlo error of the weighted mean is about sd / sqrt(ESS) (ESS ~ 500-1000), plus
    # resampling noise carried over frames. Measured over seeds 0-99: mean |z| <= 0.057
    # (average 0.035), max |z| <= 0.32. The bounds are ~2.5x and ~2x those; a filter that ignored
    # the observations (or the dynamics) is off by z ~ 1 or more.
    assert np.mean(np.abs(z)) < 0.15
    assert np.max(np.abs(z)) < 0.6
    # The spread matches the exact posterior sd: mean relative error <= 0.030 over seeds 0-99
    # (about 1 / sqrt(2 ESS)); bound ~2.5x that.
    assert np.mean(np.abs(np.asarray(est.std)[:, 0] / sd - 1.0)) < 0.08
    # sum_t log p(y_t | y_<t) is the log-likelihood of the whole sequence (this checks the
    # bookkeeping of the prior weights across frames that do not resample). The PF estimate is
    # off by sd 0.19 nats (max 0.46, bias -0.02) over seeds 0-99; bound 1.0 nats (5 sd), while
    # a missing normalising term would be off by 40 * 0.69 = 28 nats.
    assert float(np.sum(est.log_marginal)) == pytest.approx(loglik, abs=1.0)
    assert bool(np.all(est.has_estimate)) and not bool(np.any(est.reinitialised))
    ess = np.asarray(est.ess)
    np.testing.assert_array_equal(np.asarray(est.resampled), ess < 0.5 * N_PARTICLES)
    assert np.all((ess >= 1.0) & (ess <= N_PARTICLES * (1 + 1e-5)))


def gap_sequence(rng, n_frames=N_FRAMES, gap=(15, 25), before=0.0, after=5.0):
    """Target at ``before``, absent in frames [gap), back at ``after`` (it moved meanwhile)."""
    truth = np.where(np.arange(n_frames) < gap[0], before, after).astype(np.float32)
    ys = truth + R_SD * rng.normal(size=n_frames).astype(np.float32)
    valid = np.ones(n_frames, bool)
    valid[gap[0] : gap[1]] = False
    ys[~valid] = np.nan  # garbage in invalid frames must not leak into the estimates
    return truth, ys[:, None], valid


def _assert_trees_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def gap_run(rw_filter):
    rng = np.random.default_rng(7)
    truth, ys, valid = gap_sequence(rng)
    state = init_rw(rw_filter, rng)
    key = jax.random.key(123)
    final, est = rw_filter.run(state, ys, valid, key)
    return state, truth, ys, valid, key, final, est


def test_scan_equals_frame_by_frame(rw_filter, gap_run):
    """The live step and the scan are two compiled programs: XLA may order a reduction
    differently in each (and differently on another CPU), which with resampling on can move a
    systematic-resampling point across a CDF step. So they are compared with resampling off
    (the threshold is traced: no recompilation), to the float32 tolerance of the vmap checks
    below (:data:`VMAP_RTOL`)."""
    pf = _no_resampling(rw_filter)
    state, _, ys, valid, key, _, _ = gap_run
    final, est = pf.run(state, ys, valid, key)
    s, per_frame = state, []
    for t in range(len(valid)):
        s, e = pf.step(s, ys[t], bool(valid[t]), key)  # the same key: frames are folded in
        per_frame.append(e)
    stacked = jax.tree.map(lambda *x: np.stack(x), *per_frame)
    for got, want in zip(jax.tree.leaves((stacked, s)), jax.tree.leaves((est, final)),
                         strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=VMAP_RTOL,
                                   atol=VMAP_ATOL)
    assert int(final.frame) == len(valid)


def test_invalid_frames_flagged_and_recovery_after_gap(gap_run):
    _, truth, _, valid, _, _, est = gap_run
    for leaf in jax.tree.leaves(est):
        leaf = np.asarray(leaf)
        if leaf.dtype.kind == "f":
            assert not np.isnan(leaf).any(), "NaN in an estimate"
    has = np.asarray(est.has_estimate)
    np.testing.assert_array_equal(has, valid)
    assert np.all(np.isneginf(np.asarray(est.log_marginal)[~valid]))
    mean = np.asarray(est.mean)[:, 0]
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(np.asarray(est.std)))
    # aux: held through the gap (the count of weighted frames stops, "last" keeps frame 14).
    count = np.asarray(est.aux["count"])
    # (On a re-initialised frame the new particles are weighted from reinit's aux, which here is
    # the previous frame's, so the count still goes up by one.)
    np.testing.assert_array_equal(count, np.cumsum(valid))
    assert np.all(np.asarray(est.aux["last"])[15:25] == np.asarray(est.aux["last"])[14])
    # The first frame after the gap is 5 m (25 observation sds) from every particle: the hook
    # fires there and only there, and the error is back to its pre-gap level at once.
    reinit = np.asarray(est.reinitialised)
    assert reinit[25] and reinit.sum() == 1
    err = np.abs(mean - truth)
    before, after = err[5:15].mean(), err[26:].mean()
    assert after < 2.0 * before + 0.05, (before, after)


def test_without_reinit_the_filter_does_not_recover(gap_run, rw_filter):
    # The same run with the hook switched off (threshold -inf): the particles, ~0.3 m around 0
    # after the gap, cannot explain a target at 5 m and the estimate lags far behind. This is
    # what the hook is for.
    state, truth, ys, valid, key, _, est = gap_run
    off = replace(rw_filter, config=replace(RW_CONFIG, reinit_log_likelihood=-math.inf))
    _, est_off = off.run(state, ys, valid, key)
    err_off = np.abs(np.asarray(est_off.mean)[26:31, 0] - truth[26:31]).mean()
    err_hook = np.abs(np.asarray(est.mean)[26:31, 0] - truth[26:31]).mean()
    assert err_off > 1.0 > 5 * err_hook
    assert not bool(np.any(est_off.reinitialised))


def pf_init_weights(pf, state, log_weights):
    return pf.init(state.particles, aux=state.aux, log_weights=log_weights)


def test_invalid_frame_propagates_only(rw_filter):
    rng = np.random.default_rng(0)
    state = init_rw(rw_filter, rng)
    # Uneven weights (ESS ~ 0.9 n, above the resampling threshold) and a later frame index.
    state = replace(pf_init_weights(rw_filter, state, 0.3 * rng.normal(size=N_PARTICLES)),
                    frame=jnp.int32(3))
    key = jax.random.key(5)
    new, est = rw_filter.step(state, jnp.array([jnp.nan]), False, key)
    assert not bool(est.has_estimate) and not bool(est.reinitialised)
    # Weights untouched; particles are exactly the propagated ones (same key split as the step).
    np.testing.assert_array_equal(new.log_weights, state.log_weights)
    k_prop = jax.random.fold_in(key, 3 * 3)  # the step's propagation key: fold_in(key, 3 t)
    np.testing.assert_allclose(new.particles, rw_propagate(RW_PARAMS, state.particles, k_prop),
                               rtol=1e-6, atol=1e-7)
    _assert_trees_equal(new.aux, state.aux)
    assert int(new.frame) == 4


def test_init_from_observation(rw_filter):
    state = rw_filter.init_from_observation(jnp.array([3.0]), jax.random.key(4), aux=RW_AUX)
    x = np.asarray(state.particles)[:, 0]
    assert x.shape == (N_PARTICLES,) and abs(x.mean() - 3.0) < 4 * R_SD / math.sqrt(N_PARTICLES)
    assert float(state.ess) == pytest.approx(N_PARTICLES)
    with pytest.raises(ValueError, match="no reinit"):
        ParticleFilter(RW_MODEL_NO_REINIT, RW_PARAMS).init_from_observation(
            jnp.array([3.0]), jax.random.key(4))


def test_degenerate_frame_gives_no_estimate_not_nan(rw_filter):
    # A "valid" frame whose observation is corrupt (NaN): every particle's log-likelihood is NaN,
    # the hook fires, its particles (drawn around NaN) fail too, so the old belief is kept and
    # the frame has no estimate.
    state = init_rw(rw_filter, np.random.default_rng(2))
    new, est = rw_filter.step(state, jnp.array([jnp.nan]), True, jax.random.key(0))
    assert not bool(est.has_estimate) and not bool(est.reinitialised)
    for leaf in jax.tree.leaves((new, est)):
        assert not np.isnan(np.asarray(leaf)).any()
    np.testing.assert_array_equal(new.log_weights, state.log_weights)


# vmap computes the same float32 operations, but XLA may order a batched reduction (logsumexp, the
# cumulative sum of the weights) differently, which moves a weight by an ulp. With resampling on,
# such an ulp can move a systematic-resampling point across a CDF step now and then (more often
# with many particles), after which the two runs are different but equally valid samples. So the
# vmap checks switch resampling off (the threshold is traced: no recompilation) and compare to a
# float32 tolerance; the re-initialisation hook stays on (its decision is robust to an ulp).
# Resampling itself is checked statistically above and by tests/tracker/test_resampling.py.
VMAP_RTOL, VMAP_ATOL = 1e-4, 1e-5


def _no_resampling(pf):
    return replace(pf, config=replace(pf.config, resample_threshold=0.0))


def _assert_batch_equals(est, b, est_b):
    for got, want in zip(jax.tree.leaves(jax.tree.map(lambda x: x[b], est)),
                         jax.tree.leaves(est_b), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=VMAP_RTOL,
                                   atol=VMAP_ATOL)


def test_vmap_over_sequences_equals_each_alone(rw_filter):
    pf = _no_resampling(rw_filter)
    rng = np.random.default_rng(11)
    seqs = [gap_sequence(rng, gap=(4, 7), after=a) for a in (4.0, -4.0)]
    states = [init_rw(pf, rng) for _ in seqs]
    keys = jax.random.split(jax.random.key(9), 2)
    ys = np.stack([s[1] for s in seqs])
    valid = np.stack([s[2] for s in seqs])
    finals, est = pf.run_batch(stack_states(states), ys, valid, keys)
    assert bool(np.all(np.asarray(est.reinitialised)[:, 7]))  # both come back elsewhere
    for b in range(2):
        final_b, est_b = pf.run(states[b], ys[b], valid[b], keys[b])
        _assert_batch_equals(est, b, est_b)
        _assert_batch_equals(finals, b, final_b)
    # The two sequences really differ (the batch did not run one of them twice).
    assert abs(float(est.mean[0, -1, 0]) - float(est.mean[1, -1, 0])) > 4.0


def test_new_params_reuse_the_compiled_run(rw_filter, gap_run):
    # The model's arrays are traced: another configuration of the same shapes (here the process
    # noise) runs through the same compiled scan and really changes the answer.
    from tracker import filter as pf_mod

    pf = _no_resampling(rw_filter)
    state, _, ys, valid, key, _, _ = gap_run
    _, est_a = pf.run(state, ys, valid, key)
    compiled = pf_mod._run_jit._cache_size()
    _, est_b = replace(pf, params={**RW_PARAMS, "q": jnp.float32(0.4)}).run(state, ys, valid, key)
    assert pf_mod._run_jit._cache_size() == compiled
    assert np.max(np.abs(np.asarray(est_a.mean) - np.asarray(est_b.mean))) > 0.05


def test_pytree_particles_and_dtypes_under_x64():
    # Particles as a dict of arrays; float32 state and estimates even with x64 switched on.
    def propagate(params, p, key):
        return {"x": p["x"] + jax.random.normal(key, p["x"].shape, p["x"].dtype), "h": p["h"]}

    def log_likelihood(params, p, y, aux):
        return -0.5 * jnp.sum((p["x"] - y) ** 2, axis=1) - 0.5 * p["h"] ** 2, aux

    pf = ParticleFilter(FunctionModel(propagate, log_likelihood), {})
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        state = pf.init({"x": rng.normal(size=(N_PARTICLES, 2)), "h": rng.normal(size=N_PARTICLES)})
        new, est = pf.step(state, np.array([0.5, -0.5]), True, jax.random.key(2))
        for leaf in jax.tree.leaves((new, est)):
            assert leaf.dtype in (jnp.float32, jnp.bool_, jnp.int32), leaf.dtype
        # No reinit hook and an impossible observation (-inf for every particle): no estimate,
        # the belief is kept, nothing is NaN.
        new2, est2 = pf.step(new, np.array([np.inf, 0.0]), True, jax.random.key(3))
        assert not bool(est2.has_estimate)
        assert all(not np.isnan(np.asarray(x)).any() for x in jax.tree.leaves((new2, est2)))
        np.testing.assert_array_equal(new2.log_weights, new.log_weights)
    assert isinstance(est, Estimate) and est.mean["x"].shape == (2,) and est.std["h"].shape == ()
    w = np.exp(np.asarray(state.log_weights) + 0)  # uniform prior
    assert float(est.ess) <= N_PARTICLES and np.isclose(w.sum(), 1.0, rtol=1e-5)


def test_bad_models_and_inputs(rw_filter):
    with pytest.raises(ValueError, match="resampling scheme"):
        FilterParams(scheme="bogus")
    with pytest.raises(ValueError, match="resample_threshold"):
        FilterParams(resample_threshold=1.5)
    with pytest.raises(ValueError, match="callable"):
        ParticleFilter(object(), {})
    wrong = FunctionModel(rw_propagate, lambda p, x, y, aux: (jnp.zeros(3), aux))
    pf = ParticleFilter(wrong, RW_PARAMS)
    state = pf.init(jnp.zeros((N_PARTICLES, 1)), aux=RW_AUX)
    with pytest.raises(ValueError, match=r"expected \(1000,\)"):
        pf.step(state, jnp.zeros(1), True, jax.random.key(0))
    state = rw_filter.init(jnp.zeros((N_PARTICLES, 1)), aux=RW_AUX)
    with pytest.raises(ValueError, match="leading axes"):
        rw_filter.run(state, jnp.zeros((5, 1)), np.ones(4, bool), jax.random.key(0))
    with pytest.raises(ValueError, match="valid must be"):
        rw_filter.step(state, jnp.zeros(1), 1.0, jax.random.key(0))
    with pytest.raises(ValueError, match="jax.random key"):
        rw_filter.step(state, jnp.zeros(1), True, 42)
