"""How much ``measure --postprocess`` costs over ``measure`` alone: the stream's overlap with the rig.

Runs, in one process and on one machine, ``btfrig measure``, ``btfrig measure --calibration-first``
(the plan order the stream uses, without the stream) and ``btfrig measure --postprocess --compress
pvpca`` on the same config and seed (each as its own child process, order reversed on every other
repeat), and prints the wall time of each, the ratios (goal: at most 1.3), and for the streamed run the time
from its last frame (the last ``shot`` record) to the installed stack (``RUN/postprocess.json``)
and to the BTF file (``RUN/sample.btfz``).

The config is ``configs/sim-rig-fast.yaml`` (planar stand-in) with sim-rig.yaml's 512 x 384 camera
(at 128 x 96 the holder markers are too small to register a shot, and every shot would be flagged
cheaply), a fixed exposure, no geocal poses, and ``--dirs`` directions of a reduced sampling.
``--time-scale`` sets how much of the rig's own time (1.5 s transfer per frame, the moves) is spent
in wall time: the real rig is transfer-bound, which is what leaves cores to the stream.

Usage::

    PYTHONPATH=. python benchmarks/stream_overlap.py [--dirs 5] [--time-scale 5] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]

#: theta_deg, phi_deg: pole, then rings at 30 and 60 deg (the demo's reduced scheme, cut to --dirs)
DIRS = [(0, 0)] + [(30, 60 * k) for k in range(6)] + [(60, 30 + 60 * k) for k in range(6)]


def make_config(tmp: Path, n_dirs: int) -> Path:
    fast = yaml.safe_load((ROOT / "configs" / "sim-rig-fast.yaml").read_text())
    full = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    fast["camera"] = full["camera"]
    csv = tmp / "dirs.csv"
    csv.write_text("theta_deg,phi_deg\n" + "".join(f"{t},{p}\n" for t, p in DIRS[:n_dirs]))
    acq = fast.setdefault("acquisition", {})
    acq["sampling"] = str(csv)
    acq.setdefault("calibration", {})["geocal_poses"] = 0
    acq["exposure"] = {"policy": "fixed", "exposure_s": 0.01}
    fast.setdefault("postprocess", {})["resolution"] = 64
    path = tmp / "bench.yaml"
    path.write_text(yaml.safe_dump(fast, sort_keys=False))
    return path


def run(cfg: Path, out: Path, *, seed: int, time_scale: float, stream: bool, calibration_first: bool) -> dict:
    argv = [sys.executable, "-m", "btfrig.cli", "measure", str(cfg), "--out", str(out), "--seed", str(seed),
            "--time-scale", str(time_scale), "--quiet"]
    if stream:
        argv += ["--postprocess", "--compress", "pvpca"]
    elif calibration_first:
        argv += ["--calibration-first"]
    t0 = time.time()
    p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    wall = time.time() - t0
    res = {"wall_s": wall, "rc": p.returncode, "tail": p.stderr.strip().splitlines()[-1:] if p.returncode else []}
    recs = [json.loads(ln) for ln in (out / "journal.jsonl").read_text().splitlines() if ln.strip()]
    shots = [r for r in recs if r["type"] == "shot"]
    res["frames"] = len(shots)
    if stream and shots:
        last = max(s["time"] for s in shots)
        for key, f in (("to_stack_s", out / "postprocess.json"), ("to_btf_s", out / "sample.btfz")):
            res[key] = f.stat().st_mtime - last if f.exists() else None
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dirs", type=int, default=5, help="directions of the reduced sampling (1-13; shots = dirs^2)")
    ap.add_argument("--time-scale", type=float, default=5.0, help="simulated seconds per wall-clock second")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="stream-bench-") as tmp:
        tmp = Path(tmp)
        cfg = make_config(tmp, a.dirs)
        kinds = (("plain", False, False), ("plain-cf", False, True), ("stream", True, True))
        for r in range(a.repeats):
            for kind, stream, cf in (kinds if r % 2 == 0 else kinds[::-1]):
                name = f"{kind}-{r}"
                res = run(cfg, tmp / name, seed=a.seed, time_scale=a.time_scale, stream=stream, calibration_first=cf)
                rows.append({"run": name, "kind": kind, "stream": stream, **res})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    def mean(kind):
        w = [r["wall_s"] for r in rows if r["kind"] == kind]
        return sum(w) / len(w)

    print(f"sampling: {a.dirs} directions ({a.dirs ** 2} sample shots), time scale {a.time_scale:g}, seed {a.seed}")
    print(f"{'run':<11} {'rc':>3} {'frames':>6} {'wall s':>8} {'last frame -> stack s':>22} {'-> btfz s':>10}")
    for r in rows:
        ts, tb = r.get("to_stack_s"), r.get("to_btf_s")
        print(f"{r['run']:<11} {r['rc']:>3} {r['frames']:>6} {r['wall_s']:>8.1f} "
              f"{'' if ts is None else f'{ts:.1f}':>22} {'' if tb is None else f'{tb:.1f}':>10}")
    print(f"measure --postprocess / measure --calibration-first (the same plan): "
          f"{mean('stream') / mean('plain-cf'):.2f}x (goal <= 1.3x)")
    print(f"measure --postprocess / measure (default plan, sample first): {mean('stream') / mean('plain'):.2f}x")
    return 0 if all(r["rc"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
