"""Spectra the simulator needs: camera sensitivities, the lamp, CIE XYZ, ColorChecker patches.

Everything is sampled on :data:`WAVELENGTHS` (380-780 nm, 5 nm), the grid of the
measured camera sensitivities in colour-science. Mitsuba's ``specfilm`` integrates
``channel_k = sum_lambda L(lambda) s_k(lambda) dlambda`` with ``dlambda`` in nm (no
normalisation; checked by rendering a white diffuser), and :func:`camera_rgb` computes
the same integral, so the planar stand-in and Mitsuba agree.

Units: lamp spectra are normalised to unit *luminance weight*
(``sum S ybar / sum ybar = 1``), so ``lamp.irradiance`` scales a daylight-like light
whose photometric strength is independent of its colour. Camera sensitivities are
colour-science's (peak 1 per channel).
"""

from __future__ import annotations

import functools
import warnings

import numpy as np

from btfrig.charts import is_spectrum_file, load_chart, read_lamp_spectrum
from btfrig.errors import ConfigError

__all__ = [
    "WAVELENGTHS", "DLAMBDA", "camera_sensitivities", "lamp_spectrum", "cie_xyz_cmfs",
    "colorchecker_reflectances", "camera_rgb", "xyz_white_scale", "XYZ_TO_LINEAR_SRGB",
    "mi_spectrum", "srgb_to_camera_matrix", "dng_colour_tags", "srgb_reflectance_spectrum",
    "camera_band_reflectance",
]

WAVELENGTHS = np.arange(380.0, 781.0, 5.0)
DLAMBDA = 5.0

#: CIE XYZ -> linear sRGB (IEC 61966-2-1, D65 white).
XYZ_TO_LINEAR_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                               [-0.9692660, 1.8760108, 0.0415560],
                               [0.0556434, -0.2040259, 1.0572252]])


def _colour():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # colour warns about optional dependencies on import
        import colour
    return colour


def _on_grid(sd) -> np.ndarray:
    """Values of a colour SpectralDistribution / MultiSpectralDistributions on WAVELENGTHS."""
    lo, hi = float(sd.wavelengths[0]), float(sd.wavelengths[-1])
    w = np.clip(WAVELENGTHS, lo, hi)
    vals = np.asarray(sd.values, dtype=np.float64)
    if vals.ndim == 1:
        out = np.interp(w, sd.wavelengths, vals)
    else:
        out = np.stack([np.interp(w, sd.wavelengths, vals[:, k]) for k in range(vals.shape[1])], axis=-1)
    outside = (WAVELENGTHS < lo) | (WAVELENGTHS > hi)
    out[outside] = 0.0
    return out


@functools.lru_cache(maxsize=4)
def camera_sensitivities(model: str = "Nikon 5100 (NPL)") -> np.ndarray:
    """Measured R, G, B spectral sensitivities of a real camera, (N, 3) on WAVELENGTHS, peak 1."""
    colour = _colour()
    if model not in colour.MSDS_CAMERA_SENSITIVITIES:
        raise ConfigError(f"sim.sensor.camera_model: unknown camera {model!r}; "
                         f"known: {list(colour.MSDS_CAMERA_SENSITIVITIES.keys())}")
    out = _on_grid(colour.MSDS_CAMERA_SENSITIVITIES[model])
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=1)
def cie_xyz_cmfs() -> np.ndarray:
    """CIE 1931 2 degree colour matching functions (N, 3) on WAVELENGTHS."""
    out = _on_grid(_colour().MSDS_CMFS["CIE 1931 2 Degree Standard Observer"])
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def lamp_spectrum(kind: str = "D65", temperature_k: float = 6000.0) -> np.ndarray:
    """Relative spectral power of the lamp (N,), normalised to ``sum S ybar / sum ybar = 1``.

    ``kind``: ``"D65"``, ``"blackbody"`` (at ``temperature_k``) or the path of a measured lamp's CSV.
    """
    colour = _colour()
    if kind == "D65":
        s = _on_grid(colour.SDS_ILLUMINANTS["D65"])
    elif kind == "blackbody":
        s = colour.colorimetry.planck_law(WAVELENGTHS * 1e-9, float(temperature_k))
    elif is_spectrum_file(kind):  # a measured lamp (btfrig.charts.read_lamp_spectrum), dark outside its range
        wl, val = read_lamp_spectrum(str(kind))
        s = np.interp(WAVELENGTHS, wl, val, left=0.0, right=0.0)
    else:
        raise ConfigError(f"sim.lamp.spectrum: must be 'D65', 'blackbody' or a measured lamp's .csv file, "
                          f"not {kind!r}")
    y = cie_xyz_cmfs()[:, 1]
    s = np.asarray(s, np.float64) / (np.sum(s * y) / np.sum(y))
    s.setflags(write=False)
    return s


@functools.lru_cache(maxsize=8)
def colorchecker_reflectances(chart: str = "ColorChecker N Ohta") -> np.ndarray:
    """Spectral reflectances (P, N) of a chart's patches on WAVELENGTHS, chart order.

    ``chart``: a preset or a CGATS/CSV file (:func:`btfrig.charts.load_chart`; Lab-only charts such as the
    ColorChecker SG come with recovered spectra). The default, N Ohta's 24 spectra, is zero outside
    their 380-780 nm like every spectrum here; a file's spectra keep their end values beyond their range.
    """
    if chart == "ColorChecker N Ohta":
        cc = _colour().SDS_COLOURCHECKERS[chart]
        out = np.stack([_on_grid(cc[k]) for k in cc.keys()])
    else:
        out = load_chart(chart).spectra(WAVELENGTHS)
    out.setflags(write=False)
    return out


def camera_rgb(reflectance, *, lamp, sensitivities, irradiance: float = 1.0) -> np.ndarray:
    """Camera raw RGB radiance of Lambertian reflectances lit along the normal.

    ``channel_k = irradiance / pi * sum rho S s_k dlambda``, the quantity Mitsuba's
    specfilm reports. ``reflectance`` is (..., N) or a scalar (spectrally flat).
    Returns (..., 3) float64.
    """
    rho = np.asarray(reflectance, np.float64)
    if rho.ndim == 0:
        rho = np.full(len(WAVELENGTHS), float(rho))
    return irradiance / np.pi * np.einsum("...n,n,nk->...k", rho, lamp, sensitivities) * DLAMBDA


def xyz_white_scale(lamp) -> float:
    """``Y`` of a perfect white diffuser lit normally with unit irradiance: the ground truth's divisor."""
    return float(np.sum(lamp * cie_xyz_cmfs()[:, 1]) * DLAMBDA / np.pi)


def mi_spectrum(values, *, scale: float = 1.0) -> dict:
    """A Mitsuba ``irregular`` spectrum dict for values (N,) on WAVELENGTHS."""
    v = np.asarray(values, np.float64) * scale
    return {"type": "irregular", "wavelengths": ",".join(f"{w:g}" for w in WAVELENGTHS),
            "values": ",".join(f"{x:.9g}" for x in v)}


@functools.lru_cache(maxsize=4)
def srgb_to_camera_matrix(model: str = "Nikon 5100 (NPL)", kind: str = "D65",
                          temperature_k: float = 6000.0) -> np.ndarray:
    """3x3 matrix M with ``camera radiance ~= M @ linear-sRGB radiance`` (fit over the 24 patches).

    Used by the RGB render variant, which cannot apply spectral sensitivities: it renders
    linear sRGB (reflectances in sRGB, the lamp as RGB white) and converts here, at the
    colour error stated by ``benchmarks/sim_knobs.py``. Scaled so that white is exact:
    RGB radiance (1, 1, 1) maps to the camera RGB of radiance shaped like the lamp's spectrum.
    """
    lamp = lamp_spectrum(kind, temperature_k)
    sens = camera_sensitivities(model)
    refl = colorchecker_reflectances()
    cam = camera_rgb(refl, lamp=lamp, sensitivities=sens)
    xyz = np.einsum("pn,n,nk->pk", refl, lamp, cie_xyz_cmfs()) * DLAMBDA / np.pi / xyz_white_scale(lamp)
    srgb = xyz @ XYZ_TO_LINEAR_SRGB.T
    m, *_ = np.linalg.lstsq(srgb, cam, rcond=None)
    m = m.T
    # Radiance sRGB (1, 1, 1) is radiance with the lamp's spectrum S (unit luminance weight):
    # camera value sum S s_k dlambda = pi x the white diffuser's camera RGB at unit irradiance.
    white = np.pi * camera_rgb(1.0, lamp=lamp, sensitivities=sens)
    m *= (white / (m @ np.ones(3)))[:, None]
    return m


@functools.lru_cache(maxsize=4)
def dng_colour_tags(model: str = "Nikon 5100 (NPL)", kind: str = "D65", temperature_k: float = 6000.0):
    """(ColorMatrix1, AsShotNeutral) for the DNG: XYZ -> camera RGB fitted on the 24 patches.

    ColorMatrix1 is scaled so the D65 white maps to camera RGB with maximum 1 (DNG
    convention); AsShotNeutral is the camera RGB of the lamp's white, maximum 1.
    Informative for other raw readers only: btfrig calibrates colour from the chart.
    """
    lamp = lamp_spectrum(kind, temperature_k)
    sens = camera_sensitivities(model)
    refl = colorchecker_reflectances()
    cam = camera_rgb(refl, lamp=lamp, sensitivities=sens)
    xyz = np.einsum("pn,n,nk->pk", refl, lamp, cie_xyz_cmfs()) * DLAMBDA / np.pi
    m, *_ = np.linalg.lstsq(xyz, cam, rcond=None)
    m = m.T
    d65 = np.array([0.95047, 1.0, 1.08883])
    m /= (m @ d65).max()
    white = camera_rgb(1.0, lamp=lamp, sensitivities=sens)
    return m, tuple(float(v) for v in white / white.max())


@functools.lru_cache(maxsize=256)
def srgb_reflectance_spectrum(rgb: tuple) -> np.ndarray:
    """The spectrum (N,) Mitsuba's spectral variants use for an sRGB reflectance (Jakob-Hanika 2019).

    Evaluated in ``*_spectral`` (the current variant is restored afterwards), so the
    camera-RGB mode sees the same material spectra as the spectral mode.
    """
    import drjit as dr

    from btfrig.sim.variants import set_variant

    import mitsuba as mi

    before = mi.variant()
    try:
        mi = set_variant(spectral=True)
        tex = mi.load_dict({"type": "srgb", "color": [float(c) for c in rgb]})
        if mi.variant().startswith("scalar"):
            # one interaction at a time (scalar Spectrum cannot be built from an (4, N) array; this
            # variant is the fallback when the llvm one cannot start)
            out = np.empty(len(WAVELENGTHS), np.float64)
            for j, lam in enumerate(WAVELENGTHS):
                si = dr.zeros(mi.SurfaceInteraction3f)
                si.wavelengths = mi.UnpolarizedSpectrum(float(lam))
                out[j] = float(tex.eval(si)[0])
        else:
            si = dr.zeros(mi.SurfaceInteraction3f, len(WAVELENGTHS))
            w = np.repeat(WAVELENGTHS[None, :], 4, axis=0).astype(np.float32)
            si.wavelengths = mi.UnpolarizedSpectrum(w)
            out = np.array(tex.eval(si), np.float64)[0]
    finally:
        if before is not None and mi.variant() != before:
            mi.set_variant(before)
    out.setflags(write=False)
    return out


def camera_band_reflectance(reflectance, *, lamp, sensitivities) -> np.ndarray:
    """Per camera channel reflectance ``sum rho S s_k / sum S s_k`` (..., 3).

    The camera-RGB render mode uses these as RGB reflectances with the lamp as RGB
    ``sum S s_k``: exact camera raw RGB for single-bounce Lambertian light, no spectral noise.
    """
    rho = np.asarray(reflectance, np.float64)
    if rho.ndim == 0:
        rho = np.full(len(WAVELENGTHS), float(rho))
    return np.einsum("...n,n,nk->...k", rho, lamp, sensitivities) / np.einsum("n,nk->k", lamp, sensitivities)
