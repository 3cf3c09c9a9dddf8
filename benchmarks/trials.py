"""Tracker settings tried against each other on the dev protocols (``python -m benchmarks.trials``).

A setting is chosen on the dev protocols (docs/results.md). One trained model is one draw: its
training seed draws the augmentation bodies and starts the GPDM fit, and on the dev captures
the share of frames tracked turned round moves by 15 points from one training seed to another
with nothing else changed. So a trial trains each dev protocol's model with several seeds
(``--seeds``) and runs every variant (``--variant``) on each of those models with the same
random keys (``--keys``), and its table gives each variant's figures per protocol and seed and
their means.

A variant is a list of ``name=value`` settings of :class:`tracker.params.TrackingParams`
(``side_rows=all``) and of :class:`tracker.params.TrainingParams` prefixed with ``train.``
(``train.augment=8``); the empty variant ``default`` is the defaults. Variants with the same
training settings share their models.

Run by hand (the captures are cached in DIR with the accuracy bench's; models are trained for
each seed and training setting, 0.5-1.5 min each here)::

    python -m benchmarks.trials --out DIR --variant default --variant side_rows=all \\
        [--protocols chicken,salsa] [--seeds 0,1,2] [--keys 2] [--quick]

writes ``trials.json`` and ``trials.md`` in DIR. Held-out protocols are refused. Figures and
their history: docs/results.md.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._report import write_tables

__all__ = ["Variant", "parse_variant", "run_trials", "trial_tables", "METRICS"]

#: What a trial reports per test capture (keys of :func:`benchmarks.methods.summary`).
METRICS = ("rms_deg", "turned_pct", "heading_deg", "mpjpe_root_mm")


class Variant:
    """One set of settings: :class:`TrackingParams` and :class:`TrainingParams` overrides.

    Parameters
    ----------
    name : str
        The table label (the ``--variant`` text).
    tracking, training : dict
        Field name -> value, checked against the dataclasses.
    """

    def __init__(self, name: str, tracking: dict[str, Any], training: dict[str, Any]) -> None:
        from tracker.params import TrackingParams, TrainingParams

        self.name, self.tracking, self.training = name, dict(tracking), dict(training)
        # Build both once, so a bad value is refused before any work.
        TrackingParams(**self.tracking)
        TrainingParams(**self.training)

    def params(self):
        from tracker.params import TrackingParams

        return TrackingParams(**self.tracking)

    def training_params(self, seed: int, evaluations: int):
        from tracker.params import TrainingParams

        return replace(TrainingParams(**self.training), seed=seed, evaluations=evaluations)


def parse_variant(text: str) -> Variant:
    """``"default"`` or comma-separated ``name=value`` settings (``train.`` for training ones);
    values are read as Python literals where they parse (``8``, ``0.1``, ``True``), else as
    strings (``all``)."""
    import ast

    from tracker.params import TrackingParams, TrainingParams

    tracking, training = {}, {}
    known = {f.name for f in fields(TrackingParams)}
    known_train = {f.name for f in fields(TrainingParams)}
    if text.strip() != "default":
        for item in text.split(","):
            name, sep, value = item.partition("=")
            name = name.strip()
            if not sep or not name:
                raise ValueError(f"--variant {text!r}: {item!r} is not name=value")
            try:
                v = ast.literal_eval(value.strip())
            except (ValueError, SyntaxError):
                v = value.strip()
            if name.startswith("train."):
                if name[6:] not in known_train:
                    raise ValueError(f"--variant {text!r}: TrainingParams has no {name[6:]!r}")
                training[name[6:]] = v
            elif name in known:
                tracking[name] = v
            else:
                raise ValueError(f"--variant {text!r}: TrackingParams has no {name!r} (training "
                                 "settings take the prefix train.)")
    return Variant(text, tracking, training)


def run_trials(ctx, settings, protocols: list[str], variants: list[Variant], seeds: list[int],
               keys: int) -> dict[str, Any]:
    """Every variant on every named dev protocol, one model per training seed.

    Parameters
    ----------
    ctx : benchmarks._context.Context
    settings : benchmarks.bench.BenchSettings
    protocols : list of str
        Dev protocols of ``settings``.
    variants : list of Variant
    seeds : list of int
        Training seeds (:attr:`TrainingParams.seed`).
    keys : int
        Tracker runs per model and variant, random keys ``ctx.seed`` + 0, 1, ...

    Returns
    -------
    dict
        JSON-serialisable: ``rows``, one per protocol, seed, variant and test capture, with
        :data:`METRICS` (means over the keys).
    """
    from benchmarks import methods as M
    from benchmarks._context import descriptor_key
    from carve.hull import CarvingParams
    from tracker.training import NotConvergedWarning, train

    rows: list[dict] = []
    for name in protocols:
        p = next(q for q in settings.protocols if q.name == name)
        train_specs, test_specs = p.captures(settings.width, settings.height, ctx.seed)
        train_dirs = [ctx.capture(s) for s in train_specs]
        test_dirs = [ctx.capture(s) for s in test_specs]
        for seed in seeds:
            models: dict[tuple, Any] = {}
            for v in variants:
                tp = v.training_params(seed, settings.max_iters)
                if tp not in models:
                    t0 = time.perf_counter()
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", NotConvergedWarning)
                        models[tp] = train(train_dirs, tp,
                                           carving=CarvingParams(voxel=settings.voxel),
                                           progress=ctx.progress)
                    ctx.clock.record(f"trials {name}: train, seed {seed}, {v.name}", t0)
                model = models[tp]
                tests = ctx.test_sets(list(zip(test_specs, test_dirs, strict=True)),
                                      [model])[descriptor_key(model)]
                t0 = time.perf_counter()
                run = M.run_tracker(v.name, model, v.params(), tests, seed=ctx.seed)
                runs = [run] + [M.rerun_tracker(run, tests, seed=ctx.seed + r)
                                for r in range(1, keys)]
                scores = [[M.summary(e) for e in M.evaluate_run(r, model, tests)] for r in runs]
                for k, spec in enumerate(test_specs):
                    rows.append({"protocol": name, "seed": seed, "variant": v.name,
                                 "test": spec.name, "subject": spec.subject,
                                 **{m: float(np.mean([s[k][m] for s in scores]))
                                    for m in METRICS}})
                ctx.clock.record(f"trials {name}: seed {seed}, {v.name} ({keys} keys)", t0)
    return {"suite": "trials", "settings": settings.label, "seeds": list(seeds), "keys": keys,
            "variants": [{"name": v.name, "tracking": v.tracking, "training": v.training}
                         for v in variants], "rows": rows}


def trial_tables(doc: dict[str, Any]) -> str:
    """Markdown: per protocol and seed, each variant's means over the test captures; then each
    variant's means over the seeds, and over every protocol and seed."""
    rows = doc["rows"]
    if not rows:
        return ""
    variants = [v["name"] for v in doc["variants"]]
    protocols = list(dict.fromkeys(r["protocol"] for r in rows))
    head = "| " + " | ".join(METRICS) + " |"

    def mean(sel, m):
        return float(np.mean([r[m] for r in sel]))

    lines = [f"Means over each protocol's test captures ({doc['keys']} keys per model); "
             "training seeds as rows", "",
             "| protocol | seed | variant " + head, "|---|---:|---|" + "---:|" * len(METRICS)]
    for p in protocols:
        for s in doc["seeds"]:
            for v in variants:
                sel = [r for r in rows if (r["protocol"], r["seed"], r["variant"]) == (p, s, v)]
                if sel:
                    lines.append(f"| {p} | {s} | {v} | "
                                 + " | ".join(f"{mean(sel, m):.2f}" for m in METRICS) + " |")
    lines += ["", "Means over the seeds", "", "| protocol | variant " + head,
              "|---|---|" + "---:|" * len(METRICS)]
    for p in [*protocols, "all"]:
        for v in variants:
            sel = [r for r in rows if r["variant"] == v and p in ("all", r["protocol"])]
            if not sel:
                continue
            if p == "all":  # each protocol and seed weighs the same
                groups = {(r["protocol"], r["seed"]) for r in sel}
                cells = [float(np.mean([mean([r for r in sel if (r["protocol"], r["seed"]) == g],
                                             m) for g in groups])) for m in METRICS]
            else:
                cells = [mean(sel, m) for m in METRICS]
            lines.append(f"| {p} | {v} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from benchmarks._context import Context
    from benchmarks.bench import full_settings, quick_settings

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True,
                   help="folder for trials.json and trials.md (captures are cached there, as "
                        "the accuracy bench caches them)")
    p.add_argument("--variant", action="append", required=True,
                   help="'default' or name=value,... (TrackingParams; train.NAME for "
                        "TrainingParams); give it once per variant")
    p.add_argument("--protocols", default=None,
                   help="comma-separated dev protocols (default: every dev protocol)")
    p.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    p.add_argument("--keys", type=int, default=2, help="tracker runs per model (default 2)")
    p.add_argument("--quick", action="store_true", help="the quick bench's settings")
    args = p.parse_args(argv)
    settings = quick_settings() if args.quick else full_settings()
    try:
        names = settings.dev_protocols(args.protocols)
    except ValueError as err:
        print(f"{err} (settings are not tried on held-out protocols)", file=sys.stderr)
        return 2
    try:
        variants = [parse_variant(v) for v in args.variant]
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError as err:
        print(str(err).splitlines()[0] if "--variant" in str(err)
              else f"--variant/--seeds: {err}", file=sys.stderr)
        return 2
    if args.keys < 1 or min(seeds) < 0:
        print("--keys must be >= 1 and --seeds whole numbers >= 0", file=sys.stderr)
        return 2
    doc = run_trials(Context(args.out), settings, names, variants, seeds, args.keys)
    write_tables(args.out, "trials", doc, trial_tables(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
