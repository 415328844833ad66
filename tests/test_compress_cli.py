"""btfrig compress / export / inspect end to end on a small stack (and a run directory)."""

import json

import numpy as np
import pytest

import btfrig
from btfrig.cli import main
from btfrig.config import load_config
from btfrig.stackformat import create_stack, finalize_stack
from compress_helpers import small_btf


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    x, d = small_btf()
    run = tmp_path_factory.mktemp("run")
    st = create_stack(run / "normtextures.zarr", nominal_view_dir=d, nominal_light_dir=d, resolution=x.shape[2],
                      pixels_per_mm=4.0, provenance={"config_fingerprint": "f00d"})
    st.group["normtex"][...] = x
    st.group["valid"][...] = True
    st.group["shot_ok"][...] = True
    finalize_stack(st)
    return run


def test_compress_export_inspect(run_dir, capsys):
    out = run_dir / "s.btfz"
    assert main(["compress", str(run_dir), "--method", "pvpca", "--components", "4", "-o", str(out)]) == 0
    assert "ratio" in capsys.readouterr().out
    b = btfrig.open(out)
    assert b.method == "pvpca" and b.meta["provenance"]["config_fingerprint"] == "f00d"
    assert main(["export", str(out), "--format", "ubo2014", "--components", "6", "-o", str(run_dir / "s.btf")]) == 0
    capsys.readouterr()
    assert main(["inspect", str(run_dir / "s.btf"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["method"] == "dfmf" and s["views"] == 12
    # the transcoded export reproduces the pvpca file approximately
    e = btfrig.open(run_dir / "s.btf")
    a, c = b.slot_texture(2, 3), e.slot_texture(2, 3)
    assert np.sqrt(np.mean((a - c) ** 2)) < 0.1 * a.max()
    assert main(["inspect", str(out)]) == 0
    assert "pvpca" in capsys.readouterr().out


def test_errors_are_one_line(run_dir, capsys, tmp_path):
    assert main(["compress", str(tmp_path / "nope"), "-o", str(tmp_path / "x.btfz")]) == 1
    assert "no such stack" in capsys.readouterr().err
    bad = tmp_path / "bad.btfz"
    bad.write_bytes(b"BTFRIG\x00\x01" + b"\xff" * 60)
    assert main(["inspect", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.btfz" in err


def test_compress_config_section(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("compress:\n  method: pvcluster\n  components: 4\n")
    sec = load_config(p).section("compress")
    assert sec["method"] == "pvcluster" and sec["dtype"] == "float16"
    p.write_text("compress:\n  method: jpeg\n")
    with pytest.raises(ValueError, match="compress.method"):
        load_config(p)
