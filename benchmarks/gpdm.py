"""GPDM learning benchmark: fit time at the seed's size, a plain-gradient-descent baseline of equal
budget, GPy's GPLVM as the peer, prediction cost, and XLA CPU threading for small dense GP algebra.

    .venv/bin/python -m benchmarks.gpdm --out bench_out/       # table on stdout + gpdm.json

Sizes (defaults): N = 350 frames (two synthetic sequences of 175), D = 160 features, d = 6, the
seed's setting. Data: :func:`gpdm_jax.synthetic.simulate` (a limit cycle through a random tanh
map plus noise). Every fit runs in a fresh subprocess per thread setting (XLA reads XLA_FLAGS
once, at backend start-up; the LAPACK calls read OPENBLAS_NUM_THREADS when loaded), so compile
time is that of a cold process and is reported apart from run time. The headline setting is
single-threaded, as volpose runs (the threads rows compare it with XLA's default). Peer: GPy's
GPLVM (no dynamics) with scipy's L-BFGS-B at the same evaluation budgets, under the same thread
setting, when GPy is importable (a bench-only extra); otherwise its row says "skipped". Ratios
are given in wall time and in process CPU time (the fits and the peer run one after the other,
so other users' load can differ between them), and per evaluation (GPy's L-BFGS-B stops at its
own convergence test; ours runs the whole budget). "single-thread" means one thread per XLA
kernel as volpose configures it: XLA:CPU still runs each program on its intra-op pool (threads
named tf_XLAEigen, one per schedulable core, sized when jaxlib loads), and its YNNPACK matrix
products split across that pool (SlinkyThreadPool), so a fit's CPU time can exceed its wall
time; GPy runs on one thread.
Every subprocess applies ``tracker.runtime.configure_cpu`` (synchronous JAX CPU dispatch).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from benchmarks._context import load_average, machine_info
from benchmarks._report import write_json
from tracker.runtime import SINGLE_THREAD_XLA_FLAG

# Each setting runs in a fresh subprocess: XLA reads XLA_FLAGS once, at backend start-up, and the
# LAPACK custom calls (Cholesky, triangular solves) run in scipy's OpenBLAS, which reads
# OPENBLAS_NUM_THREADS at load time.
THREAD_SETTINGS = {
    "single-thread": {
        "XLA_FLAGS": SINGLE_THREAD_XLA_FLAG,
        "OPENBLAS_NUM_THREADS": "1",
    },
    "default": {},
}
THREAD_VARS = ("XLA_FLAGS", "OPENBLAS_NUM_THREADS")


def _env(setting: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    return env | THREAD_SETTINGS[setting]


def _in_subprocess(call: str, setting: str) -> dict:
    """``benchmarks.gpdm.<call>`` in a fresh interpreter under a thread setting; its JSON."""
    fn = call.split("(")[0]
    # volpose's CPU runtime settings (synchronous dispatch) before JAX starts; the thread
    # variables stay those of the setting (single_thread=False keeps the "default" pools).
    code = (
        "import json; from tracker.runtime import configure_cpu; "
        "configure_cpu(single_thread=False); "
        f"from benchmarks.gpdm import {fn}; print(json.dumps({call}))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code],
        env=_env(setting),
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    if res.returncode != 0:
        raise RuntimeError(f"{fn} failed under {setting}: {res.stderr.strip()[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _data(n: int, D: int, seed: int):
    import numpy as np

    from gpdm_jax.synthetic import simulate

    data = simulate(np.random.default_rng(seed), n_sequences=2, n_frames=n // 2, n_features=D)
    return np.concatenate(data.descriptors), [0, n // 2]


def _fit_probe(n: int, D: int, d: int, seed: int, runs: list) -> dict:
    """Run in a subprocess: GPDM fits ``[(optimiser, budget), ...]`` (compile reused)."""
    import jax

    import gpdm_jax  # noqa: F401
    from gpdm_jax import GPDM

    Y, segments = _data(n, D, seed)
    out: dict = {"async_dispatch": bool(jax.config.values["jax_cpu_enable_async_dispatch"])}
    for opt, budget in runs:
        t0, c0 = time.perf_counter(), time.process_time()
        m = GPDM(d, balanced=True, optimiser=opt, max_iters=budget, progress=False, seed=seed)
        m.fit(Y, segments)
        out[f"{opt}-{budget}"] = {
            "optimiser": opt,
            "budget": budget,
            "wall_s": time.perf_counter() - t0,
            # CPU seconds of this process (all threads) for the whole fit, compile included:
            # far less sensitive than wall time to other users' load on the shared cores.
            "cpu_s": time.process_time() - c0,
            "compile_s": m.compile_s_,
            "compile_cpu_s": m.compile_cpu_s_,
            "run_s": m.run_s_,
            "iterations": m.n_iter_,
            "evaluations": m.n_evals_,
            "converged": m.converged_,
            "objective_start": float(m.history_[0]),
            "objective": m.neg_log_posterior_,
        }
    return out


def _thread_probe(n: int, D: int, d: int, repeats: int) -> dict:
    """Run in a subprocess: median seconds of objective+gradient and of a Cholesky solve."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import gpdm_jax  # noqa: F401
    from gpdm_jax import _objective
    from gpdm_jax.gpdm import dynamics_pairs

    rng = np.random.default_rng(0)
    X = rng.standard_normal((n, d))
    Y = rng.standard_normal((n, D))
    in_idx, out_idx = dynamics_pairs([0], n)
    obs = {
        "log_lengthscale": jnp.float64(0.5),
        "log_variance": jnp.float64(0.0),
        "log_noise": jnp.float64(-2.0),
    }
    dyn = {
        "log_linear": jnp.float64(-1.0),
        "log_lengthscale": jnp.float64(0.5),
        "log_variance": jnp.float64(0.0),
        "log_noise": jnp.float64(-3.0),
    }
    args = (
        jnp.asarray(Y),
        jnp.asarray(in_idx),
        jnp.asarray(out_idx),
        jnp.asarray([0]),
        float(D) / d,
        1.0,
        1e6,
        0.0,
        1e-4,
        1e-10,
    )
    vg = _objective.value_and_grad_parts_jit
    jax.block_until_ready(vg(jnp.asarray(X), obs, dyn, None, *args))
    # The same value and gradient by plain autodiff through the terms (the objective's
    # written-out gradient rule replaces this); timed interleaved with it.
    vg_auto = jax.jit(jax.value_and_grad(
        lambda *a: _objective._total(_objective.gpdm_terms(*a)), argnums=(0, 1, 2, 3)))
    jax.block_until_ready(vg_auto(jnp.asarray(X), obs, dyn, None, *args))
    A = rng.standard_normal((n, n))
    K = jnp.asarray(A @ A.T / n + np.eye(n))
    B = jnp.asarray(rng.standard_normal((n, D)))

    @jax.jit
    def chol_solve(K, B):
        return jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(K), True), B)

    jax.block_until_ready(chol_solve(K, B))

    def times(*fs):
        """Median and min ms of each of ``fs``, interleaved (load drifts alike for all)."""
        ts = [[] for _ in fs]
        for _ in range(repeats):
            for f, t in zip(fs, ts, strict=True):
                t0 = time.perf_counter()
                jax.block_until_ready(f())
                t.append(time.perf_counter() - t0)
        return [(1e3 * float(np.median(t)), 1e3 * float(np.min(t))) for t in ts]

    og, oa, ch = times(
        lambda: vg(jnp.asarray(X), obs, dyn, None, *args),
        lambda: vg_auto(jnp.asarray(X), obs, dyn, None, *args),
        lambda: chol_solve(K, B),
    )
    return {
        "objective_grad_ms": og[0],
        "objective_grad_min_ms": og[1],
        "objective_grad_autodiff_ms": oa[0],
        "objective_grad_autodiff_min_ms": oa[1],
        "cholesky_solve_ms": ch[0],
        "cholesky_solve_min_ms": ch[1],
    }


def _gpy_probe(n: int, D: int, d: int, seed: int, budgets: list[int]) -> dict:
    """Run in a subprocess: GPy's GPLVM (RBF + white, PCA init) fitted with L-BFGS-B.

    The same synthetic data as the GPDM fit; ``max_iters`` is scipy's ``maxfun`` (and
    ``maxiter``), i.e. an evaluation budget like ours. GPy has no dynamics term, so only times
    and evaluation counts compare, not objectives.
    """
    import warnings

    import GPy
    import numpy as np

    Y, _ = _data(n, D, seed)
    Y = Y - Y.mean(axis=0)
    out = {"version": GPy.__version__, "numpy": np.__version__}
    for budget in budgets:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = GPy.models.GPLVM(Y, d, init="PCA", kernel=GPy.kern.RBF(d) + GPy.kern.White(d))
            f0 = float(m.objective_function())
            t0, c0 = time.perf_counter(), time.process_time()
            m.optimize("lbfgsb", max_iters=budget, messages=False)
            run_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        opt = m.optimization_runs[-1]
        out[str(budget)] = {
            "run_s": run_s,
            "cpu_s": cpu_s,
            "evaluations": int(opt.funct_eval),
            "status": str(opt.status),
            "objective_start": f0,
            "objective": float(m.objective_function()),
        }
    return out


def gpy_peer(n: int, D: int, d: int, seed: int, budgets: list[int], setting: str) -> dict:
    """GPy's GPLVM in a subprocess under a thread setting, or why it was skipped."""
    if importlib.util.find_spec("GPy") is None:
        return {
            "skipped": "GPy is not installed (bench-only extra: pip install GPy)"
        }
    try:
        res = _in_subprocess(f"_gpy_probe({n}, {D}, {d}, {seed}, {budgets!r})", setting)
    except RuntimeError as e:
        return {"skipped": f"GPy failed: {str(e).splitlines()[-1]}"}
    return {"threads": setting, **THREAD_SETTINGS[setting], **res}


def thread_comparison(n: int, D: int, d: int, repeats: int) -> dict:
    call = f"_thread_probe({n}, {D}, {d}, {repeats})"
    return {name: {**env, **_in_subprocess(call, name)} for name, env in THREAD_SETTINGS.items()}


def run(args: argparse.Namespace) -> dict:
    import jax
    import numpy as np

    import gpdm_jax  # noqa: F401
    from gpdm_jax import GPDM, GPRegression, predict, predict_observation

    Y, segments = _data(args.n, args.D, args.seed)
    results: dict = {
        "machine": {
            **machine_info(),
            "XLA_FLAGS": os.environ.get("XLA_FLAGS", "(unset)"),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "(unset)"),
            # other users' load on the same cores inflates every timing: recorded to judge them
            "loadavg_start": load_average(),
        },
        "sizes": {"N": Y.shape[0], "D": Y.shape[1], "d": args.latent, "max_iters": args.max_iters},
    }
    budgets = sorted({args.max_iters, args.long_iters})
    # L-BFGS at both budgets (the peer runs at both too) and the plain
    # gradient-descent baseline at the main budget; one subprocess per thread setting, so each
    # compiles once and the compile time is that of a fresh process.
    runs = [("lbfgs", b) for b in budgets] + [("gd", args.max_iters)]
    fits = {}
    for setting in args.fit_threads:
        fits[setting] = {
            "threads": THREAD_SETTINGS[setting],
            **_in_subprocess(
                f"_fit_probe({args.n}, {args.D}, {args.latent}, {args.seed}, {runs!r})", setting
            ),
        }
        fits[setting]["loadavg_after"] = load_average()
    results["fit"] = fits
    best = fits[args.fit_threads[0]]
    main_fit = best[f"lbfgs-{args.max_iters}"]
    results["targets"] = {
        "threads": args.fit_threads[0],
        "total_s": main_fit["compile_s"] + main_fit["run_s"],
        "under_10_s": main_fit["compile_s"] + main_fit["run_s"] < 10.0,
        "lbfgs_beats_gd_same_budget": main_fit["objective"]
        <= best[f"gd-{args.max_iters}"]["objective"],
    }

    peer = (
        gpy_peer(args.n, args.D, args.latent, args.seed, budgets, args.fit_threads[0])
        if not args.no_peer
        else {"skipped": "--no-peer"}
    )
    if "skipped" not in peer:
        # Same evaluation budget, same thread setting: our compile + run against GPy's run
        # (GPy compiles nothing). The first L-BFGS fit pays the compile, later ones reuse it.
        # CPU seconds as well: other users' load on the shared cores inflates wall time, and
        # the two programs run at different moments.
        lb = {k: f for k, f in best.items() if k.startswith("lbfgs-")}
        compile_s = max(f["compile_s"] for f in lb.values())
        compile_cpu = max(f["compile_cpu_s"] for f in lb.values())
        peer["ratio_volpose_over_gpy"] = {
            str(b): {
                "with_compile": (compile_s + best[f"lbfgs-{b}"]["run_s"]) / peer[str(b)]["run_s"],
                "run_only": best[f"lbfgs-{b}"]["run_s"] / peer[str(b)]["run_s"],
                # cpu_s of a fit includes its own compile (zero once cached): add the first's
                "cpu_with_compile": (
                    best[f"lbfgs-{b}"]["cpu_s"] - best[f"lbfgs-{b}"]["compile_cpu_s"] + compile_cpu
                )
                / peer[str(b)]["cpu_s"],
                # GPy's L-BFGS-B may stop before the budget (its convergence test) while ours
                # runs every evaluation: the cost of one evaluation compares regardless.
                "per_evaluation_run": (
                    best[f"lbfgs-{b}"]["run_s"] / best[f"lbfgs-{b}"]["evaluations"]
                )
                / (peer[str(b)]["run_s"] / peer[str(b)]["evaluations"]),
            }
            for b in budgets
        }
    results["peer"] = {"GPy": peer}
    results["machine"]["loadavg_after_peer"] = load_average()

    # Predictions in this process (its own thread settings, stated under "machine"); their cost
    # does not depend on how far the fit went, so a short fit gives the posterior.
    model = GPDM(args.latent, balanced=True, max_iters=50, progress=False, seed=args.seed)
    model.fit(Y, segments)
    post = model.posterior()
    rng = np.random.default_rng(1)
    Xq = model.latent_[rng.choice(Y.shape[0], 1000)] + 0.05 * rng.standard_normal(
        (1000, args.latent)
    )
    back = GPRegression(progress=False, max_iters=100).fit(Y, model.latent_)
    Vq = Y[rng.choice(Y.shape[0], 32)]

    def timed(f, repeats=20):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        first = time.perf_counter() - t0
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            ts.append(time.perf_counter() - t0)
        return {
            "first_call_s": first,
            "median_ms": 1e3 * float(np.median(ts)),
            "min_ms": 1e3 * float(np.min(ts)),
        }

    results["predict"] = {
        "x_to_v_mean_var_1000": timed(lambda: predict_observation(post, Xq)),
        "v_to_x_backmap_32": timed(lambda: predict(back.posterior(), Vq)),
    }
    if not args.no_threads:
        results["threads"] = thread_comparison(args.n, args.D, args.latent, repeats=20)
    results["machine"]["loadavg_end"] = load_average()
    return results


def _flags(t: dict) -> str:
    return ", ".join(f"{k}={t.get(k, '(unset)')}" for k in THREAD_VARS)


def table(r: dict) -> str:
    m = r["machine"]
    lines = [
        f"GPDM benchmark  N={r['sizes']['N']} D={r['sizes']['D']} d={r['sizes']['d']}  "
        f"{m['cpu_count']}-core CPU, load average (1 min) at start {m['loadavg_start'][0]:.1f}, "
        f"end {m['loadavg_end'][0]:.1f}"
    ]
    lines.append(
        f"{'fit':<12}{'compile s':>10}{'(cpu)':>7}{'run s':>9}{'cpu s':>8}{'iters':>7}{'evals':>7}"
        f"{'start obj':>14}{'final obj':>14}"
    )
    for setting, fits in r["fit"].items():
        dispatch = {True: "asynchronous", False: "synchronous"}.get(fits.get("async_dispatch"))
        lines.append(
            f"-- threads {setting}: {_flags(fits['threads'])}; JAX CPU dispatch {dispatch}; "
            f"load after {fits['loadavg_after'][0]:.1f}"
        )
        for name, f in fits.items():
            if not isinstance(f, dict) or "run_s" not in f:
                continue
            lines.append(
                f"{name:<12}{f['compile_s']:>10.2f}{f['compile_cpu_s']:>7.2f}{f['run_s']:>9.2f}"
                f"{f['cpu_s']:>8.2f}"
                f"{f['iterations']:>7d}"
                f"{f['evaluations']:>7d}{f['objective_start']:>14.2f}{f['objective']:>14.2f}"
            )
    t = r["targets"]
    lines.append(
        f"target ({t['threads']}): L-BFGS compile + run {t['total_s']:.2f} s "
        f"(< 10 s: {t['under_10_s']}); final objective <= GD of equal budget: "
        f"{t['lbfgs_beats_gd_same_budget']}"
    )
    peer = r["peer"]["GPy"]
    if "skipped" in peer:
        lines.append(f"peer GPy GPLVM: skipped: {peer['skipped']}")
    else:
        for b, p in peer.items():
            if isinstance(p, dict) and "run_s" in p:
                lines.append(
                    f"peer GPy {peer['version']} GPLVM (no dynamics), L-BFGS-B budget {b}, "
                    f"threads {peer['threads']}: run {p['run_s']:.2f} s (cpu {p['cpu_s']:.2f} s), "
                    f"{p['evaluations']} "
                    f"evaluations ({p['status']}), its objective {p['objective_start']:.2f} -> "
                    f"{p['objective']:.2f}"
                )
        for b, ratio in peer["ratio_volpose_over_gpy"].items():
            lines.append(
                f"volpose / GPy time at budget {b}: {ratio['with_compile']:.2f} with our compile, "
                f"{ratio['run_only']:.2f} run only; CPU time with our compile "
                f"{ratio['cpu_with_compile']:.2f}; run time per evaluation "
                f"{ratio['per_evaluation_run']:.2f}"
            )
    lines.append(f"predictions in the parent process: {_flags(m)}")
    for name, p in r["predict"].items():
        lines.append(
            f"predict {name:<24} median {p['median_ms']:8.3f} ms, min {p['min_ms']:8.3f} ms "
            f"(first call incl. compile {p['first_call_s']:.2f} s)"
        )
    n = r["sizes"]["N"]
    for name, t in r.get("threads", {}).items():
        lines.append(
            f"threads {name:<14} {_flags(t)}: objective+grad median "
            f"{t['objective_grad_ms']:.2f} / min {t['objective_grad_min_ms']:.2f} ms "
            f"(plain autodiff {t['objective_grad_autodiff_ms']:.2f} / "
            f"{t['objective_grad_autodiff_min_ms']:.2f}); "
            f"{n}x{n} Cholesky solve ({r['sizes']['D']} rhs) median "
            f"{t['cholesky_solve_ms']:.2f} / min "
            f"{t['cholesky_solve_min_ms']:.2f} ms"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="folder for gpdm.json")
    ap.add_argument("--n", type=int, default=350)
    ap.add_argument("--D", type=int, default=160)
    ap.add_argument("--latent", type=int, default=6)
    ap.add_argument("--max-iters", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-threads", action="store_true", help="skip the XLA threading comparison")
    ap.add_argument("--no-peer", action="store_true", help="skip the GPy GPLVM peer")
    ap.add_argument("--long-iters", type=int, default=1000, help="second L-BFGS / peer budget")
    ap.add_argument(
        "--fit-threads",
        nargs="+",
        choices=list(THREAD_SETTINGS),
        default=["single-thread"],
        help="thread settings to fit under (the first is the headline and the peer's)",
    )
    args = ap.parse_args(argv)
    from tracker.runtime import configure_cpu

    # Before the parent's first JAX computation (its predictions); subprocesses do the same.
    runtime = configure_cpu()
    r = run(args)
    r["machine"]["runtime"] = {k: runtime[k] for k in ("async_dispatch", "xla_flags")}
    print(table(r))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'gpdm.json', r)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
