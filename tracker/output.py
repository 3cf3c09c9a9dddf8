"""Pose output: a tracker's per-frame estimates as BVH/AMC motion files and a per-frame JSON.

A tracker produces, for every capture frame ``i``, a pose vector (the 40 ``mocap.POSE_CHANNELS``
in radians, in the training subject's ASF channel space), a root heading (the azimuth search),
a root position (from the hull), a confidence and the latent estimate, or nothing at all for a
frame it had to skip (an empty hull). :class:`PoseEstimates` holds these arrays;
:func:`estimates_to_motion` turns them into a :class:`mocap.Motion` on an ASF skeleton (the
training subject's, or the user's ``--skeleton``), :func:`write_estimate` writes that motion as
``.bvh`` or ``.amc`` (+ ``.asf``), and :func:`write_frames_json` writes the per-frame record
(``volpose track --json``; docs/formats.md, "Tracking output"). Every file is written through
:func:`carve.files.atomic_output` (re-exported here with :func:`carve.files.atomic_text`).

Frame ``i`` of every output is capture frame ``i``. A frame without an estimate repeats the
last estimate in the motion (before the first estimate: the first one that exists; with no
estimate at all: the rest pose at the origin) and is flagged ``has_estimate: false`` in the
JSON.

Examples
--------
>>> import numpy as np, mocap
>>> sk = mocap.read_asf(mocap.shipped("05.asf"))
>>> est = PoseEstimates(angles=np.zeros((3, 40)), heading=np.zeros(3),
...                     root_position=np.tile([0.0, 0.0, 1.0], (3, 1)),
...                     has_estimate=np.array([True, False, True]), confidence=np.ones(3),
...                     latent=np.zeros((3, 2)))
>>> estimates_to_motion(est, sk, fps=30.0).n_frames
3
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import mocap
from carve.files import atomic_output, atomic_text
from mocap import Motion, Skeleton

__all__ = [
    "PoseEstimates",
    "MOTION_SUFFIXES",
    "POSITION_SUFFIXES",
    "ESTIMATE_SUFFIXES",
    "estimates_to_motion",
    "joint_positions",
    "skeleton_path_for",
    "write_estimate",
    "frames_record",
    "write_frames_json",
    "jsonable",
    "atomic_output",
    "atomic_text",
]

#: Joint-angle formats :func:`write_estimate` writes (and ``volpose eval`` reads).
MOTION_SUFFIXES: tuple[str, ...] = (".bvh", ".amc")
#: Joint-position formats :func:`write_estimate` writes (mocap.trc: millimetres, world frame).
POSITION_SUFFIXES: tuple[str, ...] = (".trc", ".c3d")
#: Every suffix :func:`write_estimate` writes.
ESTIMATE_SUFFIXES: tuple[str, ...] = MOTION_SUFFIXES + POSITION_SUFFIXES

_N_POSE = len(mocap.POSE_CHANNELS)


def _array(value, dtype, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    """``value`` as a read-only array of ``dtype`` whose shape matches ``shape`` (None: any)."""
    arr = np.array(value, dtype=dtype)
    if arr.ndim != len(shape) or any(
            s is not None and a != s for a, s in zip(arr.shape, shape, strict=True)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"PoseEstimates: {name} must have shape {want}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class PoseEstimates:
    """A tracker's per-frame output (frame ``i`` = capture frame ``i``).

    Values of frames without an estimate are ignored (they may be NaN).

    Parameters
    ----------
    angles : (n_frames, 40) float64
        Pose vectors in radians, ``mocap.POSE_CHANNELS`` order.
    heading : (n_frames,) float64
        Root heading in radians about world +z (``mocap.root_trajectory``'s convention).
    root_position : (n_frames, 3) float64
        Root position in world metres, z up.
    has_estimate : (n_frames,) bool
        False for frames the tracker could not estimate (empty or degenerate hull).
    confidence : (n_frames,) float64
        The tracker's per-frame confidence.
    latent : (n_frames, q) float64
        Latent estimate ``x_hat`` of each frame.
    tilt : (n_frames, 3, 3) float64, optional
        Residual root rotation (pitch and roll, ``mocap.root_trajectory``); default identity.
    extras : mapping of str to (n_frames, ...) arrays, optional
        More per-frame values to report in the JSON (e.g. ``"flag"``, ``"ess"``).
    """

    angles: np.ndarray
    heading: np.ndarray
    root_position: np.ndarray
    has_estimate: np.ndarray
    confidence: np.ndarray
    latent: np.ndarray
    tilt: np.ndarray | None = None
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        angles = _array(self.angles, np.float64, (None, _N_POSE), "angles")
        n = angles.shape[0]
        set_(self, "angles", angles)
        set_(self, "heading", _array(self.heading, np.float64, (n,), "heading"))
        set_(self, "root_position", _array(self.root_position, np.float64, (n, 3),
                                           "root_position"))
        has = np.asarray(self.has_estimate)
        if has.dtype != np.bool_:
            raise ValueError(f"PoseEstimates: has_estimate must be bool, got {has.dtype}")
        set_(self, "has_estimate", _array(has, np.bool_, (n,), "has_estimate"))
        set_(self, "confidence", _array(self.confidence, np.float64, (n,), "confidence"))
        set_(self, "latent", _array(self.latent, np.float64, (n, None), "latent"))
        if self.tilt is not None:
            set_(self, "tilt", _array(self.tilt, np.float64, (n, 3, 3), "tilt"))
        extras = {}
        for key, value in dict(self.extras).items():
            arr = np.array(value)
            if arr.ndim == 0 or arr.shape[0] != n:
                raise ValueError(f"PoseEstimates: extras[{key!r}] must have n_frames={n} rows, "
                                 f"got shape {arr.shape}")
            arr.flags.writeable = False
            extras[str(key)] = arr
        set_(self, "extras", extras)
        used = [("angles", self.angles), ("heading", self.heading),
                ("root_position", self.root_position)]
        if self.tilt is not None:
            used.append(("tilt", self.tilt))
        for name, arr in used:
            bad = ~np.all(np.isfinite(arr.reshape(n, -1)), axis=1) & self.has_estimate
            if bad.any():
                raise ValueError(f"PoseEstimates: {name} of frame {int(np.argmax(bad))} is not "
                                 "finite but the frame has an estimate; set has_estimate False "
                                 "for frames the tracker could not estimate")

    def __repr__(self) -> str:
        return (f"PoseEstimates(n_frames={self.n_frames}, n_estimated={self.n_estimated}, "
                f"latent_dim={self.latent.shape[1]})")

    @property
    def n_frames(self) -> int:
        return int(self.angles.shape[0])

    @property
    def n_estimated(self) -> int:
        """Number of frames with an estimate."""
        return int(self.has_estimate.sum())


def _fill_index(has_estimate: np.ndarray) -> np.ndarray | None:
    """For each frame, the frame whose estimate it shows: itself, else the last estimated one
    before it, else the first estimated one; None when no frame has an estimate."""
    if not has_estimate.any():
        return None
    idx = np.where(has_estimate, np.arange(has_estimate.size), -1)
    idx = np.maximum.accumulate(idx)  # last estimate so far (-1 before the first)
    idx[idx < 0] = int(np.argmax(has_estimate))
    return idx


def estimates_to_motion(estimates: PoseEstimates, skeleton: Skeleton, *, fps: float) -> Motion:
    """The estimates as a motion on an ASF skeleton.

    Every channel outside ``mocap.POSE_CHANNELS`` and the root is zero (the rest pose of the
    clavicles, hands, fingers, thumbs and toes, which are not estimated). The root gets the
    estimated position and heading and the tilt of ``estimates.tilt`` (identity if None).

    Parameters
    ----------
    estimates : PoseEstimates
    skeleton : mocap.Skeleton
        A CMU ASF skeleton (the training subject's, or the user's ``--skeleton``); the angles
        are applied to its bones. For a BVH skeleton, convert the result with
        ``mocap.to_skeleton``.
    fps : float
        Frame rate of the capture.

    Returns
    -------
    mocap.Motion
        ``estimates.n_frames`` frames; frames without an estimate repeat the last estimate
        (before the first estimate: the first one; with none at all: the rest pose at the
        world origin).
    """
    n = estimates.n_frames
    if n == 0:
        raise ValueError("estimates_to_motion: no frames to write")
    idx = _fill_index(estimates.has_estimate)
    tilt = np.broadcast_to(np.eye(3), (n, 3, 3)) if estimates.tilt is None else estimates.tilt
    if idx is None:
        angles, heading = np.zeros((n, _N_POSE)), np.zeros(n)
        position, tilt = np.zeros((n, 3)), np.broadcast_to(np.eye(3), (n, 3, 3))
    else:
        angles, heading = estimates.angles[idx], estimates.heading[idx]
        position, tilt = estimates.root_position[idx], tilt[idx]
    template = Motion(skeleton=skeleton, values=np.zeros((1, skeleton.n_channels)), fps=fps)
    motion = mocap.with_pose_vector(template, angles)
    return mocap.with_root(motion, position, heading, tilt=tilt)


def skeleton_path_for(amc: str | os.PathLike) -> Path:
    """Where :func:`write_estimate` puts the ASF of an AMC.

    The CMU name when the AMC's stem has one (``05_02.amc`` -> ``05.asf``), which is where
    ``mocap.read_motion`` looks; otherwise ``<stem>.asf`` (``estimate.amc`` ->
    ``estimate.asf``), which :func:`tracker.evaluation.read_estimate` also finds.

    Parameters
    ----------
    amc : path-like

    Returns
    -------
    Path
    """
    amc = Path(amc)
    stem = amc.stem.split("_")[0] if "_" in amc.stem and amc.stem.split("_")[0] else amc.stem
    return amc.with_name(stem + ".asf")


def _check_suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in ESTIMATE_SUFFIXES:
        raise ValueError(f"{path}: cannot write motion as {suffix or '(no suffix)'!r}; use one "
                         f"of {', '.join(ESTIMATE_SUFFIXES)}")
    return suffix


def joint_positions(estimates: PoseEstimates, skeleton: Skeleton, *, fps: float
                    ) -> tuple[list[str], np.ndarray]:
    """The joints' world positions of the estimates: forward kinematics of
    :func:`estimates_to_motion` on ``skeleton``.

    Returns
    -------
    names : list of str
        The skeleton's joints (the root first).
    positions : (n_frames, n_joints, 3) float64
        Metres, z up, in the capture's world frame; a frame without an estimate repeats the
        last estimate (as the motion file does).
    """
    kin = mocap.forward_kinematics(estimates_to_motion(estimates, skeleton, fps=fps))
    return list(kin.names), np.asarray(kin.positions, np.float64)


def write_estimate(estimates: PoseEstimates, path: str | os.PathLike, skeleton: Skeleton, *,
                   fps: float) -> Path:
    """Write the estimates, atomically, in the format of the suffix: joint angles as ``.bvh``
    or ``.amc``, or joint positions (:func:`joint_positions`) as ``.trc`` or ``.c3d``
    (millimetres, world frame, z up; :mod:`mocap.trc`).

    An ``.amc`` also gets its skeleton written beside it (:func:`skeleton_path_for`), and the
    AMC's ``#!OML:ASF`` header names that file.

    Parameters
    ----------
    estimates : PoseEstimates
    path : path-like
        ``*.bvh``, ``*.amc``, ``*.trc`` or ``*.c3d``.
    skeleton : mocap.Skeleton
        ASF skeleton the angles are applied to (see :func:`estimates_to_motion`).
    fps : float
        Capture frame rate.

    Returns
    -------
    Path
        The motion file written.

    Raises
    ------
    ValueError
        An unknown suffix (the message names the path and the allowed suffixes).
    """
    path = Path(path)
    suffix = _check_suffix(path)
    if suffix in POSITION_SUFFIXES:
        from mocap.trc import write_c3d, write_trc

        names, positions = joint_positions(estimates, skeleton, fps=fps)
        write = write_trc if suffix == ".trc" else write_c3d
        return write(path, names, positions, fps=fps)
    if suffix == ".bvh":
        return mocap.write_bvh(estimates_to_motion(estimates, skeleton, fps=fps), path)
    asf = skeleton_path_for(path)
    # The AMC header names the ASF through the skeleton's source.
    skeleton = skeleton.replace(source=str(asf))
    motion = estimates_to_motion(estimates, skeleton, fps=fps)  # fails before anything is written
    mocap.write_asf(skeleton, asf)
    return mocap.write_amc(motion, path)


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON values: arrays and tuples to (nested) lists, numpy scalars to
    Python numbers, paths to strings, non-finite floats to null (JSON has no NaN)."""
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()] if value.ndim else jsonable(value.item())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def frames_record(estimates: PoseEstimates, *, extra: Mapping[str, Any] | None = None,
                  joints: tuple[Sequence[str], np.ndarray] | None = None) -> dict[str, Any]:
    """The document :func:`write_frames_json` writes, as a dict.

    Parameters
    ----------
    estimates : PoseEstimates
    extra : mapping, optional
        Top-level entries added to the document (e.g. ``fps``, the model path, stage timings).
    joints : (names, (n_frames, n_joints, 3) positions in metres), optional
        Joint positions to report per frame (:func:`joint_positions`).

    Returns
    -------
    dict
        ``{"n_frames", "n_estimated", "frames_without_estimate", "angle_channels", **extra,
        "frames": [...]}`` with one entry per frame: ``frame``, ``has_estimate``,
        ``heading_deg``, ``root_position`` (metres), ``confidence``, ``latent``, ``angles_deg``
        (the ``angle_channels``, ``mocap.POSE_CHANNELS``), with ``joints`` also
        ``joint_positions`` (metres, the top-level ``joint_names`` order), and one key per
        ``estimates.extras``. Non-finite numbers are written as null.
    """
    doc: dict[str, Any] = {
        "n_frames": estimates.n_frames,
        "n_estimated": estimates.n_estimated,
        "frames_without_estimate": np.flatnonzero(~estimates.has_estimate).tolist(),
        "angle_channels": list(mocap.POSE_CHANNELS),
    }
    if joints is not None:
        doc["joint_names"] = [str(n) for n in joints[0]]
    reserved = set(doc) | {"frames"}
    clash = reserved & set(extra or {})
    if clash:
        raise ValueError(f"write_frames_json: extra may not redefine {sorted(clash)}")
    doc.update(jsonable(dict(extra or {})))
    heading_deg = np.rad2deg(estimates.heading)
    columns: dict[str, Callable[[int], Any]] = {
        "frame": lambda i: i,
        "has_estimate": lambda i: bool(estimates.has_estimate[i]),
        "heading_deg": lambda i: heading_deg[i],
        "root_position": lambda i: estimates.root_position[i],
        "confidence": lambda i: estimates.confidence[i],
        "latent": lambda i: estimates.latent[i],
        "angles_deg": lambda i: np.rad2deg(estimates.angles[i]),
    }
    if joints is not None:
        positions = np.asarray(joints[1], np.float64)
        if positions.shape != (estimates.n_frames, len(joints[0]), 3):
            raise ValueError(f"write_frames_json: joints must be (names, ({estimates.n_frames}, "
                             f"{len(joints[0])}, 3) positions), got {positions.shape}")
        columns["joint_positions"] = lambda i: positions[i]
    for key, arr in estimates.extras.items():
        if key in columns:
            raise ValueError(f"write_frames_json: extras key {key!r} clashes with a standard "
                             "per-frame field; rename it")
        columns[key] = arr.__getitem__
    doc["frames"] = [{k: jsonable(get(i)) for k, get in columns.items()}
                     for i in range(estimates.n_frames)]
    return doc


def write_frames_json(estimates: PoseEstimates, path: str | os.PathLike, *,
                      extra: Mapping[str, Any] | None = None,
                      joints: tuple[Sequence[str], np.ndarray] | None = None) -> Path:
    """Write the per-frame record (:func:`frames_record`) as JSON, atomically.

    Parameters
    ----------
    estimates : PoseEstimates
    path : path-like
    extra : mapping, optional
        Top-level entries (JSON-serialisable; arrays become lists).
    joints : (names, positions), optional
        Joint positions per frame (:func:`frames_record`).

    Returns
    -------
    Path
    """
    text = json.dumps(frames_record(estimates, extra=extra, joints=joints), indent=1,
                      allow_nan=False)
    return atomic_text(path, text + "\n")

