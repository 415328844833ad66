"""``btfrig measure --postprocess``: the stream on the simulated rig, killed with SIGKILL and resumed.

The stack the stream installs must equal one postprocessed after the run (every array, bit for
bit), a SIGKILL of the measuring process must take the follower and its workers with it, and
``btfrig resume`` must finish both the measurement and the stream.
"""

import io
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from acq_testing import ROOT, btfrig_cmd, run_btfrig
from btfrig.runformat import read_run

ARRAYS = ("normtex", "valid", "shot_ok", "view_dir", "light_dir")


def _config(tmp_path) -> Path:
    """sim-rig.yaml on the planar stand-in, 3 directions (9 sample shots), fixed exposure, 32^2 texels."""
    cfg = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    (tmp_path / "s.csv").write_text("theta_deg,phi_deg\n0,0\n45,120\n30,240\n")
    cfg["sim"] = {"renderer": "planar", "time_scale": 10000.0}
    cfg["acquisition"] = {"sampling": str(tmp_path / "s.csv"), "calibration": {"geocal_poses": 0},
                          "exposure": {"policy": "fixed", "exposure_s": 0.01}, "pose_check": {"enabled": False}}
    cfg["postprocess"] = {"resolution": 32}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (read from /proc)."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.update(kids)
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _assert_equal_stacks(a_path, b_path):
    from btfrig.stackformat import open_stack

    a, b = open_stack(a_path), open_stack(b_path)
    for name in ARRAYS:
        x, y = np.asarray(a._arr(name)[...]), np.asarray(b._arr(name)[...])
        assert x.dtype == y.dtype and np.array_equal(x, y), name


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_stream_killed_and_resumed_equals_postprocess_after_the_run(tmp_path):
    from btfrig.postprocess.pipeline import postprocess_run

    cfg, run = _config(tmp_path), tmp_path / "run"
    err = open(tmp_path / "stderr.txt", "w")
    proc = subprocess.Popen(btfrig_cmd("measure", cfg, "--out", run, "--postprocess", "--compress", "pvpca",
                                       "--quiet"), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    done = run / ".stream" / "done.jsonl"
    journal = run / "journal.jsonl"
    deadline = time.monotonic() + 150

    def sample_frames() -> int:
        lines = journal.read_bytes().splitlines() if journal.exists() else []
        return sum(b'"type":"shot"' in ln and b'"role":"sample"' in ln for ln in lines)

    # Mid-stream: stop the rig after 3 of its 9 sample frames, so that the stream can do those 3 and no
    # more; kill once it has done one.
    while proc.poll() is None and sample_frames() < 3:
        assert time.monotonic() < deadline, "the rig never took 3 sample frames"
        time.sleep(0.02)
    assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()[-2000:]
    os.kill(proc.pid, signal.SIGSTOP)
    while not (done.exists() and done.read_bytes().count(b"\n") >= 1):
        assert time.monotonic() < deadline, "the stream never postprocessed a shot"
        time.sleep(0.02)
    below = _descendants(proc.pid)
    assert below, "no follower process"
    # a simulated rig: the follower and its workers share the cores with the simulator's renders at the
    # measurement's priority, not under SCHED_IDLE (stream.worker_policy)
    nice = os.getpriority(os.PRIO_PROCESS, proc.pid)
    assert [(os.sched_getscheduler(p), os.getpriority(os.PRIO_PROCESS, p)) for p in below] == \
        [(os.SCHED_OTHER, nice)] * len(below)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    err.close()
    t_kill = time.monotonic()
    while any(_alive(p) for p in below):  # the follower and its workers die with the run
        assert time.monotonic() - t_kill < 10, f"still alive after the run's SIGKILL: {below}"
        time.sleep(0.1)
    assert not (run / "normtextures.zarr").exists()
    n_done = done.read_bytes().count(b"\n")
    assert 1 <= n_done < 9

    r = run_btfrig("resume", run, "--quiet", timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    st = read_run(run)
    assert st.status().exit_status == "success" and st.status().done == st.status().total
    assert not (run / ".stream").exists() and (run / "sample.btfz").is_file()
    summary = json.loads((run / "postprocess.json").read_text())
    assert summary["stream"] is True and summary["counts"]["ok"] == 9, summary["flags"]
    # the calibration shots were planned (and taken) before the first sample shot
    roles = [s["role"] for s in st.plan]
    assert roles.index("sample") > max(i for i, r_ in enumerate(roles) if r_ != "sample")

    # as `btfrig postprocess RUN` does it: with the rig's pose prior (the stream's), which now also gives
    # every shot's light direction from the lamp (btfrig.postprocess.registration.corrected_directions)
    from btfrig.rig.kinematics import PosePrior

    s = postprocess_run(run, out=tmp_path / "after.zarr", progress_stream=io.StringIO(),
                        pose_prior_for=PosePrior.from_config)
    assert s["counts"] == summary["counts"]
    _assert_equal_stacks(run / "normtextures.zarr", tmp_path / "after.zarr")

    r = run_btfrig("resume", run, "--quiet")  # nothing left: neither frames nor stream
    assert r.returncode == 0 and "nothing to resume" in r.stderr


def test_compress_needs_postprocess_and_a_known_method(tmp_path):
    cfg = _config(tmp_path)
    r = run_btfrig("measure", cfg, "--out", tmp_path / "r", "--compress", "pvpca")
    assert r.returncode == 1 and "need --postprocess" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_btfrig("measure", cfg, "--out", tmp_path / "r", "--postprocess", "--compress", "nope")
    assert r.returncode == 1 and "unknown method 'nope'" in r.stderr
    assert not (tmp_path / "r").exists()


def test_calibration_first_plan_orders_groups(tmp_path):
    from btfrig.acquisition.plan import prepare_plan
    from btfrig.config import load_config

    cfg = load_config(_config(tmp_path))
    default = [s["role"] for s in prepare_plan(cfg)["shots"]]
    first = [s["role"] for s in prepare_plan(cfg, calibration_first=True)["shots"]]
    assert sorted(default) == sorted(first)
    assert default[0] == "sample" and default[-1] == "dark"  # unchanged without the flag
    n_cal = sum(r != "sample" for r in first)
    assert set(first[:n_cal]) == {"white", "chart", "dark"} and set(first[n_cal:]) == {"sample"}


def test_a_worker_refuses_a_shot_with_nan_texels(tmp_path, monkeypatch):
    """The stream's workers store a shot through ``write_shot_chunks`` (as postprocess does): a NaN texel
    is refused and nothing of the shot is written (a direct assignment wrote it into the stack)."""
    from types import SimpleNamespace

    import btfrig.postprocess.pipeline as pp
    from btfrig.pipeline import stream
    from btfrig.stackformat import create_stack, open_stack

    dirs = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    part = tmp_path / "partial.zarr"
    create_stack(part, nominal_view_dir=dirs, nominal_light_dir=dirs, resolution=4, pixels_per_mm=0.1)
    tex = np.full((4, 4, 3), 0.5, np.float32)
    tex[1, 2, 0] = np.nan

    def fake(shot, cal, *, resolution, **_):
        return tex, np.ones((4, 4), bool), dirs[0], dirs[1], True, {}

    monkeypatch.setattr(pp, "process_sample_shot", fake)
    monkeypatch.setattr(stream, "_load_calibration", lambda path, token: SimpleNamespace(settings={"resolution": 4}))
    monkeypatch.setitem(stream._W, "partial", str(part))
    with pytest.raises(ValueError, match="NaN/Inf"):
        stream._work({"view_index": 1, "light_index": 0}, "cal.pkl", "t")
    st = open_stack(part, require_complete=False)
    assert not np.asarray(st.valid[1, 0]).any() and not np.isnan(np.asarray(st.normtex[1, 0], float)).any()
    tex[1, 2, 0] = 0.25
    assert stream._work({"view_index": 1, "light_index": 0}, "cal.pkl", "t")[:2] == (1, 0)
    assert np.asarray(open_stack(part, require_complete=False).valid[1, 0]).all()


_POLICY_PROBE = r"""
import os, threading, time, json
import numpy as np  # starts OpenBLAS's threads unless OPENBLAS_NUM_THREADS=1
stop = threading.Event()
t = threading.Thread(target=stop.wait, daemon=True); t.start()
from btfrig.pipeline.stream import yield_to_rig
how = yield_to_rig()
tids = [int(x) for x in os.listdir("/proc/self/task")]
print(json.dumps({"how": how, "n": len(tids),
                  "idle": [os.sched_getscheduler(tid) == os.SCHED_IDLE for tid in tids]}))
stop.set()
"""


def test_stream_workers_yield_every_thread_to_the_rig():
    """A worker takes only idle cycles: every thread of it (the BLAS pool's and a thread started
    before the call included) is under SCHED_IDLE; with the follower's environment, numpy starts
    no BLAS pool at all."""
    import sys

    from btfrig.pipeline.stream import SINGLE_THREAD_ENV

    def probe(env):
        out = subprocess.run([sys.executable, "-c", _POLICY_PROBE], capture_output=True, text=True, timeout=120,
                             env={**os.environ, **env}, cwd=ROOT, check=True).stdout
        return json.loads(out.strip().splitlines()[-1])

    plain = probe({"OPENBLAS_NUM_THREADS": "2"})
    assert plain["how"] == "idle" and plain["n"] >= 3 and all(plain["idle"])
    single = probe(SINGLE_THREAD_ENV)
    assert all(single["idle"]) and single["n"] == plain["n"] - 1  # no BLAS worker thread
