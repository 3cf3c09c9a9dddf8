"""The GPDM tracking model: particles in the latent space, weighted by the turned volume.

:class:`GPDMVolumeModel` is the :class:`tracker.filter.TrackingModel` the tracker's particle
filter runs. Each frame's observation is the hull's surface voxels prepared for rotation
(:class:`VolumeObservation`). For each heading candidate ``psi`` the descriptor turned by
``-psi`` into the body frame the model was trained in, ``V^psi``, is back-mapped to a latent
point ``x^psi``, and each particle ``x_p`` is weighted by::

    log w_p = max_psi [ -||x^psi - x_p||^2 / nu  -  e(psi) / w ]

Rotation, back-mapping and the heading term ``e`` are vmapped over the candidates inside the
filter's one jitted step. ``e`` (:attr:`TrackingParams.heading_term`) is the squared distance
of ``V^psi`` to the nearest training descriptor (``"nearest"``), or the seed method's GPDM
observation variance at ``x^psi`` (``"variance"``), which is low near every training point
whatever the turn and so confuses front and back.

Back-mapping (:attr:`TrackingParams.back_mapping`): the seed method's GP (``"gp"``), or the
soft nearest training descriptors (``"neighbours"``): ``x^psi`` is the softmax-weighted mean
of the training rows' latent points, with weights ``exp(-(d2_j - d2_min) / max(t d2_min, f
s2))`` (``t`` the temperature, ``s2`` the squared descriptor distance of one training step,
``f`` the floor). It reuses the distances the ``"nearest"`` term needs, evaluates no GP per
candidate, and a volume unlike any training one lands among the latent points of the volumes
it resembles. Augmentation bodies' rows carry the latent point of the frame they copy. The
chosen candidate's neighbours also give the pose its neighbour part
(:attr:`TrackingParams.neighbour_pose_fit`): a weighted local linear regression of the rows'
pose latents on their descriptors, evaluated at ``V^psi`` (default), or the soft weights' mean.

Front and back (:attr:`TrackingParams.front_back`): a body seen from above looks alike turned
by half a turn, and a window around the previous heading could never undo a front-back
mistake. So half of the candidates are centred on the previous heading and half on its
opposite, and a two-state hidden Markov model on which side is right accumulates each side's
evidence (its best heading term) frame after frame; the tracker turns round only when the
accumulated evidence says so. The log-odds ride in the filter's ``aux["side"]``. With
:attr:`TrackingParams.side_rows` ``"nearest_body"`` a side's evidence is its best heading term
against the rows of one training body: of the training capture's own body and each
augmentation body (each in its clothes), the one whose nearest row has been nearest to the
performer, summed over the frames so far (``aux["bodies"]``). A body in other clothes than the
performer's can resemble the performer turned round more than the right way round; the
nearest body is the one whose asymmetries are most like the performer's. A
:class:`GuidedObservation` carries a heading settled over the whole take
(:mod:`tracker.sides`): its candidates are centred on it, on its side alone, and ``reinit``
searches the half circle around it.

``reinit`` searches the whole circle (``n_search`` headings), takes the heading with the
smallest ``e`` (with ``"nearest_body"``: against that body's rows) and places the particles
around its back-mapped point: for the first frame and whenever the tracker has lost the
person.

:meth:`GPDMVolumeModel.from_model` builds the model and its arrays from a trained model file
(:mod:`tracker.model_arrays`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from descriptor import _kernels as dk
from tracker._kernels import gp_mean, gp_variance, local_linear, standard_normal
from tracker.params import TrackingParams

if TYPE_CHECKING:
    from descriptor.cylindrical import Descriptor
    from gpdm_jax.model import Model

__all__ = ["VolumeObservation", "GuidedObservation", "GPDMVolumeModel", "PAD_KEY",
           "observation_from_descriptor", "stack_observations", "body_runs"]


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


class GuidedObservation(NamedTuple):
    """A frame's :class:`VolumeObservation` with the heading it is to be tracked around (a
    pytree): the second pass of :attr:`TrackingParams.settle_sides`.

    Attributes
    ----------
    keys : (capacity,) int32
    n : () int32
        As :class:`VolumeObservation`'s.
    guide : () float32
        Radians about +z: the heading candidates are centred on it (one side only), and a
        re-initialisation searches the half circle around it.
    """

    keys: jax.Array
    n: jax.Array
    guide: jax.Array


def _guide(observation):
    """The observation's guide heading, or None (a plain :class:`VolumeObservation`)."""
    return getattr(observation, "guide", None)


def observation_from_descriptor(descriptor: Descriptor, capacity: int | None = None
                                ) -> VolumeObservation:
    """The tracker's observation of one frame.

    Parameters
    ----------
    descriptor : descriptor.Descriptor
        From :func:`descriptor.describe`.
    capacity : int, optional
        Pad the keys to this many voxels, so that frames stack into one array (a descriptor
        padded to more is kept as it is: :func:`stack_observations` pads the others to it).
    """
    keys, n = descriptor.rotation_data()
    keys = jnp.asarray(keys, jnp.int32)
    if capacity is not None and capacity > keys.shape[0]:
        keys = _pad_keys(keys, capacity)
    return VolumeObservation(keys, jnp.asarray(n, jnp.int32))


def _pad_keys(keys: jax.Array, size: int) -> jax.Array:
    return jnp.pad(keys, (0, size - keys.shape[0]), constant_values=PAD_KEY)


def stack_observations(observations: list[VolumeObservation]) -> VolumeObservation:
    """Frames ``[obs_t]`` -> one observation with a leading ``(n_frames,)`` axis (padded)."""
    if not observations:
        raise ValueError("stack_observations: give at least one frame")
    cap = max(int(o.keys.shape[0]) for o in observations)
    return VolumeObservation(jnp.stack([_pad_keys(o.keys, cap) for o in observations]),
                             jnp.stack([jnp.asarray(o.n, jnp.int32) for o in observations]))


@dataclass(frozen=True, eq=False)
class GPDMVolumeModel:
    """The static part of the tracking model (hashable: compiled into the filter's step).

    Parameters
    ----------
    bins : (int, int, int)
        Descriptor bins ``(nz, na, nr)`` of the model.
    params : TrackingParams
        The tracker's settings; this class reads the heading, back-mapping and HMM ones.
    body_runs : tuple of (body, start, stop)
        The training rows' bodies (:func:`tracker.model_arrays.row_bodies`) as runs of
        consecutive rows ``start:stop`` showing body ``body`` (``0, 1, ...``, each with some
        rows), for :attr:`TrackingParams.side_rows` ``"nearest_body"``; empty (the default) or
        a single body: every row is one body's, and the front-back evidence is every row's.
        Static, so that each body's nearest row is a minimum over contiguous slices.

    The arrays live in the filter's ``params`` dict (:func:`tracker.model_arrays.model_arrays`):
    ``obs_var`` (:class:`tracker._kernels.VarianceGP`, float64: the seed's variance term),
    ``dyn32`` and ``backmap32`` (float32 :class:`tracker._kernels.MeanGP` of the dynamics and
    the back-mapping), ``train_V32`` / ``train_V32_sq`` (the back-mapping's training
    descriptors and their squared norms), ``train_X32`` (their latent points), ``train_Z32``
    (their pose latents, with :attr:`TrackingParams.neighbour_pose`), and the scalars ``nu``,
    ``w``, ``neighbour_floor``, ``dyn_sigma``, ``reinit_sigma``.
    """

    bins: tuple[int, int, int]
    params: TrackingParams = TrackingParams()
    body_runs: tuple[tuple[int, int, int], ...] = ()

    def __post_init__(self) -> None:
        if len(self.bins) != 3 or min(self.bins) < 1:
            raise ValueError(f"GPDMVolumeModel: bins must be three counts >= 1, got {self.bins}")
        object.__setattr__(self, "bins", tuple(int(b) for b in self.bins))
        if not isinstance(self.params, TrackingParams):
            raise TypeError("GPDMVolumeModel: params must be a TrackingParams")
        runs = tuple((int(g), int(a), int(b)) for g, a, b in self.body_runs)
        bodies = sorted({g for g, _, _ in runs})
        if bodies != list(range(len(bodies))) or any(b <= a for _, a, b in runs) or any(
                r[2] != q[1] for r, q in zip(runs, runs[1:], strict=False)) or (
                runs and runs[0][1] != 0):
            raise ValueError("GPDMVolumeModel: body_runs must be consecutive (body, start, stop) "
                             f"runs from row 0 with bodies numbered 0, 1, ...; got {runs}")
        object.__setattr__(self, "body_runs", runs)

    @property
    def n_bodies(self) -> int:
        """Number of training bodies the rows show (:attr:`body_runs`; at least 1)."""
        return max(1, len({g for g, _, _ in self.body_runs}))

    @property
    def by_body(self) -> bool:
        """Whether the front-back evidence is the nearest body's rows' (``side_rows=
        "nearest_body"`` with more than one body; with one, it is every row's anyway)."""
        return self.params.side_by_body and self.n_bodies > 1

    def _static_key(self) -> tuple:
        """What the compiled step depends on: the bins and the settings this class reads.
        Settings that only scale the arrays (``nu_scale``, noise levels...) are left out, so
        trackers that differ in them share one compiled program."""
        p = self.params
        return (self.bins, p.n_particles, p.psi_offsets(), p.n_search, p.heading_term,
                p.front_back, p.switch_prob, self.body_runs if self.by_body else (),
                p.back_mapping,
                p.neighbour_temperature,
                p.neighbour_pose, p.neighbour_pose_fit, p.local_linear_k, p.local_linear_ridge)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GPDMVolumeModel) and self._static_key() == other._static_key()

    def __hash__(self) -> int:
        return hash(self._static_key())

    @classmethod
    def from_model(cls, model: Model, params: TrackingParams | None = None, *,
                   probes=None) -> tuple[GPDMVolumeModel, dict]:
        """The tracking model of a trained model file and its arrays (the filter's params).

        ``probes``: where the GP means are fitted (:func:`tracker.model_arrays.gp_probes`),
        if the caller has them.
        """
        from tracker.model_arrays import model_arrays, row_bodies
        from tracker.settings import settings_of

        params = TrackingParams() if params is None else params
        runs = body_runs(row_bodies(model)) if params.side_by_body else ()
        vm = cls(settings_of(model).descriptor.bins, params, runs)
        return vm, model_arrays(model, params, probes=probes)

    @property
    def nz(self) -> int:
        return self.bins[0]

    @property
    def na(self) -> int:
        return self.bins[1]

    @property
    def nr(self) -> int:
        return self.bins[2]

    @property
    def n_particles(self) -> int:
        return self.params.n_particles

    @property
    def n_search(self) -> int:
        return self.params.n_search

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
        ``neighbour_pose``, what the chosen candidate's pose latent is made from (else None):
        the neighbours' weighted pose latents ``(n_psi, k)`` (``neighbour_pose_fit="mean"``)
        or the turned descriptors and their squared distances to the training rows
        (``"local_linear"``: :meth:`_chosen` fits the chosen one alone), and with
        :attr:`by_body` the squared distances to every training row ``(n_psi, N)`` (else
        None) for :func:`_nearest_body`. ``V``: the turned descriptors,
        if the caller has them (:meth:`rotated_grid`)."""
        V = (self.rotated(observation, psis) if V is None else V).astype(jnp.float32)
        d2 = nearest = z_psi = None
        p = self.params
        if p.heading_term == "nearest" or p.back_mapping == "neighbours":
            d2 = _row_distances(params, V)
            nearest = jnp.min(d2, axis=1)
        if p.back_mapping == "neighbours":
            # Soft nearest neighbours: training rows within a few times the nearest squared
            # distance share the weight, so a volume between two training volumes lands
            # between their latent points, and a noisy one (every distance large) averages
            # more of them.
            scale = jnp.maximum(p.neighbour_temperature * nearest,
                                params["neighbour_floor"].astype(nearest.dtype))
            weights = jax.nn.softmax(-(d2 - nearest[:, None]) / scale[:, None], axis=1)
            x_psi = weights @ params["train_X32"]
            if p.neighbour_pose:
                z_psi = ((V, d2) if p.neighbour_pose_fit == "local_linear"
                         else weights @ params["train_Z32"])
        else:
            x_psi = gp_mean(params["backmap32"], V)
        if p.heading_term == "variance":
            e = gp_variance(params["obs_var"], x_psi).astype(jnp.float32)
        else:
            e = nearest
        return x_psi, e, z_psi, (d2 if self.by_body else None)

    def _chosen(self, params, aux, z_psi, best):
        """``aux`` with the chosen candidate's neighbour pose latent, if the model keeps one
        (``z_psi`` from :meth:`candidates`)."""
        if z_psi is None:
            return aux
        p = self.params
        if p.neighbour_pose_fit == "local_linear":
            V, d2 = z_psi
            z = local_linear(V[best], d2[best], params["train_V32"], params["train_Z32"],
                             min(p.local_linear_k, params["train_V32"].shape[0]),
                             p.local_linear_ridge)
        else:
            z = z_psi[best]
        aux["pose_z"] = z.astype(aux["pose_z"].dtype if "pose_z" in aux else jnp.float32)
        return aux

    # -- the TrackingModel protocol -----------------------------------------------------------

    def propagate(self, params, particles, key):
        mean = gp_mean(params["dyn32"], particles).astype(particles.dtype)
        return mean + params["dyn_sigma"].astype(particles.dtype) * standard_normal(
            key, particles.shape, particles.dtype)

    def log_likelihood(self, params, particles, observation, aux):
        if self.params.front_back:
            return self._ll_front_back(params, particles, observation, aux)
        g = _guide(observation)
        centre = aux["heading"] if g is None else g.astype(aux["heading"].dtype)
        psis = centre + jnp.asarray(self.params.psi_offsets(), aux["heading"].dtype)
        x_psi, e, z_psi, _ = self.candidates(params, observation, psis)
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
        return jnp.max(ll, axis=1), self._chosen(params, new_aux, z_psi, best)

    def _ll_front_back(self, params, particles, observation, aux):
        # Candidates around the previous heading (side A) and around its opposite (side B);
        # with a guide, around it, and side A is taken whatever the evidence.
        g = _guide(observation)
        h = aux["heading"] if g is None else g.astype(aux["heading"].dtype)
        offsets = jnp.asarray(self.params.psi_offsets(), h.dtype)
        m = offsets.shape[0]
        psis = jnp.concatenate([h + offsets, h + jnp.pi + offsets])
        x_psi, e, z_psi, rows_d2 = self.candidates(params, observation, psis)
        x_psi = x_psi.astype(particles.dtype)
        d2 = jnp.sum((particles[:, None, :] - x_psi[None, :, :]) ** 2, axis=-1)  # (n_p, 2m)
        ll = (-d2 / params["nu"] - (e / params["w"])[None, :]).astype(particles.dtype)
        best_a, best_b = jnp.max(ll[:, :m], axis=1), jnp.max(ll[:, m:], axis=1)
        # A side's evidence is how well the volume turned to it looks like a training volume:
        # the heading term alone. (The particles' distance term would favour whichever side
        # they have been following, right or wrong.) With side_rows="nearest_body", only the
        # rows of the body nearest the performer so far count: a body in other clothes can
        # look more like the performer turned round.
        new_aux = dict(aux)
        e_side = e
        if rows_d2 is not None:
            e_side, new_aux["bodies"] = _nearest_body(aux["bodies"], rows_d2,
                                                      self.body_runs)
        score_a = -jnp.min(e_side[:m]) / params["w"]
        score_b = -jnp.min(e_side[m:]) / params["w"]
        # HMM forward step on the side: prior from the previous log-odds and the switching
        # probability, then this frame's evidence.
        odds = aux["side"].astype(particles.dtype)
        la, lb = jax.nn.log_sigmoid(odds), jax.nn.log_sigmoid(-odds)
        switch = self.params.switch_prob
        stay, move = jnp.log1p(-switch), jnp.log(switch)
        qa = jnp.logaddexp(stay + la, move + lb)
        qb = jnp.logaddexp(move + la, stay + lb)
        post = (qa + score_a) - (qb + score_b)
        post = jnp.where(jnp.isfinite(post), post, odds)
        turn = (post < 0) if g is None else jnp.zeros((), bool)
        side_ll = jnp.where(turn, best_b, best_a)
        support = jax.nn.logsumexp(ll, axis=0)
        best = jnp.where(turn, m + jnp.argmax(support[m:]), jnp.argmax(support[:m]))
        new_aux.update(
            heading=_wrap(psis[best]).astype(h.dtype),
            backmap=x_psi[best].astype(aux["backmap"].dtype),
            variance=e[best].astype(aux["variance"].dtype),
            side=jnp.abs(post).astype(aux["side"].dtype),
        )
        return side_ll, self._chosen(params, new_aux, z_psi, best)

    def side_distances(self, params, observation, centre):
        """Both sides' nearest squared distances to each training body's rows ``(2, G)``: side
        0 over the candidates around ``centre`` (radians), side 1 around ``centre + pi``, as
        a frame's side evidence is weighed (with :attr:`by_body` a body per column, else one
        column: every row). For :attr:`TrackingParams.settle_by` ``"evidence"``."""
        offsets = jnp.asarray(self.params.psi_offsets(), jnp.float32)
        m = offsets.shape[0]
        c = jnp.asarray(centre, jnp.float32)
        V = self.rotated(observation, jnp.concatenate([c + offsets, c + jnp.pi + offsets]))
        d2 = _row_distances(params, V.astype(jnp.float32))  # (2m, N)
        per = (_per_body(d2, self.body_runs, self.n_bodies) if self.by_body
               else jnp.min(d2, axis=1, keepdims=True))
        return jnp.stack([jnp.min(per[:m], axis=0), jnp.min(per[m:], axis=0)])

    def reinit(self, params, observation, aux, key):
        n = self.n_particles
        psis = self.grid(aux["heading"].dtype)
        x_psi, e, z_psi, rows_d2 = self.candidates(params, observation, psis,
                                                   self.rotated_grid(observation))
        e_side = e
        if rows_d2 is not None:
            # The heading (and so the side) against the nearest body's rows, as the side's
            # evidence is weighed; this frame is added to the bodies' totals by the weighing
            # that follows a re-initialisation, not here.
            e_side, _ = _nearest_body(aux["bodies"], rows_d2, self.body_runs)
        g = _guide(observation)
        # With a guide, only the half circle around it.
        allowed = e_side if g is None else jnp.where(
            jnp.cos(psis - g.astype(psis.dtype)) >= 0, e_side, jnp.inf)
        best = jnp.argmin(allowed)
        centre = jnp.broadcast_to(x_psi[best].astype(aux["backmap"].dtype),
                                  (n, x_psi.shape[1]))
        # The second of three keys, as the draws have always been made (same numbers).
        k_x = jax.random.split(key, 3)[1]
        noise = standard_normal(k_x, centre.shape, centre.dtype)
        particles = centre + params["reinit_sigma"].astype(centre.dtype) * noise
        # The side's log-odds start from this frame alone: the best heading against its
        # opposite, by the heading term.
        opposite = jnp.mod(best + self.n_search // 2, self.n_search)
        odds = (jnp.abs(e_side[opposite] - e_side[best]) / params["w"]
                if self.n_search % 2 == 0 else 0.0)
        new_aux = dict(aux)
        new_aux.update(
            heading=_wrap(psis[best]).astype(aux["heading"].dtype),
            backmap=x_psi[best].astype(aux["backmap"].dtype),
            variance=e[best].astype(aux["variance"].dtype),
            side=jnp.asarray(odds).astype(aux["side"].dtype),
        )
        return particles, self._chosen(params, new_aux, z_psi, best)


def body_runs(row_body) -> tuple[tuple[int, int, int], ...]:
    """Each row's body ``(N,)`` -> runs ``(body, start, stop)`` of consecutive rows, the
    bodies renumbered ``0, 1, ...`` in order of first appearance (:attr:`GPDMVolumeModel.
    body_runs`)."""
    b = np.asarray(row_body).ravel()
    if b.size == 0:
        return ()
    starts = np.r_[0, np.flatnonzero(b[1:] != b[:-1]) + 1]
    stops = np.r_[starts[1:], b.size]
    ids: dict[int, int] = {}
    return tuple((ids.setdefault(int(b[a]), len(ids)), int(a), int(z))
                 for a, z in zip(starts, stops, strict=True))


def _nearest_body(totals, d2, runs):
    """The candidates' squared distances to the nearest body's rows ``(n_psi,)`` and the
    bodies' running totals with this frame added ``(G,)``.

    ``totals``: each body's nearest squared distance summed over the frames so far;
    ``d2``: this frame's candidates' squared distances to every row ``(n_psi, N)``;
    ``runs``: static ``(body, start, stop)`` row runs (:attr:`GPDMVolumeModel.body_runs`).
    A body's distance this frame is its best over the candidates of both sides, so the choice
    of body does not lean to either side. One pass over ``d2``: each run's nearest row per
    candidate, then each body's nearest over its runs.
    """
    per = _per_body(d2, runs, totals.shape[0])
    totals = totals + jnp.min(per, axis=0).astype(totals.dtype)
    return jnp.take(per, jnp.argmin(totals), axis=1), totals


def _row_distances(params, V):
    """Squared distances ``(n, N)`` of descriptors ``(n, D)`` (float32) to the training rows:
    ``||a - b||^2 = |a|^2 - 2 a.b + |b|^2``, one matrix product, clipped at 0."""
    cross = V @ params["train_V32"].T
    vv = jnp.sum(V * V, axis=1)
    return jnp.maximum(vv[:, None] - 2.0 * cross + params["train_V32_sq"][None, :], 0.0)


def _per_body(d2, runs, n_bodies: int):
    """Each body's nearest squared distance ``(n_psi, G)`` from the distances to every row
    ``(n_psi, N)``: each run's nearest row, then each body's nearest over its runs."""
    cols = [jnp.min(d2[:, a:b], axis=1) for _, a, b in runs]
    return jnp.stack([functools.reduce(jnp.minimum, [c for c, r in zip(cols, runs, strict=True)
                                                     if r[0] == g])
                      for g in range(n_bodies)], axis=1)


def _wrap(angle):
    """Radians into [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi
