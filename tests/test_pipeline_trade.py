"""Tests for btfrig.pipeline.trade: the codec trade table measured on a stack."""

import json

import pytest

from btfrig.pipeline.trade import codec_trade
from pipeline_synth import make_stack, ring_dirs


def test_trade_table_rows_and_json(tmp_path):
    st = make_stack(tmp_path / "s.zarr", ring_dirs(), ring_dirs((0, 45), (1, 4)))
    rows = codec_trade(st.path, out=tmp_path / "t.json",
                       settings=(("pvpca", {"components": 2}), ("fullpca", {"components": 4})))
    assert [r["codec"] for r in rows] == ["pvpca", "fullpca"]
    pv = rows[0]
    # each synthetic view slot has rank 1 (albedo x cos theta_l), so c=2 per-view PCA is exact
    # up to float16 storage
    assert pv["rmse"] < 2e-3 and pv["ratio"] > 1 and pv["bytes"] > 0
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["rows"] == json.loads(json.dumps(rows)) and data["uncompressed_float16_bytes"] > pv["bytes"]


def test_a_broken_codec_setting_becomes_a_row_with_its_error(tmp_path):
    st = make_stack(tmp_path / "s.zarr", ring_dirs(), ring_dirs((0, 45), (1, 4)))
    (row,) = codec_trade(st.path, settings=(("pvpca", {"components": 2, "transform": "bogus"}),))
    assert row["codec"] == "pvpca" and "transform" in row["error"]
    with pytest.raises(FileNotFoundError):
        codec_trade(tmp_path / "absent.zarr")


@pytest.mark.parametrize("setting, match", [(("no-such-codec", {}), "unknown compression method 'no-such-codec'"),
                                            (("fullpca", {"clusters": 4}), "'fullpca' takes no option 'clusters'")])
def test_an_unknown_codec_or_option_is_refused_before_any_encoding(tmp_path, setting, match):
    from btfrig.errors import ConfigError

    with pytest.raises(ConfigError, match=match):  # before the stack is even opened
        codec_trade(tmp_path / "absent.zarr", settings=(("pvpca", {"components": 2}), setting))
