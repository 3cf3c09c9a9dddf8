"""Studio render benchmark: simulated frames per second (8 views at 1024 x 768).

Drives the body with the shipped CMU take 05_02 (resampled to 30 fps), places the 8-camera ring as
``volpose synth`` does, and times the simulator's stages over the frames:

- ``solids``: building the dressed body's vertex clouds (:func:`studio.dressed_solids`),
- ``render``: :func:`studio.render_silhouettes` (projection through every camera, hulls, exact
  scan conversion) -- the figure the target "at least 30 frames/s" is about,
- ``frame``: both, i.e. everything before the PNGs are written,

for each clothing, batch size (frames per call; ``volpose synth`` uses 8) and worker-thread count.
Each figure is the median over batches and repeats of the wall time per frame, plus the process
CPU time per frame (all threads; unaffected by other load on the machine). The first batch is a
warm-up and is not timed. With ``--synth`` it also times one end-to-end ``synthesize`` (PNG
writing included).

Run by hand (never in the tests)::

    python -m benchmarks.studio_render [--frames 64] [--repeats 3] [--batch 1,8]
        [--threads 1,2] [--clothing tight,skirt,kimono] [--synth] [--out DIR]

It prints a table and, with ``--out``, writes ``studio_render.json`` there, with the CPU count,
load average and thread settings.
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

import mocap
from benchmarks._report import write_json
from studio.body import get_subject
from studio.clothing import dressed_solids
from studio.render import render_silhouettes
from studio.synth import CAPTURE_FPS, place_ring, synthesize

TAKE = "05_02.amc"


def _kinematics(frames: int):
    motion = mocap.resample(mocap.read_motion(mocap.shipped(TAKE)), CAPTURE_FPS)
    return mocap.forward_kinematics(motion.slice(0, frames))


def run(frames: int, repeats: int, batches: list[int], thread_counts: list[int],
        clothings: list[str], synth: bool) -> dict:
    kin = _kinematics(frames)
    results: dict = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "opencv": cv2.__version__},
        "motion": {"take": TAKE, "frames": kin.n_frames, "fps": CAPTURE_FPS},
        "repeats": repeats,
        "load_average_before": os.getloadavg(),
        "cv2_num_threads": cv2.getNumThreads(),
        "rows": [],
    }
    for clothing in clothings:
        cams = place_ring(kin.names, kin.positions, subject=get_subject("average"),
                          clothing=clothing)
        results.setdefault("views", {"n_views": len(cams), "width": cams[0].width,
                                     "height": cams[0].height})
        for batch in batches:
            for threads in thread_counts:
                wall = {"solids": [], "render": [], "frame": []}
                cpu = {"solids": [], "render": [], "frame": []}
                foreground = []
                starts = list(range(0, kin.n_frames - batch + 1, batch))
                for rep in range(repeats):
                    for k, s in enumerate(starts):
                        t0, c0 = time.perf_counter(), time.process_time()
                        solids = dressed_solids(kin.names, kin.positions[s:s + batch],
                                                subject="average", clothing=clothing)
                        t1, c1 = time.perf_counter(), time.process_time()
                        masks = render_silhouettes(cams, solids, threads=threads)
                        t2, c2 = time.perf_counter(), time.process_time()
                        if rep == 0 and k == 0:
                            continue  # warm-up
                        for key, dt, dc in (("solids", t1 - t0, c1 - c0),
                                            ("render", t2 - t1, c2 - c1),
                                            ("frame", t2 - t0, c2 - c0)):
                            wall[key].append(dt / batch)
                            cpu[key].append(dc / batch)
                        if rep == 0:
                            foreground.append(float(masks.mean()))
                for key in wall:
                    ms = 1e3 * statistics.median(wall[key])
                    results["rows"].append({
                        "stage": key, "clothing": clothing, "batch": batch, "threads": threads,
                        "ms_per_frame": ms, "frames_per_s": 1e3 / ms,
                        "cpu_ms_per_frame": 1e3 * statistics.median(cpu[key]),
                        "samples": len(wall[key]),
                        "foreground_fraction": float(np.mean(foreground)),
                    })
    if synth:
        with tempfile.TemporaryDirectory(prefix="volpose-studio-") as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            summary = synthesize(mocap.shipped(TAKE), Path(tmp) / "capture",
                                 frames=(0, kin.n_frames), progress=False)
            wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        results["synth"] = {"frames": summary.n_frames, "seconds": wall_s,
                            "frames_per_s": summary.n_frames / wall_s,
                            "cpu_ms_per_frame": 1e3 * cpu_s / summary.n_frames,
                            "note": "whole call: AMC read, ring fit, render, PNG writing"}
    results["load_average_after"] = os.getloadavg()
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", default="1,8", help="comma-separated frames per call")
    parser.add_argument("--threads", default="1,2", help="comma-separated worker threads")
    parser.add_argument("--clothing", default="tight,skirt,kimono")
    parser.add_argument("--synth", action="store_true", help="also time one synthesize()")
    parser.add_argument("--out", type=Path, default=None, help="folder for studio_render.json")
    args = parser.parse_args(argv)
    results = run(args.frames, args.repeats, [int(b) for b in args.batch.split(",")],
                  [int(t) for t in args.threads.split(",")], args.clothing.split(","),
                  args.synth)
    v, m = results["views"], results["machine"]
    print(f"studio render: {results['motion']['frames']} frames of {TAKE} x {v['n_views']} views "
          f"{v['width']}x{v['height']}; {m['cpu_count']} CPUs, median over batches x "
          f"{results['repeats']} repeats; cv2 threads {results['cv2_num_threads']}")
    load = [f"{a:.1f}" for a in results["load_average_before"] + results["load_average_after"]]
    print(f"load average before {'/'.join(load[:3])}, after {'/'.join(load[3:])} (other work on "
          "the machine slows wall-clock figures; CPU ms/frame is all threads' CPU time)")
    print(f"{'stage':<7} {'clothing':<8} {'batch':>5} {'threads':>7} {'ms/frame':>9} "
          f"{'frames/s':>9} {'CPU ms/frame':>13}")
    for r in results["rows"]:
        print(f"{r['stage']:<7} {r['clothing']:<8} {r['batch']:>5} {r['threads']:>7} "
              f"{r['ms_per_frame']:>9.2f} {r['frames_per_s']:>9.1f} "
              f"{r['cpu_ms_per_frame']:>13.2f}")
    if "synth" in results:
        s = results["synth"]
        print(f"synthesize end to end: {s['frames']} frames in {s['seconds']:.2f} s = "
              f"{s['frames_per_s']:.1f} frames/s ({s['cpu_ms_per_frame']:.1f} CPU ms/frame; "
              f"{s['note']})")
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'studio_render.json', results)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
