"""GPDM learning benchmark: fit time at the seed's size, a plain-gradient-descent baseline of equal
budget, prediction cost, and XLA CPU threading for small dense GP algebra.

    .venv/bin/python -m benchmarks.gpdm --out bench_out/       # table on stdout + gpdm.json

Sizes (defaults): N = 350 frames (two synthetic sequences of 175), D = 160 features, d = 6, the
seed's setting. Data: :func:`gpdm_jax.synthetic.simulate` (a limit cycle through a random tanh
map plus noise). Compile time is reported apart from run time. The thread comparison runs each
XLA_FLAGS setting in a fresh subprocess (XLA reads the flags once, at backend start-up) and times
the GPDM objective + gradient and an N x N Cholesky solve with D right-hand sides. Peer: GPy's
GPLVM, when importable (it is not installed in this environment, so the row says "skipped").
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from benchmarks._report import write_json

THREAD_SETTINGS = {
    "default": None,
    "single-thread": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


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
    A = rng.standard_normal((n, n))
    K = jnp.asarray(A @ A.T / n + np.eye(n))
    B = jnp.asarray(rng.standard_normal((n, D)))

    @jax.jit
    def chol_solve(K, B):
        return jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(K), True), B)

    jax.block_until_ready(chol_solve(K, B))

    def times(f):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            ts.append(time.perf_counter() - t0)
        return 1e3 * float(np.median(ts)), 1e3 * float(np.min(ts))

    og = times(lambda: vg(jnp.asarray(X), obs, dyn, None, *args))
    ch = times(lambda: chol_solve(K, B))
    return {
        "objective_grad_ms": og[0],
        "objective_grad_min_ms": og[1],
        "cholesky_solve_ms": ch[0],
        "cholesky_solve_min_ms": ch[1],
    }


def thread_comparison(n: int, D: int, d: int, repeats: int) -> dict:
    out = {}
    for name, flags in THREAD_SETTINGS.items():
        env = dict(os.environ)
        env.pop("XLA_FLAGS", None)
        if flags:
            env["XLA_FLAGS"] = flags
        code = (
            "import json, sys; from benchmarks.gpdm import _thread_probe; "
            f"print(json.dumps(_thread_probe({n}, {D}, {d}, {repeats})))"
        )
        res = subprocess.run(
            [sys.executable, "-c", code],
            env=env,
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parents[1],
            check=True,
        )
        out[name] = {
            "XLA_FLAGS": flags or "(unset)",
            **json.loads(res.stdout.strip().splitlines()[-1]),
        }
    return out


def run(args: argparse.Namespace) -> dict:
    import jax
    import numpy as np

    import gpdm_jax  # noqa: F401
    from gpdm_jax import GPDM, GPRegression, predict, predict_observation
    from gpdm_jax.synthetic import simulate

    n_seq = 2
    data = simulate(
        np.random.default_rng(args.seed),
        n_sequences=n_seq,
        n_frames=args.n // n_seq,
        n_features=args.D,
    )
    Y = np.concatenate(data.descriptors)
    segments = [0, args.n // n_seq]
    results: dict = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
            "XLA_FLAGS": os.environ.get("XLA_FLAGS", "(unset)"),
            # other users' load on the same cores inflates every timing: recorded to judge them
            "loadavg_start": os.getloadavg(),
        },
        "sizes": {"N": Y.shape[0], "D": Y.shape[1], "d": args.latent, "max_iters": args.max_iters},
    }
    fits = {}
    for opt in ("lbfgs", "gd"):
        t0 = time.perf_counter()
        m = GPDM(
            args.latent,
            balanced=True,
            optimiser=opt,
            max_iters=args.max_iters,
            progress=False,
            seed=args.seed,
        ).fit(Y, segments)
        fits[opt] = {
            "wall_s": time.perf_counter() - t0,
            "compile_s": m.compile_s_,
            "run_s": m.run_s_,
            "iterations": m.n_iter_,
            "evaluations": m.n_evals_,
            "converged": m.converged_,
            "objective_start": float(m.history_[0]),
            "objective": m.neg_log_posterior_,
        }
        if opt == "lbfgs":
            model = m
    results["fit"] = fits
    results["peer"] = {
        "GPy": "skipped: GPy is not installed here (bench-only extra; the issue quotes 23.6 s for "
        "its GPLVM, 1000 L-BFGS evaluations, on this machine)"
        if importlib.util.find_spec("GPy") is None
        else "installed but not wired in this version"
    }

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
    results["machine"]["loadavg_end"] = os.getloadavg()
    return results


def table(r: dict) -> str:
    lines = [
        f"GPDM benchmark  N={r['sizes']['N']} D={r['sizes']['D']} d={r['sizes']['d']}  "
        f"budget={r['sizes']['max_iters']} evaluations  {r['machine']['cpu_count']}-core CPU, "
        f"XLA_FLAGS={r['machine']['XLA_FLAGS']}, load average (1 min) at start "
        f"{r['machine']['loadavg_start'][0]:.1f}, end {r['machine']['loadavg_end'][0]:.1f}"
    ]
    lines.append(
        f"{'optimiser':<10}{'compile s':>10}{'run s':>9}{'iters':>7}{'evals':>7}"
        f"{'start obj':>14}{'final obj':>14}"
    )
    for name, f in r["fit"].items():
        lines.append(
            f"{name:<10}{f['compile_s']:>10.2f}{f['run_s']:>9.2f}{f['iterations']:>7d}"
            f"{f['evaluations']:>7d}{f['objective_start']:>14.2f}{f['objective']:>14.2f}"
        )
    lines.append(f"peer GPy: {r['peer']['GPy']}")
    for name, p in r["predict"].items():
        lines.append(
            f"predict {name:<24} median {p['median_ms']:8.3f} ms, min {p['min_ms']:8.3f} ms "
            f"(first call incl. compile {p['first_call_s']:.2f} s)"
        )
    n = r["sizes"]["N"]
    for name, t in r.get("threads", {}).items():
        lines.append(
            f"threads {name:<14} XLA_FLAGS={t['XLA_FLAGS']}: objective+grad median "
            f"{t['objective_grad_ms']:.2f} / min {t['objective_grad_min_ms']:.2f} ms; "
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
    args = ap.parse_args(argv)
    r = run(args)
    print(table(r))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'gpdm.json', r)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
