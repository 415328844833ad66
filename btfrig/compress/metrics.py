"""Error metrics for reconstructed BTFs: RMSE, PSNR with an explicit data range, SSIM on tone-mapped images.

All inputs are linear radiance / reflectance factors (float). The PSNR data range is
never guessed from the data inside :func:`psnr`; use :func:`data_range` (the 99.9th
percentile of the reference stack, robust to specular outliers) and pass it.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["rmse", "psnr", "data_range", "tone_map", "ssim"]


def rmse(a, b) -> float:
    """Root-mean-square difference of two arrays of equal shape (float64 accumulation)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"rmse: shapes differ: {a.shape} vs {b.shape}")
    return float(np.sqrt(np.mean((a - b) ** 2)))


def psnr(a, b, *, data_range: float) -> float:
    """Peak signal-to-noise ratio in dB, ``20 log10(data_range / rmse)``; inf for identical inputs.

    Examples
    --------
    >>> round(psnr(np.zeros(4), np.full(4, 0.1), data_range=1.0), 6)
    20.0
    """
    if not (np.isfinite(data_range) and data_range > 0):
        raise ValueError(f"psnr: data_range must be positive and finite, not {data_range}")
    e = rmse(a, b)
    return float("inf") if e == 0 else float(20 * np.log10(data_range / e))


def data_range(x, *, percentile: float = 99.9) -> float:
    """The ``percentile`` of the values of ``x`` (the PSNR peak used by the benchmarks)."""
    return float(np.percentile(np.asarray(x, np.float32), percentile))


def tone_map(x, *, white: float, gamma: float = 2.2) -> np.ndarray:
    """Linear (..., 3) -> display luminance in [0, 1]: ``clip(Y / white) ** (1/gamma)`` (Rec. 709 Y)."""
    x = np.asarray(x, np.float64)
    y = x @ np.array([0.2126, 0.7152, 0.0722])
    return np.clip(y / white, 0, 1) ** (1 / gamma)


def ssim(a, b, *, white: float, sigma: float = 1.5) -> float:
    """Mean SSIM (Wang et al. 2004, Gaussian window) of two (H, W, 3) linear images after :func:`tone_map`."""
    x = tone_map(a, white=white)
    y = tone_map(b, white=white)
    c1, c2 = 0.01 ** 2, 0.03 ** 2

    def g(z):
        return ndimage.gaussian_filter(z, sigma, mode="reflect")

    mx, my = g(x), g(y)
    vx, vy, cxy = g(x * x) - mx * mx, g(y * y) - my * my, g(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(np.mean(s))
