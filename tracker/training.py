"""Training a model from captures (``volpose train``): carve, describe, align, fit.

Every frame of every training capture is carved and described
(:func:`descriptor.sequence.describe_frames`), and its descriptor is turned by minus the
ground-truth heading (the root's yaw) into the body frame, so that the learned latent space
does not depend on which way the performer faces: the tracker's heading search finds the
heading again. The pose vectors are the 40 evaluated channels (``mocap.pose_vector``); the
root's heading comes from the heading search and its position from the hull, so neither is
learned. Frames without a usable hull split a sequence (the GPDM dynamics never jump over a
gap). :func:`gpdm_jax.model.fit_model` then fits every learned stage, and the model file
records the settings (:class:`tracker.settings.ModelSettings`), the skeleton and the joint
set, so tracking needs nothing else.

Augmentation (:attr:`TrainingParams.augment`): the ground-truth motion of each training capture
is also rendered by the studio on random bodies in other clothes (:mod:`studio.augment`)
through the capture's own cameras, every :attr:`TrainingParams.augment_stride`-th frame, then
carved and described like the real frames. Those descriptors join the back-mapping's training
rows (and the tracker's nearest-descriptor heading term), each mapped to the latent point of the
real frame it copies; the GPDM itself is fitted on the real frames only. Without them a
performer in other clothes than the training take's was tracked turned round.
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from carve.hull import CarvingParams
from descriptor.cylindrical import DescriptorParams
from tracker.params import TrainingParams
from tracker.settings import ModelSettings

__all__ = ["TrainingData", "training_data", "train", "skeleton_of", "skeleton_text",
           "NotConvergedWarning"]


class NotConvergedWarning(UserWarning):
    """The GPDM fit ended on its evaluation budget before the optimiser converged."""


@dataclass(frozen=True, slots=True)
class TrainingData:
    """One capture prepared for learning.

    Attributes
    ----------
    descriptors : (n_frames, D) float64
        Body-frame descriptors (turned by minus the true heading).
    poses : (n_frames, 40) float64
        Evaluated joint angles, radians.
    valid : (n_frames,) bool
        Frames with a usable hull.
    root_offset : (3,) float64
        Mean root position relative to the hull centroid, in the body frame.
    skeleton : mocap.Skeleton
    source : str
    fps : float
    augmented : (k, n_frames, D) float64
        Body-frame descriptors of the same frames rendered on ``k`` augmentation bodies
        (:mod:`studio.augment`); ``k = 0`` without augmentation.
    augmented_valid : (k, n_frames) bool
    bodies : tuple of (Subject, clothing)
        The augmentation bodies.
    """

    descriptors: np.ndarray
    poses: np.ndarray
    valid: np.ndarray
    root_offset: np.ndarray
    skeleton: object
    source: str
    fps: float
    augmented: np.ndarray | None = None
    augmented_valid: np.ndarray | None = None
    bodies: tuple = ()

    def segments(self) -> list[tuple[int, int]]:
        """Runs ``[a, b)`` of consecutive valid frames (at least 3 frames each)."""
        runs, start = [], None
        for i, v in enumerate(list(self.valid) + [False]):
            if v and start is None:
                start = i
            elif not v and start is not None:
                if i - start >= 3:
                    runs.append((start, i))
                start = None
        return runs


def training_data(capture, *, carving: CarvingParams | None = None,
                  descriptor: DescriptorParams | None = None, box=None, augment: int = 0,
                  augment_seed: int = 0, augment_stride: int | None = None,
                  progress: bool = True) -> TrainingData:
    """Carve, describe and align every frame of one capture with its ground truth.

    ``augment`` bodies (:func:`studio.augment.random_bodies` seeded by ``augment_seed``) dance
    the ground truth again through the capture's cameras, every ``augment_stride``-th frame
    (default :attr:`TrainingParams.augment_stride`; the other frames' augmented rows are marked
    not valid).
    """
    from tqdm import tqdm

    import mocap
    from carve.capture import open_capture
    from carve.hull import build_tables
    from descriptor.cylindrical import rotate
    from descriptor.sequence import describe_frames

    carving = CarvingParams() if carving is None else carving
    descriptor = DescriptorParams() if descriptor is None else descriptor
    stride = TrainingParams().augment_stride if augment_stride is None else int(augment_stride)
    if stride < 1:
        raise ValueError(f"augment_stride must be >= 1, got {augment_stride}")
    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    truth = cap.ground_truth()
    if truth is None:
        raise ValueError(f"{cap.root}: the capture has no ground truth (poses.amc + skeleton.asf "
                         "or poses.bvh); training needs it")
    poses = mocap.pose_vector(truth)
    root, heading, _ = mocap.root_trajectory(truth)
    tables = build_tables(cap.cameras, box=box, params=carving)
    desc = np.zeros((cap.n_frames, descriptor.n_features))
    valid = np.zeros(cap.n_frames, bool)
    offsets = []
    for f in tqdm(describe_frames(cap.iter_frames(), tables, descriptor, pipeline=True),
                  total=cap.n_frames, desc=f"describe {cap.root.name}", unit="frame",
                  disable=not progress):
        if not f.usable:
            continue
        i, d = f.index, f.descriptor
        valid[i] = True
        desc[i] = rotate(d, np.array([-heading[i]]))[0]
        c, s = np.cos(-heading[i]), np.sin(-heading[i])
        dx, dy, dz = root[i] - d.centroid
        offsets.append([c * dx - s * dy, s * dx + c * dy, dz])
    if not valid.any():
        raise ValueError(f"{cap.root}: no frame has a usable hull; check the silhouettes and the "
                         "calibration (try `volpose carve --preview`)")
    bodies, aug, aug_valid = _augmented(cap, truth, heading, tables, descriptor, augment,
                                        augment_seed, stride, progress)
    return TrainingData(descriptors=desc, poses=poses, valid=valid,
                        root_offset=np.mean(offsets, axis=0), skeleton=truth.skeleton,
                        source=str(cap.root), fps=float(cap.fps), augmented=aug,
                        augmented_valid=aug_valid, bodies=bodies)


def _augmented(cap, truth, heading, tables, params, n: int, seed: int, stride: int,
               progress: bool):
    """Descriptors of the capture's motion on ``n`` random bodies (body frame, like the real)."""
    from tqdm import tqdm

    from descriptor.cylindrical import rotate
    from descriptor.sequence import describe_frames
    from studio.augment import random_bodies, render_motion

    bodies = random_bodies(n, seed)
    out = np.zeros((n, cap.n_frames, params.n_features))
    ok = np.zeros((n, cap.n_frames), bool)
    rendered = np.arange(0, cap.n_frames, stride)
    motion = replace(truth, values=truth.values[rendered]) if stride > 1 else truth
    for k, (subject, clothing) in enumerate(bodies):
        try:
            frames = zip(rendered, render_motion(motion, cap.cameras, subject, clothing),
                         strict=True)
            for f in tqdm(describe_frames(frames, tables, params), total=len(rendered),
                          unit="frame", desc=f"augment {k + 1}/{n} ({clothing})",
                          disable=not progress):
                if f.usable:
                    ok[k, f.index] = True
                    out[k, f.index] = rotate(f.descriptor, np.array([-heading[f.index]]))[0]
        except ValueError as err:  # a skeleton the studio cannot dress
            raise ValueError(f"{cap.root}: cannot render augmentation bodies ({err}); train "
                             "with --augment 0") from err
    return bodies, out, ok


def skeleton_text(skeleton) -> str:
    """The ASF text of a skeleton (stored in the model file)."""
    import mocap

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "skeleton.asf"
        mocap.write_asf(skeleton, path)
        return path.read_text()


def skeleton_of(model):
    """The training subject's skeleton stored in a model file."""
    import mocap

    text = model.metadata.get("skeleton")
    if not text:
        raise ValueError("the model file stores no skeleton; pass --skeleton SKEL.asf")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "skeleton.asf"
        path.write_text(text)
        return mocap.read_asf(path)


def train(captures: Sequence, params: TrainingParams | None = None, *,
          carving: CarvingParams | None = None, descriptor: DescriptorParams | None = None,
          progress: bool = True):
    """Fit a :class:`gpdm_jax.model.Model` on one or more captures with ground truth.

    Parameters
    ----------
    captures : sequence of paths or Capture
        Capture folders (docs/formats.md) with ground truth.
    params : TrainingParams, optional
        GPDM and augmentation settings (default ``TrainingParams()``).
    carving, descriptor : CarvingParams, DescriptorParams, optional
        How the frames are carved and described; recorded in the model, and used again by
        the tracker.
    progress : bool

    Returns
    -------
    gpdm_jax.model.Model
        With ``metadata["settings"]`` (:class:`tracker.settings.ModelSettings`). Warns with
        :class:`NotConvergedWarning` when the evaluation budget ended the GPDM fit.
    """
    import mocap
    from gpdm_jax.model import fit_model

    params = TrainingParams() if params is None else params
    settings = ModelSettings(CarvingParams() if carving is None else carving,
                             DescriptorParams() if descriptor is None else descriptor, params)
    if not captures:
        raise ValueError("give at least one training capture")
    data = [training_data(c, carving=settings.carving, descriptor=settings.descriptor,
                          augment=params.augment, augment_seed=params.seed + 1000 * n,
                          augment_stride=params.augment_stride, progress=progress)
            for n, c in enumerate(captures)]
    descriptors, poses = [], []
    extra_V, extra_index = [], []  # augmented descriptors and the training row each copies
    extra_body = []  # the body of each augmented row: 1, 2, ... over all captures' bodies
    row, first_body = 0, 1
    for d in data:
        for a, b in d.segments():
            descriptors.append(d.descriptors[a:b])
            poses.append(d.poses[a:b])
            for k in range(len(d.bodies)):
                keep = np.flatnonzero(d.augmented_valid[k, a:b])
                extra_V.append(d.augmented[k, a:b][keep])
                extra_index.append(row + keep)
                extra_body.append(np.full(len(keep), first_body + k))
            row += b - a
        first_body += len(d.bodies)
    if not descriptors:
        raise ValueError("no run of 3 or more usable frames in the training captures")
    extra = ((np.concatenate(extra_V), np.concatenate(extra_index)) if extra_V else None)
    metadata = {
        "settings": settings.to_record(),
        "skeleton": skeleton_text(data[0].skeleton),
        "skeleton_name": str(data[0].skeleton.name),
        "joints": list(mocap.EVALUATED_JOINTS),
        "pose_channels": list(mocap.POSE_CHANNELS),
        "root_offset": [float(v) for v in np.mean([d.root_offset for d in data], axis=0)],
        "fps": float(data[0].fps),
        "training": {
            "captures": [d.source for d in data],
            "augment": {
                "bodies_per_capture": params.augment,
                "frame_stride": params.augment_stride,
                "bodies": [{"scale": b.scale, "leg": b.leg, "arm": b.arm, "girth": b.girth,
                            "clothing": cl} for d in data for b, cl in d.bodies],
                "row_bodies": _runs(np.concatenate(extra_body) if extra_body else []),
            },
        },
    }
    model = fit_model(descriptors, poses, latent_dim=params.latent_dim,
                      balanced=params.balanced, max_iters=params.evaluations,
                      optimiser=params.optimiser, seed=params.seed, metadata=metadata,
                      backmap_extra=extra, progress=progress)
    _warn_if_not_converged(model, params)
    return model


def _runs(values) -> list[list[int]]:
    """``values`` as ``[value, count]`` runs: the body of each augmentation row, short enough
    for the model file's metadata (:func:`tracker.model_arrays.row_bodies` reads it back)."""
    out: list[list[int]] = []
    for v in np.asarray(values, int).tolist():
        if out and out[-1][0] == v:
            out[-1][1] += 1
        else:
            out.append([v, 1])
    return out


def _warn_if_not_converged(model, params: TrainingParams) -> None:
    gpdm = model.metadata.get("training", {}).get("stages", {}).get("gpdm", {})
    if gpdm.get("converged") is False:
        warnings.warn(NotConvergedWarning(
            f"the GPDM fit used its whole budget of {params.evaluations} evaluations without "
            "converging; give more (TrainingParams(evaluations=...), volpose train "
            "--evaluations N)"), stacklevel=3)
