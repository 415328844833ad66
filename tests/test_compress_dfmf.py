"""DFMF: colour model 11 is exactly invertible, and full rank reproduces the data."""

import numpy as np

from btfrig.compress.codecs import decoder, encode
from btfrig.compress.dfmf import EPS, RGB_TO_YUV, YUV_TO_RGB, model11_to_rgb, rgb_to_model11


def test_colour_model_11_round_trip_and_btf_hh_matrix():
    rng = np.random.default_rng(0)
    rgb = rng.uniform(0, 1, (1000, 3))
    np.testing.assert_allclose(model11_to_rgb(rgb_to_model11(rgb)), rgb, atol=2e-5)
    np.testing.assert_allclose(YUV_TO_RGB @ RGB_TO_YUV, np.eye(3), atol=1e-12)
    c = rgb_to_model11(np.zeros((1, 3)))
    assert np.allclose(c[0, 0], np.log(EPS)) and np.all(np.isfinite(c))
    assert model11_to_rgb(np.array([[0.5, 0.0, 0.0]]), clamp=True).max() <= 1.0


def test_full_rank_dfmf_is_lossless_to_float32():
    rng = np.random.default_rng(1)
    d = np.array([[0, 0, 1], [0.5, 0, 0.866], [0, 0.5, 0.866]], float)
    x = rng.uniform(0.05, 2.5, (3, 3, 4, 5, 3)).astype(np.float32)
    enc = encode(x, method="dfmf", view_dir=d, light_dir=d, components=9, dtype="float32")
    assert enc.params["rgb_scale"] >= x.max() - 1e-6
    rec = np.stack([[decoder(enc).texture(v, l) for l in range(3)] for v in range(3)])
    np.testing.assert_allclose(rec, x, rtol=1e-3, atol=1e-4)
