"""Motion capture: CMU ASF/AMC and BVH read/write, forward kinematics, the evaluated joint set.

One in-memory :class:`Motion` (a :class:`Skeleton` plus per-frame channel values in file units
and degrees, plus a frame rate) serves both formats. Forward kinematics gives world joint
positions in metres, z up (mocap y-up ``(x, y, z) -> (x, -z, y)``, CMU units x 0.05644).

Examples
--------
>>> import mocap
>>> motion = mocap.read_motion(mocap.shipped("05_02.amc"))   # finds 05.asf beside it
>>> motion.n_frames, motion.fps, motion.skeleton.n_channels
(1123, 120.0, 62)
>>> kin = mocap.forward_kinematics(mocap.resample(motion, 30.0))
>>> kin.positions.shape                                    # (n_frames, n_joints, 3), metres
(281, 31, 3)
>>> mocap.pose_vector(motion).shape                         # radians, POSE_CHANNELS order
(1123, 40)
"""

from .asf import CMU_FPS, DEFAULT_FPS, cmu_fps, read_amc, read_asf, write_amc, write_asf
from .bvh import read_bvh, write_bvh
from .io import (
    SHIPPED_SKELETONS,
    SHIPPED_TAKES,
    find_skeleton,
    read_motion,
    shipped,
    write_motion,
)
from .joints import (
    CGSPEED_NAMES,
    EVALUATED_JOINTS,
    LIMB_GROUPS,
    POSE_CHANNELS,
    POSE_DOFS,
    UNSEEN_CHANNELS,
    channel_indices,
    joint_indices,
    pose_vector,
    root_trajectory,
    to_skeleton,
    with_pose_vector,
    with_root,
)
from .kinematics import Kinematics, forward_kinematics
from .resample import resample
from .rotations import Y_UP_TO_Z_UP, euler_to_matrix, matrix_to_euler
from .skeleton import CMU_UNIT_METRES, Bone, MocapFormatError, Motion, Skeleton

__all__ = [
    "Bone",
    "Skeleton",
    "Motion",
    "MocapFormatError",
    "Kinematics",
    "CMU_UNIT_METRES",
    "CMU_FPS",
    "DEFAULT_FPS",
    "cmu_fps",
    "read_motion",
    "write_motion",
    "find_skeleton",
    "read_asf",
    "read_amc",
    "read_bvh",
    "write_asf",
    "write_amc",
    "write_bvh",
    "forward_kinematics",
    "resample",
    "EVALUATED_JOINTS",
    "LIMB_GROUPS",
    "UNSEEN_CHANNELS",
    "channel_indices",
    "POSE_CHANNELS",
    "POSE_DOFS",
    "CGSPEED_NAMES",
    "joint_indices",
    "pose_vector",
    "with_pose_vector",
    "root_trajectory",
    "with_root",
    "to_skeleton",
    "shipped",
    "SHIPPED_TAKES",
    "SHIPPED_SKELETONS",
    "Y_UP_TO_Z_UP",
    "euler_to_matrix",
    "matrix_to_euler",
]
