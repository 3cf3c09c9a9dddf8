"""Segmentation benchmark (``volpose bench segmentation``): camera videos -> silhouettes -> hull.

Measured on the videos and calibration given (``--videos DIR --calibration CALIB``: a studio's
own take, e.g. a 4-camera 1080x1920 portrait H.264 recording), else on 4 synthetic MJPG videos
written at 1088x1920:

- ``decode``: one camera's video decoded alone (``cv2.VideoCapture.read``), frames/s;
- ``background``, ``person``: one camera's image segmented (:class:`BackgroundSegmenter` with
  the take's own median model; :class:`PersonSegmenter` when mediapipe is installed, its model
  load and first frame timed apart as ``load_s``), frames/s per camera;
- ``path <method>``: the whole ``volpose segment`` run (:func:`run_segmentation`: decoding on
  one thread per camera, segmenting, writing the PNGs) then carving every frame's hull with the
  default carving (the tables built apart, as ``load_s``), in capture frames/s (all cameras).

Ratios are against ``decode`` measured in the same process; ``bound_by`` names the slowest
stage of each path (the stage whose time per capture frame is largest). Run by hand::

    python -m benchmarks.segmentation [--videos DIR --calibration CALIB] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import cv2
import numpy as np

from benchmarks._report import write_json


def _synthetic(root: Path, n_frames: int) -> tuple[Path, object]:
    """4 MJPG videos at 1088x1920 (a moving bright ellipse over a textured plate) and their
    calibration."""
    from carve.calibration import Calibration
    from carve.cameras import look_at

    rng = np.random.default_rng(0)
    folder = root / "videos"
    folder.mkdir(parents=True)
    w, h = 1088, 1920
    cams = []
    for k in range(4):
        a = np.pi / 2 * k
        cams.append(look_at(f"cam{k + 1:02d}", eye=[3 * np.cos(a), 3 * np.sin(a), 1.5],
                            target=[0, 0, 1], focal=1600.0, width=w, height=h))
        plate = cv2.GaussianBlur(rng.uniform(20, 110, (h, w, 3)).astype(np.float32), (0, 0), 20)
        writer = cv2.VideoWriter(str(folder / f"cam{k + 1:02d}.avi"),
                                 cv2.VideoWriter_fourcc(*"MJPG"), 30, (w, h))
        for i in range(n_frames):
            frame = plate.astype(np.uint8)
            cv2.ellipse(frame, (w // 2 + 10 * i, h // 2), (150, 700), 0, 0, 360, (200, 190, 220),
                        -1)
            writer.write(frame)
        writer.release()
    return folder, Calibration(tuple(cams), fps=30.0)


def _decode_fps(path: Path, n: int) -> float:
    cap = cv2.VideoCapture(str(path))
    t0 = time.perf_counter()
    for _ in range(n):
        cap.read()
    dt = time.perf_counter() - t0
    cap.release()
    return n / dt


def run(*, quick: bool = False, log=print, videos: Path | None = None,
        calibration: Path | None = None) -> dict:
    """Measure every stage; returns the suite's JSON document. ``videos`` and ``calibration``:
    a take to measure on (both or neither; default synthetic videos)."""
    from carve.capture import open_capture
    from carve.hull import CarvingParams, build_tables, carve
    from carve.segmentation import (
        PersonSegmenter,
        SegmentationParams,
        StillBackgroundWarning,
        mediapipe_available,
        plan_segmentation,
        run_segmentation,
    )
    from carve.video import read_frame

    n = 6 if quick else 30
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if videos is not None:
            source, calib = str(videos), calibration
        else:
            source = "synthetic MJPG"
            videos, calib = _synthetic(root, n)
        log(f"[segmentation] {source}, {n} frames")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", StillBackgroundWarning)
            plan = plan_segmentation(videos, calib, method="background", frames=(0, n))
        info = plan.videos.videos[0]
        size = f"{info.width}x{info.height}"
        decode = _decode_fps(info.path, n)
        rows.append({"stage": "decode", "per": "camera", "frames_per_s": decode, "load_s": 0.0})
        images = read_frame(plan.videos, 0)
        params = SegmentationParams()
        from carve.segmentation import _segmenter  # the model the run builds (take median)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", StillBackgroundWarning)
            t0 = time.perf_counter()
            background = _segmenter(plan, params)
            load = time.perf_counter() - t0
        t0 = time.perf_counter()
        reps = 3 if quick else 10
        for _ in range(reps):
            background.segment(0, images[0])
        rows.append({"stage": "background", "per": "camera",
                     "frames_per_s": reps / (time.perf_counter() - t0), "load_s": load})
        methods = ["background"]
        if mediapipe_available():
            methods.append("person")
            person = PersonSegmenter(len(images), params)
            t0 = time.perf_counter()
            person.segment(0, images[0])
            load = time.perf_counter() - t0
            frames = [images[0]] * reps
            t0 = time.perf_counter()
            for image in frames:
                person.segment(0, image)
            rows.append({"stage": "person", "per": "camera",
                         "frames_per_s": reps / (time.perf_counter() - t0), "load_s": load})
            person.close()
        for method in methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", StillBackgroundWarning)
                plan_m = plan_segmentation(videos, calib, method=method, frames=(0, n))
                out = root / f"capture-{method}"
                summary = run_segmentation(plan_m, out, progress=False, params=params)
            capture = open_capture(out)
            t0 = time.perf_counter()
            tables = build_tables(capture.cameras,
                                  params=CarvingParams(min_views=len(capture.cameras)))
            carve(capture.read_frame(0), tables)  # compiles
            load = time.perf_counter() - t0
            t0 = time.perf_counter()
            for i in range(capture.n_frames):
                carve(capture.read_frame(i), tables)
            carve_s = (time.perf_counter() - t0) / capture.n_frames
            segment_s = 1 / summary.frames_per_second
            n_cams = len(capture.cameras)
            rows.append({"stage": f"path {method}", "per": "capture frame",
                         "frames_per_s": 1 / (segment_s + carve_s), "load_s": load,
                         "segment_s_per_frame": segment_s, "carve_s_per_frame": carve_s,
                         "bound_by": "read + carve hull" if carve_s > segment_s else
                         f"{method} segmentation (decode inside it: "
                         f"{n_cams / decode:.3f} s of one core per frame)"})
    for row in rows:
        row["ratio_to_decode"] = row["frames_per_s"] / decode
    return {"source": source, "size": size, "n_frames": n, "rows": rows, "quick": quick}


def tables(doc: dict) -> str:
    """The suite's table (markdown)."""
    lines = [f"Videos: {doc['source']}, {doc['size']}, {doc['n_frames']} frames.", "",
             "| stage | per | frames/s | x decode | load / compile s | bound by |",
             "|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['stage']} | {r['per']} | {r['frames_per_s']:.2f} | "
                     f"{r['ratio_to_decode']:.3f} | {r['load_s']:.1f} | "
                     f"{r.get('bound_by', '')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--videos", type=Path, default=None, help="a folder of camera videos")
    p.add_argument("--calibration", type=Path, default=None, help="their calibration")
    args = p.parse_args(argv)
    if (args.videos is None) != (args.calibration is None):
        p.error("--videos and --calibration go together")
    if args.videos is not None and not args.videos.is_dir():
        p.error(f"--videos {args.videos}: not a folder; give the folder of camera videos")
    if args.calibration is not None and not args.calibration.exists():
        p.error(f"--calibration {args.calibration}: no such file; give the rig's calibration")
    doc = run(quick=args.quick, videos=args.videos, calibration=args.calibration)
    print(tables(doc))
    if args.out is not None:
        write_json(args.out, "segmentation.json", doc)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
