"""descriptor: the cylindrical volume descriptor and its batched azimuth rotations.

``describe(grid_or_points, params) -> Descriptor`` (features, empty flag, centroid) and
``rotate(descriptor, psis) -> (n_psi, n_features)``; see :mod:`descriptor.cylindrical`.
"""

from descriptor.cylindrical import Descriptor, DescriptorParams, describe, rotate, rotate_batch

__all__ = ["Descriptor", "DescriptorParams", "describe", "rotate", "rotate_batch"]
