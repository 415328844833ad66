"""Metrics: reference values, explicit data range, SSIM bounds."""

import numpy as np
import pytest

from btfrig.compress.metrics import data_range, psnr, rmse, ssim, tone_map


def test_rmse_psnr_reference_values():
    a = np.zeros((4, 4, 3))
    b = np.full((4, 4, 3), 0.1)
    assert rmse(a, b) == pytest.approx(0.1)
    assert psnr(a, b, data_range=1.0) == pytest.approx(20.0)
    assert psnr(a, b, data_range=10.0) == pytest.approx(40.0)
    assert psnr(a, a, data_range=1.0) == float("inf")
    with pytest.raises(ValueError, match="data_range"):
        psnr(a, b, data_range=0)
    with pytest.raises(ValueError, match="shapes differ"):
        rmse(a, b[:2])


def test_data_range_is_the_percentile():
    x = np.arange(100001, dtype=np.float32)
    assert data_range(x) == pytest.approx(99900, rel=1e-6)


def test_ssim_identity_and_degradation():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (32, 32, 3))
    assert ssim(img, img, white=1.0) == pytest.approx(1.0)
    noisy = img + rng.normal(0, 0.2, img.shape)
    assert 0 < ssim(img, noisy, white=1.0) < 0.9
    assert tone_map(np.full((2, 2, 3), 4.0), white=1.0).max() == 1.0
