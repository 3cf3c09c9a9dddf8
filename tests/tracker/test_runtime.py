"""tracker.runtime: volpose's CPU settings, applied in a fresh interpreter (they are read
when JAX starts and when it makes its CPU client, so an in-process test could not see them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = """
import json, sys
from tracker.runtime import configure_cpu
s = configure_cpu()
import jax.numpy as jnp
from jax._src import xla_bridge
jnp.ones(3).sum().block_until_ready()
import os
# XLA's pool threads and every thread's CPUs, where the platform tells (Linux).
linux = os.path.isdir("/proc/self/task") and hasattr(os, "sched_getaffinity")
pool = [t for t in os.listdir("/proc/self/task")
        if open(f"/proc/self/task/{t}/comm").read().startswith("tf_XLAEigen")] if linux else []
print(json.dumps({"reported": s["async_dispatch"], "xla_flags": s["xla_flags"],
                  "openblas": s["thread_env"].get("OPENBLAS_NUM_THREADS"),
                  "in_effect": bool(xla_bridge._CPU_ENABLE_ASYNC_DISPATCH.value),
                  "cores": s["cores_available"],
                  "pool": [sorted(os.sched_getaffinity(int(t))) for t in pool],
                  "main": sorted(os.sched_getaffinity(0)) if linux else None}))
"""


def _run(**env) -> dict:
    base = {k: v for k, v in os.environ.items()
            if k not in ("XLA_FLAGS", "OPENBLAS_NUM_THREADS", "VOLPOSE_ASYNC_DISPATCH",
                         "VOLPOSE_CPU_CORES")}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env={**base, **env},
                         capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(("env", "want_async", "want_flags"), [
    ({}, False, "--xla_cpu_multi_thread_eigen=false "
                "--xla_cpu_copy_insertion_use_region_analysis=true "
                "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=100000"),
    ({"VOLPOSE_ASYNC_DISPATCH": "1", "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}, True,
     "--xla_cpu_enable_fast_math=false"),
])
def test_configure_cpu(env, want_async, want_flags):
    got = _run(**env)
    assert got["reported"] is want_async and got["in_effect"] is want_async
    assert got["xla_flags"] == want_flags  # a user's own flags are kept
    assert got["openblas"] == "1"
    if hasattr(os, "sched_getaffinity"):
        assert got["cores"] == len(os.sched_getaffinity(0))  # every core unless asked


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or not os.path.isdir("/proc/self/task"),
                    reason="needs Linux CPU affinity")
def test_cpu_cores_from_the_environment():
    """VOLPOSE_CPU_CORES=1 keeps the process to one core before JAX starts: the calling thread
    and XLA's pool threads (which it starts later) all run on the first available CPU, and
    settings() reports one core."""
    first = min(os.sched_getaffinity(0))
    got = _run(VOLPOSE_CPU_CORES="1")
    assert got["cores"] == 1 and got["main"] == [first]
    assert got["pool"] and all(p == [first] for p in got["pool"])


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs CPU affinity")
@pytest.mark.parametrize(("value", "words"), [("two", "whole number"), ("0", "between 1"),
                                              ("4096", "between 1")])
def test_cpu_cores_bad_values_name_the_variable(value, words, monkeypatch):
    """A bad VOLPOSE_CPU_CORES is refused with the variable's name and the fix, before
    anything is changed (JAX is imported in this process, so nothing would be applied)."""
    from tracker.runtime import configure_cpu, restrict_cores

    monkeypatch.setenv("VOLPOSE_CPU_CORES", value)
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    with pytest.raises(ValueError, match=words) as info:
        if value == "two":
            configure_cpu()
        else:
            restrict_cores(int(value))
    assert "VOLPOSE_CPU_CORES" in str(info.value)
    if before is not None:
        assert os.sched_getaffinity(0) == before


def test_configure_cpu_after_jax_started_changes_nothing():
    """Once JAX has its CPU client the dispatch setting is fixed: configure_cpu must not
    report a setting that is not in effect."""
    import jax
    import jax.numpy as jnp

    from tracker.runtime import configure_cpu

    jnp.ones(2).block_until_ready()
    before = jax.config.values["jax_cpu_enable_async_dispatch"]
    s = configure_cpu(async_dispatch=not before)
    assert s["async_dispatch"] is before


CACHE_SCRIPT = """
import json, os, sys
from tracker.runtime import configure_cpu
s = configure_cpu()
import jax, jax.numpy as jnp
# Cache every program in this test (the default threshold skips quick compiles).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((4, 4))).block_until_ready()
print(json.dumps({"reported": s["compilation_cache"],
                  "config": jax.config.values["jax_compilation_cache_dir"]}))
"""


def test_compilation_cache_from_the_environment(tmp_path):
    """VOLPOSE_CACHE_DIR turns on JAX's persistent cache there: a compiled program is written
    into the folder (created if missing) and settings() reports it; unset, there is none."""
    folder = tmp_path / "cache" / "jax"
    base = {k: v for k, v in os.environ.items() if k != "VOLPOSE_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", CACHE_SCRIPT],
                         env={**base, "VOLPOSE_CACHE_DIR": str(folder)},
                         capture_output=True, text=True, timeout=120, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["reported"] == got["config"] == str(folder)
    assert any(folder.iterdir()), "nothing was written to the compilation cache"
    out = subprocess.run([sys.executable, "-c", CACHE_SCRIPT], env=base,
                         capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1])["reported"] is None


def test_cli_names_an_unusable_cache_folder(tmp_path, capsys, monkeypatch):
    """A cache folder that cannot be made is a user's mistake: one line naming it and the
    fix, exit code 2 (and nothing is switched on)."""
    from tracker.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("VOLPOSE_CACHE_DIR", str(blocker / "cache"))
    assert main(["eval", str(tmp_path / "a.bvh"), str(tmp_path / "cap")]) == 2
    err = capsys.readouterr().err
    assert "compilation cache folder" in err and "VOLPOSE_CACHE_DIR" in err
