"""Every stage's numerics at the full 81 x 81 H2 size (issue 11): an overflow must not hide behind small demos.

The stack is small in texels (8 x 8) but has the seed's full sampling and what real stacks hold:
HDR highlights (reflectance factor 40 at mirror pairs), grazing slots with almost no signal whose
noise (divided by a tiny white irradiance) has a coloured bias below zero, dark-frame noise
(negatives everywhere), and saturated texels (invalid, stored as 0 like ``btfrig postprocess``).
Each stage the demo runs is applied to it: compress (the demo's codec and every codec of the trade
table), the ``.btfz`` file, the Bonn ``.btf`` export (both colour models), reading it back,
evaluation, fidelity and the report's data.
"""

import numpy as np
import pytest

from btfrig.compress import codecs
from btfrig.testing.woven import sampling_directions

RES = 8


def realistic_81(rng, res=RES) -> np.ndarray:
    """(81, 81, res, res, 3) float32 reflectance factors as a postprocessed H2 run holds them."""
    dirs = sampling_directions("h2")
    albedo = 0.05 + 0.6 * rng.random((res, res, 3))
    half = dirs[:, None, :] + dirs[None, :, :]
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    spec = 40.0 * half[..., 2] ** 200  # a glossy lobe, HDR at mirror pairs
    x = albedo[None, None] * np.clip(dirs[:, 2], 0, 1)[None, :, None, None, None] + spec[..., None, None, None]
    graze = dirs[:, 2] < np.cos(np.radians(70))
    g = graze[:, None] | graze[None, :]
    x[g] *= 1e-3
    x[g] += np.array([-0.03, 0.0, 0.02]) + rng.normal(0, 0.05, x[g].shape)  # coloured dark bias + noise
    x += rng.normal(0, 2e-3, x.shape)
    sat = rng.random(x.shape[:4]) < 1e-3
    x[sat] = 0.0
    return x.astype(np.float16).astype(np.float32), ~sat


def test_dfmf_model11_of_negative_dark_texels_fits_float16():
    """The export's failure (``dfmf: factors overflow float16``) reproduced without a stack: a coloured
    bias below zero in the grazing slots made the model-11 chroma ratios ``U / eps`` ~ 1e3."""
    x, _ = realistic_81(np.random.default_rng(1), res=4)
    dirs = sampling_directions("h2")
    enc = codecs.encode(x, method="dfmf", components=16, colour_model=11, dtype="float16", view_dir=dirs,
                        light_dir=dirs)
    assert all(np.all(np.isfinite(enc.arrays[f"sxv{c}"])) for c in range(3))
    dec = codecs.decoder(enc)
    lit = np.clip(x[0, 0], 0, None)  # frontal view and light: no grazing, no highlight
    assert np.abs(dec.texture(0, 0) - lit).max() < 0.05


def test_export_falls_back_to_float32_factors_for_extreme_hdr(tmp_path):
    from btfrig.compress.evaluate import BTF
    from btfrig.compress.export import export_ubo2014
    from btfrig.compress.ubo2014 import read_ubo2014

    rng = np.random.default_rng(2)
    dirs = sampling_directions("h2")[:9]
    # rank one per channel (light scale x texture), values beyond float16 once factorized
    x = (1e4 * (1 + rng.random((9, 9)))[..., None, None, None] * (1 + rng.random((4, 4, 3)))).astype(np.float32)
    btf = BTF(codecs.encode(x, method="pvpca", components=8, dtype="float32", view_dir=dirs, light_dir=dirs))
    res = export_ubo2014(btf, tmp_path / "hdr.btf", colour_model=0, components=8)
    enc, _ = read_ubo2014(tmp_path / "hdr.btf")
    assert enc.arrays["u0"].dtype == np.float32 and res.psnr_db[0] > 40
    got = codecs.decoder(enc).texture(3, 4)
    assert np.allclose(got, btf.slot_texture(3, 4), rtol=1e-3)


@pytest.fixture(scope="module")
def stack81(tmp_path_factory):
    from btfrig.stackformat import create_stack, finalize_stack

    x, valid = realistic_81(np.random.default_rng(0))
    dirs = sampling_directions("h2")
    path = tmp_path_factory.mktemp("n81") / "s.zarr"
    st = create_stack(path, nominal_view_dir=dirs, nominal_light_dir=dirs, resolution=RES, dtype="float16",
                      pixels_per_mm=RES / 20)
    st.group["normtex"][...] = x.astype(np.float16)
    st.group["valid"][...] = valid
    ok = np.ones((81, 81), bool)
    ok[40, 7] = False  # one flagged shot, as in every real run
    st.group["shot_ok"][...] = ok
    finalize_stack(st)
    return path


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_every_stage_at_81x81(stack81, tmp_path):
    import btfrig
    from btfrig.compress.btffile import open_btf, save_btf
    from btfrig.compress.export import export_ubo2014
    from btfrig.compress.ubo2014 import read_ubo2014
    from btfrig.pipeline.fidelity import compression_fidelity
    from btfrig.pipeline.reportdata import pick_slots, slot_eigenvalues
    from btfrig.pipeline.trade import codec_trade
    from btfrig.stackformat import open_stack

    st = open_stack(stack81)
    # compress: the demo's codec, into its file
    enc = codecs.encode(st, method="pvpca", components=16)
    save_btf(enc, tmp_path / "s.btfz", attrs=st.attrs)
    btf = open_btf(tmp_path / "s.btfz")
    # export: both colour models are encoded (auto keeps the better), neither may overflow
    res = export_ubo2014(btf, tmp_path / "s.btf", colour_model="auto", components=16)
    assert set(res.psnr_db) == {0, 11} and all(np.isfinite(p) and p > 20 for p in res.psnr_db.values()), res
    enc_b, _ = read_ubo2014(tmp_path / "s.btf")
    assert enc_b.shape == (81, 81, RES, RES)
    back = btfrig.open(tmp_path / "s.btf")
    # evaluate: interpolated queries between measured directions, every interpolation
    for interp in ("nearest", "nearest4", "barycentric"):
        for b in (btf, back):
            t = b.texture_deg(52.0, 33.0, 71.0, 200.0, interp=interp)
            assert t.shape == (RES, RES, 3) and np.all(np.isfinite(t)) and t.min() >= 0
    uv = np.array([[0.25, 0.5], [0.9, 0.1]])
    assert np.all(np.isfinite(back.eval(uv, [0.3, 0.1, 0.9], [0.0, -0.8, 0.2])))
    # fidelity as the demo prints it
    fid = compression_fidelity(stack81, tmp_path / "s.btfz", tmp_path / "s.btf")
    assert fid["shots_compared"] == 81 * 81 - 1
    assert fid["compressed"]["psnr_db"] > 25 and fid["exported"]["psnr_db_vs_source"] > 25, fid
    # the codec trade table: a codec that fails there writes an "error" row instead of numbers
    rows = codec_trade(stack81, out=tmp_path / "trade.json")
    assert rows and not [r for r in rows if "error" in r], [r for r in rows if "error" in r]
    assert all(np.isfinite(r["rmse"]) for r in rows)
    # the report's eigenvalue plot data
    ev = slot_eigenvalues(st, pick_slots(np.asarray(st.nominal_view_dir)))
    assert ev and all(np.all(np.isfinite(e)) and e[0] > 0 for e in ev.values())
