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
* ``G_c`` (:func:`spatial_gain`): a unit-variance white-noise image of photosites pushed through the
  same demosaic and the same resampling as the shot, squared, and smoothed over ``smooth_texels``
  (its expectation is exactly ``G_c``; the smoothing averages its chi-square scatter).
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

__all__ = ["SensorNoise", "sensor_noise", "merged_variance", "spatial_gain", "reflectance_sigma",
           "reflectance_and_sigma"]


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
    rad = np.asarray(rad, np.float32)
    # var_x of one exposure is a r + c (a = k s, c its constant), so the merged variance is
    # (r A + C) / D^2 with A, C, D the sums of a, c, s over the exposures that serve the photosite's
    # peak: on channel planes, not (..., 3) arrays (numpy reduces and broadcasts over a short last
    # axis slowly)
    planes = to_planes(rad)
    np.clip(planes, 0.0, None, out=planes)
    peak = planes.max(axis=0) if len(planes) != 3 else np.maximum(np.maximum(planes[0], planes[1]), planes[2])
    A = np.zeros(peak.shape, np.float32)
    C = np.zeros(peak.shape, np.float32)
    D = np.zeros(peak.shape, np.float32)
    lit = np.empty(peak.shape, np.float32)
    last = None
    for t, g in sorted(exposures, key=lambda e: float(e[0]) * float(e[1])):
        s = float(t) * float(g)
        k = float(g) * noise.dn_per_e  # DN per electron at this gain
        const = k * k * (noise.read_noise_e ** 2 * (2.0 if dark_subtracted else 1.0)
                         + noise.dark_current_e_per_s * float(t)) + 1.0 / 12.0  # DN^2 of x = R s
        np.multiply(peak, np.float32(s), out=lit)
        used = (lit >= noise_floor * full_scale) & (lit < 0.98 * full_scale)
        A[used] += np.float32(k * s)
        C[used] += np.float32(const)
        D[used] += np.float32(s)
        last = (k * s, const, s)
    assert last is not None, "merged_variance: no exposure"
    none = D <= 0  # the merge takes the longest exposure where none is above the floor
    if none.any():
        A[none], C[none], D[none] = last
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


def spatial_gain(demosaic, resample, shape, *, seed: int = 0, smooth_texels: float = 3.0) -> np.ndarray:
    """``G_c`` (R, R, 3) float32: the sum of the squared photosite weights of each texel.

    ``demosaic(cfa (H, W) float32) -> (h, w, 3)`` and ``resample(rgb) -> (R, R, 3)`` are the shot's own
    (linear) steps; ``shape`` is the photosite box the demosaic reads. The expectation of the squared
    response to unit white noise is ``G_c``; a Gaussian of ``smooth_texels`` averages its scatter.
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
