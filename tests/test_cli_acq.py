"""Tests for the operator commands: measure (and --dry-run), resume refusals, status."""

import json
import re

import pytest
import yaml

from acq_testing import five_csv, tiny_config
from btfrig.cli import main
from btfrig.runformat import read_run


@pytest.fixture(scope="module")
def done_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    cfg, csv, out = tiny_config(tmp), five_csv(tmp), tmp / "run"
    assert main(["measure", str(cfg), "--sampling", str(csv), "--out", str(out)]) == 0
    return cfg, csv, out


def test_measure_progress_line_and_status_json(done_run, capsys):
    cfg, csv, out = done_run
    assert main(["status", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["done"] == d["total"] > 0 and d["missing"] == 0 and d["exit_status"] == "success"
    assert main(["status", str(out)]) == 0
    assert "exit status success" in capsys.readouterr().out


def test_progress_line_format(tmp_path, capsys):
    cfg, csv = tiny_config(tmp_path, acquisition={"calibration": {"geocal_poses": 0, "white": "none"}}), \
        five_csv(tmp_path)
    assert main(["measure", str(cfg), "--sampling", str(csv), "--out", str(tmp_path / "r")]) == 0
    err = capsys.readouterr().err
    assert re.search(r"btfrig: \d+/\d+ frames \(\d+\.\d%\), \d+\.\d frames/s, ETA \d\d:\d\d:\d\d", err)


def test_dry_run_prints_three_schedule_numbers_and_moves_nothing(tmp_path, capsys):
    cfg = tiny_config(tmp_path)
    csv = tmp_path / "s.csv"
    csv.write_text("theta_deg,phi_deg\n0,0\n30,0\n45,90\n60,200\n89.5,0\n")
    out = tmp_path / "never"
    assert main(["measure", str(cfg), "--sampling", str(csv), "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert not out.exists()
    nums = {k: float(re.search(rf"{k}\s+(\d+) s", text).group(1))
            for k in ("lexicographic order", "scheduled order", "lower bound")}
    assert nums["lexicographic order"] >= nums["scheduled order"] >= nums["lower bound"] > 0
    m = re.search(r"unreachable sample pairs: (\d+)", text)
    assert int(m.group(1)) == 9  # the 89.5 deg direction, as view or light, is below the plate limit
    assert "view 4 light 0:" in text and "plate" in text


def test_measure_refuses_existing_out(done_run, capsys):
    cfg, csv, out = done_run
    assert main(["measure", str(cfg), "--sampling", str(csv), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "never overwritten" in err and len(err.strip().splitlines()) == 1


def test_resume_complete_run_does_nothing(done_run, capsys):
    cfg, csv, out = done_run
    n = len((out / "journal.jsonl").read_bytes().splitlines())
    assert main(["resume", str(out), "--quiet"]) == 0
    assert "nothing to resume" in capsys.readouterr().err
    assert len((out / "journal.jsonl").read_bytes().splitlines()) == n


def test_resume_refuses_a_changed_config_naming_fields(tmp_path, capsys):
    cfg, csv, out = tiny_config(tmp_path, acquisition={"calibration": {"geocal_poses": 0}}), five_csv(tmp_path), \
        tmp_path / "run"
    # stop early: a servo fault pauses the run
    d = yaml.safe_load(cfg.read_text())
    d["sim"]["faults"] = [{"device": "servos", "kind": "overload", "id": 2, "at": 40}]
    cfg.write_text(yaml.safe_dump(d))
    assert main(["measure", str(cfg), "--sampling", str(csv), "--out", str(out), "--quiet"]) == 3
    capsys.readouterr()
    other = tmp_path / "other.yaml"
    d["acquisition"]["exposure"] = {"gain": 2.0}
    d["camera"]["transfer_time_s"] = 0.5
    other.write_text(yaml.safe_dump(d))
    assert main(["resume", str(out), "--config", str(other)]) == 1
    err = capsys.readouterr().err
    assert "acquisition.exposure.gain" in err and "camera.transfer_time_s" in err and "refused" in err
    snap = out / "config.yaml"
    text = snap.read_text()
    snap.write_text(text.replace("settle_s: 0.3", "settle_s: 0.4", 1))
    assert main(["resume", str(out)]) == 1
    assert "rig.axes.rail.settle_s" in capsys.readouterr().err
    snap.write_text(text)
    assert main(["resume", str(out), "--quiet"]) == 0
    assert read_run(out).status().exit_status == "success"
