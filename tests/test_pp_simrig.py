"""Integration with the real simulated rig: ``btfrig measure`` (planar renderer) then postprocess."""

import io
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.timeout(300)  # the engine is another part: a hang there must not stall CI for 15 min
def test_measure_then_postprocess_planar_sim(tmp_path):
    from btfrig.cli import main
    from btfrig.postprocess.pipeline import postprocess_run
    from btfrig.stackformat import open_stack

    cfg = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    (tmp_path / "s.csv").write_text("theta_deg,phi_deg\n0,0\n45,120\n")
    cfg["sim"] = {"renderer": "planar", "time_scale": 10000.0}
    # fixed exposure: the auto policy exposes for the sample and clips the white target
    cfg["acquisition"] = {"sampling": str(tmp_path / "s.csv"), "calibration": {"geocal_poses": 0},
                          "exposure": {"policy": "fixed", "exposure_s": 0.01}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    try:
        rc = main(["measure", str(tmp_path / "cfg.yaml"), "--out", str(tmp_path / "run"), "--quiet"])
    except Exception as exc:  # the engine is another part: report, don't mask
        pytest.fail(f"btfrig measure failed: {type(exc).__name__}: {exc}")
    assert rc == 0
    s = postprocess_run(tmp_path / "run", resolution=64, progress_stream=io.StringIO())
    assert s["counts"]["ok"] == s["counts"]["sample_shots"] >= 3, s["flags"]
    assert s["colour_chart"]["heldout_de00_mean"] < 1.5
    assert s["camera"]["source"] == "config"
    st = open_stack(tmp_path / "run" / "normtextures.zarr", require_complete=True)
    ok = np.asarray(st.shot_ok[...])
    tex = np.asarray(st.normtex[...])[ok]
    assert np.all(np.isfinite(tex)) and 0.01 < float(np.median(tex)) < 1.0
    shutil.rmtree(tmp_path / "run" / "shots")
