"""One run, one process (an OS lock on RUN/.lock), torn plans, and journal records that cannot be trusted."""

import hashlib
import json
import os
import signal
import subprocess
import sys

import pytest

from acq_testing import ROOT, five_csv, run_btfrig, tiny_config
from btfrig.errors import RunError
from btfrig.runformat import JOURNAL, RunFormatError, RunWriter, lock_run, read_journal, read_run

HOLD = ("import sys, time; from btfrig.runformat import lock_run\n"
        "with lock_run(sys.argv[1]):\n    print('locked', flush=True); time.sleep(60)\n")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lockrun")
    out = tmp / "run"
    cfg = tiny_config(tmp, acquisition={"calibration": {"geocal_poses": 0}})
    r = run_btfrig("measure", cfg, "--sampling", five_csv(tmp), "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def _hold(run_dir):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(run_dir)], stdout=subprocess.PIPE, text=True, env=env)
    assert p.stdout.readline().strip() == "locked"
    return p


def test_second_process_is_refused_naming_the_holder(run):
    before = (run / JOURNAL).read_bytes()
    holder = _hold(run)
    try:
        for cmd in (["resume", run, "--quiet"], ["postprocess", run]):
            r = run_btfrig(*cmd)
            assert r.returncode == 1, r.stderr
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and f"pid {holder.pid}" in lines[0], r.stderr
        st = run_btfrig("status", run)  # read-only: works while the run is in use
        assert st.returncode == 0 and "48/48" not in st.stderr
        assert (run / JOURNAL).read_bytes() == before  # the refused process touched nothing
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
        holder.stdout.close()
    r = run_btfrig("resume", run, "--quiet")  # the OS dropped the dead holder's lock: no stale lock
    assert r.returncode == 0 and "nothing to resume" in r.stderr


def test_a_writer_holds_the_lock_from_creation(tmp_path):
    w = RunWriter.create(tmp_path / "r", config_text="{}\n")
    try:
        r = run_btfrig("resume", tmp_path / "r", "--quiet")
        assert r.returncode == 1 and f"pid {os.getpid()}" in r.stderr
        with pytest.raises(RunError, match=f"pid {os.getpid()}"):
            with lock_run(tmp_path / "r"):
                pass
    finally:
        w.close()
    with lock_run(tmp_path / "r"):  # released by close
        pass


def test_lock_run_refuses_a_directory_that_is_not_a_run(tmp_path):
    with pytest.raises(RunFormatError, match="not a btfrig run"):
        with lock_run(tmp_path):
            pass
    assert not (tmp_path / ".lock").exists()


def _copy_run(src, dst, lines):
    dst.mkdir()
    (dst / "config.yaml").write_bytes((src / "config.yaml").read_bytes())
    (dst / JOURNAL).write_bytes(lines)
    (dst / "shots").mkdir()
    return dst


def test_torn_plan_is_refused_not_resumed_as_empty(run, tmp_path):
    start, plan = (run / JOURNAL).read_bytes().split(b"\n")[:2]
    for name, tail in (("half", plan[: len(plan) // 2]), ("no-newline", plan), ("none", b"")):
        d = _copy_run(run, tmp_path / name, start + b"\n" + tail)
        r = run_btfrig("resume", d, "--quiet")
        assert r.returncode == 1, r.stderr
        lines = [x for x in r.stderr.splitlines() if "error:" in x]
        assert len(lines) == 1 and "plan" in lines[0] and "measure again" in lines[0], r.stderr
        assert "Traceback" not in r.stderr
        assert not any(x["type"] == "resume" for x in read_journal(d))
        st = run_btfrig("status", d)
        assert st.returncode == 0 and "cannot resume" in st.stdout and "no plan record" in st.stdout


def test_plan_record_not_matching_the_start_is_refused(run, tmp_path):
    recs = (run / JOURNAL).read_bytes().split(b"\n")
    plan = json.loads(recs[1])
    plan["shots"] = plan["shots"][:3]
    d = _copy_run(run, tmp_path / "d", recs[0] + b"\n" + json.dumps(plan).encode() + b"\n")
    with pytest.raises(RunError, match="plan_sha256"):
        read_run(d, verify=False).check_plan()


def test_old_runs_without_plan_sha256_still_resume(run, tmp_path):
    lines = (run / JOURNAL).read_bytes().split(b"\n")
    start = json.loads(lines[0])
    del start["plan_sha256"], start["plan_shots"]
    d = tmp_path / "old"
    subprocess.run(["cp", "-a", str(run), str(d)], check=True)
    (d / JOURNAL).write_bytes(b"\n".join([json.dumps(start, separators=(",", ":")).encode()] + lines[1:]))
    read_run(d).check_plan()
    r = run_btfrig("resume", d, "--quiet")
    assert r.returncode == 0 and "nothing to resume" in r.stderr


# -- records that cannot be trusted ------------------------------------------------------------
def _synthetic(tmp_path, file_name, payload=b"frame"):
    w = RunWriter.create(tmp_path / "r", config_text="{}\n")
    w.append("start", sampling={"name": "t", "view_dirs": [[0, 0, 1]], "light_dirs": [[0, 0, 1]]})
    w.append("plan", shots=[{"shot": 0, "role": "sample"}])
    w.append("shot", shot=0, bracket_index=0, role="sample", file=file_name,
             sha256=hashlib.sha256(payload).hexdigest())
    w.close()
    return tmp_path / "r"


@pytest.mark.parametrize("where", ["parent", "absolute", "symlink"])
def test_a_file_outside_the_run_is_refused(tmp_path, where):
    outside = tmp_path / "outside.dng"
    outside.write_bytes(b"frame")
    name = {"parent": "../outside.dng", "absolute": str(outside), "symlink": "shots/link.dng"}[where]
    d = _synthetic(tmp_path, name)
    if where == "symlink":
        os.symlink(outside, d / "shots" / "link.dng")
    with pytest.raises(RunFormatError, match=r"line 3: shot record .*outside the run directory"):
        read_run(d)


def test_a_file_inside_the_run_is_verified(tmp_path):
    d = _synthetic(tmp_path, "shots/000000_b0.dng")
    (d / "shots" / "000000_b0.dng").write_bytes(b"frame")
    assert read_run(d).status().done == 1


@pytest.mark.parametrize("drop", ["shot", "file"])
def test_a_record_without_a_required_key_names_the_line(tmp_path, drop):
    d = _synthetic(tmp_path, "shots/000000_b0.dng")
    lines = (d / JOURNAL).read_text().splitlines()
    rec = json.loads(lines[2])
    del rec[drop]
    lines[2] = json.dumps(rec)
    (d / JOURNAL).write_text("\n".join(lines + ['{"type":"stop","seq":9,"exit_status":"paused"}']) + "\n")
    with pytest.raises(RunFormatError, match=f"line 3: shot record .*no '{drop}'"):
        read_run(d)
    r = run_btfrig("status", d)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "line 3" in r.stderr


def test_two_resumes_of_one_run_one_is_refused(tmp_path):
    import time

    from acq_testing import btfrig_cmd

    out = tmp_path / "run"
    cfg = tiny_config(tmp_path, acquisition={"calibration": {"geocal_poses": 0}},
                      faults=[{"device": "camera", "kind": "capture_error", "at": 10, "count": 3}])
    r = run_btfrig("measure", cfg, "--sampling", five_csv(tmp_path), "--out", out, "--quiet")
    assert r.returncode == 3, r.stderr  # paused
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    first = subprocess.Popen(btfrig_cmd("resume", out, "--quiet", "--time-scale", "20"), cwd=ROOT, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while (out / ".lock").read_text().strip() != str(first.pid):  # the first holds the run
            assert time.monotonic() < deadline and first.poll() is None
            time.sleep(0.05)
        second = run_btfrig("resume", out, "--quiet")
        assert second.returncode == 1 and f"(pid {first.pid})" in second.stderr, second.stderr
    finally:
        _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    recs = read_journal(out)
    assert sum(x["type"] == "resume" for x in recs) == 1
    assert [x["seq"] for x in recs] == list(range(len(recs)))
    assert read_run(out).status().exit_status == "success"
