"""Resampling schemes for the particle filter, all through one inverse-CDF kernel.

A resampling scheme turns normalised weights ``W (n,)`` into ``m`` ancestor indices such that
particle ``i`` is copied ``m * W_i`` times on average. The schemes differ only in how they draw
the uniforms that :func:`inverse_cdf` maps to indices (Chopin & Papaspiliopoulos 2020, ch. 9):

- ``systematic``: one uniform, ``m`` evenly spaced points (lowest variance in practice; default);
- ``stratified``: one uniform per stratum ``[k/m, (k+1)/m)``;
- ``multinomial``: ``m`` independent uniforms;
- ``residual``: ``floor(m W_i)`` deterministic copies, multinomial on the remainder.

Randomness enters only as an explicit ``jax.random`` key, so every call is reproducible. Indices are
int32 and the uniforms take the weights' floating dtype (float32 unless you pass float64 with x64
on), so results do not depend on ``jax_enable_x64``.

Examples
--------
>>> import jax, jax.numpy as jnp
>>> idx = resample(jax.random.key(0), jnp.array([0.0, 1.0, 0.0]), scheme="systematic")
>>> idx.tolist()
[1, 1, 1]
>>> float(ess(jnp.log(jnp.array([0.5, 0.5]))))
2.0
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tracker import _kernels

__all__ = [
    "SCHEMES",
    "inverse_cdf",
    "ess",
    "resample",
    "systematic",
    "stratified",
    "multinomial",
    "residual",
]

#: Names of the resampling schemes accepted by :func:`resample` and ``FilterParams.scheme``.
SCHEMES: tuple[str, ...] = tuple(_kernels.SCHEMES)


def _check_weights(weights) -> jax.Array:
    w = jnp.asarray(weights)
    if w.ndim != 1 or w.shape[0] == 0:
        raise ValueError(f"weights must have shape (n,) with n >= 1, got {w.shape}")
    if not jnp.issubdtype(w.dtype, jnp.floating):
        w = w.astype(jnp.float32)
    if not isinstance(w, jax.core.Tracer):
        host = np.asarray(w)
        if not np.all(np.isfinite(host)) or np.any(host < 0) or not host.sum() > 0:
            raise ValueError(
                "weights must be finite, non-negative and not all zero; "
                "normalise log-weights with exp(lw - logsumexp(lw)) first"
            )
    return w


def inverse_cdf(uniforms, weights) -> jax.Array:
    """Map uniforms to ancestor indices through the cumulative sum of the weights.

    Parameters
    ----------
    uniforms : (m,) float in [0, 1)
        Points to invert (need not be sorted).
    weights : (n,) float >= 0
        Weights, not necessarily normalised; at least one must be positive.

    Returns
    -------
    (m,) int32
        ``a_k`` with ``C[a_k - 1] <= u_k * C[-1] < C[a_k]`` where ``C = cumsum(weights)``;
        indices of zero-weight particles never appear.
    """
    w = _check_weights(weights)
    u = jnp.asarray(uniforms)
    if u.ndim != 1:
        raise ValueError(f"uniforms must have shape (m,), got {u.shape}")
    return _kernels.inverse_cdf(u, w)


def ess(log_weights) -> jax.Array:
    """Effective sample size ``(sum W)^2 / sum W^2`` from log-weights (need not be normalised).

    The input checked, then :func:`tracker._kernels.ess` (the one implementation, which the
    filter's compiled step calls directly).

    Parameters
    ----------
    log_weights : (n,) float

    Returns
    -------
    () float
        Between 1 (one particle holds all the weight) and n (uniform weights).
    """
    lw = jnp.asarray(log_weights)
    if lw.ndim != 1 or lw.shape[0] == 0:
        raise ValueError(f"log_weights must have shape (n,) with n >= 1, got {lw.shape}")
    if not jnp.issubdtype(lw.dtype, jnp.floating):
        lw = lw.astype(jnp.float32)
    return _kernels.ess(lw)


def resample(key, weights, n: int | None = None, *, scheme: str = "systematic") -> jax.Array:
    """Draw ``n`` ancestor indices from ``weights`` with the named scheme.

    Parameters
    ----------
    key : jax.random key
    weights : (n_particles,) float >= 0
        Not necessarily normalised.
    n : int, optional
        Number of indices to draw (default: ``n_particles``).
    scheme : {"systematic", "stratified", "multinomial", "residual"}

    Returns
    -------
    (n,) int32
        Indices into the particles; particle ``i`` appears ``n * W_i`` times on average.
    """
    if scheme not in _kernels.SCHEMES:
        raise ValueError(f"unknown resampling scheme {scheme!r}; use one of {', '.join(SCHEMES)}")
    w = _check_weights(weights)
    m = int(w.shape[0] if n is None else n)
    if m < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return _kernels.SCHEMES[scheme](key, w, m)


def systematic(key, weights, n: int | None = None) -> jax.Array:
    """Systematic resampling; see :func:`resample`."""
    return resample(key, weights, n, scheme="systematic")


def stratified(key, weights, n: int | None = None) -> jax.Array:
    """Stratified resampling; see :func:`resample`."""
    return resample(key, weights, n, scheme="stratified")


def multinomial(key, weights, n: int | None = None) -> jax.Array:
    """Multinomial resampling; see :func:`resample`."""
    return resample(key, weights, n, scheme="multinomial")


def residual(key, weights, n: int | None = None) -> jax.Array:
    """Residual resampling; see :func:`resample`."""
    return resample(key, weights, n, scheme="residual")
