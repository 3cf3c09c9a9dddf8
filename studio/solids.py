"""Convex solids as vertex clouds: the simulator's only geometry.

Every solid the studio draws is convex, so its silhouette in a view is the convex hull of its
projected vertices (a perspective projection maps the convex hull of points in front of the
camera onto the convex hull of their images). A solid is therefore just a vertex cloud per frame:

- :func:`sphere_hull`: the convex hull of a few spheres (one sphere, a capsule, a tapered limb,
  a hand or a hanging sleeve),
- :func:`ellipsoid`: an oriented ellipsoid (the chest),
- :func:`frustum`: the convex hull of two circles (a skirt, a robe).

The sphere template is a trimesh icosphere whose vertices are pushed out so that its surface area
equals the sphere's: by Cauchy's formula the mean silhouette area over all view directions is then
exact, where the inscribed polyhedron's would be too small. Single spheres and ellipsoids use the
162-vertex template (``subdivisions=2``); the many-sphere limbs use the coarser 42-vertex one
(``subdivisions=1``), where a hull of few points keeps rendering fast.

A :class:`Solids` packs the solids of a body for a batch of frames into one array, so that the
renderer projects all vertices of all solids through each camera in one vectorised call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import trimesh

__all__ = ["Solids", "pack", "sphere_hull", "ellipsoid", "frustum", "unit_sphere"]

_RING_POINTS = 32  # vertices per circle of a frustum


@cache
def unit_sphere(subdivisions: int = 2) -> np.ndarray:
    """(V, 3) float64 icosphere vertices, scaled so the polyhedron's area is ``4 pi``.

    ``V`` = 42, 162, 642 for ``subdivisions`` = 1, 2, 3.
    """
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    scale = np.sqrt(4.0 * np.pi / mesh.area)  # Cauchy: mean projected area = surface area / 4
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    vertices.flags.writeable = False
    return vertices


@cache
def _unit_circle() -> np.ndarray:
    """(32, 2) regular polygon with the area of the unit circle."""
    angles = np.arange(_RING_POINTS) * (2.0 * np.pi / _RING_POINTS)
    n = _RING_POINTS
    scale = np.sqrt(2.0 * np.pi / (n * np.sin(2.0 * np.pi / n)))
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * scale
    circle.flags.writeable = False
    return circle


@dataclass(frozen=True, slots=True)
class Solids:
    """The convex solids of a scene for a batch of frames.

    Parameters
    ----------
    vertices : (n_frames, n_vertices, 3) float64
        World coordinates (metres) of every solid's vertices, solid after solid.
    offsets : (n_solids + 1,) int64
        Solid ``k`` owns ``vertices[:, offsets[k]:offsets[k + 1]]``.
    names : tuple of str
        One name per solid (for debugging and tests).
    """

    vertices: np.ndarray
    offsets: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.vertices.ndim != 3 or self.vertices.shape[-1] != 3:
            raise ValueError(
                f"Solids.vertices must have shape (n_frames, n_vertices, 3), "
                f"got {self.vertices.shape}"
            )
        if self.offsets.ndim != 1 or len(self.offsets) != len(self.names) + 1:
            raise ValueError("Solids.offsets must have one entry per solid plus one")
        if self.offsets[0] != 0 or self.offsets[-1] != self.vertices.shape[1]:
            raise ValueError("Solids.offsets must run from 0 to n_vertices")

    @property
    def n_frames(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_solids(self) -> int:
        return len(self.names)

    def frames(self, start: int, stop: int) -> Solids:
        """The same solids for frames ``start:stop``."""
        return Solids(self.vertices[start:stop], self.offsets, self.names)


def pack(parts: Sequence[tuple[str, np.ndarray]]) -> Solids:
    """Concatenate named vertex clouds ``(n_frames, m_k, 3)`` into one :class:`Solids`."""
    if not parts:
        raise ValueError("a scene needs at least one solid")
    names = tuple(name for name, _ in parts)
    sizes = [v.shape[1] for _, v in parts]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    vertices = np.concatenate([np.asarray(v, dtype=np.float64) for _, v in parts], axis=1)
    return Solids(vertices, offsets, names)


def sphere_hull(centres: np.ndarray, radii, *, subdivisions: int = 2) -> np.ndarray:
    """Vertices of the convex hull of ``k`` spheres, for each frame.

    Parameters
    ----------
    centres : (n_frames, k, 3) float
        Sphere centres (metres).
    radii : (k,) or (n_frames, k) float
        Sphere radii (metres).
    subdivisions : int
        Icosphere template: 2 (162 vertices per sphere) or 1 (42, coarser but faster).

    Returns
    -------
    (n_frames, k * V, 3) float64
    """
    centres = np.asarray(centres, dtype=np.float64)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), centres.shape[:2])
    unit = unit_sphere(subdivisions)
    verts = centres[:, :, None, :] + radii[:, :, None, None] * unit[None, None]
    return verts.reshape(centres.shape[0], -1, 3)


def ellipsoid(centre: np.ndarray, axes: np.ndarray, radii) -> np.ndarray:
    """Vertices of an oriented ellipsoid, for each frame.

    Parameters
    ----------
    centre : (n_frames, 3) float
    axes : (n_frames, 3, 3) float
        Columns are the ellipsoid's unit axes in world coordinates.
    radii : (3,) float
        Semi-axis lengths along those columns (metres).

    Returns
    -------
    (n_frames, 162, 3) float64
    """
    local = unit_sphere() * np.asarray(radii, dtype=np.float64)  # (V, 3)
    return np.asarray(centre)[:, None, :] + np.einsum("nij,vj->nvi", axes, local)


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(n, 3)`` spanning the plane orthogonal to each normal ``(n, 3)``."""
    normal = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    helper = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return u, np.cross(normal, u)


def frustum(
    c0: np.ndarray, n0: np.ndarray, r0, c1: np.ndarray, n1: np.ndarray, r1
) -> np.ndarray:
    """Vertices of the convex hull of two circles, for each frame.

    Parameters
    ----------
    c0, c1 : (n_frames, 3) float
        Circle centres.
    n0, n1 : (n_frames, 3) float
        Circle normals (need not be unit length).
    r0, r1 : float or (n_frames,) float
        Circle radii.

    Returns
    -------
    (n_frames, 64, 3) float64
    """
    circle = _unit_circle()
    rings = []
    for c, n, r in ((c0, n0, r0), (c1, n1, r1)):
        u, v = _plane_basis(np.asarray(n, dtype=np.float64))
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (len(c),))[:, None, None]
        ring = circle[None, :, 0:1] * u[:, None, :] + circle[None, :, 1:2] * v[:, None, :]
        rings.append(np.asarray(c, dtype=np.float64)[:, None, :] + r * ring)
    return np.concatenate(rings, axis=1)
