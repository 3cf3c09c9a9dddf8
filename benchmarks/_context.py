"""The data layer of ``volpose bench``: captures, models and described test sequences.

One :class:`Context` per run holds what the suites share, so that every method of a suite sees
the *same* captures and the *same* descriptors, and nothing is computed twice in a run:

- :meth:`Context.capture` synthesises a capture (:func:`studio.synth.synthesize`) into
  ``DIR/captures/<name>/``, deterministically from the run's seed, or **reuses** it when a
  complete one with the same specification is already there (a rerun skips the simulator);
- :meth:`Context.model` trains a model with :func:`tracker.training.train` (cached per capture
  and settings for the run; models are never reused across runs, so a change of volpose's
  training defaults shows in the next run);
- :meth:`Context.test_sets` carves and describes each test capture once per carving setting
  (:func:`descriptor.sequence.capture_frames`), for every descriptor setting asked for, giving
  the tracker's observations (:func:`tracker.volume_model.observation_from_descriptor`), the
  hull centroids and the ground truth.

The run's stage times are a :class:`tracker.clock.StageClock` (``ctx.clock``); every file is
written atomically (:func:`carve.files.atomic_text`).
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from carve.files import atomic_text
from tracker.clock import StageClock

__all__ = ["CaptureSpec", "TestSet", "Context", "machine_info", "load_average", "xla_threads",
           "load_text", "descriptor_key", "resolve_training", "take_file", "BENCH_MOCAP"]

#: Version of the capture specification files (``DIR/captures/<name>.spec.json``).
SPEC_VERSION = 1

#: The CMU takes of the held-out test protocols (not installed with the package; README there).
BENCH_MOCAP = Path(__file__).resolve().parent / "data" / "mocap"


def take_file(take: str) -> tuple[Path, Path | None]:
    """The motion file of a CMU take, and its skeleton where it does not lie beside it.

    Parameters
    ----------
    take : str
        A take the package ships (``mocap.SHIPPED_TAKES``) or one in :data:`BENCH_MOCAP`.

    Returns
    -------
    motion : Path
    skeleton : Path or None
        The shipped ASF of the take's subject when :data:`BENCH_MOCAP` has none.
    """
    import mocap

    if take in mocap.SHIPPED_TAKES:
        return mocap.shipped(take), None
    path = BENCH_MOCAP / take
    if not path.is_file():
        shipped = ", ".join(mocap.SHIPPED_TAKES)
        raise FileNotFoundError(f"{take}: neither shipped with volpose ({shipped}) nor in "
                                f"{BENCH_MOCAP}")
    beside = BENCH_MOCAP / f"{take.split('_')[0]}.asf"
    return path, None if beside.is_file() else mocap.shipped(beside.name)


@dataclass(frozen=True, slots=True)
class CaptureSpec:
    """Everything that determines a simulated capture.

    Parameters
    ----------
    take : str
        CMU take (:func:`take_file`).
    frames : (int, int)
        Capture frames ``A:B`` at 30 fps.
    subject, clothing, noise : str
        ``studio.SUBJECTS`` preset, ``studio.CLOTHING`` and ``studio.NOISE_LEVELS`` names.
    width, height : int
        Image size of every camera.
    seed : int
        Seed of the simulator's noise.
    """

    take: str
    frames: tuple[int, int]
    subject: str
    clothing: str
    noise: str
    width: int
    height: int
    seed: int

    @property
    def name(self) -> str:
        """Folder name: unique per specification, so quick and full runs can share a DIR."""
        stem = Path(self.take).stem
        a, b = self.frames
        return (f"{stem}_{a}-{b}_{self.subject}_{self.clothing}_{self.noise}_"
                f"{self.width}x{self.height}_s{self.seed}")

    @property
    def n_frames(self) -> int:
        return self.frames[1] - self.frames[0]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["frames"] = list(self.frames)
        d["version"] = SPEC_VERSION
        return d


@dataclass(frozen=True, slots=True, eq=False)
class TestSet:
    """One test capture carved and described for one descriptor setting.

    Attributes
    ----------
    spec : CaptureSpec
    keys : (n_frames, capacity) int32
        The tracker's observations (:class:`tracker.volume_model.VolumeObservation` keys),
        padded with ``PAD_KEY``.
    n : (n_frames,) int32
        Surface voxels per frame.
    valid : (n_frames,) bool
        Frames with a usable hull.
    centroids : (n_frames, 3) float64
        Hull centroids; a frame without a hull takes the last known one (0 before any).
    truth : mocap.Motion
        Ground truth.
    fps : float
    """

    spec: CaptureSpec
    keys: np.ndarray
    n: np.ndarray
    valid: np.ndarray
    centroids: np.ndarray
    truth: Any
    fps: float

    @property
    def n_frames(self) -> int:
        return int(self.keys.shape[0])


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (empty where the platform has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover - not on every platform
        return []


def machine_info() -> dict[str, Any]:
    """Machine, device, thread and dispatch settings of this process (for every report):
    :func:`tracker.runtime.settings`, plus the short keys the suites' tables print
    (``cpu_count``, ``device``, ``jax``)."""
    from tracker.runtime import settings

    s = settings()
    return {**s, "cpu_count": s["cores"], "device": s["jax_devices"][0], "jax": s["jax_version"]}


def xla_threads(machine: dict[str, Any]) -> str:
    """The XLA thread setting of a :func:`machine_info` record, for a table's header."""
    flags = machine["xla_flags"]
    return f"XLA_FLAGS={flags}" if flags else "XLA's default thread pools (all cores)"


def load_text(values: Sequence[float]) -> str:
    """The 1-minute figure of a :func:`load_average` record ("n/a" where there is none)."""
    return f"{values[0]:.1f}" if values else "n/a"


@dataclass
class Context:
    """What one ``volpose bench`` run shares between its suites (see the module docstring).

    Parameters
    ----------
    out : Path
        The run's folder.
    seed : int
        Seeds the simulator, the fits and the trackers.
    progress : bool
        Progress bars and one line per stage on stdout.
    log : callable
        Where the lines go (default ``print``; nothing without ``progress``).

    Attributes
    ----------
    clock : tracker.clock.StageClock
        The run's stage times (``ctx.clock.record(name, t0)``, ``ctx.clock.stages``).
    reused, synthesised : list of str
        Captures found complete, and captures simulated.
    checkpoint : callable or None
        Called with (suite, partial document) as a suite finishes a part (bench writes it).
    """

    out: Path
    seed: int = 0
    progress: bool = True
    log: Callable[[str], None] = print
    clock: StageClock = field(init=False)
    reused: list[str] = field(default_factory=list)
    synthesised: list[str] = field(default_factory=list)
    checkpoint: Callable[[str, dict], None] | None = None
    _models: dict = field(default_factory=dict, repr=False)
    _tests: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.progress:
            self.log = lambda _msg: None
        self.clock = StageClock("bench", log=self.log)

    # -- captures ---------------------------------------------------------------------------

    def capture(self, spec: CaptureSpec) -> Path:
        """The capture folder of ``spec``: reused when complete, else synthesised."""
        from carve.capture import open_capture
        from studio.synth import synthesize

        folder = self.out / "captures"
        path = folder / spec.name
        spec_path = folder / f"{spec.name}.spec.json"
        if self._complete(path, spec_path, spec):
            if spec.name not in self.reused:
                self.reused.append(spec.name)
                self.log(f"[bench] reusing capture {spec.name} (already complete in {folder})")
            return path
        folder.mkdir(parents=True, exist_ok=True)
        spec_path.unlink(missing_ok=True)  # the spec is written only once the capture is whole
        t0 = time.perf_counter()
        source, skeleton = take_file(spec.take)
        synthesize(source, path, skeleton=skeleton, subject=spec.subject, clothing=spec.clothing,
                   frames=spec.frames, seed=spec.seed, noise=spec.noise, width=spec.width,
                   height=spec.height, progress=self.progress)
        cap = open_capture(path)
        if cap.n_frames != spec.n_frames:
            raise ValueError(f"{path}: the simulator wrote {cap.n_frames} frames, expected "
                             f"{spec.n_frames}; is {spec.take} long enough for frames "
                             f"{spec.frames[0]}:{spec.frames[1]}?")
        atomic_text(spec_path, json.dumps(spec.to_json(), indent=1) + "\n")
        self.synthesised.append(spec.name)
        self.clock.record(f"synthesise {spec.name} ({spec.n_frames} frames)", t0)
        return path

    @staticmethod
    def _complete(path: Path, spec_path: Path, spec: CaptureSpec) -> bool:
        from carve.capture import open_capture

        if not (path.is_dir() and spec_path.is_file()):
            return False
        try:
            if json.loads(spec_path.read_text()) != spec.to_json():
                return False
            cap = open_capture(path)
            return cap.n_frames == spec.n_frames and cap.ground_truth() is not None
        except (OSError, ValueError):
            return False

    # -- models -----------------------------------------------------------------------------

    def model(self, capture: Path | Sequence[Path], *, voxel: float, max_iters: int,
              bins: tuple[int, int, int] | None = None, latent_dim: int | None = None,
              augment: int | None = None):
        """Train (or return this run's already trained) model on one capture or several.

        ``voxel``: :attr:`carve.hull.CarvingParams.voxel`; ``max_iters``: the GPDM budget
        (:attr:`tracker.params.TrainingParams.evaluations`); ``bins`` / ``latent_dim`` /
        ``augment`` None: volpose's defaults (:func:`resolve_training`). The budgets of a bench
        run are small on purpose: a fit that ends on its budget is said in the stage's line,
        not raised (:class:`tracker.training.NotConvergedWarning`).

        Returns
        -------
        model : gpdm_jax.model.Model
        train_s : float
            Wall seconds of the training call (0 when the model was already trained).
        """
        from carve.hull import CarvingParams
        from descriptor.cylindrical import DescriptorParams
        from tracker.params import TrainingParams
        from tracker.training import NotConvergedWarning, train

        kw = resolve_training(bins, latent_dim, augment)
        params = TrainingParams(latent_dim=kw["latent_dim"], evaluations=max_iters,
                                seed=self.seed, augment=kw["augment"])
        carving = CarvingParams(voxel=voxel)
        descriptor = DescriptorParams(*kw["bins"])
        captures = [capture] if isinstance(capture, str | os.PathLike) else list(capture)
        key = (tuple(str(c) for c in captures), params, carving, descriptor)
        if key in self._models:
            return self._models[key][0], 0.0
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotConvergedWarning)
            model = train(captures, params, carving=carving, descriptor=descriptor,
                          progress=self.progress)
        gpdm = model.metadata.get("training", {}).get("stages", {}).get("gpdm", {})
        b = descriptor.bins
        seconds = self.clock.record(
            f"train on {' + '.join(Path(c).name for c in captures)} (descriptor "
            f"{b[0]}x{b[1]}x{b[2]}, latent "
            f"{params.latent_dim}, {params.augment} augmentation bodies, {max_iters} "
            "evaluations" + ("; the budget ended the fit" if gpdm.get("converged") is False
                             else "") + ")", t0)
        self._models[key] = (model, seconds)
        return model, seconds

    # -- test sequences ---------------------------------------------------------------------

    def test_sets(self, captures: Sequence[tuple[CaptureSpec, Path]], models: Sequence
                  ) -> dict[tuple, list[TestSet]]:
        """Carve every test capture once per carving setting and describe it for each model's
        descriptor setting (:func:`tracker.settings.settings_of`).

        Parameters
        ----------
        captures : sequence of (CaptureSpec, Path)
        models : sequence of gpdm_jax.model.Model

        Returns
        -------
        dict
            :func:`descriptor_key` of a model -> one :class:`TestSet` per capture, in order.
        """
        wanted: dict[tuple, Any] = {}
        for m in models:
            wanted.setdefault(descriptor_key(m), m)
        for spec, path in captures:
            missing = [k for k in wanted if (spec.name, k) not in self._tests]
            if missing:
                self._describe(spec, path, missing)
        return {k: [self._tests[(spec.name, k)] for spec, _ in captures] for k in wanted}

    def _describe(self, spec: CaptureSpec, path: Path, keys: list[tuple]) -> None:
        from tqdm import tqdm

        from carve.capture import open_capture
        from descriptor.cylindrical import describe
        from descriptor.sequence import capture_frames, usable
        from tracker.volume_model import PAD_KEY, observation_from_descriptor

        t0 = time.perf_counter()
        cap = open_capture(path)
        truth = cap.ground_truth()
        if truth is None:
            raise ValueError(f"{path}: the test capture has no ground truth; delete the folder "
                             "so that the benchmark simulates it again")
        # Descriptor settings that carve alike share one carving pass: the first is described
        # by the loop, the others from the same hull.
        by_carving: dict[Any, list] = {}
        for k in keys:
            by_carving.setdefault(k[1], []).append(k)
        for carving, group in by_carving.items():
            rows: dict[tuple, list] = {k: [] for k in group}
            centroids = np.full((cap.n_frames, 3), np.nan)
            frames = capture_frames(cap, carving, group[0][0], pipeline=True)
            try:
                for f in tqdm(frames, total=cap.n_frames, desc=f"describe {spec.name}",
                              unit="frame", disable=not self.progress):
                    for j, k in enumerate(group):
                        d = f.descriptor if j == 0 else describe(f.grid, k[0])
                        ok = f.usable if j == 0 else usable(d)
                        obs = observation_from_descriptor(d, k[0].capacity)
                        rows[k].append((np.asarray(obs.keys), int(obs.n), ok))
                        if ok:
                            centroids[f.index] = d.centroid
            finally:
                frames.close()
            filled = _fill_centroids(centroids)
            for k in group:
                width = max(len(r[0]) for r in rows[k])
                keys_ = np.full((cap.n_frames, width), PAD_KEY, np.int32)
                for i, (kk, _, _) in enumerate(rows[k]):
                    keys_[i, :len(kk)] = kk
                self._tests[(spec.name, k)] = TestSet(
                    spec=spec, keys=keys_,
                    n=np.array([r[1] for r in rows[k]], np.int32),
                    valid=np.array([r[2] for r in rows[k]], bool),
                    centroids=filled, truth=truth, fps=float(cap.fps))
        bins = ", ".join("{}x{}x{}".format(*k[0].bins) for k in keys)
        self.clock.record(f"carve + describe {spec.name} ({cap.n_frames} frames; descriptors "
                          f"{bins})", t0)


def _fill_centroids(centroids: np.ndarray) -> np.ndarray:
    """A frame without a hull takes the last known centroid (the person stood there), as
    :func:`tracker.live.track_capture` does."""
    out = centroids.copy()
    for i in range(1, len(out)):
        if np.isnan(out[i, 0]):
            out[i] = out[i - 1]
    return np.where(np.isnan(out), 0.0, out)


def descriptor_key(model) -> tuple:
    """What a test set depends on: the model's descriptor and carving settings,
    ``(DescriptorParams, CarvingParams)`` (:func:`tracker.settings.settings_of`)."""
    from tracker.settings import settings_of

    s = settings_of(model)
    return (s.descriptor, s.carving)


def resolve_training(bins: tuple[int, int, int] | None = None, latent_dim: int | None = None,
                     augment: int | None = None) -> dict[str, Any]:
    """``{"bins", "latent_dim", "augment"}`` of a bench model, None replaced by volpose's
    defaults (:class:`descriptor.DescriptorParams`, :class:`tracker.params.TrainingParams`),
    so that a change of the defaults shows here; checked by those classes."""
    from descriptor.cylindrical import DescriptorParams
    from tracker.params import TrainingParams

    if bins is not None and len(bins) != 3:
        raise ValueError(f"descriptor bins must be three counts (nz, na, nr), got {bins}")
    d = DescriptorParams() if bins is None else DescriptorParams(*bins)
    default = TrainingParams()
    t = TrainingParams(latent_dim=default.latent_dim if latent_dim is None else latent_dim,
                       augment=default.augment if augment is None else augment)
    return {"bins": d.bins, "latent_dim": t.latent_dim, "augment": t.augment}
