"""Loose clothing that does not follow the legs, and the dressed body.

- ``"tight"``: no extra solids (the body's own silhouette).
- ``"skirt"``: a flared frustum from the waist to mid-calf. Its hem is a horizontal circle whose
  centre follows the midpoint of the knees and whose radius grows just enough to keep both legs
  inside at hem height, so the hem sways with the legs as a whole but never with one leg.
- ``"kimono"``: a long robe from the chest to the ankles (same rule at the ankles) plus wide
  sleeves that hang below the upper arms and forearms.

The clothing changes only what is drawn, never the skeleton: the ground truth is the same for
every clothing choice.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from studio.body import Subject, body_parts, chest_axes, get_subject, joint_tracks
from studio.solids import Solids, frustum, pack, sphere_hull

__all__ = ["CLOTHING", "clothing_parts", "dressed_solids"]

#: The clothing choices.
CLOTHING: tuple[str, ...] = ("tight", "skirt", "kimono")

_DOWN = np.array([0.0, 0.0, -1.0])
_UP = np.array([0.0, 0.0, 1.0])


def _check_clothing(name: str) -> str:
    if name not in CLOTHING:
        raise ValueError(f"unknown clothing {name!r}; choose one of {', '.join(CLOTHING)}")
    return name


def _hem(j: Mapping[str, np.ndarray], centre_xy_from: np.ndarray, z: np.ndarray,
         leg_points: Sequence[np.ndarray], flare: float, leg_radius: float
         ) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal hem circle ``(centre (n, 3), radius (n,))`` that keeps the legs inside."""
    centre = np.concatenate([centre_xy_from[:, :2], z[:, None]], axis=-1)
    reach = np.max(
        [np.linalg.norm(p[:, :2] - centre[:, :2], axis=-1) for p in leg_points], axis=0
    )
    return centre, np.maximum(flare, reach + leg_radius)


def clothing_parts(
    j: Mapping[str, np.ndarray], subject: Subject, clothing: str
) -> list[tuple[str, np.ndarray]]:
    """The clothing's convex solids as named vertex clouds ``(n_frames, m, 3)``."""
    _check_clothing(clothing)
    n = len(j["root"])
    rs = subject.radius_scale
    if clothing == "tight":
        return []
    up = np.broadcast_to(_UP, (n, 3))
    if clothing == "skirt":
        waist = 0.5 * (j["root"] + j["lowerback"])
        waist_normal = j["lowerback"] - j["root"]
        knees = 0.5 * (j["lfemur"] + j["rfemur"])
        # Hem at mid-calf: 1.35 x the waist-to-knee drop below the waist.
        hem_z = waist[:, 2] + 1.35 * (knees[:, 2] - waist[:, 2])
        t = 0.35  # the shins' points near the hem's height
        shins = [j[f"{s}femur"] + t * (j[f"{s}tibia"] - j[f"{s}femur"]) for s in "lr"]
        centre, radius = _hem(j, knees, hem_z, shins, 0.34 * rs, 0.06 * rs)
        return [("skirt", frustum(waist, waist_normal, 0.17 * rs, centre, up, radius))]
    # kimono
    axes = chest_axes(j)
    top = j["thorax"]
    ankles = 0.5 * (j["ltibia"] + j["rtibia"])
    hem_z = np.minimum(j["ltibia"][:, 2], j["rtibia"][:, 2]) - 0.02 * subject.scale
    centre, radius = _hem(j, ankles, hem_z, [j["ltibia"], j["rtibia"]], 0.30 * rs, 0.07 * rs)
    parts = [("robe", frustum(top, axes[:, :, 1], 0.19 * rs, centre, up, radius))]
    drop = 0.22 * subject.scale  # how far the sleeves hang below the arm
    for s in "lr":
        shoulder, elbow, wrist = j[f"{s}clavicle"], j[f"{s}humerus"], j[f"{s}wrist"]
        parts.append((f"{s}sleeve_upper", sphere_hull(
            np.stack([shoulder, elbow, elbow + 0.7 * drop * _DOWN], axis=1),
            np.array([0.075, 0.085, 0.05]) * rs, subdivisions=1)))
        parts.append((f"{s}sleeve_lower", sphere_hull(
            np.stack([elbow, wrist, elbow + 0.7 * drop * _DOWN, wrist + drop * _DOWN], axis=1),
            np.array([0.085, 0.095, 0.05, 0.05]) * rs, subdivisions=1)))
    return parts


def dressed_solids(
    names: Sequence[str],
    positions: np.ndarray,
    *,
    subject: str | Subject = "average",
    clothing: str = "tight",
) -> Solids:
    """All solids of a dressed body for a batch of frames.

    Parameters
    ----------
    names : sequence of str
        Joint names (CMU bones), as :class:`mocap.Kinematics` gives them.
    positions : (n_frames, n_joints, 3) float
        World joint positions (metres, z up).
    subject : str or Subject
        A key of :data:`studio.SUBJECTS` (radii) or a preset.
    clothing : str
        One of :data:`CLOTHING`.

    Returns
    -------
    Solids
    """
    subject = get_subject(subject)
    _check_clothing(clothing)
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (len(names), 3):
        raise ValueError(
            f"positions must have shape (n_frames, {len(names)}, 3), got {positions.shape}"
        )
    j = joint_tracks(names, positions)
    return pack(body_parts(j, subject) + clothing_parts(j, subject, clothing))
