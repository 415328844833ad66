"""A complete simulated H2 measurement, timed: ``btfrig measure CONFIG --sampling h2`` on the Mitsuba camera.

This is the measured form of issue 4's speed target ("a full H2 81x81 simulated measurement
[...] under 15 minutes on 2 cores"): the project's own command, every device simulated over
its wire protocol, auto-exposure, calibration frames (darks, whites, chart, chessboard), the
Mitsuba camera at the config's ``sim.render`` settings, each frame written as a DNG and
journaled. The child process is pinned to ``--cores`` CPUs (``taskset``-style affinity) so
the figure is what a 2-core machine gets; its CPU time comes from the kernel's rusage.

Printed: frames, the wall-clock phases read back from the run's journal
(planning, auto-exposure, capturing), wall and CPU seconds per frame, and whether the
run finished under the target. ``--limit-s`` stops a run that would take too long (the
table then says so and extrapolates from the frames done; a stopped run can be resumed).

Usage::

    python benchmarks/sim_full_run.py [--config configs/sim-rig.yaml] [--sampling h2] [--cores 2]
                                      [--set sim.render.spp=8 ...] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 15 * 60.0


def _set(data: dict, assignment: str) -> None:
    """Apply ``a.b.c=value`` (value parsed as YAML) to a nested dict."""
    key, _, value = assignment.partition("=")
    if not _:
        raise SystemExit(f"--set {assignment!r}: expected KEY.PATH=VALUE")
    *path, last = key.split(".")
    node = data
    for p in path:
        node = node.setdefault(p, {})
    node[last] = yaml.safe_load(value)


def _journal(run_dir: Path) -> list[dict]:
    out = []
    with open(run_dir / "journal.jsonl") as f:
        for line in f:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # a torn last line of a stopped run
                break
    return out


def _extrapolate(frames: list[dict], total: int, wall: float) -> tuple[float, float]:
    """``(full run s, s per frame)``: the wall so far plus the frames left at the rate of the sample frames,
    measured over the second half of those taken (the calibration frames come first and are slower).

    Not yet the steady rate after a short run: the first frame of each new film window compiles its
    kernels. On the fifth full run's ``rig.yaml`` (woven, 8 spp) a ``--limit-s 150`` run took 266 frames and
    extrapolated to 48.7 min (428 ms a sample frame), where the full measurement's rig took 32.7 min
    (0.29 s a frame): run it longer, or whole, for a figure to quote."""
    sample = [e for e in frames if e.get("role") == "sample"]
    half = sample[len(sample) // 2:]
    if len(half) < 2:  # no steady state yet: every frame so far
        per = (frames[-1]["time"] - frames[0]["time"]) / (len(frames) - 1) if len(frames) > 1 else float("nan")
    else:
        per = (half[-1]["time"] - half[0]["time"]) / (len(half) - 1)
    return wall + max(total - len(frames), 0) * per, per


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "sim-rig.yaml"))
    ap.add_argument("--sampling", default="h2")
    ap.add_argument("--cores", type=int, default=2, help="CPUs the run may use (affinity)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field, e.g. sim.render.spp=8 (repeatable)")
    ap.add_argument("--limit-s", type=float, default=3600.0, help="stop the run after this many seconds")
    ap.add_argument("--keep", default=None, help="keep the run directory here (default: a temp dir)")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "out" / "sim_full_run.json"))
    args = ap.parse_args(argv)

    data = yaml.safe_load(Path(args.config).read_text()) or {}
    for s in args.set:
        _set(data, s)
    tmp = Path(tempfile.mkdtemp(prefix="btfrig-fullrun-"))
    cfg = tmp / "config.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    run = Path(args.keep) if args.keep else tmp / "run"
    cores = sorted(os.sched_getaffinity(0))[: args.cores]
    argv_run = [sys.executable, "-m", "btfrig.cli", "measure", str(cfg), "--out", str(run),
                "--sampling", args.sampling, "--quiet"]
    print(f"# {' '.join(argv_run[2:])}")
    print(f"# cores {cores} of {os.cpu_count()}, load average before {os.getloadavg()[0]:.1f}, "
          f"sim.render {data.get('sim', {}).get('render')}, overrides {args.set or 'none'}")
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv_run, preexec_fn=lambda: os.sched_setaffinity(0, cores), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stopped = False  # by --limit-s; a run that ends short of its plan otherwise is "incomplete" below
    try:
        out, _ = proc.communicate(timeout=args.limit_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the engine stops cleanly between frames (resumable)
        out, _ = proc.communicate(timeout=120)
        stopped = True
    wall = time.perf_counter() - t0
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = usage.ru_utime + usage.ru_stime
    j = _journal(run)
    start = j[0]["time"]
    exp = next((e for e in j if e["type"] == "exposure"), None)
    frames = [e for e in j if e["type"] == "shot"]
    plan = next((e for e in j if e["type"] == "plan"), None)
    n_shots = len(plan["shots"]) if plan else 0
    n_brackets = len(exp["exposures"]) if exp else 1
    total = n_shots * n_brackets
    end = next((e for e in reversed(j) if e["type"] == "stop"), None)
    t_first = frames[0]["time"] - start if frames else float("nan")
    t_cap = (frames[-1]["time"] - frames[0]["time"]) if len(frames) > 1 else float("nan")
    per_frame = t_cap / max(len(frames) - 1, 1)
    full_est, steady = _extrapolate(frames, total, wall)
    complete = len(frames) == total and total > 0
    rows = [
        ("frames written / planned", f"{len(frames)} / {total}  ({n_shots} shots x {n_brackets} exposures)"),
        ("exit", f"{'stopped at --limit-s' if stopped else (end or {}).get('exit_status', '?')} (rc {proc.returncode})"),
        ("start -> first frame (connect, auto-exposure)", f"{t_first:.1f} s"),
        ("capturing (first -> last frame)", f"{t_cap:.1f} s"),
        ("wall per frame while capturing", f"{per_frame * 1e3:.1f} ms"),
        ("wall per sample frame, second half of those taken", f"{steady * 1e3:.1f} ms"),
        ("wall, whole command (incl. planning)", f"{wall:.1f} s = {wall / 60:.1f} min"),
        ("CPU, whole command (all threads)", f"{cpu:.1f} s = {cpu / max(wall, 1e-9):.2f} cores busy"),
        ("full run" + (" (measured)" if complete else " (extrapolated: incomplete)"),
         f"{(wall if complete else full_est) / 60:.1f} min"),
        ("target: under 15 min on 2 cores", "met" if complete and wall < TARGET_S else
         ("NOT met" if complete or full_est >= TARGET_S else "not shown (incomplete run)")),
    ]
    w = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    if proc.returncode not in (0, None) and not stopped:
        print(out[-2000:])
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({
        "config": args.config, "overrides": args.set, "sampling": args.sampling, "cores": cores,
        "frames": len(frames), "planned_frames": total, "shots": n_shots, "exposures": n_brackets,
        "wall_s": wall, "cpu_s": cpu, "complete": complete, "extrapolated_s": full_est, "first_frame_s": t_first, "capture_s": t_cap, "stopped": stopped,
        "returncode": proc.returncode, "render": data.get("sim", {}).get("render")}, indent=2))
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
