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
from descriptor.sequence import usable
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
from tracker.tracking import VolumeTracker
from tracker.volume_model import observation_from_descriptor, stack_observations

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


#: A configuration with no discrete choice anywhere in a step: one heading candidate (no argmax
#: over candidates), no resampling (no draw of particle indices), no re-initialisation, and the
#: pose averaged over every particle (no systematic draw). Every output is then a smooth
#: function of the inputs, so two *different* compiled programs (the live step against the
#: scan, one sequence against a batch) may differ only by float32 rounding carried through the
#: 40 frames' dynamics: XLA may order a sum differently in each (on another CPU, another way),
#: which with resampling or an argmax can pick another particle or heading and diverge.
SMOOTH = replace(PARAMS, n_psi=1, front_back=False, resample_threshold=0.0,
                 reinit_log_likelihood=-1e30, reinit_after_gap=0, pose_samples=None)
#: Frames compared across programs. Without resampling the log-weights accumulate every
#: frame's log-likelihood, so the two programs' rounding differences grow with the frame
#: count; over the first frames they stay at the rounding of one frame's sums.
HORIZON = 10
#: float32 sums of at most a few hundred terms per step (descriptor bins, latent dimensions,
#: particles) round to a relative 6e-8 * 300 = 2e-5 at worst; the compared values (radians,
#: latent units, weights) are O(1) and the dynamics are smooth, so 1e-4 over HORIZON frames
#: holds with a margin on any CPU (this machine: at most 4e-6).
SMOOTH_ATOL = 1e-4
FIELDS = ("angles", "latent", "heading", "confidence", "ess")


def _frames(est, b=None, horizon=None):
    out = {name: np.asarray(getattr(est, name) if b is None else getattr(est, name)[b])
           for name in (*FIELDS, "has_estimate", "reinitialised")}
    return {k: v[:horizon] for k, v in out.items()}


def _assert_close(got: dict, want: dict, atol: float, what: str) -> None:
    for name in FIELDS:
        np.testing.assert_allclose(got[name], want[name], rtol=0, atol=atol,
                                   err_msg=f"{what}: {name}")
    for name in ("has_estimate", "reinitialised"):
        np.testing.assert_array_equal(got[name], want[name], err_msg=f"{what}: {name}")


def test_run_equals_steps(turning):
    """Stepping frame by frame with one key gives ``run``'s numbers: two different programs, so
    compared in the smooth configuration over :data:`HORIZON` frames (see :data:`SMOOTH`)."""
    tracker = VolumeTracker(toy_model(), SMOOTH)
    ph, psi, obs, valid = turning
    key = jax.random.key(11)
    _, ran = tracker.run(obs, valid, key)
    state = tracker.initial_state(obs, valid, key)
    stepped = []
    for t in range(T):
        state, est = tracker.step(state, jax.tree.map(lambda a, t=t: a[t], obs), valid[t], key)
        stepped.append(est)
    stepped = jax.tree.map(lambda *a: np.stack(a), *stepped)
    _assert_close(_frames(stepped, horizon=HORIZON), _frames(ran, horizon=HORIZON),
                  SMOOTH_ATOL, "step against run")
    assert ran.angles.shape == (T, 40) and np.all(np.asarray(ran.has_estimate))


@pytest.fixture(scope="module")
def second():
    """Another sequence, which starts with nobody in the box (3 frames)."""
    obs, valid = toy_observations(phases(7.5), -1.0 - np.radians(2.0) * np.arange(T))
    valid = valid.copy()
    valid[:3] = False
    return obs, valid


def _batch(tracker, pairs, keys):
    obs = jax.tree.map(lambda *a: jnp.stack(a), *[o for o, _ in pairs])
    return tracker.run_batch(obs, np.stack([v for _, v in pairs]), jnp.stack(keys))[1]


def test_run_batch_keeps_sequences_apart(turning, second):
    """In a batch each sequence is tracked as if it were alone: its numbers do not depend on
    the other sequences (the batch's shared branches, a re-initialisation or a likelihood
    that some other sequence needs, keep each sequence's own result). Compared within ONE
    compiled program (the same shapes, the sequence at the same place in the batch), so they
    are equal to the bit on any CPU, with the default settings."""
    tracker = toy_tracker()
    a, b = turning[2:], second
    ka, kb = jax.random.key(1), jax.random.key(2)
    mixed = _batch(tracker, [a, b], [ka, kb])
    only_a = _batch(tracker, [a, a], [ka, ka])
    only_b = _batch(tracker, [b, b], [kb, kb])
    for name, m in _frames(mixed, 0).items():
        np.testing.assert_array_equal(m, _frames(only_a, 0)[name], err_msg=f"a: {name}")
    for name, m in _frames(mixed, 1).items():
        np.testing.assert_array_equal(m, _frames(only_b, 1)[name], err_msg=f"b: {name}")
    np.testing.assert_array_equal(np.asarray(mixed.has_estimate)[1, :3], False)


def test_run_batch_equals_each_alone(turning, second):
    """A batch gives each sequence's ``run`` numbers: two different programs, so compared in the
    smooth configuration over :data:`HORIZON` frames (see :data:`SMOOTH`); the whole
    sequences are compared within one program in :func:`test_run_batch_keeps_sequences_apart`.
    """
    tracker = VolumeTracker(toy_model(), SMOOTH)
    a, b = turning[2:], second
    keys = [jax.random.key(1), jax.random.key(2)]
    batch = _batch(tracker, [a, b], keys)
    for n, (obs, valid) in enumerate((a, b)):
        _, alone = tracker.run(obs, valid, keys[n])
        _assert_close(_frames(batch, n, HORIZON), _frames(alone, horizon=HORIZON),
                      SMOOTH_ATOL, f"sequence {n}")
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
        frames.append(d)
    obs = stack_observations([observation_from_descriptor(d) for d in frames])
    valid = np.array([usable(d) for d in frames])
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
    obs = stack_observations([observation_from_descriptor(d) for d in descs])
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
    from tracker.pose import angles as _angles
    from tracker.pose import pose_from_particles as pose_latent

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
