"""The figures module (tracker/figures.py): every figure is written, no global pyplot state,
and the back-mapped latent inputs come from tracking's own descriptors."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest

import mocap
from tracker.evaluation import evaluate
from tracker.figures import (
    PLOT_NAMES,
    backmapped_latent,
    latent_figure,
    save_figure,
    strip_frames,
    write_plots,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _no_pyplot_figures() -> bool:
    plt = sys.modules.get("matplotlib.pyplot")
    return plt is None or plt.get_fignums() == []


def test_write_plots(tmp_path):
    truth = mocap.resample(mocap.read_motion(mocap.shipped("05_02.amc")), 30.0).slice(60, 66)
    values = truth.values.copy()
    values[:, truth.skeleton.channel_index("lfemur.rx")] += 10.0
    backend = matplotlib.get_backend()
    paths = write_plots(evaluate(truth.replace(values=values), truth), tmp_path / "plots")
    assert [p.name for p in paths] == list(PLOT_NAMES)
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC
    assert matplotlib.get_backend() == backend and _no_pyplot_figures()
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match="file"):
        write_plots(evaluate(truth, truth), tmp_path / "file")


def test_latent_figure(tmp_path):
    rng = np.random.default_rng(0)
    training, backmapped, tracked = rng.normal(size=(10, 3)), rng.normal(size=(4, 3)), \
        rng.normal(size=(4, 3))
    fig = latent_figure(training, backmapped, tracked, training_lengths=[6, 4],
                        backmapped_valid=[True, False, True, True], title="t")
    assert save_figure(fig, tmp_path / "latent.png").read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError, match="add up to"):
        latent_figure(training, backmapped, tracked, training_lengths=[3, 4])
    with pytest.raises(ValueError, match="same latent dimension"):
        latent_figure(training, backmapped[:, :2], tracked)
    assert _no_pyplot_figures()


def test_strip_frames_spread_over_estimated_frames():
    has = np.array([False, True, True, False, True, True, True, False])
    assert strip_frames(has, 3).tolist() == [1, 4, 6]
    assert strip_frames(has, 10).tolist() == [1, 2, 4, 5, 6]
    assert strip_frames(np.zeros(4, bool), 3).size == 0


class _LinearBackmap:
    """A stand-in model: the back-mapping is a fixed linear map (the GP's mean would do)."""

    latent_dim = 3

    def __init__(self, n_features: int) -> None:
        self.weights = np.random.default_rng(1).normal(size=(n_features, self.latent_dim))

    def descriptor_to_latent(self, V):
        V = np.asarray(V, np.float64)
        return V @ self.weights, np.zeros(len(V))


@pytest.mark.filterwarnings("ignore::tracker.training.NotConvergedWarning")
def test_backmapped_latent_matches_the_training_path(tmp_path):
    """Tracking's descriptors turned by the true heading give the rows training_data computes
    by carving again: the figure needs no second carving."""
    from carve.capture import open_capture
    from carve.hull import CarvingParams
    from descriptor.sequence import capture_frames
    from studio.synth import synthesize
    from tracker.training import training_data

    synthesize(mocap.shipped("18_15.amc"), tmp_path / "cap", frames=(40, 46), seed=0,
               progress=False, width=256, height=192)
    cap = open_capture(tmp_path / "cap")
    carving = CarvingParams(voxel=0.04)
    frames = capture_frames(cap, carving)
    try:
        descriptors = [f.descriptor for f in frames]
    finally:
        frames.close()
    truth = cap.ground_truth()
    model = _LinearBackmap(descriptors[0].params.n_features)
    latent, valid = backmapped_latent(model, descriptors, truth)

    data = training_data(cap, carving=carving, progress=False)
    np.testing.assert_array_equal(valid, data.valid)
    assert valid.any()
    want = np.full_like(latent, np.nan)
    want[data.valid] = model.descriptor_to_latent(data.descriptors[data.valid])[0]
    np.testing.assert_array_equal(latent, want)
    with pytest.raises(ValueError, match="descriptors but the ground truth"):
        backmapped_latent(model, descriptors[:-1], truth)


def test_backmapped_latent_without_usable_frames():
    empty = SimpleNamespace(empty=True, n_surface=0, params=SimpleNamespace(n_features=4))
    truth = mocap.resample(mocap.read_motion(mocap.shipped("05_02.amc")), 30.0).slice(0, 2)
    latent, valid = backmapped_latent(_LinearBackmap(4), [empty, empty], truth)
    assert not valid.any() and np.isnan(latent).all()
