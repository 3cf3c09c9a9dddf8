"""The tracker's per-frame kernels: folded GP means (exact and through a subset of points),
farthest-point subsets and Box-Muller normal draws."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from gpdm_jax.gp import make_posterior
from tests.reference.gp_ref import gp_predict_ref, linear_ref, rbf_ref
from tracker._kernels import farthest_points, gp_mean, mean_gp, standard_normal


def _posterior(rng, kernel):
    params = {
        "rbf": {"log_lengthscale": jnp.float64(rng.uniform(-0.3, 0.7)),
                "log_variance": jnp.float64(rng.uniform(-1.0, 0.5))},
        "linear": {"log_variance": jnp.float64(rng.uniform(-2.0, -1.0))},
        "white": {"log_variance": jnp.float64(rng.uniform(-4.0, -2.0))},
    }
    params = {k: v for k, v in params.items() if k in kernel}
    X = rng.standard_normal((30, 4)) * 1.5
    Y = rng.standard_normal((30, 3)) + 2.0
    post = make_posterior(kernel, params, X, Y, y_mean=Y.mean(0), jitter=0.0)
    return post, params, X, Y


def _dense(params, A, B):
    p = {k: {n: float(v) for n, v in d.items()} for k, d in params.items()}
    out = np.zeros((len(A), len(B)))
    if "rbf" in p:
        out += rbf_ref(A, B, np.exp(p["rbf"]["log_lengthscale"]), np.exp(p["rbf"]["log_variance"]))
    if "linear" in p:
        out += linear_ref(A, B, np.exp(p["linear"]["log_variance"]))
    return out


@pytest.mark.parametrize("kernel", [("rbf", "linear", "white"), ("rbf", "white"),
                                    ("linear", "white")])
def test_folded_mean_matches_the_closed_form(global_random_seed, kernel):
    rng = np.random.default_rng(global_random_seed)
    post, params, X, Y = _posterior(rng, kernel)
    Xs = np.concatenate([rng.standard_normal((5, 4)) * 1.5, X[:3]])
    noise = float(np.exp(params["white"]["log_variance"]))
    K = _dense(params, X, X) + noise * np.eye(len(X))
    kss = np.diag(_dense(params, Xs, Xs))
    ref, _ = gp_predict_ref(K, _dense(params, Xs, X), kss, Y, Y.mean(0))
    # float64 folding: the algebra is exact up to rounding.
    np.testing.assert_allclose(gp_mean(mean_gp(post, jnp.float64), Xs), ref, rtol=1e-9,
                               atol=1e-9)
    # float32 (the tracker's precision): relative to the spread of the outputs.
    got = np.asarray(gp_mean(mean_gp(post), Xs))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, ref, atol=2e-4 * np.abs(ref).max())


def test_mean_through_all_points_is_the_exact_mean(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    post, *_ = _posterior(rng, ("rbf", "linear", "white"))
    exact = mean_gp(post, jnp.float64)
    for points in (30, 31, 1000):
        folded = mean_gp(post, jnp.float64, points=points)
        for a, b in zip(jax.tree.leaves(folded), jax.tree.leaves(exact), strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kernel", [("rbf", "linear", "white"), ("rbf", "white")])
def test_mean_through_a_subset_is_the_least_squares_fit(global_random_seed, kernel):
    rng = np.random.default_rng(global_random_seed)
    post, params, X, Y = _posterior(rng, kernel)
    m = 12
    sub = farthest_points(X, m)
    # Reference: the RBF part's weights as an augmented least-squares problem
    # min |K_nm a - f|^2 + lam a^T K_mm a  =  min |[K_nm; sqrt(lam) R] a - [f; 0]|^2
    # with K_mm = R^T R, then the mean at new points by dense kernels.
    ell = np.exp(float(params["rbf"]["log_lengthscale"]))
    s2 = np.exp(float(params["rbf"]["log_variance"]))
    K_nn = rbf_ref(X, X, ell, s2)
    f = K_nn @ np.asarray(post.alpha)
    K_nm, K_mm = K_nn[:, sub], K_nn[np.ix_(sub, sub)]
    R = np.linalg.cholesky(K_mm + 1e-12 * s2 * np.eye(m)).T
    lam = 1e-6 * s2
    A = np.concatenate([K_nm, np.sqrt(lam) * R])
    a = np.linalg.lstsq(A, np.concatenate([f, np.zeros((m, f.shape[1]))]), rcond=None)[0]
    Xs = np.concatenate([rng.standard_normal((5, 4)) * 1.5, X[:3]])
    lin = np.zeros((len(Xs), Y.shape[1]))
    if "linear" in kernel:
        lin = linear_ref(Xs, X, np.exp(float(params["linear"]["log_variance"]))) @ np.asarray(
            post.alpha)
    ref = rbf_ref(Xs, X[sub], ell, s2) @ a + lin + np.asarray(post.y_mean)
    got = np.asarray(gp_mean(mean_gp(post, jnp.float64, points=m), Xs))
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


def test_mean_through_a_subset_approaches_the_exact_mean():
    # A smooth function of densely sampled 1-D inputs: a few well-spread points carry it.
    rng = np.random.default_rng(0)
    X = np.sort(rng.uniform(-3, 3, 200))[:, None]
    Y = np.sin(X) + 0.01 * rng.standard_normal(X.shape)
    params = {"rbf": {"log_lengthscale": jnp.float64(0.0), "log_variance": jnp.float64(0.0)},
              "white": {"log_variance": jnp.float64(np.log(1e-4))}}
    post = make_posterior(("rbf", "white"), params, X, Y, y_mean=Y.mean(0), jitter=0.0)
    Xs = np.linspace(-3, 3, 101)[:, None]
    exact = np.asarray(gp_mean(mean_gp(post, jnp.float64), Xs))
    errors = [np.abs(np.asarray(gp_mean(mean_gp(post, jnp.float64, points=m), Xs)) - exact).max()
              for m in (5, 10, 20)]
    assert errors[2] < 1e-3 and errors[2] < errors[1] < errors[0]


def test_mean_with_a_tolerance_takes_the_fewest_points_that_meet_it():
    from tracker._kernels import _SUBSET_SIZES

    rng = np.random.default_rng(1)
    X = np.sort(rng.uniform(-3, 3, 300))[:, None]
    Y = np.sin(2 * X) + 0.01 * rng.standard_normal(X.shape)
    params = {"rbf": {"log_lengthscale": jnp.float64(np.log(0.4)),
                      "log_variance": jnp.float64(0.0)},
              "white": {"log_variance": jnp.float64(np.log(1e-4))}}
    post = make_posterior(("rbf", "white"), params, X, Y, y_mean=Y.mean(0), jitter=0.0)
    probes = np.repeat(X, 2, axis=0) + 0.05 * rng.standard_normal((600, 1))
    check = probes[1::2]
    exact = np.asarray(gp_mean(mean_gp(post, jnp.float64), check))
    spread = float(np.mean(np.std(exact - np.asarray(post.y_mean), axis=0)))

    def error(m):
        got = np.asarray(gp_mean(mean_gp(post, jnp.float64, points=m, probes=probes), check))
        return float(np.sqrt(np.mean((got - exact) ** 2)))

    tol = 1e-3
    chosen = mean_gp(post, jnp.float64, tolerance=tol, probes=probes).alpha.shape[0]
    assert chosen in _SUBSET_SIZES and chosen < len(X)
    assert error(chosen) <= tol * spread
    smaller = [m for m in _SUBSET_SIZES if m < chosen]
    assert not smaller or error(smaller[-1]) > tol * spread
    # A tolerance no subset meets: the exact mean.
    assert mean_gp(post, jnp.float64, tolerance=1e-12, probes=probes).alpha.shape[0] == len(X)


def test_farthest_points_by_hand():
    X = np.arange(11.0)[:, None]  # 0..10: the mean is 5, then 0 (tie with 10: lowest), then 10
    assert farthest_points(X, 1).tolist() == [5]
    assert farthest_points(X, 3).tolist() == [0, 5, 10]
    # then 2, 3, 7 and 8 lie 2 from the subset: 2 (the lowest), after which 7
    assert farthest_points(X, 5).tolist() == [0, 2, 5, 7, 10]
    assert farthest_points(X, 50).tolist() == list(range(11))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 40), st.integers(1, 3))
def test_farthest_points_cover_the_set(seed, n, q):
    X = np.random.default_rng(seed).standard_normal((n, q))
    m = max(1, n // 3)
    idx = farthest_points(X, m)
    assert len(idx) == len(set(idx.tolist())) == m and np.all(np.diff(idx) > 0)
    # Every point lies within the covering radius r of the subset, and the chosen points are
    # at least r apart: each was the farthest point when it was chosen.
    d = np.sqrt(np.sum((X[:, None] - X[None, idx]) ** 2, axis=-1))
    r = d.min(axis=1).max()
    if m > 1:
        pair = d[idx]
        np.fill_diagonal(pair, np.inf)
        assert pair.min() >= r - 1e-12


def test_folded_mean_rejects_other_kernels():
    class Fake:
        kernel = ("matern",)

    with pytest.raises(ValueError, match="rbf, linear and white"):
        mean_gp(Fake())


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_standard_normal_is_standard_normal(global_random_seed, dtype):
    key = jax.random.key(global_random_seed)
    z = np.asarray(standard_normal(key, (20001,), dtype))
    assert z.shape == (20001,) and z.dtype == dtype and np.all(np.isfinite(z))
    # Kolmogorov-Smirnov at 20001 draws: a wrong scale or shape gives p ~ 0.
    assert stats.kstest(z, "norm").pvalue > 1e-4
    assert abs(z.mean()) < 0.04 and abs(z.std() - 1.0) < 0.03
    # The two halves (cosine and sine of the same radius) are uncorrelated.
    half = len(z) // 2
    assert abs(np.corrcoef(z[:half], z[half:2 * half])[0, 1]) < 0.05


def test_standard_normal_shape_and_keys():
    key = jax.random.key(3)
    a = np.asarray(standard_normal(key, (7, 3)))
    assert a.shape == (7, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, np.asarray(standard_normal(key, (7, 3))))
    b = np.asarray(standard_normal(jax.random.key(4), (7, 3)))
    assert not np.allclose(a, b)
    # The largest radius the 24-bit uniforms allow.
    assert np.abs(a).max() <= np.sqrt(48 * np.log(2)) + 1e-6


def test_local_linear_recovers_an_affine_map_and_leaves_the_rows_hull():
    """Targets exactly affine in the rows, more rows than dimensions, a vanishing ridge: the
    local fit is that affine map, evaluated at ``v`` even where ``v`` lies outside the rows'
    convex hull (where any weighted mean of the targets cannot reach)."""
    from tracker._kernels import local_linear

    rng = np.random.default_rng(4)
    rows = rng.normal(size=(40, 5))
    a, B = rng.normal(size=3), rng.normal(size=(5, 3))
    targets = a + rows @ B
    v = rows.max(axis=0) + 0.5  # beyond every row in every coordinate
    d2 = np.sum((rows - v) ** 2, axis=1)
    got = np.asarray(local_linear(jnp.asarray(v), jnp.asarray(d2), jnp.asarray(rows),
                                  jnp.asarray(targets), 20, 1e-12))
    np.testing.assert_allclose(got, a + v @ B, rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(got - targets.mean(0)) > 0.0)


def test_local_linear_against_the_primal_normal_equations():
    """Dual solution = primal normal equations of the weighted ridge, intercept unpenalised."""
    from tracker._kernels import local_linear

    rng = np.random.default_rng(5)
    rows, targets, v = rng.normal(size=(50, 12)), rng.normal(size=(50, 4)), rng.normal(size=12)
    k, ridge = 15, 0.05
    d2 = np.sum((rows - v) ** 2, axis=1)
    idx = np.argsort(d2)[:k]
    w = np.exp(-d2[idx] / np.median(d2[idx]))
    Xa = np.concatenate([np.ones((k, 1)), rows[idx] - v], axis=1)
    A = Xa.T @ (w[:, None] * Xa)
    reg = ridge * np.trace(A) / Xa.shape[1] * np.eye(Xa.shape[1])
    reg[0, 0] = 0.0
    want = np.linalg.solve(A + reg, Xa.T @ (w[:, None] * targets[idx]))[0]
    got = np.asarray(local_linear(jnp.asarray(v), jnp.asarray(d2), jnp.asarray(rows),
                                  jnp.asarray(targets), k, ridge))
    # float64 throughout: a well-conditioned 15 x 15 system
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)
