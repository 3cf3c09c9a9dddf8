"""The evaluated joint set, pose vectors, root trajectories, resampling, Euler angles."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mocap
from mocap.rotations import axis_rotation

#: float64 arithmetic on a few rotations / unit conversions.
ATOL = 1e-9


@pytest.fixture(scope="module")
def take():
    return mocap.read_motion(mocap.shipped("05_02.amc"))


def _wrap_deg(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def test_joint_set_sizes():
    assert len(mocap.EVALUATED_JOINTS) == 18
    assert len(mocap.POSE_CHANNELS) == 40
    assert mocap.POSE_CHANNELS[:3] == ("lowerback.rx", "lowerback.ry", "lowerback.rz")
    for bone in ("lclavicle", "rclavicle", "lhand", "lfingers", "lthumb", "ltoes", "root"):
        assert bone not in mocap.EVALUATED_JOINTS


def test_pose_vector_round_trip(take, global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    pv = mocap.pose_vector(take)
    assert pv.shape == (take.n_frames, 40) and pv.dtype == np.float64
    col = take.skeleton.channel_index("lfemur.ry")
    np.testing.assert_allclose(pv[:, mocap.POSE_CHANNELS.index("lfemur.ry")],
                               np.deg2rad(take.values[:, col]), atol=0)
    # re-inserting the motion's own pose vector changes nothing
    np.testing.assert_allclose(mocap.with_pose_vector(take, pv).values, take.values, atol=1e-12)
    # new angles into a one-frame template: they come back; every other channel is the template's
    angles = rng.uniform(-np.pi / 2, np.pi / 2, size=(5, 40))
    out = mocap.with_pose_vector(take.slice(3, 4), angles)
    assert out.n_frames == 5
    np.testing.assert_allclose(mocap.pose_vector(out), angles, atol=1e-12)
    other = [i for i, c in enumerate(take.skeleton.channels) if c not in mocap.POSE_CHANNELS]
    assert len(other) == 62 - 40
    np.testing.assert_array_equal(out.values[:, other], np.repeat(take.values[3:4, other], 5, 0))
    with pytest.raises(ValueError, match="shape"):
        mocap.with_pose_vector(take, angles[:, :39])
    with pytest.raises(ValueError, match="template"):
        mocap.with_pose_vector(take.slice(0, 3), angles)


def test_root_heading_hand_worked(tmp_path):
    # root RY = 30 degrees (about the file's up axis) is a 30 degree heading about world +z;
    # RX = 10 on top of it (x applied first) is the tilt; the position is T in world metres.
    sk = mocap.read_asf(mocap.shipped("05.asf"))
    values = np.zeros((1, sk.n_channels))
    values[0, :6] = [10.0, 20.0, 30.0, 10.0, 30.0, 0.0]
    motion = mocap.Motion(sk, values, fps=120.0)
    pos, heading, tilt = mocap.root_trajectory(motion)
    unit = 2.54 / 100 / 0.45
    np.testing.assert_allclose(pos[0], np.array([10.0, -30.0, 20.0]) * unit, atol=ATOL)
    np.testing.assert_allclose(heading, [np.deg2rad(30.0)], atol=ATOL)
    # tilt = Rx(10) in the file frame = rotation by 10 degrees about world +x
    np.testing.assert_allclose(tilt[0], axis_rotation("x", 10.0), atol=ATOL)


def test_root_trajectory_round_trip(take, global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    part = take  # full rate: the decomposition follows the root continuously (pirouettes)
    pos, heading, tilt = mocap.root_trajectory(part)
    assert pos.shape == (part.n_frames, 3) and heading.shape == (part.n_frames,)
    np.testing.assert_allclose(pos, mocap.forward_kinematics(part).positions[:, 0], atol=ATOL)
    again = mocap.with_root(part, pos, heading)
    np.testing.assert_allclose(_wrap_deg(again.values - part.values), 0.0, atol=1e-9)
    part = take.slice(0, None, 20)
    pos, heading, tilt = mocap.root_trajectory(part)
    # a new heading and position: FK root follows, tilt and body pose are kept
    new_pos = rng.uniform(-2.0, 2.0, size=pos.shape)
    new_heading = rng.uniform(-np.pi, np.pi, size=heading.shape)
    moved = mocap.with_root(part, new_pos, new_heading)
    pos2, heading2, tilt2 = mocap.root_trajectory(moved)
    np.testing.assert_allclose(pos2, new_pos, atol=ATOL)
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading2 - new_heading))), 0.0, atol=1e-9)
    np.testing.assert_allclose(tilt2, tilt, atol=1e-9)
    np.testing.assert_array_equal(moved.values[:, 6:], part.values[:, 6:])


def test_resample_decimates_integer_ratios(take):
    out = mocap.resample(take, 30.0)
    assert out.fps == 30.0 and out.n_frames == 281  # frames 0, 4, ..., 1120
    np.testing.assert_array_equal(out.values, take.values[::4])
    salsa = mocap.read_motion(mocap.shipped("60_04.amc"))  # listed at 60 fps: every 2nd frame
    np.testing.assert_array_equal(mocap.resample(salsa, 30.0).values, salsa.values[::2])
    np.testing.assert_array_equal(mocap.resample(take, 120.0).values, take.values)  # ratio 1
    assert mocap.resample(take, 40.0).n_frames == 375  # ratio 3: frames 0, 3, ..., 1122


def test_resample_interpolates_other_ratios():
    sk = mocap.read_asf(mocap.shipped("05.asf"))
    values = np.zeros((3, sk.n_channels))
    tx, ry = sk.channel_index("root.tx"), sk.channel_index("root.ry")
    values[:, tx] = [0.0, 10.0, 30.0]
    values[:, ry] = [170.0, -170.0, -150.0]  # crosses 180: interpolate through it
    out = mocap.resample(mocap.Motion(sk, values, fps=2.0), 3.0)  # times 0, 1/3, 2/3, 1
    assert out.n_frames == 4 and out.fps == 3.0
    np.testing.assert_allclose(out.values[:, tx], [0.0, 20.0 / 3.0, 50.0 / 3.0, 30.0], atol=ATOL)
    np.testing.assert_allclose(out.values[:, ry], [170.0, -176.666666666666667, -163.33333333333333,
                                                   -150.0], atol=1e-9)
    with pytest.raises(ValueError, match="fps"):
        mocap.resample(mocap.Motion(sk, values, fps=2.0), 0.0)


@settings(max_examples=60, deadline=None)
@given(order=st.sampled_from(["".join(p) for p in itertools.permutations("xyz")]
                             + ["xz", "zx", "y", "yz"]),
       angles=st.lists(st.floats(-179.0, 179.0), min_size=3, max_size=3))
def test_euler_round_trip(order, angles):
    angles = np.array(angles[:len(order)])
    m = mocap.euler_to_matrix(angles, order)
    back = mocap.matrix_to_euler(m, order)
    np.testing.assert_allclose(mocap.euler_to_matrix(back, order), m, atol=1e-12)
    # the composition is the product of single-axis turns, first letter applied first
    expected = np.eye(3)
    for a, v in zip(order, angles, strict=True):
        expected = axis_rotation(a, v) @ expected
    np.testing.assert_allclose(m, expected, atol=1e-12)
    if len(order) < 3:  # 1- and 2-axis decompositions are unique up to 360
        np.testing.assert_allclose(_wrap_deg(back - angles), 0.0, atol=1e-9)


def test_euler_continuous_follows_a_spin():
    # a root spinning 2 turns about y while tilting: the continuous decomposition never jumps
    t = np.linspace(0.0, 1.0, 400)
    angles = np.stack([20 * np.sin(7 * t), 720 * t, 15 * np.cos(5 * t)], axis=-1)
    m = mocap.euler_to_matrix(angles, "xyz")
    back = mocap.matrix_to_euler(m, "xyz", continuous=True)
    np.testing.assert_allclose(mocap.euler_to_matrix(back, "xyz"), m, atol=1e-12)
    assert np.abs(np.diff(back, axis=0)).max() < 5.0
