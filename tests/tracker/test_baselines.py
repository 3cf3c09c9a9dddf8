"""The baselines (tracker/baselines.py) against hand-worked values."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mocap
from tracker.baselines import (
    mean_pose,
    mean_pose_baseline,
    nearest_training_pose_rms,
    pose_floors,
)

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


def _slow_floor(train_deg: np.ndarray, test_deg: np.ndarray, parts) -> float:
    """The per-part oracle by brute force: every part's every training frame, in plain loops."""
    out = []
    for frame in test_deg:
        total = 0.0
        for part in parts:
            best = math.inf
            for row in train_deg:
                d = [((frame[c] - row[c] + 180.0) % 360.0) - 180.0 for c in part]
                best = min(best, sum(x * x for x in d))
            total += best
        out.append(math.sqrt(total / 40.0))
    return float(np.mean(out))


def test_pose_floors_against_brute_force():
    rng = np.random.default_rng(3)
    train = rng.uniform(-np.pi, np.pi, (12, 40))
    test = rng.uniform(-np.pi, np.pi, (5, 40))
    floors = pose_floors(train, test)
    tr, te = np.rad2deg(train), np.rad2deg(test)
    groups = [list(mocap.channel_indices(j)) for j in mocap.LIMB_GROUPS.values()]
    upper, lower = groups[0] + groups[1] + groups[2], groups[3] + groups[4]
    seen = [k for k, c in enumerate(mocap.POSE_CHANNELS) if c not in mocap.UNSEEN_CHANNELS]
    assert floors.nearest == pytest.approx(_slow_floor(tr, te, [range(40)]), rel=1e-12)
    assert floors.nearest_halves == pytest.approx(_slow_floor(tr, te, [upper, lower]),
                                                  rel=1e-12)
    assert floors.nearest_limbs == pytest.approx(_slow_floor(tr, te, groups), rel=1e-12)
    assert floors.nearest_seen == pytest.approx(_slow_floor(tr, te, [seen]), rel=1e-12)
    # finer parts can only choose better, and every oracle beats nothing at all
    assert floors.nearest_limbs <= floors.nearest_halves <= floors.nearest
    assert floors.nearest_seen <= floors.nearest
    # the mean pose, circular, per channel
    mean = np.rad2deg(mean_pose(train))
    d = ((te - mean + 180.0) % 360.0) - 180.0
    assert floors.mean_pose == pytest.approx(np.sqrt((d**2).mean(axis=1)).mean(), rel=1e-12)


def test_pose_floors_of_recombined_limbs():
    # Two training poses, each right in one limb group and 30 degrees off elsewhere: the test
    # pose is their recombination, so only the per-limb oracle finds it exactly.
    test = np.zeros((1, 40))
    left = mocap.channel_indices(mocap.LIMB_GROUPS["left arm"])
    a = np.full(40, np.deg2rad(30.0))
    a[left] = 0.0
    b = np.zeros(40)
    b[left] = np.deg2rad(30.0)
    floors = pose_floors(np.stack([a, b]), test)
    assert floors.nearest == pytest.approx(30.0 * math.sqrt(len(left) / 40.0), rel=1e-12)
    assert floors.nearest_limbs == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="pose_floors"):
        pose_floors(np.zeros((0, 40)), test)


def test_channel_indices():
    assert list(mocap.channel_indices(["lradius", "lowerback"])) == [
        mocap.POSE_CHANNELS.index(c) for c in ("lowerback.rx", "lowerback.ry", "lowerback.rz",
                                               "lradius.rx")]
    every = np.concatenate([mocap.channel_indices(j) for j in mocap.LIMB_GROUPS.values()])
    assert sorted(every) == list(range(40))  # the groups partition the pose vector
    with pytest.raises(KeyError, match="lclavicle"):
        mocap.channel_indices(["lclavicle"])
