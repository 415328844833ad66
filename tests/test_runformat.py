"""Tests for btfrig.runformat: journal writing, crash tolerance, verification, status."""

import json

import numpy as np
import pytest

from btfrig.runformat import (
    JOURNAL,
    RunFormatError,
    RunWriter,
    frame_name,
    read_journal,
    read_run,
    software_versions,
)


def _new_run(tmp_path, n_shots=3, n_brackets=1):
    w = RunWriter.create(tmp_path / "run", config_text="acquisition: {}\n")
    views = np.eye(3)[:2]
    w.append("start", run_id="r1", config_fingerprint="abc", software=software_versions(),
             sampling={"name": "test", "view_dirs": views, "light_dirs": views})
    w.append("plan", shots=[{"shot": i, "role": "sample", "view_index": i % 2, "light_index": 0}
                            for i in range(n_shots)])
    w.append("exposure", exposures=[{"exposure_s": 0.01 * (b + 1), "gain": 1.0} for b in range(n_brackets)])
    return w


def _capture(w, shot, b=0, payload=None):
    name = frame_name(shot, b)
    tmp = w.temp_path(name)
    tmp.write_bytes(payload or f"frame {shot} {b}".encode())
    sha = w.commit_frame(tmp, name)
    return w.append("shot", shot=shot, bracket_index=b, role="sample", file=name, sha256=sha)


def test_roundtrip_and_status(tmp_path):
    w = _new_run(tmp_path, n_shots=3, n_brackets=2)
    for s in range(2):
        for b in range(2):
            _capture(w, s, b)
    w.append("stop", exit_status="paused")
    w.close()
    run = read_run(tmp_path / "run")
    st = run.status()
    assert (st.done, st.total) == (4, 6)
    assert st.missing == [(2, 0), (2, 1)]
    assert st.exit_status == "paused"
    shots = run.shots()
    assert [(r["shot"], r["bracket_index"]) for r in shots] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(r["path"].startswith(str(run.path)) for r in shots)
    assert run.sampling.view_dirs.shape == (2, 3)
    assert run.config_data == {"acquisition": {}}
    seqs = [r["seq"] for r in read_journal(tmp_path / "run")]
    assert seqs == list(range(len(seqs)))
    assert not list((tmp_path / "run" / "shots").glob(".*"))  # no temporaries left


def test_never_overwrite(tmp_path):
    (tmp_path / "run").mkdir()
    with pytest.raises(RunFormatError, match="never overwritten"):
        RunWriter.create(tmp_path / "run", config_text="")


def test_truncated_last_line_tolerated_and_repaired(tmp_path):
    w = _new_run(tmp_path)
    _capture(w, 0)
    w.close()
    path = tmp_path / "run" / JOURNAL
    good = path.read_bytes()
    path.write_bytes(good + b'{"type": "shot", "seq": 4, "sh')
    run = read_run(tmp_path / "run")
    assert run.status().done == 1
    w2 = RunWriter.reopen(tmp_path / "run")
    assert path.read_bytes() == good
    assert w2.next_seq == 4
    _capture(w2, 1)
    w2.close()
    assert read_run(tmp_path / "run").status().done == 2


def test_last_line_without_newline_is_dropped(tmp_path):
    w = _new_run(tmp_path)
    w.close()
    path = tmp_path / "run" / JOURNAL
    path.write_bytes(path.read_bytes() + json.dumps({"type": "stop", "seq": 3, "time": 0.0,
                                                     "exit_status": "success"}).encode())
    assert [r["type"] for r in read_journal(tmp_path / "run")] == ["start", "plan", "exposure"]


def test_corrupt_middle_line_is_an_error(tmp_path):
    w = _new_run(tmp_path)
    w.close()
    path = tmp_path / "run" / JOURNAL
    lines = path.read_bytes().split(b"\n")
    lines[1] = b"garbage"
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(RunFormatError, match="line 2"):
        read_journal(tmp_path / "run")


def test_bad_checksum_or_missing_file_is_not_verified(tmp_path):
    w = _new_run(tmp_path, n_shots=3)
    for s in range(3):
        _capture(w, s)
    w.close()
    (tmp_path / "run" / frame_name(0, 0)).write_bytes(b"tampered")
    (tmp_path / "run" / frame_name(1, 0)).unlink()
    run = read_run(tmp_path / "run")
    assert run.status().missing == [(0, 0), (1, 0)]
    assert [r["shot"] for r in run.shots()] == [2]
    assert len(read_run(tmp_path / "run", verify=False).shots()) == 2
    # a re-capture after resume makes the key verified again; the last good record wins
    w2 = RunWriter.reopen(tmp_path / "run")
    _capture(w2, 0, payload=b"again")
    w2.close()
    run = read_run(tmp_path / "run")
    assert run.status().missing == [(1, 0)]
    assert len(run.shots()) == 2


def test_unknown_record_type_refused(tmp_path):
    w = _new_run(tmp_path)
    with pytest.raises(ValueError, match="unknown journal record type"):
        w.append("bogus")
    w.close()


def test_not_a_run(tmp_path):
    with pytest.raises(RunFormatError, match="no journal"):
        read_run(tmp_path)


def test_the_writer_subscribes_to_journal_documents_only(tmp_path):
    with RunWriter.create(tmp_path / "run", config_text="{}\n") as w:
        w.record("start", {"run_id": "t", "sampling": {"name": "t", "view_dirs": [], "light_dirs": []}})
        w.record("progress", {"frames_done": 0, "frames_total": 1, "frames_this_run": 0, "elapsed_s": 0.0,
                              "final": False})
        w.record("stop", {"exit_status": "success"})
    recs = read_journal(tmp_path / "run")
    assert [(r["type"], r["seq"]) for r in recs] == [("start", 0), ("stop", 1)]
    assert recs[0]["run_id"] == "t" and recs[1]["exit_status"] == "success"


def test_journal_progress_reads_only_what_was_appended_and_counts_like_the_run(tmp_path, monkeypatch):
    from btfrig import runformat
    from btfrig.runformat import JournalProgress

    w = _new_run(tmp_path, n_shots=4, n_brackets=2)
    prog = JournalProgress(tmp_path / "run")
    parsed = []
    real_loads = json.loads
    monkeypatch.setattr(runformat.json, "loads", lambda b, *a, **k: parsed.append(b) or real_loads(b, *a, **k))

    def both():
        st = read_run(tmp_path / "run", verify=False).status()
        n_before = len(parsed)
        got = prog.poll()
        return got, (st.done, st.total), len(parsed) - n_before

    assert both()[:2] == ((0, 8), (0, 8))
    _capture(w, 0, 0)
    _capture(w, 0, 1)
    got, want, n_parsed = both()
    assert got == want == (2, 8) and n_parsed == 2  # the two new lines only, not the whole journal
    w.append("fault", device="rig", kind="pose", message="bad pose", superseded=[[0, 1]])
    _capture(w, 1, 0)
    assert both()[:2] == ((2, 8), (2, 8))
    _capture(w, 0, 1)  # the retake
    w.close()
    with open(tmp_path / "run" / JOURNAL, "ab") as fh:
        fh.write(b'{"type": "shot", "shot": 2')  # a line still being written: not counted yet
    got, want, _ = both()
    assert got == want == (3, 8)
