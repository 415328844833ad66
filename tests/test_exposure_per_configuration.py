"""``acquisition.exposure.strategy`` wired into the run: per-configuration exposures planned from the geometry
scaled by the test shots, journaled per shot, kept by ``resume``; the dry run's rig time per strategy."""

import numpy as np
import pytest
import yaml

from acq_testing import tiny_config
from btfrig.cli import main
from btfrig.config import Config, load_config
from btfrig.errors import BtfrigError
from btfrig.frames import angles_from_dir
from btfrig.runformat import read_journal, read_run

# views and lights at 0 / 30 / 60 / 80 deg: frontal light against grazing light at every view
FOUR = "theta_deg,phi_deg\n0,0\n30,0\n60,180\n80,90\n"
ACQ = {"calibration": {"geocal_poses": 0}, "exposure": {"strategy": "per-configuration", "target_snr": 20.0}}


def _theta(d) -> float:
    return float(np.degrees(angles_from_dir(np.asarray(d, float))[0]))


@pytest.fixture(scope="module")
def paused_and_resumed(tmp_path_factory):
    """A per-configuration run that pauses (the camera fails three times), then ``resume`` completes it."""
    tmp = tmp_path_factory.mktemp("perconf")
    (tmp / "four.csv").write_text(FOUR)
    faults = [{"device": "camera", "kind": "capture_error", "at": 24, "count": 3}]
    cfg = tiny_config(tmp, acquisition=ACQ, faults=faults)
    out = tmp / "run"
    rc = main(["measure", str(cfg), "--sampling", str(tmp / "four.csv"), "--out", str(out), "--quiet"])
    before = [r for r in read_journal(out) if r["type"] == "shot"]
    rc2 = main(["resume", str(out), "--quiet"])
    return out, rc, rc2, before


@pytest.mark.slow
def test_grazing_light_gets_longer_exposures_and_every_frame_records_its_own(paused_and_resumed):
    out, rc, rc2, before = paused_and_resumed
    assert rc == 3 and rc2 == 0  # paused by the camera, completed by resume
    run = read_run(out)
    assert run.status().exit_status == "success" and not run.status().missing
    exp = [r for r in read_journal(out) if r["type"] == "exposure"]
    assert len(exp) == 1 and exp[0]["strategy"] == "per-configuration"  # resume reused the journaled plan
    per = exp[0]["per_shot"]
    assert len(per) == len(run.plan) and exp[0]["kappa"] > 0
    sample = run.shots("sample")
    assert sample and any(r["shot"] >= 0 for r in before)
    for r in sample:  # every frame was taken at its shot's planned exposure, before and after the pause
        assert r["exposure_s"] == pytest.approx(per[r["shot"]][r["bracket_index"]]["exposure_s"])
    assert len(sample) == sum(len(per[s["shot"]]) for s in run.plan if s["role"] == "sample")
    first = {}
    for r in sample:
        if r["bracket_index"] == 0:
            first[(r["view_index"], _theta(r["light_dir"]))] = r["exposure_s"]
    pairs = 0
    for (v, th), t in first.items():
        frontal = [t0 for (v0, th0), t0 in first.items() if v0 == v and th0 < 10]
        if th > 70 and frontal:
            assert t > 1.5 * frontal[0], (v, th, t, frontal)
            pairs += 1
    assert pairs >= 3
    # the global exposures still serve the calibration shots
    glob = {e["exposure_s"] for e in exp[0]["exposures"]}
    assert all(r["exposure_s"] in glob for r in run.shots("white"))


def test_dry_run_prints_the_rig_time_of_every_strategy(tmp_path, capsys):
    (tmp_path / "four.csv").write_text(FOUR)
    cfg = tiny_config(tmp_path, acquisition=ACQ)
    assert main(["measure", str(cfg), "--sampling", str(tmp_path / "four.csv"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  ") and ln.split()
             and ln.split()[0] in ("global", "bracket", "per-configuration")}
    assert set(lines) == {"global", "bracket", "per-configuration"}
    assert "(this config)" in lines["per-configuration"]
    secs = {k: float(v.split()[1]) for k, v in lines.items()}
    assert secs["global"] < secs["bracket"]  # two more frames per shot, each with its transfer
    assert secs["global"] < secs["per-configuration"]  # grazing configurations expose longer


@pytest.mark.parametrize("field,value,text", [("strategy", "per-config", "acquisition.exposure.strategy"),
                                              ("target_snr", -3.0, "acquisition.exposure.target_snr")])
def test_an_invalid_exposure_field_is_a_one_line_error(tmp_path, capsys, field, value, text):
    cfg = tiny_config(tmp_path, acquisition={"exposure": {field: value}})
    with pytest.raises(BtfrigError) as ei:
        load_config(cfg)
    assert text in str(ei.value) and "\n" not in str(ei.value)
    assert main(["measure", str(cfg), "--dry-run"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]


def test_default_strategy_is_global_and_the_decision_has_no_per_shot_table(tmp_path):
    from btfrig.acquisition.exposure_strategy import finish_decision

    cfg = load_config(tiny_config(tmp_path))
    policy = cfg.section("acquisition")["exposure"]
    assert policy["strategy"] == "global"
    d = {"exposures": [{"exposure_s": 0.01, "gain": 1.0}], "tests": []}
    assert "per_shot" not in finish_decision(d, [], policy, exposure_range=(1e-4, 30.0), full_well_e=2e4,
                                             read_noise_e=3.0)
    br = finish_decision(d, [], {**policy, "strategy": "bracket"}, exposure_range=(1e-4, 30.0), full_well_e=2e4,
                         read_noise_e=3.0)
    assert [e["exposure_s"] for e in br["exposures"]] == pytest.approx([0.01, 0.08, 0.64])
    assert yaml.safe_load(cfg.to_yaml())["acquisition"]["exposure"]["strategy"] == "global"


@pytest.mark.slow
def test_steep_views_keep_the_holders_markers_unsaturated_in_their_first_frame(paused_and_resumed):
    """At the 80 deg view the sample's exposures saturate the holder's white marker zones (the marker-image
    fit then has nothing to register): each such shot starts with a frame exposed for the markers, whose white
    the sample test shots measured (``kappa_markers``)."""
    from btfrig.acquisition.exposure import frame_stats, markers_mask, read_raw
    from btfrig.rig.kinematics import RigModel

    out, rc, rc2, _ = paused_and_resumed
    run = read_run(out)
    exp = [r for r in read_journal(out) if r["type"] == "exposure"][0]
    assert exp["kappa_markers_source"] == "test shots" and exp["kappa_markers"] > exp["kappa"]
    cfg = Config(run.config_data)
    rig = RigModel.from_config(cfg)
    cam = cfg.section("camera")
    stats = {}
    for r in run.shots("sample"):
        if _theta(r["view_dir"]) < 70:
            continue
        path = out / r["path"]
        mask = markers_mask(rig.forward(run.plan[r["shot"]]["positions"]), cam, shape=read_raw(path)[0].shape)
        st = frame_stats(path, saturation_level=0.98, underexposed_level=0.02, roi_frac=0.5,
                         saturated_max_frac=0.005, underexposed_max_frac=0.05, markers=mask)
        stats[(r["shot"], r["bracket_index"])] = st["markers_saturated_frac"]
    first = {s: f for (s, b), f in stats.items() if b == 0}
    later = {s: max(f for (s2, b), f in stats.items() if s2 == s and b > 0) for s in first
             if any(s2 == s and b > 0 for s2, b in stats)}
    assert len(first) >= 3 and max(first.values()) <= 0.005, first
    assert sum(f > 0.2 for f in later.values()) >= 3, later  # the sample's own exposures saturate them
