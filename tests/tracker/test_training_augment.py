"""training_data's augmentation stride: the bodies dance every k-th frame only, and those rows
are exactly the rows of an every-frame augmentation."""

from __future__ import annotations

import numpy as np
import pytest

import mocap
from carve.hull import CarvingParams
from tracker.training import training_data


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from studio.synth import synthesize

    out = tmp_path_factory.mktemp("aug") / "capture"
    synthesize(mocap.shipped("18_15.amc"), out, frames=(40, 45), seed=0, progress=False,
               width=160, height=120)
    return out


def test_stride_renders_every_kth_frame(capture):
    kw = dict(carving=CarvingParams(voxel=0.05), augment=1, augment_seed=3, progress=False)
    every = training_data(capture, augment_stride=1, **kw)
    half = training_data(capture, augment_stride=2, **kw)
    assert every.augmented_valid.shape == half.augmented_valid.shape == (1, 5)
    assert every.augmented_valid.all()
    np.testing.assert_array_equal(half.augmented_valid[0], [True, False, True, False, True])
    np.testing.assert_array_equal(half.augmented[0, ::2], every.augmented[0, ::2])
    np.testing.assert_array_equal(half.descriptors, every.descriptors)  # the real frames
    with pytest.raises(ValueError, match="augment_stride"):
        training_data(capture, augment_stride=0, **kw)


def test_the_model_records_each_rows_body(capture):
    """Two training captures with two augmentation bodies each: the back-mapping's rows are
    the 10 real frames (body 0), then each capture's bodies in turn on every 2nd frame (bodies
    1, 2 of the first capture, 3, 4 of the second), and :func:`row_bodies` reads that back
    from the model's metadata."""
    import warnings

    from tracker.model_arrays import row_bodies
    from tracker.params import TrainingParams
    from tracker.training import train

    params = TrainingParams(latent_dim=2, evaluations=3, augment=2, augment_stride=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # three evaluations do not converge
        model = train([capture, capture], params, carving=CarvingParams(voxel=0.05))
    expected = np.r_[np.zeros(10, int), np.repeat([1, 2, 3, 4], 3)]
    np.testing.assert_array_equal(row_bodies(model), expected)
    # The tracker's model weighs front and back against them as five runs of rows.
    from tracker.tracking import VolumeTracker

    vm = VolumeTracker(model).filter.model
    assert vm.by_body and vm.n_bodies == 5
    assert vm.body_runs == ((0, 0, 10), (1, 10, 13), (2, 13, 16), (3, 16, 19), (4, 19, 22))
    # The rows are those bodies' descriptors: capture 0's bodies, then capture 1's (seeded
    # apart, TrainingParams.seed + 1000 n).
    for n, first in ((0, 10), (1, 16)):
        d = training_data(capture, carving=CarvingParams(voxel=0.05), augment=2,
                          augment_seed=params.seed + 1000 * n, augment_stride=2,
                          progress=False)
        rows = np.concatenate([d.augmented[k, ::2] for k in range(2)])
        np.testing.assert_allclose(np.asarray(model.backmap.X)[first:first + 6], rows,
                                   rtol=1e-12, atol=0)
    # A model trained before the bodies were recorded: one body.
    del model.metadata["training"]["augment"]["row_bodies"]
    np.testing.assert_array_equal(row_bodies(model), np.zeros(22, int))
