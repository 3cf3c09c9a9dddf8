"""The tracker's per-frame kernels: folded GP means and Box-Muller normal draws."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from gpdm_jax.gp import make_posterior
from tests.reference.gp_ref import gp_predict_ref, linear_ref, rbf_ref
from tracker._kernels import gp_mean, mean_gp, standard_normal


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
