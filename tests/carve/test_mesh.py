"""carve/mesh.py: a hull's mesh is the exact boundary of its voxels."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from carve.grid import VoxelGrid
from carve.mesh import hull_mesh, write_mesh

VOXEL = 0.02


def _grid(occ: np.ndarray, origin=(1.0, 2.0, 0.0)) -> VoxelGrid:
    g2w = np.eye(4)
    g2w[:3, :3] *= VOXEL
    g2w[:3, 3] = origin
    return VoxelGrid(np.asarray(occ, bool), g2w, VOXEL)


def _exposed_faces(occ: np.ndarray) -> int:
    """Faces between an occupied voxel and an empty one (or the outside), counted by hand."""
    p = np.pad(occ, 1)
    return int(sum(np.sum(np.diff(p.astype(np.int8), axis=a) != 0) for a in range(3)))


def test_ellipsoid_is_closed_and_encloses_its_voxels():
    i, j, k = np.mgrid[:20, :20, :30]
    occ = (i - 10) ** 2 + (j - 9) ** 2 + ((k - 15) / 1.5) ** 2 < 40
    mesh = hull_mesh(_grid(occ))
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(occ.sum() * VOXEL**3, rel=1e-9)  # normals point out
    # The box of the occupied voxels' outer corners, in world metres.
    idx = np.argwhere(occ)
    lo = np.array([1.0, 2.0, 0.0]) + (idx.min(axis=0) - 0.5) * VOXEL
    hi = np.array([1.0, 2.0, 0.0]) + (idx.max(axis=0) + 0.5) * VOXEL
    np.testing.assert_allclose(mesh.bounds, [lo, hi], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 6))))
def test_any_voxels_give_their_volume_and_faces(occ):
    mesh = hull_mesh(_grid(occ))
    assert len(mesh.faces) == 2 * _exposed_faces(occ)
    assert mesh.area == pytest.approx(_exposed_faces(occ) * VOXEL**2, rel=1e-9, abs=1e-15)
    assert mesh.volume == pytest.approx(occ.sum() * VOXEL**3, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("kind", ["ply", "glb", "obj", "stl"])
def test_written_meshes_load_back(tmp_path, kind):
    import trimesh

    i, j, k = np.mgrid[:8, :8, :8]
    occ = (i - 4) ** 2 + (j - 4) ** 2 + (k - 4) ** 2 < 9
    path = write_mesh(_grid(occ), tmp_path / f"h.{kind}")
    loaded = trimesh.load(path, force="mesh")
    # PLY, GLB and STL store float32 vertices: 2**-24 of 2 m coordinates moves each face of a
    # 2 cm voxel by a relative 1e-5 at most, so the volume is good to 1e-4.
    assert loaded.volume == pytest.approx(occ.sum() * VOXEL**3, rel=1e-4)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"h.{kind}"]


def test_empty_grid_and_bad_format(tmp_path):
    assert len(hull_mesh(_grid(np.zeros((3, 3, 3)))).faces) == 0
    with pytest.raises(ValueError, match="not one of ply"):
        write_mesh(_grid(np.ones((2, 2, 2))), tmp_path / "h.fbx")
