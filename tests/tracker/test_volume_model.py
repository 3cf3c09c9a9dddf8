"""The GPDM tracking model (tracker/volume_model.py) on a tiny learned model.

The model is fitted (``gpdm_jax.model.fit_model``, few iterations) on a toy performer: a point
cloud (torso, two arms, two legs and a belly that breaks the front/back symmetry) whose limbs
move with one phase, so the descriptor is a one-to-one function of the phase and the true pose
(40 channels, smooth in the phase) is known for every frame. Each piece is checked against a
plain numpy computation of the same formula: the rotated descriptors against
:func:`descriptor.rotate`, the weights against eq. (4) evaluated with the model's own GPs one
candidate at a time, ``model_arrays`` against the latent steps it is defined by, and
``reinit``'s heading against the turn the volume was given. ``toy_model`` is cached so that the
tracking tests (tests/tracker/test_tracking.py) reuse the same fit.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from descriptor.cylindrical import DescriptorParams, describe, rotate
from descriptor.sequence import MIN_SURFACE_VOXELS, usable
from gpdm_jax.gp import predict
from gpdm_jax.poses import PosePCA
from tracker.model_arrays import model_arrays
from tracker.params import TrackingParams
from tracker.tracking import VolumeTracker
from tracker.volume_model import (
    PAD_KEY,
    GPDMVolumeModel,
    VolumeObservation,
    observation_from_descriptor,
    stack_observations,
)

#: Frames per cycle of the toy's motion; the training take is two cycles.
PERIOD = 30
N_TRAIN = 60
TRAIN_PHASES = 2 * np.pi * np.arange(N_TRAIN) / PERIOD
DPARAMS = DescriptorParams(5, 16, 2, capacity=8192)
#: Settings small enough for the test budget; the window search around the previous heading
#: (the references below work out that computation). The weight widths are pinned to values
#: that suit this toy's latent space (the defaults were tuned on simulated dances, whose
#: latent steps and descriptor distances differ), and the back-mapping is the GP: the toy's 60
#: training frames (12 degrees of phase apart) are too sparse for the default soft
#: neighbours, with which the heading lagged the turn (median error 4-71 degrees over seeds
#: and neighbour_floor 0.5-4, against 7-10 with the GP; measured). Their formula is checked in
#: test_log_likelihood_is_eq4, and the demo's tests track with them. The GP means are exact
#: (``gp_tolerance=None``), as they were when the toy's figures in these tests were measured;
#: the subsets are tested in test_kernels.py, and the demo's and bench's tests track with them.
#: One pass per sequence, not smoothed (``settle_sides=False``, ``smooth_window=0``, whatever
#: the defaults): these tests measure the filter itself, as the live step runs it; the second
#: pass is tested in tests/tracker/test_sides.py, the smoothing in test_smoothing.py.
PARAMS = TrackingParams(n_particles=64, n_psi=16, n_search=16, nu_scale=1.0, w_scale=1.0,
                        dynamics_noise=0.5, back_mapping="gp", gp_tolerance=None,
                        settle_sides=False, smooth_window=0)

_U = np.random.default_rng(0)
_U_TORSO, _U_ARMS, _U_LEGS, _U_BELLY = (_U.random((1600, 2)), _U.random((2, 500)),
                                        _U.random((2, 500)), _U.random((600, 3)))


def toy_body(phase: float, psi: float = 0.0, *, noise: float = 0.0,
             rng: np.random.Generator | None = None) -> np.ndarray:
    """(n, 3) surface points of the toy performer at ``phase``, turned by ``psi`` about +z.

    ``noise`` jitters every point (metres) with ``rng``.
    """
    th = 2 * np.pi * _U_TORSO[:, 0]
    parts = [np.stack([0.15 * np.cos(th), 0.15 * np.sin(th), 0.9 + 0.6 * _U_TORSO[:, 1]], 1)]
    # Arm 0 swings forward and back, arm 1 lifts sideways, the legs swing out of phase: the
    # shape differs at every phase (no two phases give the same descriptor).
    limbs = ((1.0, 0.9 * np.sin(phase), 0.5 * np.sin(phase + 1.0)),
             (-1.0, 0.7 + 0.6 * np.cos(phase), 0.4 * np.cos(phase)))
    for side, (sgn, arm, leg) in enumerate(limbs):
        s = 0.6 * _U_ARMS[side]
        forward = s * np.sin(arm) if side == 0 else np.zeros_like(s)
        sideways = np.zeros_like(s) if side == 0 else sgn * s * np.sin(arm)
        parts.append(np.stack([forward, 0.22 * sgn + sideways, 1.45 - s * np.cos(arm)], 1))
        s = 0.9 * _U_LEGS[side]
        parts.append(np.stack([s * np.sin(leg), np.full_like(s, 0.1 * sgn),
                               0.9 - s * np.cos(leg)], 1))
    parts.append(np.stack([0.18 + 0.15 * _U_BELLY[:, 0], -0.1 + 0.2 * _U_BELLY[:, 1],
                           1.0 + 0.3 * _U_BELLY[:, 2]], 1))
    p = np.concatenate(parts)
    if noise > 0:
        p = p + rng.normal(scale=noise, size=p.shape)
    c, s = math.cos(psi), math.sin(psi)
    return p @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T + [1.0, 0.5, 0.0]


def toy_pose(phase) -> np.ndarray:
    """(..., 40) joint angles (radians) of the toy at ``phase``."""
    k = np.arange(40)
    return 0.5 * np.sin(np.asarray(phase, np.float64)[..., None] + 0.3 * k) * (1 + 0.02 * k)


def toy_descriptor(phase: float, psi: float = 0.0, **kw):
    return describe(toy_body(phase, psi, **kw), DPARAMS)


@functools.lru_cache(maxsize=1)
def toy_model():
    """The model fitted on two cycles of the toy facing +x (cached: fitting compiles)."""
    from gpdm_jax.model import fit_model

    phases = TRAIN_PHASES
    V = np.stack([toy_descriptor(p).features for p in phases])
    meta = {"descriptor": {"nz": DPARAMS.nz, "na": DPARAMS.na, "nr": DPARAMS.nr}}
    return fit_model([V], [toy_pose(phases)], latent_dim=3, max_iters=150, gp_max_iters=150,
                     seed=0, metadata=meta, progress=False)


@functools.lru_cache(maxsize=1)
def toy_tracker() -> VolumeTracker:
    return VolumeTracker(toy_model(), PARAMS)


def toy_observations(phases, psis, **kw) -> tuple[VolumeObservation, np.ndarray]:
    """Stacked observations and validity of the toy at ``phases`` turned by ``psis``."""
    descs = [toy_descriptor(p, s, **kw) for p, s in zip(phases, psis, strict=True)]
    return (stack_observations([observation_from_descriptor(d) for d in descs]),
            np.array([usable(d) for d in descs]))


def angle_error(a, b) -> np.ndarray:
    """|a - b| wrapped into [0, pi]."""
    return np.abs(np.angle(np.exp(1j * (np.asarray(a, np.float64) - np.asarray(b)))))


# ---------------------------------------------------------------------------------------------


def test_model_arrays_finite_positive():
    model = toy_model()
    p = model_arrays(model, PARAMS)
    for name in ("nu", "w", "dyn_sigma", "reinit_sigma"):
        v = float(p[name])
        assert math.isfinite(v) and v > 0, (name, v)
    # nu = 2 * mean squared latent step (one training sequence: no boundary to skip).
    X = np.asarray(model.gpdm.latent)
    s2 = np.mean(np.sum(np.diff(X, axis=0) ** 2, axis=1))
    assert float(p["nu"]) == pytest.approx(2 * PARAMS.nu_scale * s2, rel=1e-9)
    q = X.shape[1]
    assert float(p["dyn_sigma"]) == pytest.approx(PARAMS.dynamics_noise * math.sqrt(s2 / q))
    assert float(p["reinit_sigma"]) == pytest.approx(PARAMS.reinit_noise * math.sqrt(s2 / q))


def test_backmap_targets_are_the_training_latents():
    """The soft-neighbour back-mapping's latent points: the back-mapping GP's own targets, the
    latent point of each training frame (rows beyond the frames, as augmentation adds them,
    carry the point of the frame they copy)."""
    from gpdm_jax.gp import make_posterior
    from tracker.model_arrays import backmap_targets

    model = toy_model()
    X = np.asarray(model.gpdm.latent)
    np.testing.assert_allclose(backmap_targets(model.backmap), X, atol=1e-8)
    V = np.asarray(model.backmap.X)
    index = np.arange(0, len(X), 3)
    extra = 1.2 * V[index] + 0.01
    post = make_posterior(model.backmap.kernel, model.backmap.params,
                          np.concatenate([V, extra]), np.concatenate([X, X[index]]),
                          y_mean=X.mean(axis=0))
    got = backmap_targets(post)
    np.testing.assert_allclose(got, np.concatenate([X, X[index]]), atol=1e-6)
    p = model_arrays(model, PARAMS)
    np.testing.assert_allclose(np.asarray(p["train_X32"]), X, atol=1e-5)


def test_observation_of_descriptor_and_padding():
    d = toy_descriptor(0.3, 0.7)
    obs = observation_from_descriptor(d)
    assert usable(d) and int(obs.n) == d.n_surface and obs.keys.dtype == jnp.int32
    keys = np.asarray(obs.keys)
    assert np.all(np.diff(keys.astype(np.int64)) >= 0) and np.all(keys[d.n_surface:] == PAD_KEY)
    padded = observation_from_descriptor(d, capacity=keys.shape[0] + 100)
    assert padded.keys.shape == (keys.shape[0] + 100,)
    vm = toy_tracker().filter.model
    psis = jnp.asarray([0.0, 0.4, -2.0])
    np.testing.assert_array_equal(np.asarray(vm.rotated(padded, psis)),
                                  np.asarray(vm.rotated(obs, psis)))
    stacked = stack_observations([obs, padded])
    assert stacked.keys.shape == (2, keys.shape[0] + 100) and stacked.n.shape == (2,)
    # Nobody in the box, or too few voxels: no estimate.
    nobody = describe(np.zeros((0, 3)), DPARAMS)
    assert not usable(nobody) and int(observation_from_descriptor(nobody).n) == 0
    few = describe(toy_body(0.0)[: MIN_SURFACE_VOXELS - 1], DPARAMS)
    assert not usable(few)


def test_rotated_is_the_descriptor_turned_back():
    d = toy_descriptor(1.1, 0.5)
    obs = observation_from_descriptor(d)
    vm = toy_tracker().filter.model
    bins = 2 * np.pi / DPARAMS.na
    whole = np.array([0.0, bins, -3 * bins, 7 * bins])
    np.testing.assert_array_equal(np.asarray(vm.rotated(obs, jnp.asarray(whole))),
                                  rotate(d, -whole))
    # Between bins the device splits the angle in float32: at most a voxel or two per bin move.
    any_psi = np.array([0.1234, -1.9, 2.5])
    got = np.asarray(vm.rotated(obs, jnp.asarray(any_psi)))
    np.testing.assert_allclose(got, rotate(d, -any_psi), atol=2.5 / d.n_surface)


def _reference_d2(A, B):
    """Squared distances ``(len(A), len(B))`` between descriptors, from differences."""
    return np.sum((A[:, None, :] - B[None, :, :]) ** 2, axis=-1)


def _weighing_case(seed: int):
    """The toy model, the toy turned by 0.3 rad (its descriptor and observation) and 16
    particles scattered around the training latent points."""
    model = toy_model()
    d = toy_descriptor(2.0, 0.3)
    rng = np.random.default_rng(seed)
    X = np.asarray(model.gpdm.latent)
    particles = X[rng.integers(0, len(X), 16)] + 0.2 * rng.normal(size=(16, X.shape[1]))
    return model, d, observation_from_descriptor(d), particles


def _aux(heading: float, side: float = 0.0, **more) -> dict:
    """The volume model's filter state (``aux``) at ``heading`` with side log-odds ``side``."""
    return {"heading": jnp.float32(heading), "backmap": jnp.zeros(3, jnp.float32),
            "variance": jnp.float32(0.0), "side": jnp.float32(side), **more}


def _side_references(model, d, particles, vm, params, heading):
    """For the two windows (around ``heading`` and its opposite), in numpy with the back-mapping
    GP: the candidates, the particles' weights ``(16, m)`` (the heading term against every
    row) and each candidate's squared distances to the training rows ``(m, N)``."""
    nu, w = float(params["nu"]), float(params["w"])
    train_V = np.asarray(model.backmap.X)
    offsets = np.asarray(vm.params.psi_offsets(), np.float32)
    out = []
    for base in (np.float32(heading), np.float32(heading) + np.float32(np.pi)):
        psis = base + offsets
        ref, d2s = np.zeros((16, len(psis))), []
        for j, psi in enumerate(psis):
            V = rotate(d, [-float(psi)])[0].astype(np.float64)
            x_psi = model.descriptor_to_latent(V[None])[0][0]
            d2s.append(np.sum((train_V - V) ** 2, axis=1))
            ref[:, j] = -np.sum((particles - x_psi) ** 2, axis=1) / nu - d2s[-1].min() / w
        out.append((psis, ref, np.array(d2s)))
    return out


def _hmm_posterior(odds: float, p: float, score_a: float, score_b: float) -> float:
    """One HMM step on the side: the prior log-odds ``odds`` through a switch of probability
    ``p``, then each side's evidence; positive where the first side wins."""
    la, lb = -np.log1p(np.exp(-odds)), -np.log1p(np.exp(odds))
    qa = np.logaddexp(np.log1p(-p) + la, np.log(p) + lb)
    qb = np.logaddexp(np.log(p) + la, np.log1p(-p) + lb)
    return (qa + score_a) - (qb + score_b)


def _local_linear_reference(v, rows, targets, k, ridge):
    """The local-linear pose latent by its primal normal equations (numpy, float64): the
    design ``[1, x - v]`` over the ``k`` nearest rows, weights ``exp(-d2 / median)``, the ridge
    on the slope only, scaled by the trace of the weighted design over its width."""
    d2 = _reference_d2(v[None], rows)[0]
    idx = np.argsort(d2)[:k]
    w = np.exp(-d2[idx] / np.median(d2[idx]))
    Xa = np.concatenate([np.ones((k, 1)), rows[idx] - v], axis=1)
    A = Xa.T @ (w[:, None] * Xa)
    reg = ridge * np.trace(A) / Xa.shape[1] * np.eye(Xa.shape[1])
    reg[0, 0] = 0.0
    return np.linalg.solve(A + reg, Xa.T @ (w[:, None] * targets[idx]))[0]


@pytest.mark.parametrize(("term", "back_mapping", "fit"),
                         [("nearest", "neighbours", "local_linear"),
                          ("nearest", "neighbours", "mean"), ("nearest", "gp", "mean"),
                          ("variance", "gp", "mean")])
def test_log_likelihood_is_eq4(term, back_mapping, fit):
    """The weights worked out candidate by candidate with the model's GPs, descriptor.rotate and
    the training descriptors (``e``: the seed's observation variance, or the squared distance to
    the nearest training descriptor; ``x^psi``: the back-mapping GP's mean, or the soft nearest
    neighbours' weighted mean of the training latent points)."""
    from dataclasses import replace

    tracker = VolumeTracker(toy_model(), replace(PARAMS, heading_term=term, front_back=False,
                                                 back_mapping=back_mapping,
                                                 neighbour_pose_fit=fit))
    vm, params = tracker.filter.model, tracker.filter.params
    model, d, obs, particles = _weighing_case(1)
    X = np.asarray(model.gpdm.latent)
    ll, new_aux = vm.log_likelihood(params, jnp.asarray(particles), obs, _aux(0.25))

    nu, w = float(params["nu"]), float(params["w"])
    train_V = np.asarray(model.backmap.X)
    psis = np.float32(0.25) + np.asarray(vm.params.psi_offsets(), np.float32)
    ref = np.full((16, len(psis)), np.nan)
    for j, psi in enumerate(psis):
        V = rotate(d, [-float(psi)])[0].astype(np.float64)
        d2 = _reference_d2(V[None], train_V)[0]
        if back_mapping == "gp":
            x_psi = model.descriptor_to_latent(V[None])[0][0]
        else:  # the toy has no augmentation: row j of the back-mapping is training frame j
            steps = [_reference_d2(train_V[i:i + 1], train_V[i + 1:i + 2])[0, 0]
                     for i in range(len(train_V) - 1)]
            step2 = np.median(steps)
            a = -(d2 - d2.min()) / max(PARAMS.neighbour_temperature * d2.min(),
                                       PARAMS.neighbour_floor * step2)
            x_psi = np.exp(a - a.max()) @ X / np.sum(np.exp(a - a.max()))
        if term == "variance":
            e = float(predict(model.gpdm.observation, x_psi[None])[1][0])
        else:
            e = float(d2.min())
        ref[:, j] = -np.sum((particles - x_psi) ** 2, axis=1) / nu - e / w
    np.testing.assert_allclose(np.asarray(ll), ref.max(axis=1), rtol=1e-4, atol=1e-4)
    best = np.argmax(np.log(np.sum(np.exp(ref - ref.max()), axis=0)))
    assert angle_error(new_aux["heading"], psis[best]) < 1e-5
    if back_mapping == "neighbours":
        # The neighbours' pose latent of the chosen candidate: the same weights over the
        # training rows' pose latents (the PCA of the training poses).
        assert vm.params.neighbour_pose
        V = rotate(d, [-float(psis[best])])[0].astype(np.float64)
        d2 = _reference_d2(V[None], train_V)[0]
        a = -(d2 - d2.min()) / max(PARAMS.neighbour_temperature * d2.min(),
                                   PARAMS.neighbour_floor * step2)
        Z = PosePCA.from_state(model.pose_pca).transform(toy_pose(TRAIN_PHASES))
        if fit == "mean":
            z = np.exp(a - a.max()) @ Z / np.sum(np.exp(a - a.max()))
        else:  # the descriptors reach the kernel in float32: compare with those
            V32 = V.astype(np.float32).astype(np.float64)
            z = _local_linear_reference(V32, train_V.astype(np.float32).astype(np.float64), Z,
                                        vm.params.local_linear_k, vm.params.local_linear_ridge)
        np.testing.assert_allclose(np.asarray(new_aux["pose_z"]), z, rtol=1e-3,
                                   atol=1e-3 * np.abs(z).max())
    else:
        assert "pose_z" not in new_aux


@pytest.mark.parametrize(("heading", "odds"), [(0.25, 3.0), (0.25 + np.pi, 0.0),
                                               (0.25 + np.pi, 40.0)])
def test_front_back_likelihood(heading, odds):
    """Two windows (around the heading and its opposite), the side chosen by one HMM step on
    the heading term's evidence, worked out in numpy: the particles are weighted by the chosen
    side's window and the heading is that side's best candidate."""
    from dataclasses import replace

    tracker = VolumeTracker(toy_model(), replace(PARAMS, front_back=True))
    vm, params = tracker.filter.model, tracker.filter.params
    model, d, obs, particles = _weighing_case(2)
    ll, new_aux = vm.log_likelihood(params, jnp.asarray(particles), obs, _aux(heading, odds))

    w = float(params["w"])
    sides = _side_references(model, d, particles, vm, params, heading)
    post = _hmm_posterior(odds, vm.params.switch_prob, -sides[0][2].min() / w,
                          -sides[1][2].min() / w)
    psis, ref, _ = sides[int(post < 0)]
    np.testing.assert_allclose(np.asarray(ll), ref.max(axis=1), rtol=1e-4, atol=1e-4)
    best = np.argmax(np.log(np.sum(np.exp(ref - ref.max()), axis=0)))
    assert angle_error(new_aux["heading"], psis[best]) < 1e-4
    np.testing.assert_allclose(float(new_aux["side"]), abs(post), rtol=1e-3, atol=1e-3)
    if heading > 3:  # started turned round: the evidence turns it unless the prior is certain
        assert (post < 0) == (odds < 10)


def test_body_runs_by_hand():
    from tracker.volume_model import body_runs

    assert body_runs([0, 0, 3, 3, 1, 0, 3]) == ((0, 0, 2), (1, 2, 4), (2, 4, 5), (0, 5, 6),
                                                (1, 6, 7))
    assert body_runs(np.zeros(4, int)) == ((0, 0, 4),)
    assert body_runs([]) == ()
    with pytest.raises(ValueError, match="body_runs"):
        GPDMVolumeModel((5, 16, 2), body_runs=((0, 0, 2), (1, 3, 4)))  # a gap


def test_nearest_body_by_hand():
    from tracker.volume_model import _nearest_body, body_runs

    # Two candidates, five rows of three bodies (rows 0 and 3: body 0; 1 and 4: body 1; 2:
    # body 2). Per body, the best over candidates and rows: 1, 2, 0.5; with the totals so
    # far (0, 0, 2) that is 1, 2, 2.5: body 0 is the nearest, its rows 0 and 3.
    d2 = jnp.asarray([[1.0, 2.0, 0.5, 7.0, 9.0], [3.0, 4.0, 6.0, 1.5, 2.5]])
    runs = body_runs([0, 1, 2, 0, 1])
    e, totals = _nearest_body(jnp.asarray([0.0, 0.0, 2.0]), d2, runs)
    np.testing.assert_allclose(np.asarray(totals), [1.0, 2.0, 2.5])
    np.testing.assert_allclose(np.asarray(e), [1.0, 1.5])
    # From nothing, body 2 has this frame's nearest row.
    e, _ = _nearest_body(jnp.zeros(3), d2, runs)
    np.testing.assert_allclose(np.asarray(e), [0.5, 6.0])


@pytest.mark.parametrize(("heading", "totals"), [(0.25, (0.0, 0.0)), (0.25 + np.pi, (0.0, 0.0)),
                                                 (0.25, (0.0, 1e6)), (0.25, (1e6, 0.0))])
def test_front_back_evidence_from_the_nearest_body(heading, totals):
    """``side_rows="nearest_body"``: the side's evidence is the heading term against the rows
    of the body whose nearest distance, summed over the frames so far and this one, is least;
    the particles are still weighed against every row. The toy has one body, so two are
    made by hand (the first training cycle and the second), and the reference is worked out
    in numpy as test_front_back_likelihood's."""
    from dataclasses import replace

    from tracker.volume_model import body_runs

    tracker = VolumeTracker(toy_model(), replace(PARAMS, front_back=True,
                                                 side_rows="nearest_body"))
    vm, params = tracker.filter.model, tracker.filter.params
    assert vm.n_bodies == 1 and not vm.by_body
    bodies = np.repeat([0, 1], N_TRAIN // 2)
    vm = replace(vm, body_runs=body_runs(bodies))
    assert vm.by_body
    model, d, obs, particles = _weighing_case(2)
    aux = _aux(heading, bodies=jnp.asarray(totals, jnp.float32))
    ll, new_aux = vm.log_likelihood(params, jnp.asarray(particles), obs, aux)

    w = float(params["w"])
    sides = _side_references(model, d, particles, vm, params, heading)
    # Each side's candidates' nearest row of each body, (m, 2).
    per_body = [np.stack([d2s[:, bodies == g].min(axis=1) for g in range(2)], axis=1)
                for _, _, d2s in sides]
    total = np.asarray(totals) + np.minimum(per_body[0].min(0), per_body[1].min(0))
    g = int(np.argmin(total))
    post = _hmm_posterior(0.0, vm.params.switch_prob, -per_body[0][:, g].min() / w,
                          -per_body[1][:, g].min() / w)
    psis, ref, _ = sides[int(post < 0)]
    np.testing.assert_allclose(np.asarray(ll), ref.max(axis=1), rtol=1e-4, atol=1e-4)
    best = np.argmax(np.log(np.sum(np.exp(ref - ref.max()), axis=0)))
    assert angle_error(new_aux["heading"], psis[best]) < 1e-4
    np.testing.assert_allclose(float(new_aux["side"]), abs(post), rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(np.asarray(new_aux["bodies"]), total, rtol=1e-5)


def test_reinit_with_the_nearest_body():
    """With ``side_rows="nearest_body"`` a re-initialisation searches the circle against the
    nearest body's rows and leaves the bodies' totals to the weighing that follows it. Two
    bodies made by hand (the toy's first and second training cycle), one of them so far ahead
    in the totals that it is the nearest: the search is the default's on that body's rows."""
    from dataclasses import replace

    from tracker.volume_model import body_runs

    plain = toy_tracker()
    tracker = VolumeTracker(toy_model(), replace(PARAMS, side_rows="nearest_body"))
    vm = replace(tracker.filter.model, body_runs=body_runs(np.repeat([0, 1], N_TRAIN // 2)))
    obs = observation_from_descriptor(toy_descriptor(0.7 + 1.3, 1.3))
    params = tracker.filter.params
    for g in (0, 1):
        aux = plain.initial_aux()
        aux["bodies"] = jnp.asarray([0.0, -1e6] if g else [-1e6, 0.0], jnp.float32)
        _, a = vm.reinit(params, obs, aux, jax.random.key(3))
        # The default's search with the other body's rows pushed out of reach.
        rows = slice(N_TRAIN // 2, None) if g == 0 else slice(None, N_TRAIN // 2)
        far = dict(params)
        far["train_V32_sq"] = params["train_V32_sq"].at[rows].add(1e9)
        _, b = plain.filter.model.reinit(far, obs, plain.initial_aux(), jax.random.key(3))
        assert float(a["heading"]) == float(b["heading"])
        assert float(a["side"]) == pytest.approx(float(b["side"]), rel=1e-5)
        np.testing.assert_array_equal(np.asarray(a["bodies"]), np.asarray(aux["bodies"]))


@pytest.mark.parametrize("psi", [0.0, 1.3, -2.4, 3.0])
def test_reinit_finds_the_heading(psi):
    """A volume turned by psi: reinit's whole-circle search returns psi (within one step) and
    draws the particles around the back-mapping of the volume turned back by it."""
    tracker = toy_tracker()
    vm, params = tracker.filter.model, tracker.filter.params
    phase = 0.7 + psi  # between and across training frames
    obs = observation_from_descriptor(toy_descriptor(phase, psi))
    particles, aux = vm.reinit(params, obs, tracker.initial_aux(), jax.random.key(3))
    assert particles.shape == (PARAMS.n_particles, 3)
    assert angle_error(aux["heading"], psi) <= 2 * np.pi / PARAMS.n_search + 1e-6
    d = toy_descriptor(phase, psi)
    centre = toy_model().descriptor_to_latent(rotate(d, [-float(aux["heading"])]))[0][0]
    np.testing.assert_allclose(np.asarray(aux["backmap"]), centre, rtol=1e-4, atol=1e-4)
    spread = float(params["reinit_sigma"])
    np.testing.assert_allclose(np.asarray(particles).mean(axis=0), centre,
                               atol=4 * spread / math.sqrt(PARAMS.n_particles))
    assert np.asarray(particles).std(axis=0) == pytest.approx(np.full(3, spread), rel=0.35)


def test_neighbour_poses_follow_the_rows_frames():
    """Each back-mapping row's pose latent: a training frame's own, an augmentation body's row
    the frame it copies (the one whose latent point it was mapped to)."""
    from types import SimpleNamespace

    from gpdm_jax.gp import make_posterior
    from tracker.model_arrays import neighbour_poses

    rng = np.random.default_rng(0)
    X, Z = rng.normal(size=(10, 2)), rng.normal(size=(10, 3))
    copies = np.array([3, 3, 7, 0, 9])
    rows = np.concatenate([np.arange(10), copies])
    params = {"rbf": {"log_lengthscale": jnp.float64(0.0), "log_variance": jnp.float64(0.0)},
              "white": {"log_variance": jnp.float64(-2.0)}}
    pose_gp = make_posterior(("rbf", "white"), params, X, Z, y_mean=Z.mean(0), jitter=0.0)
    V = rng.normal(size=(len(rows), 4))
    backmap = make_posterior(("rbf", "white"), params, V, X[rows], y_mean=X.mean(0),
                             jitter=0.0)
    fake = SimpleNamespace(gpdm=SimpleNamespace(latent=X), pose_gp=pose_gp, backmap=backmap)
    np.testing.assert_allclose(neighbour_poses(fake), Z[rows], atol=1e-8)


def test_neighbour_pose_blend_in_the_step():
    """With ``neighbour_pose_weight`` w the step's pose latent is ``(1 - w)`` the particles'
    posterior mean plus ``w`` the chosen candidate's neighbour pose latent; a frame without an
    estimate gets the particles' pose alone."""
    from dataclasses import replace

    from tracker.pose import angles as _angles
    from tracker.pose import pose_from_particles as _pose_from_particles

    tracker = VolumeTracker(toy_model(), replace(PARAMS, back_mapping="neighbours",
                                                 neighbour_pose_weight=0.25))
    args = tracker._pose_args
    assert args.neighbour_weight == 0.25 and tracker.filter.model.params.neighbour_pose
    obs, valid = toy_observations([2.0, 2.2], [0.3, 0.3])
    key = jax.random.key(0)
    frame = jax.tree.map(lambda a: a[0], obs)
    state = tracker.init(frame, key)
    q = tracker.latent_dim
    for valid_now in (True, False):
        new, est = tracker.step(state, jax.tree.map(lambda a: a[1], obs), valid_now, key)
        z_p = _pose_from_particles(args, new.particles[:, :q], new.log_weights)
        z = 0.75 * z_p + 0.25 * np.asarray(new.aux["pose_z"], np.float64) if valid_now else z_p
        assert bool(est.has_estimate) is valid_now
        np.testing.assert_allclose(np.asarray(est.angles), np.asarray(_angles(args, z)),
                                   atol=2e-5)


@pytest.mark.parametrize("n_search", [16, 32, 64, 24])
def test_rotated_grid_is_the_grid_rotated(n_search):
    """The whole-circle grid's descriptors from r fractional rotations and azimuth moves are
    the direct rotation of every heading, to the last bit (24 headings are not a multiple of
    the 16 azimuth bins: rotated directly)."""
    from dataclasses import replace

    vm = toy_tracker().filter.model
    vm = replace(vm, params=replace(vm.params, n_search=n_search))
    for phase, psi in ((1.3, 0.7), (4.0, -2.2)):
        obs = observation_from_descriptor(toy_descriptor(phase, psi))
        direct = np.asarray(vm.rotated(obs, vm.grid()))
        np.testing.assert_array_equal(np.asarray(vm.rotated_grid(obs)), direct)
        # ... and the grid's rotations agree with descriptor.rotate, the reference.
        ref = rotate(toy_descriptor(phase, psi), [-float(g) for g in np.asarray(vm.grid())])
        np.testing.assert_allclose(direct, ref, atol=1.01 / float(obs.n))
