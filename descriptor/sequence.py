"""Frames to descriptors: the one carve -> describe loop, and descriptor files.

:func:`describe_frames` is the per-frame loop every stage above uses (training, tracking, the
``describe`` verb, the demo, the benchmarks): it carves each frame's silhouettes
(:func:`carve.hull.carve`), describes the hull (:func:`descriptor.describe`) and says whether
the frame is usable (a hull with at least :data:`MIN_SURFACE_VOXELS` surface voxels). With
``pipeline=True`` a worker thread reads and carves the next frame while the caller works on
this one (the carving kernel releases the GIL), at most :data:`PIPELINE_DEPTH` frames ahead:
still no look-ahead in what the caller computes.

:func:`describe_capture` collects a whole capture as the arrays of a descriptor file
(``volpose describe``): ``descriptors (n_frames, n_features) float32``, ``empty (n_frames,)
bool``, ``centroids (n_frames, 3) float64`` (NaN for empty frames), ``n_surface (n_frames,)
int64``, ``bins (3,) int64`` = ``(nz, na, nr)``, ``voxel`` (m), ``max_missing``,
``min_views`` and ``box (6,)`` (m).
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from carve.files import atomic_output
from carve.grid import VoxelGrid
from carve.hull import CarvingParams, CarvingTables, build_tables, carve
from descriptor.cylindrical import Descriptor, DescriptorParams, describe

__all__ = ["MIN_SURFACE_VOXELS", "PIPELINE_DEPTH", "DescribedFrame", "usable", "describe_frames",
           "capture_frames", "describe_capture", "write_descriptors", "read_descriptors"]

#: A hull with fewer surface voxels than this is degenerate: the frame is not usable.
MIN_SURFACE_VOXELS = 50
#: Carved frames that may wait for the caller when :func:`describe_frames` pipelines.
PIPELINE_DEPTH = 1


def usable(descriptor: Descriptor) -> bool:
    """Whether a frame's hull can be tracked or learned from: not empty, and at least
    :data:`MIN_SURFACE_VOXELS` surface voxels."""
    return bool((not descriptor.empty) and descriptor.n_surface >= MIN_SURFACE_VOXELS)


@dataclass(frozen=True, slots=True)
class DescribedFrame:
    """One frame through carving and description.

    Attributes
    ----------
    index : int
        Frame number in the source.
    grid : carve.grid.VoxelGrid
        The carved hull.
    descriptor : descriptor.Descriptor
    usable : bool
        Not empty, and at least :data:`MIN_SURFACE_VOXELS` surface voxels.
    read_s, carve_s, describe_s : float
        Seconds spent reading the silhouettes, carving and describing this frame.
    """

    index: int
    grid: VoxelGrid
    descriptor: Descriptor
    usable: bool
    read_s: float
    carve_s: float
    describe_s: float


def _carved(frames: Iterable[tuple[int, np.ndarray]], tables: CarvingTables
            ) -> Iterator[tuple[int, VoxelGrid, float, float]]:
    """``(index, grid, read seconds, carve seconds)`` for each frame, in order."""
    it = iter(frames)
    try:
        while True:
            t0 = time.perf_counter()
            try:
                i, sil = next(it)
            except StopIteration:
                return
            t1 = time.perf_counter()
            grid = carve(sil, tables)
            yield int(i), grid, t1 - t0, time.perf_counter() - t1
    finally:
        close = getattr(it, "close", None)  # a generator; a plain iterator has none
        if close is not None:
            close()


def _threaded(source: Iterator) -> Iterator:
    """``source``'s items produced on a worker thread, at most :data:`PIPELINE_DEPTH` ahead;
    the worker's errors are raised here, in order. Closing the generator stops the worker."""
    done = object()
    q: queue.Queue = queue.Queue(maxsize=PIPELINE_DEPTH)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in source:
                if not put(item):
                    return
            put(done)
        except BaseException as exc:  # handed to the caller, raised there
            put(exc)
        finally:
            source.close()

    worker = threading.Thread(target=work, name="volpose-carve", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()


def describe_frames(frames: Iterable[tuple[int, np.ndarray]], tables: CarvingTables,
                    params: DescriptorParams | None = None, *, pipeline: bool = False
                    ) -> Iterator[DescribedFrame]:
    """Carve and describe each ``(index, (n_views, H, W) bool)`` frame, in order.

    Parameters
    ----------
    frames : iterable of (int, ndarray)
        E.g. :meth:`carve.capture.Capture.iter_frames`, or silhouettes held in memory.
    tables : carve.hull.CarvingTables
        The rig's carving tables (their ``params.max_missing`` applies).
    params : DescriptorParams, optional
    pipeline : bool
        Read and carve on a worker thread, at most :data:`PIPELINE_DEPTH` frames ahead.
    """
    params = DescriptorParams() if params is None else params
    carved = _carved(frames, tables)
    source = _threaded(carved) if pipeline else carved
    try:
        for i, grid, read_s, carve_s in source:
            t0 = time.perf_counter()
            d = describe(grid, params)
            yield DescribedFrame(i, grid, d, usable(d), read_s, carve_s,
                                 time.perf_counter() - t0)
    finally:
        source.close()


def capture_frames(capture: Any, carving: CarvingParams | None = None,
                   descriptor: DescriptorParams | None = None, *, box=None,
                   pipeline: bool = False) -> Iterator[DescribedFrame]:
    """:func:`describe_frames` over a whole capture, with tables built for its cameras.

    ``capture``: a capture folder, a :class:`carve.capture.Capture`, or any object with
    ``cameras`` and ``iter_frames()``; ``box``: the carving box (default from the cameras).
    """
    from carve.capture import open_capture

    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    tables = build_tables(cap.cameras, box=box, params=carving)
    return describe_frames(cap.iter_frames(), tables, descriptor, pipeline=pipeline)


def describe_capture(
    capture: Any,
    *,
    carving: CarvingParams | None = None,
    descriptor: DescriptorParams | None = None,
    box=None,
    progress: bool = True,
) -> dict[str, np.ndarray]:
    """Carve and describe every frame of a capture: the arrays of a descriptor file (see the
    module docstring)."""
    from tqdm import tqdm

    from carve.capture import open_capture

    carving = CarvingParams() if carving is None else carving
    descriptor = DescriptorParams() if descriptor is None else descriptor
    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    tables = build_tables(cap.cameras, box=box, params=carving)
    rows = [f.descriptor for f in tqdm(
        describe_frames(cap.iter_frames(), tables, descriptor, pipeline=True),
        total=cap.n_frames, desc="describe", unit="frame", disable=not progress)]
    return {
        "descriptors": np.stack([d.features for d in rows]).astype(np.float32)
        if rows else np.zeros((0, descriptor.n_features), np.float32),
        "empty": np.array([d.empty for d in rows], dtype=bool),
        "centroids": np.stack([d.centroid for d in rows]) if rows else np.zeros((0, 3)),
        "n_surface": np.array([d.n_surface for d in rows], dtype=np.int64),
        "bins": np.array(descriptor.bins, dtype=np.int64),
        "voxel": np.float64(carving.voxel),
        "max_missing": np.int64(carving.max_missing),
        "min_views": np.int64(carving.min_views),
        "box": np.array(tables.spec.box, dtype=np.float64),
    }


def write_descriptors(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write a descriptor file atomically (:func:`carve.files.atomic_output`)."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise ValueError(f"{path}: the descriptor file must end in .npz")
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return path


def read_descriptors(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a descriptor file written by :func:`write_descriptors`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such descriptor file; run `volpose describe`")
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (ValueError, OSError) as err:
        raise ValueError(f"{path}: not a descriptor file ({err.__class__.__name__}); write one "
                         "with `volpose describe`") from None
    if "descriptors" not in out:
        raise ValueError(f"{path}: not a descriptor file (no 'descriptors' array)")
    return out
