"""The region path of a shot: raw photosites to a normtexture touching only the pixels it needs.

The full-frame path (:func:`btfrig.postprocess.shots.measure_shot` with
``shot_path: full-frame``) demosaics, dark-subtracts and HDR-merges every pixel of every
exposure before it knows where the sample is; at the seed's raw size (3032 x 2008) that
is most of the cost, and the opening covers about a tenth of the frame. Here:

1. each exposure is read undemosaiced (:func:`~btfrig.postprocess.raw.read_bayer`,
   uint16, the cost of the file read);
2. markers are detected on a ``factor``-decimated HDR luminance (block means of the
   photosites, merged like the bracket) and refined at full resolution in small windows
   around each marker (:func:`~btfrig.postprocess.markers.detect_markers_coarse`), where
   the radiance is computed exactly as the full-frame path computes it;
3. from the registration, the window of the frame that the normtexture's samples reach
   (plus the demosaicing neighbourhood) is dark-subtracted, demosaiced, merged and
   resampled once (:meth:`Bracket.radiance`, :func:`~btfrig.postprocess.registration.rectify`
   with ``origin``).

Equality. Inside a window the bilinear demosaic, the saturation mask and the merge are the
same operations on the same values as on the whole frame (the window carries a halo of
:data:`HALO` photosites, cut off afterwards), and ``rectify`` reads the same samples, so the
normtexture is the full-frame path's up to float rounding; the markers differ only in the
start point of the sub-pixel edge refinement (tests/test_pp_region.py, and
``benchmarks/postprocess_accuracy.py`` prints both paths' registration error).

Memory per worker: the exposures' uint16 photosites (2 bytes per pixel each, 12 MB at
6 MP), the decimated luminance, and the window's float32 temporaries (about 60 bytes per
window pixel, the window being the opening's image plus a few pixels); no full-frame
float array is made.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from btfrig.holder import DEFAULT_HOLDER, HolderLayout
from btfrig.postprocess.hdr import merge_exposures
from btfrig.postprocess.raw import BayerRaw, demosaic_bilinear

log = logging.getLogger(__name__)

__all__ = ["Bracket", "Exposure", "HALO", "opening_window"]

#: Photosites around a window that its demosaic (3x3) and saturation dilation (3x3) read.
HALO = 2


@dataclass
class Exposure:
    """One frame of a bracket: its photosites, ``t * g``, and its dark (raw DN above black, scaled by ``dark_factor``)."""

    bayer: BayerRaw
    scale: float
    dark: np.ndarray | None = None
    dark_factor: float = 1.0


class Bracket:
    """A shot's exposures, evaluated on demand where they are needed.

    Parameters
    ----------
    exposures : list of Exposure
        Same raw size and CFA layout.
    noise_floor : float
        As in :func:`~btfrig.postprocess.hdr.merge_exposures` (fraction of full scale).
    """

    def __init__(self, exposures: list[Exposure], *, noise_floor: float):
        if not exposures:
            raise ValueError("Bracket: no exposures")
        shapes = {e.bayer.raw.shape for e in exposures}
        if len(shapes) != 1:
            raise ValueError(f"Bracket: exposures of different raw sizes {sorted(shapes)}")
        for e in exposures:
            if e.dark is not None and e.dark.shape != e.bayer.raw.shape:
                raise ValueError(f"{e.bayer.path}: dark frame shape {e.dark.shape} != raw shape {e.bayer.raw.shape}")
        self.exposures = exposures
        # photosites are integers; only a dark frame can bring a NaN in (checked once, not per window)
        self.finite = all(e.dark is None or _all_finite(e.dark) for e in exposures)
        self.noise_floor = float(noise_floor)
        self.full_scale = exposures[-1].bayer.full_scale

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frame in pixels."""
        h, w = self.exposures[0].bayer.raw.shape
        return w, h

    def radiance(self, x0: int, y0: int, x1: int, y1: int):
        """Merged radiance of the frame window ``[y0:y1, x0:x1]`` (clipped to the frame).

        Returns
        -------
        rgb : ndarray (h, w, 3) float32
            DN/s at unit gain, dark-subtracted, bilinear-demosaiced: the full-frame path's
            values at these pixels.
        valid : ndarray (h, w) bool
        saturated_all : ndarray (h, w) bool
            Clipped (within the demosaic neighbourhood) in every exposure.
        (x0, y0) : the window's clipped origin in frame pixels
        """
        import cv2

        (hx0, hy0, hx1, hy1), inner, (x0, y0) = self._window(x0, y0, x1, y1)
        W, H = self.size
        at_edge = hx0 == 0 or hy0 == 0 or hx1 == W or hy1 == H
        ch = self.exposures[0].bayer.channels(hy0, hx0, hy1 - hy0, hx1 - hx0) if at_edge else None
        imgs, sats, scales = [], [], []
        for e in self.exposures:
            cfa, clip = self._cfa(e, hx0, hy0, hx1, hy1)
            if at_edge:  # the frame edge's reflection changes the weights: the general demosaic
                rgb = demosaic_bilinear(cfa, ch)[inner]
            else:
                rgb = _demosaic_interior(cfa, self.exposures[0].bayer.tile, hy0, hx0, inner)
            imgs.append(rgb)
            sats.append(cv2.dilate(clip, _BOX3).view(bool)[inner])
            scales.append(e.scale)
        rad, valid = merge_exposures(imgs, scales, saturated=sats, full_scale=self.full_scale,
                                     noise_floor=self.noise_floor, assume_finite=self.finite)
        return rad, valid, np.logical_and.reduce(sats), (x0, y0)

    def luminance(self, x0: int, y0: int, x1: int, y1: int):
        """HDR luminance of a window at full resolution: ``(float32 (h, w), (x0, y0))``.

        The 3x3 binomial filter of the photosites weighs R, G, B as 1/4, 1/2, 1/4 at every
        photosite of a Bayer mosaic, so it is a luminance without demosaicing (one filter
        instead of three); its point spread is symmetric, so an edge's mid-level crossing
        stays where it is (what the marker edge refinement needs). Pixels with a clipped
        photosite in their 3x3 neighbourhood are saturated, merged as in :meth:`radiance`.
        """
        import cv2

        (hx0, hy0, hx1, hy1), inner, (x0, y0) = self._window(x0, y0, x1, y1)
        lums, sats, scales = [], [], []
        for e in self.exposures:
            cfa, clip = self._cfa(e, hx0, hy0, hx1, hy1)
            lums.append(cv2.filter2D(cfa, -1, _BINOMIAL, borderType=cv2.BORDER_REFLECT)[inner][..., None])
            sats.append(cv2.dilate(clip, _BOX3).view(bool)[inner])
            scales.append(e.scale)
        lum, _ = merge_exposures(lums, scales, saturated=sats, full_scale=self.full_scale,
                                 noise_floor=self.noise_floor, assume_finite=self.finite)
        return lum[..., 0], (x0, y0)

    def _window(self, x0, y0, x1, y1):
        """The window clipped to the frame, with its halo: (halo box, inner slice, clipped origin)."""
        W, H = self.size
        x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), W), min(int(y1), H)
        if x1 <= x0 or y1 <= y0:
            raise ValueError(f"empty window [{x0}:{x1}, {y0}:{y1}] of a {W}x{H} frame")
        # the halo: the demosaic and the dilation read one photosite around each pixel;
        # where the halo meets the frame edge, the same reflection as the full frame applies
        hx0, hy0, hx1, hy1 = max(x0 - HALO, 0), max(y0 - HALO, 0), min(x1 + HALO, W), min(y1 + HALO, H)
        inner = np.s_[y0 - hy0:y0 - hy0 + (y1 - y0), x0 - hx0:x0 - hx0 + (x1 - x0)]
        return (hx0, hy0, hx1, hy1), inner, (x0, y0)

    @staticmethod
    def _cfa(e, hx0, hy0, hx1, hy1):
        """Photosites above black minus the dark (float32), and the clipped ones (uint8 0/1), of a box."""
        raw = e.bayer.raw[hy0:hy1, hx0:hx1]
        cfa = raw.astype(np.float32)
        cfa -= np.float32(e.bayer.black_level)
        if e.dark is not None:
            d = e.dark[hy0:hy1, hx0:hx1]
            cfa -= d * np.float32(e.dark_factor) if e.dark_factor != 1.0 else d
        return cfa, (raw >= e.bayer.clip_level).view(np.uint8)

    def decimated_luminance(self, factor: int) -> np.ndarray:
        """HDR luminance of ``factor x factor`` photosite blocks, float32 (H // factor, W // factor).

        Each block's mean photosite value (all colours: (R + 2 G + B) / 4 for a 2x2-aligned
        block) is dark-subtracted and merged over the bracket; a block with a clipped
        photosite counts as saturated in that exposure. Block (i, j) is centred on frame
        pixel ``(factor * j + (factor - 1) / 2, factor * i + (factor - 1) / 2)``.
        """
        import cv2

        W, H = self.size
        w, h = W // factor, H // factor
        if w < 1 or h < 1:
            raise ValueError(f"frame {W}x{H} is smaller than the decimation factor {factor}")
        kernel = np.ones((factor, factor), np.uint8)
        lums, sats, scales = [], [], []
        for e in self.exposures:
            raw = e.bayer.raw[:h * factor, :w * factor]
            # block means of the integer photosites, rounded to integers: a 1/2 DN error, harmless for detection
            x = cv2.resize(raw, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
            x -= np.float32(e.bayer.black_level)
            if e.dark is not None:
                x -= _decimated_dark(e.dark, factor) * np.float32(e.dark_factor)
            # block maximum: dilate with the block anchored at its top-left, then take block origins
            top = cv2.dilate(raw, kernel, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)[::factor, ::factor]
            lums.append(x[..., None])
            sats.append(top[:h, :w] >= e.bayer.clip_level)
            scales.append(e.scale)
        rad, _ = merge_exposures(lums, scales, saturated=sats, full_scale=self.full_scale,
                                 noise_floor=self.noise_floor, assume_finite=self.finite)
        return rad[..., 0]


_BOX3 = np.ones((3, 3), np.uint8)
_DARK_CACHE: dict = {}
_FINITE_CACHE: dict = {}


def _all_finite(dark) -> bool:
    """Whether a dark frame has no NaN/Inf, kept for the next shot (a full-frame sum: 8 ms per 6 MP dark)."""
    hit = _FINITE_CACHE.get(id(dark))
    if hit is not None and hit[0] is dark:
        return hit[1]
    ok = bool(np.isfinite(np.sum(dark, dtype=np.float64)))
    if len(_FINITE_CACHE) >= 8:
        _FINITE_CACHE.clear()
    _FINITE_CACHE[id(dark)] = (dark, ok)
    return ok


def _decimated_dark(dark, factor) -> np.ndarray:
    """Block means of a dark frame, kept for the next shot (a run has one dark per exposure time)."""
    import cv2

    hit = _DARK_CACHE.get((id(dark), factor))
    if hit is not None and hit[0] is dark:
        return hit[1]
    h, w = dark.shape[0] // factor, dark.shape[1] // factor
    small = cv2.resize(dark[:h * factor, :w * factor], (w, h), interpolation=cv2.INTER_AREA)
    if len(_DARK_CACHE) >= 8:
        _DARK_CACHE.clear()
    _DARK_CACHE[(id(dark), factor)] = (dark, small)
    return small

_BINOMIAL = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 16
#: Bilinear demosaic kernels divided by their weight (4 at every photosite away from the frame edge).
_K_RB = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 4
_K_G = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32) / 4


def _demosaic_interior(cfa, tile, y0, x0, inner) -> np.ndarray:
    """:func:`~btfrig.postprocess.raw.demosaic_bilinear` of a box that does not touch the frame edge.

    There the normalized convolution's weight is 4 at every photosite for every colour, so
    each channel is one convolution of its photosites (placed by strided copies, no mask
    multiply) with the kernel over 4 -- the same sums divided by a power of two, so the same
    values. Returns the ``inner`` part, (h, w, 3) float32.
    """
    import cv2

    t = np.roll(tile, (-(y0 % 2), -(x0 % 2)), axis=(0, 1))
    out = np.empty(cfa[inner].shape + (3,), np.float32)
    plane = np.empty_like(cfa)
    for c in range(3):
        plane.fill(0.0)
        for i in range(2):
            for j in range(2):
                if t[i, j] == c:
                    plane[i::2, j::2] = cfa[i::2, j::2]
        out[..., c] = cv2.filter2D(plane, -1, _K_G if c == 1 else _K_RB, borderType=cv2.BORDER_REFLECT)[inner]
    return out


def opening_window(reg, *, frame_size, layout: HolderLayout = DEFAULT_HOLDER, region=None, margin_px: int = 3):
    """Frame window ``(x0, y0, x1, y1)`` (pixels, end exclusive) that resampling the opening reads.

    The plane square (the opening, or ``region = (x0, y0, size)`` metres) is mapped through
    the registration along its boundary (a homography maps it to a convex quadrilateral;
    lens distortion bends its sides only slightly, hence the dense boundary and the margin),
    and widened by ``margin_px`` for the bilinear reads.
    """
    from btfrig.postprocess.registration import plane_to_image

    if region is None:
        x0, y0, size = -layout.opening_size / 2, layout.opening_size / 2, layout.opening_size
    else:
        x0, y0, size = region
    u = np.linspace(0.0, 1.0, 65)
    edges = np.concatenate([np.c_[x0 + u * size, np.full_like(u, y0)], np.c_[x0 + u * size, np.full_like(u, y0 - size)],
                            np.c_[np.full_like(u, x0), y0 - u * size], np.c_[np.full_like(u, x0 + size), y0 - u * size]])
    p = plane_to_image(reg, edges)
    if not np.all(np.isfinite(p)):
        W, H = frame_size
        return 0, 0, int(W), int(H)
    W, H = frame_size
    lo = np.floor(p.min(axis=0)) - margin_px
    hi = np.ceil(p.max(axis=0)) + margin_px + 1
    return (int(np.clip(lo[0], 0, W)), int(np.clip(lo[1], 0, H)), int(np.clip(hi[0], 0, W)),
            int(np.clip(hi[1], 0, H)))
