"""The five methods of ``volpose bench`` and the mean-pose baseline, on the same descriptors.

All methods read the same test sequences (:class:`benchmarks._context.TestSet`: one capture
carved once and described once per descriptor setting) and the same trained model:

==========  ==================================================================================
method      what it does per frame
==========  ==================================================================================
seed        :class:`tracker.tracking.VolumeTracker` as the seed paper configured it: eq. (4)
            with the GPDM observation variance (``heading_term="variance"``), the window
            azimuth search with 16 candidates, 200 particles, the weighted mean; trained on
            the 5 x 16 x 2 descriptor with a 6-D latent space
nearest     the training descriptor nearest to the frame's descriptor turned to any of the
            ``n_search`` headings of the whole circle; its training pose, that heading (no
            learning at all)
regress     the same heading search; GP regression (:class:`gpdm_jax.gp.GPRegression`) from the
            aligned descriptor straight to the pose in the (cos, sin) representation (no latent
            space, no dynamics)
backmap     the same heading search; the model's back-mapping GP (descriptor -> latent), then
            the model's latent -> pose regression (no particle filter)
volpose     ``VolumeTracker(model, TrackingParams())``: volpose's shipped defaults, whatever
            they are when the benchmark runs
==========  ==================================================================================

The trackers run through :meth:`VolumeTracker.run_batch` (``lax.scan`` over frames, ``vmap``
over the test sequences of a dance, one compiled call); the per-frame methods are jitted
functions ``vmap``-ed over all test frames of a dance. Each timed call runs twice: the first
compiles and runs, the second runs; ``compile_s`` is the difference, frames/s is from the
second (for the trackers: the compiled scan alone; drawing each sequence's first belief is
timed apart as ``init_s``). ``compile_s`` near 0 means XLA's in-process cache already held the
program (same shapes and static settings as an earlier call in the run).
"""

from __future__ import annotations

import inspect
import os
import time
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpdm_jax.gp import GPPosterior, GPRegression, predict
from tracker.params import TrackingParams
from tracker.tracking import VolumeTracker
from tracker.volume_model import VolumeObservation

__all__ = [
    "METHODS",
    "TRACKERS",
    "PER_FRAME",
    "MethodRun",
    "seed_params",
    "run_tracker",
    "rerun_tracker",
    "interleaved_times",
    "fit_regression",
    "run_per_frame",
    "training_poses",
    "evaluate_run",
    "mean_pose_rows",
    "floors",
]

TRACKERS = ("seed", "volpose")
PER_FRAME = ("nearest", "regress", "backmap")
#: Every method, in table order.
METHODS = ("seed", "nearest", "regress", "backmap", "volpose")
#: Timed runs of each tracker's compiled batch program (frames/s from their median).
TIMED_RUNS = 3

#: The seed paper's settings that the benchmark pins (everything else: TrackingParams()).
SEED_BINS = (5, 16, 2)
SEED_LATENT_DIM = 6
#: The seed learned from the recorded frames only (no augmentation bodies).
SEED_AUGMENT = 0


def seed_params() -> TrackingParams:
    """The seed's tracker: eq. (4) with the GPDM observation variance, the back-mapping GP, 200
    particles, 16 azimuth candidates in a window around the previous heading, the weighted
    mean, exact GP means, one pass with no smoothing over time (the seed's estimates are the
    filter's). The widths and noise levels the seed does not give are volpose's defaults."""
    return TrackingParams(n_particles=200, n_psi=16, heading_term="variance", front_back=False,
                          back_mapping="gp", pose_estimate="mean", gp_tolerance=None,
                          settle_sides=False, smooth_window=0)


@dataclass(frozen=True, slots=True, eq=False)
class MethodRun:
    """One method over the test sequences of a dance.

    Attributes
    ----------
    method : str
    angles : (n_seq, n_frames, 40) float64
        Radians, ``mocap.POSE_CHANNELS`` order.
    heading : (n_seq, n_frames) float64
    has_estimate : (n_seq, n_frames) bool
    confidence : (n_seq, n_frames) float64
    latent : (n_seq, n_frames, q) float64
    fps : float
        Frames (all sequences) per second of the warm call (trackers: of the scan, without
        the per-sequence initial belief, which ``settings["init_s"]`` reports).
    compile_s : float
        First call minus the warm one (trackers: minus the initial beliefs too), seconds.
    run_s : float
        The warm call (seconds).
    train_s : float
        What the method itself had to fit (the model's training is reported apart).
    settings : dict
    timer : callable or None
        Trackers: runs the compiled scan once more and returns its seconds (for
        :func:`interleaved_times`).
    tracker : VolumeTracker or None
        Trackers: the tracker that ran (:func:`rerun_tracker` runs it with other keys).
    """

    method: str
    angles: np.ndarray
    heading: np.ndarray
    has_estimate: np.ndarray
    confidence: np.ndarray
    latent: np.ndarray
    fps: float
    compile_s: float
    run_s: float
    train_s: float
    settings: dict
    timer: Any = None
    tracker: Any = None


def _stack(tests) -> tuple[VolumeObservation, np.ndarray]:
    """Test sets -> observations ``(n_seq, n_frames, capacity)`` and validity (same lengths)."""
    from tracker.volume_model import PAD_KEY

    lengths = {t.n_frames for t in tests}
    if len(lengths) != 1:
        raise ValueError(f"the test sequences of one dance must have the same length to run "
                         f"batched, got {sorted(lengths)} frames; give them one frame range")
    cap = max(t.keys.shape[1] for t in tests)
    keys = np.stack([np.pad(t.keys, ((0, 0), (0, cap - t.keys.shape[1])),
                            constant_values=PAD_KEY) for t in tests])
    obs = VolumeObservation(jnp.asarray(keys, jnp.int32),
                            jnp.asarray(np.stack([t.n for t in tests]), jnp.int32))
    return obs, np.stack([t.valid for t in tests])


def _timed_twice(fn):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    t1 = time.perf_counter()
    out = jax.block_until_ready(fn())
    t2 = time.perf_counter()
    return out, max((t1 - t0) - (t2 - t1), 0.0), t2 - t1


# ---------------------------------------------------------------------------------------------
# Trackers


def run_tracker(method: str, model, params: TrackingParams, tests, *, seed: int = 0
                ) -> MethodRun:
    """A tracker over all test sequences in one ``run_batch`` call (then the compiled scan
    timed :data:`TIMED_RUNS` times: frames/s from the median).

    Parameters
    ----------
    method : str
        Label ("seed", "volpose", or an ablation's).
    model : gpdm_jax.model.Model
    params : TrackingParams
    tests : sequence of TestSet
        Described for ``model``'s descriptor.
    seed : int

    Returns
    -------
    MethodRun
    """
    from tracker import filter as pf_mod
    from tracker import tracking

    tracker = VolumeTracker(model, params)
    obs, valid = _stack(tests)
    keys = _sequence_keys(seed, len(tests))
    # The estimates come from run_batch (compiles, draws each sequence's first belief with
    # `initial_state`, scans). The time of the compiled scan alone is then taken from the
    # same compiled program run_batch calls (warm now), with the beliefs drawn again and timed
    # apart (init_s): `initial_state` is not one compiled call and would swamp frames/s.
    t0 = time.perf_counter()
    _, est = jax.block_until_ready(tracker.run_batch(obs, valid, keys))
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    states = jax.block_until_ready(pf_mod.stack_states([
        tracker.initial_state(jax.tree.map(lambda a, b=b: a[b], obs), valid[b], keys[b])
        for b in range(len(tests))]))
    init_s = time.perf_counter() - t0
    scan = getattr(tracking, "_tracker_run_batch", None)
    valid_j = jnp.asarray(valid)

    def timer() -> float:
        t0 = time.perf_counter()
        if scan is not None:
            jax.block_until_ready(scan(tracker.filter, tracker._pose_args, states, obs, valid_j,
                                       keys))
            return time.perf_counter() - t0
        # The private program moved: time run_batch again, the beliefs' time taken off.
        jax.block_until_ready(tracker.run_batch(obs, valid, keys))
        return max(time.perf_counter() - t0 - init_s, 1e-9)

    # The median of TIMED_RUNS runs: one run moves with the shared machine's load.
    runs = [timer() for _ in range(TIMED_RUNS)]
    scan_s = float(np.median(runs))
    frames = valid.size
    settings = _params_dict(params)
    settings.update(init_s=init_s, fps_with_init=frames / (scan_s + init_s),
                    run_s_each=[round(r, 4) for r in runs])
    if tracker.settles:
        # The whole offline run (first pass, settled sides, second pass), warm: fps is the
        # live scan's, and this is what the estimates cost.
        t0 = time.perf_counter()
        jax.block_until_ready(tracker.run_batch(obs, valid, keys))
        settings.update(offline_s=time.perf_counter() - t0)
        settings.update(offline_fps=frames / settings["offline_s"])
    # The first call minus the same work warm.
    warm_s = settings["offline_s"] if tracker.settles else init_s + runs[0]
    compile_s = max(first_s - warm_s, 0.0)
    return MethodRun(method=method, **_estimate_arrays(est), fps=frames / scan_s,
                     compile_s=compile_s, run_s=scan_s, train_s=0.0, settings=settings,
                     timer=timer, tracker=tracker)


def _sequence_keys(seed: int, n: int) -> jax.Array:
    """One random key per test sequence, all derived from ``seed``."""
    return jnp.stack([jax.random.fold_in(jax.random.key(seed), b) for b in range(n)])


def _estimate_arrays(est) -> dict[str, np.ndarray]:
    """A batch's :class:`tracker.tracking.FrameEstimate` as the numpy fields of a MethodRun."""
    est = jax.device_get(est)
    return {"angles": np.asarray(est.angles, np.float64),
            "heading": np.asarray(est.heading, np.float64),
            "has_estimate": np.asarray(est.has_estimate, bool),
            "confidence": np.asarray(est.confidence, np.float64),
            "latent": np.asarray(est.latent, np.float64)}


def interleaved_times(timers: dict[str, Any], rounds: int, *, min_seconds: float = 0.0,
                      max_rounds: int | None = None) -> dict[str, list[float]]:
    """Seconds of each timer over ``rounds`` rounds, the timers taking turns in every round
    (and the order reversed every other round), so that a change in the machine's load falls
    on all of them alike: their ratios round by round are what to compare.

    ``min_seconds``: then two rounds more at a time until the timed calls add up to at least
    this (at most ``max_rounds`` rounds in all): short programs get more rounds, so that their
    medians span the same stretch of the shared machine's load as long ones.
    """
    names = list(timers)
    out: dict[str, list[float]] = {n: [] for n in names}

    def one_round(r: int) -> None:
        for n in (names if r % 2 == 0 else names[::-1]):
            out[n].append(float(timers[n]()))

    for r in range(rounds):
        one_round(r)
    limit = rounds if max_rounds is None else max(rounds, max_rounds)
    r = rounds
    while sum(map(sum, out.values())) < min_seconds and r + 2 <= limit:
        one_round(r)
        one_round(r + 1)
        r += 2
    return out


def rerun_tracker(run: MethodRun, tests, *, seed: int) -> MethodRun:
    """``run``'s tracker (:attr:`MethodRun.tracker`) again on the same ``tests`` with the random
    keys of ``seed``: new estimates, ``run``'s timing. It reuses the compiled program;
    nothing is timed.
    """
    from dataclasses import replace

    obs, valid = _stack(tests)
    _, est = run.tracker.run_batch(obs, valid, _sequence_keys(seed, len(tests)))
    return replace(run, **_estimate_arrays(est))


def _params_dict(params: TrackingParams) -> dict:
    from dataclasses import asdict

    return {k: (float(v) if isinstance(v, float) else v) for k, v in asdict(params).items()}


# ---------------------------------------------------------------------------------------------
# Per-frame methods


def training_poses(model, train_captures, *, progress: bool = False) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """The training descriptors and poses, row for row as the model saw them.

    The descriptors are the model's back-mapping inputs of the training frames (not those of
    augmentation bodies, if volpose's training adds any). When every training frame had a usable
    hull (one training sequence per capture, as long as the capture) the poses are the
    captures'; else :func:`tracker.training.training_data` finds the usable runs again (what
    :func:`tracker.training.train` fits) and its descriptors are checked against the model's.

    Parameters
    ----------
    model : gpdm_jax.model.Model
    train_captures : path or sequence of paths
        The captures the model was trained on, in training order.

    Returns
    -------
    descriptors : (N, D) float64
    poses : (N, 40) float64
        Radians.
    """
    import mocap
    from carve.capture import open_capture
    from tracker.settings import settings_of
    from tracker.training import training_data

    captures = ([train_captures] if isinstance(train_captures, str | os.PathLike)
                else list(train_captures))
    # The back-mapping GP's inputs are the training frames, then any augmentation bodies'
    # descriptors (volpose's own training trick): the baselines get the frames only.
    train_V = np.asarray(model.backmap.X)[:len(np.asarray(model.gpdm.latent))]
    truths = [open_capture(c).ground_truth() for c in captures]
    if all(t is not None for t in truths) and model.metadata.get("training", {}).get(
            "sequences") == [t.n_frames for t in truths]:
        # Every frame had a usable hull: the rows are the captures' frames in order.
        return train_V, np.concatenate([mocap.pose_vector(t) for t in truths])
    settings = settings_of(model)
    V, A = [], []
    for c in captures:
        data = training_data(c, carving=settings.carving, descriptor=settings.descriptor,
                             progress=progress)
        # (training_data augments only when asked to: these are the capture's own frames.)
        for a, b in data.segments():
            V.append(data.descriptors[a:b])
            A.append(data.poses[a:b])
    V, A = np.concatenate(V), np.concatenate(A)
    if V.shape != train_V.shape or not np.allclose(V, train_V, atol=1e-6):
        raise ValueError(f"{', '.join(map(str, captures))}: their descriptors are not the "
                         "model's training descriptors (was the model trained on these "
                         "captures with these settings?)")
    return train_V, A


def fit_regression(descriptors: np.ndarray, poses: np.ndarray, *, seed: int = 0,
                   progress: bool = False) -> tuple[GPPosterior, float]:
    """``regress``: GP regression from body-frame descriptors to (cos, sin) pose features.

    The kernel and the noise floor follow the model's own latent -> pose GP
    (:func:`gpdm_jax.model.fit_model`: RBF + white, the floor ``pose_noise`` times the mean
    output variance, its hyperparameter budget), so the two regressions differ in their input
    (descriptor vs learned latent point), not in their care.

    Returns
    -------
    posterior : GPPosterior
    seconds : float
        Fitting wall time.
    """
    from gpdm_jax.model import fit_model
    from gpdm_jax.poses import angles_to_features

    defaults = inspect.signature(fit_model).parameters
    floor = float(defaults["pose_noise"].default)
    F = angles_to_features(np.asarray(poses, np.float64))
    t0 = time.perf_counter()
    gp = GPRegression(("rbf", "white"), optimiser=defaults["gp_optimiser"].default,
                      max_iters=int(defaults["gp_max_iters"].default),
                      noise_floor=floor * float(np.mean(np.var(F, axis=0))), seed=seed,
                      progress=progress).fit(descriptors, F)
    return gp.posterior(), time.perf_counter() - t0


def _search(vm, psis, train_V, keys, n):
    """One frame: the (heading, training frame) pair of smallest descriptor distance."""
    V = vm.rotated(VolumeObservation(keys, n), psis).astype(jnp.float64)  # (n_psi, D)
    d2 = (jnp.sum(V * V, axis=1)[:, None] - 2.0 * V @ train_V.T
          + jnp.sum(train_V * train_V, axis=1)[None, :])
    flat = jnp.argmin(d2)
    i, j = flat // train_V.shape[0], flat % train_V.shape[0]
    return V[i], psis[i], j


def _angles(features):
    c = features.shape[-1] // 2
    return jnp.arctan2(features[..., c:], features[..., :c])


@partial(jax.jit, static_argnames=("vm",))
def _nearest(vm, psis, train_V, train_A, keys, n):
    def one(k, m):
        _, psi, j = _search(vm, psis, train_V, k, m)
        return train_A[j], psi, jnp.zeros((1,), jnp.float64)

    return jax.vmap(one)(keys, n)


@partial(jax.jit, static_argnames=("vm",))
def _regress(vm, psis, train_V, gp, keys, n):
    def one(k, m):
        V, psi, _ = _search(vm, psis, train_V, k, m)
        return _angles(predict(gp, V[None, :])[0][0]), psi, jnp.zeros((1,), jnp.float64)

    return jax.vmap(one)(keys, n)


@partial(jax.jit, static_argnames=("vm",))
def _backmap(vm, psis, train_V, backmap, pose_gp, pca_mean, pca_components, keys, n):
    def one(k, m):
        V, psi, _ = _search(vm, psis, train_V, k, m)
        x = predict(backmap, V[None, :])[0]  # (1, q)
        z = predict(pose_gp, x)[0][0]
        return _angles(z @ pca_components + pca_mean), psi, x[0]

    return jax.vmap(one)(keys, n)


def run_per_frame(method: str, model, tests, *, train_V: np.ndarray, train_A: np.ndarray,
                  regression: GPPosterior | None = None, regression_s: float = 0.0,
                  n_search: int | None = None) -> MethodRun:
    """``nearest``, ``regress`` or ``backmap`` on every test frame in one jitted, vmapped call.

    Parameters
    ----------
    method : {"nearest", "regress", "backmap"}
    model : gpdm_jax.model.Model
        Its descriptor turns the test frames (the volpose tracker's own rotation,
        :meth:`tracker.volume_model.GPDMVolumeModel.rotated`); ``backmap`` uses its GPs.
    tests : sequence of TestSet
    train_V, train_A : (N, D), (N, 40)
        Training descriptors and poses (:func:`training_poses`).
    regression : GPPosterior
        ``regress`` only (:func:`fit_regression`).
    regression_s : float
        Its fitting time, reported as the method's training time.
    n_search : int, optional
        Headings over the whole circle (default ``TrackingParams().n_search``).

    Returns
    -------
    MethodRun
    """
    if method not in PER_FRAME:
        raise ValueError(f"unknown per-frame method {method!r}; choose one of {PER_FRAME}")
    n_search = TrackingParams().n_search if n_search is None else int(n_search)
    vm = VolumeTracker(model, TrackingParams(n_search=n_search)).filter.model
    psis = vm.grid(jnp.float32)
    obs, valid = _stack(tests)
    n_seq, n_frames = valid.shape
    keys = obs.keys.reshape(n_seq * n_frames, -1)
    n = obs.n.reshape(-1)
    V = jnp.asarray(train_V, jnp.float64)
    if method == "nearest":
        A = jnp.asarray(train_A, jnp.float64)
        call = lambda: _nearest(vm, psis, V, A, keys, n)  # noqa: E731
        train_s = 0.0
    elif method == "regress":
        if regression is None:
            raise ValueError("regress needs the fitted regression (fit_regression)")
        call = lambda: _regress(vm, psis, V, regression, keys, n)  # noqa: E731
        train_s = regression_s
    else:
        pca = model.pose_pca
        mean = jnp.asarray(pca.mean, jnp.float64)
        comps = jnp.asarray(pca.components, jnp.float64)
        call = lambda: _backmap(vm, psis, V, model.backmap, model.pose_gp, mean,  # noqa: E731
                                comps, keys, n)
        train_s = 0.0
    (angles, heading, latent), compile_s, run_s = _timed_twice(call)
    shape = (n_seq, n_frames)
    angles = np.asarray(angles, np.float64).reshape(*shape, -1)
    return MethodRun(
        method=method, angles=angles, heading=np.asarray(heading, np.float64).reshape(shape),
        has_estimate=valid.copy(), confidence=valid.astype(np.float64),
        latent=np.asarray(latent, np.float64).reshape(*shape, -1),
        fps=valid.size / run_s if run_s > 0 else np.inf, compile_s=compile_s, run_s=run_s,
        train_s=train_s, settings={"n_search": n_search})


# ---------------------------------------------------------------------------------------------
# Evaluation


def evaluate_run(run: MethodRun, model, tests) -> list:
    """Score each test sequence of a run (:func:`tracker.evaluation.evaluate`).

    The estimate goes onto the test subject's skeleton at the root the hull gives
    (:func:`tracker.live.root_positions`), as ``volpose track --skeleton`` would.

    Returns
    -------
    list of tracker.evaluation.Evaluation, one per test set
    """
    from tracker.evaluation import evaluate
    from tracker.live import root_positions
    from tracker.output import PoseEstimates, estimates_to_motion

    out = []
    for b, t in enumerate(tests):
        heading = run.heading[b]
        est = PoseEstimates(
            angles=run.angles[b], heading=heading,
            root_position=root_positions(model, t.centroids, heading),
            has_estimate=run.has_estimate[b], confidence=run.confidence[b],
            latent=run.latent[b])
        motion = estimates_to_motion(est, t.truth.skeleton, fps=t.fps)
        out.append(evaluate(motion.replace(source=f"bench {run.method}"), t.truth))
    return out


def mean_pose_rows(train_truths, tests) -> list:
    """The mean-pose baseline (:func:`tracker.baselines.mean_pose_baseline`) of each test set."""
    from tracker.baselines import mean_pose_baseline

    return [mean_pose_baseline(train_truths, t.truth) for t in tests]


def floors(train_truths, test_truth) -> dict[str, float]:
    """The oracle floors of a test capture (:func:`tracker.baselines.floors_of`), degrees."""
    from tracker.baselines import floors_of

    return floors_of(train_truths, test_truth).to_dict()


def summary(evaluation) -> dict[str, Any]:
    """The metrics of an evaluation a bench row keeps, as floats: the four headline metrics,
    MPJPE with the root orientation included and aligned, the share of frames turned round
    (percent), the RMS without the unseen wrist twists, and each limb group's RMS."""
    import mocap

    out = {"rms_deg": float(evaluation.rms_deg), "geodesic_deg": float(evaluation.geodesic_deg),
           "mpjpe_mm": float(evaluation.mpjpe_mm), "heading_deg": float(evaluation.heading_deg),
           "mpjpe_root_mm": float(evaluation.mpjpe_root_mm),
           "mpjpe_pose_mm": float(evaluation.mpjpe_pose_mm),
           "turned_pct": 100.0 * float(evaluation.turned_share),
           "rms_seen_deg": float(evaluation.rms_seen_deg)}
    for g, v in zip(mocap.LIMB_GROUPS, evaluation.rms_per_group, strict=True):
        out[f"rms_{g}_deg"] = float(v)
    return out
