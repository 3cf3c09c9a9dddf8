"""The ``accuracy`` suite of ``volpose bench``: the train/test protocol, every method.

Each :class:`Protocol` trains on one capture and tests on others (``tracker.demo``'s
:data:`~tracker.demo.CHICKEN` and :data:`~tracker.demo.SALSA` dances: a training subject in
loose clothing, three other subject presets dancing another performer's take), plus a
tight-clothing control and one dance tested at the simulator's highest noise level. Per
protocol:
train the seed's model (5 x 16 x 2 descriptor, 6-D latent, no augmentation bodies) and
volpose's (the defaults of :class:`tracker.params.TrainingParams` and
:class:`descriptor.DescriptorParams`; one model when they are the seed's),
describe the test captures once, run the five
methods of :mod:`benchmarks.methods` and the mean-pose baseline, score every test subject.
The two trackers run ``settings.tracker_runs`` times with different random keys (the
per-frame methods are deterministic); a tracker's errors are the means over its runs, and its
rows keep each run's RMS and their spread.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchmarks import methods as M
from benchmarks._context import CaptureSpec, Context, descriptor_key, resolve_training
from tracker.output import jsonable

__all__ = ["Protocol", "run_accuracy", "accuracy_tables"]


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
    """

    name: str
    dance: Any
    noise: str = "none"
    train_noise: str | None = None

    def captures(self, width: int, height: int, seed: int
                 ) -> tuple[CaptureSpec, list[CaptureSpec]]:
        d = self.dance
        common = dict(noise=self.noise, width=width, height=height, seed=seed)
        train = CaptureSpec(d.train_take, tuple(d.train_frames), d.train_subject,
                            d.train_clothing, **{**common, "noise": self.train_noise or
                                                 self.noise})
        tests = [CaptureSpec(d.test_take, tuple(d.test_frames), s, c, **common)
                 for s, c in d.tests]
        return train, tests


def run_accuracy(ctx: Context, settings) -> dict[str, Any]:
    """Run every protocol of ``settings.protocols``; returns the suite's JSON document."""
    from carve.capture import open_capture

    rows: list[dict] = []
    protocols = []
    for p in settings.protocols:
        train_spec, test_specs = p.captures(settings.width, settings.height, ctx.seed)
        train_dir = ctx.capture(train_spec)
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

        train_truth = open_capture(train_dir).ground_truth()
        baseline = M.mean_pose_rows(train_truth, vp_tests)
        common = []
        for k, spec in enumerate(test_specs):
            t = vp_tests[k]
            c = {"protocol": p.name, "dance": p.dance.name, "noise": p.noise,
                 "train": train_spec.name, "subject": spec.subject, "clothing": spec.clothing,
                 "n_frames": t.n_frames, "n_valid": int(t.valid.sum())}
            common.append(c)
            rows.append({**c, "method": "mean pose", **M.summary(baseline[k]),
                         "n_estimated": t.n_frames, "fps": None, "compile_s": None,
                         "method_train_s": 0.0, "model_train_s": 0.0})
            rows.append({**c, "method": "oracle", "rms_deg": float(
                M.oracle_rms(train_truth, t.truth)), "geodesic_deg": None,
                "mpjpe_mm": None, "heading_deg": None, "n_estimated": t.n_frames,
                "fps": None, "compile_s": None, "method_train_s": 0.0, "model_train_s": 0.0})
        protocol = {
            "name": p.name, "dance": p.dance.name, "noise": p.noise,
            "train_noise": train_spec.noise, "train": train_spec.name,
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


TABLE_METHODS = ("mean pose", *M.METHODS, "oracle")
#: The per-frame methods first, the trackers last (cheap, robust results are kept first).
_EXECUTION_ORDER = (*M.PER_FRAME, "volpose", "seed")


def accuracy_tables(doc: dict[str, Any]) -> str:
    """Markdown: a summary (mean RMS per protocol and method) and one table per protocol."""
    rows = doc["rows"]
    names = [p["name"] for p in doc["protocols"]]
    out = ["### Mean RMS joint-angle error (degrees) over the test subjects", "",
           "| method | " + " | ".join(names) + " |",
           "|---|" + "---:|" * len(names)]
    for m in TABLE_METHODS:
        cells = []
        for name in names:
            vals = [r["rms_deg"] for r in rows if r["protocol"] == name and r["method"] == m]
            cells.append(_fmt(float(np.mean(vals)), 2) if vals else "n/a")
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    speeds = [p.get("speed") for p in doc["protocols"]]
    if any(speeds):
        out.append("| volpose frames/s over seed's | " + " | ".join(
            _fmt(sp and sp["volpose_over_seed"], 2) for sp in speeds) + " |")
    runs = max((r.get("runs", 1) for r in rows), default=1)
    if runs > 1:
        out += ["", f"The trackers' errors are means over {runs} runs with different random "
                "keys (± their standard deviation in the tables below); compile time is the "
                "first run's."]
    if any(speeds):
        rounds = sorted({sp["rounds"] for sp in speeds if sp})
        span = (f"{rounds[0]}" if len(rounds) == 1 else f"{rounds[0]}-{rounds[-1]}")
        out += ["", "The trackers' frames/s come from timing their compiled programs in turn "
                f"({span} rounds, at least {INTERLEAVED_SECONDS:.0f} s of timed calls per "
                "protocol; medians); the speed ratio is the median of the round-by-round "
                "ratios."]
    out.append("")
    for p in doc["protocols"]:
        noise = (f"noise `{p['noise']}`" if p.get("train_noise", p["noise"]) == p["noise"]
                 else f"test noise `{p['noise']}`, training noise `{p['train_noise']}`")
        out += [f"### {p['name']} ({noise}; train `{p['train']}`)", "",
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
