"""Exposure per configuration: the noise law, the geometric prediction scaled by first shots, brackets."""

import numpy as np
import pytest

from btfrig.acquisition.exposure_strategy import (calibrate_kappa, needs_bracket, noise_sigma_e, plan_exposure,
                                                  snr_of)
from btfrig.frames import dir_from_angles


def _d(theta, phi=0.0):
    return dir_from_angles(np.radians(theta), np.radians(phi))


def test_noise_law_is_shot_plus_read_noise():
    assert noise_sigma_e(0.0, read_noise_e=3.0) == pytest.approx(3.0)
    assert noise_sigma_e(10000.0, read_noise_e=3.0) == pytest.approx(np.sqrt(10009.0))
    assert snr_of(10000.0, read_noise_e=0.0) == pytest.approx(100.0)
    assert snr_of(10000.0, read_noise_e=0.0, pixels=4) == pytest.approx(200.0)  # a texel of 4 pixels
    assert snr_of(-5.0, read_noise_e=3.0) < 0  # a negative reading is no signal


def test_kappa_is_the_median_ratio_and_needs_a_usable_shot():
    assert calibrate_kappa([1.0, 2.0, 0.5], [10.0, 22.0, 4.0]) == pytest.approx(10.0)
    with pytest.raises(ValueError):
        calibrate_kappa([0.0, 1.0], [1.0, 0.0])


def test_darker_configurations_get_longer_exposures_within_the_limits():
    v = _d(30.0)
    kw = dict(kappa=10.0, min_s=1e-3, max_s=2.0)
    normal, oblique, grazing = (plan_exposure(v, _d(t, 90.0), **kw) for t in (0.0, 60.0, 85.0))
    assert normal < oblique < grazing <= 2.0
    assert plan_exposure(v, _d(0.0, 90.0), kappa=1e6, min_s=1e-3, max_s=2.0) == 1e-3
    assert plan_exposure(v, _d(89.9, 90.0), kappa=1e-6, min_s=1e-3, max_s=2.0) == 2.0


def test_brackets_only_where_the_dark_end_misses_the_target():
    bright = np.full(1000, 5000.0)
    assert needs_bracket(bright, exposure_s=0.01, max_s=2.0, snr=20.0, read_noise_e=3.0, pixels=1.0) == []
    dark = np.full(1000, 20.0)  # SNR 3.6 at 0.01 s; x8 -> 160 e, SNR 12; x64 -> 1280 e, SNR 35
    assert needs_bracket(dark, exposure_s=0.01, max_s=2.0, snr=20.0, read_noise_e=3.0,
                         pixels=1.0) == pytest.approx([0.08, 0.64])
    assert needs_bracket(dark, exposure_s=0.01, max_s=0.05, snr=20.0, read_noise_e=3.0,
                         pixels=1.0) == pytest.approx([0.05])  # capped at max_s
    assert len(needs_bracket(np.zeros(10), exposure_s=0.01, max_s=60.0, snr=20.0, read_noise_e=3.0, pixels=1.0,
                             max_brackets=3)) == 2


def _policy(**kw):
    from btfrig.acquisition.schema import EXPOSURE

    return {**{k: f.default for k, f in EXPOSURE.fields.items()}, "strategy": "per-configuration", **kw}


def test_the_markers_white_is_calibrated_on_the_sample_test_shots():
    from btfrig.acquisition.exposure_strategy import calibrate_markers

    shots = [{"light_dir": _d(0.0)}, {"light_dir": _d(60.0)}, {"light_dir": _d(80.0)}]
    tests = [{"role": "sample", "config": 0, "exposure_s": 0.01, "markers_q_hi": 0.5, "markers_saturated_frac": 0.0},
             {"role": "sample", "config": 1, "exposure_s": 0.02, "markers_q_hi": 0.5, "markers_saturated_frac": 0.0},
             {"role": "sample", "config": 2, "exposure_s": 0.2, "markers_q_hi": 1.0, "markers_saturated_frac": 0.4},
             {"role": "white", "config": 0, "exposure_s": 0.01, "markers_q_hi": 0.1, "markers_saturated_frac": 0.0}]
    # unsaturated: 0.5 / 0.01 / 1 = 50 and 0.5 / 0.02 / 0.5 = 50 per second per unit cos(theta_l)
    assert calibrate_markers(tests, shots, saturated_max_frac=0.005) == (pytest.approx(50.0), "test shots")
    low = calibrate_markers(tests[2:], shots, saturated_max_frac=0.005)  # saturated: at least 1 / 0.2 / cos 80
    assert low[1] == "lower bound" and low[0] == pytest.approx(1.0 / 0.2 / np.cos(np.radians(80.0)))
    assert calibrate_markers(tests[3:], shots, saturated_max_frac=0.005) is None  # no sample test shot


def test_steep_views_start_with_an_exposure_that_keeps_the_markers_unsaturated():
    """A steep view under a dim light: the sample's exposure would put the markers' white (here 4x the sample's
    diffuse brightness) past the range, so its bracket starts at the markers' exposure; a view below
    ``markers_unsaturated_above_deg``, or markers no brighter than the sample, keep the sample's exposures."""
    from btfrig.acquisition.exposure_strategy import markers_exposure, plan_per_configuration

    shots = [{"role": "sample", "view_dir": _d(th), "light_dir": _d(60.0, 180.0)} for th in (30.0, 85.0)]
    shots.append({"role": "dark", "view_dir": None, "light_dir": None})
    kw = dict(kappa=10.0, dark_fraction=0.5, t_short=1e-3, hi=2.0, full_well_e=2e4, read_noise_e=3.0, lo=1e-4)
    plain = plan_per_configuration(shots, policy=_policy(), **kw)
    assert plain[2] is None and len(plain[0]) == len(plain[1]) == 1
    per = plan_per_configuration(shots, policy=_policy(), kappa_markers=40.0, **kw)
    t_m = markers_exposure(_d(60.0, 180.0), kappa_markers=40.0, target_level=0.8, min_s=1e-4, max_s=2.0)
    assert t_m == pytest.approx(0.8 / (40.0 * 0.5))
    assert per[0] == plain[0]  # 30 deg: ArUco reads saturated whites; nothing added
    assert per[1] == pytest.approx([t_m, plain[1][0]]) and t_m < plain[1][0]
    assert plan_per_configuration(shots, policy=_policy(markers_unsaturated_above_deg=90.0), kappa_markers=40.0,
                                  **kw) == plain
    assert plan_per_configuration(shots, policy=_policy(), kappa_markers=10.0, **kw) == plain  # no brighter
    one = plan_per_configuration(shots, policy=_policy(max_brackets=1), kappa_markers=40.0, **kw)
    assert one[1] == pytest.approx([t_m])  # one exposure allowed: the markers' (a shot that cannot register is lost)
