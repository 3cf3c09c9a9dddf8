"""Score an estimated motion against the ground truth (docs/formats.md, "Metrics").

:func:`evaluate` compares two :class:`mocap.Motion` frame by frame (frame ``i`` with frame
``i``) and reports, through the array-level metrics of :mod:`tracker.metrics`:

- **RMS joint-angle error** (degrees, the seed's headline metric): the 40 evaluated channels
  (``mocap.POSE_CHANNELS``), each difference wrapped to ``[-180, 180)``; per frame the RMS over
  channels, then the mean over frames. Also per channel (RMS over frames) and per joint (RMS
  over the joint's channels and all frames).
- **Geodesic error** (degrees) of each of the 18 evaluated joints: the angle of
  ``M_est^T M_true`` where ``M`` is the joint's *local* rotation made of its channel values
  (the ASF ``dof`` rotation, i.e. the rotation relative to the parent in the bone's own axis
  frame, ``C^-1 L C`` of :func:`mocap.kinematics.local_rotations`). Local rotations, not global
  ones, so that an error at the hip is not counted again at the knee and the ankle; the root is
  excluded (its heading is scored below). A constant offset of ``d`` degrees on one channel is
  a geodesic error of ``|d|`` on that joint and 0 elsewhere.
- **MPJPE** (millimetres) over the 18 evaluated joints (joint ``j`` = end of bone ``j``: knee,
  ankle, toe base, elbow, wrist, hand, spine and neck points) after forward kinematics, **root
  aligned in translation and heading**: the estimated pose is re-posed on the *truth's*
  skeleton (its 40 channels on the truth's bones, every other channel from the truth, the root
  at the truth's position and heading but with the estimate's tilt), so it measures the posture,
  not the subject's bone lengths, where the body stands or which way it faces (the heading is
  scored apart). ``mpjpe_pose_mm`` aligns the whole root rotation (tilt too): the error of the
  40 channels alone. ``mpjpe_root_mm`` aligns the translation only: the estimate's own root
  orientation (heading and tilt) included, what a user placing the skeleton in the scene sees.
- **Heading error** (degrees): the absolute wrapped difference of the root headings
  (``mocap.root_trajectory``), and the share of frames more than 90 degrees off (tracked turned
  round).
- **Limb groups**: the RMS error of each group of ``mocap.LIMB_GROUPS`` (spine and head, each
  arm, each leg; RMS over the group's channels and all frames), and the RMS over the channels a
  hull can show (``rms_seen_deg``: the 40 less ``mocap.UNSEEN_CHANNELS``, the wrist twists).

Skeletons may differ (an estimate on the training subject's skeleton, the truth on the test
subject's): angles and geodesics compare channel values. A motion that is not on a CMU ASF
skeleton (a BVH, e.g. one ``volpose track`` wrote) is first converted onto an ASF skeleton with
``mocap.to_skeleton``: the ``skeleton`` given, else the truth's (if ASF), else the estimate's.

Examples
--------
>>> import mocap
>>> truth = mocap.resample(mocap.read_motion(mocap.shipped("05_02.amc")), 30.0).slice(0, 3)
>>> evaluate(truth, truth).rms_deg
0.0
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import mocap
from mocap import (
    EVALUATED_JOINTS,
    LIMB_GROUPS,
    POSE_CHANNELS,
    POSE_DOFS,
    UNSEEN_CHANNELS,
    MocapFormatError,
    Motion,
    Skeleton,
)
from tracker.metrics import geodesic_error, heading_error, joint_angle_error, mpjpe, wrap_degrees

__all__ = ["Evaluation", "evaluate", "evaluate_files", "read_estimate", "write_metrics_json",
           "SAME_SKELETON_M", "TURNED_DEG"]

#: Rest joint positions closer than this (metres) count as the same skeleton (``same_skeleton``).
SAME_SKELETON_M = 1e-3

#: A frame whose heading is further off than this (degrees) was tracked turned round.
TURNED_DEG = 90.0


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, slots=True, eq=False)
class Evaluation:
    """The metrics of one estimate against its ground truth (see the module docstring).

    Attributes
    ----------
    estimate_source, truth_source : str
        Where the motions came from (file paths, or "" for in-memory motions).
    n_frames : int
    fps : float
        The truth's frame rate (time axis of the curves).
    rms_deg : float
        Mean over frames of the per-frame RMS joint-angle error over the 40 channels.
    rms_per_frame : (n_frames,) float64
    rms_per_channel : (40,) float64
        ``POSE_CHANNELS`` order.
    rms_per_joint : (18,) float64
        ``EVALUATED_JOINTS`` order: RMS over the joint's channels and all frames.
    rms_per_group : (5,) float64
        ``mocap.LIMB_GROUPS`` order: RMS over the group's channels and all frames.
    rms_seen_deg : float
        Like ``rms_deg`` over the channels a hull can show (``mocap.UNSEEN_CHANNELS`` left out).
    geodesic_deg : float
        Mean over frames and joints of the local-rotation geodesic error.
    geodesic_per_frame : (n_frames,) float64
    geodesic_per_joint : (18,) float64
    mpjpe_mm : float
        Mean per-joint position error, translation and heading aligned.
    mpjpe_per_frame : (n_frames,) float64
    mpjpe_per_joint : (18,) float64
    mpjpe_pose_mm : float
        Same with the whole root rotation aligned (only the 40 channels differ).
    mpjpe_root_mm : float
        Same with the translation aligned only: the estimate's root orientation included.
    heading_deg : float
        Mean absolute heading error.
    turned_share : float
        Share of frames (0-1) whose heading error exceeds ``TURNED_DEG``.
    heading_per_frame : (n_frames,) float64
    heading_estimate_deg, heading_truth_deg : (n_frames,) float64
        The headings themselves, wrapped to ``[-180, 180)``.
    same_skeleton : bool
        Whether the two motions' skeletons put the evaluated joints at the same rest positions
        (within ``SAME_SKELETON_M``); when not, MPJPE is still measured on the truth's.
    """

    estimate_source: str
    truth_source: str
    n_frames: int
    fps: float
    rms_deg: float
    rms_per_frame: np.ndarray
    rms_per_channel: np.ndarray
    rms_per_joint: np.ndarray
    rms_per_group: np.ndarray
    rms_seen_deg: float
    geodesic_deg: float
    geodesic_per_frame: np.ndarray
    geodesic_per_joint: np.ndarray
    mpjpe_mm: float
    mpjpe_per_frame: np.ndarray
    mpjpe_per_joint: np.ndarray
    mpjpe_pose_mm: float
    mpjpe_root_mm: float
    heading_deg: float
    turned_share: float
    heading_per_frame: np.ndarray
    heading_estimate_deg: np.ndarray
    heading_truth_deg: np.ndarray
    same_skeleton: bool

    def __post_init__(self) -> None:
        n = int(self.n_frames)
        shapes = {"rms_per_frame": (n,), "rms_per_channel": (len(POSE_CHANNELS),),
                  "rms_per_joint": (len(EVALUATED_JOINTS),),
                  "rms_per_group": (len(LIMB_GROUPS),), "geodesic_per_frame": (n,),
                  "geodesic_per_joint": (len(EVALUATED_JOINTS),), "mpjpe_per_frame": (n,),
                  "mpjpe_per_joint": (len(EVALUATED_JOINTS),), "heading_per_frame": (n,),
                  "heading_estimate_deg": (n,), "heading_truth_deg": (n,)}
        for name, shape in shapes.items():
            arr = _frozen(getattr(self, name))
            if arr.shape != shape:
                raise ValueError(f"Evaluation: {name} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)

    def __repr__(self) -> str:
        return (f"Evaluation(n_frames={self.n_frames}, rms_deg={self.rms_deg:.3f}, "
                f"geodesic_deg={self.geodesic_deg:.3f}, mpjpe_mm={self.mpjpe_mm:.2f}, "
                f"heading_deg={self.heading_deg:.3f})")

    @property
    def joints(self) -> tuple[str, ...]:
        """The 18 evaluated joints (row order of the per-joint arrays)."""
        return EVALUATED_JOINTS

    @property
    def channels(self) -> tuple[str, ...]:
        """The 40 evaluated channels (order of ``rms_per_channel``)."""
        return POSE_CHANNELS

    @property
    def groups(self) -> tuple[str, ...]:
        """The five limb groups (order of ``rms_per_group``)."""
        return tuple(LIMB_GROUPS)

    def summary(self) -> str:
        """A few lines: the four metrics (module docstring) and what was compared."""
        lines = [
            f"estimate: {self.estimate_source or '(in memory)'}",
            f"truth:    {self.truth_source or '(in memory)'} ({self.n_frames} frames at "
            f"{self.fps:g} fps{'' if self.same_skeleton else ', a different skeleton'})",
            f"mean RMS joint-angle error: {self.rms_deg:8.3f} deg  ({len(POSE_CHANNELS)} "
            f"channels, differences wrapped to [-180, 180); {self.rms_seen_deg:.3f} without "
            "the wrist twists)",
            "  per limb group (deg):     " + ", ".join(
                f"{g} {v:.2f}" for g, v in zip(LIMB_GROUPS, self.rms_per_group, strict=True)),
            f"mean geodesic error:        {self.geodesic_deg:8.3f} deg  "
            f"({len(EVALUATED_JOINTS)} joints, local rotations)",
            f"MPJPE, root aligned:        {self.mpjpe_mm:8.2f} mm   (translation and heading "
            f"aligned; {self.mpjpe_pose_mm:.2f} mm with the root tilt aligned too, "
            f"{self.mpjpe_root_mm:.2f} mm with the estimate's root orientation)",
            f"heading error:              {self.heading_deg:8.3f} deg  "
            f"({100 * self.turned_share:.1f}% of frames over {TURNED_DEG:g} deg off)",
        ]
        return "\n".join(lines)

    def table(self) -> str:
        """Per-joint markdown table: joint, RMS (deg), geodesic (deg), MPJPE (mm)."""
        rows = ["| joint | RMS (deg) | geodesic (deg) | MPJPE (mm) |",
                "|---|---:|---:|---:|"]
        for j, name in enumerate(EVALUATED_JOINTS):
            rows.append(f"| {name} | {self.rms_per_joint[j]:.2f} | "
                        f"{self.geodesic_per_joint[j]:.2f} | {self.mpjpe_per_joint[j]:.1f} |")
        rows.append(f"| **mean** | {self.rms_deg:.2f} | {self.geodesic_deg:.2f} | "
                    f"{self.mpjpe_mm:.1f} |")
        return "\n".join(rows)

    def to_dict(self) -> dict[str, Any]:
        """Everything as plain JSON values (floats, lists, dicts)."""
        per_joint = {
            name: {"rms_deg": float(self.rms_per_joint[j]),
                   "geodesic_deg": float(self.geodesic_per_joint[j]),
                   "mpjpe_mm": float(self.mpjpe_per_joint[j])}
            for j, name in enumerate(EVALUATED_JOINTS)
        }
        return {
            "estimate": self.estimate_source,
            "truth": self.truth_source,
            "n_frames": int(self.n_frames),
            "fps": float(self.fps),
            "same_skeleton": bool(self.same_skeleton),
            "rms_deg": float(self.rms_deg),
            "geodesic_deg": float(self.geodesic_deg),
            "mpjpe_mm": float(self.mpjpe_mm),
            "mpjpe_pose_mm": float(self.mpjpe_pose_mm),
            "mpjpe_root_mm": float(self.mpjpe_root_mm),
            "heading_deg": float(self.heading_deg),
            "turned_share": float(self.turned_share),
            "rms_seen_deg": float(self.rms_seen_deg),
            "per_group_rms_deg": {g: float(v) for g, v in zip(LIMB_GROUPS, self.rms_per_group,
                                                              strict=True)},
            "per_joint": per_joint,
            "per_channel_rms_deg": {c: float(v) for c, v in zip(POSE_CHANNELS,
                                                                self.rms_per_channel,
                                                                strict=True)},
            "per_frame": {
                "rms_deg": self.rms_per_frame.tolist(),
                "geodesic_deg": self.geodesic_per_frame.tolist(),
                "mpjpe_mm": self.mpjpe_per_frame.tolist(),
                "heading_error_deg": self.heading_per_frame.tolist(),
                "heading_estimate_deg": self.heading_estimate_deg.tolist(),
                "heading_truth_deg": self.heading_truth_deg.tolist(),
            },
            "method": {
                "rms": "per-frame RMS over the 40 POSE_CHANNELS (wrapped to [-180, 180)), "
                       "mean over frames",
                "geodesic": "angle of M_est^T M_true, M = local rotation of the joint's "
                            "channel values; root excluded",
                "mpjpe": "18 evaluated joints on the truth's skeleton, root translation and "
                         "heading aligned (estimate's tilt kept)",
                "mpjpe_pose": "the same with the whole root rotation aligned",
                "mpjpe_root": "the same with the translation aligned only (estimate's heading "
                              "and tilt)",
                "heading": "absolute wrapped difference of the root yaw about +z",
                "turned_share": f"share of frames with a heading error over {TURNED_DEG:g} deg",
                "rms_seen": "rms over the channels less " + ", ".join(UNSEEN_CHANNELS),
            },
        }


def _source(motion: Motion, default: str) -> str:
    return motion.source or motion.skeleton.source or default


def _pose_ready(motion: Motion) -> bool:
    """Whether ``mocap.pose_vector`` can read the motion (CMU ASF channels)."""
    try:
        mocap.pose_vector(motion.slice(0, 1))
    except MocapFormatError:
        return False
    return True


def _onto_asf(motion: Motion, reference: Skeleton, what: str) -> Motion:
    """``motion`` on the ASF ``reference`` (no-op if it already has CMU ASF channels)."""
    if _pose_ready(motion):
        return motion
    try:
        mocap.joint_indices(motion.skeleton.names)
    except KeyError as exc:
        raise ValueError(f"{what}: not a CMU skeleton ({exc.args[0]}); evaluation needs the "
                         "evaluated joints under their ASF or cgspeed names") from None
    # strict=False: bones outside the evaluated set (fingers, thumbs) may be absent in a BVH.
    converted = mocap.to_skeleton(motion, reference, strict=False)
    return converted.replace(source=motion.source)


def _rest_pose(skeleton: Skeleton) -> np.ndarray:
    """``(19, 3)`` rest positions (all channels zero) of the evaluated joints, root-relative."""
    rest = _positions(Motion(skeleton=skeleton, values=np.zeros((1, skeleton.n_channels)),
                             fps=1.0))[0]
    return rest - rest[0]


def _same_skeleton(a: Skeleton, b: Skeleton) -> bool:
    """Whether the evaluated joints sit at the same rest positions (ASF or BVH alike)."""
    try:
        return bool(np.allclose(_rest_pose(a), _rest_pose(b), rtol=0.0, atol=SAME_SKELETON_M))
    except KeyError:  # not a CMU skeleton at all
        return False


def _local_rotations(angles_rad: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``(n_frames, 18, 3, 3)`` local rotation ``M`` of each evaluated joint from its channels,
    composed in the skeleton's own rotation order for that bone."""
    column = {c: k for k, c in enumerate(POSE_CHANNELS)}
    bones = mocap.joint_indices(skeleton, EVALUATED_JOINTS)
    out = np.empty((angles_rad.shape[0], len(EVALUATED_JOINTS), 3, 3))
    for j, (joint, b) in enumerate(zip(EVALUATED_JOINTS, bones, strict=True)):
        order = skeleton.bones[b].rotation_order  # the pose dofs are exactly its rotation dofs
        cols = [column[f"{joint}.r{axis}"] for axis in order]
        out[:, j] = mocap.euler_to_matrix(np.rad2deg(angles_rad[:, cols]), order)
    return out


def _per_joint_rms(per_channel: np.ndarray) -> np.ndarray:
    """RMS over each joint's channels of the per-channel RMS (= RMS over channels and frames)."""
    out, k = [], 0
    for dofs in POSE_DOFS.values():
        out.append(np.sqrt(np.mean(per_channel[k:k + len(dofs)] ** 2)))
        k += len(dofs)
    return np.array(out)


def _per_group_rms(per_channel: np.ndarray) -> np.ndarray:
    """RMS over each limb group's channels of the per-channel RMS."""
    return np.array([np.sqrt(np.mean(per_channel[mocap.channel_indices(joints)] ** 2))
                     for joints in LIMB_GROUPS.values()])


def _seen_rms(angles_est: np.ndarray, angles_tru: np.ndarray) -> float:
    """Mean over frames of the RMS over the channels less ``UNSEEN_CHANNELS``."""
    seen = [k for k, c in enumerate(POSE_CHANNELS) if c not in UNSEEN_CHANNELS]
    return joint_angle_error(angles_est[:, seen], angles_tru[:, seen]).mean


def _positions(motion: Motion) -> np.ndarray:
    """``(n_frames, 19, 3)`` world positions: the root, then the 18 evaluated joints."""
    kin = mocap.forward_kinematics(motion)
    idx = np.concatenate([[0], mocap.joint_indices(kin.names, EVALUATED_JOINTS)])
    return kin.positions[:, idx]


def evaluate(estimate: Motion, truth: Motion, *, skeleton: Skeleton | None = None) -> Evaluation:
    """Score ``estimate`` against ``truth`` frame by frame (see the module docstring).

    Parameters
    ----------
    estimate, truth : mocap.Motion
        The same number of frames (frame ``i`` is compared with frame ``i``); CMU ASF channels,
        or a BVH with CMU (or cgspeed) joint names, converted onto an ASF skeleton.
    skeleton : mocap.Skeleton, optional
        The ASF skeleton to convert a non-ASF motion onto; default the truth's if it is an ASF
        one, else the estimate's.

    Returns
    -------
    Evaluation

    Raises
    ------
    ValueError
        Different frame counts (naming both sources), or neither motion on an ASF skeleton and
        no ``skeleton`` given.
    """
    est_name, tru_name = _source(estimate, "the estimate"), _source(truth, "the ground truth")
    if estimate.n_frames != truth.n_frames:
        raise ValueError(f"{est_name}: has {estimate.n_frames} frames but the ground truth "
                         f"{tru_name} has {truth.n_frames}; frame i of the estimate must be "
                         "capture frame i")
    if truth.n_frames == 0:
        raise ValueError(f"{tru_name}: no frames to evaluate")
    if skeleton is None:
        for motion in (truth, estimate):
            if _pose_ready(motion):
                skeleton = motion.skeleton
                break
        else:
            raise ValueError(f"{est_name} and {tru_name}: neither is on a CMU ASF skeleton; pass "
                             "the ASF to compare channels on (CLI: --skeleton X.asf)")
    est = _onto_asf(estimate, skeleton, est_name)
    tru = _onto_asf(truth, skeleton, tru_name)

    angles_est, angles_tru = mocap.pose_vector(est), mocap.pose_vector(tru)
    angle = joint_angle_error(angles_est, angles_tru)
    geo = geodesic_error(_local_rotations(angles_est, est.skeleton),
                         _local_rotations(angles_tru, tru.skeleton))

    # Re-pose the truth's skeleton with the estimated channels, at the truth's root position
    # and heading: translation and heading aligned by construction.
    pos_tru, heading_tru, tilt_tru = mocap.root_trajectory(tru)
    _, heading_est, tilt_est = mocap.root_trajectory(est)
    posed = mocap.with_pose_vector(tru, angles_est)
    truth_positions = _positions(tru)
    dist = mpjpe(_positions(mocap.with_root(posed, pos_tru, heading_tru, tilt=tilt_est)),
                 truth_positions, root=0)
    dist_pose = mpjpe(_positions(mocap.with_root(posed, pos_tru, heading_tru, tilt=tilt_tru)),
                      truth_positions, root=0)
    dist_root = mpjpe(_positions(mocap.with_root(posed, pos_tru, heading_est, tilt=tilt_est)),
                      truth_positions, root=0)
    head = heading_error(heading_est, heading_tru)

    return Evaluation(
        estimate_source=estimate.source,
        truth_source=truth.source,
        n_frames=truth.n_frames,
        fps=truth.fps,
        rms_deg=angle.mean,
        rms_per_frame=angle.per_frame,
        rms_per_channel=angle.per_channel,
        rms_per_joint=_per_joint_rms(angle.per_channel),
        rms_per_group=_per_group_rms(angle.per_channel),
        rms_seen_deg=_seen_rms(angles_est, angles_tru),
        geodesic_deg=geo.mean,
        geodesic_per_frame=geo.per_frame,
        geodesic_per_joint=geo.per_joint,
        mpjpe_mm=dist.mean,
        mpjpe_per_frame=dist.per_frame,
        mpjpe_per_joint=dist.per_joint[1:],  # drop the root (0 by alignment)
        mpjpe_pose_mm=dist_pose.mean,
        mpjpe_root_mm=dist_root.mean,
        heading_deg=head.mean,
        turned_share=float(np.mean(head.per_frame > TURNED_DEG)),
        heading_per_frame=head.per_frame,
        heading_estimate_deg=wrap_degrees(np.rad2deg(heading_est)),
        heading_truth_deg=wrap_degrees(np.rad2deg(heading_tru)),
        same_skeleton=_same_skeleton(estimate.skeleton, truth.skeleton),
    )


def read_estimate(path: str | os.PathLike, *,
                  skeleton: Skeleton | str | os.PathLike | None = None,
                  fps: float | None = None) -> Motion:
    """Read an estimate written by ``volpose track`` (or any ``.bvh`` / ``.amc``).

    Parameters
    ----------
    path : path-like
        ``.bvh`` or ``.amc``.
    skeleton : path-like, optional
        The ASF of an AMC. Default: ``<stem>.asf`` beside it (what
        :func:`tracker.output.write_estimate` writes for non-CMU names), else the CMU-named
        file or ``skeleton.asf`` (:func:`mocap.find_skeleton`). Ignored for a BVH.
    fps : float, optional
        Frame rate to give an AMC (it stores none) or to override a BVH's.

    Returns
    -------
    mocap.Motion
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".bvh", ".amc"):
        raise ValueError(f"{path}: cannot read an estimate of type {suffix or '(no suffix)'!r}; "
                         "use a .bvh or .amc file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: estimate not found; check the path")
    if suffix == ".amc" and skeleton is None:
        beside = path.with_suffix(".asf")
        skeleton = beside if beside.is_file() else mocap.find_skeleton(path)
    return mocap.read_motion(path, skeleton=skeleton, fps=fps)


def evaluate_files(estimate_path: str | os.PathLike, capture_path: str | os.PathLike, *,
                   skeleton: str | os.PathLike | None = None) -> Evaluation:
    """Score an estimate file against a capture folder's ground truth.

    Parameters
    ----------
    estimate_path : path-like
        ``.bvh`` or ``.amc`` (its ASF found as in :func:`read_estimate`), one frame per
        capture frame.
    capture_path : path-like
        A capture folder with ground truth (``poses.amc`` + ``skeleton.asf``, or
        ``poses.bvh``).
    skeleton : path-like, optional
        An ASF: the skeleton of an AMC estimate, or the one to convert BVH channels onto.

    Returns
    -------
    Evaluation
    """
    from carve.capture import open_capture  # lazily: evaluate() itself needs no capture I/O

    capture = open_capture(capture_path)
    truth = capture.ground_truth()
    if truth is None:
        raise ValueError(f"{capture.root}: the capture has no ground truth (poses.amc + "
                         "skeleton.asf, or poses.bvh); evaluate against a capture that has one")
    path = Path(estimate_path)
    reference = None
    if skeleton is not None:
        reference = mocap.read_asf(skeleton)
    estimate = read_estimate(path, skeleton=reference if path.suffix.lower() == ".amc" else None,
                             fps=capture.fps if path.suffix.lower() == ".amc" else None)
    return evaluate(estimate, truth, skeleton=reference)


def write_metrics_json(evaluation: Evaluation, path: str | os.PathLike, *,
                       floors: Any = None) -> Path:
    """Write :meth:`Evaluation.to_dict` as JSON, atomically (``volpose eval --json``).

    Parameters
    ----------
    evaluation : Evaluation
    path : path-like
    floors : tracker.baselines.PoseFloors, optional
        Written under ``"floors"`` (degrees) when given.

    Returns
    -------
    Path
    """
    from carve.files import atomic_text

    doc = evaluation.to_dict()
    if floors is not None:
        doc["floors"] = floors.to_dict()
    return atomic_text(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
