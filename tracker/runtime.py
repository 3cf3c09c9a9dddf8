"""How JAX runs volpose's small per-frame programs on a CPU: threads and dispatch.

volpose's hot paths are many small programs (one tracking step, one carve, one describe per
frame), where the cost of starting a program matters more than its arithmetic. Two settings
decide it, and :func:`configure_cpu` applies volpose's choice for both (the ``volpose``
command does so before anything else; from Python, call it before the first JAX computation):

- **one thread per kernel** (``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false``,
  ``OPENBLAS_NUM_THREADS=1``). Measured on the 2-core machine: the GPDM fit took 227 s with
  the thread pools against 12 s single-threaded under load (per objective evaluation, median
  84 against 34 ms), and 2 cm carving 5.2 against 3.3 ms (benchmarks/gpdm.py,
  benchmarks/carving.py). Read once, when JAX starts: only before ``import jax``. It is not
  a single thread overall: XLA:CPU still runs each program on its intra-op pool (threads
  named ``tf_XLAEigen``, one per schedulable core, sized when jaxlib loads) and splits its
  YNNPACK matrix products over it, so a GPDM fit's CPU time exceeds its wall time (about
  1.8x at budget 300). No XLA flag tried shrinks that pool (``xla_cpu_use_xnnpack``,
  ``xla_cpu_experimental_ynn_fusion_type``, ``xla_cpu_enable_concurrency_optimized_scheduler``);
  only the process's CPU affinity at import does.
- **synchronous dispatch** (``jax_cpu_enable_async_dispatch = False``). By default XLA:CPU
  hands each program above a small cost to a worker thread and the caller waits for it; on
  the 2-core machine that hand-over alone cost 0.3-0.6 ms per call (a sum of 70,000 floats:
  0.40 ms asynchronous, 0.03 ms inline; the seed-shaped tracking step 2.06 against 1.15 ms;
  jax 0.10.2, load average under 1, timing scripts not shipped; ``python -m
  benchmarks.tracking --async-dispatch`` runs the shipped benchmark the old way). Read when
  JAX creates its CPU client (the first computation).

With the single thread go two more flags:

- ``--xla_cpu_copy_insertion_use_region_analysis=true``: XLA then proves more of the buffers
  a ``while`` loop (a ``lax.scan`` over frames, a binary search, a threefry loop) carries from
  one iteration to the next free to update in place, so it inserts fewer copies. volpose's
  batch tracking step ran 443 -> 388 kernels per frame (the optimised program of
  ``VolumeTracker.run_batch``, 125 -> 93 copies), and the scans of the seed's and volpose's
  trackers 7-12% faster (two alternating processes each, load about 1).
- ``--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=100000``
  (:data:`SMALL_LOOP_XLA_FLAG`): XLA:CPU compiles a ``while`` loop free of library calls (no
  matrix product handed to a library, no sort, no scatter) into one kernel when its estimated
  memory traffic is under the threshold (bytes), instead of running the body's kernels one
  by one per iteration. Without it the rotation's binary searches (14 iterations of about 8
  kernels each) and the threefry loops of the random draws ran as loops of kernels. With it
  the live tracking step ran 238 kernels per frame instead of 365 (profiles of
  ``VolumeTracker.step``, 200 particles, 16 candidates, one process each, scripts not
  shipped; the 365 before the step had its own program, which changed the count little: 170
  against 168 at ``1000000000``): the 161-boundary
  search and every threefry loop are single kernels; the searches' share fell from about 214
  to 144 us per frame and the random draws' from 64 to 18. A larger threshold also takes in
  the 2560-threshold search (170 kernels at ``1000000000``), but then the batched programs'
  searches (6 sequences at once) ran slower as single kernels: ``VolumeTracker.run_batch``,
  6 x 300 frames, 2088-2228 frames/s at ``1000000000`` and 2498-2857 at ``1000000`` against
  2611-2859 without the option and 2877-2989 at ``100000`` (alternating processes).

One more setting is opt-in: **the cores** (``VOLPOSE_CPU_CORES=N`` or
``configure_cpu(cores=N)``): the process keeps to the first ``N`` of the CPUs it may use, set
before JAX starts, so XLA's pool has ``N`` threads on those cores. XLA:CPU hands a program's
kernels to its pool's threads even with synchronous dispatch (a profile of the tracking step
showed its kernels on two threads, switching about 3 times per frame), and on the 2-core VM a
hand-over between cores cost more than one on the same core. The live tracking step (200
particles, volpose's flags with the small-loop threshold then at ``1000000000``, timing scripts
not shipped) ran in 0.37-0.76 ms per frame on one core against 0.59-1.37 ms on both, over 6
alternating pairs of processes (medians of the processes' medians 0.59 and 0.91 ms), and,
before this release's other changes, in one process whose threads all moved between the
settings every 300 frames, 1.02-1.05 against 1.36-1.43 ms under load. One core suits a live
tracker fed descriptors (``python -m benchmarks.tracking --single-thread`` measures it);
``volpose track`` (carving on a second thread, PNG decoding on a pool;
``benchmarks.end_to_end`` at this release's threshold: 208 against 255 frames/s from
silhouettes in memory, pipelined, and 49 against 87 from disk), training and batch work use
every core, so it is not the default. It also compiles more slowly (the tracking benchmark's
default step: 6.2-8.6 against 3.9-4.8 s). With this release's threshold the benchmark's default
step ran at 2567 frames/s on one core and 1460 on both, in consecutive runs.

Both can be overridden: a user's own ``XLA_FLAGS`` / ``OPENBLAS_NUM_THREADS`` are kept, and
``VOLPOSE_ASYNC_DISPATCH=1`` keeps JAX's asynchronous dispatch.

A further opt-in setting keeps compiled programs between runs: ``VOLPOSE_CACHE_DIR=DIR`` (or
``configure_cpu(cache_dir=DIR)``) turns on JAX's persistent compilation cache in ``DIR`` for
programs that took at least :data:`CACHE_MIN_COMPILE_S` to compile. Every ``volpose`` run
compiles the same tracking step, re-initialisation and GPDM solver again. Measured on the
2-core machine, ``volpose track`` of a 60-frame capture (8 cameras 1024 x 768): compile 8.7 s
and 17.8 s wall on the first run with the cache, 3.0 s and 12.4 s on the second (8.6 s and
17.3 s without a cache); a GPDM fit (N = 350, D = 160, 50 iterations) compiled in 0.79 s
instead of 1.88 s. Off by default: the cache grows in a folder the user chose.
"""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

__all__ = ["configure_cpu", "settings", "restrict_cores", "SINGLE_THREAD_XLA_FLAG",
           "COPY_XLA_FLAG", "SMALL_LOOP_XLA_FLAG", "DEFAULT_XLA_FLAGS", "CACHE_MIN_COMPILE_S"]

#: The XLA flag that makes each CPU kernel run on the calling thread.
SINGLE_THREAD_XLA_FLAG = "--xla_cpu_multi_thread_eigen=false"
#: The XLA flag that lets loops update their carried buffers in place more often.
COPY_XLA_FLAG = "--xla_cpu_copy_insertion_use_region_analysis=true"
#: The XLA:CPU backend option that compiles small loops (binary searches, threefry) into one
#: kernel each.
SMALL_LOOP_XLA_FLAG = ("--xla_backend_extra_options="
                       "xla_cpu_small_while_loop_byte_threshold=100000")
#: ``XLA_FLAGS`` unless the user set it: all three of the above.
DEFAULT_XLA_FLAGS = f"{SINGLE_THREAD_XLA_FLAG} {COPY_XLA_FLAG} {SMALL_LOOP_XLA_FLAG}"
#: Programs that compile faster than this (seconds) are not written to the persistent cache.
CACHE_MIN_COMPILE_S = 1.0


def restrict_cores(n: int) -> list[int]:
    """Keep the calling thread, and every thread it starts later, to the first ``n`` CPUs it
    may use now; return them. Before JAX starts, that includes XLA's thread pool.

    Raises ValueError if ``n`` is not between 1 and the CPUs available, or if the platform
    cannot set a thread's CPU affinity.
    """
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError(f"{platform.system()} cannot keep a process to some cores "
                         "(no sched_setaffinity); unset VOLPOSE_CPU_CORES")
    allowed = sorted(os.sched_getaffinity(0))
    if not 1 <= n <= len(allowed):
        raise ValueError(f"cannot keep to {n} cores: {len(allowed)} are available "
                         f"(CPUs {allowed}); set VOLPOSE_CPU_CORES between 1 and {len(allowed)}")
    os.sched_setaffinity(0, allowed[:n])
    return allowed[:n]


def configure_cpu(*, single_thread: bool = True, async_dispatch: bool | None = None,
                  cache_dir: str | os.PathLike | None = None,
                  cores: int | None = None) -> dict[str, Any]:
    """Apply volpose's CPU settings where it is still possible; return :func:`settings`.

    Parameters
    ----------
    single_thread : bool
        Default ``XLA_FLAGS`` to :data:`DEFAULT_XLA_FLAGS` and ``OPENBLAS_NUM_THREADS`` to one
        thread (only if JAX is not imported yet, and never over a value the user set).
    async_dispatch : bool, optional
        JAX's asynchronous CPU dispatch; ``None`` (default): off, unless the environment says
        ``VOLPOSE_ASYNC_DISPATCH=1``. Has no effect once JAX has run a computation.
    cache_dir : path, optional
        Keep compiled programs in this folder (JAX's persistent compilation cache); ``None``
        (default): the folder ``VOLPOSE_CACHE_DIR`` names, if it is set and not empty, else
        no cache.
    cores : int, optional
        Keep the process to this many cores (:func:`restrict_cores`); ``None`` (default): the
        number ``VOLPOSE_CPU_CORES`` gives, if it is set and not empty, else every core. Only
        before ``import jax`` (later XLA's pool already has its threads and size).
    """
    if cores is None:
        env = os.environ.get("VOLPOSE_CPU_CORES", "").strip()
        if env:
            try:
                cores = int(env)
            except ValueError:
                raise ValueError(f"VOLPOSE_CPU_CORES={env!r} is not a whole number of cores; "
                                 "set it to e.g. 1, or unset it") from None
    if cores is not None and "jax" not in sys.modules:
        restrict_cores(cores)
    if single_thread and "jax" not in sys.modules:
        os.environ.setdefault("XLA_FLAGS", DEFAULT_XLA_FLAGS)
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if async_dispatch is None:
        async_dispatch = os.environ.get("VOLPOSE_ASYNC_DISPATCH", "0") not in ("", "0")
    import jax
    from jax._src import xla_bridge

    # The flag is read when the CPU client is made; changed later it would only misreport.
    if not xla_bridge.backends_are_initialized():
        jax.config.update("jax_cpu_enable_async_dispatch", bool(async_dispatch))
    if cache_dir is None:
        cache_dir = os.environ.get("VOLPOSE_CACHE_DIR") or None
    if cache_dir is not None:
        path = os.path.abspath(os.path.expanduser(os.fspath(cache_dir)))
        try:
            os.makedirs(path, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"compilation cache folder {path}: cannot create it ({exc}); "
                             "set VOLPOSE_CACHE_DIR to a writable folder, or unset it") from exc
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
    return settings()


def settings() -> dict[str, Any]:
    """Machine, device and the thread and dispatch settings in effect (for every report)."""
    import jax

    try:
        available = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on every platform
        available = os.cpu_count()
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover - not on every platform
        load = []
    threads = {k: os.environ[k] for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                           "OPENBLAS_NUM_THREADS", "XLA_FLAGS",
                                           "VOLPOSE_CPU_CORES")
               if k in os.environ}
    return {
        "node": platform.node(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cores": os.cpu_count(),
        "cores_available": available,
        "jax_version": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "thread_env": threads,
        "async_dispatch": bool(jax.config.values["jax_cpu_enable_async_dispatch"]),
        "compilation_cache": jax.config.values.get("jax_compilation_cache_dir") or None,
        "x64": bool(jax.config.jax_enable_x64),
        "load_average_start": load,
    }


def describe(s: dict[str, Any] | None = None) -> str:
    """One line for a report: cores, device, XLA flags, dispatch, load."""
    s = settings() if s is None else s
    return (f"{s['cores']} cores ({s['cores_available']} available), {s['jax_backend']} "
            f"({', '.join(s['jax_devices'])}), jax {s['jax_version']}, XLA_FLAGS="
            f"{s['xla_flags'] or '(default: multi-threaded)'}, dispatch "
            f"{'asynchronous' if s['async_dispatch'] else 'synchronous'}, load average "
            f"{s['load_average_start']}")
