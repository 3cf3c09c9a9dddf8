"""The ``ablations`` suite of ``volpose bench``: what volpose's accuracy and speed depend on.

On one dance (train on one capture, test on its test subjects, all methods on the same
descriptors), each setting changed alone from volpose's defaults:

- **particles**: ``TrackingParams(n_particles=P)`` -> RMS error and frames/s;
- **descriptor resolution**: train with ``DescriptorParams(nz, na, nr)`` -> RMS error;
- **latent dimension**: train with ``TrainingParams(latent_dim=d)`` -> RMS error and training
  time.

Every other setting is volpose's default (``TrackingParams()``, ``TrainingParams()``, except
the augmentation bodies: see :class:`AblationSettings`), and the default value of each ablated
setting is always among the values tried. The plots (matplotlib, PNG) go to
``DIR/ablation_<name>.png``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import methods as M
from benchmarks._context import CaptureSpec, Context, descriptor_key, resolve_training

__all__ = ["AblationSettings", "run_ablations", "ablation_tables", "ablation_plots"]


@dataclass(frozen=True, slots=True)
class AblationSettings:
    """Sizes of the ablation suite.

    Parameters
    ----------
    dance : tracker.demo.Dance
    particles : tuple of int
    bins : tuple of (nz, na, nr)
    latent_dims : tuple of int
    max_iters : int
        GPDM budget of every ablation model.
    augment : int or None
        Augmentation bodies of every ablation model (None: ``TrainingParams().augment``). The
        bench's settings give 0, to bound the time: rendering and carving the bodies again for
        every model would multiply the suite's time; its test subject wears the training
        subject's clothes, where augmentation matters least.
    """

    dance: Any
    particles: tuple[int, ...]
    bins: tuple[tuple[int, int, int], ...]
    latent_dims: tuple[int, ...]
    max_iters: int
    augment: int | None = 0

    def __post_init__(self) -> None:
        if min(self.particles, default=1) < 1 or min(self.latent_dims, default=1) < 1:
            raise ValueError("AblationSettings: particles and latent dimensions must be >= 1")


def _with_default(values, default) -> list:
    return sorted(set(values) | {default})


def run_ablations(ctx: Context, settings) -> dict[str, Any]:
    """Run the three ablations; returns the suite's JSON document (plots written beside)."""
    a: AblationSettings = settings.ablation
    d = a.dance
    common = dict(noise="none", width=settings.width, height=settings.height, seed=ctx.seed)
    train_spec = CaptureSpec(d.train_take, tuple(d.train_frames), d.train_subject,
                             d.train_clothing, **common)
    test_specs = [CaptureSpec(d.test_take, tuple(d.test_frames), s, c, **common)
                  for s, c in d.tests]
    train_dir = ctx.capture(train_spec)
    test_dirs = [ctx.capture(s) for s in test_specs]
    captures = list(zip(test_specs, test_dirs, strict=True))
    kw = resolve_training(augment=a.augment)
    default_bins, default_latent = kw["bins"], kw["latent_dim"]
    n_default = M.TrackingParams().n_particles

    # Train every model first, so that each test capture is carved once for all descriptors.
    models: dict[tuple, tuple] = {}
    for bins in _with_default(a.bins, default_bins):
        models[("bins", bins)] = ctx.model(train_dir, voxel=settings.voxel,
                                           max_iters=a.max_iters, bins=bins,
                                           latent_dim=default_latent, augment=a.augment)
    for q in _with_default(a.latent_dims, default_latent):
        models[("latent", q)] = ctx.model(train_dir, voxel=settings.voxel,
                                          max_iters=a.max_iters, bins=default_bins,
                                          latent_dim=q, augment=a.augment)
    tests = ctx.test_sets(captures, [m for m, _ in models.values()])
    default_model = models[("latent", default_latent)][0]

    done: dict[tuple, dict] = {}

    def track(label: str, model, params) -> dict:
        # The defaults of the three ablations are one and the same run.
        if (id(model), params) in done:
            return done[(id(model), params)]
        t0 = time.perf_counter()
        sets = tests[descriptor_key(model)]
        run = M.run_tracker(label, model, params, sets, seed=ctx.seed)
        ev = M.evaluate_run(run, model, sets)
        ctx.clock.record(f"ablation {label}: {run.fps:.0f} frames/s", t0)
        done[(id(model), params)] = {"rms_deg": float(np.mean([e.rms_deg for e in ev])),
                "mpjpe_mm": float(np.mean([e.mpjpe_mm for e in ev])),
                "heading_deg": float(np.mean([e.heading_deg for e in ev])),
                "per_subject_rms_deg": [float(e.rms_deg) for e in ev],
                "fps": float(run.fps), "compile_s": float(run.compile_s)}
        return done[(id(model), params)]

    particles = []
    for p in _with_default(a.particles, n_default):
        r = track(f"particles={p}", default_model, replace(M.TrackingParams(), n_particles=p))
        particles.append({"n_particles": p, "default": p == n_default, **r})
    descriptor = []
    for bins in _with_default(a.bins, default_bins):
        model, train_s = models[("bins", bins)]
        r = track("bins={}x{}x{}".format(*bins), model, M.TrackingParams())
        descriptor.append({"bins": list(bins), "n_features": int(np.prod(bins)),
                           "default": bins == default_bins, "train_s": train_s, **r})
    latent = []
    for q in _with_default(a.latent_dims, default_latent):
        model, train_s = models[("latent", q)]
        r = track(f"latent={q}", model, M.TrackingParams())
        stages = model.metadata.get("training", {}).get("stages", {})
        latent.append({"latent_dim": q, "default": q == default_latent, "train_s": train_s,
                       "gpdm_run_s": float(stages.get("gpdm", {}).get("run_s", np.nan)),
                       **r})
    # A model shared by two ablations (the defaults) was timed once; report that time.
    shared_s = max(models[("bins", default_bins)][1], models[("latent", default_latent)][1])
    for row in descriptor + latent:
        if row["default"]:
            row["train_s"] = shared_s
    doc = {"suite": "ablations", "dance": d.name, "train": train_spec.name,
           "tests": [s.name for s in test_specs], "max_iters": a.max_iters,
           "defaults": {"n_particles": n_default, "bins": list(default_bins),
                        "latent_dim": default_latent, "augment": kw.get("augment")},
           "particles": particles, "descriptor": descriptor, "latent": latent}
    doc["plots"] = [str(p.name) for p in ablation_plots(doc, ctx.out)]
    return doc


def ablation_tables(doc: dict[str, Any]) -> str:
    """Markdown tables of the three ablations."""
    out = [f"Dance `{doc['dance']}`: train `{doc['train']}`, test "
           + ", ".join(f"`{t}`" for t in doc["tests"])
           + f"; GPDM budget {doc['max_iters']} evaluations"
           + (f", {doc['defaults']['augment']} augmentation bodies"
              if doc["defaults"].get("augment") is not None else "")
           + "; mean over the test subjects.", "",
           "| particles | RMS (deg) | MPJPE (mm) | heading (deg) | frames/s | compile (s) |",
           "|---:|---:|---:|---:|---:|---:|"]
    for r in doc["particles"]:
        mark = " (default)" if r["default"] else ""
        out.append(f"| {r['n_particles']}{mark} | {r['rms_deg']:.2f} | {r['mpjpe_mm']:.1f} | "
                   f"{r['heading_deg']:.1f} | {r['fps']:.0f} | {r['compile_s']:.1f} |")
    out += ["", "| descriptor (nz x na x nr) | features | RMS (deg) | MPJPE (mm) | "
            "heading (deg) | training (s) |", "|---|---:|---:|---:|---:|---:|"]
    for r in doc["descriptor"]:
        mark = " (default)" if r["default"] else ""
        out.append("| {}x{}x{}{} | {} | {:.2f} | {:.1f} | {:.1f} | {:.0f} |".format(
            *r["bins"], mark, r["n_features"], r["rms_deg"], r["mpjpe_mm"], r["heading_deg"],
            r["train_s"]))
    out += ["", "| latent dimension | RMS (deg) | MPJPE (mm) | heading (deg) | training (s) | "
            "GPDM fit (s) |", "|---:|---:|---:|---:|---:|---:|"]
    for r in doc["latent"]:
        mark = " (default)" if r["default"] else ""
        out.append(f"| {r['latent_dim']}{mark} | {r['rms_deg']:.2f} | {r['mpjpe_mm']:.1f} | "
                   f"{r['heading_deg']:.1f} | {r['train_s']:.0f} | {r['gpdm_run_s']:.0f} |")
    return "\n".join(out)


def ablation_plots(doc: dict[str, Any], out: Path) -> list[Path]:
    """``ablation_particles.png``, ``ablation_descriptor.png``, ``ablation_latent.png``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from tracker.figures import save_figure

    paths = []
    p = doc["particles"]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    x = [r["n_particles"] for r in p]
    ax.plot(x, [r["rms_deg"] for r in p], "o-", color="tab:red", label="RMS error")
    ax.set_xscale("log")
    ax.set_xlabel("particles")
    ax.set_ylabel("RMS joint-angle error (deg)", color="tab:red")
    ax2 = ax.twinx()
    ax2.plot(x, [r["fps"] for r in p], "s--", color="tab:blue", label="frames/s")
    ax2.set_ylabel("frames/s (batched)", color="tab:blue")
    ax.set_title(f"{doc['dance']}: particles")
    fig.tight_layout()
    paths.append(save_figure(fig, Path(out) / "ablation_particles.png"))
    plt.close(fig)

    dsc = doc["descriptor"]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    labels = ["{}x{}x{}".format(*r["bins"]) for r in dsc]
    colours = ["tab:red" if r["default"] else "tab:grey" for r in dsc]
    ax.bar(labels, [r["rms_deg"] for r in dsc], color=colours)
    ax.set_xlabel("descriptor bins nz x na x nr (red: default)")
    ax.set_ylabel("RMS joint-angle error (deg)")
    ax.set_title(f"{doc['dance']}: descriptor resolution")
    fig.tight_layout()
    paths.append(save_figure(fig, Path(out) / "ablation_descriptor.png"))
    plt.close(fig)

    lat = doc["latent"]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    x = [r["latent_dim"] for r in lat]
    ax.plot(x, [r["rms_deg"] for r in lat], "o-", color="tab:red")
    ax.set_xlabel("latent dimension")
    ax.set_ylabel("RMS joint-angle error (deg)", color="tab:red")
    ax2 = ax.twinx()
    ax2.plot(x, [r["train_s"] for r in lat], "s--", color="tab:blue")
    ax2.set_ylabel("training time (s)", color="tab:blue")
    ax.set_title(f"{doc['dance']}: latent dimension")
    fig.tight_layout()
    paths.append(save_figure(fig, Path(out) / "ablation_latent.png"))
    plt.close(fig)
    return paths
