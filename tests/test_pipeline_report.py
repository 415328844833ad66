"""Tests for btfrig.pipeline.report / reportdata / plots on a synthetic run (tests/pipeline_synth.py)."""

import base64
import json
import re

import numpy as np
import pytest

from btfrig.pipeline import plots
from btfrig.pipeline.report import build_report, render_html
from btfrig.pipeline.reportdata import (chart_delta_e, find_artefacts, pick_slots, read_journal,
                                        registration_residuals, shot_status, slot_eigenvalues, timeline)
from btfrig.stackformat import open_stack
from pipeline_synth import make_run, make_stack, make_summary

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def run(tmp_path):
    root, views, lights = make_run(tmp_path / "run", missing=[(1, 2)])
    make_stack(root / "normtextures.zarr", views, lights, flagged=[(2, 3)])
    make_summary(root / "postprocess.json")
    return root


def _images(text):
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([^"]+)"', text)]


def test_status_distinguishes_measured_flagged_missing(run):
    ok = open_stack(run / "normtextures.zarr").shot_ok[...]
    vd, ld, status = shot_status(read_journal(run), shot_ok=ok)
    assert status.shape == (11, 5)
    assert status[1, 2] == plots.STATUS_MISSING
    assert status[2, 3] == plots.STATUS_FLAGGED
    assert (status == plots.STATUS_MEASURED).sum() == 11 * 5 - 2


def test_timeline_reads_plan_predictions(run):
    tl = timeline(read_journal(run))
    assert tl["predicted_total_s"] == pytest.approx(110.0)
    assert len(tl["predicted_t_s"]) == 55 and len(tl["actual_t_s"]) == 54 and not tl["predicted_is_even"]
    assert tl["exit_status"] == "success" and tl["actual_total_s"] >= 0


def test_summary_parsers(run):
    s = json.loads((run / "postprocess.json").read_text())
    th, r = registration_residuals(s)
    assert len(th) == len(r) == 18 and set(th) == {0.0, 30.0, 60.0}
    de, _ = chart_delta_e(s)
    assert de.shape == (24,)
    assert registration_residuals({"flags": []}) is None and chart_delta_e({}) is None


def test_eigenvalues_match_rank_of_synthetic_slot(run):
    st = open_stack(run / "normtextures.zarr")
    slots = pick_slots(st.nominal_view_dir)
    assert slots[0] == 0 and len(set(slots)) == 3
    ev = slot_eigenvalues(st, slots)
    for vals in ev.values():
        # each synthetic slot is albedo * cos(theta_l): rank 1 after centring, so one eigenvalue dominates
        assert vals[0] > 0 and np.all(vals[1:] < 1e-9 * vals[0])


def test_report_all_sections_with_inputs(run):
    out = build_report(run, out=run / "r.html")
    text = out.read_text()
    imgs = _images(text)
    assert len(imgs) == 7 and all(i.startswith(PNG) for i in imgs)  # no BTF: recon shows originals
    # the flagged shot is a missing slot of the stack: the map and the word that it is interpolated
    assert '<p id="missing-slots">1 of 55 slots (1.8 %, in 1 of 11 view slots)' in text
    assert "interpolated from the 4 nearest measured light directions" in text
    assert "no compressed BTF file" in text and "no codec trade table" in text
    assert "per-view PCA, c=4" not in text  # only as a PNG; the note names the comparison
    assert "Per-view PCA columns" in text
    assert "<h2>Colour chart: CIEDE2000 per patch</h2>" in text
    assert re.search(r"linear from green \(0\) to red \(\d+\.\d/255, the 99th percentile", text)  # the scale


def test_report_absent_inputs_say_so(tmp_path):
    root, _, _ = make_run(tmp_path / "bare", stop=False)
    text = render_html(root)
    assert text.count('class="absent"') >= 5
    assert "no normtexture stack" in text and "no postprocess summary" in text
    assert "no stop record" in text


def test_trade_table_and_manifest(run):
    (run / "trade.json").write_text(json.dumps({"rows": [{"codec": "pvpca", "components": 16, "size_bytes": 1000,
                                                          "rmse": 0.0123}]}))
    (run / "artefacts.json").write_text(json.dumps({"trade": "trade.json"}))
    assert find_artefacts(run).trade == run / "trade.json"
    text = render_html(run)
    assert "<td>pvpca</td>" in text and "<td>0.0123</td>" in text


def test_difference_image_is_green_at_zero_error():
    a = np.full((4, 4, 3), 0.5, np.float32)
    img, e = plots.difference_image(a, a)
    assert np.all(e == 0) and np.all(img[..., 1] == 255) and np.all(img[..., 0] == 0)
    img, e = plots.difference_image(a, np.zeros_like(a))
    assert np.all(img[..., 0] > 0) and e.max() > 0


def test_summary_parsers_read_the_postprocess_schema():
    # the layout btfrig.postprocess.pipeline writes (RUN/postprocess.json)
    s = {"registration_residuals": {"per_elevation": {"0": {"shots": 5, "ok": 5, "rms_px": 0.21},
                                                      "30": {"shots": 5, "ok": 0, "rms_px": None},
                                                      "60": {"shots": 5, "ok": 5, "rms_px": 0.43}}},
         "colour_chart": {"method": "x", "heldout_de00_mean": 1.0, "heldout_de00_per_patch": [1.0] * 24}}
    th, r = registration_residuals(s)
    assert th.tolist() == [0.0, 60.0] and r.tolist() == [0.21, 0.43]
    de, _ = chart_delta_e(s)
    assert de.shape == (24,)


def test_timeline_spreads_a_total_only_prediction(tmp_path):
    from btfrig.runformat import RunWriter

    w = RunWriter.create(tmp_path / "r", config_text="{}\n")
    w.append("start", run_id="x", sampling={"name": "t", "view_dirs": [[0, 0, 1]], "light_dirs": [[0, 0, 1]]})
    w.append("plan", shots=[{"shot": 0, "role": "sample", "view_index": 0, "light_index": 0}],
             predicted={"run_s": 30.0, "scheduled_s": 20.0})
    w.append("exposure", exposures=[{"exposure_s": 0.01}, {"exposure_s": 0.1}])
    w.append("stop", exit_status="success", frames_total=2)
    w.close()
    tl = timeline(read_journal(tmp_path / "r"))
    assert tl["predicted_is_even"] and tl["predicted_t_s"].tolist() == [15.0, 30.0]
    assert tl["predicted_named_s"]["scheduled_s"] == 20.0 and tl["n_frames_planned"] == 2


def test_artefacts_json_paths_are_relative_to_the_run_from_any_cwd(run, tmp_path, monkeypatch):
    (run.parent / "sample.btfz").write_bytes(b"x")
    (run / "artefacts.json").write_text(json.dumps({"compressed": "../sample.btfz", "summary": "postprocess.json"}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    art = find_artefacts(run)
    assert art.compressed == run.parent / "sample.btfz" and art.summary == run / "postprocess.json"
    assert art.notes == []


def test_a_listed_artefact_that_is_missing_is_searched_for_and_the_report_says_so(run, tmp_path, monkeypatch):
    # what `btfrig demo --out demo-out` used to write: paths relative to the demo's working directory
    (run.parent / "sample.btf").write_bytes(b"x")
    (run / "artefacts.json").write_text(json.dumps({"exported": "demo-out/demo-1/sample.btf",
                                                    "summary": "demo-out/demo-1/run/postprocess.json",
                                                    "trade": "demo-out/nowhere.json"}))
    monkeypatch.chdir(tmp_path)
    art = find_artefacts(run)
    assert art.exported == run.parent / "sample.btf" and art.summary == run / "postprocess.json"
    assert art.trade is None
    assert any("exported" in n and "using" in n for n in art.notes)
    assert any("nowhere.json" in n and "not there" in n for n in art.notes)
    text = render_html(run)
    assert "lists summary as demo-out/demo-1/run/postprocess.json, which is not there; using" in text
    assert "no postprocess summary" not in text


def test_difference_image_scales_small_errors_to_the_full_range():
    # errors of 0 ... ~19/255, the demo's size: the old fixed 0-255 map left them all green
    a = np.full((8, 32, 3), 0.5, np.float32)
    b = a.copy()
    b[..., 0] += np.linspace(0.0, 0.05, 32, dtype=np.float32)[None, :]
    img, e = plots.difference_image(a, b)
    assert 5 < e.max() < 40
    assert img[..., 0].min() == 0 and img[..., 0].max() == 255  # green ... red used in full
    assert img[..., 1].min() == 0 and img[..., 1].max() == 255
    scale = plots.difference_scale([("r", a, [("b", b)])])
    assert scale == pytest.approx(np.percentile(e, 99))
    img2, _ = plots.difference_image(a, b, scale=2 * scale)  # an explicit scale: half way at most
    assert 120 <= img2[..., 0].max() <= 135
    assert plots.difference_scale([("r", a, [("a", a)])]) == 1.0  # exact: stays green, no division by 0


def test_frame_trigger_times_count_every_bracket():
    from btfrig.acquisition.plan import predict_run_time
    from btfrig.acquisition.schedule import AxisModel
    from btfrig.pipeline.rigtime import frame_trigger_times

    model = AxisModel(("a",), np.array([10.0]), np.array([20.0]), np.array([0.2]), np.array([0.0]))
    shots = [{"positions": {"a": float(x)}, "target": "sample", "lamp": True} for x in (0, 30, 30, 90)]
    shots.append({"positions": None, "target": None, "lamp": False})
    start = np.zeros(1)
    for ex in ([0.05], [0.05, 0.4], [0.05, 0.4, 3.2]):
        t = frame_trigger_times(model, shots, exposures_s=ex, transfer_s=1.5, start=start)
        assert len(t) == len(shots) * len(ex) and np.all(np.diff(t) > 0)
        total = t[-1] + ex[-1] + 1.5
        assert total == pytest.approx(predict_run_time(model, shots, exposures_s=ex, transfer_s=1.5, start=start))
    one = frame_trigger_times(model, shots, exposures_s=[0.05], transfer_s=1.5, start=start)
    three = frame_trigger_times(model, shots, exposures_s=[0.05, 0.4, 3.2], transfer_s=1.5, start=start)
    # every earlier shot takes two more exposures and downloads; the last frame waits for two more of its own
    assert three[-1] - one[-1] == pytest.approx((len(shots) - 1) * (0.4 + 3.2 + 2 * 1.5) + 0.05 + 0.4 + 2 * 1.5)


def _compressed_and_exported(tmp_path):
    from btfrig.cli import main
    from pipeline_synth import ring_dirs

    dirs = ring_dirs((0, 45), (1, 4))
    make_stack(tmp_path / "s.zarr", dirs, dirs)
    btfz, btf = tmp_path / "s.btfz", tmp_path / "s.btf"
    assert main(["compress", str(tmp_path / "s.zarr"), "--method", "pvpca", "--components", "1", "-o", str(btfz)]) == 0
    assert main(["export", str(btfz), "--format", "ubo2014", "-o", str(btf), "--components", "2"]) == 0
    return tmp_path / "s.zarr", btfz, btf


def test_fidelity_reads_both_files_back_through_the_public_api(tmp_path, capsys):
    import btfrig
    from btfrig.pipeline.fidelity import compression_fidelity, fidelity_lines

    stack, btfz, btf = _compressed_and_exported(tmp_path)
    capsys.readouterr()
    fid = compression_fidelity(stack, btfz, btf)
    a, b, st = btfrig.open(btfz), btfrig.open(btf), open_stack(stack)
    se_src = se_exp = 0.0
    n = 0
    for v in range(a.shape[0]):
        for li in range(a.shape[1]):
            x = a.slot_texture(v, li).astype(np.float64)
            se_src += np.sum((x - st.view_slot(v)[li]) ** 2)
            se_exp += np.sum((b.slot_texture(v, li) - x) ** 2)
            n += x.size
    assert fid["compressed"]["psnr_db"] == pytest.approx(20 * np.log10(1 / np.sqrt(se_src / n)), abs=1e-6)
    assert fid["exported"]["psnr_db_vs_source"] == pytest.approx(20 * np.log10(1 / np.sqrt(se_exp / n)), abs=1e-6)
    assert fid["compressed"]["ratio"] == pytest.approx(5 * 5 * 16 * 16 * 3 * 2 / btfz.stat().st_size)
    assert fid["compressed"]["components"] == 1 and fid["shots_compared"] == 25
    lines = fidelity_lines(fid)
    assert "ratio" in lines[0] and "PSNR" in lines[0] and "Bonn reader" in lines[1]


def test_fidelity_command_writes_the_json_and_refuses_to_overwrite_another_file(tmp_path, capsys):
    from btfrig.cli import main
    from btfrig.pipeline.fidelity import compression_fidelity

    stack, btfz, btf = _compressed_and_exported(tmp_path)
    capsys.readouterr()
    out = tmp_path / "fid.json"
    assert main(["fidelity", str(stack), str(btfz), "--exported", str(btf), "-o", str(out)]) == 0
    said = capsys.readouterr().out.splitlines()
    assert len(said) == 2 and "s.btfz: pvpca, 1 components" in said[0] and "Bonn reader" in said[1], said
    fid = json.loads(out.read_text())
    assert fid["compressed"]["psnr_db"] == pytest.approx(compression_fidelity(stack, btfz, btf)["compressed"]["psnr_db"])
    assert main(["fidelity", str(stack), str(btfz), "-o", str(out)]) == 0  # its own output: written again
    assert "exported" not in json.loads(out.read_text())
    other = tmp_path / "notes.json"
    other.write_text('{"mine": 1}')
    assert main(["fidelity", str(stack), str(btfz), "-o", str(other)]) == 1
    err = capsys.readouterr().err
    assert "notes.json: exists and is not a fidelity JSON; not overwritten" in err
    assert other.read_text() == '{"mine": 1}'
    assert main(["fidelity", str(stack), str(tmp_path / "nope.btfz"), "-o", str(out)]) == 1
    assert "nope.btfz: COMPRESSED: no such file" in capsys.readouterr().err
    assert main(["fidelity", str(stack), str(btfz), "-o", str(tmp_path)]) == 1  # the same check as trade's
    assert "is a directory; -o names the output file" in capsys.readouterr().err
    assert main(["fidelity", str(stack), str(btfz), "-o", str(tmp_path / "no" / "f.json")]) == 1
    assert "the output's directory" in capsys.readouterr().err and not (tmp_path / "no").exists()


def test_report_cli_takes_the_exported_btf(run, tmp_path, capsys):
    from btfrig.cli import main

    _, btfz, btf = _compressed_and_exported(tmp_path)
    # the synthetic run's stack has 11 views x 5 lights; the files are 5 x 5: the report must not mix them up,
    # so point --stack at the files' own stack
    out = tmp_path / "r.html"
    assert main(["report", str(run), "-o", str(out), "--stack", str(tmp_path / "s.zarr"), "--btf", str(btfz),
                 "--exported", str(btf)]) == 0
    text = out.read_text()
    assert "<td>exported .btf</td><td>" + str(btf) + "</td>" in text
    assert "read back with btfrig&#x27;s Bonn reader: PSNR" in text


def test_a_sped_up_run_without_a_simulated_clock_is_not_compared(tmp_path):
    from btfrig.pipeline.rigtime import rig_time

    fast, _, _ = make_run(tmp_path / "fast", time_scale=1000.0)
    real, _, _ = make_run(tmp_path / "real")
    rt = rig_time(fast, read_journal(fast))
    assert rt["clock"] == "wall clock" and rt["comparable"] is False and rt["relative_error"] is None
    assert rig_time(real, read_journal(real))["comparable"] is True


def test_report_takes_the_missing_slot_map_from_the_compressed_file(run):
    from btfrig.compress.btffile import save_btf
    from btfrig.compress.codecs import encode

    st = open_stack(run / "normtextures.zarr")
    np.testing.assert_array_equal(np.argwhere(st.missing_mask()), [[2, 3]])
    save_btf(encode(st, method="pvpca", components=2), run / "a.btfz", attrs=st.attrs)
    text = render_html(run, compressed=run / "a.btfz")
    assert "as the compressed file a.btfz marks them" in text
    png = plots.plot_missing_map(st.missing_mask(), st.nominal_view_dir, st.nominal_light_dir)
    assert png.startswith(PNG)
