"""Carving the real INRIA dancer frame (../shared/data/multiview; skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest

from carve.hull import CarvingParams, build_tables, carve, voxel_pixels

pytestmark = pytest.mark.shared


@pytest.fixture(scope="module")
def dancer(shared_data, tmp_path_factory):
    from carve.capture import open_capture
    from carve.convert import convert_inria_dancer

    out = tmp_path_factory.mktemp("inria") / "capture"
    convert_inria_dancer(shared_data / "multiview" / "inria_dancer", out)
    capture = open_capture(out)
    return capture.cameras, capture.read_frame(0)


def _components(occ):
    """Number of 6-connected components (a plain flood fill)."""
    seen = np.zeros_like(occ)
    n = 0
    for start in map(tuple, np.argwhere(occ)):
        if seen[start]:
            continue
        n += 1
        stack = [start]
        seen[start] = True
        while stack:
            i, j, k = stack.pop()
            for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
                a, b, c = i + d[0], j + d[1], k + d[2]
                if (0 <= a < occ.shape[0] and 0 <= b < occ.shape[1] and 0 <= c < occ.shape[2]
                        and occ[a, b, c] and not seen[a, b, c]):
                    seen[a, b, c] = True
                    stack.append((a, b, c))
    return n


def test_dancer_hull(dancer):
    cams, sils = dancer
    # The default box comes from the cameras; at 4 cm to keep the test quick.
    tables = build_tables(cams, voxel=0.04, params=CarvingParams(capacity=(10.0,)))
    x0, y0, z0, x1, y1, z1 = tables.spec.box
    assert (z0, z1) == (0.0, pytest.approx(2.2, abs=0.04))
    # The rig is not centred on the origin: the dancer stands near y = -1.4 m.
    grid = carve(sils, tables)
    pts = grid.points()
    assert x0 < pts[:, 0].min() and pts[:, 0].max() < x1
    assert y0 < pts[:, 1].min() and pts[:, 1].max() < y1
    z_low = pts[:, 2].min() - grid.voxel / 2
    z_high = pts[:, 2].max() + grid.voxel / 2
    assert z_low == pytest.approx(0.0, abs=0.05)  # standing on the floor
    assert z_high == pytest.approx(1.64, abs=0.06)  # about 1.6 m tall
    assert -1.7 < pts[:, 1].mean() < -1.1
    assert _components(grid.occupancy) == 1
    # Re-projection: the hull's voxels cover at least 90 % of every silhouette. Each voxel is
    # splatted as the square of pixels its cube spans in that view.
    for view, cam in enumerate(cams):
        covered = np.zeros((cam.height, cam.width), dtype=bool)
        corners = pts[:, None, :] + 0.5 * grid.voxel * np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        rows, cols, seen = voxel_pixels(cam, corners.reshape(-1, 3))
        assert seen.all()
        rows = rows.reshape(-1, 8)
        cols = cols.reshape(-1, 8)
        for r0, r1, c0, c1 in zip(rows.min(1), rows.max(1), cols.min(1), cols.max(1), strict=False):
            covered[r0:r1 + 1, c0:c1 + 1] = True
        sil = sils[view, :cam.height, :cam.width]
        assert (covered & sil).sum() >= 0.9 * sil.sum(), cam.name
