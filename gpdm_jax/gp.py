"""Exact Gaussian-process regression: one module for every GP of volpose.

The back-mapping (descriptors V -> latent X), the latent-to-pose map (X -> pose latent X_J) and the
two GPs inside a fitted GPDM (latent -> descriptor, x_{t-1} -> x_t) all end as a
:class:`GPPosterior`: a frozen pytree holding the training inputs, the Cholesky factor of the
training covariance and ``alpha = K^{-1} (Y - mean)``. :func:`predict` maps a batch of inputs to
the predictive mean and variance; it is jitted and traceable, so a particle filter can call it
inside its own jitted step.

Regression model (p outputs sharing one kernel, Rasmussen & Williams 2006, eq. 2.25-2.30)::

    y_k ~ N(mean_k, K / s_k^2),  K = k(X, X) + jitter I   (k includes the "white" noise part)
    mean(x*) = k(x*, X) K^{-1} (Y - mean) + mean
    var(x*)  = k(x*, x*) - k(x*, X) K^{-1} k(X, x*)         (noise-free; noise=True adds it)

``s_k`` is a per-output scale (1 for plain regression; Wang's w_k in the GPDM observation GP); the
variance returned is in kernel units, output k's variance is ``var / s_k**2``.

:class:`GPRegression` follows the scikit-learn contract (``__init__`` stores settings, ``fit``
returns ``self``, learned state ends in ``_``) and fits the hyperparameters by maximising the
marginal likelihood with optimistix (BFGS by default). Linear algebra: Cholesky, triangular
solves, no explicit inverse.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve, solve_triangular

from gpdm_jax import _optim
from gpdm_jax.kernels import KERNEL_PARTS, kernel_diag, kernel_matrix, validate_kernel

__all__ = [
    "GPPosterior",
    "GPRegression",
    "make_posterior",
    "neg_log_marginal_likelihood",
    "predict",
]

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True, slots=True)
class GPPosterior:
    """Frozen, precomputed GP posterior (a JAX pytree; ``kernel`` is static).

    Attributes
    ----------
    kernel : tuple of str
        Kernel parts (see :mod:`gpdm_jax.kernels`).
    params : dict
        ``{part: {name: log value}}`` scalars, float64; the "white" part is the noise.
    X : (n, q) float64
        Training inputs.
    L : (n, n) float64
        Lower Cholesky factor of ``k(X, X) + jitter I``.
    alpha : (n, p) float64
        ``K^{-1} (Y - y_mean)``.
    y_mean : (p,) float64
        Constant prior mean of each output.
    output_scale : (p,) float64
        Per-output scale ``s_k`` (output k has covariance ``K / s_k^2``).
    """

    kernel: tuple[str, ...] = field(metadata={"static": True})
    params: dict
    X: jax.Array
    L: jax.Array
    alpha: jax.Array
    y_mean: jax.Array
    output_scale: jax.Array

    @property
    def n_train(self) -> int:
        return int(self.X.shape[0])

    @property
    def n_outputs(self) -> int:
        return int(self.alpha.shape[1])

    @property
    def noise_variance(self) -> jax.Array:
        """Variance of the "white" part (0 when the kernel has none)."""
        if "white" in self.kernel:
            return jnp.exp(self.params["white"]["log_variance"])
        return jnp.zeros((), dtype=self.X.dtype)


jax.tree_util.register_dataclass(
    GPPosterior,
    data_fields=["params", "X", "L", "alpha", "y_mean", "output_scale"],
    meta_fields=["kernel"],
)


def _as_f64(a: Any, name: str, ndim: int) -> jax.Array:
    a = jnp.asarray(a, dtype=jnp.float64)
    if a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {a.shape}")
    return a


def _build(kernel, params, X, Y, y_mean, output_scale, jitter):
    K = kernel_matrix(kernel, params, X) + jitter * jnp.eye(X.shape[0], dtype=X.dtype)
    L = jnp.linalg.cholesky(K)
    alpha = cho_solve((L, True), Y - y_mean)
    return GPPosterior(kernel, params, X, L, alpha, y_mean, output_scale)


_build_jit = jax.jit(_build, static_argnums=0)


def make_posterior(
    kernel: tuple[str, ...],
    params: dict,
    X: Any,
    Y: Any,
    *,
    y_mean: Any | None = None,
    output_scale: Any | None = None,
    jitter: float = 1e-9,
) -> GPPosterior:
    """Condition a GP with fixed hyperparameters on ``(X (n, q), Y (n, p))``.

    ``y_mean`` (p,) defaults to zeros (pass ``Y.mean(0)`` for a centred model); ``output_scale``
    (p,) to ones. Raises ``ValueError`` when the covariance is not positive definite (raise
    ``jitter`` or the noise variance).
    """
    kernel = tuple(kernel)
    validate_kernel(kernel, params)
    X = _as_f64(X, "X", 2)
    Y = _as_f64(Y, "Y", 2)
    if X.shape[0] != Y.shape[0]:
        raise ValueError(f"X has {X.shape[0]} rows but Y has {Y.shape[0]}; give one row per point")
    p = Y.shape[1]
    y_mean = jnp.zeros(p) if y_mean is None else _as_f64(y_mean, "y_mean", 1)
    output_scale = jnp.ones(p) if output_scale is None else _as_f64(output_scale, "output_scale", 1)
    params = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype=jnp.float64), params)
    post = _build_jit(kernel, params, X, Y, y_mean, output_scale, jnp.float64(jitter))
    if not bool(jnp.all(jnp.isfinite(post.L))):
        raise ValueError(
            "GP covariance is not positive definite; increase the jitter or the noise variance"
        )
    return post


def _predict(posterior: GPPosterior, Xnew: jax.Array, noise: bool):
    Ks = kernel_matrix(posterior.kernel, posterior.params, Xnew, posterior.X)  # (m, n)
    mean = Ks @ posterior.alpha + posterior.y_mean
    V = solve_triangular(posterior.L, Ks.T, lower=True)  # (n, m)
    signal = tuple(p for p in posterior.kernel if p != "white")
    prior_var = kernel_diag(signal, posterior.params, Xnew) if signal else jnp.zeros(Xnew.shape[0])
    var = prior_var - jnp.sum(V * V, axis=0)
    var = jnp.maximum(var, 0.0)  # round-off can push it a hair below zero far from nothing
    if noise:
        var = var + posterior.noise_variance
    return mean, var


_predict_jit = jax.jit(_predict, static_argnames="noise")


def predict(
    posterior: GPPosterior, Xnew: Any, *, noise: bool = False
) -> tuple[jax.Array, jax.Array]:
    """Predictive mean and variance at a batch of inputs (jitted; traceable inside other jits).

    Parameters
    ----------
    posterior : GPPosterior
    Xnew : (m, q) array
    noise : bool
        Add the noise ("white") variance to the latent-function variance.

    Returns
    -------
    mean : (m, p) float64
    var : (m,) float64
        In kernel units; output k's variance is ``var / posterior.output_scale[k] ** 2``.
    """
    Xnew = jnp.asarray(Xnew, dtype=jnp.float64)
    if Xnew.ndim != 2 or Xnew.shape[1] != posterior.X.shape[1]:
        raise ValueError(f"Xnew must have shape (m, {posterior.X.shape[1]}), got {Xnew.shape}")
    return _predict_jit(posterior, Xnew, noise)


# ---------------------------------------------------------------------------------------------
# Marginal likelihood and fitting


def _floored(params: dict, noise_floor) -> dict:
    """Hyperparameters with the white variance replaced by ``exp(log_variance) + noise_floor``."""
    if "white" not in params:
        return params
    out = dict(params)
    out["white"] = {"log_variance": jnp.log(jnp.exp(params["white"]["log_variance"]) + noise_floor)}
    return out


def neg_log_marginal_likelihood(
    kernel: tuple[str, ...], params: dict, X: jax.Array, Y: jax.Array, jitter: Any = 1e-9
) -> jax.Array:
    """``-log p(Y | X, params)`` for p independent outputs sharing the kernel (pure, traceable).

    ``Y`` (n, p) is taken as already centred. ``0.5 p log|K| + 0.5 tr(Y^T K^{-1} Y) +
    0.5 n p log 2 pi`` with ``K = k(X, X) + jitter I``, through a Cholesky factor.
    """
    n, p = Y.shape
    K = kernel_matrix(kernel, params, X) + jitter * jnp.eye(n, dtype=X.dtype)
    L = jnp.linalg.cholesky(K)
    Z = solve_triangular(L, Y, lower=True)
    return p * jnp.sum(jnp.log(jnp.diag(L))) + 0.5 * jnp.sum(Z * Z) + 0.5 * n * p * LOG_2PI


def _gp_objective(y, args):
    kernel = args["kernel"]
    params = _floored(y, args["noise_floor"])
    f = neg_log_marginal_likelihood(kernel.value, params, args["X"], args["Y"], args["jitter"])
    return f, None


@jax.tree_util.register_static
@dataclass(frozen=True)
class _Static:
    """Wraps a hashable value so it rides through jit as static data inside ``args``."""

    value: Any


def _median_distance(X: np.ndarray, rng: np.random.Generator, max_points: int = 200) -> float:
    idx = rng.choice(X.shape[0], size=min(max_points, X.shape[0]), replace=False)
    S = X[idx]
    d2 = np.sum((S[:, None, :] - S[None, :, :]) ** 2, axis=-1)
    d = np.sqrt(d2[np.triu_indices(S.shape[0], 1)])
    med = float(np.median(d)) if d.size else 1.0
    return med if med > 0 else 1.0


class GPRegression:
    """Exact GP regression with marginal-likelihood hyperparameters (scikit-learn contract).

    Parameters
    ----------
    kernel : tuple of str
        Kernel parts; include ``"white"`` for observation noise (default ``("rbf", "white")``).
    optimiser : str
        optimistix solver (see :func:`gpdm_jax._optim.make_solver`): lbfgs, bfgs, cg, gd.
        BFGS by default: a GP has a handful of hyperparameters, so the dense inverse Hessian is
        tiny, and its step compiles faster than L-BFGS's.
    max_iters : int
        Budget of objective-and-gradient evaluations; 0 keeps the initial hyperparameters.
    noise_floor : float
        Lower bound added to the white variance (keeps K conditioned when the data is
        noise-free; the marginal likelihood otherwise drives the noise to zero).
    jitter : float
        Added to the diagonal before the Cholesky factorisation.
    init_params : dict or None
        Starting log-hyperparameters ``{part: {name: value}}``; default from the data: RBF
        lengthscale = median pairwise input distance, variance = output variance, noise = 1%.
    seed : int
        Seeds the subsample used for the median distance.
    progress : bool
        tqdm bar while fitting.

    Attributes
    ----------
    params_ : dict
        Fitted log-hyperparameters (white variance including the floor).
    posterior_ : GPPosterior
    history_ : (n_iter + 1,) float64
        Negative log marginal likelihood per accepted step.
    n_iter_, converged_, compile_s_, run_s_
    """

    def __init__(
        self,
        kernel: tuple[str, ...] = ("rbf", "white"),
        *,
        optimiser: str = "bfgs",
        max_iters: int = 200,
        noise_floor: float = 1e-6,
        jitter: float = 1e-9,
        init_params: dict | None = None,
        seed: int = 0,
        progress: bool = True,
    ) -> None:
        self.kernel = tuple(kernel)
        self.optimiser = optimiser
        self.max_iters = max_iters
        self.noise_floor = noise_floor
        self.jitter = jitter
        self.init_params = init_params
        self.seed = seed
        self.progress = progress

    def _initial_params(self, X: np.ndarray, Yc: np.ndarray) -> dict:
        rng = np.random.default_rng(self.seed)
        var = float(np.mean(np.var(Yc, axis=0))) or 1.0
        init: dict[str, dict[str, float]] = {}
        for part in self.kernel:
            if part == "rbf":
                init["rbf"] = {
                    "log_lengthscale": np.log(_median_distance(X, rng)),
                    "log_variance": np.log(var),
                }
            elif part == "linear":
                xx = float(np.mean(np.sum(X * X, axis=1))) or 1.0
                init["linear"] = {"log_variance": np.log(0.1 * var / xx)}
            elif part == "white":
                init["white"] = {"log_variance": np.log(0.01 * var)}
        return init

    def fit(self, X: Any, Y: Any) -> GPRegression:
        """Fit hyperparameters and condition on ``X (n, q)``, ``Y (n, p)`` (or ``(n,)``).

        Returns
        -------
        self
        """
        for part in self.kernel:
            if part not in KERNEL_PARTS:
                raise ValueError(f"unknown kernel part {part!r}; use one of {sorted(KERNEL_PARTS)}")
        X = np.asarray(X, dtype=np.float64)
        Y = np.asarray(Y, dtype=np.float64)
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
            raise ValueError(
                f"X must be (n, q) and Y (n, p) with the same n; got {X.shape} and {Y.shape}"
            )
        if X.shape[0] < 2:
            raise ValueError(f"GP regression needs at least 2 training points, got {X.shape[0]}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            raise ValueError("X and Y must be finite (found NaN or inf)")
        y_mean = Y.mean(axis=0)
        Yc = Y - y_mean
        init = self.init_params if self.init_params is not None else self._initial_params(X, Yc)
        validate_kernel(self.kernel, init)
        y0 = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype=jnp.float64), init)
        args = {
            "kernel": _Static(self.kernel),
            "X": jnp.asarray(X),
            "Y": jnp.asarray(Yc),
            "jitter": jnp.float64(self.jitter),
            "noise_floor": jnp.float64(self.noise_floor),
        }
        if self.max_iters > 0:
            res = _optim.minimise(
                _gp_objective,
                y0,
                args,
                optimiser=self.optimiser,
                max_iters=self.max_iters,
                progress=self.progress,
                desc="GP hyperparameters",
            )
            y, self.history_ = res.y, res.history
            self.n_iter_, self.converged_ = res.n_iter, res.converged
            self.compile_s_, self.run_s_ = res.compile_s, res.run_s
        else:
            y = y0
            self.history_ = np.array([float(_gp_objective(y0, args)[0])])
            self.n_iter_, self.converged_, self.compile_s_, self.run_s_ = 0, False, 0.0, 0.0
        self.params_ = _floored(y, jnp.float64(self.noise_floor))
        self.posterior_ = make_posterior(
            self.kernel, self.params_, X, Y, y_mean=y_mean, jitter=self.jitter
        )
        return self

    def posterior(self) -> GPPosterior:
        """The frozen posterior for :func:`predict` (raises if not fitted)."""
        if not hasattr(self, "posterior_"):
            raise ValueError("this GPRegression is not fitted yet; call fit(X, Y) first")
        return self.posterior_

    def predict(self, Xnew: Any, *, noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(m, p)`` and variance ``(m,)`` as numpy arrays (see :func:`predict`)."""
        mean, var = predict(self.posterior(), Xnew, noise=noise)
        return np.asarray(mean), np.asarray(var)
