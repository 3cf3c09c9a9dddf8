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

Back-mapping (``back_mapping``): the seed maps each turned descriptor to the latent space with
a GP (``"gp"``). volpose's default, ``"neighbours"``, reuses the ``(n_psi, N)`` squared
distances to the training descriptors that the ``"nearest"`` term needs anyway: ``x^psi`` is
the softmax-weighted mean of the training rows' latent points, weights
``exp(-(d2_j - d2_min) / max(t d2_min, f s2))`` with ``t = neighbour_temperature``, ``s2`` the
median squared distance between consecutive training descriptors (one training step) and
``f = neighbour_floor`` (augmentation bodies' rows carry the latent point of the frame they
copy). The floor widens the weights where one training step is large against ``d2_min`` (a
sparse training set); on the bench's 30 fps captures ``t d2_min`` is the larger of the two.
Soft neighbours need a dense training set: on the 60-frame toy of tests/tracker (12 degrees of
phase per frame) the heading lagged the turn with them (median error 4-71 degrees over seeds
and floors 0.5-4) and not with the GP (7-10), so the toy's tests use ``"gp"``. No GP is
evaluated per candidate, and a descriptor unlike any training one (a broad body, a noisy
hull) no longer lands wherever the GP's smooth interpolation puts it but among the latent
points of the volumes it resembles.
Measured on the captures of ``volpose bench accuracy`` (full settings; the same trained
models; a script not shipped), mean RMS joint-angle error per test subject, GP against soft
neighbours (with ``w_scale`` 1.0 in both): chicken tall/petite/broad 11.67/11.01/14.49 ->
11.14/10.83/11.80 degrees, salsa 17.85/18.15/19.89 (``w_scale`` 2.0) -> 16.24/17.47/17.01,
chicken at high noise 15.82 -> 13.68; one hard nearest neighbour: 11.23/11.10/11.96 and
16.07 (``w_scale`` 2.0). The GP's error on the broad subject was in the legs (tibia 28 degrees
against 18 for the nearest training pose). ``neighbour_temperature`` 0.1 and ``w_scale`` 1.0
were chosen on those same test captures (0.05/0.1/0.25 and 0.5/1/2/4 tried): there was no
held-out set, so the margin over the seed on new data is likely smaller.

The heading is the candidate that the weighted particle cloud supports best; it is carried to
the next frame (the filter's ``aux``) and is where the next frame's candidates are centred.

Front and back (``front_back=True``, volpose's default): a body seen from above looks much the
same turned by half a turn, and a window around the previous heading can never correct a
front-back mistake made at the first frame. So half of the candidates are centred on the
previous heading and half on the opposite one, and a two-state hidden Markov model on "which
side is right" (switching probability ``switch_prob`` per frame) accumulates the evidence of
both windows frame after frame. The evidence of a side is its best heading term,
``-min e / w`` over its window (not the particles' distance term, which favours whichever side
the particles have been following, right or wrong). The tracker turns round only when the
accumulated evidence says so, not on one ambiguous frame; the log-odds of the current side ride
in ``aux["side"]``. Measured once on the demo's chicken captures (a model with augmentation,
``TrackingParams(front_back=False)`` against the default, by a script not shipped): the mean
heading error of the two subjects whose tracking started turned round fell from 63-72 to 41-45
degrees. tests/tracker/test_tracking.py checks a wrong start is turned round.


With ``neighbour_pose`` the same soft-neighbour weights also average the training rows' pose
latents, and the chosen candidate's rides in ``aux["pose_z"]``: the tracker blends it with the
particles' pose (:attr:`tracker.tracking.TrackingParams.neighbour_pose_weight`).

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
from tracker._kernels import gp_mean, gp_variance, standard_normal

__all__ = ["VolumeObservation", "GPDMVolumeModel", "PAD_KEY", "HEADING_TERMS",
           "HEADING_SEARCHES", "BACK_MAPPINGS"]

HEADING_TERMS = ("nearest", "variance")
HEADING_SEARCHES = ("particles", "window")
BACK_MAPPINGS = ("neighbours", "gp")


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
    ``obs_var`` (:class:`tracker._kernels.VarianceGP` of the GPDM observation map, float64: the
    seed's variance term), ``dyn32`` and ``backmap32``
    (float32 :class:`tracker._kernels.MeanGP` of the dynamics and the back-mapping),
    ``train_V32`` (the back-mapping's training descriptors), ``nu``, ``w``, ``dyn_sigma``,
    ``reinit_sigma`` and ``psi_sigma`` (scalars).
    front_back : bool
        Two windows, around the heading and its opposite, and an HMM on the side (see the
        module docstring).
    switch_prob : float
        The HMM's switching probability per frame.
    back_mapping : {"neighbours", "gp"}
        How a turned descriptor becomes a latent point ``x^psi`` (see the module docstring).
    neighbour_temperature : float
        ``"neighbours"`` only: the width of the soft nearest-neighbour weights, relative to
        the nearest squared distance.
    projected : bool
        The distances to the training descriptors take their cross term in a principal
        subspace (``params`` then holds ``desc_mean``, ``desc_basis`` and ``train_C32``, and
        ``train_V32_sq`` is ``|V_j - mean|^2``); False: in the full descriptor.
    neighbour_pose : bool
        ``"neighbours"`` only: also average the training rows' pose latents (``params``:
        ``train_Z32``) with the soft-neighbour weights of each candidate, and carry the chosen
        candidate's in ``aux["pose_z"]`` (see :attr:`tracker.tracking.TrackingParams.
        neighbour_pose_weight`).
    """

    nz: int
    na: int
    nr: int
    psi_offsets: tuple[float, ...]
    n_particles: int
    n_search: int = 32
    heading_term: str = "nearest"
    heading_search: str = "window"
    front_back: bool = False
    switch_prob: float = 0.02
    back_mapping: str = "gp"
    neighbour_temperature: float = 0.1
    projected: bool = False
    neighbour_pose: bool = False

    def __post_init__(self) -> None:
        if self.back_mapping not in BACK_MAPPINGS:
            raise ValueError(f"back_mapping must be one of {BACK_MAPPINGS}, got "
                             f"{self.back_mapping!r}")
        if self.heading_term not in HEADING_TERMS:
            raise ValueError(f"heading_term must be one of {HEADING_TERMS}, got "
                             f"{self.heading_term!r}")
        if self.heading_search not in HEADING_SEARCHES:
            raise ValueError(f"heading_search must be one of {HEADING_SEARCHES}, got "
                             f"{self.heading_search!r}")
        if self.neighbour_pose and self.back_mapping != "neighbours":
            raise ValueError("neighbour_pose needs back_mapping='neighbours'")

    @property
    def per_particle(self) -> bool:
        return self.heading_search == "particles"

    def grid(self, dtype=jnp.float32) -> jax.Array:
        """The ``n_search`` headings of the whole-circle grid, radians in [0, 2 pi)."""
        return jnp.arange(self.n_search, dtype=dtype) * (2 * jnp.pi / self.n_search)

    # -- pieces ---------------------------------------------------------------------------------

    def rotated(self, observation: VolumeObservation, psis: jax.Array) -> jax.Array:
        """Descriptors of the volume turned by ``-psi`` for each candidate, ``(n_psi, D)``."""
        return dk.rotated_histograms_psi(observation.keys, observation.n, -psis,
                                         nz=self.nz, na=self.na, nr=self.nr)

    def rotated_grid(self, observation: VolumeObservation) -> jax.Array:
        """:meth:`rotated` at the ``n_search`` headings of :meth:`grid`, ``(n_search, D)``.

        When the grid has ``r`` headings per azimuth bin (``n_search = r na``), heading ``k``
        is ``b = k // r`` whole bins plus the fraction ``(k % r) / r`` of one: its descriptor
        is that fraction's, its azimuth bins moved by ``b`` (``V_k[a] = V_{k % r}[a + b]``).
        So only ``r`` rotations need the binary searches of the keys (2 instead of 32 for the
        default grid); the others are gathers. Otherwise every heading is rotated.
        """
        if self.n_search % self.na:
            return self.rotated(observation, self.grid())
        r = self.n_search // self.na
        base = self.rotated(observation, self.grid()[:r]).reshape(r, self.nz, self.na, self.nr)
        k = jnp.arange(self.n_search)
        shifted = (jnp.arange(self.na)[None, :] + (k // r)[:, None]) % self.na  # (n_search, na)
        out = jnp.take_along_axis(base[k % r], shifted[:, None, :, None], axis=2)
        return out.reshape(self.n_search, -1)

    def candidates(self, params, observation, psis, V=None):
        """Back-mapped latent points ``(n_psi, d)``, the heading term ``e (n_psi,)`` and, with
        ``neighbour_pose``, the neighbours' pose latents ``(n_psi, k)`` (else None). ``V``: the
        turned descriptors, if the caller has them (:meth:`rotated_grid`)."""
        V = (self.rotated(observation, psis) if V is None else V).astype(jnp.float32)
        d2 = nearest = z_psi = None
        if self.heading_term == "nearest" or self.back_mapping == "neighbours":
            if self.projected:
                # ||a - b||^2 = |a - mu|^2 + |b - mu|^2 - 2 (a - mu).(b - mu), the cross term
                # in the training descriptors' leading principal components (see
                # neighbour_dims in tracker.tracking.TrackingParams).
                Vc = V - params["desc_mean"][None, :]
                cross = (Vc @ params["desc_basis"]) @ params["train_C32"].T
                vv = jnp.sum(Vc * Vc, axis=1)
            else:
                # ||a - b||^2 = |a|^2 - 2 a.b + |b|^2: one (n_psi, N) matrix product.
                cross = V @ params["train_V32"].T
                vv = jnp.sum(V * V, axis=1)
            d2 = jnp.maximum(vv[:, None] - 2.0 * cross + params["train_V32_sq"][None, :], 0.0)
            nearest = jnp.min(d2, axis=1)
        if self.back_mapping == "neighbours":
            # Soft nearest neighbours: training rows within a few times the nearest squared
            # distance share the weight, so a volume between two training volumes lands
            # between their latent points, and a noisy one (every distance large) averages
            # more of them.
            scale = jnp.maximum(self.neighbour_temperature * nearest,
                                params["neighbour_floor"].astype(nearest.dtype))
            weights = jax.nn.softmax(-(d2 - nearest[:, None]) / scale[:, None], axis=1)
            x_psi = weights @ params["train_X32"]
            if self.neighbour_pose:
                z_psi = weights @ params["train_Z32"]
        else:
            x_psi = gp_mean(params["backmap32"], V)
        if self.heading_term == "variance":
            e = gp_variance(params["obs_var"], x_psi).astype(jnp.float32)
        else:
            e = nearest
        return x_psi, e, z_psi

    def _chosen(self, aux, z_psi, best):
        """``aux`` with the chosen candidate's neighbour pose latent, if the model keeps one."""
        if z_psi is not None:
            aux["pose_z"] = z_psi[best].astype(aux.get("pose_z", z_psi).dtype)
        return aux

    # -- the TrackingModel protocol -----------------------------------------------------------

    def propagate(self, params, particles, key):
        x = particles[:, :-1] if self.per_particle else particles
        # A split only where a second draw needs it (each threefry call is a loop of small
        # kernels on XLA:CPU).
        k_x, k_psi = jax.random.split(key) if self.per_particle else (key, None)
        mean = gp_mean(params["dyn32"], x).astype(particles.dtype)
        x = mean + params["dyn_sigma"].astype(particles.dtype) * standard_normal(
            k_x, x.shape, particles.dtype)
        if not self.per_particle:
            return x
        psi = particles[:, -1] + params["psi_sigma"].astype(particles.dtype) * standard_normal(
            k_psi, particles[:, -1].shape, particles.dtype)
        return jnp.concatenate([x, _wrap(psi)[:, None]], axis=1)

    def log_likelihood(self, params, particles, observation, aux):
        if self.per_particle:
            return self._ll_particles(params, particles, observation, aux)
        if self.front_back:
            return self._ll_front_back(params, particles, observation, aux)
        psis = aux["heading"] + jnp.asarray(self.psi_offsets, aux["heading"].dtype)
        x_psi, e, z_psi = self.candidates(params, observation, psis)
        x_psi = x_psi.astype(particles.dtype)
        d2 = jnp.sum((particles[:, None, :] - x_psi[None, :, :]) ** 2, axis=-1)  # (n_p, n_psi)
        ll = -d2 / params["nu"] - (e / params["w"])[None, :]
        ll = ll.astype(particles.dtype)
        # The candidate the whole cloud supports best gives the heading.
        best = jnp.argmax(jax.nn.logsumexp(ll, axis=0))
        new_aux = dict(aux)
        new_aux.update(
            heading=_wrap(psis[best]).astype(aux["heading"].dtype),
            backmap=x_psi[best].astype(aux["backmap"].dtype),
            variance=e[best].astype(aux["variance"].dtype),
        )
        return jnp.max(ll, axis=1), self._chosen(new_aux, z_psi, best)

    def _ll_front_back(self, params, particles, observation, aux):
        # Candidates around the previous heading (side A) and around its opposite (side B).
        h = aux["heading"]
        offsets = jnp.asarray(self.psi_offsets, h.dtype)
        m = offsets.shape[0]
        psis = jnp.concatenate([h + offsets, h + jnp.pi + offsets])
        x_psi, e, z_psi = self.candidates(params, observation, psis)
        x_psi = x_psi.astype(particles.dtype)
        d2 = jnp.sum((particles[:, None, :] - x_psi[None, :, :]) ** 2, axis=-1)  # (n_p, 2m)
        ll = (-d2 / params["nu"] - (e / params["w"])[None, :]).astype(particles.dtype)
        best_a, best_b = jnp.max(ll[:, :m], axis=1), jnp.max(ll[:, m:], axis=1)
        # A side's evidence is how well the volume turned to it looks like a training volume:
        # the heading term alone. (The particles' distance term would favour whichever side
        # they have been following, right or wrong.)
        score_a = -jnp.min(e[:m]) / params["w"]
        score_b = -jnp.min(e[m:]) / params["w"]
        # HMM forward step on the side: prior from the previous log-odds and the switching
        # probability, then this frame's evidence.
        odds = aux["side"].astype(particles.dtype)
        la, lb = jax.nn.log_sigmoid(odds), jax.nn.log_sigmoid(-odds)
        stay, move = jnp.log1p(-self.switch_prob), jnp.log(self.switch_prob)
        qa = jnp.logaddexp(stay + la, move + lb)
        qb = jnp.logaddexp(move + la, stay + lb)
        post = (qa + score_a) - (qb + score_b)
        post = jnp.where(jnp.isfinite(post), post, odds)
        turn = post < 0
        side_ll = jnp.where(turn, best_b, best_a)
        support = jax.nn.logsumexp(ll, axis=0)
        best = jnp.where(turn, m + jnp.argmax(support[m:]), jnp.argmax(support[:m]))
        new_aux = dict(aux)
        new_aux.update(
            heading=_wrap(psis[best]).astype(h.dtype),
            backmap=x_psi[best].astype(aux["backmap"].dtype),
            variance=e[best].astype(aux["variance"].dtype),
            side=jnp.abs(post).astype(aux["side"].dtype),
        )
        return side_ll, self._chosen(new_aux, z_psi, best)

    def _ll_particles(self, params, particles, observation, aux):
        # Every particle carries its own heading: the descriptor is turned to each of the
        # grid's headings once per frame, and each particle reads the grid cell of its heading.
        # Both front and back stay represented until the dynamics tell them apart.
        grid = self.grid(particles.dtype)
        x_grid, e_grid, z_grid = self.candidates(params, observation, grid,
                                                 self.rotated_grid(observation))
        x, psi = particles[:, :-1], particles[:, -1]
        step = 2 * jnp.pi / self.n_search
        cell = jnp.mod(jnp.round(psi / step).astype(jnp.int32), self.n_search)
        d2 = jnp.sum((x - x_grid[cell].astype(x.dtype)) ** 2, axis=-1)
        ll = (-d2 / params["nu"] - e_grid[cell] / params["w"]).astype(particles.dtype)
        # Heading: circular mean of the particles near the best one, weighted by likelihood.
        best = jnp.argmax(ll)
        near = jnp.abs(_wrap(psi - psi[best])) < jnp.pi / 2
        wts = jnp.where(near, jnp.exp(ll - ll[best]), 0.0)
        heading = jnp.arctan2(jnp.sum(wts * jnp.sin(psi)), jnp.sum(wts * jnp.cos(psi)))
        new_aux = dict(aux)
        new_aux.update(
            heading=heading.astype(aux["heading"].dtype),
            backmap=x_grid[cell[best]].astype(aux["backmap"].dtype),
            variance=e_grid[cell[best]].astype(aux["variance"].dtype),
        )
        return ll, self._chosen(new_aux, z_grid, cell[best])

    def reinit(self, params, observation, aux, key):
        n = self.n_particles
        psis = self.grid(aux["heading"].dtype)
        x_psi, e, z_psi = self.candidates(params, observation, psis,
                                          self.rotated_grid(observation))
        k_cell, k_x, k_jit = jax.random.split(key, 3)
        if self.per_particle:
            # Headings drawn in proportion to exp(-e / w): every plausible turn (typically the
            # true one and its front-back mirror) gets particles.
            cells = jax.random.categorical(k_cell, -e / params["w"], shape=(n,))
            best = jnp.argmin(e)
            jitter = (jax.random.uniform(k_jit, (n,), aux["heading"].dtype) - 0.5) * (
                2 * jnp.pi / self.n_search)
        else:
            best = jnp.argmin(e)
            cells = jnp.full((n,), best)
            jitter = jnp.zeros((n,), aux["heading"].dtype)
        centre = x_psi[cells].astype(aux["backmap"].dtype)
        noise = standard_normal(k_x, centre.shape, centre.dtype)
        particles = centre + params["reinit_sigma"].astype(centre.dtype) * noise
        if self.per_particle:
            particles = jnp.concatenate(
                [particles, _wrap(psis[cells] + jitter).astype(particles.dtype)[:, None]], axis=1)
        # The side's log-odds start from this frame alone: the best heading against its
        # opposite, by the heading term.
        opposite = jnp.mod(best + self.n_search // 2, self.n_search)
        odds = jnp.abs(e[opposite] - e[best]) / params["w"] if self.n_search % 2 == 0 else 0.0
        new_aux = dict(aux)
        new_aux.update(
            heading=_wrap(psis[best]).astype(aux["heading"].dtype),
            backmap=x_psi[best].astype(aux["backmap"].dtype),
            variance=e[best].astype(aux["variance"].dtype),
            side=jnp.asarray(odds).astype(aux["side"].dtype),
        )
        return particles, self._chosen(new_aux, z_psi, best)


def _wrap(angle):
    """Radians into [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi
