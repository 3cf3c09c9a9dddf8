"""Seeded silhouette and calibration noise.

A :class:`NoiseLevel` combines what goes wrong in a real studio:

- the segmentation boundary is off by a pixel or a few: each mask is eroded or dilated with a
  random elliptical kernel (cv2 morphology),
- spurious foreground blobs (shadows, reflections) appear anywhere in the image,
- holes open inside the body (foreground that matched the background),
- the published calibration is slightly wrong: each camera is rendered with its true pose but
  written with a jittered rotation, position and focal length.

Everything is drawn from an explicit ``rng: np.random.Generator``; the simulator seeds one per
frame and one for the calibration from the user's seed, so the same seed gives the same capture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from carve.cameras import Camera

__all__ = ["NoiseLevel", "NOISE_LEVELS", "get_noise", "corrupt_masks", "jitter_cameras"]


@dataclass(frozen=True, slots=True)
class NoiseLevel:
    """How much of each kind of noise to add.

    Parameters
    ----------
    name : str
    max_morph : int
        Boundary noise: each view is eroded or dilated by a radius drawn from
        ``0 .. max_morph`` pixels.
    max_blobs : int
        Up to this many spurious ellipses per view (uniform count ``0 .. max_blobs``).
    blob_radius : (float, float)
        Semi-axis range of the blobs (pixels).
    max_holes : int
        Up to this many holes per view, centred on foreground pixels.
    hole_radius : (float, float)
        Semi-axis range of the holes (pixels).
    rotation_deg : float
        Standard deviation of the published cameras' rotation error (degrees, about a random
        axis).
    translation_m : float
        Standard deviation of the published camera centres' error per axis (metres).
    focal_rel : float
        Standard deviation of the published focal length's relative error.
    """

    name: str
    max_morph: int = 0
    max_blobs: int = 0
    blob_radius: tuple[float, float] = (0.0, 0.0)
    max_holes: int = 0
    hole_radius: tuple[float, float] = (0.0, 0.0)
    rotation_deg: float = 0.0
    translation_m: float = 0.0
    focal_rel: float = 0.0

    @property
    def is_clean(self) -> bool:
        return self.name == "none"

    @property
    def touches_masks(self) -> bool:
        return self.max_morph > 0 or self.max_blobs > 0 or self.max_holes > 0

    @property
    def touches_calibration(self) -> bool:
        return self.rotation_deg > 0 or self.translation_m > 0 or self.focal_rel > 0


NOISE_LEVELS: dict[str, NoiseLevel] = {
    n.name: n
    for n in (
        NoiseLevel("none"),
        NoiseLevel("low", 1, 1, (3.0, 8.0), 1, (2.0, 5.0), 0.1, 0.002, 0.002),
        NoiseLevel("medium", 2, 3, (4.0, 15.0), 3, (3.0, 8.0), 0.25, 0.005, 0.005),
        NoiseLevel("high", 4, 6, (5.0, 25.0), 6, (4.0, 12.0), 0.5, 0.01, 0.01),
    )
}


def get_noise(name: str | NoiseLevel) -> NoiseLevel:
    """The noise level called ``name`` (or ``name`` itself when it is a :class:`NoiseLevel`)."""
    if isinstance(name, NoiseLevel):
        return name
    try:
        return NOISE_LEVELS[name]
    except KeyError:
        raise ValueError(
            f"unknown noise level {name!r}; choose one of {', '.join(NOISE_LEVELS)}"
        ) from None


def _ellipse(image: np.ndarray, centre, radii, angle: float, value: int) -> None:
    cv2.ellipse(image, (int(centre[0]), int(centre[1])), (int(radii[0]), int(radii[1])),
                float(angle), 0.0, 360.0, value, thickness=-1, lineType=cv2.LINE_8)


def _foreground_pixel(mask: np.ndarray, box, rng: np.random.Generator, tries: int = 64):
    """A random foreground pixel ``(x, y)`` (rejection sampling in the bounding box), or None.

    Cheaper than listing every foreground pixel of a megapixel mask for a few holes.
    """
    x0, y0, w, h = box
    if w == 0 or h == 0:
        return None
    xs = x0 + rng.integers(0, w, size=tries)
    ys = y0 + rng.integers(0, h, size=tries)
    hits = np.flatnonzero(mask[ys, xs])
    return None if len(hits) == 0 else (int(xs[hits[0]]), int(ys[hits[0]]))


def corrupt_masks(
    silhouettes: np.ndarray, level: str | NoiseLevel, rng: np.random.Generator
) -> np.ndarray:
    """Add boundary noise, spurious blobs and holes to one frame's silhouettes.

    Parameters
    ----------
    silhouettes : (n_views, height, width) bool
        Clean masks (not modified).
    level : str or NoiseLevel
    rng : np.random.Generator
        Source of every random choice (draws the same numbers for the same masks).

    Returns
    -------
    (n_views, height, width) bool
        A new array (the input itself when the level leaves masks alone).
    """
    level = get_noise(level)
    silhouettes = np.asarray(silhouettes, dtype=bool)
    if silhouettes.ndim != 3:
        raise ValueError(
            f"silhouettes must have shape (n_views, height, width), got {silhouettes.shape}"
        )
    if not level.touches_masks:
        return silhouettes
    out = np.empty_like(silhouettes)
    n_views, height, width = silhouettes.shape
    for v in range(n_views):
        mask = silhouettes[v].astype(np.uint8)
        radius = int(rng.integers(0, level.max_morph + 1))
        if radius > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
            op = cv2.erode if rng.random() < 0.5 else cv2.dilate
            mask = op(mask, kernel)
        # Holes open in the (noisy) body, before the blobs are added.
        x0, y0, w, h = cv2.boundingRect(mask)
        for _ in range(int(rng.integers(0, level.max_holes + 1))):
            radii = rng.uniform(*level.hole_radius, size=2)
            angle = rng.uniform(0.0, 180.0)
            centre = _foreground_pixel(mask, (x0, y0, w, h), rng)
            if centre is not None:
                _ellipse(mask, centre, radii, angle, 0)
        for _ in range(int(rng.integers(0, level.max_blobs + 1))):
            centre = rng.uniform([0.0, 0.0], [width, height])
            radii = rng.uniform(*level.blob_radius, size=2)
            _ellipse(mask, centre, radii, rng.uniform(0.0, 180.0), 1)
        out[v] = mask.astype(bool)
    return out


def _small_rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    rvec = rng.normal(0.0, sigma_rad, size=3)
    return cv2.Rodrigues(rvec)[0]


def jitter_cameras(
    cameras: Sequence[Camera], level: str | NoiseLevel, rng: np.random.Generator
) -> tuple[Camera, ...]:
    """The calibration a studio would publish: each camera's pose and focal slightly off.

    Parameters
    ----------
    cameras : sequence of Camera
        True cameras (the ones the silhouettes are rendered with).
    level : str or NoiseLevel
    rng : np.random.Generator

    Returns
    -------
    tuple of Camera
        Same names and image sizes; ``cameras`` unchanged when the level has no calibration
        noise.
    """
    level = get_noise(level)
    if not level.touches_calibration:
        return tuple(cameras)
    out = []
    for camera in cameras:
        # Each component is a rotation of sigma_rad / sqrt(3) so the total has the given sigma.
        dR = _small_rotation(rng, np.deg2rad(level.rotation_deg) / np.sqrt(3.0))  # noqa: N806
        R = dR @ camera.R  # noqa: N806
        centre = camera.center + rng.normal(0.0, level.translation_m, size=3)
        f = 1.0 + rng.normal(0.0, level.focal_rel)
        K = camera.K.copy()  # noqa: N806
        K[0, 0] *= f
        K[1, 1] *= f
        out.append(camera.replace(K=K, R=R, t=-R @ centre))
    return tuple(out)
