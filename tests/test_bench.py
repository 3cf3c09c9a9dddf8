"""``volpose bench``: the quick run end to end (slow), and the CLI's handling of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import mocap
from benchmarks.methods import METHODS
from tracker.cli import main


@pytest.fixture(scope="module")
def quick_run(quick_bench) -> tuple[Path, int]:
    return quick_bench  # tests/conftest.py: one quick run per session


@pytest.mark.slow
def test_quick_bench_runs_every_method_and_writes_reports(quick_run) -> None:
    out, code = quick_run
    assert code == 0
    acc = json.loads((out / "accuracy.json").read_text())
    rows = acc["rows"]
    ran = {r["method"] for r in rows}
    assert set(METHODS) <= ran and "mean pose" in ran
    for r in rows:
        if r["method"] in METHODS:
            assert r["n_estimated"] > 0 and r["fps"] > 0
            for metric in ("rms_deg", "mpjpe_mm", "heading_deg"):
                assert r[metric] is not None and r[metric] >= 0
    for key in ("jax_backend", "jax_devices", "xla_flags", "cores", "load_average_start"):
        assert key in acc["machine"]
    # The trackers ran twice (quick settings: two random keys): the row is the runs' mean.
    for r in rows:
        if r["method"] in ("seed", "volpose"):
            assert r["runs"] == 2 and len(r["rms_deg_runs"]) == 2
            assert r["rms_deg"] == pytest.approx(np.mean(r["rms_deg_runs"]))
            assert r["rms_deg_sd"] == pytest.approx(np.std(r["rms_deg_runs"]))
        else:
            assert "runs" not in r
    # ... and were timed in turn: frames/s from the medians of the interleaved rounds.
    for proto in acc["protocols"]:
        sp = proto["speed"]
        assert sp["rounds"] == len(sp["seconds"]["seed"]) == len(sp["seconds"]["volpose"]) > 1
        ratios = np.asarray(sp["seconds"]["seed"]) / np.asarray(sp["seconds"]["volpose"])
        assert sp["volpose_over_seed"] == pytest.approx(np.median(ratios))
        for r in rows:
            if r["protocol"] == proto["name"] and r["method"] in ("seed", "volpose"):
                frames = r["n_frames"]  # one test subject per quick protocol
                assert r["fps"] == pytest.approx(frames / np.median(sp["seconds"][r["method"]]))
                assert r["fps_alone"] > 0
    text = (out / "accuracy.md").read_text()
    assert all(f"| {m} |" in text for m in METHODS)
    assert "| volpose frames/s over seed's |" in text
    abl = json.loads((out / "ablations.json").read_text())
    assert len(abl["particles"]) >= 2 and len(abl["descriptor"]) >= 2 and len(abl["latent"]) >= 2
    for name in ("particles", "descriptor", "latent"):
        png = out / f"ablation_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "## accuracy" in report and "## ablations" in report
    assert not list(out.glob("**/*.tmp*")), "an atomic write left a temporary file behind"


@pytest.mark.slow
def test_quick_bench_volpose_beats_the_mean_pose(quick_run) -> None:
    out, _ = quick_run
    rows = json.loads((out / "accuracy.json").read_text())["rows"]
    dev = [r for r in rows if r["split"] == "dev"]  # a claim for the held-out split is a result
    for subject in {r["subject"] for r in dev}:
        by = {r["method"]: r for r in dev if r["subject"] == subject}
        assert by["volpose"]["rms_deg"] < by["mean pose"]["rms_deg"]


@pytest.mark.slow
def test_quick_bench_reports_the_splits_and_the_floors(quick_run) -> None:
    out, _ = quick_run
    acc = json.loads((out / "accuracy.json").read_text())
    splits = {p["name"]: p["split"] for p in acc["protocols"]}
    assert splits == {"chicken": "dev", "macarena": "test"}
    macarena = next(p for p in acc["protocols"] if p["name"] == "macarena")
    assert len(macarena["train_takes"]) == 2  # trained on two captures
    for name in splits:
        by = {r["method"]: r for r in acc["rows"] if r["protocol"] == name}
        # finer oracles choose from more combinations: never worse
        assert (by["oracle, per limb"]["rms_deg"] <= by["oracle, halves"]["rms_deg"]
                <= by["oracle"]["rms_deg"])
        for method in ("volpose", "seed", "mean pose"):
            r = by[method]
            assert 0.0 <= r["turned_pct"] <= 100.0 and r["mpjpe_root_mm"] >= 0.0
            assert all(r[f"rms_{g}_deg"] >= 0.0 for g in mocap.LIMB_GROUPS)
    text = (out / "accuracy.md").read_text()
    assert "dev protocols (settings are chosen on these)" in text
    assert "test protocols (held out" in text and "| volpose / mean pose |" in text


def test_interleaved_times_take_turns() -> None:
    from benchmarks.methods import interleaved_times

    calls = []

    def timer(name, seconds):
        def run():
            calls.append(name)
            return seconds
        return run

    times = interleaved_times({"a": timer("a", 1.0), "b": timer("b", 2.0)}, rounds=3)
    assert calls == ["a", "b", "b", "a", "a", "b"]
    assert times == {"a": [1.0] * 3, "b": [2.0] * 3}
    # Short timers get two rounds more at a time until their calls add up to min_seconds
    # (3 rounds: 9 s; 5 rounds: 15 s >= 10 s), within max_rounds.
    calls.clear()
    times = interleaved_times({"a": timer("a", 1.0), "b": timer("b", 2.0)}, rounds=3,
                              min_seconds=10.0, max_rounds=9)
    assert calls == ["a", "b", "b", "a", "a", "b", "b", "a", "a", "b"]
    assert len(times["a"]) == len(times["b"]) == 5
    calls.clear()
    times = interleaved_times({"a": timer("a", 1.0), "b": timer("b", 2.0)}, rounds=3,
                              min_seconds=100.0, max_rounds=6)
    assert len(times["a"]) == 5  # two at a time: a sixth round alone would break the pairs


def test_over_runs_by_hand() -> None:
    from benchmarks.accuracy import _over_runs

    one = {"rms_deg": 10.0, "heading_deg": 4.0}
    assert _over_runs([one]) == one
    two = _over_runs([one, {"rms_deg": 12.0, "heading_deg": 8.0}])
    assert two == {"rms_deg": 11.0, "heading_deg": 6.0, "runs": 2, "rms_deg_runs": [10.0, 12.0],
                   "rms_deg_sd": 1.0}


@pytest.mark.slow
def test_rerun_reuses_the_captures(quick_run) -> None:
    out, _ = quick_run
    from benchmarks._context import CaptureSpec, Context

    spec_file = sorted((out / "captures").glob("*.spec.json"))[0]
    fields = json.loads(spec_file.read_text())
    fields.pop("version")
    spec = CaptureSpec(**{**fields, "frames": tuple(fields["frames"])})
    calibration = out / "captures" / spec.name / "calibration.json"
    before = calibration.stat().st_mtime_ns
    ctx = Context(out=out, progress=False)
    assert ctx.capture(spec) == out / "captures" / spec.name
    assert ctx.reused == [spec.name] and not ctx.synthesised
    assert calibration.stat().st_mtime_ns == before


def test_unknown_suite_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    assert main(["bench", "nosuch", "--quick", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "unknown suite 'nosuch'" in err and "accuracy" in err and len(err.splitlines()) == 1


def test_out_that_is_a_file_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    assert main(["bench", "--quick", "--out", str(target)]) == 2
    assert "not a folder" in capsys.readouterr().err


def _cloud(rng, n: int = 600):
    """An asymmetric body-sized point cloud: a torso and one arm stretched sideways."""
    torso = rng.normal(size=(n, 3)) * [0.15, 0.1, 0.4] + [0.0, 0.0, 1.0]
    arm = np.stack([rng.uniform(0.1, 0.7, n // 3), rng.normal(0, 0.03, n // 3),
                    rng.normal(1.3, 0.03, n // 3)], axis=1)
    return np.concatenate([torso, arm])


def test_heading_search_finds_the_turn_and_the_training_frame(global_random_seed) -> None:
    """The per-frame methods' whole-circle search: a training frame's volume turned by a grid
    heading is matched back to that frame and that heading (sign convention included)."""
    import jax.numpy as jnp

    from benchmarks.methods import _nearest
    from descriptor import DescriptorParams, describe
    from tracker.params import TrackingParams
    from tracker.volume_model import GPDMVolumeModel, observation_from_descriptor

    rng = np.random.default_rng(global_random_seed)
    dp = DescriptorParams()
    vm = GPDMVolumeModel(dp.bins, TrackingParams(n_particles=1, n_search=32))
    grid = vm.grid(jnp.float32)
    clouds = [_cloud(rng) for _ in range(4)]
    # Training descriptors: each cloud in its own body frame.
    obs = [observation_from_descriptor(describe(c, dp, voxel=0.02), dp.capacity) for c in clouds]
    train_V = jnp.concatenate([vm.rotated(o, grid[:1]) for o in obs]).astype(jnp.float64)
    train_A = jnp.asarray(rng.normal(size=(4, 40)))
    j, k = int(rng.integers(4)), int(rng.integers(1, 32))
    psi = float(grid[k])
    c, s = np.cos(psi), np.sin(psi)
    turned = clouds[j] @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # R_z(psi) p
    o = observation_from_descriptor(describe(turned, dp, voxel=0.02), dp.capacity)
    angles, heading, _ = _nearest(vm, grid, train_V, train_A, o.keys[None], o.n[None])
    np.testing.assert_allclose(np.asarray(angles[0]), np.asarray(train_A[j]))
    err = np.angle(np.exp(1j * (float(heading[0]) - psi)))
    assert abs(err) <= np.pi / 16 + 1e-6, (float(heading[0]), psi)
