import numpy as np
import pytest

from btfrig.postprocess.hdr import merge_exposures


def test_bracket_merge_excludes_saturated_and_recovers_radiance():
    rng = np.random.default_rng(0)
    rad = rng.uniform(0, 2e5, (32, 32, 3)).astype(np.float32)  # DN / s
    full = 15871.0
    exps = [0.01, 0.08]
    frames, sats = [], []
    for e in exps:
        x = rad * e
        sat = x.max(-1) >= full
        frames.append(np.minimum(x, full).astype(np.float32))
        sats.append(sat)
    assert sats[1].any() and not sats[0].all()
    out, valid = merge_exposures(frames, exps, saturated=sats, full_scale=full)
    assert out.dtype == np.float32 and valid.all()
    np.testing.assert_allclose(out, rad, rtol=1e-5)


def test_single_exposure_validity_and_nan():
    x = np.ones((8, 8, 3), np.float32)
    x[0, 0] = np.nan
    sat = np.zeros((8, 8), bool)
    sat[1, 1] = True
    out, valid = merge_exposures([x], [0.5], saturated=[sat], full_scale=100.0)
    assert not valid[0, 0] and not valid[1, 1] and valid.sum() == 62
    assert np.all(np.isfinite(out)) and out[2, 2, 0] == 2.0


def test_fully_black_and_fully_saturated_brackets():
    full = 1000.0
    black = [np.zeros((4, 4, 3), np.float32)] * 2
    out, valid = merge_exposures(black, [0.1, 1.0], saturated=[np.zeros((4, 4), bool)] * 2, full_scale=full)
    assert valid.all() and np.all(out == 0)  # a black texel is a measurement
    white = [np.full((4, 4, 3), full, np.float32)] * 2
    out, valid = merge_exposures(white, [0.1, 1.0], saturated=[np.ones((4, 4), bool)] * 2, full_scale=full)
    assert not valid.any() and np.all(np.isfinite(out))


def test_bad_arguments():
    with pytest.raises(ValueError):
        merge_exposures([], [], saturated=[], full_scale=1.0)
    with pytest.raises(ValueError, match="positive"):
        merge_exposures([np.zeros((2, 2, 3))], [0.0], saturated=[np.zeros((2, 2), bool)], full_scale=1.0)
