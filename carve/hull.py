"""The voxel visual hull (shape from silhouette), carved on XLA through per-rig tables.

The cameras of a studio are fixed, so everything geometric is computed once per rig by
:func:`build_tables` (plain numpy, float64, through :func:`carve.cameras.project`, distortion
included) and every frame is then pure table look-ups in one jitted call:

1. **Pixel tables.** Each voxel centre's pixel in each camera, as a flat index into the stacked
   silhouettes. Pixel ``(u, v)`` belongs to column ``floor(u + 0.5)`` and row ``floor(v + 0.5)``
   (integer coordinates are pixel centres).
2. **Coarse-to-fine.** Voxels are grouped into cubic cells of ``block**3`` voxels, cells into
   cells of cells, up to a top level of a few thousand cells. For every cell and camera the
   tables hold the 2 x 2 cells of a *foreground-tile pyramid* that cover the pixels of all the
   cell's voxel centres (level 0: ``tile x tile``-pixel tiles, "any foreground here"; each level
   above ORs 2 x 2 cells of the one below; the level is the first where the cell's rectangle of
   tiles spans at most 2 x 2). Per frame the pyramid costs one pass over the silhouettes (ORing
   32-bit words, 4 pixels each) and answers "may this cell touch the foreground?" in one read
   of a level's precomputed 1 x 1, 1 x 2, 2 x 1 or 2 x 2 windows (an integral image would
   answer for the exact rectangle, but its cumulative sums cost more on XLA:CPU than they
   save). A camera *rules out* a cell that it sees entirely and whose
   covering pyramid cells are all background; a cell survives when at most ``max_missing``
   cameras rule it out. This test is conservative (a surviving cell may be empty; a ruled-out
   cell contains no occupied voxel), so only the fine voxels of surviving cells need testing,
   and the result equals testing every voxel. Survivors are kept up to a fixed capacity per
   level (padded with masks), so the shapes never change and nothing recompiles per frame.
   When a frame has more survivors than the capacity it is carved again by testing every voxel
   and a :class:`CapacityWarning` is issued: voxels are never dropped.

Table memory: ``33 bytes x voxels of the padded grid`` for 8 views (a pixel index per view and
a valid flag per voxel) plus the small per-cell tables (one pyramid index per cell and view, a
grid index per level-1 cell); about 132 MiB for the default 3.6 x 3.6 x 2.2 m box of an
8-camera ring at 2 cm (:meth:`CarvingTables.nbytes`).

Speed notes (XLA:CPU): the kernel gathers per *cell*, not per voxel (a level-1
cell's 64 pixel indices per view are one contiguous block, its grid indices are a base plus a
static offset); a 2 x 2 block of pyramid cells is one read of a precomputed "window" level; the
pyramid reads the silhouettes once (see :mod:`carve._kernels` for what XLA would otherwise
fuse several times); compaction of the surviving cells uses short prefix sums.

The occupancy rule: a voxel is occupied when it projects onto foreground in every camera that
sees it, or in all but ``max_missing`` of them (for noisy masks). A camera *sees* a voxel when
the voxel centre is in front of it and its pixel lies inside that camera's image; a voxel seen
by fewer than ``min_views`` cameras is never occupied (outside the common field of view a voxel
would otherwise be carved by too few cameras to mean anything).

Examples
--------
>>> import numpy as np
>>> from carve.cameras import look_at
>>> cams = [look_at(f"c{i}", eye=[2 * np.cos(a), 2 * np.sin(a), 1.0], target=[0, 0, 0.5],
...                 focal=300.0, width=160, height=120)
...         for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False))]
>>> tables = build_tables(cams, box=(-0.4, -0.4, 0.0, 0.4, 0.4, 1.0), voxel=0.05,
...                       params=CarvingParams(capacity=(10.0,)))  # room for a full box
>>> grid = carve(np.ones((4, 120, 160), dtype=bool), tables)
>>> grid.occupancy.shape, grid.n_occupied == int(tables.valid.sum())  # all seen by 2+ views
((16, 16, 20), True)
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from carve._memory import ALIGNMENT, aligned_empty
from carve.cameras import Camera, project
from carve.grid import GridSpec, VoxelGrid, box_from_cameras, surface_voxels

__all__ = [
    "CapacityWarning",
    "CarvingParams",
    "CarvingTables",
    "build_tables",
    "carve",
    "carve_batch",
    "carve_dense",
    "carve_indices",
    "device_silhouettes",
    "surface_voxels",
    "voxel_pixels",
]


# Fewest surviving cells a level holds, whatever the capacity volume (coarse voxels).
_MIN_CAP = 32


class CapacityWarning(RuntimeWarning):
    """A frame had more surviving cells than the fixed capacity and was carved densely."""


@dataclass(frozen=True, slots=True)
class CarvingParams:
    """How the per-rig tables are built.

    Parameters
    ----------
    min_views : int
        A voxel seen by fewer cameras is never occupied (default 2).
    block : int
        Cells are ``block**3`` cells (or voxels) of the level below (default 4: 8 cm cells of
        2 cm voxels, 32 cm cells of those).
    tile : int
        Tile edge in pixels for the coarse test, a multiple of 4 (default 8).
    top_cells : int
        Levels are added until the top level has at most this many cells (default 4096).
    capacity : tuple of float
        Volume (m^3) of the surviving cells the kernel holds at levels 1, 2, 3, ... (the last
        value repeats). The kernel always processes the full capacity, so this trades speed for
        the hull size a frame may have before growing (``max_growth``). The default
        ``(0.32, 6.0, 16.0)`` holds a person in tight clothing in an 8-camera ring at 2 cm
        voxels; a bigger hull grows the overflowing level once (one recompilation). The
        level-1 capacity is most of the kernel's cost, so it is kept just above what a person
        needs (docs/results.md, "Measurements behind the design choices").
    z_range : (float, float)
        Heights (m) of the default box (:func:`carve.grid.box_from_cameras`).
    max_growth : int
        When a frame overflows the capacities, grow those of the levels that overflowed to a
        quarter more than the frame needed, at least doubling them (one recompilation, then
        the fast path again), up to this many times in all before falling back to dense
        carving with a :class:`CapacityWarning` (default 3).
    voxel : float
        Voxel edge in metres (default 0.02).
    max_missing : int
        A voxel survives when at most this many of the cameras that see it show background
        there (default 0: the strict visual hull; more tolerates noisy masks). Checked against
        the rig's camera count when the tables are built.
    """

    min_views: int = 2
    block: int = 4
    tile: int = 8
    top_cells: int = 4096
    capacity: tuple[float, ...] = (0.32, 6.0, 16.0)
    z_range: tuple[float, float] = (0.0, 2.2)
    max_growth: int = 3
    voxel: float = 0.02
    max_missing: int = 0

    def __post_init__(self) -> None:
        checks = [
            (isinstance(self.voxel, numbers.Real) and 0.001 <= self.voxel <= 1.0,
             f"voxel must be an edge in metres in [0.001, 1], got {self.voxel!r}"),
            (isinstance(self.max_missing, numbers.Integral) and self.max_missing >= 0,
             f"max_missing must be a whole number >= 0, got {self.max_missing!r}"),
            (int(self.max_growth) >= 0, "max_growth must be >= 0"),
            (int(self.min_views) >= 1, "min_views must be >= 1"),
            (int(self.block) >= 2, "block must be >= 2"),
            (int(self.tile) >= 4 and int(self.tile) % 4 == 0,
             "tile must be a positive multiple of 4 pixels"),
            (int(self.top_cells) >= 1, "top_cells must be >= 1"),
            (len(self.capacity) >= 1 and all(c > 0 for c in self.capacity),
             "capacity must be positive volumes (m^3)"),
            (len(self.z_range) == 2 and self.z_range[1] > self.z_range[0],
             "z_range must be (low, high) with high > low"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"CarvingParams: {message}")
        object.__setattr__(self, "capacity", tuple(float(c) for c in self.capacity))
        object.__setattr__(self, "voxel", float(self.voxel))
        object.__setattr__(self, "max_missing", int(self.max_missing))


@dataclass(frozen=True, slots=True)
class CarvingTables:
    """Per-rig look-up tables for :func:`carve` (built once by :func:`build_tables`).

    Attributes
    ----------
    cameras : tuple of Camera
    spec : GridSpec
        The grid the tables carve.
    image_shape : (int, int)
        ``(H, W)`` the silhouettes must have: the largest height and width of the cameras.
    params : CarvingParams
    caps : tuple of int
        Surviving-cell capacity at levels 1, 2, ...
    pix, valid, cell_base, rects :
        Device arrays, see :mod:`carve._kernels`.
    """

    cameras: tuple[Camera, ...]
    spec: GridSpec
    image_shape: tuple[int, int]
    params: CarvingParams
    caps: tuple[int, ...]  # grown in place (at most params.max_growth doublings) on overflow
    pix: object
    valid: object
    cell_base: object
    rects: tuple
    max_caps: tuple[int, ...] = ()
    growth: int = 0

    @property
    def n_views(self) -> int:
        return len(self.cameras)

    @property
    def n_levels(self) -> int:
        """Coarse levels above the voxels."""
        return len(self.rects)

    @property
    def nbytes(self) -> int:
        """Device memory of the tables (bytes)."""
        arrays = [self.pix, self.valid, self.cell_base, *self.rects]
        return int(sum(a.size * a.dtype.itemsize for a in arrays))

    def describe_memory(self) -> str:
        """One line: grid, levels and table memory."""
        nx, ny, nz = self.spec.shape
        return (
            f"{nx}x{ny}x{nz} voxels of {self.spec.voxel * 100:g} cm, {self.n_views} views, "
            f"{self.n_levels} coarse levels, capacities {self.caps}: tables "
            f"{self.nbytes / 2**20:.1f} MiB"
        )


def voxel_pixels(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixel each point falls in, by the carving rule.

    Parameters
    ----------
    camera : Camera
    points : (n, 3) float
        World points (m).

    Returns
    -------
    rows, cols : (n,) int64
        Pixel row ``floor(v + 0.5)`` and column ``floor(u + 0.5)`` (0 where not seen).
    seen : (n,) bool
        In front of the camera and inside its image.
    """
    pix, depth = project(camera, np.asarray(points, dtype=np.float64))
    finite = np.all(np.isfinite(pix), axis=-1) & (depth > 0)
    safe = np.where(finite[:, None], pix, 0.0)
    cols = np.floor(safe[:, 0] + 0.5)
    rows = np.floor(safe[:, 1] + 0.5)
    seen = finite & (cols >= 0) & (cols < camera.width) & (rows >= 0) & (rows < camera.height)
    cols = np.where(seen, cols, 0).astype(np.int64)
    rows = np.where(seen, rows, 0).astype(np.int64)
    return rows, cols, seen


def build_tables(
    cameras: Sequence[Camera],
    box: Sequence[float] | None = None,
    voxel: float | None = None,
    params: CarvingParams | None = None,
) -> CarvingTables:
    """Build the per-rig carving tables.

    Parameters
    ----------
    cameras : sequence of Camera
        The rig, in the order of the silhouettes' first axis.
    box : (6,) float, optional
        ``(x0, y0, z0, x1, y1, z1)`` in metres; default :func:`carve.grid.box_from_cameras`.
    voxel : float, optional
        Voxel edge (m); overrides ``params.voxel``.
    params : CarvingParams, optional
        Default ``CarvingParams()``; stored in the tables (its ``max_missing`` is the carving
        default).

    Returns
    -------
    CarvingTables
    """
    import jax.numpy as jnp

    params = CarvingParams() if params is None else params
    if voxel is not None:
        params = replace(params, voxel=voxel)
    voxel = params.voxel
    cams = tuple(cameras)
    if len(cams) == 0:
        raise ValueError("build_tables: no cameras; check calibration.json")
    if params.max_missing >= len(cams):
        raise ValueError(f"max_missing must be in [0, {len(cams) - 1}] for {len(cams)} views, "
                         f"got {params.max_missing}")
    if params.min_views > len(cams):
        raise ValueError(f"min_views must be in [1, {len(cams)}] for {len(cams)} views, got "
                         f"{params.min_views}")
    if box is None:
        box = box_from_cameras(cams, z_range=params.z_range, spacing=min(voxel, 0.05))
    spec = GridSpec.from_box(box, voxel=voxel)
    n_views = len(cams)
    height = max(c.height for c in cams)
    width = max(c.width for c in cams)
    stride = -(-width // 4) * 4  # row length of the word-packed silhouettes (kernels)
    if n_views * height * (width + 3) + 1 >= 2**31:
        raise ValueError("build_tables: too many pixels for int32 tables; use fewer views")
    b = int(params.block)
    n_children = b**3

    # Levels: add coarse levels until the top has at most top_cells cells.
    shape = np.asarray(spec.shape)
    n_levels = 1
    while np.prod(-(-shape // b**n_levels)) > params.top_cells:
        n_levels += 1
    top = -(-shape // b**n_levels)
    padded = top * b**n_levels
    n_vox = int(np.prod(padded))
    if n_vox >= 2**31:
        raise ValueError(f"build_tables: grid of {n_vox} voxels is too large; use a bigger voxel")

    # Hierarchical order: the padded grid's index array, axes regrouped as
    # (top x, top y, top z, digit x/y/z of level L-1, ..., digit x/y/z of level 0).
    grid_flat = np.arange(n_vox, dtype=np.int64).reshape(tuple(padded))
    split = []
    for n in top:
        split += [int(n)] + [b] * n_levels
    grid_flat = grid_flat.reshape(split)
    per_axis = n_levels + 1
    order = [0, per_axis, 2 * per_axis]
    for level in range(n_levels):
        order += [1 + level, per_axis + 1 + level, 2 * per_axis + 1 + level]
    hier_to_padded = grid_flat.transpose(order).reshape(-1)
    del grid_flat
    i, j, k = np.unravel_index(hier_to_padded, tuple(padded))
    del hier_to_padded
    inside = (i < spec.shape[0]) & (j < spec.shape[1]) & (k < spec.shape[2])
    # C-order grid index of each level-1 cell's first voxel (child 0): a voxel's index is this
    # plus a static offset of its child position (only valid voxels are ever read back).
    ny, nz = spec.shape[1], spec.shape[2]
    first = slice(None, None, n_children)
    cell_base = ((i[first] * ny + j[first]) * nz + k[first]).astype(np.int32)
    centres = spec.indices_to_points(np.stack([i, j, k], axis=-1))
    del i, j, k

    oob = n_views * height * stride
    n_cells1 = n_vox // n_children
    # (n_cells_1, n_views, B): one level-1 cell's pixels are one contiguous block, so the
    # kernel gathers one index per cell instead of one per voxel.
    pix = np.empty((n_cells1, n_views, n_children), dtype=np.int32)
    # Pixel rows and columns only feed the per-cell rectangles: int16 halves the peak memory.
    small = np.int16 if max(height, width) < np.iinfo(np.int16).max else np.int32
    rows = np.zeros((n_vox, n_views), dtype=small)
    cols = np.zeros((n_vox, n_views), dtype=small)
    seen = np.zeros((n_vox, n_views), dtype=bool)
    for view, cam in enumerate(cams):
        r, c, s = voxel_pixels(cam, centres)
        s &= inside
        rows[:, view], cols[:, view], seen[:, view] = r, c, s
        pix[:, view, :] = np.where(s, view * height * stride + r * stride + c,
                                   oob).reshape(n_cells1, n_children)
    del centres
    valid = inside & (seen.sum(axis=1) >= params.min_views)

    # Per-level cell statistics, reduced from the level below.
    big = np.iinfo(small).max
    use = seen & valid[:, None]
    stats = {
        "any": valid,
        # A view sees a cell in full when it sees every valid voxel of it.
        "full": seen | ~valid[:, None],
        "rmin": np.where(use, rows, big), "rmax": np.where(use, rows, -1),
        "cmin": np.where(use, cols, big), "cmax": np.where(use, cols, -1),
    }
    del rows, cols, seen, use
    tile = int(params.tile)
    shapes = pyramid_shapes(n_views, height, stride, tile)
    rects = []
    caps = []
    max_caps = []
    cell_volume = voxel**3
    for level in range(1, n_levels + 1):
        n_cells = n_vox // n_children**level

        def group(a, reduce, n_cells=n_cells):
            return reduce(a.reshape(n_cells, n_children, *a.shape[1:]), axis=1)

        stats = {
            "any": group(stats["any"], np.any),
            "full": group(stats["full"], np.all),
            "rmin": group(stats["rmin"], np.min), "rmax": group(stats["rmax"], np.max),
            "cmin": group(stats["cmin"], np.min), "cmax": group(stats["cmax"], np.max),
        }
        cell_rects = _rects(stats, tile, shapes)
        if level < n_levels:  # grouped by parent cell: (n_parents, n_views, B)
            cell_rects = cell_rects.reshape(-1, n_children, n_views).transpose(0, 2, 1)
        else:  # the top level is passed whole: (n_views, n_top)
            cell_rects = cell_rects.T
        rects.append(np.ascontiguousarray(cell_rects))
        cell_volume *= n_children
        volume = params.capacity[min(level - 1, len(params.capacity) - 1)]
        caps.append(int(min(n_cells, max(_MIN_CAP, math.ceil(volume / cell_volume)))))
        max_caps.append(int(n_cells))

    return CarvingTables(
        cameras=cams,
        spec=spec,
        image_shape=(height, width),
        params=params,
        caps=tuple(caps),
        pix=jnp.asarray(pix),
        valid=jnp.asarray(valid.reshape(n_cells1, n_children)),
        cell_base=jnp.asarray(cell_base),
        rects=tuple(jnp.asarray(r) for r in rects),
        max_caps=tuple(max_caps),
    )


def pyramid_shapes(n_views: int, height: int, width: int, tile: int) -> list[tuple[int, int]]:
    """``(h_p, w_p)`` of each level of the foreground-tile pyramid (see carve._kernels)."""
    h, w = -(-height // tile), -(-width // tile)
    shapes = [(h, w)]
    while h > 1 or w > 1:
        h, w = -(-h // 2), -(-w // 2)
        shapes.append((h, w))
    return shapes


def _rects(stats, tile, shapes) -> np.ndarray:
    """(n_cells, n_views) int32 window-pyramid index of each cell's covering 2 x 2 tiles."""
    n_cells, n_views = stats["rmin"].shape
    any_valid = stats["any"][:, None]
    full = stats["full"] & any_valid
    y0, y1, x0, x1 = (np.where(full, stats[key], 0).astype(np.int64) // tile
                      for key in ("rmin", "rmax", "cmin", "cmax"))
    view = np.arange(n_views, dtype=np.int64)[None, :]
    out = np.zeros((n_cells, n_views), dtype=np.int64)
    done = np.zeros((n_cells, n_views), dtype=bool)
    offset = 0
    for p, (h, w) in enumerate(shapes):
        # The first level at which the rectangle spans at most 2 x 2 pyramid cells; the window
        # (1 x 1, 1 x 2, 2 x 1 or 2 x 2, see carve._kernels._windows) is its exact span.
        ya, yb, xa, xb = y0 >> p, y1 >> p, x0 >> p, x1 >> p
        fits = ~done & (yb - ya <= 1) & (xb - xa <= 1)
        window = (xb > xa).astype(np.int64) + 2 * (yb > ya)
        index = offset + (window * n_views + view) * (h * w) + ya * w + xa
        out = np.where(fits, index, out)
        done |= fits
        offset += 4 * n_views * h * w
    false_slot = offset  # the pyramid's appended False element
    oob = offset + 1  # read as foreground
    out = np.where(full, out, np.where(any_valid, oob, false_slot))
    return out.astype(np.int32)


def _check_silhouettes(silhouettes, tables: CarvingTables, batch: bool) -> np.ndarray:
    sils = np.asarray(silhouettes)
    want = ("n_frames, " if batch else "") + "n_views, H, W"
    rank = 4 if batch else 3
    if sils.ndim != rank:
        raise ValueError(f"silhouettes must be ({want}), got shape {sils.shape}")
    if sils.dtype != np.bool_:
        raise ValueError(f"silhouettes must be bool (foreground = True), got {sils.dtype}")
    n_views = sils.shape[-3]
    if n_views != tables.n_views:
        raise ValueError(
            f"silhouettes have {n_views} views but the tables were built for "
            f"{tables.n_views} cameras; build the tables from this capture's cameras"
        )
    if tuple(sils.shape[-2:]) != tables.image_shape:
        raise ValueError(
            f"silhouettes are {sils.shape[-2]}x{sils.shape[-1]} (HxW) but the cameras need "
            f"{tables.image_shape[0]}x{tables.image_shape[1]}; pad smaller images with False"
        )
    return sils


def _max_missing(max_missing: int | None, tables: CarvingTables) -> int:
    k = int(tables.params.max_missing if max_missing is None else max_missing)
    if not 0 <= k < tables.n_views:
        raise ValueError(
            f"max_missing must be in [0, {tables.n_views - 1}] for {tables.n_views} views, got "
            f"{max_missing}"
        )
    return k


def _grids(occ: np.ndarray, tables: CarvingTables, flats=None) -> tuple[VoxelGrid, ...]:
    spec = tables.spec
    occ = occ.reshape(-1, *spec.shape)
    occ.flags.writeable = False  # VoxelGrid keeps read-only arrays without copying
    if flats is None:
        return tuple(VoxelGrid(o, spec.grid_to_world, spec.voxel) for o in occ)
    # The carving kernel's own output: the invariants hold by construction, so skip the
    # per-frame validation pass over the whole grid.
    g2w = spec.grid_to_world
    g2w.flags.writeable = False
    grids = []
    for o, f in zip(occ, flats, strict=True):
        if f is not None:
            f.flags.writeable = False
            grids.append(VoxelGrid._trusted(o, g2w, spec.voxel, f))
        else:
            grids.append(VoxelGrid(o, g2w, spec.voxel))
    return tuple(grids)


def _words(silhouettes: np.ndarray, copy: bool) -> np.ndarray:
    """(..., H, ceil(W / 4)) uint32 view of bool silhouettes' bytes, 64-byte aligned; a copy
    only when asked, or when the input is not already laid out (and aligned) that way."""
    sils = np.asarray(silhouettes, dtype=bool)
    width = sils.shape[-1]
    ready = (sils.flags.c_contiguous and width % 4 == 0
             and sils.ctypes.data % ALIGNMENT == 0)
    if copy or not ready:
        out = aligned_empty((*sils.shape[:-1], -(-width // 4) * 4), bool)
        out[..., :width] = sils
        out[..., width:] = False
        sils = out
    return sils.view(np.uint8).view(np.uint32)


def device_silhouettes(silhouettes: np.ndarray):
    """Silhouettes ``(..., H, W) bool`` on the device as the kernels take them.

    The bool array's bytes, 4 pixels per uint32 word: ``(..., H, ceil(W / 4)) uint32`` (no
    conversion pass; images whose width is not a multiple of 4 are padded with False). The
    result owns a copy (later changes to ``silhouettes`` do not reach it).
    """
    import jax

    return jax.device_put(_words(silhouettes, copy=True))


def carve_indices(silhouettes, tables: CarvingTables, *, max_missing: int | None = None):
    """The jitted coarse-to-fine pass alone, on device data (what the benchmarks time).

    Parameters
    ----------
    silhouettes : (n_frames, n_views, H, ceil(W / 4)) uint32 jax.Array
        From :func:`device_silhouettes`.
    tables : CarvingTables
    max_missing : int, optional
        Default ``tables.params.max_missing``.

    Returns
    -------
    indices : (n_frames, capacity) int32 jax.Array
        C-order grid indices of the occupied voxels, padded with ``nx * ny * nz``.
    overflow : (n_frames,) bool jax.Array
        True where a frame exceeded the capacity (its indices are incomplete).
    """
    import jax.numpy as jnp

    indices, counts = _carve_levels(silhouettes, tables, _max_missing(max_missing, tables))
    return indices, jnp.any(counts > jnp.asarray(tables.caps, jnp.int32), axis=-1)


def _carve_levels(silhouettes, tables: CarvingTables, max_missing: int):
    """:func:`carve_indices` with the surviving cells of each level: (n_frames, n_levels)
    int32 (an overflow where more than ``tables.caps``)."""
    import jax.numpy as jnp

    from carve import _kernels

    return _kernels.carve_frames(
        silhouettes, jnp.int32(max_missing), tables.pix, tables.valid, tables.cell_base,
        tables.rects, tile=int(tables.params.tile), block=int(tables.params.block),
        caps=tables.caps, grid_shape=tables.spec.shape,
    )


def _carve(silhouettes, tables: CarvingTables, max_missing: int):
    """Dense occupancy (n_frames, nx, ny, nz) and each frame's sorted occupied indices."""
    sils = _check_silhouettes(silhouettes, tables, batch=True)
    k = _max_missing(max_missing, tables)
    n_frames, n_grid = sils.shape[0], tables.spec.n_voxels
    if n_frames == 0:
        return np.zeros((0, *tables.spec.shape), dtype=bool), []
    import jax

    # The silhouettes' own memory when it is aligned (zero-copy: the device array lives only
    # inside this call, while the caller's array cannot change), else one aligned copy.
    device = jax.device_put(_words(sils, copy=False))
    indices, counts = _carve_levels(device, tables, k)
    counts = np.asarray(counts)
    # A hull bigger than the capacities: grow those of the levels that overflowed (the tables
    # remember it, so only the first such frame pays a recompilation; growing every level
    # would make the fine level, the kernel's main cost, pay for a coarse level's overflow),
    # then fall back to dense carving if still too small.
    while (counts > tables.caps).any() and tables.growth < tables.params.max_growth:
        grown = tuple(_grown(c, m, n) for c, m, n in
                      zip(tables.caps, tables.max_caps, counts.max(axis=0), strict=True))
        if grown == tables.caps:
            break
        object.__setattr__(tables, "caps", grown)
        object.__setattr__(tables, "growth", tables.growth + 1)
        indices, counts = _carve_levels(device, tables, k)
        counts = np.asarray(counts)
    overflow = (counts > tables.caps).any(axis=1)
    indices = np.asarray(indices)
    # Scatter on the host: a lazily zeroed array plus a few thousand writes per frame is
    # cheaper than shipping a dense grid back from the device.
    flat = np.zeros(n_frames * n_grid + 1, dtype=bool)
    rows = np.arange(n_frames, dtype=np.int64)[:, None] * n_grid
    flat[np.where(indices < n_grid, indices + rows, n_frames * n_grid)] = True
    occ = flat[:-1].reshape(n_frames, n_grid)  # a view: no copy of the dense grids
    if overflow.any():
        frames = np.flatnonzero(overflow)
        warnings.warn(
            f"{frames.size} frame(s) (batch positions {frames[:5].tolist()}) had more "
            f"surviving cells than the capacity {tables.caps}; carved them densely instead "
            "(raise CarvingParams.capacity to keep the fast path)",
            CapacityWarning,
            stacklevel=3,
        )
        occ[frames] = _dense(sils[frames], tables, k)
    # Sorted occupied indices per frame (the descriptor uses them instead of the dense grid).
    flats = [None if overflow[f] else np.sort(row[row < n_grid]).astype(np.int64)
             for f, row in enumerate(indices)]
    return occ.reshape(-1, *tables.spec.shape), flats


def _grown(cap: int, most: int, count: int) -> int:
    """A level's capacity after an overflow of ``count`` cells: at least double, and a quarter
    more than the count (a lower bound below an overflowing level), at most every cell."""
    if count <= cap:
        return cap
    return int(min(most, max(2 * cap, math.ceil(1.25 * count))))


def _dense(sils: np.ndarray, tables: CarvingTables, k: int) -> np.ndarray:
    import jax.numpy as jnp

    from carve import _kernels

    occ = _kernels.carve_frames_dense(
        device_silhouettes(sils), jnp.int32(k), tables.pix, tables.valid, tables.cell_base,
        block=int(tables.params.block), grid_shape=tables.spec.shape,
    )
    return np.asarray(occ)


def carve_batch(silhouettes: np.ndarray, tables: CarvingTables, *, max_missing: int | None = None
                ) -> tuple[VoxelGrid, ...]:
    """Carve a batch of frames in one jitted call.

    Parameters
    ----------
    silhouettes : (n_frames, n_views, H, W) bool
        ``H, W`` = :attr:`CarvingTables.image_shape` (smaller images padded with False).
    tables : CarvingTables
    max_missing : int
        A voxel may project onto background in this many of the cameras that see it.

    Returns
    -------
    tuple of VoxelGrid, one per frame
    """
    occ, flats = _carve(silhouettes, tables, max_missing)
    return _grids(occ, tables, flats)


def carve(silhouettes: np.ndarray, tables: CarvingTables, *, max_missing: int | None = None
          ) -> VoxelGrid:
    """Carve one frame: ``silhouettes (n_views, H, W) bool`` -> :class:`VoxelGrid`."""
    sils = _check_silhouettes(silhouettes, tables, batch=False)
    return carve_batch(sils[None], tables, max_missing=max_missing)[0]


def carve_dense(silhouettes: np.ndarray, tables: CarvingTables, *, max_missing: int | None = None
                ) -> VoxelGrid:
    """Carve one frame by testing every voxel (no coarse pass); the exact fallback."""
    sils = _check_silhouettes(silhouettes, tables, batch=False)
    k = _max_missing(max_missing, tables)
    return _grids(_dense(sils[None], tables, k), tables)[0]
