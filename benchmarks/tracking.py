"""Tracking benchmark: VolumeTracker.step (filter + azimuth search + pose regression) per frame.

A real-sized model (``fit_model`` on 350 frames of 160-D descriptors, latent dimension 6, a
small iteration budget; or ``--model FILE``) tracks a procedural performer (a point cloud whose
limbs move with one phase, described by :func:`descriptor.describe`) with 200 particles and 16
azimuth candidates. A model trained on a studio's capture does not know that performer: it
loses it and re-initialises (a search of the whole circle) on most frames, which is not what a
live step costs. So with ``--model`` give ``--capture DIR``, a capture of the dance the model
was trained on (another take or performer): its frames, carved and described with the model's
settings, are tracked instead (every frame; the batch is 6 copies of it with other keys), and
the heading error is measured against its ground truth. Timed, in the same run:

1. ``VolumeTracker.step``, one jitted call per frame from a descriptor's observation, as a live
   tracker runs (median over frames after a warm-up; compile time apart);
2. the same frame in plain numpy with a per-particle, per-azimuth Python loop (dynamics mean per
   particle, re-binning per azimuth from the same sorted keys, back-mapping GP and second
   term per azimuth, the weight per particle and azimuth, resampling, pose regression), after
   checking that its log-likelihoods match the jitted model's;
3. ``VolumeTracker.run_batch``: ``lax.scan`` + ``vmap`` over 6 sequences x 300 frames, one
   compiled call.

Run by hand (never in the tests)::

    python -m benchmarks.tracking [--model FILE [--capture DIR]] [--particles 200] [--psi 16]
                                  [--frames 300]
                                  [--sequences 6] [--numpy-frames 10] [--single-thread]
                                  [--quick] [--out DIR]

Prints a table and with ``--out`` writes ``tracking.json`` (``tracking_single_thread.json``
with ``--single-thread``: volpose's CPU settings, ``tracker.runtime.configure_cpu(cores=1)``
(its XLA flags unless ``XLA_FLAGS`` is set), so XLA's thread pool has one thread, on the
caller's core: the small per-frame programs then run without hand-overs between cores).
Wall-clock figures depend on the machine's load: process CPU time (all threads) is reported
beside them, with the CPUs available, load average, XLA flags (default: XLA's own
multi-threading) and device.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks._context import machine_info
from benchmarks._report import write_json

N_TRAIN = 350
PERIOD = 70.0


# --- a procedural performer ------------------------------------------------------------------


def body(phase: float, psi: float, u: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 3) points of a torso with two arms, two legs and a belly; limbs move with ``phase``,
    the whole turned by ``psi`` about +z."""
    th = 2 * np.pi * u["torso"][:, 0]
    parts = [np.stack([0.15 * np.cos(th), 0.15 * np.sin(th), 0.9 + 0.6 * u["torso"][:, 1]], 1)]
    for side, (sgn, arm, leg) in enumerate(((1.0, 0.9 * np.sin(phase), 0.5 * np.sin(phase + 1)),
                                            (-1.0, 0.7 + 0.6 * np.cos(phase),
                                             0.4 * np.cos(phase)))):
        s = 0.6 * u["arms"][side]
        fwd = s * np.sin(arm) if side == 0 else np.zeros_like(s)
        out = np.zeros_like(s) if side == 0 else sgn * s * np.sin(arm)
        parts.append(np.stack([fwd, 0.22 * sgn + out, 1.45 - s * np.cos(arm)], 1))
        s = 0.9 * u["legs"][side]
        parts.append(np.stack([s * np.sin(leg), np.full_like(s, 0.1 * sgn),
                               0.9 - s * np.cos(leg)], 1))
    b = u["belly"]
    parts.append(np.stack([0.18 + 0.15 * b[:, 0], -0.1 + 0.2 * b[:, 1], 1.0 + 0.3 * b[:, 2]], 1))
    p = np.concatenate(parts)
    c, s = math.cos(psi), math.sin(psi)
    return p @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def pose(phase) -> np.ndarray:
    k = np.arange(40)
    return 0.5 * np.sin(np.asarray(phase, np.float64)[..., None] + 0.3 * k) * (1 + 0.02 * k)


def _u(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"torso": rng.random((1600, 2)), "arms": rng.random((2, 500)),
            "legs": rng.random((2, 500)), "belly": rng.random((600, 3))}


# --- plain numpy: the same frame, per particle and per azimuth --------------------------------


def _np_gp(post) -> dict:
    """A GP posterior's arrays as numpy."""
    return {"kernel": post.kernel, "X": np.asarray(post.X), "L": np.asarray(post.L),
            "alpha": np.asarray(post.alpha), "y_mean": np.asarray(post.y_mean),
            "params": {k: {n: float(v) for n, v in p.items()} for k, p in post.params.items()}}


def _np_k(gp: dict, x: np.ndarray) -> np.ndarray:
    """k(x, X) (n_train,) for one input, the white part excluded (distinct points)."""
    out = np.zeros(len(gp["X"]))
    for part in gp["kernel"]:
        p = gp["params"][part]
        if part == "rbf":
            d2 = np.sum((gp["X"] - x) ** 2, axis=1)
            inv_ell2 = math.exp(-2 * p["log_lengthscale"])
            out += math.exp(p["log_variance"]) * np.exp(-0.5 * d2 * inv_ell2)
        elif part == "linear":
            out += math.exp(p["log_variance"]) * (gp["X"] @ x)
    return out


def _np_mean(gp: dict, x: np.ndarray) -> np.ndarray:
    return _np_k(gp, x) @ gp["alpha"] + gp["y_mean"]


def _np_var(gp: dict, x: np.ndarray) -> float:
    import scipy.linalg

    k = _np_k(gp, x)
    prior = 0.0
    for part in gp["kernel"]:
        p = gp["params"][part]
        if part == "rbf":
            prior += math.exp(p["log_variance"])
        elif part == "linear":
            prior += math.exp(p["log_variance"]) * float(x @ x)
    v = scipy.linalg.solve_triangular(gp["L"], k, lower=True)
    return max(prior - float(v @ v), 0.0)


def _np_rotated(keys: np.ndarray, n: int, psi: float, nz: int, na: int, nr: int) -> np.ndarray:
    """Histogram of the voxels turned by ``psi``, from the sorted keys (numpy)."""
    from descriptor._kernels import fraction_steps

    q_steps = fraction_steps(nz * na * nr)
    k = keys[:n].astype(np.int64)
    f, q = k // q_steps, k % q_steps
    s = (psi % (2 * np.pi)) * na / (2 * np.pi)
    whole = math.floor(s)
    qg = min(int((s - whole) * q_steps), q_steps - 1)
    a = (f // nr) % na
    a2 = (a + whole + (q + qg >= q_steps)) % na
    f2 = f - a * nr + a2 * nr
    return np.bincount(f2, minlength=nz * na * nr) / max(n, 1)


def numpy_log_likelihood(npm: dict, particles, keys, n, psis) -> tuple[np.ndarray, int]:
    cands = []
    for psi in psis:  # per azimuth
        V = _np_rotated(keys, n, -psi, *npm["bins"])
        x = _np_mean(npm["backmap"], V)
        if npm["term"] == "variance":  # the seed's eq. (4)
            e = _np_var(npm["obs"], x)
        else:  # squared distance to the nearest training descriptor
            e = float(np.min(np.sum((npm["train_V"] - V) ** 2, axis=1)))
        cands.append((x, e))
    ll = np.empty((len(particles), len(psis)))
    for i, xp in enumerate(particles):  # per particle, per azimuth
        for j, (x, e) in enumerate(cands):
            ll[i, j] = -float(np.sum((xp - x) ** 2)) / npm["nu"] - e / npm["w"]
    m = ll.max(axis=0)
    best = int(np.argmax(m + np.log(np.sum(np.exp(ll - m), axis=0))))
    return ll.max(axis=1), best


def numpy_step(npm: dict, particles, log_w, heading, keys, n, rng) -> tuple:
    P = np.stack([_np_mean(npm["dyn"], x) for x in particles])  # per particle
    P = P + npm["dyn_sigma"] * rng.normal(size=P.shape)
    psis = heading + npm["offsets"]
    ll, best = numpy_log_likelihood(npm, P, keys, n, psis)
    lw = log_w + ll
    lw = lw - (lw.max() + math.log(np.sum(np.exp(lw - lw.max()))))
    w = np.exp(lw)
    mean = w @ P
    ess = 1.0 / float(np.sum(w**2))
    if ess < 0.5 * len(P):
        u = (rng.random() + np.arange(len(P))) / len(P)
        idx = np.minimum(np.searchsorted(np.cumsum(w), u), len(P) - 1)
        P, lw = P[idx], np.full(len(P), -math.log(len(P)))
    z = _np_mean(npm["pose_gp"], mean)
    feat = z @ npm["components"] + npm["pca_mean"]
    c = feat.shape[0] // 2
    angles = np.arctan2(feat[c:], feat[:c])
    return P, lw, float(psis[best]), angles


# ---------------------------------------------------------------------------------------------


def _fit(seed: int, iters: int):
    from descriptor.cylindrical import DescriptorParams, describe
    from gpdm_jax.model import fit_model
    from tracker.params import TrainingParams
    from tracker.settings import ModelSettings

    u = _u(seed)
    dp = DescriptorParams()
    ph = 2 * np.pi * np.arange(N_TRAIN) / PERIOD
    V = np.stack([describe(body(p, 0.0, u), dp).features for p in ph])
    training = TrainingParams(evaluations=iters, seed=seed, augment=0)
    meta = {"settings": ModelSettings(descriptor=dp, training=training).to_record()}
    t0 = time.perf_counter()
    model = fit_model([V], [pose(ph)], latent_dim=6, max_iters=iters, gp_max_iters=iters,
                      seed=seed, metadata=meta, progress=False)
    return model, time.perf_counter() - t0


def capture_frames(capture_path: Path, model) -> tuple[list, np.ndarray, np.ndarray | None]:
    """A capture's frames as the tracker's observations (carved and described with the model's
    settings), whether each is usable, and the ground truth's heading per frame (radians;
    None without ground truth)."""
    import mocap
    from carve.capture import open_capture
    from descriptor.sequence import capture_frames as described
    from descriptor.sequence import usable
    from tracker.settings import settings_of
    from tracker.volume_model import observation_from_descriptor

    st = settings_of(model)
    cap = open_capture(capture_path)
    descs = [f.descriptor for f in described(cap, st.carving, st.descriptor)]
    truth = cap.ground_truth()
    heading = None if truth is None else mocap.root_trajectory(truth)[1][:len(descs)]
    return ([observation_from_descriptor(d, st.descriptor.capacity) for d in descs],
            np.array([usable(d) for d in descs]), heading)


def run(model_path: Path | None = None, n_particles: int = 200, n_psi: int = 16,
        n_frames: int = 300, n_sequences: int = 6, numpy_frames: int = 10, iters: int = 30,
        seed: int = 0, save_model: Path | None = None, capture_path: Path | None = None
        ) -> dict:
    import jax
    import jax.numpy as jnp

    from descriptor.cylindrical import describe
    from descriptor.sequence import usable
    from gpdm_jax.model import Model
    from tracker.model_arrays import model_arrays, row_bodies
    from tracker.settings import settings_of
    from tracker.tracking import TrackingParams, VolumeTracker
    from tracker.volume_model import observation_from_descriptor, stack_observations

    load_before = os.getloadavg()
    if model_path is not None:
        model, fit_s = Model.load(model_path), 0.0
    else:
        model, fit_s = _fit(seed, iters)
        if save_model is not None:
            model.save(save_model)
    # volpose's default configuration, and the seed-shaped one (one window around the previous
    # heading, the back-mapping GP, the pose of the weighted mean latent, exact GP means): the
    # computation the numpy loop repeats.
    tp_default = TrackingParams(n_particles=n_particles, n_psi=n_psi)
    tp = TrackingParams(n_particles=n_particles, n_psi=n_psi, front_back=False,
                        back_mapping="gp", pose_estimate="mean", gp_tolerance=None)
    default_tracker = VolumeTracker(model, tp_default)
    # The previous release's default: the front-back evidence against every training row
    # (the same computation on a model with one body, e.g. this benchmark's own fit).
    all_rows_tracker = VolumeTracker(model, replace(tp_default, side_rows="all"))
    tracker = VolumeTracker(model, tp)
    dp = settings_of(model).descriptor
    u = _u(seed)

    def sequence(b: int):
        ph = 2 * np.pi * (0.5 + np.arange(n_frames) + 17 * b) / PERIOD
        psi = 0.3 * b + np.radians(1.0) * np.arange(n_frames)
        descs = [describe(body(p, s, u), dp) for p, s in zip(ph, psi, strict=True)]
        obs = [observation_from_descriptor(d, dp.capacity) for d in descs]
        return stack_observations(obs), np.array([usable(d) for d in descs]), psi

    t0 = time.perf_counter()
    if capture_path is None:
        seqs = [sequence(b) for b in range(n_sequences)]
        describe_s = (time.perf_counter() - t0) / (n_sequences * n_frames)
    else:
        cap_frames, cap_valid, cap_psi = capture_frames(capture_path, model)
        n_frames = len(cap_frames)
        describe_s = math.nan  # carving included: not comparable with the describe alone
        one = (stack_observations(cap_frames), cap_valid,
               np.full(n_frames, np.nan) if cap_psi is None else cap_psi)
        seqs = [one] * n_sequences
    obs, valid, psi = seqs[0]
    key = jax.random.key(seed)
    frame = lambda t: jax.tree.map(lambda a: a[t], obs)  # noqa: E731
    frames = [frame(t) for t in range(n_frames)]

    # (1) the jitted step, one call per frame (both configurations).
    def live(trk):
        t0 = time.perf_counter()
        state = trk.init(frames[0], key)
        jax.block_until_ready(trk.step(state, frames[0], True, key))
        compile_s = time.perf_counter() - t0
        times, ests = [], []
        cpu0 = time.process_time()
        for t in range(n_frames):
            t0 = time.perf_counter()
            state, est = trk.step(state, frames[t], bool(valid[t]), key)
            jax.block_until_ready(est)
            times.append(time.perf_counter() - t0)
            ests.append(est)
        cpu = (time.process_time() - cpu0) / n_frames
        heading = np.array([float(e.heading) for e in ests])
        err = np.degrees(np.abs(np.angle(np.exp(1j * (heading - psi)))))[valid]
        reinit = int(sum(bool(e.reinitialised) for e in ests))
        return state, compile_s, 1e3 * statistics.median(times[10:]), cpu, heading, err, reinit

    state, compile_step, step_ms, cpu_step, heading, heading_err, s_re = live(tracker)
    _, d_compile, d_ms, d_cpu, _, d_err, d_re = live(default_tracker)
    _, m_compile, m_ms, m_cpu, _, _, m_re = live(all_rows_tracker)

    # (2) plain numpy, same arrays, same frame.
    p = model_arrays(model, tp)
    pca = model.pose_pca
    npm = {"dyn": _np_gp(model.gpdm.dynamics), "obs": _np_gp(model.gpdm.observation),
           "backmap": _np_gp(model.backmap), "pose_gp": _np_gp(model.pose_gp),
           "nu": float(p["nu"]), "w": float(p["w"]), "dyn_sigma": float(p["dyn_sigma"]),
           "offsets": np.asarray(tp.psi_offsets()), "bins": (dp.nz, dp.na, dp.nr),
           "components": np.asarray(pca.components), "pca_mean": np.asarray(pca.mean)}
    vm = tracker.filter.model
    npm["term"] = vm.params.heading_term
    npm["train_V"] = np.asarray(model.backmap.X)
    aux = {"heading": jnp.float32(0.3), "backmap": jnp.zeros(model.latent_dim, jnp.float32),
           "variance": jnp.float32(0.0), "side": jnp.float32(0.0)}
    P0 = np.asarray(state.particles, np.float64)
    ll_jax, _ = jax.jit(vm.log_likelihood)(tracker.filter.params, jnp.asarray(state.particles),
                                           frames[0], aux)
    ll_np, _ = numpy_log_likelihood(npm, P0, np.asarray(frames[0].keys), int(frames[0].n),
                                    0.3 + npm["offsets"])
    ll_diff = float(np.max(np.abs(np.asarray(ll_jax) - ll_np)))
    if not np.allclose(np.asarray(ll_jax), ll_np, rtol=1e-3, atol=1e-3):
        raise RuntimeError(f"jax and numpy log-likelihoods differ (max {ll_diff})")
    rng = np.random.default_rng(seed)
    P, lw, hd = P0, np.full(n_particles, -math.log(n_particles)), float(heading[0])
    np_times = []
    cpu0 = time.process_time()
    for t in range(numpy_frames):
        t0 = time.perf_counter()
        P, lw, hd, _ = numpy_step(npm, P, lw, hd, np.asarray(frames[t].keys), int(frames[t].n),
                                  rng)
        np_times.append(time.perf_counter() - t0)
    cpu_np = (time.process_time() - cpu0) / numpy_frames
    numpy_ms = 1e3 * statistics.median(np_times)

    # (3) scan + vmap over the sequences.
    all_obs = jax.tree.map(lambda *a: jnp.stack(a), *[s[0] for s in seqs])
    all_valid = np.stack([s[1] for s in seqs])
    keys = jax.random.split(jax.random.key(seed + 1), n_sequences)
    t0 = time.perf_counter()
    jax.block_until_ready(default_tracker.run_batch(all_obs, all_valid, keys))
    compile_batch = time.perf_counter() - t0
    bt = []
    cpu0 = time.process_time()
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(default_tracker.run_batch(all_obs, all_valid, keys))
        bt.append(time.perf_counter() - t0)
    cpu_batch = (time.process_time() - cpu0) / (3 * n_sequences * n_frames)
    batch_s = statistics.median(bt)

    return {
        "machine": machine_info(), "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "model": {"source": str(model_path) if model_path else f"fit_model(N={N_TRAIN}, "
                  f"D={dp.n_features}, d=6, max_iters={iters})", "fit_s": fit_s,
                  "frames": str(capture_path) if capture_path else "procedural performer",
                  "n_train": model.gpdm.observation.n_train, "latent_dim": model.latent_dim,
                  "n_features": dp.n_features},
        "settings": {"n_particles": n_particles, "n_psi": n_psi,
                     "heading_term": npm["term"],
                     "capacity": int(frames[0].keys.shape[0])},
        "describe_ms_per_frame": 1e3 * describe_s,
        "check": {"max_abs_log_lik_diff_jax_vs_numpy": ll_diff,
                  "median_heading_error_deg": float(np.median(heading_err))},
        "step": {"compile_s": compile_step, "median_ms": step_ms, "fps": 1e3 / step_ms,
                 "cpu_ms_per_frame": 1e3 * cpu_step, "frames": n_frames,
                 "reinitialised_frames": s_re,
                 "config": "seed-shaped: one window, back-mapping GP, pose of the mean latent"},
        "step_default": {"compile_s": d_compile, "median_ms": d_ms, "fps": 1e3 / d_ms,
                         "cpu_ms_per_frame": 1e3 * d_cpu, "frames": n_frames,
                         "median_heading_error_deg": float(np.median(d_err)),
                         "reinitialised_frames": d_re,
                         "config": "volpose default: soft-neighbour back-mapping, front-back "
                                   "windows + HMM, pose averaged over 50 particles drawn "
                                   "from the weights"},
        "step_all_rows": {"compile_s": m_compile, "median_ms": m_ms, "fps": 1e3 / m_ms,
                          "cpu_ms_per_frame": 1e3 * m_cpu, "frames": n_frames,
                          "reinitialised_frames": m_re,
                          "config": "volpose default with side_rows='all' (the front-back "
                                    "evidence against every training row)"},
        "training_bodies": int(row_bodies(model).max()) + 1,
        "step_default_over_all_rows_ms": d_ms / m_ms,
        "numpy_loop": {"median_ms": numpy_ms, "fps": 1e3 / numpy_ms,
                       "cpu_ms_per_frame": 1e3 * cpu_np, "frames": numpy_frames},
        "speedup_step_vs_numpy": numpy_ms / step_ms,
        "run_batch": {"compile_s_incl_first_run": compile_batch, "sequences": n_sequences,
                      "frames": n_frames, "median_s": batch_s,
                      "fps": n_sequences * n_frames / batch_s,
                      "cpu_ms_per_frame": 1e3 * cpu_batch},
    }


def _table(r: dict) -> str:
    m, s = r["machine"], r["settings"]
    rows = [
        ("step, volpose default (jitted)", f"{r['step_default']['compile_s']:.2f}",
         r["step_default"]["median_ms"], r["step_default"]["fps"],
         r["step_default"]["cpu_ms_per_frame"]),
        ("step, default, all rows (jitted)", f"{r['step_all_rows']['compile_s']:.2f}",
         r["step_all_rows"]["median_ms"], r["step_all_rows"]["fps"],
         r["step_all_rows"]["cpu_ms_per_frame"]),
        ("step, seed-shaped (jitted)", f"{r['step']['compile_s']:.2f}", r["step"]["median_ms"],
         r["step"]["fps"], r["step"]["cpu_ms_per_frame"]),
        ("numpy per-particle/azimuth loop", "-", r["numpy_loop"]["median_ms"],
         r["numpy_loop"]["fps"], r["numpy_loop"]["cpu_ms_per_frame"]),
        (f"run_batch {r['run_batch']['sequences']} x {r['run_batch']['frames']} (default)",
         f"{r['run_batch']['compile_s_incl_first_run']:.2f}",
         1e3 / r["run_batch"]["fps"], r["run_batch"]["fps"], r["run_batch"]["cpu_ms_per_frame"]),
    ]
    lines = [
        f"tracking benchmark: model {r['model']['source']} (fit {r['model']['fit_s']:.1f} s), "
        f"{s['n_particles']} particles, {s['n_psi']} azimuth candidates, capacity "
        f"{s['capacity']} voxels; frames: {r['model']['frames']}",
        f"machine: {m['cpu_count']} CPUs ({m['cores_available']} available), {m['device']}, "
        f"jax {m['jax']}, XLA_FLAGS={m['xla_flags'] or '(default: XLA multi-threaded)'}, "
        f"{'asynchronous' if m['async_dispatch'] else 'synchronous'} dispatch, "
        f"load average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}",
        "",
        f"{'path':<34}{'compile s':>10}{'median ms/frame':>17}{'frames/s':>11}{'cpu ms/frame':>14}",
    ]
    for name, c, ms, fps, cpu in rows:
        lines.append(f"{name:<34}{c:>10}{ms:>17.3f}{fps:>11.1f}{cpu:>14.3f}")
    lines += ["", f"seed-shaped step vs numpy loop: {r['speedup_step_vs_numpy']:.0f}x (same run; "
              f"log-likelihoods agree to {r['check']['max_abs_log_lik_diff_jax_vs_numpy']:.1e}); "
              f"median heading error {r['check']['median_heading_error_deg']:.1f} deg "
              f"(default {r['step_default']['median_heading_error_deg']:.1f}); "
              f"re-initialised on {r['step_default']['reinitialised_frames']} of "
              f"{r['step_default']['frames']} frames (default), "
              f"{r['step_all_rows']['reinitialised_frames']} (all rows), "
              f"{r['step']['reinitialised_frames']} (seed-shaped); "
              + (f"describe {r['describe_ms_per_frame']:.2f} ms/frame (not in the step)"
                 if math.isfinite(r["describe_ms_per_frame"]) else "frames from the capture"),
              f"default step (front-back evidence from the nearest of "
              f"{r['training_bodies']} training bodies) over all rows': "
              f"{r['step_default_over_all_rows_ms']:.2f}x the time per frame (same run)"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tracking",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="a model file (default: fit one)")
    ap.add_argument("--capture", type=Path, default=None,
                    help="with --model: track this capture's frames (of the dance the model "
                    "was trained on) instead of the procedural performer")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--psi", type=int, default=16, help="azimuth candidates")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--sequences", type=int, default=6)
    ap.add_argument("--numpy-frames", type=int, default=10)
    ap.add_argument("--iters", type=int, default=30, help="fit budget (without --model)")
    ap.add_argument("--save-model", type=Path, default=None, help="save the fitted model here")
    ap.add_argument("--quick", action="store_true", help="60 frames, 2 sequences, 3 numpy frames")
    ap.add_argument("--single-thread", action="store_true",
                    help="volpose's CPU settings (tracker.runtime.configure_cpu) with the "
                    "process, XLA's pool with it, kept to one core")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--async-dispatch", action="store_true",
                    help="keep JAX's asynchronous CPU dispatch (default: synchronous, as the "
                    "volpose command runs; tracker/runtime.py)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.capture is not None and args.model is None:
        print("--capture needs --model (a model trained on that dance)", file=sys.stderr)
        return 2
    if args.capture is not None and not args.capture.is_dir():
        print(f"--capture {args.capture}: not a capture folder", file=sys.stderr)
        return 2
    if args.single_thread and "jax" in sys.modules:
        raise SystemExit("--single-thread must be set before JAX is imported")
    from tracker.runtime import configure_cpu

    configure_cpu(single_thread=args.single_thread, async_dispatch=args.async_dispatch,
                  cores=1 if args.single_thread else None)
    if args.quick:
        args.frames, args.sequences, args.numpy_frames = 60, 2, 3
    r = run(args.model, args.particles, args.psi, args.frames, args.sequences,
            args.numpy_frames, args.iters, args.seed, args.save_model, args.capture)
    print(_table(r))
    if args.out is not None:
        name = "tracking_single_thread.json" if args.single_thread else "tracking.json"
        print(f"wrote {write_json(args.out, name, r)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
