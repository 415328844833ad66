"""Small stacks for the compression tests (woven synthetic material, exact and noise-free)."""

from __future__ import annotations

import functools

import numpy as np

from btfrig.testing.woven import WovenMaterial, h2_directions

#: 12 of the 81 H2 directions, spread over the first three rings
DIR_IDX = [0, 1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 27]


@functools.lru_cache(maxsize=4)
def small_btf(n: int = 16, ndirs: int = 12):
    """(data (V, L, n, n, 3) float32, dirs (V, 3)) with V = L = ``ndirs``."""
    d = h2_directions()[DIR_IDX[:ndirs]]
    x = WovenMaterial(resolution=n, periods=2, steps=24).render(d, d)
    x.setflags(write=False)
    return x, d


def psnr(a, b, rng):
    return 10 * np.log10(rng ** 2 / np.mean((np.asarray(a, np.float64) - b) ** 2))
