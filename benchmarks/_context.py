"""The data layer of ``volpose bench``: captures, models and described test sequences.

One :class:`Context` per run holds what the suites share, so that every method of a suite sees
the *same* captures and the *same* descriptors, and nothing is computed twice in a run:

- :meth:`Context.capture` synthesises a capture (:func:`studio.synth.synthesize`) into
  ``DIR/captures/<name>/``, deterministically from the run's seed, or **reuses** it when a
  complete one with the same specification is already there (a rerun skips the simulator);
- :meth:`Context.model` trains a model with :func:`tracker.training.train` (cached per capture
  and settings for the run; models are never reused across runs, so a change of volpose's
  training defaults shows in the next run);
- :meth:`Context.test_sets` carves each test frame once (:func:`carve.hull.carve`) and
  describes it with every descriptor setting asked for (:func:`descriptor.describe`), giving
  the tracker's observations (:func:`tracker.tracking.observation_from_descriptor`), the hull
  centroids and the ground truth.

Every file is written atomically (temporary name, then ``os.replace``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CaptureSpec", "TestSet", "Context", "machine_info", "atomic_text", "load_average"]

#: Version of the capture specification files (``DIR/captures/<name>.spec.json``).
SPEC_VERSION = 1


@dataclass(frozen=True, slots=True)
class CaptureSpec:
    """Everything that determines a simulated capture.

    Parameters
    ----------
    take : str
        Shipped CMU take (``mocap.shipped``).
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


def atomic_text(path: Path, text: str) -> Path:
    """:func:`tracker.output.atomic_text`, creating the folder first."""
    from tracker.output import atomic_text as write

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write(path, text)


def _dparams_key(dp) -> tuple:
    return (dp.nz, dp.na, dp.nr, dp.r_max, dp.radius_edges, dp.capacity)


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
    """

    out: Path
    seed: int = 0
    progress: bool = True
    log: Callable[[str], None] = print
    start: float = field(default_factory=time.perf_counter)
    stages: list[tuple[str, float]] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    synthesised: list[str] = field(default_factory=list)
    #: Called with (suite, partial document) as a suite finishes a part (bench writes it).
    checkpoint: Callable[[str, dict], None] | None = None
    _models: dict = field(default_factory=dict, repr=False)
    _tests: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.progress:
            self.log = lambda _msg: None

    def stage(self, name: str, t0: float) -> float:
        """Record a stage that started at ``t0`` (``time.perf_counter``) and print it."""
        seconds = time.perf_counter() - t0
        self.stages.append((name, seconds))
        self.log(f"[bench {self.elapsed():6.1f} s] {name}: {seconds:.1f} s")
        return seconds

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    # -- captures ---------------------------------------------------------------------------

    def capture(self, spec: CaptureSpec) -> Path:
        """The capture folder of ``spec``: reused when complete, else synthesised."""
        import mocap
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
        synthesize(mocap.shipped(spec.take), path, subject=spec.subject, clothing=spec.clothing,
                   frames=spec.frames, seed=spec.seed, noise=spec.noise, width=spec.width,
                   height=spec.height, progress=self.progress)
        cap = open_capture(path)
        if cap.n_frames != spec.n_frames:
            raise ValueError(f"{path}: the simulator wrote {cap.n_frames} frames, expected "
                             f"{spec.n_frames}; is {spec.take} long enough for frames "
                             f"{spec.frames[0]}:{spec.frames[1]}?")
        atomic_text(spec_path, json.dumps(spec.to_json(), indent=1) + "\n")
        self.synthesised.append(spec.name)
        self.stage(f"synthesise {spec.name} ({spec.n_frames} frames)", t0)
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

    def model(self, capture: Path, *, voxel: float, max_iters: int,
              bins: tuple[int, int, int] | None = None, latent_dim: int | None = None,
              augment: int | None = None):
        """Train (or return this run's already trained) model on one capture.

        ``bins`` / ``latent_dim`` / ``augment`` None: :func:`tracker.training.train`'s own
        defaults (``augment`` only where ``train`` has that option).

        Returns
        -------
        model : gpdm_jax.model.Model
        train_s : float
            Wall seconds of the training call (0 when the model was already trained).
        """
        from tracker.training import train

        kw = resolve_training(bins, latent_dim, augment)
        key = (str(capture), voxel, max_iters, tuple(sorted(kw.items())))
        if key in self._models:
            return self._models[key][0], 0.0
        t0 = time.perf_counter()
        model = train([capture], max_iters=max_iters, seed=self.seed, voxel=voxel,
                      progress=self.progress, **kw)
        b = kw["bins"]
        aug = f", {kw['augment']} augmentation bodies" if "augment" in kw else ""
        seconds = self.stage(f"train on {capture.name} (descriptor {b[0]}x{b[1]}x{b[2]}, "
                             f"latent {kw['latent_dim']}{aug}, {max_iters} evaluations)", t0)
        self._models[key] = (model, seconds)
        return model, seconds

    # -- test sequences ---------------------------------------------------------------------

    def test_sets(self, captures: Sequence[tuple[CaptureSpec, Path]], models: Sequence
                  ) -> dict[tuple, list[TestSet]]:
        """Carve every test capture once and describe it for each model's descriptor.

        Parameters
        ----------
        captures : sequence of (CaptureSpec, Path)
        models : sequence of gpdm_jax.model.Model
            Their descriptor settings and carving voxel (``model.metadata["descriptor"]``).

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
                self._describe(spec, path, {k: wanted[k] for k in missing})
        return {k: [self._tests[(spec.name, k)] for spec, _ in captures] for k in wanted}

    def _describe(self, spec: CaptureSpec, path: Path, models: dict) -> None:
        from tqdm import tqdm

        from carve.capture import open_capture
        from carve.hull import build_tables, carve
        from descriptor import describe
        from tracker.tracking import descriptor_params_of, observation_from_descriptor
        from tracker.volume_model import PAD_KEY

        t0 = time.perf_counter()
        cap = open_capture(path)
        truth = cap.ground_truth()
        if truth is None:
            raise ValueError(f"{path}: the test capture has no ground truth; delete the folder "
                             "so that the benchmark simulates it again")
        # Models that carve alike share one carving pass.
        by_carving: dict[tuple, list] = {}
        for k, m in models.items():
            meta = m.metadata.get("descriptor", {})
            carving = (float(meta.get("voxel", 0.02)), int(meta.get("max_missing", 0)))
            by_carving.setdefault(carving, []).append((k, descriptor_params_of(m)))
        for (voxel, max_missing), group in by_carving.items():
            tables = build_tables(cap.cameras, voxel=voxel)
            rows: dict[tuple, list] = {k: [] for k, _ in group}
            centroids = np.full((cap.n_frames, 3), np.nan)
            bar = tqdm(total=cap.n_frames, desc=f"describe {spec.name}", unit="frame",
                       disable=not self.progress)
            # One frame at a time with `carve`, as training does: the compiled carving
            # program is shared with `train` (a batch program would compile again).
            for i, frame in cap.iter_frames():
                grid = carve(frame, tables, max_missing=max_missing)
                for k, dp in group:
                    d = describe(grid, dp)
                    obs, ok = observation_from_descriptor(d, dp.capacity)
                    rows[k].append((np.asarray(obs.keys), int(obs.n), ok))
                    if ok:
                        centroids[i] = d.centroid
                bar.update(1)
            bar.close()
            filled = _fill_centroids(centroids)
            for k, _ in group:
                width = max(len(r[0]) for r in rows[k])
                keys = np.full((cap.n_frames, width), PAD_KEY, np.int32)
                for i, (kk, _, _) in enumerate(rows[k]):
                    keys[i, :len(kk)] = kk
                self._tests[(spec.name, k)] = TestSet(
                    spec=spec, keys=keys,
                    n=np.array([r[1] for r in rows[k]], np.int32),
                    valid=np.array([r[2] for r in rows[k]], bool),
                    centroids=filled, truth=truth, fps=float(cap.fps))
        bins = ", ".join(f"{k[0]}x{k[1]}x{k[2]}" for k in models)
        self.stage(f"carve + describe {spec.name} ({cap.n_frames} frames; descriptors {bins})",
                   t0)


def _fill_centroids(centroids: np.ndarray) -> np.ndarray:
    """A frame without a hull takes the last known centroid (the person stood there), as
    :func:`tracker.tracking.track_capture` does."""
    out = centroids.copy()
    for i in range(1, len(out)):
        if np.isnan(out[i, 0]):
            out[i] = out[i - 1]
    return np.where(np.isnan(out), 0.0, out)


def descriptor_key(model) -> tuple:
    """What a test set depends on: descriptor bins and settings, carving voxel and tolerance."""
    from tracker.tracking import descriptor_params_of

    dp = descriptor_params_of(model)
    meta = model.metadata.get("descriptor", {})
    return (*_dparams_key(dp), float(meta.get("voxel", 0.02)), int(meta.get("max_missing", 0)))


def resolve_training(bins: tuple[int, int, int] | None = None, latent_dim: int | None = None,
                     augment: int | None = None) -> dict[str, Any]:
    """:func:`tracker.training.train` keywords ``bins``, ``latent_dim`` (and ``augment`` where
    ``train`` has it), None replaced by ``train``'s defaults, read from its signature so that a
    change of volpose's defaults shows here."""
    import inspect

    from tracker.training import train

    params = inspect.signature(train).parameters
    kw: dict[str, Any] = {
        "bins": tuple(int(v) for v in (params["bins"].default if bins is None else bins)),
        "latent_dim": int(params["latent_dim"].default if latent_dim is None else latent_dim),
    }
    if len(kw["bins"]) != 3 or min(kw["bins"]) < 1 or kw["latent_dim"] < 1:
        raise ValueError(f"descriptor bins must be three positive integers and the latent "
                         f"dimension >= 1, got {kw['bins']} and {kw['latent_dim']}")
    if "augment" in params:
        kw["augment"] = int(params["augment"].default if augment is None else augment)
    return kw
