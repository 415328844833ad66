"""HDR: merge an exposure bracket into linear radiance (DN per second at unit gain), with validity.

Each exposure ``i`` (dark-subtracted linear RGB ``x_i`` in DN, exposure ``t_i`` s, gain
``g_i``) estimates radiance ``x_i / (t_i g_i)``. The merge is the weighted mean with
weights ``w_i = t_i g_i`` (inverse-variance for read-noise-limited pixels, and it favours
the longer exposure) where the pixel is neither saturated nor under the noise floor,
and 0 elsewhere. A pixel is valid where at least one exposure contributes; where
every exposure is under the floor, the longest exposure is used anyway (a dark
texel is a measurement, not a hole) and the pixel stays valid unless it is non-finite.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["merge_exposures"]


def merge_exposures(frames, exposures_s, *, saturated, gains=None, full_scale: float,
                    noise_floor: float = 0.002):
    """Merge a bracket.

    Parameters
    ----------
    frames : sequence of ndarray (H, W, 3) float32
        Dark-subtracted linear camera RGB in DN.
    exposures_s : sequence of float
        Exposure times, seconds (> 0).
    saturated : sequence of ndarray (H, W) bool
        Clipped pixels of each frame.
    gains : sequence of float, optional
        Linear gains (default 1).
    full_scale : float
        ``white - black`` in DN; ``noise_floor`` is a fraction of it.

    Returns
    -------
    radiance : ndarray (H, W, 3) float32, DN / s at unit gain
    valid : ndarray (H, W) bool
    """
    n = len(frames)
    if n == 0 or len(exposures_s) != n or len(saturated) != n:
        raise ValueError("merge_exposures: frames, exposures_s and saturated must have the same non-zero length")
    gains = [1.0] * n if gains is None else list(gains)
    scale = [float(t) * float(g) for t, g in zip(exposures_s, gains)]
    if min(scale) <= 0 or not np.all(np.isfinite(scale)):
        raise ValueError(f"merge_exposures: exposures and gains must be positive and finite, got {scale}")
    if n == 1:
        x = np.asarray(frames[0], np.float32)
        finite = np.isfinite(x).all(axis=-1)
        valid = finite & ~np.asarray(saturated[0], bool)
        rad = x * np.float32(1.0 / scale[0])
        if not finite.all():
            rad[~finite] = 0.0
        return rad, valid
    # float32 throughout: a 3032 x 2008 bracket is 73 MB per frame
    num = np.zeros(np.shape(frames[0]), np.float32)
    den = np.zeros(np.shape(frames[0])[:2], np.float32)
    longest = int(np.argmax(scale))
    floor = np.float32(noise_floor * full_scale)
    for x, s, sat in zip(frames, scale, saturated):
        x = np.asarray(x, np.float32)
        finite = np.isfinite(x).all(axis=-1)
        xf = x if finite.all() else np.where(finite[..., None], x, 0).astype(np.float32)
        ok = finite & ~np.asarray(sat, bool) & (xf.max(axis=-1) >= floor)
        w = ok.astype(np.float32)  # weight t*g on x/(t*g) is weight 1 on x: sum(x) / sum(t g)
        num += w[..., None] * xf
        den += w * np.float32(s)
    rad = np.zeros_like(num)
    np.divide(num, den[..., None], out=rad, where=den[..., None] > 0)
    xl = np.asarray(frames[longest], np.float32)
    dim = (den == 0) & np.isfinite(xl).all(axis=-1) & ~np.asarray(saturated[longest], bool)
    rad[dim] = xl[dim] / np.float32(scale[longest])
    valid = (den > 0) | dim
    return rad, valid
