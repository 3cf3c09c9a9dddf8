"""Voxel grids: an axis-aligned box of cubic voxels, its occupancy, and the default capture box.

A :class:`VoxelGrid` is a boolean occupancy array ``(nx, ny, nz)`` plus the affine map
``grid_to_world`` that sends a voxel index ``(i, j, k, 1)`` to its centre in metres
(docs/formats.md, "Capture folder"). Voxel ``(0, 0, 0)`` has its *lower corner* at the box's
lower corner, so its centre is half a voxel inside the box.

The default box is the part of space from the floor to 2.2 m that every camera sees:
:func:`box_from_cameras` samples horizontal planes between the two heights, keeps the points
that project inside every image in front of every camera, and takes their bounding box.
Real rigs need not be centred on the origin (the INRIA rig looks at a point near y = -1.3 m).

Examples
--------
>>> import numpy as np
>>> spec = GridSpec.from_box((0.0, 0.0, 0.0, 0.1, 0.1, 0.04), voxel=0.02)
>>> spec.shape
(5, 5, 2)
>>> np.round(spec.indices_to_points(np.array([[0, 0, 0]])), 6).tolist()
[[0.01, 0.01, 0.01]]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from carve.cameras import Camera, project

__all__ = [
    "GridSpec",
    "VoxelGrid",
    "box_from_cameras",
    "surface_mask",
    "surface_voxels",
    "occupied_and_surface",
    "occupied_axes_and_surface",
    "MAX_BOX_EDGE",
]

#: Largest edge (m) of a default box; a rig whose common field of view is larger (cameras looking
#: far away) is clipped around its centre, so a mis-calibrated rig cannot ask for a huge grid.
MAX_BOX_EDGE = 8.0

# Relative slack when turning a box edge into a voxel count: 1.0 m / 0.02 m must give 50, not 51.
_COUNT_EPS = 1e-9


def _affine(origin: np.ndarray, voxel: float) -> np.ndarray:
    """(4, 4) map from voxel index to voxel centre for a box with lower corner ``origin``."""
    m = np.eye(4)
    m[:3, :3] *= voxel
    m[:3, 3] = np.asarray(origin, dtype=np.float64) + 0.5 * voxel
    return m


@dataclass(frozen=True, slots=True)
class GridSpec:
    """The geometry of a voxel grid without its occupancy.

    Parameters
    ----------
    shape : (3,) tuple of int
        ``(nx, ny, nz)``.
    origin : (3,) float64
        Lower corner of the box (m), i.e. the lower corner of voxel ``(0, 0, 0)``.
    voxel : float
        Voxel edge (m).
    """

    shape: tuple[int, int, int]
    origin: tuple[float, float, float]
    voxel: float

    def __post_init__(self) -> None:
        shape = tuple(int(n) for n in self.shape)
        if len(shape) != 3 or min(shape) <= 0:
            raise ValueError(f"grid shape must be 3 positive ints, got {self.shape}")
        origin = tuple(float(o) for o in np.ravel(self.origin))
        if len(origin) != 3 or not np.all(np.isfinite(origin)):
            raise ValueError(f"grid origin must be 3 finite numbers, got {self.origin}")
        if not (np.isfinite(self.voxel) and self.voxel > 0):
            raise ValueError(f"voxel edge must be positive, got {self.voxel}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "voxel", float(self.voxel))

    @classmethod
    def from_box(cls, box: Sequence[float], *, voxel: float) -> GridSpec:
        """The grid of ``voxel``-sized cubes covering ``box = (x0, y0, z0, x1, y1, z1)``.

        The upper corner is rounded up to a whole number of voxels.
        """
        b = np.asarray(box, dtype=np.float64).ravel()
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            raise ValueError(f"box must be 6 finite numbers X0,Y0,Z0,X1,Y1,Z1, got {box}")
        if not (np.isfinite(voxel) and voxel > 0):
            raise ValueError(f"voxel edge must be positive (e.g. --voxel 0.02), got {voxel}")
        lo, hi = b[:3], b[3:]
        if np.any(hi <= lo):
            raise ValueError(f"box upper corner must exceed its lower corner, got {box}")
        shape = np.ceil((hi - lo) / voxel * (1.0 - _COUNT_EPS)).astype(int)
        return cls(shape=tuple(int(n) for n in shape), origin=tuple(lo), voxel=float(voxel))

    @property
    def n_voxels(self) -> int:
        return int(np.prod(self.shape))

    @property
    def grid_to_world(self) -> np.ndarray:
        """(4, 4) float64: voxel index ``(i, j, k, 1)`` -> centre (m)."""
        return _affine(np.asarray(self.origin), self.voxel)

    @property
    def box(self) -> tuple[float, float, float, float, float, float]:
        """The covered box ``(x0, y0, z0, x1, y1, z1)`` (m)."""
        lo = np.asarray(self.origin)
        hi = lo + np.asarray(self.shape) * self.voxel
        return tuple(float(v) for v in np.concatenate([lo, hi]))  # type: ignore[return-value]

    def indices_to_points(self, indices: np.ndarray) -> np.ndarray:
        """Voxel indices ``(..., 3)`` to voxel centres ``(..., 3)`` float64 (m)."""
        idx = np.asarray(indices, dtype=np.float64)
        return np.asarray(self.origin) + (idx + 0.5) * self.voxel

    def centers(self) -> np.ndarray:
        """(nx, ny, nz, 3) float64 centres of every voxel."""
        axes = [np.arange(n) for n in self.shape]
        idx = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        return self.indices_to_points(idx)


@dataclass(frozen=True, slots=True)
class VoxelGrid:
    """A carved volume.

    Parameters
    ----------
    occupancy : (nx, ny, nz) bool
        True where the voxel is inside the visual hull.
    grid_to_world : (4, 4) float64
        Voxel index ``(i, j, k, 1)`` -> voxel centre in metres (docs/formats.md).
        Axis-aligned: the upper-left block is ``voxel * I``.
    voxel : float
        Voxel edge (m).
    flat_indices : (n_occupied,) int64, optional
        Sorted C-order indices of the occupied voxels when the producer has them (carving
        does); lets the descriptor skip a pass over a large, mostly empty grid. Not compared.
    """

    occupancy: np.ndarray
    grid_to_world: np.ndarray
    voxel: float
    flat_indices: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupancy)
        if occ.ndim != 3:
            raise ValueError(f"occupancy must be (nx, ny, nz), got shape {occ.shape}")
        if occ.dtype != np.bool_:
            raise ValueError(f"occupancy must be bool, got {occ.dtype}")
        m = np.asarray(self.grid_to_world, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError(f"grid_to_world must be a finite (4, 4) matrix, got {m.shape}")
        voxel = float(self.voxel)
        if not (np.isfinite(voxel) and voxel > 0):
            raise ValueError(f"voxel edge must be positive, got {self.voxel}")
        if not np.allclose(m[:3, :3], voxel * np.eye(3), rtol=1e-6, atol=1e-12):
            raise ValueError("grid_to_world must be axis-aligned with scale = voxel edge")
        occ = occ.copy() if occ.flags.writeable else occ
        occ.flags.writeable = False
        m = m.copy()
        m.flags.writeable = False
        object.__setattr__(self, "occupancy", occ)
        object.__setattr__(self, "grid_to_world", m)
        object.__setattr__(self, "voxel", voxel)
        if self.flat_indices is not None:
            flat = np.asarray(self.flat_indices, dtype=np.int64).ravel()
            if flat.size != np.count_nonzero(occ):
                raise ValueError("flat_indices must list exactly the occupied voxels")
            flat.flags.writeable = False
            object.__setattr__(self, "flat_indices", flat)

    @classmethod
    def _trusted(cls, occupancy: np.ndarray, grid_to_world: np.ndarray, voxel: float,
                 flat_indices: np.ndarray | None) -> VoxelGrid:
        """A grid from a producer that guarantees the invariants (carving): read-only arrays,
        a valid axis-aligned ``grid_to_world``, ``flat_indices`` exactly the occupied voxels.

        Skips the validation of ``__post_init__``, whose count of the occupied voxels is a
        pass over the whole (mostly empty) grid per frame.
        """
        grid = object.__new__(cls)
        for name, value in (("occupancy", occupancy), ("grid_to_world", grid_to_world),
                            ("voxel", float(voxel)), ("flat_indices", flat_indices)):
            object.__setattr__(grid, name, value)
        return grid

    def occupied_flat(self) -> np.ndarray:
        """(n_occupied,) int64 sorted C-order indices of the occupied voxels.

        Carving fills this in for free (``flat_indices``); otherwise one pass over the grid.
        """
        if self.flat_indices is not None:
            return self.flat_indices
        return np.flatnonzero(self.occupancy)

    @classmethod
    def empty(cls, spec: GridSpec) -> VoxelGrid:
        return cls(np.zeros(spec.shape, dtype=bool), spec.grid_to_world, spec.voxel)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.occupancy.shape)  # type: ignore[return-value]

    @property
    def spec(self) -> GridSpec:
        origin = self.grid_to_world[:3, 3] - 0.5 * self.voxel
        return GridSpec(shape=self.shape, origin=tuple(origin), voxel=self.voxel)

    @property
    def n_occupied(self) -> int:
        return int(np.count_nonzero(self.occupancy))

    @property
    def is_empty(self) -> bool:
        return not bool(self.occupancy.any())

    def indices(self) -> np.ndarray:
        """(n_occupied, 3) int64 indices of the occupied voxels (C order)."""
        return np.argwhere(self.occupancy)

    def points(self) -> np.ndarray:
        """(n_occupied, 3) float64 centres (m) of the occupied voxels."""
        idx = self.indices().astype(np.float64)
        return idx @ self.grid_to_world[:3, :3].T + self.grid_to_world[:3, 3]


def surface_mask(occupancy: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour (outside the grid counts as empty).

    Parameters
    ----------
    occupancy : (nx, ny, nz) bool

    Returns
    -------
    (nx, ny, nz) bool
    """
    occ = np.asarray(occupancy, dtype=bool)
    padded = np.pad(occ, 1, constant_values=False)
    interior = occ.copy()
    c = (slice(1, -1),) * 3
    for axis in range(3):
        for step in (-1, 1):
            s = list(c)
            s[axis] = slice(1 + step, padded.shape[axis] - 1 + step)
            interior &= padded[tuple(s)]
    return occ & ~interior


def surface_voxels(grid: VoxelGrid) -> np.ndarray:
    """(n_surface, 3) int64 indices of the surface voxels of ``grid`` (occupied, with an empty
    6-neighbour: :func:`surface_mask`), in C order.

    Looks up the 6 neighbours of each occupied voxel only, so it costs little on a large, mostly
    empty grid.
    """
    idx, surface = occupied_and_surface(grid)
    return idx[surface]


def occupied_and_surface(grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray]:
    """Occupied voxel indices ``(n, 3) int64`` (C order) and which are surface ``(n,) bool``."""
    (i, j, k), flat, surface = occupied_axes_and_surface(grid)
    return np.stack([i, j, k], axis=-1), surface


def occupied_axes_and_surface(grid: VoxelGrid):
    """``(i, j, k)`` of the occupied voxels (three (n,) int64, C order), their sorted flat
    indices (n,) int64, and which are surface voxels (n,) bool.

    Looks up neighbours of the occupied voxels only (no pass over a large, mostly empty grid):
    the z neighbours from the sorted flat indices themselves (C order puts them side by side),
    the x and y neighbours with one 1-D take each.
    """
    occ = grid.occupancy
    nx, ny, nz = occ.shape
    flat = grid.occupied_flat()
    nyz = ny * nz
    i, rem = np.divmod(flat, nyz)
    j, k = np.divmod(rem, nz)
    # Neighbours across the grid's faces are empty.
    surface = (i == 0) | (i == nx - 1) | (j == 0) | (j == ny - 1) | (k == 0) | (k == nz - 1)
    if len(flat):
        step = np.diff(flat) != 1  # z neighbour missing (a face voxel is flagged already)
        surface[:-1] |= step
        surface[1:] |= step
        surface[0] = surface[-1] = True  # nothing below the first, nothing above the last
        lookup = occ.reshape(-1)
        last = lookup.size - 1
        for stride in (nz, nyz):  # face voxels are flagged, so clipping reads nothing wrong
            surface |= ~lookup.take(np.minimum(flat + stride, last))
            surface |= ~lookup.take(np.maximum(flat - stride, 0))
    return (i, j, k), flat, surface


def _occupied_bounds(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-open index bounds ``lo, hi`` (3,) of the occupied voxels of a non-empty grid."""
    lo, hi = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        nz = np.flatnonzero(occ.any(axis=other))
        lo[axis], hi[axis] = nz[0], nz[-1] + 1
    return lo, hi


def box_from_cameras(
    cameras: Sequence[Camera],
    *,
    z_range: tuple[float, float] = (0.0, 2.2),
    spacing: float = 0.02,
    n_planes: int = 5,
    max_edge: float = MAX_BOX_EDGE,
) -> tuple[float, float, float, float, float, float]:
    """The default capture box: space from ``z_range[0]`` to ``z_range[1]`` seen by every camera.

    Samples ``n_planes`` horizontal planes between the two heights on a square lattice of
    ``spacing`` metres covering the cameras' surroundings, keeps the points that lie in front of
    every camera and inside every image, and returns the bounding box of those points in x and y
    (rounded outwards to ``spacing``) with ``z_range`` in z. An edge longer than ``max_edge`` is
    clipped around the centre of the kept points.

    Raises
    ------
    ValueError
        When no point is seen by every camera (the fix: give ``--box``).
    """
    cams = tuple(cameras)
    if not cams:
        raise ValueError("no cameras: cannot find a capture box; check calibration.json")
    z0, z1 = float(z_range[0]), float(z_range[1])
    if not z1 > z0:
        raise ValueError(f"z_range must be increasing, got {z_range}")
    centres = np.stack([c.center for c in cams])
    # Search around the rig: the cameras' footprint plus the largest camera-to-rig distance, so
    # that a rig of cameras on one side of the room still finds its common view.
    lo, hi = centres[:, :2].min(axis=0), centres[:, :2].max(axis=0)
    reach = max(float(np.max(hi - lo)), 1.0)
    lo, hi = lo - reach, hi + reach
    # A coarse pass finds the common view, a fine pass (at ``spacing``) pins its edges.
    kept = _seen_by_all(cams, lo, hi, z0, z1, n_planes, step=max(spacing, (hi - lo).max() / 200))
    if kept.size == 0:
        raise ValueError(
            "no point between the floor and 2.2 m is seen by every camera; check the "
            "calibration or give the capture box with --box X0,Y0,Z0,X1,Y1,Z1"
        )
    coarse = max(spacing, (hi - lo).max() / 200)
    lo, hi = kept.min(axis=0) - 2 * coarse, kept.max(axis=0) + 2 * coarse
    kept = _seen_by_all(cams, lo, hi, z0, z1, n_planes, step=spacing)
    lo, hi = kept.min(axis=0), kept.max(axis=0)
    lo = np.floor(lo / spacing) * spacing
    hi = np.ceil(hi / spacing) * spacing
    mid = 0.5 * (lo + hi)
    half = np.minimum(0.5 * (hi - lo), 0.5 * max_edge)
    lo, hi = mid - half, mid + half
    return (float(lo[0]), float(lo[1]), z0, float(hi[0]), float(hi[1]), z1)


def _seen_by_all(cams, lo, hi, z0, z1, n_planes, *, step) -> np.ndarray:
    """(n, 2) xy of lattice points (on any of the planes) inside every camera's image."""
    xs = np.arange(lo[0], hi[0] + 0.5 * step, step)
    ys = np.arange(lo[1], hi[1] + 0.5 * step, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    kept = []
    for z in np.linspace(z0, z1, max(int(n_planes), 2)):
        pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=-1)
        ok = np.ones(len(pts), dtype=bool)
        for cam in cams:
            pix, depth = project(cam, pts[ok])
            inside = (depth > 0) & np.all(np.isfinite(pix), axis=-1)
            inside &= (pix[:, 0] >= -0.5) & (pix[:, 0] < cam.width - 0.5)
            inside &= (pix[:, 1] >= -0.5) & (pix[:, 1] < cam.height - 0.5)
            ok[np.flatnonzero(ok)[~inside]] = False
        kept.append(pts[ok, :2])
    return np.concatenate(kept) if kept else np.zeros((0, 2))
