"""Silhouette rendering: convex solids -> binary masks, one per camera.

Each solid is convex, so its silhouette in a view is the convex hull of its projected vertices:
one ``cv2.convexHull`` per solid per view, after projecting all vertices of all solids of a batch
of frames through each camera in one vectorised call of :func:`carve.cameras.project` (the only
place projection math lives); then all hulls of a view are scan-converted at once.

Pixel convention: a pixel is foreground when its centre (integer coordinates) lies inside the
projected solid. ``cv2.fillConvexPoly`` on the hull itself does not keep to it: it rounds
vertices to rows and adds its outline's pixels, up to a pixel too much around every solid (not
a constant that could be subtracted). So the exact runs of
pixel centres are computed here in one vectorised numpy pass over every edge of every hull, and
then painted by ``cv2.fillConvexPoly`` as staircase polygons whose integer vertices it fills
exactly (:func:`_fill_convex`).

Vertices at or behind a camera's near plane (depth < ``NEAR`` metres) are dropped from that
view's hull. The camera ring keeps every camera outside the capture volume, so this never happens
in a synthesised capture; it only makes a solid that straddles a camera render as the part in
front of it instead of garbage.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from carve.cameras import Camera, project
from studio.solids import Solids

__all__ = ["NEAR", "project_solids", "rasterize", "render_silhouettes"]

#: Near plane (metres): vertices closer to a camera than this are not drawn in it.
NEAR = 0.05
_LIMIT = 1.0e5  # clamp far-off pixels (a vertex just in front of the near plane)


def project_solids(
    cameras: Sequence[Camera], vertices: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project every vertex into every camera.

    Parameters
    ----------
    cameras : sequence of Camera, length n_views
    vertices : (n_frames, n_vertices, 3) float
        World coordinates (metres).

    Returns
    -------
    pixels : (n_views, n_frames, n_vertices, 2) float32
        Pixel coordinates, clamped to +-1e5; meaningless where ``valid`` is False.
    valid : (n_views, n_frames, n_vertices) bool
        Whether the vertex is in front of the camera's near plane.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    pixels = np.empty((len(cameras), *vertices.shape[:-1], 2), dtype=np.float32)
    valid = np.empty((len(cameras), *vertices.shape[:-1]), dtype=bool)
    for v, camera in enumerate(cameras):
        px, depth = project(camera, vertices)
        valid[v] = depth > NEAR
        np.clip(np.nan_to_num(px, nan=0.0), -_LIMIT, _LIMIT, out=px)
        pixels[v] = px
    return pixels, valid


def _fill_convex(hulls: Sequence[np.ndarray], bands: np.ndarray, height: int,
                 out: np.ndarray) -> None:
    """Set the pixels whose centres lie inside any of the convex polygons (exact scanlines).

    Row ``r`` of a polygon spanning ``ymin <= r < ymax`` is crossed by exactly one edge of its
    left chain and one of its right chain (edges cover the half-open rows
    ``ceil(y_top) .. ceil(y_bottom) - 1``), which give the run ``ceil(x_left) .. floor(x_right)``.
    All runs of all polygons are then painted in one scatter.

    Parameters
    ----------
    hulls : sequence of (m_k, 2) float64
        Convex polygons in pixels (either orientation), pixel centres at integer coordinates.
    bands : (n_polygons,) int64
        Polygon ``k`` is drawn into rows ``bands[k] * height ...`` of ``out`` (several images
        stacked vertically are filled in one pass); each is clipped to its own band.
    height : int
        Rows per band.
    out : (n_bands * height, width) bool or uint8, C-contiguous
        Painted True (1) inside; other pixels are left alone.
    """
    width = out.shape[1]
    sizes = np.array([len(h) for h in hulls])
    p0 = np.concatenate(hulls)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    nxt = np.arange(1, len(p0) + 1)
    nxt[starts + sizes - 1] = starts
    p1 = p0[nxt]
    poly = np.repeat(np.arange(len(hulls)), sizes)
    cross = p0[:, 0] * p1[:, 1] - p1[:, 0] * p0[:, 1]
    sign = np.sign(np.add.reduceat(cross, starts))  # orientation of each polygon (0: flat)
    dy = p1[:, 1] - p0[:, 1]
    inward_x = -sign[poly] * dy  # x component of the inward normal sign * (-dy, dx)
    # Rows each edge crosses (half-open), clipped to its band.
    r_a = np.clip(np.ceil(np.minimum(p0[:, 1], p1[:, 1])), 0, height).astype(np.int64)
    r_b = np.clip(np.ceil(np.maximum(p0[:, 1], p1[:, 1])), 0, height).astype(np.int64)
    count = np.where(inward_x != 0.0, np.maximum(r_b - r_a, 0), 0)
    total = int(count.sum())
    if total == 0:
        return
    edge = np.repeat(np.arange(len(p0)), count)
    rows = r_a[edge] + np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    slope = np.divide(p1[:, 0] - p0[:, 0], dy, out=np.zeros_like(dy), where=dy != 0.0)
    x = p0[edge, 0] + (rows - p0[edge, 1]) * slope[edge]
    # One slot per (polygon, row): its left edge writes x_left, its right edge x_right.
    row0 = np.clip(np.ceil(np.minimum.reduceat(p0[:, 1], starts)), 0, height).astype(np.int64)
    row1 = np.clip(np.ceil(np.maximum.reduceat(p0[:, 1], starts)), 0, height).astype(np.int64)
    n_rows = np.where(sign != 0, np.maximum(row1 - row0, 0), 0)
    first_slot = np.cumsum(n_rows) - n_rows
    owner = poly[edge]
    slot = first_slot[owner] + rows - row0[owner]
    n_slots = int(n_rows.sum())
    x_left = np.full(n_slots, np.inf)
    x_right = np.full(n_slots, -np.inf)
    is_left = inward_x[edge] > 0.0
    x_left[slot[is_left]] = x[is_left]
    x_right[slot[~is_left]] = x[~is_left]
    slot_rows = (np.repeat(row0 + np.asarray(bands) * height, n_rows) + np.arange(n_slots)
                 - np.repeat(first_slot, n_rows))
    c_left = np.ceil(np.maximum(x_left, 0.0))
    c_right = np.floor(np.minimum(x_right, width - 1.0))
    run = c_left <= c_right
    if not run.any():
        return
    # A polygon whose runs overlap from row to row is painted exactly by cv2.fillConvexPoly as
    # a staircase with integer vertices at pixel centres (right side down, left side up, one
    # vertical step per row inside both rows' runs): cv2 then paints its outline and the rows
    # between, all inside the runs. Thinner slanted polygons get their runs painted directly.
    c_left = np.where(run, c_left, 0.0).astype(np.int64)
    c_right = np.where(run, c_right, -1.0).astype(np.int64)
    has_rows = n_rows > 0
    last = np.zeros(n_slots, dtype=bool)
    last[(first_slot + n_rows - 1)[has_rows]] = True
    nxt_left = np.append(c_left[1:], 0)
    nxt_right = np.append(c_right[1:], -1)
    step_in = np.maximum(c_left, nxt_left)  # the vertical step's column on each side
    step_out = np.minimum(c_right, nxt_right)
    ok = run & (last | (step_in <= step_out))
    good = np.zeros(len(hulls), dtype=bool)
    good[has_rows] = np.logical_and.reduceat(ok, first_slot[has_rows])
    # Three vertices per row and side; the last row's extra two repeat its end.
    step_in = np.where(last, c_left, step_in)
    step_out = np.where(last, c_right, step_out)
    next_row = np.where(last, slot_rows, slot_rows + 1)
    right = np.stack([c_right, slot_rows, step_out, slot_rows, step_out, next_row], axis=-1)
    left = np.stack([c_left, slot_rows, step_in, slot_rows, step_in, next_row], axis=-1)
    right = right.astype(np.int32).reshape(-1, 2)
    left = left.astype(np.int32).reshape(-1, 2)
    target = out.view(np.uint8)
    for k in np.flatnonzero(good).tolist():
        a, b = 3 * int(first_slot[k]), 3 * int(first_slot[k] + n_rows[k])
        cv2.fillConvexPoly(target, np.concatenate([right[a:b], left[a:b][::-1]]), 1,
                           cv2.LINE_8, 0)
    direct = run & ~np.repeat(good, n_rows)
    if direct.any():
        r, c0, c1 = slot_rows[direct], c_left[direct], c_right[direct]
        lengths = c1 - c0 + 1
        first = np.cumsum(lengths) - lengths  # where each run starts in the list of pixels
        flat = np.arange(int(lengths.sum())) + np.repeat(r * width + c0 - first, lengths)
        target.reshape(-1)[flat] = 1


def _hulls(pixels: np.ndarray, valid: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """Convex hull ``(m_k, 2)`` of each solid's valid pixels (solids with < 3 are skipped)."""
    all_valid = bool(valid.all())
    hulls = []
    for k in range(len(offsets) - 1):
        pts = pixels[offsets[k]:offsets[k + 1]]
        if not all_valid:
            pts = pts[valid[offsets[k]:offsets[k + 1]]]
        if len(pts) >= 3:
            hulls.append(cv2.convexHull(pts).reshape(-1, 2).astype(np.float64))
    return hulls


def rasterize(
    pixels: np.ndarray,
    valid: np.ndarray,
    offsets: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """Fill the convex hull of each solid's pixels into one mask.

    Parameters
    ----------
    pixels : (n_vertices, 2) float32
    valid : (n_vertices,) bool
    offsets : (n_solids + 1,) int
        Solid ``k`` owns vertices ``offsets[k]:offsets[k + 1]``.
    out : (height, width) bool
        Set True where a solid covers a pixel centre (other pixels are left alone).

    Returns
    -------
    out
    """
    hulls = _hulls(pixels, valid, offsets)
    if hulls:
        target = out if out.flags.c_contiguous else np.ascontiguousarray(out)
        _fill_convex(hulls, np.zeros(len(hulls), np.int64), out.shape[0], target)
        if target is not out:
            out[...] = target
    return out


def render_silhouettes(
    cameras: Sequence[Camera],
    solids: Solids,
    *,
    threads: int = 1,
) -> np.ndarray:
    """Render the silhouettes of a batch of frames in every camera.

    Parameters
    ----------
    cameras : sequence of Camera, length n_views
    solids : Solids
        ``n_frames`` frames of convex solids.
    threads : int
        Worker threads over views (cv2 and large numpy operations release the GIL); 1 = none.

    Returns
    -------
    (n_frames, n_views, height, width) bool
        ``height, width`` = the largest camera image; smaller images are padded with False.
        (A view of a view-major array: index it by frame, or copy it for a contiguous one.)
    """
    if not cameras:
        raise ValueError("render_silhouettes needs at least one camera")
    height = max(c.height for c in cameras)
    width = max(c.width for c in cameras)
    pixels, valid = project_solids(cameras, solids.vertices)
    n_frames = solids.n_frames
    # (view, frame, row, col): each view's frames stack into one tall image filled in one pass.
    masks = np.zeros((len(cameras), n_frames, height, width), dtype=bool)

    def view(v: int) -> None:
        camera = cameras[v]
        hulls, bands = [], []
        for f in range(n_frames):
            h = _hulls(pixels[v, f], valid[v, f], solids.offsets)
            hulls += h
            bands += [f] * len(h)
        if not hulls:
            return
        if (camera.height, camera.width) == (height, width):
            _fill_convex(hulls, np.array(bands), height, masks[v].reshape(-1, width))
        else:  # a smaller camera: fill its own image size, then pad
            own = np.zeros((n_frames * camera.height, camera.width), dtype=bool)
            _fill_convex(hulls, np.array(bands), camera.height, own)
            masks[v, :, :camera.height, :camera.width] = own.reshape(
                n_frames, camera.height, camera.width)

    if threads > 1:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(view, range(len(cameras))))
    else:
        for v in range(len(cameras)):
            view(v)
    return np.moveaxis(masks, 0, 1)
