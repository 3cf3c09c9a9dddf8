"""Gaussian Process Dynamical Model (Wang, Fleet & Hertzmann, PAMI 2008).

A GPDM learns latent points X (N x d) for N frames of D-dimensional data Y together with two GPs:
an observation map X -> Y (RBF + noise kernel, per-output scales w) and first-order dynamics
x_{t-1} -> x_t (RBF + linear + noise kernel) inside each training sequence. Fitting minimises the
negative log posterior of :mod:`gpdm_jax._objective` over X and the log-hyperparameters with an
optimistix solver, from a PCA initialisation::

    model = GPDM(latent_dim=6, balanced=True).fit(Y, segments=[0, 350])   # two sequences
    post = model.posterior()                      # frozen pytree for the real-time loop
    x_next = predict_dynamics(post, X)            # (m, d) dynamics mean mu_X
    mean, var = predict_observation(post, X)      # (m, D) mu_V and (m,) sigma^2_V

Choices (documented here, tested in tests/gpdm_jax):

- ``segments``: 0-based first rows of the sequences; no dynamics pair crosses a boundary and each
  sequence start gets the N(0, I) prior (Wang's code).
- ``balanced=True`` multiplies the whole dynamics term by D/d (Wang et al. 2008, section 4.1),
  otherwise 1.
- ``w="closed_form"`` (default): the scales w are not optimised but set to their closed-form
  optimum at every objective evaluation (Wang's ``gpdmfitFull`` did this between optimiser runs;
  doing it inside the objective keeps one smooth function for the quasi-Newton solver, and by the
  envelope theorem its gradient is the partial gradient at fixed w). ``w="joint"`` optimises
  log w together with everything else instead.
- ``fix_obs_variance=True`` holds the observation RBF variance at 1 (Wang's
  REMOVE_REDUNDANT_SCALE: w absorbs the overall scale, so the variance is a flat direction).
- ``dyn_noise_floor``: the dynamics noise variance is ``exp(log_noise) + floor``. Left free
  (floor 0) it collapses towards zero as the dynamics GP interpolates the training path, which
  makes the dynamics overconfident; the floor keeps it at least ``floor`` (latent units^2).
- Latent scale: the PCA initialisation is divided by the standard deviation of its first
  component, so the largest latent direction has unit variance (the x_s prior is N(0, I)); a
  tiny seeded jitter (1e-3) breaks the symmetry of directions the data does not span.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpdm_jax import _objective, _optim
from gpdm_jax.gp import GPPosterior, make_posterior, predict

__all__ = [
    "GPDM",
    "GPDMPosterior",
    "dynamics_pairs",
    "neg_log_posterior",
    "predict_dynamics",
    "predict_observation",
]

W_MODES = ("closed_form", "joint")


@dataclass(frozen=True, slots=True)
class GPDMPosterior:
    """Frozen GPDM posterior (a JAX pytree).

    Attributes
    ----------
    observation : GPPosterior
        Latent (d) -> data (D) GP over all N training frames, ``output_scale`` = w.
    dynamics : GPPosterior
        x_{t-1} (d) -> x_t (d) GP over the Np dynamics pairs.
    """

    observation: GPPosterior
    dynamics: GPPosterior

    @property
    def latent_dim(self) -> int:
        return int(self.observation.X.shape[1])

    @property
    def latent(self) -> jax.Array:
        """(N, d) training latent points."""
        return self.observation.X


jax.tree_util.register_dataclass(
    GPDMPosterior, data_fields=["observation", "dynamics"], meta_fields=[]
)


def predict_dynamics(posterior: GPDMPosterior, X: Any) -> jax.Array:
    """Dynamics mean mu_X: the expected next latent point ``(m, d)`` for each row of X (m, d)."""
    return predict(posterior.dynamics, X)[0]


def predict_observation(posterior: GPDMPosterior, X: Any) -> tuple[jax.Array, jax.Array]:
    """Observation mean mu_V ``(m, D)`` and variance sigma^2_V ``(m,)`` at latent ``X (m, d)``.

    The variance is the noise-free ``k(x, x) - k(x, X) K^-1 k(X, x)`` in kernel units (the
    quantity of Wang et al.'s Fig. 1 and the tracker's likelihood); output k's variance is
    ``var / w_k**2``.
    """
    return predict(posterior.observation, X)


def _check_segments(segments: Any, n: int) -> np.ndarray:
    seg = np.atleast_1d(np.asarray([0] if segments is None else segments))
    if seg.ndim != 1 or seg.size == 0 or not np.issubdtype(seg.dtype, np.integer):
        raise ValueError(f"segments must be a 1-D list of integer start rows, got {segments!r}")
    seg = seg.astype(np.int64)
    if seg[0] != 0 or np.any(np.diff(seg) <= 0) or seg[-1] >= n:
        raise ValueError(
            f"segments must start at 0 and increase strictly below N = {n}, got {seg.tolist()}"
        )
    return seg


def dynamics_pairs(segments: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(in_idx, out_idx)`` of the pairs x_{t-1} -> x_t, none crossing a sequence start."""
    seg = _check_segments(segments, n)
    t = np.setdiff1d(np.arange(1, n), seg)
    return (t - 1).astype(np.int32), t.astype(np.int32)


def neg_log_posterior(
    X: Any,
    Y: Any,
    segments: Any,
    obs: dict,
    dyn: dict,
    w: Any | None = None,
    *,
    beta: float = 1.0,
    M: float = 1.0,
    kappa2: float = 1e6,
    obs_noise_floor: float = 0.0,
    dyn_noise_floor: float = 0.0,
    jitter: float = 0.0,
) -> jax.Array:
    """The GPDM negative log posterior with every constant (Wang's ``gpdmlikelihood``).

    Traceable in ``X``, ``obs``, ``dyn`` and ``w`` (differentiate with ``jax.grad``).

    Parameters
    ----------
    X : (N, d) latent points
    Y : (N, D) centred data
    segments : sequence of int
        0-based first rows of the sequences.
    obs : dict
        ``log_lengthscale``, ``log_variance``, ``log_noise`` (see :mod:`gpdm_jax._objective`).
    dyn : dict
        ``log_linear``, ``log_lengthscale``, ``log_variance``, ``log_noise``.
    w : (D,) or None
        Per-output scales; None uses their closed-form optimum.
    beta : float
        Dynamics weight (D/d for the balanced GPDM).
    """
    Y = jnp.asarray(Y, dtype=jnp.float64)
    X = jnp.asarray(X, dtype=jnp.float64)
    in_idx, out_idx = dynamics_pairs(segments, Y.shape[0])
    start_idx = _check_segments(segments, Y.shape[0]).astype(np.int32)
    log_w = None if w is None else jnp.log(jnp.asarray(w, dtype=jnp.float64))
    return _objective.neg_log_posterior_jit(
        X,
        obs,
        dyn,
        log_w,
        Y,
        jnp.asarray(in_idx),
        jnp.asarray(out_idx),
        jnp.asarray(start_idx),
        beta,
        M,
        kappa2,
        obs_noise_floor,
        dyn_noise_floor,
        jitter,
    )


def pca_latent(Y: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """PCA scores ``(N, d)`` of centred ``Y`` and the explained variances ``(d,)``."""
    U, s, _ = np.linalg.svd(Y, full_matrices=False)
    k = min(d, s.size)
    scores = np.zeros((Y.shape[0], d))
    scores[:, :k] = U[:, :k] * s[:k]
    var = np.zeros(d)
    var[:k] = s[:k] ** 2 / Y.shape[0]
    return scores, var


class GPDM:
    """Gaussian Process Dynamical Model (scikit-learn contract; see the module docstring).

    Parameters
    ----------
    latent_dim : int
        d, the latent dimension (6 in the seed).
    balanced : bool
        Weight the dynamics term by D/d.
    w : {"closed_form", "joint"}
        How the per-output scales are set.
    fix_obs_variance : bool
        Hold the observation RBF variance at 1.
    dyn_noise_floor, obs_noise_floor : float
        Lower bounds on the dynamics / observation noise variances (0 = Wang's model).
    optimiser : {"lbfgs", "bfgs", "cg", "gd"}
    max_iters : int
        Budget of objective-and-gradient evaluations.
    M, kappa2 : float
        Exponent of the 1/theta prior and variance of the w prior (Wang: 1 and 1e6).
    jitter : float
        Added to both kernel diagonals (inside the noise; 0 reproduces Wang's values).
    seed : int
        Seeds the initial symmetry-breaking jitter.
    progress : bool
        tqdm bar while fitting.

    Attributes
    ----------
    latent_ : (N, d) float64
    y_mean_ : (D,) float64
    obs_params_, dyn_params_ : dict of float
        Log-hyperparameters (``log_noise`` excludes the floor).
    w_ : (D,) float64
    segments_ : (S,) int
    history_ : (n_iter + 1,) float64
        Negative log posterior after each accepted optimiser step.
    neg_log_posterior_, n_iter_, n_evals_, converged_, compile_s_, run_s_, compile_cpu_s_
    """

    def __init__(
        self,
        latent_dim: int = 6,
        *,
        balanced: bool = True,
        w: str = "closed_form",
        fix_obs_variance: bool = True,
        dyn_noise_floor: float = 1e-4,
        obs_noise_floor: float = 1e-6,
        optimiser: str = "lbfgs",
        max_iters: int = 1000,
        M: float = 1.0,
        kappa2: float = 1e6,
        jitter: float = 1e-10,
        seed: int = 0,
        progress: bool = True,
    ) -> None:
        self.latent_dim = latent_dim
        self.balanced = balanced
        self.w = w
        self.fix_obs_variance = fix_obs_variance
        self.dyn_noise_floor = dyn_noise_floor
        self.obs_noise_floor = obs_noise_floor
        self.optimiser = optimiser
        self.max_iters = max_iters
        self.M = M
        self.kappa2 = kappa2
        self.jitter = jitter
        self.seed = seed
        self.progress = progress

    def _args(self, Yc: np.ndarray, seg: np.ndarray) -> dict:
        in_idx, out_idx = dynamics_pairs(seg, Yc.shape[0])
        D = Yc.shape[1]
        beta = D / self.latent_dim if self.balanced else 1.0
        fixed_obs = {"log_variance": jnp.float64(0.0)} if self.fix_obs_variance else {}
        return {
            "Y": jnp.asarray(Yc),
            "in_idx": jnp.asarray(in_idx),
            "out_idx": jnp.asarray(out_idx),
            "start_idx": jnp.asarray(seg.astype(np.int32)),
            "beta": jnp.float64(beta),
            "M": jnp.float64(self.M),
            "kappa2": jnp.float64(self.kappa2),
            "obs_noise_floor": jnp.float64(self.obs_noise_floor),
            "dyn_noise_floor": jnp.float64(self.dyn_noise_floor),
            "jitter": jnp.float64(self.jitter),
            "fixed_obs": fixed_obs,
        }

    def fit(self, Y: Any, segments: Any = None) -> GPDM:
        """Learn latent points and hyperparameters from ``Y (N, D)``.

        Parameters
        ----------
        Y : (N, D) array
            Descriptors of all training frames, sequences stacked in time order.
        segments : sequence of int, optional
            0-based first row of each sequence (default: one sequence).

        Returns
        -------
        self
        """
        if self.w not in W_MODES:
            raise ValueError(f"w must be one of {W_MODES}, got {self.w!r}")
        if self.optimiser not in _optim.OPTIMISERS:
            raise ValueError(
                f"unknown optimiser {self.optimiser!r}; use one of {_optim.OPTIMISERS}"
            )
        Y = np.asarray(Y, dtype=np.float64)
        if Y.ndim != 2:
            raise ValueError(f"Y must be (n_frames, n_features), got shape {Y.shape}")
        if not np.all(np.isfinite(Y)):
            raise ValueError("Y must be finite (found NaN or inf); drop or repair those frames")
        N, D = Y.shape
        d = int(self.latent_dim)
        if not 1 <= d < N:
            raise ValueError(f"latent_dim must be in [1, N) = [1, {N}), got {self.latent_dim}")
        seg = _check_segments(segments, N)
        in_idx, _ = dynamics_pairs(seg, N)
        if in_idx.size < 2:
            raise ValueError(
                f"need at least 2 dynamics pairs, got {in_idx.size}; give longer sequences"
            )
        self.y_mean_ = Y.mean(axis=0)
        Yc = Y - self.y_mean_
        scores, _ = pca_latent(Yc, d)
        scale = np.std(scores[:, 0]) or 1.0
        rng = np.random.default_rng(self.seed)
        X0 = scores / scale + 1e-3 * rng.standard_normal((N, d))

        args = self._args(Yc, seg)
        obs0 = {"log_lengthscale": 0.0, "log_noise": np.log(0.1)}
        if not self.fix_obs_variance:
            obs0["log_variance"] = 0.0
        dyn0 = {
            "log_linear": np.log(0.9),
            "log_lengthscale": 0.0,
            "log_variance": 0.0,
            "log_noise": np.log(0.01),
        }
        y0: dict[str, Any] = {"X": X0, "obs": obs0, "dyn": dyn0}
        if self.w == "joint":
            y0["log_w"] = np.zeros(D)
        y0 = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype=jnp.float64), y0)
        if self.w == "joint":
            # Start w at its closed-form optimum for the initial X and theta.
            t = _objective.gpdm_terms_jit(*_objective.objective_args(y0, args, None))
            y0["log_w"] = jnp.log(t["w"])

        res = _optim.minimise(
            _objective.fit_objective,
            y0,
            args,
            optimiser=self.optimiser,
            max_iters=self.max_iters,
            progress=self.progress,
            desc="GPDM",
        )
        y = res.y
        terms = res.aux  # gpdm_terms at res.y, from the solver (no second compile)
        self.latent_ = np.asarray(y["X"])
        self.obs_params_ = {k: float(v) for k, v in {**args["fixed_obs"], **y["obs"]}.items()}
        self.dyn_params_ = {k: float(v) for k, v in y["dyn"].items()}
        self.w_ = np.asarray(terms["w"])
        self.segments_ = seg
        self.terms_ = {k: float(v) for k, v in terms.items() if k != "w"}
        self.neg_log_posterior_ = float(sum(self.terms_.values()))
        self.history_ = res.history
        self.n_iter_, self.n_evals_, self.converged_ = res.n_iter, res.n_evals, res.converged
        self.compile_s_, self.run_s_ = res.compile_s, res.run_s
        self.compile_cpu_s_ = res.compile_cpu_s
        self._Y = Y
        return self

    def posterior(self) -> GPDMPosterior:
        """Frozen posterior (Cholesky factors, alpha) of both GPs at the fitted parameters."""
        if not hasattr(self, "latent_"):
            raise ValueError("this GPDM is not fitted yet; call fit(Y, segments) first")
        obs = {k: jnp.float64(v) for k, v in self.obs_params_.items()}
        dyn = {k: jnp.float64(v) for k, v in self.dyn_params_.items()}
        # Noise floors go into the white part; the jitter is added by make_posterior.
        obs_k = _objective.obs_kernel_params(obs, self.obs_noise_floor, 0.0)
        dyn_k = _objective.dyn_kernel_params(dyn, self.dyn_noise_floor, 0.0)
        in_idx, out_idx = dynamics_pairs(self.segments_, self.latent_.shape[0])
        X = self.latent_
        observation = make_posterior(
            _objective.OBS_KERNEL,
            obs_k,
            X,
            self._Y,
            y_mean=self.y_mean_,
            output_scale=self.w_,
            jitter=self.jitter,
        )
        dynamics = make_posterior(
            _objective.DYN_KERNEL, dyn_k, X[in_idx], X[out_idx], jitter=self.jitter
        )
        return GPDMPosterior(observation=observation, dynamics=dynamics)
