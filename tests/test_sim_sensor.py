"""Sensor model: mean and variance per level, saturation, per-shot seeding."""

import numpy as np
import pytest

from btfrig.sim.schema import sim_defaults
from btfrig.sim.sensor import expose, mosaic, sensor_levels, sensor_settings, shot_seed


def _sensor(**kw):
    s = sim_defaults()["sensor"]
    s.update(kw)
    return s


@pytest.mark.parametrize("electrons", [0.0, 20.0, 99.0, 101.0, 500.0, 5000.0, 12000.0])
def test_mean_and_variance_match_the_model(electrons):
    sens = _sensor(read_noise_e=4.0)
    black, white, c = sensor_levels(sens)
    gain, exposure = 1.5, 0.01
    n = 200_000
    rad = np.full((400, 500), electrons / (exposure * sens["electrons_per_unit"]))
    raw = expose(rad, exposure_s=exposure, gain=gain, sensor=sens, seed=7, mosaic_input=True).astype(float)
    dn = raw - black
    mu = gain * c * electrons
    var = (gain * c) ** 2 * (electrons + 4.0 ** 2) + 1 / 12
    if mu + 5 * np.sqrt(var) > white - black or mu - 5 * np.sqrt(var) < -black:
        pytest.skip("level too close to a clip for a clean moment test")
    # Standard errors: mean sqrt(var/n); variance sqrt(2/n) var (near-Gaussian); 5 sigma bounds.
    assert abs(dn.mean() - mu) < 5 * np.sqrt(var / n) + 1e-9
    assert abs(dn.var() - var) < 5 * np.sqrt(2.0 / n) * var + 0.05


def test_saturation_and_underexposure_happen():
    sens = _sensor()
    black, white, _ = sensor_levels(sens)
    bright = np.full((64, 64, 3), 1e6)
    assert (expose(bright, exposure_s=0.01, gain=1.0, sensor=sens, seed=1) == white).all()
    dark = np.zeros((64, 64, 3))
    raw = expose(dark, exposure_s=0.01, gain=1.0, sensor=sens, seed=1)
    assert abs(raw.mean() - black) < 1.0 and raw.dtype == np.uint16


def test_noise_is_seeded_by_shot_not_call_order():
    sens = _sensor()
    rad = np.full((32, 32, 3), 20.0)
    a = expose(rad, exposure_s=0.01, gain=1.0, sensor=sens, seed=shot_seed(5, "000012_b0.dng"))
    b = expose(rad, exposure_s=0.01, gain=1.0, sensor=sens, seed=shot_seed(5, "000013_b0.dng"))
    a2 = expose(rad, exposure_s=0.01, gain=1.0, sensor=sens, seed=shot_seed(5, "000012_b0.dng"))
    assert (a == a2).all() and not (a == b).all()
    assert shot_seed(5, "x") != shot_seed(6, "x")


def test_rggb_mosaic_and_camera_section_levels():
    rgb = np.zeros((4, 4, 3))
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 1, 2, 3
    m = mosaic(rgb)
    assert m[0, 0] == 1 and m[0, 1] == 2 and m[1, 0] == 2 and m[1, 1] == 3
    s = sensor_settings({"camera": {"sensor": {"bit_depth": 14, "black_level": 512, "white_level": 16383}}})
    assert sensor_levels(s)[:2] == (512, 16383)
    with pytest.raises(ValueError, match="bayer_pattern"):
        sensor_settings({"camera": {"sensor": {"bayer_pattern": "BGGR"}}})
