"""Resampling: one inverse-CDF kernel against a loop, and the invariants of every scheme."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.reference.tracker_ref import ref_inverse_cdf
from tracker import resampling
from tracker.resampling import SCHEMES, ess, inverse_cdf, resample

N_PARTICLES = 40
N_OTHER = 25  # a second output size (m != n)
N_DRAWS = 400  # repeated resamplings per scheme for the mean-count check (one vmapped call)


def _weights(rng: np.random.Generator, n: int = N_PARTICLES) -> np.ndarray:
    # Uneven weights with a few exact zeros, like a peaked likelihood.
    w = rng.dirichlet(np.full(n, 0.5)).astype(np.float32)
    w[rng.choice(n, size=3, replace=False)] = 0.0
    return w / w.sum()


@jax.jit
def _all_schemes(keys, w):
    """Every scheme, vmapped over keys, at m = n and m = N_OTHER: one compile for the module."""
    out = {}
    for s in SCHEMES:
        out[s] = (jax.vmap(lambda k, s=s: resample(k, w, scheme=s))(keys),
                  jax.vmap(lambda k, s=s: resample(k, w, N_OTHER, scheme=s))(keys))
    return out


@pytest.fixture(scope="module")
def draws(request):
    seed = 42
    w = _weights(np.random.default_rng(seed))
    keys = jax.random.split(jax.random.key(seed), N_DRAWS)
    got = jax.tree.map(np.asarray, _all_schemes(keys, jnp.asarray(w)))
    return w, keys, got


def test_inverse_cdf_matches_reference(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    w = _weights(rng)
    u = rng.random(200).astype(np.float32)
    # Unnormalised weights too: the kernel scales u by the total.
    for scale in (1.0, 37.5):
        got = np.asarray(inverse_cdf(jnp.asarray(u), jnp.asarray(w * scale)))
        np.testing.assert_array_equal(got, ref_inverse_cdf(u, w * scale))
        assert got.dtype == np.int32


def test_inverse_cdf_edges():
    w = jnp.array([0.0, 0.25, 0.0, 0.75, 0.0], jnp.float32)
    # u = 0 and u exactly on a step never pick a zero-weight particle; u -> 1 picks the last
    # positive one (index 3), not the zero-weight index 4.
    u = jnp.array([0.0, 0.25, 0.2499, 0.999999, np.nextafter(np.float32(1), np.float32(0))])
    assert inverse_cdf(u, w).tolist() == [1, 3, 1, 3, 3]


def _check_counts(scheme, idx, w):
    n_draws, m = idx.shape
    assert idx.dtype == np.int32
    assert idx.min() >= 0 and idx.max() < len(w)
    assert not np.isin(idx, np.flatnonzero(w == 0)).any(), "a zero-weight particle was chosen"
    counts = np.stack([np.bincount(row, minlength=len(w)) for row in idx])
    # Unbiasedness: E[count_i] = m W_i. The per-draw variance is at most the multinomial one,
    # m W (1 - W), so the mean over the draws is within 5 standard errors. For tiny weights the
    # total count is ~Poisson with a mean below 1, where the normal bound is too tight in the
    # tail: allow 6 extra selections in all (P < 1e-7 for any weight).
    expected = m * w
    se = np.sqrt(m * w * (1 - w) / n_draws)
    np.testing.assert_array_less(np.abs(counts.mean(axis=0) - expected), 5 * se + 6 / n_draws)
    if scheme in ("systematic", "residual"):
        # Both keep at least floor(m W_i) copies; systematic also at most ceil(m W_i).
        assert np.all(counts >= np.floor(expected - 1e-4))
    if scheme == "systematic":
        assert np.all(counts <= np.ceil(expected + 1e-4))


@pytest.mark.parametrize("scheme", SCHEMES)
def test_indices_in_range_and_mean_counts(scheme, draws):
    w, _, got = draws
    same, other = got[scheme]
    assert same.shape == (N_DRAWS, N_PARTICLES) and other.shape == (N_DRAWS, N_OTHER)
    _check_counts(scheme, same, w)
    _check_counts(scheme, other, w)


def test_mean_counts_for_any_seed(global_random_seed):
    # The same invariants on weights drawn from the seed (reuses the module's compiled call).
    w = _weights(np.random.default_rng(global_random_seed))
    keys = jax.random.split(jax.random.key(global_random_seed), N_DRAWS)
    for scheme, (same, other) in jax.tree.map(np.asarray, _all_schemes(keys, jnp.asarray(w))
                                              ).items():
        _check_counts(scheme, same, w)
        _check_counts(scheme, other, w)


def test_degenerate_weights(draws):
    _, keys, _ = draws
    one_hot = jnp.zeros(N_PARTICLES, jnp.float32).at[7].set(1.0)
    for scheme, (same, other) in _all_schemes(keys[:N_DRAWS], one_hot).items():
        assert np.all(np.asarray(same) == 7) and np.all(np.asarray(other) == 7), scheme


def test_named_functions_equal_resample(draws):
    w, keys, got = draws
    # The module-level names are the same schemes (the vmapped rows are plain calls per key).
    np.testing.assert_array_equal(resampling.systematic(keys[0], jnp.asarray(w)),
                                  got["systematic"][0][0])
    assert resampling.residual is not resampling.systematic


def test_same_indices_with_x64_on(draws):
    # gpdm_jax switches x64 on; float32 weights must still give int32 indices, the same ones.
    w, keys, got = draws
    with jax.enable_x64(True):
        # residual also draws multinomial uniforms; stratified's differ only in their offsets.
        for scheme in ("systematic", "residual"):
            on = resample(keys[0], jnp.asarray(w, jnp.float32), scheme=scheme)
            assert on.dtype == jnp.int32
            np.testing.assert_array_equal(np.asarray(on), got[scheme][0][0])


def test_ess():
    n = 16
    assert float(ess(jnp.zeros(n))) == pytest.approx(n, rel=1e-6)
    assert float(ess(jnp.log(jnp.zeros(n).at[3].set(1.0)))) == pytest.approx(1.0, rel=1e-6)
    rng = np.random.default_rng(2)
    lw = rng.normal(size=n) * 3
    w = np.exp(lw - lw.max())
    expected = w.sum() ** 2 / (w**2).sum()
    # Unnormalised and hugely shifted log-weights: the log-domain formula must not overflow.
    for shift in (0.0, 1e3, -1e3):
        assert float(ess(jnp.asarray(lw + shift, jnp.float32))) == pytest.approx(expected,
                                                                                 rel=1e-4)


def test_bad_input():
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="unknown resampling scheme"):
        resample(key, jnp.ones(3), scheme="bogus")
    with pytest.raises(ValueError, match="not all zero"):
        resample(key, jnp.zeros(3))
    with pytest.raises(ValueError, match="non-negative"):
        resample(key, jnp.array([0.5, -0.1, 0.6]))
    with pytest.raises(ValueError, match=r"shape \(n,\)"):
        resample(key, jnp.ones((2, 2)))
