"""Baselines a tracker is scored next to: what learning nothing, or knowing the answer, scores.

- :func:`mean_pose_baseline`: the mean training pose (:func:`mean_pose`) predicted for every
  test frame, scored by :func:`tracker.evaluation.evaluate`. A tracker that learned nothing
  scores its error, so the ratio of the two errors is the tracker's gain.
- :func:`nearest_training_pose_rms`: an oracle that picks, knowing the truth, the training
  pose closest to each test frame. A tracker whose poses come from the training data cannot do
  much better.
"""

from __future__ import annotations

import numpy as np

import mocap
from tracker.evaluation import Evaluation, evaluate

__all__ = ["mean_pose", "mean_pose_baseline", "nearest_training_pose_rms"]


def mean_pose(angles: np.ndarray) -> np.ndarray:
    """Per-channel circular mean of joint angles.

    Parameters
    ----------
    angles : (n_frames, n_channels) float
        Radians.

    Returns
    -------
    (n_channels,) float64
        ``atan2(mean sin, mean cos)``: a mean that does not care where the 360-degree wrap sits.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[0] == 0:
        raise ValueError(f"mean_pose: angles must be (n_frames >= 1, n_channels), got "
                         f"{angles.shape}")
    return np.arctan2(np.sin(angles).mean(axis=0), np.cos(angles).mean(axis=0))


def mean_pose_baseline(train_truth: mocap.Motion, test_truth: mocap.Motion) -> Evaluation:
    """Score "the mean training pose for every frame" against a test capture's ground truth.

    The prediction goes through the tracker's own output path
    (:func:`tracker.output.estimates_to_motion` on the test subject's skeleton) with the true
    root position and heading, so only the 40 evaluated channels differ from the truth.

    Parameters
    ----------
    train_truth, test_truth : mocap.Motion
        Ground truth of the training capture and of the test capture.

    Returns
    -------
    tracker.evaluation.Evaluation
    """
    from tracker.output import PoseEstimates, estimates_to_motion

    mean = mean_pose(mocap.pose_vector(train_truth))
    n = test_truth.n_frames
    position, heading, tilt = mocap.root_trajectory(test_truth)
    estimates = PoseEstimates(
        angles=np.tile(mean, (n, 1)), heading=heading, root_position=position,
        has_estimate=np.ones(n, bool), confidence=np.ones(n), latent=np.zeros((n, 1)), tilt=tilt,
    )
    motion = estimates_to_motion(estimates, test_truth.skeleton, fps=test_truth.fps)
    return evaluate(motion.replace(source="mean training pose"), test_truth)


def nearest_training_pose_rms(train_truth: mocap.Motion, test_truth: mocap.Motion) -> float:
    """Mean over test frames of the RMS joint-angle error of the training pose closest to each
    test frame's true pose.

    An oracle, not a tracker (it looks at the answer): how close the training data come to the
    test poses at all. Another performer's take of a dance holds postures the training
    performer never made.

    Parameters
    ----------
    train_truth, test_truth : mocap.Motion

    Returns
    -------
    float
        Degrees, over the 40 evaluated channels, differences wrapped to ``[-180, 180)``.
    """
    train = np.rad2deg(mocap.pose_vector(train_truth))
    best = []
    for frame in np.rad2deg(mocap.pose_vector(test_truth)):
        diff = np.mod(frame[None, :] - train + 180.0, 360.0) - 180.0
        best.append(np.sqrt(np.mean(diff**2, axis=1)).min())
    return float(np.mean(best))
