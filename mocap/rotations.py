"""Euler-angle rotations, vectorised over frames (numpy, degrees in, matrices out).

An *order* string lists the axes in the order they are **applied** to a column vector:
``"xyz"`` is ``Rz @ Ry @ Rx`` (x first). This is the Acclaim ASF/AMC reading of ``dof rx ry
rz``; a BVH channel list ``Zrotation Yrotation Xrotation`` multiplies left to right
(``Rz @ Ry @ Rx``), so its order string is the channel list reversed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["axis_rotation", "euler_to_matrix", "matrix_to_euler", "Y_UP_TO_Z_UP"]

_AXIS = {"x": 0, "y": 1, "z": 2}

#: Maps a y-up mocap vector (x, y, z) to the z-up world (x, -z, y) (docs/formats.md).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
Y_UP_TO_Z_UP.flags.writeable = False


def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices about one coordinate axis.

    Parameters
    ----------
    axis : {"x", "y", "z"}
    degrees : (...,) float
        Right-handed rotation angles in degrees.

    Returns
    -------
    (..., 3, 3) float64
    """
    a = np.deg2rad(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i = _AXIS[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(degrees: np.ndarray, order: str) -> np.ndarray:
    """Compose rotations applied in ``order`` (first letter first).

    Parameters
    ----------
    degrees : (..., len(order)) float
        Angles in degrees, one per letter of ``order``.
    order : str
        Application order, e.g. ``"xyz"`` gives ``Rz @ Ry @ Rx``; may have 0-3 letters.

    Returns
    -------
    (..., 3, 3) float64
    """
    degrees = np.asarray(degrees, dtype=np.float64)
    out = np.broadcast_to(np.eye(3), degrees.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(order):
        out = axis_rotation(axis, degrees[..., n]) @ out
    return out


def _complete(order: str) -> tuple[str, list[int]]:
    """A 3-axis Tait-Bryan order containing ``order``'s axes in the same relative order."""
    missing = [a for a in "xyz" if a not in order]
    if len(order) == 3:
        return order, [0, 1, 2]
    if len(order) == 2:  # R_b R_a with the missing axis c in the middle: (a, c, b)
        full = order[0] + missing[0] + order[1]
        return full, [0, 2]
    if len(order) == 1:
        full = order + "".join(missing)
        return full, [0]
    return "xyz", []


def matrix_to_euler(matrices: np.ndarray, order: str, *, continuous: bool = False) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` (degrees).

    For fewer than three axes the matrix is decomposed in a completed three-axis order and the
    absent axes are dropped: exact when the matrix is representable with ``order``'s axes, a
    projection otherwise. At gimbal lock the first angle is set to 0.

    Parameters
    ----------
    matrices : (..., 3, 3) float
    order : str
        Application order (as in :func:`euler_to_matrix`).
    continuous : bool
        False: each angle in (-180, 180], the middle one of three in [-90, 90]. True: the
        leading axis of ``matrices`` is time, and each frame takes whichever of the two
        equivalent three-angle solutions, shifted by multiples of 360, lies nearest the
        previous frame (so a root turning past 90 degrees does not flip; angles may leave
        (-180, 180]).

    Returns
    -------
    (..., len(order)) float64
    """
    m = np.asarray(matrices, dtype=np.float64)
    full, keep = _complete(order)
    i, j, k = (_AXIS[a] for a in full)
    # Relabel axes so that the order becomes x, y, z; an odd relabelling is a reflection,
    # which flips the sign of every angle.
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    p = [i, j, k]
    q = m[..., p, :][..., :, p]
    # q = Rz(g) Ry(b) Rx(a) in the relabelled frame: q[2,0] = -sin b, q[2,1:] ~ (sin a, cos a),
    # q[:2,0] ~ (cos g, sin g), each scaled by cos b.
    cb = np.hypot(q[..., 0, 0], q[..., 1, 0])
    b = np.arctan2(-q[..., 2, 0], cb)
    a = np.arctan2(q[..., 2, 1], q[..., 2, 2])
    g = np.arctan2(q[..., 1, 0], q[..., 0, 0])
    lock = cb < 1e-9
    if np.any(lock):  # first angle 0; the last one absorbs the whole rotation about the axis
        a = np.where(lock, 0.0, a)
        g = np.where(lock, np.arctan2(-q[..., 0, 1], q[..., 1, 1]), g)
    angles = np.rad2deg(np.stack([a, b, g], axis=-1))
    if not continuous or angles.ndim < 2 or not keep:
        return (angles * sign)[..., keep]
    # The other solution of a three-angle order: (a + 180, 180 - b, g + 180).
    other = angles + np.array([180.0, 0.0, 180.0])
    other[..., 1] = 180.0 - angles[..., 1]
    cands = np.stack([angles, other], axis=1) * sign  # (n, 2, ..., 3)
    cands = cands[..., keep]
    if len(keep) < 3:  # the other solution needs the absent axis: only 360-degree shifts
        return np.unwrap(cands[:, 0], period=360.0, axis=0)
    return _continuous(cands)


def _continuous(cands: np.ndarray) -> np.ndarray:
    """Per frame, the candidate (shifted by multiples of 360) nearest the previous frame."""
    n = cands.shape[0]
    flat = cands.reshape(n, 2, -1, cands.shape[-1])  # (n, 2, batch, k)
    out = np.empty((n, flat.shape[2], flat.shape[3]))
    out[0] = flat[0, 0]
    for t in range(1, n):
        shifted = flat[t] + 360.0 * np.round((out[t - 1] - flat[t]) / 360.0)
        dist = np.abs(shifted - out[t - 1]).sum(axis=-1)  # (2, batch)
        pick = np.argmin(dist, axis=0)
        out[t] = shifted[pick, np.arange(flat.shape[2])]
    return out.reshape(cands.shape[:1] + cands.shape[2:])
