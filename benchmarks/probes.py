"""Probes of what limits accuracy, with the true heading given (``python -m benchmarks.probes``).

Each probe answers one question a change to the tracker would depend on, without tracking, on
the dev protocols only (held-out protocols are never looked at, so nothing chosen from these
figures is tuned on what the bench reports as test):

- **front/back**: with the body turned to its true heading ``h`` and to ``h + pi``, how often
  does a rule prefer the turned body? Rules: ``nearest`` (the tracker's: the squared distance
  to the nearest training descriptor, augmentation rows included), ``odd mean`` (the sign of
  the descriptor's odd part against the training rows' mean odd part; a half turn moves every
  azimuth ring by half its bins, which flips the sign of the odd part, :func:`odd_part`),
  ``odd LDA`` (the same with the mean whitened by the within-pose covariance of the odd part:
  how augmentation bodies differ from the training body on the same frame), ``own odd part
  (EM)`` (:func:`tracker.sides.settle_sides` over the take, started from the nearest rule's
  sides: what ``TrackingParams.settle_sides`` does with the tracker's), ``nearest body``
  (``nearest`` against the rows of the training body nearest the performer so far: what
  ``TrackingParams.side_rows="nearest_body"``, the default, does), ``floor``
  (the offset of the lowest ``FLOOR_BAND`` metres of the hull from the band above, toes point
  forward: the sign of its component along the body's forward direction as the training
  capture shows it, :func:`floor_offset`), and ``dynamics`` (each side's back-mapped latent
  point against the GPDM dynamics' prediction from the same side's previous one: what
  per-side particle clouds weighed by their marginal likelihood would follow). Each as the
  share of usable frames and, in brackets, after summing the evidence over ``WINDOW`` frames.
- **pose**: per-frame regressors on the descriptor at the true heading, mean RMS in degrees
  over the 40 evaluated channels (the bench's headline metric): the mean pose, soft nearest
  training rows (``k = 10``), the tracker's local linear fit (its defaults), and per limb group
  soft nearest rows under a group's own bin weights (each bin weighted by its squared
  correlation with the group's pose features over the training rows, :func:`group_bin_weights`).
- **tilt**: the root's residual rotation (pitch and roll, ``mocap.root_trajectory``), mean
  angle of error in degrees: identity (what volpose writes), the training frames' mean tilt,
  and the mean tilt of the 10 training frames nearest in pose given the true pose (what any
  pose-driven tilt could reach at best).

Run by hand (the captures are cached in DIR with the accuracy bench's; the models are trained
again, 0.5-1 min each here)::

    python -m benchmarks.probes --out DIR [--protocols chicken,salsa]

writes ``probes.json`` and ``probes.md`` in DIR. Figures and their history: docs/results.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._report import write_tables
from tracker.sides import odd_part, settle_sides

__all__ = ["side_scores", "floor_offset", "soft_neighbours", "group_bin_weights",
           "mean_rms_deg", "tilt_pitch_roll", "tilt_error_deg", "run_probes", "probe_tables",
           "FLOOR_BAND", "WINDOW"]

#: The floor probe's two bands above the hull's lowest voxel (metres): the feet below the
#: first edge, the ankles and shins between the two.
FLOOR_BAND = (0.06, 0.16)
#: Frames the windowed shares sum the per-frame evidence over.
WINDOW = 15
#: Soft nearest rows of the pose probes.
NEIGHBOURS = 10


def side_scores(train_V: np.ndarray, copies: np.ndarray, bins: tuple[int, int, int],
                V_true: np.ndarray, V_turned: np.ndarray, *, shrink: float = 0.1,
                bodies: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-frame front/back evidence of the descriptor-only rules, positive where a rule
    prefers the true side.

    Parameters
    ----------
    train_V : (N, D) float
        Training rows in the body frame (the training capture's own first, then augmentation
        bodies').
    copies : (N,) int
        The training frame each row shows (its own index for the capture's rows).
    bins : (nz, na, nr)
    V_true, V_turned : (n, D) float
        Test descriptors turned to the true heading, and to it plus a half turn.
    shrink : float
        Shrinkage of the within-pose covariance towards its mean variance (``odd LDA``).
    bodies : (N,) int, optional
        The body each row shows (:func:`tracker.model_arrays.row_bodies`); with it, the rule
        ``nearest body``: ``nearest`` against the rows of the body whose nearest distance
        (the better of the two sides), summed over the frames so far, is least, as
        ``TrackingParams.side_rows="nearest_body"`` weighs the tracker's sides.

    Returns
    -------
    dict
        ``nearest``: the turned body's nearest squared distance minus the true one's;
        ``odd mean``: the odd part against the rows' mean odd part; ``odd LDA``: against that
        mean whitened by the within-pose covariance (rows minus the row of the frame they
        copy); ``own odd part (EM)``: +-1, the side :func:`tracker.sides.settle_sides` gives
        each frame started from the nearest rule's sides (the frames taken as one take). Each
        ``(n,)``.
    """
    T = np.asarray(train_V, np.float64)

    def distances(V):
        V = np.asarray(V, np.float64)
        return np.maximum((V * V).sum(1)[:, None] - 2.0 * V @ T.T + (T * T).sum(1)[None, :],
                          0.0)

    D_true, D_turned = distances(V_true), distances(V_turned)  # (n, N) each
    A, a = odd_part(T, bins), odd_part(V_true, bins)
    mu = A.mean(axis=0)
    within = A - A[np.asarray(copies)]
    within = within[np.any(within != 0.0, axis=1)]
    if len(within) < 2:  # no augmentation rows: the rows' own spread
        within = A - mu
    S = within.T @ within / len(within)
    S = (1.0 - shrink) * S + shrink * np.trace(S) / len(S) * np.eye(len(S))
    near = D_turned.min(axis=1) - D_true.min(axis=1)
    # The EM of tracker.sides started from the nearest rule's sides, as the tracker's first
    # pass gives it sides.
    start = np.where(near < 0, -1.0, 1.0)
    em = start * np.where(settle_sides(start[:, None] * a, np.ones(len(a), bool)), -1.0, 1.0)
    out = {"nearest": near, "odd mean": a @ mu, "odd LDA": a @ np.linalg.solve(S, mu),
           "own odd part (EM)": em}
    if bodies is not None:
        b = np.asarray(bodies)
        g = np.arange(b.max() + 1)
        per = [np.stack([d[:, b == k].min(axis=1) for k in g], axis=1)
               for d in (D_true, D_turned)]  # (n, G) each
        chosen = np.argmin(np.cumsum(np.minimum(*per), axis=0), axis=1)
        rows = np.arange(len(chosen))
        out["nearest body"] = per[1][rows, chosen] - per[0][rows, chosen]
    return out


def floor_offset(points: np.ndarray, band: tuple[float, float] = FLOOR_BAND) -> np.ndarray:
    """Horizontal offset ``(2,)`` (metres) of the hull's voxels below ``band[0]`` above its
    lowest voxel from those between ``band[0]`` and ``band[1]``: toes point forward of the
    ankles. Zero when either band is empty.

    Parameters
    ----------
    points : (n, 3) float
        Occupied voxel centres, world metres, z up.
    band : (float, float)
    """
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        return np.zeros(2)
    z = p[:, 2] - p[:, 2].min()
    feet, shins = p[z < band[0]], p[(z >= band[0]) & (z < band[1])]
    if len(feet) == 0 or len(shins) == 0:
        return np.zeros(2)
    return feet[:, :2].mean(axis=0) - shins[:, :2].mean(axis=0)


def soft_neighbours(d2: np.ndarray, k: int, temperature: float = 0.1
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest rows ``(n, k)`` of each query and their soft weights ``(n, k)``
    (rows summing to 1): ``exp(-(d2 - d2_min) / (temperature d2_min))``, as the tracker's
    soft back-mapping weighs its rows.

    Parameters
    ----------
    d2 : (n, N) float
        Squared distances of each query to every row.
    k : int
    temperature : float
    """
    k = min(int(k), d2.shape[1])
    idx = np.argsort(d2, axis=1, kind="stable")[:, :k]
    dd = np.take_along_axis(d2, idx, axis=1)
    scale = np.maximum(temperature * dd[:, :1], 1e-300)
    w = np.exp(-(dd - dd[:, :1]) / scale)
    return idx, w / w.sum(axis=1, keepdims=True)


def group_bin_weights(train_V: np.ndarray, features: np.ndarray, columns) -> np.ndarray:
    """One limb group's weight of each descriptor bin ``(D,)``, mean 1: the bin's squared
    correlation with the group's pose features, averaged over them (bins that never vary
    weigh 0).

    Parameters
    ----------
    train_V : (N, D) float
    features : (N, F) float
        The rows' pose features.
    columns : sequence of int
        The group's columns of ``features``.
    """
    V = np.asarray(train_V, np.float64)
    F = np.asarray(features, np.float64)[:, list(columns)]
    sv, sf = V.std(axis=0), F.std(axis=0)
    Vc = np.where(sv > 0, (V - V.mean(axis=0)) / np.where(sv > 0, sv, 1.0), 0.0)
    Fc = np.where(sf > 0, (F - F.mean(axis=0)) / np.where(sf > 0, sf, 1.0), 0.0)
    w = ((Vc.T @ Fc / len(V)) ** 2).mean(axis=1)
    return w / w.mean() if w.mean() > 0 else np.ones_like(w)


def mean_rms_deg(estimate: np.ndarray, truth: np.ndarray) -> float:
    """The headline metric: per-frame RMS over the channels of the wrapped angle differences
    (radians in, degrees out), mean over frames."""
    d = np.mod(np.asarray(estimate) - np.asarray(truth) + np.pi, 2 * np.pi) - np.pi
    return float(np.rad2deg(np.sqrt(np.mean(d * d, axis=1))).mean())


def tilt_pitch_roll(tilt: np.ndarray) -> np.ndarray:
    """Residual root rotations ``Ry(pitch) Rx(roll)`` ``(n, 3, 3)`` -> ``(n, 2)`` radians."""
    t = np.asarray(tilt, np.float64)
    return np.stack([-np.arcsin(np.clip(t[:, 2, 0], -1.0, 1.0)),
                     np.arctan2(t[:, 2, 1], t[:, 2, 2])], axis=1)


def _tilt_matrices(pitch_roll: np.ndarray) -> np.ndarray:
    from mocap.rotations import axis_rotation

    pr = np.rad2deg(np.asarray(pitch_roll, np.float64))
    return axis_rotation("y", pr[:, 0]) @ axis_rotation("x", pr[:, 1])


def tilt_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle ``(n,)`` in degrees of the rotation between rotation matrices ``(n, 3, 3)``."""
    r = np.einsum("nji,njk->nik", a, b)
    c = (np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0
    return np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0)))


def _body_frame(offsets: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World horizontal vectors ``(n, 2)`` in the body frame of each frame's heading (the
    body's +x at azimuth ``heading``)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([offsets[:, 0] * c + offsets[:, 1] * s,
                     -offsets[:, 0] * s + offsets[:, 1] * c], axis=1)


def _windowed_wrong(score: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    s = np.where(valid, score, 0.0)
    summed = np.convolve(s, np.ones(WINDOW), mode="same")
    return (100.0 * float(np.mean(s[valid] < 0)), 100.0 * float(np.mean(summed[valid] < 0)))


def _local_linear(V: np.ndarray, T: np.ndarray, Y: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """The tracker's local linear pose (:func:`tracker._kernels.local_linear` at the
    :class:`TrackingParams` defaults) of each query ``(n, D)``: ``(n, m)``."""
    from functools import partial

    import jax

    from tracker._kernels import local_linear
    from tracker.params import TrackingParams

    p = TrackingParams()
    fit = jax.jit(jax.vmap(partial(local_linear, k=min(p.local_linear_k, len(T)),
                                   ridge=p.local_linear_ridge), in_axes=(0, 0, None, None)))
    return np.asarray(fit(V, d2, T, Y), np.float64)


def _angles(features: np.ndarray) -> np.ndarray:
    c = features.shape[1] // 2
    return np.arctan2(features[:, c:], features[:, :c])


def _probe_capture(model, vm, arrays, train_truths, test, points) -> dict[str, Any]:
    """Every probe on one test capture (see the module docstring)."""
    import jax
    import jax.numpy as jnp

    import mocap
    from tracker._kernels import gp_mean
    from tracker.model_arrays import backmap_targets, row_bodies
    from tracker.volume_model import VolumeObservation

    train_V = np.asarray(model.backmap.X, np.float64)
    X = np.asarray(model.gpdm.latent, np.float64)
    rows_x = backmap_targets(model.backmap)
    copies = np.argmin(((rows_x[:, None, :] - X[None, :, :]) ** 2).sum(-1), axis=1)
    _, heading, tilt = mocap.root_trajectory(test.truth)
    turn = jax.jit(jax.vmap(lambda k, n, h: vm.rotated(VolumeObservation(k, n),
                                                       jnp.stack([h, h + jnp.pi]))))
    V = np.asarray(turn(jnp.asarray(test.keys), jnp.asarray(test.n),
                        jnp.asarray(heading, jnp.float32)), np.float64)
    ok = np.asarray(test.valid, bool)
    out: dict[str, Any] = {"capture": test.spec.name, "usable_frames": int(ok.sum())}

    # Front/back: descriptor rules, then the floor band against the training capture's own
    # mean direction of it in the body frame.
    scores = side_scores(train_V, copies, vm.bins, V[:, 0], V[:, 1], bodies=row_bodies(model))
    off = np.array([floor_offset(p) for p in points["test"]])
    scores["floor"] = _body_frame(off, heading) @ points["train_direction"]
    out["front_back_wrong_pct"] = {k: _windowed_wrong(s, ok) for k, s in scores.items()}
    # Dynamics: each side's back-mapped latent points against the GPDM's prediction from the
    # same side's previous point (what per-side particle clouds would be weighed by).
    back = jax.jit(jax.vmap(lambda k, n, h: vm.candidates(arrays, VolumeObservation(k, n),
                                                          jnp.stack([h, h + jnp.pi]))[0]))
    x = np.asarray(back(jnp.asarray(test.keys), jnp.asarray(test.n),
                        jnp.asarray(heading, jnp.float32)), np.float64)  # (n, 2, q)
    pred = np.asarray(gp_mean(arrays["dyn32"], jnp.asarray(x[:-1].reshape(-1, x.shape[2]),
                                                          jnp.float32))).reshape(x[:-1].shape)
    r = ((x[1:] - pred) ** 2).sum(axis=-1)
    pairs = np.r_[False, ok[1:] & ok[:-1]]
    out["front_back_wrong_pct"]["dynamics"] = _windowed_wrong(np.r_[0.0, r[:, 1] - r[:, 0]],
                                                              pairs)

    # Pose: per-frame regressors at the true heading.
    Z = backmap_targets(model.pose_gp)[copies]  # each row's pose latent
    comps, mean = np.asarray(model.pose_pca.components), np.asarray(model.pose_pca.mean)
    A_rows = _angles(Z @ comps + mean)
    F = np.c_[np.cos(A_rows), np.sin(A_rows)]
    truth = mocap.pose_vector(test.truth)[ok]
    Vq = V[ok, 0]
    d2 = np.maximum((Vq * Vq).sum(1)[:, None] - 2 * Vq @ train_V.T
                    + (train_V * train_V).sum(1)[None], 0.0)
    train_angles = np.concatenate([mocap.pose_vector(m) for m in train_truths])
    mean_f = np.c_[np.cos(train_angles), np.sin(train_angles)].mean(axis=0)
    pose = {"mean pose": mean_rms_deg(np.repeat(_angles(mean_f[None]), len(truth), 0), truth)}
    idx, w = soft_neighbours(d2, NEIGHBOURS)
    pose["nearest rows"] = mean_rms_deg(_angles(np.einsum("nk,nkf->nf", w, F[idx])), truth)
    pose["local linear"] = mean_rms_deg(
        _angles(_local_linear(Vq, train_V, Z, d2) @ comps + mean), truth)
    c = truth.shape[1]
    by_group = np.zeros_like(truth)
    for joints in mocap.LIMB_GROUPS.values():
        chans = [i for i, ch in enumerate(mocap.POSE_CHANNELS) if ch.split(".")[0] in joints]
        wg = group_bin_weights(train_V, F, chans + [i + c for i in chans])
        d2g = np.maximum(((Vq * Vq) @ wg)[:, None] - 2.0 * (Vq * wg) @ train_V.T
                         + ((train_V * train_V) @ wg)[None, :], 0.0)
        idx, w = soft_neighbours(d2g, NEIGHBOURS)
        by_group[:, chans] = _angles(np.einsum("nk,nkf->nf", w, F[idx]))[:, chans]
    pose["per-group rows"] = mean_rms_deg(by_group, truth)
    out["pose_rms_deg"] = pose

    # Tilt: identity, the training mean, the pose's 10 nearest training frames.
    train_tilt = np.concatenate([mocap.root_trajectory(m)[2] for m in train_truths])
    pr = tilt_pitch_roll(train_tilt)
    n = len(tilt)
    d2p = ((np.c_[np.cos(mocap.pose_vector(test.truth)), np.sin(mocap.pose_vector(test.truth))]
            [:, None, :] - np.c_[np.cos(train_angles), np.sin(train_angles)][None]) ** 2).sum(-1)
    near = np.argsort(d2p, axis=1, kind="stable")[:, :NEIGHBOURS]
    out["tilt_error_deg"] = {
        "identity": float(tilt_error_deg(np.broadcast_to(np.eye(3), (n, 3, 3)), tilt).mean()),
        "training mean": float(tilt_error_deg(
            np.repeat(_tilt_matrices(pr.mean(0, keepdims=True)), n, 0), tilt).mean()),
        "nearest poses": float(tilt_error_deg(_tilt_matrices(pr[near].mean(1)), tilt).mean()),
    }
    return out


def _hull_points(capture_dir: Path, voxel: float, progress: bool) -> list[np.ndarray]:
    """Occupied voxel centres of each frame's hull below ``FLOOR_BAND[1]`` above its lowest."""
    from tqdm import tqdm

    from carve.capture import open_capture
    from carve.hull import CarvingParams
    from descriptor.sequence import capture_frames

    cap = open_capture(capture_dir)
    frames = capture_frames(cap, CarvingParams(voxel=voxel), pipeline=True)
    out = []
    try:
        for f in tqdm(frames, total=cap.n_frames, desc=f"hull {capture_dir.name}",
                      unit="frame", disable=not progress):
            p = np.zeros((0, 3)) if f.grid.is_empty else f.grid.points()
            out.append(p[p[:, 2] - p[:, 2].min() < FLOOR_BAND[1]] if len(p) else p)
    finally:
        frames.close()
    return out


def run_probes(ctx, settings, protocols: list[str]) -> dict[str, Any]:
    """Every probe on every test capture of the named dev protocols.

    Parameters
    ----------
    ctx : benchmarks._context.Context
    settings : benchmarks.bench.BenchSettings
    protocols : list of str
        Names of dev protocols of ``settings``.

    Returns
    -------
    dict
        JSON-serialisable: ``protocols`` (name, train captures, one entry per test capture).
    """
    import mocap
    from benchmarks._context import descriptor_key
    from carve.capture import open_capture
    from tracker.params import TrackingParams
    from tracker.volume_model import GPDMVolumeModel

    doc: dict[str, Any] = {"suite": "probes", "settings": settings.label, "protocols": []}
    for name in protocols:
        p = next(q for q in settings.protocols if q.name == name)
        t0 = time.perf_counter()
        train_specs, test_specs = p.captures(settings.width, settings.height, ctx.seed)
        train_dirs = [ctx.capture(s) for s in train_specs]
        test_dirs = [ctx.capture(s) for s in test_specs]
        model, _ = ctx.model(train_dirs, voxel=settings.voxel, max_iters=settings.max_iters)
        tests = ctx.test_sets(list(zip(test_specs, test_dirs, strict=True)),
                              [model])[descriptor_key(model)]
        vm, arrays = GPDMVolumeModel.from_model(model, TrackingParams())
        train_truths = [open_capture(d).ground_truth() for d in train_dirs]
        # The floor band's direction in the body frame, as the training captures show it.
        dirs = []
        for d, truth in zip(train_dirs, train_truths, strict=True):
            _, h, _ = mocap.root_trajectory(truth)
            off = np.array([floor_offset(q) for q in _hull_points(d, settings.voxel,
                                                                  ctx.progress)])
            dirs.append(_body_frame(off, h))
        ref = np.concatenate(dirs).mean(axis=0)
        rows = [_probe_capture(model, vm, arrays, train_truths, t,
                               {"test": _hull_points(d, settings.voxel, ctx.progress),
                                "train_direction": ref})
                for t, d in zip(tests, test_dirs, strict=True)]
        doc["protocols"].append({"name": name, "train": [s.name for s in train_specs],
                                 "tests": rows})
        ctx.clock.record(f"probes {name}", t0)
    return doc


def probe_tables(doc: dict[str, Any]) -> str:
    """Markdown: one table per probe, a row per test capture."""
    caps = [(p["name"], t) for p in doc["protocols"] for t in p["tests"]]
    if not caps:
        return ""
    rules = list(caps[0][1]["front_back_wrong_pct"])
    lines = [f"Front/back with the true heading: share of frames where a rule prefers the body "
             f"turned round, % (in brackets: evidence summed over {WINDOW} frames)", "",
             "| protocol | test capture | " + " | ".join(rules) + " |",
             "|---|---|" + "---:|" * len(rules)]
    for name, t in caps:
        cells = [f"{a:.1f} ({b:.1f})" for a, b in t["front_back_wrong_pct"].values()]
        lines.append(f"| {name} | {t['capture']} | " + " | ".join(cells) + " |")
    for key, title in (("pose_rms_deg", "Pose regressors at the true heading: mean RMS, deg"),
                       ("tilt_error_deg", "Root tilt: mean error, deg")):
        cols = list(caps[0][1][key])
        lines += ["", title, "", "| protocol | test capture | " + " | ".join(cols) + " |",
                  "|---|---|" + "---:|" * len(cols)]
        for name, t in caps:
            lines.append(f"| {name} | {t['capture']} | "
                         + " | ".join(f"{v:.2f}" for v in t[key].values()) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from benchmarks._context import Context
    from benchmarks.bench import full_settings, quick_settings

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True,
                   help="folder for probes.json and probes.md (captures are cached there, as "
                        "the accuracy bench caches them)")
    p.add_argument("--protocols", default=None,
                   help="comma-separated dev protocols (default: every dev protocol)")
    p.add_argument("--quick", action="store_true", help="the quick bench's settings")
    args = p.parse_args(argv)
    settings = quick_settings() if args.quick else full_settings()
    try:
        names = settings.dev_protocols(args.protocols)
    except ValueError as err:
        print(f"{err} (held-out protocols are not probed)", file=sys.stderr)
        return 2
    doc = run_probes(Context(args.out), settings, names)
    write_tables(args.out, "probes", doc, probe_tables(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
