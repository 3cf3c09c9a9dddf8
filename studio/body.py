"""Bodies made of simple convex solids, sized per subject.

The body follows the joints of a CMU skeleton (joint ``j`` is the END of bone ``j``, as
:func:`mocap.forward_kinematics` gives them): tapered capsules for the limbs, an ellipsoid chest
over a capsule-like abdomen, a neck and a head. A :class:`Subject` preset sets the body's height
(a factor on every bone length), its proportions (extra factors on the legs and arms) and its
girth (a factor on every radius); :func:`scale_motion` applies the bone-length factors to the
skeleton itself, so the ground truth written with a capture is the motion actually rendered.

Radii are for an adult of average build at the CMU skeletons' size (about 1.7 m); every radius is
multiplied by ``subject.scale * subject.girth``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from studio.solids import ellipsoid, sphere_hull

if TYPE_CHECKING:
    from mocap import Motion

__all__ = [
    "Subject",
    "SUBJECTS",
    "BODY_JOINTS",
    "get_subject",
    "joint_tracks",
    "body_parts",
    "LEG_BONES",
    "ARM_BONES",
    "scale_motion",
]

#: The CMU bone names the body needs (ends of bones = joints).
BODY_JOINTS: tuple[str, ...] = (
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes",
    "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
    "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb",
)
#: Bones scaled by ``Subject.leg`` (on top of ``Subject.scale``).
LEG_BONES: frozenset[str] = frozenset(
    f"{s}{b}" for s in "lr" for b in ("hipjoint", "femur", "tibia", "foot", "toes")
)
#: Bones scaled by ``Subject.arm``.
ARM_BONES: frozenset[str] = frozenset(
    f"{s}{b}" for s in "lr"
    for b in ("clavicle", "humerus", "radius", "wrist", "hand", "fingers", "thumb")
)


@dataclass(frozen=True, slots=True)
class Subject:
    """A body preset.

    Parameters
    ----------
    name : str
    scale : float
        Factor on every bone length and on the root translation (height).
    leg, arm : float
        Extra factors on the leg and arm bones (proportions); the root translation follows the
        legs so that the feet stay on the floor.
    girth : float
        Factor on every radius (build).
    description : str
    """

    name: str
    scale: float = 1.0
    leg: float = 1.0
    arm: float = 1.0
    girth: float = 1.0
    description: str = ""

    def __post_init__(self) -> None:
        for field in ("scale", "leg", "arm", "girth"):
            value = getattr(self, field)
            if not (np.isfinite(value) and 0.3 <= value <= 3.0):
                raise ValueError(f"subject {self.name!r}: {field} must be in [0.3, 3], got {value}")

    @property
    def radius_scale(self) -> float:
        return self.scale * self.girth

    def bone_factor(self, bone: str) -> float:
        """Length factor of one bone (CMU name)."""
        if bone in LEG_BONES:
            return self.scale * self.leg
        if bone in ARM_BONES:
            return self.scale * self.arm
        return self.scale

    @property
    def root_factor(self) -> float:
        """Factor on the root translation: hip height and stride scale with the legs."""
        return self.scale * self.leg


SUBJECTS: dict[str, Subject] = {
    s.name: s
    for s in (
        Subject("average", 1.0, 1.0, 1.0, 1.0, "the skeleton's own size, average build"),
        Subject("tall", 1.1, 1.04, 1.02, 0.92, "10 % taller, long-legged, slim"),
        Subject("petite", 0.92, 0.96, 0.98, 0.85, "8 % smaller, short legs, slight"),
        Subject("broad", 1.03, 0.95, 1.0, 1.35, "heavy build, short legs, 35 % more girth"),
    )
}


def get_subject(name: str | Subject) -> Subject:
    """The preset called ``name`` (or ``name`` itself when it is a :class:`Subject`)."""
    if isinstance(name, Subject):
        return name
    try:
        return SUBJECTS[name]
    except KeyError:
        raise ValueError(
            f"unknown subject {name!r}; choose one of {', '.join(SUBJECTS)}"
        ) from None


def _cmu_name(name: str) -> str:
    """The CMU ASF name of a bone (cgspeed BVH names map through mocap's table)."""
    from mocap import CGSPEED_NAMES

    for cmu, aliases in CGSPEED_NAMES.items():
        if name in aliases:
            return cmu
    return name


def joint_tracks(names: Sequence[str], positions: np.ndarray) -> dict[str, np.ndarray]:
    """Per-joint position tracks ``{name: (n_frames, 3)}`` of the joints the body needs.

    Parameters
    ----------
    names : sequence of str
        Joint names: CMU ASF bones, or the cgspeed BVH names of the same bones.
    positions : (n_frames, n_joints, 3) float
        World positions (metres), joint ``j`` = end of bone ``j``.

    Raises
    ------
    ValueError
        If the skeleton lacks one of :data:`BODY_JOINTS` (the body is built for CMU skeletons).
    """
    index = {_cmu_name(name): j for j, name in enumerate(names)}
    missing = [name for name in BODY_JOINTS if name not in index]
    if missing:
        raise ValueError(
            f"the skeleton lacks the joints {', '.join(missing)}; the studio body needs a CMU "
            "skeleton (ASF bone names or their cgspeed BVH names)"
        )
    positions = np.asarray(positions, dtype=np.float64)
    return {name: positions[:, index[name]] for name in BODY_JOINTS}


def scale_motion(motion: Motion, subject: str | Subject) -> Motion:
    """The motion on a skeleton resized for ``subject``: the motion the studio renders.

    Every bone's rest vector is multiplied by :meth:`Subject.bone_factor`, every bone's offset
    (it lies in its parent's frame) by its parent's factor, and the root translation channels by
    :attr:`Subject.root_factor` (hip height and stride follow the legs, so the feet stay on the
    floor). The joint angles are unchanged.

    Parameters
    ----------
    motion : mocap.Motion
    subject : str or Subject

    Returns
    -------
    mocap.Motion
        Same channels and frame rate; the skeleton keeps its name and source.
    """
    subject = get_subject(subject)
    sk = motion.skeleton
    factors = [subject.bone_factor(_cmu_name(b.name)) for b in sk.bones]
    values = np.array(motion.values, dtype=np.float64)
    bones = []
    for j, bone in enumerate(sk.bones):
        shift = subject.root_factor if bone.parent < 0 else factors[bone.parent]
        bones.append(bone.replace(offset=bone.offset * shift, vector=bone.vector * factors[j]))
        columns = sk.channel_slice(j)
        for k, dof in enumerate(bone.dofs):
            if dof[0] == "t":  # translations lie in the parent's frame, like the offset
                values[:, columns.start + k] *= shift
    return motion.replace(skeleton=sk.replace(bones=tuple(bones)), values=values)


def _lerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    return a + t * (b - a)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _hull(j: Mapping[str, np.ndarray], anchors: Sequence[tuple[np.ndarray | str, float]],
          radius_scale: float) -> np.ndarray:
    centres = np.stack([j[a] if isinstance(a, str) else a for a, _ in anchors], axis=1)
    radii = np.array([r for _, r in anchors]) * radius_scale
    return sphere_hull(centres, radii, subdivisions=1)  # many spheres: the coarse template


def chest_axes(j: Mapping[str, np.ndarray]) -> np.ndarray:
    """(n_frames, 3, 3) chest frame: columns lateral (left), up (spine), forward."""
    lateral = _unit(j["lclavicle"] - j["rclavicle"])
    up = j["thorax"] - j["lowerback"]
    up = _unit(up - np.sum(up * lateral, axis=-1, keepdims=True) * lateral)
    forward = np.cross(lateral, up)
    return np.stack([lateral, up, forward], axis=-1)


def body_parts(j: Mapping[str, np.ndarray], subject: Subject) -> list[tuple[str, np.ndarray]]:
    """The body's convex solids as named vertex clouds.

    Parameters
    ----------
    j : mapping of joint name to (n_frames, 3) float
        World positions of :data:`BODY_JOINTS` (from :func:`joint_tracks`).
    subject : Subject

    Returns
    -------
    list of (name, (n_frames, m, 3) float64)
    """
    rs = subject.radius_scale
    g = subject.girth
    parts: list[tuple[str, np.ndarray]] = []
    head_radius = 0.105 * subject.scale * g**0.3  # heads vary much less than bodies
    parts.append(("head", sphere_hull(_lerp(j["upperneck"], j["head"], 0.55)[:, None],
                                      [head_radius])))
    parts.append(("neck", _hull(j, [("thorax", 0.06), ("upperneck", 0.05)], rs)))
    chest_centre = _lerp(j["upperback"], j["thorax"], 0.5)
    chest_radii = (0.16 * rs, 0.15 * subject.scale, 0.11 * rs)
    parts.append(("chest", ellipsoid(chest_centre, chest_axes(j), chest_radii)))
    parts.append(("shoulders", _hull(
        j, [("lclavicle", 0.055), ("rclavicle", 0.055), ("thorax", 0.08)], rs)))
    parts.append(("abdomen", _hull(
        j, [("lhipjoint", 0.09), ("rhipjoint", 0.09), ("root", 0.10),
            ("lowerback", 0.11), ("upperback", 0.11)], rs)))
    for s in "lr":
        parts += [
            (f"{s}upperarm", _hull(j, [(f"{s}clavicle", 0.05), (f"{s}humerus", 0.042)], rs)),
            (f"{s}forearm", _hull(j, [(f"{s}humerus", 0.04), (f"{s}wrist", 0.03)], rs)),
            (f"{s}hand", _hull(j, [(f"{s}wrist", 0.03), (f"{s}hand", 0.032),
                                   (f"{s}fingers", 0.02), (f"{s}thumb", 0.018)], rs)),
            (f"{s}thigh", _hull(j, [(f"{s}hipjoint", 0.085), (f"{s}femur", 0.055)], rs)),
            (f"{s}shin", _hull(j, [(f"{s}femur", 0.05), (f"{s}tibia", 0.04)], rs)),
            (f"{s}foot", _hull(j, [(f"{s}tibia", 0.04), (f"{s}foot", 0.035),
                                   (f"{s}toes", 0.025)], rs)),
        ]
    return parts
