"""Bonn UBO2014 export: our reader, and the real client btf-extractor (in its own venv, in a subprocess)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from btfrig.compress.codecs import decoder, encode
from btfrig.compress.ubo2014 import read_ubo2014, write_ubo2014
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
