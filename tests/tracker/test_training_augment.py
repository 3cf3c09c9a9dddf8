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
