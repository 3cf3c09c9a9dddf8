"""The cylindrical volume descriptor and its batched azimuth rotations.

The reference axis is the vertical line through the centroid of the occupied voxels. Every
surface voxel goes to cylindrical coordinates about that axis and is counted in one of
``nz x na x nr`` bins (default 5 x 16 x 2 = 160 features, ``D`` in docs/glossary.md; the seed
paper's "180-D" does not match its own 5 x 16 x 2 bins):

- **height**: relative to the body's own extent: ``h = (z - z_low) / (z_high - z_low)`` where
  ``[z_low, z_high]`` spans the occupied voxels (voxel faces, not centres), ``nz`` equal bins of
  ``[0, 1)``. A tall and a short person in the same pose fill the same bins.
- **azimuth**: ``atan2`` about the axis, counter-clockwise from +x seen from above, ``na`` equal
  bins of ``[0, 2 pi)``.
- **radius**: the distance to the axis divided by the body's height ``z_high - z_low``; bin edges
  ``radius_edges`` (default ``nr - 1`` equal steps up to ``r_max = 0.5``, the last bin open:
  for ``nr = 2`` the split is at a quarter of the height, which keeps the torso and legs
  inside and puts stretched arms and wide skirts outside).
- **normalisation**: counts divided by the number of surface voxels, so the features sum to 1
  and do not depend on the voxel edge (the count of surface voxels grows as 1 / edge^2) or on
  the body's size. An empty hull gives all zeros and ``Descriptor.empty = True``.

Rotating the body by ``psi`` about the axis adds ``psi`` to every azimuth: :func:`rotate`
re-bins the per-voxel azimuths computed once by :func:`describe` (a bin index plus a fraction
of a bin, sorted once per frame, see :mod:`descriptor._kernels`) for a batch of angles in one
call; a multiple of ``2 pi / na`` is exactly a cyclic shift of the azimuth axis of the
``(nz, na, nr)`` feature array.

For a :class:`carve.grid.VoxelGrid` the offsets from the axis are computed in exact integer
arithmetic (``n * index - sum of indices``), so translating the voxels, or turning them a
quarter turn on the grid, changes the descriptor exactly as it should and by no rounding.

Examples
--------
>>> import numpy as np
>>> from carve.grid import GridSpec, VoxelGrid
>>> occ = np.zeros((9, 9, 10), dtype=bool)
>>> occ[2:7, 2:7, 1:9] = True
>>> spec = GridSpec.from_box((0, 0, 0, 0.18, 0.18, 0.2), voxel=0.02)
>>> d = describe(VoxelGrid(occ, spec.grid_to_world, 0.02))
>>> d.features.shape, round(float(d.features.sum()), 6), d.empty
((160,), 1.0, False)
>>> rotate(d, np.array([0.0, 2 * np.pi / 16])).shape
(2, 160)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from carve.grid import VoxelGrid, occupied_axes_and_surface, surface_voxels

__all__ = [
    "DescriptorParams", "Descriptor", "describe", "rotate", "rotate_batch", "rotation_steps",
    "voxel_bins", "bin_colours", "write_bin_preview",
]


@dataclass(frozen=True, slots=True)
class DescriptorParams:
    """Bins and normalisation of the cylindrical descriptor.

    Parameters
    ----------
    nz, na, nr : int
        Height, azimuth and radius bins (default 5 x 16 x 2).
    r_max : float
        Radius (as a fraction of the body's height) of the last radius edge when
        ``radius_edges`` is not given.
    radius_edges : tuple of float, optional
        ``nr - 1`` increasing inner edges (fractions of the body's height).
    capacity : int
        Padded number of surface voxels (the kernels compile once for it); a frame with more
        uses the next power of two (one more compilation, never a truncation).
    """

    nz: int = 5
    na: int = 16
    nr: int = 2
    r_max: float = 0.5
    radius_edges: tuple[float, ...] | None = None
    capacity: int = 8192

    def __post_init__(self) -> None:
        for name in ("nz", "na", "nr", "capacity"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DescriptorParams: {name} must be >= 1, got "
                                 f"{getattr(self, name)}")
            object.__setattr__(self, name, int(getattr(self, name)))
        if not self.r_max > 0:
            raise ValueError(f"DescriptorParams: r_max must be positive, got {self.r_max}")
        if self.radius_edges is not None:
            edges = tuple(float(e) for e in self.radius_edges)
            increasing = all(b > a for a, b in zip(edges, edges[1:], strict=False))
            if len(edges) != self.nr - 1 or not increasing or (edges and edges[0] <= 0):
                raise ValueError(
                    f"DescriptorParams: radius_edges must be {self.nr - 1} increasing positive "
                    f"numbers, got {self.radius_edges}"
                )
            object.__setattr__(self, "radius_edges", edges)

    @property
    def n_features(self) -> int:
        return self.nz * self.na * self.nr

    @property
    def bins(self) -> tuple[int, int, int]:
        return (self.nz, self.na, self.nr)

    def edges(self) -> np.ndarray:
        """(nr - 1,) inner radius edges as fractions of the body's height."""
        if self.radius_edges is not None:
            return np.asarray(self.radius_edges, dtype=np.float64)
        return np.linspace(0.0, self.r_max, self.nr + 1)[1:-1] if self.nr > 1 else np.zeros(0)


@dataclass(frozen=True, slots=True)
class Descriptor:
    """The descriptor of one volume, with what :func:`rotate` needs to re-bin it.

    Attributes
    ----------
    features : (n_features,) float32
        Normalised counts, C order of ``(nz, na, nr)``; zeros when ``empty``.
    counts : (n_features,) int64
        Surface voxels per bin before normalisation (they sum to ``n_surface``).
    empty : bool
        No occupied voxel (no one in the box, or masks that disagree).
    centroid : (3,) float64
        Centroid of the occupied voxels (m); NaN when empty.
    n_surface : int
        Number of surface voxels counted.
    params : DescriptorParams
    """

    features: np.ndarray
    counts: np.ndarray
    empty: bool
    centroid: np.ndarray
    n_surface: int
    params: DescriptorParams
    # Padded, sorted per-voxel keys (bin * Q + fraction; device array) and their count.
    _keys: object = field(repr=False, default=None)
    _n: object = field(repr=False, default=None)

    def reshaped(self) -> np.ndarray:
        """(nz, na, nr) view of :attr:`features`."""
        return self.features.reshape(self.params.bins)

    def rotation_data(self) -> tuple[object, object]:
        """What re-binning needs, as device arrays for use inside other jitted code.

        Returns
        -------
        keys : (capacity,) int32
            Sorted per-voxel keys, padded (see :func:`descriptor._kernels.sorted_keys`).
        n : () int32
            Number of real voxels among them. ``descriptor._kernels.rotated_histograms_psi(
            keys, n, psis, nz=, na=, nr=)`` gives the turned descriptors.
        """
        return self._keys, self._n


def _capacity(n: int, params: DescriptorParams) -> int:
    return params.capacity if n <= params.capacity else 1 << math.ceil(math.log2(n))


def _pad(a: np.ndarray, size: int, dtype) -> np.ndarray:
    out = np.zeros(size, dtype=dtype)
    out[: len(a)] = a
    return out


def describe(volume: VoxelGrid | np.ndarray, params: DescriptorParams | None = None, *,
             voxel: float = 0.0) -> Descriptor:
    """The cylindrical descriptor of a carved volume or of a set of surface points.

    Parameters
    ----------
    volume : VoxelGrid or (n, 3) float
        A grid (the axis through the centroid of its occupied voxels, its surface voxels
        counted), or points taken as both the voxels and the surface (centroid = their mean,
        height extent = their z range grown by ``voxel / 2`` at each end).
    params : DescriptorParams, optional
    voxel : float
        Only for points: the voxel edge they come from (0 for plain points).

    Returns
    -------
    Descriptor
    """

    import jax

    from descriptor import _kernels

    params = DescriptorParams() if params is None else params
    if isinstance(volume, VoxelGrid):
        prep = _from_grid(volume, params)
    else:
        prep = _from_points(np.asarray(volume, dtype=np.float64), params, float(voxel))
    dx, dy, base, centroid = prep
    n = len(base)
    cap = _capacity(n, params)
    bins = dict(nz=params.nz, na=params.na, nr=params.nr)
    # One int32 array in (the offsets as float32 bits), one small array out: each transfer
    # between host and device costs more than the arithmetic on a few thousand voxels.
    packed = np.zeros((3, cap), dtype=np.int32)
    packed[0, :n] = np.asarray(dx, dtype=np.float32).view(np.int32)
    packed[1, :n] = np.asarray(dy, dtype=np.float32).view(np.int32)
    packed[2, :n] = base
    n_d = np.int32(n)
    # Keys on the device (its float32 atan2 defines the azimuths), sorted and counted here:
    # numpy sorts a few thousand int32 several times faster than XLA:CPU's comparator sort,
    # and the counts are exact integers either way (the same as _kernels.describe_frame).
    keys, inverse = jax.device_get(_kernels.unsorted_keys(packed, n_d, **bins))
    keys = np.sort(keys)
    q_steps = _kernels.fraction_steps(params.n_features)
    counts = np.bincount(keys[:n] // q_steps, minlength=params.n_features).astype(np.int64)
    # The device's own reciprocal: exactly what rotate() multiplies its counts by.
    features = counts.astype(np.float32) * np.float32(inverse)
    keys = jax.device_put(keys)
    return Descriptor(
        features=features,
        counts=counts,
        empty=n == 0,
        centroid=centroid,
        n_surface=int(n),
        params=params,
        _keys=keys, _n=n_d,
    )


def _bins_hr(hbin: np.ndarray, r2: np.ndarray, r2_edges: np.ndarray, params) -> np.ndarray:
    """Rotation-invariant part of the bin index: ``hbin * na * nr + rbin``."""
    rbin = np.searchsorted(r2_edges, r2, side="right") if r2_edges.size else np.zeros_like(hbin)
    return (hbin * (params.na * params.nr) + rbin).astype(np.int32)


def _from_grid(grid: VoxelGrid, params: DescriptorParams):
    # Every occupied voxel (the centroid and the height extent) and which are on the surface,
    # from the occupied voxels' indices: no pass over a large, mostly empty grid.
    (i, j, k), _, is_surface = occupied_axes_and_surface(grid)
    n = len(i)
    if n == 0:
        return (np.zeros(0), np.zeros(0), np.zeros(0, np.int32), np.full(3, np.nan))
    total = np.array([i.sum(), j.sum(), k.sum()])
    # Offsets from the axis in units of voxel / n: exact integers.
    dx = n * i[is_surface] - total[0]
    dy = n * j[is_surface] - total[1]
    sk = k[is_surface]
    k_low, k_high = k.min(), k.max()
    extent = k_high - k_low + 1  # voxels, face to face
    # h = (k - k_low + 1/2) / extent, binned into nz in integer arithmetic.
    hbin = ((2 * (sk - k_low) + 1) * params.nz) // (2 * extent)
    fx, fy = dx.astype(np.float64), dy.astype(np.float64)
    r2 = fx * fx + fy * fy
    r2_edges = (params.edges() * n * extent) ** 2
    base = _bins_hr(hbin, r2, r2_edges, params)
    centroid = grid.grid_to_world[:3, :3] @ (total / n) + grid.grid_to_world[:3, 3]
    return fx, fy, base, centroid


def _from_points(points: np.ndarray, params: DescriptorParams, voxel: float):
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points must be finite")
    if len(points) == 0:
        return (np.zeros(0), np.zeros(0), np.zeros(0, np.int32), np.full(3, np.nan))
    centroid = points.mean(axis=0)
    dx = points[:, 0] - centroid[0]
    dy = points[:, 1] - centroid[1]
    z_low = points[:, 2].min() - 0.5 * voxel
    height = points[:, 2].max() + 0.5 * voxel - z_low
    if height <= 0:  # a flat set of plain points: one height bin
        hbin = np.zeros(len(points), dtype=np.int64)
        height = 1.0
    else:
        hbin = np.minimum(((points[:, 2] - z_low) / height * params.nz).astype(np.int64),
                          params.nz - 1)
    r2 = dx**2 + dy**2
    r2_edges = (params.edges() * height) ** 2
    return dx, dy, _bins_hr(hbin, r2, r2_edges, params), centroid


def rotation_steps(psis: np.ndarray, na: int, n_features: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Split angles into whole azimuth bins and a fraction of a bin, in float64.

    Parameters
    ----------
    psis : (n_psi,) float
        Radians, any range.
    na : int
    n_features : int, optional
        Total bins (sets the fraction resolution ``Q``; default ``na``).

    Returns
    -------
    shift : (n_psi,) int32 in ``[0, na)``
    qfrac : (n_psi,) int32 in ``[0, Q)``: the fraction in steps of ``1 / Q`` bin; 0 for angles
        within ``SNAP_BINS`` of a whole bin.
    """
    from descriptor._kernels import SNAP_BINS, fraction_steps

    q_steps = fraction_steps(na if n_features is None else n_features)
    s = np.mod(np.asarray(psis, dtype=np.float64), 2 * np.pi) * (na / (2 * np.pi))
    nearest = np.round(s)
    s = np.where(np.abs(s - nearest) < SNAP_BINS, nearest, s)
    k = np.floor(s)
    q = np.clip(np.floor((s - k) * q_steps), 0, q_steps - 1).astype(np.int32)
    return np.mod(k.astype(np.int64), na).astype(np.int32), q


def rotate(descriptor: Descriptor, psis: np.ndarray) -> np.ndarray:
    """Descriptors of the volume turned by each ``psi`` about its axis (counter-clockwise).

    Parameters
    ----------
    descriptor : Descriptor
    psis : (n_psi,) float
        Angles in radians; within 1e-4 of a bin of a multiple of ``2 pi / na`` counts as that
        multiple (an exact cyclic shift).

    Returns
    -------
    (n_psi, n_features) float32
    """
    from descriptor import _kernels

    psis = np.atleast_1d(np.asarray(psis, dtype=np.float64))
    if psis.ndim != 1 or not np.all(np.isfinite(psis)):
        raise ValueError(f"psis must be a finite (n_psi,) array, got shape {psis.shape}")
    p = descriptor.params
    shift, qfrac = rotation_steps(psis, p.na, p.n_features)
    out = _kernels.rotated_histograms_packed(descriptor._keys, descriptor._n,
                                             np.stack([shift, qfrac]), nz=p.nz, na=p.na,
                                             nr=p.nr)
    return np.asarray(out)


def rotate_batch(descriptor: Descriptor, psis):
    """Like :func:`rotate` for angles already on the device; returns a jax.Array.

    The split into whole bins is done in float32 there (exact for multiples of a bin).
    """
    from descriptor import _kernels

    p = descriptor.params
    return _kernels.rotated_histograms_psi(descriptor._keys, descriptor._n, psis, nz=p.nz,
                                           na=p.na, nr=p.nr)


def voxel_bins(grid: VoxelGrid, params: DescriptorParams | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Each surface voxel's bin, for pictures and checks.

    Returns
    -------
    indices : (n_surface, 3) int64
        Surface voxel indices (as :func:`carve.grid.surface_voxels`).
    bins : (n_surface, 3) int64
        ``(height bin, azimuth bin, radius bin)`` of each.
    """
    from descriptor import _kernels

    params = DescriptorParams() if params is None else params
    dx, dy, base, _ = _from_grid(grid, params)
    if len(base) == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
    abin, _ = _kernels.azimuth_bins(np.asarray(dx, np.float32), np.asarray(dy, np.float32),
                                    na=params.na)
    base = base.astype(np.int64)
    hbin = base // (params.na * params.nr)
    rbin = base % params.nr
    return surface_voxels(grid), np.stack([hbin, np.asarray(abin, np.int64), rbin], axis=-1)


#: What :func:`bin_colours` shows, for a picture's title.
BIN_COLOUR_LEGEND = "colour = descriptor azimuth bin, shade = height bin"


def bin_colours(grid: VoxelGrid, params: DescriptorParams | None = None
                ) -> tuple[np.ndarray, str]:
    """An RGB colour per surface voxel that shows its descriptor bin, for
    :func:`carve.preview.write_preview`.

    Parameters
    ----------
    grid : VoxelGrid
    params : DescriptorParams, optional
        The bins (default 5 x 16 x 2).

    Returns
    -------
    colours : (n_surface, 3) float64 in [0, 1]
        The azimuth bin as the hue, the height bin as alternating light and dark; in the order
        of :func:`carve.grid.surface_voxels`.
    legend : str
        :data:`BIN_COLOUR_LEGEND`.
    """
    from matplotlib import colormaps

    params = DescriptorParams() if params is None else params
    _, bins = voxel_bins(grid, params)
    if len(bins) == 0:
        return np.zeros((0, 3)), BIN_COLOUR_LEGEND
    hue = bins[:, 1] / max(params.na - 1, 1)
    shade = 0.55 + 0.45 * (bins[:, 0] % 2)
    return colormaps["hsv"](hue)[:, :3] * shade[:, None], BIN_COLOUR_LEGEND


def write_bin_preview(grid: VoxelGrid, path, params: DescriptorParams | None = None, *,
                      title: str | None = None):
    """:func:`carve.preview.write_preview` of ``grid`` coloured by :func:`bin_colours`;
    returns the PNG's path."""
    from carve.preview import write_preview

    colours, legend = bin_colours(grid, params)
    return write_preview(grid, path, colours=colours, legend=legend, title=title)
