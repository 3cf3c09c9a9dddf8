"""carve.cameras: projection, back-projection, P decomposition, look_at, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from carve.cameras import (
    Camera,
    back_project,
    camera_to_pixel,
    distort_normalized,
    from_projection_matrix,
    look_at,
    pixel_to_camera,
    project,
    world_to_camera,
)
from tests.strategies import camera_and_points, cameras, finite, rotations

# Round trips are exact up to float64 rounding of a few matrix products; undistortion iterates to
# 1e-14 in normalised units. 1e-9 m is far below any physical meaning and far above rounding.
ROUND_TRIP_ATOL_M = 1e-9
# Pixels are ~1e3 in magnitude; rounding of K @ x leaves ~1e-12 px.
PIXEL_ATOL = 1e-7
SETTINGS = settings(max_examples=60, deadline=None)


def _camera(**kw) -> Camera:
    base = dict(name="c", K=[[800.0, 0.0, 320.0], [0.0, 810.0, 240.0], [0.0, 0.0, 1.0]],
                R=np.eye(3), t=[0.0, 0.0, 1.0], width=640, height=480)
    base.update(kw)
    return Camera(**base)


def test_projection_worked_by_hand():
    # X = (0.5, -0.2, 4), R = I, t = (0, 0, 1): x_cam = (0.5, -0.2, 5), normalised (0.1, -0.04),
    # u = 800 * 0.1 + 320 = 400, v = 810 * (-0.04) + 240 = 207.6; a skew of 2 adds 2 * -0.04.
    pixels, depth = project(_camera(), np.array([0.5, -0.2, 4.0]))
    np.testing.assert_allclose(pixels, [400.0, 207.6], atol=PIXEL_ATOL)
    np.testing.assert_allclose(depth, 5.0)
    skewed = _camera(K=[[800.0, 2.0, 320.0], [0.0, 810.0, 240.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(project(skewed, [0.5, -0.2, 4.0])[0], [399.92, 207.6],
                               atol=PIXEL_ATOL)


def test_rotation_and_translation_worked_by_hand():
    # R: 90 degrees about the camera's y axis maps world x to camera -z ... take R rows
    # (0,0,-1), (0,1,0), (1,0,0): x_cam = (-Z, Y, X) + t.
    R = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # noqa: N806
    cam = _camera(R=R, t=[0.0, 0.0, 0.0])
    X = np.array([2.0, 0.4, -0.2])  # noqa: N806
    np.testing.assert_allclose(world_to_camera(cam, X), [0.2, 0.4, 2.0])
    np.testing.assert_allclose(cam.center, [0.0, 0.0, 0.0], atol=1e-15)
    pixels, depth = project(cam, X)
    np.testing.assert_allclose(pixels, [800 * 0.1 + 320, 810 * 0.2 + 240], atol=PIXEL_ATOL)
    assert depth == pytest.approx(2.0)


def test_distortion_worked_by_hand():
    # k1 = 0.1 only: r^2 = 0.1^2 + 0.2^2 = 0.05, factor 1.005; (0.1, 0.2) -> (0.1005, 0.201).
    xy = distort_normalized(np.array([0.1, 0.2]), np.array([0.1, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(xy, [0.1005, 0.201], rtol=1e-14)
    # p1 = 0.01 only: dx = 2 p1 x y = 0.0004, dy = p1 (r^2 + 2 y^2) = 0.01 * 0.13 = 0.0013.
    xy = distort_normalized(np.array([0.1, 0.2]), np.array([0.0, 0.0, 0.01, 0.0, 0.0]))
    np.testing.assert_allclose(xy, [0.1004, 0.2013], rtol=1e-14)


@SETTINGS
@given(camera_and_points(distortion=True, skew=False))
def test_distorted_projection_matches_opencv(cam_points):
    camera, points = cam_points  # no skew: OpenCV's projectPoints has none
    expected, _ = cv2.projectPoints(points, cv2.Rodrigues(camera.R)[0], camera.t, camera.K,
                                    camera.dist)
    pixels, _ = project(camera, points)
    np.testing.assert_allclose(pixels, expected[:, 0], atol=1e-6)


@SETTINGS
@given(camera_and_points())
def test_project_then_back_project_at_depth_returns_the_point(cam_points):
    camera, points = cam_points
    pixels, depth = project(camera, points)
    assert np.all(depth > 0)
    np.testing.assert_allclose(back_project(camera, pixels, depth), points,
                               atol=ROUND_TRIP_ATOL_M * max(1.0, float(depth.max())))


@SETTINGS
@given(camera_and_points(distortion=True, skew=True, n=5))
def test_back_project_with_distortion_and_skew(cam_points):
    camera, points = cam_points
    assert camera.has_distortion and camera.K[0, 1] != 0
    pixels, depth = project(camera, points)
    cam = pixel_to_camera(camera, pixels, depth)
    np.testing.assert_allclose(cam, world_to_camera(camera, points), atol=1e-8)
    np.testing.assert_allclose(camera_to_pixel(camera, cam), pixels, atol=1e-6)


def test_back_project_keeps_leading_shape():
    camera = _camera(dist=[0.05, 0.0, 0.0, 0.0, 0.0])
    points = np.array([[[0.1, 0.2, 3.0], [-0.3, 0.1, 2.0]]] * 3)  # (3, 2, 3)
    pixels, depth = project(camera, points)
    assert pixels.shape == (3, 2, 2) and depth.shape == (3, 2)
    np.testing.assert_allclose(back_project(camera, pixels, depth), points, atol=1e-9)
    single = back_project(camera, pixels[0, 0], depth[0, 0])
    assert single.shape == (3,)
    np.testing.assert_allclose(single, points[0, 0], atol=1e-9)


@SETTINGS
@given(cameras(distortion=False), finite(-1e3, 1e3).filter(lambda s: abs(s) > 1e-3))
def test_projection_matrix_decomposes_to_the_camera(camera, scale):
    P = camera.P * scale  # noqa: N806 - P is free up to a non-zero scale, sign included
    back = from_projection_matrix(P, name="x", width=camera.width, height=camera.height)
    np.testing.assert_allclose(back.K, camera.K, rtol=1e-9, atol=1e-9 * camera.K[0, 0])
    np.testing.assert_allclose(back.R, camera.R, atol=1e-9)
    np.testing.assert_allclose(back.t, camera.t, atol=1e-9 * max(1.0, np.abs(camera.t).max()))
    # And the decomposition reproduces P up to that scale.
    np.testing.assert_allclose(back.P * scale, P, rtol=1e-8, atol=1e-8 * np.abs(P).max())


def test_projection_matrix_of_unit_third_row_gives_depth_as_w():
    # The INRIA convention: P's third row has unit norm, so w of P [X 1] is the depth.
    camera = _camera(R=cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0], t=[0.1, -0.2, 3.0])
    P = camera.P / np.linalg.norm(camera.P[2, :3])  # noqa: N806
    X = np.array([0.2, 0.1, 0.5])  # noqa: N806
    w = P[2] @ np.append(X, 1.0)
    back = from_projection_matrix(P, name="x", width=640, height=480)
    pixels, depth = project(back, X)
    assert depth == pytest.approx(w)
    np.testing.assert_allclose(pixels, (P @ np.append(X, 1.0))[:2] / w, atol=PIXEL_ATOL)


def test_projection_matrix_errors():
    with pytest.raises(ValueError, match="shape"):
        from_projection_matrix(np.eye(3), name="c", width=10, height=10)
    P = _camera().P  # noqa: N806
    P[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        from_projection_matrix(P, name="c", width=10, height=10)


@SETTINGS
@given(cameras(), finite(0.1, 50.0))
def test_points_on_the_optical_axis_project_to_the_principal_point(camera, distance):
    point = camera.center + distance * camera.R[2]  # R's third row: the optical axis in world
    pixels, depth = project(camera, point)
    np.testing.assert_allclose(pixels, camera.K[:2, 2], atol=PIXEL_ATOL)
    assert depth == pytest.approx(distance)


@SETTINGS
@given(camera_and_points(), finite(0.05, 20.0))
def test_scaling_a_point_along_its_ray_keeps_its_pixel(cam_points, s):
    camera, points = cam_points
    moved = camera.center + s * (points - camera.center)
    p0, d0 = project(camera, points)
    p1, d1 = project(camera, moved)
    np.testing.assert_allclose(p1, p0, atol=1e-6)
    np.testing.assert_allclose(d1, s * d0, rtol=1e-9)


@SETTINGS
@given(
    st.tuples(finite(-5, 5), finite(-5, 5), finite(0, 4)),
    st.tuples(finite(-1, 1), finite(-1, 1), finite(0, 2)),
    finite(100, 3000),
    st.integers(16, 2000),
    st.integers(16, 2000),
)
def test_look_at_puts_the_target_at_the_image_centre(eye, target, focal, width, height):
    eye, target = np.array(eye), np.array(target)
    forward = target - eye
    # Keep away from the degenerate views (tested below): coincident points, looking along z.
    assume(np.linalg.norm(forward) > 1e-3)
    assume(np.linalg.norm(np.cross(forward, [0, 0, 1])) > 1e-3 * np.linalg.norm(forward))
    cam = look_at("c", eye=eye, target=target, focal=focal, width=width, height=height)
    pixels, depth = project(cam, target)
    np.testing.assert_allclose(pixels, [width / 2, height / 2], atol=1e-6)
    assert depth == pytest.approx(np.linalg.norm(forward))
    np.testing.assert_allclose(cam.center, eye, atol=1e-9)
    # Image rows run downward: a point above the target projects above the centre (smaller v).
    above, _ = project(cam, target + [0.0, 0.0, 0.01 * np.linalg.norm(forward)])
    assert above[1] < height / 2


def test_look_at_rejects_degenerate_views():
    with pytest.raises(ValueError, match="coincide"):
        look_at("c", eye=[1, 2, 3], target=[1, 2, 3], focal=100.0, width=10, height=10)
    with pytest.raises(ValueError, match="parallel"):
        look_at("c", eye=[0, 0, 3], target=[0, 0, 0], focal=100.0, width=10, height=10)


@SETTINGS
@given(camera_and_points())
def test_points_behind_the_camera_have_no_pixel(cam_points):
    camera, points = cam_points
    behind = camera.center - (points - camera.center)  # mirrored through the centre
    pixels, depth = project(camera, behind)
    assert np.all(depth < 0)
    assert np.all(np.isnan(pixels))


@SETTINGS
@given(rotations())
def test_rotations_strategy_gives_rotations(R):  # noqa: N803
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_distort_normalized_works_with_jax():
    import jax.numpy as jnp

    xy = np.array([[0.1, -0.2], [0.4, 0.3], [0.0, 0.0]])
    dist = np.array([-0.1, 0.02, 0.001, -0.002, 0.003])
    expected = distort_normalized(xy, dist)
    got = distort_normalized(jnp.asarray(xy, jnp.float32), jnp.asarray(dist, jnp.float32),
                             xp=jnp)
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-6)


def test_center_and_P():
    camera = _camera(R=cv2.Rodrigues(np.array([0.1, 0.5, -0.3]))[0], t=[0.5, -1.0, 4.0])
    X = np.array([0.3, 0.2, -0.1])  # noqa: N806
    h = camera.P @ np.append(X, 1.0)
    np.testing.assert_allclose(h[:2] / h[2], project(camera, X)[0], atol=PIXEL_ATOL)
    np.testing.assert_allclose(camera.P @ np.append(camera.center, 1.0), 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"R": np.diag([1.0, 1.0, -1.0])}, "rotation"),
        ({"R": np.eye(3) * 1.01}, "rotation"),
        ({"K": np.eye(2)}, "shape"),
        ({"t": [0.0, np.inf, 0.0]}, "non-finite"),
        ({"K": [[0.0, 0, 1], [0, 1, 1], [0, 0, 1]]}, "focal"),
        ({"width": 0}, "size"),
        ({"dist": [0.0, np.nan]}, "non-finite"),
        ({"dist": np.zeros(6)}, "shape"),
    ],
)
def test_camera_rejects_bad_values(changes, match):
    with pytest.raises(ValueError, match=match):
        _camera(**changes)


def test_camera_is_immutable_and_replace_checks_fields():
    camera = _camera(dist=[0.1, 0.01])
    np.testing.assert_array_equal(camera.dist, [0.1, 0.01, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        camera.K[0, 0] = 1.0  # read-only array
    with pytest.raises(AttributeError):
        camera.name = "other"  # type: ignore[misc]
    assert camera.replace(name="d").name == "d"
    with pytest.raises(TypeError, match="unknown"):
        camera.replace(focal=3)
