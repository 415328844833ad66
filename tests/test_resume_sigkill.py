"""Crash safety for real: SIGKILL a simulated measurement at many seeded random points, resume
each time, and compare with an uninterrupted run of the same seed - with the planar stand-in
and with the Mitsuba camera (whose DNGs are bit-identical between runs of one seed)."""

import hashlib
import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import yaml

from acq_testing import ROOT, btfrig_cmd, checksums, five_csv, run_btfrig, tiny_config
from btfrig.runformat import JOURNAL, read_journal, read_run

N_KILLS = 8
#: Fewer for the Mitsuba camera: every resumed process loads the scenes again (~5 s here).
N_KILLS_MITSUBA = 3


def _journal_lines(run_dir):
    p = run_dir / JOURNAL
    return p.read_bytes().count(b"\n") if p.exists() else 0


def _file_hashes(run_dir) -> dict:
    """File name -> sha256 of every frame file under ``shots/`` (the bytes, not the journal)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((run_dir / "shots").iterdir())}


def _mitsuba_config(tmp_path):
    """The tiny rig (64 x 48 camera) with the Mitsuba camera: corduroy relief, 2 spp, no geocal."""
    cfg = tiny_config(tmp_path, realistic_error=True)
    d = yaml.safe_load(cfg.read_text())
    d["sim"].update(renderer="mitsuba", material="corduroy", render={"spp": 2})
    d["acquisition"]["calibration"]["geocal_poses"] = 0
    cfg.write_text(yaml.safe_dump(d, sort_keys=False))
    return cfg


def _kill_and_resume(tmp_path, cfg, csv, n_kills: int) -> tuple:
    """Run ``measure`` (seed 5) killed with SIGKILL ``n_kills`` times at seeded random points,
    resuming each time, then to the end; return (run dir, kills)."""
    run = tmp_path / "killed"
    rng = np.random.default_rng(20261214)
    kills, finished, args = 0, False, ["measure", cfg, "--sampling", csv, "--out", run, "--seed", 5, "--quiet"]
    errlog = tmp_path / "stderr-0.txt"
    while kills < n_kills:
        before = _journal_lines(run)
        errlog = tmp_path / f"stderr-{kills}.txt"
        with open(errlog, "w") as err:
            proc = subprocess.Popen(btfrig_cmd(*args), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        # kill at a seeded random point: after 0-2 more journal lines than the process's first
        # (start + plan, or resume), plus 0-80 ms, so kills land in the auto-exposure, mid-capture,
        # mid-move and mid-write, and every try makes some progress whatever the machine's speed
        target = before + (2 if before == 0 else 1) + int(rng.integers(0, 3))
        deadline = time.monotonic() + 60
        while _journal_lines(run) < target and proc.poll() is None:
            assert time.monotonic() < deadline, "no progress"
            time.sleep(0.005)
        time.sleep(float(rng.uniform(0.0, 0.08)))
        if proc.poll() is not None:
            assert proc.returncode == 0, errlog.read_text()[-2000:]
            finished = True
            break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        kills += 1
        if kills == 3:  # a crash while writing a journal line leaves a truncated last line
            with open(run / JOURNAL, "ab") as f:
                f.write(b'{"type": "shot", "seq": 99999, "shot": 3, "fi')
        args = ["resume", run, "--quiet"]
    if not finished:
        r = run_btfrig("resume", run, "--quiet", timeout=300)
        assert r.returncode == 0, r.stderr
    assert kills >= n_kills, f"the run finished after only {kills} kills: {errlog.read_text()[-2000:]}"
    return run, kills


def _assert_same_as_reference(run, ref, expect, kills):
    run_rec = read_run(run)
    st = run_rec.status()
    assert st.exit_status == "success" and st.missing == [] and st.done == st.total == len(expect)
    got = checksums(run)
    assert got == expect  # same shot ids, identical files: nothing lost, nothing different
    # no frame journaled twice, and the journal is whole (the truncated line was repaired)
    shot_keys = [(x["shot"], x["bracket_index"]) for x in read_journal(run) if x["type"] == "shot"]
    assert len(shot_keys) == len(set(shot_keys))
    lines = (run / JOURNAL).read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(json.loads(x) for x in lines[:-1])
    assert [x["seq"] for x in read_journal(run)] == list(range(len(lines) - 1))
    # every resumed process journals a resume record (one killed after its stop record finds nothing to do)
    assert sum(x["type"] == "resume" for x in read_journal(run)) >= kills - 1
    assert not list((run / "shots").glob(".*"))  # no stale temporaries
    assert sorted(p.name for p in (run / "shots").iterdir()) == sorted(p.name for p in (ref / "shots").iterdir())
    assert _file_hashes(run) == _file_hashes(ref)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigkill_resume_equals_uninterrupted_run(tmp_path):
    cfg = tiny_config(tmp_path, realistic_error=True)  # seeded per-goal positioning error, noise on
    csv = five_csv(tmp_path)
    ref = tmp_path / "ref"
    r = run_btfrig("measure", cfg, "--sampling", csv, "--out", ref, "--seed", 5, "--quiet")
    assert r.returncode == 0, r.stderr
    expect = checksums(ref)
    assert read_run(ref).status().exit_status == "success"
    run, kills = _kill_and_resume(tmp_path, cfg, csv, N_KILLS)
    _assert_same_as_reference(run, ref, expect, kills)


@pytest.mark.slow
@pytest.mark.mitsuba
@pytest.mark.timeout(400)
def test_mitsuba_runs_of_one_seed_are_bit_identical_killed_or_not(tmp_path):
    """Two uninterrupted Mitsuba-camera runs of one seed write the same DNG bytes, and so does a
    run SIGKILLed and resumed (each process loads the scenes anew: the relief's vertex normals
    must not depend on the load)."""
    cfg, csv = _mitsuba_config(tmp_path), five_csv(tmp_path)
    refs = []
    for name in ("ref", "ref2"):
        r = run_btfrig("measure", cfg, "--sampling", csv, "--out", tmp_path / name, "--seed", 5, "--quiet",
                       timeout=300)
        assert r.returncode == 0, r.stderr
        assert read_run(tmp_path / name).status().exit_status == "success"
        refs.append(tmp_path / name)
    ref = refs[0]
    assert read_run(ref).config_data["sim"]["renderer"] == "mitsuba"
    expect = checksums(ref)
    assert len(expect) > 20 and checksums(refs[1]) == expect
    assert _file_hashes(refs[1]) == _file_hashes(ref)
    run, kills = _kill_and_resume(tmp_path, cfg, csv, N_KILLS_MITSUBA)
    _assert_same_as_reference(run, ref, expect, kills)
