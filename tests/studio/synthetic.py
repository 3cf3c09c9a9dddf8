"""A synthetic CMU-named stick figure for studio tests that do not need real mocap.

Joint ``j`` is the end of bone ``j`` (the :func:`mocap.forward_kinematics` convention). The
standing pose is the CMU subject 05 skeleton (rest bone lengths) with legs straight down and arms
hanging at 30 degrees from the body; :func:`walk` swings the limbs and moves the root along +x.
"""

from __future__ import annotations

import numpy as np

NAMES = (
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes",
    "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
    "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb",
)
PARENTS = (-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 15,
           13, 17, 18, 19, 20, 21, 20, 13, 24, 25, 26, 27, 28, 27)


def _rot_y(angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about +y (swing in the x-z plane: forward = +x)."""
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def walk(n_frames: int = 10, *, hip_height: float = 0.95) -> np.ndarray:
    """Joint positions ``(n_frames, 31, 3)`` (metres, z up) of a figure walking along +x."""
    t = np.arange(n_frames) / 30.0
    phase = 2.0 * np.pi * 1.0 * t  # one stride per second
    swing = 0.45 * np.sin(phase)
    n = n_frames
    pos = np.zeros((n, len(NAMES), 3))
    idx = {name: j for j, name in enumerate(NAMES)}

    def put(name, parent, offset):
        pos[:, idx[name]] = pos[:, idx[parent]] + offset

    down = np.array([0.0, 0.0, -1.0])
    pos[:, 0] = np.stack([0.9 * t, 0.0 * t, hip_height + 0.02 * np.cos(2 * phase)], -1)
    spine = np.array([0.0, 0.0, 0.119])
    put("lowerback", "root", spine)
    put("upperback", "lowerback", spine)
    put("thorax", "upperback", spine)
    put("lowerneck", "thorax", [0.0, 0.0, 0.098])
    put("upperneck", "lowerneck", [0.03, 0.0, 0.09])
    put("head", "upperneck", [0.01, 0.0, 0.097])
    for side, sign, ph in (("l", 1.0, 1.0), ("r", -1.0, -1.0)):
        leg = _rot_y(ph * swing)
        knee = _rot_y(ph * swing + 0.5 * np.maximum(0.0, np.sin(phase * ph)))
        put(f"{side}hipjoint", "root", [0.0, sign * 0.093, -0.096])
        put(f"{side}femur", f"{side}hipjoint", leg @ (0.371 * down))
        put(f"{side}tibia", f"{side}femur", knee @ (0.448 * down))
        put(f"{side}foot", f"{side}tibia", knee @ np.array([0.127, 0.0, -0.03]))
        put(f"{side}toes", f"{side}foot", knee @ np.array([0.065, 0.0, 0.0]))
        arm = _rot_y(-0.6 * ph * swing)
        hang = np.array([0.0, sign * 0.5, -0.866])  # 30 degrees out from the body
        put(f"{side}clavicle", "thorax", [0.0, sign * 0.19, 0.03])
        put(f"{side}humerus", f"{side}clavicle", arm @ (0.306 * hang))
        put(f"{side}radius", f"{side}humerus", arm @ (0.138 * hang))
        put(f"{side}wrist", f"{side}radius", arm @ (0.069 * hang))
        put(f"{side}hand", f"{side}wrist", arm @ (0.041 * hang))
        put(f"{side}fingers", f"{side}hand", arm @ (0.033 * hang))
        put(f"{side}thumb", f"{side}wrist", arm @ np.array([0.03, 0.0, -0.03]))
    return pos
