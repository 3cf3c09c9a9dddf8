"""Capture I/O benchmark: silhouette frames read (and written) per second.

Writes a synthetic capture into a temporary folder (8 cameras at 1024x768, random filled
ellipses drawn with cv2 as "bodies", ~60 frames), then times :meth:`Capture.iter_frames` (the
tracker's path: decoding overlaps the consumer) and :meth:`Capture.read_frame` (one frame at a
time) over several repeats and thread counts, and :meth:`CaptureWriter.write_frame`.

Run by hand (never in the tests)::

    python -m benchmarks.capture_io [--frames 60] [--repeats 5] [--threads 1,2,4] [--out DIR]

It prints a table and, with ``--out``, writes ``capture_io.json`` there. Figures are frames per
second of 8 silhouettes each, from the median over repeats, plus the process CPU time per frame
(all threads; independent of other load, so ``n_cores * 1000 / cpu_ms`` bounds the rate on an
idle machine); the CPU count, load average and thread settings (decode/encode threads per
capture; ``cv2.getNumThreads()``, which PNG I/O does not use) are part of the output.

Read times include the OS page cache (the files were just written), which is also the
tracker's situation for a capture read twice.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from benchmarks._report import write_json
from carve.calibration import Calibration
from carve.cameras import look_at
from carve.capture import CaptureWriter, open_capture


def synthetic_cameras(n_views: int = 8, width: int = 1024, height: int = 768):
    """A ring of cameras 4 m from the origin, 2.5 m up, looking at the body's middle."""
    cams = []
    for k in range(n_views):
        a = 2 * np.pi * k / n_views
        cams.append(look_at(f"cam{k}", eye=[4 * np.cos(a), 4 * np.sin(a), 2.5],
                            target=[0, 0, 1], focal=900.0, width=width, height=height))
    return tuple(cams)


def synthetic_frame(rng: np.random.Generator, n_views: int, height: int, width: int):
    """(n_views, H, W) bool: a few filled ellipses per view (a body-sized blob plus limbs)."""
    frame = np.zeros((n_views, height, width), np.uint8)
    for k in range(n_views):
        cx, cy = rng.integers(width // 3, 2 * width // 3), rng.integers(height // 3,
                                                                        2 * height // 3)
        cv2.ellipse(frame[k], (int(cx), int(cy)), (int(rng.integers(40, 80)),
                    int(rng.integers(150, 250))), 0.0, 0, 360, 255, -1)
        for _ in range(4):
            centre = (int(cx + rng.integers(-120, 120)), int(cy + rng.integers(-200, 200)))
            axes = (int(rng.integers(10, 30)), int(rng.integers(40, 120)))
            cv2.ellipse(frame[k], centre, axes, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    return frame > 127


def run(frames: int, repeats: int, thread_counts: list[int], seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    cams = synthetic_cameras()
    n_views, (width, height) = len(cams), cams[0].image_size
    masks = [synthetic_frame(rng, n_views, height, width) for _ in range(frames)]
    results: dict = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "opencv": cv2.__version__},
        "capture": {"n_views": n_views, "width": width, "height": height, "frames": frames,
                    "foreground_fraction": float(np.mean([m.mean() for m in masks]))},
        "repeats": repeats,
        "load_average_before": os.getloadavg(),
        "cv2_num_threads": cv2.getNumThreads(),
        "rows": [],
    }
    with tempfile.TemporaryDirectory(prefix="volpose-capture-io-") as tmp:
        out = Path(tmp) / "capture"
        for threads in thread_counts:
            times, cpu = [], []
            for _ in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                with CaptureWriter(out, Calibration(cams), threads=threads) as writer:
                    for i, m in enumerate(masks):
                        writer.write_frame(i, m)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            results["rows"].append(_row("write_frame", threads, frames, times, cpu))
        size = sum(f.stat().st_size for f in (out / "silhouettes").rglob("*.png"))
        results["capture"]["bytes_per_image"] = size / (frames * n_views)
        # Check the round trip once, so the timing is of correct reads.
        capture = open_capture(out)
        for i, frame in capture.iter_frames():
            if not np.array_equal(frame, masks[i]):
                raise AssertionError(f"frame {i} did not read back")
        for threads in thread_counts:
            capture = open_capture(out, threads=threads)
            for mode in ("iter_frames", "read_frame"):
                times, cpu = [], []
                for _ in range(repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    if mode == "iter_frames":
                        for _i, _frame in capture.iter_frames():
                            pass
                    else:
                        for i in range(capture.n_frames):
                            capture.read_frame(i)
                    times.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
                results["rows"].append(_row(mode, threads, frames, times, cpu))
    results["load_average_after"] = os.getloadavg()
    return results


def _row(op: str, threads: int, frames: int, times: list[float], cpu: list[float]) -> dict:
    median = statistics.median(times)
    return {"op": op, "threads": threads, "median_s": median, "min_s": min(times),
            "frames_per_s": frames / median, "ms_per_frame": 1e3 * median / frames,
            "cpu_ms_per_frame": 1e3 * statistics.median(cpu) / frames}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", default="1,2,4", help="comma-separated thread counts")
    parser.add_argument("--out", type=Path, default=None, help="folder for capture_io.json")
    args = parser.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    results = run(args.frames, args.repeats, threads)
    c = results["capture"]
    print(f"capture I/O: {c['frames']} frames x {c['n_views']} views {c['width']}x{c['height']}"
          f", foreground {c['foreground_fraction']:.1%}, {c['bytes_per_image'] / 1e3:.1f} kB "
          f"per PNG; {results['machine']['cpu_count']} CPUs, median of {results['repeats']}")
    load = [f"{a:.1f}" for a in results["load_average_before"] + results["load_average_after"]]
    print(f"load average before {'/'.join(load[:3])}, after {'/'.join(load[3:])} (other work on "
          "the machine slows wall-clock figures; CPU ms/frame is all threads' CPU time)")
    print(f"{'operation':<12} {'threads':>7} {'ms/frame':>9} {'frames/s':>9} {'CPU ms/frame':>13}")
    for r in results["rows"]:
        print(f"{r['op']:<12} {r['threads']:>7} {r['ms_per_frame']:>9.2f} "
              f"{r['frames_per_s']:>9.1f} {r['cpu_ms_per_frame']:>13.2f}")
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'capture_io.json', results)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
