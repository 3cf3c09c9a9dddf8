"""The hull of a body rendered by the studio simulator contains the body (noise off)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("studio.render")


def _inside_by(vertices, points, margin):
    """(n,) bool: points at least ``margin`` inside the convex hull of ``vertices``."""
    import trimesh

    hull = trimesh.convex.convex_hull(vertices)
    normals = hull.face_normals
    offsets = np.einsum("fi,fi->f", normals, hull.triangles[:, 0])
    return np.all(points @ normals.T - offsets <= -margin, axis=1)


def test_hull_of_studio_solids_contains_them():
    from carve.hull import CarvingParams, build_tables, carve
    from studio.render import render_silhouettes
    from studio.solids import ellipsoid, frustum, pack, sphere_hull
    from tests.reference.carve_ref import camera_ring

    cams = camera_ring(8, radius=3.0, heights=(2.4, 1.4), target=(0.0, 0.0, 0.9),
                       focal=300.0, width=256, height=192)
    one = lambda a: np.asarray(a, dtype=np.float64)[None]  # noqa: E731 - one frame
    parts = [
        ("chest", ellipsoid(one([0.0, 0.0, 1.25]), one(np.eye(3)), (0.17, 0.11, 0.25))),
        ("head", sphere_hull(one([[0.0, 0.0, 1.65]]), [0.1])),
        ("arm", sphere_hull(one([[0.2, 0.0, 1.45], [0.55, 0.1, 1.2]]), [0.05, 0.04])),
        ("leg", sphere_hull(one([[-0.1, 0.0, 0.9], [-0.12, 0.05, 0.08]]), [0.08, 0.05])),
        ("skirt", frustum(one([0.0, 0.0, 1.0]), one([0, 0, 1.0]), 0.16,
                          one([0.0, 0.0, 0.55]), one([0, 0, 1.0]), 0.32)),
    ]
    solids = pack(parts)
    sils = np.ascontiguousarray(render_silhouettes(cams, solids)[0])
    box = (-0.7, -0.7, 0.0, 0.7, 0.7, 1.8)
    voxel = 0.035
    tables = build_tables(cams, box=box, voxel=voxel, params=CarvingParams(capacity=(10.0,)))
    grid = carve(sils, tables)
    centres = tables.spec.centers().reshape(-1, 3)
    # A voxel centre inside a solid projects inside its silhouette, but the carving reads the
    # pixel nearest to that projection, up to 0.71 px away: count only voxels at least one
    # pixel (at the farthest depth, 4 m) inside a solid as the body's true occupancy.
    margin = 4.0 / 300.0
    truth = np.zeros(len(centres), dtype=bool)
    for _, verts in parts:
        truth |= _inside_by(verts[0], centres, margin)
    truth = truth.reshape(tables.spec.shape)
    assert truth.sum() > 500
    assert np.all(grid.occupancy[truth])
