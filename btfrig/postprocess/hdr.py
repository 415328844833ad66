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
                    noise_floor: float = 0.002, assume_finite: bool = False):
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
    assume_finite : bool
        The caller guarantees finite frames (raw photosites minus finite darks): the
        finiteness pass is skipped.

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
        finite = _finite_pixels(x, assume_finite)
        valid = ~np.asarray(saturated[0], bool)
        if finite is not None:
            valid &= finite
        rad = x * np.float32(1.0 / scale[0])
        if finite is not None:
            rad[~finite] = 0.0
        return rad, valid
    # float32 throughout: a 3032 x 2008 bracket is 73 MB per frame. Reductions over the
    # short channel axis (x.max(axis=-1)) are slow in numpy; channel-wise maxima are not.
    num = np.zeros(np.shape(frames[0]), np.float32)
    den = np.zeros(np.shape(frames[0])[:2], np.float32)
    longest = int(np.argmax(scale))
    floor = np.float32(noise_floor * full_scale)
    for x, s, sat in zip(frames, scale, saturated):
        x = np.asarray(x, np.float32)
        finite = _finite_pixels(x, assume_finite)
        xf = x if finite is None else np.where(finite[..., None], x, 0).astype(np.float32)
        ok = _channel_max(xf) >= floor
        ok &= ~np.asarray(sat, bool)
        if finite is not None:
            ok &= finite
        w = ok.astype(np.float32)  # weight t*g on x/(t*g) is weight 1 on x: sum(x) / sum(t g)
        num += w[..., None] * xf
        den += w * np.float32(s)
    pos = den > 0
    rad = np.zeros_like(num)
    np.divide(num, den[..., None], out=rad, where=pos[..., None])
    xl = np.asarray(frames[longest], np.float32)
    dim = ~pos
    dim &= ~np.asarray(saturated[longest], bool)
    fl = _finite_pixels(xl, assume_finite)
    if fl is not None:
        dim &= fl
    if dim.any():
        rad[dim] = xl[dim] / np.float32(scale[longest])
    valid = pos | dim
    return rad, valid


def _finite_pixels(x, assume_finite: bool = False) -> np.ndarray | None:
    """Pixels (H, W) whose every channel is finite, or None when all are (the common case, one pass)."""
    if assume_finite or np.isfinite(np.sum(x, dtype=np.float64)):
        return None
    return np.isfinite(x).all(axis=-1)


def _channel_max(x) -> np.ndarray:
    """Maximum over the last axis, channel by channel (numpy's axis=-1 reduction of 3 is slow)."""
    out = x[..., 0].copy()
    for c in range(1, x.shape[-1]):
        np.maximum(out, x[..., c], out=out)
    return out
