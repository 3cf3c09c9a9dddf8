"""The GPDM tracking model of DESIGN.md section 7, as a :class:`tracker.filter.TrackingModel`.

Particles live in the GPDM latent space. Each frame's observation is the hull's surface voxels
prepared for rotation (:class:`VolumeObservation`: per voxel a sorted key holding its bin and
its azimuth fraction, padded, plus the voxel count). For each azimuth candidate ``psi`` around
the previous heading the descriptor turned by ``-psi`` (into the body frame the model was
trained in), ``V^psi``, is back-mapped to the latent space, ``x^psi``, and each particle is
weighted by::

    log w_p = max_psi [ -||x^psi - x_p||^2 / nu  -  e(psi) / w ]

The rotation, the back-mapping GP and the second term are vmapped over the candidates and
broadcast over the particles inside the filter's one jitted step. Two choices of ``e`` (the
static ``heading_term``):

- ``"variance"``: the seed's eq. (4), ``e = sigma^2_V(x^psi)``, the GPDM observation variance;
- ``"nearest"`` (volpose's default): ``e = min_j ||V^psi - V_j||^2``, the squared distance of the
  turned descriptor to the nearest training descriptor. Measured on a simulated chicken dance
  (train subject 18, test subject 19 in another body preset, 64 candidates over the circle), the
  variance's minimum found the true heading within 30 degrees on 21% of the frames (median error
  170 degrees: front and back confused, because the back-mapping always lands near training
  points, where the variance is low whatever the turn), the nearest distance on 88% (median 5
  degrees).

The heading is the candidate that the weighted particle cloud supports best; it is carried to
the next frame (the filter's ``aux``) and is where the next frame's candidates are centred.
``reinit`` searches the whole circle (``n_search`` candidates), takes the candidate with the
smallest ``e`` and places the particles around its back-mapped point: used for the first frame
and whenever the tracker has lost the person.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from descriptor import _kernels as dk
from gpdm_jax.gp import predict

__all__ = ["VolumeObservation", "GPDMVolumeModel", "PAD_KEY", "HEADING_TERMS"]

HEADING_TERMS = ("nearest", "variance")


class VolumeObservation(NamedTuple):
    """One frame's surface voxels, ready to be re-binned for any rotation (a pytree).

    Attributes
    ----------
    keys : (capacity,) int32
        Sorted per-voxel keys ``bin * Q + fraction`` (:func:`descriptor._kernels.sorted_keys`),
        padding last as ``PAD_KEY``.
    n : () int32
        Number of real voxels (0: an empty hull).
    """

    keys: jax.Array
    n: jax.Array


#: Padding of :attr:`VolumeObservation.keys` (sorts after every real key).
PAD_KEY = 2**31 - 1


@dataclass(frozen=True)
class GPDMVolumeModel:
    """Static part of the model (hashable: compiled into the step).

    Parameters
    ----------
    nz, na, nr : int
        Descriptor bins.
    psi_offsets : tuple of float
        Azimuth candidates relative to the previous heading (radians).
    n_particles : int
        Particles drawn by ``reinit``.
    n_search : int
        Candidates over the whole circle for ``reinit``.
    heading_term : {"nearest", "variance"}
        The second term of the weight (see the module docstring).

    The arrays live in ``params`` (see :func:`make_params` in :mod:`tracker.tracking`):
    ``gpdm`` (GPDMPosterior), ``backmap`` (GPPosterior), ``train_V`` (training descriptors),
    ``nu``, ``w``, ``dyn_sigma`` and ``reinit_sigma`` (scalars).
    """

    nz: int
    na: int
    nr: int
    psi_offsets: tuple[float, ...]
    n_particles: int
    n_search: int = 32
    heading_term: str = "nearest"

    def __post_init__(self) -> None:
        if self.heading_term not in HEADING_TERMS:
            raise ValueError(f"heading_term must be one of {HEADING_TERMS}, got "
                             f"{self.heading_term!r}")

    # -- pieces ---------------------------------------------------------------------------------

    def rotated(self, observation: VolumeObservation, psis: jax.Array) -> jax.Array:
        """Descriptors of the volume turned by ``-psi`` for each candidate, ``(n_psi, D)``."""
        return dk.rotated_histograms_psi(observation.keys, observation.n, -psis,
                                         nz=self.nz, na=self.na, nr=self.nr)

    def candidates(self, params, observation, psis):
        """Back-mapped latent points ``(n_psi, d)`` and the heading term ``e (n_psi,)``."""
        V = self.rotated(observation, psis).astype(jnp.float64)
        x_psi = predict(params["backmap"], V)[0]
        if self.heading_term == "variance":
            e = predict(params["gpdm"].observation, x_psi)[1]
        else:
            train = params["train_V"]
            # ||a - b||^2 = |a|^2 - 2 a.b + |b|^2: one (n_psi, N) matrix product.
            d2 = (jnp.sum(V * V, axis=1)[:, None] - 2.0 * V @ train.T
                  + jnp.sum(train * train, axis=1)[None, :])
            e = jnp.maximum(jnp.min(d2, axis=1), 0.0)
        return x_psi, e

    # -- the TrackingModel protocol -----------------------------------------------------------

    def propagate(self, params, particles, key):
        mean = predict(params["gpdm"].dynamics, particles)[0].astype(particles.dtype)
        noise = jax.random.normal(key, particles.shape, particles.dtype)
        return mean + params["dyn_sigma"].astype(particles.dtype) * noise

    def log_likelihood(self, params, particles, observation, aux):
        psis = aux["heading"] + jnp.asarray(self.psi_offsets, aux["heading"].dtype)
        x_psi, e = self.candidates(params, observation, psis)
        x_psi = x_psi.astype(particles.dtype)
        d2 = jnp.sum((particles[:, None, :] - x_psi[None, :, :]) ** 2, axis=-1)  # (n_p, n_psi)
        ll = -d2 / params["nu"] - (e / params["w"])[None, :]
        ll = ll.astype(particles.dtype)
        # The candidate the whole cloud supports best gives the heading.
        best = jnp.argmax(jax.nn.logsumexp(ll, axis=0))
        new_aux = {
            "heading": _wrap(psis[best]).astype(aux["heading"].dtype),
            "backmap": x_psi[best].astype(aux["backmap"].dtype),
            "variance": e[best].astype(aux["variance"].dtype),
        }
        return jnp.max(ll, axis=1), new_aux

    def reinit(self, params, observation, aux, key):
        n = self.n_particles
        psis = jnp.arange(self.n_search, dtype=aux["heading"].dtype) * (
            2 * jnp.pi / self.n_search)
        x_psi, e = self.candidates(params, observation, psis)
        best = jnp.argmin(e)
        centre = x_psi[best].astype(aux["backmap"].dtype)
        noise = jax.random.normal(key, (n, centre.shape[0]), centre.dtype)
        particles = centre[None, :] + params["reinit_sigma"].astype(centre.dtype) * noise
        new_aux = dict(aux)
        new_aux.update(
            heading=psis[best].astype(aux["heading"].dtype),
            backmap=centre,
            variance=e[best].astype(aux["variance"].dtype),
        )
        return particles, new_aux


def _wrap(angle):
    """Radians into [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi
