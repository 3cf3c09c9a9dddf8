"""``volpose bench [SUITE ...] [--quick] [--out DIR]``: volpose next to the alternatives.

Suites (:data:`SUITES`):

- ``accuracy`` (:mod:`benchmarks.accuracy`): the train/test protocols, in two splits. Dev
  protocols, on which settings are chosen: two dances, each trained on one subject in loose
  clothing and tested on three other presets; a tight-clothing control; one dance tested at
  the simulator's highest noise level. Test protocols, held out and reported apart: salsa
  trained on three lead takes and tested on the follow's, subject 05's modern dance (three
  takes -> a fourth), the Macarena's first half -> its second. Every method of
  :mod:`benchmarks.methods` (``seed``, ``nearest``, ``regress``, ``backmap``, ``volpose``),
  the mean-pose baseline and the oracle floors (:func:`tracker.baselines.pose_floors`):
  RMS joint-angle error (and per limb group), MPJPE (with and without the root orientation),
  heading error and the share of frames turned round, frames/s, compile time per method and
  test subject;
- ``ablations`` (:mod:`benchmarks.ablations`): particles, descriptor resolution and latent
  dimension, with plots;
- ``segmentation`` (:mod:`benchmarks.segmentation`): camera videos -> silhouettes -> hull,
  video decoding and both segmentation methods in frames/s, and which stage bounds the path.

The speed benchmarks of the single stages stay standalone (``python -m benchmarks.tracking``,
``benchmarks.end_to_end``, ``benchmarks.carving``, ...).

Everything lands in one folder::

    DIR/report.md              all tables, the plots, stage times, machine
    DIR/accuracy.json          the accuracy suite's rows (``benchmarks._report.write_json``)
    DIR/accuracy.md            its tables
    DIR/ablations.json, DIR/ablations.md, DIR/ablation_{particles,descriptor,latent}.png
    DIR/bench.json             the run: settings, machine, stages, which captures were reused
    DIR/captures/<name>/       the simulated captures (+ <name>.spec.json once complete)

Captures are simulated deterministically from the seed and reused when a complete one with the
same specification is already in ``DIR/captures`` (a rerun skips the simulator); the models,
descriptors and results are always recomputed, so a change of volpose's defaults shows at once.
Every file is written atomically. ``--quick`` is a small run (one dev and one test protocol, one
test subject each, small images, coarse voxels, short fits, tiny ablations). docs/results.md
holds the figures of recent runs.

Example
-------
>>> result = run_bench("bench-out", quick=True)          # doctest: +SKIP
>>> print(result.report.read_text())                      # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from benchmarks._context import Context, load_average, machine_info
from benchmarks._report import write_json
from carve.files import atomic_text
from tracker.demo import Dance

__all__ = ["SUITES", "BenchSettings", "BenchResult", "full_settings", "quick_settings",
           "run_bench", "add_arguments", "run_from_args", "main", "SALSA_LEADS", "MODERN",
           "MACARENA"]


def _accuracy(ctx: Context, settings: BenchSettings) -> dict:
    from benchmarks.accuracy import run_accuracy

    return run_accuracy(ctx, settings)


def _ablations(ctx: Context, settings: BenchSettings) -> dict:
    from benchmarks.ablations import run_ablations

    return run_ablations(ctx, settings)


def _segmentation(ctx: Context, settings: BenchSettings) -> dict:
    from benchmarks.segmentation import run

    return run(quick=settings.label == "quick", log=ctx.log)


#: Suite name -> (runner, one-line description).
SUITES: dict[str, tuple[Callable[[Context, Any], dict], str]] = {
    "accuracy": (_accuracy, "every method on the train/test protocol"),
    "ablations": (_ablations, "particles, descriptor resolution, latent dimension (+ plots)"),
    "segmentation": (_segmentation, "videos -> silhouettes -> hull: decoding, both methods"),
}


@dataclass(frozen=True, slots=True)
class BenchSettings:
    """Sizes of a bench run.

    Parameters
    ----------
    protocols : tuple of benchmarks.accuracy.Protocol
    ablation : benchmarks.ablations.AblationSettings
    width, height : int
        Image size of every camera.
    voxel : float
        Carving voxel edge (m).
    max_iters : int
        GPDM budget of the accuracy suite's models.
    label : str
        "full", "quick" or "custom".
    tracker_runs : int
        The accuracy suite runs each tracker this many times with different random keys
        and reports the mean error over the runs with its spread (its frames/s come from the
        first run's program, timed in turn with the other tracker's): one run's error moves
        from key to key.
    """

    protocols: tuple
    ablation: Any
    width: int
    height: int
    voxel: float
    max_iters: int
    label: str = "custom"
    tracker_runs: int = 1

    def __post_init__(self) -> None:
        if not self.protocols:
            raise ValueError("BenchSettings: give at least one protocol")
        if self.width < 16 or self.height < 16 or self.voxel <= 0 or self.max_iters < 1:
            raise ValueError("BenchSettings: width/height >= 16, voxel > 0, max_iters >= 1")
        if self.tracker_runs < 1:
            raise ValueError(f"BenchSettings: tracker_runs must be >= 1, got {self.tracker_runs}")

    def dev_protocols(self, text: str | None = None) -> list[str]:
        """The dev protocols named in ``text`` (comma-separated; None: every dev protocol), in
        its order. A name that is not a dev protocol of these settings is refused
        (``ValueError`` naming ``--protocols`` and the choices): the tools that choose settings
        never run on held-out protocols."""
        dev = [q.name for q in self.protocols if q.split == "dev"]
        names = dev if text is None else [n.strip() for n in text.split(",")]
        bad = [n for n in names if n not in dev]
        if bad:
            raise ValueError(f"--protocols: {', '.join(bad)} is not a dev protocol of these "
                             f"settings; choose from {', '.join(dev)}")
        return names

    def to_json(self) -> dict:
        def dance(d) -> dict:
            return {"name": d.name, "train_take": d.train_take,
                    "train_frames": list(d.train_frames), "train_subject": d.train_subject,
                    "train_clothing": d.train_clothing, "test_take": d.test_take,
                    "test_frames": list(d.test_frames), "tests": [list(t) for t in d.tests]}

        a = self.ablation
        return {"label": self.label, "width": self.width, "height": self.height,
                "voxel": self.voxel, "max_iters": self.max_iters,
                "tracker_runs": self.tracker_runs,
                "protocols": [{"name": p.name, "split": p.split, "noise": p.noise,
                               "train_noise": p.train_noise or p.noise,
                               "dance": dance(p.dance),
                               "more_train": [[t, list(f)] for t, f in p.more_train]}
                              for p in self.protocols],
                "ablation": {"dance": dance(a.dance), "particles": list(a.particles),
                             "bins": [list(b) for b in a.bins],
                             "latent_dims": list(a.latent_dims), "max_iters": a.max_iters,
                             "augment": a.augment}}


def _highest_noise() -> str:
    import studio

    return list(studio.NOISE_LEVELS)[-1]


#: The held-out test protocols' dances (their takes: ``benchmarks/data/mocap``): salsa trained on
#: the lead's three takes, tested on the follow's take with its deep dip; subject 05's modern
#: dance, three takes -> a fourth; the Macarena's first half -> its second half.
SALSA_LEADS = Dance("salsa-leads", "60_04.amc", (0, 350), "average", "kimono",
                    "61_11.amc", (700, 1000), (("tall", "kimono"), ("petite", "skirt"),
                                               ("broad", "kimono")))
SALSA_LEADS_MORE = (("60_01.amc", (0, 350)), ("60_10.amc", (0, 350)))
MODERN = Dance("modern", "05_02.amc", (0, 280), "average", "skirt",
               "05_13.amc", (0, 270), (("tall", "skirt"), ("petite", "kimono"),
                                       ("broad", "skirt")))
MODERN_MORE = (("05_06.amc", (0, 220)), ("05_10.amc", (0, 200)))
MACARENA = Dance("macarena", "143_35.amc", (0, 160), "average", "kimono",
                 "143_35.amc", (160, 320), (("tall", "kimono"), ("petite", "skirt"),
                                            ("broad", "kimono")))


def full_settings() -> BenchSettings:
    """The full run. Dev protocols (settings are chosen on them): ``tracker.demo``'s two
    dances (350 training, 300 test frames, three test subjects each); chicken trained and
    tested in tight clothing (one test subject); the chicken model tested at the highest noise
    level (one test subject). Test protocols (held out, reported apart): :data:`SALSA_LEADS`,
    :data:`MODERN`, :data:`MACARENA`, three test subjects each. Images at half the studio's
    size (512 x 384) and 2 cm voxels, GPDM budget 150; each tracker run with 5 random keys;
    ablations on a 150-frame chicken window and one test subject."""
    from benchmarks.ablations import AblationSettings
    from benchmarks.accuracy import Protocol
    from tracker.demo import CHICKEN, SALSA

    tight = replace(CHICKEN, train_clothing="tight", tests=(("tall", "tight"),))
    noisy = replace(CHICKEN, tests=CHICKEN.tests[:1])
    high = _highest_noise()
    return BenchSettings(
        protocols=(Protocol("chicken", CHICKEN), Protocol("salsa", SALSA),
                   Protocol("chicken-tight", tight),
                   Protocol(f"chicken-noise-{high}", noisy, noise=high, train_noise="none"),
                   Protocol("salsa-leads", SALSA_LEADS, split="test",
                            more_train=SALSA_LEADS_MORE),
                   Protocol("modern", MODERN, split="test", more_train=MODERN_MORE),
                   Protocol("macarena", MACARENA, split="test")),
        ablation=AblationSettings(
            dance=replace(CHICKEN, train_frames=(0, 150), tests=CHICKEN.tests[:1]),
            particles=(25, 50, 100, 200, 800),
            bins=((3, 8, 1), (8, 16, 3)),
            latent_dims=(3, 9), max_iters=100, augment=0),
        width=512, height=384, voxel=0.02, max_iters=150, label="full", tracker_runs=5)


def quick_settings() -> BenchSettings:
    """A small run: the chicken dance (dev: 60 training and 40 test frames, one subject) and
    the Macarena (test: trained on two 30-frame windows of its first half, tested on 30 frames
    of the second), 320 x 240 images, 3.5 cm voxels, 30 GPDM evaluations, trackers run with 2
    keys, ablations of one alternative value each."""
    from benchmarks.ablations import AblationSettings
    from benchmarks.accuracy import Protocol
    from tracker.demo import CHICKEN

    dance = replace(CHICKEN, train_frames=(40, 100), test_frames=(50, 90),
                    tests=CHICKEN.tests[:1])
    macarena = replace(MACARENA, train_frames=(20, 50), test_frames=(200, 230),
                       tests=MACARENA.tests[:1])
    return BenchSettings(
        protocols=(Protocol("chicken", dance),
                   Protocol("macarena", macarena, split="test",
                            more_train=(("143_35.amc", (80, 110)),))),
        # (10, 8, 2) has the default's 160 features: the fits reuse their compiled programs.
        ablation=AblationSettings(dance=dance, particles=(50,), bins=((10, 8, 2),),
                                  latent_dims=(3,), max_iters=30, augment=0),
        width=320, height=240, voxel=0.035, max_iters=30, label="quick", tracker_runs=2)


@dataclass(frozen=True, slots=True, eq=False)
class BenchResult:
    """What :func:`run_bench` returns.

    Attributes
    ----------
    out : Path
    report : Path
        ``out / "report.md"``.
    suites : dict
        Suite name -> its JSON document.
    files : tuple of Path
        Everything written (JSON, markdown, plots).
    total_s : float
    machine : dict
    reused : tuple of str
        Captures found complete and reused.
    """

    out: Path
    report: Path
    suites: dict
    files: tuple
    total_s: float
    machine: dict
    reused: tuple


def run_bench(out: str | Path = "volpose-bench", suites: Sequence[str] = (), *,
              quick: bool = False, seed: int = 0, progress: bool = True,
              settings: BenchSettings | None = None) -> BenchResult:
    """Run benchmark suites and write their reports into ``out``.

    Parameters
    ----------
    out : path-like
        Output folder (created; captures already in ``out/captures`` are reused).
    suites : sequence of str
        Names from :data:`SUITES` (empty: all of them, in registry order).
    quick : bool
        :func:`quick_settings` instead of :func:`full_settings`.
    seed : int
        Seeds the simulator, the fits and the trackers.
    progress : bool
        Progress bars and one line per stage.
    settings : BenchSettings, optional
        Overrides ``quick``.

    Returns
    -------
    BenchResult
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed!r}")
    names = list(dict.fromkeys(suites)) or list(SUITES)
    unknown = [n for n in names if n not in SUITES]
    if unknown:
        raise ValueError(f"unknown suite {unknown[0]!r}; choose from {', '.join(SUITES)}")
    settings = settings if settings is not None else (
        quick_settings() if quick else full_settings())
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a folder; pick another --out")
    out.mkdir(parents=True, exist_ok=True)
    return _run(out, names, settings, seed, progress)


def _run(out: Path, names: list[str], settings: BenchSettings, seed: int, progress: bool
         ) -> BenchResult:
    machine = machine_info()
    ctx = Context(out=out, seed=seed, progress=progress)

    def checkpoint(name: str, doc: dict) -> None:
        doc = {**doc, "machine": {**machine, "load_average_now": load_average()},
               "settings": settings.to_json(), "seed": seed}
        write_json(out, f"{name}.json", doc)
        atomic_text(out / f"{name}.md", "**Partial run** (still running or stopped).\n\n"
                    + _suite_markdown(name, doc) + "\n")

    ctx.checkpoint = checkpoint
    ctx.log(f"[bench] {settings.label} run of {', '.join(names)} into {out} on "
            f"{machine['cores_available']} cores ({machine['jax_backend']}), load average "
            f"{machine['load_average_start']}")
    docs: dict[str, dict] = {}
    files: list[Path] = []
    for name in names:
        t0 = time.perf_counter()
        doc = SUITES[name][0](ctx, settings)
        doc["machine"] = {**machine, "load_average_end": load_average()}
        doc["settings"] = settings.to_json()
        doc["seed"] = seed
        doc["suite_s"] = time.perf_counter() - t0
        docs[name] = doc
        files.append(write_json(out, f"{name}.json", doc))
        files.append(atomic_text(out / f"{name}.md", _suite_markdown(name, doc) + "\n"))
        files += [out / p for p in doc.get("plots", [])]
        ctx.clock.record(f"suite {name}", t0)
    machine["load_average_end"] = load_average()
    total = ctx.clock.elapsed()
    run_doc = {"suites": names, "settings": settings.to_json(), "seed": seed,
               "machine": machine, "total_s": total,
               "stages": [{"stage": n, "seconds": s} for n, s in ctx.clock.stages],
               "captures_reused": ctx.reused, "captures_synthesised": ctx.synthesised,
               "files": [p.name for p in files]}
    files.append(write_json(out, "bench.json", run_doc))
    report = atomic_text(out / "report.md", _report(docs, run_doc, settings))
    files.append(report)
    if ctx.reused:
        ctx.log(f"[bench] reused {len(ctx.reused)} complete capture(s) from {out / 'captures'}"
                f"; synthesised {len(ctx.synthesised)}")
    return BenchResult(out=out, report=report, suites=docs, files=tuple(files), total_s=total,
                       machine=machine, reused=tuple(ctx.reused))


def _suite_markdown(name: str, doc: dict) -> str:
    if name == "accuracy":
        from benchmarks.accuracy import accuracy_tables

        return accuracy_tables(doc)
    if name == "segmentation":
        from benchmarks.segmentation import tables

        return tables(doc)
    from benchmarks.ablations import ablation_tables

    text = ablation_tables(doc)
    return text + "\n\n" + "\n\n".join(f"![{p}]({p})" for p in doc.get("plots", []))


def _report(docs: dict, run: dict, settings: BenchSettings) -> str:
    m = run["machine"]
    lines = ["# volpose bench", "",
             f"`volpose bench {' '.join(run['suites'])}"
             f"{' --quick' if settings.label == 'quick' else ''}` ({settings.label} settings): "
             f"8 cameras {settings.width}x{settings.height}, {settings.voxel * 100:g} cm voxels, "
             f"GPDM budget {settings.max_iters} evaluations, seed {run['seed']}; "
             f"total {run['total_s']:.0f} s.", ""]
    for name, doc in docs.items():
        lines += [f"## {name}", "", _suite_markdown(name, doc), ""]
    lines += [
        "## Notes", "",
        "- **RMS**: mean over frames of the RMS joint-angle error over the 40 evaluated "
        "channels, wrapped (the seed's metric); **MPJPE** root aligned; **heading**: mean "
        "absolute root-yaw error.",
        "- **frames/s**: the method over all test frames of a protocol in one batched call "
        "(trackers: `VolumeTracker.run_batch`, lax.scan + vmap; per-frame methods: one jitted "
        "vmapped call), from descriptors (carving and describing not included); **compile**: "
        "first call minus second (near 0: already compiled earlier in the run).",
        "- **mean pose**: the mean training pose for every frame; **oracle**: the training "
        "pose nearest to the truth (knows the answer).",
        "",
        "## Machine", "",
        f"- {m['cores_available']} of {m['cores']} cores, {m['processor']}, {m['platform']}",
        f"- JAX {m['jax_version']} backend `{m['jax_backend']}` ({', '.join(m['jax_devices'])}),"
        f" XLA_FLAGS `{m['xla_flags'] or '(none)'}`",
        f"- load average at start {m['load_average_start']}, at end "
        f"{m.get('load_average_end')} (a shared machine: timings are noisy)",
        "",
        "## Stages (wall clock)", "", "| stage | seconds |", "|---|---:|"]
    lines += [f"| {s['stage']} | {s['seconds']:.1f} |" for s in run["stages"]]
    lines += [f"| **total** | **{run['total_s']:.1f}** |", ""]
    if run["captures_reused"]:
        lines += [f"Reused {len(run['captures_reused'])} complete capture(s) from "
                  "`captures/`.", ""]
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``python -m benchmarks.bench``; ``volpose bench`` adds the same ones
    to its subparser, loading this module only when that verb is chosen."""
    p.add_argument("suites", nargs="*", metavar="SUITE",
                   help="suites to run: " + ", ".join(f"{k} ({v[1]})" for k, v in
                                                      SUITES.items()) + "; default all")
    p.add_argument("--quick", action="store_true",
                   help="a small run (one dance, one test subject, tiny ablations)")
    p.add_argument("--out", type=Path, default=Path("volpose-bench"),
                   help="output folder (default volpose-bench); captures in it are reused")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator, fits, trackers")


def run_from_args(args) -> BenchResult:
    """Run from parsed ``volpose bench`` arguments; print the report and where it is.

    Applies volpose's CPU settings first (:func:`tracker.runtime.configure_cpu`, as the
    ``volpose`` command does), so that ``python -m benchmarks.bench`` runs as ``volpose
    bench`` does.
    """
    from tracker.runtime import configure_cpu

    configure_cpu()
    result = run_bench(args.out, args.suites, quick=args.quick, seed=args.seed, progress=True)
    print()
    print(result.report.read_text())
    print(f"total {result.total_s:.1f} s; report: {result.report}")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmarks.bench`` (the same as ``volpose bench``)."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__.split(
        "\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        run_from_args(args)
    except (ValueError, OSError) as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
