"""Forward kinematics: channel values to world joint positions (metres, z up).

Vectorised numpy over frames (offline data preparation). For bone ``b`` with parent ``p``
(module docstring of :mod:`mocap.skeleton`)::

    L_b   = C_b @ M_b @ C_b^-1                      local rotation, y-up file frame
    G_b   = G_p @ L_b                               global rotation (G_root = L_root)
    start = end_p + G_p @ (offset_b + t_b)          (root: offset + t)
    end_b = start + G_b @ vector_b

then world = ``Y_UP_TO_Z_UP @ (end * metres_per_unit)`` ((x, y, z) -> (x, -z, y)) and world
rotation = ``A @ G @ A^T`` with ``A = Y_UP_TO_Z_UP``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import Y_UP_TO_Z_UP, euler_to_matrix
from .skeleton import Bone, Motion, Skeleton

__all__ = ["Kinematics", "forward_kinematics", "local_rotations", "bone_translations"]


@dataclass(frozen=True, slots=True, eq=False)
class Kinematics:
    """World joint positions and bone rotations of a motion.

    Parameters
    ----------
    names : tuple of str
        One joint per bone, root first (the skeleton's bone names).
    parents : tuple of int
        Parent joint index, -1 for the root.
    positions : (n_frames, n_joints, 3) float64
        World metres, z up. Joint ``j`` is the END of bone ``j``; segment ``j`` runs from
        ``positions[:, parents[j]]`` to ``positions[:, j]``; the root's position is the root
        translation (CMU root bones have zero length).
    rotations : (n_frames, n_joints, 3, 3) float64
        Global rotation of each bone in the world frame, relative to the rest pose (all
        channels zero): identity at rest. For a BVH this is the joint's global rotation.
    fps : float
        Frame rate of the motion (0 if unknown).
    starts : (n_frames, n_joints, 3) float64, optional
        World start of each bone: the parent's end for ASF bones; the BVH joint itself for a
        BVH (which differs from the parent's end where a BVH joint's children have different
        offsets, e.g. the hips). Default: the parent's position (the root's own).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    positions: np.ndarray
    rotations: np.ndarray
    fps: float = 0.0
    starts: np.ndarray | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "names", tuple(self.names))
        set_(self, "parents", tuple(int(p) for p in self.parents))
        n_joints = len(self.names)
        positions = np.asarray(self.positions, dtype=np.float64)
        rotations = np.asarray(self.rotations, dtype=np.float64)
        if len(self.parents) != n_joints or positions.ndim != 3 or positions.shape[1:] != (
                n_joints, 3) or rotations.shape != positions.shape[:2] + (3, 3):
            raise ValueError(f"Kinematics: need {n_joints} parents, positions (n_frames, "
                             f"{n_joints}, 3) and rotations (n_frames, {n_joints}, 3, 3); got "
                             f"{len(self.parents)}, {positions.shape}, {rotations.shape}")
        if self.starts is None:
            idx = np.array([p if p >= 0 else j for j, p in enumerate(self.parents)], dtype=int)
            starts = positions[:, idx]
        else:
            starts = np.asarray(self.starts, dtype=np.float64)
            if starts.shape != positions.shape:
                raise ValueError(f"Kinematics: starts must have shape {positions.shape}, got "
                                 f"{starts.shape}")
        set_(self, "positions", positions)
        set_(self, "rotations", rotations)
        set_(self, "starts", starts)

    def __repr__(self) -> str:
        return f"Kinematics(n_frames={self.n_frames}, n_joints={self.n_joints}, fps={self.fps:g})"

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Joint index of ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r} (joints: {', '.join(self.names)})") from None


def _rotation_values(bone: Bone, values: np.ndarray) -> np.ndarray:
    """``(n_frames, len(rotation_order))`` degrees of ``bone``'s rotations in application order."""
    return np.stack([values[:, bone.dofs.index("r" + a)] for a in bone.rotation_order], axis=-1) \
        if bone.rotation_order else np.zeros((values.shape[0], 0))


def local_rotations(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Local rotations ``C M C^-1`` of every bone, in the file's y-up frame.

    Parameters
    ----------
    skeleton : Skeleton
    values : (n_frames, n_channels) float
        Channel values (degrees for rotations).

    Returns
    -------
    (n_frames, n_bones, 3, 3) float64
    """
    values = np.asarray(values, dtype=np.float64)
    out = np.empty((values.shape[0], skeleton.n_bones, 3, 3))
    for j, bone in enumerate(skeleton.bones):
        vals = values[:, skeleton.channel_slice(j)]
        m = euler_to_matrix(_rotation_values(bone, vals), bone.rotation_order)
        c = euler_to_matrix(bone.axis, bone.axis_order)
        out[:, j] = c @ m @ c.T
    return out


def bone_translations(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """``(n_frames, n_bones, 3)`` translation channels (file units; zero where a bone has none)."""
    values = np.asarray(values, dtype=np.float64)
    out = np.zeros((values.shape[0], skeleton.n_bones, 3))
    for j, bone in enumerate(skeleton.bones):
        sl = skeleton.channel_slice(j)
        for k, axis in enumerate("xyz"):
            if "t" + axis in bone.dofs:
                out[:, j, k] = values[:, sl.start + bone.dofs.index("t" + axis)]
    return out


def forward_kinematics(motion: Motion) -> Kinematics:
    """World joint positions (metres, z up) and global bone rotations of every frame.

    Parameters
    ----------
    motion : Motion

    Returns
    -------
    Kinematics
        ``positions (n_frames, n_bones, 3)``, ``rotations (n_frames, n_bones, 3, 3)``.
    """
    sk = motion.skeleton
    n = motion.n_frames
    local = local_rotations(sk, motion.values)
    trans = bone_translations(sk, motion.values)
    rot = np.empty_like(local)
    end = np.empty((n, sk.n_bones, 3))
    begin = np.empty((n, sk.n_bones, 3))
    for j, bone in enumerate(sk.bones):
        shift = bone.offset + trans[:, j]
        if bone.parent < 0:
            rot[:, j] = local[:, j]
            start = shift
        else:
            gp = rot[:, bone.parent]
            rot[:, j] = gp @ local[:, j]
            start = end[:, bone.parent] + np.einsum("nij,nj->ni", gp, shift)
        begin[:, j] = start
        end[:, j] = start + rot[:, j] @ bone.vector
    a = Y_UP_TO_Z_UP
    positions = (end * sk.metres_per_unit) @ a.T
    rotations = a @ rot @ a.T
    starts = (begin * sk.metres_per_unit) @ a.T
    return Kinematics(names=sk.names, parents=sk.parents, positions=positions,
                      rotations=rotations, fps=motion.fps, starts=starts)
