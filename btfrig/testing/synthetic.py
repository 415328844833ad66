"""Synthetic stand-in renderer for postprocessing tests and benchmarks (not the rig simulator).

Renders the holder (plate, 8 ArUco markers, and the sample / white / chart /
chessboard target in the opening) through an exact pinhole camera with optional
radial distortion, Lambertian shading from a directional lamp with a smooth spatial
falloff, camera spectral sensitivities (so colour calibration meets real metamerism),
shot and read noise, clipping, and an RGGB Bayer mosaic written as DNG. Because the
scene is analytic the ground truth is exact: the true sample-to-camera pose, the
true texel values (box-filtered over each texel) and the true directions.

The sample texture is a smooth mixture of three ColorChecker spectra, so its camera RGB
and its true linear sRGB are both linear in the mixing weights.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from btfrig.holder import DEFAULT_HOLDER, HolderLayout
from btfrig.postprocess import spectra

log = logging.getLogger(__name__)

__all__ = ["SynthCamera", "look_at_pose", "perturb_pose", "render_cfa", "write_dng", "sample_truth",
           "project_points", "SAMPLE_PATCHES"]

#: ColorChecker patches mixed in the synthetic sample texture (orange, blue, light skin).
SAMPLE_PATCHES = (6, 7, 1)
_FREQS = np.array([[1 / 0.021, 1 / 0.033], [-1 / 0.013, 1 / 0.017], [1 / 0.008, -1 / 0.027]])  # cycles/m
_PHASES = np.array([0.3, 1.7, 4.1])


@dataclass
class SynthCamera:
    """Pinhole camera; pixel centres follow OpenCV. ``dist`` is OpenCV's (k1, k2, p1, p2, k3)."""

    width: int = 3032
    height: int = 2008
    f_px: float = 9000.0
    distance: float = 1.0
    dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    black_level: int = 512
    white_level: int = 16383
    full_well_e: float = 20000.0
    read_noise_dn: float = 2.0

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.f_px, 0, (self.width - 1) / 2], [0, self.f_px, (self.height - 1) / 2], [0, 0, 1.0]])

    def scaled(self, factor: float) -> "SynthCamera":
        """The same field of view at ``factor`` times the pixel count per axis."""
        return SynthCamera(int(round(self.width * factor)), int(round(self.height * factor)), self.f_px * factor,
                           self.distance, self.dist, self.black_level, self.white_level, self.full_well_e,
                           self.read_noise_dn)


def look_at_pose(view_dir, distance: float):
    """Sample-to-camera rotation R (3, 3) and translation t (3,): X_cam = R X_sample + t.

    The camera sits at ``distance * view_dir`` looking at the origin with the sample's
    +y axis pointing up in the image where possible (+x for a view along +y).
    """
    v = np.asarray(view_dir, np.float64)
    v = v / np.linalg.norm(v)
    z = -v
    up = np.array([0.0, 1.0, 0.0])
    if abs(up @ v) > 0.999:
        up = np.array([1.0, 0.0, 0.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    t = -R @ (distance * v)
    return R, t


def perturb_pose(R, t, rng, *, rot_deg: float, trans_m: float):
    """Apply a random rigid positioning error to the sample (rotation about its centre, then shift)."""
    import cv2

    axis = rng.normal(size=3)
    axis *= np.deg2rad(rot_deg) * rng.uniform(0.5, 1.0) / np.linalg.norm(axis)
    dR, _ = cv2.Rodrigues(axis)
    dt = rng.normal(size=3) * trans_m
    dt[2] *= 0.3
    # X_cam = R (dR X + dt) + t
    return R @ dR, R @ dt + t


def project_points(points, R, t, cam: SynthCamera) -> np.ndarray:
    """Image coordinates (N, 2) of sample-local points (N, 3)."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(R, np.float64))
    uv, _ = cv2.projectPoints(np.asarray(points, np.float64).reshape(-1, 1, 3), rvec, np.asarray(t, np.float64),
                              cam.K, np.asarray(cam.dist, np.float64))
    return uv.reshape(-1, 2)


def _pixels_to_plane(uv, R, t, cam: SynthCamera) -> np.ndarray:
    """Sample-plane (x, y) hit by the rays through image points uv (N, 2); NaN where it misses."""
    import cv2

    if any(cam.dist):
        n = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), cam.K, np.asarray(cam.dist, float),
                                    None, None, None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        n = n.reshape(-1, 2)
    else:
        n = (uv - cam.K[[0, 1], [2, 2]]) / cam.f_px
    d = np.concatenate([n, np.ones((len(n), 1))], axis=1) @ R  # ray direction in sample frame
    o = -R.T @ t  # camera centre in sample frame
    s = -o[2] / d[:, 2]
    xy = o[:2] + s[:, None] * d[:, :2]
    xy[s <= 0] = np.nan
    return xy


def _marker_bits(layout: HolderLayout):
    from btfrig.holder import marker_bits

    return np.stack([marker_bits(i, layout) for i in range(layout.n_markers)])


def _flat(refl: float, lamp, camera) -> np.ndarray:
    return spectra.camera_rgb(np.full(31, refl), lamp=lamp, camera=camera)


def sample_weights(xy, *, box: float = 0.0) -> np.ndarray:
    """Mixing weights (N, 3) of the sample texture at (x, y) metres, box-filtered over ``box`` x ``box``."""
    xy = np.asarray(xy, np.float64)
    w = []
    for k in range(3):
        f = _FREQS[k]
        att = np.sinc(f[0] * box) * np.sinc(f[1] * box)
        w.append(1.0 + 0.8 * att * np.cos(2 * np.pi * (xy[..., 0] * f[0] + xy[..., 1] * f[1]) + _PHASES[k]))
    w = np.stack(w, axis=-1)
    return w / 3.0  # weights sum to about 1 (exactly 1 on average)


def _albedo(xy, target: str, layout: HolderLayout, lamp, camera) -> np.ndarray:
    """Camera-RGB albedo (N, 3) at plane points (N, 2) for ``target`` in the opening."""
    x, y = xy[:, 0], xy[:, 1]
    out = np.tile(_flat(layout.plate_reflectance, lamp, camera), (len(xy), 1))
    out[~np.isfinite(x)] = 0.0
    black, white = _flat(0.03, lamp, camera), _flat(0.85, lamp, camera)
    bits = _marker_bits(layout)
    hs, q = layout.marker_size / 2, layout.marker_margin
    for i, c in enumerate(layout.marker_centres):
        dx, dy = x - c[0], y - c[1]
        zone = (np.abs(dx) <= hs + q) & (np.abs(dy) <= hs + q)
        out[zone] = white
        inside = (np.abs(dx) < hs) & (np.abs(dy) < hs)
        nm = layout.marker_modules
        col = np.clip(((dx[inside] + hs) / layout.marker_size * nm).astype(int), 0, nm - 1)
        row = np.clip(((hs - dy[inside]) / layout.marker_size * nm).astype(int), 0, nm - 1)
        out[inside] = np.where(bits[i][row, col][:, None], white, black)
    ho = layout.opening_size / 2
    op = (np.abs(x) <= ho) & (np.abs(y) <= ho)
    xo, yo = x[op], y[op]
    if target == "sample":
        patch = spectra.camera_rgb(spectra.chart_reflectances()[list(SAMPLE_PATCHES)], lamp=lamp, camera=camera)
        out[op] = sample_weights(xy[op]) @ patch
    elif target == "white":
        from btfrig.holder import WHITE_REFLECTANCE

        out[op] = _flat(WHITE_REFLECTANCE, lamp, camera)
    elif target == "chart":
        cam_rgb = spectra.camera_rgb(spectra.chart_reflectances(), lamp=lamp, camera=camera)
        vals = np.tile(black, (len(xo), 1))
        from btfrig.holder import chart_patch_centres

        for p, (px, py) in enumerate(chart_patch_centres(layout)):
            m = (np.abs(xo - px) <= layout.chart_patch / 2) & (np.abs(yo - py) <= layout.chart_patch / 2)
            vals[m] = cam_rgb[p]
        out[op] = vals
    elif target == "chessboard":
        n, s = layout.board_squares, layout.board_square
        i = np.floor((ho - yo - (ho - n * s / 2)) / s).astype(int)
        j = np.floor((xo + n * s / 2) / s).astype(int)
        on = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        vals = np.tile(white, (len(xo), 1))
        vals[on & ((i + j) % 2 == 0)] = black
        out[op] = vals
    else:
        raise ValueError(f"unknown target {target!r}")
    return out


def lamp_profile(xy) -> np.ndarray:
    """Relative irradiance over the plate (N,), 1 at the centre, -12 % at 100 mm radius."""
    return 1.0 - 0.12 * (np.sum(np.asarray(xy) ** 2, axis=-1) / 0.1**2)


#: Texels per millimetre of the plate texture the fast renderer samples (plate, markers, target, lamp
#: falloff): 16/mm is 0.0625 mm, about half a pixel of the 6 MP camera at the pole (0.11 mm per pixel).
TEXTURE_TEXELS_PER_MM = 16.0
#: Frames with at most this many sub-pixel points take the exact path by default (about 10 CPU-s at
#: most, what building one plate texture costs).
AUTO_EXACT_SAMPLES = 2**20
#: Coarse grid step (px) of the cached undistortion map; it is interpolated bilinearly in float64.
_UNDISTORT_STEP_PX = 8
_cache: dict = {}


def _paint_plate(c: np.ndarray, target: str, layout: HolderLayout, lamp, camera) -> np.ndarray:
    """:func:`_albedo` times :func:`lamp_profile` (n, n, 3) float64 at the grid points (x = c[j], y = c[i]).

    The same formulas as :func:`_albedo`, evaluated on the separable grid: every region of the
    plate (marker zones and modules, the opening, chart patches, chessboard squares) is a product
    of a row and a column condition, so it is painted by slices instead of point by point.
    """
    n = len(c)
    tex = np.empty((n, n, 3))
    tex[:] = _flat(layout.plate_reflectance, lamp, camera)
    black, white = _flat(0.03, lamp, camera), _flat(0.85, lamp, camera)
    bits = _marker_bits(layout)
    hs, q, nm = layout.marker_size / 2, layout.marker_margin, layout.marker_modules
    for i, (mx, my) in enumerate(layout.marker_centres):
        dx, dy = c - mx, c - my
        tex[np.ix_(np.abs(dy) <= hs + q, np.abs(dx) <= hs + q)] = white
        ic, ir = np.abs(dx) < hs, np.abs(dy) < hs
        col = np.clip(((dx[ic] + hs) / layout.marker_size * nm).astype(int), 0, nm - 1)
        row = np.clip(((hs - dy[ir]) / layout.marker_size * nm).astype(int), 0, nm - 1)
        tex[np.ix_(ir, ic)] = np.where(bits[i][row][:, col][..., None], white, black)
    ho = layout.opening_size / 2
    oc = np.abs(c) <= ho
    co = c[oc]
    if target == "sample":
        patch = spectra.camera_rgb(spectra.chart_reflectances()[list(SAMPLE_PATCHES)], lamp=lamp, camera=camera)
        xo, yo = np.meshgrid(co, co)
        vals = sample_weights(np.stack([xo, yo], axis=-1)) @ patch
    elif target == "white":
        from btfrig.holder import WHITE_REFLECTANCE

        vals = np.broadcast_to(_flat(WHITE_REFLECTANCE, lamp, camera), (len(co), len(co), 3))
    elif target == "chart":
        from btfrig.holder import chart_patch_centres

        cam_rgb = spectra.camera_rgb(spectra.chart_reflectances(), lamp=lamp, camera=camera)
        vals = np.tile(black, (len(co), len(co), 1))
        for k, (px, py) in enumerate(chart_patch_centres(layout)):
            vals[np.ix_(np.abs(co - py) <= layout.chart_patch / 2, np.abs(co - px) <= layout.chart_patch / 2)] = \
                cam_rgb[k]
    elif target == "chessboard":
        nb, sq = layout.board_squares, layout.board_square
        i = np.floor((ho - co - (ho - nb * sq / 2)) / sq).astype(int)[:, None]
        j = np.floor((co + nb * sq / 2) / sq).astype(int)[None, :]
        on = (i >= 0) & (i < nb) & (j >= 0) & (j < nb)
        vals = np.tile(white, (len(co), len(co), 1))
        vals[on & ((i + j) % 2 == 0)] = black
    else:
        raise ValueError(f"unknown target {target!r}")
    tex[np.ix_(oc, oc)] = vals
    return tex * (1.0 - 0.12 * ((c[None, :] ** 2 + c[:, None] ** 2) / 0.1**2))[..., None]


def _plate_texture(target: str, layout: HolderLayout, lamp, camera, texels_per_mm: float) -> np.ndarray:
    """Camera-RGB albedo times the lamp falloff (n, n, 3) float32 over the whole plate, row i = +y upward.

    Texel (i, j) is the analytic albedo at its centre x = -P/2 + (j + 1/2) d, y = -P/2 + (i + 1/2) d
    (P the plate size, d the texel size), painted by :func:`_paint_plate`. Cached: one texture per
    (target, lamp, camera, layout) in a process, the last four kept.
    """
    key = ("tex", target, str(lamp), camera, id(layout), float(texels_per_mm))
    if key not in _cache:
        n = int(np.ceil(layout.plate_size * 1000 * texels_per_mm))
        c = -layout.plate_size / 2 + (np.arange(n) + 0.5) * (layout.plate_size / n)
        tex = _paint_plate(c, target, layout, lamp, camera).astype(np.float32)
        for k in [k for k in _cache if k[0] == "tex"][:-3]:
            del _cache[k]
        _cache[key] = tex
    return _cache[key]


def _normalized_rays(cam: SynthCamera) -> np.ndarray:
    """Undistorted normalized image coordinates (H, W, 2) float32 of every pixel centre; cached per camera.

    ``cv2.undistortPoints`` runs on a grid every :data:`_UNDISTORT_STEP_PX` px and the pixels
    interpolate it bilinearly (in float64; the lens's distortion is a low-order polynomial, so the
    interpolation error is below 1e-4 px for the configs' lenses; float32 then rounds to 2e-4 px
    at the 6 MP camera's corners).
    """
    import cv2

    key = ("rays", cam.width, cam.height, cam.f_px, tuple(cam.dist))
    if key in _cache:
        return _cache[key]
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    out = np.empty((cam.height, cam.width, 2), np.float32)
    if not any(cam.dist):
        out[..., 0] = ((np.arange(cam.width) - cx) / cam.f_px)[None, :]
        out[..., 1] = ((np.arange(cam.height) - cy) / cam.f_px)[:, None]
    else:
        st = _UNDISTORT_STEP_PX
        gu = np.arange(0, cam.width + st, st, dtype=np.float64)
        gv = np.arange(0, cam.height + st, st, dtype=np.float64)
        uv = np.stack(np.meshgrid(gu, gv), axis=-1).reshape(-1, 1, 2)
        grid = cv2.undistortPoints(uv, cam.K, np.asarray(cam.dist, float), None, None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        grid = grid.reshape(len(gv), len(gu), 2)
        fu = np.arange(cam.width) / st
        iu = np.minimum(fu.astype(int), grid.shape[1] - 2)
        wu = (fu - iu)[:, None]
        for v in range(cam.height):  # row by row: the float64 temporaries stay small
            fv = v / st
            iv = min(int(fv), grid.shape[0] - 2)
            wv = fv - iv
            r0 = grid[iv, iu] * (1 - wu) + grid[iv, iu + 1] * wu
            r1 = grid[iv + 1, iu] * (1 - wu) + grid[iv + 1, iu + 1] * wu
            out[v] = r0 * (1 - wv) + r1 * wv
    for k in [k for k in _cache if k[0] == "rays"]:
        del _cache[k]
    _cache[key] = out
    return out


def _signal_fast(cam: SynthCamera, R, t, box, *, target, supersample, layout, lamp, camera) -> np.ndarray:
    """Mean albedo x falloff (v1-v0, u1-u0, 3) float32 over ``supersample``^2 sub-pixel points per pixel.

    Each sub-pixel point's ray meets the plate plane exactly (the pixel centre's undistorted ray,
    moved by the sub-pixel offset over the focal length: the lens's local scale differs from 1 by
    < 0.5 % in the configs' fields, i.e. < 0.002 px at the sub-pixel points), and the plate texture
    is sampled bilinearly there with ``cv2.remap``.
    """
    import cv2

    u0, v0, u1, v1 = box
    tex = _plate_texture(target, layout, lamp, camera, TEXTURE_TEXELS_PER_MM)
    n_tex = tex.shape[0]
    d_tex = layout.plate_size / n_tex
    nrm = _normalized_rays(cam)[v0:v1, u0:u1]
    Rm, tv = np.asarray(R, np.float64), np.asarray(t, np.float64)
    o = -Rm.T @ tv  # camera centre in the sample frame
    # texel coordinates of a plane point: (x + P/2) / d - 1/2, folded into the ray's terms (float32)
    o_t = ((o[:2] + layout.plate_size / 2) / d_tex - 0.5).astype(np.float32)
    Rt = Rm.astype(np.float32)
    acc = np.zeros((v1 - v0, u1 - u0, 3), np.float32)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    for oy in offs:
        for ox in offs:
            nx = nrm[..., 0] + np.float32(ox / cam.f_px)
            ny = nrm[..., 1] + np.float32(oy / cam.f_px)
            # ray direction in the sample frame: [nx, ny, 1] @ R
            dx, dy, dz = (nx * Rt[0, k] + ny * Rt[1, k] + Rt[2, k] for k in range(3))
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.float32(-o[2] / d_tex) / dz  # ray parameter in texels per unit direction
            mx, my = o_t[0] + s * dx, o_t[1] + s * dy
            miss = ~(s > 0) | ~np.isfinite(mx) | ~np.isfinite(my)
            mx[miss], my[miss] = -10.0, -10.0
            acc += cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return acc / supersample**2


def _signal_exact(cam: SynthCamera, R, t, box, *, target, supersample, layout, lamp, camera) -> np.ndarray:
    """The same mean as :func:`_signal_fast`, evaluated point by point from the analytic scene (slow).

    The stand-in's original renderer (about a minute per 6 MP frame), kept as the reference that
    the fast path is tested against.
    """
    u0, v0, u1, v1 = box
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    acc = np.zeros(uu.shape + (3,))
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    for oy in offs:
        for ox in offs:
            uv = np.stack([uu.ravel() + ox, vv.ravel() + oy], axis=1)
            xy = _pixels_to_plane(uv, R, t, cam)
            on = np.all(np.abs(np.nan_to_num(xy, nan=1.0)) <= layout.plate_size / 2, axis=1)
            a = np.zeros((len(uv), 3))
            a[on] = _albedo(xy[on], target, layout, lamp, camera) * lamp_profile(xy[on])[:, None]
            acc += a.reshape(acc.shape)
    return acc / supersample**2


def render_cfa(cam: SynthCamera, R, t, *, target: str, light_dir, exposure: float, rng=None,
               supersample: int = 3, layout: HolderLayout = DEFAULT_HOLDER, lamp="D65",
               camera: str = spectra.DEFAULT_CAMERA, lamp_on: bool = True, noise: bool = True,
               exact: bool | None = None) -> np.ndarray:
    """Render one RGGB raw frame (H, W) uint16 with black level, noise and clipping.

    ``exposure`` scales the signal: 1.0 puts a perfect white lit along the normal at the
    lamp centre at 70 % of the sensor's range in green. Each pixel is the mean over
    ``supersample`` x ``supersample`` sub-pixel points. By default the scene is sampled from a
    plate texture of :data:`TEXTURE_TEXELS_PER_MM` (about 1.4 CPU-s per 6 MP frame, plus about
    10 CPU-s once per target and process to build the texture); ``exact=True`` evaluates the
    analytic scene at every point (about a minute per 6 MP frame). The two differ only where the
    scene has edges (markers, chart, chessboard), by the texture's bilinear blur (a texel,
    0.06 mm); ``tests/test_synthetic_fast.py`` states the tolerance. ``exact=None`` (default)
    takes the exact path for frames of at most :data:`AUTO_EXACT_SAMPLES` sub-pixel points, where
    it is cheaper than building the texture (the small frames of the tests render as before,
    bit for bit), the fast one above. The noise draws are the same in both.
    """
    h, w = cam.height, cam.width
    ld = np.asarray(light_dir, np.float64)
    cos_l = max(ld[2] / np.linalg.norm(ld), 0.0)
    # only pixels that can see the plate are rendered (bounding box of the projected plate)
    hp = layout.plate_size / 2 + 0.002
    box = project_points(np.array([[-hp, -hp, 0], [hp, -hp, 0], [hp, hp, 0], [-hp, hp, 0]]), R, t, cam)
    u0, v0 = np.clip(np.floor(box.min(0)).astype(int) - 2, 0, [w, h])
    u1, v1 = np.clip(np.ceil(box.max(0)).astype(int) + 3, 0, [w, h])
    full = cam.white_level - cam.black_level
    cfa = np.zeros((h, w))
    if lamp_on and u1 > u0 and v1 > v0:
        if exact is None:
            exact = (u1 - u0) * (v1 - v0) * supersample**2 <= AUTO_EXACT_SAMPLES
        fn = _signal_exact if exact else _signal_fast
        dn = fn(cam, R, t, (u0, v0, u1, v1), target=target, supersample=supersample, layout=layout, lamp=lamp,
                camera=camera) * cos_l * (0.7 * full * exposure)  # the old renderer's order: same bits
        # RGGB: the channel of photosite (v, u) is (v % 2) + (u % 2)
        ch = (np.arange(v0, v1)[:, None] % 2) + (np.arange(u0, u1)[None, :] % 2)
        cfa[v0:v1, u0:u1] = np.take_along_axis(dn, ch[..., None], axis=2)[..., 0]
    if noise:
        rng = np.random.default_rng() if rng is None else rng
        e_per_dn = cam.full_well_e / full
        cfa = rng.poisson(np.maximum(cfa, 0) * e_per_dn) / e_per_dn + rng.normal(0, cam.read_noise_dn, cfa.shape)
    return np.clip(np.round(cfa + cam.black_level), 0, cam.white_level).astype(np.uint16)


def write_dng(path, cfa, *, black_level: int, white_level: int, exposure_s: float = 0.01) -> None:
    """Write an RGGB Bayer DNG that LibRaw reads bit-exactly, atomically."""
    import io

    import tifffile

    from btfrig.fileio import atomic_write_bytes

    def rat(vals):
        return [v for x in vals for v in (int(round(x * 10000)), 10000)]

    tags = [(33421, "H", 2, (2, 2), True), (33422, "B", 4, (0, 1, 1, 2), True), (50706, "B", 4, (1, 4, 0, 0), True),
            (50708, "s", 0, "btfrig synthetic stand-in", True), (50714, "H", 1, (int(black_level),), True),
            (50717, "H", 1, (int(white_level),), True), (50721, "2i", 9, rat(np.eye(3).ravel()), True),
            (50728, "2I", 3, [1, 1, 1, 1, 1, 1], True), (50778, "H", 1, (21,), True),
            (33434, "2I", 1, [int(round(exposure_s * 1e6)), 1000000], True)]
    buf = io.BytesIO()
    tifffile.imwrite(buf, np.asarray(cfa, np.uint16), photometric=32803, extratags=tags, subfiletype=0)
    atomic_write_bytes(path, buf.getvalue())


def sample_truth(resolution: int, light_dir, *, layout: HolderLayout = DEFAULT_HOLDER, lamp="D65") -> np.ndarray:
    """The exact normtexture (R, R, 3) linear sRGB of the synthetic sample lit from ``light_dir``.

    Box-filtered over each texel; reflectance factor convention of docs/architecture.md
    (albedo times cos(theta_l)); the lamp's spatial falloff is removed by the white
    reference, so it is absent here.
    """
    ld = np.asarray(light_dir, np.float64)
    cos_l = max(ld[2] / np.linalg.norm(ld), 0.0)
    xy = layout.texel_centres(resolution)
    w = sample_weights(xy, box=layout.opening_size / resolution)
    ref = spectra.reference_srgb(spectra.chart_reflectances()[list(SAMPLE_PATCHES)], lamp=lamp)
    return (w @ ref * cos_l).astype(np.float32)
