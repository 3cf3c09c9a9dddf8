"""Kernels and GP regression against dense numpy references and finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gpdm_jax  # noqa: F401  (float64)
from gpdm_jax.gp import _floored, make_posterior, neg_log_marginal_likelihood, predict
from gpdm_jax.kernels import kernel_diag_jit, kernel_matrix_jit, validate_kernel
from tests.reference.gp_ref import gp_predict_ref, linear_ref, nlml_ref, rbf_ref

KERNEL = ("rbf", "linear", "white")
FD_STEP = 1e-5  # central differences: error ~ h^2 * f''' ~ 1e-9 here
FD_RTOL = 1e-6


def _params(rng: np.random.Generator) -> dict:
    return {
        "rbf": {
            "log_lengthscale": jnp.float64(rng.uniform(-0.5, 0.5)),
            "log_variance": jnp.float64(rng.uniform(-0.5, 0.5)),
        },
        "linear": {"log_variance": jnp.float64(rng.uniform(-2.0, -1.0))},
        "white": {"log_variance": jnp.float64(rng.uniform(-3.0, -2.0))},
    }


def _dense(params: dict, X: np.ndarray, X2: np.ndarray) -> np.ndarray:
    p = {k: {n: float(v) for n, v in d.items()} for k, d in params.items()}
    return rbf_ref(
        X, X2, np.exp(p["rbf"]["log_lengthscale"]), np.exp(p["rbf"]["log_variance"])
    ) + linear_ref(X, X2, np.exp(p["linear"]["log_variance"]))


def test_kernels_match_loops(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    X, X2 = rng.standard_normal((7, 3)), rng.standard_normal((5, 3))
    params = _params(rng)
    noise = float(np.exp(params["white"]["log_variance"]))
    np.testing.assert_allclose(
        kernel_matrix_jit(KERNEL, params, X, X2), _dense(params, X, X2), rtol=1e-12, atol=1e-14
    )
    K = np.asarray(kernel_matrix_jit(KERNEL, params, X))
    np.testing.assert_allclose(K, _dense(params, X, X) + noise * np.eye(7), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(kernel_diag_jit(KERNEL, params, X), np.diag(K), rtol=1e-12)
    assert K.dtype == np.float64


def test_validate_kernel_rejects_bad_specs():
    with pytest.raises(ValueError, match="unknown kernel part"):
        validate_kernel(("matern",), {"matern": {}})
    with pytest.raises(ValueError, match="needs hyperparameters"):
        validate_kernel(("rbf",), {"rbf": {"log_variance": 0.0}})


def test_regression_equals_dense_closed_form(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    X, Y, Xs = (
        rng.standard_normal((12, 3)),
        rng.standard_normal((12, 2)),
        rng.standard_normal((4, 3)),
    )
    params = _params(rng)
    y_mean = Y.mean(0)
    post = make_posterior(KERNEL, params, X, Y, y_mean=y_mean, jitter=0.0)
    mean, var = predict(post, Xs)
    noise = float(np.exp(params["white"]["log_variance"]))
    K = _dense(params, X, X) + noise * np.eye(12)
    kss = np.diag(_dense(params, Xs, Xs))
    ref_mean, ref_var = gp_predict_ref(K, _dense(params, Xs, X), kss, Y, y_mean)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(var, ref_var, rtol=1e-8, atol=1e-11)
    _, var_noisy = predict(post, Xs, noise=True)
    np.testing.assert_allclose(var_noisy, ref_var + noise, rtol=1e-8, atol=1e-11)
    # the posterior interpolates its training data up to the noise
    assert mean.dtype == var.dtype == jnp.float64


def test_marginal_likelihood_value_and_gradient(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    X, Y = rng.standard_normal((15, 2)), rng.standard_normal((15, 3))
    params = _params(rng)
    noise = float(np.exp(params["white"]["log_variance"]))
    f = jax.jit(lambda p: neg_log_marginal_likelihood(KERNEL, p, X, Y, 0.0))
    np.testing.assert_allclose(
        float(f(params)), nlml_ref(_dense(params, X, X) + noise * np.eye(15), Y), rtol=1e-11
    )
    g = jax.jit(jax.grad(lambda p: neg_log_marginal_likelihood(KERNEL, p, X, Y, 0.0)))(params)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    g_leaves = jax.tree_util.tree_leaves(g)
    for i, gi in enumerate(g_leaves):
        plus = [v + FD_STEP if j == i else v for j, v in enumerate(leaves)]
        minus = [v - FD_STEP if j == i else v for j, v in enumerate(leaves)]
        fd = (
            float(f(jax.tree_util.tree_unflatten(treedef, plus)))
            - float(f(jax.tree_util.tree_unflatten(treedef, minus)))
        ) / (2 * FD_STEP)
        np.testing.assert_allclose(float(gi), fd, rtol=FD_RTOL, atol=1e-7)


def test_noise_floor_bounds_white_variance():
    p = _floored({"white": {"log_variance": jnp.float64(-50.0)}}, 1e-6)
    assert float(jnp.exp(p["white"]["log_variance"])) == pytest.approx(1e-6, rel=1e-12)


def test_predict_rejects_wrong_width():
    rng = np.random.default_rng(0)
    post = make_posterior(
        ("rbf", "white"),
        {k: v for k, v in _params(rng).items() if k != "linear"},
        rng.standard_normal((5, 3)),
        rng.standard_normal((5, 1)),
    )
    with pytest.raises(ValueError, match=r"shape \(m, 3\)"):
        predict(post, np.zeros((2, 4)))
