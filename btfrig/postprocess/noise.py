"""Per-texel noise estimate: the sensor model propagated through HDR merge, demosaic, resampling and calibration.

A normtexture texel is a linear function of the photosites of each exposure of its shot (dark
subtraction, bilinear demosaic, the HDR merge's selection of exposures, the resampling's
weights), followed by the white division and the colour correction. Its variance is therefore

    var(texel_c) = G_c * v_c

with ``v_c`` the variance of one merged photosite of channel ``c`` at the texel's signal and ``G_c``
the sum of the squared weights of the photosites in the texel (the *spatial gain*):

* ``v_c`` (:func:`merged_variance`), in (DN / s)^2 at unit gain, from the sensor model of the run's
  config (:func:`sensor_noise`; the simulator's :mod:`btfrig.sim.sensor` law): each exposure ``i``
  (``s_i = t_i g_i``) the merge uses at that signal contributes shot noise ``g_i c x_i``, read noise
  ``(g_i c sigma_r)^2``, dark-current shot noise, the subtracted dark frame's read noise (where the
  run has darks) and 1/12 DN^2 of quantization, with ``x_i = R s_i`` the texel's signal in DN and
  ``c`` DN per electron; the merge ``R = sum x_i / sum s_i`` (:func:`btfrig.postprocess.hdr.merge_exposures`)
  divides the sum of those by ``(sum s_i)^2``. The exposures used are those whose signal is above
  the merge's noise floor and below 98 % of the range (the merge's per-photosite test, judged on the
  texel's mean; where none is, the longest exposure, as the merge does).
* ``G_c``: in closed form where the resampling takes one sample per texel (:func:`bayer_sample_gain`:
  exact), else (:func:`spatial_gain`) a unit-variance white-noise image of photosites pushed through the
  same demosaic and the same resampling as the shot, squared, and smoothed over ``smooth_texels`` (its
  expectation is exactly ``G_c``; the smoothing averages its chi-square scatter, and also the texel-to-texel
  beat of the samples against the photosites, which it cannot follow).
* the white division scales by ``1 / E_c``; the colour correction (a matrix over expanded terms) is
  linearized at the texel (:func:`reflectance_and_sigma`: one finite difference per channel, of one sigma).

Left out: the white reference's own noise (it is measured at ``white_resolution``, many pixels per
texel, and its error is common to every shot of a view: a bias, not noise), registration error,
and the correlation of neighbouring texels (the estimate is per texel).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from btfrig.postprocess.planes import from_planes, to_planes

__all__ = ["SensorNoise", "sensor_noise", "merged_variance", "spatial_gain", "bayer_sample_gain",
           "reflectance_sigma", "reflectance_and_sigma"]


@dataclass(frozen=True)
class SensorNoise:
    """The sensor's noise model: DN per electron at gain 1, read noise and dark current (electrons)."""

    dn_per_e: float
    read_noise_e: float
    dark_current_e_per_s: float = 0.0

    def to_record(self) -> dict:
        return {"dn_per_e": self.dn_per_e, "read_noise_e": self.read_noise_e,
                "dark_current_e_per_s": self.dark_current_e_per_s}


def sensor_noise(config_data: dict | None) -> SensorNoise:
    """The run's sensor noise model from its config (plain data).

    Levels from ``camera.sensor`` (``black_level``, ``white_level``, ``bit_depth``), else ``sim.sensor``;
    full well and read noise from ``acquisition.exposure`` (``full_well_e``, ``read_noise_e``) where set,
    else ``sim.sensor``, else 20000 e and 3 e (the simulator's defaults); dark current from
    ``sim.sensor.dark_current_e_per_s`` (0: the simulator has none).
    """
    data = config_data or {}
    sim = (data.get("sim") or {}).get("sensor") or {}
    cam = (data.get("camera") or {}).get("sensor") or {}
    ex = ((data.get("acquisition") or {}).get("exposure") or {})
    bits = int(cam.get("bit_depth", sim.get("bits", 12)))
    black = float(cam.get("black_level", sim.get("black_level", 256)))
    white = float(cam.get("white_level") or sim.get("white_level") or 2 ** bits - 1)
    full_well = float(ex.get("full_well_e") or sim.get("full_well_e") or 20000.0)
    read = ex.get("read_noise_e")
    read = float(read if read is not None else sim.get("read_noise_e", 3.0))
    return SensorNoise((white - black) / full_well, read, float(sim.get("dark_current_e_per_s", 0.0)))


def merged_variance(rad, exposures, *, noise: SensorNoise, full_scale: float, noise_floor: float,
                    dark_subtracted: bool = False) -> np.ndarray:
    """Variance ((DN/s)^2 at unit gain, float32, shape of ``rad``) of one merged photosite at radiance ``rad``.

    Parameters
    ----------
    rad : ndarray (..., 3) float
        Merged radiance, DN/s at unit gain (the texture before the white division).
    exposures : sequence of (exposure_s, gain)
        The shot's bracket.
    noise : SensorNoise
    full_scale : float
        ``white - black``, DN.
    noise_floor : float
        The merge's floor, a fraction of ``full_scale`` (``postprocess.noise_floor``).
    dark_subtracted : bool
        A dark frame (one frame's read noise) was subtracted from every exposure.
    """
    import cv2

    rad = np.asarray(rad, np.float32)
    # var_x of one exposure is a r + c (a = k s, c its constant), so the merged variance is
    # (r A + C) / D^2 with A, C, D the sums of a, c, s over the exposures that serve the photosite's
    # peak: on channel planes, not (..., 3) arrays (numpy reduces and broadcasts over a short last
    # axis slowly)
    planes = to_planes(rad)
    np.clip(planes, 0.0, None, out=planes)
    peak = planes.max(axis=0) if len(planes) != 3 else np.maximum(np.maximum(planes[0], planes[1]), planes[2])
    # which exposures serve each photosite, one bit each (eight exposures to a uint8 code); the sums A,
    # C and D of a code's exposures are then table lookups (cv2.LUT) instead of masked sums
    exps = sorted(exposures, key=lambda e: float(e[0]) * float(e[1]))
    if not exps:
        raise ValueError("merged_variance: no exposure")
    terms = []
    for t, g in exps:
        s = float(t) * float(g)
        k = float(g) * noise.dn_per_e  # DN per electron at this gain
        const = k * k * (noise.read_noise_e ** 2 * (2.0 if dark_subtracted else 1.0)
                         + noise.dark_current_e_per_s * float(t)) + 1.0 / 12.0  # DN^2 of x = R s
        terms.append((np.float32(k * s), np.float32(const), np.float32(s)))
    lit = np.empty(peak.shape, np.float32)
    used = np.empty(peak.shape, bool)
    below = np.empty(peak.shape, bool)
    code = np.empty(peak.shape, np.uint8)
    sums = None
    for g0 in range(0, len(exps), 8):
        group = range(g0, min(g0 + 8, len(exps)))
        code.fill(0)
        for bit, i in enumerate(group):
            np.multiply(peak, terms[i][2], out=lit)
            np.greater_equal(lit, np.float32(noise_floor * full_scale), out=used)
            np.less(lit, np.float32(0.98 * full_scale), out=below)
            used &= below
            code |= used.view(np.uint8) << np.uint8(bit)
        lut = np.zeros((3, 256), np.float32)
        for c in range(1, 1 << len(group)):
            for bit, i in enumerate(group):
                if c >> bit & 1:
                    lut[:, c] += terms[i]  # float32, in exposure order
        part = [cv2.LUT(code.reshape(1, -1), lut[j].reshape(1, 256)).reshape(peak.shape) for j in range(3)]
        sums = part if sums is None else [a + b for a, b in zip(sums, part)]
    A, C, D = sums
    none = D <= 0  # the merge takes the longest exposure where none is above the floor
    if none.any():
        A[none], C[none], D[none] = terms[-1]
    D *= D
    inv = np.float32(1.0) / D
    A *= inv
    C *= inv
    for p in planes:
        p *= A
        p += C
    return from_planes(planes, rad.shape)


#: Side of the repeated white-noise field of :func:`spatial_gain`, photosites.
NOISE_TILE = 1024


@functools.lru_cache(maxsize=2)
def _noise_tile(seed: int) -> np.ndarray:
    tile = np.random.default_rng(seed).standard_normal((NOISE_TILE, NOISE_TILE), dtype=np.float32)
    tile.setflags(write=False)
    return tile


def spatial_gain(demosaic, resample, shape, *, seed: int = 0, smooth_texels: float = 8.0) -> np.ndarray:
    """``G_c`` (R, R, 3) float32: the sum of the squared photosite weights of each texel.

    ``demosaic(cfa (H, W) float32) -> (h, w, 3)`` and ``resample(rgb) -> (R, R, 3)`` are the shot's own
    (linear) steps; ``shape`` is the photosite box the demosaic reads. The expectation of the squared
    response to unit white noise is ``G_c``; a Gaussian of ``smooth_texels`` averages its scatter. At several
    samples per texel, 8 texels left 6-21 % RMS error per texel against the exact ``G_c`` where 3 left
    15-30 % (``benchmarks/noise_gain.py``, three geometries): the exact gain's own texel-to-texel spread
    there (4-18 %) is a beat that no smoothing follows, and the scatter falls with the smoothing's area.
    The noise is one :data:`NOISE_TILE` square field per ``seed``, repeated: far wider than any texel's
    photosites, so each texel still sees white noise, and the same box always gets the same field.
    """
    import cv2

    tile = _noise_tile(seed)
    h, w = (int(n) for n in shape)
    z = np.tile(tile, (-(-h // tile.shape[0]), -(-w // tile.shape[1])))[:h, :w]
    tex = np.asarray(resample(demosaic(z)), np.float32)
    g = tex * tex
    if smooth_texels > 0:
        k = 2 * int(np.ceil(3.0 * smooth_texels)) + 1  # +-3 sigma (OpenCV's default reaches 4: 1.6x the cost)
        g = cv2.GaussianBlur(g, (k, k), float(smooth_texels), borderType=cv2.BORDER_REFLECT)
    return g


#: Texels per block of :func:`bayer_sample_gain`: its dozen scratch rows stay in the cache.
GAIN_CHUNK_TEXELS = 65536


def bayer_sample_gain(map_x, map_y, tile, origin=(0, 0)) -> np.ndarray | None:
    """``G_c`` (R, R, 3) float32, exactly, of texels resampled by one bilinear sample of a bilinear demosaic.

    Where :func:`btfrig.postprocess.registration.rectify` takes one sample per texel (the texel is at
    most a pixel wide: the seed's 1024^2 normtexture from a 6 MP frame, the demo's 256^2 from the small
    camera), the texel is ``sum_e beta_e D_c(q_e)`` over the four pixels ``q_e`` around the sample
    position, with ``beta`` the bilinear weights and ``D_c`` the bilinear demosaic
    (:func:`btfrig.postprocess.raw.demosaic_bilinear`, away from the frame edge), so its photosite
    weights, and the sum of their squares, are known in closed form:

    * red and blue: the colour's photosites are a separable lattice and its kernel is
      ``[1/2, 1, 1/2]`` in each axis, so ``G = g(f_x, p_x) g(f_y, p_y)`` with ``f`` the fraction of the
      sample position, ``p`` 0 where the pixel ``floor(position)`` is on the colour's column (row), and
      ``g(f, 0) = (1 - f/2)^2 + (f/2)^2``, ``g(f, 1) = ((1 - f)/2)^2 + ((1 + f)/2)^2``;
    * green: with ``a, b`` the weights of the two corners on green photosites and ``c, d`` those of the
      two off them, ``G = (a + s)^2 + (b + s)^2 + (c^2 + d^2)/8`` with ``s = (c + d)/4`` (each off-green
      corner is the mean of its four green neighbours, two of them corners).

    No noise field, so no scatter and no smoothing: the squared white-noise response that
    :func:`spatial_gain` smooths scatters by about 35 % a texel at 1024^2 from a 6 MP frame, and its
    smoothing flattens a real beat of the same size (texels on a photosite are noisier than texels
    between photosites; ``benchmarks/noise_gain.py``).

    Parameters
    ----------
    map_x, map_y : ndarray (R, R) float32
        The texel's sample position, pixels of the resampled image (``cv2.remap``'s maps).
    tile : ndarray (2, 2) int
        Colour (0 R, 1 G, 2 B) of frame photosites ``[y % 2, x % 2]`` (:attr:`btfrig.postprocess.raw.BayerRaw.tile`).
    origin : (x0, y0) int
        Frame pixel of the resampled image's pixel (0, 0).

    Returns
    -------
    ndarray (R, R, 3) float32, or None when ``tile`` is not a Bayer pattern (two greens on a diagonal,
    red and blue on the other).
    """
    tile = np.asarray(tile)
    where = {c: [(int(i), int(j)) for i, j in zip(*np.nonzero(tile == c))] for c in (0, 1, 2)}
    if tile.shape != (2, 2) or len(where[0]) != 1 or len(where[2]) != 1 or len(where[1]) != 2 \
            or (sum(where[0][0]) - sum(where[2][0])) % 2 or (sum(where[1][0]) - sum(where[1][1])) % 2:
        return None
    (ry, rx), (by, bx), (gy, gx) = where[0][0], where[2][0], where[1][0]
    mx = np.asarray(map_x, np.float32)
    my = np.asarray(map_y, np.float32)
    shape = mx.shape
    mx, my = mx.reshape(-1), my.reshape(-1)
    n = mx.size
    out = np.empty((3, n), np.float32)
    m = max(min(GAIN_CHUNK_TEXELS, n), 1)
    scratch = [np.empty(m, np.float32) for _ in range(10)]
    ox, oy = int(origin[0]), int(origin[1])
    for i in range(0, n, GAIN_CHUNK_TEXELS):
        j = min(i + GAIN_CHUNK_TEXELS, n)
        k = j - i
        fx, fy, px, py, ga, gb, a, b, c, d = (s_[:k] for s_ in scratch)
        for pos, shift, f, p in ((mx[i:j], ox, fx, px), (my[i:j], oy, fy, py)):
            np.add(pos, np.float32(shift % 2), out=f)  # frame coordinate mod 2 (parity kept)
            np.floor(f, out=p)
            f -= p  # the fraction
            p *= np.float32(0.5)  # the pixel's parity: p/2 - floor(p/2), times 2
            np.subtract(p, np.floor(p), out=p)
            p *= np.float32(2.0)
        # red and blue: g(f, 0) = 1 - f + f^2/2 on the colour's column, + (f - 1/2) off it
        for ch, (cy, cx) in ((0, (ry, rx)), (2, (by, bx))):
            for f, p, off, g in ((fx, px, cx, ga), (fy, py, cy, gb)):
                np.multiply(f, np.float32(0.5), out=g)
                g -= np.float32(1.0)
                g *= f
                g += np.float32(1.0)  # 1 - f + f^2/2
                if off:  # the colour's column is odd: off it where p == 0
                    np.subtract(np.float32(1.0), p, out=a)
                    a *= f - np.float32(0.5)
                else:
                    np.multiply(p, f - np.float32(0.5), out=a)
                g += a
            np.multiply(ga, gb, out=out[ch, i:j])
        # green: mirror x where the pixel is off green, so that corners (0, 0) and (1, 1) are on green
        np.add(px, py, out=a)
        if (gx + gy) % 2:
            a += np.float32(1.0)
        np.subtract(a, np.floor(a * np.float32(0.5)) * np.float32(2.0), out=a)  # 1 off green
        np.multiply(fx, np.float32(-2.0), out=b)
        b += np.float32(1.0)
        b *= a
        fx += b  # fx, or 1 - fx off green
        np.subtract(np.float32(1.0), fx, out=ga)  # 1 - fx
        np.subtract(np.float32(1.0), fy, out=gb)  # 1 - fy
        np.multiply(ga, gb, out=a)  # on green (0, 0)
        np.multiply(fx, fy, out=b)  # on green (1, 1)
        np.multiply(fx, gb, out=c)  # off (1, 0)
        np.multiply(ga, fy, out=d)  # off (0, 1)
        np.add(c, d, out=px)
        px *= np.float32(0.25)  # s
        a += px
        b += px
        np.multiply(a, a, out=py)
        np.multiply(b, b, out=a)
        py += a
        c *= c
        d *= d
        c += d
        c *= np.float32(0.125)
        np.add(py, c, out=out[1, i:j])
    return from_planes(out, shape + (3,))


def reflectance_sigma(texture_rad, variance, E, colour=None) -> np.ndarray:
    """Sigma (R, R, 3) float32 of the reflectance ``colour(texture_rad / E)`` given ``variance`` of ``texture_rad``
    (the second of :func:`reflectance_and_sigma`)."""
    return reflectance_and_sigma(texture_rad, variance, E, colour, reflectance=False)[1]


def reflectance_and_sigma(texture_rad, variance, E, colour=None, *, reflectance: bool = True):
    """The reflectance ``colour(texture_rad / E)`` and its sigma, each (R, R, 3) float32.

    The colour correction (``colour.apply``) is linearized at each texel by one finite difference of one
    sigma per camera channel (channels are independent: each comes from its own photosites). A
    correction with an ``apply_with_sigma(rgb, sigma)`` method
    (:meth:`btfrig.postprocess.colourcal.ColourCorrection.apply_with_sigma`) computes both in one pass;
    one with only ``apply`` takes four corrections. ``reflectance=False`` returns None for the first
    where it is not computed anyway.
    """
    t0, sig = _white_divided(texture_rad, variance, E)
    if colour is None:
        return t0, sig
    if hasattr(colour, "apply_with_sigma"):
        return colour.apply_with_sigma(t0, sig, apply=reflectance)
    from btfrig.postprocess.colourcal import finite_step_sigma

    base = colour.apply(t0)
    return base, finite_step_sigma(colour.apply, t0, sig, base=base)


def _white_divided(texture_rad, variance, E):
    """``texture_rad / E`` and ``sqrt(variance) / E`` (negative variances as 0), float32."""
    E = np.asarray(E, np.float32)
    sig = np.sqrt(np.clip(np.asarray(variance, np.float32), 0.0, None))
    sig /= E
    return np.asarray(np.asarray(texture_rad, np.float32) / E, np.float32), sig
