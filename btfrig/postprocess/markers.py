"""Holder marker detection: ArUco DICT_4X4_50 with sub-pixel corners on linear intensity.

Measured: feeding linear (not gamma-encoded) intensity halves the corner error at
0-60 deg, and SUBPIX refinement is needed for sub-pixel accuracy. ArUco wants 8 bits,
so the linear luminance is scaled (not gamma-encoded) to 0-255; the corners are then
refined once more with ``cv2.cornerSubPix`` on the float32 linear image, which
avoids the 8-bit quantization.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from btfrig.holder import DEFAULT_HOLDER, HolderLayout

log = logging.getLogger(__name__)

__all__ = ["detect_markers", "detect_markers_coarse", "detect_markers_pyramid", "to_detection_image",
           "refine_marker", "refine_corners_by_edges", "FIRST_PASS_ROWS", "MIN_MARKER_BLOCKS"]


def to_detection_image(rgb) -> tuple[np.ndarray, np.ndarray]:
    """Linear luminance of camera RGB (H, W, 3) as (uint8 for ArUco, float32 in [0, 1]).

    Scaled so the 99.5th percentile of finite values maps to 1 (255); NaN/Inf become 0.
    """
    img8, f, _ = _detection_image(rgb)
    return img8, f


def _detection_image(rgb):
    """:func:`to_detection_image` and the white point it divided by."""
    rgb = np.asarray(rgb, np.float32)
    lum = rgb.mean(axis=-1) if rgb.ndim == 3 else rgb
    lum = np.where(np.isfinite(lum), lum, 0.0).astype(np.float32)
    top = _white_point(lum)
    f = np.clip(lum / top, 0.0, 1.0).astype(np.float32)
    return np.round(f * 255).astype(np.uint8), f, top


def _white_point(lum) -> float:
    finite = lum[lum > 0]
    return max(float(np.percentile(finite, 99.5)) if finite.size else 1.0, 1e-12)


def _aruco(img8, layout, min_side_px):
    """ArUco corners (id -> (4, 2) float64) of ids ``< layout.n_markers`` seen once, sides >= min_side_px."""
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    params.cornerRefinementMaxIterations = 60
    params.cornerRefinementMinAccuracy = 0.005
    params.minMarkerPerimeterRate = 0.01
    params.polygonalApproxAccuracyRate = 0.05
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.aruco_dict)), params)
    corners, ids, _ = det.detectMarkers(img8)
    out: dict[int, np.ndarray] = {}
    if ids is None:
        return out
    ids = ids.ravel()
    for mid, c in zip(ids, corners):
        mid = int(mid)
        if mid >= layout.n_markers or np.count_nonzero(ids == mid) > 1:
            if mid < layout.n_markers:
                log.debug("marker %d seen more than once: dropped", mid)
            continue
        c = c.reshape(4, 2).astype(np.float64)
        sides = np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)
        if sides.min() >= min_side_px:
            out[mid] = c
    return out


def detect_markers_coarse(small, *, factor: int, luminance_at, layout: HolderLayout = DEFAULT_HOLDER,
                          min_side_px: float = 8.0, window_margin_px: int | None = None) -> dict[int, np.ndarray]:
    """Markers found on a decimated image and refined at full resolution in small windows.

    Parameters
    ----------
    small : ndarray (h, w) float32
        Linear luminance decimated by block means of ``factor x factor`` pixels: block
        (i, j) is centred on full-resolution pixel ``factor * (j, i) + (factor - 1) / 2``.
    factor : int
    luminance_at : callable ``(x0, y0, x1, y1) -> (lum (h, w) float32, (x0, y0))``
        Full-resolution linear luminance of a frame window (end exclusive, clipped to the
        frame), and the window's clipped origin.
    min_side_px : float
        In full-resolution pixels, as :func:`detect_markers`.
    window_margin_px : int, optional
        Pixels around a marker's coarse corners that its window includes (default
        ``2 factor + 8``: the coarse corners' error plus the edge profiles' reach).

    Returns
    -------
    dict id -> ndarray (4, 2) float64, full-resolution corners as :func:`detect_markers` returns.

    Notes
    -----
    The full-resolution windows are scaled by the decimated image's white point, as
    :func:`detect_markers` scales the whole frame; the edge refinement starts from the
    scaled-up coarse corners (a first pass accepting a shift of up to ``2 factor + 2`` px)
    and runs once more from its own result, as :func:`detect_markers` does from ArUco's
    full-resolution corners.
    """
    refined, unrefined, _, _ = _coarse_level(small, factor, (0, 0), luminance_at, layout, min_side_px, min_side_px,
                                             window_margin_px)
    if len(refined) < 4:  # as detect_markers: unrefined corners only when too few markers could be refined
        refined.update(unrefined)
    return refined


def _coarse_level(small, factor, origin, luminance_at, layout, min_side_px, accept_side_px, window_margin_px=None,
                  skip=frozenset()):
    """One level: ``(refined, unrefined, deferred ids, smallest foreshortening cos(theta) of a marker)``.

    Markers with a side under ``accept_side_px`` are deferred; ids in ``skip`` (found by a
    coarser level) are not refined again.
    """
    img8, _, top = _detection_image(small)
    coarse = _aruco(img8, layout, min_side_px / factor)
    margin = 2 * factor + 8 if window_margin_px is None else int(window_margin_px)
    out: dict[int, np.ndarray] = {}
    unrefined: dict[int, np.ndarray] = {}
    deferred: set = set()
    aspect = 1.0
    for mid, c in coarse.items():
        c = c * factor + (factor - 1) / 2.0 + np.asarray(origin, np.float64)
        sides = np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)
        # foreshortening: the singular values of the diagonals' matrix are in the ratio cos(theta)
        sv = np.linalg.svd(np.stack([c[2] - c[0], c[3] - c[1]], axis=1), compute_uv=False)
        aspect = min(aspect, float(sv[1] / max(sv[0], 1e-9)))
        if mid in skip:
            continue
        if sides.min() < accept_side_px:
            deferred.add(mid)
            continue
        lo, hi = np.floor(c.min(axis=0)) - margin, np.ceil(c.max(axis=0)) + margin + 1
        lum, (x0, y0) = luminance_at(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
        f = np.clip(np.where(np.isfinite(lum), lum, 0.0) / top, 0.0, 1.0).astype(np.float32)
        o = np.array([x0, y0], np.float64)
        cc = refine_marker(f, c - o, max_shift_px=2.0 * factor + 2.0)
        if cc is None:
            unrefined[mid] = c
            continue
        out[mid] = cc + o
    return out, unrefined, deferred, aspect


#: A marker is accepted from a decimated level only when its shortest side spans this many blocks
#: (about 2.7 per module of the 6-module marker; measured at 6 MP: at 14 blocks (75 deg, 4x) one corner of 32
#: starts the refinement too far off, at 18 (70 deg) all are good).
MIN_MARKER_BLOCKS = 16
#: Foreshortening of a marker (cos of its view angle) below which a view counts as grazing (66 deg).
GRAZING_ASPECT = 0.4


def detect_markers_pyramid(decimated_at, *, factor: int, luminance_at, layout: HolderLayout = DEFAULT_HOLDER,
                           min_side_px: float = 8.0) -> dict[int, np.ndarray]:
    """Markers from the coarsest decimation that shows them well, refined at full resolution.

    Parameters
    ----------
    decimated_at : callable ``(factor, window) -> (small, (x0, y0))``
        The linear luminance decimated by ``factor`` (>= 2: the whole frame, origin (0, 0);
        1: the full-resolution luminance of ``window = (x0, y0, x1, y1)`` or the whole frame
        when None, and its origin).
    factor : int
        The first (coarsest) decimation; each further level halves it, down to 1.
    luminance_at : callable
        As :func:`detect_markers_coarse`.

    Returns
    -------
    dict id -> (4, 2) full-resolution corners, as :func:`detect_markers`.

    Notes
    -----
    A level is followed by a finer one while a marker it saw is too small there
    (:data:`MIN_MARKER_BLOCKS`) or could not be refined, or while markers are missing in a
    grazing view (a marker seen foreshortened below :data:`GRAZING_ASPECT`: the missing ones
    are likely too small to decode) and the level found some the previous one had not. A
    marker hidden by the rim in a steeper view costs nothing. The full-resolution level reads only the box
    around what the coarser levels saw. Frontal to about 60 deg, the first level (4x at
    6 MP) sees all markers; grazing views cost one or two finer levels.
    """
    found: dict[int, np.ndarray] = {}
    fallback: dict[int, np.ndarray] = {}
    seen: list = []
    previous = None
    while True:
        window = None
        if factor == 1 and seen:
            pts = np.concatenate(seen)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            pad = 0.5 * (hi - lo) + 64
            window = (int(lo[0] - pad[0]), int(lo[1] - pad[1]), int(hi[0] + pad[0]) + 1, int(hi[1] + pad[1]) + 1)
        small, origin = decimated_at(factor, window)
        accept = min_side_px if factor == 1 else MIN_MARKER_BLOCKS * factor
        refined, unrefined, deferred, aspect = _coarse_level(small, factor, origin, luminance_at, layout, min_side_px,
                                                             accept, skip=frozenset(found))
        new = {k: v for k, v in refined.items() if k not in found}
        found.update(new)
        for k, v in unrefined.items():
            fallback.setdefault(k, v)
        seen += list(refined.values()) + list(unrefined.values())
        pending = (deferred | set(unrefined)) - set(found)
        # missing markers are worth a finer level only in a grazing view (foreshortened markers)
        missing = layout.n_markers - len(found) and aspect < GRAZING_ASPECT
        if factor == 1 or not (pending or (missing and (previous is None or new))):
            break
        previous, factor = factor, max(factor // 2, 1)
    if len(found) < 4:
        found.update({k: v for k, v in fallback.items() if k not in found})
    return found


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
    img8, f = to_detection_image(rgb)
    out: dict[int, np.ndarray] = {}
    unrefined: dict[int, np.ndarray] = {}
    for mid, c in _aruco(img8, layout, min_side_px).items():
        if refine:
            cc = refine_marker(f, c)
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


#: Profiles per side of the first edge-refinement pass (None: all, as the second pass). The first pass
#: only places the second pass's profiles: measured at 6 MP (8 markers, 45 deg), the second pass moves
#: corners by at most 0.05 px from a full first pass and 0.0003 px more in a third, and with 16 first-pass
#: rows the final corners are within 0.0005 px of two full passes (tests/test_pp_markers.py).
FIRST_PASS_ROWS: int | None = 16


def refine_marker(f, c, *, max_shift_px: float = 3.0, first_pass_rows: int | None = None):
    """A marker's sub-pixel corners: two passes of :func:`refine_corners_by_edges`, or None.

    The first pass, from rough corners (ArUco's, or a decimated level's scaled up), accepts a
    shift of up to ``max_shift_px`` and uses at most ``first_pass_rows`` profiles per side
    (default :data:`FIRST_PASS_ROWS`); the second starts from its result, so its profiles are
    centred on the edges, and uses them all. ``first_pass_rows=0`` means all in both passes
    (the reference the fast first pass is tested against).
    """
    rows = FIRST_PASS_ROWS if first_pass_rows is None else (int(first_pass_rows) or None)
    cc = refine_corners_by_edges(f, c, max_shift_px=max_shift_px, max_rows=rows)
    if cc is not None:
        cc = refine_corners_by_edges(f, cc)
    return cc


def refine_corners_by_edges(f, c, *, step_px: float = 0.25, max_shift_px: float = 3.0, max_rows: int | None = None):
    """Corners (4, 2) re-estimated as intersections of the four sub-pixel marker edges.

    Along each side, intensity profiles across the edge (bilinear samples of the float
    image ``f``) give the mid-level crossing between the black border and the white quiet
    zone; for a step blurred by a symmetric PSF that is the edge itself, with no inward
    bias (unlike a corner detector at acute, foreshortened corners). A total-least-squares
    line through each side's edge points, then adjacent lines intersected. Returns None
    when a side yields too few edge points or a corner moves more than ``max_shift_px``.

    ``max_rows`` keeps at most that many of a side's profiles (one per 1/0.6 px of its
    middle 60 %), evenly spread: what a first pass from rough corners needs, whose result
    only places the second pass's profiles (see :func:`refine_marker`). The samples of all
    four sides are taken in one bilinear gather.
    """
    c = np.asarray(c, np.float64)
    centre = c.mean(axis=0)
    sides, xs, ys = [], [], []
    for k in range(4):  # scalar geometry in Python floats: a 2-vector's numpy call costs more than its maths
        ax, ay = float(c[k, 0]), float(c[k, 1])
        dx, dy = float(c[(k + 1) % 4, 0]) - ax, float(c[(k + 1) % 4, 1]) - ay
        length = math.hypot(dx, dy)
        dx, dy = dx / length, dy / length
        nx, ny = dy, -dx
        side = nx * (ax - centre[0]) + ny * (ay - centre[1])
        if side < 0:
            nx, ny = -nx, -ny
        half_width = abs(side)  # centre to this side = 3 modules
        r = min(max(0.8 * half_width / 3, 1.0), 4.0)
        m = max(int(length * 0.6), 5)
        ts = (0.2 + 0.6 / (m - 1) * np.arange(m)) * length  # np.linspace(0.2, 0.8, m) * length
        if max_rows is not None and m > max_rows:
            ts = ts[np.round(np.linspace(0, m - 1, max(int(max_rows), 3))).astype(np.intp)]
        offs = np.arange(-r, r + 1e-9, step_px)
        # (rows, samples) coordinates, x and y apart: the same sums as a + t d + o n per point
        xs.append(((ax + ts[:, None] * dx) + offs[None, :] * nx).ravel())
        ys.append(((ay + ts[:, None] * dy) + offs[None, :] * ny).ravel())
        sides.append((ax, ay, dx, dy, nx, ny, ts, offs))
    samples = _bilinear(f, np.concatenate(xs), np.concatenate(ys))
    lines = []
    start = 0
    for ax, ay, dx, dy, nx, ny, ts, offs in sides:
        prof = samples[start:start + ts.size * offs.size].reshape(ts.size, offs.size)
        start += ts.size * offs.size
        q = max(len(offs) // 4, 1)
        lo = _row_median(prof[:, :q])
        hi = _row_median(prof[:, -q:])
        good = hi - lo > 0.05 * max(float(hi.max()), 1e-6)
        level = 0.5 * (lo + hi)
        above = prof >= level[:, None]
        j = np.argmax(above, axis=1)  # first sample at or above the mid level
        use = good & above.any(axis=1) & (j > 0)
        rows = np.nonzero(use)[0]
        if len(rows) < 3:
            return None
        j = j[rows]
        p0, p1 = prof[rows, j - 1], prof[rows, j]
        sub = offs[j - 1] + (level[rows] - p0) / np.maximum(p1 - p0, 1e-12) * step_px
        t = ts[rows]
        ex, ey = ax + t * dx + sub * nx, ay + t * dy + sub * ny
        mx, my = float(ex.sum()) / len(ex), float(ey.sum()) / len(ey)
        ex, ey = ex - mx, ey - my
        # total least squares: the principal axis of the 2x2 scatter [[sxx, sxy], [sxy, syy]] (the SVD's
        # first right vector), in closed form
        sxx, syy, sxy = float(ex @ ex), float(ey @ ey), float(ex @ ey)
        ang = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
        lines.append((mx, my, math.cos(ang), math.sin(ang)))
    out = np.empty((4, 2))
    for k in range(4):
        (px, py, ux, uy), (qx, qy, wx, wy) = lines[(k - 1) % 4], lines[k]
        # p + s u = q + s' w: Cramer's rule on [u, -w] (s, s') = q - p
        det = -ux * wy + wx * uy
        if abs(det) < 1e-9:
            return None
        s0 = (-(qx - px) * wy + wx * (qy - py)) / det
        out[k] = (px + s0 * ux, py + s0 * uy)
    if np.max(np.hypot(*(out - c).T)) > max_shift_px:
        return None
    return out


def _bilinear(f, x, y) -> np.ndarray:
    """Bilinear samples of ``f`` (H, W) at pixel coordinates x (columns), y (rows), edges extended.

    What ``scipy.ndimage.map_coordinates(f, [y, x], order=1, mode="nearest")`` computes: one
    ``cv2.remap`` of all the points (about 10 ns a point against 70 ns in numpy) where OpenCV's
    remap interpolates at the float coordinates themselves (:func:`_remap_is_exact`), else in numpy.
    """
    x = np.asarray(x, np.float64)
    if x.size and _remap_is_exact():
        import cv2

        n = x.size
        cols = min(n, _REMAP_COLS)
        rows = -(-n // cols)
        mx = np.empty(rows * cols, np.float32)
        my = np.empty(rows * cols, np.float32)
        mx[:n], my[:n] = x.ravel(), np.ravel(y)
        mx[n:], my[n:] = 0.0, 0.0
        src = np.ascontiguousarray(f, np.float32)
        out = cv2.remap(src, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.ravel()[:n].reshape(x.shape).astype(f.dtype, copy=False)
    return _bilinear_numpy(f, x, y)


#: Map columns per remap row (OpenCV wants map sides under 32767).
_REMAP_COLS = 4096
_REMAP_EXACT: list = []


def _remap_is_exact() -> bool:
    """Whether ``cv2.remap`` (float maps, INTER_LINEAR) samples a ramp to 1e-3 px, probed once.

    OpenCV 4.x rounds float map coordinates to 1/32 px (a bias of up to 0.016 px on an edge
    parallel to the pixel grid); 5.x interpolates at the coordinates (1.5e-5 px measured).
    """
    if not _REMAP_EXACT:
        import cv2

        ramp = np.tile(np.arange(64, dtype=np.float32), (8, 1))
        x = (np.arange(256, dtype=np.float32) * 0.2371) % 60 + 1
        got = cv2.remap(ramp, x[None], np.full((1, x.size), 3.3, np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)[0]
        _REMAP_EXACT.append(bool(np.max(np.abs(got - x)) < 1e-3))
    return _REMAP_EXACT[0]


def _bilinear_numpy(f, x, y) -> np.ndarray:
    """:func:`_bilinear` in numpy (float64 weights; the reference the remap path is tested against)."""
    h, w = f.shape
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    j = np.minimum(x.astype(np.intp), max(w - 2, 0))
    i = np.minimum(y.astype(np.intp), max(h - 2, 0))
    a, b = x - j, y - i
    j1, i1 = np.minimum(j + 1, w - 1), np.minimum(i + 1, h - 1)
    top = f[i, j] * (1 - a) + f[i, j1] * a
    bot = f[i1, j] * (1 - a) + f[i1, j1] * a
    return (top * (1 - b) + bot * b).astype(f.dtype)


def _row_median(a) -> np.ndarray:
    """Median of each row (numpy's, without its generic-axis overhead)."""
    s = np.sort(a, axis=1)
    n = s.shape[1]
    return s[:, n // 2] if n % 2 else (s[:, n // 2 - 1] + s[:, n // 2]) / 2
