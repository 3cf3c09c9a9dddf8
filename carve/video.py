"""Camera videos: one per calibrated camera, matched by name, read frame by frame.

A studio records one video per camera (any container ``cv2.VideoCapture`` reads) into one
folder. :func:`open_videos` matches the calibration's cameras to the files by name
(:func:`match_names`: the exact stem first, then :func:`normalise_name`, so ``cam_01`` finds
``cam01.mp4``), opens every video once to check that it decodes, and checks its frame size
against the camera's image size. :class:`VideoSet` holds what it found; capture frame ``i`` is
frame ``i + offset`` of each camera's video (:attr:`VideoSet.offsets`, for cameras whose
recording started late or early), and :meth:`VideoSet.frame_range` resolves ``A:B`` against
the videos' lengths. :class:`VideoReader` then decodes the range, one thread per camera
(``cv2`` releases the GIL while it decodes), the next frame already decoding while the caller
works on the current one.

Frame sizes: H.264 and HEVC code images in blocks of 16 pixels, and a calibration tool may
record the coded size (1088) where the video player shows the cropped one (1080). A video up to
:data:`CODEC_BLOCK` - 1 pixels narrower or shorter than its camera is therefore taken for the
camera's image cropped at the right and bottom (pixel coordinates unchanged; the missing
columns and rows are background); any other difference is an error naming both sizes.

Errors are one-line ``ValueError`` / ``FileNotFoundError`` naming the file or camera and the fix.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from carve.cameras import Camera

__all__ = [
    "CODEC_BLOCK",
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "VideoInfo",
    "VideoReader",
    "VideoSet",
    "list_files",
    "match_names",
    "normalise_name",
    "open_videos",
    "probe_video",
    "read_frame",
]

#: File suffixes taken for videos when a folder is listed (lower case).
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv",
                  ".mts", ".ts", ".flv", ".mjpeg", ".mjpg")
#: File suffixes of still images (a background plate may be one image per camera).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
#: Largest block edge of the common codecs (pixels): a video smaller than its camera by less
#: than this is the camera's image cropped at the right / bottom.
CODEC_BLOCK = 16

_DIGITS = re.compile(r"\d+")


def normalise_name(name: str) -> str:
    """The key names are matched by: lower case, only letters and digits, no leading zeros.

    ``"Cam_01"``, ``"cam01"`` and ``"CAM-1"`` all give ``"cam1"``; a run of zeros keeps one
    (``"cam_00"`` -> ``"cam0"``).
    """
    text = re.sub(r"[^0-9a-z]", "", name.lower())
    return _DIGITS.sub(lambda m: str(int(m.group())), text)


def list_files(folder: str | os.PathLike, suffixes: Sequence[str], what: str) -> list[Path]:
    """The files in ``folder`` (not recursive, hidden files left out) with one of ``suffixes``.

    Raises
    ------
    FileNotFoundError, NotADirectoryError
        ``folder`` is missing or a file.
    ValueError
        It holds no such file.
    """
    folder = Path(folder)
    if not folder.exists():
        raise FileNotFoundError(f"{what} {folder}: no such folder; give the folder of the "
                                "videos, one per camera")
    if not folder.is_dir():
        raise NotADirectoryError(f"{what} {folder}: is a file, not a folder; give the folder "
                                 "that holds one file per camera")
    files = sorted(p for p in folder.iterdir()
                   if p.is_file() and not p.name.startswith(".")
                   and p.suffix.lower() in suffixes)
    if not files:
        raise ValueError(f"{what} {folder}: no {' / '.join(suffixes[:4])}... files in it; give "
                         "the folder that holds one file per camera")
    return files


def match_names(cameras: Sequence[str], files: Sequence[Path], *, what: str = "video",
                where: str = "") -> dict[str, Path]:
    """Match each camera name to one file by its stem.

    A file whose stem equals the camera's name wins; otherwise the one file whose stem has the
    camera's :func:`normalise_name` key. A file is matched to at most one camera.

    Parameters
    ----------
    cameras : sequence of str
        Camera names (calibration order).
    files : sequence of Path
    what, where : str
        For the messages (``"video"``, the folder).

    Returns
    -------
    dict
        Camera name -> file, in camera order.

    Raises
    ------
    ValueError
        A camera without a file (naming it and the files found), two files that match one
        camera, or one file that two cameras match.
    """
    found = ", ".join(p.name for p in files) or "none"
    by_stem: dict[str, list[Path]] = {}
    by_key: dict[str, list[Path]] = {}
    for p in files:
        stem = p.stem
        by_stem.setdefault(stem, []).append(p)
        by_key.setdefault(normalise_name(stem), []).append(p)
    mapping: dict[str, Path] = {}
    for name in cameras:
        candidates = by_stem.get(name) or by_key.get(normalise_name(name), [])
        if not candidates:
            raise ValueError(f"camera {name}: no {what} for it in {where or 'the folder'} "
                             f"(found: {found}); name each file after its camera "
                             f"({name}.mp4, or {normalise_name(name)}.mp4)")
        if len(candidates) > 1:
            raise ValueError(f"camera {name}: {len(candidates)} {what}s match it "
                             f"({', '.join(p.name for p in candidates)}); keep one per camera")
        mapping[name] = candidates[0]
    owners: dict[Path, list[str]] = {}
    for name, p in mapping.items():
        owners.setdefault(p, []).append(name)
    for p, names in owners.items():
        if len(names) > 1:
            raise ValueError(f"{what} {p}: matches cameras {' and '.join(names)}; give each "
                             "camera its own file")
    return mapping


@dataclass(frozen=True, slots=True)
class VideoInfo:
    """One camera's video, as probed.

    Parameters
    ----------
    camera : str
        The calibration's camera name.
    path : Path
    n_frames : int
        Frames in the video (its container's count).
    width, height : int
        Decoded frame size in pixels.
    fps : float
        The container's frame rate (0 when it records none).
    """

    camera: str
    path: Path
    n_frames: int
    width: int
    height: int
    fps: float


def probe_video(path: str | os.PathLike, camera: str = "") -> VideoInfo:
    """Open ``path`` and decode its first frame.

    Raises
    ------
    ValueError
        ``cv2`` cannot open it or decode a frame of it (not a video, or a codec this OpenCV
        build lacks).
    """
    path = Path(path)
    cap = cv2.VideoCapture(str(path))
    try:
        ok, frame = cap.read() if cap.isOpened() else (False, None)
        if not ok or frame is None:
            raise ValueError(f"{path}: not a video cv2 can read (no frame decodes"
                             f"{', camera ' + camera if camera else ''}); give a video file "
                             "(mp4, avi, mov, ...)")
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        cap.release()
    if n <= 0:  # some containers record no count: count by decoding
        n = _count_frames(path)
    return VideoInfo(camera=camera, path=path, n_frames=n, width=int(frame.shape[1]),
                     height=int(frame.shape[0]), fps=fps if np.isfinite(fps) else 0.0)


def _count_frames(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def _check_size(info: VideoInfo, camera: Camera) -> None:
    dw, dh = camera.width - info.width, camera.height - info.height
    if not (0 <= dw < CODEC_BLOCK and 0 <= dh < CODEC_BLOCK):
        raise ValueError(f"camera {camera.name}: {info.path.name} is {info.width}x{info.height} "
                         f"pixels but the calibration's image is {camera.width}x"
                         f"{camera.height}; give the video this camera was calibrated for (or "
                         "a calibration of this video's size)")


@dataclass(frozen=True, slots=True)
class VideoSet:
    """The videos of a rig, one per camera in calibration order.

    Parameters
    ----------
    videos : tuple of VideoInfo
    offsets : tuple of int
        Per camera: capture frame ``i`` is video frame ``i + offsets[k]`` (``>= 0``).
    folder : Path
    """

    videos: tuple[VideoInfo, ...]
    offsets: tuple[int, ...]
    folder: Path

    def __post_init__(self) -> None:
        if len(self.offsets) != len(self.videos):
            raise ValueError(f"VideoSet: {len(self.offsets)} offsets for {len(self.videos)} "
                             "videos")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.camera for v in self.videos)

    @property
    def usable(self) -> tuple[int, ...]:
        """Per camera, the capture frames its video holds (``n_frames - offset``)."""
        return tuple(v.n_frames - o for v, o in zip(self.videos, self.offsets, strict=True))

    @property
    def fps(self) -> float | None:
        """The videos' common frame rate, or None when they disagree or record none."""
        rates = [v.fps for v in self.videos]
        if min(rates) <= 0 or max(rates) - min(rates) > 1e-3 * max(rates):
            return None
        return float(np.mean(rates))

    def lengths(self) -> str:
        """``cam01 100 frames, cam02 98 frames (offset 2)``: for messages."""
        return ", ".join(f"{v.camera} {v.n_frames} frames" + (f" (offset {o})" if o else "")
                         for v, o in zip(self.videos, self.offsets, strict=True))

    def frame_range(self, frames: tuple[int | None, int | None] = (None, None)
                    ) -> tuple[int, int]:
        """Resolve capture frames ``A:B`` (half-open, ``None``: start / end) against the videos.

        Without ``B``, the videos must hold equally many capture frames (after offsets).

        Raises
        ------
        ValueError
            The range leaves some video (naming the camera and its length), or ``B`` is not
            given and the videos differ in length (saying which camera has how many frames).
        """
        a, b = frames
        a = 0 if a is None else int(a)
        usable = self.usable
        shortest = min(usable)
        if b is None:
            if len(set(usable)) > 1:
                raise ValueError(f"the videos differ in length ({self.lengths()}); give "
                                 f"--frames A:B with B <= {shortest} to use the frames every "
                                 "video has, or --offsets to line their starts up")
            b = shortest
        b = int(b)
        if not 0 <= a < b:
            raise ValueError(f"--frames {a}:{b}: expected 0 <= A < B")
        if b > shortest:
            k = usable.index(shortest)
            raise ValueError(f"--frames {a}:{b} is out of range: camera {self.names[k]} "
                             f"({self.videos[k].path.name}) has {self.videos[k].n_frames} "
                             f"frames{f' and offset {self.offsets[k]}' if self.offsets[k] else ''}"
                             f"; give A:B with B <= {shortest}")
        return a, b

    def mapping_lines(self, cameras: Sequence[Camera] | None = None) -> list[str]:
        """One line per camera: ``cam_01 <- cam01.mp4 (100 frames, 1080x1920, 60 fps)``."""
        lines = []
        for k, v in enumerate(self.videos):
            extra = []
            if self.offsets[k]:
                extra.append(f"offset {self.offsets[k]}")
            if cameras is not None and (cameras[k].width, cameras[k].height) != (v.width,
                                                                                 v.height):
                extra.append(f"padded to the calibration's {cameras[k].width}x"
                             f"{cameras[k].height} at the right / bottom")
            lines.append(f"{v.camera} <- {v.path.name} ({v.n_frames} frames, {v.width}x"
                         f"{v.height}, {v.fps:g} fps{''.join('; ' + e for e in extra)})")
        return lines


def _offsets(cameras: Sequence[str], offsets: Mapping[str, int] | None) -> tuple[int, ...]:
    offsets = dict(offsets or {})
    keys = {normalise_name(n): n for n in cameras}
    by_camera = {}
    for name, value in offsets.items():
        camera = name if name in cameras else keys.get(normalise_name(name))
        if camera is None:
            raise ValueError(f"--offsets {name}={value}: no camera {name!r} in the calibration "
                             f"(cameras: {', '.join(cameras)})")
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"--offsets {name}={value}: an offset is a whole number of frames "
                             ">= 0 (the frames of that camera's video to skip)")
        by_camera[camera] = int(value)
    return tuple(by_camera.get(n, 0) for n in cameras)


def open_videos(folder: str | os.PathLike, cameras: Sequence[Camera], *,
                offsets: Mapping[str, int] | None = None) -> VideoSet:
    """Match the cameras to the videos in ``folder``, probe each, check its frame size.

    Parameters
    ----------
    folder : path-like
        One video per camera (:data:`VIDEO_SUFFIXES`), named after it.
    cameras : sequence of Camera
        The calibration's cameras.
    offsets : mapping of str to int, optional
        Camera name (or a name that normalises alike) -> frames of its video to skip.

    Returns
    -------
    VideoSet

    Raises
    ------
    ValueError
        A camera without a video, a file that does not decode, a frame size that is not the
        camera's, a bad offset.
    """
    folder = Path(folder)
    names = [c.name for c in cameras]
    shifts = _offsets(names, offsets)
    mapping = match_names(names, list_files(folder, VIDEO_SUFFIXES, "VIDEOS"), what="video",
                          where=str(folder))
    infos = []
    for cam in cameras:
        info = probe_video(mapping[cam.name], cam.name)
        _check_size(info, cam)
        infos.append(info)
    return VideoSet(videos=tuple(infos), offsets=shifts, folder=folder)


def _open_at(info: VideoInfo, start: int) -> cv2.VideoCapture:
    """A capture positioned before video frame ``start`` (frames skipped by grabbing them,
    which is exact in every container, where seeking is not)."""
    cap = cv2.VideoCapture(str(info.path))
    for j in range(start):
        if not cap.grab():
            cap.release()
            raise ValueError(f"{info.path}: frame {j} does not decode (camera {info.camera}, "
                             f"{info.n_frames} frames announced); re-encode the video")
    return cap


def _read(cap: cv2.VideoCapture, info: VideoInfo, j: int) -> np.ndarray:
    ok, frame = cap.read()
    if not ok or frame is None:
        raise ValueError(f"{info.path}: frame {j} does not decode (camera {info.camera}, "
                         f"{info.n_frames} frames announced); re-encode the video, or give "
                         f"--frames that end before {j}")
    return frame


class VideoReader:
    """Decode capture frames ``A:B`` of every camera, in order.

    Use as a context manager; iterating yields ``(i, frames)`` with ``i`` the capture frame and
    ``frames`` a list of ``(height_k, width_k, 3) uint8`` BGR images in camera order.

    Parameters
    ----------
    videos : VideoSet
    frames : (int, int)
        The resolved range (:meth:`VideoSet.frame_range`).
    threads : int, optional
        Decoding threads (default: one per camera, at most 8).
    """

    def __init__(self, videos: VideoSet, frames: tuple[int, int], *,
                 threads: int | None = None) -> None:
        self.videos = videos
        self.frames = (int(frames[0]), int(frames[1]))
        self.threads = threads or min(8, len(videos.videos))
        self._caps: list[cv2.VideoCapture] = []
        self._pool: ThreadPoolExecutor | None = None

    def __enter__(self) -> VideoReader:
        a = self.frames[0]
        self._pool = ThreadPoolExecutor(self.threads)
        try:
            self._caps = list(self._pool.map(
                lambda k: _open_at(self.videos.videos[k], a + self.videos.offsets[k]),
                range(len(self.videos.videos))))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)
        for cap in self._caps:
            cap.release()
        self._caps = []
        return False

    def _submit(self, i: int) -> list[Future]:
        assert self._pool is not None
        return [self._pool.submit(_read, cap, info, i + off)
                for cap, info, off in zip(self._caps, self.videos.videos, self.videos.offsets,
                                          strict=True)]

    def __iter__(self) -> Iterator[tuple[int, list[np.ndarray]]]:
        if self._pool is None:
            raise RuntimeError("use VideoReader as a context manager: with VideoReader(...) as "
                               "reader: for i, frames in reader: ...")
        a, b = self.frames
        pending = self._submit(a) if a < b else []
        for i in range(a, b):
            current = [f.result() for f in pending]
            pending = self._submit(i + 1) if i + 1 < b else []
            yield i, current


def read_frame(videos: VideoSet, i: int) -> list[np.ndarray]:
    """Capture frame ``i`` of every camera, ``(height_k, width_k, 3) uint8`` BGR (a random
    access: each video is decoded from its start, so prefer :class:`VideoReader` for runs)."""
    with VideoReader(videos, (i, i + 1)) as reader:
        return next(iter(reader))[1]
