"""The tracker: a learned model's particle filter plus pose regression, as jitted programs.

:class:`VolumeTracker` turns a trained :class:`gpdm_jax.model.Model` into a
:class:`tracker.filter.ParticleFilter` over :class:`tracker.volume_model.GPDMVolumeModel` and
adds the pose regression (:mod:`tracker.pose`). Three ways to use it:

- live: ``state = tracker.init(obs0, key)``, then per frame
  ``state, frame = tracker.step(state, obs, valid, key)``: one jitted call (propagate,
  weight, resample, regress the pose), no look-ahead;
- a sequence: ``tracker.run(observations, valid, key)`` through ``lax.scan``;
- many sequences at once: ``tracker.run_batch(...)`` through ``vmap`` (batch evaluation).

With :attr:`TrackingParams.settle_sides` a whole sequence (``run`` from its start,
``run_batch``) is tracked twice: the first pass's headings have their front and back settled
over the take (:mod:`tracker.sides`) and :meth:`VolumeTracker.settle` tracks it again around
them. A whole sequence's joint angles and headings are then smoothed over
:attr:`TrackingParams.smooth_window` frames (:meth:`VolumeTracker.smoothed`). The live step has
no look-ahead and is the first pass alone, unsmoothed.

Stepping frame by frame with one key gives the same numbers as ``run``'s first pass with it,
before smoothing: the filter folds its frame counter into the key.
:func:`tracker.live.track_capture` feeds a capture folder through the live step (read, carve,
describe, step).

Example
-------
>>> tracker = VolumeTracker(model, TrackingParams(n_particles=200))     # doctest: +SKIP
>>> state, frames = tracker.run(observations, valid, jax.random.key(0))  # doctest: +SKIP
>>> frames.angles.shape                                                 # doctest: +SKIP
(300, 40)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from gpdm_jax.model import Model
from tracker import filter as pf_mod
from tracker import pose as pose_mod
from tracker.filter import FilterParams, FilterState, ParticleFilter
from tracker.model_arrays import gp_probes
from tracker.params import TrackingParams
from tracker.volume_model import GPDMVolumeModel, GuidedObservation, VolumeObservation

__all__ = ["TrackingParams", "FrameEstimate", "VolumeTracker"]


@partial(jax.tree_util.register_dataclass,
         data_fields=["angles", "latent", "heading", "has_estimate", "confidence", "ess",
                      "reinitialised"],
         meta_fields=[])
@dataclass(frozen=True)
class FrameEstimate:
    """The tracker's output for one frame (from ``run``: stacked over frames).

    Attributes
    ----------
    angles : (40,) float32
        Joint angles (radians) of the evaluated channels (``mocap.POSE_CHANNELS``).
    latent : (q,) float32
        Weighted mean of the particles.
    heading : () float32
        Body heading (radians about +z), the best azimuth candidate.
    has_estimate : () bool
    confidence : () float32
        ``exp`` of the best particle's log-weight, in [0, 1] (1: a particle sits exactly on the
        back-mapped point of a training-like volume).
    ess : () float32
        Effective sample size before resampling.
    reinitialised : () bool
    """

    angles: jax.Array
    latent: jax.Array
    heading: jax.Array
    has_estimate: jax.Array
    confidence: jax.Array
    ess: jax.Array
    reinitialised: jax.Array



def _frame(pose, q: int, est: pf_mod.Estimate) -> FrameEstimate:
    f32 = jnp.float32
    latent = est.mean[:q]
    return FrameEstimate(
        angles=pose(latent).astype(f32),
        latent=latent.astype(f32),
        heading=est.aux["heading"].astype(f32),
        has_estimate=est.has_estimate,
        confidence=jnp.where(est.has_estimate, jnp.exp(est.max_log_likelihood), 0.0).astype(f32),
        ess=est.ess.astype(f32),
        reinitialised=est.reinitialised,
    )


@dataclass(frozen=True)
class VolumeTracker:
    """A learned model ready to track (see the module docstring).

    Parameters
    ----------
    model : gpdm_jax.model.Model
    params : TrackingParams
    """

    model: Model
    params: TrackingParams = field(default_factory=TrackingParams)
    filter: ParticleFilter = field(init=False, repr=False)
    _pose_args: pose_mod.PoseRegression = field(init=False, repr=False)
    _live_step: Callable = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        probes = gp_probes(self.model, self.params)  # where both GP means are fitted
        vm, arrays = GPDMVolumeModel.from_model(self.model, self.params, probes=probes)
        config = FilterParams(resample_threshold=self.params.resample_threshold,
                              reinit_log_likelihood=self.params.reinit_log_likelihood,
                              reinit_after_gap=self.params.reinit_after_gap)
        object.__setattr__(self, "filter", ParticleFilter(vm, arrays, config))
        object.__setattr__(self, "_pose_args",
                           pose_mod.pose_regression(self.model, self.params, probes=probes))
        # The live step closes over this tracker's arrays: XLA compiles them in as constants
        # (one program per tracker; run and run_batch pass them as arguments instead, so one
        # program serves every tracker of the same shapes).
        object.__setattr__(self, "_live_step",
                           jax.jit(partial(_step_body, self.filter, self._pose_args)))

    @property
    def latent_dim(self) -> int:
        return self.model.latent_dim

    def initial_aux(self) -> dict:
        """The filter's per-frame side information before the first frame."""
        q = self.latent_dim
        aux = {"heading": jnp.float32(0.0), "backmap": jnp.zeros((q,), jnp.float32),
               "variance": jnp.float32(0.0), "side": jnp.float32(0.0)}
        if self.params.neighbour_pose:
            k = int(np.asarray(self.model.pose_pca.components).shape[0])
            aux["pose_z"] = jnp.zeros((k,), jnp.float32)
        if self.filter.model.by_body:  # each training body's nearest distance, summed
            aux["bodies"] = jnp.zeros((self.filter.model.n_bodies,), jnp.float32)
        return aux

    def init(self, observation: VolumeObservation, key) -> FilterState:
        """The belief before the first frame, drawn around the back-mapping of ``observation``
        (searching the whole circle for the heading)."""
        return self.filter.init_from_observation(observation, key, aux=self.initial_aux())

    def init_blank(self) -> FilterState:
        """A belief to start from when the first frame has nobody in it: particles at the mean
        training latent point; the first valid frame re-initialises (its best particle is far
        from everything)."""
        X = np.asarray(self.model.gpdm.latent)
        particles = np.repeat(X.mean(axis=0, keepdims=True), self.params.n_particles, axis=0)
        return self.filter.init(particles, aux=self.initial_aux())

    def step(self, state: FilterState, observation: VolumeObservation, valid, key
             ) -> tuple[FilterState, FrameEstimate]:
        """One frame, one jitted call: filter step and pose regression.

        The program is this tracker's own, with the model's arrays compiled in as constants,
        so XLA may fold what depends on them alone and a call passes only the state, frame,
        flag and key.
        """
        valid = valid if isinstance(valid, jax.Array) else np.asarray(bool(valid))
        return self._live_step(state, observation, valid, key)

    def run(self, observations: VolumeObservation, valid, key, state: FilterState | None = None
            ) -> tuple[FilterState, FrameEstimate]:
        """A sequence ``(n_frames, ...)`` through ``lax.scan`` (twice with
        :attr:`TrackingParams.settle_sides`: :meth:`settle`), then :meth:`smoothed`; continued
        from a given ``state`` (a sequence's later part), one pass and no smoothing."""
        valid_j = jnp.asarray(valid, bool)
        # A sequence continued from a given belief is not settled (its start is elsewhere).
        whole = state is None and not isinstance(observations, GuidedObservation)
        if state is None:
            state = self.initial_state(observations, valid_j, key)
        out = _tracker_run(self.filter, self._pose_args, state, observations, valid_j, key)
        if not whole:
            return out
        if self.settles:
            out = self.settle(observations, valid, out[1].heading, key)
        return out[0], self.smoothed(out[1])

    def smoothed(self, frames: FrameEstimate) -> FrameEstimate:
        """Whole sequences' estimates ``(..., n_frames, ...)`` with their joint angles and
        headings smoothed over :attr:`TrackingParams.smooth_window` frames
        (:mod:`tracker.smoothing`; the same estimates when it is 0 or 1)."""
        from tracker.smoothing import smooth_angles, smooth_headings

        w = self.params.smooth_window
        if w <= 1:
            return frames
        a = np.asarray(frames.angles)
        h = np.asarray(frames.heading)
        a2 = a.reshape((-1,) + a.shape[-2:])
        h2 = h.reshape(a2.shape[:2])
        has = np.asarray(frames.has_estimate, bool).reshape(a2.shape[:2])
        re = np.asarray(frames.reinitialised, bool).reshape(a2.shape[:2])
        angles = np.stack([smooth_angles(a2[b], has[b], re[b], w) for b in range(len(a2))])
        heading = np.stack([smooth_headings(h2[b], has[b], re[b], w) for b in range(len(a2))])
        return replace(frames, angles=jnp.asarray(angles.reshape(a.shape), a.dtype),
                       heading=jnp.asarray(heading.reshape(h.shape), h.dtype))

    @property
    def settles(self) -> bool:
        """Whether whole sequences get the second pass of :attr:`TrackingParams.settle_sides`."""
        return self.params.settle_sides and self.params.front_back

    def guided(self, observations: VolumeObservation, valid, heading) -> GuidedObservation:
        """A sequence's observations ``(n_frames, ...)`` with the headings a first pass
        tracked, ``heading (n_frames,)`` radians, settled front to back as their guides
        (:mod:`tracker.sides`), by :attr:`TrackingParams.settle_by`: ``"evidence"``, each side's
        heading term against the nearest body, weighed over the whole take
        (:func:`tracker.sides.settle_by_evidence` on the first pass's headings with its turns
        round taken out); ``"odd_part"``, the performer's own odd part
        (:func:`tracker.sides.settle_sides`)."""
        from tracker.sides import (
            odd_part,
            settle_by_evidence,
            settle_sides,
            settled_headings,
            unturned,
        )

        vm = self.filter.model
        valid = np.asarray(valid, bool)
        if self.params.settle_by == "evidence":
            base = unturned(heading)
            d = _side_distances_chunked(vm, self.filter.params, observations,
                                        np.asarray(base, np.float32))
            width = float(self.filter.params["w"]) * self.params.settle_temperature
            flip = settle_by_evidence(d, valid, width, self.params.settle_switch_prob)
        else:
            base = np.asarray(heading, np.float64)
            V = np.asarray(_turned(vm, observations.keys, observations.n,
                                   jnp.asarray(heading, jnp.float32)))
            flip = settle_sides(odd_part(V, vm.bins), valid)
        guide = settled_headings(base, flip)
        return GuidedObservation(observations.keys, observations.n,
                                 jnp.asarray(guide, jnp.float32))

    def settle(self, observations: VolumeObservation, valid, heading, key
               ) -> tuple[FilterState, FrameEstimate]:
        """The second pass of :attr:`TrackingParams.settle_sides`: the sequence tracked again
        with each frame's heading candidates around its settled heading (:meth:`guided`)."""
        guided = self.guided(observations, valid, heading)
        valid_j = jnp.asarray(valid, bool)
        state = self.initial_state(guided, valid_j, key)
        return _tracker_run(self.filter, self._pose_args, state, guided, valid_j, key)

    def initial_state(self, observations: VolumeObservation, valid, key) -> FilterState:
        """``init`` on the first valid frame of a sequence (``init_blank`` if it has none)."""
        valid = np.asarray(valid)
        if not valid.any():
            return self.init_blank()
        first = int(np.argmax(valid))
        obs = jax.tree.map(lambda a: a[first], observations)
        return self.init(obs, jax.random.fold_in(key, 2**31 - 1))

    def run_batch(self, observations: VolumeObservation, valid, keys
                  ) -> tuple[FilterState, FrameEstimate]:
        """Many sequences ``(n_seq, n_frames, ...)`` in one compiled call (``vmap`` of run),
        each whole: settled with :attr:`TrackingParams.settle_sides`, then :meth:`smoothed`."""
        valid = np.asarray(valid, bool)
        out = self._run_batch(observations, valid, keys)
        if isinstance(observations, GuidedObservation):
            return out
        if self.settles:
            heading = np.asarray(out[1].heading)
            guided = [self.guided(jax.tree.map(lambda a, b=b: a[b], observations), valid[b],
                                  heading[b]) for b in range(valid.shape[0])]
            out = self._run_batch(jax.tree.map(lambda *a: jnp.stack(a), *guided), valid, keys)
        return out[0], self.smoothed(out[1])

    def _run_batch(self, observations, valid: np.ndarray, keys):
        states = pf_mod.stack_states([
            self.initial_state(jax.tree.map(lambda a, b=b: a[b], observations), valid[b], keys[b])
            for b in range(valid.shape[0])
        ])
        return _tracker_run_batch(self.filter, self._pose_args, states, observations,
                                  jnp.asarray(valid), keys)

    def pose(self, latent) -> jax.Array:
        """Latent ``(q,)`` -> joint angles ``(40,)`` (jitted)."""
        return _pose_jit(self._pose_args, jnp.asarray(latent))


# -- the jitted programs ----------------------------------------------------------------------
# The filter and the pose arguments are pytrees (arrays traced, the model static), so one
# compiled scan serves every tracker whose arrays have the same shapes.

@partial(jax.jit, static_argnums=0)
def _side_distances(vm, params, keys, n, heading):
    """Each frame's :meth:`GPDMVolumeModel.side_distances` around its heading, ``(n_frames, 2,
    G)``."""
    return jax.vmap(lambda k, c, h: vm.side_distances(params, VolumeObservation(k, c), h))(
        keys, n, heading)


#: Frames per call of :func:`_side_distances`: its ``(frames, candidates, rows)`` distances
#: stay a few tens of MB, whatever the take's length.
SIDE_CHUNK = 256


def _side_distances_chunked(vm, params, observations, heading: np.ndarray) -> np.ndarray:
    """:func:`_side_distances` over a whole take ``(n_frames, 2, G)``, :data:`SIDE_CHUNK`
    frames at a time (the last chunk padded with its last frame, so one program serves all)."""
    n = len(heading)
    keys, counts = jnp.asarray(observations.keys), jnp.asarray(observations.n)
    out = []
    for a in range(0, n, SIDE_CHUNK):
        idx = np.minimum(np.arange(a, a + SIDE_CHUNK), n - 1)
        d = _side_distances(vm, params, keys[idx], counts[idx], jnp.asarray(heading[idx]))
        out.append(np.asarray(d)[: min(SIDE_CHUNK, n - a)])
    return np.concatenate(out) if out else np.zeros((0, 2, vm.n_bodies if vm.by_body else 1))


@partial(jax.jit, static_argnums=0)
def _turned(vm, keys, n, heading):
    """Each frame's descriptor turned to its heading, ``(n_frames, D)``."""
    return jax.vmap(lambda k, c, h: vm.rotated(VolumeObservation(k, c), h[None])[0])(
        keys, n, heading)


@jax.jit
def _pose_jit(args, x):
    return pose_mod.pose_from_latent(args, x)


def _step_body(pf, pose_args, state, observation, valid, key, batch_axis=None):
    state, est = pf_mod._step(pf, state, observation, valid, key, batch_axis)
    q = pose_args.gp.X.shape[1]  # static: the pose GP's input dimension
    if pose_args.average:
        # E[pose] over the particles (over pose_samples of them drawn from the weights).
        z = pose_mod.pose_from_particles(pose_args, state.particles[:, :q], state.log_weights)
        angles = pose_mod.angles(pose_args, pose_mod.blend(pose_args, z, est))
        return state, _frame(lambda x: angles, q, est)
    return state, _frame(
        lambda x: pose_mod.angles(
            pose_args, pose_mod.blend(pose_args, pose_mod.latent_pose(pose_args, x), est)),
        q, est)


def _scan(pf, pose_args, state, observations, valid, key, batch_axis=None):
    # The filter folds its frame counter into the key, so every frame gets the same key.
    def body(s, xs):
        obs, v = xs
        return _step_body(pf, pose_args, s, obs, v, key, batch_axis)

    return jax.lax.scan(body, state, (observations, valid))


_tracker_run = jax.jit(_scan)


@jax.jit
def _tracker_run_batch(pf, pose_args, states, observations, valid, keys):
    def one(s, o, v, k):
        return _scan(pf, pose_args, s, o, v, k, pf_mod.BATCH_AXIS)

    return jax.vmap(one, axis_name=pf_mod.BATCH_AXIS)(states, observations, valid, keys)
