"""Registration: holder pose from marker corners, and anti-aliased resampling onto the frontal plane.

Model. The holder plane is ``z = 0`` of the sample-local frame. With calibrated
intrinsics the holder pose (sample-to-camera R, t) is estimated from all detected
marker corners with ``solvePnP`` (IPPE for a planar target, then Levenberg-Marquardt on
all corners); plane points map to pixels through the full camera model, distortion
included. Without intrinsics a plane-to-image homography is fitted instead (RANSAC, then
least squares on the inliers), and directions cannot be measured.

Actual directions ("software jitter correction"). The camera centre in the sample frame
(``-R^T t``) gives the actual view direction. The lamp is fixed relative to the camera
for a shot, so a positioning error of the sample moves both by the same rotation in
the sample frame. With the lamp's position in the camera frame (from the rig's pose
prior: the commanded axes through the calibrated rig) the actual light direction is
``R^T (lamp - t)``, exact for the measured pose, its roll about the view included, as long
as the camera stands where it was commanded: an error of the camera's own axis (the rail)
looks, in one image, like a sample error and stays in the light (about 0.1 deg for a 0.1 deg
rail error; ``tests/test_pp_grazing.py``). Without it we take the smallest rotation that
carries the nominal view direction to the measured one and apply it to the nominal light
direction. That misses the roll, which
moves the light by up to the roll angle times the sine of the view-light angle: first
order, not second (on the simulated rig with a 0.1 deg class error on the sample's axes,
0.10-0.12 deg of the light's 0.18 deg error is left, against 0.003-0.012 deg with the
lamp; ``tests/test_pp_grazing.py``).

Resampling. Each texel is the box-filtered average of ``n_i x n_j`` bilinear samples of
the image inside the texel's footprint, with ``n`` per texture axis chosen from the
mapping's Jacobian (about one sample per image pixel along each axis, capped): a grazing
view that foreshortens one axis gets fewer samples along it, an output coarser than
the image gets more (area filtering, no aliasing).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from btfrig.holder import DEFAULT_HOLDER, HolderLayout

log = logging.getLogger(__name__)

__all__ = ["Registration", "RegistrationError", "estimate_registration", "pose_registration", "plane_to_image",
           "rectify", "TexelMaps", "nonfinite_pixels", "corrected_directions", "directions_and_rule",
           "image_to_plane", "texel_footprint_px"]


class RegistrationError(ValueError):
    """Too few markers, or a degenerate fit."""


@dataclass
class Registration:
    """Plane-to-image mapping of one shot.

    Attributes
    ----------
    H : ndarray (3, 3)
        Homography from sample-plane (x, y) metres to image pixels (ignores distortion;
        exact when ``camera`` is None, the initial guess otherwise).
    camera : CameraModel or None
    R, t : ndarray or None
        Sample-to-camera pose (X_cam = R X_sample + t) when ``camera`` is given.
    marker_ids : list of int
    residual_px : float
        RMS distance between detected and re-projected corners (inliers); for a pose fitted to
        the marker images (``method`` ``"prior+markers"``) or the prior alone, ``sigma_px``.
    method : {"markers", "prior+markers", "prior"}
        How the pose was found: decoded marker corners; a pose prior (the commanded pose through
        the calibrated rig) refined by a model fit of the marker images
        (:func:`btfrig.postprocess.posefit.refine_pose`); the prior alone.
    sigma_px : float
        1-sigma image-position uncertainty of the opening's corners, px (NaN for ``"markers"``,
        whose error is estimated from ``residual_px``).
    """

    H: np.ndarray
    camera: object = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    marker_ids: list = field(default_factory=list)
    residual_px: float = float("nan")
    n_corners: int = 0
    method: str = "markers"
    sigma_px: float = float("nan")

    @property
    def view_dir(self) -> np.ndarray | None:
        """Measured unit direction from the sample centre to the camera, sample-local (None without pose)."""
        if self.R is None:
            return None
        c = -self.R.T @ self.t
        return c / np.linalg.norm(c)


def pose_registration(R, t, camera, *, method: str, sigma_px: float, marker_ids=()) -> Registration:
    """A :class:`Registration` from a sample-to-camera pose (a prior or a model fit).

    ``H`` is the distortion-free homography ``K [r1 r2 t]`` (the initial guess of the inverse
    mappings); ``residual_px`` is ``sigma_px``.
    """
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(3)
    K = np.asarray(camera.K, np.float64)
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    return Registration(H=H / H[2, 2], camera=camera, R=R, t=t, marker_ids=list(marker_ids),
                        residual_px=float(sigma_px), n_corners=0, method=method, sigma_px=float(sigma_px))


def _object_points(layout, ids):
    mc = layout.marker_corners()
    return np.concatenate([mc[i] for i in ids], axis=0)


def estimate_registration(corners: dict, *, layout: HolderLayout = DEFAULT_HOLDER, camera=None,
                          min_markers: int = 2, ransac_px: float = 3.0) -> Registration:
    """Fit the plane-to-image mapping to detected marker corners.

    Parameters
    ----------
    corners : dict id -> (4, 2) image corners (from :func:`detect_markers`)
    camera : CameraModel, optional
        Calibrated intrinsics; enables the pose and the measured directions.
    min_markers : int
        Fewer detected markers raise RegistrationError.

    Raises
    ------
    RegistrationError
    """
    import cv2

    ids = sorted(corners)
    if len(ids) < min_markers:
        raise RegistrationError(f"only {len(ids)} holder markers found (need {min_markers})")
    obj = _object_points(layout, ids)
    img = np.concatenate([np.asarray(corners[i], np.float64) for i in ids], axis=0)
    if not np.all(np.isfinite(img)):
        raise RegistrationError("non-finite marker corners")
    H, inl = cv2.findHomography(obj[:, :2], img, cv2.RANSAC, ransac_px)
    if H is None:
        raise RegistrationError("degenerate marker layout (no homography)")
    inl = inl.ravel().astype(bool)
    H, _ = cv2.findHomography(obj[inl, :2], img[inl], 0)
    if camera is None:
        p = cv2.perspectiveTransform(obj[inl, None, :2], H).reshape(-1, 2)
        res = float(np.sqrt(np.mean(np.sum((p - img[inl]) ** 2, axis=1))))
        return Registration(H=H, marker_ids=ids, residual_px=res, n_corners=int(inl.sum()))
    K, dist = np.asarray(camera.K, float), np.asarray(camera.dist, float)
    ok, rvec, tvec = cv2.solvePnP(obj[inl], img[inl], K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise RegistrationError("solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, dist, rvec, tvec,
                                      (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-12))
    R, _ = cv2.Rodrigues(rvec)
    p, _ = cv2.projectPoints(obj[inl], rvec, tvec, K, dist)
    res = float(np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - img[inl]) ** 2, axis=1))))
    return Registration(H=H, camera=camera, R=R, t=tvec.ravel(), marker_ids=ids, residual_px=res,
                        n_corners=int(inl.sum()))


def plane_to_image(reg: Registration, xy) -> np.ndarray:
    """Image pixels (..., 2) of sample-plane points (..., 2) metres."""
    import cv2

    xy = np.asarray(xy, np.float64)
    shp = xy.shape
    pts = xy.reshape(-1, 2)
    if reg.R is None:
        out = cv2.perspectiveTransform(pts[:, None, :], reg.H).reshape(-1, 2)
    else:
        rvec, _ = cv2.Rodrigues(reg.R)
        obj = np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)
        out, _ = cv2.projectPoints(obj[:, None, :], rvec, reg.t, np.asarray(reg.camera.K, float),
                                   np.asarray(reg.camera.dist, float))
        out = out.reshape(-1, 2)
    return out.reshape(shp)


def texel_footprint_px(reg: Registration, *, resolution: int, layout: HolderLayout = DEFAULT_HOLDER):
    """Largest and smallest image-pixel length of one texel step along (rows, columns) over the texture."""
    s = layout.opening_size / resolution
    g = np.linspace(-layout.opening_size / 2, layout.opening_size / 2, 9)
    x, y = np.meshgrid(g, g)
    xy = np.stack([x, y], -1).reshape(-1, 2)
    p = plane_to_image(reg, xy)
    dj = np.linalg.norm(plane_to_image(reg, xy + [s, 0]) - p, axis=1)
    di = np.linalg.norm(plane_to_image(reg, xy - [0, s]) - p, axis=1)
    return (di.max(), dj.max()), (di.min(), dj.min())


#: :class:`TexelMaps` keeps a resampling's maps only up to this size (9 bytes a texel and supersample).
MAPS_KEEP_BYTES = 96 * 2 ** 20


class TexelMaps:
    """The sample maps of one :func:`rectify` call, kept for the next call on the same registration and grid.

    One per shot: it holds at most one registration's maps (at most :data:`MAPS_KEEP_BYTES`; finer
    supersampling is recomputed), and a call with another registration or grid recomputes them.
    """

    def __init__(self):
        self._reg = self._key = self._maps = None

    def get(self, reg, key):
        return self._maps if self._reg is reg and self._key == key else None

    def put(self, reg, key, maps):
        self._reg, self._key, self._maps = reg, key, maps

    def single_sample(self, reg):
        """``(map_x, map_y)`` (R, R) float32 of the kept maps when they are ``reg``'s and took one sample per
        texel (pixels of the resampled image), else None."""
        if self._reg is not reg or self._maps is None or len(self._maps) != 1:
            return None
        return self._maps[0][0], self._maps[0][1]


def rectify(image, reg: Registration, *, resolution: int, layout: HolderLayout = DEFAULT_HOLDER,
            invalid=None, max_samples: int = 8, region=None, edge_margin_px: float = 2.0, origin=(0, 0),
            frame_size=None, maps: TexelMaps | None = None):
    """Resample an image onto the frontal normtexture grid, anti-aliased.

    Parameters
    ----------
    image : ndarray (H, W, C) or (H, W), float32 (linear)
    reg : Registration
    resolution : int
        Normtexture side in texels (>= 1).
    invalid : ndarray (H, W) bool, optional
        Pixels that must not contribute (saturated, NaN). A texel touching one is invalid.
    max_samples : int
        Cap on supersamples per texel axis.
    region : (x0, y0, size), optional
        Square region of the plane (metres; top-left corner x0, y0 and side) to resample
        instead of the sample opening (used for the colour chart and the plate).
    edge_margin_px : float
        Texels of the opening closer than this many image pixels to its edge are invalid:
        demosaicing and interpolation reach about 2 px, so they mix in the plate.
    origin : (x0, y0) int
        Frame pixel of ``image[0, 0]`` when ``image`` is a window of the frame (the region
        path): the mapping stays in frame pixels, samples are read from the window.
    frame_size : (width, height), optional
        The whole frame's size (default: the image's); samples outside it are invalid.
    maps : TexelMaps, optional
        Keeps the sample maps for the next call with the same registration and grid (a shot's
        texture and its noise field are resampled alike): the maps are about half of a call's cost.

    Returns
    -------
    texture : ndarray (R, R, C) float32
    valid : ndarray (R, R) bool
        Every contributing sample was inside the image and valid, and finite.
    """
    import cv2

    if resolution < 1:
        raise ValueError(f"resolution must be >= 1, got {resolution}")
    image = np.asarray(image, np.float32)
    squeeze = image.ndim == 2
    img = image[..., None] if squeeze else image
    h, w = img.shape[:2] if frame_size is None else (int(frame_size[1]), int(frame_size[0]))
    ox, oy = np.float32(origin[0]), np.float32(origin[1])
    nonfinite = nonfinite_pixels(img)
    bad = nonfinite if invalid is None else nonfinite | np.asarray(invalid, bool)
    if nonfinite.any():  # NaN would spread through the interpolation; saturated values are finite
        img = np.where(nonfinite[..., None], 0.0, img).astype(np.float32)
    any_bad = bool(bad.any())
    if region is None:
        x0, y0, size = -layout.opening_size / 2, layout.opening_size / 2, layout.opening_size
    else:
        x0, y0, size = region
    s = size / resolution
    (fi, fj), (mi, mj) = texel_footprint_px(reg, resolution=resolution, layout=_Scaled(layout, size))
    ni = int(np.clip(np.ceil(fi), 1, max_samples))
    nj = int(np.clip(np.ceil(fj), 1, max_samples))
    t = np.arange(resolution, dtype=np.float64)
    acc = None  # the first sample's remap itself: no zeroed sum, and no division for a single sample
    badacc = np.zeros((resolution, resolution), np.float32)
    badf = bad.astype(np.float32) if any_bad else None
    key = (resolution, x0, y0, size, ni, nj, w, h, float(ox), float(oy))
    kept = maps.get(reg, key) if maps is not None else None
    keep = [] if maps is not None and kept is None and ni * nj * resolution ** 2 * 9 <= MAPS_KEEP_BYTES else None
    for a in range(ni):
        yy = y0 - (t + (a + 0.5) / ni) * s
        for b in range(nj):
            if kept is not None:
                mx, my, out = kept[a * nj + b]
            else:
                xx = x0 + (t + (b + 0.5) / nj) * s
                mx, my = _grid_to_image(reg, xx, yy)
                out = (mx < 0) | (my < 0) | (mx > w - 1) | (my > h - 1) | ~np.isfinite(mx) | ~np.isfinite(my)
                if ox or oy:
                    mx -= ox
                    my -= oy
                if keep is not None:
                    keep.append((mx, my, out))
            smp = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            smp = smp.reshape(resolution, resolution, img.shape[2])
            if acc is None:
                acc = smp
            else:
                acc += smp
            if any_bad:
                badacc += cv2.remap(badf, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                    borderValue=1.0)
            badacc[out] += 1.0
    if keep is not None:
        maps.put(reg, key, keep)
    tex = acc
    if ni * nj > 1:
        np.divide(tex, np.float32(ni * nj), out=tex)
    valid = (badacc <= 1e-6) & ~nonfinite_pixels(tex)
    if region is None and edge_margin_px > 0:
        bi = min(int(np.ceil(edge_margin_px / max(mi, 1e-9) - 0.5)), (resolution - 1) // 2)
        bj = min(int(np.ceil(edge_margin_px / max(mj, 1e-9) - 0.5)), (resolution - 1) // 2)
        if bi > 0:
            valid[:bi] = valid[-bi:] = False
        if bj > 0:
            valid[:, :bj] = valid[:, -bj:] = False
    return (tex[..., 0] if squeeze else tex), valid


def _grid_to_image(reg: Registration, xx, yy):
    """Image maps (float32 (len(yy), len(xx)) each) of the plane grid x = xx (columns), y = yy (rows).

    Same model as :func:`plane_to_image`, evaluated by broadcasting (no per-point OpenCV
    call), so a 4096 x 4096 grid costs well under a second.
    """
    x, y = np.asarray(xx, np.float64)[None, :], np.asarray(yy, np.float64)[:, None]
    if reg.R is None:
        H = reg.H
        w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
        return (((H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w).astype(np.float32),
                ((H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w).astype(np.float32))
    R, t = reg.R, reg.t
    K = np.asarray(reg.camera.K, float)
    d = np.zeros(5)
    dd = np.asarray(reg.camera.dist, float).ravel()
    d[:min(5, dd.size)] = dd[:5]
    if dd.size > 5 and np.any(dd[5:]):
        uv = plane_to_image(reg, np.stack(np.broadcast_arrays(x, y), -1))
        return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)
    # float32 on the full grid (half the memory traffic of float64): the maps' rounding error
    # (about 1e-4 px at 3000 px) is far below remap's 1/32 px interpolation table
    f32 = np.float32
    xr, yc = x.astype(f32), y.astype(f32)
    iz = 1.0 / (f32(R[2, 0]) * xr + (f32(R[2, 1]) * yc + f32(t[2])))
    a = f32(R[0, 0]) * xr + (f32(R[0, 1]) * yc + f32(t[0]))
    a *= iz
    b = f32(R[1, 0]) * xr + (f32(R[1, 1]) * yc + f32(t[1]))
    b *= iz
    if np.any(d):
        k1, k2, p1, p2, k3 = (f32(v) for v in d)
        r2 = a * a + b * b
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        a, b = (a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a),
                b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b)
    u = a * f32(K[0, 0])
    if K[0, 1]:
        u += b * f32(K[0, 1])
    u += f32(K[0, 2])
    v = b * f32(K[1, 1])
    v += f32(K[1, 2])
    return u, v


def nonfinite_pixels(img) -> np.ndarray:
    """Pixels (H, W) of an (H, W, C) array with a non-finite channel; one reduction when all are finite.

    (``~np.isfinite(img).all(axis=-1)`` reduces over a short last axis, which numpy does slowly.)
    """
    if np.isfinite(np.sum(img, dtype=np.float64)):
        return np.zeros(img.shape[:-1], bool)
    return ~np.isfinite(img).all(axis=-1)


class _Scaled:
    """A layout stand-in whose opening has side ``size`` (for footprint estimates of other regions)."""

    def __init__(self, layout, size):
        self.opening_size = size


def corrected_directions(reg: Registration, nominal_view_dir, nominal_light_dir, lamp_in_camera=None):
    """Actual (view_dir, light_dir) from the measured pose (see module docstring); nominal without a pose.

    ``lamp_in_camera`` (homogeneous (4,): a point ``(x, y, z, 1)`` in metres or a direction
    ``(x, y, z, 0)``, camera frame; from the rig's pose prior) gives the light exactly:
    ``R^T (lamp - w t)`` from the sample centre, with the pose's roll and offset. Without it the
    light turns with the least rotation that takes the nominal view to the measured one, which
    misses any roll about the view (module docstring). :func:`directions_and_rule` also says which.
    """
    return directions_and_rule(reg, nominal_view_dir, nominal_light_dir, lamp_in_camera)[:2]


def directions_and_rule(reg: Registration, nominal_view_dir, nominal_light_dir, lamp_in_camera=None):
    """:func:`corrected_directions` and the rule that gave the light: ``(view_dir, light_dir, light_from)``,
    ``light_from`` one of ``"lamp"`` (from the pose and the lamp), ``"view"`` (turned with the view) and
    ``"nominal"`` (no measured pose)."""
    v0 = np.asarray(nominal_view_dir, np.float64)
    l0 = np.asarray(nominal_light_dir, np.float64)
    v1 = reg.view_dir
    if v1 is None:
        return v0, l0, "nominal"
    if lamp_in_camera is not None and reg.R is not None and reg.t is not None:
        L = np.asarray(lamp_in_camera, np.float64).reshape(4)
        ld = np.asarray(reg.R, np.float64).T @ (L[:3] - L[3] * np.asarray(reg.t, np.float64).reshape(3))
        n = float(np.linalg.norm(ld))
        if np.isfinite(n) and n > 0:
            return v1, ld / n, "lamp"
    v0 = v0 / np.linalg.norm(v0)
    axis = np.cross(v0, v1)
    sn, cs = np.linalg.norm(axis), float(v0 @ v1)
    if sn < 1e-12:
        return v1, l0 / np.linalg.norm(l0), "view"
    k = axis / sn
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    Rm = np.eye(3) + sn * Kx + (1 - cs) * (Kx @ Kx)
    l1 = Rm @ l0
    return v1, l1 / np.linalg.norm(l1), "view"


def image_to_plane(reg: Registration, uv) -> np.ndarray:
    """Sample-plane (x, y) metres (..., 2) seen at image pixels uv (..., 2); inverse of plane_to_image."""
    import cv2

    uv = np.asarray(uv, np.float64)
    shp = uv.shape
    pts = uv.reshape(-1, 1, 2)
    if reg.R is None:
        return cv2.perspectiveTransform(pts, np.linalg.inv(reg.H)).reshape(shp)
    n = cv2.undistortPoints(pts, np.asarray(reg.camera.K, float), np.asarray(reg.camera.dist, float), None,
                                None, None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)).reshape(-1, 2)
    d = np.concatenate([n, np.ones((len(n), 1))], axis=1) @ reg.R
    o = -reg.R.T @ reg.t
    s = -o[2] / d[:, 2]
    return (o[:2] + s[:, None] * d[:, :2]).reshape(shp)
