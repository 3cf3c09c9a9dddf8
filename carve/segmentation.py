"""Camera videos to silhouettes: a capture folder from one video per camera (``volpose segment``).

The story of one call of :func:`segment_videos`:

1. :func:`plan_segmentation` checks everything before any work: the calibration (any format of
   :mod:`carve.calibration_formats`), the videos (:func:`carve.video.open_videos`: one per
   camera, matched by name, each decodes, frame sizes agree with the calibration), the frame
   range and offsets, the method and its background plates. It returns a
   :class:`SegmentationPlan`, whose :meth:`~SegmentationPlan.mapping_lines` say which video
   is which camera.
2. :func:`run_segmentation` decodes the frames (:class:`carve.video.VideoReader`), segments
   every camera's image, cleans each mask up (:func:`clean_mask`: a morphological opening and
   closing, then the largest connected components) and writes the masks through
   :class:`carve.capture.CaptureWriter` (``<out>.partial``, renamed when complete; the
   calibration in its own world frame, the videos' frame rate).

Methods:

- ``"background"``: a per-pixel model of the empty scene (:class:`BackgroundModel`: the median
  colour and a robust spread per pixel, :func:`background_from_frames`) from a clean plate per
  camera (a video or an image of the empty studio), or, without a plate, from the take itself
  (frames sampled over the range: whatever stands still in the take becomes background, and a
  :class:`StillBackgroundWarning` says so). A pixel is foreground when its colour is more than
  ``background_sigmas`` spreads from the model's (:func:`foreground_mask`), unless it looks like
  a shadow: darker than the background by a ratio in ``shadow_ratio`` with nearly the same
  colour (the brightness / colour distortion split of Horprasert et al., 1999).
- ``"person"``: a learned person segmenter, MediaPipe Pose's segmentation output (mediapipe
  0.10.14, the ``segment`` extra; its model ships inside the wheel, nothing is downloaded). One
  ``Pose`` object per camera, in video mode, since it tracks the person from frame to frame;
  the mask is its probability above ``person_threshold``.

Masks are cleaned at a scale relative to the image (radii as fractions of the longer side), so
the same settings serve 160-pixel test videos and 1920-pixel studio videos.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from carve.calibration import Calibration
from carve.cameras import Camera
from carve.video import (
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    VideoReader,
    VideoSet,
    list_files,
    match_names,
    open_videos,
    probe_video,
)

__all__ = [
    "METHODS",
    "BackgroundModel",
    "BackgroundSegmenter",
    "PersonSegmenter",
    "SegmentationParams",
    "SegmentationPlan",
    "SegmentSummary",
    "SegmenterUnavailable",
    "StillBackgroundWarning",
    "background_from_frames",
    "clean_mask",
    "default_method",
    "foreground_mask",
    "largest_components",
    "mediapipe_available",
    "plan_segmentation",
    "run_segmentation",
    "segment_videos",
]

#: The segmentation methods, the default first (when mediapipe is installed).
METHODS = ("person", "background")

PERSON_FIX = ('install the person segmenter with `pip install "volpose[segment]"` (README, '
              '"Set-up"), or use --method background')


class StillBackgroundWarning(UserWarning):
    """The background model was learned from the take itself: still parts become background."""


class SegmenterUnavailable(ValueError):
    """``--method person`` without mediapipe installed (the message says how to install it)."""


@dataclass(frozen=True, slots=True)
class SegmentationParams:
    """How masks are made and cleaned.

    Parameters
    ----------
    person_threshold : float
        ``"person"``: foreground where the segmenter's probability is above this (0.5).
    model_complexity : int
        ``"person"``: MediaPipe Pose's model, 0 (lite), 1 (full, default) or 2 (heavy).
    background_sigmas : float
        ``"background"``: foreground where a channel differs from the background by more than
        this many spreads (3.5).
    min_sigma : float
        Floor of the per-pixel spread, grey levels of 0-255 (5: video compression noise; the
        only spread an image plate has).
    shadow_ratio : (float, float)
        A darker pixel whose brightness is this fraction of the background's (0.45 to 0.95) ...
    shadow_colour : float
        ... and whose colour differs from the background's scaled colour by less than this
        fraction of the background's brightness (0.08) is a shadow, so background.
    open_fraction, close_fraction : float
        Radii of the morphological opening (removes specks and threads thinner than twice it)
        and closing (fills gaps narrower than twice it), as fractions of the image's longer side
        (0.0015 and 0.004: 3 and 8 pixels at 1920; at least 1 pixel).
    keep_fraction : float
        Connected components (8-connected) at least this fraction of the largest's area are
        kept (0.2), ...
    max_components : int
        ... at most this many (3); the rest is background.
    temporal_frames : int
        ``"background"`` without a plate: frames of the take sampled for the model (60).
    """

    person_threshold: float = 0.5
    model_complexity: int = 1
    background_sigmas: float = 3.5
    min_sigma: float = 5.0
    shadow_ratio: tuple[float, float] = (0.45, 0.95)
    shadow_colour: float = 0.08
    open_fraction: float = 0.0015
    close_fraction: float = 0.004
    keep_fraction: float = 0.2
    max_components: int = 3
    temporal_frames: int = 60

    def __post_init__(self) -> None:
        lo, hi = self.shadow_ratio
        checks = [
            (0 < self.person_threshold < 1, "person_threshold must be in (0, 1)"),
            (self.model_complexity in (0, 1, 2), "model_complexity must be 0, 1 or 2"),
            (self.background_sigmas > 0, "background_sigmas must be > 0"),
            (self.min_sigma > 0, "min_sigma must be > 0 grey levels"),
            (0 < lo < hi <= 1, "shadow_ratio must be (low, high) with 0 < low < high <= 1"),
            (self.shadow_colour >= 0, "shadow_colour must be >= 0"),
            (0 <= self.open_fraction < 0.1 and 0 <= self.close_fraction < 0.1,
             "open_fraction and close_fraction must be in [0, 0.1)"),
            (0 < self.keep_fraction <= 1, "keep_fraction must be in (0, 1]"),
            (int(self.max_components) >= 1, "max_components must be >= 1"),
            (int(self.temporal_frames) >= 3, "temporal_frames must be >= 3"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"SegmentationParams: {message}")


# --- the clean-up ----------------------------------------------------------------------------


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _radius(fraction: float, shape: tuple[int, ...]) -> int:
    return 0 if fraction <= 0 else max(1, round(fraction * max(shape[:2])))


def largest_components(mask: np.ndarray, *, keep_fraction: float = 0.2,
                       max_components: int = 3) -> np.ndarray:
    """The largest 8-connected components of ``mask``.

    Parameters
    ----------
    mask : (H, W) bool
    keep_fraction : float
        Components of at least this fraction of the largest's pixel count are kept, ...
    max_components : int
        ... the largest ``max_components`` of them.

    Returns
    -------
    (H, W) bool
    """
    mask = np.asarray(mask, dtype=bool)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    if n <= 2:  # background only, or one component
        return mask.copy()
    areas = stats[1:, cv2.CC_STAT_AREA]
    order = np.argsort(-areas, kind="stable")[:max_components]
    keep = order[areas[order] >= keep_fraction * areas[order[0]]] + 1
    lut = np.zeros(n, dtype=bool)
    lut[keep] = True
    return lut[labels]


def clean_mask(mask: np.ndarray, params: SegmentationParams | None = None) -> np.ndarray:
    """Open, close, and keep the largest components (:func:`largest_components`).

    Every pixel this changes lies within ``max(open radius, close radius)`` pixels of the
    raw mask's boundary, except those of components dropped whole.

    Parameters
    ----------
    mask : (H, W) bool
    params : SegmentationParams, optional

    Returns
    -------
    (H, W) bool
    """
    params = SegmentationParams() if params is None else params
    m = np.ascontiguousarray(mask, dtype=bool).view(np.uint8)
    r_open, r_close = (_radius(params.open_fraction, m.shape),
                       _radius(params.close_fraction, m.shape))
    if r_open:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(r_open))
    if r_close:
        # Pad so that the closing does not stick a body to the image border.
        pad = r_close + 1
        m = cv2.morphologyEx(cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, 0),
                             cv2.MORPH_CLOSE, _disc(r_close))[pad:-pad, pad:-pad]
    return largest_components(m.astype(bool), keep_fraction=params.keep_fraction,
                              max_components=int(params.max_components))


# --- background subtraction ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BackgroundModel:
    """A per-pixel model of one camera's empty scene.

    Parameters
    ----------
    mean : (H, W, 3) float32
        Background colour (BGR, 0-255): the per-pixel median of the plate's frames.
    sigma : (H, W, 3) float32
        Spread of each channel (grey levels): 1.4826 x the median absolute deviation, floored
        at ``SegmentationParams.min_sigma``.
    """

    mean: np.ndarray
    sigma: np.ndarray

    def __post_init__(self) -> None:
        for name in ("mean", "sigma"):
            value = getattr(self, name)
            if value.ndim != 3 or value.shape[2] != 3:
                raise ValueError(f"BackgroundModel: {name} must be (H, W, 3), got "
                                 f"{value.shape}")
        if self.mean.shape != self.sigma.shape:
            raise ValueError(f"BackgroundModel: mean {self.mean.shape} and sigma "
                             f"{self.sigma.shape} differ in shape")


def background_from_frames(frames: np.ndarray | Sequence[np.ndarray],
                           params: SegmentationParams | None = None) -> BackgroundModel:
    """The per-pixel median and robust spread of ``frames``.

    Parameters
    ----------
    frames : (n, H, W, 3) uint8, or a sequence of (H, W, 3) uint8
        BGR images of the empty scene (one image gives the floor spread everywhere).
    params : SegmentationParams, optional

    Returns
    -------
    BackgroundModel
    """
    params = SegmentationParams() if params is None else params
    stack = np.asarray(np.stack(list(frames)) if not isinstance(frames, np.ndarray) else frames)
    if stack.ndim != 4 or stack.shape[-1] != 3 or len(stack) == 0:
        raise ValueError(f"background_from_frames: expected (n, H, W, 3) images, got "
                         f"{stack.shape}")
    mean = np.median(stack, axis=0).astype(np.float32)
    if len(stack) > 1:
        mad = np.median(np.abs(stack.astype(np.float32) - mean), axis=0)
        sigma = np.maximum(1.4826 * mad, params.min_sigma).astype(np.float32)
    else:
        sigma = np.full_like(mean, params.min_sigma)
    return BackgroundModel(mean=mean, sigma=sigma)


def foreground_mask(frame: np.ndarray, model: BackgroundModel,
                    params: SegmentationParams | None = None) -> np.ndarray:
    """Pixels of ``frame`` that are not background (before the clean-up).

    A pixel is foreground when some channel is more than ``background_sigmas`` spreads from
    the model, and it is not a shadow: with ``alpha = (I . B) / (B . B)`` (brightness
    distortion) and ``|I - alpha B| / |B|`` (colour distortion), a shadow has ``alpha`` in
    ``shadow_ratio`` and a colour distortion below ``shadow_colour``.

    Parameters
    ----------
    frame : (H, W, 3) uint8
        BGR image.
    model : BackgroundModel
    params : SegmentationParams, optional

    Returns
    -------
    (H, W) bool
    """
    params = SegmentationParams() if params is None else params
    if frame.shape != model.mean.shape:
        raise ValueError(f"foreground_mask: frame {frame.shape} and background "
                         f"{model.mean.shape} differ in shape")
    image = frame.astype(np.float32)
    diff = np.abs(image - model.mean) / model.sigma
    changed = diff.max(axis=2) > params.background_sigmas
    bb = np.einsum("hwc,hwc->hw", model.mean, model.mean) + 1.0
    alpha = np.einsum("hwc,hwc->hw", image, model.mean) / bb
    distortion = np.linalg.norm(image - alpha[..., None] * model.mean, axis=2) / np.sqrt(bb)
    lo, hi = params.shadow_ratio
    shadow = (alpha >= lo) & (alpha <= hi) & (distortion < params.shadow_colour)
    return changed & ~shadow


class BackgroundSegmenter:
    """Background subtraction against one :class:`BackgroundModel` per camera."""

    def __init__(self, models: Sequence[BackgroundModel],
                 params: SegmentationParams | None = None) -> None:
        self.models = tuple(models)
        self.params = SegmentationParams() if params is None else params

    def segment(self, view: int, frame: np.ndarray) -> np.ndarray:
        """``(H, W) bool``: camera ``view``'s cleaned mask of the BGR ``frame``."""
        return clean_mask(foreground_mask(frame, self.models[view], self.params), self.params)

    def close(self) -> None:
        pass


# --- the learned person segmenter ------------------------------------------------------------


def mediapipe_available() -> bool:
    """Whether the ``segment`` extra (mediapipe) is installed."""
    return importlib.util.find_spec("mediapipe") is not None


def default_method() -> tuple[str, str | None]:
    """``("person", None)`` when mediapipe is installed, else ``("background", note)``."""
    if mediapipe_available():
        return "person", None
    return "background", ("--method not given and mediapipe is not installed: using --method "
                          "background (" + PERSON_FIX.split(", or")[0] + " for the person "
                          "segmenter)")


class PersonSegmenter:
    """MediaPipe Pose's person segmentation, one tracker per camera.

    Parameters
    ----------
    n_views : int
    params : SegmentationParams, optional

    Raises
    ------
    SegmenterUnavailable
        mediapipe is not installed.
    """

    def __init__(self, n_views: int, params: SegmentationParams | None = None) -> None:
        if not mediapipe_available():
            raise SegmenterUnavailable(f"--method person: mediapipe is not installed; "
                                       f"{PERSON_FIX}")
        self.params = SegmentationParams() if params is None else params
        self.n_views = int(n_views)
        self._poses: list = [None] * self.n_views

    def _pose(self, view: int):
        if self._poses[view] is None:
            with _quiet_mediapipe():
                from mediapipe.python.solutions import pose

                self._poses[view] = pose.Pose(static_image_mode=False,
                                              model_complexity=self.params.model_complexity,
                                              enable_segmentation=True)
        return self._poses[view]

    def probability(self, view: int, frame: np.ndarray) -> np.ndarray:
        """``(H, W) float32`` in [0, 1]: the person's probability in camera ``view``'s BGR
        ``frame`` (zeros when no person is found)."""
        pose = self._pose(view)
        with _quiet_mediapipe():
            result = pose.process(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
        mask = result.segmentation_mask
        if mask is None:
            return np.zeros(frame.shape[:2], np.float32)
        return np.asarray(mask, dtype=np.float32)

    def segment(self, view: int, frame: np.ndarray) -> np.ndarray:
        """``(H, W) bool``: camera ``view``'s cleaned mask of the BGR ``frame``."""
        return clean_mask(self.probability(view, frame) > self.params.person_threshold,
                          self.params)

    def close(self) -> None:
        for pose in self._poses:
            if pose is not None:
                pose.close()
        self._poses = [None] * self.n_views


@contextmanager
def _quiet_mediapipe() -> Iterator[None]:
    """mediapipe 0.10.14 calls protobuf's deprecated ``SymbolDatabase.GetPrototype`` (a
    ``UserWarning`` on every ``process``); it is mediapipe's, not the caller's, so it is not
    shown."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype\(\) is "
                                "deprecated", category=UserWarning)
        yield


# --- plan and run ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SegmentationPlan:
    """Everything :func:`run_segmentation` needs, checked.

    Parameters
    ----------
    calibration : Calibration
        The cameras (calibration order) and the capture's frame rate.
    videos : VideoSet
    frames : (int, int)
        Capture frames ``A:B``.
    method : str
        ``"person"`` or ``"background"``.
    background : tuple of Path, or None
        ``"background"``: the plate of each camera (calibration order); None: the take's own.
    notes : tuple of str
        What the caller should tell the user (the method chosen for them, the frame rate).
    """

    calibration: Calibration
    videos: VideoSet
    frames: tuple[int, int]
    method: str
    background: tuple[Path, ...] | None
    notes: tuple[str, ...] = ()

    @property
    def n_frames(self) -> int:
        return self.frames[1] - self.frames[0]

    def mapping_lines(self) -> list[str]:
        """One line per camera: the camera, its video (and plate), frames, size, rate."""
        lines = self.videos.mapping_lines(self.calibration.cameras)
        if self.background is not None:
            lines = [f"{line}; plate {p.name}" for line, p in zip(lines, self.background,
                                                                   strict=True)]
        return lines


def _calibration(calibration: str | os.PathLike | Calibration) -> Calibration:
    if isinstance(calibration, Calibration):
        return calibration
    from carve.calibration_formats import read_any_calibration

    return read_any_calibration(calibration)


def _plates(folder: str | os.PathLike, calibration: Calibration, videos: VideoSet
            ) -> tuple[Path, ...]:
    files = list_files(folder, VIDEO_SUFFIXES + IMAGE_SUFFIXES, "--background")
    mapping = match_names(calibration.names, files, what="plate", where=str(folder))
    for cam, info in zip(calibration.cameras, videos.videos, strict=True):
        path = mapping[cam.name]
        size = _plate_size(path, cam.name)
        if size != (info.width, info.height):
            raise ValueError(f"camera {cam.name}: plate {path.name} is {size[0]}x{size[1]} "
                             f"pixels but its video {info.path.name} is {info.width}x"
                             f"{info.height}; give a plate from the same camera")
    return tuple(mapping[n] for n in calibration.names)


def _plate_size(path: Path, camera: str) -> tuple[int, int]:
    if path.suffix.lower() in IMAGE_SUFFIXES:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"--background {path}: not an image cv2 can read (camera "
                             f"{camera}); give a PNG or JPEG of the empty scene, or a video")
        return image.shape[1], image.shape[0]
    info = probe_video(path, camera)
    return info.width, info.height


def plan_segmentation(
    videos: str | os.PathLike,
    calibration: str | os.PathLike | Calibration,
    *,
    method: str | None = None,
    background: str | os.PathLike | None = None,
    frames: tuple[int | None, int | None] = (None, None),
    offsets: Mapping[str, int] | None = None,
) -> SegmentationPlan:
    """Check the inputs of :func:`segment_videos` and resolve its choices; reads no frame
    beyond each video's first.

    Parameters
    ----------
    videos : path-like
        Folder with one video per camera, named after it (:func:`carve.video.match_names`).
    calibration : path-like or Calibration
        Any format of :mod:`carve.calibration_formats`.
    method : {"person", "background"}, optional
        Default: ``"person"`` when mediapipe is installed, else ``"background"`` (with a note).
    background : path-like, optional
        ``"background"`` only: a folder of clean plates (videos or images), one per camera.
    frames : (int or None, int or None)
        Capture frames ``A:B``.
    offsets : mapping of str to int, optional
        Per camera, frames of its video to skip (unsynchronised starts).

    Returns
    -------
    SegmentationPlan

    Raises
    ------
    ValueError, OSError
        One line naming the file, camera or option and the fix.
    """
    notes: list[str] = []
    if method is None:
        method, note = ("background", None) if background is not None else default_method()
        if note:
            notes.append(note)
    if method not in METHODS:
        raise ValueError(f"--method: unknown method {method!r}; choose one of "
                         f"{', '.join(METHODS)}")
    if method == "person" and background is not None:
        raise ValueError("--background: a clean plate is for --method background; drop "
                         "--background, or give --method background")
    if method == "person" and not mediapipe_available():
        raise SegmenterUnavailable(f"--method person: mediapipe is not installed; {PERSON_FIX}")
    calib = _calibration(calibration)
    video_set = open_videos(videos, calib.cameras, offsets=offsets)
    a, b = video_set.frame_range(frames)
    plates = None if background is None else _plates(background, calib, video_set)
    fps = video_set.fps
    if fps is not None and not math.isclose(fps, calib.fps, rel_tol=1e-6):
        calib = Calibration(calib.cameras, fps=fps)
    elif fps is None:
        notes.append(f"the videos' frame rates disagree or are missing; the capture records "
                     f"the calibration's {calib.fps:g} fps")
    return SegmentationPlan(calibration=calib, videos=video_set, frames=(a, b), method=method,
                            background=plates, notes=tuple(notes))


def _read_plate(path: Path, camera: str, params: SegmentationParams) -> list[np.ndarray]:
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return [cv2.imread(str(path), cv2.IMREAD_COLOR)]
    info = probe_video(path, camera)
    step = max(1, info.n_frames // params.temporal_frames)
    cap = cv2.VideoCapture(str(path))
    images = []
    try:
        for j in range(info.n_frames):
            if not cap.grab():
                break
            if j % step == 0:
                ok, image = cap.retrieve()
                if ok:
                    images.append(image)
    finally:
        cap.release()
    return images


def _take_frames(plan: SegmentationPlan, params: SegmentationParams) -> list[list[np.ndarray]]:
    """Frames sampled evenly over the take, per camera (the temporal model's input)."""
    a, b = plan.frames
    n = min(plan.n_frames, int(params.temporal_frames))
    wanted = set(np.unique(np.linspace(a, b - 1, n).round().astype(int)).tolist())
    per_camera: list[list[np.ndarray]] = [[] for _ in plan.calibration.cameras]
    with VideoReader(plan.videos, plan.frames) as reader:
        for i, images in reader:
            if i in wanted:
                for k, image in enumerate(images):
                    per_camera[k].append(image)
    return per_camera


def _segmenter(plan: SegmentationPlan, params: SegmentationParams):
    if plan.method == "person":
        return PersonSegmenter(plan.calibration.n_views, params)
    if plan.background is not None:
        stacks = [_read_plate(p, c.name, params) for p, c in
                  zip(plan.background, plan.calibration.cameras, strict=True)]
    else:
        warnings.warn("no --background plate: the background model is learned from the take "
                      "itself, so parts of the person that stand still become background; "
                      "record a clean plate of the empty scene and give it with --background, "
                      "or use --method person", StillBackgroundWarning, stacklevel=3)
        stacks = _take_frames(plan, params)
    return BackgroundSegmenter([background_from_frames(s, params) for s in stacks], params)


def _fit(mask: np.ndarray, camera: Camera) -> np.ndarray:
    """Pad a mask cropped at the right / bottom (carve.video, "Frame sizes") to the camera."""
    h, w = mask.shape
    if (w, h) == (camera.width, camera.height):
        return mask
    out = np.zeros((camera.height, camera.width), dtype=bool)
    out[:h, :w] = mask
    return out


@dataclass(frozen=True, slots=True)
class SegmentSummary:
    """What :func:`segment_videos` wrote.

    Parameters
    ----------
    out : Path
        The capture folder.
    method : str
    frames : (int, int)
        Capture frames ``A:B`` (of the videos, after offsets).
    cameras : tuple of str
    videos : tuple of str
        The video file of each camera.
    foreground : tuple of float
        Per camera, the mean fraction of its pixels that are foreground.
    empty : int
        Camera images with no foreground pixel.
    seconds : float
        Wall time of the run (decoding, segmenting, writing).
    """

    out: Path
    method: str
    frames: tuple[int, int]
    cameras: tuple[str, ...]
    videos: tuple[str, ...]
    foreground: tuple[float, ...]
    empty: int
    seconds: float

    @property
    def n_frames(self) -> int:
        return self.frames[1] - self.frames[0]

    @property
    def frames_per_second(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")

    def __str__(self) -> str:
        a, b = self.frames
        share = ", ".join(f"{c} {100 * f:.1f}%" for c, f in zip(self.cameras, self.foreground,
                                                                 strict=True))
        return (f"wrote {self.out}: {self.n_frames} frames (video frames {a}:{b}) x "
                f"{len(self.cameras)} cameras, --method {self.method}; foreground {share}; "
                f"{self.empty} empty image(s); {self.seconds:.1f} s, "
                f"{self.frames_per_second:.2f} frames/s")


def _write_preview(path: Path, images: list[np.ndarray], masks: list[np.ndarray],
                   names: Sequence[str]) -> None:
    """The first frame of every camera, its silhouette tinted green and outlined, side by side
    at 480 pixels high."""
    from carve.files import atomic_bytes

    tiles = []
    for image, mask, name in zip(images, masks, names, strict=True):
        tile = image.copy()
        m = mask[: image.shape[0], : image.shape[1]]
        tile[m] = (0.5 * tile[m] + 0.5 * np.array([0, 255, 0])).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(tile, contours, -1, (0, 255, 255), max(1, image.shape[0] // 400))
        scale = 480 / tile.shape[0]
        tile = cv2.resize(tile, (max(1, round(tile.shape[1] * scale)), 480),
                          interpolation=cv2.INTER_AREA)
        cv2.putText(tile, name, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        tiles.append(tile)
    ok, data = cv2.imencode(".png", np.hstack(tiles))
    if not ok:  # pragma: no cover - cv2 always encodes PNG
        raise OSError(f"--preview {path}: could not encode the preview")
    atomic_bytes(path, data.tobytes())


def run_segmentation(plan: SegmentationPlan, out: str | os.PathLike, *,
                     preview: str | os.PathLike | None = None, progress: bool = True,
                     params: SegmentationParams | None = None) -> SegmentSummary:
    """Segment the planned frames and write the capture folder ``out`` atomically.

    Parameters
    ----------
    plan : SegmentationPlan
        From :func:`plan_segmentation`.
    out : path-like
        Capture folder to write (``<out>.partial`` until complete; an existing capture there
        is replaced).
    preview : path-like, optional
        PNG of the first frame's images with their silhouettes.
    progress : bool
        Show a tqdm progress bar.
    params : SegmentationParams, optional

    Returns
    -------
    SegmentSummary
    """
    from tqdm.auto import tqdm

    from carve.capture import CaptureWriter

    start = time.perf_counter()
    params = SegmentationParams() if params is None else params
    cameras = plan.calibration.cameras
    a, _ = plan.frames
    share = np.zeros(len(cameras))
    empty = 0
    segmenter = _segmenter(plan, params)
    try:
        with (
            CaptureWriter(out, plan.calibration) as writer,
            VideoReader(plan.videos, plan.frames) as reader,
            tqdm(total=plan.n_frames, desc="segment", unit="frame", disable=not progress,
                 file=sys.stderr) as bar,
        ):
            for i, images in reader:
                masks = [segmenter.segment(k, image) for k, image in enumerate(images)]
                share += [m.mean() for m in masks]
                empty += sum(not m.any() for m in masks)
                writer.write_frame(i - a, [_fit(m, c) for m, c in zip(masks, cameras,
                                                                      strict=True)])
                if preview is not None and i == a:
                    _write_preview(Path(preview), images, masks, plan.calibration.names)
                bar.update(1)
    finally:
        segmenter.close()
    return SegmentSummary(
        out=Path(out), method=plan.method, frames=plan.frames, cameras=plan.calibration.names,
        videos=tuple(v.path.name for v in plan.videos.videos),
        foreground=tuple(float(s / plan.n_frames) for s in share), empty=int(empty),
        seconds=time.perf_counter() - start)


def segment_videos(
    videos: str | os.PathLike,
    calibration: str | os.PathLike | Calibration,
    out: str | os.PathLike,
    *,
    method: str | None = None,
    background: str | os.PathLike | None = None,
    frames: tuple[int | None, int | None] = (None, None),
    offsets: Mapping[str, int] | None = None,
    preview: str | os.PathLike | None = None,
    progress: bool = True,
    params: SegmentationParams | None = None,
) -> SegmentSummary:
    """Camera videos to a capture folder of silhouettes (``volpose segment``).

    :func:`plan_segmentation` (every check, before any work) then :func:`run_segmentation`;
    the parameters are theirs.

    Returns
    -------
    SegmentSummary

    Examples
    --------
    ``segment_videos("videos", "Calib.toml", "capture", method="background",
    background="plates")``
    """
    plan = plan_segmentation(videos, calibration, method=method, background=background,
                             frames=frames, offsets=offsets)
    return run_segmentation(plan, out, preview=preview, progress=progress, params=params)

