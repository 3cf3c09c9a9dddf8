"""``volpose synth``: simulate a multi-view capture from mocap.

The story of one call:

1. read the motion (AMC + its ASF, or BVH), resample it to the capture rate (30 fps, or the
   frame rate of the ``calibration`` given) and keep capture frames ``A:B``;
2. resize the skeleton for the subject (:func:`studio.body.scale_motion`): this motion is both
   what is rendered and the ground truth written, in the capture's world frame (the mocap's
   standard y-up -> z-up conversion, no extra shift);
3. place the 8-camera ring around the motion (centred on the median root position, focal fitted
   so that the whole motion stays in every view); or, with a ``calibration`` (a user's own rig,
   any format :func:`carve.calibration_formats.read_any_calibration` reads), take its cameras
   and image sizes as they are and move the performer instead: the motion's mean root position
   goes to the rig's centre on the floor (:func:`rig_centre`), and every joint of every frame
   must then be in front of every camera and inside its image (:func:`check_in_view`: an error
   naming the camera otherwise; a body surface that only crosses an image border is a warning,
   since a real camera would clip it the same way);
4. render every frame's dressed body (:mod:`studio.clothing`, :mod:`studio.render`) with the
   true cameras, add seeded mask noise, and write the PNGs through
   :class:`carve.capture.CaptureWriter` with the published (possibly jittered) calibration.

The writer fills ``<out>.partial`` and renames it onto ``out`` only at the end, so a failed run
never leaves a folder that looks like a complete capture.

Randomness: frame ``i``'s mask noise comes from ``np.random.default_rng([seed, 2, i])`` and the
calibration jitter from ``np.random.default_rng([seed, 1])``, so a frame's noise does not depend
on which other frames are rendered with it, and the same seed gives byte-identical PNGs.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carve.calibration import Calibration
from carve.cameras import Camera, project
from studio.body import Subject, get_subject, scale_motion
from studio.clothing import CLOTHING, dressed_solids
from studio.noise import NoiseLevel, corrupt_masks, get_noise, jitter_cameras
from studio.render import NEAR, render_silhouettes
from studio.rig import camera_ring, extreme_points

__all__ = ["CAPTURE_FPS", "SynthSummary", "synthesize", "frame_range", "place_ring",
           "rig_centre", "place_performer", "check_in_view", "OutOfViewWarning"]

#: Frame rate of every synthesised capture (the seed's cameras).
CAPTURE_FPS = 30.0
_CHUNK = 8  # frames rendered per batch (8 x 8 x 1024 x 768 masks = 50 MB)
_CLEARANCE = 1.8  # metres between the furthest joint and the ring (clothes reach ~0.5 m out)
_RING_SIZE = (1024, 768)  # the studio ring's image size (width, height)


class OutOfViewWarning(UserWarning):
    """The dressed body crosses a camera's image border in some frames (its silhouette is
    clipped there, as a real camera's would be); the skeleton itself stays in view."""


@dataclass(frozen=True, slots=True)
class SynthSummary:
    """What :func:`synthesize` wrote.

    Parameters
    ----------
    out : Path
        The capture folder.
    source : Path
        The motion file.
    frames : (int, int)
        The capture frames ``A:B`` of the resampled motion that were rendered.
    n_cameras : int
    width, height : int
        Image size.
    subject, clothing, noise : str
    seed : int
    seconds : float
        Wall time of the whole call.
    fps : float
        Capture frame rate (30, or the calibration's).
    calibration : Path or None
        The user's rig the capture was rendered through (None: the studio's ring).
    """

    out: Path
    source: Path
    frames: tuple[int, int]
    n_cameras: int
    width: int
    height: int
    subject: str
    clothing: str
    noise: str
    seed: int
    seconds: float
    fps: float = CAPTURE_FPS
    calibration: Path | None = None
    image_sizes: tuple[tuple[int, int], ...] = ()

    @property
    def n_frames(self) -> int:
        return self.frames[1] - self.frames[0]

    @property
    def frames_per_second(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")

    def __str__(self) -> str:
        a, b = self.frames
        rig = "" if self.calibration is None else f" of {self.calibration.name}"
        sizes = dict.fromkeys(self.image_sizes or ((self.width, self.height),))
        size = ", ".join(f"{w}x{h}" for w, h in sizes)
        return (
            f"wrote {self.out}: {self.n_frames} frames ({self.source.name} capture frames "
            f"{a}:{b} at {self.fps:g} fps) x {self.n_cameras} cameras{rig} "
            f"{size}; subject {self.subject}, clothing {self.clothing}, "
            f"noise {self.noise} (seed {self.seed}); {self.seconds:.1f} s, "
            f"{self.frames_per_second:.1f} frames/s"
        )


def frame_range(frames: tuple[int | None, int | None], n_frames: int, source: str, *,
                fps: float = CAPTURE_FPS) -> tuple[int, int]:
    """Resolve ``A:B`` (``None`` = start / end) against a motion of ``n_frames`` frames.

    Raises
    ------
    ValueError
        Naming the valid range when ``A:B`` is empty or outside ``0:n_frames``.
    """
    try:
        a, b = frames
    except (TypeError, ValueError):
        raise ValueError(f"frames must be a pair (A, B), got {frames!r}") from None
    a = 0 if a is None else int(a)
    b = n_frames if b is None else int(b)
    if not 0 <= a < b <= n_frames:
        raise ValueError(
            f"--frames {a}:{b} is out of range for {source}: it has {n_frames} capture frames at "
            f"{fps:g} fps; give A:B with 0 <= A < B <= {n_frames}"
        )
    return a, b


def rig_centre(cameras: Sequence[Camera]) -> np.ndarray:
    """Where a rig looks: the floor point under the centre of its cameras' common view.

    The point ``p`` nearest to every camera's optical axis in the least-squares sense,
    ``sum_i |(I - d_i d_i^T)(p - c_i)|^2`` minimal over ``p`` (camera centres ``c_i``, unit
    viewing directions ``d_i``: the third row of ``R``), dropped onto the floor. A rig whose
    axes are (nearly) parallel has no such point; then the centre of the floor area every
    camera sees (:func:`carve.grid.box_from_cameras`) is taken.

    Parameters
    ----------
    cameras : sequence of Camera
        In a z-up world, metres.

    Returns
    -------
    (2,) float64
        ``(x, y)`` on the floor, metres.
    """
    from carve.grid import box_from_cameras

    normal = np.zeros((3, 3))
    rhs = np.zeros(3)
    for camera in cameras:
        d = camera.R[2]
        projector = np.eye(3) - np.outer(d, d)
        normal += projector
        rhs += projector @ camera.center
    # Parallel axes leave the normal matrix singular along them (condition -> inf).
    if len(cameras) >= 2 and np.linalg.cond(normal) < 1e6:
        return np.linalg.solve(normal, rhs)[:2]
    x0, y0, _, x1, y1, _ = box_from_cameras(cameras)
    return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])


def place_performer(motion, centre: Sequence[float]):
    """The motion moved over the floor so that its mean root position is at ``centre``.

    Parameters
    ----------
    motion : mocap.Motion
        A root with 6 channels (``tx ty tz`` and three rotations).
    centre : (2,) float
        ``(x, y)`` in world metres.

    Returns
    -------
    mocap.Motion
        The same poses and heights, every frame shifted by one horizontal offset.
    """
    import mocap

    positions, heading, tilt = mocap.root_trajectory(motion)
    shift = np.zeros(3)
    shift[:2] = np.asarray(centre, dtype=np.float64) - positions[:, :2].mean(axis=0)
    return mocap.with_root(motion, positions + shift, heading, tilt=tilt)


def _outside(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of ``points (n_frames, n, 3)``: whether any point is out of ``camera``'s view
    (behind its near plane or outside its image), and how far out in pixels (inf: behind)."""
    pixels, depth = project(camera, points.reshape(-1, 3))
    pixels = pixels.reshape(*points.shape[:2], 2)
    depth = depth.reshape(points.shape[:2])
    size = np.array([camera.width, camera.height], dtype=np.float64)
    # Pixel centres are integers: the image spans -0.5 .. size - 0.5.
    beyond = np.maximum(-0.5 - pixels, pixels - (size - 0.5)).max(axis=-1)
    beyond = np.where(depth > NEAR, beyond, np.inf)
    worst = beyond.max(axis=1)
    return worst > 0, worst


def check_in_view(cameras: Sequence[Camera], names: Sequence[str], positions: np.ndarray, *,
                  subject: Subject, clothing: str, first_frame: int = 0,
                  what: str = "--calibration") -> None:
    """Check that a rig sees the performer: every joint in every camera, every frame.

    Parameters
    ----------
    cameras : sequence of Camera
    names : sequence of str
        Joint names.
    positions : (n_frames, n_joints, 3) float
        World joint positions (metres).
    subject : Subject
    clothing : str
        The dressed body whose surface is checked too.
    first_frame : int
        Capture frame number of ``positions[0]`` (for the messages).
    what : str
        What the cameras came from (for the messages).

    Raises
    ------
    ValueError
        A joint behind a camera or outside its image in some frame: naming the camera, the
        frames and the fix.

    Warns
    -----
    OutOfViewWarning
        The joints stay in view, but the dressed body crosses an image border in some frames
        (its silhouette is clipped there, as a real camera's would be).
    """
    import warnings

    positions = np.asarray(positions, dtype=np.float64)
    for camera in cameras:
        out, worst = _outside(camera, positions)
        if out.any():
            frames = np.flatnonzero(out) + first_frame
            far = float(worst[out].max())
            how = "behind the camera" if not np.isfinite(far) else f"up to {far:.0f} px outside"
            raise ValueError(
                f"{what}: the performer leaves the view of camera {camera.name!r} in "
                f"{out.sum()} of {len(out)} frames (capture frames {frames[0]}..{frames[-1]}, "
                f"joints {how}); choose --frames where the motion stays in the rig's common "
                "view, or a rig whose cameras all see it"
            )
    clipped = {}
    for s in range(0, len(positions), 64):
        vertices = dressed_solids(names, positions[s:s + 64], subject=subject,
                                  clothing=clothing).vertices
        for camera in cameras:
            out, _ = _outside(camera, vertices)
            clipped.setdefault(camera.name, []).extend(np.flatnonzero(out) + s + first_frame)
    clipped = {k: v for k, v in clipped.items() if v}
    if clipped:
        worst = max(clipped, key=lambda k: len(clipped[k]))
        warnings.warn(
            f"{what}: the dressed body crosses the image border of camera(s) "
            f"{', '.join(map(repr, clipped))} (camera {worst!r}: {len(clipped[worst])} of "
            f"{len(positions)} frames); their silhouettes are clipped there",
            OutOfViewWarning, stacklevel=3)


def place_ring(names: Sequence[str], positions: np.ndarray, *, subject: Subject,
               clothing: str, width: int = 1024, height: int = 768, n_cameras: int = 8
               ) -> tuple[Camera, ...]:
    """The camera ring for a whole motion: every vertex of every frame stays in every view.

    Parameters
    ----------
    names : sequence of str
        Joint names.
    positions : (n_frames, n_joints, 3) float
        World joint positions (metres).
    subject : Subject
    clothing : str

    Returns
    -------
    tuple of Camera
    """
    positions = np.asarray(positions, dtype=np.float64)
    joints = positions.reshape(-1, 3)
    center = tuple(np.median(positions[:, 0, :2], axis=0))  # median root position
    reach = float(np.max(np.linalg.norm(joints[:, :2] - np.asarray(center), axis=1)))
    radius = max(3.5, reach + _CLEARANCE)
    target_z = 0.5 * float(joints[:, 2].min() + joints[:, 2].max())
    placement = dict(center=center, radius=radius, target_z=target_z, width=width,
                     height=height, n_cameras=n_cameras)
    # Same placement, any focal: the extreme vertices per camera do not depend on the focal.
    guess = camera_ring(joints, **placement)
    extremes = [
        extreme_points(guess, dressed_solids(names, positions[s:s + 64], subject=subject,
                                             clothing=clothing).vertices)
        for s in range(0, len(positions), 64)
    ]
    return camera_ring(np.concatenate(extremes), **placement)


def _check_preview(preview: str | os.PathLike | None) -> Path | None:
    if preview is None:
        return None
    preview = Path(preview)
    if preview.suffix.lower() != ".png":
        raise ValueError(f"--preview {preview}: the preview is a PNG; give a name ending in .png")
    return preview


def synthesize(
    mocap: str | os.PathLike,
    out: str | os.PathLike,
    *,
    skeleton: str | os.PathLike | None = None,
    subject: str | Subject = "average",
    clothing: str = "tight",
    frames: tuple[int | None, int | None] = (None, None),
    seed: int = 0,
    noise: str | NoiseLevel = "none",
    preview: str | os.PathLike | None = None,
    progress: bool = True,
    width: int | None = None,
    height: int | None = None,
    calibration: str | os.PathLike | Calibration | None = None,
) -> SynthSummary:
    """Simulate a capture folder from a motion file.

    Parameters
    ----------
    mocap : path-like
        ``.amc`` (its skeleton from ``skeleton`` or the CMU-named ASF beside it) or ``.bvh``.
    out : path-like
        Capture folder to write (replaced if it is a capture already).
    skeleton : path-like, optional
        The ASF of an AMC.
    subject : str or Subject
        A key of :data:`studio.SUBJECTS`.
    clothing : str
        One of :data:`studio.CLOTHING`: ``"tight"``, ``"skirt"``, ``"kimono"``.
    frames : (int or None, int or None)
        Capture frames ``A:B`` (at the capture rate, half-open; None = start / end).
    seed : int
        Seed of all noise (non-negative).
    noise : str or NoiseLevel
        A key of :data:`studio.NOISE_LEVELS`: ``"none"``, ``"low"``, ``"medium"``, ``"high"``.
    preview : path-like, optional
        PNG showing every camera's silhouette of the first frame.
    progress : bool
        Show a tqdm progress bar.
    width, height : int, optional
        Image size of every camera of the studio's ring (1024 x 768 by default; tests use
        less); not with a ``calibration``, whose cameras have their own.
    calibration : path-like or Calibration, optional
        Render through this rig instead of the ring: its cameras and image sizes as they are,
        its frame rate (the motion is resampled to it), the performer moved so that the
        motion's mean root position is at :func:`rig_centre`. Any format
        :func:`carve.calibration_formats.read_any_calibration` reads; z-up world, metres.

    Returns
    -------
    SynthSummary

    Raises
    ------
    ValueError
        Unknown subject, clothing or noise level, frames out of range, a bad mocap file, a
        bad calibration, or a performer that leaves one of its cameras' views
        (:func:`check_in_view`).
    FileNotFoundError
        A missing motion, skeleton or calibration file.

    Warns
    -----
    OutOfViewWarning
        With a ``calibration``: the dressed body crosses an image border in some frames.
    """
    from tqdm.auto import tqdm

    import mocap as mocap_io
    from carve.calibration_formats import read_any_calibration
    from carve.capture import CaptureWriter
    from studio.preview import write_preview

    start = time.perf_counter()
    subject = get_subject(subject)
    if clothing not in CLOTHING:
        raise ValueError(f"unknown clothing {clothing!r}; choose one of {', '.join(CLOTHING)}")
    level = get_noise(noise)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed!r}")
    preview = _check_preview(preview)
    source = Path(mocap)
    if not source.is_file():
        raise FileNotFoundError(f"{source}: motion file not found; check the path")
    if skeleton is not None and not Path(skeleton).is_file():
        raise FileNotFoundError(
            f"{skeleton}: skeleton file not found; pass the ASF of {source.name} with --skeleton"
        )

    rig, rig_file = None, None
    if calibration is not None:
        if width is not None or height is not None:
            raise ValueError("width/height: a calibration's cameras have their own image "
                             "sizes; give either a calibration or width and height")
        if isinstance(calibration, Calibration):
            rig = calibration
        else:
            rig_file = Path(calibration)
            rig = read_any_calibration(rig_file)
    fps = CAPTURE_FPS if rig is None else rig.fps

    motion = mocap_io.read_motion(source, skeleton=skeleton)
    if motion.fps != fps:
        motion = mocap_io.resample(motion, fps)
    a, b = frame_range(frames, motion.n_frames, str(source), fps=fps)
    motion = scale_motion(motion.slice(a, b), subject)
    if rig is None:
        kin = mocap_io.forward_kinematics(motion)
        cameras = place_ring(kin.names, kin.positions, subject=subject, clothing=clothing,
                             width=_RING_SIZE[0] if width is None else width,
                             height=_RING_SIZE[1] if height is None else height)
    else:
        cameras = rig.cameras
        motion = place_performer(motion, rig_centre(cameras))
        kin = mocap_io.forward_kinematics(motion)
        check_in_view(cameras, kin.names, kin.positions, subject=subject, clothing=clothing,
                      first_frame=a,
                      what="--calibration" if rig_file is None else f"--calibration {rig_file}")
    published = jitter_cameras(cameras, level, np.random.default_rng([int(seed), 1]))

    first = None
    n = kin.n_frames
    with (
        CaptureWriter(out, Calibration(published, fps=fps)) as writer,
        tqdm(total=n, desc="synth", unit="frame", disable=not progress) as bar,
    ):
        for s in range(0, n, _CHUNK):
            solids = dressed_solids(kin.names, kin.positions[s:s + _CHUNK], subject=subject,
                                    clothing=clothing)
            masks = render_silhouettes(cameras, solids)
            for f, clean in enumerate(masks):
                i = s + f
                sil = corrupt_masks(clean, level, np.random.default_rng([int(seed), 2, i]))
                writer.write_frame(i, sil)
                if first is None:
                    first = sil.copy()
                bar.update(1)
        writer.write_ground_truth(motion)
    if preview is not None:
        title = (f"{source.name} frame {a}: subject {subject.name}, clothing {clothing}, "
                 f"noise {level.name}")
        write_preview(preview, first, [c.name for c in published], title=title)
    return SynthSummary(
        out=Path(out), source=source, frames=(a, b), n_cameras=len(cameras),
        width=cameras[0].width, height=cameras[0].height, subject=subject.name,
        clothing=clothing, noise=level.name, seed=int(seed),
        seconds=time.perf_counter() - start, fps=fps, calibration=rig_file,
        image_sizes=tuple(c.image_size for c in cameras),
    )
