"""Jitted carving kernels (arrays and static sizes only; :mod:`carve.hull` builds the inputs).

Layout shared with :func:`carve.hull.build_tables`:

- voxels are numbered in *hierarchical* order: ``hid = cell_L * B**L + ... + d_1 * B + d_0``
  where ``B = block**3`` and ``d_l`` is the voxel's child position inside its level-``l + 1``
  cell, so the ``B`` children of a cell are contiguous and a level-``l`` cell is ``hid // B**l``;
- ``pix (n_cells_1, n_views, B) int32``: per level-1 cell, the flat index
  ``view * H * W + row * W + col`` of each of its voxel centres' pixel, or ``n_views * H * W``
  (out of bounds, read as foreground) where the camera does not see the voxel. One cell's
  block is contiguous, so the kernel gathers whole blocks (one index per cell, not per voxel);
- ``valid (n_cells_1, B) bool``: False for the padding voxels beyond the grid and for voxels
  seen by fewer than ``min_views`` cameras;
- ``cell_base (n_cells_1,) int32``: C-order grid index of each level-1 cell's first voxel; a
  voxel's index is ``cell_base + child_offset[d_0]`` (``child_offset``: static, from the grid
  shape), meaningful for valid voxels only;
- ``rects[l]`` for the cells of level ``l + 1``: one flat index per (cell, view) into the
  *window pyramid* (:func:`_window_pyramid`): the entry "is there foreground in the 1 x 1,
  1 x 2, 2 x 1 or 2 x 2 block of foreground-tile-pyramid cells at this corner", whose block
  covers the tiles of every valid voxel centre of the cell. A cell that a camera does not see in
  full has an out-of-bounds index (read as foreground: "cannot rule it out") and a cell without
  valid voxels points at the pyramid's final False slot in every view (always ruled out). The
  top level is ``(n_views, n_top)``; the levels below are ``(n_parents, n_views, B)``, grouped
  by parent cell like ``pix``.

XLA fuses cheap elementwise producers into *each* of their consumers: the pyramid's first
level ends in a reduce so that the silhouettes are read once, not once per pyramid level.

Outputs are compact: the grid indices of the occupied voxels, padded with ``nx * ny * nz``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def _or_all(parts):
    out = parts[0]
    for p in parts[1:]:
        out = out | p
    return out


def _tile_level0(words: jax.Array, tile: int) -> jax.Array:
    """(n_views, ceil(H / tile), ceil(W / tile)) bool: any foreground in each tile.

    words (n_views, H, W // 4) uint32: the silhouettes' bytes, 4 pixels per word (ORing words
    reads a quarter as many elements as pixels); ``tile`` a multiple of 4.
    """
    n, h, w4 = words.shape
    tw = tile // 4
    ht, wt = -(-h // tile), -(-w4 // tw)
    if (ht * tile, wt * tw) != (h, w4):
        words = jnp.pad(words, ((0, 0), (0, ht * tile - h), (0, wt * tw - w4)))
    rows = words.reshape(n, ht, tile, wt * tw)
    acc = _or_all([rows[:, :, r] for r in range(tile)])  # contiguous rows: one vector pass
    # A reduce (not more slices) for the last step: XLA does not fuse a reduce into its
    # consumers, so the level is computed once instead of once per pyramid level using it.
    acc = acc.reshape(n, ht, wt, tw)
    return jax.lax.reduce(acc, jnp.uint32(0), jax.lax.bitwise_or, (3,)) != 0


def _halve(level: jax.Array) -> jax.Array:
    """The next pyramid level: OR of 2 x 2 cells (odd sizes padded with False)."""
    n, lh, lw = level.shape
    level = jnp.pad(level, ((0, 0), (0, lh % 2), (0, lw % 2)))
    q = level.reshape(n, -(-lh // 2), 2, -(-lw // 2), 2)
    return q[:, :, 0, :, 0] | q[:, :, 0, :, 1] | q[:, :, 1, :, 0] | q[:, :, 1, :, 1]


def _windows(level: jax.Array) -> jax.Array:
    """(4, n, h, w) bool: OR over the 1 x 1, 1 x 2, 2 x 1 and 2 x 2 blocks at each cell."""
    right = jnp.pad(level[:, :, 1:], ((0, 0), (0, 0), (0, 1)))
    row2 = level | right
    w1x2 = row2
    w2x1 = level | jnp.pad(level[:, 1:], ((0, 0), (0, 1), (0, 0)))
    w2x2 = row2 | jnp.pad(row2[:, 1:], ((0, 0), (0, 1), (0, 0)))
    return jnp.stack([level, w1x2, w2x1, w2x2])


def _window_pyramid(words: jax.Array, tile: int) -> jax.Array:
    """Window pyramid of each view, flattened, with one False slot appended.

    Level 0 = "any foreground in this ``tile x tile`` block", level p + 1 = OR of 2 x 2 cells
    of level p, down to 1 x 1. Each level is stored as its four windows (:func:`_windows`),
    ``(4, n_views, h_p, w_p)`` in C order; levels concatenated in order. A 2 x 2 block of
    pyramid cells is then one read instead of four.
    """
    level = _tile_level0(words, tile)
    parts = [_windows(level).reshape(-1)]
    while level.shape[1] > 1 or level.shape[2] > 1:
        level = _halve(level)
        parts.append(_windows(level).reshape(-1))
    return jnp.concatenate(parts + [jnp.zeros((1,), dtype=bool)])


def _pixels(words: jax.Array) -> jax.Array:
    """(n_views * H * W,) uint8 pixels of the word array (a free bitcast)."""
    return jax.lax.bitcast_convert_type(words, jnp.uint8).reshape(-1)


def _survives(hit: jax.Array, axis: int, max_missing: jax.Array) -> jax.Array:
    """True where at most ``max_missing`` views (along ``axis``) have no foreground.

    A reduce, not a chain of slices: each slice of a gather would be fused with its own copy
    of the gather.
    """
    seen_fg = jnp.sum(hit, axis=axis, dtype=jnp.int32)
    return hit.shape[axis] - seen_fg <= max_missing


def _cells_pass(pyr, rect, axis, max_missing):
    """bool: a cell survives when at most ``max_missing`` views rule it out."""
    hit = pyr.at[rect].get(mode="fill", fill_value=True)
    return _survives(hit, axis, max_missing)


def _voxels_occupied(sil_flat, pix_blocks, valid_blocks, max_missing):
    """(n_cells, B) bool: foreground in all views that see the voxel but ``max_missing``.

    pix_blocks (n_cells, n_views, B) int32, valid_blocks (n_cells, B) bool.
    """
    fg = sil_flat.at[pix_blocks].get(mode="fill", fill_value=1) != 0
    return valid_blocks & _survives(fg, 1, max_missing)


def _compact(mask: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
    """``jnp.nonzero(mask.ravel(), size=size, fill_value=0)`` and the count, by rows.

    mask (m, b) bool. Prefix sums over the short rows and over the row counts instead of one
    over all ``m * b`` elements (XLA:CPU's long prefix sums are slow).
    """
    m, b = mask.shape
    as_int = mask.astype(jnp.int32)
    within = jax.lax.cumsum(as_int, axis=1)
    per_row = within[:, -1]
    row_start = jax.lax.cumsum(per_row) - per_row
    slot = jnp.where(mask, row_start[:, None] + within - 1, size).reshape(-1)
    pos = jnp.zeros((size,), jnp.int32).at[slot].set(
        jnp.arange(m * b, dtype=jnp.int32), mode="drop")
    return pos, jnp.sum(per_row)


def child_offsets(grid_shape, block: int):
    """(block**3,) int32 C-order grid offset of each child of a level-1 cell (static)."""
    _, ny, nz = grid_shape
    d = jnp.arange(block**3, dtype=jnp.int32)
    dx, dy, dz = d // (block * block), (d // block) % block, d % block
    return (dx * ny + dy) * nz + dz


def _carve_one(words, max_missing, pix, valid, cell_base, rects, *, tile, block, caps,
               grid_shape):
    """Coarse-to-fine carving of one frame (words (n_views, H, W // 4) uint32).

    Returns the occupied grid indices (caps[0] * B,) int32 padded with ``n_grid``, and the
    surviving cells of each level (len(caps),) int32 in the order of ``caps``: more than the
    capacity is an overflow (levels below an overflowing one saw only part of their
    candidates, so their counts are lower bounds).
    """
    n_children = block**3
    n_grid = grid_shape[0] * grid_shape[1] * grid_shape[2]
    pyr = _window_pyramid(words, tile)
    alive = _cells_pass(pyr, rects[-1], 0, max_missing)  # top level: every cell, (n_top,)
    n_top = alive.shape[0]
    row = 32 if n_top >= 1024 else 8
    alive = jnp.pad(alive, (0, -n_top % row)).reshape(-1, row)
    parents_prev = None  # cell ids of the level whose children ``alive`` covers
    counts = [None] * len(caps)
    for level in range(len(rects) - 1, -1, -1):
        cap = caps[level]
        pos, count = _compact(alive, cap)
        counts[level] = count
        keep = jnp.arange(cap, dtype=jnp.int32) < count
        # Ids of the surviving cells of level ``level + 1``.
        if parents_prev is None:
            parents = pos
        else:
            parents = parents_prev[pos // n_children] * n_children + pos % n_children
        if level > 0:
            passed = _cells_pass(pyr, rects[level - 1][parents], 1, max_missing)
            alive = keep[:, None] & passed  # (cap, B)
            parents_prev = parents
    occ = keep[:, None] & _voxels_occupied(_pixels(words), pix[parents], valid[parents],
                                           max_missing)
    gidx = cell_base[parents][:, None] + child_offsets(grid_shape, block)[None, :]
    return jnp.where(occ, gidx, n_grid).reshape(-1), jnp.stack(counts).astype(jnp.int32)


@partial(jax.jit, static_argnames=("tile", "block", "caps", "grid_shape"))
def carve_frames(sils, max_missing, pix, valid, cell_base, rects, *, tile, block, caps,
                 grid_shape):
    """Coarse-to-fine carving of a batch, frame after frame inside one call (``lax.map``).

    sils (n_frames, n_views, H, W // 4) uint32, max_missing () int32 ->
    occupied grid indices (n_frames, caps[0] * block**3) int32, surviving cells
    (n_frames, len(caps)) int32 per level (see :func:`_carve_one`).
    """
    one = partial(_carve_one, max_missing=max_missing, pix=pix, valid=valid,
                  cell_base=cell_base, rects=rects, tile=tile, block=block, caps=caps,
                  grid_shape=grid_shape)
    if sils.shape[0] == 1:  # no loop around a single frame
        idx, over = one(sils[0])
        return idx[None], over[None]
    return jax.lax.map(one, sils)


@partial(jax.jit, static_argnames=("block", "grid_shape"))
def carve_frames_dense(sils, max_missing, pix, valid, cell_base, *, block, grid_shape):
    """Every voxel tested (the exact fallback): (n_frames, n_grid) bool occupancy.

    sils (n_frames, n_views, H, W // 4) uint32 as for :func:`carve_frames`.
    """
    n_grid = grid_shape[0] * grid_shape[1] * grid_shape[2]
    gidx = cell_base[:, None] + child_offsets(grid_shape, block)[None, :]
    gidx = jnp.where(valid, gidx, n_grid).reshape(-1)  # padding voxels: dropped

    def one(sil):
        occ = _voxels_occupied(_pixels(sil), pix, valid, max_missing).reshape(-1)
        return jnp.zeros((n_grid,), dtype=bool).at[gidx].set(occ, mode="drop")

    return jax.lax.map(one, sils)
