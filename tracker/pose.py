"""Pose regression: latent points -> pose latent -> joint angles (jittable pieces).

A latent point goes through the latent-to-pose GP's mean to a pose latent ``z (k,)``, then
through the inverse pose PCA to ``(cos, sin)`` features and ``atan2`` to joint angles
``(40,)`` radians (``mocap.POSE_CHANNELS``). With :attr:`TrackingParams.pose_estimate`
``"particles"`` the pose latent is the weighted mean of the particles' (the posterior mean of
the pose: when the cloud spans latent points of different poses, their mean pose is the
better guess than the pose of their mean), and with :attr:`TrackingParams.neighbour_pose`
it is blended with the neighbours' pose latent of the chosen heading candidate: by default a
local linear fit of the pose latent on the descriptor over the nearest training rows, evaluated
at the turned descriptor (:func:`tracker._kernels.local_linear`), so that a volume between or
beyond its neighbours gets a pose between or beyond theirs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from gpdm_jax.gp import predict
from tracker import filter as pf_mod
from tracker._kernels import MeanGP, gp_mean, inverse_cdf, mean_gp
from tracker.params import TrackingParams

__all__ = ["PoseRegression", "pose_regression", "angles", "latent_pose", "pose_from_latent",
           "pose_from_particles", "blend"]


@partial(jax.tree_util.register_dataclass, data_fields=["gp", "gp32", "mean", "components"],
         meta_fields=["average", "samples", "neighbour_weight"])
@dataclass(frozen=True)
class PoseRegression:
    """The pose regression's arrays (a pytree) and its static choices.

    Attributes
    ----------
    gp : gpdm_jax.gp.GPPosterior
        Latent ``(q,)`` -> pose latent ``(k,)``, float64.
    gp32 : tracker._kernels.MeanGP
        The same GP's mean in float32 (through a subset of its points), for the particles.
    mean, components : (2c,), (k, 2c) float64
        The pose PCA.
    average : bool
        Average over the particles (``pose_estimate="particles"``), else regress their mean.
    samples : int or None
        Average over this many particles drawn from the weights (None: all).
    neighbour_weight : float
        Weight of the neighbours' pose latent (``aux["pose_z"]``) in the blend (0: none).
    """

    gp: Any
    gp32: MeanGP
    mean: jax.Array
    components: jax.Array
    average: bool = True
    samples: int | None = None
    neighbour_weight: float = 0.0


def pose_regression(model, params: TrackingParams, *, probes=None) -> PoseRegression:
    """The :class:`PoseRegression` of a trained model under ``params`` (``probes``: where the
    float32 mean's subset is fitted, :func:`tracker.model_arrays.gp_probes`)."""
    pca = model.pose_pca
    return PoseRegression(
        model.pose_gp, mean_gp(model.pose_gp, tolerance=params.gp_tolerance, probes=probes),
        jnp.asarray(pca.mean, jnp.float64), jnp.asarray(pca.components, jnp.float64),
        average=params.pose_estimate == "particles", samples=params.pose_samples,
        neighbour_weight=params.neighbour_pose_weight if params.neighbour_pose else 0.0)


def angles(args: PoseRegression, z):
    """Pose latent ``(k,)`` -> joint angles ``(c,)``: inverse PCA, atan2 of (cos, sin)."""
    f = z @ args.components + args.mean
    c = f.shape[0] // 2
    return jnp.arctan2(f[c:], f[:c])


def latent_pose(args: PoseRegression, x):
    """Latent ``(q,)`` -> pose latent ``(k,)`` through the GP mean (float64)."""
    return predict(args.gp, x[None, :].astype(jnp.float64))[0][0]


def pose_from_latent(args: PoseRegression, x):
    """Latent ``(q,)`` -> joint angles ``(c,)`` through the GP mean."""
    return angles(args, latent_pose(args, x))


def pose_from_particles(args: PoseRegression, particles, log_weights):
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


def blend(args: PoseRegression, z, est: pf_mod.Estimate):
    """The pose latent ``z`` blended with the neighbours' (``aux["pose_z"]``) on frames with
    an estimate (:attr:`TrackingParams.neighbour_pose_weight`)."""
    if not args.neighbour_weight:
        return z
    lam = jnp.where(est.has_estimate, args.neighbour_weight, 0.0).astype(z.dtype)
    return (1.0 - lam) * z + lam * est.aux["pose_z"].astype(z.dtype)
