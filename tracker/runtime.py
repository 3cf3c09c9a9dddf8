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

With the single thread goes a third flag, ``--xla_cpu_copy_insertion_use_region_analysis=true``:
XLA then proves more of the buffers a ``while`` loop (a ``lax.scan`` over frames, a binary
search, a threefry loop) carries from one iteration to the next free to update in place, so it
inserts fewer copies. volpose's batch tracking step ran 443 -> 388 kernels per frame (the
optimised program of ``VolumeTracker.run_batch``, 125 -> 93 copies), and the scans of the
seed's and volpose's trackers 7-12% faster (two alternating processes each, load about 1).

Both can be overridden: a user's own ``XLA_FLAGS`` / ``OPENBLAS_NUM_THREADS`` are kept, and
``VOLPOSE_ASYNC_DISPATCH=1`` keeps JAX's asynchronous dispatch.

A third, opt-in setting keeps compiled programs between runs: ``VOLPOSE_CACHE_DIR=DIR`` (or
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

__all__ = ["configure_cpu", "settings", "SINGLE_THREAD_XLA_FLAG", "COPY_XLA_FLAG",
           "DEFAULT_XLA_FLAGS", "CACHE_MIN_COMPILE_S"]

#: The XLA flag that makes each CPU kernel run on the calling thread.
SINGLE_THREAD_XLA_FLAG = "--xla_cpu_multi_thread_eigen=false"
#: The XLA flag that lets loops update their carried buffers in place more often.
COPY_XLA_FLAG = "--xla_cpu_copy_insertion_use_region_analysis=true"
#: ``XLA_FLAGS`` unless the user set it: both of the above.
DEFAULT_XLA_FLAGS = f"{SINGLE_THREAD_XLA_FLAG} {COPY_XLA_FLAG}"
#: Programs that compile faster than this (seconds) are not written to the persistent cache.
CACHE_MIN_COMPILE_S = 1.0


def configure_cpu(*, single_thread: bool = True, async_dispatch: bool | None = None,
                  cache_dir: str | os.PathLike | None = None) -> dict[str, Any]:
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
    """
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
                                           "OPENBLAS_NUM_THREADS", "XLA_FLAGS")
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
