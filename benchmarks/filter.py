"""Particle-filter benchmark: the jitted step against a plain numpy loop, and batch evaluation.

A toy model shaped like volpose's tracker (:mod:`tracker.volume_model`), with random but
well-scaled arrays in place of a learned GPDM:

- particles: 200 in a 6-D latent space, propagated by a GP-like dynamics mean (an RBF kernel
  against 350 latent points times a (350, 6) matrix, plus a linear term) and Gaussian noise;
- observation: a 160-D descriptor laid out ``(nz=5, na=16, nr=2)``; its 16 azimuth candidates are
  the 16 rolls of the azimuth axis, centred on the previous best one (carried in ``aux``);
- back-mapping per candidate: ``x_psi = L^T d_psi + k(d_psi, Z) alpha`` (a linear map plus an RBF
  kernel against 350 inducing descriptors), and a GP variance
  ``sigma^2(x_psi) = s^2 - k(x_psi, X) K^-1 k(X, x_psi)`` against the 350 latent points;
- weight: ``max_psi exp(-||x_psi - x_p||^2 / nu) * exp(-sigma^2(x_psi) / w)``, in the log domain;
- re-initialisation hook: particles around the candidate with the lowest variance.

It times (1) the jitted :meth:`ParticleFilter.step`, one call per frame, as a live tracker would
(median over frames after a warm-up, compile time apart); (2) the same frame in plain numpy with a
per-particle, per-azimuth Python loop (the seed's style), checking first that both give the same
log-likelihoods; (3) :meth:`run` (``lax.scan``) over one 300-frame sequence and
:meth:`run_batch` (``vmap``) over 6 sequences of 300 frames, in one compiled call each.

Run by hand (never in the tests)::

    python -m benchmarks.filter [--particles 200] [--frames 300] [--sequences 6]
                                [--numpy-frames 30] [--single-thread] [--quick] [--out DIR]

It prints a table and, with ``--out``, writes ``filter.json`` there. Wall-clock figures depend on
the machine's load; the process CPU time per frame (all threads) is reported beside them, with
the CPU count, load average, XLA threading flags and JAX device. ``--single-thread``: volpose's
CPU settings with the process kept to one core (``tracker.runtime.configure_cpu(cores=1)``,
before JAX is imported: its XLA flags unless ``XLA_FLAGS`` is set, synchronous dispatch).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks._context import machine_info
from benchmarks._report import write_json

N_LATENT = 6
DESCRIPTOR_SHAPE = (5, 16, 2)  # (nz, na, nr): the azimuth axis is axis 1
N_FEATURES = int(np.prod(DESCRIPTOR_SHAPE))
N_PSI = DESCRIPTOR_SHAPE[1]
N_INDUCING = 350


# --- the toy model's arrays (numpy, float32) -------------------------------------------------


def toy_arrays(seed: int = 0) -> dict[str, np.ndarray]:
    """Random arrays with the shapes and scales of a learned model (float32)."""
    rng = np.random.default_rng(seed)
    f = np.float32
    latent = rng.normal(size=(N_INDUCING, N_LATENT))  # learned latent points X
    inducing = rng.uniform(0, 1, size=(N_INDUCING, N_FEATURES))  # descriptors Z
    # Length scales put typical squared distances at ~1-3 length scales^2: no under/overflow.
    ell_v = np.sqrt(N_FEATURES / 6.0)
    ell_x = np.sqrt(2.0 * N_LATENT)
    K = np.exp(-0.5 * np.sum((latent[:, None] - latent[None]) ** 2, -1) / ell_x**2)
    K_inv = np.linalg.inv(K + 0.05 * np.eye(N_INDUCING))
    return {
        "latent": latent.astype(f),
        "inducing": inducing.astype(f),
        "lin": (0.1 * rng.normal(size=(N_FEATURES, N_LATENT))).astype(f),
        "alpha": (0.3 * rng.normal(size=(N_INDUCING, N_LATENT))).astype(f),
        "dyn_alpha": (0.05 * rng.normal(size=(N_INDUCING, N_LATENT))).astype(f),
        "dyn_lin": (0.9 * np.eye(N_LATENT)).astype(f),
        "K_inv": K_inv.astype(f),
        "inv_ell2_v": f(1.0 / ell_v**2),
        "inv_ell2_x": f(1.0 / ell_x**2),
        "signal_var": f(1.0),
        "noise_sd": f(0.1),
        "inv_nu": f(1.0 / 2.0),
        "inv_w": f(1.0 / 0.5),
    }


def toy_descriptors(n_frames: int, seed: int) -> np.ndarray:
    """(n_frames, 160) float32 descriptors drifting slowly in [0, 1]."""
    rng = np.random.default_rng(seed)
    steps = 0.02 * rng.normal(size=(n_frames, N_FEATURES))
    d = np.clip(rng.uniform(0, 1, N_FEATURES) + np.cumsum(steps, axis=0), 0.0, 1.0)
    return d.astype(np.float32)


# --- the toy model as TrackingModel functions (JAX) ------------------------------------------


def _jax_model():
    import jax
    import jax.numpy as jnp

    from tracker.filter import FunctionModel

    offsets = jnp.arange(N_PSI, dtype=jnp.int32) - N_PSI // 2

    def sqdist(a, b):
        return (jnp.sum(a * a, -1)[:, None] + jnp.sum(b * b, -1)[None, :] - 2.0 * a @ b.T)

    def rbf(a, b, inv_ell2):
        return jnp.exp(-0.5 * jnp.maximum(sqdist(a, b), 0.0) * inv_ell2)

    def candidates(p, descriptor, centre):
        shifts = (centre + offsets) % N_PSI  # (n_psi,) azimuth bins around the previous best
        d = descriptor.reshape(DESCRIPTOR_SHAPE)
        # Rolling the azimuth axis by s: gather the bins (a - s) mod na, one row per candidate.
        idx = (jnp.arange(N_PSI)[None, :] - shifts[:, None]) % N_PSI  # (n_psi, na)
        rotated = d[:, idx, :].transpose(1, 0, 2, 3).reshape(N_PSI, N_FEATURES)
        x_psi = rotated @ p["lin"] + rbf(rotated, p["inducing"], p["inv_ell2_v"]) @ p["alpha"]
        kx = rbf(x_psi, p["latent"], p["inv_ell2_x"])  # (n_psi, 350)
        var = p["signal_var"] - jnp.sum((kx @ p["K_inv"]) * kx, axis=1)
        return shifts, x_psi, var

    def propagate(p, x, key):
        mean = x @ p["dyn_lin"] + rbf(x, p["latent"], p["inv_ell2_x"]) @ p["dyn_alpha"]
        return mean + p["noise_sd"] * jax.random.normal(key, x.shape, x.dtype)

    def log_likelihood(p, x, descriptor, aux):
        shifts, x_psi, var = candidates(p, descriptor, aux["heading_bin"])
        # (n_particles, n_psi) log of exp(-||x_psi - x_p||^2 / nu) * exp(-var / w)
        lw = -sqdist(x, x_psi) * p["inv_nu"] - (var * p["inv_w"])[None, :]
        best = jnp.argmax(jnp.max(lw, axis=0))
        return jnp.max(lw, axis=1), {"heading_bin": shifts[best]}

    def reinit(p, descriptor, aux, key):
        shifts, x_psi, var = candidates(p, descriptor, aux["heading_bin"])
        best = jnp.argmin(var)
        n = p["n_particles"].shape[0]
        x = x_psi[best] + p["noise_sd"] * jax.random.normal(key, (n, N_LATENT), x_psi.dtype)
        return x, {"heading_bin": shifts[best]}

    return FunctionModel(propagate, log_likelihood, reinit)


# --- the same frame in plain numpy, per particle and per azimuth ----------------------------


def _np_rbf_row(a, B, inv_ell2):
    return np.exp(-0.5 * np.sum((B - a) ** 2, axis=1) * inv_ell2)


def numpy_log_likelihood(p, x, descriptor, heading_bin):
    """Per azimuth candidate: rotate, back-map, variance; then per particle: max over psi."""
    d = descriptor.reshape(DESCRIPTOR_SHAPE)
    n_psi = N_PSI
    x_psi = np.empty((n_psi, N_LATENT), np.float64)
    var = np.empty(n_psi, np.float64)
    shifts = [(heading_bin + k - n_psi // 2) % n_psi for k in range(n_psi)]
    for j, s in enumerate(shifts):
        rot = np.roll(d, s, axis=1).reshape(-1)
        x_psi[j] = rot @ p["lin"] + _np_rbf_row(rot, p["inducing"], p["inv_ell2_v"]) @ p["alpha"]
        kx = _np_rbf_row(x_psi[j], p["latent"], p["inv_ell2_x"])
        var[j] = p["signal_var"] - kx @ p["K_inv"] @ kx
    log_lik = np.empty(len(x))
    col_best = np.full(n_psi, -np.inf)
    for i in range(len(x)):
        best = -np.inf
        for j in range(n_psi):
            diff = x_psi[j] - x[i]
            v = -float(diff @ diff) * p["inv_nu"] - var[j] * p["inv_w"]
            best = max(best, v)
            col_best[j] = max(col_best[j], v)
        log_lik[i] = best
    return log_lik, shifts[int(np.argmax(col_best))]


def numpy_step(p, x, log_w, descriptor, heading_bin, rng):
    """One frame of the filter in numpy: propagate per particle, weight, estimate, resample."""
    n = len(x)
    new = np.empty_like(x, dtype=np.float64)
    for i in range(n):
        k = _np_rbf_row(x[i], p["latent"], p["inv_ell2_x"])
        new[i] = x[i] @ p["dyn_lin"] + k @ p["dyn_alpha"] + p["noise_sd"] * rng.normal(
            size=N_LATENT)
    log_lik, heading_bin = numpy_log_likelihood(p, new, descriptor, heading_bin)
    lw = log_w + log_lik
    lw -= np.logaddexp.reduce(lw)
    w = np.exp(lw)
    mean = w @ new
    ess = 1.0 / np.sum(w**2)
    if ess < 0.5 * n:
        idx = np.minimum(np.searchsorted(np.cumsum(w), (np.arange(n) + rng.random()) / n,
                                         side="right"), n - 1)
        new, lw = new[idx], np.full(n, -np.log(n))
    return new, lw, heading_bin, mean


# --- timing ----------------------------------------------------------------------------------


def run(n_particles: int = 200, n_frames: int = 300, n_sequences: int = 6,
        numpy_frames: int = 30, seed: int = 0) -> dict:
    import jax
    import jax.numpy as jnp

    from tracker.filter import FilterParams, ParticleFilter, stack_states

    arrays = toy_arrays(seed)
    params = {k: jnp.asarray(v) for k, v in arrays.items()}
    params["n_particles"] = jnp.zeros(n_particles, jnp.float32)  # carries n for reinit
    pf = ParticleFilter(_jax_model(), params,
                        config=FilterParams(resample_threshold=0.5, reinit_log_likelihood=-50.0))
    rng = np.random.default_rng(seed)
    aux0 = {"heading_bin": jnp.int32(0)}
    x0 = arrays["latent"][rng.choice(N_INDUCING, n_particles)]
    state0 = pf.init(x0, aux=aux0)
    desc = toy_descriptors(n_frames, seed)
    valid = np.ones(n_frames, bool)
    key = jax.random.key(seed)  # the same key every frame: the step folds in the frame index
    load_before = os.getloadavg()

    # Same log-likelihoods from both implementations (else the speed ratio means nothing).
    ll_jax, aux = jax.jit(pf.model.log_likelihood)(params, jnp.asarray(x0), desc[0], aux0)
    ll_np, heading_np = numpy_log_likelihood(arrays, x0.astype(np.float64), desc[0], 0)
    max_abs_diff = float(np.max(np.abs(np.asarray(ll_jax) - ll_np)))
    if not (np.allclose(np.asarray(ll_jax), ll_np, rtol=1e-3, atol=1e-3)
            and int(aux["heading_bin"]) == heading_np):
        raise RuntimeError(f"jax and numpy log-likelihoods differ (max {max_abs_diff})")

    # (1) the jitted step, one call per frame.
    t0 = time.perf_counter()
    jax.block_until_ready(pf.step(state0, desc[0], True, key))
    compile_step = time.perf_counter() - t0
    state, times = state0, []
    cpu0 = time.process_time()
    for t in range(n_frames):
        t0 = time.perf_counter()
        state, est = pf.step(state, desc[t], True, key)
        jax.block_until_ready(est)
        times.append(time.perf_counter() - t0)
    cpu_step = (time.process_time() - cpu0) / n_frames
    warm = times[min(10, n_frames // 10):]
    step_ms = 1e3 * statistics.median(warm)

    # (2) numpy per-particle, per-azimuth loop.
    x, lw, hb = x0.astype(np.float64), np.full(n_particles, -np.log(n_particles)), 0
    np_times = []
    cpu0 = time.process_time()
    for t in range(numpy_frames):
        t0 = time.perf_counter()
        x, lw, hb, _ = numpy_step(arrays, x, lw, desc[t].astype(np.float64), hb, rng)
        np_times.append(time.perf_counter() - t0)
    cpu_np = (time.process_time() - cpu0) / numpy_frames
    numpy_ms = 1e3 * statistics.median(np_times)

    # (3) lax.scan over one sequence; vmap of it over n_sequences.
    t0 = time.perf_counter()
    jax.block_until_ready(pf.run(state0, desc, valid, jax.random.key(1)))
    compile_run = time.perf_counter() - t0  # includes one execution
    run_times = []
    for r in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(pf.run(state0, desc, valid, jax.random.key(2 + r)))
        run_times.append(time.perf_counter() - t0)
    run_s = statistics.median(run_times)

    descs = np.stack([toy_descriptors(n_frames, seed + 1 + b) for b in range(n_sequences)])
    states = stack_states([state0] * n_sequences)
    vb = np.ones((n_sequences, n_frames), bool)
    bkeys = jax.random.split(jax.random.key(3), n_sequences)
    t0 = time.perf_counter()
    jax.block_until_ready(pf.run_batch(states, descs, vb, bkeys))
    compile_batch = time.perf_counter() - t0
    batch_times = []
    cpu0 = time.process_time()
    for _ in range(3):
        t0 = time.perf_counter()
        _, est_b = pf.run_batch(states, descs, vb, bkeys)
        jax.block_until_ready(est_b)
        batch_times.append(time.perf_counter() - t0)
    cpu_batch = (time.process_time() - cpu0) / (3 * n_sequences * n_frames)
    batch_s = statistics.median(batch_times)

    return {
        "machine": machine_info(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "model": {"n_particles": n_particles, "latent_dim": N_LATENT, "n_psi": N_PSI,
                  "n_features": N_FEATURES, "n_inducing": N_INDUCING},
        "check": {"max_abs_log_lik_diff_jax_vs_numpy": max_abs_diff},
        "step": {"compile_s": compile_step, "median_ms": step_ms, "fps": 1e3 / step_ms,
                 "cpu_ms_per_frame": 1e3 * cpu_step, "frames": n_frames,
                 "reinitialised_frames_last": bool(est.reinitialised)},
        "numpy_loop": {"median_ms": numpy_ms, "fps": 1e3 / numpy_ms,
                       "cpu_ms_per_frame": 1e3 * cpu_np, "frames": numpy_frames},
        "speedup_step_vs_numpy": numpy_ms / step_ms,
        "scan": {"compile_s_incl_first_run": compile_run, "frames": n_frames,
                 "median_s": run_s, "fps": n_frames / run_s},
        "scan_vmap": {"compile_s_incl_first_run": compile_batch, "sequences": n_sequences,
                      "frames": n_frames, "median_s": batch_s,
                      "fps": n_sequences * n_frames / batch_s,
                      "cpu_ms_per_frame": 1e3 * cpu_batch},
    }


def _table(r: dict) -> str:
    m = r["machine"]
    lines = [
        f"particle filter benchmark: {r['model']['n_particles']} particles in "
        f"{r['model']['latent_dim']}-D, {r['model']['n_psi']} azimuth candidates, "
        f"{r['model']['n_features']}-D descriptor, {r['model']['n_inducing']} inducing points",
        f"machine: {m['cpu_count']} CPUs ({m['cores_available']} available), {m['device']}, "
        f"jax {m['jax']}, XLA_FLAGS={m['xla_flags'] or '(default: multi-threaded)'}, "
        f"load average before {r['load_average_before'][0]:.2f}",
        "",
        f"{'path':<34}{'compile s':>10}{'median ms/frame':>17}{'frames/s':>11}{'cpu ms/frame':>14}",
        f"{'jitted step (one call per frame)':<34}{r['step']['compile_s']:>10.2f}"
        f"{r['step']['median_ms']:>17.3f}{r['step']['fps']:>11.0f}"
        f"{r['step']['cpu_ms_per_frame']:>14.3f}",
        f"{'numpy per-particle/azimuth loop':<34}{'-':>10}{r['numpy_loop']['median_ms']:>17.3f}"
        f"{r['numpy_loop']['fps']:>11.1f}{r['numpy_loop']['cpu_ms_per_frame']:>14.3f}",
        f"{'lax.scan, 1 x ' + str(r['scan']['frames']) + ' frames':<34}"
        f"{r['scan']['compile_s_incl_first_run']:>10.2f}"
        f"{1e3 / r['scan']['fps']:>17.3f}{r['scan']['fps']:>11.0f}{'':>14}",
        f"{'scan+vmap, ' + str(r['scan_vmap']['sequences']) + ' x ' + str(r['scan_vmap']['frames']) + ' frames':<34}"  # noqa: E501
        f"{r['scan_vmap']['compile_s_incl_first_run']:>10.2f}"
        f"{1e3 / r['scan_vmap']['fps']:>17.3f}{r['scan_vmap']['fps']:>11.0f}"
        f"{r['scan_vmap']['cpu_ms_per_frame']:>14.3f}",
        "",
        f"step vs numpy loop: {r['speedup_step_vs_numpy']:.0f}x faster "
        f"(log-likelihoods agree to {r['check']['max_abs_log_lik_diff_jax_vs_numpy']:.1e})",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.filter", description=__doc__.split(
        "\n")[0])
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--frames", type=int, default=300, help="frames per sequence")
    ap.add_argument("--sequences", type=int, default=6, help="sequences for scan + vmap")
    ap.add_argument("--numpy-frames", type=int, default=30, help="frames of the numpy loop")
    ap.add_argument("--single-thread", action="store_true",
                    help="volpose's CPU settings (tracker.runtime.configure_cpu) with the "
                    "process, XLA's pool with it, kept to one core")
    ap.add_argument("--quick", action="store_true", help="60 frames, 2 sequences, 5 numpy frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="folder for filter.json")
    args = ap.parse_args(argv)
    if args.single_thread:
        if "jax" in sys.modules:
            raise SystemExit("--single-thread must be set before JAX is imported")
        from tracker.runtime import configure_cpu

        configure_cpu(cores=1)
    if args.quick:
        args.frames, args.sequences, args.numpy_frames = 60, 2, 5
    result = run(args.particles, args.frames, args.sequences, args.numpy_frames, args.seed)
    print(_table(result))
    if args.out is not None:
        print(f"wrote {write_json(args.out, 'filter.json', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
