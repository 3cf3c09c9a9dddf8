"""Calibrated pinhole cameras in the OpenCV convention.

A world point ``X`` (metres, z up) maps to camera coordinates ``x_cam = R @ X + t`` (x right,
y down, z forward), then to normalised image coordinates ``(x/z, y/z)``, through the OpenCV
distortion model ``[k1, k2, p1, p2, k3]`` and finally to pixels with ``K``. Pixel ``(u, v)`` has
``u`` the column (0 = left edge of the first pixel's centre) and ``v`` the row.

This module is the one place where projection math lives: the carving tables, the simulator's
renderer and the capture checks all import it.

Examples
--------
>>> import numpy as np
>>> cam = look_at("cam0", eye=[0.0, -3.0, 1.0], target=[0.0, 0.0, 1.0], focal=1000.0,
...               width=1024, height=768)
>>> pixels, depth = project(cam, np.array([[0.0, 0.0, 1.0]]))
>>> np.round(pixels, 6).tolist(), np.round(depth, 6).tolist()
([[512.0, 384.0]], [3.0])
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "Camera",
    "world_to_camera",
    "camera_to_pixel",
    "project",
    "pixel_to_camera",
    "back_project",
    "from_projection_matrix",
    "look_at",
    "distort_normalized",
]


def _as_matrix(name: str, value, shape: tuple[int, ...], camera: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"camera {camera!r}: {name} must have shape {shape}, got {arr.shape}; "
                         "fix the calibration")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"camera {camera!r}: {name} has non-finite entries; fix the calibration")
    arr = arr.copy()
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True)
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
        Camera name (also the silhouette folder name in a capture).
    K : (3, 3) float64
        Intrinsic matrix.
    R : (3, 3) float64
        World-to-camera rotation (orthonormal, det +1).
    t : (3,) float64
        World-to-camera translation (metres).
    width, height : int
        Image size in pixels.
    dist : (5,) float64
        OpenCV distortion ``[k1, k2, p1, p2, k3]``; zeros for an ideal pinhole.
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "K", _as_matrix("K", self.K, (3, 3), self.name))
        set_(self, "R", _as_matrix("R", self.R, (3, 3), self.name))
        set_(self, "t", _as_matrix("t", np.ravel(self.t), (3,), self.name))
        dist = np.ravel(np.asarray(self.dist, dtype=np.float64))
        if dist.size < 5:  # OpenCV accepts 4 or fewer coefficients; pad with zeros
            dist = np.concatenate([dist, np.zeros(5 - dist.size)])
        set_(self, "dist", _as_matrix("dist", dist, (5,), self.name))
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(
                f"camera {self.name!r}: image size must be positive, got "
                f"{self.width}x{self.height}; give the image size in pixels"
            )
        set_(self, "width", int(self.width))
        set_(self, "height", int(self.height))
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise ValueError(f"camera {self.name!r}: R is not a rotation matrix (R R^T != I or "
                             "det < 0); give an orthonormal R with det +1")
        if abs(self.K[2, 2]) < 1e-12 or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError(f"camera {self.name!r}: K must have positive focal lengths and "
                             "K[2, 2] != 0; fix the intrinsics")

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:  # noqa: N802 - the conventional name
        """(3, 4) projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def replace(self, **changes) -> Camera:
        """A copy with some fields changed."""
        fields = {
            "name": self.name, "K": self.K, "R": self.R, "t": self.t,
            "width": self.width, "height": self.height, "dist": self.dist,
        }
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f"unknown Camera fields: {sorted(unknown)}")
        fields.update(changes)
        return Camera(**fields)


def world_to_camera(camera: Camera, points: np.ndarray) -> np.ndarray:
    """World points ``(..., 3)`` to camera coordinates ``(..., 3)``."""
    points = np.asarray(points, dtype=np.float64)
    # einsum: a (n, 3) @ (3, 3).T matmul takes numpy's slow path on the carving tables.
    return np.einsum("...j,kj->...k", points, camera.R) + camera.t


def distort_normalized(xy: np.ndarray, dist: np.ndarray, xp=np) -> np.ndarray:
    """Apply the OpenCV distortion ``[k1, k2, p1, p2, k3]`` to normalised coordinates.

    Works with numpy or ``jax.numpy`` (pass ``xp``), so the carving kernels can share it.

    Parameters
    ----------
    xy : (..., 2) float
        Normalised image coordinates ``(x/z, y/z)``.
    dist : (5,) float
    """
    k1, k2, p1, p2, k3 = (dist[i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xp.stack([xd, yd], axis=-1)


def camera_to_pixel(camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """Camera coordinates ``(..., 3)`` to pixels ``(..., 2)``, with distortion.

    Points at or behind the camera (z <= 0) give non-finite pixels; callers check the depth.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    z = points_cam[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where(z > 0, points_cam[..., :2] / np.where(z > 0, z, 1.0), np.nan)
    if camera.has_distortion:
        xy = distort_normalized(xy, camera.dist)
    K = camera.K
    u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    v = K[1, 1] * xy[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def project(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points to pixels.

    Parameters
    ----------
    camera : Camera
    points : (..., 3) float
        World points in metres.

    Returns
    -------
    pixels : (..., 2) float64
        ``(u, v)``; NaN for points at or behind the camera.
    depth : (...,) float64
        z in camera coordinates (positive in front of the camera).
    """
    cam = world_to_camera(camera, points)
    return camera_to_pixel(camera, cam), cam[..., 2]


def pixel_to_camera(camera: Camera, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Pixels ``(..., 2)`` at the given camera depth ``(...,)`` to camera coordinates."""
    pixels = np.asarray(pixels, dtype=np.float64)
    shape = pixels.shape[:-1]
    # Invert K by hand: OpenCV's undistortPoints ignores the skew K[0, 1], which
    # camera_to_pixel applies (real calibrations, e.g. the WD2 set, have one).
    K = camera.K
    y = (pixels[..., 1] - K[1, 2]) / K[1, 1]
    x = (pixels[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    xy = np.stack([x, y], axis=-1)
    if camera.has_distortion:
        # Iterative undistortion of the normalised coordinates (identity camera matrix) to
        # numerical precision: the default 5 iterations leave ~1e-4 px. (cv2 5 has no
        # undistortPointsIter; undistortPoints takes the criteria.)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        flat = np.ascontiguousarray(xy.reshape(-1, 1, 2))
        eye = np.eye(3)
        xy = cv2.undistortPoints(flat, eye, camera.dist, None, eye, eye, criteria)
        xy = xy.reshape(*shape, 2)
    depth = np.asarray(depth, dtype=np.float64)
    return np.concatenate([xy * depth[..., None], depth[..., None]], axis=-1)


def back_project(camera: Camera, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Pixels ``(..., 2)`` at camera depth ``(...,)`` back to world points ``(..., 3)``."""
    cam = pixel_to_camera(camera, pixels, depth)
    return (cam - camera.t) @ camera.R


def from_projection_matrix(
    P: np.ndarray, *, name: str, width: int, height: int, dist=None  # noqa: N803
) -> Camera:
    """Decompose a 3x4 projection matrix ``P ~ K [R | t]`` (OpenCV) into a :class:`Camera`.

    The overall scale and sign of ``P`` are free; ``K`` is normalised to ``K[2, 2] = 1`` with
    positive focal lengths and the sign chosen so that points in front of the camera have
    positive depth.
    """
    P = np.asarray(P, dtype=np.float64)  # noqa: N806
    if P.shape != (3, 4):
        raise ValueError(f"camera {name!r}: P must have shape (3, 4), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"camera {name!r}: P has non-finite entries; fix the calibration")
    if np.linalg.det(P[:, :3]) < 0:  # a scale of -1 is the same camera; make det(M) > 0
        P = -P  # noqa: N806
    K, R, c_h = cv2.decomposeProjectionMatrix(P)[:3]
    # OpenCV returns R with det +1 only when the decomposition allows; make K's diagonal positive.
    signs = np.sign(np.diag(K))
    signs[signs == 0] = 1.0
    S = np.diag(signs)  # noqa: N806
    K = K @ S
    R = S @ R
    if np.linalg.det(R) < 0:
        raise ValueError(f"camera {name!r}: P does not describe a right-handed camera")
    K = K / K[2, 2]
    center = (c_h[:3] / c_h[3]).ravel()
    t = -R @ center
    return Camera(name=name, K=K, R=R, t=t, width=width, height=height,
                  dist=np.zeros(5) if dist is None else dist)


def look_at(
    name: str,
    *,
    eye,
    target,
    focal: float,
    width: int,
    height: int,
    up=(0.0, 0.0, 1.0),
    dist=None,
) -> Camera:
    """A camera at ``eye`` looking at ``target``; image rows run along ``-up`` (y down).

    Focal length ``focal`` in pixels, principal point ``(width / 2, height / 2)``, no skew.
    """
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-12:
        raise ValueError(f"camera {name!r}: eye and target coincide")
    z = forward / norm
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"camera {name!r}: viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates
    K = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
    return Camera(name=name, K=K, R=R, t=-R @ eye, width=width, height=height,
                  dist=np.zeros(5) if dist is None else dist)
