"""Raw decoding: a Bayer DNG to linear camera RGB, black-subtracted, with a saturation mask.

Two demosaicing paths:

``"bilinear"`` (default)
    Our own bilinear interpolation over ``raw_image_visible`` in float32 (two 3x3
    convolutions per channel). Exactly linear in the raw values, so dark frames can be
    subtracted before or after it with the same result; fastest.
``"linear"``, ``"ahd"``, ``"dcb"``, ``"vng"``
    LibRaw's algorithms through :func:`rawpy.RawPy.postprocess` with every automatic step
    disabled (``no_auto_bright``, ``gamma=(1, 1)``, ``output_bps=16``,
    ``adjust_maximum_thr=0``, ``user_wb=[1, 1, 1, 1]``, ``output_color=raw``, explicit
    ``user_black``/``user_sat``). LibRaw rescales the 16-bit output by a constant; we undo
    it by measuring the ratio at the red photosites, so the result is in raw DN too.

White balance: none here (unit multipliers). The per-channel gains come from the
white reference in :mod:`btfrig.postprocess.radiometry` (dividing by the white target's
camera RGB is a per-texel white balance), and colour calibration maps the result to sRGB.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["RawFrame", "RawDecodeError", "BayerRaw", "decode_raw", "demosaic_bilinear", "read_bayer", "read_cfa",
           "DEMOSAIC_METHODS"]

DEMOSAIC_METHODS = ("bilinear", "linear", "ahd", "dcb", "vng")
#: A raw value at or above ``white_level - SATURATION_MARGIN * (white - black)`` counts as clipped.
SATURATION_MARGIN = 0.02


class RawDecodeError(ValueError):
    """A raw file is corrupt, truncated or not a Bayer raw; the message names the file."""


@dataclass
class RawFrame:
    """One decoded exposure.

    Attributes
    ----------
    rgb : ndarray (H, W, 3) float32
        Linear camera RGB in raw DN above black (0 = black level, ``white - black`` = clipping).
    saturated : ndarray (H, W) bool
        A photosite within the pixel's 3x3 demosaicing neighbourhood was clipped.
    black_level, white_level : float
        From the file (DNG BlackLevel / WhiteLevel).
    pattern : str
        CFA pattern, e.g. ``"RGGB"``.
    """

    rgb: np.ndarray
    saturated: np.ndarray
    black_level: float
    white_level: float
    pattern: str
    meta: dict = field(default_factory=dict)

    @property
    def full_scale(self) -> float:
        return self.white_level - self.black_level


def _cfa_masks(pattern: np.ndarray, shape) -> np.ndarray:
    """Channel index (0 R, 1 G, 2 B) of every photosite, (H, W) int8, from a 2x2 LibRaw pattern."""
    h, w = shape
    tile = np.where(pattern == 3, 1, pattern).astype(np.int8)  # LibRaw: 0 R, 1 G, 2 B, 3 G2
    return np.tile(tile, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def demosaic_bilinear(cfa, channel) -> np.ndarray:
    """Bilinear demosaicing in float32.

    Parameters
    ----------
    cfa : ndarray (H, W) float
        Linear raw values (black already subtracted).
    channel : ndarray (H, W) int
        Colour of each photosite: 0 R, 1 G, 2 B.

    Returns
    -------
    ndarray (H, W, 3) float32. Each channel is the normalized-convolution average of the
    photosites of that colour in the 3x3 neighbourhood, so it is exactly linear in ``cfa``
    and reproduces the measured value at its own photosite.
    """
    import cv2

    cfa = np.asarray(cfa, np.float32)
    k = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32)
    kg = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32)
    out = np.empty(cfa.shape + (3,), np.float32)
    for c in range(3):
        m = (channel == c).astype(np.float32)
        kk = kg if c == 1 else k
        num = cv2.filter2D(cfa * m, -1, kk, borderType=cv2.BORDER_REFLECT)
        den = cv2.filter2D(m, -1, kk, borderType=cv2.BORDER_REFLECT)
        out[..., c] = num / den
    return out


def _pattern_name(pattern: np.ndarray, desc: bytes) -> str:
    d = desc.decode() if isinstance(desc, bytes) else str(desc)
    return "".join(d[int(i)] for i in pattern.ravel())


def decode_raw(path, *, demosaic: str = "bilinear", dark_cfa=None) -> RawFrame:
    """Decode one raw file (DNG or any LibRaw format) to linear camera RGB.

    Parameters
    ----------
    path : path-like
    demosaic : {"bilinear", "linear", "ahd", "dcb", "vng"}
        See the module docstring.
    dark_cfa : ndarray (H, W) float32, optional
        A dark frame's raw values above black, subtracted photosite by photosite before
        demosaicing (bilinear path) or after it, demosaiced the same way (LibRaw paths).

    Returns
    -------
    RawFrame

    Raises
    ------
    RawDecodeError
        The file is missing, truncated, corrupt or not a Bayer raw (message names it).
    """
    import rawpy

    path = Path(path)
    if demosaic not in DEMOSAIC_METHODS:
        raise ValueError(f"demosaic must be one of {DEMOSAIC_METHODS}, not {demosaic!r}")
    try:
        raw = rawpy.imread(str(path))
    except (rawpy.LibRawError, OSError) as exc:
        raise RawDecodeError(f"{path}: cannot decode raw file ({type(exc).__name__}: {exc})") from None
    with raw:
        try:
            vis = raw.raw_image_visible.astype(np.float32)
            pattern = np.asarray(raw.raw_pattern)
            desc = raw.color_desc
            black = float(np.mean(raw.black_level_per_channel))
            white = float(raw.white_level)
        except (rawpy.LibRawError, ValueError) as exc:
            raise RawDecodeError(f"{path}: cannot read raw data ({exc})") from None
        if pattern is None or pattern.shape != (2, 2):
            raise RawDecodeError(f"{path}: not a 2x2 Bayer raw (pattern {pattern})")
        channel = _cfa_masks(pattern, vis.shape)
        cfa = vis - black
        clip = vis >= white - SATURATION_MARGIN * (white - black)
        if demosaic == "bilinear":
            if dark_cfa is not None:
                cfa = cfa - _check_dark(dark_cfa, cfa.shape, path)
            rgb = demosaic_bilinear(cfa, channel)
        else:
            algo = {"linear": rawpy.DemosaicAlgorithm.LINEAR, "ahd": rawpy.DemosaicAlgorithm.AHD,
                    "dcb": rawpy.DemosaicAlgorithm.DCB, "vng": rawpy.DemosaicAlgorithm.VNG}[demosaic]
            try:
                out = raw.postprocess(demosaic_algorithm=algo, no_auto_bright=True, gamma=(1, 1),
                                      output_bps=16, adjust_maximum_thr=0, user_wb=[1.0, 1.0, 1.0, 1.0],
                                      output_color=rawpy.ColorSpace.raw, user_black=int(round(black)),
                                      user_sat=int(white), use_camera_wb=False, use_auto_wb=False,
                                      no_auto_scale=False)
            except rawpy.LibRawError as exc:
                raise RawDecodeError(f"{path}: LibRaw failed to demosaic ({exc})") from None
            rgb = out.astype(np.float32)
            if rgb.shape[:2] != cfa.shape:
                raise RawDecodeError(f"{path}: LibRaw output {rgb.shape[:2]} != visible raw {cfa.shape}")
            # LibRaw scales by a constant; recover it where red is measured (bright, unclipped)
            sel = (channel == 0) & (cfa > 0.05 * (white - black)) & ~clip
            scale = float(np.median(rgb[..., 0][sel] / cfa[sel])) if sel.sum() > 16 else 65535.0 / white
            rgb /= scale
            if dark_cfa is not None:
                rgb -= demosaic_bilinear(_check_dark(dark_cfa, cfa.shape, path), channel)
    import cv2

    saturated = cv2.dilate(clip.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return RawFrame(rgb=rgb, saturated=saturated, black_level=black, white_level=white,
                    pattern=_pattern_name(pattern, desc), meta={"path": str(path), "demosaic": demosaic})


@dataclass
class BayerRaw:
    """One exposure's undemosaiced photosites, as stored (for the region path of :mod:`.region`).

    Attributes
    ----------
    raw : ndarray (H, W) uint16, read-only by convention
        ``raw_image_visible``, raw DN including the black level (a view into LibRaw's buffer).
    tile : ndarray (2, 2) int8
        Colour (0 R, 1 G, 2 B) of the photosites at (even/odd row, even/odd column).
    black_level, white_level : float
    path : str
    """

    raw: np.ndarray
    tile: np.ndarray
    black_level: float
    white_level: float
    path: str = ""
    _owner: object = field(default=None, repr=False, compare=False)  # the RawPy object owning ``raw``
    @property
    def full_scale(self) -> float:
        return self.white_level - self.black_level

    @property
    def clip_level(self) -> float:
        """Raw DN at or above which a photosite counts as clipped (as in :func:`decode_raw`)."""
        return self.white_level - SATURATION_MARGIN * (self.white_level - self.black_level)

    def channels(self, y0: int, x0: int, h: int, w: int) -> np.ndarray:
        """Colour index (H, W) int8 of the photosites of the window at row ``y0``, column ``x0``."""
        t = np.roll(self.tile, (-(y0 % 2), -(x0 % 2)), axis=(0, 1))
        return np.tile(t, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def read_bayer(path) -> BayerRaw:
    """The visible photosites of a Bayer raw, undecoded (about 0.03 s for 6 MP); errors name the file.

    Raises
    ------
    RawDecodeError
        The file is missing, truncated, corrupt or not a 2x2 Bayer raw.
    """
    import rawpy

    path = Path(path)
    try:
        raw = rawpy.imread(str(path))
    except (rawpy.LibRawError, OSError) as exc:
        raise RawDecodeError(f"{path}: cannot decode raw file ({type(exc).__name__}: {exc})") from None
    try:
        # a view into LibRaw's buffer, not a copy (a strided 12 MB copy per 6 MP frame): the
        # BayerRaw keeps the RawPy object, which owns the buffer, alive as long as it lives
        vis = raw.raw_image_visible
        pattern = raw.raw_pattern
        pattern = None if pattern is None else np.asarray(pattern)
        black = float(np.mean(raw.black_level_per_channel))
        white = float(raw.white_level)
    except (rawpy.LibRawError, ValueError) as exc:
        raw.close()
        raise RawDecodeError(f"{path}: cannot read raw data ({exc})") from None
    if pattern is None or pattern.shape != (2, 2) or vis.dtype != np.uint16:
        raw.close()
        raise RawDecodeError(f"{path}: not a 2x2 Bayer raw (pattern {pattern})")
    return BayerRaw(vis, _cfa_masks(pattern, (2, 2)), black, white, str(path), _owner=raw)


def read_cfa(path) -> np.ndarray:
    """The visible raw values above black, (H, W) float32 (for dark frames); errors name the file."""
    import rawpy

    try:
        with rawpy.imread(str(path)) as raw:
            return raw.raw_image_visible.astype(np.float32) - float(np.mean(raw.black_level_per_channel))
    except (rawpy.LibRawError, OSError) as exc:
        raise RawDecodeError(f"{path}: cannot decode raw file ({type(exc).__name__}: {exc})") from None


def _check_dark(dark, shape, path) -> np.ndarray:
    dark = np.asarray(dark, np.float32)
    if dark.shape != shape:
        raise ValueError(f"{path}: dark frame shape {dark.shape} != raw shape {shape}")
    return dark
