"""A disk filled by another process mid-run: measure pauses with one line, the journal stays whole,
and resume (after space is freed) completes with the same frames as an uninterrupted run."""

import errno
import json
import os

import pytest

import btfrig.rig.camera
from acq_testing import checksums, tiny_config
from btfrig.cli import main
from btfrig.errors import DiskFullError
from btfrig.runformat import JOURNAL, RunWriter, read_journal, read_run

THREE = "theta_deg,phi_deg\n0,0\n30,0\n45,200\n"
ACQ = {"calibration": {"geocal_poses": 0}}


def _args(tmp, out):
    (tmp / "three.csv").write_text(THREE)
    cfg = tiny_config(tmp, acquisition=ACQ)
    return ["measure", str(cfg), "--sampling", str(tmp / "three.csv"), "--out", str(out), "--quiet"]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("clean")
    assert main(_args(tmp, tmp / "run")) == 0
    return checksums(tmp / "run")


class _Disk:
    """Fills up after ``after`` shot records: journal writes tear (half a line, then ENOSPC) and,
    with ``frames``, frame files cannot be written either."""

    def __init__(self, monkeypatch, *, after, journal, frames):
        self.after, self.journal, self.frames, self.shots, self.full, self.torn = after, journal, frames, 0, False, 0
        real_write, real_atomic = os.write, btfrig.rig.camera.atomic_write

        def write(fd, data):
            if not self._is_journal(fd):
                return real_write(fd, data)
            if self.full and self.journal:
                if self.torn == 0:
                    self.torn += 1
                    return real_write(fd, bytes(data[: len(data) // 2]))
                raise OSError(errno.ENOSPC, "No space left on device")
            if b'"type":"shot"' in bytes(data):
                self.shots += 1
                self.full = self.shots >= self.after
            return real_write(fd, data)

        def atomic(path, mode="wb"):
            if self.frames and self.full:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_atomic(path, mode)

        monkeypatch.setattr(os, "write", write)
        monkeypatch.setattr(btfrig.rig.camera, "atomic_write", atomic)

    @staticmethod
    def _is_journal(fd):
        try:
            return os.readlink(f"/proc/self/fd/{fd}").endswith(JOURNAL)
        except OSError:
            return False


@pytest.mark.parametrize("journal,frames", [(True, False), (False, True), (True, True)],
                         ids=["journal", "frames", "both"])
def test_full_disk_pauses_then_resume_completes(tmp_path, capsys, monkeypatch, clean, journal, frames):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        disk = _Disk(m, after=5, journal=journal, frames=frames)
        rc = main(_args(tmp_path, out))
    err = capsys.readouterr().err
    assert disk.full and disk.torn == int(journal)
    assert rc == 3, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("btfrig: paused: ") and "no space left" in err and f"btfrig resume {out}" in err
    data = (out / JOURNAL).read_bytes()
    assert data.endswith(b"\n")  # a half-written line was cut off
    recs = [json.loads(x) for x in data.splitlines()]
    assert sum(r["type"] == "shot" for r in recs) == 5
    assert read_run(out).status().missing
    assert main(["resume", str(out), "--quiet"]) == 0  # space freed
    st = read_run(out).status()
    assert st.exit_status == "success" and not st.missing
    assert checksums(out) == clean


def test_full_disk_while_writing_the_plan_leaves_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    real = RunWriter.append

    def append(self, type, **fields):
        if type == "plan":
            raise DiskFullError(f"{self.run_dir / JOURNAL}: no space left on device")
        return real(self, type, **fields)

    monkeypatch.setattr(RunWriter, "append", append)
    assert main(_args(tmp_path, out)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "writing the plan" in err[0] and "measure again" in err[0]
    assert not out.exists()


def test_journal_append_on_a_full_disk_keeps_the_journal_whole(tmp_path, monkeypatch):
    w = RunWriter.create(tmp_path / "r", config_text="{}\n")
    w.append("start")
    before = (tmp_path / "r" / JOURNAL).read_bytes()
    real = os.write
    monkeypatch.setattr(os, "write", lambda fd, data: real(fd, bytes(data[:7])) if len(data) > 7 else
                        (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    with pytest.raises(DiskFullError, match="journal.jsonl: no space left"):
        w.append("plan", shots=[])
    monkeypatch.undo()
    assert (tmp_path / "r" / JOURNAL).read_bytes() == before
    w.append("stop", exit_status="paused")
    w.close()
    assert [r["type"] for r in read_journal(tmp_path / "r")] == ["start", "stop"]


def test_debug_log_on_a_full_disk_warns_once(tmp_path, capsys):
    import logging

    from btfrig.acquisition.cli import _close_debug_log, _debug_log

    class FullStream:
        def write(self, s):
            raise OSError(errno.ENOSPC, "No space left on device")

        def flush(self):
            raise OSError(errno.ENOSPC, "No space left on device")

        def close(self):
            pass

    h = _debug_log(tmp_path)
    h.stream.close()
    h.stream = FullStream()
    for i in range(200):
        logging.getLogger("btfrig.rig.test").debug("traffic %d", i)
    _close_debug_log(h)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "debug.log" in err[0] and "no longer logged" in err[0]


def test_full_disk_while_creating_the_run_leaves_nothing(tmp_path, monkeypatch):
    import btfrig.runformat

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(btfrig.runformat, "atomic_write_bytes", full)
    with pytest.raises(DiskFullError, match="creating the run"):
        RunWriter.create(tmp_path / "r", config_text="{}\n")
    assert not (tmp_path / "r").exists()
