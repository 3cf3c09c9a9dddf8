"""Voxel grid geometry, surface voxels and volume files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from carve.grid import GridSpec, VoxelGrid, surface_mask, surface_voxels
from carve.volumes import read_volume, volume_path, write_volume


def test_from_box_counts_and_centres():
    spec = GridSpec.from_box((-1.0, 2.0, 0.0, 1.0, 3.0, 2.2), voxel=0.02)
    assert spec.shape == (100, 50, 110)
    np.testing.assert_allclose(spec.indices_to_points(np.array([0, 0, 0])), [-0.99, 2.01, 0.01])
    m = spec.grid_to_world
    np.testing.assert_allclose(m @ [99, 49, 109, 1], [0.99, 2.99, 2.19, 1.0])
    assert spec.box == pytest.approx((-1.0, 2.0, 0.0, 1.0, 3.0, 2.2))
    with pytest.raises(ValueError, match="upper corner"):
        GridSpec.from_box((0, 0, 0, -1, 1, 1), voxel=0.1)
    with pytest.raises(ValueError, match="voxel"):
        GridSpec.from_box((0, 0, 0, 1, 1, 1), voxel=0.0)


def test_voxel_grid_validates():
    spec = GridSpec((2, 3, 4), origin=(0, 0, 0), voxel=0.1)
    with pytest.raises(ValueError, match="bool"):
        VoxelGrid(np.zeros((2, 3, 4), np.uint8), spec.grid_to_world, 0.1)
    with pytest.raises(ValueError, match="nx, ny, nz"):
        VoxelGrid(np.zeros((2, 3), bool), spec.grid_to_world, 0.1)
    with pytest.raises(ValueError, match="axis-aligned"):
        VoxelGrid(np.zeros((2, 3, 4), bool), spec.grid_to_world, 0.2)
    occ = np.zeros((2, 3, 4), bool)
    grid = VoxelGrid(occ, spec.grid_to_world, 0.1)
    occ[0, 0, 0] = True  # the grid keeps its own copy
    assert grid.is_empty and grid.spec == spec


@settings(max_examples=40, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 6))))
def test_surface_is_occupied_with_an_empty_neighbour(occ):
    padded = np.pad(occ, 1)
    expected = np.zeros_like(occ)
    for i, j, k in np.argwhere(occ):
        a, b, c = i + 1, j + 1, k + 1
        neighbours = [padded[a - 1, b, c], padded[a + 1, b, c], padded[a, b - 1, c],
                      padded[a, b + 1, c], padded[a, b, c - 1], padded[a, b, c + 1]]
        expected[i, j, k] = not all(neighbours)
    np.testing.assert_array_equal(surface_mask(occ), expected)
    grid = VoxelGrid(occ, GridSpec(occ.shape, (0, 0, 0), 0.1).grid_to_world, 0.1)
    np.testing.assert_array_equal(surface_voxels(grid), np.argwhere(expected))


def test_volume_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    spec = GridSpec((5, 6, 7), origin=(1.0, -2.0, 0.0), voxel=0.05)
    grid = VoxelGrid(rng.random(spec.shape) < 0.3, spec.grid_to_world, spec.voxel)
    path = write_volume(volume_path(tmp_path / "volumes", 12), grid)
    assert path.name == "000012.npz" and not list(path.parent.glob("*.tmp"))
    back = read_volume(path)
    np.testing.assert_array_equal(back.occupancy, grid.occupancy)
    np.testing.assert_array_equal(back.grid_to_world, grid.grid_to_world)
    assert back.voxel == grid.voxel
    with pytest.raises(FileNotFoundError, match="carve"):
        read_volume(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        read_volume(tmp_path / "bad.npz")
