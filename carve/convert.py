"""Converters from two public multi-view silhouette sets to capture folders (docs/formats.md).

Neither data set may be shipped (see ``../shared/data/multiview/*/README.md``); these converters
let tests and benchmarks use a local copy::

    python -m carve.convert inria ../shared/data/multiview/inria_dancer /tmp/inria
    python -m carve.convert wd2   ../shared/data/multiview/wd2_20cam    /tmp/wd2

INRIA dancer (:func:`convert_inria_dancer`)
-------------------------------------------
Input: ``calibration/camXX.xml`` (the 12 entries of a 3x4 projection matrix ``P``, row-major,
between ``<camera>`` tags; ``[u w, v w, w] = P [X, 1]``, pixels with u = column and v = row) and
``silhouettes/silh_camXX_<frame id>.pbm`` (binary PBM, 780x582). OpenCV loads the PBM with the
dancer = 255 (PBM bit 0, white) and the background = 0; the converter checks that the foreground
is the minority of every image (about 4 %), so an inverted decode would be caught. Each ``P`` is
decomposed into ``K, R, t`` with :func:`carve.cameras.from_projection_matrix`; there is no
distortion. The world frame is kept as it is: metres, z up, the floor at z = 0 (the README's
carving puts the feet at z = -0.02). Cameras are named ``cam00`` ... ``cam07`` after their
files. Frame ``i`` of the capture is the ``i``-th frame id in sorted order (the copy has one,
``00023_0000008550``). The frame rate is not documented; the capture gets the default 30 fps.

WD2 20-camera frame (:func:`convert_wd2`)
-----------------------------------------
Input: ``calibParamsI.txt`` (per camera: index ``k``, ``K`` (3 rows, with a small skew), two
distortion coefficients ``d1 d2``, ``[R | t]`` (3 rows, world to camera) with
``x_c = R X + t``) and ``wd_segmented/WD2_<k>_<frame>_segmented.png`` (RGB masks, white =
foreground, grey > 127 as foreground). ``d1 d2`` are taken as OpenCV's radial ``k1 k2`` (the
README's reading; it moves the subject by <= 1.7 px either way). Cameras are named ``cam00`` ...
``cam19`` after ``k``.

The source world is camera 0's frame (x right, y down, z forward) in undocumented units. The
converter maps it to the toolkit's world (metres, z up, floor z = 0) by a similarity
``X_new = s Rw (X_src - o)``, found from the data as follows:

1. **Scale** ``s = 0.1`` m per unit: the README infers decimetres (the carved person is about
   16.6 units tall and the cameras sit on a ring of radius ~20 units), an assumption, not a
   documented fact.
2. **Up**: the 20 camera centres lie on a nearly planar ring (the dome's camera ring, planar to
   about +-0.7 units); the plane's normal (least squares, SVD) is the vertical. Its sign is
   chosen so that up points the way image rows decrease (the cameras are upright). This normal
   agrees with the README's up direction (-0.04, -0.91, -0.42) to within ~2 degrees.
3. **Horizontal axes**: world y is camera 0's viewing direction projected onto the floor plane;
   world x = y x z (right-handed).
4. **Origin**: on the ring's axis (through the centroid of the camera centres, along up), at the
   height of the floor. The data give no floor plane, so the subject is assumed to stand on
   it, and the floor is the level of her soles, found from a plain visual hull of the
   silhouettes (0.5-unit voxels, then 0.1-unit voxels near the bottom): not the hull's lowest
   point, which is the tip of the cone the cameras cannot see under a foot (~4 cm lower here),
   but the lowest horizontal section that is at least 90 % as wide as the widest section in
   the bottom ~15 cm (the sole; the ankle above it is narrower). Expect the floor to be right
   to about 1-2 cm.

Steps 2-4 use the first frame's silhouettes. In camera terms: ``R_new = R Rw^T`` and
``t_new = s (R o + t)``; pixels are unchanged (the converter's summary carries the 4x4
``world_from_source``). The
capture frame rate is not documented either; the capture gets the default 30 fps.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from carve.calibration import Calibration
from carve.cameras import Camera, from_projection_matrix, project
from carve.capture import FOREGROUND_THRESHOLD, CaptureWriter

__all__ = ["convert_inria_dancer", "convert_wd2", "ConversionSummary", "WD2_METRES_PER_UNIT",
           "main"]

#: Assumed size of one WD2 calibration unit (the README's decimetre inference).
WD2_METRES_PER_UNIT = 0.1

# Voxel edges (source units, ~decimetres) of the coarse hull that finds the WD2 floor.
_WD2_COARSE_VOXEL = 0.5
_WD2_FINE_VOXEL = 0.1
# The floor search looks at the hull's bottom 1.5 units (~15 cm; the foot and ankle) and takes
# the lowest layer with at least this fraction of the widest section there.
_FLOOR_WINDOW = 1.5
_FLOOR_SECTION = 0.9

# A person in a room covers far less than half of an image; more means an inverted mask.
_MAX_FOREGROUND_FRACTION = 0.5


@dataclass(frozen=True, slots=True)
class ConversionSummary:
    """What a converter wrote.

    Parameters
    ----------
    out : Path
        The capture folder.
    n_views, n_frames : int
    source_frames : tuple of str
        Source frame ids, in capture frame order.
    foreground_fraction : (n_views,) float64
        Mean foreground fraction per camera.
    world_from_source : (4, 4) float64
        Homogeneous map of source world points to capture world points (identity for INRIA).
    """

    out: Path
    n_views: int
    n_frames: int
    source_frames: tuple[str, ...]
    foreground_fraction: np.ndarray
    world_from_source: np.ndarray


def _read_mask(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: unreadable or corrupt image; restore the source file")
    mask = image > FOREGROUND_THRESHOLD
    if mask.mean() > _MAX_FOREGROUND_FRACTION:
        raise ValueError(f"{path}: {mask.mean():.0%} of the pixels are foreground, so the mask "
                         "looks inverted; check the silhouette polarity")
    return mask


def _frames_by_camera(files: dict[str, dict[str, Path]], folder: Path) -> list[str]:
    """The frame ids every camera has (sorted); error if the cameras disagree."""
    ids = None
    for cam, by_frame in files.items():
        if not by_frame:
            raise FileNotFoundError(f"{folder}: no silhouettes for camera {cam}; restore them")
        if ids is None:
            ids = set(by_frame)
        elif set(by_frame) != ids:
            missing = sorted(ids ^ set(by_frame))[0]
            raise FileNotFoundError(f"{folder}: camera {cam} and the others disagree on frame "
                                    f"{missing!r}; every camera needs every frame")
    return sorted(ids or ())


def _write(out, cameras: Sequence[Camera], files, frame_ids, world_from_source) -> \
        ConversionSummary:
    fractions = np.zeros(len(cameras))
    with CaptureWriter(out, Calibration(tuple(cameras))) as writer:
        for i, frame_id in enumerate(frame_ids):
            masks = []
            for cam in cameras:
                path = files[cam.name][frame_id]
                mask = _read_mask(path)
                if mask.shape != (cam.height, cam.width):
                    raise ValueError(f"{path}: image is {mask.shape[1]}x{mask.shape[0]}, other "
                                     f"frames of {cam.name} are {cam.width}x{cam.height}; "
                                     "every frame of a camera must have one size")
                masks.append(mask)
            fractions += [m.mean() for m in masks]
            writer.write_frame(i, masks)
    return ConversionSummary(out=Path(out), n_views=len(cameras), n_frames=len(frame_ids),
                             source_frames=tuple(frame_ids),
                             foreground_fraction=fractions / len(frame_ids),
                             world_from_source=world_from_source)


def _image_size(path: Path) -> tuple[int, int]:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: unreadable or corrupt image; restore the source file")
    return image.shape[1], image.shape[0]


# --- INRIA dancer ---------------------------------------------------------------------------


_XML_CAMERA = re.compile(r"<camera>(.*?)</camera>", re.DOTALL)


def read_inria_projection(path: Path) -> np.ndarray:
    """The (3, 4) ``P`` of one INRIA ``camXX.xml``."""
    match = _XML_CAMERA.search(path.read_text())
    if match is None:
        raise ValueError(f"{path}: no <camera> ... </camera> element; expected the 12 entries "
                         "of P")
    try:
        values = [float(v) for v in match.group(1).split()]
    except ValueError:
        raise ValueError(f"{path}: <camera> holds non-numbers; expected the 12 entries of "
                         "P") from None
    if len(values) != 12:
        raise ValueError(f"{path}: <camera> holds {len(values)} numbers; expected the 12 "
                         "entries of P, row-major")
    return np.array(values).reshape(3, 4)


def convert_inria_dancer(src: str | os.PathLike, out: str | os.PathLike) -> ConversionSummary:
    """Convert the INRIA dancer (8 views, 3x4 P, PBM silhouettes) into a capture folder.

    Parameters
    ----------
    src : path-like
        The ``inria_dancer`` folder (``calibration/``, ``silhouettes/``).
    out : path-like
        The capture folder to write (replaced if it is a capture).

    Returns
    -------
    ConversionSummary
    """
    src = Path(src)
    calib_dir, silh_dir = src / "calibration", src / "silhouettes"
    for folder in (calib_dir, silh_dir):
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: missing; give the inria_dancer folder (with "
                                    "calibration/ and silhouettes/)")
    xmls = sorted(calib_dir.glob("cam*.xml"))
    if not xmls:
        raise FileNotFoundError(f"{calib_dir}: no cam*.xml calibration files; restore them")
    files: dict[str, dict[str, Path]] = {}
    for xml in xmls:
        name = xml.stem
        pattern = re.compile(rf"^silh_{re.escape(name)}_(.+)\.pbm$")
        files[name] = {m.group(1): p for p in silh_dir.iterdir()
                       if (m := pattern.match(p.name))}
    frame_ids = _frames_by_camera(files, silh_dir)
    cameras = []
    for xml in xmls:
        width, height = _image_size(files[xml.stem][frame_ids[0]])
        try:
            cameras.append(from_projection_matrix(read_inria_projection(xml), name=xml.stem,
                                                  width=width, height=height))
        except ValueError as exc:
            raise ValueError(f"{xml}: {exc}") from None
    return _write(out, cameras, files, frame_ids, np.eye(4))


# --- WD2 ------------------------------------------------------------------------------------


def read_wd2_calibration(path: Path) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray]]:
    """Blocks of ``calibParamsI.txt``: ``(k, K (3,3), d (2,), R (3,3), t (3,))`` in file order."""
    try:
        values = [float(v) for v in path.read_text().split()]
    except ValueError:
        raise ValueError(f"{path}: holds non-numbers; expected blocks of 24 numbers (k, K, "
                         "d1 d2, [R|t])") from None
    if not values or len(values) % 24:
        raise ValueError(f"{path}: {len(values)} numbers is not a whole number of 24-number "
                         "camera blocks (k, K, d1 d2, [R|t]); restore the file")
    blocks = []
    for b in np.array(values).reshape(-1, 24):
        rt = b[12:24].reshape(3, 4)
        blocks.append((int(b[0]), b[1:10].reshape(3, 3), b[10:12], rt[:, :3], rt[:, 3]))
    return blocks


def _nearest_rotation(R: np.ndarray) -> np.ndarray:  # noqa: N803
    u, _, vt = np.linalg.svd(R)  # the file prints R to 6 decimals: R R^T = I to ~2e-6
    return u @ vt


def _occupied(cameras: Sequence[Camera], masks: Sequence[np.ndarray],
              points: np.ndarray) -> np.ndarray:
    """(n,) bool: points inside every camera's silhouette (their centres' pixels)."""
    inside = np.ones(len(points), bool)
    for cam, mask in zip(cameras, masks, strict=True):
        idx = np.flatnonzero(inside)
        pixels, depth = project(cam, points[idx])
        with np.errstate(invalid="ignore"):
            u = np.floor(pixels[:, 0] + 0.5)
            v = np.floor(pixels[:, 1] + 0.5)
            ok = (depth > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        hit = np.zeros(len(idx), bool)
        hit[ok] = mask[v[ok].astype(np.intp), u[ok].astype(np.intp)]
        inside[idx] = hit
    return inside


def _hull(cameras, masks, frame: np.ndarray, origin: np.ndarray, lo: np.ndarray,
          hi: np.ndarray, voxel: float) -> tuple[list[np.ndarray], np.ndarray]:
    """A plain visual hull on a grid in the axes ``frame`` (rows) about ``origin``.

    Returns the grid's voxel-centre coordinates per axis and the (nx, ny, nz) occupancy.
    """
    axes = [np.arange(a + voxel / 2, b, voxel) for a, b in zip(lo, hi, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    occupied = _occupied(cameras, masks, origin + grid @ frame)
    return axes, occupied.reshape(*(len(a) for a in axes))


def _bounds(axes, occupancy) -> tuple[np.ndarray, np.ndarray] | None:
    """Min and max voxel centre of the occupied voxels, or None if there are none."""
    if not occupancy.any():
        return None
    idx = np.argwhere(occupancy)
    lo = np.array([a[i] for a, i in zip(axes, idx.min(axis=0), strict=True)])
    hi = np.array([a[i] for a, i in zip(axes, idx.max(axis=0), strict=True)])
    return lo, hi


def wd2_world_frame(cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> \
        tuple[np.ndarray, np.ndarray]:
    """The source-to-capture similarity of the module docstring, in source units.

    Returns
    -------
    frame : (3, 3) float64
        ``Rw``: rows are the capture world's x, y, z axes in source coordinates.
    origin : (3,) float64
        ``o``: the capture world's origin in source coordinates.
    """
    centres = np.array([c.center for c in cameras])
    centroid = centres.mean(axis=0)
    up = np.linalg.svd(centres - centroid)[2][2]  # normal of the ring's best-fit plane
    image_up = -np.mean([c.R[1] for c in cameras], axis=0)  # camera -y: up in the image
    if up @ image_up < 0:
        up = -up
    forward = cameras[0].R[2] - (cameras[0].R[2] @ up) * up
    y = forward / np.linalg.norm(forward)
    x = np.cross(y, up)
    frame = np.stack([x, y, up])
    radius = float(np.median(np.linalg.norm((centres - centroid) @ frame[:2].T, axis=1)))
    # Coarse hull inside the ring, from 2 ring radii below the cameras up to their height.
    lo = np.array([-0.7 * radius, -0.7 * radius, -2.0 * radius])
    hi = np.array([0.7 * radius, 0.7 * radius, 0.0])
    coarse = _bounds(*_hull(cameras, masks, frame, centroid, lo, hi, _WD2_COARSE_VOXEL))
    if coarse is None:
        raise ValueError("WD2: the silhouettes carve an empty hull inside the camera ring; "
                         "check the calibration and the masks")
    c_lo, c_hi = coarse
    # Finer hull over the bottom of the coarse one. Below a foot the hull is a cone (the views
    # cannot see under the sole) whose depth grows with the foot's width, so its lowest point
    # lies under the floor (by ~4 cm in WD2). The sole is the widest horizontal section near
    # the bottom (the ankle above is narrower, the cone below shrinks): the floor is the lowest
    # layer whose section reaches _FLOOR_SECTION of the widest one in the bottom window.
    pad = _WD2_COARSE_VOXEL
    f_lo = c_lo - pad
    f_hi = np.array([c_hi[0] + pad, c_hi[1] + pad, c_lo[2] + _FLOOR_WINDOW + 2 * pad])
    axes, occupancy = _hull(cameras, masks, frame, centroid, f_lo, f_hi, _WD2_FINE_VOXEL)
    section = occupancy.sum(axis=(0, 1))
    if not section.any():
        raise ValueError("WD2: the fine hull near the floor is empty; check the masks")
    bottom = int(np.argmax(section > 0))
    window = section[: bottom + int(round(_FLOOR_WINDOW / _WD2_FINE_VOXEL)) + 1]
    floor = axes[2][int(np.argmax(window >= _FLOOR_SECTION * window.max()))]
    return frame, centroid + floor * up


def convert_wd2(src: str | os.PathLike, out: str | os.PathLike) -> ConversionSummary:
    """Convert the WD2 20-camera frame into a capture folder (metres, z up, floor z = 0).

    See the module docstring for how the world frame is found.

    Parameters
    ----------
    src : path-like
        The ``wd2_20cam`` folder (``calibParamsI.txt``, ``wd_segmented/``).
    out : path-like
        The capture folder to write (replaced if it is a capture).

    Returns
    -------
    ConversionSummary
        ``world_from_source`` maps source points (camera 0's frame, source units) to metres.
    """
    src = Path(src)
    calib_path, seg_dir = src / "calibParamsI.txt", src / "wd_segmented"
    if not calib_path.is_file():
        raise FileNotFoundError(f"{calib_path}: missing; give the wd2_20cam folder")
    if not seg_dir.is_dir():
        raise FileNotFoundError(f"{seg_dir}: missing; give the wd2_20cam folder")
    blocks = read_wd2_calibration(calib_path)
    pattern = re.compile(r"^WD2_(\d+)_(\d+)_segmented\.png$")
    by_index: dict[int, dict[str, Path]] = {}
    for p in seg_dir.iterdir():
        if m := pattern.match(p.name):
            by_index.setdefault(int(m.group(1)), {})[m.group(2)] = p
    files = {f"cam{k:02d}": by_index.get(k, {}) for k, *_ in blocks}
    frame_ids = _frames_by_camera(files, seg_dir)
    source_cams = []
    for k, K, d, R, t in blocks:  # noqa: N806
        name = f"cam{k:02d}"
        width, height = _image_size(files[name][frame_ids[0]])
        try:
            source_cams.append(Camera(name=name, K=K, R=_nearest_rotation(R), t=t, width=width,
                                      height=height, dist=np.array([d[0], d[1], 0.0, 0.0, 0.0])))
        except ValueError as exc:
            raise ValueError(f"{calib_path}: {exc}") from None
    masks = [_read_mask(files[c.name][frame_ids[0]]) for c in source_cams]
    frame, origin = wd2_world_frame(source_cams, masks)
    s = WD2_METRES_PER_UNIT
    cameras = [c.replace(R=_nearest_rotation(c.R @ frame.T), t=s * (c.R @ origin + c.t))
               for c in source_cams]
    world_from_source = np.eye(4)
    world_from_source[:3, :3] = s * frame
    world_from_source[:3, 3] = -s * frame @ origin
    return _write(out, cameras, files, frame_ids, world_from_source)


# --- command line ---------------------------------------------------------------------------

_CONVERTERS = {"inria": convert_inria_dancer, "wd2": convert_wd2}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m carve.convert {inria,wd2} SRC OUT``; exit code 2 on bad input."""
    parser = argparse.ArgumentParser(
        prog="python -m carve.convert",
        description="Convert a public multi-view silhouette set into a capture folder.")
    parser.add_argument("format", choices=sorted(_CONVERTERS),
                        help="inria: INRIA dancer (3x4 P, PBM); wd2: the WD2 20-camera frame")
    parser.add_argument("src", type=Path, help="the data set's folder")
    parser.add_argument("out", type=Path, help="capture folder to write")
    args = parser.parse_args(argv)
    try:
        summary = _CONVERTERS[args.format](args.src, args.out)
    except (ValueError, OSError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    fractions = ", ".join(f"{f:.1%}" for f in summary.foreground_fraction)
    print(f"wrote {summary.out}: {summary.n_views} cameras, {summary.n_frames} frame(s) "
          f"{list(summary.source_frames)}; foreground {fractions}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
