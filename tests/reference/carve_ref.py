"""Slow, obvious references for the carving tests and benchmarks (no tables, no coarse pass).

Both follow the rule of :mod:`carve.hull`: voxel ``(i, j, k)`` of a box with lower corner ``o``
and edge ``v`` has its centre at ``o + (index + 0.5) * v``; its pixel in a camera is column
``floor(u + 0.5)``, row ``floor(v + 0.5)`` of :func:`carve.cameras.project`; the camera sees it
when the depth is positive and the pixel is inside that camera's image; the voxel is occupied
when it is seen by at least ``min_views`` cameras and lands on background in at most
``max_missing`` of the cameras that see it.
"""

from __future__ import annotations

import math

import numpy as np

from carve.cameras import project


def _shape(box, voxel):
    lo, hi = np.asarray(box[:3], float), np.asarray(box[3:], float)
    return tuple(int(n) for n in np.ceil((hi - lo) / voxel * (1.0 - 1e-9))), lo


def carve_reference_loops(silhouettes, cameras, box, voxel, *, max_missing=0, min_views=2,
                          indices=None):
    """Triple loop over voxels, inner loop over cameras, one :func:`project` call per pair.

    For tiny grids only. With ``indices (n, 3)`` only those voxels are carved and the result
    is ``(n,) bool``; otherwise the whole ``(nx, ny, nz)`` grid.
    """
    (nx, ny, nz), lo = _shape(box, voxel)
    if indices is not None:
        return np.array([_loop_voxel(silhouettes, cameras, lo, voxel, ijk, max_missing,
                                     min_views) for ijk in np.asarray(indices)], dtype=bool)
    occ = np.zeros((nx, ny, nz), dtype=bool)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                occ[i, j, k] = _loop_voxel(silhouettes, cameras, lo, voxel, (i, j, k),
                                           max_missing, min_views)
    return occ


def _loop_voxel(silhouettes, cameras, lo, voxel, ijk, max_missing, min_views):
    """One voxel through every camera."""
    centre = lo + (np.array([int(v) for v in ijk], dtype=np.float64) + 0.5) * voxel
    n_seen = 0
    n_background = 0
    for view, cam in enumerate(cameras):
        pix, depth = project(cam, centre[None])
        u, v = pix[0]
        if not (depth[0] > 0 and math.isfinite(u) and math.isfinite(v)):
            continue
        col, row = math.floor(u + 0.5), math.floor(v + 0.5)
        if not (0 <= col < cam.width and 0 <= row < cam.height):
            continue
        n_seen += 1
        if not silhouettes[view][row][col]:
            n_background += 1
    return n_seen >= min_views and n_background <= max_missing


def carve_reference(silhouettes, cameras, box, voxel, *, max_missing=0, min_views=2):
    """The same rule in plain numpy, every voxel centre projected through every camera per call.

    This is the baseline of ``benchmarks/carving.py`` (what one writes without tables).
    """
    (nx, ny, nz), lo = _shape(box, voxel)
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    centres = lo + (idx.reshape(-1, 3).astype(np.float64) + 0.5) * voxel
    n_seen = np.zeros(len(centres), dtype=np.int64)
    n_background = np.zeros(len(centres), dtype=np.int64)
    for view, cam in enumerate(cameras):
        pix, depth = project(cam, centres)
        ok = (depth > 0) & np.all(np.isfinite(pix), axis=-1)
        uv = np.floor(np.where(ok[:, None], pix, -1.0) + 0.5)
        col, row = uv[:, 0], uv[:, 1]
        ok &= (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        fg = np.zeros(len(centres), dtype=bool)
        fg[ok] = silhouettes[view][row[ok].astype(np.int64), col[ok].astype(np.int64)]
        n_seen += ok
        n_background += ok & ~fg
    occ = (n_seen >= min_views) & (n_background <= max_missing)
    return occ.reshape(nx, ny, nz)


# --- analytic scenes (silhouettes by ray casting, no carving code involved) ------------------


def camera_ring(n_views=8, *, radius=3.5, heights=(2.4, 1.6), target=(0.0, 0.0, 0.9),
                focal=900.0, width=1024, height=768, centre=(0.0, 0.0)):
    """``n_views`` cameras on a circle around ``centre`` looking at ``target``.

    Mount heights cycle through ``heights``.
    """
    from carve.cameras import look_at

    cams = []
    for view in range(n_views):
        a = 2 * np.pi * view / n_views
        eye = [centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a),
               heights[view % len(heights)]]
        cams.append(look_at(f"cam{view}", eye=eye, target=target, focal=focal, width=width,
                            height=height))
    return tuple(cams)


def _pixel_rays(cam, shape):
    """World ray directions (H, W, 3) through every pixel centre of ``cam``."""
    from carve.cameras import pixel_to_camera

    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    d = pixel_to_camera(cam, np.stack([uu, vv], -1), np.ones((h, w))) @ cam.R
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def ellipsoid_silhouettes(cameras, ellipsoids, *, shape=None, inflate_px=0.0):
    """Silhouettes ``(n_views, H, W) bool`` of a union of ellipsoids, by exact ray casting.

    ``ellipsoids``: iterable of ``(centre (3,), axes (3, 3))`` where the ellipsoid is
    ``{c + axes @ u : |u| <= 1}``. ``inflate_px`` grows each ellipsoid's axes by that many
    pixels at its farthest depth from the camera (``inflate_px=1`` makes every pixel whose
    centre is within a pixel of the true silhouette foreground: a conservative rendering).
    ``shape`` defaults to the largest camera image; smaller images are padded with False.
    """
    if shape is None:
        shape = (max(c.height for c in cameras), max(c.width for c in cameras))
    out = np.zeros((len(cameras), *shape), dtype=bool)
    for view, cam in enumerate(cameras):
        d = _pixel_rays(cam, (cam.height, cam.width))
        o = cam.center
        for centre, axes in ellipsoids:
            centre = np.asarray(centre, float)
            axes = np.asarray(axes, float)
            if inflate_px:
                far = np.linalg.norm(o - centre) + np.linalg.norm(axes, 2)
                grow = inflate_px * far / min(cam.K[0, 0], cam.K[1, 1])
                u, s, vt = np.linalg.svd(axes)
                axes = u @ np.diag(s + grow) @ vt
            inv = np.linalg.inv(axes)
            oc = inv @ (o - centre)
            dl = d @ inv.T
            a = np.sum(dl * dl, axis=-1)
            b = dl @ oc
            c = oc @ oc - 1.0
            disc = b * b - a * c
            hit = (disc >= 0) & ((-b + np.sqrt(np.maximum(disc, 0))) > 0)
            out[view, : cam.height, : cam.width] |= hit
    return out


def sphere(centre, radius):
    return (np.asarray(centre, float), radius * np.eye(3))


def _rot_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def body_blobs(phase=0.0, *, position=(0.0, 0.0), heading=0.0):
    """A body-like union of ellipsoids (torso, head, swinging arms and legs), ~1.75 m tall.

    ``phase`` (radians) swings the limbs; ``position`` and ``heading`` place it on the floor.
    """
    swing = 0.5 * np.sin(phase)
    parts = [
        ((0.0, 0.0, 1.22), np.diag([0.17, 0.11, 0.30])),  # torso
        ((0.0, 0.0, 1.63), np.diag([0.09, 0.10, 0.12])),  # head
        ((0.0, 0.0, 0.92), np.diag([0.16, 0.11, 0.10])),  # hips
    ]
    for side, sign in ((0.1, 1.0), (-0.1, -1.0)):
        leg = _rot_x(sign * swing)
        parts.append((np.array([side, 0.0, 0.92]) + leg @ [0, 0, -0.45],
                      leg @ np.diag([0.07, 0.07, 0.46])))
        arm = _rot_x(-sign * swing)
        parts.append((np.array([2.2 * side, 0.0, 1.48]) + arm @ [0, 0, -0.30],
                      arm @ np.diag([0.045, 0.045, 0.31])))
    rz = _rot_z(heading)
    shift = np.array([position[0], position[1], 0.0])
    return [(rz @ np.asarray(c, float) + shift, rz @ a) for c, a in parts]


def ellipsoid_occupancy(ellipsoids, box, voxel):
    """(nx, ny, nz) bool: voxel centres inside the union of ellipsoids."""
    (nx, ny, nz), lo = _shape(box, voxel)
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    centres = lo + (idx.astype(np.float64) + 0.5) * voxel
    occ = np.zeros((nx, ny, nz), dtype=bool)
    for centre, axes in ellipsoids:
        u = (centres - np.asarray(centre, float)) @ np.linalg.inv(np.asarray(axes, float)).T
        occ |= np.sum(u * u, axis=-1) <= 1.0
    return occ
