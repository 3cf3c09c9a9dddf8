"""The evaluated joint set, the pose vector, the root trajectory, and skeleton conversion.

The pose vector is the 40 CMU ASF rotation channels of the 18 evaluated
bones (``POSE_CHANNELS``), in radians: lowerback, upperback, thorax, lowerneck, upperneck,
head (3 each), l/r humerus (3), l/r radius (rx), l/r wrist (ry), l/r femur (3), l/r tibia (rx),
l/r foot (rx, rz). Clavicles, hands, fingers, thumbs and toes are left out (not really captured).
The root is handled apart: :func:`root_trajectory` splits its world pose into position, heading
(yaw about +z) and the residual tilt; :func:`with_root` puts one back.

A BVH skeleton's joint angles are not ASF channels (a BVH stores ``C M C^-1`` as three Euler
angles, an AMC stores ``M`` in the bone's own dofs). Convert a BVH motion onto the ASF skeleton
with :func:`to_skeleton` first; joint *positions* work directly through
:func:`joint_indices`, which also knows the cgspeed BVH names (``CGSPEED_NAMES``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .kinematics import bone_translations, local_rotations
from .rotations import Y_UP_TO_Z_UP, axis_rotation, euler_to_matrix, matrix_to_euler
from .skeleton import MocapFormatError, Motion, Skeleton

__all__ = [
    "EVALUATED_JOINTS",
    "POSE_DOFS",
    "POSE_CHANNELS",
    "LIMB_GROUPS",
    "UNSEEN_CHANNELS",
    "channel_indices",
    "CGSPEED_NAMES",
    "joint_indices",
    "pose_vector",
    "with_pose_vector",
    "root_trajectory",
    "with_root",
    "to_skeleton",
]

#: Rotation dofs of each evaluated bone (CMU ASF), in the pose vector's order (POSE_CHANNELS).
POSE_DOFS: dict[str, tuple[str, ...]] = {
    "lowerback": ("rx", "ry", "rz"),
    "upperback": ("rx", "ry", "rz"),
    "thorax": ("rx", "ry", "rz"),
    "lowerneck": ("rx", "ry", "rz"),
    "upperneck": ("rx", "ry", "rz"),
    "head": ("rx", "ry", "rz"),
    "lhumerus": ("rx", "ry", "rz"),
    "rhumerus": ("rx", "ry", "rz"),
    "lradius": ("rx",),
    "rradius": ("rx",),
    "lwrist": ("ry",),
    "rwrist": ("ry",),
    "lfemur": ("rx", "ry", "rz"),
    "rfemur": ("rx", "ry", "rz"),
    "ltibia": ("rx",),
    "rtibia": ("rx",),
    "lfoot": ("rx", "rz"),
    "rfoot": ("rx", "rz"),
}

#: The 18 evaluated joints (CMU ASF bone names).
EVALUATED_JOINTS: tuple[str, ...] = tuple(POSE_DOFS)

#: The 40 pose-vector channels, ``"bone.dof"``.
POSE_CHANNELS: tuple[str, ...] = tuple(f"{b}.{d}" for b, dofs in POSE_DOFS.items() for d in dofs)

#: The evaluated joints in five limb groups (spine and head, each arm, each leg): the units
#: the evaluation breaks errors down by and the pose regression picks poses for.
LIMB_GROUPS: dict[str, tuple[str, ...]] = {
    "spine+head": ("lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head"),
    "left arm": ("lhumerus", "lradius", "lwrist"),
    "right arm": ("rhumerus", "rradius", "rwrist"),
    "left leg": ("lfemur", "ltibia", "lfoot"),
    "right leg": ("rfemur", "rtibia", "rfoot"),
}

#: Channels a visual hull cannot show: the forearm's twist about its own axis turns a
#: near-cylinder in place. They stay in the headline 40-channel metric and are also reported
#: apart (``Evaluation.rms_seen_deg`` leaves them out).
UNSEEN_CHANNELS: tuple[str, ...] = ("lwrist.ry", "rwrist.ry")


def channel_indices(joints: Sequence[str]) -> np.ndarray:
    """Columns of the pose vector (``POSE_CHANNELS`` order) that belong to ``joints``.

    Parameters
    ----------
    joints : sequence of str
        Evaluated joints (keys of ``POSE_DOFS``), e.g. a value of ``LIMB_GROUPS``.

    Returns
    -------
    (n,) int64
        Increasing column indices.
    """
    unknown = [j for j in joints if j not in POSE_DOFS]
    if unknown:
        raise KeyError(f"not evaluated joints: {', '.join(unknown)}; choose from "
                       f"{', '.join(POSE_DOFS)}")
    wanted = set(joints)
    return np.array([k for k, c in enumerate(POSE_CHANNELS) if c.split(".")[0] in wanted],
                    dtype=np.int64)


#: CMU ASF bone name -> cgspeed BVH joint name(s) (mocap/data/README.md).
CGSPEED_NAMES: dict[str, tuple[str, ...]] = {
    "root": ("Hips",),
    "lhipjoint": ("LHipJoint",), "rhipjoint": ("RHipJoint",),
    "lfemur": ("LeftUpLeg",), "rfemur": ("RightUpLeg",),
    "ltibia": ("LeftLeg",), "rtibia": ("RightLeg",),
    "lfoot": ("LeftFoot",), "rfoot": ("RightFoot",),
    "ltoes": ("LeftToeBase",), "rtoes": ("RightToeBase",),
    "lowerback": ("LowerBack",), "upperback": ("Spine",), "thorax": ("Spine1",),
    "lowerneck": ("Neck",), "upperneck": ("Neck1",), "head": ("Head",),
    "lclavicle": ("LeftShoulder",), "rclavicle": ("RightShoulder",),
    "lhumerus": ("LeftArm",), "rhumerus": ("RightArm",),
    "lradius": ("LeftForeArm",), "rradius": ("RightForeArm",),
    "lwrist": ("LeftHand",), "rwrist": ("RightHand",),
    "lhand": ("LeftFingerBase",), "rhand": ("RightFingerBase",),
    "lfingers": ("LFingers", "LeftHandIndex1"), "rfingers": ("RFingers", "RightHandIndex1"),
    "lthumb": ("LThumb", "LeftHandThumb"), "rthumb": ("RThumb", "RightHandThumb"),
}

_A = Y_UP_TO_Z_UP


def _resolve(names: Sequence[str], bone: str) -> int | None:
    """Index of ASF bone ``bone`` in ``names``, directly or through ``CGSPEED_NAMES``."""
    if bone in names:
        return list(names).index(bone)
    for alias in CGSPEED_NAMES.get(bone, ()):
        if alias in names:
            return list(names).index(alias)
    return None


def joint_indices(names: Sequence[str] | Skeleton, joints: Sequence[str] = EVALUATED_JOINTS
                  ) -> np.ndarray:
    """Indices of ``joints`` (ASF names) among ``names`` (ASF or cgspeed BVH names).

    Parameters
    ----------
    names : sequence of str or Skeleton
        E.g. ``Kinematics.names``.
    joints : sequence of str
        ASF bone names (default: the 18 evaluated joints).

    Returns
    -------
    (len(joints),) int64
    """
    names = names.names if isinstance(names, Skeleton) else tuple(names)
    out = []
    for j in joints:
        i = _resolve(names, j)
        if i is None:
            raise KeyError(f"joint {j!r} (or its cgspeed name) not among {', '.join(names)}")
        out.append(i)
    return np.array(out, dtype=np.int64)


def _pose_columns(skeleton: Skeleton) -> np.ndarray:
    where = skeleton.source or skeleton.name
    cols = []
    for bone, dofs in POSE_DOFS.items():
        i = _resolve(skeleton.names, bone)
        if i is None:
            raise MocapFormatError(f"{where}: the skeleton has no bone {bone!r}; the pose vector "
                                   "needs a CMU ASF skeleton (or convert with mocap.to_skeleton)")
        b = skeleton.bones[i]
        rot = tuple(sorted(d for d in b.dofs if d[0] == "r"))
        if rot != tuple(sorted(dofs)):
            raise MocapFormatError(
                f"{where}: bone {b.name!r} has rotation dofs {rot}, the pose vector needs "
                f"{dofs} (CMU ASF channels); convert the motion first with "
                "mocap.to_skeleton(motion, mocap.read_asf(...))"
            )
        start = skeleton.channel_slice(i).start
        cols += [start + b.dofs.index(d) for d in dofs]
    return np.array(cols, dtype=np.int64)


def pose_vector(motion: Motion) -> np.ndarray:
    """The 40 evaluated channels of every frame, in radians.

    Parameters
    ----------
    motion : Motion
        On a CMU ASF skeleton (bone names direct or cgspeed, channels as in ``POSE_DOFS``).

    Returns
    -------
    (n_frames, 40) float64
        Columns in ``POSE_CHANNELS`` order.
    """
    return np.deg2rad(motion.values[:, _pose_columns(motion.skeleton)])


def _broadcast_template(motion: Motion, n: int, what: str) -> np.ndarray:
    if motion.n_frames == n:
        return motion.values.copy()
    if motion.n_frames == 1:
        return np.repeat(motion.values, n, axis=0)
    raise ValueError(f"{what}: got {n} frames for a template of {motion.n_frames} frames; pass "
                     "a template with the same number of frames or a single frame")


def with_pose_vector(motion: Motion, angles: np.ndarray) -> Motion:
    """Insert pose vectors into a template motion.

    Parameters
    ----------
    motion : Motion
        Template: every channel not in ``POSE_CHANNELS`` is taken from it. It has either
        ``n_frames`` frames or a single frame (repeated).
    angles : (n_frames, 40) float
        Radians, ``POSE_CHANNELS`` order.

    Returns
    -------
    Motion
        ``n_frames`` frames, same skeleton and fps.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] != len(POSE_CHANNELS):
        raise ValueError(f"with_pose_vector: angles must have shape (n_frames, "
                         f"{len(POSE_CHANNELS)}), got {angles.shape}")
    cols = _pose_columns(motion.skeleton)
    values = _broadcast_template(motion, angles.shape[0], "with_pose_vector")
    values[:, cols] = np.rad2deg(angles)
    return motion.replace(values=values)


def _root_rotations(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World rotation ``(n, 3, 3)`` and world position ``(n, 3)`` (metres) of the root bone."""
    sk = motion.skeleton
    root_values = motion.values[:, sk.channel_slice(0)]
    single = sk.replace(bones=(sk.root,))
    local = local_rotations(single, root_values)[:, 0]
    start = sk.root.offset + bone_translations(single, root_values)[:, 0]
    return _A @ local @ _A.T, (start * sk.metres_per_unit) @ _A.T


def root_trajectory(motion: Motion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split the root's world pose into position, heading and tilt.

    The world rotation of the root is ``Rz(heading) @ tilt`` with heading the yaw of a
    z-y-x decomposition (``heading = atan2(R[1, 0], R[0, 0])``): the azimuth of the root's
    rotated +x axis (a CMU subject's left at rest). Heading 0 is the rest orientation (a CMU
    subject at rest faces world -y).

    Parameters
    ----------
    motion : Motion

    Returns
    -------
    positions : (n_frames, 3) float64
        Root translation in world metres, z up.
    heading : (n_frames,) float64
        Radians about +z, in (-pi, pi].
    tilt : (n_frames, 3, 3) float64
        The residual rotation (pitch and roll).
    """
    rot, pos = _root_rotations(motion)
    heading = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    tilt = axis_rotation("z", -np.rad2deg(heading)) @ rot
    return pos, heading, tilt


def with_root(motion: Motion, positions: np.ndarray, heading: np.ndarray, *,
              tilt: np.ndarray | None = None) -> Motion:
    """Set the root's world position and heading (inverse of :func:`root_trajectory`).

    Parameters
    ----------
    motion : Motion
        Template (``n_frames`` frames or a single frame, repeated); its root tilt is kept
        unless ``tilt`` is given, and all other channels are kept.
    positions : (n_frames, 3) float
        World metres, z up.
    heading : (n_frames,) float
        Radians about +z.
    tilt : (n_frames, 3, 3) float, optional
        Residual rotations; default: the template's.

    Returns
    -------
    Motion
    """
    positions = np.asarray(positions, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    n = positions.shape[0] if positions.ndim == 2 else -1
    if positions.shape != (n, 3) or heading.shape != (n,):
        raise ValueError(f"with_root: positions must be (n_frames, 3) and heading (n_frames,), "
                         f"got {positions.shape} and {heading.shape}")
    sk = motion.skeleton
    root = sk.root
    if sorted(root.dofs) != ["rx", "ry", "rz", "tx", "ty", "tz"]:
        raise ValueError(f"{sk.source or sk.name}: with_root needs a root with 6 channels "
                         f"(tx ty tz rx ry rz), this one has {root.dofs}")
    values = _broadcast_template(motion, n, "with_root")
    if tilt is None:
        _, _, tilt = root_trajectory(motion.replace(values=values))
    tilt = np.broadcast_to(np.asarray(tilt, dtype=np.float64), (n, 3, 3))
    world = axis_rotation("z", np.rad2deg(heading)) @ tilt
    local = _A.T @ world @ _A
    c = euler_to_matrix(root.axis, root.axis_order)
    angles = matrix_to_euler(c.T @ local @ c, root.rotation_order, continuous=True)
    start = (positions @ _A) / sk.metres_per_unit - root.offset
    sl = sk.channel_slice(0)
    for k, axis in enumerate(root.rotation_order):
        values[:, sl.start + root.dofs.index("r" + axis)] = angles[:, k]
    for k, axis in enumerate("xyz"):
        values[:, sl.start + root.dofs.index("t" + axis)] = start[:, k]
    return motion.replace(values=values)


def to_skeleton(motion: Motion, skeleton: Skeleton, *, strict: bool = True) -> Motion:
    """Express ``motion`` in the channels of another skeleton with the same rest pose.

    Bones are matched by name, directly or through ``CGSPEED_NAMES`` (in both directions).
    Each target bone gets ``M = C^-1 L C`` for the source's local rotation ``L``, decomposed
    into its own rotation dofs (exact when representable, a projection otherwise: e.g. a BVH
    written from that ASF converts back exactly). The root's translation is carried over in
    metres. Typical use: a BVH estimate or a cgspeed file onto the CMU ASF skeleton before
    :func:`pose_vector` or :func:`mocap.write_amc`.

    Parameters
    ----------
    motion : Motion
    skeleton : Skeleton
        Target (same rest pose: all channels zero give the same posture in both).
    strict : bool
        Raise when a target bone with channels has no source bone; otherwise leave it at zero.

    Returns
    -------
    Motion
        On ``skeleton``, same frames and fps.
    """
    src = motion.skeleton
    local = local_rotations(src, motion.values)
    trans = bone_translations(src, motion.values)
    values = np.zeros((motion.n_frames, skeleton.n_channels))
    reverse = {alias: asf for asf, aliases in CGSPEED_NAMES.items() for alias in aliases}
    missing = []
    by_order: dict[str, list[tuple[int, np.ndarray]]] = {}
    for j, bone in enumerate(skeleton.bones):
        if not bone.dofs:
            continue
        i = _resolve(src.names, bone.name)
        if i is None and bone.name in reverse and reverse[bone.name] in src.names:
            i = src.bone_index(reverse[bone.name])
        if i is None:
            missing.append(bone.name)
            continue
        sl = skeleton.channel_slice(j)
        c = euler_to_matrix(bone.axis, bone.axis_order)
        if bone.rotation_order:
            by_order.setdefault(bone.rotation_order, []).append((j, c.T @ local[:, i] @ c))
        if any(d[0] == "t" for d in bone.dofs):
            if j == 0:  # same world start: undo the source's offset, apply the target's
                start = (src.bones[i].offset + trans[:, i]) * src.metres_per_unit
                t = start / skeleton.metres_per_unit - bone.offset
            else:
                t = trans[:, i] * src.metres_per_unit / skeleton.metres_per_unit
            for k, axis in enumerate("xyz"):
                if "t" + axis in bone.dofs:
                    values[:, sl.start + bone.dofs.index("t" + axis)] = t[:, k]
    for order, items in by_order.items():  # one continuous decomposition per rotation order
        angles = matrix_to_euler(np.stack([m for _, m in items], axis=1), order, continuous=True)
        for n, (j, _) in enumerate(items):
            bone, start = skeleton.bones[j], skeleton.channel_slice(j).start
            for k, axis in enumerate(order):
                values[:, start + bone.dofs.index("r" + axis)] = angles[:, n, k]
    if missing and strict:
        raise MocapFormatError(f"{src.source or src.name}: no bone for {', '.join(missing)} of "
                               f"{skeleton.source or skeleton.name}; pass strict=False to leave "
                               "them at zero")
    return Motion(skeleton=skeleton, values=values, fps=motion.fps, source=motion.source)
