"""Format dispatch (``read_motion``) and the CMU takes shipped inside the package.

The shipped files live in ``mocap/data/`` (see its README.md for the CMU attribution, what
each take is and checksums) and are found relative to this module, so an installed package
needs nothing outside itself.
"""

from __future__ import annotations

import os
from pathlib import Path

from .asf import read_amc, write_amc
from .bvh import read_bvh, write_bvh
from .skeleton import MocapFormatError, Motion, Skeleton

__all__ = [
    "read_motion",
    "write_motion",
    "find_skeleton",
    "shipped",
    "SHIPPED_TAKES",
    "SHIPPED_SKELETONS",
    "DATA_DIR",
]

DATA_DIR = Path(__file__).resolve().parent / "data"

#: AMC takes shipped in mocap/data/ (CMU subject_trial), with their skeletons in SHIPPED_SKELETONS.
SHIPPED_TAKES: tuple[str, ...] = ("05_02.amc", "18_15.amc", "19_15.amc", "60_04.amc", "61_05.amc")
SHIPPED_SKELETONS: tuple[str, ...] = ("05.asf", "18.asf", "19.asf", "60.asf", "61.asf")


def shipped(name: str) -> Path:
    """Path of a CMU file shipped in the package, e.g. ``shipped("05_02.amc")``.

    Parameters
    ----------
    name : str
        One of ``SHIPPED_TAKES`` or ``SHIPPED_SKELETONS``.

    Returns
    -------
    Path
    """
    if name not in SHIPPED_TAKES + SHIPPED_SKELETONS:
        raise FileNotFoundError(f"{name}: not shipped with volpose; choose one of "
                                f"{', '.join(SHIPPED_TAKES + SHIPPED_SKELETONS)}")
    path = DATA_DIR / name
    if not path.is_file():
        raise FileNotFoundError(f"{path}: shipped file is missing; reinstall volpose")
    return path


def find_skeleton(amc: str | os.PathLike) -> Path:
    """The ASF beside an AMC: the CMU-named one (``05_02.amc`` -> ``05.asf``), else
    ``skeleton.asf`` (the capture-folder convention)."""
    amc = Path(amc)
    candidates = []
    if "_" in amc.stem:
        candidates.append(amc.with_name(amc.stem.split("_")[0] + ".asf"))
    candidates.append(amc.with_name("skeleton.asf"))
    for c in candidates:
        if c.is_file():
            return c
    raise MocapFormatError(f"{amc}: no skeleton found (looked for "
                           f"{', '.join(str(c) for c in candidates)}); pass the ASF with "
                           "skeleton= (CLI: --skeleton X.asf)")


def read_motion(path: str | os.PathLike, *, skeleton: Skeleton | str | os.PathLike | None = None,
                fps: float | None = None) -> Motion:
    """Read an ``.amc`` (with its ASF) or ``.bvh`` file.

    Parameters
    ----------
    path : path-like
    skeleton : Skeleton or path-like, optional
        The ASF of an AMC; default :func:`find_skeleton`. Ignored for BVH.
    fps : float, optional
        AMC frame rate (default :func:`mocap.cmu_fps` of the name). For BVH, overrides the file's
        Frame Time.

    Returns
    -------
    Motion
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".amc":
        if not path.is_file():
            raise FileNotFoundError(f"{path}: AMC motion file not found; check the path")
        return read_amc(path, find_skeleton(path) if skeleton is None else skeleton, fps=fps)
    if suffix == ".bvh":
        motion = read_bvh(path)
        return motion if fps is None else motion.replace(fps=fps)
    raise MocapFormatError(f"{path}: unknown mocap format {suffix or '(no suffix)'!r}; "
                           "use a .amc (with its .asf) or .bvh file")


def write_motion(motion: Motion, path: str | os.PathLike) -> Path:
    """Write ``.bvh`` or ``.amc`` by suffix (an AMC's skeleton is written with write_asf)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".bvh":
        return write_bvh(motion, path)
    if suffix == ".amc":
        return write_amc(motion, path)
    raise MocapFormatError(f"{path}: cannot write {suffix or '(no suffix)'!r}; use .bvh or .amc")
