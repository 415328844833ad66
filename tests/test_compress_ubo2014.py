"""Bonn UBO2014 export: our reader, and the real client btf-extractor (in its own venv, in a subprocess)."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from btfrig.compress.codecs import decoder, encode
from btfrig.compress.ubo2014 import read_ubo2014, write_ubo2014
from btfrig.errors import FileFormatError
from compress_helpers import small_btf

BTFX_PY = Path(__file__).resolve().parents[1] / ".venv-btfx" / "bin" / "python"

_DECODE_ALL = r"""
import sys, numpy as np
from btf_extractor import Ubo2014
b = Ubo2014(sys.argv[1])
V = L = int(sys.argv[3])
# btf-extractor returns BGR; index order is (light, view)
out = np.stack([[b._angleindex_to_image_unsafe(l, v)[..., ::-1] for l in range(L)] for v in range(V)])
np.save(sys.argv[2], out)
print(b.img_shape, len(b.angles_set))
"""


def _btfx_ok():
    if not BTFX_PY.exists():
        return False
    return subprocess.run([str(BTFX_PY), "-c", "import btf_extractor"], capture_output=True).returncode == 0


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    x, d = small_btf()
    x = np.asarray(x) * 1.6  # HDR above 1: readers clamp to [0, 1], rgb_scale keeps it
    enc = encode(x, method="dfmf", view_dir=d, light_dir=d, components=6)
    p = tmp_path_factory.mktemp("ubo") / "a.btf"
    write_ubo2014(p, enc, meta={"pixels_per_mm": 8.0})
    return p, enc, x


def _decode(enc):
    dec = decoder(enc)
    V, L = enc.shape[:2]
    return np.stack([np.stack([dec.texture(v, l) for l in range(L)]) for v in range(V)])


def test_our_reader_round_trips(exported):
    p, enc, _ = exported
    enc2, meta = read_ubo2014(p)
    assert meta["pixels_per_mm"] == 8.0 and enc2.params["rgb_scale"] == pytest.approx(enc.params["rgb_scale"])
    np.testing.assert_allclose(_decode(enc2), _decode(enc), atol=1e-6)
    np.testing.assert_allclose(enc2.params["view_dir"], enc.params["view_dir"], atol=1e-6)


def test_truncated_or_extended_file_is_refused(exported, tmp_path):
    p, _, _ = exported
    data = p.read_bytes()
    bad = tmp_path / "b.btf"
    for cut in np.linspace(1, len(data) - 1, 25).astype(int):
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=str(bad)):
            read_ubo2014(bad)
    bad.write_bytes(data + b"\0")
    with pytest.raises(ValueError, match="unexpected bytes"):
        read_ubo2014(bad)


def test_export_refuses_views_ne_lights(tmp_path):
    x, d = small_btf()
    enc = encode(np.asarray(x)[:5], method="dfmf", view_dir=d[:5], light_dir=d, components=3)
    with pytest.raises(ValueError, match="as many views as lights"):
        write_ubo2014(tmp_path / "x.btf", enc)


@pytest.mark.skipif(not _btfx_ok(), reason=f"btf-extractor venv missing at {BTFX_PY} (tools/setup.sh installs it)")
def test_btf_extractor_decodes_our_file_like_we_do(exported, tmp_path):
    p, enc, x = exported
    out = tmp_path / "btfx.npy"
    r = subprocess.run([str(BTFX_PY), "-c", _DECODE_ALL, str(p), str(out), str(enc.shape[0])],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"btf-extractor failed (rc {r.returncode}): {r.stderr[-400:]}"
    theirs = np.load(out) * enc.params["rgb_scale"]
    ours = np.clip(_decode(read_ubo2014(p)[0]), 0, enc.params["rgb_scale"])  # their reader clamps to [0, 1]
    assert theirs.shape == ours.shape
    # float16 precision of the stored factors (they are decoded the same way on both sides)
    np.testing.assert_allclose(theirs, ours, atol=1e-3 * x.max(), rtol=1e-3)
    assert f"{enc.shape[0] * enc.shape[1]}" in r.stdout


# --- the export as other tools read it (issue 16) and damaged values (issue 15) ---------------------

@pytest.fixture(scope="module")
def hdr_source(tmp_path_factory):
    """A .btfz of HDR data (max 1.6) with black shadows: what `btfrig export` starts from."""
    from btfrig.compress.btffile import save_btf

    x, d = small_btf()
    x = np.array(x) * 1.6
    x[:, :, 4:9, 2:7] = 0
    enc = encode(x, method="pvpca", view_dir=d, light_dir=d, components=12, dtype="float32")
    p = tmp_path_factory.mktemp("src") / "src.btfz"
    save_btf(enc, p)
    return p


def _btfx_decode(p, n, tmp_path):
    out = tmp_path / "btfx.npy"
    r = subprocess.run([str(BTFX_PY), "-c", _DECODE_ALL, str(p), str(out), str(n)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"btf-extractor failed (rc {r.returncode}): {r.stderr[-400:]}"
    return np.load(out)


def _source_decode(p):
    import btfrig

    b = btfrig.open(p)
    V, L = b.shape[:2]
    return np.stack([np.stack([b.slot_texture(v, l) for l in range(L)]) for v in range(V)])


@pytest.mark.parametrize("model", ["0", "11", "auto"])
def test_export_prints_psnr_and_picks_the_better_model(hdr_source, tmp_path, capsys, model):
    from btfrig.cli import main

    out = tmp_path / "e.btf"
    assert main(["export", str(hdr_source), "--colour-model", model, "--components", "4", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    enc, meta = read_ubo2014(out)
    assert enc.params["rgb_scale"] == 1.0 and meta["colour_model"] == enc.params["colour_model"]
    assert f"colour model {enc.params['colour_model']}" in text and "PSNR against" in text
    if model == "auto":
        both = dict(re.findall(r"model (\d+): ([\d.]+) dB", text))
        assert set(both) == {"0", "11"}
        assert both[str(enc.params["colour_model"])] == max(both.values(), key=float)
    else:
        assert enc.params["colour_model"] == int(model)


@pytest.mark.skipif(not _btfx_ok(), reason=f"btf-extractor venv missing at {BTFX_PY} (tools/setup.sh installs it)")
@pytest.mark.parametrize("model", ["0", "11"])
def test_btf_extractor_reads_the_export_at_the_right_scale(hdr_source, tmp_path, model):
    from btfrig.cli import main

    out = tmp_path / "e.btf"
    assert main(["export", str(hdr_source), "--colour-model", model, "--components", "8", "-o", str(out)]) == 0
    theirs = _btfx_decode(out, 12, tmp_path)
    src = _source_decode(hdr_source)
    if model == "11":  # btf.hh clamps model 11 to [0, 1]: compare where the source is within it
        src = np.minimum(src, 1.0)
    ratio = theirs.astype(np.float64).sum() / src.astype(np.float64).sum()
    assert abs(ratio - 1) < 0.01, ratio  # the old export was 1/1.6 here (divided by rgb_scale)
    if model == "0":  # model 0 carries the HDR values above 1 to btf-extractor as they are
        assert theirs.max() > 1.3
    ours = _decode(read_ubo2014(out)[0])
    np.testing.assert_allclose(theirs, np.clip(ours, 0, 1) if model == "11" else ours, atol=2e-3)


def test_a_scaled_model_11_file_says_so_where_readers_show_it(exported):
    p, enc, _ = exported
    meta = read_ubo2014(p)[1]
    assert enc.params["rgb_scale"] > 1
    assert f"multiply RGB by {enc.params['rgb_scale']:.6g}" in meta["measurement_setup"]


def _corrupt(data, offset, value=b"\x00\x7c"):  # float16 +inf
    return data[:offset] + value + data[offset + 2:]


@pytest.mark.parametrize("where, what", [(-2, "channel 2 SxV"), (-1000, "channel 2 SxV")])
def test_a_non_finite_float16_is_refused(exported, tmp_path, where, what):
    p, _, _ = exported
    data = p.read_bytes()
    bad = tmp_path / "inf.btf"
    bad.write_bytes(_corrupt(data, len(data) + where))
    with pytest.raises(FileFormatError, match=f"inf.btf: {what} holds a non-finite value"):
        read_ubo2014(bad)
    bad.write_bytes(_corrupt(data, len(data) + where, b"\x01\x7e"))  # a NaN
    with pytest.raises(FileFormatError, match="non-finite"):
        read_ubo2014(bad)


def test_a_finite_value_that_decodes_to_inf_is_refused_on_use(exported, tmp_path):
    import btfrig

    p, enc, _ = exported
    data = p.read_bytes()
    K = enc.arrays["sxv0"].shape[1]
    H, W = enc.shape[2:]
    # channel 0 (log luminance) SxV, first stored element: 60000 makes exp() overflow
    start = len(data) - 2 * (2 * (9 + H * W * K + 144 * K) + K + H * W * K)
    bad = tmp_path / "big.btf"
    bad.write_bytes(_corrupt(data, start + 2 * (144 * K), np.float16(60000).tobytes()))
    b = btfrig.open(bad)
    with pytest.raises(FileFormatError, match="big.btf: shot .* decodes to non-finite values"):
        for v in range(12):
            for l in range(12):
                b.slot_texture(v, l)


def test_not_a_ubo2014_file_is_a_file_format_error(tmp_path):
    bad = tmp_path / "x.btf"
    bad.write_bytes(b"!DFMF08FCxx")
    with pytest.raises(FileFormatError, match="x.btf: truncated"):
        read_ubo2014(bad)
    with pytest.raises(FileFormatError, match="cannot read"):
        read_ubo2014(tmp_path)


def test_a_file_our_reader_refuses_is_never_written(tmp_path):
    x, d = small_btf()
    enc = encode(np.asarray(x), method="dfmf", view_dir=d, light_dir=d, components=2)
    for c in range(3):
        enc.arrays[f"u{c}"] = enc.arrays[f"u{c}"][:, :0]
        enc.arrays[f"sxv{c}"] = enc.arrays[f"sxv{c}"][:, :0]
    with pytest.raises(ValueError, match="at least one DFMF component"):
        write_ubo2014(tmp_path / "k0.btf", enc)
    assert not (tmp_path / "k0.btf").exists()
    with pytest.raises(ValueError, match="components must be one positive int"):
        encode(np.asarray(x), method="dfmf", view_dir=d, light_dir=d, components=0)
