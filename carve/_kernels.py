"""Jitted carving kernels (arrays and static sizes only; :mod:`carve.hull` builds the inputs).

Layout shared with :func:`carve.hull.build_tables`:

- voxels are numbered in *hierarchical* order: ``hid = cell_L * B**L + ... + d_1 * B + d_0``
  where ``B = block**3`` and ``d_l`` is the voxel's child position inside its level-``l + 1``
  cell, so the ``B`` children of a cell are contiguous and a level-``l`` cell is ``hid // B**l``;
- ``pix (n_views, n_vox) int32``: flat index ``view * H * W + row * W + col`` of each voxel
  centre's pixel, or ``n_views * H * W`` (out of bounds, read as foreground) where the camera
  does not see the voxel;
- ``valid (n_vox,) bool``: False for the padding voxels beyond the grid and for voxels seen by
  fewer than ``min_views`` cameras;
- ``gidx (n_vox,) int32``: C-order index into the ``(nx, ny, nz)`` grid, or ``nx * ny * nz``
  for padding voxels;
- ``rects[l] (n_views, n_cells, 4) int32``: for the cells of level ``l + 1``, flat indices of
  2 x 2 cells of the foreground-tile pyramid (:func:`_tile_pyramid`) that together cover the
  tiles of every valid voxel centre of the cell; a cell that a camera does not see in full has
  an out-of-bounds index (read as foreground: "cannot rule it out") and a cell without valid
  voxels points at the pyramid's final False slot in every view (always ruled out).

Outputs are compact: the grid indices of the occupied voxels, padded with ``nx * ny * nz``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def _tile_pyramid(words: jax.Array, tile: int) -> jax.Array:
    """Foreground-tile pyramid of each view, flattened, with one False slot appended.

    words (n_views, H, W // 4) uint32: the silhouettes' bytes, 4 pixels per word (ORing words
    reads a quarter as many elements as pixels). Level 0 = "any foreground in this
    ``tile x tile`` block" (``tile`` a multiple of 4), level p + 1 = OR of 2 x 2 cells of level
    p, down to 1 x 1; levels concatenated in order, each (n_views, h_p, w_p) in C order.
    """
    n, h, w4 = words.shape
    tw = tile // 4
    ht, wt = -(-h // tile), -(-w4 // tw)
    if (ht * tile, wt * tw) != (h, w4):
        words = jnp.pad(words, ((0, 0), (0, ht * tile - h), (0, wt * tw - w4)))
    blocks = words.reshape(n, ht, tile, wt, tw)
    acc = blocks[:, :, 0]
    for row in range(1, tile):  # an explicit OR chain fuses into one pass (a reduce does not)
        acc = acc | blocks[:, :, row]
    word = acc[..., 0]
    for col in range(1, tw):
        word = word | acc[..., col]
    level = word != 0
    levels = [level]
    while level.shape[1] > 1 or level.shape[2] > 1:
        lh, lw = level.shape[1:]
        level = jnp.pad(level, ((0, 0), (0, lh % 2), (0, lw % 2)))
        level = level.reshape(n, -(-lh // 2), 2, -(-lw // 2), 2).any(axis=(2, 4))
        levels.append(level)
    return jnp.concatenate([lv.reshape(-1) for lv in levels] + [jnp.zeros((1,), dtype=bool)])


def _pixels(words: jax.Array) -> jax.Array:
    """(n_views * H * W,) uint8 pixels of the word array (a free bitcast)."""
    return jax.lax.bitcast_convert_type(words, jnp.uint8).reshape(-1)


def _cells_pass(pyr: jax.Array, rect: jax.Array, max_missing: jax.Array) -> jax.Array:
    """(n_cells,) bool: a cell survives when at most ``max_missing`` views rule it out."""
    hit = pyr.at[rect].get(mode="fill", fill_value=True).any(axis=-1)
    ruled_out = jnp.sum(~hit, axis=0, dtype=jnp.int32)
    return ruled_out <= max_missing


def _voxels_occupied(sil_flat, pix_rows, valid_rows, max_missing):
    """(n,) bool: foreground in all views that see the voxel but ``max_missing``.

    pix_rows (n_views, n) int32, valid_rows (n,) bool.
    """
    fg = sil_flat.at[pix_rows].get(mode="fill", fill_value=1) != 0
    background = pix_rows.shape[0] - jnp.sum(fg, axis=0, dtype=jnp.int32)
    return valid_rows & (background <= max_missing)


def _carve_one(words, max_missing, pix, valid, gidx, rects, *, tile, n_children, caps, n_grid):
    """Coarse-to-fine carving of one frame (words (n_views, H, W // 4) uint32).

    Returns the occupied grid indices (caps[0] * n_children,) int32 padded with ``n_grid``, and
    an overflow flag (some level had more survivors than its capacity).
    """
    pyr = _tile_pyramid(words, tile)
    alive = _cells_pass(pyr, rects[-1], max_missing)  # top level: every cell
    ids = None  # cell ids of the level being expanded (None: all cells, in order)
    overflow = jnp.zeros((), dtype=bool)
    child = jnp.arange(n_children, dtype=jnp.int32)
    for level in range(len(rects) - 1, -1, -1):
        cap = caps[level]
        count = jnp.sum(alive, dtype=jnp.int32)
        overflow = overflow | (count > cap)
        (pos,) = jnp.nonzero(alive, size=cap, fill_value=0)
        keep = jnp.arange(cap, dtype=jnp.int32) < count
        parents = pos.astype(jnp.int32) if ids is None else ids[pos]
        ids = (parents[:, None] * n_children + child[None, :]).reshape(-1)
        keep = jnp.repeat(keep, n_children)
        if level > 0:
            alive = keep & _cells_pass(pyr, rects[level - 1][:, ids], max_missing)
    occ = keep & _voxels_occupied(_pixels(words), pix[:, ids], valid[ids], max_missing)
    return jnp.where(occ, gidx[ids], n_grid), overflow


@partial(jax.jit, static_argnames=("tile", "n_children", "caps", "n_grid"))
def carve_frames(sils, max_missing, pix, valid, gidx, rects, *, tile, n_children, caps, n_grid):
    """Coarse-to-fine carving of a batch, frame after frame inside one call (``lax.map``).

    sils (n_frames, n_views, H, W // 4) uint32, max_missing () int32 ->
    occupied grid indices (n_frames, caps[0] * n_children) int32, overflow (n_frames,) bool.
    """
    one = partial(_carve_one, max_missing=max_missing, pix=pix, valid=valid, gidx=gidx,
                  rects=rects, tile=tile, n_children=n_children, caps=caps, n_grid=n_grid)
    return jax.lax.map(one, sils)


@partial(jax.jit, static_argnames=("n_grid",))
def carve_frames_dense(sils, max_missing, pix, valid, gidx, *, n_grid):
    """Every voxel tested (the exact fallback): (n_frames, n_grid) bool occupancy.

    sils (n_frames, n_views, H, W // 4) uint32 as for :func:`carve_frames`.
    """

    def one(sil):
        occ = _voxels_occupied(_pixels(sil), pix, valid, max_missing)
        return jnp.zeros((n_grid,), dtype=bool).at[gidx].set(occ, mode="drop")

    return jax.lax.map(one, sils)
