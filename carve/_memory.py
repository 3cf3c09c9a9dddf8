"""Host buffers that XLA:CPU can take without a copy.

XLA:CPU adopts a host array's memory only when its data starts on an :data:`ALIGNMENT`-byte
boundary; numpy's own allocations are only 16-byte aligned, so JAX copies them on every
transfer. Both the capture reader (silhouettes decoded straight into such a buffer) and the
carving kernel's input use :func:`aligned_empty`. This module imports nothing of volpose's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["ALIGNMENT", "aligned_empty"]

#: Byte alignment at which XLA:CPU takes a host array without copying it.
ALIGNMENT = 64


def aligned_empty(shape: Sequence[int], dtype=bool) -> np.ndarray:
    """An uninitialised C-ordered array whose data starts on an :data:`ALIGNMENT` boundary.

    Parameters
    ----------
    shape : sequence of int
    dtype : numpy dtype
        Default bool (silhouettes).

    Returns
    -------
    ndarray
        Writeable, C-contiguous, ``shape`` and ``dtype``; a view into a slightly larger buffer.
    """
    dtype = np.dtype(dtype)
    n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.empty(n + ALIGNMENT, dtype=np.uint8)
    start = -raw.ctypes.data % ALIGNMENT
    return raw[start:start + n].view(dtype).reshape(tuple(shape))
