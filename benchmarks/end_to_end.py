"""End-to-end benchmark: silhouettes -> carve, describe, track (+ pose), frames per second.

Simulates a capture with :func:`studio.synth.synthesize` (8 cameras, 1024 x 768 by default, 60
frames of the shipped CMU 05_02 take; or ``--capture DIR``), trains a model on it with a small
budget (:func:`tracker.training.train`; or ``--model FILE``), and tracks it live-style with
:func:`tracker.live.track_capture`, one frame at a time, from two sources:

- **memory** ("from silhouettes", the live-studio path: each camera's segmentation hands over
  its mask): every frame is decoded first, then the loop carves, describes and tracks;
- **disk**: the capture's PNG files, decoded inside the loop (``Capture.iter_frames`` decodes
  up to two frames ahead on a thread pool, so decoding overlaps the other stages).

For each source, back to back on the same warm programs: the stages one after another
(``pipeline=False``) and pipelined (``pipeline=True``: frame t + 1 is carved on a second thread
while frame t is described and tracked). The headline figure is the **wall-clock throughput**
of the warm loop (frames after the first / wall seconds); the per-stage medians (ms per call,
measured in the thread that runs the stage, so they include waiting for the other thread's
share of the cores) and the old "end to end" figure, 1 / median of the summed stage times, are
printed beside it, with the process CPU time per frame (all threads) and the load average (the
machine is shared: wall time says little without them). The first pass compiles (its time is
reported apart). Carving is also timed by itself per frame and in batches
(:func:`carve.hull.carve_batch`), and decoding by itself (``Capture.read_frame``).

Threads: one XLA thread per kernel (``tracker.runtime.configure_cpu``, as the ``volpose``
command runs; ``--xla-threads`` keeps XLA's own thread pools); the two cores are used by the
pipeline's two threads (and, from disk, by the decoding pool).

Run by hand (never in the tests)::

    python -m benchmarks.end_to_end [--capture DIR] [--model FILE] [--frames 60]
                                    [--width 1024 --height 768] [--voxel 0.02] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks._context import machine_info
from benchmarks._report import write_json

TARGET_FPS = 100.0


class InMemoryCapture:
    """A capture's frames decoded up front: the ``iter_frames`` source of a live studio whose
    masks arrive in memory (what :func:`tracker.live.track_capture` reads from)."""

    def __init__(self, capture) -> None:
        self.cameras = capture.cameras
        self.n_frames = capture.n_frames
        self.frames = [capture.read_frame(i) for i in range(capture.n_frames)]

    def iter_frames(self):
        yield from enumerate(self.frames)


def _pass(tracker, source, seed: int, pipeline: bool) -> dict:
    from tracker.live import track_capture

    load = os.getloadavg()[0]
    # The live path: one pass with no look-ahead (no second pass settling the sides).
    t = track_capture(tracker, source, seed=seed, progress=False, pipeline=pipeline,
                      settle=False).timings
    return {"pipeline": pipeline, "wall_fps": t["wall_fps"], "wall_s": t["wall_s"],
            "cpu_ms_per_frame": t["cpu_ms_per_frame"],
            "stages_ms": {k: t[f"{k}_ms"] for k in ("read", "carve", "describe", "track")},
            "stage_sum_fps": t["end_to_end_fps"], "load_average": [load, os.getloadavg()[0]]}


def run(capture_dir: Path | None, model_path: Path | None, n_frames: int, width: int,
        height: int, voxel: float, iters: int, particles: int, seed: int, repeats: int,
        work: Path) -> dict:
    import numpy as np

    import mocap
    from carve.capture import open_capture
    from carve.hull import CarvingParams, build_tables, carve, carve_batch
    from gpdm_jax.model import Model
    from studio.synth import synthesize
    from tracker.live import track_capture
    from tracker.params import TrainingParams
    from tracker.settings import settings_of
    from tracker.tracking import TrackingParams, VolumeTracker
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
        model = train([capture_dir], TrainingParams(evaluations=iters, seed=seed),
                      carving=CarvingParams(voxel=voxel), progress=False)
    else:
        model = Model.load(model_path)
    train_s = time.perf_counter() - t0
    tracker = VolumeTracker(model, TrackingParams(n_particles=particles))

    # Decoding alone (process CPU and wall per frame), then every frame held in memory.
    cpu0, t0 = time.process_time(), time.perf_counter()
    memory = InMemoryCapture(cap)
    decode = {"wall_ms": 1e3 * (time.perf_counter() - t0) / cap.n_frames,
              "cpu_ms": 1e3 * (time.process_time() - cpu0) / cap.n_frames}

    # The first pass compiles; the warm passes are the ones reported, sequential and pipelined
    # back to back for each source (repeated; the best wall rate of each is the headline, the
    # machine being shared, and every pass is kept in the JSON).
    cold = track_capture(tracker, memory, seed=seed, progress=False, pipeline=False,
                         settle=False)
    passes: dict[str, list[dict]] = {}
    for _ in range(repeats):
        for name, source in (("memory", memory), ("disk", cap)):
            for pipeline in (False, True):
                key = f"{name}_{'pipelined' if pipeline else 'sequential'}"
                passes.setdefault(key, []).append(_pass(tracker, source, seed, pipeline))
    best = {k: max(v, key=lambda p: p["wall_fps"]) for k, v in passes.items()}

    # Carving alone: per frame (as track_capture does) and in batches of 8 frames.
    carving = settings_of(model).carving
    tables = build_tables(cap.cameras, params=carving)
    sils = memory.frames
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

    headline = best["memory_pipelined"]["wall_fps"]
    return {
        "machine": machine_info(), "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "capture": {"path": str(capture_dir), "frames": cap.n_frames,
                    "cameras": len(cap.cameras),
                    "image": [int(cap.cameras[0].width), int(cap.cameras[0].height)],
                    "synthesize_s": synth_s},
        "model": {"source": str(model_path) if model_path else f"train(evaluations={iters})",
                  "train_s": train_s, "voxel": carving.voxel,
                  "particles": particles},
        "passes": passes, "best": best, "decode_ms_per_frame": decode,
        "compile_s": cold.timings["compile_s"],
        "carve_alone_ms": 1e3 * statistics.median(per_frame[1:] or per_frame),
        "carve_batch8_ms_per_frame": 1e3 * statistics.median(batch_times),
        "carve_caps": list(tables.caps),
        "frames_with_estimate": int(np.sum(cold.estimates.has_estimate)),
        "target_fps": TARGET_FPS, "wall_fps_from_silhouettes": headline,
        "meets_target": headline >= TARGET_FPS,
    }


def _table(r: dict) -> str:
    c, m = r["capture"], r["machine"]
    lines = [
        f"end to end: {c['frames']} frames, {c['cameras']} cameras {c['image'][0]}x"
        f"{c['image'][1]}, voxel {r['model']['voxel']} m, {r['model']['particles']} particles; "
        f"model {r['model']['source']}",
        f"machine: {m['cpu_count']} CPUs ({m['cores_available']} available), {m['device']}, "
        f"XLA_FLAGS={m['xla_flags'] or '(default: XLA multi-threaded, all cores)'}, "
        f"{'asynchronous' if m['async_dispatch'] else 'synchronous'} dispatch, load "
        f"average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}",
        "",
        "warm passes (best of the repeats by wall rate; stage medians in ms per frame)",
        f"{'source':<8}{'mode':<12}{'wall fps':>9}{'CPU ms/fr':>10}{'read':>7}{'carve':>7}"
        f"{'descr':>7}{'track':>7}{'sum-fps':>8}{'load':>12}",
    ]
    for key, p in r["best"].items():
        source, mode = key.split("_")
        st = p["stages_ms"]
        lines.append(
            f"{source:<8}{mode:<12}{p['wall_fps']:>9.1f}{p['cpu_ms_per_frame']:>10.1f}"
            f"{st['read']:>7.2f}{st['carve']:>7.2f}{st['describe']:>7.2f}{st['track']:>7.2f}"
            f"{p['stage_sum_fps']:>8.1f}{p['load_average'][0]:>6.2f}->"
            f"{p['load_average'][1]:.2f}")
    d = r["decode_ms_per_frame"]
    lines += [
        "",
        f"from silhouettes (memory, pipelined): {r['wall_fps_from_silhouettes']:.1f} frames/s "
        f"wall (target {r['target_fps']:.0f}: {'met' if r['meets_target'] else 'NOT met'})",
        f"decoding the {c['cameras']} PNGs of a frame alone: {d['cpu_ms']:.1f} ms CPU, "
        f"{d['wall_ms']:.1f} ms wall on the decoding pool (from disk, at most "
        f"{m['cores_available'] * 1e3 / d['cpu_ms']:.0f} frames/s on "
        f"{m['cores_available']} core(s) for decoding alone)",
        f"compile (first frame, cold pass) {r['compile_s']:.2f} s; carving alone "
        f"{r['carve_alone_ms']:.2f} ms/frame, in batches of 8 "
        f"{r['carve_batch8_ms_per_frame']:.2f} ms/frame (capacities {r['carve_caps']}); "
        f"{r['frames_with_estimate']}/{c['frames']} frames with an estimate",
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
    ap.add_argument("--repeats", type=int, default=2, help="warm passes of each source and mode")
    ap.add_argument("--xla-threads", action="store_true",
                    help="keep XLA's multi-threaded kernels (default: one thread per kernel, "
                    "as the volpose command runs)")
    ap.add_argument("--async-dispatch", action="store_true",
                    help="keep JAX's asynchronous CPU dispatch (default: synchronous, as the "
                    "volpose command runs; tracker/runtime.py)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    from tracker.runtime import configure_cpu

    configure_cpu(single_thread=not args.xla_threads, async_dispatch=args.async_dispatch)
    with tempfile.TemporaryDirectory(prefix="volpose-e2e-") as tmp:
        r = run(args.capture, args.model, args.frames, args.width, args.height, args.voxel,
                args.iters, args.particles, args.seed, max(1, args.repeats), Path(tmp))
    print(_table(r))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'end_to_end.json', r)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
