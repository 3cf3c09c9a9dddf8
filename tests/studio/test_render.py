"""Silhouette rendering: analytic sphere areas, pixel-centre coverage, cameras, clipping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carve.cameras import look_at, project
from studio.render import render_silhouettes
from studio.solids import Solids, pack, sphere_hull, unit_sphere

AREA_RTOL = 0.02  # the brief's bound on a rendered sphere's area


def sphere_image_area(camera, centre, radius) -> float:
    """Analytic area (pixels^2) of a sphere's perspective image, worked out by hand.

    The rays tangent to the sphere form a circular cone with half-angle ``alpha``
    (``sin alpha = r / D``) about the direction to the centre, at angle ``theta`` from the optical
    axis. Cut by the image plane z = f, the cone gives an ellipse with semi-axes
    ``a = f sin(alpha) cos(alpha) / (cos^2 theta - sin^2 alpha)`` (radial) and
    ``b = f sin(alpha) / sqrt(cos^2 theta - sin^2 alpha)``; area ``pi a b``.
    Valid for square pixels (fx = fy = f), no skew.
    """
    c = camera.R @ np.asarray(centre, float) + camera.t
    distance = np.linalg.norm(c)
    sin_a = radius / distance
    cos_a = np.sqrt(1.0 - sin_a**2)
    cos_t = c[2] / distance
    denom = cos_t**2 - sin_a**2
    f = camera.K[0, 0]
    a = f * sin_a * cos_a / denom
    b = f * sin_a / np.sqrt(denom)
    return float(np.pi * a * b)


def _sphere(centre, radius) -> Solids:
    return pack([("sphere", sphere_hull(np.asarray(centre, float)[None, None], [radius]))])


def test_closed_form_matches_the_conic_of_the_cone():
    # Cross-check of the hand formula: the conic x^T (c c^T - cos^2(alpha) |c|^2 I) x = 0 mapped
    # to pixels, whose ellipse area is pi |det M| / det(M_2x2)^(3/2).
    cam = look_at("c", eye=[0.3, -4.0, 1.5], target=[0.0, 0.0, 1.0], focal=700.0,
                  width=640, height=480)
    centre, r = np.array([1.1, 0.4, 1.7]), 0.2
    c = cam.R @ centre + cam.t
    conic = np.outer(c, c) - (c @ c - r * r) * np.eye(3)
    kinv = np.linalg.inv(cam.K)
    m = kinv.T @ conic @ kinv
    area = np.pi * abs(np.linalg.det(m)) / np.linalg.det(m[:2, :2]) ** 1.5
    assert sphere_image_area(cam, centre, r) == pytest.approx(area, rel=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    azimuth=st.floats(0.0, 2.0 * np.pi),
    offset=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.35, 0.35)),
    radius=st.floats(0.12, 0.3),
)
def test_sphere_area_matches_its_analytic_image(azimuth, offset, radius):
    # Off-axis too: the sphere sits anywhere in the middle of a 400 x 300 view, 20-55 pixels in
    # radius (smaller discs have pixel-count errors of a few % whatever the renderer).
    eye = [3.0 * np.cos(azimuth), 3.0 * np.sin(azimuth), 2.5]
    cam = look_at("c", eye=eye, target=[0.0, 0.0, 1.0], focal=600.0, width=400, height=300)
    centre = np.array([0.0, 0.0, 1.0]) + np.array(offset)
    mask = render_silhouettes([cam], _sphere(centre, radius))[0, 0]
    expected = sphere_image_area(cam, centre, radius)
    assert mask.sum() == pytest.approx(expected, rel=AREA_RTOL)
    # The analytic ellipse must be wholly inside the image for the comparison to hold.
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def _centres_inside(polygon: np.ndarray, height: int, width: int) -> np.ndarray:
    """Slow reference: pixel centres strictly inside a convex polygon (either orientation)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    sides = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        sides.append((b[0] - a[0]) * (yy - a[1]) - (b[1] - a[1]) * (xx - a[0]))
    sides = np.array(sides)
    return np.all(sides > 0, axis=0) | np.all(sides < 0, axis=0)


def test_rasterized_hull_is_exactly_the_pixel_centres_inside(global_random_seed):
    # A flat solid (a planar point cloud facing the camera) renders as the pixel centres inside
    # the hull of its projection: compared with a slow point-in-polygon reference, pixel by
    # pixel, including polygons that run off the image.
    rng = np.random.default_rng(global_random_seed)
    cam = look_at("c", eye=[0.0, -3.0, 0.0], target=[0.0, 0.0, 0.0], focal=200.0,
                  width=160, height=120)
    for _ in range(6):
        pts = np.zeros((int(rng.integers(3, 15)), 3))
        pts[:, 0] = rng.uniform(-1.4, 1.4, len(pts))
        pts[:, 2] = rng.uniform(-1.0, 1.0, len(pts))
        mask = render_silhouettes([cam], pack([("flat", pts[None])]))[0, 0]
        px, _ = project(cam, pts)
        hull = cv2.convexHull(px.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        ref = _centres_inside(hull, 120, 160)
        wrong = np.argwhere(mask != ref)
        # Only a centre on the outline itself (to float precision) may go either way.
        for y, x in wrong:
            d = cv2.pointPolygonTest(hull.astype(np.float32), (float(x), float(y)), True)
            assert abs(d) < 1e-3


def test_overlapping_solids_and_frames_do_not_interfere():
    # Two overlapping spheres are their union; each frame of a batch renders as if alone.
    cam = look_at("c", eye=[0.0, -3.0, 1.0], target=[0.0, 0.0, 1.0], focal=200.0,
                  width=160, height=120)
    a = sphere_hull(np.array([[[0.0, 0.0, 1.0]], [[0.3, 0.0, 1.2]]]), [0.2])
    b = sphere_hull(np.array([[[0.15, 0.0, 1.0]], [[-0.4, 0.0, 0.8]]]), [0.25])
    both = render_silhouettes([cam], pack([("a", a), ("b", b)]))[:, 0]
    for f in range(2):
        alone_a = render_silhouettes([cam], pack([("a", a[f:f + 1])]))[0, 0]
        alone_b = render_silhouettes([cam], pack([("b", b[f:f + 1])]))[0, 0]
        np.testing.assert_array_equal(both[f], alone_a | alone_b)


def test_each_camera_draws_its_own_view_and_smaller_images_are_padded():
    big = look_at("big", eye=[0.0, -3.0, 1.0], target=[0.0, 0.0, 1.0], focal=200.0,
                  width=160, height=120)
    small = look_at("small", eye=[3.0, 0.0, 1.0], target=[0.0, 0.0, 1.0], focal=180.0,
                    width=80, height=60)
    masks = render_silhouettes([big, small], _sphere([0.0, 0.0, 1.0], 0.2))
    assert masks.shape == (1, 2, 120, 160) and masks.dtype == bool
    assert not masks[0, 1, 60:].any() and not masks[0, 1, :, 80:].any()
    for view, cam in enumerate((big, small)):
        ys, xs = np.nonzero(masks[0, view])
        centre = (cam.width / 2.0, cam.height / 2.0)  # the sphere is on both optical axes
        assert abs(xs.mean() - centre[0]) < 0.5 and abs(ys.mean() - centre[1]) < 0.5
        # 12-20 pixel discs: the pixel count may be off by half a pixel along the outline.
        area = sphere_image_area(cam, [0.0, 0.0, 1.0], 0.2)
        assert abs(masks[0, view].sum() - area) < 0.5 * 2.0 * np.sqrt(np.pi * area)


def test_vertices_behind_the_camera_are_not_drawn():
    cam = look_at("c", eye=[0.0, -3.0, 1.0], target=[0.0, 0.0, 1.0], focal=200.0,
                  width=160, height=120)
    behind = _sphere([0.0, -5.0, 1.0], 0.3)  # 2 m behind the camera
    assert not render_silhouettes([cam], behind).any()
    # A capsule from in front of the camera to behind it draws only its front part: the mask
    # is the hull of the vertices in front, nothing wraps around from behind.
    capsule = pack([("c", sphere_hull(np.array([[[0.0, 0.0, 1.0], [0.0, -6.0, 1.0]]]),
                                      [0.1, 0.1]))])
    mask = render_silhouettes([cam], capsule)[0, 0]
    assert mask.any() and mask.sum() < mask.size


def test_template_mean_silhouette_is_the_spheres(global_random_seed):
    # Cauchy's formula: the area-matched icosphere's mean orthographic shadow is pi.
    rng = np.random.default_rng(global_random_seed)
    for subdivisions, tol in ((1, 0.012), (2, 0.003)):
        unit = unit_sphere(subdivisions)
        areas = []
        for _ in range(50):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            shadow = (unit @ q)[:, :2].astype(np.float32)
            areas.append(cv2.contourArea(cv2.convexHull(shadow)))
        areas = np.array(areas) / np.pi
        assert np.all(np.abs(areas - 1.0) < tol)
