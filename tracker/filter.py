"""A generic, jitted particle filter over a pluggable tracking model.

The filter knows nothing about GPDMs: a model is three pure functions (the :class:`TrackingModel`
protocol) and its arrays are a separate pytree ``params``, so the same compiled step serves any
model whose arrays have the same shapes.

- ``propagate(params, particles, key) -> particles``: one step of the dynamics (for volpose: the
  GPDM dynamics mean plus noise). ``particles`` is an array ``(n_particles, ...)`` or a pytree of
  such arrays.
- ``log_likelihood(params, particles, observation, aux) -> (log_lik (n_particles,), aux)``: the
  log-likelihood of the frame's observation under each particle (for volpose:
  ``max_psi -||x^psi - x^p||^2 / nu - sigma^2_V(x^psi) / w``, :mod:`tracker.volume_model`).
  ``aux`` is a small pytree of per-frame values that the model carries from frame to frame and
  reports in the estimate (for volpose: the best azimuth, around which the next frame
  searches); it must come back with the structure, shapes and dtypes it went in with. Use
  ``()`` when a model needs none.
- optional ``reinit(params, observation, aux, key) -> (particles, aux)``: fresh particles drawn
  from the observation alone (for volpose: around the back-mapped latent points), used when the
  tracker has lost the target. They start with uniform weights and are weighted by the
  likelihood like propagated ones (the usual heuristic: the proposal is treated as the prior, so
  the frame's ``log_marginal`` is not ``log p(y_t | y_<t)``; such frames are flagged
  ``reinitialised``). Set the attribute to ``None`` (or leave it out) to disable.

One frame is one jitted call, :meth:`ParticleFilter.step`: propagate; if the frame is valid,
weight; if the best particle's log-likelihood is below ``FilterParams.reinit_log_likelihood`` (or
no particle has a finite one) and the model has ``reinit``, re-initialise and weight again;
estimate (the weighted mean and standard deviation of the particles, the effective sample size and
the log marginal likelihood ``log p(y_t | y_<t)``); resample when the ESS falls below
``resample_threshold * n_particles``. A frame with ``valid=False`` (an empty or degenerate hull)
only propagates and returns an estimate flagged ``has_estimate=False`` (the mean of the prediction,
never NaN). :meth:`ParticleFilter.run` scans the same step over a sequence with ``lax.scan`` and
:meth:`ParticleFilter.run_batch` maps ``run`` over many sequences with ``vmap``: all three give the
same numbers for the same key. Pass the *same* key to every ``step``: the state counts frames and
the step folds the count into the key (``fold_in(key, 3 frame + i)``) inside the compiled call,
so a live loop does no per-frame key work on the host (indexing a key array costs more than the
whole step) and ``run`` is exactly a loop of ``step``.

The initial state is the belief *before* the first frame: the first ``step`` propagates it.

Examples
--------
A 1-D random walk observed with unit noise:

>>> import jax, jax.numpy as jnp
>>> model = FunctionModel(
...     propagate=lambda p, x, k: x + p["q"] * jax.random.normal(k, x.shape, x.dtype),
...     log_likelihood=lambda p, x, y, aux: (-0.5 * (y - x[:, 0]) ** 2, aux),
... )
>>> pf = ParticleFilter(model, {"q": jnp.float32(0.1)})
>>> state = pf.init(jnp.zeros((100, 1)))
>>> state, est = pf.step(state, jnp.float32(0.5), True, jax.random.key(0))
>>> est.mean.shape, bool(est.has_estimate)
((1,), True)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from tracker import _kernels

__all__ = [
    "TrackingModel",
    "FunctionModel",
    "FilterParams",
    "FilterState",
    "Estimate",
    "ParticleFilter",
    "stack_states",
]

PyTree = Any


@runtime_checkable
class TrackingModel(Protocol):
    """What the filter needs from a model: pure, jit-traceable functions of arrays.

    The model object itself is static (hashed into the compiled step, like a ``static_argnums``
    argument), so it must be hashable and hold no arrays: put arrays in ``params``. A frozen
    dataclass of functions and Python numbers (such as :class:`FunctionModel`) qualifies.
    ``reinit`` may also be ``None`` or absent.
    """

    def propagate(self, params: PyTree, particles: PyTree, key: jax.Array) -> PyTree:
        """Particles ``(n_particles, ...)`` one step later (same structure, shapes, dtypes)."""
        ...

    def log_likelihood(
        self, params: PyTree, particles: PyTree, observation: PyTree, aux: PyTree
    ) -> tuple[jax.Array, PyTree]:
        """``(log_lik (n_particles,), aux)``; ``-inf`` and NaN count as zero likelihood."""
        ...


@dataclass(frozen=True, slots=True)
class FunctionModel:
    """A :class:`TrackingModel` assembled from plain functions (see the module docstring).

    Parameters
    ----------
    propagate : callable ``(params, particles, key) -> particles``
    log_likelihood : callable ``(params, particles, observation, aux) -> (log_lik, aux)``
    reinit : callable ``(params, observation, aux, key) -> (particles, aux)``, optional
    """

    propagate: Callable[..., PyTree]
    log_likelihood: Callable[..., tuple[jax.Array, PyTree]]
    reinit: Callable[..., tuple[PyTree, PyTree]] | None = None

    def __post_init__(self) -> None:
        for name in ("propagate", "log_likelihood"):
            if not callable(getattr(self, name)):
                raise ValueError(f"FunctionModel.{name} must be callable")
        if self.reinit is not None and not callable(self.reinit):
            raise ValueError("FunctionModel.reinit must be callable or None")


#: Floating dtype of the particles and log-weights, also under x64 (half the memory traffic of
#: float64, far more precision than the particle noise needs).
DTYPE = jnp.float32


def _is_number(value) -> bool:
    # Python or NumPy scalars are checked; traced or array values (inside jit / vmap, or a batch
    # of configurations) pass through unchecked.
    return isinstance(value, (int, float, np.number))


@partial(jax.tree_util.register_dataclass,
         data_fields=["resample_threshold", "reinit_log_likelihood", "reinit_after_gap"],
         meta_fields=["scheme"])
@dataclass(frozen=True)
class FilterParams:
    """Settings of the filter itself (the model's own settings live in the model).

    A pytree: the two thresholds are traced values, so changing them (or mapping over several)
    does not recompile; ``scheme`` is static.

    Parameters
    ----------
    resample_threshold : float in [0, 1]
        Resample when ``ESS < resample_threshold * n_particles`` (1.0: every informative frame
        whose weights are not exactly uniform; 0.0: never).
    reinit_log_likelihood : float
        Re-initialise (with the model's ``reinit``) when the best particle's log-likelihood is
        below this, i.e. when every particle explains the frame badly. ``-inf`` (default):
        only when no particle has a finite log-likelihood.
    reinit_after_gap : int
        On the first valid frame after at least this many consecutive frames without an
        estimate (the person left the box and came back, perhaps elsewhere in the motion or
        turned), also draw fresh particles with ``reinit`` and keep them if their best
        log-likelihood beats the propagated particles' best. 0 (default): never.
    scheme : {"systematic", "stratified", "multinomial", "residual"}
        Resampling scheme (:mod:`tracker.resampling`).
    """

    resample_threshold: float = 0.5
    reinit_log_likelihood: float = -math.inf
    reinit_after_gap: int = 0
    scheme: str = "systematic"

    def __post_init__(self) -> None:
        r = self.resample_threshold
        if _is_number(r) and not 0.0 <= r <= 1.0:
            raise ValueError(f"resample_threshold must be in [0, 1], got {r}")
        if _is_number(self.reinit_log_likelihood) and math.isnan(self.reinit_log_likelihood):
            raise ValueError("reinit_log_likelihood must be a number or -inf, got nan")
        if _is_number(self.reinit_after_gap) and self.reinit_after_gap < 0:
            raise ValueError(f"reinit_after_gap must be >= 0, got {self.reinit_after_gap}")
        if self.scheme not in _kernels.SCHEMES:
            raise ValueError(
                f"unknown resampling scheme {self.scheme!r}; use one of "
                f"{', '.join(_kernels.SCHEMES)}"
            )


@partial(jax.tree_util.register_dataclass,
         data_fields=["particles", "log_weights", "ess", "frame", "missed", "aux"],
         meta_fields=[])
@dataclass(frozen=True)
class FilterState:
    """The filter's belief after a frame (a pytree: it goes through jit, scan and vmap).

    Attributes
    ----------
    particles : (n_particles, ...) float, or a pytree of such arrays
    log_weights : (n_particles,) float
        Normalised (``logsumexp == 0``); uniform right after resampling.
    ess : () float
        Effective sample size of ``log_weights``.
    frame : () int32
        Frames processed so far (folded into the step's key).
    missed : () int32
        Consecutive frames without an estimate up to now (see
        ``FilterParams.reinit_after_gap``).
    aux : pytree
        The model's per-frame memory (see :class:`TrackingModel`), ``()`` when unused.
    """

    particles: PyTree
    log_weights: jax.Array
    ess: jax.Array
    frame: jax.Array
    missed: jax.Array
    aux: PyTree = ()

    @property
    def n_particles(self) -> int:
        return int(self.log_weights.shape[-1])


@partial(
    jax.tree_util.register_dataclass,
    data_fields=["mean", "std", "has_estimate", "ess", "log_marginal", "max_log_likelihood",
                 "resampled", "reinitialised", "aux"],
    meta_fields=[],
)
@dataclass(frozen=True)
class Estimate:
    """The filter's output for one frame (or, from ``run``, stacked over frames on axis 0).

    Attributes
    ----------
    mean : (...) float, pytree like one particle
        Weighted mean of the particles before resampling; on a frame without an estimate, the
        mean of the prediction (finite, but flagged).
    std : (...) float, pytree like one particle
        Weighted standard deviation per coordinate (the spread of the belief).
    has_estimate : () bool
        False for an invalid frame, or when no particle had a finite log-likelihood.
    ess : () float
        Effective sample size of the weights before resampling, in ``[1, n_particles]``: a
        confidence (low = few particles explain the frame). On a frame without an estimate, the
        ESS of the carried weights.
    log_marginal : () float
        ``log p(y_t | y_<t)`` estimated as ``logsumexp(log_w_prior + log_lik)``; ``-inf`` on a
        frame without an estimate.
    max_log_likelihood : () float
        Best particle's log-likelihood (``-inf`` on a frame without an estimate).
    resampled, reinitialised : () bool
        Whether this frame resampled / re-initialised the particles.
    aux : pytree
        The model's per-frame values (e.g. the best azimuth), unchanged on a frame without an
        estimate.
    """

    mean: PyTree
    std: PyTree
    has_estimate: jax.Array
    ess: jax.Array
    log_marginal: jax.Array
    max_log_likelihood: jax.Array
    resampled: jax.Array
    reinitialised: jax.Array
    aux: PyTree = ()


def stack_states(states: Sequence[FilterState]) -> FilterState:
    """Stack initial states (same shapes) on a new leading axis, for :meth:`run_batch`."""
    if not states:
        raise ValueError("stack_states needs at least one state")
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *states)


# --- the step ---------------------------------------------------------------------------------


def _cast_like(new: PyTree, like: PyTree, what: str) -> PyTree:
    """``new`` with the dtypes of ``like``; a clear error if the structure or shapes differ."""
    if jax.tree.structure(new) != jax.tree.structure(like):
        raise ValueError(
            f"the model's {what} returned a pytree {jax.tree.structure(new)} but the filter "
            f"carries {jax.tree.structure(like)}; return the same structure it was given"
        )

    def cast(a, b):
        a = jnp.asarray(a)
        if a.shape != b.shape:
            raise ValueError(
                f"the model's {what} returned shape {a.shape} where the filter carries "
                f"{b.shape}; keep shapes fixed (pad to a capacity)"
            )
        return a.astype(b.dtype)

    return jax.tree.map(cast, new, like)


def _weighted_moments(w, particles):
    """Weighted mean and standard deviation over the particle axis, leaf by leaf."""
    mean = jax.tree.map(lambda x: jnp.tensordot(w, x, axes=1), particles)
    var = jax.tree.map(lambda x, m: jnp.tensordot(w, (x - m) ** 2, axes=1), particles, mean)
    return mean, jax.tree.map(lambda v: jnp.sqrt(jnp.maximum(v, 0.0)), var)


#: vmap axis name of the batch programs (``run_batch``): see ``batch_axis`` in :func:`_step`.
BATCH_AXIS = "sequences"


def _any(flag, batch_axis: str | None):
    """``flag`` itself, or under ``vmap`` over ``batch_axis`` whether it holds for any sequence
    (an unbatched value, so that a ``lax.cond`` on it stays a branch instead of a select)."""
    if batch_axis is None:
        return flag
    return jax.lax.psum(flag.astype(jnp.int32), batch_axis) > 0


def _frame_keys(key, frame):
    """The step's three keys, ``fold_in(key, 3 frame + i)`` for i = 0, 1, 2, from one threefry
    call: a ``fold_in`` then a ``split`` would be two, and on XLA:CPU each is a loop of small
    kernels."""
    data = 3 * frame.astype(jnp.uint32) + jnp.arange(3, dtype=jnp.uint32)
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, data)
    return keys[0], keys[1], keys[2]


def _step(pf: ParticleFilter, state: FilterState, observation, valid, key,
          batch_axis: str | None = None):
    """One filter step. ``batch_axis``: the ``vmap`` axis name when many sequences run at
    once. Under ``vmap`` a ``lax.cond`` with a batched predicate runs both branches for every
    sequence on every frame, the re-initialisation search included; with the axis named, the
    branch runs only on frames where some sequence needs it (its result is then kept only
    where that sequence does), so the batch costs about what the sequences cost one by one.
    """
    model, cfg, params = pf.model, pf.config, pf.params
    reinit = getattr(model, "reinit", None)
    lw_prior = state.log_weights
    dtype = lw_prior.dtype
    n = lw_prior.shape[0]
    k_prop, k_reinit, k_res = _frame_keys(key, state.frame)

    particles = _cast_like(model.propagate(params, state.particles, k_prop), state.particles,
                           "propagate")

    def weigh(particles, aux):
        out = model.log_likelihood(params, particles, observation, aux)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise ValueError("log_likelihood must return (log_lik (n_particles,), aux)")
        log_lik, new_aux = out
        log_lik = jnp.asarray(log_lik)
        if log_lik.shape != (n,):
            raise ValueError(
                f"log_likelihood returned shape {log_lik.shape}, expected ({n},) (one per particle)"
            )
        log_lik = jnp.where(jnp.isnan(log_lik), -jnp.inf, log_lik.astype(dtype))
        return log_lik, _cast_like(new_aux, aux, "log_likelihood aux")

    def skip(particles, aux):
        return jnp.zeros((n,), dtype), aux

    # lax.cond runs only the taken branch in a live step (an invalid frame costs no likelihood);
    # in a batch the likelihood runs when any sequence has a frame, and counts where valid.
    log_lik, aux = jax.lax.cond(_any(valid, batch_axis), weigh, skip, particles, state.aux)
    if batch_axis is not None:
        log_lik = jnp.where(valid, log_lik, jnp.zeros((n,), dtype))
        aux = jax.tree.map(lambda a, b: jnp.where(valid, a, b), aux, state.aux)
    max_ll = jnp.max(log_lik)

    if reinit is not None:
        lost = valid & (~jnp.isfinite(max_ll) | (max_ll < cfg.reinit_log_likelihood))
        # Back after a gap: fresh particles compete with the propagated ones (the person may
        # have come back where the dynamics expect, or elsewhere, or turned).
        back = valid & (cfg.reinit_after_gap > 0) & (state.missed >= cfg.reinit_after_gap)
        collapse = lost | back

        def restart(_):
            fresh, fresh_aux = reinit(params, observation, state.aux, k_reinit)
            fresh = _cast_like(fresh, particles, "reinit particles")
            fresh_aux = _cast_like(fresh_aux, state.aux, "reinit aux")
            fresh_ll, fresh_aux = weigh(fresh, fresh_aux)
            # A frame that defeats reinit too (no finite likelihood: e.g. a corrupt observation)
            # keeps the old belief rather than adopting particles that may be NaN.
            ok = (collapse & jnp.isfinite(jnp.max(fresh_ll))
                  & (lost | (jnp.max(fresh_ll) > max_ll)))
            pick = lambda a, b: jax.tree.map(lambda u, v: jnp.where(ok, u, v), a, b)  # noqa: E731
            return (pick(fresh, particles), pick(fresh_ll, log_lik), pick(fresh_aux, aux),
                    pick(jnp.full((n,), -math.log(n), dtype), lw_prior), ok)

        def keep(_):
            return particles, log_lik, aux, lw_prior, jnp.zeros((), bool)

        particles, log_lik, aux, lw_prior, reinitialised = jax.lax.cond(
            _any(collapse, batch_axis), restart, keep, None)
        max_ll = jnp.max(log_lik)
    else:
        reinitialised = jnp.zeros((), bool)

    informative = valid & jnp.isfinite(max_ll)
    # lw_prior is normalised, so the log of the total is log p(y_t | y_<t) (bootstrap filter).
    lw_post, log_marginal = _kernels.normalise_log_weights(lw_prior + log_lik)
    lw_post = jnp.where(informative, lw_post, lw_prior)
    aux = jax.tree.map(lambda a, b: jnp.where(informative, a, b), aux, state.aux)
    neg_inf = jnp.asarray(-jnp.inf, dtype)

    w = jnp.exp(lw_post)
    mean, std = _weighted_moments(w, particles)
    ess_post = _kernels.ess(lw_post)

    resampled = ess_post < cfg.resample_threshold * n
    scheme = _kernels.SCHEMES[cfg.scheme]
    idx = jax.lax.cond(resampled, lambda: scheme(k_res, w, n),
                       lambda: jnp.arange(n, dtype=jnp.int32))
    new_state = FilterState(
        particles=jax.tree.map(lambda x: jnp.take(x, idx, axis=0), particles),
        log_weights=jnp.where(resampled, jnp.full((n,), -math.log(n), dtype), lw_post),
        ess=jnp.where(resampled, jnp.asarray(n, dtype), ess_post),
        frame=state.frame + 1,
        missed=jnp.where(informative, 0, state.missed + 1).astype(jnp.int32),
        aux=aux,
    )
    estimate = Estimate(
        mean=mean,
        std=std,
        has_estimate=informative,
        ess=ess_post,
        log_marginal=jnp.where(informative, log_marginal, neg_inf),
        max_log_likelihood=jnp.where(informative, max_ll, neg_inf),
        resampled=resampled,
        reinitialised=reinitialised,
        aux=aux,
    )
    return new_state, estimate


def _run(pf, state, observations, valid, key, batch_axis: str | None = None):
    def body(s, xs):
        obs, v = xs
        return _step(pf, s, obs, v, key, batch_axis)

    return jax.lax.scan(body, state, (observations, valid))


_step_jit = jax.jit(_step)


# The model is static (hashable): one compilation per model and shapes. (``jax.jit`` of the
# bound method would be a new function, and a new compilation, at every call.)
@partial(jax.jit, static_argnums=0)
def _reinit_jit(model, params, observation, aux, key):
    return model.reinit(params, observation, aux, key)
_run_jit = jax.jit(_run)


@jax.jit
def _run_batch_jit(pf, states, observations, valid, keys):
    def run_one(state, obs, v, key):
        return _run(pf, state, obs, v, key, BATCH_AXIS)

    return jax.vmap(run_one, axis_name=BATCH_AXIS)(states, observations, valid, keys)


# --- the public object ------------------------------------------------------------------------


def _n_leading(tree: PyTree, what: str) -> int:
    leaves = jax.tree.leaves(tree)
    if not leaves:
        raise ValueError(f"{what} is empty; pass an array (or pytree of arrays)")
    sizes = {jnp.shape(leaf)[0] if jnp.ndim(leaf) else None for leaf in leaves}
    if None in sizes or len(sizes) != 1:
        shapes = [jnp.shape(leaf) for leaf in leaves]
        raise ValueError(f"{what} leaves must share a leading axis, got shapes {shapes}")
    return sizes.pop()


def _as_key(key) -> jax.Array:
    if not isinstance(key, jax.Array):
        key = jnp.asarray(key)
    if not (jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
            or (key.dtype == jnp.uint32 and key.shape[-1:] == (2,))):
        raise ValueError(
            f"expected a jax.random key (jax.random.key(seed)), got dtype {key.dtype} "
            f"shape {key.shape}"
        )
    return key


@partial(jax.tree_util.register_dataclass, data_fields=["params", "config"],
         meta_fields=["model"])
@dataclass(frozen=True)
class ParticleFilter:
    """A particle filter for one model: ``init``, ``step`` (jitted), ``run`` (scan), ``run_batch``.

    Parameters
    ----------
    model : TrackingModel
        Static, hashable (functions and Python numbers only).
    params : pytree of arrays
        The model's arrays (e.g. a GPDM posterior); traced, so new values of the same shapes do
        not recompile.
    config : FilterParams
        Its thresholds are traced like ``params`` (new values do not recompile).
    """

    model: Any
    params: PyTree
    config: FilterParams = field(default_factory=FilterParams)

    def __post_init__(self) -> None:
        for name in ("propagate", "log_likelihood"):
            if not callable(getattr(self.model, name, None)):
                raise ValueError(
                    f"model has no callable {name!r}; give it the TrackingModel functions "
                    "(see tracker.filter.FunctionModel)"
                )
        reinit = getattr(self.model, "reinit", None)
        if reinit is not None and not callable(reinit):
            raise ValueError("model.reinit must be callable or None")
        if not isinstance(self.config, FilterParams):
            raise ValueError(f"config must be a FilterParams, got {type(self.config).__name__}")
        try:
            hash(self.model)
        except TypeError as exc:
            raise ValueError(
                "the model must be hashable (it is compiled into the step); keep arrays in "
                "params and use a frozen dataclass for the model"
            ) from exc

    def init(self, particles: PyTree, *, aux: PyTree = (), log_weights=None) -> FilterState:
        """The belief before the first frame.

        Parameters
        ----------
        particles : (n_particles, ...) float, or a pytree of such arrays
            Floating leaves are cast to :data:`DTYPE` (float32).
        aux : pytree
            Initial per-frame memory of the model (e.g. the initial heading), ``()`` if none.
        log_weights : (n_particles,) float, optional
            Unnormalised log-weights (default: uniform).

        Returns
        -------
        FilterState
        """
        n = _n_leading(particles, "particles")
        dtype = DTYPE
        particles = jax.tree.map(
            lambda x: jnp.asarray(x, dtype)
            if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else jnp.asarray(x),
            particles,
        )
        if log_weights is None:
            lw = jnp.full((n,), -math.log(n), dtype)
        else:
            lw = jnp.asarray(log_weights, dtype)
            if lw.shape != (n,):
                raise ValueError(f"log_weights must have shape ({n},), got {lw.shape}")
            if not bool(jnp.isfinite(jnp.max(lw))):
                raise ValueError("log_weights must have at least one finite entry")
            lw = _kernels.normalise_log_weights(lw)[0]
        return FilterState(particles=particles, log_weights=lw, ess=_kernels.ess(lw),
                           frame=jnp.zeros((), jnp.int32), missed=jnp.zeros((), jnp.int32),
                           aux=jax.tree.map(jnp.asarray, aux))

    def init_from_observation(self, observation: PyTree, key, *, aux: PyTree = ()) -> FilterState:
        """The belief drawn by the model's ``reinit`` from one observation (e.g. the first frame).

        Parameters
        ----------
        observation : pytree
            One frame's observation.
        key : jax.random key
        aux : pytree
            The model's memory to start from (passed to ``reinit``).
        """
        reinit = getattr(self.model, "reinit", None)
        if reinit is None:
            raise ValueError("the model has no reinit; build the initial particles and call init")
        particles, aux = _reinit_jit(self.model, self.params, observation, aux, _as_key(key))
        return self.init(particles, aux=aux)

    def step(self, state: FilterState, observation: PyTree, valid, key) -> tuple[
            FilterState, Estimate]:
        """One frame, as one jitted call (compiled once per shape).

        Parameters
        ----------
        state : FilterState
        observation : pytree
            This frame's observation (e.g. a descriptor ``(n_features,)``).
        valid : bool
            False for a frame without usable data: propagate only, flag the estimate.
        key : jax.random key
            The same key every frame is fine (and cheapest): the step folds in
            ``state.frame``.

        Returns
        -------
        state : FilterState
        estimate : Estimate
        """
        if not isinstance(state, FilterState):
            raise ValueError(f"state must be a FilterState (from init), got {type(state).__name__}")
        # A NumPy bool is passed to the compiled step at no cost; jnp.asarray would allocate a
        # device array per frame.
        valid = valid if isinstance(valid, jax.Array) else np.asarray(valid)
        if valid.shape != () or valid.dtype != bool:
            raise ValueError(f"valid must be a scalar bool, got dtype {valid.dtype} "
                             f"shape {valid.shape}")
        return _step_jit(self, state, observation, valid, _as_key(key))

    def run(self, state: FilterState, observations: PyTree, valid, key) -> tuple[
            FilterState, Estimate]:
        """A whole sequence through ``lax.scan``: the same as ``step`` frame by frame, same key.

        Parameters
        ----------
        state : FilterState
        observations : pytree with leading axis (n_frames, ...)
        valid : (n_frames,) bool
        key : jax.random key

        Returns
        -------
        state : FilterState
            After the last frame.
        estimates : Estimate
            Every field stacked on a leading ``n_frames`` axis.
        """
        valid = self._check_valid(valid, observations, batch=False)
        return _run_jit(self, state, observations, valid, _as_key(key))

    def run_batch(self, states: FilterState, observations: PyTree, valid, keys
                  ) -> tuple[FilterState, Estimate]:
        """Many sequences in one compiled call: ``vmap`` of :meth:`run`.

        Parameters
        ----------
        states : FilterState
            Stacked on a leading ``n_sequences`` axis (:func:`stack_states`).
        observations : pytree with leading axes (n_sequences, n_frames, ...)
        valid : (n_sequences, n_frames) bool
        keys : (n_sequences,) jax.random keys
            Sequence ``b`` gives the same result as ``run(states[b], ..., keys[b])``.

        Returns
        -------
        states : FilterState, estimates : Estimate
            With leading ``(n_sequences,)`` and ``(n_sequences, n_frames)`` axes.
        """
        valid = self._check_valid(valid, observations, batch=True)
        keys = _as_key(keys)
        n_seq = valid.shape[0]
        typed = jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)
        if keys.shape[0] != n_seq or (typed and keys.ndim != 1):
            raise ValueError(
                f"keys must hold one key per sequence ({n_seq}), got shape {keys.shape}; "
                "use jax.random.split(key, n_sequences)"
            )
        if _n_leading(states.log_weights, "states") != n_seq or states.log_weights.ndim != 2:
            raise ValueError(
                f"states must be stacked over {n_seq} sequences (stack_states), got log_weights "
                f"shape {states.log_weights.shape}"
            )
        return _run_batch_jit(self, states, observations, valid, keys)

    @staticmethod
    def _check_valid(valid, observations, *, batch: bool) -> jax.Array:
        valid = jnp.asarray(valid)
        ndim = 2 if batch else 1
        shape_txt = "(n_sequences, n_frames)" if batch else "(n_frames,)"
        if valid.ndim != ndim or valid.dtype != bool:
            raise ValueError(f"valid must be a bool array {shape_txt}, got dtype {valid.dtype} "
                             f"shape {valid.shape}")
        for leaf in jax.tree.leaves(observations):
            if np.shape(leaf)[:ndim] != valid.shape:
                raise ValueError(
                    f"observations must have leading axes {valid.shape} like valid, got a leaf "
                    f"of shape {np.shape(leaf)}"
                )
        return valid
