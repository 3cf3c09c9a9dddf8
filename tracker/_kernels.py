"""Jitted kernels of the particle filter: inverse-CDF resampling and log-weight algebra.

Arrays and static sizes only (no objects, no configuration). Every resampling scheme draws its
uniforms here and maps them to ancestor indices through the one :func:`inverse_cdf` kernel
(Chopin & Papaspiliopoulos, *An Introduction to Sequential Monte Carlo*, 2020, ch. 9; the
``particles`` library's ``inverse_cdf``). Dtypes are explicit so that the kernels behave the same
whether ``jax_enable_x64`` is on or off: indices are int32, and the uniforms take the floating dtype
of the weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

__all__ = [
    "inverse_cdf",
    "ess",
    "normalise_log_weights",
    "systematic_uniforms",
    "stratified_uniforms",
    "multinomial_uniforms",
    "systematic",
    "stratified",
    "multinomial",
    "residual",
    "SCHEMES",
    "MeanGP",
    "mean_gp",
    "farthest_points",
    "gp_mean",
    "VarianceGP",
    "variance_gp",
    "gp_variance",
    "standard_normal",
    "local_linear",
]


def _float_dtype(weights):
    # float32 unless the caller deliberately passes float64 weights (with x64 on).
    return weights.dtype if jnp.issubdtype(weights.dtype, jnp.floating) else jnp.float32


@jax.jit
def inverse_cdf(uniforms, weights):
    """Ancestor indices ``a_m`` with ``C[a_m - 1] <= u_m * C[-1] < C[a_m]``, ``C = cumsum(W)``.

    Parameters
    ----------
    uniforms : (m,) float in [0, 1)
        Need not be sorted (``searchsorted`` does not rely on it).
    weights : (n,) float >= 0
        Unnormalised weights, at least one positive.

    Returns
    -------
    (m,) int32
        Indices in ``[0, n)``; a zero-weight particle is never chosen.
    """
    dtype = _float_dtype(weights)
    weights = weights.astype(dtype)
    cdf = jnp.cumsum(weights)
    # side="right" skips zero-weight particles even when u * total lands exactly on a step;
    # "scan_unrolled" is a vectorised binary search, the fastest method on CPU at n ~ 200.
    targets = uniforms.astype(dtype) * cdf[-1]
    idx = jnp.searchsorted(cdf, targets, side="right", method="scan_unrolled")
    # Rounding can push u * total to >= cdf[-1]; fall back on the last positive-weight particle
    # (not blindly n - 1, which may have zero weight).
    n = weights.shape[0]
    last_positive = n - 1 - jnp.argmax(weights[::-1] > 0)
    return jnp.minimum(idx, last_positive).astype(jnp.int32)


@jax.jit
def normalise_log_weights(log_weights):
    """Log-weights shifted so that ``logsumexp == 0``, and the shift (the log of the total).

    Parameters
    ----------
    log_weights : (n,) float
        ``-inf`` allowed for some entries (zero weight), not for all.

    Returns
    -------
    normalised : (n,) float
    log_total : () float
    """
    log_total = jax.nn.logsumexp(log_weights)
    return log_weights - log_total, log_total


@jax.jit
def ess(log_weights):
    """Effective sample size ``(sum W)^2 / sum W^2`` from (unnormalised) log-weights.

    Parameters
    ----------
    log_weights : (n,) float

    Returns
    -------
    () float
        In ``[1, n]``; computed in the log domain, so huge or tiny weights do not overflow.
    """
    return jnp.exp(2.0 * jax.nn.logsumexp(log_weights) - jax.nn.logsumexp(2.0 * log_weights))


# --- uniforms of each scheme ------------------------------------------------------------------


@partial(jax.jit, static_argnums=(1, 2))
def systematic_uniforms(key, m: int, dtype=jnp.float32):
    """``(k + U) / m`` for k = 0..m-1 with one ``U ~ U[0, 1)`` shared by all."""
    u = jax.random.uniform(key, (), dtype=dtype)
    return (jnp.arange(m, dtype=dtype) + u) / m


@partial(jax.jit, static_argnums=(1, 2))
def stratified_uniforms(key, m: int, dtype=jnp.float32):
    """``(k + U_k) / m`` for k = 0..m-1, one independent ``U_k`` per stratum."""
    u = jax.random.uniform(key, (m,), dtype=dtype)
    return (jnp.arange(m, dtype=dtype) + u) / m


@partial(jax.jit, static_argnums=(1, 2))
def multinomial_uniforms(key, m: int, dtype=jnp.float32):
    """``m`` independent ``U[0, 1)`` draws (unsorted: :func:`inverse_cdf` does not need order)."""
    return jax.random.uniform(key, (m,), dtype=dtype)


# --- schemes: (key, weights (n,), m) -> (m,) int32 --------------------------------------------


@partial(jax.jit, static_argnums=(2,))
def systematic(key, weights, m: int):
    """Systematic resampling (one uniform, m evenly spaced points)."""
    return inverse_cdf(systematic_uniforms(key, m, _float_dtype(weights)), weights)


@partial(jax.jit, static_argnums=(2,))
def stratified(key, weights, m: int):
    """Stratified resampling (one uniform per stratum of width 1/m)."""
    return inverse_cdf(stratified_uniforms(key, m, _float_dtype(weights)), weights)


@partial(jax.jit, static_argnums=(2,))
def multinomial(key, weights, m: int):
    """Multinomial resampling (m independent draws)."""
    return inverse_cdf(multinomial_uniforms(key, m, _float_dtype(weights)), weights)


@partial(jax.jit, static_argnums=(2,))
def residual(key, weights, m: int):
    """Residual resampling: ``floor(m W_i)`` copies of particle i, the rest multinomial.

    Both parts go through :func:`inverse_cdf`: the deterministic copies are the inverse CDF of the
    integer counts at the mid-points ``k + 1/2`` (k = 0..R-1, R = total count), which is exactly
    ``repeat(arange(n), counts)``; slots ``k >= R`` take multinomial draws on the residual weights
    ``m W_i - floor(m W_i)``. Shapes stay fixed although R varies with the weights.
    """
    dtype = _float_dtype(weights)
    w = weights.astype(dtype)
    w = w / jnp.sum(w)
    scaled = m * w
    counts = jnp.floor(scaled)
    n_copies = jnp.sum(counts).astype(jnp.int32)
    k = jnp.arange(m, dtype=dtype)
    # u * R = k + 1/2 lands strictly between integer steps of cumsum(counts): no rounding ties.
    # When R = 0 (all m W_i < 1) the deterministic part is unused; avoid dividing by zero.
    r = jnp.maximum(n_copies, 1).astype(dtype)
    copies = inverse_cdf((k + 0.5) / r, jnp.where(n_copies > 0, counts, jnp.ones_like(counts)))
    rest = jnp.maximum(scaled - counts, 0.0)
    # The residuals sum to m - R >= 1 whenever a slot needs them; guard the all-zero case anyway.
    rest = jnp.where(jnp.sum(rest) > 0, rest, w)
    drawn = inverse_cdf(multinomial_uniforms(key, m, dtype), rest)
    return jnp.where(jnp.arange(m) < n_copies, copies, drawn)


SCHEMES = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
}


# --- GP means for the tracking step ----------------------------------------------------------


@partial(jax.tree_util.register_dataclass,
         data_fields=["X_scaled", "log_scale", "rbf_scale", "linear_weights", "alpha", "y_mean"],
         meta_fields=["kernel"])
@dataclass(frozen=True)
class MeanGP:
    """What a GP's predictive mean needs, in the tracker's working precision (a pytree).

    Learning stays in float64 (:mod:`gpdm_jax`); per frame the tracker only needs means, ``k(x,
    X) @ alpha + y_mean``, whose float32 error is far below the particle noise, at half the
    memory traffic of float64. The kernel's constants are folded into the training points once
    (:func:`mean_gp`), so that a mean is three small matrix products and one exponential per
    pair, with no ``(m, n)`` distance matrix (docs/results.md, "Measurements behind the design
    choices")::

        s2 exp(-|x - X_j|^2 / (2 ell^2)) = exp(b_j + x.(X_j / ell^2) - |x|^2 / (2 ell^2)),
        b_j = log s2 - |X_j|^2 / (2 ell^2);    linear part: x @ (s2_lin X^T alpha).

    Attributes
    ----------
    kernel : tuple of str
        The parts (``"rbf"``, ``"linear"``, ``"white"``; white adds nothing off the training
        points).
    X_scaled : (m, q)
        ``X / ell^2`` over the ``m`` points the RBF part is evaluated through (all ``n``
        training points, or a subset: ``points`` of :func:`mean_gp`; zeros without an RBF
        part).
    log_scale : (m,)
        ``b_j``.
    rbf_scale : ()
        ``1 / (2 ell^2)``.
    linear_weights : (q, p)
        ``s2_lin X^T alpha`` (zeros without a linear part).
    alpha : (m, p)
        The RBF part's weights.
    y_mean : (p,)
    """

    kernel: tuple[str, ...]
    X_scaled: jax.Array
    log_scale: jax.Array
    rbf_scale: jax.Array
    linear_weights: jax.Array
    alpha: jax.Array
    y_mean: jax.Array


def mean_gp(posterior, dtype=jnp.float32, *, points: int | None = None,
            tolerance: float | None = None, probes=None) -> MeanGP:
    """A :class:`MeanGP` from a :class:`gpdm_jax.gp.GPPosterior`: constants folded in float64,
    then cast to ``dtype``.

    By default the mean is exact. With ``points`` or ``tolerance`` its RBF part runs through a
    subset of the ``n`` training points instead: the first ``m`` points of a farthest-point
    ordering of the inputs (:func:`farthest_points`: they cover the latent trajectory evenly),
    with weights fitted to the exact RBF mean ``f = K(P, X) alpha`` at the fitting points
    ``P`` (the training inputs and every other row of ``probes``) by regularised least
    squares::

        a = argmin |K(P, X_m) a - f|^2 + 1e-6 s2 a^T K(X_m, X_m) a

    (the subset-of-regressors mean, fitted to the full GP's mean rather than to its targets).
    The linear part stays exact. A mean then costs about ``m / n`` of the exact one.

    Parameters
    ----------
    posterior : gpdm_jax.gp.GPPosterior
    dtype : jnp dtype
    points : int, optional
        ``m`` (``>= n``: all points, the exact mean). With ``tolerance``: the largest ``m``
        tried.
    tolerance : float, optional
        Take the smallest ``m`` of 32, 48, 64, 96, 128, 192, ... whose mean is within
        ``tolerance`` times the exact mean's spread (RMS error over the outputs and the
        checking points, spread: the mean over outputs of the exact mean's standard deviation
        there) at the checking points: the other rows of ``probes`` (the training inputs
        without probes). The exact mean if none is.
    probes : (k, q) array, optional
        Where the mean will be evaluated (for the tracker: training latent points moved by
        the particles' propagation noise).
    """
    import numpy as np

    kernel = tuple(posterior.kernel)
    unknown = set(kernel) - {"rbf", "linear", "white"}
    if unknown:
        raise ValueError(f"the tracker's GP means support rbf, linear and white kernel parts, "
                         f"got {sorted(unknown)}")
    if points is not None and points < 1:
        raise ValueError(f"points must be None or >= 1, got {points}")
    if tolerance is not None and not tolerance > 0:
        raise ValueError(f"tolerance must be None or positive, got {tolerance}")
    X = np.asarray(posterior.X, np.float64)
    alpha = np.asarray(posterior.alpha, np.float64)
    p = {k: {n: float(v) for n, v in d.items()} for k, d in posterior.params.items()}
    linear_weights = np.zeros((X.shape[1], alpha.shape[1]))
    if "linear" in kernel:
        linear_weights = math.exp(p["linear"]["log_variance"]) * (X.T @ alpha)
    X_rbf, alpha_rbf = X, alpha
    X_scaled = np.zeros_like(X)
    log_scale = np.zeros(len(X))
    rbf_scale = 0.0
    if "rbf" in kernel:
        inv_ell2 = math.exp(-2.0 * p["rbf"]["log_lengthscale"])
        if points is not None or tolerance is not None:
            X_rbf, alpha_rbf = _rbf_subset(X, alpha, p["rbf"], points, tolerance, probes)
        X_scaled = X_rbf * inv_ell2
        rbf_scale = 0.5 * inv_ell2
        log_scale = p["rbf"]["log_variance"] - rbf_scale * np.sum(X_rbf * X_rbf, axis=1)
    cast = partial(jnp.asarray, dtype=dtype)
    return MeanGP(kernel, cast(X_scaled), cast(log_scale), cast(rbf_scale),
                  cast(linear_weights), cast(alpha_rbf), cast(np.asarray(posterior.y_mean)))


def _rbf_subset(X, alpha, rbf_params, points, tolerance, probes):
    """The subset and weights of :func:`mean_gp` (float64 numpy; ``rbf_params``: the RBF
    part's log hyperparameters)."""
    import numpy as np

    from gpdm_jax.kernels import rbf  # float64: importing gpdm_jax turns on jax_enable_x64

    def k(A, B):
        return np.asarray(rbf(A, B, rbf_params["log_lengthscale"], rbf_params["log_variance"]))

    n = len(X)
    s2 = math.exp(rbf_params["log_variance"])
    probes = np.zeros((0, X.shape[1])) if probes is None else np.asarray(probes, np.float64)
    fit_at = np.concatenate([X, probes[0::2]])
    check = probes[1::2] if len(probes) >= 2 else X
    target = k(fit_at, X) @ alpha
    tol = exact = None
    if tolerance is not None:
        exact = k(check, X) @ alpha
        tol = tolerance * float(np.mean(np.std(exact, axis=0)))
    limit = n if points is None else min(int(points), n)
    sizes = [limit] if tolerance is None else (
        [m for m in _SUBSET_SIZES if m < limit] + [limit])
    order = _farthest_order(X, limit)
    for m in sizes:
        if m >= n:
            break
        sub = np.sort(order[:m])
        K = k(fit_at, X[sub])
        lhs = K.T @ K + 1e-6 * s2 * k(X[sub], X[sub]) + 1e-12 * s2 * s2 * np.eye(m)
        weights = np.linalg.solve(lhs, K.T @ target)
        if tol is None:
            return X[sub], weights
        err = float(np.sqrt(np.mean((k(check, X[sub]) @ weights - exact) ** 2)))
        if err <= tol:
            return X[sub], weights
    return X, alpha


#: Subset sizes :func:`mean_gp` tries with a tolerance (then 384, 512, ... up to ``n``).
_SUBSET_SIZES = tuple(32 * 2 ** (i // 2) * (3 if i % 2 else 2) // 2 for i in range(24))


def _farthest_order(X, m: int):
    import numpy as np

    X = np.asarray(X, np.float64)
    m = min(int(m), len(X))
    chosen = [int(np.argmin(np.sum((X - X.mean(axis=0)) ** 2, axis=1)))]
    d2 = np.sum((X - X[chosen[0]]) ** 2, axis=1)
    for _ in range(m - 1):
        j = int(np.argmax(d2))
        chosen.append(j)
        d2 = np.minimum(d2, np.sum((X - X[j]) ** 2, axis=1))
    return np.asarray(chosen)


def farthest_points(X, m: int):
    """Indices (sorted, int) of ``min(m, n)`` rows of ``X (n, q)`` chosen by farthest-point
    sampling: the row nearest the mean first, then each time the row farthest from those
    already chosen (deterministic; ties go to the lowest index). The first ``m`` of a longer
    ordering are the ordering of ``m``."""
    import numpy as np

    return np.sort(_farthest_order(X, m))


def gp_mean(gp: MeanGP, Xnew: jax.Array) -> jax.Array:
    """Predictive mean ``(m, p)`` at ``Xnew (m, q)`` (computed in ``gp.alpha``'s dtype)."""
    Xnew = Xnew.astype(gp.alpha.dtype)
    out = Xnew @ gp.linear_weights + gp.y_mean
    if "rbf" in gp.kernel:
        # The exponent rounds to ~1e-7 of |x|^2 / (2 ell^2): harmless next to the particle noise.
        arg = (Xnew @ gp.X_scaled.T + gp.log_scale[None, :]
               - gp.rbf_scale * jnp.sum(Xnew * Xnew, axis=1)[:, None])
        out = out + jnp.exp(arg) @ gp.alpha
    return out


@partial(jax.tree_util.register_dataclass, data_fields=["params", "X", "K_inv"],
         meta_fields=["kernel"])
@dataclass(frozen=True)
class VarianceGP:
    """What a GP's predictive (latent-function) variance needs, as plain matrix products.

    ``K_inv`` is formed once, in float64, from the posterior's Cholesky factor: per frame the
    variance is ``k(x, x) - k(x, X) K^-1 k(X, x)``, with no triangular solve inside the
    tracking loop (a LAPACK custom call inside ``lax.scan`` under ``vmap`` hung XLA:CPU in
    batch evaluation).
    """

    kernel: tuple[str, ...]
    params: dict
    X: jax.Array
    K_inv: jax.Array


def variance_gp(posterior) -> VarianceGP:
    """A float64 :class:`VarianceGP` from a :class:`gpdm_jax.gp.GPPosterior`."""
    import numpy as np
    import scipy.linalg

    L = np.asarray(posterior.L, np.float64)
    L_inv = scipy.linalg.solve_triangular(L, np.eye(len(L)), lower=True)
    f64 = partial(jnp.asarray, dtype=jnp.float64)
    return VarianceGP(tuple(posterior.kernel), jax.tree.map(f64, posterior.params),
                      f64(posterior.X), f64(L_inv.T @ L_inv))


def gp_variance(gp: VarianceGP, Xnew: jax.Array) -> jax.Array:
    """Latent-function predictive variance ``(m,)`` at ``Xnew (m, q)`` (float64)."""
    from gpdm_jax.kernels import kernel_diag, kernel_matrix

    Xnew = Xnew.astype(jnp.float64)
    Ks = kernel_matrix(gp.kernel, gp.params, Xnew, gp.X)
    signal = tuple(p for p in gp.kernel if p != "white")
    prior = kernel_diag(signal, gp.params, Xnew) if signal else jnp.zeros(Xnew.shape[0])
    return jnp.maximum(prior - jnp.sum((Ks @ gp.K_inv) * Ks, axis=1), 0.0)


# --- random draws -------------------------------------------------------------------------------


@partial(jax.jit, static_argnums=(1, 2))
def standard_normal(key, shape: tuple[int, ...], dtype=jnp.float32) -> jax.Array:
    """Standard normal draws ``shape`` by the Box-Muller transform of one block of random bits.

    ``jax.random.normal`` maps uniforms through ``erf_inv``, which is slower on XLA:CPU than
    a logarithm, a square root and a sine and cosine (docs/results.md). Uniforms have 24 bits:
    ``u1`` in ``(0, 1]``, so the radius is finite and at most ``sqrt(48 ln 2) = 5.8`` (a tail
    of probability 1e-7 is cut), ``u2`` in ``[0, 1)``.
    """
    size = math.prod(shape)
    half = (size + 1) // 2
    bits = jax.random.bits(key, (2, half), jnp.uint32)
    step = jnp.asarray(2.0**-24, dtype)
    u1 = ((bits[0] >> 8).astype(dtype) + 1) * step
    u2 = (bits[1] >> 8).astype(dtype) * step
    radius = jnp.sqrt(-2.0 * jnp.log(u1))
    turn = jnp.asarray(2.0 * math.pi, dtype) * u2
    z = jnp.concatenate([radius * jnp.cos(turn), radius * jnp.sin(turn)])
    return z[:size].reshape(shape)


def local_linear(v, d2, rows, targets, k: int, ridge: float):
    """A weighted ridge regression of ``targets`` on ``rows`` around ``v``, evaluated at ``v``.

    Over the ``k`` rows nearest to ``v`` (``d2``: squared distances of every row), weights
    ``w_i = exp(-d2_i / median(d2))`` (normalised); the fit ``y = b + (x - v) . beta``, intercept
    free, ``beta`` penalised by ``ridge (1 + sum_i w_i |x_i - v|^2) / (D + 1)``; the prediction
    is ``b``. Solved in the dual (a ``(k, k)`` system), in float64.

    Parameters
    ----------
    v : (D,) float
    d2 : (N,) float
    rows : (N, D) float
    targets : (N, m) float
    k : int
        Static; at most ``N``.
    ridge : float

    Returns
    -------
    (m,) float64
    """
    f64 = jnp.float64
    neg, idx = jax.lax.top_k(-d2, k)
    dk = jnp.maximum(-neg, 0.0).astype(f64)
    w = jnp.exp(-dk / (jnp.median(dk) + jnp.finfo(f64).tiny))
    w = w / jnp.sum(w)
    X = jnp.take(rows, idx, axis=0).astype(f64) - v.astype(f64)[None, :]
    Y = jnp.take(targets, idx, axis=0).astype(f64)
    xb, yb = w @ X, w @ Y
    Xc, Yc = X - xb[None, :], Y - yb[None, :]
    lam = ridge * (1.0 + w @ jnp.sum(X * X, axis=1)) / (X.shape[1] + 1)
    gram = (w[:, None] * Xc) @ Xc.T + lam * jnp.eye(k, dtype=f64)
    beta = Xc.T @ jnp.linalg.solve(gram, w[:, None] * Yc)
    return yb - xb @ beta
