"""How JAX runs volpose's small per-frame programs on a CPU: threads, dispatch and caching.

volpose's hot paths are many small programs (one tracking step, one carve, one describe per
frame), where starting a program and handing work between threads cost more than the
arithmetic. :func:`configure_cpu` applies volpose's settings (the ``volpose`` command does so
before anything else; from Python, call it before the first JAX computation). The measurements
behind each choice are in docs/results.md, "Measurements behind the design choices".

On by default (a user's own ``XLA_FLAGS`` / ``OPENBLAS_NUM_THREADS`` are kept):

- **One thread per kernel** (:data:`SINGLE_THREAD_XLA_FLAG`, ``OPENBLAS_NUM_THREADS=1``):
  Eigen's and OpenBLAS's thread pools cost more in hand-overs than they gain on programs this
  small. Read when JAX starts: only before ``import jax``. XLA:CPU still runs each program on
  its intra-op pool (one thread per schedulable core, sized when jaxlib loads) and splits its
  matrix products over it; no XLA flag shrinks that pool, only the process's CPU affinity at
  import does (the cores, below).
- **Synchronous dispatch** (``jax_cpu_enable_async_dispatch = False``): by default XLA:CPU
  hands each program above a small cost to a worker thread and the caller waits for it, a
  hand-over as long as a small program itself. Read when JAX creates its CPU client (the first
  computation); ``VOLPOSE_ASYNC_DISPATCH=1`` keeps JAX's asynchronous dispatch.
- **Fewer loop copies** (:data:`COPY_XLA_FLAG`): XLA proves more of the buffers a ``while``
  loop carries (a ``lax.scan`` over frames, a binary search, a threefry loop) free to update
  in place, so it inserts fewer copies.
- **Small loops as one kernel** (:data:`SMALL_LOOP_XLA_FLAG`): XLA:CPU compiles a ``while``
  loop free of library calls (no library matrix product, sort or scatter) into one kernel when
  its estimated memory traffic is under the threshold (bytes), instead of running the body's
  kernels one by one per iteration: the descriptor rotation's binary searches and the random
  draws' threefry loops become single kernels. A larger threshold would take in the batched
  programs' bigger searches too, which run slower as single kernels.

Opt-in:

- **The cores** (``VOLPOSE_CPU_CORES=N`` or ``configure_cpu(cores=N)``): the process keeps to
  the first ``N`` CPUs it may use, set before JAX starts, so XLA's pool has ``N`` threads on
  them. XLA:CPU hands a program's kernels between its pool's threads even with synchronous
  dispatch, and a hand-over between cores costs more than one on the same core, so one core
  suits a live tracker fed descriptors. ``volpose track`` (carving on a second thread, PNG
  decoding on a pool), training and batch work use every core, and one core also compiles
  more slowly, so it is not the default.
- **The compilation cache** (``VOLPOSE_CACHE_DIR=DIR`` or ``configure_cpu(cache_dir=DIR)``):
  JAX's persistent compilation cache in ``DIR`` for programs that took at least
  :data:`CACHE_MIN_COMPILE_S` to compile, so that the next run does not compile the tracking
  step, the re-initialisation and the GPDM solver again. Off by default: the cache grows in a
  folder the user chose.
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
