"""Descriptor speed: the cylindrical descriptor plus 32 azimuth rotations per frame.

Volumes: the body-like analytic scene of ``benchmarks/carving.py``, carved at 2 cm by
:func:`carve.hull.carve_batch` (8 views, 1024 x 768). Per frame, medians over frames x repeats:

- ``describe``: :func:`descriptor.describe` from the ``VoxelGrid`` (surface extraction in numpy
  from the occupied voxels' indices, azimuth keys jitted, keys sorted and counted in numpy);
- ``rotate32``: :func:`descriptor.rotate` for 32 azimuths (re-binning the stored per-voxel
  azimuths, vmapped);
- ``describe+rotate32``: both (the per-frame cost the tracker pays);
- ``scratch32``: recomputing from scratch for each rotation (turn the offsets, ``atan2`` and bin
  again; jitted and vmapped too, so the comparison is of the method, not of Python);
- ``naive32``: 32 calls of ``describe`` on physically rotated points (what one writes first).

Run from the repository root::

    .venv/bin/python -m benchmarks.descriptor [--frames 8] [--repeats 20] [--out DIR]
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


def run(n_frames: int = 8, repeats: int = 20, n_psi: int = 32, voxel: float = 0.02):
    import jax
    import jax.numpy as jnp

    from benchmarks.carving import scenes
    from carve.grid import surface_voxels
    from carve.hull import build_tables, carve_batch
    from descriptor import DescriptorParams, describe, rotate
    from descriptor import _kernels as dk
    from descriptor.cylindrical import _from_grid, _pad
    from tests.reference.carve_ref import camera_ring

    machine = machine_info()  # load average before the run
    cams = camera_ring(8)
    tables = build_tables(cams, voxel=voxel)
    grids = carve_batch(scenes(cams, n_frames), tables)
    params = DescriptorParams()
    psis = np.linspace(0, 2 * np.pi, n_psi, endpoint=False)
    t = time.perf_counter()
    d0 = describe(grids[0], params)
    rotate(d0, psis)
    compile_s = time.perf_counter() - t
    rows = {k: [] for k in ("describe", "rotate32", "describe+rotate32", "scratch32", "naive32")}
    n_surface = []
    for grid in grids:
        d = describe(grid, params)
        n_surface.append(d.n_surface)
        rows["describe"].append(_median_ms(lambda g=grid: describe(g, params), repeats))
        rows["rotate32"].append(_median_ms(lambda d=d: rotate(d, psis), repeats))
        rows["describe+rotate32"].append(
            _median_ms(lambda g=grid: rotate(describe(g, params), psis), repeats))
        dx, dy, base, _ = _from_grid(grid, params)
        cap = params.capacity
        args = (jnp.asarray(_pad(dx, cap, np.float32)), jnp.asarray(_pad(dy, cap, np.float32)),
                jnp.asarray(_pad(base, cap, np.int32)), jnp.asarray(np.arange(cap) < len(base)))
        bins = dict(nz=params.nz, na=params.na, nr=params.nr)
        jpsis = jnp.asarray(psis, jnp.float32)
        jax.block_until_ready(dk.histograms_from_scratch(*args, jpsis, **bins))
        rows["scratch32"].append(_median_ms(
            lambda a=args, j=jpsis, b=bins: jax.block_until_ready(
                dk.histograms_from_scratch(*a, j, **b)), repeats))
        m = grid.grid_to_world
        pts = surface_voxels(grid) @ m[:3, :3].T + m[:3, 3]
        c = pts.mean(axis=0)

        def naive(p=pts, c=c):
            for psi in psis:
                cs, sn = np.cos(psi), np.sin(psi)
                rel = p[:, :2] - c[:2]
                turned = np.c_[c[:2] + rel @ np.array([[cs, sn], [-sn, cs]]), p[:, 2]]
                describe(turned, params)

        rows["naive32"].append(_median_ms(naive, max(2, repeats // 10)))
    med = {k: float(np.median(v)) for k, v in rows.items()}
    return {"suite": "descriptor", "machine": machine, "voxel_m": voxel, "n_frames": n_frames,
            "load_average_end": load_average(),
            "n_psi": n_psi, "repeats": repeats, "compile_s": compile_s,
            "surface_voxels_median": float(np.median(n_surface)), "median_ms_per_frame": med,
            "speedup_rotate_vs_scratch": med["scratch32"] / med["rotate32"],
            "speedup_vs_naive": med["naive32"] / med["describe+rotate32"]}


def table(r: dict) -> str:
    m = r["median_ms_per_frame"]
    lines = [f"descriptor 5x16x2 + {r['n_psi']} rotations, {r['voxel_m'] * 100:g} cm volumes, "
             f"median {r['surface_voxels_median']:.0f} surface voxels, "
             f"{r['machine']['cpu_count']} CPU cores, {r['machine']['jax_devices']}",
             f"{xla_threads(r['machine'])}; load average at start "
             f"{load_text(r['machine']['load_average_start'])}, at end "
             f"{load_text(r['load_average_end'])}",
             f"compile (first frame) {r['compile_s']:.2f} s; median ms per frame:"]
    for k, v in m.items():
        lines.append(f"  {k:<20} {v:9.3f} ms")
    lines.append(f"  re-binning vs scratch (32 rotations): {r['speedup_rotate_vs_scratch']:.1f}x;"
                 f" describe+rotate32 vs naive: {r['speedup_vs_naive']:.0f}x")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", type=Path, default=None, help="folder for descriptor.json")
    args = p.parse_args(argv)
    report = run(args.frames, args.repeats)
    print(table(report))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'descriptor.json', report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
