"""Native .btfz files: round trip, metadata, and damaged files give one clear error, never a crash."""

import json
import struct

import numpy as np
import pytest

import btfrig
from btfrig.compress.btffile import BTFFileError, MAGIC, open_btf, read_btf, save_btf, write_btf
from btfrig.compress.codecs import Encoded, encode
from compress_helpers import small_btf


@pytest.fixture(scope="module")
def btf_path(tmp_path_factory):
    x, d = small_btf()
    enc = encode(x, method="pvpca", view_dir=d, light_dir=d, components=4)
    p = tmp_path_factory.mktemp("btf") / "a.btfz"
    save_btf(enc, p, attrs={"colour_space": "linear sRGB (D65)", "units": "reflectance factor",
                            "pixels_per_mm": 12.5, "size_mm": [1.28, 1.28],
                            "provenance": {"config_fingerprint": "abc123", "calibration": {"rms_px": 0.2}},
                            "postprocess": {"colour_chart": {"mean_dE00": 1.2}}, "complete": True})
    return p, enc


def test_round_trip_keeps_arrays_sampling_and_provenance(btf_path):
    p, enc = btf_path
    enc2, header = read_btf(p)
    assert enc2.method == "pvpca" and enc2.shape == enc.shape
    for k, a in enc.arrays.items():
        np.testing.assert_array_equal(enc2.arrays[k], a)
        assert enc2.arrays[k].dtype == a.dtype
    np.testing.assert_allclose(enc2.params["view_dir"], enc.params["view_dir"])
    assert header["pixels_per_mm"] == 12.5 and header["provenance"]["config_fingerprint"] == "abc123"
    assert header["software"]["btfrig"] == btfrig.__version__
    assert header["postprocess"]["colour_chart"]["mean_dE00"] == 1.2 and "complete" not in header
    b = btfrig.open(p)
    assert b.shape == enc.shape and b.meta["units"] == "reflectance factor"


def test_truncated_at_many_offsets(btf_path, tmp_path):
    p, _ = btf_path
    data = p.read_bytes()
    bad = tmp_path / "t.btfz"
    for cut in sorted(set(np.linspace(0, len(data) - 1, 40).astype(int)) | {1, 8, 47, 48, 100}):
        bad.write_bytes(data[:cut])
        with pytest.raises(BTFFileError) as ei:
            read_btf(bad)
        msg = str(ei.value)
        assert str(bad) in msg and "\n" not in msg


def test_flipped_bytes_are_detected(btf_path, tmp_path):
    p, _ = btf_path
    data = bytearray(p.read_bytes())
    bad = tmp_path / "f.btfz"
    rng = np.random.default_rng(0)
    for pos in list(rng.integers(0, len(data), 40)) + [0, 10, 20, 60, len(data) - 1]:
        d2 = bytearray(data)
        d2[pos] ^= 0x5A
        bad.write_bytes(bytes(d2))
        with pytest.raises(BTFFileError):
            read_btf(bad)


def _rewrite_header(data: bytes, mutate) -> bytes:
    import hashlib

    _, hlen, _ = struct.unpack("<8sQ32s", data[:48])
    h = json.loads(data[48:48 + hlen])
    mutate(h)
    hb = json.dumps(h, separators=(",", ":")).encode()
    if len(hb) <= hlen:  # same layout: pad the JSON with spaces, the data stays where it was
        hb = hb.ljust(hlen)
        return struct.pack("<8sQ32s", MAGIC, len(hb), hashlib.sha256(hb).digest()) + hb + data[48 + hlen:]
    rest = len(data) - 48 - hlen
    for _ in range(3):  # keep file_size consistent so the check under test is the one that fires
        hb = json.dumps(h, separators=(",", ":")).encode()
        h["file_size"] = 48 + len(hb) + rest
    hb = json.dumps(h, separators=(",", ":")).encode()
    return struct.pack("<8sQ32s", MAGIC, len(hb), hashlib.sha256(hb).digest()) + hb + data[48 + hlen:]


@pytest.mark.parametrize("mutate, match", [
    (lambda h: h["arrays"][1].update(shape=[2**39, 2**39]), "longer than the file"),
    # a header that claims 10^6 x 10^6 texels (texture() would allocate 10.9 TiB)
    (lambda h: h.update(shape=h["shape"][:2] + [10**6, 10**6]), "more than a .*-byte file can hold"),
    (lambda h: h["arrays"][1].update(shape=[10**12], nbytes=2 * 10**12), "longer than the file"),
    (lambda h: h["arrays"][-1].update(offset=h["file_size"] - 1), "past the end"),
    (lambda h: h["arrays"][1].update(offset=-5), "bad offset"),
    (lambda h: h["arrays"][2].update(offset=h["arrays"][1]["offset"]), "overlap|checksum"),
    (lambda h: h["arrays"][1].update(dtype="object"), "unsupported dtype"),
    (lambda h: h.update(shape=[1, 2]), "bad shape"),
    (lambda h: h.update(version=99), "unsupported version"),
    (lambda h: h.update(method="zzz"), "inconsistent"),
    (lambda h: h["sampling"].update(view_dir=[[0, 0]]), "sampling.view_dir must be"),
])
def test_absurd_headers_are_refused_before_allocation(btf_path, tmp_path, mutate, match):
    p, _ = btf_path
    bad = tmp_path / "h.btfz"
    data = _rewrite_header(p.read_bytes(), mutate)
    bad.write_bytes(data)
    with pytest.raises(BTFFileError, match=match):
        read_btf(bad)


def test_not_a_btf_file(tmp_path):
    f = tmp_path / "x.btfz"
    f.write_bytes(b"hello world, this is not a BTF file at all......." * 3)
    with pytest.raises(BTFFileError, match="bad magic"):
        read_btf(f)
    with pytest.raises(FileNotFoundError):
        btfrig.open(tmp_path / "missing.btfz")


def test_write_is_atomic_on_error(tmp_path, btf_path):
    _, enc = btf_path
    p = tmp_path / "keep.btfz"
    p.write_bytes(b"old")
    bad = type(enc)(enc.method, enc.shape, {**enc.arrays, "x": np.array(["s"])}, enc.params)
    with pytest.raises(ValueError):
        write_btf(p, bad)
    assert p.read_bytes() == b"old" and len(list(tmp_path.iterdir())) == 1


def test_valid_checksums_claiming_a_huge_texture_are_refused(tmp_path):
    # zero-component DFMF factors hold no bytes, so every checksum of a 10^6 x 10^6 claim is valid
    d = [[0, 0, 1], [0.5, 0, 0.866]]
    arrays = {}
    for c in range(3):
        arrays.update({f"u{c}": np.zeros((4, 0), np.float16), f"s{c}": np.zeros(0, np.float32),
                       f"sxv{c}": np.zeros((10**12, 0), np.float16)})
    enc = Encoded("dfmf", (2, 2, 10**6, 10**6), arrays, {"view_dir": d, "light_dir": d, "rgb_scale": 1.0})
    p = write_btf(tmp_path / "huge.btfz", enc)
    with pytest.raises(BTFFileError, match="huge.btfz: .*10\\^?.*texels|more than"):
        open_btf(p)


def test_non_finite_values_with_valid_checksums_are_refused(tmp_path, btf_path):
    _, enc = btf_path
    arrays = {k: np.array(a) for k, a in enc.arrays.items()}
    name = next(k for k, a in arrays.items() if a.dtype.kind == "f" and a.size)
    arrays[name].reshape(-1)[0] = np.nan
    p = write_btf(tmp_path / "nan.btfz", Encoded(enc.method, enc.shape, arrays, enc.params))
    with pytest.raises(BTFFileError, match=f"nan.btfz: array '{name}' holds non-finite"):
        open_btf(p)


def test_a_directory_is_not_a_btf_file(tmp_path):
    with pytest.raises(BTFFileError, match="is a directory"):
        open_btf(tmp_path)
