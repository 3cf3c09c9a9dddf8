"""Capture folders: calibrated multi-view silhouettes, optional ground truth and volumes.

A capture (docs/formats.md, "Capture folder") is a folder::

    capture/
      calibration.json                                   see carve.calibration
      silhouettes/<camera name>/<frame, 6 digits>.png    8-bit or 1-bit; > 127 is foreground
      poses.amc + skeleton.asf, or poses.bvh             optional ground truth, one frame per frame
      volumes/<frame, 6 digits>.npz                      optional carved hulls

Reading is lazy: :func:`open_capture` reads the calibration and lists the silhouette folders
(every camera must have every frame, indices contiguous from 0), and images are decoded only when
a frame is asked for. A frame's images are decoded by a small thread pool (``cv2.imread`` releases
the GIL), and :meth:`Capture.iter_frames` keeps the next frames decoding while the caller works on
the current one. Image sizes are checked against the calibration as each image is read.

Writing goes through :class:`CaptureWriter`, a context manager that fills ``<out>.partial`` and
renames it onto ``out`` only when the ``with`` block ends without an error. ``calibration.json``
is written last, so a failed run's ``<out>.partial`` is never mistaken for a capture. Silhouettes
are written as 1-bit PNGs (``cv2.IMWRITE_PNG_BILEVEL``; they read back as 0/255 with any PNG
reader): on masks they are smaller and both faster to encode and to decode than 8-bit PNGs, and
the bytes are deterministic for given pixels.

Examples
--------
>>> import tempfile, pathlib, numpy as np
>>> from carve.cameras import look_at
>>> from carve.calibration import Calibration
>>> cams = tuple(look_at(f"cam{k}", eye=[3 * np.cos(k), 3 * np.sin(k), 1.5], target=[0, 0, 1],
...                      focal=60.0, width=64, height=48) for k in range(3))
>>> out = pathlib.Path(tempfile.mkdtemp()) / "capture"
>>> with CaptureWriter(out, Calibration(cams)) as writer:
...     for i in range(2):
...         writer.write_frame(i, np.zeros((3, 48, 64), bool))
>>> capture = open_capture(out)
>>> capture.n_frames, capture.read_frame(1).shape
(2, (3, 48, 64))
"""

from __future__ import annotations

import os
import re
import shutil
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from carve._memory import aligned_empty
from carve.calibration import Calibration, read_calibration, write_calibration
from carve.cameras import Camera

if TYPE_CHECKING:  # mocap is imported lazily: capture folders work without ground truth
    from mocap import Motion

__all__ = [
    "Capture",
    "CaptureWriter",
    "open_capture",
    "FOREGROUND_THRESHOLD",
    "DEFAULT_THREADS",
]

#: A silhouette pixel is foreground when its grey value is above this.
FOREGROUND_THRESHOLD = 127

#: Decoding threads per capture: two keep both cores of a small machine busy; more only help
#: when the files sit on slow storage.
DEFAULT_THREADS = max(2, min(4, os.cpu_count() or 2))

CALIBRATION_FILE = "calibration.json"
SILHOUETTES_DIR = "silhouettes"
VOLUMES_DIR = "volumes"
_FRAME_DIGITS = 6
_MAX_FRAME = 10**_FRAME_DIGITS - 1
_FRAME_NAME = re.compile(r"^(\d{6})\.png$")
# 1-bit PNGs: smaller, and faster to encode and decode, than 8-bit ones for masks.
_PNG_PARAMS = [cv2.IMWRITE_PNG_BILEVEL, 1]


def frame_name(i: int) -> str:
    """``000042.png`` for frame 42."""
    return f"{i:0{_FRAME_DIGITS}d}.png"


def _check_index(i, n_frames: int, root: Path) -> int:
    if isinstance(i, bool) or not isinstance(i, int | np.integer):
        raise TypeError(f"frame index must be an integer, got {type(i).__name__}")
    i = int(i)
    if not 0 <= i < n_frames:
        raise ValueError(f"{root}: frame {i} is out of range; the capture has frames "
                         f"0-{n_frames - 1}")
    return i


@dataclass(frozen=True, slots=True)
class Capture:
    """An opened capture folder (see :func:`open_capture`); images are read on demand.

    Parameters
    ----------
    root : Path
        The capture folder.
    calibration : Calibration
    n_frames : int
        Number of frames (indices ``0 .. n_frames - 1``).
    threads : int
        Decoding threads used by :meth:`read_frame` and :meth:`iter_frames`.
    """

    root: Path
    calibration: Calibration
    n_frames: int
    threads: int = DEFAULT_THREADS

    @property
    def cameras(self) -> tuple[Camera, ...]:
        return self.calibration.cameras

    @property
    def fps(self) -> float:
        return self.calibration.fps

    @property
    def n_views(self) -> int:
        return len(self.calibration.cameras)

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)`` of :meth:`read_frame`'s images: the largest height and width."""
        return (max(c.height for c in self.cameras), max(c.width for c in self.cameras))

    def silhouette_path(self, camera: str | int, i: int) -> Path:
        """Path of camera ``camera``'s (name or view index) silhouette of frame ``i``."""
        name = self.cameras[camera].name if isinstance(camera, int) else camera
        return self.root / SILHOUETTES_DIR / name / frame_name(i)

    def volume_path(self, i: int) -> Path:
        """``volumes/<i, 6 digits>.npz``, where frame ``i``'s carved hull goes (may not exist)."""
        i = _check_index(i, self.n_frames, self.root)
        return self.root / VOLUMES_DIR / f"{i:0{_FRAME_DIGITS}d}.npz"

    # -- silhouettes ---------------------------------------------------------------------

    def _submit(self, pool: ThreadPoolExecutor, i: int) -> tuple[np.ndarray, list[Future]]:
        height, width = self.image_shape
        # Aligned, so that carving takes the decoded frame without copying it.
        frame = aligned_empty((self.n_views, height, width), bool)
        if not all(c.height == height and c.width == width for c in self.cameras):
            frame.fill(False)  # smaller images are padded with False
        futures = [
            pool.submit(_decode_into, self.silhouette_path(cam.name, i), cam, frame[k])
            for k, cam in enumerate(self.cameras)
        ]
        return frame, futures

    def read_frame(self, i: int) -> np.ndarray:
        """All views of frame ``i``.

        Returns
        -------
        (n_views, H, W) bool
            Foreground masks in calibration order; ``H, W`` = :attr:`image_shape`, and a smaller
            camera's image sits in the top-left corner, padded with False.

        Raises
        ------
        ValueError
            Index out of range, an unreadable or corrupt PNG, or an image whose size disagrees
            with the calibration (the message names the file).
        FileNotFoundError
            An image disappeared since the capture was opened.
        """
        i = _check_index(i, self.n_frames, self.root)
        with ThreadPoolExecutor(min(self.threads, self.n_views)) as pool:
            frame, futures = self._submit(pool, i)
            _wait(futures)
        return frame

    def iter_frames(
        self, start: int = 0, stop: int | None = None, *, prefetch: int = 2
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Frames ``start .. stop - 1`` in order, as ``(i, (n_views, H, W) bool)``.

        Up to ``prefetch`` frames after the current one are decoded in the background, so the
        files are read while the caller processes a frame. Each yielded array is new (safe to
        keep).

        Parameters
        ----------
        start, stop : int
            Half-open frame range; ``stop=None`` means the end. Negative values count from the
            end, as in slicing.
        prefetch : int
            Frames decoded ahead (>= 0).
        """
        start, stop, _ = slice(start, stop).indices(self.n_frames)
        if prefetch < 0:
            raise ValueError(f"prefetch must be >= 0, got {prefetch}")
        pool = ThreadPoolExecutor(min(self.threads, self.n_views))
        pending: deque[tuple[int, np.ndarray, list[Future]]] = deque()
        try:
            for i in range(start, stop):
                pending.append((i, *self._submit(pool, i)))
                if len(pending) > prefetch:
                    j, frame, futures = pending.popleft()
                    _wait(futures)
                    yield j, frame
            while pending:
                j, frame, futures = pending.popleft()
                _wait(futures)
                yield j, frame
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    # -- ground truth --------------------------------------------------------------------

    def ground_truth_path(self) -> Path | None:
        """``poses.amc`` or ``poses.bvh`` if the capture has ground truth, else None."""
        amc, bvh = self.root / "poses.amc", self.root / "poses.bvh"
        if amc.is_file() and bvh.is_file():
            raise ValueError(f"{self.root}: has both poses.amc and poses.bvh; keep only one "
                             "ground truth")
        if amc.is_file():
            return amc
        if bvh.is_file():
            return bvh
        return None

    def ground_truth(self) -> Motion | None:
        """The ground-truth motion (``poses.amc`` + ``skeleton.asf``, or ``poses.bvh``).

        Returns
        -------
        mocap.Motion or None
            One frame per capture frame, read by :func:`mocap.read_motion` with the capture's
            frame rate (AMC files store none; a BVH's own frame time is overridden); None when
            the capture has no ground truth.

        Raises
        ------
        ValueError
            ``poses.amc`` without ``skeleton.asf``, both AMC and BVH present, a malformed file,
            or a frame count that differs from the silhouettes'.
        """
        path = self.ground_truth_path()
        if path is None:
            return None
        from mocap import read_motion  # lazily: only captures with ground truth need mocap

        if path.suffix == ".amc":
            asf = self.root / "skeleton.asf"
            if not asf.is_file():
                raise FileNotFoundError(f"{asf}: missing; poses.amc needs its skeleton.asf "
                                        "beside it")
            # AMC stores no frame rate; the ground truth runs at the capture's.
            motion = read_motion(path, skeleton=asf, fps=self.fps)
        else:
            motion = read_motion(path, fps=self.fps)
        n = motion.n_frames
        if n != self.n_frames:
            raise ValueError(f"{path}: has {n} frames but the capture has {self.n_frames}; "
                             "the ground truth needs one frame per capture frame")
        return motion


def _wait(futures: list[Future]) -> None:
    """Wait for all futures and re-raise the first error (after all have finished)."""
    error = None
    for f in futures:
        exc = f.exception()
        if exc is not None and error is None:
            error = exc
    if error is not None:
        raise error


def _decode_into(path: Path, camera: Camera, out: np.ndarray) -> None:
    """Decode one silhouette PNG into ``out[:h, :w]`` (> 127 is foreground); runs in a thread."""
    # imread gives None for a missing, unreadable or corrupt file; tell them apart for the user.
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: silhouette is missing; every camera needs every "
                                    "frame")
        raise ValueError(f"{path}: unreadable or corrupt PNG; re-export this silhouette")
    if image.shape != (camera.height, camera.width):
        raise ValueError(
            f"{path}: image is {image.shape[1]}x{image.shape[0]} but camera {camera.name!r} is "
            f"{camera.width}x{camera.height} in the calibration; fix the calibration's "
            "width/height or re-export the image")
    np.greater(image, FOREGROUND_THRESHOLD, out=out[: camera.height, : camera.width])


def _list_frames(folder: Path) -> set[int]:
    frames = set()
    with os.scandir(folder) as entries:
        for entry in entries:
            if not entry.name.lower().endswith(".png"):
                continue  # other files (notes, thumbnails) are ignored
            match = _FRAME_NAME.match(entry.name)
            if match is None:
                raise ValueError(f"{folder / entry.name}: silhouette names must be the frame "
                                 "index in 6 digits (000000.png); rename it")
            frames.add(int(match.group(1)))
    return frames


def open_capture(path: str | os.PathLike, *, threads: int | None = None) -> Capture:
    """Open a capture folder and check its layout (images are read later, on demand).

    Checks that ``calibration.json`` is valid and that every camera has a silhouette folder
    holding every frame, indices contiguous from 0. Image sizes and PNG integrity are checked
    as frames are read.

    Parameters
    ----------
    path : path-like
        The capture folder.
    threads : int, optional
        Decoding threads (default :data:`DEFAULT_THREADS`).

    Returns
    -------
    Capture

    Raises
    ------
    FileNotFoundError
        No such folder, no ``calibration.json``, a missing camera folder or frame.
    ValueError
        A bad calibration, a badly named silhouette, no frames at all.
    """
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such capture folder; give the folder that holds "
                                f"{CALIBRATION_FILE} and {SILHOUETTES_DIR}/")
    calib_path = root / CALIBRATION_FILE
    if not calib_path.is_file():
        hint = " (a failed write; run it again)" if root.name.endswith(".partial") else ""
        raise FileNotFoundError(f"{calib_path}: missing, so {root} is not a capture folder"
                                f"{hint}; write a {CALIBRATION_FILE} (docs/formats.md)")
    calibration = read_calibration(calib_path)
    frames: dict[str, set[int]] = {}
    for cam in calibration.cameras:
        folder = root / SILHOUETTES_DIR / cam.name
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: missing silhouette folder of camera "
                                    f"{cam.name!r}; add it or remove the camera from "
                                    f"{CALIBRATION_FILE}")
        frames[cam.name] = _list_frames(folder)
    n_frames = max((max(f) + 1 for f in frames.values() if f), default=0)
    if n_frames == 0:
        raise ValueError(f"{root / SILHOUETTES_DIR}: no silhouette frames; add "
                         f"<camera>/{frame_name(0)} ...")
    for cam in calibration.cameras:
        missing = sorted(set(range(n_frames)) - frames[cam.name])
        if missing:
            first = root / SILHOUETTES_DIR / cam.name / frame_name(missing[0])
            raise FileNotFoundError(
                f"{first}: missing ({len(missing)} of camera {cam.name!r}'s {n_frames} frames "
                f"are absent); every camera needs every frame 0-{n_frames - 1}")
    threads = DEFAULT_THREADS if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return Capture(root=root, calibration=calibration, n_frames=n_frames, threads=threads)


# --- writing --------------------------------------------------------------------------------


def _looks_like_capture(path: Path) -> bool:
    return (path / CALIBRATION_FILE).is_file() or (path / SILHOUETTES_DIR).is_dir()


class CaptureWriter:
    """Write a capture folder atomically.

    Use as a context manager: everything goes into ``<out>.partial``; when the ``with`` block
    ends without an error, ``calibration.json`` is written and the folder is renamed onto
    ``out`` (replacing an existing capture there when ``overwrite``). After an error,
    ``<out>.partial`` stays behind for inspection, without ``calibration.json``, so it never
    opens as a capture; the next run replaces it.

    Parameters
    ----------
    out : path-like
        The capture folder to create.
    calibration : Calibration
    overwrite : bool
        Replace an existing capture at ``out`` (only a folder that is empty or looks like a
        capture is ever replaced).
    threads : int, optional
        PNG encoding threads.

    Examples
    --------
    ``with CaptureWriter(out, calibration) as w: w.write_frame(0, masks)``
    """

    def __init__(
        self,
        out: str | os.PathLike,
        calibration: Calibration,
        *,
        overwrite: bool = True,
        threads: int | None = None,
    ) -> None:
        if not isinstance(calibration, Calibration):
            raise TypeError(f"expected a Calibration, got {type(calibration).__name__}")
        self.out = Path(out)
        self.partial = self.out.with_name(self.out.name + ".partial")
        self.calibration = calibration
        self.overwrite = overwrite
        self.threads = DEFAULT_THREADS if threads is None else max(1, int(threads))
        self._frames: set[int] = set()
        self._gt_frames: int | None = None
        self._pool: ThreadPoolExecutor | None = None

    # -- context -------------------------------------------------------------------------

    def _check_out(self) -> None:
        if not self.out.exists():
            return
        if not self.overwrite:
            raise FileExistsError(f"{self.out}: already exists; remove it or allow overwrite")
        if not self.out.is_dir():
            raise FileExistsError(f"{self.out}: exists and is not a folder; choose another "
                                  "output path")
        if any(self.out.iterdir()) and not _looks_like_capture(self.out):
            raise FileExistsError(f"{self.out}: exists and is not a capture folder; refusing "
                                  "to replace it, choose another output path")

    def __enter__(self) -> CaptureWriter:
        self._check_out()
        if self.partial.exists():  # left by an earlier failed run of this same output
            shutil.rmtree(self.partial) if self.partial.is_dir() else self.partial.unlink()
        for cam in self.calibration.cameras:
            (self.partial / SILHOUETTES_DIR / cam.name).mkdir(parents=True)
        self._pool = ThreadPoolExecutor(min(self.threads, len(self.calibration.cameras)))
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)
        if exc_type is None:
            self._commit()
        return False

    def _commit(self) -> None:
        n = len(self._frames)
        if n == 0:
            raise ValueError(f"{self.out}: no frames were written; write at least one frame "
                             f"(the partial output is in {self.partial})")
        if self._frames != set(range(n)):
            gap = min(set(range(max(self._frames) + 1)) - self._frames)
            raise ValueError(f"{self.out}: frame {gap} was never written; frame indices must "
                             f"be contiguous from 0 (partial output in {self.partial})")
        if self._gt_frames is not None and self._gt_frames != n:
            raise ValueError(f"{self.out}: the ground truth has {self._gt_frames} frames but "
                             f"{n} frames were written; give one pose per frame")
        write_calibration(self.partial / CALIBRATION_FILE, self.calibration)
        self._check_out()  # something may have appeared at out meanwhile
        old = None
        if self.out.exists():
            old = self.out.with_name(f"{self.out.name}.old-{os.getpid()}")
            if old.exists():
                shutil.rmtree(old)
            os.replace(self.out, old)
        try:
            os.replace(self.partial, self.out)
        except BaseException:
            if old is not None:
                os.replace(old, self.out)  # put the previous capture back
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def _require_open(self) -> None:
        if self._pool is None:
            raise RuntimeError("use CaptureWriter as a context manager: with CaptureWriter(...) "
                               "as writer: ...")

    # -- content -------------------------------------------------------------------------

    def write_frame(self, i: int, silhouettes: np.ndarray | Sequence[np.ndarray]) -> None:
        """Write frame ``i``'s silhouettes, one PNG per camera.

        Parameters
        ----------
        i : int
            Frame index, 0 .. 999999; each index once, any order (contiguous at the end).
        silhouettes : (n_views, H, W) bool, or a sequence of (height_k, width_k) bool
            Foreground masks in calibration order. With one array, ``H, W`` are the largest
            camera size (as :meth:`Capture.read_frame` returns them) and each camera's image is
            its top-left ``height_k x width_k`` corner.
        """
        self._require_open()
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i <= _MAX_FRAME:
            raise ValueError(f"frame index must be an integer in 0-{_MAX_FRAME}, got {i!r}")
        i = int(i)
        if i in self._frames:
            raise ValueError(f"{self.out}: frame {i} written twice; write each frame once")
        cameras = self.calibration.cameras
        images = self._per_camera(i, silhouettes)
        futures = [
            self._pool.submit(_encode, self.partial / SILHOUETTES_DIR / cam.name / frame_name(i),
                              image)
            for cam, image in zip(cameras, images, strict=True)
        ]
        _wait(futures)
        self._frames.add(i)

    def _per_camera(self, i: int, silhouettes) -> list[np.ndarray]:
        cameras = self.calibration.cameras
        if isinstance(silhouettes, np.ndarray):
            height = max(c.height for c in cameras)
            width = max(c.width for c in cameras)
            expected = (len(cameras), height, width)
            if silhouettes.shape != expected:
                raise ValueError(f"frame {i}: silhouettes have shape {silhouettes.shape}, "
                                 f"expected {expected} (n_views, H, W)")
            arrays = [silhouettes[k, : c.height, : c.width] for k, c in enumerate(cameras)]
        else:
            arrays = [np.asarray(s) for s in silhouettes]
            if len(arrays) != len(cameras):
                raise ValueError(f"frame {i}: {len(arrays)} silhouettes for {len(cameras)} "
                                 "cameras; give one per camera")
            for cam, arr in zip(cameras, arrays, strict=True):
                if arr.shape != (cam.height, cam.width):
                    raise ValueError(f"frame {i}: camera {cam.name!r}'s silhouette has shape "
                                     f"{arr.shape}, expected {(cam.height, cam.width)}")
        for cam, arr in zip(cameras, arrays, strict=True):
            if arr.dtype != np.bool_:
                raise ValueError(f"frame {i}: camera {cam.name!r}'s silhouette is {arr.dtype}, "
                                 "expected bool; pass a mask such as image > 127")
        # 0/255 uint8, the PNG writer's input (a bool view would be read as 0/1).
        return [arr.view(np.uint8) * np.uint8(255) for arr in arrays]

    def write_ground_truth(self, motion: Motion) -> None:
        """Write the ground-truth motion, one frame per capture frame (checked at close).

        A motion whose skeleton was read from an ASF file (``motion.skeleton.source`` ends in
        ``.asf``) is written as ``poses.amc`` + ``skeleton.asf``, any other as ``poses.bvh``,
        with mocap's writers. Its frame rate is not stored by AMC; readers take the capture's.
        """
        self._require_open()
        import mocap  # lazily: captures without ground truth do not need mocap

        fps = self.calibration.fps
        if abs(motion.fps - fps) > 1e-6 * fps:
            raise ValueError(f"{self.out}: the ground truth runs at {motion.fps:g} fps but the "
                             f"capture at {fps:g}; resample it first (mocap.resample(motion, "
                             f"{fps:g}))")

        for name in ("poses.amc", "skeleton.asf", "poses.bvh"):
            (self.partial / name).unlink(missing_ok=True)
        if _has_asf_skeleton(motion):
            mocap.write_asf(motion.skeleton, self.partial / "skeleton.asf")
            mocap.write_amc(motion, self.partial / "poses.amc")
        else:
            mocap.write_bvh(motion, self.partial / "poses.bvh")
        self._gt_frames = motion.n_frames


def _has_asf_skeleton(motion) -> bool:
    """Whether the motion's skeleton was read from an ASF file (so AMC + ASF can hold it)."""
    return Path(motion.skeleton.source).suffix.lower() == ".asf"


def _encode(path: Path, image: np.ndarray) -> None:
    """Write one 0/255 mask as a 1-bit PNG; runs in a thread."""
    try:
        ok = cv2.imwrite(str(path), image, _PNG_PARAMS)
    except cv2.error as exc:
        raise OSError(f"{path}: could not write PNG ({exc.err}); check the disk") from None
    if not ok:
        raise OSError(f"{path}: could not write PNG; check the folder and free disk space")
