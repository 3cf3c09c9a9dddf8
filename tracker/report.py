"""The demo's report: one result per test capture, the results table, ``report.md`` and
``results.json``.

:class:`SubjectResult` is one test capture's outcome; :func:`results_table` lays the results
out as the seed's table (markdown); :func:`write_report` writes the whole report and its
machine-readable twin, atomically. :mod:`tracker.demo` runs the protocol and calls these.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from carve.files import atomic_text
from tracker.output import jsonable

__all__ = ["SubjectResult", "results_table", "limbs_table", "write_report", "SEED_RMS_DEG"]

#: The seed's reported mean RMS joint-angle errors (degrees) on its two dances (real captures of
#: other performers: not the same data, so not comparable number for number).
SEED_RMS_DEG: tuple[float, float] = (7.3, 8.8)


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
        The mean training pose against the ground truth
        (:func:`tracker.baselines.mean_pose_baseline`).
    floors : tracker.baselines.PoseFloors
        The oracle floors of this capture against the training poses (degrees).
    timings : dict
        :attr:`tracker.live.TrackResult.timings` (median ms and frames/s per stage).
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
    floors: Any
    timings: dict
    n_estimated: int
    n_reinitialised: int
    directory: Path

    @property
    def oracle_rms_deg(self) -> float:
        """The whole-pose nearest-training-pose oracle (degrees)."""
        return float(self.floors.nearest)

    @property
    def ratio(self) -> float:
        """Tracker RMS error over the mean-pose baseline's (below 1: the tracker helps)."""
        b = float(self.baseline.rms_deg)
        return float(self.evaluation.rms_deg) / b if b > 0 else math.inf

    def to_dict(self) -> dict[str, Any]:
        """The numbers of one row of ``results.json`` (plain JSON values)."""
        ev, bl = self.evaluation, self.baseline
        return {
            "dance": self.dance, "subject": self.subject, "clothing": self.clothing,
            "n_frames": self.n_frames, "n_estimated": self.n_estimated,
            "n_reinitialised": self.n_reinitialised,
            "rms_deg": float(ev.rms_deg), "geodesic_deg": float(ev.geodesic_deg),
            "mpjpe_mm": float(ev.mpjpe_mm), "heading_deg": float(ev.heading_deg),
            "mpjpe_root_mm": float(ev.mpjpe_root_mm), "mpjpe_pose_mm": float(ev.mpjpe_pose_mm),
            "turned_pct": 100.0 * float(ev.turned_share), "rms_seen_deg": float(ev.rms_seen_deg),
            "per_group_rms_deg": {g: float(v) for g, v in zip(ev.groups, ev.rms_per_group,
                                                              strict=True)},
            "baseline_rms_deg": float(bl.rms_deg), "baseline_mpjpe_mm": float(bl.mpjpe_mm),
            "baseline_mpjpe_root_mm": float(bl.mpjpe_root_mm),
            "ratio_to_baseline": self.ratio,
            "nearest_training_pose_rms_deg": self.oracle_rms_deg,
            "floors_deg": self.floors.to_dict(),
            "tracking_fps": float(self.timings.get("track_fps", float("nan"))),
            "end_to_end_fps": float(self.timings.get("end_to_end_fps", float("nan"))),
            "wall_fps": float(self.timings.get("wall_fps", float("nan"))),
            "timings": self.timings,
            "directory": str(self.directory),
        }


def _fmt(value: float, digits: int) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.{digits}f}"


_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("RMS (deg)", "rms_deg", 2),
    ("mean-pose RMS (deg)", "baseline_rms_deg", 2),
    ("ratio", "ratio_to_baseline", 2),
    ("nearest training pose (deg)", "nearest_training_pose_rms_deg", 2),
    ("MPJPE (mm)", "mpjpe_mm", 1),
    ("MPJPE with root orientation (mm)", "mpjpe_root_mm", 1),
    ("heading (deg)", "heading_deg", 1),
    ("turned > 90 deg (%)", "turned_pct", 1),
    ("tracking fps", "tracking_fps", 0),
    ("end-to-end fps (wall)", "wall_fps", 1),
)


def results_table(results: Sequence[SubjectResult]) -> str:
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


def limbs_table(results: Sequence[SubjectResult]) -> str:
    """Where the error is (markdown): per test capture the RMS of each limb group, the RMS
    without the unseen wrist twists, and the oracle floors beside the tracker's RMS.

    Parameters
    ----------
    results : sequence of SubjectResult

    Returns
    -------
    str
    """
    import mocap

    groups = list(mocap.LIMB_GROUPS)
    floors = (("mean pose", "mean_pose"), ("nearest", "nearest"),
              ("nearest, halves", "nearest_halves"), ("nearest, per limb", "nearest_limbs"),
              ("nearest, wrists given", "nearest_seen"))
    head = ["dance", "subject", *(f"{g} (deg)" for g in groups), "without wrist twists",
            "RMS", *(f"floor: {label}" for label, _ in floors)]
    rows = ["| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
    for r in results:
        ev = r.evaluation
        cells = [r.dance, r.subject, *(f"{v:.2f}" for v in ev.rms_per_group),
                 f"{ev.rms_seen_deg:.2f}", f"**{ev.rms_deg:.2f}**",
                 *(f"{getattr(r.floors, key):.2f}" for _, key in floors)]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


_NOTES = [
    "- **RMS**: mean over frames of the RMS joint-angle error over the 40 evaluated "
    "channels (wrapped to [-180, 180)), the seed's headline metric. **MPJPE**: 18 evaluated "
    "joints on the test subject's skeleton, root translation and heading aligned. "
    "**heading**: mean absolute root-yaw error.",
    "- **mean-pose RMS**: predicting the mean training pose for every frame (what a "
    "tracker that learned nothing scores); **ratio** = RMS / mean-pose RMS.",
    "- **nearest training pose**: an oracle that picks, knowing the truth, the training "
    "pose closest to each test frame: how near the training data come to the test poses "
    "at all (another performer's take holds postures the training performer never made); "
    "a tracker whose poses come from the training data cannot do much better. The limb "
    "table's finer floors let the oracle pick the upper and lower body, or each limb group, "
    "from different training frames (what recombining limbs could reach), or give it the "
    "wrist twists a hull cannot show.",
    "- **MPJPE with root orientation**: the same joints with the estimate's own heading and "
    "tilt (translation aligned only); **turned > 90 deg**: the share of frames tracked "
    "facing more than a quarter turn away.",
    "- **tracking fps**: the jitted filter step + pose regression per frame (median after "
    "the first frame); **end-to-end fps (wall)**: frames per wall-clock second of the whole "
    "loop after the first frame, from the PNG files (read + carve + describe + track, "
    "carving of the next frame overlapping the tracking of this one).",
    f"- The seed reported {SEED_RMS_DEG[0]} and {SEED_RMS_DEG[1]} degrees on its two "
    "dances: real multi-camera captures of other performers with a mocap suit as ground "
    "truth. The data differ (simulated studio, CMU takes, other subjects), so compare "
    "the order of magnitude, not the digits.",
]

_CAPTIONS = {
    "latent": "Latent-space tracking (the seed's Figure 4): the learned training "
              "trajectory (grey), each test frame's descriptor back-mapped alone with the "
              "true heading (blue dots, no dynamics), and the tracked estimates (red).",
    "skeletons": "Estimated (red) and true (green) skeletons projected into one camera's "
                 "silhouettes (the seed's Figure 3).",
    "per_joint": "Per-joint RMS joint-angle and geodesic errors.",
}


def _markdown(*, settings, seed: int, results: Sequence[SubjectResult],
              stages: Sequence[tuple[str, float]], total: float, machine: dict,
              figures: Sequence[Path], unconverged: Sequence[str], complete: bool, kind: str,
              budget_s: float) -> str:
    s = settings
    done, planned = len(results), s.n_tests
    lines = ["# volpose demo", ""]
    if not complete:
        lines += [f"**Partial run**: {done} of {planned} test captures done so far "
                  f"({total:.0f} s).", ""]
    lines += [
        "Train on one simulated subject, track other subject presets (the protocol of "
        "`tracker/demo.py`), on the CMU mocap volpose ships, simulated in the studio: 8 cameras "
        f"{s.width}x{s.height}, silhouette noise `{s.noise}`; carving {s.voxel * 100:g} cm "
        f"voxels; GPDM budget {s.max_iters} evaluations; seed {seed}.",
        "",
    ]
    for d in s.dances:
        a, b = d.train_frames
        c, e = d.test_frames
        tests = ", ".join(f"{subject} ({clothing})" for subject, clothing in d.tests)
        lines.append(f"- **{d.name}**: train on {d.train_take} frames {a}:{b} as "
                     f"{d.train_subject} ({d.train_clothing}); test on {d.test_take} frames "
                     f"{c}:{e} as {tests}.")
    if unconverged:
        lines += ["", f"The GPDM fit of {', '.join(unconverged)} used its whole budget of "
                      f"{s.max_iters} evaluations without converging."]
    lines += ["", "## Results", "", results_table(results), "", *_NOTES, "",
              "## Where the error is", "", limbs_table(results), "",
              "## Time per stage (wall clock)", "", "| stage | seconds |", "|---|---:|"]
    lines += [f"| {name} | {sec:.1f} |" for name, sec in stages]
    lines += [f"| **total** | **{total:.1f}** |", ""]
    if complete and kind == "full":
        verdict = "within" if total <= budget_s else "OVER"
        lines += [f"Total {total / 60:.1f} min: {verdict} the {budget_s / 60:.0f}-minute "
                  "budget of the full demo.", ""]
    elif complete:
        lines += [f"Total {total / 60:.1f} min ({kind} settings).", ""]
    m = machine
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
    for fig in figures:
        kind_ = "per_joint" if fig.stem.startswith("per_joint") else fig.stem.split("_")[0]
        lines += [f"![{fig.stem}](figures/{fig.name})", "", f"*{fig.stem}*: {_CAPTIONS[kind_]}",
                  ""]
    lines += [
        "## Files",
        "",
        "Per dance: `<dance>/train/` (training capture), `<dance>/model.npz`; per test "
        "subject: `<dance>/<subject>/capture/`, `estimate.bvh` (on the test subject's "
        "skeleton), `frames.json`, `metrics.json`. All numbers: `results.json`.",
        "",
    ]
    return "\n".join(lines)


def write_report(out: Path, *, settings, seed: int, clock, results: Sequence[SubjectResult],
                 figures: Sequence[Path], machine: dict, unconverged: Sequence[str] = (),
                 complete: bool, kind: str, budget_s: float) -> Path:
    """Write ``out/report.md`` and ``out/results.json`` (atomically).

    Parameters
    ----------
    out : Path
        The demo's folder; figure paths are relative to ``out / "figures"``.
    settings : tracker.demo.DemoSettings
    seed : int
    clock : tracker.clock.StageClock
        The run's stages and start.
    results : sequence of SubjectResult
    figures : sequence of Path
    machine : dict
        :func:`tracker.runtime.settings`, with ``load_average_end`` once the run is done.
    unconverged : sequence of str
        Dances whose GPDM fit ended on its budget.
    complete : bool
        False while test captures remain (the report says "Partial run").
    kind : {"full", "quick", "custom"}
        Which settings ran; a complete full run is held to ``budget_s`` seconds.
    budget_s : float

    Returns
    -------
    Path
        ``out / "report.md"``.
    """
    total = clock.elapsed()
    text = _markdown(settings=settings, seed=seed, results=results, stages=clock.stages,
                     total=total, machine=machine, figures=figures, unconverged=unconverged,
                     complete=complete, kind=kind, budget_s=budget_s)
    doc = jsonable({
        "complete": complete,
        "total_s": total,
        "seed": seed,
        "settings": asdict(settings),
        "machine": machine,
        "stages": [{"stage": n, "seconds": s} for n, s in clock.stages],
        "results": [r.to_dict() for r in results],
        "gpdm_unconverged": list(unconverged),
        "seed_reported_rms_deg": list(SEED_RMS_DEG),
        "figures": [str(f) for f in figures],
    })
    atomic_text(out / "results.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return atomic_text(out / "report.md", text)
