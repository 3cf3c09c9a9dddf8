"""Acclaim ASF (skeleton) and AMC (motion) files, as used by the CMU mocap database.

Convention (Acclaim): a bone's local rotation is ``C @ M @ C^-1`` with
``C`` the rotation of its ``axis`` line (angles applied in the order given, usually XYZ: x
first) and ``M`` the rotation of its AMC values, composed in ``dof`` order with the first dof
applied first. Bone vectors are ``direction * length`` in the y-up rest frame. Lengths are in
the file's unit: CMU's ``:units length 0.45`` means 1/0.45 inch, so metres = value x
0.0254 / 0.45 (``CMU_UNIT_METRES``, about 0.05644).

AMC files store no frame rate. ``read_amc(..., fps=None)`` takes the rate CMU lists for the
subject of a CMU-named file (``CMU_FPS``: subjects 60 and 61, the salsa couples, are listed at
60 fps; everything else is CMU's standard 120 fps) and 120 fps for any other name; pass ``fps``
when you know better (a capture's ``poses.amc`` is at the capture's rate).

Unknown ``:keywords`` (``:namespace`` ...) and unknown bone fields (``bodymass``) are ignored;
CRLF and LF files read alike.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from ._io import atomic_write_text, format_error, read_text
from .skeleton import Bone, MocapFormatError, Motion, Skeleton

__all__ = ["read_asf", "read_amc", "write_asf", "write_amc", "CMU_FPS", "cmu_fps", "DEFAULT_FPS"]

#: The rate assumed for AMC files of unknown origin (CMU's standard capture rate).
DEFAULT_FPS = 120.0

#: CMU subjects whose trials the database lists at a rate other than 120 fps (see
#: mocap/data/README.md: the salsa couple 60/61 are listed at 60 fps, not independently verified).
CMU_FPS: dict[str, float] = {"60": 60.0, "61": 60.0}

_LIMIT = re.compile(r"\(\s*([^\s()]+)\s+([^\s()]+)\s*\)")
_NUMBER_FMT = "{:.9g}"


def cmu_fps(path: str | os.PathLike) -> float:
    """The frame rate CMU lists for a CMU-named take (``60_04.amc`` -> 60.0), else 120.0."""
    stem = Path(path).stem
    subject = stem.split("_")[0].lstrip("0") if "_" in stem else ""
    for key, fps in CMU_FPS.items():
        if subject and subject == key.lstrip("0"):
            return fps
    return DEFAULT_FPS


# --------------------------------------------------------------------------------------------
# ASF
# --------------------------------------------------------------------------------------------
def _floats(path, lineno: int, tokens: list[str], n: int, what: str) -> list[float]:
    try:
        values = [float(t) for t in tokens[:n]]
    except ValueError:
        values = []
    if len(values) != n:
        raise format_error(path, f"line {lineno}", f"{what} needs {n} numbers, got {tokens!r}",
                           "fix the ASF line")
    return values


def _order(path, lineno: int, token: str, what: str) -> str:
    order = token.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise format_error(path, f"line {lineno}", f"{what} order {token!r} is not a permutation "
                           "of XYZ", "fix the ASF line")
    return order


def _asf_dofs(path, lineno: int, tokens: list[str]) -> tuple[str, ...]:
    dofs = tuple(t.lower() for t in tokens)
    for d in dofs:
        if d not in ("tx", "ty", "tz", "rx", "ry", "rz"):
            raise format_error(path, f"line {lineno}", f"unsupported dof {d!r}",
                               "use only tx ty tz rx ry rz (length dofs 'l' are not supported)")
    if len(set(dofs)) != len(dofs):
        raise format_error(path, f"line {lineno}", f"repeated dof in {tokens!r}",
                           "list each dof once")
    return dofs


def read_asf(path: str | os.PathLike, *, metres_per_unit: float | None = None) -> Skeleton:
    """Read an Acclaim ASF skeleton.

    Parameters
    ----------
    path : path-like
    metres_per_unit : float, optional
        Metres per file length unit. Default: ``0.0254 / L`` for ``:units length L`` (the CMU
        reading: ``L`` units per inch), ``CMU_UNIT_METRES`` when the file has no length unit.

    Returns
    -------
    Skeleton
        Bones in depth-first hierarchy order (root first), Acclaim layout (``offset = 0``,
        ``vector = direction * length``; the root's offset is its ``position``).
    """
    text = read_text(path, "ASF skeleton")
    section = ""
    name = Path(path).stem
    length_unit: float | None = None
    to_deg = 1.0
    root: dict = {"order": ("tx", "ty", "tz", "rx", "ry", "rz"), "axis": "xyz",
                  "position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0]}
    bones: dict[str, dict] = {}
    bone_order: list[str] = []
    current: dict | None = None
    last_key = ""
    hierarchy: dict[str, list[str]] = {}
    hierarchy_line: dict[str, int] = {}
    saw_root = saw_bonedata = False

    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        key = tokens[0].lower()
        if key.startswith(":"):
            section = key
            last_key = ""
            if key == ":name" and len(tokens) > 1:
                name = " ".join(tokens[1:])
            elif key == ":units" and len(tokens) > 1:  # units may also sit on the same line
                tokens = tokens[1:]
                key = tokens[0].lower()
            else:
                saw_root |= key == ":root"
                saw_bonedata |= key == ":bonedata"
                continue
        if section == ":units":
            for k, v in zip(tokens[::2], tokens[1::2], strict=False):
                if k.lower() == "length":
                    length_unit = _floats(path, lineno, [v], 1, "length unit")[0]
                elif k.lower() == "angle":
                    to_deg = 180.0 / math.pi if v.lower().startswith("rad") else 1.0
        elif section == ":root":
            if key == "order":
                root["order"] = _asf_dofs(path, lineno, tokens[1:])
            elif key == "axis" and len(tokens) > 1:
                root["axis"] = _order(path, lineno, tokens[1], "root axis")
            elif key == "position":
                root["position"] = _floats(path, lineno, tokens[1:], 3, "root position")
            elif key == "orientation":
                root["orientation"] = [
                    a * to_deg for a in _floats(path, lineno, tokens[1:], 3, "root orientation")
                ]
        elif section == ":bonedata":
            if key == "begin":
                current = {"line": lineno, "dofs": (), "limits": [], "axis": [0.0, 0.0, 0.0],
                           "axis_order": "xyz", "direction": None, "length": None}
                last_key = ""
                continue
            if current is None:
                raise format_error(path, f"line {lineno}", f"{tokens[0]!r} outside a begin/end "
                                   "bone block", "wrap each bone in begin ... end")
            if key == "end":
                if "name" not in current:
                    raise format_error(path, f"line {current['line']}", "bone without a name",
                                       "add a 'name' line")
                for need in ("direction", "length"):
                    if current[need] is None:
                        raise format_error(path, f"line {current['line']}", f"bone "
                                           f"{current['name']!r} has no {need}",
                                           f"add a '{need}' line")
                if current["name"] in bones or current["name"] == "root":
                    raise format_error(path, f"line {current['line']}", f"bone name "
                                       f"{current['name']!r} is used twice", "rename one")
                bones[current["name"]] = current
                bone_order.append(current["name"])
                current = None
                continue
            if key == "name" and len(tokens) > 1:
                current["name"] = tokens[1]
            elif key == "direction":
                current["direction"] = _floats(path, lineno, tokens[1:], 3, "direction")
            elif key == "length":
                current["length"] = _floats(path, lineno, tokens[1:], 1, "length")[0]
            elif key == "axis":
                current["axis"] = [a * to_deg for a in _floats(path, lineno, tokens[1:], 3, "axis")]
                if len(tokens) > 4:
                    current["axis_order"] = _order(path, lineno, tokens[4], "axis")
            elif key == "dof":
                current["dofs"] = _asf_dofs(path, lineno, tokens[1:])
            elif key == "limits" or (last_key == "limits" and line.startswith("(")):
                for lo, hi in _LIMIT.findall(line):
                    try:
                        current["limits"].append((float(lo), float(hi)))
                    except ValueError:
                        raise format_error(path, f"line {lineno}", f"bad limits {line!r}",
                                           "write limits as (lo hi)") from None
                key = "limits"
            last_key = key
        elif section == ":hierarchy":
            if key in ("begin", "end"):
                continue
            hierarchy.setdefault(tokens[0], []).extend(tokens[1:])
            hierarchy_line.setdefault(tokens[0], lineno)
        # other sections (:version, :documentation, :namespace, ...) are ignored

    if current is not None:
        raise format_error(path, f"line {current['line']}", "bone block without 'end' (file "
                           "truncated?)", "complete the file")
    if not saw_root or not saw_bonedata:
        raise format_error(path, "", "no :root or :bonedata section (not an ASF skeleton, or "
                           "truncated)", "pass a complete ASF file")
    if not hierarchy:
        raise format_error(path, "", "no :hierarchy section (file truncated?)",
                           "pass a complete ASF file")

    # Depth-first order from the root, children in the order the hierarchy lists them.
    for parent, kids in hierarchy.items():
        for n in [parent, *kids]:
            if n != "root" and n not in bones:
                raise format_error(path, f"line {hierarchy_line[parent]}", f"hierarchy names "
                                   f"unknown bone {n!r}", "define it in :bonedata or fix the name")
    ordered: list[tuple[str, int]] = []
    index: dict[str, int] = {}

    def visit(n: str, parent: int) -> None:
        if n in index:
            raise format_error(path, f"line {hierarchy_line.get(n, 0)}", f"bone {n!r} has two "
                               "parents in :hierarchy", "list each bone under one parent")
        index[n] = len(ordered)
        ordered.append((n, parent))
        for kid in hierarchy.get(n, []):
            visit(kid, index[n])

    visit("root", -1)
    orphans = [n for n in bone_order if n not in index]
    if orphans:
        raise format_error(path, "", f"bones not reachable from root in :hierarchy: "
                           f"{', '.join(orphans)}", "add them to :hierarchy")

    rot_root = [d for d in root["order"] if d[0] == "r"]
    out = [Bone(
        name="root", parent=-1, offset=root["position"], vector=np.zeros(3),
        axis=root["orientation"], axis_order=root["axis"], dofs=root["order"],
        rotation_order="".join(a for a in root["axis"] if "r" + a in rot_root),
    )]
    for n, parent in ordered[1:]:
        b = bones[n]
        if b["limits"] and len(b["limits"]) != len(b["dofs"]):
            raise format_error(path, f"line {b['line']}", f"bone {n!r} has {len(b['limits'])} "
                               f"limits for {len(b['dofs'])} dofs", "give one (lo hi) per dof")
        out.append(Bone(
            name=n, parent=parent, offset=np.zeros(3),
            vector=np.asarray(b["direction"]) * b["length"], axis=b["axis"],
            axis_order=b["axis_order"], dofs=b["dofs"],
            rotation_order="".join(d[1] for d in b["dofs"] if d[0] == "r"),
            limits=tuple((lo * to_deg, hi * to_deg) for lo, hi in b["limits"]) if to_deg != 1.0
            else tuple(b["limits"]),
        ))
    if metres_per_unit is None:
        metres_per_unit = 0.0254 / length_unit if length_unit else 0.0254 / 0.45
    return Skeleton(bones=tuple(out), metres_per_unit=metres_per_unit, name=name, source=str(path))


def _acclaim_check(skeleton: Skeleton, what: str) -> None:
    """Raise unless ``skeleton`` can be written as ASF (its bones follow the Acclaim layout)."""
    where = skeleton.source or skeleton.name
    fix = ("convert the motion onto an ASF skeleton first with "
           "mocap.to_skeleton(motion, mocap.read_asf(...))")
    for b in skeleton.bones[1:]:
        if np.any(b.offset != 0) or any(d[0] == "t" for d in b.dofs):
            raise MocapFormatError(f"{where}: bone {b.name!r} has an offset or translation "
                                   f"channels, which {what} cannot store; {fix}")
        if b.rotation_order != "".join(d[1] for d in b.dofs if d[0] == "r"):
            raise MocapFormatError(f"{where}: bone {b.name!r} rotates in an order other than its "
                                   f"channel order, which {what} cannot store; {fix}")
    r = skeleton.root
    if r.rotation_order != "".join(a for a in r.axis_order if "r" + a in r.dofs):
        raise MocapFormatError(f"{where}: the root's rotation order differs from its axis order, "
                               f"which {what} cannot store; {fix}")


def _fmt(values) -> str:
    return " ".join(_NUMBER_FMT.format(float(v)) for v in values)


def write_asf(skeleton: Skeleton, path: str | os.PathLike) -> Path:
    """Write ``skeleton`` as an ASF file (degrees; atomically). Returns the path.

    Raises MocapFormatError for a skeleton that ASF cannot hold (BVH joints with offsets
    between bone end and child start, or translation channels below the root).
    """
    _acclaim_check(skeleton, "ASF")
    r = skeleton.root
    lines = [
        "# ASF written by volpose (mocap.write_asf)",
        ":version 1.10",
        f":name {skeleton.name or 'skeleton'}",
        ":units",
        "  mass 1.0",
        f"  length {_NUMBER_FMT.format(0.0254 / skeleton.metres_per_unit)}",
        "  angle deg",
        ":documentation",
        "   written by volpose",
        ":root",
        f"   order {' '.join(d.upper() for d in r.dofs)}",
        f"   axis {r.axis_order.upper()}",
        f"   position {_fmt(r.offset)}",
        f"   orientation {_fmt(r.axis)}",
        ":bonedata",
    ]
    for i, b in enumerate(skeleton.bones[1:], start=1):
        length = float(np.linalg.norm(b.vector))
        direction = b.vector / length if length > 0 else np.zeros(3)
        lines += ["  begin", f"     id {i}", f"     name {b.name}",
                  f"     direction {_fmt(direction)}",
                  f"     length {_NUMBER_FMT.format(length)}",
                  f"     axis {_fmt(b.axis)} {b.axis_order.upper()}"]
        if b.dofs:
            lines.append(f"    dof {' '.join(b.dofs)}")
            if b.limits:
                lims = [f"({_NUMBER_FMT.format(lo)} {_NUMBER_FMT.format(hi)})"
                        for lo, hi in b.limits]
                lines.append(f"    limits {lims[0]}")
                lines += [f"           {lim}" for lim in lims[1:]]
        lines.append("  end")
    lines += [":hierarchy", "  begin"]
    for i, b in enumerate(skeleton.bones):
        kids = skeleton.children(i)
        if kids:
            lines.append(f"    {b.name} {' '.join(skeleton.bones[k].name for k in kids)}")
    lines += ["  end", ""]
    return atomic_write_text(path, "\n".join(lines))


# --------------------------------------------------------------------------------------------
# AMC
# --------------------------------------------------------------------------------------------
def read_amc(path: str | os.PathLike, skeleton: Skeleton | str | os.PathLike, *,
             fps: float | None = None) -> Motion:
    """Read an AMC motion for ``skeleton``.

    Parameters
    ----------
    path : path-like
    skeleton : Skeleton or path-like
        The ASF skeleton (or its path) the motion was captured on.
    fps : float, optional
        Frame rate; default :func:`cmu_fps` of the file name (see the module docstring).

    Returns
    -------
    Motion
        ``values (n_frames, skeleton.n_channels)`` in file units and degrees.

    Raises
    ------
    MocapFormatError
        An unknown bone, a wrong value count, a frame missing bones (a truncated file), no
        frames, non-contiguous frame numbers; the message names file, line and frame.
    """
    if not isinstance(skeleton, Skeleton):
        skeleton = read_asf(skeleton)
    text = read_text(path, "AMC motion")
    to_deg = 1.0
    layout: dict[str, tuple[int, int]] = {}
    start = 0
    for b in skeleton.bones:
        layout[b.name] = (start, len(b.dofs))
        start += len(b.dofs)
    needed = {b.name for b in skeleton.bones if b.dofs}
    skel_name = Path(skeleton.source).name if skeleton.source else skeleton.name
    fix_skel = f"check that {skel_name} is the skeleton of this motion (pass the right --skeleton)"

    rows: list[np.ndarray] = []
    row: np.ndarray | None = None
    seen: set[str] = set()
    frame_no = frame_line = 0

    def close_frame(final: bool) -> None:
        missing = needed - seen
        if missing:
            names = ", ".join(b for b in skeleton.names if b in missing)
            fix = ("the file is truncated (it ends mid-frame); re-export it or drop that frame"
                   if final else "every frame must list every bone that has dofs; fix that "
                   f"frame or pass the right --skeleton (not {skel_name}?)")
            raise format_error(path, f"frame {frame_no} (line {frame_line})", f"frame lacks "
                               f"bones {names}", fix)
        rows.append(row)

    lines = text.splitlines()
    last = max((n for n, raw in enumerate(lines, start=1) if raw.strip()), default=0)
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith(":"):
            if line.upper().startswith(":RADIANS"):
                to_deg = 180.0 / math.pi
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].lstrip("-").isdigit():
            number = int(tokens[0])
            if row is not None:
                close_frame(final=False)
                if number != frame_no + 1:
                    raise format_error(path, f"line {lineno}", f"frame {number} follows frame "
                                       f"{frame_no}", "frames must be numbered consecutively; "
                                       "fill or renumber the gap")
            row = np.full(skeleton.n_channels, np.nan)
            seen = set()
            frame_no, frame_line = number, lineno
            continue
        bone = tokens[0]
        if row is None:
            raise format_error(path, f"line {lineno}", f"bone line {bone!r} before the first "
                               "frame number", "start each frame with its number on its own line")
        if bone not in layout:
            raise format_error(path, f"frame {frame_no}, line {lineno}", f"unknown bone {bone!r} "
                               f"(not in {skel_name})", fix_skel)
        first, count = layout[bone]
        if len(tokens) - 1 != count or bone in seen:
            problem = (f"bone {bone!r} appears twice in the frame" if bone in seen else
                       f"bone {bone!r} has {len(tokens) - 1} values, {skel_name} declares {count}")
            if lineno == last and len(tokens) - 1 < count:
                raise format_error(path, f"frame {frame_no}, line {lineno}", f"the file ends "
                                   f"mid-frame (truncated): {problem}", "re-export it or drop "
                                   "the last frame")
            raise format_error(path, f"frame {frame_no}, line {lineno}", problem, fix_skel)
        try:
            row[first:first + count] = [float(t) for t in tokens[1:]]
        except ValueError:
            raise format_error(path, f"frame {frame_no}, line {lineno}", f"non-numeric value in "
                               f"{line!r}", "fix or drop that frame") from None
        seen.add(bone)
    if row is None:
        raise format_error(path, "", "no frames found (empty or truncated AMC)",
                           "pass a complete AMC file")
    close_frame(final=True)
    values = np.vstack(rows)
    if to_deg != 1.0:
        rot = np.array([c.split(".")[1][0] == "r" for c in skeleton.channels])
        values[:, rot] *= to_deg
    if not np.all(np.isfinite(values)):
        bad = int(np.argwhere(~np.isfinite(values))[0, 0])
        raise format_error(path, f"frame {bad + 1}", "non-finite channel value", "fix that frame")
    return Motion(skeleton=skeleton, values=values, fps=cmu_fps(path) if fps is None else fps,
                  source=str(path))


def write_amc(motion: Motion, path: str | os.PathLike) -> Path:
    """Write ``motion`` as an AMC file (degrees, frames numbered from 1; atomically).

    The skeleton must be an Acclaim one (read from ASF, or with the same layout); write it with
    :func:`write_asf` to keep the pair together. Returns the path.
    """
    sk = motion.skeleton
    _acclaim_check(sk, "AMC")
    spans = [(b.name, sk.channel_slice(i)) for i, b in enumerate(sk.bones) if b.dofs]
    asf = Path(sk.source).name if sk.source else f"{sk.name}.asf"
    out = [f"#!OML:ASF {asf}", "# AMC written by volpose (mocap.write_amc)", ":FULLY-SPECIFIED",
           ":DEGREES"]
    for f, frame in enumerate(motion.values, start=1):
        out.append(str(f))
        out += [f"{name} {_fmt(frame[s])}" for name, s in spans]
    out.append("")
    return atomic_write_text(path, "\n".join(out))
