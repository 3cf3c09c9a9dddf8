"""The GPDM negative log posterior (Wang, Fleet & Hertzmann, PAMI 2008, eq. 16-20), pure JAX.

Arrays and static sizes only; :mod:`gpdm_jax.gpdm` validates inputs and packs parameters. The
terms are exactly those of Wang's ``gpdmlikelihood`` (see tests/data/gpdm_reference/PROVENANCE.md
and the reference README), written from the formulas with Cholesky factors. Parameterisation
(all log space), with Wang's theta in brackets::

    obs: log_lengthscale  ell   = theta1^-1/2     dyn: log_linear      (thetad1)
         log_variance     (theta2)                     log_lengthscale ell_d = thetad2^-1/2
         log_noise        s2 = 1/theta3 - floor        log_variance    (thetad3)
                                                       log_noise       s2_d = 1/thetad4 - floor
    log_w (D,): per-output scales w_k, or None to profile them out (closed form, see below)

The noise variances are ``exp(log_noise) + floor``; with floor 0 this is Wang's model exactly.
Wang's improper priors p(theta) ~ prod theta_i^-M and p(thetad) ~ prod 1/thetad_i are kept on
his theta (``log theta1 = -2 log ell`` and so on), so the values reproduce his code.

Closed-form w (``log_w=None``): f is minimised over each w_k at
``w_k = sqrt(N / (y_k^T K_Y^-1 y_k + 1/kappa^2))`` (Wang's ``gpdmfitFull`` sets this between
optimiser runs). We substitute it at every evaluation (a profile objective); since df/dw = 0
there, the gradient w.r.t. X and theta equals the partial gradient at fixed w (envelope
theorem), and jax.grad through the closed form gives exactly that.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular

from gpdm_jax.kernels import kernel_matrix

LOG_2PI = float(np.log(2.0 * np.pi))

OBS_NAMES = ("log_lengthscale", "log_variance", "log_noise")
DYN_NAMES = ("log_linear", "log_lengthscale", "log_variance", "log_noise")


def obs_kernel_params(obs: dict, obs_noise_floor, jitter) -> dict:
    """Observation kernel (rbf + white) hyperparameters in :mod:`gpdm_jax.kernels` form."""
    noise = jnp.exp(obs["log_noise"]) + obs_noise_floor + jitter
    return {
        "rbf": {"log_lengthscale": obs["log_lengthscale"], "log_variance": obs["log_variance"]},
        "white": {"log_variance": jnp.log(noise)},
    }


def dyn_kernel_params(dyn: dict, dyn_noise_floor, jitter) -> dict:
    """Dynamics kernel (rbf + linear + white) hyperparameters in :mod:`gpdm_jax.kernels` form."""
    noise = jnp.exp(dyn["log_noise"]) + dyn_noise_floor + jitter
    return {
        "rbf": {"log_lengthscale": dyn["log_lengthscale"], "log_variance": dyn["log_variance"]},
        "linear": {"log_variance": dyn["log_linear"]},
        "white": {"log_variance": jnp.log(noise)},
    }


OBS_KERNEL = ("rbf", "white")
DYN_KERNEL = ("rbf", "linear", "white")


def _triu_inverse(U: jax.Array, base: int = 192) -> jax.Array:
    """Inverse of the upper-triangular ``U (n, n)`` by 2 x 2 blocks (recursion depth static).

    ``[[A, C], [0, B]]^-1 = [[A^-1, -A^-1 C B^-1], [0, B^-1]]``: the work goes into plain
    matrix products, which XLA's CPU backend runs several times faster than one triangular
    solve with n right-hand sides (n = 350, one core: ~1 ms against ~4 ms); blocks of at most
    ``base`` rows use a triangular solve. One level (two 175-row solves at n = 350) runs as fast
    as two levels (four 88-row solves) and compiles to half the kernels: 0.4 against 0.7 s of
    compile for Cholesky + inverse, ~7 ms either way (one core, under load).
    """
    n = U.shape[0]
    if n <= base:
        return solve_triangular(U, jnp.eye(n, dtype=U.dtype), lower=False)
    h = n // 2
    Ai, Bi = _triu_inverse(U[:h, :h], base), _triu_inverse(U[h:, h:], base)
    upper = -((Ai @ U[:h, h:]) @ Bi)
    return jnp.block([[Ai, upper], [jnp.zeros((n - h, h), U.dtype), Bi]])


@jax.custom_jvp
def _chol_logdet_quad(K: jax.Array, B: jax.Array):
    """Cholesky of K; returns (log|K|, per-column b_k^T K^-1 b_k (p,)).

    The value comes from the Cholesky factor and one triangular solve. The derivative is written
    out (Rasmussen & Williams 2006, eq. 5.9) rather than traced through the Cholesky factor
    (whose traced derivative costs two n x n triangular solves, XLA's slowest dense operation
    here): ``d log|K| = tr(K^-1 dK)`` and ``d q_k = 2 a_k^T db_k - a_k^T dK a_k`` with
    ``a = K^-1 B``. The GPDM objective + gradient at N = 350, D = 160 took about half the time
    (one core, measured). The gradient needs the whole K^-1 (every entry of dK/dX contributes);
    it is formed from the Cholesky factor as ``U^-1 U^-T`` (``U = L^T``), never used to solve
    for the value.
    """
    L = jnp.linalg.cholesky(K)
    Z = solve_triangular(L, B, lower=True)
    return 2.0 * jnp.sum(jnp.log(jnp.diag(L))), jnp.sum(Z * Z, axis=0)


@_chol_logdet_quad.defjvp
def _chol_logdet_quad_jvp(primals, tangents):
    K, B = primals
    dK, dB = tangents
    L = jnp.linalg.cholesky(K)
    # K^-1 = U^-1 U^-T with U = L^T; products in the A @ B and A @ B.T forms, which XLA's CPU
    # dot runs 2-3x faster than A.T @ B.
    Ui = _triu_inverse(L.T)
    Kinv = Ui @ Ui.T
    # The gradient needs K^-1 anyway, so the quadratic forms come from it with one matrix
    # product instead of a triangular solve with p right-hand sides (XLA:CPU's triangular solve
    # is several times slower than its product; the values agree to rounding, ~1e-15 relative).
    A = Kinv @ B
    out = (2.0 * jnp.sum(jnp.log(jnp.diag(L))), jnp.sum(B * A, axis=0))
    d_logdet = jnp.sum(Kinv * dK)
    d_q = 2.0 * jnp.sum(A * dB, axis=0) - jnp.sum(A * (dK @ A), axis=0)
    return out, (d_logdet, d_q)


def closed_form_w(q: jax.Array, n: int, kappa2) -> jax.Array:
    """Stationary point of f in w_k, ``sqrt(N / (q_k + 1/kappa^2))``, given q_k = y_k^T K^-1 y_k."""
    return jnp.sqrt(n / (q + 1.0 / kappa2))


def gpdm_terms(
    X: jax.Array,
    obs: dict,
    dyn: dict,
    log_w: jax.Array | None,
    Y: jax.Array,
    in_idx: jax.Array,
    out_idx: jax.Array,
    start_idx: jax.Array,
    beta,
    M,
    kappa2,
    obs_noise_floor,
    dyn_noise_floor,
    jitter,
) -> dict:
    """Every term of the negative log posterior, named as in the reference files.

    Parameters
    ----------
    X : (N, d) latent points; Y : (N, D) centred data.
    obs, dyn : dicts of scalar log-hyperparameters (``OBS_NAMES``, ``DYN_NAMES``).
    log_w : (D,) or None (closed form).
    in_idx, out_idx : (Np,) int rows of the dynamics pairs x_in -> x_out.
    start_idx : (S,) int first rows of the sequences.
    beta : dynamics weight (1, or D/d for the balanced GPDM); M : exponent of the theta prior;
    kappa2 : variance of the half-normal prior on w.

    Returns
    -------
    dict of scalar terms (their sum is the negative log posterior) plus ``"w"`` (D,).
    """
    N, D = Y.shape
    d = X.shape[1]
    n_pairs = in_idx.shape[0]
    n_seq = start_idx.shape[0]

    # Observation term f_Y: y_k ~ N(0, K_Y / w_k^2).
    obs_k = obs_kernel_params(obs, obs_noise_floor, jitter)
    KY = kernel_matrix(OBS_KERNEL, obs_k, X)
    logdet_Y, q = _chol_logdet_quad(KY, Y)
    w = closed_form_w(q, N, kappa2) if log_w is None else jnp.exp(log_w)
    obs_noise = jnp.exp(obs["log_noise"]) + obs_noise_floor
    terms = {
        "obs_const": 0.5 * D * N * LOG_2PI,
        "obs_logdet": 0.5 * D * logdet_Y,
        "obs_quad": 0.5 * jnp.sum(w * w * q),
        "obs_logw": -N * jnp.sum(jnp.log(w)),
        # M (log theta1 + log theta2 + log theta3), theta1 = ell^-2, theta3 = 1 / noise
        "prior_theta": M
        * (-2.0 * obs["log_lengthscale"] + obs["log_variance"] - jnp.log(obs_noise)),
        # half-normal prior on w_k with variance kappa^2, with its normaliser
        "prior_w": -D * np.log(2.0)
        + 0.5 * D * jnp.log(2.0 * np.pi * kappa2)
        + jnp.sum(w * w) / (2.0 * kappa2),
    }

    # Dynamics term f_X (times beta): X_out ~ N(0, K_X) column-wise, plus x_s ~ N(0, I).
    dyn_k = dyn_kernel_params(dyn, dyn_noise_floor, jitter)
    X_in, X_out = X[in_idx], X[out_idx]
    KX = kernel_matrix(DYN_KERNEL, dyn_k, X_in)
    logdet_X, qx = _chol_logdet_quad(KX, X_out)
    x_start = X[start_idx]
    dyn_noise = jnp.exp(dyn["log_noise"]) + dyn_noise_floor
    terms |= {
        "dyn_const": beta * 0.5 * d * n_pairs * LOG_2PI,
        "dyn_logdet": beta * 0.5 * d * logdet_X,
        "dyn_quad": beta * 0.5 * jnp.sum(qx),
        "x1_const": beta * 0.5 * n_seq * d * LOG_2PI,
        "x1_quad": beta * 0.5 * jnp.sum(x_start * x_start),
        "prior_thetad": dyn["log_linear"]
        - 2.0 * dyn["log_lengthscale"]
        + dyn["log_variance"]
        - jnp.log(dyn_noise),
    }
    terms["w"] = w
    return terms


def neg_log_posterior(*a, **kw) -> jax.Array:
    """Sum of :func:`gpdm_terms` (same arguments): Wang's ``gpdmlikelihood`` value."""
    terms = gpdm_terms(*a, **kw)
    return sum(v for k, v in terms.items() if k != "w")


def objective_args(y: dict, args: dict, log_w) -> tuple:
    """The positional arguments of :func:`gpdm_terms` for trainable ``y`` and fixed ``args``."""
    obs = {**args["fixed_obs"], **y["obs"]}
    return (y["X"], obs, y["dyn"], log_w, args["Y"], args["in_idx"], args["out_idx"],
            args["start_idx"], args["beta"], args["M"], args["kappa2"],
            args["obs_noise_floor"], args["dyn_noise_floor"], args["jitter"])


def fit_objective(y: dict, args: dict):
    """Objective for :func:`gpdm_jax._optim.minimise`: trainable ``y`` merged with fixed ``args``.

    ``y`` has ``X``, ``obs``, ``dyn`` and optionally ``log_w``; ``args["fixed_obs"]`` holds any
    observation hyperparameters held fixed (Wang's REMOVE_REDUNDANT_SCALE fixes the RBF
    variance, which the scales w make redundant). Returns ``(value, terms)``: the terms of
    :func:`gpdm_terms` ride along as the solver's auxiliary output, so the fit reports them at
    the final point without compiling a second function.
    """
    terms = gpdm_terms(*objective_args(y, args, y.get("log_w")))
    f = sum(v for k, v in terms.items() if k != "w")
    return f, {k: jnp.asarray(v, dtype=jnp.float64) for k, v in terms.items()}


neg_log_posterior_jit = jax.jit(neg_log_posterior)
value_and_grad_jit = jax.jit(jax.value_and_grad(lambda y, args: fit_objective(y, args)[0]))
# Value and gradient w.r.t. (X, obs, dyn, log_w): shared by the tests (reference values, finite
# differences) so each shape compiles once.
value_and_grad_parts_jit = jax.jit(jax.value_and_grad(neg_log_posterior, argnums=(0, 1, 2, 3)))
gpdm_terms_jit = jax.jit(gpdm_terms)
