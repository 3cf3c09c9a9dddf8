"""The ``accuracy`` suite of ``volpose bench``: the train/test protocols, every method.

Each :class:`Protocol` trains on one capture or several (a dance's training take and
``more_train``) and tests on others (``tracker.demo``'s :data:`~tracker.demo.CHICKEN` and
:data:`~tracker.demo.SALSA` dances: a training subject in loose clothing, three other subject
presets dancing another performer's take; a tight-clothing control; one dance tested at the
simulator's highest noise level). Protocols are ``dev`` (settings are chosen on them) or
``test`` (held out, reported in tables of their own). Per protocol: train the seed's model
(5 x 16 x 2 descriptor, 6-D latent, no augmentation bodies) and volpose's (the defaults of
:class:`tracker.params.TrainingParams` and :class:`descriptor.DescriptorParams`; one model when
they are the seed's), describe the test captures once, run the five methods of
:mod:`benchmarks.methods`, the mean-pose baseline and the oracle floors
(:func:`tracker.baselines.pose_floors`), score every test subject. The two trackers run
``settings.tracker_runs`` times with different random keys (the per-frame methods are
deterministic); a tracker's errors are the means over its runs, and its rows keep each run's
RMS and their spread.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

import mocap
from benchmarks import methods as M
from benchmarks._context import CaptureSpec, Context, descriptor_key, resolve_training
from tracker.output import jsonable

__all__ = ["Protocol", "run_accuracy", "accuracy_tables"]


#: The two kinds of protocol: settings are chosen on ``dev`` ones; ``test`` ones are only
#: reported, so their figures are not tuned to them.
SPLITS = ("dev", "test")


@dataclass(frozen=True, slots=True)
class Protocol:
    """One train/test setting of the accuracy suite.

    Parameters
    ----------
    name : str
        Table label.
    dance : tracker.demo.Dance
        Training take and subject, test take and subjects.
    noise : str
        Silhouette noise of the test captures (``studio.NOISE_LEVELS``).
    train_noise : str or None
        Noise of the training capture (None: ``noise``). A clean training capture shared
        with another protocol is trained on once.
    split : {"dev", "test"}
        ``dev``: settings may be chosen on it; ``test``: held out, reported apart.
    more_train : tuple of (str, (int, int))
        Further training takes and their frames, performed by the dance's training subject
        in its clothing; the model is trained on all of them.
    """

    name: str
    dance: Any
    noise: str = "none"
    train_noise: str | None = None
    split: str = "dev"
    more_train: tuple = ()

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"Protocol {self.name!r}: split must be one of {SPLITS}, got "
                             f"{self.split!r}")

    @property
    def train_takes(self) -> tuple[tuple[str, tuple[int, int]], ...]:
        """Every training take and its frames, the dance's first."""
        d = self.dance
        return ((d.train_take, tuple(d.train_frames)),
                *((t, tuple(f)) for t, f in self.more_train))

    def captures(self, width: int, height: int, seed: int
                 ) -> tuple[list[CaptureSpec], list[CaptureSpec]]:
        d = self.dance
        common = dict(noise=self.noise, width=width, height=height, seed=seed)
        train_common = {**common, "noise": self.train_noise or self.noise}
        train = [CaptureSpec(take, frames, d.train_subject, d.train_clothing, **train_common)
                 for take, frames in self.train_takes]
        tests = [CaptureSpec(d.test_take, tuple(d.test_frames), s, c, **common)
                 for s, c in d.tests]
        return train, tests


def run_accuracy(ctx: Context, settings) -> dict[str, Any]:
    """Run every protocol of ``settings.protocols``; returns the suite's JSON document."""
    from carve.capture import open_capture

    rows: list[dict] = []
    protocols = []
    for p in settings.protocols:
        train_specs, test_specs = p.captures(settings.width, settings.height, ctx.seed)
        train_dir = [ctx.capture(s) for s in train_specs]
        test_dirs = [ctx.capture(s) for s in test_specs]

        seed_model, seed_train_s = ctx.model(train_dir, voxel=settings.voxel,
                                             max_iters=settings.max_iters, bins=M.SEED_BINS,
                                             latent_dim=M.SEED_LATENT_DIM,
                                             augment=M.SEED_AUGMENT)
        seed_kw = resolve_training(M.SEED_BINS, M.SEED_LATENT_DIM, M.SEED_AUGMENT)
        vp_kw = resolve_training()
        vp_model, vp_train_s = ctx.model(train_dir, voxel=settings.voxel,
                                         max_iters=settings.max_iters)
        shared = vp_model is seed_model
        if shared:  # one model serves both: it was trained (and timed) once
            vp_train_s = seed_train_s
        tests = ctx.test_sets(list(zip(test_specs, test_dirs, strict=True)),
                              [seed_model, vp_model])
        seed_tests = tests[descriptor_key(seed_model)]
        vp_tests = tests[descriptor_key(vp_model)]

        t0 = time.perf_counter()
        train_V, train_A = M.training_poses(vp_model, train_dir)
        regression, regression_s = M.fit_regression(train_V, train_A, seed=ctx.seed)
        ctx.clock.record(f"{p.name}: training descriptors and poses, fit the regress GP", t0)

        train_truths = [open_capture(d).ground_truth() for d in train_dir]
        baseline = M.mean_pose_rows(train_truths, vp_tests)
        common = []
        for k, spec in enumerate(test_specs):
            t = vp_tests[k]
            c = {"protocol": p.name, "split": p.split, "dance": p.dance.name,
                 "noise": p.noise, "train": " + ".join(s.name for s in train_specs),
                 "subject": spec.subject, "clothing": spec.clothing,
                 "n_frames": t.n_frames, "n_valid": int(t.valid.sum())}
            common.append(c)
            rows.append({**c, "method": "mean pose", **M.summary(baseline[k]),
                         "n_estimated": t.n_frames, "fps": None, "compile_s": None,
                         "method_train_s": 0.0, "model_train_s": 0.0})
            floors = M.floors(train_truths, t.truth)
            for method, key in ORACLES.items():
                rows.append({**c, "method": method, "rms_deg": floors[key],
                             "geodesic_deg": None, "mpjpe_mm": None, "heading_deg": None,
                             "n_estimated": t.n_frames, "fps": None, "compile_s": None,
                             "method_train_s": 0.0, "model_train_s": 0.0})
        protocol = {
            "name": p.name, "split": p.split, "dance": p.dance.name, "noise": p.noise,
            "train_noise": train_specs[0].noise,
            "train": " + ".join(s.name for s in train_specs),
            "train_takes": [[t, list(f)] for t, f in p.train_takes],
            "train_frames": list(p.dance.train_frames), "test_frames": list(p.dance.test_frames),
            "tests": [s.name for s in test_specs], "shared_model": shared,
            "seed_model": {**_listed(seed_kw), "train_s": seed_train_s},
            "volpose_model": {**_listed(vp_kw), "train_s": vp_train_s},
            "settings": {},
        }
        protocols.append(protocol)
        timed = {}
        for method in _EXECUTION_ORDER:
            t0 = time.perf_counter()
            runs = 1
            if method in M.TRACKERS:
                run_model, run_tests, params = ((seed_model, seed_tests, M.seed_params())
                                                if method == "seed" else
                                                (vp_model, vp_tests, M.TrackingParams()))
                run = M.run_tracker(method, run_model, params, run_tests, seed=ctx.seed)
                runs = settings.tracker_runs
                timed[method] = run
            else:
                run = M.run_per_frame(method, vp_model, vp_tests, train_V=train_V,
                                      train_A=train_A, regression=regression,
                                      regression_s=regression_s)
                run_model, run_tests = vp_model, vp_tests
            scores = [[M.summary(e) for e in M.evaluate_run(run, run_model, run_tests)]]
            for r in range(1, runs):  # the same tracker with other random keys
                again = M.rerun_tracker(run, run_tests, seed=ctx.seed + r)
                scores.append([M.summary(e) for e in M.evaluate_run(again, run_model,
                                                                     run_tests)])
            ctx.clock.record(f"{p.name}: {method} ({run.fps:.0f} frames/s, compile "
                             f"{run.compile_s:.1f} s), evaluate"
                             + (f" ({runs} runs)" if runs > 1 else ""), t0)
            model_s = seed_train_s if method == "seed" else vp_train_s
            for k, c in enumerate(common):
                rows.append({**c, "method": method, **_over_runs([s[k] for s in scores]),
                             "n_estimated": int(run.has_estimate[k].sum()),
                             "fps": float(run.fps), "compile_s": float(run.compile_s),
                             "method_train_s": float(run.train_s),
                             "model_train_s": float(model_s if method in M.TRACKERS
                                                    or method == "backmap" else 0.0)})
            protocol["settings"][method] = run.settings
            if method == _EXECUTION_ORDER[-1] and len(timed) == len(M.TRACKERS):
                t0 = time.perf_counter()
                protocol["speed"] = _paired_speed(timed, [r for r in rows
                                                          if r["protocol"] == p.name])
                ctx.clock.record(f"{p.name}: seed and volpose timed in turn, "
                                 f"{protocol['speed']['rounds']} rounds: volpose "
                                 f"{protocol['speed']['volpose_over_seed']:.2f}x the seed's "
                                 "frames/s", t0)
            if ctx.checkpoint is not None:  # a run that fails later keeps what it finished
                ctx.checkpoint("accuracy", {"suite": "accuracy", "complete": False,
                                            "protocols": jsonable(protocols),
                                            "rows": jsonable(rows)})
    return {"suite": "accuracy", "complete": True, "protocols": jsonable(protocols),
            "rows": jsonable(rows)}


#: Rounds of the trackers' interleaved timing (each round times each compiled scan once), at
#: least, and more (two at a time, up to INTERLEAVED_MAX_ROUNDS) until the timed calls add up
#: to INTERLEAVED_SECONDS: a short sequence's calls are short, and a few rounds of them give
#: a ratio that moves with the shared machine's load.
INTERLEAVED_ROUNDS = 7
INTERLEAVED_SECONDS = 10.0
INTERLEAVED_MAX_ROUNDS = 61


def _paired_speed(timed: dict, rows: list[dict]) -> dict:
    """Time the trackers' compiled scans in turn (:func:`benchmarks.methods.interleaved_times`)
    and set their rows' frames/s to the median of those rounds (keeping the first figure as
    ``fps_alone``); returns the protocol's speed record, with volpose's frames/s over the
    seed's as the median of the round-by-round ratios."""
    times = M.interleaved_times({m: r.timer for m, r in timed.items()}, INTERLEAVED_ROUNDS,
                                min_seconds=INTERLEAVED_SECONDS,
                                max_rounds=INTERLEAVED_MAX_ROUNDS)
    fps = {m: r.angles.shape[0] * r.angles.shape[1] / float(np.median(times[m]))
           for m, r in timed.items()}
    for r in rows:
        if r["method"] in fps:
            r["fps_alone"], r["fps"] = r["fps"], fps[r["method"]]
    ratios = np.asarray(times["seed"]) / np.asarray(times["volpose"])
    return {"rounds": len(times["seed"]), "seconds": times, "fps": fps,
            "volpose_over_seed": float(np.median(ratios)),
            "volpose_over_seed_range": [float(ratios.min()), float(ratios.max())]}


def _over_runs(scores: list[dict]) -> dict:
    """One subject's metrics over tracker runs: the means, and with several runs each run's
    RMS and their standard deviation."""
    out = {k: float(np.mean([s[k] for s in scores])) for k in scores[0]}
    if len(scores) > 1:
        rms = [s["rms_deg"] for s in scores]
        out.update(runs=len(scores), rms_deg_runs=rms, rms_deg_sd=float(np.std(rms)))
    return out


def _listed(kw: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in kw.items()}


def _fmt(v, digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


#: The oracle rows (they know the truth; :class:`tracker.baselines.PoseFloors`): method name ->
#: floor.
ORACLES = {"oracle": "nearest", "oracle, halves": "nearest_halves",
           "oracle, per limb": "nearest_limbs", "oracle, wrists given": "nearest_seen"}
TABLE_METHODS = ("mean pose", *M.METHODS, *ORACLES)
#: The per-frame methods first, the trackers last (cheap, robust results are kept first).
_EXECUTION_ORDER = (*M.PER_FRAME, "volpose", "seed")

_SPLIT_TITLES = {"dev": "dev protocols (settings are chosen on these)",
                 "test": "test protocols (held out: no setting was chosen on them)"}


def _mean(rows: list[dict], protocol: str, method: str, key: str):
    vals = [r[key] for r in rows if r["protocol"] == protocol and r["method"] == method
            and r.get(key) is not None]
    return float(np.mean(vals)) if vals else None


def _summary_table(doc: dict[str, Any], split: str) -> list[str]:
    rows = doc["rows"]
    names = [p["name"] for p in doc["protocols"] if p.get("split", "dev") == split]
    if not names:
        return []
    out = [f"### Mean RMS joint-angle error (degrees) over the test subjects: "
           f"{_SPLIT_TITLES[split]}", "",
           "| method | " + " | ".join(names) + " |",
           "|---|" + "---:|" * len(names)]
    for m in TABLE_METHODS:
        out.append(f"| {m} | " + " | ".join(_fmt(_mean(rows, n, m, "rms_deg"), 2)
                                            for n in names) + " |")
    ratio = []
    for n in names:
        vp, mp = _mean(rows, n, "volpose", "rms_deg"), _mean(rows, n, "mean pose", "rms_deg")
        ratio.append(_fmt(vp / mp if vp is not None and mp else None, 2))
    out.append("| volpose / mean pose | " + " | ".join(ratio) + " |")
    speeds = {p["name"]: p.get("speed") for p in doc["protocols"]}
    if any(speeds[n] for n in names):
        out.append("| volpose frames/s over seed's | " + " | ".join(
            _fmt(speeds[n] and speeds[n]["volpose_over_seed"], 2) for n in names) + " |")
    out += ["", f"Heading, MPJPE and where the error is ({split}; means over the test "
            "subjects):", "",
            "| protocol | method | heading (deg) | turned > 90 deg (%) | MPJPE (mm) "
            "| MPJPE with root orientation (mm) | MPJPE, root aligned (mm) "
            "| without wrist twists (deg) | " + " | ".join(LIMB_COLUMNS) + " |",
            "|---|---|" + "---:|" * (6 + len(LIMB_COLUMNS))]
    for n in names:
        for m in ("mean pose", *M.TRACKERS):
            cells = [_fmt(_mean(rows, n, m, k), d) for k, d in (
                ("heading_deg", 1), ("turned_pct", 1), ("mpjpe_mm", 1), ("mpjpe_root_mm", 1),
                ("mpjpe_pose_mm", 1), ("rms_seen_deg", 2))]
            cells += [_fmt(_mean(rows, n, m, f"rms_{g}_deg"), 2) for g in LIMB_COLUMNS]
            out.append(f"| {n} | {m} | " + " | ".join(cells) + " |")
    out.append("")
    return out


#: The limb groups of the breakdown columns.
LIMB_COLUMNS = tuple(mocap.LIMB_GROUPS)


def accuracy_tables(doc: dict[str, Any]) -> str:
    """Markdown: per split (dev, then test) a summary (mean RMS per protocol and method, the
    volpose-over-mean-pose ratio) and a heading / MPJPE / limb-group table; then one table per
    protocol."""
    rows = doc["rows"]
    out: list[str] = []
    for split in SPLITS:
        out += _summary_table(doc, split)
    speeds = [p.get("speed") for p in doc["protocols"]]
    runs = max((r.get("runs", 1) for r in rows), default=1)
    if runs > 1:
        out += [f"The trackers' errors are means over {runs} runs with different random "
                "keys (± their standard deviation in the tables below); compile time is the "
                "first run's. The oracles know the truth: the training pose nearest to each "
                "test frame, whole, by upper and lower body, by limb group, or with the wrist "
                "twists (which a hull cannot show) given.", ""]
    if any(speeds):
        rounds = sorted({sp["rounds"] for sp in speeds if sp})
        span = (f"{rounds[0]}" if len(rounds) == 1 else f"{rounds[0]}-{rounds[-1]}")
        out += ["The trackers' frames/s come from timing their compiled programs in turn "
                f"({span} rounds, at least {INTERLEAVED_SECONDS:.0f} s of timed calls per "
                "protocol; medians); the speed ratio is the median of the round-by-round "
                "ratios.", ""]
    for p in doc["protocols"]:
        noise = (f"noise `{p['noise']}`" if p.get("train_noise", p["noise"]) == p["noise"]
                 else f"test noise `{p['noise']}`, training noise `{p['train_noise']}`")
        out += [f"### {p['name']} ({p.get('split', 'dev')}; {noise}; train `{p['train']}`)",
                "",
                "| method | subject | RMS (deg) | geodesic (deg) | MPJPE (mm) | heading (deg) "
                "| frames/s | compile (s) |",
                "|---|---|---:|---:|---:|---:|---:|---:|"]
        prow = [r for r in rows if r["protocol"] == p["name"]]
        for m in TABLE_METHODS:
            for r in (r for r in prow if r["method"] == m):
                rms = _fmt(r["rms_deg"], 2)
                if r.get("runs", 1) > 1:
                    rms += f" ± {r['rms_deg_sd']:.2f}"
                out.append(f"| {m} | {r['subject']} ({r['clothing']}) | {rms} "
                           f"| {_fmt(r['geodesic_deg'], 2)} | {_fmt(r['mpjpe_mm'], 1)} "
                           f"| {_fmt(r['heading_deg'], 1)} | {_fmt(r['fps'], 0)} "
                           f"| {_fmt(r['compile_s'], 1)} |")
        out.append("")
        if p.get("speed"):
            sp = p["speed"]
            lo, hi = sp["volpose_over_seed_range"]
            out += [f"volpose's frames/s over the seed's, timed in turn: "
                    f"{sp['volpose_over_seed']:.2f} (rounds {lo:.2f}-{hi:.2f}).", ""]
        models = []
        for label, key in (("seed", "seed_model"), ("volpose", "volpose_model")):
            m = p[key]
            aug = f", {m['augment']} augmentation bodies" if "augment" in m else ""
            models.append(f"{label}: descriptor {'x'.join(map(str, m['bins']))}, latent "
                          f"{m['latent_dim']}{aug}, trained in {m['train_s']:.0f} s")
        out += [("Models (one shared): " if p["shared_model"] else "Models: ")
                + "; ".join(models) + ".", ""]
    return "\n".join(out)
