"""Covariance functions: RBF, linear, white and their sums, in one place.

Every kernel is a pure function of arrays and log-parameterised hyperparameters, so it can be
jitted, differentiated and vmapped. A sum of kernels is named by a tuple of part names, e.g.
``("rbf", "linear", "white")``, with hyperparameters in a nested dict keyed by part::

    params = {"rbf": {"log_lengthscale": 0.0, "log_variance": 0.0},
              "linear": {"log_variance": -1.0},
              "white": {"log_variance": -4.0}}
    K = kernel_matrix(("rbf", "linear", "white"), params, X)          # (n, n)
    Ks = kernel_matrix(("rbf", "linear", "white"), params, X, X2)     # (n, m)
    kd = kernel_diag(("rbf", "linear", "white"), params, X)           # (n,)

Definitions (``ell = exp(log_lengthscale)``, ``s2 = exp(log_variance)``):

- ``rbf``:    ``s2 * exp(-|x - x'|^2 / (2 ell^2))`` (isotropic);
- ``linear``: ``s2 * x . x'`` (no bias term, as in Wang et al.'s dynamics kernel);
- ``white``:  ``s2 * [x is x']``: on the diagonal of ``K(X)`` only. ``K(X, X2)`` between two
  point sets is zero (GPflow's convention: noise does not correlate distinct evaluations).

Wang's GPDM code writes the RBF as ``theta2 * exp(-theta1/2 |x - x'|^2)`` and the noise as a
precision ``1/theta3``; the mapping is ``ell = theta1**-0.5``, ``s2_noise = 1/theta3``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp

__all__ = [
    "KERNEL_PARTS",
    "kernel_diag",
    "kernel_matrix",
    "linear",
    "linear_diag",
    "rbf",
    "rbf_diag",
    "sq_dist",
    "validate_kernel",
    "white",
    "white_diag",
]

# Hyperparameter names of each part, all in log space.
KERNEL_PARTS: dict[str, tuple[str, ...]] = {
    "rbf": ("log_lengthscale", "log_variance"),
    "linear": ("log_variance",),
    "white": ("log_variance",),
}


def sq_dist(X: jax.Array, X2: jax.Array) -> jax.Array:
    """Squared Euclidean distances ``(n, m)`` between rows of ``X (n, q)`` and ``X2 (m, q)``.

    Formed as ``|x|^2 + |x'|^2 - 2 x.x'`` (one matrix product, clamped at 0): forward and
    gradient cost O(n m) plus a product, against O(n m q) memory traffic for explicit
    differences. The cancellation error is ~1e-16 |x|^2, far below the 1e-10 agreement with the
    reference objective.
    """
    s1 = jnp.sum(X * X, axis=-1)
    s2 = jnp.sum(X2 * X2, axis=-1)
    return jnp.maximum(s1[:, None] + s2[None, :] - 2.0 * (X @ X2.T), 0.0)


def rbf(X: jax.Array, X2: jax.Array, log_lengthscale: Any, log_variance: Any) -> jax.Array:
    """RBF kernel ``(n, m)``: ``exp(log_variance) * exp(-|x - x'|^2 / (2 ell^2))``."""
    return jnp.exp(log_variance) * jnp.exp(-0.5 * sq_dist(X, X2) * jnp.exp(-2.0 * log_lengthscale))


def rbf_diag(X: jax.Array, log_lengthscale: Any, log_variance: Any) -> jax.Array:
    """Diagonal ``(n,)`` of the RBF kernel: the variance."""
    del log_lengthscale
    return jnp.full(X.shape[0], jnp.exp(log_variance), dtype=X.dtype)


def linear(X: jax.Array, X2: jax.Array, log_variance: Any) -> jax.Array:
    """Linear kernel ``(n, m)``: ``exp(log_variance) * X @ X2.T``."""
    return jnp.exp(log_variance) * (X @ X2.T)


def linear_diag(X: jax.Array, log_variance: Any) -> jax.Array:
    """Diagonal ``(n,)`` of the linear kernel."""
    return jnp.exp(log_variance) * jnp.sum(X * X, axis=-1)


def white(X: jax.Array, X2: jax.Array | None, log_variance: Any) -> jax.Array:
    """White noise: ``exp(log_variance) * I`` for ``X2 is None``, zeros ``(n, m)`` otherwise."""
    if X2 is None:
        return jnp.exp(log_variance) * jnp.eye(X.shape[0], dtype=X.dtype)
    return jnp.zeros((X.shape[0], X2.shape[0]), dtype=X.dtype)


def white_diag(X: jax.Array, log_variance: Any) -> jax.Array:
    """Diagonal ``(n,)`` of the white kernel."""
    return jnp.full(X.shape[0], jnp.exp(log_variance), dtype=X.dtype)


def validate_kernel(kernel: tuple[str, ...], params: Mapping[str, Mapping[str, Any]]) -> None:
    """Raise ``ValueError`` unless ``params`` has exactly the hyperparameters ``kernel`` needs."""
    if not kernel or len(set(kernel)) != len(kernel):
        raise ValueError(f"kernel must be a non-empty tuple of distinct parts, got {kernel!r}")
    for part in kernel:
        if part not in KERNEL_PARTS:
            raise ValueError(f"unknown kernel part {part!r}; use one of {sorted(KERNEL_PARTS)}")
        got = set(params.get(part, {}))
        if got != set(KERNEL_PARTS[part]):
            raise ValueError(
                f"kernel part {part!r} needs hyperparameters {KERNEL_PARTS[part]}, "
                f"got {sorted(got)}"
            )
    extra = set(params) - set(kernel)
    if extra:
        raise ValueError(f"hyperparameters given for parts not in the kernel: {sorted(extra)}")


def kernel_matrix(
    kernel: tuple[str, ...],
    params: Mapping[str, Mapping[str, Any]],
    X: jax.Array,
    X2: jax.Array | None = None,
) -> jax.Array:
    """Sum-of-parts covariance.

    Parameters
    ----------
    kernel : tuple of str
        Part names from ``KERNEL_PARTS`` (static under jit).
    params : dict
        ``{part: {name: log value}}``.
    X : (n, q) array
    X2 : (m, q) array or None
        ``None`` means ``K(X, X)`` including white noise on the diagonal.

    Returns
    -------
    (n, m) array (``m = n`` when ``X2`` is None)
    """
    same = X2 is None
    Xb = X if same else X2
    out = jnp.zeros((X.shape[0], Xb.shape[0]), dtype=X.dtype)
    for part in kernel:
        p = params[part]
        if part == "rbf":
            out = out + rbf(X, Xb, p["log_lengthscale"], p["log_variance"])
        elif part == "linear":
            out = out + linear(X, Xb, p["log_variance"])
        elif part == "white":
            out = out + white(X, None if same else X2, p["log_variance"])
        else:
            raise ValueError(f"unknown kernel part {part!r}; use one of {sorted(KERNEL_PARTS)}")
    return out


def kernel_diag(
    kernel: tuple[str, ...], params: Mapping[str, Mapping[str, Any]], X: jax.Array
) -> jax.Array:
    """Diagonal ``(n,)`` of ``kernel_matrix(kernel, params, X)`` without forming the matrix."""
    out = jnp.zeros(X.shape[0], dtype=X.dtype)
    for part in kernel:
        p = params[part]
        if part == "rbf":
            out = out + rbf_diag(X, p["log_lengthscale"], p["log_variance"])
        elif part == "linear":
            out = out + linear_diag(X, p["log_variance"])
        elif part == "white":
            out = out + white_diag(X, p["log_variance"])
        else:
            raise ValueError(f"unknown kernel part {part!r}; use one of {sorted(KERNEL_PARTS)}")
    return out


# Jitted entry points (kernel names static): the functions above stay traceable inside other jits.
kernel_matrix_jit = jax.jit(kernel_matrix, static_argnums=0)
kernel_diag_jit = jax.jit(kernel_diag, static_argnums=0)
