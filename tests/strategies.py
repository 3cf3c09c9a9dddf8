"""Shared hypothesis strategies for geometry tests.

``from tests.strategies import cameras, camera_and_points, ...``

- :func:`cameras`: a random :class:`carve.cameras.Camera` 1.5-8 m from the origin region,
  looking at a target within 0.5 m of ``(0, 0, 1)``, with random focal length, principal point,
  skew and image size, optionally with mild OpenCV distortion.
- :func:`points_in_front`: world points inside a camera's view (drawn in the camera frame, so
  they are in front of it by construction) at depths 0.3-20 m.
- :func:`camera_and_points`: both at once (the usual need).
- :func:`rotations`: uniformly random rotation matrices (from unit quaternions).

All drawing is plain numpy on hypothesis-chosen floats; nothing here calls the projection code
under test.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from carve.cameras import Camera

__all__ = [
    "finite",
    "unit_vectors",
    "rotations",
    "distortions",
    "cameras",
    "points_in_front",
    "camera_and_points",
]


def finite(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Finite floats in ``[lo, hi]``."""
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def unit_vectors(draw) -> np.ndarray:
    """(3,) unit vector, roughly uniform on the sphere."""
    v = np.array([draw(finite(-1.0, 1.0)) for _ in range(3)])
    n = np.linalg.norm(v)
    if n < 1e-3:
        v, n = np.array([0.0, 0.0, 1.0]), 1.0
    return v / n


@st.composite
def rotations(draw) -> np.ndarray:
    """(3, 3) rotation matrix (det +1) from a random unit quaternion."""
    q = np.array([draw(finite(-1.0, 1.0)) for _ in range(4)])
    n = np.linalg.norm(q)
    if n < 1e-3:
        q, n = np.array([1.0, 0.0, 0.0, 0.0]), 1.0
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@st.composite
def distortions(draw) -> np.ndarray:
    """(5,) mild OpenCV distortion ``[k1, k2, p1, p2, k3]`` (invertible over the image)."""
    k1 = draw(finite(0.01, 0.2)) * draw(st.sampled_from([-1.0, 1.0]))  # never all zero
    return np.array([
        k1,
        draw(finite(-0.05, 0.05)),
        draw(finite(-0.005, 0.005)),
        draw(finite(-0.005, 0.005)),
        draw(finite(-0.01, 0.01)),
    ])


def _look_at_rotation(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera rotation with z toward the target and y pointing down (-world z)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: any x orthogonal to z
        x = np.cross(z, [1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


@st.composite
def cameras(draw, *, distortion: bool | None = None, skew: bool | None = None,
            name: str = "cam") -> Camera:
    """A random camera looking at the origin region.

    Parameters
    ----------
    distortion : bool or None
        True: always distorted; False: never; None: either.
    skew : bool or None
        True: ``K[0, 1]`` in +-[0.1, 2] px; False: zero (as OpenCV's own functions assume);
        None: either (possibly zero).
    """
    direction = draw(unit_vectors())
    eye = direction * draw(finite(1.5, 8.0)) + np.array([0.0, 0.0, 1.0])
    target = np.array([draw(finite(-0.5, 0.5)), draw(finite(-0.5, 0.5)),
                       draw(finite(0.5, 1.5))])
    R = _look_at_rotation(eye, target)  # noqa: N806
    width = draw(st.integers(32, 2048))
    height = draw(st.integers(32, 2048))
    f = draw(finite(0.5, 2.0)) * max(width, height)
    aspect = draw(finite(0.9, 1.1))
    if skew is None:
        s = draw(finite(-2.0, 2.0))
    elif skew:
        s = draw(finite(0.1, 2.0)) * draw(st.sampled_from([-1.0, 1.0]))
    else:
        s = 0.0
    K = np.array([  # noqa: N806
        [f, s, width / 2 + draw(finite(-0.1, 0.1)) * width],
        [0.0, f * aspect, height / 2 + draw(finite(-0.1, 0.1)) * height],
        [0.0, 0.0, 1.0],
    ])
    use_dist = draw(st.booleans()) if distortion is None else distortion
    dist = draw(distortions()) if use_dist else np.zeros(5)
    return Camera(name=name, K=K, R=R, t=-R @ eye, width=width, height=height, dist=dist)


@st.composite
def points_in_front(draw, camera: Camera, *, n: int | None = None,
                    max_normalized: float = 0.6) -> np.ndarray:
    """(n, 3) world points in front of ``camera``.

    Drawn in camera coordinates: normalised ``(x/z, y/z)`` within ``max_normalized`` of the
    optical axis (inside a typical field of view, where mild distortion is invertible) and depth
    0.3-20 m, then mapped to the world with ``X = R^T (x_cam - t)``.
    """
    n = draw(st.integers(1, 8)) if n is None else n
    m = max_normalized
    xy = np.array([[draw(finite(-m, m)), draw(finite(-m, m))] for _ in range(n)])
    z = np.array([draw(finite(0.3, 20.0)) for _ in range(n)])
    cam = np.column_stack([xy * z[:, None], z])
    return (cam - camera.t) @ camera.R


@st.composite
def camera_and_points(draw, *, distortion: bool | None = None, skew: bool | None = None,
                      n: int | None = None) -> tuple[Camera, np.ndarray]:
    """``(camera, (n, 3) world points in front of it)``."""
    camera = draw(cameras(distortion=distortion, skew=skew))
    return camera, draw(points_in_front(camera, n=n))
