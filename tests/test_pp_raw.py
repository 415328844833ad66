import numpy as np
import pytest

from btfrig.postprocess.raw import RawDecodeError, decode_raw, demosaic_bilinear, read_cfa
from btfrig.testing.synthetic import write_dng


def _cfa(h=64, w=96, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 3000, (h, w)) + 512).astype(np.uint16)


def test_dng_roundtrip_is_bit_exact_and_bilinear_keeps_photosites(tmp_path):
    cfa = _cfa()
    write_dng(tmp_path / "a.dng", cfa, black_level=512, white_level=16383)
    assert np.array_equal(read_cfa(tmp_path / "a.dng"), cfa.astype(np.float32) - 512)
    fr = decode_raw(tmp_path / "a.dng")
    assert fr.pattern == "RGGB" and fr.black_level == 512 and fr.white_level == 16383
    assert fr.rgb.dtype == np.float32 and fr.rgb.shape == (64, 96, 3)
    c = cfa.astype(np.float32) - 512
    np.testing.assert_array_equal(fr.rgb[0::2, 0::2, 0], c[0::2, 0::2])  # R sites
    np.testing.assert_array_equal(fr.rgb[1::2, 1::2, 2], c[1::2, 1::2])  # B sites
    np.testing.assert_array_equal(fr.rgb[0::2, 1::2, 1], c[0::2, 1::2])  # G sites
    assert not fr.saturated.any()


def test_bilinear_is_exact_on_linear_ramps():
    y, x = np.mgrid[0:32, 0:32].astype(np.float32)
    img = np.stack([2 * x + y, x - y + 40, 3 * y + 1], -1)
    ch = np.zeros((32, 32), int)
    ch[0::2, 1::2] = ch[1::2, 0::2] = 1
    ch[1::2, 1::2] = 2
    cfa = np.take_along_axis(img, ch[..., None], -1)[..., 0]
    out = demosaic_bilinear(cfa, ch)
    np.testing.assert_allclose(out[2:-2, 2:-2], img[2:-2, 2:-2], atol=1e-4)


@pytest.mark.parametrize("method", ["linear", "ahd", "dcb"])
def test_libraw_paths_are_linear_in_raw_dn(tmp_path, method):
    # a smooth image: every demosaicing method must agree with bilinear to < 1 % of the signal
    y, x = np.mgrid[0:64, 0:96]
    val = 2000 + 1500 * np.sin(x / 15.0) * np.cos(y / 11.0)
    cfa = np.round(val + 512).astype(np.uint16)
    write_dng(tmp_path / "s.dng", cfa, black_level=512, white_level=16383)
    ref = decode_raw(tmp_path / "s.dng").rgb
    got = decode_raw(tmp_path / "s.dng", demosaic=method).rgb
    assert got.dtype == np.float32
    rel = np.abs(got[4:-4, 4:-4] - ref[4:-4, 4:-4]) / ref[4:-4, 4:-4]
    assert np.median(rel) < 0.01


def test_saturation_mask_and_dark(tmp_path):
    cfa = _cfa()
    cfa[10:12, 20:22] = 16383
    write_dng(tmp_path / "a.dng", cfa, black_level=512, white_level=16383)
    dark = np.full(cfa.shape, 7.0, np.float32)
    fr = decode_raw(tmp_path / "a.dng", dark_cfa=dark)
    assert fr.saturated[9:13, 19:23].all() and fr.saturated.sum() == 16
    np.testing.assert_allclose(fr.rgb[0, 0, 0], float(cfa[0, 0]) - 512 - 7)


def test_fully_black_and_fully_saturated_frames(tmp_path):
    for val, sat in ((512, False), (16383, True)):
        write_dng(tmp_path / "f.dng", np.full((32, 32), val, np.uint16), black_level=512, white_level=16383)
        for m in ("bilinear", "linear"):
            fr = decode_raw(tmp_path / "f.dng", demosaic=m)
            assert np.all(np.isfinite(fr.rgb)) and bool(fr.saturated.all()) == sat


def test_truncated_and_garbage_files_are_reported_by_name(tmp_path):
    write_dng(tmp_path / "a.dng", _cfa(), black_level=512, white_level=16383)
    data = (tmp_path / "a.dng").read_bytes()
    (tmp_path / "cut.dng").write_bytes(data[: len(data) // 3])
    (tmp_path / "junk.dng").write_bytes(b"not a raw file at all" * 10)
    for name in ("cut.dng", "junk.dng", "missing.dng"):
        with pytest.raises(RawDecodeError, match=name):
            decode_raw(tmp_path / name)
    with pytest.raises(ValueError, match="demosaic"):
        decode_raw(tmp_path / "a.dng", demosaic="magic")
