"""``volpose demo``: the whole story on the mocap the package ships.

For each of two dances, the studio simulator (:func:`studio.synth.synthesize`) renders a
training capture of one subject in loose clothing and test captures of the three other subject
presets, dancing a *different performer's* take of the same dance; a model is trained on the
training capture (:func:`tracker.training.train`), each test capture is tracked live-style
(:class:`tracker.tracking.VolumeTracker`, :func:`tracker.live.track_capture`) and scored
against its ground truth (:func:`tracker.evaluation.evaluate`, docs/formats.md "Metrics"):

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

Next to the tracker stand the baselines of :mod:`tracker.baselines`: the mean training pose
for every frame (what a tracker that learned nothing scores; the ratio of the two errors is
the gain) and the nearest training pose (an oracle). The figures come from
:mod:`tracker.figures`, the report from :mod:`tracker.report`. Everything lands under one
folder::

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

import os
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tracker.clock import StageClock
from tracker.report import SubjectResult, results_table, write_report

__all__ = [
    "Dance",
    "DemoSettings",
    "SubjectResult",
    "DemoResult",
    "CHICKEN",
    "SALSA",
    "FULL",
    "QUICK",
    "FULL_BUDGET_S",
    "run_demo",
    "results_table",
]

#: Wall-clock budget (seconds) of the full demo on a 2-core machine; the report says whether a
#: full run stayed within it.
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
        Budget of the GPDM fit, in objective evaluations (``TrainingParams.evaluations``).
    n_particles : int or None
        Particles of the tracker (None: ``TrackingParams()``'s default).
    augment : int or None
        Augmentation bodies per training capture (``TrainingParams.augment``; None: its
        default).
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

#: The protocol of the module docstring at the studio's resolution.
FULL = DemoSettings(dances=(CHICKEN, SALSA))

#: A small run (``--quick``): one dance, 60 training frames, one test subject of 40 frames
#: (1.3 s), half-size images, 3 cm voxels and a short GPDM fit. The windows skip the first
#: second, where both performers still stand.
QUICK = DemoSettings(
    dances=(replace(CHICKEN, train_frames=(40, 100), test_frames=(50, 90),
                    tests=(("tall", "skirt"),)),),
    width=512, height=384, voxel=0.03, max_iters=60,
)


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


# ---------------------------------------------------------------------------------------------
# The run


def _machine() -> dict:
    """Machine, device, thread and dispatch settings (:func:`tracker.runtime.settings`)."""
    from tracker.runtime import settings

    return settings()


@dataclass
class _Run:
    """Mutable book-keeping of one run (private): stage clock, results, figures."""

    out: Path
    settings: DemoSettings
    seed: int
    progress: bool
    clock: StageClock
    results: list[SubjectResult] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    unconverged: list[str] = field(default_factory=list)
    machine: dict = field(default_factory=_machine)

    @property
    def kind(self) -> str:
        """Which settings run: "full", "quick" or "custom"."""
        if self.settings == FULL:
            return "full"
        return "quick" if self.settings == QUICK else "custom"

    def write_report(self, *, complete: bool) -> Path:
        return write_report(self.out, settings=self.settings, seed=self.seed, clock=self.clock,
                            results=self.results, figures=self.figures, machine=self.machine,
                            unconverged=self.unconverged, complete=complete, kind=self.kind,
                            budget_s=FULL_BUDGET_S)

    def result(self, report: Path) -> DemoResult:
        return DemoResult(out=self.out, report=report, results=tuple(self.results),
                          stages=tuple(self.clock.stages), total_s=self.clock.elapsed(),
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
               clock=StageClock("demo", quiet=not progress))
    for dance in settings.dances:
        _run_dance(run, dance)
    run.machine["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    return run.result(run.write_report(complete=True))


def _run_dance(run: _Run, dance: Dance) -> None:
    import mocap
    from carve.capture import open_capture
    from carve.hull import CarvingParams
    from studio.synth import synthesize
    from tracker.figures import plot_per_joint
    from tracker.params import TrackingParams, TrainingParams
    from tracker.tracking import VolumeTracker
    from tracker.training import NotConvergedWarning, train

    s, clock = run.settings, run.clock
    folder = run.out / dance.name
    folder.mkdir(parents=True, exist_ok=True)
    synth = dict(noise=s.noise, seed=run.seed, progress=run.progress, width=s.width,
                 height=s.height)

    train_dir = folder / "train"
    with clock.stage(f"{dance.name}: synthesise training capture ({_n(dance.train_frames)} "
                     "frames)"):
        synthesize(mocap.shipped(dance.train_take), train_dir, subject=dance.train_subject,
                   clothing=dance.train_clothing, frames=dance.train_frames, **synth)

    extra = {} if s.augment is None else {"augment": s.augment}
    params = TrainingParams(evaluations=s.max_iters, seed=run.seed, **extra)
    with clock.stage(f"{dance.name}: train (carve, describe, augment, fit GPDM + GPs)"):
        with warnings.catch_warnings():
            # Reported instead (the report names the dance): small budgets end the fit early.
            warnings.simplefilter("ignore", NotConvergedWarning)
            model = train([train_dir], params, carving=CarvingParams(voxel=s.voxel),
                          progress=run.progress)
        model.save(folder / "model.npz")
    if model.metadata.get("training", {}).get("stages", {}).get("gpdm", {}).get(
            "converged") is False:
        run.unconverged.append(dance.name)
        clock.log(f"[demo] {dance.name}: the GPDM fit used its whole budget of {s.max_iters} "
                  "evaluations without converging")
    train_truth = open_capture(train_dir).ground_truth()

    tracking = TrackingParams() if s.n_particles is None else TrackingParams(
        n_particles=s.n_particles)
    tracker = VolumeTracker(model, tracking)
    for k, (subject, clothing) in enumerate(dance.tests):
        capture_dir = folder / subject / "capture"
        capture_dir.parent.mkdir(parents=True, exist_ok=True)
        with clock.stage(f"{dance.name}/{subject}: synthesise test capture "
                         f"({_n(dance.test_frames)} frames)"):
            synthesize(mocap.shipped(dance.test_take), capture_dir, subject=subject,
                       clothing=clothing, frames=dance.test_frames, **synth)
        result, track = _track_subject(run, dance, subject, clothing, tracker, capture_dir,
                                       train_truth, keep_descriptors=k == 0)
        run.results.append(result)
        if k == 0:
            _dance_figures(run, dance, model, capture_dir, result, track)
        run.figures.append(plot_per_joint(
            result.evaluation, run.out / "figures" / f"per_joint_{dance.name}_{subject}.png"))
        run.write_report(complete=False)


def _n(frames: tuple[int, int]) -> int:
    return frames[1] - frames[0]


def _track_subject(run: _Run, dance: Dance, subject: str, clothing: str, tracker,
                   capture_dir: Path, train_truth, *, keep_descriptors: bool):
    from carve.capture import open_capture
    from tracker.baselines import floors_of, mean_pose_baseline
    from tracker.evaluation import evaluate, write_metrics_json
    from tracker.live import track_capture
    from tracker.output import estimates_to_motion, write_estimate, write_frames_json

    clock = run.clock
    folder = capture_dir.parent
    capture = open_capture(capture_dir)
    truth = capture.ground_truth()
    with clock.stage(f"{dance.name}/{subject}: track {capture.n_frames} frames (read, carve, "
                     "describe, filter)"):
        track = track_capture(tracker, capture, seed=run.seed, progress=run.progress,
                              keep_descriptors=keep_descriptors)

    with clock.stage(f"{dance.name}/{subject}: write estimate, evaluate"):
        est = track.estimates
        # The angles on the test subject's own skeleton, as `volpose track --skeleton` would.
        write_estimate(est, folder / "estimate.bvh", truth.skeleton, fps=capture.fps)
        write_frames_json(est, folder / "frames.json", extra={
            "capture": str(capture_dir), "model": str(run.out / dance.name / "model.npz"),
            "fps": capture.fps, "timings": track.timings,
            "reinitialised": np.flatnonzero(track.reinitialised).tolist()})
        motion = estimates_to_motion(est, truth.skeleton, fps=capture.fps)
        evaluation = evaluate(motion.replace(source=str(folder / "estimate.bvh")), truth)
        baseline = mean_pose_baseline(train_truth, truth)
        floors = floors_of([train_truth], truth)
        write_metrics_json(evaluation, folder / "metrics.json", floors=floors)
    result = SubjectResult(
        dance=dance.name, subject=subject, clothing=clothing, n_frames=capture.n_frames,
        evaluation=evaluation, baseline=baseline, floors=floors,
        timings=dict(track.timings),
        n_estimated=est.n_estimated, n_reinitialised=int(np.sum(track.reinitialised)),
        directory=folder)
    clock.log(f"[demo] {dance.name}/{subject}: RMS {evaluation.rms_deg:.2f} deg (mean pose "
              f"{baseline.rms_deg:.2f} deg, ratio {result.ratio:.2f}; nearest training pose "
              f"{floors.nearest:.2f} deg), MPJPE {evaluation.mpjpe_mm:.1f} mm, heading "
              f"{evaluation.heading_deg:.1f} deg ({100 * evaluation.turned_share:.0f}% turned "
              "round)")
    return result, track


def _dance_figures(run: _Run, dance: Dance, model, capture_dir: Path, result: SubjectResult,
                   track) -> None:
    """Save the latent-space tracking plot and the skeleton strip of one test subject."""
    from carve.capture import open_capture
    from tracker.figures import latent_tracking_figure, save_figure, skeleton_strip

    s = run.settings
    figures = run.out / "figures"
    with run.clock.stage(f"{dance.name}: figures (latent space, skeleton strip)"):
        capture = open_capture(capture_dir)
        fig = latent_tracking_figure(
            model, track.estimates, track.descriptors, capture.ground_truth(),
            title=(f"{dance.name}: training {dance.train_take} ({dance.train_subject}), test "
                   f"{dance.test_take} ({result.subject}, {result.clothing})"))
        run.figures.append(save_figure(fig, figures / f"latent_{dance.name}.png"))
        fig = skeleton_strip(track.estimates, capture, view=s.strip_view, count=s.strip_count,
                             title=f"{dance.name} / {result.subject}, camera {s.strip_view}: "
                                   "estimate (red), ground truth (green)")
        if fig is not None:
            run.figures.append(save_figure(fig, figures / f"skeletons_{dance.name}.png"))
