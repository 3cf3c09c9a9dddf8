"""``volpose synth``: simulate a multi-view capture from mocap.

The story of one call:

1. read the motion (AMC + its ASF, or BVH), resample it to the capture rate (30 fps) and keep
   capture frames ``A:B``;
2. resize the skeleton for the subject (:func:`studio.body.scale_motion`): this motion is both
   what is rendered and the ground truth written, in the capture's world frame (the mocap's
   standard y-up -> z-up conversion, no extra shift);
3. place the 8-camera ring around the motion (centred on the median root position, focal fitted
   so that the whole motion stays in every view);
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

from carve.cameras import Camera
from studio.body import Subject, get_subject, scale_motion
from studio.clothing import CLOTHING, dressed_solids
from studio.noise import NoiseLevel, corrupt_masks, get_noise, jitter_cameras
from studio.render import render_silhouettes
from studio.rig import camera_ring, extreme_points

__all__ = ["CAPTURE_FPS", "SynthSummary", "synthesize", "frame_range", "place_ring"]

#: Frame rate of every synthesised capture (the seed's cameras).
CAPTURE_FPS = 30.0
_CHUNK = 8  # frames rendered per batch (8 x 8 x 1024 x 768 masks = 50 MB)
_CLEARANCE = 1.8  # metres between the furthest joint and the ring (clothes reach ~0.5 m out)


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

    @property
    def n_frames(self) -> int:
        return self.frames[1] - self.frames[0]

    @property
    def frames_per_second(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")

    def __str__(self) -> str:
        a, b = self.frames
        return (
            f"wrote {self.out}: {self.n_frames} frames ({self.source.name} capture frames "
            f"{a}:{b} at {CAPTURE_FPS:g} fps) x {self.n_cameras} cameras "
            f"{self.width}x{self.height}; subject {self.subject}, clothing {self.clothing}, "
            f"noise {self.noise} (seed {self.seed}); {self.seconds:.1f} s, "
            f"{self.frames_per_second:.1f} frames/s"
        )


def frame_range(frames: tuple[int | None, int | None], n_frames: int, source: str
                ) -> tuple[int, int]:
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
            f"{CAPTURE_FPS:g} fps; give A:B with 0 <= A < B <= {n_frames}"
        )
    return a, b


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
    width: int = 1024,
    height: int = 768,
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
        Capture frames ``A:B`` (30 fps, half-open; None = start / end).
    seed : int
        Seed of all noise (non-negative).
    noise : str or NoiseLevel
        A key of :data:`studio.NOISE_LEVELS`: ``"none"``, ``"low"``, ``"medium"``, ``"high"``.
    preview : path-like, optional
        PNG showing the 8 silhouettes of the first frame.
    progress : bool
        Show a tqdm progress bar.
    width, height : int
        Image size of every camera (the studio's 1024 x 768 by default; tests use less).

    Returns
    -------
    SynthSummary

    Raises
    ------
    ValueError
        Unknown subject, clothing or noise level, frames out of range, a bad mocap file.
    FileNotFoundError
        A missing motion or skeleton file.
    """
    from tqdm.auto import tqdm

    import mocap as mocap_io
    from carve.calibration import Calibration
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

    motion = mocap_io.read_motion(source, skeleton=skeleton)
    if motion.fps != CAPTURE_FPS:
        motion = mocap_io.resample(motion, CAPTURE_FPS)
    a, b = frame_range(frames, motion.n_frames, str(source))
    motion = scale_motion(motion.slice(a, b), subject)
    kin = mocap_io.forward_kinematics(motion)
    cameras = place_ring(kin.names, kin.positions, subject=subject, clothing=clothing,
                         width=width, height=height)
    published = jitter_cameras(cameras, level, np.random.default_rng([int(seed), 1]))

    first = None
    n = kin.n_frames
    with (
        CaptureWriter(out, Calibration(published, fps=CAPTURE_FPS)) as writer,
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
        out=Path(out), source=source, frames=(a, b), n_cameras=len(cameras), width=width,
        height=height, subject=subject.name, clothing=clothing, noise=level.name,
        seed=int(seed), seconds=time.perf_counter() - start,
    )
