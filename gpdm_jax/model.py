"""The saved, composed model: every learned stage in one ``.npz`` file; no math of its own.

:func:`fit_model` fits, from arrays, the GPDM on all training sequences, the back-mapping GP
(descriptor -> latent), the pose PCA and the latent-to-pose GP, and returns a :class:`Model`::

    model = fit_model([V1, V2], [A1, A2], latent_dim=6, metadata={"skeleton": asf_text})
    model.save("model.npz")
    model = Model.load("model.npz")        # identical predictions

File format (``FORMAT_VERSION`` 1): a numpy ``.npz`` written with ``allow_pickle=False`` and read
with ``allow_pickle=False`` (loading never executes code). It holds float64 arrays named
``<stage>.<field>`` (``gpdm.observation.L``, ``backmap.alpha``, ``pose_pca.components``, ...)
and one 0-d unicode array ``header``: JSON with the format name and version, the kernels and
hyperparameter names of each GP, the caller's metadata (descriptor settings, skeleton text, joint
set, training info) and a SHA-256 over the header body and every array (name, dtype, shape,
bytes), so a truncated or tampered file is refused with a ``ValueError`` naming the file. The
file is written atomically (:func:`carve.files.atomic_bytes`).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from carve.files import atomic_bytes
from gpdm_jax.gp import GPPosterior, GPRegression, make_posterior, predict
from gpdm_jax.gpdm import GPDM, GPDMPosterior
from gpdm_jax.kernels import KERNEL_PARTS
from gpdm_jax.poses import PosePCA, PosePCAState

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "Model", "fit_model"]

FORMAT_NAME = "volpose-model"
FORMAT_VERSION = 1
_GP_FIELDS = ("X", "L", "alpha", "y_mean", "output_scale")


@dataclass(frozen=True, slots=True)
class Model:
    """All learned stages, ready for tracking.

    Attributes
    ----------
    gpdm : GPDMPosterior
        Latent dynamics and the latent -> descriptor map (mean, variance).
    backmap : GPPosterior
        Descriptor (D) -> latent (d) GP.
    pose_pca : PosePCAState
        PCA of the (cos, sin) pose features.
    pose_gp : GPPosterior
        Latent (d) -> pose latent (k) GP.
    metadata : dict
        JSON-serialisable: ``descriptor`` settings, ``skeleton`` text, ``joints``, ``training``.
    """

    gpdm: GPDMPosterior
    backmap: GPPosterior
    pose_pca: PosePCAState
    pose_gp: GPPosterior
    metadata: dict = field(default_factory=dict)

    @property
    def latent_dim(self) -> int:
        return self.gpdm.latent_dim

    def descriptor_to_latent(self, V: Any) -> tuple[np.ndarray, np.ndarray]:
        """Back-mapping: descriptors ``(m, D)`` -> latent mean ``(m, d)`` and variance ``(m,)``."""
        mean, var = predict(self.backmap, V)
        return np.asarray(mean), np.asarray(var)

    def latent_to_pose(self, X: Any) -> np.ndarray:
        """Latent ``(m, d)`` -> joint angles ``(m, n_channels)`` radians (GP mean, inverse PCA)."""
        Z = np.asarray(predict(self.pose_gp, X)[0])
        return PosePCA.from_state(self.pose_pca).inverse_transform(Z)

    def summary(self) -> str:
        """Human-readable lines: what was learned and how long each stage took."""
        lines = [
            f"latent dimension {self.latent_dim}, {self.gpdm.observation.n_train} training frames, "
            f"descriptor dimension {self.gpdm.observation.n_outputs}",
        ]
        ev = np.asarray(self.pose_pca.explained_variance)
        k = self.pose_pca.n_components
        kept = float(ev[:k].sum() / ev.sum()) if ev.sum() > 0 else 0.0
        lines.append(f"pose PCA: {k} components keep {100 * kept:.1f}% of the variance")
        training = self.metadata.get("training", {})
        for name, st in training.get("stages", {}).items():
            if name == "gpdm" and "evaluations" in st:
                lines.append(_gpdm_fit_line(st, training.get("max_iters")))
                st = {k: v for k, v in st.items()
                      if k not in _GPDM_FIT_KEYS or isinstance(v, dict)}
            bits = [
                f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                for k, v in st.items()
                if not isinstance(v, dict)
            ]
            if bits:
                lines.append(f"{name}: " + ", ".join(bits))
            for hk, hv in st.items():
                if isinstance(hv, dict):
                    lines.append(f"  {hk}: " + ", ".join(f"{a}={b:.4g}" for a, b in hv.items()))
        return "\n".join(lines)

    # -- file I/O ------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to ``path`` (``.npz``) atomically. Returns the path."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {}
        gps = {}
        for name, post in self._gps().items():
            gps[name] = _gp_to_arrays(name, post, arrays)
        for f in ("mean", "components", "explained_variance"):
            arrays[f"pose_pca.{f}"] = np.asarray(getattr(self.pose_pca, f), dtype=np.float64)
        body = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "gps": gps,
            "metadata": self.metadata,
        }
        body_json = json.dumps(body, sort_keys=True, allow_nan=False)
        header = json.dumps({"body": body_json, "sha256": _digest(body_json, arrays)})
        buf = io.BytesIO()
        np.savez(buf, header=np.array(header), **arrays)
        return atomic_bytes(path, buf.getvalue(), fsync=True)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Model:
        """Read a model written by :meth:`save`.

        Raises
        ------
        FileNotFoundError
            No such file.
        ValueError
            Not a volpose model, another format version, truncated, or modified.
        """
        path = Path(path)
        if not path.is_file():
            what = "is a folder, not a model file" if path.is_dir() else "no such model file"
            raise FileNotFoundError(f"{path}: {what}; train one with `volpose train`")
        fix = "re-create it with `volpose train`"
        arrays = _read_arrays(path)
        try:
            header = json.loads(str(arrays.pop("header")))
            body_json = header["body"]
            body = json.loads(body_json)
            if not isinstance(body, dict):
                raise TypeError(f"the header body is a {type(body).__name__}, not a mapping")
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}: model header is unreadable ({exc}); {fix}") from exc
        if body.get("format") != FORMAT_NAME:
            raise _not_a_model(path, f"format {body.get('format')!r}")
        if body.get("version") != FORMAT_VERSION:
            raise ValueError(
                f"{path}: model format version {body.get('version')!r}, this volpose reads "
                f"version {FORMAT_VERSION}; {fix}"
            )
        if header.get("sha256") != _digest(body_json, arrays):
            raise ValueError(f"{path}: checksum mismatch (the file was modified or damaged); {fix}")
        try:
            gps = {name: _gp_from_arrays(name, spec, arrays) for name, spec in body["gps"].items()}
            pose_pca = PosePCAState(
                mean=arrays["pose_pca.mean"],
                components=arrays["pose_pca.components"],
                explained_variance=arrays["pose_pca.explained_variance"],
            )
            return cls(
                gpdm=GPDMPosterior(
                    observation=gps["gpdm.observation"], dynamics=gps["gpdm.dynamics"]
                ),
                backmap=gps["backmap"],
                pose_pca=pose_pca,
                pose_gp=gps["pose_gp"],
                metadata=body.get("metadata", {}),
            )
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{path}: model file is incomplete ({exc}); {fix}") from exc

    def _gps(self) -> dict[str, GPPosterior]:
        return {
            "gpdm.observation": self.gpdm.observation,
            "gpdm.dynamics": self.gpdm.dynamics,
            "backmap": self.backmap,
            "pose_gp": self.pose_gp,
        }


#: Keys of the GPDM stage record that :func:`_gpdm_fit_line` reports.
_GPDM_FIT_KEYS = ("iterations", "evaluations", "evaluation_budget", "converged",
                  "objective_start", "objective", "compile_s", "run_s")


def _gpdm_fit_line(st: dict, budget: int | None) -> str:
    """What the GPDM fit did, in the terms of its budget (objective-and-gradient evaluations)."""
    budget = st.get("evaluation_budget", budget)
    used = f"{st['evaluations']}" + (f" of {budget}" if budget is not None else "")
    steps = f" ({st['iterations']} accepted steps)" if "iterations" in st else ""
    if st.get("converged"):
        how = f"converged after {used} objective-and-gradient evaluations{steps}"
    else:
        how = (f"{used} objective-and-gradient evaluations{steps}: the budget ended the fit "
               "before it converged")
    bits = [f"gpdm: {how}"]
    if "objective_start" in st and "objective" in st:
        bits.append(f"objective {st['objective_start']:.6g} -> {st['objective']:.6g}")
    if "compile_s" in st and "run_s" in st:
        bits.append(f"compile {st['compile_s']:.1f} s, run {st['run_s']:.1f} s")
    return "; ".join(bits)


def _digest(body_json: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(body_json.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class _NotAModel(ValueError):
    """A file that is not a volpose model at all (not a damaged one)."""


def _not_a_model(path: Path, why: str) -> _NotAModel:
    return _NotAModel(f"{path}: not a volpose model file ({why}); train one with `volpose train`")


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of the model file ``path``, read without unpickling anything.

    A file that is not an ``.npz`` archive, or holds no ``header``, or holds arrays of Python
    objects (which only pickle could read) is refused as not a model file; a damaged archive as
    truncated or corrupt. Messages never suggest loading with pickle.
    """
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        kind = "an empty file" if not magic else "not a .npz archive"
        raise _not_a_model(path, kind)
    damaged = (
        f"{path}: not a readable model file (truncated or corrupt: {{}}); "
        "re-create it with `volpose train`"
    )
    arrays: dict[str, np.ndarray] = {}
    try:
        # Open the file ourselves so it is closed even when np.load fails half-way.
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as npz:
            names = list(npz.files)
            if "header" not in names:
                hint = ": a descriptor file from `volpose describe`" if (
                    "descriptors" in names) else ""
                shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
                raise _not_a_model(path, f"no header; it holds {shown or 'no arrays'}{hint}")
            for name in names:
                try:
                    arrays[name] = npz[name]
                except ValueError as exc:
                    if "pickle" not in str(exc) and "Object arrays" not in str(exc):
                        raise
                    raise _not_a_model(
                        path, f"array {name!r} holds Python objects, which no model file "
                        "does") from None
    except _NotAModel:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        reason = "unreadable archive" if "pickle" in str(exc) else str(exc) or type(exc).__name__
        raise ValueError(damaged.format(reason)) from exc
    return arrays


def _gp_to_arrays(name: str, post: GPPosterior, arrays: dict[str, np.ndarray]) -> dict:
    for f in _GP_FIELDS:
        arrays[f"{name}.{f}"] = np.asarray(getattr(post, f), dtype=np.float64)
    names = []
    for part in post.kernel:
        for hp in KERNEL_PARTS[part]:
            arrays[f"{name}.params.{part}.{hp}"] = np.asarray(
                post.params[part][hp], dtype=np.float64
            )
            names.append(f"{part}.{hp}")
    return {"kernel": list(post.kernel), "params": names}


def _gp_from_arrays(name: str, spec: dict, arrays: dict[str, np.ndarray]) -> GPPosterior:
    kernel = tuple(spec["kernel"])
    params: dict[str, dict[str, Any]] = {}
    for part in kernel:
        if part not in KERNEL_PARTS:
            raise ValueError(f"unknown kernel part {part!r} in {name}")
        params[part] = {
            hp: jnp.asarray(arrays[f"{name}.params.{part}.{hp}"]) for hp in KERNEL_PARTS[part]
        }
    f = {k: jnp.asarray(arrays[f"{name}.{k}"]) for k in _GP_FIELDS}
    return GPPosterior(kernel=kernel, params=params, **f)


def _log_params(params: dict) -> dict[str, float]:
    return {f"{part}.{k}": float(v) for part, d in params.items() for k, v in d.items()}


def fit_model(
    descriptors: Sequence[Any],
    poses: Sequence[Any],
    *,
    latent_dim: int = 6,
    balanced: bool = True,
    max_iters: int = 1000,
    optimiser: str = "lbfgs",
    seed: int = 0,
    metadata: dict | None = None,
    progress: bool = True,
    gp_max_iters: int = 200,
    gp_optimiser: str = "bfgs",
    pose_variance: float = 0.95,
    dyn_noise_floor: float = 1e-4,
    backmap_noise: float = 0.5,
    pose_noise: float = 0.3,
    backmap_extra: tuple[Any, Any] | None = None,
    backmap_fit_points: int = 600,
) -> Model:
    """Fit every learned stage from arrays.

    Parameters
    ----------
    descriptors : list of (n_i, D) arrays
        One array per training sequence (frames in time order).
    poses : list of (n_i, n_channels) arrays
        Joint angles (radians) of the same frames.
    latent_dim : int
        GPDM latent dimension d.
    balanced : bool
        Balanced GPDM (dynamics weighted by D/d).
    max_iters : int
        GPDM optimiser budget, in evaluations of the objective and its gradient (not accepted
        steps: a line search may take several evaluations per step). Whether the fit converged
        before the budget ran out is recorded (see Returns).
    optimiser : {"lbfgs", "bfgs", "cg", "gd"}
        GPDM optimiser.
    seed : int
        Seeds the GPDM initial jitter and the GP initialisation subsamples.
    metadata : dict or None
        JSON-serialisable: ``descriptor`` (settings), ``skeleton`` (text), ``joints``,
        ``training`` (merged with what this function records).
    progress : bool
        tqdm bars per stage.
    gp_max_iters : int
        Budget for each GP's hyperparameters.
    gp_optimiser : str
        Optimiser of the back-mapping and latent-to-pose GP hyperparameters.
    pose_variance : float
        Fraction of the pose variance the PCA keeps.
    dyn_noise_floor : float
        GPDM dynamics noise floor (see :class:`gpdm_jax.gpdm.GPDM`).
    backmap_noise, pose_noise : float
        Noise floors of the back-mapping and latent-to-pose GPs, as fractions of the mean
        variance of their outputs. Consecutive training frames are near-duplicates, so the
        marginal likelihood alone drives the noise to ~0 and the GPs interpolate every frame;
        on descriptors of *other* performers that over-fits badly (docs/results.md).
    backmap_extra : (V_extra (m, D), index (m,) int) or None
        More inputs of the back-mapping GP only (augmentation, :mod:`studio.augment`): row
        ``i`` is a descriptor of training frame ``index[i]`` (a row of the concatenated
        ``descriptors``) seen on another body, mapped to that frame's latent point. The GPDM
        is fitted on ``descriptors`` alone.
    backmap_fit_points : int
        The back-mapping GP's hyperparameters are fitted on at most this many of its inputs
        (a seeded subsample when there are more: the cost of each evaluation grows as the cube
        of the count), then the GP is conditioned on all of them.

    Returns
    -------
    Model
        ``metadata["training"]["stages"]`` records each stage; the GPDM's
        (``stages["gpdm"]``) holds ``evaluations`` (objective-and-gradient evaluations used),
        ``evaluation_budget`` (``max_iters``), ``iterations`` (accepted steps) and
        ``converged``: True when the optimiser's own termination test ended the fit, False
        when the budget did.
    """
    if len(descriptors) == 0 or len(descriptors) != len(poses):
        raise ValueError(
            f"give one pose array per descriptor array (got {len(descriptors)} and {len(poses)})"
        )
    Vs = [np.asarray(v, dtype=np.float64) for v in descriptors]
    As = [np.asarray(a, dtype=np.float64) for a in poses]
    for i, (v, a) in enumerate(zip(Vs, As, strict=True)):
        if v.ndim != 2 or a.ndim != 2 or v.shape[0] != a.shape[0]:
            raise ValueError(
                f"sequence {i}: descriptors {v.shape} and poses {a.shape} must be (n_i, D) and "
                "(n_i, n_channels) with the same n_i"
            )
    if len({v.shape[1] for v in Vs}) != 1 or len({a.shape[1] for a in As}) != 1:
        raise ValueError("all sequences must have the same descriptor and pose dimensions")
    meta = json.loads(json.dumps(metadata or {}, allow_nan=False))  # fail early if not JSON
    lengths = [v.shape[0] for v in Vs]
    segments = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    V, A = np.concatenate(Vs), np.concatenate(As)
    extra = None if backmap_extra is None else _check_extra(backmap_extra, V)
    stages: dict[str, dict] = {}

    gpdm = GPDM(
        latent_dim,
        balanced=balanced,
        optimiser=optimiser,
        max_iters=max_iters,
        seed=seed,
        dyn_noise_floor=dyn_noise_floor,
        progress=progress,
    ).fit(V, segments)
    stages["gpdm"] = {
        "iterations": gpdm.n_iter_,  # accepted optimiser steps
        "evaluations": gpdm.n_evals_,  # objective-and-gradient evaluations
        "evaluation_budget": int(max_iters),
        # The optimiser's own termination test fired; False: the budget ended the fit.
        "converged": bool(gpdm.converged_),
        "objective_start": float(gpdm.history_[0]),
        "objective": gpdm.neg_log_posterior_,
        "compile_s": gpdm.compile_s_,
        "run_s": gpdm.run_s_,
        "obs_params": gpdm.obs_params_,
        "dyn_params": gpdm.dyn_params_,
    }
    X = gpdm.latent_

    t0 = time.perf_counter()
    V_map, X_map = V, X
    if extra is not None:
        V_map, X_map = np.concatenate([V, extra[0]]), np.concatenate([X, X[extra[1]]])
    fit_rows = np.arange(len(V_map))
    if len(V_map) > backmap_fit_points:
        fit_rows = np.sort(np.random.default_rng([seed, 3]).choice(
            len(V_map), backmap_fit_points, replace=False))
    backmap = GPRegression(
        ("rbf", "white"),
        optimiser=gp_optimiser,
        max_iters=gp_max_iters,
        noise_floor=backmap_noise * float(np.mean(np.var(X, axis=0))),
        seed=seed,
        progress=progress,
    ).fit(V_map[fit_rows], X_map[fit_rows])
    backmap_posterior = backmap.posterior()
    if len(fit_rows) < len(V_map):
        backmap_posterior = make_posterior(("rbf", "white"), backmap.params_, V_map, X_map,
                                           y_mean=X_map.mean(axis=0), jitter=backmap.jitter)
    stages["backmap"] = _gp_stage(backmap, time.perf_counter() - t0)
    stages["backmap"].update(points=len(V_map), fit_points=len(fit_rows))

    pca = PosePCA(pose_variance).fit(A)
    ratio = pca.explained_variance_ratio_
    stages["pose_pca"] = {
        "components": pca.n_components_,
        "variance_kept": float(ratio[: pca.n_components_].sum()),
    }
    t0 = time.perf_counter()
    Z = pca.transform(A)
    pose_gp = GPRegression(
        ("rbf", "white"),
        optimiser=gp_optimiser,
        max_iters=gp_max_iters,
        noise_floor=pose_noise * float(np.mean(np.var(Z, axis=0))),
        seed=seed,
        progress=progress,
    ).fit(X, Z)
    stages["pose_gp"] = _gp_stage(pose_gp, time.perf_counter() - t0)

    training = dict(meta.get("training", {}))
    training.update(
        {
            "sequences": lengths,
            "latent_dim": latent_dim,
            "balanced": balanced,
            "optimiser": optimiser,
            "max_iters": max_iters,
            "backmap_noise": backmap_noise,
            "pose_noise": pose_noise,
            "seed": seed,
            "stages": stages,
            "objective_history": [float(f) for f in gpdm.history_],
        }
    )
    meta["training"] = training
    meta = json.loads(json.dumps(meta, allow_nan=False))
    return Model(
        gpdm=gpdm.posterior(),
        backmap=backmap_posterior,
        pose_pca=pca.state_,
        pose_gp=pose_gp.posterior(),
        metadata=meta,
    )


def _check_extra(backmap_extra, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V_extra = np.asarray(backmap_extra[0], dtype=np.float64)
    index = np.asarray(backmap_extra[1], dtype=np.int64)
    if V_extra.ndim != 2 or V_extra.shape[1] != V.shape[1] or index.shape != (len(V_extra),):
        raise ValueError(f"backmap_extra must be (m, {V.shape[1]}) descriptors and (m,) "
                         f"indices; got {V_extra.shape} and {index.shape}")
    if index.size and (index.min() < 0 or index.max() >= len(V)):
        raise ValueError(f"backmap_extra indices must lie in [0, {len(V)})")
    if not np.all(np.isfinite(V_extra)):
        raise ValueError("backmap_extra descriptors must be finite")
    return V_extra, index


def _gp_stage(gp: GPRegression, wall_s: float) -> dict:
    return {
        "iterations": gp.n_iter_,
        "objective_start": float(gp.history_[0]),
        "objective": float(gp.history_[-1]),
        "compile_s": gp.compile_s_,
        "run_s": gp.run_s_,
        "wall_s": wall_s,
        "params": _log_params(gp.params_),
    }
