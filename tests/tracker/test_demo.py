"""The demo (tracker/demo.py): the end-to-end test of issue 5 on a small simulated capture.

Simulate a training capture and a test capture of another subject preset in other clothes,
train, track, evaluate: tracking must be clearly better than predicting the mean training pose
for every frame (at most 60% of its RMS joint-angle error), and the report, the figures and
every per-subject file must be written. Sizes are reduced (images, voxels, frames, iterations)
to fit the test budget.

The test subject dances motion the model was trained on (frames 60:90 of the training take
18_15, inside its 48:108), so the bar measures the tracker, not the data: across performers
even the nearest-training-pose oracle (:func:`tracker.baselines.nearest_training_pose_rms`)
comes near or above 60% of the mean-pose error (docs/results.md), so a bar there would be
set by the data.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from tracker.demo import CHICKEN, QUICK, Dance, DemoSettings, run_demo

#: The issue's bar: tracking RMS at most this fraction of the mean-pose baseline's.
MAX_RATIO = 0.6
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

TINY = replace(
    QUICK,
    dances=(Dance("chicken", "18_15.amc", (48, 108), "average", "skirt",
                  "18_15.amc", (60, 90), (("tall", "kimono"),)),),
    width=320, height=240, voxel=0.035, max_iters=40, n_particles=None, strip_count=3,
)
# n_particles None: the default tracker (TrackingParams().n_particles).


@pytest.fixture(scope="module")
def tiny_demo(tmp_path_factory):
    """One run of the demo on TINY settings, shared by the tests below (seeded: 42)."""
    out = tmp_path_factory.mktemp("demo") / "demo"
    return out, run_demo(out, seed=42, progress=False, settings=TINY)


@pytest.mark.slow
def test_demo_end_to_end(tiny_demo):
    out, result = tiny_demo
    (r,) = result.results
    assert (r.dance, r.subject, r.clothing, r.n_frames) == ("chicken", "tall", "kimono", 30)
    assert r.n_estimated == 30
    ev, base = r.evaluation, r.baseline
    assert math.isfinite(ev.rms_deg) and base.rms_deg > 0

    # Files of the subject: estimate, per-frame JSON, metrics; the model and captures.
    sub = out / "chicken" / "tall"
    assert (sub / "estimate.bvh").read_text().startswith("HIERARCHY")
    frames = json.loads((sub / "frames.json").read_text())
    assert frames["n_frames"] == 30 and len(frames["frames"]) == 30
    metrics = json.loads((sub / "metrics.json").read_text())
    assert metrics["rms_deg"] == pytest.approx(ev.rms_deg)
    assert (out / "chicken" / "model.npz").is_file()
    assert (sub / "capture" / "calibration.json").is_file()

    # The report: table with both numbers, stage times, machine, every figure.
    report = (out / "report.md").read_text()
    assert result.report == out / "report.md"
    assert "Partial run" not in report
    assert f"{ev.rms_deg:.2f}" in report and f"{base.rms_deg:.2f}" in report
    assert "7.3" in report and "8.8" in report and "data differ" in report
    assert "| **total** |" in report and "backend" in report
    names = {p.name for p in result.figures}
    assert names == {"latent_chicken.png", "skeletons_chicken.png",
                     "per_joint_chicken_tall.png"}
    for p in result.figures:
        assert p.read_bytes()[:8] == PNG_MAGIC
        assert f"(figures/{p.name})" in report
    doc = json.loads((out / "results.json").read_text())
    assert doc["complete"] is True
    assert doc["results"][0]["ratio_to_baseline"] == pytest.approx(r.ratio)
    # No temporary files left behind by the atomic writes.
    assert not [p for p in out.rglob(".*.tmp*")]

    # Tracking beats predicting the mean training pose for every frame.
    assert ev.rms_deg < base.rms_deg, (ev.rms_deg, base.rms_deg)


@pytest.mark.slow
def test_demo_meets_the_issue_bar(tiny_demo):
    """Issue 5's bar, and a heading that is not half a turn off (a body in other clothes than
    the training take's can match the training descriptors better when turned round)."""
    _, result = tiny_demo
    (r,) = result.results
    ev, base = r.evaluation, r.baseline
    assert ev.rms_deg <= MAX_RATIO * base.rms_deg, (
        f"tracking RMS {ev.rms_deg:.2f} deg is {r.ratio:.2f} of the mean-pose baseline's "
        f"{base.rms_deg:.2f} deg (want <= {MAX_RATIO}); heading error {ev.heading_deg:.1f} deg")
    assert ev.heading_deg < 30, ev.heading_deg


def test_settings_are_checked():
    with pytest.raises(ValueError, match="test subjects must differ"):
        replace(CHICKEN, tests=(("tall", "skirt"), ("tall", "kimono")))
    with pytest.raises(ValueError, match="at least one dance"):
        DemoSettings(dances=())


def test_cli_demo_rejects_a_file_as_out(tmp_path, capsys):
    from tracker.cli import main

    target = tmp_path / "not-a-folder"
    target.write_text("x")
    assert main(["demo", "--out", str(target), "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("volpose demo: error:") and "not-a-folder" in err
