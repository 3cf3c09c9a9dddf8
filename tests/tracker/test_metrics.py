"""Evaluation metrics against hand-worked values, loop references and geometric properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.reference.tracker_ref import (
    axis_angle_matrix,
    ref_geodesic_deg,
    ref_mpjpe_mm,
    ref_rms_angle,
)
from tracker.metrics import (
    geodesic_error,
    heading_error,
    joint_angle_error,
    mpjpe,
    rotation_angle,
    wrap_degrees,
)

ATOL_DEG = 1e-9  # float64 arithmetic on a handful of numbers
ATOL_MM = 1e-9


def _random_rotations(rng, shape):
    q = rng.normal(size=(*shape, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def test_wrap_degrees():
    np.testing.assert_array_equal(wrap_degrees([0.0, 180.0, -180.0, 190.0, -190.0, 360.0, 540.0]),
                                  [0.0, -180.0, -180.0, -170.0, 170.0, 0.0, -180.0])


def test_joint_angle_error_hand_worked():
    truth = np.zeros((2, 2))
    # Frame 0: differences 3 and 4 degrees -> RMS sqrt((9 + 16) / 2) = sqrt(12.5).
    # Frame 1: +360 degrees (wraps to 0) and 350 degrees (wraps to -10) -> RMS sqrt(100 / 2).
    est = np.deg2rad([[3.0, 4.0], [360.0, 350.0]])
    err = joint_angle_error(est, truth)
    np.testing.assert_allclose(err.per_frame, [math.sqrt(12.5), math.sqrt(50.0)], atol=ATOL_DEG)
    assert err.mean == pytest.approx((math.sqrt(12.5) + math.sqrt(50.0)) / 2, abs=ATOL_DEG)
    # Per channel: RMS over frames of (3, 0) and (4, -10).
    np.testing.assert_allclose(err.per_channel, [math.sqrt(4.5), math.sqrt(58.0)], atol=ATOL_DEG)


def test_full_turns_count_as_zero():
    rng = np.random.default_rng(0)
    truth = rng.uniform(-np.pi, np.pi, size=(5, 40))
    turns = rng.integers(-3, 4, size=truth.shape)
    err = joint_angle_error(truth + 2 * np.pi * turns, truth)
    assert err.mean == pytest.approx(0.0, abs=1e-9)


def test_joint_angle_error_matches_reference(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    est, truth = rng.uniform(-7, 7, size=(2, 6, 9))
    err = joint_angle_error(est, truth)
    mean, per_frame = ref_rms_angle(est, truth)
    np.testing.assert_allclose(err.per_frame, per_frame, atol=1e-9)
    assert err.mean == pytest.approx(mean, abs=1e-9)


def test_geodesic_known_offset_per_joint():
    rng = np.random.default_rng(1)
    truth = _random_rotations(rng, (4, 3))
    offsets_deg = np.array([0.0, 30.0, 120.0])  # joint j is off by offsets_deg[j] about z
    rz = np.stack([axis_angle_matrix([0, 0, 1], math.radians(a)) for a in offsets_deg])
    est = truth @ rz  # R_est^T R_true = Rz(-a): an angle of a whatever R_true is
    err = geodesic_error(est, truth)
    np.testing.assert_allclose(err.per_joint, offsets_deg, atol=1e-6)
    np.testing.assert_allclose(err.per_frame, np.full(4, offsets_deg.mean()), atol=1e-6)
    assert err.mean == pytest.approx(50.0, abs=1e-6) and err.unit == "deg"
    # Offsetting in the world frame instead (left multiplication) gives the same angles.
    np.testing.assert_allclose(geodesic_error(rz @ truth, truth).per_joint, offsets_deg,
                               atol=1e-6)


def test_geodesic_matches_reference(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    est, truth = _random_rotations(rng, (2, 3, 5))
    np.testing.assert_allclose(geodesic_error(est, truth).per_joint,
                               ref_geodesic_deg(est, truth).mean(axis=0), atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(
        lambda a: np.linalg.norm(a) > 1e-3),
    angle=st.floats(0.0, 180.0),
)
def test_rotation_angle_recovers_axis_angle(axis, angle):
    # Accurate over the whole range, including ~0 and ~180 degrees where arccos loses digits.
    R = axis_angle_matrix(axis, math.radians(angle))
    assert float(rotation_angle(R)) == pytest.approx(angle, abs=1e-6)


def test_mpjpe_pure_translation_is_zero():
    rng = np.random.default_rng(2)
    truth = rng.normal(size=(3, 5, 3))
    shift = rng.normal(size=(3, 1, 3))  # a different translation per frame
    err = mpjpe(truth + shift, truth)
    assert err.mean == pytest.approx(0.0, abs=ATOL_MM)
    np.testing.assert_allclose(err.per_joint, 0.0, atol=ATOL_MM)


def test_mpjpe_hand_worked():
    truth = np.zeros((1, 3, 3))
    truth[0, 1] = [0.0, 0.0, 0.5]
    truth[0, 2] = [0.0, 0.0, 1.0]
    est = truth.copy()
    est[0, 2, 0] += 0.03  # joint 2 off by 3 cm
    err = mpjpe(est, truth)
    np.testing.assert_allclose(err.per_joint, [0.0, 0.0, 30.0], atol=ATOL_MM)
    assert err.mean == pytest.approx(15.0, abs=ATOL_MM) and err.unit == "mm"  # over joints 1, 2
    # Moving only the root by 4 cm moves every other joint by 4 cm after alignment.
    est = truth.copy()
    est[0, 0, 1] += 0.04
    np.testing.assert_allclose(mpjpe(est, truth).per_joint, [0.0, 40.0, 40.0], atol=ATOL_MM)
    # Another root index.
    np.testing.assert_allclose(mpjpe(est, truth, root=1).per_joint, [40.0, 0.0, 0.0],
                               atol=ATOL_MM)


def test_mpjpe_matches_reference(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    est, truth = rng.normal(size=(2, 4, 6, 3))
    ref = ref_mpjpe_mm(est, truth)
    err = mpjpe(est, truth)
    np.testing.assert_allclose(err.per_joint, ref.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(err.per_frame, ref[:, 1:].mean(axis=1), atol=1e-9)


def test_heading_error_wraps():
    est = np.deg2rad([359.0, 180.0, -170.0, 10.0, 720.0])
    truth = np.deg2rad([1.0, -180.0, 170.0, 40.0, 0.0])
    err = heading_error(est, truth)
    np.testing.assert_allclose(err.per_frame, [2.0, 0.0, 20.0, 30.0, 0.0], atol=1e-9)
    assert err.mean == pytest.approx(52.0 / 5, abs=1e-9)


def test_bad_shapes():
    with pytest.raises(ValueError, match="truth"):
        joint_angle_error(np.zeros((3, 4)), np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"\(n_frames, n_joints, 3, 3\)"):
        geodesic_error(np.zeros((3, 4, 3)), np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match=r"\(n_frames, n_joints, 3\)"):
        mpjpe(np.zeros((3, 4)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="root"):
        mpjpe(np.zeros((3, 4, 3)), np.zeros((3, 4, 3)), root=4)
    with pytest.raises(ValueError, match="non-finite"):
        heading_error(np.array([np.nan]), np.array([0.0]))
    with pytest.raises(ValueError, match="no frames"):
        heading_error(np.zeros(0), np.zeros(0))
