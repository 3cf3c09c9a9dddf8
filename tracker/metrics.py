"""Evaluation metrics on plain arrays (docs/formats.md, "Metrics").

All four take an estimate and the ground truth frame by frame, report degrees or millimetres, and
break the error down per frame and per joint (or channel):

- :func:`joint_angle_error`: RMS joint-angle error over the evaluated DOF, each difference wrapped
  to ``[-180, 180)`` degrees (the seed's headline metric): per frame the RMS over channels, then the
  mean over frames;
- :func:`geodesic_error`: the rotation angle of ``R_est^T R_true`` per joint;
- :func:`mpjpe`: mean per-joint position error after subtracting the root joint of each pose;
- :func:`heading_error`: absolute wrapped difference of the root heading.

Angles come in radians (the API convention) and leave in degrees. This is evaluation, not a hot
path: plain numpy, float64.

Examples
--------
>>> import numpy as np
>>> err = heading_error(np.deg2rad([359.0]), np.deg2rad([1.0]))
>>> round(err.mean, 6)
2.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "AngleError",
    "JointError",
    "HeadingError",
    "wrap_degrees",
    "joint_angle_error",
    "geodesic_error",
    "mpjpe",
    "heading_error",
    "rotation_angle",
]


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, slots=True)
class AngleError:
    """RMS joint-angle error in degrees.

    Attributes
    ----------
    mean : float
        Mean over frames of the per-frame RMS over channels.
    per_frame : (n_frames,) float64
        RMS over channels of each frame.
    per_channel : (n_channels,) float64
        RMS over frames of each channel.
    """

    mean: float
    per_frame: np.ndarray
    per_channel: np.ndarray


@dataclass(frozen=True, slots=True)
class JointError:
    """A per-joint error (degrees for :func:`geodesic_error`, millimetres for :func:`mpjpe`).

    Attributes
    ----------
    mean : float
        Mean over frames and evaluated joints.
    per_frame : (n_frames,) float64
        Mean over evaluated joints of each frame.
    per_joint : (n_joints,) float64
        Mean over frames of each joint (the root's is 0 in :func:`mpjpe`).
    unit : str
        ``"deg"`` or ``"mm"``.
    """

    mean: float
    per_frame: np.ndarray
    per_joint: np.ndarray
    unit: str


@dataclass(frozen=True, slots=True)
class HeadingError:
    """Absolute heading error in degrees (wrapped, so in ``[0, 180]``).

    Attributes
    ----------
    mean : float
    per_frame : (n_frames,) float64
    """

    mean: float
    per_frame: np.ndarray


def wrap_degrees(angle_deg) -> np.ndarray:
    """Wrap angles in degrees to ``[-180, 180)``.

    Parameters
    ----------
    angle_deg : (...) float

    Returns
    -------
    (...) float64
    """
    a = np.asarray(angle_deg, dtype=np.float64)
    return (a + 180.0) % 360.0 - 180.0


def _pair(estimate, truth, name: str, want: str, tail: tuple[int, ...] = ()):
    """Both inputs as float64, same shape ``(n_frames, ...) + tail`` with ``len(want)`` axes."""
    est = np.asarray(estimate, dtype=np.float64)
    tru = np.asarray(truth, dtype=np.float64)
    ndim = len([part for part in want.strip("()").split(",") if part.strip()])
    if est.ndim != ndim or (tail and est.shape[-len(tail):] != tail):
        raise ValueError(f"{name}: expected the estimate with shape {want}, got {est.shape}")
    if est.shape != tru.shape:
        raise ValueError(f"{name}: estimate has shape {est.shape} but truth {tru.shape}; "
                         "pass the same frames and joints for both")
    if est.shape[0] == 0:
        raise ValueError(f"{name}: no frames to evaluate")
    if not (np.all(np.isfinite(est)) and np.all(np.isfinite(tru))):
        raise ValueError(f"{name}: non-finite values; fill frames without an estimate first")
    return est, tru


def joint_angle_error(estimate_rad, truth_rad) -> AngleError:
    """RMS joint-angle error in degrees, each difference wrapped to ``[-180, 180)``.

    Parameters
    ----------
    estimate_rad, truth_rad : (n_frames, n_channels) float
        Joint angles in radians (e.g. ``mocap.pose_vector``: the 40 evaluated channels).

    Returns
    -------
    AngleError
    """
    est, tru = _pair(estimate_rad, truth_rad, "joint_angle_error", "(n_frames, n_channels)")
    diff = wrap_degrees(np.rad2deg(est - tru))
    per_frame = np.sqrt(np.mean(diff**2, axis=1))
    per_channel = np.sqrt(np.mean(diff**2, axis=0))
    return AngleError(float(per_frame.mean()), _frozen(per_frame), _frozen(per_channel))


def rotation_angle(R) -> np.ndarray:
    """The rotation angle in degrees of rotation matrices, in ``[0, 180]``.

    Uses ``atan2(|sin|, cos)`` from the skew and trace parts rather than ``arccos`` of the trace,
    which loses precision near 0 and 180 degrees.

    Parameters
    ----------
    R : (..., 3, 3) float

    Returns
    -------
    (...) float64
    """
    R = np.asarray(R, dtype=np.float64)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.rad2deg(np.arctan2(sin, cos))


def geodesic_error(estimate, truth) -> JointError:
    """Mean geodesic rotation error per joint: the angle of ``R_est^T R_true`` in degrees.

    Parameters
    ----------
    estimate, truth : (n_frames, n_joints, 3, 3) float
        Global orientation of each bone (e.g. ``Kinematics.rotations``).

    Returns
    -------
    JointError
        In degrees, over all joints.
    """
    est, tru = _pair(estimate, truth, "geodesic_error", "(n_frames, n_joints, 3, 3)", (3, 3))
    angle = rotation_angle(np.swapaxes(est, -1, -2) @ tru)  # (n_frames, n_joints)
    return JointError(float(angle.mean()), _frozen(angle.mean(axis=1)),
                      _frozen(angle.mean(axis=0)), "deg")


def mpjpe(estimate_m, truth_m, *, root: int = 0) -> JointError:
    """Mean per-joint position error in millimetres after root alignment.

    Each pose is translated so that its root joint sits at the origin; the error of joint ``j`` is
    the Euclidean distance between the aligned estimate and truth. The root itself (0 by
    construction) is left out of ``mean`` and ``per_frame``.

    Parameters
    ----------
    estimate_m, truth_m : (n_frames, n_joints, 3) float
        Joint positions in metres (e.g. ``Kinematics.positions``).
    root : int
        Index of the root joint.

    Returns
    -------
    JointError
        In millimetres.
    """
    est, tru = _pair(estimate_m, truth_m, "mpjpe", "(n_frames, n_joints, 3)", (3,))
    n_joints = est.shape[1]
    if not 0 <= root < n_joints:
        raise ValueError(f"mpjpe: root must index one of the {n_joints} joints, got {root}")
    if n_joints < 2:
        raise ValueError("mpjpe: need the root and at least one other joint")
    est = est - est[:, root : root + 1]
    tru = tru - tru[:, root : root + 1]
    dist_mm = 1000.0 * np.linalg.norm(est - tru, axis=-1)  # (n_frames, n_joints)
    others = np.arange(n_joints) != root
    per_frame = dist_mm[:, others].mean(axis=1)
    return JointError(float(per_frame.mean()), _frozen(per_frame), _frozen(dist_mm.mean(axis=0)),
                      "mm")


def heading_error(estimate_rad, truth_rad) -> HeadingError:
    """Absolute heading error in degrees, wrapped (359 vs 1 degrees is 2 degrees).

    Parameters
    ----------
    estimate_rad, truth_rad : (n_frames,) float
        Root heading about +z in radians.

    Returns
    -------
    HeadingError
    """
    est, tru = _pair(estimate_rad, truth_rad, "heading_error", "(n_frames,)")
    err = np.abs(wrap_degrees(np.rad2deg(est - tru)))
    return HeadingError(float(err.mean()), _frozen(err))
