"""Channel planes: (..., C) arrays as contiguous (C, N) planes and back.

numpy's arithmetic over a short last axis (a texture's three channels) is strided: a broadcast
like ``rgb * a[..., None]`` costs about 5x the same product on planes, and a transposed view
passed on slows every later step. The per-texel steps of postprocessing (the colour correction,
the noise estimate) therefore work on planes and interleave once at the end.
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_planes", "from_planes"]


def to_planes(a) -> np.ndarray:
    """Channel planes (C, N) float32, contiguous, of an (..., C) array: always a copy, never a view of ``a``
    (a single texel's planes are contiguous already), so callers may work in place."""
    a = np.asarray(a, np.float32)
    return np.array(a.reshape(-1, a.shape[-1]).T, np.float32, order="C", copy=True)


def from_planes(planes, shape) -> np.ndarray:
    """Channel planes (C, N) back to a contiguous (..., C) float32 array of ``shape``.

    ``cv2.merge``: about 4x cheaper than numpy's transposed copy (1 ms against 5 ms for a
    1024 x 1024 RGB texture).
    """
    import cv2

    planes = np.asarray(planes, np.float32)
    c, n = planes.shape
    if n == 0 or n >= 2 ** 31 or not 1 <= c <= 512:
        return np.ascontiguousarray(planes.T).reshape(shape)
    return np.asarray(cv2.merge([p.reshape(n, 1) for p in planes])).reshape(shape)
