"""Tests for btfrig.acquisition.engine: state machine, cleanup, overlap, signals.

The unit tests drive the engine with a recording stand-in station and camera (test doubles,
named as such); the signal tests run a real simulated measurement in a subprocess.
"""

import os
import signal
import subprocess
import threading
import time

import pytest

from acq_testing import ROOT, btfrig_cmd, five_csv, run_btfrig, tiny_config
from btfrig.acquisition.engine import Engine, RigHandles
from btfrig.acquisition.plan import plan_steps
from btfrig.config import Config
from btfrig.rig.device import DeviceFault, Status
from btfrig.runformat import RunWriter, read_journal, read_run
from btfrig.sim.dng import dng_bytes

import numpy as np

ACQ = Config.from_dict({"acquisition": {}}).section("acquisition")


class StandInStation:
    """Test double of btfrig.rig.station.Station that records calls."""

    def __init__(self, log, *, fail_move_at=None):
        self.log, self.lamp, self.n_moves, self.fail_move_at = log, None, 0, fail_move_at

    def move(self, positions):
        self.n_moves += 1
        self.log.append(("move", dict(positions)))
        if self.fail_move_at == self.n_moves:
            return Status.failed("tilt", DeviceFault("tilt", "hardware error: overload"))
        return Status.finished("station", dict(positions))

    def lamp_on(self):
        self.log.append(("lamp_on",))
        return Status.finished("lamp", True)

    def lamp_off(self):
        self.log.append(("lamp_off",))

    def torque(self, on):
        self.log.append(("torque", on))

    def stop_all(self):
        self.log.append(("stop_all",))


class StandInCamera:
    """Test double of a Camera: writes a tiny DNG after ``delay`` s in a thread."""

    name = "camera"

    def __init__(self, log, delay=0.05):
        self.log, self.delay = log, delay

    def capture(self, exposure_s, gain, dest_path):
        self.log.append(("capture", dest_path.name))

        def work(status):
            time.sleep(self.delay)
            dest_path.write_bytes(dng_bytes(np.full((8, 8), 300, np.uint16), black_level=256, white_level=4095))
            self.log.append(("download_done", dest_path.name))
            return {}

        return Status.run_in_thread("camera", work, timeout=5)


def _shots(n):
    return [{"shot": i, "role": "sample", "target": "sample", "lamp": True, "view_index": 0, "light_index": i,
             "view_dir": [0, 0, 1], "light_dir": [0, 0, 1], "positions": {"a": float(i)}} for i in range(n)]


_WRITERS = []


@pytest.fixture(autouse=True)
def _close_writers():
    yield
    while _WRITERS:
        _WRITERS.pop().close()


def _engine(tmp_path, log, *, acq=ACQ, **kw):
    w = RunWriter.create(tmp_path / "run", config_text="{}\n")
    _WRITERS.append(w)
    w.append("start", run_id="t", config_fingerprint="x", sampling={"name": "t", "view_dirs": [], "light_dirs": []})
    shots = _shots(3)
    w.append("plan", shots=shots)
    w.append("exposure", exposures=[{"exposure_s": 0.001, "gain": 1.0}])
    rig = RigHandles(StandInStation(log, **kw), StandInCamera(log), lambda t: log.append(("target", t)))
    eng = Engine(w, shots, [{"exposure_s": 0.001, "gain": 1.0}], rig, acq, total_frames=3)
    eng.subscribe(w.record)  # the journal subscribes to the engine's documents
    return eng, shots, w


def test_success_cleans_up_and_overlaps_download_with_next_move(tmp_path):
    log = []
    eng, shots, w = _engine(tmp_path, log)
    assert eng.run(plan_steps(shots, 1, settle_s=0.0)) == "success"
    assert eng.state == "idle" and eng.exit_code() == 0
    kinds = [e[0] for e in log]
    # the move to shot 1 is issued before shot 0's download has finished
    assert kinds.index("move", kinds.index("capture")) < kinds.index("download_done")
    assert log[-1] == ("lamp_off",) and ("torque", False) not in log
    recs = read_journal(tmp_path / "run")
    assert [r["type"] for r in recs][-4:] == ["shot", "shot", "shot", "stop"]
    assert recs[-1]["exit_status"] == "success"
    assert read_run(tmp_path / "run").status().done == 3


def test_subscribers_get_every_document_and_the_progress_line_prints_once_at_the_end(tmp_path, capsys):
    from btfrig.acquisition.engine import ProgressPrinter

    log, docs = [], []
    eng, shots, w = _engine(tmp_path, log)
    eng.subscribe(lambda name, doc: docs.append((name, dict(doc))))
    eng.subscribe(ProgressPrinter(every_s=3600.0))
    assert eng.run(plan_steps(shots, 1, settle_s=0.0)) == "success"
    journaled = [(r["type"], r.get("shot")) for r in read_journal(tmp_path / "run")[3:]]
    assert [(n, d.get("shot")) for n, d in docs if n != "progress"] == journaled  # the same records, in order
    progress = [d for n, d in docs if n == "progress"]
    assert progress[-1] == {**progress[-1], "frames_done": 3, "frames_total": 3, "frames_this_run": 3, "final": True}
    assert not any(d["final"] for d in progress[:-1])
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1].startswith("btfrig: 3/3 frames (100.0%), ") and lines[-1].endswith("ETA 00:00:00")
    assert len(lines) == 2  # throttled: the first report and the final one


def test_device_fault_pauses_with_cleanup_and_torque_policy(tmp_path):
    log = []
    eng, shots, w = _engine(tmp_path, log, acq={**ACQ, "torque_off_at_end": True}, fail_move_at=2)
    assert eng.run(plan_steps(shots, 1, settle_s=0.0)) == "paused"
    assert eng.exit_code() == 3 and "overload" in eng.message
    assert ("stop_all",) in log and ("lamp_off",) in log and ("torque", False) in log
    recs = read_journal(tmp_path / "run")
    types = [r["type"] for r in recs]
    assert types[-3:] == ["fault", "pause", "stop"] or types[-4:-1] == ["fault", "shot", "pause"]
    assert recs[-1]["exit_status"] == "paused"
    # shot 0 was exposed before the failing move: its download was still journaled
    assert read_run(tmp_path / "run").is_verified(0, 0)


def test_unexpected_exception_is_an_error_exit_with_stop_record(tmp_path):
    log = []
    eng, shots, w = _engine(tmp_path, log)

    def steps():
        yield from list(plan_steps(shots, 1, settle_s=0.0))[:3]
        raise RuntimeError("planner bug")

    assert eng.run(steps()) == "error"
    assert "planner bug" in eng.message and ("lamp_off",) in log
    assert read_journal(tmp_path / "run")[-1]["exit_status"] == "error"


def test_sigint_in_process_aborts_and_cleans_up(tmp_path):
    log = []
    eng, shots, w = _engine(tmp_path, log)
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when pytest runs as a background job
    threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT)).start()

    def slow_steps():
        for s in plan_steps(shots, 1, settle_s=0.0):
            time.sleep(0.15)
            yield s

    assert eng.run(slow_steps()) == "aborted"
    assert eng.exit_code() == 130 and ("stop_all",) in log and ("lamp_off",) in log
    assert read_journal(tmp_path / "run")[-1]["signal"] == "SIGINT"
    assert signal.getsignal(signal.SIGINT) is before  # handlers restored


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_to_a_simulated_measurement(tmp_path, sig, code):
    cfg, csv, out = tiny_config(tmp_path), five_csv(tmp_path), tmp_path / "run"
    proc = subprocess.Popen(btfrig_cmd("measure", cfg, "--sampling", csv, "--out", out, "--quiet"), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "journal.jsonl").exists() or b'"type":"shot"' not in (out / "journal.jsonl").read_bytes():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    recs = read_journal(out)
    assert recs[-1]["type"] == "stop" and recs[-1]["exit_status"] == "aborted"
    assert recs[-1]["signal"] == signal.Signals(sig).name
    r = run_btfrig("resume", out, "--quiet")
    assert r.returncode == 0, r.stderr
    assert read_run(out).status().exit_status == "success"


def test_fault_kind_is_the_class_kind_not_the_class_name():
    from btfrig.acquisition.engine import _fault_kind
    from btfrig.rig.camera import CaptureFailed, DiskFull
    from btfrig.rig.device import DeviceError, DeviceTimeout

    class Jammed(DeviceError):
        kind = "limit"

    class DeviceTimeoutLookalike(DeviceError):  # a class name alone decides nothing
        pass

    assert _fault_kind(Jammed("rail", "end stop")) == "limit"
    assert _fault_kind(DiskFull("camera", "no space")) == "disk_full"
    assert _fault_kind(CaptureFailed("camera", "no frame")) == "capture_failed"
    assert _fault_kind(DeviceTimeout("tilt", "late")) == "timeout"
    assert _fault_kind(DeviceTimeoutLookalike("tilt", "odd")) == "device_error"
    assert _fault_kind(DeviceError("tilt", "odd")) == "device_error"
    assert _fault_kind(OSError("not a device error")) == "device_error"
