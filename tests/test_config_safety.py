"""Configs that would silently disable a check or never take effect are refused before a run exists."""

import math
import re

import pytest
import yaml

from acq_testing import ROOT, five_csv, tiny_config
from btfrig.sampling import SamplingError, get_sampling
from btfrig.cli import main
from btfrig.config import ConfigError, load_config
from btfrig.errors import BtfrigError


def test_alias_bomb_is_refused_quickly(tmp_path):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    p = tmp_path / "bomb.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 2000
    with pytest.raises(ConfigError, match=r"bomb\.yaml: line 1: YAML anchor &a not allowed"):
        load_config(p)


def test_an_alias_names_its_line(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("acquisition:\n  seed: 3\nsim:\n  seed: *x\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: line 4: YAML alias \*x"):
        load_config(p)


def test_bom_is_accepted_and_non_utf8_names_the_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_bytes(b"\xef\xbb\xbfacquisition:\n  seed: 3\n")
    assert load_config(p).section("acquisition")["seed"] == 3
    p.write_bytes(b"acquisition:\n  sampling: \xff\xfe\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: line 2: not UTF-8"):
        load_config(p)


def test_sampling_csv_bom_and_encoding(tmp_path):
    p = tmp_path / "s.csv"
    p.write_bytes(b"\xef\xbb\xbftheta_deg,phi_deg\r\n0,0\r\n30,90\r\n")
    assert len(get_sampling(str(p))) == 2
    p.write_bytes(b"theta_deg,phi_deg\n0,0\n30,9\xe90\n")
    with pytest.raises(SamplingError, match=r"s\.csv: line 3: not UTF-8"):
        get_sampling(str(p))
    assert issubclass(SamplingError, BtfrigError)


def test_sampling_csv_resolves_against_the_config_directory(tmp_path, monkeypatch):
    sub = tmp_path / "station"
    sub.mkdir()
    five_csv(sub)
    cfg = tiny_config(sub, acquisition={"sampling": "five.csv"})
    monkeypatch.chdir(tmp_path)  # five.csv is not in the cwd
    spec = load_config(cfg).section("acquisition")["sampling"]
    assert spec == str(sub / "five.csv")
    assert len(get_sampling(spec)) == 5


@pytest.mark.parametrize("value", [".inf", ".nan", "0", "-1"])
def test_position_tolerance_must_be_finite_and_positive(tmp_path, value):
    p = tmp_path / "c.yaml"
    p.write_text(f"acquisition:\n  position_tolerance: {value}\n")
    with pytest.raises(ConfigError, match="acquisition.position_tolerance"):
        load_config(p)


@pytest.mark.parametrize("section,field", [("postprocess", "max_pose_error_deg"),
                                           ("postprocess", "max_residual_px"),
                                           ("postprocess", "max_registration_error_texels")])
def test_thresholds_that_flag_everything_are_refused(tmp_path, section, field):
    p = tmp_path / "c.yaml"
    p.write_text(f"{section}:\n  {field}: 0\n")
    with pytest.raises(ConfigError, match=f"{section}.{field}: value 0.0 must be > 0"):
        load_config(p)


def test_inf_is_refused_in_every_float_field(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("compress:\n  error_target: .inf\n")
    with pytest.raises(ConfigError, match="compress.error_target: value inf is not finite"):
        load_config(p)


def _measure_refused(tmp_path, capsys, cfg, *extra):
    out = tmp_path / "run"
    rc = main(["measure", str(cfg), "--sampling", str(five_csv(tmp_path)), "--out", str(out), "--quiet", *extra])
    err = capsys.readouterr().err
    assert rc == 1 and not out.exists(), err  # nothing left behind
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("scale", ["0", "-2", "nan"])
def test_time_scale_must_be_positive(tmp_path, capsys, scale):
    line = _measure_refused(tmp_path, capsys, tiny_config(tmp_path), "--time-scale", scale)
    assert "--time-scale: must be > 0" in line


@pytest.mark.parametrize("rule,text", [
    ({"device": "servo", "kind": "overload", "at": 3}, "sim.faults[0].device: 'servo' is not a device"),
    ({"device": "servos", "kind": "alarm", "at": 3}, "sim.faults[0].kind: 'alarm' never happens on 'servos'"),
    ({"device": "rail_ctl", "kind": "overload", "at": 3}, "'overload' never happens on 'rail_ctl'"),
    ({"device": "servos", "kind": "overload", "at": math.inf}, "sim.faults[0].at: value inf is not finite"),
    ({"device": "servos", "kind": "overload", "at": 2.5}, "sim.faults[0].at: must be an integer"),
])
def test_fault_rules_that_can_never_fire_are_refused(tmp_path, capsys, rule, text):
    line = _measure_refused(tmp_path, capsys, tiny_config(tmp_path, faults=[rule]))
    assert text in line


def test_a_material_with_period_zero_is_refused_before_the_run(tmp_path, capsys):
    mat = yaml.safe_load((ROOT / "configs" / "materials" / "corduroy.yaml").read_text())
    mat.setdefault("params", {})["period_mm"] = 0
    (tmp_path / "zero.yaml").write_text(yaml.safe_dump(mat))
    cfg = tiny_config(tmp_path)
    d = yaml.safe_load(cfg.read_text())
    d["sim"]["material"] = str(tmp_path / "zero.yaml")
    cfg.write_text(yaml.safe_dump(d))
    line = _measure_refused(tmp_path, capsys, cfg)
    assert "sim.material" in line and "params.period_mm: must be > 0" in line


def test_yaml_dates_and_binary_are_refused_not_a_traceback(tmp_path):
    p = tmp_path / "c.yaml"
    for text, where in (("sim:\n  time_scale: 2001-01-01\n", "sim.time_scale"),
                        ("sim:\n  positioning_error: {a: 2001-01-01}\n", "sim.positioning_error.a"),
                        ("sim:\n  faults: [!!binary aGk=]\n", "sim.faults[0]")):
        p.write_text(text)
        with pytest.raises(ConfigError, match=f"c.yaml: {re.escape(where)}: a YAML"):
            load_config(p)


def test_a_run_from_a_config_with_a_relative_csv_resumes(tmp_path):
    import os
    import subprocess

    from acq_testing import btfrig_cmd

    sub = tmp_path / "station"
    sub.mkdir()
    five_csv(sub)
    cfg = tiny_config(sub, acquisition={"sampling": "five.csv", "calibration": {"geocal_poses": 0}})
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "error"}
    for args in (["measure", cfg, "--out", tmp_path / "run", "--quiet"], ["resume", tmp_path / "run", "--quiet"]):
        r = subprocess.run(btfrig_cmd(*args), capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
        assert r.returncode == 0, r.stderr
    assert "nothing to resume" in r.stderr


def test_an_axis_tolerance_of_zero_is_refused(tmp_path):
    cfg = tiny_config(tmp_path)
    d = yaml.safe_load(cfg.read_text())
    d["rig"]["axes"]["rail"]["tolerance"] = 0.0
    cfg.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="rig.axes.rail.tolerance: value 0.0 must be > 0"):
        load_config(cfg)
