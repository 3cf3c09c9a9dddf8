"""The tracking model's arrays, built from a trained model file.

:func:`model_arrays` turns a :class:`gpdm_jax.model.Model` and :class:`TrackingParams` into the
dict of arrays :class:`tracker.volume_model.GPDMVolumeModel` reads inside the filter's step:
float32 GP means, the training descriptors and their latent points, and the weights' widths
set from the training data, so that the settings' relative scales mean the same for every
model:

- ``nu = 2 nu_scale s^2``, ``s^2`` the mean squared latent step of the training sequences (a
  particle one typical step from ``x^psi`` keeps ``exp(-1/2)`` of the weight);
- ``w = w_scale e_0``: for the ``"nearest"`` term ``e_0`` is the median squared distance of a
  training descriptor to the nearest one at least :data:`NEAR_GAP` frames away (consecutive
  frames are near-duplicates); for the ``"variance"`` term, the median observation variance
  one typical step away from the training points;
- the noise levels in units of ``s / sqrt(q)`` per latent dimension.

:func:`row_bodies` says which body each training row shows (static, for
:attr:`tracker.volume_model.GPDMVolumeModel.body_runs`).
"""

from __future__ import annotations

import math
from functools import partial

import jax.numpy as jnp
import numpy as np

from gpdm_jax.gp import predict
from gpdm_jax.model import Model
from tracker._kernels import mean_gp, variance_gp
from tracker.params import TrackingParams

__all__ = ["model_arrays", "gp_probes", "latent_steps", "neighbour_poses", "backmap_targets",
           "row_bodies", "NEAR_GAP"]

#: Frames closer than this in time are not "other moments" when scaling the heading term.
NEAR_GAP = 10


def model_arrays(model: Model, params: TrackingParams, *, probes: np.ndarray | None = None
                 ) -> dict:
    """The filter's arrays for ``model`` under ``params`` (see the module docstring).

    ``probes``: :func:`gp_probes` of ``model`` and ``params``, if the caller has them.
    """
    X = np.asarray(model.gpdm.latent)
    s2, keep = latent_steps(model)
    s = math.sqrt(max(s2, 1e-12))
    # The back-mapping GP's inputs: the training descriptors, then any augmentation bodies'.
    train_V = np.asarray(model.backmap.X, np.float64)
    real = train_V[:len(X)]  # one body: "other moments" are frames apart in time
    if params.heading_term == "nearest":
        d2 = _sq_dist(real, real)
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
    steps = real[1:][keep] - real[:-1][keep]
    v_step2 = float(np.median(np.sum(steps * steps, axis=1))) if keep.any() else 1.0
    f64 = partial(jnp.asarray, dtype=jnp.float64)
    f32 = partial(jnp.asarray, dtype=jnp.float32)
    train_V32 = f32(train_V)
    probes = gp_probes(model, params) if probes is None else probes
    return {
        "obs_var": variance_gp(model.gpdm.observation),  # float64: the seed's variance term
        # Per-frame means in float32 (tracker._kernels.MeanGP).
        "dyn32": mean_gp(model.gpdm.dynamics, tolerance=params.gp_tolerance, probes=probes),
        "backmap32": mean_gp(model.backmap),
        "train_V32": train_V32,
        "train_V32_sq": jnp.sum(train_V32 * train_V32, axis=1),
        "train_X32": f32(backmap_targets(model.backmap)),
        **({"train_Z32": f32(neighbour_poses(model))} if params.neighbour_pose else {}),
        "neighbour_floor": jnp.float32(params.neighbour_floor * v_step2),
        "nu": f64(2.0 * params.nu_scale * s2),
        "w": f64(params.w_scale * e0),
        "dyn_sigma": f64(params.dynamics_noise * s / math.sqrt(X.shape[1])),
        "reinit_sigma": f64(params.reinit_noise * s / math.sqrt(X.shape[1])),
    }


def row_bodies(model: Model) -> np.ndarray:
    """The body each training row of the back-mapping shows, ``(N,)`` int: 0 for the training
    captures' own rows, ``1, 2, ...`` for each augmentation body (in the order of the model's
    ``metadata["training"]["augment"]["bodies"]``). A model whose metadata does not say
    (trained before it was recorded) has one body: every row 0."""
    n_rows = int(np.asarray(model.backmap.X).shape[0])
    n_own = int(np.asarray(model.gpdm.latent).shape[0])
    runs = model.metadata.get("training", {}).get("augment", {}).get("row_bodies")
    if runs is None:
        return np.zeros(n_rows, int)
    extra = np.concatenate([np.full(int(c), int(v)) for v, c in runs]) if runs else \
        np.zeros(0, int)
    if n_own + len(extra) != n_rows:
        raise ValueError(f"model metadata: row_bodies covers {len(extra)} augmentation rows, "
                         f"the back-mapping has {n_rows - n_own}; the model file is damaged")
    return np.r_[np.zeros(n_own, int), extra]


def latent_steps(model: Model) -> tuple[float, np.ndarray]:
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
    """Where the tracker's GP means are fitted and checked: ``copies`` of each training latent
    point moved by the propagation noise, ``(copies * n, q)`` float64 (seeded: the same for the
    same model and settings)."""
    X = np.asarray(model.gpdm.latent, np.float64)
    sigma = params.dynamics_noise * math.sqrt(max(latent_steps(model)[0], 1e-12)) / math.sqrt(
        X.shape[1])
    rng = np.random.default_rng(0)
    return np.repeat(X, copies, axis=0) + sigma * rng.standard_normal((copies * len(X),
                                                                       X.shape[1]))


def _sq_dist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``(len(A), len(B))`` squared distances, float64, from differences (no cancellation
    between near-duplicate frames)."""
    diff = A[:, None, :] - B[None, :, :]
    return np.sum(diff * diff, axis=-1)


def neighbour_poses(model: Model) -> np.ndarray:
    """The pose latent ``(n, k)`` of each back-mapping row (float64): a training frame's is the
    latent-to-pose GP's target for it; an augmentation body's row is that of the frame it
    copies (the row whose latent point it shares)."""
    X = np.asarray(model.gpdm.latent, np.float64)
    Z = backmap_targets(model.pose_gp)  # (n_frames, k): the pose GP was fitted on (X, Z)
    rows = backmap_targets(model.backmap)
    return Z[np.argmin(_sq_dist(rows, X), axis=1)]


def backmap_targets(posterior) -> np.ndarray:
    """The targets ``(n, d)`` a GP posterior was fitted to, recovered as
    ``Y = (L L^T) alpha + y_mean`` (float64; the posterior does not keep ``Y`` itself). For
    the back-mapping GP: the latent point of each training descriptor."""
    L = np.asarray(posterior.L, np.float64)
    return L @ (L.T @ np.asarray(posterior.alpha, np.float64)) + np.asarray(posterior.y_mean)
