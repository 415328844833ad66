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
    assert len(imgs) == 6 and all(i.startswith(PNG) for i in imgs)  # no BTF: recon shows originals
    assert "no compressed BTF file" in text and "no codec trade table" in text
    assert "per-view PCA, c=4" not in text  # only as a PNG; the note names the comparison
    assert "Per-view PCA columns" in text
    assert "<h2>Colour chart: CIEDE2000 per patch</h2>" in text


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
