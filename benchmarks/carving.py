"""Carving speed: the jitted coarse-to-fine visual hull against the plain numpy reference.

8 views at 1024 x 768 in a ring (tests/reference/carve_ref.camera_ring), body-like analytic
scenes (a union of ellipsoids with swinging limbs), default box from the cameras. For each voxel
edge: table build time and memory, compile time (first call, apart), then medians over repeats
of the kernel alone on device-resident silhouettes (batch 1 and batch 8), of the whole
``carve_batch`` call from numpy (transfer + host scatter included), and of the plain numpy
reference (projects every voxel through every camera per frame, on a few frames only).

Run from the repository root::

    .venv/bin/python -m benchmarks.carving [--voxels 0.02,0.01] [--repeats 20] [--out DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks._context import load_average, load_text, machine_info, xla_threads
from benchmarks._report import write_json


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def scenes(cameras, n_frames: int) -> np.ndarray:
    """(n_frames, n_views, H, W) bool silhouettes of the analytic body in different poses."""
    from tests.reference.carve_ref import body_blobs, ellipsoid_silhouettes

    phases = np.linspace(0.0, 2 * np.pi, n_frames, endpoint=False)
    return np.stack([
        ellipsoid_silhouettes(cameras, body_blobs(p, position=(0.2 * np.cos(p), 0.1),
                                                  heading=p / 2))
        for p in phases
    ])


def run(voxels=(0.02, 0.01), repeats: int = 20, n_scenes: int = 4, ref_frames: int = 2):
    import jax

    from carve.hull import build_tables, carve_batch, carve_indices, device_silhouettes
    from tests.reference.carve_ref import camera_ring, carve_reference

    machine = machine_info()  # load average before the run
    cameras = camera_ring(8)
    t = time.perf_counter()
    sils = scenes(cameras, n_scenes)
    render_s = time.perf_counter() - t
    results = []
    for voxel in voxels:
        t = time.perf_counter()
        tables = build_tables(cameras, voxel=voxel)
        build_s = time.perf_counter() - t
        row = {"voxel_m": voxel, "grid": list(tables.spec.shape), "box": list(tables.spec.box),
               "levels": tables.n_levels, "caps": list(tables.caps),
               "table_mib": tables.nbytes / 2**20, "table_build_s": build_s}
        # Carve every scene once: a level whose capacity is too small for them grows here
        # (as it would on a capture's first frames), before anything is timed.
        carve_batch(sils, tables)
        row["caps_after_growth"] = list(tables.caps)
        k = tables.params.max_missing  # carve_indices is timed with the tables' own setting
        for batch in (1, 8):
            frames = sils[np.arange(batch) % n_scenes]
            x = device_silhouettes(frames)
            x.block_until_ready()
            t = time.perf_counter()
            jax.block_until_ready(carve_indices(x, tables, max_missing=k))
            row[f"compile_s_batch{batch}"] = time.perf_counter() - t
            _, overflow = carve_indices(x, tables, max_missing=k)
            assert not np.asarray(overflow).any(), "capacity overflow in the benchmark scene"
            row[f"kernel_ms_per_frame_batch{batch}"] = _median_ms(
                lambda x=x, t=tables, k=k: jax.block_until_ready(
                    carve_indices(x, t, max_missing=k)), repeats) / batch
            row[f"e2e_ms_per_frame_batch{batch}"] = _median_ms(
                lambda f=frames, t=tables: carve_batch(f, t), max(3, repeats // 4)) / batch
        occ = carve_batch(sils[:1], tables)[0].n_occupied
        ref_ms = []
        for f in range(ref_frames):
            t = time.perf_counter()
            ref = carve_reference(sils[f], cameras, tables.spec.box, voxel)
            ref_ms.append(1000.0 * (time.perf_counter() - t))
            if f == 0:
                row["reference_equal"] = bool(np.array_equal(
                    ref, carve_batch(sils[:1], tables)[0].occupancy))
        row["occupied_voxels_frame0"] = occ
        row["reference_ms_per_frame"] = float(np.median(ref_ms))
        row["speedup_kernel_vs_reference"] = (
            row["reference_ms_per_frame"] / row["kernel_ms_per_frame_batch8"])
        row["speedup_e2e_vs_reference"] = (
            row["reference_ms_per_frame"] / row["e2e_ms_per_frame_batch8"])
        results.append(row)
        del tables
    return {"suite": "carving", "machine": machine, "render_s": render_s,
            "repeats": repeats, "results": results, "load_average_end": load_average()}


def table(report: dict) -> str:
    m = report["machine"]
    lines = [f"carving, 8 views 1024x768, {m['jax_devices']}, {m['cpu_count']} CPU cores "
             f"(medians of {report['repeats']}); {xla_threads(m)}; numpy reference single "
             f"process, BLAS default; load average at start "
             f"{load_text(m['load_average_start'])}, at end "
             f"{load_text(report['load_average_end'])}",
             f"{'voxel':>6} {'grid':>14} {'tables':>9} {'build':>7} {'compile':>8} "
             f"{'kernel b1':>10} {'kernel b8':>10} {'e2e b8':>8} {'numpy ref':>10} "
             f"{'ratio':>7} {'exact':>6}"]
    for r in report["results"]:
        lines.append(
            f"{r['voxel_m'] * 100:>4g}cm {'x'.join(map(str, r['grid'])):>14} "
            f"{r['table_mib']:>6.0f}MiB {r['table_build_s']:>6.1f}s "
            f"{r['compile_s_batch1']:>7.2f}s {r['kernel_ms_per_frame_batch1']:>8.2f}ms "
            f"{r['kernel_ms_per_frame_batch8']:>8.2f}ms {r['e2e_ms_per_frame_batch8']:>6.2f}ms "
            f"{r['reference_ms_per_frame']:>8.0f}ms "
            f"{r['speedup_kernel_vs_reference']:>6.0f}x {str(r['reference_equal']):>6}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--voxels", default="0.02,0.01", help="voxel edges (m), comma separated")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--scenes", type=int, default=4, help="distinct rendered frames")
    p.add_argument("--ref-frames", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="folder for carving.json")
    args = p.parse_args(argv)
    report = run(tuple(float(v) for v in args.voxels.split(",")), args.repeats, args.scenes,
                 args.ref_frames)
    print(table(report))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'carving.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
