"""The baselines (tracker/baselines.py) against hand-worked values."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mocap
from tracker.baselines import mean_pose, mean_pose_baseline, nearest_training_pose_rms

FPS = 30.0


def _take(a: int, b: int) -> mocap.Motion:
    return mocap.resample(mocap.read_motion(mocap.shipped("05_02.amc")), FPS).slice(a, b)


def _offset(motion: mocap.Motion, channel: str, degrees: float) -> mocap.Motion:
    values = motion.values.copy()
    values[:, motion.skeleton.channel_index(channel)] += degrees
    return motion.replace(values=values)


def test_mean_pose_is_circular():
    a = np.deg2rad(np.array([[179.0, 10.0], [-179.0, 30.0]]))
    m = np.rad2deg(mean_pose(a))
    assert abs(abs(m[0]) - 180.0) < 1e-9  # not 0: the mean of 179 and -179 is 180
    assert m[1] == pytest.approx(20.0)
    with pytest.raises(ValueError, match="n_frames"):
        mean_pose(np.zeros((0, 40)))


def test_mean_pose_baseline_of_a_still_pose_is_exact():
    still = _take(60, 61)
    test = mocap.Motion(skeleton=still.skeleton, values=np.repeat(still.values, 4, axis=0),
                        fps=FPS)
    result = mean_pose_baseline(still, test)
    # The mean of one pose is that pose, and the root comes from the truth: no error at all.
    assert result.n_frames == 4
    assert result.rms_deg == pytest.approx(0.0, abs=1e-6)
    assert result.heading_deg == pytest.approx(0.0, abs=1e-6)
    assert result.estimate_source == "mean training pose"


def test_nearest_training_pose_rms():
    train = _take(60, 70)
    assert nearest_training_pose_rms(train, train.slice(2, 5)) == pytest.approx(0.0, abs=1e-9)
    # One training pose, off by 10 degrees (plus a full turn, which the wrap removes) on one
    # channel of 40: sqrt(10^2 / 40) away; with more training poses the nearest is no farther.
    one = train.slice(0, 1)
    expect = math.sqrt(100.0 / 40.0)
    assert nearest_training_pose_rms(_offset(one, "lfemur.rx", 370.0), one) == pytest.approx(
        expect, abs=1e-6)
    assert 0.0 < nearest_training_pose_rms(_offset(train, "lfemur.rx", 10.0), one) <= expect
