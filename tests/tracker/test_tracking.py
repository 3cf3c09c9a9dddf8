"""VolumeTracker (tracker/tracking.py): live steps, scan, vmap, gaps, heading, and the value of
the dynamics, on the toy performer of tests/tracker/test_volume_model.py (one cached fit).

Every test sequence is ``T`` frames of one capacity, so one compiled ``run`` serves them all.
The toy's true pose is known at any phase, so errors are measured against it (RMS over the 40
channels, radians), and the test frames fall between the training frames (half a frame off).
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from descriptor.cylindrical import describe
from tests.tracker.test_volume_model import (
    DPARAMS,
    PARAMS,
    PERIOD,
    angle_error,
    toy_body,
    toy_descriptor,
    toy_model,
    toy_observations,
    toy_pose,
    toy_tracker,
)
from tracker.tracking import VolumeTracker, observation_from_descriptor, stack_observations

T = 40


def phases(start: float = 0.5, n: int = T) -> np.ndarray:
    return 2 * np.pi * (start + np.arange(n)) / PERIOD


def pose_rms(angles, phase) -> np.ndarray:
    """Per frame RMS joint-angle error (radians) against the toy's true pose."""
    d = np.angle(np.exp(1j * (np.asarray(angles, np.float64) - toy_pose(phase))))
    return np.sqrt(np.mean(d**2, axis=-1))


@pytest.fixture(scope="module")
def turning():
    """The toy turning at 3 degrees per frame from 0.4 rad."""
    ph = phases()
    psi = 0.4 + np.radians(3.0) * np.arange(T)
    obs, valid = toy_observations(ph, psi)
    return ph, psi, obs, valid


def test_run_equals_steps(turning):
    tracker = toy_tracker()
    ph, psi, obs, valid = turning
    key = jax.random.key(11)
    _, ran = tracker.run(obs, valid, key)
    state = tracker.initial_state(obs, valid, key)
    stepped = []
    for t in range(T):
        state, est = tracker.step(state, jax.tree.map(lambda a, t=t: a[t], obs), valid[t], key)
        stepped.append(est)
    stepped = jax.tree.map(lambda *a: np.stack(a), *stepped)
    for name in ("angles", "latent", "heading", "confidence", "ess"):
        np.testing.assert_allclose(np.asarray(getattr(ran, name)), getattr(stepped, name),
                                   rtol=1e-5, atol=1e-5, err_msg=name)
    for name in ("has_estimate", "reinitialised"):
        np.testing.assert_array_equal(np.asarray(getattr(ran, name)), getattr(stepped, name))
    assert ran.angles.shape == (T, 40) and np.all(np.asarray(ran.has_estimate))


def test_run_batch_equals_each_alone(turning):
    tracker = toy_tracker()
    ph, psi, obs_a, valid_a = turning
    obs_b, valid_b = toy_observations(phases(7.5), -1.0 - np.radians(2.0) * np.arange(T))
    valid_b = valid_b.copy()
    valid_b[:3] = False  # starts with nobody in the box
    keys = jnp.stack([jax.random.key(1), jax.random.key(2)])
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), obs_a, obs_b)
    _, batch = tracker.run_batch(both, np.stack([valid_a, valid_b]), keys)
    for b, (obs, valid) in enumerate(((obs_a, valid_a), (obs_b, valid_b))):
        _, alone = tracker.run(obs, valid, keys[b])
        for name in ("angles", "latent", "heading", "confidence"):
            np.testing.assert_allclose(np.asarray(getattr(batch, name))[b],
                                       np.asarray(getattr(alone, name)), rtol=1e-5, atol=1e-5,
                                       err_msg=f"sequence {b}: {name}")
        np.testing.assert_array_equal(np.asarray(batch.has_estimate)[b],
                                      np.asarray(alone.has_estimate))
    np.testing.assert_array_equal(np.asarray(batch.has_estimate)[1, :3], False)


def test_heading_follows_a_turning_volume(turning, global_random_seed):
    """Volumes turned by a known, changing angle: the tracked heading is that angle, and the
    pose is far better than the mean pose."""
    ph, psi, obs, valid = turning
    _, est = toy_tracker().run(obs, valid, jax.random.key(global_random_seed))
    err = np.degrees(angle_error(est.heading, psi))
    # Candidates are 4 degrees apart; the first frame searches 16 headings 22.5 apart. Measured:
    # median 7-11 degrees (the estimate lags the turn by a few candidates); near one phase of
    # the toy (frames ~28-34) single frames reach 28-36 degrees.
    assert np.median(err) < 15 and np.percentile(err, 90) < 25 and np.max(err) < 45, (
        np.round(err))
    rms = pose_rms(est.angles, ph)
    mean_pose = pose_rms(np.zeros(40), ph)  # the toy's mean pose is 0
    assert np.mean(rms) < 0.5 * np.mean(mean_pose), (np.mean(rms), np.mean(mean_pose))


def _gap_sequence(jump_phase: float, jump_psi: float):
    """Frames 14-21 have nobody (an empty hull, then frames flagged invalid); the person comes
    back ``jump_phase`` further on and turned by ``jump_psi``."""
    ph = phases()
    ph[GAP.stop:] += jump_phase
    psi = np.where(np.arange(T) < GAP.stop, 0.3, 0.3 + jump_psi)
    frames = []
    for t in range(T):
        d = (describe(np.zeros((0, 3)), DPARAMS) if t == GAP.start
             else toy_descriptor(ph[t], psi[t]))
        frames.append(observation_from_descriptor(d))
    obs = stack_observations([o for o, _ in frames])
    valid = np.array([v for _, v in frames])
    assert not valid[GAP.start] and valid.sum() == T - 1
    valid[GAP] = False
    return ph, psi, obs, valid


GAP = slice(14, 22)


def test_blank_frames_mid_sequence(global_random_seed):
    """The person keeps dancing through an 8-frame gap: every frame has an output, the gap is
    flagged, nothing is NaN, and after the gap the error returns to the level that tracking
    without the gap has on the same frames."""
    ph, psi, obs, valid = _gap_sequence(0.0, 0.0)
    tracker, key = toy_tracker(), jax.random.key(global_random_seed)
    _, est = tracker.run(obs, valid, key)

    assert est.angles.shape == (T, 40)
    np.testing.assert_array_equal(np.asarray(est.has_estimate), valid)
    for name in ("angles", "latent", "heading", "confidence", "ess"):
        assert np.all(np.isfinite(np.asarray(getattr(est, name)))), name
    assert np.all(np.asarray(est.confidence)[GAP] == 0)
    # The same frames without the gap (the toy's phases differ in difficulty: compare like with
    # like). Measured: 0.14-0.26 rad with the gap, 0.16-0.36 without, over the last 8 frames.
    _, ref = tracker.run(*toy_observations(ph, psi), key)
    after, ref_after = pose_rms(est.angles, ph)[-8:], pose_rms(ref.angles, ph)[-8:]
    assert np.mean(after) < 1.5 * np.mean(ref_after) + 0.05, (np.round(after, 2),
                                                              np.round(ref_after, 2))
    heading_after = np.degrees(angle_error(est.heading, psi))[-8:]
    assert np.median(heading_after) < 20, np.round(heading_after)


def test_front_back_search_turns_a_wrong_start_around(turning, global_random_seed):
    """Started facing the wrong way (the heading half a turn off), the two-window search with
    its HMM on the side turns round within a few frames. (On this toy the seed's single window
    also gets there, walking round 30 degrees a frame at most: measured ~8 frames.)"""
    ph, psi, obs, valid = turning
    key = jax.random.key(global_random_seed)
    tracker = VolumeTracker(toy_model(), replace(PARAMS, front_back=True))
    state = tracker.init(jax.tree.map(lambda a: a[0], obs), key)
    aux = dict(state.aux, heading=jnp.float32(psi[0] + np.pi), side=jnp.float32(0.0))
    state = tracker.filter.init(state.particles, aux=aux)
    _, est = tracker.run(obs, valid, key, state=state)
    err = np.degrees(angle_error(est.heading, psi))
    assert np.median(err[3:]) < 20 and np.max(err[5:]) < 60, np.round(err)


def test_reinit_when_the_person_comes_back_turned(global_random_seed):
    """The person comes back after the gap half a cycle further on and turned by 2 rad: the
    tracker re-initialises on the first frame back (``reinit_after_gap``; eq. (4) alone cannot
    tell: x^psi of a wrong turn still lands next to the particles, so the confidence stays at
    its tracking level) and finds the new heading and pose."""
    ph, psi, obs, valid = _gap_sequence(np.pi, 2.0)
    _, est = toy_tracker().run(obs, valid, jax.random.key(global_random_seed))
    assert np.asarray(est.reinitialised)[GAP.stop:GAP.stop + 3].any()
    rms = pose_rms(est.angles, ph)
    assert np.mean(rms[GAP.stop + 3:]) < 1.5 * np.mean(rms[4:GAP.start]) + 0.05
    assert np.median(np.degrees(angle_error(est.heading, psi))[GAP.stop + 3:]) < 15


def test_filter_beats_per_frame_backmapping(global_random_seed):
    """Noisy volumes (a third of the points replaced by clutter in the body's box): the
    filter's pose error is below that of back-mapping each frame on its own (no dynamics),
    with the heading found per frame by the same reconstruction search as ``reinit``.

    The toy's test performer repeats the training motion exactly, so the filter runs with the
    dynamics noise that suits it (0.1 RMS latent steps, not the 1.5 that lets the particles
    follow a new performer's timing) and the pose of the mean latent; its error is the mean of
    5 runs with different keys (one ``run_batch``). Measured on seeds 0-99: it wins on all,
    worst ratio 0.95, median 0.85. A single run wins on 97 of them, and with the default pose
    of the particles on 93 of 100 (3 runs averaged). On the bench's noisy capture the default
    settings win too: 13.57 against 14.46 degrees (``volpose bench accuracy``, 5 keys)."""
    from descriptor.cylindrical import rotate
    from gpdm_jax.gp import predict

    rng = np.random.default_rng(global_random_seed)
    ph = phases()
    psi = np.full(T, -0.6)
    model = toy_model()
    descs = []
    for p, s in zip(ph, psi, strict=True):
        pts = toy_body(p, s)
        k = len(pts) // 3
        idx = rng.choice(len(pts), k, replace=False)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pts[idx] = lo + (hi - lo) * rng.random((k, 3))
        descs.append(describe(pts, DPARAMS))
    obs = stack_observations([observation_from_descriptor(d)[0] for d in descs])
    runs = 5
    tracker = VolumeTracker(model, replace(PARAMS, dynamics_noise=0.1, pose_estimate="mean"))
    keys = jnp.stack([jax.random.key(global_random_seed * 10 + j) for j in range(runs)])
    _, est = tracker.run_batch(jax.tree.map(lambda a: jnp.stack([a] * runs), obs),
                               np.ones((runs, T), bool), keys)
    filt = np.mean([np.mean(pose_rms(est.angles[j], ph)) for j in range(runs)])

    cands = np.arange(64) * (2 * np.pi / 64)
    alone = []
    for d in descs:
        R = rotate(d, -cands)
        x = np.asarray(predict(model.backmap, R)[0])
        mu = np.asarray(predict(model.gpdm.observation, x)[0])
        alone.append(x[np.argmin(np.sum((mu - R) ** 2, axis=1))])
    base = np.mean(pose_rms(model.latent_to_pose(np.stack(alone)), ph))
    assert filt < base, (filt, base)


def test_pose_samples_give_the_weighted_mean():
    """``pose_samples``: the pose latent averaged over a systematic draw from the weights. When
    every weight is a multiple of ``1 / m`` the ``m`` drawn particles are each particle exactly
    ``m W`` times, so the mean is the weighted mean over all particles; otherwise it stays
    within the spread of the particles' poses."""
    from tracker.tracking import _angles
    from tracker.tracking import _pose_from_particles as pose_latent

    def _pose_from_particles(args, X, lw):  # the posterior-mean pose latent, as angles
        return _angles(args, pose_latent(args, X, lw))

    args = toy_tracker()._pose_args
    X = jnp.asarray(np.asarray(toy_model().gpdm.latent)[::6][:8], jnp.float32)
    with np.errstate(divide="ignore"):
        lw = jnp.asarray(np.log([0.5, 0.25, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0]), jnp.float32)
    every = np.asarray(_pose_from_particles(replace(args, samples=None), X, lw))
    drawn = np.asarray(_pose_from_particles(replace(args, samples=4), X, lw))
    np.testing.assert_allclose(drawn, every, atol=1e-5)
    # By hand: the weighted mean of the particles' pose latents, then angles.
    from gpdm_jax.gp import predict

    z = np.asarray(predict(toy_model().pose_gp, np.asarray(X, np.float64))[0])
    f = (np.array([0.5, 0.25, 0.25, 0, 0, 0, 0, 0]) @ z) @ np.asarray(args.components) + np.asarray(
        args.mean)
    c = f.shape[0] // 2
    np.testing.assert_allclose(every, np.arctan2(f[c:], f[:c]), atol=1e-4)
    # Weights that are not multiples of 1/m: the draw is off the weighted mean by less than
    # the particles' poses are apart.
    lw = jnp.asarray(np.log(np.linspace(1.0, 2.0, 8)), jnp.float32)
    every = np.asarray(_pose_from_particles(replace(args, samples=None), X, lw))
    drawn = np.asarray(_pose_from_particles(replace(args, samples=5), X, lw))
    spread = np.ptp(np.asarray(toy_model().latent_to_pose(np.asarray(X, np.float64))), axis=0)
    assert np.all(np.abs(drawn - every) <= 0.5 * spread + 1e-6)
