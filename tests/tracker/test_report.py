"""The demo's report (tracker/report.py): the table's rows and means, report.md, results.json."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import mocap
from tracker.baselines import PoseFloors
from tracker.clock import StageClock
from tracker.demo import QUICK
from tracker.report import SubjectResult, limbs_table, results_table, write_report

MACHINE = {"cores": 2, "jax_version": "0", "jax_backend": "cpu", "jax_devices": ["cpu:0"],
           "platform": "test", "python": "3", "load_average_start": [0.0, 0.0, 0.0]}


def _result(subject: str, rms: float, baseline: float, fps: float = float("nan")):
    ev = SimpleNamespace(rms_deg=rms, geodesic_deg=1.0, mpjpe_mm=50.0, heading_deg=5.0,
                         mpjpe_root_mm=70.0, mpjpe_pose_mm=40.0, turned_share=0.25,
                         rms_seen_deg=rms - 0.5, groups=tuple(mocap.LIMB_GROUPS),
                         rms_per_group=np.arange(1.0, 6.0))
    bl = SimpleNamespace(rms_deg=baseline, mpjpe_mm=80.0, mpjpe_root_mm=90.0)
    floors = PoseFloors(mean_pose=baseline, nearest=3.0, nearest_halves=2.5, nearest_limbs=2.0,
                        nearest_seen=2.75)
    return SubjectResult(dance="chicken", subject=subject, clothing="skirt", n_frames=10,
                         evaluation=ev, baseline=bl, floors=floors,
                         timings={"track_fps": fps, "wall_fps": 20.0}, n_estimated=10,
                         n_reinitialised=0, directory=Path("chicken") / subject)


def test_results_table_rows_and_mean():
    rows = results_table([_result("tall", 6.0, 10.0, fps=300.0),
                          _result("petite", 9.0, 20.0)]).splitlines()
    assert rows[0].startswith("| dance | subject | clothing | frames | RMS (deg) |")
    assert rows[2].startswith("| chicken | tall | skirt | 10 | 6.00 | 10.00 | 0.60 | 3.00 | "
                              "50.0 | 70.0 | 5.0 | 25.0 |")
    assert "| n/a |" in rows[3]  # no tracking fps: not a number, not "nan"
    # The mean row: the ratio of the means (7.5 / 15), not the mean of the ratios.
    assert rows[4].startswith("| **chicken** | **mean** |  | 20 | **7.50** | 15.00 | 0.50 |")
    assert rows[5].startswith("| seed (its own data) |") and "7.3 / 8.8" in rows[5]


def test_limbs_table():
    rows = limbs_table([_result("tall", 6.0, 10.0)]).splitlines()
    assert rows[0].startswith("| dance | subject | spine+head (deg) | left arm (deg) |")
    assert rows[2] == ("| chicken | tall | 1.00 | 2.00 | 3.00 | 4.00 | 5.00 | 5.50 | **6.00** "
                       "| 10.00 | 3.00 | 2.50 | 2.00 | 2.75 |")


def test_write_report(tmp_path):
    clock = StageClock("demo", quiet=True)
    clock.stages.append(("chicken: train", 1.5))
    results = [_result("tall", 6.0, 10.0)]
    figures = [tmp_path / "figures" / "per_joint_chicken_tall.png"]
    kw = dict(settings=QUICK, seed=3, clock=clock, results=results, figures=figures,
              machine=MACHINE, kind="quick", budget_s=600.0)
    report = write_report(tmp_path, complete=False, unconverged=["chicken"], **kw)
    text = report.read_text()
    assert report == tmp_path / "report.md"
    assert "**Partial run**: 1 of 1" in text and "| chicken: train | 1.5 |" in text
    assert "GPDM fit of chicken used its whole budget of 60" in text
    assert "(figures/per_joint_chicken_tall.png)" in text and "seed 3." in text
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["complete"] is False and doc["gpdm_unconverged"] == ["chicken"]
    assert doc["results"][0]["ratio_to_baseline"] == pytest.approx(0.6)
    assert doc["results"][0]["floors_deg"]["nearest_limbs"] == 2.0
    assert doc["results"][0]["per_group_rms_deg"]["right leg"] == 5.0
    assert "## Where the error is" in text
    assert doc["results"][0]["tracking_fps"] is None  # NaN is not JSON
    assert doc["settings"]["max_iters"] == QUICK.max_iters

    text = write_report(tmp_path, complete=True, **kw).read_text()
    assert "Partial run" not in text and "(quick settings)" in text
    assert "used its whole budget" not in text
