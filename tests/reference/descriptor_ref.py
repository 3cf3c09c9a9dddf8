"""Slow, obvious reference of the cylindrical descriptor (a loop over surface voxels).

Follows the definition documented in :mod:`descriptor.cylindrical`, in float64 with
``atan2``: axis through the centroid of the occupied voxels, height relative to the occupied
extent (voxel faces), radius relative to the height, counts per bin.
"""

from __future__ import annotations

import math

import numpy as np


def describe_reference(occupancy, nz=5, na=16, nr=2, r_max=0.5):
    """Return ``(counts (nz, na, nr) int64, ambiguous int)``.

    ``ambiguous`` counts surface voxels whose azimuth lies within 1e-6 rad of a bin edge (a
    float32 kernel and this float64 loop may put those in neighbouring bins).
    """
    occ = np.asarray(occupancy, dtype=bool)
    counts = np.zeros((nz, na, nr), dtype=np.int64)
    idx = np.argwhere(occ)
    if len(idx) == 0:
        return counts, 0
    cx, cy = idx[:, 0].mean(), idx[:, 1].mean()
    k_low, k_high = idx[:, 2].min(), idx[:, 2].max()
    height = k_high - k_low + 1.0
    edges = np.linspace(0.0, r_max, nr + 1)[1:-1]
    nx, ny, nzz = occ.shape
    ambiguous = 0
    width = 2 * math.pi / na
    for i, j, k in idx:
        surface = False
        for di, dj, dk in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            a, b, c = i + di, j + dj, k + dk
            if not (0 <= a < nx and 0 <= b < ny and 0 <= c < nzz) or not occ[a, b, c]:
                surface = True
        if not surface:
            continue
        h = (k - k_low + 0.5) / height
        hb = min(int(h * nz), nz - 1)
        dx, dy = i - cx, j - cy
        az = math.atan2(dy, dx) % (2 * math.pi)
        ab = int(az / width) % na
        edge = min(az % width, width - az % width)
        if edge < 1e-6 or (dx == 0 and dy == 0):
            ambiguous += 1
        r = math.hypot(dx, dy) / height
        rb = int(np.searchsorted(edges, r, side="right"))
        counts[hb, ab, rb] += 1
    return counts, ambiguous
