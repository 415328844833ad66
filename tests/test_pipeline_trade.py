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


def test_a_large_stack_is_measured_on_view_slots_spread_over_elevation(tmp_path, monkeypatch):
    import numpy as np

    from btfrig.compress import codecs
    from btfrig.compress.source import ViewSubset, spread_view_slots
    from btfrig.pipeline import trade
    from btfrig.stackformat import open_stack

    st = make_stack(tmp_path / "s.zarr", ring_dirs((0, 30, 60), (1, 4, 4)), ring_dirs((0, 45), (1, 4)))
    src = codecs.as_source(open_stack(st.path))
    theta = np.degrees(np.arccos(src.view_dir[:, 2]))
    picked = spread_view_slots(src.view_dir, 3)
    assert np.allclose(theta[picked], [0, 30, 60])
    sub = ViewSubset(src, picked)
    assert sub.shape5 == (3, *src.shape5[1:]) and np.array_equal(sub.view_slot(2), src.view_slot(int(picked[2])))
    assert np.array_equal(sub.view_dir, src.view_dir[picked])
    assert sub.sampling["measured_view_dir"].shape == (3, src.L, 3)
    with pytest.raises(ValueError, match="not distinct"):
        ViewSubset(src, [1, 1])
    # "auto": all slots while the float32 stack fits the cache, else LARGE_STACK_VIEW_SLOTS of them
    assert len(trade.trade_view_slots(src)) == src.V
    monkeypatch.setattr(trade, "CACHE_BYTES", 1024)
    monkeypatch.setattr(trade, "LARGE_STACK_VIEW_SLOTS", 4)
    rows = trade.codec_trade(st.path, out=tmp_path / "t.json", settings=(("pvpca", {"components": 2}),))
    data = json.loads((tmp_path / "t.json").read_text())
    assert len(data["view_slots"]) == 4 and data["stack_view_slots"] == src.V == 9
    # the size is that of the slots measured, and the error is that of the subset's shots
    assert data["uncompressed_float16_bytes"] == 4 * src.L * src.H * src.W * 3 * 2
    assert rows[0]["rmse"] < 2e-3


def test_the_error_counts_only_measured_shots_of_a_subset(tmp_path):
    import numpy as np

    from btfrig.compress.source import Source, ViewSubset
    from btfrig.pipeline.trade import stack_errors

    data = np.random.default_rng(0).random((3, 5, 4, 4, 3)).astype(np.float32)
    missing = np.zeros((3, 5), bool)
    missing[2, 1] = True
    src = Source(data=data, view_dir=ring_dirs((0, 30), (1, 2)), light_dir=ring_dirs((0, 45), (1, 4)),
                 missing=missing)
    sub = ViewSubset(src, [0, 2])
    assert sub.missing_slots().mask.tolist() == [[False] * 5, [False, True, False, False, False]]

    class Exact:  # decodes the raw data: the only error is the missing shot, which must not count
        shape = (2, 5, 4, 4)

        def texture(self, v, l):
            return data[[0, 2][v], l]

    assert stack_errors(sub, Exact())["rmse"] == 0.0


def test_btfrig_trade_writes_after_every_row_and_resumes_an_interrupted_table(tmp_path, monkeypatch, capsys):
    """``btfrig trade``: the JSON is written after each setting (an interrupted table keeps its
    rows, ``complete`` false); ``--resume`` keeps those rows and measures only the rest."""
    from btfrig.cli import main
    from btfrig.pipeline import trade

    st = make_stack(tmp_path / "s.zarr", ring_dirs(), ring_dirs((0, 45), (1, 4)))
    out = tmp_path / "t.json"
    settings = (("pvpca", {"components": 2}), ("fullpca", {"components": 4}), ("pvpca", {"components": 3}))
    monkeypatch.setattr(trade, "DEFAULT_SETTINGS", settings)
    from btfrig.compress import codecs

    calls = []

    real_encode = codecs.encode

    def dying_encode(src, *, method, **opts):
        calls.append((method, opts))
        if len(calls) == 2:
            raise KeyboardInterrupt  # the operator's Ctrl-C in the second setting
        return real_encode(src, method=method, **opts)

    monkeypatch.setattr(codecs, "encode", dying_encode)
    poll = trade.trade_progress(out)
    assert poll() == (0, 1)
    assert main(["trade", str(st.path), "-o", str(out)]) == 130  # "btfrig trade: interrupted"
    part = json.loads(out.read_text())
    assert part["complete"] is False and [r["codec"] for r in part["rows"]] == ["pvpca"]
    assert poll() == (1, 3)
    calls.clear()
    monkeypatch.setattr(codecs, "encode", lambda src, *, method, **o: (calls.append((method, o)),
                                                                          real_encode(src, method=method, **o))[1])
    assert main(["trade", str(st.path), "-o", str(out), "--resume"]) == 0
    done = json.loads(out.read_text())
    assert done["complete"] is True and [r["codec"] for r in done["rows"]] == ["pvpca", "fullpca", "pvpca"]
    assert done["rows"][0] == part["rows"][0]
    assert calls == [("fullpca", {"components": 4}), ("pvpca", {"components": 3})]
    assert poll() == (3, 3)
    err = capsys.readouterr().err
    assert "trade: fullpca" in err and "dB" in err
    # without --resume every row is measured again
    calls.clear()
    assert main(["trade", str(st.path), "-o", str(out)]) == 0 and len(calls) == 3


def test_btfrig_trade_refuses_to_overwrite_what_is_not_a_trade_table(tmp_path, capsys):
    from btfrig.cli import main

    st = make_stack(tmp_path / "s.zarr", ring_dirs(), ring_dirs((0, 45), (1, 4)))
    precious = tmp_path / "notes.json"
    precious.write_text('{"mine": 1}')
    assert main(["trade", str(st.path), "-o", str(precious)]) != 0
    assert precious.read_text() == '{"mine": 1}'
    assert "not a codec trade table" in capsys.readouterr().err
    assert main(["trade", str(st.path), "-o", str(tmp_path / "t.json"), "--view-slots", "two"]) != 0
    assert "--view-slots" in capsys.readouterr().err


def test_btfrig_trade_keeps_a_failing_setting_as_a_row_and_fails_only_when_none_ran(tmp_path, monkeypatch, capsys):
    from btfrig.cli import main
    from btfrig.pipeline import trade

    st = make_stack(tmp_path / "s.zarr", ring_dirs(), ring_dirs((0, 45), (1, 4)))
    bad = ("pvpca", {"components": 2, "transform": "bogus"})
    monkeypatch.setattr(trade, "DEFAULT_SETTINGS", (("pvpca", {"components": 2}), bad))
    assert main(["trade", str(st.path), "-o", str(tmp_path / "t.json")]) == 0
    rows = json.loads((tmp_path / "t.json").read_text())["rows"]
    assert "error" not in rows[0] and "transform" in rows[1]["error"]
    assert "transform" in capsys.readouterr().err
    monkeypatch.setattr(trade, "DEFAULT_SETTINGS", (bad,))
    assert main(["trade", str(st.path), "-o", str(tmp_path / "u.json")]) == 1
