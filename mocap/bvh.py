"""Biovision BVH files: read (any channel order, End Sites) and write (y-up, centimetres).

Reading. Each BVH joint becomes the bone that *starts* at the joint (see
:mod:`mocap.skeleton`): its bone vector is the offset shared by all its children, or its End
Site (zero for the root and when the children's offsets differ, as at a hip joint with legs
and spine). Forward kinematics then reports each joint's position in ``Kinematics.starts``
and the End Sites (and every joint whose parent has one child) in ``Kinematics.positions``.
Rotation channels multiply in listed order (``Zrotation Yrotation Xrotation`` is
``Rz @ Ry @ Rx``: x applied first). Position channels *replace* the joint's offset (the common
reading, e.g. Blender and bvhio). Lengths are in the file's units, centimetres unless the
caller says otherwise.

Writing. Joint names are the skeleton's bone names; a joint sits at the start of its bone, so
its offset is the parent's bone vector (plus the bone's own offset) and a leaf bone's vector
becomes an End Site. Every joint gets ``Zrotation Yrotation Xrotation`` (the CMU/cgspeed
layout, readable by common tools); the root also gets ``Xposition Yposition Zposition`` and a
zero OFFSET. Values are the local rotations ``C M C^-1`` of the skeleton, so reading the file
back gives the same world joint positions.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._io import atomic_write_text, format_error, read_text
from .kinematics import bone_translations, local_rotations
from .rotations import matrix_to_euler
from .skeleton import Bone, Motion, Skeleton

__all__ = ["read_bvh", "write_bvh", "BVH_CHANNELS"]

#: BVH channel name -> dof name.
BVH_CHANNELS = {
    "Xposition": "tx", "Yposition": "ty", "Zposition": "tz",
    "Xrotation": "rx", "Yrotation": "ry", "Zrotation": "rz",
}
_CHANNEL_NAMES = {v: k for k, v in BVH_CHANNELS.items()}


class _Tokens:
    """Whitespace tokens of the hierarchy part with their line numbers."""

    def __init__(self, path, lines: list[str]) -> None:
        self.path = path
        self.items = [(t, n) for n, line in enumerate(lines, start=1) for t in line.split()]
        self.pos = 0

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            last = self.items[-1][1] if self.items else 0
            raise format_error(self.path, f"line {last}", f"file ends while reading {what} "
                               "(truncated?)", "pass a complete BVH file")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise format_error(self.path, f"line {line}", f"expected {word!r}, found {tok!r}",
                               "fix the BVH hierarchy")
        return line

    def floats(self, n: int, what: str) -> list[float]:
        out = []
        for _ in range(n):
            tok, line = self.next(what)
            try:
                out.append(float(tok))
            except ValueError:
                raise format_error(self.path, f"line {line}", f"{what}: {tok!r} is not a number",
                                   "fix the BVH hierarchy") from None
        return out


def _parse_joint(tok: _Tokens, name: str, parent: int, joints: list[dict]) -> None:
    tok.expect("{")
    joint = {"name": name, "parent": parent, "offset": None, "channels": [], "end": None,
             "children": []}
    index = len(joints)
    joints.append(joint)
    while True:
        word, line = tok.next(f"joint {name!r}")
        if word == "OFFSET":
            joint["offset"] = tok.floats(3, f"OFFSET of {name!r}")
        elif word == "CHANNELS":
            count, cline = tok.next("channel count")
            if not count.isdigit():
                raise format_error(tok.path, f"line {cline}", f"channel count {count!r} is not a "
                                   "number", "write CHANNELS n name1 ... namen")
            for _ in range(int(count)):
                ch, chline = tok.next(f"channels of {name!r}")
                if ch not in BVH_CHANNELS:
                    raise format_error(tok.path, f"line {chline}, joint {name!r}", f"unknown "
                                       f"channel {ch!r}", "use only "
                                       f"{', '.join(BVH_CHANNELS)} (case-sensitive)")
                if BVH_CHANNELS[ch] in joint["channels"]:
                    raise format_error(tok.path, f"line {chline}, joint {name!r}", f"channel "
                                       f"{ch!r} appears twice", "list each channel once")
                joint["channels"].append(BVH_CHANNELS[ch])
        elif word == "JOINT":
            child, _ = tok.next("joint name")
            joint["children"].append(len(joints))
            _parse_joint(tok, child, index, joints)
        elif word == "End":
            tok.expect("Site")
            tok.expect("{")
            tok.expect("OFFSET")
            joint["end"] = tok.floats(3, f"End Site OFFSET of {name!r}")
            tok.expect("}")
        elif word == "}":
            break
        else:
            raise format_error(tok.path, f"line {line}", f"unexpected {word!r} in joint {name!r}",
                               "expected OFFSET, CHANNELS, JOINT, End Site or }")
    if joint["offset"] is None:
        raise format_error(tok.path, f"joint {name!r}", "joint has no OFFSET", "add an OFFSET line")


def read_bvh(path: str | os.PathLike, *, metres_per_unit: float = 0.01) -> Motion:
    """Read a BVH file.

    Parameters
    ----------
    path : path-like
    metres_per_unit : float
        Metres per file length unit (0.01: centimetres, the common case; 0.0254 for inches, 1.0
        for metres).

    Returns
    -------
    Motion
        One bone per BVH joint (file order), channels in the file's order per joint, values
        in file units and degrees, ``fps = 1 / Frame Time``.

    Raises
    ------
    MocapFormatError
        Unknown channel, malformed hierarchy, truncated motion; message names file and line.
    """
    text = read_text(path, "BVH")
    lines = text.splitlines()
    motion_line = next((n for n, line in enumerate(lines) if line.strip() == "MOTION"), None)
    if motion_line is None:
        raise format_error(path, "", "no MOTION section (not a BVH file, or truncated)",
                           "pass a complete BVH file")
    tok = _Tokens(path, lines[:motion_line])
    tok.expect("HIERARCHY")
    joints: list[dict] = []
    word, line = tok.next("ROOT")
    if word != "ROOT":
        raise format_error(path, f"line {line}", f"expected ROOT, found {word!r}",
                           "fix the hierarchy")
    root_name, _ = tok.next("root name")
    _parse_joint(tok, root_name, -1, joints)
    if tok.pos < len(tok.items):
        extra, eline = tok.items[tok.pos]
        raise format_error(path, f"line {eline}", f"unexpected {extra!r} after the root joint "
                           "(several ROOTs are not supported)", "keep one ROOT hierarchy")

    # MOTION header: "Frames: n" and "Frame Time: t".
    body = [(n + 1, line.split()) for n, line in enumerate(lines[motion_line + 1:],
                                                            start=motion_line + 1) if line.strip()]
    if len(body) < 2 or body[0][1][:1] != ["Frames:"] or body[1][1][:2] != ["Frame", "Time:"]:
        raise format_error(path, f"line {motion_line + 2}", "MOTION must be followed by "
                           "'Frames: n' and 'Frame Time: t'", "fix the BVH header")
    try:
        n_frames = int(body[0][1][1])
        frame_time = float(body[1][1][2])
    except (IndexError, ValueError):
        raise format_error(path, f"line {body[0][0]}", "bad frame count or frame time",
                           "write 'Frames: n' and 'Frame Time: seconds'") from None
    if n_frames < 1 or not frame_time > 0:
        raise format_error(path, f"line {body[0][0]}", f"Frames {n_frames}, Frame Time "
                           f"{frame_time}", "need at least one frame and a positive frame time")
    n_channels = sum(len(j["channels"]) for j in joints)
    rows = body[2:]
    if len(rows) < n_frames:
        raise format_error(path, f"line {rows[-1][0] if rows else body[1][0]}", f"file has "
                           f"{len(rows)} of the {n_frames} frames it declares (truncated?)",
                           "re-export it or fix the 'Frames:' count")
    rows = rows[:n_frames]
    for frame, (lineno, tokens) in enumerate(rows):
        if len(tokens) != n_channels:
            raise format_error(path, f"line {lineno}, frame {frame}",
                               f"{len(tokens)} values, the hierarchy declares {n_channels} "
                               "channels",
                               "re-export the file (truncated or mismatched)")
    try:
        values = np.array([t for _, tokens in rows for t in tokens], dtype=np.float64)
    except ValueError:
        raise format_error(path, "MOTION", "non-numeric frame value",
                           "fix the frame data") from None
    values = values.reshape(n_frames, n_channels)

    bones = []
    vectors: list[np.ndarray] = []
    for j in joints:
        ends = [np.asarray(joints[c]["offset"]) for c in j["children"]]
        if j["end"] is not None:
            ends.append(np.asarray(j["end"]))
        shared = ends and all(np.array_equal(e, ends[0]) for e in ends)
        # The root stays a point (its position is the root translation, as for ASF).
        vectors.append(ends[0] if shared and j["parent"] >= 0 else np.zeros(3))
        parent_vector = vectors[j["parent"]] if j["parent"] >= 0 else np.zeros(3)
        has_position = any(d[0] == "t" for d in j["channels"])
        # The bone starts at the joint: offset from the parent's end; position channels replace it.
        offset = -parent_vector if has_position else np.asarray(j["offset"]) - parent_vector
        rot = [d[1] for d in j["channels"] if d[0] == "r"]
        bones.append(Bone(name=j["name"], parent=j["parent"], offset=offset,
                          vector=vectors[-1], dofs=tuple(j["channels"]),
                          rotation_order="".join(reversed(rot))))
    try:
        skeleton = Skeleton(bones=tuple(bones), metres_per_unit=metres_per_unit,
                            name=Path(path).stem, source=str(path))
    except ValueError as exc:
        raise format_error(path, "hierarchy", str(exc), "fix the BVH hierarchy") from None
    fps = 1.0 / frame_time
    if abs(fps - round(fps)) < 1e-4 * fps:  # Frame Time is usually printed rounded
        fps = float(round(fps))
    return Motion(skeleton=skeleton, values=values, fps=fps, source=str(path))


def _num(v: float) -> str:
    return f"{v:.6f}"


def write_bvh(motion: Motion, path: str | os.PathLike, *, metres_per_unit: float = 0.01) -> Path:
    """Write ``motion`` as BVH (y-up, centimetres by default; atomically).

    Parameters
    ----------
    motion : Motion
        Any skeleton (ASF or BVH).
    path : path-like
    metres_per_unit : float
        Output length unit in metres (0.01: centimetres).

    Returns
    -------
    Path
    """
    sk = motion.skeleton
    spaced = [n for n in sk.names if not n or any(ch.isspace() for ch in n)]
    if spaced:
        raise ValueError(f"{path}: BVH joint names cannot contain spaces ({spaced!r}); rename "
                         "the bones (Skeleton.replace / Bone.replace)")
    if not (np.isfinite(metres_per_unit) and metres_per_unit > 0):
        raise ValueError(f"{path}: metres_per_unit must be positive, got {metres_per_unit}")
    scale = sk.metres_per_unit / metres_per_unit
    n = motion.n_frames
    local = local_rotations(sk, motion.values)
    # Rz Ry Rx -> channels Z Y X; continuous in time so that tools interpolating channels behave
    zyx = matrix_to_euler(local, "xyz", continuous=True)[..., ::-1]
    trans = bone_translations(sk, motion.values)
    columns: list[np.ndarray] = []
    lines = ["HIERARCHY"]

    def joint_offset(j: int) -> np.ndarray:
        b = sk.bones[j]
        return (b.offset + (sk.bones[b.parent].vector if b.parent >= 0 else 0.0)) * scale

    def emit(j: int, depth: int) -> None:
        b = sk.bones[j]
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if b.parent < 0 else 'JOINT'} {b.name}")
        lines.append(f"{pad}{{")
        has_position = b.parent < 0 or any(d[0] == "t" for d in b.dofs)
        offset = np.zeros(3) if b.parent < 0 else joint_offset(j)
        lines.append(f"{pad}  OFFSET {' '.join(_num(v) for v in offset)}")
        names = ["Zrotation", "Yrotation", "Xrotation"]
        if has_position:
            names = ["Xposition", "Yposition", "Zposition", *names]
            base = joint_offset(j) if b.parent >= 0 else b.offset * scale
            columns.append(base + trans[:, j] * scale)  # position channels replace the offset
        columns.append(zyx[:, j])
        lines.append(f"{pad}  CHANNELS {len(names)} {' '.join(names)}")
        kids = sk.children(j)
        for k in kids:
            emit(k, depth + 1)
        if not kids:
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {' '.join(_num(v) for v in b.vector * scale)}",
                          f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    table = np.concatenate(columns, axis=1) if columns else np.zeros((n, 0))
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / motion.fps:.10f}"]
    row_format = " ".join(["%.6f"] * table.shape[1])
    body = "\n".join(row_format % tuple(row) for row in table)
    return atomic_write_text(path, "\n".join(lines) + "\n" + body + "\n")
