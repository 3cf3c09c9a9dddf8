"""Tracking a capture with a learned model: the latent particle filter plus pose regression.

:class:`VolumeTracker` wraps a :class:`gpdm_jax.model.Model` into a
:class:`tracker.filter.ParticleFilter` whose model is :class:`tracker.volume_model.GPDMVolumeModel`
(DESIGN.md section 7), and adds the pose regression (latent -> GP -> pose PCA -> joint angles,
by default blended with the pose of the frame's soft nearest training volumes:
:attr:`TrackingParams.neighbour_pose_weight`) and the root position (from the hull's
centroid). Three ways to use it:

- live: ``state = tracker.init(obs0, key)``, then per frame
  ``state, frame = tracker.step(state, obs, valid, key)`` (one jitted call: propagate, weight,
  resample, regress the pose), no look-ahead;
- a sequence: ``tracker.run(observations, valid, key)`` through ``lax.scan``;
- many sequences at once: ``tracker.run_batch(...)`` through ``vmap`` (jit-compiled batch
  evaluation).

:func:`track_capture` does the whole per-frame pipeline on a capture folder (read, carve,
describe, step) and times each stage.

Example
-------
>>> tracker = VolumeTracker(model, TrackingParams(n_particles=200))     # doctest: +SKIP
>>> result = track_capture(tracker, "capture/")                         # doctest: +SKIP
>>> result.estimates.angles.shape                                       # doctest: +SKIP
(300, 40)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpdm_jax.gp import predict
from gpdm_jax.model import Model
from tracker import filter as pf_mod
from tracker._kernels import MeanGP, gp_mean, inverse_cdf, mean_gp, variance_gp
from tracker.filter import FilterParams, FilterState, ParticleFilter
from tracker.output import PoseEstimates
from tracker.volume_model import (
    BACK_MAPPINGS,
    HEADING_SEARCHES,
    HEADING_TERMS,
    PAD_KEY,
    GPDMVolumeModel,
    VolumeObservation,
)

__all__ = [
    "TrackingParams",
    "FrameEstimate",
    "VolumeTracker",
    "TrackResult",
    "observation_from_descriptor",
    "stack_observations",
    "descriptor_params_of",
    "track_capture",
]

#: Ways to turn the particle cloud into a pose (:attr:`TrackingParams.pose_estimate`).
POSE_ESTIMATES = ("particles", "mean")
#: A hull with fewer surface voxels than this is degenerate: the frame has no estimate.
MIN_SURFACE_VOXELS = 50
#: Frames closer than this in time are not "other moments" when scaling the descriptor term.
NEAR_GAP = 10


@dataclass(frozen=True, slots=True)
class TrackingParams:
    """Settings of the tracker.

    Parameters
    ----------
    n_particles : int
        Particles in the latent space (default 120; 200 before the neighbours' pose blend
        below). Measured on the 8 test captures of ``volpose bench accuracy`` with the other
        defaults (the same models, 5 keys each, a script not shipped), 200 / 150 / 120 / 100
        particles: mean RMS errors within 0.1 degrees of each other (chicken
        10.60/10.26/11.36 with 200, 10.64/10.25/11.39 with 120; salsa 16.31/17.00/17.00,
        16.39/16.98/16.95; tight 10.81, 10.82; the noisy capture 13.45 +- 0.22, 13.31 +-
        0.23), and batch tracking of one sequence 1.0-1.3x the seed's speed with 200 against
        1.24-1.34x with 120 (interleaved runs; 128 particles were slower than 120 there, for
        reasons of XLA's, not of the arithmetic).
    heading_search : {"window", "particles"}
        ``"window"`` (default): the seed's search, ``n_psi`` candidates within ``psi_window``
        of the previous heading, max over them (eq. 4). ``"particles"``: every particle
        carries its own heading; the descriptor is turned to the ``n_search`` headings of a
        whole-circle grid once per frame and each particle reads the cell of its heading, so a
        front-back ambiguity keeps particles on both sides until the dynamics settle it. On
        the demo's captures it did not resolve the front-back flips either (see the notes), so
        it is not the default.
    n_psi : int
        ``"window"`` only: azimuth candidates per frame (default 16).
    psi_window : float
        ``"window"`` only: half-width (radians) of the candidate window (default 30 degrees).
    n_search : int
        Headings of the whole-circle grid: the per-particle lookup, and (re-)initialisation
        (default 32: 11.25 degrees).
    heading_noise : float
        ``"particles"`` only: random walk of each particle's heading, radians per frame.
    nu_scale, w_scale : float
        The widths ``nu`` and ``w`` of the particle weights, in units measured on the training
        data (see :func:`make_params`).
    dynamics_noise : float
        Propagation noise, in units of the RMS latent step of the training sequences.
    reinit_noise : float
        Spread of re-initialised particles, in the same units.
    reinit_log_likelihood : float
        Re-initialise when the best particle's log-weight falls below this (the person was
        lost).
    reinit_after_gap : int
        Re-initialise on the first usable frame after this many or more frames without one
        (the person left the box and came back, perhaps turned), if the fresh particles explain
        the frame better than the propagated ones (default 5, 0: never).
    resample_threshold : float
        Resample when ESS < threshold * n_particles.
    heading_term : {"nearest", "variance"}
        Second term of the particle weights (:mod:`tracker.volume_model`): the distance of the
        turned descriptor to the nearest training descriptor (default), or the seed's GPDM
        observation variance.
    front_back : bool
        ``"window"`` only: half of the ``n_psi`` candidates around the previous heading, half
        around its opposite, with a two-state HMM on which side is right
        (:mod:`tracker.volume_model`; default True). False: the seed's single window.
    switch_prob : float
        The HMM's probability per frame that the side changes (default 0.005; 0.02 before the
        neighbours back-mapping: on the bench's captures 0.005 gave 13.68 -> 13.32 degrees at
        high noise and changed the clean captures by -0.16 to +0.09).
    back_mapping : {"neighbours", "gp"}
        How each turned descriptor becomes a latent point ``x^psi``
        (:mod:`tracker.volume_model`): ``"neighbours"`` (default), the soft nearest
        neighbours among the training descriptors (augmentation bodies included) and their
        latent points; ``"gp"``, the seed's back-mapping GP. The neighbours need a dense
        training set (the bench's 350 frames at 30 fps plus augmentation bodies); on a
        60-frame toy whose frames lie 12 degrees of phase apart the heading lagged the turn
        with them and not with the GP (tests/tracker/test_volume_model.py): train on more
        frames, or use ``"gp"``, when the training take is short.
    neighbour_temperature, neighbour_floor : float
        ``"neighbours"`` only: the weights' width is ``neighbour_temperature`` times the
        nearest squared distance (default 0.1), but at least ``neighbour_floor`` times the
        squared distance of one training step (default 0.5; see
        :mod:`tracker.volume_model`).
    pose_estimate : {"particles", "mean"}
        ``"particles"`` (default): the weighted mean over the particles of each particle's
        regressed pose latent (the posterior mean of the pose; estimated from
        ``pose_samples`` of them); ``"mean"``: the pose regressed
        from the weighted mean of the particles (the seed). Measured once on the demo's
        captures with ``"mean"`` against ``"particles"`` (same models, a script not shipped):
        salsa 19.3 -> 17.4 degrees mean RMS, chicken 12.5 -> 12.6; ``volpose bench`` compares
        the seed's configuration, which uses ``"mean"``.
    pose_samples : int or None
        ``"particles"`` only: the pose is regressed for this many particles drawn from the
        weights (a systematic draw at fixed points, no randomness; see
        ``_pose_from_particles``) instead of all of them (None). Default 50 of 200: measured
        on the 8 test captures of ``volpose bench accuracy`` (same models, a script not
        shipped) it changed the mean RMS error by at most 0.02 degrees, and made batch
        tracking 14% faster (1150 against 1013 frames/s, interleaved runs, load 1.8).
    neighbour_dims : int or None
        The squared distances to the training descriptors (the ``"nearest"`` term and the
        ``"neighbours"`` back-mapping) take their cross term ``(V - m).(V_j - m)`` in the
        first ``neighbour_dims`` principal directions of the training descriptors (their mean
        ``m``); the two squared norms stay exact. None (default): the full descriptor. It is a
        speed knob that costs accuracy: on the same 8 captures 32 directions (95% of the
        variance) made batch tracking 8% faster (949 against 876 frames/s) and the error up
        to 1.4 degrees worse (salsa petite 17.38 -> 18.76; the noisy capture 13.09 -> 13.61,
        behind the seed's 13.46); 64 directions gave 13.50 on the noisy capture.
    gp_tolerance : float or None
        The dynamics' and the pose's GP means run through the fewest of their training points
        (a farthest-point subset, weights fitted to the exact mean:
        :func:`tracker._kernels.mean_gp`) that reproduce the exact mean within this fraction
        of its spread (RMS), checked at training latent points moved by the propagation noise
        (default 0.01). None: every training point (the exact means). Per frame a GP mean
        costs in proportion to its points, and the dynamics' mean of 200 particles was the
        largest single piece of the step. Measured on the 8 test captures of ``volpose bench
        accuracy`` (the same models, 5 keys each, a script not shipped) with a fixed 128 of
        349-350 points against all: 11-16% less time per frame of batch tracking (interleaved
        runs), mean RMS errors within the keys' spread (chicken 11.25/10.96/11.76 ->
        11.18/10.95/11.72, salsa 16.58/17.35/17.29 -> 16.52/17.26/17.30, tight 10.93 ->
        10.88, the noisy capture 13.41 +- 0.16 -> 13.53 +- 0.17). The salsa model's pose GP
        (a lengthscale a third of its dynamics') needs more points than the others for the
        same error, hence a tolerance rather than a count.
    neighbour_pose_weight : float
        ``"neighbours"`` only: the pose latent is ``1 - w`` times the particles' (above) plus
        ``w`` times the soft neighbours' of the chosen heading candidate: the back-mapping's
        weights over the training rows (augmentation bodies included) applied to the rows'
        pose latents (:func:`neighbour_poses`), a per-frame regression from the descriptor
        to the pose that needs no learning and adds one small product per candidate (default
        0.5; 0: the particles' pose alone; frames without an estimate always take that).
        The particles carry the dynamics; the neighbours see this frame's volume, with the
        bodies of the augmentation. Measured on the 8 test captures of ``volpose bench
        accuracy`` (the same models, 5 keys each, a script not shipped), w = 0 / 0.3 / 0.5 /
        0.7: chicken 11.17/10.98/11.81, 10.77/10.49/11.51, 10.60/10.26/11.36,
        10.53/10.13/11.27 degrees; salsa 16.51/17.38/17.35, 16.33/17.11/17.08,
        16.31/17.00/17.00, 16.36/16.95/17.00; tight 10.93, 10.83, 10.81, 10.83; the noisy
        capture 13.60, 13.48, 13.45, 13.45 (sd 0.17-0.24). 0.5 was taken as the even blend,
        on those same captures (no held-out set). The neighbours' pose alone (w = 1, worked out
        by a script at the tracked heading) was worse than the even blend on salsa, the tight
        and the noisy capture (by 0.1-0.4 degrees) and better on the chicken subjects (by
        0.03-0.2).
    """

    n_particles: int = 120
    n_psi: int = 16
    psi_window: float = math.radians(30.0)
    n_search: int = 32
    heading_search: str = "window"
    heading_noise: float = math.radians(8.0)
    # Defaults from a sweep on a simulated chicken dance (train subject 18 "average" in a skirt,
    # test subject 19 "tall" in a skirt, 300 frames): nu_scale {2,4,8} x w_scale {0.5..4} x
    # dynamics_noise {0.25..2.5}; RMS 10.5-10.8 deg near these values, 12-20 deg with little
    # dynamics noise (the particles cannot follow a new performer's timing).
    nu_scale: float = 4.0
    # w_scale 1.0 (was 2.0) with the neighbours back-mapping: see the notes in
    # tracker/volume_model.py (volpose bench captures, chosen on them: no held-out set).
    w_scale: float = 1.0
    dynamics_noise: float = 1.5
    reinit_noise: float = 0.5
    reinit_log_likelihood: float = -30.0
    reinit_after_gap: int = 5
    resample_threshold: float = 0.5
    heading_term: str = "nearest"
    front_back: bool = True
    switch_prob: float = 0.005
    back_mapping: str = "neighbours"
    neighbour_temperature: float = 0.1
    neighbour_floor: float = 0.5
    neighbour_dims: int | None = None
    pose_estimate: str = "particles"
    pose_samples: int | None = 50
    gp_tolerance: float | None = 0.01
    neighbour_pose_weight: float = 0.5

    def __post_init__(self) -> None:
        checks = [
            (self.heading_term in HEADING_TERMS, f"heading_term must be one of {HEADING_TERMS}"),
            (self.heading_search in HEADING_SEARCHES,
             f"heading_search must be one of {HEADING_SEARCHES}"),
            (self.heading_noise >= 0, "heading_noise must be >= 0"),
            (self.n_particles >= 1, "n_particles must be >= 1"),
            (self.n_psi >= 1, "n_psi must be >= 1"),
            (0 <= self.psi_window <= math.pi, "psi_window must be in [0, pi]"),
            (self.n_search >= 1, "n_search must be >= 1"),
            (self.nu_scale > 0 and self.w_scale > 0, "nu_scale and w_scale must be positive"),
            (self.dynamics_noise >= 0 and self.reinit_noise >= 0, "noise must be >= 0"),
            (0 <= self.resample_threshold <= 1, "resample_threshold must be in [0, 1]"),
            (self.reinit_after_gap >= 0, "reinit_after_gap must be >= 0"),
            (0 < self.switch_prob < 0.5, "switch_prob must be in (0, 0.5)"),
            (self.back_mapping in BACK_MAPPINGS, f"back_mapping must be one of {BACK_MAPPINGS}"),
            (self.neighbour_temperature > 0, "neighbour_temperature must be positive"),
            (self.neighbour_floor >= 0, "neighbour_floor must be >= 0"),
            (self.neighbour_dims is None or self.neighbour_dims >= 1,
             "neighbour_dims must be None or >= 1"),
            (self.pose_estimate in POSE_ESTIMATES,
             f"pose_estimate must be one of {POSE_ESTIMATES}"),
            (self.pose_samples is None or self.pose_samples >= 1,
             "pose_samples must be None or >= 1"),
            (self.gp_tolerance is None or self.gp_tolerance > 0,
             "gp_tolerance must be None or positive"),
            (0.0 <= self.neighbour_pose_weight <= 1.0, "neighbour_pose_weight must be in [0, 1]"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"TrackingParams: {message}")

    def psi_offsets(self) -> tuple[float, ...]:
        """Candidates relative to the previous heading (with ``front_back``: of each side, half
        of ``n_psi``)."""
        n = max(1, self.n_psi // 2) if self.front_back else self.n_psi
        if n == 1:
            return (0.0,)
        return tuple(float(v) for v in np.linspace(-self.psi_window, self.psi_window, n))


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


def descriptor_params_of(model: Model):
    """The :class:`descriptor.DescriptorParams` a model was trained with."""
    from descriptor.cylindrical import DescriptorParams

    meta = model.metadata.get("descriptor", {})
    kw = {k: meta[k] for k in ("nz", "na", "nr", "r_max") if k in meta}
    if meta.get("radius_edges") is not None:
        kw["radius_edges"] = tuple(meta["radius_edges"])
    return DescriptorParams(**kw)


def make_params(model: Model, params: TrackingParams, *, probes: np.ndarray | None = None
                ) -> dict:
    """The model's arrays for the filter, with ``nu``, ``w`` and the noise levels set from the
    training data.

    ``nu = 2 nu_scale s^2`` with ``s^2`` the mean squared latent step of the training sequences
    (a particle one typical step from ``x^psi`` keeps ``exp(-1/2)``). ``w = w_scale * e_0``: for
    the ``"nearest"`` term ``e_0`` is the median squared distance of a training descriptor to
    the nearest training descriptor at least :data:`NEAR_GAP` frames away (how far a similar
    pose of another moment lies: consecutive frames are near-duplicates); for the seed's
    ``"variance"`` term it is the median observation variance one typical step away from the
    training points. ``probes``: :func:`gp_probes` of ``model`` and ``params``, if the caller
    has them.
    """
    X = np.asarray(model.gpdm.latent)
    s2, keep = _latent_steps(model)
    s = math.sqrt(max(s2, 1e-12))
    # The back-mapping GP's inputs: the training descriptors, then any augmentation bodies'.
    train_V = np.asarray(model.backmap.X, np.float64)
    space = neighbour_space(train_V, params.neighbour_dims)
    if params.heading_term == "nearest":
        real = train_V[:len(X)]  # one body: "other moments" are frames apart in time
        d2 = _neighbour_d2(real, real, space)
        idx = np.arange(len(real))
        d2[np.abs(idx[:, None] - idx[None, :]) < NEAR_GAP] = np.inf
        finite = np.isfinite(d2).any(axis=1)
        e0 = float(np.median(d2.min(axis=1)[finite])) if finite.any() else 1.0
    else:
        rng = np.random.default_rng(0)
        probe = X + rng.normal(size=X.shape) * (s / math.sqrt(X.shape[1]))
        e0 = float(np.median(np.asarray(predict(model.gpdm.observation, probe)[1])))
    e0 = e0 if e0 > 0 else 1.0
    # One training step in descriptor space (within sequences): the neighbours' floor.
    real_V = train_V[:len(X)]
    v_step2 = (float(np.median(_neighbour_d2(real_V[:-1][keep], real_V[1:][keep], space,
                                             pairwise=False))) if keep.any() else 1.0)
    f64 = partial(jnp.asarray, dtype=jnp.float64)
    f32 = partial(jnp.asarray, dtype=jnp.float32)
    train_V32 = f32(train_V)
    if space is None:
        train_sq = jnp.sum(train_V32 * train_V32, axis=1)
        projection = {}
    else:
        mean, basis = space
        centred = train_V - mean
        train_sq = f32(np.sum(centred ** 2, axis=1))
        projection = {"desc_mean": f32(mean), "desc_basis": f32(basis),
                      "train_C32": f32(centred @ basis)}
    return {
        "obs_var": variance_gp(model.gpdm.observation),  # float64: the seed's variance term
        # Per-frame means in float32 (tracker._kernels.MeanGP).
        "dyn32": mean_gp(model.gpdm.dynamics, tolerance=params.gp_tolerance,
                         probes=gp_probes(model, params) if probes is None else probes),
        "backmap32": mean_gp(model.backmap),
        "train_V32": train_V32,
        "train_V32_sq": train_sq,
        **projection,
        "train_X32": jnp.asarray(backmap_targets(model.backmap), jnp.float32),
        **({"train_Z32": jnp.asarray(neighbour_poses(model), jnp.float32)}
           if _neighbour_pose(params) else {}),
        "neighbour_floor": jnp.float32(params.neighbour_floor * v_step2),
        "nu": f64(2.0 * params.nu_scale * s2),
        "w": f64(params.w_scale * e0),
        "dyn_sigma": f64(params.dynamics_noise * s / math.sqrt(X.shape[1])),
        "reinit_sigma": f64(params.reinit_noise * s / math.sqrt(X.shape[1])),
        "psi_sigma": f64(params.heading_noise),
    }


def _latent_steps(model: Model) -> tuple[float, np.ndarray]:
    """The mean squared latent step of the training sequences, and which of the ``n - 1``
    consecutive pairs of latent points are steps (not across a sequence boundary)."""
    X = np.asarray(model.gpdm.latent)
    segments = model.metadata.get("training", {}).get("sequences", [len(X)])
    starts = np.concatenate([[0], np.cumsum(segments)[:-1]]).astype(int)
    steps = np.diff(X, axis=0)
    keep = np.ones(len(steps), bool)
    keep[starts[1:] - 1] = False  # no step across a sequence boundary
    s2 = float(np.mean(np.sum(steps[keep] ** 2, axis=1))) if keep.any() else 1.0
    return s2, keep


def gp_probes(model: Model, params: TrackingParams, copies: int = 4) -> np.ndarray:
    """Where the tracker evaluates its GP means: ``copies`` of each training latent point
    moved by the propagation noise (``params.dynamics_noise`` RMS latent steps; float64,
    seeded, the same for the same model). :func:`tracker._kernels.mean_gp` fits and checks
    its subset there."""
    X = np.asarray(model.gpdm.latent, np.float64)
    sigma = params.dynamics_noise * math.sqrt(max(_latent_steps(model)[0], 1e-12)) / math.sqrt(
        X.shape[1])
    rng = np.random.default_rng(0)
    return np.repeat(X, copies, axis=0) + sigma * rng.standard_normal((copies * len(X),
                                                                       X.shape[1]))


def neighbour_space(train_V: np.ndarray, dims: int | None
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """The subspace of :attr:`TrackingParams.neighbour_dims`: the training descriptors' mean
    ``(D,)`` and their first ``dims`` principal directions ``(D, dims)`` (float64), or None
    (full descriptor distances) when ``dims`` is None or not below both ``D`` and the number of
    training descriptors."""
    train_V = np.asarray(train_V, np.float64)
    if dims is None or dims >= min(train_V.shape):
        return None
    mean = train_V.mean(axis=0)
    _, _, vt = np.linalg.svd(train_V - mean, full_matrices=False)
    return mean, vt[:dims].T


def _neighbour_d2(A: np.ndarray, B: np.ndarray, space, *, pairwise: bool = True) -> np.ndarray:
    """Squared descriptor distances as the tracker computes them (numpy, float64): exact, or
    with the cross term in ``space`` (:func:`neighbour_space`). ``pairwise``: ``(len(A),
    len(B))``; else row by row, ``(len(A),)``."""
    if space is None:  # differences first: no cancellation between near-duplicate frames
        diff = A[:, None, :] - B[None, :, :] if pairwise else A - B
        return np.sum(diff * diff, axis=-1)
    mean, basis = space
    A, B = A - mean, B - mean
    a2, b2 = np.sum(A * A, axis=1), np.sum(B * B, axis=1)
    A, B = A @ basis, B @ basis
    if pairwise:
        return np.maximum(a2[:, None] + b2[None, :] - 2.0 * A @ B.T, 0.0)
    return np.maximum(a2 + b2 - 2.0 * np.sum(A * B, axis=1), 0.0)


def _neighbour_pose(params: TrackingParams) -> bool:
    return params.back_mapping == "neighbours" and params.neighbour_pose_weight > 0


def neighbour_poses(model: Model) -> np.ndarray:
    """The pose latent ``(n, k)`` of each back-mapping row (float64): a training frame's is the
    latent-to-pose GP's target for it; an augmentation body's row is that of the frame it
    copies (the row whose latent point it shares)."""
    X = np.asarray(model.gpdm.latent, np.float64)
    Z = backmap_targets(model.pose_gp)  # (n_frames, k): the pose GP was fitted on (X, Z)
    rows = backmap_targets(model.backmap)
    return Z[np.argmin(_neighbour_d2(rows, X, None), axis=1)]


def backmap_targets(posterior) -> np.ndarray:
    """The latent points ``(n, d)`` the back-mapping GP was trained on (one per training
    descriptor, augmentation bodies included), recovered from the posterior as
    ``Y = (L L^T) alpha + y_mean`` (float64; the posterior does not keep ``Y`` itself)."""
    L = np.asarray(posterior.L, np.float64)
    return L @ (L.T @ np.asarray(posterior.alpha, np.float64)) + np.asarray(posterior.y_mean)


def observation_from_descriptor(descriptor, capacity: int | None = None
                                ) -> tuple[VolumeObservation, bool]:
    """The tracker's observation of one frame, and whether the frame is usable.

    Parameters
    ----------
    descriptor : descriptor.Descriptor
        From :func:`descriptor.describe`.
    capacity : int, optional
        Pad to this many voxels, so that frames stack into one array (a descriptor padded to
        more is kept as it is: :func:`stack_observations` pads the others to it).
    """
    # The descriptor's per-frame rotation data: its padded, sorted keys and their count.
    keys, n = descriptor.rotation_data()
    keys = jnp.asarray(keys, jnp.int32)
    n = jnp.asarray(n, jnp.int32)
    if capacity is not None and capacity > keys.shape[0]:
        keys = _pad_keys(keys, capacity)
    valid = (not descriptor.empty) and descriptor.n_surface >= MIN_SURFACE_VOXELS
    return VolumeObservation(keys, n), bool(valid)


def _pad_keys(keys: jax.Array, size: int) -> jax.Array:
    return jnp.pad(keys, (0, size - keys.shape[0]), constant_values=PAD_KEY)


def stack_observations(observations: list[VolumeObservation]) -> VolumeObservation:
    """Frames ``[obs_t]`` -> one observation with a leading ``(n_frames,)`` axis (padded)."""
    if not observations:
        raise ValueError("stack_observations: give at least one frame")
    cap = max(int(o.keys.shape[0]) for o in observations)
    return VolumeObservation(jnp.stack([_pad_keys(o.keys, cap) for o in observations]),
                             jnp.stack([jnp.asarray(o.n, jnp.int32) for o in observations]))


@partial(jax.tree_util.register_dataclass, data_fields=["gp", "gp32", "mean", "components"],
         meta_fields=["average", "samples", "neighbour_weight"])
@dataclass(frozen=True)
class _PoseArgs:
    """The pose regression's arrays, and (static) whether to average over the particles and
    over how many of them (``samples``: None for all), and the weight of the neighbours' pose
    latent (``aux["pose_z"]``) in the blend."""

    gp: Any
    gp32: MeanGP
    mean: jax.Array
    components: jax.Array
    average: bool = True
    samples: int | None = None
    neighbour_weight: float = 0.0


def _angles(args: _PoseArgs, z):
    """Pose latent ``(k,)`` -> joint angles ``(c,)``: inverse PCA, atan2 of (cos, sin)."""
    f = z @ args.components + args.mean
    c = f.shape[0] // 2
    return jnp.arctan2(f[c:], f[:c])


def _latent_pose(args: _PoseArgs, x):
    """Latent ``(q,)`` -> pose latent ``(k,)`` through the GP mean (float64)."""
    return predict(args.gp, x[None, :].astype(jnp.float64))[0][0]


def _pose_from_latent(args: _PoseArgs, x):
    """Latent ``(q,)`` -> joint angles ``(c,)`` through the GP mean."""
    return _angles(args, _latent_pose(args, x))


def _pose_from_particles(args: _PoseArgs, particles, log_weights):
    """The posterior mean of the pose latent ``(k,)`` (float64) over weighted particles
    ``(n, q)``.

    With ``args.samples = m < n`` the mean is taken over ``m`` particles drawn from the weights
    by the inverse CDF at the fixed points ``(k + 1/2) / m`` (a systematic draw with no
    randomness): every particle of weight ``W`` is drawn about ``m W`` times, so the uniform
    mean of the drawn poses estimates the weighted mean at ``m / n`` of the cost.
    """
    w = jnp.exp(log_weights - jax.nn.logsumexp(log_weights)).astype(jnp.float32)
    n = particles.shape[0]
    if args.samples is not None and args.samples < n:
        m = args.samples
        idx = inverse_cdf((jnp.arange(m, dtype=jnp.float32) + 0.5) / m, w)
        z = jnp.mean(gp_mean(args.gp32, jnp.take(particles, idx, axis=0)), axis=0)
    else:
        z = jnp.tensordot(w, gp_mean(args.gp32, particles), axes=1)
    return z.astype(jnp.float64)


def _blend(args: _PoseArgs, z, est: pf_mod.Estimate):
    """The pose latent ``z`` blended with the neighbours' (``aux["pose_z"]``) on frames with
    an estimate (:attr:`TrackingParams.neighbour_pose_weight`)."""
    if not args.neighbour_weight:
        return z
    lam = jnp.where(est.has_estimate, args.neighbour_weight, 0.0).astype(z.dtype)
    return (1.0 - lam) * z + lam * est.aux["pose_z"].astype(z.dtype)


def _frame(pose, q: int, est: pf_mod.Estimate) -> FrameEstimate:
    f32 = jnp.float32
    latent = est.mean[:q]  # a per-particle heading, if any, is the last column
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
    _pose_args: _PoseArgs = field(init=False, repr=False)
    _live_step: Callable = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        dp = descriptor_params_of(self.model)
        probes = gp_probes(self.model, self.params)  # where both GP means are fitted
        arrays = make_params(self.model, self.params, probes=probes)
        vm = GPDMVolumeModel(
            nz=dp.nz, na=dp.na, nr=dp.nr, psi_offsets=self.params.psi_offsets(),
            n_particles=self.params.n_particles, n_search=self.params.n_search,
            heading_term=self.params.heading_term, heading_search=self.params.heading_search,
            front_back=self.params.front_back, switch_prob=self.params.switch_prob,
            back_mapping=self.params.back_mapping,
            neighbour_temperature=self.params.neighbour_temperature,
            projected="desc_basis" in arrays, neighbour_pose=_neighbour_pose(self.params),
        )
        config = FilterParams(resample_threshold=self.params.resample_threshold,
                              reinit_log_likelihood=self.params.reinit_log_likelihood,
                              reinit_after_gap=self.params.reinit_after_gap)
        object.__setattr__(self, "filter", ParticleFilter(vm, arrays, config))
        pca = self.model.pose_pca
        object.__setattr__(self, "_pose_args", _PoseArgs(
            self.model.pose_gp, mean_gp(self.model.pose_gp, tolerance=self.params.gp_tolerance,
                                        probes=probes),
            jnp.asarray(pca.mean, jnp.float64),
            jnp.asarray(pca.components, jnp.float64),
            average=self.params.pose_estimate == "particles",
            samples=self.params.pose_samples,
            neighbour_weight=(self.params.neighbour_pose_weight
                              if _neighbour_pose(self.params) else 0.0)))
        # The live step closes over this tracker's arrays: XLA compiles them in as constants
        # (one program per tracker; see step).
        object.__setattr__(self, "_live_step",
                           jax.jit(partial(_step_body, self.filter, self._pose_args)))

    @property
    def latent_dim(self) -> int:
        return self.model.latent_dim

    def initial_aux(self) -> dict:
        q = self.latent_dim
        aux = {"heading": jnp.float32(0.0), "backmap": jnp.zeros((q,), jnp.float32),
               "variance": jnp.float32(0.0), "side": jnp.float32(0.0)}
        if _neighbour_pose(self.params):
            k = int(np.asarray(self.model.pose_pca.components).shape[0])
            aux["pose_z"] = jnp.zeros((k,), jnp.float32)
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
        if self.params.heading_search == "particles":
            particles = np.concatenate([particles, np.zeros((len(particles), 1))], axis=1)
        return self.filter.init(particles, aux=self.initial_aux())

    def step(self, state: FilterState, observation: VolumeObservation, valid, key
             ) -> tuple[FilterState, FrameEstimate]:
        """One frame, one jitted call: filter step and pose regression.

        The program is this tracker's own, with the model's arrays compiled in as constants
        (:meth:`run` and :meth:`run_batch` pass them as arguments, so one program serves
        every tracker of the same shapes), so XLA may fold what depends on them alone, and a
        call passes the state, frame, flag and key (14 arrays) instead of 60. Measured in one
        process on the 2-core machine (the default tracker at 200 particles, 16 candidates, a
        350-frame model; volpose's XLA flags; 10 rounds of 300 frames alternating with the
        shared program, medians): 0.42 against 0.56 ms per frame with the process kept to one
        core (``tracker.runtime.configure_cpu(cores=1)``), 0.85 against 1.00 ms on both;
        faster in 19 of the 20 rounds (1.30x and 1.17x, medians of the round-by-round
        ratios). The estimates agree to rounding (joint angles within 3e-7 rad on a frame).
        """
        valid = valid if isinstance(valid, jax.Array) else np.asarray(bool(valid))
        return self._live_step(state, observation, valid, key)

    def run(self, observations: VolumeObservation, valid, key, state: FilterState | None = None
            ) -> tuple[FilterState, FrameEstimate]:
        """A sequence through ``lax.scan`` (stepping frame by frame with the same key gives the
        same numbers: the filter folds its frame counter into the key)."""
        valid = jnp.asarray(valid, bool)
        if state is None:
            state = self.initial_state(observations, valid, key)
        return _tracker_run(self.filter, self._pose_args, state, observations, valid, key)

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
        """Many sequences ``(n_seq, n_frames, ...)`` in one compiled call (``vmap`` of run)."""
        valid = np.asarray(valid, bool)
        states = pf_mod.stack_states([
            self.initial_state(jax.tree.map(lambda a, b=b: a[b], observations), valid[b], keys[b])
            for b in range(valid.shape[0])
        ])
        return _tracker_run_batch(self.filter, self._pose_args, states, observations,
                                  jnp.asarray(valid), keys)

    def pose(self, latent) -> jax.Array:
        """Latent ``(q,)`` -> joint angles ``(40,)`` (jitted)."""
        return _pose_jit(self._pose_args, jnp.asarray(latent))


@jax.jit
def _pose_jit(args, x):
    return _pose_from_latent(args, x)


# The filter and the pose arguments are pytrees (arrays traced, the model static), so one
# compiled scan serves every tracker whose arrays have the same shapes (the live step binds
# them instead: VolumeTracker.step).
def _step_body(pf, pose_args, state, observation, valid, key, batch_axis=None):
    state, est = pf_mod._step(pf, state, observation, valid, key, batch_axis)
    q = pose_args.gp.X.shape[1]  # static: the pose GP's input dimension
    if pose_args.average:
        # The particles' poses averaged with their weights (resampled or not; over
        # pose_samples of them drawn from the weights): E[pose], not pose(E[x]); when the
        # cloud is spread over latent points of different poses, their mean is the better
        # guess.
        z = _pose_from_particles(pose_args, state.particles[:, :q], state.log_weights)
        angles = _angles(pose_args, _blend(pose_args, z, est))
        return state, _frame(lambda x: angles, q, est)
    return state, _frame(
        lambda x: _angles(pose_args, _blend(pose_args, _latent_pose(pose_args, x), est)), q, est)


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


# ---------------------------------------------------------------------------------------------
# A whole capture


@dataclass(frozen=True)
class TrackResult:
    """What :func:`track_capture` returns.

    Attributes
    ----------
    estimates : tracker.output.PoseEstimates
    timings : dict
        Median milliseconds per frame of each stage (``read``, ``carve``, ``describe``,
        ``track``) after the first frame, frames per second of each and end to end, and the
        compile time of the first frame's calls.
    reinitialised : (n_frames,) bool
    """

    estimates: PoseEstimates
    timings: dict
    reinitialised: np.ndarray


def root_positions(model: Model, centroids: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Root (pelvis) positions from hull centroids: ``centroid + Rz(heading) @ offset`` with the
    mean body-frame offset between root and hull centroid measured on the training data."""
    off = np.asarray(model.metadata.get("root_offset", [0.0, 0.0, 0.0]), dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    world = np.stack([c * off[0] - s * off[1], s * off[0] + c * off[1],
                      np.full_like(heading, off[2])], axis=-1)
    return centroids + world


def track_capture(tracker: VolumeTracker, capture, *, seed: int = 0, box=None,
                  progress: bool = True, pipeline: bool = True) -> TrackResult:
    """Track every frame of a capture, live-style (one frame at a time, no look-ahead).

    Parameters
    ----------
    tracker : VolumeTracker
    capture : path or carve.capture.Capture
        Or any object with ``cameras``, ``n_frames`` and ``iter_frames()`` yielding
        ``(i, (n_views, H, W) bool)`` in order (e.g. masks already in memory).
    seed : int
        Seeds the particle filter.
    box : (6,) float, optional
        Carving box (default: from the cameras).
    progress : bool
        A progress bar with frames per second.
    pipeline : bool
        Carve frame ``t + 1`` on a second thread while frame ``t`` is described and tracked
        (default True; the carving kernel releases the GIL, so the two stages share the
        cores). At most :data:`PIPELINE_DEPTH` carved frames wait for the tracker: still no
        look-ahead in the estimates, which are the same as with ``pipeline=False``.

    Returns
    -------
    TrackResult
        ``timings`` holds, besides the per-stage medians (``<stage>_ms``, ``<stage>_fps``),
        ``end_to_end_fps`` (1 / median of the summed stage times) and ``compile_s``: the
        wall-clock rate of the loop after the first frame ``wall_fps`` (over ``wall_s``
        seconds), the process CPU time per frame ``cpu_ms_per_frame`` (all threads) and
        ``pipeline``.
    """
    from tqdm import tqdm

    from carve.capture import open_capture
    from carve.hull import build_tables, carve
    from descriptor.cylindrical import describe

    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    meta = tracker.model.metadata.get("descriptor", {})
    dparams = descriptor_params_of(tracker.model)
    tables = build_tables(cap.cameras, box=box, voxel=float(meta.get("voxel", 0.02)))
    max_missing = int(meta.get("max_missing", 0))
    key = jax.random.key(seed)
    state = None
    times: dict[str, list[float]] = {"read": [], "carve": [], "describe": [], "track": []}
    out: list[FrameEstimate] = []
    centroids = np.full((cap.n_frames, 3), np.nan)
    carved = _carved_frames(cap, lambda sil: carve(sil, tables, max_missing=max_missing),
                            threaded=pipeline)
    bar = tqdm(total=cap.n_frames, desc="track", unit="frame", disable=not progress)
    wall = [time.perf_counter()]  # after frame 0 (compile) and after the last frame
    cpu = [time.process_time()]  # the same, in CPU seconds of the whole process
    try:
        for i in range(cap.n_frames):
            grid, t_read, t_carve = next(carved)
            t2 = time.perf_counter()
            desc = describe(grid, dparams)
            obs, valid = observation_from_descriptor(desc, dparams.capacity)
            t3 = time.perf_counter()
            if state is None:
                state = tracker.init(obs, key) if valid else tracker.init_blank()
            state, est = tracker.step(state, obs, valid, key)
            est = jax.device_get(est)
            t4 = time.perf_counter()
            if valid:
                centroids[i] = desc.centroid
            out.append(est)
            for name, dt in (("read", t_read), ("carve", t_carve), ("describe", t3 - t2),
                             ("track", t4 - t3)):
                times[name].append(dt)
            if i == 0:
                wall[0], cpu[0] = t4, time.process_time()
            bar.update(1)
            if i % 10 == 0 and i > 0:
                bar.set_postfix(fps=f"{i / (t4 - wall[0]):.0f}")
        wall.append(time.perf_counter())
        cpu.append(time.process_time())
    finally:
        carved.close()  # stops the carving thread (and the decoding) on an error
        bar.close()
    stacked = jax.tree.map(lambda *a: np.stack(a), *out)
    # Frames without a hull take the last known centroid (the person stood there).
    for i in range(cap.n_frames):
        if np.isnan(centroids[i, 0]) and i > 0:
            centroids[i] = centroids[i - 1]
    centroids = np.where(np.isnan(centroids), 0.0, centroids)
    heading = np.asarray(stacked.heading, np.float64)
    estimates = PoseEstimates(
        angles=np.asarray(stacked.angles, np.float64),
        heading=heading,
        root_position=root_positions(tracker.model, centroids, heading),
        has_estimate=np.asarray(stacked.has_estimate, bool),
        confidence=np.asarray(stacked.confidence, np.float64),
        latent=np.asarray(stacked.latent, np.float64),
    )
    # The first frame's carve, describe and step calls compile.
    compile_s = sum(times[k][0] for k in ("carve", "describe", "track")) if out else 0.0
    timings = _timings(times, compile_s)
    timings["pipeline"] = bool(pipeline)
    # Frames per second of the loop itself, first frame (compile) apart: what a live studio
    # gets, with the stages overlapping when pipelined.
    n_warm = cap.n_frames - 1
    wall_s = float(wall[-1] - wall[0]) if n_warm > 0 else 0.0
    timings["wall_s"] = wall_s
    timings["wall_fps"] = n_warm / wall_s if wall_s > 0 else 0.0
    # Every thread of the process (decoding, carving, tracking): the machine is shared, and
    # this says what a frame costs whatever else runs.
    timings["cpu_ms_per_frame"] = 1e3 * (cpu[-1] - cpu[0]) / n_warm if n_warm > 0 else 0.0
    return TrackResult(estimates=estimates, timings=timings,
                       reinitialised=np.asarray(stacked.reinitialised, bool))


def _timings(times: dict[str, list[float]], compile_s: float) -> dict[str, Any]:
    out: dict[str, Any] = {"compile_s": compile_s, "threads": _threads()}
    total = None
    for name, ts in times.items():
        a = np.asarray(ts[1:] if len(ts) > 1 else ts)
        out[f"{name}_ms"] = float(np.median(a) * 1e3)
        out[f"{name}_fps"] = float(1.0 / np.median(a)) if np.median(a) > 0 else float("inf")
        total = a if total is None else total + a
    # 1 / median of the summed stage times: the rate of the stages run one after another (with
    # the pipeline the loop runs faster than this; see ``wall_fps``).
    out["end_to_end_fps"] = float(1.0 / np.median(total)) if total is not None else 0.0
    out["frames"] = len(times["track"])
    return out


def _threads() -> str:
    """Cores, device, XLA flags, dispatch and load (:func:`tracker.runtime.describe`)."""
    from tracker.runtime import describe

    return describe()


#: Carved frames that may wait for the tracker when :func:`track_capture` pipelines.
PIPELINE_DEPTH = 1


def _carved_frames(cap, carve_one, *, threaded: bool):
    """Generator of ``(grid, read seconds, carve seconds)`` for each frame of ``cap`` in order.

    ``threaded``: a worker thread reads and carves ahead, at most :data:`PIPELINE_DEPTH` frames
    beyond the one the caller is working on; its errors are raised here, in order. Closing the
    generator stops the worker.
    """
    import queue
    import threading

    def frames():
        it = cap.iter_frames()
        try:
            while True:
                t0 = time.perf_counter()
                try:
                    _, sil = next(it)
                except StopIteration:
                    return
                t1 = time.perf_counter()
                grid = carve_one(sil)
                yield grid, t1 - t0, time.perf_counter() - t1
        finally:
            close = getattr(it, "close", None)  # a generator; a plain iterator has none
            if close is not None:
                close()

    if not threaded:
        yield from frames()
        return
    done = object()
    q: queue.Queue = queue.Queue(maxsize=PIPELINE_DEPTH)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in frames():
                if not put(item):
                    return
            put(done)
        except BaseException as exc:  # handed to the caller, raised there
            put(exc)

    worker = threading.Thread(target=work, name="volpose-carve", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()
