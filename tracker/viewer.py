"""The 3D viewer: a capture, its hulls and its skeletons as a rerun recording (``volpose view``).

:func:`write_recording` logs, on a ``frame`` timeline (capture frame numbers) and a ``time``
one (seconds at the capture's frame rate), into a `rerun <https://rerun.io>`_ recording:

=====================================  ===========================================================
entity                                 what
=====================================  ===========================================================
``world``                              the capture's world: z up, metres (static)
``world/cameras/<name>``               each camera's pose (``Transform3D``, camera to world) and
                                       pinhole (``K``, image size, OpenCV's x right, y down, z
                                       forward), static, drawn as a frustum
``world/cameras/<name>/silhouette``    the camera's silhouette of the frame (PNG), in its frustum
``world/hull``                         the frame's visual hull: its surface voxels as boxes, from
                                       a volumes folder or carved on the fly
``world/truth/{bones,joints}``         the capture's ground truth (forward kinematics), if any
``world/estimate/{bones,joints}``      an estimate (BVH or AMC, or a motion), if given
``error/joint_angle_rms_deg``          RMS joint-angle error of the frame over the 40 evaluated
                                       channels, and ``error/mpjpe_mm``, when both skeletons are
                                       there (:func:`tracker.evaluation.evaluate`)
=====================================  ===========================================================

The recording goes to an ``.rrd`` file (a file sink: no display needed; written atomically) or
to a viewer spawned on this machine. rerun-sdk is the optional extra ``viewer``
(``pip install "volpose[viewer]"``); :func:`require_rerun` says so in one line when it is
missing. ``rerun FILE.rrd`` (the viewer installed with rerun-sdk) opens a recording.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["VIEWER_FIX", "ViewSummary", "require_rerun", "check_display", "read_estimate_motion",
           "check_volumes", "write_recording", "recorded_entities"]

#: How to install what the viewer needs.
VIEWER_FIX = 'pip install "volpose[viewer]"'
_CHUNK = 8  # frames carved per batch
_TRUTH_COLOUR = (60, 200, 90)
_ESTIMATE_COLOUR = (240, 140, 30)
_HULL_COLOUR = (120, 150, 230)


def require_rerun() -> Any:
    """The ``rerun`` module (rerun-sdk), or a one-line ``ValueError`` saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise ValueError(f"the 3D viewer needs rerun-sdk: {VIEWER_FIX} (or pip install "
                         "rerun-sdk)") from None
    return rerun


def check_display() -> None:
    """A viewer can open here: on Linux, ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set.

    Raises
    ------
    ValueError
        No display (a headless machine): write an ``.rrd`` file instead.
    """
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("--spawn: no display here (DISPLAY and WAYLAND_DISPLAY are unset); "
                         "write the recording with --out FILE.rrd and open it with `rerun "
                         "FILE.rrd` on a machine with a screen")


@dataclass(frozen=True, slots=True)
class ViewSummary:
    """What :func:`write_recording` logged.

    Parameters
    ----------
    out : Path or None
        The ``.rrd`` file (None: sent to a spawned viewer).
    frames : (int, int)
        Capture frames ``A:B`` logged.
    n_cameras : int
    hull : str
        Where the hulls came from: ``"volumes <folder>"`` or ``"carved"``.
    skeletons : tuple of str
        ``"truth"`` and / or ``"estimate"``.
    error_deg : float or None
        Mean RMS joint-angle error over the frames logged (both skeletons there).
    entities : tuple of str
        Every entity path logged.
    """

    out: Path | None
    frames: tuple[int, int]
    n_cameras: int
    hull: str
    skeletons: tuple[str, ...]
    error_deg: float | None
    entities: tuple[str, ...]

    @property
    def n_frames(self) -> int:
        return self.frames[1] - self.frames[0]

    def __str__(self) -> str:
        a, b = self.frames
        where = "a spawned viewer" if self.out is None else str(self.out)
        parts = [f"{self.n_cameras} cameras with silhouettes", f"hulls ({self.hull})"]
        parts += [f"{name} skeleton" for name in self.skeletons]
        if self.error_deg is not None:
            parts.append(f"joint-angle error over time (mean {self.error_deg:.1f} deg)")
        return f"recorded frames {a}:{b} into {where}: {', '.join(parts)}"


def read_estimate_motion(path: str | os.PathLike, *,
                         skeleton: str | os.PathLike | None = None):
    """An estimate file (``.bvh``, or ``.amc`` with its ASF) as a :class:`mocap.Motion`
    (:func:`tracker.evaluation.read_estimate`)."""
    from tracker.evaluation import read_estimate

    return read_estimate(path, skeleton=skeleton)


def check_volumes(folder: str | os.PathLike, frames: range) -> Path:
    """A volumes folder (``volpose carve --out``) holding a hull for each of ``frames``.

    Raises
    ------
    FileNotFoundError
        No such folder, or a frame's ``<frame>.npz`` missing (the first one is named).
    """
    from carve.volumes import volume_path

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"--volumes {folder}: no such folder; give the folder "
                                "`volpose carve --out` wrote")
    missing = [i for i in frames if not volume_path(folder, i).is_file()]
    if missing:
        raise FileNotFoundError(
            f"--volumes {folder}: no hull for {len(missing)} of the {len(frames)} frames (the "
            f"first: {volume_path(folder, missing[0]).name}); carve the capture with `volpose "
            f"carve CAPTURE --out {folder}`")
    return folder


def _log_cameras(rec, rr, cameras) -> list[str]:
    paths = []
    for cam in cameras:
        path = f"world/cameras/{cam.name}"
        rec.log(path, rr.Transform3D(translation=cam.center, mat3x3=cam.R.T), static=True)
        rec.log(path, rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height],
                                 camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.5),
                static=True)
        paths += [path, f"{path}/silhouette"]
    return paths


def _png(mask: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise ValueError("could not encode a silhouette as PNG")
    return data.tobytes()


def _bones(kin, i: int) -> np.ndarray:
    """(n_bones, 2, 3) segments of frame ``i`` (bones of zero length left out)."""
    ends = kin.positions[i]
    if kin.starts is not None:
        starts = kin.starts[i]
    else:
        starts = np.stack([ends[p] if p >= 0 else ends[j] for j, p in enumerate(kin.parents)])
    segments = np.stack([starts, ends], axis=1)
    return segments[np.linalg.norm(ends - starts, axis=1) > 1e-9]


def _log_skeleton(rec, rr, name: str, kin, i: int, colour) -> None:
    rec.log(f"world/{name}/bones", rr.LineStrips3D(_bones(kin, i), colors=colour, radii=0.012))
    rec.log(f"world/{name}/joints", rr.Points3D(kin.positions[i], colors=colour, radii=0.02))


def _hulls(capture, frames: range, volumes: Path | None, carving):
    """``(i, VoxelGrid)`` for every frame, read from ``volumes`` or carved in batches."""
    from carve.hull import CarvingParams, build_tables, carve_batch
    from carve.volumes import read_volume, volume_path

    if volumes is not None:
        for i in frames:
            yield i, read_volume(volume_path(volumes, i))
        return
    carving = CarvingParams() if carving is None else carving
    tables = build_tables(capture.cameras, voxel=carving.voxel, params=carving)
    for s in range(frames.start, frames.stop, _CHUNK):
        batch = range(s, min(s + _CHUNK, frames.stop))
        sils = np.stack([capture.read_frame(i) for i in batch])
        yield from zip(batch, carve_batch(sils, tables, max_missing=carving.max_missing),
                       strict=True)


def write_recording(
    capture,
    out: str | os.PathLike | None = None,
    *,
    estimate=None,
    skeleton: str | os.PathLike | None = None,
    volumes: str | os.PathLike | None = None,
    frames: tuple[int | None, int | None] = (None, None),
    carving=None,
    spawn: bool = False,
    progress: bool = True,
) -> ViewSummary:
    """Log a capture, its hulls and skeletons into a rerun recording (see the module docstring).

    Parameters
    ----------
    capture : carve.capture.Capture or path-like
        The capture folder.
    out : path-like, optional
        The ``.rrd`` file to write (atomically); required unless ``spawn``.
    estimate : path-like or mocap.Motion, optional
        An estimate, one frame per capture frame: a ``.bvh`` or ``.amc`` file (its ASF found
        as :func:`tracker.evaluation.read_estimate` finds it, or ``skeleton``) or a motion.
    skeleton : path-like, optional
        The ASF of an AMC estimate.
    volumes : path-like, optional
        A volumes folder (``volpose carve --out``) with a hull for every frame logged;
        default: carve each frame with ``carving``.
    frames : (int or None, int or None)
        Capture frames ``A:B`` (half-open; None = start / end).
    carving : carve.hull.CarvingParams, optional
        How to carve on the fly (default ``CarvingParams()``, as ``volpose carve``).
    spawn : bool
        Send the recording to a rerun viewer started on this machine instead of a file.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    ViewSummary

    Raises
    ------
    ValueError
        rerun-sdk missing (:data:`VIEWER_FIX`), frames out of range, an estimate whose frame
        count is not the capture's, neither ``out`` nor ``spawn`` (or both).
    FileNotFoundError
        A missing estimate or volumes folder, or a frame's hull missing from it.
    """
    from tqdm.auto import tqdm

    import mocap
    from carve.capture import open_capture
    from carve.files import atomic_output
    from carve.grid import surface_voxels

    rr = require_rerun()
    if (out is None) == (not spawn):
        raise ValueError("write_recording: give either out (an .rrd file) or spawn=True")
    if spawn:
        check_display()
    capture = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    n = capture.n_frames
    a = 0 if frames[0] is None else int(frames[0])
    b = n if frames[1] is None else int(frames[1])
    if not 0 <= a < b <= n:
        raise ValueError(f"--frames {a}:{b} is out of range for {capture.root}: it has {n} "
                         f"frames; give A:B with 0 <= A < B <= {n}")
    span = range(a, b)
    if estimate is not None and not isinstance(estimate, mocap.Motion):
        estimate = read_estimate_motion(estimate, skeleton=skeleton)
    if estimate is not None and estimate.n_frames != n:
        source = estimate.skeleton.source or "the estimate"
        raise ValueError(f"--estimate: {source} has {estimate.n_frames} frames but the capture "
                         f"{capture.root} has {n}; frame i of the estimate must be capture "
                         "frame i (give the estimate `volpose track` wrote for it)")
    volumes = None if volumes is None else check_volumes(volumes, span)
    truth = capture.ground_truth()
    skeletons = {}
    if truth is not None:
        skeletons["truth"] = (mocap.forward_kinematics(truth), _TRUTH_COLOUR)
    if estimate is not None:
        skeletons["estimate"] = (mocap.forward_kinematics(estimate), _ESTIMATE_COLOUR)
    errors = None
    if truth is not None and estimate is not None:
        from tracker.evaluation import evaluate

        try:
            score = evaluate(estimate.slice(a, b), truth.slice(a, b))
        except ValueError as err:  # e.g. a BVH whose joints are not the CMU ones
            warnings.warn(f"no error over time: {err}", UserWarning, stacklevel=2)
        else:
            errors = {"joint_angle_rms_deg": score.rms_per_frame,
                      "mpjpe_mm": score.mpjpe_per_frame}

    rec = rr.RecordingStream(application_id="volpose")
    entities = ["world"]

    def record() -> None:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        entities.extend(_log_cameras(rec, rr, capture.cameras))
        entities.append("world/hull")
        for name in skeletons:
            entities.extend([f"world/{name}/bones", f"world/{name}/joints"])
        if errors is not None:
            for name in errors:
                rec.log(f"error/{name}", rr.SeriesLines(names=name.replace("_", " ")),
                        static=True)
                entities.append(f"error/{name}")
        bar = tqdm(total=len(span), desc="view", unit="frame", disable=not progress)
        try:
            for i, grid in _hulls(capture, span, volumes, carving):
                rec.set_time("frame", sequence=i)
                rec.set_time("time", duration=i / capture.fps)
                sils = capture.read_frame(i)
                for v, cam in enumerate(capture.cameras):
                    rec.log(f"world/cameras/{cam.name}/silhouette",
                            rr.EncodedImage(contents=_png(sils[v, :cam.height, :cam.width]),
                                            media_type="image/png"))
                centres = grid.spec.indices_to_points(surface_voxels(grid))
                rec.log("world/hull", rr.Boxes3D(centers=centres,
                                                 half_sizes=np.full(3, 0.5 * grid.voxel),
                                                 colors=_HULL_COLOUR, fill_mode="solid"))
                for name, (kin, colour) in skeletons.items():
                    _log_skeleton(rec, rr, name, kin, i, colour)
                if errors is not None:
                    for name, values in errors.items():
                        rec.log(f"error/{name}", rr.Scalars(float(values[i - a])))
                bar.update(1)
        finally:
            bar.close()

    if spawn:
        rec.spawn()
        record()
        try:
            rec.flush()
        except RuntimeError as err:  # the viewer did not start or went away
            raise OSError(f"--spawn: the rerun viewer did not take the recording "
                          f"({str(err).splitlines()[0]}); write it with --out FILE.rrd") from None
        written = None
    else:
        written = Path(out)
        with atomic_output(written) as tmp:
            rec.save(tmp)
            try:
                record()
            finally:
                rec.flush()
                rec.disconnect()
    return ViewSummary(
        out=written, frames=(a, b), n_cameras=len(capture.cameras),
        hull="carved" if volumes is None else f"volumes {volumes}",
        skeletons=tuple(skeletons), entities=tuple(entities),
        error_deg=None if errors is None else float(np.mean(errors["joint_angle_rms_deg"])),
    )


def recorded_entities(path: str | os.PathLike) -> dict[str, int]:
    """Entity paths of an ``.rrd`` recording and how many rows each holds (rerun's own
    reader, ``rerun.chunk.RrdReader``); for checking a recording without a viewer."""
    require_rerun()
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        key = chunk.entity_path.lstrip("/")
        counts[key] = counts.get(key, 0) + chunk.num_rows
    return counts
