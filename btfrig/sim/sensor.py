"""Radiance -> raw: exposure, RGGB Bayer mosaic, shot + read noise, black level, quantization.

Model (per photosite, linear):

    electrons ~ Poisson(radiance_k * exposure_s * electrons_per_unit)     (shot noise;
                drawn as Normal(mean, mean) above POISSON_EXACT_E = 100 electrons)
    DN = round(black_level + gain * (electrons + Normal(0, read_noise_e)) * dn_per_e)
    DN clipped to [0, white_level]                                         (saturation)

with ``dn_per_e = (white_level - black_level) / full_well_e`` (at gain 1 the full well
fills the range), ``white_level = 2**bits - 1``. Mean and variance in DN above black:
``mu = g c e``, ``var = g^2 c^2 (e + sigma_r^2)`` (+ 1/12 quantization), tested in
``tests/test_sim_sensor.py``. Noise is seeded per shot by :func:`shot_seed` from the
run seed and the shot's file name, never by call order.
"""

from __future__ import annotations

import hashlib

import numpy as np

from btfrig.errors import ConfigError

__all__ = ["mosaic", "expose", "shot_seed", "sensor_levels", "sensor_settings"]

#: Below this many electrons a photosite's shot noise is drawn exactly (Poisson), above it
#: as a normal of equal mean and variance.
POISSON_EXACT_E = 100.0

def shot_seed(run_seed: int, name: str) -> int:
    """A 63-bit seed from the run seed and a shot's name (e.g. its file name)."""
    h = hashlib.sha256(f"{int(run_seed)}:{name}".encode()).digest()
    return int.from_bytes(h[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF


def sensor_settings(config=None) -> dict:
    """The effective sensor: ``sim.sensor`` with the ``camera.sensor`` levels where configured."""
    from btfrig.sim.schema import sim_defaults

    data = getattr(config, "data", config) or {}
    sens = {**sim_defaults()["sensor"], **((data.get("sim") or {}).get("sensor") or {})}
    cam = (data.get("camera") or {}).get("sensor") or {}
    if cam.get("bayer_pattern", "RGGB") != "RGGB":
        raise ConfigError(f"camera.sensor.bayer_pattern: the simulator renders RGGB, not {cam['bayer_pattern']!r}")
    if "bit_depth" in cam:
        sens["bits"] = int(cam["bit_depth"])
    for k in ("black_level", "white_level"):
        if cam.get(k) is not None:
            sens[k] = int(cam[k])
    return sens


def mosaic(rgb: np.ndarray) -> np.ndarray:
    """RGGB mosaic (H, W) of an (H, W, 3) image: each photosite keeps its filter's channel."""
    rgb = np.asarray(rgb)
    out = np.empty(rgb.shape[:2], rgb.dtype)
    out[0::2, 0::2] = rgb[0::2, 0::2, 0]
    out[0::2, 1::2] = rgb[0::2, 1::2, 1]
    out[1::2, 0::2] = rgb[1::2, 0::2, 1]
    out[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return out


def sensor_levels(sensor: dict) -> tuple[int, int, float]:
    """(black_level, white_level, dn_per_electron at gain 1) of a ``sim.sensor`` section.

    ``white_level`` defaults to ``2**bits - 1``.
    """
    white = int(sensor.get("white_level") or 2 ** int(sensor["bits"]) - 1)
    black = int(sensor["black_level"])
    if black >= white:
        raise ConfigError(f"sim.sensor.black_level: {black} must be below the white level {white}")
    return black, white, (white - black) / float(sensor["full_well_e"])


def expose(radiance: np.ndarray, *, exposure_s: float, gain: float, sensor: dict, seed: int,
           mosaic_input: bool = False) -> np.ndarray:
    """Simulate one raw frame.

    Parameters
    ----------
    radiance : ndarray (H, W, 3) float
        Camera raw RGB radiance (units of :mod:`btfrig.sim.spectral`), or (H, W) already
        mosaicked when ``mosaic_input``.
    exposure_s, gain : float
        Exposure time (s) and linear gain (1 = base ISO).
    sensor : dict
        The ``sim.sensor`` config section.
    seed : int
        Per-shot seed (:func:`shot_seed`).

    Returns
    -------
    ndarray (H, W) uint16, RGGB raw DN including the black level.
    """
    if exposure_s <= 0 or gain <= 0:
        raise ValueError(f"expose: exposure_s and gain must be positive, got {exposure_s}, {gain}")
    rng = np.random.default_rng(seed)
    black, white, dn_per_e = sensor_levels(sensor)
    raw = np.asarray(radiance, np.float32) if mosaic_input else mosaic(np.asarray(radiance, np.float32))
    # float32 electrons (7 digits: far below the shot noise at every level); capped at 1e9,
    # far above any full well, so the draws never overflow.
    mean_e = np.clip(raw * np.float32(exposure_s * float(sensor["electrons_per_unit"])), 0, 1e9)
    sigma_r = float(sensor["read_noise_e"])
    # Shot + read noise. Exact Poisson draws where the count is small; above POISSON_EXACT_E
    # electrons the Poisson law is Normal(mean, mean) to within a skewness of 1/sqrt(mean)
    # (< 0.1), and one normal draw carries both terms: e = mean + sqrt(mean + sigma_r^2) z
    # (3x faster on a 512 x 384 frame; moments unchanged, tested in tests/test_sim_sensor.py).
    z = rng.standard_normal(mean_e.shape, dtype=np.float32)
    e = mean_e + np.sqrt(mean_e + np.float32(sigma_r ** 2)) * z
    small = (mean_e > 0) & (mean_e < POISSON_EXACT_E)  # zero mean: read noise only, as above
    if small.any():
        e[small] = rng.poisson(mean_e[small]) + sigma_r * z[small]
    dn = np.rint(e * np.float32(gain * dn_per_e) + np.float32(black))
    return np.clip(dn, 0, white).astype(np.uint16)
