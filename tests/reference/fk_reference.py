"""Slow, obvious CMU ASF/AMC forward kinematics, independent of ``mocap``.

Its own minimal parser (CMU layout only) and a per-frame recursion with rotation matrices built
by Rodrigues' formula, straight from the Acclaim definition:
``G_child = G_parent @ C @ M @ C^-1``, ``M = R(dof_n) ... R(dof_1)`` (first dof applied first),
``C = Rz(az) @ Ry(ay) @ Rx(ax)`` for ``axis ax ay az XYZ``; a bone ends at its parent's end plus
``G_child @ direction * length``. World: ``(x, y, z) -> (x, -z, y)``, units x 0.0254 / 0.45.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

UNIT = 2.54 / 100 / 0.45  # metres per CMU length unit


def _rot(axis: str, degrees: float) -> np.ndarray:
    """Rodrigues: I + sin(a) K + (1 - cos(a)) K^2 for the unit axis."""
    k = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}[axis]
    kx, ky, kz = k
    K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    a = math.radians(degrees)
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def parse_asf(path: Path) -> dict:
    bones: dict[str, dict] = {"root": {"dir": np.zeros(3), "len": 0.0, "axis": (0, 0, 0),
                                       "dofs": ["tx", "ty", "tz", "rx", "ry", "rz"]}}
    children: dict[str, list[str]] = {}
    section, cur = None, None
    for raw in Path(path).read_text().splitlines():
        t = raw.split()
        if not t or t[0].startswith("#"):
            continue
        if t[0].startswith(":"):
            section = t[0]
            continue
        if section == ":bonedata":
            if t[0] == "begin":
                cur = {"dofs": [], "axis": (0, 0, 0)}
            elif t[0] == "end":
                bones[cur["name"]] = cur
            elif t[0] == "name":
                cur["name"] = t[1]
            elif t[0] == "direction":
                cur["dir"] = np.array([float(v) for v in t[1:4]])
            elif t[0] == "length":
                cur["len"] = float(t[1])
            elif t[0] == "axis":
                cur["axis"] = tuple(float(v) for v in t[1:4])
            elif t[0] == "dof":
                cur["dofs"] = t[1:]
        elif section == ":hierarchy" and t[0] not in ("begin", "end"):
            children.setdefault(t[0], []).extend(t[1:])
    return {"bones": bones, "children": children}


def parse_amc(path: Path) -> list[dict[str, list[float]]]:
    frames: list[dict[str, list[float]]] = []
    for raw in Path(path).read_text().splitlines():
        t = raw.split()
        if not t or t[0].startswith(("#", ":")):
            continue
        if len(t) == 1 and t[0].isdigit():
            frames.append({})
        else:
            frames[-1][t[0]] = [float(v) for v in t[1:]]
    return frames


def reference_fk(asf: dict, frame: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """World end position (metres, z up) of every bone for one AMC frame."""
    out: dict[str, np.ndarray] = {}

    def visit(name: str, g_parent: np.ndarray, end_parent: np.ndarray) -> None:
        bone = asf["bones"][name]
        values = dict(zip(bone["dofs"], frame.get(name, []), strict=True))
        m = np.eye(3)
        for d in bone["dofs"]:
            if d.startswith("r"):
                m = _rot(d[1], values[d]) @ m
        ax, ay, az = bone["axis"]
        c = _rot("z", az) @ _rot("y", ay) @ _rot("x", ax)
        g = g_parent @ c @ m @ c.T
        if name == "root":
            end = np.array([values["tx"], values["ty"], values["tz"]])
        else:
            end = end_parent + g @ (bone["dir"] * bone["len"])
        x, y, z = end * UNIT
        out[name] = np.array([x, -z, y])
        for child in asf["children"].get(name, []):
            visit(child, g, end)

    visit("root", np.eye(3), np.zeros(3))
    return out
