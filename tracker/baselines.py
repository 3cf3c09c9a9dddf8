"""Baselines a tracker is scored next to: what learning nothing, or knowing the answer, scores.

- :func:`mean_pose_baseline`: the mean training pose (:func:`mean_pose`) predicted for every
  test frame, scored by :func:`tracker.evaluation.evaluate`. A tracker that learned nothing
  scores its error, so the ratio of the two errors is the tracker's gain.
- :func:`nearest_training_pose_rms`: an oracle that picks, knowing the truth, the training
  pose closest to each test frame. A tracker whose poses come from the training data cannot do
  much better.
- :func:`pose_floors`: that oracle and its finer kin (upper and lower body, then each limb
  group, chosen separately; the whole pose with the unseen wrist twists given), next to the
  mean pose: what returning training poses can reach, and what recombining their limbs could.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

import mocap
from tracker.evaluation import Evaluation, evaluate

__all__ = ["mean_pose", "mean_pose_baseline", "nearest_training_pose_rms", "PoseFloors",
           "pose_floors", "floors_of"]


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


def mean_pose_baseline(train_truth, test_truth: mocap.Motion) -> Evaluation:
    """Score "the mean training pose for every frame" against a test capture's ground truth.

    The prediction goes through the tracker's own output path
    (:func:`tracker.output.estimates_to_motion` on the test subject's skeleton) with the true
    root position and heading, so only the 40 evaluated channels differ from the truth.

    Parameters
    ----------
    train_truth : mocap.Motion or sequence of mocap.Motion
        Ground truth of the training capture (or captures: their frames pooled).
    test_truth : mocap.Motion
        Ground truth of the test capture.

    Returns
    -------
    tracker.evaluation.Evaluation
    """
    from tracker.output import PoseEstimates, estimates_to_motion

    truths = [train_truth] if isinstance(train_truth, mocap.Motion) else list(train_truth)
    mean = mean_pose(np.concatenate([mocap.pose_vector(m) for m in truths]))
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
    return pose_floors(mocap.pose_vector(train_truth), mocap.pose_vector(test_truth)).nearest


#: Upper and lower body: the spine and head with both arms, and both legs.
_HALVES = (("spine+head", "left arm", "right arm"), ("left leg", "right leg"))


@dataclass(frozen=True, slots=True)
class PoseFloors:
    """Mean RMS joint-angle errors (degrees, the 40 channels) of poses built from the training
    poses by an oracle that knows each test frame's truth.

    Attributes
    ----------
    mean_pose : float
        The mean training pose for every frame (no oracle: what learning nothing scores).
    nearest : float
        The training pose nearest to the truth, whole (a tracker returning training poses sits
        above it).
    nearest_halves : float
        Upper body (spine, head, arms) and lower body (legs) each from its own nearest
        training frame.
    nearest_limbs : float
        Each limb group of ``mocap.LIMB_GROUPS`` from its own nearest training frame.
    nearest_seen : float
        The whole-pose oracle chosen and scored with the ``mocap.UNSEEN_CHANNELS`` given
        exactly (their error 0): what the channels a hull cannot show cost it.
    """

    mean_pose: float
    nearest: float
    nearest_halves: float
    nearest_limbs: float
    nearest_seen: float

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    def summary(self, rms_deg: float | None = None) -> str:
        """A few lines: each floor, and an estimate's RMS ``rms_deg`` beside them if given."""
        lines = ["floors (mean RMS deg, 40 channels; the oracles know the truth):"]
        labels = {"mean_pose": "mean training pose", "nearest": "nearest training pose",
                  "nearest_halves": "nearest, upper and lower body apart",
                  "nearest_limbs": "nearest per limb group",
                  "nearest_seen": "nearest, wrist twists given"}
        for key, label in labels.items():
            lines.append(f"  {label + ':':38s}{getattr(self, key):8.3f}")
        if rms_deg is not None:
            ratios = [f"{rms_deg / floor:.2f}x {what}" for floor, what in
                      ((self.mean_pose, "the mean pose"), (self.nearest, "the nearest pose"))
                      if floor > 0.0]
            lines.append(f"  {'this estimate:':38s}{rms_deg:8.3f}"
                         + (f"  ({', '.join(ratios)})" if ratios else ""))
        return "\n".join(lines)


def floors_of(train_truths, test_truth: mocap.Motion) -> PoseFloors:
    """:func:`pose_floors` of a test capture's truth against training captures' truths.

    Parameters
    ----------
    train_truths : sequence of mocap.Motion
        Ground truth of every training capture (their frames pooled).
    test_truth : mocap.Motion

    Returns
    -------
    PoseFloors
    """
    train = np.concatenate([mocap.pose_vector(m) for m in train_truths])
    return pose_floors(train, mocap.pose_vector(test_truth))


def _sq_diff(train_deg: np.ndarray, frame_deg: np.ndarray) -> np.ndarray:
    """(n_train, n_channels) squared wrapped differences of one frame from every training pose."""
    return (np.mod(frame_deg[None, :] - train_deg + 180.0, 360.0) - 180.0) ** 2


def pose_floors(train_angles: np.ndarray, test_angles: np.ndarray) -> PoseFloors:
    """The oracle floors of a test sequence against a set of training poses.

    For each test frame and each part (the whole pose, each half, each limb group) the oracle
    picks the training frame whose part is nearest in summed squared wrapped angle difference;
    the parts' choices are put together and scored as the headline metric scores an estimate
    (per-frame RMS over the 40 channels, mean over frames).

    Parameters
    ----------
    train_angles : (n_train, 40) float
        Training poses, radians, ``mocap.POSE_CHANNELS`` order.
    test_angles : (n_test, 40) float
        True test poses, same layout.

    Returns
    -------
    PoseFloors
    """
    train = np.rad2deg(np.asarray(train_angles, dtype=np.float64))
    test = np.rad2deg(np.asarray(test_angles, dtype=np.float64))
    n_ch = len(mocap.POSE_CHANNELS)
    if train.ndim != 2 or test.ndim != 2 or train.shape[1] != n_ch or test.shape[1] != n_ch:
        raise ValueError(f"pose_floors: poses must be (n_frames, {n_ch}), got {train.shape} "
                         f"and {test.shape}")
    if train.shape[0] == 0 or test.shape[0] == 0:
        raise ValueError("pose_floors: need at least one training and one test frame")
    groups = [mocap.channel_indices(j) for j in mocap.LIMB_GROUPS.values()]
    names = list(mocap.LIMB_GROUPS)
    halves = [np.concatenate([groups[names.index(g)] for g in half]) for half in _HALVES]
    unseen = np.array([mocap.POSE_CHANNELS.index(c) for c in mocap.UNSEEN_CHANNELS])
    seen = np.setdiff1d(np.arange(n_ch), unseen)

    def parts_floor(sq: np.ndarray, parts: list[np.ndarray]) -> float:
        # each part's own best training frame; the parts partition the channels
        return float(np.sqrt(sum(sq[:, p].sum(axis=1).min() for p in parts) / n_ch))

    whole, by_half, by_limb, by_seen = [], [], [], []
    for frame in test:
        sq = _sq_diff(train, frame)
        whole.append(parts_floor(sq, [np.arange(n_ch)]))
        by_half.append(parts_floor(sq, halves))
        by_limb.append(parts_floor(sq, groups))
        by_seen.append(parts_floor(sq, [seen]))
    mean = np.rad2deg(mean_pose(np.deg2rad(train)))
    mean_err = np.sqrt(_sq_diff(test, mean).mean(axis=1))
    return PoseFloors(mean_pose=float(mean_err.mean()), nearest=float(np.mean(whole)),
                      nearest_halves=float(np.mean(by_half)),
                      nearest_limbs=float(np.mean(by_limb)), nearest_seen=float(np.mean(by_seen)))
