"""The GPDM tracking model of DESIGN.md section 7, as a :class:`tracker.filter.TrackingModel`.

Particles live in the GPDM latent space. Each frame's observation is the hull's surface voxels
prepared for rotation (:class:`VolumeObservation`: the descriptor's sorted per-voxel keys
``bin * Q + fraction`` of :mod:`descriptor._kernels`, padded, and their count). For each azimuth
candidate ``psi`` around the previous heading the descriptor turned by ``-psi`` (into the body
frame the model was trained in) is back-mapped to the latent space, ``x^psi``, and each particle is
weighted by the seed's eq. (4)::

    log w_p = max_psi [ -||x^psi - x_p||^2 / nu  -  sigma^2_V(x^psi) / w ]

The rotation, the back-mapping GP and the observation variance are vmapped over the candidates
and broadcast over the particles inside the filter's one jitted step. The heading is the
candidate that the weighted particle cloud supports best; it is carried to the next frame (the
filter's ``aux``) and is where the next frame's candidates are centred.

``reinit`` searches the whole circle (``n_search`` candidates) and places the particles around
the back-mapped point of the candidate with the smallest observation variance (the rotation under
which the volume looks most like the training data): used for the first frame and whenever the
tracker has lost the person.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from descriptor import _kernels as dk
from gpdm_jax.gp import predict

__all__ = ["VolumeObservation", "GPDMVolumeModel", "PAD_KEY"]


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

    The arrays live in ``params`` (see :func:`make_params` in :mod:`tracker.tracking`):
    ``gpdm`` (GPDMPosterior), ``backmap`` (GPPosterior), ``nu``, ``w``, ``dyn_sigma`` and
    ``reinit_sigma`` (scalars).
    """

    nz: int
    na: int
    nr: int
    psi_offsets: tuple[float, ...]
    n_particles: int
    n_search: int = 32

    # -- pieces ---------------------------------------------------------------------------------

    def rotated(self, observation: VolumeObservation, psis: jax.Array) -> jax.Array:
        """Descriptors of the volume turned by ``-psi`` for each candidate, ``(n_psi, D)``."""
        return dk.rotated_histograms_psi(observation.keys, observation.n, -psis,
                                         nz=self.nz, na=self.na, nr=self.nr)

    def candidates(self, params, observation, psis):
        """Back-mapped latent points ``(n_psi, d)`` and their observation variances ``(n_psi,)``."""
        V = self.rotated(observation, psis)
        x_psi = predict(params["backmap"], V)[0]
        var = predict(params["gpdm"].observation, x_psi)[1]
        return x_psi, var

    # -- the TrackingModel protocol -----------------------------------------------------------

    def propagate(self, params, particles, key):
        mean = predict(params["gpdm"].dynamics, particles)[0].astype(particles.dtype)
        noise = jax.random.normal(key, particles.shape, particles.dtype)
        return mean + params["dyn_sigma"].astype(particles.dtype) * noise

    def log_likelihood(self, params, particles, observation, aux):
        psis = aux["heading"] + jnp.asarray(self.psi_offsets, aux["heading"].dtype)
        x_psi, var = self.candidates(params, observation, psis)
        x_psi = x_psi.astype(particles.dtype)
        d2 = jnp.sum((particles[:, None, :] - x_psi[None, :, :]) ** 2, axis=-1)  # (n_p, n_psi)
        ll = -d2 / params["nu"] - (var / params["w"])[None, :]
        ll = ll.astype(particles.dtype)
        # The candidate the whole cloud supports best gives the heading.
        best = jnp.argmax(jax.nn.logsumexp(ll, axis=0))
        new_aux = {
            "heading": _wrap(psis[best]).astype(aux["heading"].dtype),
            "backmap": x_psi[best].astype(aux["backmap"].dtype),
            "variance": var[best].astype(aux["variance"].dtype),
        }
        return jnp.max(ll, axis=1), new_aux

    def reinit(self, params, observation, aux, key):
        n = self.n_particles
        psis = jnp.arange(self.n_search, dtype=aux["heading"].dtype) * (
            2 * jnp.pi / self.n_search)
        x_psi, var = self.candidates(params, observation, psis)
        best = jnp.argmin(var)
        centre = x_psi[best].astype(aux["backmap"].dtype)
        noise = jax.random.normal(key, (n, centre.shape[0]), centre.dtype)
        particles = centre[None, :] + params["reinit_sigma"].astype(centre.dtype) * noise
        new_aux = dict(aux)
        new_aux.update(
            heading=psis[best].astype(aux["heading"].dtype),
            backmap=centre,
            variance=var[best].astype(aux["variance"].dtype),
        )
        return particles, new_aux


def _wrap(angle):
    """Radians into [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi
