"""Training-set augmentation: the training motion re-rendered on other bodies and clothes.

A model learned from one performer sees one body and one costume. The descriptor of a slimmer
performer, or of the same dance in a kimono instead of a skirt, moves in ways the model never
saw, and two things break: the front-back decision of the azimuth search (a performer in
other clothes than the training ones can be tracked turned round: docs/results.md, "Measurements
behind the design choices") and the back-mapping to the latent space.

The training capture comes with its ground-truth motion and its calibration, so the studio can
render that same motion, frame for frame, on bodies of other proportions and in other clothes,
through the capture's own cameras: every rendered frame has the pose (and the latent point) of
the real frame it copies. :func:`random_bodies` draws such bodies at random (seeded), each
clothing in turn; :func:`render_motion` renders a motion on one of them.

The bodies are drawn from ranges around the skeleton's own size (not from the studio presets
the demo tests on): height x0.9-1.1, legs and arms x0.94-1.06, girth x0.8-1.4.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from studio.body import Subject, scale_motion
from studio.clothing import CLOTHING, dressed_solids
from studio.render import render_silhouettes

__all__ = ["BODY_RANGES", "random_bodies", "render_motion"]

#: Ranges ``(low, high)`` of the :class:`studio.body.Subject` factors of augmentation bodies.
BODY_RANGES: dict[str, tuple[float, float]] = {
    "scale": (0.9, 1.1),
    "leg": (0.94, 1.06),
    "arm": (0.94, 1.06),
    "girth": (0.8, 1.4),
}

_CHUNK = 8


def random_bodies(n: int, seed: int = 0) -> tuple[tuple[Subject, str], ...]:
    """``n`` random bodies, each with a clothing (:data:`studio.CLOTHING` in turn).

    Parameters
    ----------
    n : int
        Number of bodies (0: none).
    seed : int
        Seeds the draw.

    Returns
    -------
    tuple of (Subject, clothing)
    """
    if n < 0:
        raise ValueError(f"the number of augmentation bodies must be >= 0, got {n}")
    rng = np.random.default_rng([int(seed), 7])
    out = []
    for k in range(n):
        factors = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in BODY_RANGES.items()}
        out.append((Subject(f"augment{k}", description="random augmentation body", **factors),
                    CLOTHING[k % len(CLOTHING)]))
    return tuple(out)


def render_motion(motion, cameras: Sequence, subject: Subject, clothing: str
                  ) -> Iterator[np.ndarray]:
    """Silhouettes of ``motion`` danced by ``subject`` in ``clothing``, frame by frame.

    Parameters
    ----------
    motion : mocap.Motion
        In the capture's world frame (what ``Capture.ground_truth()`` returns).
    cameras : sequence of carve.cameras.Camera
    subject : Subject
    clothing : str

    Yields
    ------
    (n_views, H, W) bool
        One frame's silhouettes (H, W: the largest camera image).
    """
    import mocap

    kin = mocap.forward_kinematics(scale_motion(motion, subject))
    for s in range(0, kin.n_frames, _CHUNK):
        solids = dressed_solids(kin.names, kin.positions[s:s + _CHUNK], subject=subject,
                                clothing=clothing)
        yield from render_silhouettes(cameras, solids)
