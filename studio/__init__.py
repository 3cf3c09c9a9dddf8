"""studio: the studio simulator (bodies, loose clothing, camera ring, silhouette rendering).

Real motion (CMU ASF/AMC or BVH) drives a body of convex solids sized per subject, optionally in
loose clothing; a roof-mounted ring of 8 cameras renders its silhouettes, with seeded noise; the
result is a capture folder (docs/formats.md, "Capture folder"; :func:`studio.synth.synthesize`).

Examples
--------
>>> import studio
>>> sorted(studio.SUBJECTS), studio.CLOTHING
(['average', 'broad', 'petite', 'tall'], ('tight', 'skirt', 'kimono'))
>>> tuple(studio.NOISE_LEVELS)
('none', 'low', 'medium', 'high')

``studio.synth.synthesize(mocap.shipped("05_02.amc"), "capture", frames=(0, 30))`` writes a
capture; ``volpose synth`` is the same call from the shell.
"""

from studio.body import SUBJECTS, Subject, scale_motion
from studio.clothing import CLOTHING, dressed_solids
from studio.noise import NOISE_LEVELS, NoiseLevel, corrupt_masks, jitter_cameras
from studio.render import render_silhouettes
from studio.rig import camera_ring
from studio.solids import Solids

__all__ = [
    "SUBJECTS",
    "Subject",
    "scale_motion",
    "CLOTHING",
    "dressed_solids",
    "NOISE_LEVELS",
    "NoiseLevel",
    "corrupt_masks",
    "jitter_cameras",
    "render_silhouettes",
    "camera_ring",
    "Solids",
]
