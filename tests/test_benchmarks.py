"""The benchmarks' shared helpers: JSON output, training settings, test-set keys, stage clock."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks._report import write_json


def test_write_json_is_atomic(tmp_path, monkeypatch):
    path = write_json(tmp_path / "out", "suite.json", {"fps": 1.5})
    assert json.loads(path.read_text()) == {"fps": 1.5}
    # A result that cannot be serialised leaves the previous file and no temporary behind.
    with pytest.raises(TypeError):
        write_json(tmp_path / "out", "suite.json", {"bad": object()})
    assert json.loads(path.read_text()) == {"fps": 1.5}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["suite.json"]


def test_write_json_creates_the_folder(tmp_path):
    path = write_json(tmp_path / "a" / "b", "suite.json", {"x": [1, 2]})
    assert path == tmp_path / "a" / "b" / "suite.json"
    assert json.loads(path.read_text()) == {"x": [1, 2]}


def test_resolve_training_reads_the_settings_defaults():
    from benchmarks._context import resolve_training
    from descriptor import DescriptorParams
    from tracker.params import TrainingParams

    assert resolve_training() == {"bins": DescriptorParams().bins,
                                  "latent_dim": TrainingParams().latent_dim,
                                  "augment": TrainingParams().augment}
    assert resolve_training((10, 8, 2), 3, 0) == {"bins": (10, 8, 2), "latent_dim": 3,
                                                  "augment": 0}
    with pytest.raises(ValueError, match="three counts"):
        resolve_training((5, 16))
    with pytest.raises(ValueError, match="latent_dim"):
        resolve_training(latent_dim=0)


def test_descriptor_key_is_the_models_descriptor_and_carving(tmp_path):
    from types import SimpleNamespace

    from benchmarks._context import descriptor_key
    from carve.hull import CarvingParams
    from descriptor import DescriptorParams
    from tracker.settings import ModelSettings

    def model(bins, voxel, latent_dim=6):
        from tracker.params import TrainingParams

        s = ModelSettings(CarvingParams(voxel=voxel), DescriptorParams(*bins),
                          TrainingParams(latent_dim=latent_dim))
        return SimpleNamespace(metadata={"settings": s.to_record()})

    a = descriptor_key(model((5, 16, 2), 0.035))
    assert a == (DescriptorParams(), CarvingParams(voxel=0.035))
    # The latent dimension does not change the test set; the bins and the voxel do.
    assert descriptor_key(model((5, 16, 2), 0.035, latent_dim=3)) == a
    assert descriptor_key(model((10, 8, 2), 0.035)) != a
    assert descriptor_key(model((5, 16, 2), 0.02)) != a


def test_context_stages_go_through_its_clock(tmp_path):
    import time

    from benchmarks._context import Context

    lines: list[str] = []
    ctx = Context(out=tmp_path, log=lines.append)
    seconds = ctx.clock.record("a stage", time.perf_counter())
    assert ctx.clock.stages == [("a stage", seconds)]
    assert lines[-1].startswith("[bench ") and lines[-1].endswith(f"a stage: {seconds:.1f} s")
    quiet = Context(out=tmp_path, progress=False, log=lines.append)
    quiet.clock.record("silent", time.perf_counter())
    assert len(lines) == 1 and quiet.clock.stages[0][0] == "silent"


@pytest.mark.parametrize("argv, words", [
    (["--videos", "."], "go together"),
    (["--videos", "no-such-folder", "--calibration", "c.toml"], "--videos no-such-folder"),
    (["--videos", ".", "--calibration", "no-such.toml"], "--calibration no-such.toml"),
])
def test_segmentation_bench_checks_its_take_before_any_work(argv, words, capsys, monkeypatch):
    from benchmarks import segmentation

    monkeypatch.setattr(segmentation, "run", lambda **kw: pytest.fail("ran"))
    with pytest.raises(SystemExit) as e:
        segmentation.main(argv)
    assert e.value.code == 2
    assert words in capsys.readouterr().err


def test_tracking_bench_checks_capture_before_any_work(tmp_path, capsys):
    from benchmarks.tracking import main

    assert main(["--capture", str(tmp_path)]) == 2
    assert "--capture needs --model" in capsys.readouterr().err
    assert main(["--model", str(tmp_path / "m.npz"), "--capture", str(tmp_path / "no")]) == 2
    assert "not a capture folder" in capsys.readouterr().err


def test_tracking_bench_tracks_a_captures_frames(tmp_path):
    """``--capture``: the capture's frames as the model's settings carve and describe them,
    one observation per frame, with the ground truth's heading."""
    from types import SimpleNamespace

    import mocap
    from benchmarks.tracking import capture_frames
    from carve.hull import CarvingParams
    from descriptor import DescriptorParams
    from descriptor.sequence import describe_capture
    from studio.synth import synthesize
    from tracker.params import TrainingParams
    from tracker.settings import ModelSettings

    out = tmp_path / "capture"
    synthesize(mocap.shipped("18_15.amc"), out, frames=(40, 44), seed=0, progress=False,
               width=160, height=120)
    carving, dp = CarvingParams(voxel=0.05), DescriptorParams()
    model = SimpleNamespace(metadata={"settings": ModelSettings(carving, dp,
                                                                TrainingParams()).to_record()})
    frames, valid, heading = capture_frames(out, model)
    ref = describe_capture(out, carving=carving, descriptor=dp, progress=False)
    assert len(frames) == 4 and valid.dtype == bool and valid.shape == (4,)
    assert [int(f.n) for f in frames] == ref["n_surface"].tolist()
    truth = mocap.root_trajectory(mocap.read_amc(out / "poses.amc", mocap.read_asf(
        out / "skeleton.asf")))[1]
    np.testing.assert_array_equal(heading, truth)
