"""Normtexture finishing: linear edge blending for tileability, and preview images.

Edge blending (seed 5.3.3, "linear edgeblending is applied, which reduces the usual
tiling artifacts"): each axis is cross-faded with a copy of itself shifted by half the
texture, with a weight that ramps linearly from 0 at the edge to 1 at ``width`` texels
in. At the edges the texture then shows the shifted copy's interior, which continues
seamlessly across the wrap-around; the size stays the same.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["edge_blend", "fill_invalid", "write_preview", "encode_srgb"]


def edge_blend(texture, valid=None, *, width: int):
    """Linear edge blending over ``width`` texels on every edge (0: unchanged).

    Parameters
    ----------
    texture : ndarray (H, W, C) float
    valid : ndarray (H, W) bool, optional
        A blended texel is valid when both texels it mixes are.
    width : int
        Blend band in texels, at most half the side.

    Returns
    -------
    (texture, valid) of the same shapes and dtype.
    """
    tex = np.asarray(texture)
    val = np.ones(tex.shape[:2], bool) if valid is None else np.asarray(valid, bool)
    if width <= 0:
        return tex, val
    h, w = tex.shape[:2]
    if width > min(h, w) // 2:
        raise ConfigError(f"edge_blend: width {width} > half the texture side {min(h, w) // 2}")
    out = tex.astype(np.float64)
    ok = val.copy()
    for axis, n in ((0, h), (1, w)):
        k = np.arange(n)
        d = np.minimum(k + 0.5, n - 0.5 - k)  # distance of the texel centre from the nearest edge
        a = np.clip(d / width, 0.0, 1.0)
        shape = [1] * out.ndim
        shape[axis] = n
        a = a.reshape(shape)
        shifted = np.roll(out, n // 2, axis=axis)
        out = a * out + (1 - a) * shifted
        mixed = (a.reshape(shape[:2]) < 1)
        ok = ok & (np.roll(ok, n // 2, axis=axis) | ~mixed)
    return out.astype(tex.dtype), ok


#: Above this fraction of invalid texels :func:`fill_invalid` takes the distance transform of the whole texture.
FILL_KDTREE_MAX_FRACTION = 0.25


def fill_invalid(texture, valid) -> np.ndarray:
    """The texture with every invalid texel set to its nearest valid texel's value (float32).

    A normtexture's invalid texels (its border within ``edge_margin_px`` of the opening's edge,
    saturated or non-finite ones) stay invalid in the stack's mask, but their values are no
    longer 0: a BTF made of zeros there shows a black frame wherever it is tiled. Nearest is
    Euclidean; a texture without a valid texel is zeros.

    The nearest valid texel of an invalid one always has an invalid 4-neighbour (the neighbour one
    step towards the invalid texel is nearer to it, so it is not valid). When few texels are invalid
    (at most :data:`FILL_KDTREE_MAX_FRACTION`: a border band, a few saturated texels) only those
    boundary texels are searched (``scipy.spatial.cKDTree``), about 7x cheaper at 1024 x 1024 than
    the distance transform of the whole texture (``scipy.ndimage.distance_transform_edt``), which
    serves the rest. Both are exact; among equidistant texels either may be taken.

    Parameters
    ----------
    texture : ndarray (H, W, C) float
    valid : ndarray (H, W) bool
    """
    from scipy.ndimage import distance_transform_edt

    tex = np.asarray(texture, np.float32)
    valid = np.asarray(valid, bool)
    if valid.all():
        return tex
    if not valid.any():
        return np.zeros_like(tex)
    invalid = ~valid
    if np.count_nonzero(invalid) > FILL_KDTREE_MAX_FRACTION * valid.size:
        ny, nx = distance_transform_edt(invalid, return_distances=False, return_indices=True)
        return tex[ny, nx]
    from scipy.spatial import cKDTree

    iy, ix = np.nonzero(invalid)

    edge = np.zeros_like(invalid)  # valid texels with an invalid 4-neighbour
    edge[1:] |= invalid[:-1]
    edge[:-1] |= invalid[1:]
    edge[:, 1:] |= invalid[:, :-1]
    edge[:, :-1] |= invalid[:, 1:]
    by, bx = np.nonzero(edge & valid)
    _, j = cKDTree(np.column_stack([by, bx])).query(np.column_stack([iy, ix]), workers=1)
    out = tex.copy()
    out[iy, ix] = tex[by[j], bx[j]]
    return out


def encode_srgb(linear) -> np.ndarray:
    """sRGB transfer function of linear values, clipped to [0, 1]."""
    x = np.clip(np.nan_to_num(np.asarray(linear, np.float64)), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def write_preview(path, texture, *, exposure: float = 1.0) -> Path:
    """Write a preview: ``.exr`` keeps linear float32, ``.png`` is sRGB-encoded 8-bit (OpenImageIO)."""
    import OpenImageIO as oiio

    path = Path(path)
    tex = np.asarray(texture, np.float32) * exposure
    if path.suffix.lower() == ".exr":
        data, fmt = tex, oiio.FLOAT
    else:
        data, fmt = np.round(encode_srgb(tex) * 255).astype(np.uint8), oiio.UINT8
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2] if data.ndim == 3 else 1, fmt)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    out = oiio.ImageOutput.create(str(tmp))
    if out is None or not out.open(str(tmp), spec):
        raise OSError(f"{path}: cannot write preview ({oiio.geterror()})")
    out.write_image(np.ascontiguousarray(data))
    out.close()
    tmp.replace(path)
    return path
