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

Gradient: :func:`neg_log_posterior` (and so :func:`fit_objective`) carries a written-out
reverse-mode rule (Wang et al. 2008, appendix; Rasmussen & Williams 2006, eq. 5.9): with
``A = K^-1 B`` each GP term's gradient w.r.t. its kernel matrix is
``1/2 (p K^-1 - A S A^T)`` (p columns, S their weights), taken through the kernels by the chain
rule, so nothing is traced through Cholesky factors or triangular solves. Only
:func:`gpdm_terms` (the term-by-term values) stays plain autodiff, as the reference the rule is
tested against.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.scipy.linalg import solve_triangular

from gpdm_jax.kernels import kernel_matrix, sq_dist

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
    solve with n right-hand sides; blocks of at most ``base`` rows use a triangular solve. The
    default ``base`` gives one level at n = 350 (as fast as two, half the kernels to compile);
    :func:`_logdet_inverse` uses ``base=100`` on its half-size blocks (docs/results.md,
    "Measurements behind the design choices").
    """
    n = U.shape[0]
    if n <= base:
        return solve_triangular(U, jnp.eye(n, dtype=U.dtype), lower=False)
    h = n // 2
    Ai, Bi = _triu_inverse(U[:h, :h], base), _triu_inverse(U[h:, h:], base)
    upper = -((Ai @ U[:h, h:]) @ Bi)
    return jnp.block([[Ai, upper], [jnp.zeros((n - h, h), U.dtype), Bi]])


def _logdet_inverse(K: jax.Array, base: int = 100) -> tuple[jax.Array, jax.Array]:
    """``(log|K|, K^-1)`` of the symmetric positive definite ``K (n, n)`` from its Cholesky factor.

    ``K^-1 = U^-1 U^-T`` with ``U = L^T``. Above ``base`` rows the product is formed from the
    2 x 2 blocks of the triangular ``U^-1 = [[P, E], [0, Q]]``:
    ``[[P P^T + E E^T, E Q^T], [Q E^T, Q Q^T]]``, four half-size products instead of the dense
    product's eight (it skips the zero block and the symmetric half); the result is exactly
    symmetric, and faster than the dense product. The blocks P, Q are inverted with
    :func:`_triu_inverse` at the same ``base`` (two levels on a 175-row block), because
    XLA:CPU's triangular solve is much slower than its matrix product (docs/results.md).
    """
    n = K.shape[0]
    L = jnp.linalg.cholesky(K)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(L)))
    U = L.T
    if n <= base:
        Ui = solve_triangular(U, jnp.eye(n, dtype=K.dtype), lower=False)
        return logdet, Ui @ Ui.T
    h = n // 2
    P, Q = _triu_inverse(U[:h, :h], base), _triu_inverse(U[h:, h:], base)
    E = -((P @ U[:h, h:]) @ Q)
    top_right = E @ Q.T
    return logdet, jnp.block([[P @ P.T + E @ E.T, top_right], [top_right.T, Q @ Q.T]])


@jax.custom_jvp
def _chol_logdet_quad(K: jax.Array, B: jax.Array):
    """Cholesky of K; returns (log|K|, per-column b_k^T K^-1 b_k (p,)).

    The value comes from the Cholesky factor and one triangular solve. The derivative is written
    out (Rasmussen & Williams 2006, eq. 5.9) rather than traced through the Cholesky factor
    (whose traced derivative costs two n x n triangular solves, XLA's slowest dense operation
    here): ``d log|K| = tr(K^-1 dK)`` and ``d q_k = 2 a_k^T db_k - a_k^T dK a_k`` with
    ``a = K^-1 B``, a large saving on the GPDM objective + gradient (docs/results.md). The
    gradient needs the whole K^-1 (every entry of dK/dX contributes); it is formed from the
    Cholesky factor (:func:`_logdet_inverse`), never used to solve for the value.
    :func:`gpdm_terms` differentiates through this; the objective itself has its own
    whole-gradient rule (:func:`neg_log_posterior_and_terms`).
    """
    L = jnp.linalg.cholesky(K)
    Z = solve_triangular(L, B, lower=True)
    return 2.0 * jnp.sum(jnp.log(jnp.diag(L))), jnp.sum(Z * Z, axis=0)


@_chol_logdet_quad.defjvp
def _chol_logdet_quad_jvp(primals, tangents):
    K, B = primals
    dK, dB = tangents
    logdet, Kinv = _logdet_inverse(K)
    # The gradient needs K^-1 anyway, so the quadratic forms come from it with one matrix
    # product instead of a triangular solve with p right-hand sides (XLA:CPU's triangular solve
    # is several times slower than its product; the values agree to rounding).
    A = Kinv @ B
    out = (logdet, jnp.sum(B * A, axis=0))
    d_logdet = jnp.sum(Kinv * dK)
    d_q = 2.0 * jnp.sum(A * dB, axis=0) - jnp.sum(A * (dK @ A), axis=0)
    return out, (d_logdet, d_q)


def closed_form_w(q: jax.Array, n: int, kappa2) -> jax.Array:
    """Stationary point of f in w_k, ``sqrt(N / (q_k + 1/kappa^2))``, given q_k = y_k^T K^-1 y_k."""
    return jnp.sqrt(n / (q + 1.0 / kappa2))


def _assemble_terms(
    X, obs, dyn, log_w, N, D, n_pairs, start_idx, beta, M, kappa2,
    obs_noise_floor, dyn_noise_floor, logdet_Y, q, logdet_X, qx,
) -> dict:
    """The named terms from the two GPs' log-determinants and quadratic forms (q, qx)."""
    d = X.shape[1]
    n_seq = start_idx.shape[0]
    w = closed_form_w(q, N, kappa2) if log_w is None else jnp.exp(log_w)
    obs_noise = jnp.exp(obs["log_noise"]) + obs_noise_floor
    x_start = X[start_idx]
    dyn_noise = jnp.exp(dyn["log_noise"]) + dyn_noise_floor
    return {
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
        "dyn_const": beta * 0.5 * d * n_pairs * LOG_2PI,
        "dyn_logdet": beta * 0.5 * d * logdet_X,
        "dyn_quad": beta * 0.5 * jnp.sum(qx),
        "x1_const": beta * 0.5 * n_seq * d * LOG_2PI,
        "x1_quad": beta * 0.5 * jnp.sum(x_start * x_start),
        "prior_thetad": dyn["log_linear"]
        - 2.0 * dyn["log_lengthscale"]
        + dyn["log_variance"]
        - jnp.log(dyn_noise),
        "w": w,
    }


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

    Plain JAX (differentiable term by term with autodiff); :func:`neg_log_posterior_and_terms`
    gives the same values with a written-out gradient of their sum.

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
    # Observation term f_Y: y_k ~ N(0, K_Y / w_k^2).
    KY = kernel_matrix(OBS_KERNEL, obs_kernel_params(obs, obs_noise_floor, jitter), X)
    logdet_Y, q = _chol_logdet_quad(KY, Y)
    # Dynamics term f_X (times beta): X_out ~ N(0, K_X) column-wise, plus x_s ~ N(0, I).
    dyn_k = dyn_kernel_params(dyn, dyn_noise_floor, jitter)
    KX = kernel_matrix(DYN_KERNEL, dyn_k, X[in_idx])
    logdet_X, qx = _chol_logdet_quad(KX, X[out_idx])
    return _assemble_terms(
        X, obs, dyn, log_w, N, D, in_idx.shape[0], start_idx, beta, M, kappa2,
        obs_noise_floor, dyn_noise_floor, logdet_Y, q, logdet_X, qx,
    )


def _rbf_chain(G: jax.Array, K_rbf: jax.Array, r2: jax.Array, Xs: jax.Array, ell2):
    """Gradient of ``sum(G * K)`` through an RBF part ``K_rbf`` of K (G symmetric).

    ``dK_ij / dx_i = -K_rbf_ij (x_i - x_j) / ell^2``, ``dK / dlog ell = K_rbf r2 / ell^2``,
    ``dK / dlog s2 = K_rbf``. Returns (d/dXs (n, q), d/dlog ell, d/dlog s2).
    """
    H = G * K_rbf
    gX = (-2.0 / ell2) * (jnp.sum(H, axis=1)[:, None] * Xs - H @ Xs)
    return gX, jnp.sum(H * r2) / ell2, jnp.sum(H)


def _terms_and_gradient(
    X, obs, dyn, log_w, Y, in_idx, out_idx, start_idx, beta, M, kappa2,
    obs_noise_floor, dyn_noise_floor, jitter,
):
    """:func:`gpdm_terms` and the gradient of their sum w.r.t. ``(X, obs, dyn, log_w)``.

    For ``p`` columns B of one GP with weights S, ``1/2 p log|K| + 1/2 tr(S B^T K^-1 B)`` has
    ``d/dK = 1/2 (p K^-1 - A S A^T)``, ``A = K^-1 B``, and ``d/dB = A S``; the observation GP
    has B = Y, S = W^2 (the closed-form w needs no chain term: f is stationary in w there), the
    dynamics GP B = X_out, S = beta I. Everything else is elementwise.
    """
    N, D = Y.shape
    d = X.shape[1]

    # Observation GP.
    ell2 = jnp.exp(2.0 * obs["log_lengthscale"])
    e_noise = jnp.exp(obs["log_noise"])
    r2 = sq_dist(X, X)
    K_rbf = jnp.exp(obs["log_variance"]) * jnp.exp(-0.5 * r2 / ell2)
    KY = K_rbf + (e_noise + obs_noise_floor + jitter) * jnp.eye(N, dtype=X.dtype)
    logdet_Y, KYi = _logdet_inverse(KY)
    A = KYi @ Y
    q = jnp.sum(Y * A, axis=0)

    # Dynamics GP.
    X_in, X_out = X[in_idx], X[out_idx]
    n_pairs = X_in.shape[0]
    ell2_d = jnp.exp(2.0 * dyn["log_lengthscale"])
    e_noise_d = jnp.exp(dyn["log_noise"])
    r2_d = sq_dist(X_in, X_in)
    K_rbf_d = jnp.exp(dyn["log_variance"]) * jnp.exp(-0.5 * r2_d / ell2_d)
    K_lin = jnp.exp(dyn["log_linear"]) * (X_in @ X_in.T)
    KX = K_rbf_d + K_lin + (e_noise_d + dyn_noise_floor + jitter) * jnp.eye(n_pairs, dtype=X.dtype)
    logdet_X, KXi = _logdet_inverse(KX)
    A_d = KXi @ X_out
    qx = jnp.sum(X_out * A_d, axis=0)

    terms = _assemble_terms(
        X, obs, dyn, log_w, N, D, n_pairs, start_idx, beta, M, kappa2,
        obs_noise_floor, dyn_noise_floor, logdet_Y, q, logdet_X, qx,
    )
    w2 = terms["w"] ** 2

    G = 0.5 * D * KYi - 0.5 * ((A * w2) @ A.T)
    gX, g_ell, g_var = _rbf_chain(G, K_rbf, r2, X, ell2)
    g_obs = {
        "log_lengthscale": g_ell - 2.0 * M,
        "log_variance": g_var + M,
        "log_noise": e_noise * (jnp.trace(G) - M / (e_noise + obs_noise_floor)),
    }
    # d/dlog w_k of 1/2 w^2 q - N log w + w^2 / (2 kappa^2)
    g_w = None if log_w is None else w2 * (q + 1.0 / kappa2) - N

    G_d = (0.5 * beta) * (d * KXi - A_d @ A_d.T)
    gX_in, g_ell_d, g_var_d = _rbf_chain(G_d, K_rbf_d, r2_d, X_in, ell2_d)
    gX_in = gX_in + (2.0 * jnp.exp(dyn["log_linear"])) * (G_d @ X_in)
    g_dyn = {
        "log_linear": jnp.sum(G_d * K_lin) + 1.0,
        "log_lengthscale": g_ell_d - 2.0,
        "log_variance": g_var_d + 1.0,
        "log_noise": e_noise_d * (jnp.trace(G_d) - 1.0 / (e_noise_d + dyn_noise_floor)),
    }
    gX = (
        gX.at[in_idx].add(gX_in)
        .at[out_idx].add(beta * A_d)
        .at[start_idx].add(beta * X[start_idx])
    )
    return terms, (gX, g_obs, g_dyn, g_w)


def _total(terms: dict) -> jax.Array:
    return sum(v for k, v in terms.items() if k != "w")


_CONST_NAMES = ("Y", "in_idx", "out_idx", "start_idx", "beta", "M", "kappa2",
                "obs_noise_floor", "dyn_noise_floor", "jitter")


@jax.custom_vjp
def neg_log_posterior_and_terms(
    X, obs, dyn, log_w, Y, in_idx, out_idx, start_idx, beta, M, kappa2,
    obs_noise_floor, dyn_noise_floor, jitter,
) -> tuple[jax.Array, dict]:
    """``(f, terms)``: the negative log posterior and :func:`gpdm_terms` (same arguments).

    Reverse-mode differentiable in ``X``, ``obs``, ``dyn`` and ``log_w`` through the written-out
    gradient of :func:`_terms_and_gradient`, faster than autodiff of :func:`gpdm_terms` with
    the same inverse (docs/results.md). The terms are values only: differentiating one
    of them, or f w.r.t. the data or a constant, raises ``TypeError`` (use :func:`gpdm_terms`).
    """
    terms = gpdm_terms(
        X, obs, dyn, log_w, Y, in_idx, out_idx, start_idx, beta, M, kappa2,
        obs_noise_floor, dyn_noise_floor, jitter,
    )
    terms = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in terms.items()}
    return _total(terms), terms


def _nlp_fwd(*primals):
    for name, p in zip(_CONST_NAMES, primals[4:], strict=True):
        if any(leaf.perturbed for leaf in jax.tree.leaves(p)):
            raise TypeError(
                f"the GPDM objective's gradient covers X, obs, dyn and log_w only, not {name}; "
                "differentiate gpdm_terms instead"
            )
    terms, grads = _terms_and_gradient(*(jax.tree.map(lambda a: a.value, p) for p in primals))
    terms = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in terms.items()}
    return (_total(terms), terms), grads


def _nlp_bwd(grads, cotangents):
    ct_f, ct_terms = cotangents
    if not all(isinstance(c, SymbolicZero) for c in ct_terms.values()):
        raise TypeError(
            "the terms of neg_log_posterior_and_terms are values only; differentiate their "
            "sum f, or gpdm_terms term by term"
        )
    if isinstance(ct_f, SymbolicZero):
        scaled = jax.tree.map(jnp.zeros_like, grads)
    else:
        scaled = jax.tree.map(lambda g: ct_f * g, grads)
    return (*scaled, *([None] * len(_CONST_NAMES)))


neg_log_posterior_and_terms.defvjp(_nlp_fwd, _nlp_bwd, symbolic_zeros=True)


def neg_log_posterior(*a, **kw) -> jax.Array:
    """Wang's ``gpdmlikelihood`` value (arguments of :func:`gpdm_terms`), with the fast gradient.

    Positional arguments only are passed through the custom gradient; keywords fall back to
    the sum of :func:`gpdm_terms` (plain autodiff).
    """
    if kw:
        return _total(gpdm_terms(*a, **kw))
    return neg_log_posterior_and_terms(*a)[0]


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
    return neg_log_posterior_and_terms(*objective_args(y, args, y.get("log_w")))


neg_log_posterior_jit = jax.jit(neg_log_posterior)
value_and_grad_jit = jax.jit(jax.value_and_grad(lambda y, args: fit_objective(y, args)[0]))
# Value and gradient w.r.t. (X, obs, dyn, log_w): shared by the tests (reference values, finite
# differences) so each shape compiles once.
value_and_grad_parts_jit = jax.jit(jax.value_and_grad(neg_log_posterior, argnums=(0, 1, 2, 3)))
gpdm_terms_jit = jax.jit(gpdm_terms)
