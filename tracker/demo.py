"""``volpose demo``: the whole story on the mocap the package ships (DESIGN.md section 9).

For each of two dances, the studio simulator (:func:`studio.synth.synthesize`) renders a
training capture of one subject in loose clothing and test captures of the three other subject
presets, dancing a *different performer's* take of the same dance; a model is trained on the
training capture (:func:`tracker.training.train`), each test capture is tracked live-style
(:class:`tracker.tracking.VolumeTracker`, :func:`tracker.tracking.track_capture`) and scored
against its ground truth (:func:`tracker.evaluation.evaluate`):

==========  ===============================  ===============================================
dance       training capture                 test captures (3 other presets)
==========  ===============================  ===============================================
chicken     18_15.amc 0:350, average, skirt  19_15.amc 0:300 (the partner): tall skirt,
                                             petite kimono, broad skirt
salsa       60_04.amc 0:350, average, kimono 61_05.amc 0:300 (the follow): tall kimono,
                                             petite skirt, broad kimono
==========  ===============================  ===============================================

Frames are capture frames at 30 fps (the studio resamples the 120 fps chicken takes and the
60 fps salsa takes). The silhouettes are rendered without noise (``noise="none"``), so the
numbers measure the method (carving, descriptor, GPDM, particle filter), not a noise model;
:class:`DemoSettings` takes any :data:`studio.NOISE_LEVELS` level.

Next to the tracker, a **mean-pose baseline** predicts the mean training pose (the per-channel
circular mean of the training angles) for every frame: the RMS joint-angle error it gets is what
a tracker that learned nothing would score, so the ratio of the two is the gain.

Everything lands under one folder::

    DIR/report.md                          the table, stage times, machine, figures
    DIR/results.json                       the same numbers, machine-readable
    DIR/figures/latent_<dance>.png         the seed's Figure 4 (latent-space tracking)
    DIR/figures/skeletons_<dance>.png      the seed's Figure 3 (skeletons over silhouettes)
    DIR/figures/per_joint_<dance>_<subject>.png
    DIR/<dance>/train/                     the training capture
    DIR/<dance>/model.npz                  the learned model
    DIR/<dance>/<subject>/capture/         a test capture (with its ground truth)
    DIR/<dance>/<subject>/estimate.bvh     the estimate, on the test subject's skeleton
    DIR/<dance>/<subject>/frames.json      per-frame latent, heading, root, confidence
    DIR/<dance>/<subject>/metrics.json     all metrics (``volpose eval --json``'s format)

Every file is written atomically, and ``report.md`` / ``results.json`` are rewritten after each
test subject, so a run that fails part-way keeps (and reports) what it finished.

Example
-------
>>> result = run_demo(Path("volpose-demo"), quick=True)      # doctest: +SKIP
>>> print(result.table())                                      # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "Dance",
    "DemoSettings",
    "SubjectResult",
    "DemoResult",
    "FULL",
    "QUICK",
    "SEED_RMS_DEG",
    "run_demo",
    "mean_pose",
    "mean_pose_baseline",
    "nearest_training_pose_rms",
    "backmapped_inputs",
    "skeleton_strip",
    "results_table",
]

#: The seed's reported mean RMS joint-angle errors (degrees) on its two dances (real captures of
#: other performers: not the same data, so not comparable number for number).
SEED_RMS_DEG: tuple[float, float] = (7.3, 8.8)

#: The ten-minute budget of the full demo on the 2-core machine (DESIGN / issue 5).
FULL_BUDGET_S = 600.0


@dataclass(frozen=True, slots=True)
class Dance:
    """One dance of the protocol: a training take and a test take with its subjects.

    Parameters
    ----------
    name : str
        Folder name and table label.
    train_take, test_take : str
        Shipped CMU takes (``mocap.shipped``).
    train_frames, test_frames : (int, int)
        Capture frames ``A:B`` at 30 fps.
    train_subject, train_clothing : str
        Preset (``studio.SUBJECTS``) and clothing (``studio.CLOTHING``) of the training capture.
    tests : tuple of (subject, clothing)
        The test captures.
    """

    name: str
    train_take: str
    train_frames: tuple[int, int]
    train_subject: str
    train_clothing: str
    test_take: str
    test_frames: tuple[int, int]
    tests: tuple[tuple[str, str], ...]

    def __post_init__(self) -> None:
        if not self.tests:
            raise ValueError(f"Dance {self.name!r}: give at least one test subject")
        names = [s for s, _ in self.tests]
        if len(set(names)) != len(names):
            raise ValueError(f"Dance {self.name!r}: test subjects must differ, got {names}")


@dataclass(frozen=True, slots=True)
class DemoSettings:
    """Sizes of a demo run (:data:`FULL`, :data:`QUICK`, or your own).

    Parameters
    ----------
    dances : tuple of Dance
    width, height : int
        Image size of every camera.
    voxel : float
        Voxel edge (m) of carving, recorded in the model.
    noise : str
        Silhouette noise level of every capture (``studio.NOISE_LEVELS``).
    max_iters : int
        GPDM optimiser budget.
    n_particles : int or None
        Particles of the tracker (None: ``TrackingParams()``'s default).
    augment : int or None
        Augmentation bodies of training (:mod:`studio.augment`; None: ``train``'s default).
    strip_view : int
        Camera of the skeleton strip figure.
    strip_count : int
        Frames in the strip.
    """

    dances: tuple[Dance, ...]
    width: int = 1024
    height: int = 768
    voxel: float = 0.02
    noise: str = "none"
    max_iters: int = 300
    n_particles: int | None = None
    augment: int | None = None
    strip_view: int = 0
    strip_count: int = 6

    def __post_init__(self) -> None:
        if not self.dances:
            raise ValueError("DemoSettings: give at least one dance")
        if len({d.name for d in self.dances}) != len(self.dances):
            raise ValueError("DemoSettings: dance names must differ")
        if self.width < 16 or self.height < 16 or self.voxel <= 0 or self.max_iters < 1:
            raise ValueError("DemoSettings: width/height >= 16, voxel > 0 and max_iters >= 1")

    @property
    def n_tests(self) -> int:
        return sum(len(d.tests) for d in self.dances)


CHICKEN = Dance("chicken", "18_15.amc", (0, 350), "average", "skirt",
                "19_15.amc", (0, 300), (("tall", "skirt"), ("petite", "kimono"),
                                        ("broad", "skirt")))
SALSA = Dance("salsa", "60_04.amc", (0, 350), "average", "kimono",
              "61_05.amc", (0, 300), (("tall", "kimono"), ("petite", "skirt"),
                                      ("broad", "kimono")))

#: The protocol of DESIGN.md section 9 at the studio's resolution.
FULL = DemoSettings(dances=(CHICKEN, SALSA))

#: A small run (``--quick``): one dance, 60 training frames, one test subject of 40 frames
#: (1.3 s), half-size images, 3 cm voxels and a short GPDM fit. The windows skip the first
#: second, where both performers still stand.
QUICK = DemoSettings(
    dances=(replace(CHICKEN, train_frames=(40, 100), test_frames=(50, 90),
                    tests=(("tall", "skirt"),)),),
    width=512, height=384, voxel=0.03, max_iters=60,
)


# ---------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True, slots=True, eq=False)
class SubjectResult:
    """One test capture's outcome.

    Attributes
    ----------
    dance, subject, clothing : str
    n_frames : int
    evaluation : tracker.evaluation.Evaluation
        The tracker against the ground truth.
    baseline : tracker.evaluation.Evaluation
        The mean training pose against the ground truth.
    oracle_rms_deg : float
        :func:`nearest_training_pose_rms`: what picking the best training pose for every frame
        (with the answer known) would score; a tracker that reproduces training poses cannot
        do much better.
    timings : dict
        :attr:`tracker.tracking.TrackResult.timings` (median ms and frames/s per stage).
    n_estimated : int
        Frames with an estimate.
    n_reinitialised : int
        Frames where the tracker re-initialised.
    directory : Path
    """

    dance: str
    subject: str
    clothing: str
    n_frames: int
    evaluation: Any
    baseline: Any
    oracle_rms_deg: float
    timings: dict
    n_estimated: int
    n_reinitialised: int
    directory: Path

    @property
    def ratio(self) -> float:
        """Tracker RMS error over the mean-pose baseline's (below 1: the tracker helps)."""
        b = float(self.baseline.rms_deg)
        return float(self.evaluation.rms_deg) / b if b > 0 else math.inf

    def to_dict(self) -> dict[str, Any]:
        ev, bl = self.evaluation, self.baseline
        return {
            "dance": self.dance, "subject": self.subject, "clothing": self.clothing,
            "n_frames": self.n_frames, "n_estimated": self.n_estimated,
            "n_reinitialised": self.n_reinitialised,
            "rms_deg": float(ev.rms_deg), "geodesic_deg": float(ev.geodesic_deg),
            "mpjpe_mm": float(ev.mpjpe_mm), "heading_deg": float(ev.heading_deg),
            "baseline_rms_deg": float(bl.rms_deg), "baseline_mpjpe_mm": float(bl.mpjpe_mm),
            "ratio_to_baseline": self.ratio,
            "nearest_training_pose_rms_deg": float(self.oracle_rms_deg),
            "tracking_fps": float(self.timings.get("track_fps", float("nan"))),
            "end_to_end_fps": float(self.timings.get("end_to_end_fps", float("nan"))),
            "wall_fps": float(self.timings.get("wall_fps", float("nan"))),
            "timings": self.timings,
            "directory": str(self.directory),
        }


@dataclass(frozen=True, slots=True, eq=False)
class DemoResult:
    """What :func:`run_demo` returns.

    Attributes
    ----------
    out : Path
    report : Path
        ``out / "report.md"``.
    results : tuple of SubjectResult
    stages : tuple of (str, float)
        Wall seconds of every stage, in order.
    total_s : float
        Wall seconds of the whole run.
    machine : dict
        Cores, JAX backend and devices, platform, load average.
    figures : tuple of Path
    settings : DemoSettings
    """

    out: Path
    report: Path
    results: tuple[SubjectResult, ...]
    stages: tuple[tuple[str, float], ...]
    total_s: float
    machine: dict
    figures: tuple[Path, ...]
    settings: DemoSettings

    def table(self) -> str:
        """The results table (markdown), as :func:`results_table`."""
        return results_table(self.results)


def _fmt(value: float, digits: int) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.{digits}f}"


_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("RMS (deg)", "rms_deg", 2),
    ("mean-pose RMS (deg)", "baseline_rms_deg", 2),
    ("ratio", "ratio_to_baseline", 2),
    ("nearest training pose (deg)", "nearest_training_pose_rms_deg", 2),
    ("MPJPE (mm)", "mpjpe_mm", 1),
    ("heading (deg)", "heading_deg", 1),
    ("tracking fps", "tracking_fps", 0),
    ("end-to-end fps (wall)", "wall_fps", 1),
)


def results_table(results: tuple[SubjectResult, ...] | list[SubjectResult]) -> str:
    """The seed-shaped results table (markdown): one row per dance and subject, a mean row per
    dance with more than one subject, and the seed's reported errors.

    Parameters
    ----------
    results : sequence of SubjectResult

    Returns
    -------
    str
    """
    def row(cells) -> str:
        return "| " + " | ".join(cells) + " |"

    rows = [row(["dance", "subject", "clothing", "frames", *(c[0] for c in _COLUMNS)]),
            row(["---"] * 3 + ["---:"] * (1 + len(_COLUMNS)))]
    dances: dict[str, list[dict]] = {}
    for r in results:
        d = r.to_dict()
        dances.setdefault(r.dance, []).append(d)
        rows.append(row([r.dance, r.subject, r.clothing, str(r.n_frames),
                         *(_fmt(d[key], digits) for _, key, digits in _COLUMNS)]))
    for name, ds in dances.items():
        if len(ds) < 2:
            continue
        mean = {key: float(np.mean([d[key] for d in ds])) for _, key, _ in _COLUMNS}
        # The ratio of the means, not the mean of the ratios (frames weigh the same).
        mean["ratio_to_baseline"] = mean["rms_deg"] / mean["baseline_rms_deg"]
        cells = [_fmt(mean[key], digits) for _, key, digits in _COLUMNS]
        cells[0] = f"**{cells[0]}**"
        rows.append(row([f"**{name}**", "**mean**", "", str(sum(d["n_frames"] for d in ds)),
                         *cells]))
    seed = [f"{SEED_RMS_DEG[0]} / {SEED_RMS_DEG[1]}"] + [""] * (len(_COLUMNS) - 1)
    seed[[c[1] for c in _COLUMNS].index("tracking_fps")] = "~60"
    rows.append(row(["seed (its own data)", "3 subjects x 2 dances", "", "300 each", *seed]))
    return "\n".join(rows)


# ---------------------------------------------------------------------------------------------
# Baseline


def mean_pose(angles: np.ndarray) -> np.ndarray:
    """Per-channel circular mean of joint angles.

    Parameters
    ----------
    angles : (n_frames, n_channels) float
        Radians.

    Returns
    -------
    (n_channels,) float64
        ``atan2(mean sin, mean cos)``: a mean that does not care where the 360-degree wrap sits.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[0] == 0:
        raise ValueError(f"mean_pose: angles must be (n_frames >= 1, n_channels), got "
                         f"{angles.shape}")
    return np.arctan2(np.sin(angles).mean(axis=0), np.cos(angles).mean(axis=0))


def mean_pose_baseline(train_truth, test_truth):
    """Score "the mean training pose for every frame" against a test capture's ground truth.

    The prediction goes through the tracker's own output path
    (:func:`tracker.output.estimates_to_motion` on the test subject's skeleton) with the true
    root position and heading, so only the 40 evaluated channels differ from the truth.

    Parameters
    ----------
    train_truth, test_truth : mocap.Motion
        Ground truth of the training capture and of the test capture.

    Returns
    -------
    tracker.evaluation.Evaluation
    """
    import mocap
    from tracker.evaluation import evaluate
    from tracker.output import PoseEstimates, estimates_to_motion

    mean = mean_pose(mocap.pose_vector(train_truth))
    n = test_truth.n_frames
    position, heading, tilt = mocap.root_trajectory(test_truth)
    estimates = PoseEstimates(
        angles=np.tile(mean, (n, 1)), heading=heading, root_position=position,
        has_estimate=np.ones(n, bool), confidence=np.ones(n), latent=np.zeros((n, 1)), tilt=tilt,
    )
    motion = estimates_to_motion(estimates, test_truth.skeleton, fps=test_truth.fps)
    return evaluate(motion.replace(source="mean training pose"), test_truth)


def nearest_training_pose_rms(train_truth, test_truth) -> float:
    """Mean over test frames of the RMS joint-angle error (degrees, 40 channels, wrapped) of
    the training pose *closest* to each test frame's true pose.

    An oracle, not a tracker (it looks at the answer): it says how close the training data
    come to the test poses at all. A different performer's take of a dance holds postures the
    training performer never made, and a tracker whose poses come from the training data
    cannot do much better than this.

    Parameters
    ----------
    train_truth, test_truth : mocap.Motion

    Returns
    -------
    float
    """
    import mocap

    train = np.rad2deg(mocap.pose_vector(train_truth))
    best = []
    for frame in np.rad2deg(mocap.pose_vector(test_truth)):
        diff = np.mod(frame[None, :] - train + 180.0, 360.0) - 180.0
        best.append(np.sqrt(np.mean(diff**2, axis=1)).min())
    return float(np.mean(best))


# ---------------------------------------------------------------------------------------------
# The run


def _machine() -> dict[str, Any]:
    """Machine, device, thread and dispatch settings (:func:`tracker.runtime.settings`)."""
    from tracker.runtime import settings

    return settings()


@dataclass
class _Run:
    """Mutable book-keeping of one run (private): stage clock, results, figures, report."""

    out: Path
    settings: DemoSettings
    seed: int
    progress: bool
    log: Callable[[str], None]
    start: float = field(default_factory=time.perf_counter)
    stages: list[tuple[str, float]] = field(default_factory=list)
    results: list[SubjectResult] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    machine: dict = field(default_factory=_machine)

    def stage(self, name: str, t0: float) -> float:
        seconds = time.perf_counter() - t0
        self.stages.append((name, seconds))
        self.log(f"[demo] {name}: {seconds:.1f} s")
        return seconds

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def result(self, report: Path) -> DemoResult:
        return DemoResult(out=self.out, report=report, results=tuple(self.results),
                          stages=tuple(self.stages), total_s=self.elapsed(),
                          machine=dict(self.machine), figures=tuple(self.figures),
                          settings=self.settings)


def run_demo(out: str | os.PathLike = "volpose-demo", *, quick: bool = False, seed: int = 0,
             progress: bool = True, settings: DemoSettings | None = None) -> DemoResult:
    """Simulate, train, track and evaluate (see the module docstring); write ``out/report.md``.

    Parameters
    ----------
    out : path-like
        Output folder (created; files already in it are replaced one by one).
    quick : bool
        :data:`QUICK` settings instead of :data:`FULL`.
    seed : int
        Seeds the simulator's noise, the GPDM fit and the particle filter.
    progress : bool
        Progress bars and one line per stage on stdout.
    settings : DemoSettings, optional
        Overrides ``quick`` (tests use smaller sizes).

    Returns
    -------
    DemoResult
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed!r}")
    settings = settings if settings is not None else (QUICK if quick else FULL)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a folder; pick another --out")
    (out / "figures").mkdir(parents=True, exist_ok=True)
    run = _Run(out=out, settings=settings, seed=int(seed), progress=progress,
               log=print if progress else (lambda _msg: None))
    report = out / "report.md"
    for dance in settings.dances:
        _run_dance(run, dance, progress=progress)
    run.machine["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    return run.result(_write_report(run, report, complete=True))


def _run_dance(run: _Run, dance: Dance, *, progress: bool) -> None:
    import mocap
    from carve.capture import open_capture
    from gpdm_jax.model import Model
    from studio.synth import synthesize
    from tracker.tracking import TrackingParams, VolumeTracker
    from tracker.training import train

    s = run.settings
    folder = run.out / dance.name
    folder.mkdir(parents=True, exist_ok=True)
    synth = dict(noise=s.noise, seed=run.seed, progress=progress, width=s.width,
                 height=s.height)

    t0 = time.perf_counter()
    train_dir = folder / "train"
    synthesize(mocap.shipped(dance.train_take), train_dir, subject=dance.train_subject,
               clothing=dance.train_clothing, frames=dance.train_frames, **synth)
    run.stage(f"{dance.name}: synthesise training capture ({_n(dance.train_frames)} frames)", t0)

    t0 = time.perf_counter()
    extra = {} if s.augment is None else {"augment": s.augment}
    model: Model = train([train_dir], max_iters=s.max_iters, seed=run.seed, voxel=s.voxel,
                         progress=progress, **extra)
    model.save(folder / "model.npz")
    run.stage(f"{dance.name}: train (carve, describe, augment, fit GPDM + GPs)", t0)
    train_truth = open_capture(train_dir).ground_truth()

    params = TrackingParams() if s.n_particles is None else TrackingParams(
        n_particles=s.n_particles)
    tracker = VolumeTracker(model, params)
    for k, (subject, clothing) in enumerate(dance.tests):
        t0 = time.perf_counter()
        capture_dir = folder / subject / "capture"
        capture_dir.parent.mkdir(parents=True, exist_ok=True)
        synthesize(mocap.shipped(dance.test_take), capture_dir, subject=subject,
                   clothing=clothing, frames=dance.test_frames, **synth)
        run.stage(f"{dance.name}/{subject}: synthesise test capture "
                  f"({_n(dance.test_frames)} frames)", t0)
        result, track = _track_subject(run, dance, subject, clothing, tracker, capture_dir,
                                       train_truth)
        run.results.append(result)
        if k == 0:
            _dance_figures(run, dance, model, capture_dir, result, track)
        run.figures.append(_per_joint_figure(run, dance, result))
        _write_report(run, run.out / "report.md", complete=False)


def _n(frames: tuple[int, int]) -> int:
    return frames[1] - frames[0]


def _track_subject(run: _Run, dance: Dance, subject: str, clothing: str, tracker,
                   capture_dir: Path, train_truth):
    from carve.capture import open_capture
    from tracker.evaluation import evaluate, write_metrics_json
    from tracker.output import estimates_to_motion, write_estimate, write_frames_json
    from tracker.tracking import track_capture

    folder = capture_dir.parent
    capture = open_capture(capture_dir)
    truth = capture.ground_truth()
    t0 = time.perf_counter()
    track = track_capture(tracker, capture, seed=run.seed, progress=run.progress)
    run.stage(f"{dance.name}/{subject}: track {capture.n_frames} frames (read, carve, "
              "describe, filter)", t0)

    t0 = time.perf_counter()
    est = track.estimates
    # The angles on the test subject's own skeleton, as `volpose track --skeleton` would.
    write_estimate(est, folder / "estimate.bvh", truth.skeleton, fps=capture.fps)
    write_frames_json(est, folder / "frames.json", extra={
        "capture": str(capture_dir), "model": str(run.out / dance.name / "model.npz"),
        "fps": capture.fps, "timings": track.timings,
        "reinitialised": np.flatnonzero(track.reinitialised).tolist()})
    motion = estimates_to_motion(est, truth.skeleton, fps=capture.fps)
    evaluation = evaluate(motion.replace(source=str(folder / "estimate.bvh")), truth)
    write_metrics_json(evaluation, folder / "metrics.json")
    baseline = mean_pose_baseline(train_truth, truth)
    oracle = nearest_training_pose_rms(train_truth, truth)
    run.stage(f"{dance.name}/{subject}: write estimate, evaluate", t0)
    result = SubjectResult(
        dance=dance.name, subject=subject, clothing=clothing, n_frames=capture.n_frames,
        evaluation=evaluation, baseline=baseline, oracle_rms_deg=oracle,
        timings=dict(track.timings),
        n_estimated=est.n_estimated, n_reinitialised=int(np.sum(track.reinitialised)),
        directory=folder)
    run.log(f"[demo] {dance.name}/{subject}: RMS {evaluation.rms_deg:.2f} deg (mean pose "
            f"{baseline.rms_deg:.2f} deg, ratio {result.ratio:.2f}; nearest training pose "
            f"{oracle:.2f} deg), MPJPE "
            f"{evaluation.mpjpe_mm:.1f} mm, heading {evaluation.heading_deg:.1f} deg")
    return result, track


def backmapped_inputs(model, capture, *, progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The raw inputs of the seed's Figure 4: each frame of a capture with ground truth carved,
    described, turned into the body frame by the *true* heading and mapped to the latent space
    by the back-mapping GP alone (no dynamics, no azimuth search).

    Parameters
    ----------
    model : gpdm_jax.model.Model
    capture : path or carve.capture.Capture
        Needs ground truth (for the heading).
    progress : bool

    Returns
    -------
    latent : (n_frames, q) float64
        NaN for frames without a usable hull.
    valid : (n_frames,) bool
    """
    from tracker.tracking import descriptor_params_of
    from tracker.training import training_data

    dp = descriptor_params_of(model)
    meta = model.metadata.get("descriptor", {})
    data = training_data(capture, voxel=float(meta.get("voxel", 0.02)),
                         bins=(dp.nz, dp.na, dp.nr), max_missing=int(meta.get("max_missing", 0)),
                         progress=progress)
    latent = np.full((len(data.valid), model.latent_dim), np.nan)
    latent[data.valid] = model.descriptor_to_latent(data.descriptors[data.valid])[0]
    return latent, np.asarray(data.valid, bool)


def skeleton_strip(estimates, capture, *, view: int = 0, count: int = 6, title: str = ""):
    """The seed's Figure 3 for a tracked capture: ``count`` frames of camera ``view`` with the
    estimated skeleton (on the test subject's bones, at the estimated root) and the truth.

    Parameters
    ----------
    estimates : tracker.output.PoseEstimates
    capture : path or carve.capture.Capture
        With ground truth.
    view : int
    count : int
    title : str

    Returns
    -------
    matplotlib.figure.Figure or None
        None when no frame has an estimate.
    """
    import mocap
    from carve.capture import open_capture
    from tracker.figures import skeleton_strip_figure, strip_frames
    from tracker.output import estimates_to_motion

    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    truth = cap.ground_truth()
    if truth is None:
        raise ValueError(f"{cap.root}: the capture has no ground truth to draw")
    if not 0 <= view < len(cap.cameras):
        raise ValueError(f"{cap.root}: no camera {view}; it has {len(cap.cameras)}")
    frames = strip_frames(estimates.has_estimate, count)
    if frames.size == 0:
        return None
    sils = np.stack([cap.read_frame(int(i))[view] for i in frames])
    est_kin = mocap.forward_kinematics(estimates_to_motion(estimates, truth.skeleton,
                                                           fps=cap.fps))
    true_kin = mocap.forward_kinematics(truth)
    return skeleton_strip_figure(sils, cap.cameras[view], frames.tolist(),
                                 est_kin.positions[frames], true_kin.positions[frames],
                                 est_kin.parents, truth_parents=true_kin.parents, title=title)


def _dance_figures(run: _Run, dance: Dance, model, capture_dir: Path, result: SubjectResult,
                   track) -> None:
    """The latent-space tracking plot and the skeleton strip of one test subject."""
    from tracker.figures import latent_figure, save_figure

    s = run.settings
    figures = run.out / "figures"
    t0 = time.perf_counter()
    backmapped, valid = backmapped_inputs(model, capture_dir, progress=run.progress)
    est = track.estimates
    fig = latent_figure(
        np.asarray(model.gpdm.latent), backmapped, est.latent,
        training_lengths=model.metadata.get("training", {}).get("sequences"),
        backmapped_valid=valid, tracked_valid=est.has_estimate,
        title=(f"{dance.name}: training {dance.train_take} ({dance.train_subject}), test "
               f"{dance.test_take} ({result.subject}, {result.clothing})"))
    run.figures.append(save_figure(fig, figures / f"latent_{dance.name}.png"))
    fig = skeleton_strip(est, capture_dir, view=s.strip_view, count=s.strip_count,
                         title=f"{dance.name} / {result.subject}, camera {s.strip_view}: "
                               "estimate (red), ground truth (green)")
    if fig is not None:
        run.figures.append(save_figure(fig, figures / f"skeletons_{dance.name}.png"))
    run.stage(f"{dance.name}: figures (back-map {int(valid.sum())} test frames, strip)", t0)


def _per_joint_figure(run: _Run, dance: Dance, result: SubjectResult) -> Path:
    from tracker.plots import plot_per_joint

    return plot_per_joint(result.evaluation,
                          run.out / "figures" / f"per_joint_{dance.name}_{result.subject}.png")


# ---------------------------------------------------------------------------------------------
# The report


def _write_report(run: _Run, path: Path, *, complete: bool) -> Path:
    from tracker.output import atomic_text

    s = run.settings
    total = run.elapsed()
    done, planned = len(run.results), s.n_tests
    lines = ["# volpose demo", ""]
    if not complete:
        lines += [f"**Partial run**: {done} of {planned} test captures done so far "
                  f"({total:.0f} s).", ""]
    lines += [
        "Train on one simulated subject, track other subject presets (DESIGN.md section 9), on "
        "the CMU mocap volpose ships, simulated in the studio: 8 cameras "
        f"{s.width}x{s.height}, silhouette noise `{s.noise}`; carving {s.voxel * 100:g} cm "
        f"voxels; GPDM budget {s.max_iters} evaluations; seed {run.seed}.",
        "",
    ]
    for d in s.dances:
        a, b = d.train_frames
        c, e = d.test_frames
        tests = ", ".join(f"{subject} ({clothing})" for subject, clothing in d.tests)
        lines.append(f"- **{d.name}**: train on {d.train_take} frames {a}:{b} as "
                     f"{d.train_subject} ({d.train_clothing}); test on {d.test_take} frames "
                     f"{c}:{e} as {tests}.")
    lines += [
        "",
        "## Results",
        "",
        results_table(run.results),
        "",
        "- **RMS**: mean over frames of the RMS joint-angle error over the 40 evaluated "
        "channels (wrapped to [-180, 180)), the seed's headline metric. **MPJPE**: 18 evaluated "
        "joints on the test subject's skeleton, root translation and heading aligned. "
        "**heading**: mean absolute root-yaw error.",
        "- **mean-pose RMS**: predicting the mean training pose for every frame (what a "
        "tracker that learned nothing scores); **ratio** = RMS / mean-pose RMS.",
        "- **nearest training pose**: an oracle that picks, knowing the truth, the training "
        "pose closest to each test frame: how near the training data come to the test poses "
        "at all (another performer's take holds postures the training performer never made); "
        "a tracker whose poses come from the training data cannot do much better.",
        "- **tracking fps**: the jitted filter step + pose regression per frame (median after "
        "the first frame); **end-to-end fps (wall)**: frames per wall-clock second of the whole "
        "loop after the first frame, from the PNG files (read + carve + describe + track, "
        "carving of the next frame overlapping the tracking of this one).",
        f"- The seed reported {SEED_RMS_DEG[0]} and {SEED_RMS_DEG[1]} degrees on its two "
        "dances: real multi-camera captures of other performers with a mocap suit as ground "
        "truth. The data differ (simulated studio, CMU takes, other subjects), so compare "
        "the order of magnitude, not the digits.",
        "",
        "## Time per stage (wall clock)",
        "",
        "| stage | seconds |",
        "|---|---:|",
    ]
    lines += [f"| {name} | {sec:.1f} |" for name, sec in run.stages]
    lines += [f"| **total** | **{total:.1f}** |", ""]
    if complete and s == FULL:
        verdict = "within" if total <= FULL_BUDGET_S else "OVER"
        lines += [f"Total {total / 60:.1f} min: {verdict} the {FULL_BUDGET_S / 60:.0f}-minute "
                  "budget of the full demo.", ""]
    elif complete:
        lines += [f"Total {total / 60:.1f} min ({'quick' if s == QUICK else 'custom'} "
                  "settings).", ""]
    m = run.machine
    lines += [
        "## Machine",
        "",
        f"- {m['cores']} cores, JAX {m['jax_version']} backend `{m['jax_backend']}` "
        f"({', '.join(m['jax_devices'])})",
        f"- {m['platform']}, Python {m['python']}",
        f"- load average at start {m['load_average_start']}"
        + (f", at end {m['load_average_end']}" if "load_average_end" in m else "")
        + " (a shared machine runs slower than these cores alone would)",
        "",
        "## Figures",
        "",
    ]
    captions = {
        "latent": "Latent-space tracking (the seed's Figure 4): the learned training "
                  "trajectory (grey), each test frame's descriptor back-mapped alone with the "
                  "true heading (blue dots, no dynamics), and the tracked estimates (red).",
        "skeletons": "Estimated (red) and true (green) skeletons projected into one camera's "
                     "silhouettes (the seed's Figure 3).",
        "per_joint": "Per-joint RMS joint-angle and geodesic errors.",
    }
    for fig in run.figures:
        kind = fig.stem.split("_")[0] if not fig.stem.startswith("per_joint") else "per_joint"
        lines += [f"![{fig.stem}](figures/{fig.name})", "", f"*{fig.stem}*: {captions[kind]}",
                  ""]
    lines += [
        "## Files",
        "",
        "Per dance: `<dance>/train/` (training capture), `<dance>/model.npz`; per test "
        "subject: `<dance>/<subject>/capture/`, `estimate.bvh` (on the test subject's "
        "skeleton), `frames.json`, `metrics.json`. All numbers: `results.json`.",
        "",
    ]
    atomic_text(run.out / "results.json", json.dumps(_results_doc(run, complete), indent=1,
                                                      allow_nan=False) + "\n")
    return atomic_text(path, "\n".join(lines))


def _results_doc(run: _Run, complete: bool) -> dict[str, Any]:
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    return clean({
        "complete": complete,
        "total_s": run.elapsed(),
        "seed": run.seed,
        "settings": asdict(run.settings),
        "machine": run.machine,
        "stages": [{"stage": n, "seconds": s} for n, s in run.stages],
        "results": [r.to_dict() for r in run.results],
        "seed_reported_rms_deg": list(SEED_RMS_DEG),
        "figures": [str(f) for f in run.figures],
    })
