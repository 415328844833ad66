"""Streamed .btfz writing (btfrig.compress.btfstream) and the lazy reader: same file, flat memory, crash-safe."""

import os
import tracemalloc

import numpy as np
import pytest

import btfrig
from btfrig.compress import btffile
from btfrig.compress.evaluate import BTF
from btfrig.errors import FileFormatError
from btfrig.compress.btffile import BTFFileError, read_btf, save_btf, verify_btf
from btfrig.compress.btfstream import BTFStreamWriter, compress_to_btf
from btfrig.compress.codecs import as_source, decoder, encode
from btfrig.compress.source import DecodedSource
from compress_helpers import small_btf



@pytest.fixture(autouse=True)
def _always_streamed(monkeypatch):
    """These stacks are small: stream them anyway (compress_to_btf encodes small ones in memory)."""
    import btfrig.compress.btfstream as btfstream

    monkeypatch.setattr(btfstream, "STREAM_FROM_BYTES", 0)

def _same_arrays(a, b):
    assert list(a.arrays) == list(b.arrays)
    for k in a.arrays:
        assert a.arrays[k].dtype == b.arrays[k].dtype and a.arrays[k].shape == b.arrays[k].shape, k
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)


@pytest.mark.parametrize("dtype,transform", [("float16", "linear"), ("float32", "log"), ("int8", "linear")])
def test_streamed_file_equals_the_in_memory_encode(tmp_path, dtype, transform):
    x, d = small_btf()
    opts = dict(components=4, dtype=dtype, transform=transform)
    enc = encode(x, method="pvpca", view_dir=d, light_dir=d, **opts)
    save_btf(enc, tmp_path / "mem.btfz")
    compress_to_btf(as_source(x, view_dir=d, light_dir=d), tmp_path / "s.btfz", method="pvpca", **opts)
    em, hm = read_btf(tmp_path / "mem.btfz", lazy=False)  # the full check: every checksum and value
    es, hs = read_btf(tmp_path / "s.btfz", lazy=False)
    _same_arrays(em, es)
    _same_arrays(enc, es)
    assert hs["params"] == hm["params"] and hs["sampling"] == hm["sampling"] and hs["version"] == hm["version"]
    assert verify_btf(tmp_path / "s.btfz")["file_size"] == (tmp_path / "s.btfz").stat().st_size
    # decoded from the file equals the in-memory decode, and the data to float16 precision
    a, b = decoder(enc), btfrig.open(tmp_path / "s.btfz")
    for v, l in [(0, 0), (5, 7), (11, 3)]:
        np.testing.assert_array_equal(b.slot_texture(v, l, clamp=False), a.texture(v, l))


def test_streamed_file_keeps_measured_directions_missing_slots_and_metadata(tmp_path):
    x, d = small_btf()
    rng = np.random.default_rng(1)
    mv = d[:, None] + rng.normal(0, 0.01, (12, 12, 3))
    mv /= np.linalg.norm(mv, axis=-1, keepdims=True)
    src = as_source(x, view_dir=d, light_dir=d)
    src.sampling = {"measured_view_dir": mv, "measured_light_dir": np.broadcast_to(d[None], (12, 12, 3))}
    enc = encode(src, method="pvpca", components=3)
    save_btf(enc, tmp_path / "mem.btfz", attrs={"material": "woven"})
    compress_to_btf(src, tmp_path / "s.btfz", method="pvpca", attrs={"material": "woven"}, components=3)
    (em, hm), (es, hs) = read_btf(tmp_path / "mem.btfz"), read_btf(tmp_path / "s.btfz")
    _same_arrays(em, es)
    for k in ("measured_view_dir", "measured_light_dir"):
        np.testing.assert_array_equal(es.sampling[k], em.sampling[k])
    assert hs["material"] == "woven" and hs["missing_slots"] == hm["missing_slots"]


def test_other_codecs_go_through_the_in_memory_writer(tmp_path):
    x, d = small_btf()
    src = as_source(x, view_dir=d, light_dir=d)
    compress_to_btf(src, tmp_path / "c.btfz", method="clusterpca", clusters=4, components=2)
    _same_arrays(encode(src, method="clusterpca", clusters=4, components=2), read_btf(tmp_path / "c.btfz")[0])


class _Slots(DecodedSource):
    """A source that makes each view slot when asked (holds none) and can fail at one."""

    def __init__(self, V, L=12, n=48, fail_at=None):
        d = small_btf()[1]
        self.fail_at, self.n = fail_at, n
        dv = np.resize(d, (V, 3))
        super().__init__(lambda v, l: None, view_dir=dv, light_dir=d[:L], shape=(V, L, n, n))

    def view_slot(self, v):
        if v == self.fail_at:
            raise RuntimeError(f"killed at view slot {v}")
        rng = np.random.default_rng(v)
        b = rng.random((6, self.n * self.n * 3), dtype=np.float32)
        return (rng.random((self.L, 6), dtype=np.float32) @ b).reshape(self.L, self.n, self.n, 3)


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_peak_memory_does_not_grow_with_the_view_slots(tmp_path):
    slot = 12 * 48 * 48 * 3 * 4  # one view slot in float32

    def run(V):
        return _peak(lambda: compress_to_btf(_Slots(V), tmp_path / f"v{V}.btfz", method="pvpca", components=6))

    p2, p12 = run(2), run(12)
    # the in-memory encode holds every slot's eigen-textures (6 x float16 ~ 1/4 slot each), concatenates
    # them and serialised a copy: about 10 x 3/4 slot more at 12 slots than at 2
    assert p12 - p2 < slot / 4, (p2, p12, slot)
    whole = _peak(lambda: save_btf(encode(_Slots(12), method="pvpca", components=6), tmp_path / "m.btfz"))
    assert whole - p12 > 2 * slot, (whole, p12)  # the bound above would catch the old writer
    _same_arrays(read_btf(tmp_path / "m.btfz")[0], read_btf(tmp_path / "v12.btfz")[0])


def test_a_write_killed_midway_leaves_the_previous_file_and_no_temporary(tmp_path):
    out = tmp_path / "a.btfz"
    with pytest.raises(RuntimeError, match="killed at view slot 3"):
        compress_to_btf(_Slots(6, fail_at=3), out, method="pvpca", components=4)
    assert os.listdir(tmp_path) == []  # nothing at the target, no temporary
    compress_to_btf(_Slots(6), out, method="pvpca", components=4)
    good = out.read_bytes()
    with pytest.raises(RuntimeError, match="killed at view slot 5"):
        compress_to_btf(_Slots(6, fail_at=5), out, method="pvpca", components=2)
    assert out.read_bytes() == good and os.listdir(tmp_path) == ["a.btfz"]
    read_btf(out, lazy=False)


def test_writer_refuses_misuse_and_writes_nothing(tmp_path):
    out = tmp_path / "w.btfz"
    base = dict(method="pvpca", shape=(1, 1, 2, 2), params={"view_dir": [[0, 0, 1]], "light_dir": [[0, 0, 1]]})
    with pytest.raises(ValueError, match="rows of float32, declared float16"):
        with BTFStreamWriter(out, **base) as w:
            w.begin({}, {"mean": ("float16", (1, 12))})
            w.write("mean", np.zeros((1, 12), np.float32))
    with pytest.raises(ValueError, match="has 0 of its 1 rows"):
        with BTFStreamWriter(out, **base) as w:
            w.begin({}, {"mean": ("float16", (1, 12))})
    with pytest.raises(ValueError, match="second growing array"):
        with BTFStreamWriter(out, **base) as w:
            w.begin({}, {"a": ("float16", (None, 12)), "b": ("float16", (None, 12))})
            w.write("a", np.zeros((1, 12), np.float16))
            w.write("b", np.zeros((1, 12), np.float16))
    assert os.listdir(tmp_path) == []


@pytest.fixture
def lazy_file(tmp_path, monkeypatch):
    x, d = small_btf()
    p = tmp_path / "l.btfz"
    compress_to_btf(as_source(x, view_dir=d, light_dir=d), p, method="pvpca", components=4)
    monkeypatch.setattr(btffile, "LAZY_ARRAY_BYTES", 1024)  # the eigen-textures and means of this small file
    return p, d


def test_lazy_open_maps_the_large_arrays_and_decodes_the_same(lazy_file, monkeypatch):
    p, d = lazy_file
    eager = btfrig.open(p)
    monkeypatch.setattr(btffile, "LAZY_FILE_BYTES", 0)  # btfrig.open of a "large" file: lazy by default
    lazy = btfrig.open(p)
    assert isinstance(lazy.encoded.arrays["comps"], np.memmap) and isinstance(lazy.encoded.arrays["mean"], np.memmap)
    assert not isinstance(eager.encoded.arrays["comps"], np.memmap)
    for v, l in [(0, 0), (4, 9)]:
        np.testing.assert_array_equal(lazy.slot_texture(v, l), eager.slot_texture(v, l))
    rng = np.random.default_rng(0)
    uv, vd, ld = rng.random((40, 2)), d[rng.integers(0, 12, 40)], d[rng.integers(0, 12, 40)]
    np.testing.assert_array_equal(lazy.eval(uv, vd, ld), eager.eval(uv, vd, ld))
    np.testing.assert_array_equal(lazy.texture(d[2], d[5]), eager.texture(d[2], d[5]))


def test_lazy_open_reads_only_the_slots_it_needs(lazy_file):
    p, _ = lazy_file
    good = btfrig.open(p).slot_texture(0, 2)
    enc, header = read_btf(p)
    ent = {e["name"]: e for e in header["arrays"]}["comps"]
    row = ent["nbytes"] // ent["shape"][0]
    first_of_slot_11 = int(np.sum(enc.arrays["ncomp"][:11]))
    data = bytearray(p.read_bytes())
    at = ent["offset"] + first_of_slot_11 * row + 10
    data[at:at + 2] = b"\xff\x7c"  # a float16 infinity in view slot 11's first eigen-texture
    p.write_bytes(bytes(data))
    lazy = read_btf(p, lazy=True)[0]  # opens: slot 11 is not read
    btf = BTF(lazy, path=p)
    np.testing.assert_array_equal(btf.slot_texture(0, 2), good)
    with pytest.raises(FileFormatError, match="non-finite"), np.errstate(invalid="ignore", over="ignore"):
        btf.slot_texture(11, 0)  # the damage is found where it is read
    for check in (lambda: read_btf(p, lazy=False), lambda: verify_btf(p)):
        with pytest.raises(BTFFileError, match="'comps'"):
            check()
