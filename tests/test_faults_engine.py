"""Injected faults (btfrig.sim.faults) on the simulated rig: retry where safe, else pause with a
one-line message; the operator resumes and the run completes exactly like a clean one."""

import pytest

from acq_testing import checksums, tiny_config
from btfrig.cli import main
from btfrig.runformat import read_journal, read_run

THREE = "theta_deg,phi_deg\n0,0\n30,0\n45,200\n"
ACQ = {"calibration": {"geocal_poses": 0}}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("clean")
    (tmp / "three.csv").write_text(THREE)
    out = tmp / "run"
    assert main(["measure", str(tiny_config(tmp, acquisition=ACQ, realistic_error=True)), "--sampling", str(tmp / "three.csv"),
                 "--out", str(out), "--quiet"]) == 0
    return checksums(out)


def _measure(tmp_path, faults, capsys):
    (tmp_path / "three.csv").write_text(THREE)
    out = tmp_path / "run"
    cfg = tiny_config(tmp_path, faults=faults, acquisition=ACQ, realistic_error=True)
    rc = main(["measure", str(cfg), "--sampling", str(tmp_path / "three.csv"), "--out", str(out), "--quiet"])
    return out, rc, capsys.readouterr().err


PAUSING = [
    ("servo overload", [{"device": "servos", "kind": "overload", "id": 2, "at": 30}], "device_fault", "tilt"),
    ("servo timeout", [{"device": "servos", "kind": "missing_reply", "at": 40, "count": 400}], "timeout",
     "no status packet"),
    ("rail alarm", [{"device": "rail_ctl", "kind": "alarm", "at": 12}], "device_fault", "ALARM"),
    ("capture fails 3x", [{"device": "camera", "kind": "capture_error", "at": 10, "count": 3}], "capture_failed",
     "after 2 retries"),
    ("disk full", [{"device": "camera", "kind": "disk_full", "at": 10}], "disk_full", "no space left"),
    ("lamp failure", [{"device": "lamp", "kind": "lamp_failure", "at": 15}], "device_fault", "lamp failure"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,faults,kind,text", PAUSING, ids=[p[0] for p in PAUSING])
def test_fault_pauses_then_resume_completes(tmp_path, capsys, clean, name, faults, kind, text):
    out, rc, err = _measure(tmp_path, faults, capsys)
    assert rc == 3
    lines = [x for x in err.splitlines() if x.startswith("btfrig: paused:")]
    assert len(lines) == 1 and text in lines[0] and f"btfrig resume {out}" in lines[0]
    run = read_run(out)
    st = run.status()
    assert st.exit_status == "paused" and st.missing
    recs = read_journal(out)
    pause = [r for r in recs if r["type"] == "pause"]
    assert len(pause) == 1 and pause[0]["kind"] == kind and text in pause[0]["reason"]
    assert recs[-1]["type"] == "stop" and recs[-1]["exit_status"] == "paused"
    assert any(r["type"] == "fault" and r["kind"] == kind for r in recs)
    assert main(["resume", str(out), "--quiet"]) == 0  # the operator fixed it (sim faults cleared)
    st = read_run(out).status()
    assert st.exit_status == "success" and not st.missing
    assert checksums(out) == clean


RETRIED = [
    ("capture error once", [{"device": "camera", "kind": "capture_error", "at": 10}], "capture_failed"),
    ("camera timeout once", [{"device": "camera", "kind": "timeout", "at": 10}], "timeout"),
    ("corrupt file once", [{"device": "camera", "kind": "corrupt_file", "at": 10}], "device_error"),
    ("lost servo replies", [{"device": "servos", "kind": "missing_reply", "at": 40, "count": 20}], "timeout"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,faults,kind", RETRIED, ids=[p[0] for p in RETRIED])
def test_safe_retry_completes_without_pause(tmp_path, capsys, clean, name, faults, kind):
    out, rc, err = _measure(tmp_path, faults, capsys)
    assert rc == 0, err
    recs = read_journal(out)
    faults_rec = [r for r in recs if r["type"] == "fault"]
    assert faults_rec and faults_rec[0]["kind"] == kind and faults_rec[0]["retry"] == 1
    assert not any(r["type"] == "pause" for r in recs)
    assert read_run(out).status().exit_status == "success"
    assert checksums(out) == clean
