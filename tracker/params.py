"""The tracker package's settings: :class:`TrainingParams` and :class:`TrackingParams`.

Each is a frozen dataclass with one set of defaults, checked on construction (a
``ValueError`` naming the field, its value and the allowed range). Carving and descriptor
settings have their own homes (:class:`carve.hull.CarvingParams`,
:class:`descriptor.DescriptorParams`); :class:`tracker.settings.ModelSettings` aggregates
those a model was trained with and stores them in the model file. docs/results.md says how the
defaults were chosen.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

__all__ = ["TrainingParams", "TrackingParams", "OPTIMISERS", "HEADING_TERMS", "BACK_MAPPINGS",
           "POSE_ESTIMATES", "NEIGHBOUR_POSE_FITS", "SIDE_ROWS", "SETTLE_BY"]

#: GPDM optimisers (:func:`gpdm_jax._optim.make_solver`).
OPTIMISERS = ("lbfgs", "bfgs", "cg", "gd")
#: Second term of the particle weights (:mod:`tracker.volume_model`).
HEADING_TERMS = ("nearest", "variance")
#: How a turned descriptor becomes a latent point (:mod:`tracker.volume_model`).
BACK_MAPPINGS = ("neighbours", "gp")
#: Which training rows weigh the front-back evidence (:mod:`tracker.volume_model`).
SIDE_ROWS = ("nearest_body", "all")
#: How a whole take's sides are settled (:mod:`tracker.sides`).
SETTLE_BY = ("evidence", "odd_part")
#: How the particle cloud becomes a pose (:mod:`tracker.pose`).
POSE_ESTIMATES = ("particles", "mean")
#: How the soft neighbours' rows become a pose latent (:mod:`tracker.volume_model`).
NEIGHBOUR_POSE_FITS = ("local_linear", "mean")


def _whole(value, low: int | None = None) -> bool:
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    return ok and (low is None or value >= low)


def _real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(
        value)


def _check(owner: str, checks: list[tuple[bool, str, object]]) -> None:
    for ok, message, value in checks:
        if not ok:
            raise ValueError(f"{owner}: {message}, got {value!r}")


@dataclass(frozen=True, slots=True)
class TrainingParams:
    """How a model is learned from training captures (``volpose train``).

    Parameters
    ----------
    latent_dim : int
        GPDM latent dimension ``q`` (default 6).
    balanced : bool
        Balanced GPDM: the dynamics term weighted by ``D / q`` so that a high-dimensional
        descriptor does not drown the dynamics (default True).
    evaluations : int
        Budget of the GPDM fit, in evaluations of the objective and its gradient (default 300).
        When it runs out before the optimiser converges, :func:`tracker.training.train` warns.
    optimiser : {"lbfgs", "bfgs", "cg", "gd"}
        GPDM optimiser (default ``"lbfgs"``).
    seed : int
        Seeds the GPDM initialisation, the GP subsamples and the augmentation bodies.
    augment : int
        Bodies per training capture that dance its ground-truth motion again in other
        clothes through the capture's own cameras (:mod:`studio.augment`); their descriptors
        join the back-mapping so that the tracker knows other bodies (default 4; 0: none).
    augment_stride : int
        The augmentation bodies dance every this many-th frame (default 2: neighbouring
        frames at 30 fps add little).
    """

    latent_dim: int = 6
    balanced: bool = True
    evaluations: int = 300
    optimiser: str = "lbfgs"
    seed: int = 0
    augment: int = 4
    augment_stride: int = 2

    def __post_init__(self) -> None:
        _check("TrainingParams", [
            (_whole(self.latent_dim, 1), "latent_dim must be a whole number >= 1",
             self.latent_dim),
            (isinstance(self.balanced, bool | np.bool_), "balanced must be True or False",
             self.balanced),
            (_whole(self.evaluations, 1), "evaluations must be a whole number >= 1",
             self.evaluations),
            (self.optimiser in OPTIMISERS, f"optimiser must be one of {OPTIMISERS}",
             self.optimiser),
            (_whole(self.seed, 0), "seed must be a whole number >= 0", self.seed),
            (_whole(self.augment, 0), "augment must be a whole number >= 0", self.augment),
            (_whole(self.augment_stride, 1), "augment_stride must be a whole number >= 1",
             self.augment_stride),
        ])
        for name in ("latent_dim", "evaluations", "seed", "augment", "augment_stride"):
            object.__setattr__(self, name, int(getattr(self, name)))
        object.__setattr__(self, "balanced", bool(self.balanced))


@dataclass(frozen=True, slots=True)
class TrackingParams:
    """How a learned model tracks (:class:`tracker.tracking.VolumeTracker`).

    Scales are relative to the training data, so that one default fits every model:
    :mod:`tracker.model_arrays` turns them into absolute widths.

    Parameters
    ----------
    n_particles : int
        Particles in the latent space (default 120).
    n_psi : int
        Heading candidates per frame around the previous heading (default 16).
    psi_window : float
        Half-width of the candidates' window, radians (default 30 degrees).
    n_search : int
        Headings of the whole-circle grid searched on (re-)initialisation (default 32).
    nu_scale, w_scale : float
        Widths ``nu`` (latent distance) and ``w`` (heading term) of the particle weights, in
        units of the training data's typical latent step and nearest-descriptor distance.
    dynamics_noise : float
        Propagation noise, in RMS latent steps of the training sequences (default 1.5: a new
        performer's timing differs from the training take's).
    reinit_noise : float
        Spread of re-initialised particles, same units (default 0.5).
    reinit_log_likelihood : float
        Re-initialise when the best particle's log-weight falls below this (lost the person).
    reinit_after_gap : int
        Re-initialise on the first usable frame after this many frames without one, if fresh
        particles explain it better (default 5; 0: never).
    resample_threshold : float
        Resample when the effective sample size is below this fraction of ``n_particles``.
    heading_term : {"nearest", "variance"}
        Second term of the weights: the turned descriptor's squared distance to the nearest
        training descriptor (default), or the GPDM observation variance (the seed method's).
    front_back : bool
        Half the candidates around the previous heading, half around its opposite, with a
        two-state HMM on which side is right (default True): a body seen from above looks
        alike turned by half a turn. False: one window (the seed method's).
    switch_prob : float
        The HMM's probability per frame that the side changes (default 0.005).
    side_rows : {"nearest_body", "all"}
        With ``front_back`` and the ``"nearest"`` heading term: which training rows a side's
        evidence (and a re-initialisation's heading) is measured against. ``"nearest_body"``:
        the rows of the one training body (the training capture's own, or one augmentation
        body, each in its clothes) that has been nearest to the performer over the frames so
        far, so that the performer is compared with the body and costume most like theirs
        (default); ``"all"``: every row (the previous default). The particles' weights use
        every row either way. A model without augmentation bodies, or trained before the rows'
        bodies were recorded, has one body: the two are the same.
    settle_sides : bool
        With ``front_back``: a whole sequence (``run``, ``run_batch``, ``volpose track``) is
        tracked twice, the second time around the first pass's headings with their sides
        settled over the whole take (:mod:`tracker.sides`, by ``settle_by``). Default True;
        the live step cannot look ahead and never does this.
    settle_by : {"evidence", "odd_part"}
        With ``settle_sides``, how a take's sides are settled: ``"evidence"`` (default), each
        side's squared distance to the nearest row of the training body nearest the performer
        over the whole take (the ``"nearest"`` heading term), every frame's weighed with every
        other's by a two-state HMM that changes side with probability ``settle_switch_prob``
        per frame (forward-backward); ``"odd_part"``, the performer's own odd part (an EM over
        the take).
    settle_switch_prob : float
        ``"evidence"`` only: the HMM's chance per frame that the side changes (default 1e-3:
        with ``settle_temperature``, the side of a whole take is one decision unless many
        frames agree otherwise).
    settle_temperature : float
        ``"evidence"`` only: a side's log-evidence on a frame is minus its distance over this
        many times the heading term's width ``w``. Consecutive frames show much the same volume,
        so their evidence is far from independent; taken at face value (1), a run of frames
        that misleads together outweighs the rest of the take. Default 10.
    smooth_window : int
        A whole sequence's output joint angles (``run``, ``run_batch``, ``volpose track``) are
        the mean direction of those of this many frames centred on each frame, within runs of
        frames tracked without a gap or a re-initialisation, and so are the headings, their
        runs also broken where the tracker turned round (:mod:`tracker.smoothing`). Default
        5; 0 or 1: none. Odd. The live step cannot look ahead and is never smoothed.
    back_mapping : {"neighbours", "gp"}
        Turned descriptor -> latent point: soft nearest training descriptors (default; needs
        a dense training take), or the seed method's back-mapping GP.
    neighbour_temperature, neighbour_floor : float
        ``"neighbours"`` only: the soft weights' width is ``neighbour_temperature`` times the
        nearest squared distance, at least ``neighbour_floor`` times that of one training step.
    pose_estimate : {"particles", "mean"}
        The pose is the weighted mean of the particles' regressed pose latents (default), or
        regressed from the particles' weighted mean (the seed method's).
    pose_samples : int or None
        ``"particles"`` only: average over this many particles drawn from the weights (a
        systematic draw at fixed points) instead of all of them (None). Default 50.
    gp_tolerance : float or None
        The dynamics' and pose GP means run through the fewest training points that reproduce
        the exact mean within this fraction of its spread (default 0.01); None: exact means.
    neighbour_pose_weight : float
        ``"neighbours"`` only: weight of the soft neighbours' pose latent in the output pose,
        against the particles' (default 0.5; 0: the particles' alone).
    neighbour_pose_fit : {"local_linear", "mean"}
        How the neighbours' pose latent is made: a weighted ridge regression of the pose latent
        on the descriptor over the ``local_linear_k`` nearest training rows, evaluated at the
        turned descriptor (default: it follows the descriptor's differences from its
        neighbours, so it can leave their convex hull), or the soft neighbours' weighted mean.
    local_linear_k : int
        Rows of the local regression (default 30).
    local_linear_ridge : float
        Its ridge, relative to the rows' weighted squared distances from the descriptor
        (default 0.003).
    """

    n_particles: int = 120
    n_psi: int = 16
    psi_window: float = math.radians(30.0)
    n_search: int = 32
    nu_scale: float = 4.0
    w_scale: float = 1.0
    dynamics_noise: float = 1.5
    reinit_noise: float = 0.5
    reinit_log_likelihood: float = -30.0
    reinit_after_gap: int = 5
    resample_threshold: float = 0.5
    heading_term: str = "nearest"
    front_back: bool = True
    switch_prob: float = 0.005
    side_rows: str = "nearest_body"
    settle_sides: bool = True
    settle_by: str = "evidence"
    settle_switch_prob: float = 1e-3
    settle_temperature: float = 10.0
    smooth_window: int = 5
    back_mapping: str = "neighbours"
    neighbour_temperature: float = 0.1
    neighbour_floor: float = 0.5
    pose_estimate: str = "particles"
    pose_samples: int | None = 50
    gp_tolerance: float | None = 0.01
    neighbour_pose_weight: float = 0.5
    neighbour_pose_fit: str = "local_linear"
    local_linear_k: int = 30
    local_linear_ridge: float = 3e-3

    def __post_init__(self) -> None:
        _check("TrackingParams", [
            (_whole(self.n_particles, 1), "n_particles must be a whole number >= 1",
             self.n_particles),
            (_whole(self.n_psi, 1), "n_psi must be a whole number >= 1", self.n_psi),
            (_real(self.psi_window) and 0 <= self.psi_window <= math.pi,
             "psi_window must be in [0, pi] radians", self.psi_window),
            (_whole(self.n_search, 1), "n_search must be a whole number >= 1", self.n_search),
            (_real(self.nu_scale) and self.nu_scale > 0, "nu_scale must be positive",
             self.nu_scale),
            (_real(self.w_scale) and self.w_scale > 0, "w_scale must be positive",
             self.w_scale),
            (_real(self.dynamics_noise) and self.dynamics_noise >= 0,
             "dynamics_noise must be >= 0", self.dynamics_noise),
            (_real(self.reinit_noise) and self.reinit_noise >= 0, "reinit_noise must be >= 0",
             self.reinit_noise),
            (_real(self.reinit_log_likelihood), "reinit_log_likelihood must be a number",
             self.reinit_log_likelihood),
            (_whole(self.reinit_after_gap, 0), "reinit_after_gap must be a whole number >= 0",
             self.reinit_after_gap),
            (_real(self.resample_threshold) and 0 <= self.resample_threshold <= 1,
             "resample_threshold must be in [0, 1]", self.resample_threshold),
            (self.heading_term in HEADING_TERMS, f"heading_term must be one of {HEADING_TERMS}",
             self.heading_term),
            (isinstance(self.front_back, bool | np.bool_), "front_back must be True or False",
             self.front_back),
            (self.side_rows in SIDE_ROWS, f"side_rows must be one of {SIDE_ROWS}",
             self.side_rows),
            (isinstance(self.settle_sides, bool | np.bool_),
             "settle_sides must be True or False", self.settle_sides),
            (self.settle_by in SETTLE_BY, f"settle_by must be one of {SETTLE_BY}",
             self.settle_by),
            (_real(self.settle_switch_prob) and 0 < self.settle_switch_prob < 0.5,
             "settle_switch_prob must be in (0, 0.5)", self.settle_switch_prob),
            (_real(self.settle_temperature) and self.settle_temperature > 0,
             "settle_temperature must be positive", self.settle_temperature),
            (_whole(self.smooth_window, 0) and (self.smooth_window <= 1
                                                or self.smooth_window % 2 == 1),
             "smooth_window must be 0 or an odd whole number of frames", self.smooth_window),
            (_real(self.switch_prob) and 0 < self.switch_prob < 0.5,
             "switch_prob must be in (0, 0.5)", self.switch_prob),
            (self.back_mapping in BACK_MAPPINGS, f"back_mapping must be one of {BACK_MAPPINGS}",
             self.back_mapping),
            (_real(self.neighbour_temperature) and self.neighbour_temperature > 0,
             "neighbour_temperature must be positive", self.neighbour_temperature),
            (_real(self.neighbour_floor) and self.neighbour_floor >= 0,
             "neighbour_floor must be >= 0", self.neighbour_floor),
            (self.pose_estimate in POSE_ESTIMATES,
             f"pose_estimate must be one of {POSE_ESTIMATES}", self.pose_estimate),
            (self.pose_samples is None or _whole(self.pose_samples, 1),
             "pose_samples must be None or a whole number >= 1", self.pose_samples),
            (self.gp_tolerance is None or (_real(self.gp_tolerance) and self.gp_tolerance > 0),
             "gp_tolerance must be None or positive", self.gp_tolerance),
            (_real(self.neighbour_pose_weight) and 0.0 <= self.neighbour_pose_weight <= 1.0,
             "neighbour_pose_weight must be in [0, 1]", self.neighbour_pose_weight),
            (self.neighbour_pose_fit in NEIGHBOUR_POSE_FITS,
             f"neighbour_pose_fit must be one of {NEIGHBOUR_POSE_FITS}", self.neighbour_pose_fit),
            (_whole(self.local_linear_k, 2), "local_linear_k must be a whole number >= 2",
             self.local_linear_k),
            (_real(self.local_linear_ridge) and self.local_linear_ridge > 0,
             "local_linear_ridge must be positive", self.local_linear_ridge),
        ])
        object.__setattr__(self, "front_back", bool(self.front_back))
        object.__setattr__(self, "settle_sides", bool(self.settle_sides))

    @property
    def neighbour_pose(self) -> bool:
        """Whether the output pose blends in the soft neighbours' pose latent."""
        return self.back_mapping == "neighbours" and self.neighbour_pose_weight > 0

    @property
    def side_by_body(self) -> bool:
        """Whether the front-back evidence is measured against the nearest body's rows alone
        (:attr:`side_rows`; it needs ``front_back`` and the ``"nearest"`` heading term)."""
        return self.front_back and self.heading_term == "nearest" and \
            self.side_rows == "nearest_body"

    def psi_offsets(self) -> tuple[float, ...]:
        """Candidates relative to the previous heading, radians (with ``front_back``: those of
        one side, half of ``n_psi``)."""
        n = max(1, self.n_psi // 2) if self.front_back else self.n_psi
        if n == 1:
            return (0.0,)
        return tuple(float(v) for v in np.linspace(-self.psi_window, self.psi_window, n))
