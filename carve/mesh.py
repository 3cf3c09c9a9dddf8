"""A carved hull as a triangle mesh (trimesh), for viewers and 3D tools.

:func:`hull_mesh` turns a :class:`carve.grid.VoxelGrid` into the exact boundary of its
occupied voxels: every face between an occupied and an empty voxel becomes two triangles,
wound so that the normals point out, and shared corners are merged. The mesh encloses exactly
the carved volume (``n_occupied * voxel**3``), in world metres; it is blocky at the voxel
size, and faithful to what the descriptor sees (no smoothing that marching cubes would add).
:func:`write_mesh` saves it atomically as PLY, GLB, OBJ or STL.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from carve.files import atomic_output
from carve.grid import VoxelGrid

__all__ = ["MESH_FORMATS", "hull_mesh", "write_mesh"]

#: File formats :func:`write_mesh` writes (trimesh's exporters).
MESH_FORMATS = ("ply", "glb", "obj", "stl")

# The unit square's corners in the two axes of a face, counter-clockwise seen from +axis.
_SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])


def hull_mesh(grid: VoxelGrid):
    """The boundary of ``grid``'s occupied voxels as a ``trimesh.Trimesh`` (world metres).

    An empty grid gives an empty mesh.
    """
    import trimesh

    occ = np.pad(np.asarray(grid.occupancy, bool), 1)
    vertices, faces = [], []
    n_vertices = 0
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        here = np.swapaxes(occ, 0, axis)[:-1]
        there = np.swapaxes(occ, 0, axis)[1:]
        for outward, mask in ((+1, here & ~there), (-1, ~here & there)):
            idx = np.argwhere(mask)  # (n, 3) in the swapped axes: plane, then the others
            if not len(idx):
                continue
            # Back to (axis, ...) order: swapaxes(0, axis) exchanged axis 0 and `axis`.
            order = list(range(3))
            order[0], order[axis] = order[axis], order[0]
            cells = idx[:, order]
            # Corner lattice: voxel index i (padded) spans corners i - 1.5 .. i - 0.5 in the
            # unpadded grid's index coordinates; the face lies on the plane between cells
            # `cell[axis]` and `cell[axis] + 1`.
            base = cells.astype(np.float64) - 1.5
            base[:, axis] = cells[:, axis] - 0.5
            square = _SQUARE if outward > 0 else _SQUARE[::-1]
            corners = np.repeat(base[:, None, :], 4, axis=1)
            corners[:, :, u] += square[None, :, 0]
            corners[:, :, v] += square[None, :, 1]
            # (u, v, axis) is a right-handed frame or not: flip the winding to keep it outward.
            if (u, v, axis) not in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
                corners = corners[:, ::-1]
            vertices.append(corners.reshape(-1, 3))
            quads = n_vertices + np.arange(4 * len(cells)).reshape(-1, 4)
            faces.append(np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]))
            n_vertices += 4 * len(cells)
    if not faces:
        return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int64))
    ijk = np.concatenate(vertices)
    world = ijk @ grid.grid_to_world[:3, :3].T + grid.grid_to_world[:3, 3]
    mesh = trimesh.Trimesh(vertices=world, faces=np.concatenate(faces), process=True)
    return mesh


def write_mesh(grid: VoxelGrid, path: str | os.PathLike, *, file_type: str | None = None
               ) -> Path:
    """Write :func:`hull_mesh` of ``grid`` to ``path`` atomically; the format is ``file_type``
    or the path's suffix (one of :data:`MESH_FORMATS`)."""
    path = Path(path)
    kind = (file_type or path.suffix.lstrip(".")).lower()
    if kind not in MESH_FORMATS:
        raise ValueError(f"{path}: mesh format {kind or '(none)'!r} is not one of "
                         f"{', '.join(MESH_FORMATS)}")
    mesh = hull_mesh(grid)
    with atomic_output(path) as tmp:
        mesh.export(tmp, file_type=kind)
    return path
