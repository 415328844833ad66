"""Tests for btfrig.compress.dfmfstream: both DFMF colour models in shared passes over view slots."""

import numpy as np
import pytest

from btfrig.compress import export as export_mod
from btfrig.compress.btffile import open_btf, save_btf
from btfrig.compress.codecs import decoder, encode
from btfrig.compress.dfmfstream import encode_dfmf_models
from btfrig.errors import ConfigError
from pipeline_synth import ring_dirs

V, L, H, W = 5, 6, 12, 10


def btf_data(seed=0, rank=3, noise=1e-4, lights=L):
    """Positive RGB BTF data of low rank (plus a little noise) with a clear spectral gap."""
    rng = np.random.default_rng(seed)
    a = rng.random((V * lights, rank)) + 0.2
    b = rng.random((rank, H * W * 3)) * (0.3 ** np.arange(rank))[:, None]
    x = (a @ b).reshape(V, lights, H, W, 3) * 0.3 + noise * rng.standard_normal((V, lights, H, W, 3))
    return np.abs(x).astype(np.float32)


def recon(enc):
    dec = decoder(enc)
    return np.stack([[dec.texture(v, l) for l in range(L)] for v in range(V)])


@pytest.mark.parametrize("model", [0, 11])
def test_streamed_factors_reconstruct_like_the_exact_in_memory_dfmf(model):
    x = btf_data()
    k = 3  # the data's rank: a clear gap below the k-th singular value
    exact = encode(x, method="dfmf", components=k, colour_model=model, rgb_scale=1.0, dtype="float32",
                   view_dir=ring_dirs((0, 30), (1, 4)), light_dir=ring_dirs((0, 45), (1, 5)))
    streamed = encode_dfmf_models(lambda v: x[v], (V, L, H, W), models=[model], components=k, dtype="float32",
                                  view_dir=ring_dirs((0, 30), (1, 4)), light_dir=ring_dirs((0, 45), (1, 5)))[model]
    assert streamed.params == {k_: v_ for k_, v_ in exact.params.items() if k_ != "missing_slots"}
    assert set(streamed.arrays) == set(exact.arrays)
    r_exact, r_stream = recon(exact), recon(streamed)
    # the same rank-k approximation: the two decodes agree far better than either matches the data
    scale = np.abs(r_exact).max()
    assert np.abs(r_stream - r_exact).max() < 1e-4 * scale
    # and the streamed approximation is as close to the data as the exact one (optimal rank k)
    assert np.linalg.norm(r_stream - x) < 1.001 * np.linalg.norm(r_exact - x)
    for ch in range(3):  # singular values equal; U columns unit length
        assert np.allclose(streamed.arrays[f"s{ch}"], exact.arrays[f"s{ch}"], rtol=1e-4)
        assert np.allclose(np.linalg.norm(streamed.arrays[f"u{ch}"], axis=0), 1, atol=1e-5)


def test_both_models_in_one_call_equal_each_model_alone_and_threads_change_nothing():
    x = btf_data(seed=1)
    both = encode_dfmf_models(lambda v: x[v], (V, L, H, W), models=[0, 11], components=3, workers=2)
    for m in (0, 11):
        alone = encode_dfmf_models(lambda v: x[v], (V, L, H, W), models=[m], components=3, workers=1)[m]
        for name, a in alone.arrays.items():
            assert np.array_equal(a, both[m].arrays[name]), (m, name)


def test_passes_are_reported_and_bad_settings_refused():
    x = btf_data()
    seen = []
    encode_dfmf_models(lambda v: x[v], (V, L, H, W), models=[0], components=2, power_iter=1,
                       progress=lambda i, n: seen.append((i, n)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    for kw, match in (({"models": [3]}, "colour models"), ({"components": 0}, "components"),
                      ({"dtype": "int8"}, "dtype")):
        with pytest.raises(ConfigError, match=match):
            encode_dfmf_models(lambda v: x[v], (V, L, H, W), **{"models": [0], "components": 2, **kw})


def test_model_0_of_extreme_hdr_falls_back_to_float32_factors(caplog):
    x = btf_data() * 5e4
    out = encode_dfmf_models(lambda v: x[v], (V, L, H, W), models=[0, 11], components=2)
    assert out[0].params["dtype"] == "float32" and out[0].arrays["sxv0"].dtype == np.float32
    assert out[11].params["dtype"] == "float16"  # log luminance stays bounded
    assert "overflow float16" in caplog.text


def test_the_streamed_export_matches_the_in_memory_export(tmp_path, monkeypatch):
    x = btf_data(seed=2, rank=4, noise=1e-3, lights=V)  # UBO2014: as many lights as views
    enc = encode(x, method="pvpca", components=4, view_dir=ring_dirs((0, 30), (1, 4)),
                 light_dir=ring_dirs((0, 45), (1, 4)))
    save_btf(enc, tmp_path / "s.btfz")
    btf = open_btf(tmp_path / "s.btfz")
    mem = export_mod.export_ubo2014(btf, tmp_path / "mem.btf", components=3)
    monkeypatch.setattr(export_mod, "STREAM_VALUES", 0)
    streamed = export_mod.export_ubo2014(btf, tmp_path / "stream.btf", components=3)
    assert streamed.colour_model == mem.colour_model
    for m in (0, 11):  # the same factorization to within the float16 storage of both files
        assert abs(streamed.psnr_db[m] - mem.psnr_db[m]) < 0.05, (streamed.psnr_db, mem.psnr_db)
    # the one-pass PSNR equals the per-shot one
    from btfrig.compress.ubo2014 import read_ubo2014

    back, _ = read_ubo2014(tmp_path / "stream.btf")
    ref = np.stack([[btf.slot_texture(v, l) for l in range(V)] for v in range(V)]).astype(np.float64)
    dec = decoder(back)
    got = np.stack([[dec.reader_texture(v, l) for l in range(V)] for v in range(V)]).astype(np.float64)
    psnr = 20 * np.log10(ref.max() / np.sqrt(np.mean((got - ref) ** 2)))
    assert abs(psnr - streamed.psnr_db[streamed.colour_model]) < 1e-3


def test_slot_decodes_equal_shot_decodes(tmp_path):
    x = btf_data(seed=3)
    x[1, 2] = np.nan  # a missing shot, filled from its view slot's other lights
    enc = encode(np.nan_to_num(x), method="pvpca", components=3, view_dir=ring_dirs((0, 30), (1, 4)),
                 light_dir=ring_dirs((0, 45), (1, 5)))
    save_btf(enc, tmp_path / "s.btfz")
    for b in (open_btf(tmp_path / "s.btfz"),):
        for v in range(V):
            slot = b.slot_textures(v)
            assert np.allclose(slot, np.stack([b.slot_texture(v, l) for l in range(L)]), atol=1e-6)
    with pytest.raises(IndexError):
        b.slot_textures(V)


@pytest.mark.parametrize("model", [0, 11])
def test_dfmf_slot_decodes_equal_shot_decodes(model):
    x = btf_data(seed=4)
    enc = encode_dfmf_models(lambda v: x[v], (V, L, H, W), models=[model], components=2)[model]
    dec = decoder(enc)
    for v in range(V):
        assert np.allclose(dec.view_slot(v), np.stack([dec.texture(v, l) for l in range(L)]), atol=1e-6)
        assert np.allclose(dec.reader_view_slot(v), np.stack([dec.reader_texture(v, l) for l in range(L)]),
                           atol=1e-6)


def test_the_float32_model_11_channels_equal_the_reference_with_negatives_and_black():
    from btfrig.compress.dfmf import rgb_to_model11
    from btfrig.compress.dfmfstream import _channels

    rgb = np.random.default_rng(5).normal(0.2, 0.3, (4, 50, 3)).astype(np.float32)
    rgb[0, :5] = 0.0  # black
    rgb[1, :5] = -0.05  # a dark-frame bias below zero
    ref = np.moveaxis(rgb_to_model11(rgb), -1, 0)
    got = _channels(rgb, 11)
    assert got.dtype == np.float32 and got.shape == (3, 4, 50) and got.flags.c_contiguous
    assert np.allclose(got, ref, atol=2e-5, rtol=1e-5)
    assert np.array_equal(_channels(rgb, 0), np.moveaxis(rgb, -1, 0))
