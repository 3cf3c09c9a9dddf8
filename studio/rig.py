"""The studio's camera ring: 8 roof-mounted cameras around the capture volume, tilted down.

The ring is centred on the motion (the median root position on the floor by default), mounted at
``mount_height`` metres, far enough out that every camera stays ``clearance`` metres outside the
volume the body sweeps, and every camera looks at the body's middle height. All cameras share one
focal length: the largest for which every given point lands inside every image with a
``margin`` (a fraction of the half-width/half-height) to spare.

Examples
--------
>>> import numpy as np
>>> points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.8], [0.5, 0.3, 1.0]])
>>> cams = camera_ring(points)
>>> len(cams), cams[0].width, cams[0].height
(8, 1024, 768)
"""

from __future__ import annotations

import numpy as np

from carve.cameras import Camera, look_at, world_to_camera

__all__ = ["camera_ring", "normalized_extent", "extreme_points"]

_MIN_DEPTH = 0.3  # metres: every point must be at least this far in front of every camera


def _ring_cameras(center, radius, mount_height, target_z, n_cameras, width, height, focal):
    cams = []
    for k in range(n_cameras):
        angle = 2.0 * np.pi * k / n_cameras
        eye = [center[0] + radius * np.cos(angle), center[1] + radius * np.sin(angle),
               mount_height]
        cams.append(look_at(f"cam{k}", eye=eye, target=[center[0], center[1], target_z],
                            focal=focal, width=width, height=height))
    return tuple(cams)


def normalized_extent(camera: Camera, points: np.ndarray) -> tuple[float, float]:
    """Largest ``|x/z|`` and ``|y/z|`` of ``points (n, 3)`` in a camera's normalised image.

    Raises
    ------
    ValueError
        If a point is closer than 0.3 m to the camera's image plane or behind it.
    """
    cam = world_to_camera(camera, points)
    if np.min(cam[:, 2]) < _MIN_DEPTH:
        raise ValueError(
            f"camera {camera.name!r}: the body comes within {_MIN_DEPTH} m of the camera; "
            "use a larger ring radius"
        )
    xy = np.abs(cam[:, :2] / cam[:, 2:3])
    return float(xy[:, 0].max()), float(xy[:, 1].max())


def extreme_points(cameras: tuple[Camera, ...], points: np.ndarray) -> np.ndarray:
    """The points ``(m, 3)`` that reach furthest out in each camera's image (4 per camera).

    Fitting a ring's focal length to these gives the same result as fitting it to all ``points``
    when the ring has the same placement, so a long motion can be reduced chunk by chunk.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    picks = []
    for camera in cameras:
        cam = world_to_camera(camera, points)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = cam[:, :2] / cam[:, 2:3]
        xy = np.nan_to_num(xy, nan=0.0, posinf=1e9, neginf=-1e9)
        depth_index = int(np.argmin(cam[:, 2]))
        picks += [int(np.argmax(xy[:, 0])), int(np.argmin(xy[:, 0])),
                  int(np.argmax(xy[:, 1])), int(np.argmin(xy[:, 1])), depth_index]
    return points[np.unique(picks)]


def camera_ring(
    points: np.ndarray,
    *,
    n_cameras: int = 8,
    width: int = 1024,
    height: int = 768,
    mount_height: float = 2.8,
    center: tuple[float, float] | None = None,
    radius: float | None = None,
    target_z: float | None = None,
    clearance: float = 1.8,
    min_radius: float = 3.5,
    margin: float = 0.06,
) -> tuple[Camera, ...]:
    """A ring of cameras that keeps ``points`` in every view.

    Parameters
    ----------
    points : (n, 3) float
        World points (metres) that must be visible (the body's vertices over the whole motion, or
        the :func:`extreme_points` of them).
    n_cameras : int
        Cameras ``cam0 ... cam{n-1}``, evenly spaced counter-clockwise from +x.
    width, height : int
        Image size in pixels.
    mount_height : float
        Camera height above the floor (metres).
    center : (2,) float, optional
        Ring centre on the floor; default the median xy of ``points``.
    radius : float, optional
        Ring radius; default ``max(min_radius, furthest point from the centre + clearance)``.
    target_z : float, optional
        Height every camera looks at; default the middle of the points' height range.
    margin : float
        Fraction of the half-image kept free around the outermost point.

    Returns
    -------
    tuple of Camera
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0 or not np.all(np.isfinite(points)):
        raise ValueError("camera_ring needs finite points to keep in view")
    if n_cameras < 1:
        raise ValueError(f"n_cameras must be positive, got {n_cameras}")
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin must be in [0, 0.5), got {margin}")
    if center is None:
        center = tuple(np.median(points[:, :2], axis=0))
    center = np.asarray(center, dtype=np.float64)
    if radius is None:
        reach = float(np.max(np.linalg.norm(points[:, :2] - center, axis=1)))
        radius = max(min_radius, reach + clearance)
    if target_z is None:
        target_z = 0.5 * float(points[:, 2].min() + points[:, 2].max())
    cams = _ring_cameras(center, radius, mount_height, target_z, n_cameras, width, height, 1.0)
    focal = np.inf
    for camera in cams:
        ex, ey = normalized_extent(camera, points)
        if max(ex, ey) < 1e-6:
            raise ValueError(
                f"camera {camera.name!r}: the points have no extent in view; give the body's "
                "vertices, not a single point"
            )
        fx = (1.0 - margin) * (width / 2.0) / max(ex, 1e-12)
        fy = (1.0 - margin) * (height / 2.0) / max(ey, 1e-12)
        focal = min(focal, fx, fy)
    return _ring_cameras(center, radius, mount_height, target_z, n_cameras, width, height,
                         float(focal))
