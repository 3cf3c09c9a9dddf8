"""GPDM objective: jax.grad against central finite differences; input checks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.linalg import solve_triangular

import gpdm_jax  # noqa: F401  (float64)
from gpdm_jax import GPDM, _objective
from gpdm_jax.gpdm import dynamics_pairs

FD_STEP = 1e-5
FD_RTOL = 1e-6  # central differences on f ~ 1e2-1e3: truncation ~h^2, round-off ~1e-16 f / h


def test_gradient_matches_finite_differences(global_random_seed):
    """Directional derivatives along random directions, all parameters at once, with floors on."""
    rng = np.random.default_rng(global_random_seed)
    # Same shapes as reference case a (N=40, D=12, d=3) so the compiled function is reused.
    N, D, d = 40, 12, 3
    X = 0.7 * rng.standard_normal((N, d))
    Y = np.tanh(X @ rng.standard_normal((d, D))) + 0.05 * rng.standard_normal((N, D))
    Y -= Y.mean(0)
    segments = [0, 17]
    in_idx, out_idx = dynamics_pairs(segments, N)
    base = (
        jnp.asarray(Y),
        jnp.asarray(in_idx),
        jnp.asarray(out_idx),
        jnp.asarray(np.array(segments, dtype=np.int32)),
        4.0,
        1.0,
        1e6,
        1e-6,
        1e-4,
        1e-10,
    )
    obs = {"log_lengthscale": 0.2, "log_variance": -0.1, "log_noise": -3.0}
    dyn = {"log_linear": -0.5, "log_lengthscale": 0.3, "log_variance": -0.2, "log_noise": -4.0}
    log_w = 0.3 * rng.standard_normal(D)

    def pack(v):
        i = N * d
        Xv = v[:i].reshape(N, d)
        o = dict(zip(obs, v[i : i + 3], strict=True))
        dy = dict(zip(dyn, v[i + 3 : i + 7], strict=True))
        return Xv, o, dy, v[i + 7 :]

    v0 = np.concatenate([X.ravel(), list(obs.values()), list(dyn.values()), log_w])

    def f_and_g(v):
        f, g = _objective.value_and_grad_parts_jit(*[_j(a) for a in pack(v)], *base)
        gX, go, gd, gw = g
        flat = np.concatenate(
            [
                np.asarray(gX).ravel(),
                [float(go[k]) for k in obs],
                [float(gd[k]) for k in dyn],
                np.asarray(gw),
            ]
        )
        return float(f), flat

    _, g = f_and_g(v0)
    for _ in range(3):
        u = rng.standard_normal(v0.size)
        u /= np.linalg.norm(u)
        fd = (f_and_g(v0 + FD_STEP * u)[0] - f_and_g(v0 - FD_STEP * u)[0]) / (2 * FD_STEP)
        np.testing.assert_allclose(g @ u, fd, rtol=FD_RTOL, atol=1e-6)


def _j(a):
    if isinstance(a, dict):
        return {k: jnp.float64(v) for k, v in a.items()}
    return jnp.asarray(a)


def test_pairs_never_cross_sequence_starts():
    in_idx, out_idx = dynamics_pairs([0, 5, 9], 12)
    np.testing.assert_array_equal(out_idx, [1, 2, 3, 4, 6, 7, 8, 10, 11])
    np.testing.assert_array_equal(in_idx, out_idx - 1)


@pytest.mark.parametrize("segments", [[1], [0, 0], [0, 12], [[0]]])
def test_bad_segments_refused(segments):
    with pytest.raises(ValueError, match="segments"):
        dynamics_pairs(segments, 12)


def test_fit_refuses_bad_input():
    with pytest.raises(ValueError, match="finite"):
        GPDM(2).fit(np.full((10, 3), np.nan))
    with pytest.raises(ValueError, match="latent_dim"):
        GPDM(12).fit(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="optimiser"):
        GPDM(2, optimiser="adam").fit(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="not fitted"):
        GPDM(2).posterior()


def test_blocked_triangular_inverse_matches_numpy(global_random_seed):
    """The 2 x 2 block recursion (odd and even splits, several levels) against numpy's inverse."""
    rng = np.random.default_rng(global_random_seed)
    n = 37  # 37 -> 18 + 19 -> 9, 9, 9, 10 with base 10: three levels, uneven halves
    U = np.triu(rng.standard_normal((n, n))) + n * np.eye(n)
    got = np.asarray(jax.jit(lambda U: _objective._triu_inverse(U, base=10))(jnp.asarray(U)))
    np.testing.assert_allclose(got, np.linalg.inv(U), rtol=1e-12, atol=1e-14)
    assert np.all(np.tril(got, -1) == 0.0)


def test_logdet_quad_derivative_matches_cholesky_autodiff(global_random_seed):
    """The written-out derivative of (log|K|, b_k^T K^-1 b_k) against autodiff through the
    Cholesky factor (the plain formula, traced), in reverse and forward mode."""

    def plain(K, B):
        L = jnp.linalg.cholesky(K)
        Z = solve_triangular(L, B, lower=True)
        return 2.0 * jnp.sum(jnp.log(jnp.diag(L))), jnp.sum(Z * Z, axis=0)

    def derivatives(fn):
        @jax.jit
        def run(K, B, c, dK, dB):
            def scalar(K, B):
                logdet, q = fn(K, B)
                return 0.7 * logdet + jnp.dot(c, q)

            # primal and tangent of the JVP: the rule computes its own value (from K^-1)
            return jax.grad(scalar, argnums=(0, 1))(K, B), jax.jvp(fn, (K, B), (dK, dB))

        return run

    rng = np.random.default_rng(global_random_seed)
    n, p = 200, 5  # above the recursion base (192), so the blocked inverse is exercised
    A = rng.standard_normal((n, n + 3))
    S = rng.standard_normal((n, n))
    inputs = (
        jnp.asarray(A @ A.T / n + 0.1 * np.eye(n)),
        jnp.asarray(rng.standard_normal((n, p))),
        jnp.asarray(rng.standard_normal(p)),
        jnp.asarray(S + S.T),
        jnp.asarray(rng.standard_normal((n, p))),
    )
    got = derivatives(_objective._chol_logdet_quad)(*inputs)
    want = derivatives(plain)(*inputs)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9 * float(jnp.abs(w).max()))


def _small_problem(rng):
    """Reference case a's shapes (N=40, D=12, d=3, two sequences), floors and jitter on."""
    N, D, d = 40, 12, 3
    X = 0.7 * rng.standard_normal((N, d))
    Y = np.tanh(X @ rng.standard_normal((d, D))) + 0.05 * rng.standard_normal((N, D))
    in_idx, out_idx = dynamics_pairs([0, 17], N)
    consts = (jnp.asarray(Y - Y.mean(0)), jnp.asarray(in_idx), jnp.asarray(out_idx),
              jnp.asarray(np.array([0, 17], dtype=np.int32)), 4.0, 1.0, 1e6, 1e-6, 1e-4, 1e-10)
    obs = _j({"log_lengthscale": 0.2, "log_variance": -0.1, "log_noise": -3.0})
    dyn = _j({"log_linear": -0.5, "log_lengthscale": 0.3, "log_variance": -0.2, "log_noise": -4.0})
    return jnp.asarray(X), obs, dyn, jnp.asarray(0.3 * rng.standard_normal(D)), consts


def test_written_out_gradient_matches_autodiff(global_random_seed):
    """The objective's own reverse rule against jax.grad of the sum of gpdm_terms (plain
    autodiff through the kernels and the Cholesky-based log-determinant rule), with the
    closed-form w (the finite-difference and reference tests cover the joint w)."""
    X, obs, dyn, _, consts = _small_problem(np.random.default_rng(global_random_seed))
    log_w = None
    auto = jax.jit(jax.value_and_grad(
        lambda *a: sum(v for k, v in _objective.gpdm_terms(*a).items() if k != "w"),
        argnums=(0, 1, 2, 3)))
    f_want, g_want = auto(X, obs, dyn, log_w, *consts)
    f_got, g_got = _objective.value_and_grad_parts_jit(X, obs, dyn, log_w, *consts)
    np.testing.assert_allclose(float(f_got), float(f_want), rtol=1e-12)
    scale = max(float(jnp.abs(g).max()) for g in jax.tree.leaves(g_want))
    assert jax.tree.structure(g_got) == jax.tree.structure(g_want)
    for got, want in zip(jax.tree.leaves(g_got), jax.tree.leaves(g_want), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-11 * scale)


def test_blocked_inverse_matches_numpy(global_random_seed):
    """log|K| and K^-1 from the blocked Cholesky inverse (two levels, uneven halves)."""
    rng = np.random.default_rng(global_random_seed)
    n = 37
    A = rng.standard_normal((n, n + 2))
    K = A @ A.T / n + 0.05 * np.eye(n)
    logdet, Kinv = jax.jit(lambda K: _objective._logdet_inverse(K, base=10))(jnp.asarray(K))
    np.testing.assert_allclose(float(logdet), np.linalg.slogdet(K)[1], rtol=1e-12)
    np.testing.assert_allclose(Kinv, np.linalg.inv(K), rtol=1e-9, atol=1e-10 * np.abs(Kinv).max())
    np.testing.assert_array_equal(np.asarray(Kinv), np.asarray(Kinv).T)


def test_objective_terms_are_values_only():
    """Differentiating a single term, or w.r.t. the data, is refused rather than wrong."""
    X, obs, dyn, _, consts = _small_problem(np.random.default_rng(0))
    # Traced under jit: both refusals come while tracing, before anything runs.
    with pytest.raises(TypeError, match="values only"):
        jax.jit(jax.grad(lambda X: _objective.neg_log_posterior_and_terms(
            X, obs, dyn, None, *consts)[1]["obs_quad"]))(X)
    with pytest.raises(TypeError, match="not Y"):
        jax.jit(jax.grad(
            lambda Y: _objective.neg_log_posterior(X, obs, dyn, None, Y, *consts[1:])))(consts[0])
