"""descriptor/sequence.py: the one carve -> describe loop, pipelined or not, and descriptor
files."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from carve.hull import CarvingParams, build_tables, carve
from descriptor.cylindrical import DescriptorParams, describe
from descriptor.sequence import (
    MIN_SURFACE_VOXELS,
    describe_frames,
    read_descriptors,
    usable,
    write_descriptors,
)
from tests.reference.carve_ref import body_blobs, camera_ring, ellipsoid_silhouettes

BOX = (-0.6, -0.6, 0.0, 0.6, 0.6, 1.9)
DPARAMS = DescriptorParams(5, 16, 2)


@pytest.fixture(scope="module")
def scene():
    cams = camera_ring(4, width=160, height=120, focal=150.0)
    frames = [ellipsoid_silhouettes(cams, body_blobs(p, heading=0.4 * p))
              for p in np.linspace(0.0, 1.2, 5)]
    frames[2] = np.zeros_like(frames[0])  # nobody in view
    tables = build_tables(cams, box=BOX, params=CarvingParams(voxel=0.05))
    return cams, frames, tables


@pytest.mark.parametrize("pipeline", [False, True])
def test_frames_are_carved_and_described_as_by_hand(scene, pipeline):
    _, frames, tables = scene
    got = list(describe_frames(enumerate(frames), tables, DPARAMS, pipeline=pipeline))
    assert [f.index for f in got] == list(range(len(frames)))
    for f, sil in zip(got, frames, strict=True):
        want = describe(carve(sil, tables), DPARAMS)
        np.testing.assert_array_equal(f.descriptor.features, want.features)
        np.testing.assert_array_equal(f.grid.occupancy, carve(sil, tables).occupancy)
        assert f.usable == usable(want)
        assert min(f.read_s, f.carve_s, f.describe_s) >= 0
    assert [f.usable for f in got] == [True, True, False, True, True]


def test_usable_needs_enough_surface(scene):
    few = describe(np.random.default_rng(0).random((MIN_SURFACE_VOXELS - 1, 3)), DPARAMS)
    assert not usable(few) and not usable(describe(np.zeros((0, 3)), DPARAMS))


def test_a_source_error_reaches_the_caller_and_stops_the_worker(scene):
    _, frames, tables = scene

    def failing():
        for i, f in enumerate(frames):
            if i == 3:
                raise ValueError("frame 3: corrupt silhouette")
            yield i, f

    before = threading.active_count()
    seen = []
    with pytest.raises(ValueError, match="frame 3"):
        for f in describe_frames(failing(), tables, DPARAMS, pipeline=True):
            seen.append(f.index)
    assert seen == [0, 1, 2] and threading.active_count() == before


def test_closing_early_stops_the_worker(scene):
    _, frames, tables = scene
    before = threading.active_count()
    it = describe_frames(enumerate(frames), tables, DPARAMS, pipeline=True)
    assert next(it).index == 0
    it.close()
    assert threading.active_count() == before


def test_descriptor_file_round_trip_and_refusals(tmp_path):
    arrays = {"descriptors": np.ones((2, 3), np.float32), "bins": np.array([1, 3, 1])}
    path = write_descriptors(tmp_path / "sub" / "d.npz", arrays)
    got = read_descriptors(path)
    np.testing.assert_array_equal(got["descriptors"], arrays["descriptors"])
    with pytest.raises(ValueError, match=r"must end in \.npz"):
        write_descriptors(tmp_path / "d.txt", arrays)
    (tmp_path / "bad.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="not a descriptor file") as err:
        read_descriptors(tmp_path / "bad.npz")
    assert "allow_pickle" not in str(err.value)
