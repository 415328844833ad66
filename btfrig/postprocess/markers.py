"""Holder marker detection: ArUco DICT_4X4_50 with sub-pixel corners on linear intensity.

Measured: feeding linear (not gamma-encoded) intensity halves the corner error at
0-60 deg, and SUBPIX refinement is needed for sub-pixel accuracy. ArUco wants 8 bits,
so the linear luminance is scaled (not gamma-encoded) to 0-255; the corners are then
refined once more with ``cv2.cornerSubPix`` on the float32 linear image, which
avoids the 8-bit quantization.
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.holder import ARUCO_DICT, DEFAULT_HOLDER, HolderLayout

log = logging.getLogger(__name__)

__all__ = ["detect_markers", "to_detection_image"]


def to_detection_image(rgb) -> tuple[np.ndarray, np.ndarray]:
    """Linear luminance of camera RGB (H, W, 3) as (uint8 for ArUco, float32 in [0, 1]).

    Scaled so the 99.5th percentile of finite values maps to 1 (255); NaN/Inf become 0.
    """
    rgb = np.asarray(rgb, np.float32)
    lum = rgb.mean(axis=-1) if rgb.ndim == 3 else rgb
    lum = np.where(np.isfinite(lum), lum, 0.0).astype(np.float32)
    finite = lum[lum > 0]
    top = float(np.percentile(finite, 99.5)) if finite.size else 1.0
    f = np.clip(lum / max(top, 1e-12), 0.0, 1.0).astype(np.float32)
    return np.round(f * 255).astype(np.uint8), f


def detect_markers(rgb, *, layout: HolderLayout = DEFAULT_HOLDER, refine: bool = True,
                   min_side_px: float = 8.0) -> dict[int, np.ndarray]:
    """Find the holder's markers in a linear image.

    Parameters
    ----------
    rgb : ndarray (H, W, 3) or (H, W), linear intensity (any scale; NaN allowed)
    layout : HolderLayout
        Only ids ``0 .. layout.n_markers - 1`` are kept; an id seen twice is dropped.
    refine : bool
        Second sub-pixel refinement on the float32 image (see module docstring).
    min_side_px : float
        Markers whose shortest side is below this are dropped (too small to be accurate).

    Returns
    -------
    dict id -> ndarray (4, 2) float64
        Image corners (OpenCV pixel centres) in ArUco order: top-left, top-right,
        bottom-right, bottom-left of the marker as drawn (see ``HolderLayout.marker_corners``).
    """
    import cv2

    img8, f = to_detection_image(rgb)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    params.cornerRefinementMaxIterations = 60
    params.cornerRefinementMinAccuracy = 0.005
    params.minMarkerPerimeterRate = 0.01
    params.polygonalApproxAccuracyRate = 0.05
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT)), params)
    corners, ids, _ = det.detectMarkers(img8)
    out: dict[int, np.ndarray] = {}
    unrefined: dict[int, np.ndarray] = {}
    if ids is None:
        return out
    ids = ids.ravel()
    for mid, c in zip(ids, corners):
        mid = int(mid)
        if mid >= layout.n_markers:
            continue
        if mid in out or np.count_nonzero(ids == mid) > 1:
            out.pop(mid, None)
            log.debug("marker %d seen more than once: dropped", mid)
            continue
        c = c.reshape(4, 2).astype(np.float64)
        sides = np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)
        if sides.min() < min_side_px:
            continue
        if refine:
            cc = refine_corners_by_edges(f, c)
            if cc is not None:  # a second pass starts from better corners, so its profiles are centred
                cc = refine_corners_by_edges(f, cc)
            if cc is None:
                unrefined[mid] = c
                continue
            c = cc
        out[mid] = c
    # ArUco's own corners are up to 3 px off at grazing views: use them only when too few
    # markers could be refined
    if len(out) < 4:
        out.update(unrefined)
    return out


def refine_corners_by_edges(f, c, *, step_px: float = 0.25):
    """Corners (4, 2) re-estimated as intersections of the four sub-pixel marker edges.

    Along each side, intensity profiles across the edge (bilinear samples of the float
    image ``f``) give the mid-level crossing between the black border and the white quiet
    zone; for a step blurred by a symmetric PSF that is the edge itself, with no inward
    bias (unlike a corner detector at acute, foreshortened corners). A total-least-squares
    line through each side's edge points, then adjacent lines intersected. Returns None
    when a side yields too few edge points.
    """
    from scipy.ndimage import map_coordinates

    centre = c.mean(axis=0)
    lines = []
    for k in range(4):
        a, b = c[k], c[(k + 1) % 4]
        d = b - a
        length = float(np.linalg.norm(d))
        d /= length
        n = np.array([d[1], -d[0]])
        if n @ (a - centre) < 0:
            n = -n
        half_width = abs(float(n @ (a - centre)))  # centre to this side = 3 modules
        r = float(np.clip(0.8 * half_width / 3, 1.0, 4.0))
        m = max(int(length * 0.6), 5)
        ts = np.linspace(0.2, 0.8, m) * length
        offs = np.arange(-r, r + 1e-9, step_px)
        pts = a[None, None] + ts[:, None, None] * d + offs[None, :, None] * n
        prof = map_coordinates(f, [pts[..., 1].ravel(), pts[..., 0].ravel()], order=1, mode="nearest")
        prof = prof.reshape(m, len(offs))
        q = max(len(offs) // 4, 1)
        lo = np.median(prof[:, :q], axis=1)
        hi = np.median(prof[:, -q:], axis=1)
        good = hi - lo > 0.05 * max(float(np.max(hi)), 1e-6)
        level = 0.5 * (lo + hi)
        above = prof >= level[:, None]
        j = np.argmax(above, axis=1)  # first sample at or above the mid level
        use = good & above.any(axis=1) & (j > 0)
        rows = np.nonzero(use)[0]
        j = j[rows]
        p0, p1 = prof[rows, j - 1], prof[rows, j]
        sub = offs[j - 1] + (level[rows] - p0) / np.maximum(p1 - p0, 1e-12) * step_px
        edge = a[None] + ts[rows, None] * d[None] + sub[:, None] * n[None]
        if len(edge) < 3:
            return None
        e = edge
        mu = e.mean(axis=0)
        _, _, vt = np.linalg.svd(e - mu)
        lines.append((mu, vt[0]))
    out = np.empty((4, 2))
    for k in range(4):
        (p, u), (q_, w) = lines[(k - 1) % 4], lines[k]
        A = np.stack([u, -w], axis=1)
        if abs(np.linalg.det(A)) < 1e-9:
            return None
        s = np.linalg.solve(A, q_ - p)
        out[k] = p + s[0] * u
    if np.max(np.linalg.norm(out - c, axis=1)) > 3.0:
        return None
    return out
