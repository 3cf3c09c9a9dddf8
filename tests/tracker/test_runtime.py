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
print(json.dumps({"reported": s["async_dispatch"], "xla_flags": s["xla_flags"],
                  "openblas": s["thread_env"].get("OPENBLAS_NUM_THREADS"),
                  "in_effect": bool(xla_bridge._CPU_ENABLE_ASYNC_DISPATCH.value)}))
"""


def _run(**env) -> dict:
    base = {k: v for k, v in os.environ.items()
            if k not in ("XLA_FLAGS", "OPENBLAS_NUM_THREADS", "VOLPOSE_ASYNC_DISPATCH")}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env={**base, **env},
                         capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(("env", "want_async", "want_flags"), [
    ({}, False, "--xla_cpu_multi_thread_eigen=false "
                "--xla_cpu_copy_insertion_use_region_analysis=true"),
    ({"VOLPOSE_ASYNC_DISPATCH": "1", "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}, True,
     "--xla_cpu_enable_fast_math=false"),
])
def test_configure_cpu(env, want_async, want_flags):
    got = _run(**env)
    assert got["reported"] is want_async and got["in_effect"] is want_async
    assert got["xla_flags"] == want_flags  # a user's own flags are kept
    assert got["openblas"] == "1"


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
