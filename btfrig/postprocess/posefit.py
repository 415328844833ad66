"""Grazing views: the holder pose from a pose prior refined by the marker images (a model fit).

At grazing views ArUco cannot decode the markers (at 85 deg a 24 mm marker is 3.5 px tall at
the 512 x 384 camera, a module 0.6 px), but their appearance is known: the holder's layout
gives, for every plane point, whether it is plate grey, white (quiet zone, white bits) or black
(border, black bits). Starting from a pose prior (the commanded pose through the calibrated rig,
or the decoded markers' pose), :func:`refine_pose` fits the six pose parameters so that a model
image of the marker windows matches the observed linear luminance:

* model: each pixel's footprint is sampled (more samples along a foreshortened axis) and mapped
  to the plane through the camera model; the coverage of each albedo class (plate, white,
  black, outside the plate) per pixel, blurred by the 3 x 3 binomial that the region path's
  luminance applies, times per-marker class intensities fitted linearly (the lamp and the
  camera's gain never enter the pose);
* update: Gauss-Newton on the residual with the flow Jacobian (model gradient times the
  image motion of the pixel's plane point, ``cv2.projectPoints``), coarse to fine over a
  Gaussian blur schedule so that a prior a few pixels off converges; robust (Huber) weights
  let a hidden or shadowed strip of a marker count less;
* occlusion: given the holder's rim (a wall standing around the plate), pixels whose plane points
  the rim hides from the camera or shadows from the lamp (:func:`btfrig.holder.rim_hidden`, at each blur stage's
  starting pose, widened by the blur) are left out, as the pixels that reach the sample opening
  and the unobserved (saturated) ones are.

The fit's precision comes from all the marker edges at once (hundreds of pixels), not from
corners, so it stays sub-texel where the corners are unmeasurable. Its uncertainty is the
Gauss-Newton covariance (residual variance times ``(J^T J)^-1``), propagated to the image
position of the opening's corners (:attr:`PoseFit.sigma_px`).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from btfrig.holder import DEFAULT_HOLDER, HolderLayout, Rim, marker_image, rim_hidden

log = logging.getLogger(__name__)

__all__ = ["PoseFit", "refine_pose", "albedo_class", "N_CLASSES"]

#: Albedo classes of the model: plate grey, white, black, outside the plate.
N_CLASSES = 4
#: Plate margin (m) around a marker's quiet zone that its model window includes.
WINDOW_PLATE_M = 0.003
#: The fit has converged when a Gauss-Newton step moves the opening's corners less than this (px).
CONVERGED_PX = 0.003
#: Plane-footprint sample spacing (m) per pixel axis: a fifth of the 4 mm module.
SAMPLE_SPACING_M = 0.0008
#: ``fast`` fit: it stops when a step moves the opening's corners less than this fraction of the fit's own
#: 1-sigma (px): later steps change the pose by less than its noise.
STOP_SIGMA_FRACTION = 0.25
#: ``fast`` fit: at most this many Gauss-Newton steps at the final (unblurred) stage.
FAST_MAX_ITER = 6
#: ``fast`` fit: a blurred stage (blur sigma px) ends when a step moves the opening's corners less than this
#: fraction of its blur; the next stage, at half the blur, captures that easily, and the final unblurred stage
#: alone decides the precision.
STAGE_STOP_BLUR_FRACTION = 0.1
#: ``fast`` fit, final stage: a step that points within this cosine of the previous plain one (the opening
#: corners' image motions) ...
ACCEL_COS = 0.98
#: ... and is between these fractions of it (a slow, steady contraction; faster ones converge by themselves) ...
ACCEL_MIN_RATIO = 0.7
ACCEL_MAX_RATIO = 0.95
#: ... is taken this many times (the geometric series' limit would be 3.3-20 times: the step's other modes,
#: which decay faster, are multiplied too, so less is taken).
ACCEL_FACTOR = 3.0


@dataclass
class PoseFit:
    """Result of :func:`refine_pose`.

    Attributes
    ----------
    R, t : ndarray (3, 3), (3,)
        Sample-to-camera pose (X_cam = R X_sample + t).
    marker_ids : list of int
        Markers whose windows entered the fit.
    n_pixels : int
    rms : float
        RMS luminance residual relative to the windows' white level.
    sigma_px : float
        1-sigma image-position uncertainty of the opening's corners, px (from the fit's covariance).
    iterations : int
    converged : bool
    """

    R: np.ndarray
    t: np.ndarray
    marker_ids: list
    n_pixels: int
    rms: float
    sigma_px: float
    iterations: int
    converged: bool


_BITS: dict = {}


def _marker_bits(layout: HolderLayout) -> np.ndarray:
    """(N, M, M) bool (M = ``layout.marker_modules``), True = white module, row 0 at +y (as drawn on the plate)."""
    key = (layout.aruco_dict, layout.n_markers)
    if key not in _BITS:
        m = layout.marker_modules
        _BITS[key] = np.stack([marker_image(i, m, quiet_zone=0.0, layout=layout) > 127
                               for i in range(layout.n_markers)])
    return _BITS[key]


def albedo_class(x, y, *, layout: HolderLayout = DEFAULT_HOLDER, ids=None) -> np.ndarray:
    """Albedo class (int8) of plane points: 0 plate, 1 white, 2 black, 3 outside the plate.

    The opening counts as plate; callers keep their samples away from it. ``ids``: only these
    markers are drawn (a window's own marker; default all).
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    out = np.zeros(np.broadcast(x, y).shape, np.int8)
    P = layout.plate_size / 2
    out[~((np.abs(x) <= P) & (np.abs(y) <= P))] = 3
    bits = _marker_bits(layout)
    hs, q = layout.marker_size / 2, layout.marker_margin
    for i in (range(layout.n_markers) if ids is None else ids):
        cx, cy = layout.marker_centres[i]
        dx, dy = x - cx, y - cy
        zone = (np.abs(dx) <= hs + q) & (np.abs(dy) <= hs + q)
        if not zone.any():
            continue
        out[zone] = 1
        inside = (np.abs(dx) < hs) & (np.abs(dy) < hs)
        m = bits.shape[1]
        col = np.clip(((dx[inside] + hs) / layout.marker_size * m).astype(int), 0, m - 1)
        row = np.clip(((hs - dy[inside]) / layout.marker_size * m).astype(int), 0, m - 1)
        out[inside] = np.where(bits[i][row, col], 1, 2)
    return out


def _normalized(uv, K, dist) -> np.ndarray:
    """Undistorted normalized image coordinates (N, 2) of pixels uv (N, 2) (independent of the pose)."""
    import cv2

    return cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), K, dist, None, None, None,
                               (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)).reshape(-1, 2).astype(
        np.float32)


def _hits(n, R, t):
    """Plane x and y (float32 (N,) each) hit by the rays of normalized points n (N, 2); NaN where the
    plane is behind the camera.

    The plane-to-normalized-image map is the homography ``[r1 r2 t]``; its inverse applied to
    ``(x, y, 1)`` (float32: 1e-7 relative, far below a texel). ``Hi (x, y, 1) = (X, Y, 1) / z_cam``:
    w > 0 where the plane point lies in front of the camera.
    """
    Hi = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], np.asarray(t, np.float64).reshape(3)])).astype(np.float32)
    x, y = n[:, 0], n[:, 1]
    w = Hi[2, 0] * x + Hi[2, 1] * y + Hi[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iw = np.float32(1.0) / w
        iw[~(w > 0)] = np.nan
        px = (Hi[0, 0] * x + Hi[0, 1] * y + Hi[0, 2]) * iw
        py = (Hi[1, 0] * x + Hi[1, 1] * y + Hi[1, 2]) * iw
    return px, py


def _plane_hits(n, R, t):
    """Plane (x, y) (N, 2) float32 hit by the rays of normalized points n (N, 2) (:func:`_hits`)."""
    return np.stack(_hits(n, R, t), axis=1)


#: Pitch (m) of the albedo-class raster: the default holder's edges all fall on whole millimetres.
RASTER_M = 0.0005
_RASTERS: dict = {}


def _class_raster(layout: HolderLayout):
    """Albedo classes on a :data:`RASTER_M` grid over the plate plus one texel (row 0 at -y), cached."""
    key = (layout.plate_size, layout.marker_size, layout.marker_margin, layout.marker_centres.tobytes())
    if key not in _RASTERS:
        half = layout.plate_size / 2 + RASTER_M
        n = int(np.ceil(2 * half / RASTER_M))
        c = -half + (np.arange(n) + 0.5) * RASTER_M
        x, y = np.meshgrid(c, c)
        _RASTERS[key] = (albedo_class(x, y, layout=layout), -half, n)
    return _RASTERS[key]


def _padded_raster(layout: HolderLayout):
    """:func:`_class_raster` with a border of class 3 all round, flattened, cached: a clipped index
    then lands on the border for any point outside the raster (and for NaN, see :func:`_ray_classes`)."""
    key = ("padded", layout.plate_size, layout.marker_size, layout.marker_margin, layout.marker_centres.tobytes())
    if key not in _RASTERS:
        raster, lo, n = _class_raster(layout)
        padded = np.full((n + 2, n + 2), 3, np.int8)
        padded[1:-1, 1:-1] = raster
        _RASTERS[key] = (padded.ravel(), lo, n)
    return _RASTERS[key]


def _ray_classes(n, R, t, layout: HolderLayout):
    """Albedo class (int8) where the normalized rays n (N, 2) hit the plane, and whether each hit lies
    within the opening plus 1 mm (bool): :func:`classes_at` of :func:`_hits`, fused.

    The same float32 hits (the classes are identical to :func:`classes_at`'s); a ray whose hit is behind
    the camera is class 3 and outside the opening. Out-of-raster and NaN indices are clamped onto
    the padded raster's border (``fmax``/``fmin`` drop NaN) instead of masked out and gathered.
    """
    px, py = _hits(n, R, t)  # NaN behind the camera
    with np.errstate(invalid="ignore"):
        raster, lo, m = _padded_raster(layout)
        ho = layout.opening_size / 2 + 0.001
        touches = np.abs(px) < ho
        touches &= np.abs(py) < ho
        ix = np.floor((px - lo) / RASTER_M)
        iy = np.floor((py - lo) / RASTER_M)
    # -1 and m (and NaN, which fmax/fmin drop) fall on the border of class 3
    np.fmin(np.fmax(ix, -1.0, out=ix), m, out=ix)
    np.fmin(np.fmax(iy, -1.0, out=iy), m, out=iy)
    idx = iy.astype(np.intp)
    idx += 1
    idx *= m + 2
    idx += ix.astype(np.intp)
    idx += 1
    return raster[idx], touches


def classes_at(xy, layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """Albedo class (int8) of plane points (N, 2) looked up on the raster; NaN and outside: 3."""
    raster, lo, n = _class_raster(layout)
    with np.errstate(invalid="ignore"):
        ix = np.floor((xy[:, 0] - lo) / RASTER_M)
        iy = np.floor((xy[:, 1] - lo) / RASTER_M)
    ok = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
    out = np.full(len(xy), 3, np.int8)
    out[ok] = raster[iy[ok].astype(np.intp), ix[ok].astype(np.intp)]
    return out


def _rays_to_plane(uv, R, t, K, dist):
    """Plane (x, y) hit by the rays through pixels uv (N, 2); NaN where the plane is behind."""
    return _plane_hits(_normalized(uv, K, dist), R, t)


def _subsample_rays(n_centre, offsets, K, dist) -> np.ndarray:
    """Normalized rays (N * M, 2) of pixel centres plus sub-pixel ``offsets`` (M, 2) (px, |o| <= 0.5).

    ``n_centre`` (N, 2) are the centres' undistorted normalized coordinates. The undistortion is
    linear across a pixel to far below the class raster's pitch: each pixel's rays are its centre's
    ray plus the offsets times the undistortion's Jacobian there, the inverse of the lens model's
    (the projection's derivative by the translation's x and y, for the point (x, y, 1) at the zero
    pose, is its derivative by x and y). One ``projectPoints`` then replaces the iterative
    ``undistortPoints`` of every ray (4-256 a pixel). Against the exact undistortion of every ray over
    the whole frame the rays are within 5e-5 px (the 512x384 lens), 1.3e-4 px (the 6 MP lens) and
    5.7e-4 px (a strong lens with tangential terms), float32 rounding included;
    ``tests/test_pp_grazing.py::test_subsample_rays_match_the_exact_undistortion`` holds them under 1e-3 px.
    """
    return _rays_from(n_centre.astype(np.float32), *_inverse_jacobians(n_centre, K, dist), offsets)


def _inverse_jacobians(n_centre, K, dist):
    """Columns d (x, y) / d u and d (x, y) / d v (N, 2) float32 of the undistortion at ``n_centre`` (N, 2)."""
    import cv2

    n = n_centre.astype(np.float64)
    _, jac = cv2.projectPoints(np.c_[n, np.ones(len(n))], np.zeros(3), np.zeros(3), K, dist)
    jd = jac[:, 3:5].reshape(-1, 2, 2)  # d (u, v) / d (x, y) per point
    det = jd[:, 0, 0] * jd[:, 1, 1] - jd[:, 0, 1] * jd[:, 1, 0]
    # columns of the inverse: d (x, y) / d u and d (x, y) / d v
    dxy_du = (np.stack([jd[:, 1, 1], -jd[:, 1, 0]], axis=1) / det[:, None]).astype(np.float32)
    dxy_dv = (np.stack([-jd[:, 0, 1], jd[:, 0, 0]], axis=1) / det[:, None]).astype(np.float32)
    return dxy_du, dxy_dv


def _rays_from(n_centre, dxy_du, dxy_dv, offsets) -> np.ndarray:
    """Rays (N * M, 2) float32: each centre (N, 2) plus the offsets (M, 2) times its inverse Jacobian."""
    o = offsets.astype(np.float32)
    rays = n_centre[:, None, :] + o[None, :, :1] * dxy_du[:, None, :] + o[None, :, 1:] * dxy_dv[:, None, :]
    return rays.reshape(-1, 2)


#: Side (px) of the square tiles in which each pixel's undistorted centre ray and inverse lens
#: Jacobian are cached (they depend on the lens alone, not on the pose or the shot).
RAY_TILE_PX = 64
#: Most bytes the cached tiles take per process (least recently used dropped first): 64 MiB holds
#: the whole 512x384 frame 13 times over, or about 680 of the 6 MP frame's 1536 tiles.
RAY_CACHE_BYTES = 64 * 2**20
_RAY_TILES: "OrderedDict" = OrderedDict()


def _pixel_rays(x0, y0, w, h, K, dist):
    """Undistorted centre rays and inverse Jacobians, each (h * w, 2) float32, of the pixels
    ``[x0, x0 + w) x [y0, y0 + h)`` (row-major), assembled from cached :data:`RAY_TILE_PX` tiles.

    Per pixel the values are exactly those of :func:`_normalized` and :func:`_inverse_jacobians`
    on that pixel (both work point by point), so a cached tile changes no result, only its cost:
    a shot's marker windows no longer undistort their pixels again (about 14 % of the pose fit).
    """
    T = RAY_TILE_PX
    lens = (K.tobytes(), dist.tobytes())
    out = np.empty((h, w, 6), np.float32)
    for ty in range(y0 // T, (y0 + h - 1) // T + 1):
        for tx in range(x0 // T, (x0 + w - 1) // T + 1):
            key = (lens, tx, ty)
            tile = _RAY_TILES.get(key)
            if tile is None:
                vv, uu = np.mgrid[ty * T:(ty + 1) * T, tx * T:(tx + 1) * T].astype(np.float64)
                n = _normalized(np.stack([uu.ravel(), vv.ravel()], axis=1), K, dist)
                tile = np.concatenate([n, *_inverse_jacobians(n, K, dist)], axis=1).reshape(T, T, 6)
                _RAY_TILES[key] = tile
                while len(_RAY_TILES) * tile.nbytes > RAY_CACHE_BYTES:
                    _RAY_TILES.popitem(last=False)
            else:
                _RAY_TILES.move_to_end(key)
            ax, ay = max(x0, tx * T), max(y0, ty * T)
            bx, by = min(x0 + w, (tx + 1) * T), min(y0 + h, (ty + 1) * T)
            out[ay - y0:by - y0, ax - x0:bx - x0] = tile[ay - ty * T:by - ty * T, ax - tx * T:bx - tx * T]
    out = out.reshape(-1, 6)
    return out[:, :2], out[:, 2:4], out[:, 4:]


class _Window:
    """One marker's model window: observed luminance, pixel grid, subsample rays (normalized, fixed)."""

    def __init__(self, mid, lum, origin, n_sub, K, dist, invalid=None):
        self.mid = mid
        self.lum = lum
        self.invalid = invalid  # (h, w) bool where the luminance is not observed, or None
        self.origin = origin
        h, w = lum.shape
        self.shape = (h, w)
        self.n_sub = n_sub
        ou = (np.arange(n_sub[0]) + 0.5) / n_sub[0] - 0.5
        ov = (np.arange(n_sub[1]) + 0.5) / n_sub[1] - 0.5
        su, sv = np.meshgrid(ou, ov)
        offsets = np.stack([su.ravel(), sv.ravel()], axis=1)
        self.n_off = len(offsets)
        n, dxy_du, dxy_dv = _pixel_rays(int(origin[0]), int(origin[1]), w, h, K, dist)
        self.rays_centre = np.ascontiguousarray(n)
        self.rays = _rays_from(self.rays_centre, dxy_du, dxy_dv, offsets)
        # coverage's bins: pixel k's class c counts in bin N_CLASSES k + c
        self._bins = np.repeat(np.arange(h * w, dtype=np.intp) * N_CLASSES, self.n_off)

    def rim_mask(self, R, t, layout, rim, eyes, grow: int):
        """Pixels (h, w) bool with a footprint ray whose plane point the rim (:class:`btfrig.holder.Rim`) hides
        from one of ``eyes`` (sample frame), widened by ``grow`` pixels each way; None where it hides none."""
        px, py = _hits(self.rays, R, t)
        hid = np.zeros(len(px), bool)
        for e in eyes:
            hid |= rim_hidden(px, py, e, rim)
        hid = hid.reshape(-1, self.n_off).any(axis=1)
        return _grown(hid.reshape(self.shape), grow) if hid.any() else None

    def coverage(self, R, t, layout):
        """Class coverage (h, w, N_CLASSES) float32, the pixel centres' plane points (h*w, 2), and
        the pixels whose footprint reaches the opening (h, w) bool."""
        n_off = self.n_off
        # the opening (sample texture) is not modelled: pixels whose footprint reaches it are not used
        cls, inner = _ray_classes(self.rays, R, t, layout)
        h, w = self.shape
        cov = np.bincount(self._bins + cls, minlength=h * w * N_CLASSES).astype(np.float32) * np.float32(1 / n_off)
        centre_xy = _plane_hits(self.rays_centre, R, t)
        touches = inner.reshape(-1, n_off).any(axis=1)
        return cov.reshape(h, w, N_CLASSES), centre_xy, touches.reshape(h, w)


def _grown(mask, radius: int) -> np.ndarray:
    """``mask`` (h, w) bool widened by ``radius`` pixels each way (a square dilation)."""
    import cv2

    k = 2 * int(radius) + 1
    return cv2.dilate(mask.view(np.uint8), np.ones((k, k), np.uint8)).astype(bool)


def _eyes(R, t, lamp) -> list:
    """The camera's centre and (given) the lamp's in the sample frame at pose ``(R, t)``."""
    t = np.asarray(t, np.float64).reshape(3)
    eyes = [-R.T @ t]
    if lamp is not None:
        lp = np.asarray(lamp, np.float64).ravel()
        lp = lp[:3] / lp[3] if len(lp) == 4 else lp[:3]
        eyes.append(R.T @ (lp - t))
    return eyes


def _blur(img, sigma):
    import cv2

    out = cv2.filter2D(img, -1, _BINOMIAL, borderType=cv2.BORDER_REPLICATE)
    if sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    return out


def _gauss(img, sigma):
    import cv2

    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE) if sigma > 0 else img


_BINOMIAL = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 16


def refine_pose(luminance_at, R0, t0, camera, *, frame_size, layout: HolderLayout = DEFAULT_HOLDER,
                prior_sigma_px: float = 3.0, ids=None, max_iter: int | None = None, binomial_observed: bool = True,
                fast: bool = True, rim: Rim | None = None, lamp=None) -> PoseFit:
    """Refine a sample-to-camera pose so that the marker windows' model matches the image.

    Parameters
    ----------
    luminance_at : callable ``(x0, y0, x1, y1) -> (lum (h, w) float32, (x0, y0))``
        Linear luminance of a frame window at full resolution (end exclusive, clipped) and its
        clipped origin (:meth:`btfrig.postprocess.region.Bracket.luminance`).
    R0, t0 : array_like (3, 3), (3,)
        The prior pose.
    camera : object with ``K`` (3, 3) and ``dist``
    frame_size : (width, height)
    prior_sigma_px : float
        How far (px) the prior may be off in the image: sets the window padding and the
        first blur of the coarse-to-fine schedule.
    ids : iterable of int, optional
        Markers to use (default all that fall inside the frame).
    binomial_observed : bool
        The observed luminance already carries the 3 x 3 binomial (the region path's
        :meth:`~btfrig.postprocess.region.Bracket.luminance`); the model applies it too.
    max_iter : int, optional
        Gauss-Newton steps at the final stage (default :data:`FAST_MAX_ITER` when ``fast``, else 12).
    fast : bool
        The fast fit (default): each window's image-motion Jacobian is computed once for the blurred
        stages and once for the final one (the pose moves by a few pixels, the Jacobian by far less than
        its noise); a blurred stage ends early (:data:`STAGE_STOP_BLUR_FRACTION`); the Jacobian
        is projected off the per-window class intensities (variable projection, Kaufman's
        approximation), which converges in fewer steps; at the final stage a step that shrinks slowly and
        steadily and points the way of the last is lengthened (:func:`_extrapolated`); and the fit stops
        when a step moves the opening's corners less than :data:`STOP_SIGMA_FRACTION` of its own 1-sigma.
        ``False``: the previous fit (fresh Jacobian every step, stop at :data:`CONVERGED_PX` or 12 steps),
        kept for comparisons (``benchmarks/postprocess_accuracy.py --mitsuba``).
    rim : btfrig.holder.Rim, optional
        The holder's rim (:func:`btfrig.holder.rim_hidden`). At the first step of each blur stage, a window's pixels
        with any footprint ray whose plane point the rim hides from the camera (and, with ``lamp``, shadows
        from it) are found, widened by 1 px plus twice the stage's blur (the binomial and the blur: the
        model does not draw the rim) and left out for the stage; a mask that moved at every step would
        keep the fit from converging. Unobserved pixels (NaN luminance: saturated in every exposure) are
        left out the same way, never taken for black.
    lamp : array_like (3,) or (4,), optional
        The lamp's centre in the camera frame (m; homogeneous allowed), for the rim's shadow.

    Returns
    -------
    PoseFit

    Raises
    ------
    ValueError
        No marker window inside the frame, or a degenerate fit.
    """
    import cv2

    K = np.asarray(camera.K, np.float64)
    dist = np.asarray(camera.dist, np.float64).ravel()
    R = np.asarray(R0, np.float64)
    rvec = cv2.Rodrigues(R)[0].ravel()
    tvec = np.asarray(t0, np.float64).ravel().copy()
    W, H = frame_size
    pad = int(np.ceil(2 + 2 * prior_sigma_px))
    windows = []
    hz = layout.marker_size / 2 + layout.marker_margin + WINDOW_PLATE_M
    sq = np.array([(-hz, hz), (hz, hz), (hz, -hz), (-hz, -hz)])
    for mid in (range(layout.n_markers) if ids is None else sorted(ids)):
        c = layout.marker_centres[mid]
        pts = np.c_[sq + c, np.zeros(4)]
        cam_pts = pts @ R.T + tvec
        if np.any(cam_pts[:, 2] <= 0):
            continue
        uv, _ = cv2.projectPoints(pts, rvec, tvec, K, dist)
        uv = uv.reshape(-1, 2)
        lo, hi = np.floor(uv.min(axis=0)) - pad, np.ceil(uv.max(axis=0)) + pad + 1
        x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        x1, y1 = int(min(hi[0], W)), int(min(hi[1], H))
        # a marker partly outside the frame would bias the fit: only whole windows
        if lo[0] < 0 or lo[1] < 0 or hi[0] > W or hi[1] > H or x1 - x0 < 4 or y1 - y0 < 4:
            continue
        lum, origin = luminance_at(x0, y0, x1, y1)
        invalid = ~np.isfinite(lum)  # saturated in every exposure (or no data): not observed, not black
        lum = np.where(invalid, 0.0, lum).astype(np.float32)
        # plane length of a pixel step along u and v at the marker (foreshortening), for the sampling
        mid_uv = uv.mean(axis=0)
        p = _rays_to_plane(np.array([mid_uv, mid_uv + (1, 0), mid_uv + (0, 1)]), R, tvec, K, dist)
        du, dv = np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[0])
        n_sub = tuple(int(np.clip(np.ceil(d / SAMPLE_SPACING_M), 2, 16)) for d in (du, dv))
        windows.append(_Window(mid, lum, origin, n_sub, K, dist, invalid if invalid.any() else None))
    if not windows:
        raise ValueError("no holder marker window inside the frame at the prior pose")
    seen = np.concatenate([w.lum.ravel() if w.invalid is None else w.lum[~w.invalid] for w in windows])
    top = max(float(np.percentile(seen, 99)), 1e-12) if seen.size else 1.0
    for w in windows:
        w.lum = (w.lum / top).astype(np.float32)
    sigmas = []
    s = max(float(prior_sigma_px) / 2, 0.0)
    while s > 0.6:
        sigmas.append(s)
        s /= 2
    sigmas.append(0.0)
    if max_iter is None:
        max_iter = FAST_MAX_ITER if fast else 12
    it_total, converged, rms, JTJ, n_used = 0, False, float("nan"), None, 0
    for stage, sigma in enumerate(sigmas):
        last = stage == len(sigmas) - 1
        if stage == 0 or last:  # the blurred stages move the pose by a few px: one Jacobian serves them all
            flow: dict = {}  # fast: per window, the image motion (h*w, 2, 6) of its pixels' plane points
        observed: dict = {}  # per window, its luminance at this stage's blur
        unseen: dict = {}  # per window, the pixels that no valid observation reaches at this stage's blur
        prev_motion, accelerated = None, False  # the final stage's last plain step (corner motions)
        pending, extrapolate = None, True  # a lengthened step not yet checked: (rvec, tvec, plain step, rms)
        for i_step in range(max_iter if last else 4):
            it_total += 1
            R = cv2.Rodrigues(rvec)[0]
            if rim is not None and i_step == 0:  # what the rim hides or shadows, fixed for the stage
                eyes = _eyes(R, tvec, lamp)
                # a pixel's footprint, the binomial's reach and the stage's blur: their model lacks the rim
                rim_masks = {w.mid: w.rim_mask(R, tvec, layout, rim, eyes, 1 + int(np.ceil(2 * sigma)))
                             for w in windows}
            Js, rs = [], []
            for w in windows:
                cov, cxy, touches = w.coverage(R, tvec, layout)
                model_cls = _blur(cov, sigma) if binomial_observed else _gauss(cov, sigma)
                if w.mid not in observed:
                    observed[w.mid] = _gauss(w.lum, sigma)
                obs = observed[w.mid]
                use = ~touches & np.isfinite(cxy[:, 0]).reshape(w.shape)
                if rim is not None and rim_masks[w.mid] is not None:
                    use &= ~rim_masks[w.mid]
                if w.invalid is not None:  # and whatever the blur or the binomial mixes them into
                    if w.mid not in unseen:
                        unseen[w.mid] = _grown(w.invalid, 1 + int(np.ceil(2 * sigma)))
                    use &= ~unseen[w.mid]
                # fitted class intensities (variable projection): the lamp and gain per window
                # the lamp's falloff across a window: a linear gradient of the lit classes' intensities
                rel = np.nan_to_num(cxy - layout.marker_centres[w.mid]).reshape(w.shape + (2,)) / 0.1
                lit = model_cls[..., :2]
                A_all = np.concatenate([model_cls, lit * rel[..., :1], lit * rel[..., 1:]], axis=-1)
                A = A_all[use]
                b = obs[use]
                if len(b) < 16:
                    continue
                A64 = A.astype(np.float64)
                AtA = A64.T @ A64
                c = np.linalg.lstsq(AtA, A64.T @ b.astype(np.float64), rcond=None)[0]
                model = (A_all.reshape(-1, A_all.shape[-1]) @ c).reshape(w.shape).astype(np.float32)
                gy, gx = np.gradient(model)
                if fast:
                    if w.mid not in flow:
                        pts = np.c_[np.nan_to_num(cxy), np.zeros(len(cxy))]
                        flow[w.mid] = [cv2.projectPoints(pts, rvec, tvec, K, dist)[1][:, :6].reshape(-1, 2, 6),
                                       None, None]
                    f = flow[w.mid]  # [all pixels' motion, the pixels used last step, their motion]
                    if f[1] is None or not np.array_equal(f[1], use):  # the used pixels rarely change
                        f[1], f[2] = use, np.ascontiguousarray(f[0][use.ravel()].transpose(1, 0, 2))
                    jac = f[2]  # (2, n, 6)
                else:
                    pts = np.c_[cxy[use.ravel()], np.zeros(int(use.sum()))]
                    _, jac = cv2.projectPoints(pts, rvec, tvec, K, dist)
                    jac = jac[:, :6].reshape(-1, 2, 6).transpose(1, 0, 2)
                J = gx[use][:, None] * jac[0]
                J += gy[use][:, None] * jac[1]
                np.negative(J, out=J)
                if fast:  # the class intensities are refitted at every step: move only what they cannot absorb
                    J = J - A64 @ np.linalg.lstsq(AtA, A64.T @ J, rcond=None)[0]  # 8 x 8: no threads
                Js.append(J)
                rs.append((b - model[use]).astype(np.float64))
            if not Js:
                raise ValueError("no usable pixels in the marker windows")
            J, r = np.concatenate(Js), np.concatenate(rs)
            n_used = len(r)
            scale = 1.4826 * float(np.median(np.abs(r))) + 1e-6
            wgt = np.minimum(1.0, 2.0 * scale / np.maximum(np.abs(r), 1e-12))  # Huber at 2 sigma
            JTJ = (J * wgt[:, None]).T @ J
            g = (J * wgt[:, None]).T @ r
            rms = float(np.sqrt(np.mean(r ** 2)))
            if pending is not None:
                rv0, tv0, plain, rms0 = pending
                pending = None
                if not rms <= rms0:  # the lengthened step made the fit worse: the plain step, and no more of them
                    log.debug("lengthened step undone (rms %.5f after it, %.5f before)", rms, rms0)
                    rvec, tvec, extrapolate = rv0 + plain[:3], tv0 + plain[3:], False
                    continue
            # scale columns (radians vs metres) for the damping
            d = np.sqrt(np.maximum(np.diag(JTJ), 1e-30))
            try:
                step = np.linalg.solve(JTJ / np.outer(d, d) + 1e-6 * np.eye(6), g / d) / d
            except np.linalg.LinAlgError:
                raise ValueError("degenerate marker model fit") from None
            if fast and last and extrapolate and i_step < max_iter - 1:  # never the last step: it is checked
                plain = step
                step, accelerated, prev_motion = _extrapolated(step, prev_motion, accelerated, rvec, tvec, K, dist,
                                                               layout)
                if accelerated:
                    pending = (rvec.copy(), tvec.copy(), plain, rms)
            rvec = rvec + step[:3]
            tvec = tvec + step[3:]
            # converged when the opening corners move less than CONVERGED_PX
            move = _corner_motion_px(rvec, tvec, step, K, dist, layout)
            stop = CONVERGED_PX
            if fast:
                stop = max(stop, STOP_SIGMA_FRACTION * _corner_sigma_px(rvec, tvec, JTJ, rms, K, dist, layout))
                if not last:  # a blurred stage only brings the pose into the next, sharper stage's reach
                    stop = max(stop, STAGE_STOP_BLUR_FRACTION * sigma)
            log.debug("step %d (blur %.2f px): corners moved %.4f px, rms %.5f", it_total, sigma, move, rms)
            if move < stop:
                if last:
                    converged = True
                break
        if not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
            raise ValueError("marker model fit diverged")
    R = cv2.Rodrigues(rvec)[0]
    sigma_px = _corner_sigma_px(rvec, tvec, JTJ, rms, K, dist, layout)
    return PoseFit(R, tvec, [w.mid for w in windows], n_used, rms, sigma_px, it_total, converged)


def _extrapolated(step, prev_motion, accelerated, rvec, tvec, K, dist, layout):
    """The final stage's step, lengthened where the fit converges slowly and steadily: ``(step, accelerated, motion)``.

    With the Huber weights each Gauss-Newton step at the unblurred stage at 6 MP is a steady fraction (about
    0.8 at 85 deg) of the one before and points the same way: the weights' curvature, ``2 sigma / |r|`` at
    the edge pixels that the model does not fit exactly, exceeds the Huber loss's own (0 there), so every
    step falls short by the same factor. Where a step agrees in direction with the previous plain one (cosine
    of the opening corners' image motions above :data:`ACCEL_COS`) and is :data:`ACCEL_MIN_RATIO` to
    :data:`ACCEL_MAX_RATIO` of it, it is taken :data:`ACCEL_FACTOR` times (toward the limit of that geometric
    series, as Aitken's extrapolation would); the next step is plain again, so that each ratio is measured
    between plain steps. :func:`refine_pose` undoes a lengthened step that raised the residual and then
    stops lengthening. A fit whose steps halve (the small camera) or turn is left alone. Newton's step on
    the Huber loss (curvature 1 inside the threshold, 0 outside), the direct cure, diverged at the 512x384
    camera, where most of the marker edges' pixels lie outside it.
    """
    motion = (_opening_image_jac(rvec, tvec, K, dist, layout) @ step).ravel()
    if prev_motion is None or accelerated:
        return step, False, motion
    n0, n1 = float(np.linalg.norm(prev_motion)), float(np.linalg.norm(motion))
    if n0 <= 0 or n1 <= 0:
        return step, False, motion
    ratio, cos = n1 / n0, float(motion @ prev_motion) / (n0 * n1)
    if cos > ACCEL_COS and ACCEL_MIN_RATIO <= ratio < ACCEL_MAX_RATIO:
        log.debug("step lengthened %.1f times (ratio %.3f, cosine %.3f)", ACCEL_FACTOR, ratio, cos)
        return step * ACCEL_FACTOR, True, motion
    return step, False, motion


def _opening_image_jac(rvec, tvec, K, dist, layout):
    import cv2

    _, jac = cv2.projectPoints(layout.opening_corners(), rvec, tvec, K, dist)
    return jac[:, :6]


def _corner_motion_px(rvec, tvec, step, K, dist, layout) -> float:
    J = _opening_image_jac(rvec, tvec, K, dist, layout)
    return float(np.max(np.abs(J @ step)))


def _corner_sigma_px(rvec, tvec, JTJ, rms, K, dist, layout) -> float:
    """1-sigma image position of the opening's corners (px): residual variance (JTJ)^-1 propagated."""
    if JTJ is None:
        return float("inf")
    try:
        cov = rms ** 2 * np.linalg.inv(JTJ)
    except np.linalg.LinAlgError:
        return float("inf")
    J = _opening_image_jac(rvec, tvec, K, dist, layout)
    var = np.einsum("ij,jk,ik->i", J, cov, J).reshape(-1, 2).sum(axis=1)
    return float(np.sqrt(np.max(var))) if np.all(var >= 0) else float("inf")
