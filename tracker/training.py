"""Training a model from captures (``volpose train``): carve, describe, align, fit.

For every training capture each frame is carved and described, and its descriptor is turned by
minus the ground-truth heading (the root's yaw) into the body frame, so that the learned latent
space does not depend on which way the performer faces: the tracker's azimuth search finds the
heading again. The pose vectors are the 40 evaluated channels (``mocap.pose_vector``); the root's
heading comes from the azimuth search and its position from the hull, so neither is learned.
Frames with an empty or degenerate hull split a sequence (the GPDM dynamics never jump over a
gap). :func:`gpdm_jax.model.fit_model` then fits every learned stage; the model file records the
descriptor and carving settings, the skeleton and the joint set, so tracking needs nothing else.

Augmentation (``augment=k``, default :data:`DEFAULT_AUGMENT`): the ground-truth motion of each
training capture is also rendered by the studio on ``k`` random bodies in each clothing in turn
(:mod:`studio.augment`), through the capture's own cameras, then carved and described like the
real frames. Those descriptors join the back-mapping GP's training set (and the tracker's
nearest-descriptor heading term), each mapped to the latent point of the real frame it copies;
the GPDM itself is fitted on the real frames only. On the demo's chicken dance the performer
in other clothes (petite, kimono) was tracked turned round without augmentation (heading error
170 degrees, 14.2 degrees RMS) and is not with it (6.4 degrees heading, 11.2 RMS: ``volpose
demo``'s table before and after); ``volpose bench`` compares the seed's unaugmented model.
The bodies dance every :data:`DEFAULT_AUGMENT_STRIDE`-th frame only (``augment_stride``):
at 30 fps neighbouring frames add little. Measured on ``volpose bench``'s full captures (the
same models, the tracker's soft-neighbour search restricted to every 2nd augmented row, a
script not shipped): mean RMS chicken 11.21/10.87/11.64 -> 11.19/10.94/11.70 degrees, salsa
16.42/17.27/17.10 -> 16.49/17.29/17.20, high noise 13.36 -> 13.22, at 25-35% more frames/s
in batch evaluation, and half the rendering time of training.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = ["TrainingData", "training_data", "train", "skeleton_of", "DEFAULT_AUGMENT",
           "DEFAULT_AUGMENT_STRIDE"]

#: Augmentation bodies per training capture of :func:`train` and ``volpose train``.
DEFAULT_AUGMENT = 4
#: The augmentation bodies dance every this many-th frame of the training capture.
DEFAULT_AUGMENT_STRIDE = 2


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


def training_data(capture, *, voxel: float = 0.02, bins: tuple[int, int, int] = (5, 16, 2),
                  max_missing: int = 0, box=None, augment: int = 0, augment_seed: int = 0,
                  augment_stride: int = DEFAULT_AUGMENT_STRIDE,
                  progress: bool = True) -> TrainingData:
    """Carve, describe and align every frame of one capture with ground truth.

    ``augment`` bodies (:func:`studio.augment.random_bodies` seeded by ``augment_seed``) dance
    the ground truth again through the capture's cameras, every ``augment_stride``-th frame
    (see the module docstring; the other frames' augmented rows are marked not valid). The stride's
    default is :func:`train`'s, so that asking for augmentation here gives the rows that
    ``volpose train`` would learn from.
    """
    from tqdm import tqdm

    import mocap
    from carve.capture import open_capture
    from carve.hull import build_tables, carve
    from descriptor.cylindrical import DescriptorParams, describe, rotate
    from tracker.tracking import MIN_SURFACE_VOXELS

    cap = capture if hasattr(capture, "iter_frames") else open_capture(capture)
    truth = cap.ground_truth()
    if truth is None:
        raise ValueError(f"{cap.root}: the capture has no ground truth (poses.amc + skeleton.asf "
                         "or poses.bvh); training needs it")
    poses = mocap.pose_vector(truth)
    root, heading, _ = mocap.root_trajectory(truth)
    params = DescriptorParams(*bins)
    tables = build_tables(cap.cameras, box=box, voxel=voxel)
    desc = np.zeros((cap.n_frames, params.n_features))
    valid = np.zeros(cap.n_frames, bool)
    offsets = []
    for i, sil in tqdm(cap.iter_frames(), total=cap.n_frames, desc=f"describe {cap.root.name}",
                       unit="frame", disable=not progress):
        d = describe(carve(sil, tables, max_missing=max_missing), params)
        if d.empty or d.n_surface < MIN_SURFACE_VOXELS:
            continue
        valid[i] = True
        desc[i] = rotate(d, np.array([-heading[i]]))[0]
        c, s = np.cos(-heading[i]), np.sin(-heading[i])
        dx, dy, dz = root[i] - d.centroid
        offsets.append([c * dx - s * dy, s * dx + c * dy, dz])
    if not valid.any():
        raise ValueError(f"{cap.root}: no frame has a usable hull; check the silhouettes and the "
                         "calibration (try `volpose carve --preview`)")
    if int(augment_stride) < 1:
        raise ValueError(f"augment_stride must be >= 1, got {augment_stride}")
    bodies, aug, aug_valid = _augmented(cap, truth, heading, tables, params, augment,
                                        augment_seed, max_missing, int(augment_stride), progress)
    return TrainingData(descriptors=desc, poses=poses, valid=valid,
                        root_offset=np.mean(offsets, axis=0), skeleton=truth.skeleton,
                        source=str(cap.root), fps=float(cap.fps), augmented=aug,
                        augmented_valid=aug_valid, bodies=bodies)


def _augmented(cap, truth, heading, tables, params, n: int, seed: int, max_missing: int,
               stride: int, progress: bool):
    """Descriptors of the capture's motion on ``n`` random bodies (body frame, like the real)."""
    from tqdm import tqdm

    from carve.hull import carve
    from descriptor.cylindrical import describe, rotate
    from studio.augment import random_bodies, render_motion
    from tracker.tracking import MIN_SURFACE_VOXELS

    bodies = random_bodies(n, seed)
    out = np.zeros((n, cap.n_frames, params.n_features))
    ok = np.zeros((n, cap.n_frames), bool)
    rendered = np.arange(0, cap.n_frames, stride)
    motion = replace(truth, values=truth.values[rendered]) if stride > 1 else truth
    for k, (subject, clothing) in enumerate(bodies):
        try:
            frames = render_motion(motion, cap.cameras, subject, clothing)
            for i, sil in zip(rendered, tqdm(frames, total=len(rendered), unit="frame",
                                             desc=f"augment {k + 1}/{n} ({clothing})",
                                             disable=not progress), strict=True):
                d = describe(carve(sil, tables, max_missing=max_missing), params)
                if d.empty or d.n_surface < MIN_SURFACE_VOXELS:
                    continue
                ok[k, i] = True
                out[k, i] = rotate(d, np.array([-heading[i]]))[0]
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


def train(captures: Sequence[str | os.PathLike], *, latent_dim: int = 6, balanced: bool = True,
          max_iters: int = 300, optimiser: str = "lbfgs", seed: int = 0, voxel: float = 0.02,
          bins: tuple[int, int, int] = (5, 16, 2), max_missing: int = 0,
          augment: int = DEFAULT_AUGMENT, augment_stride: int = DEFAULT_AUGMENT_STRIDE,
          progress: bool = True):
    """Fit a :class:`gpdm_jax.model.Model` on one or more captures with ground truth.

    Parameters
    ----------
    captures : sequence of paths
        Capture folders (DESIGN.md section 3) with ground truth.
    latent_dim, balanced, max_iters, optimiser, seed :
        GPDM settings (see :func:`gpdm_jax.model.fit_model`).
    voxel, bins, max_missing :
        Carving and descriptor settings, recorded in the model.
    augment : int
        Augmentation bodies per capture (see the module docstring; 0: none). Seeded by
        ``seed``.
    augment_stride : int
        The bodies dance every this many-th frame (default :data:`DEFAULT_AUGMENT_STRIDE`).
    progress : bool

    Returns
    -------
    gpdm_jax.model.Model
    """
    import mocap
    from gpdm_jax.model import fit_model

    if not captures:
        raise ValueError("give at least one training capture")
    data = [training_data(c, voxel=voxel, bins=bins, max_missing=max_missing, augment=augment,
                          augment_seed=seed + 1000 * n, augment_stride=augment_stride,
                          progress=progress)
            for n, c in enumerate(captures)]
    descriptors, poses = [], []
    extra_V, extra_index = [], []  # augmented descriptors and the training row each copies
    row = 0
    for d in data:
        for a, b in d.segments():
            descriptors.append(d.descriptors[a:b])
            poses.append(d.poses[a:b])
            for k in range(len(d.bodies)):
                keep = np.flatnonzero(d.augmented_valid[k, a:b])
                extra_V.append(d.augmented[k, a:b][keep])
                extra_index.append(row + keep)
            row += b - a
    if not descriptors:
        raise ValueError("no run of 3 or more usable frames in the training captures")
    extra = ((np.concatenate(extra_V), np.concatenate(extra_index)) if extra_V else None)
    nz, na, nr = bins
    from descriptor.cylindrical import DescriptorParams

    dp = DescriptorParams(nz, na, nr)
    metadata = {
        "descriptor": {"nz": nz, "na": na, "nr": nr, "r_max": dp.r_max,
                       "radius_edges": None if dp.radius_edges is None else list(dp.radius_edges),
                       "voxel": voxel, "max_missing": max_missing},
        "skeleton": skeleton_text(data[0].skeleton),
        "skeleton_name": str(data[0].skeleton.name),
        "joints": list(mocap.EVALUATED_JOINTS),
        "pose_channels": list(mocap.POSE_CHANNELS),
        "root_offset": [float(v) for v in np.mean([d.root_offset for d in data], axis=0)],
        "fps": float(data[0].fps),
        "training": {
            "captures": [d.source for d in data],
            "augment": {
                "bodies_per_capture": int(augment),
                "frame_stride": int(augment_stride),
                "bodies": [{"scale": b.scale, "leg": b.leg, "arm": b.arm, "girth": b.girth,
                            "clothing": cl} for d in data for b, cl in d.bodies],
            },
        },
    }
    return fit_model(descriptors, poses, latent_dim=latent_dim, balanced=balanced,
                     max_iters=max_iters, optimiser=optimiser, seed=seed, metadata=metadata,
                     backmap_extra=extra, progress=progress)
