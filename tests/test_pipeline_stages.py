"""Tests for btfrig.pipeline.stages: the demo's child stages, several at once."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from btfrig.pipeline.stages import Stage, StageFailed, run_stages

ROOT = Path(__file__).resolve().parents[1]


def _py(code: str) -> list:
    return [sys.executable, "-c", textwrap.dedent(code)]


def _stamped(path: Path, seconds: float) -> list:
    """A child that writes its start and end times (monotonic clock) to ``path``, sleeping between."""
    return _py(f"""
        import time, pathlib
        t0 = time.monotonic(); time.sleep({seconds}); pathlib.Path({str(path)!r}).write_text(f"{{t0}} {{time.monotonic()}}")
    """)


def _span(path: Path):
    return tuple(map(float, path.read_text().split()))


def test_independent_stages_run_side_by_side_and_a_dependent_one_waits(tmp_path):
    stages = [Stage("a", _stamped(tmp_path / "a", 2.0)), Stage("b", _stamped(tmp_path / "b", 2.0)),
              Stage("c", _stamped(tmp_path / "c", 0.1), needs=("a",))]
    with open(tmp_path / "p.txt", "w") as stream:
        walls = run_stages(stages, logs=tmp_path / "logs", stream=stream, parallel=2, tick_s=0.1)
    a, b, c = _span(tmp_path / "a"), _span(tmp_path / "b"), _span(tmp_path / "c")
    assert b[0] < a[1] and a[0] < b[1]  # a and b overlapped
    assert c[0] >= a[1]  # c began only once a had ended
    assert set(walls) == {"a", "b", "c"} and all(w > 0 for w in walls.values())
    said = (tmp_path / "p.txt").read_text()
    assert all(f"[{n}] done" in said for n in "abc"), said
    # one at a time: no overlap
    stages = [Stage("a", _stamped(tmp_path / "a", 0.5)), Stage("b", _stamped(tmp_path / "b", 0.5))]
    with open(tmp_path / "q.txt", "w") as stream:
        run_stages(stages, logs=tmp_path / "logs1", stream=stream, parallel=1, tick_s=0.1)
    assert _span(tmp_path / "b")[0] >= _span(tmp_path / "a")[1]


def test_each_stage_gets_its_own_cpu_seconds_with_its_children(tmp_path):
    busy = _py("""
        import subprocess, sys
        subprocess.run([sys.executable, "-c", "import time\\nt = time.process_time()\\nwhile time.process_time() - t < 1.5: pass"])
    """)
    cpu = {}
    with open(tmp_path / "p.txt", "w") as stream:
        run_stages([Stage("busy", busy), Stage("idle", _py("import time; time.sleep(1.5)"))],
                   logs=tmp_path / "logs", stream=stream, parallel=2, cpu_s=cpu, tick_s=0.1)
    assert cpu["busy"] > 1.4 and cpu["idle"] < 0.5, cpu  # the grandchild's loop is the busy stage's
    assert "(CPU 2 s = " in (tmp_path / "p.txt").read_text() or "(CPU 1 s = " in (tmp_path / "p.txt").read_text()


def test_a_failing_stage_stops_the_one_beside_it_and_is_named(tmp_path):
    sleeper = _py(f"""
        import pathlib, signal, sys, time
        def bye(signum, frame):
            pathlib.Path({str(tmp_path / "stopped")!r}).write_text(str(signum)); sys.exit(1)
        signal.signal(signal.SIGTERM, bye)
        pathlib.Path({str(tmp_path / "ready")!r}).write_text("1")
        time.sleep(60)
    """)
    fail = _py(f"""
        import pathlib, sys, time
        while not pathlib.Path({str(tmp_path / "ready")!r}).exists(): time.sleep(0.05)
        print("export: factors overflow"); sys.exit(3)
    """)
    t = time.monotonic()
    with open(tmp_path / "p.txt", "w") as stream, pytest.raises(StageFailed) as exc:
        run_stages([Stage("render", sleeper), Stage("export", fail), Stage("view", _py("pass"))],
                   logs=tmp_path / "logs", stream=stream, parallel=2, tick_s=0.1)
    assert time.monotonic() - t < 30
    assert str(exc.value).startswith("stage export failed (exit 3): export: factors overflow; log: ")
    assert (tmp_path / "stopped").read_text() == str(int(signal.SIGTERM))  # the sibling was stopped, not left
    assert not (tmp_path / "logs" / "view.log").exists()  # nothing new started after the failure


def test_a_need_that_does_not_run_before_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"stage a needs \['b'\]"):
        run_stages([Stage("a", _py("pass"), needs=("b",)), Stage("b", _py("pass"))], logs=tmp_path, stream=None)


def test_sigterm_reaches_every_running_stage_and_the_demo_ends_with_one_line(tmp_path):
    """``kill`` of the demo while two stages run: both get the signal and are waited for; one line."""
    child = textwrap.dedent("""
        import pathlib, signal, sys, time
        name = sys.argv[1]
        def bye(signum, frame):
            pathlib.Path(name + ".stopped").write_text(str(signum)); sys.exit(1)
        signal.signal(signal.SIGTERM, bye)
        pathlib.Path(name + ".ready").write_text("1")
        time.sleep(60)
    """)
    (tmp_path / "child.py").write_text(child)
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from btfrig.pipeline import demo
        from btfrig.pipeline.stages import Stage
        demo.handle_termination()
        stages = [Stage(n, [sys.executable, "child.py", n]) for n in ("render", "trade")]
        try:
            demo._run_stages(stages, logs=Path("logs"), stream=sys.stderr, parallel=2)
        except demo.DemoStopped as exc:
            print(exc, file=sys.stderr); sys.exit(exc.exit_code)
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not all((tmp_path / f"{n}.ready").exists() for n in ("render", "trade")):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1].startswith("stopped by SIGTERM during stage render, trade"), err
    for n in ("render", "trade"):
        assert (tmp_path / f"{n}.stopped").read_text() == str(int(signal.SIGTERM)), n


def test_a_stage_that_cannot_start_leaves_no_other_running(tmp_path):
    sleeper = _py(f"""
        import pathlib, signal, sys, time
        signal.signal(signal.SIGTERM, lambda *a: (pathlib.Path({str(tmp_path / "stopped")!r}).write_text("1"), sys.exit(1)))
        pathlib.Path({str(tmp_path / "ready")!r}).write_text("1")
        time.sleep(60)
    """)
    wait_ready = _py(f"""
        import pathlib, time
        while not pathlib.Path({str(tmp_path / "ready")!r}).exists(): time.sleep(0.05)
    """)
    with open(tmp_path / "p.txt", "w") as stream, pytest.raises(FileNotFoundError):
        run_stages([Stage("render", sleeper), Stage("wait", wait_ready),
                    Stage("export", [str(tmp_path / "no-such-command")], needs=("wait",))],
                   logs=tmp_path / "logs", stream=stream, parallel=2, tick_s=0.1)
    assert (tmp_path / "stopped").exists()
