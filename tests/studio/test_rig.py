"""The camera ring: placement, tilt, and a focal that keeps everything in view."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from carve.cameras import project
from studio.rig import camera_ring, extreme_points


def test_ring_is_eight_roof_cameras_looking_at_the_body():
    points = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 1.8], [-0.4, 0.5, 1.0]])
    cams = camera_ring(points, mount_height=2.8)
    assert [c.name for c in cams] == [f"cam{k}" for k in range(8)]
    assert all((c.width, c.height) == (1024, 768) for c in cams)
    centre = np.median(points[:, :2], axis=0)
    target = np.array([*centre, 0.9])
    for cam in cams:
        eye = cam.center
        assert eye[2] == pytest.approx(2.8)
        assert np.linalg.norm(eye[:2] - centre) == pytest.approx(3.5)  # the minimum radius
        px, depth = project(cam, target[None])
        np.testing.assert_allclose(px[0], [512.0, 384.0], atol=1e-6)  # aimed at mid-height
        assert cam.R[2] @ np.array([0.0, 0.0, 1.0]) < 0  # tilted down
    azimuths = np.sort(np.arctan2(*[np.array([c.center[i] - centre[i] for c in cams])
                                    for i in (1, 0)]))
    np.testing.assert_allclose(np.diff(azimuths), 2 * np.pi / 8, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(points=arrays(np.float64, (8, 3), elements=st.floats(-1.0, 1.0)),
       margin=st.floats(0.0, 0.2))
def test_focal_keeps_every_point_inside_every_view_with_the_margin(points, margin):
    # A standing body's feet and head plus anything within 1.5 m of it.
    points = np.vstack([points * [1.5, 1.5, 1.0] + [0.0, 0.0, 1.0], [[0, 0, 0], [0, 0, 1.8]]])
    cams = camera_ring(points, margin=margin, width=320, height=240)
    worst = 0.0
    for cam in cams:
        px, depth = project(cam, points)
        assert np.all(depth > 0.3)
        off = np.abs(px - [160.0, 120.0]) / [160.0, 120.0]  # 0 centre, 1 image edge
        assert np.all(off <= 1.0 - margin + 1e-9)
        worst = max(worst, off.max())
    assert worst == pytest.approx(1.0 - margin, abs=1e-9)  # and no smaller focal is used


def test_extreme_points_give_the_same_ring(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    points = rng.normal(size=(500, 3)) * [0.5, 0.5, 0.4] + [0.2, 0.1, 0.9]
    kw = dict(center=(0.2, 0.1), radius=4.0, target_z=0.9)
    full = camera_ring(points, **kw)
    reduced = camera_ring(extreme_points(full, points), **kw)
    for a, b in zip(full, reduced, strict=True):
        np.testing.assert_allclose(a.K, b.K, rtol=1e-12)


def test_ring_rejects_points_at_a_camera_or_without_extent():
    with pytest.raises(ValueError, match="larger ring radius"):
        camera_ring(np.array([[0.0, 0.0, 1.0], [3.9, 0.0, 2.8]]), center=(0.0, 0.0), radius=4.0)
    with pytest.raises(ValueError, match="no extent"):
        camera_ring(np.array([[0.0, 0.0, 1.0]]))
