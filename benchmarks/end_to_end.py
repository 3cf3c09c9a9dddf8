"""End-to-end benchmark: silhouettes -> read, carve, describe, track (+ pose), frames per second.

Simulates a capture with :func:`studio.synth.synthesize` (8 cameras, 1024 x 768 by default, 60
frames of the shipped CMU 05_02 take; or ``--capture DIR``), trains a model on it with a small
budget (:func:`tracker.training.train`; or ``--model FILE``), and tracks it live-style with
:func:`tracker.tracking.track_capture`, one frame at a time: the median milliseconds of each
stage after the first frame, the end-to-end frames per second (sum of the stages per frame),
the compile time of the first frame (of a first, cold pass; the figures are from a second,
warm pass), and the process CPU time per frame of the warm pass (all threads; the machine is
shared, so wall time alone says little). ``read`` is what ``Capture.iter_frames`` costs the
loop: ``iter_frames`` decodes up to two frames ahead on a thread pool, so decoding overlaps
the other stages and ``read`` is mostly the wait for an already decoded frame (its CPU cost is
in the process CPU time). Carving is also timed by itself per frame
and in batches (:func:`carve.hull.carve_batch`), so that its share is stated plainly.

Both cores: JAX/XLA uses its default thread pool (all cores); the stages run one after another
per frame (no pipelining across frames).

Run by hand (never in the tests)::

    python -m benchmarks.end_to_end [--capture DIR] [--model FILE] [--frames 60]
                                    [--width 1024 --height 768] [--voxel 0.02] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks._report import write_json

TARGET_FPS = 100.0


def _machine() -> dict:
    import jax

    return {"cpu_count": os.cpu_count(), "cores_available": len(os.sched_getaffinity(0)),
            "platform": platform.platform(), "jax": jax.__version__,
            "device": str(jax.devices()[0]), "xla_flags": os.environ.get("XLA_FLAGS", "")}


def run(capture_dir: Path | None, model_path: Path | None, n_frames: int, width: int,
        height: int, voxel: float, iters: int, particles: int, seed: int, work: Path) -> dict:
    import numpy as np

    import mocap
    from carve.capture import open_capture
    from carve.hull import build_tables, carve, carve_batch
    from gpdm_jax.model import Model
    from studio.synth import synthesize
    from tracker.tracking import TrackingParams, VolumeTracker, track_capture
    from tracker.training import train

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    if capture_dir is None:
        capture_dir = work / "capture"
        synthesize(mocap.shipped("05_02.amc"), capture_dir, frames=(0, n_frames), seed=seed,
                   progress=False, width=width, height=height)
    synth_s = time.perf_counter() - t0
    cap = open_capture(capture_dir)
    t0 = time.perf_counter()
    if model_path is None:
        model = train([capture_dir], voxel=voxel, max_iters=iters, seed=seed, progress=False)
    else:
        model = Model.load(model_path)
    train_s = time.perf_counter() - t0
    tracker = VolumeTracker(model, TrackingParams(n_particles=particles))

    # The first pass compiles; the second, warm, is the one reported (its CPU time too).
    cold = track_capture(tracker, cap, seed=seed, progress=False)
    cpu0, t0 = time.process_time(), time.perf_counter()
    result = track_capture(tracker, cap, seed=seed, progress=False)
    wall = time.perf_counter() - t0
    cpu_per_frame = (time.process_time() - cpu0) / cap.n_frames

    # Carving alone: per frame (as track_capture does) and in batches of 8 frames.
    meta = model.metadata.get("descriptor", {})
    tables = build_tables(cap.cameras, voxel=float(meta.get("voxel", voxel)))
    sils = [cap.read_frame(i) for i in range(cap.n_frames)]
    carve(sils[0], tables)
    per_frame = []
    for s in sils:
        t1 = time.perf_counter()
        carve(s, tables)
        per_frame.append(time.perf_counter() - t1)
    batch = 8
    stack = np.stack(sils[: batch * max(1, len(sils) // batch)])
    carve_batch(stack[:batch], tables)
    batch_times = []
    for b in range(0, len(stack), batch):
        t1 = time.perf_counter()
        carve_batch(stack[b:b + batch], tables)
        batch_times.append((time.perf_counter() - t1) / batch)

    tm = result.timings
    est = result.estimates
    return {
        "machine": _machine(), "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "capture": {"path": str(capture_dir), "frames": cap.n_frames,
                    "cameras": len(cap.cameras),
                    "image": [int(cap.cameras[0].width), int(cap.cameras[0].height)],
                    "synthesize_s": synth_s},
        "model": {"source": str(model_path) if model_path else f"train(max_iters={iters})",
                  "train_s": train_s, "voxel": float(meta.get("voxel", voxel)),
                  "particles": particles},
        "stages_ms": {k: tm[f"{k}_ms"] for k in ("read", "carve", "describe", "track")},
        "stages_fps": {k: tm[f"{k}_fps"] for k in ("read", "carve", "describe", "track")},
        "end_to_end_fps": tm["end_to_end_fps"], "compile_s": cold.timings["compile_s"],
        "cold_pass_end_to_end_fps": cold.timings["end_to_end_fps"],
        "track_capture_wall_s": wall, "cpu_ms_per_frame": 1e3 * cpu_per_frame,
        "carve_alone_ms": 1e3 * statistics.median(per_frame[1:] or per_frame),
        "carve_batch8_ms_per_frame": 1e3 * statistics.median(batch_times),
        "frames_with_estimate": int(np.sum(est.has_estimate)),
        "target_fps": TARGET_FPS, "meets_target": tm["end_to_end_fps"] >= TARGET_FPS,
    }


def _table(r: dict) -> str:
    c, m = r["capture"], r["machine"]
    lines = [
        f"end to end: {c['frames']} frames, {c['cameras']} cameras {c['image'][0]}x"
        f"{c['image'][1]}, voxel {r['model']['voxel']} m, {r['model']['particles']} particles; "
        f"model {r['model']['source']}",
        f"machine: {m['cpu_count']} CPUs ({m['cores_available']} available), {m['device']}, "
        f"XLA_FLAGS={m['xla_flags'] or '(default: XLA multi-threaded, all cores)'}, load "
        f"average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}",
        "",
        f"{'stage':<12}{'median ms/frame':>17}{'frames/s':>11}",
    ]
    for k, ms in r["stages_ms"].items():
        lines.append(f"{k:<12}{ms:>17.2f}{r['stages_fps'][k]:>11.1f}")
    lines += [
        f"{'end to end':<12}{1e3 / r['end_to_end_fps']:>17.2f}{r['end_to_end_fps']:>11.1f}"
        f"   (target {r['target_fps']:.0f}: {'met' if r['meets_target'] else 'NOT met'})",
        "",
        f"compile (first frame, cold pass) {r['compile_s']:.2f} s; warm pass: process CPU "
        f"{r['cpu_ms_per_frame']:.1f} ms/frame; carving alone {r['carve_alone_ms']:.2f} "
        "ms/frame, in batches of 8 "
        f"{r['carve_batch8_ms_per_frame']:.2f} ms/frame; {r['frames_with_estimate']}/"
        f"{c['frames']} frames with an estimate",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.end_to_end",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--capture", type=Path, default=None, help="a capture folder (default: "
                    "simulate one)")
    ap.add_argument("--model", type=Path, default=None, help="a model file (default: train "
                    "on the capture)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--height", type=int, default=768)
    ap.add_argument("--voxel", type=float, default=0.02)
    ap.add_argument("--iters", type=int, default=40, help="training budget (without --model)")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="volpose-e2e-") as tmp:
        r = run(args.capture, args.model, args.frames, args.width, args.height, args.voxel,
                args.iters, args.particles, args.seed, Path(tmp))
    print(_table(r))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'end_to_end.json', r)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
