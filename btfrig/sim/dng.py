"""A minimal Bayer DNG writer (tifffile) that rawpy / LibRaw read bit-exactly.

Tags (what LibRaw needs to read it): PhotometricInterpretation = CFA (32803), CFARepeatPatternDim, CFAPattern,
BlackLevel, WhiteLevel, DNGVersion, DNGBackwardVersion, UniqueCameraModel, ColorMatrix1,
AsShotNeutral. Data: one uncompressed 16-bit strip image, RGGB. The colour matrix is
informative only (btfrig does its own colour calibration from the chart).
"""

from __future__ import annotations

import io

import numpy as np

from btfrig.fileio import atomic_write_bytes

__all__ = ["dng_bytes", "write_dng", "read_dng_raw"]


def _srational(values):
    out = []
    for v in np.ravel(values):
        out += [int(round(v * 10000)), 10000]
    return out


def dng_bytes(raw: np.ndarray, *, black_level: int, white_level: int, model: str = "btfrig SimCamera",
              color_matrix=None, as_shot_neutral=(1.0, 1.0, 1.0), description: str = "") -> bytes:
    """Encode an RGGB raw image (H, W) uint16 as DNG bytes."""
    import tifffile

    raw = np.ascontiguousarray(raw, np.uint16)
    if raw.ndim != 2 or raw.shape[0] % 2 or raw.shape[1] % 2:
        raise ValueError(f"dng_bytes: raw must be (H, W) with even sides, got {raw.shape}")
    cm = np.eye(3) if color_matrix is None else np.asarray(color_matrix, np.float64)
    tags = [
        (50706, "B", 4, (1, 4, 0, 0), True),  # DNGVersion
        (50707, "B", 4, (1, 1, 0, 0), True),  # DNGBackwardVersion
        (50708, "s", 0, model, True),  # UniqueCameraModel
        (33421, "H", 2, (2, 2), True),  # CFARepeatPatternDim
        (33422, "B", 4, (0, 1, 1, 2), True),  # CFAPattern RGGB
        (50710, "B", 3, (0, 1, 2), True),  # CFAPlaneColor
        (50711, "H", 1, (1,), True),  # CFALayout rectangular
        (50713, "H", 2, (1, 1), True),  # BlackLevelRepeatDim
        (50714, "I", 1, (int(black_level),), True),  # BlackLevel
        (50717, "I", 1, (int(white_level),), True),  # WhiteLevel
        (50721, "2i", 9, _srational(cm), True),  # ColorMatrix1
        (50728, "2I", 3, [x for v in as_shot_neutral for x in (int(round(v * 10000)), 10000)], True),
        (50778, "H", 1, (21,), True),  # CalibrationIlluminant1 = D65
    ]
    buf = io.BytesIO()
    tifffile.imwrite(buf, raw, photometric=32803, compression=None, planarconfig=None,
                     subfiletype=0, extratags=tags, description=description or None, metadata=None)
    return buf.getvalue()


def write_dng(path, raw: np.ndarray, **kwargs) -> None:
    """Write :func:`dng_bytes` atomically to ``path``."""
    atomic_write_bytes(path, dng_bytes(raw, **kwargs))


def read_dng_raw(path) -> np.ndarray:
    """The visible raw image (H, W) uint16 as rawpy/LibRaw reads it (a copy)."""
    import rawpy

    with rawpy.imread(str(path)) as r:
        return np.array(r.raw_image_visible, copy=True)
